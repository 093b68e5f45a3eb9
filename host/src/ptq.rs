//! Post-training quantisation on the host: a function-preserving rescaling that moves the
//! head's magnitudes into layer 2 ([`equalise`]) and GPTQ rounding of the int8 weights
//! ([`round_net`]).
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
//! Everything is host-side: the result is a [`FloatNet`] whose weights lie on the int8 grid
//! of the original network's scales, which [`sapo_core::quantise::quantise_rounded`] turns
//! into the blob (the controller's format and kernels are unchanged).

use crate::quant::FloatNet;
use nalgebra::DMatrix;
use sapo_core::quantise::weight_scale;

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
pub fn round_net(net: &FloatNet, rows: &[f32]) -> anyhow::Result<(FloatNet, [LayerGain; 3])> {
    let d = net.in_dim();
    if d == 0 || rows.is_empty() || !rows.len().is_multiple_of(d) {
        anyhow::bail!("gptq: {} calibration values for rows of {d}", rows.len());
    }
    let n_rows = rows.len() / d;
    let (h1, h2) = net.hidden();
    let mut out = net.clone();
    // Layer 1 on the calibration rows.
    let x1 = DMatrix::<f64>::from_fn(n_rows, d, |r, c| rows[r * d + c] as f64);
    let g1 = round_layer(&mut out.w1, &mut out.b1, &net.w1, h1, d, &x1)?;
    // Layer 2 on the rounded layer 1's outputs.
    let x2 = forward_relu(&x1, &out.w1, &out.b1, h1);
    let g2 = round_layer2(&mut out, net, &x2)?;
    // The head on the rounded layer 2's outputs.
    let x3 = forward_relu(&x2, &out.w2, &out.b2, h2);
    let mut b3 = [out.b3];
    let g3 = round_layer(&mut out.w3, &mut b3, &net.w3, 1, h2, &x3)?;
    out.b3 = b3[0];
    Ok((out, [g1, g2, g3]))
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
) -> anyhow::Result<LayerGain> {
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

fn nearest(v: f64, s: f64) -> f64 {
    (v / s).round().clamp(-127.0, 127.0) * s
}

/// GPTQ on one layer: `w` (`out x d`, overwritten with the rounded weights) starts as the
/// original `orig`, `b` gets the bias correction; `x` holds the layer's inputs as rows.
fn round_layer(
    w: &mut [f32],
    b: &mut [f32],
    orig: &[f32],
    out: usize,
    d: usize,
    x: &DMatrix<f64>,
) -> anyhow::Result<LayerGain> {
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
        .ok_or_else(|| anyhow::anyhow!("gptq: input second moments not positive definite"))?
        .inverse();
    // Hinv = L L^T; GPTQ walks the rows of the upper factor U = L^T.
    let l = hinv
        .cholesky()
        .ok_or_else(|| anyhow::anyhow!("gptq: inverse second moments not positive definite"))?
        .unpack();
    let mut err_nearest = 0.0;
    let mut err_gptq = 0.0;
    let mut row = vec![0f64; d];
    let mut dn = vec![0f64; d];
    let mut dg = vec![0f64; d];
    for c in 0..out {
        let o = &orig[c * d..(c + 1) * d];
        let s = weight_scale(o) as f64;
        for (r, &v) in row.iter_mut().zip(o) {
            *r = v as f64;
        }
        for i in 0..d {
            let q = nearest(row[i], s);
            let e = (row[i] - q) / l[(i, i)];
            row[i] = q;
            for j in i + 1..d {
                row[j] -= e * l[(j, i)];
            }
        }
        for i in 0..d {
            let wo = o[i] as f64;
            let wq = if dead[i] { nearest(wo, s) } else { row[i] };
            dn[i] = wo - nearest(wo, s);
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
