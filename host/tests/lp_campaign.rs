//! A short seeded run of the LP property campaign (`sapo::lpcampaign`; the long one is
//! `sapo bench lp-campaign`): 150 instances of every family, each solved by the core in f64 and
//! f32, cold and warm, checked by the certificate and against clarabel (tolerances in the
//! module's docs). Every family has an optimum, so every solver error is a failure: no
//! configuration may have a wrong answer, an error or a failed certificate (measured: none of
//! 2,850 solves per configuration; one f32 working set does not certify its own optimal point,
//! the point certificate does).
//!
//! The real-data families read the data set from env `SAPO_DATA` (default
//! `../shared/data/lutz2024`); without it they are skipped with a notice, and the test fails if
//! env `CI` is set.
#![allow(clippy::unwrap_used)]

use sapo::lpcampaign::{run_campaign, RealData, CONFIGS};
use std::path::PathBuf;

fn real_data() -> Option<RealData> {
    let dir = std::env::var_os("SAPO_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/lutz2024")
        });
    if !dir.join("fea").is_dir() {
        assert!(
            std::env::var_os("CI").is_none(),
            "data set missing at {} (CI is set)",
            dir.display()
        );
        eprintln!(
            "notice: data set not found at {}, the real-data families are skipped",
            dir.display()
        );
        return None;
    }
    let inst = sapo::data::load_dataset(&dir, None).unwrap();
    Some(RealData::from_instance(&inst).unwrap())
}

#[test]
fn seeded_campaign_has_no_wrong_answer_error_or_failed_certificate() {
    let real = real_data();
    let rep = run_campaign(150, 20_261_217, real.as_ref(), || {});
    eprintln!("{}", rep.table());
    assert!(
        rep.reference_failures.is_empty(),
        "clarabel failed: {:?}",
        rep.reference_failures
    );
    // Nothing may go wrong in any configuration: no wrong answer beyond the configuration's
    // tolerance, no solver error, no failed certificate (for f32 the point certificate: an f32
    // working set at a degenerate vertex may not prove its own optimal point, which the table
    // counts apart).
    let mut bad = Vec::new();
    for (family, row) in &rep.rows {
        for (q, t) in row.iter().enumerate() {
            assert!(t.instances > 0, "{family}: no instances");
            if t.wrong + t.errors() + t.cert_fail > 0 {
                bad.push(format!(
                    "{family} {}: {} wrong, {} errors (Singular {}, IterationLimit {}, other {}), {} certificate failures",
                    CONFIGS[q].0,
                    t.wrong,
                    t.errors(),
                    t.singular,
                    t.iteration_limit,
                    t.other,
                    t.cert_fail
                ));
            }
        }
    }
    eprintln!("failures:\n{}", bad.join("\n"));
    for (q, t) in rep.totals().iter().enumerate() {
        let (name, f32_mode, _) = CONFIGS[q];
        assert!(
            t.wrong + t.errors() + t.cert_fail == 0,
            "{name}: failures:\n{}",
            bad.join("\n")
        );
        if !f32_mode {
            assert_eq!(t.native_cert_fail + t.basis_only_fail, 0, "{name}");
        }
    }
    // The f32 certificate in f32 arithmetic may fail where the f64 one passes; it must not fail
    // often either.
    for (q, t) in rep.totals().iter().enumerate() {
        assert!(
            t.native_cert_fail <= t.cert_fail + 5,
            "{}: {} certificates fail in the solver's precision",
            CONFIGS[q].0,
            t.native_cert_fail
        );
    }
}

/// The campaign's two wrong f32 answers before the LP snapped its point to the vertex of its
/// working set (seed 1 of `sapo bench lp-campaign`): a real-data instance (k = 13, cold) whose
/// f32 forces had drifted 0.9 % above the optimum from an optimal, well-conditioned working set,
/// and a large-scale instance (k = 15, warm after a restore, 4.2e-4 above). Both must now be
/// within the f32 tolerance of clarabel, with the certificate passing.
#[test]
fn f32_points_drifted_off_their_optimal_working_set_are_snapped_back() {
    use sapo::lpcampaign::{check_case, make_case, Family, Outcome};
    let real = real_data();
    let mut cases = vec![(Family::ScaleBothLarge, 1746u64)];
    if real.is_some() {
        cases.push((Family::Real, 1382));
    }
    for (family, index) in cases {
        let c = make_case(family, 1, index, real.as_ref()).unwrap();
        let checked = check_case(&c).unwrap();
        for (q, o) in checked.outcomes.iter().enumerate() {
            let Outcome::Solved {
                wrong,
                cert_fail,
                mg,
                ..
            } = *o
            else {
                panic!("{} {index} {}: {o:?}", family.name(), CONFIGS[q].0);
            };
            let rel = (mg - checked.reference) / checked.reference;
            eprintln!(
                "{} {index} {}: mg {mg:.9e}, clarabel {:.9e}, rel {rel:.1e}",
                family.name(),
                CONFIGS[q].0,
                checked.reference
            );
            assert!(
                !wrong && !cert_fail,
                "{} {index} {}: {o:?}",
                family.name(),
                CONFIGS[q].0
            );
            assert!(
                rel < 2e-4,
                "{} {index} {}: rel {rel}",
                family.name(),
                CONFIGS[q].0
            );
        }
    }
}

/// Failures of `sapo bench lp-campaign --instances 100016 --family "tied |psi|"` (seed 1) before
/// the LP's last-resort perturbed iteration and the campaign's point certificate: instances
/// 2776 and 23624, f32 cold, returned `IterationLimit` (a degenerate vertex where 17 and 18 rows
/// tie, the f32 walk cycling through both restarts); 8671, f32 cold, solved at the optimum
/// (1e-12 of clarabel) with a working set whose multipliers, exact in f64, go down to -0.13, so
/// neither it nor the f64 solve started at its forces certified it. Every configuration must
/// now solve, within its tolerance of clarabel, and certify.
#[test]
fn f32_degenerate_tied_vertices_solve_and_certify() {
    use sapo::lpcampaign::{check_case, make_case, Family, Outcome};
    for index in [2776u64, 23624, 8671] {
        let c = make_case(Family::TiedPsi, 1, index, None).unwrap();
        let checked = check_case(&c).unwrap();
        for (q, o) in checked.outcomes.iter().enumerate() {
            // The f32 working set's own certificate (and the f32 one) may fail at a degenerate
            // vertex; the point certificate may not.
            let Outcome::Solved {
                wrong: false,
                cert_fail: false,
                mg,
                ..
            } = *o
            else {
                panic!("tied |psi| {index} {}: {o:?}", CONFIGS[q].0);
            };
            let rel = (mg - checked.reference) / checked.reference;
            assert!(rel < 1e-4, "tied |psi| {index} {}: rel {rel}", CONFIGS[q].0);
        }
    }
}

/// The campaign splits instances over threads and merges them in instance order: the report
/// (every tally and the failure list) is the same for one thread and three.
#[test]
fn campaign_report_does_not_depend_on_the_thread_count() {
    use sapo::lpcampaign::{run_families, Family};
    let fams = [Family::TiedPsi, Family::Smooth];
    let one = run_families(&fams, 40, 7, None, 1, || {});
    let three = run_families(&fams, 40, 7, None, 3, || {});
    let (a, b) = (
        serde_json::to_string(&one).unwrap(),
        serde_json::to_string(&three).unwrap(),
    );
    assert_eq!(a, b);
    assert_eq!(one.rows.len(), 2);
    assert!(one.rows.iter().all(|(_, r)| r[0].instances == 40));
}
