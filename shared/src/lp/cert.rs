//! An independent optimality certificate for a solution of the max-gap LP.
//!
//! Given the solver's final working set, the multipliers are recomputed from scratch (Gaussian
//! elimination on `B^T lambda = -e_d` by [`crate::lp::linalg::gauss_solve`], not the solver's
//! running inverse) and checked:
//!
//! - **dual feasibility:** multipliers of real constraints `>= -tol`, free items `~ 0`;
//! - **complementary slackness:** every working-set constraint is tight at the reported point;
//! - **duality gap:** the row multipliers, clipped to `>= 0` and normalised to sum 1, give the
//!   Lagrangian lower bound `L = sum lambda_i sigma_i psi'_i - sum_j |sum_i lambda_i sigma_i a_ij|`,
//!   valid for *any* such weights (minimising over `x` in the box in closed form). The gap
//!   `mg - L` is therefore a rigorous bound on suboptimality (up to round-off in evaluating it).
//!   `L` is clipped to 0 (`f(S) >= 0` always), which certifies an optimum of zero on its own.
//!
//! Tests run this on every solve; the host can run it in production at `O(nk)` cost.

use crate::lp::linalg;
use crate::lp::{Active, LpSolver};
use crate::plant::Plant;
use crate::real::Real;
use crate::{K_MAX, N_MAX};

/// The figures of one certificate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Certificate<T> {
    /// Max gap achieved by the reported forces (recomputed from `psi + U F`).
    pub mg: T,
    /// Lagrangian lower bound on `f(S)`.
    pub dual_bound: T,
    /// `mg - dual_bound` (>= 0 up to round-off).
    pub gap: T,
    /// Smallest multiplier of a real constraint (should be >= 0).
    pub min_multiplier: T,
    /// Largest |multiplier| of a free item (should be ~0).
    pub max_free_multiplier: T,
    /// Largest violation of a working-set constraint at the reported point.
    pub max_active_slack: T,
    /// Largest violation of any constraint (`|delta_i| <= mg`, force bounds).
    pub max_violation: T,
}

impl<T: Real> Certificate<T> {
    /// True when the gap is within `rel` of `mg` (plus `abs`) and the multipliers have the
    /// right signs to `sign_tol`.
    ///
    /// A max gap `mg <= abs` is within `abs` of the optimum whatever the multipliers (`f(S) >= 0`,
    /// the trivial bound below), so the sign test is waived there: at an optimum of zero every
    /// row is active on both sides and the working set's multipliers are as degenerate as can be.
    pub fn is_optimal(&self, rel: T, abs: T, sign_tol: T) -> bool {
        self.gap <= rel * self.mg + abs
            && ((self.min_multiplier >= -sign_tol && self.max_free_multiplier <= sign_tol)
                || self.mg <= abs)
    }
}

/// Certifies the last solution of `lp` for `(plant, psi)`. Returns `None` if the solver holds
/// no solution or its working set is singular.
pub fn certify<T: Real>(lp: &LpSolver<T>, plant: &Plant<T>, psi: &[T]) -> Option<Certificate<T>> {
    if !lp.is_solved() || psi.len() != plant.n() {
        return None;
    }
    let n = plant.n();
    let set = lp.set();
    let k = set.len();
    let kk = k + 1;
    // Recompute delta from the forces.
    let mut delta = [T::ZERO; N_MAX];
    delta[..n].copy_from_slice(psi);
    let mut offset = [T::ZERO; N_MAX]; // psi' = psi + sum c_j U_j
    offset[..n].copy_from_slice(psi);
    for (j, &e) in set.iter().enumerate() {
        let (c, _) = lp.scaling(j);
        let f = lp.force(j);
        for (i, &u) in plant.column(e as usize).iter().enumerate() {
            delta[i] += u * f;
            offset[i] += u * c;
        }
    }
    let mg = delta[..n].iter().fold(T::ZERO, |a, &v| a.max(v.abs()));
    // Violations of all constraints.
    let mut max_violation = T::ZERO;
    for j in 0..k {
        let (lo, hi) = plant.bounds(set[j] as usize);
        let f = lp.force(j);
        max_violation = max_violation.max(lo - f).max(f - hi);
    }
    // Solve B^T lambda = -e_d.
    let work = lp.working_set();
    let mut bt: linalg::Augmented<T> = [[T::ZERO; K_MAX + 1]; K_MAX];
    let mut nrm = [T::ZERO; K_MAX];
    for (a, item) in work.iter().enumerate() {
        lp.normal(plant, *item, &mut nrm);
        for r in 0..kk {
            bt[r][a] = nrm[r];
        }
    }
    bt[k][kk] = -T::ONE;
    let lam = linalg::gauss_solve(&mut bt, kk)?;
    let mut min_multiplier = T::ZERO;
    let mut max_free = T::ZERO;
    let mut max_active_slack = T::ZERO;
    let mut wsum = T::ZERO;
    let mut base = T::ZERO;
    let mut g = [T::ZERO; K_MAX];
    let u = plant.u();
    for (a, item) in work.iter().enumerate() {
        let l = lam[a];
        match *item {
            Active::Free(_) => max_free = max_free.max(l.abs()),
            Active::Row { i, neg } => {
                min_multiplier = min_multiplier.min(l);
                let i = i as usize;
                let s = if neg { -T::ONE } else { T::ONE };
                max_active_slack = max_active_slack.max((mg - s * delta[i]).abs());
                let w = l.max(T::ZERO);
                wsum += w;
                base += w * s * offset[i];
                for (j, gj) in g.iter_mut().enumerate().take(k) {
                    let (_, h) = lp.scaling(j);
                    *gj += w * s * h * u[set[j] as usize * n + i];
                }
            }
            Active::Upper(j) => {
                min_multiplier = min_multiplier.min(l);
                let (c, h) = lp.scaling(j as usize);
                let x = (lp.force(j as usize) - c) / h;
                max_active_slack = max_active_slack.max((T::ONE - x).abs());
            }
            Active::Lower(j) => {
                min_multiplier = min_multiplier.min(l);
                let (c, h) = lp.scaling(j as usize);
                let x = (lp.force(j as usize) - c) / h;
                max_active_slack = max_active_slack.max((T::ONE + x).abs());
            }
        }
    }
    // `f(S) >= 0` (a max of absolute values) is itself a lower bound: the Lagrangian one is
    // clipped to it.
    let dual_bound = if wsum > T::ZERO {
        let l1 = g[..k].iter().fold(T::ZERO, |a, &v| a + v.abs());
        ((base - l1) / wsum).max(T::ZERO)
    } else {
        T::ZERO
    };
    Some(Certificate {
        mg,
        dual_bound,
        gap: mg - dual_bound,
        min_multiplier,
        max_free_multiplier: max_free,
        max_active_slack,
        max_violation,
    })
}
