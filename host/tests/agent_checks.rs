//! One checkpoint reader and one set of checks for every command (issue 13, item 1): sidecars
//! and tensors that `export` accepted and `eval` refused (or the other way round), or that
//! panicked, are now bad input (exit code 2) in `export` and `eval` alike; a checkpoint saved
//! by the shared writer is usable without its sidecar; old flat sidecars still load.
#![allow(clippy::unwrap_used)]

mod common;

use candle_core::{DType, Device, Tensor};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// A copy of the committed M = 10 agent in a fresh directory.
fn copy_agent(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sapo-agent-checks-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let to = dir.join("agent.safetensors");
    let from = root().join("models/sapo-rl-m10.safetensors");
    std::fs::copy(&from, &to).unwrap();
    std::fs::copy(
        from.with_extension("safetensors.json"),
        to.with_extension("safetensors.json"),
    )
    .unwrap();
    to
}

fn edit_sidecar(path: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let side = path.with_extension("safetensors.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&side).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&side, v.to_string()).unwrap();
}

fn edit_tensors(path: &Path, f: impl FnOnce(&mut HashMap<String, Tensor>)) {
    let mut t = candle_core::safetensors::load(path, &Device::Cpu).unwrap();
    f(&mut t);
    candle_core::safetensors::save(&t, path).unwrap();
}

/// `(exit code, stderr)` of `sapo ARGS` (`SAPO_BIN` names another build to run the cases
/// against, e.g. one of an older commit to see the defects).
fn sapo(args: &[&str]) -> (i32, String) {
    let out = common::sapo_command().args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn export(data: &Path, agent: &Path) -> (i32, String) {
    let out = agent.with_extension("bin");
    sapo(&[
        "export",
        "--data",
        data.to_str().unwrap(),
        "--agent",
        agent.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ])
}

fn eval(data: &Path, agent: &Path, policy: &str) -> (i32, String) {
    sapo(&[
        "eval",
        "--data",
        data.to_str().unwrap(),
        "--policy",
        policy,
        "--agent",
        agent.to_str().unwrap(),
        "-M",
        "10",
        "--quiet",
    ])
}

/// Both commands refuse the checkpoint as bad input, with `needle` in the message.
fn both_refuse(data: &Path, agent: &Path, needle: &str) {
    for (what, (code, err)) in [
        ("export", export(data, agent)),
        ("eval", eval(data, agent, "sapo-rl")),
    ] {
        assert_eq!(code, 2, "{what} exit code {code}: {err}");
        assert!(err.contains(needle), "{what}: `{needle}` not in: {err}");
        assert!(!err.contains("panicked"), "{what}: {err}");
    }
}

#[test]
fn sidecar_defects_are_refused_by_every_command() {
    let Some(data) = common::data_dir() else {
        return;
    };
    // Format `sapo-agent/2` (export took it).
    let a = copy_agent("format");
    edit_sidecar(&a, |v| v["format"] = "sapo-agent/2".into());
    both_refuse(&data, &a, "sapo-agent/2");
    // Hidden width 0 and 2^63 (export read the width from the tensors and ignored it).
    for (tag, h) in [("h0", 0u64), ("h63", 1u64 << 63)] {
        let a = copy_agent(tag);
        edit_sidecar(&a, |v| v["arch"]["hidden"] = h.into());
        both_refuse(&data, &a, "hidden");
    }
    // No `hyper` (export took it).
    let a = copy_agent("hyper");
    edit_sidecar(&a, |v| {
        v.as_object_mut().unwrap().remove("hyper");
    });
    both_refuse(&data, &a, "hyper");
}

#[test]
fn tensor_defects_are_refused_by_every_command() {
    let Some(data) = common::data_dir() else {
        return;
    };
    // An I32 tensor (converted silently before).
    let a = copy_agent("i32");
    edit_tensors(&a, |t| {
        let b = t["enc1.bias"].to_dtype(DType::I32).unwrap();
        t.insert("enc1.bias".into(), b);
    });
    both_refuse(&data, &a, "dtype");
    // `adv.bias` of shape [1, 0] (export panicked indexing it, exit 101).
    let a = copy_agent("advbias");
    edit_tensors(&a, |t| {
        t.insert(
            "adv.bias".into(),
            Tensor::zeros((1, 0), DType::F32, &Device::Cpu).unwrap(),
        );
    });
    both_refuse(&data, &a, "adv.bias");
    // A NaN weight (eval ran it: exit 0, mean MG 0.016482 instead of 0.013437).
    let a = copy_agent("nan");
    edit_tensors(&a, |t| {
        let w = &t["enc1.weight"];
        let mut v = w.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        v[7] = f32::NAN;
        let back = Tensor::from_vec(v, w.dims(), &Device::Cpu).unwrap();
        t.insert("enc1.weight".into(), back);
    });
    both_refuse(&data, &a, "NaN");
}

#[test]
fn a_sapo_rl_checkpoint_is_not_a_sapo_rees_one() {
    let Some(data) = common::data_dir() else {
        return;
    };
    let a = copy_agent("rees");
    let (code, err) = eval(&data, &a, "sapo-rees");
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("`sapo-rl` checkpoint"), "{err}");
    let (code, err) = eval(&data, &a, "ppo");
    assert_eq!(code, 2, "{err}");
    // The unaltered copy runs.
    let (code, err) = eval(&data, &a, "sapo-rl");
    assert_eq!(code, 0, "{err}");
}

#[test]
fn a_checkpoint_alone_is_usable_and_flat_sidecars_still_load() {
    use sapo::agent::FloatNet;
    use sapo_core::net::qnet::Features;
    let inst = common::builtin_instance();
    let s = &inst.surrogate;
    let net = FloatNet::seeded(s.n, s.m, Features::PaperDuals, (16, 12), 4);
    let dir = std::env::temp_dir().join(format!("sapo-agent-alone-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("net.safetensors");
    net.save(&path).unwrap();
    let side = path.with_extension("safetensors.json");
    let text = std::fs::read_to_string(&side).unwrap();
    assert!(text.contains("\"format\": \"sapo-agent/1\""), "{text}");
    std::fs::remove_file(&side).unwrap();
    assert_eq!(FloatNet::load(&path).unwrap(), net);
    // The plant binding reads the header's copy too, and recording the plant keeps the
    // header and the sidecar the same.
    assert_eq!(sapo::binding::agent_plant(&path).unwrap(), None);
    net.save(&path).unwrap();
    sapo::binding::record_agent_plant(&path, 0x1234).unwrap();
    std::fs::remove_file(&side).unwrap();
    assert_eq!(sapo::binding::agent_plant(&path).unwrap(), Some(0x1234));
    assert_eq!(FloatNet::load(&path).unwrap(), net);
    // The first flat sidecar (no format tag) still loads.
    let old = serde_json::json!({"n": s.n, "m": s.m, "in_dim": 2 * s.n, "hidden": [16, 12],
        "features": "paper+duals", "actuators": 10});
    std::fs::write(&side, old.to_string()).unwrap();
    assert_eq!(FloatNet::load(&path).unwrap(), net);
    // A nested `arch` without the format tag (what export once guessed from) is refused.
    let nested =
        serde_json::json!({"arch": {"n": s.n, "m": s.m, "features": "duals", "hidden": 16}});
    std::fs::write(&side, nested.to_string()).unwrap();
    let err = FloatNet::load(&path).unwrap_err();
    assert!(
        matches!(err, sapo::agent::CheckpointError::Sidecar { .. }),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Issue 25: a checkpoint whose tensors are not the architecture its sidecar describes, or
/// whose sidecar is for another plant size, or whose weights are absurd. Before: `export` wrote
/// a blob from a checkpoint without `val2.bias` or `val1.weight` (exit 0; the value stream is
/// not exported, but a checkpoint without it is not the architecture); a sidecar saying `paper`
/// on the `duals` checkpoint was taken by `eval` and `export` (exit 0, MG 0.0444 instead of
/// 0.0095 on M = 10: the duals weight silently dropped); a sidecar for m = 10 on the m = 18
/// data failed naming no file (`eval`: "policy: model does not match the plant (m)", exit 1);
/// a 3e38 weight passed `export`.
#[test]
fn tensors_sidecar_and_magnitudes_are_checked_against_each_other() {
    let Some(data) = common::data_dir() else {
        return;
    };
    for name in ["val2.bias", "val1.weight"] {
        let a = copy_agent(&name.replace('.', "-"));
        edit_tensors(&a, |t| {
            t.remove(name);
        });
        both_refuse(&data, &a, &format!("tensor `{name}`: missing"));
    }
    let a = copy_agent("paper");
    edit_sidecar(&a, |v| v["arch"]["features"] = "paper".into());
    both_refuse(
        &data,
        &a,
        "tensor `duals.weight`: not a tensor of the architecture",
    );
    let a = copy_agent("m10");
    edit_sidecar(&a, |v| v["arch"]["m"] = 10.into());
    let side = a.with_extension("safetensors.json");
    both_refuse(
        &data,
        &a,
        &format!(
            "{}: the agent is for n = 354, m = 10; the data has n = 354, m = 18",
            side.display()
        ),
    );
    let a = copy_agent("huge");
    edit_tensors(&a, |t| {
        let w = &t["enc2.weight"];
        let mut v = w.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        v[3] = 3e38;
        let back = Tensor::from_vec(v, w.dims(), &Device::Cpu).unwrap();
        t.insert("enc2.weight".into(), back);
    });
    let (code, err) = export(&data, &a);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("tensor `enc2.weight` holds 3e38, beyond the exportable magnitude 1e4"),
        "{err}"
    );
}
