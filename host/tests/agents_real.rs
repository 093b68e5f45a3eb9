//! The trained agents committed in `models/` (see `models/README.md` for the commands that
//! produced them), measured on the 30 real test pairs: the SAPO-RL issue's figures and the
//! controller issue's quantisation cost. The thresholds are the issue's targets where the
//! agents meet them and the measured figures (with a small margin) where they do not, so a
//! regression in the core's episode, projection state, LP or int8 path fails here.

mod common;

use sapo::agent::{export_blob, quant_cost, FloatNet, Rounding, CALIBRATION_STATES};
use sapo::eval::{evaluate, EpisodePlanner};
use sapo::problem::Split;
use sapo_core::plan::episode::Stop;
use std::path::PathBuf;

type R = Result<(), Box<dyn std::error::Error>>;

fn model(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../models")
        .join(name)
}

/// The real data set (`None` outside CI when it is missing; see `common::data_dir`).
fn real_instance() -> Result<Option<sapo::Instance>, Box<dyn std::error::Error>> {
    match common::data_dir() {
        Some(dir) => Ok(Some(sapo::data::load_dataset(&dir, None)?)),
        None => Ok(None),
    }
}

fn mean_mg(
    inst: &sapo::Instance,
    agent: &str,
    stop: Stop<f64>,
    check_top: u8,
) -> Result<(f64, f64), Box<dyn std::error::Error>> {
    let a = sapo::rl::load_agent(model(agent))?;
    let mut planner = EpisodePlanner::new(a, "sapo-rl", check_top);
    let pairs = inst.pairs_of(Some(Split::Test));
    assert_eq!(pairs.len(), 30);
    let r = evaluate(&mut planner, &inst.surrogate, &pairs, stop)?;
    Ok((r.mean.mg, r.mean.actuators))
}

#[test]
fn sapo_rl_m5_meets_the_issue_targets() -> R {
    let Some(inst) = real_instance()? else {
        return Ok(());
    };
    // Greedy 0.041457, best fixed layout 0.034165, exact 0.016579; issue 11's target <= 0.0240.
    // The agent trained with prefix targets (optima of M = 4, 3 and spec 0.03, of the real
    // pairings and 3000 generated gaps), 6000 generated gaps in its 5-set optima, hidden 92,
    // selected with `--select-spec 0.03`: measured 0.020686 plain, 0.023202 with the top-3
    // check (more myopic than the agent's own ranking, as at M = 10).
    let (mg, _) = mean_mg(&inst, "sapo-rl-m5.safetensors", Stop::Count(5), 1)?;
    assert!(mg <= 0.0240, "SAPO-RL M = 5 mean MG {mg}");
    assert!(
        mg <= 0.0208,
        "SAPO-RL M = 5 mean MG {mg} (measured 0.020686)"
    );
    let (mg3, _) = mean_mg(&inst, "sapo-rl-m5.safetensors", Stop::Count(5), 3)?;
    assert!(mg3 <= 0.0233, "top-3 {mg3}");
    // Spec mode: issue 11's target <= 4.4 (greedy 5.40, exact 3.67): measured 4.200 (126
    // actuators over 30 pairs; the agents before 4.600 and 4.667), pinned.
    let (_, count) = mean_mg(
        &inst,
        "sapo-rl-m5.safetensors",
        Stop::Spec { mg: 0.03, max: 18 },
        1,
    )?;
    assert!(
        count <= 4.4,
        "spec 0.03: mean count {count} over the target 4.4"
    );
    assert!(count <= 4.2 + 1e-9, "spec 0.03: mean count {count}");
    Ok(())
}

#[test]
fn sapo_rl_m10_meets_the_issue_targets() -> R {
    let Some(inst) = real_instance()? else {
        return Ok(());
    };
    // Greedy 0.011191, uniform 0.012468, exact 0.008404; issue 11's target <= 0.0108. The
    // agent with the LP-duals feature: measured 0.009494 plain and 0.009616 with the top-3
    // check (LP-checking the network's top 3 is more myopic than its own ranking here).
    let (mg, _) = mean_mg(&inst, "sapo-rl-m10.safetensors", Stop::Count(10), 1)?;
    assert!(mg <= 0.0096, "SAPO-RL M = 10 mean MG {mg}");
    let (mg3, _) = mean_mg(&inst, "sapo-rl-m10.safetensors", Stop::Count(10), 3)?;
    assert!(mg3 <= 0.0097, "SAPO-RL M = 10 top-3 mean MG {mg3}");
    Ok(())
}

/// Exports `agent` with the exporter's defaults and checks its quantisation cost on the test
/// pairs at `m` actuators: for each `(K, sets, rel)`, with the top-K LP check, at least `sets`
/// of 30 same actuator sets, mean MG within `rel`, and argmax agreement >= 98 %.
fn int8_cost(agent: &str, m: u8, checks: &[(u8, usize, f64)]) -> R {
    let Some(inst) = real_instance()? else {
        return Ok(());
    };
    let s = &inst.surrogate;
    let net = FloatNet::load(&model(agent))?;
    let blob = export_blob(
        &net,
        s,
        &inst.training_pairings(),
        CALIBRATION_STATES,
        Rounding::default(),
    )?
    .blob;
    let pairs = inst.pairs_of(Some(Split::Test));
    for &(k, min_sets, max_rel) in checks {
        let c = quant_cost(&net, &blob, s, &pairs, m, k)?;
        let rel = (c.mean_mg_int8 - c.mean_mg_f32).abs() / c.mean_mg_f32;
        assert!(
            c.same_sets >= min_sets,
            "{agent} top-{k}: same sets {}/30",
            c.same_sets
        );
        assert!(rel <= max_rel, "{agent} top-{k}: mean MG differs by {rel}");
        assert!(
            c.argmax_agree * 100 >= 98 * c.steps,
            "{agent} top-{k}: argmax {}/{}",
            c.argmax_agree,
            c.steps
        );
    }
    Ok(())
}

/// The controller issue's figure: >= 95 % (28.5 of 30) same sets, mean MG within 2 %.
/// Measured with the exporter's default (head fold, GPTQ, layer 2 split into two int8
/// channels of fineness 8) on the agent with the LP-duals feature (issue 11): top-1 299/300
/// steps, 29/30 same sets, -0.12 % MG (int8 0.00948); top-3 298/300, 30/30, +0.00 %. The
/// argmax agreement compares the policies' scores with the duals term on both sides.
#[test]
fn int8_export_of_the_m10_agent_keeps_its_sets() -> R {
    int8_cost(
        "sapo-rl-m10.safetensors",
        10,
        &[(1, 29, 0.02), (3, 29, 0.02)],
    )
}

/// The M = 5 agent of issue 11 (with the duals feature): top-1 149/150 steps, 29/30 sets,
/// -0.27 % (int8 0.02384); top-3 149/150, 28/30, -0.80 %.
#[test]
fn int8_export_of_the_m5_agent_keeps_its_sets() -> R {
    int8_cost("sapo-rl-m5.safetensors", 5, &[(1, 29, 0.01), (3, 28, 0.01)])
}
