//! `sim` refuses an agent trained on another plant: the committed M = 10 agent (real data,
//! plant `fadfdf1309ecd325`) on the built-in model (plant `30770b1719618bfe`).
#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn sim_refuses_an_agent_of_another_plant_unless_told() {
    let agent = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../models/sapo-rl-m10.safetensors");
    let out = Command::new(env!("CARGO_BIN_EXE_sim"))
        .arg("--agent")
        .arg(&agent)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("fadfdf1309ecd325") && err.contains("30770b1719618bfe"),
        "{err}"
    );
    let out = Command::new(env!("CARGO_BIN_EXE_sim"))
        .arg("--agent")
        .arg(&agent)
        .arg("--allow-other-plant")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(err.contains("warning"), "{err}");
}
