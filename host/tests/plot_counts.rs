//! `sapo::plot::counts` on synthetic actuator counts: PNG and SVG are written with the
//! requested size and the methods, specs and the mean in the legend; eval JSON and CSV inputs
//! give the same samples.
#![allow(clippy::unwrap_used)]

use sapo::plot::counts::{parse_table, plot_counts, samples_from_eval, CountSample, CountsFigure};
use sapo::plot::{EvalFile, PlotError};
use std::path::PathBuf;

fn out(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("plot")
        .join(name)
}

fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

const SPECS: [f64; 6] = [0.025, 0.03, 0.035, 0.04, 0.045, 0.05];

/// 30 pairs per method and spec; counts fall with the spec, exact <= SAPO-RL <= greedy.
fn samples() -> Vec<CountSample> {
    let mut s = Vec::new();
    for (mi, method) in ["SAPO-RL", "greedy", "exact"].iter().enumerate() {
        for (si, &spec) in SPECS.iter().enumerate() {
            for p in 0..30usize {
                let base = 7 - si as i64 + [0, 1, -1][mi];
                // A deterministic spread of -1..=2 around the base, with one outlier per box.
                let spread = [0, 1, -1, 0, 2, 0, 1][p % 7] + if p == 29 { 6 } else { 0 };
                s.push(CountSample {
                    method: method.to_string(),
                    spec,
                    pair: format!("P{p}"),
                    count: (base + spread).max(1) as usize,
                    reached: true,
                });
            }
        }
    }
    s
}

#[test]
fn writes_png_and_svg_with_legend() {
    let fig = CountsFigure::new(samples());
    assert_eq!(fig.specs(), SPECS.to_vec());
    let w = plot_counts(&fig, &out("counts")).unwrap();
    let png = std::fs::read(&w.png).unwrap();
    assert_eq!(png_size(&png), (1200, 550));
    assert!(
        png.len() > 15_000,
        "PNG suspiciously small: {} bytes",
        png.len()
    );
    let svg = std::fs::read_to_string(&w.svg).unwrap();
    assert!(svg.contains("<svg"));
    for label in [
        "SAPO-RL",
        "greedy",
        "exact",
        "mean",
        "outlier",
        "0.025",
        "0.05",
        "MG specification (in)",
        "30 pairs per box",
    ] {
        assert!(svg.contains(label), "SVG lacks `{label}`");
    }
    // No sample missed its spec: no footnote.
    assert!(!svg.contains("did not reach"));
    // The box statistics behind the drawing: SAPO-RL at 0.025 has base 7.
    let b = fig.stats("SAPO-RL", 0.025).unwrap();
    assert_eq!(b.median, 7.0);
    assert_eq!(
        (b.q1, b.q3, b.whisker_lo, b.whisker_hi),
        (7.0, 8.0, 6.0, 9.0)
    );
    assert_eq!(b.outliers, vec![14.0]);
}

#[test]
fn eval_json_counts_actuators_and_flags_missed_specs() {
    let json = r#"{"pairs":[
        {"name":"A->B","mg":0.024,"actuators":[1,5,9],"forces":[1.0,2.0,3.0]},
        {"name":"C->D","mg":0.031,"actuators":[0,1,2,3,4,5,6,7,8,9,10,11,12,13,14,15,16,17],"forces":[]}
    ]}"#;
    let eval = EvalFile::parse(json).unwrap();
    let s = samples_from_eval("greedy", 0.025, &eval);
    assert_eq!(s.iter().map(|s| s.count).collect::<Vec<_>>(), vec![3, 18]);
    assert_eq!(
        s.iter().map(|s| s.reached).collect::<Vec<_>>(),
        vec![true, false]
    );
    let fig = CountsFigure::new(s);
    let w = plot_counts(&fig, &out("counts-missed")).unwrap();
    let svg = std::fs::read_to_string(&w.svg).unwrap();
    assert!(svg.contains("1 sample(s) did not reach their spec"));

    let table =
        "method,spec,pair,count,reached\ngreedy,0.025,A->B,3,true\ngreedy,0.025,C->D,18,false\n";
    assert_eq!(parse_table(table.as_bytes()).unwrap(), fig.samples);
}

#[test]
fn refuses_empty_input() {
    let fig = CountsFigure::new(vec![]);
    assert!(matches!(
        plot_counts(&fig, &out("counts-empty")),
        Err(PlotError::Input(_))
    ));
}
