//! `sapo::plot::curves` on synthetic training logs: both files are written, the PNG has the
//! requested size and the SVG carries the legend labels; bad logs and options are refused.
#![allow(clippy::unwrap_used)]

use sapo::plot::curves::{plot_curves, CurvesFigure, Reference, Run, XAxis};
use sapo::plot::PlotError;
use sapo::Split;
use std::path::PathBuf;

fn out(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_TARGET_TMPDIR"))
        .join("plot")
        .join(name)
}

/// Width and height from the PNG signature and IHDR chunk.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "not a PNG");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

/// A decaying learning curve with a deterministic wobble, every 10th row with test values.
fn log_csv(start: f64, end: f64, episodes: usize, secs_per_episode: f64) -> String {
    let mut s = String::from("episode,train_mg,train_rmsg,test_mg,test_rmsg,wall_s\n");
    for e in 0..episodes {
        let t = e as f64 / episodes as f64;
        let mg = end + (start - end) * (-5.0 * t).exp() * (1.0 + 0.1 * (e as f64 * 1.7).sin());
        let test = if e % 10 == 0 {
            format!("{},{}", mg * 1.1, mg * 0.5)
        } else {
            ",".to_string()
        };
        s.push_str(&format!(
            "{e},{mg},{},{test},{}\n",
            mg * 0.45,
            e as f64 * secs_per_episode
        ));
    }
    s
}

fn runs() -> Vec<Run> {
    vec![
        Run::parse_csv("SAPO-RL", log_csv(0.03, 0.0105, 400, 0.25).as_bytes()).unwrap(),
        Run::parse_csv("SAPO-ReEs", log_csv(0.035, 0.0125, 400, 0.2).as_bytes()).unwrap(),
    ]
}

fn refs() -> Vec<Reference> {
    vec![
        Reference {
            label: "greedy".into(),
            mg: 0.011191,
            rmsg: Some(0.0069),
        },
        Reference {
            label: "exact".into(),
            mg: 0.008404,
            rmsg: None,
        },
    ]
}

#[test]
fn writes_png_and_svg_with_legend() {
    for split in [Split::Train, Split::Test] {
        let fig = CurvesFigure::new(runs(), refs(), split);
        let prefix = out(&format!("curves-{split:?}"));
        let w = plot_curves(&fig, &prefix).unwrap();
        assert_eq!(w.png, prefix.with_extension("png"));
        let png = std::fs::read(&w.png).unwrap();
        assert_eq!(png_size(&png), (1200, 500));
        // A blank 1200 x 500 canvas compresses to a few kB; lines, text and fills do not.
        assert!(
            png.len() > 20_000,
            "PNG suspiciously small: {} bytes",
            png.len()
        );
        let svg = std::fs::read_to_string(&w.svg).unwrap();
        assert!(svg.contains("<svg"));
        for label in [
            "SAPO-RL",
            "SAPO-ReEs",
            "greedy (0.0112)",
            "exact (0.0084)",
            "mean MG (in)",
            "episode",
        ] {
            assert!(svg.contains(label), "{split:?}: SVG lacks `{label}`");
        }
        // The exact baseline has no RMSG: it appears once (MG panel), greedy twice.
        assert_eq!(svg.matches("exact (").count(), 1);
        assert_eq!(svg.matches("greedy (").count(), 2);
    }
}

#[test]
fn wall_axis_and_log_scale() {
    let mut fig = CurvesFigure::new(runs(), refs(), Split::Test);
    fig.x = XAxis::Wall;
    fig.log_y = true;
    fig.smooth = 5;
    let w = plot_curves(&fig, &out("curves-wall-log")).unwrap();
    let svg = std::fs::read_to_string(&w.svg).unwrap();
    // 400 episodes x 0.25 s = 100 s: the axis stays in seconds.
    assert!(svg.contains("training wall-clock time (s)"));
    assert!(svg.contains("moving mean of 5 points"));
    assert_eq!(png_size(&std::fs::read(&w.png).unwrap()), (1200, 500));
}

#[test]
fn refuses_what_it_cannot_draw() {
    let fig = CurvesFigure::new(vec![], refs(), Split::Test);
    assert!(matches!(
        plot_curves(&fig, &out("none")),
        Err(PlotError::Input(_))
    ));
    // A log axis cannot show a zero baseline.
    let mut fig = CurvesFigure::new(
        runs(),
        vec![Reference {
            label: "z".into(),
            mg: 0.0,
            rmsg: None,
        }],
        Split::Test,
    );
    fig.log_y = true;
    assert!(matches!(
        plot_curves(&fig, &out("zero")),
        Err(PlotError::Input(_))
    ));
    let mut fig = CurvesFigure::new(runs(), refs(), Split::Test);
    fig.width = 50;
    assert!(matches!(
        plot_curves(&fig, &out("tiny")),
        Err(PlotError::Input(_))
    ));
    let e = Run::read_csv("x", &out("missing.csv")).unwrap_err();
    assert!(e.is_input(), "{e}");
}
