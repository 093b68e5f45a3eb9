//! The Q-network with f32 weights: the host's reference for the int8 network and the
//! exporter's calibration driver (same architecture, PyTorch-convention weights).

use super::{check_finite, QNetError, H_MAX};

/// The same network with f32 weights (the host's reference and the exporter's calibration),
/// borrowing PyTorch-convention row-major (`out x in`) weights.
#[derive(Clone, Copy, Debug)]
pub struct F32Net<'a> {
    in_dim: usize,
    h1: usize,
    h2: usize,
    w1: &'a [f32],
    b1: &'a [f32],
    w2: &'a [f32],
    b2: &'a [f32],
    w3: &'a [f32],
    b3: f32,
    duals: f32,
}

impl<'a> F32Net<'a> {
    /// Checks shapes: `w1: h1 x in_dim`, `b1: h1`, `w2: h2 x h1`, `b2: h2`, `w3: h2`, and that
    /// the hidden widths fit [`H_MAX`]; weights must be finite.
    pub fn new(
        in_dim: usize,
        w1: &'a [f32],
        b1: &'a [f32],
        w2: &'a [f32],
        b2: &'a [f32],
        w3: &'a [f32],
        b3: f32,
    ) -> Result<Self, QNetError> {
        let h1 = b1.len();
        let h2 = b2.len();
        if h1 == 0 || h1 > H_MAX {
            return Err(QNetError::Length("enc1.bias", H_MAX, h1));
        }
        if h2 == 0 || h2 > H_MAX {
            return Err(QNetError::Length("enc2.bias", H_MAX, h2));
        }
        if w1.len() != h1 * in_dim {
            return Err(QNetError::Length("enc1.weight", h1 * in_dim, w1.len()));
        }
        if w2.len() != h2 * h1 {
            return Err(QNetError::Length("enc2.weight", h2 * h1, w2.len()));
        }
        if w3.len() != h2 {
            return Err(QNetError::Length("adv.weight", h2, w3.len()));
        }
        for (what, v) in [
            ("enc1.weight", w1),
            ("enc1.bias", b1),
            ("enc2.weight", w2),
            ("enc2.bias", b2),
            ("adv.weight", w3),
        ] {
            check_finite(what, v)?;
        }
        if !b3.is_finite() {
            return Err(QNetError::NonFinite("adv.bias", 0));
        }
        Ok(F32Net {
            in_dim,
            h1,
            h2,
            w1,
            b1,
            w2,
            b2,
            w3,
            b3,
            duals: 0.0,
        })
    }

    /// The same network with the weight `w_r` of the LP-duals term of the advantage (see
    /// [`super::Features`]; [`F32Net::forward`] itself never adds it, the policy does).
    pub fn with_duals_weight(self, w: f32) -> Result<Self, QNetError> {
        if !w.is_finite() {
            return Err(QNetError::NonFinite("duals.weight", 0));
        }
        Ok(F32Net { duals: w, ..self })
    }

    /// Weight of the LP-duals term (0 unless set by [`F32Net::with_duals_weight`]).
    pub fn duals_weight(&self) -> f32 {
        self.duals
    }

    /// Row length.
    pub fn in_dim(&self) -> usize {
        self.in_dim
    }
    /// Hidden widths.
    pub fn hidden(&self) -> (usize, usize) {
        (self.h1, self.h2)
    }
    #[allow(clippy::type_complexity)]
    /// The weights: `(w1, b1, w2, b2, w3, b3)`.
    pub fn params(&self) -> (&'a [f32], &'a [f32], &'a [f32], &'a [f32], &'a [f32], f32) {
        (self.w1, self.b1, self.w2, self.b2, self.w3, self.b3)
    }

    /// The advantage of one row, writing the hidden activations if asked.
    pub fn forward(
        &self,
        x: &[f32],
        h1_out: Option<&mut [f32]>,
        h2_out: Option<&mut [f32]>,
    ) -> Result<f32, QNetError> {
        if x.len() != self.in_dim {
            return Err(QNetError::Length("row", self.in_dim, x.len()));
        }
        check_finite("row", x)?;
        let mut a1 = [0f32; H_MAX];
        let mut a2 = [0f32; H_MAX];
        for c in 0..self.h1 {
            let row = &self.w1[c * self.in_dim..(c + 1) * self.in_dim];
            let v = dot_f32(row, x) + self.b1[c];
            a1[c] = v.max(0.0);
        }
        for c in 0..self.h2 {
            let row = &self.w2[c * self.h1..(c + 1) * self.h1];
            let v = dot_f32(row, &a1[..self.h1]) + self.b2[c];
            a2[c] = v.max(0.0);
        }
        let a = dot_f32(self.w3, &a2[..self.h2]) + self.b3;
        if let Some(h) = h1_out {
            for (o, &v) in h.iter_mut().zip(&a1[..self.h1]) {
                *o = v;
            }
        }
        if let Some(h) = h2_out {
            for (o, &v) in h.iter_mut().zip(&a2[..self.h2]) {
                *o = v;
            }
        }
        Ok(a)
    }
}

#[inline]
fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    let mut s = [0f32; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        s[0] += x[0] * y[0];
        s[1] += x[1] * y[1];
        s[2] += x[2] * y[2];
        s[3] += x[3] * y[3];
    }
    let t: f32 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(x, y)| x * y)
        .sum();
    (s[0] + s[1]) + (s[2] + s[3]) + t
}
