//! The quantised Q-network the controller runs (int8 weights, int16 activations, int32
//! accumulators): a per-candidate MLP scored row by row, with a masked argmax over the
//! candidates.
//!
//! # The network
//! For every unchosen actuator `e` the input row is `x_e = [u_e | psi | (delta)]`, blocks of `n`
//! values each: `u_e` = the column of `U` projected off the chosen span and normalised, `psi` =
//! the gap projected the same way and normalised, and in the `paper+delta` variant `delta` = the
//! normalised current gap. The same encoder scores every row:
//!
//! ```text
//!   h1 = ReLU(W1 x + b1)      W1: H1 x in_dim   (in_dim = blocks * n)
//!   h2 = ReLU(W2 h1 + b2)     W2: H2 x H1
//!   A  = w3 . h2 + b3         w3: 1 x H2        (the advantage head; argmax Q = argmax A)
//! ```
//!
//! # Quantisation (TFLite's 16x8 scheme: int8 weights, int16 activations)
//! - Weights: symmetric int8 in `[-127, 127]` per output channel, `W = s_w[c] q_w`.
//! - Inputs: symmetric int16 in `[-32767, 32767]` per block (`x_b = s_b q_b`, zero point 0,
//!   [`quantize_symmetric_i16`]): the blocks are unit vectors but their entries are
//!   distributed differently (a projected actuator column is peaked, the gap is spread), so
//!   each block gets its own calibrated scale.
//! - Hidden activations: symmetric int16 per tensor with zero point 0 (`h = s_h q_h`): after
//!   the ReLU only `[0, max]` is used, so the codes are `[0, 32767]` (15 bits; an asymmetric
//!   zero point `-32768` would add one bit, which is worth nothing at this resolution and
//!   would need a zero-point fold into the bias; TFLite's 16x8 scheme is symmetric too).
//! - Biases: int32 at the accumulator scale `s_in s_w[c]`.
//! - Requantisation: `q_out = clamp(MBQM(acc, M_c), 0, 32767)` with `M_c = s_in s_w[c] /
//!   s_out` as a Q31 multiplier and a shift ([`quantize_multiplier`],
//!   [`multiply_by_quantized_multiplier`], bit-exact with TFLite's reference / gemmlowp); the
//!   lower clamp at 0 is the fused ReLU.
//! - The head is not requantised: `A = out_scale * acc` with `out_scale = s_h2 s_w3` is the
//!   same positive factor for every row, so the argmax is taken on exact integers.
//!
//! Why int16 activations: with int8 activations (format v1) the per-step argmax of a trained
//! agent agreed with the f32 network on only ~85 % of steps; quantising only the weights kept
//! ~96 %, so the activations were the loss. On the Cortex-M4 kernel below int16 activations
//! cost nothing: the activations were already widened to 16-bit halves for `SMLAD`.
//!
//! # Accumulator bounds (no overflow in the dot products)
//! Every block dot product is exact in `i32`: it has at most `N_MAX = 512` terms (a layer-1
//! block has `n <= N_MAX`, hidden layers `<= H_MAX = 128`), `|q_w| <= 127` and `|q_x| <=
//! 32767` (the input quantiser saturates at `+-32767`, never `-32768`; hidden codes are in
//! `[0, 32767]`), so `|acc| <= 512 * 127 * 32767 = 2,130,641,408 < 2^31 - 1` (only just: `|x|`
//! must stay below `2^31 / (512 * 127) ~ 33,025`). Hidden layers and the head stay below
//! `128 * 127 * 32767 ~ 2^29`. The sums that follow are saturating, not wrapping: layer 1's
//! block dots (the shared ones rescaled, see below) plus the bias, and the head's bias.
//! Saturation can only happen for a pre-activation beyond `2^31` accumulator LSBs; towards
//! `-inf` it gives the exact result (the ReLU clamps to 0), towards `+inf` it gives
//! `min(32767, MBQM(2^31 - 1, M_c))`, which is the exact 32767 unless `M_c < 2^-16`, i.e.
//! unless the calibrated output range itself exceeds the accumulator.
//!
//! # The layer-1 split (why [`QNet::begin_step`] exists)
//! Layer 1 is linear, so `W1 x_e = W1u u_e + W1p psi (+ W1d delta)`, and the `psi`/`delta`
//! blocks are the same for every row of a step. [`QNet::begin_step`] computes
//! `W1p psi + W1d delta` once per step (rescaled into the accumulator scale of the `u` block by
//! a per-tensor Q31 multiplier `s_p / s_u`: the `s_w[c]` factor cancels) and
//! [`QNet::row_advantage`] only does `W1u u_e`: at n = 354 this halves (thirds) layer 1. Each
//! shared block's dot product is exact (bound above) before it is rescaled.
//! [`QNet::row_advantage_pair`] scores two candidates per pass over the weights. The
//! controller goes further: `W1u u_e` is linear in the projected column, so its policy
//! ([`crate::net::qpolicy::QNetPolicy`]) folds it through `U` once and updates it with the
//! state's Gram-Schmidt coefficients, and hands the accumulators to
//! [`QNet::advantage_from_u_acc`] / [`QNet::advantage_pair_from_u_acc`] (the same integer
//! tail; the `u` block is then not rounded to int16 at all).
//!
//! # Inner product
//! The hot loop is `i8 x i16 -> i32`. The int16 activation vector is packed once per row into
//! the order of the Cortex-M4 `SXTB16` instruction (pairs `(x0, x2)`, `(x1, x3)` as 16-bit
//! halves), and each 32-bit word of four int8 weights is split with `SXTB16` / `SXTB16 ROR 8`
//! into the matching halfword pairs and accumulated with two `SMLAD`s (signed 16 x 16
//! products): 4 MACs in ~6 instructions, the same as with int8 activations. On `target_arch =
//! "arm"` the three instructions are inline assembly (the target must be ARMv7E-M, i.e. have
//! the DSP extension); elsewhere [`kernel`] emulates them bit for bit, so the host runs the
//! same algorithm, and the firmware self-check compares the assembly against the portable
//! [`kernel::dot_ref`].
//!
//! **Note:** a [`QNet`] borrows its weights (from flash on the controller, see
//! [`crate::model::blob`]); it is validated once when parsed, so the forward pass indexes without
//! checks that could fail. Inputs are checked: a NaN or infinite value is an error, never a
//! panic or a silently saturated score.
#![allow(non_snake_case)]

use crate::{M_MAX, N_MAX};
use core::fmt;

/// Largest hidden width the scratch buffers are sized for.
pub const H_MAX: usize = 128;
/// Largest number of input blocks (`u`, `psi`, `delta`).
pub const BLOCKS_MAX: usize = 3;

/// Which input blocks the network reads, and whether its advantage has the LP-duals term.
///
/// The `duals` variants add the LP's first-order gain of each candidate
/// ([`crate::lp::LpSolver::first_order_gains`], the reduced cost `|lambda^T u_e| h_e` of
/// column generation) as a per-candidate feature: `r_e = g_e / max_{e'} g_{e'}` over the
/// unchosen candidates (in `[0, 1]`; 0 for all when every gain is 0). It enters the advantage
/// linearly, `A_e = MLP(x_e) + w_r r_e` ([`QNet::duals_weight`]), not layer 1: the
/// feature is one scalar per row, and a layer-1 column beside the `n`-value blocks would
/// share their per-channel int8 weight scale, which one large weight would coarsen for all.
/// The int8 path is unchanged; the term is added to the dequantised advantage in f32.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Features {
    /// `[u_e | psi]` (the paper's features, `in_dim = 2 n`).
    Paper,
    /// `[u_e | psi | delta]` (`in_dim = 3 n`).
    PaperDelta,
    /// `[u_e | psi]` and the duals term.
    PaperDuals,
    /// `[u_e | psi | delta]` and the duals term.
    PaperDeltaDuals,
}

impl Features {
    /// Number of `n`-value blocks in a row.
    pub const fn blocks(self) -> usize {
        match self {
            Features::Paper | Features::PaperDuals => 2,
            Features::PaperDelta | Features::PaperDeltaDuals => 3,
        }
    }

    /// Whether the row has the `delta` block.
    pub const fn delta(self) -> bool {
        matches!(self, Features::PaperDelta | Features::PaperDeltaDuals)
    }

    /// Whether the advantage has the LP-duals term.
    pub const fn duals(self) -> bool {
        matches!(self, Features::PaperDuals | Features::PaperDeltaDuals)
    }

    /// The wire code (0 to 3).
    pub const fn code(self) -> u8 {
        match self {
            Features::Paper => 0,
            Features::PaperDelta => 1,
            Features::PaperDuals => 2,
            Features::PaperDeltaDuals => 3,
        }
    }

    /// From the wire code.
    pub const fn from_code(c: u8) -> Option<Features> {
        match c {
            0 => Some(Features::Paper),
            1 => Some(Features::PaperDelta),
            2 => Some(Features::PaperDuals),
            3 => Some(Features::PaperDeltaDuals),
            _ => None,
        }
    }

    /// The name used in sidecars and on the command line (`paper`, `paper+delta`,
    /// `paper+duals`, `paper+delta+duals`).
    pub const fn name(self) -> &'static str {
        match self {
            Features::Paper => "paper",
            Features::PaperDelta => "paper+delta",
            Features::PaperDuals => "paper+duals",
            Features::PaperDeltaDuals => "paper+delta+duals",
        }
    }
}

/// Why a forward pass was refused.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum QNetError {
    /// An input slice has the wrong length (`what`, expected, got).
    Length(&'static str, usize, usize),
    /// A NaN or infinite input value in `what` at this index.
    NonFinite(&'static str, usize),
    /// [`QNet::row_advantage`] before [`QNet::begin_step`].
    NoStep,
    /// The candidate mask selects no actuator (or only actuators `>= m`).
    NoCandidate,
}

impl fmt::Display for QNetError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            QNetError::Length(w, e, g) => write!(f, "qnet: {w} has length {g}, expected {e}"),
            QNetError::NonFinite(w, i) => write!(f, "qnet: {w}[{i}] is not finite"),
            QNetError::NoStep => write!(f, "qnet: row scored before begin_step"),
            QNetError::NoCandidate => write!(f, "qnet: no candidate actuator in the mask"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for QNetError {}

mod f32net;
pub mod fixed;
pub mod kernel;

pub use f32net::F32Net;
pub use fixed::{
    multiply_by_quantized_multiplier, quantize_multiplier, quantize_symmetric,
    quantize_symmetric_i16, round_half_away, rounding_divide_by_pot,
    saturating_rounding_doubling_high_mul, ACT_MAX,
};

// ------------------------------------------------------------------------------------------

/// One quantised linear layer, borrowed from a weight blob.
#[derive(Clone, Copy, Debug)]
pub struct QLayer<'a> {
    pub(crate) out_dim: usize,
    pub(crate) in_dim: usize,
    /// Row-major `out_dim x in_dim`.
    pub(crate) w: &'a [i8],
    /// Per-channel weight scale, f32 little-endian (for the dequantised reference only).
    pub(crate) w_scale: &'a [u8],
    /// Per-channel int32 bias, little-endian, at the accumulator scale `s_in s_w[c]`.
    pub(crate) bias: &'a [u8],
    /// Per-channel Q31 multiplier (i32 LE) and shift (i8); empty for the head.
    pub(crate) mult: &'a [u8],
    pub(crate) shift: &'a [u8],
    pub(crate) s_in: f32,
    pub(crate) s_out: f32,
    pub(crate) zp_in: i32,
    pub(crate) zp_out: i32,
}

impl<'a> QLayer<'a> {
    /// Output channels.
    pub fn out_dim(&self) -> usize {
        self.out_dim
    }
    /// Inputs per channel.
    pub fn in_dim(&self) -> usize {
        self.in_dim
    }
    /// The int8 weights, row-major.
    pub fn weights(&self) -> &'a [i8] {
        self.w
    }
    /// Input scale (for layer 1: the scale of the `u` block).
    pub fn input_scale(&self) -> f32 {
        self.s_in
    }
    /// Output activation scale and zero point (the head: `(0, 0)`, not requantised).
    pub fn output_quant(&self) -> (f32, i32) {
        (self.s_out, self.zp_out)
    }
    /// Input zero point (0 in the current format; would be folded into the bias).
    pub fn input_zero_point(&self) -> i32 {
        self.zp_in
    }
    /// Weight scale of channel `c` (`c < out_dim`).
    pub fn weight_scale(&self, c: usize) -> f32 {
        le_f32(self.w_scale, c)
    }
    /// Folded int32 bias of channel `c`.
    pub fn bias(&self, c: usize) -> i32 {
        le_i32(self.bias, c)
    }
    /// Requantisation `(multiplier, shift)` of channel `c` (the head: `(0, 0)`).
    pub fn requant(&self, c: usize) -> (i32, i32) {
        if self.mult.is_empty() {
            (0, 0)
        } else {
            (
                le_i32(self.mult, c),
                self.shift.get(c).map_or(0, |&s| s as i8 as i32),
            )
        }
    }
    /// Row `c` of the weights.
    #[inline]
    fn row(&self, c: usize) -> &'a [i8] {
        &self.w[c * self.in_dim..(c + 1) * self.in_dim]
    }
}

#[inline]
fn le_i32(b: &[u8], i: usize) -> i32 {
    match b.get(4 * i..4 * i + 4) {
        Some(s) => i32::from_le_bytes([s[0], s[1], s[2], s[3]]),
        None => 0,
    }
}

#[inline]
fn le_f32(b: &[u8], i: usize) -> f32 {
    f32::from_bits(le_i32(b, i) as u32)
}

/// The quantised network, borrowed from a weight blob ([`crate::model::blob::parse_qnet`]).
#[derive(Clone, Copy, Debug)]
pub struct QNet<'a> {
    pub(crate) n: usize,
    pub(crate) m: usize,
    pub(crate) features: Features,
    pub(crate) lo: [f32; M_MAX],
    pub(crate) hi: [f32; M_MAX],
    /// Per-block input scale `s_b` and its inverse.
    pub(crate) in_scale: [f32; BLOCKS_MAX],
    pub(crate) in_inv: [f32; BLOCKS_MAX],
    /// Per-block `(q, shift)` of `s_b / s_0` (block 0: unused).
    pub(crate) block_mult: [(i32, i32); BLOCKS_MAX],
    pub(crate) l1: QLayer<'a>,
    pub(crate) l2: QLayer<'a>,
    pub(crate) head: QLayer<'a>,
    /// Real advantage per unit of the head accumulator (`s_h2 s_w3`).
    pub(crate) out_scale: f32,
    /// Weight of the LP-duals term of the advantage (0 without it; see [`Features`]).
    pub(crate) duals: f32,
}

/// One channel's folded bias, Q31 multiplier and shift.
#[derive(Clone, Copy, Debug, Default)]
struct Requant {
    bias: i32,
    mult: i32,
    shift: i32,
}

impl Requant {
    const ZERO: Requant = Requant {
        bias: 0,
        mult: 0,
        shift: 0,
    };
}

/// Working memory of the quantised forward pass (no heap; ~10 KB at the default capacities).
#[derive(Clone, Debug)]
pub struct QScratch {
    /// Packed `u` block (or hidden activations), SXTB16 order.
    packed: [u32; kernel::packed_words(N_MAX)],
    /// Unpacked quantised values of the current input (the tail is read from here).
    q: [i16; N_MAX],
    /// The second candidate of a pair ([`QNet::row_advantage_pair`]).
    q2: [i16; N_MAX],
    /// Two inputs packed together ([`kernel::pack_pair`]).
    packed2: [u32; 2 * kernel::packed_words(N_MAX)],
    h1b: [i16; H_MAX],
    h2b: [i16; H_MAX],
    /// `W1p psi + W1d delta` in the accumulator scale of the `u` block, per channel.
    shared: [i32; H_MAX],
    /// Layer 1's `u`-block accumulators of the current row (and of the second of a pair).
    acc: [i32; H_MAX],
    acc2: [i32; H_MAX],
    h1: [i16; H_MAX],
    h2: [i16; H_MAX],
    /// Per-channel requantisation of layers 1 and 2, decoded from the blob once per step so
    /// that the per-row loops read plain arrays.
    p1: [Requant; H_MAX],
    p2: [Requant; H_MAX],
    head_acc: i32,
    step_ready: bool,
}

impl Default for QScratch {
    fn default() -> Self {
        Self::new()
    }
}

impl QScratch {
    /// Zeroed scratch.
    pub const fn new() -> Self {
        QScratch {
            packed: [0; kernel::packed_words(N_MAX)],
            q: [0; N_MAX],
            q2: [0; N_MAX],
            packed2: [0; 2 * kernel::packed_words(N_MAX)],
            h1b: [0; H_MAX],
            h2b: [0; H_MAX],
            shared: [0; H_MAX],
            acc: [0; H_MAX],
            acc2: [0; H_MAX],
            h1: [0; H_MAX],
            h2: [0; H_MAX],
            p1: [Requant::ZERO; H_MAX],
            p2: [Requant::ZERO; H_MAX],
            head_acc: 0,
            step_ready: false,
        }
    }

    /// Layer-1 outputs (int16 in `[0, 32767]`, zero point 0) of the last row scored alone.
    pub fn h1(&self, len: usize) -> &[i16] {
        &self.h1[..len.min(H_MAX)]
    }

    /// Layer-2 outputs of the last row scored alone.
    pub fn h2(&self, len: usize) -> &[i16] {
        &self.h2[..len.min(H_MAX)]
    }

    /// The head's int32 accumulator of the last scored row (`A = out_scale * acc`).
    pub fn head_acc(&self) -> i32 {
        self.head_acc
    }
}

/// The masked argmax: the index `< len` with a set bit in `mask` and the largest score; ties
/// go to the lowest index. `None` if no index qualifies.
///
/// ```
/// use sapo_core::net::qnet::masked_argmax;
/// let s = [0.5f32, 3.0, 2.0, 9.0];
/// assert_eq!(masked_argmax(&s, 0b0111), Some(1));
/// assert_eq!(masked_argmax(&s, 0), None);
/// ```
pub fn masked_argmax(scores: &[f32], mask: u32) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (e, &s) in scores.iter().enumerate().take(32) {
        // NaN scores cannot occur for finite inputs and weights; never let one win.
        if mask & (1 << e) == 0 || s.is_nan() {
            continue;
        }
        match best {
            Some((_, b)) if !(s > b) => {}
            _ => best = Some((e, s)),
        }
    }
    best.map(|(e, _)| e)
}

fn check_finite(what: &'static str, x: &[f32]) -> Result<(), QNetError> {
    match x.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(QNetError::NonFinite(what, i)),
        None => Ok(()),
    }
}

impl<'a> QNet<'a> {
    /// Gap components per block.
    pub fn n(&self) -> usize {
        self.n
    }
    /// Candidate actuators the network was exported for.
    pub fn m(&self) -> usize {
        self.m
    }
    /// The feature variant.
    pub fn features(&self) -> Features {
        self.features
    }
    /// Row length `blocks * n`.
    pub fn in_dim(&self) -> usize {
        self.features.blocks() * self.n
    }
    /// Hidden widths `(H1, H2)`.
    pub fn hidden(&self) -> (usize, usize) {
        (self.l1.out_dim, self.l2.out_dim)
    }
    /// Force bounds `(lo, hi)` of actuator `j` stored with the weights (`j < m`).
    pub fn bounds(&self, j: usize) -> (f32, f32) {
        (self.lo[j.min(M_MAX - 1)], self.hi[j.min(M_MAX - 1)])
    }
    /// Input scale of block `b` (0 = `u`, 1 = `psi`, 2 = `delta`).
    pub fn input_scale(&self, b: usize) -> f32 {
        self.in_scale[b.min(BLOCKS_MAX - 1)]
    }
    /// The three layers.
    pub fn layers(&self) -> [&QLayer<'a>; 3] {
        [&self.l1, &self.l2, &self.head]
    }
    /// Real advantage per unit of the head accumulator.
    pub fn out_scale(&self) -> f32 {
        self.out_scale
    }

    /// Weight `w_r` of the LP-duals term `w_r r_e` added to the advantage (0 unless
    /// [`Features::duals`]).
    pub fn duals_weight(&self) -> f32 {
        self.duals
    }

    /// Prepares a step: quantises the shared blocks (`psi`, then `delta` in the `paper+delta`
    /// variant; `shared.len() = (blocks - 1) n`) and computes their layer-1 contribution once.
    pub fn begin_step(&self, shared: &[f32], s: &mut QScratch) -> Result<(), QNetError> {
        let n = self.n;
        let nb = self.features.blocks() - 1;
        s.step_ready = false;
        if shared.len() != nb * n {
            return Err(QNetError::Length("shared blocks", nb * n, shared.len()));
        }
        check_finite("shared blocks", shared)?;
        for (l, p) in [(&self.l1, &mut s.p1), (&self.l2, &mut s.p2)] {
            for (c, r) in p.iter_mut().enumerate().take(l.out_dim) {
                let (mult, shift) = l.requant(c);
                *r = Requant {
                    bias: l.bias(c),
                    mult,
                    shift,
                };
            }
        }
        let h1 = self.l1.out_dim;
        for v in s.shared[..h1].iter_mut() {
            *v = 0;
        }
        let full = 4 * (n / 4);
        for b in 0..nb {
            let blk = &shared[b * n..(b + 1) * n];
            let inv = self.in_inv[b + 1];
            for (q, &v) in s.q[..n].iter_mut().zip(blk) {
                *q = quantize_symmetric_i16(v, inv);
            }
            let words = kernel::pack(&s.q[..n], &mut s.packed);
            let (xp, xt) = (&s.packed[..words], &s.q[full..n]);
            let (bq, bs) = self.block_mult[b + 1];
            let off = (b + 1) * n;
            let mut c = 0;
            while c + 1 < h1 {
                let ra = &self.l1.row(c)[off..off + n];
                let rb = &self.l1.row(c + 1)[off..off + n];
                let (a, bb) = kernel::dot2_packed(ra, rb, xp, xt);
                s.shared[c] =
                    s.shared[c].saturating_add(multiply_by_quantized_multiplier(a, bq, bs));
                s.shared[c + 1] =
                    s.shared[c + 1].saturating_add(multiply_by_quantized_multiplier(bb, bq, bs));
                c += 2;
            }
            if c < h1 {
                let a = kernel::dot1_packed(&self.l1.row(c)[off..off + n], xp, xt);
                s.shared[c] =
                    s.shared[c].saturating_add(multiply_by_quantized_multiplier(a, bq, bs));
            }
        }
        s.step_ready = true;
        Ok(())
    }

    /// The advantage of one row of the current step, given its `u` block (length n).
    /// The int16 activations stay readable in the scratch ([`QScratch::h1`], [`QScratch::h2`]).
    pub fn row_advantage(&self, u: &[f32], s: &mut QScratch) -> Result<f32, QNetError> {
        if !s.step_ready {
            return Err(QNetError::NoStep);
        }
        let n = self.n;
        if u.len() != n {
            return Err(QNetError::Length("u block", n, u.len()));
        }
        check_finite("u block", u)?;
        let inv = self.in_inv[0];
        for (q, &v) in s.q[..n].iter_mut().zip(u) {
            *q = quantize_symmetric_i16(v, inv);
        }
        let acc = self.forward_from_quantised_u(s);
        Ok(self.out_scale * acc as f32)
    }

    /// Layers 1 (u block only, shared part from the step), 2 and the head on `s.q[..n]`.
    fn forward_from_quantised_u(&self, s: &mut QScratch) -> i32 {
        let n = self.n;
        let full = 4 * (n / 4);
        let words = kernel::pack(&s.q[..n], &mut s.packed);
        let l = &self.l1;
        let (xp, xt) = (&s.packed[..words], &s.q[full..n]);
        let h = l.out_dim;
        let mut c = 0;
        while c + 1 < h {
            let (a, b) = kernel::dot2_packed(&l.row(c)[..n], &l.row(c + 1)[..n], xp, xt);
            s.acc[c] = a;
            s.acc[c + 1] = b;
            c += 2;
        }
        if c < h {
            s.acc[c] = kernel::dot1_packed(&l.row(c)[..n], xp, xt);
        }
        self.tail(s)
    }

    /// The advantage of one row of the current step from its layer-1 `u`-block accumulators
    /// (`acc[c]` = `W1u[c] . u` in the integer scale `s_u s_w[c]` of [`QNet::row_advantage`],
    /// length H1), computed by the caller, e.g. folded through `U` ([`crate::net::qpolicy`]): the
    /// shared blocks' part (from [`QNet::begin_step`]), the bias, the requantisation, layer 2
    /// and the head are exactly those of [`QNet::row_advantage`].
    pub fn advantage_from_u_acc(&self, acc: &[i32], s: &mut QScratch) -> Result<f32, QNetError> {
        if !s.step_ready {
            return Err(QNetError::NoStep);
        }
        let h = self.l1.out_dim;
        if acc.len() != h {
            return Err(QNetError::Length("u accumulators", h, acc.len()));
        }
        s.acc[..h].copy_from_slice(acc);
        let a = self.tail(s);
        Ok(self.out_scale * a as f32)
    }

    /// [`QNet::advantage_from_u_acc`] for two rows at once (one pass over layer 2's weights),
    /// bit-identical to two single calls.
    pub fn advantage_pair_from_u_acc(
        &self,
        acc_a: &[i32],
        acc_b: &[i32],
        s: &mut QScratch,
    ) -> Result<(f32, f32), QNetError> {
        if !s.step_ready {
            return Err(QNetError::NoStep);
        }
        let h = self.l1.out_dim;
        if acc_a.len() != h || acc_b.len() != h {
            return Err(QNetError::Length(
                "u accumulators",
                h,
                if acc_a.len() != h {
                    acc_a.len()
                } else {
                    acc_b.len()
                },
            ));
        }
        s.acc[..h].copy_from_slice(acc_a);
        s.acc2[..h].copy_from_slice(acc_b);
        Ok(self.tail_pair(s))
    }

    /// `sum_i W1u[c, i] x_i / s_u` for every channel `c` (length H1): the layer-1 `u`-block
    /// accumulator of an unquantised input `x` (length n), in the same scale as the integer
    /// dot of [`QNet::row_advantage`] but without rounding `x` to int16. Linear in `x`, so a
    /// caller may fold it through a fixed matrix (the controller folds it through `U` once).
    pub fn u_block_real_acc(&self, x: &[f32], out: &mut [f32]) -> Result<(), QNetError> {
        let (n, h) = (self.n, self.l1.out_dim);
        if x.len() != n {
            return Err(QNetError::Length("u block", n, x.len()));
        }
        if out.len() != h {
            return Err(QNetError::Length("u accumulators", h, out.len()));
        }
        check_finite("u block", x)?;
        let inv = self.in_inv[0];
        for (c, o) in out.iter_mut().enumerate() {
            let row = &self.l1.row(c)[..n];
            // Four partial sums (the order is fixed, so every target gets the same bits).
            let mut p = [0f32; 4];
            let mut i = 0;
            while i + 4 <= n {
                p[0] += row[i] as f32 * x[i];
                p[1] += row[i + 1] as f32 * x[i + 1];
                p[2] += row[i + 2] as f32 * x[i + 2];
                p[3] += row[i + 3] as f32 * x[i + 3];
                i += 4;
            }
            while i < n {
                p[0] += row[i] as f32 * x[i];
                i += 1;
            }
            *o = ((p[0] + p[1]) + (p[2] + p[3])) * inv;
        }
        Ok(())
    }

    /// Layer 1's requantisation of `s.acc` (plus the shared part), layer 2 and the head.
    fn tail(&self, s: &mut QScratch) -> i32 {
        let h1 = self.l1.out_dim;
        for c in 0..h1 {
            s.h1[c] = requant(&s.p1[c], s.acc[c].saturating_add(s.shared[c]));
        }
        // Layer 2.
        let words = kernel::pack(&s.h1[..h1], &mut s.packed);
        {
            let l = &self.l2;
            let full = 4 * (h1 / 4);
            let (xp, xt) = (&s.packed[..words], &s.h1[full..h1]);
            let h = l.out_dim;
            let mut c = 0;
            while c + 1 < h {
                let (a, b) = kernel::dot2_packed(l.row(c), l.row(c + 1), xp, xt);
                s.h2[c] = requant(&s.p2[c], a);
                s.h2[c + 1] = requant(&s.p2[c + 1], b);
                c += 2;
            }
            if c < h {
                let a = kernel::dot1_packed(l.row(c), xp, xt);
                s.h2[c] = requant(&s.p2[c], a);
            }
        }
        // Head (one channel, not requantised).
        let h2 = self.l2.out_dim;
        let words = kernel::pack(&s.h2[..h2], &mut s.packed);
        let full = 4 * (h2 / 4);
        let acc = kernel::dot1_packed(self.head.row(0), &s.packed[..words], &s.h2[full..h2]);
        s.head_acc = acc.saturating_add(self.head.bias(0));
        s.head_acc
    }

    /// [`QNet::tail`] for the two rows `s.acc`, `s.acc2`; the head accumulator left in the
    /// scratch is the second row's.
    fn tail_pair(&self, s: &mut QScratch) -> (f32, f32) {
        let h1 = self.l1.out_dim;
        for c in 0..h1 {
            s.h1[c] = requant(&s.p1[c], s.acc[c].saturating_add(s.shared[c]));
            s.h1b[c] = requant(&s.p1[c], s.acc2[c].saturating_add(s.shared[c]));
        }
        // Layer 2.
        let full1 = 4 * (h1 / 4);
        let words = kernel::pack_pair(&s.h1[..h1], &s.h1b[..h1], &mut s.packed2);
        {
            let l = &self.l2;
            let (xp, ta, tb) = (&s.packed2[..words], &s.h1[full1..h1], &s.h1b[full1..h1]);
            for c in 0..l.out_dim {
                let (a, b) = kernel::dot_pair_packed(l.row(c), xp, ta, tb);
                s.h2[c] = requant(&s.p2[c], a);
                s.h2b[c] = requant(&s.p2[c], b);
            }
        }
        // Head.
        let h2 = self.l2.out_dim;
        let full2 = 4 * (h2 / 4);
        let words = kernel::pack_pair(&s.h2[..h2], &s.h2b[..h2], &mut s.packed2);
        let (a, b) = kernel::dot_pair_packed(
            self.head.row(0),
            &s.packed2[..words],
            &s.h2[full2..h2],
            &s.h2b[full2..h2],
        );
        let bias = self.head.bias(0);
        s.head_acc = b.saturating_add(bias);
        (
            self.out_scale * a.saturating_add(bias) as f32,
            self.out_scale * b.saturating_add(bias) as f32,
        )
    }

    /// The advantages of two rows of the current step at once, bit-identical to two calls of
    /// [`QNet::row_advantage`] but cheaper: each weight word is read once for both rows.
    /// The scratch's single-row activations ([`QScratch::h1`]) are not updated; the head
    /// accumulator is `ub`'s.
    pub fn row_advantage_pair(
        &self,
        ua: &[f32],
        ub: &[f32],
        s: &mut QScratch,
    ) -> Result<(f32, f32), QNetError> {
        if !s.step_ready {
            return Err(QNetError::NoStep);
        }
        let n = self.n;
        if ua.len() != n || ub.len() != n {
            return Err(QNetError::Length(
                "u block",
                n,
                if ua.len() != n { ua.len() } else { ub.len() },
            ));
        }
        check_finite("u block", ua)?;
        check_finite("u block", ub)?;
        let inv = self.in_inv[0];
        for ((qa, qb), (&va, &vb)) in s.q[..n]
            .iter_mut()
            .zip(s.q2[..n].iter_mut())
            .zip(ua.iter().zip(ub))
        {
            *qa = quantize_symmetric_i16(va, inv);
            *qb = quantize_symmetric_i16(vb, inv);
        }
        let full = 4 * (n / 4);
        // Layer 1 (u block; the shared blocks' part comes from begin_step).
        let words = kernel::pack_pair(&s.q[..n], &s.q2[..n], &mut s.packed2);
        {
            let l = &self.l1;
            let (xp, ta, tb) = (&s.packed2[..words], &s.q[full..n], &s.q2[full..n]);
            for c in 0..l.out_dim {
                let (a, b) = kernel::dot_pair_packed(&l.row(c)[..n], xp, ta, tb);
                s.acc[c] = a;
                s.acc2[c] = b;
            }
        }
        Ok(self.tail_pair(s))
    }

    /// Scores every candidate of a step: `shared` = the `psi` (and `delta`) blocks, `u_block(e,
    /// buf)` writes the `u` block of actuator `e` into `buf` (length n). Bits of `candidates`
    /// select the actuators to score (`e < m`); the others get `-inf`. Returns the masked
    /// argmax.
    pub fn advantages<F>(
        &self,
        shared: &[f32],
        candidates: u32,
        mut u_block: F,
        buf: &mut [f32],
        s: &mut QScratch,
        out: &mut [f32; M_MAX],
    ) -> Result<usize, QNetError>
    where
        F: FnMut(usize, &mut [f32]),
    {
        if buf.len() < self.n {
            return Err(QNetError::Length("row buffer", self.n, buf.len()));
        }
        self.begin_step(shared, s)?;
        for o in out.iter_mut() {
            *o = f32::NEG_INFINITY;
        }
        for e in 0..self.m {
            if candidates & (1 << e) != 0 {
                u_block(e, &mut buf[..self.n]);
                out[e] = self.row_advantage(&buf[..self.n], s)?;
            }
        }
        masked_argmax(&out[..self.m], candidates).ok_or(QNetError::NoCandidate)
    }

    /// Scores full rows (`rows[e * in_dim..]` = `x_e`, `m` rows, the unselected ones ignored)
    /// without assuming the shared blocks are equal across rows: every row gets its own
    /// [`QNet::begin_step`]. Slower than [`QNet::advantages`] and meant for the host and tests;
    /// the numbers are identical when the rows do share their blocks.
    pub fn advantages_rows(
        &self,
        rows: &[f32],
        candidates: u32,
        s: &mut QScratch,
        out: &mut [f32; M_MAX],
    ) -> Result<usize, QNetError> {
        let d = self.in_dim();
        if rows.len() != self.m * d {
            return Err(QNetError::Length("rows", self.m * d, rows.len()));
        }
        for o in out.iter_mut() {
            *o = f32::NEG_INFINITY;
        }
        for e in 0..self.m {
            if candidates & (1 << e) != 0 {
                out[e] = self.score_row(&rows[e * d..(e + 1) * d], s)?;
            }
        }
        masked_argmax(&out[..self.m], candidates).ok_or(QNetError::NoCandidate)
    }

    /// The quantised advantage of one full row `x` (length `in_dim`).
    pub fn score_row(&self, x: &[f32], s: &mut QScratch) -> Result<f32, QNetError> {
        let d = self.in_dim();
        if x.len() != d {
            return Err(QNetError::Length("row", d, x.len()));
        }
        self.begin_step(&x[self.n..], s)?;
        self.row_advantage(&x[..self.n], s)
    }

    /// The f32 reference forward pass over the dequantised weights and biases (`W = s_w q_w`,
    /// `b = s_in s_w b'` with the zero-point fold undone), with unquantised f32 activations.
    /// Also writes the hidden activations (real values) into `h1`, `h2` if given.
    pub fn forward_dequantised(
        &self,
        x: &[f32],
        mut h1_out: Option<&mut [f32]>,
        mut h2_out: Option<&mut [f32]>,
    ) -> Result<f32, QNetError> {
        let d = self.in_dim();
        if x.len() != d {
            return Err(QNetError::Length("row", d, x.len()));
        }
        check_finite("row", x)?;
        let mut a1 = [0f32; H_MAX];
        let mut a2 = [0f32; H_MAX];
        dequant_layer(&self.l1, x, &mut a1, true);
        dequant_layer(&self.l2, &a1[..self.l1.out_dim], &mut a2, true);
        let mut a3 = [0f32; 1];
        dequant_layer(&self.head, &a2[..self.l2.out_dim], &mut a3, false);
        if let Some(h) = h1_out.as_mut() {
            for (o, &v) in h.iter_mut().zip(&a1[..self.l1.out_dim]) {
                *o = v;
            }
        }
        if let Some(h) = h2_out.as_mut() {
            for (o, &v) in h.iter_mut().zip(&a2[..self.l2.out_dim]) {
                *o = v;
            }
        }
        Ok(a3[0])
    }

    /// Dequantises the input blocks the way the quantised pass sees them (`s_b q_b`), for the
    /// per-layer tolerance tests. `x` and `out` have length `in_dim`.
    pub fn fake_quantise_input(&self, x: &[f32], out: &mut [f32]) -> Result<(), QNetError> {
        let d = self.in_dim();
        if x.len() != d || out.len() != d {
            return Err(QNetError::Length("row", d, x.len().min(out.len())));
        }
        check_finite("row", x)?;
        for (i, (o, &v)) in out.iter_mut().zip(x).enumerate() {
            let b = i / self.n;
            *o = quantize_symmetric_i16(v, self.in_inv[b]) as f32 * self.in_scale[b];
        }
        Ok(())
    }

    /// The real-valued layer `l` (0, 1, 2) on a real input, over dequantised weights, expressed
    /// in the output's quantised units (`y / s_out`, clamped to `[0, 32767]` for the hidden
    /// layers; the head in accumulator units `y / out_scale`). The quantised result of the same
    /// layer on the same (quantised) input must be within 1 LSB of this.
    pub fn layer_reference_lsb(&self, l: usize, x: &[f32], out: &mut [f32]) {
        let layer = match l {
            0 => &self.l1,
            1 => &self.l2,
            _ => &self.head,
        };
        let mut y = [0f32; H_MAX];
        let hidden = l < 2;
        dequant_layer(layer, x, &mut y, hidden);
        for (c, o) in out.iter_mut().enumerate().take(layer.out_dim) {
            *o = if hidden {
                (y[c] / layer.s_out).clamp(0.0, ACT_MAX as f32)
            } else {
                y[c] / self.out_scale
            };
        }
    }
}

/// `clamp(MBQM(acc + bias), 0, 32767)`: requantisation to int16 with the fused ReLU (the
/// output zero point is 0). The bias is added saturating (see the accumulator bounds in the
/// module docs for when that differs from exact arithmetic).
#[inline(always)]
fn requant(p: &Requant, acc: i32) -> i16 {
    let x = acc.saturating_add(p.bias);
    // The ReLU: with a non-negative multiplier a non-positive accumulator requantises to a
    // non-positive value (every step rounds toward or away from zero, never across it), which
    // the clamp makes 0; skipping the multiply for it is exact and saves about half of them.
    if x <= 0 && p.mult >= 0 {
        return 0;
    }
    let v = multiply_by_quantized_multiplier(x, p.mult, p.shift);
    v.clamp(0, ACT_MAX as i32) as i16
}

/// `y = W_deq x + b_deq` (ReLU if `relu`), f32, for the reference pass.
fn dequant_layer(l: &QLayer<'_>, x: &[f32], y: &mut [f32], relu: bool) {
    for c in 0..l.out_dim {
        let sw = l.weight_scale(c);
        let row = l.row(c);
        let mut acc = 0f32;
        let mut wsum = 0i64;
        for (&w, &v) in row.iter().zip(x) {
            acc += w as f32 * v;
            wsum += w as i64;
        }
        // Undo the fold b' = b - zp_in sum w (a no-op with the current zero point 0).
        let b = (l.bias(c) as i64 + l.zp_in as i64 * wsum) as f32 * l.s_in * sw;
        let v = acc * sw + b;
        y[c] = if relu && v < 0.0 { 0.0 } else { v };
    }
}

#[cfg(test)]
mod tests {
    use super::kernel::*;
    use super::*;

    /// Marsaglia's xorshift32 stream from `seed` (test data).
    fn xorshift(mut seed: u32) -> impl FnMut() -> u32 {
        move || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed
        }
    }

    #[test]
    fn requant_skips_only_what_the_relu_zeroes() {
        // The shortcut for non-positive accumulators equals the full TFLite requantisation
        // followed by the ReLU clamp, over multipliers, shifts and accumulators at the edges.
        let full = |p: &Requant, acc: i32| {
            multiply_by_quantized_multiplier(acc.saturating_add(p.bias), p.mult, p.shift)
                .clamp(0, ACT_MAX as i32) as i16
        };
        let mut next = xorshift(0x2545_f491);
        for m in [1e-9, 3.7e-6, 0.0123, 0.5, 0.99, 1.0, 7.3, 1e4] {
            let (mult, shift) = quantize_multiplier(m);
            for bias in [i32::MIN, -5, 0, 5, i32::MAX] {
                let p = Requant { bias, mult, shift };
                let edges = [i32::MIN, -(1 << 20), -1, 0, 1, 1 << 20, i32::MAX];
                for acc in edges
                    .into_iter()
                    .chain((0..200).map(|_| next() as i32 >> (next() % 31)))
                {
                    assert_eq!(
                        requant(&p, acc),
                        full(&p, acc),
                        "m {m} bias {bias} acc {acc}"
                    );
                }
            }
        }
    }

    #[test]
    fn emulated_intrinsics_match_definitions() {
        use super::kernel::emulated::*;
        assert_eq!(sxtb16(0x80_7F_01_FF), 0x007F_FFFF);
        assert_eq!(sxtb16(0x00_80_00_7F), 0xFF80_007F);
        assert_eq!(sxtb16_ror8(0x80_00_7F_00), 0xFF80_007F);
        // (-2)(3) + (4)(-5) = -26
        let a = pair(-2, 4);
        let b = pair(3, -5);
        assert_eq!(smlad(a, b, 100), 74);
    }

    #[test]
    fn packed_kernels_equal_reference_for_all_tail_lengths() {
        let mut next = xorshift(0x1234_5678);
        for len in 0..40 {
            // Activations over the whole int16 range, weights over int8.
            let x: [i16; 40] = core::array::from_fn(|_| (next() >> 16) as u16 as i16);
            let y: [i16; 40] = core::array::from_fn(|_| (next() >> 16) as u16 as i16);
            let wa: [i8; 40] = core::array::from_fn(|_| (next() >> 24) as u8 as i8);
            let wb: [i8; 40] = core::array::from_fn(|_| (next() >> 24) as u8 as i8);
            let mut p = [0u32; 20];
            let words = pack(&x[..len], &mut p);
            assert_eq!(words, packed_words(len));
            let xt = &x[4 * (len / 4)..len];
            let (a, b) = dot2_packed(&wa[..len], &wb[..len], &p[..words], xt);
            assert_eq!(a, dot_ref(&wa[..len], &x[..len]), "len {len}");
            assert_eq!(b, dot_ref(&wb[..len], &x[..len]), "len {len}");
            assert_eq!(dot1_packed(&wa[..len], &p[..words], xt), a);
            let mut p2 = [0u32; 40];
            let w2 = pack_pair(&x[..len], &y[..len], &mut p2);
            assert_eq!(w2, 2 * packed_words(len));
            let yt = &y[4 * (len / 4)..len];
            let (c, d) = dot_pair_packed(&wa[..len], &p2[..w2], xt, yt);
            assert_eq!(c, a, "len {len}");
            assert_eq!(d, dot_ref(&wa[..len], &y[..len]), "len {len}");
        }
        // Extremes of the documented bound: |x| = 32767, |w| = 127, the longest row: the
        // accumulator is exact (no wrap) and just below 2^31.
        let x = [-ACT_MAX; N_MAX];
        let w = [127i8; N_MAX];
        let mut p = [0u32; packed_words(N_MAX)];
        let words = pack(&x, &mut p);
        let want = -(127 * 32767 * N_MAX as i64);
        assert!(want > i32::MIN as i64);
        assert_eq!(dot1_packed(&w, &p[..words], &[]) as i64, want);
        assert_eq!(dot_ref(&w, &x) as i64, want);
        let mut p2 = [0u32; 2 * packed_words(N_MAX)];
        let w2 = pack_pair(&x, &x, &mut p2);
        let (a, b) = dot_pair_packed(&w, &p2[..w2], &[], &[]);
        assert_eq!((a as i64, b as i64), (want, want));
    }

    #[test]
    fn fixed_point_matches_tflite_reference_values() {
        // Values worked by hand from gemmlowp's definitions.
        assert_eq!(
            saturating_rounding_doubling_high_mul(1 << 30, 1 << 30),
            1 << 29
        );
        assert_eq!(
            saturating_rounding_doubling_high_mul(i32::MIN, i32::MIN),
            i32::MAX
        );
        // -1.5 -> -1: gemmlowp's nudge for negative products, then truncation toward zero.
        assert_eq!(saturating_rounding_doubling_high_mul(-3, 1 << 30), -1);
        assert_eq!(saturating_rounding_doubling_high_mul(3, 1 << 30), 2);
        assert_eq!(rounding_divide_by_pot(5, 1), 3);
        assert_eq!(rounding_divide_by_pot(-5, 1), -3);
        assert_eq!(rounding_divide_by_pot(4, 1), 2);
        assert_eq!(rounding_divide_by_pot(-6, 2), -2);
        // MBQM(x, M) ~= x * M: the reference rounds twice (the high multiply, then the
        // power-of-two division), so the error is below 1 output LSB (0.5 + 0.5 * 2^-right),
        // e.g. 1 * 0.25 -> 1. This is the "<= 1 LSB" of the layer tests.
        assert_eq!(multiply_by_quantized_multiplier(1, 1 << 30, -1), 1);
        for &m in &[0.9999, 0.5, 0.25, 0.0123, 3.2e-5, 1.7, 3.9] {
            let (q, s) = quantize_multiplier(m);
            for &x in &[
                0,
                1,
                -1,
                2,
                -2,
                77,
                -77,
                12_345,
                -99_999,
                1 << 20,
                -(1 << 22),
            ] {
                let got = multiply_by_quantized_multiplier(x, q, s) as f64;
                let want = x as f64 * m;
                assert!(
                    (got - want).abs() < 1.0 + 1e-6 * want.abs(),
                    "x {x} m {m}: {got} vs {want}"
                );
                // With no right shift there is a single rounding.
                if s >= 0 {
                    assert!((got - want).abs() <= 0.5 + 1e-6 * want.abs(), "x {x} m {m}");
                }
            }
        }
        assert_eq!(quantize_multiplier(0.0), (0, 0));
        assert_eq!(quantize_multiplier(f64::NAN), (0, 0));
        assert_eq!(quantize_multiplier(1e-12), (0, 0));
    }

    #[test]
    fn symmetric_quantisation_rounds_half_away_and_saturates() {
        assert_eq!(quantize_symmetric(0.5, 1.0), 1);
        assert_eq!(quantize_symmetric(-0.5, 1.0), -1);
        assert_eq!(quantize_symmetric(0.49, 1.0), 0);
        assert_eq!(quantize_symmetric(1e9, 1.0), 127);
        assert_eq!(quantize_symmetric(-1e9, 1.0), -127);
        assert_eq!(quantize_symmetric_i16(0.5, 1.0), 1);
        assert_eq!(quantize_symmetric_i16(-2.5, 1.0), -3);
        assert_eq!(quantize_symmetric_i16(0.25, 32767.0 / 0.5), 16384);
        assert_eq!(quantize_symmetric_i16(1e9, 1.0), 32767);
        assert_eq!(quantize_symmetric_i16(-1e9, 1.0), -32767);
        assert_eq!(quantize_symmetric_i16(f32::INFINITY, 1.0), 32767);
    }

    #[test]
    fn masked_argmax_ties_and_nan() {
        assert_eq!(masked_argmax(&[1.0, 1.0, 0.0], 0b111), Some(0));
        assert_eq!(masked_argmax(&[1.0, 2.0, 2.0], 0b110), Some(1));
        // A NaN score never wins against a number.
        assert_eq!(masked_argmax(&[f32::NAN, 0.0], 0b11), Some(1));
    }
}
