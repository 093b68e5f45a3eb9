//! The placement MDP of paper 3.3 on the core: one episode is one training pair, an action adds
//! one unchosen actuator, the LP (warm-started with [`LpSolver::add`]) gives `f(S + a)`, and the
//! reward is eq. 9,
//!
//! ```text
//! r_t = (f(S_t) - f(S_t + a_t)) / ||delta_{S_t}||_2,      delta_{S_0} = psi,
//! ```
//!
//! the max-gap reduction relative to the current gap's L2 norm (the paper's normalisation, which
//! the prototype found essential). The episode ends when `|S| = M`, or in spec mode as soon as
//! `f(S) <= spec` (at most M picks).
//!
//! The state the networks read is the core's [`ProjectionState`]: `U` and `psi` projected off
//! `span(U_S)`, L2-normalised, chosen columns zeroed. [`PlacementEnv::write_state`] lays it out
//! as a [`StateBatch`] entry: the `m` candidate columns, and the per-state context
//! `[psi_o,norm | delta_S / ||delta_S||_2]` (the second block with the `delta` features only).
//! [`PlacementEnv::write_snapshot`] rebuilds any state of any pair from a replay [`Snapshot`].

use sapo_core::lp::LpSolver;
use sapo_core::plan::episode::EpisodeWorkspace;
use sapo_core::plan::state::ProjectionState;
use sapo_core::plant::Plant;
use sapo_core::M_MAX;

use super::net::{Features, StateBatch};
use super::replay::{Snapshot, Transition};
use super::RlError;
use crate::problem::{Pair, Surrogate};

/// When an episode ends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StopRule {
    /// At most this many picks (M).
    pub max: usize,
    /// End as soon as the max gap is at or below this (paper 4.4).
    pub spec: Option<f64>,
}

impl StopRule {
    /// The core's stop rule.
    pub fn to_core(self) -> sapo_core::plan::episode::Stop<f64> {
        match self.spec {
            None => sapo_core::plan::episode::Stop::Count(self.max as u8),
            Some(mg) => sapo_core::plan::episode::Stop::Spec {
                mg,
                max: self.max as u8,
            },
        }
    }

    /// Whether a state with `k` picks and max gap `mg` is terminal.
    pub fn is_done(&self, k: usize, mg: f64) -> bool {
        k >= self.max || self.spec.is_some_and(|s| mg <= s)
    }
}

/// The result of one step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutcome {
    /// Reward of eq. 9.
    pub reward: f64,
    /// Whether the new state is terminal.
    pub done: bool,
    /// `f(S)` after the step.
    pub mg: f64,
}

/// L2 norm.
fn norm2(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

/// The MDP over a fixed list of pairs, on the core's episode workspace (warm-started LP and
/// projection state).
#[derive(Debug)]
pub struct PlacementEnv<'a> {
    surrogate: &'a Surrogate,
    plant: Plant<'a, f64>,
    pairs: &'a [Pair],
    stop: StopRule,
    features: Features,
    pair: usize,
    ws: Box<EpisodeWorkspace<f64>>,
    /// Scratch state for rebuilding snapshots.
    scratch: Box<ProjectionState<f64>>,
    delta: Vec<f64>,
    row: Vec<f64>,
    delta_norm: f64,
}

impl<'a> PlacementEnv<'a> {
    /// An environment over `pairs` (training pairings only).
    pub fn new(
        surrogate: &'a Surrogate,
        pairs: &'a [Pair],
        stop: StopRule,
        features: Features,
    ) -> Result<Self, RlError> {
        let plant = surrogate.plant()?;
        if pairs.is_empty() {
            return Err(RlError::Config("no training pairs".into()));
        }
        if stop.max == 0 || stop.max > surrogate.m || stop.max > M_MAX {
            return Err(RlError::Config(format!(
                "episode length {} must be in 1..={}",
                stop.max,
                surrogate.m.min(M_MAX)
            )));
        }
        for p in pairs {
            plant.check_psi(&p.psi)?;
        }
        Ok(PlacementEnv {
            surrogate,
            plant,
            pairs,
            stop,
            features,
            pair: 0,
            ws: Box::new(EpisodeWorkspace::new()),
            scratch: Box::new(ProjectionState::new()),
            delta: vec![0.0; surrogate.n],
            row: vec![0.0; features.blocks() * surrogate.n],
            delta_norm: 0.0,
        })
    }

    /// Gap components.
    pub fn n(&self) -> usize {
        self.surrogate.n
    }

    /// Candidate actuators.
    pub fn m(&self) -> usize {
        self.surrogate.m
    }

    /// Number of pairs.
    pub fn num_pairs(&self) -> usize {
        self.pairs.len()
    }

    /// The pairs.
    pub fn pairs(&self) -> &'a [Pair] {
        self.pairs
    }

    /// The plant.
    pub fn plant(&self) -> &Plant<'a, f64> {
        &self.plant
    }

    /// The stop rule.
    pub fn stop(&self) -> StopRule {
        self.stop
    }

    /// The pair of the current episode.
    pub fn pair(&self) -> usize {
        self.pair
    }

    /// Starts an episode on pair `pair`; returns whether it is already terminal (spec met
    /// without any actuator).
    pub fn reset(&mut self, pair: usize) -> Result<bool, RlError> {
        let p = self
            .pairs
            .get(pair)
            .ok_or_else(|| RlError::Config(format!("pair {pair} out of range")))?;
        self.pair = pair;
        self.ws.reset(&self.plant, &p.psi, true)?;
        self.delta_norm = norm2(self.ws.lp().delta());
        Ok(self.stop.is_done(0, self.ws.mg()))
    }

    /// Chosen set as a bit mask.
    pub fn chosen(&self) -> u32 {
        self.ws.chosen()
    }

    /// Number of picks so far.
    pub fn picks(&self) -> usize {
        self.ws.count()
    }

    /// `f(S)` of the current state.
    pub fn mg(&self) -> f64 {
        self.ws.mg()
    }

    /// The current gap vector.
    pub fn delta(&self) -> &[f64] {
        self.ws.lp().delta()
    }

    /// The current chosen actuators in pick order.
    pub fn set(&self) -> &[u8] {
        self.ws.lp().set()
    }

    /// The current state as a replay snapshot.
    pub fn snapshot(&self) -> Snapshot {
        let mut s = Snapshot {
            set: self.chosen(),
            forces: [0.0; M_MAX],
            duals: [0.0; M_MAX],
        };
        self.ws.lp().forces_full(&mut s.forces[..self.m()]);
        if self.features.duals() {
            s.duals = self.duals_feature();
        }
        s
    }

    /// The LP-duals feature of the current state (the controller's
    /// [`sapo_core::net::qpolicy::duals_feature`]).
    fn duals_feature(&self) -> [f32; M_MAX] {
        let mut r = [0f32; M_MAX];
        let all = (1u32 << self.m()) - 1;
        sapo_core::net::qpolicy::duals_feature(
            &self.plant,
            self.ws.lp(),
            !self.chosen() & all,
            &mut r,
        );
        r
    }

    /// Adds actuator `a` (must be unchosen).
    pub fn step(&mut self, a: usize) -> Result<StepOutcome, RlError> {
        if a >= self.m() || self.chosen() & (1 << a) != 0 {
            return Err(RlError::Config(format!(
                "actuator {a} is not a valid action"
            )));
        }
        let psi = &self.pairs[self.pair].psi;
        let before = self.ws.mg();
        let norm = self.delta_norm;
        let mg = self.ws.push(&self.plant, psi, a as u8)?;
        self.delta_norm = norm2(self.ws.lp().delta());
        // A zero gap cannot be improved further; 0/0 would otherwise poison the replay.
        let reward = if norm > 0.0 {
            (before - mg) / norm
        } else {
            0.0
        };
        Ok(StepOutcome {
            reward,
            done: self.stop.is_done(self.picks(), mg),
            mg,
        })
    }

    /// The reward eq. 9 would give for adding `a` now, without taking the step (one LP).
    pub fn peek_reward(&self, a: usize, lp: &mut LpSolver<f64>) -> Result<f64, RlError> {
        let psi = &self.pairs[self.pair].psi;
        lp.clone_from(self.ws.lp());
        lp.add(&self.plant, psi, a as u8)?;
        let norm = self.delta_norm;
        Ok(if norm > 0.0 {
            (self.ws.mg() - lp.mg()) / norm
        } else {
            0.0
        })
    }

    /// The LP's first-order gain of adding each actuator now, `|lambda^T u_e| h_e` from the
    /// active rows' multipliers ([`LpSolver::row_duals`]); 0 for chosen actuators.
    pub fn reduced_costs(&self) -> Vec<f64> {
        let mut g = vec![0.0; self.m()];
        self.ws.lp().first_order_gains(&self.plant, &mut g);
        let chosen = self.chosen();
        for (e, v) in g.iter_mut().enumerate() {
            if chosen & (1 << e) != 0 {
                *v = 0.0;
            }
        }
        g
    }

    /// Appends the current state to `batch` (`batch.rows` must be `m`).
    pub fn write_state(&mut self, batch: &mut StateBatch) -> Result<(), RlError> {
        let (m, features) = (self.m(), self.features);
        let duals = features.duals().then(|| self.duals_feature());
        let ws = &self.ws;
        write_rows(
            &self.plant,
            ws.state(),
            ws.lp().delta(),
            ws.chosen(),
            m,
            features,
            &mut self.row,
            batch,
            None,
            duals.as_ref(),
        )
    }

    /// Rebuilds the projection state of `set` for pair `pair` in the scratch state.
    fn rebuild(&mut self, pair: usize, set: u32) -> Result<(), RlError> {
        let p = self
            .pairs
            .get(pair)
            .ok_or_else(|| RlError::Config(format!("pair {pair} out of range")))?;
        self.scratch.reset(&self.plant, &p.psi)?;
        for e in 0..self.m() {
            if set & (1 << e) != 0 {
                self.scratch.push(&self.plant, e as u8)?;
            }
        }
        Ok(())
    }

    /// Appends a transition's state to `s` and its next state to `s2` (both `m` rows per
    /// state). The next state reuses the projection of the first (the extra actuators are
    /// pushed onto it); a terminal next state is never scored, so the state itself stands in
    /// for it, which keeps every state of `s2` with an unchosen actuator.
    pub fn write_transition(
        &mut self,
        t: &Transition,
        s: &mut StateBatch,
        s2: &mut StateBatch,
    ) -> Result<(), RlError> {
        let pair = t.pair as usize;
        let psi = &self
            .pairs
            .get(pair)
            .ok_or_else(|| RlError::Config(format!("pair {pair} out of range")))?
            .psi;
        let (m, features) = (self.m(), self.features);
        self.rebuild(pair, t.state.set)?;
        if features.delta() {
            self.plant.apply(psi, &t.state.forces[..m], &mut self.delta);
        }
        let duals = |snap: &Snapshot| features.duals().then_some(snap.duals);
        write_rows(
            &self.plant,
            &self.scratch,
            &self.delta,
            t.state.set,
            m,
            features,
            &mut self.row,
            s,
            None,
            duals(&t.state).as_ref(),
        )?;
        if t.done {
            let (n, cb) = (self.n(), features.context_blocks());
            let (ul, cl) = (s.u.len(), s.ctx.len());
            s2.u.extend_from_slice(&s.u[ul - m * n..]);
            s2.ctx.extend_from_slice(&s.ctx[cl - cb * n..]);
            s2.mask.extend_from_slice(&s.mask[s.mask.len() - m..]);
            if features.duals() {
                s2.r.extend_from_slice(&s.r[s.r.len() - m..]);
            }
            s2.b += 1;
            return Ok(());
        }
        if t.next.set & t.state.set != t.state.set {
            return Err(RlError::Config(
                "replay transition's next set does not contain its set".into(),
            ));
        }
        let extra = t.next.set & !t.state.set;
        for e in 0..m {
            if extra & (1 << e) != 0 {
                self.scratch.push(&self.plant, e as u8)?;
            }
        }
        if features.delta() {
            self.plant.apply(psi, &t.next.forces[..m], &mut self.delta);
        }
        write_rows(
            &self.plant,
            &self.scratch,
            &self.delta,
            t.next.set,
            m,
            features,
            &mut self.row,
            s2,
            None,
            duals(&t.next).as_ref(),
        )
    }

    /// Appends the state `snap` of pair `pair` to `batch`: all `m` rows, or only the row of
    /// `only` (the reward estimator's training rows, `batch.rows == 1`).
    pub fn write_snapshot(
        &mut self,
        pair: usize,
        snap: &Snapshot,
        only: Option<usize>,
        batch: &mut StateBatch,
    ) -> Result<(), RlError> {
        self.rebuild(pair, snap.set)?;
        if self.features.delta() {
            let psi = &self.pairs[pair].psi;
            self.plant
                .apply(psi, &snap.forces[..self.m()], &mut self.delta);
        }
        let (m, features) = (self.m(), self.features);
        write_rows(
            &self.plant,
            &self.scratch,
            &self.delta,
            snap.set,
            m,
            features,
            &mut self.row,
            batch,
            only,
            features.duals().then_some(snap.duals).as_ref(),
        )
    }
}

/// Lays out one state: candidate columns (zero when chosen), context, mask, and with the
/// `duals` features the LP-duals feature of each row (`duals`, required then). `row` has the
/// length of one full row (`features.blocks() x n`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn write_rows(
    plant: &Plant<f64>,
    proj: &ProjectionState<f64>,
    delta: &[f64],
    chosen: u32,
    m: usize,
    features: Features,
    row: &mut [f64],
    batch: &mut StateBatch,
    only: Option<usize>,
    duals: Option<&[f32; M_MAX]>,
) -> Result<(), RlError> {
    let n = proj.n();
    if features.duals() != duals.is_some() {
        return Err(RlError::Config(
            "the LP-duals feature is given exactly for the duals features".into(),
        ));
    }
    let want = if only.is_some() { 1 } else { m };
    if want != batch.rows || row.len() != features.blocks() * n {
        return Err(RlError::Config(format!(
            "state batch expects {} rows per state of {} values, got {want} rows of {}",
            batch.rows,
            features.blocks() * n,
            row.len()
        )));
    }
    let delta = features.delta().then(|| &delta[..n]);
    let rows = match only {
        Some(e) => e..e + 1,
        None => 0..m,
    };
    let first = rows.start;
    for e in rows {
        proj.features_row(plant, e, delta, row)?;
        batch.u.extend(row[..n].iter().map(|&x| x as f32));
        batch
            .mask
            .push(if chosen & (1 << e) == 0 { 1.0 } else { 0.0 });
        if let Some(r) = duals {
            batch.r.push(r[e]);
        }
        if e == first {
            // The context blocks are the same on every row.
            batch.ctx.extend(row[n..].iter().map(|&x| x as f32));
        }
    }
    batch.b += 1;
    Ok(())
}
