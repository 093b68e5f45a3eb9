//! The core's active-set LP on its own (no reference solver): warm starts against cold solves
//! with the optimality certificate on every solve, f32 against f64, and typed errors for bad
//! input. The comparison with clarabel is the host's (`host/tests/lp_reference.rs`).

mod lp_util;

use lp_util::{random_case, random_set};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sapo_core::lp::cert::certify;
use sapo_core::lp::LpSolver;
use sapo_core::plant::Plant;

#[test]
fn warm_start_equals_cold_solve_along_a_sequence() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for seed in 100..110 {
        let c = random_case(seed, 354, 18, false);
        let plant = Plant::new(c.n, c.m, &c.u, &c.lo, &c.hi).expect("plant");
        let order = random_set(&mut rng, 18, 18);
        let mut warm = LpSolver::<f64>::new();
        warm.solve(&plant, &c.psi, &[]).expect("empty");
        assert!((warm.mg() - c.psi.iter().fold(0.0f64, |a, v| a.max(v.abs()))).abs() < 1e-15);
        let mut prev = warm.mg();
        for k in 1..=18 {
            warm.add(&plant, &c.psi, order[k - 1]).expect("warm");
            let mut cold = LpSolver::<f64>::new();
            cold.solve(&plant, &c.psi, &order[..k]).expect("cold");
            let rel = (warm.mg() - cold.mg()).abs() / cold.mg();
            assert!(rel < 1e-9, "k = {k}: warm {} cold {}", warm.mg(), cold.mg());
            assert!(
                warm.mg() <= prev * (1.0 + 1e-12),
                "f(S) must not increase as S grows"
            );
            prev = warm.mg();
            let cert = certify(&warm, &plant, &c.psi).expect("cert");
            assert!(cert.is_optimal(1e-9, 1e-12, 1e-9), "{cert:?}");
        }
    }
}

#[test]
fn f32_agrees_with_f64() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut worst = 0.0f64;
    for seed in 200..215 {
        let c = random_case(seed, 354, 18, false);
        let plant = Plant::new(c.n, c.m, &c.u, &c.lo, &c.hi).expect("plant");
        let u32v: Vec<f32> = c.u.iter().map(|&v| v as f32).collect();
        let psi32: Vec<f32> = c.psi.iter().map(|&v| v as f32).collect();
        let lo32: Vec<f32> = c.lo.iter().map(|&v| v as f32).collect();
        let hi32: Vec<f32> = c.hi.iter().map(|&v| v as f32).collect();
        let plant32 = Plant::new(c.n, c.m, &u32v, &lo32, &hi32).expect("plant32");
        for k in [1usize, 4, 10, 18] {
            let set = random_set(&mut rng, 18, k);
            let mut a = LpSolver::<f64>::new();
            a.solve(&plant, &c.psi, &set).expect("f64");
            let mut b = LpSolver::<f32>::new();
            b.solve(&plant32, &psi32, &set).expect("f32");
            let rel = (a.mg() - b.mg() as f64).abs() / a.mg();
            worst = worst.max(rel);
        }
    }
    assert!(worst < 1e-4, "worst f32/f64 relative difference {worst:e}");
}

#[test]
fn bad_input_is_a_typed_error() {
    let c = random_case(1, 354, 18, false);
    let plant = Plant::new(c.n, c.m, &c.u, &c.lo, &c.hi).expect("plant");
    let mut lp = LpSolver::<f64>::new();
    assert!(
        lp.add(&plant, &c.psi, 0).is_err(),
        "warm start before solve"
    );
    let mut psi = c.psi.clone();
    psi[5] = f64::NAN;
    assert!(lp.solve(&plant, &psi, &[0, 1]).is_err());
    assert!(lp.solve(&plant, &c.psi[..10], &[0]).is_err());
    assert!(lp.solve(&plant, &c.psi, &[0, 0]).is_err());
    assert!(lp.solve(&plant, &c.psi, &[18]).is_err());
}
