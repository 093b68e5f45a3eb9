//! The actuator controller: receives plan requests over a byte link, plans actuators and forces
//! with the planner ([`crate::plan::planner`]: the policy's episode, or a beam and local search under
//! the request's LP budget and deadline), checks every force against its bounds, commands the
//! actuators and answers. The firmware, the desktop sim and the tests run this same code; only
//! the three small traits below differ (hardware in the firmware, fakes elsewhere).
//!
//! ```text
//!   Link bytes ─▶ FrameAccumulator ─▶ decode (COBS, CRC, postcard) ─▶ validate request
//!        ▲                                                              │
//!        └── encode reply ◀── command ActuatorBank ◀── clamp + verify ◀─ planner (QNet | greedy)
//! ```
//!
//! # Safety rule
//! Any failure (a frame that does not decode, a bad stop rule, a measurement of the wrong
//! length or with a NaN, an LP or policy failure, a missed deadline, a force that fails its
//! bounds check, an actuator fault) commands **every actuator to zero force** before the error
//! reply is sent. On success every actuator is commanded: the chosen ones to their planned
//! forces, all others to zero, so no force of an earlier plan survives.
//!
//! # Messages
//! A frame carries a [`Request`]: `Plan` (above), `Info` (what the controller runs:
//! [`Controller::info`], nothing commanded) or `Measure` (the gap measured after the last
//! plan was applied: [`Controller::handle_measure`] fits the residual over all actuators
//! ([`crate::controller::residual`]), flags those that did not act and, if any, re-plans without them and
//! commands the re-plan). [`Controller::new_bound`] refuses weights bound to another
//! surrogate than the plant's ([`ControllerError::PlantMismatch`]).
//!
//! # Policy
//! With a weight blob the policy is the int8 Q-network ([`QNetPolicy`], `check_top` as
//! requested, 0 = 1); without one, greedy (every candidate LP-checked, whatever `check_top`
//! says). The request's beam width, swap mode and LP budget go to the planner as they are; its
//! deadline and the controller's own ([`Controller::set_deadline_us`]) both apply.
//!
//! **Note:** the ~93 KB of working memory (planner workspace, policy and frame buffers) is a
//! separate [`ControllerMemory`] with a `const` all-zero constructor, so that on the
//! controller it is a `static` in `.bss`; the [`Controller`] itself only borrows it.

//!
//! # This folder
//! The top of the core: the controller state machine here, and [`residual`], the closed
//! loop's fit of what the actuators actually delivered. It uses everything below (the link's
//! frames and messages, the planner, the network) and nothing in the core uses it.

pub mod actuation;
pub mod residual;
use crate::clock::Clock;
use crate::lp::LpError;
use crate::net::qnet::QNet;
use crate::net::qpolicy::{QNetBuffers, QNetPolicy};
use crate::plan::episode::{EpisodeError, Stop};
use crate::plan::planner::{
    plan, ConfigError, PlanOutcome, PlannerConfig, PlannerError, PlannerWorkspace,
};
use crate::plan::policy::{Greedy, Policy};
use crate::plant::Plant;
use crate::wire::frame::{
    decode_msg, encode_msg, max_frame_len, Feed, FrameAccumulator, FrameError,
};
use crate::wire::msg::{
    InfoReply, MeasureReply, MeasureRequest, PlanReply, PlanRequest, PolicyInfo, Reply, Request,
    Status, StopRule, REPLY_MAX_SIZE, REQUEST_MAX_SIZE,
};
use crate::{M_MAX, N_MAX};
use core::fmt;

/// Largest request frame (delimiter included).
pub const REQUEST_FRAME_LEN: usize = max_frame_len(REQUEST_MAX_SIZE);
/// Largest reply frame (delimiter included).
pub const REPLY_FRAME_LEN: usize = max_frame_len(REPLY_MAX_SIZE);

/// An actuator refused a command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ActuatorFault {
    /// The actuator.
    pub actuator: u8,
}

/// The actuator outputs.
pub trait ActuatorBank {
    /// Commands actuator `j` to `force` lbf (already bounds-checked).
    fn command(&mut self, j: usize, force: f32) -> Result<(), ActuatorFault>;
    /// Commands every actuator to zero force (the safe state). Must not fail.
    fn zero_all(&mut self);
}

/// The link could not send.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LinkError;

/// The byte link to the planner host.
pub trait Link {
    /// Reads whatever bytes are available into `buf` (0 = none now).
    fn read(&mut self, buf: &mut [u8]) -> usize;
    /// Sends `bytes` completely.
    fn write(&mut self, bytes: &[u8]) -> Result<(), LinkError>;
}

/// The model pieces do not fit together.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ControllerError {
    /// The weight blob was exported for another plant (`what` differs).
    Mismatch(&'static str),
    /// The weight blob is bound to another surrogate: the plant fingerprint it records
    /// (`weights`) is not that of the controller's surrogate (`plant`).
    PlantMismatch {
        /// The fingerprint recorded in the weights.
        weights: u64,
        /// The fingerprint of the surrogate.
        plant: u64,
    },
}

impl fmt::Display for ControllerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ControllerError::Mismatch(w) => {
                write!(f, "controller: weights do not match the plant ({w})")
            }
            ControllerError::PlantMismatch { weights, plant } => write!(
                f,
                "controller: weights exported for plant {weights:016x}, surrogate is plant {plant:016x}"
            ),
        }
    }
}

/// What the controller reports of itself in [`Reply::Info`]: the firmware version and the
/// fingerprints of its model ([`crate::model::blob::plant_fingerprint`],
/// [`crate::model::blob::weights_fingerprint`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Identity {
    /// Firmware version (major, minor, patch).
    pub version: (u16, u16, u16),
    /// Fingerprint of the surrogate.
    pub plant: u64,
    /// Fingerprint of the weight blob (0 without weights).
    pub weights: u64,
    /// The plant fingerprint recorded in the weights (0 without weights).
    pub weights_plant: u64,
}

#[cfg(feature = "std")]
impl std::error::Error for ControllerError {}

/// What the last handled request did.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Stats {
    /// LP solves of the episode.
    pub lp_solves: u32,
    /// Actuators chosen.
    pub actuators: u8,
    /// Clock ticks of the episode (policy and LP).
    pub episode_ticks: u64,
    /// Of those, the ticks in the policy's scoring (the rest: LP solves and the projection
    /// state update).
    pub policy_ticks: u64,
    /// Clock ticks of the whole request (validation, episode, checks, commands).
    pub request_ticks: u64,
}

struct Failure(Status, u32);

/// The core planner with the controller's policy: the int8 network if there is one (its
/// layer-1 fold already in `bufs`), else greedy.
#[allow(clippy::too_many_arguments)]
fn run_planner<C: Clock>(
    plant: &Plant<'_, f32>,
    net: Option<QNet<'_>>,
    bufs: &mut QNetBuffers<f32>,
    psi: &[f32],
    stop: Stop<f32>,
    cfg: &PlannerConfig,
    clock: &mut C,
    ws: &mut PlannerWorkspace<f32>,
) -> Result<PlanOutcome<f32>, Failure> {
    // One `dyn` policy, so that the planner is compiled once for the image.
    let mut qnet;
    let mut greedy = Greedy;
    let policy: &mut dyn Policy<f32> = match net {
        Some(q) => {
            qnet = QNetPolicy::prepared(q, bufs).map_err(EpisodeError::from)?;
            &mut qnet
        }
        None => &mut greedy,
    };
    Ok(plan(plant, psi, stop, cfg, policy, clock, ws)?)
}

/// The plan's forces by actuator, clamped to their bounds and verified (a NaN survives a clamp
/// and is caught here); an actuator of `exclude` in the plan is a policy failure.
fn checked_forces(
    plant: &Plant<'_, f32>,
    outcome: &PlanOutcome<f32>,
    exclude: u32,
) -> Result<[f32; M_MAX], Failure> {
    let mut forces = [0f32; M_MAX];
    for &e in outcome.set.iter() {
        let j = e as usize;
        if exclude & (1 << j) != 0 {
            return Err(Failure(Status::Policy, j as u32));
        }
        let (lo, hi) = plant.bounds(j);
        let f = outcome.forces[j].max(lo).min(hi);
        if !(f.is_finite() && lo <= f && f <= hi) {
            return Err(Failure(Status::Bounds, j as u32));
        }
        forces[j] = f;
    }
    Ok(forces)
}

/// Commands every actuator (the plan's to their checked `forces`, the others to zero) and
/// builds the reply and the request's figures; `(ticks, ticks_per_us)` of the plan.
fn command_and_reply<B: ActuatorBank>(
    id: u32,
    outcome: &PlanOutcome<f32>,
    forces: &[f32],
    (mg_before, mg_after): (f32, f32),
    (ticks, ticks_per_us): (u64, u64),
    bank: &mut B,
) -> Result<(PlanReply, Stats), Failure> {
    for (j, &f) in forces.iter().enumerate() {
        if let Err(fault) = bank.command(j, f) {
            return Err(Failure(Status::Actuator, fault.actuator as u32));
        }
    }
    let mut reply = PlanReply::error(id, Status::Ok, 0);
    for &e in outcome.set.iter() {
        // Both fit: at most m <= M_MAX entries.
        let _ = reply.chosen.push(e);
        let _ = reply.forces.push(forces[e as usize]);
    }
    reply.mg_before = mg_before;
    reply.mg_after = mg_after;
    reply.lp_solves = outcome.lp_solves;
    reply.elapsed_us = (ticks / ticks_per_us.max(1)).min(u32::MAX as u64) as u32;
    reply.cut = outcome.cut.into();
    let stats = Stats {
        lp_solves: outcome.lp_solves,
        actuators: outcome.set.len() as u8,
        episode_ticks: ticks,
        policy_ticks: outcome.policy_ticks,
        request_ticks: 0,
    };
    Ok((reply, stats))
}

fn lp_code(e: LpError) -> u32 {
    match e {
        LpError::Plant(_) => 1,
        LpError::BadActuator(_) => 2,
        LpError::DuplicateActuator(_) => 3,
        LpError::TooManyActuators => 4,
        LpError::NotSolved => 5,
        LpError::Singular => 6,
        LpError::IterationLimit => 7,
        #[allow(unreachable_patterns)]
        _ => 0,
    }
}

impl From<PlannerError> for Failure {
    fn from(e: PlannerError) -> Self {
        match e {
            PlannerError::Plant(_) => Failure(Status::BadMeasurement, 0),
            PlannerError::Lp(l) => Failure(Status::Lp, lp_code(l)),
            PlannerError::Policy(_) | PlannerError::State(_) => Failure(Status::Policy, 0),
            PlannerError::BadStop | PlannerError::NoCandidate => Failure(Status::BadRequest, 0),
            PlannerError::Config(c) => c.into(),
            PlannerError::Deadline(k) => Failure(Status::Deadline, k as u32),
            #[allow(unreachable_patterns)]
            _ => Failure(Status::Policy, 0),
        }
    }
}

impl From<ConfigError> for Failure {
    fn from(e: ConfigError) -> Self {
        match e {
            ConfigError::CheckTop(_) => Failure(Status::BadRequest, 1),
            _ => Failure(Status::BadRequest, 2),
        }
    }
}

impl From<EpisodeError> for Failure {
    fn from(e: EpisodeError) -> Self {
        match e {
            EpisodeError::Plant(_) => Failure(Status::BadMeasurement, 0),
            EpisodeError::Lp(l) => Failure(Status::Lp, lp_code(l)),
            EpisodeError::Policy(_) | EpisodeError::State(_) => Failure(Status::Policy, 0),
            EpisodeError::BadStop | EpisodeError::NoCandidate => Failure(Status::BadRequest, 0),
            #[allow(unreachable_patterns)]
            _ => Failure(Status::Policy, 0),
        }
    }
}

/// The controller's large working memory: the planner workspace, the policy buffers and the
/// frame buffers (~93 KB for f32). Kept apart from [`Controller`] so that it can be a
/// `static`: [`ControllerMemory::new`] is `const` and all-zero, so the static sits in `.bss`
/// (no flash image, no stack temporary).
pub struct ControllerMemory {
    ws: PlannerWorkspace<f32>,
    policy: QNetBuffers<f32>,
    rx: FrameAccumulator<REQUEST_FRAME_LEN>,
    tx: [u8; REPLY_FRAME_LEN],
    enc: [u8; REPLY_MAX_SIZE],
    /// The predicted gap of a plan; after a request, that of the last applied plan (the
    /// closed loop's reference); scratch of the measure path.
    delta: [f32; N_MAX],
}

impl fmt::Debug for ControllerMemory {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ControllerMemory")
            .field("bytes", &core::mem::size_of::<Self>())
            .finish()
    }
}

impl Default for ControllerMemory {
    fn default() -> Self {
        Self::new()
    }
}

impl ControllerMemory {
    /// Zeroed memory.
    pub const fn new() -> Self {
        ControllerMemory {
            ws: PlannerWorkspace::new(),
            policy: QNetBuffers::new(),
            rx: FrameAccumulator::new(),
            tx: [0; REPLY_FRAME_LEN],
            enc: [0; REPLY_MAX_SIZE],
            delta: [0.0; N_MAX],
        }
    }
}

/// The controller state machine (see the module docs).
pub struct Controller<'m> {
    plant: Plant<'m, f32>,
    net: Option<QNet<'m>>,
    mem: &'m mut ControllerMemory,
    deadline_us: Option<u64>,
    stats: Stats,
    identity: Identity,
    last: Option<LastPlan>,
}

/// The last plan the controller applied (what a measure request is checked against).
#[derive(Clone, Copy, Debug)]
struct LastPlan {
    id: u32,
    forces: [f32; M_MAX],
    stop: Stop<f32>,
    /// The request's planner setting (a re-plan searches as the plan did).
    cfg: PlannerConfig,
}

impl fmt::Debug for Controller<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Controller")
            .field("n", &self.plant.n())
            .field("m", &self.plant.m())
            .field("qnet", &self.net.is_some())
            .field("deadline_us", &self.deadline_us)
            .finish()
    }
}

impl<'m> Controller<'m> {
    /// A controller for `plant`, with the int8 policy if `net` is given (it must have been
    /// exported for this plant: same n, m and force bounds), else greedy, working in `mem`.
    pub fn new(
        plant: Plant<'m, f32>,
        net: Option<QNet<'m>>,
        mem: &'m mut ControllerMemory,
    ) -> Result<Self, ControllerError> {
        if let Some(q) = &net {
            if q.n() != plant.n() {
                return Err(ControllerError::Mismatch("n"));
            }
            if q.m() != plant.m() {
                return Err(ControllerError::Mismatch("m"));
            }
            for j in 0..plant.m() {
                if q.bounds(j) != plant.bounds(j) {
                    return Err(ControllerError::Mismatch("force bounds"));
                }
            }
            // Fold layer 1 through U once; every request reuses it (plant and net are fixed
            // for the controller's lifetime, and `mem` is private to it).
            QNetPolicy::new(*q, &plant, &mut mem.policy)
                .map_err(|_| ControllerError::Mismatch("layer-1 fold"))?;
        }
        Ok(Controller {
            plant,
            net,
            mem,
            deadline_us: None,
            stats: Stats::default(),
            identity: Identity::default(),
            last: None,
        })
    }

    /// [`Controller::new`] for a model that names itself: with weights, they must be bound to
    /// this surrogate (`identity.weights_plant == identity.plant`), else
    /// [`ControllerError::PlantMismatch`] and no controller (the caller keeps every actuator
    /// at zero). The identity is what [`Request::Info`] reports.
    pub fn new_bound(
        plant: Plant<'m, f32>,
        net: Option<QNet<'m>>,
        mem: &'m mut ControllerMemory,
        identity: Identity,
    ) -> Result<Self, ControllerError> {
        if net.is_some() && identity.weights_plant != identity.plant {
            return Err(ControllerError::PlantMismatch {
                weights: identity.weights_plant,
                plant: identity.plant,
            });
        }
        let mut c = Self::new(plant, net, mem)?;
        c.identity = identity;
        Ok(c)
    }

    /// The answer to [`Request::Info`].
    pub fn info(&self, id: u32) -> InfoReply {
        let m = self.plant.m();
        let mut lo = heapless::Vec::new();
        let mut hi = heapless::Vec::new();
        for j in 0..m {
            let (a, b) = self.plant.bounds(j);
            // Both fit: m <= M_MAX.
            let _ = lo.push(a);
            let _ = hi.push(b);
        }
        let policy = match &self.net {
            Some(q) => {
                let (h1, h2) = q.hidden();
                PolicyInfo::QNet {
                    features: q.features().code(),
                    hidden: (h1 as u16, h2 as u16),
                }
            }
            None => PolicyInfo::Greedy,
        };
        InfoReply {
            id,
            version: self.identity.version,
            n: self.plant.n() as u16,
            m: m as u8,
            lo,
            hi,
            policy,
            plant: self.identity.plant,
            weights: self.identity.weights,
            weights_plant: self.identity.weights_plant,
        }
    }

    /// Sets (or clears) the controller's own limit on a plan, in microseconds of the [`Clock`]
    /// (a request's `deadline_ms` can only shorten it).
    pub fn set_deadline_us(&mut self, d: Option<u64>) {
        self.deadline_us = d;
    }

    /// The plant.
    pub fn plant(&self) -> &Plant<'m, f32> {
        &self.plant
    }

    /// The int8 network, if the controller has one.
    pub fn qnet(&self) -> Option<&QNet<'m>> {
        self.net.as_ref()
    }

    /// Whether the int8 policy is in use (else greedy).
    pub fn has_qnet(&self) -> bool {
        self.net.is_some()
    }

    /// Figures of the last handled request.
    pub fn stats(&self) -> Stats {
        self.stats
    }

    /// Reads every available byte from `link`, handles each complete frame and writes a reply
    /// frame per frame; `on_reply` sees every reply, the request's [`Stats`] and the bank
    /// before the reply is sent. Returns the number of replies sent.
    pub fn poll<L: Link + ?Sized, B: ActuatorBank, C: Clock, F: FnMut(&Reply, Stats, &mut B)>(
        &mut self,
        link: &mut L,
        bank: &mut B,
        clock: &mut C,
        mut on_reply: F,
    ) -> Result<usize, LinkError> {
        let mut chunk = [0u8; 64];
        let mut replies = 0;
        loop {
            let got = link.read(&mut chunk);
            if got == 0 {
                return Ok(replies);
            }
            let mut rest = &chunk[..got.min(chunk.len())];
            while !rest.is_empty() {
                let (consumed, decoded) = match self.mem.rx.feed(rest) {
                    Feed::Pending => (rest.len(), None),
                    Feed::Frame { consumed, frame } => {
                        let _p = crate::profile::span(crate::profile::Phase::Frame);
                        (consumed, Some(decode_msg::<Request>(frame)))
                    }
                    Feed::Oversize { consumed } => (consumed, Some(Err(FrameError::Oversize))),
                };
                rest = &rest[consumed.min(rest.len())..];
                if let Some(d) = &decoded {
                    let reply = self.dispatch(d, bank, clock);
                    on_reply(&reply, self.stats, bank);
                    self.send(&reply, link)?;
                    replies += 1;
                }
            }
        }
    }

    /// Answers one decoded (or undecodable) request. A frame that does not decode zeroes
    /// every actuator (the safety rule) and is answered [`Status::BadFrame`].
    fn dispatch<B: ActuatorBank, C: Clock>(
        &mut self,
        decoded: &Result<Request, FrameError>,
        bank: &mut B,
        clock: &mut C,
    ) -> Reply {
        match decoded {
            Ok(req) => self.answer(req, bank, clock),
            Err(_) => {
                self.stats = Stats::default();
                bank.zero_all();
                Reply::Plan(PlanReply::error(0, Status::BadFrame, 0))
            }
        }
    }

    /// Answers one request: the controller's one dispatch, an arm per endpoint
    /// ([`crate::wire::msg::Endpoint`]), used by the link loop ([`Controller::poll`],
    /// [`Controller::handle_frame`]) and by callers in the same process (the sim). An info
    /// request commands nothing.
    ///
    /// By reference: a request carries up to 2 KB of gap, and every copy of it would be
    /// controller stack.
    pub fn answer<B: ActuatorBank, C: Clock>(
        &mut self,
        req: &Request,
        bank: &mut B,
        clock: &mut C,
    ) -> Reply {
        match req {
            Request::Plan(r) => Reply::Plan(self.handle_request(r, bank, clock)),
            Request::Info(r) => {
                self.stats = Stats::default();
                Reply::Info(self.info(r.id))
            }
            Request::Measure(r) => Reply::Measure(self.handle_measure(r, bank, clock)),
        }
    }

    /// Handles one frame (its bytes before the delimiter) and returns the reply.
    pub fn handle_frame<B: ActuatorBank, C: Clock>(
        &mut self,
        frame: &mut [u8],
        bank: &mut B,
        clock: &mut C,
    ) -> Reply {
        let decoded = decode_msg::<Request>(frame);
        self.dispatch(&decoded, bank, clock)
    }

    /// Encodes `reply` as a frame into the controller's buffer and returns it.
    pub fn encode_reply(&mut self, reply: &Reply) -> &[u8] {
        let _p = crate::profile::span(crate::profile::Phase::Frame);
        let ControllerMemory { enc, tx, .. } = &mut *self.mem;
        match encode_msg(reply, enc, tx) {
            Ok(n) => &tx[..n],
            // Cannot happen: both buffers are sized from Reply's POSTCARD_MAX_SIZE.
            Err(_) => &[],
        }
    }

    fn send<L: Link + ?Sized>(&mut self, reply: &Reply, link: &mut L) -> Result<(), LinkError> {
        let frame = self.encode_reply(reply);
        if frame.is_empty() {
            return Err(LinkError);
        }
        link.write(frame)
    }

    /// Handles one decoded request: validate, plan, check, command, reply. Never inlined into
    /// the link loop, so that the episode's stack is not part of every other message's.
    #[inline(never)]
    pub fn handle_request<B: ActuatorBank, C: Clock>(
        &mut self,
        req: &PlanRequest,
        bank: &mut B,
        clock: &mut C,
    ) -> PlanReply {
        self.stats = Stats::default();
        self.last = None;
        let _p = crate::profile::span(crate::profile::Phase::Request);
        let t0 = clock.now();
        let reply = match self.plan_and_command(req, bank, clock) {
            Ok(reply) => {
                self.remember(req, &reply);
                reply
            }
            Err(Failure(status, detail)) => {
                bank.zero_all();
                PlanReply::error(req.id, status, detail)
            }
        };
        self.stats.request_ticks = clock.now().saturating_sub(t0);
        reply
    }

    /// Keeps an applied plan and its predicted gap for the closed loop.
    fn remember(&mut self, req: &PlanRequest, reply: &PlanReply) {
        let (n, m) = (self.plant.n(), self.plant.m());
        let mut forces = [0f32; M_MAX];
        for (&e, &f) in reply.chosen.iter().zip(reply.forces.iter()) {
            forces[e as usize] = f;
        }
        let stop = match req.stop {
            StopRule::Count(c) => Stop::Count(c),
            StopRule::Spec { mg, max } => Stop::Spec { mg, max },
        };
        self.plant
            .apply(req.psi.as_slice(), &forces[..m], &mut self.mem.delta[..n]);
        let cfg = self.config_of(req);
        self.last = Some(LastPlan {
            id: reply.id,
            forces,
            stop,
            cfg,
        });
    }

    /// Handles a measurement of the last applied plan: fits the residual, flags the
    /// actuators that did not act ([`crate::controller::residual`]) and, if any, re-plans without them
    /// and commands the re-plan. Any failure zeroes every actuator.
    #[inline(never)]
    pub fn handle_measure<B: ActuatorBank, C: Clock>(
        &mut self,
        req: &MeasureRequest,
        bank: &mut B,
        clock: &mut C,
    ) -> MeasureReply {
        self.stats = Stats::default();
        let t0 = clock.now();
        let reply = match self.measure(req, bank, clock) {
            Ok(r) => r,
            Err(Failure(status, detail)) => {
                self.last = None;
                bank.zero_all();
                MeasureReply::error(req.id, status, detail)
            }
        };
        self.stats.request_ticks = clock.now().saturating_sub(t0);
        reply
    }

    // Never inlined into the dispatch: the measure path's stack stays off the plan path's.
    #[inline(never)]
    fn measure<B: ActuatorBank, C: Clock>(
        &mut self,
        req: &MeasureRequest,
        bank: &mut B,
        clock: &mut C,
    ) -> Result<MeasureReply, Failure> {
        let (n, m) = (self.plant.n(), self.plant.m());
        let last = match self.last {
            Some(l) if l.id == req.plan => l,
            _ => return Err(Failure(Status::BadRequest, 2)),
        };
        let psi = req.psi.as_slice();
        if psi.len() != n {
            return Err(Failure(Status::BadMeasurement, psi.len() as u32));
        }
        if let Some(i) = psi.iter().position(|v| !v.is_finite()) {
            return Err(Failure(Status::BadMeasurement, i as u32));
        }
        // The residual, in place of the prediction (whose max gap is the detector's floor).
        let delta = &mut self.mem.delta;
        let mg_pred = delta[..n].iter().fold(0f32, |a, v| a.max(v.abs()));
        for (r, &a) in delta[..n].iter_mut().zip(psi) {
            *r = a - *r;
        }
        let fit = crate::controller::residual::force_errors(&self.plant, &delta[..n], mg_pred)
            .map_err(|_| Failure(Status::Lp, 6))?;
        let mut reply = MeasureReply::error(req.id, Status::Ok, 0);
        reply.sigma = fit.sigma;
        reply.max_residual = fit.max_residual;
        for j in 0..m {
            if fit.flagged & (1 << j) != 0 {
                let _ = reply.flagged.push(j as u8);
                let _ = reply.delivered.push(last.forces[j] + fit.error[j]);
            }
        }
        if fit.flagged == 0 {
            return Ok(reply);
        }
        // The base gap of the re-plan: the measurement less what the healthy actuators were
        // commanded to do (the flagged ones' delivered force stays in it).
        delta[..n].copy_from_slice(psi);
        for j in 0..m {
            let f = last.forces[j];
            if fit.flagged & (1 << j) == 0 && f != 0.0 {
                for (d, &u) in delta[..n].iter_mut().zip(self.plant.column(j)) {
                    *d -= u * f;
                }
            }
        }
        let plan = self.replan(req.id, last, fit.flagged, bank, clock)?;
        reply.replan = Some(plan);
        Ok(reply)
    }

    /// The episode on the base gap in `mem.delta` without the actuators of `exclude`, then
    /// the bounds check and the commands (as for a plan request).
    #[inline(never)]
    fn replan<B: ActuatorBank, C: Clock>(
        &mut self,
        id: u32,
        last: LastPlan,
        exclude: u32,
        bank: &mut B,
        clock: &mut C,
    ) -> Result<PlanReply, Failure> {
        let (n, m) = (self.plant.n(), self.plant.m());
        let avail = (0..m).filter(|&j| exclude & (1 << j) == 0).count() as u8;
        if avail == 0 {
            return Err(Failure(Status::Actuator, 0));
        }
        let stop = match last.stop {
            Stop::Count(c) => Stop::Count(c.min(avail)),
            Stop::Spec { mg, max } => Stop::Spec {
                mg,
                max: max.min(avail),
            },
        };
        let t0 = clock.now();
        // The same search as the plan, without the flagged actuators, under the controller's
        // own deadline.
        let cfg = PlannerConfig {
            exclude: last.cfg.exclude | exclude,
            deadline_us: self.deadline_us,
            ..last.cfg
        };
        let Controller {
            plant, net, mem, ..
        } = self;
        let ControllerMemory {
            ws,
            policy: bufs,
            delta,
            ..
        } = &mut **mem;
        let psi = &delta[..n];
        let outcome = run_planner(plant, *net, bufs, psi, stop, &cfg, clock, ws)?;
        let t1 = clock.now();
        let forces = checked_forces(plant, &outcome, exclude)?;
        let mg_before = psi.iter().fold(0f32, |a, v| a.max(v.abs()));
        // The prediction in place of the base gap: delta += U F.
        for (j, &f) in forces.iter().enumerate().take(m) {
            if f != 0.0 {
                for (d, &u) in delta[..n].iter_mut().zip(plant.column(j)) {
                    *d += u * f;
                }
            }
        }
        let mg_after = delta[..n].iter().fold(0f32, |a, v| a.max(v.abs()));
        let (reply, stats) = command_and_reply(
            id,
            &outcome,
            &forces[..m],
            (mg_before, mg_after),
            (t1.saturating_sub(t0), clock.ticks_per_us()),
            bank,
        )?;
        self.stats = stats;
        // The re-plan is now the applied plan (a further measurement checks it, and a later
        // re-plan keeps these actuators out too).
        self.last = Some(LastPlan {
            id,
            forces,
            cfg,
            ..last
        });
        Ok(reply)
    }

    /// The planner setting of a request: its search, under the shorter of its deadline and
    /// the controller's own.
    fn config_of(&self, req: &PlanRequest) -> PlannerConfig {
        let cfg = PlannerConfig::from(req.search);
        let deadline_us = match (cfg.deadline_us, self.deadline_us) {
            (Some(r), Some(d)) => Some(r.min(d)),
            (r, d) => r.or(d),
        };
        PlannerConfig { deadline_us, ..cfg }
    }

    fn plan_and_command<B: ActuatorBank, C: Clock>(
        &mut self,
        req: &PlanRequest,
        bank: &mut B,
        clock: &mut C,
    ) -> Result<PlanReply, Failure> {
        let (n, m) = (self.plant.n(), self.plant.m());
        // The request.
        let stop = match req.stop {
            StopRule::Count(c) if c >= 1 && (c as usize) <= m => Stop::Count(c),
            StopRule::Spec { mg, max }
                if mg.is_finite() && mg >= 0.0 && max >= 1 && (max as usize) <= m =>
            {
                Stop::Spec { mg, max }
            }
            _ => return Err(Failure(Status::BadRequest, 0)),
        };
        // The search setting (its one validation), before the measurement is looked at.
        let cfg = self.config_of(req);
        cfg.check()?;
        // The measurement.
        let psi = req.psi.as_slice();
        if psi.len() != n {
            return Err(Failure(Status::BadMeasurement, psi.len() as u32));
        }
        if let Some(i) = psi.iter().position(|v| !v.is_finite()) {
            return Err(Failure(Status::BadMeasurement, i as u32));
        }
        let t0 = clock.now();
        let Controller {
            plant, net, mem, ..
        } = self;
        let ControllerMemory {
            ws,
            policy: bufs,
            delta,
            ..
        } = &mut **mem;
        let outcome = run_planner(plant, *net, bufs, psi, stop, &cfg, clock, ws)?;
        let t1 = clock.now();
        let forces = checked_forces(plant, &outcome, 0)?;
        plant.apply(psi, &forces[..m], &mut delta[..n]);
        let mg_after = delta[..n].iter().fold(0f32, |a, v| a.max(v.abs()));
        let mg_before = psi.iter().fold(0f32, |a, v| a.max(v.abs()));
        let (reply, stats) = command_and_reply(
            req.id,
            &outcome,
            &forces[..m],
            (mg_before, mg_after),
            (t1.saturating_sub(t0), clock.ticks_per_us()),
            bank,
        )?;
        self.stats = stats;
        Ok(reply)
    }
}
