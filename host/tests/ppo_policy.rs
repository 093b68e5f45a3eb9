//! The PPO actor-critic: fast tanh accuracy and gradient, the Gaussian log-density and
//! entropy against closed forms, orthogonal initialisation.
#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor, Var};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sapo::ppo::policy::{fast_tanh, tanh_f32, ActorCritic, Architecture, HALF_LN_2PI};

#[test]
fn fast_tanh_matches_the_exact_function() {
    let (mut worst, mut worst_rel) = (0.0f64, 0.0f64);
    for i in -120_000..=120_000 {
        let x = i as f32 * 1e-4; // [-12, 12]
        let exact = f64::from(x).tanh();
        let err = (f64::from(tanh_f32(x)) - exact).abs();
        worst = worst.max(err);
        if x.abs() < 1.0 && x != 0.0 {
            worst_rel = worst_rel.max(err / exact.abs());
        }
    }
    eprintln!("max abs error {worst:e}, max relative error on (-1, 1) {worst_rel:e}");
    assert!(worst < 5e-7, "{worst}");
    assert!(worst_rel < 1e-6, "{worst_rel}");
    assert_eq!(tanh_f32(0.0), 0.0);
    assert_eq!(tanh_f32(-1e-5), -1e-5);
    assert!(tanh_f32(1.0e30) <= 1.0 && tanh_f32(-1.0e30) >= -1.0);
    assert_eq!(tanh_f32(0.7), -tanh_f32(-0.7));
}

#[test]
fn fast_tanh_gradient_is_one_minus_square() {
    let dev = Device::Cpu;
    let xs = [-3.0f32, -0.5, 0.0, 0.25, 2.0];
    let x = Var::from_tensor(&Tensor::new(&xs, &dev).unwrap()).unwrap();
    let y = fast_tanh(x.as_tensor()).unwrap();
    let grads = y.sum_all().unwrap().backward().unwrap();
    let g = grads.get(x.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
    for (xi, gi) in xs.iter().zip(g) {
        let want = 1.0 - f64::from(*xi).tanh().powi(2);
        assert!((f64::from(gi) - want).abs() < 1e-6, "{xi}: {gi} vs {want}");
    }
    // A non-contiguous input (a transpose) is handled.
    let m = Tensor::new(&[[0.1f32, 0.2], [0.3, 0.4]], &dev)
        .unwrap()
        .t()
        .unwrap();
    let t = fast_tanh(&m).unwrap().to_vec2::<f32>().unwrap();
    assert!((f64::from(t[0][1]) - 0.3f64.tanh()).abs() < 1e-7);
}

fn net(log_std: f64) -> ActorCritic {
    let arch = Architecture {
        n_obs: 5,
        n_act: 3,
        hidden: vec![8, 4],
    };
    ActorCritic::new(arch, log_std, &mut ChaCha8Rng::seed_from_u64(5)).unwrap()
}

#[test]
fn log_prob_and_entropy_match_the_closed_forms() {
    let dev = Device::Cpu;
    let ac = net(-1.5);
    let mean = Tensor::new(&[[0.1f32, -0.2, 0.3], [0.0, 0.5, -0.5]], &dev).unwrap();
    let act = Tensor::new(&[[0.2f32, -0.2, 0.0], [1.0, 0.4, -0.5]], &dev).unwrap();
    for scale in [1.0, 0.25] {
        let lp = ac
            .log_prob(&mean, &act, scale)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let sd = (-1.5f64).exp() * scale;
        let mu = mean.to_vec2::<f32>().unwrap();
        let a = act.to_vec2::<f32>().unwrap();
        for b in 0..2 {
            let want: f64 = (0..3)
                .map(|j| {
                    let z = (f64::from(a[b][j]) - f64::from(mu[b][j])) / sd;
                    -0.5 * z * z - sd.ln() - HALF_LN_2PI
                })
                .sum();
            assert!(
                (f64::from(lp[b]) - want).abs() < 1e-4 * want.abs().max(1.0),
                "{} vs {want}",
                lp[b]
            );
        }
        let h = f64::from(ac.entropy(scale).unwrap().to_scalar::<f32>().unwrap());
        let want = 3.0 * (sd.ln() + 0.5 + HALF_LN_2PI);
        assert!((h - want).abs() < 1e-5, "{h} vs {want}");
    }
}

#[test]
fn initialisation_is_orthogonal_and_seeded() {
    let ac = net(0.0);
    let t = ac.named_tensors();
    // actor.0.weight is 8 x 5 (out >= in): columns orthonormal times sqrt(2).
    let w = t["actor.0.weight"].to_vec2::<f32>().unwrap();
    for i in 0..5 {
        for k in 0..5 {
            let dot: f64 = (0..8)
                .map(|o| f64::from(w[o][i]) * f64::from(w[o][k]))
                .sum();
            let want = if i == k { 2.0 } else { 0.0 };
            assert!((dot - want).abs() < 1e-5, "({i},{k}) {dot}");
        }
    }
    // actor.2.weight is 3 x 4 (out < in): rows orthonormal times 0.01.
    let w = t["actor.2.weight"].to_vec2::<f32>().unwrap();
    for o in 0..3 {
        let norm: f64 = w[o].iter().map(|&v| f64::from(v).powi(2)).sum();
        assert!((norm - 1e-4).abs() < 1e-9, "{norm}");
    }
    assert_eq!(t["critic.2.weight"].dims(), &[1, 4]);
    assert_eq!(t["log_std"].dims(), &[1, 3]);
    assert!(t["actor.1.bias"]
        .to_vec1::<f32>()
        .unwrap()
        .iter()
        .all(|&b| b == 0.0));
    // Same seed, same weights; the mean action starts near zero (output gain 0.01).
    let again = net(0.0).named_tensors();
    assert_eq!(
        t["critic.0.weight"].to_vec2::<f32>().unwrap(),
        again["critic.0.weight"].to_vec2::<f32>().unwrap()
    );
    let obs = Tensor::new(&[[0.5f32, -0.5, 0.2, 0.1, 0.0]], &Device::Cpu).unwrap();
    let mean = ac.mean(&obs).unwrap().to_vec2::<f32>().unwrap();
    assert!(mean[0].iter().all(|m| m.abs() < 0.05), "{mean:?}");
    assert_eq!(ac.value(&obs).unwrap().dims(), &[1]);
}

/// The network's gradients (custom first-layer matmul, fast tanh) agree with the same
/// network written in plain candle ops.
#[test]
fn gradients_match_a_plain_candle_network() {
    let dev = Device::Cpu;
    let ac = net(-1.0);
    let t = ac.named_tensors();
    let obs = Tensor::new(
        &[[0.5f32, -0.5, 0.2, 0.1, 0.0], [0.3, 0.9, -0.7, 0.0, 0.4]],
        &dev,
    )
    .unwrap();
    let act = Tensor::new(&[[0.1f32, 0.0, -0.2], [0.3, -0.1, 0.05]], &dev).unwrap();

    // Ours: sum of values plus sum of log-densities.
    let loss = (ac.value(&obs).unwrap().sum_all().unwrap()
        + ac.log_prob(&ac.mean(&obs).unwrap(), &act, 1.0)
            .unwrap()
            .sum_all()
            .unwrap())
    .unwrap();
    let grads = loss.backward().unwrap();
    let vars = ac.vars(true);
    let names = [
        "actor.0.weight",
        "actor.0.bias",
        "actor.1.weight",
        "actor.1.bias",
        "actor.2.weight",
        "actor.2.bias",
        "critic.0.weight",
        "critic.0.bias",
        "critic.1.weight",
        "critic.1.bias",
        "critic.2.weight",
        "critic.2.bias",
        "log_std",
    ];
    assert_eq!(vars.len(), names.len());

    // Reference with fresh variables holding the same values.
    let refs: Vec<Var> = names
        .iter()
        .map(|n| Var::from_tensor(&t[*n]).unwrap())
        .collect();
    let lin = |x: &Tensor, w: &Var, b: &Var| {
        x.matmul(&w.as_tensor().t().unwrap())
            .unwrap()
            .broadcast_add(b.as_tensor())
            .unwrap()
    };
    let h = lin(&obs, &refs[0], &refs[1]).tanh().unwrap();
    let h = lin(&h, &refs[2], &refs[3]).tanh().unwrap();
    let mean = lin(&h, &refs[4], &refs[5]).tanh().unwrap();
    let h = lin(&obs, &refs[6], &refs[7]).tanh().unwrap();
    let h = lin(&h, &refs[8], &refs[9]).tanh().unwrap();
    let v = lin(&h, &refs[10], &refs[11]);
    let ls = refs[12].as_tensor();
    let z = (act - mean)
        .unwrap()
        .broadcast_mul(&ls.neg().unwrap().exp().unwrap())
        .unwrap();
    let lp = z
        .sqr()
        .unwrap()
        .affine(-0.5, -HALF_LN_2PI)
        .unwrap()
        .broadcast_sub(ls)
        .unwrap();
    let ref_loss = (v.sum_all().unwrap() + lp.sum_all().unwrap()).unwrap();
    let ref_grads = ref_loss.backward().unwrap();
    let l0 = f64::from(loss.to_scalar::<f32>().unwrap());
    let l1 = f64::from(ref_loss.to_scalar::<f32>().unwrap());
    assert!((l0 - l1).abs() < 1e-5 * l1.abs().max(1.0), "{l0} vs {l1}");
    for (k, name) in names.iter().enumerate() {
        let g = grads
            .get(vars[k].as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let r = ref_grads
            .get(refs[k].as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let scale = r.iter().fold(0.0f32, |a, v| a.max(v.abs())).max(1e-3);
        for (a, b) in g.iter().zip(&r) {
            assert!(
                (a - b).abs() <= 1e-5 * scale.max(1.0) + 1e-6,
                "{name}: {a} vs {b}"
            );
        }
    }
}
