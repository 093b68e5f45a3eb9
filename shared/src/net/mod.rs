//! The learned policy's network: the int8-weight, int16-activation Q-network with its
//! fixed-point kernels and an f32 twin ([`qnet`]), and the two as [`crate::plan::policy::Policy`]s
//! of the episode and the planner ([`qpolicy`]).
//!
//! Above placement ([`crate::plan`]: the policy trait and the projection state it reads),
//! below the artefacts that store it ([`crate::model`]: the weight blob and the quantiser that
//! writes it) and the controller that runs it.

pub mod qnet;
pub mod qpolicy;
