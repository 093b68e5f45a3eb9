//! The host side of the quantised export (int8 weights, int16 activations; the scheme is
//! [`sapo_core::net::qnet`]'s): from a [`FloatNet`], calibrate activation scales on states of training pairs, quantise with the
//! core's quantiser ([`sapo_core::model::quantise`]) into a `SAPQ` weight blob, write the `SAPU`
//! surrogate blob, and measure what quantisation costs.
//!
//! # Calibration
//! States are visited the way the controller visits them: episodes of the f32 agent itself
//! (`check_top = 1`, `M` actuators) on evenly spaced training pairings; at each step every
//! unchosen candidate's row is fed to the [`Calibrator`]. The default 200 states (20 pairings
//! x 10 steps, ~2,700 rows) take well under a second.

use super::ptq::PtqError;
use super::{CheckpointError, FloatNet};
use crate::problem::{Pair, Surrogate};
use sapo_core::model::blob::{
    encode_qnet, encode_surrogate, parse_qnet, surrogate_blob_len, BlobError,
};
use sapo_core::model::quantise::{
    quantise_rounded, Calibrator, LayerStore, QuantError, QuantSpec, QuantStore, StoreSizes,
};
use sapo_core::net::qnet::{masked_argmax, QNetError};
use sapo_core::net::qpolicy::{F32NetPolicy, QNetBuffers, QNetPolicy};
use sapo_core::plan::episode::{EpisodeError, EpisodeWorkspace, StepContext, Stop};
use sapo_core::plan::policy::{Policy, PolicyError};
use sapo_core::plant::PlantError;
use sapo_core::M_MAX;

/// Why an agent could not be loaded, quantised or exported, or its export not measured.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// The network is for another plant size than the surrogate (bad input).
    #[error("agent is for n = {net_n}, m = {net_m}; the surrogate has n = {n}, m = {m}")]
    OtherPlant {
        /// The network's gap components.
        net_n: usize,
        /// The network's actuators.
        net_m: usize,
        /// The surrogate's gap components.
        n: usize,
        /// The surrogate's actuators.
        m: usize,
    },
    /// The core refuses the network's weights (bad input).
    #[error("network: {0}")]
    Net(QNetError),
    /// The core refuses a policy over the network or the blob (bad input).
    #[error("{0}")]
    Policy(PolicyError),
    /// The core refuses the surrogate as a plant (bad input).
    #[error("surrogate: {0}")]
    Surrogate(PlantError),
    /// A weight or bias beyond [`EXPORT_MAGNITUDE_LIMIT`] (bad input).
    #[error(
        "tensor `{tensor}` holds {value:e}, beyond the exportable magnitude {EXPORT_MAGNITUDE_LIMIT:e} (the int8 scales and int32 biases would overflow; trained weights are of order 1)"
    )]
    Magnitude {
        /// The tensor.
        tensor: &'static str,
        /// Its largest magnitude.
        value: f32,
    },
    /// No training pairs to calibrate on (bad input).
    #[error("no calibration states: the instance has no training pairs")]
    NoCalibration,
    /// A weight blob given to be measured that does not parse (bad input).
    #[error("weight blob: {0}")]
    WeightBlob(BlobError),
    /// A checkpoint that cannot be read or written (bad input).
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// The calibrator refused a row (a failure of the run).
    #[error("{0}")]
    Calibration(QuantError),
    /// A calibration row could not be built (a failure of the run).
    #[error("calibration row: {0}")]
    Row(PolicyError),
    /// A policy failed to rank its candidates (a failure of the run).
    #[error("{0}")]
    Rank(PolicyError),
    /// An episode of the calibration or of the measurement failed (a failure of the run).
    #[error(transparent)]
    Episode(#[from] EpisodeError),
    /// The quantiser failed (a failure of the run).
    #[error("{0}")]
    Quantise(QuantError),
    /// The weight blob could not be encoded (a failure of the run).
    #[error("{0}")]
    Encode(BlobError),
    /// The exported weight blob does not parse back (a failure of the run: the exporter never
    /// writes what the controller would reject).
    #[error("exported blob does not parse: {0}")]
    Unparseable(BlobError),
    /// The surrogate blob could not be encoded (a failure of the run).
    #[error("surrogate blob: {0}")]
    SurrogateBlob(BlobError),
    /// The post-training quantisation failed (a failure of the run).
    #[error(transparent)]
    Ptq(#[from] PtqError),
    /// A tensor of a checkpoint being written could not be made (a failure of the run).
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
}

impl ExportError {
    /// Whether the error is bad user input (exit code 2) rather than a failure of the run.
    pub fn is_input(&self) -> bool {
        matches!(
            self,
            ExportError::OtherPlant { .. }
                | ExportError::Magnitude { .. }
                | ExportError::Net(_)
                | ExportError::Policy(_)
                | ExportError::Surrogate(_)
                | ExportError::NoCalibration
                | ExportError::WeightBlob(_)
                | ExportError::Checkpoint(_)
        )
    }
}

/// The largest weight or bias magnitude [`export_blob`] quantises: four orders above a trained
/// agent's (at most 1.09 in the committed agents), far below where the f32 scale of the int8
/// codes (`max |w| / 127`) times the activation scales, and the int32 biases in those units,
/// overflow.
pub const EXPORT_MAGNITUDE_LIMIT: f32 = 1e4;

/// The plant the episodes run on (f64) and its force bounds.
fn plant(s: &Surrogate) -> Result<sapo_core::plant::Plant<'_, f64>, ExportError> {
    s.plant().map_err(ExportError::Surrogate)
}

fn check_fits(net: &FloatNet, s: &Surrogate) -> Result<(), ExportError> {
    if net.n != s.n || net.m != s.m {
        return Err(ExportError::OtherPlant {
            net_n: net.n,
            net_m: net.m,
            n: s.n,
            m: s.m,
        });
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
) -> Result<Calibrator, ExportError> {
    let f32net = net.net()?;
    let mut cal = Calibrator::new(net.n, net.features);
    for_calibration_rows(net, s, pairs, states, |row| {
        cal.observe(&f32net, row).map_err(ExportError::Calibration)
    })?;
    nonempty(cal)
}

/// The calibrator of `net` over calibration rows already collected ([`calibration_rows`]).
fn calibrator_on(net: &FloatNet, rows: &[f32]) -> Result<Calibrator, ExportError> {
    let f32net = net.net()?;
    let mut cal = Calibrator::new(net.n, net.features);
    for row in rows.chunks(net.in_dim()) {
        cal.observe(&f32net, row)
            .map_err(ExportError::Calibration)?;
    }
    nonempty(cal)
}

/// A calibrator that saw no row would quantise with arbitrary scales: refuse it.
fn nonempty(cal: Calibrator) -> Result<Calibrator, ExportError> {
    if cal.rows() == 0 {
        return Err(ExportError::NoCalibration);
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
) -> Result<Vec<f32>, ExportError> {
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
    mut f: impl FnMut(&[f32]) -> Result<(), ExportError>,
) -> Result<(), ExportError> {
    check_fits(net, s)?;
    let p = plant(s)?;
    let f32net = net.net()?;
    let mut policy = Box::new(
        F32NetPolicy::<f64>::new(f32net, net.n, net.m, net.features)
            .map_err(ExportError::Policy)?,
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
                    let row = policy.row_of(&ctx, e).map_err(ExportError::Row)?;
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
pub fn weight_blob(
    net: &FloatNet,
    s: &Surrogate,
    cal: &Calibrator,
) -> Result<Vec<u8>, ExportError> {
    weight_blob_rounded(net, net, s, cal)
}

/// [`weight_blob`] with the codes and biases of `rounded` (`net` rounded onto its own int8
/// grid, e.g. by [`super::ptq::round_net`]); the scales are `net`'s.
pub fn weight_blob_rounded(
    net: &FloatNet,
    rounded: &FloatNet,
    s: &Surrogate,
    cal: &Calibrator,
) -> Result<Vec<u8>, ExportError> {
    check_fits(net, s)?;
    let (h1, h2) = net.hidden();
    let sizes = StoreSizes::new(net.in_dim(), h1, h2);
    let mut bufs: [[Vec<u8>; 5]; 3] = sizes.layers.map(|l| {
        let mult = if l.shifts > 0 { l.per_channel } else { 0 };
        [
            vec![0; l.weights],
            vec![0; l.per_channel],
            vec![0; l.per_channel],
            vec![0; mult],
            vec![0; l.shifts],
        ]
    });
    let layers = bufs.each_mut().map(|[w, sc, b, mu, sh]| LayerStore {
        weights: w,
        w_scale: sc,
        bias: b,
        mult: mu,
        shift: sh,
    });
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
        QuantStore { layers },
    )
    .map_err(ExportError::Quantise)?;
    // Bind the weights to the surrogate they are exported for.
    wire.plant = plant_fingerprint(s)?;
    let mut out = vec![0u8; net.in_dim() * h1 + h1 * h2 + 16 * (h1 + h2) + 4096];
    let len = encode_qnet(&wire, &mut out).map_err(ExportError::Encode)?;
    out.truncate(len);
    // The blob must parse back: the exporter never writes what the controller would reject.
    parse_qnet(&out).map_err(ExportError::Unparseable)?;
    Ok(out)
}

/// How the exporter picks the int8 codes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Rounding {
    /// Every weight to its nearest code.
    Nearest,
    /// The head folded into layer 2, then GPTQ codes with bias correction (see `sapo::agent::ptq`).
    Gptq,
    /// As `gptq`, with every layer-2 channel split into two int8 channels (1/8 and 7/8 of
    /// it) whose codes sum to the whole on a grid 8 times finer (the default: it keeps the
    /// most of the f32 agent's decisions; see `sapo::agent::ptq::round_net_split`). Layer 2 is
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
    pub gains: Option<[super::ptq::LayerGain; 3]>,
    /// Fineness of the layer-2 split ([`super::ptq::round_net_split`]; 1 = not split, else
    /// layer 2 is exported `2 H2` wide).
    pub layer2_split: usize,
}

/// The exporter's pipeline: calibration on about `states` states of f32-agent episodes on
/// the (training) `pairs`, then the blob with the chosen rounding. With [`Rounding::Gptq`]
/// the network is first rescaled ([`super::ptq::equalise`], the same function), calibrated,
/// and its codes chosen by [`super::ptq::round_net`] on the same rows; with
/// [`Rounding::GptqSplit`] layer 2 is also split in two ([`super::ptq::round_net_split`]).
pub fn export_blob(
    net: &FloatNet,
    s: &Surrogate,
    pairs: &[Pair],
    states: usize,
    rounding: Rounding,
) -> Result<Exported, ExportError> {
    let (tensor, value) = net.max_magnitude();
    if value > EXPORT_MAGNITUDE_LIMIT {
        return Err(ExportError::Magnitude { tensor, value });
    }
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
            let eq = super::ptq::equalise(net);
            let rows = calibration_rows(&eq, s, pairs, states)?;
            let fits = 2 * net.hidden().1 <= sapo_core::net::qnet::H_MAX;
            let k = if rounding == Rounding::GptqSplit && fits {
                super::ptq::SPLIT
            } else {
                1
            };
            let (split, rounded, gains) = super::ptq::round_net_split(&eq, &rows, k)?;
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

/// The plant fingerprint of `s` ([`sapo_core::model::blob::plant_fingerprint`] of its `SAPU` blob):
/// what a weight blob exported for `s` records, and what an agent's sidecar records of the
/// data set it was trained on (the surrogate fitted from it).
pub fn plant_fingerprint(s: &Surrogate) -> Result<u64, ExportError> {
    sapo_core::model::blob::plant_fingerprint(&surrogate_blob(s)?)
        .map_err(ExportError::SurrogateBlob)
}

/// The `SAPU` surrogate blob of `s` (U rounded to f32).
pub fn surrogate_blob(s: &Surrogate) -> Result<Vec<u8>, ExportError> {
    let lo: Vec<f32> = s.lo.iter().map(|&v| v as f32).collect();
    let hi: Vec<f32> = s.hi.iter().map(|&v| v as f32).collect();
    let mut out = vec![0u8; surrogate_blob_len(s.n, s.m)];
    encode_surrogate(s.n, s.m, &lo, &hi, &s.u_f32(), &mut out)
        .map_err(ExportError::SurrogateBlob)?;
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
) -> Result<QuantCost, ExportError> {
    let k = check_top.max(1);
    check_fits(net, s)?;
    let p = plant(s)?;
    let f32net = net.net()?;
    let q = parse_qnet(blob).map_err(ExportError::WeightBlob)?;
    let mut fp = Box::new(
        F32NetPolicy::<f64>::new(f32net, net.n, net.m, net.features)
            .map_err(ExportError::Policy)?,
    );
    let mut qbufs = Box::new(QNetBuffers::<f64>::new());
    let mut qp = QNetPolicy::new(q, &p, &mut qbufs).map_err(ExportError::Policy)?;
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
            fp.rank(&ctx, &mut f64s).map_err(ExportError::Rank)?;
            let mut fs = [f32::NEG_INFINITY; M_MAX];
            for e in 0..net.m {
                if candidates & (1 << e) != 0 {
                    fs[e] = f64s[e] as f32;
                }
            }
            // The quantised scores exactly as the controller computes them.
            let mut q64 = [f64::NEG_INFINITY; M_MAX];
            qp.rank(&ctx, &mut q64).map_err(ExportError::Rank)?;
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
        let out_q =
            sapo_core::plan::episode::run_episode(&p, &pair.psi, stop, &mut qp, k, &mut ws_q)?;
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
