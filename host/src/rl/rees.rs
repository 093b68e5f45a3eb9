//! The reward estimator of SAPO-ReEs (paper 4.3): one candidate's row in, the predicted
//! immediate reward of eq. 9 out; trained by regression (mean squared error) on the rewards
//! observed in the replay, and used greedily (argmax of the prediction over the unchosen
//! candidates). It has no notion of future rewards, which is the ablation's point.
//!
//! Each training sample is one row (the taken action's), so a minibatch is `batch` rows rather
//! than `batch x m`. n-step transitions are not used here: the target is always the one-step
//! reward (the replay stores one-step transitions for this method).

use candle_core::{Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use rand::Rng;

use super::env::PlacementEnv;
use super::net::{Arch, StateBatch, Weights};
use super::replay::Replay;
use super::{Hyper, RlError};

/// The estimator and its optimiser.
#[derive(Debug)]
pub struct Rees {
    hyper: Hyper,
    online: Weights,
    view: Weights,
    opt: AdamW,
    s: StateBatch,
    idx: Vec<usize>,
    updates: usize,
}

impl Rees {
    /// A fresh estimator (weights drawn from `rng`).
    pub fn new<R: Rng>(arch: Arch, hyper: Hyper, rng: &mut R) -> Result<Self, RlError> {
        let varmap = VarMap::new();
        let online = Weights::init(arch, &varmap, rng)?;
        let params = ParamsAdamW {
            lr: hyper.lr,
            weight_decay: 0.0,
            ..ParamsAdamW::default()
        };
        let mut vars: Vec<(String, candle_core::Var)> = varmap
            .data()
            .lock()
            .map_err(|_| RlError::Config("variable map lock poisoned".into()))?
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let opt = AdamW::new(vars.into_iter().map(|(_, v)| v).collect(), params)?;
        Ok(Rees {
            hyper,
            view: online.detached()?,
            online,
            opt,
            s: StateBatch::new(1),
            idx: Vec::new(),
            updates: 0,
        })
    }

    /// The current weights, without gradient tracking.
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

    /// One regression step; `None` when the replay is empty.
    pub fn update<R: Rng>(
        &mut self,
        replay: &Replay,
        env: &mut PlacementEnv,
        rng: &mut R,
    ) -> Result<Option<f32>, RlError> {
        let b = self.hyper.batch;
        replay.sample(rng, b, &mut self.idx);
        if self.idx.is_empty() {
            return Ok(None);
        }
        self.s.clear();
        let mut target = Vec::with_capacity(b);
        for &k in &self.idx {
            let t = *replay
                .get(k)
                .ok_or_else(|| RlError::Config("replay index out of range".into()))?;
            env.write_snapshot(
                t.pair as usize,
                &t.state,
                Some(t.action as usize),
                &mut self.s,
            )?;
            target.push(t.reward);
        }
        let pred = self.online.forward(&self.s)?.flatten_all()?; // (b,)
        let target = Tensor::from_vec(target, b, &Device::Cpu)?;
        let loss = candle_nn::loss::mse(&pred, &target)?;
        self.opt.backward_step(&loss)?;
        self.updates += 1;
        Ok(Some(loss.to_scalar::<f32>()?))
    }
}
