//! PPO training: it learns (built-in model, and the real data when present), it is
//! deterministic for a seed, and checkpoints round-trip.
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod common;

use sapo::builtin::{instance, BuiltinConfig};
use sapo::ppo::{self, PpoAgent, PpoConfig, PpoError};
use sapo::{Instance, Split};
use std::path::PathBuf;

fn builtin() -> Instance {
    instance(&BuiltinConfig::default()).expect("built-in model")
}

/// A short schedule: `updates` rollouts of 12 x 128 steps.
fn short(updates: u64, seed: u64) -> PpoConfig {
    let cfg = PpoConfig::default();
    PpoConfig {
        seed,
        total_steps: updates * cfg.rollout_size() as u64,
        eval_every_steps: 10 * cfg.rollout_size() as u64,
        ..cfg
    }
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sapo-ppo-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).expect("temp dir");
    d
}

#[test]
fn short_training_on_the_builtin_model_improves_reward_and_gaps() {
    let inst = builtin();
    let mut seen = Vec::new();
    let agent = ppo::train(&inst, &short(40, 7), &mut |p| seen.push(*p)).unwrap();
    let curve = &agent.meta.stats.curve;
    assert_eq!(curve, &seen, "the progress callback sees every curve point");
    assert_eq!(agent.meta.stats.steps, 40 * 1536);
    assert_eq!(curve.first().and_then(|p| p.steps), Some(0));
    assert_eq!(curve.last().and_then(|p| p.steps), Some(40 * 1536));
    assert_eq!(curve.len(), 5, "evaluations at 0, 10, 20, 30, 40 rollouts");
    let (first, last) = (&curve[1], &curve[curve.len() - 1]);
    eprintln!("curve: {curve:#?}");
    // The untrained policy barely moves the gap (mean action ~0.01 -> ~10 lbf).
    let start = &curve[0];
    assert!(
        start.test_rmsg > 0.9 * inst_initial_rmsg(&inst),
        "{start:?}"
    );
    // Rewards rise between the 10th and the 40th rollout, and the deterministic policy
    // removes most of the test gap.
    let (r1, r4) = (first.rollout_reward.unwrap(), last.rollout_reward.unwrap());
    assert!(r4 > r1 + 0.05, "{first:?} -> {last:?}");
    assert!(r4 > 0.5, "{last:?}");
    assert!(
        last.test_rmsg < 0.35 * start.test_rmsg,
        "{start:?} -> {last:?}"
    );
    assert!(last.test_mg < 0.5 * start.test_mg, "{start:?} -> {last:?}");

    // The evaluation helper agrees with the curve's last point and obeys M and the bounds.
    let test = inst.pairs_of(Some(Split::Test));
    let res = ppo::eval_pairs(&agent, &inst, &test).unwrap();
    let (mg, rmsg) = ppo::mean_metrics(&res);
    assert!((mg - last.test_mg).abs() < 1e-12 && (rmsg - last.test_rmsg).abs() < 1e-12);
    for r in &res {
        // The host's evaluation record: the actuators with a force, their forces in order.
        assert!(r.actuators.len() <= 10 && r.forces.len() == r.actuators.len());
        assert!(r.max_force <= 1000.0);
        let again = agent
            .act(&test.iter().find(|p| p.name == r.name).unwrap().psi)
            .unwrap();
        // One pair alone runs through other gemm blocking than the batch: f32 rounding only.
        for (&j, b) in r.actuators.iter().zip(&r.forces) {
            let a = again[j as usize];
            assert!((a - b).abs() <= 1e-5 * 1000.0, "{a} vs {b}");
        }
    }
}

fn inst_initial_rmsg(inst: &Instance) -> f64 {
    let test = inst.pairs_of(Some(Split::Test));
    test.iter()
        .map(|p| sapo::Metrics::of(&p.psi).rmsg)
        .sum::<f64>()
        / test.len() as f64
}

#[test]
fn a_seed_fixes_the_run() {
    let inst = builtin();
    let psi = &inst.pairs_of(Some(Split::Test))[0].psi;
    let a = ppo::train(&inst, &short(2, 3), &mut |_| {}).unwrap();
    let b = ppo::train(&inst, &short(2, 3), &mut |_| {}).unwrap();
    let c = ppo::train(&inst, &short(2, 4), &mut |_| {}).unwrap();
    let fa = a.act(psi).unwrap();
    assert_eq!(fa, b.act(psi).unwrap());
    assert_ne!(fa, c.act(psi).unwrap());
    let strip = |x: &PpoAgent| {
        let mut s = x.meta.stats.clone();
        s.curve.iter_mut().for_each(|p| p.wall_s = 0.0);
        (s.curve, s.steps, s.updates)
    };
    assert_eq!(strip(&a), strip(&b));
}

#[test]
fn checkpoint_round_trip_and_rejection() {
    let inst = builtin();
    let agent = ppo::train(&inst, &short(1, 11), &mut |_| {}).unwrap();
    let dir = scratch("ckpt");
    let path = dir.join("agent.safetensors");
    agent.save(&path).unwrap();
    assert!(ppo::sidecar_path(&path).ends_with("agent.safetensors.json"));
    let back = PpoAgent::load(&path).unwrap();
    assert_eq!(back.meta, agent.meta);
    for p in inst.pairs_of(None) {
        assert_eq!(
            back.act(&p.psi).unwrap(),
            agent.act(&p.psi).unwrap(),
            "{}",
            p.name
        );
    }
    let side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(ppo::sidecar_path(&path)).unwrap()).unwrap();
    assert_eq!(side["format"], "sapo-agent/1");
    assert_eq!(side["method"], "ppo");
    assert_eq!(side["architecture"]["hidden"], serde_json::json!([64, 64]));
    assert_eq!(side["n_actuators"], 10);

    // A sidecar that does not match the tensors.
    let bad = dir.join("bad.safetensors");
    std::fs::copy(&path, &bad).unwrap();
    let mut wrong = side.clone();
    wrong["architecture"]["hidden"] = serde_json::json!([32, 64]);
    std::fs::write(ppo::sidecar_path(&bad), wrong.to_string()).unwrap();
    let e = PpoAgent::load(&bad).unwrap_err();
    assert!(matches!(e, PpoError::Checkpoint(_)) && e.is_input(), "{e}");
    // More actuators than positions.
    let mut wrong = side.clone();
    wrong["n_actuators"] = serde_json::json!(19);
    std::fs::write(ppo::sidecar_path(&bad), wrong.to_string()).unwrap();
    assert!(PpoAgent::load(&bad).unwrap_err().is_input());
    // Another method's sidecar.
    let mut wrong = side.clone();
    wrong["method"] = serde_json::json!("sapo-rl");
    std::fs::write(ppo::sidecar_path(&bad), wrong.to_string()).unwrap();
    assert!(PpoAgent::load(&bad).unwrap_err().is_input());
    // Truncated weights.
    std::fs::write(ppo::sidecar_path(&bad), side.to_string()).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    assert!(PpoAgent::load(&bad).unwrap_err().is_input());
    // No sidecar and a truncated file: nothing to read the metadata from.
    std::fs::remove_file(ppo::sidecar_path(&bad)).unwrap();
    let e = PpoAgent::load(&bad).unwrap_err();
    assert!(matches!(e, PpoError::Checkpoint(_)) && e.is_input(), "{e}");
    // No sidecar beside a whole file: the header's copy of it is used.
    std::fs::copy(&path, &bad).unwrap();
    let alone = PpoAgent::load(&bad).unwrap();
    assert_eq!(alone.meta, agent.meta);
    // Wrong gap length.
    assert!(matches!(
        agent.act(&[0.0; 5]).unwrap_err(),
        PpoError::Shape(_)
    ));
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_settings_are_rejected() {
    let inst = builtin();
    let bad = |f: fn(&mut PpoConfig)| {
        let mut c = short(1, 1);
        f(&mut c);
        ppo::train(&inst, &c, &mut |_| {}).unwrap_err()
    };
    assert!(matches!(
        bad(|c| c.n_actuators = 0),
        PpoError::Config {
            field: "n_actuators",
            ..
        }
    ));
    assert!(matches!(
        bad(|c| c.n_actuators = 19),
        PpoError::Config {
            field: "n_actuators",
            ..
        }
    ));
    assert!(matches!(
        bad(|c| c.minibatch_size = 0),
        PpoError::Config {
            field: "minibatch_size",
            ..
        }
    ));
    assert!(matches!(
        bad(|c| c.lr = -1.0),
        PpoError::Config { field: "lr", .. }
    ));
    assert!(matches!(
        bad(|c| c.total_steps = 0),
        PpoError::Config {
            field: "total_steps",
            ..
        }
    ));
    assert!(matches!(
        bad(|c| c.hidden = vec![]),
        PpoError::Config {
            field: "hidden",
            ..
        }
    ));
    let mut one_shape = builtin();
    let keep = one_shape
        .shapes
        .iter()
        .position(|s| s.split == Split::Train)
        .unwrap();
    let kept = one_shape.shapes[keep].clone();
    one_shape.shapes.retain(|s| s.split == Split::Test);
    one_shape.shapes.push(kept);
    assert!(matches!(
        ppo::train(&one_shape, &short(1, 1), &mut |_| {}).unwrap_err(),
        PpoError::NoTrainingPairs
    ));
}

/// On the real data set (when present): a minute-scale schedule already cuts the test RMSG
/// from 0.55 to under a fifth of it.
#[test]
fn short_training_on_the_real_data() {
    let Some(dir) = common::data_dir() else {
        return;
    };
    let inst = sapo::data::load_dataset(&dir, None).unwrap();
    assert_eq!(inst.training_pairings().len(), 41 * 40);
    let agent = ppo::train(&inst, &short(40, 1), &mut |_| {}).unwrap();
    let curve = &agent.meta.stats.curve;
    eprintln!("curve: {curve:#?}");
    let (start, last) = (&curve[0], &curve[curve.len() - 1]);
    assert!((start.test_rmsg - 0.5547).abs() < 0.02, "{start:?}");
    assert!(last.test_rmsg < 0.2 * start.test_rmsg, "{last:?}");
    assert!(last.rollout_reward.unwrap() > 0.5, "{last:?}");
}
