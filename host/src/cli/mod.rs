//! The `sapo` subcommands, one module each; `main.rs` only dispatches.

pub mod bench;
pub mod compare;
pub mod demo;
pub mod eval;
pub mod export;
pub mod plot;
pub mod surrogate;
pub mod train;

/// Exit code for an error: 2 for bad input (a malformed or missing data file, a bad
/// checkpoint), 1 for anything else.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if e.chain().any(|c| c.is::<crate::data::DataError>() || c.is::<crate::InputError>()) {
        2
    } else {
        1
    }
}
