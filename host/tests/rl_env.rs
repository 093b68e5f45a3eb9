//! The SAPO-RL environment and networks on the built-in model: eq. 9 rewards against cold LP
//! solves, replay snapshots against the live state, the dueling head's algebra, and the
//! controller budgets.

use candle_core::Tensor;
use sapo::builtin::{self, BuiltinConfig};
use sapo::rl::env::{PlacementEnv, StopRule};
use sapo::rl::net::{masked_argmax, Arch, Features, NetKind, StateBatch, Weights};
use sapo::rl::replay::Transition;
use sapo::Instance;
use sapo_core::lp::LpSolver;

type R = Result<(), Box<dyn std::error::Error>>;

fn instance() -> Result<Instance, Box<dyn std::error::Error>> {
    Ok(builtin::instance(&BuiltinConfig::default())?)
}

fn norm2(v: &[f64]) -> f64 {
    v.iter().map(|x| x * x).sum::<f64>().sqrt()
}

#[test]
fn rewards_follow_eq_9_with_cold_solves() -> R {
    let inst = instance()?;
    let pairs = inst.training_pairings();
    let stop = StopRule { max: 4, spec: None };
    let mut env = PlacementEnv::new(&inst.surrogate, &pairs[..5], stop, Features::Paper)?;
    let plant = inst.surrogate.plant()?;
    let actions = [7usize, 2, 15, 11];
    for pair in 0..5 {
        assert!(!env.reset(pair)?);
        let psi = &pairs[pair].psi;
        let mut set: Vec<u8> = Vec::new();
        let mut lp = LpSolver::<f64>::new();
        for (t, &a) in actions.iter().enumerate() {
            lp.solve(&plant, psi, &set)?;
            let (before, norm) = (lp.mg(), norm2(lp.delta()));
            set.push(a as u8);
            lp.solve(&plant, psi, &set)?;
            let want = (before - lp.mg()) / norm;
            let got = env.step(a)?;
            assert!(
                (got.reward - want).abs() <= 1e-9 * want.abs().max(1e-3),
                "pair {pair} step {t}: reward {} vs cold {want}",
                got.reward
            );
            assert!((got.mg - lp.mg()).abs() <= 1e-9 * lp.mg());
            assert_eq!(got.done, t + 1 == actions.len());
            // Rewards are relative reductions: positive for a useful actuator, and the first
            // one is the drop over ||psi||_2.
            assert!(got.reward >= -1e-12);
        }
    }
    Ok(())
}

#[test]
fn spec_mode_ends_at_the_spec() -> R {
    let inst = instance()?;
    let pairs = inst.training_pairings();
    let mut env = PlacementEnv::new(
        &inst.surrogate,
        &pairs[..1],
        StopRule {
            max: 18,
            spec: None,
        },
        Features::Paper,
    )?;
    env.reset(0)?;
    let mut mgs = vec![env.mg()];
    for a in [3usize, 9, 14, 0, 6] {
        mgs.push(env.step(a)?.mg);
    }
    // A spec between the 2nd and 3rd values ends the episode exactly after 2 picks.
    let spec = 0.5 * (mgs[2] + mgs[3]).max(mgs[2]);
    let spec = if mgs[3] < mgs[2] {
        0.5 * (mgs[2] + mgs[3])
    } else {
        spec
    };
    let mut env = PlacementEnv::new(
        &inst.surrogate,
        &pairs[..1],
        StopRule {
            max: 18,
            spec: Some(spec),
        },
        Features::Paper,
    )?;
    env.reset(0)?;
    let mut steps = 0;
    for a in [3usize, 9, 14, 0, 6] {
        steps += 1;
        if env.step(a)?.done {
            break;
        }
    }
    let want = mgs.iter().skip(1).position(|&m| m <= spec).map(|p| p + 1);
    assert_eq!(Some(steps), want);
    Ok(())
}

fn close(a: &[f32], b: &[f32], tol: f32) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

#[test]
fn snapshots_rebuild_the_live_state() -> R {
    let inst = instance()?;
    let pairs = inst.training_pairings();
    for features in [Features::Paper, Features::Delta] {
        let stop = StopRule { max: 6, spec: None };
        let mut env = PlacementEnv::new(&inst.surrogate, &pairs[..3], stop, features)?;
        let m = env.m();
        env.reset(2)?;
        let mut prev = env.snapshot();
        for a in [12usize, 1, 8, 17, 4] {
            env.step(a)?;
            let snap = env.snapshot();
            let mut live = StateBatch::new(m);
            env.write_state(&mut live)?;
            let mut rebuilt = StateBatch::new(m);
            env.write_snapshot(2, &snap, None, &mut rebuilt)?;
            // Pick order vs index order in Gram-Schmidt: equal up to rounding.
            assert!(
                close(&live.u, &rebuilt.u, 1e-5),
                "{features:?}: candidate columns differ"
            );
            assert!(
                close(&live.ctx, &rebuilt.ctx, 1e-5),
                "{features:?}: context differs"
            );
            assert_eq!(live.mask, rebuilt.mask);
            assert_eq!(live.mask.iter().filter(|&&k| k == 0.0).count(), snap.len());
            // A transition writes its state and its next state in one go.
            let t = Transition {
                pair: 2,
                state: prev,
                action: a as u8,
                reward: 0.0,
                steps: 1,
                next: snap,
                done: false,
                demo: false,
                expert: 0,
            };
            let (mut s, mut s2) = (StateBatch::new(m), StateBatch::new(m));
            env.write_transition(&t, &mut s, &mut s2)?;
            assert!(close(&s2.u, &live.u, 1e-5) && close(&s2.ctx, &live.ctx, 1e-5));
            let mut before = StateBatch::new(m);
            env.write_snapshot(2, &prev, None, &mut before)?;
            assert!(close(&s.u, &before.u, 1e-5) && close(&s.ctx, &before.ctx, 1e-5));
            prev = snap;
        }
        // Chosen candidates have zero columns; unchosen ones are unit vectors.
        let mut live = StateBatch::new(m);
        env.write_state(&mut live)?;
        let n = env.n();
        for e in 0..m {
            let c = &live.u[e * n..(e + 1) * n];
            let norm: f32 = c.iter().map(|x| x * x).sum::<f32>().sqrt();
            if live.mask[e] == 0.0 {
                assert_eq!(norm, 0.0);
            } else {
                assert!((norm - 1.0).abs() < 1e-5, "column {e} has norm {norm}");
            }
        }
        assert_eq!(live.ctx.len(), features.context_blocks() * n);
    }
    Ok(())
}

fn arch(kind: NetKind, features: Features, hidden: usize) -> Arch {
    Arch {
        kind,
        n: 354,
        m: 18,
        features,
        hidden,
    }
}

#[test]
fn controller_budgets() {
    let a = arch(NetKind::Dueling, Features::Paper, 64);
    assert_eq!(a.in_dim(), 708);
    assert_eq!(
        a.int8_weight_bytes(),
        708 * 64 + 64 * 64 + 64 + 64 * 64 + 64
    );
    assert_eq!(a.int8_weight_bytes(), 53_632);
    assert_eq!(
        a.macs_per_step(),
        18 * (708 * 64 + 64 * 64 + 64) + 64 * 64 + 64
    );
    assert!(a.check().is_ok());
    let d = arch(NetKind::Dueling, Features::Delta, 64);
    assert_eq!(d.int8_weight_bytes(), 76_288);
    assert_eq!(d.macs_per_step(), 1_302_464);
    assert!(d.check().is_ok());
    // 128 wide still fits with the paper's rows; 160 does not (MACs), nor 256 (both).
    assert!(arch(NetKind::Dueling, Features::Paper, 128).check().is_ok());
    assert!(arch(NetKind::Dueling, Features::Paper, 160)
        .check()
        .is_err());
    assert!(arch(NetKind::Dueling, Features::Delta, 256)
        .check()
        .is_err());
    let r = arch(NetKind::RewardEstimator, Features::Paper, 64);
    assert_eq!(r.int8_weight_bytes(), 708 * 64 + 64 * 64 + 64);
}

#[test]
fn dueling_head_is_value_plus_centred_advantage() -> R {
    use rand::SeedableRng;
    let inst = instance()?;
    let pairs = inst.training_pairings();
    let mut env = PlacementEnv::new(
        &inst.surrogate,
        &pairs[..1],
        StopRule { max: 5, spec: None },
        Features::Paper,
    )?;
    env.reset(0)?;
    env.step(4)?;
    env.step(10)?;
    let mut batch = StateBatch::new(env.m());
    env.write_state(&mut batch)?;
    let a = Arch {
        kind: NetKind::Dueling,
        n: env.n(),
        m: env.m(),
        features: Features::Paper,
        hidden: 16,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let w = Weights::init(a, &candle_nn::VarMap::new(), &mut rng)?;
    let q = w.scores(&batch)?.remove(0);
    let named: Vec<(String, Tensor)> = w.named()?;
    let shifted = |name: &str, c: f64| -> Result<Vec<f32>, Box<dyn std::error::Error>> {
        let get = |k: &str| -> Option<Tensor> {
            named.iter().find(|(n, _)| n == k).map(|(_, t)| {
                if k == name {
                    (t + c).ok()
                } else {
                    Some(t.clone())
                }
            })?
        };
        Ok(Weights::from_named(a, &get)?.scores(&batch)?.remove(0))
    };
    // val2.bias shifts V, hence every Q, by the same amount.
    let qv = shifted("val2.bias", 1.0)?;
    for e in 0..a.m {
        if batch.mask[e] > 0.0 {
            assert!((qv[e] - q[e] - 1.0).abs() < 1e-5);
        }
    }
    // adv.bias shifts every A and their mean: Q does not move (A - mean A).
    let qa = shifted("adv.bias", 0.7)?;
    for e in 0..a.m {
        if batch.mask[e] > 0.0 {
            assert!((qa[e] - q[e]).abs() < 1e-5);
        }
    }
    // The greedy choice never picks a chosen actuator, whatever its score.
    let mut fake = q.clone();
    fake[4] = 1e9;
    fake[10] = 1e9;
    let pick = masked_argmax(&fake, &batch.mask);
    assert!(pick.is_some_and(|p| p != 4 && p != 10));
    Ok(())
}

#[test]
fn training_gradients_match_finite_differences() -> R {
    use rand::SeedableRng;
    let inst = instance()?;
    let pairs = inst.training_pairings();
    for features in [Features::Paper, Features::Delta] {
        let mut env = PlacementEnv::new(
            &inst.surrogate,
            &pairs[..3],
            StopRule { max: 6, spec: None },
            features,
        )?;
        let m = env.m();
        let mut batch = StateBatch::new(m);
        for (p, acts) in [(0usize, vec![3usize]), (1, vec![]), (2, vec![5, 11, 0])] {
            env.reset(p)?;
            for a in acts {
                env.step(a)?;
            }
            env.write_state(&mut batch)?;
        }
        let a = Arch {
            kind: NetKind::Dueling,
            n: env.n(),
            m,
            features,
            hidden: 8,
        };
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let w = Weights::init(a, &candle_nn::VarMap::new(), &mut rng)?;
        // A fixed random linear functional of the Q-values (chosen rows excluded).
        let coef: Vec<f32> = (0..3 * m)
            .map(|i| ((i * 37 % 11) as f32 - 5.0) * batch.mask[i])
            .collect();
        let coef_t = Tensor::from_vec(coef.clone(), (3, m), &candle_core::Device::Cpu)?;
        let loss = (w.forward(&batch)? * &coef_t)?.sum_all()?;
        let grads = loss.backward()?;
        let w1 = w.tensor("enc1.weight").ok_or("no enc1.weight")?;
        let g = grads
            .get(w1)
            .ok_or("no gradient for enc1.weight")?
            .to_vec2::<f32>()?;
        let named = w.named()?;
        let n = env.n();
        // The candidate block (custom op) carries a real gradient.
        let u_block: f32 = g
            .iter()
            .map(|row| row[..n].iter().map(|x| x.abs()).sum::<f32>())
            .sum();
        assert!(
            u_block > 1e-2,
            "no gradient reaches the candidate block ({u_block})"
        );
        // Entries in the candidate block and in the context blocks.
        for &(r, c) in &[
            (0usize, 5usize),
            (3, 200),
            (7, n + 17),
            (2, n + 300),
            (5, a.in_dim() - 1),
        ] {
            let eps = 1e-2f64;
            let value = |sign: f64| -> Result<f64, Box<dyn std::error::Error>> {
                let get = |k: &str| -> Option<Tensor> {
                    let t = named
                        .iter()
                        .find(|(nm, _)| nm == k)
                        .map(|(_, t)| t.clone())?;
                    if k != "enc1.weight" {
                        return Some(t);
                    }
                    let mut v = t.to_vec2::<f32>().ok()?;
                    v[r][c] += (sign * eps) as f32;
                    Tensor::new(v, &candle_core::Device::Cpu).ok()
                };
                let q = Weights::from_named(a, &get)?.scores(&batch)?;
                Ok(q.iter()
                    .flatten()
                    .zip(&coef)
                    .map(|(&x, &k)| (x * k) as f64)
                    .sum())
            };
            let fd = (value(1.0)? - value(-1.0)?) / (2.0 * eps);
            let an = g[r][c] as f64;
            assert!(
                (fd - an).abs() <= 2e-3 * an.abs().max(1.0),
                "{features:?} enc1[{r}][{c}]: fd {fd} vs backprop {an}"
            );
        }
    }
    Ok(())
}
