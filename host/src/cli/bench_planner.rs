//! `sapo bench planner`: the planner's W x K x swap grid for greedy and, with `--agent`, a
//! trained agent (and the agent under the default search, `PlannerConfig::SEARCH`), with
//! greedy, uniform and (with `--exact`) the optimum as references. Prints the table; `--csv
//! FILE` writes it for `sapo plot planner`.

use crate::args::SwapArg;
use crate::args::{DataArgs, SplitArg, StopArgs};
use crate::search::{measure, references, settings, table, GridRow, Reference};
use anyhow::Context;
use sapo_core::plan::planner::{PlannerConfig, Swap, BEAM_MAX};
use sapo_core::plan::policy::Greedy;
use serde::Serialize;
use std::path::PathBuf;

/// Options of `sapo bench planner`.
#[derive(clap::Args, Debug)]
pub struct PlannerArgs {
    #[command(flatten)]
    data: DataArgs,
    /// Which pairs.
    #[arg(long, value_enum, default_value_t = SplitArg::Test)]
    split: SplitArg,
    #[command(flatten)]
    stop: StopArgs,
    /// A trained SAPO-RL or SAPO-ReEs checkpoint to run the grid with (greedy always runs).
    #[arg(long, value_name = "FILE")]
    agent: Option<PathBuf>,
    /// Beam widths of the grid.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1,2,4,8",
        value_name = "W,.."
    )]
    beams: Vec<u8>,
    /// Candidates per node of the grid (the agent's; `18` or more = all).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "1,3,6,18",
        value_name = "K,.."
    )]
    tops: Vec<u8>,
    /// Swap modes of the grid.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "off,best",
        value_name = "MODE,.."
    )]
    swaps: Vec<SwapArg>,
    /// Also compute the exact optimum as a reference (branch and bound; seconds per pair).
    #[arg(long)]
    exact: bool,
    /// Write the grid and the references as CSV.
    #[arg(long, value_name = "FILE")]
    csv: Option<PathBuf>,
    /// No progress (the grid's rows as they are measured) on standard error; the table is
    /// still printed.
    #[arg(long)]
    quiet: bool,
}

#[derive(Serialize)]
struct CsvRow<'a> {
    kind: &'a str,
    policy: &'a str,
    beam: u8,
    check_top: u8,
    swap: &'a str,
    swap_top: u8,
    lp_budget: u32,
    mean_mg: f64,
    lp_solves: f64,
    median_us: f64,
    cut: usize,
}

/// Writes the grid and the references in the CSV layout `sapo plot planner` reads.
pub fn write_csv(
    path: &std::path::Path,
    rows: &[GridRow],
    refs: &[Reference],
) -> anyhow::Result<()> {
    let mut w =
        csv::Writer::from_path(path).with_context(|| format!("creating {}", path.display()))?;
    for r in rows {
        w.serialize(CsvRow {
            kind: "setting",
            policy: &r.policy,
            beam: r.beam,
            check_top: r.check_top,
            swap: &r.swap,
            swap_top: r.swap_top,
            lp_budget: r.lp_budget,
            mean_mg: r.mean_mg,
            lp_solves: r.lp_solves,
            median_us: r.median_us,
            cut: r.cut,
        })?;
    }
    for r in refs {
        w.serialize(CsvRow {
            kind: "reference",
            policy: &r.name,
            beam: 0,
            check_top: 0,
            swap: "",
            swap_top: 0,
            lp_budget: 0,
            mean_mg: r.mean_mg,
            lp_solves: 0.0,
            median_us: 0.0,
            cut: 0,
        })?;
    }
    w.flush()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Runs `sapo bench planner`.
pub fn run(a: PlannerArgs) -> anyhow::Result<()> {
    let bad = |m: String| anyhow::Error::from(crate::Error::Input(m));
    crate::output::check_outputs(&[(a.csv.as_deref(), "--csv")])?;
    if let Some(&w) = a.beams.iter().find(|&&w| w == 0 || w as usize > BEAM_MAX) {
        return Err(bad(format!(
            "--beams: {w} is not a beam width in 1..={BEAM_MAX}"
        )));
    }
    if a.tops.contains(&0) {
        return Err(bad("--tops: K must be at least 1".into()));
    }
    let inst = a.data.load()?;
    let stop = a.stop.to_stop(None, inst.surrogate.m)?;
    let pairs = inst.pairs_of(a.split.filter());
    if pairs.is_empty() {
        return Err(bad("no pairs in the chosen split".into()));
    }
    let m = inst.surrogate.m as u8;
    let tops: Vec<u8> = a.tops.iter().map(|&k| k.min(m)).collect();
    let swaps: Vec<Swap> = a.swaps.iter().map(|&s| s.into()).collect();
    let mut rows = Vec::new();
    let greedy_grid = settings(&a.beams, &[0], &swaps, false);
    for cfg in greedy_grid
        .into_iter()
        .chain([PlannerConfig::SEARCH_LP_ONLY])
    {
        rows.push(measure(
            Greedy,
            "greedy",
            cfg,
            &inst.surrogate,
            &pairs,
            stop,
        )?);
        if !a.quiet {
            eprintln!(
                "{}",
                crate::search::row_label(rows.last().expect("just pushed"))
            );
        }
    }
    if let Some(path) = &a.agent {
        let mut agent =
            crate::rl::load_agent(path).map_err(|e| bad(format!("{}: {e}", path.display())))?;
        let name = match agent.meta().map(|m| m.method) {
            Some(crate::rl::Method::SapoRees) => "sapo-rees",
            _ => "sapo-rl",
        };
        // The grid, then the default search of the controller (`sapo eval --search`).
        let grid = settings(&a.beams, &tops, &swaps, true);
        for cfg in grid.into_iter().chain([PlannerConfig::SEARCH]) {
            rows.push(measure(
                &mut agent,
                name,
                cfg,
                &inst.surrogate,
                &pairs,
                stop,
            )?);
            if !a.quiet {
                eprintln!(
                    "{}",
                    crate::search::row_label(rows.last().expect("just pushed"))
                );
            }
        }
    }
    let refs = references(&inst.surrogate, &pairs, stop, a.exact)?;
    print!("{}", table(&rows, &refs));
    if let Some(path) = &a.csv {
        write_csv(path, &rows, &refs)?;
    }
    Ok(())
}
