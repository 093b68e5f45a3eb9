//! Reading the real data set (Lutz et al. 2024, `../shared/data/lutz2024`, see its README.md)
//! and fitting the linear surrogate `U` from its finite-element runs.
//!
//! Layout of the data set directory:
//! - `fea/X_train.csv` (40 x 18), `fea/y_train.csv` (40 x 354), `fea/X_test.csv`,
//!   `fea/y_test.csv` (20 rows): no header; row `r` of X is a force vector (lbf), row `r` of y
//!   the node displacements it caused, interleaved `(dy_0, dz_0, dy_1, ...)`.
//! - `shapes/train/*.npy`, `shapes/test/*.npy`: one incoming fuselage each, `(177, 2)`
//!   little-endian float64 `(y, z)` per node; `shapes/SolutionInputUndeformed.npy` the nominal.
//! - `pairs.csv`: `split,source,target` with paths relative to `shapes/`.
//!
//! The surrogate is the least-squares solution of `y = X U^T` on the training rows (QR of the
//! 40 x 18 force matrix: well-posed, the FE response is linear); the test rows measure how well
//! it generalises (about 4e-8 relative for the real set). Force bounds are +-1000 lbf, those of
//! the source repository's environment.
//!
//! Geometry convention (checked against the nominal shape in the tests): a node at angle
//! `theta` sits at `(y, z) = R (cos theta, sin theta)`, i.e. `theta` is measured from the `+y`
//! axis towards `+z` (counter-clockwise in the `(y, z)` plane, `atan2(z, y)`); `-90` deg is the
//! bottom of the section (`z = -R`). Actuator `j` is at `theta_j = 12 - 12 j` deg
//! (`linspace(12, -192, 18)`), on the lower arc; each coincides with a measurement node.
//!
//! **Note:** every failure is a [`DataError`] that names the offending file and the problem;
//! nothing on these paths panics. The CLI maps it to exit code 2.

pub mod npy;
pub mod surrogate_file;
pub mod table;

use crate::problem::{Instance, Pair, Shape, Source, Split, Surrogate};
use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use std::path::{Component, Path, PathBuf};

/// Measurement nodes of the real data set's edge.
pub const NODES: usize = 177;
/// Candidate actuator positions.
pub const ACTUATORS: usize = 18;
/// Radius of the nominal edge (inches).
pub const RADIUS: f64 = 108.0;
/// Force bound per actuator (lbf): `-FORCE_BOUND <= F_j <= FORCE_BOUND`.
pub const FORCE_BOUND: f64 = 1000.0;
/// Largest length magnitude accepted in a data file (inches): shape coordinates and FE
/// displacements. The real set's largest is 110 in (a coordinate of the 108-inch edge) and its
/// largest displacement 3.6 in; 100 times the section's size is no fuselage, and values near
/// `f64::MAX` overflow the metrics and the fit (a 1e308 gave `mean.mg: null`).
pub const LENGTH_LIMIT: f64 = 1e4;
/// Largest force magnitude accepted in an FE input file (lbf): 1,000 times the actuators'
/// bound [`FORCE_BOUND`] (the real set's largest is 199 lbf).
pub const FORCE_LIMIT: f64 = 1e6;
/// Angle of actuator 0 (degrees, convention in the module docs).
pub const ACTUATOR_FIRST_DEG: f64 = 12.0;
/// Angle of the last actuator (degrees).
pub const ACTUATOR_LAST_DEG: f64 = -192.0;
/// File-name prefix of the shape files, dropped from shape names (`SolutionInputDP08` -> `DP08`).
const SHAPE_PREFIX: &str = "SolutionInput";

/// A malformed or missing data file. Every variant names the file.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DataError {
    /// A file or directory the data set needs does not exist.
    #[error("{path}: no such file or directory", path = .path.display())]
    MissingFile {
        /// The missing path.
        path: PathBuf,
    },
    /// Reading failed for another reason.
    #[error("{path}: {source}", path = .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A `.npy` file without the `\x93NUMPY` magic.
    #[error("{path}: not a .npy file (bad magic)", path = .path.display())]
    BadMagic {
        /// The file.
        path: PathBuf,
    },
    /// A `.npy` format version other than 1.0, 2.0, 3.0.
    #[error("{path}: unsupported .npy version {major}.{minor}", path = .path.display())]
    BadVersion {
        /// The file.
        path: PathBuf,
        /// Major version byte.
        major: u8,
        /// Minor version byte.
        minor: u8,
    },
    /// A `.npy` header that is not the expected dict.
    #[error("{path}: bad .npy header: {msg}", path = .path.display())]
    BadHeader {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        msg: String,
    },
    /// A `.npy` dtype other than little-endian float64.
    #[error("{path}: dtype '{descr}', expected '<f8' (little-endian float64)", path = .path.display())]
    BadDtype {
        /// The file.
        path: PathBuf,
        /// The `descr` found.
        descr: String,
    },
    /// A `.npy` file in Fortran (column-major) order.
    #[error("{path}: fortran_order is True, expected C order", path = .path.display())]
    FortranOrder {
        /// The file.
        path: PathBuf,
    },
    /// A `.npy` array of the wrong shape.
    #[error("{path}: shape {got:?}, expected {expected:?}", path = .path.display())]
    BadShape {
        /// The file.
        path: PathBuf,
        /// The shape required.
        expected: Vec<usize>,
        /// The shape found.
        got: Vec<usize>,
    },
    /// Fewer data bytes than the header's shape needs.
    #[error("{path}: truncated: {got_bytes} data bytes, expected {expected_bytes}", path = .path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Bytes the shape needs.
        expected_bytes: usize,
        /// Bytes present.
        got_bytes: usize,
    },
    /// More data bytes than the header's shape needs.
    #[error("{path}: {got_bytes} data bytes, expected {expected_bytes} (trailing data)", path = .path.display())]
    TrailingData {
        /// The file.
        path: PathBuf,
        /// Bytes the shape needs.
        expected_bytes: usize,
        /// Bytes present.
        got_bytes: usize,
    },
    /// A NaN or infinite value in a `.npy` file.
    #[error("{path}: value {value} at flat index {index} is not finite", path = .path.display())]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// Row-major index of the value.
        index: usize,
        /// The value.
        value: f64,
    },
    /// A finite value beyond the magnitude a data file can hold ([`LENGTH_LIMIT`],
    /// [`FORCE_LIMIT`]).
    #[error("{path}: value {value:e} at flat index {index} exceeds the {what} limit {limit:e}", path = .path.display())]
    OutOfRange {
        /// The file.
        path: PathBuf,
        /// Row-major index of the value.
        index: usize,
        /// The value.
        value: f64,
        /// What the file holds (`length` or `force`).
        what: &'static str,
        /// The limit on its magnitude.
        limit: f64,
    },
    /// A bad CSV cell (not a number, NaN, empty) or a CSV syntax error (`col` 0 = whole line).
    #[error("{path}: line {line}, column {col}: {msg}", path = .path.display())]
    Csv {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// 1-based column (0 if the error is not about one cell).
        col: usize,
        /// What is wrong.
        msg: String,
    },
    /// A CSV row with the wrong number of cells.
    #[error("{path}: line {line}: {got} columns, expected {expected}", path = .path.display())]
    Ragged {
        /// The file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// Cells required.
        expected: usize,
        /// Cells found.
        got: usize,
    },
    /// A file without any data rows.
    #[error("{path}: no data rows", path = .path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// Force and displacement files with different row counts.
    #[error("{path}: {got} rows, but its force file has {expected}", path = .path.display())]
    RowMismatch {
        /// The displacement file.
        path: PathBuf,
        /// Rows of the force file.
        expected: usize,
        /// Rows of this file.
        got: usize,
    },
    /// The training forces do not determine `U` (fewer rows than actuators, or dependent rows).
    #[error("{path}: cannot fit U: {msg}", path = .path.display())]
    RankDeficient {
        /// The force file.
        path: PathBuf,
        /// Why.
        msg: String,
    },
    /// A pair with a split other than `train`/`test`.
    #[error("{path}: line {line}: unknown split '{split}' (expected train or test)", path = .path.display())]
    UnknownSplit {
        /// The pairs file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// The split cell.
        split: String,
    },
    /// A pair path that is not an existing shape file (or names the same shape twice).
    #[error("{path}: line {line}: shape '{entry}': {reason}", path = .path.display())]
    PairPath {
        /// The pairs file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// The path cell.
        entry: String,
        /// Why it is rejected.
        reason: String,
    },
    /// A test pair using a training shape, or the reverse.
    #[error("{path}: line {line}: {split} pair uses shape '{entry}' of the other split", path = .path.display())]
    SplitMismatch {
        /// The pairs file.
        path: PathBuf,
        /// 1-based line.
        line: u64,
        /// The pair's split.
        split: String,
        /// The offending path cell.
        entry: String,
    },
    /// A shape directory without any `.npy` file.
    #[error("{path}: no .npy shape files", path = .path.display())]
    NoShapes {
        /// The directory.
        path: PathBuf,
    },
    /// A data set or surrogate file larger than the core's capacity (n = 2 x nodes <=
    /// `N_MAX`, m <= `M_MAX`), or with an odd displacement width.
    #[error("{path}: {what} {got}: {limit}", path = .path.display())]
    Dimension {
        /// The file.
        path: PathBuf,
        /// What is counted (`nodes`, `actuators`, `displacement columns`).
        what: &'static str,
        /// The count found.
        got: usize,
        /// What it must be.
        limit: String,
    },
    /// A surrogate file (written by `sapo surrogate fit --out`) that cannot be used: another
    /// format, inconsistent sizes, non-finite or absurd values, a plant fingerprint that does
    /// not match its own `U`.
    #[error("{path}: surrogate file: {reason}", path = .path.display())]
    BadSurrogate {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Two shape files with the same short name.
    #[error("{path}: shape name '{name}' is used twice", path = .path.display())]
    DuplicateShape {
        /// The second file.
        path: PathBuf,
        /// The name.
        name: String,
    },
}

/// Reads a whole file, mapping a missing file to [`DataError::MissingFile`].
fn read_file(path: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(path).map_err(|e| io_error(path, e))
}

fn io_error(path: &Path, e: std::io::Error) -> DataError {
    if e.kind() == std::io::ErrorKind::NotFound {
        DataError::MissingFile {
            path: path.to_path_buf(),
        }
    } else {
        DataError::Io {
            path: path.to_path_buf(),
            source: e,
        }
    }
}

/// The data set directory: env `SAPO_DATA` if set, else `../shared/data/lutz2024` relative to
/// the current directory (the repository root).
pub fn default_data_dir() -> PathBuf {
    match std::env::var_os("SAPO_DATA") {
        Some(d) if !d.is_empty() => PathBuf::from(d),
        _ => PathBuf::from("../shared/data/lutz2024"),
    }
}

/// Actuator angles in degrees, `linspace(12, -192, m)` (convention in the module docs).
pub fn actuator_angles_deg(m: usize) -> Vec<f64> {
    match m {
        0 => Vec::new(),
        1 => vec![ACTUATOR_FIRST_DEG],
        _ => {
            let step = (ACTUATOR_LAST_DEG - ACTUATOR_FIRST_DEG) / (m - 1) as f64;
            (0..m)
                .map(|j| ACTUATOR_FIRST_DEG + step * j as f64)
                .collect()
        }
    }
}

/// `(y, z)` of the [`ACTUATORS`] actuator stations on the nominal circle of radius `radius`:
/// `(R cos theta_j, R sin theta_j)` with `theta_j` from [`actuator_angles_deg`].
pub fn actuator_coords(radius: f64) -> Vec<[f64; 2]> {
    actuator_angles_deg(ACTUATORS)
        .into_iter()
        .map(|d| {
            let t = d.to_radians();
            [radius * t.cos(), radius * t.sin()]
        })
        .collect()
}

/// The outcome of [`fit_surrogate`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitReport {
    /// Training rows used in the fit.
    pub train_rows: usize,
    /// Held-out rows.
    pub test_rows: usize,
    /// Rows of `U` (2 x nodes).
    pub n: usize,
    /// Columns of `U` (actuators).
    pub m: usize,
    /// `||X_train U^T - y_train||_F / ||y_train||_F`.
    pub train_rel_err: f64,
    /// `||X_test U^T - y_test||_F / ||y_test||_F`.
    pub test_rel_err: f64,
    /// Smallest Euclidean column norm of `U` (in/lbf).
    pub col_norm_min: f64,
    /// Largest Euclidean column norm of `U` (in/lbf).
    pub col_norm_max: f64,
    /// Largest `|U_ij|` (in/lbf).
    pub max_abs: f64,
    /// `min |R_ii| / max |R_ii|` of the QR of `X_train` (an inverse condition estimate).
    pub r_diag_ratio: f64,
}

/// Fits `U` (n x m) by least squares `y = X U^T` on `fea/X_train.csv`, `fea/y_train.csv`,
/// and measures it on `fea/X_test.csv`, `fea/y_test.csv`. Bounds are +-[`FORCE_BOUND`].
pub fn fit_surrogate(dir: &Path) -> Result<(Surrogate, FitReport), DataError> {
    let fea = dir.join("fea");
    let (xp, yp) = (fea.join("X_train.csv"), fea.join("y_train.csv"));
    let (xtp, ytp) = (fea.join("X_test.csv"), fea.join("y_test.csv"));
    // The sizes are the data's own: m force columns, n = 2 x nodes displacement columns.
    let (m, n) = (
        table::read_numeric_any_width(&xp)?.cols,
        table::read_numeric_any_width(&yp)?.cols,
    );
    check_dimensions(&xp, &yp, m, n)?;
    let (x, y) = read_runs(&xp, &yp, m, n)?;
    let (xt, yt) = read_runs(&xtp, &ytp, m, n)?;
    if x.nrows() < m {
        return Err(DataError::RankDeficient {
            path: xp,
            msg: format!("{} force rows for {m} actuators", x.nrows()),
        });
    }
    let qr = x.clone().qr();
    let r = qr.r();
    let diag: Vec<f64> = (0..m).map(|i| r[(i, i)].abs()).collect();
    let dmax = diag.iter().copied().fold(0.0, f64::max);
    let dmin = diag.iter().copied().fold(f64::INFINITY, f64::min);
    let ratio = if dmax > 0.0 { dmin / dmax } else { 0.0 };
    // Below this the fit would amplify round-off of the FE output beyond its 1e-8 accuracy.
    if ratio < 1e-10 {
        return Err(DataError::RankDeficient {
            path: xp,
            msg: format!("force rows are (nearly) dependent, min/max |R_ii| = {ratio:.3e}"),
        });
    }
    let qty = qr.q().transpose() * &y;
    let ut = r
        .solve_upper_triangular(&qty)
        .ok_or_else(|| DataError::RankDeficient {
            path: xp.clone(),
            msg: "triangular solve failed".into(),
        })?;
    let u_mat = ut.transpose(); // n x m, column-major storage = the Surrogate layout
    let rel = |x: &DMatrix<f64>, y: &DMatrix<f64>| (x * &ut - y).norm() / y.norm();
    let col_norms: Vec<f64> = (0..m).map(|j| u_mat.column(j).norm()).collect();
    let report = FitReport {
        train_rows: x.nrows(),
        test_rows: xt.nrows(),
        n,
        m,
        train_rel_err: rel(&x, &y),
        test_rel_err: rel(&xt, &yt),
        col_norm_min: col_norms.iter().copied().fold(f64::INFINITY, f64::min),
        col_norm_max: col_norms.iter().copied().fold(0.0, f64::max),
        max_abs: u_mat.amax(),
        r_diag_ratio: ratio,
    };
    let surrogate = Surrogate {
        n,
        m,
        u: u_mat.as_slice().to_vec(),
        lo: vec![-FORCE_BOUND; m],
        hi: vec![FORCE_BOUND; m],
    };
    Ok((surrogate, report))
}

/// Refuses sizes the core cannot hold: `1 <= m <= M_MAX` actuators (named by `xp`) and an
/// even `2 <= n <= N_MAX` (named by `yp`).
pub fn check_dimensions(xp: &Path, yp: &Path, m: usize, n: usize) -> Result<(), DataError> {
    let dim = |path: &Path, what, got, limit: String| DataError::Dimension {
        path: path.to_path_buf(),
        what,
        got,
        limit,
    };
    if m == 0 || m > sapo_core::M_MAX {
        return Err(dim(
            xp,
            "actuators",
            m,
            format!("must be 1..={} (the core's M_MAX)", sapo_core::M_MAX),
        ));
    }
    if !n.is_multiple_of(2) {
        return Err(dim(
            yp,
            "displacement columns",
            n,
            "must be even ((dy, dz) per node)".into(),
        ));
    }
    if !(2..=sapo_core::N_MAX).contains(&n) {
        return Err(dim(
            yp,
            "nodes",
            n / 2,
            format!(
                "must be 1..={} (n = 2 x nodes <= the core's N_MAX = {})",
                sapo_core::N_MAX / 2,
                sapo_core::N_MAX
            ),
        ));
    }
    Ok(())
}

/// Reads one force file (rows x m) and its displacement file (rows x n).
fn read_runs(
    xp: &Path,
    yp: &Path,
    m: usize,
    n: usize,
) -> Result<(DMatrix<f64>, DMatrix<f64>), DataError> {
    let x = table::read_numeric(xp, m)?;
    within(xp, &x.data, "force", FORCE_LIMIT)?;
    let y = table::read_numeric(yp, n)?;
    within(yp, &y.data, "length", LENGTH_LIMIT)?;
    if x.rows != y.rows {
        return Err(DataError::RowMismatch {
            path: yp.to_path_buf(),
            expected: x.rows,
            got: y.rows,
        });
    }
    Ok((
        DMatrix::from_row_slice(x.rows, m, &x.data),
        DMatrix::from_row_slice(y.rows, n, &y.data),
    ))
}

/// Reads one shape file of `nodes` nodes.
pub fn load_shape(path: &Path, nodes: usize, split: Split) -> Result<Shape, DataError> {
    let coords = npy::read_f64_matrix(path, nodes, 2)?;
    within(path, &coords, "length", LENGTH_LIMIT)?;
    Ok(Shape {
        name: shape_name(path),
        split,
        coords,
    })
}

/// Refuses the first value of `values` whose magnitude exceeds `limit`.
pub(crate) fn within(
    path: &Path,
    values: &[f64],
    what: &'static str,
    limit: f64,
) -> Result<(), DataError> {
    match values.iter().position(|v| v.abs() > limit) {
        None => Ok(()),
        Some(index) => Err(DataError::OutOfRange {
            path: path.to_path_buf(),
            index,
            value: values[index],
            what,
            limit,
        }),
    }
}

/// The nominal (design) shape `shapes/SolutionInputUndeformed.npy` (its split is irrelevant and
/// set to `Test`, as it is never trained on).
pub fn load_undeformed(dir: &Path) -> Result<Shape, DataError> {
    let path = dir.join("shapes").join("SolutionInputUndeformed.npy");
    load_shape(&path, NODES, Split::Test)
}

/// `shapes/train/SolutionInputDP08.npy` -> `DP08`.
pub fn shape_name(path: &Path) -> String {
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    match stem.strip_prefix(SHAPE_PREFIX) {
        Some(rest) if !rest.is_empty() => rest.to_string(),
        _ => stem,
    }
}

/// The `.npy` files of one shape folder, sorted by file name.
fn shape_files(dir: &Path) -> Result<Vec<PathBuf>, DataError> {
    let rd = std::fs::read_dir(dir).map_err(|e| io_error(dir, e))?;
    let mut files = Vec::new();
    for entry in rd {
        let entry = entry.map_err(|e| io_error(dir, e))?;
        let p = entry.path();
        if p.extension().is_some_and(|e| e == "npy") && p.is_file() {
            files.push(p);
        }
    }
    if files.is_empty() {
        return Err(DataError::NoShapes {
            path: dir.to_path_buf(),
        });
    }
    files.sort();
    Ok(files)
}

/// What [`load`] reads besides the data set's own `pairs.csv` and the fit from `fea/`.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// A pairs CSV in the `pairs.csv` format instead of `dir/pairs.csv` (any path). Its cells
    /// are absolute paths, paths relative to the data set's `shapes/`, or paths relative to
    /// the pairs file's own directory, tried in that order.
    pub pairs: Option<PathBuf>,
    /// A surrogate file ([`surrogate_file`], what `sapo surrogate fit --out` writes) used
    /// instead of fitting `U` from `fea/` (which then need not exist).
    pub surrogate: Option<PathBuf>,
    /// Also read every shape of `shapes/train`, the pool the training pairings
    /// ([`Instance::training_pairings`]) and the quantisation calibration draw on. Without it
    /// only the shapes the pairs use are read, so a bad file elsewhere in `shapes/` breaks
    /// nothing.
    pub training_pool: bool,
}

/// The shapes read so far, by canonical path, and the split each is used in.
struct ShapeStore<'a> {
    nodes: usize,
    shapes_dir: &'a Path,
    /// Canonical `shapes/train` and `shapes/test` (when they exist).
    split_dirs: [(Option<PathBuf>, Split); 2],
    /// `(canonical path, shape)` in the order read.
    shapes: Vec<(PathBuf, Shape)>,
}

impl<'a> ShapeStore<'a> {
    fn new(shapes_dir: &'a Path, nodes: usize) -> Self {
        let canon = |p: PathBuf| std::fs::canonicalize(p).ok();
        ShapeStore {
            nodes,
            shapes_dir,
            split_dirs: [
                (canon(shapes_dir.join("train")), Split::Train),
                (canon(shapes_dir.join("test")), Split::Test),
            ],
            shapes: Vec::new(),
        }
    }

    /// The split a file's folder gives it: `Some` inside `shapes/train` or `shapes/test`,
    /// `None` anywhere else (the data set's nominal `shapes/SolutionInputUndeformed.npy`, a
    /// user's own folder), where the pairs file's split cell says it.
    fn folder_split(&self, canon: &Path) -> Option<Split> {
        self.split_dirs.iter().find_map(|(d, split)| {
            d.as_ref()
                .is_some_and(|d| canon.parent() == Some(d.as_path()))
                .then_some(*split)
        })
    }

    /// The shape at `canon` (read once), whose split is `split` (the folder's, or the first
    /// pair's that uses it). `Err(split)` if it was read before for the other split.
    fn get(
        &mut self,
        path: &Path,
        canon: PathBuf,
        split: Split,
    ) -> Result<Result<usize, Split>, DataError> {
        if let Some(i) = self.shapes.iter().position(|(c, _)| *c == canon) {
            let have = self.shapes[i].1.split;
            return Ok(if have == split { Ok(i) } else { Err(have) });
        }
        let shape = load_shape(path, self.nodes, split)?;
        if self.shapes.iter().any(|(_, s)| s.name == shape.name) {
            return Err(DataError::DuplicateShape {
                path: path.to_path_buf(),
                name: shape.name,
            });
        }
        self.shapes.push((canon, shape));
        Ok(Ok(self.shapes.len() - 1))
    }

    /// Every shape of `shapes/train` not read yet.
    fn add_training_pool(&mut self) -> Result<(), DataError> {
        for path in shape_files(&self.shapes_dir.join("train"))? {
            let canon = std::fs::canonicalize(&path).map_err(|e| io_error(&path, e))?;
            if self.get(&path, canon, Split::Train)?.is_err() {
                return Err(DataError::DuplicateShape {
                    name: shape_name(&path),
                    path,
                });
            }
        }
        Ok(())
    }

    /// The shapes, training shapes first, each split sorted by path (the order the pool's
    /// pairings are drawn in; the pairs keep the order of their file).
    fn into_shapes(mut self) -> Vec<Shape> {
        self.shapes.sort_by(|(a, sa), (b, sb)| {
            (sa.split != Split::Train, a.as_path()).cmp(&(sb.split != Split::Train, b.as_path()))
        });
        self.shapes.into_iter().map(|(_, s)| s).collect()
    }
}

/// Parses a split cell.
fn parse_split(s: &str) -> Option<Split> {
    match s {
        "train" => Some(Split::Train),
        "test" => Some(Split::Test),
        _ => None,
    }
}

/// Resolves one path cell of a pairs file to an existing file: absolute, else relative to the
/// data set's `shapes/` (without `..`), else relative to the pairs file's directory.
fn resolve_pair_path(
    pairs_path: &Path,
    line: u64,
    entry: &str,
    shapes_dir: &Path,
) -> Result<PathBuf, DataError> {
    let bad = |reason: &str| DataError::PairPath {
        path: pairs_path.to_path_buf(),
        line,
        entry: entry.to_string(),
        reason: reason.to_string(),
    };
    let rel = Path::new(entry);
    if entry.is_empty() {
        return Err(bad("empty path"));
    }
    if rel.is_absolute() {
        return if rel.is_file() {
            Ok(rel.to_path_buf())
        } else {
            Err(bad("no such file"))
        };
    }
    let inside = rel
        .components()
        .all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
    if inside && shapes_dir.join(rel).is_file() {
        return Ok(shapes_dir.join(rel));
    }
    let beside = pairs_path.parent().unwrap_or(Path::new(".")).join(rel);
    if beside.is_file() {
        return Ok(beside);
    }
    Err(bad(
        "no such file under shapes/ or beside the pairs file (cells are absolute, relative to \
         the data set's shapes/, or relative to the pairs file's folder)",
    ))
}

/// Reads a pairs file, reading each shape it names the first time it is used.
fn load_pairs(pairs_path: &Path, store: &mut ShapeStore) -> Result<Vec<Pair>, DataError> {
    let rows = table::read_pairs(pairs_path)?;
    let mut pairs = Vec::with_capacity(rows.len());
    for row in rows {
        let split = parse_split(&row.split).ok_or_else(|| DataError::UnknownSplit {
            path: pairs_path.to_path_buf(),
            line: row.line,
            split: row.split.clone(),
        })?;
        let mut ends = [0usize; 2];
        for (k, entry) in [&row.source, &row.target].into_iter().enumerate() {
            let path = resolve_pair_path(pairs_path, row.line, entry, store.shapes_dir)?;
            let canon = std::fs::canonicalize(&path).map_err(|e| io_error(&path, e))?;
            let mismatch = || DataError::SplitMismatch {
                path: pairs_path.to_path_buf(),
                line: row.line,
                split: row.split.clone(),
                entry: entry.clone(),
            };
            if store
                .folder_split(&canon)
                .is_some_and(|folder| folder != split)
            {
                return Err(mismatch());
            }
            ends[k] = store.get(&path, canon, split)?.map_err(|_| mismatch())?;
        }
        let (source, target) = (&store.shapes[ends[0]].1, &store.shapes[ends[1]].1);
        if source.name == target.name {
            return Err(DataError::PairPath {
                path: pairs_path.to_path_buf(),
                line: row.line,
                entry: row.target.clone(),
                reason: "source and target are the same shape".into(),
            });
        }
        pairs.push(Pair::from_shapes(source, target, split));
    }
    Ok(pairs)
}

/// Loads the whole data set: `U` fitted from `fea/` ([`fit_surrogate`]), every shape of
/// `shapes/train` (the training pool) and the shapes the pairs use, and the pairs of
/// `pairs_file` or of `dir/pairs.csv` (see [`LoadOptions::pairs`] for the paths). Shapes are
/// named by file stem without `SolutionInput`.
pub fn load_dataset(dir: &Path, pairs_file: Option<&Path>) -> Result<Instance, DataError> {
    load(
        dir,
        &LoadOptions {
            pairs: pairs_file.map(Path::to_path_buf),
            surrogate: None,
            training_pool: true,
        },
    )
}

/// Loads a data set as `opts` says: the surrogate from its file or the fit, the pairs, and the
/// shapes they use (plus the training pool if asked). The node count is the surrogate's
/// (`n / 2`); every shape must have it.
pub fn load(dir: &Path, opts: &LoadOptions) -> Result<Instance, DataError> {
    let surrogate = match &opts.surrogate {
        Some(path) => surrogate_file::read(path)?,
        None => fit_surrogate(dir)?.0,
    };
    let shapes_dir = dir.join("shapes");
    let mut store = ShapeStore::new(&shapes_dir, surrogate.n / 2);
    let default_pairs = dir.join("pairs.csv");
    let pairs_path = opts.pairs.as_deref().unwrap_or(&default_pairs);
    let pairs = load_pairs(pairs_path, &mut store)?;
    if opts.training_pool {
        store.add_training_pool()?;
    }
    Ok(Instance {
        source: Source::DataSet(dir.to_path_buf()),
        surrogate,
        shapes: store.into_shapes(),
        pairs,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn actuator_angles_match_linspace() {
        let a = actuator_angles_deg(ACTUATORS);
        assert_eq!(a.len(), 18);
        assert!((a[0] - 12.0).abs() < 1e-12 && (a[17] + 192.0).abs() < 1e-12);
        assert!((a[1] - 0.0).abs() < 1e-12 && (a[8] + 84.0).abs() < 1e-12);
        let c = actuator_coords(RADIUS);
        // Actuator 1 at 0 deg is on the +y axis; actuator 17 at -192 deg is at y < 0, z > 0.
        assert!((c[1][0] - 108.0).abs() < 1e-9 && c[1][1].abs() < 1e-9);
        assert!(c[17][0] < -100.0 && c[17][1] > 20.0);
    }

    #[test]
    fn short_names() {
        assert_eq!(
            shape_name(Path::new("shapes/train/SolutionInputDP08.npy")),
            "DP08"
        );
        assert_eq!(shape_name(Path::new("x/other.npy")), "other");
        assert_eq!(shape_name(Path::new("SolutionInput.npy")), "SolutionInput");
    }
}
