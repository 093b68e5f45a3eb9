//! The planner on the 30 real test pairs with the committed agents (f64, the host's copy of the
//! core planner): the plain policy and the top-K episode unchanged, the default search within
//! the targets, greedy equal at every `check_top`, the LP-only beam and greedy + swap at
//! the figures of an independent HiGHS implementation (`../shared/docs/planner.md`).

mod common;

use sapo::eval::{evaluate, greedy, EpisodePlanner, EvalReport};
use sapo::problem::Split;
use sapo_core::plan::episode::Stop;
use sapo_core::plan::planner::{PlannerConfig, Swap};
use sapo_core::plan::policy::Greedy;
use std::path::PathBuf;

type R = Result<(), Box<dyn std::error::Error>>;

fn model(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../models")
        .join(name)
}

fn agent_report(
    inst: &sapo::Instance,
    agent: &str,
    cfg: PlannerConfig,
    stop: Stop<f64>,
) -> Result<EvalReport, Box<dyn std::error::Error>> {
    let a = sapo::rl::load_agent(model(agent))?;
    let mut p = EpisodePlanner::with_config(a, "sapo-rl", cfg);
    let pairs = inst.pairs_of(Some(Split::Test));
    assert_eq!(pairs.len(), 30);
    Ok(evaluate(&mut p, &inst.surrogate, &pairs, stop)?)
}

fn greedy_report(
    inst: &sapo::Instance,
    cfg: PlannerConfig,
    stop: Stop<f64>,
) -> Result<EvalReport, Box<dyn std::error::Error>> {
    let mut p = EpisodePlanner::with_config(Greedy, "greedy", cfg);
    let pairs = inst.pairs_of(Some(Split::Test));
    Ok(evaluate(&mut p, &inst.surrogate, &pairs, stop)?)
}

fn real() -> Result<Option<sapo::Instance>, Box<dyn std::error::Error>> {
    match common::data_dir() {
        Some(d) => Ok(Some(sapo::data::load_dataset(&d, None)?)),
        None => Ok(None),
    }
}

#[test]
fn default_search_meets_the_targets_with_the_committed_agents() -> R {
    let Some(inst) = real()? else { return Ok(()) };
    let s = PlannerConfig::SEARCH;
    // M = 10: plain 0.009494 (the agent with the LP-duals feature), search 0.008517, exact
    // 0.008404; target <= 0.0088.
    let r10 = agent_report(&inst, "sapo-rl-m10.safetensors", s, Stop::Count(10))?;
    let plain10 = agent_report(
        &inst,
        "sapo-rl-m10.safetensors",
        PlannerConfig::PLAIN,
        Stop::Count(10),
    )?;
    eprintln!(
        "M = 10 search {:.6} ({:.0} LP solves), plain {:.6}",
        r10.mean.mg,
        r10.mean.lp_solves.unwrap_or(0.0),
        plain10.mean.mg
    );
    assert!(
        r10.mean.mg <= 0.0088,
        "M = 10 search mean MG {}",
        r10.mean.mg
    );
    assert!(
        (plain10.mean.mg - 0.009494).abs() < 5e-6,
        "plain M = 10 changed: {}",
        plain10.mean.mg
    );
    for (a, b) in r10.pairs.iter().zip(&plain10.pairs) {
        assert!(
            a.mg <= b.mg * (1.0 + 1e-9),
            "{}: search {} worse than plain {}",
            a.name,
            a.mg,
            b.mg
        );
        assert!(
            a.lp_solves.unwrap_or(u32::MAX) <= 300,
            "{}: {:?} LP solves",
            a.name,
            a.lp_solves
        );
    }
    // M = 5: plain 0.020686 (the agent with prefix targets and generated gaps), search
    // 0.017271, exact 0.016579;
    // target <= 0.0185.
    let r5 = agent_report(&inst, "sapo-rl-m5.safetensors", s, Stop::Count(5))?;
    assert!(r5.mean.mg <= 0.0185, "M = 5 search mean MG {}", r5.mean.mg);
    // Spec 0.03 with the M = 5 agent: greedy 5.40, exact 3.67, search 3.70 (plain 4.20);
    // target <= 3.9, every spec met.
    let sp = agent_report(
        &inst,
        "sapo-rl-m5.safetensors",
        s,
        Stop::Spec { mg: 0.03, max: 18 },
    )?;
    eprintln!(
        "M = 5 search {:.6}, spec 0.03 count {:.2}",
        r5.mean.mg, sp.mean.actuators
    );
    assert!(
        sp.mean.actuators <= 3.9,
        "spec 0.03 mean count {}",
        sp.mean.actuators
    );
    assert_eq!(sp.mean.met, 1.0);
    Ok(())
}

#[test]
fn plain_and_top_k_are_the_episode_of_before() -> R {
    let Some(inst) = real()? else { return Ok(()) };
    // The committed agents' figures of `sapo eval` (the episode; README): plain and top-3
    // (the agents of issue 11 with the LP-duals feature).
    for (agent, stop, k, want) in [
        ("sapo-rl-m10.safetensors", Stop::Count(10), 1, 0.0094939),
        ("sapo-rl-m10.safetensors", Stop::Count(10), 3, 0.0096205),
        ("sapo-rl-m5.safetensors", Stop::Count(5), 1, 0.0206856),
        ("sapo-rl-m5.safetensors", Stop::Count(5), 3, 0.0232017),
    ] {
        let cfg = PlannerConfig {
            check_top: k,
            ..PlannerConfig::PLAIN
        };
        let r = agent_report(&inst, agent, cfg, stop)?;
        assert!(
            (r.mean.mg - want).abs() < 5e-7,
            "{agent} K = {k}: {} vs {want}",
            r.mean.mg
        );
        let per_step = match stop {
            Stop::Count(c) => c as f64 * k as f64,
            Stop::Spec { .. } => unreachable!(),
        };
        assert_eq!(
            r.mean.lp_solves,
            Some(per_step),
            "{agent} K = {k}: one LP per check"
        );
        assert_eq!(r.mean.cut, 0);
    }
    Ok(())
}

#[test]
fn greedy_is_the_same_at_every_check_top_and_its_search_matches_highs() -> R {
    let Some(inst) = real()? else { return Ok(()) };
    let pairs = inst.pairs_of(Some(Split::Test));
    let base = evaluate(&mut greedy(), &inst.surrogate, &pairs, Stop::Count(10))?;
    assert!(
        (base.mean.mg - 0.011191).abs() < 5e-7,
        "greedy {}",
        base.mean.mg
    );
    for k in [1u8, 2, 3, 6, 18] {
        let cfg = PlannerConfig {
            check_top: k,
            ..PlannerConfig::PLAIN
        };
        let r = greedy_report(&inst, cfg, Stop::Count(10))?;
        assert_eq!(r.mean.mg.to_bits(), base.mean.mg.to_bits(), "check_top {k}");
    }
    // Greedy + best-improvement swaps: HiGHS 0.008592 (M = 10), 0.017769 (M = 5).
    let swap = PlannerConfig {
        swap: Swap::Best,
        ..PlannerConfig::PLAIN
    };
    let r = greedy_report(&inst, swap, Stop::Count(10))?;
    assert!(
        (r.mean.mg - 0.008592).abs() < 2e-6,
        "greedy + swap M = 10: {}",
        r.mean.mg
    );
    let r = greedy_report(&inst, swap, Stop::Count(5))?;
    assert!(
        (r.mean.mg - 0.017769).abs() < 2e-6,
        "greedy + swap M = 5: {}",
        r.mean.mg
    );
    // The LP-only beam: never worse than greedy, and at W = 8 within 5 % of the optimum at
    // M = 10 (HiGHS: 0.008829; exact 0.008404).
    let w8 = PlannerConfig {
        beam: 8,
        ..PlannerConfig::PLAIN
    };
    let r = greedy_report(&inst, w8, Stop::Count(10))?;
    eprintln!("LP-only beam W = 8, M = 10: {:.6}", r.mean.mg);
    assert!(
        r.mean.mg <= 0.008829 + 1e-6,
        "LP-only beam W = 8: {}",
        r.mean.mg
    );
    for (a, b) in r.pairs.iter().zip(&base.pairs) {
        assert!(
            a.mg <= b.mg * (1.0 + 1e-9),
            "{}: beam worse than greedy",
            a.name
        );
    }
    Ok(())
}
