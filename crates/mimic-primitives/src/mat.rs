//! A reader for MATLAB level-5 `.mat` files: numeric arrays, cell arrays and structs, with
//! zlib-compressed elements (what MATLAB writes by default since 7.0). Enough for datasets
//! shipped as `.mat`, such as LASA; no sparse, char-as-text or object arrays.

use std::io::Read;
use std::path::{Path, PathBuf};

/// Errors reading a `.mat` file.
#[derive(Debug, thiserror::Error)]
pub enum MatError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The bytes are not a MATLAB 5 file, or are damaged.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong (with the byte offset).
        message: String,
    },
}

/// A MATLAB value.
#[derive(Debug, Clone, PartialEq)]
pub enum MatValue {
    /// A numeric (or logical/char) array, as f64, column-major, with its dimensions.
    Numeric {
        /// Dimensions (at least 2).
        dims: Vec<usize>,
        /// Values in column-major order.
        data: Vec<f64>,
    },
    /// A cell array, column-major.
    Cell {
        /// Dimensions.
        dims: Vec<usize>,
        /// The cells.
        cells: Vec<MatValue>,
    },
    /// A struct array: for each element, its fields in declaration order.
    Struct {
        /// Dimensions.
        dims: Vec<usize>,
        /// Field names.
        fields: Vec<String>,
        /// `elements[i][j]` is field `j` of element `i` (column-major over elements).
        elements: Vec<Vec<MatValue>>,
    },
}

impl MatValue {
    /// The named field of struct element `i`.
    pub fn field(&self, i: usize, name: &str) -> Option<&MatValue> {
        match self {
            MatValue::Struct { fields, elements, .. } => {
                let j = fields.iter().position(|f| f == name)?;
                elements.get(i)?.get(j)
            }
            _ => None,
        }
    }

    /// Numeric data and dimensions.
    pub fn numeric(&self) -> Option<(&[usize], &[f64])> {
        match self {
            MatValue::Numeric { dims, data } => Some((dims, data)),
            _ => None,
        }
    }
}

/// Reads every top-level variable of a `.mat` file, in file order.
pub fn read_mat(path: &Path) -> Result<Vec<(String, MatValue)>, MatError> {
    let bytes = std::fs::read(path).map_err(|source| MatError::Io { path: path.to_path_buf(), source })?;
    parse_mat(&bytes).map_err(|message| MatError::Format { path: path.to_path_buf(), message })
}

/// Parses the bytes of a `.mat` file.
pub fn parse_mat(bytes: &[u8]) -> Result<Vec<(String, MatValue)>, String> {
    if bytes.len() < 128 {
        return Err("shorter than the 128-byte MATLAB 5 header".into());
    }
    if !bytes.starts_with(b"MATLAB 5.0 MAT-file") {
        return Err("not a MATLAB 5 MAT-file (header text missing; v7.3 files are HDF5 and unsupported)".into());
    }
    match &bytes[126..128] {
        b"IM" => {}
        b"MI" => return Err("big-endian MAT-files are not supported".into()),
        _ => return Err("bad endian indicator in the header".into()),
    }
    let mut out = Vec::new();
    let mut pos = 128;
    while pos + 8 <= bytes.len() {
        let (ty, data, next) = element(bytes, pos)?;
        let start = pos;
        pos = next;
        let body = match ty {
            MI_COMPRESSED => {
                let mut inflated = Vec::new();
                flate2::read::ZlibDecoder::new(data)
                    .take(MAX_INFLATED + 1)
                    .read_to_end(&mut inflated)
                    .map_err(|e| format!("offset {start}: corrupt compressed element: {e}"))?;
                if inflated.len() as u64 > MAX_INFLATED {
                    return Err(format!("offset {start}: a compressed element inflates past {} MiB", MAX_INFLATED >> 20));
                }
                let (ty, inner, _) = element(&inflated, 0)?;
                if ty != MI_MATRIX {
                    return Err(format!("offset {start}: compressed element holds type {ty}, not a matrix"));
                }
                matrix(inner, 0).map_err(|e| format!("offset {start}: {e}"))?
            }
            MI_MATRIX => matrix(data, 0).map_err(|e| format!("offset {start}: {e}"))?,
            other => return Err(format!("offset {start}: unexpected top-level element type {other}")),
        };
        out.push(body);
    }
    Ok(out)
}

/// The most a compressed element may inflate to (LASA's files hold well under 1 MiB).
const MAX_INFLATED: u64 = 256 << 20;
/// The deepest nesting of cells and structs read.
const MAX_DEPTH: usize = 32;

const MI_INT8: u32 = 1;
const MI_UINT8: u32 = 2;
const MI_INT16: u32 = 3;
const MI_UINT16: u32 = 4;
const MI_INT32: u32 = 5;
const MI_UINT32: u32 = 6;
const MI_SINGLE: u32 = 7;
const MI_DOUBLE: u32 = 9;
const MI_INT64: u32 = 12;
const MI_UINT64: u32 = 13;
const MI_MATRIX: u32 = 14;
const MI_COMPRESSED: u32 = 15;

fn u32_at(b: &[u8], at: usize) -> Result<u32, String> {
    b.get(at..at + 4)
        .map(|s| u32::from_le_bytes([s[0], s[1], s[2], s[3]]))
        .ok_or_else(|| format!("offset {at}: truncated"))
}

/// One data element at `pos`: (type, payload, offset of the next element).
fn element(b: &[u8], pos: usize) -> Result<(u32, &[u8], usize), String> {
    let first = u32_at(b, pos)?;
    if first >> 16 != 0 {
        // Small data element: type and size share the first 4 bytes, data in the next 4.
        let (ty, n) = (first & 0xffff, (first >> 16) as usize);
        if n > 4 {
            return Err(format!("offset {pos}: small element of {n} bytes"));
        }
        let data = b.get(pos + 4..pos + 4 + n).ok_or_else(|| format!("offset {pos}: truncated"))?;
        return Ok((ty, data, pos + 8));
    }
    let n = u32_at(b, pos + 4)? as usize;
    let start = pos + 8;
    let data = b.get(start..start + n).ok_or_else(|| format!("offset {pos}: element of {n} bytes runs past the end"))?;
    // Compressed elements are not padded; everything else is padded to 8 bytes.
    let next = if first == MI_COMPRESSED { start + n } else { start + n.div_ceil(8) * 8 };
    Ok((first, data, next))
}

fn numbers(ty: u32, d: &[u8]) -> Result<Vec<f64>, String> {
    macro_rules! conv {
        ($t:ty, $n:expr) => {
            d.chunks_exact($n).map(|c| <$t>::from_le_bytes(c.try_into().expect("chunk size")) as f64).collect()
        };
    }
    Ok(match ty {
        MI_INT8 => d.iter().map(|&x| f64::from(x as i8)).collect(),
        MI_UINT8 => d.iter().map(|&x| f64::from(x)).collect(),
        MI_INT16 => conv!(i16, 2),
        MI_UINT16 => conv!(u16, 2),
        MI_INT32 => conv!(i32, 4),
        MI_UINT32 => conv!(u32, 4),
        MI_SINGLE => conv!(f32, 4),
        MI_DOUBLE => conv!(f64, 8),
        MI_INT64 => conv!(i64, 8),
        MI_UINT64 => conv!(u64, 8),
        other => return Err(format!("unsupported numeric type {other}")),
    })
}

/// Parses a miMATRIX payload into (name, value); `depth` counts the cells and structs around it.
fn matrix(d: &[u8], depth: usize) -> Result<(String, MatValue), String> {
    if depth > MAX_DEPTH {
        return Err(format!("cells or structs nested deeper than {MAX_DEPTH}"));
    }
    if d.is_empty() {
        return Ok((String::new(), MatValue::Numeric { dims: vec![0, 0], data: Vec::new() }));
    }
    let (ty, flags, p) = element(d, 0)?;
    if ty != MI_UINT32 || flags.len() < 8 {
        return Err("matrix without array flags".into());
    }
    let class = flags[0];
    let (ty, dims_raw, p) = element(d, p)?;
    if ty != MI_INT32 {
        return Err("matrix without dimensions".into());
    }
    let dims: Vec<usize> = numbers(MI_INT32, dims_raw)?.into_iter().map(|x| x.max(0.0) as usize).collect();
    let count = dims.iter().try_fold(1usize, |n, &d| n.checked_mul(d)).ok_or_else(|| format!("dimensions {dims:?} hold more elements than can be addressed"))?;
    // Every cell or struct element takes at least one 8-byte tag of the payload: no more room
    // than that is set aside before the elements are read.
    let room = count.min(d.len() / 8);
    let (_, name_raw, mut p) = element(d, p)?;
    let name = String::from_utf8_lossy(name_raw).into_owned();
    let value = match class {
        1 => {
            let mut cells = Vec::with_capacity(room);
            for _ in 0..count {
                let (ty, inner, next) = element(d, p)?;
                if ty != MI_MATRIX {
                    return Err(format!("cell of element type {ty}"));
                }
                cells.push(matrix(inner, depth + 1)?.1);
                p = next;
            }
            MatValue::Cell { dims, cells }
        }
        2 => {
            let (_, len_raw, next) = element(d, p)?;
            let len = *numbers(MI_INT32, len_raw)?.first().ok_or("struct without field name length")? as usize;
            let (_, names_raw, next) = element(d, next)?;
            p = next;
            if len == 0 {
                return Err("struct with zero-length field names".into());
            }
            let fields: Vec<String> = names_raw
                .chunks(len)
                .map(|c| String::from_utf8_lossy(c).trim_end_matches('\0').to_string())
                .filter(|s| !s.is_empty())
                .collect();
            if fields.is_empty() && count > d.len() {
                return Err(format!("struct `{name}` of {count} elements without fields"));
            }
            let mut elements = Vec::with_capacity(room);
            for _ in 0..count {
                let mut values = Vec::with_capacity(fields.len());
                for _ in &fields {
                    let (ty, inner, next) = element(d, p)?;
                    if ty != MI_MATRIX {
                        return Err(format!("struct field of element type {ty}"));
                    }
                    values.push(matrix(inner, depth + 1)?.1);
                    p = next;
                }
                elements.push(values);
            }
            MatValue::Struct { dims, fields, elements }
        }
        4..=15 => {
            let (ty, real, next) = element(d, p)?;
            let data = numbers(ty, real)?;
            if data.len() != count {
                return Err(format!("array `{name}` holds {} values for dimensions {dims:?}", data.len()));
            }
            let complex = flags[1] & 0x08 != 0;
            if complex {
                let _ = next; // the imaginary part follows; it is dropped
            }
            MatValue::Numeric { dims, data }
        }
        other => return Err(format!("array `{name}` has unsupported class {other}")),
    };
    Ok((name, value))
}
