//! The trained agent's float network: the f32 weights of the controller's architecture
//! (`enc1`, `enc2`, the advantage head and, with the duals features, the LP-duals weight), as
//! every SAPO checkpoint holds them, or seeded for bring-up and tests.
//!
//! # Checkpoint
//! Tensors `enc1.weight` (`H1 x in_dim`, PyTorch `out x in`), `enc1.bias`, `enc2.weight`
//! (`H2 x H1`), `enc2.bias`, `adv.weight` (`1 x H2`), `adv.bias` (`[1]`), and `duals.weight`
//! (`[1]`) for the `duals` variants; any other tensor (the value head of the dueling net) is
//! ignored: argmax Q = argmax A. The metadata is the trainer's ([`crate::rl::CheckpointMeta`],
//! method `sapo-rl` or `sapo-rees`, one hidden width `arch.hidden` for every layer) or the
//! flat layout [`FloatNet::save`] writes (`{"n", "m", "in_dim", "hidden": [H1, H2],
//! "features": "paper" | "paper+delta" | "paper+duals" | "paper+delta+duals", "actuators"}`).
//! Reading goes through [`super::checkpoint::read`] (format, dtype and finiteness checks) and
//! every tensor's exact shape is checked; any failure is a
//! [`super::checkpoint::CheckpointError`] (exit code 2).
//!
//! # Seeded networks
//! [`FloatNet::seeded`] makes the real architecture with Kaiming-uniform weights
//! (`U(+-sqrt(6 / fan_in))`, biases `U(+-1 / sqrt(fan_in))`) from a ChaCha8 stream: the stand-in
//! for bring-up and tests before a trained agent exists. Everything here is deterministic, so
//! the committed firmware artefacts regenerate bit for bit.

use super::checkpoint::{self, Checkpoint, CheckpointError};
use super::ExportError;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sapo_core::net::qnet::{F32Net, Features, H_MAX};
use std::collections::HashMap;
use std::path::Path;

/// An f32 network of the controller's architecture, owned.
#[derive(Clone, Debug, PartialEq)]
pub struct FloatNet {
    /// Gap components per block.
    pub n: usize,
    /// Candidate actuators.
    pub m: usize,
    /// Feature variant.
    pub features: Features,
    /// Episode length the agent was trained for (from the sidecar; default 10).
    pub actuators: u8,
    /// `H1 x in_dim`, row-major.
    pub w1: Vec<f32>,
    /// `H1`.
    pub b1: Vec<f32>,
    /// `H2 x H1`.
    pub w2: Vec<f32>,
    /// `H2`.
    pub b2: Vec<f32>,
    /// `H2` (the advantage head).
    pub w3: Vec<f32>,
    /// The head's bias.
    pub b3: f32,
    /// Weight of the LP-duals term of the advantage (`duals.weight`; 0 unless the features
    /// have it).
    pub duals: f32,
}

impl FloatNet {
    /// Row length.
    pub fn in_dim(&self) -> usize {
        self.features.blocks() * self.n
    }

    /// Hidden widths.
    pub fn hidden(&self) -> (usize, usize) {
        (self.b1.len(), self.b2.len())
    }

    /// The core's borrowed view.
    pub fn net(&self) -> Result<F32Net<'_>, ExportError> {
        F32Net::new(
            self.in_dim(),
            &self.w1,
            &self.b1,
            &self.w2,
            &self.b2,
            &self.w3,
            self.b3,
        )
        .and_then(|n| n.with_duals_weight(self.duals))
        .map_err(ExportError::Net)
    }

    /// A seeded network (see the module docs).
    pub fn seeded(
        n: usize,
        m: usize,
        features: Features,
        hidden: (usize, usize),
        seed: u64,
    ) -> FloatNet {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut layer = |o: usize, i: usize| -> (Vec<f32>, Vec<f32>) {
            let bw = (6.0 / i as f32).sqrt();
            let bb = 1.0 / (i as f32).sqrt();
            let w = (0..o * i).map(|_| rng.gen_range(-bw..bw)).collect();
            let b = (0..o).map(|_| rng.gen_range(-bb..bb)).collect();
            (w, b)
        };
        let in_dim = features.blocks() * n;
        let (w1, b1) = layer(hidden.0, in_dim);
        let (w2, b2) = layer(hidden.1, hidden.0);
        let (w3, b3) = layer(1, hidden.1);
        FloatNet {
            n,
            m,
            features,
            actuators: 10,
            w1,
            b1,
            w2,
            b2,
            w3,
            b3: b3[0],
            // A seeded duals network leans on the LP's ranking as a trained one does.
            duals: if features.duals() { 1.0 } else { 0.0 },
        }
    }

    /// Loads a checkpoint of a SAPO agent (see the module docs for the accepted metadata).
    pub fn load(path: &Path) -> Result<FloatNet, CheckpointError> {
        FloatNet::from_checkpoint(&checkpoint::read(path)?)
    }

    /// The float net of a checkpoint already read.
    pub fn from_checkpoint(cp: &Checkpoint) -> Result<FloatNet, CheckpointError> {
        cp.expect_method(&["sapo-rl", "sapo-rees", "flat"])?;
        let (n, m, features, (h1, h2), actuators, expected, arch) = if cp.method() == "flat" {
            let f: FlatMeta = cp.meta_as()?;
            let features = match f.features.as_str() {
                "paper" => Features::Paper,
                "paper+delta" => Features::PaperDelta,
                "paper+duals" => Features::PaperDuals,
                "paper+delta+duals" => Features::PaperDeltaDuals,
                other => {
                    return Err(cp.bad_meta(format!(
                        "features {other:?}, expected \"paper\", \"paper+delta\", \"paper+duals\" or \"paper+delta+duals\""
                    )))
                }
            };
            if let Some(d) = f.in_dim {
                if d != features.blocks() * f.n {
                    return Err(cp.bad_meta(format!(
                        "in_dim {d} but {} blocks of n = {}",
                        features.blocks(),
                        f.n
                    )));
                }
            }
            let h = (f.hidden[0], f.hidden[1]);
            let expected = flat_tensors(f.n, features, h);
            let arch = format!("features {:?}, hidden {:?}", f.features, f.hidden);
            (
                f.n,
                f.m,
                features,
                h,
                f.actuators.unwrap_or(10),
                expected,
                arch,
            )
        } else {
            let meta: crate::rl::CheckpointMeta = cp.meta_as()?;
            let a = meta.arch;
            check_hidden(cp, a.hidden)?;
            a.check().map_err(|e| cp.bad_meta(e.to_string()))?;
            if meta.in_dim != a.in_dim() {
                return Err(cp.bad_meta(format!(
                    "in_dim {} does not match the architecture ({})",
                    meta.in_dim,
                    a.in_dim()
                )));
            }
            (
                a.n,
                a.m,
                a.features.core(),
                (a.hidden, a.hidden),
                meta.actuators,
                arch_tensors(&a),
                arch_label(&a),
            )
        };
        if n == 0 || n > sapo_core::N_MAX || m == 0 || m > sapo_core::M_MAX {
            return Err(cp.bad_meta(format!(
                "n = {n}, m = {m} is outside the core's capacities (n <= {}, m <= {})",
                sapo_core::N_MAX,
                sapo_core::M_MAX
            )));
        }
        check_hidden(cp, h1)?;
        check_hidden(cp, h2)?;
        cp.expect_tensors(&expected, &arch)?;
        let in_dim = features.blocks() * n;
        let duals = if features.duals() {
            cp.values("duals.weight", &[1])?[0]
        } else {
            0.0
        };
        let net = FloatNet {
            n,
            m,
            features,
            actuators: actuators.clamp(1, m) as u8,
            w1: cp.values("enc1.weight", &[h1, in_dim])?,
            b1: cp.values("enc1.bias", &[h1])?,
            w2: cp.values("enc2.weight", &[h2, h1])?,
            b2: cp.values("enc2.bias", &[h2])?,
            w3: cp.values("adv.weight", &[1, h2])?,
            b3: cp.values("adv.bias", &[1])?[0],
            duals,
        };
        net.net().map_err(|e| cp.bad_meta(format!("{e:#}")))?;
        Ok(net)
    }

    /// The largest magnitude of any weight, bias or the duals weight, with the tensor holding
    /// it.
    pub fn max_magnitude(&self) -> (&'static str, f32) {
        let max = |v: &[f32]| v.iter().fold(0f32, |a, x| a.max(x.abs()));
        [
            ("enc1.weight", max(&self.w1)),
            ("enc1.bias", max(&self.b1)),
            ("enc2.weight", max(&self.w2)),
            ("enc2.bias", max(&self.b2)),
            ("adv.weight", max(&self.w3)),
            ("adv.bias", self.b3.abs()),
            ("duals.weight", self.duals.abs()),
        ]
        .into_iter()
        .fold(("enc1.weight", 0.0), |a, b| if b.1 > a.1 { b } else { a })
    }

    /// Writes the network as a checkpoint with the flat metadata (for tests and hand-offs).
    pub fn save(&self, path: &Path) -> Result<(), ExportError> {
        use candle_core::{Device, Tensor};
        let (h1, h2) = self.hidden();
        let dev = Device::Cpu;
        let mut map = HashMap::new();
        map.insert(
            "enc1.weight".to_string(),
            Tensor::from_vec(self.w1.clone(), (h1, self.in_dim()), &dev)?,
        );
        map.insert(
            "enc1.bias".to_string(),
            Tensor::from_vec(self.b1.clone(), h1, &dev)?,
        );
        map.insert(
            "enc2.weight".to_string(),
            Tensor::from_vec(self.w2.clone(), (h2, h1), &dev)?,
        );
        map.insert(
            "enc2.bias".to_string(),
            Tensor::from_vec(self.b2.clone(), h2, &dev)?,
        );
        map.insert(
            "adv.weight".to_string(),
            Tensor::from_vec(self.w3.clone(), (1, h2), &dev)?,
        );
        map.insert(
            "adv.bias".to_string(),
            Tensor::from_vec(vec![self.b3], 1, &dev)?,
        );
        if self.features.duals() {
            map.insert(
                "duals.weight".to_string(),
                Tensor::from_vec(vec![self.duals], 1, &dev)?,
            );
        }
        let meta = FlatMeta {
            format: Some(checkpoint::FORMAT.to_string()),
            n: self.n,
            m: self.m,
            in_dim: Some(self.in_dim()),
            hidden: [h1, h2],
            features: self.features.name().to_string(),
            actuators: Some(self.actuators as usize),
        };
        checkpoint::write(path, &map, &meta)?;
        Ok(())
    }
}

/// The flat metadata of a bare network.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
struct FlatMeta {
    /// [`checkpoint::FORMAT`] (absent in the first flat sidecars).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    format: Option<String>,
    n: usize,
    m: usize,
    #[serde(default)]
    in_dim: Option<usize>,
    hidden: [usize; 2],
    features: String,
    #[serde(default)]
    actuators: Option<usize>,
}

/// A hidden width the controller can run: 1..=`H_MAX`.
fn check_hidden(cp: &Checkpoint, h: usize) -> Result<(), CheckpointError> {
    if h == 0 || h > H_MAX {
        return Err(cp.bad_meta(format!("hidden width {h}, expected 1..={H_MAX}")));
    }
    Ok(())
}

/// `(name, shape)` of every tensor of a bare network's checkpoint.
fn flat_tensors(
    n: usize,
    features: Features,
    (h1, h2): (usize, usize),
) -> Vec<(String, Vec<usize>)> {
    let mut v = vec![
        ("enc1.weight".to_string(), vec![h1, features.blocks() * n]),
        ("enc1.bias".to_string(), vec![h1]),
        ("enc2.weight".to_string(), vec![h2, h1]),
        ("enc2.bias".to_string(), vec![h2]),
        ("adv.weight".to_string(), vec![1, h2]),
        ("adv.bias".to_string(), vec![1]),
    ];
    if features.duals() {
        v.push(("duals.weight".to_string(), vec![1]));
    }
    v
}

/// `(name, shape)` of every tensor a trained agent of architecture `a` has: each layer's
/// weight and bias (the value stream's too for the dueling net, which the export does not
/// use but a checkpoint of that architecture must carry) and the duals weight with the duals
/// features.
pub fn arch_tensors(a: &crate::rl::Arch) -> Vec<(String, Vec<usize>)> {
    let mut v = Vec::new();
    for (name, rows, cols) in a.layers() {
        v.push((format!("{name}.weight"), vec![rows, cols]));
        v.push((format!("{name}.bias"), vec![rows]));
    }
    if a.features.duals() {
        v.push(("duals.weight".to_string(), vec![1]));
    }
    v
}

/// The architecture as the sidecar says it, for messages.
pub fn arch_label(a: &crate::rl::Arch) -> String {
    format!(
        "{:?} net, features `{}`, hidden {}",
        a.kind,
        a.features.name(),
        a.hidden
    )
}
