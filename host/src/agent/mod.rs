//! One home for the trained agent, whatever the method (SAPO-RL, SAPO-ReEs, PPO):
//!
//! - [`checkpoint`]: the one checkpoint format (safetensors + a sidecar with a format tag, and
//!   its copy in the safetensors header) and the one reader with the checks every command
//!   shares (format, dtype, finiteness, exact shapes, method);
//! - [`float`]: the float network of a SAPO agent ([`FloatNet`]), loaded or seeded;
//! - [`export`]: calibration on training states, the int8 `SAPQ` weight blob, the `SAPU`
//!   surrogate blob and what quantisation costs;
//! - [`ptq`]: the post-training quantisation (equalisation, GPTQ, the layer-2 split) the
//!   export uses.
//!
//! The dependencies run one way: `ptq` and `export` use `float`, `export` uses `ptq`, and all
//! read checkpoints through `checkpoint` (the trainer's `rl` and `ppo` modules too).

pub mod checkpoint;
pub mod export;
pub mod float;
pub mod ptq;

pub use checkpoint::{Checkpoint, CheckpointError};
pub use export::{
    calibrate, calibration_rows, export_blob, plant_fingerprint, quant_cost, surrogate_blob,
    weight_blob, weight_blob_rounded, ExportError, Exported, QuantCost, Rounding,
    CALIBRATION_STATES,
};
pub use float::FloatNet;
