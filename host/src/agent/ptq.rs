//! Post-training quantisation on the host: a function-preserving rescaling that moves the
//! head's magnitudes into layer 2 ([`equalise`]), GPTQ rounding of the int8 weights
//! ([`round_net`]), and a function-preserving split of layer 2 into two int8 channels per
//! channel whose codes together lie on a finer grid ([`round_net_split`], the exporter's
//! default).
//!
//! # The head folded into layer 2
//! ReLU is positively homogeneous (`ReLU(a z) = a ReLU(z)` for `a > 0`), so hidden channel
//! `c` of layer 2 may be scaled by `a_c = |w3_c|` if the head's weight is divided by it: the
//! network computes the same function, the head's weights become `sign(w3_c) = +-1`, which
//! int8 represents exactly, and the magnitudes move into layer 2's rows, whose per-channel
//! scales absorb them without loss. The head's rounding error (64 weights under one scale) was
//! the largest single source of flipped decisions on the real data; it is gone. The layer-2
//! activations change scale per channel; they are int16 per tensor, whose 32767 levels leave
//! that harmless. (The same trick between layers 1 and 2, equalising layer 2's columns as in
//! Nagel et al. 2019, was measured too: it lost agreement on validation pairings, so it is
//! not done.)
//!
//! # GPTQ rounding of the int8 weights (Frantar et al., "GPTQ: accurate post-training
//! quantization for generative pre-trained transformers", ICLR 2023), with bias correction
//! (Nagel et al., "Data-free quantization through weight equalization and bias correction",
//! ICCV 2019).
//!
//! Rounding every weight to its nearest int8 code (per output channel, scale `max |W[c]| /
//! 127`) minimises each weight's own error, not the layer's output error on the inputs the
//! layer actually sees. GPTQ keeps the same grid but picks the codes of a row one input at a
//! time and pushes each rounding error onto the inputs not yet rounded, weighted by the
//! inverse of the inputs' second-moment matrix `H = E[x x^T]`: the greedy (optimal brain
//! surgeon) solution of `min |(W - W_q) X|^2`. Layer 1's inputs are strongly correlated
//! (neighbouring gap components, the `u` block against `psi`), which is where this pays.
//! Bias correction then adds `(W - W_q) E[x]` to every channel, removing the mean shift the
//! rounding leaves. Layers are done in order, each on the inputs produced by the already
//! rounded layers before it, so later layers absorb the earlier layers' error.
//!
//! # Layer 2 split in two
//! With the head exact, layer 2's rounding is what flips the f32 agent's decisions: rounding
//! only layer 1 (GPTQ) changed 5 of 4,000 validation decisions of the M = 10 agent, only layer
//! 2 37; layer 2 on a grid 2, 4, 16 times finer (nearest rounding) 19, 11, 4. A finer grid is
//! not available in int8, but a wider layer is: channel `c` becomes two channels carrying `1 /
//! k` and `(k - 1) / k` of it, the same function by the ReLU's positive homogeneity, and their
//! two int8 codes are chosen together so that their values sum to the whole channel's weight
//! on the grid `s / k` ([`round_net_split`]). The export is then `H1 -> 2 H2 -> 1` with `H2 x
//! H1` more MACs per row (the controller's kernels and format are unchanged; `2 H2 <= H_MAX`,
//! else the exporter does not split). Chosen on validation pairings (training shapes, 1,120
//! episodes over the M = 10 and M = 5 agents): GPTQ alone kept 1,042 episodes' actuator sets,
//! with the split at fineness `k` = 2 / 4 / 6 / 8 1,083 / 1,086 / 1,088 / 1,093; `k = 8` is
//! [`SPLIT`]. (A decision-aware refinement of the GPTQ codes, moving single layer-2 codes to
//! keep a margin on the calibration states' choices, fitted those states and lost decisions
//! on the validation pairings; it was dropped.)
//!
//! Everything is host-side: the result is a [`FloatNet`] whose weights lie on the int8 grid
//! of its scales, which [`sapo_core::model::quantise::quantise_rounded`] turns into the blob (the
//! controller's format and kernels are unchanged).

use super::FloatNet;
use nalgebra::DMatrix;
use sapo_core::model::quantise::weight_scale;

/// Why the post-training quantisation failed (a failure of the run: its inputs are the
/// exporter's own).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PtqError {
    /// A layer-2 split finer than the int8 codes allow.
    #[error("layer-2 split of fineness {0}: at most 127")]
    SplitFineness(usize),
    /// A layer-2 code that no pair of int8 codes represents.
    #[error("layer-2 split: code {0} out of range")]
    SplitCode(i64),
    /// Calibration values that are not whole rows of the network's input.
    #[error("gptq: {values} calibration values for rows of {row}")]
    Rows {
        /// Values given.
        values: usize,
        /// Row length.
        row: usize,
    },
    /// A second-moment matrix of the calibration inputs that is not positive definite.
    #[error("gptq: {0} second moments not positive definite")]
    NotPositiveDefinite(&'static str),
}

/// The function-preserving rescaling of the module docs: the head's magnitudes moved into
/// layer 2. Channels with a zero head weight are left as they are.
pub fn equalise(net: &FloatNet) -> FloatNet {
    let mut out = net.clone();
    let (h1, h2) = net.hidden();
    for c in 0..h2 {
        let a = out.w3[c].abs();
        if a > 0.0 {
            for v in out.w2[c * h1..(c + 1) * h1].iter_mut() {
                *v *= a;
            }
            out.b2[c] *= a;
            out.w3[c] = out.w3[c].signum();
        }
    }
    out
}

/// Fineness of the layer-2 split of the export ([`round_net_split`]; 1 = no split): the two
/// int8 channels of each layer-2 channel sum to a grid `SPLIT` times finer than one int8
/// channel's, for `H2 x H1` more MACs per row.
pub const SPLIT: usize = 8;

/// Splits every layer-2 channel `c` into two channels, `c` with `1 / k` of its weights and
/// bias and `H2 + c` with `(k - 1) / k`, both read by the head with the original head weight:
/// the same function, because `ReLU(a z) = a ReLU(z)` for `a > 0` (the outlier channel
/// splitting of Zhao et al., "Improving neural network quantization without retraining using
/// outlier channel splitting", ICML 2019, applied to every channel). `k = 1` returns the
/// network unchanged. On its own the split changes nothing once rounded (each part rounds on
/// its own grid like the whole); [`round_net_split`] chooses the two parts' codes together.
pub fn split_layer2(net: &FloatNet, k: usize) -> FloatNet {
    if k <= 1 {
        return net.clone();
    }
    let a = 1.0 / k as f32;
    let mut out = net.clone();
    out.w2.clear();
    out.b2.clear();
    out.w3.clear();
    for share in [a, 1.0 - a] {
        out.w2.extend(net.w2.iter().map(|v| v * share));
        out.b2.extend(net.b2.iter().map(|v| v * share));
        out.w3.extend_from_slice(&net.w3);
    }
    out
}

/// GPTQ rounding ([`round_net`]) of the network split by [`split_layer2`] with fineness `k`:
/// layer 2 is rounded whole on the grid `s / k` (`s` its int8 scale; codes `Q` up to `127 k`,
/// GPTQ with bias correction), and channel `c`'s code `Q` becomes the int8 codes `q_0 = Q -
/// (k - 1) q_1` in the `1 / k` part (scale `s / k`) and `q_1` (floor or ceiling of `Q / k`) in
/// the `(k - 1) / k` part (scale `(k - 1) s / k`), whose values sum to `Q s / k`. The parts
/// then add up to the whole exactly while both are active or both inactive; they disagree
/// only where the channel's pre-activation is within about `|s e x|` of zero, `e = q_0 - q_1`,
/// and each `q_1` is chosen (among the two that keep `q_0` in range) to keep `E[(e x)^2]` over
/// the calibration inputs small, greedily: the same choice for every code would bias one part
/// above the other on every row, since `x >= 0`. Returns the split network (which gives the
/// scales) and its rounding.
pub fn round_net_split(
    net: &FloatNet,
    rows: &[f32],
    k: usize,
) -> Result<(FloatNet, FloatNet, [LayerGain; 3]), PtqError> {
    if k <= 1 {
        let (r, g) = round_net(net, rows)?;
        return Ok((net.clone(), r, g));
    }
    if k > 127 {
        return Err(PtqError::SplitFineness(k));
    }
    let (h1, h2) = net.hidden();
    let (whole, gains, x2) = round_net_on(net, rows, k)?;
    let h = (x2.transpose() * &x2) / x2.nrows().max(1) as f64;
    let split = split_layer2(net, k);
    let mut rounded = split_layer2(&whole, k);
    let ki = k as i64;
    let mut he = vec![0f64; h1];
    for c in 0..h2 {
        let fine = weight_scale(&net.w2[c * h1..(c + 1) * h1]) as f64 / k as f64;
        let s = [c, h2 + c].map(|r| weight_scale(&split.w2[r * h1..(r + 1) * h1]) as f64);
        he.fill(0.0);
        for i in 0..h1 {
            let q = (whole.w2[c * h1 + i] as f64 / fine).round() as i64;
            let lo = q.div_euclid(ki);
            // Among q_1 in {floor, ceil} with q_0 in range, the one adding least to e^T H e.
            let (q0, q1, e) = [lo, lo + 1]
                .into_iter()
                .map(|q1| (q - (ki - 1) * q1, q1))
                .filter(|(q0, _)| q0.abs() <= 127)
                .map(|(q0, q1)| (q0, q1, (q0 - q1) as f64))
                .min_by(|a, b| {
                    let cost = |e: f64| e * (2.0 * he[i] + e * h[(i, i)]);
                    cost(a.2).total_cmp(&cost(b.2))
                })
                .ok_or(PtqError::SplitCode(q))?;
            if e != 0.0 {
                for (j, v) in he.iter_mut().enumerate() {
                    *v += e * h[(j, i)];
                }
            }
            rounded.w2[c * h1 + i] = (q0 as f64 * s[0]) as f32;
            rounded.w2[(h2 + c) * h1 + i] = (q1 as f64 * s[1]) as f32;
        }
    }
    Ok((split, rounded, gains))
}

/// Relative damping of `H` (GPTQ's default: 1 % of the mean diagonal). Measured on 400
/// validation pairings (training shapes) with the M = 10 agent: damping 0.001 / 0.01 / 0.1
/// kept 374 / 379 / 374 episodes' actuator sets; 2000 calibration states instead of the
/// exporter's 1000 kept 373.
pub const DAMP: f64 = 0.01;

/// What the rounding did to one layer: the output error `tr((W - W_q) H (W - W_q)^T)` of
/// round-to-nearest and of GPTQ (with the damped `H`, on the calibration inputs).
#[derive(Clone, Copy, Debug)]
pub struct LayerGain {
    /// Output error of nearest rounding.
    pub nearest: f64,
    /// Output error of the GPTQ codes.
    pub gptq: f64,
}

/// Rounds `net`'s weights with GPTQ on `rows` (calibration rows, `in_dim` values each,
/// row-major) and corrects the biases; returns the rounded network and the per-layer errors.
pub fn round_net(net: &FloatNet, rows: &[f32]) -> Result<(FloatNet, [LayerGain; 3]), PtqError> {
    let (out, gains, _) = round_net_on(net, rows, 1)?;
    Ok((out, gains))
}

/// [`round_net`] with layer 2 on the finer grid `scale / k` (codes up to `127 k`): the whole
/// layer's rounding before [`round_net_split`] divides it between the two int8 parts. Also
/// returns layer 2's inputs on the calibration rows (the rounded layer 1's outputs).
fn round_net_on(
    net: &FloatNet,
    rows: &[f32],
    k: usize,
) -> Result<(FloatNet, [LayerGain; 3], DMatrix<f64>), PtqError> {
    let d = net.in_dim();
    if d == 0 || rows.is_empty() || !rows.len().is_multiple_of(d) {
        return Err(PtqError::Rows {
            values: rows.len(),
            row: d,
        });
    }
    let n_rows = rows.len() / d;
    let (h1, h2) = net.hidden();
    let mut out = net.clone();
    // Layer 1 on the calibration rows.
    let x1 = DMatrix::<f64>::from_fn(n_rows, d, |r, c| rows[r * d + c] as f64);
    let g1 = round_layer(&mut out.w1, &mut out.b1, &net.w1, h1, d, &x1, 1)?;
    // Layer 2 on the rounded layer 1's outputs.
    let x2 = forward_relu(&x1, &out.w1, &out.b1, h1);
    let g2 = round_layer2(&mut out, net, &x2, k)?;
    // The head on the rounded layer 2's outputs.
    let x3 = forward_relu(&x2, &out.w2, &out.b2, h2);
    let mut b3 = [out.b3];
    let g3 = round_layer(&mut out.w3, &mut b3, &net.w3, 1, h2, &x3, 1)?;
    out.b3 = b3[0];
    Ok((out, [g1, g2, g3], x2))
}

/// Layer 2, row by row, each on the inputs where the channel is active (`W2[c] x + b2[c] >
/// 0` with the original weights): the head reads layer 2 through its ReLU, so the rounding
/// error of an inactive channel never reaches the advantage, and weighting it like the active
/// ones wastes the codes' freedom. (On 400 validation pairings this kept 379 episodes' sets
/// against 374 with the plain second moments.) Rows active on fewer than `2 H1` calibration
/// rows use all of them.
fn round_layer2(
    out: &mut FloatNet,
    net: &FloatNet,
    x2: &DMatrix<f64>,
    k: usize,
) -> Result<LayerGain, PtqError> {
    let (h1, h2) = net.hidden();
    let z = preact(x2, &net.w2, &net.b2, h2);
    let mut g = LayerGain {
        nearest: 0.0,
        gptq: 0.0,
    };
    for c in 0..h2 {
        let active: Vec<usize> = (0..x2.nrows()).filter(|&r| z[(r, c)] > 0.0).collect();
        let xa = (active.len() >= 2 * h1)
            .then(|| DMatrix::<f64>::from_fn(active.len(), h1, |r, k| x2[(active[r], k)]));
        let rows = c * h1..(c + 1) * h1;
        let gc = round_layer(
            &mut out.w2[rows.clone()],
            &mut out.b2[c..c + 1],
            &net.w2[rows],
            1,
            h1,
            xa.as_ref().unwrap_or(x2),
            k,
        )?;
        g.nearest += gc.nearest;
        g.gptq += gc.gptq;
    }
    Ok(g)
}

/// `X W^T + b` (rows of `x` are inputs; `w` is `out x d`, row-major).
fn preact(x: &DMatrix<f64>, w: &[f32], b: &[f32], out: usize) -> DMatrix<f64> {
    let d = x.ncols();
    let wm = DMatrix::<f64>::from_fn(out, d, |r, c| w[r * d + c] as f64);
    let mut y = x * wm.transpose();
    for r in 0..y.nrows() {
        for c in 0..out {
            y[(r, c)] += b[c] as f64;
        }
    }
    y
}

/// `ReLU(X W^T + b)`.
fn forward_relu(x: &DMatrix<f64>, w: &[f32], b: &[f32], out: usize) -> DMatrix<f64> {
    preact(x, w, b, out).map(|v| v.max(0.0))
}

fn nearest(v: f64, s: f64, qmax: f64) -> f64 {
    (v / s).round().clamp(-qmax, qmax) * s
}

/// GPTQ on one layer: `w` (`out x d`, overwritten with the rounded weights) starts as the
/// original `orig`, `b` gets the bias correction; `x` holds the layer's inputs as rows. The
/// grid of a row is its int8 scale divided by `k` (codes up to `127 k`).
fn round_layer(
    w: &mut [f32],
    b: &mut [f32],
    orig: &[f32],
    out: usize,
    d: usize,
    x: &DMatrix<f64>,
    k: usize,
) -> Result<LayerGain, PtqError> {
    let qmax = 127.0 * k as f64;
    let n = x.nrows() as f64;
    let mut h = (x.transpose() * x) / n;
    let mean: Vec<f64> = (0..d).map(|c| x.column(c).sum() / n).collect();
    // Inputs never seen non-zero: their weights do not matter; keep H invertible.
    let dead: Vec<bool> = (0..d).map(|i| h[(i, i)] <= 0.0).collect();
    for (i, &is_dead) in dead.iter().enumerate() {
        if is_dead {
            h[(i, i)] = 1.0;
        }
    }
    let mean_diag = (0..d).map(|i| h[(i, i)]).sum::<f64>() / d as f64;
    for i in 0..d {
        h[(i, i)] += DAMP * mean_diag;
    }
    // The inputs are rounded in their natural order (GPTQ's act order, largest second moment
    // first, lost agreement on validation pairings here).
    let hinv = h
        .clone()
        .cholesky()
        .ok_or(PtqError::NotPositiveDefinite("input"))?
        .inverse();
    // Hinv = L L^T; GPTQ walks the rows of the upper factor U = L^T.
    let l = hinv
        .cholesky()
        .ok_or(PtqError::NotPositiveDefinite("inverse"))?
        .unpack();
    let mut err_nearest = 0.0;
    let mut err_gptq = 0.0;
    let mut row = vec![0f64; d];
    let mut dn = vec![0f64; d];
    let mut dg = vec![0f64; d];
    for c in 0..out {
        let o = &orig[c * d..(c + 1) * d];
        let s = weight_scale(o) as f64 / k as f64;
        for (r, &v) in row.iter_mut().zip(o) {
            *r = v as f64;
        }
        for i in 0..d {
            let q = nearest(row[i], s, qmax);
            let e = (row[i] - q) / l[(i, i)];
            row[i] = q;
            for j in i + 1..d {
                row[j] -= e * l[(j, i)];
            }
        }
        for i in 0..d {
            let wo = o[i] as f64;
            let wq = if dead[i] {
                nearest(wo, s, qmax)
            } else {
                row[i]
            };
            dn[i] = wo - nearest(wo, s, qmax);
            dg[i] = wo - wq;
            w[c * d + i] = wq as f32;
        }
        err_nearest += quad(&h, &dn);
        err_gptq += quad(&h, &dg);
        // Bias correction: the rounding's mean output shift goes into the bias.
        let shift: f64 = dg.iter().zip(&mean).map(|(a, m)| a * m).sum();
        b[c] = (b[c] as f64 + shift) as f32;
    }
    Ok(LayerGain {
        nearest: err_nearest,
        gptq: err_gptq,
    })
}

/// `v^T H v`.
fn quad(h: &DMatrix<f64>, v: &[f64]) -> f64 {
    let d = v.len();
    let mut s = 0.0;
    for i in 0..d {
        if v[i] == 0.0 {
            continue;
        }
        let mut r = 0.0;
        for j in 0..d {
            r += h[(i, j)] * v[j];
        }
        s += v[i] * r;
    }
    s
}
