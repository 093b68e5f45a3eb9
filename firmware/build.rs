//! Build script of the controller image.
//!
//! - On the thumb target (`target_os = "none"`): puts the memory map (`memory-qemu.x`, or
//!   `memory-stm32f407.x` with feature `stm32f407`) into `OUT_DIR/memory.x` for cortex-m-rt's
//!   `link.x`, and adds `-Tlink.x` for the binary only (`rustc-link-arg-bins`), so host builds of
//!   the workspace never see the script.
//! - Everywhere: copies the model artefacts (`surrogate.bin`, `weights.bin`) into `OUT_DIR`
//!   for `include_bytes!`, from the directory in env `SAPO_FIRMWARE_MODEL`, defaulting to the
//!   committed `firmware/model/` (regenerate those with `sapo export --builtin ...`, see the
//!   firmware README).
use std::env;
use std::fs;
use std::path::PathBuf;

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let manifest =
        PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));

    println!("cargo:rerun-if-env-changed=SAPO_FIRMWARE_MODEL");
    let model = match env::var_os("SAPO_FIRMWARE_MODEL") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => manifest.join("model"),
    };
    for name in ["surrogate.bin", "weights.bin"] {
        let src = model.join(name);
        println!("cargo:rerun-if-changed={}", src.display());
        let bytes = fs::read(&src).unwrap_or_else(|e| {
            panic!("firmware model file {} not readable ({e}); set SAPO_FIRMWARE_MODEL or run `sapo export --builtin`", src.display())
        });
        fs::write(out.join(name), bytes).expect("write model file to OUT_DIR");
    }

    if env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("none") {
        let map = if env::var_os("CARGO_FEATURE_STM32F407").is_some() {
            "memory-stm32f407.x"
        } else {
            "memory-qemu.x"
        };
        let src = manifest.join(map);
        println!("cargo:rerun-if-changed={}", src.display());
        fs::copy(&src, out.join("memory.x")).expect("copy the memory map to OUT_DIR");
        println!("cargo:rustc-link-search={}", out.display());
        println!("cargo:rustc-link-arg-bins=-Tlink.x");
    }
}
