//! Demonstrations from certified optima (`--demos`): the transitions walked along exact
//! optimal sets seed the replay, and DQfD pre-training on them alone already places actuators
//! far better than random and close to greedy on held-out pairings of the built-in model.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sapo::builtin::{self, BuiltinConfig};
use sapo::rl::demos;
use sapo::rl::env::{PlacementEnv, StopRule};
use sapo::rl::trainer::split_pairings;
use sapo::rl::{self, Features, Hyper, Method, NoProgress, TrainConfig};
use sapo::Pair;
use sapo_core::plan::episode::{run_episode, EpisodeWorkspace};
use sapo_core::plan::policy::Greedy;

type R = Result<(), Box<dyn std::error::Error>>;

#[test]
fn demonstrations_walk_the_optimal_sets() -> R {
    let inst = builtin::instance(&BuiltinConfig::default())?;
    let pairs = inst.training_pairings();
    let stop = StopRule { max: 4, spec: None };
    let mut env = PlacementEnv::new(&inst.surrogate, &pairs[..6], stop, Features::Paper)?;
    let plant = inst.surrogate.plant()?;
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let solve = |psi: &[f64]| demos::optimal_set(&plant, psi, stop);
    let ts = demos::collect(&mut env, &[0, 3, 5], 2, 1, 1.0, &mut rng, &solve)?;
    // 3 pairs x 2 orders x 4 steps, one-step transitions.
    assert_eq!(ts.len(), 24);
    for walk in ts.chunks(4) {
        let pair = walk[0].pair as usize;
        let exact = sapo::exact::exact_count(&plant, &pairs[pair].psi, 4)?;
        let mask = exact.set.iter().fold(0u32, |m, &e| m | (1 << e));
        // Every action is a member of the optimal set and the walk ends on it.
        assert!(walk
            .iter()
            .all(|t| mask & (1 << t.action) != 0 && t.pair as usize == pair));
        assert_eq!(walk[3].next.set, mask);
        // The margin's expert actions: the optimal members not yet chosen (4, 3, 2, 1 of them).
        for (k, t) in walk.iter().enumerate() {
            assert_eq!(t.expert, mask & !t.state.set);
            assert_eq!(t.expert.count_ones() as usize, 4 - k);
            assert!(t.expert & (1 << t.action) != 0);
        }
        assert!(walk[3].done && walk[..3].iter().all(|t| !t.done));
        // Rewards telescope to the optimum: sum r_t ||delta_t|| = f(0) - f(S*).
        env.reset(pair)?;
        let f0 = env.mg();
        let mut drop = 0.0;
        for t in walk {
            env.reset(pair)?;
            for e in 0..env.m() {
                if t.state.set & (1 << e) != 0 {
                    env.step(e)?;
                }
            }
            let norm: f64 = env.delta().iter().map(|d| d * d).sum::<f64>().sqrt();
            drop += t.reward as f64 * norm;
        }
        assert!(
            (f0 - drop - exact.mg).abs() < 1e-5 * f0,
            "{} vs {}",
            f0 - drop,
            exact.mg
        );
    }
    Ok(())
}

#[test]
fn pretraining_on_demonstrations_places_well() -> R {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let inst = builtin::instance(&BuiltinConfig::default())?;
    let cfg = TrainConfig {
        method: Method::SapoRl,
        actuators: 4,
        mg_spec: None,
        episodes: 10,
        seed: 3,
        features: Features::Paper,
        check_top: 0,
        demos: 40,
        demos_file: None,
        prefix_demos: Vec::new(),
        demo_kinds: Default::default(),
        eval_every: 10,
        hyper: Hyper {
            pretrain_updates: 600,
            demo_orders: 2,
            warmup: 100_000,
            val_pairings: 30,
            ..Hyper::default()
        },
    };
    let out = rl::train(&inst, &cfg, &mut NoProgress)?;
    assert_eq!(out.meta.demos, 40);
    assert_eq!(out.meta.demo_transitions, 40 * 2 * 4);
    // warm-up above the run's steps: only the pre-training updates ran.
    assert_eq!(out.meta.updates, 600);
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (_, val) = split_pairings(inst.training_pairings(), 30, &mut rng)?;
    let plant = inst.surrogate.plant()?;
    let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
    let mut greedy = 0.0;
    for p in &val {
        greedy += run_episode(
            &plant,
            &p.psi,
            StopRule { max: 4, spec: None }.to_core(),
            &mut Greedy,
            0,
            &mut ws,
        )?
        .mg;
    }
    greedy /= val.len() as f64;
    let _: &[Pair] = &val;
    eprintln!(
        "validation MG after pre-training {:.5}, greedy {greedy:.5}",
        out.meta.best_val_mg
    );
    assert!(
        out.meta.best_val_mg < 1.5 * greedy,
        "{} vs greedy {greedy}",
        out.meta.best_val_mg
    );
    Ok(())
}

#[test]
fn n_step_walks_sum_rewards_and_bootstrap_n_steps_ahead() -> R {
    let inst = builtin::instance(&BuiltinConfig::default())?;
    let pairs = inst.training_pairings();
    let stop = StopRule { max: 5, spec: None };
    let mut env = PlacementEnv::new(&inst.surrogate, &pairs[..2], stop, Features::Paper)?;
    let order = [9u8, 2, 16, 5, 12];
    let one = demos::walk(&mut env, 1, &order, 1, 1.0)?;
    let three = demos::walk(&mut env, 1, &order, 3, 1.0)?;
    assert_eq!(one.len(), 5);
    assert_eq!(three.len(), 5);
    for (t, tr) in three.iter().enumerate() {
        let end = (t + 3).min(5);
        let sum: f32 = one[t..end].iter().map(|x| x.reward).sum();
        assert!((tr.reward - sum).abs() < 1e-6);
        assert_eq!(tr.steps as usize, end - t);
        assert_eq!(tr.state, one[t].state);
        assert_eq!(tr.action, order[t]);
        assert_eq!(tr.next, one[end - 1].next);
        assert_eq!(tr.done, end == 5);
    }
    // Discounting: gamma = 0.5 weighs the second reward by 1/2 and the third by 1/4.
    let disc = demos::walk(&mut env, 1, &order, 3, 0.5)?;
    let want = one[0].reward + 0.5 * one[1].reward + 0.25 * one[2].reward;
    assert!((disc[0].reward - want).abs() < 1e-6);
    Ok(())
}
