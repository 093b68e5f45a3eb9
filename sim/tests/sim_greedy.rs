//! Greedy without a network in the simulated controller: the same plan at every `check_top`
//! (greedy LP-checks every candidate), and the host's f64 greedy's sets but where f32 round-off
//! breaks a near-tie; and the planner's default search through the controller beats it.
#![allow(clippy::unwrap_used)]

use sapo::eval::{evaluate, greedy};
use sapo_core::plan::planner::PlannerConfig;
use sapo_core::wire::msg::StopRule;
use sim::{run, SimConfig};

#[test]
fn greedy_is_the_same_at_every_check_top_and_matches_the_host() {
    let inst = sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap();
    let s = &inst.surrogate;
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    // The controller takes any check_top for greedy (the command lines refuse it).
    let cfg = |k| SimConfig {
        stop: StopRule::Count(5),
        search: PlannerConfig {
            check_top: k,
            ..PlannerConfig::PLAIN
        },
        ..SimConfig::default()
    };
    let base = run(s, None, None, &pairs, &cfg(1)).unwrap();
    for k in [0u8, 2, 3, 18] {
        let r = run(s, None, None, &pairs, &cfg(k)).unwrap();
        for (a, b) in r.iter().zip(&base) {
            assert_eq!(a.actuators, b.actuators, "{} at check_top {k}", a.name);
            assert_eq!(a.mg_predicted.to_bits(), b.mg_predicted.to_bits());
        }
    }
    // The host's f64 greedy: the same sets (f32 may break a near-tie the other way).
    let host = evaluate(
        &mut greedy(),
        s,
        &pairs,
        sapo_core::plan::episode::Stop::Count(5),
    )
    .unwrap();
    let same = base
        .iter()
        .zip(&host.pairs)
        .filter(|(a, b)| {
            let (mut x, mut y) = (a.actuators.clone(), b.actuators.clone());
            x.sort_unstable();
            y.sort_unstable();
            x == y
        })
        .count();
    let sim_mean = base.iter().map(|r| r.mg_predicted).sum::<f64>() / base.len() as f64;
    eprintln!(
        "sim greedy {sim_mean:.6}, host greedy {:.6}, same sets {same}/{}",
        host.mean.mg,
        base.len()
    );
    assert!(
        same + 1 >= base.len(),
        "only {same} of {} sets agree",
        base.len()
    );
    // The default search without a network (first swaps, 300 LP solves) beats plain greedy.
    let searched = run(
        s,
        None,
        None,
        &pairs,
        &SimConfig {
            search: PlannerConfig::search(false),
            ..cfg(1)
        },
    )
    .unwrap();
    let searched_mean =
        searched.iter().map(|r| r.mg_predicted).sum::<f64>() / searched.len() as f64;
    assert!(
        searched_mean < 0.8 * sim_mean,
        "search {searched_mean} vs greedy {sim_mean}"
    );
}
