//! The two networks of the paper, in candle (f32, CPU), with the controller's tensor names.
//!
//! Both score every unchosen candidate actuator of a state with one *per-candidate encoder*
//! shared across the `m` rows (the paper's input is the `m x in_dim` matrix of Figure 5):
//!
//! ```text
//! row_e = [u_o,norm^e (n) | psi_o,norm (n) | delta_S / ||delta_S||_2 (n, "delta" features only)]
//! h1 = relu(enc1(row_e)),  h2 = relu(enc2(h1)),  A_e = adv(h2)
//! ```
//!
//! - [`NetKind::Dueling`] (SAPO-RL, paper 3.4): a value head on the masked mean of the row
//!   embeddings, `V = val2(relu(val1(mean_{e unchosen} h2_e)))`, and
//!   `Q_e = V + A_e - mean_{unchosen}(A)`. Greedy selection needs only `A` (V and the mean are
//!   the same for every candidate), which is why the controller can drop the value head.
//! - [`NetKind::RewardEstimator`] (SAPO-ReEs, paper 4.3): the same encoder and a scalar head
//!   (stored under the name `adv`) that regresses the immediate reward of eq. 9.
//!
//! Tensor names are fixed because the int8 exporter reads them: `enc1.weight` (out x in),
//! `enc1.bias`, `enc2.*`, `adv.*`, `val1.*`, `val2.*` (the last two for the dueling net only).
//!
//! **Why the first layer is split.** Every block of the row except `u_o,norm^e` is the same for
//! all `m` rows of a state, so `enc1(row_e) = W_u u_e + (W_c c + b)` with `c` the per-state
//! context `[psi | delta]`: the context product is computed once per state and broadcast. The
//! stored `enc1.weight` is still the single `64 x in_dim` matrix (the two products read column
//! ranges of it), so the exported network is exactly the paper's per-row MLP. This halves the
//! dominant matmul of training.

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use rand::Rng;
use serde::{Deserialize, Serialize};

use super::RlError;

/// Which blocks make up one candidate's row, and whether the advantage has the LP-duals term
/// (the core's [`sapo_core::net::qnet::Features`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Features {
    /// The paper's `[u_o,norm^e, psi_o,norm]`, `2n` values.
    Paper,
    /// The paper's blocks plus the current gap vector `delta_S` normalised to unit L2, `3n`.
    Delta,
    /// The paper's blocks plus the LP-duals feature `r_e` (the candidate's first-order gain
    /// `|lambda^T u_e| h_e` over the largest), which enters the advantage as `w_r r_e`.
    Duals,
    /// `delta` and `duals` together.
    DeltaDuals,
}

impl Features {
    /// Number of length-`n` blocks in a row.
    pub fn blocks(self) -> usize {
        self.core().blocks()
    }

    /// Whether the row has the `delta_S` block.
    pub fn delta(self) -> bool {
        self.core().delta()
    }

    /// Whether the advantage has the LP-duals term.
    pub fn duals(self) -> bool {
        self.core().duals()
    }

    /// The controller's variant.
    pub fn core(self) -> sapo_core::net::qnet::Features {
        use sapo_core::net::qnet::Features as F;
        match self {
            Features::Paper => F::Paper,
            Features::Delta => F::PaperDelta,
            Features::Duals => F::PaperDuals,
            Features::DeltaDuals => F::PaperDeltaDuals,
        }
    }

    /// Number of per-state context blocks (every block but the candidate's own column).
    pub fn context_blocks(self) -> usize {
        self.blocks() - 1
    }

    /// The variant of the controller's `f` (inverse of [`Features::core`]).
    pub fn of_core(f: sapo_core::net::qnet::Features) -> Features {
        [
            Features::Paper,
            Features::Delta,
            Features::Duals,
            Features::DeltaDuals,
        ]
        .into_iter()
        .find(|v| v.core() == f)
        .unwrap_or(Features::Paper)
    }

    /// The CLI / JSON name.
    pub fn name(self) -> &'static str {
        match self {
            Features::Paper => "paper",
            Features::Delta => "delta",
            Features::Duals => "duals",
            Features::DeltaDuals => "delta-duals",
        }
    }
}

/// Which head sits on the encoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NetKind {
    /// The dueling Q-network of SAPO-RL.
    Dueling,
    /// The reward estimator of SAPO-ReEs.
    RewardEstimator,
}

/// The architecture: everything needed to rebuild the network from its tensors.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Arch {
    /// Dueling Q-network or reward estimator.
    pub kind: NetKind,
    /// Gap components.
    pub n: usize,
    /// Candidate actuators.
    pub m: usize,
    /// Row layout.
    pub features: Features,
    /// Width of `enc1`, `enc2` (and `val1`).
    pub hidden: usize,
}

/// The controller's budgets (issue "SAPO-RL on the host").
pub const INT8_BUDGET_BYTES: usize = 128 * 1024;
/// Multiply-accumulates allowed per decision step on the controller.
pub const MACS_BUDGET: usize = 2_000_000;

impl Arch {
    /// Length of one candidate's row.
    pub fn in_dim(&self) -> usize {
        self.features.blocks() * self.n
    }

    /// `(name, rows, cols)` of every weight matrix, in export order.
    pub fn layers(&self) -> Vec<(&'static str, usize, usize)> {
        let h = self.hidden;
        let mut v = vec![("enc1", h, self.in_dim()), ("enc2", h, h), ("adv", 1, h)];
        if self.kind == NetKind::Dueling {
            v.push(("val1", h, h));
            v.push(("val2", 1, h));
        }
        v
    }

    /// Number of weights (matrix entries, int8 on the controller).
    pub fn weight_count(&self) -> usize {
        self.layers().iter().map(|(_, r, c)| r * c).sum()
    }

    /// Number of biases (int32 on the controller).
    pub fn bias_count(&self) -> usize {
        self.layers().iter().map(|(_, r, _)| r).sum()
    }

    /// Bytes of the int8 weight matrices.
    pub fn int8_weight_bytes(&self) -> usize {
        self.weight_count()
    }

    /// Bytes of the int8 network with int32 biases.
    pub fn int8_total_bytes(&self) -> usize {
        self.weight_count() + 4 * self.bias_count()
    }

    /// Multiply-accumulates of one decision step evaluated the plain way (every one of the `m`
    /// rows through the whole encoder and the advantage head, plus the value head once), an upper
    /// bound on what the controller does.
    pub fn macs_per_step(&self) -> usize {
        let h = self.hidden;
        let per_row = self.in_dim() * h + h * h + h;
        let value = if self.kind == NetKind::Dueling {
            h * h + h
        } else {
            0
        };
        self.m * per_row + value
    }

    /// Checks the budgets and the core's capacities.
    pub fn check(&self) -> Result<(), RlError> {
        if self.n == 0 || self.m == 0 || self.m > sapo_core::M_MAX || self.n > sapo_core::N_MAX {
            return Err(RlError::Config(format!(
                "network for n = {}, m = {} is outside the core's capacities (n <= {}, m <= {})",
                self.n,
                self.m,
                sapo_core::N_MAX,
                sapo_core::M_MAX
            )));
        }
        if self.hidden == 0 {
            return Err(RlError::Config("hidden width must be positive".into()));
        }
        if self.int8_weight_bytes() > INT8_BUDGET_BYTES {
            return Err(RlError::Config(format!(
                "network needs {} bytes of int8 weights, over the {INT8_BUDGET_BYTES}-byte budget",
                self.int8_weight_bytes()
            )));
        }
        if self.macs_per_step() > MACS_BUDGET {
            return Err(RlError::Config(format!(
                "network needs {} MACs per decision step, over the {MACS_BUDGET} budget",
                self.macs_per_step()
            )));
        }
        Ok(())
    }
}

/// The tensors of one network (trainable variables or a frozen copy).
#[derive(Clone, Debug)]
pub struct Weights {
    arch: Arch,
    enc1_w: Tensor,
    enc1_b: Tensor,
    enc2_w: Tensor,
    enc2_b: Tensor,
    adv_w: Tensor,
    adv_b: Tensor,
    /// `(val1.w, val1.b, val2.w, val2.b)` for the dueling net.
    val: Option<(Tensor, Tensor, Tensor, Tensor)>,
    /// `duals.weight` (shape `[1]`), the weight of the LP-duals term, for the `duals` features.
    duals: Option<Tensor>,
}

/// A batch of states in the layout the encoder reads.
///
/// `u` holds `b x rows` candidate columns (`n` each), `ctx` one context (`context_blocks x n`)
/// per state, `mask` 1.0 for an unchosen candidate and 0.0 for a chosen one.
#[derive(Clone, Debug, Default)]
pub struct StateBatch {
    /// States in the batch.
    pub b: usize,
    /// Rows per state (`m` for scoring, 1 for the reward estimator's training rows).
    pub rows: usize,
    /// `b * rows * n` values.
    pub u: Vec<f32>,
    /// `b * context_blocks * n` values.
    pub ctx: Vec<f32>,
    /// `b * rows` values.
    pub mask: Vec<f32>,
    /// `b * rows` values of the LP-duals feature (`duals` features only, else empty).
    pub r: Vec<f32>,
}

impl StateBatch {
    /// An empty batch for `rows` rows per state.
    pub fn new(rows: usize) -> Self {
        StateBatch {
            rows,
            ..Default::default()
        }
    }

    /// Drops the contents, keeps the allocations.
    pub fn clear(&mut self) {
        self.b = 0;
        self.u.clear();
        self.ctx.clear();
        self.mask.clear();
        self.r.clear();
    }
}

fn uniform_tensor<R: Rng>(
    rng: &mut R,
    rows: usize,
    cols: usize,
    bound: f32,
    dev: &Device,
) -> Result<Tensor, RlError> {
    let v: Vec<f32> = (0..rows * cols)
        .map(|_| rng.gen_range(-bound..=bound))
        .collect();
    let shape: Vec<usize> = if rows == 1 && cols == 0 {
        vec![1]
    } else {
        vec![rows, cols]
    };
    Ok(Tensor::from_vec(v, shape, dev)?)
}

impl Weights {
    /// The architecture.
    pub fn arch(&self) -> &Arch {
        &self.arch
    }

    /// Fresh trainable weights registered in `varmap` under the fixed names, uniform like
    /// PyTorch's `nn.Linear` (`+-1/sqrt(fan_in)`, biases too) except `enc1`'s weights (see
    /// the comment inside), drawn from `rng` so that a seed fixes them (candle's own CPU
    /// initialisers draw from an unseeded generator).
    pub fn init<R: Rng>(arch: Arch, varmap: &VarMap, rng: &mut R) -> Result<Weights, RlError> {
        arch.check()?;
        let dev = Device::Cpu;
        let mut data = varmap
            .data()
            .lock()
            .map_err(|_| RlError::Config("variable map lock poisoned".into()))?;
        let mut take = |name: &str,
                        rows: usize,
                        cols: usize,
                        w_bound: f32|
         -> Result<(Tensor, Tensor), RlError> {
            let w = Var::from_tensor(&uniform_tensor(rng, rows, cols, w_bound, &dev)?)?;
            let bb = 1.0 / (cols as f32).sqrt();
            let bv: Vec<f32> = (0..rows).map(|_| rng.gen_range(-bb..=bb)).collect();
            let b = Var::from_tensor(&Tensor::from_vec(bv, rows, &dev)?)?;
            let (wt, bt) = (w.as_tensor().clone(), b.as_tensor().clone());
            data.insert(format!("{name}.weight"), w);
            data.insert(format!("{name}.bias"), b);
            Ok((wt, bt))
        };
        let h = arch.hidden;
        let std = |fan_in: usize| 1.0 / (fan_in as f32).sqrt();
        // The row is `blocks` unit-L2 vectors of length n (entries ~ 1/sqrt(n), not ~ 1), so the
        // usual 1/sqrt(fan_in) would give pre-activations ~ 0.03 that a few Adam steps of 5e-4
        // push below zero for good (dead units: DQfD pre-training collapsed that way). Sizing
        // `enc1` for the actual input norm, 1/sqrt(blocks), gives the usual O(1) scale.
        let enc1_bound = 1.0 / (arch.features.blocks() as f32).sqrt();
        let (enc1_w, enc1_b) = take("enc1", h, arch.in_dim(), enc1_bound)?;
        let (enc2_w, enc2_b) = take("enc2", h, h, std(h))?;
        let (adv_w, adv_b) = take("adv", 1, h, std(h))?;
        let val = if arch.kind == NetKind::Dueling {
            let (a, b) = take("val1", h, h, std(h))?;
            let (c, d) = take("val2", 1, h, std(h))?;
            Some((a, b, c, d))
        } else {
            None
        };
        // The duals term starts at 0: the network begins as the plain MLP and learns how much
        // the LP's ranking is worth.
        let duals = if arch.features.duals() {
            let w = Var::from_tensor(&Tensor::zeros(1, DType::F32, &dev)?)?;
            let t = w.as_tensor().clone();
            data.insert("duals.weight".into(), w);
            Some(t)
        } else {
            None
        };
        Ok(Weights {
            arch,
            enc1_w,
            enc1_b,
            enc2_w,
            enc2_b,
            adv_w,
            adv_b,
            val,
            duals,
        })
    }

    /// Weights from named tensors (a loaded checkpoint), with every shape checked.
    pub fn from_named(
        arch: Arch,
        get: &dyn Fn(&str) -> Option<Tensor>,
    ) -> Result<Weights, RlError> {
        arch.check()?;
        let load = |name: &str, shape: &[usize]| -> Result<Tensor, RlError> {
            let t = get(name)
                .ok_or_else(|| RlError::checkpoint(format!("tensor `{name}` is missing")))?;
            if t.dims() != shape {
                return Err(RlError::checkpoint(format!(
                    "tensor `{name}` has shape {:?}, the architecture needs {shape:?}",
                    t.dims()
                )));
            }
            Ok(t.to_dtype(DType::F32)?)
        };
        let h = arch.hidden;
        let val = if arch.kind == NetKind::Dueling {
            Some((
                load("val1.weight", &[h, h])?,
                load("val1.bias", &[h])?,
                load("val2.weight", &[1, h])?,
                load("val2.bias", &[1])?,
            ))
        } else {
            None
        };
        let duals = if arch.features.duals() {
            Some(load("duals.weight", &[1])?)
        } else {
            None
        };
        Ok(Weights {
            arch,
            enc1_w: load("enc1.weight", &[h, arch.in_dim()])?,
            enc1_b: load("enc1.bias", &[h])?,
            enc2_w: load("enc2.weight", &[h, h])?,
            enc2_b: load("enc2.bias", &[h])?,
            adv_w: load("adv.weight", &[1, h])?,
            adv_b: load("adv.bias", &[1])?,
            val,
            duals,
        })
    }

    pub(crate) fn tensors(&self) -> Vec<&Tensor> {
        let mut v = vec![
            &self.enc1_w,
            &self.enc1_b,
            &self.enc2_w,
            &self.enc2_b,
            &self.adv_w,
            &self.adv_b,
        ];
        if let Some((a, b, c, d)) = &self.val {
            v.extend([a, b, c, d]);
        }
        if let Some(d) = &self.duals {
            v.push(d);
        }
        v
    }

    /// The weight of the LP-duals term (`duals` features), as a number.
    pub fn duals_weight(&self) -> Result<Option<f32>, RlError> {
        match &self.duals {
            Some(t) => Ok(Some(t.flatten_all()?.to_vec1::<f32>()?[0])),
            None => Ok(None),
        }
    }

    fn map(&self, f: &dyn Fn(&Tensor) -> Result<Tensor, RlError>) -> Result<Weights, RlError> {
        let val = match &self.val {
            Some((a, b, c, d)) => Some((f(a)?, f(b)?, f(c)?, f(d)?)),
            None => None,
        };
        let duals = match &self.duals {
            Some(d) => Some(f(d)?),
            None => None,
        };
        Ok(Weights {
            arch: self.arch,
            enc1_w: f(&self.enc1_w)?,
            enc1_b: f(&self.enc1_b)?,
            enc2_w: f(&self.enc2_w)?,
            enc2_b: f(&self.enc2_b)?,
            adv_w: f(&self.adv_w)?,
            adv_b: f(&self.adv_b)?,
            val,
            duals,
        })
    }

    /// The tensor stored under `name` (`enc1.weight`, ..., as in the checkpoint).
    pub fn tensor(&self, name: &str) -> Option<&Tensor> {
        if name == "duals.weight" {
            return self.duals.as_ref();
        }
        let layers = self.arch.layers();
        let flat = self.tensors();
        layers.iter().enumerate().find_map(|(i, (l, _, _))| {
            if name == format!("{l}.weight") {
                flat.get(2 * i).copied()
            } else if name == format!("{l}.bias") {
                flat.get(2 * i + 1).copied()
            } else {
                None
            }
        })
    }

    /// A frozen deep copy (the target network): later optimiser steps do not reach it.
    pub fn frozen_copy(&self) -> Result<Weights, RlError> {
        self.map(&|t| Ok(t.copy()?.detach()))
    }

    /// `(1 - t) self + t other`, tensor by tensor, without gradient tracking (the running
    /// mean of weight averaging: `t = 1 / (count + 1)`). Refused for another architecture.
    pub fn blend(&self, other: &Weights, t: f64) -> Result<Weights, RlError> {
        if self.arch != other.arch {
            return Err(RlError::Config(
                "weights of different architectures cannot be averaged".into(),
            ));
        }
        let mix = |a: &Tensor, b: &Tensor| -> Result<Tensor, RlError> {
            Ok(((a.detach() * (1.0 - t))? + (b.detach() * t)?)?)
        };
        let val = match (&self.val, &other.val) {
            (Some((a0, a1, a2, a3)), Some((b0, b1, b2, b3))) => {
                Some((mix(a0, b0)?, mix(a1, b1)?, mix(a2, b2)?, mix(a3, b3)?))
            }
            (None, None) => None,
            _ => {
                return Err(RlError::Config(
                    "weights with and without a value head".into(),
                ))
            }
        };
        let duals = match (&self.duals, &other.duals) {
            (Some(a), Some(b)) => Some(mix(a, b)?),
            (None, None) => None,
            _ => {
                return Err(RlError::Config(
                    "weights with and without a duals weight".into(),
                ))
            }
        };
        Ok(Weights {
            arch: self.arch,
            enc1_w: mix(&self.enc1_w, &other.enc1_w)?,
            enc1_b: mix(&self.enc1_b, &other.enc1_b)?,
            enc2_w: mix(&self.enc2_w, &other.enc2_w)?,
            enc2_b: mix(&self.enc2_b, &other.enc2_b)?,
            adv_w: mix(&self.adv_w, &other.adv_w)?,
            adv_b: mix(&self.adv_b, &other.adv_b)?,
            val,
            duals,
        })
    }

    /// The same storage without gradient tracking (for inference on the current weights).
    pub fn detached(&self) -> Result<Weights, RlError> {
        self.map(&|t| Ok(t.detach()))
    }

    /// All values, flattened in a fixed order (for determinism tests and fingerprints).
    pub fn flat_values(&self) -> Result<Vec<f32>, RlError> {
        let mut out = Vec::new();
        for t in self.tensors() {
            out.extend(t.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(out)
    }

    /// The per-row embeddings `h2`, shape `(b * rows, hidden)`.
    ///
    /// Every broadcast is a product with a constant 0/1 matrix of [`BatchTensors`] (`x + 1 b^T`
    /// for a bias, `E c` to repeat a state's context on its rows): candle's backward pass of a
    /// broadcast is a strided reduction, several times slower than the equivalent gemm.
    fn encode(&self, t: &BatchTensors) -> Result<Tensor, RlError> {
        let a = &self.arch;
        let (n, h) = (a.n, a.hidden);
        let cb = a.features.context_blocks();
        let hu = if self.enc1_w.track_op() {
            // Training: the product with the candidate columns through the custom op, which
            // skips the gradient with respect to the (constant) input.
            self.enc1_w
                .apply_op1(ColumnsProduct { x: t.u.clone(), n })?
        } else {
            t.u.matmul(&self.enc1_w.narrow(1, 0, n)?.t()?)?
        };
        let w_c = self.enc1_w.narrow(1, n, cb * n)?;
        let hc = (t.ctx.matmul(&w_c.t()?)? + t.ones_b.matmul(&self.enc1_b.reshape((1, h))?)?)?;
        let h1 = (hu + t.expand.matmul(&hc)?)?.relu()?;
        let h2 =
            (h1.matmul(&self.enc2_w.t()?)? + t.ones_r.matmul(&self.enc2_b.reshape((1, h))?)?)?;
        Ok(h2.relu()?)
    }

    /// Scores of every row, shape `(b, rows)`: Q-values for the dueling net (with the value
    /// head on the masked mean of the embeddings), predicted rewards for the estimator. Scores
    /// of masked (chosen) rows are meaningless; callers mask them.
    pub fn forward(&self, batch: &StateBatch) -> Result<Tensor, RlError> {
        self.forward_t(&BatchTensors::new(&self.arch, batch)?)
    }

    /// [`Weights::forward`] on a batch already converted to tensors (to score one batch with
    /// two networks without converting it twice).
    pub fn forward_t(&self, t: &BatchTensors) -> Result<Tensor, RlError> {
        if t.n != self.arch.n || t.cb != self.arch.features.context_blocks() {
            return Err(RlError::Config(
                "state batch was built for another network".into(),
            ));
        }
        let (b, rows) = (t.b, t.rows);
        let h2 = self.encode(t)?; // (b rows, h)
        let mut adv =
            (h2.matmul(&self.adv_w.t()?)? + t.ones_r.matmul(&self.adv_b.reshape((1, 1))?)?)?;
        match (&self.duals, &t.r) {
            (Some(w), Some(r)) => adv = (adv + r.matmul(&w.reshape((1, 1))?)?)?,
            (None, None) => {}
            _ => {
                return Err(RlError::Config(
                    "state batch's duals feature does not match the network".into(),
                ))
            }
        }
        let Some((v1w, v1b, v2w, v2b)) = &self.val else {
            return Ok(adv.reshape((b, rows))?);
        };
        let h = self.arch.hidden;
        // Masked means over the unchosen rows of each state: (b, b rows) weights times rows.
        let emb = t.mean.matmul(&h2)?; // (b, h)
        let v = (emb.matmul(&v1w.t()?)? + t.ones_b.matmul(&v1b.reshape((1, h))?)?)?.relu()?;
        let v = (v.matmul(&v2w.t()?)? + t.ones_b.matmul(&v2b.reshape((1, 1))?)?)?; // (b, 1)
        let mean_adv = t.mean.matmul(&adv)?; // (b, 1)
        let q = (adv + t.expand.matmul(&(v - mean_adv)?)?)?;
        Ok(q.reshape((b, rows))?)
    }

    /// Scores as host vectors, `b` rows of `rows` values.
    pub fn scores(&self, batch: &StateBatch) -> Result<Vec<Vec<f32>>, RlError> {
        Ok(self.forward(batch)?.to_vec2::<f32>()?)
    }
}

/// A [`StateBatch`] as tensors: `u (b rows, n)`, `ctx (b, cb n)`, `mask (b, rows)`, and the
/// constant matrices that replace broadcasts: `ones_r (b rows, 1)`, `ones_b (b, 1)`, the
/// expansion `expand (b rows, b)` (row `i` has a one in column `i / rows`) and the masked
/// mean `mean (b, b rows)` (`mask / count` on the state's own rows).
#[derive(Clone, Debug)]
pub struct BatchTensors {
    b: usize,
    rows: usize,
    n: usize,
    cb: usize,
    u: Tensor,
    ctx: Tensor,
    mask: Tensor,
    /// The LP-duals feature `(b rows, 1)`, for the `duals` features.
    r: Option<Tensor>,
    ones_r: Tensor,
    ones_b: Tensor,
    expand: Tensor,
    mean: Tensor,
}

impl BatchTensors {
    /// Converts `batch` for a network of architecture `arch` (sizes checked).
    pub fn new(arch: &Arch, batch: &StateBatch) -> Result<Self, RlError> {
        let (n, rows, b) = (arch.n, batch.rows, batch.b);
        let cb = arch.features.context_blocks();
        let nr = if arch.features.duals() { b * rows } else { 0 };
        if b == 0
            || rows == 0
            || batch.u.len() != b * rows * n
            || batch.ctx.len() != b * cb * n
            || batch.mask.len() != b * rows
            || batch.r.len() != nr
        {
            return Err(RlError::Config(format!(
                "state batch has inconsistent sizes (b = {b}, rows = {rows}, u = {}, ctx = {}, mask = {}, duals = {})",
                batch.u.len(),
                batch.ctx.len(),
                batch.mask.len(),
                batch.r.len()
            )));
        }
        let dev = Device::Cpu;
        let r = b * rows;
        let mut expand = vec![0f32; r * b];
        let mut mean = vec![0f32; b * r];
        for s in 0..b {
            let m = &batch.mask[s * rows..(s + 1) * rows];
            let count = m.iter().sum::<f32>().max(1.0);
            for (j, &k) in m.iter().enumerate() {
                let i = s * rows + j;
                expand[i * b + s] = 1.0;
                mean[s * r + i] = k / count;
            }
        }
        Ok(BatchTensors {
            b,
            rows,
            n,
            cb,
            u: Tensor::from_slice(&batch.u, (r, n), &dev)?,
            ctx: Tensor::from_slice(&batch.ctx, (b, cb * n), &dev)?,
            mask: Tensor::from_slice(&batch.mask, (b, rows), &dev)?,
            r: if nr > 0 {
                Some(Tensor::from_slice(&batch.r, (b * rows, 1), &dev)?)
            } else {
                None
            },
            ones_r: Tensor::ones((r, 1), DType::F32, &dev)?,
            ones_b: Tensor::ones((b, 1), DType::F32, &dev)?,
            expand: Tensor::from_vec(expand, (r, b), &dev)?,
            mean: Tensor::from_vec(mean, (b, r), &dev)?,
        })
    }

    /// The mask tensor `(b, rows)`.
    pub fn mask(&self) -> &Tensor {
        &self.mask
    }
}

/// `x W[:, ..n]^T` as a custom op on the whole `enc1.weight` `W` (`h x in_dim`), with the
/// gradient taken with respect to `W` only: candle's matmul would also form the gradient with
/// respect to `x` (a `(b m) x n` matrix, as large as the forward product), which training never
/// needs because `x` is data.
struct ColumnsProduct {
    /// `(rows, n)` candidate columns.
    x: Tensor,
    n: usize,
}

impl candle_core::CustomOp1 for ColumnsProduct {
    fn name(&self) -> &'static str {
        "columns-product"
    }

    fn cpu_fwd(
        &self,
        storage: &candle_core::CpuStorage,
        layout: &candle_core::Layout,
    ) -> candle_core::Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let (h, in_dim) = layout.shape().dims2()?;
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("columns-product: enc1.weight must be contiguous");
        };
        let w = storage.as_slice::<f32>()?;
        let w = Tensor::from_slice(&w[start..end], (h, in_dim), &Device::Cpu)?;
        let y = self.x.matmul(&w.narrow(1, 0, self.n)?.t()?)?;
        let shape = y.shape().clone();
        let v = y.flatten_all()?.to_vec1::<f32>()?;
        Ok((candle_core::CpuStorage::F32(v), shape))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let (h, in_dim) = arg.dims2()?;
        let gw = grad_res.t()?.matmul(&self.x)?; // (h, n)
        if in_dim == self.n {
            return Ok(Some(gw));
        }
        let rest = Tensor::zeros((h, in_dim - self.n), arg.dtype(), arg.device())?;
        Ok(Some(Tensor::cat(&[&gw, &rest], 1)?))
    }
}

/// The index of the best unchosen row (`mask > 0`), ties to the lowest index.
pub fn masked_argmax(scores: &[f32], mask: &[f32]) -> Option<usize> {
    let mut best: Option<(usize, f32)> = None;
    for (i, (&s, &k)) in scores.iter().zip(mask).enumerate() {
        if k > 0.0 && best.is_none_or(|(_, bs)| s > bs) {
            best = Some((i, s));
        }
    }
    best.map(|(i, _)| i)
}
