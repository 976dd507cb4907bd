//! Reading parquet files into plain columns: integers, floats, float vectors, string lists.
//!
//! Vectors may be stored as FixedSizeList or (variable) List / LargeList of f32 or f64, and
//! scalars of width 1 either bare or as one-element lists: files written by other tools differ.

use std::fs::File;
use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;

use crate::error::{DataError, Result};

/// The named columns of one parquet file, concatenated over its row groups.
#[derive(Debug)]
pub struct ColumnSet {
    path: std::path::PathBuf,
    names: Vec<String>,
    batches: Vec<RecordBatch>,
    rows: usize,
}

/// A panic of the parquet reader on a damaged file, as the error it should have been.
fn guarded<T>(path: &Path, read: impl FnOnce() -> Result<T>) -> Result<T> {
    mimic_core::panic_guard::catch(read).unwrap_or_else(|message| {
        Err(DataError::Parquet { path: path.to_path_buf(), message: format!("damaged file (the parquet reader failed: {message})") })
    })
}

/// Opens `path` and reads the listed top-level columns (all of them when `columns` is `None`).
/// A listed column the file lacks is an error naming it.
pub fn read_columns(path: &Path, columns: Option<&[&str]>) -> Result<ColumnSet> {
    guarded(path, || read_columns_unguarded(path, columns))
}

fn read_columns_unguarded(path: &Path, columns: Option<&[&str]>) -> Result<ColumnSet> {
    let file = File::open(path).map_err(|e| {
        if e.kind() == std::io::ErrorKind::NotFound {
            DataError::Missing {
                path: path.to_path_buf(),
                what: "the dataset's metadata points at this parquet file".into(),
            }
        } else {
            DataError::io(path, e)
        }
    })?;
    let pq = |e: parquet::errors::ParquetError| DataError::Parquet {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq)?;
    let schema = builder.schema().clone();
    let names: Vec<String> = match columns {
        Some(cols) => cols.iter().map(|c| c.to_string()).collect(),
        None => schema.fields().iter().map(|f| f.name().clone()).collect(),
    };
    let mut roots = Vec::with_capacity(names.len());
    for name in &names {
        let i = schema.index_of(name).map_err(|_| {
            DataError::inconsistent(path, format!("missing column `{name}`"))
        })?;
        roots.push(i);
    }
    // `ProjectionMask::columns` would split `observation.state` at the dot: select by root index.
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    let reader = builder.with_projection(mask).with_batch_size(8192).build().map_err(pq)?;
    let mut batches = Vec::new();
    let mut rows = 0;
    for b in reader {
        let b = b.map_err(|e| DataError::Parquet {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        rows += b.num_rows();
        batches.push(b);
    }
    Ok(ColumnSet {
        path: path.to_path_buf(),
        names,
        batches,
        rows,
    })
}

/// The number of rows `path` holds, from its parquet footer (nothing else is read).
pub fn row_count(path: &Path) -> Result<usize> {
    guarded(path, || {
        let file = File::open(path).map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                DataError::Missing { path: path.to_path_buf(), what: "the dataset's metadata points at this parquet file".into() }
            } else {
                DataError::io(path, e)
            }
        })?;
        let builder = ParquetRecordBatchReaderBuilder::try_new(file)
            .map_err(|e| DataError::Parquet { path: path.to_path_buf(), message: e.to_string() })?;
        let rows = builder.metadata().file_metadata().num_rows();
        usize::try_from(rows).map_err(|_| DataError::inconsistent(path, format!("the footer says {rows} rows")))
    })
}

impl ColumnSet {
    /// Rows read.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Whether the file has a column of this name (among those read).
    pub fn has(&self, name: &str) -> bool {
        self.names.iter().any(|n| n == name)
    }

    fn arrays(&self, name: &str) -> Result<Vec<ArrayRef>> {
        self.batches
            .iter()
            .map(|b| {
                b.column_by_name(name).cloned().ok_or_else(|| {
                    DataError::inconsistent(&self.path, format!("missing column `{name}`"))
                })
            })
            .collect()
    }

    fn bad_type(&self, name: &str, dt: &DataType, want: &str) -> DataError {
        DataError::inconsistent(&self.path, format!("column `{name}` has type {dt}, expected {want}"))
    }

    fn no_nulls(&self, name: &str, a: &dyn Array) -> Result<()> {
        if a.null_count() > 0 {
            return Err(DataError::inconsistent(&self.path, format!("column `{name}` has null values")));
        }
        Ok(())
    }

    /// An integer column (int64 or int32).
    pub fn ints(&self, name: &str) -> Result<Vec<i64>> {
        let mut out = Vec::with_capacity(self.rows);
        for a in self.arrays(name)? {
            self.no_nulls(name, &a)?;
            match a.data_type() {
                DataType::Int64 => out.extend(a.as_primitive::<Int64Type>().values().iter().copied()),
                DataType::Int32 => {
                    out.extend(a.as_primitive::<Int32Type>().values().iter().map(|&v| i64::from(v)))
                }
                dt => return Err(self.bad_type(name, dt, "int64")),
            }
        }
        Ok(out)
    }

    /// A float column (float32 or float64) as f64.
    pub fn floats64(&self, name: &str) -> Result<Vec<f64>> {
        let mut out = Vec::with_capacity(self.rows);
        for a in self.arrays(name)? {
            self.no_nulls(name, &a)?;
            match a.data_type() {
                DataType::Float64 => out.extend(a.as_primitive::<Float64Type>().values().iter().copied()),
                DataType::Float32 => {
                    out.extend(a.as_primitive::<Float32Type>().values().iter().map(|&v| f64::from(v)))
                }
                dt => return Err(self.bad_type(name, dt, "float64")),
            }
        }
        Ok(out)
    }

    /// A vector column of `width` numbers per row, flattened row-major as f32. Accepts
    /// FixedSizeList, List and LargeList of f32/f64/bool/int, and bare scalars when `width` is 1.
    pub fn vectors(&self, name: &str, width: usize) -> Result<Vec<f32>> {
        // Sized by what the file holds, never by the claimed width (which may be a lie).
        let mut out = Vec::new();
        for a in self.arrays(name)? {
            self.no_nulls(name, &a)?;
            let (values, per_row): (ArrayRef, Option<Vec<usize>>) = match a.data_type() {
                DataType::FixedSizeList(_, n) => {
                    let l = a.as_fixed_size_list();
                    if *n as usize != width {
                        return Err(DataError::inconsistent(
                            &self.path,
                            format!("column `{name}` holds {n} values per row, info.json says {width}"),
                        ));
                    }
                    (l.values().slice(l.offset() * width, l.len() * width), None)
                }
                DataType::List(_) => list_parts(a.as_list::<i32>()),
                DataType::LargeList(_) => list_parts(a.as_list::<i64>()),
                _ if width == 1 => (a.clone(), None),
                dt => return Err(self.bad_type(name, dt, &format!("a list of {width} numbers"))),
            };
            if let Some(lens) = per_row {
                if let Some((row, len)) = lens.iter().enumerate().find(|(_, l)| **l != width) {
                    return Err(DataError::inconsistent(
                        &self.path,
                        format!("column `{name}` row {row} holds {len} values, info.json says {width}"),
                    ));
                }
            }
            self.no_nulls(name, &values)?;
            self.push_numbers(name, &values, &mut out)?;
        }
        Ok(out)
    }

    fn push_numbers(&self, name: &str, a: &ArrayRef, out: &mut Vec<f32>) -> Result<()> {
        match a.data_type() {
            DataType::Float32 => out.extend_from_slice(a.as_primitive::<Float32Type>().values()),
            DataType::Float64 => {
                out.extend(a.as_primitive::<Float64Type>().values().iter().map(|&v| v as f32))
            }
            DataType::Int64 => out.extend(a.as_primitive::<Int64Type>().values().iter().map(|&v| v as f32)),
            DataType::Int32 => out.extend(a.as_primitive::<Int32Type>().values().iter().map(|&v| v as f32)),
            DataType::Boolean => {
                let b = a.as_boolean();
                out.extend((0..b.len()).map(|i| if b.value(i) { 1.0 } else { 0.0 }))
            }
            dt => return Err(self.bad_type(name, dt, "numbers")),
        }
        Ok(())
    }

    /// A string column (Utf8 or LargeUtf8).
    pub fn strings(&self, name: &str) -> Result<Vec<String>> {
        let mut out = Vec::with_capacity(self.rows);
        for a in self.arrays(name)? {
            self.no_nulls(name, &a)?;
            out.extend(utf8_values(&a).ok_or_else(|| self.bad_type(name, a.data_type(), "string"))?);
        }
        Ok(out)
    }

    /// A list-of-strings column (the `tasks` of the v3.0 episode table).
    pub fn string_lists(&self, name: &str) -> Result<Vec<Vec<String>>> {
        let mut out = Vec::with_capacity(self.rows);
        for a in self.arrays(name)? {
            self.no_nulls(name, &a)?;
            let l = match a.data_type() {
                DataType::List(_) => a.as_list::<i32>().iter().collect::<Vec<_>>(),
                dt => return Err(self.bad_type(name, dt, "a list of strings")),
            };
            for item in l {
                let item = item.ok_or_else(|| {
                    DataError::inconsistent(&self.path, format!("column `{name}` has null values"))
                })?;
                let strings = utf8_values(&item).ok_or_else(|| self.bad_type(name, item.data_type(), "a list of strings"))?;
                out.push(strings);
            }
        }
        Ok(out)
    }
}

/// The `bytes` of an image cell (a struct `{bytes, path}` as LeRobot stores PNGs) at `row` of
/// `path`, reading only that row.
pub fn read_image_cell(path: &Path, column: &str, row: usize) -> Result<Vec<u8>> {
    guarded(path, || read_image_cell_unguarded(path, column, row))
}

fn read_image_cell_unguarded(path: &Path, column: &str, row: usize) -> Result<Vec<u8>> {
    let file = File::open(path).map_err(|e| DataError::io(path, e))?;
    let pq = |e: parquet::errors::ParquetError| DataError::Parquet { path: path.to_path_buf(), message: e.to_string() };
    let builder = ParquetRecordBatchReaderBuilder::try_new(file).map_err(pq)?;
    let index = builder
        .schema()
        .index_of(column)
        .map_err(|_| DataError::inconsistent(path, format!("missing column `{column}`")))?;
    let mask = ProjectionMask::roots(builder.parquet_schema(), [index]);
    let mut reader = builder.with_projection(mask).with_offset(row).with_limit(1).build().map_err(pq)?;
    let batch = reader
        .next()
        .ok_or_else(|| DataError::inconsistent(path, format!("row {row} is past the end of the file")))?
        .map_err(|e| DataError::Parquet { path: path.to_path_buf(), message: e.to_string() })?;
    let cell = batch.column(0);
    let bytes_of = |a: &ArrayRef| -> Option<Vec<u8>> {
        match a.data_type() {
            DataType::Binary => a.as_binary::<i32>().iter().next().flatten().map(<[u8]>::to_vec),
            DataType::LargeBinary => a.as_binary::<i64>().iter().next().flatten().map(<[u8]>::to_vec),
            _ => None,
        }
    };
    let bytes = match cell.data_type() {
        DataType::Struct(_) => cell.as_struct().column_by_name("bytes").and_then(bytes_of),
        _ => bytes_of(cell),
    };
    bytes.ok_or_else(|| {
        DataError::inconsistent(path, format!("column `{column}` row {row} holds no image bytes (a struct with `bytes`)"))
    })
}

/// The flat values of a (Large)List array and each row's length.
fn list_parts<O: arrow_array::OffsetSizeTrait>(l: &arrow_array::GenericListArray<O>) -> (ArrayRef, Option<Vec<usize>>) {
    let offs: Vec<usize> = l.value_offsets().iter().map(|o| o.as_usize()).collect();
    let lens = offs.windows(2).map(|w| w[1] - w[0]).collect();
    let (start, end) = (offs[0], offs[offs.len() - 1]);
    (l.values().slice(start, end - start), Some(lens))
}

/// The strings of a Utf8 or LargeUtf8 array (nulls as empty strings); `None` for other types.
fn utf8_values(a: &ArrayRef) -> Option<Vec<String>> {
    match a.data_type() {
        DataType::Utf8 => Some(a.as_string::<i32>().iter().map(|s| s.unwrap_or("").to_string()).collect()),
        DataType::LargeUtf8 => Some(a.as_string::<i64>().iter().map(|s| s.unwrap_or("").to_string()).collect()),
        _ => None,
    }
}
