//! Fixed-point helpers of the quantised network, with TFLite / gemmlowp reference semantics:
//! Q31 multipliers and shifts, the saturating rounding doubling high multiply, rounding
//! divide by a power of two, and symmetric int8 / int16 quantisation (round half away from
//! zero, saturating). Bit-exact with TFLite's reference kernels; the tests in
//! [`crate::net::qnet`] pin their reference values.

/// Splits a positive real multiplier into a Q31 mantissa and a power-of-two shift, as TFLite's
/// `QuantizeMultiplier`: `m ~= q * 2^(shift - 31)` with `q` in `[2^30, 2^31)`. Returns `(0, 0)`
/// for `m <= 0` or non-finite `m`, and for multipliers below `2^-31` (they round to zero).
///
/// ```
/// use sapo_core::net::qnet::quantize_multiplier;
/// assert_eq!(quantize_multiplier(0.5), (1 << 30, 0));
/// assert_eq!(quantize_multiplier(1.0), (1 << 30, 1));
/// let (q, s) = quantize_multiplier(0.0123);
/// assert!((q as f64 * 2f64.powi(s - 31) - 0.0123).abs() < 1e-11);
/// ```
pub fn quantize_multiplier(m: f64) -> (i32, i32) {
    if !(m > 0.0) || !m.is_finite() {
        return (0, 0);
    }
    // frexp: m = frac * 2^exp, frac in [0.5, 1).
    let mut exp = 0i32;
    let mut frac = m;
    while frac >= 1.0 {
        frac *= 0.5;
        exp += 1;
    }
    while frac < 0.5 {
        frac *= 2.0;
        exp -= 1;
    }
    // frac * 2^31, rounded half away from zero like TfLiteRound.
    let mut q = libm::round(frac * (1u64 << 31) as f64) as i64;
    if q == 1i64 << 31 {
        q /= 2;
        exp += 1;
    }
    if exp < -31 {
        return (0, 0);
    }
    if exp > 30 {
        // TFLite caps the left shift at 30; a multiplier that large is a broken calibration.
        return (i32::MAX, 30);
    }
    (q as i32, exp)
}

/// `round(a * b / 2^31)` with gemmlowp's saturation of the single overflow case.
#[inline]
pub fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    let ab = a as i64 * b as i64;
    let nudge: i64 = if ab >= 0 { 1 << 30 } else { 1 - (1 << 30) };
    // Division truncating toward zero, as in gemmlowp (not an arithmetic shift).
    ((ab + nudge) / (1i64 << 31)) as i32
}

/// `x / 2^exponent` rounded half away from zero (gemmlowp `RoundingDivideByPOT`).
#[inline]
pub fn rounding_divide_by_pot(x: i32, exponent: i32) -> i32 {
    if exponent <= 0 {
        return x;
    }
    let e = exponent.min(31) as u32;
    let mask: i32 = ((1i64 << e) - 1) as i32;
    let remainder = x & mask;
    let threshold = (mask >> 1) + (x < 0) as i32;
    (x >> e) + (remainder > threshold) as i32
}

/// TFLite's `MultiplyByQuantizedMultiplier`: `x * q * 2^(shift - 31)` with round-to-nearest.
/// A positive shift is applied (saturating) before the high multiply, a negative one after.
#[inline]
pub fn multiply_by_quantized_multiplier(x: i32, q: i32, shift: i32) -> i32 {
    let left = if shift > 0 { shift.min(30) } else { 0 };
    let right = if shift > 0 { 0 } else { -shift };
    let xs = x.saturating_mul(1i32 << left);
    rounding_divide_by_pot(saturating_rounding_doubling_high_mul(xs, q), right)
}

/// Symmetric int8 quantisation of one weight (`inv_scale = 1 / s`), rounding half away from
/// zero and saturating at `+-127`. The offline quantiser ([`crate::model::quantise`]) uses it for the
/// weights. The caller guarantees `v` is finite.
#[inline]
pub fn quantize_symmetric(v: f32, inv_scale: f32) -> i8 {
    // The clamp keeps the range symmetric.
    round_half_away(v * inv_scale).clamp(-127, 127) as i8
}

/// `t` rounded half away from zero to an `i32`, saturating (`as` saturates and maps NaN to 0):
/// the rounding of every quantiser here (weights, activations, folded accumulators), as in
/// TFLite's `TfLiteRound`.
#[inline]
pub fn round_half_away(t: f32) -> i32 {
    (if t >= 0.0 { t + 0.5 } else { t - 0.5 }) as i32
}

/// Largest int16 activation code: inputs are symmetric in `[-ACT_MAX, ACT_MAX]`, hidden
/// activations (after the fused ReLU) in `[0, ACT_MAX]`.
pub const ACT_MAX: i16 = 32767;

/// Symmetric int16 quantisation of one activation (`inv_scale = 1 / s`), rounding half away
/// from zero and saturating at `+-32767` (never `-32768`, so the range stays symmetric and the
/// accumulator bound of the module docs holds). The host exporter and the tests use this very
/// function. The caller guarantees `v` is finite (a NaN would map to 0).
#[inline]
pub fn quantize_symmetric_i16(v: f32, inv_scale: f32) -> i16 {
    // The clamp keeps the range symmetric.
    round_half_away(v * inv_scale).clamp(-(ACT_MAX as i32), ACT_MAX as i32) as i16
}
