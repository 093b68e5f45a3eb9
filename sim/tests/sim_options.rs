//! `sim` validates its options and ends quietly on a closed pipe (issue 13, item 3): on main
//! `--dead 99`, `--noise -1` and `-M 0` all exited 0, and `sim ... | true` panicked.
#![allow(clippy::unwrap_used)]

use std::os::unix::process::ExitStatusExt;
use std::process::{Command, Stdio};

/// `sim` run in a scratch folder, never in the package's: a build that writes `--json -` to a
/// file named `-` (as before 3060c51) leaves it there, not in the source tree.
fn sim_cmd() -> Command {
    let dir = std::env::temp_dir().join(format!("sim-test-cwd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_sim"));
    cmd.current_dir(dir);
    cmd
}

/// `(exit code, stderr)` of `sim ARGS` on the built-in model (no network: greedy).
fn sim(args: &[&str]) -> (i32, String) {
    let out = sim_cmd().args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn bad_options_are_refused() {
    for (args, needle) in [
        (&["--dead", "99"][..], "--dead 99"),
        (&["--stuck", "18:100"][..], "--stuck 18"),
        (&["--stuck", "3:inf"][..], "finite"),
        (&["--noise=-1"][..], "--noise -1"),
        (&["--noise", "NaN"][..], "--noise NaN"),
        (&["-M", "0"][..], "-M 0"),
        (&["-M", "19"][..], "-M 19"),
    ] {
        let (code, err) = sim(args);
        assert_eq!(code, 2, "sim {args:?}: exit {code}: {err}");
        assert!(
            err.contains(needle),
            "sim {args:?}: `{needle}` not in {err}"
        );
    }
    // Honoured: the last actuator may be dead.
    let (code, err) = sim(&["-M", "3", "--dead", "17"]);
    assert_eq!(code, 0, "{err}");
}

#[test]
fn a_closed_pipe_ends_sim_quietly() {
    let mut child = sim_cmd()
        .args(["-M", "3"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    // Killed by SIGPIPE (13), as `cat` is, or a clean exit.
    assert!(
        out.status.success() || out.status.signal() == Some(13),
        "{:?}: {err}",
        out.status
    );
}

#[test]
fn json_carries_the_provenance() {
    // On 0c08c59 the sim JSON was a bare list of rows, with nothing naming the data or plant.
    let path = std::env::temp_dir().join(format!("sim-prov-{}.json", std::process::id()));
    let p = path.display().to_string();
    let (code, err) = sim(&["-M", "3", "--json", &p]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let _ = std::fs::remove_file(&path);
    assert_eq!(v["provenance"]["data"], "builtin", "{v}");
    assert_eq!(v["provenance"]["plant"].as_str().unwrap().len(), 16);
    assert_eq!(v["provenance"]["seed"], 1, "{v}");
    assert!(!v["pairs"].as_array().unwrap().is_empty());
}

#[test]
fn json_dash_is_standard_output() {
    // On 0c08c59 `--json -` wrote a file named `-` and the table went to stdout.
    let out = sim_cmd()
        .args(["-M", "3", "--seed", "5", "--json", "-"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["provenance"]["seed"], 5, "{v}");
    assert!(err.contains("mean: MG0"), "the table goes to stderr: {err}");
}

#[test]
fn the_search_options_are_sapo_evals() {
    // One definition (`sapo::args::SearchArgs`) and one validation (the core's): on cfc0f69
    // `sim` took `--check-top 3` and `--swap --swap-top 3` for greedy, which `sapo eval`
    // refuses, and answered `--check-top 20` with a "bad request" per pair and exit 0.
    for (args, needle) in [
        (
            &["--check-top", "3"][..],
            "--check-top does not apply to greedy",
        ),
        (
            &["--swap", "--swap-top", "3"][..],
            "--swap-top does not apply to greedy",
        ),
        (
            &["--seeded", "1", "--swap-top", "3"][..],
            "--swap-top needs --swap",
        ),
        (
            &["--seeded", "1", "--check-top", "20"][..],
            "--check-top 20",
        ),
        (&["--beam", "17"][..], "--beam 17"),
        (&["--deadline-ms", "0"][..], "--deadline-ms 0"),
    ] {
        let (code, err) = sim(args);
        assert_eq!(code, 2, "sim {args:?}: exit {code}: {err}");
        assert!(
            err.contains(needle),
            "sim {args:?}: `{needle}` not in {err}"
        );
    }
}

#[test]
fn an_lp_budget_of_zero_means_no_solve_beyond_the_plain_policy() {
    // On cfc0f69 `sim --search --lp-budget 0` meant no limit (the wire's 0), while `sapo eval`
    // read it as no solve beyond the plain episode (the core's `Some(0)`); the wire now carries
    // `Option<u32>` and both mean the latter.
    let rows = |extra: &[&str]| -> Vec<serde_json::Value> {
        let out = sim_cmd()
            .args(["--seeded", "3", "-M", "5", "--json", "-"])
            .args(extra)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        v["pairs"].as_array().unwrap().clone()
    };
    let key = |r: &serde_json::Value| (r["actuators"].to_string(), r["mg_predicted"].to_string());
    let plain = rows(&[]);
    let zero = rows(&["--search", "--lp-budget", "0"]);
    let search = rows(&["--search"]);
    assert_eq!(zero.len(), plain.len());
    for (z, p) in zero.iter().zip(&plain) {
        assert_eq!(key(z), key(p), "{}", z["name"]);
    }
    // The search itself does find something else on some pair.
    assert!(
        search.iter().zip(&plain).any(|(s, p)| key(s) != key(p)),
        "the default search changed nothing"
    );
}

/// Issue 25: clap takes the doc comments, so rustdoc's link syntax could leak into `--help`
/// (it did in `sapo compare` and `sapo demos`; `host/tests/cli_options.rs` walks every `sapo`
/// subcommand). `sim --help` has none.
#[test]
fn the_help_text_carries_no_rustdoc_link_syntax() {
    let out = sim_cmd().arg("--help").output().unwrap();
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("Usage"), "{text}");
    for bad in ["[`", "`]", "crate::"] {
        assert!(!text.contains(bad), "`{bad}` in sim --help:\n{text}");
    }
}
