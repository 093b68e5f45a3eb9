//! # sim
//!
//! The firmware's controller ([`sapo_core::controller::Controller`], the very code the
//! Cortex-M4 image runs, in f32) against the linear plant on the desktop, with the faults a
//! shop floor has:
//!
//! - **measurement noise**: the controller sees `psi + N(0, noise^2)`, the plant responds to the
//!   true `psi`;
//! - **a dead actuator** (commands accepted, no force delivered) or **a stuck one** (delivers a
//!   fixed force whatever it is told);
//! - **a lossy link**: every `k`-th request frame has one byte flipped on the way; the host
//!   resends after a `BadFrame` reply, as a real planner would.
//!
//! Each test pair is planned through request/reply frames ([`sapo_core::wire::frame`]), the forces
//! the bank actually delivered are applied to the true plant (f64), and the result is compared
//! with the controller's own prediction and with the host's f32 policy of the same network
//! ([`sapo_core::net::qpolicy::F32NetPolicy`], f64 episode).
//!
//! **Note:** deterministic for a seed (one ChaCha8 stream for noise, then one for the link).
//! The controller's clock is the host's ([`HostClock`]): without a deadline it only times, with
//! one (`--deadline-ms`) a search it cuts depends on the machine's speed, as on a controller.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use sapo::agent::FloatNet;
use sapo::eval::HostClock;
use sapo::link::Transport;
use sapo::problem::{Metrics, Pair, Surrogate};
use sapo_core::controller::{ActuatorBank, ActuatorFault, Controller, ControllerMemory, Link};
use sapo_core::model::blob::{parse_qnet, parse_surrogate};
use sapo_core::net::qpolicy::F32NetPolicy;
use sapo_core::plan::episode::Stop;
use sapo_core::plan::planner::{plan, PlannerConfig, PlannerWorkspace};
use sapo_core::wire::frame::{decode_msg, encode_msg, max_frame_len, Feed, FrameAccumulator};
use sapo_core::wire::msg::{
    Endpoint, MeasureEndpoint, MeasureRequest, PlanEndpoint, PlanRequest, Reply, Request, Search,
    Status, StopRule, REPLY_MAX_SIZE, REQUEST_MAX_SIZE,
};
use sapo_core::M_MAX;

/// What can go wrong in a simulation run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// A model blob or the configuration is unusable.
    #[error("sim: {0}")]
    Setup(String),
    /// The link or the frames misbehaved beyond the configured faults.
    #[error("sim: link: {0}")]
    Link(String),
}

impl From<sapo::link::LinkError> for SimError {
    fn from(e: sapo::link::LinkError) -> Self {
        SimError::Link(e.to_string())
    }
}

/// An actuator fault.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fault {
    /// Actuator `j` delivers no force.
    Dead(usize),
    /// Actuator `j` delivers `f` lbf whatever it is commanded.
    Stuck(usize, f32),
}

/// The simulation settings.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    /// Standard deviation of the measurement noise on every gap component (length units).
    pub noise_std: f64,
    /// An actuator fault, if any.
    pub fault: Option<Fault>,
    /// Flip one byte of every `k`-th request frame (0 = never).
    pub corrupt_every: usize,
    /// The stop rule of every request.
    pub stop: StopRule,
    /// The planner's setting of every request (and of the host's f32 policy beside it).
    pub search: PlannerConfig,
    /// Seed of the noise and the link.
    pub seed: u64,
    /// Close the loop: after the forces are applied, send the measured gap (with its own
    /// noise) to the controller, which flags actuators that did not act and re-plans.
    pub closed_loop: bool,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            noise_std: 0.0,
            fault: None,
            corrupt_every: 0,
            stop: StopRule::Count(10),
            search: PlannerConfig::plain(true),
            seed: 1,
            closed_loop: false,
        }
    }
}

/// The request for one gap under `cfg`'s stop rule and search.
fn plan_request(id: u32, cfg: &SimConfig, psi: &[f32]) -> Result<PlanRequest, SimError> {
    let search = Search::try_from(cfg.search).map_err(|e| SimError::Setup(e.to_string()))?;
    PlanRequest::new(id, cfg.stop, 0, psi)
        .map(|r| r.with_search(search))
        .ok_or_else(|| SimError::Setup("gap longer than N_MAX".into()))
}

/// The actuator bank wired to the simulated plant.
#[derive(Debug)]
pub struct PlantBank {
    /// Commanded forces.
    pub commanded: [f32; M_MAX],
    /// Delivered forces (after the fault).
    pub delivered: [f32; M_MAX],
    /// `zero_all` calls.
    pub zeroed: usize,
    fault: Option<Fault>,
}

impl PlantBank {
    /// A bank with an optional fault.
    pub fn new(fault: Option<Fault>) -> Self {
        let mut b = PlantBank {
            commanded: [0.0; M_MAX],
            delivered: [0.0; M_MAX],
            zeroed: 0,
            fault,
        };
        b.zero_all();
        b.zeroed = 0;
        b
    }

    fn deliver(&mut self, j: usize) {
        self.delivered[j] = match self.fault {
            Some(Fault::Dead(d)) if d == j => 0.0,
            Some(Fault::Stuck(s, f)) if s == j => f,
            _ => self.commanded[j],
        };
    }
}

impl ActuatorBank for PlantBank {
    fn command(&mut self, j: usize, force: f32) -> Result<(), ActuatorFault> {
        if j >= M_MAX {
            return Err(ActuatorFault { actuator: j as u8 });
        }
        self.commanded[j] = force;
        self.deliver(j);
        Ok(())
    }
    fn zero_all(&mut self) {
        self.commanded = [0.0; M_MAX];
        for j in 0..M_MAX {
            self.deliver(j);
        }
        self.zeroed += 1;
    }
}

/// A link over in-memory buffers that corrupts every `k`-th frame sent to the controller.
#[derive(Debug, Default)]
pub struct LossyLink {
    to_controller: Vec<u8>,
    pos: usize,
    from_controller: Vec<u8>,
    frames_sent: usize,
    corrupt_every: usize,
    /// Frames corrupted so far.
    pub corrupted: usize,
    rng_state: u64,
}

impl LossyLink {
    /// A link corrupting every `k`-th frame (0 = never).
    pub fn new(corrupt_every: usize, seed: u64) -> Self {
        LossyLink {
            corrupt_every,
            rng_state: seed | 1,
            ..Default::default()
        }
    }

    /// The host sends a frame.
    pub fn send(&mut self, frame: &[u8]) {
        self.frames_sent += 1;
        let start = self.to_controller.len();
        self.to_controller.extend_from_slice(frame);
        if self.corrupt_every > 0
            && self.frames_sent.is_multiple_of(self.corrupt_every)
            && frame.len() > 2
        {
            // xorshift: which byte (not the delimiter) and which bit.
            self.rng_state ^= self.rng_state << 13;
            self.rng_state ^= self.rng_state >> 7;
            self.rng_state ^= self.rng_state << 17;
            let i = start + (self.rng_state as usize) % (frame.len() - 1);
            let bit = 1u8 << ((self.rng_state >> 32) % 8);
            // A flip that would create or destroy a delimiter is still a corruption: keep it.
            self.to_controller[i] ^= bit;
            self.corrupted += 1;
        }
    }

    /// The host reads the controller's reply bytes.
    pub fn take_replies(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.from_controller)
    }
}

impl Link for LossyLink {
    fn read(&mut self, buf: &mut [u8]) -> usize {
        let n = buf.len().min(self.to_controller.len() - self.pos);
        buf[..n].copy_from_slice(&self.to_controller[self.pos..self.pos + n]);
        self.pos += n;
        n
    }
    fn write(&mut self, bytes: &[u8]) -> Result<(), sapo_core::controller::LinkError> {
        self.from_controller.extend_from_slice(bytes);
        Ok(())
    }
}

/// One row of the result table.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PairResult {
    /// The pair.
    pub name: String,
    /// The final reply status.
    pub status: String,
    /// Request frames sent (1 + resends after `BadFrame`).
    pub attempts: usize,
    /// Max gap before any force.
    pub mg0: f64,
    /// The controller's predicted MG (from the measured gap and its commanded forces).
    pub mg_predicted: f64,
    /// The true plant's MG under the delivered forces.
    pub mg_achieved: f64,
    /// MG of the host f32 policy on the true gap (f64 episode), if a network is given.
    pub mg_f32: Option<f64>,
    /// Chosen actuators.
    pub actuators: Vec<u8>,
    /// Whether the f32 policy chose the same set of actuators (in any order).
    pub same_as_f32: Option<bool>,
    /// The commanded forces (lbf), in the order of `actuators`.
    pub forces: Vec<f64>,
    /// Closed loop: the actuators the controller flagged from the measured gap.
    pub flagged: Vec<u8>,
    /// Closed loop: the true plant's MG after the re-plan (None: nothing flagged, no
    /// re-plan; or no closed loop).
    pub mg_replan: Option<f64>,
    /// Closed loop: the re-plan's actuators.
    pub replan_actuators: Vec<u8>,
}

fn encode<E: Endpoint>(req: E::Request) -> Vec<u8> {
    let req = E::request(req);
    let mut scratch = vec![0u8; REQUEST_MAX_SIZE];
    let mut out = vec![0u8; max_frame_len(REQUEST_MAX_SIZE)];
    match encode_msg(&req, &mut scratch, &mut out) {
        Ok(n) => {
            out.truncate(n);
            out
        }
        Err(_) => Vec::new(),
    }
}

/// Sends `frame` over the lossy link, lets the controller answer, and returns its last reply
/// (an `E` reply, or none).
fn exchange<E: Endpoint>(
    ctrl: &mut Controller<'_>,
    link: &mut LossyLink,
    bank: &mut PlantBank,
    frame: &[u8],
) -> Result<Option<E::Reply>, SimError> {
    link.send(frame);
    ctrl.poll(link, bank, &mut HostClock::default(), |_, _, _| {})
        .map_err(|_| SimError::Link("write".into()))?;
    Ok(decode::<E>(&link.take_replies())?.into_iter().last())
}

/// The replies in `bytes`, each of them `E`'s.
fn decode<E: Endpoint>(bytes: &[u8]) -> Result<Vec<E::Reply>, SimError> {
    let mut acc: Box<FrameAccumulator<{ max_frame_len(REPLY_MAX_SIZE) }>> = Box::default();
    let mut rest = bytes;
    let mut out = Vec::new();
    loop {
        match acc.feed(rest) {
            Feed::Pending => return Ok(out),
            Feed::Oversize { .. } => return Err(SimError::Link("oversize reply".into())),
            Feed::Frame { consumed, frame } => {
                let r = decode_msg::<Reply>(frame).map_err(|e| SimError::Link(e.to_string()))?;
                out.push(E::reply(r).map_err(|r| {
                    SimError::Link(format!("a {} reply to {}", r.endpoint, E::NAME))
                })?);
                rest = &rest[consumed..];
            }
        }
    }
}

/// Runs the controller on `pairs`. `weights` is a `SAPQ` blob for `surrogate` (None = greedy);
/// `f32_net` the network it was exported from, for the comparison column.
pub fn run(
    surrogate: &Surrogate,
    weights: Option<&[u8]>,
    f32_net: Option<&FloatNet>,
    pairs: &[&Pair],
    cfg: &SimConfig,
) -> Result<Vec<PairResult>, SimError> {
    let sb =
        sapo::agent::surrogate_blob(surrogate).map_err(|e| SimError::Setup(format!("{e:#}")))?;
    // U is borrowed as f32 from the blob: give it 4-byte aligned storage.
    let store = sapo_core::model::blob::AlignedBlob::from_bytes(&sb);
    let aligned = store.as_bytes();
    let sv = parse_surrogate(aligned).map_err(|e| SimError::Setup(e.to_string()))?;
    let plant = sv.plant().map_err(|e| SimError::Setup(e.to_string()))?;
    let net = match weights {
        Some(w) => Some(parse_qnet(w).map_err(|e| SimError::Setup(e.to_string()))?),
        None => None,
    };
    let mut mem = Box::new(ControllerMemory::new());
    let mut ctrl =
        Controller::new(plant, net, &mut mem).map_err(|e| SimError::Setup(e.to_string()))?;
    let mut link = LossyLink::new(cfg.corrupt_every, cfg.seed ^ 0x5EED);
    let mut bank = PlantBank::new(cfg.fault);
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let noise =
        Normal::new(0.0, cfg.noise_std.max(0.0)).map_err(|e| SimError::Setup(e.to_string()))?;
    let p64 = surrogate
        .plant()
        .map_err(|e| SimError::Setup(e.to_string()))?;
    let mut ws = Box::new(PlannerWorkspace::<f64>::new());
    let mut out = Vec::with_capacity(pairs.len());
    for (k, pair) in pairs.iter().enumerate() {
        let measured: Vec<f32> = pair
            .psi
            .iter()
            .map(|&v| {
                (v + if cfg.noise_std > 0.0 {
                    noise.sample(&mut rng)
                } else {
                    0.0
                }) as f32
            })
            .collect();
        let req = plan_request(k as u32 + 1, cfg, &measured)?;
        let frame = encode::<PlanEndpoint>(req);
        let mut attempts = 0;
        let reply = loop {
            attempts += 1;
            let Some(last) = exchange::<PlanEndpoint>(&mut ctrl, &mut link, &mut bank, &frame)?
            else {
                return Err(SimError::Link("no reply".into()));
            };
            if last.status != Status::BadFrame || attempts >= 5 {
                break last;
            }
        };
        let forces: Vec<f64> = bank.delivered[..surrogate.m]
            .iter()
            .map(|&f| f as f64)
            .collect();
        let delta = surrogate.apply(&pair.psi, &forces);
        let achieved = Metrics::of(&delta).mg;
        // The closed loop: the gap as measured now, to the controller.
        let (mut flagged, mut mg_replan, mut replan_actuators) = (Vec::new(), None, Vec::new());
        if cfg.closed_loop && reply.status == Status::Ok {
            let measured: Vec<f32> = delta
                .iter()
                .map(|&v| {
                    (v + if cfg.noise_std > 0.0 {
                        noise.sample(&mut rng)
                    } else {
                        0.0
                    }) as f32
                })
                .collect();
            let m = MeasureRequest {
                id: 100_000 + k as u32,
                plan: reply.id,
                psi: heapless::Vec::from_slice(&measured)
                    .map_err(|_| SimError::Setup("gap longer than N_MAX".into()))?,
            };
            let frame = encode::<MeasureEndpoint>(m);
            let Some(mr) = exchange::<MeasureEndpoint>(&mut ctrl, &mut link, &mut bank, &frame)?
            else {
                return Err(SimError::Link("no measure reply".into()));
            };
            if mr.status != Status::Ok {
                return Err(SimError::Link(format!("measure refused: {}", mr.status)));
            }
            flagged = mr.flagged.to_vec();
            if let Some(p) = mr.replan {
                let f2: Vec<f64> = bank.delivered[..surrogate.m]
                    .iter()
                    .map(|&f| f as f64)
                    .collect();
                mg_replan = Some(Metrics::of(&surrogate.apply(&pair.psi, &f2)).mg);
                replan_actuators = p.chosen.to_vec();
            }
        }
        let (mg_f32, same) = match f32_net {
            Some(fnet) => {
                let n32 = fnet.net().map_err(|e| SimError::Setup(format!("{e:#}")))?;
                let mut pol = Box::new(
                    F32NetPolicy::<f64>::new(n32, fnet.n, fnet.m, fnet.features)
                        .map_err(|e| SimError::Setup(e.to_string()))?,
                );
                let stop = match cfg.stop {
                    StopRule::Count(c) => Stop::Count(c),
                    StopRule::Spec { mg, max } => Stop::Spec { mg: mg as f64, max },
                };
                match plan(
                    &p64,
                    &pair.psi,
                    stop,
                    &cfg.search,
                    pol.as_mut(),
                    &mut HostClock::default(),
                    &mut ws,
                ) {
                    Ok(o) => {
                        let (mut x, mut y) = (o.set.to_vec(), reply.chosen.to_vec());
                        x.sort_unstable();
                        y.sort_unstable();
                        (Some(o.mg), Some(x == y))
                    }
                    Err(_) => (None, None),
                }
            }
            None => (None, None),
        };
        out.push(PairResult {
            name: pair.name.clone(),
            status: reply.status.to_string(),
            attempts,
            mg0: Metrics::of(&pair.psi).mg,
            mg_predicted: reply.mg_after as f64,
            mg_achieved: achieved,
            mg_f32,
            actuators: reply.chosen.to_vec(),
            forces: reply.forces.iter().map(|&f| f as f64).collect(),
            same_as_f32: same,
            flagged,
            mg_replan,
            replan_actuators,
        });
    }
    Ok(out)
}

/// One fault case of [`fault_matrix`] over all pairs.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct FaultRow {
    /// `clean`, `noise`, `dead` or `stuck`.
    pub case: String,
    /// Pairs run.
    pub runs: usize,
    /// Runs where the faulty actuator was flagged (0 for the fault-free cases).
    pub detected: usize,
    /// Runs where a healthy actuator was flagged.
    pub false_alarms: usize,
    /// Mean true MG with the plan as first applied (open loop).
    pub mean_mg_open: f64,
    /// Mean true MG after the closed loop (the re-plan where there was one, else the plan).
    pub mean_mg_closed: f64,
    /// Mean MG of the exact optimum without the faulty actuator (its delivered force kept),
    /// at the same actuator count; `None` for the fault-free cases or when not computed.
    pub mean_mg_exact: Option<f64>,
}

/// The controller in this process as a [`Transport`], through its one dispatch
/// ([`Controller::answer`]); the host's [`sapo::link::Client`] is the other (the QEMU image in
/// `tests/tests/qemu_controller.rs`).
#[derive(Debug)]
pub struct InProcess<'c, 'm> {
    /// The controller.
    pub ctrl: &'c mut Controller<'m>,
    /// Its actuators.
    pub bank: PlantBank,
}

impl Transport for InProcess<'_, '_> {
    fn call(&mut self, req: &Request) -> Result<Reply, sapo::link::LinkError> {
        Ok(self
            .ctrl
            .answer(req, &mut self.bank, &mut HostClock::default()))
    }
}

/// One closed-loop run of [`closed_loop`].
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct LoopResult {
    /// The plan's actuators and forces.
    pub actuators: Vec<u8>,
    /// Its forces (lbf), in the order of `actuators`.
    pub forces: Vec<f64>,
    /// The actuators the controller flagged from the measured gap.
    pub flagged: Vec<u8>,
    /// The re-plan's actuators (empty without one).
    pub replan: Vec<u8>,
    /// True MG with the plan as delivered.
    pub mg_open: f64,
    /// True MG after the closed loop (the re-plan as delivered, or the plan).
    pub mg_closed: f64,
}

/// What the plant delivers of the commanded `chosen` / `forces` (all others commanded 0).
fn delivered(m: usize, chosen: &[u8], forces: &[f32], fault: Option<Fault>) -> Vec<f64> {
    let mut bank = PlantBank::new(fault);
    for j in 0..m {
        let f = chosen
            .iter()
            .position(|&e| e as usize == j)
            .map_or(0.0, |i| forces[i]);
        let _ = bank.command(j, f);
    }
    bank.delivered[..m].iter().map(|&f| f as f64).collect()
}

/// One pair in closed loop through `t`: the gap (with noise) as a plan request, the plant
/// delivers the commanded forces (with the fault), the gap measured then (with fresh noise)
/// as a measure request, and the re-plan delivered. The noise is drawn from `seed` alone, so
/// two controllers given the same `seed` see the same gaps.
pub fn closed_loop<T: Transport>(
    t: &mut T,
    s: &Surrogate,
    pair: &Pair,
    cfg: &SimConfig,
    id: u32,
) -> Result<LoopResult, SimError> {
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let noise =
        Normal::new(0.0, cfg.noise_std.max(0.0)).map_err(|e| SimError::Setup(e.to_string()))?;
    let mut noisy = |v: &[f64]| -> Vec<f32> {
        v.iter()
            .map(|&x| {
                (x + if cfg.noise_std > 0.0 {
                    noise.sample(&mut rng)
                } else {
                    0.0
                }) as f32
            })
            .collect()
    };
    let psi = noisy(&pair.psi);
    let req = plan_request(id, cfg, &psi)?;
    let plan = t.send::<PlanEndpoint>(&req)?;
    if plan.status != Status::Ok {
        return Err(SimError::Link(format!("plan refused: {}", plan.status)));
    }
    let f = delivered(s.m, &plan.chosen, &plan.forces, cfg.fault);
    let delta = s.apply(&pair.psi, &f);
    let mg_open = Metrics::of(&delta).mg;
    let meas = MeasureRequest {
        id: id + 1,
        plan: id,
        psi: heapless::Vec::from_slice(&noisy(&delta))
            .map_err(|_| SimError::Setup("gap longer than N_MAX".into()))?,
    };
    let mr = t.send::<MeasureEndpoint>(&meas)?;
    if mr.status != Status::Ok {
        return Err(SimError::Link(format!("measure refused: {}", mr.status)));
    }
    let (replan, mg_closed) = match &mr.replan {
        Some(p) => {
            let f2 = delivered(s.m, &p.chosen, &p.forces, cfg.fault);
            (p.chosen.to_vec(), Metrics::of(&s.apply(&pair.psi, &f2)).mg)
        }
        None => (Vec::new(), mg_open),
    };
    Ok(LoopResult {
        actuators: plan.chosen.to_vec(),
        forces: plan.forces.iter().map(|&v| v as f64).collect(),
        flagged: mr.flagged.to_vec(),
        replan,
        mg_open,
        mg_closed,
    })
}

/// The fault matrix through `t`: every pair clean (no fault, no noise), with measurement
/// noise of `noise_std` only, with one dead actuator and with one actuator stuck at a wrong
/// force, all in closed loop ([`closed_loop`]; seed `base.seed + pair index`). The faulty
/// actuator is the plan's actuator with the largest |force| in the clean run; stuck means it
/// delivers its clean force moved 400 lbf towards zero and beyond (`F - 400 sign F`, within
/// the bounds) whatever it is commanded. With `exact`, the certified optimum without the
/// faulty actuator (its delivered force kept; count stop only) is the reference. Returns the
/// rows and every run (pair by pair, in the row order).
pub fn fault_matrix_via<T: Transport>(
    t: &mut T,
    surrogate: &Surrogate,
    pairs: &[&Pair],
    base: &SimConfig,
    noise_std: f64,
    exact: bool,
) -> Result<(Vec<FaultRow>, Vec<LoopResult>), SimError> {
    let mut rows: Vec<FaultRow> = ["clean", "noise", "dead", "stuck"]
        .iter()
        .map(|c| FaultRow {
            case: c.to_string(),
            runs: 0,
            detected: 0,
            false_alarms: 0,
            mean_mg_open: 0.0,
            mean_mg_closed: 0.0,
            mean_mg_exact: if exact && (*c == "dead" || *c == "stuck") {
                Some(0.0)
            } else {
                None
            },
        })
        .collect();
    let p64 = surrogate
        .plant()
        .map_err(|e| SimError::Setup(e.to_string()))?;
    let mut runs = Vec::new();
    for (k, pair) in pairs.iter().enumerate() {
        let cfg = |fault, noise| SimConfig {
            fault,
            noise_std: noise,
            closed_loop: true,
            seed: base.seed + k as u64,
            ..base.clone()
        };
        let id = 10 * k as u32 + 1;
        let clean = closed_loop(t, surrogate, pair, &cfg(None, 0.0), id)?;
        let Some((pos, _)) = clean
            .forces
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
        else {
            continue;
        };
        let (j, fj) = (clean.actuators[pos] as usize, clean.forces[pos]);
        let stuck = (fj - 400.0 * fj.signum()).clamp(surrogate.lo[j], surrogate.hi[j]);
        let cases = [
            (None, noise_std, None),
            (Some(Fault::Dead(j)), 0.0, Some(0.0)),
            (Some(Fault::Stuck(j, stuck as f32)), 0.0, Some(stuck)),
        ];
        let mut results = vec![(None, None, clean)];
        for (i, (fault, noise, d)) in cases.into_iter().enumerate() {
            let r = closed_loop(
                t,
                surrogate,
                pair,
                &cfg(fault, noise),
                id + 2 * (i as u32 + 1),
            )?;
            results.push((fault, d, r));
        }
        for (row, (fault, d, r)) in rows.iter_mut().zip(results) {
            row.runs += 1;
            if fault.is_some() && r.flagged.contains(&(j as u8)) {
                row.detected += 1;
            }
            if r.flagged
                .iter()
                .any(|&e| fault.is_none() || e as usize != j)
            {
                row.false_alarms += 1;
            }
            row.mean_mg_open += r.mg_open;
            row.mean_mg_closed += r.mg_closed;
            if let (Some(acc), Some(f), StopRule::Count(count)) =
                (row.mean_mg_exact.as_mut(), d, base.stop)
            {
                *acc += exact_without(&p64, surrogate, &pair.psi, j, f, count)?;
            }
            runs.push(r);
        }
    }
    for row in &mut rows {
        let k = row.runs.max(1) as f64;
        row.mean_mg_open /= k;
        row.mean_mg_closed /= k;
        if let Some(e) = row.mean_mg_exact.as_mut() {
            *e /= k;
        }
    }
    Ok((rows, runs))
}

/// [`fault_matrix_via`] with the controller (the firmware's code) in this process, for
/// `surrogate` with the weight blob `weights` (None = greedy).
pub fn fault_matrix(
    surrogate: &Surrogate,
    weights: Option<&[u8]>,
    pairs: &[&Pair],
    base: &SimConfig,
    noise_std: f64,
    exact: bool,
) -> Result<(Vec<FaultRow>, Vec<LoopResult>), SimError> {
    let sb =
        sapo::agent::surrogate_blob(surrogate).map_err(|e| SimError::Setup(format!("{e:#}")))?;
    // U is borrowed as f32 from the blob: give it 4-byte aligned storage.
    let store = sapo_core::model::blob::AlignedBlob::from_bytes(&sb);
    let aligned = store.as_bytes();
    let sv = parse_surrogate(aligned).map_err(|e| SimError::Setup(e.to_string()))?;
    let plant = sv.plant().map_err(|e| SimError::Setup(e.to_string()))?;
    let net = match weights {
        Some(w) => Some(parse_qnet(w).map_err(|e| SimError::Setup(e.to_string()))?),
        None => None,
    };
    let mut mem = Box::new(ControllerMemory::new());
    let mut ctrl =
        Controller::new(plant, net, &mut mem).map_err(|e| SimError::Setup(e.to_string()))?;
    let mut t = InProcess {
        ctrl: &mut ctrl,
        bank: PlantBank::new(None),
    };
    fault_matrix_via(&mut t, surrogate, pairs, base, noise_std, exact)
}

/// The certified optimum of `count` actuators without actuator `j`, which delivers `f`.
fn exact_without(
    p64: &sapo_core::plant::Plant<'_, f64>,
    s: &Surrogate,
    psi: &[f64],
    j: usize,
    f: f64,
    count: u8,
) -> Result<f64, SimError> {
    let (n, m) = (s.n, s.m);
    let base: Vec<f64> = psi
        .iter()
        .zip(p64.column(j))
        .map(|(&p, &u)| p + u * f)
        .collect();
    let keep: Vec<usize> = (0..m).filter(|&k| k != j).collect();
    let mut u = Vec::with_capacity(n * keep.len());
    for &k in &keep {
        u.extend_from_slice(p64.column(k));
    }
    let lo: Vec<f64> = keep.iter().map(|&k| s.lo[k]).collect();
    let hi: Vec<f64> = keep.iter().map(|&k| s.hi[k]).collect();
    let plant = sapo_core::plant::Plant::new(n, keep.len(), &u, &lo, &hi)
        .map_err(|e| SimError::Setup(e.to_string()))?;
    let c = (count as usize).min(keep.len());
    sapo::exact::exact_count(&plant, &base, c)
        .map(|sol| sol.mg)
        .map_err(|e| SimError::Setup(e.to_string()))
}
