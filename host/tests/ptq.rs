//! Host-side post-training quantisation ([`sapo::ptq`]): the head fold preserves the network's
//! function and makes the head exact in int8; GPTQ rounding stays on the exporter's grid,
//! lowers the layers' output error against nearest rounding, and keeps more of the f32
//! agent's decisions.
#![allow(clippy::unwrap_used)]

use sapo::ptq::{equalise, round_net};
use sapo::quant::{calibration_rows, export_blob, quant_cost, FloatNet, Rounding};
use sapo_core::blob::parse_qnet;
use sapo_core::qnet::Features;

fn instance() -> sapo::Instance {
    sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap()
}

#[test]
fn the_head_fold_preserves_the_function_and_makes_the_head_plus_minus_one() {
    let inst = instance();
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
    let inst = instance();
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

#[test]
fn gptq_export_keeps_at_least_as_many_decisions_as_nearest() {
    let inst = instance();
    let s = &inst.surrogate;
    let net = FloatNet::seeded(s.n, s.m, Features::Paper, (64, 64), 1);
    let train = inst.training_pairings();
    let near = export_blob(&net, s, &train, 300, Rounding::Nearest).unwrap();
    let gptq = export_blob(&net, s, &train, 300, Rounding::Gptq).unwrap();
    assert!(near.gains.is_none() && gptq.gains.is_some());
    parse_qnet(&gptq.blob).unwrap();
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    let a = quant_cost(&net, &near.blob, s, &pairs, 10, 1).unwrap();
    let b = quant_cost(&net, &gptq.blob, s, &pairs, 10, 1).unwrap();
    eprintln!(
        "built-in model, seeded net: argmax agreement nearest {}/{}, gptq {}/{}; same sets {} vs {}",
        a.argmax_agree, a.steps, b.argmax_agree, b.steps, a.same_sets, b.same_sets
    );
    assert!(
        b.argmax_agree >= a.argmax_agree,
        "{} < {}",
        b.argmax_agree,
        a.argmax_agree
    );
}
