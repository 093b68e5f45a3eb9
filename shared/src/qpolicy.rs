//! The learned placement policies as [`Policy`]s of the episode: the quantised Q-network (int8 weights, int16 activations) the
//! controller runs ([`QNetPolicy`]) and the same network with f32 weights ([`F32NetPolicy`],
//! the host's reference and the exporter's calibration driver).
//!
//! Both read the projection state of the step ([`crate::state::ProjectionState`]): the row of
//! candidate `e` is `features_row(e, delta)` = `[u_o,norm^e | psi_o,norm (| delta_norm)]`, with
//! `delta` the gap of the current LP solution in the `paper+delta` variant. The score of `e` is
//! its advantage (argmax Q = argmax A), so with `check_top = 1` the episode takes the argmax.
//!
//! **Note:** the quantised policy computes the shared blocks' layer-1 product once per step
//! ([`QNet::begin_step`]) and only the `u` block per candidate. Its buffers
//! ([`QNetBuffers`], ~12 KB for f32) are borrowed, so that on the controller they live in a
//! `static`; the f32 policy keeps its own (it runs on the host).

use crate::episode::StepContext;
use crate::policy::{Policy, PolicyError};
use crate::qnet::{F32Net, Features, QNet, QNetError, QScratch, BLOCKS_MAX};
use crate::real::Real;
use crate::{M_MAX, N_MAX};

fn model_error(e: QNetError) -> PolicyError {
    match e {
        QNetError::NonFinite(..) => PolicyError::Model("qnet: non-finite feature"),
        QNetError::Length(..) => PolicyError::Mismatch("qnet: feature length"),
        QNetError::NoStep => PolicyError::Model("qnet: row before step"),
        QNetError::NoCandidate => PolicyError::Model("qnet: no candidate"),
    }
}

/// Checks the network against the step; returns the candidate mask and the `delta` block.
fn prepare<'c, T: Real>(
    ctx: &'c StepContext<'_, T>,
    n: usize,
    m: usize,
    features: Features,
) -> Result<(u32, Option<&'c [T]>), PolicyError> {
    if ctx.state.is_none() {
        return Err(PolicyError::NeedsState);
    }
    if ctx.plant.n() != n {
        return Err(PolicyError::Mismatch("n"));
    }
    if ctx.plant.m() != m {
        return Err(PolicyError::Mismatch("m"));
    }
    let all = if m >= 32 { u32::MAX } else { (1u32 << m) - 1 };
    let candidates = !ctx.chosen & all;
    let delta = match features {
        Features::PaperDelta => Some(ctx.lp.delta()),
        Features::Paper => None,
    };
    Ok((candidates, delta))
}

/// The working memory of [`QNetPolicy`] (`(3 T + 4 f32) x N_MAX` bytes plus the quantised
/// scratch), separate from the policy so that the controller can keep it in a `static`:
/// [`QNetBuffers::new`] is `const` and all-zero, so such a static costs no flash.
#[derive(Clone, Debug)]
pub struct QNetBuffers<T: Real> {
    scratch: QScratch,
    row: [T; BLOCKS_MAX * N_MAX],
    shared: [f32; (BLOCKS_MAX - 1) * N_MAX],
    u: [f32; N_MAX],
    u2: [f32; N_MAX],
}

impl<T: Real> Default for QNetBuffers<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real> QNetBuffers<T> {
    /// Zeroed buffers.
    pub const fn new() -> Self {
        QNetBuffers {
            scratch: QScratch::new(),
            row: [T::ZERO; BLOCKS_MAX * N_MAX],
            shared: [0.0; (BLOCKS_MAX - 1) * N_MAX],
            u: [0.0; N_MAX],
            u2: [0.0; N_MAX],
        }
    }
}

/// The quantised Q-network as a policy (the controller's), working in borrowed buffers.
#[derive(Debug)]
pub struct QNetPolicy<'a, 'b, T: Real> {
    net: QNet<'a>,
    buf: &'b mut QNetBuffers<T>,
}

impl<'a, 'b, T: Real> QNetPolicy<'a, 'b, T> {
    /// Wraps a parsed network and its working memory.
    pub fn new(net: QNet<'a>, buf: &'b mut QNetBuffers<T>) -> Self {
        QNetPolicy { net, buf }
    }

    /// The network.
    pub fn net(&self) -> &QNet<'a> {
        &self.net
    }
}

impl<T: Real> Policy<T> for QNetPolicy<'_, '_, T> {
    fn needs_state(&self) -> bool {
        true
    }

    fn rank(
        &mut self,
        ctx: &StepContext<'_, T>,
        scores: &mut [T; M_MAX],
    ) -> Result<(), PolicyError> {
        let (n, m, features) = (self.net.n(), self.net.m(), self.net.features());
        let (candidates, delta) = prepare(ctx, n, m, features)?;
        let Some(state) = ctx.state else {
            return Err(PolicyError::NeedsState);
        };
        if candidates == 0 {
            return Ok(());
        }
        let d = features.blocks() * n;
        let first = candidates.trailing_zeros() as usize;
        let QNetBuffers {
            scratch,
            row,
            shared,
            ..
        } = &mut *self.buf;
        state
            .features_row(first, delta, &mut row[..d])
            .map_err(|_| PolicyError::Mismatch("state row"))?;
        for (o, &v) in shared[..d - n].iter_mut().zip(&row[n..d]) {
            *o = v.to_f32();
        }
        self.net
            .begin_step(&shared[..d - n], scratch)
            .map_err(model_error)?;
        // Candidates are scored two at a time (one pass over the weights for both).
        let mut pending: Option<usize> = None;
        for e in 0..m {
            if candidates & (1 << e) == 0 {
                continue;
            }
            let QNetBuffers {
                scratch,
                row,
                u,
                u2,
                ..
            } = &mut *self.buf;
            // Only the candidate block differs between the rows of a step.
            state
                .candidate_block(e, &mut row[..n])
                .map_err(|_| PolicyError::Mismatch("state row"))?;
            let dst = if pending.is_none() {
                &mut u[..n]
            } else {
                &mut u2[..n]
            };
            for (o, &v) in dst.iter_mut().zip(&row[..n]) {
                *o = v.to_f32();
            }
            match pending.take() {
                None => pending = Some(e),
                Some(a) => {
                    let (sa, sb) = self
                        .net
                        .row_advantage_pair(&u[..n], &u2[..n], scratch)
                        .map_err(model_error)?;
                    scores[a] = T::from_f32(sa);
                    scores[e] = T::from_f32(sb);
                }
            }
        }
        if let Some(a) = pending {
            let QNetBuffers { scratch, u, .. } = &mut *self.buf;
            scores[a] = T::from_f32(
                self.net
                    .row_advantage(&u[..n], scratch)
                    .map_err(model_error)?,
            );
        }
        Ok(())
    }
}

/// The f32-weight network as a policy (host reference, calibration).
#[derive(Clone, Debug)]
pub struct F32NetPolicy<'a, T: Real> {
    net: F32Net<'a>,
    n: usize,
    m: usize,
    features: Features,
    row: [T; BLOCKS_MAX * N_MAX],
    rowf: [f32; BLOCKS_MAX * N_MAX],
}

impl<'a, T: Real> F32NetPolicy<'a, T> {
    /// Wraps a network for rows of `features.blocks()` blocks of `n`, and `m` candidates.
    pub fn new(
        net: F32Net<'a>,
        n: usize,
        m: usize,
        features: Features,
    ) -> Result<Self, PolicyError> {
        if n == 0 || n > N_MAX || m == 0 || m > M_MAX {
            return Err(PolicyError::Mismatch("n or m out of range"));
        }
        if net.in_dim() != features.blocks() * n {
            return Err(PolicyError::Mismatch("in_dim != blocks * n"));
        }
        Ok(F32NetPolicy {
            net,
            n,
            m,
            features,
            row: [T::ZERO; BLOCKS_MAX * N_MAX],
            rowf: [0.0; BLOCKS_MAX * N_MAX],
        })
    }

    /// Writes the f32 row of candidate `e` at this step into the internal buffer and returns
    /// it (the calibration reads rows this way).
    pub fn row_of(&mut self, ctx: &StepContext<'_, T>, e: usize) -> Result<&[f32], PolicyError> {
        let (_, delta) = prepare(ctx, self.n, self.m, self.features)?;
        let Some(state) = ctx.state else {
            return Err(PolicyError::NeedsState);
        };
        let d = self.features.blocks() * self.n;
        state
            .features_row(e, delta, &mut self.row[..d])
            .map_err(|_| PolicyError::Mismatch("state row"))?;
        for (o, &v) in self.rowf[..d].iter_mut().zip(&self.row[..d]) {
            *o = v.to_f32();
        }
        Ok(&self.rowf[..d])
    }
}

impl<T: Real> Policy<T> for F32NetPolicy<'_, T> {
    fn needs_state(&self) -> bool {
        true
    }

    fn rank(
        &mut self,
        ctx: &StepContext<'_, T>,
        scores: &mut [T; M_MAX],
    ) -> Result<(), PolicyError> {
        let (candidates, _) = prepare(ctx, self.n, self.m, self.features)?;
        for e in 0..self.m {
            if candidates & (1 << e) == 0 {
                continue;
            }
            let net = self.net;
            let row = self.row_of(ctx, e)?;
            let a = net.forward(row, None, None).map_err(model_error)?;
            scores[e] = T::from_f32(a);
        }
        Ok(())
    }
}
