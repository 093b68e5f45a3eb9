//! The messages of the controller link, one [`Endpoint`] per exchange: `plan` (the measured
//! gap, how many actuators and how to search; answered by the chosen actuators with their
//! forces, or an error), `info` (what the controller runs: firmware version, plant, model
//! fingerprints) and `measure` (the gap after a plan was applied; answered by what the
//! actuators did and a re-plan).
//!
//! Every frame from the host carries one [`Request`] and every frame from the controller one
//! [`Reply`]: an envelope enum whose variant index (one varint byte) says which message
//! follows, so new messages are new variants and old ones keep their bytes. Both enums and the
//! endpoints that pair their variants are declared together, once (`endpoints!` below):
//! adding a message is a line there and its two structs here, its handler in the controller's
//! dispatch (which the compiler then asks for) and the host command that sends it. Each message is
//! one postcard-encoded value inside one frame ([`crate::wire::frame`]: CRC-32 trailer, COBS, `0x00`
//! delimiter). The field order below *is* the wire format (postcard
//! encodes structs as their fields in order: integers as varints, `f32` as 4 little-endian
//! bytes, a `Vec` as a varint length then its items, an enum as a varint variant index then
//! its fields).
//!
//! Buffer sizes come from postcard's `MaxSize` ([`REQUEST_MAX_SIZE`], [`REPLY_MAX_SIZE`]) and
//! [`crate::wire::frame::max_frame_len`], never from hand-counted numbers: at `N_MAX = 512` a request
//! is at most 2078 bytes and its frame 2092 (delimiter included).
//!
//! ```
//! use sapo_core::plan::planner::{PlannerConfig, Swap};
//! use sapo_core::wire::msg::{PlanRequest, Search, StopRule, REQUEST_MAX_SIZE};
//! let req = PlanRequest::new(7, StopRule::Count(10), 3, &[0.1, -0.2]).unwrap();
//! let mut buf = [0u8; REQUEST_MAX_SIZE];
//! let bytes = postcard::to_slice(&req, &mut buf).unwrap();
//! // id 7, Count (variant 0) 10, then the search (its fields in order: check_top 3, beam 1,
//! // swap Off (0), swap_top all (0), no budget (None: 0), no deadline (None: 0)), two f32.
//! assert_eq!(&bytes[..10], &[7, 0, 10, 3, 1, 0, 0, 0, 0, 2]);
//! assert_eq!(bytes.len(), 10 + 8);
//! // The planner's search: top 3, beam 4, best-improvement swaps over the top 5, at most 600
//! // LP solves (Some: 1, then 600), 1.5 ms (Some: 1, then 1500 us).
//! let cfg = PlannerConfig {
//!     beam: 4,
//!     check_top: 3,
//!     swap: Swap::Best,
//!     swap_top: 5,
//!     lp_budget: Some(600),
//!     deadline_us: Some(1500),
//!     exclude: 0,
//! };
//! let search = req.clone().with_search(Search::try_from(cfg).unwrap());
//! let bytes = postcard::to_slice(&search, &mut buf).unwrap();
//! assert_eq!(&bytes[3..13], &[3, 4, 2, 5, 1, 0xd8, 0x04, 1, 0xdc, 0x0b]);
//! // Back on the controller: the same setting.
//! assert_eq!(PlannerConfig::from(search.search), cfg);
//! // In its envelope: variant 0 (`Request::Plan`) first.
//! use sapo_core::wire::msg::Request;
//! let env = postcard::to_slice(&Request::Plan(req), &mut buf).unwrap();
//! assert_eq!(&env[..11], &[0, 7, 0, 10, 3, 1, 0, 0, 0, 0, 2]);
//! // An info request: variant 1, then the id.
//! use sapo_core::wire::msg::InfoRequest;
//! let info = Request::Info(InfoRequest { id: 300 });
//! assert_eq!(postcard::to_slice(&info, &mut buf).unwrap(), &[1, 0xAC, 0x02]);
//! ```

use crate::plan::planner::{ConfigError, Cut, PlannerConfig, Swap};
use crate::{M_MAX, N_MAX};
use core::fmt;
use postcard::experimental::max_size::MaxSize;
use serde::{Deserialize, Serialize};

/// When the episode stops adding actuators.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
pub enum StopRule {
    /// Exactly this many actuators (`1..=m`).
    Count(u8),
    /// Stop as soon as the max gap is `<= mg`, but use at most `max` actuators.
    Spec {
        /// The max-gap specification (length units, `> 0`).
        mg: f32,
        /// Upper limit on the actuator count (`1..=m`).
        max: u8,
    },
}

/// The planner's setting as a plan request carries it: [`PlannerConfig`] field for field with
/// the same meaning, less the controller's own (the excluded actuators), the deadline in `u32`
/// microseconds. `From`/`TryFrom` below are the only conversions between the two; the ranges
/// are [`PlannerConfig::check`]'s.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct Search {
    /// LP-check the best `check_top` candidates of the policy at every node of the search (0 =
    /// the policy's default, its best; at most `K_MAX`). Greedy (no network) checks every one.
    pub check_top: u8,
    /// Beam width of the planner (`1..=16`; 1 = one episode).
    pub beam: u8,
    /// Local search after the construction.
    pub swap: Swap,
    /// Swap candidates LP-tried per actuator taken out, the policy's best first (0 = all).
    pub swap_top: u8,
    /// Most LP solves of the plan (`None`: no limit; `Some(0)`: none beyond the plain
    /// policy's episode, which always completes).
    pub lp_budget: Option<u32>,
    /// Time allowed for the plan in microseconds (`None`: the controller's own limit only; the
    /// shorter of the two applies). When it passes, the best complete set found so far is
    /// commanded.
    pub deadline_us: Option<u32>,
}

impl Search {
    /// One plain episode with the top-`check_top` LP check (no search).
    pub const fn plain(check_top: u8) -> Search {
        Search {
            check_top,
            beam: 1,
            swap: Swap::Off,
            swap_top: 0,
            lp_budget: None,
            deadline_us: None,
        }
    }
}

impl From<Search> for PlannerConfig {
    fn from(s: Search) -> PlannerConfig {
        PlannerConfig {
            beam: s.beam,
            check_top: s.check_top,
            swap: s.swap,
            swap_top: s.swap_top,
            lp_budget: s.lp_budget,
            deadline_us: s.deadline_us.map(u64::from),
            exclude: 0,
        }
    }
}

impl TryFrom<PlannerConfig> for Search {
    type Error = ConfigError;
    /// Checks the setting ([`PlannerConfig::check`]); excluded actuators are refused.
    fn try_from(c: PlannerConfig) -> Result<Search, ConfigError> {
        c.check()?;
        if c.exclude != 0 {
            return Err(ConfigError::NotOnTheWire);
        }
        let deadline_us = match c.deadline_us {
            None => None,
            // Checked: at most an hour, well within u32 microseconds.
            Some(d) => Some(u32::try_from(d).map_err(|_| ConfigError::Deadline)?),
        };
        Ok(Search {
            check_top: c.check_top,
            beam: c.beam,
            swap: c.swap,
            swap_top: c.swap_top,
            lp_budget: c.lp_budget,
            deadline_us,
        })
    }
}

/// A request to plan (and apply) forces for one measured gap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct PlanRequest {
    /// Chosen by the sender, echoed in the reply.
    pub id: u32,
    /// The stop rule.
    pub stop: StopRule,
    /// The planner's setting (on the wire its fields in order, as if they were this struct's).
    pub search: Search,
    /// The measured gap vector `psi` (length n of the plant, interleaved `dy, dz`).
    pub psi: heapless::Vec<f32, N_MAX>,
}

impl PlanRequest {
    /// Builds a request for one episode with the top-`check_top` LP check (no search); `None`
    /// if `psi` is longer than [`N_MAX`].
    pub fn new(id: u32, stop: StopRule, check_top: u8, psi: &[f32]) -> Option<PlanRequest> {
        Some(PlanRequest {
            id,
            stop,
            search: Search::plain(check_top),
            psi: heapless::Vec::from_slice(psi).ok()?,
        })
    }

    /// The same request with the planner's setting `search` (its `check_top` included).
    pub fn with_search(mut self, search: Search) -> PlanRequest {
        self.search = search;
        self
    }
}

/// Why the planner's search stopped early ([`Cut`] on the wire).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum SearchCut {
    /// It finished (or there was no search).
    None,
    /// The LP budget was used up.
    Budget,
    /// The deadline passed.
    Deadline,
}

impl From<Option<Cut>> for SearchCut {
    fn from(c: Option<Cut>) -> SearchCut {
        match c {
            None => SearchCut::None,
            Some(Cut::Budget) => SearchCut::Budget,
            Some(Cut::Deadline) => SearchCut::Deadline,
        }
    }
}

impl From<SearchCut> for Option<Cut> {
    fn from(c: SearchCut) -> Option<Cut> {
        match c {
            SearchCut::None => None,
            SearchCut::Budget => Some(Cut::Budget),
            SearchCut::Deadline => Some(Cut::Deadline),
        }
    }
}

/// The outcome of a request. On any status other than [`Status::Ok`] every actuator has
/// been commanded to zero force.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[non_exhaustive]
pub enum Status {
    /// Forces planned and commanded.
    Ok,
    /// The request frame did not decode (COBS, CRC, postcard, oversize); `id` is 0.
    BadFrame,
    /// The stop rule (`detail` 0) or the search setting (1: `check_top`, 2: another of its
    /// fields, [`PlannerConfig::check`]) is out of range, or a measurement names no applied
    /// plan (2).
    BadRequest,
    /// The measurement has the wrong length or a non-finite value (`detail` = index).
    BadMeasurement,
    /// The LP failed (`detail` = a code of the LP error).
    Lp,
    /// The policy failed (`detail` = a code of its error).
    Policy,
    /// A planned force was outside its bounds after clamping (`detail` = actuator).
    Bounds,
    /// The plain policy's episode did not finish before the deadline (nothing complete to
    /// command; a search cut by the deadline is not an error, see [`PlanReply::cut`]).
    Deadline,
    /// The actuator bank refused a command (`detail` = actuator).
    Actuator,
    /// The controller has no usable model (surrogate or weights failed to load).
    NoModel,
    /// The actuators already move to (or hold) this plan's forces: nothing changed.
    AlreadyApplied,
    /// A safe stop or fault is latched (`detail` = its [`Fault::code`]): `clear` first.
    Latched,
    /// Not while a force is non-zero or a ramp is under way (`configure`), or the value
    /// is out of range (`detail` 1: ramp rate, 2: heartbeat timeout).
    Busy,
}

impl fmt::Display for Status {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let s = match self {
            Status::Ok => "ok",
            Status::BadFrame => "bad frame",
            Status::BadRequest => "bad request",
            Status::BadMeasurement => "bad measurement",
            Status::Lp => "LP failure",
            Status::Policy => "policy failure",
            Status::Bounds => "force out of bounds",
            Status::Deadline => "deadline exceeded",
            Status::Actuator => "actuator fault",
            Status::NoModel => "no model",
            Status::AlreadyApplied => "already applied",
            Status::Latched => "a safe stop is latched (clear it first)",
            Status::Busy => "busy or out of range",
        };
        f.write_str(s)
    }
}

/// The reply to a [`PlanRequest`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct PlanReply {
    /// The request's id (0 when the request did not decode).
    pub id: u32,
    /// What happened.
    pub status: Status,
    /// Status-specific detail (an index or error code), 0 when `Ok`.
    pub detail: u32,
    /// Chosen actuators in the order they were added.
    pub chosen: heapless::Vec<u8, M_MAX>,
    /// Commanded forces (lbf), one per entry of `chosen`.
    pub forces: heapless::Vec<f32, M_MAX>,
    /// Max gap of the measurement, `max_i |psi_i|` (0 if it was rejected).
    pub mg_before: f32,
    /// Predicted max gap after the forces, `max_i |psi_i + (U F)_i|` (0 on error).
    pub mg_after: f32,
    /// LP solves of the plan.
    pub lp_solves: u32,
    /// Time of the plan in microseconds of the controller's clock (0 without a clock).
    pub elapsed_us: u32,
    /// Whether the budget or the deadline cut the search (the plan is then the best complete
    /// set found before).
    pub cut: SearchCut,
}

impl PlanReply {
    /// An error reply with no forces.
    pub fn error(id: u32, status: Status, detail: u32) -> PlanReply {
        PlanReply {
            id,
            status,
            detail,
            chosen: heapless::Vec::new(),
            forces: heapless::Vec::new(),
            mg_before: 0.0,
            mg_after: 0.0,
            lp_solves: 0,
            elapsed_us: 0,
            cut: SearchCut::None,
        }
    }
}

/// One message exchange: a request type and the reply type that answers it, paired once
/// (postcard-rpc's `endpoint!`, over this link's envelope enums). The host's client sends
/// `E::Request` and gets `E::Reply` back, typed; the controller answers every [`Request`]
/// variant in one dispatch (`Controller::answer`).
pub trait Endpoint {
    /// What the host sends.
    type Request: Clone;
    /// What the controller answers.
    type Reply;
    /// A short name for messages and logs (`plan`, `info`, `measure`).
    const NAME: &'static str;
    /// The request in its envelope.
    fn request(req: Self::Request) -> Request;
    /// The reply out of its envelope; any other reply is an [`OtherReply`] saying what came.
    fn reply(reply: Reply) -> Result<Self::Reply, OtherReply>;
}

/// A reply of another endpoint than the one asked: which one, and its status if it has one (a
/// controller without a usable model answers every request with a plan reply `no model`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct OtherReply {
    /// The endpoint whose reply came.
    pub endpoint: &'static str,
    /// Its status ([`Reply::status`]).
    pub status: Option<Status>,
}

impl From<&Reply> for OtherReply {
    fn from(r: &Reply) -> OtherReply {
        OtherReply {
            endpoint: r.name(),
            status: r.status(),
        }
    }
}

/// Declares the link's endpoints once: each line is a request variant and the reply variant
/// that answers it (same name, same index on both sides: declaration order is wire order, so
/// a new message goes last), and the [`Endpoint`] that pairs them.
macro_rules! endpoints {
    ($($(#[$doc:meta])* $variant:ident($endpoint:ident, $name:literal): $req:ty => $rep:ty;)*) => {
        /// Every message from the host (the payload of every request frame), one variant per
        /// endpoint.
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
        pub enum Request {
            $($(#[$doc])* $variant($req),)*
        }

        /// Every message from the controller (the payload of every reply frame): the reply of
        /// each endpoint under the same variant as its request. A frame that does not decode is
        /// answered with [`Reply::Plan`] ([`Status::BadFrame`], id 0).
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
        pub enum Reply {
            $(#[doc = concat!("The answer to [`Request::", stringify!($variant), "`].")]
            $variant($rep),)*
        }

        impl Request {
            /// The id the reply will echo.
            pub fn id(&self) -> u32 {
                match self {
                    $(Request::$variant(m) => m.id,)*
                }
            }

            /// The endpoint's name.
            pub fn name(&self) -> &'static str {
                match self {
                    $(Request::$variant(_) => $name,)*
                }
            }
        }

        impl Reply {
            /// The id of the request this answers.
            pub fn id(&self) -> u32 {
                match self {
                    $(Reply::$variant(m) => m.id,)*
                }
            }

            /// The endpoint's name.
            pub fn name(&self) -> &'static str {
                match self {
                    $(Reply::$variant(_) => $name,)*
                }
            }
        }

        $(
            #[doc = concat!("The `", $name, "` endpoint: [`", stringify!($req), "`] answered by [`",
                stringify!($rep), "`].")]
            #[derive(Clone, Copy, Debug, PartialEq, Eq)]
            pub struct $endpoint;

            impl Endpoint for $endpoint {
                type Request = $req;
                type Reply = $rep;
                const NAME: &'static str = $name;
                fn request(req: $req) -> Request {
                    Request::$variant(req)
                }
                fn reply(reply: Reply) -> Result<$rep, OtherReply> {
                    match reply {
                        Reply::$variant(r) => Ok(r),
                        #[allow(unreachable_patterns)]
                        other => Err(OtherReply::from(&other)),
                    }
                }
            }
        )*
    };
}

endpoints! {
    /// Plan (and apply) forces for a measured gap.
    Plan(PlanEndpoint, "plan"): PlanRequest => PlanReply;
    /// Describe the controller (nothing is commanded).
    Info(InfoEndpoint, "info"): InfoRequest => InfoReply;
    /// The gap measured after the last plan's forces were applied (the closed loop:
    /// [`crate::controller::residual`]).
    Measure(MeasureEndpoint, "measure"): MeasureRequest => MeasureReply;
}

impl Reply {
    /// The reply's status, where it has one (an info reply has none).
    pub fn status(&self) -> Option<Status> {
        match self {
            Reply::Plan(p) => Some(p.status),
            Reply::Info(_) => None,
            Reply::Measure(m) => Some(m.status),
        }
    }
}

/// A request for [`InfoReply`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub struct InfoRequest {
    /// Chosen by the sender, echoed in the reply.
    pub id: u32,
}

/// The controller's policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum PolicyInfo {
    /// No weights: greedy, every candidate LP-checked.
    Greedy,
    /// The int8 Q-network.
    QNet {
        /// Features code of the weight blob (0 = `paper`, 1 = `paper+delta`).
        features: u8,
        /// Hidden widths.
        hidden: (u16, u16),
    },
}

/// What a controller runs (the reply to [`Request::Info`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct InfoReply {
    /// The request's id.
    pub id: u32,
    /// Firmware version (major, minor, patch).
    pub version: (u16, u16, u16),
    /// Gap components of the plant.
    pub n: u16,
    /// Actuators of the plant.
    pub m: u8,
    /// Lower force bounds (lbf), one per actuator.
    pub lo: heapless::Vec<f32, M_MAX>,
    /// Upper force bounds (lbf), one per actuator.
    pub hi: heapless::Vec<f32, M_MAX>,
    /// The policy.
    pub policy: PolicyInfo,
    /// [`crate::model::blob::plant_fingerprint`] of the surrogate in the controller.
    pub plant: u64,
    /// [`crate::model::blob::weights_fingerprint`] of its weight blob (0 without weights).
    pub weights: u64,
    /// The plant fingerprint the weights record (0 without weights; equal to `plant`, or the
    /// controller would have refused to boot).
    pub weights_plant: u64,
}

/// The gap measured after a plan was applied.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct MeasureRequest {
    /// Chosen by the sender, echoed in the reply.
    pub id: u32,
    /// The id of the plan (the last one the controller applied) this measures.
    pub plan: u32,
    /// The measured gap (length n).
    pub psi: heapless::Vec<f32, N_MAX>,
}

/// What the measurement showed, and the re-plan without the actuators that did not act.
///
/// `status` is [`Status::Ok`] when the measurement was checked (flagged or not); any other
/// status zeroes every actuator (the safety rule). With flagged actuators the controller
/// re-plans from the measured gap without them (the flagged ones commanded to zero, their
/// delivered force estimated from the measurement stays in the base gap) and commands the
/// re-plan; `replan` is its reply (its `chosen` never contains a flagged actuator).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct MeasureReply {
    /// The request's id.
    pub id: u32,
    /// What happened.
    pub status: Status,
    /// Status-specific detail (an index), 0 when `Ok`.
    pub detail: u32,
    /// Actuators whose force error shows they did not act as commanded.
    pub flagged: heapless::Vec<u8, M_MAX>,
    /// Their estimated delivered force (lbf), one per entry of `flagged`.
    pub delivered: heapless::Vec<f32, M_MAX>,
    /// Estimated measurement noise (standard deviation per gap component).
    pub sigma: f32,
    /// Largest `|measured - predicted|` gap component.
    pub max_residual: f32,
    /// The re-plan, when actuators were flagged.
    pub replan: Option<PlanReply>,
}

impl MeasureReply {
    /// An error reply.
    pub fn error(id: u32, status: Status, detail: u32) -> MeasureReply {
        MeasureReply {
            id,
            status,
            detail,
            flagged: heapless::Vec::new(),
            delivered: heapless::Vec::new(),
            sigma: 0.0,
            max_residual: 0.0,
            replan: None,
        }
    }
}

/// Largest postcard encoding of a [`Request`].
pub const REQUEST_MAX_SIZE: usize = Request::POSTCARD_MAX_SIZE;
/// Largest postcard encoding of a [`Reply`].
pub const REPLY_MAX_SIZE: usize = Reply::POSTCARD_MAX_SIZE;

/// Why the chip last reset (the discriminants are the wire codes, [`ResetCause::code`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, MaxSize)]
#[repr(u8)]
pub enum ResetCause {
    /// No source says (a reset the image did not note and the chip does not flag).
    Unknown = 0,
    /// Power-on or brown-out: the supply came up and SRAM lost its content.
    PowerOn = 1,
    /// The reset pin (NRST), with no other flag: a reset button or a debugger.
    Pin = 2,
    /// The hardware watchdog expired: the image stopped feeding it (hung or too slow).
    Watchdog = 3,
    /// The image asked for the reset (`SCB::sys_reset`, AIRCR.SYSRESETREQ).
    Software = 4,
    /// A HardFault, a panic or a lockup ended the previous run.
    Fault = 5,
}

impl ResetCause {
    /// Every cause, in code order.
    pub const ALL: [ResetCause; 6] = [
        ResetCause::Unknown,
        ResetCause::PowerOn,
        ResetCause::Pin,
        ResetCause::Watchdog,
        ResetCause::Software,
        ResetCause::Fault,
    ];

    /// The one-byte code.
    pub const fn code(self) -> u8 {
        self as u8
    }

    /// The cause of a code, `None` for a code no cause has.
    pub fn from_code(code: u8) -> Option<ResetCause> {
        ResetCause::ALL.into_iter().find(|c| c.code() == code)
    }

    /// A short lower-case name (`"watchdog"`).
    pub const fn name(self) -> &'static str {
        match self {
            ResetCause::Unknown => "unknown",
            ResetCause::PowerOn => "power-on",
            ResetCause::Pin => "pin",
            ResetCause::Watchdog => "watchdog",
            ResetCause::Software => "software",
            ResetCause::Fault => "fault",
        }
    }
}

impl fmt::Display for ResetCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What the control tick does when the host's heartbeat stops.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum SafeAction {
    /// Every actuator holds its present force (a ramp stops where it is).
    Hold,
    /// Every actuator ramps to zero at the ramp rate.
    Release,
}

/// The actuation settings (only while every force is zero).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct ConfigureRequest {
    /// Ramp rate (lbf/s, `> 0`, at most the image's limit, [`crate::controller::actuation::Limits`]).
    pub ramp_lbf_s: f32,
    /// The heartbeat timeout (ms; 10 ticks to 60 s).
    pub heartbeat_ms: u32,
    /// The safe action on a lost heartbeat.
    pub on_loss: SafeAction,
}

/// The actuation state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum State {
    /// Every force zero, no plan waiting.
    Idle,
    /// Every force zero, a plan waiting for `apply`.
    Planned,
    /// Forces moving to their targets at the ramp rate.
    Ramping,
    /// Forces steady (some non-zero).
    Holding,
    /// The heartbeat was lost or the request loop hung: the safe action, latched.
    SafeStop,
    /// An actuator refused a command: every other one ramps to zero, latched.
    Faulted,
}

/// A latched fault.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum Fault {
    /// No request within the heartbeat timeout while a force was non-zero.
    HeartbeatLost,
    /// The request loop stopped coming back to its link (the watchdog resets it next).
    Hung,
    /// This actuator refused a command.
    Actuator(u8),
}

impl Fault {
    /// A one-number code for [`Status::Latched`]'s detail (1, 2, 16 + actuator).
    pub fn code(self) -> u32 {
        match self {
            Fault::HeartbeatLost => 1,
            Fault::Hung => 2,
            Fault::Actuator(j) => 16 + j as u32,
        }
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::HeartbeatLost => f.write_str("heartbeat lost"),
            Fault::Hung => f.write_str("request loop hung"),
            Fault::Actuator(j) => write!(f, "actuator {j} refused a command"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_sizes_are_reached_exactly() {
        // Envelope variant (1) + id: varint u32 (5) + stop: Spec (1 + 4 + 1) + check_top (1)
        // + beam (1) + swap (1) + swap_top (1) + lp_budget: Some (1 + 5) + deadline_us: Some
        // (1 + 5) + psi: varint 512 (2) + 2048 (a measure request: 1 + 5 + 5 + 2 + 2048 is
        // smaller).
        assert_eq!(
            REQUEST_MAX_SIZE,
            1 + 5 + 6 + 1 + 1 + 1 + 1 + 6 + 6 + 2 + 4 * N_MAX
        );
        assert_eq!(
            (
                REQUEST_MAX_SIZE,
                crate::wire::frame::max_frame_len(REQUEST_MAX_SIZE)
            ),
            (2078, 2092)
        );
        let psi = [1.0f32; N_MAX];
        let req = PlanRequest::new(u32::MAX, StopRule::Spec { mg: 0.01, max: 255 }, 255, &psi)
            .unwrap()
            .with_search(Search {
                check_top: 255,
                beam: 255,
                swap: Swap::Best,
                swap_top: 255,
                lp_budget: Some(u32::MAX),
                deadline_us: Some(u32::MAX),
            });
        let mut buf = [0u8; REQUEST_MAX_SIZE + 8];
        assert_eq!(
            postcard::to_slice(&Request::Plan(req), &mut buf)
                .unwrap()
                .len(),
            REQUEST_MAX_SIZE
        );
        // The largest reply is the measure reply: variant 1 + id 5 + status 1 + detail 5
        // + flagged 1 + 18 + delivered 1 + 72 + 2 f32 + Some (1) plan reply (no variant;
        // its search figures: lp_solves 5 + elapsed_us 5 + cut 1).
        let plan_max = 5 + 1 + 5 + 1 + M_MAX + 1 + 4 * M_MAX + 8 + 11;
        let measure_max = 1 + 5 + 1 + 5 + 1 + M_MAX + 1 + 4 * M_MAX + 8 + 1 + plan_max;
        assert_eq!(REPLY_MAX_SIZE, measure_max);
        // Then the info reply: variant 1 + id 5 + version 3 x 3 + n 3 + m 1 + two bounds
        // vectors (1 + 72 each) + policy (1 + 1 + 3 + 3) + three u64 varints (10).
        let info_max = 1 + 5 + 9 + 3 + 1 + 2 * (1 + 4 * M_MAX) + 8 + 30;
        let mut info = InfoReply {
            id: u32::MAX,
            version: (u16::MAX, u16::MAX, u16::MAX),
            n: u16::MAX,
            m: u8::MAX,
            lo: heapless::Vec::new(),
            hi: heapless::Vec::new(),
            policy: PolicyInfo::QNet {
                features: 255,
                hidden: (u16::MAX, u16::MAX),
            },
            plant: u64::MAX,
            weights: u64::MAX,
            weights_plant: u64::MAX,
        };
        for _ in 0..M_MAX {
            info.lo.push(-1000.0).unwrap();
            info.hi.push(1000.0).unwrap();
        }
        let mut buf = [0u8; REPLY_MAX_SIZE + 8];
        assert_eq!(
            postcard::to_slice(&Reply::Info(info), &mut buf)
                .unwrap()
                .len(),
            info_max
        );
        let mut rep = PlanReply::error(u32::MAX, Status::NoModel, u32::MAX);
        rep.lp_solves = u32::MAX;
        rep.elapsed_us = u32::MAX;
        rep.cut = SearchCut::Deadline;
        for _ in 0..M_MAX {
            rep.chosen.push(255).unwrap();
            rep.forces.push(-1000.0).unwrap();
        }
        let mut buf = [0u8; REPLY_MAX_SIZE + 8];
        assert_eq!(
            postcard::to_slice(&Reply::Plan(rep.clone()), &mut buf)
                .unwrap()
                .len(),
            1 + plan_max
        );
        let mut mr = MeasureReply::error(u32::MAX, Status::NoModel, u32::MAX);
        for _ in 0..M_MAX {
            mr.flagged.push(255).unwrap();
            mr.delivered.push(-1000.0).unwrap();
        }
        mr.replan = Some(rep);
        assert_eq!(
            postcard::to_slice(&Reply::Measure(mr), &mut buf)
                .unwrap()
                .len(),
            measure_max
        );
    }

    #[test]
    fn the_search_setting_crosses_the_wire_unchanged() {
        for cfg in [
            PlannerConfig::PLAIN,
            PlannerConfig::plain(true),
            PlannerConfig::SEARCH,
            PlannerConfig::SEARCH_LP_ONLY,
            PlannerConfig {
                lp_budget: Some(0),
                deadline_us: Some(1),
                ..PlannerConfig::SEARCH
            },
            PlannerConfig {
                deadline_us: Some(crate::plan::planner::DEADLINE_MAX_US),
                ..PlannerConfig::SEARCH
            },
        ] {
            let s = Search::try_from(cfg).unwrap();
            let req = PlanRequest::new(1, StopRule::Count(3), 0, &[0.5])
                .unwrap()
                .with_search(s);
            let mut buf = [0u8; REQUEST_MAX_SIZE];
            let bytes = postcard::to_slice(&Request::Plan(req), &mut buf).unwrap();
            let Ok(Request::Plan(back)) = postcard::from_bytes::<Request>(bytes) else {
                panic!("not a plan request");
            };
            assert_eq!(PlannerConfig::from(back.search), cfg);
        }
        // A budget of 0 (no solve beyond the plain episode) and no budget differ on the wire.
        let none = Search::plain(1);
        let zero = Search {
            lp_budget: Some(0),
            ..none
        };
        let mut a = [0u8; 16];
        let mut b = [0u8; 16];
        assert_ne!(
            postcard::to_slice(&none, &mut a).unwrap(),
            postcard::to_slice(&zero, &mut b).unwrap()
        );
        // What the wire cannot carry, or what is out of range, is refused by name.
        let bad = |c: PlannerConfig| Search::try_from(c).unwrap_err();
        assert_eq!(
            bad(PlannerConfig {
                exclude: 1,
                ..PlannerConfig::PLAIN
            }),
            ConfigError::NotOnTheWire
        );
        assert_eq!(
            bad(PlannerConfig {
                beam: 17,
                ..PlannerConfig::PLAIN
            }),
            ConfigError::Beam(17)
        );
        assert_eq!(
            bad(PlannerConfig {
                deadline_us: Some(u32::MAX as u64 + 1),
                ..PlannerConfig::PLAIN
            }),
            ConfigError::Deadline
        );
    }

    #[test]
    fn each_endpoint_pairs_its_request_and_reply_variants() {
        fn check<E: Endpoint>(req: E::Request, reply: Reply, index: u8)
        where
            E::Reply: PartialEq + fmt::Debug,
        {
            let env = E::request(req);
            assert_eq!(env.name(), E::NAME);
            assert_eq!(reply.name(), E::NAME);
            // The variant index is the first byte on both sides.
            let mut buf = [0u8; REQUEST_MAX_SIZE];
            assert_eq!(postcard::to_slice(&env, &mut buf).unwrap()[0], index);
            let mut buf = [0u8; REPLY_MAX_SIZE];
            assert_eq!(postcard::to_slice(&reply, &mut buf).unwrap()[0], index);
            assert!(E::reply(reply).is_ok());
        }
        let plan = PlanReply::error(4, Status::Ok, 0);
        let info = InfoReply {
            id: 5,
            version: (0, 1, 0),
            n: 2,
            m: 1,
            lo: heapless::Vec::new(),
            hi: heapless::Vec::new(),
            policy: PolicyInfo::Greedy,
            plant: 0,
            weights: 0,
            weights_plant: 0,
        };
        let measure = MeasureReply::error(6, Status::Ok, 0);
        let preq = PlanRequest::new(4, StopRule::Count(1), 0, &[0.0, 0.0]).unwrap();
        let mreq = MeasureRequest {
            id: 6,
            plan: 4,
            psi: heapless::Vec::new(),
        };
        check::<PlanEndpoint>(preq.clone(), Reply::Plan(plan.clone()), 0);
        check::<InfoEndpoint>(InfoRequest { id: 5 }, Reply::Info(info.clone()), 1);
        check::<MeasureEndpoint>(mreq.clone(), Reply::Measure(measure.clone()), 2);
        // Another endpoint's reply is named, with its status.
        let no_model = PlanReply::error(4, Status::NoModel, 0);
        assert_eq!(
            InfoEndpoint::reply(Reply::Plan(no_model.clone())),
            Err(OtherReply {
                endpoint: "plan",
                status: Some(Status::NoModel)
            })
        );
        assert_eq!(
            PlanEndpoint::reply(Reply::Info(info)),
            Err(OtherReply {
                endpoint: "info",
                status: None
            })
        );
        assert_eq!(
            MeasureEndpoint::reply(Reply::Plan(plan)),
            Err(OtherReply {
                endpoint: "plan",
                status: Some(Status::Ok)
            })
        );
        // Ids go through the envelopes.
        assert_eq!(PlanEndpoint::request(preq).id(), 4);
        assert_eq!(MeasureEndpoint::request(mreq).id(), 6);
        assert_eq!(Reply::Measure(measure).id(), 6);
    }

    #[test]
    fn the_cut_crosses_the_wire_unchanged() {
        for c in [None, Some(Cut::Budget), Some(Cut::Deadline)] {
            assert_eq!(Option::<Cut>::from(SearchCut::from(c)), c);
        }
    }

    #[test]
    fn too_long_psi_is_refused() {
        assert!(PlanRequest::new(0, StopRule::Count(1), 0, &[0.0; N_MAX + 1]).is_none());
    }
}
