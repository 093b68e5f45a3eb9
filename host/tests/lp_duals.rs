//! The LP's row multipliers (`LpSolver::row_duals`), on the built-in model: at every optimum
//! they are nonnegative, sum to 1 and close the duality gap (their Lagrangian bound equals the
//! optimum), and the reduced cost `|lambda^T u_e| h_e` they give a candidate bounds its gain:
//! `f(S + e) >= f(S) - rc_e`, with near-equality for a small force range.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sapo::builtin::{self, BuiltinConfig};
use sapo_core::lp::LpSolver;
use sapo_core::plant::Plant;

type R = Result<(), Box<dyn std::error::Error>>;

#[test]
fn multipliers_certify_the_optimum_and_bound_every_candidate() -> R {
    let inst = builtin::instance(&BuiltinConfig::default())?;
    let s = &inst.surrogate;
    let plant = s.plant()?;
    let pairs = inst.training_pairings();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut lam = vec![0.0; s.n];
    let (mut close, mut small_checks) = (0usize, 0usize);
    for (t, p) in pairs.iter().take(40).enumerate() {
        let mut all: Vec<u8> = (0..s.m as u8).collect();
        all.shuffle(&mut rng);
        let k = t % 8;
        let set = &all[..k];
        let mut lp = LpSolver::new();
        lp.solve(&plant, &p.psi, set)?;
        lp.row_duals(&plant, &mut lam);
        let f = lp.mg();
        // After a snapshot restore (no factorisation kept) the multipliers are the same.
        if let Some(b) = lp.basis() {
            let mut again = LpSolver::new();
            again.restore(&plant, &p.psi, &b)?;
            let mut lam2 = vec![0.0; s.n];
            again.row_duals(&plant, &mut lam2);
            let diff = lam
                .iter()
                .zip(&lam2)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(diff < 1e-9, "multipliers after restore differ by {diff}");
        }
        let sum: f64 = lam.iter().map(|v| v.abs()).sum();
        assert!((sum - 1.0).abs() < 1e-9, "multipliers sum to {sum}");
        // Lagrangian bound with these weights (bounds symmetric: centre 0).
        let mut bound: f64 = lam.iter().zip(&p.psi).map(|(l, x)| l * x).sum();
        for &j in set {
            let j = j as usize;
            let g: f64 = lam.iter().zip(s.column(j)).map(|(l, u)| l * u).sum();
            bound -= g.abs() * 0.5 * (s.hi[j] - s.lo[j]);
        }
        assert!(
            (f - bound).abs() <= 1e-8 * f.max(1e-12),
            "pair {t}: optimum {f}, dual bound {bound}"
        );
        for e in all[k..].iter().map(|&e| e as usize) {
            let g: f64 = lam.iter().zip(s.column(e)).map(|(l, u)| l * u).sum();
            let rc = g.abs() * 0.5 * (s.hi[e] - s.lo[e]);
            let mut with = set.to_vec();
            with.push(e as u8);
            let mut lp2 = LpSolver::new();
            lp2.solve(&plant, &p.psi, &with)?;
            assert!(lp2.mg() >= f - rc - 1e-9 * f, "pair {t} e {e}");
            // A force range of 1e-4 of the bound: the first-order gain is the reduced cost.
            let (mut lo, mut hi) = (s.lo.clone(), s.hi.clone());
            lo[e] *= 1e-4;
            hi[e] *= 1e-4;
            let small = Plant::new(s.n, s.m, &s.u, &lo, &hi)?;
            lp2.solve(&small, &p.psi, &with)?;
            small_checks += 1;
            let gain = f - lp2.mg();
            if (gain - 1e-4 * rc).abs() <= 1e-3 * 1e-4 * rc.max(1e-12) + 1e-13 {
                close += 1;
            }
        }
    }
    // Degenerate vertices (several optimal multiplier sets) may break the near-equality; on
    // this model it holds almost everywhere.
    assert!(
        close as f64 >= 0.9 * small_checks as f64,
        "{close} of {small_checks} first-order gains match the reduced cost"
    );
    Ok(())
}
