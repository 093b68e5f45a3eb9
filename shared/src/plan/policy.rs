//! Placement policies: what picks the next actuator.
//!
//! A [`Policy`] scores the unchosen candidates from a [`StepContext`]; the episode
//! ([`crate::plan::episode`]) takes the best, or, with `check_top = K > 1`, solves the LP for the `K`
//! best and keeps the one with the smallest max gap. Greedy (eq. 7 of the paper) is exactly that
//! with `K = m`: every candidate is LP-checked, so [`Greedy`] scores nothing and asks for all.
//!
//! Fixed layouts (`uniform`, `all`) are not sequential policies: [`uniform_layout`] and
//! [`all_layout`] give the sets, and [`crate::plan::episode::run_layout`] solves them.

use crate::lp::LpSolver;
use crate::plan::state::ProjectionState;
use crate::plant::Plant;
use crate::real::Real;
use crate::M_MAX;
use core::fmt;

/// Why a policy could not score the candidates.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum PolicyError {
    /// A score came out NaN or infinite.
    NonFiniteScore(u8),
    /// The policy needs the projection state but the episode did not provide it.
    NeedsState,
    /// The model does not match the plant (`what` disagrees).
    Mismatch(&'static str),
    /// The model failed for another reason.
    Model(&'static str),
}

impl fmt::Display for PolicyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            PolicyError::NonFiniteScore(e) => {
                write!(f, "policy: score of actuator {e} is not finite")
            }
            PolicyError::NeedsState => write!(f, "policy: projection state not available"),
            PolicyError::Mismatch(w) => write!(f, "policy: model does not match the plant ({w})"),
            PolicyError::Model(w) => write!(f, "policy: {w}"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for PolicyError {}

/// What a policy sees at one step (built by the episode and the planner; re-exported as
/// `crate::plan::episode::StepContext`).
#[derive(Debug)]
pub struct StepContext<'a, T: Real> {
    /// The plant.
    pub plant: &'a Plant<'a, T>,
    /// The measured gap.
    pub psi: &'a [T],
    /// The projection state, if the policy asked for it ([`Policy::needs_state`]).
    pub state: Option<&'a ProjectionState<T>>,
    /// The LP solution for the current set (its `delta()` is the current gap `delta_S`).
    pub lp: &'a LpSolver<T>,
    /// Bit `e` set for chosen actuators.
    pub chosen: u32,
    /// Number of actuators chosen so far.
    pub step: usize,
}

/// A sequential placement policy.
pub trait Policy<T: Real> {
    /// Whether [`Policy::rank`] reads [`StepContext::state`]; the episode maintains the
    /// projection state only when this is true.
    fn needs_state(&self) -> bool {
        false
    }

    /// How many of the best-scored candidates the episode should LP-check when the caller does
    /// not override it (1 = trust the scores; [`Greedy`] asks for all).
    fn default_check_top(&self) -> u8 {
        1
    }

    /// Whether the scores rank the candidates. [`Greedy`] scores nothing (its choice is the LP
    /// check of every candidate), so the planner ([`crate::plan::planner`]) LP-checks every candidate
    /// for it whatever `check_top` says, instead of taking equal scores in index order.
    fn ranks(&self) -> bool {
        true
    }

    /// Writes a score for every unchosen actuator into `scores[e]` (higher is better). Entries of
    /// chosen actuators are ignored.
    fn rank(
        &mut self,
        ctx: &StepContext<'_, T>,
        scores: &mut [T; M_MAX],
    ) -> Result<(), PolicyError>;
}

impl<T: Real, P: Policy<T> + ?Sized> Policy<T> for &mut P {
    fn needs_state(&self) -> bool {
        (**self).needs_state()
    }
    fn default_check_top(&self) -> u8 {
        (**self).default_check_top()
    }
    fn ranks(&self) -> bool {
        (**self).ranks()
    }
    fn rank(
        &mut self,
        ctx: &StepContext<'_, T>,
        scores: &mut [T; M_MAX],
    ) -> Result<(), PolicyError> {
        (**self).rank(ctx, scores)
    }
}

/// Greedy (eq. 7): every step adds the actuator with the largest MG reduction, by solving the
/// warm-started LP for each candidate. Ties go to the lower index.
#[derive(Clone, Copy, Debug, Default)]
pub struct Greedy;

impl<T: Real> Policy<T> for Greedy {
    fn default_check_top(&self) -> u8 {
        M_MAX as u8
    }
    fn ranks(&self) -> bool {
        false
    }
    fn rank(
        &mut self,
        _ctx: &StepContext<'_, T>,
        scores: &mut [T; M_MAX],
    ) -> Result<(), PolicyError> {
        // Equal scores: the LP check decides; ties keep the lower index.
        for s in scores.iter_mut() {
            *s = T::ZERO;
        }
        Ok(())
    }
}

/// Picks actuators in a fixed preference order (e.g. a layout learned offline).
#[derive(Clone, Copy, Debug)]
pub struct FixedOrder {
    order: [u8; M_MAX],
    len: usize,
}

impl FixedOrder {
    /// A policy that prefers `order[0]`, then `order[1]`, ... (unlisted actuators last).
    pub fn new(order: &[u8]) -> Self {
        let mut o = [0u8; M_MAX];
        let len = order.len().min(M_MAX);
        o[..len].copy_from_slice(&order[..len]);
        FixedOrder { order: o, len }
    }
}

impl<T: Real> Policy<T> for FixedOrder {
    fn rank(
        &mut self,
        _ctx: &StepContext<'_, T>,
        scores: &mut [T; M_MAX],
    ) -> Result<(), PolicyError> {
        for s in scores.iter_mut() {
            *s = T::from_f64(-1.0e9);
        }
        for (r, &e) in self.order[..self.len].iter().enumerate() {
            if let Some(s) = scores.get_mut(e as usize) {
                *s = T::from_f64((M_MAX - r) as f64);
            }
        }
        Ok(())
    }
}

/// `count` equally spaced actuators of `m`: `round(linspace(0, m - 1, count))`, the practice the
/// paper compares against (for m = 18, count = 10: {0,2,4,6,8,9,11,13,15,17}).
///
/// ```
/// let l = sapo_core::plan::policy::uniform_layout(18, 10);
/// assert_eq!(l.as_slice(), &[0, 2, 4, 6, 8, 9, 11, 13, 15, 17]);
/// ```
pub fn uniform_layout(m: usize, count: usize) -> heapless::Vec<u8, M_MAX> {
    let mut out = heapless::Vec::new();
    let m = m.min(M_MAX);
    let count = count.min(m);
    if count == 0 {
        return out;
    }
    if count == 1 {
        // linspace(0, m-1, 1) = [0]; the middle station is the more useful single choice, but
        // the definition is kept literal so the layouts nest like the practice they model.
        let _ = out.push(0);
        return out;
    }
    let span = (m - 1) as f64;
    for i in 0..count {
        let v = span * i as f64 / (count - 1) as f64;
        // Round half to even, as numpy does.
        let f = libm::floor(v);
        let frac = v - f;
        let r = if frac > 0.5 || (frac == 0.5 && (f as i64) % 2 == 1) {
            f + 1.0
        } else {
            f
        };
        let r = r as u8;
        if !out.contains(&r) {
            let _ = out.push(r);
        }
    }
    out
}

/// All `m` actuators.
pub fn all_layout(m: usize) -> heapless::Vec<u8, M_MAX> {
    (0..m.min(M_MAX) as u8).collect()
}
