//! Generalised advantage estimation (Schulman et al. 2016), as in the cleanRL PPO that
//! Lutz et al. (2024) built on.
//!
//! For a rollout of `T` steps of `E` parallel environments (index `t * E + e`):
//!
//! ```text
//! delta_t = r_t + gamma * V_{t+1} * (1 - done_t) - V_t
//! A_t     = delta_t + gamma * lambda * (1 - done_t) * A_{t+1}
//! R_t     = A_t + V_t
//! ```
//!
//! where `done_t` means the episode ended with step `t` (no bootstrap across it) and
//! `V_T` is the value of the observation after the last step. With the one-step episodes of
//! the force environment every `done_t` is set, so `A_t = r_t - V_t`; the general recursion is
//! kept so that the trainer does not depend on that.

use super::PpoError;

/// Advantages and returns of one rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct Gae {
    /// `A_t`, length `T * E`.
    pub advantages: Vec<f64>,
    /// `R_t = A_t + V_t`, the value targets.
    pub returns: Vec<f64>,
}

/// GAE over a `T x E` rollout (`rewards`, `values`, `dones` of length `T * E`, step-major);
/// `last_values` (length `E`) bootstraps the step after the rollout.
pub fn gae(
    rewards: &[f64],
    values: &[f64],
    dones: &[bool],
    last_values: &[f64],
    gamma: f64,
    lambda: f64,
) -> Result<Gae, PpoError> {
    let e = last_values.len();
    let len = rewards.len();
    if e == 0 || !len.is_multiple_of(e) || values.len() != len || dones.len() != len {
        return Err(PpoError::Shape(format!(
            "gae: {} rewards, {} values, {} dones, {} environments",
            len,
            values.len(),
            dones.len(),
            e
        )));
    }
    let t_len = len / e;
    let mut advantages = vec![0.0; len];
    for env in 0..e {
        let mut next_adv = 0.0;
        let mut next_value = last_values[env];
        for t in (0..t_len).rev() {
            let i = t * e + env;
            let live = if dones[i] { 0.0 } else { 1.0 };
            let delta = rewards[i] + gamma * next_value * live - values[i];
            next_adv = delta + gamma * lambda * live * next_adv;
            advantages[i] = next_adv;
            next_value = values[i];
        }
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    Ok(Gae {
        advantages,
        returns,
    })
}
