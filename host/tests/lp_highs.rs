//! The data set's 60 HiGHS force LPs (`reference/lp_cases.json`: eq. 6 on the test pairs with
//! random sets of 1-18 actuators, HiGHS's optimal MG and one optimal force vector), every case
//! solved by the core in f64 (cold, and warm by adding the set one actuator at a time) and in
//! f32 (cold), certified, and compared with HiGHS's optimum:
//!
//! - f64: `|mg - mg_HiGHS| / mg_HiGHS <= 1e-10` (measured: 9.0e-12 cold, 9.2e-12 warm);
//! - f32 (the instance rounded to f32, its forces evaluated in f64): `<= 2e-3` (measured 9.1e-4);
//! - HiGHS's own forces are within the bounds and reproduce its MG to 1e-9 (the data lines up).
//!
//! Forces are not compared: they are not unique at a degenerate optimum (data README).
//! The data set is read from env `SAPO_DATA` (default `../shared/data/lutz2024` beside the
//! clone); the test fails if it is missing and env `CI` is set, and skips with a notice otherwise.
#![allow(clippy::unwrap_used)]

use sapo_core::lp::cert::certify;
use sapo_core::lp::LpSolver;
use sapo_core::plant::Plant;
use std::path::PathBuf;

fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("SAPO_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/lutz2024")
        });
    if dir.join("reference/lp_cases.json").exists() {
        return Some(dir);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "data set (reference/lp_cases.json) missing at {} (CI is set)",
        dir.display()
    );
    eprintln!("notice: data set not found at {}, skipping", dir.display());
    None
}

struct HighsCase {
    pair: String,
    set: Vec<u8>,
    mg: f64,
    forces: Vec<f64>,
}

fn load_cases(dir: &std::path::Path) -> Vec<HighsCase> {
    let text = std::fs::read_to_string(dir.join("reference/lp_cases.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let stem = |s: &serde_json::Value| {
        let p = std::path::Path::new(s.as_str().unwrap());
        let f = p.file_stem().unwrap().to_string_lossy().into_owned();
        f.trim_start_matches("SolutionInput").to_string()
    };
    v["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| HighsCase {
            pair: format!("{}->{}", stem(&c["source"]), stem(&c["target"])),
            set: c["actuators"]
                .as_array()
                .unwrap()
                .iter()
                .map(|a| u8::try_from(a.as_u64().unwrap()).unwrap())
                .collect(),
            mg: c["mg"].as_f64().unwrap(),
            forces: c["forces"]
                .as_array()
                .unwrap()
                .iter()
                .map(|f| f.as_f64().unwrap())
                .collect(),
        })
        .collect()
}

#[test]
fn every_highs_case_matches_its_optimum() {
    let Some(dir) = data_dir() else { return };
    let inst = sapo::data::load_dataset(&dir, None).unwrap();
    let s = &inst.surrogate;
    let plant = s.plant().unwrap();
    let u32v = s.u_f32();
    let lo32: Vec<f32> = s.lo.iter().map(|&v| v as f32).collect();
    let hi32: Vec<f32> = s.hi.iter().map(|&v| v as f32).collect();
    let plant32 = Plant::new(s.n, s.m, &u32v, &lo32, &hi32).unwrap();
    let cases = load_cases(&dir);
    assert_eq!(cases.len(), 60, "the data set has 60 HiGHS cases");
    let (mut w64, mut ww64, mut w32, mut whighs) = (0f64, 0f64, 0f64, 0f64);
    for (q, c) in cases.iter().enumerate() {
        let pair = inst
            .pairs
            .iter()
            .find(|p| p.name == c.pair)
            .unwrap_or_else(|| panic!("case {q}: pair {} not in the data set", c.pair));
        let psi = &pair.psi;
        // HiGHS's forces: feasible, and their gap is HiGHS's MG.
        assert_eq!(c.forces.len(), c.set.len(), "case {q}");
        let mut full = vec![0.0; s.m];
        for (&e, &f) in c.set.iter().zip(&c.forces) {
            let (lo, hi) = plant.bounds(e as usize);
            assert!(
                f >= lo - 1e-6 && f <= hi + 1e-6,
                "case {q}: HiGHS force {f} outside [{lo}, {hi}]"
            );
            full[e as usize] = f;
        }
        let mg_h = s.apply(psi, &full).iter().fold(0f64, |a, v| a.max(v.abs()));
        whighs = whighs.max((mg_h - c.mg).abs() / c.mg);
        // Core f64, cold.
        let mut lp = LpSolver::<f64>::new();
        lp.solve(&plant, psi, &c.set).unwrap();
        let cert = certify(&lp, &plant, psi).unwrap();
        assert!(
            cert.is_optimal(1e-9, 1e-12, 1e-9),
            "case {q}: certificate {cert:?}"
        );
        let r64 = (lp.mg() - c.mg).abs() / c.mg;
        w64 = w64.max(r64);
        // Core f64, warm: the set one actuator at a time, as an episode adds it.
        let mut warm = LpSolver::<f64>::new();
        warm.solve(&plant, psi, &[]).unwrap();
        for &e in &c.set {
            warm.add(&plant, psi, e).unwrap();
        }
        let cert = certify(&warm, &plant, psi).unwrap();
        assert!(
            cert.is_optimal(1e-9, 1e-12, 1e-9),
            "case {q} warm: certificate {cert:?}"
        );
        ww64 = ww64.max((warm.mg() - c.mg).abs() / c.mg);
        // Core f32, cold; its forces evaluated on the f64 instance.
        let psi32: Vec<f32> = psi.iter().map(|&v| v as f32).collect();
        let mut lp32 = LpSolver::<f32>::new();
        lp32.solve(&plant32, &psi32, &c.set).unwrap();
        let mut f32full = vec![0.0; s.m];
        for (j, &e) in lp32.set().iter().enumerate() {
            f32full[e as usize] = lp32.force(j) as f64;
        }
        let mg32 = s
            .apply(psi, &f32full)
            .iter()
            .fold(0f64, |a, v| a.max(v.abs()));
        w32 = w32.max((mg32 - c.mg).abs() / c.mg);
    }
    eprintln!(
        "60 HiGHS cases: worst relative error f64 cold {w64:.1e}, f64 warm {ww64:.1e}, f32 cold {w32:.1e}; HiGHS forces reproduce its MG to {whighs:.1e}"
    );
    assert!(whighs <= 1e-9, "HiGHS's forces give {whighs:e} off its MG");
    assert!(w64 <= 1e-10, "f64 cold: worst relative error {w64:e}");
    assert!(ww64 <= 1e-10, "f64 warm: worst relative error {ww64:e}");
    assert!(w32 <= 2e-3, "f32 cold: worst relative error {w32:e}");
}
