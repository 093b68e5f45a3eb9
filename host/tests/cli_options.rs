//! Every option is honoured or refused, and a closed pipe ends a command quietly (issue 13,
//! item 3): each case here was silently ignored (exit 0) or panicked on main.
#![allow(clippy::unwrap_used)]

mod common;

use sapo::ppo::{self, PpoConfig};
use std::process::{Command, Stdio};

use common::run_sapo as sapo;

fn refused(args: &[&str], needle: &str) {
    let (code, out, err) = sapo(args);
    assert_eq!(code, 2, "sapo {args:?}: exit {code}\n{out}\n{err}");
    assert!(
        err.contains(needle),
        "sapo {args:?}: `{needle}` not in: {err}"
    );
}

#[test]
fn eval_refuses_what_it_would_ignore() {
    // `all` with -M 5 used 18 actuators and said "M = 5".
    refused(
        &["eval", "--policy", "all", "-M", "5", "--quiet"],
        "all 18 actuators",
    );
    // -M with --max-actuators ignored the cap.
    refused(
        &[
            "eval",
            "--policy",
            "greedy",
            "-M",
            "5",
            "--max-actuators",
            "3",
        ],
        "--max-actuators 3",
    );
    // A cap of 0 placed nothing and exited 0.
    refused(
        &[
            "eval",
            "--policy",
            "greedy",
            "--mg-spec",
            "0.03",
            "--max-actuators",
            "0",
        ],
        "--max-actuators 0",
    );
    // Honoured: `all` at M = m.
    let (code, out, err) = sapo(&["eval", "--policy", "all", "-M", "18", "--quiet"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("M = 18"), "{out}");
}

#[test]
fn a_ppo_agent_refuses_another_count_and_a_spec() {
    let inst = common::builtin_instance();
    let cfg = PpoConfig {
        total_steps: PpoConfig::default().rollout_size() as u64,
        ..PpoConfig::default()
    };
    let agent = ppo::train(&inst, &cfg, &mut |_| {}).unwrap();
    let k = agent.meta.n_actuators.to_string();
    let dir = std::env::temp_dir().join(format!("sapo-cli-options-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("ppo.safetensors");
    agent.save(&path).unwrap();
    let p = path.to_str().unwrap();
    refused(
        &["eval", "--policy", "ppo", "--agent", p, "-M", "5"],
        "trained for",
    );
    refused(
        &["eval", "--policy", "ppo", "--agent", p, "--mg-spec", "0.03"],
        "--mg-spec",
    );
    let (code, out, err) = sapo(&["eval", "--policy", "ppo", "--agent", p, "-M", &k, "--quiet"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains(&format!("M = {k}")), "{out}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Runs `cmd` with its standard output closed before it writes: it must end without a panic
/// (killed by SIGPIPE, as `cat` is, or exit 0).
fn closed_pipe(mut cmd: Command) {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    use std::os::unix::process::ExitStatusExt;
    assert!(
        out.status.success() || out.status.signal() == Some(libc::SIGPIPE),
        "{:?}: {err}",
        out.status
    );
}

#[test]
fn a_closed_pipe_ends_eval_quietly() {
    let mut cmd = common::sapo_command();
    cmd.args(["eval", "--policy", "greedy", "-M", "3"]);
    closed_pipe(cmd);
}

#[test]
fn minus_m_is_the_actuator_count_everywhere() {
    // On main `train`, `demos` and `compare` took only `--actuators`.
    for sub in ["eval", "train", "demos", "compare", "export", "demo"] {
        let (code, out, err) = sapo(&[sub, "--help"]);
        assert_eq!(code, 0, "{sub}: {err}");
        assert!(out.contains("-M, --actuators"), "sapo {sub} --help:\n{out}");
    }
}

#[test]
fn surrogate_info_refuses_builtin_options_with_a_data_set() {
    // `--model-seed` and `--nodes` were "ignored with --data" (exit 0) on 0c08c59.
    let Some(dir) = common::data_dir() else {
        return;
    };
    let d = dir.display().to_string();
    for opt in [["--model-seed", "7"], ["--nodes", "89"]] {
        let (code, _, err) = sapo(&["surrogate", "info", "--data", &d, opt[0], opt[1]]);
        assert_eq!(code, 2, "{opt:?}: {err}");
        assert!(err.contains("cannot be used with"), "{opt:?}: {err}");
    }
}

#[test]
fn quiet_silences_the_progress_of_train_and_compare() {
    // Neither took --quiet on 0c08c59 (exit 2, "unexpected argument").
    let dir = std::env::temp_dir().join(format!("sapo-quiet-{}", std::process::id()));
    let d = dir.display().to_string();
    let (code, out, err) = sapo(&[
        "compare",
        "--budget-secs",
        "0.5",
        "--methods",
        "ppo",
        "--quiet",
        "--out-dir",
        &d,
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.is_empty(), "progress with --quiet: {err}");
    assert!(out.contains("compare.json"), "{out}");
    let ckpt = dir.join("a.safetensors").display().to_string();
    let (code, out, err) = sapo(&[
        "train",
        "--quiet",
        "--episodes",
        "40",
        "--eval-every",
        "10",
        "-M",
        "3",
        "--out",
        &ckpt,
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(
        !err.contains("episode     10"),
        "evaluations with --quiet: {err}"
    );
    // The summary is the result: on stdout (on 0c08c59 it was on stderr with the progress).
    assert!(out.contains("best validation MG"), "{out}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// Issue 25: every output path is checked (its folder made) before any work. Each case names
/// a file under a regular file (its folder cannot be made): before, every command did its work
/// first and then failed to write (exit 1, or exit 0 for `bench planner --csv` after the whole
/// grid); now each is refused at once, exit 2, naming the option.
#[test]
fn every_output_path_is_checked_before_any_work() {
    let dir = std::env::temp_dir().join(format!("sapo-outputs-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    let under = file.join("x.out");
    let u = under.to_str().unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec![
                "eval", "--policy", "greedy", "-M", "5", "--quiet", "--json", u,
            ],
            "--json",
        ),
        (vec!["export", "--seeded", "1", "--out", u], "--out"),
        (
            vec!["export", "--seeded", "1", "--surrogate-out", u],
            "--surrogate-out",
        ),
        (
            vec!["export", "--seeded", "1", "--report", "--json", u],
            "--json",
        ),
        (vec!["surrogate", "fit", "--out", u], "--out"),
        (vec!["surrogate", "info", "--out", u], "--out"),
        (
            vec!["bench", "lp", "--reps", "1", "--quiet", "--csv", u],
            "--csv",
        ),
        (
            vec!["bench", "planner", "-M", "5", "--quiet", "--csv", u],
            "--csv",
        ),
        (
            vec![
                "bench",
                "lp-campaign",
                "--instances",
                "10",
                "--quiet",
                "--json",
                u,
            ],
            "--json",
        ),
        (
            vec!["compare", "--budget-secs", "1", "--quiet", "--out-dir", u],
            "--out-dir",
        ),
        (
            vec!["plot", "counts", "--eval", "x.json", "--out", u],
            "--out",
        ),
    ];
    for (args, option) in cases {
        let (code, out, err) = sapo(&args);
        assert_eq!(code, 2, "sapo {args:?}: exit {code}\n{out}\n{err}");
        assert!(
            err.contains(&format!("{option} {u}")),
            "sapo {args:?}: `{option} {u}` not in: {err}"
        );
        assert!(out.is_empty(), "sapo {args:?} worked first: {out}");
    }
    // A folder that does not exist yet is made, as `plot` makes its own.
    let nested = dir.join("new/deeper/eval.json");
    let n = nested.to_str().unwrap();
    let (code, _, err) = sapo(&[
        "eval", "--policy", "greedy", "-M", "5", "--quiet", "--json", n,
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(nested.is_file());
    // A folder in place of the file is refused before the work.
    let d = dir.to_str().unwrap();
    let (code, _, err) = sapo(&[
        "eval", "--policy", "greedy", "-M", "5", "--quiet", "--json", d,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("is a folder"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// The subcommands of `sapo HELP_PATH --help` (the names under `Commands:`).
fn subcommands(path: &[&str]) -> Vec<String> {
    let mut args = path.to_vec();
    args.push("--help");
    let (code, out, err) = sapo(&args);
    assert_eq!(code, 0, "{args:?}: {err}");
    out.lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .map(str::to_string)
        .collect()
}

/// Issue 25: clap takes the doc comments, so rustdoc's link syntax (`[`x`]`, `crate::`)
/// leaked into `--help` (`sapo compare --help` showed "[`PpoConfig::default`]", `sapo demos
/// --help` "[`INCUMBENT_BEAM`]"). No `--help` of any subcommand, at any depth, has it.
#[test]
fn no_help_text_carries_rustdoc_link_syntax() {
    let mut todo: Vec<Vec<String>> = vec![vec![]];
    let mut seen = 0;
    while let Some(path) = todo.pop() {
        let p: Vec<&str> = path.iter().map(String::as_str).collect();
        let mut args = p.clone();
        args.push("--help");
        let (code, out, err) = sapo(&args);
        assert_eq!(code, 0, "{args:?}: {err}");
        for bad in ["[`", "`]", "crate::"] {
            assert!(
                !out.contains(bad),
                "sapo {}: `{bad}` in:\n{}",
                p.join(" "),
                out.lines()
                    .filter(|l| l.contains(bad))
                    .collect::<Vec<_>>()
                    .join("\n")
            );
        }
        seen += 1;
        for c in subcommands(&p) {
            let mut next = path.clone();
            next.push(c);
            todo.push(next);
        }
    }
    // sapo, its subcommands and theirs (bench, controller, plot, surrogate have their own).
    assert!(seen >= 20, "{seen} help texts");
}

/// Issue 25: `bench planner` had no `--quiet`: its grid rows went to standard error always.
#[test]
fn bench_planner_is_quiet_with_quiet() {
    let (code, out, err) = sapo(&[
        "bench", "planner", "-M", "3", "--beams", "1", "--tops", "1", "--swaps", "off", "--quiet",
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(err.trim().is_empty(), "stderr with --quiet: {err}");
    assert!(out.contains("greedy"), "{out}");
}
