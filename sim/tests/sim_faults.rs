//! The simulated controller loop: exact agreement without faults, resends over a lossy link,
//! and the visible cost of a dead actuator.
#![allow(clippy::unwrap_used)]

use sapo::quant::{calibrate, weight_blob, FloatNet};
use sapo_core::msg::StopRule;
use sapo_core::qnet::Features;
use sim::{run, Fault, SimConfig};

#[test]
fn controller_loop_with_and_without_faults() {
    let inst = sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap();
    let s = &inst.surrogate;
    let net = FloatNet::seeded(s.n, s.m, Features::Paper, (32, 32), 3);
    let blob = weight_blob(
        &net,
        s,
        &calibrate(&net, s, &inst.training_pairings(), 60).unwrap(),
    )
    .unwrap();
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    let pairs = &pairs[..6];
    let base = SimConfig {
        stop: StopRule::Count(6),
        ..SimConfig::default()
    };

    // No faults: the plant does what the controller predicted (f32 vs f64 apply: 1e-4).
    let clean = run(s, Some(&blob), Some(&net), pairs, &base).unwrap();
    for r in &clean {
        assert_eq!(r.status, "ok");
        assert_eq!(r.attempts, 1);
        assert_eq!(r.actuators.len(), 6);
        assert!(
            (r.mg_achieved - r.mg_predicted).abs() <= 1e-4 * r.mg_achieved,
            "{r:?}"
        );
        assert!(r.mg_achieved < 0.2 * r.mg0);
        assert!(r.mg_f32.is_some());
    }

    // Every second frame corrupted: resends, same plans.
    let lossy = run(
        s,
        Some(&blob),
        Some(&net),
        pairs,
        &SimConfig {
            corrupt_every: 2,
            ..base.clone()
        },
    )
    .unwrap();
    assert!(lossy.iter().any(|r| r.attempts > 1));
    for (a, b) in lossy.iter().zip(&clean) {
        assert_eq!(a.status, "ok");
        assert_eq!(a.actuators, b.actuators);
        assert_eq!(a.mg_predicted, b.mg_predicted);
    }

    // A dead actuator the controller keeps choosing: the achieved gap is worse than predicted.
    let j = clean[0].actuators[0] as usize;
    let dead = run(
        s,
        Some(&blob),
        Some(&net),
        pairs,
        &SimConfig {
            fault: Some(Fault::Dead(j)),
            ..base.clone()
        },
    )
    .unwrap();
    assert!(
        dead[0].mg_achieved > 2.0 * dead[0].mg_predicted,
        "{:?}",
        dead[0]
    );

    // Measurement noise: the plan is made on the noisy gap, the achieved MG is close to it.
    let noisy = run(
        s,
        None,
        None,
        pairs,
        &SimConfig {
            noise_std: 1e-3,
            ..base
        },
    )
    .unwrap();
    for r in &noisy {
        assert_eq!(r.status, "ok");
        assert!(r.mg_f32.is_none());
        assert!((r.mg_achieved - r.mg_predicted).abs() < 0.01, "{r:?}");
    }
}
