//! `sapo train`'s one-command recipe on the built-in model (at a small scale): it builds the
//! demonstrations files it needs into the cache and reuses them, records them in the sidecar,
//! gives the same checkpoint bytes for the same command, and refuses bad settings and
//! unwritable outputs before any work. Also `sapo demos`'s output folder and the generator at
//! tiny Dirichlet concentrations, and the help texts' defaults.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

type R = Result<(), Box<dyn std::error::Error>>;

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("sapo-recipe-test-{}-{name}", std::process::id()))
}

fn sapo(args: &[&str]) -> (Option<i32>, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_sapo"))
        .args(args)
        .output()
        .expect("the sapo binary runs");
    (
        o.status.code(),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 temp path")
}

/// The recipe at a small scale: 40 pairings, 8 generated gaps (4 in the prefix files).
const SMALL: [&str; 18] = [
    "-M",
    "3",
    "--demo-pairings",
    "40",
    "--generated",
    "8",
    "--prefix-generated",
    "4",
    "--episodes",
    "12",
    "--eval-every",
    "6",
    "--val-pairings",
    "10",
    "--hidden",
    "16",
    "--warmup",
    "20",
];

fn files_in(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .map(|r| {
            r.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

#[test]
fn the_recipe_builds_its_files_once_and_the_same_command_gives_the_same_bytes() -> R {
    let dir = tmp("cache");
    let _ = std::fs::remove_dir_all(&dir);
    // The output folder does not exist yet: it is made first (on main the run trained to the
    // end and then failed to write).
    let (a, b) = (dir.join("new/a.safetensors"), dir.join("new/b.safetensors"));
    let curves = dir.join("other/new/a.csv");
    let run = |out: &Path, extra: &[&str]| {
        let mut args = vec!["train"];
        args.extend(SMALL);
        args.extend(extra);
        args.extend(["--out", s(out)]);
        sapo(&args)
    };
    let (code, out, err) = run(&a, &["--curves", s(&curves)]);
    assert_eq!(code, Some(0), "{err}");
    assert!(out.contains("demonstrations built"), "{out}");
    assert!(curves.is_file());
    // Beside the output: the M = 3 optima, the prefix optima of 2 and 1 and of spec 0.03.
    let cached: Vec<String> = files_in(&dir.join("new"))
        .into_iter()
        .filter(|f| f.ends_with(".demos"))
        .collect();
    assert_eq!(cached.len(), 4, "{cached:?}");
    for part in [
        "-M3-p40-g8-",
        "-M2-p40-g4-",
        "-M1-p40-g4-",
        "-M3-spec0.03-p40-g4-",
    ] {
        assert!(
            cached.iter().any(|f| f.contains(part)),
            "{part}: {cached:?}"
        );
    }
    assert_eq!(err.matches("built ").count(), 4, "{err}");
    // The same command again: the files are reused and the checkpoint is the same, byte for
    // byte (its header leaves the timings out; the sidecar has them).
    let (code, _, err) = run(&b, &[]);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(err.matches("reusing ").count(), 4, "{err}");
    assert_eq!(err.matches("built ").count(), 0, "{err}");
    assert!(
        std::fs::read(&a)? == std::fs::read(&b)?,
        "the same command wrote other checkpoint bytes"
    );
    // The sidecar records what was used.
    let side: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(
        sapo::rl::checkpoint::sidecar_path(&a),
    )?)?;
    let files = side["demo_files"].as_array().ok_or("no demo_files")?;
    assert_eq!(files.len(), 4);
    assert_eq!(files[0]["role"], "main");
    assert_eq!(files[0]["built"], true);
    assert_eq!(files[0]["spec"]["generated"], 8);
    assert_eq!(side["hyper"]["select_spec"], 0.03);
    assert_eq!(side["hyper"]["hidden"], 16);
    assert_eq!(side["plant"].as_str().map(str::len), Some(16));
    let side_b: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(
        sapo::rl::checkpoint::sidecar_path(&b),
    )?)?;
    assert_eq!(side_b["demo_files"][0]["built"], false);
    // A cache elsewhere, and without a width the widest network within the budgets.
    let c = dir.join("c.safetensors");
    let elsewhere = dir.join("elsewhere");
    let mut args = vec!["train"];
    args.extend(&SMALL[..14]);
    args.extend(["--prefix-actuators", "none", "--spec", "none"]);
    args.extend(["--cache", s(&elsewhere), "--out", s(&c)]);
    let (code, _, err) = sapo(&args);
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(files_in(&elsewhere).len(), 1);
    let side: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(
        sapo::rl::checkpoint::sidecar_path(&c),
    )?)?;
    assert_eq!(
        side["hyper"]["hidden"], 95,
        "delta-duals on n = 354, m = 18"
    );
    assert_eq!(side["hyper"]["select_spec"], serde_json::Value::Null);
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[test]
fn bad_settings_and_unwritable_outputs_are_refused_before_any_work() -> R {
    let dir = tmp("refused");
    let _ = std::fs::remove_dir_all(&dir);
    let cache = dir.join("cache");
    let out = dir.join("a.safetensors");
    // On main `--margin nan` (or inf, `--margin-weight nan`) trained and wrote a sidecar that
    // eval and export then refused, `--margin-weight inf` failed mid-run, `--margin=-1` was
    // accepted.
    for bad in [
        "--margin=nan",
        "--margin=inf",
        "--margin=-1",
        "--margin-weight=nan",
        "--margin-weight=inf",
        "--margin-weight=-1",
        "--rank-temperature=0",
    ] {
        let t0 = Instant::now();
        let mut args = vec!["train"];
        args.extend(SMALL);
        args.extend([bad, "--cache", s(&cache), "--out", s(&out)]);
        let (code, _, err) = sapo(&args);
        assert_eq!(code, Some(2), "{bad}: {err}");
        let name = bad.split('=').next().unwrap_or(bad);
        assert!(err.contains(name), "{bad}: {err}");
        assert!(
            files_in(&cache).is_empty(),
            "{bad}: demonstrations were built"
        );
        assert!(t0.elapsed().as_secs_f64() < 20.0, "{bad}: refused late");
        assert!(!out.exists());
    }
    // An output that cannot be written: refused before the demonstrations are built.
    for (opt, path) in [
        ("--out", "/proc/sapo-nowhere/a.safetensors"),
        ("--curves", "/proc/sapo-nowhere/a.csv"),
    ] {
        let mut args = vec!["train"];
        args.extend(SMALL);
        args.extend(["--cache", s(&cache)]);
        if opt == "--out" {
            args.extend(["--out", path]);
        } else {
            args.extend(["--out", s(&out), "--curves", path]);
        }
        let (code, _, err) = sapo(&args);
        assert_eq!(code, Some(2), "{opt}: {err}");
        assert!(err.contains(opt) && err.contains("sapo-nowhere"), "{err}");
        assert!(
            files_in(&cache).is_empty(),
            "{opt}: demonstrations were built"
        );
    }
    // `sapo demos --out` into a new folder, and an unwritable one refused before the solves.
    let demos = dir.join("new/folder/x.demos");
    let (code, _, err) = sapo(&[
        "demos",
        "-M",
        "3",
        "--pairings",
        "4",
        "--out",
        s(&demos),
        "--quiet",
    ]);
    assert_eq!(code, Some(0), "{err}");
    assert!(demos.is_file());
    let t0 = Instant::now();
    let (code, _, err) = sapo(&[
        "demos",
        "-M",
        "5",
        "--out",
        "/proc/sapo-nowhere/x.demos",
        "--quiet",
    ]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--out /proc/sapo-nowhere/x.demos"), "{err}");
    assert!(
        t0.elapsed().as_secs_f64() < 20.0,
        "the 1640 optima were solved first"
    );
    let _ = std::fs::remove_dir_all(&dir);
    Ok(())
}

#[test]
fn demos_with_a_tiny_concentration_terminates() -> R {
    // On main `--gen-alpha 1e-300` looped for ever with no output.
    let out = tmp("alpha.demos");
    let (code, out_text, err) = sapo(&[
        "demos",
        "-M",
        "5",
        "--pairings",
        "2",
        "--generated",
        "2",
        "--gen-alpha",
        "1e-300",
        "--out",
        s(&out),
        "--quiet",
    ]);
    assert_eq!(code, Some(0), "{err}");
    assert!(
        out_text.contains("4 optima (2 pairings, 2 generated)"),
        "{out_text}"
    );
    let _ = std::fs::remove_file(&out);
    Ok(())
}

#[test]
fn the_help_shows_the_defaults_people_use() {
    // On main `train` defaulted to the paper's features, no demonstrations and 5000 episodes,
    // `--seed` to 0 in `train` and `demos` and 1 elsewhere, and `demos --pairings` showed
    // 18446744073709551615.
    let help = |sub: &[&str]| {
        let mut a = sub.to_vec();
        a.push("--help");
        sapo(&a).1
    };
    let train = help(&["train"]);
    for want in [
        "[default: 1500]",
        "[default: delta-duals]",
        "[default: 200]",
        "[default: 0.03]",
        "[default: 0.2]",
        "--no-demos",
        "--cache <DIR>",
    ] {
        assert!(train.contains(want), "train --help lacks {want}");
    }
    let demos = help(&["demos"]);
    assert!(!demos.contains("18446744073709551615"), "{demos}");
    for sub in [
        &["train"][..],
        &["demos"],
        &["demo"],
        &["compare"],
        &["bench", "lp-campaign"],
    ] {
        let h = help(sub);
        if let Some(at) = h.find("--seed") {
            let tail = &h[at..];
            let end = tail.find("\n  -").unwrap_or(tail.len());
            assert!(
                tail[..end].contains("[default: 1]"),
                "{sub:?}: {}",
                &tail[..end]
            );
        }
    }
}
