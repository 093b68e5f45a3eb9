//! `sapo compare` end to end on the built-in model (PPO side; the SAPO-RL side needs minutes):
//! the table, the JSON, the curve, the figures and the checkpoint agree with each other, and
//! bad options exit with code 2.
#![allow(clippy::unwrap_used)]

use sapo::ppo::{self, PpoAgent};
use sapo::Split;
use std::path::{Path, PathBuf};
use std::process::Command;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("sapo-compare-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sapo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_sapo"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn ppo_only_compare_writes_a_consistent_table_curve_and_figures() {
    let dir = scratch("ok");
    let out = sapo(&[
        "compare",
        "--budget-secs",
        "4",
        "--methods",
        "ppo",
        "--seed",
        "3",
        "--eval-every-secs",
        "1",
        "--out-dir",
        dir.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The settings line is progress: on standard error (results, the files written, on stdout).
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("budget 4 s (wall-clock time) per method"),
        "{stderr}"
    );
    assert!(stdout.contains("compare.csv"), "{stdout}");

    let table = std::fs::read_to_string(dir.join("compare.csv")).unwrap();
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 2, "{table}");
    assert!(lines[0].starts_with("method,train_wall_s,episodes,steps,test_pairs,test_mg,test_rmsg"));
    let row: Vec<&str> = lines[1].split(',').collect();
    assert_eq!(row[0], "ppo");
    let wall: f64 = row[1].parse().unwrap();
    assert!((3.9..6.0).contains(&wall), "training time {wall}");
    assert_eq!(row[4], "30");
    let (test_mg, test_rmsg): (f64, f64) = (row[5].parse().unwrap(), row[6].parse().unwrap());

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("compare.json")).unwrap()).unwrap();
    assert_eq!(json["budget_secs"], 4.0);
    assert_eq!(json["training_pairings"], 41 * 40);
    assert_eq!(json["methods"][0]["method"], "ppo");
    assert_eq!(json["test_pairs"].as_array().unwrap().len(), 30);
    assert_eq!(json["ppo_config"]["n_actuators"], 10);

    // The checkpoint reproduces the table exactly.
    let agent = PpoAgent::load(&dir.join("ppo.safetensors")).unwrap();
    let inst = sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap();
    let res = ppo::eval_pairs(&agent, &inst, &inst.pairs_of(Some(Split::Test))).unwrap();
    let (mg, rmsg) = ppo::mean_metrics(&res);
    assert!((mg - test_mg).abs() < 1e-12 && (rmsg - test_rmsg).abs() < 1e-12);
    let test = inst.pairs_of(Some(Split::Test));
    let initial = test
        .iter()
        .map(|p| sapo::Metrics::of(&p.psi).rmsg)
        .sum::<f64>()
        / 30.0;
    // A wall-clock budget trains fewer episodes on a loaded machine (0.60 x initial on an idle
    // one, 0.64 x with ten jobs on two cores): the figure asserted is that the trained policy
    // closes a real part of the gap, not how much 4 s buys.
    assert!(rmsg < 0.8 * initial, "test RMSG {rmsg} from {initial}");

    // Curve: start, about one point per second of training, end; readable by the plotter.
    let curve = sapo::plot::curves::Run::read_csv("PPO", &dir.join("curve_ppo.csv")).unwrap();
    assert!(curve.rows.len() >= 4, "{} points", curve.rows.len());
    assert_eq!(curve.rows[0].episode, 0.0);
    assert!(curve.rows.windows(2).all(|w| w[1].wall_s >= w[0].wall_s));
    for f in [
        "curves_test.png",
        "curves_test.svg",
        "curves_train.png",
        "curves_train.svg",
    ] {
        assert!(std::fs::metadata(dir.join(f)).unwrap().len() > 1000, "{f}");
    }
    std::fs::remove_dir_all(&dir).ok();
}

fn exit_code(args: &[&str], dir: &Path) -> Option<i32> {
    let mut a = args.to_vec();
    a.extend(["--methods", "ppo", "--out-dir", dir.to_str().unwrap()]);
    sapo(&a).status.code()
}

#[test]
fn bad_options_exit_with_code_2() {
    let dir = scratch("bad");
    assert_eq!(exit_code(&["compare", "--budget-secs", "0"], &dir), Some(2));
    assert_eq!(
        exit_code(
            &["compare", "--budget-secs", "1", "--actuators", "19"],
            &dir
        ),
        Some(2)
    );
    let cfg = dir.join("ppo.json");
    std::fs::write(&cfg, r#"{"learning_rate": 1e-3}"#).unwrap();
    assert_eq!(
        exit_code(
            &[
                "compare",
                "--budget-secs",
                "1",
                "--ppo-config",
                cfg.to_str().unwrap()
            ],
            &dir
        ),
        Some(2)
    );
    std::fs::write(&cfg, r#"{"lr": -1.0}"#).unwrap();
    assert_eq!(
        exit_code(
            &[
                "compare",
                "--budget-secs",
                "1",
                "--ppo-config",
                cfg.to_str().unwrap()
            ],
            &dir
        ),
        Some(2)
    );
    std::fs::remove_dir_all(&dir).ok();
}
