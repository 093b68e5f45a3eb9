//! The `sapo` subcommands, one module each; `main.rs` only dispatches.

pub mod bench;
pub mod bench_planner;
pub mod compare;
pub mod controller;
pub mod demo;
pub mod demos;
pub mod eval;
pub mod export;
pub mod plot;
pub mod rank;
pub mod surrogate;
pub mod train;

pub use crate::error::exit_code;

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

/// Where the pairs come from, shared by every subcommand that reads a problem.
#[derive(clap::Args, Debug, Clone)]
pub struct DataArgs {
    /// Data set directory (the Lutz et al. layout: fea/, shapes/, pairs.csv). Without it the
    /// built-in fuselage model is used.
    #[arg(long, value_name = "DIR")]
    pub data: Option<std::path::PathBuf>,
    /// A pairs CSV in the `pairs.csv` format, at any path. Its shape cells are absolute
    /// paths, paths relative to the data set's `shapes/`, or paths relative to the pairs file's
    /// own folder (tried in that order).
    #[arg(long, value_name = "FILE", requires = "data")]
    pub pairs: Option<std::path::PathBuf>,
    /// A surrogate file (what `sapo surrogate fit --out FILE` writes) used instead of fitting
    /// U from the data set's fea/ runs.
    #[arg(long, value_name = "FILE", requires = "data")]
    pub surrogate: Option<std::path::PathBuf>,
    /// Seed of the built-in model's shape generator (refused with --data).
    #[arg(long, default_value_t = 2024, conflicts_with = "data")]
    pub model_seed: u64,
}

impl DataArgs {
    /// Loads the instance: the data set if `--data` is given (only the shapes its pairs use),
    /// else the built-in model.
    pub fn load(&self) -> anyhow::Result<crate::Instance> {
        self.load_with(false)
    }

    /// [`DataArgs::load`] that also reads the data set's whole training pool (`shapes/train`),
    /// for the subcommands that draw on [`crate::Instance::training_pairings`].
    pub fn load_for_training(&self) -> anyhow::Result<crate::Instance> {
        self.load_with(true)
    }

    fn load_with(&self, training_pool: bool) -> anyhow::Result<crate::Instance> {
        match &self.data {
            Some(dir) => Ok(crate::data::load(
                dir,
                &crate::data::LoadOptions {
                    pairs: self.pairs.clone(),
                    surrogate: self.surrogate.clone(),
                    training_pool,
                },
            )?),
            None => {
                let cfg = crate::builtin::BuiltinConfig {
                    seed: self.model_seed,
                    ..Default::default()
                };
                Ok(crate::builtin::instance(&cfg)?)
            }
        }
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
    ) -> anyhow::Result<Provenance> {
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
) -> anyhow::Result<()> {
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
pub fn write_json(path: &std::path::Path, value: &impl serde::Serialize) -> anyhow::Result<()> {
    use anyhow::Context;
    use std::io::Write;
    let text = serde_json::to_string_pretty(value)? + "\n";
    if is_stdout(path) {
        let mut out = std::io::stdout().lock();
        out.write_all(text.as_bytes())
            .and_then(|()| out.flush())
            .context("writing the JSON to standard output")
    } else {
        std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
    }
}

/// Which pairs to use.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SplitArg {
    /// Training pairs.
    Train,
    /// Test pairs.
    Test,
    /// Both.
    All,
}

impl SplitArg {
    /// As a filter for [`crate::Instance::pairs_of`].
    pub fn filter(self) -> Option<crate::Split> {
        match self {
            SplitArg::Train => Some(crate::Split::Train),
            SplitArg::Test => Some(crate::Split::Test),
            SplitArg::All => None,
        }
    }
}

/// The stop rule options shared by `eval` and `train`.
#[derive(clap::Args, Debug, Clone, Copy)]
#[group(required = true, multiple = false, id = "stop")]
pub struct StopArgs {
    /// Stop at exactly M actuators.
    #[arg(long, short = 'M', value_name = "M")]
    pub actuators: Option<u8>,
    /// Stop as soon as the max gap is <= X (fewest actuators for a tolerance).
    #[arg(long, value_name = "X")]
    pub mg_spec: Option<f64>,
}

impl StopArgs {
    /// The core stop rule; `max` caps spec mode (default: all m actuators).
    pub fn to_stop(
        self,
        max: Option<u8>,
        m: usize,
    ) -> anyhow::Result<sapo_core::plan::episode::Stop<f64>> {
        use sapo_core::plan::episode::Stop;
        let cap = max.unwrap_or(m as u8);
        if cap == 0 || cap as usize > m {
            return Err(crate::Error::Input(format!(
                "--max-actuators {cap}: the cap must be in 1..={m}"
            ))
            .into());
        }
        if let (Some(c), Some(cap)) = (self.actuators, max) {
            return Err(crate::Error::Input(format!(
                "--max-actuators {cap} caps --mg-spec; with -M {c} the count is fixed"
            ))
            .into());
        }
        match (self.actuators, self.mg_spec) {
            (Some(c), _) if c == 0 || c as usize > m => {
                Err(crate::Error::Input(format!("--actuators must be in 1..={m}, got {c}")).into())
            }
            (Some(c), _) => Ok(Stop::Count(c)),
            (None, Some(x)) if !(x.is_finite() && x >= 0.0) => Err(crate::Error::Input(format!(
                "--mg-spec must be a finite non-negative gap, got {x}"
            ))
            .into()),
            (None, Some(x)) => Ok(Stop::Spec { mg: x, max: cap }),
            (None, None) => Err(crate::Error::Input("give --actuators or --mg-spec".into()).into()),
        }
    }
}
