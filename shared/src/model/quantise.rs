//! Post-training quantisation of the per-candidate MLP (int8 weights, int16 activations):
//! calibration of the activation scales and conversion of f32 weights into a [`QNetWire`] (the
//! payload of `weights.bin`).
//!
//! The scheme is the one [`crate::net::qnet`] documents (TFLite's 16x8 scheme): weights symmetric
//! int8 per output channel, inputs symmetric int16 per block, hidden activations symmetric
//! int16 per tensor (zero point 0, ReLU outputs in `[0, 32767]`), int32 biases, Q31
//! requantisation multipliers. Scales come from the largest magnitude seen on calibration rows
//! ([`Calibrator`]; the host feeds it rows of states from training pairs): with 32767 levels
//! the max calibration leaves a resolution of `max / 32767`, so clipping calibration
//! (percentiles) buys nothing, while an outlier row beyond the calibrated range saturates
//! instead of wrapping.
//!
//! **Why this lives in the core and not only in the host exporter:** it is pure arithmetic,
//! and the core's own tests (int8 against the f32 reference) need exactly the quantiser the
//! exporter uses. It allocates nothing: the caller lends the output buffers ([`QuantStore`],
//! sized by [`StoreSizes`]); the host owns them as `Vec`s.

use crate::model::blob::{Bytes, LayerWire, QNetWire};
use crate::net::qnet::{
    quantize_multiplier, quantize_symmetric, F32Net, Features, QNetError, ACT_MAX, BLOCKS_MAX,
    H_MAX,
};
use crate::{M_MAX, N_MAX};
use core::fmt;

/// Zero point of the hidden activations: 0 (symmetric int16; ReLU outputs use `[0, 32767]`).
pub const HIDDEN_ZERO_POINT: i8 = 0;

/// Activation levels per sign (`i16` symmetric: `[-32767, 32767]`).
const LEVELS: f32 = ACT_MAX as f32;

/// Why quantisation was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum QuantError {
    /// Shapes of the network, the bounds or the store disagree (`what`).
    Shape(&'static str),
    /// A size beyond the core's capacity (`what`).
    Capacity(&'static str),
    /// No calibration rows were observed.
    NoCalibration,
    /// A forward pass of the f32 network failed during calibration.
    Net(QNetError),
}

impl fmt::Display for QuantError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            QuantError::Shape(w) => write!(f, "quantise: shape mismatch: {w}"),
            QuantError::Capacity(w) => write!(f, "quantise: {w} exceeds the core's capacity"),
            QuantError::NoCalibration => write!(f, "quantise: no calibration rows"),
            QuantError::Net(e) => write!(f, "quantise: {e}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for QuantError {}

impl From<QNetError> for QuantError {
    fn from(e: QNetError) -> Self {
        QuantError::Net(e)
    }
}

/// Running maxima of the input blocks and hidden activations over calibration rows.
#[derive(Clone, Copy, Debug)]
pub struct Calibrator {
    n: usize,
    blocks: usize,
    max_in: [f32; BLOCKS_MAX],
    max_h1: f32,
    max_h2: f32,
    rows: usize,
}

impl Calibrator {
    /// A calibrator for rows of `features.blocks()` blocks of `n` values.
    pub fn new(n: usize, features: Features) -> Self {
        Calibrator {
            n,
            blocks: features.blocks(),
            max_in: [0.0; BLOCKS_MAX],
            max_h1: 0.0,
            max_h2: 0.0,
            rows: 0,
        }
    }

    /// Runs the f32 network on `row` and records the magnitudes.
    pub fn observe(&mut self, net: &F32Net<'_>, row: &[f32]) -> Result<(), QuantError> {
        if row.len() != self.blocks * self.n || net.in_dim() != row.len() {
            return Err(QuantError::Shape("calibration row length"));
        }
        let (h1, h2) = net.hidden();
        let mut a1 = [0f32; H_MAX];
        let mut a2 = [0f32; H_MAX];
        net.forward(row, Some(&mut a1[..h1]), Some(&mut a2[..h2]))?;
        for (b, blk) in row.chunks_exact(self.n).enumerate() {
            let m = blk.iter().fold(0f32, |a, v| a.max(v.abs()));
            self.max_in[b] = self.max_in[b].max(m);
        }
        self.max_h1 = a1[..h1].iter().fold(self.max_h1, |a, &v| a.max(v));
        self.max_h2 = a2[..h2].iter().fold(self.max_h2, |a, &v| a.max(v));
        self.rows += 1;
        Ok(())
    }

    /// Rows observed.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Largest `|x|` per input block.
    pub fn max_input(&self, b: usize) -> f32 {
        self.max_in[b.min(BLOCKS_MAX - 1)]
    }

    /// Largest hidden activations `(h1, h2)`.
    pub fn max_hidden(&self) -> (f32, f32) {
        (self.max_h1, self.max_h2)
    }
}

/// Buffer sizes (bytes) one layer needs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LayerSizes {
    /// `out * in`.
    pub weights: usize,
    /// `4 out` each for the weight scales, biases and (hidden layers) multipliers.
    pub per_channel: usize,
    /// `out` shifts (hidden layers), 0 for the head.
    pub shifts: usize,
}

/// Buffer sizes of the three layers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StoreSizes {
    /// Layer 1, 2 and the head.
    pub layers: [LayerSizes; 3],
}

impl StoreSizes {
    /// Sizes for `in_dim -> h1 -> h2 -> 1`.
    pub fn new(in_dim: usize, h1: usize, h2: usize) -> Self {
        let l = |o: usize, i: usize, hidden: bool| LayerSizes {
            weights: o * i,
            per_channel: 4 * o,
            shifts: if hidden { o } else { 0 },
        };
        StoreSizes {
            layers: [l(h1, in_dim, true), l(h2, h1, true), l(1, h2, false)],
        }
    }
}

/// The output buffers of one layer (lengths from [`LayerSizes`]).
#[derive(Debug)]
pub struct LayerStore<'s> {
    /// int8 weights.
    pub weights: &'s mut [u8],
    /// f32 LE weight scales.
    pub w_scale: &'s mut [u8],
    /// i32 LE biases.
    pub bias: &'s mut [u8],
    /// i32 LE multipliers (empty for the head).
    pub mult: &'s mut [u8],
    /// i8 shifts (empty for the head).
    pub shift: &'s mut [u8],
}

/// The output buffers of the three layers.
#[derive(Debug)]
pub struct QuantStore<'s> {
    /// Layer 1, 2 and the head.
    pub layers: [LayerStore<'s>; 3],
}

/// What the quantiser needs besides the network.
#[derive(Clone, Copy, Debug)]
pub struct QuantSpec<'a> {
    /// Gap components per block.
    pub n: usize,
    /// Candidate actuators.
    pub m: usize,
    /// Feature variant.
    pub features: Features,
    /// Lower force bounds (length m).
    pub lo: &'a [f32],
    /// Upper force bounds (length m).
    pub hi: &'a [f32],
}

/// Quantises `net` with the scales of `cal` into `store`; returns the blob payload borrowing
/// it. Encode it with [`crate::model::blob::encode_qnet`]. Weights are rounded to the nearest code.
pub fn quantise<'s>(
    net: &F32Net<'_>,
    cal: &Calibrator,
    spec: &QuantSpec<'_>,
    store: QuantStore<'s>,
) -> Result<QNetWire<'s>, QuantError> {
    quantise_rounded(net, net, cal, spec, store)
}

/// [`quantise`] with the weight scales of `net` (per output channel, `max |W[c]| / 127`) but
/// the codes and biases of `rounded`, a network of the same shape whose weights the caller
/// already rounded onto that grid (`W' = s_w[c] q`, e.g. by the host's GPTQ pass, which
/// chooses the codes jointly instead of one at a time) and whose biases it may have
/// corrected. Each code is `round(W' / s_w[c])` clamped to `[-127, 127]`, so weights off the
/// grid still give a valid blob.
pub fn quantise_rounded<'s>(
    net: &F32Net<'_>,
    rounded: &F32Net<'_>,
    cal: &Calibrator,
    spec: &QuantSpec<'_>,
    store: QuantStore<'s>,
) -> Result<QNetWire<'s>, QuantError> {
    if rounded.in_dim() != net.in_dim() || rounded.hidden() != net.hidden() {
        return Err(QuantError::Shape("rounded network shape != network shape"));
    }
    let blocks = spec.features.blocks();
    let in_dim = blocks * spec.n;
    if spec.n == 0 || spec.m == 0 {
        return Err(QuantError::Shape("n or m is zero"));
    }
    if spec.n > N_MAX || spec.m > M_MAX {
        return Err(QuantError::Capacity("n or m"));
    }
    if net.in_dim() != in_dim || cal.n != spec.n || cal.blocks != blocks {
        return Err(QuantError::Shape("in_dim != blocks * n"));
    }
    if spec.lo.len() != spec.m || spec.hi.len() != spec.m {
        return Err(QuantError::Shape("bounds length != m"));
    }
    if cal.rows == 0 {
        return Err(QuantError::NoCalibration);
    }
    if !spec.features.duals() && net.duals_weight() != 0.0 {
        return Err(QuantError::Shape("duals weight without the duals features"));
    }
    let (h1, h2) = net.hidden();
    let sizes = StoreSizes::new(in_dim, h1, h2);
    for (st, sz) in store.layers.iter().zip(sizes.layers.iter()) {
        if st.weights.len() != sz.weights
            || st.w_scale.len() != sz.per_channel
            || st.bias.len() != sz.per_channel
            || st.mult.len() != if sz.shifts > 0 { sz.per_channel } else { 0 }
            || st.shift.len() != sz.shifts
        {
            return Err(QuantError::Shape("store buffers do not match StoreSizes"));
        }
    }
    let (w1, _, w2, _, w3, _) = net.params();
    let (r1, b1, r2, b2, r3, b3) = rounded.params();
    // Input scales per block; a block never seen non-zero gets an arbitrary positive scale.
    let mut input_scale = heapless::Vec::<f32, BLOCKS_MAX>::new();
    let mut block_mult = heapless::Vec::<(i32, i8), BLOCKS_MAX>::new();
    let s_of = |max: f32, levels: f32| {
        if max > 0.0 {
            max / levels
        } else {
            1.0 / levels
        }
    };
    for b in 0..blocks {
        let _ = input_scale.push(s_of(cal.max_in[b], LEVELS));
    }
    for b in 0..blocks {
        let (q, s) = quantize_multiplier(input_scale[b] as f64 / input_scale[0] as f64);
        let _ = block_mult.push((q, s as i8));
    }
    let s_h1 = s_of(cal.max_h1, LEVELS);
    let s_h2 = s_of(cal.max_h2, LEVELS);
    let [st1, st2, st3] = store.layers;
    let enc1 = layer((w1, r1), b1, h1, in_dim, input_scale[0], 0, Some(s_h1), st1);
    let enc2 = layer(
        (w2, r2),
        b2,
        h2,
        h1,
        s_h1,
        HIDDEN_ZERO_POINT,
        Some(s_h2),
        st2,
    );
    let b3s = [b3];
    let adv = layer((w3, r3), &b3s, 1, h2, s_h2, HIDDEN_ZERO_POINT, None, st3);
    let out_scale = s_h2 * le_f32(adv.w_scale.0, 0);
    let mut lo = heapless::Vec::new();
    let mut hi = heapless::Vec::new();
    for j in 0..spec.m {
        let _ = lo.push(spec.lo[j]);
        let _ = hi.push(spec.hi[j]);
    }
    Ok(QNetWire {
        n: spec.n as u16,
        m: spec.m as u8,
        features: spec.features.code(),
        in_dim: in_dim as u16,
        lo,
        hi,
        input_scale,
        block_mult,
        enc1,
        enc2,
        adv,
        out_scale,
        // Unbound until the exporter names the surrogate (`QNetWire::plant`).
        plant: 0,
        // The duals term is added to the dequantised advantage in f32 (see `Features`).
        duals: net.duals_weight(),
    })
}

fn le_f32(b: &[u8], i: usize) -> f32 {
    f32::from_le_bytes([b[4 * i], b[4 * i + 1], b[4 * i + 2], b[4 * i + 3]])
}

fn round_i32(x: f64) -> i32 {
    let r = libm::round(x);
    if r >= i32::MAX as f64 {
        i32::MAX
    } else if r <= i32::MIN as f64 {
        i32::MIN
    } else {
        r as i32
    }
}

/// The int8 step of one output channel's weights: `max |w| / 127` (1 for an all-zero row).
/// Host-side rounding that must land on the exporter's grid (GPTQ) uses this very rule.
pub fn weight_scale(row: &[f32]) -> f32 {
    let amax = row.iter().fold(0f32, |a, v| a.max(v.abs()));
    if amax > 0.0 {
        amax / 127.0
    } else {
        1.0
    }
}

/// Quantises one layer into its store: scales from `w.0`, codes from `w.1` (the same weights,
/// or weights already rounded onto that grid). `s_out = None` marks the head (not
/// requantised).
#[allow(clippy::too_many_arguments)]
fn layer<'s>(
    (w, wr): (&[f32], &[f32]),
    b: &[f32],
    out: usize,
    inp: usize,
    s_in: f32,
    zp_in: i8,
    s_out: Option<f32>,
    st: LayerStore<'s>,
) -> LayerWire<'s> {
    for c in 0..out {
        let row = &w[c * inp..(c + 1) * inp];
        let sw = weight_scale(row);
        let inv = 1.0 / sw;
        let mut qsum: i64 = 0;
        let row_r = &wr[c * inp..(c + 1) * inp];
        for (o, &v) in st.weights[c * inp..(c + 1) * inp].iter_mut().zip(row_r) {
            let q = quantize_symmetric(v, inv);
            qsum += q as i64;
            *o = q as u8;
        }
        let acc_scale = s_in as f64 * sw as f64;
        let bq = round_i32(b[c] as f64 / acc_scale) as i64 - zp_in as i64 * qsum;
        let bq = bq.clamp(i32::MIN as i64, i32::MAX as i64) as i32;
        st.w_scale[4 * c..4 * c + 4].copy_from_slice(&sw.to_le_bytes());
        st.bias[4 * c..4 * c + 4].copy_from_slice(&bq.to_le_bytes());
        if let Some(so) = s_out {
            let (q, sh) = quantize_multiplier(acc_scale / so as f64);
            st.mult[4 * c..4 * c + 4].copy_from_slice(&q.to_le_bytes());
            st.shift[c] = sh as i8 as u8;
        }
    }
    LayerWire {
        out_dim: out as u16,
        in_dim: inp as u16,
        s_in,
        zp_in,
        s_out: s_out.unwrap_or(0.0),
        zp_out: if s_out.is_some() {
            HIDDEN_ZERO_POINT
        } else {
            0
        },
        weights: Bytes(st.weights),
        w_scale: Bytes(st.w_scale),
        bias: Bytes(st.bias),
        mult: Bytes(st.mult),
        shift: Bytes(st.shift),
    }
}
