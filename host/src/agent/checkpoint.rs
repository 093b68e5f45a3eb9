//! The one checkpoint format of every trained agent (SAPO-RL, SAPO-ReEs, PPO, and the bare
//! float networks the tests and hand-offs write), and the one reader every command uses.
//!
//! # Format
//! A checkpoint is a safetensors file `FILE` plus a JSON sidecar `FILE.json` (the path with
//! `.json` appended). The sidecar carries the format tag [`FORMAT`] and, for the trained
//! agents, the `method` (`sapo-rl`, `sapo-rees`, `ppo`) with everything the method needs
//! ([`crate::rl::CheckpointMeta`], [`crate::ppo::AgentMeta`]). [`write`] also stores the same
//! JSON in the safetensors header (`__metadata__`, key [`METADATA_KEY`]), so a checkpoint file
//! alone is usable: [`read`] takes the sidecar when it exists and the header's copy otherwise.
//! The flat layout of a bare network (`{"n", "m", "in_dim", "hidden": [H1, H2], "features"}`,
//! no `arch`, no `method`) is still read, with or without the tag.
//!
//! # Checks
//! [`read`] refuses, for every command alike: an unknown format tag, a tensor that is not
//! `F32` (an `I32` tensor would be silently converted), and a non-finite value in any tensor.
//! [`Checkpoint::tensor`] checks a tensor's exact shape (so an `adv.bias` of shape `[1, 0]` is
//! an error, not an index panic), and [`Checkpoint::expect_method`] the method. Every failure
//! is a [`CheckpointError`], bad input (exit code 2).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

/// The sidecar's format tag (the same for every method).
pub const FORMAT: &str = "sapo-agent/1";

/// The key of the sidecar's copy in the safetensors header's `__metadata__`.
pub const METADATA_KEY: &str = "sapo-agent";

/// Why a checkpoint cannot be used. Always bad input.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum CheckpointError {
    /// A file could not be read or written.
    #[error("{path}: {reason}")]
    Io {
        /// The file.
        path: PathBuf,
        /// What failed.
        reason: String,
    },
    /// The sidecar (or the header's copy) is missing, malformed or of another format.
    #[error("{path}: {reason}")]
    Sidecar {
        /// The sidecar (or the checkpoint when the header's copy was read).
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A tensor is missing, not `F32`, of the wrong shape, or holds a non-finite value.
    #[error("{path}: tensor `{name}`: {reason}")]
    Tensor {
        /// The checkpoint.
        path: PathBuf,
        /// The tensor.
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// The checkpoint is of another method than the command needs.
    #[error("{path}: a `{found}` checkpoint, but {expected} is needed")]
    Method {
        /// The checkpoint.
        path: PathBuf,
        /// Its method (`flat` for a bare network).
        found: String,
        /// What the command accepts.
        expected: String,
    },
}

/// The sidecar path of a checkpoint: `FILE.json`.
pub fn sidecar_path(path: &Path) -> PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".json");
    PathBuf::from(s)
}

/// A checkpoint read and checked by [`read`].
#[derive(Debug)]
pub struct Checkpoint {
    /// The safetensors file.
    pub path: PathBuf,
    /// Where the metadata came from (the sidecar, or `path` for the header's copy).
    pub meta_path: PathBuf,
    /// The sidecar JSON.
    pub meta: serde_json::Value,
    /// Every tensor (all `F32`, all finite).
    pub tensors: HashMap<String, Tensor>,
}

impl Checkpoint {
    /// The method named by the metadata (`flat` for a bare network without one).
    pub fn method(&self) -> &str {
        self.meta
            .get("method")
            .and_then(|m| m.as_str())
            .unwrap_or("flat")
    }

    /// Refuses a checkpoint whose method is not one of `accepted`.
    pub fn expect_method(&self, accepted: &[&str]) -> Result<(), CheckpointError> {
        let found = self.method();
        if accepted.contains(&found) {
            return Ok(());
        }
        Err(CheckpointError::Method {
            path: self.path.clone(),
            found: found.to_string(),
            expected: accepted
                .iter()
                .map(|a| format!("`{a}`"))
                .collect::<Vec<_>>()
                .join(" or "),
        })
    }

    /// The metadata as a typed sidecar.
    pub fn meta_as<T: serde::de::DeserializeOwned>(&self) -> Result<T, CheckpointError> {
        serde_json::from_value(self.meta.clone()).map_err(|e| CheckpointError::Sidecar {
            path: self.meta_path.clone(),
            reason: e.to_string(),
        })
    }

    /// A metadata error naming the sidecar.
    pub fn bad_meta(&self, reason: impl Into<String>) -> CheckpointError {
        CheckpointError::Sidecar {
            path: self.meta_path.clone(),
            reason: reason.into(),
        }
    }

    /// A tensor error naming the checkpoint.
    pub fn bad_tensor(&self, name: &str, reason: impl Into<String>) -> CheckpointError {
        CheckpointError::Tensor {
            path: self.path.clone(),
            name: name.to_string(),
            reason: reason.into(),
        }
    }

    /// The tensor `name`, which must have exactly `shape`.
    pub fn tensor(&self, name: &str, shape: &[usize]) -> Result<&Tensor, CheckpointError> {
        let t = self
            .tensors
            .get(name)
            .ok_or_else(|| self.bad_tensor(name, "missing"))?;
        if t.dims() != shape {
            return Err(self.bad_tensor(
                name,
                format!("shape {:?}, the architecture needs {shape:?}", t.dims()),
            ));
        }
        Ok(t)
    }

    /// Refuses a checkpoint whose tensors are not exactly `expected` (`(name, shape)`), the
    /// ones of the architecture its metadata describes (`arch`, for the message): a missing
    /// tensor or one of another shape, and a tensor the architecture does not have (a
    /// `duals.weight` under a sidecar that says `paper` features: the metadata does not
    /// describe these weights).
    pub fn expect_tensors(
        &self,
        expected: &[(String, Vec<usize>)],
        arch: &str,
    ) -> Result<(), CheckpointError> {
        for (name, shape) in expected {
            self.tensor(name, shape)?;
        }
        let mut extra: Vec<&String> = self
            .tensors
            .keys()
            .filter(|k| !expected.iter().any(|(n, _)| n == *k))
            .collect();
        extra.sort();
        match extra.first() {
            Some(name) => Err(self.bad_tensor(
                name,
                format!(
                    "not a tensor of the architecture {} describes ({arch})",
                    self.meta_path.display()
                ),
            )),
            None => Ok(()),
        }
    }

    /// The values of [`Checkpoint::tensor`], flattened row-major.
    pub fn values(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, CheckpointError> {
        flat_values(self.tensor(name, shape)?).map_err(|e| self.bad_tensor(name, e))
    }
}

/// The values of a tensor, flattened row-major, as `f32`.
pub fn flat_values(t: &Tensor) -> Result<Vec<f32>, String> {
    t.flatten_all()
        .and_then(|t| t.to_vec1::<f32>())
        .map_err(|e| e.to_string())
}

/// The metadata of the checkpoint `path` whose bytes are `bytes`: the sidecar when it exists,
/// else the header's copy; with the path it was read from. Format and layout checked.
fn read_meta(path: &Path, bytes: &[u8]) -> Result<(PathBuf, serde_json::Value), CheckpointError> {
    let bad_file = |reason: String| CheckpointError::Sidecar {
        path: path.to_path_buf(),
        reason,
    };
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| bad_file(format!("not a safetensors file: {e}")))?;
    let side = sidecar_path(path);
    let (meta_path, text) = match std::fs::read_to_string(&side) {
        Ok(t) => (side, t),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            match header.metadata().as_ref().and_then(|m| m.get(METADATA_KEY)) {
                Some(t) => (path.to_path_buf(), t.clone()),
                None => {
                    return Err(bad_file(format!(
                        "no sidecar {} and no `{METADATA_KEY}` metadata in the header",
                        side.display()
                    )))
                }
            }
        }
        Err(e) => {
            return Err(CheckpointError::Io {
                path: side,
                reason: format!("cannot read the sidecar: {e}"),
            })
        }
    };
    let meta: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| CheckpointError::Sidecar {
            path: meta_path.clone(),
            reason: e.to_string(),
        })?;
    let bad_meta = |reason: String| CheckpointError::Sidecar {
        path: meta_path.clone(),
        reason,
    };
    if !meta.is_object() {
        return Err(bad_meta("the sidecar is not a JSON object".into()));
    }
    match meta.get("format") {
        Some(serde_json::Value::String(f)) if f == FORMAT => {}
        None if meta.get("method").is_none() && meta.get("arch").is_none() => {}
        Some(f) => return Err(bad_meta(format!("format {f}, expected \"{FORMAT}\""))),
        None => return Err(bad_meta(format!("no `format` (expected \"{FORMAT}\")"))),
    }
    Ok((meta_path, meta))
}

fn read_bytes(path: &Path) -> Result<Vec<u8>, CheckpointError> {
    std::fs::read(path).map_err(|e| CheckpointError::Io {
        path: path.to_path_buf(),
        reason: format!("cannot read the checkpoint: {e}"),
    })
}

/// The metadata JSON of a checkpoint (the sidecar, else the header's copy), without reading
/// the tensors and without the format checks (the loaders make them): what the plant binding
/// ([`crate::binding`]) looks at before loading.
pub fn read_metadata(path: &Path) -> Result<serde_json::Value, CheckpointError> {
    let side = sidecar_path(path);
    let (from, text) = if side.is_file() {
        let t = std::fs::read_to_string(&side).map_err(|e| CheckpointError::Io {
            path: side.clone(),
            reason: format!("cannot read the sidecar: {e}"),
        })?;
        (side, t)
    } else {
        let bytes = read_bytes(path)?;
        let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).map_err(|e| {
            CheckpointError::Sidecar {
                path: path.to_path_buf(),
                reason: format!("not a safetensors file: {e}"),
            }
        })?;
        let t = header
            .metadata()
            .as_ref()
            .and_then(|m| m.get(METADATA_KEY))
            .cloned()
            .ok_or_else(|| CheckpointError::Sidecar {
                path: path.to_path_buf(),
                reason: format!(
                    "no sidecar {} and no `{METADATA_KEY}` metadata in the header",
                    side.display()
                ),
            })?;
        (path.to_path_buf(), t)
    };
    serde_json::from_str(&text).map_err(|e| CheckpointError::Sidecar {
        path: from,
        reason: e.to_string(),
    })
}

/// Replaces the header's copy of the metadata with `meta` (the tensors are written back
/// unchanged): for a sidecar edited after [`write`], so both stay the same.
pub fn rewrite_header(path: &Path, meta: &serde_json::Value) -> Result<(), CheckpointError> {
    let bytes = read_bytes(path)?;
    let bad = |reason: String| CheckpointError::Sidecar {
        path: path.to_path_buf(),
        reason,
    };
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
        .map_err(|e| bad(e.to_string()))?;
    let json = serde_json::to_string_pretty(meta).map_err(|e| bad(e.to_string()))?;
    let header = HashMap::from([(METADATA_KEY.to_string(), json)]);
    let mut sorted: Vec<(&String, &Tensor)> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    safetensors::serialize_to_file(sorted, Some(header), path).map_err(|e| bad(e.to_string()))
}

/// Reads a checkpoint and its metadata, and applies the checks every command shares (see the
/// module docs).
pub fn read(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let bytes = read_bytes(path)?;
    let bad_file = |reason: String| CheckpointError::Sidecar {
        path: path.to_path_buf(),
        reason,
    };
    let (meta_path, meta) = read_meta(path, &bytes)?;
    let tensors = candle_core::safetensors::load_buffer(&bytes, &Device::Cpu)
        .map_err(|e| bad_file(e.to_string()))?;
    let cp = Checkpoint {
        path: path.to_path_buf(),
        meta_path,
        meta,
        tensors,
    };
    let mut names: Vec<&String> = cp.tensors.keys().collect();
    names.sort();
    for name in names {
        let t = &cp.tensors[name];
        if t.dtype() != DType::F32 {
            return Err(cp.bad_tensor(name, format!("dtype {:?}, expected F32", t.dtype())));
        }
        let v = flat_values(t).map_err(|e| cp.bad_tensor(name, e))?;
        if let Some((i, x)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(cp.bad_tensor(name, format!("value {i} is {x}")));
        }
    }
    Ok(cp)
}

/// Writes `tensors` as `path` (safetensors, with `meta` in the header's `__metadata__`) and
/// `meta` as the sidecar `path.json`.
pub fn write(
    path: &Path,
    tensors: &HashMap<String, Tensor>,
    meta: &impl serde::Serialize,
) -> Result<(), CheckpointError> {
    let io = |p: &Path, e: String| CheckpointError::Io {
        path: p.to_path_buf(),
        reason: e,
    };
    let json = serde_json::to_string_pretty(meta).map_err(|e| io(path, e.to_string()))?;
    let header = HashMap::from([(METADATA_KEY.to_string(), json.clone())]);
    let mut sorted: Vec<(&String, &Tensor)> = tensors.iter().collect();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    safetensors::serialize_to_file(sorted, Some(header), path)
        .map_err(|e| io(path, e.to_string()))?;
    let side = sidecar_path(path);
    std::fs::write(&side, json + "\n").map_err(|e| io(&side, e.to_string()))
}
