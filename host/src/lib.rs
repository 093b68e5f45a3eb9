//! # sapo (host)
//!
//! The workstation side of sapo: reading the real data set and fitting the surrogate
//! ([`data`]), the built-in fuselage model ([`builtin`]), the exact placement solver
//! ([`exact`]), evaluation of policies ([`eval`]), training and export of agents, figures, and
//! the `sapo` CLI ([`cli`]).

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
pub mod plot;
pub mod ppo;
pub mod problem;
pub mod reference;
pub mod rl;
pub mod search;

pub use problem::{Instance, Metrics, Pair, Shape, Source, Split, Surrogate};

pub use error::Error;
