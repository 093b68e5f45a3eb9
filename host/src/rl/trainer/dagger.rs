//! Labels for the agent's own states (DAgger, Ross et al. 2011): the demonstrations walk the
//! optimal sets, so the network only ever learns what to pick *on* an optimal set's path;
//! once its own episode leaves the path (a pick outside the optimal set), it is in states it
//! was never taught. A round runs the current network's plain policy on every training gap
//! with a known optimum and, for each state off the path, solves the certified optimal
//! completion of the chosen set ([`crate::exact::exact_completion`]: the best M-set containing
//! it); the completion's unchosen members are the expert actions of that state. The states
//! join the demonstrations with the agent's own action, reward and next state (for the TD
//! term) and the completion as the margin's expert set.
//!
//! The exact solves run on every core (in gap order, so the result does not depend on the
//! thread count); the walks are sequential.

use crate::exact::exact_completion;
use crate::rl::demofile::{par_map, ParError};
use crate::rl::env::PlacementEnv;
use crate::rl::net::{masked_argmax, StateBatch, Weights};
use crate::rl::replay::{make_transition, Snapshot, Transition};
use crate::rl::RlError;

/// What a round found.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(super) struct RoundReport {
    /// Episodes walked.
    pub episodes: usize,
    /// Episodes that ended on their gap's optimal set.
    pub on_optimum: usize,
    /// States off the optimal set's path (each one solved and added).
    pub off_path: usize,
}

/// One round over `gaps` (`(pair, optimal set)` of the main demonstrations file): the new
/// demonstration transitions (n-step as the rest) and the report.
pub(super) fn round(
    env: &mut PlacementEnv,
    weights: &Weights,
    gaps: &[(usize, Vec<u8>)],
    n_step: usize,
    gamma: f64,
    threads: usize,
) -> Result<(Vec<Transition>, RoundReport), RlError> {
    let m = env.m();
    let count = env.stop().max;
    let mut report = RoundReport::default();
    let mut batch = StateBatch::new(m);
    // The transitions of the off-path states, and what to solve for each.
    let mut out: Vec<Transition> = Vec::new();
    let mut solve: Vec<(usize, u32)> = Vec::new();
    let mut traj: Vec<(Snapshot, u8, f64)> = Vec::with_capacity(m);
    for (pair, set) in gaps {
        let (pair, optimal) = (*pair, set.iter().fold(0u32, |a, &e| a | (1 << e)));
        report.episodes += 1;
        traj.clear();
        let mut done = env.reset(pair)?;
        let mut off: Vec<usize> = Vec::new();
        while !done {
            let snap = env.snapshot();
            batch.clear();
            env.write_state(&mut batch)?;
            let scores = weights.scores(&batch)?;
            let a = masked_argmax(&scores[0], &batch.mask).ok_or_else(|| {
                RlError::Config("no unchosen actuator left in a non-terminal state".into())
            })?;
            if snap.set & !optimal != 0 {
                off.push(traj.len());
            }
            let o = env.step(a)?;
            done = o.done;
            traj.push((snap, a as u8, o.reward));
        }
        if env.chosen() == optimal {
            report.on_optimum += 1;
        }
        let terminal = env.snapshot();
        for &t in &off {
            // The n-step transition from state t along the agent's own picks.
            let end = (t + n_step).min(traj.len());
            let (next, is_done) = if end == traj.len() {
                (terminal, true)
            } else {
                (traj[end].0, false)
            };
            out.push(make_transition(pair, &traj[t..end], next, is_done, gamma));
            solve.push((pair, traj[t].0.set));
        }
        report.off_path += off.len();
    }
    let plant = *env.plant();
    let pairs = env.pairs();
    let solved = par_map(
        solve.len(),
        threads,
        &|i: usize| {
            let (pair, fixed) = solve[i];
            exact_completion(&plant, &pairs[pair].psi, fixed, count)
                .map(|s| s.set.iter().fold(0u32, |a, &e| a | (1 << e)))
        },
        &|_| {},
    )
    .map_err(|e| match e {
        ParError::Failed(e) => RlError::Exact(e.to_string()),
        ParError::Panicked => RlError::Exact("an exact-solve worker panicked".into()),
    })?;
    for (t, completion) in out.iter_mut().zip(solved) {
        t.expert = completion & !t.state.set;
    }
    Ok((out, report))
}
