//! The messages of the controller link: a plan request (the measured gap and how many
//! actuators to use) and its reply (the chosen actuators with their forces, or an error).
//!
//! Each message is one postcard-encoded struct inside one frame ([`crate::frame`]: CRC-32
//! trailer, COBS, `0x00` delimiter). The field order below *is* the wire format (postcard
//! encodes structs as their fields in order: integers as varints, `f32` as 4 little-endian
//! bytes, a `Vec` as a varint length then its items, an enum as a varint variant index then
//! its fields).
//!
//! Buffer sizes come from postcard's `MaxSize` ([`REQUEST_MAX_SIZE`], [`REPLY_MAX_SIZE`]) and
//! [`crate::frame::max_frame_len`], never from hand-counted numbers: at `N_MAX = 512` a request
//! is at most 2062 bytes and its frame 2075.
//!
//! ```
//! use sapo_core::msg::{PlanRequest, StopRule, REQUEST_MAX_SIZE};
//! use sapo_core::msg::SwapMode;
//! let req = PlanRequest::new(7, StopRule::Count(10), 3, &[0.1, -0.2]).unwrap();
//! let mut buf = [0u8; REQUEST_MAX_SIZE];
//! let bytes = postcard::to_slice(&req, &mut buf).unwrap();
//! // id 7, Count (variant 0) 10, check_top 3, beam 1, swap Off (0), swap_top all (0), no
//! // budget (0), no deadline (0), two f32.
//! assert_eq!(&bytes[..10], &[7, 0, 10, 3, 1, 0, 0, 0, 0, 2]);
//! assert_eq!(bytes.len(), 10 + 8);
//! // The planner's search: beam 4, best-improvement swaps over the top 5, 600 LP solves,
//! // 1500 ms.
//! let req = req.with_search(4, SwapMode::Best, 5, 600, 1500);
//! let bytes = postcard::to_slice(&req, &mut buf).unwrap();
//! assert_eq!(&bytes[3..11], &[3, 4, 2, 5, 0xd8, 0x04, 0xdc, 0x0b]);
//! ```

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

/// The planner's 1-swap local search ([`crate::planner::Swap`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum SwapMode {
    /// No local search.
    Off,
    /// First improving swap, repeated.
    First,
    /// Best improving swap of every pass, repeated.
    Best,
}

/// A request to plan (and apply) forces for one measured gap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, MaxSize)]
pub struct PlanRequest {
    /// Chosen by the sender, echoed in the reply.
    pub id: u32,
    /// The stop rule.
    pub stop: StopRule,
    /// LP-check the best `check_top` candidates of the policy at every node of the search (0 or
    /// 1 = take the policy's best; at most `K_MAX`). Greedy (no network) checks every one.
    pub check_top: u8,
    /// Beam width of the planner (`1..=16`; 1 = one episode).
    pub beam: u8,
    /// Local search after the construction.
    pub swap: SwapMode,
    /// Swap candidates LP-tried per actuator taken out, the policy's best first (0 = all).
    pub swap_top: u8,
    /// Most LP solves of the plan (0 = no limit; the plain policy's episode always completes).
    pub lp_budget: u32,
    /// Time allowed for the plan in ms (0 = the controller's own limit only; the shorter of the
    /// two applies). When it passes, the best complete set found so far is commanded.
    pub deadline_ms: u32,
    /// The measured gap vector `psi` (length n of the plant, interleaved `dy, dz`).
    pub psi: heapless::Vec<f32, N_MAX>,
}

impl PlanRequest {
    /// Builds a request for one episode (no search); `None` if `psi` is longer than
    /// [`N_MAX`].
    pub fn new(id: u32, stop: StopRule, check_top: u8, psi: &[f32]) -> Option<PlanRequest> {
        Some(PlanRequest {
            id,
            stop,
            check_top,
            beam: 1,
            swap: SwapMode::Off,
            swap_top: 0,
            lp_budget: 0,
            deadline_ms: 0,
            psi: heapless::Vec::from_slice(psi).ok()?,
        })
    }

    /// The same request with the planner's search settings.
    pub fn with_search(
        mut self,
        beam: u8,
        swap: SwapMode,
        swap_top: u8,
        lp_budget: u32,
        deadline_ms: u32,
    ) -> PlanRequest {
        self.beam = beam;
        self.swap = swap;
        self.swap_top = swap_top;
        self.lp_budget = lp_budget;
        self.deadline_ms = deadline_ms;
        self
    }
}

/// Why the planner's search stopped early.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum SearchCut {
    /// It finished (or there was no search).
    None,
    /// The LP budget was used up.
    Budget,
    /// The deadline passed.
    Deadline,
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
    /// The stop rule or `check_top` is out of range.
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

/// Largest postcard encoding of a [`PlanRequest`].
pub const REQUEST_MAX_SIZE: usize = PlanRequest::POSTCARD_MAX_SIZE;
/// Largest postcard encoding of a [`PlanReply`].
pub const REPLY_MAX_SIZE: usize = PlanReply::POSTCARD_MAX_SIZE;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_sizes_are_reached_exactly() {
        // id: varint u32 (5) + stop: Spec (1 + 4 + 1) + check_top (1) + beam (1) + swap (1) +
        // swap_top (1) + lp_budget (5) + deadline_ms (5) + psi: varint 512 (2) + 2048.
        assert_eq!(
            REQUEST_MAX_SIZE,
            5 + 6 + 1 + 1 + 1 + 1 + 5 + 5 + 2 + 4 * N_MAX
        );
        let psi = [1.0f32; N_MAX];
        let req = PlanRequest::new(u32::MAX, StopRule::Spec { mg: 0.01, max: 255 }, 255, &psi)
            .unwrap()
            .with_search(255, SwapMode::Best, 255, u32::MAX, u32::MAX);
        let mut buf = [0u8; REQUEST_MAX_SIZE + 8];
        assert_eq!(
            postcard::to_slice(&req, &mut buf).unwrap().len(),
            REQUEST_MAX_SIZE
        );
        // Reply: id 5 + status 1 + detail 5 + chosen 1 + 18 + forces 1 + 72 + 2 f32 +
        // lp_solves 5 + elapsed_us 5 + cut 1.
        assert_eq!(
            REPLY_MAX_SIZE,
            5 + 1 + 5 + 1 + M_MAX + 1 + 4 * M_MAX + 8 + 11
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
            postcard::to_slice(&rep, &mut buf).unwrap().len(),
            REPLY_MAX_SIZE
        );
    }

    #[test]
    fn too_long_psi_is_refused() {
        assert!(PlanRequest::new(0, StopRule::Count(1), 0, &[0.0; N_MAX + 1]).is_none());
    }
}
