//! The host's one error type: every module error as a variant, and the one rule that decides
//! whether a failure is the user's input (exit code 2) or the run's (exit code 1).
//!
//! Module errors stay typed enums in their modules ([`DataError`], [`CheckpointError`],
//! [`ExportError`], [`EvalError`], [`LinkError`], [`RlError`], [`PpoError`], [`PlotError`],
//! ...); each says itself which of its variants are bad input (`is_input`), and
//! [`Error::is_input`] delegates to it. Bad input that no module owns (an option out of range,
//! two options that contradict each other, a malformed settings file) is [`Error::Input`]; an
//! output file that cannot be written is [`Error::Write`].
//!
//! **Note:** the library returns these types; only the CLI's top level (`cli/`, `main`) uses
//! `anyhow`, to add context. [`exit_code`] reads the first cause in the chain that is one of
//! the host's error types, so a module error keeps its exit code whether or not it was
//! wrapped in [`Error`] first.

use crate::agent::{CheckpointError, ExportError};
use crate::builtin::BuiltinError;
use crate::data::DataError;
use crate::eval::EvalError;
use crate::link::LinkError;
use crate::plot::PlotError;
use crate::ppo::PpoError;
use crate::rl::demofile::DemoFileError;
use crate::rl::RlError;
use std::path::PathBuf;

/// Any failure of the host library or the CLI.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A malformed or missing data-set file (always bad input).
    #[error(transparent)]
    Data(#[from] DataError),
    /// A checkpoint that cannot be used (always bad input).
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// A built-in model configuration that cannot be built (always bad input).
    #[error(transparent)]
    Builtin(#[from] BuiltinError),
    /// A refused demonstrations file (always bad input).
    #[error(transparent)]
    DemoFile(#[from] DemoFileError),
    /// SAPO-RL / SAPO-ReEs training or acting ([`RlError::is_input`] decides).
    #[error(transparent)]
    Rl(#[from] RlError),
    /// PPO training, acting or checkpoint I/O ([`PpoError::is_input`] decides).
    #[error(transparent)]
    Ppo(#[from] PpoError),
    /// Drawing a figure ([`PlotError::is_input`] decides).
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// Quantising and exporting an agent ([`ExportError::is_input`] decides).
    #[error(transparent)]
    Export(#[from] ExportError),
    /// Planning and evaluating (a failure of the run: the inputs were checked before).
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// The controller link ([`LinkError::is_input`] decides).
    #[error(transparent)]
    Link(#[from] LinkError),
    /// An output file or folder that cannot be written (a failure of the run; an output
    /// refused before any work is [`Error::Input`]).
    #[error("writing {}: {cause}", path.display())]
    Write {
        /// The file or folder.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// A result that cannot be serialised as JSON.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// Bad input no module owns: an option out of range, contradicting options, a malformed
    /// settings file. The message names the option or the file.
    #[error("{0}")]
    Input(String),
}

/// Results of the host library.
pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    /// Whether the error is bad user input (exit code 2) rather than a failure of the run.
    pub fn is_input(&self) -> bool {
        match self {
            Error::Data(_)
            | Error::Checkpoint(_)
            | Error::Builtin(_)
            | Error::DemoFile(_)
            | Error::Input(_) => true,
            Error::Rl(e) => e.is_input(),
            Error::Ppo(e) => e.is_input(),
            Error::Plot(e) => e.is_input(),
            Error::Export(e) => e.is_input(),
            Error::Link(e) => e.is_input(),
            Error::Eval(_) | Error::Write { .. } | Error::Json(_) => false,
        }
    }

    /// Bad input named by `msg` (see [`Error::Input`]), as an `anyhow::Error` for the CLI.
    pub fn input(msg: impl Into<String>) -> anyhow::Error {
        Error::Input(msg.into()).into()
    }

    /// [`Error::Write`] of `path`.
    pub fn write(path: impl Into<PathBuf>, cause: std::io::Error) -> Error {
        Error::Write {
            path: path.into(),
            cause,
        }
    }

    /// Whether `cause` (one link of an error chain) is a host error, and if so whether it is
    /// bad input. `None` for errors of other crates (I/O, JSON, candle), which are the run's.
    fn classify(cause: &(dyn std::error::Error + 'static)) -> Option<bool> {
        if let Some(e) = cause.downcast_ref::<Error>() {
            return Some(e.is_input());
        }
        // A module error that reached `anyhow` without being wrapped: the same rule.
        if let Some(e) = cause.downcast_ref::<RlError>() {
            return Some(e.is_input());
        }
        if let Some(e) = cause.downcast_ref::<PpoError>() {
            return Some(e.is_input());
        }
        if let Some(e) = cause.downcast_ref::<PlotError>() {
            return Some(e.is_input());
        }
        if let Some(e) = cause.downcast_ref::<ExportError>() {
            return Some(e.is_input());
        }
        if let Some(e) = cause.downcast_ref::<LinkError>() {
            return Some(e.is_input());
        }
        if cause.is::<EvalError>() {
            return Some(false);
        }
        let always_input = cause.is::<DataError>()
            || cause.is::<CheckpointError>()
            || cause.is::<BuiltinError>()
            || cause.is::<DemoFileError>();
        always_input.then_some(true)
    }
}

/// Exit code for an error: 2 if the first host error in its chain is bad input, else 1.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    match e.chain().find_map(Error::classify) {
        Some(true) => 2,
        _ => 1,
    }
}
