//! Reading a 2-D matrix of embeddings (one sample per row) from a `.npy` or `.csv` file.
//!
//! `.npy`: format versions 1–3, dtype float32 or float64 in either byte order, C order.
//! `.csv`: one sample per row, comma-separated; a first line whose fields are all
//! non-numeric is taken as a header. Every error is one sentence naming the file and, where it
//! applies, the line (CSV, 1-based) or the row and column (0-based, as NumPy indexes).

use std::path::{Path, PathBuf};

use thiserror::Error;

/// A row-major matrix read from a file.
#[derive(Debug, Clone, PartialEq)]
pub struct Matrix {
    /// Number of rows (samples).
    pub rows: usize,
    /// Number of columns (embedding width).
    pub cols: usize,
    /// Row-major values.
    pub data: Vec<f64>,
}

/// Why a matrix file could not be used.
#[derive(Debug, Error)]
pub enum MatrixFileError {
    #[error("cannot read '{path}': {cause}")]
    Io {
        path: PathBuf,
        cause: std::io::Error,
    },
    #[error("'{path}' is empty")]
    Empty { path: PathBuf },
    #[error("'{path}' has extension '{ext}'; expected .npy or .csv")]
    UnknownFormat { path: PathBuf, ext: String },
    #[error("'{path}' is not a valid .npy file: {reason}")]
    BadNpy { path: PathBuf, reason: String },
    #[error(
        "'{path}' holds a {ndim}-D array of shape {shape}; expected a 2-D array (samples × dim)"
    )]
    NotTwoDimensional {
        path: PathBuf,
        ndim: usize,
        shape: String,
    },
    #[error("'{path}' line {line} has {found} values but line {first_line} has {expected}")]
    Ragged {
        path: PathBuf,
        line: usize,
        found: usize,
        first_line: usize,
        expected: usize,
    },
    #[error("'{path}' line {line}, column {col}: '{field}' is not a number")]
    NotANumber {
        path: PathBuf,
        line: usize,
        col: usize,
        field: String,
    },
    #[error("'{path}' holds a non-finite value ({value}) at {place}")]
    NonFinite {
        path: PathBuf,
        value: f64,
        place: String,
    },
    #[error("'{path}' has {rows} sample(s); at least {min} are needed")]
    TooFewSamples {
        path: PathBuf,
        rows: usize,
        min: usize,
    },
    #[error("'{path}' has rows of width 0")]
    NoColumns { path: PathBuf },
    #[error("'{path}' is too large: {reason}")]
    TooLarge { path: PathBuf, reason: String },
    #[error("'{path}' holds {value:e} at {place}; the diagnostics take values up to {MAX_MAGNITUDE:e} in magnitude (rescale the embeddings)")]
    OutOfRange {
        path: PathBuf,
        value: f64,
        place: String,
    },
}

/// The most values a matrix file may hold (2 GiB of f64).
pub const MAX_CELLS: usize = 1 << 28;
/// The most columns: the diagnostics form a D × D covariance (2 GiB at this width).
pub const MAX_COLS: usize = 16_384;
/// The largest magnitude accepted: beyond it SIGReg's projections and the SVD overflow f64.
pub const MAX_MAGNITUDE: f64 = 1e100;

/// `text` fit to quote in a message: at most 40 characters, control characters escaped.
pub fn quoted(text: &str) -> String {
    let mut short: String = text.chars().take(40).collect();
    if text.chars().nth(40).is_some() {
        short.push('…');
    }
    crate::output::printable(&short)
}

/// Reads `path` (by extension) and checks it has at least `min_rows` rows and only finite values.
pub fn read_matrix(path: &Path, min_rows: usize) -> Result<Matrix, MatrixFileError> {
    let bytes = std::fs::read(path).map_err(|cause| MatrixFileError::Io {
        path: path.to_path_buf(),
        cause,
    })?;
    parse_matrix(path, &bytes, min_rows)
}

/// [`read_matrix`] on bytes already read; `path` gives the format (by extension) and the
/// name in messages.
pub fn parse_matrix(path: &Path, bytes: &[u8], min_rows: usize) -> Result<Matrix, MatrixFileError> {
    let p = || path.to_path_buf();
    if bytes.is_empty() {
        return Err(MatrixFileError::Empty { path: p() });
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let (m, csv) = match ext.as_str() {
        "npy" => (parse_npy(bytes).map_err(|e| e.at(path))?, None),
        "csv" => {
            let (m, lines) = parse_csv(bytes).map_err(|e| e.at(path))?;
            (m, Some(lines))
        }
        _ => return Err(MatrixFileError::UnknownFormat { path: p(), ext }),
    };
    if m.cols == 0 {
        return Err(MatrixFileError::NoColumns { path: p() });
    }
    if m.cols > MAX_COLS {
        return Err(MatrixFileError::TooLarge {
            path: p(),
            reason: format!(
                "{} columns; the diagnostics' D × D covariance takes at most {MAX_COLS}",
                m.cols
            ),
        });
    }
    let place_of = |i: usize| {
        let (row, col) = (i / m.cols, i % m.cols);
        match &csv {
            Some(lines) => format!("line {}, column {}", lines[row], col + 1),
            None => format!("row {row}, column {col}"),
        }
    };
    if let Some(i) = m
        .data
        .iter()
        .position(|x| x.is_finite() && x.abs() > MAX_MAGNITUDE)
    {
        return Err(MatrixFileError::OutOfRange {
            path: p(),
            value: m.data[i],
            place: place_of(i),
        });
    }
    if let Some(i) = m.data.iter().position(|x| !x.is_finite()) {
        return Err(MatrixFileError::NonFinite {
            path: p(),
            value: m.data[i],
            place: place_of(i),
        });
    }
    if m.rows < min_rows {
        return Err(MatrixFileError::TooFewSamples {
            path: p(),
            rows: m.rows,
            min: min_rows,
        });
    }
    Ok(m)
}

/// A parse error before the path is attached.
enum ParseError {
    Empty,
    BadNpy(String),
    NotTwoDimensional(Vec<usize>),
    Ragged {
        line: usize,
        found: usize,
        first_line: usize,
        expected: usize,
    },
    NotANumber {
        line: usize,
        col: usize,
        field: String,
    },
}

impl ParseError {
    fn at(self, path: &Path) -> MatrixFileError {
        let path = path.to_path_buf();
        match self {
            ParseError::Empty => MatrixFileError::Empty { path },
            ParseError::BadNpy(reason) => MatrixFileError::BadNpy { path, reason },
            ParseError::NotTwoDimensional(shape) => {
                let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
                let shape_text = if shape.len() == 1 {
                    format!("({},)", dims[0])
                } else {
                    format!("({})", dims.join(", "))
                };
                MatrixFileError::NotTwoDimensional {
                    path,
                    ndim: shape.len(),
                    shape: shape_text,
                }
            }
            ParseError::Ragged {
                line,
                found,
                first_line,
                expected,
            } => MatrixFileError::Ragged {
                path,
                line,
                found,
                first_line,
                expected,
            },
            ParseError::NotANumber { line, col, field } => MatrixFileError::NotANumber {
                path,
                line,
                col,
                field,
            },
        }
    }
}

fn parse_npy(bytes: &[u8]) -> Result<Matrix, ParseError> {
    let bad = |s: &str| ParseError::BadNpy(s.to_string());
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("it does not start with the NumPy magic string"));
    }
    let major = bytes[6];
    let (header_len, start) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(bad("the header is truncated"));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => {
            return Err(ParseError::BadNpy(format!(
                "format version {v} is not supported"
            )))
        }
    };
    let header = bytes
        .get(start..start + header_len)
        .ok_or_else(|| bad("the header is truncated"))?;
    let header = std::str::from_utf8(header).map_err(|_| bad("the header is not text"))?;
    if header.chars().any(|c| c.is_control() && c != '\n') {
        return Err(bad("the header holds control characters"));
    }
    let descr = dict_value(header, "descr").ok_or_else(|| bad("the header has no 'descr'"))?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    let fortran = dict_value(header, "fortran_order")
        .ok_or_else(|| bad("the header has no 'fortran_order'"))?;
    let shape_text = dict_value(header, "shape").ok_or_else(|| bad("the header has no 'shape'"))?;
    let shape: Vec<usize> = shape_text
        .trim_matches(|c| c == '(' || c == ')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| {
            ParseError::BadNpy(format!("the shape {shape_text} is not a tuple of sizes"))
        })?;
    if fortran.trim() != "False" {
        return Err(bad(
            "it is stored in Fortran order; save it with np.ascontiguousarray first",
        ));
    }
    let (little, size) = match descr {
        "<f4" | "|f4" | "=f4" => (true, 4),
        "<f8" | "|f8" | "=f8" => (true, 8),
        ">f4" => (false, 4),
        ">f8" => (false, 8),
        other => {
            return Err(ParseError::BadNpy(format!(
                "dtype '{other}' is not supported; expected float32 or float64"
            )))
        }
    };
    if shape.len() != 2 {
        return Err(ParseError::NotTwoDimensional(shape));
    }
    let (rows, cols) = (shape[0], shape[1]);
    let payload = &bytes[start + header_len..];
    let cells = rows
        .checked_mul(cols)
        .filter(|&n| n <= MAX_CELLS)
        .ok_or_else(|| {
            ParseError::BadNpy(format!(
                "the shape ({rows}, {cols}) is larger than the {MAX_CELLS} values isorl reads"
            ))
        })?;
    let expected = cells * size;
    if payload.len() < expected {
        return Err(ParseError::BadNpy(format!(
            "the data is truncated: shape ({rows}, {cols}) needs {expected} bytes but {} are present",
            payload.len()
        )));
    }
    if rows == 0 {
        return Err(ParseError::Empty);
    }
    let data = payload[..expected]
        .chunks_exact(size)
        .map(|c| match (size, little) {
            (4, true) => f32::from_le_bytes(c.try_into().unwrap()) as f64,
            (4, false) => f32::from_be_bytes(c.try_into().unwrap()) as f64,
            (_, true) => f64::from_le_bytes(c.try_into().unwrap()),
            (_, false) => f64::from_be_bytes(c.try_into().unwrap()),
        })
        .collect();
    Ok(Matrix { rows, cols, data })
}

/// The raw text of `key`'s value in a NumPy header dict (`{'descr': '<f4', ...}`).
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header
        .find(&format!("'{key}'"))
        .or_else(|| header.find(&format!("\"{key}\"")))?;
    let rest = &header[at + key.len() + 2..];
    let rest = rest.trim_start().strip_prefix(':')?.trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else {
        rest.find([',', '}']).unwrap_or(rest.len())
    };
    Some(rest[..end].trim())
}

fn split_fields(line: &str) -> Vec<&str> {
    line.split(',')
        .map(|f| f.trim().trim_matches('"'))
        .collect()
}

/// Parses CSV; also returns the 1-based line number of each data row.
fn parse_csv(bytes: &[u8]) -> Result<(Matrix, Vec<usize>), ParseError> {
    let text = String::from_utf8_lossy(bytes);
    // A UTF-8 byte-order mark (spreadsheets write one) is not part of the first field.
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty())
        .peekable();
    // A header: a first line where no field is a number.
    if let Some(&(_, first)) = lines.peek() {
        if split_fields(first)
            .iter()
            .all(|f| f.parse::<f64>().is_err())
        {
            lines.next();
        }
    }
    let mut data = Vec::new();
    let mut line_of_row = Vec::new();
    let mut width: Option<(usize, usize)> = None;
    for (line, text) in lines {
        let fields = split_fields(text);
        match width {
            None => width = Some((fields.len(), line)),
            Some((w, first_line)) if w != fields.len() => {
                return Err(ParseError::Ragged {
                    line,
                    found: fields.len(),
                    first_line,
                    expected: w,
                })
            }
            _ => {}
        }
        for (col, f) in fields.iter().enumerate() {
            let v = f.parse::<f64>().map_err(|_| ParseError::NotANumber {
                line,
                col: col + 1,
                field: quoted(f),
            })?;
            data.push(v);
        }
        line_of_row.push(line);
    }
    let (cols, _) = width.ok_or(ParseError::Empty)?;
    Ok((
        Matrix {
            rows: line_of_row.len(),
            cols,
            data,
        },
        line_of_row,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn write(dir: &tempfile::TempDir, name: &str, bytes: &[u8]) -> PathBuf {
        let path = dir.path().join(name);
        std::fs::File::create(&path)
            .unwrap()
            .write_all(bytes)
            .unwrap();
        path
    }

    fn npy(descr: &str, shape: &str, payload: &[u8]) -> Vec<u8> {
        let mut header =
            format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut out = b"\x93NUMPY\x01\x00".to_vec();
        out.extend((header.len() as u16).to_le_bytes());
        out.extend(header.as_bytes());
        out.extend(payload);
        out
    }

    fn f32s(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn reads_npy_in_both_float_widths() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(
            &dir,
            "a.npy",
            &npy("<f4", "(2, 3)", &f32s(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.5])),
        );
        let m = read_matrix(&p, 2).unwrap();
        assert_eq!((m.rows, m.cols), (2, 3));
        assert_eq!(m.data[5], 6.5);
        let payload: Vec<u8> = [1.5f64, -2.0]
            .iter()
            .flat_map(|x| x.to_le_bytes())
            .collect();
        let p = write(&dir, "b.npy", &npy("<f8", "(2, 1)", &payload));
        assert_eq!(read_matrix(&p, 2).unwrap().data, vec![1.5, -2.0]);
    }

    #[test]
    fn npy_errors_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        let cases: Vec<(&str, Vec<u8>, &str)> = vec![
            (
                "one.npy",
                npy("<f4", "(3,)", &f32s(&[1.0, 2.0, 3.0])),
                "1-D array of shape (3,)",
            ),
            (
                "three.npy",
                npy("<f4", "(1, 1, 2)", &f32s(&[1.0, 2.0])),
                "3-D array of shape (1, 1, 2)",
            ),
            (
                "int.npy",
                npy("<i8", "(1, 1)", &[0; 8]),
                "dtype '<i8' is not supported",
            ),
            (
                "short.npy",
                npy("<f4", "(2, 2)", &f32s(&[1.0])),
                "truncated",
            ),
            (
                "nan.npy",
                npy("<f4", "(2, 2)", &f32s(&[1.0, 0.0, f32::NAN, 1.0])),
                "non-finite value (NaN) at row 1, column 0",
            ),
            (
                "inf.npy",
                npy("<f4", "(2, 1)", &f32s(&[1.0, f32::INFINITY])),
                "non-finite value (inf) at row 1, column 0",
            ),
            (
                "magic.npy",
                b"PK\x03\x04 not numpy at all".to_vec(),
                "NumPy magic",
            ),
            (
                "few.npy",
                npy("<f4", "(1, 2)", &f32s(&[1.0, 2.0])),
                "1 sample(s); at least 2",
            ),
        ];
        for (name, bytes, expected) in cases {
            let p = write(&dir, name, &bytes);
            let msg = read_matrix(&p, 2).unwrap_err().to_string();
            assert!(
                msg.contains(expected) && msg.contains(name),
                "{name}: {msg}"
            );
        }
    }

    #[test]
    fn reads_csv_with_and_without_header() {
        let dir = tempfile::tempdir().unwrap();
        let p = write(&dir, "h.csv", b"x,y\n1,2\n3, 4.5\n");
        let m = read_matrix(&p, 2).unwrap();
        assert_eq!(
            (m.rows, m.cols, m.data.clone()),
            (2, 2, vec![1.0, 2.0, 3.0, 4.5])
        );
        let p = write(&dir, "n.csv", b"1,2\n3,4\n\n");
        assert_eq!(read_matrix(&p, 2).unwrap().rows, 2);
    }

    #[test]
    fn csv_errors_name_the_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let cases: Vec<(&str, &[u8], &str)> = vec![
            (
                "ragged.csv",
                b"1,2,3\n4,5\n",
                "line 2 has 2 values but line 1 has 3",
            ),
            (
                "word.csv",
                b"a,b\n1,2\n3,oops\n",
                "line 3, column 2: 'oops' is not a number",
            ),
            (
                "nan.csv",
                b"1,2\n3,nan\n",
                "non-finite value (NaN) at line 2, column 2",
            ),
            (
                "inf.csv",
                b"1,inf\n3,4\n",
                "non-finite value (inf) at line 1, column 2",
            ),
            ("empty.csv", b"", "is empty"),
            ("blank.csv", b"\n\n", "is empty"),
            ("single.csv", b"1,2\n", "1 sample(s)"),
        ];
        for (name, bytes, expected) in cases {
            let p = write(&dir, name, bytes);
            let msg = read_matrix(&p, 2).unwrap_err().to_string();
            assert!(
                msg.contains(expected) && msg.contains(name),
                "{name}: {msg}"
            );
        }
        let msg = read_matrix(&dir.path().join("missing.csv"), 2)
            .unwrap_err()
            .to_string();
        assert!(
            msg.starts_with("cannot read") && msg.contains("missing.csv"),
            "{msg}"
        );
        let p = write(&dir, "x.txt", b"1,2");
        assert!(read_matrix(&p, 2)
            .unwrap_err()
            .to_string()
            .contains("expected .npy or .csv"));
    }
}
