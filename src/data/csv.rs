//! CSV reading and writing of the schema, behind the [`TableFormat`] trait, and atomic writes.

use super::{Channel, Dataset, DatasetError, ErrorKind, Field, Location, Mode, Quantity, Row};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

/// An on-disk table format for [`Dataset`]s: [`Csv`] and [`Parquet`](super::Parquet). `read`
/// reports positions as `file:line:column` (CSV) or `file:row R:column C` (Parquet: 1-based
/// data row and column) through the same validations, which it gets by pushing records with
/// [`push_record`] and calling [`Dataset::validate`].
pub trait TableFormat: Sync {
    /// Short name (`csv`).
    fn name(&self) -> &'static str;
    /// File extension without the dot (`csv`).
    fn extension(&self) -> &'static str;
    /// Name of the data file inside a dataset folder (`data.csv`).
    fn file_name(&self) -> &'static str;
    /// Parse and validate a whole file.
    ///
    /// # Errors
    /// Every validation of the [module doc](super), located in `source_name`.
    fn read(&self, bytes: &[u8], source_name: &str) -> Result<Dataset, DatasetError>;
    /// Serialize all rows (exactly: a read of the result gives back an equal dataset).
    ///
    /// # Errors
    /// Implementation-specific encoding failures (none for CSV).
    fn write(&self, ds: &Dataset) -> Result<Vec<u8>, DatasetError>;
}

/// The CSV format of the schema.
#[derive(Clone, Copy, Debug, Default)]
pub struct Csv;

/// The formats a dataset folder may hold, in the order [`Dataset::load`] looks for them.
pub const FORMATS: &[&dyn TableFormat] = &[&Csv, &super::Parquet];

/// One non-blank, non-comment CSV line split into trimmed fields.
pub(crate) struct Record<'a> {
    /// 1-based line.
    pub line: usize,
    /// Trimmed fields.
    pub fields: Vec<&'a str>,
}

/// Split text into records; `#` lines and blank lines are skipped; quotes are refused.
pub(crate) fn records<'a>(text: &'a str, source: &str) -> Result<Vec<Record<'a>>, DatasetError> {
    let mut out = Vec::new();
    for (i, raw) in text.split('\n').enumerate() {
        let l = raw.strip_suffix('\r').unwrap_or(raw).trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let fields: Vec<&str> = l.split(',').map(str::trim).collect();
        if let Some(c) = fields.iter().position(|f| f.contains('"')) {
            return Err(DatasetError::invalid(
                ErrorKind::Syntax,
                Location::at(source, i + 1, c + 1),
                "quoted fields are not supported; remove the quotes (names cannot contain `,`)",
            ));
        }
        out.push(Record {
            line: i + 1,
            fields,
        });
    }
    Ok(out)
}

/// Map a header to the given column names: 0-based file column of each, `None` if absent.
///
/// # Errors
/// Empty, unknown or repeated names; a missing required name.
pub(crate) fn map_header(
    rec: &Record<'_>,
    source: &str,
    names: &[&str],
    required: &[bool],
    what: &str,
) -> Result<Vec<Option<usize>>, DatasetError> {
    let mut cols = vec![None; names.len()];
    for (c, f) in rec.fields.iter().enumerate() {
        let loc = Location::at(source, rec.line, c + 1);
        if f.is_empty() {
            return Err(DatasetError::invalid(
                ErrorKind::Syntax,
                loc,
                "empty column name in the header",
            ));
        }
        let Some(k) = names.iter().position(|n| n == f) else {
            return Err(DatasetError::invalid(
                ErrorKind::UnknownColumn,
                loc,
                format!(
                    "unknown column `{f}`; {what} columns are: {}",
                    names.join(", ")
                ),
            ));
        };
        if cols[k].is_some() {
            return Err(DatasetError::invalid(
                ErrorKind::DuplicateColumn,
                loc,
                format!("column `{f}` appears twice in the header"),
            ));
        }
        cols[k] = Some(c);
    }
    for (k, n) in names.iter().enumerate() {
        if required[k] && cols[k].is_none() {
            return Err(DatasetError::invalid(
                ErrorKind::MissingColumn,
                Location::at(source, rec.line, rec.fields.len() + 1),
                format!("required column `{n}` is missing from the header"),
            ));
        }
    }
    Ok(cols)
}

/// Parse a finite number.
pub(crate) fn parse_num(
    s: &str,
    loc: impl Fn() -> Location,
    name: &str,
) -> Result<f64, DatasetError> {
    let v: f64 = s.parse().map_err(|_| {
        DatasetError::invalid(
            ErrorKind::NotANumber,
            loc(),
            format!("column `{name}`: `{s}` is not a number"),
        )
    })?;
    check_finite(v, s, loc, name)
}

/// `v` (written `s`) if finite, else [`ErrorKind::NotFinite`].
pub(crate) fn check_finite(
    v: f64,
    s: &str,
    loc: impl Fn() -> Location,
    name: &str,
) -> Result<f64, DatasetError> {
    if !v.is_finite() {
        return Err(DatasetError::invalid(
            ErrorKind::NotFinite,
            loc(),
            format!(
                "column `{name}`: `{s}` is not finite; give a finite number \
                 (a missing measurement is a missing row, not NaN)"
            ),
        ));
    }
    Ok(v)
}

/// Check a record has exactly `n` fields.
pub(crate) fn check_count(rec: &Record<'_>, n: usize, source: &str) -> Result<(), DatasetError> {
    if rec.fields.len() != n {
        return Err(DatasetError::invalid(
            ErrorKind::FieldCount,
            Location::at(source, rec.line, rec.fields.len().min(n) + 1),
            format!(
                "{} fields, but the header has {n} columns",
                rec.fields.len()
            ),
        ));
    }
    Ok(())
}

/// Decode bytes as UTF-8 text.
pub(crate) fn utf8<'a>(bytes: &'a [u8], source: &str) -> Result<&'a str, DatasetError> {
    std::str::from_utf8(bytes).map_err(|e| {
        DatasetError::invalid(
            ErrorKind::Syntax,
            Location::byte(source, e.valid_up_to()),
            "not UTF-8 text; save the file as UTF-8",
        )
    })
}

impl TableFormat for Csv {
    fn name(&self) -> &'static str {
        "csv"
    }
    fn extension(&self) -> &'static str {
        "csv"
    }
    fn file_name(&self) -> &'static str {
        super::DATA_CSV
    }

    fn read(&self, bytes: &[u8], source: &str) -> Result<Dataset, DatasetError> {
        let text = utf8(bytes, source)?;
        let recs = records(text, source)?;
        let Some(head) = recs.first() else {
            return Err(DatasetError::invalid(
                ErrorKind::Empty,
                Location::at(source, 1, 1),
                "the file is empty; it needs a header line of column names and data rows",
            ));
        };
        let names: Vec<&str> = Field::ALL.iter().map(|f| f.name()).collect();
        let req: Vec<bool> = Field::ALL.iter().map(|f| f.required()).collect();
        let cols = map_header(head, source, &names, &req, "the schema's")?;
        if recs.len() < 2 {
            return Err(DatasetError::invalid(
                ErrorKind::Empty,
                Location::at(source, head.line, 1),
                "the table has a header but no data rows",
            ));
        }
        let mut file_cols = [0usize; 10];
        for (k, c) in cols.iter().enumerate() {
            file_cols[k] = c.map_or(0, |c| c + 1);
        }
        let ncol = head.fields.len();
        let mut ds: Option<Dataset> = None;
        for rec in &recs[1..] {
            check_count(rec, ncol, source)?;
            let get = |f: Field| cols[f as usize].map(|c| rec.fields[c]);
            let at = |f: Field| Location::at(source, rec.line, file_cols[f as usize]);
            let num = |f: Field| parse_num(get(f).unwrap_or(""), || at(f), f.name());
            let cells = Cells {
                text: &get,
                num: &num,
                at: &at,
            };
            push_record(&mut ds, &cells, rec.line, &|q| {
                Dataset::with_origin(q, source, file_cols)
            })?;
        }
        let Some(ds) = ds else {
            return Err(DatasetError::invalid(
                ErrorKind::Empty,
                Location::at(source, head.line, 1),
                "the table has a header but no data rows",
            ));
        };
        ds.validate()?;
        Ok(ds)
    }

    fn write(&self, ds: &Dataset) -> Result<Vec<u8>, DatasetError> {
        Ok(to_csv_string(ds).into_bytes())
    }
}

/// One data record of any format: its text cells (`None` = absent column or null), its
/// numbers (already checked finite, located), and where each field is.
pub(crate) struct Cells<'a, 'b> {
    /// Text of a text column.
    pub text: &'b dyn Fn(Field) -> Option<&'a str>,
    /// Value of a number column.
    pub num: &'b dyn Fn(Field) -> Result<f64, DatasetError>,
    /// Location of a field.
    pub at: &'b dyn Fn(Field) -> Location,
}

/// Interpret one record and push it: quantity (one per file), channel, mode, numbers, then
/// [`Dataset`]'s located checks. Every format goes through here, so CSV and Parquet give the
/// same errors. `new` makes the dataset at the first record.
pub(crate) fn push_record(
    ds: &mut Option<Dataset>,
    cells: &Cells<'_, '_>,
    line: usize,
    new: &dyn Fn(Quantity) -> Dataset,
) -> Result<(), DatasetError> {
    let text_of = |f: Field| (cells.text)(f).unwrap_or("");
    let at = cells.at;
    let q_s = text_of(Field::Quantity);
    let Some(q) = Quantity::parse(q_s) else {
        return Err(DatasetError::invalid(
            ErrorKind::UnknownQuantity,
            at(Field::Quantity),
            format!("quantity `{q_s}` must be `brf` or `brdf` (BRF = π·BRDF; never implicit)"),
        ));
    };
    let d = ds.get_or_insert_with(|| new(q));
    if q != d.quantity() {
        return Err(DatasetError::invalid(
            ErrorKind::MixedQuantity,
            at(Field::Quantity),
            format!(
                "quantity `{q}` here, but earlier rows are `{}`; one file holds one quantity \
                 (convert with BRF = π·BRDF, or split the file)",
                d.quantity()
            ),
        ));
    }
    let c_s = text_of(Field::Channel);
    let Some(channel) = Channel::parse(c_s) else {
        return Err(DatasetError::invalid(
            ErrorKind::UnknownChannel,
            at(Field::Channel),
            format!(
                "channel `{c_s}` is not one of: {}",
                Channel::ALL
                    .iter()
                    .map(|c| c.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        ));
    };
    let mode = match (cells.text)(Field::Mode) {
        None | Some("") => None,
        Some(m) => Some(Mode::parse(m).ok_or_else(|| {
            DatasetError::invalid(
                ErrorKind::UnknownMode,
                at(Field::Mode),
                format!(
                    "mode `{m}` is not one of: {} (or leave the cell empty)",
                    Mode::ALL
                        .iter()
                        .map(|m| m.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            )
        })?),
    };
    let num = cells.num;
    let row = Row {
        leaf_id: text_of(Field::LeafId),
        theta_i_deg: num(Field::ThetaI)?,
        theta_r_deg: num(Field::ThetaR)?,
        phi_deg: num(Field::Phi)?,
        wavelength_nm: num(Field::Wavelength)?,
        channel,
        value: num(Field::Value)?,
        sigma: num(Field::Sigma)?,
        mode,
    };
    d.push_at(row, Some(line))
}

/// Shortest round-trip text of a finite f64 (`{:?}`: `0.1`, `1e-7`, `180.0`).
pub(crate) fn push_num(s: &mut String, v: f64) {
    let _ = write!(s, "{v:?}");
}

pub(crate) fn to_csv_string(ds: &Dataset) -> String {
    let with_mode = ds.has_mode();
    let fields: Vec<Field> = Field::ALL
        .into_iter()
        .filter(|f| with_mode || *f != Field::Mode)
        .collect();
    let mut s = String::with_capacity(64 * (ds.len() + 1));
    s.push_str(
        &fields
            .iter()
            .map(|f| f.name())
            .collect::<Vec<_>>()
            .join(","),
    );
    s.push('\n');
    let q = ds.quantity().as_str();
    for r in ds.rows() {
        s.push_str(r.leaf_id);
        for v in [r.theta_i_deg, r.theta_r_deg, r.phi_deg, r.wavelength_nm] {
            s.push(',');
            push_num(&mut s, v);
        }
        s.push(',');
        s.push_str(r.channel.as_str());
        s.push(',');
        s.push_str(q);
        for v in [r.value, r.sigma] {
            s.push(',');
            push_num(&mut s, v);
        }
        if with_mode {
            s.push(',');
            if let Some(m) = r.mode {
                s.push_str(m.as_str());
            }
        }
        s.push('\n');
    }
    s
}

static TMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// Write `bytes` to `path` atomically: a temporary file in the same folder, fsync, rename over
/// `path`, then fsync of the folder (best effort). Readers see the old file or the new one,
/// never a partial one.
///
/// # Errors
/// I/O errors (the temporary file is removed on failure).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path.file_name().ok_or_else(|| {
        std::io::Error::new(std::io::ErrorKind::InvalidInput, "path has no file name")
    })?;
    let tmp = dir.join(format!(
        ".{}.tmp-{}-{}",
        name.to_string_lossy(),
        std::process::id(),
        TMP_COUNTER.fetch_add(1, Ordering::Relaxed)
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        drop(f);
        std::fs::rename(&tmp, path)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
        return result;
    }
    if let Ok(d) = std::fs::File::open(&dir) {
        let _ = d.sync_all();
    }
    Ok(())
}
