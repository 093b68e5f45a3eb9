//! Numeric CSV tables (the data set's `fea/*.csv`: no header, one row per FE run) and the
//! `pairs.csv` list of assemblies.
//!
//! **Note:** every cell must parse as a finite f64 and every row must have the expected number
//! of cells; an error names the file, the 1-based line and, for a cell, the 1-based column.

use super::DataError;
use std::path::Path;

/// A dense row-major table read from a CSV file.
#[derive(Clone, Debug, PartialEq)]
pub struct Table {
    /// Number of rows.
    pub rows: usize,
    /// Number of columns.
    pub cols: usize,
    /// `data[r * cols + c]`.
    pub data: Vec<f64>,
}

impl Table {
    /// Row `r`.
    pub fn row(&self, r: usize) -> &[f64] {
        &self.data[r * self.cols..(r + 1) * self.cols]
    }
}

/// Reads a header-less numeric CSV whose every row has exactly `cols` cells.
pub fn read_numeric(path: &Path, cols: usize) -> Result<Table, DataError> {
    let bytes = super::read_file(path)?;
    parse_numeric(path, &bytes, cols)
}

/// Reads a header-less numeric CSV whose rows all have as many cells as its first row (the
/// width of a data set's `fea/y_train.csv` is 2 x its node count).
pub fn read_numeric_any_width(path: &Path) -> Result<Table, DataError> {
    let bytes = super::read_file(path)?;
    parse_table(path, &bytes, None)
}

/// Parses the bytes of a header-less numeric CSV (see [`read_numeric`]); `path` is only used in
/// errors.
pub fn parse_numeric(path: &Path, bytes: &[u8], cols: usize) -> Result<Table, DataError> {
    parse_table(path, bytes, Some(cols))
}

/// [`parse_numeric`] with the width of the first row when `cols` is `None`.
fn parse_table(path: &Path, bytes: &[u8], cols: Option<usize>) -> Result<Table, DataError> {
    let mut cols = cols;
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let mut data = Vec::new();
    let mut rows = 0usize;
    let mut record = csv::StringRecord::new();
    loop {
        match rdr.read_record(&mut record) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(csv_error(path, &e)),
        }
        let line = record
            .position()
            .map_or(rows as u64 + 1, csv::Position::line);
        let width = *cols.get_or_insert(record.len());
        if record.len() != width {
            return Err(DataError::Ragged {
                path: path.to_path_buf(),
                line,
                expected: width,
                got: record.len(),
            });
        }
        for (c, cell) in record.iter().enumerate() {
            let bad = |msg: String| DataError::Csv {
                path: path.to_path_buf(),
                line,
                col: c + 1,
                msg,
            };
            if cell.is_empty() {
                return Err(bad("empty cell".into()));
            }
            let v: f64 = cell
                .parse()
                .map_err(|_| bad(format!("'{cell}' is not a number")))?;
            if !v.is_finite() {
                return Err(bad(format!("'{cell}' is not finite")));
            }
            data.push(v);
        }
        rows += 1;
    }
    if rows == 0 {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(Table {
        rows,
        cols: cols.unwrap_or(0),
        data,
    })
}

/// One raw line of `pairs.csv`, before the paths are resolved.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PairRow {
    /// 1-based line in the file.
    pub line: u64,
    /// The `split` cell.
    pub split: String,
    /// The `source` cell (relative to `shapes/`).
    pub source: String,
    /// The `target` cell (relative to `shapes/`).
    pub target: String,
}

/// The header `pairs.csv` must start with.
pub const PAIRS_HEADER: [&str; 3] = ["split", "source", "target"];

/// Reads a pairs file: the header `split,source,target`, then one pair per line.
pub fn read_pairs(path: &Path) -> Result<Vec<PairRow>, DataError> {
    let bytes = super::read_file(path)?;
    parse_pairs(path, &bytes)
}

/// Parses the bytes of a pairs file (see [`read_pairs`]).
pub fn parse_pairs(path: &Path, bytes: &[u8]) -> Result<Vec<PairRow>, DataError> {
    let mut rdr = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let mut out = Vec::new();
    let mut record = csv::StringRecord::new();
    let mut first = true;
    loop {
        match rdr.read_record(&mut record) {
            Ok(true) => {}
            Ok(false) => break,
            Err(e) => return Err(csv_error(path, &e)),
        }
        let line = record.position().map_or(1, csv::Position::line);
        if record.len() != PAIRS_HEADER.len() {
            return Err(DataError::Ragged {
                path: path.to_path_buf(),
                line,
                expected: PAIRS_HEADER.len(),
                got: record.len(),
            });
        }
        if first {
            first = false;
            for (c, (got, want)) in record.iter().zip(PAIRS_HEADER).enumerate() {
                if got != want {
                    return Err(DataError::Csv {
                        path: path.to_path_buf(),
                        line,
                        col: c + 1,
                        msg: format!(
                            "header cell '{got}', expected '{want}' (header split,source,target)"
                        ),
                    });
                }
            }
            continue;
        }
        out.push(PairRow {
            line,
            split: record[0].to_string(),
            source: record[1].to_string(),
            target: record[2].to_string(),
        });
    }
    if out.is_empty() {
        return Err(DataError::Empty {
            path: path.to_path_buf(),
        });
    }
    Ok(out)
}

fn csv_error(path: &Path, e: &csv::Error) -> DataError {
    let line = e.position().map_or(0, csv::Position::line);
    DataError::Csv {
        path: path.to_path_buf(),
        line,
        col: 0,
        msg: e.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn p() -> PathBuf {
        PathBuf::from("t.csv")
    }

    #[test]
    fn parses_a_table() {
        let t = parse_numeric(&p(), b"1,2.5,-3e-2\n4, 5 ,6\n", 3);
        assert_eq!(
            t.ok(),
            Some(Table {
                rows: 2,
                cols: 3,
                data: vec![1.0, 2.5, -0.03, 4.0, 5.0, 6.0]
            })
        );
    }

    #[test]
    fn names_line_and_column() {
        let e = parse_numeric(&p(), b"1,2,3\n4,x,6\n", 3);
        assert!(
            matches!(
                e,
                Err(DataError::Csv {
                    line: 2,
                    col: 2,
                    ..
                })
            ),
            "{e:?}"
        );
        let e = parse_numeric(&p(), b"1,2,3\n4,5,6\n7,nan,9\n", 3);
        assert!(
            matches!(
                e,
                Err(DataError::Csv {
                    line: 3,
                    col: 2,
                    ..
                })
            ),
            "{e:?}"
        );
        let e = parse_numeric(&p(), b"1,2,3\n4,,6\n", 3);
        assert!(
            matches!(
                e,
                Err(DataError::Csv {
                    line: 2,
                    col: 2,
                    ..
                })
            ),
            "{e:?}"
        );
        let e = parse_numeric(&p(), b"1,2,3\n4,5\n", 3);
        assert!(
            matches!(
                e,
                Err(DataError::Ragged {
                    line: 2,
                    expected: 3,
                    got: 2,
                    ..
                })
            ),
            "{e:?}"
        );
        let e = parse_numeric(&p(), b"", 3);
        assert!(matches!(e, Err(DataError::Empty { .. })), "{e:?}");
        let msg = parse_numeric(&p(), b"1,2,3\n4,x,6\n", 3)
            .err()
            .map(|e| e.to_string());
        assert_eq!(
            msg.as_deref(),
            Some("t.csv: line 2, column 2: 'x' is not a number")
        );
    }

    #[test]
    fn parses_pairs() {
        let rows = parse_pairs(
            &p(),
            b"split,source,target\ntrain,train/a.npy,train/b.npy\n",
        );
        assert_eq!(
            rows.ok(),
            Some(vec![PairRow {
                line: 2,
                split: "train".into(),
                source: "train/a.npy".into(),
                target: "train/b.npy".into()
            }])
        );
        let e = parse_pairs(&p(), b"split,src,target\n");
        assert!(
            matches!(
                e,
                Err(DataError::Csv {
                    line: 1,
                    col: 2,
                    ..
                })
            ),
            "{e:?}"
        );
        let e = parse_pairs(&p(), b"split,source,target\ntrain,a\n");
        assert!(matches!(e, Err(DataError::Ragged { line: 2, .. })), "{e:?}");
    }
}
