//! A checkpoint written in the trainer's tensor layout (safetensors + sidecar) loads, exports
//! and matches the network it came from; shape mismatches are input errors.
#![allow(clippy::unwrap_used)]

mod common;

use sapo::agent::{calibrate, quant_cost, weight_blob, FloatNet};
use sapo_core::model::blob::parse_qnet;
use sapo_core::net::qnet::{Features, QScratch};

#[test]
fn checkpoint_round_trip_and_export() {
    let inst = common::builtin_instance();
    let s = &inst.surrogate;
    let net = FloatNet::seeded(s.n, s.m, Features::PaperDelta, (32, 24), 9);
    let dir = std::env::temp_dir().join(format!("sapo-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("agent.safetensors");
    net.save(&path).unwrap();
    let back = FloatNet::load(&path).unwrap();
    assert_eq!(back, net);
    // A nested `arch` without the trainer's format tag and fields is refused (it was read
    // with guessed fields before; `tests/agent_checks.rs` has the rest).
    let side = serde_json::json!({"arch": {"n": s.n, "m": s.m, "features": "delta", "hidden": 32}, "in_dim": 3 * s.n, "actuators": 8});
    std::fs::write(dir.join("agent.safetensors.json"), side.to_string()).unwrap();
    let err = FloatNet::load(&path).unwrap_err();
    assert!(
        matches!(err, sapo::agent::CheckpointError::Sidecar { .. }),
        "{err}"
    );
    net.save(&path).unwrap();
    // Export and compare the int8 network with the f32 one on calibration-like rows.
    let train = inst.training_pairings();
    let cal = calibrate(&net, s, &train, 50).unwrap();
    assert!(cal.rows() >= 50 * (s.m - 9), "{} rows", cal.rows());
    let blob = weight_blob(&net, s, &cal).unwrap();
    let q = parse_qnet(&blob).unwrap();
    assert_eq!(
        (q.n(), q.m(), q.hidden(), q.features()),
        (s.n, s.m, (32, 24), Features::PaperDelta)
    );
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    let c = quant_cost(&net, &blob, s, &pairs[..5], 5, 1).unwrap();
    assert_eq!(c.steps, 25);
    assert!(c.argmax_agree <= c.steps && c.mean_mg_f32 > 0.0 && c.mean_mg_int8 > 0.0);
    eprintln!(
        "seeded delta net: argmax agreement {}/{}, MG f32 {:.4} int8 {:.4}",
        c.argmax_agree, c.steps, c.mean_mg_f32, c.mean_mg_int8
    );
    // A single-row check against the float network (rows of a real state).
    let fnet = net.net().unwrap();
    let mut sc = QScratch::new();
    let row: Vec<f32> = (0..3 * s.n)
        .map(|i| if i % 7 == 0 { 0.05 } else { -0.01 })
        .collect();
    let a = q.score_row(&row, &mut sc).unwrap();
    let f = fnet.forward(&row, None, None).unwrap();
    assert!((a - f).abs() < 0.05 * (1.0 + f.abs()), "{a} vs {f}");
    // A tensor of the wrong shape is an input error.
    let mut bad = net.clone();
    bad.n = s.n - 2;
    bad.w1.truncate(32 * 3 * (s.n - 2));
    bad.save(&path).unwrap();
    std::fs::write(
        dir.join("agent.safetensors.json"),
        serde_json::json!({"n": s.n, "m": s.m, "features": "paper+delta"}).to_string(),
    )
    .unwrap();
    let err = FloatNet::load(&path).unwrap_err();
    assert!(
        matches!(err, sapo::agent::CheckpointError::Sidecar { .. }),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
