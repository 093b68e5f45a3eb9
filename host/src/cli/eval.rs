//! `sapo eval`: a placement policy on the data set's pairs (or the built-in model's), as a
//! per-pair table and means, optionally as JSON (`pairs[].mg`, `pairs[].rmsg`,
//! `pairs[].actuators`, `pairs[].forces`, `mean.mg`, `mean.rmsg`, `mean.actuators`, ...).

use super::{DataArgs, SplitArg, StopArgs};
use crate::eval::{evaluate, greedy, EpisodePlanner, Exact, Layout, Plan, Planner};
use crate::problem::Surrogate;
use anyhow::Context;
use sapo_core::episode::Stop;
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
    /// LP-check the K best candidates by Q at each step (learned policies; 1 = plain policy).
    #[arg(long, value_name = "K", default_value_t = 1)]
    check_top: u8,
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
    fn plan(&mut self, _s: &Surrogate, psi: &[f64], _stop: Stop<f64>) -> anyhow::Result<Plan> {
        let f = self.0.act(psi)?;
        let actuators: Vec<u8> = (0..f.len() as u8)
            .filter(|&e| f[e as usize] != 0.0)
            .collect();
        let forces = actuators.iter().map(|&e| f[e as usize]).collect();
        Ok(Plan { actuators, forces })
    }
}

/// Builds the planner for a policy choice.
pub fn planner(
    policy: PolicyArg,
    agent: Option<&std::path::Path>,
    check_top: u8,
) -> anyhow::Result<Box<dyn Planner>> {
    let need_agent = || {
        agent.ok_or_else(|| crate::InputError(format!("--policy {policy:?} needs --agent FILE")))
    };
    Ok(match policy {
        PolicyArg::Greedy => Box::new(greedy()),
        PolicyArg::Uniform => Box::new(Layout::Uniform),
        PolicyArg::All => Box::new(Layout::All),
        PolicyArg::Exact => Box::new(Exact),
        PolicyArg::SapoRl | PolicyArg::SapoRees => {
            let path = need_agent()?;
            let a = crate::rl::load_agent(path)
                .map_err(|e| crate::InputError(format!("{}: {e}", path.display())))?;
            let name = if policy == PolicyArg::SapoRl {
                "sapo-rl"
            } else {
                "sapo-rees"
            };
            let label = if check_top > 1 {
                format!("{name} (top-{check_top})")
            } else {
                name.to_string()
            };
            Box::new(EpisodePlanner::new(a, label, check_top.max(1)))
        }
        PolicyArg::Ppo => {
            let path = need_agent()?;
            let a = crate::ppo::PpoAgent::load(path)
                .map_err(|e| crate::InputError(format!("{}: {e}", path.display())))?;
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
        return Err(crate::InputError("no pairs in the chosen split".into()).into());
    }
    if let (Some(a), PolicyArg::SapoRl | PolicyArg::SapoRees) = (&args.agent, args.policy) {
        crate::binding::check_agent_plant(a, &inst.surrogate, args.allow_other_plant)?;
    }
    let mut p = planner(args.policy, args.agent.as_deref(), args.check_top)?;
    let report = evaluate(p.as_mut(), &inst.surrogate, &pairs, stop)?;
    if args.quiet {
        print!("{}", report.table().lines().last().unwrap_or_default());
        println!();
    } else {
        print!("{}", report.table());
    }
    if let Some(path) = &args.json {
        let f =
            std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
        serde_json::to_writer_pretty(std::io::BufWriter::new(f), &report)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
