//! The controller image in QEMU, as it ships: built once (`cargo build -p firmware --profile
//! firmware --target thumbv7em-none-eabihf --bin mps2_an386 --target-dir target/thumbv7em`,
//! linked with flip-link; a separate target directory so the outer cargo's lock is not
//! needed) with the committed model, and run through `firmware/qemu-run.sh` (mps2-an386,
//! semihosting) in every mode:
//!
//! - the self-check (the documented `cargo run`): PASS, with the stack below the statics and
//!   the MPU guard under it, and at least 25 % of the stack never touched (painted);
//! - file mode: four test pairs of the built-in model plus one corrupt frame, every reply
//!   equal to the desktop controller's (actuators; MG to 1e-4 relative; forces to 1e-3 lbf),
//!   the corrupt frame answered `BadFrame`, an M = 10 episode <= 100 ms at 168 MHz
//!   (instructions / 168e6, QEMU -icount), flash <= 256 KiB and static RAM <= 96 KB, and the
//!   stack's headroom;
//! - UART0 (`sapo::link::Client::qemu`): the closed-loop fault matrix on the built-in test
//!   pairs (plan, measure, re-plan: the deepest request), and the stack's headroom;
//! - `overflow`: a deliberate unbounded recursion ends in the HardFault handler, reported as a
//!   stack overflow below SRAM with the statics intact, and the run fails;
//! - `hang`: the image stops feeding the CMSDK watchdog; the watchdog's NMI comes after its
//!   timeout, its reset one timeout later, and the image boots again and reports the
//!   watchdog as the reset cause.
//!
//! Needs `qemu-system-arm`, the `thumbv7em-none-eabihf` target and flip-link: without them
//! the tests print a notice and pass, unless env `CI` is set, where they fail.
#![allow(clippy::unwrap_used)]

use sapo_core::clock::NoClock;
use sapo_core::controller::{Controller, ControllerMemory};
use sapo_core::model::blob::{parse_qnet, parse_surrogate, AlignedBlob};
use sapo_core::wire::msg::{PlanReply, PlanRequest, Status, StopRule};
use sapo_tests::{
    build_firmware, elf_sizes, episode_instructions, fits_the_part, frames, missing, ms_at_168mhz,
    replies, root, stack_headroom, NullBank, FIRMWARE_TOOLS,
};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// Least headroom of the stack at its painted peak, in every mode and with every model.
const MIN_HEADROOM: f64 = 0.25;

/// The image with the committed model, built once for every test here (`None`: a notice, or
/// a failure under CI).
fn image() -> Option<PathBuf> {
    static IMAGE: OnceLock<Option<PathBuf>> = OnceLock::new();
    let elf = IMAGE.get_or_init(|| {
        Command::new("qemu-system-arm")
            .arg("--version")
            .output()
            .ok()?;
        build_firmware(None, &root().join("target/thumbv7em"))
    });
    if elf.is_none() {
        missing(&format!("qemu-system-arm and {FIRMWARE_TOOLS}"));
    }
    elf.clone()
}

/// Runs the image with `args`: `(exit code, console)`.
fn run(elf: &Path, args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(root().join("firmware/qemu-run.sh"))
        .current_dir(root())
        .env("QEMU_TIMEOUT", "120")
        .arg(elf)
        .args(args)
        .output()
        .unwrap();
    let console = String::from_utf8_lossy(&out.stdout).to_string();
    eprintln!("{console}{}", String::from_utf8_lossy(&out.stderr));
    (out.status.code(), console)
}

/// The number after `key` in the line of `console` that contains it.
fn number_after(console: &str, key: &str) -> u64 {
    let rest = console
        .split(key)
        .nth(1)
        .unwrap_or_else(|| panic!("no `{key}` in the console:\n{console}"));
    rest.split(|c: char| !c.is_ascii_digit())
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

fn hex_after(console: &str, key: &str) -> u32 {
    let rest = console
        .split(key)
        .nth(1)
        .unwrap_or_else(|| panic!("no `{key}` in the console:\n{console}"));
    let h = rest.trim_start().trim_start_matches("0x");
    u32::from_str_radix(&h[..8], 16).unwrap()
}

#[test]
fn the_self_check_passes_as_shipped_with_a_quarter_of_the_stack_to_spare() {
    let Some(elf) = image() else { return };
    let (code, console) = run(&elf, &[]);
    assert_eq!(code, Some(0), "self-check failed:\n{console}");
    assert_eq!(console.lines().last(), Some("PASS"));
    assert_eq!(console.matches("status=ok").count(), 4, "four episodes");
    assert!(
        console
            .contains("below the statics (flip-link); MPU no-access guard 0x10000000..0x20000000"),
        "{console}"
    );
    let (used, size, headroom) = stack_headroom(&console);
    eprintln!(
        "self-check (committed model): stack peak {used} of {size} B, headroom {:.1} %",
        100.0 * headroom
    );
    assert!(
        headroom >= MIN_HEADROOM,
        "stack peak {used} of {size} B: headroom {:.1} %",
        100.0 * headroom
    );
}

#[test]
fn qemu_image_matches_the_desktop_controller() {
    let Some(elf) = image() else { return };
    fits_the_part(&elf, "firmware image (committed model)");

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

    let (code, console) = run(
        &elf,
        &[req_path.to_str().unwrap(), rep_path.to_str().unwrap()],
    );
    assert_eq!(code, Some(0), "QEMU run failed");
    let got = replies(&std::fs::read(&rep_path).unwrap());
    assert_eq!(got.len(), reqs.len() + 1, "one reply per frame");

    // The desktop controller on the same model bytes.
    let root = root();
    let sb = std::fs::read(root.join("firmware/model/surrogate.bin")).unwrap();
    let wb = std::fs::read(root.join("firmware/model/weights.bin")).unwrap();
    let sv_store = AlignedBlob::from_bytes(&sb);
    let sv = parse_surrogate(sv_store.as_bytes()).unwrap();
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
    let (used, size, headroom) = stack_headroom(&console);
    eprintln!(
        "file mode (committed model): stack peak {used} of {size} B, headroom {:.1} %",
        100.0 * headroom
    );
    assert!(headroom >= MIN_HEADROOM, "file mode: {used} of {size} B");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_uart_mode_closes_the_loop_with_a_quarter_of_the_stack_to_spare() {
    let Some(elf) = image() else { return };
    let inst = sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default()).unwrap();
    let pairs = inst.pairs_of(Some(sapo::Split::Test));
    let pairs: Vec<_> = pairs.into_iter().take(4).collect();
    let log = std::env::temp_dir().join(format!("sapo-qemu-uart-{}.log", std::process::id()));
    let mut client =
        sapo::link::Client::qemu(&elf, Some(&log), std::time::Duration::from_secs(60)).unwrap();
    let base = sim::SimConfig::default(); // M = 10, plain policy
    let (rows, _) =
        sim::fault_matrix_via(&mut client, &inst.surrogate, &pairs, &base, 5e-4, false).unwrap();
    drop(client);
    let console = std::fs::read_to_string(&log).unwrap();
    std::fs::remove_file(&log).unwrap();
    let dead = rows.iter().find(|r| r.case == "dead").unwrap();
    assert_eq!(dead.detected, pairs.len(), "{rows:?}");
    assert!(console.contains("watchdog: CMSDK APB watchdog at 0x40008000, fed by the link loop"));
    let (used, size, headroom) = stack_headroom(&console);
    eprintln!(
        "UART mode (committed model, {} plans, measures and re-plans): stack peak {used} of {size} B, headroom {:.1} %",
        4 * pairs.len(),
        100.0 * headroom
    );
    assert!(headroom >= MIN_HEADROOM, "UART mode: {used} of {size} B");
}

#[test]
fn a_stack_overflow_ends_in_the_hard_fault_handler_with_the_statics_intact() {
    let Some(elf) = image() else { return };
    let (code, console) = run(&elf, &["overflow"]);
    // Exit status 1 (the handler's semihosting exit), not QEMU's timeout (124).
    assert_eq!(code, Some(1), "{console}");
    assert!(
        console.contains("HardFault: stack overflow: SP 0x"),
        "{console}"
    );
    let sp = hex_after(&console, "HardFault: stack overflow: SP");
    let floor = hex_after(&console, "below the stack's floor");
    let addr = hex_after(&console, "fault address");
    assert_eq!(floor, 0x2000_0000, "the stack starts at the bottom of SRAM");
    assert!(
        (0x1000_0000..floor).contains(&sp) && (0x1000_0000..floor).contains(&addr),
        "SP {sp:#x}, fault at {addr:#x}: inside the MPU guard below SRAM"
    );
    assert!(console.contains("statics intact"), "{console}");
    let deep = console
        .lines()
        .find(|l| l.contains("frames deep"))
        .unwrap_or_else(|| panic!("no depth line:\n{console}"));
    let frames = number_after(deep, "overflow: ");
    let size = number_after(deep, "B buffers, ");
    // Each frame holds a 256 B buffer: the recursion used the whole stack, no more.
    assert!(
        frames * 256 <= size && (frames + 1) * 320 > size,
        "{frames} frames in {size} B"
    );
    eprintln!("overflow: {frames} frames, SP {sp:#010x}, fault address {addr:#010x}, statics intact, exit 1");
}

#[test]
fn a_hung_image_is_reset_by_the_watchdog_and_comes_back() {
    let Some(elf) = image() else { return };
    let (code, console) = run(&elf, &["hang"]);
    assert_eq!(code, Some(0), "{console}");
    let boots: Vec<&str> = console
        .lines()
        .filter_map(|l| l.strip_prefix("reset: "))
        .collect();
    assert_eq!(boots.len(), 2, "two boots:\n{console}");
    assert!(boots[0].starts_with("power-on;"), "{console}");
    assert!(boots[1].starts_with("watchdog;"), "{console}");
    assert!(console.contains("hang: back after a watchdog reset"));
    // The NMI comes one timeout (20 ms = 20 M instructions at 1 ns each) after the last feed.
    let started = number_after(&console, "hang: watchdog started (20 ms) at ");
    let expired = 40 * number_after(&console, "watchdog: expired at ");
    let late = expired - started;
    eprintln!("watchdog: NMI {late} instructions ({:.3} ms) after the last feed, then the reset and a second boot", late as f64 / 1e6);
    assert!(
        (20_000_000..20_200_000).contains(&late),
        "NMI after {late} instructions"
    );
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
