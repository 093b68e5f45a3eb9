//! A trained network as a core placement policy ([`Policy<f64>`]): the scores are the Q-values
//! (SAPO-RL) or the predicted rewards (SAPO-ReEs) of the unchosen candidates, computed from the
//! core's projection state (and, with the `delta` features, the LP's current gap vector).
//! The episode ([`sapo_core::plan::episode::run_episode`]) takes the best, or LP-checks the top K.
//!
//! [`load_agent`] reads a checkpoint written by `sapo train`; [`evaluate`] runs the agent
//! greedily over a list of pairs and averages the metrics.

use std::path::Path;

use sapo_core::plan::episode::{run_episode, EpisodeWorkspace, StepContext};
use sapo_core::plan::policy::{Policy, PolicyError};
use sapo_core::M_MAX;

use super::checkpoint::{self, CheckpointMeta};
use super::env::{write_rows, StopRule};
use super::net::{Arch, StateBatch, Weights};
use super::RlError;
use crate::problem::{Metrics, Pair, Surrogate};

/// A trained network ready to place actuators.
#[derive(Clone, Debug)]
pub struct Agent {
    weights: Weights,
    check_top: u8,
    meta: Option<CheckpointMeta>,
    batch: StateBatch,
    row: Vec<f64>,
}

impl Agent {
    /// An agent from weights; `check_top` is its default top-K LP check (0 or 1 = none).
    pub fn new(weights: Weights, check_top: u8) -> Agent {
        let arch = *weights.arch();
        Agent {
            weights,
            check_top,
            meta: None,
            batch: StateBatch::new(arch.m),
            row: vec![0.0; arch.in_dim()],
        }
    }

    /// The architecture.
    pub fn arch(&self) -> &Arch {
        self.weights.arch()
    }

    /// The weights.
    pub fn weights(&self) -> &Weights {
        &self.weights
    }

    /// The checkpoint's sidecar, for a loaded agent.
    pub fn meta(&self) -> Option<&CheckpointMeta> {
        self.meta.as_ref()
    }

    /// Overrides the default top-K LP check.
    pub fn set_check_top(&mut self, k: u8) {
        self.check_top = k;
    }

    /// Checks that the agent was built for this plant size.
    pub fn check_plant(&self, n: usize, m: usize) -> Result<(), RlError> {
        let a = self.arch();
        if a.n != n || a.m != m {
            return Err(RlError::checkpoint(format!(
                "the agent was trained for n = {}, m = {}; the data has n = {n}, m = {m}",
                a.n, a.m
            )));
        }
        Ok(())
    }

    fn score(&mut self, ctx: &StepContext<'_, f64>, out: &mut [f64; M_MAX]) -> Result<(), RlError> {
        let state = ctx
            .state
            .ok_or_else(|| RlError::Config("the agent needs the projection state".into()))?;
        let a = *self.weights.arch();
        if ctx.plant.n() != a.n || ctx.plant.m() != a.m {
            return Err(RlError::Config(
                "plant size differs from the network's".into(),
            ));
        }
        self.batch.clear();
        let duals = a.features.duals().then(|| {
            let mut r = [0f32; M_MAX];
            let all = (1u32 << a.m) - 1;
            sapo_core::net::qpolicy::duals_feature(ctx.plant, ctx.lp, !ctx.chosen & all, &mut r);
            r
        });
        write_rows(
            ctx.plant,
            state,
            ctx.lp.delta(),
            ctx.chosen,
            a.m,
            a.features,
            &mut self.row,
            &mut self.batch,
            None,
            duals.as_ref(),
        )?;
        let s = self.weights.scores(&self.batch)?;
        for (o, &v) in out.iter_mut().zip(&s[0]) {
            *o = v as f64;
        }
        Ok(())
    }
}

impl Policy<f64> for Agent {
    fn needs_state(&self) -> bool {
        true
    }

    fn default_check_top(&self) -> u8 {
        self.check_top.max(1)
    }

    fn rank(
        &mut self,
        ctx: &StepContext<'_, f64>,
        scores: &mut [f64; M_MAX],
    ) -> Result<(), PolicyError> {
        let a = *self.weights.arch();
        if ctx.plant.n() != a.n {
            return Err(PolicyError::Mismatch("n"));
        }
        if ctx.plant.m() != a.m {
            return Err(PolicyError::Mismatch("m"));
        }
        if ctx.state.is_none() {
            return Err(PolicyError::NeedsState);
        }
        self.score(ctx, scores)
            .map_err(|_| PolicyError::Model("network forward pass failed"))
    }
}

/// Reads a checkpoint (`FILE` + `FILE.json`) as an agent; its default top-K check is the one it
/// was trained with.
pub fn load_agent(path: impl AsRef<Path>) -> Result<Agent, RlError> {
    let (weights, meta) = checkpoint::load(path.as_ref())?;
    let mut agent = Agent::new(weights, meta.check_top);
    agent.meta = Some(meta);
    Ok(agent)
}

/// Means over a set of pairs.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EvalSummary {
    /// Pairs evaluated.
    pub pairs: usize,
    /// Mean final max gap.
    pub mg: f64,
    /// Mean final RMS gap.
    pub rmsg: f64,
    /// Mean number of actuators used.
    pub count: f64,
    /// Fraction of pairs that met the spec (1 in count mode).
    pub met: f64,
}

/// Runs `agent` on every pair (greedy on its scores, top-`check_top` LP check; 0 = the agent's
/// default) and averages the metrics. An empty list gives zeros.
pub fn evaluate(
    agent: &Agent,
    surrogate: &Surrogate,
    pairs: &[&Pair],
    stop: StopRule,
    check_top: u8,
) -> Result<EvalSummary, RlError> {
    let plant = surrogate.plant()?;
    agent.check_plant(surrogate.n, surrogate.m)?;
    let mut agent = agent.clone();
    let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
    let mut s = EvalSummary {
        pairs: pairs.len(),
        ..Default::default()
    };
    if pairs.is_empty() {
        return Ok(s);
    }
    for p in pairs {
        let out = run_episode(
            &plant,
            &p.psi,
            stop.to_core(),
            &mut agent,
            check_top,
            &mut ws,
        )?;
        let delta = surrogate.apply(&p.psi, &out.forces[..surrogate.m]);
        let metrics = Metrics::of(&delta);
        s.mg += out.mg;
        s.rmsg += metrics.rmsg;
        s.count += out.set.len() as f64;
        s.met += if out.met { 1.0 } else { 0.0 };
    }
    let k = pairs.len() as f64;
    s.mg /= k;
    s.rmsg /= k;
    s.count /= k;
    s.met /= k;
    Ok(s)
}
