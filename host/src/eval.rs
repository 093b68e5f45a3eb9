//! Evaluating a placement policy on a list of pairs: per pair the initial and final max gap,
//! RMSG, largest node distance, the actuators and forces; and the means. This is what
//! `sapo eval` prints and writes as JSON, and what the figures and comparisons read.

use crate::exact::{exact_count, exact_spec};
use crate::problem::{Metrics, Pair, Surrogate};
use sapo_core::clock::Clock;
use sapo_core::plan::episode::{run_layout, EpisodeWorkspace, Stop};
use sapo_core::plan::planner::{plan, Cut, PlannerConfig, PlannerWorkspace, Swap};
use sapo_core::plan::policy::{all_layout, uniform_layout, Greedy, Policy};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Why a plan or an evaluation failed: the core refused the plant or failed in a solve, or a
/// planner returned a force outside its actuator's bounds. A failure of the run (the inputs
/// were checked before), exit code 1.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The core refused the surrogate as a plant.
    #[error(transparent)]
    Plant(#[from] sapo_core::plant::PlantError),
    /// The core planner failed.
    #[error(transparent)]
    Planner(#[from] sapo_core::plan::planner::PlannerError),
    /// A fixed layout's episode failed.
    #[error(transparent)]
    Episode(#[from] sapo_core::plan::episode::EpisodeError),
    /// The exact branch and bound failed.
    #[error(transparent)]
    Exact(#[from] crate::exact::ExactError),
    /// A plan with a force outside its actuator's bounds (or not finite).
    #[error("{planner}: force {force} of actuator {actuator} outside [{lo}, {hi}]")]
    Force {
        /// The planner's name.
        planner: String,
        /// The actuator.
        actuator: u8,
        /// The force (lbf).
        force: f64,
        /// Its lower bound.
        lo: f64,
        /// Its upper bound.
        hi: f64,
    },
}

/// A plan for one pair: which actuators, which forces.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Plan {
    /// Chosen actuators (pick order for sequential policies).
    pub actuators: Vec<u8>,
    /// Forces in lbf, in the order of `actuators`.
    pub forces: Vec<f64>,
    /// LP solves the plan took (planners of the core; `None` for the others).
    pub lp_solves: Option<u32>,
    /// Why the core planner's search stopped early (`None`: it finished, or no search).
    pub cut: Option<Cut>,
}

/// The host's [`Clock`] for the planner's deadline: nanoseconds since it was made.
#[derive(Clone, Copy, Debug)]
pub struct HostClock(Instant);

impl Default for HostClock {
    fn default() -> Self {
        HostClock(Instant::now())
    }
}

impl Clock for HostClock {
    fn now(&mut self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
    fn ticks_per_us(&self) -> u64 {
        1000
    }
}

/// A short label of a planner setting for tables: `W=4 K=3 swap=best budget=500`; empty for
/// the plain episode.
pub fn config_label(cfg: &PlannerConfig) -> String {
    let mut parts = Vec::new();
    if cfg.beam > 1 {
        parts.push(format!("W={}", cfg.beam));
    }
    if cfg.check_top > 1 {
        parts.push(format!("K={}", cfg.check_top));
    }
    match cfg.swap {
        Swap::Off => {}
        Swap::First => parts.push("swap=first".into()),
        Swap::Best => parts.push("swap=best".into()),
    }
    if cfg.swap_top > 0 {
        parts.push(format!("swap-top={}", cfg.swap_top));
    }
    if let Some(b) = cfg.lp_budget {
        parts.push(format!("budget={b}"));
    }
    if let Some(d) = cfg.deadline_us {
        parts.push(format!("deadline={}ms", d as f64 / 1e3));
    }
    parts.join(" ")
}

/// The label of a core planner in tables: `sapo-rl` or `sapo-rl (W=4 K=3 swap=best)`.
pub fn planner_label(name: &str, cfg: &PlannerConfig) -> String {
    let l = config_label(cfg);
    if l.is_empty() {
        name.to_string()
    } else {
        format!("{name} ({l})")
    }
}

/// Anything that plans forces for a measured gap.
pub trait Planner {
    /// A short name for tables (`greedy`, `exact`, `sapo-rl`, ...).
    fn name(&self) -> String;
    /// Plans for one pair under a stop rule: a stop rule the planner cannot serve is
    /// [`crate::Error::Input`], a failure of the planner itself its own module's error
    /// ([`EvalError`] for the core's planners).
    fn plan(&mut self, surrogate: &Surrogate, psi: &[f64], stop: Stop<f64>) -> crate::Result<Plan>;
}

fn plan_of(set: &[u8], forces_by_actuator: &[f64]) -> Plan {
    Plan {
        actuators: set.to_vec(),
        forces: set
            .iter()
            .map(|&e| forces_by_actuator[e as usize])
            .collect(),
        ..Plan::default()
    }
}

/// A core [`Policy`] (greedy, learned agents) run through the core planner
/// ([`sapo_core::plan::planner`]): the plain episode, the top-K episode, or a beam and local search.
#[derive(Debug)]
pub struct EpisodePlanner<P> {
    /// The policy.
    pub policy: P,
    /// Name for tables.
    pub label: String,
    /// The search setting (beam width, candidates per node, swap, budget, deadline).
    pub config: PlannerConfig,
    ws: Box<PlannerWorkspace<f64>>,
}

impl<P> EpisodePlanner<P> {
    /// Wraps a policy as the plain episode with a top-K LP check (`0` = the policy's default).
    pub fn new(policy: P, label: impl Into<String>, check_top: u8) -> Self {
        let config = PlannerConfig {
            check_top,
            ..PlannerConfig::PLAIN
        };
        Self::with_config(policy, label, config)
    }

    /// Wraps a policy with a planner setting.
    pub fn with_config(policy: P, label: impl Into<String>, config: PlannerConfig) -> Self {
        EpisodePlanner {
            policy,
            label: label.into(),
            config,
            ws: Box::new(PlannerWorkspace::new()),
        }
    }
}

impl<P: Policy<f64>> Planner for EpisodePlanner<P> {
    fn name(&self) -> String {
        self.label.clone()
    }
    fn plan(&mut self, s: &Surrogate, psi: &[f64], stop: Stop<f64>) -> crate::Result<Plan> {
        let plant = s.plant().map_err(EvalError::from)?;
        let out = plan(
            &plant,
            psi,
            stop,
            &self.config,
            &mut self.policy,
            &mut HostClock::default(),
            &mut self.ws,
        )
        .map_err(EvalError::from)?;
        Ok(Plan {
            lp_solves: Some(out.lp_solves),
            cut: out.cut,
            ..plan_of(&out.set, &out.forces)
        })
    }
}

/// Greedy (eq. 7).
pub fn greedy() -> EpisodePlanner<Greedy> {
    EpisodePlanner::new(Greedy, "greedy", 0)
}

/// A fixed layout per count: `uniform` (equally spaced) or `all`.
#[derive(Clone, Copy, Debug)]
pub enum Layout {
    /// `round(linspace(0, m - 1, M))`.
    Uniform,
    /// All m actuators (the stop rule's count is ignored).
    All,
}

impl Planner for Layout {
    fn name(&self) -> String {
        match self {
            Layout::Uniform => "uniform".into(),
            Layout::All => "all".into(),
        }
    }
    fn plan(&mut self, s: &Surrogate, psi: &[f64], stop: Stop<f64>) -> crate::Result<Plan> {
        let plant = s.plant().map_err(EvalError::from)?;
        let mut ws = EpisodeWorkspace::new();
        let m = s.m;
        let out = match self {
            Layout::Uniform => run_layout(&plant, psi, stop, |c| uniform_layout(m, c), &mut ws)
                .map_err(EvalError::from)?,
            Layout::All => {
                // "All" is m actuators: a smaller count or cap is refused, not replaced.
                match stop {
                    Stop::Count(c) if c as usize != m => {
                        return Err(crate::Error::Input(format!(
                            "-M {c}: the `all` policy uses all {m} actuators (give -M {m} or --mg-spec)"
                        )))
                    }
                    Stop::Spec { max, .. } if (max as usize) < m => {
                        return Err(crate::Error::Input(format!(
                            "--max-actuators {max}: the `all` policy uses all {m} actuators"
                        )))
                    }
                    _ => {}
                }
                // In spec mode "all" still means all m (or none if psi already meets it).
                run_layout(
                    &plant,
                    psi,
                    stop,
                    |c| if c == 0 { all_layout(0) } else { all_layout(m) },
                    &mut ws,
                )
                .map_err(EvalError::from)?
            }
        };
        Ok(plan_of(&out.set, &out.forces))
    }
}

/// The certified optimum ([`crate::exact`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct Exact;

impl Planner for Exact {
    fn name(&self) -> String {
        "exact".into()
    }
    fn plan(&mut self, s: &Surrogate, psi: &[f64], stop: Stop<f64>) -> crate::Result<Plan> {
        let plant = s.plant().map_err(EvalError::from)?;
        let sol = match stop {
            Stop::Count(c) => exact_count(&plant, psi, c as usize),
            Stop::Spec { mg, max } => exact_spec(&plant, psi, mg, max as usize),
        }
        .map_err(EvalError::from)?;
        Ok(Plan {
            actuators: sol.set,
            forces: sol.forces,
            ..Plan::default()
        })
    }
}

/// One pair's result.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PairResult {
    /// `source->target`.
    pub name: String,
    /// Max gap before shape control.
    pub initial_mg: f64,
    /// Max gap after.
    pub mg: f64,
    /// RMS gap after.
    pub rmsg: f64,
    /// Largest node distance after.
    pub max_node: f64,
    /// Chosen actuators.
    pub actuators: Vec<u8>,
    /// Forces (lbf), in the order of `actuators`.
    pub forces: Vec<f64>,
    /// Largest |force| (lbf).
    pub max_force: f64,
    /// Spec met (count mode: true).
    pub met: bool,
    /// Planning time (s).
    pub seconds: f64,
    /// Planning time (microseconds of wall clock on the host).
    pub planner_us: f64,
    /// LP solves of the plan (core planners; `null` for exact, PPO and layouts).
    pub lp_solves: Option<u32>,
    /// Whether the LP budget or the deadline cut the search: `"budget"`, `"deadline"` or `null`.
    pub cut: Option<String>,
}

impl PairResult {
    /// The record of forces `full` (all m, lbf) applied to the gap `psi` of pair `name` under
    /// `s`, with the chosen `actuators` (their forces are listed in that order); `met` against
    /// `spec` (always true without one). No timing or LP count: the caller sets those.
    pub fn measure(
        name: &str,
        s: &Surrogate,
        psi: &[f64],
        full: &[f64],
        actuators: Vec<u8>,
        spec: Option<f64>,
    ) -> PairResult {
        let m = Metrics::of(&s.apply(psi, full));
        let forces: Vec<f64> = actuators.iter().map(|&e| full[e as usize]).collect();
        PairResult {
            name: name.to_string(),
            initial_mg: Metrics::of(psi).mg,
            mg: m.mg,
            rmsg: m.rmsg,
            max_node: m.max_node,
            max_force: forces.iter().fold(0.0f64, |a, f| a.max(f.abs())),
            actuators,
            forces,
            met: spec.is_none_or(|x| m.mg <= x * (1.0 + 1e-9)),
            seconds: 0.0,
            planner_us: 0.0,
            lp_solves: None,
            cut: None,
        }
    }
}

impl Means {
    /// The means of `rows` (zeros for none).
    pub fn of(rows: &[PairResult]) -> Means {
        let k = rows.len().max(1) as f64;
        let avg = |f: &dyn Fn(&PairResult) -> f64| rows.iter().map(f).sum::<f64>() / k;
        Means {
            initial_mg: avg(&|r| r.initial_mg),
            mg: avg(&|r| r.mg),
            rmsg: avg(&|r| r.rmsg),
            max_node: avg(&|r| r.max_node),
            actuators: avg(&|r| r.actuators.len() as f64),
            max_force: avg(&|r| r.max_force),
            met: avg(&|r| r.met as u8 as f64),
            lp_solves: rows
                .iter()
                .map(|r| r.lp_solves.map(f64::from))
                .sum::<Option<f64>>()
                .map(|t| t / k),
            planner_us: avg(&|r| r.planner_us),
            cut: rows.iter().filter(|r| r.cut.is_some()).count(),
        }
    }
}

/// Means over the pairs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Means {
    /// Mean initial max gap.
    pub initial_mg: f64,
    /// Mean final max gap.
    pub mg: f64,
    /// Mean final RMSG.
    pub rmsg: f64,
    /// Mean largest node distance.
    pub max_node: f64,
    /// Mean number of actuators.
    pub actuators: f64,
    /// Mean of the per-pair largest |force|.
    pub max_force: f64,
    /// Share of pairs meeting the spec.
    pub met: f64,
    /// Mean LP solves per pair (core planners only).
    pub lp_solves: Option<f64>,
    /// Mean planning time per pair (microseconds).
    pub planner_us: f64,
    /// Pairs whose search was cut by the budget or the deadline.
    pub cut: usize,
}

/// A whole evaluation, as `sapo eval --json` writes it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Policy name.
    pub policy: String,
    /// `count` or `spec`.
    pub mode: String,
    /// The count or the cap.
    pub actuators: usize,
    /// The spec (spec mode).
    pub mg_spec: Option<f64>,
    /// The same spec under the name the figures read (`sapo plot counts`).
    pub spec: Option<f64>,
    /// Per pair.
    pub pairs: Vec<PairResult>,
    /// Means.
    pub mean: Means,
    /// Wall time of all plans (s).
    pub wall_seconds: f64,
}

/// Evaluates `planner` on `pairs`.
pub fn evaluate(
    planner: &mut dyn Planner,
    surrogate: &Surrogate,
    pairs: &[&Pair],
    stop: Stop<f64>,
) -> crate::Result<EvalReport> {
    let t0 = Instant::now();
    let mut rows = Vec::with_capacity(pairs.len());
    for p in pairs {
        let t = Instant::now();
        let plan = planner.plan(surrogate, &p.psi, stop)?;
        let seconds = t.elapsed().as_secs_f64();
        let mut full = vec![0.0; surrogate.m];
        for (&e, &f) in plan.actuators.iter().zip(&plan.forces) {
            let (lo, hi) = (surrogate.lo[e as usize], surrogate.hi[e as usize]);
            if !(f.is_finite() && f >= lo - 1e-9 && f <= hi + 1e-9) {
                return Err(EvalError::Force {
                    planner: planner.name(),
                    actuator: e,
                    force: f,
                    lo,
                    hi,
                }
                .into());
            }
            full[e as usize] = f;
        }
        let spec = match stop {
            Stop::Count(_) => None,
            Stop::Spec { mg, .. } => Some(mg),
        };
        rows.push(PairResult {
            seconds,
            planner_us: seconds * 1e6,
            lp_solves: plan.lp_solves,
            cut: plan.cut.map(|c| match c {
                Cut::Budget => "budget".to_string(),
                Cut::Deadline => "deadline".to_string(),
            }),
            ..PairResult::measure(&p.name, surrogate, &p.psi, &full, plan.actuators, spec)
        });
    }
    let wall_seconds = t0.elapsed().as_secs_f64();
    let mean = Means::of(&rows);
    let (mode, actuators, mg_spec) = match stop {
        Stop::Count(c) => ("count", c as usize, None),
        Stop::Spec { mg, max } => ("spec", max as usize, Some(mg)),
    };
    Ok(EvalReport {
        policy: planner.name(),
        mode: mode.into(),
        actuators,
        mg_spec,
        spec: mg_spec,
        pairs: rows,
        mean,
        wall_seconds,
    })
}

impl EvalReport {
    /// The per-pair table and the means, as `sapo eval` prints them.
    pub fn table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:<14} {:>9} {:>9} {:>9} {:>9} {:>3}  {:<28} forces (lbf)",
            "pair", "init MG", "MG", "RMSG", "max node", "n", "actuators"
        );
        for r in &self.pairs {
            let acts = r
                .actuators
                .iter()
                .map(|a| a.to_string())
                .collect::<Vec<_>>()
                .join(",");
            let forces = r
                .forces
                .iter()
                .map(|f| format!("{f:.0}"))
                .collect::<Vec<_>>()
                .join(",");
            let _ = writeln!(
                s,
                "{:<14} {:>9.6} {:>9.6} {:>9.6} {:>9.6} {:>3}  {:<28} {}",
                r.name,
                r.initial_mg,
                r.mg,
                r.rmsg,
                r.max_node,
                r.actuators.len(),
                acts,
                forces
            );
        }
        let m = &self.mean;
        let _ = writeln!(
            s,
            "{:<14} {:>9.6} {:>9.6} {:>9.6} {:>9.6} {:>5.2}  ({} pairs, {}{}, {:.3} s)",
            "mean",
            m.initial_mg,
            m.mg,
            m.rmsg,
            m.max_node,
            m.actuators,
            self.pairs.len(),
            self.policy,
            match self.mg_spec {
                Some(x) => format!(", spec {x}, met {:.0} %", 100.0 * m.met),
                None => format!(", M = {}", self.actuators),
            },
            self.wall_seconds
        );
        s
    }
}
