//! `sapo demo`: the main job, on the built-in fuselage model by default (no external data).
//!
//! 1. trains a SAPO-RL agent with `sapo train`'s default recipe, scaled to a few minutes on two
//!    cores ([`SCALE`]: fewer pairings, generated gaps and episodes; everything else is the
//!    recipe's default), which builds its certified-optimum demonstrations files in the output
//!    folder (reused by a second run);
//! 2. evaluates it plain, with the top-3 LP check and with the planner's default search (beam 4,
//!    top 3, best-improvement swaps: `sapo eval --search`), against greedy (plain and searched),
//!    uniform and the exact optimum at M actuators, and in spec mode (`sapo eval --json`);
//! 3. writes the figures (`sapo plot curves|section|counts`, PNG and SVG): the learning curve on
//!    the validation pairings that select the checkpoint, with greedy, uniform and exact measured
//!    on the same pairings (the sidecar's `val_references`), over the gradient updates
//!    (pre-training, then episodes), and on the training and test pairs with their own means;
//! 4. prints a summary: the table (each method's distance from the optimum and its LP solves)
//!    and, in words, how each SAPO-RL policy compares with uniform, greedy and exact; writes the
//!    same text as `summary.txt` (the README's demo block, compared by
//!    `host/tests/demo_readme.rs`) and `summary.json` with its provenance (the data, the plant
//!    fingerprint, the agent and its checksum, the training seed). The training time is printed
//!    after the block: it is the one figure that depends on the machine.
//!
//! Every stage runs this same binary's subcommands, so the demo exercises exactly what a user
//! runs by hand, and each stage's command line is printed. The run is deterministic (one matmul
//! thread, seeded draws): the same build on the same kind of processor prints the same summary.

use crate::eval::EvalReport;
use anyhow::{bail, Context};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

/// How the demo scales `sapo train`'s recipe down for its time budget (every other setting is
/// the recipe's default).
pub const SCALE: &[(&str, &str)] = &[
    ("--demo-pairings", "400"),
    ("--generated", "150"),
    ("--prefix-generated", "75"),
    ("--val-pairings", "100"),
    ("--pretrain-evals", "3"),
    ("--episodes", "150"),
    ("--eval-every", "30"),
];

/// Run the main job.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Data set directory (default: the built-in fuselage model).
    #[arg(long, value_name = "DIR")]
    data: Option<PathBuf>,
    /// Output directory for the agent, its demonstrations files, the JSON results and the
    /// figures.
    #[arg(long, value_name = "DIR", default_value = "out/demo")]
    out: PathBuf,
    /// Number of actuators.
    #[arg(long, short = 'M', default_value_t = 5)]
    actuators: u8,
    /// Training seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// MG specification for the spec-mode comparison (and the agent's spec-aware selection).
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

/// A reference line of a curve figure: label, mean MG, mean RMSG.
type Reference<'a> = (&'a str, f64, f64);

/// `sapo plot curves` of the training log over the gradient updates, `split` (`None`: the
/// training and test figures) with each reference flag's `LABEL=MG:RMSG` lines.
fn plot_curves(
    curves: &Path,
    split: Option<&str>,
    refs: &[(&str, &[Reference])],
    out: &Path,
) -> Vec<String> {
    let mut c = vec![
        "plot".to_string(),
        "curves".into(),
        "--run".into(),
        format!("sapo-rl={}", s(curves)),
        "--x".into(),
        "updates".into(),
    ];
    if let Some(split) = split {
        c.extend(["--split".to_string(), split.into()]);
    }
    for (flag, lines) in refs {
        for (n, v, r) in lines.iter() {
            c.extend([flag.to_string(), format!("{n}={v}:{r}")]);
        }
    }
    c.extend(["--out".to_string(), s(out)]);
    c
}

/// The training and test figures: the test figure's baselines are test-pair means, the
/// training figure's training-pair means (`--train-reference`), as each curve is.
fn curves_command(
    curves: &Path,
    test_refs: &[(&str, f64, f64)],
    train_refs: &[(&str, f64, f64)],
    out: &Path,
) -> Vec<String> {
    plot_curves(
        curves,
        None,
        &[
            ("--reference", test_refs),
            ("--train-reference", train_refs),
        ],
        out,
    )
}

/// `sapo plot curves --split validation` with the references measured on the validation
/// pairings.
fn validation_curve_command(curves: &Path, refs: &[(&str, f64, f64)], out: &Path) -> Vec<String> {
    plot_curves(
        curves,
        Some("validation"),
        &[("--val-reference", refs)],
        out,
    )
}

fn s(x: impl AsRef<std::ffi::OsStr>) -> String {
    x.as_ref().to_string_lossy().into_owned()
}

fn read(path: &Path) -> anyhow::Result<EvalReport> {
    let f = std::fs::File::open(path).with_context(|| format!("opening {}", path.display()))?;
    serde_json::from_reader(std::io::BufReader::new(f))
        .with_context(|| format!("reading {}", path.display()))
}

/// `sapo eval` of one policy into `file` (count mode at `m`, or spec mode).
fn eval_args(
    data: &[String],
    pol: &[&str],
    agent: &Path,
    count: Option<&str>,
    spec: Option<f64>,
    split: Option<&str>,
    file: &Path,
) -> Vec<String> {
    let mut args = vec!["eval".to_string(), "--quiet".into()];
    args.extend(data.iter().cloned());
    args.extend(pol.iter().map(|x| x.to_string()));
    if pol.last() == Some(&"--agent") {
        args.push(s(agent));
    }
    if let Some(split) = split {
        args.extend(["--split".to_string(), split.into()]);
    }
    if let Some(x) = spec {
        args.extend(["--mg-spec".to_string(), x.to_string()]);
    }
    if let Some(m) = count {
        args.extend(["--actuators".to_string(), m.into()]);
    }
    args.extend(["--json".to_string(), s(file)]);
    args
}

/// `below` or `above` `reference` by how many percent.
fn relative(v: f64, reference: f64) -> String {
    let pct = 100.0 * (v / reference - 1.0);
    if pct <= 0.0 {
        format!("{:.1} % below", -pct)
    } else {
        format!("{pct:.1} % above")
    }
}

/// Runs the demo.
pub fn run(a: Args) -> anyhow::Result<()> {
    crate::output::check_output_dir(&a.out, "--out")?;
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
            "--actuators",
            &m,
            "--seed",
            &a.seed.to_string(),
            "--spec",
            &a.mg_spec.to_string(),
        ]
        .map(String::from),
    );
    for (k, v) in SCALE {
        train.extend([k.to_string(), v.to_string()]);
    }
    train.extend([
        "--out".to_string(),
        s(&agent),
        "--curves".into(),
        s(&curves),
    ]);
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
            let args = if spec {
                eval_args(&data, pol, &agent, None, Some(a.mg_spec), None, &file)
            } else {
                eval_args(&data, pol, &agent, Some(&m), None, None, &file)
            };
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
    for n in ["greedy", "uniform", "exact"] {
        let file = a.out.join(format!("{n}-train.json"));
        let pol = ["--policy", n];
        sapo(
            &eval_args(&data, &pol, &agent, Some(&m), None, Some("train"), &file),
            a.quiet,
        )?;
        let r = read(&file)?;
        train_refs.push((n, r.mean.mg, r.mean.rmsg));
    }
    // Figures.
    let figs = a.out.join("fig");
    std::fs::create_dir_all(&figs)?;
    let find = |n: &str| rows.iter().find(|(k, _)| k == n).map(|(_, r)| r.clone());
    let test_refs: Vec<(&str, f64, f64)> = ["greedy", "uniform", "exact"]
        .into_iter()
        .filter_map(|n| find(n).map(|r| (n, r.mean.mg, r.mean.rmsg)))
        .collect();
    let c = curves_command(&curves, &test_refs, &train_refs, &figs.join("curves"));
    sapo(&c, a.quiet)?;
    // The validation curve with the references measured on the same pairings.
    let meta = crate::rl::load_agent(&agent)
        .map_err(crate::Error::from)?
        .meta()
        .cloned()
        .ok_or_else(|| anyhow::anyhow!("{}: no sidecar", agent.display()))?;
    let val_refs: Vec<(&str, f64, f64)> = meta
        .val_references
        .iter()
        .map(|r| (r.label.as_str(), r.mg, r.rmsg))
        .collect();
    sapo(
        &validation_curve_command(&curves, &val_refs, &figs.join("curves-validation")),
        a.quiet,
    )?;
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
    let (text, summary) = summary(&a, &rows, &meta);
    println!("\n{text}");
    println!(
        "training (`sapo train`, its demonstrations files included) {train_secs:.0} s; figures in {}, results in {}",
        figs.display(),
        a.out.display()
    );
    std::fs::write(a.out.join("summary.txt"), &text)
        .with_context(|| format!("writing {}", a.out.join("summary.txt").display()))?;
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
        &serde_json::json!({ "provenance": provenance, "policies": summary, "training_seconds": train_secs }),
    )?;
    Ok(())
}

/// The summary text (the table, then each SAPO-RL policy against uniform, greedy and exact in
/// words) and its rows as JSON. Nothing in it depends on the machine's speed.
fn summary(
    a: &Args,
    rows: &[(String, EvalReport)],
    meta: &crate::rl::CheckpointMeta,
) -> (String, Vec<serde_json::Value>) {
    let mut t = String::new();
    let _ = writeln!(
        t,
        "summary ({}, M = {}, {} test pairs; agent: {}, hidden {}, best validation MG {:.6} at update {})",
        match &a.data {
            Some(d) => d.display().to_string(),
            None => "built-in fuselage model".into(),
        },
        a.actuators,
        rows.first().map(|r| r.1.pairs.len()).unwrap_or(0),
        meta.arch.features.name(),
        meta.arch.hidden,
        meta.best_val_mg,
        meta.best_updates
    );
    let _ = writeln!(
        t,
        "{:<26} {:>10} {:>9} {:>10} {:>10} {:>8} {:>10}",
        "policy", "mean MG", "vs exact", "mean RMSG", "actuators", "met %", "LP solves"
    );
    // Each row's distance from the optimum of the same mode (count or spec).
    let get = |key: &str| rows.iter().find(|(k, _)| k == key).map(|(_, r)| r);
    let spec_key = |n: &str| format!("{n} (spec {})", a.mg_spec);
    let mut out = Vec::new();
    for (name, r) in rows {
        let spec = name.contains("(spec");
        let ex = get(&if spec {
            spec_key("exact")
        } else {
            "exact".into()
        });
        // Count mode: MG above the optimum; spec mode: actuators above the fewest.
        let vs = ex.map(|e| {
            if spec {
                100.0 * (r.mean.actuators / e.mean.actuators - 1.0)
            } else {
                100.0 * (r.mean.mg / e.mean.mg - 1.0)
            }
        });
        let _ = writeln!(
            t,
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
        out.push(serde_json::json!({
            "policy": name, "mg": r.mean.mg, "rmsg": r.mean.rmsg,
            "actuators": r.mean.actuators, "met": r.mean.met,
            "lp_solves": r.mean.lp_solves, "vs_exact_percent": vs,
        }));
    }
    let _ = writeln!(
        t,
        "(vs exact: mean MG above the optimum at M = {}; in spec mode, actuators above the fewest)",
        a.actuators
    );
    let mg = |k: &str| get(k).map(|r| r.mean.mg);
    if let (Some(u), Some(g), Some(e)) = (mg("uniform"), mg("greedy"), mg("exact")) {
        let _ = writeln!(
            t,
            "In words (mean MG over the test pairs at M = {}):",
            a.actuators
        );
        for (k, label) in [
            ("sapo-rl", "SAPO-RL, plain policy"),
            ("sapo-rl-top3", "SAPO-RL, top-3 LP check"),
            ("sapo-rl-search", "SAPO-RL, default search"),
            ("greedy-search", "greedy, default search"),
        ] {
            if let Some(v) = mg(k) {
                let _ = writeln!(
                    t,
                    "- {label}: {v:.6}, {} uniform ({u:.6}), {} greedy ({g:.6}), {} exact ({e:.6})",
                    relative(v, u),
                    relative(v, g),
                    relative(v, e)
                );
            }
        }
        let n = |k: &str| get(&spec_key(k)).map(|r| r.mean.actuators);
        if let (Some(rl), Some(gs), Some(es), Some(rs)) =
            (n("sapo-rl"), n("greedy"), n("exact"), n("sapo-rl-search"))
        {
            let _ = writeln!(
                t,
                "- spec mode (MG <= {}): SAPO-RL needs {rl:.2} actuators on average, {rs:.2} with the default search (greedy {gs:.2}, exact {es:.2})",
                a.mg_spec
            );
        }
    }
    (t, out)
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
            &[("greedy", 0.03, 0.02), ("exact", 0.01, 0.005)],
            &[("greedy", 0.04, 0.03), ("exact", 0.02, 0.01)],
            Path::new("fig/curves"),
        );
        let after = |flag: &str| -> Vec<String> {
            c.windows(2)
                .filter(|w| w[0] == flag)
                .map(|w| w[1].clone())
                .collect()
        };
        assert_eq!(
            after("--reference"),
            ["greedy=0.03:0.02", "exact=0.01:0.005"]
        );
        assert_eq!(
            after("--train-reference"),
            ["greedy=0.04:0.03", "exact=0.02:0.01"]
        );
        // And `plot curves` takes them as such.
        #[derive(clap::Parser)]
        struct P {
            #[command(flatten)]
            a: crate::cli::plot::CurvesArgs,
        }
        let p = <P as clap::Parser>::try_parse_from(c.iter().skip(1)).unwrap();
        assert_eq!(p.a.references, ["greedy=0.03:0.02", "exact=0.01:0.005"]);
        assert_eq!(
            p.a.train_references,
            ["greedy=0.04:0.03", "exact=0.02:0.01"]
        );
        let v = validation_curve_command(
            Path::new("c.csv"),
            &[("uniform", 0.02, 0.01)],
            Path::new("fig/v"),
        );
        let p = <P as clap::Parser>::try_parse_from(v.iter().skip(1)).unwrap();
        assert_eq!(p.a.val_references, ["uniform=0.02:0.01"]);
    }
}
