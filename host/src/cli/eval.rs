//! `sapo eval`: a placement policy on the data set's pairs (or the built-in model's), as a
//! per-pair table and means, optionally as JSON (`pairs[].mg`, `pairs[].rmsg`,
//! `pairs[].actuators`, `pairs[].forces`, `mean.mg`, `mean.rmsg`, `mean.actuators`, ...).

use crate::args::SearchArgs;
use crate::args::{DataArgs, SplitArg, StopArgs};
use crate::eval::{evaluate, planner_label, EpisodePlanner, Exact, Layout, Plan, Planner};
use crate::problem::Surrogate;
use sapo_core::plan::episode::Stop;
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

/// PPO forces through the planner interface: the agent sets all m forces at once and keeps the
/// largest; its actuator count is the one it was trained with.
struct PpoPlanner(crate::ppo::PpoAgent);

impl Planner for PpoPlanner {
    fn name(&self) -> String {
        "ppo".into()
    }
    fn plan(&mut self, _s: &Surrogate, psi: &[f64], stop: Stop<f64>) -> crate::Result<Plan> {
        // The agent's count is fixed by training: -M must say it, and a spec cannot be met.
        let trained = self.0.meta.n_actuators;
        match stop {
            Stop::Count(c) if c as usize == trained => {}
            Stop::Count(c) => {
                return Err(crate::Error::Input(format!(
                    "-M {c}: this PPO agent was trained for {trained} actuators (give -M {trained})"
                )))
            }
            Stop::Spec { .. } => {
                return Err(crate::Error::Input(format!(
                    "--mg-spec: a PPO agent sets a fixed count of actuators ({trained}); give -M {trained}"
                )))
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
            let cfg = search.config(false)?;
            Box::new(EpisodePlanner::with_config(
                Greedy,
                planner_label("greedy", &cfg),
                cfg,
            ))
        }
        PolicyArg::Uniform => Box::new(Layout::Uniform),
        PolicyArg::All => Box::new(Layout::All),
        PolicyArg::Exact => Box::new(Exact),
        PolicyArg::SapoRl | PolicyArg::SapoRees => {
            let cfg = search.config(true)?;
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
            Box::new(EpisodePlanner::with_config(
                a,
                planner_label(name, &cfg),
                cfg,
            ))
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
    crate::output::check_outputs(&[(args.json.as_deref(), "--json")])?;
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
    let provenance = crate::output::Provenance::of(&args.data, &inst, args.agent.as_deref())?;
    let report = evaluate(p.as_mut(), &inst.surrogate, &pairs, stop)?;
    Ok(crate::output::emit_report(
        &report,
        args.quiet,
        args.json.as_deref(),
        &provenance,
    )?)
}
