//! The `sapo` subcommands, one module each; `main.rs` only dispatches. What more than one
//! binary or subcommand shares lives in library modules below this one: the argument groups
//! in [`crate::args`], the JSON output and its provenance in [`crate::output`].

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
