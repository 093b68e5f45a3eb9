//! The force-vector environment of Lutz et al. (2024), batched over many episodes at once.
//!
//! Their environment (`FuselageActuators-v22`, surrogate mode) is a one-step episode:
//!
//! 1. observation: the initial gap vector `psi` of a random (source, target) pair of training
//!    shapes, `n = 354` values;
//! 2. action: one value per actuator position (`m = 18`) in `[-1, 1]`, scaled to the force
//!    bounds (`+-1000` lbf);
//! 3. all but the `n_actuators` values of largest magnitude are set to zero (their
//!    `argsort(|a|)[:m - n] = 0`);
//! 4. the gap after the forces is `delta = psi + U F`;
//! 5. reward `max(1 - err(delta) / err(psi), -1)` with `err` the root-mean-square gap; the
//!    episode ends.
//!
//! Here one call of [`ForceEnv::step`] runs a whole batch of such episodes as matrix products:
//! the gaps are the columns of an `n x B` matrix, `Delta = Psi + U F` with `F` the `m x B`
//! force matrix. The per-episode work outside the products is the top-`n` selection over 18
//! values.
//!
//! **Note (choices where their code is silent or differs):**
//! - Ranking uses the magnitude of the *raw* action (before clipping), as their `argsort`
//!   does; ties (probability zero for Gaussian samples) keep the lower actuator index.
//! - The kept values are clipped to `[-1, 1]` before scaling (the Box action space; their
//!   script does not clip, the sampled noise is tiny there). Clipping makes the force
//!   bounds hold for every sample.
//! - Scaling is sign-wise, `F_j = a_j hi_j` for `a_j >= 0` and `F_j = -a_j lo_j` otherwise: for
//!   the data set's symmetric `+-1000` lbf this is exactly their `1000 a`, and for asymmetric
//!   bounds a zero action still means zero force.

use super::PpoError;
use crate::problem::Surrogate;
use nalgebra::DMatrix;

/// How an action becomes forces: keep the `n_actuators` largest `|a_j|`, clip to `[-1, 1]`,
/// scale sign-wise to the bounds.
#[derive(Clone, Debug, PartialEq)]
pub struct ForceMap {
    n_actuators: usize,
    /// Force for action `+1` per actuator (`hi_j`).
    up: Vec<f64>,
    /// Force magnitude for action `-1` per actuator (`-lo_j`).
    down: Vec<f64>,
}

impl ForceMap {
    /// A map for bounds `lo <= F <= hi` (each containing zero) keeping `n_actuators` values.
    pub fn new(lo: &[f64], hi: &[f64], n_actuators: usize) -> Result<ForceMap, PpoError> {
        let m = hi.len();
        if lo.len() != m || m == 0 || m > sapo_core::M_MAX {
            return Err(PpoError::Config {
                field: "bounds",
                reason: format!(
                    "{} lower / {m} upper bounds (at most {})",
                    lo.len(),
                    sapo_core::M_MAX
                ),
            });
        }
        if let Some(j) = (0..m)
            .find(|&j| !(lo[j] <= 0.0 && hi[j] >= 0.0 && lo[j].is_finite() && hi[j].is_finite()))
        {
            return Err(PpoError::Config {
                field: "bounds",
                reason: format!("bounds of actuator {j} are not finite around zero"),
            });
        }
        if n_actuators == 0 || n_actuators > m {
            return Err(PpoError::Config {
                field: "n_actuators",
                reason: format!("{n_actuators} outside 1..={m}"),
            });
        }
        Ok(ForceMap {
            n_actuators,
            up: hi.to_vec(),
            down: lo.iter().map(|l| -l).collect(),
        })
    }

    /// Action dimension.
    pub fn m(&self) -> usize {
        self.up.len()
    }

    /// How many actuators an action may use.
    pub fn n_actuators(&self) -> usize {
        self.n_actuators
    }

    /// Lower force bounds.
    pub fn lo(&self) -> Vec<f64> {
        self.down.iter().map(|d| -d).collect()
    }

    /// Upper force bounds.
    pub fn hi(&self) -> &[f64] {
        &self.up
    }

    /// Forces (lbf) of one action: top-`n_actuators` by `|a|`, clipped to `[-1, 1]`, scaled.
    /// `action` and `out` have length `m` (extra entries are ignored).
    pub fn forces_of(&self, action: &[f64], out: &mut [f64]) {
        let m = self.m().min(action.len()).min(out.len());
        let mut keep = [false; sapo_core::M_MAX];
        select_top_n(&action[..m], self.n_actuators, &mut keep[..m]);
        for j in 0..m {
            out[j] = if keep[j] {
                let a = action[j].clamp(-1.0, 1.0);
                if a >= 0.0 {
                    a * self.up[j]
                } else {
                    a * self.down[j]
                }
            } else {
                0.0
            };
        }
    }
}

/// The batched one-step environment: the surrogate `U` and the [`ForceMap`].
#[derive(Clone, Debug)]
pub struct ForceEnv {
    n: usize,
    map: ForceMap,
    /// `U`, `n x m`.
    u: DMatrix<f64>,
}

/// The outcome of a batch of episodes.
#[derive(Clone, Debug, PartialEq)]
pub struct StepOutcome {
    /// Reward per episode, `max(1 - err / err_initial, -1)`.
    pub rewards: Vec<f64>,
    /// RMS gap after the forces, per episode.
    pub rmsg: Vec<f64>,
    /// Forces applied (lbf), `m` per episode, episode-major.
    pub forces: Vec<f64>,
}

impl ForceEnv {
    /// An environment on `surrogate` that keeps the `n_actuators` largest actions.
    pub fn new(surrogate: &Surrogate, n_actuators: usize) -> Result<ForceEnv, PpoError> {
        let (n, m) = (surrogate.n, surrogate.m);
        if n == 0 || m == 0 || surrogate.u.len() != n * m || surrogate.hi.len() != m {
            return Err(PpoError::Config {
                field: "surrogate",
                reason: format!("U has {} entries for n = {n}, m = {m}", surrogate.u.len()),
            });
        }
        let map = ForceMap::new(&surrogate.lo, &surrogate.hi, n_actuators)?;
        Ok(ForceEnv {
            n,
            map,
            u: DMatrix::from_column_slice(n, m, &surrogate.u),
        })
    }

    /// Gap components per episode.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Action dimension (candidate actuator positions).
    pub fn m(&self) -> usize {
        self.map.m()
    }

    /// The action-to-force map.
    pub fn force_map(&self) -> &ForceMap {
        &self.map
    }

    /// Runs `B` episodes: `psi` is `n x B` (column `b` = the initial gap of episode `b`),
    /// `err_initial[b]` its RMS gap, `actions` is episode-major `B x m` (raw samples).
    pub fn step(
        &self,
        psi: &DMatrix<f64>,
        err_initial: &[f64],
        actions: &[f64],
    ) -> Result<StepOutcome, PpoError> {
        let (b, m) = (psi.ncols(), self.m());
        if psi.nrows() != self.n || err_initial.len() != b || actions.len() != b * m {
            return Err(PpoError::Shape(format!(
                "step: psi {}x{}, {} initial errors, {} actions for n = {}, m = {}",
                psi.nrows(),
                b,
                err_initial.len(),
                actions.len(),
                self.n,
                m
            )));
        }
        let mut forces = vec![0.0; b * m];
        for (a, f) in actions.chunks_exact(m).zip(forces.chunks_exact_mut(m)) {
            self.map.forces_of(a, f);
        }
        // F is m x B column-major: the episode-major force buffer as it is.
        let f = DMatrix::from_column_slice(m, b, &forces);
        let mut delta = psi.clone();
        delta.gemm(1.0, &self.u, &f, 1.0);
        let rmsg: Vec<f64> = delta.column_iter().map(|c| rms(c.as_slice())).collect();
        let rewards = rmsg
            .iter()
            .zip(err_initial)
            .map(|(&e, &e0)| reward(e, e0))
            .collect();
        Ok(StepOutcome {
            rewards,
            rmsg,
            forces,
        })
    }
}

/// Marks in `keep` the `n` entries of `action` largest in magnitude (ties: lower index first).
pub fn select_top_n(action: &[f64], n: usize, keep: &mut [bool]) {
    let m = action.len().min(keep.len());
    let mut order = [0usize; sapo_core::M_MAX];
    let order = &mut order[..m.min(sapo_core::M_MAX)];
    for (j, o) in order.iter_mut().enumerate() {
        *o = j;
    }
    // Descending |a|, stable, so equal magnitudes keep index order. NaN ranks last.
    order.sort_by(|&i, &j| {
        let (a, b) = (action[i].abs(), action[j].abs());
        b.partial_cmp(&a)
            .unwrap_or_else(|| a.is_nan().cmp(&b.is_nan()))
    });
    keep.iter_mut().for_each(|k| *k = false);
    for &j in order.iter().take(n) {
        keep[j] = true;
    }
}

/// Root-mean-square of a gap vector (0 for an empty one).
pub fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// Their reward: `max(1 - err_new / err_initial, -1)` (1 for a perfect fit; an already perfect
/// initial gap gives 0 unless the forces make it worse, then -1).
pub fn reward(err_new: f64, err_initial: f64) -> f64 {
    if err_initial > 0.0 {
        (1.0 - err_new / err_initial).max(-1.0)
    } else if err_new > 0.0 {
        -1.0
    } else {
        0.0
    }
}
