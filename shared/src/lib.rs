//! # sapo-core
//!
//! The `no_std`, heap-free core of sapo, the shape-control actuator placement and drive system
//! for composite fuselage assembly. It runs unchanged on the Cortex-M4F actuator controller
//! (`f32`) and on the host (`f64`).
//!
//! The tree is grouped by concern, each layer using only those before it:
//!
//! - [`real`], [`plant`], [`clock`], [`crc`]: the number type (`f32` or `f64`), the linear
//!   surrogate `delta = psi + U F` as a borrowed, validated view, the controller's tick
//!   counter, and the CRCs of frames and blobs.
//! - [`lp`]: the max-gap force LP (eq. 6 of the SAPO-RL paper), an exact bounded primal
//!   active-set method on the `k + 1 <= 19` variables, warm-started as actuators are added;
//!   its dense kernels ([`lp::linalg`]) and its optimality certificate ([`lp::cert`]).
//! - [`plan`]: placement. The MDP state of SAPO-RL ([`plan::state`]), greedy (eq. 7), fixed
//!   orders and the [`plan::policy::Policy`] trait ([`plan::policy`]), one placement episode
//!   ([`plan::episode`]), and the planner's search over sets that generalises it
//!   ([`plan::planner`]: the plain policy as the incumbent, a beam of width W with the top K
//!   candidates LP-checked per node, a 1-swap local search, under an LP-solve budget and a
//!   deadline).
//! - [`net`]: the int8 Q-network and its f32 twin ([`net::qnet`]) as policies
//!   ([`net::qpolicy`]).
//! - [`model`]: what the host bakes into the image: the weight and surrogate blobs
//!   ([`model::blob`]) and the quantiser that writes the weights ([`model::quantise`]).
//! - [`wire`]: the link's frames ([`wire::frame`]) and messages ([`wire::msg`]).
//! - [`controller`]: the controller state machine that serves plans over the link, and the
//!   closed loop's residual fit ([`controller::residual`]).
//!
//! Capacities are compile-time constants ([`N_MAX`], [`M_MAX`]); sizes are runtime values below
//! them. Nothing here allocates or panics on input: bad input is a typed error.
#![cfg_attr(not(any(test, feature = "std")), no_std)]
#![deny(missing_docs)]
#![warn(clippy::unwrap_used)]
// `!(a < b)` is deliberate throughout: it is true for NaN, which must take the error path.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod clock;
pub mod controller;
pub mod crc;
pub mod lp;
pub mod model;
pub mod net;
pub mod plan;
pub mod plant;
pub mod profile;
pub mod real;
pub mod wire;

pub use real::Real;

/// Largest number of gap components (2 x edge nodes) the core is built for.
pub const N_MAX: usize = 512;
/// Largest number of candidate actuator positions.
pub const M_MAX: usize = 18;
/// Largest LP dimension: the forces of up to [`M_MAX`] actuators plus the max gap `d`.
pub const K_MAX: usize = M_MAX + 1;
