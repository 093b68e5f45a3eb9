//! `sapo::plot::section`: the cross-section figure on a synthetic ring (radial-bump surrogate,
//! ovalised gap), on the built-in model's geometry, and on the real data set with HiGHS forces
//! from `reference/lp_cases.json` (skipped with a notice when the data set is absent, failing
//! when env `CI` is set).
#![allow(clippy::unwrap_used)]

use sapo::plot::section::{plot_section, SectionFigure, SectionGeometry, SectionMethod};
use sapo::plot::PlotError;
use sapo::{Metrics, Pair, Split, Surrogate};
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

const NODES: usize = 177;
const R: f64 = 108.0;

fn station_angles() -> Vec<f64> {
    (0..18).map(|j| 12.0 - 12.0 * j as f64).collect()
}

/// Column j: a radial Gaussian bump of 1e-3 in/lbf centred on station j, 20 deg wide.
fn bump_surrogate(g: &SectionGeometry) -> Surrogate {
    let m = g.stations.len();
    let mut u = Vec::new();
    for j in 0..m {
        let phi = g.stations[j][1].atan2(g.stations[j][0]);
        for p in &g.nominal {
            let th = p[1].atan2(p[0]);
            let d = (th - phi + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            let a = 1e-3 * (-(d / 20f64.to_radians()).powi(2)).exp();
            u.push(a * th.cos());
            u.push(a * th.sin());
        }
    }
    Surrogate {
        n: 2 * g.nominal.len(),
        m,
        u,
        lo: vec![-1000.0; m],
        hi: vec![1000.0; m],
    }
}

/// An ovalised radial gap, largest about 0.7 in.
fn oval_pair(g: &SectionGeometry) -> Pair {
    let psi = g
        .nominal
        .iter()
        .flat_map(|p| {
            let th = p[1].atan2(p[0]);
            let w = 0.5 * (2.0 * th).cos() + 0.2 * (3.0 * th).sin();
            [w * th.cos(), w * th.sin()]
        })
        .collect();
    Pair {
        name: "S01->S02".into(),
        split: Split::Test,
        psi,
    }
}

/// Forces that cancel the radial gap at each chosen station (clamped to the bounds).
fn plan(
    label: &str,
    g: &SectionGeometry,
    s: &Surrogate,
    pair: &Pair,
    actuators: Vec<usize>,
) -> SectionMethod {
    let forces: Vec<f64> = actuators
        .iter()
        .map(|&j| {
            let i = g.station_node(j).unwrap();
            let r = g.radial(j);
            let w = pair.psi[2 * i] * r[0] + pair.psi[2 * i + 1] * r[1];
            (-w / 1e-3).clamp(-1000.0, 1000.0)
        })
        .collect();
    let mut m = SectionMethod {
        label: label.into(),
        actuators,
        forces,
        reported_mg: None,
    };
    let fig = SectionFigure::new(g.clone(), s.clone(), pair.clone(), vec![m.clone()]);
    m.reported_mg = Some(Metrics::of(&fig.after(&m)).mg);
    m
}

fn synthetic() -> SectionFigure {
    let g = SectionGeometry::circle(NODES, R, 12.0, &station_angles());
    let s = bump_surrogate(&g);
    let pair = oval_pair(&g);
    let a = plan(
        "SAPO-RL",
        &g,
        &s,
        &pair,
        vec![0, 2, 4, 6, 8, 9, 11, 13, 15, 17],
    );
    let b = plan("greedy", &g, &s, &pair, vec![1, 3, 5, 8, 12, 16]);
    SectionFigure::new(g, s, pair, vec![a, b])
}

#[test]
fn writes_png_and_svg_with_legend() {
    let fig = synthetic();
    fig.validate().unwrap();
    // The stations sit on the lower arc only, so the plan lowers the RMS gap, not the MG (the
    // crown at 90 deg, -0.7 in, is out of reach).
    let before = Metrics::of(&fig.pair.psi).rmsg;
    let after = Metrics::of(&fig.after(&fig.methods[0])).rmsg;
    assert!(
        after < 0.8 * before,
        "the synthetic plan should reduce the gap: {before} -> {after}"
    );
    // 0.2 R / 0.7 in ~ 31: the round factor below is 20.
    assert_eq!(fig.factor(), 20.0);
    let w = plot_section(&fig, &out("section")).unwrap();
    let png = std::fs::read(&w.png).unwrap();
    assert_eq!(png_size(&png), (1200, 1000));
    assert!(
        png.len() > 30_000,
        "PNG suspiciously small: {} bytes",
        png.len()
    );
    let svg = std::fs::read_to_string(&w.svg).unwrap();
    assert!(svg.contains("<svg"));
    for label in [
        "nominal edge",
        "before (x20)",
        "after (x20)",
        "chosen actuator",
        "unused station",
        "force (lbf)",
        "gap (in)",
        "SAPO-RL: 10 actuators",
        "greedy: 6 actuators",
        "MG after =",
    ] {
        assert!(svg.contains(label), "SVG lacks `{label}`");
    }
}

#[test]
fn arrow_sense_follows_the_surrogate() {
    let mut fig = synthetic();
    assert!((0..18).all(|j| fig.outward_sense(j) == 1.0));
    // Flip column 4: a positive force now pulls station 4 inward.
    let n = fig.surrogate.n;
    for v in &mut fig.surrogate.u[4 * n..5 * n] {
        *v = -*v;
    }
    assert_eq!(fig.outward_sense(4), -1.0);
    assert_eq!(fig.outward_sense(5), 1.0);
}

#[test]
fn refuses_inconsistent_plans() {
    let base = synthetic();
    let mut fig = base.clone();
    fig.methods[0].reported_mg = Some(fig.methods[0].reported_mg.unwrap() * 1.5);
    assert!(matches!(fig.validate(), Err(PlotError::Input(m)) if m.contains("another data set")));
    let mut fig = base.clone();
    fig.methods[1].forces[0] = 1500.0;
    fig.methods[1].reported_mg = None;
    assert!(matches!(fig.validate(), Err(PlotError::Input(m)) if m.contains("outside")));
    let mut fig = base.clone();
    fig.methods[1].actuators[1] = fig.methods[1].actuators[0];
    fig.methods[1].reported_mg = None;
    assert!(matches!(fig.validate(), Err(PlotError::Input(m)) if m.contains("twice")));
    let mut fig = base.clone();
    fig.methods[0].forces.pop();
    assert!(matches!(fig.validate(), Err(PlotError::Input(m)) if m.contains("forces for")));
    let mut fig = base;
    fig.pair.psi.pop();
    assert!(matches!(
        plot_section(&fig, &out("bad")),
        Err(PlotError::Input(_))
    ));
}

#[test]
fn builtin_geometry_matches_its_surrogate() {
    let cfg = sapo::builtin::BuiltinConfig::default();
    let g = SectionGeometry::builtin(&cfg).unwrap();
    assert_eq!((g.nominal.len(), g.stations.len()), (177, 18));
    for (j, s) in g.stations.iter().enumerate() {
        let a = sapo::plot::section::display_angle(*s);
        assert!(
            (a - (12.0 - 12.0 * j as f64)).abs() < 1e-9,
            "station {j} at {a} deg"
        );
    }
    let inst = sapo::builtin::instance(&cfg).unwrap();
    let pair = inst.pairs_of(Some(Split::Test))[0].clone();
    let m = SectionMethod {
        label: "none".into(),
        actuators: vec![],
        forces: vec![],
        reported_mg: None,
    };
    let fig = SectionFigure::new(g, inst.surrogate, pair, vec![m]);
    fig.validate().unwrap();
    // The built-in model pushes outward for a positive force (its documented convention).
    assert!((0..18).all(|j| fig.outward_sense(j) == 1.0));
}

/// The data set directory (env `SAPO_DATA`, default `../shared/data/lutz2024` from the root).
fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("SAPO_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/lutz2024")
        });
    if dir.join("pairs.csv").exists() {
        return Some(dir);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "data set missing at {} (CI is set)",
        dir.display()
    );
    eprintln!("notice: data set not found at {}, skipping", dir.display());
    None
}

#[test]
fn real_data_with_highs_forces() {
    let Some(dir) = data_dir() else { return };
    let inst = sapo::data::load_dataset(&dir, None).unwrap();
    let g = SectionGeometry::lutz(&dir).unwrap();
    let text = std::fs::read_to_string(dir.join("reference/lp_cases.json")).unwrap();
    let cases: serde_json::Value = serde_json::from_str(&text).unwrap();
    let case = &cases["cases"][0];
    let stem = |k: &str| {
        let s = case[k].as_str().unwrap();
        let f = std::path::Path::new(s)
            .file_stem()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        f.trim_start_matches("SolutionInput").to_string()
    };
    let name = format!("{}->{}", stem("source"), stem("target"));
    let pair = inst.pairs.iter().find(|p| p.name == name).unwrap().clone();
    let actuators: Vec<usize> = case["actuators"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    let forces: Vec<f64> = case["forces"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let mg = case["mg"].as_f64().unwrap();
    let m = SectionMethod {
        label: "HiGHS".into(),
        actuators,
        forces,
        reported_mg: Some(mg),
    };
    let fig = SectionFigure::new(g, inst.surrogate, pair, vec![m]);
    // Our delta = psi + U F reproduces HiGHS's MG: geometry, psi and U line up.
    fig.validate().unwrap();
    // In the real surrogate too, a positive force moves its own station outward.
    assert!((0..18).all(|j| fig.outward_sense(j) == 1.0));
    let w = plot_section(&fig, &out("section-real")).unwrap();
    assert_eq!(png_size(&std::fs::read(&w.png).unwrap()), (800, 1000));
    assert!(std::fs::read_to_string(&w.svg)
        .unwrap()
        .contains("HiGHS: 11 actuators"));
}
