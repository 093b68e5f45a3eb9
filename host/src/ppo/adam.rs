//! Adam on the host, with torch's `clip_grad_norm_` folded in.
//!
//! candle's `AdamW` runs about a dozen tensor operations (each allocating) per parameter
//! tensor and step, and the norm clip another few; for this small network (14 tensors, 55 k
//! values, a step every 64 samples) that bookkeeping took a sixth of the training time. Here
//! each gradient is copied to the host once, the global norm is computed and clipped there, and
//! the update is one loop per tensor before the values are written back. The formulas are
//! torch's `Adam` without weight decay:
//!
//! ```text
//! g *= min(1, max_norm / (||g||_2 + 1e-6))                 (global norm over all tensors)
//! m = b1 m + (1 - b1) g;   v = b2 v + (1 - b2) g^2
//! theta -= lr / (1 - b1^t) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)
//! ```

use super::PpoError;
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

/// Adam state for a fixed list of variables.
#[derive(Debug)]
pub struct HostAdam {
    vars: Vec<Var>,
    m: Vec<Vec<f32>>,
    v: Vec<Vec<f32>>,
    t: i32,
    /// Learning rate of the next step.
    pub lr: f64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl HostAdam {
    /// Zero moments for `vars`.
    pub fn new(vars: Vec<Var>, lr: f64, beta1: f64, beta2: f64, eps: f64) -> HostAdam {
        let m = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        let v = vars.iter().map(|v| vec![0.0; v.elem_count()]).collect();
        HostAdam {
            vars,
            m,
            v,
            t: 0,
            lr,
            beta1,
            beta2,
            eps,
        }
    }

    /// One step from `grads`, clipping the global gradient norm to `max_norm` first; returns
    /// the norm before clipping. A variable without a gradient keeps its value and moments.
    pub fn step(&mut self, grads: &GradStore, max_norm: Option<f64>) -> Result<f64, PpoError> {
        let mut gs: Vec<Option<Vec<f32>>> = Vec::with_capacity(self.vars.len());
        let mut sq = 0.0f64;
        for var in &self.vars {
            let g = match grads.get(var.as_tensor()) {
                Some(g) => Some(g.flatten_all()?.to_vec1::<f32>()?),
                None => None,
            };
            if let Some(g) = &g {
                sq += g.iter().map(|&x| f64::from(x) * f64::from(x)).sum::<f64>();
            }
            gs.push(g);
        }
        let norm = sq.sqrt();
        if !norm.is_finite() {
            return Err(PpoError::NonFinite("gradient"));
        }
        let clip = match max_norm {
            Some(mx) if mx / (norm + 1e-6) < 1.0 => (mx / (norm + 1e-6)) as f32,
            _ => 1.0,
        };
        self.t += 1;
        let step = (self.lr / (1.0 - self.beta1.powi(self.t))) as f32;
        let inv_bc2 = (1.0 / (1.0 - self.beta2.powi(self.t)).sqrt()) as f32;
        let (b1, b2, eps) = (self.beta1 as f32, self.beta2 as f32, self.eps as f32);
        for (k, var) in self.vars.iter().enumerate() {
            let Some(g) = &gs[k] else { continue };
            let mut theta = var.as_tensor().flatten_all()?.to_vec1::<f32>()?;
            let (m, v) = (&mut self.m[k], &mut self.v[k]);
            for (((th, &gi), mi), vi) in theta.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut())
            {
                let gi = gi * clip;
                *mi = b1 * *mi + (1.0 - b1) * gi;
                *vi = b2 * *vi + (1.0 - b2) * gi * gi;
                *th -= step * *mi / (vi.sqrt() * inv_bc2 + eps);
            }
            var.set(&Tensor::from_vec(theta, var.shape(), var.device())?)?;
        }
        Ok(norm)
    }
}
