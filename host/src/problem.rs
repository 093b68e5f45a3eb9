//! The host's view of one shape-control problem: the surrogate `U` with its force bounds, the
//! incoming shapes and the assembly pairs built from them, and the gap metrics.
//!
//! `U` is stored column-major (`u[j * n + i]` is the displacement of component `i` per lbf at
//! actuator `j`), the layout the core LP reads (one actuator = one contiguous column).
//! A gap vector is interleaved `(dy_0, dz_0, dy_1, dz_1, ...)`, n = 2 x nodes.

use sapo_core::plant::{Plant, PlantError};
use serde::{Deserialize, Serialize};

/// The linear surrogate `delta = psi + U F` with its force bounds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Surrogate {
    /// Number of gap components (2 x nodes).
    pub n: usize,
    /// Number of candidate actuator positions.
    pub m: usize,
    /// Column-major `n x m` displacement per unit force (length units per lbf).
    pub u: Vec<f64>,
    /// Lower force bound per actuator (lbf).
    pub lo: Vec<f64>,
    /// Upper force bound per actuator (lbf).
    pub hi: Vec<f64>,
}

impl Surrogate {
    /// Column `j` of `U`.
    pub fn column(&self, j: usize) -> &[f64] {
        &self.u[j * self.n..(j + 1) * self.n]
    }

    /// The core's borrowed view (f64).
    pub fn plant(&self) -> Result<Plant<'_, f64>, PlantError> {
        Plant::new(self.n, self.m, &self.u, &self.lo, &self.hi)
    }

    /// `U` rounded to f32, column-major, as the controller stores it.
    pub fn u_f32(&self) -> Vec<f32> {
        self.u.iter().map(|&v| v as f32).collect()
    }

    /// `delta = psi + U F` for a full force vector (length m, zeros for unused actuators).
    pub fn apply(&self, psi: &[f64], forces: &[f64]) -> Vec<f64> {
        let mut delta = psi.to_vec();
        for (j, &f) in forces.iter().enumerate().take(self.m) {
            if f != 0.0 {
                for (d, &u) in delta.iter_mut().zip(self.column(j)) {
                    *d += u * f;
                }
            }
        }
        delta
    }
}

/// Which side of the train/test split a shape or pair belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Split {
    /// Used for training and validation.
    Train,
    /// Held out; never trained on.
    Test,
}

/// `training` or `test`, as messages and figures name the splits.
impl std::fmt::Display for Split {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Split::Train => "training",
            Split::Test => "test",
        })
    }
}

/// One incoming fuselage shape, flattened to the interleaved gap layout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Shape {
    /// A stable name (the file stem for the real data, `B017` for the built-in model).
    pub name: String,
    /// Its split.
    pub split: Split,
    /// `(y_0, z_0, y_1, z_1, ...)`, length n.
    pub coords: Vec<f64>,
}

/// One assembly: `source` is adjusted by forces to match `target`; `psi = source - target`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pair {
    /// `source->target` names.
    pub name: String,
    /// The split of the pair (a test pair uses test shapes only).
    pub split: Split,
    /// The initial gap, length n.
    pub psi: Vec<f64>,
}

impl Pair {
    /// The pair `source - target`.
    pub fn from_shapes(source: &Shape, target: &Shape, split: Split) -> Pair {
        Pair {
            name: format!("{}->{}", source.name, target.name),
            split,
            psi: source
                .coords
                .iter()
                .zip(&target.coords)
                .map(|(s, t)| s - t)
                .collect(),
        }
    }
}

/// Where an [`Instance`] came from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Source {
    /// The real data set at this directory.
    DataSet(std::path::PathBuf),
    /// The built-in fuselage model with this seed.
    Builtin {
        /// Seed of the shape generator.
        seed: u64,
    },
}

/// A complete problem: surrogate, shapes and pairs.
#[derive(Clone, Debug)]
pub struct Instance {
    /// Where it came from.
    pub source: Source,
    /// The surrogate.
    pub surrogate: Surrogate,
    /// All incoming shapes (train and test), for building training pairings.
    pub shapes: Vec<Shape>,
    /// The evaluation pairs (from `pairs.csv` or the built-in generator).
    pub pairs: Vec<Pair>,
}

impl Instance {
    /// Pairs of one split (or all with `None`).
    pub fn pairs_of(&self, split: Option<Split>) -> Vec<&Pair> {
        self.pairs
            .iter()
            .filter(|p| split.is_none_or(|s| p.split == s))
            .collect()
    }

    /// Shapes of one split.
    pub fn shapes_of(&self, split: Split) -> Vec<&Shape> {
        self.shapes.iter().filter(|s| s.split == split).collect()
    }

    /// Every ordered pairing of distinct training shapes (never a test shape).
    pub fn training_pairings(&self) -> Vec<Pair> {
        let train = self.shapes_of(Split::Train);
        let mut out = Vec::with_capacity(train.len() * train.len().saturating_sub(1));
        for s in &train {
            for t in &train {
                if s.name != t.name {
                    out.push(Pair::from_shapes(s, t, Split::Train));
                }
            }
        }
        out
    }
}

/// The gap metrics of one gap vector.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Maximum gap `max_i |delta_i|` (the paper's objective).
    pub mg: f64,
    /// Root-mean-square gap.
    pub rmsg: f64,
    /// Largest node distance `max_i sqrt(dy_i^2 + dz_i^2)`.
    pub max_node: f64,
}

impl Metrics {
    /// Metrics of an interleaved gap vector.
    pub fn of(delta: &[f64]) -> Metrics {
        // NaN-aware: `f64::max` drops a NaN operand, which reported a NaN gap as MG 0; a NaN
        // anywhere makes every metric NaN instead.
        if delta.iter().any(|d| d.is_nan()) {
            return Metrics {
                mg: f64::NAN,
                rmsg: f64::NAN,
                max_node: f64::NAN,
            };
        }
        let mg = delta.iter().fold(0.0f64, |a, &d| a.max(d.abs()));
        let rmsg = if delta.is_empty() {
            0.0
        } else {
            (delta.iter().map(|d| d * d).sum::<f64>() / delta.len() as f64).sqrt()
        };
        let max_node = delta
            .chunks_exact(2)
            .map(|c| (c[0] * c[0] + c[1] * c[1]).sqrt())
            .fold(0.0f64, f64::max);
        Metrics { mg, rmsg, max_node }
    }
}

#[cfg(test)]
mod tests {
    use super::Metrics;

    #[test]
    fn a_nan_gap_is_not_reported_as_mg_0() {
        // `f64::max` drops NaN: main reported MG 0.1 (and max node 0.1) here.
        let m = Metrics::of(&[0.1, f64::NAN, -0.05, 0.02]);
        assert!(
            m.mg.is_nan() && m.rmsg.is_nan() && m.max_node.is_nan(),
            "{m:?}"
        );
        let m = Metrics::of(&[0.1, 0.0, -0.3, 0.4]);
        assert_eq!((m.mg, m.max_node), (0.4, 0.5));
    }
}
