//! `sapo compare`: SAPO-RL against the PPO baseline of Lutz et al. (2024) at an equal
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

use crate::plot::curves::{plot_curves, CurvesFigure, LogRow, Run, XAxis};
use crate::ppo::clock::{Stopwatch, TimeBase};
use crate::ppo::{self, PpoConfig};
use crate::problem::{Instance, Metrics, Split};
use crate::rl::{self, env::StopRule, Features, Hyper, Method, TrainConfig};
use anyhow::Context;
use sapo_core::episode::{run_episode, EpisodeWorkspace};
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
    fn label(self) -> &'static str {
        match self {
            CompareMethod::SapoRl => "SAPO-RL",
            CompareMethod::Ppo => "PPO",
        }
    }
    fn file_stem(self) -> &'static str {
        match self {
            CompareMethod::SapoRl => "sapo_rl",
            CompareMethod::Ppo => "ppo",
        }
    }
}

/// Starting point of the PPO settings (a `--ppo-config` file overrides fields of it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PpoPreset {
    /// [`PpoConfig::default`]: their algorithm with a schedule for minutes of CPU.
    Fast,
    /// [`PpoConfig::lutz2024`]: their script's settings verbatim (annealed over the budget).
    Lutz2024,
}

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Data set directory (the Lutz et al. layout); without it the built-in model is used.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Training wall-clock budget per method, seconds (evaluations not counted).
    #[arg(long)]
    pub budget_secs: f64,
    /// Actuators per solution (M).
    #[arg(long, short = 'M', value_name = "M", default_value_t = 10)]
    pub actuators: usize,
    /// Seed of both trainings.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Output folder.
    #[arg(long, default_value = "compare")]
    pub out_dir: PathBuf,
    /// Methods to train (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "sapo-rl,ppo")]
    pub methods: Vec<CompareMethod>,
    /// PPO preset.
    #[arg(long, value_enum, default_value = "fast")]
    pub ppo_preset: PpoPreset,
    /// PPO settings as JSON (any fields of `PpoConfig`; the rest come from the preset).
    #[arg(long)]
    pub ppo_config: Option<PathBuf>,
    /// What the budget measures: wall-clock time (the paper's setting, for a dedicated
    /// machine) or the process's CPU time (fair when other jobs share the machine).
    #[arg(long, value_enum, default_value = "wall")]
    pub clock: TimeBase,
    /// Evaluate every this many seconds of training (both methods; default budget / 40).
    /// PPO checks between updates, SAPO-RL converts it to episodes with the calibrated rate.
    #[arg(long)]
    pub eval_every_secs: Option<f64>,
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

/// One test pair's outcome under one method.
#[derive(Clone, Debug, Serialize)]
pub struct PairRow {
    /// Method.
    pub method: CompareMethod,
    /// Pair name.
    pub pair: String,
    /// MG after the forces.
    pub mg: f64,
    /// RMSG after the forces.
    pub rmsg: f64,
    /// Largest node distance.
    pub max_node: f64,
    /// Largest |force| (lbf).
    pub max_force: f64,
    /// Actuators used.
    pub actuators: Vec<usize>,
    /// All m forces (lbf).
    pub forces: Vec<f64>,
}

/// What one method's run gives the table and the figure.
struct MethodRun {
    summary: MethodSummary,
    pairs: Vec<PairRow>,
    curve: Vec<LogRow>,
}

/// The instance named by `--data`, or the built-in model.
fn load_instance(data: Option<&Path>) -> anyhow::Result<Instance> {
    match data {
        Some(dir) => Ok(crate::data::load_dataset(dir, None)?),
        None => crate::builtin::instance(&crate::builtin::BuiltinConfig::default())
            .map_err(|e| crate::Error::Input(e.to_string()).into()),
    }
}

/// The PPO settings of a run: preset, then the JSON overrides, then the CLI's.
pub fn ppo_config(args: &Args) -> anyhow::Result<PpoConfig> {
    let base = match args.ppo_preset {
        PpoPreset::Fast => PpoConfig::default(),
        PpoPreset::Lutz2024 => PpoConfig::lutz2024(),
    };
    let mut cfg = match &args.ppo_config {
        None => base,
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .map_err(|e| crate::Error::Input(format!("{}: {e}", path.display())))?;
            let mut value = serde_json::to_value(&base)?;
            let over: serde_json::Value = serde_json::from_str(&text)
                .map_err(|e| crate::Error::Input(format!("{}: {e}", path.display())))?;
            let (Some(obj), serde_json::Value::Object(over)) = (value.as_object_mut(), over) else {
                return Err(crate::Error::Input(format!(
                    "{}: expected a JSON object",
                    path.display()
                ))
                .into());
            };
            for (k, v) in over {
                if !obj.contains_key(&k) {
                    return Err(crate::Error::Input(format!(
                        "{}: unknown PPO setting `{k}`",
                        path.display()
                    ))
                    .into());
                }
                obj.insert(k, v);
            }
            serde_json::from_value(value)
                .map_err(|e| crate::Error::Input(format!("{}: {e}", path.display())))?
        }
    };
    cfg.n_actuators = args.actuators;
    cfg.seed = args.seed;
    cfg.budget_secs = Some(args.budget_secs);
    cfg.time_base = args.clock;
    // The budget, not a step count, ends the run; the annealing follows the clock.
    cfg.total_steps = 0;
    // Evaluate by training time, like the SAPO-RL side (default: 40 points over the budget).
    cfg.eval_every_secs = Some(args.eval_every_secs.unwrap_or(args.budget_secs / 40.0));
    cfg.eval_every_steps = u64::MAX;
    Ok(cfg)
}

fn run_ppo(instance: &Instance, cfg: &PpoConfig, out_dir: &Path) -> anyhow::Result<MethodRun> {
    let mut progress = |p: &ppo::EvalPoint| {
        eprintln!(
            "  ppo  steps {:>9}  wall {:>7.1} s  train MG {:.4} RMSG {:.4}  test MG {:.4} RMSG {:.4}  reward {:.4}",
            p.steps,
            p.wall_s,
            p.train_mg,
            p.train_rmsg,
            p.test_mg,
            p.test_rmsg,
            p.rollout_reward.unwrap_or(f64::NAN)
        );
    };
    let agent = ppo::train(instance, cfg, &mut progress)?;
    agent.save(&out_dir.join("ppo.safetensors"))?;
    let curve = &agent.meta.stats.curve;
    ppo::write_curve_csv(&out_dir.join("curve_ppo.csv"), curve)?;
    let test = instance.pairs_of(Some(Split::Test));
    let train = instance.pairs_of(Some(Split::Train));
    let test_res = ppo::eval_pairs(&agent, instance, &test)?;
    let (train_mg, train_rmsg) = ppo::mean_metrics(&ppo::eval_pairs(&agent, instance, &train)?);
    let pairs: Vec<PairRow> = test_res
        .iter()
        .map(|r| PairRow {
            method: CompareMethod::Ppo,
            pair: r.name.clone(),
            mg: r.metrics.mg,
            rmsg: r.metrics.rmsg,
            max_node: r.metrics.max_node,
            max_force: r.max_force,
            actuators: r.actuators.clone(),
            forces: r.forces.clone(),
        })
        .collect();
    let stats = &agent.meta.stats;
    Ok(MethodRun {
        summary: summarise(
            CompareMethod::Ppo,
            stats.wall_s,
            stats.steps,
            stats.steps,
            &pairs,
            train_mg,
            train_rmsg,
        ),
        pairs,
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
fn rl_config(args: &Args, episodes: usize, eval_every: usize) -> TrainConfig {
    TrainConfig {
        method: Method::SapoRl,
        actuators: args.actuators,
        mg_spec: None,
        episodes,
        seed: args.seed,
        features: Features::Paper,
        check_top: 0,
        demos: 0,
        demos_file: None,
        demo_kinds: Default::default(),
        eval_every,
        hyper: Hyper::default(),
    }
}

fn run_sapo_rl(instance: &Instance, args: &Args, out_dir: &Path) -> anyhow::Result<MethodRun> {
    // `rl::train` runs a fixed number of episodes (its epsilon schedule is set by it), so the
    // budget is turned into episodes from the rate of a short calibration run, measured after
    // the replay warm-up.
    let mut cal = RlClock::new(args.clock, false);
    rl::train(
        instance,
        &rl_config(args, RL_CALIBRATION_EPISODES, 0),
        &mut cal,
    )?;
    // Episodes before the first update (the replay warm-up) are cheap; time them apart.
    let warm =
        (Hyper::default().warmup / args.actuators.max(1)).clamp(1, RL_CALIBRATION_EPISODES / 2);
    let half = RL_CALIBRATION_EPISODES / 2;
    let at = |k: usize| cal.at_episode.get(k - 1).copied();
    let (Some(t_warm), Some(t_half), Some(t_end)) =
        (at(warm), at(half), at(RL_CALIBRATION_EPISODES))
    else {
        anyhow::bail!("SAPO-RL calibration run reported no episode timings");
    };
    if t_end <= t_half {
        anyhow::bail!("SAPO-RL calibration run measured no training time");
    }
    let per_episode = (t_end - t_half) / (RL_CALIBRATION_EPISODES - half) as f64;
    let episodes = if args.budget_secs <= t_warm {
        ((warm as f64 * args.budget_secs / t_warm) as usize).max(1)
    } else {
        warm + ((args.budget_secs - t_warm) / per_episode) as usize
    };
    let eval_every_s = args.eval_every_secs.unwrap_or(args.budget_secs / 40.0);
    let eval_every = ((eval_every_s / per_episode) as usize).clamp(1, episodes);
    println!(
        "  SAPO-RL: {:.1} ms per episode in calibration -> {episodes} episodes, evaluation every {eval_every}",
        per_episode * 1e3
    );
    let mut clock = RlClock::new(args.clock, true);
    let outcome = rl::train(instance, &rl_config(args, episodes, eval_every), &mut clock)?;
    rl::checkpoint::save(
        &out_dir.join("sapo_rl.safetensors"),
        &outcome.weights,
        &outcome.meta,
    )?;

    let mut curve_csv =
        String::from("episode,train_mg,train_rmsg,test_mg,test_rmsg,wall_s,val_mg,test_count\n");
    for (p, t) in &clock.points {
        curve_csv.push_str(&format!(
            "{},{},{},{},{},{:.3},{},{}\n",
            p.episode, p.train_mg, p.train_rmsg, p.test_mg, p.test_rmsg, t, p.val_mg, p.test_count
        ));
    }
    let curve_path = out_dir.join("curve_sapo_rl.csv");
    std::fs::write(&curve_path, curve_csv)
        .with_context(|| format!("writing {}", curve_path.display()))?;

    // The selected checkpoint (best validation MG) on every test pair, plain greedy.
    let agent = outcome.agent();
    let plant = instance.surrogate.plant()?;
    let stop = StopRule {
        max: args.actuators,
        spec: None,
    };
    let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
    let m = instance.surrogate.m;
    let mut run_pairs = |split: Split| -> anyhow::Result<Vec<PairRow>> {
        let mut rows = Vec::new();
        for p in instance.pairs_of(Some(split)) {
            let mut policy = agent.clone();
            let out = run_episode(&plant, &p.psi, stop.to_core(), &mut policy, 0, &mut ws)
                .map_err(rl::RlError::from)?;
            let forces = out.forces[..m].to_vec();
            let metrics = Metrics::of(&instance.surrogate.apply(&p.psi, &forces));
            let mut actuators: Vec<usize> = out.set.iter().map(|&e| e as usize).collect();
            actuators.sort_unstable();
            rows.push(PairRow {
                method: CompareMethod::SapoRl,
                pair: p.name.clone(),
                mg: metrics.mg,
                rmsg: metrics.rmsg,
                max_node: metrics.max_node,
                max_force: forces.iter().fold(0.0f64, |a, f| a.max(f.abs())),
                actuators,
                forces,
            });
        }
        Ok(rows)
    };
    let pairs = run_pairs(Split::Test)?;
    let train_rows = run_pairs(Split::Train)?;
    let k = train_rows.len().max(1) as f64;
    let train_mg = train_rows.iter().map(|r| r.mg).sum::<f64>() / k;
    let train_rmsg = train_rows.iter().map(|r| r.rmsg).sum::<f64>() / k;
    let meta = &outcome.meta;
    println!(
        "  SAPO-RL: best validation MG {:.4} at episode {} of {}",
        meta.best_val_mg, meta.best_episode, meta.episodes
    );
    Ok(MethodRun {
        summary: summarise(
            CompareMethod::SapoRl,
            clock.train_s,
            meta.episodes as u64,
            meta.env_steps as u64,
            &pairs,
            train_mg,
            train_rmsg,
        ),
        pairs,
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

fn summarise(
    method: CompareMethod,
    train_wall_s: f64,
    episodes: u64,
    steps: u64,
    pairs: &[PairRow],
    train_mg: f64,
    train_rmsg: f64,
) -> MethodSummary {
    let k = pairs.len().max(1) as f64;
    let mean = |f: &dyn Fn(&PairRow) -> f64| pairs.iter().map(f).sum::<f64>() / k;
    MethodSummary {
        method,
        train_wall_s,
        episodes,
        steps,
        test_pairs: pairs.len(),
        test_mg: mean(&|p| p.mg),
        test_rmsg: mean(&|p| p.rmsg),
        test_max_node: mean(&|p| p.max_node),
        test_max_force_mean: mean(&|p| p.max_force),
        test_max_force: pairs.iter().fold(0.0f64, |a, p| a.max(p.max_force)),
        test_actuators: mean(&|p| p.actuators.len() as f64),
        train_mg,
        train_rmsg,
    }
}

fn write_table_csv(path: &Path, rows: &[MethodSummary]) -> anyhow::Result<()> {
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
    std::fs::write(path, s).with_context(|| format!("writing {}", path.display()))
}

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    // One matmul thread, as `sapo train` (deterministic, polite on a shared machine); an
    // explicit RAYON_NUM_THREADS wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    if !(args.budget_secs > 0.0 && args.budget_secs.is_finite()) {
        return Err(crate::Error::Input(format!(
            "--budget-secs {} must be positive",
            args.budget_secs
        ))
        .into());
    }
    if args
        .eval_every_secs
        .is_some_and(|s| !(s > 0.0 && s.is_finite()))
    {
        return Err(crate::Error::Input("--eval-every-secs must be positive".into()).into());
    }
    if args.methods.is_empty() {
        return Err(crate::Error::Input("--methods is empty".into()).into());
    }
    let instance = load_instance(args.data.as_deref())?;
    if args.actuators == 0 || args.actuators > instance.surrogate.m {
        return Err(crate::Error::Input(format!(
            "--actuators {} outside 1..={}",
            args.actuators, instance.surrogate.m
        ))
        .into());
    }
    std::fs::create_dir_all(&args.out_dir)
        .with_context(|| format!("creating {}", args.out_dir.display()))?;
    let ppo_cfg = ppo_config(&args)?;
    let source = match &args.data {
        Some(d) => d.display().to_string(),
        None => "builtin".to_string(),
    };
    if args.clock == TimeBase::Cpu && crate::ppo::clock::process_cpu_s().is_none() {
        return Err(crate::Error::Input("--clock cpu needs /proc/self/stat (Linux)".into()).into());
    }
    println!(
        "compare: budget {} s ({} time) per method, M = {}, seed {}, data {}, {} training pairings, {} test pairs",
        args.budget_secs,
        match args.clock {
            TimeBase::Wall => "wall-clock",
            TimeBase::Cpu => "CPU",
        },
        args.actuators,
        args.seed,
        source,
        instance.training_pairings().len(),
        instance.pairs_of(Some(Split::Test)).len()
    );
    println!(
        "  PPO: rollout {} x {}, minibatch {}, {} epochs, lr {:e}{}, log_std {}{}, clip {}, hidden {:?}, obs x{}",
        ppo_cfg.n_envs,
        ppo_cfg.n_steps,
        ppo_cfg.minibatch_size,
        ppo_cfg.epochs,
        ppo_cfg.lr,
        if ppo_cfg.anneal_lr { " annealed" } else { "" },
        ppo_cfg.log_std_init,
        if ppo_cfg.learn_log_std { " learned" } else { " fixed" },
        ppo_cfg.clip,
        ppo_cfg.hidden,
        ppo_cfg.obs_scale
    );

    let mut runs = Vec::new();
    for &method in &args.methods {
        println!("training {} for {} s ...", method.label(), args.budget_secs);
        let run = match method {
            CompareMethod::Ppo => run_ppo(&instance, &ppo_cfg, &args.out_dir)?,
            CompareMethod::SapoRl => run_sapo_rl(&instance, &args, &args.out_dir)?,
        };
        let s = &run.summary;
        println!(
            "  {}: {:.1} s, {} episodes: test MG {:.4}, RMSG {:.4}, max force {:.0} lbf",
            method.label(),
            s.train_wall_s,
            s.episodes,
            s.test_mg,
            s.test_rmsg,
            s.test_max_force
        );
        runs.push((method, run));
    }

    let summaries: Vec<MethodSummary> = runs.iter().map(|(_, r)| r.summary.clone()).collect();
    write_table_csv(&args.out_dir.join("compare.csv"), &summaries)?;
    let json = serde_json::json!({
        "budget_secs": args.budget_secs,
        "clock": args.clock,
        "actuators": args.actuators,
        "seed": args.seed,
        "data": source,
        "training_pairings": instance.training_pairings().len(),
        "ppo_config": ppo_cfg,
        "methods": summaries,
        "test_pairs": runs.iter().flat_map(|(_, r)| r.pairs.iter()).collect::<Vec<_>>(),
    });
    let json_path = args.out_dir.join("compare.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&json)? + "\n")
        .with_context(|| format!("writing {}", json_path.display()))?;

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
        fig.clock = match args.clock {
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
            args.actuators,
            args.budget_secs,
            match args.clock {
                TimeBase::Wall => "",
                TimeBase::Cpu => " of CPU time (x axis: CPU time)",
            }
        ));
        let written = plot_curves(&fig, &args.out_dir.join(stem))?;
        println!(
            "wrote {} and {}",
            written.png.display(),
            written.svg.display()
        );
    }
    println!(
        "wrote {} and {}",
        args.out_dir.join("compare.csv").display(),
        json_path.display()
    );
    Ok(())
}
