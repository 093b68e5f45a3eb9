//! # sapo (host)
//!
//! The workstation side of sapo: reading the real data set and fitting the surrogate
//! ([`data`]), the built-in fuselage model ([`builtin`]), the exact placement solver
//! ([`exact`]), evaluation of policies ([`eval`]), training and export of agents, figures, the
//! controller link ([`link`]), and the `sapo` CLI ([`cli`]). The CLI is the top layer: what its
//! subcommands and the other binaries (`sim`) share is library code here, the argument groups
//! ([`args`]) and the JSON output with its provenance ([`output`]); nothing below `cli`
//! imports it.

pub mod agent;
pub mod args;
pub mod binding;
pub mod builtin;
pub mod cli;
pub mod compare;
pub mod curve;
pub mod data;
pub mod error;
pub mod eval;
pub mod exact;
pub mod link;
pub mod lpcampaign;
pub mod output;
pub mod plot;
pub mod pool;
pub mod ppo;
pub mod problem;
pub mod reference;
pub mod rl;
pub mod search;
pub mod stats;

pub use problem::{Instance, Metrics, Pair, Shape, Source, Split, Surrogate};

pub use error::{Error, Result};
