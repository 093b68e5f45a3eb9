//! Experience replay for the D3QN and the reward estimator, stored compactly.
//!
//! A state of the placement MDP is a deterministic function of the pair and the chosen set
//! (the projection off `span(U_S)` does not depend on the order of the picks), plus, for the
//! `delta` features, the LP's gap vector `delta_S = psi + U F_S`. A transition therefore stores
//! the pair index, the two chosen sets and the two force vectors ([`Snapshot`]; with the `duals`
//! features also the two LP-duals feature vectors), about 330 (470) bytes, instead of two `m x 2n` feature matrices (100 KB in f32): the replay of 50,000
//! transitions takes 16 MB, and the features are rebuilt when a batch is sampled.
//!
//! Demonstrations (transitions along certified optimal sets) are kept in a separate,
//! permanent buffer, as in DQfD (Hester et al. 2018): they are never overwritten and are
//! sampled uniformly together with the agent's own transitions.

use rand::Rng;
use sapo_core::M_MAX;

/// A state of one episode: the chosen set and the LP's forces for it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Snapshot {
    /// Bit `j` set when actuator `j` is chosen.
    pub set: u32,
    /// The LP's optimal forces for `set` (lbf, zero for unused actuators).
    pub forces: [f64; M_MAX],
    /// The LP-duals feature of every actuator at this state
    /// ([`sapo_core::net::qpolicy::duals_feature`]; zeros unless the features have it): it needs
    /// the LP's working set, which the forces alone do not give.
    pub duals: [f32; M_MAX],
}

impl Snapshot {
    /// The empty set (delta = psi), with no duals feature.
    pub fn empty() -> Self {
        Snapshot {
            set: 0,
            forces: [0.0; M_MAX],
            duals: [0.0; M_MAX],
        }
    }

    /// Number of chosen actuators.
    pub fn len(&self) -> usize {
        self.set.count_ones() as usize
    }

    /// True for the empty set.
    pub fn is_empty(&self) -> bool {
        self.set == 0
    }
}

/// One (possibly n-step) transition.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    /// Index of the training pair.
    pub pair: u32,
    /// The state the action was taken in.
    pub state: Snapshot,
    /// The actuator added.
    pub action: u8,
    /// The (summed, undiscounted for gamma = 1) reward of eq. 9 up to `next`.
    pub reward: f32,
    /// Steps between `state` and `next` (1 for one-step TD).
    pub steps: u8,
    /// The state bootstrapped from.
    pub next: Snapshot,
    /// True when `next` is terminal (no bootstrap).
    pub done: bool,
    /// True for a demonstration (expert) transition.
    pub demo: bool,
    /// Demonstrations: bit `j` set for every action the demonstration counts as expert in
    /// `state` (the unchosen members of the optimal set; 0 = `action` alone).
    pub expert: u32,
}

/// Ring buffer of agent transitions plus a permanent demonstration buffer.
#[derive(Clone, Debug)]
pub struct Replay {
    capacity: usize,
    ring: Vec<Transition>,
    next: usize,
    demos: Vec<Transition>,
}

impl Replay {
    /// An empty buffer holding at most `capacity` agent transitions.
    pub fn new(capacity: usize) -> Self {
        Replay {
            capacity: capacity.max(1),
            ring: Vec::new(),
            next: 0,
            demos: Vec::new(),
        }
    }

    /// Adds an agent transition, overwriting the oldest when full.
    pub fn push(&mut self, t: Transition) {
        if self.ring.len() < self.capacity {
            self.ring.push(t);
        } else {
            self.ring[self.next] = t;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// Adds a demonstration transition (kept for the whole run).
    pub fn push_demo(&mut self, t: Transition) {
        self.demos.push(Transition { demo: true, ..t });
    }

    /// Agent transitions held.
    pub fn agent_len(&self) -> usize {
        self.ring.len()
    }

    /// Demonstration transitions held.
    pub fn demo_len(&self) -> usize {
        self.demos.len()
    }

    /// All transitions held.
    pub fn len(&self) -> usize {
        self.ring.len() + self.demos.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Transition `i` of the union (demonstrations first).
    pub fn get(&self, i: usize) -> Option<&Transition> {
        if i < self.demos.len() {
            self.demos.get(i)
        } else {
            self.ring.get(i - self.demos.len())
        }
    }

    /// `b` indices drawn uniformly with replacement from the union (nothing when empty).
    pub fn sample<R: Rng>(&self, rng: &mut R, b: usize, out: &mut Vec<usize>) {
        out.clear();
        let len = self.len();
        if len == 0 {
            return;
        }
        out.extend((0..b).map(|_| rng.gen_range(0..len)));
    }

    /// `b` indices drawn uniformly with replacement from the demonstrations only.
    pub fn sample_demos<R: Rng>(&self, rng: &mut R, b: usize, out: &mut Vec<usize>) {
        out.clear();
        if self.demos.is_empty() {
            return;
        }
        out.extend((0..b).map(|_| rng.gen_range(0..self.demos.len())));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn t(pair: u32) -> Transition {
        Transition {
            pair,
            state: Snapshot::empty(),
            action: 0,
            reward: 0.0,
            steps: 1,
            next: Snapshot::empty(),
            done: false,
            demo: false,
            expert: 0,
        }
    }

    #[test]
    fn ring_overwrites_oldest_and_keeps_demos() {
        let mut r = Replay::new(3);
        r.push_demo(t(100));
        for p in 0..5 {
            r.push(t(p));
        }
        assert_eq!(r.agent_len(), 3);
        assert_eq!(r.demo_len(), 1);
        let pairs: Vec<u32> = (0..r.len())
            .filter_map(|i| r.get(i))
            .map(|t| t.pair)
            .collect();
        // demos first, then the ring slots: 3 and 4 overwrote 0 and 1.
        assert_eq!(pairs, vec![100, 3, 4, 2]);
        assert!(r.get(0).is_some_and(|t| t.demo));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let mut idx = Vec::new();
        r.sample(&mut rng, 64, &mut idx);
        assert_eq!(idx.len(), 64);
        assert!(idx.iter().all(|&i| i < 4));
        r.sample_demos(&mut rng, 8, &mut idx);
        assert!(idx.iter().all(|&i| i == 0));
    }
}
