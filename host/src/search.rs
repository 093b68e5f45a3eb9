//! The planner's quality-versus-cost grid: one policy under every beam width W, candidates per
//! node K and swap mode, on a list of pairs, with the plain policy, greedy, uniform and the
//! exact optimum as reference points. `sapo bench planner` prints and writes it; `sapo plot
//! planner` draws it; `sapo demo` uses one point of it.
//!
//! Every setting of the grid runs in the same process one after the other, so the host times
//! (median over pairs of one plan's wall time) are comparable within a run; they are not
//! comparable across machines, the LP solve counts are.

use crate::eval::{config_label, evaluate, EpisodePlanner, Exact, Layout, Planner};
use crate::problem::{Pair, Surrogate};
use sapo_core::plan::episode::Stop;
use sapo_core::plan::planner::{PlannerConfig, Swap};
use sapo_core::plan::policy::Policy;
use serde::{Deserialize, Serialize};

/// One setting of the grid, measured.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GridRow {
    /// Policy name (`greedy`, `sapo-rl`, ...).
    pub policy: String,
    /// Beam width.
    pub beam: u8,
    /// Candidates LP-checked per node (`0` = all).
    pub check_top: u8,
    /// `off`, `first` or `best`.
    pub swap: String,
    /// Swap candidates per actuator taken out (`0` = all).
    pub swap_top: u8,
    /// The LP budget per plan (`0` = none).
    pub lp_budget: u32,
    /// Mean max gap over the pairs.
    pub mean_mg: f64,
    /// Mean LP solves per plan.
    pub lp_solves: f64,
    /// Median wall time of one plan on the host (microseconds).
    pub median_us: f64,
    /// Pairs whose search the budget or deadline cut.
    pub cut: usize,
}

/// A reference method's mean max gap on the same pairs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Reference {
    /// `plain`, `greedy`, `uniform`, `exact`.
    pub name: String,
    /// Mean max gap.
    pub mean_mg: f64,
}

/// The swap mode's name in tables and files.
pub fn swap_name(s: Swap) -> &'static str {
    match s {
        Swap::Off => "off",
        Swap::First => "first",
        Swap::Best => "best",
    }
}

/// Runs `policy` under one setting and summarises it.
pub fn measure<P: Policy<f64>>(
    policy: P,
    name: &str,
    cfg: PlannerConfig,
    surrogate: &Surrogate,
    pairs: &[&Pair],
    stop: Stop<f64>,
) -> crate::Result<GridRow> {
    let mut planner = EpisodePlanner::with_config(policy, name, cfg);
    let report = evaluate(&mut planner, surrogate, pairs, stop)?;
    let mut times: Vec<f64> = report.pairs.iter().map(|p| p.planner_us).collect();
    Ok(GridRow {
        policy: name.to_string(),
        beam: cfg.beam,
        check_top: cfg.check_top,
        swap: swap_name(cfg.swap).to_string(),
        swap_top: cfg.swap_top,
        lp_budget: cfg.lp_budget.unwrap_or(0),
        mean_mg: report.mean.mg,
        lp_solves: report.mean.lp_solves.unwrap_or(0.0),
        median_us: crate::stats::median(&mut times),
        cut: report.mean.cut,
    })
}

/// Every `(W, K, swap)` of the grid for a policy; `K` is left out (all) when the policy does
/// not rank its candidates (greedy).
pub fn settings(beams: &[u8], tops: &[u8], swaps: &[Swap], ranks: bool) -> Vec<PlannerConfig> {
    let mut out = Vec::new();
    for &swap in swaps {
        for &beam in beams {
            let ks: Vec<u8> = if ranks { tops.to_vec() } else { vec![0] };
            for check_top in ks {
                out.push(PlannerConfig {
                    beam,
                    check_top,
                    swap,
                    ..PlannerConfig::PLAIN
                });
            }
        }
    }
    out
}

/// The reference methods on the same pairs (`exact` only if asked: it is the slow one).
pub fn references(
    surrogate: &Surrogate,
    pairs: &[&Pair],
    stop: Stop<f64>,
    with_exact: bool,
) -> crate::Result<Vec<Reference>> {
    let mut out = Vec::new();
    let mut methods: Vec<(&str, Box<dyn Planner>)> = vec![
        ("greedy", Box::new(crate::eval::greedy())),
        ("uniform", Box::new(Layout::Uniform)),
    ];
    if with_exact {
        methods.push(("exact", Box::new(Exact)));
    }
    for (name, mut p) in methods {
        let r = evaluate(p.as_mut(), surrogate, pairs, stop)?;
        out.push(Reference {
            name: name.into(),
            mean_mg: r.mean.mg,
        });
    }
    Ok(out)
}

/// The grid as a table: one line per setting, with the gap to the exact optimum when known.
pub fn table(rows: &[GridRow], refs: &[Reference]) -> String {
    use std::fmt::Write;
    let exact = refs.iter().find(|r| r.name == "exact").map(|r| r.mean_mg);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:<10} {:>3} {:>4} {:>5} {:>4} {:>6}  {:>9} {:>8} {:>10} {:>9} {:>4}",
        "policy",
        "W",
        "K",
        "swap",
        "top",
        "budget",
        "mean MG",
        "vs exact",
        "LP solves",
        "host us",
        "cut"
    );
    for r in rows {
        let k = if r.check_top == 0 {
            "all".to_string()
        } else {
            r.check_top.to_string()
        };
        let vs = exact
            .map(|e| format!("{:+.1} %", 100.0 * (r.mean_mg / e - 1.0)))
            .unwrap_or_default();
        let top = if r.swap_top == 0 {
            "all".to_string()
        } else {
            r.swap_top.to_string()
        };
        let budget = if r.lp_budget == 0 {
            "-".to_string()
        } else {
            r.lp_budget.to_string()
        };
        let _ = writeln!(
            s,
            "{:<10} {:>3} {:>4} {:>5} {:>4} {:>6}  {:>9.6} {:>8} {:>10.1} {:>9.0} {:>4}",
            r.policy,
            r.beam,
            k,
            r.swap,
            top,
            budget,
            r.mean_mg,
            vs,
            r.lp_solves,
            r.median_us,
            r.cut
        );
    }
    for r in refs {
        let vs = exact
            .map(|e| format!("{:+.1} %", 100.0 * (r.mean_mg / e - 1.0)))
            .unwrap_or_default();
        let _ = writeln!(
            s,
            "{:<10} {:>16}  {:>9.6} {:>8}",
            r.name, "(reference)", r.mean_mg, vs
        );
    }
    s
}

/// The label of a grid row for figures: `sapo-rl W=4 K=3 swap=best`.
pub fn row_label(r: &GridRow) -> String {
    let swap = match r.swap.as_str() {
        "first" => Swap::First,
        "best" => Swap::Best,
        _ => Swap::Off,
    };
    let cfg = PlannerConfig {
        beam: r.beam,
        check_top: r.check_top,
        swap,
        swap_top: r.swap_top,
        lp_budget: (r.lp_budget > 0).then_some(r.lp_budget),
        deadline_us: None,
        exclude: 0,
    };
    let l = config_label(&cfg);
    if l.is_empty() {
        r.policy.clone()
    } else {
        format!("{} {l}", r.policy)
    }
}
