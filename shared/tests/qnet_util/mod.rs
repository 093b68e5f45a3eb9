//! Test helpers shared by the qnet and blob tests: a seeded f32 network of the controller's
//! architecture (random weights), realistic unit-norm feature rows, and the quantiser run into
//! owned buffers.
#![allow(dead_code, clippy::unwrap_used)]

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sapo_core::model::blob::{encode_qnet, QNetWire};
use sapo_core::model::quantise::{
    quantise, Calibrator, LayerStore, QuantSpec, QuantStore, StoreSizes,
};
use sapo_core::net::qnet::{F32Net, Features};

/// Owned f32 weights (PyTorch convention, `out x in` row-major).
pub struct Weights {
    pub in_dim: usize,
    pub w1: Vec<f32>,
    pub b1: Vec<f32>,
    pub w2: Vec<f32>,
    pub b2: Vec<f32>,
    pub w3: Vec<f32>,
    pub b3: f32,
}

impl Weights {
    /// Kaiming-uniform weights (`U(+-sqrt(6 / fan_in))`), biases `U(+-1/sqrt(fan_in))`.
    pub fn seeded(in_dim: usize, h1: usize, h2: usize, seed: u64) -> Weights {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut mat = |o: usize, i: usize| -> (Vec<f32>, Vec<f32>) {
            let bw = (6.0 / i as f32).sqrt();
            let bb = 1.0 / (i as f32).sqrt();
            let w = (0..o * i).map(|_| rng.gen_range(-bw..bw)).collect();
            let b = (0..o).map(|_| rng.gen_range(-bb..bb)).collect();
            (w, b)
        };
        let (w1, b1) = mat(h1, in_dim);
        let (w2, b2) = mat(h2, h1);
        let (w3, b3) = mat(1, h2);
        Weights {
            in_dim,
            w1,
            b1,
            w2,
            b2,
            w3,
            b3: b3[0],
        }
    }

    pub fn net(&self) -> F32Net<'_> {
        F32Net::new(
            self.in_dim,
            &self.w1,
            &self.b1,
            &self.w2,
            &self.b2,
            &self.w3,
            self.b3,
        )
        .unwrap()
    }
}

/// A unit vector of length n; `peaked` concentrates it like a projected actuator column.
pub fn unit(rng: &mut ChaCha8Rng, n: usize, peaked: bool) -> Vec<f32> {
    let c = rng.gen_range(0..n) as f32;
    let w = rng.gen_range(5.0..40.0f32);
    let mut v: Vec<f32> = (0..n)
        .map(|i| {
            let g: f32 = rng.gen_range(-1.0..1.0);
            if peaked {
                g * (-(i as f32 - c).powi(2) / (2.0 * w * w)).exp() + 0.05 * g
            } else {
                g + 0.5 * ((i as f32) * 0.05 + c).sin()
            }
        })
        .collect();
    let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    for x in &mut v {
        *x /= norm;
    }
    v
}

/// One step: m u-blocks and the shared blocks (psi, and delta if asked).
pub struct Step {
    pub u: Vec<Vec<f32>>,
    pub shared: Vec<f32>,
}

impl Step {
    pub fn random(rng: &mut ChaCha8Rng, n: usize, m: usize, features: Features) -> Step {
        let u = (0..m).map(|_| unit(rng, n, true)).collect();
        let mut shared = unit(rng, n, false);
        if features == Features::PaperDelta {
            shared.extend(unit(rng, n, false));
        }
        Step { u, shared }
    }

    /// Full row of candidate e.
    pub fn row(&self, e: usize) -> Vec<f32> {
        let mut r = self.u[e].clone();
        r.extend_from_slice(&self.shared);
        r
    }

    /// All m rows concatenated.
    pub fn rows(&self) -> Vec<f32> {
        (0..self.u.len()).flat_map(|e| self.row(e)).collect()
    }
}

/// Owned quantiser output buffers.
pub struct Store {
    pub bufs: Vec<[Vec<u8>; 5]>,
}

impl Store {
    pub fn new(in_dim: usize, h1: usize, h2: usize) -> Store {
        let s = StoreSizes::new(in_dim, h1, h2);
        let bufs = s
            .layers
            .iter()
            .map(|l| {
                let mult = if l.shifts > 0 { l.per_channel } else { 0 };
                [
                    vec![0; l.weights],
                    vec![0; l.per_channel],
                    vec![0; l.per_channel],
                    vec![0; mult],
                    vec![0; l.shifts],
                ]
            })
            .collect();
        Store { bufs }
    }

    pub fn as_store(&mut self) -> QuantStore<'_> {
        let mut it = self.bufs.iter_mut().map(|[w, s, b, m, sh]| LayerStore {
            weights: w,
            w_scale: s,
            bias: b,
            mult: m,
            shift: sh,
        });
        let a = it.next().unwrap();
        let b = it.next().unwrap();
        let c = it.next().unwrap();
        QuantStore { layers: [a, b, c] }
    }
}

/// A calibrated, quantised network: the blob bytes plus what made them.
pub struct Fixture {
    pub n: usize,
    pub m: usize,
    pub features: Features,
    pub weights: Weights,
    pub blob: Vec<u8>,
}

pub fn fixture(n: usize, m: usize, h1: usize, h2: usize, features: Features, seed: u64) -> Fixture {
    fixture_with_duals(n, m, h1, h2, features, 0.0, seed)
}

/// [`fixture`] with the weight `w` of the LP-duals term (features with `duals` only).
pub fn fixture_with_duals(
    n: usize,
    m: usize,
    h1: usize,
    h2: usize,
    features: Features,
    w: f32,
    seed: u64,
) -> Fixture {
    let in_dim = features.blocks() * n;
    let weights = Weights::seeded(in_dim, h1, h2, seed);
    let net = weights.net().with_duals_weight(w).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xCA11);
    let mut cal = Calibrator::new(n, features);
    // 200 calibration rows from 25 random steps of 8 candidates.
    for _ in 0..25 {
        let st = Step::random(&mut rng, n, 8, features);
        for e in 0..8 {
            cal.observe(&net, &st.row(e)).unwrap();
        }
    }
    let lo = vec![-1000.0f32; m];
    let hi = vec![1000.0f32; m];
    let spec = QuantSpec {
        n,
        m,
        features,
        lo: &lo,
        hi: &hi,
    };
    let mut store = Store::new(in_dim, h1, h2);
    let wire: QNetWire<'_> = quantise(&net, &cal, &spec, store.as_store()).unwrap();
    let mut blob = vec![0u8; in_dim * h1 + h1 * h2 + 4096];
    let len = encode_qnet(&wire, &mut blob).unwrap();
    blob.truncate(len);
    Fixture {
        n,
        m,
        features,
        weights,
        blob,
    }
}
