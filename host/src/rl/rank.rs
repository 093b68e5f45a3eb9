//! Ranking quality, the figure a planner depends on: along the certified optimal set of each
//! pairing, walked in greedy order from the empty set, how often the ranker's top 1 / 3 / 6
//! unchosen candidates contain
//!
//! - **any**: an unchosen member of the optimal set (any of them completes to the optimum), and
//! - **next**: the member the greedy-order walk takes next (a stricter, order-dependent figure;
//!   greedy's own ranking has next = any by construction, since the walk is greedy's order).
//!
//! Rankers: the agent's scores (its f32 network, the weights the controller's int8 copy is
//! exported from) and, as a reference, one-step greedy (eq. 7: candidates by the LP's
//! `f(S + e)`, one LP each) and the LP duals' reduced costs `|lambda^T u_e| h_e` (the
//! first-order gain of adding `e`, one pass over `U`). States are the walk's, not the ranker's own trajectory, so every
//! ranker is judged on the same states.

use sapo_core::lp::LpSolver;
use serde::Serialize;

use super::env::{PlacementEnv, StopRule};
use super::net::{StateBatch, Weights};
use super::RlError;
use crate::problem::{Pair, Surrogate};

/// The top-k cut-offs reported.
pub const TOP: [usize; 3] = [1, 3, 6];

/// Recall of one ranker.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Recall {
    /// Fraction of states whose top 1 / 3 / 6 hold an unchosen optimal member.
    pub any: [f64; 3],
    /// Fraction of states whose top 1 / 3 / 6 hold the greedy-order walk's next member.
    pub next: [f64; 3],
}

/// The report over a set of pairings.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RankReport {
    /// Pairings walked.
    pub pairings: usize,
    /// States (decision steps) judged.
    pub states: usize,
    /// The agent's ranking.
    pub agent: Recall,
    /// One-step greedy's ranking (reference).
    pub greedy: Recall,
    /// The LP duals' ranking: reduced cost `|lambda^T u_e| h_e` (reference, one pass over U).
    pub duals: Recall,
    /// Mean final MG of greedy's own episodes on the pairings.
    pub greedy_mg: f64,
    /// Mean final MG of the duals' own episodes (each step adds the candidate of largest
    /// reduced cost; one LP per step).
    pub duals_mg: f64,
}

/// Mean actuator counts in spec mode (stop at the first `f(S) <= spec`, at most `m`) on a set
/// of pairings, for the plain agent and the two references.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct SpecCounts {
    /// The spec (inches).
    pub spec: f64,
    /// The agent's plain policy.
    pub agent: f64,
    /// One-step greedy.
    pub greedy: f64,
    /// The duals' ranking (largest reduced cost each step).
    pub duals: f64,
}

/// Greedy's and the duals' own episode from the start of `pair` under the env's stop rule;
/// returns the final MG and the number of actuators.
fn reference_episode(
    env: &mut PlacementEnv<'_>,
    pair: usize,
    duals: bool,
    lp: &mut LpSolver<f64>,
) -> Result<(f64, usize), RlError> {
    let m = env.m();
    let mut done = env.reset(pair)?;
    while !done {
        let chosen = env.chosen();
        let score = if duals {
            env.reduced_costs()
        } else {
            let mut g = vec![f64::NEG_INFINITY; m];
            for (e, ge) in g.iter_mut().enumerate() {
                if chosen & (1 << e) == 0 {
                    *ge = env.peek_reward(e, lp)?;
                }
            }
            g
        };
        let Some(&a) = order(&score, chosen).first() else {
            break;
        };
        done = env.step(a)?.done;
    }
    Ok((env.mg(), env.picks()))
}

/// The spec-mode counts of `agent`, greedy and the duals on `pairs` (spec `spec`, at most `m`
/// actuators).
pub fn spec_counts(
    agent: &super::Agent,
    surrogate: &Surrogate,
    pairs: &[Pair],
    spec: f64,
) -> Result<SpecCounts, RlError> {
    let stop = StopRule {
        max: surrogate.m,
        spec: Some(spec),
    };
    let refs: Vec<&Pair> = pairs.iter().collect();
    let a = super::agent::evaluate(agent, surrogate, &refs, stop, 1)?;
    let mut env = PlacementEnv::new(surrogate, pairs, stop, agent.arch().features)?;
    let mut lp = Box::new(LpSolver::<f64>::new());
    let mut out = SpecCounts {
        spec,
        agent: a.count,
        ..Default::default()
    };
    for pair in 0..pairs.len() {
        out.greedy += reference_episode(&mut env, pair, false, &mut lp)?.1 as f64;
        out.duals += reference_episode(&mut env, pair, true, &mut lp)?.1 as f64;
    }
    let k = pairs.len().max(1) as f64;
    out.greedy /= k;
    out.duals /= k;
    Ok(out)
}

/// Candidates of `scores` (unchosen only, `chosen` mask) by decreasing score, ties by index.
fn order(scores: &[f64], chosen: u32) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..scores.len())
        .filter(|&e| chosen & (1 << e) == 0)
        .collect();
    idx.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]).then(a.cmp(&b)));
    idx
}

fn tally(acc: &mut Recall, ranked: &[usize], remaining: u32, next: usize) {
    for (k, &top) in TOP.iter().enumerate() {
        let head = &ranked[..top.min(ranked.len())];
        if head.iter().any(|&e| remaining & (1 << e) != 0) {
            acc.any[k] += 1.0;
        }
        if head.contains(&next) {
            acc.next[k] += 1.0;
        }
    }
}

/// The report for `weights` on `pairs` whose optimal sets are `sets` (same order).
pub fn rank_quality(
    weights: &Weights,
    surrogate: &Surrogate,
    pairs: &[Pair],
    sets: &[Vec<u8>],
    stop: StopRule,
) -> Result<RankReport, RlError> {
    if pairs.len() != sets.len() {
        return Err(RlError::Config(format!(
            "{} pairings but {} optimal sets",
            pairs.len(),
            sets.len()
        )));
    }
    let arch = *weights.arch();
    let mut env = PlacementEnv::new(surrogate, pairs, stop, arch.features)?;
    let m = env.m();
    let mut rep = RankReport {
        pairings: pairs.len(),
        ..Default::default()
    };
    let mut batch = StateBatch::new(m);
    let mut lp = Box::new(LpSolver::<f64>::new());
    for (pair, set) in sets.iter().enumerate() {
        let walk = super::demos::greedy_order(&mut env, pair, set)?;
        let optimal = set.iter().fold(0u32, |a, &e| a | (1 << e));
        if env.reset(pair)? {
            continue;
        }
        for &next in &walk {
            let chosen = env.chosen();
            let remaining = optimal & !chosen;
            batch.clear();
            env.write_state(&mut batch)?;
            let scores = weights.scores(&batch)?;
            let s: Vec<f64> = scores[0].iter().map(|&v| v as f64).collect();
            tally(&mut rep.agent, &order(&s, chosen), remaining, next as usize);
            let mut g = vec![f64::NEG_INFINITY; m];
            for (e, ge) in g.iter_mut().enumerate() {
                if chosen & (1 << e) == 0 {
                    *ge = env.peek_reward(e, &mut lp)?;
                }
            }
            tally(
                &mut rep.greedy,
                &order(&g, chosen),
                remaining,
                next as usize,
            );
            let rc = env.reduced_costs();
            tally(
                &mut rep.duals,
                &order(&rc, chosen),
                remaining,
                next as usize,
            );
            rep.states += 1;
            if env.step(next as usize)?.done {
                break;
            }
        }
    }
    // Greedy's and the duals' own episodes.
    for pair in 0..pairs.len() {
        rep.greedy_mg += reference_episode(&mut env, pair, false, &mut lp)?.0;
        rep.duals_mg += reference_episode(&mut env, pair, true, &mut lp)?.0;
    }
    rep.greedy_mg /= pairs.len().max(1) as f64;
    rep.duals_mg /= pairs.len().max(1) as f64;
    let k = rep.states.max(1) as f64;
    for r in [&mut rep.agent, &mut rep.greedy, &mut rep.duals] {
        r.any
            .iter_mut()
            .chain(r.next.iter_mut())
            .for_each(|v| *v /= k);
    }
    Ok(rep)
}
