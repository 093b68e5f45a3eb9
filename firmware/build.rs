//! Build script of the controller images.
//!
//! - On the thumb target (`target_os = "none"`): gives each binary its board's memory map
//!   (`memory-mps2-an386.x` to `mps2_an386`, `memory-stm32f4.x` to `stm32f4`) as the
//!   `memory.x` that cortex-m-rt's `link.x` includes, each in its own folder of `OUT_DIR` on
//!   that binary's linker search path, and `-Tlink.x` (all with `rustc-link-arg-bin`, so the
//!   library, host builds and the other binary never see them). `-L` and its folder are two
//!   arguments: `flip-link` (the linker, `.cargo/config.toml`) reads them in that form.
//! - Everywhere: copies the model artefacts (`surrogate.bin`, `weights.bin`) into `OUT_DIR`
//!   for `include_bytes!`, from the directory in env `SAPO_FIRMWARE_MODEL` (a relative path is
//!   taken from the repository root, where the README's commands run: cargo runs this script
//!   in `firmware/`), defaulting to the committed `firmware/model/` (regenerate those with
//!   `sapo export --seeded 1 ...`, see the firmware README).
use std::env;
use std::fs;
use std::path::PathBuf;

/// Each binary and its board's memory map.
const BOARDS: [(&str, &str); 2] = [
    ("mps2_an386", "memory-mps2-an386.x"),
    ("stm32f4", "memory-stm32f4.x"),
];

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let manifest =
        PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));

    println!("cargo:rerun-if-env-changed=SAPO_FIRMWARE_MODEL");
    let model = match env::var_os("SAPO_FIRMWARE_MODEL") {
        Some(d) if !d.is_empty() => manifest.join("..").join(d),
        _ => manifest.join("model"),
    };
    for name in ["surrogate.bin", "weights.bin"] {
        let src = model.join(name);
        println!("cargo:rerun-if-changed={}", src.display());
        let bytes = fs::read(&src).unwrap_or_else(|e| {
            panic!("firmware model file {} not readable ({e}); set SAPO_FIRMWARE_MODEL or run `sapo export`", src.display())
        });
        fs::write(out.join(name), bytes).expect("write model file to OUT_DIR");
    }

    if env::var("CARGO_CFG_TARGET_OS").as_deref() == Ok("none") {
        for (bin, map) in BOARDS {
            let src = manifest.join(map);
            println!("cargo:rerun-if-changed={}", src.display());
            let dir = out.join(bin);
            fs::create_dir_all(&dir).expect("create the board's folder in OUT_DIR");
            fs::copy(&src, dir.join("memory.x")).expect("copy the memory map to OUT_DIR");
            println!("cargo:rustc-link-arg-bin={bin}=-L");
            println!("cargo:rustc-link-arg-bin={bin}={}", dir.display());
            println!("cargo:rustc-link-arg-bin={bin}=-Tlink.x");
        }
    }
}
