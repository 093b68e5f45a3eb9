//! The D3QN learner of SAPO-RL (paper 3.4): dueling Q-network, Double DQN target from a target
//! network copied every `target_every` environment steps, Huber loss, Adam.
//!
//! ```text
//! a*  = argmax_{a unchosen in s'} Q_online(s', a)
//! y   = R + gamma^k Q_target(s', a*)      (no bootstrap when s' is terminal)
//! L   = Huber(Q_online(s, a) - y)  +  lambda_E * J_E
//! J_E = max_{a unchosen} [Q(s, a) + l(E, a)] - max_{a in E} Q(s, a)   (demonstrations only)
//! ```
//!
//! `R` is the reward of eq. 9 summed over the `k` steps of an n-step transition (`k = 1` in the
//! paper). `J_E` is the large-margin loss of DQfD (Hester et al. 2018) with `l = margin` for
//! every non-expert action, where the expert set `E` is the demonstrated action or, with
//! `set_margin`, every unchosen member of the certified optimal set (a set has no order, so
//! any of its members is an optimal next pick): it only acts on demonstration transitions, so
//! without `--demos` this is exactly the paper's D3QN.
//!
//! The large-margin loss only asks that the *best* expert beat every other action: once one
//! member of `E` is on top, the others get no gradient, so the ranking beyond the first choice
//! is left to chance. Two ranking losses ([`RankLoss`]) ask for the whole order instead:
//!
//! ```text
//! pairwise: J_E = mean_{e in E} relu(max_{a unchosen, not in E} Q(s, a) + margin - Q(s, e))
//! listwise: J_E = - mean_{e in E} log softmax_{a unchosen}(Q(s, a) / tau)_e
//! ```
//!
//! (every expert above every non-expert by the margin; or the softmax of the Q-values put on
//! the experts, ListNet with a uniform target over `E`).
//!
//! The minibatch's states are rebuilt from the replay snapshots and scored in one forward pass
//! over `batch x m` rows (see [`super::net`] for the split first layer).

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use rand::Rng;

use super::env::PlacementEnv;
use super::net::{masked_argmax, Arch, BatchTensors, StateBatch, Weights};
use super::replay::{Replay, Transition};
use super::{Hyper, RankLoss, RlError};

/// Additive penalty that removes chosen actuators from the margin maximum.
const MASKED: f32 = -1.0e4;

/// The online and target networks and the optimiser.
#[derive(Debug)]
pub struct D3qn {
    hyper: Hyper,
    online: Weights,
    view: Weights,
    target: Weights,
    opt: AdamW,
    s: StateBatch,
    s2: StateBatch,
    idx: Vec<usize>,
    updates: usize,
}

impl D3qn {
    /// Fresh networks (weights drawn from `rng`).
    pub fn new<R: Rng>(arch: Arch, hyper: Hyper, rng: &mut R) -> Result<Self, RlError> {
        let varmap = VarMap::new();
        let online = Weights::init(arch, &varmap, rng)?;
        let params = ParamsAdamW {
            lr: hyper.lr,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        };
        // Sort the variables so that the optimiser's state is built in a fixed order.
        let mut vars: Vec<(String, candle_core::Var)> = varmap
            .data()
            .lock()
            .map_err(|_| RlError::Config("variable map lock poisoned".into()))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let opt = AdamW::new(vars.into_iter().map(|(_, v)| v).collect(), params)?;
        Ok(D3qn {
            hyper,
            view: online.detached()?,
            target: online.frozen_copy()?,
            online,
            opt,
            s: StateBatch::new(arch.m),
            s2: StateBatch::new(arch.m),
            idx: Vec::new(),
            updates: 0,
        })
    }

    /// The current online weights, without gradient tracking (shares their storage).
    pub fn weights(&self) -> &Weights {
        &self.view
    }

    /// Sets the optimiser's learning rate.
    pub fn set_lr(&mut self, lr: f64) {
        self.opt.set_learning_rate(lr);
    }

    /// Gradient updates done.
    pub fn updates(&self) -> usize {
        self.updates
    }

    /// Copies the online network into the target network.
    pub fn sync_target(&mut self) -> Result<(), RlError> {
        self.target = self.online.frozen_copy()?;
        Ok(())
    }

    /// The actions the margin loss counts as expert in `t`'s state: every unchosen member of
    /// the optimal set with `set_margin` (for demonstrations that record it), else `t.action`.
    fn expert_bits(&self, t: &Transition) -> u32 {
        if self.hyper.set_margin && t.expert != 0 {
            t.expert
        } else {
            1u32 << t.action
        }
    }

    /// Fraction of the demonstration transitions whose expert actions ([`Self::expert_bits`])
    /// include the network's greedy choice (how well pre-training fits the demonstrations).
    pub fn demo_agreement(
        &mut self,
        replay: &Replay,
        env: &mut PlacementEnv,
    ) -> Result<f64, RlError> {
        let total = replay.demo_len();
        if total == 0 {
            return Ok(0.0);
        }
        let m = env.m();
        let mut hits = 0usize;
        let mut start = 0;
        while start < total {
            let end = (start + self.hyper.batch).min(total);
            self.s.clear();
            for k in start..end {
                let t = *replay
                    .get(k)
                    .ok_or_else(|| RlError::Config("replay index out of range".into()))?;
                env.write_snapshot(t.pair as usize, &t.state, None, &mut self.s)?;
            }
            let q = self.view.scores(&self.s)?;
            for (i, k) in (start..end).enumerate() {
                let mask = &self.s.mask[i * m..(i + 1) * m];
                let Some(t) = replay.get(k) else { continue };
                let bits = self.expert_bits(t);
                if masked_argmax(&q[i], mask).is_some_and(|a| (bits >> a) & 1 == 1) {
                    hits += 1;
                }
            }
            start = end;
        }
        Ok(hits as f64 / total as f64)
    }

    /// The per-state demonstration loss `J_E` of [`Hyper::rank_loss`] (shape `(b,)`) from the
    /// Q-values `q`, the unchosen mask and the expert mask (both `(b, m)`, 0/1).
    fn demo_loss(&self, q: &Tensor, mask: &Tensor, expert: &Tensor) -> Result<Tensor, RlError> {
        let non_expert = (expert.ones_like()? - expert)?;
        // MASKED on chosen actuators: they never enter a maximum or a softmax.
        let penalty = ((mask.ones_like()? - mask)? * MASKED as f64)?;
        Ok(match self.hyper.rank_loss {
            RankLoss::Margin => {
                // margin for every non-expert action; the expert value is the best Q among the
                // expert actions (the demonstrated one, or with `set_margin` every unchosen
                // member of the optimal set).
                let bonus = (&non_expert * self.hyper.margin)?;
                let best = ((q + bonus)? + &penalty)?.max(1)?; // (b,)
                let q_expert = (q + (non_expert * MASKED as f64)?)?.max(1)?; // (b,)
                (best - q_expert)?
            }
            RankLoss::Pairwise => {
                // The best unchosen non-expert, then every expert's shortfall below it plus
                // the margin (no non-expert left: the maximum is about 2 MASKED, no loss).
                let rival = ((q + &penalty)? + (expert * MASKED as f64)?)?.max_keepdim(1)?;
                let short = ((rival.broadcast_as(q.shape())? + self.hyper.margin)? - q)?.relu()?;
                let count = expert.sum(1)?.clamp(1.0, f64::INFINITY)?;
                ((short * expert)?.sum(1)? / count)?
            }
            RankLoss::Listwise => {
                let logits = ((q / self.hyper.rank_temperature)? + &penalty)?;
                let lsm = candle_nn::ops::log_softmax(&logits, 1)?;
                let count = expert.sum(1)?.clamp(1.0, f64::INFINITY)?;
                ((lsm * expert)?.sum(1)?.neg()? / count)?
            }
        })
    }

    /// One gradient step on a minibatch; `demos_only` samples demonstrations only (DQfD
    /// pre-training). Returns the loss, or `None` when there is nothing to sample.
    pub fn update<R: Rng>(
        &mut self,
        replay: &Replay,
        env: &mut PlacementEnv,
        rng: &mut R,
        demos_only: bool,
    ) -> Result<Option<f32>, RlError> {
        let b = self.hyper.batch;
        if demos_only {
            replay.sample_demos(rng, b, &mut self.idx);
        } else if let Some(ratio) = self.hyper.demo_ratio {
            replay.sample_mixed(rng, b, ratio, &mut self.idx);
        } else {
            replay.sample(rng, b, &mut self.idx);
        }
        if self.idx.is_empty() {
            return Ok(None);
        }
        let m = env.m();
        self.s.clear();
        self.s2.clear();
        let mut onehot = vec![0f32; b * m];
        let mut reward = Vec::with_capacity(b);
        let mut done = Vec::with_capacity(b);
        let mut discount = Vec::with_capacity(b);
        let mut demo = Vec::with_capacity(b);
        let mut expert = vec![0f32; b * m];
        for (i, &k) in self.idx.iter().enumerate() {
            let t = *replay
                .get(k)
                .ok_or_else(|| RlError::Config("replay index out of range".into()))?;
            env.write_transition(&t, &mut self.s, &mut self.s2)?;
            onehot[i * m + t.action as usize] = 1.0;
            reward.push(t.reward);
            done.push(t.done);
            discount.push(self.hyper.gamma.powi(t.steps as i32) as f32);
            demo.push(if t.demo { 1f32 } else { 0.0 });
            let bits = self.expert_bits(&t);
            for (j, e) in expert[i * m..(i + 1) * m].iter_mut().enumerate() {
                *e = ((bits >> j) & 1) as f32;
            }
        }
        let s2 = BatchTensors::new(self.online.arch(), &self.s2)?;
        let q2_online = self.view.forward_t(&s2)?.to_vec2::<f32>()?;
        let q2_target = self.target.forward_t(&s2)?.to_vec2::<f32>()?;
        let mut y = Vec::with_capacity(b);
        for i in 0..b {
            let mut yi = reward[i];
            if !done[i] {
                let mask = &self.s2.mask[i * m..(i + 1) * m];
                if let Some(a) = masked_argmax(&q2_online[i], mask) {
                    yi += discount[i] * q2_target[i][a];
                }
            }
            y.push(yi);
        }
        let dev = Device::Cpu;
        let q = self.online.forward(&self.s)?; // (b, m)
        let onehot_t = Tensor::from_vec(onehot, (b, m), &dev)?;
        let qsa = (&q * &onehot_t)?.sum(1)?; // (b,)
        let y_t = Tensor::from_vec(y, b, &dev)?;
        let mut loss = candle_nn::loss::huber(&qsa, &y_t, self.hyper.huber_delta)?;
        let n_demo: f32 = demo.iter().sum();
        if n_demo > 0.0 && self.hyper.margin_weight > 0.0 {
            let mask = Tensor::from_slice(&self.s.mask, (b, m), &dev)?;
            let expert_t = Tensor::from_vec(expert, (b, m), &dev)?;
            let je = self.demo_loss(&q, &mask, &expert_t)?; // (b,)
            let demo_t = Tensor::from_vec(demo, b, &dev)?;
            let je = (je * demo_t)?.sum_all()?;
            let je = (je * (self.hyper.margin_weight / n_demo as f64))?;
            loss = (loss + je)?;
        }
        self.opt.backward_step(&loss)?;
        self.updates += 1;
        Ok(Some(loss.to_scalar::<f32>()?))
    }
}
