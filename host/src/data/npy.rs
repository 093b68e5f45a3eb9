//! A strict reader for numpy `.npy` files holding one little-endian float64 matrix in C order
//! (the format of the data set's shape files), written by hand so the host needs no numpy
//! crate.
//!
//! Format (numpy's `format.py`): the magic `\x93NUMPY`, a major and a minor version byte,
//! a little-endian header length (`u16` for version 1.0, `u32` for 2.0 and 3.0), then a
//! Python-literal dict such as `{'descr': '<f8', 'fortran_order': False, 'shape': (177, 2), }`
//! padded with spaces and a newline, then the raw data.
//!
//! **Note:** the reader accepts exactly one layout: `descr == '<f8'`, `fortran_order == False`
//! and the caller's expected shape; the data must have exactly `rows x cols x 8` bytes and every
//! value must be finite. Anything else is a [`DataError`] naming the file, never a panic.

use super::DataError;
use std::path::Path;

/// The six magic bytes every `.npy` file starts with.
const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// Reads `path` as a `(rows, cols)` float64 matrix and returns it row-major
/// (`out[r * cols + c]`), which for a `(nodes, 2)` shape file is exactly the interleaved
/// `(y_0, z_0, y_1, z_1, ...)` layout.
pub fn read_f64_matrix(path: &Path, rows: usize, cols: usize) -> Result<Vec<f64>, DataError> {
    let bytes = super::read_file(path)?;
    parse_f64_matrix(path, &bytes, rows, cols)
}

/// Parses the bytes of a `.npy` file (see [`read_f64_matrix`]); `path` is only used in errors.
pub fn parse_f64_matrix(
    path: &Path,
    bytes: &[u8],
    rows: usize,
    cols: usize,
) -> Result<Vec<f64>, DataError> {
    let p = || path.to_path_buf();
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(DataError::BadMagic { path: p() });
    }
    let (major, minor) = match (bytes.get(6), bytes.get(7)) {
        (Some(&a), Some(&b)) => (a, b),
        _ => {
            return Err(DataError::BadHeader {
                path: p(),
                msg: "file ends inside the preamble".into(),
            })
        }
    };
    // Version 1.0 stores the header length as u16, 2.0 and 3.0 (utf-8 header) as u32.
    let (len_bytes, header_start) = match (major, minor) {
        (1, 0) => (2usize, 10usize),
        (2, 0) | (3, 0) => (4, 12),
        _ => {
            return Err(DataError::BadVersion {
                path: p(),
                major,
                minor,
            })
        }
    };
    if bytes.len() < header_start {
        return Err(DataError::BadHeader {
            path: p(),
            msg: "file ends inside the header length".into(),
        });
    }
    let header_len = bytes[8..8 + len_bytes]
        .iter()
        .rev()
        .fold(0usize, |acc, &b| (acc << 8) | usize::from(b));
    let data_start = header_start
        .checked_add(header_len)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| DataError::BadHeader {
            path: p(),
            msg: format!("header length {header_len} runs past the end of the file"),
        })?;
    let header = std::str::from_utf8(&bytes[header_start..data_start]).map_err(|_| {
        DataError::BadHeader {
            path: p(),
            msg: "header is not text".into(),
        }
    })?;
    let dict = parse_header(header).map_err(|msg| DataError::BadHeader { path: p(), msg })?;

    let descr = dict.descr.ok_or_else(|| missing_key(path, "descr"))?;
    if descr != "<f8" {
        return Err(DataError::BadDtype { path: p(), descr });
    }
    match dict.fortran_order {
        Some(false) => {}
        Some(true) => return Err(DataError::FortranOrder { path: p() }),
        None => return Err(missing_key(path, "fortran_order")),
    }
    let shape = dict.shape.ok_or_else(|| missing_key(path, "shape"))?;
    if shape != [rows, cols] {
        return Err(DataError::BadShape {
            path: p(),
            expected: vec![rows, cols],
            got: shape,
        });
    }

    let data = &bytes[data_start..];
    let expected_bytes = rows * cols * 8;
    if data.len() < expected_bytes {
        return Err(DataError::Truncated {
            path: p(),
            expected_bytes,
            got_bytes: data.len(),
        });
    }
    if data.len() > expected_bytes {
        return Err(DataError::TrailingData {
            path: p(),
            expected_bytes,
            got_bytes: data.len(),
        });
    }
    let mut out = Vec::with_capacity(rows * cols);
    for (index, chunk) in data.chunks_exact(8).enumerate() {
        let mut b = [0u8; 8];
        b.copy_from_slice(chunk);
        let v = f64::from_le_bytes(b);
        if !v.is_finite() {
            return Err(DataError::NonFinite {
                path: p(),
                index,
                value: v,
            });
        }
        out.push(v);
    }
    Ok(out)
}

/// The bytes of a version 1.0 `.npy` file holding `data` (`rows x cols` values, checked by the
/// caller) as a little-endian float64 matrix in C order, the one layout [`read_f64_matrix`]
/// reads.
fn to_npy_bytes(rows: usize, cols: usize, data: &[f64]) -> Vec<u8> {
    let mut header =
        format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({rows}, {cols}), }}");
    // numpy pads the preamble (10 bytes) plus header, newline included, to a multiple of 64.
    let unpadded = MAGIC.len() + 4 + header.len() + 1;
    header.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len() * 8);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Writes `data` (row-major, `data[r * cols + c]`) as a `(rows, cols)` float64 `.npy` file
/// that numpy and [`read_f64_matrix`] read; a length other than `rows x cols` is refused.
pub fn write_f64_matrix(
    path: &Path,
    rows: usize,
    cols: usize,
    data: &[f64],
) -> Result<(), DataError> {
    if data.len() != rows * cols {
        return Err(DataError::BadShape {
            path: path.to_path_buf(),
            expected: vec![rows, cols],
            got: vec![data.len()],
        });
    }
    std::fs::write(path, to_npy_bytes(rows, cols, data)).map_err(|e| super::io_error(path, e))
}

fn missing_key(path: &Path, key: &str) -> DataError {
    DataError::BadHeader {
        path: path.to_path_buf(),
        msg: format!("header has no '{key}' key"),
    }
}

/// The three keys of a `.npy` header that matter; `None` = key absent.
#[derive(Debug, Default, PartialEq)]
struct Header {
    descr: Option<String>,
    fortran_order: Option<bool>,
    shape: Option<Vec<usize>>,
}

/// A value of the header dict (the subset of Python literals numpy writes).
#[derive(Debug, PartialEq)]
enum Value {
    Str(String),
    Bool(bool),
    Tuple(Vec<usize>),
}

/// Parses the header dict. Unknown keys are rejected (numpy writes exactly these three), as are
/// duplicates.
fn parse_header(text: &str) -> Result<Header, String> {
    let mut lx = Lexer {
        s: text.as_bytes(),
        i: 0,
    };
    lx.expect(b'{')?;
    let mut h = Header::default();
    loop {
        lx.skip_ws();
        if lx.eat(b'}') {
            break;
        }
        let key = lx.string()?;
        lx.expect(b':')?;
        let value = lx.value()?;
        let dup = match (key.as_str(), value) {
            ("descr", Value::Str(s)) => h.descr.replace(s).is_some(),
            ("fortran_order", Value::Bool(b)) => h.fortran_order.replace(b).is_some(),
            ("shape", Value::Tuple(t)) => h.shape.replace(t).is_some(),
            ("descr" | "fortran_order" | "shape", v) => {
                return Err(format!("key '{key}' has a value of the wrong kind: {v:?}"))
            }
            _ => return Err(format!("unexpected key '{key}'")),
        };
        if dup {
            return Err(format!("key '{key}' appears twice"));
        }
        lx.skip_ws();
        if lx.eat(b',') {
            continue;
        }
        lx.expect(b'}')?;
        break;
    }
    lx.skip_ws();
    if lx.i != lx.s.len() {
        return Err(format!("unexpected text after the dict at byte {}", lx.i));
    }
    Ok(h)
}

/// A byte cursor over the header text.
struct Lexer<'a> {
    s: &'a [u8],
    i: usize,
}

impl Lexer<'_> {
    fn skip_ws(&mut self) {
        while self.s.get(self.i).is_some_and(|c| c.is_ascii_whitespace()) {
            self.i += 1;
        }
    }

    fn eat(&mut self, c: u8) -> bool {
        if self.s.get(self.i) == Some(&c) {
            self.i += 1;
            true
        } else {
            false
        }
    }

    fn expect(&mut self, c: u8) -> Result<(), String> {
        self.skip_ws();
        if self.eat(c) {
            Ok(())
        } else {
            Err(format!("expected '{}' at byte {}", char::from(c), self.i))
        }
    }

    /// A quoted string literal ('...' or "...", no escapes: numpy never writes any).
    fn string(&mut self) -> Result<String, String> {
        self.skip_ws();
        let q = match self.s.get(self.i) {
            Some(&q @ (b'\'' | b'"')) => q,
            _ => return Err(format!("expected a quoted string at byte {}", self.i)),
        };
        let start = self.i + 1;
        let len = self.s[start..]
            .iter()
            .position(|&c| c == q)
            .ok_or_else(|| "unterminated string".to_string())?;
        self.i = start + len + 1;
        Ok(String::from_utf8_lossy(&self.s[start..start + len]).into_owned())
    }

    fn value(&mut self) -> Result<Value, String> {
        self.skip_ws();
        match self.s.get(self.i) {
            Some(b'\'' | b'"') => self.string().map(Value::Str),
            Some(b'(') => self.tuple().map(Value::Tuple),
            Some(_) => {
                let rest = &self.s[self.i..];
                for (word, v) in [(&b"True"[..], true), (&b"False"[..], false)] {
                    if rest.starts_with(word) {
                        self.i += word.len();
                        return Ok(Value::Bool(v));
                    }
                }
                Err(format!("unexpected value at byte {}", self.i))
            }
            None => Err("header ends before a value".into()),
        }
    }

    /// `(a, b, ...)` of non-negative integers; `(n,)` and `()` are tuples too.
    fn tuple(&mut self) -> Result<Vec<usize>, String> {
        self.expect(b'(')?;
        let mut out = Vec::new();
        loop {
            self.skip_ws();
            if self.eat(b')') {
                return Ok(out);
            }
            let start = self.i;
            while self.s.get(self.i).is_some_and(u8::is_ascii_digit) {
                self.i += 1;
            }
            let digits = std::str::from_utf8(&self.s[start..self.i]).map_err(|e| e.to_string())?;
            let v: usize = digits
                .parse()
                .map_err(|_| format!("expected a dimension at byte {start}"))?;
            out.push(v);
            self.skip_ws();
            if !self.eat(b',') {
                self.expect(b')')?;
                return Ok(out);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    #[test]
    fn written_files_read_back_exactly() {
        let values = [1.5, -2.25, 108.0, 1e-300, 0.0, -0.0];
        let b = to_npy_bytes(3, 2, &values);
        // numpy's alignment: the data starts at a multiple of 64.
        assert_eq!((b.len() - values.len() * 8) % 64, 0);
        let back = parse_f64_matrix(&PathBuf::from("x.npy"), &b, 3, 2).unwrap();
        assert_eq!(
            back.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            values.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
        let e = write_f64_matrix(&PathBuf::from("/nonexistent/x.npy"), 2, 2, &values);
        assert!(matches!(e, Err(DataError::BadShape { .. })), "{e:?}");
    }

    /// A minimal valid v1.0 file for `values` with the given header dict.
    fn file(dict: &str, values: &[f64]) -> Vec<u8> {
        let mut header = dict.to_string();
        // Pad to a multiple of 64 like numpy does (not required by the reader).
        let pad = (64 - (10 + header.len() + 1) % 64) % 64;
        header.push_str(&" ".repeat(pad));
        header.push('\n');
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&[1, 0]);
        b.extend_from_slice(&u16::try_from(header.len()).unwrap_or(0).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        for v in values {
            b.extend_from_slice(&v.to_le_bytes());
        }
        b
    }

    const DICT: &str = "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2), }";

    #[test]
    fn reads_a_valid_file_row_major() {
        let b = file(DICT, &[1.0, 2.0, 3.0, 4.0]);
        let v = parse_f64_matrix(&PathBuf::from("x.npy"), &b, 2, 2);
        assert_eq!(v.ok(), Some(vec![1.0, 2.0, 3.0, 4.0]));
    }

    #[test]
    fn reads_version_2() {
        let mut b = file(DICT, &[1.0, 2.0, 3.0, 4.0]);
        // Rewrite as v2.0: u32 header length.
        let hl = u16::from_le_bytes([b[8], b[9]]);
        let mut v2 = MAGIC.to_vec();
        v2.extend_from_slice(&[2, 0]);
        v2.extend_from_slice(&u32::from(hl).to_le_bytes());
        v2.extend_from_slice(&b.split_off(10));
        let v = parse_f64_matrix(&PathBuf::from("x.npy"), &v2, 2, 2);
        assert_eq!(v.ok(), Some(vec![1.0, 2.0, 3.0, 4.0]));
    }

    #[test]
    fn rejects_bad_headers() {
        let p = PathBuf::from("x.npy");
        let cases = [
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2, 2), 'extra': 1}",
            "{'descr': '<f8', 'fortran_order': False}",
            "{'descr': '<f8', 'descr': '<f8', 'fortran_order': False, 'shape': (2, 2)}",
            "{'descr': '<f8', 'fortran_order': Maybe, 'shape': (2, 2)}",
            "{'descr': '<f8', 'fortran_order': False, 'shape': (2, x)}",
            "'descr'",
        ];
        for dict in cases {
            let b = file(dict, &[0.0; 4]);
            let e = parse_f64_matrix(&p, &b, 2, 2);
            assert!(
                matches!(e, Err(DataError::BadHeader { .. })),
                "{dict}: {e:?}"
            );
        }
    }

    #[test]
    fn classifies_layout_errors() {
        let p = PathBuf::from("x.npy");
        let e = parse_f64_matrix(
            &p,
            &file(
                "{'descr': '>f8', 'fortran_order': False, 'shape': (2, 2)}",
                &[0.0; 4],
            ),
            2,
            2,
        );
        assert!(matches!(e, Err(DataError::BadDtype { ref descr, .. }) if descr == ">f8"));
        let e = parse_f64_matrix(
            &p,
            &file(
                "{'descr': '<f8', 'fortran_order': True, 'shape': (2, 2)}",
                &[0.0; 4],
            ),
            2,
            2,
        );
        assert!(matches!(e, Err(DataError::FortranOrder { .. })));
        let e = parse_f64_matrix(
            &p,
            &file(
                "{'descr': '<f8', 'fortran_order': False, 'shape': (4,)}",
                &[0.0; 4],
            ),
            2,
            2,
        );
        assert!(matches!(e, Err(DataError::BadShape { ref got, .. }) if got == &[4]));
        let e = parse_f64_matrix(&p, &file(DICT, &[0.0; 5]), 2, 2);
        assert!(matches!(
            e,
            Err(DataError::TrailingData { got_bytes: 40, .. })
        ));
        let e = parse_f64_matrix(&p, &file(DICT, &[0.0, f64::INFINITY, 0.0, 0.0]), 2, 2);
        assert!(matches!(e, Err(DataError::NonFinite { index: 1, .. })));
        let mut b = file(DICT, &[0.0; 4]);
        b[6] = 4;
        let e = parse_f64_matrix(&p, &b, 2, 2);
        assert!(matches!(
            e,
            Err(DataError::BadVersion {
                major: 4,
                minor: 0,
                ..
            })
        ));
        let e = parse_f64_matrix(&p, b"\x93NUM", 2, 2);
        assert!(matches!(e, Err(DataError::BadMagic { .. })));
        let mut b = file(DICT, &[0.0; 4]);
        b[8] = 0xff;
        b[9] = 0xff;
        let e = parse_f64_matrix(&p, &b, 2, 2);
        assert!(matches!(e, Err(DataError::BadHeader { .. })));
    }
}
