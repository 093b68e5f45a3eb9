//! Removing an actuator from a solved set: `S -> S - {j}` by dual simplex steps from the optimal
//! working set of `S` ([`LpSolver::remove`]).
//!
//! # Why a dual method
//! Adding an actuator keeps the last optimum feasible (its force starts at zero), so the primal
//! method continues from it. Removing one does the opposite: the optimal point of `S` with
//! `F_j = 0` is no vertex of anything and every working-set row loses its tightness, so a
//! primal solve has to start over from a fresh working set (`LpSolver::solve_from`: some 54
//! pivots per removal at M = 10 on the real data, measured). In the dual view the removal is
//! harmless: fixing `x_j` at its zero force adds one constraint, and the working set's
//! multipliers stay dual feasible. One dual pivot brings the fixed constraint into the working
//! set (the dual ratio test says which item leaves), the variable is then eliminated (its row
//! and the fixed item's column of `B^-1` dropped: the inverse of what remains), and dual
//! pivots bring in the most violated rows or bounds until the point is feasible, at which it is
//! optimal. The primal iteration then confirms optimality on a fresh factorisation (and takes
//! any pivot that round-off left), and [`LpSolver::finish_checked`] reports the point as every
//! solve does.
//!
//! # Contract
//! The result is the LP of `S - {j}` solved as [`LpSolver::solve_from`] would solve it (the
//! same optimum; at a degenerate optimum possibly another optimal working set). Any trouble
//! on the dual path (a pivot near round-off, no leaving item, the pivot cap, a zero force
//! outside `j`'s bounds) falls back to `solve_from` from the remaining forces, so a removal is
//! never less robust than the solve it replaces.

use super::linalg;
use super::{add_columns, check_psi_max, Active, LpError, LpSolver, Tol};
use crate::plant::Plant;
use crate::profile::{self, Phase};
use crate::real::Real;
use crate::{K_MAX, M_MAX};

impl<T: Real> LpSolver<T> {
    /// Removes the `j`-th member of the last solved set (position in [`LpSolver::set`]) and
    /// re-solves, warm from the last optimum by dual steps (see the module docs). The
    /// remaining actuators keep their order.
    pub fn remove(&mut self, plant: &Plant<T>, psi: &[T], j: usize) -> Result<(), LpError> {
        let _p = profile::span(Phase::LpSetup);
        if !self.solved || self.n != plant.n() {
            return Err(LpError::NotSolved);
        }
        if j >= self.k {
            return Err(LpError::BadActuator(j as u8));
        }
        // The fallback's start: the remaining forces.
        let mut sub = [0u8; M_MAX];
        let mut forces = [T::ZERO; M_MAX];
        let mut len = 0;
        for i in 0..self.k {
            if i != j {
                sub[len] = self.set[i];
                forces[len] = self.force(i);
                len += 1;
            }
        }
        let pivots = match self.dual_remove(plant, psi, j) {
            Ok(p) => p,
            Err(_) => {
                return self.solve_from(plant, psi, &sub[..len], &forces[..len]);
            }
        };
        // The primal iteration from the dual's optimal working set, freshly factored: it
        // confirms optimality (or finishes what round-off left), and breaks down as any solve.
        let r = (|| {
            // The dual path's incremental residual drifts where the forces left the box on
            // the way: the iteration continues from the residual of the forces themselves.
            self.raw_residual(plant, psi);
            self.d = self.max_abs_residual();
            // In f32 the dual path's vertex is off by the round-off of its detours outside the
            // box (measured on the real data: 5e-5 of the optimum on average, 1e-3 at worst,
            // against 1.5e-5 for a primal solve): the primal iteration then starts afresh at
            // the dual's point, which is nearly optimal, and ends 6e-6 above the f64 optimum on
            // average (4e-5 at worst). In f64 it continues from the dual's working set.
            let f64_like = T::EPSILON < T::from_f64(1e-10);
            if !f64_like || !self.refactor(plant) {
                self.start(plant)?;
            }
            self.iterate_or_restart(plant, psi)?;
            self.finish_checked(plant, psi)
        })();
        self.pivots = self.pivots.saturating_add(pivots);
        match r {
            Ok(()) => Ok(()),
            Err(_) => self.solve_from(plant, psi, &sub[..len], &forces[..len]),
        }
    }

    /// The dual path of [`LpSolver::remove`]: on success the set no longer holds member `j`,
    /// the point is feasible to the ratio test's tolerance and its working set dual feasible;
    /// returns the dual pivots taken. An error leaves the solver to be re-solved from scratch.
    fn dual_remove(&mut self, plant: &Plant<T>, psi: &[T], j: usize) -> Result<u32, LpError> {
        self.solved = false;
        self.psi_inf = check_psi_max(plant, psi)?;
        let (lo, hi) = (self.lo[j], self.hi[j]);
        if !(lo <= T::ZERO && T::ZERO <= hi) {
            return Err(LpError::Singular);
        }
        // The working set's inverse at the current point, in the internal units.
        self.recompute_residual(plant, psi);
        if !self.refactor(plant) {
            return Err(LpError::Singular);
        }
        let tol = Tol::<T>::new();
        let kk = self.k + 1;
        // 1. The fixed constraint `x_j = x0` (zero force) enters: as `x_j <= x0` when the
        //    force is positive, `-x_j <= -x0` when negative.
        let x0 = (-self.cj(j) / self.hj(j)).max(-T::ONE).min(T::ONE);
        let xj = self.x[j];
        let s = if xj > x0 { T::ONE } else { -T::ONE };
        let mut row = [T::ZERO; K_MAX];
        for (o, &v) in row[..kk].iter_mut().zip(&self.binv[j][..kk]) {
            *o = s * v;
        }
        let p = self
            .dual_leaving(&row, tol.pivot)
            .ok_or(LpError::Singular)?;
        let rho = -(xj - x0).abs();
        self.dual_pivot(plant, p, Active::Free(j as u8), &row, rho)?;
        self.x[j] = x0;
        // 2. Eliminate variable j and the fixed item (position p): what remains of `B^-1` is
        //    the inverse of the remaining items on the remaining variables.
        self.eliminate(plant, psi, j, p)?;
        // 3. Dual pivots on the most violated row or bound until the point is feasible.
        let kk = self.k + 1;
        let cap = 4 * kk as u32 + 20;
        let mut pivots = 1u32;
        let mut since = 0usize;
        loop {
            let feas = tol.feas * self.d.max(T::ONE);
            let Some((q, viol)) = self.most_violated(feas) else {
                return Ok(pivots);
            };
            if pivots >= cap {
                return Err(LpError::IterationLimit);
            }
            let row = self.item_row(plant, q);
            let p = self
                .dual_leaving(&row, tol.pivot)
                .ok_or(LpError::Singular)?;
            self.dual_pivot(plant, p, q, &row, -viol)?;
            pivots += 1;
            since += 1;
            if since >= kk {
                if !self.refactor(plant) {
                    return Err(LpError::Singular);
                }
                since = 0;
            }
        }
    }

    /// `n_q^T B^-1` for a constraint `q` (a bound's normal is a unit vector: a row of `B^-1`).
    fn item_row(&self, plant: &Plant<T>, q: Active) -> [T; K_MAX] {
        let kk = self.k + 1;
        match q {
            Active::Row { .. } => {
                let mut nq = [T::ZERO; K_MAX];
                self.normal(plant, q, &mut nq);
                linalg::row_times(&nq, &self.binv, kk)
            }
            Active::Upper(j) | Active::Free(j) | Active::Lower(j) => {
                let neg = matches!(q, Active::Lower(_));
                let mut row = [T::ZERO; K_MAX];
                for (o, &v) in row[..kk].iter_mut().zip(&self.binv[j as usize][..kk]) {
                    *o = if neg { -v } else { v };
                }
                row
            }
        }
    }

    /// The dual ratio test for an entering constraint with `alpha = n_q^T B^-1`: the
    /// working-set position whose multiplier reaches zero first as the entering one grows
    /// (`lambda_a / alpha_a` over `alpha_a > tol`, the largest `alpha` among ties); a free item
    /// with `|alpha_a| > tol` leaves at once (its multiplier is zero). `tol` is relative to
    /// `max |alpha|`. `None` when nothing limits the step (the entering constraint cannot be
    /// met: a breakdown here).
    fn dual_leaving(&self, alpha: &[T; K_MAX], pivot: T) -> Option<usize> {
        let k = self.k;
        let kk = k + 1;
        let amax = alpha[..kk].iter().fold(T::ZERO, |a, &v| a.max(v.abs()));
        let tol = pivot * amax.max(T::ONE);
        let mut best: Option<(usize, T, T)> = None; // (position, ratio, alpha)
        for a in 0..kk {
            let al = alpha[a];
            let ratio = match self.work[a] {
                Active::Free(_) => {
                    if al.abs() > tol {
                        T::ZERO
                    } else {
                        continue;
                    }
                }
                _ => {
                    if al > tol {
                        (-self.binv[k][a]).max(T::ZERO) / al
                    } else {
                        continue;
                    }
                }
            };
            let better = match best {
                None => true,
                Some((_, br, ba)) => ratio < br || (ratio == br && al.abs() > ba),
            };
            if better {
                best = Some((a, ratio, al.abs()));
            }
        }
        best.map(|(a, _, _)| a)
    }

    /// The dual pivot: `q` replaces the item at position `p` (product-form update with the
    /// pivot `alpha[p]`), and the point moves to the new vertex, `z += rho B^-1 e_p` with
    /// `rho = b_q - n_q^T z` (minus the violation): forces, `d` and the residual.
    fn dual_pivot(
        &mut self,
        plant: &Plant<T>,
        p: usize,
        q: Active,
        alpha: &[T; K_MAX],
        rho: T,
    ) -> Result<(), LpError> {
        let k = self.k;
        let kk = k + 1;
        let piv = alpha[p];
        if !(piv.abs() > T::EPSILON * T::from_f64(64.0)) {
            return Err(LpError::Singular);
        }
        {
            let _p = profile::span(Phase::LpUpdate);
            profile::ops(Phase::LpUpdate, 2 * kk * kk);
            linalg::product_form_update(&mut self.binv, alpha, p, piv, kk);
        }
        self.swap_item(p, q);
        let _p = profile::span(Phase::LpDirection);
        profile::ops(Phase::LpDirection, self.n * k);
        let mut sc = [T::ZERO; M_MAX];
        for i in 0..k {
            let dx = rho * self.binv[i][p];
            self.x[i] += dx;
            sc[i] = dx * self.hsj(i);
        }
        self.d += rho * self.binv[k][p];
        let n = self.n;
        add_columns(plant, &self.set[..k], &sc[..k], &mut self.r[..n]);
        Ok(())
    }

    /// Drops variable `j` and the working-set item at position `p` (the fixed item of `j`):
    /// the set, forces and bounds shift down, variable items are renumbered, `B^-1` loses row
    /// `j` and column `p`, and the scale and residual are those of the smaller set.
    fn eliminate(
        &mut self,
        plant: &Plant<T>,
        psi: &[T],
        j: usize,
        p: usize,
    ) -> Result<(), LpError> {
        let k = self.k;
        let kk = k + 1;
        let mut inv = [[T::ZERO; K_MAX]; K_MAX];
        let mut ri = 0;
        for r in 0..kk {
            if r == j {
                continue;
            }
            let mut ci = 0;
            for c in 0..kk {
                if c == p {
                    continue;
                }
                inv[ri][ci] = self.binv[r][c];
                ci += 1;
            }
            ri += 1;
        }
        self.binv = inv;
        let mut wi = 0;
        for a in 0..kk {
            if a == p {
                continue;
            }
            let item = match self.work[a] {
                Active::Upper(v) if v as usize > j => Active::Upper(v - 1),
                Active::Lower(v) if v as usize > j => Active::Lower(v - 1),
                Active::Free(v) if v as usize > j => Active::Free(v - 1),
                Active::Upper(v) | Active::Lower(v) | Active::Free(v) if v as usize == j => {
                    return Err(LpError::Singular);
                }
                it => it,
            };
            self.work[wi] = item;
            wi += 1;
        }
        for i in j..k - 1 {
            self.set[i] = self.set[i + 1];
            self.x[i] = self.x[i + 1];
            self.lo[i] = self.lo[i + 1];
            self.hi[i] = self.hi[i + 1];
        }
        self.k = k - 1;
        let old_inv = self.inv_sigma;
        for i in 0..self.k {
            let (lo, hi) = (self.lo[i], self.hi[i]);
            self.set_bounds(plant, i, lo, hi);
        }
        self.set_scale();
        // The residual of the smaller set (no drift from the removed column), in its units.
        let d_caller = self.d / old_inv;
        self.raw_residual(plant, psi);
        self.d = d_caller * self.inv_sigma;
        if self.inv_sigma != old_inv && !self.refactor(plant) {
            return Err(LpError::Singular);
        }
        Ok(())
    }

    /// `r = (psi + U F) / sigma` at the forces `c_j + h_j x_j` as they are: the dual path
    /// leaves the box, and the clamped forces of `LpSolver::force` would not be its point.
    fn raw_residual(&mut self, plant: &Plant<T>, psi: &[T]) {
        let (n, k, inv) = (self.n, self.k, self.inv_sigma);
        let mut f = [T::ZERO; M_MAX];
        for (j, fj) in f.iter_mut().enumerate().take(k) {
            *fj = (self.cj(j) + self.hj(j) * self.x[j]) * inv;
        }
        for (r, &p) in self.r[..n].iter_mut().zip(&psi[..n]) {
            *r = p * inv;
        }
        add_columns(plant, &self.set[..k], &f[..k], &mut self.r[..n]);
    }

    /// The most violated constraint at the current point beyond `feas`, as `(item,
    /// violation)`: a row side not in the working set with `|r_i| - d`, or a bound `x_j - 1`,
    /// `-1 - x_j` (the dual path leaves the box); `None` when the point is feasible.
    fn most_violated(&self, feas: T) -> Option<(Active, T)> {
        let n = self.n;
        let d = self.d;
        let mut best: Option<(Active, T)> = None;
        let mut bv = feas;
        for (i, (&ri, &fl)) in self.r[..n].iter().zip(&self.row_flags[..n]).enumerate() {
            let a = ri.abs();
            if a - d > bv {
                let neg = ri < T::ZERO;
                let side = if neg { 2 } else { 1 };
                if fl & side == 0 {
                    bv = a - d;
                    best = Some((Active::Row { i: i as u16, neg }, bv));
                }
            }
        }
        for (jj, &xj) in self.x[..self.k].iter().enumerate() {
            if xj - T::ONE > bv {
                bv = xj - T::ONE;
                best = Some((Active::Upper(jj as u8), bv));
            } else if -T::ONE - xj > bv {
                bv = -T::ONE - xj;
                best = Some((Active::Lower(jj as u8), bv));
            }
        }
        best
    }
}
