//! The controller's policy folds layer 1's candidate block through `U` and the state's
//! Gram-Schmidt history ([`sapo_core::net::qpolicy`]). Checked here against the direct
//! computation: the candidate block of every row multiplied by the int8 weights in f64, then
//! the same integer tail ([`QNet::advantage_from_u_acc`]); the scores agree to the rounding of
//! the accumulators, the argmax at every step, including a column that the chosen ones span.
#![allow(clippy::unwrap_used)]

mod qnet_util;

use qnet_util::fixture;
use sapo_core::model::blob::parse_qnet;
use sapo_core::net::qnet::{masked_argmax, Features, QNet, QScratch};
use sapo_core::net::qpolicy::{QNetBuffers, QNetPolicy};
use sapo_core::plan::episode::{EpisodeWorkspace, StepContext};
use sapo_core::plan::policy::{Policy, PolicyError};
use sapo_core::plant::Plant;
use sapo_core::M_MAX;

const N: usize = 60;
const M: usize = 10;

/// Smooth, strongly overlapping columns (like neighbouring actuators); column 9 repeats
/// column 3, so once 3 is chosen its projection is zero.
fn plant_data() -> Vec<f64> {
    let mut u = vec![0f64; N * M];
    for j in 0..M {
        let jj = if j == 9 { 3 } else { j };
        for i in 0..N {
            let d = i as f64 - 6.0 * jj as f64 - 3.0;
            u[j * N + i] = 2e-3 * (-d * d / 60.0).exp() + 1e-4 * ((i * (jj + 1)) as f64).sin();
        }
    }
    u
}

/// The reference score of candidate `e`: its f64 candidate block times the int8 weights.
fn reference(
    q: &QNet<'_>,
    plant: &Plant<f64>,
    ws: &EpisodeWorkspace<f64>,
    e: usize,
    s: &mut QScratch,
) -> f32 {
    let n = q.n();
    let mut blk = vec![0f64; n];
    ws.state().candidate_block(plant, e, &mut blk).unwrap();
    let l1 = q.layers()[0];
    let (h, d) = (l1.out_dim(), l1.in_dim());
    let inv = 1.0 / q.input_scale(0) as f64;
    let acc: Vec<i32> = (0..h)
        .map(|c| {
            let row = &l1.weights()[c * d..c * d + n];
            let v: f64 = row
                .iter()
                .zip(&blk)
                .map(|(&w, &x)| w as f64 * x)
                .sum::<f64>()
                * inv;
            v.round() as i32
        })
        .collect();
    q.advantage_from_u_acc(&acc, s).unwrap()
}

#[test]
fn folded_scores_equal_the_direct_candidate_blocks() {
    let u = plant_data();
    let (lo, hi) = (vec![-1000.0; M], vec![1000.0; M]);
    let plant = Plant::new(N, M, &u, &lo, &hi).unwrap();
    let psi: Vec<f64> = (0..N)
        .map(|i| 0.05 * ((i as f64) * 0.21).sin() - 0.02)
        .collect();
    for features in [Features::Paper, Features::PaperDelta] {
        let fx = fixture(N, M, 32, 24, features, 17);
        let q = parse_qnet(&fx.blob).unwrap();
        let mut bufs = Box::new(QNetBuffers::<f64>::new());
        let mut policy = QNetPolicy::new(q, &plant, &mut bufs).unwrap();
        let mut ws = Box::new(EpisodeWorkspace::<f64>::new());
        ws.reset(&plant, &psi, true).unwrap();
        let mut s = QScratch::new();
        for (step, &pick) in [3u8, 0, 7, 5, 1, 8].iter().enumerate() {
            let ctx = StepContext {
                plant: &plant,
                psi: &psi,
                state: Some(ws.state()),
                lp: ws.lp(),
                chosen: ws.chosen(),
                step,
            };
            let mut got = [f64::NEG_INFINITY; M_MAX];
            policy.rank(&ctx, &mut got).unwrap();
            // The shared blocks of the step, as the policy gives them to the network.
            let mut shared = vec![0f32; (features.blocks() - 1) * N];
            let delta = (features == Features::PaperDelta).then(|| ws.lp().delta());
            ws.state().shared_blocks_f32(delta, &mut shared).unwrap();
            q.begin_step(&shared, &mut s).unwrap();
            let cand = !ws.chosen() & ((1u32 << M) - 1);
            let mut want = [f32::NEG_INFINITY; M_MAX];
            let mut gotf = [f32::NEG_INFINITY; M_MAX];
            let (mut lo_s, mut hi_s) = (f32::INFINITY, f32::NEG_INFINITY);
            for e in 0..M {
                if cand & (1 << e) != 0 {
                    want[e] = reference(&q, &plant, &ws, e, &mut s);
                    gotf[e] = got[e] as f32;
                    lo_s = lo_s.min(want[e]);
                    hi_s = hi_s.max(want[e]);
                }
            }
            let tol = 1e-3 * (hi_s - lo_s).max(q.out_scale());
            for e in 0..M {
                if cand & (1 << e) != 0 {
                    assert!(
                        (gotf[e] - want[e]).abs() <= tol,
                        "{features:?} step {step} candidate {e}: {} vs {}",
                        gotf[e],
                        want[e]
                    );
                }
            }
            assert_eq!(
                masked_argmax(&gotf, cand),
                masked_argmax(&want, cand),
                "{features:?} step {step}"
            );
            if step >= 1 {
                // Column 9 = column 3: spanned once 3 is chosen, so its block is zero.
                assert_eq!(ws.state().candidate_inv_norm(9), None);
            }
            ws.push(&plant, &psi, pick).unwrap();
        }
        assert_eq!(ws.state().basis_len(), 6);
    }
}

#[test]
fn unfolded_buffers_are_refused() {
    let fx = fixture(N, M, 16, 16, Features::Paper, 2);
    let q = parse_qnet(&fx.blob).unwrap();
    let mut bufs = Box::new(QNetBuffers::<f32>::new());
    assert_eq!(
        QNetPolicy::prepared(q, &mut bufs).err(),
        Some(PolicyError::Mismatch("layer-1 fold"))
    );
    // A plant of another size is refused when folding.
    let u = vec![1e-3f32; (N - 1) * M];
    let (lo, hi) = (vec![-1000.0f32; M], vec![1000.0f32; M]);
    let plant = Plant::new(N - 1, M, &u, &lo, &hi).unwrap();
    assert_eq!(
        QNetPolicy::new(q, &plant, &mut bufs).err(),
        Some(PolicyError::Mismatch("n"))
    );
}
