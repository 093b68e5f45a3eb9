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
//! The STM32F4 image, with the M = 5 agent, in QEMU's `netduinoplus2`: `Info` and plans on
//! USART2 against the desktop controller, and the flash and RAM of both images with that
//! agent (the largest).
//!
//! The image carries the real data's surrogate and the trained M = 10 agent of `models/`
//! (exported as in `tests/tests/qemu_real.rs`). Needs the data set (`SAPO_DATA`, default
//! `../shared/data/lutz2024`), `qemu-system-arm` and the thumb target: without them the test
//! prints a notice and passes, unless `CI` is set.
#![allow(clippy::unwrap_used)]

use sapo::agent::{
    export_blob, plant_fingerprint, surrogate_blob, FloatNet, Rounding, CALIBRATION_STATES,
};
use sapo::link::Transport;
use sapo_core::clock::NoClock;
use sapo_core::controller::{Controller, ControllerMemory, Identity};
use sapo_core::model::blob::{parse_qnet_bound, parse_surrogate, weights_fingerprint, AlignedBlob};
use sapo_core::wire::msg::{InfoRequest, PlanRequest, Reply, Request, Search, Status, StopRule};
use sapo_tests::{
    build_firmware, build_images, fits_the_part, missing, root, sapo_binary, stack_headroom,
    NullBank, FIRMWARE_TOOLS,
};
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

/// The desktop controller on an image's blobs (the surrogate aligned in `store`, and the
/// weights): the same core code, bound as the image's.
fn desktop<'a>(
    store: &'a AlignedBlob,
    wb: &'a [u8],
    mem: &'a mut ControllerMemory,
) -> Controller<'a> {
    let sb = store.as_bytes();
    let sv = parse_surrogate(sb).unwrap();
    let (q, bound) = parse_qnet_bound(wb).unwrap();
    let id = Identity {
        version: (0, 1, 0),
        plant: sapo_core::model::blob::plant_fingerprint(sb).unwrap(),
        weights: weights_fingerprint(wb),
        weights_plant: bound,
    };
    Controller::new_bound(sv.plant().unwrap(), Some(q), mem, id).unwrap()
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
        return missing(FIRMWARE_TOOLS);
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
    let store = AlignedBlob::from_bytes(&sb);
    let mut mem = Box::new(ControllerMemory::new());
    let mut ctrl = desktop(&store, &wb, &mut mem);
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
    let uart_log = model.join("uart.log");
    let mut client =
        sapo::link::Client::qemu(&elf, Some(&uart_log), std::time::Duration::from_secs(60))
            .unwrap();
    let (rows, runs) = sim::fault_matrix_via(&mut client, s, &pairs, &base, 5e-4, true).unwrap();
    drop(client);
    // The stack over the whole matrix (plans, measures, re-plans) on UART0.
    let (used, size, headroom) = stack_headroom(&std::fs::read_to_string(&uart_log).unwrap());
    eprintln!(
        "UART mode, trained M = 10 agent, fault matrix ({} requests): stack peak {used} of {size} B, headroom {:.1} %",
        3 * runs.len(),
        100.0 * headroom
    );
    assert!(headroom >= 0.25, "stack peak {used} of {size} B");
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

/// A QEMU process stopped (and its folder removed) on drop.
struct Qemu(std::process::Child, PathBuf);

impl Drop for Qemu {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
        let _ = std::fs::remove_dir_all(&self.1);
    }
}

/// Both images with the largest model, the trained M = 5 agent (hidden 92, 108.9 KB of
/// weights) on the real surrogate, fit the part (flash: the ELF's allocated PROGBITS sections
/// <= 256 KiB; static RAM: .data, .bss <= 64 KiB); and the STM32F4 image boots in QEMU's
/// `netduinoplus2` (an STM32F405, no RCC: the clock set-up falls back to the HSI), serves on
/// USART2 (QEMU's second serial port, through `firmware/qemu-run.sh --board stm32f4`) and
/// answers `Info` and plans (the default search, M = 5 and a spec) as the desktop controller
/// does on the same blobs.
#[test]
fn the_stm32f4_image_serves_info_and_plans_on_usart2_in_netduinoplus2() {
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
    let net = FloatNet::load(&root().join("models/sapo-rl-m5.safetensors")).unwrap();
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
    let model = std::env::temp_dir().join(format!("sapo-stm32-model-{}", std::process::id()));
    std::fs::create_dir_all(&model).unwrap();
    std::fs::write(model.join("weights.bin"), &wb).unwrap();
    std::fs::write(model.join("surrogate.bin"), &sb).unwrap();
    let Some(elfs) = build_images(
        Some(&model),
        &root().join("target/thumbv7em-stm32f4"),
        &["stm32f4", "mps2_an386"],
    ) else {
        return missing(FIRMWARE_TOOLS);
    };
    for (elf, base) in elfs.iter().zip([0x0800_0000u32, 0]) {
        let name = elf.file_name().unwrap().to_string_lossy().into_owned();
        fits_the_part(
            elf,
            &format!("{name} with the M = 5 agent ({} B weights)", wb.len()),
        );
        // Linked for its board: the entry in the board's flash.
        let bytes = std::fs::read(elf).unwrap();
        let entry = u32::from_le_bytes([bytes[0x18], bytes[0x19], bytes[0x1a], bytes[0x1b]]);
        assert_eq!(entry & 0xFF00_0000, base, "entry {entry:#010x}");
    }

    // Boot it with USART2 on a unix socket.
    let dir = model.join("qemu");
    std::fs::create_dir_all(&dir).unwrap();
    let sock = dir.join("usart2.sock");
    let child = Command::new(root().join("firmware/qemu-run.sh"))
        .current_dir(root())
        .env("QEMU_TIMEOUT", "0")
        .args(["--board", "stm32f4", "--serial"])
        .arg(format!("unix:{},server=on,wait=off", sock.display()))
        .arg(&elfs[0])
        .stdin(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let qemu = Qemu(child, dir);
    let t0 = std::time::Instant::now();
    while !sock.exists() && t0.elapsed().as_secs() < 20 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // The USART drops what arrives before the image has enabled it (QEMU's model as the
    // chip; here the PLL's timeout comes first): the first request is retried until the
    // image answers, on a connection with a short timeout, then the session reconnects.
    let mut info = None;
    {
        let mut probe =
            sapo::link::Client::socket(&sock, std::time::Duration::from_secs(2)).unwrap();
        for _ in 0..15 {
            match probe.call(&Request::Info(InfoRequest { id: 7 })) {
                Ok(Reply::Info(i)) => {
                    info = Some(i);
                    break;
                }
                Ok(r) => panic!("{r:?}"),
                Err(e) => eprintln!("netduinoplus2: not answering yet ({e:#}), retrying"),
            }
        }
    }
    let info = info.expect("the STM32 image answers Info on USART2");
    let mut client =
        sapo::link::Client::socket(&sock, std::time::Duration::from_secs(120)).unwrap();
    eprintln!("netduinoplus2 USART2 info: {info:?}");
    assert_eq!((info.id, info.n, info.m), (7, 354, 18));
    assert_eq!(
        (info.plant, info.weights, info.weights_plant),
        (fp, weights_fingerprint(&wb), fp)
    );

    // The desktop controller on the same blobs, and three real test pairs with the default
    // search, at M = 5 and for the spec 0.03.
    let store = AlignedBlob::from_bytes(&sb);
    let mut mem = Box::new(ControllerMemory::new());
    let mut ctrl = desktop(&store, &wb, &mut mem);
    let c = sapo_core::plan::planner::PlannerConfig::SEARCH;
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    let mut n = 0;
    for (k, p) in pairs.iter().take(3).enumerate() {
        let psi: Vec<f32> = p.psi.iter().map(|&v| v as f32).collect();
        for stop in [StopRule::Count(5), StopRule::Spec { mg: 0.03, max: 18 }] {
            let req = PlanRequest::new(100 + n, stop, c.check_top, &psi)
                .unwrap()
                .with_search(Search::try_from(c).unwrap());
            n += 1;
            let got = match client.call(&Request::Plan(req.clone())).unwrap() {
                Reply::Plan(r) => r,
                r => panic!("{r:?}"),
            };
            let want = ctrl.handle_request(&req, &mut NullBank, &mut NoClock);
            assert_eq!(got.status, Status::Ok, "pair {k}");
            assert_eq!(
                got.chosen, want.chosen,
                "pair {k} {stop:?}: actuators differ"
            );
            assert_eq!(got.lp_solves, want.lp_solves, "pair {k} {stop:?}");
            let rel = (got.mg_after - want.mg_after).abs() / want.mg_after.max(1e-12);
            assert!(
                rel <= 1e-4,
                "pair {k}: MG {} vs {}",
                got.mg_after,
                want.mg_after
            );
            eprintln!(
                "netduinoplus2 USART2 plan {} ({stop:?}, {}): actuators {:?}, MG {:.6} (desktop {:.6}), {} LP solves",
                got.id, p.name, got.chosen, got.mg_after, want.mg_after, got.lp_solves
            );
        }
    }
    drop(client);
    drop(qemu);
    std::fs::remove_dir_all(&model).unwrap();
}
