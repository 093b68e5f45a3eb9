//! Demonstrations and pre-training (DQfD, Hester et al. 2018): the certified optima of the
//! training part (from the demonstrations files, or solved here for `--demos N`) are walked
//! through the MDP into the replay's permanent buffer, then the learner runs its pre-training
//! updates on them alone before the first episode, evaluated `pretrain_evals` times on the
//! way (the learning curve's first part). DAgger rounds ([`super::dagger`]) then add the
//! network's own off-path states, labelled by their certified optimal completions.

use std::time::Instant;

use rand_chacha::ChaCha8Rng;

use super::data::FileOptima;
use super::select::Selector;
use super::{dagger, Learner, Progress};
use crate::problem::Surrogate;
use crate::rl::checkpoint::DaggerRound;
use crate::rl::demos;
use crate::rl::env::PlacementEnv;
use crate::rl::replay::Replay;
use crate::rl::{RlError, TrainConfig};

/// What the demonstrations gave.
#[derive(Clone, Debug, Default)]
pub(super) struct DemoReport {
    /// Whether the run had demonstrations at all.
    pub used: bool,
    /// Optimal sets of the main file (or solved here).
    pub sets: usize,
    /// Prefix optima.
    pub prefix_sets: usize,
    /// Seconds spent walking (and solving) them.
    pub wall_s: f64,
    /// Pre-training updates run (DAgger rounds included).
    pub pretrain_updates: usize,
    /// The DAgger rounds.
    pub dagger: Vec<DaggerRound>,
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
    selector: &mut Selector,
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
        let mut all = optima.sets.clone();
        all.extend(optima.prefix.iter().cloned());
        demos::walk_sets(env, &all, h.demo_orders, n_step, h.gamma, rng)?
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
    // Evaluations on the way: the random network, then every `every` updates.
    let every = match h.pretrain_evals {
        0 => usize::MAX,
        k => (report.pretrain_updates / k).max(1),
    };
    if h.pretrain_evals > 0 {
        selector.evaluate(0, learner.updates(), false, learner.weights(), progress)?;
    }
    updates(
        learner,
        env,
        replay,
        rng,
        report.pretrain_updates,
        every,
        h,
        selector,
        progress,
    )?;
    if let Learner::D3qn(l) = learner {
        l.sync_target()?;
        let agree = l.demo_agreement(replay, env)?;
        progress.message(&format!(
            "pre-trained network picks the demonstrated action in {:.1} % of the demonstrations",
            100.0 * agree
        ));
    }
    let threads = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    for r in 0..h.dagger_rounds {
        if r > 0 {
            selector.evaluate(0, learner.updates(), false, learner.weights(), progress)?;
        }
        let td = Instant::now();
        let (ts, found) = dagger::round(
            env,
            learner.weights(),
            &optima.sets,
            n_step,
            h.gamma,
            threads,
        )?;
        for t in ts {
            replay.push_demo(t);
        }
        let k = (h.dagger_epochs * replay.demo_len() as f64 / h.batch as f64).ceil() as usize;
        progress.message(&format!(
            "DAgger round {}: {} of {} episodes end on the optimal set; {} off-path states labelled by their optimal completion in {:.1} s; {k} updates",
            r + 1,
            found.on_optimum,
            found.episodes,
            found.off_path,
            td.elapsed().as_secs_f64()
        ));
        updates(learner, env, replay, rng, k, every, h, selector, progress)?;
        learner.sync_target()?;
        report.pretrain_updates += k;
        report.dagger.push(DaggerRound {
            episodes: found.episodes,
            on_optimum: found.on_optimum,
            off_path: found.off_path,
            updates: learner.updates(),
        });
    }
    Ok(report)
}

/// `count` updates on the demonstrations alone, the target network following at the same
/// rate in updates as during the episodes, an evaluation every `every` updates (not after the
/// last: the caller evaluates there).
#[allow(clippy::too_many_arguments)]
fn updates(
    learner: &mut Learner,
    env: &mut PlacementEnv,
    replay: &Replay,
    rng: &mut ChaCha8Rng,
    count: usize,
    every: usize,
    h: crate::rl::Hyper,
    selector: &mut Selector,
    progress: &mut dyn Progress,
) -> Result<(), RlError> {
    let sync = (h.target_every / h.update_every).max(1);
    let mut loss_sum = 0.0f64;
    let decay = h.pretrain_lr_end_factor != 1.0;
    for u in 0..count {
        if decay {
            let frac = u as f64 / count.max(1) as f64;
            learner.set_lr(h.lr * (1.0 - (1.0 - h.pretrain_lr_end_factor) * frac));
        }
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
        if (u + 1) % every == 0 && u + 1 < count {
            selector.evaluate(0, learner.updates(), false, learner.weights(), progress)?;
        }
    }
    Ok(())
}
