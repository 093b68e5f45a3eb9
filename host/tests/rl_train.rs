//! Training SAPO-RL and SAPO-ReEs agents for a few episodes on the built-in model: the
//! checkpoint round trip (weights, sidecar, and the validation figure it records), same seed
//! same weights, and that a short D3QN run learns something a random placement does not.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sapo::builtin::{self, BuiltinConfig};
use sapo::rl::agent::evaluate;
use sapo::rl::env::{PlacementEnv, StopRule};
use sapo::rl::trainer::split_pairings;
use sapo::rl::{self, checkpoint, Features, Hyper, Method, NoProgress, TrainConfig};
use sapo::{Instance, Pair};

type R = Result<(), Box<dyn std::error::Error>>;

fn instance() -> Result<Instance, Box<dyn std::error::Error>> {
    Ok(builtin::instance(&BuiltinConfig::default())?)
}

fn tiny(method: Method, features: Features, seed: u64) -> TrainConfig {
    TrainConfig {
        method,
        actuators: 3,
        mg_spec: None,
        episodes: 40,
        seed,
        features,
        check_top: 0,
        demos: 0,
        demos_file: None,
        prefix_demos: Vec::new(),
        demo_kinds: Default::default(),
        eval_every: 20,
        hyper: Hyper {
            batch: 16,
            warmup: 30,
            target_every: 50,
            val_pairings: 12,
            hidden: 32,
            ..Hyper::default()
        },
    }
}

fn tmp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("sapo-rl-test-{}-{name}", std::process::id()))
}

/// The validation pairings a run with `seed` holds out (the trainer's first draw).
fn val_pairs(
    inst: &Instance,
    seed: u64,
    val: usize,
) -> Result<Vec<Pair>, Box<dyn std::error::Error>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    Ok(split_pairings(inst.training_pairings(), val, &mut rng)?.1)
}

fn round_trip(method: Method, features: Features) -> R {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let inst = instance()?;
    let cfg = tiny(method, features, 7);
    let a = rl::train(&inst, &cfg, &mut NoProgress)?;
    let b = rl::train(&inst, &cfg, &mut NoProgress)?;
    // Same seed, same everything.
    assert_eq!(a.weights.flat_values()?, b.weights.flat_values()?);
    let figures = |h: &[rl::EvalPoint]| -> Vec<[f64; 6]> {
        h.iter()
            .map(|p| {
                [
                    p.episode as f64,
                    p.train_mg,
                    p.train_rmsg,
                    p.val_mg,
                    p.test_mg,
                    p.test_rmsg,
                ]
            })
            .collect()
    };
    assert_eq!(figures(&a.meta.history), figures(&b.meta.history));
    assert_eq!(a.meta.history.len(), 2);
    assert_eq!(a.meta.episodes, 40);
    assert!(a.meta.updates > 0, "no gradient update ran");
    // Another seed gives other weights.
    let c = rl::train(&inst, &tiny(method, features, 8), &mut NoProgress)?;
    assert_ne!(a.weights.flat_values()?, c.weights.flat_values()?);

    let path = tmp(&format!(
        "{}-{}.safetensors",
        method.name(),
        features.name()
    ));
    checkpoint::save(&path, &a.weights, &a.meta)?;
    let agent = rl::load_agent(&path)?;
    assert_eq!(agent.weights().flat_values()?, a.weights.flat_values()?);
    let meta = agent.meta().ok_or("loaded agent has no sidecar")?;
    assert_eq!(meta, &a.meta);
    assert_eq!(meta.arch.in_dim(), features.blocks() * inst.surrogate.n);
    // The saved weights reproduce the validation MG that selected them, through the core
    // episode and the Policy implementation.
    let val = val_pairs(&inst, 7, 12)?;
    let refs: Vec<&Pair> = val.iter().collect();
    let s = evaluate(
        &agent,
        &inst.surrogate,
        &refs,
        StopRule { max: 3, spec: None },
        0,
    )?;
    assert_eq!(s.pairs, 12);
    assert!(
        (s.mg - meta.best_val_mg).abs() <= 1e-12,
        "{} vs {}",
        s.mg,
        meta.best_val_mg
    );
    assert!(meta
        .history
        .iter()
        .any(|p| p.episode == meta.best_episode as u64 && p.val_mg == meta.best_val_mg));
    assert_eq!(s.count, 3.0);

    // A damaged sidecar is an input error (exit code 2), not a panic.
    let side = checkpoint::sidecar_path(&path);
    let text = std::fs::read_to_string(&side)?;
    std::fs::write(&side, text.replace("\"in_dim\"", "\"in_dim_\""))?;
    let err = rl::load_agent(&path)
        .err()
        .ok_or("damaged sidecar loaded")?;
    assert!(matches!(err, rl::RlError::Checkpoint(_)), "{err}");
    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(&side);
    Ok(())
}

#[test]
fn d3qn_round_trip_and_determinism() -> R {
    round_trip(Method::SapoRl, Features::Paper)
}

#[test]
fn d3qn_delta_features_round_trip() -> R {
    round_trip(Method::SapoRl, Features::Delta)
}

#[test]
fn d3qn_duals_features_round_trip() -> R {
    round_trip(Method::SapoRl, Features::Duals)
}

#[test]
fn reward_estimator_round_trip_and_determinism() -> R {
    round_trip(Method::SapoRees, Features::Paper)
}

/// Mean final MG of uniformly random placements of `m` actuators over `pairs`.
fn random_mg(inst: &Instance, pairs: &[Pair], m: usize) -> Result<f64, Box<dyn std::error::Error>> {
    let mut env = PlacementEnv::new(
        &inst.surrogate,
        pairs,
        StopRule { max: m, spec: None },
        Features::Paper,
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let mut total = 0.0;
    let reps = 5;
    for p in 0..pairs.len() {
        for _ in 0..reps {
            env.reset(p)?;
            loop {
                let free: Vec<usize> = (0..env.m())
                    .filter(|&e| env.chosen() & (1 << e) == 0)
                    .collect();
                if env.step(free[rng.gen_range(0..free.len())])?.done {
                    break;
                }
            }
            total += env.mg();
        }
    }
    Ok(total / (pairs.len() * reps) as f64)
}

#[test]
fn short_d3qn_run_beats_random_placement() -> R {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let inst = instance()?;
    let cfg = TrainConfig {
        method: Method::SapoRl,
        actuators: 4,
        mg_spec: None,
        episodes: 300,
        seed: 1,
        features: Features::Paper,
        check_top: 0,
        demos: 0,
        demos_file: None,
        prefix_demos: Vec::new(),
        demo_kinds: Default::default(),
        eval_every: 100,
        hyper: Hyper {
            val_pairings: 30,
            ..Hyper::default()
        },
    };
    let out = rl::train(&inst, &cfg, &mut NoProgress)?;
    let val = val_pairs(&inst, 1, 30)?;
    let random = random_mg(&inst, &val, 4)?;
    eprintln!(
        "validation MG: trained {:.5}, random {random:.5}",
        out.meta.best_val_mg
    );
    assert!(
        out.meta.best_val_mg < 0.8 * random,
        "trained {} vs random {random}",
        out.meta.best_val_mg
    );
    Ok(())
}

#[test]
fn select_spec_keeps_the_fewest_spec_actuators_within_the_slack() -> R {
    std::env::set_var("RAYON_NUM_THREADS", "1");
    let inst = instance()?;
    let mut cfg = tiny(Method::SapoRl, Features::Paper, 7);
    cfg.episodes = 60;
    cfg.eval_every = 5;
    let plain = rl::train(&inst, &cfg, &mut NoProgress)?;
    // A spec at greedy's M = 3 figure: counts of 4 to 7 actuators along the run.
    let x = 1.0 * plain.meta.val_greedy_mg;
    cfg.hyper.select_spec = Some(x);
    cfg.hyper.select_slack = 1.0;
    let sel = rl::train(&inst, &cfg, &mut NoProgress)?;
    // The selection reads the run, it does not change it.
    let mgs = |o: &rl::TrainOutcome| o.meta.history.iter().map(|p| p.val_mg).collect::<Vec<_>>();
    assert_eq!(mgs(&plain), mgs(&sel));
    assert!(plain.meta.history.iter().all(|p| p.val_count.is_nan()));
    let h = &sel.meta.history;
    assert_eq!(h.len(), 12);
    assert!(h
        .iter()
        .all(|p| p.val_count.is_finite() && p.val_count >= 1.0));
    // The rule: within the slack (100 %) of the best validation MG, the fewest spec
    // actuators, then the lowest MG.
    let best = h.iter().map(|p| p.val_mg).fold(f64::INFINITY, f64::min);
    let limit = (1.0 + cfg.hyper.select_slack) * best;
    let ok: Vec<&rl::EvalPoint> = h.iter().filter(|p| p.val_mg <= limit).collect();
    let fewest = ok.iter().map(|p| p.val_count).fold(f64::INFINITY, f64::min);
    let want = ok
        .iter()
        .filter(|p| p.val_count == fewest)
        .min_by(|a, b| a.val_mg.total_cmp(&b.val_mg))
        .ok_or("no candidate")?;
    assert_eq!(sel.meta.best_episode as u64, want.episode);
    assert_eq!(sel.meta.best_val_mg, want.val_mg);
    assert_eq!(sel.meta.hyper.select_spec, Some(x));
    // The kept weights reproduce that spec count on the validation pairings.
    let val = val_pairs(&inst, 7, 12)?;
    let refs: Vec<&Pair> = val.iter().collect();
    let agent = sel.agent();
    let rule = StopRule {
        max: inst.surrogate.m,
        spec: Some(x),
    };
    let s = evaluate(&agent, &inst.surrogate, &refs, rule, 0)?;
    assert_eq!(s.count, fewest);

    // Refused: a spec-mode run (it selects on the count already) and a negative spec.
    let mut bad = cfg.clone();
    bad.mg_spec = Some(x);
    assert!(matches!(
        rl::train(&inst, &bad, &mut NoProgress),
        Err(rl::RlError::Config(_))
    ));
    let mut bad = cfg.clone();
    bad.hyper.select_spec = Some(-1.0);
    assert!(matches!(
        rl::train(&inst, &bad, &mut NoProgress),
        Err(rl::RlError::Config(_))
    ));
    Ok(())
}

#[test]
fn select_within_slack_trades_mg_for_fewer_spec_actuators() {
    use sapo::rl::trainer::select_within_slack;
    // (count, MG): the best MG 0.020 has 4.6 actuators; 0.0203 (+1.5 %) has 4.4, 0.0205
    // (+2.5 %) has 4.2.
    let scores = [(4.6, 0.020), (4.4, 0.0203), (4.2, 0.0205), (4.4, 0.0202)];
    assert_eq!(select_within_slack(&scores, 0.020, 0.02), Some(3));
    assert_eq!(select_within_slack(&scores, 0.020, 0.03), Some(2));
    assert_eq!(select_within_slack(&scores, 0.020, 0.0), Some(0));
    assert_eq!(select_within_slack(&scores, 0.010, 0.02), None);
    assert_eq!(select_within_slack(&[], 0.020, 0.02), None);
}

#[test]
fn weight_average_is_the_mean_of_the_evaluated_weights_and_joins_the_selection() -> R {
    use sapo::rl::net::{Arch, NetKind, Weights};
    std::env::set_var("RAYON_NUM_THREADS", "1");
    // The blend is the tensor-wise weighted mean.
    let arch = Arch {
        kind: NetKind::Dueling,
        n: 6,
        m: 4,
        features: Features::Duals,
        hidden: 8,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let a = Weights::init(arch, &candle_nn::VarMap::new(), &mut rng)?;
    let b = Weights::init(arch, &candle_nn::VarMap::new(), &mut rng)?;
    let (fa, fb) = (a.flat_values()?, b.flat_values()?);
    let mean = a.blend(&b, 0.25)?.flat_values()?;
    assert_eq!(mean.len(), fa.len());
    for ((m, x), y) in mean.iter().zip(&fa).zip(&fb) {
        assert!((m - (0.75 * x + 0.25 * y)).abs() <= 1e-6 * (1.0 + x.abs() + y.abs()));
    }
    let other = Weights::init(
        Arch { hidden: 4, ..arch },
        &candle_nn::VarMap::new(),
        &mut rng,
    )?;
    assert!(a.blend(&other, 0.5).is_err());

    // A run that averages its evaluations from the middle on: the run itself is unchanged,
    // the sidecar records the average, and the kept weights are the better of the best
    // evaluation and the average on validation.
    let inst = instance()?;
    let mut cfg = tiny(Method::SapoRl, Features::Paper, 5);
    cfg.episodes = 40;
    cfg.eval_every = 5;
    let plain = rl::train(&inst, &cfg, &mut NoProgress)?;
    assert!(plain.meta.average.is_none());
    cfg.hyper.average_from = Some(0.5);
    let avg = rl::train(&inst, &cfg, &mut NoProgress)?;
    let mgs = |o: &rl::TrainOutcome| o.meta.history.iter().map(|p| p.val_mg).collect::<Vec<_>>();
    assert_eq!(mgs(&plain), mgs(&avg));
    let rec = avg.meta.average.as_ref().ok_or("no average recorded")?;
    assert_eq!((rec.from_episode, rec.evaluations), (20, 5));
    assert!(rec.val_mg.is_finite() && rec.val_mg > 0.0);
    assert_eq!(rec.val_count, None);
    let best_eval = mgs(&avg).into_iter().fold(f64::INFINITY, f64::min);
    assert_eq!(rec.kept, rec.val_mg < best_eval);
    assert_eq!(avg.meta.best_val_mg, rec.val_mg.min(best_eval));
    // The saved weights reproduce the validation figure they were kept for.
    let val = val_pairs(&inst, 5, 12)?;
    let refs: Vec<&Pair> = val.iter().collect();
    let rule = StopRule {
        max: cfg.actuators,
        spec: None,
    };
    let s = evaluate(&avg.agent(), &inst.surrogate, &refs, rule, 0)?;
    assert!((s.mg - avg.meta.best_val_mg).abs() <= 1e-12);

    // Refused: a fraction outside [0, 1).
    for f in [1.0, -0.1, f64::NAN] {
        let mut bad = cfg.clone();
        bad.hyper.average_from = Some(f);
        assert!(matches!(
            rl::train(&inst, &bad, &mut NoProgress),
            Err(rl::RlError::Config(_))
        ));
    }
    Ok(())
}
