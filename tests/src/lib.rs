//! Helpers shared by the workspace integration tests: building the firmware image, framing
//! requests for it, reading its replies, and the ELF size figures.
#![allow(clippy::unwrap_used)]

use sapo_core::controller::{ActuatorBank, ActuatorFault};
use sapo_core::wire::frame::{decode_msg, encode_msg, max_frame_len, Feed, FrameAccumulator};
use sapo_core::wire::msg::{
    Endpoint, PlanEndpoint, PlanReply, PlanRequest, Reply, Request, REPLY_MAX_SIZE,
    REQUEST_MAX_SIZE,
};
use std::path::{Path, PathBuf};
use std::process::Command;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

pub fn missing(what: &str) {
    if std::env::var_os("CI").is_some() {
        panic!("{what} is required in CI");
    }
    eprintln!("NOTICE: {what} not available, QEMU firmware test skipped");
}

/// An actuator bank that accepts every command.
#[derive(Debug)]
pub struct NullBank;

impl ActuatorBank for NullBank {
    fn command(&mut self, _: usize, _: f32) -> Result<(), ActuatorFault> {
        Ok(())
    }
    fn zero_all(&mut self) {}
}

/// `(flash, static RAM)` bytes of an ELF32: allocated sections that are loaded from the image
/// (PROGBITS: vector table, code, read-only data, .data) and those in RAM (.data, .bss, .uninit).
pub fn elf_sizes(bytes: &[u8]) -> (u64, u64) {
    let u16_at = |o: usize| u16::from_le_bytes([bytes[o], bytes[o + 1]]) as usize;
    let u32_at =
        |o: usize| u32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]) as u64;
    assert_eq!(&bytes[..4], b"\x7fELF");
    assert_eq!(bytes[4], 1, "ELF32 expected");
    let shoff = u32_at(0x20) as usize;
    let (shentsize, shnum) = (u16_at(0x2E), u16_at(0x30));
    let (mut flash, mut ram) = (0, 0);
    for i in 0..shnum {
        let h = shoff + i * shentsize;
        let (ty, flags, addr, size) =
            (u32_at(h + 4), u32_at(h + 8), u32_at(h + 12), u32_at(h + 20));
        const ALLOC: u64 = 2;
        const PROGBITS: u64 = 1;
        if flags & ALLOC == 0 || size == 0 {
            continue;
        }
        let in_ram = addr >= 0x2000_0000;
        if ty == PROGBITS {
            flash += size; // .data's initialiser is stored in flash too
        }
        if in_ram {
            ram += size;
        }
    }
    (flash, ram)
}

/// Prints the image's flash and static RAM ([`elf_sizes`]) and asserts they fit the part
/// (256 KiB of flash, 64 KiB of static RAM: issue 23's budget, the rest of the 128 KiB is the
/// stack's); `(flash, ram)`.
pub fn fits_the_part(elf: &Path, what: &str) -> (u64, u64) {
    let (flash, ram) = elf_sizes(&std::fs::read(elf).unwrap());
    eprintln!(
        "{what}: flash {flash} B ({:.1} KiB), static RAM {ram} B ({:.1} KiB)",
        flash as f64 / 1024.0,
        ram as f64 / 1024.0
    );
    assert!(
        flash <= 256 * 1024 && ram <= 64 * 1024,
        "{what}: {flash} B flash (budget 256 KiB), {ram} B static RAM (budget 64 KiB, issue 23)"
    );
    (flash, ram)
}

/// The QEMU `mps2-an386` image (binary `mps2_an386`), built as it ships (`--profile firmware`,
/// linked with flip-link) into `target_dir`, with the model in `model` (else the committed one).
pub fn build_firmware(model: Option<&Path>, target_dir: &Path) -> Option<PathBuf> {
    build_images(model, target_dir, &["mps2_an386"]).map(|mut v| v.remove(0))
}

/// The images `bins` (`mps2_an386`, `stm32f4`) built as they ship (`--profile firmware`, the
/// thumb target, linked with flip-link) into `target_dir`, with the model in `model` (else
/// the committed one); their paths, or `None` if the build failed (no thumb target, no
/// flip-link).
pub fn build_images(
    model: Option<&Path>,
    target_dir: &Path,
    bins: &[&str],
) -> Option<Vec<PathBuf>> {
    build_images_with(model, target_dir, bins, &[])
}

/// [`build_images`] with extra cargo arguments (`--features profile`: the per-phase account).
pub fn build_images_with(
    model: Option<&Path>,
    target_dir: &Path,
    bins: &[&str],
    extra: &[&str],
) -> Option<Vec<PathBuf>> {
    let mut cmd = Command::new(env!("CARGO"));
    if let Some(m) = model {
        cmd.env("SAPO_FIRMWARE_MODEL", m);
    }
    cmd.current_dir(root()).args([
        "build",
        "-p",
        "firmware",
        "--profile",
        "firmware",
        "--target",
        "thumbv7em-none-eabihf",
        "--target-dir",
    ]);
    cmd.arg(target_dir);
    for b in bins {
        cmd.args(["--bin", b]);
    }
    cmd.args(extra);
    if !cmd.status().ok()?.success() {
        return None;
    }
    Some(
        bins.iter()
            .map(|b| target_dir.join("thumbv7em-none-eabihf/firmware").join(b))
            .collect(),
    )
}

/// What a build failure of the images most likely lacks.
pub const FIRMWARE_TOOLS: &str = "a firmware build for thumbv7em-none-eabihf (rustup target add thumbv7em-none-eabihf; cargo install flip-link)";

/// `(used, size)` of every `stack: peak USED of SIZE bytes` line of the image's console.
pub fn stack_peaks(console: &str) -> Vec<(u64, u64)> {
    console
        .lines()
        .filter_map(|l| {
            let rest = l.trim().strip_prefix("stack: peak ")?;
            let mut w = rest.split_whitespace();
            let used = w.next()?.parse().ok()?;
            let size = w.nth(1)?.parse().ok()?;
            Some((used, size))
        })
        .collect()
}

/// The deepest `(used, size)` of the console's stack lines and its headroom (fraction of the
/// stack never touched); panics when there is none.
pub fn stack_headroom(console: &str) -> (u64, u64, f64) {
    let peaks = stack_peaks(console);
    let &(used, size) = peaks
        .iter()
        .max_by_key(|p| p.0)
        .unwrap_or_else(|| panic!("no stack line in the console:\n{console}"));
    (used, size, 1.0 - used as f64 / size as f64)
}

/// The request frames for the image's link, one per request; with `corrupt_after = Some(i)`
/// a corrupt frame (bytes with a bad CRC) follows request `i`.
pub fn frames(reqs: &[PlanRequest], corrupt_after: Option<usize>) -> Vec<u8> {
    let mut scratch = vec![0u8; REQUEST_MAX_SIZE];
    let mut buf = vec![0u8; max_frame_len(REQUEST_MAX_SIZE)];
    let mut out = Vec::new();
    for (i, r) in reqs.iter().enumerate() {
        let n = encode_msg(&Request::Plan(r.clone()), &mut scratch, &mut buf).unwrap();
        out.extend_from_slice(&buf[..n]);
        if corrupt_after == Some(i) {
            out.extend_from_slice(&[0x05, 0x11, 0x22, 0x33, 0x44, 0x00]);
        }
    }
    out
}

/// Instructions per episode, in reply order, from the image's console lines `episode N
/// instructions ...`.
pub fn episode_instructions(console: &str) -> Vec<u64> {
    console
        .lines()
        .filter_map(|l| l.trim().strip_prefix("episode "))
        .filter_map(|l| l.split_whitespace().next()?.parse().ok())
        .collect()
}

/// The milliseconds the image prints after `key` (`"policy "`, `"LP and state "`) on each
/// `episode` line, in order.
pub fn episode_ms(console: &str, key: &str) -> Vec<f64> {
    console
        .lines()
        .filter(|l| l.trim().starts_with("episode "))
        .filter_map(|l| l.split(key).nth(1)?.split_whitespace().next()?.parse().ok())
        .collect()
}

/// Instructions as milliseconds on a 168 MHz core at one instruction per cycle.
pub fn ms_at_168mhz(instructions: u64) -> f64 {
    instructions as f64 / 168e6 * 1e3
}

pub fn replies(bytes: &[u8]) -> Vec<PlanReply> {
    let mut acc: Box<FrameAccumulator<{ max_frame_len(REPLY_MAX_SIZE) }>> = Box::default();
    let mut rest = bytes;
    let mut out = Vec::new();
    while let Feed::Frame { consumed, frame } = acc.feed(rest) {
        out.push(PlanEndpoint::reply(decode_msg::<Reply>(frame).unwrap()).unwrap());
        rest = &rest[consumed..];
    }
    out
}

/// Builds the `sapo` binary (release, the workspace's target directory) and returns its path.
pub fn sapo_binary() -> PathBuf {
    let status = Command::new(env!("CARGO"))
        .current_dir(root())
        .args(["build", "--release", "-p", "sapo", "--bin", "sapo"])
        .status()
        .unwrap();
    assert!(status.success(), "building sapo failed");
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("target"));
    target.join("release/sapo")
}
