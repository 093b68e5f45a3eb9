//! A model bound to its plant: the committed M = 10 agent was trained on the real data set
//! (its sidecar records plant `fadfdf1309ecd325`); used on the built-in model (plant
//! `30770b1719618bfe`, same n and m) `sapo export` and `sapo eval` refuse it with exit code 2
//! and a message naming both fingerprints, unless `--allow-other-plant`.
#![allow(clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::Command;

const REAL: &str = "fadfdf1309ecd325";
const BUILTIN: &str = "30770b1719618bfe";

fn agent() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../models/sapo-rl-m10.safetensors")
}

fn sapo(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_sapo"))
        .args(args)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_committed_agents_record_the_real_plant_and_the_builtin_plant_differs() {
    let inst = sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap();
    let fp = sapo::agent::plant_fingerprint(&inst.surrogate).unwrap();
    assert_eq!(sapo::binding::hex(fp), BUILTIN);
    for a in ["sapo-rl-m10", "sapo-rl-m5"] {
        let p = agent().with_file_name(format!("{a}.safetensors"));
        assert_eq!(
            sapo::binding::agent_plant(&p).unwrap(),
            Some(u64::from_str_radix(REAL, 16).unwrap()),
            "{a}"
        );
    }
}

#[test]
fn export_and_eval_refuse_an_agent_of_another_plant() {
    let dir = std::env::temp_dir().join(format!("sapo-binding-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let a = agent();
    let a = a.to_str().unwrap();
    let w = dir.join("w.bin");
    let w = w.to_str().unwrap();
    let (code, err) = sapo(&["export", "--agent", a, "--out", w]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains(REAL) && err.contains(BUILTIN), "{err}");
    assert!(!std::path::Path::new(w).exists(), "nothing written");
    let (code, err) = sapo(&[
        "eval", "--policy", "sapo-rl", "--agent", a, "-M", "10", "--quiet",
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains(REAL) && err.contains(BUILTIN), "{err}");
    // Told to: a warning naming both, and the command runs.
    let (code, err) = sapo(&[
        "eval",
        "--policy",
        "sapo-rl",
        "--agent",
        a,
        "-M",
        "10",
        "--quiet",
        "--allow-other-plant",
    ]);
    assert_eq!(code, Some(0), "{err}");
    assert!(err.contains("warning") && err.contains(REAL), "{err}");
    let (code, err) = sapo(&["export", "--agent", a, "--out", w, "--allow-other-plant"]);
    assert_eq!(code, Some(0), "{err}");
    // The blob is bound to the surrogate it was exported for (the built-in one).
    let blob = std::fs::read(w).unwrap();
    let (_, bound) = sapo_core::model::blob::parse_qnet_bound(&blob).unwrap();
    assert_eq!(sapo::binding::hex(bound), BUILTIN);
    std::fs::remove_dir_all(&dir).unwrap();
}
