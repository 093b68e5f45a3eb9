//! Demonstrations from certified optima (DQfD-style, Hester et al. 2018): for a few training
//! pairings, the exact optimal set of size M ([`crate::exact`]) is walked through the MDP, and
//! the resulting transitions, with their true eq. 9 rewards, seed the replay permanently.
//!
//! A set has no order, the MDP does: the first walk adds the members greedily (at each step the
//! member with the largest immediate reward), which is the order a greedy-like policy can
//! imitate; further walks use random orders of the same set so that the agent sees the optimal
//! members from many intermediate states. Only training pairings are ever solved (the caller
//! draws them from the training part, never from validation or test pairs).

use rand::seq::SliceRandom;
use rand::Rng;
use sapo_core::lp::LpSolver;

use super::env::PlacementEnv;
use super::replay::{make_transition, Snapshot, Transition};
use super::RlError;

/// `count` distinct indices of `0..len` (all of them when `count >= len`), in random order.
pub fn pick_pairs<R: Rng>(len: usize, count: usize, rng: &mut R) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..len).collect();
    idx.shuffle(rng);
    idx.truncate(count.min(len));
    idx
}

/// The members of `set` in greedy order from the empty set of the current episode.
pub fn greedy_order(env: &mut PlacementEnv, pair: usize, set: &[u8]) -> Result<Vec<u8>, RlError> {
    env.reset(pair)?;
    let mut left: Vec<u8> = set.to_vec();
    let mut order = Vec::with_capacity(set.len());
    let mut lp = Box::new(LpSolver::<f64>::new());
    while !left.is_empty() {
        let mut best = (0usize, f64::NEG_INFINITY);
        for (i, &e) in left.iter().enumerate() {
            let r = env.peek_reward(e as usize, &mut lp)?;
            if r > best.1 {
                best = (i, r);
            }
        }
        let e = left.remove(best.0);
        env.step(e as usize)?;
        order.push(e);
    }
    Ok(order)
}

/// Walks `order` from the empty set of `pair` (stopping early if the stop rule ends the
/// episode) and returns its n-step transitions.
pub fn walk(
    env: &mut PlacementEnv,
    pair: usize,
    order: &[u8],
    n_step: usize,
    gamma: f64,
) -> Result<Vec<Transition>, RlError> {
    let mut out: Vec<Transition> = Vec::new();
    let optimal = order.iter().fold(0u32, |s, &e| s | (1 << e));
    let mut traj: Vec<(Snapshot, u8, f64)> = Vec::new();
    if env.reset(pair)? {
        return Ok(out);
    }
    for &a in order {
        let snap = env.snapshot();
        let o = env.step(a as usize)?;
        traj.push((snap, a, o.reward));
        let t = traj.len();
        if !o.done && t >= n_step {
            out.push(make_transition(
                pair,
                &traj[t - n_step..],
                env.snapshot(),
                false,
                gamma,
            ));
        }
        if o.done {
            let terminal = env.snapshot();
            for s in t.saturating_sub(n_step)..t {
                out.push(make_transition(pair, &traj[s..], terminal, true, gamma));
            }
            break;
        }
    }
    // Every unchosen member of the optimal set is an expert action in that state.
    for t in &mut out {
        t.expert = optimal & !t.state.set;
    }
    Ok(out)
}

/// The exact solver as the demonstrations see it: `psi` to an optimal set (thread-safe).
pub type SolveFn<'a> = dyn Fn(&[f64]) -> Result<Vec<u8>, RlError> + Sync + 'a;

/// Demonstration transitions for `pairs` (indices into the environment's pairs): `solve` gives
/// the optimal set of a pair's `psi`, walked in `orders` orders (greedy first, then random).
///
/// The exact solves dominate the cost (a branch and bound per pair) and are independent, so
/// they run on every available core; the walks and the random orders then follow in `pairs`
/// order, so the result does not depend on the thread count.
pub fn collect<R: Rng>(
    env: &mut PlacementEnv,
    pairs: &[usize],
    orders: usize,
    n_step: usize,
    gamma: f64,
    rng: &mut R,
    solve: &SolveFn<'_>,
) -> Result<Vec<Transition>, RlError> {
    let mut psis = Vec::with_capacity(pairs.len());
    for &pair in pairs {
        let p = env
            .pairs()
            .get(pair)
            .ok_or_else(|| RlError::Config(format!("pair {pair} out of range")))?;
        psis.push(p.psi.as_slice());
    }
    let sets = solve_all(&psis, solve)?;
    let pair_sets: Vec<(usize, Vec<u8>)> = pairs.iter().copied().zip(sets).collect();
    walk_sets(env, &pair_sets, orders, n_step, gamma, rng)
}

/// Demonstration transitions for known optimal sets (`(pair, set)`, e.g. from a
/// demonstrations file), each walked in `orders` orders (greedy first, then random).
pub fn walk_sets<R: Rng>(
    env: &mut PlacementEnv,
    pair_sets: &[(usize, Vec<u8>)],
    orders: usize,
    n_step: usize,
    gamma: f64,
    rng: &mut R,
) -> Result<Vec<Transition>, RlError> {
    let mut out = Vec::new();
    for (pair, set) in pair_sets {
        let (pair, set) = (*pair, set.clone());
        if set.is_empty() {
            continue;
        }
        for k in 0..orders.max(1) {
            let order = if k == 0 {
                greedy_order(env, pair, &set)?
            } else {
                let mut o = set.clone();
                o.shuffle(rng);
                o
            };
            out.extend(walk(env, pair, &order, n_step, gamma)?);
        }
    }
    Ok(out)
}

/// `solve` on every `psi`, split over the available cores; results in input order.
fn solve_all(psis: &[&[f64]], solve: &SolveFn<'_>) -> Result<Vec<Vec<u8>>, RlError> {
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .clamp(1, psis.len().max(1));
    let next = std::sync::atomic::AtomicUsize::new(0);
    let mut slots: Vec<Option<Result<Vec<u8>, RlError>>> = (0..psis.len()).map(|_| None).collect();
    let results = std::thread::scope(|s| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        let Some(psi) = psis.get(i) else { break };
                        done.push((i, solve(psi)));
                    }
                    done
                })
            })
            .collect();
        workers.into_iter().map(|w| w.join()).collect::<Vec<_>>()
    });
    for r in results {
        let done = r.map_err(|_| RlError::Exact("an exact-solve worker panicked".into()))?;
        for (i, res) in done {
            slots[i] = Some(res);
        }
    }
    slots
        .into_iter()
        .map(|s| s.unwrap_or_else(|| Err(RlError::Exact("an exact solve did not run".into()))))
        .collect()
}

/// The certified optimal set for `psi` under `stop` ([`crate::exact`]): the best set of
/// `stop.max` actuators, or in spec mode the smallest set meeting the spec (at most `stop.max`).
pub fn optimal_set(
    plant: &sapo_core::plant::Plant<f64>,
    psi: &[f64],
    stop: super::env::StopRule,
) -> Result<Vec<u8>, RlError> {
    let sol = match stop.spec {
        None => crate::exact::exact_count(plant, psi, stop.max),
        Some(spec) => crate::exact::exact_spec(plant, psi, spec, stop.max),
    }
    .map_err(|e| RlError::Exact(e.to_string()))?;
    Ok(sol.set)
}

/// The certified optimum for `psi` under `stop` (see [`optimal_set`]); count mode starts the
/// branch and bound from `start`.
pub fn optimal_solution(
    plant: &sapo_core::plant::Plant<f64>,
    psi: &[f64],
    stop: super::env::StopRule,
    start: crate::exact::Incumbent,
) -> Result<crate::exact::ExactSolution, crate::exact::ExactError> {
    match stop.spec {
        None => crate::exact::exact_count_with(plant, psi, stop.max, start),
        Some(spec) => crate::exact::exact_spec(plant, psi, spec, stop.max),
    }
}
