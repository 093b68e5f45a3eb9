//! The Lutz et al. force environment and GAE on hand-made numbers.
#![allow(clippy::unwrap_used)]

use nalgebra::DMatrix;
use sapo::ppo::env::{reward, rms, select_top_n, ForceEnv, ForceMap};
use sapo::ppo::gae::gae;
use sapo::Surrogate;

/// n = 4, m = 3, column-major U with exactly representable entries.
fn tiny() -> Surrogate {
    Surrogate {
        n: 4,
        m: 3,
        u: vec![
            0.001, 0.0, 0.0005, 0.0, // actuator 0
            0.0, 0.001, 0.0, 0.0, // actuator 1
            0.0, 0.0, 0.001, 0.001, // actuator 2
        ],
        lo: vec![-1000.0; 3],
        hi: vec![1000.0; 3],
    }
}

const PSI: [f64; 4] = [-0.5, 0.2, -1.0, -0.8];

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * (1.0 + b.abs())
}

#[test]
fn top_n_keeps_the_largest_raw_magnitudes() {
    let mut keep = [false; 3];
    select_top_n(&[0.5, -0.2, 0.9], 2, &mut keep);
    assert_eq!(keep, [true, false, true]);
    // Ranked before clipping: 1.5 beats 1.2 although both clip to 1.
    select_top_n(&[1.2, 1.5, -0.3], 1, &mut keep);
    assert_eq!(keep, [false, true, false]);
    // Exact ties keep the lower index.
    select_top_n(&[0.5, -0.5, 0.1], 1, &mut keep);
    assert_eq!(keep, [true, false, false]);
    // NaN ranks last.
    select_top_n(&[f64::NAN, 0.01, -0.02], 2, &mut keep);
    assert_eq!(keep, [false, true, true]);
}

#[test]
fn forces_are_clipped_scaled_and_sparse() {
    let map = ForceMap::new(&[-1000.0; 3], &[1000.0; 3], 2).unwrap();
    let mut f = [9.0; 3];
    map.forces_of(&[0.5, -0.2, 0.9], &mut f);
    assert_eq!(f, [500.0, 0.0, 900.0]);
    map.forces_of(&[1.7, -0.1, -3.0], &mut f);
    assert_eq!(f, [1000.0, 0.0, -1000.0]);
    // Asymmetric bounds scale each sign to its own bound; zero stays zero.
    let asym = ForceMap::new(&[-500.0, -1000.0, -1000.0], &[1000.0, 200.0, 1000.0], 3).unwrap();
    asym.forces_of(&[-0.5, 0.5, 0.0], &mut f);
    assert_eq!(f, [-250.0, 100.0, 0.0]);
    assert!(ForceMap::new(&[-1.0; 3], &[1.0; 3], 0).is_err());
    assert!(ForceMap::new(&[-1.0; 3], &[1.0; 3], 4).is_err());
    assert!(ForceMap::new(&[1.0, -1.0, -1.0], &[2.0, 1.0, 1.0], 1).is_err());
}

#[test]
fn batched_step_gives_the_hand_computed_gaps_and_rewards() {
    let env = ForceEnv::new(&tiny(), 2).unwrap();
    let err0 = rms(&PSI);
    assert!(close(err0, (1.93f64 / 4.0).sqrt()));
    // Three episodes on the same psi: a partial fit, an over-push (reward floor), no force.
    let psi = DMatrix::from_fn(4, 3, |i, _| PSI[i]);
    let actions = [
        0.5, -0.2, 0.9, // keeps 0 and 2: F = (500, 0, 900)
        -1.0, -1.0, -1.0, // keeps 0 and 1 (tie -> lower indices): F = (-1000, -1000, 0)
        0.0, 0.0, 0.0, // zero force
    ];
    let out = env.step(&psi, &[err0; 3], &actions).unwrap();
    assert_eq!(&out.forces[..3], &[500.0, 0.0, 900.0]);
    assert_eq!(&out.forces[3..6], &[-1000.0, -1000.0, 0.0]);
    assert_eq!(&out.forces[6..], &[0.0, 0.0, 0.0]);
    // Episode 0: U F = (0.5, 0, 1.15, 0.9), delta = (0, 0.2, 0.15, 0.1).
    let e0 = (0.0725f64 / 4.0).sqrt();
    assert!(close(out.rmsg[0], e0), "{}", out.rmsg[0]);
    assert!(close(out.rewards[0], 1.0 - e0 / err0));
    assert!(
        close(out.rewards[0], 0.806_183_677_572_351_4),
        "{}",
        out.rewards[0]
    );
    // Episode 1: U F = (-1, -1, -0.5, 0), delta = (-1.5, -0.8, -1.5, -0.8): err 1.2021 >
    // err0 0.6946, reward 1 - 1.7306 = -0.7306 (above the floor of -1).
    let e1 = (5.78f64 / 4.0).sqrt();
    assert!(close(out.rmsg[1], e1));
    assert!(close(out.rewards[1], 1.0 - e1 / err0));
    // Episode 2: nothing changes, reward 0.
    assert!(close(out.rmsg[2], err0));
    assert_eq!(out.rewards[2], 0.0);

    // All three actuators with full negative force: err 1.7593 > 2 err0, reward floored.
    let env3 = ForceEnv::new(&tiny(), 3).unwrap();
    let psi1 = DMatrix::from_column_slice(4, 1, &PSI);
    let out = env3.step(&psi1, &[err0], &[-1.0, -1.0, -1.0]).unwrap();
    assert!(close(out.rmsg[0], (12.38f64 / 4.0).sqrt()));
    assert_eq!(out.rewards[0], -1.0);
    // And the best three-actuator push of episode 0's direction: F = (500, -200, 900).
    let out = env3.step(&psi1, &[err0], &[0.5, -0.2, 0.9]).unwrap();
    assert!(close(out.rmsg[0], (0.0325f64 / 4.0).sqrt()));
}

#[test]
fn step_rejects_mismatched_buffers() {
    let env = ForceEnv::new(&tiny(), 2).unwrap();
    let psi = DMatrix::from_column_slice(4, 1, &PSI);
    assert!(env.step(&psi, &[1.0], &[0.0; 2]).is_err());
    assert!(env.step(&psi, &[1.0, 1.0], &[0.0; 3]).is_err());
    let wrong_n = DMatrix::<f64>::zeros(3, 1);
    assert!(env.step(&wrong_n, &[1.0], &[0.0; 3]).is_err());
}

#[test]
fn reward_formula_edges() {
    assert_eq!(reward(0.0, 2.0), 1.0);
    assert_eq!(reward(1.0, 2.0), 0.5);
    assert_eq!(reward(5.0, 2.0), -1.0);
    assert_eq!(reward(0.0, 0.0), 0.0);
    assert_eq!(reward(0.1, 0.0), -1.0);
    assert_eq!(rms(&[]), 0.0);
    assert_eq!(rms(&[3.0, -4.0]), (12.5f64).sqrt());
}

#[test]
fn gae_on_a_known_sequence() {
    // One environment, T = 3, episode ends at the last step (bootstrap value ignored).
    let g = gae(
        &[1.0, 2.0, 3.0],
        &[0.5, 1.0, 1.5],
        &[false, false, true],
        &[10.0],
        0.9,
        0.8,
    )
    .unwrap();
    // delta = (1.4, 2.35, 1.5); A2 = 1.5, A1 = 2.35 + 0.72 * 1.5, A0 = 1.4 + 0.72 * A1.
    let want = [1.4 + 0.72 * 3.43, 3.43, 1.5];
    for (a, w) in g.advantages.iter().zip(want) {
        assert!(close(*a, w), "{a} vs {w}");
    }
    for ((r, a), v) in g.returns.iter().zip(&g.advantages).zip([0.5, 1.0, 1.5]) {
        assert!(close(*r, a + v));
    }

    // Not terminated: the last value bootstraps. delta2 = 3 + 0.9 * 10 - 1.5 = 10.5.
    let g = gae(
        &[1.0, 2.0, 3.0],
        &[0.5, 1.0, 1.5],
        &[false; 3],
        &[10.0],
        0.9,
        0.8,
    )
    .unwrap();
    assert!(close(g.advantages[2], 10.5));
    assert!(close(g.advantages[1], 2.35 + 0.72 * 10.5));

    // Two environments interleaved (index t * 2 + e); env 1 ends at t = 0 so t = 0 does not
    // see t = 1.
    let g = gae(
        &[1.0, 1.0, 0.0, 2.0],
        &[0.0, 0.5, 0.0, 0.25],
        &[false, true, true, true],
        &[7.0, 7.0],
        1.0,
        1.0,
    )
    .unwrap();
    assert!(close(g.advantages[0], 1.0)); // 1 + 0 - 0 + 0 (env 0, t = 1: r 0, V 0)
    assert!(close(g.advantages[1], 0.5)); // 1 - 0.5, cut
    assert!(close(g.advantages[3], 1.75)); // 2 - 0.25

    // One-step episodes (the force environment): A = r - V.
    let g = gae(
        &[0.3, 0.9],
        &[0.1, 0.4],
        &[true, true],
        &[0.0, 0.0],
        0.99,
        0.95,
    )
    .unwrap();
    assert!(close(g.advantages[0], 0.2) && close(g.advantages[1], 0.5));

    assert!(gae(&[1.0; 3], &[0.0; 3], &[true; 3], &[0.0, 0.0], 1.0, 1.0).is_err());
    assert!(gae(&[1.0; 2], &[0.0; 3], &[true; 2], &[0.0], 1.0, 1.0).is_err());
}
