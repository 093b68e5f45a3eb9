//! The dense kernels of the core, on slices and on fixed-size `K_MAX`-square arrays: the
//! projection state's Gram-Schmidt products, the LP's working-set factorisation and its
//! product-form update, and the small systems of the certificate, of
//! [`LpSolver::first_order_gains`](crate::lp::LpSolver::first_order_gains) and of the LP's
//! least-squares start.
//!
//! # Why a module of its own
//! These loops were written where they were first needed: the dot product in [`crate::plan::state`],
//! the Gaussian elimination in [`crate::lp::cert`] (which the LP then borrowed for two of its own
//! solves), the Gauss-Jordan inverse and the rank-one update inside the LP's pivot. Kept here,
//! each exists once, the certificate and the LP share the elimination without one reaching into
//! the other, and the arithmetic every caller depends on is stated in one place.
//!
//! # Arithmetic
//! Every kernel documents the order of its floating-point operations, and callers rely on it:
//! the LP's results (and through them the controller's plans) are compared bit for bit across
//! targets and across versions. Nothing here is fused (`a + b * c` rounds twice), reordered or
//! vectorised beyond what is written. The matrices are `[[T; K_MAX]; K_MAX]` (the LP's
//! `(k+1) x (k+1)` working-set matrix, `k + 1 <= K_MAX`) or that with one more column for a
//! right-hand side; only the leading `kk x kk` block is read or written. No heap, no panics for
//! `kk <= K_MAX` (the callers' invariant; a larger `kk` is an indexing panic, as it was where
//! these loops came from).

use crate::real::Real;
use crate::K_MAX;

/// A `K_MAX x K_MAX` matrix, row-major; the leading `kk x kk` block is used.
pub type Mat<T> = [[T; K_MAX]; K_MAX];

/// A `K_MAX x K_MAX` system augmented with its right-hand side in column `kk`.
pub type Augmented<T> = [[T; K_MAX + 1]; K_MAX];

/// Dot product over the shorter length, with four independent accumulators (pipelines well on
/// an FPU): element `i` goes to accumulator `i mod 4` over the whole blocks of four, the tail
/// to the first, and the sum is `(s0 + s1) + (s2 + s3)`.
/// ([`Real::dot`]: assembly on the Cortex-M4F, the same bits.)
#[inline]
pub fn dot<T: Real>(a: &[T], b: &[T]) -> T {
    T::dot(a, b)
}

/// `y[i] -= a x[i]` over the shorter length (one multiply and one subtraction per element, in
/// index order): the Gram-Schmidt step that takes a component off a vector.
#[inline]
pub fn sub_scaled<T: Real>(y: &mut [T], x: &[T], a: T) {
    // `y - a x = y + (-a) x` exactly (negation is exact and rounding symmetric):
    // [`Real::mul_add1`], assembly on the Cortex-M4F.
    T::mul_add1(y, x, -a);
}

/// Solves the `kk x kk` system held in `a` (augmented with the right-hand side in column `kk`)
/// by Gaussian elimination with partial pivoting (the first row of largest `|a[r][col]|`),
/// then back substitution. `None` when a pivot is not above `T::EPSILON` in magnitude (the
/// system is singular to working precision, absolutely: the callers' matrices have entries of
/// order one). `a` is overwritten by the elimination.
pub fn gauss_solve<T: Real>(a: &mut Augmented<T>, kk: usize) -> Option<[T; K_MAX]> {
    for col in 0..kk {
        let mut p = col;
        for r in col + 1..kk {
            if a[r][col].abs() > a[p][col].abs() {
                p = r;
            }
        }
        if !(a[p][col].abs() > T::EPSILON) {
            return None;
        }
        a.swap(col, p);
        for r in col + 1..kk {
            let f = a[r][col] / a[col][col];
            if f != T::ZERO {
                for c in col..=kk {
                    let v = a[col][c];
                    a[r][c] -= f * v;
                }
            }
        }
    }
    let mut x = [T::ZERO; K_MAX];
    for r in (0..kk).rev() {
        let mut s = a[r][kk];
        for c in r + 1..kk {
            s -= a[r][c] * x[c];
        }
        x[r] = s / a[r][r];
    }
    Some(x)
}

/// Where [`gauss_jordan_inverse`] found no pivot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NoPivot {
    /// The column (unknown) without a pivot.
    pub col: usize,
    /// The original index of the row, among those not yet eliminated, with the largest
    /// `|entry|` in that column (the first such): the row a repair would replace.
    pub row: usize,
}

/// `inv = A^-1` for the leading `kk x kk` block of `a`, by Gauss-Jordan elimination with
/// partial pivoting: per column, the first row of largest `|entry|` at or below the diagonal
/// is swapped up (in `a` and `inv` alike), the pivot row is divided by the pivot, and every
/// other row with a nonzero entry in the column has `f` times the pivot row taken off
/// (`a[r][c] -= f a[col][c]`, `inv[r][c] -= f inv[col][c]`, column by column). A pivot not
/// above `tiny` in magnitude (or NaN) stops the elimination with [`NoPivot`]; `a` and `inv`
/// are then partly eliminated. `inv` must hold the identity on entry (its leading block) and
/// `a` the matrix; `a` is overwritten.
#[inline]
pub fn gauss_jordan_inverse<T: Real>(
    a: &mut Mat<T>,
    inv: &mut Mat<T>,
    kk: usize,
    tiny: T,
) -> Result<(), NoPivot> {
    let kk = kk.min(K_MAX);
    // `orig[pos]`: the original row now at row `pos` (rows are swapped).
    let mut orig = [0usize; K_MAX];
    for (i, o) in orig.iter_mut().enumerate().take(kk) {
        *o = i;
    }
    for col in 0..kk {
        let mut p = col;
        let mut pv = a[col][col].abs();
        for r in col + 1..kk {
            if a[r][col].abs() > pv {
                pv = a[r][col].abs();
                p = r;
            }
        }
        if !(pv > tiny) {
            return Err(NoPivot { col, row: orig[p] });
        }
        a.swap(col, p);
        inv.swap(col, p);
        orig.swap(col, p);
        let piv = a[col][col];
        // Columns left of `col` of `a` are zero from here on (each earlier column was
        // eliminated to exactly 0 everywhere but its pivot row: `x - x * 1`), and `col`
        // itself is never read again, so only `col + 1..` of `a` is carried along: `inv`,
        // the result, comes out bit for bit as with the whole rows.
        for v in a[col][col + 1..kk].iter_mut() {
            *v = *v / piv;
        }
        for v in inv[col][..kk].iter_mut() {
            *v = *v / piv;
        }
        let (pa, pi) = (a[col], inv[col]);
        for r in 0..kk {
            if r != col {
                let f = a[r][col];
                if f != T::ZERO {
                    for (x, &y) in a[r][col + 1..kk].iter_mut().zip(&pa[col + 1..kk]) {
                        *x -= f * y;
                    }
                    for (x, &y) in inv[r][..kk].iter_mut().zip(&pi[..kk]) {
                        *x -= f * y;
                    }
                }
            }
        }
    }
    Ok(())
}

/// `v^T M` over the leading `kk x kk` block: `out[c] = sum_r v[r] M[r][c]`, each sum from zero
/// in increasing `r`; entries `kk..` of the result are zero.
#[inline]
pub fn row_times<T: Real>(v: &[T; K_MAX], m: &Mat<T>, kk: usize) -> [T; K_MAX] {
    let mut row = [T::ZERO; K_MAX];
    for c in 0..kk {
        let mut s = T::ZERO;
        for r in 0..kk {
            s += v[r] * m[r][c];
        }
        row[c] = s;
    }
    row
}

/// Row `j` of `M` times `b` over the leading `kk` entries: `sum_a M[j][a] b[a]`, from zero in
/// increasing `a` (one accumulator, unlike [`dot`]).
#[inline]
pub fn row_dot<T: Real>(m: &Mat<T>, j: usize, b: &[T]) -> T {
    let mut z = T::ZERO;
    for (&mja, &ba) in m[j].iter().zip(b) {
        z += mja * ba;
    }
    z
}

/// The product-form (rank-one) update of an inverse `binv = B^-1` when row `q` of `B` is
/// replaced by a vector `n_q`, given `row = n_q^T B^-1` ([`row_times`]) and its pivot
/// `alpha = row[q] != 0`: column `q` is divided by `alpha`, then every other column `c` with
/// `row[c] != 0` has `row[c]` times the new column `q` taken off (`binv[r][c] -= row[c]
/// binv[r][q]`, in increasing `r`). Columns in increasing order; `q < kk`.
#[inline]
pub fn product_form_update<T: Real>(
    binv: &mut Mat<T>,
    row: &[T; K_MAX],
    q: usize,
    alpha: T,
    kk: usize,
) {
    let kk = kk.min(K_MAX);
    // Every entry is updated once, from the new column `q`: row by row gives the same bits
    // as the column order of the description.
    for br in binv[..kk].iter_mut() {
        br[q] = br[q] / alpha;
        let v = br[q];
        for (c, (x, &f)) in br[..kk].iter_mut().zip(&row[..kk]).enumerate() {
            if c != q && f != T::ZERO {
                *x -= f * v;
            }
        }
    }
}
