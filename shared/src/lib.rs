//! # sapo-core
//!
//! The `no_std`, heap-free core of sapo, the shape-control actuator placement and drive system
//! for composite fuselage assembly. It runs unchanged on the Cortex-M4F actuator controller
//! (`f32`) and on the host (`f64`):
//!
//! - [`plant`]: the linear surrogate `delta = psi + U F` as a borrowed, validated view.
//! - [`lp`]: the max-gap force LP (eq. 6 of the SAPO-RL paper), an exact bounded primal
//!   active-set method on the `k + 1 <= 19` variables, warm-started as actuators are added.
//! - [`cert`]: an optimality certificate (dual feasibility, complementary slackness, gap).
//! - [`linalg`]: the dense kernels the LP, the certificate and the state share (dot product,
//!   Gaussian elimination, Gauss-Jordan inverse, product-form update).
//! - [`state`]: the MDP state of SAPO-RL (U and psi projected off span(U_S), normalised).
//! - [`policy`]: greedy (eq. 7), fixed orders, uniform/all layouts; the [`policy::Policy`] trait.
//! - [`episode`]: one placement episode (to M actuators or an MG spec, optional top-K LP check).
//! - [`planner`]: the search over sets that generalises the episode: the plain policy as the
//!   incumbent, a beam of width W with the top K candidates LP-checked per node, and a 1-swap
//!   local search, under an LP-solve budget and a deadline.
//!
//! Capacities are compile-time constants ([`N_MAX`], [`M_MAX`]); sizes are runtime values below
//! them. Nothing here allocates or panics on input: bad input is a typed error.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(missing_docs)]
#![warn(clippy::unwrap_used)]
// `!(a < b)` is deliberate throughout: it is true for NaN, which must take the error path.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod blob;
pub mod cert;
pub mod controller;
pub mod crc;
pub mod episode;
pub mod frame;
pub mod linalg;
pub mod lp;
pub mod msg;
pub mod planner;
pub mod plant;
pub mod policy;
pub mod profile;
pub mod qnet;
pub mod qpolicy;
pub mod quantise;
pub mod real;
pub mod residual;
pub mod state;

pub use real::Real;

/// Largest number of gap components (2 x edge nodes) the core is built for.
pub const N_MAX: usize = 512;
/// Largest number of candidate actuator positions.
pub const M_MAX: usize = 18;
/// Largest LP dimension: the forces of up to [`M_MAX`] actuators plus the max gap `d`.
pub const K_MAX: usize = M_MAX + 1;
