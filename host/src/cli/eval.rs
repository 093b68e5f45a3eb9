//! `sapo eval`: a placement policy on the data set's pairs (or the built-in model's), as a
//! per-pair table and means, optionally as JSON (`pairs[].mg`, `pairs[].rmsg`,
//! `pairs[].actuators`, `pairs[].forces`, `mean.mg`, `mean.rmsg`, `mean.actuators`, ...).

use super::{DataArgs, SplitArg, StopArgs};
use crate::eval::{config_label, evaluate, EpisodePlanner, Exact, Layout, Plan, Planner};
use crate::problem::Surrogate;
use sapo_core::plan::episode::Stop;
use sapo_core::plan::planner::{PlannerConfig, Swap, BEAM_MAX};
use sapo_core::plan::policy::Greedy;
use std::path::PathBuf;

/// The placement policies.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyArg {
    /// Eq. 7: each step adds the actuator with the largest MG reduction.
    Greedy,
    /// Equally spaced actuators.
    Uniform,
    /// All actuators.
    All,
    /// The certified optimum (branch and bound).
    Exact,
    /// A trained SAPO-RL agent (`--agent`).
    SapoRl,
    /// A trained SAPO-ReEs reward estimator (`--agent`).
    SapoRees,
    /// A trained PPO agent of Lutz et al. (`--agent`).
    Ppo,
}

/// Evaluate a placement policy.
#[derive(clap::Args, Debug)]
pub struct Args {
    #[command(flatten)]
    data: DataArgs,
    /// Which pairs.
    #[arg(long, value_enum, default_value_t = SplitArg::Test)]
    split: SplitArg,
    /// The policy.
    #[arg(long, value_enum)]
    policy: PolicyArg,
    #[command(flatten)]
    stop: StopArgs,
    /// Cap on the number of actuators in spec mode (default: all).
    #[arg(long, value_name = "M")]
    max_actuators: Option<u8>,
    /// Checkpoint of a trained agent (sapo-rl, sapo-rees, ppo).
    #[arg(long, value_name = "FILE")]
    agent: Option<PathBuf>,
    #[command(flatten)]
    search: SearchArgs,
    /// Write the per-pair results and means as JSON.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Print only the means.
    #[arg(long)]
    quiet: bool,
    /// Evaluate an agent on a plant other than the one it was trained on (its sidecar's
    /// plant fingerprint differs from the data given): a warning instead of an error.
    #[arg(long, requires = "agent")]
    allow_other_plant: bool,
}

/// The 1-swap local search of the planner.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SwapArg {
    /// No local search.
    Off,
    /// Take the first improving swap (candidates in the policy's order), repeat.
    First,
    /// Take the best improving swap of every pass, repeat until none improves.
    Best,
}

impl From<SwapArg> for sapo_core::wire::msg::SwapMode {
    fn from(s: SwapArg) -> Self {
        match s {
            SwapArg::Off => Self::Off,
            SwapArg::First => Self::First,
            SwapArg::Best => Self::Best,
        }
    }
}

impl From<SwapArg> for Swap {
    fn from(s: SwapArg) -> Swap {
        match s {
            SwapArg::Off => Swap::Off,
            SwapArg::First => Swap::First,
            SwapArg::Best => Swap::Best,
        }
    }
}

/// The planner's search options (`sapo_core::plan::planner`), for the sequential policies (greedy,
/// sapo-rl, sapo-rees). Without them a policy runs its plain episode.
#[derive(clap::Args, Debug, Clone, Copy, Default)]
pub struct SearchArgs {
    /// The default search: beam 4, the policy's top 3 candidates per node, best-improvement
    /// swaps over its top 4, at most 300 LP solves (greedy: no beam, first-improvement swaps
    /// over every candidate, 300 LP solves); the options below override its parts.
    #[arg(long)]
    pub search: bool,
    /// Beam width W (1..=16): the W best sets by MG survive each step.
    #[arg(long, value_name = "W")]
    pub beam: Option<u8>,
    /// LP-check the K best candidates by the policy's score at every node (learned policies;
    /// default 1 = the plain policy). Greedy LP-checks every candidate by definition.
    #[arg(long, value_name = "K")]
    pub check_top: Option<u8>,
    /// 1-swap local search of the best set after the construction (`--swap` alone: best).
    #[arg(long, value_enum, value_name = "MODE", num_args = 0..=1, default_missing_value = "best")]
    pub swap: Option<SwapArg>,
    /// Swap candidates LP-tried per actuator taken out, the policy's best first (learned
    /// policies; default all).
    #[arg(long, value_name = "K")]
    pub swap_top: Option<u8>,
    /// Most LP solves per plan (the plain episode always completes).
    #[arg(long, value_name = "N")]
    pub lp_budget: Option<u32>,
    /// Time allowed per plan in milliseconds (the search returns its best complete set then).
    #[arg(long, value_name = "MS")]
    pub deadline_ms: Option<f64>,
}

impl SearchArgs {
    /// Whether any search option is given.
    pub fn is_set(&self) -> bool {
        self.search
            || self.beam.is_some()
            || self.check_top.is_some()
            || self.swap.is_some()
            || self.swap_top.is_some()
            || self.lp_budget.is_some()
            || self.deadline_ms.is_some()
    }

    /// The planner setting, checked; `greedy`: whether the policy is greedy (which refuses
    /// `--check-top`: it LP-checks every candidate).
    pub fn config(&self, greedy: bool) -> Result<PlannerConfig, crate::Error> {
        let bad = |m: String| crate::Error::Input(m);
        let base = if self.search {
            PlannerConfig::search(!greedy)
        } else {
            PlannerConfig::PLAIN
        };
        let beam = self.beam.unwrap_or(base.beam);
        if beam == 0 || beam as usize > BEAM_MAX {
            return Err(bad(format!(
                "--beam {beam}: the beam width must be 1..={BEAM_MAX}"
            )));
        }
        if let Some(k) = self.check_top {
            if greedy {
                return Err(bad(
                    "--check-top does not apply to greedy, which LP-checks every candidate".into(),
                ));
            }
            if k == 0 {
                return Err(bad("--check-top 0: K must be at least 1".into()));
            }
        }
        let deadline_us = match self.deadline_ms {
            None => None,
            Some(ms) if ms.is_finite() && ms > 0.0 && ms <= 3.6e6 => Some((ms * 1e3) as u64),
            Some(ms) => {
                return Err(bad(format!(
                "--deadline-ms {ms}: must be a positive number of milliseconds (at most one hour)"
            )))
            }
        };
        if let Some(k) = self.swap_top {
            if greedy {
                return Err(bad(
                    "--swap-top does not apply to greedy, which LP-checks every candidate".into(),
                ));
            }
            if k == 0 {
                return Err(bad("--swap-top 0: K must be at least 1".into()));
            }
        }
        let swap = self.swap.map_or(base.swap, Swap::from);
        if self.swap_top.is_some() && swap == Swap::Off {
            return Err(bad("--swap-top needs --swap".into()));
        }
        Ok(PlannerConfig {
            beam,
            check_top: self.check_top.unwrap_or(base.check_top),
            swap,
            swap_top: self.swap_top.unwrap_or(base.swap_top),
            lp_budget: self.lp_budget.or(base.lp_budget),
            deadline_us,
            exclude: 0,
        })
    }
}

/// PPO forces through the planner interface: the agent sets all m forces at once and keeps the
/// largest; its actuator count is the one it was trained with.
struct PpoPlanner(crate::ppo::PpoAgent);

impl Planner for PpoPlanner {
    fn name(&self) -> String {
        "ppo".into()
    }
    fn plan(&mut self, _s: &Surrogate, psi: &[f64], stop: Stop<f64>) -> anyhow::Result<Plan> {
        // The agent's count is fixed by training: -M must say it, and a spec cannot be met.
        let trained = self.0.meta.n_actuators;
        match stop {
            Stop::Count(c) if c as usize == trained => {}
            Stop::Count(c) => {
                return Err(crate::Error::Input(format!(
                    "-M {c}: this PPO agent was trained for {trained} actuators (give -M {trained})"
                ))
                .into())
            }
            Stop::Spec { .. } => {
                return Err(crate::Error::Input(format!(
                    "--mg-spec: a PPO agent sets a fixed count of actuators ({trained}); give -M {trained}"
                ))
                .into())
            }
        }
        let f = self.0.act(psi)?;
        let actuators: Vec<u8> = (0..f.len() as u8)
            .filter(|&e| f[e as usize] != 0.0)
            .collect();
        let forces = actuators.iter().map(|&e| f[e as usize]).collect();
        Ok(Plan {
            actuators,
            forces,
            ..Plan::default()
        })
    }
}

/// The label of a core planner in tables: `sapo-rl` or `sapo-rl (W=4 K=3 swap=best)`.
fn label_of(name: &str, cfg: &PlannerConfig) -> String {
    let l = config_label(cfg);
    if l.is_empty() {
        name.to_string()
    } else {
        format!("{name} ({l})")
    }
}

/// Builds the planner for a policy choice; the search options apply to the sequential
/// policies (greedy, sapo-rl, sapo-rees) and are refused for the others.
pub fn planner(
    policy: PolicyArg,
    agent: Option<&std::path::Path>,
    search: &SearchArgs,
) -> anyhow::Result<Box<dyn Planner>> {
    let need_agent = || {
        agent.ok_or_else(|| {
            crate::Error::Input(format!(
                "--policy {} needs --agent FILE",
                clap::ValueEnum::to_possible_value(&policy)
                    .map(|v| v.get_name().to_string())
                    .unwrap_or_default()
            ))
        })
    };
    let sequential = matches!(
        policy,
        PolicyArg::Greedy | PolicyArg::SapoRl | PolicyArg::SapoRees
    );
    if !sequential && search.is_set() {
        return Err(crate::Error::Input(
            "--search, --beam, --check-top, --swap, --lp-budget and --deadline-ms apply to \
             greedy, sapo-rl and sapo-rees only"
                .into(),
        )
        .into());
    }
    Ok(match policy {
        PolicyArg::Greedy => {
            let cfg = search.config(true)?;
            Box::new(EpisodePlanner::with_config(
                Greedy,
                label_of("greedy", &cfg),
                cfg,
            ))
        }
        PolicyArg::Uniform => Box::new(Layout::Uniform),
        PolicyArg::All => Box::new(Layout::All),
        PolicyArg::Exact => Box::new(Exact),
        PolicyArg::SapoRl | PolicyArg::SapoRees => {
            let mut cfg = search.config(false)?;
            if cfg.check_top == 0 {
                cfg.check_top = 1;
            }
            let path = need_agent()?;
            let a = crate::rl::load_agent(path)
                .map_err(|e| crate::Error::Input(format!("{}: {e}", path.display())))?;
            let method = if policy == PolicyArg::SapoRl {
                crate::rl::Method::SapoRl
            } else {
                crate::rl::Method::SapoRees
            };
            let name = method.name();
            if let Some(found) = a.meta().map(|m| m.method).filter(|&m| m != method) {
                return Err(crate::Error::Input(format!(
                    "{}: a `{}` checkpoint, but --policy {name} needs a `{name}` one",
                    path.display(),
                    found.name()
                ))
                .into());
            }
            Box::new(EpisodePlanner::with_config(a, label_of(name, &cfg), cfg))
        }
        PolicyArg::Ppo => {
            let path = need_agent()?;
            let a = crate::ppo::PpoAgent::load(path)
                .map_err(|e| crate::Error::Input(format!("{}: {e}", path.display())))?;
            Box::new(PpoPlanner(a))
        }
    })
}

/// Runs `sapo eval`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let inst = args.data.load()?;
    let stop = args.stop.to_stop(args.max_actuators, inst.surrogate.m)?;
    let pairs = inst.pairs_of(args.split.filter());
    if pairs.is_empty() {
        return Err(crate::Error::Input("no pairs in the chosen split".into()).into());
    }
    if let (Some(a), PolicyArg::SapoRl | PolicyArg::SapoRees) = (&args.agent, args.policy) {
        crate::binding::check_agent_plant(a, &inst.surrogate, args.allow_other_plant)?;
    }
    let mut p = planner(args.policy, args.agent.as_deref(), &args.search)?;
    let provenance = super::Provenance::of(&args.data, &inst, args.agent.as_deref())?;
    let report = evaluate(p.as_mut(), &inst.surrogate, &pairs, stop)?;
    super::emit_report(&report, args.quiet, args.json.as_deref(), &provenance)
}
