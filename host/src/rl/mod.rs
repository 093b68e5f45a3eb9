//! SAPO-RL and SAPO-ReEs training on the host (paper sections 3.3, 3.4, 4.2-4.4), with candle
//! on the CPU.
//!
//! - [`env`]: the placement MDP of paper 3.3 on the core's projection state and warm-started
//!   LP: one episode is one training pair, one action adds one actuator, the reward is eq. 9.
//! - [`net`]: the dueling Q-network (SAPO-RL) and the reward estimator (SAPO-ReEs), one
//!   per-candidate encoder shared across the `m` rows, sized for the controller.
//! - [`replay`]: compact experience replay (states are rebuilt from the chosen set).
//! - [`d3qn`]: Double DQN with the dueling head, Huber loss, a periodically copied target,
//!   optional n-step returns and an optional DQfD large-margin loss on demonstrations.
//! - [`rees`]: the reward estimator trained by regression on the observed rewards.
//! - [`demos`]: demonstrations along certified optimal sets from [`crate::exact`].
//! - [`demofile`]: those optima as a versioned file (`sapo demos`) and the training-gap
//!   generator.
//! - [`trainer`]: the episode loop shared by both methods, epsilon-greedy exploration, the
//!   periodic evaluation (validation pairings select the checkpoint; test pairs are reported,
//!   never used for selection) and the outcome.
//! - [`rank`]: ranking quality (top-1/3/6 recall of the optimal set's next member).
//! - [`agent`]: a trained network as a core [`sapo_core::plan::policy::Policy`] for evaluation.
//! - [`checkpoint`]: safetensors + JSON sidecar.
//!
//! **Determinism.** Every random draw comes from one ChaCha generator seeded by the run's seed
//! (weights included: candle's CPU initialisers are unseeded). candle's matmul splits work
//! across threads by output blocks, so each output is reduced in the same order whatever the
//! thread count; the CLI still pins `RAYON_NUM_THREADS=1` unless it is set, which is also the
//! right choice on a shared two-core machine. Same seed, same data, same build: same weights.

pub mod agent;
pub mod checkpoint;
pub mod d3qn;
pub mod demofile;
pub mod demos;
pub mod env;
pub mod net;
pub mod rank;
pub mod rees;
pub mod replay;
pub mod trainer;

use serde::{Deserialize, Serialize};

pub use agent::{load_agent, Agent};
pub use checkpoint::{CheckpointMeta, EvalPoint};
pub use net::{Arch, Features, NetKind};
pub use trainer::{train, NoProgress, Progress, TrainOutcome};

/// Training method.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// Dueling Double DQN (paper 3.4).
    SapoRl,
    /// Reward estimation + greedy (paper 4.3).
    SapoRees,
}

impl Method {
    /// The CLI / JSON name.
    pub fn name(self) -> &'static str {
        match self {
            Method::SapoRl => "sapo-rl",
            Method::SapoRees => "sapo-rees",
        }
    }
}

/// Hyper-parameters (defaults: the paper and the prototype in `docs/rl-notes.md`). Fields
/// missing from a sidecar take their defaults.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Hyper {
    /// Hidden width of the encoder and the value head.
    pub hidden: usize,
    /// Adam learning rate (at the start).
    pub lr: f64,
    /// Learning rate at the last episode as a fraction of `lr` (linear decay; 1 = constant,
    /// the paper's setting).
    pub lr_end_factor: f64,
    /// Minibatch size.
    pub batch: usize,
    /// Discount (1: finite horizon).
    pub gamma: f64,
    /// Environment steps between target-network copies.
    pub target_every: usize,
    /// Environment steps between gradient updates.
    pub update_every: usize,
    /// Transitions collected before the first update.
    pub warmup: usize,
    /// Replay capacity (agent transitions).
    pub replay: usize,
    /// Initial exploration rate.
    pub eps_start: f64,
    /// Final exploration rate (the paper's 0.1).
    pub eps_end: f64,
    /// Fraction of the episodes over which epsilon decays linearly.
    pub eps_fraction: f64,
    /// n of the n-step return (1 = the paper's one-step TD).
    pub n_step: usize,
    /// Huber threshold.
    pub huber_delta: f64,
    /// DQfD margin `l(a_E, a)` for non-expert actions.
    pub margin: f64,
    /// Weight of the large-margin loss on demonstration samples.
    pub margin_weight: f64,
    /// Updates on demonstrations only before the first episode (DQfD pre-training); 0 =
    /// `pretrain_epochs` passes over the demonstration transitions.
    pub pretrain_updates: usize,
    /// Pre-training length in passes over the demonstrations (minibatches of `batch`), used
    /// when `pretrain_updates` is 0: the length scales with the number of demonstrations.
    pub pretrain_epochs: f64,
    /// Orders in which each optimal set is demonstrated (the first is the greedy order).
    pub demo_orders: usize,
    /// DQfD margin towards every unchosen member of the optimal set (true) or towards the
    /// demonstrated action only (false, Hester et al.).
    pub set_margin: bool,
    /// Training pairings held out for checkpoint selection.
    pub val_pairings: usize,
    /// Checkpoint selection of a count-mode run for an agent that also serves spec mode: with
    /// `Some(X)`, every evaluation also runs spec X on the validation pairings, and the
    /// checkpoint kept is the one with the fewest actuators there among those within
    /// `select_slack` of the best validation MG (then the lowest MG). `None`: the best
    /// validation MG.
    pub select_spec: Option<f64>,
    /// Relative slack on the best validation MG for `select_spec` (0.02 = within 2 %).
    pub select_slack: f64,
    /// Weight averaging (stochastic weight averaging, Izmailov et al. 2018): with `Some(f)`,
    /// the weights of every evaluation at or after episode `f * episodes` are averaged, and
    /// the average is evaluated at the end as one more candidate of the checkpoint selection.
    /// `None`: no average.
    pub average_from: Option<f64>,
}

impl Default for Hyper {
    fn default() -> Self {
        Hyper {
            hidden: 64,
            lr: 5e-4,
            lr_end_factor: 1.0,
            batch: 64,
            gamma: 1.0,
            target_every: 1000,
            update_every: 2,
            warmup: 500,
            replay: 50_000,
            eps_start: 1.0,
            eps_end: 0.1,
            eps_fraction: 0.3,
            n_step: 1,
            huber_delta: 1.0,
            margin: 0.05,
            // Eq. 9 rewards are ~0.03 per step, so TD errors are small: the margin loss needs a
            // large weight to be fitted within a few thousand updates (tuned on validation).
            margin_weight: 10.0,
            pretrain_updates: 0,
            pretrain_epochs: 10.0,
            demo_orders: 1,
            set_margin: true,
            val_pairings: 60,
            select_spec: None,
            select_slack: 0.02,
            average_from: None,
        }
    }
}

/// One training run.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainConfig {
    /// SAPO-RL or SAPO-ReEs.
    pub method: Method,
    /// Episode length M (the cap when `mg_spec` is set).
    pub actuators: usize,
    /// End episodes once MG <= spec (paper 4.4).
    pub mg_spec: Option<f64>,
    /// Training episodes.
    pub episodes: usize,
    /// Seed of every random draw.
    pub seed: u64,
    /// Row layout.
    pub features: Features,
    /// Top-K LP check at evaluation (0 = plain greedy on the scores).
    pub check_top: u8,
    /// Training pairings whose certified optima seed the replay (0 = pure RL); with
    /// `demos_file`, the number of its optima used (0 = all usable ones).
    pub demos: usize,
    /// Precomputed optima (`sapo demos`) instead of solving `demos` pairings.
    pub demos_file: Option<std::sync::Arc<demofile::DemoFile>>,
    /// Prefix targets walked beside `demos_file`'s optima in a count-mode run: optimal sets of
    /// fewer actuators, or spec-mode optima (`sapo demos --mg-spec X`), of the same data. They
    /// teach the agent which members to pick *first*, so that its first k picks are also good
    /// k-sets: what spec mode (`eval --mg-spec`) with a count-mode agent needs.
    pub prefix_demos: Vec<std::sync::Arc<demofile::DemoFile>>,
    /// Which of the file's gaps are used (and, for generated ones, trained on).
    pub demo_kinds: DemoKinds,
    /// Episodes between evaluations (0 = only at the end).
    pub eval_every: usize,
    /// Hyper-parameters.
    pub hyper: Hyper,
}

/// Which gaps of a demonstrations file a run uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum DemoKinds {
    /// Real training pairings and generated gaps (these also join the episodes' pairs).
    #[default]
    All,
    /// Real training pairings only.
    Pairings,
}

/// Why training or loading failed.
#[derive(Debug, thiserror::Error)]
pub enum RlError {
    /// A tensor operation failed.
    #[error("candle: {0}")]
    Candle(#[from] candle_core::Error),
    /// The core LP failed.
    #[error("LP: {0}")]
    Lp(sapo_core::lp::LpError),
    /// The plant or a gap vector was rejected.
    #[error("plant: {0}")]
    Plant(sapo_core::plant::PlantError),
    /// The core projection state failed.
    #[error("projection state: {0}")]
    State(sapo_core::plan::state::StateError),
    /// The core episode failed.
    #[error("episode: {0}")]
    Episode(sapo_core::plan::episode::EpisodeError),
    /// The exact solver failed (demonstrations).
    #[error("exact solver: {0}")]
    Exact(String),
    /// Inconsistent settings.
    #[error("{0}")]
    Config(String),
    /// A malformed checkpoint (an input error, exit code 2).
    #[error("bad checkpoint: {0}")]
    Checkpoint(String),
    /// A file could not be written or read.
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    /// A demonstrations file was refused (an input error, exit code 2).
    #[error("{0}")]
    DemoFile(#[from] demofile::DemoFileError),
    /// JSON (de)serialisation failed.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
}

impl RlError {
    /// A malformed checkpoint.
    pub fn checkpoint(msg: String) -> Self {
        RlError::Checkpoint(msg)
    }

    /// Whether the error is bad user input (a malformed checkpoint or demonstrations file)
    /// rather than a failure of the run: exit code 2. [`RlError::Config`] also carries internal
    /// failures (a poisoned lock), so only `sapo train`, whose settings it checks, maps it to 2.
    pub fn is_input(&self) -> bool {
        matches!(self, RlError::Checkpoint(_) | RlError::DemoFile(_))
    }
}

impl From<sapo_core::lp::LpError> for RlError {
    fn from(e: sapo_core::lp::LpError) -> Self {
        RlError::Lp(e)
    }
}

impl From<sapo_core::plant::PlantError> for RlError {
    fn from(e: sapo_core::plant::PlantError) -> Self {
        RlError::Plant(e)
    }
}

impl From<sapo_core::plan::state::StateError> for RlError {
    fn from(e: sapo_core::plan::state::StateError) -> Self {
        RlError::State(e)
    }
}

impl From<sapo_core::plan::episode::EpisodeError> for RlError {
    fn from(e: sapo_core::plan::episode::EpisodeError) -> Self {
        RlError::Episode(e)
    }
}
