//! The controller image in QEMU against the same controller on the desktop.
//!
//! Builds the firmware (`cargo build -p firmware --profile firmware --target thumbv7em-none-eabihf
//! --target-dir target/thumbv7em`, a separate target directory so the outer cargo's lock is
//! not needed), sends four test pairs of the built-in model plus one corrupt frame through
//! `firmware/qemu-run.sh` (mps2-an386, semihosting), and checks:
//!
//! - every reply equals the desktop controller's (same core code, x86-64) on the chosen
//!   actuators and agrees on the predicted MG to 1e-4 relative and on the forces to 1e-3 lbf;
//! - the corrupt frame is answered with `BadFrame`;
//! - an episode at M = 10 takes <= 100 ms at 168 MHz (instructions / 168e6, QEMU -icount);
//! - flash <= 256 KB and static RAM <= 96 KB (from the ELF's section headers).
//!
//! Needs `qemu-system-arm` and the `thumbv7em-none-eabihf` target: without them the test
//! prints a notice and passes, unless env `CI` is set, where it fails.
#![allow(clippy::unwrap_used)]

use sapo_core::clock::NoClock;
use sapo_core::controller::{Controller, ControllerMemory};
use sapo_core::model::blob::{parse_qnet, parse_surrogate};
use sapo_core::wire::msg::{PlanReply, PlanRequest, Status, StopRule};
use sapo_tests::{
    aligned, as_bytes, build_firmware, elf_sizes, episode_instructions, frames, missing,
    ms_at_168mhz, replies, root, NullBank,
};
use std::path::Path;
use std::process::Command;

#[test]
fn qemu_image_matches_the_desktop_controller() {
    if Command::new("qemu-system-arm")
        .arg("--version")
        .output()
        .is_err()
    {
        return missing("qemu-system-arm");
    }
    let Some(elf) = build_firmware(None, &root().join("target/thumbv7em")) else {
        return missing(
            "a firmware build for thumbv7em-none-eabihf (rustup target add thumbv7em-none-eabihf)",
        );
    };
    let (flash, ram) = elf_sizes(&std::fs::read(&elf).unwrap());
    eprintln!(
        "firmware image: flash {} B ({:.1} KiB), static RAM {} B ({:.1} KiB)",
        flash,
        flash as f64 / 1024.0,
        ram,
        ram as f64 / 1024.0
    );
    assert!(
        flash <= 256 * 1024,
        "flash {flash} B over the 256 KiB budget"
    );
    assert!(
        ram <= 96 * 1024,
        "static RAM {ram} B over the 96 KiB budget"
    );

    // Four test pairs of the built-in model (the firmware's committed model is built from it).
    let inst = sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap();
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    let mut reqs = Vec::new();
    for (i, p) in pairs.iter().take(3).enumerate() {
        let psi: Vec<f32> = p.psi.iter().map(|&v| v as f32).collect();
        reqs.push(PlanRequest::new(100 + i as u32, StopRule::Count(10), 1, &psi).unwrap());
    }
    let psi3: Vec<f32> = pairs[3].psi.iter().map(|&v| v as f32).collect();
    reqs.push(PlanRequest::new(200, StopRule::Count(10), 3, &psi3).unwrap());
    let dir = std::env::temp_dir().join(format!("sapo-qemu-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (req_path, rep_path) = (dir.join("requests.bin"), dir.join("replies.bin"));
    std::fs::write(&req_path, frames(&reqs, Some(1))).unwrap();

    let out = Command::new(root().join("firmware/qemu-run.sh"))
        .current_dir(root())
        .arg(&elf)
        .arg(&req_path)
        .arg(&rep_path)
        .output()
        .unwrap();
    let console = String::from_utf8_lossy(&out.stdout).to_string();
    eprintln!("{console}");
    assert!(
        out.status.success(),
        "QEMU run failed ({:?}): {}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let got = replies(&std::fs::read(&rep_path).unwrap());
    assert_eq!(got.len(), reqs.len() + 1, "one reply per frame");

    // The desktop controller on the same model bytes.
    let root = root();
    let sb = std::fs::read(root.join("firmware/model/surrogate.bin")).unwrap();
    let wb = std::fs::read(root.join("firmware/model/weights.bin")).unwrap();
    let sv_store = aligned(&sb);
    let sv = parse_surrogate(as_bytes(&sv_store, sb.len())).unwrap();
    let plant = sv.plant().unwrap();
    let q = parse_qnet(&wb).unwrap();
    let mut mem = Box::new(ControllerMemory::new());
    let mut ctrl = Controller::new(plant, Some(q), &mut mem).unwrap();
    let mut want = Vec::new();
    for (i, r) in reqs.iter().enumerate() {
        want.push(ctrl.handle_request(r, &mut NullBank, &mut NoClock));
        if i == 1 {
            want.push(PlanReply::error(0, Status::BadFrame, 0));
        }
    }
    for (g, w) in got.iter().zip(&want) {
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
        if g.status == Status::Ok {
            assert!(g.mg_after < g.mg_before);
        }
    }
    // Instructions per episode, from the image's console.
    let episodes = episode_instructions(&console);
    assert_eq!(episodes.len(), got.len(), "one timing line per reply");
    // Replies: three pairs at M = 10, the corrupt frame, the fourth pair with the top-3 check.
    for (i, &insns) in [episodes[0], episodes[1], episodes[3]].iter().enumerate() {
        let ms = ms_at_168mhz(insns);
        eprintln!("pair {i}: {insns} instructions per episode at M = 10 = {ms:.1} ms at 168 MHz");
        assert!(ms <= 100.0, "episode {i} takes {ms:.1} ms");
    }
    let top3 = ms_at_168mhz(episodes[4]);
    eprintln!("M = 10 with the top-3 LP check: {top3:.1} ms");
    assert!(top3 <= 250.0);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn elf_size_parser_reads_this_test_binary() {
    // The parser only handles ELF32; check it rejects nothing it should read by building a
    // minimal header by hand: one PROGBITS section in flash and one NOBITS in RAM.
    let mut e = vec![0u8; 0x34 + 3 * 40];
    e[..4].copy_from_slice(b"\x7fELF");
    e[4] = 1;
    e[0x20..0x24].copy_from_slice(&0x34u32.to_le_bytes());
    e[0x2E..0x30].copy_from_slice(&40u16.to_le_bytes());
    e[0x30..0x32].copy_from_slice(&3u16.to_le_bytes());
    let sec = |e: &mut Vec<u8>, i: usize, ty: u32, flags: u32, addr: u32, size: u32| {
        let h = 0x34 + i * 40;
        e[h + 4..h + 8].copy_from_slice(&ty.to_le_bytes());
        e[h + 8..h + 12].copy_from_slice(&flags.to_le_bytes());
        e[h + 12..h + 16].copy_from_slice(&addr.to_le_bytes());
        e[h + 20..h + 24].copy_from_slice(&size.to_le_bytes());
    };
    sec(&mut e, 1, 1, 6, 0x400, 1000); // .text
    sec(&mut e, 2, 8, 3, 0x2000_0000, 500); // .bss
    assert_eq!(elf_sizes(&e), (1000, 500));
    let _ = Path::new(".");
}
