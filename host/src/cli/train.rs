//! `sapo train`: trains a SAPO-RL (D3QN) or SAPO-ReEs (reward estimator) agent on the
//! training pairings of the data set (or of the built-in model without `--data`), keeps the
//! checkpoint with the best validation MG, and writes it as `--out` (safetensors) plus
//! `--out`.json (architecture, settings, outcome). `--method ppo` trains the PPO baseline of
//! Lutz et al. (2024) instead ([`crate::ppo`]).
//!
//! ```text
//! sapo train --data ../shared/data/lutz2024 --method sapo-rl --actuators 10 \
//!     --episodes 8000 --seed 1 --out agent.safetensors --curves curve.csv
//! ```

use std::io::IsTerminal;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use crate::rl::{self, EvalPoint, Features, Hyper, Method, TrainConfig};
use crate::Instance;

/// Which learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum MethodArg {
    /// Dueling Double DQN (the paper's SAPO-RL).
    SapoRl,
    /// Reward estimator + greedy (the paper's SAPO-ReEs ablation).
    SapoRees,
    /// PPO on the forces (the baseline of Lutz et al. 2024).
    Ppo,
}

/// Arguments of `sapo train`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The problem: a data set (`--data DIR`, `--pairs`, `--surrogate`) or the built-in model.
    #[command(flatten)]
    pub data: crate::args::DataArgs,
    /// No progress (bar, evaluations) on standard error; the summary (standard output) and
    /// the warnings remain.
    #[arg(long)]
    pub quiet: bool,
    /// Learner.
    #[arg(long, value_enum, default_value = "sapo-rl")]
    pub method: MethodArg,
    /// Actuators per episode M (the cap with --mg-spec).
    #[arg(long, short = 'M', value_name = "M", default_value_t = 10)]
    pub actuators: usize,
    /// End each episode as soon as the max gap is at or below this (paper 4.4).
    #[arg(long)]
    pub mg_spec: Option<f64>,
    /// Training episodes (PPO: environment steps).
    #[arg(long, default_value_t = 5000)]
    pub episodes: usize,
    /// Seed of every random draw.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Checkpoint to write (safetensors; the sidecar is FILE.json).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// State features: the paper's [u, psi] (`paper`), with the normalised gap vector
    /// appended (`delta`), with the LP-duals term of the advantage (`duals`: each candidate's
    /// first-order gain |lambda^T u_e| h_e over the largest), or both (`delta-duals`).
    #[arg(long, value_enum, default_value = "paper")]
    pub features: Features,
    /// At evaluation (validation, the curves), LP-check the K best candidates by score and
    /// take the best (1 = the plain policy, as `eval`, `sim` and `export` default to).
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub check_top: u8,
    /// Seed the replay with demonstrations along the certified optima of N training pairings
    /// (solved here); with --demos-file, use N of the file's optima (0 = all of them).
    #[arg(long, default_value_t = 0)]
    pub demos: usize,
    /// Episodes between evaluations (default: episodes / 40).
    #[arg(long)]
    pub eval_every: Option<usize>,
    /// Write the periodic evaluations as CSV.
    #[arg(long, value_name = "FILE")]
    pub curves: Option<PathBuf>,
    /// Discount (1 = the paper's finite horizon; below 1 favours short spec-mode episodes).
    #[arg(long, default_value_t = 1.0)]
    pub gamma: f64,
    /// n of the n-step return (1 = the paper).
    #[arg(long, default_value_t = 1)]
    pub n_step: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 5e-4)]
    pub lr: f64,
    /// Final learning rate as a fraction of --lr (linear decay; 1 = constant, the paper).
    #[arg(long, default_value_t = 1.0)]
    pub lr_end_factor: f64,
    /// Minibatch size.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Hidden width.
    #[arg(long, default_value_t = 64)]
    pub hidden: usize,
    /// Initial exploration rate (default: 1, or the final rate with --demos, whose pre-trained
    /// policy needs no random start).
    #[arg(long)]
    pub eps_start: Option<f64>,
    /// Final exploration rate (the paper's 0.1).
    #[arg(long, default_value_t = 0.1)]
    pub eps_end: f64,
    /// Fraction of the episodes over which epsilon decays from its initial to its final rate.
    #[arg(long, default_value_t = 0.3)]
    pub eps_fraction: f64,
    /// Training pairings held out for checkpoint selection.
    #[arg(long, default_value_t = 60)]
    pub val_pairings: usize,
    /// DQfD margin for non-expert actions (with --demos).
    #[arg(long, default_value_t = 0.05)]
    pub margin: f64,
    /// Weight of the large-margin loss (with --demos; 0 = TD only).
    #[arg(long, default_value_t = 10.0)]
    pub margin_weight: f64,
    /// Updates on demonstrations alone before the first episode (with --demos); 0 = the
    /// length given by --pretrain-epochs.
    #[arg(long, default_value_t = 0)]
    pub pretrain_updates: usize,
    /// Pre-training length in passes over the demonstration transitions (used when
    /// --pretrain-updates is 0, so the length scales with the number of demonstrations).
    #[arg(long, default_value_t = 10.0)]
    pub pretrain_epochs: f64,
    /// Agent transitions stored before the first update during the episodes (replay warm-up).
    #[arg(long, default_value_t = 500)]
    pub warmup: usize,
    /// Certified optima from `sapo demos` instead of solving them here (the validation
    /// pairings in it are skipped); --demos N then uses N of them (0 = all).
    #[arg(long, value_name = "FILE")]
    pub demos_file: Option<PathBuf>,
    /// Prefix targets added to the demonstrations of a count-mode run (repeatable): a file of
    /// optima of fewer actuators (`sapo demos -M 3`, `-M 4` for a run of 5), or of the smallest
    /// sets meeting a spec (`sapo demos -M 5 --mg-spec X`), from the same data. Each becomes a
    /// margin target beside the gap's optimal M-set, so that the agent's first picks are also
    /// good smaller sets, which spec mode (`eval --mg-spec`) needs.
    #[arg(
        long,
        value_name = "FILE",
        conflicts_with = "mg_spec",
        requires = "demos_file"
    )]
    pub prefix_demos_file: Vec<PathBuf>,
    /// Checkpoint selection for an agent that also serves spec mode (count-mode runs): every
    /// evaluation also runs spec X on the validation pairings, and the checkpoint kept has the
    /// fewest actuators there among those within --select-slack of the best validation MG.
    #[arg(long, value_name = "X", conflicts_with = "mg_spec")]
    pub select_spec: Option<f64>,
    /// Relative slack on the best validation MG for --select-spec (0.02 = within 2 %).
    #[arg(long, default_value_t = 0.02, requires = "select_spec")]
    pub select_slack: f64,
    /// Average the weights of every evaluation from this fraction of the episodes on (0 = from
    /// the pre-trained network, 0.5 = the second half) and offer the average to the checkpoint
    /// selection as one more candidate, evaluated at the end (stochastic weight averaging).
    #[arg(long, value_name = "FRACTION")]
    pub average_from: Option<f64>,
    /// Which gaps of --demos-file to use (generated gaps also join the training pairs).
    #[arg(long, value_enum, default_value = "all", requires = "demos_file")]
    pub demo_kinds: rl::DemoKinds,
    /// Orders in which each optimal set is demonstrated (the first is the greedy order, the
    /// others random).
    #[arg(long, default_value_t = 1)]
    pub demo_orders: usize,
    /// Large-margin target: every unchosen member of the optimal set, or the demonstrated action.
    #[arg(long, value_enum, default_value = "set")]
    pub demo_target: DemoTarget,
}

/// What the DQfD margin treats as expert in a demonstrated state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DemoTarget {
    /// Every unchosen member of the certified optimal set.
    Set,
    /// The demonstrated action only (DQfD as published).
    Action,
}

/// The indicatif bar (drawn only on a terminal; evaluations are printed either way).
struct Bar {
    pb: ProgressBar,
    last_eval: Option<EvalPoint>,
    quiet: bool,
}

impl Bar {
    fn line(&self, s: &str) {
        if self.quiet {
        } else if self.pb.is_hidden() {
            eprintln!("{s}");
        } else {
            self.pb.println(s);
        }
    }
}

impl rl::Progress for Bar {
    fn start(&mut self, episodes: usize) {
        self.pb.set_length(episodes as u64);
        self.pb.reset_elapsed();
    }
    fn episode(&mut self, done: usize, recent_mg: f64) {
        self.pb.set_position(done as u64);
        if done.is_multiple_of(20) {
            let eval = match &self.last_eval {
                Some(p) => format!(" | val {:.4} test {:.4}", p.val_mg, p.test_mg),
                None => String::new(),
            };
            self.pb
                .set_message(format!("train MG {recent_mg:.4}{eval}"));
        }
    }
    fn eval(&mut self, p: &EvalPoint, best: bool) {
        let spec = if p.val_count.is_finite() {
            format!(" n {:.2}", p.val_count)
        } else {
            String::new()
        };
        self.line(&format!(
            "episode {:>6}: val MG {:.5}{spec}{} | train MG {:.5} RMSG {:.5} | test MG {:.5} RMSG {:.5} n {:.2} | {:.0} s",
            p.episode,
            p.val_mg,
            if best { " *" } else { "  " },
            p.train_mg,
            p.train_rmsg,
            p.test_mg,
            p.test_rmsg,
            p.test_count,
            p.wall_s
        ));
        self.last_eval = Some(*p);
    }
    fn message(&mut self, msg: &str) {
        self.line(msg);
    }
}

fn write_curves(path: &std::path::Path, history: &[EvalPoint]) -> anyhow::Result<()> {
    crate::curve::write_csv(path, history).with_context(|| format!("writing {}", path.display()))
}

fn run_ppo(args: &Args, inst: &Instance) -> anyhow::Result<()> {
    let mut cfg = crate::ppo::PpoConfig {
        n_actuators: args.actuators,
        seed: args.seed,
        total_steps: args.episodes as u64,
        ..crate::ppo::PpoConfig::default()
    };
    if let Some(e) = args.eval_every {
        cfg.eval_every_steps = e as u64;
    }
    let mut curve = Vec::new();
    let agent = crate::ppo::train(inst, &cfg, &mut |p| {
        if !args.quiet {
            eprintln!(
                "step {:>9}: train MG {:.5} | test MG {:.5} RMSG {:.5} | {:.0} s",
                p.episode, p.train_mg, p.test_mg, p.test_rmsg, p.wall_s
            );
        }
        curve.push(*p);
    })?;
    agent.save(&args.out)?;
    if let Some(c) = &args.curves {
        crate::ppo::write_curve_csv(c, &curve)?;
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

/// Runs `sapo train`.
pub fn run(args: Args) -> anyhow::Result<()> {
    // One matmul thread: deterministic and polite on a shared machine (see `rl` docs). An
    // explicit RAYON_NUM_THREADS wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    if args.check_top == 0 {
        return Err(crate::Error::Input("--check-top 0: K must be at least 1".into()).into());
    }
    let inst = args.data.load_for_training()?;
    let method = match args.method {
        MethodArg::SapoRl => Method::SapoRl,
        MethodArg::SapoRees => Method::SapoRees,
        MethodArg::Ppo => return run_ppo(&args, &inst),
    };
    if !(args.pretrain_epochs.is_finite() && args.pretrain_epochs >= 0.0) {
        return Err(crate::Error::Input(format!(
            "--pretrain-epochs must be a non-negative number, got {}",
            args.pretrain_epochs
        ))
        .into());
    }
    let demos_file = match &args.demos_file {
        Some(p) => Some(std::sync::Arc::new(
            rl::demofile::DemoFile::load(p)
                .with_context(|| format!("reading --demos-file {}", p.display()))?,
        )),
        None => None,
    };
    let mut prefix_demos = Vec::with_capacity(args.prefix_demos_file.len());
    for p in &args.prefix_demos_file {
        prefix_demos.push(std::sync::Arc::new(
            rl::demofile::DemoFile::load(p)
                .with_context(|| format!("reading --prefix-demos-file {}", p.display()))?,
        ));
    }
    // Prefix files need --demos-file (clap's `requires`).
    let use_demos = args.demos > 0 || demos_file.is_some();
    let hyper = Hyper {
        hidden: args.hidden,
        lr: args.lr,
        lr_end_factor: args.lr_end_factor,
        batch: args.batch,
        n_step: args.n_step,
        gamma: args.gamma,
        eps_fraction: args.eps_fraction,
        eps_start: args
            .eps_start
            .unwrap_or(if use_demos { args.eps_end } else { 1.0 }),
        eps_end: args.eps_end,
        val_pairings: args.val_pairings,
        margin: args.margin,
        margin_weight: args.margin_weight,
        pretrain_updates: args.pretrain_updates,
        pretrain_epochs: args.pretrain_epochs,
        warmup: args.warmup,
        demo_orders: args.demo_orders,
        set_margin: args.demo_target == DemoTarget::Set,
        select_spec: args.select_spec,
        select_slack: args.select_slack,
        average_from: args.average_from,
        ..Hyper::default()
    };
    let cfg = TrainConfig {
        method,
        actuators: args.actuators,
        mg_spec: args.mg_spec,
        episodes: args.episodes,
        seed: args.seed,
        features: args.features,
        check_top: args.check_top,
        demos: args.demos,
        demos_file,
        prefix_demos,
        demo_kinds: args.demo_kinds,
        eval_every: args.eval_every.unwrap_or((args.episodes / 40).max(1)),
        hyper,
    };
    let pb = if std::io::stderr().is_terminal() && !args.quiet {
        ProgressBar::new(cfg.episodes as u64)
    } else {
        ProgressBar::hidden()
    };
    pb.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} ep {per_sec} eta {eta} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut bar = Bar {
        pb,
        last_eval: None,
        quiet: args.quiet,
    };
    let t0 = Instant::now();
    let outcome = rl::train(&inst, &cfg, &mut bar).map_err(|e| match e {
        rl::RlError::Config(s) => anyhow::Error::new(crate::Error::Input(s)),
        rl::RlError::DemoFile(e) => anyhow::Error::new(e).context(format!(
            "--demos-file {}",
            args.demos_file
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default()
        )),
        other => anyhow::Error::new(other),
    })?;
    bar.pb.finish_and_clear();
    rl::checkpoint::save(&args.out, &outcome.weights, &outcome.meta)
        .with_context(|| format!("writing {}", args.out.display()))?;
    // Bind the agent to the plant it was trained on (`crate::binding`).
    crate::binding::record_agent_plant(
        &args.out,
        crate::agent::plant_fingerprint(&inst.surrogate)?,
    )
    .with_context(|| format!("writing the plant fingerprint of {}", args.out.display()))?;
    if let Some(c) = &args.curves {
        write_curves(c, &outcome.meta.history)?;
    }
    let m = &outcome.meta;
    // The summary is the result (stdout); the warnings below go with the progress (stderr).
    println!(
        "{} M={} {}: best validation MG {:.5} at episode {} of {}; {} updates, {:.1} episodes/s, {:.0} s",
        method.name(),
        m.actuators,
        m.arch.features.name(),
        m.best_val_mg,
        m.best_episode,
        m.episodes,
        m.updates,
        m.episodes as f64 / t0.elapsed().as_secs_f64(),
        t0.elapsed().as_secs_f64()
    );
    if m.updates == 0 {
        eprintln!(
            "warning: this run learned nothing: no gradient update was made (the replay never held --warmup {} agent transitions and there was no pre-training)",
            m.hyper.warmup
        );
    } else if m.best_episode == 0 && m.episodes > 0 {
        eprintln!(
            "warning: the episodes learned nothing: the best checkpoint is the pre-trained network (episode 0); {} episodes never beat it on validation",
            m.episodes
        );
    }
    println!(
        "wrote {} and {}",
        args.out.display(),
        rl::checkpoint::sidecar_path(&args.out).display()
    );
    Ok(())
}
