//! Greedy, all, uniform and the exact optimum on the 30 real test pairs, against the reference
//! figures of the data set's README (computed independently with HiGHS).

mod common;

use sapo::exact::{exact_count, exact_spec};
use sapo::Split;
use sapo_core::plan::episode::{run_episode, run_layout, EpisodeWorkspace, Stop};
use sapo_core::plan::policy::{all_layout, uniform_layout, Greedy};
use std::time::Instant;

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn real_test_pairs_match_reference_figures() {
    let Some(dir) = common::data_dir() else {
        return;
    };
    let inst = sapo::data::load_dataset(&dir, None).expect("load");
    let plant = inst.surrogate.plant().expect("plant");
    let pairs = inst.pairs_of(Some(Split::Test));
    assert_eq!(pairs.len(), 30);
    let mut ws = EpisodeWorkspace::<f64>::new();
    let (mut greedy10, mut all, mut uni10) = (vec![], vec![], vec![]);
    let t = Instant::now();
    for p in &pairs {
        let o =
            run_episode(&plant, &p.psi, Stop::Count(10), &mut Greedy, 0, &mut ws).expect("greedy");
        greedy10.push(o.mg);
    }
    let greedy_wall = t.elapsed().as_secs_f64();
    for p in &pairs {
        let o =
            run_layout(&plant, &p.psi, Stop::Count(18), |_| all_layout(18), &mut ws).expect("all");
        all.push(o.mg);
        let o = run_layout(
            &plant,
            &p.psi,
            Stop::Count(10),
            |c| uniform_layout(18, c),
            &mut ws,
        )
        .expect("uniform");
        uni10.push(o.mg);
    }
    eprintln!(
        "greedy10 {:.6} all {:.6} uniform10 {:.6} (greedy wall {greedy_wall:.3}s)",
        mean(&greedy10),
        mean(&all),
        mean(&uni10)
    );
    assert!(
        (mean(&greedy10) / 0.011191 - 1.0).abs() < 0.01,
        "greedy M=10 {}",
        mean(&greedy10)
    );
    assert!(
        (mean(&all) / 0.007401 - 1.0).abs() < 0.005,
        "all {}",
        mean(&all)
    );
    assert!(
        (mean(&uni10) / 0.012468 - 1.0).abs() < 0.005,
        "uniform {}",
        mean(&uni10)
    );

    let (mut ex10, mut ex5, mut spec) = (vec![], vec![], vec![]);
    let mut worst = 0.0f64;
    for (i, p) in pairs.iter().enumerate() {
        let t = Instant::now();
        let e = exact_count(&plant, &p.psi, 10).expect("exact 10");
        worst = worst.max(t.elapsed().as_secs_f64());
        assert!(e.mg <= greedy10[i] * (1.0 + 1e-9), "exact above greedy");
        ex10.push(e.mg);
        ex5.push(exact_count(&plant, &p.psi, 5).expect("exact 5").mg);
        let s = exact_spec(&plant, &p.psi, 0.03, 18).expect("spec");
        assert!(s.met && s.mg <= 0.03 * (1.0 + 1e-9));
        spec.push(s.set.len() as f64);
    }
    eprintln!(
        "exact10 {:.6} exact5 {:.6} spec0.03 count {:.3} worst exact10 {worst:.3}s",
        mean(&ex10),
        mean(&ex5),
        mean(&spec)
    );
    assert!(
        (mean(&ex10) / 0.008404 - 1.0).abs() < 0.005,
        "exact 10 {}",
        mean(&ex10)
    );
    assert!(
        (mean(&ex5) / 0.016579 - 1.0).abs() < 0.005,
        "exact 5 {}",
        mean(&ex5)
    );
    assert!(
        (mean(&spec) - 3.67).abs() < 0.05,
        "spec count {}",
        mean(&spec)
    );
}

/// The controller's f32 LP against the host's f64 on every set of the greedy sequences of the
/// test pairs, and on whole greedy episodes.
#[test]
fn f32_lp_agrees_with_f64_on_real_data() {
    use sapo_core::lp::LpSolver;
    use sapo_core::plant::Plant;
    let Some(dir) = common::data_dir() else {
        return;
    };
    let inst = sapo::data::load_dataset(&dir, None).expect("load");
    let s = &inst.surrogate;
    let plant = s.plant().expect("plant");
    let u32v = s.u_f32();
    let lo: Vec<f32> = s.lo.iter().map(|&v| v as f32).collect();
    let hi: Vec<f32> = s.hi.iter().map(|&v| v as f32).collect();
    let plant32 = Plant::new(s.n, s.m, &u32v, &lo, &hi).expect("plant32");
    let mut ws = EpisodeWorkspace::<f64>::new();
    let mut ws32 = EpisodeWorkspace::<f32>::new();
    let mut rel = Vec::new();
    let (mut g64, mut g32) = (0.0, 0.0);
    for p in inst.pairs_of(Some(Split::Test)) {
        let psi32: Vec<f32> = p.psi.iter().map(|&v| v as f32).collect();
        let order = run_episode(&plant, &p.psi, Stop::Count(18), &mut Greedy, 0, &mut ws)
            .expect("greedy")
            .set;
        for k in 1..=18 {
            let mut a = LpSolver::<f64>::new();
            a.solve(&plant, &p.psi, &order[..k]).expect("f64");
            let mut b = LpSolver::<f32>::new();
            b.solve(&plant32, &psi32, &order[..k]).expect("f32");
            rel.push((b.mg() as f64 - a.mg()).abs() / a.mg());
        }
        g64 += run_episode(&plant, &p.psi, Stop::Count(10), &mut Greedy, 0, &mut ws)
            .expect("g64")
            .mg;
        g32 += run_episode(&plant32, &psi32, Stop::Count(10), &mut Greedy, 0, &mut ws32)
            .expect("g32")
            .mg as f64;
    }
    rel.sort_by(f64::total_cmp);
    let median = rel[rel.len() / 2];
    let worst = rel[rel.len() - 1];
    let greedy_rel = (g32 - g64).abs() / g64;
    eprintln!("f32 vs f64: median {median:.2e}, 95th {:.2e}, worst {worst:.2e}; greedy M=10 mean {greedy_rel:.2e}", rel[rel.len() * 95 / 100]);
    assert!(median <= 1e-4, "median relative difference {median:e}");
    // Whole greedy episodes may flip a pick at a near-tie (the LP values of two candidates
    // agree to ~1e-5), which changes the trajectory; the means stay within 2 %.
    assert!(
        greedy_rel <= 0.02,
        "greedy M = 10 mean MG differs by {greedy_rel:e}"
    );
    assert!(worst <= 1e-3, "worst relative difference {worst:e}");
}
