//! The Gaussian actor-critic of Lutz et al. (2024) in candle (CPU, f32).
//!
//! Two separate tanh MLPs on the (scaled) gap vector, as in their cleanRL script:
//!
//! ```text
//! actor:  obs -> Linear(n, 64) -> tanh -> Linear(64, 64) -> tanh -> Linear(64, m) -> tanh = mean
//! critic: obs -> Linear(n, 64) -> tanh -> Linear(64, 64) -> tanh -> Linear(64, 1)         = V
//! pi(a | obs) = N(mean, diag(exp(log_std) * std_scale)^2)      (log_std state-independent)
//! ```
//!
//! Weights are orthogonally initialised with gain `sqrt(2)` (hidden layers), `0.01` (actor
//! output) and `1` (critic output), biases zero (their `layer_init`). All random numbers come
//! from the caller's seeded ChaCha generator, so a seed fixes the network.
//!
//! `tanh` is a rational approximation (Eigen's `generic_fast_tanh_float`, max error 5e-7
//! against the exact function, see [`fast_tanh`]) run as a candle custom op: libm's
//! `tanhf` alone took a fifth of the training time.
//!
//! Tensor names in the safetensors checkpoint: `actor.{0,1,2}.{weight,bias}`,
//! `critic.{0,1,2}.{weight,bias}`, `log_std` (shape `1 x m`); a weight is `out x in`.

use super::PpoError;
use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Device, Layout, Shape, Tensor, Var, D};
use nalgebra::DMatrix;
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// `0.5 * ln(2 pi)`.
pub const HALF_LN_2PI: f64 = 0.918_938_533_204_672_7;

/// The shape of the network.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Architecture {
    /// Observation size (gap components).
    pub n_obs: usize,
    /// Action size (candidate actuator positions).
    pub n_act: usize,
    /// Hidden widths, the same for actor and critic (theirs: `[64, 64]`).
    pub hidden: Vec<usize>,
}

impl Architecture {
    /// Layer sizes of the actor (`n_obs, hidden.., n_act`) or the critic (`.., 1`).
    fn sizes(&self, out: usize) -> Vec<usize> {
        let mut s = Vec::with_capacity(self.hidden.len() + 2);
        s.push(self.n_obs);
        s.extend_from_slice(&self.hidden);
        s.push(out);
        s
    }
}

/// `tanh` for f32 as a rational function: odd degree-13 numerator over even degree-6
/// denominator on `[-7.905, 7.905]` (outside, the clamp gives `+-(1 - 1e-7)`), identity below
/// `4e-4` (Eigen's `generic_fast_tanh_float` coefficients).
pub fn tanh_f32(a: f32) -> f32 {
    const CLAMP: f32 = 7.905_311;
    const A1: f32 = 4.893_524_6e-3;
    const A3: f32 = 6.372_619_3e-4;
    const A5: f32 = 1.485_722_4e-5;
    const A7: f32 = 5.122_297e-8;
    const A9: f32 = -8.604_672e-11;
    const A11: f32 = 2.000_188e-13;
    const A13: f32 = -2.760_768_5e-16;
    const B0: f32 = 4.893_525e-3;
    const B2: f32 = 2.268_434_6e-3;
    const B4: f32 = 1.185_347e-4;
    const B6: f32 = 1.198_258_4e-6;
    if a.abs() < 4e-4 {
        return a;
    }
    let x = a.clamp(-CLAMP, CLAMP);
    let x2 = x * x;
    let p = ((((((A13 * x2 + A11) * x2 + A9) * x2 + A7) * x2 + A5) * x2 + A3) * x2 + A1) * x;
    let q = ((B6 * x2 + B4) * x2 + B2) * x2 + B0;
    p / q
}

/// The custom op behind [`fast_tanh`]; backward is `grad * (1 - tanh^2)`.
struct FastTanh;

impl CustomOp1 for FastTanh {
    fn name(&self) -> &'static str {
        "fast-tanh"
    }

    fn cpu_fwd(
        &self,
        storage: &CpuStorage,
        layout: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let CpuStorage::F32(data) = storage else {
            candle_core::bail!("fast-tanh: f32 tensors only");
        };
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("fast-tanh: input must be contiguous");
        };
        let out: Vec<f32> = data[start..end].iter().map(|&v| tanh_f32(v)).collect();
        Ok((CpuStorage::F32(out), layout.shape().clone()))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let d = res.sqr()?.affine(-1.0, 1.0)?;
        Ok(Some(grad_res.mul(&d)?))
    }
}

/// Element-wise `tanh` of an f32 tensor (differentiable), via [`tanh_f32`].
pub fn fast_tanh(x: &Tensor) -> candle_core::Result<Tensor> {
    x.contiguous()?.apply_op1(FastTanh)
}

/// `x W^T` for an input `x` that needs no gradient (the observations). The backward pass
/// forms the weight's gradient only: candle's matmul would also form the unused `dL/dx`,
/// a third of the cost of the first (354-wide) layer.
struct ConstInputMatmul;

impl CustomOp2 for ConstInputMatmul {
    fn name(&self) -> &'static str {
        "const-input-matmul"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (CpuStorage::F32(x), CpuStorage::F32(w)) = (s1, s2) else {
            candle_core::bail!("const-input-matmul: f32 tensors only");
        };
        let ((b, k), (o, k2)) = (l1.shape().dims2()?, l2.shape().dims2()?);
        let (Some((xa, xb)), Some((wa, wb))) = (l1.contiguous_offsets(), l2.contiguous_offsets())
        else {
            candle_core::bail!("const-input-matmul: inputs must be contiguous");
        };
        if k != k2 {
            candle_core::bail!("const-input-matmul: {b}x{k} times ({o}x{k2})^T");
        }
        // The plain candle matmul (its gemm) on copies of the two operands.
        let dev = Device::Cpu;
        let xt = Tensor::from_slice(&x[xa..xb], (b, k), &dev)?;
        let wt = Tensor::from_slice(&w[wa..wb], (o, k), &dev)?;
        let out = xt.matmul(&wt.t()?)?.flatten_all()?.to_vec1::<f32>()?;
        Ok((CpuStorage::F32(out), Shape::from((b, o))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        _w: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        Ok((None, Some(grad_res.t()?.matmul(x)?)))
    }
}

#[derive(Debug)]
struct Linear {
    w: Var,
    b: Var,
}

impl Linear {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.matmul(&self.w.as_tensor().t()?)?
            .broadcast_add(self.b.as_tensor())
    }

    /// The same for an input that needs no gradient.
    fn forward_const(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        x.contiguous()?
            .apply_op2(self.w.as_tensor(), ConstInputMatmul)?
            .broadcast_add(self.b.as_tensor())
    }
}

/// Actor and critic parameters.
#[derive(Debug)]
pub struct ActorCritic {
    arch: Architecture,
    device: Device,
    actor: Vec<Linear>,
    critic: Vec<Linear>,
    log_std: Var,
}

/// Torch's `orthogonal_` for an `out x in` weight: the Q factor of a Gaussian matrix with the
/// signs of `diag(R)` folded in, times `gain`. Row-major output.
fn orthogonal(out: usize, inp: usize, gain: f64, rng: &mut impl Rng) -> Vec<f32> {
    let (rows, cols) = (out.max(inp), out.min(inp));
    let a = DMatrix::<f64>::from_fn(rows, cols, |_, _| rng.sample(StandardNormal));
    let qr = a.qr();
    let (mut q, r) = (qr.q(), qr.r());
    for j in 0..cols {
        if r[(j, j)] < 0.0 {
            q.column_mut(j).neg_mut();
        }
    }
    // q is rows x cols with orthonormal columns; the weight is q (out >= in) or q^T.
    let mut w = Vec::with_capacity(out * inp);
    for o in 0..out {
        for i in 0..inp {
            let v = if out >= inp { q[(o, i)] } else { q[(i, o)] };
            w.push((gain * v) as f32);
        }
    }
    w
}

fn mlp(
    sizes: &[usize],
    out_gain: f64,
    rng: &mut impl Rng,
    device: &Device,
) -> Result<Vec<Linear>, PpoError> {
    let mut layers = Vec::with_capacity(sizes.len() - 1);
    for k in 0..sizes.len() - 1 {
        let (inp, out) = (sizes[k], sizes[k + 1]);
        let gain = if k + 2 == sizes.len() {
            out_gain
        } else {
            std::f64::consts::SQRT_2
        };
        let w = Tensor::from_vec(orthogonal(out, inp, gain, rng), (out, inp), device)?;
        layers.push(Linear {
            w: Var::from_tensor(&w)?,
            b: Var::zeros(out, DType::F32, device)?,
        });
    }
    Ok(layers)
}

fn run_mlp(layers: &[Linear], x: &Tensor) -> candle_core::Result<Tensor> {
    let mut h = x.clone();
    for (k, l) in layers.iter().enumerate() {
        h = if k == 0 {
            l.forward_const(&h)?
        } else {
            l.forward(&h)?
        };
        if k + 1 < layers.len() {
            h = fast_tanh(&h)?;
        }
    }
    Ok(h)
}

impl ActorCritic {
    /// A freshly initialised network with `log_std = log_std_init` for every action.
    pub fn new(
        arch: Architecture,
        log_std_init: f64,
        rng: &mut impl Rng,
    ) -> Result<Self, PpoError> {
        if arch.n_obs == 0 || arch.n_act == 0 || arch.hidden.is_empty() || arch.hidden.contains(&0)
        {
            return Err(PpoError::Config {
                field: "hidden",
                reason: format!("bad architecture {arch:?}"),
            });
        }
        let device = Device::Cpu;
        let actor = mlp(&arch.sizes(arch.n_act), 0.01, rng, &device)?;
        let critic = mlp(&arch.sizes(1), 1.0, rng, &device)?;
        let log_std = Var::from_tensor(&Tensor::full(
            log_std_init as f32,
            (1, arch.n_act),
            &device,
        )?)?;
        Ok(ActorCritic {
            arch,
            device,
            actor,
            critic,
            log_std,
        })
    }

    /// The architecture.
    pub fn arch(&self) -> &Architecture {
        &self.arch
    }

    /// The CPU device the tensors live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Trainable variables: all weights and biases, and `log_std` when `with_log_std`.
    pub fn vars(&self, with_log_std: bool) -> Vec<Var> {
        let mut v: Vec<Var> = Vec::new();
        for l in self.actor.iter().chain(&self.critic) {
            v.push(l.w.clone());
            v.push(l.b.clone());
        }
        if with_log_std {
            v.push(self.log_std.clone());
        }
        v
    }

    /// The mean action `tanh(actor(obs))`, `B x m`.
    pub fn mean(&self, obs: &Tensor) -> candle_core::Result<Tensor> {
        fast_tanh(&run_mlp(&self.actor, obs)?)
    }

    /// The state value, length `B`.
    pub fn value(&self, obs: &Tensor) -> candle_core::Result<Tensor> {
        run_mlp(&self.critic, obs)?.squeeze(D::Minus1)
    }

    /// `log_std` as a tensor `1 x m`.
    pub fn log_std(&self) -> &Tensor {
        self.log_std.as_tensor()
    }

    /// `log_std` values.
    pub fn log_std_values(&self) -> Result<Vec<f32>, PpoError> {
        Ok(self.log_std.as_tensor().flatten_all()?.to_vec1::<f32>()?)
    }

    /// Log-density of `actions` (`B x m`) under `N(mean, (exp(log_std) * std_scale)^2)`,
    /// summed over the action dimensions: length `B`. Differentiable in `mean` and `log_std`.
    pub fn log_prob(
        &self,
        mean: &Tensor,
        actions: &Tensor,
        std_scale: f64,
    ) -> candle_core::Result<Tensor> {
        let log_std = self.log_std.as_tensor().affine(1.0, std_scale.ln())?;
        let inv_std = log_std.neg()?.exp()?;
        let z = (actions - mean)?.broadcast_mul(&inv_std)?;
        let per = (z.sqr()?.affine(-0.5, -HALF_LN_2PI)?).broadcast_sub(&log_std)?;
        per.sum(D::Minus1)
    }

    /// Entropy of the Gaussian (the same for every state): `sum_j log_std_j + ln(std_scale) +
    /// 0.5 + 0.5 ln(2 pi)`, a scalar tensor.
    pub fn entropy(&self, std_scale: f64) -> candle_core::Result<Tensor> {
        let m = self.arch.n_act as f64;
        self.log_std
            .as_tensor()
            .sum_all()?
            .affine(1.0, m * (std_scale.ln() + 0.5 + HALF_LN_2PI))
    }

    /// All parameters by their checkpoint names.
    pub fn named_tensors(&self) -> HashMap<String, Tensor> {
        let mut map = HashMap::new();
        for (prefix, layers) in [("actor", &self.actor), ("critic", &self.critic)] {
            for (k, l) in layers.iter().enumerate() {
                map.insert(format!("{prefix}.{k}.weight"), l.w.as_tensor().clone());
                map.insert(format!("{prefix}.{k}.bias"), l.b.as_tensor().clone());
            }
        }
        map.insert("log_std".to_string(), self.log_std.as_tensor().clone());
        map
    }

    /// Overwrites every parameter from `tensors` (names as [`ActorCritic::named_tensors`]);
    /// every name must be present with its exact shape and dtype f32.
    pub fn load_tensors(&self, tensors: &HashMap<String, Tensor>) -> Result<(), PpoError> {
        let own = self.named_tensors();
        if let Some(extra) = tensors.keys().find(|k| !own.contains_key(*k)) {
            return Err(PpoError::Checkpoint(format!("unexpected tensor `{extra}`")));
        }
        let names: Vec<(String, &Var)> = self
            .actor
            .iter()
            .enumerate()
            .flat_map(|(k, l)| {
                [
                    (format!("actor.{k}.weight"), &l.w),
                    (format!("actor.{k}.bias"), &l.b),
                ]
            })
            .chain(self.critic.iter().enumerate().flat_map(|(k, l)| {
                [
                    (format!("critic.{k}.weight"), &l.w),
                    (format!("critic.{k}.bias"), &l.b),
                ]
            }))
            .chain(std::iter::once(("log_std".to_string(), &self.log_std)))
            .collect();
        for (name, var) in names {
            let t = tensors
                .get(&name)
                .ok_or_else(|| PpoError::Checkpoint(format!("missing tensor `{name}`")))?;
            if t.dims() != var.dims() || t.dtype() != DType::F32 {
                return Err(PpoError::Checkpoint(format!(
                    "tensor `{name}` is {:?} {:?}, expected {:?} F32",
                    t.dtype(),
                    t.dims(),
                    var.dims()
                )));
            }
            let host = t.flatten_all()?.to_vec1::<f32>()?;
            if host.iter().any(|v| !v.is_finite()) {
                return Err(PpoError::Checkpoint(format!(
                    "tensor `{name}` has a non-finite value"
                )));
            }
            var.set(&t.to_device(&self.device)?)?;
        }
        Ok(())
    }
}
