//! One spelling per concept across the subcommands, `--json -` is standard output wherever
//! there is a `--json`, every JSON carries its provenance, `--quiet` wherever there is a
//! progress bar, results on stdout, the plain policy is `check_top` 1, and no message shows a
//! Rust `Debug` name (issue 13, item 5). Each case says what 0c08c59 (main) did.
#![allow(clippy::unwrap_used)]

mod common;

use common::run_sapo as sapo;

/// Every subcommand of `sapo`, as argument lists before `--help`.
const SUBCOMMANDS: &[&[&str]] = &[
    &["eval"],
    &["surrogate", "fit"],
    &["surrogate", "info"],
    &["demos"],
    &["rank"],
    &["train"],
    &["export"],
    &["plot", "curves"],
    &["plot", "section"],
    &["plot", "counts"],
    &["plot", "planner"],
    &["bench", "lp"],
    &["bench", "planner"],
    &["bench", "lp-campaign"],
    &["compare"],
    &["demo"],
    &["controller", "info"],
    &["controller", "plan"],
];

fn help(sub: &[&str]) -> String {
    let mut args = sub.to_vec();
    args.push("--help");
    let (code, out, err) = sapo(&args);
    assert_eq!(code, 0, "sapo {sub:?} --help: {err}");
    out
}

#[test]
fn value_names_are_one_spelling_per_concept() {
    // On main clap's defaults leaked through: `--json <JSON>` (rank), `--out <OUT>` (train,
    // demos), `--demos-file <DEMOS_FILE>`, `--curves <CURVES>`, `--out-dir <OUT_DIR>`,
    // `--ppo-config <PPO_CONFIG>`, `<AGENTS>...`; and `plot section --seed` was the built-in
    // model's seed, which every other subcommand calls `--model-seed`.
    let leaked = [
        "<DATA>",
        "<JSON>",
        "<OUT>",
        "<DEMOS_FILE>",
        "<CURVES>",
        "<OUT_DIR>",
        "<PPO_CONFIG>",
        "<AGENTS>",
    ];
    for sub in SUBCOMMANDS {
        let h = help(sub);
        for l in leaked {
            assert!(!h.contains(l), "sapo {sub:?} --help has {l}:\n{h}");
        }
        if h.contains("--data ") {
            assert!(h.contains("--data <DIR>"), "sapo {sub:?}:\n{h}");
        }
        if h.contains("--json ") {
            assert!(h.contains("--json <FILE>"), "sapo {sub:?}:\n{h}");
        }
        // `--seed` is a run's seed; the built-in model's is `--model-seed`.
        if h.contains("--seed ") {
            assert!(
                !h.contains("--seed <SEED>\n          Seed of the built-in"),
                "sapo {sub:?}:\n{h}"
            );
        }
    }
    assert!(help(&["demo"]).contains("--out <DIR>"));
    assert!(help(&["train"]).contains("--out <FILE>"));
    let h = help(&["plot", "section"]);
    assert!(h.contains("--model-seed"), "{h}");
    assert!(!h.contains("--seed "), "{h}");
}

#[test]
fn every_subcommand_with_a_progress_bar_takes_quiet() {
    // On main `demos`, `bench lp`, `bench lp-campaign` and `demo` had none.
    for sub in [
        &["eval"][..],
        &["train"],
        &["compare"],
        &["demos"],
        &["bench", "lp"],
        &["bench", "lp-campaign"],
        &["demo"],
        &["controller", "plan"],
    ] {
        assert!(help(sub).contains("--quiet"), "sapo {sub:?} has no --quiet");
    }
}

#[test]
fn export_json_dash_is_stdout_with_provenance_and_the_plain_policy() {
    // On main `--json -` wrote the JSON after the report on stdout (not parseable), the
    // network line said `features Paper` (a Debug name), and the report defaulted to the
    // plain policy and top-3 (`--check-top` defaulted to 3).
    let (code, out, err) = sapo(&[
        "export",
        "--seeded",
        "1",
        "--report",
        "-M",
        "3",
        "--calib-states",
        "64",
        "--json",
        "-",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["provenance"]["data"], "builtin", "{v}");
    assert_eq!(v["provenance"]["plant"].as_str().unwrap().len(), 16);
    let reports = v["reports"].as_array().unwrap();
    assert_eq!(reports.len(), 1, "{v}");
    assert_eq!(reports[0]["check_top"], 1);
    assert!(err.contains("features paper,"), "{err}");
    assert!(!err.contains("Paper"), "{err}");
}

#[test]
fn lp_campaign_json_dash_is_stdout_with_provenance() {
    // On main `--json -` wrote a file named `-`, with no provenance; too few instances
    // exited 1 (an internal error) rather than 2.
    let (code, _, err) = sapo(&["bench", "lp-campaign", "--instances", "3", "--quiet"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--instances 3"), "{err}");
    let (code, out, err) = sapo(&[
        "bench",
        "lp-campaign",
        "--instances",
        "34",
        "--seed",
        "3",
        "--quiet",
        "--json",
        "-",
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["provenance"]["seed"], 3, "{v}");
    assert_eq!(v["seed"], 3, "{v}");
    assert!(
        err.contains("LP campaign"),
        "the table goes to stderr: {err}"
    );
}

#[test]
fn surrogate_info_names_the_splits_in_words() {
    // On main: "Train pairs: 54, ..." (the Debug name of `Split::Train`).
    let (code, out, err) = sapo(&["surrogate", "info"]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("training pairs: "), "{out}");
    assert!(out.contains("test pairs: "), "{out}");
    assert!(!out.contains("Train pairs"), "{out}");
}

#[test]
fn train_defaults_to_the_plain_policy_and_compare_json_has_provenance() {
    // On main `train --check-top` defaulted to 0 (recorded in the sidecar) while eval, sim
    // and the controller call the plain policy 1; 0 is now refused as eval refuses it. And
    // compare.json had a `data` name but no plant fingerprint.
    let dir = std::env::temp_dir().join(format!("sapo-consistency-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ckpt = dir.join("a.safetensors");
    let c = ckpt.display().to_string();
    let train = |extra: &[&str]| {
        let mut a = vec![
            "train",
            "--quiet",
            "--no-demos",
            "--episodes",
            "20",
            "-M",
            "3",
            "--out",
            &c,
        ];
        a.extend(extra);
        sapo(&a)
    };
    let (code, _, err) = train(&["--check-top", "0"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--check-top 0"), "{err}");
    let (code, out, err) = train(&[]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("wrote"), "the result goes to stdout: {out}");
    let side: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("a.safetensors.json")).unwrap())
            .unwrap();
    assert_eq!(side["check_top"], 1, "{side}");

    let out_dir = dir.join("cmp");
    let d = out_dir.display().to_string();
    let (code, _, err) = sapo(&[
        "compare",
        "--budget-secs",
        "0.5",
        "--methods",
        "ppo",
        "--seed",
        "4",
        "--quiet",
        "--out-dir",
        &d,
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("compare.json")).unwrap())
            .unwrap();
    assert_eq!(v["provenance"]["data"], "builtin", "{v}");
    assert_eq!(v["provenance"]["plant"].as_str().unwrap().len(), 16);
    assert_eq!(v["provenance"]["seed"], 4);
    // Its curves are on the wall-clock axis and say so; each file names its split.
    for (stem, title) in [
        ("curves_test.svg", "Test pairs"),
        ("curves_train.svg", "Training pairs"),
    ] {
        let svg = std::fs::read_to_string(out_dir.join(stem)).unwrap();
        assert!(svg.contains("training wall-clock time"), "{stem}");
        assert!(!svg.contains("CPU"), "{stem}");
        assert!(svg.contains(title), "{stem}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
