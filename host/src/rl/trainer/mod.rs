//! The training run shared by SAPO-RL and SAPO-ReEs: episode loop, epsilon-greedy exploration,
//! replay, updates, demonstrations, periodic evaluation and checkpoint selection.
//!
//! - **Pairs.** Every ordered pairing of the training shapes ([`Instance::training_pairings`]);
//!   `val_pairings` of them (chosen by the seed) are held out of training and select the
//!   checkpoint. Test shapes are never trained on or selected on.
//! - **Exploration.** Epsilon decays linearly from `eps_start` to `eps_end` over the first
//!   `eps_fraction` of the episodes, then stays (the paper's 0.1); evaluation is greedy.
//! - **Schedule.** An update every `update_every` environment steps once `warmup` agent
//!   transitions are stored; the D3QN target is copied every `target_every` environment steps.
//! - **Evaluation** every `eval_every` episodes and at the end: greedy episodes through the core
//!   ([`sapo_core::plan::episode::run_episode`], with the configured top-K LP check) on the
//!   validation pairings, the data set's train pairs and its test pairs. The best validation
//!   mean MG keeps a frozen copy of the weights; the test figures are reported only. With
//!   `select_spec` (an agent that also serves spec mode) each evaluation also runs that spec
//!   on the validation pairings, and the run keeps the evaluation with the fewest actuators
//!   there among those within `select_slack` of the best validation MG.
//! - **Demonstrations.** Certified optima of training gaps (solved here, or from `sapo demos`
//!   files), walked through the MDP into the replay permanently ([`super::demos`]). A
//!   count-mode run may add *prefix* targets: optimal sets of fewer actuators or the smallest
//!   sets meeting a spec, for the same gaps, so that the agent's first picks are good smaller
//!   sets too (spec mode stops after them).
//!
//! The run's phases, one module each: [`config`] checks the settings, [`data`] splits the
//! pairings and gathers the optima of the demonstrations files, [`pretrain`] walks the optima
//! into the replay and pre-trains on them, [`episodes`] runs the episode loop, and [`select`]
//! evaluates and keeps the checkpoint. The random draws happen in that order from one
//! generator (split, weights, demonstration orders, pre-training batches, episodes), so a seed
//! fixes the whole run.

mod config;
mod dagger;
mod data;
mod episodes;
mod pretrain;
mod refs;
mod select;

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use sapo_core::plan::episode::{run_episode, EpisodeWorkspace};
use sapo_core::plan::policy::Greedy;

use super::agent::Agent;
use super::checkpoint::{CheckpointMeta, EvalPoint, FORMAT};
use super::d3qn::D3qn;
use super::env::{PlacementEnv, StopRule};
use super::net::{Arch, NetKind, Weights};
use super::rees::Rees;
use super::replay::Replay;
use super::{Method, RlError, TrainConfig};
use crate::problem::{Instance, Pair, Source, Split};

pub use data::split_pairings;
pub use episodes::epsilon;
pub use select::select_within_slack;

/// Receives progress (the CLI draws a bar; tests ignore it).
pub trait Progress {
    /// Training starts (after demonstrations and pre-training).
    fn start(&mut self, _episodes: usize) {}
    /// An episode finished; `recent_mg` is the mean final MG of the last 100 training episodes.
    fn episode(&mut self, _done: usize, _recent_mg: f64) {}
    /// A periodic evaluation finished.
    fn eval(&mut self, _point: &EvalPoint, _best: bool) {}
    /// A free-form status line.
    fn message(&mut self, _msg: &str) {}
}

/// Ignores progress.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoProgress;

impl Progress for NoProgress {}

/// The result of a run: the best weights by validation MG and the sidecar describing them.
#[derive(Debug)]
pub struct TrainOutcome {
    /// The selected weights.
    pub weights: Weights,
    /// Architecture, settings and outcome.
    pub meta: CheckpointMeta,
}

impl TrainOutcome {
    /// The selected weights as an agent.
    pub fn agent(&self) -> Agent {
        Agent::new(self.weights.clone(), self.meta.check_top)
    }
}

// One learner per run, never in a collection: the size difference costs nothing.
#[allow(clippy::large_enum_variant)]
enum Learner {
    D3qn(D3qn),
    Rees(Rees),
}

impl Learner {
    fn new(cfg: &TrainConfig, arch: Arch, rng: &mut ChaCha8Rng) -> Result<Self, RlError> {
        Ok(match cfg.method {
            Method::SapoRl => Learner::D3qn(D3qn::new(arch, cfg.hyper, rng)?),
            Method::SapoRees => Learner::Rees(Rees::new(arch, cfg.hyper, rng)?),
        })
    }

    fn weights(&self) -> &Weights {
        match self {
            Learner::D3qn(l) => l.weights(),
            Learner::Rees(l) => l.weights(),
        }
    }

    fn set_lr(&mut self, lr: f64) {
        match self {
            Learner::D3qn(l) => l.set_lr(lr),
            Learner::Rees(l) => l.set_lr(lr),
        }
    }

    fn updates(&self) -> usize {
        match self {
            Learner::D3qn(l) => l.updates(),
            Learner::Rees(l) => l.updates(),
        }
    }

    fn update(
        &mut self,
        replay: &Replay,
        env: &mut PlacementEnv,
        rng: &mut ChaCha8Rng,
        demos_only: bool,
    ) -> Result<Option<f32>, RlError> {
        match self {
            Learner::D3qn(l) => l.update(replay, env, rng, demos_only),
            Learner::Rees(l) => l.update(replay, env, rng),
        }
    }

    /// Copies the online network into the target network (the D3QN only).
    fn sync_target(&mut self) -> Result<(), RlError> {
        match self {
            Learner::D3qn(l) => l.sync_target(),
            Learner::Rees(_) => Ok(()),
        }
    }
}

/// Greedy's (eq. 7) mean MG on `pairs`: a reference for the log, never a target.
fn greedy_mean(inst: &Instance, pairs: &[Pair], stop: StopRule) -> Result<f64, RlError> {
    let plant = inst.surrogate.plant()?;
    let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
    let mut total = 0.0;
    for p in pairs {
        total += run_episode(&plant, &p.psi, stop.to_core(), &mut Greedy, 0, &mut ws)?.mg;
    }
    Ok(total / pairs.len().max(1) as f64)
}

/// Refuses settings `train` cannot honour (what it checks first), so that a caller can refuse
/// them before any costly preparation.
pub fn check_settings(inst: &Instance, cfg: &TrainConfig) -> Result<(), RlError> {
    config::check_settings(inst, cfg)
}

/// Trains one agent on `inst` (training shapes only) and returns the best checkpoint by
/// validation MG.
pub fn train(
    inst: &Instance,
    cfg: &TrainConfig,
    progress: &mut dyn Progress,
) -> Result<TrainOutcome, RlError> {
    config::check(inst, cfg)?;
    let t0 = Instant::now();
    let h = cfg.hyper;
    let surrogate = &inst.surrogate;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let data::RunPairs {
        train: train_pairs,
        val: val_pairs,
        mut optima,
    } = data::RunPairs::new(inst, cfg, &mut rng)?;
    let kind = match cfg.method {
        Method::SapoRl => NetKind::Dueling,
        Method::SapoRees => NetKind::RewardEstimator,
    };
    let arch = Arch {
        kind,
        n: surrogate.n,
        m: surrogate.m,
        features: cfg.features,
        hidden: h.hidden,
    };
    arch.check()?;
    let stop = StopRule {
        max: cfg.actuators,
        spec: cfg.mg_spec,
    };
    let mut env = PlacementEnv::new(surrogate, &train_pairs, stop, cfg.features)?;
    let mut learner = Learner::new(cfg, arch, &mut rng)?;
    // The reward estimator learns one-step rewards only.
    let n_step = if cfg.method == Method::SapoRees {
        1
    } else {
        h.n_step
    };
    let mut replay = Replay::new(h.replay);
    let val_greedy_mg = greedy_mean(inst, &val_pairs, stop)?;
    let val_references =
        refs::validation_references(surrogate, &val_pairs, stop, cfg.demos_file.as_deref())?;
    progress.message(&format!(
        "{} training pairings, {} validation pairings (on them: {})",
        train_pairs.len(),
        val_pairs.len(),
        val_references
            .iter()
            .map(|r| format!("{} MG {:.5}", r.label, r.mg))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    let val_refs: Vec<&Pair> = val_pairs.iter().collect();
    let mut selector = select::Selector::new(select::EvalSets {
        surrogate,
        val: val_refs.clone(),
        train: inst.pairs_of(Some(Split::Train)),
        test: inst.pairs_of(Some(Split::Test)),
        stop,
        check_top: cfg.check_top,
        spec_mode: cfg.mg_spec.is_some(),
        select_spec: h.select_spec,
        average_start: h
            .average_from
            .map(|f| ((f * cfg.episodes as f64).ceil() as usize).min(cfg.episodes)),
        t0,
    });
    let demos = pretrain::run(
        cfg,
        surrogate,
        &mut optima,
        &mut env,
        &mut learner,
        &mut replay,
        n_step,
        &mut rng,
        &mut selector,
        progress,
    )?;
    if demos.used {
        // The pre-trained network, before any episode of its own.
        selector.evaluate(0, learner.updates(), true, learner.weights(), progress)?;
    }
    let env_steps = episodes::run(
        cfg,
        &mut env,
        &mut learner,
        &mut replay,
        n_step,
        &mut rng,
        &mut selector,
        demos.used,
        progress,
    )?;
    let kept = selector.finish(cfg.episodes, h.select_slack, progress)?;
    // The kept network with the top-3 LP check on validation: whether its ranking beyond the
    // first choice helps (reported, not a selection criterion).
    let val_top3_mg = if cfg.mg_spec.is_none() && surrogate.m >= 3 {
        let agent = Agent::new(kept.weights.clone(), 3);
        let v = super::agent::evaluate(&agent, surrogate, &val_refs, stop, 3)?;
        progress.message(&format!(
            "the kept checkpoint with --check-top 3 on validation: MG {:.5} (plain {:.5})",
            v.mg, kept.val_mg
        ));
        Some(v.mg)
    } else {
        None
    };
    let data = match &inst.source {
        Source::DataSet(p) => p.display().to_string(),
        Source::Builtin { seed } => format!("builtin:{seed}"),
    };
    let mut hidden_sizes = vec![h.hidden, h.hidden];
    if kind == NetKind::Dueling {
        hidden_sizes.push(h.hidden);
    }
    let meta = CheckpointMeta {
        format: FORMAT.to_string(),
        method: cfg.method,
        arch,
        in_dim: arch.in_dim(),
        hidden_sizes,
        actuators: cfg.actuators,
        mg_spec: cfg.mg_spec,
        check_top: cfg.check_top,
        episodes: cfg.episodes,
        seed: cfg.seed,
        demos: demos.sets,
        prefix_demos: demos.prefix_sets,
        average: kept.average,
        hyper: super::Hyper {
            n_step,
            pretrain_updates: demos.pretrain_updates,
            ..h
        },
        data,
        train_pairings: train_pairs.len(),
        val_pairings: val_pairs.len(),
        best_val_mg: kept.val_mg,
        best_episode: kept.episode,
        best_updates: kept.updates,
        val_top3_mg,
        val_references,
        dagger: demos.dagger,
        val_greedy_mg,
        wall_s: t0.elapsed().as_secs_f64(),
        demo_wall_s: demos.wall_s,
        demo_transitions: replay.demo_len(),
        int8_weight_bytes: arch.int8_weight_bytes(),
        int8_total_bytes: arch.int8_total_bytes(),
        macs_per_step: arch.macs_per_step(),
        updates: learner.updates(),
        env_steps,
        history: kept.history,
        demo_files: Vec::new(),
        demo_build_s: 0.0,
        plant: None,
    };
    Ok(TrainOutcome {
        weights: kept.weights,
        meta,
    })
}
