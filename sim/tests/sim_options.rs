//! `sim` validates its options and ends quietly on a closed pipe (issue 13, item 3): on main
//! `--dead 99`, `--noise -1` and `-M 0` all exited 0, and `sim ... | true` panicked.
#![allow(clippy::unwrap_used)]

use std::os::unix::process::ExitStatusExt;
use std::process::{Command, Stdio};

/// `(exit code, stderr)` of `sim ARGS` on the built-in model (no network: greedy).
fn sim(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sim"))
        .args(args)
        .output()
        .unwrap();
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
    let mut child = Command::new(env!("CARGO_BIN_EXE_sim"))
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
    let out = Command::new(env!("CARGO_BIN_EXE_sim"))
        .args(["-M", "3", "--seed", "5", "--json", "-"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["provenance"]["seed"], 5, "{v}");
    assert!(err.contains("mean: MG0"), "the table goes to stderr: {err}");
}
