//! What the commands write besides their tables: JSON results with their provenance
//! ([`Provenance`], [`write_json`], `-` for standard output: [`is_stdout`]), the evaluation
//! report of `sapo eval` and `sapo controller plan` ([`emit_report`]), one report line to the
//! right stream ([`crate::report_line!`]), the Unix behaviour on a closed pipe
//! ([`default_sigpipe`]), and the check of every output path before any work
//! ([`check_output`], [`check_output_dir`]). Shared by `sapo`'s subcommands, `sim` and the library's own reports.

use crate::args::DataArgs;

/// Lets a closed standard output end the process quietly, as it ends `cat` or `head`.
///
/// Rust starts programs with SIGPIPE ignored, so a write to a closed pipe (`sapo eval ... |
/// true`) returns `EPIPE` and `println!` panics (exit 101 and a panic message). The CLIs print
/// results as they go, so the conventional Unix behaviour is the right one: the default action,
/// under which the process ends silently at the first write to a pipe nobody reads. Call it
/// first thing in `main`.
pub fn default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: `signal` with `SIG_DFL` only resets a disposition; it runs before any other
    // thread exists, and no handler of ours is replaced.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Where a JSON result came from: the program, the data (path and plant fingerprint), the
/// agent (path and the CRC-64 of its checkpoint file) and the seeds (the built-in model's and
/// the run's own). Every `--json` of the CLI
/// carries it under `provenance`.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Provenance {
    /// `sapo` version.
    pub version: &'static str,
    /// The data set directory, or `builtin`.
    pub data: String,
    /// The pairs file, if not the data set's own.
    pub pairs: Option<String>,
    /// The surrogate file, if not fitted from the data set's `fea/`.
    pub surrogate: Option<String>,
    /// Seed of the built-in model's shapes (`None` with a data set).
    pub model_seed: Option<u64>,
    /// Plant fingerprint of the surrogate (hex; what blobs and sidecars record).
    pub plant: String,
    /// The agent checkpoint, if any.
    pub agent: Option<String>,
    /// CRC-64 of the agent's checkpoint file (hex).
    pub agent_crc64: Option<String>,
    /// The run's own seed (noise and link, training, instance generator), if it has one;
    /// `model_seed` is the built-in model's.
    pub seed: Option<u64>,
}

impl Provenance {
    /// The provenance of a run on `inst` (loaded from `data`) with `agent`.
    pub fn of(
        data: &DataArgs,
        inst: &crate::Instance,
        agent: Option<&std::path::Path>,
    ) -> crate::Result<Provenance> {
        let agent_crc64 = match agent {
            Some(p) => {
                let bytes = std::fs::read(p).map_err(|e| crate::agent::CheckpointError::Io {
                    path: p.to_path_buf(),
                    reason: e.to_string(),
                })?;
                Some(crate::binding::hex(
                    sapo_core::model::blob::weights_fingerprint(&bytes),
                ))
            }
            None => None,
        };
        Ok(Provenance {
            version: env!("CARGO_PKG_VERSION"),
            data: data
                .data
                .as_ref()
                .map_or("builtin".into(), |d| d.display().to_string()),
            pairs: data.pairs.as_ref().map(|p| p.display().to_string()),
            surrogate: data.surrogate.as_ref().map(|p| p.display().to_string()),
            model_seed: data.data.is_none().then_some(data.model_seed),
            plant: crate::binding::hex(crate::agent::plant_fingerprint(&inst.surrogate)?),
            agent: agent.map(|p| p.display().to_string()),
            agent_crc64,
            seed: None,
        })
    }

    /// The same, recording the run's seed.
    pub fn with_seed(self, seed: u64) -> Provenance {
        Provenance {
            seed: Some(seed),
            ..self
        }
    }
}

/// A JSON result with its provenance beside the result's own fields.
#[derive(Debug, serde::Serialize)]
pub struct WithProvenance<'a, T: serde::Serialize> {
    /// Where it came from.
    pub provenance: &'a Provenance,
    /// The result.
    #[serde(flatten)]
    pub result: &'a T,
}

/// Prints an evaluation report (the table, or only its means with `quiet`) and writes its JSON
/// with `provenance` to `json`; with `--json -` the JSON is the result on standard output and
/// the table goes to standard error.
pub fn emit_report(
    report: &crate::eval::EvalReport,
    quiet: bool,
    json: Option<&std::path::Path>,
    provenance: &Provenance,
) -> crate::Result<()> {
    let table = if quiet {
        format!("{}\n", report.table().lines().last().unwrap_or_default())
    } else {
        report.table()
    };
    match json {
        Some(path) if is_stdout(path) => eprint!("{table}"),
        _ => print!("{table}"),
    }
    match json {
        Some(path) => write_json(
            path,
            &WithProvenance {
                provenance,
                result: report,
            },
        ),
        None => Ok(()),
    }
}

/// Prints one line of a report (`println!` syntax after the flag) to standard output, or to
/// standard error when the flag is set: with `--json -` the JSON is the result on standard
/// output and the human-readable report moves aside ([`is_stdout`]).
#[macro_export]
macro_rules! report_line {
    ($to_stderr:expr, $($t:tt)*) => {
        if $to_stderr {
            eprintln!($($t)*);
        } else {
            println!($($t)*);
        }
    };
}

/// Whether a `--json` path means standard output (`-`).
pub fn is_stdout(path: &std::path::Path) -> bool {
    path.as_os_str() == "-"
}

/// Writes `value` as pretty JSON to `path`, or to standard output for `-`.
pub fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> crate::Result<()> {
    use std::io::Write;
    let text = serde_json::to_string_pretty(value)? + "\n";
    if is_stdout(path) {
        let mut out = std::io::stdout().lock();
        out.write_all(text.as_bytes())
            .and_then(|()| out.flush())
            .map_err(|e| crate::Error::write("standard output", e))
    } else {
        std::fs::write(path, text).map_err(|e| crate::Error::write(path, e))
    }
}

/// Checks, before any work, that the command can write the file `path` given with `option`
/// (`--json`, `--out`, ...): makes its folder (as `plot` does) and refuses a folder in place of
/// the file, a folder that cannot be made or written and an existing file that cannot be
/// written, as bad input (exit code 2) naming the option and the path. `-` (standard output)
/// passes. An existing file is left as it is until the run replaces it; nothing is left
/// behind for a file that did not exist.
pub fn check_output(path: &std::path::Path, option: &str) -> crate::Result<()> {
    if is_stdout(path) {
        return Ok(());
    }
    let bad = |why: String| crate::Error::Input(format!("{option} {}: {why}", path.display()));
    if path.as_os_str().is_empty() {
        return Err(bad("empty path".into()));
    }
    if path.is_dir() {
        return Err(bad("is a folder".into()));
    }
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => std::path::Path::new("."),
    };
    probe_dir(dir).map_err(bad)?;
    if path.exists() {
        std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| bad(format!("cannot be written: {e}")))?;
    }
    Ok(())
}

/// [`check_output`] of a folder the command writes its files into (`compare --out-dir`): made
/// if absent, refused if it is a file or a file cannot be created in it.
pub fn check_output_dir(dir: &std::path::Path, option: &str) -> crate::Result<()> {
    let bad = |why: String| crate::Error::Input(format!("{option} {}: {why}", dir.display()));
    if dir.as_os_str().is_empty() {
        return Err(bad("empty path".into()));
    }
    if dir.exists() && !dir.is_dir() {
        return Err(bad("is not a folder".into()));
    }
    probe_dir(dir).map_err(bad)
}

/// [`check_output`] of every output given (`None`: not asked for).
pub fn check_outputs(outputs: &[(Option<&std::path::Path>, &str)]) -> crate::Result<()> {
    for &(path, option) in outputs {
        if let Some(p) = path {
            check_output(p, option)?;
        }
    }
    Ok(())
}

/// Makes `dir` and writes and removes a probe file in it; the reason on failure.
fn probe_dir(dir: &std::path::Path) -> Result<(), String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("cannot make its folder: {e}"))?;
    let probe = dir.join(format!(".sapo-probe-{}", std::process::id()));
    std::fs::write(&probe, b"").map_err(|e| format!("cannot write in its folder: {e}"))?;
    let _ = std::fs::remove_file(&probe);
    Ok(())
}
