//! The surrogate file: a fitted `U` with its force bounds as versioned JSON, what
//! `sapo surrogate fit --out FILE` writes and `--surrogate FILE` reads (in place of the fit from
//! a data set's `fea/`).
//!
//! Format `sapo-surrogate/1`, one JSON object:
//! - `format`: `"sapo-surrogate/1"`;
//! - `plant`: the plant fingerprint (16 hex digits, what blobs and agent sidecars record: the
//!   CRC-64 of the `SAPU` surrogate blob of this `U` rounded to f32);
//! - `n` (2 x nodes), `m` (actuators);
//! - `u`: `n x m` column-major, length units per lbf (`u[j * n + i]` is node component `i`'s
//!   response to a unit force of actuator `j`; components interleaved `(dy_0, dz_0, dy_1, ...)`);
//! - `lo`, `hi`: per-actuator force bounds (lbf);
//! - `fit` (optional): the [`FitReport`] of the fit that made it.
//!
//! **Note:** reading checks everything a run relies on and refuses with
//! [`DataError::BadSurrogate`] naming the file: the format tag, `n` even and `<= N_MAX`,
//! `1 <= m <= M_MAX`, the array lengths, finite values within [`LENGTH_LIMIT`] (U) and
//! [`FORCE_LIMIT`] (bounds), `lo < hi` with zero inside, a force range of at least
//! [`MIN_FORCE_RANGE`] and no subnormal bound per actuator, and the recorded fingerprint against
//! the one of the `U` read (an edited or truncated `U` is caught).

use super::{io_error, DataError, FitReport, FORCE_LIMIT, LENGTH_LIMIT};

/// The narrowest force range `hi - lo` a surrogate file may give an actuator (lbf): a
/// microforce, far below any actuator's and far above where the LP's tolerances swallow it.
pub const MIN_FORCE_RANGE: f64 = 1e-6;
use crate::problem::Surrogate;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The format tag of the current version.
pub const FORMAT: &str = "sapo-surrogate/1";

/// The file's contents.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SurrogateFile {
    /// [`FORMAT`].
    pub format: String,
    /// Plant fingerprint (hex).
    pub plant: String,
    /// Gap components (2 x nodes).
    pub n: usize,
    /// Actuators.
    pub m: usize,
    /// `U`, column-major `n x m`.
    pub u: Vec<f64>,
    /// Lower force bounds (lbf).
    pub lo: Vec<f64>,
    /// Upper force bounds (lbf).
    pub hi: Vec<f64>,
    /// The fit's figures, when it came from one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitReport>,
}

/// The plant fingerprint of `s` as 16 hex digits.
fn fingerprint(path: &Path, s: &Surrogate) -> Result<String, DataError> {
    crate::agent::plant_fingerprint(s)
        .map(crate::binding::hex)
        .map_err(|e| bad(path, format!("plant fingerprint: {e}")))
}

fn bad(path: &Path, reason: String) -> DataError {
    DataError::BadSurrogate {
        path: path.to_path_buf(),
        reason,
    }
}

/// Writes `s` (and the figures of its fit) to `path`.
pub fn write(path: &Path, s: &Surrogate, fit: Option<&FitReport>) -> Result<(), DataError> {
    let file = SurrogateFile {
        format: FORMAT.into(),
        plant: fingerprint(path, s)?,
        n: s.n,
        m: s.m,
        u: s.u.clone(),
        lo: s.lo.clone(),
        hi: s.hi.clone(),
        fit: fit.cloned(),
    };
    let text = serde_json::to_string(&file).map_err(|e| bad(path, e.to_string()))? + "\n";
    std::fs::write(path, text).map_err(|e| io_error(path, e))
}

/// Reads and checks a surrogate file (see the module's note).
pub fn read(path: &Path) -> Result<Surrogate, DataError> {
    let bytes = super::read_file(path)?;
    parse(path, &bytes)
}

/// Parses and checks the bytes of a surrogate file; `path` is only used in errors.
pub fn parse(path: &Path, bytes: &[u8]) -> Result<Surrogate, DataError> {
    // The tag first, so that another file gets "not a surrogate file" rather than a field list.
    let value: serde_json::Value =
        serde_json::from_slice(bytes).map_err(|e| bad(path, format!("not JSON: {e}")))?;
    match value.get("format").and_then(|f| f.as_str()) {
        Some(FORMAT) => {}
        Some(other) => return Err(bad(path, format!("format `{other}`, expected `{FORMAT}`"))),
        None => {
            return Err(bad(
                path,
                format!(
                "no `format` tag (expected `{FORMAT}`; write it with `sapo surrogate fit --out`)"
            ),
            ))
        }
    }
    let f: SurrogateFile = serde_json::from_value(value).map_err(|e| bad(path, e.to_string()))?;
    if f.m == 0 || f.m > sapo_core::M_MAX {
        return Err(bad(
            path,
            format!("m = {} actuators, must be 1..={}", f.m, sapo_core::M_MAX),
        ));
    }
    if f.n < 2 || !f.n.is_multiple_of(2) || f.n > sapo_core::N_MAX {
        return Err(bad(
            path,
            format!(
                "n = {}, must be even and 2..={} (2 x nodes)",
                f.n,
                sapo_core::N_MAX
            ),
        ));
    }
    for (name, len, want) in [
        ("u", f.u.len(), f.n * f.m),
        ("lo", f.lo.len(), f.m),
        ("hi", f.hi.len(), f.m),
    ] {
        if len != want {
            return Err(bad(
                path,
                format!("`{name}` has {len} values, expected {want}"),
            ));
        }
    }
    let limit = |name: &str, values: &[f64], limit: f64| match values
        .iter()
        .position(|v| !v.is_finite() || v.abs() > limit)
    {
        Some(i) => Err(bad(
            path,
            format!(
                "`{name}[{i}]` = {:e} is not finite or beyond {limit:e}",
                values[i]
            ),
        )),
        None => Ok(()),
    };
    limit("u", &f.u, LENGTH_LIMIT)?;
    limit("lo", &f.lo, FORCE_LIMIT)?;
    limit("hi", &f.hi, FORCE_LIMIT)?;
    check_bounds(path, &f.lo, &f.hi)?;
    let s = Surrogate {
        n: f.n,
        m: f.m,
        u: f.u,
        lo: f.lo,
        hi: f.hi,
    };
    s.plant().map_err(|e| bad(path, format!("plant: {e}")))?;
    let got = fingerprint(path, &s)?;
    if !got.eq_ignore_ascii_case(&f.plant) {
        return Err(bad(
            path,
            format!(
                "plant fingerprint {} recorded, {got} computed from its U (edited or corrupt)",
                f.plant
            ),
        ));
    }
    Ok(s)
}

/// Each actuator's bounds: `lo < hi` with zero inside, no subnormal bound, and a force range of
/// at least [`MIN_FORCE_RANGE`] (the file and the actuator named).
fn check_bounds(path: &Path, lo: &[f64], hi: &[f64]) -> Result<(), DataError> {
    if let Some(j) = (0..lo.len()).find(|&j| !(lo[j] <= 0.0 && 0.0 <= hi[j] && lo[j] < hi[j])) {
        return Err(bad(
            path,
            format!(
                "actuator {j}: bounds [{}, {}] must satisfy lo < hi with 0 inside",
                lo[j], hi[j]
            ),
        ));
    }
    // A usable force range: the controller works in f32, where a subnormal bound is lost (5e-324
    // is 0 in f32) and a range narrower than MIN_FORCE_RANGE leaves the LP nothing to move.
    for j in 0..lo.len() {
        let (lo, hi) = (lo[j], hi[j]);
        if let Some(v) = [lo, hi]
            .into_iter()
            .find(|&v| v != 0.0 && v.abs() < f32::MIN_POSITIVE as f64)
        {
            return Err(bad(
                path,
                format!("actuator {j}: bound {v:e} is subnormal (nonzero bounds are at least {:e} lbf in magnitude)", f32::MIN_POSITIVE),
            ));
        }
        if hi - lo < MIN_FORCE_RANGE {
            return Err(bad(
                path,
                format!("actuator {j}: bounds [{lo:e}, {hi:e}] leave a force range below {MIN_FORCE_RANGE:e} lbf"),
            ));
        }
    }
    Ok(())
}
