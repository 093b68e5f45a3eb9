//! `sapo bench`: timing the core LP against clarabel on the instances the policies solve, all in
//! one run so that the ratios are taken under the same machine load.
//!
//! Instances: for every test pair, the greedy sequence of sets of sizes 1..=18 (540 LPs on the
//! real data). Each instance is solved by the core in f64 and f32, cold (from zero forces) and
//! warm (from the previous set's solution, as every policy does), and by clarabel (setup + solve,
//! and solve only). Each timing is the mean of a batch of repetitions; the table gives the median
//! over instances and its ratio to the core's cold f64 solve. The objectives are compared too.

use crate::args::{DataArgs, SplitArg};
use crate::reference::ReferenceLp;
use crate::stats::median;
use anyhow::Context;
use sapo_core::lp::LpSolver;
use sapo_core::plan::episode::{run_episode, EpisodeWorkspace, Stop};
use sapo_core::plan::policy::Greedy;
use sapo_core::plant::Plant;
use std::time::Instant;

/// Benchmarks.
#[derive(clap::Subcommand, Debug)]
pub enum Command {
    /// The core LP (f64, f32; cold, warm) against clarabel, and greedy wall time.
    Lp(LpArgs),
    /// The planner's W x K x swap grid: mean MG, LP solves and host time per plan, against the
    /// plain policy, greedy, uniform and exact, all in one run (CSV for `sapo plot planner`).
    Planner(super::bench_planner::PlannerArgs),
    /// The LP property campaign (`sapo::lpcampaign`): seeded families of scaled and degenerate
    /// instances, f64 and f32, cold and warm, each checked by the certificate and clarabel; the
    /// family table on stdout, a progress bar on stderr.
    LpCampaign(CampaignArgs),
}

/// Options of `sapo bench lp-campaign`.
#[derive(clap::Args, Debug)]
pub struct CampaignArgs {
    /// Data set directory for the real-data families (training pairs only); without it those
    /// two families are skipped and the table says so.
    #[arg(long, value_name = "DIR")]
    data: Option<std::path::PathBuf>,
    /// Instances in total (spread evenly over the families; each is solved four times:
    /// f64/f32 x cold/warm).
    #[arg(long, default_value_t = 100_000)]
    instances: u64,
    /// Seed of the instance generator.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Also write the table as JSON with its provenance (`-`: standard output, the table then
    /// goes to standard error).
    #[arg(long, value_name = "FILE")]
    json: Option<std::path::PathBuf>,
    /// No progress bar on standard error.
    #[arg(long)]
    quiet: bool,
    /// Run only these families (their names in the table, e.g. "tied |psi|"; repeatable).
    #[arg(long, value_name = "NAME")]
    family: Vec<String>,
    /// Worker threads (default: every core); the table is the same for any count.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=256))]
    jobs: Option<u32>,
}

/// Options of `sapo bench lp`.
#[derive(clap::Args, Debug)]
pub struct LpArgs {
    #[command(flatten)]
    data: DataArgs,
    /// Which pairs.
    #[arg(long, value_enum, default_value_t = SplitArg::Test)]
    split: SplitArg,
    /// Repetitions per instance for the core solvers (clarabel gets a tenth, at least 1).
    #[arg(long, default_value_t = 20)]
    reps: usize,
    /// Write the per-instance timings as CSV.
    #[arg(long, value_name = "FILE")]
    csv: Option<std::path::PathBuf>,
    /// No progress bar on standard error.
    #[arg(long)]
    quiet: bool,
}

/// Runs a benchmark.
pub fn run(c: Command) -> anyhow::Result<()> {
    match c {
        Command::Lp(a) => bench_lp(a),
        Command::Planner(a) => super::bench_planner::run(a),
        Command::LpCampaign(a) => bench_campaign(a),
    }
}

fn time_us<F: FnMut() -> anyhow::Result<()>>(reps: usize, mut f: F) -> anyhow::Result<f64> {
    let t = Instant::now();
    for _ in 0..reps {
        f()?;
    }
    Ok(t.elapsed().as_secs_f64() * 1e6 / reps as f64)
}

struct Row {
    pair: String,
    k: usize,
    cold64: f64,
    warm64: f64,
    cold32: f64,
    warm32: f64,
    clarabel: f64,
    clarabel_solve: f64,
    mg64: f64,
    mg32: f64,
    mg_clarabel: f64,
}

fn bench_lp(a: LpArgs) -> anyhow::Result<()> {
    crate::output::check_outputs(&[(a.csv.as_deref(), "--csv")])?;
    let inst = a.data.load()?;
    let s = &inst.surrogate;
    let plant = s.plant()?;
    let u32v = s.u_f32();
    let lo32: Vec<f32> = s.lo.iter().map(|&v| v as f32).collect();
    let hi32: Vec<f32> = s.hi.iter().map(|&v| v as f32).collect();
    let plant32 = Plant::new(s.n, s.m, &u32v, &lo32, &hi32)?;
    let pairs = inst.pairs_of(a.split.filter());
    let reps = a.reps.max(1);
    let creps = (reps / 10).max(1);
    let mut ws = EpisodeWorkspace::<f64>::new();
    let mut rows = Vec::new();
    let bar = progress_bar(pairs.len() as u64, a.quiet);
    for p in &pairs {
        let order = run_episode(
            &plant,
            &p.psi,
            Stop::Count(s.m as u8),
            &mut Greedy,
            0,
            &mut ws,
        )?
        .set;
        let psi32: Vec<f32> = p.psi.iter().map(|&v| v as f32).collect();
        let mut prev64 = LpSolver::<f64>::new();
        prev64.solve(&plant, &p.psi, &[])?;
        let mut prev32 = LpSolver::<f32>::new();
        prev32.solve(&plant32, &psi32, &[])?;
        for k in 1..=order.len() {
            let set = &order[..k];
            let mut lp = LpSolver::<f64>::new();
            let cold64 = time_us(reps, || Ok(lp.solve(&plant, &p.psi, set)?))?;
            let mg64 = lp.mg();
            let mut w = prev64.clone();
            let warm64 = time_us(reps, || {
                w.clone_from(&prev64);
                Ok(w.add(&plant, &p.psi, order[k - 1])?)
            })?;
            let mut lp32 = LpSolver::<f32>::new();
            let cold32 = time_us(reps, || Ok(lp32.solve(&plant32, &psi32, set)?))?;
            let mg32 = lp32.mg() as f64;
            let mut w32 = prev32.clone();
            let warm32 = time_us(reps, || {
                w32.clone_from(&prev32);
                Ok(w32.add(&plant32, &psi32, order[k - 1])?)
            })?;
            let mut mg_clarabel = 0.0;
            let clarabel = time_us(creps, || {
                let mut r = ReferenceLp::new(&plant, &p.psi, set)?;
                mg_clarabel = r.solve(&plant, &p.psi, set)?.mg;
                Ok(())
            })?;
            let mut prepared = ReferenceLp::new(&plant, &p.psi, set)?;
            let clarabel_solve = time_us(1, || {
                prepared.solve(&plant, &p.psi, set)?;
                Ok(())
            })?;
            prev64 = w;
            prev32 = w32;
            rows.push(Row {
                pair: p.name.clone(),
                k,
                cold64,
                warm64,
                cold32,
                warm32,
                clarabel,
                clarabel_solve,
                mg64,
                mg32,
                mg_clarabel,
            });
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    // Greedy M = 10 wall time over the pairs, best of 3 runs.
    let mut greedy_wall = f64::INFINITY;
    for _ in 0..3 {
        let t = Instant::now();
        for p in &pairs {
            run_episode(
                &plant,
                &p.psi,
                Stop::Count(10.min(s.m as u8)),
                &mut Greedy,
                0,
                &mut ws,
            )?;
        }
        greedy_wall = greedy_wall.min(t.elapsed().as_secs_f64());
    }
    let col = |f: &dyn Fn(&Row) -> f64| {
        let mut v: Vec<f64> = rows.iter().map(f).collect();
        median(&mut v)
    };
    let base = col(&|r| r.cold64);
    println!(
        "{} LP instances ({} pairs x greedy sets of size 1..={}), {} reps each",
        rows.len(),
        pairs.len(),
        s.m,
        reps
    );
    println!(
        "{:<28} {:>14} {:>18}",
        "solver", "median us/solve", "ratio to core f64"
    );
    for (name, v) in [
        ("core f64, cold", base),
        ("core f64, warm (S+{e})", col(&|r| r.warm64)),
        ("core f32, cold", col(&|r| r.cold32)),
        ("core f32, warm (S+{e})", col(&|r| r.warm32)),
        ("clarabel (setup + solve)", col(&|r| r.clarabel)),
        ("clarabel (solve only)", col(&|r| r.clarabel_solve)),
    ] {
        println!("{name:<28} {v:>14.2} {:>18.2}", v / base);
    }
    let mut rel: Vec<f64> = rows
        .iter()
        .map(|r| (r.mg64 - r.mg_clarabel).abs() / r.mg_clarabel)
        .collect();
    let worst = rel.iter().cloned().fold(0.0f64, f64::max);
    let worst32 = rows
        .iter()
        .map(|r| (r.mg64 - r.mg32).abs() / r.mg64)
        .fold(0.0f64, f64::max);
    println!(
        "objective: core f64 vs clarabel median rel diff {:.1e}, worst {:.1e}; f32 vs f64 worst {:.1e}",
        median(&mut rel),
        worst,
        worst32
    );
    println!(
        "clarabel / core f64 cold = {:.1}x; clarabel / core f64 warm = {:.1}x",
        col(&|r| r.clarabel) / base,
        col(&|r| r.clarabel) / col(&|r| r.warm64)
    );
    println!(
        "greedy M = 10 over {} pairs: {:.3} s wall (best of 3)",
        pairs.len(),
        greedy_wall
    );
    if let Some(path) = &a.csv {
        let mut w =
            csv::Writer::from_path(path).with_context(|| format!("creating {}", path.display()))?;
        w.write_record([
            "pair",
            "k",
            "cold64_us",
            "warm64_us",
            "cold32_us",
            "warm32_us",
            "clarabel_us",
            "clarabel_solve_us",
            "mg64",
            "mg32",
            "mg_clarabel",
        ])?;
        for r in &rows {
            w.write_record([
                r.pair.clone(),
                r.k.to_string(),
                format!("{:.3}", r.cold64),
                format!("{:.3}", r.warm64),
                format!("{:.3}", r.cold32),
                format!("{:.3}", r.warm32),
                format!("{:.3}", r.clarabel),
                format!("{:.3}", r.clarabel_solve),
                format!("{:.9}", r.mg64),
                format!("{:.9}", r.mg32),
                format!("{:.9}", r.mg_clarabel),
            ])?;
        }
        w.flush()?;
    }
    Ok(())
}

/// A progress bar on standard error (drawn only on a terminal), or none with `quiet`.
fn progress_bar(len: u64, quiet: bool) -> indicatif::ProgressBar {
    if quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new(len)
    }
}

fn bench_campaign(a: CampaignArgs) -> anyhow::Result<()> {
    crate::output::check_outputs(&[(a.json.as_deref(), "--json")])?;
    use crate::lpcampaign::{run_families, Family, RealData};
    // The campaign's families are generated; only the real-data ones read a plant.
    let mut plant = None;
    let real = match &a.data {
        Some(dir) => {
            let inst = crate::data::load_dataset(dir, None)?;
            plant = Some(crate::binding::hex(crate::agent::plant_fingerprint(
                &inst.surrogate,
            )?));
            Some(
                RealData::from_instance(&inst)
                    .context("the data set has no training pairs for the real-data families")?,
            )
        }
        None => None,
    };
    let chosen: Vec<Family> = if a.family.is_empty() {
        Family::ALL.to_vec()
    } else {
        a.family
            .iter()
            .map(|n| {
                Family::from_name(n).ok_or_else(|| {
                    let all: Vec<&str> = Family::ALL.iter().map(|f| f.name()).collect();
                    anyhow::Error::from(crate::Error::Input(format!(
                        "--family {n:?}: unknown (one of: {})",
                        all.join(", ")
                    )))
                })
            })
            .collect::<anyhow::Result<_>>()?
    };
    let fams = chosen
        .iter()
        .filter(|f| real.is_some() || !f.needs_data())
        .count() as u64;
    if fams == 0 {
        return Err(
            crate::Error::Input("the families chosen need the data set (--data)".into()).into(),
        );
    }
    if a.instances < fams {
        return Err(crate::Error::Input(format!(
            "--instances {}: must be at least {fams} (one per family)",
            a.instances
        ))
        .into());
    }
    let per = a.instances / fams;
    let bar = progress_bar(per * fams, a.quiet);
    let t = Instant::now();
    let jobs = a
        .jobs
        .map_or_else(crate::lpcampaign::default_jobs, |j| j as usize);
    let rep = run_families(&chosen, per, a.seed, real.as_ref(), jobs, || bar.inc(1));
    bar.finish_and_clear();
    let to_stderr = a.json.as_deref().is_some_and(crate::output::is_stdout);
    let table = format!(
        "LP campaign: seed {}, {} instances per family x {} families, each f64/f32 x cold/warm ({:.0} s)\n{}",
        a.seed,
        per,
        fams,
        t.elapsed().as_secs_f64(),
        rep.table()
    );
    if to_stderr {
        eprint!("{table}");
    } else {
        print!("{table}");
    }
    if let Some(path) = &a.json {
        let provenance = crate::output::Provenance {
            version: env!("CARGO_PKG_VERSION"),
            data: a
                .data
                .as_ref()
                .map_or("generated".into(), |d| d.display().to_string()),
            pairs: None,
            surrogate: None,
            model_seed: None,
            plant: plant.unwrap_or_else(|| "none".into()),
            agent: None,
            agent_crc64: None,
            seed: Some(a.seed),
        };
        crate::output::write_json(
            path,
            &crate::output::WithProvenance {
                provenance: &provenance,
                result: &rep,
            },
        )?;
    }
    Ok(())
}
