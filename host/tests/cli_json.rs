//! `--json -` writes the JSON to standard output (it wrote a file named `-`), every eval JSON
//! carries its provenance (it had none), and an option that does not apply is refused
//! (`--model-seed` with `--data` was ignored). Issue 13, item 4.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::PathBuf;

#[test]
fn eval_json_dash_is_stdout_with_provenance() {
    let dir = std::env::temp_dir().join(format!("sapo-cli-json-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = common::sapo_command()
        .args(["eval", "--policy", "greedy", "-M", "4", "--json", "-"])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(!dir.join("-").exists(), "a file named `-` was written");
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let pairs = v["pairs"].as_array().unwrap();
    assert!(!pairs.is_empty());
    let p = &v["provenance"];
    assert_eq!(p["data"], "builtin");
    assert_eq!(p["model_seed"], 2024);
    assert_eq!(p["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(p["plant"].as_str().unwrap().len(), 16, "{p}");
    // The table went to stderr.
    assert!(String::from_utf8_lossy(&out.stderr).contains("mean"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn eval_json_names_the_agent_and_the_data() {
    let Some(data) = common::data_dir() else {
        return;
    };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let agent = root.join("models/sapo-rl-m10.safetensors");
    let out = common::sapo_command()
        .args([
            "eval", "--policy", "sapo-rl", "-M", "10", "--quiet", "--json", "-",
        ])
        .arg("--data")
        .arg(&data)
        .arg("--agent")
        .arg(&agent)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let p = &v["provenance"];
    assert_eq!(p["data"], data.display().to_string());
    assert_eq!(p["model_seed"], serde_json::Value::Null);
    assert_eq!(p["agent"], agent.display().to_string());
    // The committed agent's sidecar records the plant it was trained on: the same one.
    let side: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(agent.with_extension("safetensors.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(p["plant"], side["plant"]);
    assert_eq!(p["agent_crc64"].as_str().unwrap().len(), 16);
    // --model-seed does not apply to a data set: refused, not ignored.
    let out = common::sapo_command()
        .args(["eval", "--policy", "greedy", "-M", "4", "--model-seed", "7"])
        .arg("--data")
        .arg(&data)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--model-seed"));
}

#[test]
fn rank_json_carries_the_provenance() {
    // On 0c08c59 `sapo rank --json` wrote a bare list of rows.
    let Some(data) = common::data_dir() else {
        return;
    };
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = common::sapo_command()
        .args(["rank", "--json", "-", "--data"])
        .arg(&data)
        .arg(root.join("models/sapo-rl-m10.safetensors"))
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["provenance"]["data"], data.display().to_string(), "{v}");
    assert_eq!(v["provenance"]["plant"].as_str().unwrap().len(), 16);
    assert_eq!(v["agents"].as_array().unwrap().len(), 1);
}
