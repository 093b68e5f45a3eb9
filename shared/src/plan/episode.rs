//! One placement episode: from the measured gap `psi`, pick actuators one at a time with a
//! [`Policy`], re-solving the force LP after each pick (warm-started), until `|S| = M` or, in spec
//! mode, as soon as the max gap meets the specification (section 4.4 of the paper).
//!
//! ```text
//!   psi ──▶ state(S) ──▶ policy scores ──▶ top-K LP check ──▶ S + {e} ──▶ LP (warm) ──▶ ...
//! ```
//!
//! The same code runs on the controller (f32, int8 Q-network policy), in the desktop sim and on
//! the host (f64). The step-level API ([`EpisodeWorkspace::reset`], [`EpisodeWorkspace::step`],
//! [`EpisodeWorkspace::push`]) serves training, where the agent's choice and the environment's
//! step are separate; [`run_episode`] drives it for evaluation and control.
//!
//! **Note:** the workspace holds three LP solvers (current, trial, best) and the projection
//! state: about 50 KB for f32 with the default capacities. Put it in a `static` on the
//! controller, not on the stack.

use crate::lp::{LpError, LpSolver};
pub use crate::plan::policy::StepContext;
use crate::plan::policy::{Policy, PolicyError};
use crate::plan::state::{ProjectionState, StateError};
use crate::plant::{Plant, PlantError};
use crate::real::Real;
use crate::M_MAX;
use core::fmt;

/// When an episode ends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Stop<T> {
    /// After exactly this many actuators.
    Count(u8),
    /// As soon as the max gap is `<= mg`, with at most `max` actuators.
    Spec {
        /// The max-gap specification.
        mg: T,
        /// The cap on the number of actuators.
        max: u8,
    },
}

impl<T: Real> Stop<T> {
    /// The cap on `|S|`.
    pub fn cap(&self) -> u8 {
        match *self {
            Stop::Count(m) => m,
            Stop::Spec { max, .. } => max,
        }
    }

    /// Whether an episode at `count` actuators with max gap `mg` is over.
    pub fn done(&self, count: usize, mg: T) -> bool {
        match *self {
            Stop::Count(m) => count >= m as usize,
            Stop::Spec { mg: spec, max } => mg <= spec || count >= max as usize,
        }
    }

    pub(crate) fn check(&self, m: usize) -> Result<(), EpisodeError> {
        match *self {
            Stop::Count(c) if (c as usize) <= m => Ok(()),
            Stop::Spec { mg, max } if (max as usize) <= m && mg.is_finite() && mg >= T::ZERO => {
                Ok(())
            }
            _ => Err(EpisodeError::BadStop),
        }
    }
}

/// Why an episode failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum EpisodeError {
    /// The plant or the measurement was rejected.
    Plant(PlantError),
    /// The LP failed.
    Lp(LpError),
    /// The policy failed.
    Policy(PolicyError),
    /// The projection state rejected an update.
    State(StateError),
    /// The stop rule asks for more actuators than exist, or a non-finite or negative spec.
    BadStop,
    /// No unchosen actuator is left.
    NoCandidate,
}

impl fmt::Display for EpisodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            EpisodeError::Plant(e) => write!(f, "{e}"),
            EpisodeError::Lp(e) => write!(f, "{e}"),
            EpisodeError::Policy(e) => write!(f, "{e}"),
            EpisodeError::State(e) => write!(f, "{e}"),
            EpisodeError::BadStop => write!(f, "episode: invalid stop rule"),
            EpisodeError::NoCandidate => write!(f, "episode: no actuator left to choose"),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for EpisodeError {}

impl From<PlantError> for EpisodeError {
    fn from(e: PlantError) -> Self {
        EpisodeError::Plant(e)
    }
}
impl From<LpError> for EpisodeError {
    fn from(e: LpError) -> Self {
        EpisodeError::Lp(e)
    }
}
impl From<PolicyError> for EpisodeError {
    fn from(e: PolicyError) -> Self {
        EpisodeError::Policy(e)
    }
}
impl From<StateError> for EpisodeError {
    fn from(e: StateError) -> Self {
        EpisodeError::State(e)
    }
}

/// The result of an episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeOutcome<T> {
    /// Chosen actuators in pick order.
    pub set: heapless::Vec<u8, M_MAX>,
    /// Forces (lbf) by actuator index, zero for unused actuators (length m used).
    pub forces: [T; M_MAX],
    /// Final max gap.
    pub mg: T,
    /// Max gap before any pick (`trace[0]`) and after each pick.
    pub trace: heapless::Vec<T, { M_MAX + 1 }>,
    /// Whether a spec-mode episode met its spec (count mode: `true`).
    pub met: bool,
    /// LP solves taken.
    pub lp_solves: u32,
}

/// Fixed-size scratch for an episode: the LP solvers and the projection state.
#[derive(Clone, Debug)]
pub struct EpisodeWorkspace<T: Real> {
    lp: LpSolver<T>,
    trial: LpSolver<T>,
    best: LpSolver<T>,
    state: ProjectionState<T>,
    with_state: bool,
    chosen: u32,
    m: usize,
    lp_solves: u32,
    trace: heapless::Vec<T, { M_MAX + 1 }>,
}

impl<T: Real> Default for EpisodeWorkspace<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real> EpisodeWorkspace<T> {
    /// A fresh workspace.
    pub const fn new() -> Self {
        EpisodeWorkspace {
            lp: LpSolver::new(),
            trial: LpSolver::new(),
            best: LpSolver::new(),
            state: ProjectionState::new(),
            with_state: false,
            chosen: 0,
            m: 0,
            lp_solves: 0,
            trace: heapless::Vec::new(),
        }
    }

    /// Starts an episode at `S = {}` (maintaining the projection state if `with_state`).
    pub fn reset(
        &mut self,
        plant: &Plant<T>,
        psi: &[T],
        with_state: bool,
    ) -> Result<(), EpisodeError> {
        plant.check_psi(psi)?;
        self.lp.solve(plant, psi, &[])?;
        self.with_state = with_state;
        if with_state {
            self.state.reset(plant, psi)?;
        }
        self.chosen = 0;
        self.m = plant.m();
        self.lp_solves = 0;
        self.trace.clear();
        let _ = self.trace.push(self.lp.mg());
        Ok(())
    }

    /// The LP solution for the current set.
    pub fn lp(&self) -> &LpSolver<T> {
        &self.lp
    }

    /// The projection state (meaningful when reset `with_state`).
    pub fn state(&self) -> &ProjectionState<T> {
        &self.state
    }

    /// Bit mask of chosen actuators.
    pub fn chosen(&self) -> u32 {
        self.chosen
    }

    /// Number of chosen actuators.
    pub fn count(&self) -> usize {
        self.lp.set().len()
    }

    /// The current max gap `f(S)`.
    pub fn mg(&self) -> T {
        self.lp.mg()
    }

    /// LP solves since the last reset.
    pub fn lp_solves(&self) -> u32 {
        self.lp_solves
    }

    /// Adds `e` to `S`: warm-started LP, projection state update. Returns the new max gap.
    pub fn push(&mut self, plant: &Plant<T>, psi: &[T], e: u8) -> Result<T, EpisodeError> {
        if e as usize >= self.m || self.chosen & (1 << e) != 0 {
            return Err(EpisodeError::Lp(LpError::BadActuator(e)));
        }
        self.lp.add(plant, psi, e)?;
        self.lp_solves += 1;
        self.commit(plant, e)?;
        Ok(self.lp.mg())
    }

    fn commit(&mut self, plant: &Plant<T>, e: u8) -> Result<(), EpisodeError> {
        self.chosen |= 1 << e;
        if self.with_state {
            self.state.push(plant, e)?;
        }
        let _ = self.trace.push(self.lp.mg());
        Ok(())
    }

    /// The policy's scores for the current step (unchosen entries valid).
    pub fn scores<P: Policy<T> + ?Sized>(
        &self,
        plant: &Plant<T>,
        psi: &[T],
        policy: &mut P,
    ) -> Result<[T; M_MAX], EpisodeError> {
        if policy.needs_state() && !self.with_state {
            return Err(EpisodeError::Policy(PolicyError::NeedsState));
        }
        let ctx = StepContext {
            plant,
            psi,
            state: if self.with_state {
                Some(&self.state)
            } else {
                None
            },
            lp: &self.lp,
            chosen: self.chosen,
            step: self.count(),
        };
        let mut scores = [T::ZERO; M_MAX];
        policy.rank(&ctx, &mut scores)?;
        for e in 0..self.m {
            if self.chosen & (1 << e) == 0 && !scores[e].is_finite() {
                return Err(EpisodeError::Policy(PolicyError::NonFiniteScore(e as u8)));
            }
        }
        Ok(scores)
    }

    /// Chooses and applies the next actuator: the policy's best, or among its `check_top` best
    /// the one whose LP gives the smallest max gap (ties: the better score, then the lower
    /// index). Returns the chosen actuator.
    pub fn step<P: Policy<T> + ?Sized>(
        &mut self,
        plant: &Plant<T>,
        psi: &[T],
        policy: &mut P,
        check_top: u8,
    ) -> Result<u8, EpisodeError> {
        let scores = self.scores(plant, psi, policy)?;
        self.step_with_scores(plant, psi, &scores, check_top)
    }

    /// The second half of [`Self::step`]: chooses and applies the next actuator from scores
    /// the policy already gave for this step ([`Self::scores`]); callers that time the policy
    /// and the LP apart (the controller's statistics) call the two halves themselves.
    pub fn step_with_scores(
        &mut self,
        plant: &Plant<T>,
        psi: &[T],
        scores: &[T; M_MAX],
        check_top: u8,
    ) -> Result<u8, EpisodeError> {
        let mut order = [0u8; M_MAX];
        let mut len = 0;
        for e in 0..self.m {
            if self.chosen & (1 << e) == 0 {
                order[len] = e as u8;
                len += 1;
            }
        }
        if len == 0 {
            return Err(EpisodeError::NoCandidate);
        }
        // Stable sort by score, descending (insertion sort: len <= 18).
        for i in 1..len {
            let mut j = i;
            while j > 0 && scores[order[j] as usize] > scores[order[j - 1] as usize] {
                order.swap(j, j - 1);
                j -= 1;
            }
        }
        let k = (check_top.max(1) as usize).min(len);
        if k == 1 {
            let e = order[0];
            self.push(plant, psi, e)?;
            return Ok(e);
        }
        let mut best_e = u8::MAX;
        let mut best_mg = T::ZERO;
        for &e in &order[..k] {
            self.trial.clone_from(&self.lp);
            self.trial.add(plant, psi, e)?;
            self.lp_solves += 1;
            let mg = self.trial.mg();
            if best_e == u8::MAX || mg < best_mg {
                best_e = e;
                best_mg = mg;
                core::mem::swap(&mut self.best, &mut self.trial);
            }
        }
        core::mem::swap(&mut self.lp, &mut self.best);
        self.commit(plant, best_e)?;
        Ok(best_e)
    }

    /// The outcome of the episode so far.
    pub fn outcome(&self, met: bool) -> EpisodeOutcome<T> {
        let mut forces = [T::ZERO; M_MAX];
        self.lp.forces_full(&mut forces);
        EpisodeOutcome {
            set: self.lp.set().iter().copied().collect(),
            forces,
            mg: self.lp.mg(),
            trace: self.trace.clone(),
            met,
            lp_solves: self.lp_solves,
        }
    }
}

/// Runs a whole episode. `check_top = 0` uses the policy's default
/// ([`Policy::default_check_top`]: 1 for learned policies, all for [`crate::plan::policy::Greedy`]).
///
/// ```
/// use sapo_core::plan::episode::{run_episode, EpisodeWorkspace, Stop};
/// use sapo_core::plant::Plant;
/// use sapo_core::plan::policy::Greedy;
/// // Three gap components, three actuators, each moving one component.
/// let u = [1e-3, 0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0, 1e-3];
/// let plant = Plant::new(3, 3, &u, &[-1000.0; 3], &[1000.0; 3]).unwrap();
/// let psi = [0.5, -0.9, 0.2];
/// let mut ws = EpisodeWorkspace::<f64>::new();
/// let out = run_episode(&plant, &psi, Stop::Count(2), &mut Greedy, 0, &mut ws).unwrap();
/// assert_eq!(out.set.as_slice(), &[1, 0]); // the largest gap first
/// assert!((out.mg - 0.2).abs() < 1e-12);
/// ```
pub fn run_episode<T: Real, P: Policy<T> + ?Sized>(
    plant: &Plant<T>,
    psi: &[T],
    stop: Stop<T>,
    policy: &mut P,
    check_top: u8,
    ws: &mut EpisodeWorkspace<T>,
) -> Result<EpisodeOutcome<T>, EpisodeError> {
    stop.check(plant.m())?;
    let k = if check_top == 0 {
        policy.default_check_top()
    } else {
        check_top
    };
    ws.reset(plant, psi, policy.needs_state())?;
    while !stop.done(ws.count(), ws.mg()) {
        ws.step(plant, psi, policy, k)?;
    }
    let met = match stop {
        Stop::Count(_) => true,
        Stop::Spec { mg, .. } => ws.mg() <= mg,
    };
    Ok(ws.outcome(met))
}

/// Solves a fixed layout (uniform, all, a learned fixed set). In spec mode the layout is
/// produced per count by `layout(count)` and the smallest count meeting the spec is returned
/// (layouts need not nest, so each count is a cold solve).
pub fn run_layout<T: Real, F: FnMut(usize) -> heapless::Vec<u8, M_MAX>>(
    plant: &Plant<T>,
    psi: &[T],
    stop: Stop<T>,
    mut layout: F,
    ws: &mut EpisodeWorkspace<T>,
) -> Result<EpisodeOutcome<T>, EpisodeError> {
    stop.check(plant.m())?;
    ws.reset(plant, psi, false)?;
    let counts = match stop {
        Stop::Count(c) => c as usize..=c as usize,
        Stop::Spec { max, .. } => 0..=max as usize,
    };
    for c in counts {
        let set = layout(c);
        ws.lp.solve(plant, psi, &set)?;
        ws.lp_solves += 1;
        let _ = ws.trace.push(ws.lp.mg());
        if stop.done(c, ws.lp.mg()) {
            break;
        }
    }
    ws.chosen = ws.lp.set().iter().fold(0, |a, &e| a | (1 << e));
    let met = match stop {
        Stop::Count(_) => true,
        Stop::Spec { mg, .. } => ws.lp.mg() <= mg,
    };
    Ok(ws.outcome(met))
}
