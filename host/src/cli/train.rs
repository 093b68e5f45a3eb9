//! `sapo train`: trains a SAPO-RL (D3QN) or SAPO-ReEs (reward estimator) agent on the
//! training pairings of the data set (or of the built-in model without `--data`), keeps the
//! checkpoint with the best validation MG, and writes it as `--out` (safetensors) plus
//! `--out`.json (architecture, settings, outcome). `--method ppo` trains the PPO baseline of
//! Lutz et al. (2024) instead ([`crate::ppo`]).
//!
//! ```text
//! sapo train --data ../shared/data/lutz2024 -M 5 --out agent.safetensors
//! ```
//!
//! Without tuning flags it runs the recipe of the committed agents ([`crate::rl::recipe`]):
//! it builds the certified-optimum demonstrations files it needs (or reuses them from the
//! cache, `--cache DIR` or the folder of `--out`), picks the widest network within the
//! controller's budgets, and selects for spec mode too. Every setting is an option; the
//! sidecar records what was used.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};

use crate::rl::demofile::{DemoFile, GenConfig};
use crate::rl::recipe::{self, DemoFileRecord, DemoSpec, Recipe};
use crate::rl::{self, EvalPoint, Features, Hyper, Method, NetKind, TrainConfig};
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

/// A number or `none` on the command line (a newtype: clap reads a bare `Option` as an
/// optional argument).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrNone(pub Option<f64>);

/// A finite non-negative number (`--margin`, `--margin-weight`), refused at parse time so
/// that NaN, infinity or a negative value never reaches the run or its sidecar.
fn parse_non_negative(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number"))?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("a finite non-negative number, got {v}"));
    }
    Ok(v)
}

/// A gap spec on the command line: a positive number, or `none`.
fn parse_spec(s: &str) -> Result<OrNone, String> {
    if s.eq_ignore_ascii_case("none") {
        return Ok(OrNone(None));
    }
    let v: f64 = s
        .parse()
        .map_err(|_| format!("`{s}` is neither a gap nor `none`"))?;
    if !(v.is_finite() && v > 0.0) {
        return Err(format!("a spec is a positive gap, got {v}"));
    }
    Ok(OrNone(Some(v)))
}

/// A fraction in [0, 1] on the command line, or `none`.
fn parse_fraction(s: &str) -> Result<OrNone, String> {
    if s.eq_ignore_ascii_case("none") {
        return Ok(OrNone(None));
    }
    let v: f64 = s
        .parse()
        .map_err(|_| format!("`{s}` is neither a fraction nor `none`"))?;
    if !(0.0..=1.0).contains(&v) {
        return Err(format!("a fraction in [0, 1], got {v}"));
    }
    Ok(OrNone(Some(v)))
}

/// Actuator counts on the command line: `4,3`, or `none`.
#[derive(Clone, Debug, PartialEq)]
pub struct Counts(pub Vec<usize>);

fn parse_counts(s: &str) -> Result<Counts, String> {
    if s.eq_ignore_ascii_case("none") {
        return Ok(Counts(Vec::new()));
    }
    s.split(',')
        .map(|x| {
            x.trim()
                .parse::<usize>()
                .ok()
                .filter(|&k| k >= 1)
                .ok_or_else(|| format!("`{x}` is not an actuator count of at least 1"))
        })
        .collect::<Result<Vec<usize>, String>>()
        .map(Counts)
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
    #[arg(long, default_value_t = recipe::EPISODES)]
    pub episodes: usize,
    /// Seed of every random draw (the validation split, the weights, the generated gaps, the
    /// episodes).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Checkpoint to write (safetensors; the sidecar is FILE.json). Its folder is made first.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// State features: the paper's [u, psi] (`paper`), with the normalised gap vector
    /// appended (`delta`), with the LP-duals term of the advantage (`duals`: each candidate's
    /// first-order gain |lambda^T u_e| h_e over the largest), or both (`delta-duals`).
    #[arg(long, value_enum, default_value_t = recipe::FEATURES)]
    pub features: Features,
    /// At evaluation (validation, the curves), LP-check the K best candidates by score and
    /// take the best (1 = the plain policy, as `eval`, `sim` and `export` default to).
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub check_top: u8,
    /// No demonstrations: the paper's D3QN from scratch (epsilon from 1 unless --eps-start).
    #[arg(long, conflicts_with_all = ["demos_file", "prefix_demos_file"])]
    pub no_demos: bool,
    /// Use N of the demonstrations file's optima, drawn by the seed (0 = all of them).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub demos: usize,
    /// Folder of the demonstrations files the recipe builds or reuses (named by the data's
    /// fingerprint and their settings; default: the folder of --out).
    #[arg(long, value_name = "DIR")]
    pub cache: Option<PathBuf>,
    /// Training pairings whose optima the recipe's files hold (default: all of them).
    #[arg(long, value_name = "N")]
    pub demo_pairings: Option<usize>,
    /// Generated training gaps in the recipe's main file (`sapo demos --generated`).
    #[arg(long, value_name = "N", default_value_t = recipe::GENERATED)]
    pub generated: usize,
    /// Actuator counts of the recipe's prefix files (optimal sets of fewer actuators, as
    /// margin targets beside the M-sets): a comma-separated list, or `none`. Default: M - 1
    /// and M - 2 (those at least 1).
    #[arg(long, value_name = "LIST", value_parser = parse_counts)]
    pub prefix_actuators: Option<Counts>,
    /// Generated gaps in each of the recipe's prefix files (the first ones of the main file).
    #[arg(long, value_name = "N", default_value_t = recipe::PREFIX_GENERATED)]
    pub prefix_generated: usize,
    /// The assembly's gap spec that a count-mode agent also serves: the recipe adds the
    /// smallest sets meeting it as prefix targets and selects the checkpoint for it
    /// (--select-spec); `none` for neither.
    #[arg(long, value_name = "X", default_value = "0.03", value_parser = parse_spec)]
    pub spec: OrNone,
    /// Training shapes mixed on each side of a generated gap.
    #[arg(long, default_value_t = 3)]
    pub gen_mix: usize,
    /// Dirichlet concentration of the generator's mixing weights.
    #[arg(long, default_value_t = 1.0)]
    pub gen_alpha: f64,
    /// Threads of the exact solves that build the demonstrations (default: every core).
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
    /// Episodes between evaluations (default: episodes / 40).
    #[arg(long)]
    pub eval_every: Option<usize>,
    /// Write the periodic evaluations as CSV (its folder is made first).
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
    /// Final learning rate as a fraction of --lr (linear decay over the episodes; 1 =
    /// constant, the paper).
    #[arg(long, default_value_t = recipe::LR_END_FACTOR)]
    pub lr_end_factor: f64,
    /// Learning rate at the end of pre-training (and of each DAgger round) as a fraction of
    /// --lr (linear decay; 1 = constant); the episodes start from it.
    #[arg(long, default_value_t = recipe::PRETRAIN_LR_END_FACTOR)]
    pub pretrain_lr_end_factor: f64,
    /// Minibatch size.
    #[arg(long, default_value_t = 64)]
    pub batch: usize,
    /// Hidden width (default: the widest within the controller's budgets of 2 M
    /// multiply-accumulates per step and 128 KiB of int8 weights for this plant).
    #[arg(long)]
    pub hidden: Option<usize>,
    /// Initial exploration rate (default: 1 without demonstrations, else the final rate: a
    /// pre-trained policy needs no random start).
    #[arg(long)]
    pub eps_start: Option<f64>,
    /// Final exploration rate (the paper's 0.1).
    #[arg(long, default_value_t = 0.1)]
    pub eps_end: f64,
    /// Fraction of the episodes over which epsilon decays from its initial to its final rate.
    #[arg(long, default_value_t = 0.3)]
    pub eps_fraction: f64,
    /// Training pairings held out for checkpoint selection.
    #[arg(long, default_value_t = recipe::VAL_PAIRINGS)]
    pub val_pairings: usize,
    /// DQfD margin for non-expert actions (non-negative).
    #[arg(long, default_value_t = 0.05, value_parser = parse_non_negative)]
    pub margin: f64,
    /// Weight of the demonstration loss (non-negative; 0 = TD only).
    #[arg(long, default_value_t = 10.0, value_parser = parse_non_negative)]
    pub margin_weight: f64,
    /// Updates on demonstrations alone before the first episode; 0 = the length given by
    /// --pretrain-epochs.
    #[arg(long, default_value_t = 0)]
    pub pretrain_updates: usize,
    /// Pre-training length in passes over the demonstration transitions (used when
    /// --pretrain-updates is 0, so the length scales with the number of demonstrations).
    #[arg(long, default_value_t = recipe::PRETRAIN_EPOCHS)]
    pub pretrain_epochs: f64,
    /// Agent transitions stored before the first update during the episodes (replay warm-up).
    #[arg(long, default_value_t = 500)]
    pub warmup: usize,
    /// Certified optima from `sapo demos` instead of the recipe's files (the validation
    /// pairings in it are skipped); with it, only the files given are used.
    #[arg(long, value_name = "FILE")]
    pub demos_file: Option<PathBuf>,
    /// Prefix targets added to the demonstrations of a count-mode run (repeatable, with
    /// --demos-file): a file of optima of fewer actuators (`sapo demos -M 3`, `-M 4` for a run
    /// of 5), or of the smallest sets meeting a spec (`sapo demos -M 5 --mg-spec X`), from the
    /// same data. Each becomes a margin target beside the gap's optimal M-set, so that the
    /// agent's first picks are also good smaller sets, which spec mode (`eval --mg-spec`)
    /// needs.
    #[arg(
        long,
        value_name = "FILE",
        conflicts_with = "mg_spec",
        requires = "demos_file"
    )]
    pub prefix_demos_file: Vec<PathBuf>,
    /// Checkpoint selection for an agent that also serves spec mode (count-mode runs): every
    /// evaluation also runs spec X on the validation pairings, and the checkpoint kept has the
    /// fewest actuators there among those within --select-slack of the best validation MG
    /// (default: --spec; `none`: the best validation MG).
    #[arg(long, value_name = "X", value_parser = parse_spec)]
    pub select_spec: Option<OrNone>,
    /// Relative slack on the best validation MG for --select-spec (0.02 = within 2 %).
    #[arg(long, default_value_t = 0.02)]
    pub select_slack: f64,
    /// Average the weights of every evaluation from this fraction of the episodes on (0 = from
    /// the pre-trained network, 0.5 = the second half) and offer the average to the checkpoint
    /// selection as one more candidate, evaluated at the end (stochastic weight averaging);
    /// `none` for no average.
    #[arg(long, value_name = "FRACTION", default_value = recipe::AVERAGE_FROM, value_parser = parse_fraction)]
    pub average_from: OrNone,
    /// Which gaps of the demonstrations files to use (generated gaps also join the training
    /// pairs).
    #[arg(long, value_enum, default_value = "all")]
    pub demo_kinds: rl::DemoKinds,
    /// Orders in which each optimal set is demonstrated (the first is the greedy order, the
    /// others random).
    #[arg(long, default_value_t = recipe::DEMO_ORDERS)]
    pub demo_orders: usize,
    /// Large-margin target: every unchosen member of the optimal set, or the demonstrated action.
    #[arg(long, value_enum, default_value = "set")]
    pub demo_target: DemoTarget,
    /// The loss on demonstrations: DQfD's large margin (the best expert above the rest),
    /// pairwise (every expert above every other action by --margin) or listwise (softmax
    /// cross-entropy of the Q-values towards the experts, --rank-temperature).
    #[arg(long, value_enum, default_value_t = recipe::RANK_LOSS)]
    pub rank_loss: rl::RankLoss,
    /// Temperature of the listwise loss's softmax over the Q-values.
    #[arg(long, default_value_t = 0.05)]
    pub rank_temperature: f64,
    /// Share of demonstrations in every minibatch during the episodes (`none`: drawn from
    /// demonstrations and agent transitions alike, so their share fades).
    #[arg(long, value_name = "SHARE", default_value = recipe::DEMO_RATIO, value_parser = parse_fraction)]
    pub demo_ratio: OrNone,
    /// Evaluations during pre-training (the random network first, then evenly spaced): the
    /// learning curve's first part (0 = only the pre-trained network).
    #[arg(long, value_name = "N", default_value_t = recipe::PRETRAIN_EVALS)]
    pub pretrain_evals: usize,
    /// DAgger rounds after pre-training: the network's own episodes on the training gaps,
    /// each state off the optimal set's path labelled by its certified optimal completion and
    /// added to the demonstrations, then --dagger-epochs passes over them.
    #[arg(long, value_name = "N", default_value_t = recipe::DAGGER_ROUNDS)]
    pub dagger_rounds: usize,
    /// Passes over the demonstrations after each DAgger round.
    #[arg(long, default_value_t = recipe::DAGGER_EPOCHS)]
    pub dagger_epochs: f64,
    /// Environment steps between copies of the target network.
    #[arg(long, default_value_t = 1000)]
    pub target_every: usize,
    /// Environment steps between gradient updates.
    #[arg(long, default_value_t = 2)]
    pub update_every: usize,
    /// Replay capacity (agent transitions; demonstrations are kept apart).
    #[arg(long, default_value_t = 50_000)]
    pub replay: usize,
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

/// The demonstrations of the run: the files given, or the recipe's (built or reused).
struct Demos {
    main: Option<Arc<DemoFile>>,
    prefix: Vec<Arc<DemoFile>>,
    records: Vec<DemoFileRecord>,
    build_s: f64,
}

/// Reads a file given on the command line and checks it against the data and the run.
fn given_file(
    inst: &Instance,
    path: &Path,
    option: &str,
    check: &dyn Fn(&DemoFile) -> Result<(), rl::demofile::DemoFileError>,
) -> anyhow::Result<Arc<DemoFile>> {
    let f = DemoFile::load(path).with_context(|| format!("reading {option} {}", path.display()))?;
    check(&f).with_context(|| format!("{option} {}", path.display()))?;
    let _ = inst;
    Ok(Arc::new(f))
}

fn demonstrations(args: &Args, inst: &Instance, spec: Option<f64>) -> anyhow::Result<Demos> {
    let mut d = Demos {
        main: None,
        prefix: Vec::new(),
        records: Vec::new(),
        build_s: 0.0,
    };
    if args.no_demos {
        return Ok(d);
    }
    let record = |role: &str, path: &Path, spec: Option<DemoSpec>, f: &DemoFile, built: bool| {
        DemoFileRecord {
            role: role.into(),
            path: path.display().to_string(),
            spec,
            entries: f.entries.len(),
            built,
        }
    };
    if let Some(p) = &args.demos_file {
        let f = given_file(inst, p, "--demos-file", &|f| {
            f.check_against(inst, args.actuators, args.mg_spec)
        })?;
        d.records.push(record("main", p, None, &f, false));
        d.main = Some(f);
        for p in &args.prefix_demos_file {
            let f = given_file(inst, p, "--prefix-demos-file", &|f| {
                f.check_prefix_against(inst, args.actuators)
            })?;
            d.records.push(record("prefix", p, None, &f, false));
            d.prefix.push(f);
        }
        return Ok(d);
    }
    // The recipe's files.
    let mut rec = Recipe::default_for(args.actuators, spec);
    rec.generated = args.generated;
    rec.prefix_generated = args.prefix_generated;
    if let Some(p) = &args.prefix_actuators {
        rec.prefix_counts = p.0.clone();
    }
    let gen = GenConfig {
        mix: args.gen_mix,
        alpha: args.gen_alpha,
    };
    let (mut main, mut prefix) = rec.files(args.actuators, args.seed, gen);
    if args.mg_spec.is_some() {
        // A spec-mode run learns from spec-mode optima and has no prefix targets.
        main.mg_spec = args.mg_spec;
        prefix.clear();
    }
    if let Some(p) = args.demo_pairings {
        main.pairings = p;
        for f in &mut prefix {
            f.pairings = p;
        }
    }
    for f in &prefix {
        if f.mg_spec.is_none() && f.actuators >= args.actuators {
            return Err(crate::Error::Input(format!(
                "--prefix-actuators: {} is not fewer than -M {}",
                f.actuators, args.actuators
            ))
            .into());
        }
    }
    let cache = match &args.cache {
        Some(c) => c.clone(),
        None => match args.out.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        },
    };
    std::fs::create_dir_all(&cache)
        .map_err(|e| crate::Error::Input(format!("--cache {}: {e}", cache.display())))?;
    let threads = args.threads.unwrap_or_else(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    for (role, spec) in
        std::iter::once(("main", main)).chain(prefix.into_iter().map(|p| ("prefix", p)))
    {
        let what = match spec.mg_spec {
            Some(s) => format!("M <= {} meeting {s}", spec.actuators),
            None => format!("M = {}", spec.actuators),
        };
        let quiet = args.quiet;
        let step = AtomicTenth::default();
        let tick = |done: usize, total: usize| {
            if !quiet && step.crossed(done, total) {
                eprintln!("  {done}/{total} optima ({what})");
            }
        };
        let t0 = Instant::now();
        let (file, path, stats) = recipe::ensure(inst, &spec, &cache, threads, &tick)
            .map_err(|e| match e {
                recipe::BuildError::Input(e) => anyhow::Error::new(e),
                other => anyhow::Error::new(other),
            })
            .with_context(|| format!("the demonstrations file for {what}"))?;
        let built = stats.is_some();
        if built {
            d.build_s += t0.elapsed().as_secs_f64();
        }
        if !args.quiet {
            eprintln!(
                "{} {} ({} optima, {what}){}",
                if built { "built" } else { "reusing" },
                path.display(),
                file.entries.len(),
                if built {
                    format!(" in {:.0} s", t0.elapsed().as_secs_f64())
                } else {
                    String::new()
                }
            );
        }
        let check = if role == "main" {
            file.check_against(inst, args.actuators, args.mg_spec)
        } else {
            file.check_prefix_against(inst, args.actuators)
        };
        check.with_context(|| format!("{}", path.display()))?;
        d.records
            .push(record(role, &path, Some(spec), &file, built));
        if role == "main" {
            d.main = Some(Arc::new(file));
        } else {
            d.prefix.push(Arc::new(file));
        }
    }
    Ok(d)
}

/// Prints a line every 10 % of a build (from the solver's worker threads).
#[derive(Default)]
struct AtomicTenth(std::sync::atomic::AtomicUsize);

impl AtomicTenth {
    fn crossed(&self, done: usize, total: usize) -> bool {
        let tenth = done * 10 / total.max(1);
        self.0
            .fetch_max(tenth, std::sync::atomic::Ordering::Relaxed)
            < tenth
    }
}

/// Runs `sapo train`.
pub fn run(args: Args) -> anyhow::Result<()> {
    // One matmul thread: deterministic and polite on a shared machine (see `rl` docs). An
    // explicit RAYON_NUM_THREADS wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    let t_start = Instant::now();
    if args.check_top == 0 {
        return Err(crate::Error::Input("--check-top 0: K must be at least 1".into()).into());
    }
    if !(args.pretrain_epochs.is_finite() && args.pretrain_epochs >= 0.0) {
        return Err(crate::Error::Input(format!(
            "--pretrain-epochs must be a non-negative number, got {}",
            args.pretrain_epochs
        ))
        .into());
    }
    if args.threads == Some(0) {
        return Err(crate::Error::Input("--threads must be at least 1".into()).into());
    }
    if args.no_demos && args.dagger_rounds > 0 {
        return Err(crate::Error::Input(
            "--dagger-rounds labels states by the optima of demonstrations: not with --no-demos"
                .into(),
        )
        .into());
    }
    // Every output is checked before any work.
    crate::output::check_output(&args.out, "--out")?;
    if let Some(c) = &args.curves {
        crate::output::check_output(c, "--curves")?;
    }
    let inst = args.data.load_for_training()?;
    let method = match args.method {
        MethodArg::SapoRl => Method::SapoRl,
        MethodArg::SapoRees => Method::SapoRees,
        MethodArg::Ppo => return run_ppo(&args, &inst),
    };
    let kind = match method {
        Method::SapoRl => NetKind::Dueling,
        Method::SapoRees => NetKind::RewardEstimator,
    };
    let (n, m) = (inst.surrogate.n, inst.surrogate.m);
    let hidden = match args.hidden {
        Some(h) => h,
        None => recipe::widest_hidden(kind, n, m, args.features).ok_or_else(|| {
            crate::Error::Input(format!(
                "no network with the {} features fits the controller's budgets for n = {n}, m = {m}",
                args.features.name()
            ))
        })?,
    };
    // The spec a count-mode agent also serves (a spec-mode run has its own).
    let spec = if args.mg_spec.is_some() {
        None
    } else {
        args.spec.0
    };
    let select_spec = match args.select_spec {
        Some(s) => s.0,
        None => spec,
    };
    let use_demos = !args.no_demos;
    let hyper = Hyper {
        hidden,
        lr: args.lr,
        lr_end_factor: args.lr_end_factor,
        pretrain_lr_end_factor: args.pretrain_lr_end_factor,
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
        select_spec,
        select_slack: args.select_slack,
        average_from: args.average_from.0,
        rank_loss: args.rank_loss,
        rank_temperature: args.rank_temperature,
        demo_ratio: args.demo_ratio.0,
        target_every: args.target_every,
        update_every: args.update_every,
        replay: args.replay,
        pretrain_evals: args.pretrain_evals,
        dagger_rounds: args.dagger_rounds,
        dagger_epochs: args.dagger_epochs,
        ..Hyper::default()
    };
    let mut cfg = TrainConfig {
        method,
        actuators: args.actuators,
        mg_spec: args.mg_spec,
        episodes: args.episodes,
        seed: args.seed,
        features: args.features,
        check_top: args.check_top,
        demos: args.demos,
        demos_file: None,
        prefix_demos: Vec::new(),
        demo_kinds: args.demo_kinds,
        eval_every: args.eval_every.unwrap_or((args.episodes / 40).max(1)),
        hyper,
    };
    // The settings are refused before any demonstration is solved.
    rl::trainer::check_settings(&inst, &cfg).map_err(|e| match e {
        rl::RlError::Config(s) => anyhow::Error::new(crate::Error::Input(s)),
        other => anyhow::Error::new(other),
    })?;
    let demos = demonstrations(&args, &inst, spec)?;
    cfg.demos_file = demos.main.clone();
    cfg.prefix_demos = demos.prefix.clone();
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
    let mut outcome = rl::train(&inst, &cfg, &mut bar).map_err(|e| match e {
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
    outcome.meta.demo_files = demos.records;
    outcome.meta.demo_build_s = demos.build_s;
    // Bind the agent to the plant it was trained on (`crate::binding`).
    outcome.meta.plant = Some(crate::binding::hex(crate::agent::plant_fingerprint(
        &inst.surrogate,
    )?));
    rl::checkpoint::save(&args.out, &outcome.weights, &outcome.meta)
        .with_context(|| format!("writing {}", args.out.display()))?;
    if let Some(c) = &args.curves {
        write_curves(c, &outcome.meta.history)?;
    }
    let m = &outcome.meta;
    // The summary is the result (stdout); the warnings below go with the progress (stderr).
    println!(
        "{} M={} {} hidden {}: best validation MG {:.5} at episode {} of {}; {} updates, {:.1} episodes/s, training {:.0} s, demonstrations built {:.0} s, {:.0} s in all",
        method.name(),
        m.actuators,
        m.arch.features.name(),
        m.arch.hidden,
        m.best_val_mg,
        m.best_episode,
        m.episodes,
        m.updates,
        m.episodes as f64 / t0.elapsed().as_secs_f64(),
        t0.elapsed().as_secs_f64(),
        demos.build_s,
        t_start.elapsed().as_secs_f64()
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

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn specs_counts_and_fractions_parse_or_are_refused() {
        assert_eq!(parse_spec("none").unwrap(), OrNone(None));
        assert_eq!(parse_spec("0.03").unwrap(), OrNone(Some(0.03)));
        for bad in ["nan", "inf", "-1", "0", "x"] {
            assert!(parse_spec(bad).is_err(), "{bad}");
        }
        assert_eq!(parse_counts("4,3").unwrap(), Counts(vec![4, 3]));
        assert!(parse_counts("none").unwrap().0.is_empty());
        assert!(parse_counts("4,0").is_err());
        assert_eq!(parse_fraction("0.2").unwrap(), OrNone(Some(0.2)));
        assert_eq!(parse_fraction("none").unwrap(), OrNone(None));
        assert!(parse_fraction("1.5").is_err());
        assert!(parse_fraction("nan").is_err());
    }
}
