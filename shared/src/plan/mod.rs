//! Placement: which actuators to use. The MDP state of SAPO-RL ([`state`]: `U` and `psi`
//! projected off the chosen span), the [`policy::Policy`] trait with greedy and the fixed
//! layouts ([`policy`]), one placement episode ([`episode`]) and the planner's search over
//! sets that generalises it ([`planner`]: beam, top-K LP check, 1-swap local search under an
//! LP budget and a deadline).
//!
//! Built on the LP ([`crate::lp`]) and the plant; the learned policies that plug into it live
//! in [`crate::net`], the controller that serves plans over the link in [`crate::controller`].
//! The planner's deadline reads a [`crate::clock::Clock`].

pub mod episode;
pub mod planner;
pub mod policy;
pub mod state;
