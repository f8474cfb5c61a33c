//! Parquet reading and writing of the schema (polars, cargo feature `parquet`).
//!
//! Columns and names are the schema's ([module doc](super)); the number columns are written
//! as `Float64` (bit-exact: a write → read cycle gives the same f64 bits and row order), the
//! text columns as `String`, `mode` as a nullable `String` column written only when some row
//! has a mode (as for CSV). On read, number columns may also be integers (converted to f64)
//! or text (parsed like a CSV cell); text columns may be `String` or categorical. A null in a
//! number column is an error; a null text cell reads as an empty CSV cell (an error for
//! `leaf_id`, `channel`, `quantity`; "unspecified" for `mode`). Every record
//! goes through the same checks as CSV ([`push_record`](super::csv::push_record),
//! [`Dataset::validate`]), located as `file:row R:column C` (1-based data row and column).
//!
//! Built without the `parquet` feature, [`Parquet`] still exists (so a `.parquet` path or a
//! folder holding `data.parquet` is recognized) and every read or write is an
//! [`ErrorKind::FormatNotBuilt`] error naming the feature.

use super::csv::TableFormat;
use super::{Dataset, DatasetError, ErrorKind, Location};

/// The Parquet format of the schema.
#[derive(Clone, Copy, Debug, Default)]
pub struct Parquet;

/// Name of the data file inside a dataset folder (Parquet).
pub const DATA_PARQUET: &str = "data.parquet";

impl TableFormat for Parquet {
    fn name(&self) -> &'static str {
        "parquet"
    }
    fn extension(&self) -> &'static str {
        "parquet"
    }
    fn file_name(&self) -> &'static str {
        DATA_PARQUET
    }
    fn read(&self, bytes: &[u8], source: &str) -> Result<Dataset, DatasetError> {
        imp::read(bytes, source)
    }
    fn write(&self, ds: &Dataset) -> Result<Vec<u8>, DatasetError> {
        imp::write(ds)
    }
}

/// Whether this build reads and writes Parquet (the `parquet` cargo feature).
pub const PARQUET_BUILT: bool = cfg!(feature = "parquet");

#[cfg(not(feature = "parquet"))]
mod imp {
    use super::*;

    fn not_built(source: &str) -> DatasetError {
        DatasetError::invalid(
            ErrorKind::FormatNotBuilt,
            Location::whole(source),
            "Parquet support is not in this build of cuticle; rebuild with the `parquet` \
             feature (`cargo build --features parquet`), or use CSV",
        )
    }
    pub(super) fn read(_bytes: &[u8], source: &str) -> Result<Dataset, DatasetError> {
        Err(not_built(source))
    }
    pub(super) fn write(_ds: &Dataset) -> Result<Vec<u8>, DatasetError> {
        Err(not_built("<parquet output>"))
    }
}

#[cfg(feature = "parquet")]
mod imp {
    use super::super::csv::{check_finite, parse_num, push_record, Cells};
    use super::super::Field;
    use super::*;
    use polars::prelude::*;
    use std::io::Cursor;

    /// One schema column as read: numbers or text, `None` = null.
    enum Col {
        Num(Vec<Option<f64>>),
        Text(Vec<Option<String>>),
        /// A column of nulls only (dtype Null).
        Null,
    }

    fn syntax(source: &str, e: impl std::fmt::Display) -> DatasetError {
        DatasetError::invalid(
            ErrorKind::Syntax,
            Location::whole(source),
            format!("not a readable Parquet file: {e}"),
        )
    }

    pub(super) fn read(bytes: &[u8], source: &str) -> Result<Dataset, DatasetError> {
        let df = ParquetReader::new(Cursor::new(bytes))
            .finish()
            .map_err(|e| syntax(source, e))?;
        let names: Vec<&str> = Field::ALL.iter().map(|f| f.name()).collect();
        // Header checks, as for CSV (row 0 = the schema).
        let mut cols: Vec<Option<usize>> = vec![None; Field::ALL.len()];
        let columns = df.columns();
        for (c, col) in columns.iter().enumerate() {
            let n = col.name().as_str();
            let loc = Location::row_col(source, 0, c + 1);
            let Some(k) = names.iter().position(|m| *m == n) else {
                return Err(DatasetError::invalid(
                    ErrorKind::UnknownColumn,
                    loc,
                    format!(
                        "unknown column `{n}`; the schema's columns are: {}",
                        names.join(", ")
                    ),
                ));
            };
            // Parquet allows repeated names only in odd writers; polars refuses them, but
            // keep the CSV rule.
            if cols[k].is_some() {
                return Err(DatasetError::invalid(
                    ErrorKind::DuplicateColumn,
                    loc,
                    format!("column `{n}` appears twice"),
                ));
            }
            cols[k] = Some(c);
        }
        for (k, f) in Field::ALL.iter().enumerate() {
            if f.required() && cols[k].is_none() {
                return Err(DatasetError::invalid(
                    ErrorKind::MissingColumn,
                    Location::row_col(source, 0, columns.len() + 1),
                    format!("required column `{}` is missing", f.name()),
                ));
            }
        }
        if df.height() == 0 {
            return Err(DatasetError::invalid(
                ErrorKind::Empty,
                Location::row_col(source, 0, 1),
                "the table has columns but no data rows",
            ));
        }
        let mut file_cols = [0usize; 10];
        let mut data: Vec<Option<Col>> = Vec::with_capacity(Field::ALL.len());
        for (k, f) in Field::ALL.iter().enumerate() {
            file_cols[k] = cols[k].map_or(0, |c| c + 1);
            data.push(match cols[k] {
                None => None,
                Some(c) => Some(column(&columns[c], *f, source, c + 1)?),
            });
        }
        let mut ds: Option<Dataset> = None;
        for r in 0..df.height() {
            let row = r + 1;
            let at = |f: Field| Location::row_col(source, row, file_cols[f as usize]);
            let text = |f: Field| match &data[f as usize] {
                Some(Col::Text(v)) => v[r].as_deref(),
                _ => None,
            };
            let num = |f: Field| -> Result<f64, DatasetError> {
                let name = f.name();
                match &data[f as usize] {
                    Some(Col::Num(v)) => match v[r] {
                        Some(x) => check_finite(x, &format!("{x}"), || at(f), name),
                        None => Err(null_cell(at(f), name)),
                    },
                    Some(Col::Text(v)) => match &v[r] {
                        Some(s) => parse_num(s.trim(), || at(f), name),
                        None => Err(null_cell(at(f), name)),
                    },
                    Some(Col::Null) | None => Err(null_cell(at(f), name)),
                }
            };
            let cells = Cells {
                text: &text,
                num: &num,
                at: &at,
            };
            push_record(&mut ds, &cells, row, &|q| {
                Dataset::with_row_origin(q, source, file_cols)
            })?;
        }
        let Some(ds) = ds else {
            return Err(DatasetError::invalid(
                ErrorKind::Empty,
                Location::row_col(source, 0, 1),
                "the table has columns but no data rows",
            ));
        };
        ds.validate()?;
        Ok(ds)
    }

    fn null_cell(loc: Location, name: &str) -> DatasetError {
        DatasetError::invalid(
            ErrorKind::NotANumber,
            loc,
            format!(
                "column `{name}`: missing value (null); every cell needs a value \
                 (a missing measurement is a missing row)"
            ),
        )
    }

    /// Convert one file column to what the schema column needs.
    fn column(col: &Column, f: Field, source: &str, c: usize) -> Result<Col, DatasetError> {
        let dt = col.dtype().clone();
        let wrong = |want: &str| {
            DatasetError::invalid(
                ErrorKind::ColumnType,
                Location::row_col(source, 0, c),
                format!("column `{}` has type {dt}; it must be {want}", f.name()),
            )
        };
        let s = col.as_materialized_series();
        let numeric = !matches!(
            f,
            Field::LeafId | Field::Channel | Field::Quantity | Field::Mode
        );
        if dt.is_null() {
            return Ok(Col::Null);
        }
        let err = |e: PolarsError| syntax(source, e);
        if numeric {
            if dt.is_float() || dt.is_integer() {
                let v = s.cast(&DataType::Float64).map_err(err)?;
                let v = v.f64().map_err(err)?;
                return Ok(Col::Num(v.iter().collect()));
            }
            if dt.is_string() {
                let v = s.str().map_err(err)?;
                return Ok(Col::Text(v.iter().map(|x| x.map(str::to_string)).collect()));
            }
            return Err(wrong("a number (Float64, or an integer type)"));
        }
        if dt.is_string() || dt.is_categorical() {
            let v = s.cast(&DataType::String).map_err(err)?;
            let v = v.str().map_err(err)?;
            return Ok(Col::Text(v.iter().map(|x| x.map(str::to_string)).collect()));
        }
        Err(wrong("text (String)"))
    }

    pub(super) fn write(ds: &Dataset) -> Result<Vec<u8>, DatasetError> {
        let n = ds.len();
        let fail = |e: PolarsError| {
            DatasetError::invalid(
                ErrorKind::Syntax,
                Location::whole("<parquet output>"),
                format!("Parquet encoding failed: {e}"),
            )
        };
        let leaf: Vec<&str> = (0..n).map(|i| ds.leaf_id(i)).collect();
        let chan: Vec<&str> = ds.channel().iter().map(|c| c.as_str()).collect();
        let qty: Vec<&str> = vec![ds.quantity().as_str(); n];
        let mut cols = vec![
            Column::new(Field::LeafId.name().into(), leaf),
            Column::new(Field::ThetaI.name().into(), ds.theta_i_deg()),
            Column::new(Field::ThetaR.name().into(), ds.theta_r_deg()),
            Column::new(Field::Phi.name().into(), ds.phi_deg()),
            Column::new(Field::Wavelength.name().into(), ds.wavelength_nm()),
            Column::new(Field::Channel.name().into(), chan),
            Column::new(Field::Quantity.name().into(), qty),
            Column::new(Field::Value.name().into(), ds.value()),
            Column::new(Field::Sigma.name().into(), ds.sigma()),
        ];
        if ds.has_mode() {
            let mode: Vec<Option<&str>> = ds.mode().iter().map(|m| m.map(|m| m.as_str())).collect();
            cols.push(Column::new(Field::Mode.name().into(), mode));
        }
        let mut df = DataFrame::new(n, cols).map_err(fail)?;
        let mut buf: Vec<u8> = Vec::new();
        ParquetWriter::new(&mut buf).finish(&mut df).map_err(fail)?;
        Ok(buf)
    }
}

#[cfg(test)]
#[path = "parquet_tests.rs"]
mod tests;
