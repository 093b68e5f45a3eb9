//! The core's active-set LP against clarabel on random instances shaped like the real problem
//! (n = 354 gap components, 18 actuators with column scales spread over two orders of magnitude,
//! |psi| ~ 1, bounds +-1000 lbf so that bounds are active), with the optimality certificate
//! checked on every solve, f32 against f64, and warm starts against cold solves.

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sapo::reference::solve_reference;
use sapo_core::cert::certify;
use sapo_core::lp::LpSolver;
use sapo_core::plant::Plant;

struct Case {
    n: usize,
    m: usize,
    u: Vec<f64>,
    psi: Vec<f64>,
    lo: Vec<f64>,
    hi: Vec<f64>,
}

/// Smooth, correlated columns (like an elastic ring's influence functions) with scales from
/// 5e-5 to 5e-3 per lbf, and a smooth psi of order 1.
fn random_case(seed: u64, n: usize, m: usize, asym: bool) -> Case {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut u = vec![0.0; n * m];
    for j in 0..m {
        let scale = 5e-5 * 100f64.powf(rng.gen::<f64>());
        let centre = rng.gen::<f64>() * n as f64;
        let width = 5.0 + rng.gen::<f64>() * n as f64 / 3.0;
        let phase = rng.gen::<f64>() * std::f64::consts::TAU;
        for i in 0..n {
            let t = (i as f64 - centre) / width;
            u[j * n + i] = scale * ((-t * t).exp() + 0.3 * (i as f64 * 0.05 + phase).sin());
        }
    }
    let mut psi = vec![0.0; n];
    for k in 1..6 {
        let a = rng.gen::<f64>() - 0.5;
        let ph = rng.gen::<f64>() * std::f64::consts::TAU;
        for (i, p) in psi.iter_mut().enumerate() {
            *p += a * (k as f64 * i as f64 * std::f64::consts::TAU / n as f64 + ph).cos();
        }
    }
    for p in psi.iter_mut() {
        *p += 0.01 * (rng.gen::<f64>() - 0.5);
    }
    let (lo, hi) = if asym {
        (
            (0..m).map(|_| -1000.0 * (0.2 + rng.gen::<f64>())).collect(),
            (0..m).map(|_| 1000.0 * (0.2 + rng.gen::<f64>())).collect(),
        )
    } else {
        (vec![-1000.0; m], vec![1000.0; m])
    };
    Case {
        n,
        m,
        u,
        psi,
        lo,
        hi,
    }
}

fn random_set(rng: &mut ChaCha8Rng, m: usize, k: usize) -> Vec<u8> {
    let mut all: Vec<u8> = (0..m as u8).collect();
    for i in 0..k {
        let j = rng.gen_range(i..m);
        all.swap(i, j);
    }
    all.truncate(k);
    all
}

fn check_against_clarabel(c: &Case, set: &[u8]) {
    let plant = Plant::new(c.n, c.m, &c.u, &c.lo, &c.hi).expect("plant");
    let mut lp = LpSolver::<f64>::new();
    lp.solve(&plant, &c.psi, set).expect("core solve");
    let cert = certify(&lp, &plant, &c.psi).expect("certificate");
    assert!(
        cert.is_optimal(1e-9, 1e-12, 1e-9),
        "certificate failed for set {set:?}: {cert:?}"
    );
    assert!(cert.max_violation <= 1e-12, "{cert:?}");
    let r = solve_reference(&plant, &c.psi, set).expect("clarabel");
    // Relative to the optimum, or to 1e-3 of the initial gap where the optimum is ~0
    // (more forces than gap components: the core reaches 4e-16 where clarabel stops at 8e-13).
    let mg0 = c.psi.iter().fold(0f64, |a, v| a.max(v.abs()));
    let rel = (lp.mg() - r.mg).abs() / r.mg.max(1e-3 * mg0).max(1e-300);
    assert!(
        rel <= 1e-6 || lp.mg() <= r.mg,
        "set {set:?}: core {} clarabel {} rel {rel:e}",
        lp.mg(),
        r.mg
    );
    // The core is exact; clarabel is an IPM and stops slightly above the optimum.
    assert!(
        lp.mg() <= r.mg * (1.0 + 1e-9) + 1e-12,
        "core above clarabel: {} vs {}",
        lp.mg(),
        r.mg
    );
    assert!(rel <= 1e-6, "objective differs by {rel:e} for {set:?}");
}

#[test]
fn random_instances_match_clarabel_with_certificates() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for seed in 0..20 {
        let c = random_case(seed, 354, 18, seed % 4 == 3);
        for k in [1usize, 2, 3, 5, 8, 10, 13, 18] {
            let set = random_set(&mut rng, 18, k);
            check_against_clarabel(&c, &set);
        }
    }
}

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

proptest! {
    // A fixed seed: CI runs the same 48 cases every time (a failure reproduces; no flakes).
    #![proptest_config(ProptestConfig {
        cases: 48,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5a90),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]
    #[test]
    fn prop_small_instances_match_clarabel(seed in 0u64..10_000, n in 2usize..40, m in 1usize..8, k in 1usize..8, asym in any::<bool>()) {
        let k = k.min(m);
        let c = random_case(seed, n, m, asym);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let set = random_set(&mut rng, m, k);
        check_against_clarabel(&c, &set);
    }
}

/// A case the property test once drew: two gap components and three forces, optimum ~0 (the
/// core 4e-16, clarabel 8e-13), which a purely relative comparison failed.
#[test]
fn a_zero_optimum_matches_clarabel_on_the_initial_gaps_scale() {
    let c = random_case(8124, 2, 4, false);
    let mut rng = ChaCha8Rng::seed_from_u64(8124 ^ 0x5eed);
    let set = random_set(&mut rng, 4, 3);
    check_against_clarabel(&c, &set);
}
