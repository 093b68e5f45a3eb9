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
