//! The quantised forward pass (int8 weights, int16 activations) against its f32 references.
//! (The file keeps its historical name.)
//!
//! Tolerances (stated, and asserted):
//! - **per layer:** each hidden int16 output is within 1 LSB of the real-valued layer computed
//!   over the dequantised weights on the same (dequantised) input. The requantisation rounds
//!   twice (TFLite's reference), so the guaranteed bound is `< 1`, not 0.5; with the small
//!   multipliers of these layers the first rounding is negligible and the measured worst case
//!   is ~0.52 (f32 round-off of the reference at codes up to 32767 adds a little), which is
//!   asserted (`< 0.6`).
//! - **head:** the int32 accumulator equals the dequantised head to 0.5 + 1e-4 relative (no
//!   requantisation; only f32 round-off in the reference).
//! - **end to end:** against the f32 network (float weights), the quantised advantage has a
//!   relative RMS error below 1.5 % of the advantage spread (measured 0.3-0.8 %), the argmax
//!   agrees on >= 95 % of random 18-candidate steps (measured 97-100 %), and when it does
//!   not, the quantised pick is within 2 % of the spread of the f32 best (measured 0.8 %).
#![allow(clippy::unwrap_used)]

mod qnet_util;

use qnet_util::{fixture, Step};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use sapo_core::model::blob::parse_qnet;
use sapo_core::net::qnet::{masked_argmax, Features, QNetError, QScratch};
use sapo_core::M_MAX;

const N: usize = 354;
const M: usize = 18;

fn per_layer_within_one_lsb(features: Features) {
    let fx = fixture(N, M, 64, 64, features, 7);
    let q = parse_qnet(&fx.blob).unwrap();
    let mut s = QScratch::new();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let (h1, h2) = q.hidden();
    let [l1, l2, _] = q.layers();
    let (s1, zp1) = l1.output_quant();
    let (s2, zp2) = l2.output_quant();
    let mut worst = [0f32; 3];
    for _ in 0..20 {
        let st = Step::random(&mut rng, N, M, features);
        for e in 0..M {
            let row = st.row(e);
            let a = q.score_row(&row, &mut s).unwrap();
            // Layer 1 on the input as the int8 pass sees it.
            let mut xq = vec![0f32; row.len()];
            q.fake_quantise_input(&row, &mut xq).unwrap();
            let mut r1 = [0f32; 64];
            q.layer_reference_lsb(0, &xq, &mut r1);
            for c in 0..h1 {
                worst[0] = worst[0].max((s.h1(h1)[c] as f32 - r1[c]).abs());
            }
            // Layer 2 on the dequantised int8 h1.
            let d1: Vec<f32> = s
                .h1(h1)
                .iter()
                .map(|&v| s1 * (v as i32 - zp1) as f32)
                .collect();
            let mut r2 = [0f32; 64];
            q.layer_reference_lsb(1, &d1, &mut r2);
            for c in 0..h2 {
                worst[1] = worst[1].max((s.h2(h2)[c] as f32 - r2[c]).abs());
            }
            // Head on the dequantised int8 h2, in accumulator units.
            let d2: Vec<f32> = s
                .h2(h2)
                .iter()
                .map(|&v| s2 * (v as i32 - zp2) as f32)
                .collect();
            let mut r3 = [0f32; 1];
            q.layer_reference_lsb(2, &d2, &mut r3);
            let acc = s.head_acc() as f32;
            let tol = 0.5 + 1e-4 * acc.abs().max(r3[0].abs());
            assert!((acc - r3[0]).abs() <= tol, "head acc {acc} vs {}", r3[0]);
            worst[2] = worst[2].max((acc - r3[0]).abs());
            assert_eq!(a, q.out_scale() * acc);
        }
    }
    eprintln!(
        "{features:?}: worst |int8 - reference| in LSB: layer1 {:.3}, layer2 {:.3}, head acc {:.3}",
        worst[0], worst[1], worst[2]
    );
    assert!(worst[0] < 0.6, "layer 1 off by {} LSB", worst[0]);
    assert!(worst[1] < 0.6, "layer 2 off by {} LSB", worst[1]);
    // The rounding is exercised: a reference that happened to equal the int8 result exactly
    // everywhere would mean the test compares a thing with itself.
    assert!(worst[0] > 0.3 && worst[1] > 0.3);
}

#[test]
fn per_layer_error_is_below_one_lsb_paper() {
    per_layer_within_one_lsb(Features::Paper);
}

#[test]
fn per_layer_error_is_below_one_lsb_paper_delta() {
    per_layer_within_one_lsb(Features::PaperDelta);
}

fn end_to_end(features: Features, seed: u64) -> (f64, f64, f64) {
    let fx = fixture(N, M, 64, 64, features, seed);
    let q = parse_qnet(&fx.blob).unwrap();
    let net = fx.weights.net();
    let mut s = QScratch::new();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1000);
    let steps = 100;
    let (mut agree, mut worst_regret, mut se, mut cnt) = (0usize, 0f64, 0f64, 0usize);
    let mut spread_sum = 0f64;
    for _ in 0..steps {
        let st = Step::random(&mut rng, N, M, features);
        let mut out = [0f32; M_MAX];
        let pick = q
            .advantages(
                &st.shared,
                (1 << M) - 1,
                |e, buf| buf.copy_from_slice(&st.u[e]),
                &mut [0f32; N],
                &mut s,
                &mut out,
            )
            .unwrap();
        let f: Vec<f32> = (0..M)
            .map(|e| net.forward(&st.row(e), None, None).unwrap())
            .collect();
        let best = masked_argmax(&f, (1 << M) - 1).unwrap();
        let (fmin, fmax) = f
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
        let spread = (fmax - fmin) as f64;
        spread_sum += spread;
        for e in 0..M {
            se += ((out[e] - f[e]) as f64 / spread).powi(2);
            cnt += 1;
        }
        if pick == best {
            agree += 1;
        } else {
            worst_regret = worst_regret.max((f[best] - f[pick]) as f64 / spread);
        }
    }
    assert!(
        spread_sum / steps as f64 > 1e-3,
        "degenerate network: advantages do not vary"
    );
    (
        (se / cnt as f64).sqrt(),
        agree as f64 / steps as f64,
        worst_regret,
    )
}

#[test]
fn int8_tracks_the_f32_network() {
    for (features, seed) in [
        (Features::Paper, 1),
        (Features::Paper, 2),
        (Features::PaperDelta, 3),
    ] {
        let (rel_rms, agreement, regret) = end_to_end(features, seed);
        eprintln!(
            "{features:?} seed {seed}: relative RMS error {:.4}, argmax agreement {:.2}, worst regret {:.4} of spread",
            rel_rms, agreement, regret
        );
        assert!(rel_rms < 0.015, "relative RMS {rel_rms}");
        assert!(agreement >= 0.95, "argmax agreement {agreement}");
        assert!(regret <= 0.02, "worst regret {regret}");
    }
}

#[test]
fn split_step_equals_full_rows_bit_for_bit() {
    for features in [Features::Paper, Features::PaperDelta] {
        let fx = fixture(N, M, 64, 48, features, 11);
        let q = parse_qnet(&fx.blob).unwrap();
        let mut s = QScratch::new();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let st = Step::random(&mut rng, N, M, features);
        let mask = 0b10_1101_0110_1011_0111u32;
        let mut a = [0f32; M_MAX];
        let mut b = [0f32; M_MAX];
        let pa = q
            .advantages(
                &st.shared,
                mask,
                |e, buf| buf.copy_from_slice(&st.u[e]),
                &mut [0f32; N],
                &mut s,
                &mut a,
            )
            .unwrap();
        let pb = q.advantages_rows(&st.rows(), mask, &mut s, &mut b).unwrap();
        assert_eq!(pa, pb);
        for e in 0..M {
            assert_eq!(a[e].to_bits(), b[e].to_bits(), "candidate {e}");
            assert_eq!(a[e] == f32::NEG_INFINITY, mask & (1 << e) == 0);
        }
        assert!(mask & (1 << pa) != 0);
    }
}

#[test]
fn odd_sizes_exercise_the_kernel_tails() {
    // n % 4 = 3, odd hidden widths (single-channel tail of the two-channel kernel).
    let fx = fixture(7, 3, 5, 3, Features::Paper, 21);
    let q = parse_qnet(&fx.blob).unwrap();
    let net = fx.weights.net();
    let mut s = QScratch::new();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut worst = 0f32;
    for _ in 0..50 {
        let st = Step::random(&mut rng, 7, 3, Features::Paper);
        for e in 0..3 {
            let row = st.row(e);
            let a = q.score_row(&row, &mut s).unwrap();
            let r = q.forward_dequantised(&row, None, None).unwrap();
            let f = net.forward(&row, None, None).unwrap();
            worst = worst.max((a - f).abs());
            // Dequantised weights and float weights differ by at most half a weight LSB.
            assert!((r - f).abs() < 0.05 * (1.0 + f.abs()), "{r} vs {f}");
        }
    }
    assert!(worst < 0.1, "int8 vs f32 on a tiny net: {worst}");
}

#[test]
fn non_finite_and_malformed_inputs_are_errors() {
    let fx = fixture(N, M, 64, 64, Features::Paper, 3);
    let q = parse_qnet(&fx.blob).unwrap();
    let mut s = QScratch::new();
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let st = Step::random(&mut rng, N, M, Features::Paper);
    // Scoring before a step.
    assert_eq!(q.row_advantage(&st.u[0], &mut s), Err(QNetError::NoStep));
    let mut shared = st.shared.clone();
    shared[17] = f32::NAN;
    assert_eq!(
        q.begin_step(&shared, &mut s),
        Err(QNetError::NonFinite("shared blocks", 17))
    );
    // A failed begin_step leaves no half-prepared step behind.
    assert_eq!(q.row_advantage(&st.u[0], &mut s), Err(QNetError::NoStep));
    q.begin_step(&st.shared, &mut s).unwrap();
    let mut u = st.u[0].clone();
    u[N - 1] = f32::INFINITY;
    assert_eq!(
        q.row_advantage(&u, &mut s),
        Err(QNetError::NonFinite("u block", N - 1))
    );
    u[N - 1] = f32::NEG_INFINITY;
    assert!(matches!(
        q.row_advantage(&u, &mut s),
        Err(QNetError::NonFinite(_, _))
    ));
    assert_eq!(
        q.row_advantage(&u[..N - 1], &mut s),
        Err(QNetError::Length("u block", N, N - 1))
    );
    assert_eq!(
        q.begin_step(&st.shared[1..], &mut s),
        Err(QNetError::Length("shared blocks", N, N - 1))
    );
    let mut out = [0f32; M_MAX];
    assert_eq!(
        q.advantages_rows(&st.rows(), 0, &mut s, &mut out),
        Err(QNetError::NoCandidate)
    );
    // Bits at or above m select nothing.
    assert_eq!(
        q.advantages_rows(&st.rows(), 1 << M, &mut s, &mut out),
        Err(QNetError::NoCandidate)
    );
    let mut rows = st.rows();
    rows[5 * 2 * N + N + 3] = f32::NAN;
    assert!(matches!(
        q.advantages_rows(&rows, 1 << 5, &mut s, &mut out),
        Err(QNetError::NonFinite(_, _))
    ));
    // ... but the same corrupt row is never read when it is masked out.
    assert!(q.advantages_rows(&rows, 1 << 4, &mut s, &mut out).is_ok());
    assert!(q
        .forward_dequantised(&rows[5 * 2 * N..6 * 2 * N], None, None)
        .is_err());
    assert!(fx
        .weights
        .net()
        .forward(&rows[5 * 2 * N..6 * 2 * N], None, None)
        .is_err());
}

#[test]
fn saturating_inputs_do_not_overflow() {
    // Inputs far beyond the calibrated range clamp at +-32767 instead of wrapping.
    let fx = fixture(N, M, 64, 64, Features::Paper, 4);
    let q = parse_qnet(&fx.blob).unwrap();
    let mut s = QScratch::new();
    let big = vec![1e30f32; 2 * N];
    let neg = vec![-1e30f32; 2 * N];
    let a = q.score_row(&big, &mut s).unwrap();
    let b = q.score_row(&neg, &mut s).unwrap();
    assert!(a.is_finite() && b.is_finite());
    let mut clamp = vec![0f32; 2 * N];
    q.fake_quantise_input(&big, &mut clamp).unwrap();
    assert!((clamp[0] - 32767.0 * q.input_scale(0)).abs() < 1e-6 * clamp[0].abs());
    q.fake_quantise_input(&neg, &mut clamp).unwrap();
    assert!((clamp[0] + 32767.0 * q.input_scale(0)).abs() < 1e-6 * clamp[0].abs());
    // Every hidden code stays in the ReLU range [0, 32767] and the extremes are reached.
    let _ = q.score_row(&big, &mut s).unwrap();
    let (h1, _) = q.hidden();
    assert!(s.h1(h1).iter().all(|&v| v >= 0));
    assert!(s.h1(h1).contains(&32767) && s.h1(h1).contains(&0));
}

#[test]
fn pairs_of_rows_score_exactly_like_single_rows() {
    for features in [Features::Paper, Features::PaperDelta] {
        let fx = fixture(N, M, 64, 48, features, 13);
        let q = parse_qnet(&fx.blob).unwrap();
        let mut s = QScratch::new();
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let st = Step::random(&mut rng, N, M, features);
        q.begin_step(&st.shared, &mut s).unwrap();
        for e in (0..M - 1).step_by(2) {
            let (a, b) = q
                .row_advantage_pair(&st.u[e], &st.u[e + 1], &mut s)
                .unwrap();
            let b_acc = s.head_acc();
            let a1 = q.row_advantage(&st.u[e], &mut s).unwrap();
            let b1 = q.row_advantage(&st.u[e + 1], &mut s).unwrap();
            assert_eq!(
                (a.to_bits(), b.to_bits()),
                (a1.to_bits(), b1.to_bits()),
                "rows {e}, {}",
                e + 1
            );
            assert_eq!(b_acc, s.head_acc());
        }
        let mut bad = st.u[1].clone();
        bad[3] = f32::NAN;
        assert!(matches!(
            q.row_advantage_pair(&st.u[0], &bad, &mut s),
            Err(QNetError::NonFinite(_, 3))
        ));
        assert!(matches!(
            q.row_advantage_pair(&st.u[0], &bad[1..], &mut s),
            Err(QNetError::Length(_, _, _))
        ));
    }
}
