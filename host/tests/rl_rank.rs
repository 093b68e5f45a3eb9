//! `rank_quality` on the built-in model: the greedy reference's top-1 recall equals a brute
//! force count (greedy's best candidate by LP is an unchosen optimal member), greedy's `next`
//! equals its `any` (the walk is greedy's order), recalls grow with k, and every state of the
//! walks is counted.

use rand::SeedableRng;
use sapo::builtin::{self, BuiltinConfig};
use sapo::rl::env::{PlacementEnv, StopRule};
use sapo::rl::net::{Arch, NetKind, Weights};
use sapo::rl::rank::rank_quality;
use sapo::rl::Features;
use sapo_core::lp::LpSolver;

type R = Result<(), Box<dyn std::error::Error>>;

#[test]
fn greedy_reference_matches_a_brute_force_count() -> R {
    let inst = builtin::instance(&BuiltinConfig::default())?;
    let s = &inst.surrogate;
    let plant = s.plant()?;
    let pairs: Vec<_> = inst.training_pairings().into_iter().take(12).collect();
    let m = 4;
    let stop = StopRule { max: m, spec: None };
    let sets: Vec<Vec<u8>> = pairs
        .iter()
        .map(|p| sapo::exact::exact_count(&plant, &p.psi, m).map(|x| x.set))
        .collect::<Result<_, _>>()?;
    let arch = Arch {
        kind: NetKind::Dueling,
        n: s.n,
        m: s.m,
        features: Features::Delta,
        hidden: 16,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let w = Weights::init(arch, &candle_nn::VarMap::new(), &mut rng)?;
    let rep = rank_quality(&w, s, &pairs, &sets, stop)?;
    assert_eq!((rep.pairings, rep.states), (12, 12 * m));
    assert_eq!(rep.greedy.any, rep.greedy.next);
    for r in [rep.agent, rep.greedy, rep.duals] {
        assert!(r.any[0] <= r.any[1] && r.any[1] <= r.any[2]);
        assert!(r.next[0] <= r.next[1] && r.next[1] <= r.next[2]);
        assert!(r.next.iter().zip(&r.any).all(|(n, a)| n <= a));
    }
    // Brute force: walk each optimal set in greedy order; count the states whose best
    // candidate over all unchosen actuators (by LP) is an optimal member.
    let mut env = PlacementEnv::new(s, &pairs, stop, Features::Paper)?;
    let mut lp = LpSolver::new();
    let mut hits = 0usize;
    for (i, set) in sets.iter().enumerate() {
        let optimal = set.iter().fold(0u32, |a, &e| a | (1 << e));
        let walk = sapo::rl::demos::greedy_order(&mut env, i, set)?;
        env.reset(i)?;
        for &next in &walk {
            let chosen = env.chosen();
            let mut best = (usize::MAX, f64::NEG_INFINITY);
            for e in (0..s.m).filter(|&e| chosen & (1 << e) == 0) {
                let r = env.peek_reward(e, &mut lp)?;
                if r > best.1 {
                    best = (e, r);
                }
            }
            if optimal & !chosen & (1 << best.0) != 0 {
                hits += 1;
            }
            env.step(next as usize)?;
        }
    }
    assert_eq!(rep.greedy.any[0], hits as f64 / (12 * m) as f64);
    // The duals' ranking is counted and informative: above the chance of a random top 1
    // (remaining members / unchosen candidates, 0.15 on average over the four steps here;
    // measured 0.27).
    assert!(rep.duals.any[0] > 0.2, "duals top-1 {}", rep.duals.any[0]);
    // Greedy's own episodes give greedy's MG (the core's episode, same ties).
    let mut ws = Box::new(sapo_core::plan::episode::EpisodeWorkspace::<f64>::new());
    let mut g = 0.0;
    for p in &pairs {
        g += sapo_core::plan::episode::run_episode(
            &plant,
            &p.psi,
            sapo_core::plan::episode::Stop::Count(m as u8),
            &mut sapo_core::plan::policy::Greedy,
            0,
            &mut ws,
        )?
        .mg;
    }
    let g = g / pairs.len() as f64;
    assert!(
        (rep.greedy_mg - g).abs() <= 1e-12 * g,
        "{} vs {g}",
        rep.greedy_mg
    );
    assert!(rep.duals_mg.is_finite() && rep.duals_mg > 0.0);
    // Greedy is not perfect here (otherwise the figure tells nothing).
    assert!(
        rep.greedy.any[0] < 1.0,
        "greedy top-1 {}",
        rep.greedy.any[0]
    );
    Ok(())
}
