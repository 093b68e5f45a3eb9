//! The run's settings, checked before anything is computed: every refusal is a
//! [`RlError::Config`] naming the option (an input error in `sapo train`).

use crate::problem::Instance;
use crate::rl::{RlError, TrainConfig};

/// Refuses settings the run cannot honour, its demonstrations files included.
pub(super) fn check(inst: &Instance, cfg: &TrainConfig) -> Result<(), RlError> {
    check_settings(inst, cfg)?;
    if cfg.hyper.dagger_rounds > 0 && cfg.demos_file.is_none() {
        return Err(RlError::Config(
            "--dagger-rounds needs the optima of a demonstrations file (not --no-demos)".into(),
        ));
    }
    Ok(())
}

/// The checks that do not depend on the demonstrations files (a caller runs them before it
/// builds the files).
pub(super) fn check_settings(inst: &Instance, cfg: &TrainConfig) -> Result<(), RlError> {
    let h = &cfg.hyper;
    let bad = |s: String| Err(RlError::Config(s));
    if cfg.episodes == 0 {
        return bad("--episodes must be positive".into());
    }
    if cfg.actuators == 0 || cfg.actuators > inst.surrogate.m {
        return bad(format!("--actuators must be in 1..={}", inst.surrogate.m));
    }
    if cfg.check_top as usize > inst.surrogate.m {
        return bad(format!("--check-top must be at most {}", inst.surrogate.m));
    }
    if let Some(s) = cfg.mg_spec {
        if !(s.is_finite() && s > 0.0) {
            return bad(format!("--mg-spec must be a positive number, got {s}"));
        }
    }
    if let Some(s) = h.select_spec {
        if !(s.is_finite() && s > 0.0) {
            return bad(format!("--select-spec must be a positive number, got {s}"));
        }
        if cfg.mg_spec.is_some() {
            return bad(
                "--select-spec is for count-mode runs; a spec-mode run already keeps the checkpoint with the fewest actuators".into(),
            );
        }
    }
    if !cfg.prefix_demos.is_empty() {
        // Prefix targets join the optima of a count-mode run's demonstrations file.
        if cfg.mg_spec.is_some() {
            return bad(
                "--prefix-demos-file is for count-mode runs; a spec-mode run takes its optima from --demos-file".into(),
            );
        }
        if cfg.demos_file.is_none() {
            return bad(
                "--prefix-demos-file adds to the optima of --demos-file, which is missing".into(),
            );
        }
    }
    if let Some(f) = h.average_from {
        if !(f.is_finite() && (0.0..1.0).contains(&f)) {
            return bad(format!(
                "--average-from is a fraction of the episodes in [0, 1), got {f}"
            ));
        }
    }
    if !(h.select_slack.is_finite() && h.select_slack >= 0.0) {
        return bad(format!(
            "--select-slack must be a non-negative number, got {}",
            h.select_slack
        ));
    }
    if !(h.margin.is_finite() && h.margin >= 0.0) {
        return bad(format!(
            "--margin must be a non-negative number, got {}",
            h.margin
        ));
    }
    if !(h.margin_weight.is_finite() && h.margin_weight >= 0.0) {
        return bad(format!(
            "--margin-weight must be a non-negative number, got {}",
            h.margin_weight
        ));
    }
    if !(h.rank_temperature.is_finite() && h.rank_temperature > 0.0) {
        return bad(format!(
            "--rank-temperature must be a positive number, got {}",
            h.rank_temperature
        ));
    }
    if let Some(r) = h.demo_ratio {
        if !(0.0..=1.0).contains(&r) {
            return bad(format!("--demo-ratio is a share in [0, 1], got {r}"));
        }
    }
    if h.dagger_rounds > 0 && cfg.mg_spec.is_some() {
        return bad(
            "--dagger-rounds labels the agent's own states by optimal completions of M-sets: a count-mode run".into(),
        );
    }
    if !(h.dagger_epochs.is_finite() && h.dagger_epochs >= 0.0) {
        return bad(format!(
            "--dagger-epochs must be a non-negative number, got {}",
            h.dagger_epochs
        ));
    }
    if h.replay == 0 {
        return bad("--replay must be positive".into());
    }
    if h.batch == 0 || h.update_every == 0 || h.target_every == 0 || h.n_step == 0 {
        return bad("batch, update interval, target interval and n-step must be positive".into());
    }
    if !h.lr.is_finite() || h.lr <= 0.0 || !(0.0..=1.0).contains(&h.gamma) {
        return bad("learning rate must be positive and gamma in [0, 1]".into());
    }
    if !(h.pretrain_lr_end_factor > 0.0 && h.pretrain_lr_end_factor <= 1.0) {
        return bad(format!(
            "--pretrain-lr-end-factor must be in (0, 1], got {}",
            h.pretrain_lr_end_factor
        ));
    }
    if !(0.0..=1.0).contains(&h.lr_end_factor) {
        return bad("the final learning-rate factor must be in [0, 1]".into());
    }
    if h.n_step > sapo_core::M_MAX {
        return bad(format!("n-step must be at most {}", sapo_core::M_MAX));
    }
    if !(0.0..=1.0).contains(&h.eps_start)
        || !(0.0..=1.0).contains(&h.eps_end)
        || !(0.0..=1.0).contains(&h.eps_fraction)
    {
        return bad("epsilon settings must be in [0, 1]".into());
    }
    Ok(())
}
