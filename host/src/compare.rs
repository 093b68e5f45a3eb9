//! The run logic of `sapo compare` (the CLI module only parses, loads and prints): SAPO-RL against the PPO baseline of Lutz et al. (2024) at an equal
//! wall-clock training budget, on the same training pairs (the SAPO-RL paper's section 4.2,
//! figures 7 and 8, table 1).
//!
//! Both methods train on the ordered pairings of the training shapes only, each for
//! `--budget-secs` of training time (periodic evaluations excluded), and are then evaluated
//! on the test pairs at M = `--actuators`: mean MG, mean RMSG, largest node distance and force.
//!
//! Outputs in `--out-dir`:
//! - `compare.csv`: one row per method (the table); `compare.json`: the same with the
//!   settings and every test pair's result;
//! - `curve_<method>.csv`: the learning curve (`episode,train_mg,train_rmsg,test_mg,test_rmsg,
//!   wall_s,...`);
//! - `curves_test.{png,svg}` and `curves_train.{png,svg}`: mean MG and RMSG against training
//!   wall time for both methods (log gap axis: PPO starts near the initial gap);
//! - the trained agents (`ppo.safetensors` + `.json`, `sapo_rl.safetensors` + `.json`).

use crate::eval::{Means, PairResult};
use crate::plot::curves::{plot_curves, CurvesFigure, LogRow, Run, XAxis};
use crate::ppo::clock::{Stopwatch, TimeBase};
use crate::ppo::{self, PpoConfig};
use crate::problem::{Instance, Split};
use crate::rl::{self, env::StopRule, Features, Hyper, Method, RlError, TrainConfig};
use sapo_core::plan::episode::{run_episode, EpisodeWorkspace};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A method `compare` can train.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CompareMethod {
    /// SAPO-RL (dueling double DQN over actuator picks, the LP sets the forces).
    SapoRl,
    /// PPO on the force vector (Lutz et al. 2024).
    Ppo,
}

impl CompareMethod {
    /// The name in tables and legends.
    pub fn label(self) -> &'static str {
        match self {
            CompareMethod::SapoRl => "SAPO-RL",
            CompareMethod::Ppo => "PPO",
        }
    }
    /// The stem of its output files.
    pub fn file_stem(self) -> &'static str {
        match self {
            CompareMethod::SapoRl => "sapo_rl",
            CompareMethod::Ppo => "ppo",
        }
    }
}

/// The settings of a comparison (what `sapo compare` parses into).
#[derive(Clone, Debug)]
pub struct CompareConfig {
    /// Training budget per method, seconds (evaluations not counted).
    pub budget_secs: f64,
    /// Actuators per solution (M).
    pub actuators: usize,
    /// Seed of both trainings.
    pub seed: u64,
    /// Output folder.
    pub out_dir: PathBuf,
    /// Methods to train, in order.
    pub methods: Vec<CompareMethod>,
    /// What the budget measures.
    pub clock: TimeBase,
    /// Evaluate every this many seconds of training (default budget / 40).
    pub eval_every_secs: Option<f64>,
    /// No progress on standard error.
    pub quiet: bool,
}

/// One method's row of the table.
#[derive(Clone, Debug, Serialize)]
pub struct MethodSummary {
    /// Which method.
    pub method: CompareMethod,
    /// Training wall time actually used (s, evaluations excluded).
    pub train_wall_s: f64,
    /// Episodes trained.
    pub episodes: u64,
    /// Environment steps trained.
    pub steps: u64,
    /// Test pairs evaluated.
    pub test_pairs: usize,
    /// Mean MG over the test pairs.
    pub test_mg: f64,
    /// Mean RMSG over the test pairs.
    pub test_rmsg: f64,
    /// Mean of the per-pair largest node distance.
    pub test_max_node: f64,
    /// Mean of the per-pair largest |force| (lbf).
    pub test_max_force_mean: f64,
    /// Largest |force| over all test pairs (lbf).
    pub test_max_force: f64,
    /// Mean actuators used per test pair.
    pub test_actuators: f64,
    /// Mean MG over the data set's train pairs.
    pub train_mg: f64,
    /// Mean RMSG over the train pairs.
    pub train_rmsg: f64,
}

/// One test pair's outcome under one method: the host's evaluation record with the method.
#[derive(Clone, Debug, Serialize)]
pub struct ComparePair {
    /// Method.
    pub method: CompareMethod,
    /// The record ([`PairResult`], as `sapo eval` writes it).
    #[serde(flatten)]
    pub result: PairResult,
}

/// What one method's run gives the table and the figure.
#[derive(Clone, Debug)]
pub struct MethodRun {
    /// The table's row.
    pub summary: MethodSummary,
    /// Every test pair.
    pub pairs: Vec<ComparePair>,
    /// The learning curve (training time on the x axis).
    pub curve: Vec<LogRow>,
}

fn run_ppo(
    instance: &Instance,
    ppo_cfg: &PpoConfig,
    out_dir: &Path,
    quiet: bool,
) -> crate::Result<MethodRun> {
    let mut progress = |p: &ppo::EvalPoint| {
        if quiet {
            return;
        }
        eprintln!(
            "  ppo  steps {:>9}  wall {:>7.1} s  train MG {:.4} RMSG {:.4}  test MG {:.4} RMSG {:.4}  reward {:.4}",
            p.steps.unwrap_or(p.episode),
            p.wall_s,
            p.train_mg,
            p.train_rmsg,
            p.test_mg,
            p.test_rmsg,
            p.rollout_reward.unwrap_or(f64::NAN)
        );
    };
    let agent = ppo::train(instance, ppo_cfg, &mut progress)?;
    agent.save(&out_dir.join("ppo.safetensors"))?;
    let curve = &agent.meta.stats.curve;
    ppo::write_curve_csv(&out_dir.join("curve_ppo.csv"), curve)?;
    let test = instance.pairs_of(Some(Split::Test));
    let train = instance.pairs_of(Some(Split::Train));
    let pairs = ppo::eval_pairs(&agent, instance, &test)?;
    let train = Means::of(&ppo::eval_pairs(&agent, instance, &train)?);
    let stats = &agent.meta.stats;
    Ok(MethodRun {
        summary: summarise(
            CompareMethod::Ppo,
            stats.wall_s,
            stats.steps,
            stats.steps,
            &pairs,
            &train,
        ),
        pairs: with_method(CompareMethod::Ppo, pairs),
        curve: curve
            .iter()
            .map(|p| LogRow {
                episode: p.episode as f64,
                train_mg: finite(p.train_mg),
                train_rmsg: finite(p.train_rmsg),
                test_mg: finite(p.test_mg),
                test_rmsg: finite(p.test_rmsg),
                wall_s: Some(p.wall_s),
            })
            .collect(),
    })
}

/// Times a SAPO-RL run through its progress callbacks: training time is the time between
/// episode ends, minus the evaluations (which run between an episode's end and the `eval`
/// callback), on the chosen time base, so it is comparable with PPO's `wall_s`.
struct RlClock {
    verbose: bool,
    base: TimeBase,
    watch: Option<Stopwatch>,
    last: f64,
    train_s: f64,
    /// Training time at the end of each episode (index = episode - 1).
    at_episode: Vec<f64>,
    /// Each evaluation with the training time at which it was taken.
    points: Vec<(rl::EvalPoint, f64)>,
}

impl RlClock {
    fn new(base: TimeBase, verbose: bool) -> RlClock {
        RlClock {
            verbose,
            base,
            watch: None,
            last: 0.0,
            train_s: 0.0,
            at_episode: Vec::new(),
            points: Vec::new(),
        }
    }

    fn now(&self) -> f64 {
        self.watch.as_ref().map_or(0.0, Stopwatch::secs)
    }
}

impl rl::Progress for RlClock {
    fn start(&mut self, episodes: usize) {
        self.at_episode.reserve(episodes);
        self.watch = Stopwatch::started(self.base);
        self.last = self.now();
    }
    fn episode(&mut self, _done: usize, _recent_mg: f64) {
        let now = self.now();
        self.train_s += now - self.last;
        self.last = now;
        self.at_episode.push(self.train_s);
    }
    fn eval(&mut self, p: &rl::EvalPoint, best: bool) {
        self.points.push((*p, self.train_s));
        if self.verbose {
            eprintln!(
                "  sapo-rl  episode {:>6}  train {:>7.1} s  val MG {:.4}{}  train MG {:.4} RMSG {:.4}  test MG {:.4} RMSG {:.4}",
                p.episode,
                self.train_s,
                p.val_mg,
                if best { "*" } else { " " },
                p.train_mg,
                p.train_rmsg,
                p.test_mg,
                p.test_rmsg
            );
        }
        self.last = self.now();
    }
    fn message(&mut self, msg: &str) {
        if self.verbose {
            eprintln!("  sapo-rl  {msg}");
        }
    }
}

/// Episodes of the SAPO-RL calibration run (its steady-state rate sets the episode count).
const RL_CALIBRATION_EPISODES: usize = 150;

/// The paper's SAPO-RL: dueling double DQN, its features, plain greedy evaluation, no
/// demonstrations, the `rl` defaults for everything else.
fn rl_config(cfg: &CompareConfig, episodes: usize, eval_every: usize) -> TrainConfig {
    TrainConfig {
        method: Method::SapoRl,
        actuators: cfg.actuators,
        mg_spec: None,
        episodes,
        seed: cfg.seed,
        features: Features::Paper,
        check_top: 0,
        demos: 0,
        demos_file: None,
        prefix_demos: Vec::new(),
        demo_kinds: Default::default(),
        eval_every,
        hyper: Hyper::default(),
    }
}

fn run_sapo_rl(
    instance: &Instance,
    cfg: &CompareConfig,
    out_dir: &Path,
) -> crate::Result<MethodRun> {
    // `rl::train` runs a fixed number of episodes (its epsilon schedule is set by it), so the
    // budget is turned into episodes from the rate of a short calibration run, measured after
    // the replay warm-up.
    let mut cal = RlClock::new(cfg.clock, false);
    rl::train(
        instance,
        &rl_config(cfg, RL_CALIBRATION_EPISODES, 0),
        &mut cal,
    )?;
    // Episodes before the first update (the replay warm-up) are cheap; time them apart.
    let warm =
        (Hyper::default().warmup / cfg.actuators.max(1)).clamp(1, RL_CALIBRATION_EPISODES / 2);
    let half = RL_CALIBRATION_EPISODES / 2;
    let at = |k: usize| cal.at_episode.get(k - 1).copied();
    let (Some(t_warm), Some(t_half), Some(t_end)) =
        (at(warm), at(half), at(RL_CALIBRATION_EPISODES))
    else {
        return Err(
            RlError::Config("SAPO-RL calibration run reported no episode timings".into()).into(),
        );
    };
    if t_end <= t_half {
        return Err(
            RlError::Config("SAPO-RL calibration run measured no training time".into()).into(),
        );
    }
    let per_episode = (t_end - t_half) / (RL_CALIBRATION_EPISODES - half) as f64;
    let episodes = if cfg.budget_secs <= t_warm {
        ((warm as f64 * cfg.budget_secs / t_warm) as usize).max(1)
    } else {
        warm + ((cfg.budget_secs - t_warm) / per_episode) as usize
    };
    let eval_every_s = cfg.eval_every_secs.unwrap_or(cfg.budget_secs / 40.0);
    let eval_every = ((eval_every_s / per_episode) as usize).clamp(1, episodes);
    if !cfg.quiet {
        eprintln!(
            "  SAPO-RL: {:.1} ms per episode in calibration -> {episodes} episodes, evaluation every {eval_every}",
            per_episode * 1e3
        );
    }
    let mut clock = RlClock::new(cfg.clock, !cfg.quiet);
    let outcome = rl::train(instance, &rl_config(cfg, episodes, eval_every), &mut clock)?;
    rl::checkpoint::save(
        &out_dir.join("sapo_rl.safetensors"),
        &outcome.weights,
        &outcome.meta,
    )?;

    // The compare run's own clock (wall or CPU) replaces the trainer's.
    let points: Vec<rl::EvalPoint> = clock
        .points
        .iter()
        .map(|&(p, t)| rl::EvalPoint { wall_s: t, ..p })
        .collect();
    let curve_path = out_dir.join("curve_sapo_rl.csv");
    crate::curve::write_csv(&curve_path, &points)
        .map_err(|e| crate::Error::write(&curve_path, e))?;

    // The selected checkpoint (best validation MG) on every test pair, plain greedy.
    let agent = outcome.agent();
    let plant = instance
        .surrogate
        .plant()
        .map_err(crate::eval::EvalError::from)?;
    let stop = StopRule {
        max: cfg.actuators,
        spec: None,
    };
    let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
    let m = instance.surrogate.m;
    let mut run_pairs = |split: Split| -> crate::Result<Vec<PairResult>> {
        let mut rows = Vec::new();
        for p in instance.pairs_of(Some(split)) {
            let mut policy = agent.clone();
            let out = run_episode(&plant, &p.psi, stop.to_core(), &mut policy, 0, &mut ws)
                .map_err(rl::RlError::from)?;
            let (set, forces) = (out.set.to_vec(), &out.forces[..m]);
            rows.push(PairResult::measure(
                &p.name,
                &instance.surrogate,
                &p.psi,
                forces,
                set,
                None,
            ));
        }
        Ok(rows)
    };
    let pairs = run_pairs(Split::Test)?;
    let train = Means::of(&run_pairs(Split::Train)?);
    let meta = &outcome.meta;
    if !cfg.quiet {
        eprintln!(
            "  SAPO-RL: best validation MG {:.4} at episode {} of {}",
            meta.best_val_mg, meta.best_episode, meta.episodes
        );
    }
    Ok(MethodRun {
        summary: summarise(
            CompareMethod::SapoRl,
            clock.train_s,
            meta.episodes as u64,
            meta.env_steps as u64,
            &pairs,
            &train,
        ),
        pairs: with_method(CompareMethod::SapoRl, pairs),
        curve: clock
            .points
            .iter()
            .map(|(p, t)| LogRow {
                episode: p.episode as f64,
                train_mg: finite(p.train_mg),
                train_rmsg: finite(p.train_rmsg),
                test_mg: finite(p.test_mg),
                test_rmsg: finite(p.test_rmsg),
                wall_s: Some(*t),
            })
            .collect(),
    })
}

fn finite(v: f64) -> Option<f64> {
    v.is_finite().then_some(v)
}

fn with_method(method: CompareMethod, pairs: Vec<PairResult>) -> Vec<ComparePair> {
    pairs
        .into_iter()
        .map(|result| ComparePair { method, result })
        .collect()
}

fn summarise(
    method: CompareMethod,
    train_wall_s: f64,
    episodes: u64,
    steps: u64,
    pairs: &[PairResult],
    train: &Means,
) -> MethodSummary {
    let test = Means::of(pairs);
    MethodSummary {
        method,
        train_wall_s,
        episodes,
        steps,
        test_pairs: pairs.len(),
        test_mg: test.mg,
        test_rmsg: test.rmsg,
        test_max_node: test.max_node,
        test_max_force_mean: test.max_force,
        test_max_force: pairs.iter().fold(0.0f64, |a, p| a.max(p.max_force)),
        test_actuators: test.actuators,
        train_mg: train.mg,
        train_rmsg: train.rmsg,
    }
}

fn write_table_csv(path: &Path, rows: &[MethodSummary]) -> crate::Result<()> {
    let mut s = String::from(
        "method,train_wall_s,episodes,steps,test_pairs,test_mg,test_rmsg,test_max_node,\
         test_max_force_mean,test_max_force,test_actuators,train_mg,train_rmsg\n",
    );
    for r in rows {
        s.push_str(&format!(
            "{},{:.3},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.method.file_stem().replace('_', "-"),
            r.train_wall_s,
            r.episodes,
            r.steps,
            r.test_pairs,
            r.test_mg,
            r.test_rmsg,
            r.test_max_node,
            r.test_max_force_mean,
            r.test_max_force,
            r.test_actuators,
            r.train_mg,
            r.train_rmsg
        ));
    }
    std::fs::write(path, s).map_err(|e| crate::Error::write(path, e))
}

/// Trains and evaluates one method (saving its agent and curve in `cfg.out_dir`).
pub fn run_method(
    instance: &Instance,
    cfg: &CompareConfig,
    ppo_cfg: &PpoConfig,
    method: CompareMethod,
) -> crate::Result<MethodRun> {
    match method {
        CompareMethod::Ppo => run_ppo(instance, ppo_cfg, &cfg.out_dir, cfg.quiet),
        CompareMethod::SapoRl => run_sapo_rl(instance, cfg, &cfg.out_dir),
    }
}

/// Writes `compare.csv`, `compare.json` (with the run's `provenance`: the data, its plant
/// fingerprint, the seed) and the two curve figures to `cfg.out_dir`; returns the files written.
pub fn write_outputs(
    instance: &Instance,
    cfg: &CompareConfig,
    ppo_cfg: &PpoConfig,
    provenance: &crate::output::Provenance,
    runs: &[(CompareMethod, MethodRun)],
) -> crate::Result<Vec<PathBuf>> {
    let mut written = Vec::new();
    let summaries: Vec<MethodSummary> = runs.iter().map(|(_, r)| r.summary.clone()).collect();
    let csv_path = cfg.out_dir.join("compare.csv");
    write_table_csv(&csv_path, &summaries)?;
    written.push(csv_path);
    let json = serde_json::json!({
        "provenance": provenance,
        "budget_secs": cfg.budget_secs,
        "clock": cfg.clock,
        "actuators": cfg.actuators,
        "seed": cfg.seed,
        "data": provenance.data,
        "training_pairings": instance.training_pairings().len(),
        "ppo_config": ppo_cfg,
        "methods": summaries,
        "test_pairs": runs.iter().flat_map(|(_, r)| r.pairs.iter()).collect::<Vec<_>>(),
    });
    let json_path = cfg.out_dir.join("compare.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&json)? + "\n")
        .map_err(|e| crate::Error::write(&json_path, e))?;
    written.push(json_path);

    let plot_runs: Vec<Run> = runs
        .iter()
        .map(|(m, r)| Run {
            label: m.label().to_string(),
            rows: r.curve.clone(),
        })
        .collect();
    for (split, stem) in [(Split::Test, "curves_test"), (Split::Train, "curves_train")] {
        let mut fig = CurvesFigure::new(plot_runs.clone(), Vec::new(), split);
        fig.x = XAxis::Wall;
        fig.clock = match cfg.clock {
            TimeBase::Wall => "wall-clock",
            TimeBase::Cpu => "CPU",
        };
        fig.log_y = true;
        fig.title = Some(format!(
            "{} pairs, M = {}, equal budget {} s{}",
            if split == Split::Test {
                "Test"
            } else {
                "Training"
            },
            cfg.actuators,
            cfg.budget_secs,
            match cfg.clock {
                TimeBase::Wall => "",
                TimeBase::Cpu => " of CPU time (x axis: CPU time)",
            }
        ));
        let w = plot_curves(&fig, &cfg.out_dir.join(stem))?;
        written.extend([w.png, w.svg]);
    }
    Ok(written)
}
