//! The core's active-set LP against clarabel on random instances shaped like the real problem
//! (n = 354 gap components, 18 actuators with column scales spread over two orders of magnitude,
//! |psi| ~ 1, bounds +-1000 lbf so that bounds are active), with the optimality certificate
//! checked on every solve. The core's own LP tests (warm against cold, f32 against f64, typed
//! errors) are in `shared/tests/lp.rs`; the instance generator is shared with them.

#[path = "../../shared/tests/lp_util/mod.rs"]
mod lp_util;

use lp_util::{random_case, random_set, Case};
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sapo::reference::solve_reference;
use sapo_core::lp::cert::certify;
use sapo_core::lp::LpSolver;
use sapo_core::plant::Plant;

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
