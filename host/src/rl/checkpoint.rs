//! Agent checkpoints: the weights as safetensors (candle's `VarMap::save` format, tensor names
//! fixed by [`super::net`]) and a JSON sidecar `FILE.json` (the checkpoint path with `.json`
//! appended) that records the architecture, the training settings and the outcome.
//!
//! The format and the reader are the shared ones ([`crate::agent::checkpoint`]): the metadata
//! (the sidecar, or its copy in the safetensors header) says which network the tensors form;
//! every tensor's shape is checked against it on load, and a mismatch is bad input (exit
//! code 2), like any malformed input file.

use std::collections::HashMap;
use std::path::Path;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};

use super::net::{Arch, Weights};
use super::{Hyper, Method, RlError};

/// The sidecar's format tag (the shared one).
pub use crate::agent::checkpoint::FORMAT;

/// One periodic evaluation (the record every method shares).
pub use crate::curve::EvalPoint;

/// The JSON sidecar.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Always [`FORMAT`].
    pub format: String,
    /// SAPO-RL or SAPO-ReEs.
    pub method: Method,
    /// The network.
    pub arch: Arch,
    /// Row length (`arch.in_dim()`, repeated for readers that do not know the layout).
    pub in_dim: usize,
    /// Widths of the hidden layers (`enc1`, `enc2`, and `val1` for the dueling net).
    pub hidden_sizes: Vec<usize>,
    /// Episode length M (the cap in spec mode).
    pub actuators: usize,
    /// MG spec that ended training episodes, if any.
    pub mg_spec: Option<f64>,
    /// Top-K LP check used at evaluation (0 = plain greedy on the scores).
    pub check_top: u8,
    /// Training episodes run.
    pub episodes: usize,
    /// Seed of the run.
    pub seed: u64,
    /// Training pairs whose certified optima were used as demonstrations (0 = pure RL).
    pub demos: usize,
    /// Prefix optima (fewer actuators, or spec mode) added as demonstrations
    /// (`--prefix-demos-file`; 0 = none).
    #[serde(default)]
    pub prefix_demos: usize,
    /// The weight average of the run (`--average-from`), evaluated on validation as one more
    /// candidate of the checkpoint selection; `None` when the run did not average.
    #[serde(default)]
    pub average: Option<WeightAverage>,
    /// Hyper-parameters.
    pub hyper: Hyper,
    /// Where the data came from (a directory or `builtin`).
    pub data: String,
    /// Training pairings used for training.
    pub train_pairings: usize,
    /// Held-out pairings of training shapes used for checkpoint selection.
    pub val_pairings: usize,
    /// Best validation mean MG (the saved weights).
    pub best_val_mg: f64,
    /// Episode at which it was reached.
    pub best_episode: usize,
    /// Greedy's mean MG on the validation pairings (a reference, not used for selection).
    #[serde(default)]
    pub val_greedy_mg: f64,
    /// Wall-clock seconds of the whole run.
    pub wall_s: f64,
    /// Seconds spent solving for demonstrations.
    pub demo_wall_s: f64,
    /// Demonstration transitions in the replay.
    #[serde(default)]
    pub demo_transitions: usize,
    /// Bytes of int8 weight matrices on the controller.
    pub int8_weight_bytes: usize,
    /// Bytes with int32 biases.
    pub int8_total_bytes: usize,
    /// Multiply-accumulates per decision step.
    pub macs_per_step: usize,
    /// Gradient updates done.
    pub updates: usize,
    /// Environment steps done.
    pub env_steps: usize,
    /// The periodic evaluations.
    pub history: Vec<EvalPoint>,
}

/// The weight average of a run (`--average-from`) as the sidecar records it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WeightAverage {
    /// The first evaluation averaged.
    pub from_episode: usize,
    /// Evaluations averaged (from `from_episode` to the end of the run).
    pub evaluations: usize,
    /// Its validation mean MG.
    pub val_mg: f64,
    /// Its validation spec-mode count (with `--select-spec`).
    pub val_count: Option<f64>,
    /// Whether the checkpoint's weights are this average.
    pub kept: bool,
}

pub use crate::agent::checkpoint::sidecar_path;

/// Writes the weights (safetensors, with the sidecar in its header) and the sidecar.
pub fn save(path: &Path, weights: &Weights, meta: &CheckpointMeta) -> Result<(), RlError> {
    let map: HashMap<String, Tensor> = weights.named()?.into_iter().collect();
    crate::agent::checkpoint::write(path, &map, meta)
        .map_err(|e| RlError::checkpoint(e.to_string()))
}

/// Reads a SAPO-RL or SAPO-ReEs checkpoint through the shared reader
/// ([`crate::agent::checkpoint::read`]: format, dtype, finiteness) and checks every tensor's
/// shape against the architecture.
pub fn load(path: &Path) -> Result<(Weights, CheckpointMeta), RlError> {
    let cp =
        crate::agent::checkpoint::read(path).map_err(|e| RlError::checkpoint(e.to_string()))?;
    cp.expect_method(&["sapo-rl", "sapo-rees"])
        .map_err(|e| RlError::checkpoint(e.to_string()))?;
    let meta: CheckpointMeta = cp
        .meta_as()
        .map_err(|e| RlError::checkpoint(e.to_string()))?;
    let side = &cp.meta_path;
    if meta.arch.hidden == 0 || meta.arch.hidden > sapo_core::net::qnet::H_MAX {
        return Err(RlError::checkpoint(format!(
            "{}: hidden width {}, expected 1..={}",
            side.display(),
            meta.arch.hidden,
            sapo_core::net::qnet::H_MAX
        )));
    }
    if meta.in_dim != meta.arch.in_dim() {
        return Err(RlError::checkpoint(format!(
            "{}: in_dim {} does not match the architecture ({})",
            side.display(),
            meta.in_dim,
            meta.arch.in_dim()
        )));
    }
    cp.expect_tensors(
        &crate::agent::float::arch_tensors(&meta.arch),
        &crate::agent::float::arch_label(&meta.arch),
    )
    .map_err(|e| RlError::checkpoint(e.to_string()))?;
    let weights = Weights::from_named(meta.arch, &|name| cp.tensors.get(name).cloned())
        .map_err(|e| RlError::checkpoint(format!("{}: {e}", path.display())))?;
    Ok((weights, meta))
}

impl Weights {
    /// `(name, tensor)` of every tensor under the fixed export names.
    pub fn named(&self) -> Result<Vec<(String, Tensor)>, RlError> {
        let layers = self.arch().layers();
        let flat = self.tensors();
        let mut out = Vec::with_capacity(flat.len());
        for (i, (name, _, _)) in layers.iter().enumerate() {
            out.push((format!("{name}.weight"), flat[2 * i].copy()?));
            out.push((format!("{name}.bias"), flat[2 * i + 1].copy()?));
        }
        if let Some(d) = self.tensor("duals.weight") {
            out.push(("duals.weight".into(), d.copy()?));
        }
        Ok(out)
    }
}
