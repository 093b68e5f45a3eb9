//! Locating the real data set for tests: `SAPO_DATA`, else `../shared/data/lutz2024` beside the
//! repository. Missing data fails loudly under CI and is skipped with a notice elsewhere. Also
//! the built-in fuselage model's default instance.
#![allow(dead_code)]

use std::path::PathBuf;

/// The data directory, or `None` (after a notice) when it is absent outside CI.
pub fn data_dir() -> Option<PathBuf> {
    let dir = match std::env::var_os("SAPO_DATA") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/lutz2024"),
    };
    if dir.join("pairs.csv").is_file() {
        return Some(dir);
    }
    if std::env::var_os("CI").is_some() {
        panic!(
            "real data set not found at {} (set SAPO_DATA); required under CI",
            dir.display()
        );
    }
    eprintln!(
        "notice: real data set not found at {}; skipping",
        dir.display()
    );
    None
}

/// The built-in fuselage model's default instance.
pub fn builtin_instance() -> sapo::Instance {
    sapo::builtin::instance(&sapo::builtin::BuiltinConfig::default())
        .expect("the built-in model builds")
}

/// The `sapo` binary under test; `SAPO_BIN` names another build to run a test's cases
/// against (how the defects a test guards were shown on an older commit).
pub fn sapo_bin() -> PathBuf {
    std::env::var_os("SAPO_BIN")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_BIN_EXE_sapo")))
}

/// [`sapo_bin`] as a command run in a scratch folder of this test process, never in the
/// package's folder: whatever a build writes by a relative name (the file named `-` that a
/// `--json -` of a build before 3060c51 wrote, and 3060c51 then committed as `host/-` after
/// its tests were run against such a build with `SAPO_BIN`) lands there.
pub fn sapo_command() -> std::process::Command {
    let dir = std::env::temp_dir().join(format!("sapo-test-cwd-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("a scratch folder");
    let mut cmd = std::process::Command::new(sapo_bin());
    cmd.current_dir(dir);
    cmd
}

/// `(exit code, stdout, stderr)` of [`sapo_command`] with `args`.
pub fn run_sapo(args: &[&str]) -> (i32, String, String) {
    let out = sapo_command()
        .args(args)
        .output()
        .expect("the sapo binary runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}
