//! `sapo demo`: the main job, on the built-in fuselage model by default (no external data).
//!
//! 1. trains a small SAPO-RL agent (`sapo train`),
//! 2. evaluates it plain, with the top-3 LP check and with the planner's default search (beam 4,
//!    top 3, best-improvement swaps: `sapo eval --search`), against greedy (plain and searched),
//!    uniform and the exact optimum at M actuators, and in spec mode (`sapo eval --json`),
//! 3. writes the figures (`sapo plot curves|section|counts`, PNG and SVG),
//! 4. prints a summary table (each method's distance from the optimum and its LP solves) and
//!    writes it as `summary.json` with its provenance (the data, the plant fingerprint, the
//!    agent and its checksum, the training seed).
//!
//! The training figure's greedy and exact lines are their means on the training pairs (`sapo
//! eval --split train`), as the training curve is; the test figure's on the test pairs.
//!
//! Every stage runs this same binary's subcommands, so the demo exercises exactly what a user
//! runs by hand, and each stage's command line is printed.

use crate::eval::EvalReport;
use anyhow::{bail, Context};
use std::path::{Path, PathBuf};
use std::process::Command;

/// Run the main job.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Data set directory (default: the built-in fuselage model).
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// Output directory for the agent, the JSON results and the figures.
    #[arg(long, value_name = "DIR", default_value = "out/demo")]
    out: PathBuf,
    /// Number of actuators.
    #[arg(long, short = 'M', default_value_t = 5)]
    actuators: u8,
    /// Training episodes (small: the demo should take a few minutes on 2 cores).
    #[arg(long, default_value_t = 1500)]
    episodes: usize,
    /// Expert demonstrations from certified optima seeded into the replay (0 = pure RL).
    #[arg(long, default_value_t = 40)]
    demos: usize,
    /// Updates on the demonstrations before the first episode (fewer than `sapo train`'s
    /// default, to keep the demo short).
    #[arg(long, default_value_t = 1500)]
    pretrain_updates: usize,
    /// State features of the agent (`sapo train --features`; the LP-duals feature by default,
    /// as the committed agents).
    #[arg(long, value_enum, default_value = "duals")]
    features: crate::rl::Features,
    /// Training seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// MG specification for the spec-mode comparison.
    #[arg(long, default_value_t = 0.03)]
    mg_spec: f64,
    /// No progress on standard error (the stages' command lines, training's progress); the
    /// summary remains.
    #[arg(long)]
    quiet: bool,
}

fn sapo(args: &[String], quiet: bool) -> anyhow::Result<()> {
    let exe = std::env::current_exe().context("locating the sapo binary")?;
    if !quiet {
        eprintln!("$ sapo {}", args.join(" "));
    }
    let st = Command::new(&exe)
        .args(args)
        .status()
        .with_context(|| format!("running {}", exe.display()))?;
    if !st.success() {
        bail!("`sapo {}` failed ({st})", args.join(" "));
    }
    Ok(())
}

/// `sapo plot curves` of the training log: the test figure's baselines are test-pair means,
/// the training figure's training-pair means (`--train-reference`), as each curve is.
fn curves_command(
    curves: &Path,
    test_refs: &[(&str, f64)],
    train_refs: &[(&str, f64)],
    out: &Path,
) -> Vec<String> {
    let mut c = vec![
        "plot".to_string(),
        "curves".into(),
        "--run".into(),
        format!("sapo-rl={}", s(curves)),
    ];
    for (n, v) in test_refs {
        c.extend(["--reference".to_string(), format!("{n}={v}")]);
    }
    for (n, v) in train_refs {
        c.extend(["--train-reference".to_string(), format!("{n}={v}")]);
    }
    c.extend(["--out".to_string(), s(out)]);
    c
}

fn s(x: impl AsRef<std::ffi::OsStr>) -> String {
    x.as_ref().to_string_lossy().into_owned()
}

fn read(path: &Path) -> anyhow::Result<EvalReport> {
    let f = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    serde_json::from_reader(std::io::BufReader::new(f))
        .with_context(|| format!("reading {}", path.display()))
}

/// Runs the demo.
pub fn run(a: Args) -> anyhow::Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let data: Vec<String> = match &a.data {
        Some(d) => vec!["--data".into(), s(d)],
        None => vec![],
    };
    let m = a.actuators.to_string();
    let agent = a.out.join("agent.safetensors");
    let curves = a.out.join("curves.csv");
    let t0 = std::time::Instant::now();
    let mut train = vec!["train".to_string()];
    train.extend(data.clone());
    train.extend(
        [
            "--method",
            "sapo-rl",
            "--actuators",
            &m,
            "--episodes",
            &a.episodes.to_string(),
            "--seed",
            &a.seed.to_string(),
            "--demos",
            &a.demos.to_string(),
            "--pretrain-updates",
            &a.pretrain_updates.to_string(),
            "--features",
            a.features.name(),
            "--out",
            &s(&agent),
            "--curves",
            &s(&curves),
        ]
        .map(String::from),
    );
    if a.quiet {
        train.push("--quiet".into());
    }
    sapo(&train, a.quiet)?;
    let train_secs = t0.elapsed().as_secs_f64();
    let mut rows: Vec<(String, EvalReport)> = Vec::new();
    let evals: Vec<(&str, Vec<&str>)> = vec![
        ("greedy", vec!["--policy", "greedy"]),
        ("uniform", vec!["--policy", "uniform"]),
        ("exact", vec!["--policy", "exact"]),
        ("sapo-rl", vec!["--policy", "sapo-rl", "--agent"]),
        (
            "sapo-rl-top3",
            vec!["--policy", "sapo-rl", "--check-top", "3", "--agent"],
        ),
        ("greedy-search", vec!["--policy", "greedy", "--search"]),
        (
            "sapo-rl-search",
            vec!["--policy", "sapo-rl", "--search", "--agent"],
        ),
    ];
    for (name, pol) in &evals {
        for spec in [false, true] {
            if spec && *name == "uniform" {
                continue;
            }
            let file = a.out.join(if spec {
                format!("{name}-spec.json")
            } else {
                format!("{name}.json")
            });
            let mut args = vec!["eval".to_string(), "--quiet".into()];
            args.extend(data.clone());
            args.extend(pol.iter().map(|x| x.to_string()));
            if pol.last() == Some(&"--agent") {
                args.push(s(&agent));
            }
            if spec {
                args.extend(["--mg-spec".to_string(), a.mg_spec.to_string()]);
            } else {
                args.extend(["--actuators".to_string(), m.clone()]);
            }
            args.extend(["--json".to_string(), s(&file)]);
            sapo(&args, a.quiet)?;
            rows.push((
                if spec {
                    format!("{name} (spec {})", a.mg_spec)
                } else {
                    name.to_string()
                },
                read(&file)?,
            ));
        }
    }
    // The training figure's baselines are training-pair means (what its curve measures).
    let mut train_refs = Vec::new();
    for n in ["greedy", "exact"] {
        let file = a.out.join(format!("{n}-train.json"));
        let mut args = vec!["eval".to_string(), "--quiet".into()];
        args.extend(data.clone());
        args.extend(
            [
                "--policy",
                n,
                "--split",
                "train",
                "--actuators",
                &m,
                "--json",
            ]
            .map(String::from),
        );
        args.push(s(&file));
        sapo(&args, a.quiet)?;
        train_refs.push((n, read(&file)?.mean.mg));
    }
    // Figures.
    let figs = a.out.join("fig");
    std::fs::create_dir_all(&figs)?;
    let find = |n: &str| rows.iter().find(|(k, _)| k == n).map(|(_, r)| r.mean.mg);
    let test_refs: Vec<(&str, f64)> = ["greedy", "exact"]
        .into_iter()
        .filter_map(|n| find(n).map(|v| (n, v)))
        .collect();
    let c = curves_command(&curves, &test_refs, &train_refs, &figs.join("curves"));
    sapo(&c, a.quiet)?;
    let mut sec = vec!["plot".to_string(), "section".into()];
    sec.extend(data.clone());
    for n in ["sapo-rl", "greedy", "exact"] {
        sec.extend([
            "--eval".to_string(),
            format!("{n}={}", s(a.out.join(format!("{n}.json")))),
        ]);
    }
    sec.extend(["--out".to_string(), s(figs.join("section"))]);
    sapo(&sec, a.quiet)?;
    let mut cnt = vec!["plot".to_string(), "counts".into()];
    for n in ["sapo-rl", "greedy", "exact"] {
        cnt.extend([
            "--eval".to_string(),
            format!(
                "{n}@{}={}",
                a.mg_spec,
                s(a.out.join(format!("{n}-spec.json")))
            ),
        ]);
    }
    cnt.extend(["--out".to_string(), s(figs.join("counts"))]);
    sapo(&cnt, a.quiet)?;
    // Summary.
    println!(
        "\nsummary ({}, {} test pairs, training {:.0} s)",
        match &a.data {
            Some(d) => d.display().to_string(),
            None => "built-in fuselage model".into(),
        },
        rows.first().map(|r| r.1.pairs.len()).unwrap_or(0),
        train_secs
    );
    println!(
        "{:<26} {:>10} {:>9} {:>10} {:>10} {:>8} {:>10}",
        "policy", "mean MG", "vs exact", "mean RMSG", "actuators", "met %", "LP solves"
    );
    // Each row's distance from the optimum of the same mode (count or spec).
    let exact_of = |name: &str| {
        let key = if name.contains("(spec") {
            format!("exact (spec {})", a.mg_spec)
        } else {
            "exact".to_string()
        };
        rows.iter().find(|(k, _)| *k == key).map(|(_, r)| r.clone())
    };
    let mut summary = Vec::new();
    for (name, r) in &rows {
        let ex = exact_of(name);
        // Count mode: MG above the optimum; spec mode: actuators above the fewest.
        let vs = ex.as_ref().map(|e| {
            if name.contains("(spec") {
                100.0 * (r.mean.actuators / e.mean.actuators - 1.0)
            } else {
                100.0 * (r.mean.mg / e.mean.mg - 1.0)
            }
        });
        println!(
            "{:<26} {:>10.6} {:>9} {:>10.6} {:>10.2} {:>8.0} {:>10}",
            name,
            r.mean.mg,
            vs.map(|v| format!("{v:+.1} %")).unwrap_or_default(),
            r.mean.rmsg,
            r.mean.actuators,
            100.0 * r.mean.met,
            r.mean
                .lp_solves
                .map(|v| format!("{v:.0}"))
                .unwrap_or_else(|| "-".into())
        );
        summary.push(serde_json::json!({
            "policy": name, "mg": r.mean.mg, "rmsg": r.mean.rmsg,
            "actuators": r.mean.actuators, "met": r.mean.met,
            "lp_solves": r.mean.lp_solves, "vs_exact_percent": vs,
        }));
    }
    println!(
        "(vs exact: mean MG above the optimum at M = {}; in spec mode, actuators above the fewest)",
        a.actuators
    );
    let path = a.out.join("summary.json");
    let source = crate::args::DataArgs {
        data: a.data.clone(),
        pairs: None,
        surrogate: None,
        model_seed: crate::builtin::BuiltinConfig::default().seed,
    };
    let inst = source.load()?;
    let provenance =
        crate::output::Provenance::of(&source, &inst, Some(agent.as_path()))?.with_seed(a.seed);
    crate::output::write_json(
        &path,
        &serde_json::json!({ "provenance": provenance, "policies": summary }),
    )?;
    println!(
        "figures in {}, results in {}",
        figs.display(),
        a.out.display()
    );
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_training_figure_gets_training_means() {
        // On main the demo passed only the test means (`--reference`), which `plot curves`
        // drew on the training figure too.
        let c = curves_command(
            Path::new("c.csv"),
            &[("greedy", 0.03), ("exact", 0.01)],
            &[("greedy", 0.04), ("exact", 0.02)],
            Path::new("fig/curves"),
        );
        let after = |flag: &str| -> Vec<String> {
            c.windows(2)
                .filter(|w| w[0] == flag)
                .map(|w| w[1].clone())
                .collect()
        };
        assert_eq!(after("--reference"), ["greedy=0.03", "exact=0.01"]);
        assert_eq!(after("--train-reference"), ["greedy=0.04", "exact=0.02"]);
        // And `plot curves` takes them as such.
        #[derive(clap::Parser)]
        struct P {
            #[command(flatten)]
            a: crate::cli::plot::CurvesArgs,
        }
        let p = <P as clap::Parser>::try_parse_from(c.iter().skip(1)).unwrap();
        assert_eq!(p.a.references, ["greedy=0.03", "exact=0.01"]);
        assert_eq!(p.a.train_references, ["greedy=0.04", "exact=0.02"]);
    }
}
