//! The linear plant `delta = psi + U F` as the core sees it: a borrowed, column-major `U`
//! (on the controller it lives in flash) and per-actuator force bounds.
//!
//! **Note:** a [`Plant`] is validated once at construction (sizes within [`N_MAX`]/[`M_MAX`],
//! every entry finite, `lo < hi`), so every solver that takes one can index it without checks.

use crate::real::Real;
use crate::{M_MAX, N_MAX};
use core::fmt;

/// Why a plant description was rejected.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum PlantError {
    /// `n` is zero or above [`N_MAX`].
    BadRows(usize),
    /// `m` is zero or above [`M_MAX`].
    BadColumns(usize),
    /// A slice has the wrong length (`what`, expected, got).
    Length(&'static str, usize, usize),
    /// A non-finite entry in `what` at this index.
    NonFinite(&'static str, usize),
    /// Bounds of actuator `j` are not `lo < hi` or do not contain 0.
    BadBounds(usize),
}

impl fmt::Display for PlantError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            PlantError::BadRows(n) => write!(f, "plant: n = {n} outside 1..={N_MAX}"),
            PlantError::BadColumns(m) => write!(f, "plant: m = {m} outside 1..={M_MAX}"),
            PlantError::Length(w, e, g) => write!(f, "plant: {w} has length {g}, expected {e}"),
            PlantError::NonFinite(w, i) => write!(f, "plant: {w}[{i}] is not finite"),
            PlantError::BadBounds(j) => {
                write!(
                    f,
                    "plant: bounds of actuator {j} must satisfy lo <= 0 <= hi, lo < hi"
                )
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for PlantError {}

/// A validated, borrowed view of `U` (column-major, `n x m`) and the force bounds.
#[derive(Clone, Copy, Debug)]
pub struct Plant<'a, T: Real> {
    n: usize,
    m: usize,
    u: &'a [T],
    lo: [T; M_MAX],
    hi: [T; M_MAX],
    /// `max_i |U_ij|` per column (the LP's scale and reach without a pass over `n`).
    col_inf: [T; M_MAX],
}

impl<'a, T: Real> Plant<'a, T> {
    /// Validates and wraps `U` (`u[j * n + i]`) and the bounds (`lo[j] <= F_j <= hi[j]`).
    ///
    /// ```
    /// use sapo_core::plant::Plant;
    /// let u = [1.0e-3f64, 2.0e-3, -1.0e-3, 4.0e-3];
    /// let p = Plant::new(2, 2, &u, &[-1000.0; 2], &[1000.0; 2]).unwrap();
    /// assert_eq!(p.column(1), &[-1.0e-3, 4.0e-3]);
    /// ```
    pub fn new(n: usize, m: usize, u: &'a [T], lo: &[T], hi: &[T]) -> Result<Self, PlantError> {
        if n == 0 || n > N_MAX {
            return Err(PlantError::BadRows(n));
        }
        if m == 0 || m > M_MAX {
            return Err(PlantError::BadColumns(m));
        }
        if u.len() != n * m {
            return Err(PlantError::Length("U", n * m, u.len()));
        }
        if lo.len() != m {
            return Err(PlantError::Length("lower bounds", m, lo.len()));
        }
        if hi.len() != m {
            return Err(PlantError::Length("upper bounds", m, hi.len()));
        }
        let mut col_inf = [T::ZERO; M_MAX];
        for (j, c) in col_inf.iter_mut().enumerate().take(m) {
            for (i, &v) in u[j * n..(j + 1) * n].iter().enumerate() {
                if !v.is_finite() {
                    return Err(PlantError::NonFinite("U", j * n + i));
                }
                *c = c.max(v.abs());
            }
        }
        let mut l = [T::ZERO; M_MAX];
        let mut h = [T::ZERO; M_MAX];
        for j in 0..m {
            let (a, b) = (lo[j], hi[j]);
            if !a.is_finite() || !b.is_finite() || !(a < b) || a > T::ZERO || b < T::ZERO {
                return Err(PlantError::BadBounds(j));
            }
            l[j] = a;
            h[j] = b;
        }
        Ok(Plant {
            n,
            m,
            u,
            lo: l,
            hi: h,
            col_inf,
        })
    }

    /// Number of gap components.
    #[inline]
    pub fn n(&self) -> usize {
        self.n
    }

    /// Number of candidate actuators.
    #[inline]
    pub fn m(&self) -> usize {
        self.m
    }

    /// Column `j` of `U` (`j < m`).
    #[inline]
    pub fn column(&self, j: usize) -> &'a [T] {
        &self.u[j * self.n..(j + 1) * self.n]
    }

    /// The whole column-major `U`.
    #[inline]
    pub fn u(&self) -> &'a [T] {
        self.u
    }

    /// `max_i |U_ij|`: the largest entry of column `j` in absolute value (computed once, in
    /// [`Plant::new`]).
    #[inline]
    pub fn column_inf(&self, j: usize) -> T {
        self.col_inf[j]
    }

    /// `(lo, hi)` of actuator `j`.
    #[inline]
    pub fn bounds(&self, j: usize) -> (T, T) {
        (self.lo[j], self.hi[j])
    }

    /// Checks a gap vector: length `n`, every entry finite.
    pub fn check_psi(&self, psi: &[T]) -> Result<(), PlantError> {
        if psi.len() != self.n {
            return Err(PlantError::Length("psi", self.n, psi.len()));
        }
        match psi.iter().position(|v| !v.is_finite()) {
            Some(i) => Err(PlantError::NonFinite("psi", i)),
            None => Ok(()),
        }
    }

    /// `delta = psi + U F` into `out` (F has length m; zeros for unused actuators).
    pub fn apply(&self, psi: &[T], forces: &[T], out: &mut [T]) {
        let n = self.n;
        out[..n].copy_from_slice(&psi[..n]);
        for (j, &f) in forces.iter().enumerate().take(self.m) {
            if f != T::ZERO {
                for (o, &u) in out[..n].iter_mut().zip(self.column(j)) {
                    *o += u * f;
                }
            }
        }
    }
}
