//! The scalar type the core computes in: `f64` on the host, `f32` on the controller.
//!
//! The LP, the projection state and the episode are written once against [`Real`]; the two
//! instantiations are tested to agree to 1e-4 relative on the real data.

use core::fmt::Debug;
use core::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A floating-point scalar (implemented for `f32` and `f64`).
pub trait Real:
    Copy
    + Debug
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + Send
    + Sync
    + 'static
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// Machine epsilon.
    const EPSILON: Self;
    /// Conversion from f64 (rounding).
    fn from_f64(x: f64) -> Self;
    /// Conversion from f32.
    fn from_f32(x: f32) -> Self;
    /// Conversion to f64 (exact).
    fn to_f64(self) -> f64;
    /// Conversion to f32 (rounding).
    fn to_f32(self) -> f32;
    /// |x|.
    fn abs(self) -> Self;
    /// Correctly rounded square root (libm on no_std).
    fn sqrt(self) -> Self;
    /// Neither NaN nor infinite.
    fn is_finite(self) -> bool;
    /// The larger of two (`self` if either is NaN is not relied on: inputs are checked finite).
    #[inline]
    fn max(self, o: Self) -> Self {
        if o > self {
            o
        } else {
            self
        }
    }
    /// The smaller of two.
    #[inline]
    fn min(self, o: Self) -> Self {
        if o < self {
            o
        } else {
            self
        }
    }
    /// `out[i] = out[i] + s a[i]` (multiply, round, add, round: never fused), over the
    /// shorter length. Every target computes the same bits.
    #[inline]
    fn mul_add1(out: &mut [Self], a: &[Self], s: Self) {
        mul_add1_portable(out, a, s);
    }
    /// Four [`Real::mul_add1`] passes in one: `out[i] = (((out[i] + s[0] c[0][i]) + s[1]
    /// c[1][i]) + s[2] c[2][i]) + s[3] c[3][i]`, the same bits as the four passes in turn,
    /// with `out` loaded and stored once. Over the shortest length.
    #[inline]
    fn mul_add4(out: &mut [Self], c: [&[Self]; 4], s: [Self; 4]) {
        mul_add4_portable(out, c, s);
    }
    /// The number of leading `i` (over the shorter length) with `|r[i] + t w[i]| < dd`
    /// (multiply, round, add, round; a NaN is not below): the LP ratio test's scan for the
    /// next row that could block a step of length `t`.
    #[inline]
    fn count_below(r: &[Self], w: &[Self], t: Self, dd: Self) -> usize {
        count_below_portable(r, w, t, dd)
    }
    /// Dot product over the shorter length with four accumulators (pipelines well on an
    /// FPU): element `i` goes to accumulator `i mod 4` over the whole blocks of four, the
    /// tail to the first, and the sum is `(s0 + s1) + (s2 + s3)` (products rounded before
    /// each addition). Every target computes the same bits.
    #[inline]
    fn dot(a: &[Self], b: &[Self]) -> Self {
        let len = a.len().min(b.len());
        let chunks = len / 4;
        let s = dot4_portable(&a[..4 * chunks], &b[..4 * chunks], [Self::ZERO; 4]);
        dot_finish(s, &a[4 * chunks..len], &b[4 * chunks..len])
    }
}

/// The four lanes of [`Real::dot`] over whole blocks of four, from `s`.
#[inline]
fn dot4_portable<T: Real>(a: &[T], b: &[T], mut s: [T; 4]) -> [T; 4] {
    for (x, y) in a.chunks_exact(4).zip(b.chunks_exact(4)) {
        s[0] += x[0] * y[0];
        s[1] += x[1] * y[1];
        s[2] += x[2] * y[2];
        s[3] += x[3] * y[3];
    }
    s
}

/// The tail of [`Real::dot`] into the first lane, and the lanes' sum.
#[inline]
fn dot_finish<T: Real>(mut s: [T; 4], a: &[T], b: &[T]) -> T {
    for (&x, &y) in a.iter().zip(b) {
        s[0] += x * y;
    }
    (s[0] + s[1]) + (s[2] + s[3])
}

/// The portable loop of [`Real::count_below`] (the default, and the tail of the assembly one).
#[inline]
fn count_below_portable<T: Real>(r: &[T], w: &[T], t: T, dd: T) -> usize {
    for (i, (&a, &b)) in r.iter().zip(w).enumerate() {
        if !((a + t * b).abs() < dd) {
            return i;
        }
    }
    r.len().min(w.len())
}

/// The portable loop of [`Real::mul_add1`] (the default, and the tail of the assembly one).
#[inline]
fn mul_add1_portable<T: Real>(out: &mut [T], a: &[T], s: T) {
    for (o, &x) in out.iter_mut().zip(a) {
        *o += s * x;
    }
}

/// The portable loop of [`Real::mul_add4`] (the default, and the tail of the assembly one).
#[inline]
fn mul_add4_portable<T: Real>(out: &mut [T], c: [&[T]; 4], s: [T; 4]) {
    for ((((o, &x0), &x1), &x2), &x3) in out.iter_mut().zip(c[0]).zip(c[1]).zip(c[2]).zip(c[3]) {
        *o = (((*o + s[0] * x0) + s[1] * x1) + s[2] * x2) + s[3] * x3;
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const EPSILON: Self = f64::EPSILON;
    #[inline]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline]
    fn from_f32(x: f32) -> Self {
        x as f64
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self as f32
    }
    #[inline(always)]
    fn abs(self) -> Self {
        // The sign bit cleared: what `fabs` does, without the call `libm::fabs` compiles to
        // when it is not inlined across crates.
        f64::from_bits(self.to_bits() & !(1 << 63))
    }
    #[inline]
    fn sqrt(self) -> Self {
        libm::sqrt(self)
    }
    #[inline]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    const EPSILON: Self = f32::EPSILON;
    #[inline]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline]
    fn from_f32(x: f32) -> Self {
        x
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self
    }
    #[inline(always)]
    fn abs(self) -> Self {
        // The sign bit cleared: what `fabsf` does, without the call `libm::fabsf` compiled to
        // in the LP's loops on the Cortex-M4F (one per element of the pivot's `|w|` scan).
        f32::from_bits(self.to_bits() & !(1 << 31))
    }
    #[inline]
    fn sqrt(self) -> Self {
        libm::sqrtf(self)
    }
    #[inline]
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
    #[cfg(target_arch = "arm")]
    #[inline]
    fn mul_add1(out: &mut [f32], a: &[f32], s: f32) {
        let n = out.len().min(a.len());
        let blocks = n / 4;
        if blocks > 0 {
            // SAFETY: `sapo_mul_add1_f32` reads 4 * blocks floats at `a` and reads and writes
            // 4 * blocks floats at `out`, within the slices (4 * blocks <= n).
            unsafe { arm::sapo_mul_add1_f32(out.as_mut_ptr(), a.as_ptr(), blocks, s) };
        }
        mul_add1_portable(&mut out[4 * blocks..n], &a[4 * blocks..n], s);
    }
    #[cfg(target_arch = "arm")]
    #[inline]
    fn mul_add4(out: &mut [f32], c: [&[f32]; 4], s: [f32; 4]) {
        let n = c.iter().fold(out.len(), |n, c| n.min(c.len()));
        let blocks = n / 4;
        if blocks > 0 {
            let p = c.map(|c| c.as_ptr());
            // SAFETY: `sapo_mul_add4_f32` reads 4 * blocks floats at each of the four column
            // pointers and reads and writes 4 * blocks floats at `out`, within the slices.
            unsafe {
                arm::sapo_mul_add4_f32(out.as_mut_ptr(), p.as_ptr(), blocks, s[0], s[1], s[2], s[3])
            };
        }
        let t = 4 * blocks;
        mul_add4_portable(&mut out[t..n], c.map(|c| &c[t..n]), s);
    }
    #[cfg(target_arch = "arm")]
    #[inline]
    fn dot(a: &[f32], b: &[f32]) -> f32 {
        let len = a.len().min(b.len());
        let blocks = len / 4;
        let mut s = [0f32; 4];
        if blocks > 0 {
            // SAFETY: `sapo_dot4_f32` reads 4 * blocks floats at `a` and at `b`, within the
            // slices (4 * blocks <= len), and writes the four lanes to `s`.
            unsafe { arm::sapo_dot4_f32(a.as_ptr(), b.as_ptr(), blocks, s.as_mut_ptr()) };
        }
        dot_finish(s, &a[4 * blocks..len], &b[4 * blocks..len])
    }
    #[cfg(target_arch = "arm")]
    #[inline]
    fn count_below(r: &[f32], w: &[f32], t: f32, dd: f32) -> usize {
        let n = r.len().min(w.len());
        let blocks = n / 4;
        let mut done = 0;
        if blocks > 0 {
            // SAFETY: `sapo_count_below_f32` reads at most 4 * blocks floats at `r` and at
            // `w`, within the slices (4 * blocks <= n).
            done = 4 * unsafe { arm::sapo_count_below_f32(r.as_ptr(), w.as_ptr(), blocks, t, dd) };
        }
        done + count_below_portable(&r[done..n], &w[done..n], t, dd)
    }
}

/// The Cortex-M4F kernels of [`Real::mul_add1`] and [`Real::mul_add4`] for `f32`: four
/// elements per iteration, `VLDM`/`VSTM` for `out` and the columns and one unfused `VMLA.F32`
/// per product in column order (the bits of the portable loops, which the desktop runs; the
/// QEMU tests compare the two). Plain AAPCS-VFP functions: pointers and counts in r0-r2, the
/// scalars in s0-s3; s16-s23 are saved.
#[cfg(target_arch = "arm")]
mod arm {
    core::arch::global_asm!(
        ".syntax unified",
        ".thumb",
        ".fpu fpv4-sp-d16",
        ".section .text.sapo_mul_add1_f32,\"ax\",%progbits",
        ".global sapo_mul_add1_f32",
        ".type sapo_mul_add1_f32,%function",
        ".thumb_func",
        "sapo_mul_add1_f32:",
        "1:",
        "vldm r0, {{s4-s7}}",
        "vldm r1!, {{s8-s11}}",
        "vmla.f32 s4, s0, s8",
        "vmla.f32 s5, s0, s9",
        "vmla.f32 s6, s0, s10",
        "vmla.f32 s7, s0, s11",
        "vstm r0!, {{s4-s7}}",
        "subs r2, r2, #1",
        "bne 1b",
        "bx lr",
        ".size sapo_mul_add1_f32, .-sapo_mul_add1_f32",
        "",
        ".section .text.sapo_mul_add4_f32,\"ax\",%progbits",
        ".global sapo_mul_add4_f32",
        ".type sapo_mul_add4_f32,%function",
        ".thumb_func",
        "sapo_mul_add4_f32:",
        "push {{r4, r5}}",
        "vpush {{s16-s23}}",
        "ldr r3, [r1, #4]",
        "ldr r4, [r1, #8]",
        "ldr r5, [r1, #12]",
        "ldr r1, [r1]",
        "1:",
        "vldm r0, {{s4-s7}}",
        "vldm r1!, {{s8-s11}}",
        "vldm r3!, {{s12-s15}}",
        "vldm r4!, {{s16-s19}}",
        "vldm r5!, {{s20-s23}}",
        "vmla.f32 s4, s0, s8",
        "vmla.f32 s5, s0, s9",
        "vmla.f32 s6, s0, s10",
        "vmla.f32 s7, s0, s11",
        "vmla.f32 s4, s1, s12",
        "vmla.f32 s5, s1, s13",
        "vmla.f32 s6, s1, s14",
        "vmla.f32 s7, s1, s15",
        "vmla.f32 s4, s2, s16",
        "vmla.f32 s5, s2, s17",
        "vmla.f32 s6, s2, s18",
        "vmla.f32 s7, s2, s19",
        "vmla.f32 s4, s3, s20",
        "vmla.f32 s5, s3, s21",
        "vmla.f32 s6, s3, s22",
        "vmla.f32 s7, s3, s23",
        "vstm r0!, {{s4-s7}}",
        "subs r2, r2, #1",
        "bne 1b",
        "vpop {{s16-s23}}",
        "pop {{r4, r5}}",
        "bx lr",
        ".size sapo_mul_add4_f32, .-sapo_mul_add4_f32",
        "",
        ".section .text.sapo_count_below_f32,\"ax\",%progbits",
        ".global sapo_count_below_f32",
        ".type sapo_count_below_f32,%function",
        ".thumb_func",
        "sapo_count_below_f32:",
        "mov r3, r2",
        "1:",
        "vldm r0!, {{s4-s7}}",
        "vldm r1!, {{s8-s11}}",
        "vmla.f32 s4, s0, s8",
        "vmla.f32 s5, s0, s9",
        "vmla.f32 s6, s0, s10",
        "vmla.f32 s7, s0, s11",
        "vabs.f32 s4, s4",
        "vabs.f32 s5, s5",
        "vabs.f32 s6, s6",
        "vabs.f32 s7, s7",
        // `bpl`: not below (>=, or unordered for a NaN) ends the scan in this block.
        "vcmp.f32 s4, s1",
        "vmrs APSR_nzcv, fpscr",
        "bpl 2f",
        "vcmp.f32 s5, s1",
        "vmrs APSR_nzcv, fpscr",
        "bpl 2f",
        "vcmp.f32 s6, s1",
        "vmrs APSR_nzcv, fpscr",
        "bpl 2f",
        "vcmp.f32 s7, s1",
        "vmrs APSR_nzcv, fpscr",
        "bpl 2f",
        "subs r3, r3, #1",
        "bne 1b",
        "2:",
        "subs r0, r2, r3",
        "bx lr",
        ".size sapo_count_below_f32, .-sapo_count_below_f32",
        "",
        ".section .text.sapo_dot4_f32,\"ax\",%progbits",
        ".global sapo_dot4_f32",
        ".type sapo_dot4_f32,%function",
        ".thumb_func",
        "sapo_dot4_f32:",
        "vmov.f32 s0, #1.0",
        "vsub.f32 s0, s0, s0",
        "vmov.f32 s1, s0",
        "vmov.f32 s2, s0",
        "vmov.f32 s3, s0",
        "1:",
        "vldm r0!, {{s4-s7}}",
        "vldm r1!, {{s8-s11}}",
        "vmla.f32 s0, s4, s8",
        "vmla.f32 s1, s5, s9",
        "vmla.f32 s2, s6, s10",
        "vmla.f32 s3, s7, s11",
        "subs r2, r2, #1",
        "bne 1b",
        "vstm r3, {{s0-s3}}",
        "bx lr",
        ".size sapo_dot4_f32, .-sapo_dot4_f32",
    );

    extern "C" {
        /// `out[i] += s a[i]` for `4 blocks` elements (`blocks >= 1`).
        pub fn sapo_mul_add1_f32(out: *mut f32, a: *const f32, blocks: usize, s: f32);
        /// `out[i] = (((out[i] + s0 c0[i]) + s1 c1[i]) + s2 c2[i]) + s3 c3[i]` for `4 blocks`
        /// elements (`blocks >= 1`), `cols` pointing at the four column pointers.
        pub fn sapo_mul_add4_f32(
            out: *mut f32,
            cols: *const *const f32,
            blocks: usize,
            s0: f32,
            s1: f32,
            s2: f32,
            s3: f32,
        );
        /// The four lanes of a dot product over `4 blocks` elements (`blocks >= 1`), lane
        /// `i mod 4` for element `i`, from +0, into `lanes[0..4]`.
        pub fn sapo_dot4_f32(a: *const f32, b: *const f32, blocks: usize, lanes: *mut f32);
        /// The number of whole blocks of 4 (of `blocks`) whose every element has
        /// `|r[i] + t w[i]| < dd` (unfused `VMLA.F32`), stopping at the first block with one
        /// that has not.
        pub fn sapo_count_below_f32(
            r: *const f32,
            w: *const f32,
            blocks: usize,
            t: f32,
            dd: f32,
        ) -> usize;
    }
}

#[cfg(test)]
mod tests {
    use super::Real;

    /// `mul_add4` is four `mul_add1` passes in column order, bit for bit (what lets the LP
    /// group its columns freely), for both scalar types.
    fn four_passes_in_one<T: Real>() {
        let v = |i: usize, k: usize| T::from_f64(((i * 7 + k * 13) % 17) as f64 / 3.0 - 2.7);
        for len in [0usize, 1, 3, 4, 5, 8, 354] {
            let c: [std::vec::Vec<T>; 4] =
                core::array::from_fn(|k| (0..len).map(|i| v(i, k + 1)).collect());
            let s = [0.1, -2.5, 1e-3, 7.0].map(T::from_f64);
            let mut a: std::vec::Vec<T> = (0..len).map(|i| v(i, 0)).collect();
            let mut b = a.clone();
            T::mul_add4(&mut a, [&c[0], &c[1], &c[2], &c[3]], s);
            for k in 0..4 {
                T::mul_add1(&mut b, &c[k], s[k]);
            }
            assert_eq!(a, b, "len {len}");
            assert!(len == 0 || a[0] != v(0, 0));
        }
    }

    #[test]
    fn mul_add4_is_four_mul_add1_passes() {
        four_passes_in_one::<f32>();
        four_passes_in_one::<f64>();
    }
}
