//! `sapo controller` against the controller image in QEMU, over the image's emulated UART
//! (CMSDK UART0 of `mps2-an386` on a unix socket): `info`, then `plan` for all 30 real test
//! pairs at M = 10, checked against the same controller on the desktop (same actuators in the
//! same order, MG to 1e-4 relative); the fault matrix in closed loop over the UART (30 pairs
//! x {clean, noise, one dead actuator, one stuck}: detection, false alarms, MG after the
//! re-plan against the exact optimum without the faulty actuator), equal to the desktop's;
//! and an image whose weights are bound to another
//! surrogate, which refuses to boot a controller (every actuator at zero, every request
//! answered `NoModel`).
//!
//! The image carries the real data's surrogate and the trained M = 10 agent of `models/`
//! (exported as in `tests/tests/qemu_real.rs`). Needs the data set (`SAPO_DATA`, default
//! `../shared/data/lutz2024`), `qemu-system-arm` and the thumb target: without them the test
//! prints a notice and passes, unless `CI` is set.
#![allow(clippy::unwrap_used)]

use sapo::agent::{
    export_blob, plant_fingerprint, surrogate_blob, FloatNet, Rounding, CALIBRATION_STATES,
};
use sapo_core::clock::NoClock;
use sapo_core::controller::{Controller, ControllerMemory, Identity};
use sapo_core::model::blob::{parse_qnet_bound, parse_surrogate, weights_fingerprint};
use sapo_core::wire::msg::{PlanRequest, Status, StopRule};
use sapo_tests::{aligned, as_bytes, build_firmware, missing, root, sapo_binary, NullBank};
use std::path::PathBuf;
use std::process::Command;

fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("SAPO_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared/data/lutz2024"));
    if dir.join("pairs.csv").is_file() {
        Some(dir)
    } else {
        missing(&format!("the real data set at {}", dir.display()));
        None
    }
}

fn run(cmd: &mut Command) -> (Option<i32>, String, String) {
    let out = cmd.output().unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn sapo_controller_over_the_emulated_uart_matches_the_desktop_controller() {
    let Some(data) = data_dir() else { return };
    if Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_err()
    {
        return missing("qemu-system-arm");
    }
    let inst = sapo::data::load_dataset(&data, None).unwrap();
    let s = &inst.surrogate;
    let net = FloatNet::load(&root().join("models/sapo-rl-m10.safetensors")).unwrap();
    let wb = export_blob(
        &net,
        s,
        &inst.training_pairings(),
        CALIBRATION_STATES,
        Rounding::default(),
    )
    .unwrap()
    .blob;
    let sb = surrogate_blob(s).unwrap();
    let fp = plant_fingerprint(s).unwrap();
    let model = std::env::temp_dir().join(format!("sapo-ctl-model-{}", std::process::id()));
    std::fs::create_dir_all(&model).unwrap();
    std::fs::write(model.join("weights.bin"), &wb).unwrap();
    std::fs::write(model.join("surrogate.bin"), &sb).unwrap();
    let tdir = root().join("target/thumbv7em-controller");
    let Some(elf) = build_firmware(Some(&model), &tdir) else {
        return missing("a firmware build for thumbv7em-none-eabihf");
    };
    let sapo = sapo_binary();

    // info: the plant and the model's fingerprints as the image reports them.
    let (code, out, err) = run(Command::new(&sapo)
        .args(["controller", "--qemu", "--image"])
        .arg(&elf)
        .arg("info"));
    assert_eq!(code, Some(0), "{err}");
    eprintln!("sapo controller --qemu info:\n{out}");
    assert!(out.contains("plant     n = 354, m = 18"), "{out}");
    assert!(
        out.contains("int8 Q-network, features paper+duals"),
        "{out}"
    );
    assert!(
        out.contains(&format!("plant fingerprint   {fp:016x}")),
        "{out}"
    );
    assert!(
        out.contains(&format!("weights bound to    {fp:016x}")),
        "{out}"
    );
    assert!(
        out.contains(&format!(
            "weights fingerprint {:016x}",
            weights_fingerprint(&wb)
        )),
        "{out}"
    );

    // plan: all 30 real test pairs over the UART, as `sapo eval` prints and writes them.
    let json = model.join("plan.json");
    let (code, out, err) = run(Command::new(&sapo)
        .args(["controller", "--qemu", "--image"])
        .arg(&elf)
        .args(["plan", "--data"])
        .arg(&data)
        .arg("--pairs")
        .arg(data.join("pairs.csv"))
        .args(["--split", "test", "-M", "10", "--json"])
        .arg(&json));
    assert_eq!(code, Some(0), "{err}");
    eprintln!("{}", out.lines().last().unwrap_or_default());
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = report["pairs"].as_array().unwrap();
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    assert_eq!(rows.len(), 30);
    assert_eq!(pairs.len(), 30);

    // The desktop controller: the same core code on the same blobs.
    let store = aligned(&sb);
    let sv = parse_surrogate(as_bytes(&store, sb.len())).unwrap();
    let (q, bound) = parse_qnet_bound(&wb).unwrap();
    let id = Identity {
        version: (0, 1, 0),
        plant: fp,
        weights: weights_fingerprint(&wb),
        weights_plant: bound,
    };
    let mut mem = Box::new(ControllerMemory::new());
    let mut ctrl = Controller::new_bound(sv.plant().unwrap(), Some(q), &mut mem, id).unwrap();
    let mut same = 0;
    for (k, (row, p)) in rows.iter().zip(&pairs).enumerate() {
        assert_eq!(row["name"].as_str().unwrap(), p.name);
        let psi: Vec<f32> = p.psi.iter().map(|&v| v as f32).collect();
        let req = PlanRequest::new(k as u32 + 1, StopRule::Count(10), 1, &psi).unwrap();
        let w = ctrl.handle_request(&req, &mut NullBank, &mut NoClock);
        assert_eq!(w.status, Status::Ok);
        let got: Vec<u8> = row["actuators"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u8)
            .collect();
        assert_eq!(got, w.chosen.as_slice(), "{}: actuators differ", p.name);
        let mut f = vec![0.0; s.m];
        for (&e, &v) in w.chosen.iter().zip(&w.forces) {
            f[e as usize] = v as f64;
        }
        let mg_desktop = sapo::problem::Metrics::of(&s.apply(&p.psi, &f)).mg;
        let mg_uart = row["mg"].as_f64().unwrap();
        let rel = (mg_uart - mg_desktop).abs() / mg_desktop.max(1e-12);
        assert!(
            rel <= 1e-4,
            "{}: MG {mg_uart} over the UART vs {mg_desktop} on the desktop",
            p.name
        );
        same += 1;
    }
    eprintln!(
        "{same}/30 real test pairs: same actuators and MG (1e-4) over the emulated UART as the desktop controller; mean MG {:.6}",
        report["mean"]["mg"].as_f64().unwrap()
    );

    // The fault matrix through the image's UART (the closed loop: plan, the plant delivers
    // with the fault, measure, re-plan), against the same matrix with the controller on the
    // desktop: the same flags and re-plans, the same MG.
    let base = sim::SimConfig::default(); // M = 10, plain policy
    let mut client =
        sapo::link::Client::qemu(&elf, None, std::time::Duration::from_secs(60)).unwrap();
    let (rows, runs) = sim::fault_matrix_via(&mut client, s, &pairs, &base, 5e-4, true).unwrap();
    drop(client);
    let (want_rows, want_runs) =
        sim::fault_matrix(s, Some(&wb), &pairs, &base, 5e-4, false).unwrap();
    eprintln!("fault matrix over the emulated UART (30 real test pairs, M = 10, trained agent):");
    eprintln!(
        "case   runs detected false-alarms   MG open  MG re-plan  MG exact w/o the faulty actuator"
    );
    for r in &rows {
        eprintln!(
            "{:<6} {:>4} {:>8} {:>12} {:>9.5} {:>11.5} {:>9}",
            r.case,
            r.runs,
            r.detected,
            r.false_alarms,
            r.mean_mg_open,
            r.mean_mg_closed,
            r.mean_mg_exact.map_or("-".into(), |v| format!("{v:.5}"))
        );
    }
    assert_eq!(runs.len(), want_runs.len());
    for (g, w) in runs.iter().zip(&want_runs) {
        assert_eq!(
            (&g.actuators, &g.flagged, &g.replan),
            (&w.actuators, &w.flagged, &w.replan)
        );
        assert!((g.mg_closed - w.mg_closed).abs() <= 1e-4 * w.mg_closed.max(1e-12));
    }
    for (g, w) in rows.iter().zip(&want_rows) {
        assert_eq!(
            (g.runs, g.detected, g.false_alarms),
            (w.runs, w.detected, w.false_alarms)
        );
    }
    let by = |c: &str| rows.iter().find(|r| r.case == c).unwrap();
    assert_eq!((by("clean").false_alarms, by("noise").false_alarms), (0, 0));
    for c in ["dead", "stuck"] {
        let r = by(c);
        assert_eq!((r.runs, r.detected, r.false_alarms), (30, 30, 0), "{r:?}");
        assert!(r.mean_mg_closed < 0.1 * r.mean_mg_open, "{r:?}");
        assert!(r.mean_mg_exact.unwrap() <= r.mean_mg_closed, "{r:?}");
    }

    // Weights bound to another surrogate (the committed built-in ones) beside the real
    // surrogate: the image refuses to make a controller and keeps every actuator at zero.
    std::fs::copy(
        root().join("firmware/model/weights.bin"),
        model.join("weights.bin"),
    )
    .unwrap();
    let builtin = sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap();
    let other = plant_fingerprint(&builtin.surrogate).unwrap();
    let elf = build_firmware(Some(&model), &tdir).unwrap();
    let (code, out, _) = run(Command::new(root().join("firmware/qemu-run.sh"))
        .current_dir(root())
        .arg(&elf));
    assert_ne!(code, Some(0), "the image booted a mismatched model:\n{out}");
    assert!(
        out.contains(&format!(
            "controller: weights exported for plant {other:016x}, surrogate is plant {fp:016x}"
        )),
        "{out}"
    );
    assert!(out.contains("every actuator at zero force"), "{out}");
    // Over the UART it answers, but with no model.
    let (code, _, err) = run(Command::new(&sapo)
        .args(["controller", "--qemu", "--image"])
        .arg(&elf)
        .arg("info"));
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("no model"), "{err}");
    std::fs::remove_dir_all(&model).unwrap();
}

/// The STM32F407 image (USART2 link, no semihosting) with the largest model, the trained
/// M = 10 agent on the real surrogate, fits the budget: flash (vector table, code, read-only
/// data: the ELF's allocated PROGBITS sections) <= 256 KiB, static RAM (.data, .bss) <= 96 KiB.
#[test]
fn the_stm32f407_image_fits_flash_and_ram() {
    let Some(data) = data_dir() else { return };
    let inst = sapo::data::load_dataset(&data, None).unwrap();
    let s = &inst.surrogate;
    let net = FloatNet::load(&root().join("models/sapo-rl-m10.safetensors")).unwrap();
    let wb = export_blob(
        &net,
        s,
        &inst.training_pairings(),
        CALIBRATION_STATES,
        Rounding::default(),
    )
    .unwrap()
    .blob;
    let model = std::env::temp_dir().join(format!("sapo-stm32-model-{}", std::process::id()));
    std::fs::create_dir_all(&model).unwrap();
    std::fs::write(model.join("weights.bin"), &wb).unwrap();
    std::fs::write(model.join("surrogate.bin"), surrogate_blob(s).unwrap()).unwrap();
    let Some(elf) = sapo_tests::build_firmware_with(
        Some(&model),
        &root().join("target/thumbv7em-stm32f407"),
        &["--features", "stm32f407"],
    ) else {
        return missing("a firmware build for thumbv7em-none-eabihf");
    };
    let bytes = std::fs::read(&elf).unwrap();
    let (flash, ram) = sapo_tests::elf_sizes(&bytes);
    eprintln!(
        "STM32F407 image with the trained agent: flash {flash} B ({:.1} KiB), static RAM {ram} B ({:.1} KiB)",
        flash as f64 / 1024.0,
        ram as f64 / 1024.0
    );
    assert!(
        flash <= 256 * 1024 && ram <= 96 * 1024,
        "{flash} B flash, {ram} B RAM"
    );
    // Linked for the chip: the vector table at the start of its flash (0x08000000).
    let entry = u32::from_le_bytes([bytes[0x18], bytes[0x19], bytes[0x1a], bytes[0x1b]]);
    assert_eq!(entry & 0xFF00_0000, 0x0800_0000, "entry {entry:#010x}");
    std::fs::remove_dir_all(&model).unwrap();
}
