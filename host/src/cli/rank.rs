//! `sapo rank`: the ranking quality of trained agents on their own validation pairings
//! (training shapes only, re-drawn from each agent's seed exactly as `sapo train` held them
//! out): how often the optimal set's next member is in the agent's top 1 / 3 / 6
//! ([`crate::rl::rank`]), with one-step greedy on the same states as the reference.
//!
//! ```text
//! sapo rank --data ../shared/data/lutz2024 --demos-file m10.demos \
//!     models/sapo-rl-m10.safetensors --json rank.json
//! ```
//!
//! The optimal sets come from `--demos-file` when it holds the pairing (it must match the data
//! and the agent's M), else they are solved here.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::Context;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::rl::demofile::{DemoFile, GapSource};
use crate::rl::env::StopRule;
use crate::rl::rank::{rank_quality, spec_counts, RankReport, SpecCounts};
use crate::rl::trainer::split_pairings;
use crate::Error;

/// Arguments of `sapo rank`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The problem: a data set (`--data DIR`, `--pairs`, `--surrogate`) or the built-in model.
    #[command(flatten)]
    pub data: crate::args::DataArgs,
    /// Certified optima (`sapo demos`) to take the validation pairings' optimal sets from.
    #[arg(long, value_name = "FILE")]
    pub demos_file: Option<PathBuf>,
    /// Also report spec mode on the validation pairings: the mean number of actuators the
    /// agent's plain policy, greedy and the duals need to reach this max gap (inches; at most
    /// every actuator).
    #[arg(long, value_name = "X")]
    pub mg_spec: Option<f64>,
    /// Write the reports as JSON with their provenance (`-`: standard output, the table then
    /// goes to standard error).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Agent checkpoints (`FILE` with its `FILE.json` sidecar).
    #[arg(required = true, value_name = "FILE")]
    pub agents: Vec<PathBuf>,
}

#[derive(serde::Serialize)]
struct Row {
    agent: String,
    actuators: usize,
    features: String,
    #[serde(flatten)]
    report: RankReport,
    /// The agent's own plain episodes on the validation pairings, M actuators (count mode).
    agent_mg: f64,
    /// Spec mode on the validation pairings (`--mg-spec`).
    spec: Option<SpecCounts>,
}

/// Runs `sapo rank`.
pub fn run(args: Args) -> anyhow::Result<()> {
    // With `--json -` the JSON is the result on standard output and the table goes to stderr.
    let to_stderr = args.json.as_deref().is_some_and(crate::output::is_stdout);
    let inst = args.data.load_for_training()?;
    let file = match &args.demos_file {
        Some(p) => Some(
            DemoFile::load(p).with_context(|| format!("reading --demos-file {}", p.display()))?,
        ),
        None => None,
    };
    if let Some(x) = args.mg_spec {
        if !(x.is_finite() && x > 0.0) {
            return Err(
                Error::Input(format!("--mg-spec must be a positive number, got {x}")).into(),
            );
        }
    }
    let plant = inst.surrogate.plant()?;
    let mut rows = Vec::new();
    for path in &args.agents {
        let agent = crate::rl::load_agent(path)
            .map_err(crate::Error::from)
            .with_context(|| format!("loading {}", path.display()))?;
        let meta = agent
            .meta()
            .ok_or_else(|| Error::Input(format!("{}: no sidecar", path.display())))?
            .clone();
        agent.check_plant(inst.surrogate.n, inst.surrogate.m)?;
        let stop = StopRule {
            max: meta.actuators,
            spec: meta.mg_spec,
        };
        // The same held-out pairings as training: the seed's first draw.
        let mut rng = ChaCha8Rng::seed_from_u64(meta.seed);
        let (_, val) = split_pairings(inst.training_pairings(), meta.hyper.val_pairings, &mut rng)?;
        let mut known: HashMap<&str, &[u8]> = HashMap::new();
        if let Some(f) = &file {
            f.check_against(&inst, meta.actuators, meta.mg_spec)
                .with_context(|| format!("--demos-file for {}", path.display()))?;
            for e in &f.entries {
                if let GapSource::Pairing(name) = &e.gap {
                    known.insert(name.as_str(), &e.set);
                }
            }
        }
        let mut sets = Vec::with_capacity(val.len());
        let mut solved = 0;
        for p in &val {
            match known.get(p.name.as_str()) {
                Some(s) => sets.push(s.to_vec()),
                None => {
                    solved += 1;
                    sets.push(crate::rl::demos::optimal_set(&plant, &p.psi, stop)?);
                }
            }
        }
        if solved > 0 {
            eprintln!("{}: solved {solved} validation optima here", path.display());
        }
        let report = rank_quality(agent.weights(), &inst.surrogate, &val, &sets, stop)?;
        let refs: Vec<&crate::problem::Pair> = val.iter().collect();
        let count_mode = StopRule {
            max: meta.actuators,
            spec: None,
        };
        let agent_mg =
            crate::rl::agent::evaluate(&agent, &inst.surrogate, &refs, count_mode, 1)?.mg;
        let spec = match args.mg_spec {
            Some(x) => Some(spec_counts(&agent, &inst.surrogate, &val, x)?),
            None => None,
        };
        rows.push(Row {
            agent: path.display().to_string(),
            actuators: meta.actuators,
            features: meta.arch.features.name().to_string(),
            report,
            agent_mg,
            spec,
        });
    }
    crate::report_line!(to_stderr,
        "| agent | M | features | val pairings | states | any top-1 / 3 / 6 | next top-1 / 3 / 6 | greedy any top-1 / 3 / 6 | duals any top-1 / 3 / 6 |"
    );
    crate::report_line!(to_stderr, "|---|---|---|---|---|---|---|---|---|");
    let pct = |v: [f64; 3]| {
        format!(
            "{:.1} / {:.1} / {:.1}",
            100.0 * v[0],
            100.0 * v[1],
            100.0 * v[2]
        )
    };
    for r in &rows {
        crate::report_line!(
            to_stderr,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            r.agent,
            r.actuators,
            r.features,
            r.report.pairings,
            r.report.states,
            pct(r.report.agent.any),
            pct(r.report.agent.next),
            pct(r.report.greedy.any),
            pct(r.report.duals.any)
        );
    }
    for r in &rows {
        crate::report_line!(to_stderr,
            "{}: on the same pairings the agent's own episodes MG {:.5}, greedy's {:.5}, the duals' (largest reduced cost each step) {:.5}",
            r.agent, r.agent_mg, r.report.greedy_mg, r.report.duals_mg
        );
        if let Some(c) = &r.spec {
            crate::report_line!(
                to_stderr,
                "{}: spec {} mean actuators: agent {:.2}, greedy {:.2}, duals {:.2}",
                r.agent,
                c.spec,
                c.agent,
                c.greedy,
                c.duals
            );
        }
    }
    if let Some(j) = &args.json {
        // The agents are listed per row (path and figures); the provenance names the data.
        let provenance = crate::output::Provenance::of(&args.data, &inst, None)?;
        crate::output::write_json(
            j,
            &serde_json::json!({ "provenance": provenance, "agents": rows }),
        )?;
    }
    Ok(())
}
