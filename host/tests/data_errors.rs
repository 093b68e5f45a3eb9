//! Reading the real data set: the figures it must reproduce, and every malformed case as a
//! typed `DataError` that names the file (and the line/column for CSV), including through the
//! `sapo` binary (exit code 2, no panic).
//!
//! Each malformed case works on its own copy of the data set in a temporary directory, made at
//! run time and removed afterwards; nothing of the data set is committed.

use sapo::data::{self, DataError};
use sapo::{Metrics, Split};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};

type TestResult = Result<(), Box<dyn std::error::Error>>;

/// The real data set, or `None` (with a notice) when it is absent outside CI; in CI a missing
/// data set fails the test.
fn data_dir() -> Option<PathBuf> {
    let dir = std::env::var_os("SAPO_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/lutz2024")
        });
    if dir.join("fea").is_dir() {
        return Some(dir);
    }
    assert!(
        std::env::var_os("CI").is_none(),
        "data set missing at {} (CI is set)",
        dir.display()
    );
    eprintln!("notice: data set not found at {}, skipping", dir.display());
    None
}

/// A writable copy of the data set (fea/, shapes/, pairs.csv), removed on drop.
struct Copy {
    root: PathBuf,
}

impl Drop for Copy {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.root);
    }
}

impl Copy {
    fn new(src: &Path) -> std::io::Result<Copy> {
        static COUNTER: AtomicUsize = AtomicUsize::new(0);
        let root = std::env::temp_dir().join(format!(
            "sapo-data-errors-{}-{}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&root);
        for sub in ["fea", "shapes", "shapes/train", "shapes/test"] {
            std::fs::create_dir_all(root.join(sub))?;
            for e in std::fs::read_dir(src.join(sub))? {
                let p = e?.path();
                if p.is_file() {
                    if let Some(name) = p.file_name() {
                        let dst = root.join(sub).join(name);
                        std::fs::copy(&p, &dst)?;
                        // The data set is read-only; the copy must be writable.
                        let mut perm = std::fs::metadata(&dst)?.permissions();
                        #[allow(clippy::permissions_set_readonly_false)]
                        perm.set_readonly(false);
                        std::fs::set_permissions(&dst, perm)?;
                    }
                }
            }
        }
        std::fs::write(
            root.join("pairs.csv"),
            std::fs::read(src.join("pairs.csv"))?,
        )?;
        Ok(Copy { root })
    }

    fn path(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }

    fn edit_bytes(&self, rel: &str, f: impl FnOnce(&mut Vec<u8>)) -> std::io::Result<()> {
        let p = self.path(rel);
        let mut b = std::fs::read(&p)?;
        f(&mut b);
        std::fs::write(p, b)
    }

    /// Replaces line `line` (1-based) of a text file.
    fn edit_line(
        &self,
        rel: &str,
        line: usize,
        f: impl FnOnce(&str) -> String,
    ) -> std::io::Result<()> {
        let p = self.path(rel);
        let text = std::fs::read_to_string(&p)?;
        let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
        lines[line - 1] = f(&lines[line - 1]);
        std::fs::write(p, lines.join("\n") + "\n")
    }

    fn load(&self) -> Result<sapo::Instance, DataError> {
        data::load_dataset(&self.root, None)
    }
}

/// Runs `case` on a fresh copy, unless the data set is absent (outside CI).
fn with_copy(case: impl FnOnce(&Copy) -> TestResult) -> TestResult {
    let Some(src) = data_dir() else { return Ok(()) };
    let copy = Copy::new(&src)?;
    case(&copy)
}

/// The error's message names `file`.
fn names(e: &DataError, file: &str) {
    let msg = e.to_string();
    assert!(msg.contains(file), "message {msg:?} does not name {file}");
}

const SHAPE: &str = "shapes/train/SolutionInputDP05.npy";
/// Byte offset of the data in a v1.0 file with a 118-byte header (as in the data set).
const DATA_START: usize = 128;

#[test]
fn the_real_set_reproduces_its_reference_figures() -> TestResult {
    let Some(dir) = data_dir() else { return Ok(()) };
    let (s, r) = data::fit_surrogate(&dir)?;
    println!(
        "fit: train {} rows, test {} rows, rel err train {:.3e}, test {:.3e}, column norms {:.4e} .. {:.4e}",
        r.train_rows, r.test_rows, r.train_rel_err, r.test_rel_err, r.col_norm_min, r.col_norm_max
    );
    assert_eq!((s.n, s.m, r.train_rows, r.test_rows), (354, 18, 40, 20));
    assert!(r.test_rel_err < 1e-6 && r.train_rel_err < 1e-6, "{r:?}");
    // The README's "about 4e-8": a much larger value would mean a wrong layout, not noise.
    assert!(r.test_rel_err > 1e-9);
    let inst = data::load_dataset(&dir, None)?;
    assert_eq!(inst.surrogate, s);
    assert_eq!(inst.shapes_of(Split::Train).len(), 41);
    assert_eq!(inst.shapes_of(Split::Test).len(), 20);
    assert_eq!(inst.shapes[0].name, "DP00");
    assert_eq!(inst.shapes[41].name, "DP41");
    let train = inst.pairs_of(Some(Split::Train));
    let test = inst.pairs_of(Some(Split::Test));
    assert_eq!((train.len(), test.len()), (54, 30));
    assert_eq!(train[0].name, "DP08->DP37");
    let m: Vec<Metrics> = test.iter().map(|p| Metrics::of(&p.psi)).collect();
    let mg = m.iter().map(|x| x.mg).sum::<f64>() / 30.0;
    let rmsg = m.iter().map(|x| x.rmsg).sum::<f64>() / 30.0;
    println!("test pairs: mean initial MG {mg:.5}, RMSG {rmsg:.5}");
    assert!((mg - 1.1359).abs() < 1e-3, "MG {mg}");
    assert!((rmsg - 0.5547).abs() < 1e-3, "RMSG {rmsg}");
    // A given pairs file replaces pairs.csv (paths still relative to shapes/).
    let tmp = std::env::temp_dir().join(format!("sapo-pairs-{}.csv", std::process::id()));
    std::fs::write(
        &tmp,
        "split,source,target\ntest,test/SolutionInputDP41.npy,test/SolutionInputDP42.npy\n",
    )?;
    let two = data::load_dataset(&dir, Some(&tmp));
    let _ = std::fs::remove_file(&tmp);
    let two = two?;
    assert_eq!(two.pairs.len(), 1);
    assert_eq!(two.pairs[0].name, "DP41->DP42");
    Ok(())
}

#[test]
fn the_geometry_convention_matches_the_nominal_shape() -> TestResult {
    let Some(dir) = data_dir() else { return Ok(()) };
    let nominal = data::load_undeformed(&dir)?;
    let nodes: Vec<[f64; 2]> = nominal
        .coords
        .chunks_exact(2)
        .map(|c| [c[0], c[1]])
        .collect();
    assert_eq!(nodes.len(), 177);
    for p in &nodes {
        assert!(((p[0] * p[0] + p[1] * p[1]).sqrt() - 108.0).abs() < 1e-6);
    }
    // Every actuator station is a node of the nominal shape.
    for (j, a) in data::actuator_coords(data::RADIUS).iter().enumerate() {
        let d = nodes
            .iter()
            .map(|p| ((p[0] - a[0]).powi(2) + (p[1] - a[1]).powi(2)).sqrt())
            .fold(f64::INFINITY, f64::min);
        assert!(d < 1e-5, "actuator {j} is {d} from the nearest node");
    }
    Ok(())
}

#[test]
fn bad_magic() -> TestResult {
    with_copy(|c| {
        c.edit_bytes(SHAPE, |b| b[0] = b'x')?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(matches!(e, DataError::BadMagic { .. }), "{e:?}");
        names(&e, "SolutionInputDP05.npy");
        Ok(())
    })
}

#[test]
fn wrong_dtype() -> TestResult {
    with_copy(|c| {
        c.edit_bytes(SHAPE, |b| {
            if let Some(i) = b.windows(3).position(|w| w == b"<f8") {
                b[i + 2] = b'4';
            }
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(&e, DataError::BadDtype { descr, .. } if descr == "<f4"),
            "{e:?}"
        );
        names(&e, "SolutionInputDP05.npy");
        Ok(())
    })
}

#[test]
fn fortran_order() -> TestResult {
    with_copy(|c| {
        c.edit_bytes(SHAPE, |b| {
            if let Some(i) = b.windows(5).position(|w| w == b"False") {
                b[i..i + 5].copy_from_slice(b"True ");
            }
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(matches!(e, DataError::FortranOrder { .. }), "{e:?}");
        names(&e, "SolutionInputDP05.npy");
        Ok(())
    })
}

#[test]
fn wrong_shape() -> TestResult {
    with_copy(|c| {
        c.edit_bytes(SHAPE, |b| {
            if let Some(i) = b.windows(8).position(|w| w == b"(177, 2)") {
                b[i..i + 8].copy_from_slice(b"(176, 2)");
            }
            b.truncate(b.len() - 16);
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(&e, DataError::BadShape { expected, got, .. } if expected == &[177, 2] && got == &[176, 2]),
            "{e:?}"
        );
        names(&e, "SolutionInputDP05.npy");
        Ok(())
    })
}

#[test]
fn truncated() -> TestResult {
    with_copy(|c| {
        c.edit_bytes(SHAPE, |b| b.truncate(b.len() - 5))?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(
                e,
                DataError::Truncated {
                    expected_bytes: 2832,
                    got_bytes: 2827,
                    ..
                }
            ),
            "{e:?}"
        );
        names(&e, "SolutionInputDP05.npy");
        Ok(())
    })
}

#[test]
fn nan_in_a_shape() -> TestResult {
    with_copy(|c| {
        c.edit_bytes(SHAPE, |b| {
            let at = DATA_START + 8 * 37;
            b[at..at + 8].copy_from_slice(&f64::NAN.to_le_bytes());
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(matches!(e, DataError::NonFinite { index: 37, .. }), "{e:?}");
        names(&e, "SolutionInputDP05.npy");
        Ok(())
    })
}

/// `sapo eval` on the copy exits 2 with a message naming `file` and `value`, no panic.
fn binary_refuses(c: &Copy, file: &str, value: &str) -> TestResult {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_sapo"))
        .args([
            "eval", "--policy", "greedy", "-M", "3", "--split", "all", "--data",
        ])
        .arg(&c.root)
        .output()?;
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(file) && err.contains(value), "{err}");
    assert!(!err.contains("panicked"), "{err}");
    Ok(())
}

#[test]
fn absurd_value_in_a_shape() -> TestResult {
    // A finite 1e308 gave `mean.mg: null`, exit 0.
    with_copy(|c| {
        c.edit_bytes(SHAPE, |b| {
            let at = DATA_START + 8 * 41;
            b[at..at + 8].copy_from_slice(&1e308f64.to_le_bytes());
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(e, DataError::OutOfRange { index: 41, value, what: "length", .. } if value == 1e308),
            "{e:?}"
        );
        names(&e, "SolutionInputDP05.npy");
        assert!(e.to_string().contains("1e308"), "{e}");
        // And the command line: exit 2 naming the file and the value.
        binary_refuses(c, "SolutionInputDP05.npy", "1e308")
    })
}

#[test]
fn absurd_value_in_the_fe_runs() -> TestResult {
    // A 1e300 in y_train.csv fitted a surrogate with a NaN error, exit 0.
    with_copy(|c| {
        c.edit_line("fea/y_train.csv", 2, |l| {
            let mut cells: Vec<&str> = l.split(',').collect();
            cells[3] = "1e300";
            cells.join(",")
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(e, DataError::OutOfRange { index, value, .. } if index == 354 + 3 && value == 1e300),
            "{e:?}"
        );
        names(&e, "y_train.csv");
        assert!(e.to_string().contains("1e300"), "{e}");
        binary_refuses(c, "y_train.csv", "1e300")?;
        // A force beyond 1e6 lbf in X_test.csv likewise.
        c.edit_line("fea/y_train.csv", 2, |l| l.replace("1e300", "0.0"))?;
        c.edit_line("fea/X_test.csv", 1, |l| {
            let mut cells: Vec<&str> = l.split(',').collect();
            cells[0] = "-2e6";
            cells.join(",")
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(e, DataError::OutOfRange { what: "force", .. }),
            "{e:?}"
        );
        names(&e, "X_test.csv");
        Ok(())
    })
}

#[test]
fn ragged_csv_row() -> TestResult {
    with_copy(|c| {
        c.edit_line("fea/X_train.csv", 3, |l| {
            l.rsplit_once(',')
                .map_or(String::new(), |(a, _)| a.to_string())
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(
                e,
                DataError::Ragged {
                    line: 3,
                    expected: 18,
                    got: 17,
                    ..
                }
            ),
            "{e:?}"
        );
        names(&e, "X_train.csv");
        assert!(e.to_string().contains("line 3"), "{e}");
        Ok(())
    })
}

#[test]
fn non_numeric_csv_cell() -> TestResult {
    with_copy(|c| {
        c.edit_line("fea/y_test.csv", 5, |l| {
            let mut cells: Vec<&str> = l.split(',').collect();
            cells[6] = "abc";
            cells.join(",")
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(
                e,
                DataError::Csv {
                    line: 5,
                    col: 7,
                    ..
                }
            ),
            "{e:?}"
        );
        names(&e, "y_test.csv");
        assert!(e.to_string().contains("line 5, column 7"), "{e}");
        Ok(())
    })
}

#[test]
fn nan_csv_cell() -> TestResult {
    with_copy(|c| {
        c.edit_line("fea/y_train.csv", 40, |l| {
            let mut cells: Vec<&str> = l.split(',').collect();
            cells[353] = "NaN";
            cells.join(",")
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(&e, DataError::Csv { line: 40, col: 354, msg, .. } if msg.contains("not finite")),
            "{e:?}"
        );
        names(&e, "y_train.csv");
        Ok(())
    })
}

#[test]
fn row_count_mismatch() -> TestResult {
    with_copy(|c| {
        let p = c.path("fea/y_train.csv");
        let text = std::fs::read_to_string(&p)?;
        let kept: Vec<&str> = text.lines().take(39).collect();
        std::fs::write(&p, kept.join("\n") + "\n")?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(
                e,
                DataError::RowMismatch {
                    expected: 40,
                    got: 39,
                    ..
                }
            ),
            "{e:?}"
        );
        names(&e, "y_train.csv");
        Ok(())
    })
}

#[test]
fn too_few_force_rows() -> TestResult {
    with_copy(|c| {
        for f in ["fea/X_train.csv", "fea/y_train.csv"] {
            let p = c.path(f);
            let text = std::fs::read_to_string(&p)?;
            let kept: Vec<&str> = text.lines().take(17).collect();
            std::fs::write(&p, kept.join("\n") + "\n")?;
        }
        let e = c.load().err().ok_or("accepted")?;
        assert!(matches!(e, DataError::RankDeficient { .. }), "{e:?}");
        names(&e, "X_train.csv");
        assert!(
            e.to_string().contains("17 force rows for 18 actuators"),
            "{e}"
        );
        Ok(())
    })
}

#[test]
fn missing_file() -> TestResult {
    with_copy(|c| {
        std::fs::remove_file(c.path("fea/X_test.csv"))?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(matches!(e, DataError::MissingFile { .. }), "{e:?}");
        names(&e, "X_test.csv");
        Ok(())
    })
}

#[test]
fn unknown_path_in_pairs() -> TestResult {
    with_copy(|c| {
        c.edit_line("pairs.csv", 4, |_| {
            "train,train/SolutionInputDP99.npy,train/SolutionInputDP00.npy".into()
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(&e, DataError::PairPath { line: 4, entry, .. } if entry.contains("DP99")),
            "{e:?}"
        );
        names(&e, "pairs.csv");
        assert!(e.to_string().contains("no such file"), "{e}");
        Ok(())
    })
}

#[test]
fn path_escaping_shapes_in_pairs() -> TestResult {
    with_copy(|c| {
        c.edit_line("pairs.csv", 2, |_| {
            "train,../fea/X_train.csv,train/SolutionInputDP00.npy".into()
        })?;
        let e = c.load().err().ok_or("accepted")?;
        // `..` is not followed inside shapes/; beside the pairs file (the data set's root)
        // there is no `../fea/X_train.csv` either.
        assert!(matches!(e, DataError::PairPath { line: 2, .. }), "{e:?}");
        assert!(e.to_string().contains("no such file under shapes/"), "{e}");
        Ok(())
    })
}

#[test]
fn unknown_split() -> TestResult {
    with_copy(|c| {
        c.edit_line("pairs.csv", 6, |l| l.replacen("train", "validation", 1))?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(&e, DataError::UnknownSplit { line: 6, split, .. } if split == "validation"),
            "{e:?}"
        );
        names(&e, "pairs.csv");
        Ok(())
    })
}

#[test]
fn test_pair_using_a_train_shape() -> TestResult {
    with_copy(|c| {
        c.edit_line("pairs.csv", 60, |_| {
            "test,test/SolutionInputDP41.npy,train/SolutionInputDP00.npy".into()
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(&e, DataError::SplitMismatch { line: 60, entry, .. } if entry.contains("DP00")),
            "{e:?}"
        );
        names(&e, "pairs.csv");
        c.edit_line("pairs.csv", 60, |_| {
            "train,test/SolutionInputDP41.npy,test/SolutionInputDP42.npy".into()
        })?;
        let e = c.load().err().ok_or("accepted")?;
        assert!(
            matches!(e, DataError::SplitMismatch { line: 60, .. }),
            "{e:?}"
        );
        Ok(())
    })
}

#[test]
fn binary_exits_2_on_a_corrupt_data_set() -> TestResult {
    with_copy(|c| {
        c.edit_line("fea/X_train.csv", 7, |l| l.replacen(',', ",oops,", 1))?;
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_sapo"))
            .args(["surrogate", "fit", "--data"])
            .arg(&c.root)
            .output()?;
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "stderr: {stderr}");
        assert!(
            stderr.contains("X_train.csv") && stderr.contains("line 7"),
            "stderr: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "stderr: {stderr}");
        // And a sound copy fits, printing the test error.
        c.edit_line("fea/X_train.csv", 7, |l| l.replacen(",oops,", ",", 1))?;
        let json = c.path("u.json");
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_sapo"))
            .args(["surrogate", "fit", "--data"])
            .arg(&c.root)
            .arg("--out")
            .arg(&json)
            .output()?;
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert_eq!(
            out.status.code(),
            Some(0),
            "stdout: {stdout} stderr: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(stdout.contains("U is 354 x 18"), "{stdout}");
        let s: sapo::Surrogate = serde_json::from_str(&std::fs::read_to_string(&json)?)?;
        assert_eq!((s.n, s.m, s.u.len()), (354, 18, 354 * 18));
        Ok(())
    })
}
