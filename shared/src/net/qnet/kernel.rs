//! The int8-weight x int16-activation inner-product kernels of the Q-network (see the
//! [`crate::net::qnet`] module docs for the packing): `SXTB16` / `SMLAD` inline assembly on
//! ARMv7E-M, a bit-exact emulation elsewhere, and the portable reference they are checked
//! against.

/// Bit-exact software versions of `SXTB16`, `SXTB16 ROR #8` and `SMLAD`, used on every
/// target that is not ARM and by the tests that check the packing on the host.
pub mod emulated {
    /// `SXTB16`: sign-extends bytes 0 and 2 into the low and high halfwords.
    #[inline(always)]
    pub fn sxtb16(x: u32) -> u32 {
        let lo = (x as u8 as i8 as i16) as u16 as u32;
        let hi = ((x >> 16) as u8 as i8 as i16) as u16 as u32;
        lo | (hi << 16)
    }

    /// `SXTB16 ..., ROR #8`: sign-extends bytes 1 and 3.
    #[inline(always)]
    pub fn sxtb16_ror8(x: u32) -> u32 {
        sxtb16(x.rotate_right(8))
    }

    /// `SMLAD`: `acc + lo(a) lo(b) + hi(a) hi(b)` on signed halfwords, wrapping.
    #[inline(always)]
    pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let p0 = (a as u16 as i16 as i32) * (b as u16 as i16 as i32);
        let p1 = ((a >> 16) as u16 as i16 as i32) * ((b >> 16) as u16 as i16 as i32);
        acc.wrapping_add(p0).wrapping_add(p1)
    }
}

#[cfg(target_arch = "arm")]
mod isa {
    use core::arch::asm;

    #[inline(always)]
    pub fn sxtb16(x: u32) -> u32 {
        let r: u32;
        // SAFETY: a pure register-to-register instruction of ARMv7E-M (DSP extension).
        unsafe {
            asm!("sxtb16 {0}, {1}", out(reg) r, in(reg) x, options(pure, nomem, nostack, preserves_flags))
        };
        r
    }

    #[inline(always)]
    pub fn sxtb16_ror8(x: u32) -> u32 {
        let r: u32;
        // SAFETY: as above.
        unsafe {
            asm!("sxtb16 {0}, {1}, ror #8", out(reg) r, in(reg) x, options(pure, nomem, nostack, preserves_flags))
        };
        r
    }

    #[inline(always)]
    pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
        let r: i32;
        // SAFETY: register-only; it may set the sticky Q flag, which nothing reads (so the
        // asm does not claim to preserve flags).
        unsafe {
            asm!("smlad {0}, {1}, {2}, {3}", out(reg) r, in(reg) a, in(reg) b, in(reg) acc, options(pure, nomem, nostack))
        };
        r
    }
}

#[cfg(not(target_arch = "arm"))]
use emulated as isa;

/// Whether the kernels use the real DSP instructions (`true` on ARM).
pub const NATIVE_DSP: bool = cfg!(target_arch = "arm");

/// Words needed to pack `len` values (two per group of four; the tail stays `i16`).
#[inline]
pub const fn packed_words(len: usize) -> usize {
    (len / 4) * 2
}

/// Packs `x` into SXTB16 order: for group `g`, `out[2g] = (x[4g], x[4g+2])` and
/// `out[2g+1] = (x[4g+1], x[4g+3])` as signed 16-bit halves (low, high). The last
/// `len % 4` values are not packed (the kernels read them from `x`).
///
/// Returns the number of words written; `out` must hold [`packed_words`]`(x.len())`
/// (extra values of `x` are not packed if it is shorter).
pub fn pack(x: &[i16], out: &mut [u32]) -> usize {
    let mut w = 0;
    for (g, o) in x.chunks_exact(4).zip(out.chunks_exact_mut(2)) {
        o[0] = pair(g[0], g[2]);
        o[1] = pair(g[1], g[3]);
        w += 2;
    }
    w
}

/// Packs two vectors of equal length interleaved for [`dot_pair_packed`]: group `g` is
/// `[a02, a13, b02, b13]` (four words). Returns the words written.
pub fn pack_pair(xa: &[i16], xb: &[i16], out: &mut [u32]) -> usize {
    let mut w = 0;
    for ((ga, gb), o) in xa
        .chunks_exact(4)
        .zip(xb.chunks_exact(4))
        .zip(out.chunks_exact_mut(4))
    {
        o[0] = pair(ga[0], ga[2]);
        o[1] = pair(ga[1], ga[3]);
        o[2] = pair(gb[0], gb[2]);
        o[3] = pair(gb[1], gb[3]);
        w += 4;
    }
    w
}

#[inline(always)]
pub(crate) fn pair(lo: i16, hi: i16) -> u32 {
    (lo as u16 as u32) | ((hi as u16 as u32) << 16)
}

#[inline(always)]
fn word(w: &[i8]) -> u32 {
    // Four weights as one little-endian word (one LDR on ARMv7E-M, which allows unaligned
    // word loads from normal memory).
    u32::from_le_bytes([w[0] as u8, w[1] as u8, w[2] as u8, w[3] as u8])
}

/// The portable reference `sum_i w_i x_i` of int8 weights and int16 activations (four
/// independent accumulators; exact, i.e. no overflow, while `len * 127 * 32768 < 2^31`,
/// which holds for `len <= N_MAX`, see the module docs).
pub fn dot_ref(w: &[i8], x: &[i16]) -> i32 {
    let (mut a0, mut a1, mut a2, mut a3) = (0i32, 0i32, 0i32, 0i32);
    let mut wc = w.chunks_exact(4);
    let mut xc = x.chunks_exact(4);
    for (a, b) in (&mut wc).zip(&mut xc) {
        a0 = a0.wrapping_add(a[0] as i32 * b[0] as i32);
        a1 = a1.wrapping_add(a[1] as i32 * b[1] as i32);
        a2 = a2.wrapping_add(a[2] as i32 * b[2] as i32);
        a3 = a3.wrapping_add(a[3] as i32 * b[3] as i32);
    }
    let tail = wc
        .remainder()
        .iter()
        .zip(xc.remainder())
        .fold(0i32, |s, (&a, &b)| s.wrapping_add(a as i32 * b as i32));
    a0.wrapping_add(a1)
        .wrapping_add(a2)
        .wrapping_add(a3)
        .wrapping_add(tail)
}

/// `(wa . x, wb . x)` with `x` given packed (`xp`, from [`pack`]) plus its unpacked tail
/// values (`xt = &x[4 * (len / 4)..]`). `wa`, `wb` have the length of `x`.
#[inline]
pub fn dot2_packed(wa: &[i8], wb: &[i8], xp: &[u32], xt: &[i16]) -> (i32, i32) {
    // One index over slices cut to a common length, so that the bounds checks fold away
    // and the loop keeps its two accumulators and three pointers in registers.
    let groups = (wa.len() / 4).min(wb.len() / 4).min(xp.len() / 2);
    let (a4, at) = wa.split_at(4 * groups);
    let (b4, bt) = wb.split_at(4 * groups);
    let x2 = &xp[..2 * groups];
    let (mut sa, mut sb) = (0i32, 0i32);
    for g in 0..groups {
        let (x02, x13) = (x2[2 * g], x2[2 * g + 1]);
        let wa = word(&a4[4 * g..4 * g + 4]);
        let wb = word(&b4[4 * g..4 * g + 4]);
        sa = isa::smlad(isa::sxtb16(wa), x02, sa);
        sa = isa::smlad(isa::sxtb16_ror8(wa), x13, sa);
        sb = isa::smlad(isa::sxtb16(wb), x02, sb);
        sb = isa::smlad(isa::sxtb16_ror8(wb), x13, sb);
    }
    for ((&a, &b), &x) in at.iter().zip(bt).zip(xt) {
        sa = sa.wrapping_add(a as i32 * x as i32);
        sb = sb.wrapping_add(b as i32 * x as i32);
    }
    (sa, sb)
}

/// `(w . xa, w . xb)`: one weight row against two inputs packed by [`pack_pair`] (tails
/// `ta`, `tb` unpacked). Each weight word is loaded and split once for both inputs, which
/// is what makes scoring two candidates together cheaper than one at a time.
#[inline(always)]
pub fn dot_pair_packed(w: &[i8], xp: &[u32], ta: &[i16], tb: &[i16]) -> (i32, i32) {
    let groups = (w.len() / 4).min(xp.len() / 4);
    let (w4, wt) = w.split_at(4 * groups);
    let x4 = &xp[..4 * groups];
    let (mut sa, mut sb) = pair_groups(w4, x4);
    for ((&a, &x), &y) in wt.iter().zip(ta).zip(tb) {
        sa = sa.wrapping_add(a as i32 * x as i32);
        sb = sb.wrapping_add(a as i32 * y as i32);
    }
    (sa, sb)
}

/// The group loop of [`dot_pair_packed`] (`w.len() = 4 g`, `x.len() = 4 g`), portable.
#[cfg(not(target_arch = "arm"))]
#[inline(always)]
fn pair_groups(w4: &[i8], x4: &[u32]) -> (i32, i32) {
    pair_groups_portable(w4, x4)
}

#[inline(always)]
fn pair_groups_portable(w4: &[i8], x4: &[u32]) -> (i32, i32) {
    let groups = (w4.len() / 4).min(x4.len() / 4);
    let (mut sa, mut sb) = (0i32, 0i32);
    for g in 0..groups {
        let ww = word(&w4[4 * g..4 * g + 4]);
        let (lo, hi) = (isa::sxtb16(ww), isa::sxtb16_ror8(ww));
        sa = isa::smlad(lo, x4[4 * g], sa);
        sa = isa::smlad(hi, x4[4 * g + 1], sa);
        sb = isa::smlad(lo, x4[4 * g + 2], sb);
        sb = isa::smlad(hi, x4[4 * g + 3], sb);
    }
    (sa, sb)
}

/// The group loop of [`dot_pair_packed`] on the Cortex-M4: two groups (16 MACs) in 18
/// instructions. `LDR` may read the weights unaligned (allowed on ARMv7-M); `LDM` reads the
/// word-aligned packed inputs; the odd last group runs in the portable loop.
#[cfg(target_arch = "arm")]
#[inline(always)]
fn pair_groups(w4: &[i8], x4: &[u32]) -> (i32, i32) {
    let groups = (w4.len() / 4).min(x4.len() / 4);
    let pairs = groups / 2;
    let (mut sa, mut sb) = (0i32, 0i32);
    if pairs > 0 {
        // SAFETY: the loop reads 8 * pairs bytes of `w4` and 8 * pairs words of `x4`, both
        // within the slices (pairs <= groups / 2); it writes only registers. `subs` sets
        // the flags, so they are not declared preserved.
        unsafe {
            core::arch::asm!(
                "2:",
                "ldr {w}, [{wp}], #4",
                "ldm {xp}!, {{r0, r1, r2, r3}}",
                "sxtb16 {lo}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {sa}, {lo}, r0, {sa}",
                "smlad {sa}, {w}, r1, {sa}",
                "smlad {sb}, {lo}, r2, {sb}",
                "smlad {sb}, {w}, r3, {sb}",
                "ldr {w}, [{wp}], #4",
                "ldm {xp}!, {{r0, r1, r2, r3}}",
                "sxtb16 {lo}, {w}",
                "sxtb16 {w}, {w}, ror #8",
                "smlad {sa}, {lo}, r0, {sa}",
                "smlad {sa}, {w}, r1, {sa}",
                "smlad {sb}, {lo}, r2, {sb}",
                "smlad {sb}, {w}, r3, {sb}",
                "subs {cnt}, {cnt}, #1",
                "bne 2b",
                wp = inout(reg) w4.as_ptr() => _,
                xp = inout(reg) x4.as_ptr() => _,
                cnt = inout(reg) pairs => _,
                w = out(reg) _,
                lo = out(reg) _,
                sa = inout(reg) sa,
                sb = inout(reg) sb,
                out("r0") _,
                out("r1") _,
                out("r2") _,
                out("r3") _,
                options(nostack, readonly),
            );
        }
    }
    if groups % 2 == 1 {
        let g = groups - 1;
        let (a, b) = pair_groups_portable(&w4[4 * g..4 * g + 4], &x4[4 * g..4 * g + 4]);
        sa = sa.wrapping_add(a);
        sb = sb.wrapping_add(b);
    }
    (sa, sb)
}

/// `w . x` with `x` packed as for [`dot2_packed`].
#[inline]
pub fn dot1_packed(w: &[i8], xp: &[u32], xt: &[i16]) -> i32 {
    let mut s = 0i32;
    let mut c = w.chunks_exact(4);
    for (a, x) in (&mut c).zip(xp.chunks_exact(2)) {
        let wa = word(a);
        s = isa::smlad(isa::sxtb16(wa), x[0], s);
        s = isa::smlad(isa::sxtb16_ror8(wa), x[1], s);
    }
    for (&a, &x) in c.remainder().iter().zip(xt) {
        s = s.wrapping_add(a as i32 * x as i32);
    }
    s
}
