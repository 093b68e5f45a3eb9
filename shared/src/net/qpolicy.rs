//! The learned placement policies as [`Policy`]s of the episode: the quantised Q-network (int8 weights, int16 activations) the
//! controller runs ([`QNetPolicy`]) and the same network with f32 weights ([`F32NetPolicy`],
//! the host's reference and the exporter's calibration driver).
//!
//! Both read the projection state of the step ([`crate::plan::state::ProjectionState`]): the row of
//! candidate `e` is `features_row(e, delta)` = `[u_o,norm^e | psi_o,norm (| delta_norm)]`, with
//! `delta` the gap of the current LP solution in the `paper+delta` variants. The score of `e` is
//! its advantage (argmax Q = argmax A), so with `check_top = 1` the episode takes the argmax; in
//! the `duals` variants the advantage has the LP-duals term `w_r r_e` (see
//! [`crate::net::qnet::Features`]), added here in f32 after the network.
//!
//! **Note:** the quantised policy computes the shared blocks' layer-1 product once per step
//! ([`QNet::begin_step`]) and gets the `u` block's through a fold of layer 1 with `U` and the
//! state's Gram-Schmidt history (see [`QNetPolicy`]): `O(H1 m k)` per step instead of `O(H1 n
//! m)`, which took the policy from 54 to 24 ms of an M = 10 episode at 168 MHz. Its buffers
//! ([`QNetBuffers`], ~31 KB) are borrowed, so that on the controller they live in a `static`;
//! the f32 policy keeps its own (it runs on the host).

use crate::lp::LpSolver;
use crate::net::qnet::{
    round_half_away, F32Net, Features, QNet, QNetError, QScratch, BLOCKS_MAX, H_MAX,
};
use crate::plan::episode::StepContext;
use crate::plan::policy::{Policy, PolicyError};
use crate::plan::state::ProjectionState;
use crate::plant::Plant;
use crate::profile::{self, Phase};
use crate::real::Real;
use crate::{M_MAX, N_MAX};
use core::marker::PhantomData;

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
    let delta = features.delta().then(|| ctx.lp.delta());
    Ok((candidates, delta))
}

/// The LP-duals feature of the `duals` variants (see [`Features`]): `out[e] = g_e / max g`
/// for the candidates (bits of `candidates`), 0 for the others, `g` the LP's first-order
/// gains ([`LpSolver::first_order_gains`], `O(k^3 + k m)`). All 0 when the LP has no
/// factorable solution (it always has one after a successful solve) or every gain is 0: the
/// network's own scores then decide. The trainer computes its feature with this same function.
pub fn duals_feature<T: Real>(
    plant: &Plant<'_, T>,
    lp: &LpSolver<T>,
    candidates: u32,
    out: &mut [f32; M_MAX],
) {
    *out = [0.0; M_MAX];
    let m = plant.m().min(M_MAX);
    let mut g = [T::ZERO; M_MAX];
    if !lp.first_order_gains(plant, &mut g[..m]) {
        return;
    }
    let mut top = T::ZERO;
    for (e, &v) in g[..m].iter().enumerate() {
        if candidates & (1 << e) != 0 && v > top {
            top = v;
        }
    }
    if !(top > T::ZERO) {
        return;
    }
    for (e, &v) in g[..m].iter().enumerate() {
        if candidates & (1 << e) != 0 {
            out[e] = (v / top).to_f32().clamp(0.0, 1.0);
        }
    }
}

/// Adds the LP-duals term `w r_e` ([`duals_feature`]) to the candidates' scores.
fn add_duals_term<T: Real>(
    ctx: &StepContext<'_, T>,
    candidates: u32,
    w: f32,
    scores: &mut [T; M_MAX],
) {
    let mut r = [0f32; M_MAX];
    duals_feature(ctx.plant, ctx.lp, candidates, &mut r);
    for (e, (s, &r)) in scores.iter_mut().zip(&r).enumerate() {
        if candidates & (1 << e) != 0 {
            *s += T::from_f32(w * r);
        }
    }
}

/// The working memory of [`QNetPolicy`], separate from the policy so that the controller can
/// keep it in a `static`: [`QNetBuffers::new`] is `const` and all-zero, so such a static costs
/// no flash. Besides the quantised scratch it holds the fold of layer 1's `u` block through
/// `U` (`G`, computed once per network and plant by [`QNetPolicy::new`]) and its image of the
/// basis (`Y`, recomputed every step), `2 M_MAX H_MAX` f32 each way.
#[derive(Clone, Debug)]
pub struct QNetBuffers<T: Real> {
    scratch: QScratch,
    shared: [f32; (BLOCKS_MAX - 1) * N_MAX],
    /// `g[j h1 + c] = W1u[c] . u_j / s_u` (the `u`-block accumulator of the raw column `j`).
    g: [f32; M_MAX * H_MAX],
    /// `y[k h1 + c] = W1u[c] . q_k / s_u` for the basis vectors `q_k` of the step's state.
    y: [f32; M_MAX * H_MAX],
    z: [f32; H_MAX],
    acc: [i32; H_MAX],
    acc2: [i32; H_MAX],
    /// `(n, m, H1)` of the network and plant `g` was folded for.
    folded: Option<(usize, usize, usize)>,
    _state: PhantomData<T>,
}

impl<T: Real> Default for QNetBuffers<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Real> QNetBuffers<T> {
    /// Zeroed buffers (not folded for any network).
    pub const fn new() -> Self {
        QNetBuffers {
            scratch: QScratch::new(),
            shared: [0.0; (BLOCKS_MAX - 1) * N_MAX],
            g: [0.0; M_MAX * H_MAX],
            y: [0.0; M_MAX * H_MAX],
            z: [0.0; H_MAX],
            acc: [0; H_MAX],
            acc2: [0; H_MAX],
            folded: None,
            _state: PhantomData,
        }
    }
}

/// `z = G_e - sum_{k < kmax} coef_k[e] Y_k` (length `h`): layer 1's `u`-block accumulator of
/// column `e` projected off the first `kmax` basis vectors, unnormalised (see [`QNetPolicy`]).
fn fold_column<T: Real>(
    state: &ProjectionState<T>,
    g: &[f32],
    y: &[f32],
    e: usize,
    kmax: usize,
    h: usize,
    z: &mut [f32],
) {
    z[..h].copy_from_slice(&g[e * h..(e + 1) * h]);
    for k in 0..kmax {
        if let Some((_, _, coef)) = state.basis(k) {
            let c = coef[e].to_f32();
            if c != 0.0 {
                // `z - c y = z + (-c) y` exactly: the f32 kernel (assembly on the M4F).
                f32::mul_add1(&mut z[..h], &y[k * h..(k + 1) * h], -c);
            }
        }
    }
}

/// The quantised Q-network as a policy (the controller's), working in borrowed buffers.
///
/// # Layer 1 folded through `U`
/// The candidate block of a row is `P u_e / |P u_e|` (`P` = the projector off the chosen
/// span), and layer 1 is linear, so its `u`-block accumulator is
/// `W1u P u_e / (|P u_e| s_u) = (G_e - sum_k coef_k[e] Y_k) / |P u_e|` with `G = W1u U / s_u`
/// (folded once for the plant: `H1 x m`), `Y_k = W1u q_k / s_u = (G_{e_k} - sum_{i<k}
/// coef_i[e_k] Y_i) inv_k` from the Gram-Schmidt history of the state
/// ([`ProjectionState::basis`]). Per step that is `O(H1 m k)` multiply-adds instead of the `H1
/// n m` of multiplying every candidate's block: at n = 354, m = 18, H1 = 64 it removes ~90 %
/// of the forward pass. The accumulators are exact sums of the int8 weights times the real
/// inputs in f32 (rounded to the integer scale at the end), so the candidate block is not
/// rounded to int16 first: this differs from [`QNet::row_advantage`] by that input rounding
/// only (~1 LSB of the int16 code per term). The shared blocks (`psi`, `delta`), layer 2 and
/// the head are the integer path of [`QNet`], unchanged.
///
/// [`ProjectionState::basis`]: crate::plan::state::ProjectionState::basis
#[derive(Debug)]
pub struct QNetPolicy<'a, 'b, T: Real> {
    net: QNet<'a>,
    buf: &'b mut QNetBuffers<T>,
}

impl<'a, 'b, T: Real> QNetPolicy<'a, 'b, T> {
    /// Wraps a parsed network and its working memory, folding layer 1 through the plant's
    /// `U` (`H1 n m` multiply-adds; the controller does it once, at start-up).
    pub fn new(
        net: QNet<'a>,
        plant: &Plant<'_, T>,
        buf: &'b mut QNetBuffers<T>,
    ) -> Result<Self, PolicyError> {
        let (n, m, h) = (net.n(), net.m(), net.hidden().0);
        if plant.n() != n {
            return Err(PolicyError::Mismatch("n"));
        }
        if plant.m() != m {
            return Err(PolicyError::Mismatch("m"));
        }
        buf.folded = None;
        for j in 0..m {
            for (o, &u) in buf.shared[..n].iter_mut().zip(plant.column(j)) {
                *o = u.to_f32();
            }
            net.u_block_real_acc(&buf.shared[..n], &mut buf.g[j * h..(j + 1) * h])
                .map_err(model_error)?;
        }
        buf.folded = Some((n, m, h));
        Ok(QNetPolicy { net, buf })
    }

    /// Wraps buffers that [`QNetPolicy::new`] already folded for this network and the same
    /// plant (the controller's per-request path: its network and plant never change). Only
    /// the dimensions can be checked here.
    pub fn prepared(net: QNet<'a>, buf: &'b mut QNetBuffers<T>) -> Result<Self, PolicyError> {
        if buf.folded != Some((net.n(), net.m(), net.hidden().0)) {
            return Err(PolicyError::Mismatch("layer-1 fold"));
        }
        Ok(QNetPolicy { net, buf })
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
        let h = self.net.hidden().0;
        let QNetBuffers {
            scratch,
            shared,
            g,
            y,
            z,
            acc,
            acc2,
            ..
        } = &mut *self.buf;
        // The shared blocks, once per step.
        let ds = (features.blocks() - 1) * n;
        {
            let _p = profile::span(Phase::PolicyShared);
            profile::ops(Phase::PolicyShared, h * ds);
            state
                .shared_blocks_f32(delta, &mut shared[..ds])
                .map_err(|_| PolicyError::Mismatch("state row"))?;
            self.net
                .begin_step(&shared[..ds], scratch)
                .map_err(model_error)?;
        }
        // Y_k from the Gram-Schmidt history.
        let kb = state.basis_len();
        let mut pending: Option<usize> = None;
        {
            let _fold = profile::span(Phase::PolicyFold);
            profile::ops(Phase::PolicyFold, h * kb * kb / 2);
            for k in 0..kb {
                let Some((e, inv, _)) = state.basis(k) else {
                    break;
                };
                fold_column(state, g, y, e as usize, k, h, z);
                let inv = inv.to_f32();
                for (yc, &zc) in y[k * h..(k + 1) * h].iter_mut().zip(&z[..h]) {
                    *yc = zc * inv;
                }
            }
            // Candidates, two at a time (one pass over layer 2's weights for both).
            for e in 0..m {
                if candidates & (1 << e) == 0 {
                    continue;
                }
                let dst = if pending.is_none() {
                    &mut acc[..h]
                } else {
                    &mut acc2[..h]
                };
                match state.candidate_inv_norm(e) {
                    None => dst.iter_mut().for_each(|a| *a = 0),
                    Some(inv) => {
                        profile::ops(Phase::PolicyFold, h * kb);
                        fold_column(state, g, y, e, kb, h, z);
                        let inv = inv.to_f32();
                        for (a, &zc) in dst.iter_mut().zip(&z[..h]) {
                            *a = round_half_away(zc * inv);
                        }
                    }
                }
                match pending.take() {
                    None => pending = Some(e),
                    Some(a) => {
                        let _p = profile::span(Phase::PolicyTail);
                        let (h1, h2) = self.net.hidden();
                        profile::ops(Phase::PolicyTail, 2 * h2 * (h1 + 1));
                        let (sa, sb) = self
                            .net
                            .advantage_pair_from_u_acc(&acc[..h], &acc2[..h], scratch)
                            .map_err(model_error)?;
                        scores[a] = T::from_f32(sa);
                        scores[e] = T::from_f32(sb);
                    }
                }
            }
        }
        if let Some(a) = pending {
            let _p = profile::span(Phase::PolicyTail);
            let (h1, h2) = self.net.hidden();
            profile::ops(Phase::PolicyTail, h2 * (h1 + 1));
            scores[a] = T::from_f32(
                self.net
                    .advantage_from_u_acc(&acc[..h], scratch)
                    .map_err(model_error)?,
            );
        }
        if features.duals() {
            let _p = profile::span(Phase::PolicyDuals);
            add_duals_term(ctx, candidates, self.net.duals_weight(), scores);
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
        if !features.duals() && net.duals_weight() != 0.0 {
            return Err(PolicyError::Mismatch(
                "duals weight without the duals features",
            ));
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
            .features_row(ctx.plant, e, delta, &mut self.row[..d])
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
        if self.features.duals() {
            add_duals_term(ctx, candidates, self.net.duals_weight(), scores);
        }
        Ok(())
    }
}
