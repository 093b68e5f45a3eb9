//! A short seeded run of the LP property campaign (`sapo::lpcampaign`; the long one is
//! `sapo bench lp-campaign`): 150 instances of every family, each solved by the core in f64 and
//! f32, cold and warm, checked by the certificate and against clarabel (tolerances in the
//! module's docs). Every family has an optimum, so every solver error is a failure: f64 must
//! have none of any kind; f32 none of `Singular` and at most 2 wrong answers, 2 errors and 2
//! failed certificates per configuration (measured: 1, 1, 1 of 2,850 solves).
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
fn seeded_campaign_has_no_failures_in_f64_and_at_most_two_per_configuration_in_f32() {
    let real = real_data();
    let rep = run_campaign(150, 20_261_217, real.as_ref(), || {});
    eprintln!("{}", rep.table());
    assert!(
        rep.reference_failures.is_empty(),
        "clarabel failed: {:?}",
        rep.reference_failures
    );
    // f64: nothing may go wrong. f32: no wrong answer beyond its tolerance, no error and no
    // failed certificate is the goal; the f32 solver still leaves a few (about 1 in 3,000 solves
    // of the degenerate families: a cycle on tied |psi| and a working set that does not prove
    // its point), so f32 is held to at most 2 per configuration and 0 `Singular`.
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
        if f32_mode {
            assert_eq!(t.singular, 0, "{name}: Singular");
            assert!(
                t.wrong <= 2 && t.errors() <= 2 && t.cert_fail <= 2,
                "{name}: {} wrong, {} errors, {} certificate failures (at most 2 each):\n{}",
                t.wrong,
                t.errors(),
                t.cert_fail,
                bad.join("\n")
            );
        } else {
            assert!(
                t.wrong + t.errors() + t.cert_fail + t.native_cert_fail == 0,
                "{name}: failures:\n{}",
                bad.join("\n")
            );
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
