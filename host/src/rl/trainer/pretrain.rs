//! Demonstrations and pre-training (DQfD, Hester et al. 2018): the certified optima of the
//! training part (from the demonstrations files, or solved here for `--demos N`) are walked
//! through the MDP into the replay's permanent buffer, then the learner runs its pre-training
//! updates on them alone before the first episode.

use std::time::Instant;

use rand_chacha::ChaCha8Rng;

use super::data::FileOptima;
use super::{Learner, Progress};
use crate::problem::Surrogate;
use crate::rl::demos;
use crate::rl::env::PlacementEnv;
use crate::rl::replay::Replay;
use crate::rl::{RlError, TrainConfig};

/// What the demonstrations gave.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct DemoReport {
    /// Whether the run had demonstrations at all.
    pub used: bool,
    /// Optimal sets of the main file (or solved here).
    pub sets: usize,
    /// Prefix optima.
    pub prefix_sets: usize,
    /// Seconds spent walking (and solving) them.
    pub wall_s: f64,
    /// Pre-training updates run.
    pub pretrain_updates: usize,
}

/// Fills the replay's demonstrations and pre-trains (nothing without demonstrations).
#[allow(clippy::too_many_arguments)]
pub(super) fn run(
    cfg: &TrainConfig,
    surrogate: &Surrogate,
    optima: &mut FileOptima,
    env: &mut PlacementEnv,
    learner: &mut Learner,
    replay: &mut Replay,
    n_step: usize,
    rng: &mut ChaCha8Rng,
    progress: &mut dyn Progress,
) -> Result<DemoReport, RlError> {
    let h = cfg.hyper;
    let mut report = DemoReport {
        used: cfg.demos > 0 || cfg.demos_file.is_some(),
        pretrain_updates: h.pretrain_updates,
        ..DemoReport::default()
    };
    if !report.used {
        return Ok(report);
    }
    let td = Instant::now();
    let ts = if cfg.demos_file.is_some() {
        progress.message(&format!(
            "{} optima from the demonstrations file ({} of its pairings are validation pairings, skipped)",
            optima.sets.len(),
            optima.skipped_val
        ));
        if !optima.prefix.is_empty() {
            progress.message(&format!(
                "{} prefix optima from {} prefix demonstrations file(s)",
                optima.prefix.len(),
                cfg.prefix_demos.len()
            ));
        }
        report.sets = optima.sets.len();
        report.prefix_sets = optima.prefix.len();
        optima.sets.append(&mut optima.prefix);
        demos::walk_sets(env, &optima.sets, h.demo_orders, n_step, h.gamma, rng)?
    } else {
        let chosen = demos::pick_pairs(env.num_pairs(), cfg.demos, rng);
        progress.message(&format!(
            "solving {} training pairings exactly for demonstrations",
            chosen.len()
        ));
        report.sets = chosen.len();
        let plant = surrogate.plant()?;
        let stop = env.stop();
        let solve = |psi: &[f64]| demos::optimal_set(&plant, psi, stop);
        demos::collect(env, &chosen, h.demo_orders, n_step, h.gamma, rng, &solve)?
    };
    for t in ts {
        replay.push_demo(t);
    }
    report.wall_s = td.elapsed().as_secs_f64();
    if report.pretrain_updates == 0 {
        // Passes over the demonstrations: the length follows their number.
        report.pretrain_updates =
            (h.pretrain_epochs * replay.demo_len() as f64 / h.batch as f64).ceil() as usize;
    }
    progress.message(&format!(
        "{} demonstration transitions in {:.1} s; pre-training {} updates",
        replay.demo_len(),
        report.wall_s,
        report.pretrain_updates
    ));
    // The target network follows at the same rate in updates as during the episodes.
    let sync = (h.target_every / h.update_every).max(1);
    let mut loss_sum = 0.0f64;
    for u in 0..report.pretrain_updates {
        loss_sum += learner.update(replay, env, rng, true)?.unwrap_or(0.0) as f64;
        if (u + 1) % 1000 == 0 {
            progress.message(&format!(
                "pre-training update {}: mean loss {:.6}",
                u + 1,
                loss_sum / 1000.0
            ));
            loss_sum = 0.0;
        }
        if (u + 1) % sync == 0 {
            learner.sync_target()?;
        }
    }
    if let Learner::D3qn(l) = learner {
        l.sync_target()?;
        let agree = l.demo_agreement(replay, env)?;
        progress.message(&format!(
            "pre-trained network picks the demonstrated action in {:.1} % of the demonstrations",
            100.0 * agree
        ));
    }
    Ok(report)
}
