//! The simulated controller loop: exact agreement without faults, resends over a lossy link,
//! and the visible cost of a dead actuator.
#![allow(clippy::unwrap_used)]

use sapo::agent::{calibrate, weight_blob, FloatNet};
use sapo_core::net::qnet::Features;
use sapo_core::wire::msg::StopRule;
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

#[test]
fn the_fault_matrix_detects_dead_and_stuck_actuators_and_re_plans_without_them() {
    let inst = sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap();
    let s = &inst.surrogate;
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    let base = SimConfig {
        stop: StopRule::Count(8),
        ..SimConfig::default()
    };
    // Greedy (no weights): every candidate LP-checked.
    let (rows, runs) = sim::fault_matrix(s, None, &pairs[..10], &base, 5e-4, true).unwrap();
    let by = |c: &str| rows.iter().find(|r| r.case == c).unwrap().clone();
    let (clean, noise, dead, stuck) = (by("clean"), by("noise"), by("dead"), by("stuck"));
    for r in [&clean, &noise, &dead, &stuck] {
        assert_eq!(r.runs, 10, "{r:?}");
        assert_eq!(r.false_alarms, 0, "{r:?}");
    }
    assert_eq!((clean.detected, noise.detected), (0, 0));
    assert_eq!((dead.detected, stuck.detected), (10, 10));
    // Without a fault the closed loop changes nothing.
    assert_eq!(clean.mean_mg_closed, clean.mean_mg_open);
    assert_eq!(noise.mean_mg_closed, noise.mean_mg_open);
    // The re-plan recovers most of what the fault cost, and cannot beat the exact optimum
    // without the faulty actuator.
    for r in [&dead, &stuck] {
        let exact = r.mean_mg_exact.unwrap();
        assert!(r.mean_mg_closed < 0.25 * r.mean_mg_open, "{r:?}");
        assert!(exact <= r.mean_mg_closed * (1.0 + 1e-6), "{r:?}");
        assert!(r.mean_mg_closed <= 3.0 * exact, "{r:?}");
    }
    // The re-plans never use a flagged actuator.
    for r in &runs {
        assert!(r.replan.iter().all(|e| !r.flagged.contains(e)), "{r:?}");
    }
}
