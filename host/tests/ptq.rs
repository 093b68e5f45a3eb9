//! Host-side post-training quantisation ([`sapo::agent::ptq`]): the head fold preserves the network's
//! function and makes the head exact in int8; GPTQ rounding stays on the exporter's grid,
//! lowers the layers' output error against nearest rounding, and keeps more of the f32
//! agent's decisions; the layer-2 split preserves the function and puts layer 2 on a finer
//! grid.
#![allow(clippy::unwrap_used)]

mod common;

use sapo::agent::ptq::{equalise, round_net, round_net_split, split_layer2, SPLIT};
use sapo::agent::{calibration_rows, export_blob, quant_cost, FloatNet, Rounding};
use sapo_core::model::blob::parse_qnet;
use sapo_core::model::quantise::weight_scale;
use sapo_core::net::qnet::Features;

#[test]
fn the_head_fold_preserves_the_function_and_makes_the_head_plus_minus_one() {
    let inst = common::builtin_instance();
    let s = &inst.surrogate;
    let net = FloatNet::seeded(s.n, s.m, Features::PaperDelta, (32, 24), 4);
    let eq = equalise(&net);
    assert!(eq.w3.iter().all(|&w| w == 1.0 || w == -1.0), "{:?}", eq.w3);
    assert_ne!(eq.w2, net.w2, "the magnitudes moved into layer 2");
    let (f, g) = (net.net().unwrap(), eq.net().unwrap());
    let rows = calibration_rows(&net, s, &inst.training_pairings(), 20).unwrap();
    assert!(rows.len() >= 20 * net.in_dim());
    for row in rows.chunks(net.in_dim()).take(200) {
        let (a, b) = (
            f.forward(row, None, None).unwrap(),
            g.forward(row, None, None).unwrap(),
        );
        assert!((a - b).abs() <= 1e-5 * (1.0 + a.abs()), "{a} vs {b}");
    }
}

#[test]
fn gptq_codes_lie_on_the_grid_and_cut_the_output_error() {
    let inst = common::builtin_instance();
    let s = &inst.surrogate;
    let net = equalise(&FloatNet::seeded(s.n, s.m, Features::Paper, (32, 32), 5));
    let rows = calibration_rows(&net, s, &inst.training_pairings(), 60).unwrap();
    let (r, gains) = round_net(&net, &rows).unwrap();
    // Layer 1: every weight is a code of its row's scale (max |W[c]| / 127), and in range.
    let d = net.in_dim();
    for c in 0..32 {
        let o = &net.w1[c * d..(c + 1) * d];
        let sc = o.iter().fold(0f32, |a, v| a.max(v.abs())) / 127.0;
        for &w in &r.w1[c * d..(c + 1) * d] {
            let q = w / sc;
            assert!((q - q.round()).abs() < 1e-3 && q.abs() <= 127.001, "{q}");
        }
    }
    // GPTQ's objective: lower than nearest rounding's on both hidden layers.
    for (l, g) in gains.iter().take(2).enumerate() {
        assert!(
            g.gptq < 0.7 * g.nearest,
            "layer {}: gptq {} vs nearest {}",
            l + 1,
            g.gptq,
            g.nearest
        );
    }
}

/// Exports the seeded 64 x 64 network of the built-in model with `first` and `second`
/// rounding, and asserts that `second` keeps at least as many of the f32 agent's decisions on
/// the built-in test pairs (M = 10).
fn second_keeps_at_least_firsts_decisions(
    first: Rounding,
    second: Rounding,
) -> (sapo::agent::Exported, sapo::agent::Exported) {
    let inst = common::builtin_instance();
    let s = &inst.surrogate;
    let net = FloatNet::seeded(s.n, s.m, Features::Paper, (64, 64), 1);
    let train = inst.training_pairings();
    let (ea, eb) = (
        export_blob(&net, s, &train, 300, first).unwrap(),
        export_blob(&net, s, &train, 300, second).unwrap(),
    );
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    let a = quant_cost(&net, &ea.blob, s, &pairs, 10, 1).unwrap();
    let b = quant_cost(&net, &eb.blob, s, &pairs, 10, 1).unwrap();
    eprintln!(
        "built-in model, seeded net: argmax agreement {first:?} {}/{}, {second:?} {}/{}; same sets {} vs {}",
        a.argmax_agree, a.steps, b.argmax_agree, b.steps, a.same_sets, b.same_sets
    );
    assert!(
        b.argmax_agree >= a.argmax_agree,
        "{} < {}",
        b.argmax_agree,
        a.argmax_agree
    );
    (ea, eb)
}

#[test]
fn gptq_export_keeps_at_least_as_many_decisions_as_nearest() {
    let (near, gptq) = second_keeps_at_least_firsts_decisions(Rounding::Nearest, Rounding::Gptq);
    assert!(near.gains.is_none() && gptq.gains.is_some());
    parse_qnet(&gptq.blob).unwrap();
}

/// Mean squared difference of two networks' advantages over `rows`.
fn output_mse(a: &FloatNet, b: &FloatNet, rows: &[f32]) -> f64 {
    let (fa, fb) = (a.net().unwrap(), b.net().unwrap());
    let d = a.in_dim();
    let n = rows.len() / d;
    rows.chunks(d)
        .map(|x| (fa.forward(x, None, None).unwrap() - fb.forward(x, None, None).unwrap()) as f64)
        .map(|e| e * e)
        .sum::<f64>()
        / n as f64
}

#[test]
fn the_layer2_split_preserves_the_function_and_rounds_on_a_finer_grid() {
    let inst = common::builtin_instance();
    let s = &inst.surrogate;
    let eq = equalise(&FloatNet::seeded(
        s.n,
        s.m,
        Features::PaperDelta,
        (32, 24),
        6,
    ));
    let rows = calibration_rows(&eq, s, &inst.training_pairings(), 60).unwrap();
    let k = 8;
    let split = split_layer2(&eq, k);
    assert_eq!(split.hidden(), (32, 48));
    let exact = output_mse(&eq, &split, &rows);
    assert!(exact < 1e-12, "the split changed the function: {exact}");
    let (split2, r, _) = round_net_split(&eq, &rows, k).unwrap();
    assert_eq!(split2, split);
    // Every part is int8 on its own row's scale; the parts of a channel are within `k` codes.
    for c in 0..24 {
        let rows_of = |j: usize| (j * 24 + c) * 32..(j * 24 + c + 1) * 32;
        let (sa, sb) = (
            weight_scale(&split.w2[rows_of(0)]),
            weight_scale(&split.w2[rows_of(1)]),
        );
        for (wa, wb) in r.w2[rows_of(0)].iter().zip(&r.w2[rows_of(1)]) {
            let (qa, qb) = (wa / sa, wb / sb);
            for q in [qa, qb] {
                assert!((q - q.round()).abs() < 1e-3 && q.abs() <= 127.001, "{q}");
            }
            assert!((qa - qb).abs() <= k as f32 + 1e-3, "{qa} vs {qb}");
        }
    }
    // Finer layer 2: the rounded network is closer to the original than GPTQ's unsplit one.
    let (plain, _) = round_net(&eq, &rows).unwrap();
    let (e_plain, e_split) = (output_mse(&eq, &plain, &rows), output_mse(&eq, &r, &rows));
    eprintln!("output mse: gptq {e_plain:.3e}, gptq + split {e_split:.3e}");
    assert!(e_split < 0.5 * e_plain, "{e_split} vs {e_plain}");
}

#[test]
fn the_split_export_doubles_layer_2_and_keeps_at_least_gptqs_decisions() {
    let (gptq, split) = second_keeps_at_least_firsts_decisions(Rounding::Gptq, Rounding::GptqSplit);
    assert_eq!((gptq.layer2_split, split.layer2_split), (1, SPLIT));
    assert_eq!(parse_qnet(&gptq.blob).unwrap().hidden(), (64, 64));
    assert_eq!(parse_qnet(&split.blob).unwrap().hidden(), (64, 128));
    // Too wide to split: the exporter falls back to one channel per channel.
    let inst = common::builtin_instance();
    let s = &inst.surrogate;
    let wide = FloatNet::seeded(s.n, s.m, Features::Paper, (16, 100), 2);
    let w = export_blob(&wide, s, &inst.training_pairings(), 50, Rounding::GptqSplit).unwrap();
    assert_eq!(w.layer2_split, 1);
    assert_eq!(parse_qnet(&w.blob).unwrap().hidden(), (16, 100));
}
