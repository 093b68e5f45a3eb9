//! Periodic evaluation and checkpoint selection. Every evaluation runs the greedy (or top-K
//! checked) policy on the validation pairings, the data set's train pairs and its test pairs;
//! the validation figures alone select:
//!
//! - count mode: the best validation mean MG;
//! - spec mode (`mg_spec`): the fewest actuators on validation, then the best MG;
//! - `select_spec` (a count-mode agent that also serves spec mode): among the evaluations
//!   within `select_slack` of the best validation MG, the fewest actuators on validation in
//!   spec mode (`val_count`), then the lowest MG;
//! - `average_from`: the running mean of the weights of every evaluation from that episode on
//!   joins the candidates at the end (stochastic weight averaging, Izmailov et al. 2018).
//!
//! The test figures are reported, never used.

use std::time::Instant;

use crate::problem::{Pair, Surrogate};
use crate::rl::agent::{evaluate, Agent, EvalSummary};
use crate::rl::checkpoint::{EvalPoint, WeightAverage};
use crate::rl::env::StopRule;
use crate::rl::net::Weights;
use crate::rl::RlError;

use super::Progress;

/// Where a candidate of the checkpoint selection comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Origin {
    /// The weights at the evaluation after this many episodes and gradient updates (episode 0:
    /// during or at the end of pre-training).
    At {
        /// Episodes done.
        episode: usize,
        /// Gradient updates done, pre-training included.
        updates: usize,
    },
    /// The mean of the evaluated weights (`Hyper::average_from`).
    Average,
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Origin::At { episode, updates } => write!(f, "episode {episode} ({updates} updates)"),
            Origin::Average => write!(f, "the weight average"),
        }
    }
}

/// A candidate: `(spec count, MG, origin, weights)`.
type Candidate = (f64, f64, Origin, Weights);

/// Whether an evaluation `(count, mg)` is beaten or matched in both by one of `front`.
fn dominated(front: &[Candidate], count: f64, mg: f64) -> bool {
    front.iter().any(|(c, m, _, _)| *c <= count && *m <= mg)
}

/// Adds `(count, mg)` to the front unless it is dominated, dropping what it dominates.
fn offer(
    front: &mut Vec<Candidate>,
    count: f64,
    mg: f64,
    origin: Origin,
    w: &Weights,
) -> Result<(), RlError> {
    if !dominated(front, count, mg) {
        front.retain(|(c, m, _, _)| !(count <= *c && mg <= *m));
        front.push((count, mg, origin, w.frozen_copy()?));
    }
    Ok(())
}

/// `--select-spec`'s choice among evaluations `(spec count, MG)`: within `slack` of `best_mg`
/// (relative), the fewest actuators, then the lowest MG; `None` if none is within it.
pub fn select_within_slack(scores: &[(f64, f64)], best_mg: f64, slack: f64) -> Option<usize> {
    let limit = best_mg * (1.0 + slack);
    (0..scores.len())
        .filter(|&i| scores[i].1 <= limit)
        .min_by(|&a, &b| {
            scores[a]
                .0
                .total_cmp(&scores[b].0)
                .then(scores[a].1.total_cmp(&scores[b].1))
        })
}

/// What the evaluations run on.
pub(super) struct EvalSets<'a> {
    /// The plant.
    pub surrogate: &'a Surrogate,
    /// Validation pairings (they select).
    pub val: Vec<&'a Pair>,
    /// The data set's train pairs (reported).
    pub train: Vec<&'a Pair>,
    /// The data set's test pairs (reported, never used).
    pub test: Vec<&'a Pair>,
    /// The run's stop rule.
    pub stop: StopRule,
    /// Top-K LP check at evaluation.
    pub check_top: u8,
    /// A spec-mode run (selects on the validation count).
    pub spec_mode: bool,
    /// `Hyper::select_spec`.
    pub select_spec: Option<f64>,
    /// First episode whose evaluation joins the weight average (`Hyper::average_from`).
    pub average_start: Option<usize>,
    /// The run's start (the curves' training time excludes the evaluations).
    pub t0: Instant,
}

/// The checkpoint kept.
pub(super) struct Kept {
    /// Its weights.
    pub weights: Weights,
    /// Its validation MG.
    pub val_mg: f64,
    /// The episode of its evaluation (the last episode for the weight average).
    pub episode: usize,
    /// The gradient updates at its evaluation (the last for the weight average).
    pub updates: usize,
    /// The weight average's record, if the run averaged.
    pub average: Option<WeightAverage>,
    /// Every evaluation.
    pub history: Vec<EvalPoint>,
}

/// The evaluations of a run and the candidates they leave.
pub(super) struct Selector<'a> {
    sets: EvalSets<'a>,
    /// The best by the run's own rule: `(count, mg)` compared in that order (count 0 in count
    /// mode).
    best: Option<Candidate>,
    /// With `select_spec`: the evaluations no other one beats in both validation MG and spec
    /// count.
    front: Vec<Candidate>,
    history: Vec<EvalPoint>,
    /// Seconds spent evaluating.
    eval_clock: f64,
    /// The running mean of the evaluated weights: (mean, count, first episode).
    average: Option<(Weights, usize, usize)>,
    /// Updates at the last evaluation.
    last_updates: usize,
}

impl<'a> Selector<'a> {
    /// No evaluation yet.
    pub fn new(sets: EvalSets<'a>) -> Self {
        Selector {
            sets,
            best: None,
            front: Vec::new(),
            history: Vec::new(),
            eval_clock: 0.0,
            average: None,
            last_updates: 0,
        }
    }

    fn spec_rule(&self) -> Option<StopRule> {
        self.sets.select_spec.map(|x| StopRule {
            max: self.sets.surrogate.m,
            spec: Some(x),
        })
    }

    fn run(&self, agent: &Agent, pairs: &[&Pair], rule: StopRule) -> Result<EvalSummary, RlError> {
        evaluate(agent, self.sets.surrogate, pairs, rule, self.sets.check_top)
    }

    /// Whether `(count, mg)` beats the best so far by the run's own rule.
    fn improves(&self, count: f64, mg: f64) -> bool {
        self.best
            .as_ref()
            .is_none_or(|(bc, bm, _, _)| count < *bc || (count == *bc && mg < *bm))
    }

    /// Evaluates the weights after `episode` episodes and `updates` gradient updates, records
    /// the point and keeps them if they are a candidate; `settled` is false during
    /// pre-training (such weights do not join the weight average).
    pub fn evaluate(
        &mut self,
        episode: usize,
        updates: usize,
        settled: bool,
        w: &Weights,
        progress: &mut dyn Progress,
    ) -> Result<(), RlError> {
        self.last_updates = updates;
        let origin = Origin::At { episode, updates };
        let te0 = Instant::now();
        let agent = Agent::new(w.clone(), self.sets.check_top);
        let stop = self.sets.stop;
        let v = self.run(&agent, &self.sets.val, stop)?;
        let tr = self.run(&agent, &self.sets.train, stop)?;
        let te = self.run(&agent, &self.sets.test, stop)?;
        let val_count = match self.spec_rule() {
            Some(rule) => self.run(&agent, &self.sets.val, rule)?.count,
            None => f64::NAN,
        };
        self.eval_clock += te0.elapsed().as_secs_f64();
        if self.sets.select_spec.is_some() {
            offer(&mut self.front, val_count, v.mg, origin, w)?;
        }
        let point = EvalPoint {
            episode: episode as u64,
            train_mg: tr.mg,
            train_rmsg: tr.rmsg,
            val_mg: v.mg,
            val_rmsg: v.rmsg,
            updates: Some(updates as u64),
            test_mg: te.mg,
            test_rmsg: te.rmsg,
            test_count: te.count,
            // Training time: evaluations excluded (as the PPO curves count it).
            wall_s: self.sets.t0.elapsed().as_secs_f64() - self.eval_clock,
            val_count,
            steps: None,
            rollout_reward: None,
        };
        let count = if self.sets.spec_mode { v.count } else { 0.0 };
        let improved = self.improves(count, v.mg);
        if improved {
            self.best = Some((count, v.mg, origin, w.frozen_copy()?));
        }
        progress.eval(&point, improved);
        self.history.push(point);
        // The running mean of the evaluated weights from `average_start` on.
        if settled && self.sets.average_start.is_some_and(|s| episode >= s) {
            self.average = Some(match self.average.take() {
                None => (w.frozen_copy()?, 1, episode),
                Some((mean, k, from)) => (mean.blend(w, 1.0 / (k + 1) as f64)?, k + 1, from),
            });
        }
        Ok(())
    }

    /// Offers the weight average (validation only) and selects the checkpoint.
    pub fn finish(
        mut self,
        episodes: usize,
        slack: f64,
        progress: &mut dyn Progress,
    ) -> Result<Kept, RlError> {
        // The average joins the candidates like one more evaluation (validation only).
        let mut average_report = None;
        if let Some((mean, evaluations, from_episode)) = self.average.take() {
            let agent = Agent::new(mean.clone(), self.sets.check_top);
            let v = self.run(&agent, &self.sets.val, self.sets.stop)?;
            let val_count = match self.spec_rule() {
                Some(rule) => Some(self.run(&agent, &self.sets.val, rule)?.count),
                None => None,
            };
            let count = if self.sets.spec_mode { v.count } else { 0.0 };
            if self.improves(count, v.mg) {
                self.best = Some((count, v.mg, Origin::Average, mean.clone()));
            }
            if let Some(c) = val_count {
                offer(&mut self.front, c, v.mg, Origin::Average, &mean)?;
            }
            progress.message(&format!(
                "weight average of {evaluations} evaluations from episode {from_episode}: validation MG {:.5}{}",
                v.mg,
                val_count.map_or(String::new(), |c| format!(", {c:.2} spec actuators"))
            ));
            average_report = Some(WeightAverage {
                from_episode,
                evaluations,
                val_mg: v.mg,
                val_count,
                kept: false,
            });
        }
        let (mut best_val_count, mut best_val_mg, mut kept, mut weights) = self
            .best
            .ok_or_else(|| RlError::Config("no evaluation was run".into()))?;
        if let Some(x) = self.sets.select_spec {
            // Within the slack of the best validation MG, the fewest spec actuators, then the
            // lowest MG (the best-MG evaluation is on the front, so there is always one).
            let scores: Vec<(f64, f64)> = self.front.iter().map(|(c, m, _, _)| (*c, *m)).collect();
            if let Some(i) = select_within_slack(&scores, best_val_mg, slack) {
                let (c, m, e, w) = self.front.swap_remove(i);
                progress.message(&format!(
                    "--select-spec {x}: kept {e}, {c:.2} actuators on validation in spec mode, MG {m:.5} (best MG {best_val_mg:.5}, {kept})"
                ));
                (best_val_count, best_val_mg, kept, weights) = (c, m, e, w);
            }
        }
        if let Some(a) = &mut average_report {
            a.kept = kept == Origin::Average;
        }
        if self.sets.spec_mode {
            progress.message(&format!(
                "spec mode: the checkpoint kept has the fewest actuators on validation, {best_val_count:.2} on average (MG {best_val_mg:.5})"
            ));
        }
        Ok(Kept {
            weights,
            val_mg: best_val_mg,
            // The average holds the last evaluation, so its episode is the end of the run.
            episode: match kept {
                Origin::At { episode, .. } => episode,
                Origin::Average => episodes,
            },
            updates: match kept {
                Origin::At { updates, .. } => updates,
                Origin::Average => self.last_updates,
            },
            average: average_report,
            history: self.history,
        })
    }
}
