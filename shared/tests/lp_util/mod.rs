//! Random LP instances shaped like the real problem, shared by the core's own LP tests
//! (`shared/tests/lp.rs`) and the host's comparison with clarabel (`host/tests/lp_reference.rs`,
//! which includes this file by path).
#![allow(dead_code)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

pub struct Case {
    pub n: usize,
    pub m: usize,
    pub u: Vec<f64>,
    pub psi: Vec<f64>,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
}

/// Smooth, correlated columns (like an elastic ring's influence functions) with scales from
/// 5e-5 to 5e-3 per lbf, and a smooth psi of order 1.
pub fn random_case(seed: u64, n: usize, m: usize, asym: bool) -> Case {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut u = vec![0.0; n * m];
    for j in 0..m {
        let scale = 5e-5 * 100f64.powf(rng.gen::<f64>());
        let centre = rng.gen::<f64>() * n as f64;
        let width = 5.0 + rng.gen::<f64>() * n as f64 / 3.0;
        let phase = rng.gen::<f64>() * std::f64::consts::TAU;
        for i in 0..n {
            let t = (i as f64 - centre) / width;
            u[j * n + i] = scale * ((-t * t).exp() + 0.3 * (i as f64 * 0.05 + phase).sin());
        }
    }
    let mut psi = vec![0.0; n];
    for k in 1..6 {
        let a = rng.gen::<f64>() - 0.5;
        let ph = rng.gen::<f64>() * std::f64::consts::TAU;
        for (i, p) in psi.iter_mut().enumerate() {
            *p += a * (k as f64 * i as f64 * std::f64::consts::TAU / n as f64 + ph).cos();
        }
    }
    for p in psi.iter_mut() {
        *p += 0.01 * (rng.gen::<f64>() - 0.5);
    }
    let (lo, hi) = if asym {
        (
            (0..m).map(|_| -1000.0 * (0.2 + rng.gen::<f64>())).collect(),
            (0..m).map(|_| 1000.0 * (0.2 + rng.gen::<f64>())).collect(),
        )
    } else {
        (vec![-1000.0; m], vec![1000.0; m])
    };
    Case {
        n,
        m,
        u,
        psi,
        lo,
        hi,
    }
}

pub fn random_set(rng: &mut ChaCha8Rng, m: usize, k: usize) -> Vec<u8> {
    let mut all: Vec<u8> = (0..m as u8).collect();
    for i in 0..k {
        let j = rng.gen_range(i..m);
        all.swap(i, j);
    }
    all.truncate(k);
    all
}
