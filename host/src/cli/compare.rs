//! `sapo compare`: parses the options, loads the problem and prints progress; the runs, the
//! table, the JSON and the figures are [`crate::compare`]'s (its docs list the outputs).

use crate::compare::{self, CompareConfig, CompareMethod, MethodRun};
use crate::ppo::clock::TimeBase;
use crate::ppo::PpoConfig;
use crate::problem::Split;
use std::path::PathBuf;

/// Starting point of the PPO settings (a `--ppo-config` file overrides fields of it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PpoPreset {
    /// The default PPO settings: their algorithm with a schedule for minutes of CPU.
    Fast,
    /// Their script's settings verbatim (annealed over the budget).
    Lutz2024,
}

/// Arguments.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The problem: a data set (`--data DIR`, `--pairs`, `--surrogate`) or the built-in model.
    #[command(flatten)]
    pub data: crate::args::DataArgs,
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
    #[arg(long, value_name = "DIR", default_value = "compare")]
    pub out_dir: PathBuf,
    /// Methods to train (comma-separated).
    #[arg(long, value_enum, value_delimiter = ',', default_value = "sapo-rl,ppo")]
    pub methods: Vec<CompareMethod>,
    /// PPO preset.
    #[arg(long, value_enum, default_value = "fast")]
    pub ppo_preset: PpoPreset,
    /// PPO settings as JSON (any fields of `PpoConfig`; the rest come from the preset).
    #[arg(long, value_name = "FILE")]
    pub ppo_config: Option<PathBuf>,
    /// What the budget measures: wall-clock time (the paper's setting, for a dedicated
    /// machine) or the process's CPU time (fair when other jobs share the machine).
    #[arg(long, value_enum, default_value = "wall")]
    pub clock: TimeBase,
    /// No progress on standard error (the files written are still listed on stdout).
    #[arg(long)]
    pub quiet: bool,
    /// Evaluate every this many seconds of training (both methods; default budget / 40).
    /// PPO checks between updates, SAPO-RL converts it to episodes with the calibrated rate.
    #[arg(long)]
    pub eval_every_secs: Option<f64>,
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

/// Runs the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    // Progress goes to standard error, and nowhere with --quiet.
    macro_rules! progress {
        ($($t:tt)*) => {
            if !args.quiet {
                eprintln!($($t)*);
            }
        };
    }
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
    crate::output::check_output_dir(&args.out_dir, "--out-dir")?;
    let instance = args.data.load_for_training()?;
    if args.actuators == 0 || args.actuators > instance.surrogate.m {
        return Err(crate::Error::Input(format!(
            "--actuators {} outside 1..={}",
            args.actuators, instance.surrogate.m
        ))
        .into());
    }
    let ppo_cfg = ppo_config(&args)?;
    let provenance =
        crate::output::Provenance::of(&args.data, &instance, None)?.with_seed(args.seed);
    let source = provenance.data.clone();
    if args.clock == TimeBase::Cpu && crate::ppo::clock::process_cpu_s().is_none() {
        return Err(crate::Error::Input("--clock cpu needs /proc/self/stat (Linux)".into()).into());
    }
    progress!(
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
    progress!(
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

    let cfg = CompareConfig {
        budget_secs: args.budget_secs,
        actuators: args.actuators,
        seed: args.seed,
        out_dir: args.out_dir.clone(),
        methods: args.methods.clone(),
        clock: args.clock,
        eval_every_secs: args.eval_every_secs,
        quiet: args.quiet,
    };
    let mut runs = Vec::new();
    for &method in &args.methods {
        progress!("training {} for {} s ...", method.label(), args.budget_secs);
        let run: MethodRun = compare::run_method(&instance, &cfg, &ppo_cfg, method)?;
        let s = &run.summary;
        progress!(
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

    for path in compare::write_outputs(&instance, &cfg, &ppo_cfg, &provenance, &runs)? {
        println!("wrote {}", path.display());
    }
    Ok(())
}
