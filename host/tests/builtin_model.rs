//! The built-in fuselage model: determinism, sizes, physical consistency (sign, reciprocity,
//! symmetry, rigid-body invariance, mesh convergence), magnitudes against the real surrogate,
//! and a force LP (clarabel) showing the problem is as non-trivial as the real one.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus,
};
use nalgebra::DMatrix;
use sapo::builtin::{self, BuiltinConfig, BuiltinError, RingModel};
use sapo::{Instance, Metrics, Source, Split, Surrogate};
use std::collections::HashSet;
use std::path::PathBuf;

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// The real data set, or `None` (with a notice) when it is absent outside CI; in CI a missing
/// data set fails the test.
fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("SAPO_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/lutz2024")
        });
    if dir.join("fea").is_dir() {
        return Some(dir);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "data set missing at {} (CI is set)",
        dir.display()
    );
    eprintln!(
        "notice: data set not found at {}, skipping the comparison",
        dir.display()
    );
    None
}

/// `min over |F_j| <= bound, j in set` of `max_i |psi_i + (U F)_i|`, by clarabel on the LP
/// `min t  s.t.  -t <= psi + U_S F_S <= t,  -1 <= F_S / bound <= 1`.
fn minimax(s: &Surrogate, psi: &[f64], set: &[usize]) -> Result<f64, String> {
    let (n, k) = (s.n, set.len());
    let mut rows = Vec::with_capacity(2 * n + 2 * k);
    let mut b = Vec::with_capacity(2 * n + 2 * k);
    for sign in [1.0, -1.0] {
        for i in 0..n {
            let mut r: Vec<f64> = set
                .iter()
                .map(|&j| sign * s.hi[j] * s.column(j)[i])
                .collect();
            r.push(-1.0);
            rows.push(r);
            b.push(-sign * psi[i]);
        }
        for c in 0..k {
            let mut r = vec![0.0; k + 1];
            r[c] = sign;
            rows.push(r);
            b.push(1.0);
        }
    }
    let a = CscMatrix::from(&rows);
    let p = CscMatrix::<f64>::zeros((k + 1, k + 1));
    let mut q = vec![0.0; k + 1];
    q[k] = 1.0;
    let cones = [NonnegativeConeT(rows.len())];
    let settings = DefaultSettingsBuilder::default()
        .verbose(false)
        .build()
        .map_err(|e| format!("{e:?}"))?;
    let mut solver =
        DefaultSolver::new(&p, &q, &a, &b, &cones, settings).map_err(|e| format!("{e:?}"))?;
    solver.solve();
    match solver.solution.status {
        // AlmostSolved: reduced tolerances (1e-4 relative), ample for these comparisons.
        SolverStatus::Solved | SolverStatus::AlmostSolved => Ok(solver.solution.x[k]),
        other => Err(format!("LP status {other:?}")),
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn col_norms(s: &Surrogate) -> Vec<f64> {
    (0..s.m)
        .map(|j| s.column(j).iter().map(|x| x * x).sum::<f64>().sqrt())
        .collect()
}

fn default_instance() -> Result<Instance, BuiltinError> {
    builtin::instance(&BuiltinConfig::default())
}

#[test]
fn deterministic_for_a_seed() -> TestResult {
    let a = default_instance()?;
    let b = default_instance()?;
    assert_eq!(a.surrogate, b.surrogate);
    assert_eq!(a.shapes, b.shapes);
    assert_eq!(a.pairs, b.pairs);
    assert_eq!(a.source, Source::Builtin { seed: 2024 });
    let c = builtin::instance(&BuiltinConfig {
        seed: 7,
        ..Default::default()
    })?;
    // Same structure, different shapes.
    assert_eq!(a.surrogate, c.surrogate);
    assert_ne!(a.shapes[0].coords, c.shapes[0].coords);
    assert_ne!(a.pairs[0].psi, c.pairs[0].psi);
    Ok(())
}

#[test]
fn sizes_and_splits_mirror_the_real_set() -> TestResult {
    let inst = default_instance()?;
    let s = &inst.surrogate;
    assert_eq!((s.n, s.m, s.u.len()), (354, 18, 354 * 18));
    assert!(s.lo.iter().all(|&v| v == -1000.0) && s.hi.iter().all(|&v| v == 1000.0));
    assert!(s.plant().is_ok());
    assert_eq!(inst.shapes.len(), 61);
    assert_eq!(inst.shapes_of(Split::Train).len(), 41);
    assert_eq!(inst.shapes_of(Split::Test).len(), 20);
    assert_eq!(
        (inst.shapes[0].name.as_str(), inst.shapes[60].name.as_str()),
        ("B000", "B060")
    );
    assert!(inst.shapes.iter().all(|sh| sh.coords.len() == 354));
    assert_eq!(inst.pairs_of(Some(Split::Train)).len(), 54);
    assert_eq!(inst.pairs_of(Some(Split::Test)).len(), 30);
    // Every pair uses two distinct shapes of its own split, and no pair is repeated.
    let split_of: std::collections::HashMap<&str, Split> = inst
        .shapes
        .iter()
        .map(|sh| (sh.name.as_str(), sh.split))
        .collect();
    let mut seen = HashSet::new();
    for p in &inst.pairs {
        let (src, tgt) = p.name.split_once("->").ok_or("pair name")?;
        assert_ne!(src, tgt);
        assert_eq!(split_of.get(src), Some(&p.split), "{}", p.name);
        assert_eq!(split_of.get(tgt), Some(&p.split), "{}", p.name);
        assert!(seen.insert(p.name.clone()), "duplicate pair {}", p.name);
        assert_eq!(p.psi.len(), 354);
    }
    assert!(matches!(
        builtin::instance(&BuiltinConfig {
            n_test_pairs: 381,
            ..Default::default()
        }),
        Err(BuiltinError::TooManyPairs {
            split: Split::Test,
            requested: 381,
            available: 380
        })
    ));
    Ok(())
}

#[test]
fn a_push_moves_its_station_outward_and_reciprocity_holds() -> TestResult {
    let cfg = BuiltinConfig::default();
    let model = RingModel::new(&cfg)?;
    let s = model.surrogate(cfg.force_bound);
    let m = s.m;
    let angles = model.node_angles_deg();
    let c = model.radial_compliance();
    let cmax = c.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    for (j, &node) in model.station_nodes().iter().enumerate() {
        // The station sits where the data set says: theta_j = 12 - 12 j deg.
        assert!((angles[node] - (12.0 - 12.0 * j as f64)).abs() < 1e-9);
        let t = angles[node].to_radians();
        let col = s.column(j);
        let radial = col[2 * node] * t.cos() + col[2 * node + 1] * t.sin();
        assert!(
            radial > 0.0,
            "station {j} moves inward under an outward push"
        );
        assert!((radial - c[j * m + j]).abs() <= 1e-12 * cmax);
        for i in 0..m {
            // Maxwell-Betti: C symmetric.
            assert!(
                (c[i * m + j] - c[j * m + i]).abs() <= 1e-9 * cmax,
                "C[{i},{j}]"
            );
            // Mirror symmetry about the keel: station j mirrors station 17 - j.
            assert!((c[i * m + j] - c[(m - 1 - i) * m + (m - 1 - j)]).abs() <= 1e-9 * cmax);
        }
    }
    // C is positive definite (a compliance of a stable structure).
    let cm = DMatrix::from_row_slice(m, m, &c);
    let eig = cm.symmetric_eigen();
    let lmin = eig
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    assert!(lmin > 0.0, "smallest eigenvalue of C: {lmin:e}");
    // The keel stations are the stiffest, the side stations the most compliant.
    assert!(c[8 * m + 8] < 0.05 * c[0]);
    Ok(())
}

#[test]
fn a_rigid_motion_of_the_stress_free_edge_seats_to_nominal() -> TestResult {
    let model = RingModel::new(&BuiltinConfig::default())?;
    let th: Vec<f64> = model
        .node_angles_deg()
        .iter()
        .map(|d| d.to_radians())
        .collect();
    let r = 108.0;
    // Translation by (0.3, -0.2): radial w = 0.3 cos - 0.2 sin, tangential v = -0.3 sin - 0.2 cos.
    let w: Vec<f64> = th.iter().map(|t| 0.3 * t.cos() - 0.2 * t.sin()).collect();
    let v: Vec<f64> = th.iter().map(|t| -0.3 * t.sin() - 0.2 * t.cos()).collect();
    let dw: Vec<f64> = th.iter().map(|t| -0.3 * t.sin() - 0.2 * t.cos()).collect();
    let seated = model.seat(&w, &v, &dw);
    assert!(
        seated.iter().all(|x| x.abs() < 1e-9),
        "translation: {:e}",
        Metrics::of(&seated).mg
    );
    // Rotation by 0.01 rad about the centre: v = 0.01 R, w = 0.
    let zero = vec![0.0; th.len()];
    let v: Vec<f64> = vec![0.01 * r; th.len()];
    let seated = model.seat(&zero, &v, &zero);
    assert!(
        seated.iter().all(|x| x.abs() < 1e-9),
        "rotation: {:e}",
        Metrics::of(&seated).mg
    );
    // An ovalisation (w = 0.1 cos 2 theta, inextensional) is not rigid: it stays.
    let w: Vec<f64> = th.iter().map(|t| 0.1 * (2.0 * t).cos()).collect();
    let v: Vec<f64> = th.iter().map(|t| -0.05 * (2.0 * t).sin()).collect();
    let dw: Vec<f64> = th.iter().map(|t| -0.2 * (2.0 * t).sin()).collect();
    let mg = Metrics::of(&model.seat(&w, &v, &dw)).mg;
    assert!(mg > 0.05, "ovalisation seated to MG {mg}");
    Ok(())
}

#[test]
fn station_compliance_converges_with_the_mesh() -> TestResult {
    let fine = RingModel::new(&BuiltinConfig::default())?.radial_compliance();
    let coarse = RingModel::new(&BuiltinConfig {
        nodes: 120,
        ..Default::default()
    })?;
    assert_eq!(coarse.nodes(), 120);
    let c = coarse.radial_compliance();
    for (j, (a, b)) in fine.iter().zip(&c).enumerate().filter(|(k, _)| k % 19 == 0) {
        assert!(
            (a - b).abs() < 0.02 * a.abs(),
            "C diagonal {}: 177 nodes {a:e}, 120 nodes {b:e}",
            j / 19
        );
    }
    Ok(())
}

#[test]
fn bad_configurations_are_errors() {
    let bad = |cfg: BuiltinConfig| builtin::instance(&cfg).err();
    assert!(matches!(
        bad(BuiltinConfig {
            nodes: 10,
            ..Default::default()
        }),
        Some(BuiltinError::Nodes { .. })
    ));
    assert!(matches!(
        bad(BuiltinConfig {
            nodes: 257,
            ..Default::default()
        }),
        Some(BuiltinError::Nodes { .. })
    ));
    assert!(matches!(
        bad(BuiltinConfig {
            actuators: 19,
            ..Default::default()
        }),
        Some(BuiltinError::Actuators(19))
    ));
    assert!(matches!(
        bad(BuiltinConfig {
            radius: f64::NAN,
            ..Default::default()
        }),
        Some(BuiltinError::Parameter { name: "radius", .. })
    ));
    let mut cfg = BuiltinConfig::default();
    cfg.section.inertia = -1.0;
    assert!(matches!(
        bad(cfg),
        Some(BuiltinError::Parameter {
            name: "section.inertia",
            ..
        })
    ));
    let mut cfg = BuiltinConfig::default();
    cfg.cradle.radial = 0.0;
    cfg.cradle.tangential = 0.0;
    assert!(matches!(bad(cfg), Some(BuiltinError::Singular)));
    let mut cfg = BuiltinConfig::default();
    cfg.shapes.k_max = 1;
    assert!(matches!(bad(cfg), Some(BuiltinError::Parameter { .. })));
}

#[test]
fn magnitudes_match_the_real_set() -> TestResult {
    let inst = default_instance()?;
    let s = &inst.surrogate;
    let bn = col_norms(s);
    let max_abs = s.u.iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let (bmin, bmax) = (
        bn.iter().copied().fold(f64::INFINITY, f64::min),
        bn.iter().copied().fold(0.0, f64::max),
    );
    println!("builtin: column norms {bmin:.3e} .. {bmax:.3e} in/lbf, max |U| {max_abs:.3e}");
    // Entries of order 1e-3 in/lbf, like the real U (5.1e-4 .. 4.4e-2, max 4.9e-3).
    assert!((2e-3..1e-2).contains(&max_abs), "max |U| {max_abs:e}");
    assert!((2e-4..2e-3).contains(&bmin) && (2e-2..9e-2).contains(&bmax));

    let test = inst.pairs_of(Some(Split::Test));
    let m: Vec<Metrics> = test.iter().map(|p| Metrics::of(&p.psi)).collect();
    let mg0 = mean(&m.iter().map(|x| x.mg).collect::<Vec<_>>());
    let rms0 = mean(&m.iter().map(|x| x.rmsg).collect::<Vec<_>>());
    println!("builtin test pairs: mean initial MG {mg0:.4}, RMSG {rms0:.4} (real 1.1359, 0.5547)");
    assert!((0.7..1.6).contains(&mg0), "mean initial MG {mg0}");
    assert!((0.35..0.8).contains(&rms0), "mean initial RMSG {rms0}");

    if let Some(dir) = data_dir() {
        let (real, _) = sapo::data::fit_surrogate(&dir)?;
        let rn = col_norms(&real);
        for j in 0..18 {
            let ratio = bn[j] / rn[j];
            println!(
                "column {j:2}: builtin {:.3e}  real {:.3e}  ratio {ratio:.3}",
                bn[j], rn[j]
            );
            assert!(
                (0.8..1.25).contains(&ratio),
                "column {j} norm ratio {ratio}"
            );
        }
        // The real radial-at-station block (stations are nodes of the nominal shape): its
        // diagonal against the model's, and its symmetry (reciprocity holds in the real FE too).
        let nominal = sapo::data::load_undeformed(&dir)?;
        let nodes: Vec<[f64; 2]> = nominal
            .coords
            .chunks_exact(2)
            .map(|c| [c[0], c[1]])
            .collect();
        let station_node: Vec<usize> = sapo::data::actuator_coords(sapo::data::RADIUS)
            .iter()
            .map(|a| {
                let d = |p: &[f64; 2]| (p[0] - a[0]).powi(2) + (p[1] - a[1]).powi(2);
                (0..nodes.len()).fold(0, |best, i| {
                    if d(&nodes[i]) < d(&nodes[best]) {
                        i
                    } else {
                        best
                    }
                })
            })
            .collect();
        let radial = |j: usize, i: usize| {
            let (node, p) = (station_node[i], nodes[station_node[i]]);
            let r = (p[0] * p[0] + p[1] * p[1]).sqrt();
            (real.column(j)[2 * node] * p[0] + real.column(j)[2 * node + 1] * p[1]) / r
        };
        let c = RingModel::new(&BuiltinConfig::default())?.radial_compliance();
        let mut asym = 0.0f64;
        for j in 0..18 {
            let ratio = c[j * 18 + j] / radial(j, j);
            println!(
                "station {j:2}: self-compliance builtin {:.3e}  real {:.3e}",
                c[j * 18 + j],
                radial(j, j)
            );
            assert!(
                (0.8..1.25).contains(&ratio),
                "station {j} self-compliance ratio {ratio}"
            );
            for i in 0..18 {
                asym = asym.max((radial(i, j) - radial(j, i)).abs() / radial(0, 0));
            }
        }
        println!("real radial block: asymmetry {asym:.2e} of the largest entry");
        assert!(asym < 0.01);
    }
    Ok(())
}

#[test]
fn the_force_lp_is_not_trivial() -> TestResult {
    let inst = default_instance()?;
    let s = &inst.surrogate;
    let all: Vec<usize> = (0..18).collect();
    let uniform10 = [0, 2, 4, 6, 8, 9, 11, 13, 15, 17];
    let (mut mg0, mut mg18, mut mg10) = (vec![], vec![], vec![]);
    for p in inst.pairs_of(Some(Split::Test)) {
        mg0.push(Metrics::of(&p.psi).mg);
        mg18.push(minimax(s, &p.psi, &all)?);
        mg10.push(minimax(s, &p.psi, &uniform10)?);
    }
    let (a, b, c) = (mean(&mg0), mean(&mg18), mean(&mg10));
    println!(
        "builtin test pairs: MG {a:.4} -> all 18: {b:.5} ({:.2} %), 10 equally spaced: {c:.5} (x{:.2}); \
         real: 1.1359 -> 0.007401 (0.65 %), 0.012468 (x1.68)",
        100.0 * b / a,
        c / b
    );
    // All 18 actuators leave about 1 % of the initial MG (real 0.65 %) ...
    assert!((0.003..0.02).contains(&(b / a)), "all-18 ratio {}", b / a);
    // ... and 10 are clearly worse.
    assert!(c > 1.15 * b, "10 actuators {c} vs 18 {b}");
    Ok(())
}
