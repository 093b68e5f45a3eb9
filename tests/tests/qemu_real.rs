//! Real test pairs through the real controller image in QEMU, checked against the same
//! controller on the desktop.
//!
//! The image is built with the surrogate fitted from the real data set and the trained M = 10
//! SAPO-RL agent committed in `models/` (delta features), quantised by the exporter
//! (`SAPO_AGENT=FILE.safetensors` picks another checkpoint), through
//! `SAPO_FIRMWARE_MODEL`, into its own target directory. All 30 real test pairs at M = 10 (the
//! plain policy) and three with the top-3 LP check go through `firmware/qemu-run.sh`; each
//! reply must equal the desktop controller's actuators, MG to 1e-4 relative and forces to 1e-3
//! lbf, and every episode must fit the budget by the image's instruction count (100 ms
//! at 168 MHz plain, 250 ms with the top-3 check).
//!
//! Needs the data set (`SAPO_DATA`, default `../shared/data/lutz2024`), `qemu-system-arm` and the
//! thumb target: without them the test prints a notice and passes, unless `CI` is set.
#![allow(clippy::unwrap_used)]

use sapo::quant::{export_blob, surrogate_blob, FloatNet, Rounding, CALIBRATION_STATES};
use sapo_core::blob::{parse_qnet, parse_surrogate};
use sapo_core::controller::{Controller, ControllerMemory, NoClock};
use sapo_core::msg::{PlanRequest, Status, StopRule};
use sapo_tests::{
    aligned, as_bytes, build_firmware, elf_sizes, episode_instructions, episode_ms, frames,
    missing, ms_at_168mhz, replies, root, NullBank,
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

#[test]
fn real_test_pairs_through_the_qemu_image_match_the_desktop_controller() {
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
    let agent = std::env::var_os("SAPO_AGENT")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("models/sapo-rl-m10.safetensors"));
    let net = FloatNet::load(&agent).unwrap();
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
    let model = std::env::temp_dir().join(format!("sapo-real-model-{}", std::process::id()));
    std::fs::create_dir_all(&model).unwrap();
    std::fs::write(model.join("weights.bin"), &wb).unwrap();
    std::fs::write(model.join("surrogate.bin"), &sb).unwrap();
    let Some(elf) = build_firmware(Some(&model), &root().join("target/thumbv7em-real")) else {
        return missing("a firmware build for thumbv7em-none-eabihf");
    };
    // The trained agent's image fits the part too (its weights are the largest model's).
    let (flash, ram) = elf_sizes(&std::fs::read(&elf).unwrap());
    eprintln!(
        "image with the trained agent ({} B weights): flash {flash} B ({:.1} KiB), static RAM {ram} B",
        wb.len(),
        flash as f64 / 1024.0
    );
    assert!(
        flash <= 256 * 1024 && ram <= 96 * 1024,
        "{flash} B flash, {ram} B RAM"
    );

    // Every test pair with the plain policy, then three of them with the top-3 LP check.
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    assert_eq!(pairs.len(), 30, "the data set's 30 test pairs");
    let mut reqs = Vec::new();
    for (i, p) in pairs.iter().chain(pairs.iter().take(3)).enumerate() {
        let psi: Vec<f32> = p.psi.iter().map(|&v| v as f32).collect();
        let top = if i >= pairs.len() { 3 } else { 1 };
        reqs.push(PlanRequest::new(300 + i as u32, StopRule::Count(10), top, &psi).unwrap());
    }
    let (req, rep) = (model.join("requests.bin"), model.join("replies.bin"));
    std::fs::write(&req, frames(&reqs, None)).unwrap();
    let out = Command::new(root().join("firmware/qemu-run.sh"))
        .current_dir(root())
        .arg(&elf)
        .arg(&req)
        .arg(&rep)
        .output()
        .unwrap();
    let console = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "QEMU run failed: {console}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got = replies(&std::fs::read(&rep).unwrap());
    assert_eq!(got.len(), reqs.len());

    let sv_store = aligned(&sb);
    let sv = parse_surrogate(as_bytes(&sv_store, sb.len())).unwrap();
    let plant = sv.plant().unwrap();
    let q = parse_qnet(&wb).unwrap();
    let mut mem = Box::new(ControllerMemory::new());
    let mut ctrl = Controller::new(plant, Some(q), &mut mem).unwrap();
    for (g, r) in got.iter().zip(&reqs) {
        let w = ctrl.handle_request(r, &mut NullBank, &mut NoClock);
        assert_eq!(g.status, Status::Ok, "request {}", g.id);
        assert_eq!((g.id, g.status), (w.id, w.status));
        assert_eq!(g.chosen, w.chosen, "request {}: actuators differ", g.id);
        let rel = (g.mg_after - w.mg_after).abs() / w.mg_after.max(1e-12);
        assert!(
            rel <= 1e-4,
            "request {}: MG {} (QEMU) vs {} (desktop)",
            g.id,
            g.mg_after,
            w.mg_after
        );
        for (a, b) in g.forces.iter().zip(&w.forces) {
            assert!((a - b).abs() <= 1e-3, "request {}: force {a} vs {b}", g.id);
        }
    }
    // The instruction-count estimate per episode (168 MHz at one instruction per cycle),
    // in request order: the budgets are 100 ms plain and 250 ms with the top-3 check.
    let ms: Vec<f64> = episode_instructions(&console)
        .into_iter()
        .map(ms_at_168mhz)
        .collect();
    assert_eq!(
        ms.len(),
        reqs.len(),
        "one episode line per request:\n{console}"
    );
    let (plain, top3) = ms.split_at(pairs.len());
    let stats = |v: &[f64]| {
        let mut s = v.to_vec();
        s.sort_by(f64::total_cmp);
        (s[0], s[s.len() / 2], s[s.len() - 1])
    };
    let (lo, med, hi) = stats(plain);
    eprintln!("episode at M = 10, {} pairs: min {lo:.1} ms, median {med:.1} ms, max {hi:.1} ms at 168 MHz", plain.len());
    // The firmware's split of each plain episode: "policy P ms, LP and state L ms".
    let split = |key| -> Vec<f64> {
        episode_ms(&console, key)
            .into_iter()
            .take(pairs.len())
            .collect()
    };
    let (pol, lp) = (split("policy "), split("LP and state "));
    if pol.len() == plain.len() && lp.len() == plain.len() {
        let (p0, _, p1) = stats(&pol);
        let (l0, _, l1) = stats(&lp);
        eprintln!("  of which policy {p0:.1}-{p1:.1} ms, LP and state {l0:.1}-{l1:.1} ms");
    }
    let (lo3, med3, hi3) = stats(top3);
    eprintln!(
        "with the top-3 check, {} pairs: min {lo3:.1} ms, median {med3:.1} ms, max {hi3:.1} ms",
        top3.len()
    );
    assert!(
        hi <= 100.0,
        "an M = 10 episode took {hi:.1} ms at 168 MHz (budget 100)"
    );
    assert!(
        hi3 <= 250.0,
        "a top-3 episode took {hi3:.1} ms at 168 MHz (budget 250)"
    );
    std::fs::remove_dir_all(&model).unwrap();
}
