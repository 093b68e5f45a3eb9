//! The planner: a search over actuator sets with the policy as ranker, under an LP-solve budget
//! and a deadline. It generalises the episode ([`crate::plan::episode`]): the episode is its beam of
//! width 1.
//!
//! ```text
//!   1. incumbent     the policy's plain episode (learned: K = 1; greedy: every candidate)
//!   2. beam (W, K)   each node's candidates ranked by the policy, the top K LP-solved warm from
//!                    the node, the W best sets (by MG after the LP) survive each step
//!   3. local search  1-swaps of the best set (out j, in e): S - {j} solved once, warm from S,
//!                    then every e warm from it in the policy's order; best or first improvement
//!                    until none improves; in spec mode also one actuator fewer
//! ```
//!
//! # Why
//! What costs is LP solves, and the LP, not the network, decides. A beam with every candidate
//! LP-solved (the LP-only beam, `W` > 1 with [`crate::plan::policy::Greedy`]) and a 1-swap local
//! search from greedy's set close most of the gap between greedy and the certified optimum on
//! the real data (`../shared/docs/planner.md`); the network's job is to say which candidates
//! are worth an LP (policy-guided search, as in game engines).
//!
//! # Contract
//! - **Same as the episode at W = 1.** With `beam = 1` and no swap the planner *is* the
//!   episode: the same sets, forces and MG bit for bit as [`crate::plan::episode::run_episode`] with
//!   the same `check_top` (asserted in the tests). Ties go to the better score, then the lower
//!   index, as there.
//! - **Anytime.** With a search (W > 1 or swap, or a budget or deadline on a K > 1 episode) the
//!   plain episode runs first and is the incumbent, so the result is never worse than the plain
//!   policy's (by MG; in spec mode: met before unmet, then fewer actuators, then MG). When the
//!   budget or the deadline ends the search, the best *complete* set found so far is returned
//!   and [`PlanOutcome::cut`] says why. The plain episode itself always completes within the
//!   budget; if the deadline passes before it has, the plan fails with
//!   [`PlannerError::Deadline`] (nothing complete to command).
//! - **Spec mode** returns the smallest set that meets the spec, the lowest MG among those: the
//!   beam ends at the first depth where a set meets it, and the local search then tries to meet
//!   it with one actuator fewer (every `S - {j}`, then 1-swaps of the best of them).
//! - **Deterministic.** No randomness; ties keep the earlier node (parents in beam order,
//!   candidates in score order, index order on equal scores).
//! - **Budget** counts every LP solve of the plan (the plain episode's included), **deadline**
//!   is checked before every LP solve and policy call of the search.
//!
//! **Note:** a beam node does not own an LP solver: it keeps the solution's
//! [`LpBasis`] (~170 bytes for f32) and the node is rebuilt from it ([`LpSolver::restore`],
//! `O(n k)`) when it is expanded, and the projection state is replayed from the node's pick
//! order (only the missing picks when the state already holds a prefix, as it does at W = 1).
//! The workspace is two LP solvers, one projection state and `2 BEAM_MAX` nodes: 20.5 KB for
//! f32 at the default capacities. Keep it in a `static` on the controller.

use crate::clock::Clock;
use crate::lp::{LpBasis, LpError, LpSolver};
use crate::plan::episode::{StepContext, Stop};
use crate::plan::policy::{Policy, PolicyError};
use crate::plan::state::{ProjectionState, StateError};
use crate::plant::{Plant, PlantError};
use crate::profile::{self, Phase as Work};
use crate::real::Real;
use crate::{K_MAX, M_MAX};
use core::fmt;
use postcard::experimental::max_size::MaxSize;
use serde::{Deserialize, Serialize};

/// Largest beam width.
pub const BEAM_MAX: usize = 16;
/// Longest deadline of a plan: one hour, in microseconds.
pub const DEADLINE_MAX_US: u64 = 3_600_000_000;
/// Children evaluated per depth at most (`BEAM_MAX` parents x `M_MAX` candidates), for the
/// duplicate check.
const SEEN_MAX: usize = BEAM_MAX * M_MAX;

/// The 1-swap local search after the construction. Also its wire form in a plan request
/// ([`crate::wire::msg::Search`]): the variant index is the byte.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
pub enum Swap {
    /// No local search.
    Off,
    /// Take the first improving swap (candidates in the policy's order), then start again.
    First,
    /// Try every swap, take the best improving one, repeat until none improves.
    Best,
}

/// How much to search: the one definition of the planner's setting. Its defaults are the
/// constants below ([`PlannerConfig::PLAIN`], [`PlannerConfig::SEARCH`],
/// [`PlannerConfig::SEARCH_LP_ONLY`]), its one validation [`PlannerConfig::check`] (with
/// [`PlannerConfig::check_for`] for what does not apply to a policy); a plan request carries it
/// as [`crate::wire::msg::Search`] and the host's command line spells it as `sapo::search_args`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlannerConfig {
    /// Beam width `W`, `1..=BEAM_MAX`.
    pub beam: u8,
    /// Candidates LP-checked per node, `0..=K_MAX`: `0` = the policy's default (learned
    /// policies 1, greedy all); values `>= m` check all. Ignored (all) for a policy whose
    /// scores do not rank ([`Policy::ranks`], greedy).
    pub check_top: u8,
    /// Local search.
    pub swap: Swap,
    /// Swap candidates LP-tried per actuator taken out, the policy's best first, `0..=M_MAX`:
    /// `0` = all. Needs a swap. Ignored (all) for a policy whose scores do not rank.
    pub swap_top: u8,
    /// Most LP solves of the whole plan (`None`: no limit). The plain episode always completes
    /// whatever the budget, so `Some(0)` is the plain policy with no extra solve.
    pub lp_budget: Option<u32>,
    /// Time allowed for the plan from its start, in microseconds of the [`Clock`],
    /// `1..=DEADLINE_MAX_US` (`None`: no limit).
    pub deadline_us: Option<u64>,
    /// Actuators the plan may not use (bit `j`), e.g. those the closed loop found dead. The
    /// stop rule's count must fit the others.
    pub exclude: u32,
}

impl PlannerConfig {
    /// The plain policy: one episode, the policy's own `check_top`, no search.
    pub const PLAIN: PlannerConfig = PlannerConfig {
        beam: 1,
        check_top: 0,
        swap: Swap::Off,
        swap_top: 0,
        lp_budget: None,
        deadline_us: None,
        exclude: 0,
    };

    /// The default search of the controller, the sim, `sapo demo` and `sapo eval --search`:
    /// a beam of 4 with the policy's top 3 candidates LP-checked per node, then best-improvement
    /// 1-swaps over the policy's top 4 candidates per actuator taken out, at most 300 LP solves.
    /// Chosen on the real data's 54 *training* pairs (never the test pairs) with the committed
    /// agents, under the controller's 2 s budget: trying every swap candidate and no budget was
    /// 0.8 % (M = 10) and 2 % (M = 5) better there but took up to 835 LP solves (3.4 s at 168
    /// MHz on the worst test pair); the top 4 and the budget keep the worst case near 300.
    pub const SEARCH: PlannerConfig = PlannerConfig {
        beam: 4,
        check_top: 3,
        swap: Swap::Best,
        swap_top: 4,
        lp_budget: Some(300),
        deadline_us: None,
        exclude: 0,
    };

    /// The default search for a policy whose scores do not rank (greedy, the controller
    /// without a network): no beam (greedy's beam checks every candidate of every node, which
    /// a 300-solve budget does not cover), first-improvement swaps, at most 300 LP solves.
    /// Chosen on the 54 training pairs like [`PlannerConfig::SEARCH`]: better than best
    /// improvement under the same budget at M = 10 and M = 5.
    pub const SEARCH_LP_ONLY: PlannerConfig = PlannerConfig {
        beam: 1,
        check_top: 0,
        swap: Swap::First,
        swap_top: 0,
        lp_budget: Some(300),
        deadline_us: None,
        exclude: 0,
    };

    /// The default search for a policy: [`PlannerConfig::SEARCH`] if its scores rank,
    /// [`PlannerConfig::SEARCH_LP_ONLY`] otherwise ([`Policy::ranks`]).
    pub const fn search(ranks: bool) -> PlannerConfig {
        if ranks {
            Self::SEARCH
        } else {
            Self::SEARCH_LP_ONLY
        }
    }

    /// The plain policy as the command lines and the sim run it: [`PlannerConfig::PLAIN`] with
    /// the policy's single best candidate (`check_top = 1`) if its scores rank, whatever top-K
    /// a trained agent records; greedy (every candidate) otherwise.
    pub const fn plain(ranks: bool) -> PlannerConfig {
        PlannerConfig {
            check_top: if ranks { 1 } else { 0 },
            ..Self::PLAIN
        }
    }

    /// Checks every range of the setting (the one place they are checked: the planner, the
    /// controller's requests and the command lines all come here), first failure reported.
    pub const fn check(&self) -> Result<(), ConfigError> {
        if self.check_top as usize > K_MAX {
            return Err(ConfigError::CheckTop(self.check_top));
        }
        if self.beam == 0 || self.beam as usize > BEAM_MAX {
            return Err(ConfigError::Beam(self.beam));
        }
        if self.swap_top as usize > M_MAX {
            return Err(ConfigError::SwapTop(self.swap_top));
        }
        if self.swap_top > 0 && matches!(self.swap, Swap::Off) {
            return Err(ConfigError::SwapTopWithoutSwap);
        }
        if let Some(d) = self.deadline_us {
            if d == 0 || d > DEADLINE_MAX_US {
                return Err(ConfigError::Deadline);
            }
        }
        Ok(())
    }

    /// [`PlannerConfig::check`], and for a policy whose scores do not rank (`!ranks`: greedy,
    /// which LP-checks every candidate) refuses `check_top` and `swap_top`, which would be
    /// ignored: a setting is honoured or refused.
    pub const fn check_for(&self, ranks: bool) -> Result<(), ConfigError> {
        if let Err(e) = self.check() {
            return Err(e);
        }
        if !ranks && self.check_top > 0 {
            return Err(ConfigError::CheckTopNeedsRanking);
        }
        if !ranks && self.swap_top > 0 {
            return Err(ConfigError::SwapTopNeedsRanking);
        }
        Ok(())
    }

    /// Whether this configuration searches beyond one episode (and so starts from the plain
    /// policy's incumbent).
    fn searches(&self) -> bool {
        self.beam > 1 || self.swap != Swap::Off
    }
}

/// A planner setting out of range ([`PlannerConfig::check`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ConfigError {
    /// `check_top` is above `K_MAX`.
    CheckTop(u8),
    /// The beam width is outside `1..=BEAM_MAX`.
    Beam(u8),
    /// `swap_top` is above `M_MAX`.
    SwapTop(u8),
    /// `swap_top` is set but there is no swap.
    SwapTopWithoutSwap,
    /// The deadline is zero or longer than `DEADLINE_MAX_US` microseconds. (No payload: an
    /// 8-byte one would make every planner `Result` on the controller's stack 8-aligned.)
    Deadline,
    /// `check_top` is set for a policy whose scores do not rank (greedy checks every candidate).
    CheckTopNeedsRanking,
    /// `swap_top` is set for a policy whose scores do not rank (greedy tries every candidate).
    SwapTopNeedsRanking,
    /// The stop rule's count does not fit the actuators left after the excluded ones.
    TooManyExcluded,
    /// A request cannot carry this setting (excluded actuators, the controller's own).
    NotOnTheWire,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            ConfigError::CheckTop(k) => write!(f, "check_top {k}: at most {K_MAX}"),
            ConfigError::Beam(w) => write!(f, "beam {w}: the beam width must be 1..={BEAM_MAX}"),
            ConfigError::SwapTop(k) => write!(f, "swap_top {k}: at most {M_MAX}"),
            ConfigError::SwapTopWithoutSwap => write!(f, "swap_top needs a swap"),
            ConfigError::Deadline => write!(
                f,
                "the deadline must be positive and at most one hour ({DEADLINE_MAX_US} us)"
            ),
            ConfigError::CheckTopNeedsRanking => write!(
                f,
                "check_top does not apply to a policy that does not rank its candidates (greedy LP-checks every one)"
            ),
            ConfigError::SwapTopNeedsRanking => write!(
                f,
                "swap_top does not apply to a policy that does not rank its candidates (greedy tries every one)"
            ),
            ConfigError::TooManyExcluded => {
                write!(f, "more actuators asked for than are not excluded")
            }
            ConfigError::NotOnTheWire => {
                write!(f, "excluded actuators are the controller's own, not a request's")
            }
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for ConfigError {}

/// Why the search stopped early.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cut {
    /// The LP-solve budget was used up.
    Budget,
    /// The deadline passed.
    Deadline,
}

/// Which phase found the returned set.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// The plain policy's episode.
    Plain,
    /// The beam construction (with W = 1 and K > 1: the top-K episode).
    Beam,
    /// The local search.
    Swap,
}

/// Why a plan failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum PlannerError {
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
    /// A setting is out of range (which one).
    Config(ConfigError),
    /// No unchosen actuator is left.
    NoCandidate,
    /// The deadline passed before the plain policy's episode was complete (actuators placed).
    Deadline(u8),
}

impl fmt::Display for PlannerError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            PlannerError::Plant(e) => write!(f, "{e}"),
            PlannerError::Lp(e) => write!(f, "{e}"),
            PlannerError::Policy(e) => write!(f, "{e}"),
            PlannerError::State(e) => write!(f, "{e}"),
            PlannerError::BadStop => write!(f, "planner: invalid stop rule"),
            PlannerError::Config(e) => write!(f, "planner: {e}"),
            PlannerError::NoCandidate => write!(f, "planner: no actuator left to choose"),
            PlannerError::Deadline(k) => write!(
                f,
                "planner: deadline passed with {k} actuators placed by the plain policy"
            ),
        }
    }
}

#[cfg(feature = "std")]
impl std::error::Error for PlannerError {}

impl From<ConfigError> for PlannerError {
    fn from(e: ConfigError) -> Self {
        PlannerError::Config(e)
    }
}
impl From<PlantError> for PlannerError {
    fn from(e: PlantError) -> Self {
        PlannerError::Plant(e)
    }
}
impl From<LpError> for PlannerError {
    fn from(e: LpError) -> Self {
        PlannerError::Lp(e)
    }
}
impl From<PolicyError> for PlannerError {
    fn from(e: PolicyError) -> Self {
        PlannerError::Policy(e)
    }
}
impl From<StateError> for PlannerError {
    fn from(e: StateError) -> Self {
        PlannerError::State(e)
    }
}

/// The result of a plan.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanOutcome<T> {
    /// The chosen actuators (pick order; after a swap the swapped-in one is last).
    pub set: heapless::Vec<u8, M_MAX>,
    /// Forces (lbf) by actuator index, zero for unused actuators (length m used).
    pub forces: [T; M_MAX],
    /// The max gap of the set.
    pub mg: T,
    /// Whether a spec-mode plan met its spec (count mode: `true`).
    pub met: bool,
    /// The plain policy's max gap, when the search ran beside it.
    pub plain_mg: Option<T>,
    /// Which phase found the set.
    pub found_by: Phase,
    /// Why the search stopped early (`None`: it finished).
    pub cut: Option<Cut>,
    /// LP solves of the whole plan.
    pub lp_solves: u32,
    /// Policy evaluations (one per expanded node or swap base).
    pub policy_calls: u32,
    /// Clock ticks spent in the policy.
    pub policy_ticks: u64,
}

/// A set and its LP solution.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Node<T> {
    basis: LpBasis<T>,
    mg: T,
    mask: u32,
}

impl<T: Real> Node<T> {
    fn of(lp: &LpSolver<T>) -> Option<Self> {
        let basis = lp.basis()?;
        let mask = lp.set().iter().fold(0u32, |a, &e| a | (1 << e));
        Some(Node {
            basis,
            mg: lp.mg(),
            mask,
        })
    }

    fn count(&self) -> usize {
        self.basis.set().len()
    }
}

/// Fixed-size scratch for the planner.
#[derive(Clone, Debug)]
pub struct PlannerWorkspace<T: Real> {
    /// The node being expanded (or the swap base `S - {j}`).
    lp: LpSolver<T>,
    /// A child of it.
    trial: LpSolver<T>,
    state: ProjectionState<T>,
    /// The picks `state` holds, in order (valid while `state_valid`).
    state_order: heapless::Vec<u8, M_MAX>,
    state_valid: bool,
    beam: heapless::Vec<Node<T>, BEAM_MAX>,
    next: heapless::Vec<Node<T>, BEAM_MAX>,
    seen: heapless::Vec<u32, SEEN_MAX>,
}

impl<T: Real> Default for PlannerWorkspace<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real> PlannerWorkspace<T> {
    /// A fresh workspace (all zero: a `static` of it costs no flash).
    pub const fn new() -> Self {
        PlannerWorkspace {
            lp: LpSolver::new(),
            trial: LpSolver::new(),
            state: ProjectionState::new(),
            state_order: heapless::Vec::new(),
            state_valid: false,
            beam: heapless::Vec::new(),
            next: heapless::Vec::new(),
            seen: heapless::Vec::new(),
        }
    }
}

/// The running plan: the problem, the limits and the counters.
struct Run<'p, 'c, T: Real, P: ?Sized, C: ?Sized> {
    plant: &'p Plant<'p, T>,
    psi: &'p [T],
    stop: Stop<T>,
    policy: &'c mut P,
    clock: &'c mut C,
    with_state: bool,
    /// Whether the policy's scores rank (else every candidate is LP-checked).
    ranks: bool,
    /// Actuators never chosen.
    exclude: u32,
    /// Swap candidates tried per actuator taken out (`0`: all).
    swap_top: usize,
    budget: Option<u32>,
    deadline: Option<u64>,
    cut: Option<Cut>,
    lp_solves: u32,
    policy_calls: u32,
    policy_ticks: u64,
}

/// Whether `a` is a strictly better plan than `b` under `stop`: lower MG; in spec mode met
/// before unmet, then fewer actuators, then lower MG.
fn better<T: Real>(stop: Stop<T>, a: &Node<T>, b: &Node<T>) -> bool {
    match stop {
        Stop::Count(_) => a.mg < b.mg,
        Stop::Spec { mg, .. } => {
            let (am, bm) = (a.mg <= mg, b.mg <= mg);
            if am != bm {
                return am;
            }
            if am && a.count() != b.count() {
                return a.count() < b.count();
            }
            a.mg < b.mg
        }
    }
}

/// Whether `a` improves on `b` by more than round-off (the local search's acceptance test, so
/// that it cannot chase noise).
fn improves<T: Real>(a: T, b: T) -> bool {
    a < b - b * T::EPSILON * T::from_f64(64.0)
}

impl<T: Real, P: Policy<T> + ?Sized, C: Clock + ?Sized> Run<'_, '_, T, P, C> {
    /// May the search solve one more LP (or call the policy once more)? Records the cut.
    fn may_continue(&mut self) -> bool {
        if self.cut.is_some() {
            return false;
        }
        if let Some(b) = self.budget {
            if self.lp_solves >= b {
                self.cut = Some(Cut::Budget);
                return false;
            }
        }
        if let Some(d) = self.deadline {
            if self.clock.now() >= d {
                self.cut = Some(Cut::Deadline);
                return false;
            }
        }
        true
    }

    /// Makes `ws.state` the projection state of `order` (replaying only the missing picks when
    /// it holds a prefix of it).
    fn ensure_state(
        &mut self,
        ws: &mut PlannerWorkspace<T>,
        order: &[u8],
    ) -> Result<(), PlannerError> {
        if !self.with_state {
            return Ok(());
        }
        let _p = profile::span(Work::State);
        let have = ws.state_order.len();
        let prefix = ws.state_valid && have <= order.len() && ws.state_order[..] == order[..have];
        if !prefix {
            ws.state.reset(self.plant, self.psi)?;
            ws.state_order.clear();
            ws.state_valid = true;
        }
        for &e in &order[ws.state_order.len()..] {
            ws.state.push(self.plant, e)?;
            // At most m <= M_MAX picks.
            let _ = ws.state_order.push(e);
        }
        Ok(())
    }

    /// The policy's candidates of the set in `ws.lp` (its state made current), best first
    /// (stable: equal scores keep index order). Returns the number of candidates.
    fn ranked(
        &mut self,
        ws: &mut PlannerWorkspace<T>,
        order: &mut [u8; M_MAX],
    ) -> Result<usize, PlannerError> {
        let m = self.plant.m();
        let mut set = [0u8; M_MAX];
        let k = ws.lp.set().len();
        set[..k].copy_from_slice(ws.lp.set());
        let chosen = set[..k].iter().fold(0u32, |a, &e| a | (1 << e));
        let mut len = 0;
        for e in 0..m {
            if (chosen | self.exclude) & (1 << e) == 0 {
                order[len] = e as u8;
                len += 1;
            }
        }
        if len == 0 || !self.ranks {
            return Ok(len);
        }
        self.ensure_state(ws, &set[..k])?;
        let ctx = StepContext {
            plant: self.plant,
            psi: self.psi,
            state: if self.with_state {
                Some(&ws.state)
            } else {
                None
            },
            lp: &ws.lp,
            chosen,
            step: k,
        };
        let mut scores = [T::ZERO; M_MAX];
        let t0 = self.clock.now();
        {
            let _p = profile::span(Work::PolicyOther);
            self.policy.rank(&ctx, &mut scores)?;
        }
        self.policy_ticks += self.clock.now().saturating_sub(t0);
        self.policy_calls += 1;
        for &e in &order[..len] {
            if !scores[e as usize].is_finite() {
                return Err(PolicyError::NonFiniteScore(e).into());
            }
        }
        // Stable sort by score, descending (insertion sort: len <= 18).
        for i in 1..len {
            let mut j = i;
            while j > 0 && scores[order[j] as usize] > scores[order[j - 1] as usize] {
                order.swap(j, j - 1);
                j -= 1;
            }
        }
        Ok(len)
    }

    /// Inserts `node` into `list` (sorted by MG, at most `w` long; equal MG keeps the earlier).
    fn keep_best(list: &mut heapless::Vec<Node<T>, BEAM_MAX>, node: Node<T>, w: usize) {
        let pos = list
            .iter()
            .position(|n| node.mg < n.mg)
            .unwrap_or(list.len());
        if pos >= w {
            return;
        }
        if list.len() >= w {
            list.pop();
        }
        // There is room now (len < w <= BEAM_MAX).
        let _ = list.insert(pos, node);
    }

    /// The beam construction from the empty set. `limited`: the budget and deadline may cut it
    /// (`Ok(None)`); otherwise (the incumbent) only the deadline can, as an error.
    fn construct(
        &mut self,
        ws: &mut PlannerWorkspace<T>,
        w: usize,
        k: usize,
        limited: bool,
    ) -> Result<Option<Node<T>>, PlannerError> {
        ws.lp.solve(self.plant, self.psi, &[])?;
        ws.beam.clear();
        let root = Node::of(&ws.lp).ok_or(PlannerError::Lp(LpError::NotSolved))?;
        let _ = ws.beam.push(root);
        let mut depth = 0usize;
        loop {
            let Some(first) = ws.beam.first().copied() else {
                return Err(PlannerError::NoCandidate);
            };
            if self.stop.done(depth, first.mg) {
                return Ok(Some(first));
            }
            ws.next.clear();
            ws.seen.clear();
            for p in 0..ws.beam.len() {
                let parent = ws.beam[p];
                if limited && !self.may_continue() {
                    return Ok(None);
                }
                if !limited {
                    if let Some(d) = self.deadline {
                        if self.clock.now() >= d {
                            return Err(PlannerError::Deadline(depth as u8));
                        }
                    }
                }
                ws.lp.restore(self.plant, self.psi, &parent.basis)?;
                let mut order = [0u8; M_MAX];
                let len = self.ranked(ws, &mut order)?;
                let kk = if self.ranks { k.min(len) } else { len };
                for &e in &order[..kk] {
                    let mask = parent.mask | (1 << e);
                    if ws.seen.contains(&mask) {
                        continue;
                    }
                    let _ = ws.seen.push(mask);
                    if limited && !self.may_continue() {
                        return Ok(None);
                    }
                    ws.trial.clone_from(&ws.lp);
                    ws.trial.add(self.plant, self.psi, e)?;
                    self.lp_solves += 1;
                    let child = Node {
                        basis: ws
                            .trial
                            .basis()
                            .ok_or(PlannerError::Lp(LpError::NotSolved))?,
                        mg: ws.trial.mg(),
                        mask,
                    };
                    Self::keep_best(&mut ws.next, child, w);
                }
            }
            if ws.next.is_empty() {
                // Every actuator not excluded is in the set (spec mode with a cap above them).
                return Ok(Some(first));
            }
            core::mem::swap(&mut ws.beam, &mut ws.next);
            depth += 1;
        }
    }

    /// Solves `S - {j}` (the `j`-th member of `node`'s set) into `ws.lp`, warm from `node`'s
    /// forces. Returns `false` when the search was cut first.
    fn solve_without(
        &mut self,
        ws: &mut PlannerWorkspace<T>,
        node: &Node<T>,
        j: usize,
    ) -> Result<bool, PlannerError> {
        if !self.may_continue() {
            return Ok(false);
        }
        ws.lp.restore(self.plant, self.psi, &node.basis)?;
        ws.lp.remove(self.plant, self.psi, j)?;
        self.lp_solves += 1;
        Ok(true)
    }

    /// The order in which members of `node`'s set are tried out: smallest |force| first (the
    /// least used actuator is the likeliest to be worth replacing), ties by position.
    fn out_order(&mut self, ws: &mut PlannerWorkspace<T>, node: &Node<T>) -> [u8; M_MAX] {
        let k = node.count();
        let mut mag = [T::ZERO; M_MAX];
        if ws.trial.restore(self.plant, self.psi, &node.basis).is_ok() {
            for (j, m) in mag.iter_mut().enumerate().take(k) {
                *m = ws.trial.force(j).abs();
            }
        }
        let mut order = [0u8; M_MAX];
        for (j, o) in order.iter_mut().enumerate().take(k) {
            *o = j as u8;
        }
        for i in 1..k {
            let mut j = i;
            while j > 0 && mag[order[j] as usize] < mag[order[j - 1] as usize] {
                order.swap(j, j - 1);
                j -= 1;
            }
        }
        order
    }

    /// 1-swap local search from `start` (same size). Stops when no swap improves, when the
    /// search is cut, or (with `goal`) as soon as the max gap is `<= goal`.
    fn improve(
        &mut self,
        ws: &mut PlannerWorkspace<T>,
        start: Node<T>,
        mode: Swap,
        goal: Option<T>,
    ) -> Result<Node<T>, PlannerError> {
        let m = self.plant.m();
        let mut best = start;
        if best.count() == 0 || best.count() >= m {
            return Ok(best);
        }
        loop {
            if let Some(g) = goal {
                if best.mg <= g {
                    return Ok(best);
                }
            }
            let base = best;
            let mut pass_best: Option<Node<T>> = None;
            let outs = self.out_order(ws, &base);
            'outs: for &j in &outs[..base.count()] {
                if !self.solve_without(ws, &base, j as usize)? {
                    break 'outs;
                }
                let out_bit = 1u32 << base.basis.set()[j as usize];
                if !self.may_continue() {
                    break 'outs;
                }
                let mut order = [0u8; M_MAX];
                let len = self.ranked(ws, &mut order)?;
                let limit = if self.ranks && self.swap_top > 0 {
                    self.swap_top
                } else {
                    M_MAX
                };
                let mut tried = 0;
                for &e in &order[..len] {
                    let mask = (base.mask & !out_bit) | (1 << e);
                    if mask == base.mask {
                        continue; // e is the actuator just taken out
                    }
                    if tried >= limit {
                        break;
                    }
                    tried += 1;
                    if !self.may_continue() {
                        break 'outs;
                    }
                    ws.trial.clone_from(&ws.lp);
                    ws.trial.add(self.plant, self.psi, e)?;
                    self.lp_solves += 1;
                    let mg = ws.trial.mg();
                    let target = pass_best.as_ref().map_or(best.mg, |n| n.mg);
                    if improves(mg, target) {
                        let node = Node {
                            basis: ws
                                .trial
                                .basis()
                                .ok_or(PlannerError::Lp(LpError::NotSolved))?,
                            mg,
                            mask,
                        };
                        let reached = goal.is_some_and(|g| mg <= g);
                        if mode == Swap::First || reached {
                            pass_best = Some(node);
                            break 'outs;
                        }
                        pass_best = Some(node);
                    }
                }
            }
            match pass_best {
                Some(n) => best = n,
                None => return Ok(best),
            }
            if self.cut.is_some() {
                return Ok(best);
            }
        }
    }

    /// Spec mode: with `start` meeting the spec, tries to meet it with one actuator fewer,
    /// repeatedly: every `S - {j}`, then 1-swaps of the best of them until one meets it.
    fn fewer(
        &mut self,
        ws: &mut PlannerWorkspace<T>,
        start: Node<T>,
        spec: T,
        mode: Swap,
    ) -> Result<Node<T>, PlannerError> {
        let mut best = start;
        while best.mg <= spec && best.count() > 0 {
            let outs = self.out_order(ws, &best);
            let mut drop_best: Option<Node<T>> = None;
            let mut met = None;
            for &j in &outs[..best.count()] {
                if !self.solve_without(ws, &best, j as usize)? {
                    return Ok(best);
                }
                let node = Node::of(&ws.lp).ok_or(PlannerError::Lp(LpError::NotSolved))?;
                if node.mg <= spec {
                    met = Some(node);
                    break;
                }
                if drop_best.as_ref().is_none_or(|d| node.mg < d.mg) {
                    drop_best = Some(node);
                }
            }
            if let Some(n) = met {
                best = n;
                continue;
            }
            let Some(d) = drop_best else {
                return Ok(best);
            };
            let repaired = self.improve(ws, d, mode, Some(spec))?;
            if repaired.mg <= spec {
                best = repaired;
            } else {
                return Ok(best);
            }
        }
        Ok(best)
    }
}

/// Plans a set and its forces for the measured gap `psi`.
///
/// ```
/// use sapo_core::clock::NoClock;
/// use sapo_core::plan::episode::Stop;
/// use sapo_core::plant::Plant;
/// use sapo_core::plan::planner::{plan, PlannerConfig, PlannerWorkspace, Swap};
/// use sapo_core::plan::policy::Greedy;
/// // Three gap components, three actuators, each moving one component.
/// let u = [1e-3, 0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0, 1e-3];
/// let plant = Plant::new(3, 3, &u, &[-1000.0; 3], &[1000.0; 3]).unwrap();
/// let psi = [0.5, -0.9, 0.2];
/// let mut ws = PlannerWorkspace::<f64>::new();
/// let cfg = PlannerConfig { beam: 2, swap: Swap::Best, ..PlannerConfig::PLAIN };
/// let out = plan(&plant, &psi, Stop::Count(2), &cfg, &mut Greedy, &mut NoClock, &mut ws).unwrap();
/// assert_eq!(out.set.as_slice(), &[1, 0]);
/// assert!((out.mg - 0.2).abs() < 1e-12);
/// assert_eq!(out.cut, None);
/// ```
pub fn plan<T: Real, P: Policy<T> + ?Sized, C: Clock + ?Sized>(
    plant: &Plant<T>,
    psi: &[T],
    stop: Stop<T>,
    cfg: &PlannerConfig,
    policy: &mut P,
    clock: &mut C,
    ws: &mut PlannerWorkspace<T>,
) -> Result<PlanOutcome<T>, PlannerError> {
    let _p = profile::span(Work::Planner);
    cfg.check()?;
    stop.check(plant.m()).map_err(|_| PlannerError::BadStop)?;
    let all = if plant.m() >= 32 {
        u32::MAX
    } else {
        (1u32 << plant.m()) - 1
    };
    let available = plant.m() - (cfg.exclude & all).count_ones() as usize;
    if matches!(stop, Stop::Count(c) if c as usize > available) {
        return Err(ConfigError::TooManyExcluded.into());
    }
    plant.check_psi(psi)?;
    let m = plant.m();
    let t0 = clock.now();
    let deadline = cfg
        .deadline_us
        .map(|us| t0.saturating_add(us.saturating_mul(clock.ticks_per_us())));
    let ranks = policy.ranks();
    let with_state = policy.needs_state();
    let clamp = |k: u8| (k as usize).clamp(1, m.max(1));
    let k_plain = if ranks {
        clamp(policy.default_check_top())
    } else {
        m
    };
    let k = if !ranks {
        m
    } else if cfg.check_top == 0 {
        k_plain
    } else {
        clamp(cfg.check_top)
    };
    ws.state_valid = false;
    ws.state_order.clear();
    let mut run = Run {
        plant,
        psi,
        stop,
        policy,
        clock,
        with_state,
        ranks,
        swap_top: cfg.swap_top as usize,
        exclude: cfg.exclude,
        budget: cfg.lp_budget,
        deadline,
        cut: None,
        lp_solves: 0,
        policy_calls: 0,
        policy_ticks: 0,
    };
    let w = cfg.beam as usize;
    let limits = cfg.lp_budget.is_some() || cfg.deadline_us.is_some();
    let one_episode = !(cfg.searches() || (k != k_plain && limits));
    let (mut best, mut found_by, plain_mg) = if one_episode {
        // The planner is the episode (plain or top-K): no incumbent beside it.
        let node = run
            .construct(ws, 1, k, false)?
            .ok_or(PlannerError::NoCandidate)?;
        let phase = if k == k_plain {
            Phase::Plain
        } else {
            Phase::Beam
        };
        (node, phase, None)
    } else {
        let inc = run
            .construct(ws, 1, k_plain, false)?
            .ok_or(PlannerError::NoCandidate)?;
        let mut best = inc;
        let mut found_by = Phase::Plain;
        // With K = 1 a beam never branches: it would repeat the incumbent.
        if (w > 1 && k > 1) || k != k_plain {
            if let Some(b) = run.construct(ws, w, k, true)? {
                // Kept only when better, also at W = 1 without a swap (the top-K episode under
                // a budget or deadline): the plain episode stays the incumbent, so a search is
                // never worse than the plain policy.
                if better(stop, &b, &best) {
                    best = b;
                    found_by = Phase::Beam;
                }
            }
        }
        (best, found_by, Some(inc.mg))
    };
    if cfg.swap != Swap::Off {
        let improved = match stop {
            Stop::Spec { mg: spec, .. } if best.mg <= spec => {
                let fewer = run.fewer(ws, best, spec, cfg.swap)?;
                run.improve(ws, fewer, cfg.swap, None)?
            }
            _ => run.improve(ws, best, cfg.swap, None)?,
        };
        if better(stop, &improved, &best) {
            best = improved;
            found_by = Phase::Swap;
        }
    }
    ws.lp.restore(plant, psi, &best.basis)?;
    let mut forces = [T::ZERO; M_MAX];
    ws.lp.forces_full(&mut forces);
    let met = match stop {
        Stop::Count(_) => true,
        Stop::Spec { mg, .. } => ws.lp.mg() <= mg,
    };
    Ok(PlanOutcome {
        set: ws.lp.set().iter().copied().collect(),
        forces,
        mg: ws.lp.mg(),
        met,
        plain_mg,
        found_by,
        cut: run.cut,
        lp_solves: run.lp_solves,
        policy_calls: run.policy_calls,
        policy_ticks: run.policy_ticks,
    })
}
