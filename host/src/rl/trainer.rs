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

use std::time::Instant;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use sapo_core::plan::episode::{run_episode, EpisodeWorkspace};
use sapo_core::plan::policy::Greedy;

use super::agent::{evaluate, Agent, EvalSummary};
use super::checkpoint::{CheckpointMeta, EvalPoint, WeightAverage, FORMAT};
use super::d3qn::D3qn;
use super::demos;
use super::env::{PlacementEnv, StopRule};
use super::net::{masked_argmax, Arch, NetKind, StateBatch, Weights};
use super::rees::Rees;
use super::replay::{Replay, Snapshot, Transition};
use super::{Method, RlError, TrainConfig};
use crate::problem::{Instance, Pair, Source, Split};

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
}

fn check_config(inst: &Instance, cfg: &TrainConfig) -> Result<(), RlError> {
    let h = &cfg.hyper;
    let bad = |s: String| Err(RlError::Config(s));
    if cfg.episodes == 0 {
        return bad("--episodes must be positive".into());
    }
    if cfg.actuators == 0 || cfg.actuators > inst.surrogate.m {
        return bad(format!("--actuators must be in 1..={}", inst.surrogate.m));
    }
    if cfg.check_top as usize > inst.surrogate.m {
        return bad(format!("--check-top must be at most {}", inst.surrogate.m));
    }
    if let Some(s) = cfg.mg_spec {
        if !(s.is_finite() && s > 0.0) {
            return bad(format!("--mg-spec must be a positive number, got {s}"));
        }
    }
    if let Some(s) = h.select_spec {
        if !(s.is_finite() && s > 0.0) {
            return bad(format!("--select-spec must be a positive number, got {s}"));
        }
        if cfg.mg_spec.is_some() {
            return bad(
                "--select-spec is for count-mode runs; a spec-mode run already keeps the checkpoint with the fewest actuators".into(),
            );
        }
    }
    if !cfg.prefix_demos.is_empty() {
        // Prefix targets join the optima of a count-mode run's demonstrations file.
        if cfg.mg_spec.is_some() {
            return bad(
                "--prefix-demos-file is for count-mode runs; a spec-mode run takes its optima from --demos-file".into(),
            );
        }
        if cfg.demos_file.is_none() {
            return bad(
                "--prefix-demos-file adds to the optima of --demos-file, which is missing".into(),
            );
        }
    }
    if let Some(f) = h.average_from {
        if !(f.is_finite() && (0.0..1.0).contains(&f)) {
            return bad(format!(
                "--average-from is a fraction of the episodes in [0, 1), got {f}"
            ));
        }
    }
    if !(h.select_slack.is_finite() && h.select_slack >= 0.0) {
        return bad(format!(
            "--select-slack must be a non-negative number, got {}",
            h.select_slack
        ));
    }
    if h.batch == 0 || h.update_every == 0 || h.target_every == 0 || h.n_step == 0 {
        return bad("batch, update interval, target interval and n-step must be positive".into());
    }
    if !h.lr.is_finite() || h.lr <= 0.0 || !(0.0..=1.0).contains(&h.gamma) {
        return bad("learning rate must be positive and gamma in [0, 1]".into());
    }
    if !(0.0..=1.0).contains(&h.lr_end_factor) {
        return bad("the final learning-rate factor must be in [0, 1]".into());
    }
    if h.n_step > sapo_core::M_MAX {
        return bad(format!("n-step must be at most {}", sapo_core::M_MAX));
    }
    if !(0.0..=1.0).contains(&h.eps_start)
        || !(0.0..=1.0).contains(&h.eps_end)
        || !(0.0..=1.0).contains(&h.eps_fraction)
    {
        return bad("epsilon settings must be in [0, 1]".into());
    }
    Ok(())
}

/// The optima of `file` this run uses, appended to `sets` as `(pair, set)`: its pairings in the
/// training part (`index`; validation pairings are skipped and counted, the return value) and,
/// with [`super::DemoKinds::All`], its generated gaps, which are appended to `generated` (their
/// pair index follows the `train_len` training pairs and the gaps generated before).
fn file_optima(
    file: &super::demofile::DemoFile,
    index: &std::collections::HashMap<String, usize>,
    train_len: usize,
    kinds: super::DemoKinds,
    generated: &mut Vec<Pair>,
    sets: &mut Vec<(usize, Vec<u8>)>,
) -> usize {
    let mut skipped_val = 0usize;
    for e in &file.entries {
        match &e.gap {
            super::demofile::GapSource::Pairing(name) => match index.get(name) {
                Some(&i) => sets.push((i, e.set.clone())),
                None => skipped_val += 1,
            },
            super::demofile::GapSource::Generated(psi) => {
                if kinds == super::DemoKinds::All {
                    sets.push((train_len + generated.len(), e.set.clone()));
                    generated.push(Pair {
                        name: format!("generated#{}", generated.len()),
                        split: Split::Train,
                        psi: psi.clone(),
                    });
                }
            }
        }
    }
    skipped_val
}

/// Where a candidate of the checkpoint selection comes from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Origin {
    /// The weights at the evaluation after this episode.
    Episode(usize),
    /// The mean of the evaluated weights (`Hyper::average_from`).
    Average,
}

impl std::fmt::Display for Origin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Origin::Episode(e) => write!(f, "episode {e}"),
            Origin::Average => write!(f, "the weight average"),
        }
    }
}

/// Whether an evaluation `(count, mg)` is beaten or matched in both by one of `front`.
fn dominated<E, T>(front: &[(f64, f64, E, T)], count: f64, mg: f64) -> bool {
    front.iter().any(|(c, m, _, _)| *c <= count && *m <= mg)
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

/// Epsilon after `ep` of `total` episodes.
pub fn epsilon(h: &super::Hyper, ep: usize, total: usize) -> f64 {
    let decay = (h.eps_fraction * total as f64).max(1.0);
    let t = (ep as f64 / decay).min(1.0);
    h.eps_start + (h.eps_end - h.eps_start) * t
}

/// Splits the training pairings into (training, validation), deterministically by `rng`.
pub fn split_pairings(
    mut pairings: Vec<Pair>,
    val: usize,
    rng: &mut ChaCha8Rng,
) -> Result<(Vec<Pair>, Vec<Pair>), RlError> {
    if pairings.len() < 2 {
        return Err(RlError::Config(format!(
            "need at least 2 training pairings, the instance has {}",
            pairings.len()
        )));
    }
    pairings.shuffle(rng);
    // Keep at least half of the pairings for training on small instances.
    let val = val.min(pairings.len() / 2);
    let train = pairings.split_off(val);
    Ok((train, pairings))
}

/// Trains one agent on `inst` (training shapes only) and returns the best checkpoint by
/// validation MG.
pub fn train(
    inst: &Instance,
    cfg: &TrainConfig,
    progress: &mut dyn Progress,
) -> Result<TrainOutcome, RlError> {
    check_config(inst, cfg)?;
    let t0 = Instant::now();
    let h = cfg.hyper;
    let surrogate = &inst.surrogate;
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let (mut train_pairs, val_pairs) =
        split_pairings(inst.training_pairings(), h.val_pairings, &mut rng)?;
    // Optima from a demonstrations file: its pairings that are in the training part (the
    // validation pairings are skipped) and, with `DemoKinds::All`, its generated gaps, which
    // join the training pairs.
    let mut file_sets: Vec<(usize, Vec<u8>)> = Vec::new();
    let mut prefix_sets: Vec<(usize, Vec<u8>)> = Vec::new();
    let mut skipped_val = 0usize;
    // Prefix files come only with a demonstrations file (`check_config`).
    if let Some(file) = &cfg.demos_file {
        let index: std::collections::HashMap<String, usize> = train_pairs
            .iter()
            .enumerate()
            .map(|(i, p)| (p.name.clone(), i))
            .collect();
        let mut generated = Vec::new();
        file.check_against(inst, cfg.actuators, cfg.mg_spec)?;
        skipped_val = file_optima(
            file,
            &index,
            train_pairs.len(),
            cfg.demo_kinds,
            &mut generated,
            &mut file_sets,
        );
        if cfg.demos > 0 && cfg.demos < file_sets.len() {
            file_sets.shuffle(&mut rng);
            file_sets.truncate(cfg.demos);
            file_sets.sort_by_key(|(i, _)| *i);
        }
        if file_sets.is_empty() {
            return Err(RlError::Config(
                "the demonstrations file has no optimum of a training pairing of this run".into(),
            ));
        }
        for (k, file) in cfg.prefix_demos.iter().enumerate() {
            // Prefix targets (`check_config`: a count-mode run with a demonstrations file):
            // optima of fewer actuators, or the smallest sets meeting a spec, of the same data.
            file.check_prefix_against(inst, cfg.actuators)
                .map_err(|e| RlError::Config(format!("--prefix-demos-file #{}: {e}", k + 1)))?;
            let before = prefix_sets.len();
            file_optima(
                file,
                &index,
                train_pairs.len(),
                cfg.demo_kinds,
                &mut generated,
                &mut prefix_sets,
            );
            if prefix_sets.len() == before {
                return Err(RlError::Config(format!(
                    "--prefix-demos-file #{}: no optimum of a training pairing of this run",
                    k + 1
                )));
            }
        }
        train_pairs.extend(generated);
    }
    let use_demos = cfg.demos > 0 || cfg.demos_file.is_some();
    let ds_train: Vec<&Pair> = inst.pairs_of(Some(Split::Train));
    let ds_test: Vec<&Pair> = inst.pairs_of(Some(Split::Test));
    let val_refs: Vec<&Pair> = val_pairs.iter().collect();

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
    let mut learner = match cfg.method {
        Method::SapoRl => Learner::D3qn(D3qn::new(arch, h, &mut rng)?),
        Method::SapoRees => Learner::Rees(Rees::new(arch, h, &mut rng)?),
    };
    // The reward estimator learns one-step rewards only.
    let n_step = if cfg.method == Method::SapoRees {
        1
    } else {
        h.n_step
    };
    let mut replay = Replay::new(h.replay);

    // Demonstrations from certified optima of training pairings (never validation or test).
    let mut demo_wall_s = 0.0;
    let mut demo_sets = 0usize;
    let mut prefix_demo_sets = 0usize;
    let mut pretrain_updates = h.pretrain_updates;
    if use_demos {
        let td = Instant::now();
        let ts = if cfg.demos_file.is_some() {
            progress.message(&format!(
                "{} optima from the demonstrations file ({skipped_val} of its pairings are validation pairings, skipped)",
                file_sets.len()
            ));
            if !prefix_sets.is_empty() {
                progress.message(&format!(
                    "{} prefix optima from {} prefix demonstrations file(s)",
                    prefix_sets.len(),
                    cfg.prefix_demos.len()
                ));
            }
            demo_sets = file_sets.len();
            prefix_demo_sets = prefix_sets.len();
            file_sets.append(&mut prefix_sets);
            demos::walk_sets(
                &mut env,
                &file_sets,
                h.demo_orders,
                n_step,
                h.gamma,
                &mut rng,
            )?
        } else {
            let chosen = demos::pick_pairs(train_pairs.len(), cfg.demos, &mut rng);
            progress.message(&format!(
                "solving {} training pairings exactly for demonstrations",
                chosen.len()
            ));
            demo_sets = chosen.len();
            let plant = surrogate.plant()?;
            let solve = |psi: &[f64]| demos::optimal_set(&plant, psi, stop);
            demos::collect(
                &mut env,
                &chosen,
                h.demo_orders,
                n_step,
                h.gamma,
                &mut rng,
                &solve,
            )?
        };
        for t in ts {
            replay.push_demo(t);
        }
        demo_wall_s = td.elapsed().as_secs_f64();
        if pretrain_updates == 0 {
            // Passes over the demonstrations: the length follows their number.
            pretrain_updates =
                (h.pretrain_epochs * replay.demo_len() as f64 / h.batch as f64).ceil() as usize;
        }
        progress.message(&format!(
            "{} demonstration transitions in {demo_wall_s:.1} s; pre-training {pretrain_updates} updates",
            replay.demo_len(),
        ));
        // The target network follows at the same rate in updates as during the episodes.
        let sync = (h.target_every / h.update_every).max(1);
        let mut loss_sum = 0.0f64;
        for u in 0..pretrain_updates {
            loss_sum += learner
                .update(&replay, &mut env, &mut rng, true)?
                .unwrap_or(0.0) as f64;
            if (u + 1) % 1000 == 0 {
                progress.message(&format!(
                    "pre-training update {}: mean loss {:.6}",
                    u + 1,
                    loss_sum / 1000.0
                ));
                loss_sum = 0.0;
            }
            if (u + 1) % sync == 0 {
                if let Learner::D3qn(l) = &mut learner {
                    l.sync_target()?;
                }
            }
        }
        if let Learner::D3qn(l) = &mut learner {
            l.sync_target()?;
            let agree = l.demo_agreement(&replay, &mut env)?;
            progress.message(&format!(
                "pre-trained network picks the demonstrated action in {:.1} % of the demonstrations",
                100.0 * agree
            ));
        }
    }

    let eval_all = |w: &Weights| -> Result<[EvalSummary; 3], RlError> {
        let agent = Agent::new(w.clone(), cfg.check_top);
        let rule = stop;
        Ok([
            evaluate(&agent, surrogate, &val_refs, rule, cfg.check_top)?,
            evaluate(&agent, surrogate, &ds_train, rule, cfg.check_top)?,
            evaluate(&agent, surrogate, &ds_test, rule, cfg.check_top)?,
        ])
    };

    // Greedy (eq. 7) on the validation pairings: a reference for the log, never a target.
    let val_greedy_mg = {
        let plant = surrogate.plant()?;
        let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
        let mut total = 0.0;
        for p in &val_pairs {
            total += run_episode(&plant, &p.psi, stop.to_core(), &mut Greedy, 0, &mut ws)?.mg;
        }
        total / val_pairs.len().max(1) as f64
    };
    progress.message(&format!(
        "{} training pairings, {} validation pairings (greedy MG on them {val_greedy_mg:.5})",
        train_pairs.len(),
        val_pairs.len()
    ));
    let mut history = Vec::new();
    // The checkpoint kept: the best validation mean MG, or in spec mode the fewest actuators
    // on validation (then the best MG among those): `(count, mg)` compared in that order.
    let spec_mode = cfg.mg_spec.is_some();
    let mut best: Option<(f64, f64, Origin, Weights)> = None;
    // With `select_spec`: the evaluations no other one beats in both validation MG and spec
    // count `(count, mg, episode, weights)`, from which the end of the run selects.
    let mut front: Vec<(f64, f64, Origin, Weights)> = Vec::new();
    let spec_rule = h.select_spec.map(|x| StopRule {
        max: surrogate.m,
        spec: Some(x),
    });
    let mut eval_clock = 0.0f64;
    let mut eval_point = |episode: usize,
                          learner: &Learner,
                          best: &mut Option<(f64, f64, Origin, Weights)>,
                          front: &mut Vec<(f64, f64, Origin, Weights)>,
                          history: &mut Vec<EvalPoint>,
                          progress: &mut dyn Progress|
     -> Result<(), RlError> {
        let te0 = Instant::now();
        let [v, tr, te] = eval_all(learner.weights())?;
        let val_count = match spec_rule {
            Some(rule) => {
                let agent = Agent::new(learner.weights().clone(), cfg.check_top);
                evaluate(&agent, surrogate, &val_refs, rule, cfg.check_top)?.count
            }
            None => f64::NAN,
        };
        eval_clock += te0.elapsed().as_secs_f64();
        if spec_rule.is_some() && !dominated(front, val_count, v.mg) {
            front.retain(|(c, m, _, _)| !(val_count <= *c && v.mg <= *m));
            front.push((
                val_count,
                v.mg,
                Origin::Episode(episode),
                learner.weights().frozen_copy()?,
            ));
        }
        let point = EvalPoint {
            episode: episode as u64,
            train_mg: tr.mg,
            train_rmsg: tr.rmsg,
            val_mg: v.mg,
            test_mg: te.mg,
            test_rmsg: te.rmsg,
            test_count: te.count,
            // Training time: evaluations excluded (as the PPO curves count it).
            wall_s: t0.elapsed().as_secs_f64() - eval_clock,
            val_count,
            steps: None,
            rollout_reward: None,
        };
        let count = if spec_mode { v.count } else { 0.0 };
        let improved = best
            .as_ref()
            .is_none_or(|(bc, bm, _, _)| count < *bc || (count == *bc && v.mg < *bm));
        if improved {
            *best = Some((
                count,
                v.mg,
                Origin::Episode(episode),
                learner.weights().frozen_copy()?,
            ));
        }
        progress.eval(&point, improved);
        history.push(point);
        Ok(())
    };
    // Weight averaging: the running mean of the evaluated weights from `avg_start` on, with
    // the number averaged and the first episode.
    let avg_start = h
        .average_from
        .map(|f| ((f * cfg.episodes as f64).ceil() as usize).min(cfg.episodes));
    let mut average: Option<(Weights, usize, usize)> = None;
    let add_to_average = |episode: usize,
                          w: &Weights,
                          average: &mut Option<(Weights, usize, usize)>|
     -> Result<(), RlError> {
        if avg_start.is_some_and(|s| episode >= s) {
            *average = Some(match average.take() {
                None => (w.frozen_copy()?, 1, episode),
                Some((mean, k, from)) => (mean.blend(w, 1.0 / (k + 1) as f64)?, k + 1, from),
            });
        }
        Ok(())
    };
    if use_demos {
        // The pre-trained network, before any episode of its own.
        eval_point(0, &learner, &mut best, &mut front, &mut history, progress)?;
        add_to_average(0, learner.weights(), &mut average)?;
    }
    progress.start(cfg.episodes);
    let mut recent: Vec<f64> = Vec::with_capacity(100);
    let mut env_steps = 0usize;
    let mut act = StateBatch::new(arch.m);
    let mut traj: Vec<(Snapshot, u8, f64)> = Vec::with_capacity(arch.m);
    let mut unchosen: Vec<usize> = Vec::with_capacity(arch.m);
    for ep in 0..cfg.episodes {
        let eps = epsilon(&h, ep, cfg.episodes);
        if h.lr_end_factor != 1.0 {
            let frac = ep as f64 / cfg.episodes as f64;
            learner.set_lr(h.lr * (1.0 - (1.0 - h.lr_end_factor) * frac));
        }
        let pair = rng.gen_range(0..env.num_pairs());
        traj.clear();
        let mut done = env.reset(pair)?;
        while !done {
            let snap = env.snapshot();
            let chosen = snap.set;
            let a = if rng.gen::<f64>() < eps {
                unchosen.clear();
                unchosen.extend((0..arch.m).filter(|&e| chosen & (1 << e) == 0));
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
                learner.update(&replay, &mut env, &mut rng, false)?;
            }
            if env_steps.is_multiple_of(h.target_every) {
                if let Learner::D3qn(l) = &mut learner {
                    l.sync_target()?;
                }
            }
        }
        if recent.len() == 100 {
            recent.remove(0);
        }
        recent.push(env.mg());
        progress.episode(ep + 1, recent.iter().sum::<f64>() / recent.len() as f64);

        let last = ep + 1 == cfg.episodes;
        if last || (cfg.eval_every > 0 && (ep + 1) % cfg.eval_every == 0) {
            eval_point(
                ep + 1,
                &learner,
                &mut best,
                &mut front,
                &mut history,
                progress,
            )?;
            add_to_average(ep + 1, learner.weights(), &mut average)?;
        }
    }
    // The average joins the candidates like one more evaluation (validation only).
    let mut average_report = None;
    if let Some((mean, evaluations, from_episode)) = average {
        let agent = Agent::new(mean.clone(), cfg.check_top);
        let v = evaluate(&agent, surrogate, &val_refs, stop, cfg.check_top)?;
        let val_count = match spec_rule {
            Some(rule) => Some(evaluate(&agent, surrogate, &val_refs, rule, cfg.check_top)?.count),
            None => None,
        };
        let count = if spec_mode { v.count } else { 0.0 };
        if best
            .as_ref()
            .is_none_or(|(bc, bm, _, _)| count < *bc || (count == *bc && v.mg < *bm))
        {
            best = Some((count, v.mg, Origin::Average, mean.clone()));
        }
        if let Some(c) = val_count {
            if !dominated(&front, c, v.mg) {
                front.retain(|(fc, fm, _, _)| !(c <= *fc && v.mg <= *fm));
                front.push((c, v.mg, Origin::Average, mean));
            }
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
    let (mut best_val_count, mut best_val_mg, mut kept, mut weights) =
        best.ok_or_else(|| RlError::Config("no evaluation was run".into()))?;
    if let Some(x) = h.select_spec {
        // Within the slack of the best validation MG, the fewest spec actuators, then the
        // lowest MG (the best-MG evaluation is on the front, so there is always one).
        let scores: Vec<(f64, f64)> = front.iter().map(|(c, m, _, _)| (*c, *m)).collect();
        if let Some(i) = select_within_slack(&scores, best_val_mg, h.select_slack) {
            let (c, m, e, w) = front.swap_remove(i);
            progress.message(&format!(
                "--select-spec {x}: kept {e}, {c:.2} actuators on validation in spec mode, MG {m:.5} (best MG {best_val_mg:.5}, {kept})"
            ));
            (best_val_count, best_val_mg, kept, weights) = (c, m, e, w);
        }
    }
    if let Some(a) = &mut average_report {
        a.kept = kept == Origin::Average;
    }
    // The average holds the last evaluation, so its episode is the end of the run.
    let best_episode = match kept {
        Origin::Episode(e) => e,
        Origin::Average => cfg.episodes,
    };
    if spec_mode {
        progress.message(&format!(
            "spec mode: the checkpoint kept has the fewest actuators on validation, {best_val_count:.2} on average (MG {best_val_mg:.5})"
        ));
    }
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
        demos: demo_sets,
        prefix_demos: prefix_demo_sets,
        average: average_report,
        hyper: super::Hyper {
            n_step,
            pretrain_updates,
            ..h
        },
        data,
        train_pairings: train_pairs.len(),
        val_pairings: val_pairs.len(),
        best_val_mg,
        best_episode,
        val_greedy_mg,
        wall_s: t0.elapsed().as_secs_f64(),
        demo_wall_s,
        demo_transitions: replay.demo_len(),
        int8_weight_bytes: arch.int8_weight_bytes(),
        int8_total_bytes: arch.int8_total_bytes(),
        macs_per_step: arch.macs_per_step(),
        updates: learner.updates(),
        env_steps,
        history,
    };
    Ok(TrainOutcome { weights, meta })
}

/// The transition that starts at `steps[0]` and sums the (discounted) rewards of `steps`.
pub fn make_transition(
    pair: usize,
    steps: &[(Snapshot, u8, f64)],
    next: Snapshot,
    done: bool,
    gamma: f64,
) -> Transition {
    let (state, action, _) = steps[0];
    let mut reward = 0.0;
    let mut g = 1.0;
    for s in steps {
        reward += g * s.2;
        g *= gamma;
    }
    Transition {
        pair: pair as u32,
        state,
        action,
        reward: reward as f32,
        steps: steps.len() as u8,
        next,
        done,
        demo: false,
        expert: 0,
    }
}
