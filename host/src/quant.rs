//! The host side of the quantised export (int8 weights, int16 activations; the scheme is
//! [`sapo_core::qnet`]'s): load a trained agent (safetensors + JSON sidecar) or make a
//! seeded one, calibrate activation scales on states of training pairs, quantise with the
//! core's quantiser ([`sapo_core::quantise`]) into a `SAPQ` weight blob, write the `SAPU`
//! surrogate blob, and measure what quantisation costs.
//!
//! # Checkpoint
//! Tensors `enc1.weight` (`H1 x in_dim`, PyTorch `out x in`), `enc1.bias`, `enc2.weight`
//! (`H2 x H1`), `enc2.bias`, `adv.weight` (`1 x H2`), `adv.bias`; any other tensor (the value
//! head of the dueling net) is ignored: argmax Q = argmax A. The sidecar `FILE.json` gives
//! `n`, `m` and the feature variant, either flat (`{"n", "m", "in_dim", "hidden": [H1, H2],
//! "features": "paper" | "paper+delta" | "paper+duals" | "paper+delta+duals"}`) or as the
//! trainer writes it (`{"arch": {"n", "m", "features": "paper" | "delta" | "duals" |
//! "delta-duals", "hidden"}, "in_dim", "actuators"}`); the `duals` variants also need the
//! tensor `duals.weight` (`[1]`). Shapes are checked against it;
//! any mismatch is an [`crate::InputError`] (exit code 2).
//!
//! # Calibration
//! States are visited the way the controller visits them: episodes of the f32 agent itself
//! (`check_top = 1`, `M` actuators) on evenly spaced training pairings; at each step every
//! unchosen candidate's row is fed to the [`Calibrator`]. The default 200 states (20 pairings
//! x 10 steps, ~2,700 rows) take well under a second.
//!
//! # Seeded networks
//! [`FloatNet::seeded`] makes the real architecture with Kaiming-uniform weights
//! (`U(+-sqrt(6 / fan_in))`, biases `U(+-1 / sqrt(fan_in))`) from a ChaCha8 stream: the stand-in
//! for bring-up and tests before a trained agent exists. Everything here is deterministic, so
//! the committed firmware artefacts regenerate bit for bit.

use crate::problem::{Pair, Surrogate};
use crate::InputError;
use anyhow::Context;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sapo_core::blob::{encode_qnet, encode_surrogate, parse_qnet, surrogate_blob_len};
use sapo_core::episode::{EpisodeWorkspace, StepContext, Stop};
use sapo_core::policy::Policy;
use sapo_core::qnet::{masked_argmax, F32Net, Features};
use sapo_core::qpolicy::{F32NetPolicy, QNetBuffers, QNetPolicy};
use sapo_core::quantise::{
    quantise_rounded, Calibrator, LayerStore, QuantSpec, QuantStore, StoreSizes,
};
use sapo_core::M_MAX;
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

fn bad(msg: String) -> anyhow::Error {
    InputError(msg).into()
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
    pub fn net(&self) -> anyhow::Result<F32Net<'_>> {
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
        .map_err(|e| bad(format!("network: {e}")))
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

    /// Loads a checkpoint (see the module docs for the accepted sidecars).
    pub fn load(path: &Path) -> anyhow::Result<FloatNet> {
        let side = crate::rl::checkpoint::sidecar_path(path);
        let text = std::fs::read_to_string(&side)
            .map_err(|e| bad(format!("cannot read the sidecar {}: {e}", side.display())))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("{}: {e}", side.display())))?;
        let arch = v.get("arch");
        let field = |k: &str| v.get(k).or_else(|| arch.and_then(|a| a.get(k)));
        let num = |k: &str| -> anyhow::Result<usize> {
            field(k)
                .and_then(|x| x.as_u64())
                .map(|x| x as usize)
                .ok_or_else(|| bad(format!("{}: missing integer `{k}`", side.display())))
        };
        let (n, m) = (num("n")?, num("m")?);
        let features = match field("features").and_then(|x| x.as_str()) {
            Some("paper") => Features::Paper,
            Some("delta") | Some("paper+delta") => Features::PaperDelta,
            Some("duals") | Some("paper+duals") => Features::PaperDuals,
            Some("delta-duals") | Some("paper+delta+duals") => Features::PaperDeltaDuals,
            other => {
                return Err(bad(format!(
                    "{}: features {other:?}, expected \"paper\", \"paper+delta\", \"paper+duals\" or \"paper+delta+duals\"",
                    side.display()
                )))
            }
        };
        let actuators = v
            .get("actuators")
            .and_then(|x| x.as_u64())
            .unwrap_or(10)
            .min(m as u64) as u8;
        let tensors = candle_core::safetensors::load(path, &candle_core::Device::Cpu)
            .map_err(|e| bad(format!("{}: {e}", path.display())))?;
        let get = |name: &str,
                   rows: Option<usize>,
                   cols: Option<usize>|
         -> anyhow::Result<(Vec<f32>, Vec<usize>)> {
            let t = tensors
                .get(name)
                .ok_or_else(|| bad(format!("{}: tensor `{name}` is missing", path.display())))?;
            let dims = t.dims().to_vec();
            let ok = match (dims.as_slice(), rows, cols) {
                ([r, c], Some(er), Some(ec)) => *r == er && *c == ec,
                ([r, _], Some(er), None) => *r == er,
                ([_, c], None, Some(ec)) => *c == ec,
                ([_, _], None, None) => true,
                ([r], Some(er), None) => *r == er,
                ([_], None, None) => true,
                _ => false,
            };
            if !ok {
                return Err(bad(format!("{}: tensor `{name}` has shape {dims:?}, expected rows {rows:?} x cols {cols:?}", path.display())));
            }
            let flat = t
                .to_dtype(candle_core::DType::F32)
                .and_then(|t| t.flatten_all())
                .and_then(|t| t.to_vec1::<f32>())
                .with_context(|| format!("{}: reading `{name}`", path.display()))?;
            Ok((flat, dims))
        };
        let in_dim = features.blocks() * n;
        if let Some(d) = v.get("in_dim").and_then(|x| x.as_u64()) {
            if d as usize != in_dim {
                return Err(bad(format!(
                    "{}: in_dim {d} but {} blocks of n = {n}",
                    side.display(),
                    features.blocks()
                )));
            }
        }
        let (w1, d1) = get("enc1.weight", None, Some(in_dim))?;
        let h1 = d1[0];
        let (b1, _) = get("enc1.bias", Some(h1), None)?;
        let (w2, d2) = get("enc2.weight", None, Some(h1))?;
        let h2 = d2[0];
        let (b2, _) = get("enc2.bias", Some(h2), None)?;
        let (w3, _) = get("adv.weight", Some(1), Some(h2))?;
        let (b3, _) = get("adv.bias", Some(1), None)?;
        let duals = if features.duals() {
            get("duals.weight", Some(1), None)?.0[0]
        } else {
            0.0
        };
        if let Some(h) = v.get("hidden").and_then(|x| x.as_array()) {
            let hs: Vec<u64> = h.iter().filter_map(|x| x.as_u64()).collect();
            if hs.len() < 2 || hs[0] as usize != h1 || hs[1] as usize != h2 {
                return Err(bad(format!(
                    "{}: hidden {hs:?} does not match the tensors ({h1}, {h2})",
                    side.display()
                )));
            }
        }
        let net = FloatNet {
            n,
            m,
            features,
            actuators,
            w1,
            b1,
            w2,
            b2,
            w3,
            b3: b3[0],
            duals,
        };
        net.net()?;
        Ok(net)
    }

    /// Writes the network as a checkpoint with the flat sidecar (for tests and hand-offs).
    pub fn save(&self, path: &Path) -> anyhow::Result<()> {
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
        candle_core::safetensors::save(&map, path)?;
        let side = serde_json::json!({
            "n": self.n,
            "m": self.m,
            "in_dim": self.in_dim(),
            "hidden": [h1, h2],
            "features": self.features.name(),
            "actuators": self.actuators,
        });
        std::fs::write(
            crate::rl::checkpoint::sidecar_path(path),
            serde_json::to_string_pretty(&side)? + "\n",
        )?;
        Ok(())
    }
}

/// The plant the episodes run on (f64) and its force bounds.
fn plant(s: &Surrogate) -> anyhow::Result<sapo_core::plant::Plant<'_, f64>> {
    s.plant().map_err(|e| bad(format!("surrogate: {e}")))
}

fn check_fits(net: &FloatNet, s: &Surrogate) -> anyhow::Result<()> {
    if net.n != s.n || net.m != s.m {
        return Err(bad(format!(
            "agent is for n = {}, m = {}; the surrogate has n = {}, m = {}",
            net.n, net.m, s.n, s.m
        )));
    }
    Ok(())
}

/// `count` pairings spread evenly over `pairs` (all of them if fewer).
fn spread(pairs: &[Pair], count: usize) -> Vec<&Pair> {
    if pairs.is_empty() || count == 0 {
        return Vec::new();
    }
    let count = count.min(pairs.len());
    (0..count)
        .map(|i| &pairs[i * pairs.len() / count])
        .collect()
}

/// Calibrates on about `states` states of f32-agent episodes on `pairs`.
pub fn calibrate(
    net: &FloatNet,
    s: &Surrogate,
    pairs: &[Pair],
    states: usize,
) -> anyhow::Result<Calibrator> {
    let f32net = net.net()?;
    let mut cal = Calibrator::new(net.n, net.features);
    for_calibration_rows(net, s, pairs, states, |row| {
        cal.observe(&f32net, row)
            .map_err(|e| anyhow::anyhow!("{e}"))
    })?;
    nonempty(cal)
}

/// The calibrator of `net` over calibration rows already collected ([`calibration_rows`]).
fn calibrator_on(net: &FloatNet, rows: &[f32]) -> anyhow::Result<Calibrator> {
    let f32net = net.net()?;
    let mut cal = Calibrator::new(net.n, net.features);
    for row in rows.chunks(net.in_dim()) {
        cal.observe(&f32net, row)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    nonempty(cal)
}

/// A calibrator that saw no row would quantise with arbitrary scales: refuse it.
fn nonempty(cal: Calibrator) -> anyhow::Result<Calibrator> {
    if cal.rows() == 0 {
        return Err(bad(
            "no calibration states: the instance has no training pairs".into(),
        ));
    }
    Ok(cal)
}

/// The calibration rows themselves (`in_dim` values each, concatenated): every candidate's
/// row at about `states` states of f32-agent episodes on `pairs` (the rows [`calibrate`]
/// observes), for the GPTQ rounding ([`crate::ptq`]).
pub fn calibration_rows(
    net: &FloatNet,
    s: &Surrogate,
    pairs: &[Pair],
    states: usize,
) -> anyhow::Result<Vec<f32>> {
    let mut rows = Vec::new();
    for_calibration_rows(net, s, pairs, states, |row| {
        rows.extend_from_slice(row);
        Ok(())
    })?;
    Ok(rows)
}

/// Calls `f` with every candidate's row at about `states` states of f32-agent episodes on
/// `pairs` (spread over the pairs).
fn for_calibration_rows(
    net: &FloatNet,
    s: &Surrogate,
    pairs: &[Pair],
    states: usize,
    mut f: impl FnMut(&[f32]) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    check_fits(net, s)?;
    let p = plant(s)?;
    let f32net = net.net()?;
    let mut policy = Box::new(
        F32NetPolicy::<f64>::new(f32net, net.n, net.m, net.features)
            .map_err(|e| bad(format!("{e}")))?,
    );
    let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
    let steps = net.actuators.max(1) as usize;
    let mut seen = 0usize;
    for pair in spread(pairs, states.div_ceil(steps)) {
        ws.reset(&p, &pair.psi, true)?;
        for _ in 0..steps {
            if seen >= states {
                break;
            }
            let candidates = !ws.chosen() & ((1u32 << net.m) - 1);
            if candidates == 0 {
                break;
            }
            let ctx = StepContext {
                plant: &p,
                psi: &pair.psi,
                state: Some(ws.state()),
                lp: ws.lp(),
                chosen: ws.chosen(),
                step: ws.count(),
            };
            for e in 0..net.m {
                if candidates & (1 << e) != 0 {
                    let row = policy
                        .row_of(&ctx, e)
                        .map_err(|e| anyhow::anyhow!("calibration row: {e}"))?;
                    f(row)?;
                }
            }
            seen += 1;
            ws.step(&p, &pair.psi, policy.as_mut(), 1)?;
        }
    }
    Ok(())
}

/// Quantises `net` with `cal` into a weight blob for the force bounds of `s` (nearest
/// rounding).
pub fn weight_blob(net: &FloatNet, s: &Surrogate, cal: &Calibrator) -> anyhow::Result<Vec<u8>> {
    weight_blob_rounded(net, net, s, cal)
}

/// [`weight_blob`] with the codes and biases of `rounded` (`net` rounded onto its own int8
/// grid, e.g. by [`crate::ptq::round_net`]); the scales are `net`'s.
pub fn weight_blob_rounded(
    net: &FloatNet,
    rounded: &FloatNet,
    s: &Surrogate,
    cal: &Calibrator,
) -> anyhow::Result<Vec<u8>> {
    check_fits(net, s)?;
    let (h1, h2) = net.hidden();
    let sizes = StoreSizes::new(net.in_dim(), h1, h2);
    let mut bufs: Vec<[Vec<u8>; 5]> = sizes
        .layers
        .iter()
        .map(|l| {
            let mult = if l.shifts > 0 { l.per_channel } else { 0 };
            [
                vec![0; l.weights],
                vec![0; l.per_channel],
                vec![0; l.per_channel],
                vec![0; mult],
                vec![0; l.shifts],
            ]
        })
        .collect();
    let mut stores = bufs.iter_mut().map(|[w, sc, b, mu, sh]| LayerStore {
        weights: w,
        w_scale: sc,
        bias: b,
        mult: mu,
        shift: sh,
    });
    let (Some(a), Some(b), Some(c)) = (stores.next(), stores.next(), stores.next()) else {
        anyhow::bail!("three layer stores expected");
    };
    let lo: Vec<f32> = s.lo.iter().map(|&v| v as f32).collect();
    let hi: Vec<f32> = s.hi.iter().map(|&v| v as f32).collect();
    let spec = QuantSpec {
        n: net.n,
        m: net.m,
        features: net.features,
        lo: &lo,
        hi: &hi,
    };
    let mut wire = quantise_rounded(
        &net.net()?,
        &rounded.net()?,
        cal,
        &spec,
        QuantStore { layers: [a, b, c] },
    )
    .map_err(|e| anyhow::anyhow!("{e}"))?;
    // Bind the weights to the surrogate they are exported for.
    wire.plant = plant_fingerprint(s)?;
    let mut out = vec![0u8; net.in_dim() * h1 + h1 * h2 + 16 * (h1 + h2) + 4096];
    let len = encode_qnet(&wire, &mut out).map_err(|e| anyhow::anyhow!("{e}"))?;
    out.truncate(len);
    // The blob must parse back: the exporter never writes what the controller would reject.
    parse_qnet(&out).map_err(|e| anyhow::anyhow!("exported blob does not parse: {e}"))?;
    Ok(out)
}

/// How the exporter picks the int8 codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Rounding {
    /// Every weight to its nearest code.
    Nearest,
    /// The head folded into layer 2, then GPTQ codes with bias correction (see `sapo::ptq`).
    Gptq,
    /// As `gptq`, with every layer-2 channel split into two int8 channels (1/8 and 7/8 of
    /// it) whose codes sum to the whole on a grid 8 times finer (the default: it keeps the
    /// most of the f32 agent's decisions; see `sapo::ptq::round_net_split`). Layer 2 is
    /// exported `2 H2` wide when that fits the controller's `H_MAX`, else as `gptq`.
    #[default]
    GptqSplit,
}

/// Default calibration states of the exporter (each gives one row per candidate).
pub const CALIBRATION_STATES: usize = 1000;

/// A quantised agent and how it was made.
#[derive(Clone, Debug)]
pub struct Exported {
    /// The `SAPQ` weight blob.
    pub blob: Vec<u8>,
    /// Calibration rows observed.
    pub rows: usize,
    /// Per-layer output errors of nearest and GPTQ rounding (the GPTQ roundings only).
    pub gains: Option<[crate::ptq::LayerGain; 3]>,
    /// Fineness of the layer-2 split ([`crate::ptq::round_net_split`]; 1 = not split, else
    /// layer 2 is exported `2 H2` wide).
    pub layer2_split: usize,
}

/// The exporter's pipeline: calibration on about `states` states of f32-agent episodes on
/// the (training) `pairs`, then the blob with the chosen rounding. With [`Rounding::Gptq`]
/// the network is first rescaled ([`crate::ptq::equalise`], the same function), calibrated,
/// and its codes chosen by [`crate::ptq::round_net`] on the same rows; with
/// [`Rounding::GptqSplit`] layer 2 is also split in two ([`crate::ptq::round_net_split`]).
pub fn export_blob(
    net: &FloatNet,
    s: &Surrogate,
    pairs: &[Pair],
    states: usize,
    rounding: Rounding,
) -> anyhow::Result<Exported> {
    match rounding {
        Rounding::Nearest => {
            let cal = calibrate(net, s, pairs, states)?;
            Ok(Exported {
                blob: weight_blob(net, s, &cal)?,
                rows: cal.rows(),
                gains: None,
                layer2_split: 1,
            })
        }
        Rounding::Gptq | Rounding::GptqSplit => {
            let eq = crate::ptq::equalise(net);
            let rows = calibration_rows(&eq, s, pairs, states)?;
            let fits = 2 * net.hidden().1 <= sapo_core::qnet::H_MAX;
            let k = if rounding == Rounding::GptqSplit && fits {
                crate::ptq::SPLIT
            } else {
                1
            };
            let (split, rounded, gains) = crate::ptq::round_net_split(&eq, &rows, k)?;
            // The split network computes the same function: the same rows calibrate it.
            let cal = calibrator_on(&split, &rows)?;
            Ok(Exported {
                blob: weight_blob_rounded(&split, &rounded, s, &cal)?,
                rows: cal.rows(),
                gains: Some(gains),
                layer2_split: k,
            })
        }
    }
}

/// The plant fingerprint of `s` ([`sapo_core::blob::plant_fingerprint`] of its `SAPU` blob):
/// what a weight blob exported for `s` records, and what an agent's sidecar records of the
/// data set it was trained on (the surrogate fitted from it).
pub fn plant_fingerprint(s: &Surrogate) -> anyhow::Result<u64> {
    sapo_core::blob::plant_fingerprint(&surrogate_blob(s)?)
        .map_err(|e| anyhow::anyhow!("surrogate blob: {e}"))
}

/// The `SAPU` surrogate blob of `s` (U rounded to f32).
pub fn surrogate_blob(s: &Surrogate) -> anyhow::Result<Vec<u8>> {
    let lo: Vec<f32> = s.lo.iter().map(|&v| v as f32).collect();
    let hi: Vec<f32> = s.hi.iter().map(|&v| v as f32).collect();
    let mut out = vec![0u8; surrogate_blob_len(s.n, s.m)];
    encode_surrogate(s.n, s.m, &lo, &hi, &s.u_f32(), &mut out)
        .map_err(|e| anyhow::anyhow!("surrogate blob: {e}"))?;
    Ok(out)
}

/// What quantisation costs on a set of pairs (episodes in f64 with each policy).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct QuantCost {
    /// Pairs evaluated.
    pub pairs: usize,
    /// Actuators per episode.
    pub actuators: u8,
    /// Decision steps compared (along the f32 agent's trajectory).
    pub steps: usize,
    /// Steps where the quantised argmax equals the f32 argmax.
    pub argmax_agree: usize,
    /// LP check of the top K candidates per step (1 = the plain policy).
    pub check_top: u8,
    /// Pairs whose chosen actuators are identical in the same order.
    pub identical_sets: usize,
    /// Pairs whose chosen actuator sets are equal (order aside; the forces depend only on it).
    pub same_sets: usize,
    /// Mean final MG with the f32 agent.
    pub mean_mg_f32: f64,
    /// Mean final MG with the quantised agent (the field keeps its name for the JSON).
    pub mean_mg_int8: f64,
    /// Largest `|MG_quant - MG_f32| / MG_f32` over the pairs.
    pub max_rel_mg_diff: f64,
}

/// Compares the quantised blob with the f32 network on `pairs` (count stop at `actuators`), both
/// with the LP check of their `check_top` best candidates per step (1 = plain policy; the
/// argmax agreement is always that of the plain scores).
pub fn quant_cost(
    net: &FloatNet,
    blob: &[u8],
    s: &Surrogate,
    pairs: &[&Pair],
    actuators: u8,
    check_top: u8,
) -> anyhow::Result<QuantCost> {
    let k = check_top.max(1);
    check_fits(net, s)?;
    let p = plant(s)?;
    let f32net = net.net()?;
    let q = parse_qnet(blob).map_err(|e| bad(format!("weight blob: {e}")))?;
    let mut fp = Box::new(
        F32NetPolicy::<f64>::new(f32net, net.n, net.m, net.features)
            .map_err(|e| bad(format!("{e}")))?,
    );
    let mut qbufs = Box::new(QNetBuffers::<f64>::new());
    let mut qp = QNetPolicy::new(q, &p, &mut qbufs).map_err(|e| bad(format!("{e}")))?;
    let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
    let mut ws_q = Box::new(EpisodeWorkspace::<f64>::new());
    let stop = Stop::Count(actuators);
    let mut c = QuantCost {
        pairs: pairs.len(),
        actuators,
        steps: 0,
        argmax_agree: 0,
        check_top: k,
        identical_sets: 0,
        same_sets: 0,
        mean_mg_f32: 0.0,
        mean_mg_int8: 0.0,
        max_rel_mg_diff: 0.0,
    };
    for pair in pairs {
        // Along the f32 trajectory, compare the two argmaxes at every step.
        ws.reset(&p, &pair.psi, true)?;
        while !stop.done(ws.count(), ws.mg()) {
            let candidates = !ws.chosen() & ((1u32 << net.m) - 1);
            let ctx = StepContext {
                plant: &p,
                psi: &pair.psi,
                state: Some(ws.state()),
                lp: ws.lp(),
                chosen: ws.chosen(),
                step: ws.count(),
            };
            // The f32 policy's scores (the network and, with the duals features, its LP-duals
            // term), as the episode ranks them.
            let mut f64s = [f64::NEG_INFINITY; M_MAX];
            fp.rank(&ctx, &mut f64s)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut fs = [f32::NEG_INFINITY; M_MAX];
            for e in 0..net.m {
                if candidates & (1 << e) != 0 {
                    fs[e] = f64s[e] as f32;
                }
            }
            // The quantised scores exactly as the controller computes them.
            let mut q64 = [f64::NEG_INFINITY; M_MAX];
            qp.rank(&ctx, &mut q64)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            let mut qs = [f32::NEG_INFINITY; M_MAX];
            for e in 0..net.m {
                if candidates & (1 << e) != 0 {
                    qs[e] = q64[e] as f32;
                }
            }
            c.steps += 1;
            if masked_argmax(&fs, candidates) == masked_argmax(&qs, candidates) {
                c.argmax_agree += 1;
            }
            ws.step(&p, &pair.psi, fp.as_mut(), k)?;
        }
        let mg_f = ws.mg();
        let set_f: Vec<u8> = ws.lp().set().to_vec();
        let out_q = sapo_core::episode::run_episode(&p, &pair.psi, stop, &mut qp, k, &mut ws_q)?;
        if out_q.set.as_slice() == set_f.as_slice() {
            c.identical_sets += 1;
        }
        let bits = |s: &[u8]| s.iter().fold(0u32, |b, &e| b | (1 << e));
        if bits(out_q.set.as_slice()) == bits(&set_f) {
            c.same_sets += 1;
        }
        c.mean_mg_f32 += mg_f;
        c.mean_mg_int8 += out_q.mg;
        if mg_f > 0.0 {
            c.max_rel_mg_diff = c.max_rel_mg_diff.max((out_q.mg - mg_f).abs() / mg_f);
        }
    }
    if !pairs.is_empty() {
        c.mean_mg_f32 /= pairs.len() as f64;
        c.mean_mg_int8 /= pairs.len() as f64;
    }
    Ok(c)
}
