//! The max-gap force LP (eq. 6 of the SAPO-RL paper) for a set `S` of actuators:
//!
//! ```text
//!   f(S) = min_{F_S, d} d   s.t.  -d <= psi_i + (U_S F_S)_i <= d  (i = 0..n),  lo_j <= F_j <= hi_j
//! ```
//!
//! # Method
//! A bounded primal active-set (simplex) method on the `k + 1 <= 19` variables `z = (x, d)`, where
//! `x_j` is the force of the `j`-th chosen actuator scaled to `[-1, 1]`
//! (`F_j = c_j + h_j x_j`, `c_j = (lo_j + hi_j)/2`, `h_j = (hi_j - lo_j)/2`): the columns of `U`
//! differ by two orders of magnitude, the scaled columns `a_j = h_j U_j` do not, so `f32` stays
//! well-conditioned. The 2n row constraints `sigma (psi + A x)_i - d <= 0` (`sigma = +-1`) and the
//! bounds `+-x_j <= 1` are never formed as a matrix: only the working set is.
//!
//! - **Working set:** exactly `k + 1` items, each an active row (with its sign), an active bound,
//!   or a *free* item that pins a variable at its current value (not a real constraint: its
//!   multiplier must be zero at the optimum, either sign may leave). The `(k+1) x (k+1)` matrix `B`
//!   of their normals is kept as an explicit inverse, updated by a rank-one (product form) update
//!   per pivot and refactored (Gauss-Jordan, partial pivoting) every `k + 1` pivots; both dense
//!   kernels are in [`crate::lp::linalg`].
//! - **Pivot:** multipliers `lambda = -B^-T e_d` (the `d` row of `B^-1`); the item with the most
//!   negative multiplier (free items: `-|lambda|`) leaves; the direction is the matching column of
//!   `B^-1`; `w = A p_x` is the only `O(nk)` step; a two-pass Harris ratio test over both signs of
//!   every row (one `w_i` serves both) and the bounds picks the entering item with the largest
//!   pivot among near-ties.
//! - **Start:** every variable pinned by a free item (or its bound if it sits on one) plus the row
//!   of largest `|r_i|`: a feasible vertex of the working-set system from any feasible point.
//!   Cold start: `F = 0`. **Warm start** (`S -> S + {e}`, [`LpSolver::add`]): the previous optimal
//!   point with `F_e = 0` is feasible and the previous working set stays valid; only a free item
//!   for `e` is added, so a few pivots finish the job.
//! - **Anti-cycling:** after `2 (k+1)` pivots without progress the solver refactors and switches to
//!   Bland's rule (smallest index leaves and enters) until progress resumes.
//! - **Scale:** the iteration runs on `psi / sigma` and `A / sigma` for a power of two `sigma`
//!   within a factor 2 of the data's scale `max(|psi|_inf, max_j h_j |U_j|_inf)` (1 when that is
//!   in `[1/16, 16]`, as on the real data), so every tolerance below is relative to the data's
//!   scale: `U` or `psi` scaled by 1e-8..1e8 is solved as well as at scale 1. The scaling is
//!   exact (bit for bit the arithmetic of the unscaled problem) and undone on output: `mg`,
//!   `delta` and the forces are in the caller's units.
//! - **Degeneracy:** a working set that becomes singular (dependent rows in f32, duplicate
//!   columns) is first restarted at the current point (up to 3 times), then *repaired*: the item
//!   that left no pivot for variable `j` is replaced by `j`'s free item and the pivot that made
//!   it singular is not priced again until progress resumes. An optimum of zero (psi in the
//!   range of U, psi = 0: every row active on both sides) is recognised when `d` is within
//!   round-off of the bound `f >= 0`.
//! - **Termination:** optimal when no multiplier has the wrong sign; an iteration cap of
//!   `30 (k+1) + 100` pivots restarts once from the better of the current point and the
//!   least-squares forces, with a fresh working set and thrice the cap; a second failure returns
//!   [`LpError::IterationLimit`] (or [`LpError::Singular`]), never a wrong answer.
//!
//! The reported optimum is recomputed from the final forces (`delta = psi + U F`,
//! `d = max |delta_i|`), so round-off in the iteration cannot produce an infeasible answer.
//! [`crate::lp::cert`] checks optimality independently.
//!
//! **Note:** the solver holds its last solution; cloning it gives a warm start for branching
//! (greedy tries every candidate from the same `S`). It is `~ (n + (k+1)^2) x size_of::<T>()`
//! bytes, all inline: no heap.

//!
//! # This folder
//! The LP and what only it and its checks need: [`linalg`], the dense kernels (dot product,
//! Gaussian elimination, Gauss-Jordan inverse, product-form update) that the solver, the
//! certificate and the projection state ([`crate::plan::state`]) share, and [`cert`], the
//! optimality certificate that checks a solution independently of the solver that found it.
//! Nothing here knows about policies, networks or the link.

pub mod cert;
pub mod linalg;

use crate::lp::linalg::NoPivot;
use crate::plant::{Plant, PlantError};
use crate::profile::{self, Phase};
use crate::real::Real;
use crate::{K_MAX, M_MAX, N_MAX};
use core::fmt;

mod dual;

/// Why a solve failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum LpError {
    /// The plant or `psi` was rejected.
    Plant(PlantError),
    /// An actuator index is `>= m`.
    BadActuator(u8),
    /// The same actuator appears twice in the set.
    DuplicateActuator(u8),
    /// More than [`M_MAX`] actuators.
    TooManyActuators,
    /// [`LpSolver::add`] was called without a previous successful solve on this plant.
    NotSolved,
    /// The working-set matrix became singular (degenerate `U`, e.g. two identical columns).
    Singular,
    /// The pivot cap was reached (cycling or a badly scaled instance).
    IterationLimit,
}

impl fmt::Display for LpError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            LpError::Plant(e) => write!(f, "{e}"),
            LpError::BadActuator(j) => write!(f, "lp: actuator index {j} out of range"),
            LpError::DuplicateActuator(j) => write!(f, "lp: actuator {j} chosen twice"),
            LpError::TooManyActuators => write!(f, "lp: more than {M_MAX} actuators"),
            LpError::NotSolved => write!(f, "lp: warm start requested before any solve"),
            LpError::Singular => write!(f, "lp: singular working set"),
            LpError::IterationLimit => write!(f, "lp: pivot limit reached"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for LpError {}

impl From<PlantError> for LpError {
    fn from(e: PlantError) -> Self {
        LpError::Plant(e)
    }
}

/// Length of the ratio test's short list (see `iterate`); longer lists fall back to a scan.
const RATIO_LIST: usize = 32;

/// `out[i] += sum_j s[j] U[i, set[j]]` (the columns with `s[j] = 0` skipped), added one
/// column after another in set order ([`Real::mul_add4`] takes four per pass over `out`, whose
/// loads and stores they share; the bits are those of single-column passes), so every target
/// computes the same bits.
fn add_columns<T: Real>(plant: &Plant<T>, set: &[u8], s: &[T], out: &mut [T]) {
    let mut cols = [0usize; M_MAX];
    let mut sc = [T::ZERO; M_MAX];
    let mut cnt = 0;
    for (&e, &v) in set.iter().zip(s) {
        if v != T::ZERO {
            cols[cnt] = e as usize;
            sc[cnt] = v;
            cnt += 1;
        }
    }
    let mut j = 0;
    while j + 4 <= cnt {
        let c = [cols[j], cols[j + 1], cols[j + 2], cols[j + 3]].map(|e| plant.column(e));
        T::mul_add4(out, c, [sc[j], sc[j + 1], sc[j + 2], sc[j + 3]]);
        j += 4;
    }
    for k in j..cnt {
        T::mul_add1(out, plant.column(cols[k]), sc[k]);
    }
}

/// [`Plant::check_psi`] (the same errors) and `max |psi_i|`, in one pass.
fn check_psi_max<T: Real>(plant: &Plant<T>, psi: &[T]) -> Result<T, LpError> {
    if psi.len() != plant.n() {
        return Err(PlantError::Length("psi", plant.n(), psi.len()).into());
    }
    let mut m = T::ZERO;
    for (i, &v) in psi.iter().enumerate() {
        if !v.is_finite() {
            return Err(PlantError::NonFinite("psi", i).into());
        }
        m = m.max(v.abs());
    }
    Ok(m)
}

/// Every actuator of `set` exists in `plant` and appears once.
fn check_set<T: Real>(plant: &Plant<T>, set: &[u8]) -> Result<(), LpError> {
    let mut seen: u32 = 0;
    for &e in set {
        if e as usize >= plant.m() {
            return Err(LpError::BadActuator(e));
        }
        if seen & (1 << e) != 0 {
            return Err(LpError::DuplicateActuator(e));
        }
        seen |= 1 << e;
    }
    Ok(())
}

/// One member of the working set. Variable indices are positions in the chosen set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Active {
    /// Row `i` of the gap at its bound: `delta_i = d` (`neg = false`) or `delta_i = -d`.
    Row {
        /// Gap component.
        i: u16,
        /// `true` for the lower side `delta_i = -d`.
        neg: bool,
    },
    /// Variable `j` at its upper force bound.
    Upper(u8),
    /// Variable `j` at its lower force bound.
    Lower(u8),
    /// Variable `j` pinned at its current value (not a constraint).
    Free(u8),
}

impl Active {
    /// A total order used by Bland's rule.
    fn key(self) -> u32 {
        match self {
            Active::Free(j) => j as u32,
            Active::Upper(j) => 64 + 2 * j as u32,
            Active::Lower(j) => 65 + 2 * j as u32,
            Active::Row { i, neg } => 256 + 2 * i as u32 + neg as u32,
        }
    }
}

/// Tolerances of the active-set method, scaled to the precision of `T`.
#[derive(Clone, Copy, Debug)]
struct Tol<T> {
    /// Multiplier sign tolerance.
    dual: T,
    /// Smallest acceptable pivot (rate of slack decrease).
    pivot: T,
    /// Harris feasibility relaxation, relative to `max(1, d)`.
    feas: T,
}

impl<T: Real> Tol<T> {
    fn new() -> Self {
        // The pivot tolerance is relative to the largest rate of the direction; the dual
        // tolerance is absolute on multipliers that sum to 1 over the active rows, so a
        // multiplier of -tol can still improve d by ~tol per unit step: it must sit near the
        // precision of the multipliers themselves (eps x cond(B)), not at DAQP's 1e-6, or f32
        // stops up to 1e-3 relative short of the optimum at d ~ 0.005.
        let e = T::EPSILON;
        let f64_like = e < T::from_f64(1e-10);
        if f64_like {
            Tol {
                dual: T::from_f64(1e-13),
                pivot: T::from_f64(1e-11),
                feas: T::from_f64(1e-14),
            }
        } else {
            Tol {
                dual: T::from_f64(3e-7),
                pivot: T::from_f64(1e-6),
                feas: T::from_f64(1e-7),
            }
        }
    }
}

/// The anti-cycling and breakdown bookkeeping of one `LpSolver::iterate` run.
#[derive(Clone, Copy, Debug)]
struct Progress {
    /// Pivots since `B^-1` was last factored from scratch (`usize::MAX`: refactor at the next
    /// pivot, set when Bland's rule starts).
    since_refactor: usize,
    /// Consecutive pivots without measurable progress.
    stall: usize,
    /// Bland's rule (smallest key leaves and enters) in force.
    bland: bool,
    /// Singular factorisations restarted at the current point; past 3 they are repaired.
    restarts: u32,
    /// Working-set positions whose last pivot out had to be undone by a repair (the item
    /// that entered made the working set singular): not priced again until a pivot makes
    /// progress, so that a multiplier at noise level cannot pivot into the same singular
    /// working set forever.
    blocked: u32,
}

impl Progress {
    /// Anti-cycling after a step of length `t` along `p_d` to the gap `d`: a decrease of the
    /// gap `-t p_d` of at most `1e-9 max(d, 1e-9)` is a stall, and `2 (k+1)` stalls in a row
    /// switch to Bland's rule (which cannot cycle) with a refactorisation at once; any real
    /// decrease ends Bland's rule and unblocks every position.
    #[inline(always)]
    fn note_step<T: Real>(&mut self, t: T, pd: T, d: T, kk: usize) {
        let gain = -(t * pd);
        if gain <= T::from_f64(1e-9) * d.max(T::from_f64(1e-9)) {
            self.stall += 1;
            if self.stall >= 2 * kk && !self.bland {
                self.bland = true;
                self.since_refactor = usize::MAX; // force a refactor after this pivot
            }
        } else {
            self.stall = 0;
            self.bland = false;
            self.blocked = 0;
        }
    }
}

/// The running state of pass 1 of the ratio test (`LpSolver::harris_bound`).
struct Harris<T> {
    /// The relaxed step bound so far.
    tmax: T,
    /// `tmax * loose`: an item with `slack > tl * rate` can neither lower the bound nor be
    /// noted (its `s = slack > 0` exceeds `tmax * rate * loose` up to a rounding far inside
    /// `loose`, and `s + feas` exceeds `tmax * rate`), so it is rejected with one multiply and
    /// one compare; most items are.
    tl: T,
    /// Whether any item has bounded the step.
    have: bool,
    /// Items noted in the short list.
    nc: usize,
    /// The short list overflowed.
    overflow: bool,
    loose: T,
    piv_tol: T,
    feas: T,
}

impl<T: Real> Harris<T> {
    /// One item `(slack, rate)` of pass 1: rates at most `piv_tol` never block; the bound is
    /// `min (max(slack, 0) + feas) / rate` (Harris), and every item whose exact ratio is
    /// within the running bound is noted in `cand`. `(s + feas) / rate < tmax` is tested as
    /// `s + feas < tmax * rate` (rate > 0), so the division runs only when the bound improves
    /// (a few times per pass).
    #[inline(always)]
    fn consider(
        &mut self,
        item: Active,
        slack: T,
        rate: T,
        cand: &mut [(Active, T, T); RATIO_LIST],
    ) {
        if rate > self.piv_tol {
            if self.have && slack > self.tl * rate {
                return;
            }
            let s = slack.max(T::ZERO);
            let lhs = s + self.feas;
            let tr = self.tmax * rate;
            let note = if !self.have || lhs < tr {
                self.tmax = lhs / rate;
                self.tl = self.tmax * self.loose;
                self.have = true;
                true
            } else {
                s <= tr * self.loose
            };
            if note {
                if self.nc < RATIO_LIST {
                    cand[self.nc] = (item, s, rate);
                    self.nc += 1;
                } else {
                    self.overflow = true;
                }
            }
        }
    }
}

/// The max-gap LP solver and its last solution (the warm start for the next solve).
#[derive(Clone, Debug)]
pub struct LpSolver<T: Real> {
    n: usize,
    /// Chosen actuators in order; variable `j` is actuator `set[j]`.
    set: [u8; M_MAX],
    k: usize,
    /// Scaled forces.
    x: [T; M_MAX],
    /// Force bounds per variable (centre `c_j` and half-range `h_j` are computed from them;
    /// the reported forces are clamped to them exactly).
    lo: [T; M_MAX],
    hi: [T; M_MAX],
    /// `max_j h_j max_i |U_ij|`: the largest change of the gap one variable can make.
    col_s: T,
    /// `1 / sigma`, a power of two: `r` and `d` are held divided by `sigma` while iterating.
    inv_sigma: T,
    /// `max |psi_i|` of the last solve.
    psi_inf: T,
    d: T,
    /// Residual `r = psi + U F`.
    r: [T; N_MAX],
    /// Row flags: bit 0 = `+` side in the working set, bit 1 = `-` side.
    row_flags: [u8; N_MAX],
    work: [Active; K_MAX],
    /// `B^-1`, row-major, `(k+1) x (k+1)` used.
    binv: linalg::Mat<T>,
    pivots: u32,
    /// Set by a repair that could not supply the missing pivot.
    repair_failed: bool,
    solved: bool,
    /// Start [`LpSolver::solve_from`] at the clamped least-squares forces instead of zero.
    cold_start: bool,
}

impl<T: Real> Default for LpSolver<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real> LpSolver<T> {
    /// An empty solver.
    pub const fn new_const(zero: T) -> Self {
        LpSolver {
            n: 0,
            set: [0; M_MAX],
            k: 0,
            x: [zero; M_MAX],
            lo: [zero; M_MAX],
            hi: [zero; M_MAX],
            col_s: zero,
            inv_sigma: zero,
            psi_inf: zero,
            d: zero,
            r: [zero; N_MAX],
            row_flags: [0; N_MAX],
            work: [Active::Row { i: 0, neg: false }; K_MAX], // all-zero bytes: a static solver stays in .bss
            binv: [[zero; K_MAX]; K_MAX],
            pivots: 0,
            repair_failed: false,
            solved: false,
            cold_start: false,
        }
    }

    /// An empty solver.
    pub const fn new() -> Self {
        Self::new_const(T::ZERO)
    }

    /// Solves `f(S)` for `set` from scratch (all forces zero at the start).
    ///
    /// ```
    /// use sapo_core::{lp::LpSolver, plant::Plant};
    /// // Two gap components, one actuator that moves both by 1e-3 per lbf.
    /// let u = [1.0e-3f64, 1.0e-3];
    /// let plant = Plant::new(2, 1, &u, &[-1000.0], &[1000.0]).unwrap();
    /// let psi = [-0.5, -0.3];
    /// let mut lp = LpSolver::new();
    /// lp.solve(&plant, &psi, &[0]).unwrap();
    /// // Best force shifts both by +0.4: gaps -0.1 and +0.1.
    /// assert!((lp.mg() - 0.1).abs() < 1e-12);
    /// let mut f = [0.0; 1];
    /// lp.forces_full(&mut f);
    /// assert!((f[0] - 400.0).abs() < 1e-9);
    /// ```
    pub fn solve(&mut self, plant: &Plant<T>, psi: &[T], set: &[u8]) -> Result<(), LpError> {
        self.cold_start = true;
        let r = self.solve_from(plant, psi, set, &[]);
        self.cold_start = false;
        r
    }

    /// Solves `f(S)` starting from the given forces (lbf, one per member of `set`, clamped to
    /// the bounds; missing entries are zero). Any start is feasible, so this is a warm start
    /// whenever a good point is known (e.g. a parent node's solution minus one actuator).
    pub fn solve_from(
        &mut self,
        plant: &Plant<T>,
        psi: &[T],
        set: &[u8],
        forces: &[T],
    ) -> Result<(), LpError> {
        let _p = profile::span(Phase::LpSetup);
        profile::ops(Phase::LpSetup, plant.n() * set.len());
        self.solved = false;
        self.psi_inf = check_psi_max(plant, psi)?;
        if set.len() > M_MAX {
            return Err(LpError::TooManyActuators);
        }
        check_set(plant, set)?;
        let n = plant.n();
        self.n = n;
        self.k = set.len();
        self.set[..self.k].copy_from_slice(set);
        self.r[..n].copy_from_slice(psi);
        for j in 0..self.k {
            let (lo, hi) = plant.bounds(set[j] as usize);
            self.set_bounds(plant, j, lo, hi);
            let f = forces.get(j).copied().unwrap_or(T::ZERO);
            let f = if f.is_finite() {
                f.max(lo).min(hi)
            } else {
                T::ZERO
            };
            self.x[j] = ((f - self.cj(j)) / self.hj(j)).max(-T::ONE).min(T::ONE);
            let fj = self.force(j);
            if fj != T::ZERO {
                for (r, &u) in self.r[..n].iter_mut().zip(plant.column(set[j] as usize)) {
                    *r += u * fj;
                }
            }
        }
        self.set_scale();
        if self.inv_sigma != T::ONE {
            // Exact (a power of two): the same residual in the internal units.
            for r in self.r[..n].iter_mut() {
                *r *= self.inv_sigma;
            }
        }
        // f32 keeps the zero start: from the least-squares point it lands on nearly singular
        // working sets more often (measured: worst f32/f64 gap 2e-3 vs 3e-4 on the real data).
        let f64_like = T::EPSILON < T::from_f64(1e-10);
        if self.cold_start && f64_like && forces.is_empty() && self.k > 0 {
            self.least_squares_start(plant, psi);
        }
        self.start(plant)?;
        self.iterate_or_restart(plant, psi)?;
        self.finish_checked(plant, psi)
    }

    /// Stores the bounds of variable `j` and its column's reach `h_j max |U_j|`.
    fn set_bounds(&mut self, plant: &Plant<T>, j: usize, lo: T, hi: T) {
        let two = T::ONE + T::ONE;
        self.lo[j] = lo;
        self.hi[j] = hi;
        let reach = (hi - lo) / two * plant.column_inf(self.set[j] as usize);
        if j == 0 {
            self.col_s = reach;
        } else {
            self.col_s = self.col_s.max(reach);
        }
    }

    /// Force centre of variable `j`.
    #[inline(always)]
    fn cj(&self, j: usize) -> T {
        (self.lo[j] + self.hi[j]) / (T::ONE + T::ONE)
    }

    /// Force half-range of variable `j`.
    #[inline(always)]
    fn hj(&self, j: usize) -> T {
        (self.hi[j] - self.lo[j]) / (T::ONE + T::ONE)
    }

    /// Half-range of variable `j` in the internal units (`h_j / sigma`).
    #[inline(always)]
    fn hsj(&self, j: usize) -> T {
        self.hj(j) * self.inv_sigma
    }

    /// Chooses the internal unit `sigma`, a power of two within a factor 2 of the data's scale
    /// `S = max(|psi|_inf, max_j h_j |U_j|_inf)`, and the internal half-ranges `h_j / sigma`.
    /// The iteration then runs on `psi / sigma` and `A / sigma`, whose largest entry is near 1,
    /// so its tolerances (absolute on that scale) are relative to the data's: a problem scaled by
    /// 1e8 is solved as the same problem at scale 1. Multiplying by a power of two is exact, so
    /// the iteration's arithmetic is that of the unscaled problem bit for bit (barring
    /// underflow), and `S` in `[1/16, 16]` keeps `sigma = 1` (the tolerances were chosen on data
    /// of that scale; the real data's results are untouched).
    fn set_scale(&mut self) {
        let mut s = self.psi_inf;
        if self.k > 0 {
            s = s.max(self.col_s);
        }
        let two = T::ONE + T::ONE;
        let half = T::ONE / two;
        let mut inv = T::ONE;
        if s > T::from_f64(16.0) {
            // At most 2^-100: representable in f32, far beyond any finite data's scale.
            for _ in 0..100 {
                if s * inv <= two {
                    break;
                }
                inv *= half;
            }
        } else if s > T::ZERO && s < T::from_f64(1.0 / 16.0) {
            for _ in 0..100 {
                if s * inv >= half {
                    break;
                }
                inv *= two;
            }
        }
        self.inv_sigma = inv;
    }

    /// Runs the iteration; on a breakdown (`Singular`, `IterationLimit`) restarts once before
    /// giving up: from the better (smaller max gap) of the current point and the clamped
    /// least-squares forces, with a fresh working set and factorisation and a pivot cap three
    /// times the first. The least-squares point is the optimum itself when `psi` is in the range
    /// of `U`, where the walk over the breakpoints from elsewhere is longest (hundreds of pivots
    /// of decreasing length); any point is a valid start.
    fn iterate_or_restart(&mut self, plant: &Plant<T>, psi: &[T]) -> Result<(), LpError> {
        match self.iterate(plant, psi, 1) {
            Err(LpError::Singular | LpError::IterationLimit) => {
                let first = self.pivots;
                self.recompute_residual(plant, psi);
                let here = self.max_abs_residual();
                let saved = self.x;
                self.least_squares_start(plant, psi);
                if !(self.max_abs_residual() < here) {
                    self.x = saved;
                    self.recompute_residual(plant, psi);
                }
                let from = self.x;
                self.start(plant)?;
                let r = match self.iterate(plant, psi, 3) {
                    Err(LpError::Singular | LpError::IterationLimit) => {
                        let second = self.pivots;
                        self.x = from;
                        let r = self.perturbed_iterate(plant, psi);
                        self.pivots = self.pivots.saturating_add(second);
                        r
                    }
                    r => r,
                };
                self.pivots = self.pivots.saturating_add(first);
                r
            }
            r => r,
        }
    }

    /// The last resort of [`Self::iterate_or_restart`]: iterates on `psi` perturbed by distinct
    /// offsets of at most `32 eps S` (a fixed hash of the row index), from the forces in `x`.
    /// A vertex where many rows tie (equal `|psi_i|`, so many rows reach the max gap at once)
    /// is degenerate, and where the working set's conditioning is beyond `1 / eps` the
    /// multipliers' signs are round-off and the walk can cycle whatever the pivot rule; the
    /// perturbation separates the tied rows, so the vertex is simple (the classic cure of
    /// degeneracy, as the bound shifting of simplex codes). An optimal working set of the
    /// perturbed problem is one of the original for a small enough perturbation; the caller's
    /// [`Self::finish_checked`] evaluates the forces on the original `psi` and snaps them to
    /// that working set's vertex. Measured on the campaign's tied-`|psi|` family in f32: 10 of
    /// 33,338 cold solves reached here, all solved; on the real data it is never reached.
    ///
    /// Never inlined: its `N_MAX` buffer would otherwise be reserved in the frame of every
    /// solve (+1.4 KiB of peak stack on the controller, measured), not only of this rare path.
    #[inline(never)]
    fn perturbed_iterate(&mut self, plant: &Plant<T>, psi: &[T]) -> Result<(), LpError> {
        let n = self.n;
        let mut shifted = [T::ZERO; N_MAX];
        let eta = T::from_f64(64.0) * T::EPSILON * self.psi_inf.max(self.col_s);
        for (i, (p, &v)) in shifted[..n].iter_mut().zip(psi).enumerate() {
            // Knuth's multiplicative hash: 24 well-mixed bits, centred on zero.
            let h = (i as u32).wrapping_mul(0x9E37_79B9) >> 8;
            *p = v + eta * (T::from_f64(h as f64 / 16_777_216.0) - T::from_f64(0.5));
        }
        self.recompute_residual(plant, &shifted[..n]);
        self.start(plant)?;
        self.iterate(plant, &shifted[..n], 3)
    }

    /// Moves the start to the least-squares forces `argmin |psi + A x|_2`, clamped to the box.
    /// The Chebyshev optimum is usually close to it, so the walk over the breakpoints of
    /// `max_i |r_i|` from there is short (about 3x fewer pivots than from zero on the real data).
    /// Any point is a valid start, so a singular Gram matrix just keeps the zero start.
    fn least_squares_start(&mut self, plant: &Plant<T>, psi: &[T]) {
        let k = self.k;
        let n = self.n;
        let mut g: linalg::Augmented<T> = [[T::ZERO; K_MAX + 1]; K_MAX];
        for a in 0..k {
            let ca = plant.column(self.set[a] as usize);
            for b in a..k {
                let cb = plant.column(self.set[b] as usize);
                let v = linalg::dot(ca, cb) * self.hsj(a) * self.hsj(b);
                g[a][b] = v;
                g[b][a] = v;
            }
            // Right-hand side: -A^T r(x = 0), r at the current start.
            g[a][k] = -linalg::dot(ca, &self.r[..n]) * self.hsj(a);
        }
        let Some(dx) = linalg::gauss_solve(&mut g, k) else {
            return;
        };
        if dx[..k].iter().any(|v| !v.is_finite()) {
            return;
        }
        for j in 0..k {
            self.x[j] = (self.x[j] + dx[j]).max(-T::ONE).min(T::ONE);
        }
        self.recompute_residual(plant, psi);
    }

    /// Warm start: adds actuator `e` to the last solved set and re-solves. The previous optimum
    /// with `F_e = 0` is feasible and its working set stays valid.
    pub fn add(&mut self, plant: &Plant<T>, psi: &[T], e: u8) -> Result<(), LpError> {
        let _p = profile::span(Phase::LpSetup);
        profile::ops(Phase::LpSetup, plant.n() * (self.k + 1));
        if !self.solved || self.n != plant.n() {
            return Err(LpError::NotSolved);
        }
        if e as usize >= plant.m() {
            return Err(LpError::BadActuator(e));
        }
        if self.set[..self.k].contains(&e) {
            return Err(LpError::DuplicateActuator(e));
        }
        if self.k >= M_MAX {
            return Err(LpError::TooManyActuators);
        }
        self.psi_inf = check_psi_max(plant, psi)?;
        self.solved = false;
        // The residual is recomputed from psi so that no drift accumulates across warm starts.
        let j = self.k;
        let (lo, hi) = plant.bounds(e as usize);
        self.set[j] = e;
        self.set_bounds(plant, j, lo, hi);
        self.x[j] = (-self.cj(j) / self.hj(j)).max(-T::ONE).min(T::ONE);
        self.k += 1;
        self.set_scale();
        self.recompute_residual(plant, psi);
        // Keep the previous working set; append the free item of the new variable.
        // The old working set (k_old + 1 items) stays at 0..=k_old; the new item goes last.
        self.work[self.k] = Active::Free(j as u8);
        // Rows in the working set must still be active at the new point: the residual is
        // unchanged in exact arithmetic; re-level d to the largest of them to absorb round-off.
        self.d = self.max_abs_residual();
        if !self.refactor(plant) {
            // Fall back to a fresh start at the same point.
            self.start(plant)?;
        }
        self.iterate_or_restart(plant, psi)?;
        self.finish_checked(plant, psi)
    }

    /// The optimal maximum gap `f(S)` of the last solve.
    #[inline]
    pub fn mg(&self) -> T {
        self.d
    }

    /// The chosen actuators, in the order they were added.
    #[inline]
    pub fn set(&self) -> &[u8] {
        &self.set[..self.k]
    }

    /// The gap `delta = psi + U F` at the solution (length n).
    #[inline]
    pub fn delta(&self) -> &[T] {
        &self.r[..self.n]
    }

    /// The force (lbf) of the `j`-th chosen actuator.
    #[inline]
    pub fn force(&self, j: usize) -> T {
        // Clamped: `c + h` can round one ulp past a bound that is not symmetric about zero.
        (self.cj(j) + self.hj(j) * self.x[j])
            .max(self.lo[j])
            .min(self.hi[j])
    }

    /// All forces (lbf) by actuator index into `out` (length >= m); zero for unused actuators.
    pub fn forces_full(&self, out: &mut [T]) {
        for o in out.iter_mut() {
            *o = T::ZERO;
        }
        for j in 0..self.k {
            if let Some(o) = out.get_mut(self.set[j] as usize) {
                *o = self.force(j);
            }
        }
    }

    /// Forces (lbf) in the order of [`LpSolver::set`] into `out` (length >= k).
    pub fn forces_in_order(&self, out: &mut [T]) {
        for (j, o) in out.iter_mut().enumerate().take(self.k) {
            *o = self.force(j);
        }
    }

    /// Pivots taken by the last solve.
    #[inline]
    pub fn pivots(&self) -> u32 {
        self.pivots
    }

    /// Whether the last solve succeeded (its solution is a valid warm start).
    #[inline]
    pub fn is_solved(&self) -> bool {
        self.solved
    }

    /// The final working set (for the certificate).
    pub fn working_set(&self) -> &[Active] {
        &self.work[..self.k + 1]
    }

    /// Scaled half-range `h_j` and centre `c_j` of variable `j` (for the certificate).
    pub fn scaling(&self, j: usize) -> (T, T) {
        (self.cj(j), self.hj(j))
    }

    // ----------------------------------------------------------------------------------------

    /// `r = (psi + U F) / sigma` (the internal units of the iteration).
    fn recompute_residual(&mut self, plant: &Plant<T>, psi: &[T]) {
        self.residual_in(plant, psi, self.inv_sigma);
    }

    /// `r = (psi + U F) inv` for a power of two `inv` (exact scaling).
    fn residual_in(&mut self, plant: &Plant<T>, psi: &[T], inv: T) {
        let n = self.n;
        let mut f = [T::ZERO; M_MAX];
        for (j, fj) in f.iter_mut().enumerate().take(self.k) {
            *fj = self.force(j);
        }
        if inv == T::ONE {
            self.r[..n].copy_from_slice(&psi[..n]);
        } else {
            for (r, &p) in self.r[..n].iter_mut().zip(&psi[..n]) {
                *r = p * inv;
            }
            for v in f[..self.k].iter_mut() {
                *v *= inv;
            }
        }
        add_columns(plant, &self.set[..self.k], &f[..self.k], &mut self.r[..n]);
    }

    fn max_abs_residual(&self) -> T {
        self.r[..self.n]
            .iter()
            .fold(T::ZERO, |a, &v| a.max(v.abs()))
    }

    fn argmax_abs_residual(&self) -> (usize, T) {
        let mut best = 0;
        let mut bv = T::ZERO;
        for (i, &v) in self.r[..self.n].iter().enumerate() {
            let a = v.abs();
            if a > bv {
                bv = a;
                best = i;
            }
        }
        (best, bv)
    }

    /// Working set at the current point: bounds or free items for every variable, plus the row
    /// of largest |r_i|.
    fn start(&mut self, plant: &Plant<T>) -> Result<(), LpError> {
        for j in 0..self.k {
            self.work[j] = if self.x[j] >= T::ONE {
                Active::Upper(j as u8)
            } else if self.x[j] <= -T::ONE {
                Active::Lower(j as u8)
            } else {
                Active::Free(j as u8)
            };
        }
        let (i, v) = self.argmax_abs_residual();
        self.work[self.k] = Active::Row {
            i: i as u16,
            neg: self.r[i] < T::ZERO,
        };
        self.d = v;
        if self.refactor(plant) {
            Ok(())
        } else {
            Err(LpError::Singular)
        }
    }

    /// The normal of a working-set item, as a dense vector of length k + 1.
    pub(crate) fn normal(&self, plant: &Plant<T>, a: Active, out: &mut [T; K_MAX]) {
        let k = self.k;
        for o in out[..=k].iter_mut() {
            *o = T::ZERO;
        }
        match a {
            Active::Row { i, neg } => {
                let i = i as usize;
                let n = self.n;
                let u = plant.u();
                for (j, (o, &e)) in out[..k].iter_mut().zip(&self.set[..k]).enumerate() {
                    let v = self.hsj(j) * u.get(e as usize * n + i).copied().unwrap_or(T::ZERO);
                    *o = if neg { -v } else { v };
                }
                out[k] = -T::ONE;
            }
            Active::Upper(j) | Active::Free(j) => out[j as usize] = T::ONE,
            Active::Lower(j) => out[j as usize] = -T::ONE,
        }
    }

    /// Rebuilds `B^-1` from the working set by Gauss-Jordan with partial pivoting, and the row
    /// flags. Returns `false` if `B` is singular.
    fn refactor(&mut self, plant: &Plant<T>) -> bool {
        self.factor(plant, false)
    }

    /// [`Self::refactor`] that repairs a singular working set instead of failing: where the
    /// elimination finds no pivot for variable `col`, one of the items not yet eliminated (the
    /// one with the largest entry in that column) is replaced by the free item of `col`, and
    /// the factorisation starts over. The current point satisfies the new item (a free item pins
    /// its variable where it is), so the iteration continues from the same point with a
    /// well-conditioned basis. At most `k + 1` repairs; `false` if that does not suffice or the
    /// missing pivot is in the `d` column.
    fn refactor_repair(&mut self, plant: &Plant<T>) -> bool {
        self.repair_failed = false;
        for _ in 0..=self.k + 1 {
            if self.factor(plant, true) {
                return true;
            }
            if self.repair_failed {
                return false;
            }
        }
        false
    }

    /// Gauss-Jordan on the working set's normals; with `repair`, a missing pivot replaces an
    /// item (see [`Self::refactor_repair`]) and returns `false` so that the caller refactors.
    fn factor(&mut self, plant: &Plant<T>, repair: bool) -> bool {
        let kk = self.k + 1;
        let _p = profile::span(Phase::LpRefactor);
        profile::ops(Phase::LpRefactor, 2 * kk * kk * kk);
        let mut a = [[T::ZERO; K_MAX]; K_MAX];
        let mut nrm = [T::ZERO; K_MAX];
        let mut scale = T::ZERO;
        for (row, item) in self.work[..kk].iter().enumerate() {
            self.normal(plant, *item, &mut nrm);
            a[row][..kk].copy_from_slice(&nrm[..kk]);
            for v in &nrm[..kk] {
                scale = scale.max(v.abs());
            }
        }
        for f in self.row_flags[..self.n].iter_mut() {
            *f = 0;
        }
        for item in &self.work[..kk] {
            if let Active::Row { i, neg } = *item {
                self.row_flags[i as usize] |= if neg { 2 } else { 1 };
            }
        }
        let mut inv = [[T::ZERO; K_MAX]; K_MAX];
        for (i, row) in inv.iter_mut().enumerate().take(kk) {
            row[i] = T::ONE;
        }
        let tiny = T::EPSILON * T::from_f64(64.0) * scale.max(T::ONE);
        if let Err(NoPivot { col, row }) = linalg::gauss_jordan_inverse(&mut a, &mut inv, kk, tiny)
        {
            if repair && !self.repair_item(row, col) {
                self.repair_failed = true;
            }
            return false;
        }
        // `inv` is A^-1 where row `row` of A is the normal of work[row]; we need B^-1 with the
        // same convention (B's rows are the normals), so `binv = inv` directly: B^-1 e_a is
        // column a.
        self.binv = inv;
        true
    }

    /// Replaces working-set item `item` by the free item of variable `col` (`col < k`), which
    /// supplies the missing pivot and holds at the current point. Returns `false` for the `d`
    /// column (no row is tight by construction there), which the caller reports as singular.
    fn repair_item(&mut self, item: usize, col: usize) -> bool {
        if col < self.k {
            self.work[item] = Active::Free(col as u8);
            true
        } else {
            false
        }
    }

    /// The active-set iteration from the current point and working set (`B^-1` factored) to an
    /// optimum, in at most `(30 (k+1) + 100) cap_mult` pivots. Each pass runs the phases in
    /// turn: the zero test ([`Self::at_zero`]); pricing ([`Self::price`]), where no leaving
    /// item means optimal once a fresh factorisation confirms it; the direction and its rates
    /// `w = A p_x` ([`Self::direction`]); the ratio test ([`Self::ratio_test`]); the step
    /// ([`Self::step`]); the anti-cycling bookkeeping ([`Progress::note_step`]); and the
    /// working-set and inverse update ([`Self::swap_item`], [`Self::update_inverse`]). A
    /// breakdown is [`LpError::Singular`] or [`LpError::IterationLimit`], for
    /// [`Self::iterate_or_restart`] to restart from. The phases are `#[inline(always)]`: at the
    /// controller's `opt-level = s` some stayed out of line, with the loop's state in memory,
    /// for ~1 % more instructions per episode (measured in QEMU).
    fn iterate(&mut self, plant: &Plant<T>, psi: &[T], cap_mult: u32) -> Result<(), LpError> {
        let tol = Tol::<T>::new();
        let kk = self.k + 1;
        let n = self.n;
        let cap = (30 * kk as u32 + 100) * cap_mult;
        let mut pr = Progress {
            since_refactor: 0,
            stall: 0,
            bland: false,
            restarts: 0,
            blocked: 0,
        };
        self.pivots = 0;
        let mut w = [T::ZERO; N_MAX];
        // Size of the terms of `r = psi + A x` other than `A x` at the current point; see below.
        let psi_inf = self.psi_inf * self.inv_sigma;
        let zero_tol = T::from_f64(8.0) * T::EPSILON;
        loop {
            // An optimum of zero to working precision: `d` is within the round-off of evaluating
            // `r` (8 eps times the size of its terms), or within 16 times the ratio test's own
            // feasibility tolerance, of the lower bound `f >= 0`, so no pivot can improve it
            // measurably (both are far below any real optimum: 1.6e-13 and 1.6e-6 of the data's
            // scale in f64 and f32). Every row is then active on both sides, the most
            // degenerate vertex there is (psi in the range of U, psi = 0), where the pivots
            // otherwise creep towards zero until the cap.
            if self.at_zero(psi_inf, zero_tol, tol.feas) {
                return Ok(());
            }
            // On a restart (`cap_mult > 1`, after a breakdown) the sign tolerance is relative to
            // the largest multiplier, whose round-off (eps cond(B) |lambda|) is what let the
            // first pass cycle on noise.
            let dual_tol = if cap_mult > 1 {
                self.relative_dual_tol(tol.dual)
            } else {
                tol.dual
            };
            let priced = {
                let _p = profile::span(Phase::LpPricing);
                profile::ops(Phase::LpPricing, kk);
                self.price(dual_tol, pr.bland, pr.blocked)
            };
            let Some(leave) = priced else {
                // Confirm optimality on a freshly factored B^-1 (the product-form updates
                // accumulate error in the multipliers).
                if pr.since_refactor == 0 {
                    return Ok(());
                }
                self.refactor_or_recover(plant, psi, &mut pr, None)?;
                continue;
            };
            if self.pivots >= cap {
                return Err(LpError::IterationLimit);
            }
            self.pivots += 1;
            let (p, pd) = {
                let _p = profile::span(Phase::LpDirection);
                profile::ops(Phase::LpDirection, n * self.k);
                self.direction(plant, leave, &mut w)
            };
            let feas = tol.feas * self.d.max(T::ONE);
            let (item, t, piv_tol) = {
                let _p = profile::span(Phase::LpRatio);
                profile::ops(Phase::LpRatio, 2 * (n + self.k));
                let piv_tol = tol.pivot * self.rate_scale(&w[..n], &p, pd);
                let (item, t) = self.ratio_test(&w[..n], pd, &p, piv_tol, feas, pr.bland)?;
                (item, t, piv_tol)
            };
            {
                let _p = profile::span(Phase::LpStep);
                profile::ops(Phase::LpStep, n + self.k);
                self.step(item, t, &p, pd, &w[..n]);
                pr.note_step(t, pd, self.d, kk);
                self.swap_item(leave, item);
            }
            let _p = profile::span(Phase::LpUpdate);
            profile::ops(Phase::LpUpdate, 2 * kk * kk);
            self.update_inverse(plant, psi, leave, item, piv_tol, &mut pr)?;
        }
    }

    /// Pricing: the working-set position that leaves, `None` at an optimum. The multipliers are
    /// `lambda_a = -binv[k][a]` (the `d` row of `B^-1`); a real constraint is wrong-signed at
    /// `lambda_a < -dual_tol`, a free item (not a constraint: its multiplier must vanish) at
    /// `|lambda_a| > dual_tol`. The most negative violation leaves (Dantzig), or under Bland's
    /// rule the violated item of smallest [`Active::key`]; positions in `blocked` (see
    /// [`Progress::blocked`]) are skipped.
    #[inline(always)]
    fn price(&self, dual_tol: T, bland: bool, blocked: u32) -> Option<usize> {
        let k = self.k;
        let mut leave = usize::MAX;
        let mut best = T::ZERO;
        let mut best_key = u32::MAX;
        for a in 0..k + 1 {
            if blocked & (1 << a) != 0 {
                continue;
            }
            let lam = -self.binv[k][a];
            let viol = match self.work[a] {
                Active::Free(_) => -lam.abs(),
                _ => lam,
            };
            if viol < -dual_tol {
                if bland {
                    let key = self.work[a].key();
                    if key < best_key {
                        best_key = key;
                        leave = a;
                    }
                } else if viol < best {
                    best = viol;
                    leave = a;
                }
            }
        }
        if leave == usize::MAX {
            None
        } else {
            Some(leave)
        }
    }

    /// The direction solve for the leaving position `leave`: `p = -B^-1 e_leave` when its
    /// multiplier is negative (the constraint is released towards its feasible side), `+B^-1
    /// e_leave` for a free item with a positive one, read off the column of `B^-1`; returns
    /// `(p, p_d)` and writes the rates of the gap rows `w = A p_x` into `w[..n]`, the only
    /// `O(nk)` step of a pivot (the columns added in set order, [`add_columns`]).
    #[inline(always)]
    fn direction(&self, plant: &Plant<T>, leave: usize, w: &mut [T; N_MAX]) -> ([T; K_MAX], T) {
        let k = self.k;
        let n = self.n;
        let lam = -self.binv[k][leave];
        let sgn = if lam < T::ZERO { -T::ONE } else { T::ONE };
        let mut p = [T::ZERO; K_MAX];
        for r in 0..k + 1 {
            p[r] = sgn * self.binv[r][leave];
        }
        let pd = p[k];
        for v in w[..n].iter_mut() {
            *v = T::ZERO;
        }
        let mut sc = [T::ZERO; M_MAX];
        for j in 0..k {
            sc[j] = p[j] * self.hsj(j);
        }
        add_columns(plant, &self.set[..k], &sc[..k], &mut w[..n]);
        (p, pd)
    }

    /// The scale of the direction's rates, `max(|p_d|, max_i |w_i|, max_j |p_j|)`: the pivot
    /// tolerance is relative to it, so that the ratio test's "too small a rate" means the same
    /// at every step length.
    #[inline(always)]
    fn rate_scale(&self, w: &[T], p: &[T; K_MAX], pd: T) -> T {
        let mut wmax = pd.abs();
        for &v in w {
            wmax = wmax.max(v.abs());
        }
        for &v in &p[..self.k] {
            wmax = wmax.max(v.abs());
        }
        wmax
    }

    /// The ratio test: the item that enters and the step `t` to it, by a two-pass Harris test
    /// over [`Self::ratio_items`] (rates at most `piv_tol` never block). Pass 1
    /// ([`Self::harris_bound`]) finds the relaxed step bound, pass 2
    /// ([`Self::choose_entering`]) the item with the largest rate among those whose exact ratio
    /// is within it (Bland: the smallest ratio, then the smallest key): a larger pivot at a
    /// step a feasibility tolerance away keeps `B` well-conditioned. No blocking item is a
    /// breakdown ([`LpError::Singular`]) rather than an unbounded step.
    #[inline(always)]
    fn ratio_test(
        &self,
        w: &[T],
        pd: T,
        p: &[T; K_MAX],
        piv_tol: T,
        feas: T,
        bland: bool,
    ) -> Result<(Active, T), LpError> {
        let p = &p[..self.k];
        let mut cand = [(Active::Free(0), T::ZERO, T::ZERO); RATIO_LIST];
        let Some((tmax, nc, overflow)) = self.harris_bound(w, pd, p, piv_tol, feas, &mut cand)
        else {
            // Cannot happen for n >= 1 (d decreases, some row side must block); treat as a
            // breakdown rather than trusting an unbounded step.
            return Err(LpError::Singular);
        };
        let list = if overflow { None } else { Some(&cand[..nc]) };
        match self.choose_entering(w, pd, p, piv_tol, tmax, bland, list) {
            Some((item, t, _rate)) => Ok((item, t)),
            None => Err(LpError::Singular),
        }
    }

    /// Pass 1 of the ratio test: the relaxed step bound `tmax = min (max(slack, 0) + feas) /
    /// rate` over the items with `rate > piv_tol` (Harris), or `None` when no item blocks. It
    /// also notes in `cand`, in order, every item whose exact ratio is within the running bound
    /// (a superset of those within the final one), so that pass 2 reads that short list
    /// instead of all 2n rows; returns `(tmax, listed, overflowed)`, and a list that overflows
    /// sends pass 2 back to the full scan (the same choice either way).
    #[inline(always)]
    fn harris_bound(
        &self,
        w: &[T],
        pd: T,
        p: &[T],
        piv_tol: T,
        feas: T,
        cand: &mut [(Active, T, T); RATIO_LIST],
    ) -> Option<(T, usize, bool)> {
        let mut h = Harris {
            tmax: T::ZERO,
            tl: T::ZERO,
            have: false,
            nc: 0,
            overflow: false,
            loose: T::ONE + T::from_f64(16.0) * T::EPSILON,
            piv_tol,
            feas,
        };
        // The rows, each row's two sides at once: a row whose predicted residual at the
        // step bound `tl` is inside the predicted gap, `|r_i + tl w_i| < d + tl p_d`, has
        // both slacks above `tl` times their rates (`slack_+ - tl rate_+ = (d + tl p_d) -
        // (r_i + tl w_i)`, `slack_- - tl rate_- = (d + tl p_d) + (r_i + tl w_i)`), so neither
        // side could lower the bound or be noted (see `Harris::consider`): the scan
        // ([`Real::count_below`]) passes over such rows with one multiply-add and one compare
        // each, and the per-side test runs on the few that remain. The threshold is lowered by
        // `16 eps (d + tl |p_d|)`, more than the rounding of both sides of the comparison, so
        // that a row the per-side test would use is never passed over: the same choices as
        // the per-side test on every row, bit for bit.
        let n = w.len();
        let r = &self.r[..n];
        let flags = &self.row_flags[..n];
        let d = self.d;
        let slack_tol = T::from_f64(16.0) * T::EPSILON;
        let mut dd = T::ZERO;
        let mut i = 0;
        while i < n {
            if h.have {
                i += T::count_below(&r[i..], &w[i..], h.tl, dd);
                if i >= n {
                    break;
                }
            }
            let (ri, wi, fl) = (r[i], w[i], flags[i]);
            let row = i as u16;
            if fl & 1 == 0 {
                h.consider(Active::Row { i: row, neg: false }, d - ri, wi - pd, cand);
            }
            if fl & 2 == 0 {
                h.consider(Active::Row { i: row, neg: true }, d + ri, -wi - pd, cand);
            }
            if h.have {
                dd = (d + h.tl * pd) - slack_tol * (d + h.tl * pd.abs());
            }
            i += 1;
        }
        for (j, (&xj, &pj)) in self.x.iter().zip(p).enumerate() {
            let j = j as u8;
            h.consider(Active::Upper(j), T::ONE - xj, pj, cand);
            h.consider(Active::Lower(j), T::ONE + xj, -pj, cand);
        }
        if h.have {
            Some((h.tmax, h.nc, h.overflow))
        } else {
            None
        }
    }

    /// Pass 2 of the ratio test: among the items with `rate > piv_tol` whose exact ratio
    /// `max(slack, 0) / rate` is within `tmax`, the one with the largest rate (the first of
    /// equals; Bland: the smallest ratio, ties by the smallest key), as `(item, step, rate)`.
    /// Reads pass 1's short list, or with `None` (the list overflowed) every item again.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn choose_entering(
        &self,
        w: &[T],
        pd: T,
        p: &[T],
        piv_tol: T,
        tmax: T,
        bland: bool,
        list: Option<&[(Active, T, T)]>,
    ) -> Option<(Active, T, T)> {
        let mut enter: Option<(Active, T, T)> = None; // (item, step, rate)
        let pick = |item: Active, slack: T, rate: T, enter: &mut Option<(Active, T, T)>| {
            if rate > piv_tol {
                let s = slack.max(T::ZERO);
                let t = s / rate;
                if t <= tmax {
                    let better = match *enter {
                        None => true,
                        Some((it, bt, br)) => {
                            if bland {
                                t < bt || (t == bt && item.key() < it.key())
                            } else {
                                rate > br
                            }
                        }
                    };
                    if better {
                        *enter = Some((item, t, rate));
                    }
                }
            }
        };
        match list {
            Some(cand) => {
                for &(item, slack, rate) in cand {
                    pick(item, slack, rate, &mut enter);
                }
            }
            None => self.ratio_items(w, pd, p, |item, slack, rate| {
                pick(item, slack, rate, &mut enter)
            }),
        }
        enter
    }

    /// The step: `z += t (p, p_d)` (forces, the residual `r += t w` and `d`), skipped at
    /// `t = 0` (a degenerate pivot moves nothing), then an entering bound is set exactly and
    /// every force clamped to its box, so that round-off in `t p` never leaves it.
    #[inline(always)]
    fn step(&mut self, item: Active, t: T, p: &[T; K_MAX], pd: T, w: &[T]) {
        let k = self.k;
        let n = self.n;
        if t > T::ZERO {
            for j in 0..k {
                self.x[j] += t * p[j];
            }
            T::mul_add1(&mut self.r[..n], w, t);
            self.d += t * pd;
        }
        // Snap the entering bound exactly.
        match item {
            Active::Upper(j) => self.x[j as usize] = T::ONE,
            Active::Lower(j) => self.x[j as usize] = -T::ONE,
            _ => {}
        }
        for j in 0..k {
            self.x[j] = self.x[j].max(-T::ONE).min(T::ONE);
        }
    }

    /// Replaces the working-set item at position `leave` by `item`, keeping the row flags (which
    /// sides of which rows are in the working set, read by the ratio test) in step.
    #[inline(always)]
    fn swap_item(&mut self, leave: usize, item: Active) {
        let old = self.work[leave];
        if let Active::Row { i, neg } = old {
            self.row_flags[i as usize] &= !(if neg { 2 } else { 1 });
        }
        if let Active::Row { i, neg } = item {
            self.row_flags[i as usize] |= if neg { 2 } else { 1 };
        }
        self.work[leave] = item;
    }

    /// The inverse after a pivot at position `leave`: the product-form update
    /// ([`Self::product_form`]) while fewer than `k + 1` pivots have run since the last
    /// factorisation (or after Bland's rule forced one) and its pivot is not tiny, else a
    /// fresh factorisation ([`Self::refactor_or_recover`], which blocks `leave` if it has to
    /// repair).
    #[inline(always)]
    fn update_inverse(
        &mut self,
        plant: &Plant<T>,
        psi: &[T],
        leave: usize,
        item: Active,
        piv_tol: T,
        pr: &mut Progress,
    ) -> Result<(), LpError> {
        pr.since_refactor = pr.since_refactor.saturating_add(1);
        if pr.since_refactor < self.k + 1 && self.product_form(plant, leave, item, piv_tol) {
            return Ok(());
        }
        // The residual is not recomputed after a refactorisation: the incremental updates of x
        // and r are consistent with each other and with the working set, and re-levelling
        // either alone (or snapping to the vertex through an ill-conditioned f32 B^-1) was
        // measured to lose more than the drift does; `finish` recomputes r from x.
        self.refactor_or_recover(plant, psi, pr, Some(leave))
    }

    /// The product-form update of `B^-1` for `item` entering at position `leave`
    /// ([`linalg::product_form_update`] with `alpha = n_q^T B^-1 e_leave`). Returns `false`,
    /// leaving `B^-1` as it was, when `|alpha| <= 1e-3 piv_tol` (the update would divide by a
    /// pivot near round-off; the caller refactors instead).
    #[inline(always)]
    fn product_form(&mut self, plant: &Plant<T>, leave: usize, item: Active, piv_tol: T) -> bool {
        let kk = self.k + 1;
        // n_q^T B^-1; a bound or free item's normal is a unit vector, whose product is a row
        // of B^-1 (`0 + x`: the sum's bits, zero's sign included).
        let row = match item {
            Active::Row { .. } => {
                let mut nq = [T::ZERO; K_MAX];
                self.normal(plant, item, &mut nq);
                linalg::row_times(&nq, &self.binv, kk)
            }
            Active::Upper(j) | Active::Free(j) | Active::Lower(j) => {
                let neg = matches!(item, Active::Lower(_));
                let mut row = [T::ZERO; K_MAX];
                for (o, &v) in row[..kk].iter_mut().zip(&self.binv[j as usize][..kk]) {
                    *o = T::ZERO + if neg { -v } else { v };
                }
                row
            }
        };
        let alpha = row[leave];
        if !(alpha.abs() > piv_tol * T::from_f64(1e-3)) {
            return false;
        }
        linalg::product_form_update(&mut self.binv, &row, leave, alpha, kk);
        true
    }

    /// A fresh factorisation of `B^-1`, resetting the count of pivots since one. A singular
    /// working set (nearly dependent rows: adjacent nodes, f32) is restarted at the current
    /// point ([`Self::start`], always nonsingular) up to 3 times per [`Self::iterate`] run, then
    /// repaired ([`Self::refactor_repair`]); after a repair the position `block` (the pivot
    /// that made it singular) is not priced again until progress resumes. A failed repair is
    /// [`LpError::Singular`].
    #[inline(always)]
    fn refactor_or_recover(
        &mut self,
        plant: &Plant<T>,
        psi: &[T],
        pr: &mut Progress,
        block: Option<usize>,
    ) -> Result<(), LpError> {
        if !self.refactor(plant) {
            pr.restarts += 1;
            if pr.restarts > 3 {
                if !self.refactor_repair(plant) {
                    return Err(LpError::Singular);
                }
                if let Some(q) = block {
                    pr.blocked |= 1 << q;
                }
            } else {
                self.recompute_residual(plant, psi);
                self.start(plant)?;
            }
        }
        pr.since_refactor = 0;
        Ok(())
    }

    /// Whether `d` is within round-off of the bound `f >= 0` (see `iterate`). Kept out of line:
    /// the pivot loop's registers are the ratio test's.
    #[inline(never)]
    fn at_zero(&self, psi_inf: T, zero_tol: T, feas: T) -> bool {
        let mut terms = psi_inf;
        let mut xs = T::ZERO;
        for j in 0..self.k {
            xs += self.x[j].abs();
        }
        terms += self.col_s * self.inv_sigma * xs;
        self.d <= (zero_tol * terms).max(T::from_f64(16.0) * feas)
    }

    /// The restart's sign tolerance: `16 dual max(1, max |lambda|)`.
    #[inline(never)]
    fn relative_dual_tol(&self, dual: T) -> T {
        let k = self.k;
        let mut lmax = T::ONE;
        for a in 0..=k {
            lmax = lmax.max(self.binv[k][a].abs());
        }
        dual * T::from_f64(16.0) * lmax
    }

    /// Every item of the ratio test, in its fixed order, as `(item, slack, rate)`: each row not
    /// fully in the working set by index, its `+` side then its `-` side (`delta_i = +-d`;
    /// slack `d -+ r_i`, rate `+-w_i - p_d`), then every variable's upper and lower bound
    /// (bounds in the working set have `p_j = 0`, or `-1` for the leaving one, so the rate
    /// test alone excludes them). Pass 1 and the full scan of pass 2 both read this sequence,
    /// which is what lets pass 2 read pass 1's short list instead.
    #[inline(always)]
    fn ratio_items(&self, w: &[T], pd: T, p: &[T], mut f: impl FnMut(Active, T, T)) {
        for (i, (&fl, (&ri, &wi))) in self.row_flags.iter().zip(self.r.iter().zip(w)).enumerate() {
            let i = i as u16;
            if fl & 1 == 0 {
                f(Active::Row { i, neg: false }, self.d - ri, wi - pd);
            }
            if fl & 2 == 0 {
                f(Active::Row { i, neg: true }, self.d + ri, -wi - pd);
            }
        }
        for (j, (&xj, &pj)) in self.x.iter().zip(p).enumerate() {
            let j = j as u8;
            f(Active::Upper(j), T::ONE - xj, pj);
            f(Active::Lower(j), T::ONE + xj, -pj);
        }
    }

    /// [`Self::finish`], then a check that the working set still describes the point: every
    /// active row within `1e-4` of the data's scale of tight (the incremental updates drift
    /// when `B` is ill-conditioned, e.g. f32 with rounded `U`, and an optimality test on a
    /// working set the point has left means nothing). If not, the solve continues from the
    /// reported point with a fresh working set (a restart, as after a breakdown).
    fn finish_checked(&mut self, plant: &Plant<T>, psi: &[T]) -> Result<(), LpError> {
        let _p = profile::span(Phase::LpFinish);
        profile::ops(Phase::LpFinish, self.n * (self.k + 1));
        self.finish(plant, psi);
        // Slack of the loosest working-set row at the reported point (caller units; NaN-safe:
        // a NaN slack counts as drifted).
        let slack = self.max_row_slack();
        let scale = self.psi_inf.max(self.col_s);
        let f64_like = T::EPSILON < T::from_f64(1e-10);
        let snap_rel = if f64_like {
            T::from_f64(1e-11)
        } else {
            T::from_f64(16.0) * T::EPSILON
        };
        if !(slack <= snap_rel * scale) {
            self.snap_to_vertex(plant, psi);
        }
        let lim = T::from_f64(1e-4) / self.inv_sigma;
        let drifted = !(self.max_row_slack() <= lim);
        if !drifted {
            return Ok(());
        }
        self.solved = false;
        let first = self.pivots;
        self.recompute_residual(plant, psi);
        self.start(plant)?;
        let r = self.iterate(plant, psi, 3);
        self.pivots = self.pivots.saturating_add(first);
        r?;
        self.finish(plant, psi);
        Ok(())
    }

    /// `max (d - sigma_i r_i)` over the working set's rows after [`Self::finish`] (caller
    /// units): how far the point has drifted from the vertex its working set describes (0 at
    /// the vertex; `NaN` propagates as "drifted" in the callers' `!(x <= lim)` tests).
    fn max_row_slack(&self) -> T {
        let mut worst = T::ZERO;
        for item in &self.work[..=self.k] {
            if let Active::Row { i, neg } = *item {
                let ri = self.r[i as usize];
                let s = self.d - if neg { -ri } else { ri };
                if !(s <= worst) {
                    worst = s;
                }
            }
        }
        worst
    }

    /// Moves the point to the vertex of its working set, `z = B^-1 b` on a fresh factorisation,
    /// if that lowers the max gap (else the point stays). The incremental updates of `x` drift
    /// off the vertex when many pivots run between refactorisations in f32, and at an optimal
    /// working set the drift is lost gap (measured: 0.9 % on a real-data instance of the
    /// campaign); the vertex is the optimum the multipliers certify. Costs a refactorisation
    /// and a residual, only when the drift exceeds the round-off of evaluating `r` (see
    /// [`Self::finish_checked`]).
    fn snap_to_vertex(&mut self, plant: &Plant<T>, psi: &[T]) {
        let saved_x = self.x;
        let saved_d = self.d;
        if !self.move_to_vertex(plant, psi) {
            return;
        }
        self.finish(plant, psi);
        if !(self.d < saved_d) {
            self.x = saved_x;
            self.finish(plant, psi);
        }
    }

    /// Sets the forces to the vertex of the working set, `x = B^-1 b` (clamped to the box) on a
    /// fresh factorisation; `false` (nothing changed) if the working set is singular.
    fn move_to_vertex(&mut self, plant: &Plant<T>, psi: &[T]) -> bool {
        let k = self.k;
        let kk = k + 1;
        if !self.refactor(plant) {
            return false;
        }
        // Right-hand sides of the working set's equations in the internal units:
        // row `s (psi'_i + sum_j a_ij x_j) = d` with `psi' = psi + U c`, bound `+-x_j = 1`,
        // free item `x_j = x_j`.
        let mut rhs = [T::ZERO; K_MAX];
        let u = plant.u();
        let n = self.n;
        for (a, item) in self.work[..kk].iter().enumerate() {
            rhs[a] = match *item {
                Active::Row { i, neg } => {
                    let i = i as usize;
                    let mut v = psi[i];
                    for j in 0..k {
                        v += self.cj(j) * u[self.set[j] as usize * n + i];
                    }
                    let v = v * self.inv_sigma;
                    if neg {
                        v
                    } else {
                        -v
                    }
                }
                Active::Upper(_) | Active::Lower(_) => T::ONE,
                Active::Free(j) => self.x[j as usize],
            };
        }
        for j in 0..k {
            let z = linalg::row_dot(&self.binv, j, &rhs[..kk]);
            self.x[j] = z.max(-T::ONE).min(T::ONE);
        }
        true
    }

    /// Recomputes the residual from the final forces (no drift from the incremental updates)
    /// and reports the max gap those forces achieve.
    fn finish(&mut self, plant: &Plant<T>, psi: &[T]) {
        self.residual_in(plant, psi, T::ONE);
        self.d = self.max_abs_residual();
        self.solved = true;
    }

    // ----------------------------------------------------------------------------------------
    // Snapshots of a solution, for search over sets (the planner's beam nodes).

    /// The last solution in compact form (the set, the scaled forces and the working set: about
    /// `19 + 5 (k + 1) + k size_of::<T>()` bytes), from which [`LpSolver::restore`] rebuilds this
    /// solver's results and warm start exactly. `None` if the last solve did not succeed.
    pub fn basis(&self) -> Option<LpBasis<T>> {
        if !self.solved {
            return None;
        }
        let mut b = LpBasis {
            k: self.k as u8,
            set: [0; M_MAX],
            x: [T::ZERO; M_MAX],
            work: [Active::Row { i: 0, neg: false }; K_MAX],
        };
        b.set[..self.k].copy_from_slice(&self.set[..self.k]);
        b.x[..self.k].copy_from_slice(&self.x[..self.k]);
        b.work[..=self.k].copy_from_slice(&self.work[..=self.k]);
        Some(b)
    }

    /// Rebuilds the solution a [`LpSolver::basis`] snapshot was taken of, for the same plant and
    /// `psi`: the forces, the gap `delta` and `mg` come out bit for bit as they were, and
    /// [`LpSolver::add`] continues from it exactly as it would have from the original solver
    /// (`add` refactors the working set itself, so no factorisation is rebuilt here: `O(n k)`).
    /// A snapshot that does not fit the plant (an index out of range, a repeated actuator, a
    /// working-set item naming a missing variable or row) is refused.
    pub fn restore(&mut self, plant: &Plant<T>, psi: &[T], b: &LpBasis<T>) -> Result<(), LpError> {
        let _p = profile::span(Phase::LpRestore);
        profile::ops(Phase::LpRestore, plant.n() * (b.k as usize + 1));
        self.solved = false;
        self.psi_inf = check_psi_max(plant, psi)?;
        let k = b.k as usize;
        if k > M_MAX {
            return Err(LpError::TooManyActuators);
        }
        check_set(plant, &b.set[..k])?;
        let n = plant.n();
        for item in &b.work[..=k] {
            let ok = match *item {
                Active::Row { i, .. } => (i as usize) < n,
                Active::Upper(j) | Active::Lower(j) | Active::Free(j) => (j as usize) < k,
            };
            if !ok {
                return Err(LpError::Singular);
            }
        }
        if b.x[..k].iter().any(|v| !(v.abs() <= T::ONE)) {
            return Err(LpError::Singular);
        }
        self.n = n;
        self.k = k;
        self.set[..k].copy_from_slice(&b.set[..k]);
        for j in 0..k {
            let (lo, hi) = plant.bounds(b.set[j] as usize);
            self.set_bounds(plant, j, lo, hi);
        }
        self.set_scale();
        self.x[..k].copy_from_slice(&b.x[..k]);
        self.work[..=k].copy_from_slice(&b.work[..=k]);
        self.pivots = 0;
        self.finish(plant, psi);
        Ok(())
    }

    /// The multipliers of the gap rows in the working set of the last solution, signed by
    /// side: `out[i] = sigma_i lambda_i` for every active row `i` (`sigma = +1` for
    /// `delta_i = +d`, `-1` for `delta_i = -d`), zero for the other rows and everywhere when
    /// there is no solution (`out` has length `n`). The working set is refactored first, so
    /// the multipliers are exact after any solve, `add` or [`LpSolver::restore`] (which keeps no
    /// factorisation). At an optimum the `lambda_i` are nonnegative and sum to 1; for an
    /// actuator `e` outside the set, `|sum_i out[i] U_ie| h_e` is the first-order decrease of
    /// `f` per unit of its scaled force (the reduced cost of column generation): one pass over
    /// `U` ranks every candidate.
    pub fn row_duals(&mut self, plant: &Plant<T>, out: &mut [T]) {
        for v in out.iter_mut() {
            *v = T::ZERO;
        }
        if !self.solved || !self.refactor(plant) {
            return;
        }
        let k = self.k;
        for (a, item) in self.work[..k + 1].iter().enumerate() {
            if let Active::Row { i, neg } = *item {
                if let Some(o) = out.get_mut(i as usize) {
                    let lam = -self.binv[k][a];
                    *o = if neg { -lam } else { lam };
                }
            }
        }
    }

    /// The LP's first-order gain of adding each actuator to the current set, for every
    /// actuator `e` of the plant: `gains[e] = |sum_i sigma_i lambda_i U_ie| h_e` over the gap
    /// rows of the working set (the reduced costs of [`LpSolver::row_duals`], `h_e` the
    /// half-range of `e`'s bounds). By LP duality `f(S + e) >= f(S) - gains[e]`, and the
    /// largest gain ranks the candidates as column generation would. Unlike
    /// [`LpSolver::row_duals`] it leaves the solver untouched and costs `O(k^3 + k m)`, not a
    /// pass over `n`: the multipliers come from a fresh solve of `B^T lambda = -e_d` on the
    /// stack by [`linalg::gauss_solve`], the certificate's elimination (exact after a solve,
    /// `add` or [`LpSolver::restore`] alike), and only the `<= k + 1` active rows of `U` are
    /// read. Chosen actuators get a value too (about zero for a free
    /// one; the caller masks them). Returns `false`, with `gains` zeroed, when there is no
    /// solution or the working set is singular. `gains` has length `m`; extra entries are
    /// zeroed.
    pub fn first_order_gains(&self, plant: &Plant<T>, gains: &mut [T]) -> bool {
        for g in gains.iter_mut() {
            *g = T::ZERO;
        }
        if !self.solved {
            return false;
        }
        let kk = self.k + 1;
        // B^T lambda = -e_d, rows of B the normals of the working set, as the certificate solves.
        let mut bt: linalg::Augmented<T> = [[T::ZERO; K_MAX + 1]; K_MAX];
        let mut nrm = [T::ZERO; K_MAX];
        for (a, item) in self.work[..kk].iter().enumerate() {
            self.normal(plant, *item, &mut nrm);
            for r in 0..kk {
                bt[r][a] = nrm[r];
            }
        }
        bt[self.k][kk] = -T::ONE;
        let Some(lam) = linalg::gauss_solve(&mut bt, kk) else {
            return false;
        };
        let (n, m) = (self.n, plant.m().min(gains.len()));
        let u = plant.u();
        let two = T::ONE + T::ONE;
        for (e, g) in gains[..m].iter_mut().enumerate() {
            let mut s = T::ZERO;
            for (a, item) in self.work[..kk].iter().enumerate() {
                if let Active::Row { i, neg } = *item {
                    // sigma = -1 on the negative side.
                    let v = lam[a] * u[e * n + i as usize];
                    s += if neg { -v } else { v };
                }
            }
            let (lo, hi) = plant.bounds(e);
            *g = s.abs() * (hi - lo) / two;
        }
        true
    }
}

/// A solved LP in compact form: the set in order, the scaled forces and the working set
/// ([`LpSolver::basis`], [`LpSolver::restore`]). A search keeps one per node instead of a whole
/// solver (`~170` bytes for `f32` against `~4` KB).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LpBasis<T> {
    k: u8,
    set: [u8; M_MAX],
    x: [T; M_MAX],
    work: [Active; K_MAX],
}

impl<T: Copy> LpBasis<T> {
    /// The actuators of the set, in the order they were added.
    pub fn set(&self) -> &[u8] {
        &self.set[..self.k as usize]
    }
}

impl<T: Real> LpBasis<T> {
    /// The same snapshot in another precision (the scaled forces converted): e.g. an f32
    /// solution restored into an f64 solver on the f64 plant, to certify the f32 controller's
    /// forces and working set in f64 arithmetic.
    pub fn convert<U: Real>(&self) -> LpBasis<U> {
        LpBasis {
            k: self.k,
            set: self.set,
            x: self.x.map(|v| U::from_f64(v.to_f64())),
            work: self.work,
        }
    }
}
