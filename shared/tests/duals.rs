//! The LP-duals feature (`sapo_core::net::qnet::Features` `duals` variants): the LP's first-order
//! gains ([`LpSolver::first_order_gains`]) against the multipliers of
//! [`LpSolver::row_duals`] and against LP duality itself (`f(S + e) >= f(S) - g_e`, which
//! fails if a multiplier or a sign is wrong), after solves, warm adds and restores; and the
//! term `w r_e` the int8 and f32 policies add to the network's advantage.
#![allow(clippy::unwrap_used)]

mod qnet_util;

use qnet_util::fixture_with_duals;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sapo_core::lp::LpSolver;
use sapo_core::model::blob::parse_qnet;
use sapo_core::net::qnet::Features;
use sapo_core::net::qpolicy::{duals_feature, F32NetPolicy, QNetBuffers, QNetPolicy};
use sapo_core::plan::episode::{EpisodeWorkspace, StepContext};
use sapo_core::plan::policy::Policy;
use sapo_core::plant::Plant;
use sapo_core::M_MAX;

const N: usize = 80;
const M: usize = 12;

/// Smooth overlapping columns with a random ripple, bounds of unequal half-ranges.
fn instance(seed: u64) -> (Vec<f64>, Vec<f64>, Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut u = vec![0f64; N * M];
    for j in 0..M {
        let c = rng.gen_range(0.0..N as f64);
        let w = rng.gen_range(20.0..200.0);
        for i in 0..N {
            let d = i as f64 - c;
            u[j * N + i] = 2e-3 * (-d * d / w).exp() + 2e-4 * rng.gen_range(-1.0..1.0);
        }
    }
    let lo: Vec<f64> = (0..M).map(|_| -rng.gen_range(300.0..1000.0)).collect();
    let hi: Vec<f64> = lo.iter().map(|&l| -l).collect();
    let psi: Vec<f64> = (0..N)
        .map(|i| 0.8 * ((i as f64) * 0.13 + seed as f64).sin() + rng.gen_range(-0.1..0.1))
        .collect();
    (u, lo, hi, psi)
}

/// The gains from `row_duals` (a pass over all n rows, on a copy: it refactors).
fn gains_from_row_duals(lp: &LpSolver<f64>, plant: &Plant<'_, f64>) -> Vec<f64> {
    let mut lam = vec![0.0; N];
    lp.clone().row_duals(plant, &mut lam);
    (0..M)
        .map(|e| {
            let g: f64 = lam.iter().zip(plant.column(e)).map(|(l, u)| l * u).sum();
            let (lo, hi) = plant.bounds(e);
            g.abs() * (hi - lo) / 2.0
        })
        .collect()
}

#[test]
fn gains_equal_the_row_multipliers_and_bound_the_next_lp() {
    let mut checked = 0;
    for seed in 0..20u64 {
        let (u, lo, hi, psi) = instance(seed);
        let plant = Plant::new(N, M, &u, &lo, &hi).unwrap();
        let mut lp = LpSolver::<f64>::new();
        lp.solve(&plant, &psi, &[]).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xD0A1);
        let mut set: Vec<u8> = Vec::new();
        for _step in 0..6 {
            let f = lp.mg();
            let mut g = [0f64; M_MAX];
            assert!(lp.first_order_gains(&plant, &mut g[..M]));
            let want = gains_from_row_duals(&lp, &plant);
            for e in 0..M {
                assert!(
                    (g[e] - want[e]).abs() <= 1e-9 * (1.0 + want[e]),
                    "seed {seed} set {set:?} e {e}: {} vs {}",
                    g[e],
                    want[e]
                );
                if set.contains(&(e as u8)) {
                    continue;
                }
                // LP duality: the multipliers of S are feasible for S + e.
                let mut next = lp.clone();
                next.add(&plant, &psi, e as u8).unwrap();
                assert!(
                    next.mg() >= f - g[e] - 1e-9 * f,
                    "seed {seed} set {set:?} e {e}: f(S+e) {} < f(S) {f} - g {}",
                    next.mg(),
                    g[e]
                );
                checked += 1;
            }
            // Restored from its basis (no factorisation kept), the gains are the same.
            let basis = lp.basis().unwrap();
            let mut again = LpSolver::<f64>::new();
            again.restore(&plant, &psi, &basis).unwrap();
            let mut g2 = [0f64; M_MAX];
            assert!(again.first_order_gains(&plant, &mut g2[..M]));
            for e in 0..M {
                assert!(
                    (g2[e] - g[e]).abs() <= 1e-9 * (1.0 + g[e]),
                    "restore, e {e}"
                );
            }
            let e = loop {
                let e = rng.gen_range(0..M as u8);
                if !set.contains(&e) {
                    break e;
                }
            };
            lp.add(&plant, &psi, e).unwrap();
            set.push(e);
        }
    }
    assert!(checked > 1000, "{checked}");
    // No solution, no gains.
    let (u, lo, hi, _) = instance(0);
    let plant = Plant::new(N, M, &u, &lo, &hi).unwrap();
    let mut g = [1f64; M_MAX];
    assert!(!LpSolver::<f64>::new().first_order_gains(&plant, &mut g[..M]));
    assert!(g[..M].iter().all(|&v| v == 0.0));
}

#[test]
fn the_feature_is_the_gain_over_the_largest_on_the_candidates() {
    let (u, lo, hi, psi) = instance(3);
    let plant = Plant::new(N, M, &u, &lo, &hi).unwrap();
    let mut lp = LpSolver::<f64>::new();
    lp.solve(&plant, &psi, &[2, 7]).unwrap();
    let cand = ((1u32 << M) - 1) & !(1 << 2) & !(1 << 7) & !(1 << 5);
    let mut r = [9f32; M_MAX];
    duals_feature(&plant, &lp, cand, &mut r);
    let mut g = [0f64; M_MAX];
    lp.first_order_gains(&plant, &mut g[..M]);
    let top = (0..M)
        .filter(|&e| cand & (1 << e) != 0)
        .map(|e| g[e])
        .fold(0.0, f64::max);
    assert!(top > 0.0);
    for e in 0..M_MAX {
        if e < M && cand & (1 << e) != 0 {
            assert!((r[e] as f64 - g[e] / top).abs() < 1e-6, "e {e}");
        } else {
            assert_eq!(r[e], 0.0, "e {e} is not a candidate");
        }
    }
    assert_eq!(r.iter().cloned().fold(0.0, f32::max), 1.0);
}

/// Scores of the int8 and f32 policies for one network with and without the duals term.
#[test]
fn both_policies_add_w_times_the_feature_to_the_advantage() {
    let (u, lo, hi, psi) = instance(5);
    let plant = Plant::new(N, M, &u, &lo, &hi).unwrap();
    let w = 0.75f32;
    let with = fixture_with_duals(N, M, 24, 16, Features::PaperDuals, w, 11);
    let without = fixture_with_duals(N, M, 24, 16, Features::Paper, 0.0, 11);
    let (qw, q0) = (
        parse_qnet(&with.blob).unwrap(),
        parse_qnet(&without.blob).unwrap(),
    );
    assert_eq!(qw.duals_weight(), w);
    let mut bw = Box::new(QNetBuffers::<f64>::new());
    let mut b0 = Box::new(QNetBuffers::<f64>::new());
    let mut pw = QNetPolicy::new(qw, &plant, &mut bw).unwrap();
    let mut p0 = QNetPolicy::new(q0, &plant, &mut b0).unwrap();
    let fw = with.weights.net().with_duals_weight(w).unwrap();
    let mut fpw = F32NetPolicy::<f64>::new(fw, N, M, Features::PaperDuals).unwrap();
    let mut fp0 = F32NetPolicy::<f64>::new(without.weights.net(), N, M, Features::Paper).unwrap();
    // A duals weight on a network without the duals features is refused.
    assert!(F32NetPolicy::<f64>::new(fw, N, M, Features::Paper).is_err());
    let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
    ws.reset(&plant, &psi, true).unwrap();
    for (step, &pick) in [4u8, 9, 0, 6].iter().enumerate() {
        let ctx = StepContext {
            plant: &plant,
            psi: &psi,
            state: Some(ws.state()),
            lp: ws.lp(),
            chosen: ws.chosen(),
            step,
        };
        let cand = !ws.chosen() & ((1u32 << M) - 1);
        let mut r = [0f32; M_MAX];
        duals_feature(&plant, ws.lp(), cand, &mut r);
        for (a, b) in [
            (
                &mut pw as &mut dyn Policy<f64>,
                &mut p0 as &mut dyn Policy<f64>,
            ),
            (&mut fpw, &mut fp0),
        ] {
            let (mut sw, mut s0) = ([0f64; M_MAX], [0f64; M_MAX]);
            a.rank(&ctx, &mut sw).unwrap();
            b.rank(&ctx, &mut s0).unwrap();
            for e in 0..M {
                if cand & (1 << e) != 0 {
                    let d = sw[e] - s0[e];
                    assert!(
                        (d - (w * r[e]) as f64).abs() < 1e-6,
                        "step {step} e {e}: {d} vs {}",
                        w * r[e]
                    );
                }
            }
        }
        ws.push(&plant, &psi, pick).unwrap();
    }
}
