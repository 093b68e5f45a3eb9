//! The episode loop: epsilon-greedy episodes on random training pairs, their (n-step)
//! transitions into the replay, an update every `update_every` environment steps once
//! `warmup` agent transitions are stored, the D3QN target copied every `target_every`
//! environment steps, the learning rate decayed linearly to `lr_end_factor`, and an evaluation
//! every `eval_every` episodes and after the last.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::select::Selector;
use super::{Learner, Progress};
use crate::rl::env::PlacementEnv;
use crate::rl::net::{masked_argmax, StateBatch};
use crate::rl::replay::{make_transition, Replay, Snapshot};
use crate::rl::{Hyper, RlError, TrainConfig};

/// Epsilon after `ep` of `total` episodes.
pub fn epsilon(h: &Hyper, ep: usize, total: usize) -> f64 {
    let decay = (h.eps_fraction * total as f64).max(1.0);
    let t = (ep as f64 / decay).min(1.0);
    h.eps_start + (h.eps_end - h.eps_start) * t
}

/// Runs the episodes; returns the environment steps taken.
#[allow(clippy::too_many_arguments)]
pub(super) fn run(
    cfg: &TrainConfig,
    env: &mut PlacementEnv,
    learner: &mut Learner,
    replay: &mut Replay,
    n_step: usize,
    rng: &mut ChaCha8Rng,
    selector: &mut Selector,
    demonstrated: bool,
    progress: &mut dyn Progress,
) -> Result<usize, RlError> {
    let h = cfg.hyper;
    let m = env.m();
    // The episodes start from the rate pre-training ended with.
    let lr0 = if demonstrated {
        h.lr * h.pretrain_lr_end_factor
    } else {
        h.lr
    };
    if lr0 != h.lr {
        learner.set_lr(lr0);
    }
    progress.start(cfg.episodes);
    let mut recent: Vec<f64> = Vec::with_capacity(100);
    let mut env_steps = 0usize;
    let mut act = StateBatch::new(m);
    let mut traj: Vec<(Snapshot, u8, f64)> = Vec::with_capacity(m);
    let mut unchosen: Vec<usize> = Vec::with_capacity(m);
    for ep in 0..cfg.episodes {
        let eps = epsilon(&h, ep, cfg.episodes);
        if h.lr_end_factor != 1.0 {
            let frac = ep as f64 / cfg.episodes as f64;
            learner.set_lr(lr0 * (1.0 - (1.0 - h.lr_end_factor) * frac));
        }
        let pair = rng.gen_range(0..env.num_pairs());
        traj.clear();
        let mut done = env.reset(pair)?;
        while !done {
            let snap = env.snapshot();
            let chosen = snap.set;
            let a = if rng.gen::<f64>() < eps {
                unchosen.clear();
                unchosen.extend((0..m).filter(|&e| chosen & (1 << e) == 0));
                unchosen[rng.gen_range(0..unchosen.len())]
            } else {
                act.clear();
                env.write_state(&mut act)?;
                let scores = learner.weights().scores(&act)?;
                masked_argmax(&scores[0], &act.mask).ok_or_else(|| {
                    RlError::Config("no unchosen actuator left in a non-terminal state".into())
                })?
            };
            let out = env.step(a)?;
            done = out.done;
            traj.push((snap, a as u8, out.reward));
            env_steps += 1;
            // Complete the n-step transition that starts n steps back; at the end of the
            // episode, every transition not pushed yet ends at the terminal state.
            let t = traj.len();
            if !done && t >= n_step {
                let next = env.snapshot();
                replay.push(make_transition(
                    pair,
                    &traj[t - n_step..],
                    next,
                    false,
                    h.gamma,
                ));
            }
            if done {
                let terminal = env.snapshot();
                for s in t.saturating_sub(n_step)..t {
                    replay.push(make_transition(pair, &traj[s..], terminal, true, h.gamma));
                }
            }
            if env_steps.is_multiple_of(h.update_every) && replay.agent_len() >= h.warmup {
                learner.update(replay, env, rng, false)?;
            }
            if env_steps.is_multiple_of(h.target_every) {
                learner.sync_target()?;
            }
        }
        if recent.len() == 100 {
            recent.remove(0);
        }
        recent.push(env.mg());
        progress.episode(ep + 1, recent.iter().sum::<f64>() / recent.len() as f64);
        let last = ep + 1 == cfg.episodes;
        if last || (cfg.eval_every > 0 && (ep + 1) % cfg.eval_every == 0) {
            selector.evaluate(ep + 1, learner.updates(), true, learner.weights(), progress)?;
        }
    }
    Ok(env_steps)
}
