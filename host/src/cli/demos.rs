//! `sapo demos`: certified optimal sets of training pairings (and of generated training gaps)
//! computed once, on every core, and written as a versioned file
//! ([`crate::rl::demofile`]) that `sapo train --demos-file` reuses.
//!
//! ```text
//! sapo demos --data ../shared/data/lutz2024 --actuators 10 --pairings 1640 \
//!     --generated 2000 --out m10.demos
//! ```
//!
//! At the end it prints the optima per minute and, when gaps are generated, the comparison that
//! validates the generator against the real pairings: the initial-MG and optimal-MG quantiles
//! and how often each actuator is in the optimal set, for both kinds.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::rl::demofile::{self, DemoEntry, DemoFile, GapSource, GenConfig, ParError};
use crate::rl::env::StopRule;
use crate::Error;

/// Arguments of `sapo demos`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The problem: a data set (`--data DIR`, `--pairs`, `--surrogate`) or the built-in model.
    #[command(flatten)]
    pub data: crate::args::DataArgs,
    /// Actuators M (the cap with --mg-spec).
    #[arg(long, short = 'M', value_name = "M")]
    pub actuators: usize,
    /// Spec mode: the smallest optimal set meeting this max gap (at most M actuators).
    #[arg(long)]
    pub mg_spec: Option<f64>,
    /// Training pairings to solve (drawn by the seed; all of them when N is at least their
    /// number). Validation pairings are chosen later, by `sapo train`, which skips them.
    #[arg(long, default_value_t = usize::MAX)]
    pub pairings: usize,
    /// Generated training gaps to solve in addition (see `--gen-mix`).
    #[arg(long, default_value_t = 0)]
    pub generated: usize,
    /// Training shapes mixed on each side of a generated gap (convex combinations).
    #[arg(long, default_value_t = 3)]
    pub gen_mix: usize,
    /// Dirichlet concentration of the generator's mixing weights.
    #[arg(long, default_value_t = 1.0)]
    pub gen_alpha: f64,
    /// Seed of the pairing draw and of the generator.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The branch and bound's initial incumbent (same optima; only the work differs).
    #[arg(long, value_enum, default_value = "planner")]
    pub incumbent: crate::exact::Incumbent,
    /// Worker threads (default: every available core).
    #[arg(long)]
    pub threads: Option<usize>,
    /// The file to write.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// No progress (bar, or a line every 10 % without a terminal) on standard error.
    #[arg(long)]
    pub quiet: bool,
}

fn quantiles(v: &mut [f64]) -> String {
    if v.is_empty() {
        return "-".into();
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    format!(
        "mean {mean:.5} | p10 {:.5} p50 {:.5} p90 {:.5}",
        q(0.1),
        q(0.5),
        q(0.9)
    )
}

/// Runs `sapo demos`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let inst = args.data.load_for_training()?;
    let m = inst.surrogate.m;
    if args.actuators == 0 || args.actuators > m.min(sapo_core::M_MAX) {
        return Err(Error::Input(format!(
            "--actuators must be in 1..={}, got {}",
            m.min(sapo_core::M_MAX),
            args.actuators
        ))
        .into());
    }
    if let Some(s) = args.mg_spec {
        if !(s.is_finite() && s > 0.0) {
            return Err(Error::Input(format!("--mg-spec must be a positive gap, got {s}")).into());
        }
    }
    if args.threads == Some(0) {
        return Err(Error::Input("--threads must be at least 1".into()).into());
    }
    let stop = StopRule {
        max: args.actuators,
        spec: args.mg_spec,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut pairings = inst.training_pairings();
    let initial_mg: Vec<f64> = pairings
        .iter()
        .map(|p| p.psi.iter().fold(0.0f64, |a, v| a.max(v.abs())))
        .collect();
    pairings.shuffle(&mut rng);
    pairings.truncate(args.pairings);
    let generated = demofile::generate_gaps(
        &inst,
        &initial_mg,
        args.generated,
        GenConfig {
            mix: args.gen_mix,
            alpha: args.gen_alpha,
        },
        &mut rng,
    )?;
    let mut gaps: Vec<(GapSource, &[f64])> = pairings
        .iter()
        .map(|p| (GapSource::Pairing(p.name.clone()), p.psi.as_slice()))
        .collect();
    gaps.extend(
        generated
            .iter()
            .map(|g| (GapSource::Generated(Vec::new()), g.as_slice())),
    );
    if gaps.is_empty() {
        return Err(
            Error::Input("nothing to solve (--pairings 0 and --generated 0)".into()).into(),
        );
    }
    let threads = args.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let pb = if std::io::stderr().is_terminal() && !args.quiet {
        ProgressBar::new(gaps.len() as u64)
    } else {
        ProgressBar::hidden()
    };
    pb.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} optima {per_sec} eta {eta}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let total = gaps.len();
    let hidden = pb.is_hidden();
    let tick = |done: usize| {
        pb.set_position(done as u64);
        // Without a terminal, a line every 10 %.
        if hidden && !args.quiet && (done * 10 / total) != ((done - 1) * 10 / total) {
            eprintln!("{done}/{total} optima");
        }
    };
    let plant = inst.surrogate.plant()?;
    let t0 = Instant::now();
    let solve =
        |i: usize| crate::rl::demos::optimal_solution(&plant, gaps[i].1, stop, args.incumbent);
    let sols = demofile::par_map(gaps.len(), threads, &solve, &tick).map_err(|e| match e {
        ParError::Failed(e) => anyhow::Error::new(e),
        ParError::Panicked => anyhow::anyhow!("an exact-solve worker panicked"),
    })?;
    let wall = t0.elapsed().as_secs_f64();
    pb.finish_and_clear();
    let mut entries = Vec::with_capacity(total);
    let mut initial = Vec::with_capacity(total);
    let lp_solves: u64 = sols.iter().map(|s| s.lp_solves).sum();
    for ((src, psi), sol) in gaps.into_iter().zip(sols) {
        let (set, mg) = (sol.set, sol.mg);
        initial.push(psi.iter().fold(0.0f64, |a, v| a.max(v.abs())));
        let gap = match src {
            GapSource::Generated(_) => GapSource::Generated(psi.to_vec()),
            p => p,
        };
        entries.push(DemoEntry { gap, set, mg });
    }
    let file = DemoFile {
        actuators: args.actuators,
        mg_spec: args.mg_spec,
        fingerprint: demofile::fingerprint(&inst),
        n: inst.surrogate.n,
        entries,
    };
    file.save(&args.out)?;
    println!(
        "{total} optima ({} pairings, {} generated) in {wall:.1} s on {} threads: {:.1} optima per minute, {:.0} LP solves per optimum",
        pairings.len(),
        generated.len(),
        threads.min(total),
        total as f64 * 60.0 / wall,
        lp_solves as f64 / total as f64
    );
    print_validation(&file, &initial, m);
    println!("wrote {}", args.out.display());
    Ok(())
}

/// The generator's validation: initial MG, optimal MG, set size and actuator frequencies in
/// the optimal sets, real pairings against generated gaps.
fn print_validation(file: &DemoFile, initial: &[f64], m: usize) {
    for (label, generated) in [("pairings", false), ("generated", true)] {
        let rows: Vec<(&DemoEntry, f64)> = file
            .entries
            .iter()
            .zip(initial)
            .filter(|(e, _)| matches!(e.gap, GapSource::Generated(_)) == generated)
            .map(|(e, &i)| (e, i))
            .collect();
        if rows.is_empty() {
            continue;
        }
        let mut opt: Vec<f64> = rows.iter().map(|(e, _)| e.mg).collect();
        let mut init: Vec<f64> = rows.iter().map(|&(_, i)| i).collect();
        let mut freq = vec![0usize; m];
        let mut size = 0usize;
        for (e, _) in &rows {
            size += e.set.len();
            for &a in &e.set {
                if let Some(f) = freq.get_mut(a as usize) {
                    *f += 1;
                }
            }
        }
        println!("{label} ({}):", rows.len());
        println!("  initial MG  {}", quantiles(&mut init));
        println!("  optimal MG  {}", quantiles(&mut opt));
        println!(
            "  mean set size {:.2}; actuator in the optimal set (%): {}",
            size as f64 / rows.len() as f64,
            freq.iter()
                .map(|&f| format!("{:.0}", 100.0 * f as f64 / rows.len() as f64))
                .collect::<Vec<_>>()
                .join(" ")
        );
    }
}
