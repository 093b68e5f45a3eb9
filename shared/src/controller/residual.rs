//! What the actuators did: from the gap measured after a plan was applied, the force error of
//! every actuator, and which ones did not act as commanded (dead, stuck, saturated).
//!
//! The plant is linear: the controller predicts `psi_pred = psi + U F` for its commanded
//! forces `F`; the measured gap is `psi_meas = psi + U F_act + noise`. The residual
//! `r = psi_meas - psi_pred = U (F_act - F) + noise` is fitted by least squares over all `m`
//! actuators (`n >> m`), `e = (U^T U)^-1 U^T r` (f64, Cholesky of the Gram matrix), with the
//! noise level estimated from what the fit leaves, `s^2 = |r - U e|^2 / (n - m)`. Actuator `j`
//! is flagged when its force error is both significant and large:
//!
//! ```text
//!   |e_j| > SIGMAS * s * sqrt((U^T U)^-1_jj)                         (significant)
//!   and ( |e_j| > MIN_SHARE * (hi_j - lo_j)  or  |e_j| max_i |U_ij| > gap_floor )  (large)
//! ```
//!
//! with `gap_floor` the plan's predicted max gap: an error whose own effect on the gap is as
//! large as the whole predicted gap is worth a re-plan even when the force is small.
//!
//! A dead actuator shows `e_j = -F_j`, a stuck one `e_j = f_stuck - F_j`, one that saturates
//! below its command the shortfall. An actuator commanded to a force it delivers is never
//! flagged, whatever the noise ([`SIGMAS`] standard errors), and a small error under
//! [`MIN_SHARE`] of the force range is not worth a re-plan. Its delivered force is estimated
//! as `F_j + e_j`.

use crate::plant::Plant;
use crate::M_MAX;

/// Standard errors a force error must exceed to be flagged.
pub const SIGMAS: f64 = 8.0;
/// Share of an actuator's force range a force error must exceed to be flagged.
pub const MIN_SHARE: f64 = 0.05;

/// The fit of one measurement.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ForceErrors {
    /// Estimated force error (delivered minus commanded, lbf) per actuator.
    pub error: [f32; M_MAX],
    /// Flagged actuators as a bit mask (bit `j`).
    pub flagged: u32,
    /// Estimated noise standard deviation per gap component.
    pub sigma: f32,
    /// Largest absolute residual component.
    pub max_residual: f32,
}

/// The Gram matrix `U^T U` is singular (two actuators act alike): no fit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Singular;

/// Fits the residual `r` (length n) over the plant's actuators (see the module docs).
/// Never inlined: its ~3 KB of locals must only be on the stack while it runs.
#[inline(never)]
pub fn force_errors(
    plant: &Plant<'_, f32>,
    r: &[f32],
    gap_floor: f32,
) -> Result<ForceErrors, Singular> {
    let (n, m) = (plant.n(), plant.m());
    let mut g = [[0f64; M_MAX]; M_MAX];
    let mut b = [0f64; M_MAX];
    for j in 0..m {
        let cj = plant.column(j);
        b[j] = cj.iter().zip(r).map(|(&u, &v)| u as f64 * v as f64).sum();
        for k in 0..=j {
            let ck = plant.column(k);
            let s: f64 = cj.iter().zip(ck).map(|(&a, &c)| a as f64 * c as f64).sum();
            g[j][k] = s;
            g[k][j] = s;
        }
    }
    // Cholesky G = L L^T in place: L overwrites the lower triangle of G (the Gram matrix is
    // 2.6 KB of stack; one copy only, the controller's stack is tight).
    let l = &mut g;
    for j in 0..m {
        let gjj = l[j][j];
        let mut d = gjj;
        for k in 0..j {
            d -= l[j][k] * l[j][k];
        }
        if !(d > 1e-12 * gjj) || !(d > 0.0) {
            return Err(Singular);
        }
        let dj = libm::sqrt(d);
        l[j][j] = dj;
        for i in j + 1..m {
            let mut s = l[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            l[i][j] = s / dj;
        }
    }
    // e = G^-1 b: forward then back substitution.
    let mut y = [0f64; M_MAX];
    for i in 0..m {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i][k] * y[k];
        }
        y[i] = s / l[i][i];
    }
    let mut e = [0f64; M_MAX];
    for i in (0..m).rev() {
        let mut s = y[i];
        for k in i + 1..m {
            s -= l[k][i] * e[k];
        }
        e[i] = s / l[i][i];
    }
    let rr: f64 = r.iter().map(|&v| v as f64 * v as f64).sum();
    let fit: f64 = (0..m).map(|j| e[j] * b[j]).sum();
    let dof = n.saturating_sub(m).max(1) as f64;
    let sigma = libm::sqrt((rr - fit).max(0.0) / dof);
    let mut out = ForceErrors {
        error: [0.0; M_MAX],
        flagged: 0,
        sigma: sigma as f32,
        max_residual: r.iter().fold(0f32, |a, v| a.max(v.abs())),
    };
    for j in 0..m {
        // (G^-1)_jj = |L^-1 e_j|^2.
        let mut z = [0f64; M_MAX];
        let mut inv_jj = 0.0;
        for i in j..m {
            let mut s = if i == j { 1.0 } else { 0.0 };
            for k in j..i {
                s -= l[i][k] * z[k];
            }
            z[i] = s / l[i][i];
            inv_jj += z[i] * z[i];
        }
        let (lo, hi) = plant.bounds(j);
        let ej = libm::fabs(e[j]);
        let significant = ej > SIGMAS * sigma * libm::sqrt(inv_jj);
        // Large: a share of the force range, or an effect on the gap as large as the plan's
        // predicted max gap (a small force can matter on a stiff station).
        let col_max = plant.column(j).iter().fold(0f32, |a, u| a.max(u.abs())) as f64;
        let large = ej > MIN_SHARE * (hi as f64 - lo as f64) || ej * col_max > gap_floor as f64;
        out.error[j] = e[j] as f32;
        if significant && large {
            out.flagged |= 1 << j;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    const N: usize = 60;
    const M: usize = 5;

    fn u() -> [f32; N * M] {
        core::array::from_fn(|i| {
            let (j, k) = (i / N, i % N);
            let d = k as f32 - 12.0 * j as f32 - 6.0;
            1e-3 * libm::expf(-d * d / 40.0)
        })
    }

    #[test]
    fn a_dead_and_a_stuck_actuator_are_flagged_and_noise_is_not() {
        let u = u();
        let p = Plant::new(N, M, &u, &[-1000.0; M], &[1000.0; M]).unwrap();
        let mut noise = 0x1234_5678u32;
        let mut r = [0f32; N];
        let mut residual = |err: [f32; M], amp: f32| {
            for (i, v) in r.iter_mut().enumerate() {
                noise ^= noise << 13;
                noise ^= noise >> 17;
                noise ^= noise << 5;
                let w = (noise as f32 / u32::MAX as f32 - 0.5) * 2.0 * amp;
                *v = (0..M).map(|j| u[j * N + i] * err[j]).sum::<f32>() + w;
            }
            force_errors(&p, &r, f32::INFINITY).unwrap()
        };
        // Clean (noise only): nothing flagged, errors near zero.
        let f = residual([0.0; M], 1e-4);
        assert_eq!(f.flagged, 0, "{f:?}");
        assert!(f.sigma > 1e-5 && f.sigma < 1e-4, "{}", f.sigma);
        // Actuator 2 dead while commanded 400 lbf: error -400.
        let f = residual([0.0, 0.0, -400.0, 0.0, 0.0], 1e-4);
        assert_eq!(f.flagged, 1 << 2);
        assert!((f.error[2] + 400.0).abs() < 20.0, "{}", f.error[2]);
        // Actuator 4 stuck 250 lbf off, a small 30 lbf error on 0 is not worth a re-plan...
        let f = residual([30.0, 0.0, 0.0, 0.0, 250.0], 1e-5);
        assert_eq!(f.flagged, 1 << 4);
        // ... unless its effect on the gap is as large as the plan's predicted max gap.
        let col0 = u[..N].iter().fold(0f32, |a, v| a.max(v.abs()));
        let g = force_errors(&p, &r, 20.0 * col0).unwrap();
        assert_eq!(g.flagged, 1 | (1 << 4), "{g:?}");
        // Two actuators that act alike: no fit.
        let mut same = u;
        same.copy_within(0..N, N);
        let q = Plant::new(N, M, &same, &[-1000.0; M], &[1000.0; M]).unwrap();
        assert_eq!(force_errors(&q, &r, f32::INFINITY), Err(Singular));
    }
}
