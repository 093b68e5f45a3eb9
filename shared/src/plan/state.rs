//! The MDP state of SAPO-RL (section 3.3 of the paper): `U` and `psi` projected onto the
//! orthogonal complement of `span(U_S)` for the chosen set `S`.
//!
//! `U_o(S)` has the columns `P_e = (I - Q Q^T) u_e`, `psi_o(S) = (I - Q Q^T) psi`, where `Q` is an
//! orthonormal basis of `span(U_S)`. By eq. 8 the greedy gain of adding `e` depends on `S` only
//! through `(P_e, psi_o)`, which is why this is the state. Each non-zero vector is
//! L2-normalised before it reaches the network (the norms shrink as `S` grows), chosen actuators
//! give zero rows, and a bit mask marks them.
//!
//! # Incremental update
//! Gram-Schmidt through the raw columns, without storing `U_o` or `Q`: the basis is kept in
//! the coordinates of the chosen columns (`q_k = sum_l T[k][l] u_{e_l}`, an `M_MAX x M_MAX`
//! triangle), and for every column `j` the coefficients `coef_k[j] = q_k . u_j` and
//! `|P_j|^2 = |u_j|^2 - sum_k coef_k[j]^2`. When `e` joins `S`, `P_e = u_e - sum_k coef_k[e]
//! q_k` is formed once from `U` (`O(n k)`), orthogonalised once more against the basis (CGS2:
//! the second pass keeps `Q` orthogonal to `~eps` whatever `cond(U_S)`), normalised, and every
//! unchosen column gets its coefficient (`O(nm)` dot products, no update of the columns);
//! `psi_o` loses its component along `q` (modified Gram-Schmidt on the gap). A candidate's
//! block `P_e / |P_e|` is formed on demand the same way (the host's f32 network); the
//! controller's int8 network never forms it (it folds layer 1 through `U` and these
//! coefficients, [`crate::net::qpolicy`]). The LP never reads this state.
//!
//! Against the modified Gram-Schmidt over stored columns that this replaced (36.9 KB of
//! `U_o` at the default capacities): the 30 real test pairs' controller replies are
//! identical (chosen sets, MG, LP solves; M = 10 and M = 5 agents, plain and default search,
//! count and spec 0.03 stop rules).
//!
//! # Ambiguities in the paper, and what is chosen here
//! - The paper calls `U_o` "projecting onto the subspace `U_S`" but defines it as orthogonal
//!   vectors; the orthogonal complement is meant (the chosen rows become zero, as it says).
//! - "Non-zero" is taken relative: a column whose projection is below `1e-6` (f32: `1e-4`) of its
//!   original norm lies in `span(U_S)` and is reported as zero.
//! - The paper's state is `(m+1) x (n+1)` with `psi_o` as an extra row and the mask as an extra
//!   column; the network input (section 3.4, Fig. 5) repeats `psi_o` on every row. Both views are
//!   derived from this struct: [`ProjectionState::features_row`] and
//!   [`ProjectionState::chosen_mask`].
//!
//! **Note:** memory is `N_MAX + 2 M_MAX^2 + 4 M_MAX` values, 4.9 KB for f32; no heap. Every
//! method that reads `U` takes the plant given to [`ProjectionState::reset`] (its shape is
//! checked).

use crate::lp::linalg;
use crate::plant::{Plant, PlantError};
use crate::real::Real;
use crate::{M_MAX, N_MAX};

/// Why a feature row could not be written.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum StateError {
    /// The plant or `psi` was rejected.
    Plant(PlantError),
    /// Actuator index out of range or already chosen.
    BadActuator(u8),
    /// The output buffer has the wrong length (expected, got).
    Length(usize, usize),
    /// The plant is not the one of the last reset (its `n`, `m`).
    OtherPlant(usize, usize),
}

impl core::fmt::Display for StateError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match *self {
            StateError::Plant(e) => write!(f, "{e}"),
            StateError::BadActuator(e) => write!(f, "state: actuator {e} out of range or chosen"),
            StateError::Length(e, g) => write!(f, "state: buffer length {g}, expected {e}"),
            StateError::OtherPlant(n, m) => {
                write!(
                    f,
                    "state: a {n} x {m} plant is not the one the state was reset for"
                )
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for StateError {}

impl From<PlantError> for StateError {
    fn from(e: PlantError) -> Self {
        StateError::Plant(e)
    }
}

/// `U_o(S)`, `psi_o(S)` and the chosen mask, updated one pick at a time.
#[derive(Clone, Debug)]
pub struct ProjectionState<T: Real> {
    n: usize,
    m: usize,
    /// `|u_j|^2`, the reference of every relative zero test.
    u_norm2: [T; M_MAX],
    /// `|P u_j|^2 = |u_j|^2 - sum_k coef_k[j]^2`, kept for the unchosen columns.
    p_norm2: [T; M_MAX],
    psi_o: [T; N_MAX],
    psi_norm2: T,
    chosen: u32,
    /// For each basis vector `q_k`: the actuator it came from, `1 / |P u_e|`, and the
    /// coefficient `q_k . u_j` it takes off every column unchosen then.
    basis_e: [u8; M_MAX],
    basis_inv: [T; M_MAX],
    basis_coef: [[T; M_MAX]; M_MAX],
    /// `q_k = sum_{l <= k} basis_u[k][l] u_{basis_e[l]}`: the basis in the raw columns.
    basis_u: [[T; M_MAX]; M_MAX],
    basis_len: usize,
}

impl<T: Real> Default for ProjectionState<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real> ProjectionState<T> {
    /// An empty state (call [`Self::reset`] before use).
    pub const fn new() -> Self {
        ProjectionState {
            n: 0,
            m: 0,
            u_norm2: [T::ZERO; M_MAX],
            p_norm2: [T::ZERO; M_MAX],
            psi_o: [T::ZERO; N_MAX],
            psi_norm2: T::ZERO,
            chosen: 0,
            basis_e: [0; M_MAX],
            basis_inv: [T::ZERO; M_MAX],
            basis_coef: [[T::ZERO; M_MAX]; M_MAX],
            basis_u: [[T::ZERO; M_MAX]; M_MAX],
            basis_len: 0,
        }
    }

    fn rel_zero() -> T {
        if T::EPSILON < T::from_f64(1e-10) {
            T::from_f64(1e-12) // squared: 1e-6 relative
        } else {
            T::from_f64(1e-8) // squared: 1e-4 relative
        }
    }

    /// The state for `S = {}`: `U_o = U`, `psi_o = psi`.
    pub fn reset(&mut self, plant: &Plant<T>, psi: &[T]) -> Result<(), StateError> {
        plant.check_psi(psi)?;
        let (n, m) = (plant.n(), plant.m());
        crate::profile::ops(crate::profile::Phase::State, n * (m + 1));
        self.n = n;
        self.m = m;
        self.chosen = 0;
        self.basis_len = 0;
        for j in 0..m {
            let col = plant.column(j);
            self.u_norm2[j] = dot(col, col);
            self.p_norm2[j] = self.u_norm2[j];
        }
        self.psi_o[..n].copy_from_slice(psi);
        self.psi_norm2 = dot(psi, psi);
        Ok(())
    }

    /// The plant `reset` was given (its dimensions, the one check possible here).
    fn check_plant(&self, plant: &Plant<T>) -> Result<(), StateError> {
        if plant.n() != self.n || plant.m() != self.m {
            return Err(StateError::OtherPlant(plant.n(), plant.m()));
        }
        Ok(())
    }

    /// `out = u_e - sum_k coef_k[e] q_k` over the first `kmax` basis vectors, through the raw
    /// columns (`q_k` in `basis_u`); `w` returns the coordinates taken off, per basis column.
    fn project_into(&self, plant: &Plant<T>, e: usize, out: &mut [T], w: &mut [T; M_MAX]) {
        let kb = self.basis_len;
        *w = [T::ZERO; M_MAX];
        for k in 0..kb {
            let c = self.basis_coef[k][e];
            for (wl, &t) in w[..=k].iter_mut().zip(&self.basis_u[k][..=k]) {
                *wl += c * t;
            }
        }
        out.copy_from_slice(plant.column(e));
        for (l, &wl) in w[..kb].iter().enumerate() {
            linalg::sub_scaled(out, plant.column(self.basis_e[l] as usize), wl);
        }
    }

    /// Adds actuator `e` to `S`: `q = P u_e / |P u_e|` (classical Gram-Schmidt through the raw
    /// columns, reorthogonalised once), its coefficient on every other column, and `psi_o`
    /// projected off it. `plant` is the one given to [`Self::reset`].
    pub fn push(&mut self, plant: &Plant<T>, e: u8) -> Result<(), StateError> {
        self.check_plant(plant)?;
        let eu = e as usize;
        if eu >= self.m || self.chosen & (1 << eu) != 0 {
            return Err(StateError::BadActuator(e));
        }
        let (n, kb) = (self.n, self.basis_len);
        crate::profile::ops(
            crate::profile::Phase::State,
            n * (self.m - self.chosen.count_ones() as usize + 4 * kb + 2),
        );
        self.chosen |= 1 << eu;
        self.p_norm2[eu] = T::ZERO;
        let mut q = [T::ZERO; N_MAX];
        let mut w = [T::ZERO; M_MAX];
        self.project_into(plant, eu, &mut q[..n], &mut w);
        // Once more against the basis (CGS2): `d_l = u_{b_l} . q`, `c_k = q_k . q`.
        let mut d = [T::ZERO; M_MAX];
        for (l, dl) in d[..kb].iter_mut().enumerate() {
            *dl = dot(plant.column(self.basis_e[l] as usize), &q[..n]);
        }
        let mut w2 = [T::ZERO; M_MAX];
        for k in 0..kb {
            let mut c = T::ZERO;
            for (&t, &dl) in self.basis_u[k][..=k].iter().zip(&d[..=k]) {
                c += t * dl;
            }
            self.basis_coef[k][eu] += c;
            for (wl, &t) in w2[..=k].iter_mut().zip(&self.basis_u[k][..=k]) {
                *wl += c * t;
            }
        }
        for (l, &wl) in w2[..kb].iter().enumerate() {
            linalg::sub_scaled(&mut q[..n], plant.column(self.basis_e[l] as usize), wl);
            w[l] += wl;
        }
        let nq2 = dot(&q[..n], &q[..n]);
        if !(nq2 > Self::rel_zero() * self.u_norm2[eu]) || !(nq2 > T::ZERO) {
            // u_e already lies in span(U_S): the subspace does not grow.
            return Ok(());
        }
        let inv = T::ONE / nq2.sqrt();
        for v in q[..n].iter_mut() {
            *v *= inv;
        }
        // At most m pushes grow the basis (each chosen actuator once), so kb < M_MAX.
        self.basis_e[kb] = e;
        self.basis_inv[kb] = inv;
        self.basis_coef[kb] = [T::ZERO; M_MAX];
        let mut row = [T::ZERO; M_MAX];
        for (r, &wl) in row[..kb].iter_mut().zip(&w[..kb]) {
            *r = -(wl * inv);
        }
        row[kb] = inv;
        self.basis_u[kb] = row;
        self.basis_len += 1;
        for j in 0..self.m {
            if self.chosen & (1 << j) != 0 {
                continue;
            }
            let a = dot(&q[..n], plant.column(j));
            self.basis_coef[kb][j] = a;
            let p2 = self.p_norm2[j] - a * a;
            self.p_norm2[j] = if p2 > T::ZERO { p2 } else { T::ZERO };
        }
        let a = dot(&q[..n], &self.psi_o[..n]);
        linalg::sub_scaled(&mut self.psi_o[..n], &q[..n], a);
        Ok(())
    }

    /// Number of gap components.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Bit `e` set for every chosen actuator.
    pub fn chosen_mask(&self) -> u32 {
        self.chosen
    }

    /// Basis vectors of `span(U_S)` so far (chosen actuators whose column was not already
    /// spanned).
    pub fn basis_len(&self) -> usize {
        self.basis_len
    }

    /// The `k`-th step of the modified Gram-Schmidt process behind the state (`k <
    /// basis_len`): the actuator `e` it came from, `1 / |P u_e|` at that step (so `q_k = P u_e
    /// / |P u_e|`), and the coefficient `q_k . P u_j` it took off every column `j` that was
    /// unchosen then (0 for the others). In exact arithmetic the projected column is `P u_j =
    /// u_j - sum_k coef_k[j] q_k`, so any linear map `W` gives `W P u_j = W u_j - sum_k
    /// coef_k[j] W q_k` with `W q_k = inv_k (W P u_e)`: the controller's network folds its
    /// first layer through `U` this way ([`crate::net::qpolicy`]) instead of multiplying every
    /// projected column.
    pub fn basis(&self, k: usize) -> Option<(u8, T, &[T; M_MAX])> {
        if k < self.basis_len {
            Some((self.basis_e[k], self.basis_inv[k], &self.basis_coef[k]))
        } else {
            None
        }
    }

    /// `1 / |P u_e|` for an unchosen actuator whose projected column is not zero by the
    /// relative test of [`Self::candidate_block`] (whose `u` block is `P u_e` times this);
    /// `None` where that block is all zeros (chosen, spanned or out of range).
    pub fn candidate_inv_norm(&self, e: usize) -> Option<T> {
        if e >= self.m || self.chosen & (1 << e) != 0 {
            return None;
        }
        Self::inv_of(self.p_norm2[e], self.u_norm2[e])
    }

    /// The blocks of a row after the candidate block (the same for every candidate of a
    /// step): `psi_o,norm`, then with `delta = Some(..)` `delta / |delta|`; `out` has length
    /// `n` or `2 n` accordingly.
    pub fn shared_blocks(&self, delta: Option<&[T]>, out: &mut [T]) -> Result<(), StateError> {
        self.shared_blocks_as(delta, out, |x| x)
    }

    /// [`Self::shared_blocks`] rounded to `f32` (the quantised network's input type).
    pub fn shared_blocks_f32(
        &self,
        delta: Option<&[T]>,
        out: &mut [f32],
    ) -> Result<(), StateError> {
        self.shared_blocks_as(delta, out, |x| x.to_f32())
    }

    fn shared_blocks_as<O: Copy>(
        &self,
        delta: Option<&[T]>,
        out: &mut [O],
        conv: impl Fn(T) -> O + Copy,
    ) -> Result<(), StateError> {
        let n = self.n;
        let want = if delta.is_some() { 2 * n } else { n };
        if out.len() != want {
            return Err(StateError::Length(want, out.len()));
        }
        Self::write_normalised_as(self.psi_o(), self.psi_norm2, &mut out[..n], conv);
        if let Some(d) = delta {
            if d.len() != n {
                return Err(StateError::Length(n, d.len()));
            }
            let d2 = dot(d, d);
            // delta is compared with its own norm only (it never lies in a subspace).
            Self::write_normalised_as(d, d2, &mut out[n..], conv);
        }
        Ok(())
    }

    /// The projected gap `psi_o` (unnormalised).
    pub fn psi_o(&self) -> &[T] {
        &self.psi_o[..self.n]
    }

    /// `|P_e|` relative to `|u_e|` (0 for chosen or spanned actuators).
    pub fn relative_norm(&self, e: usize) -> T {
        if e >= self.m || self.u_norm2[e] == T::ZERO {
            return T::ZERO;
        }
        if self.chosen & (1 << e) != 0 {
            return T::ZERO;
        }
        (self.p_norm2[e] / self.u_norm2[e]).sqrt()
    }

    /// `|psi_o| / |psi|`.
    pub fn psi_relative_norm(&self) -> T {
        if self.psi_norm2 == T::ZERO {
            return T::ZERO;
        }
        (dot(self.psi_o(), self.psi_o()) / self.psi_norm2).sqrt()
    }

    /// Writes `v / |v|` into `out` (zeros when `v` is zero relative to `ref_norm2`).
    fn write_normalised(v: &[T], ref_norm2: T, out: &mut [T]) {
        Self::write_normalised_as(v, ref_norm2, out, |x| x);
    }

    /// [`Self::write_normalised`] with a conversion of every value (`T` computes, `O` stores).
    fn write_normalised_as<O: Copy>(v: &[T], ref_norm2: T, out: &mut [O], conv: impl Fn(T) -> O) {
        match Self::inv_norm(v, ref_norm2) {
            Some(inv) => {
                for (o, &x) in out.iter_mut().zip(v) {
                    *o = conv(x * inv);
                }
            }
            None => {
                for o in out.iter_mut() {
                    *o = conv(T::ZERO);
                }
            }
        }
    }

    /// `1 / |v|`, or `None` when `v` is zero relative to `ref_norm2` (the one zero test of every
    /// normalised block).
    fn inv_norm(v: &[T], ref_norm2: T) -> Option<T> {
        Self::inv_of(dot(v, v), ref_norm2)
    }

    /// `1 / sqrt(n2)`, or `None` when `n2` is zero relative to `ref_norm2`.
    fn inv_of(n2: T, ref_norm2: T) -> Option<T> {
        if n2 > Self::rel_zero() * ref_norm2 && n2 > T::ZERO {
            Some(T::ONE / n2.sqrt())
        } else {
            None
        }
    }

    /// The network input row of actuator `e` (section 3.4): `[u_o,norm^e, psi_o,norm]`, 2n values,
    /// and with `delta = Some(..)` a third block `delta / |delta|` (3n values). Chosen actuators
    /// give a zero `u` block.
    pub fn features_row(
        &self,
        plant: &Plant<T>,
        e: usize,
        delta: Option<&[T]>,
        out: &mut [T],
    ) -> Result<(), StateError> {
        let n = self.n;
        let want = if delta.is_some() { 3 * n } else { 2 * n };
        if out.len() != want {
            return Err(StateError::Length(want, out.len()));
        }
        self.candidate_block(plant, e, &mut out[..n])?;
        self.shared_blocks(delta, &mut out[n..])
    }

    /// The candidate block alone, `u_o,norm^e` (zero for a chosen actuator), into `out`
    /// (length n): the first block of [`Self::features_row`], for callers whose other blocks
    /// are the same for every candidate of a step (the int8 policy scores them once per step).
    pub fn candidate_block(
        &self,
        plant: &Plant<T>,
        e: usize,
        out: &mut [T],
    ) -> Result<(), StateError> {
        self.check_plant(plant)?;
        let n = self.n;
        if out.len() != n {
            return Err(StateError::Length(n, out.len()));
        }
        if e >= self.m {
            return Err(StateError::BadActuator(e as u8));
        }
        if self.chosen & (1 << e) != 0 {
            for o in out.iter_mut() {
                *o = T::ZERO;
            }
        } else {
            let mut w = [T::ZERO; M_MAX];
            self.project_into(plant, e, out, &mut w);
            let inv = Self::inv_of(self.p_norm2[e], self.u_norm2[e]).unwrap_or(T::ZERO);
            for o in out.iter_mut() {
                *o *= inv;
            }
        }
        Ok(())
    }

    /// The normalised projected gap `psi_o,norm` into `out` (length n).
    pub fn psi_o_norm(&self, out: &mut [T]) {
        Self::write_normalised(self.psi_o(), self.psi_norm2, &mut out[..self.n]);
    }
}

/// The dot product of the state's Gram-Schmidt products, [`crate::lp::linalg::dot`] (kept here
/// for callers that named it `state::dot`).
pub use crate::lp::linalg::dot;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidate_block_is_the_first_block_of_the_row() {
        let (n, m) = (7usize, 4usize);
        let u: [f64; 28] = core::array::from_fn(|i| ((i * 37 % 11) as f64 - 5.0) * 1e-3);
        let psi: [f64; 7] = core::array::from_fn(|i| (i as f64 * 0.7).sin());
        let lo = [-1000.0; 4];
        let hi = [1000.0; 4];
        let plant = Plant::new(n, m, &u, &lo, &hi).unwrap();
        let mut st = ProjectionState::<f64>::new();
        st.reset(&plant, &psi).unwrap();
        st.push(&plant, 2).unwrap();
        let delta = [0.5f64; 7];
        let mut row = [0.0; 21];
        let mut blk = [1.0; 7];
        for e in 0..m {
            st.features_row(&plant, e, Some(&delta), &mut row).unwrap();
            st.candidate_block(&plant, e, &mut blk).unwrap();
            assert_eq!(&row[..n], &blk[..], "actuator {e}");
        }
        assert!(blk.iter().any(|&x| x != 0.0));
        st.candidate_block(&plant, 2, &mut blk).unwrap();
        assert!(
            blk.iter().all(|&x| x == 0.0),
            "a chosen actuator has a zero block"
        );
        assert_eq!(
            st.candidate_block(&plant, 9, &mut blk),
            Err(StateError::BadActuator(9))
        );
        assert_eq!(
            st.candidate_block(&plant, 0, &mut row),
            Err(StateError::Length(7, 21))
        );
    }

    /// The coefficient form equals modified Gram-Schmidt over explicitly stored columns (f64,
    /// to 1e-12), and a column spanned by the chosen ones has a zero block.
    #[test]
    fn coefficients_reproduce_the_projected_columns() {
        let (n, m) = (9usize, 5usize);
        let mut u: [f64; 45] = core::array::from_fn(|i| ((i * 29 % 13) as f64 - 6.0) * 1e-3);
        for i in 0..n {
            u[4 * n + i] = 2.0 * u[n + i] - 0.5 * u[3 * n + i]; // in span{u_1, u_3}
        }
        let psi: [f64; 9] = core::array::from_fn(|i| (i as f64 * 0.3).cos());
        let plant = Plant::new(n, m, &u, &[-1e3; 5], &[1e3; 5]).unwrap();
        let mut st = ProjectionState::<f64>::new();
        st.reset(&plant, &psi).unwrap();
        // The reference: every column stored and projected off each new q (MGS).
        let mut p = u;
        let mut chosen = 0u32;
        for e in [3usize, 1] {
            st.push(&plant, e as u8).unwrap();
            chosen |= 1 << e;
            let mut q = [0.0; 9];
            q.copy_from_slice(&p[e * n..(e + 1) * n]);
            let nq = dot(&q, &q).sqrt();
            q.iter_mut().for_each(|v| *v /= nq);
            for j in 0..m {
                let a = dot(&q, &p[j * n..(j + 1) * n]);
                for i in 0..n {
                    p[j * n + i] -= a * q[i];
                }
            }
        }
        let mut blk = [0.0; 9];
        for j in [0usize, 2] {
            st.candidate_block(&plant, j, &mut blk).unwrap();
            let c = &p[j * n..(j + 1) * n];
            let nc = dot(c, c).sqrt();
            for (b, &r) in blk.iter().zip(c) {
                assert!((b - r / nc).abs() < 1e-12, "column {j}: {b} vs {}", r / nc);
            }
            let rel = nc / dot(&u[j * n..(j + 1) * n], &u[j * n..(j + 1) * n]).sqrt();
            assert!((st.relative_norm(j) - rel).abs() < 1e-12);
        }
        st.candidate_block(&plant, 4, &mut blk).unwrap();
        assert!(
            blk.iter().all(|&x| x == 0.0),
            "a spanned column has a zero block"
        );
        assert_eq!(st.candidate_inv_norm(4), None);
        assert_eq!(st.chosen_mask(), chosen);
        // A plant of another shape is refused.
        let small = Plant::new(n, m - 1, &u[..36], &[-1e3; 4], &[1e3; 4]).unwrap();
        assert_eq!(st.push(&small, 0), Err(StateError::OtherPlant(n, m - 1)));
    }
}
