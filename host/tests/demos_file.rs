//! `sapo demos` and `sapo train --demos-file` on the built-in model: the file holds the
//! certified optima (the same as solving them directly, whatever the thread count), the
//! generated gaps follow the training pairings' initial-MG distribution, and a file for other
//! data, another M, a truncated or a corrupted one is refused with exit code 2 and a message
//! that names what is wrong.

use std::path::{Path, PathBuf};
use std::process::Command;

use sapo::builtin::{self, BuiltinConfig};
use sapo::rl::demofile::{fingerprint, DemoFile, GapSource};

type R = Result<(), Box<dyn std::error::Error>>;

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("sapo-demos-test-{}-{name}", std::process::id()))
}

fn sapo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sapo"))
        .args(args)
        .output()
        .expect("the sapo binary runs")
}

fn demos(out: &Path, m: &str, threads: &str) -> std::process::Output {
    sapo(&[
        "demos",
        "--actuators",
        m,
        "--pairings",
        "14",
        "--generated",
        "6",
        "--seed",
        "3",
        "--threads",
        threads,
        "--out",
        out.to_str().expect("utf-8 temp path"),
    ])
}

fn train(file: &Path, m: &str) -> std::process::Output {
    train_with(file, m, &[]).0
}

/// A short `sapo train` run on `file` with `extra` arguments; its output and the sidecar text
/// (the agent files are removed).
fn train_with(file: &Path, m: &str, extra: &[&str]) -> (std::process::Output, Option<String>) {
    // Tests run in parallel: every run writes its own agent.
    static RUN: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let k = RUN.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let out = tmp(&format!("agent-{m}-{k}.safetensors"));
    let mut args = vec![
        "train",
        "--actuators",
        m,
        "--episodes",
        "6",
        "--hidden",
        "16",
        "--val-pairings",
        "8",
        "--pretrain-epochs",
        "2",
        "--warmup",
        "10",
        "--demos-file",
        file.to_str().expect("utf-8 temp path"),
    ];
    args.extend_from_slice(extra);
    args.extend(["--out", out.to_str().expect("utf-8 temp path")]);
    let o = sapo(&args);
    let side = sapo::rl::checkpoint::sidecar_path(&out);
    let meta = std::fs::read_to_string(&side).ok();
    let _ = std::fs::remove_file(&out);
    let _ = std::fs::remove_file(&side);
    (o, meta)
}

#[test]
fn the_file_holds_the_certified_optima_and_bad_files_are_refused() -> R {
    let inst = builtin::instance(&BuiltinConfig::default())?;
    let plant = inst.surrogate.plant()?;
    let (one, two) = (tmp("t1.demos"), tmp("t2.demos"));
    let o = demos(&one, "3", "1");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(demos(&two, "3", "2").status.success());
    // Same optima on one or two threads, byte for byte.
    assert_eq!(std::fs::read(&one)?, std::fs::read(&two)?);
    let file = DemoFile::load(&one)?;
    assert_eq!((file.actuators, file.mg_spec), (3, None));
    assert_eq!(file.fingerprint, fingerprint(&inst));
    assert_eq!(file.entries.len(), 20);
    let pairings = inst.training_pairings();
    let initial: Vec<f64> = pairings
        .iter()
        .map(|p| p.psi.iter().fold(0.0f64, |a, v| a.max(v.abs())))
        .collect();
    let mut generated = 0;
    for e in &file.entries {
        let psi = match &e.gap {
            GapSource::Pairing(name) => {
                &pairings
                    .iter()
                    .find(|p| &p.name == name)
                    .ok_or("unknown pairing")?
                    .psi
            }
            GapSource::Generated(psi) => {
                generated += 1;
                // Scaled to the initial MG of a real training pairing.
                let mg = psi.iter().fold(0.0f64, |a, v| a.max(v.abs()));
                assert!(initial.iter().any(|&i| (i - mg).abs() <= 1e-12 * i));
                psi
            }
        };
        let exact = sapo::exact::exact_count(&plant, psi, 3)?;
        assert_eq!(e.set, exact.set);
        assert!((e.mg - exact.mg).abs() <= 1e-12 * exact.mg.max(1e-300));
    }
    assert_eq!(generated, 6);

    // Training reuses it.
    let o = train(&one, "3");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(err.contains("optima from the demonstrations file"), "{err}");
    // Pre-training length: --pretrain-epochs 2 passes over the demonstration transitions at
    // the default batch of 64.
    let line = err
        .lines()
        .find(|l| l.contains("demonstration transitions in"))
        .ok_or("no demonstrations line")?;
    let num = |before: &str| -> Option<usize> {
        let head = line.split(before).next()?;
        head.split_whitespace().last()?.parse().ok()
    };
    let transitions = num(" demonstration transitions").ok_or("transitions")?;
    let updates = num(" updates").ok_or("updates")?;
    assert!(transitions > 0);
    assert_eq!(updates, (2 * transitions).div_ceil(64), "{line}");

    // Another M.
    let o = train(&one, "4");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is for M = 3, this run asks for M = 4"));
    // Other data: the same file with another fingerprint.
    let other = tmp("other.demos");
    DemoFile {
        fingerprint: file.fingerprint ^ 1,
        ..file.clone()
    }
    .save(&other)?;
    let o = train(&other, "3");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("made from other data"));
    // Truncated.
    let bytes = std::fs::read(&one)?;
    let cut = tmp("cut.demos");
    std::fs::write(&cut, &bytes[..bytes.len() - 100])?;
    let o = train(&cut, "3");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("truncated"));
    // Corrupted: one flipped bit in a generated gap.
    let mut bad = bytes.clone();
    let at = bad.len() - 40;
    bad[at] ^= 0x04;
    let corrupt = tmp("corrupt.demos");
    std::fs::write(&corrupt, &bad)?;
    let o = train(&corrupt, "3");
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("corrupted"));
    for p in [&one, &two, &other, &cut, &corrupt] {
        let _ = std::fs::remove_file(p);
    }
    Ok(())
}

/// The number before `what` in the first line of `err` that holds `what`.
fn number_before(err: &str, what: &str) -> Option<usize> {
    let line = err.lines().find(|l| l.contains(what))?;
    let head = line.split(what).next()?;
    head.split_whitespace().last()?.parse().ok()
}

#[test]
fn prefix_optima_join_the_demonstrations_of_a_count_mode_run() -> R {
    let (main, two, spec, same, four) = (
        tmp("p-main.demos"),
        tmp("p-two.demos"),
        tmp("p-spec.demos"),
        tmp("p-same.demos"),
        tmp("p-four.demos"),
    );
    assert!(demos(&main, "3", "2").status.success());
    assert!(demos(&two, "2", "2").status.success());
    assert!(demos(&same, "3", "2").status.success());
    assert!(demos(&four, "4", "2").status.success());
    let o = sapo(&[
        "demos",
        "--actuators",
        "3",
        "--mg-spec",
        "0.5",
        "--pairings",
        "14",
        "--seed",
        "3",
        "--out",
        spec.to_str().expect("utf-8 temp path"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let spec_file = DemoFile::load(&spec)?;
    assert_eq!(spec_file.mg_spec, Some(0.5));

    let run = |extra: &[&Path]| {
        let mut args = Vec::new();
        for p in extra {
            args.push("--prefix-demos-file");
            args.push(p.to_str().expect("utf-8 temp path"));
        }
        train_with(&main, "3", &args)
    };
    let (o, _) = run(&[]);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    let alone = number_before(&err, " demonstration transitions").ok_or("transitions")?;

    // Optima of M = 2 (14 pairings, 6 generated gaps) and the smallest sets meeting 0.5 with at
    // most 3 (14 pairings): every one outside the validation pairings adds its walks.
    let (o, meta) = run(&[&two, &spec]);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    let prefix = number_before(&err, " prefix optima from 2").ok_or("no prefix line")?;
    assert!((20..=34).contains(&prefix), "{err}");
    let with = number_before(&err, " demonstration transitions").ok_or("transitions")?;
    assert!(
        with > alone,
        "{with} transitions with the prefix files, {alone} without"
    );
    let meta: serde_json::Value = serde_json::from_str(&meta.ok_or("no sidecar")?)?;
    assert_eq!(meta["prefix_demos"].as_u64(), Some(prefix as u64));

    // Refused by name: a file for the run's own M (not a prefix), a file for a larger M, a
    // file of other data, a spec-mode run, and prefix targets without --demos-file.
    for bad in [&same, &four] {
        let (o, _) = run(&[bad]);
        assert_eq!(o.status.code(), Some(2));
        let err = String::from_utf8_lossy(&o.stderr);
        let named = format!("--prefix-demos-file {}", bad.display());
        assert!(
            err.contains(&named) && err.contains("prefix targets of M = 3"),
            "{err}"
        );
    }
    let other = tmp("p-other.demos");
    DemoFile {
        fingerprint: spec_file.fingerprint ^ 1,
        ..spec_file.clone()
    }
    .save(&other)?;
    let (o, _) = run(&[&two, &other]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!("--prefix-demos-file {}", other.display()))
            && err.contains("made from other data"),
        "{err}"
    );
    let o = sapo(&[
        "train",
        "--actuators",
        "3",
        "--mg-spec",
        "0.5",
        "--demos-file",
        spec.to_str().expect("utf-8 temp path"),
        "--prefix-demos-file",
        two.to_str().expect("utf-8 temp path"),
        "--out",
        tmp("never.safetensors").to_str().expect("utf-8 temp path"),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--prefix-demos-file"));
    let o = sapo(&[
        "train",
        "--actuators",
        "3",
        "--prefix-demos-file",
        two.to_str().expect("utf-8 temp path"),
        "--out",
        tmp("never.safetensors").to_str().expect("utf-8 temp path"),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--demos-file"));
    for p in [&main, &two, &spec, &same, &four, &other] {
        let _ = std::fs::remove_file(p);
    }
    Ok(())
}

#[test]
fn a_run_without_any_update_says_it_learned_nothing() {
    let out = tmp("nothing.safetensors");
    let o = sapo(&[
        "train",
        "--no-demos",
        "--actuators",
        "3",
        "--episodes",
        "4",
        "--hidden",
        "16",
        "--val-pairings",
        "8",
        "--warmup",
        "100000",
        "--out",
        out.to_str().expect("utf-8 temp path"),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("this run learned nothing: no gradient update"),
        "{err}"
    );
    let _ = std::fs::remove_file(&out);
    let _ = std::fs::remove_file(sapo::rl::checkpoint::sidecar_path(&out));
}
