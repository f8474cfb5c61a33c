//! Measured reflectance data: one tidy long-table schema, its files, and its validation.
//!
//! # Schema (one row per measured value)
//!
//! | column | type | meaning |
//! |---|---|---|
//! | `leaf_id` | text | sample name (no `,`, `"`, control characters; not starting with `#`) |
//! | `theta_i_deg` | number | illumination zenith θi, degrees, in [0, 90] |
//! | `theta_r_deg` | number | view zenith θr, degrees, in [0, 90] |
//! | `phi_deg` | number | relative azimuth φ = φi − φr, degrees; 0 = backscatter, 180 = forward (SPEC §1); any finite value, normalized to [0, 360) on load |
//! | `wavelength_nm` | number | band centre, nm, > 0 |
//! | `channel` | text | [`Channel`]: `total`, `s`, `p`, `alpha0`, `alpha45`, `alpha90`, `alpha135`, `stokes_i`, `stokes_q`, `stokes_u`, `pol`, `unpol` |
//! | `quantity` | text | [`Quantity`]: `brf` or `brdf` (BRF = π·BRDF), never implicit, one per file |
//! | `value` | number | the measured value (finite; may be negative, e.g. Stokes Q) |
//! | `sigma` | number | its standard deviation, > 0 |
//! | `mode` | text, optional column | [`Mode`]: `brf`, `mirror`, `transmission`, `dhrf`; an empty cell = unspecified |
//!
//! Channel meanings (SPEC §1, §2; L_id is the ideal-Lambertian radiance of (T5)): `total` =
//! I/L_id; `s`, `p` = 2·L90/L_id, 2·L0/L_id (a white reads 1 in each); `alphaN` = 2·L(N°)/L_id;
//! `stokes_i`, `stokes_q`, `stokes_u` = I, Q, U over L_id with Q = L0 − L90, U = L45 − L135
//! (T8); `pol` = √(Q² + U²)/L_id ≥ 0 and `unpol` = I/L_id − `pol` (T9, T10). Rows with mode
//! `dhrf` are hemispherical integrals (T6): their `theta_r_deg` and `phi_deg` are 0 and mean
//! nothing.
//!
//! # Files
//!
//! A dataset is either a plain CSV file in the schema (no manifest needed), or a **folder**
//! holding `data.csv` and a strict `manifest.toml` ([`Manifest`]). CSV: a header line of column
//! names (any order), then one row per line; blank lines and lines starting with `#` are skipped;
//! quoted fields are not supported. Numbers are written in shortest round-trip form, so a
//! write → read cycle is exact. Files are written atomically (temporary file, fsync, rename).
//! The on-disk format sits behind [`TableFormat`]: [`Csv`] and [`Parquet`] (cargo feature
//! `parquet`, polars; a folder then holds `data.parquet` instead of `data.csv`, a plain file
//! ends in `.parquet`). The format follows the extension everywhere a dataset is read or
//! written; without the feature a Parquet path is an [`ErrorKind::FormatNotBuilt`] error.
//!
//! # Validation (on load; every message starts with `file:line:column`)
//!
//! Unknown, missing or repeated columns; unknown manifest keys; wrong field counts; numbers that
//! do not parse or are NaN/∞; zenith angles outside [0, 90]; σ ≤ 0; wavelengths ≤ 0; unknown
//! channel, quantity or mode names; duplicate rows (same leaf, θi, θr, φ, λ, channel and mode);
//! BRF and BRDF rows mixed in one file; an empty table. [`Dataset::check_model_geometry`]
//! checks the rows against a model (its wavelength table and angle limits; the CLI's `fit`,
//! `sample`, `compare` and `acquire --fit` call it), [`Dataset::check_wavelengths`] against a
//! given range. Nothing is ever dropped silently: every problem is an error.
//!
//! ```
//! use cuticle::data::{Channel, Dataset};
//! let csv = "leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma\n\
//!            leaf1,30,30,-180,550,s,brf,0.12,0.002\n";
//! let ds = Dataset::from_csv_str(csv, "mem.csv").unwrap();
//! assert_eq!(ds.phi_deg()[0], 180.0); // normalized to [0, 360)
//! assert_eq!(ds.channel()[0], Channel::S);
//! let obs = ds.to_observations(&["brf_s", "brf_p", "brf"]).unwrap();
//! assert_eq!(obs[0].output, 0);
//! ```

pub(crate) mod csv;
pub(crate) mod manifest;
pub(crate) mod parquet;

pub use csv::{write_atomic, Csv, TableFormat, FORMATS};
pub use manifest::{
    AngleUnit, AzimuthConvention, Instrument, Manifest, Provenance, Units, WavelengthUnit,
};
pub use parquet::{Parquet, DATA_PARQUET, PARQUET_BUILT};

use crate::problem::Observation;
use cuticle_models::model::Geometry;
use std::collections::HashMap;
use std::fmt;
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};

/// Name of the data file inside a dataset folder (CSV).
pub const DATA_CSV: &str = "data.csv";
/// Name of the manifest inside a dataset folder.
pub const MANIFEST: &str = "manifest.toml";

/// What a row measures (see the module table).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Channel {
    /// Total reflectance factor I/L_id.
    Total,
    /// s channel 2·L90/L_id.
    S,
    /// p channel 2·L0/L_id.
    P,
    /// 2·L(0°)/L_id.
    Alpha0,
    /// 2·L(45°)/L_id.
    Alpha45,
    /// 2·L(90°)/L_id.
    Alpha90,
    /// 2·L(135°)/L_id.
    Alpha135,
    /// Stokes I/L_id.
    StokesI,
    /// Stokes Q/L_id, Q = L0 − L90.
    StokesQ,
    /// Stokes U/L_id, U = L45 − L135.
    StokesU,
    /// Polarized part √(Q² + U²)/L_id (T9a, T10a).
    Pol,
    /// Unpolarized part (I − √(Q² + U²))/L_id (T9b, T10b).
    Unpol,
}

impl Channel {
    /// Every channel, in schema order.
    pub const ALL: [Channel; 12] = [
        Channel::Total,
        Channel::S,
        Channel::P,
        Channel::Alpha0,
        Channel::Alpha45,
        Channel::Alpha90,
        Channel::Alpha135,
        Channel::StokesI,
        Channel::StokesQ,
        Channel::StokesU,
        Channel::Pol,
        Channel::Unpol,
    ];

    /// The file spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Channel::Total => "total",
            Channel::S => "s",
            Channel::P => "p",
            Channel::Alpha0 => "alpha0",
            Channel::Alpha45 => "alpha45",
            Channel::Alpha90 => "alpha90",
            Channel::Alpha135 => "alpha135",
            Channel::StokesI => "stokes_i",
            Channel::StokesQ => "stokes_q",
            Channel::StokesU => "stokes_u",
            Channel::Pol => "pol",
            Channel::Unpol => "unpol",
        }
    }

    /// Parse the file spelling (exact, lower case).
    pub fn parse(s: &str) -> Option<Channel> {
        Channel::ALL.into_iter().find(|c| c.as_str() == s)
    }

    /// The BRF-named model output this channel is compared with (`total`→`brf`, `s`→`brf_s`,
    /// `p`→`brf_p`, `stokes_q`→`stokes_q`, `stokes_u`→`stokes_u`, `pol`→`brf_pol`,
    /// `unpol`→`brf_up`); `None` for channels no model output represents (`alphaN`,
    /// `stokes_i`).
    ///
    /// Warning: the leaf models' `brf_pol` is the thesis' *signed* polarized BRF (T45), while a
    /// measured `pol` is √(Q²+U²)/L_id ≥ 0, and `brf_up` = `brf` − `brf_pol` differs from the
    /// measured `unpol` wherever the model's `brf_pol` < 0 (SPEC §8). Fit `stokes_q` and
    /// `stokes_u` where that matters.
    pub fn model_output(self) -> Option<&'static str> {
        match self {
            Channel::Total => Some("brf"),
            Channel::S => Some("brf_s"),
            Channel::P => Some("brf_p"),
            Channel::StokesQ => Some("stokes_q"),
            Channel::StokesU => Some("stokes_u"),
            Channel::Pol => Some("brf_pol"),
            Channel::Unpol => Some("brf_up"),
            _ => None,
        }
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Reflectance factor or distribution function (BRF = π·BRDF, SPEC §1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Quantity {
    /// Reflectance factor (dimensionless; a perfect Lambertian reads 1).
    Brf,
    /// Bidirectional reflectance distribution function, sr⁻¹.
    Brdf,
}

impl Quantity {
    /// The file spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Quantity::Brf => "brf",
            Quantity::Brdf => "brdf",
        }
    }
    /// Parse the file spelling.
    pub fn parse(s: &str) -> Option<Quantity> {
        match s {
            "brf" => Some(Quantity::Brf),
            "brdf" => Some(Quantity::Brdf),
            _ => None,
        }
    }
}

impl fmt::Display for Quantity {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// How the instrument was set up for a row (SPEC §10).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Mode {
    /// Hemispherical BRF scan.
    Brf,
    /// Mirror mode θi = θr, φ = 180°.
    Mirror,
    /// Transmission through the leaf at φ = 180°.
    Transmission,
    /// Directional-hemispherical reflectance factor (T6), a derived integral.
    Dhrf,
}

impl Mode {
    /// Every mode.
    pub const ALL: [Mode; 4] = [Mode::Brf, Mode::Mirror, Mode::Transmission, Mode::Dhrf];
    /// The file spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Brf => "brf",
            Mode::Mirror => "mirror",
            Mode::Transmission => "transmission",
            Mode::Dhrf => "dhrf",
        }
    }
    /// Parse the file spelling.
    pub fn parse(s: &str) -> Option<Mode> {
        Mode::ALL.into_iter().find(|m| m.as_str() == s)
    }
}

impl fmt::Display for Mode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A schema column.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Field {
    /// `leaf_id`
    LeafId,
    /// `theta_i_deg`
    ThetaI,
    /// `theta_r_deg`
    ThetaR,
    /// `phi_deg`
    Phi,
    /// `wavelength_nm`
    Wavelength,
    /// `channel`
    Channel,
    /// `quantity`
    Quantity,
    /// `value`
    Value,
    /// `sigma`
    Sigma,
    /// `mode` (optional)
    Mode,
}

impl Field {
    /// Every column, in the order files are written.
    pub const ALL: [Field; 10] = [
        Field::LeafId,
        Field::ThetaI,
        Field::ThetaR,
        Field::Phi,
        Field::Wavelength,
        Field::Channel,
        Field::Quantity,
        Field::Value,
        Field::Sigma,
        Field::Mode,
    ];
    /// Column name in files.
    pub fn name(self) -> &'static str {
        match self {
            Field::LeafId => "leaf_id",
            Field::ThetaI => "theta_i_deg",
            Field::ThetaR => "theta_r_deg",
            Field::Phi => "phi_deg",
            Field::Wavelength => "wavelength_nm",
            Field::Channel => "channel",
            Field::Quantity => "quantity",
            Field::Value => "value",
            Field::Sigma => "sigma",
            Field::Mode => "mode",
        }
    }
    /// Whether a file must have this column.
    pub fn required(self) -> bool {
        self != Field::Mode
    }
    fn index(self) -> usize {
        self as usize
    }
}

/// Where in a file something is, for messages: `source:line:column`, `source:byte N`, or the
/// whole `source`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Location {
    /// File name (or `<memory>` for rows built in code, where `line` is the 1-based row).
    pub source: String,
    /// Position inside it.
    pub pos: Pos,
}

/// A position inside a source.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Pos {
    /// 1-based line and column (CSV: column = field number; TOML: character).
    LineCol(usize, usize),
    /// 0-based byte offset (binary files).
    Byte(usize),
    /// 1-based data row and column of a table without lines (Parquet).
    RowCol(usize, usize),
    /// The whole source.
    Whole,
}

impl Location {
    /// `source:line:column`.
    pub fn at(source: &str, line: usize, column: usize) -> Self {
        Location {
            source: source.to_string(),
            pos: Pos::LineCol(line, column),
        }
    }
    /// `source:byte N`.
    pub fn byte(source: &str, offset: usize) -> Self {
        Location {
            source: source.to_string(),
            pos: Pos::Byte(offset),
        }
    }
    /// `source:row R:column C` (1-based data row and column; Parquet).
    pub fn row_col(source: &str, row: usize, column: usize) -> Self {
        Location {
            source: source.to_string(),
            pos: Pos::RowCol(row, column),
        }
    }
    /// The whole source.
    pub fn whole(source: &str) -> Self {
        Location {
            source: source.to_string(),
            pos: Pos::Whole,
        }
    }
    /// The location of byte `offset` of `text`, as line:column (column counted in characters).
    pub fn from_offset(source: &str, text: &str, offset: usize) -> Self {
        let offset = offset.min(text.len());
        let before = text.get(..offset).unwrap_or(text);
        let line = before.matches('\n').count() + 1;
        let line_start = before.rfind('\n').map_or(0, |p| p + 1);
        let column = before[line_start..].chars().count() + 1;
        Location::at(source, line, column)
    }
    /// 1-based line, if a line position.
    pub fn line(&self) -> Option<usize> {
        match self.pos {
            Pos::LineCol(l, _) => Some(l),
            _ => None,
        }
    }
    /// 1-based column, if a line position.
    pub fn column(&self) -> Option<usize> {
        match self.pos {
            Pos::LineCol(_, c) | Pos::RowCol(_, c) => Some(c),
            _ => None,
        }
    }
}

impl fmt::Display for Location {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.pos {
            Pos::LineCol(l, c) => write!(f, "{}:{l}:{c}", self.source),
            Pos::Byte(b) => write!(f, "{}:byte {b}", self.source),
            Pos::RowCol(r, c) => write!(f, "{}:row {r}:column {c}", self.source),
            Pos::Whole => write!(f, "{}", self.source),
        }
    }
}

/// Which validation failed (for matching; the message says the rest).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ErrorKind {
    /// Malformed text: quoted fields, an empty header name, TOML syntax.
    Syntax,
    /// A column not in the schema.
    UnknownColumn,
    /// A required column is absent.
    MissingColumn,
    /// A column named twice.
    DuplicateColumn,
    /// A row with more or fewer fields than the header.
    FieldCount,
    /// A number that does not parse.
    NotANumber,
    /// NaN or ±∞.
    NotFinite,
    /// An empty or unwritable leaf id.
    BadLeafId,
    /// A channel name not in [`Channel`].
    UnknownChannel,
    /// A quantity other than `brf`/`brdf`.
    UnknownQuantity,
    /// A mode name not in [`Mode`].
    UnknownMode,
    /// θi or θr outside [0, 90].
    ZenithOutOfRange,
    /// σ ≤ 0.
    BadSigma,
    /// A wavelength ≤ 0.
    BadWavelength,
    /// Two rows for the same leaf, geometry, channel and mode.
    DuplicateRow,
    /// BRF and BRDF rows in one file.
    MixedQuantity,
    /// A wavelength outside the range [`Dataset::check_wavelengths`] was given.
    WavelengthOutOfRange,
    /// No data rows.
    Empty,
    /// A manifest key not in [`Manifest`].
    UnknownManifestKey,
    /// A manifest value of the wrong type or not allowed.
    ManifestInvalid,
    /// A dataset folder without `manifest.toml` or without a data file.
    MissingFile,
    /// A dataset folder with more than one data file.
    AmbiguousFormat,
    /// The model has no output for a channel.
    NoModelOutput,
    /// A row that is not a model output at a geometry (mode `dhrf`, `transmission`).
    NotFittable,
    /// A file name whose format is unknown.
    UnknownFormat,
    /// A Parquet column of the wrong type (e.g. integers where text is required).
    ColumnType,
    /// A format this build does not include (Parquet without the `parquet` feature).
    FormatNotBuilt,
}

/// Errors reading, writing or converting a dataset.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DatasetError {
    /// Invalid content, located.
    #[error("{loc}: {message}")]
    Invalid {
        /// What failed.
        kind: ErrorKind,
        /// Where.
        loc: Location,
        /// What is wrong and how to fix it.
        message: String,
    },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The path.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
}

impl DatasetError {
    /// The validation kind, if an `Invalid` error.
    pub fn kind(&self) -> Option<ErrorKind> {
        match self {
            DatasetError::Invalid { kind, .. } => Some(*kind),
            DatasetError::Io { .. } => None,
        }
    }
    /// The location, if an `Invalid` error.
    pub fn location(&self) -> Option<&Location> {
        match self {
            DatasetError::Invalid { loc, .. } => Some(loc),
            DatasetError::Io { .. } => None,
        }
    }
    pub(crate) fn invalid(kind: ErrorKind, loc: Location, message: impl Into<String>) -> Self {
        DatasetError::Invalid {
            kind,
            loc,
            message: message.into(),
        }
    }
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        DatasetError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// One row, as given to [`Dataset::push`] or read back from [`Dataset::row`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Row<'a> {
    /// Sample name.
    pub leaf_id: &'a str,
    /// θi (deg).
    pub theta_i_deg: f64,
    /// θr (deg).
    pub theta_r_deg: f64,
    /// φ (deg); normalized to [0, 360) by `push`.
    pub phi_deg: f64,
    /// λ (nm).
    pub wavelength_nm: f64,
    /// Channel.
    pub channel: Channel,
    /// Value, in the dataset's [`Quantity`].
    pub value: f64,
    /// Standard deviation (> 0).
    pub sigma: f64,
    /// Instrument mode, if known.
    pub mode: Option<Mode>,
}

/// File bookkeeping: for located messages after load.
#[derive(Clone, Debug)]
struct Origin {
    source: String,
    /// 1-based file column of each [`Field`]; 0 = absent.
    columns: [usize; 10],
    /// 1-based line of each row (data row for a table without lines).
    lines: Vec<usize>,
    /// Positions are data rows (Parquet), not text lines.
    rows: bool,
}

/// Measurements as struct-of-arrays (one `Vec` per column), one [`Quantity`] for all rows.
///
/// Build with [`Dataset::new`] + [`Dataset::push`] (every row validated), or load with
/// [`Dataset::load`]. Equality compares rows, quantity and manifest, not where they came from.
#[derive(Clone, Debug)]
pub struct Dataset {
    quantity: Quantity,
    leaves: Vec<String>,
    leaf: Vec<u32>,
    theta_i_deg: Vec<f64>,
    theta_r_deg: Vec<f64>,
    phi_deg: Vec<f64>,
    wavelength_nm: Vec<f64>,
    channel: Vec<Channel>,
    value: Vec<f64>,
    sigma: Vec<f64>,
    mode: Vec<Option<Mode>>,
    manifest: Option<Manifest>,
    origin: Option<Origin>,
}

impl PartialEq for Dataset {
    fn eq(&self, o: &Self) -> bool {
        self.quantity == o.quantity
            && self.len() == o.len()
            && (0..self.len()).all(|i| self.row(i) == o.row(i))
            && self.manifest == o.manifest
    }
}

/// φ in degrees mapped to [0, 360) (−0 → 0).
pub fn normalize_phi_deg(phi: f64) -> f64 {
    let p = phi.rem_euclid(360.0);
    if p >= 360.0 {
        0.0
    } else {
        p + 0.0
    }
}

/// Check a leaf id is writable in every format.
pub(crate) fn leaf_id_problem(id: &str) -> Option<&'static str> {
    if id.is_empty() {
        Some("is empty; give every row a sample name")
    } else if id.trim() != id {
        Some("has leading or trailing spaces; remove them")
    } else if id.starts_with('#') {
        Some("starts with `#` (a comment in CSV); rename it")
    } else if id.contains(',') || id.contains('"') {
        Some("contains `,` or `\"`, which CSV fields here cannot hold; rename it")
    } else if id.chars().any(char::is_control) {
        Some("contains a control character; rename it")
    } else {
        None
    }
}

impl Dataset {
    /// An empty dataset of one quantity.
    pub fn new(quantity: Quantity) -> Self {
        Dataset {
            quantity,
            leaves: Vec::new(),
            leaf: Vec::new(),
            theta_i_deg: Vec::new(),
            theta_r_deg: Vec::new(),
            phi_deg: Vec::new(),
            wavelength_nm: Vec::new(),
            channel: Vec::new(),
            value: Vec::new(),
            sigma: Vec::new(),
            mode: Vec::new(),
            manifest: None,
            origin: None,
        }
    }

    pub(crate) fn with_origin(quantity: Quantity, source: &str, columns: [usize; 10]) -> Self {
        let mut d = Dataset::new(quantity);
        d.origin = Some(Origin {
            source: source.to_string(),
            columns,
            lines: Vec::new(),
            rows: false,
        });
        d
    }

    #[cfg_attr(not(feature = "parquet"), allow(dead_code))]
    pub(crate) fn with_row_origin(quantity: Quantity, source: &str, columns: [usize; 10]) -> Self {
        let mut d = Dataset::with_origin(quantity, source, columns);
        if let Some(o) = d.origin.as_mut() {
            o.rows = true;
        }
        d
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.value.len()
    }
    /// Whether there are no rows.
    pub fn is_empty(&self) -> bool {
        self.value.is_empty()
    }
    /// The quantity of every row.
    pub fn quantity(&self) -> Quantity {
        self.quantity
    }
    /// Distinct leaf ids, in order of first appearance.
    pub fn leaf_ids(&self) -> &[String] {
        &self.leaves
    }
    /// Leaf id of row `i`.
    ///
    /// # Panics
    /// If `i ≥ len()`.
    pub fn leaf_id(&self, i: usize) -> &str {
        &self.leaves[self.leaf[i] as usize]
    }
    /// Per-row index into [`Dataset::leaf_ids`].
    pub fn leaf_index(&self) -> &[u32] {
        &self.leaf
    }
    /// θi column (deg).
    pub fn theta_i_deg(&self) -> &[f64] {
        &self.theta_i_deg
    }
    /// θr column (deg).
    pub fn theta_r_deg(&self) -> &[f64] {
        &self.theta_r_deg
    }
    /// φ column (deg, in [0, 360)).
    pub fn phi_deg(&self) -> &[f64] {
        &self.phi_deg
    }
    /// λ column (nm).
    pub fn wavelength_nm(&self) -> &[f64] {
        &self.wavelength_nm
    }
    /// Channel column.
    pub fn channel(&self) -> &[Channel] {
        &self.channel
    }
    /// Value column.
    pub fn value(&self) -> &[f64] {
        &self.value
    }
    /// σ column.
    pub fn sigma(&self) -> &[f64] {
        &self.sigma
    }
    /// Mode column (`None` = unspecified).
    pub fn mode(&self) -> &[Option<Mode>] {
        &self.mode
    }
    /// The manifest, if loaded from a folder or set.
    pub fn manifest(&self) -> Option<&Manifest> {
        self.manifest.as_ref()
    }
    /// Attach (or remove) a manifest.
    pub fn set_manifest(&mut self, manifest: Option<Manifest>) {
        self.manifest = manifest;
    }
    /// Whether any row has a mode.
    pub fn has_mode(&self) -> bool {
        self.mode.iter().any(Option::is_some)
    }

    /// Row `i`.
    ///
    /// # Panics
    /// If `i ≥ len()`.
    pub fn row(&self, i: usize) -> Row<'_> {
        Row {
            leaf_id: self.leaf_id(i),
            theta_i_deg: self.theta_i_deg[i],
            theta_r_deg: self.theta_r_deg[i],
            phi_deg: self.phi_deg[i],
            wavelength_nm: self.wavelength_nm[i],
            channel: self.channel[i],
            value: self.value[i],
            sigma: self.sigma[i],
            mode: self.mode[i],
        }
    }

    /// All rows in order.
    pub fn rows(&self) -> impl Iterator<Item = Row<'_>> + '_ {
        (0..self.len()).map(move |i| self.row(i))
    }

    /// Distinct wavelengths (nm), sorted.
    pub fn bands(&self) -> Vec<f64> {
        let mut b = self.wavelength_nm.clone();
        b.sort_by(f64::total_cmp);
        b.dedup();
        b
    }

    /// The location of field `f` of row `i` (file:line:column after a load, otherwise
    /// `<memory>:row:column` with the schema column number).
    pub fn location(&self, i: usize, f: Field) -> Location {
        self.loc_at(
            self.origin.as_ref().and_then(|o| o.lines.get(i).copied()),
            i,
            f,
        )
    }

    fn loc_at(&self, line: Option<usize>, i: usize, f: Field) -> Location {
        match (&self.origin, line) {
            (Some(o), Some(l)) if o.rows => {
                Location::row_col(&o.source, l, o.columns[f.index()].max(1))
            }
            (Some(o), Some(l)) => Location::at(&o.source, l, o.columns[f.index()].max(1)),
            _ => Location::at("<memory>", i + 1, f.index() + 1),
        }
    }

    /// Append a row after checking it: finite numbers, zenith angles in [0, 90], σ > 0,
    /// λ > 0, a writable leaf id. φ is normalized to [0, 360). Duplicates are found by
    /// [`Dataset::validate`].
    ///
    /// # Errors
    /// The first failed check, located at `<memory>:row:column`.
    pub fn push(&mut self, row: Row<'_>) -> Result<(), DatasetError> {
        self.push_at(row, None)
    }

    pub(crate) fn push_at(
        &mut self,
        row: Row<'_>,
        line: Option<usize>,
    ) -> Result<(), DatasetError> {
        let i = self.len();
        let bad = |kind, f: Field, msg: String| {
            Err(DatasetError::invalid(kind, self.loc_at(line, i, f), msg))
        };
        if let Some(p) = leaf_id_problem(row.leaf_id) {
            return bad(
                ErrorKind::BadLeafId,
                Field::LeafId,
                format!("leaf_id `{}` {p}", row.leaf_id),
            );
        }
        for (f, v) in [
            (Field::ThetaI, row.theta_i_deg),
            (Field::ThetaR, row.theta_r_deg),
            (Field::Phi, row.phi_deg),
            (Field::Wavelength, row.wavelength_nm),
            (Field::Value, row.value),
            (Field::Sigma, row.sigma),
        ] {
            if !v.is_finite() {
                return bad(
                    ErrorKind::NotFinite,
                    f,
                    format!("{} = {v} is not finite; give a finite number (a missing measurement is a missing row, not NaN)", f.name()),
                );
            }
        }
        for (f, v) in [
            (Field::ThetaI, row.theta_i_deg),
            (Field::ThetaR, row.theta_r_deg),
        ] {
            if !(0.0..=90.0).contains(&v) {
                return bad(
                    ErrorKind::ZenithOutOfRange,
                    f,
                    format!(
                        "{} = {v} is outside [0, 90]; zenith angles are measured from the leaf normal, \
                         a view on the far side is φ + 180 with a positive zenith (SPEC §1)",
                        f.name()
                    ),
                );
            }
        }
        if row.wavelength_nm <= 0.0 {
            return bad(
                ErrorKind::BadWavelength,
                Field::Wavelength,
                format!("wavelength_nm = {} must be > 0 (nm)", row.wavelength_nm),
            );
        }
        if row.sigma <= 0.0 {
            return bad(
                ErrorKind::BadSigma,
                Field::Sigma,
                format!(
                    "sigma = {} must be > 0: every value needs its standard deviation \
                     (residuals are divided by it)",
                    row.sigma
                ),
            );
        }
        let li = match self.leaves.iter().rposition(|l| l == row.leaf_id) {
            Some(k) => k,
            None => {
                self.leaves.push(row.leaf_id.to_string());
                self.leaves.len() - 1
            }
        };
        self.leaf.push(li as u32);
        self.theta_i_deg.push(row.theta_i_deg + 0.0);
        self.theta_r_deg.push(row.theta_r_deg + 0.0);
        self.phi_deg.push(normalize_phi_deg(row.phi_deg));
        self.wavelength_nm.push(row.wavelength_nm);
        self.channel.push(row.channel);
        self.value.push(row.value);
        self.sigma.push(row.sigma);
        self.mode.push(row.mode);
        if let (Some(o), Some(l)) = (self.origin.as_mut(), line) {
            o.lines.push(l);
        }
        Ok(())
    }

    /// Whole-table checks: no duplicate rows (same leaf, θi, θr, φ, λ, channel and mode —
    /// exact values after φ normalization).
    ///
    /// # Errors
    /// [`ErrorKind::DuplicateRow`] at the second row, naming the first.
    pub fn validate(&self) -> Result<(), DatasetError> {
        let mut seen: HashMap<(u32, [u64; 4], Channel, Option<Mode>), usize> =
            HashMap::with_capacity(self.len());
        for i in 0..self.len() {
            let key = (
                self.leaf[i],
                [
                    self.theta_i_deg[i].to_bits(),
                    self.theta_r_deg[i].to_bits(),
                    self.phi_deg[i].to_bits(),
                    self.wavelength_nm[i].to_bits(),
                ],
                self.channel[i],
                self.mode[i],
            );
            if let Some(&j) = seen.get(&key) {
                let first = self.location(j, Field::LeafId);
                let first = first
                    .line()
                    .map_or(format!("row {}", j + 1), |l| format!("line {l}"));
                return Err(DatasetError::invalid(
                    ErrorKind::DuplicateRow,
                    self.location(i, Field::LeafId),
                    format!(
                        "duplicate row: leaf `{}`, θi = {}, θr = {}, φ = {}, λ = {} nm, channel `{}`{} \
                         is already on {first}; keep one measurement per geometry (average repeats first)",
                        self.leaf_id(i),
                        self.theta_i_deg[i],
                        self.theta_r_deg[i],
                        self.phi_deg[i],
                        self.wavelength_nm[i],
                        self.channel[i],
                        self.mode[i].map_or(String::new(), |m| format!(", mode `{m}`")),
                    ),
                ));
            }
            seen.insert(key, i);
        }
        Ok(())
    }

    /// Check that `model` can evaluate every row's geometry ([`Model::check_geometry`]: its
    /// wavelength table, e.g. PROSPECT-D's 400–2500 nm, and its angle limits), so that a fit
    /// fails on the row that breaks it, located at `file:line:column`, with the model's own
    /// reason and fix. Each distinct geometry is checked once.
    ///
    /// # Errors
    /// [`ErrorKind::WavelengthOutOfRange`] (or [`ErrorKind::ZenithOutOfRange`] for an angle) at
    /// the first row the model refuses.
    ///
    /// [`Model::check_geometry`]: cuticle_models::model::Model::check_geometry
    pub fn check_model_geometry(
        &self,
        model: &dyn cuticle_models::model::Model,
    ) -> Result<(), DatasetError> {
        use cuticle_models::model::ModelError;
        let mut seen = std::collections::HashSet::new();
        for i in 0..self.len() {
            let (ti, tr, ph, wl) = (
                self.theta_i_deg[i],
                self.theta_r_deg[i],
                self.phi_deg[i],
                self.wavelength_nm[i],
            );
            if !seen.insert([ti, tr, ph, wl].map(f64::to_bits)) {
                continue;
            }
            let err = match model.check_geometry(&Geometry::from_deg(ti, tr, ph, wl)) {
                Ok(()) => continue,
                Err(e) => e,
            };
            let (kind, field) = match &err {
                ModelError::Geometry { field, .. } => match *field {
                    "theta_i_deg" => (ErrorKind::ZenithOutOfRange, Field::ThetaI),
                    "theta_r_deg" => (ErrorKind::ZenithOutOfRange, Field::ThetaR),
                    "phi_deg" => (ErrorKind::ZenithOutOfRange, Field::Phi),
                    _ => (ErrorKind::WavelengthOutOfRange, Field::Wavelength),
                },
                _ => (ErrorKind::WavelengthOutOfRange, Field::Wavelength),
            };
            let what = match &err {
                ModelError::Geometry { reason, .. } => reason.clone(),
                other => other.to_string(),
            };
            return Err(DatasetError::invalid(
                kind,
                self.location(i, field),
                format!(
                    "{} = {}: model `{}` cannot evaluate this row: {what}; drop these rows \
                     (filter the file) or choose a model that covers them",
                    field.name(),
                    match field {
                        Field::ThetaI => ti,
                        Field::ThetaR => tr,
                        Field::Phi => ph,
                        _ => wl,
                    },
                    model.id()
                ),
            ));
        }
        Ok(())
    }

    /// Check every wavelength lies in `range` (nm), e.g. the table of a model such as
    /// PROSPECT-D (400–2500 nm).
    ///
    /// # Errors
    /// [`ErrorKind::WavelengthOutOfRange`] at the first row outside.
    pub fn check_wavelengths(&self, range: RangeInclusive<f64>) -> Result<(), DatasetError> {
        match self.wavelength_nm.iter().position(|w| !range.contains(w)) {
            None => Ok(()),
            Some(i) => Err(DatasetError::invalid(
                ErrorKind::WavelengthOutOfRange,
                self.location(i, Field::Wavelength),
                format!(
                    "wavelength_nm = {} is outside the model's table [{}, {}] nm; \
                     drop those bands (Dataset::filter) or use a model that covers them",
                    self.wavelength_nm[i],
                    range.start(),
                    range.end()
                ),
            )),
        }
    }

    /// The rows for which `keep` is true (manifest and file locations kept).
    pub fn filter(&self, mut keep: impl FnMut(&Row<'_>) -> bool) -> Dataset {
        let mut d = Dataset::new(self.quantity);
        d.manifest = self.manifest.clone();
        d.origin = self.origin.as_ref().map(|o| Origin {
            source: o.source.clone(),
            columns: o.columns,
            lines: Vec::new(),
            rows: o.rows,
        });
        for i in 0..self.len() {
            let r = self.row(i);
            if keep(&r) {
                let line = self.origin.as_ref().and_then(|o| o.lines.get(i).copied());
                // Rows already passed every check; re-pushing cannot fail.
                if d.push_at(r, line).is_err() {
                    continue;
                }
            }
        }
        d
    }

    /// Convert rows to observations of a model whose outputs are `output_names` (in order),
    /// one observation per row, in row order.
    ///
    /// Channels map to outputs by [`Channel::model_output`]. BRF rows need the BRF-named output.
    /// BRDF rows use a `brdf`-named output when the model has one (`total` → `brdf`), and
    /// otherwise are **converted to BRF** (value and σ × π) for the BRF-named output; BRF rows are
    /// never converted to BRDF. Angles become radians.
    ///
    /// Warning: every row becomes an observation. Rows of one geometry in different channels
    /// are not independent (total = (s + p)/2, s = total − Q, pol + unpol = total), and rows
    /// of several leaves are fitted as one leaf: select an independent channel set (e.g.
    /// `total`, `stokes_q`, `stokes_u`, or `s`, `p`) and one leaf with [`Dataset::filter`]
    /// first, or χ² counts the same information twice.
    ///
    /// # Errors
    /// [`ErrorKind::NotFittable`] for mode `dhrf` or `transmission` rows unless the model has a
    /// `reflectance` / `transmittance` output (PROSPECT-D), which they then map to (channel
    /// total or unpol, quantity brf);
    /// [`ErrorKind::NoModelOutput`] for a channel without a model output (`alphaN`,
    /// `stokes_i`) or whose output the model lacks.
    pub fn to_observations(&self, output_names: &[&str]) -> Result<Vec<Observation>, DatasetError> {
        let find = |n: &str| output_names.iter().position(|o| *o == n);
        let mut map: HashMap<Channel, (usize, f64)> = HashMap::new();
        let mut obs = Vec::with_capacity(self.len());
        for i in 0..self.len() {
            let (k, scale) = if let Some(m @ (Mode::Dhrf | Mode::Transmission)) = self.mode[i] {
                // Hemispherical rows are a leaf model's `reflectance` / `transmittance`
                // (PROSPECT-D's outputs), in the total or unpolarized channel, as factors.
                let name = if m == Mode::Dhrf {
                    "reflectance"
                } else {
                    "transmittance"
                };
                let ch_ok = matches!(self.channel[i], Channel::Total | Channel::Unpol);
                match find(name) {
                    Some(k) if ch_ok && self.quantity == Quantity::Brf => (k, 1.0),
                    _ => {
                        return Err(DatasetError::invalid(
                            ErrorKind::NotFittable,
                            self.location(i, Field::Mode),
                            format!(
                                "mode `{m}` rows are a leaf's hemispherical {name} (channel total \
                                 or unpol, quantity brf): only a model with a `{name}` output \
                                 (prospect_d) fits them; otherwise keep only mode brf/mirror \
                                 rows (Dataset::filter) before fitting"
                            ),
                        ));
                    }
                }
            } else {
                let ch = self.channel[i];
                match map.get(&ch) {
                    Some(&v) => v,
                    None => {
                        let Some(brf_name) = ch.model_output() else {
                            return Err(DatasetError::invalid(
                                ErrorKind::NoModelOutput,
                                self.location(i, Field::Channel),
                                format!(
                                    "channel `{ch}` has no model output; derive total/s/p/stokes_q/stokes_u \
                                     rows from the polarizer channels, or filter these rows out"
                                ),
                            ));
                        };
                        let brdf_name = brf_name.replacen("brf", "brdf", 1);
                        let hit = match self.quantity {
                            Quantity::Brf => find(brf_name).map(|k| (k, 1.0)),
                            Quantity::Brdf => find(&brdf_name)
                                .map(|k| (k, 1.0))
                                .or_else(|| find(brf_name).map(|k| (k, std::f64::consts::PI))),
                        };
                        let Some(v) = hit else {
                            let wanted = match self.quantity {
                                Quantity::Brf => format!("`{brf_name}`"),
                                Quantity::Brdf => format!("`{brdf_name}` or `{brf_name}`"),
                            };
                            return Err(DatasetError::invalid(
                                ErrorKind::NoModelOutput,
                                self.location(i, Field::Channel),
                                format!(
                                    "channel `{ch}` ({}) needs model output {wanted}, but the model gives: {}; \
                                     choose a model with that output or filter these rows out",
                                    self.quantity,
                                    output_names.join(", ")
                                ),
                            ));
                        };
                        map.insert(ch, v);
                        v
                    }
                }
            };
            obs.push(Observation {
                geom: Geometry::from_deg(
                    self.theta_i_deg[i],
                    self.theta_r_deg[i],
                    self.phi_deg[i],
                    self.wavelength_nm[i],
                ),
                output: k,
                value: self.value[i] * scale,
                sigma: self.sigma[i] * scale,
            });
        }
        Ok(obs)
    }

    /// Parse CSV text in the schema (no manifest).
    ///
    /// # Errors
    /// Every validation of the module doc, located in `source_name`.
    pub fn from_csv_str(text: &str, source_name: &str) -> Result<Dataset, DatasetError> {
        Csv.read(text.as_bytes(), source_name)
    }

    /// The CSV text of the rows (header, then one line per row; `mode` column only when some
    /// row has a mode).
    pub fn to_csv_string(&self) -> String {
        csv::to_csv_string(self)
    }

    /// Load a dataset: a folder (`data.csv` + `manifest.toml`, both required) or a plain
    /// `.csv` file (no manifest).
    ///
    /// # Errors
    /// I/O errors; every validation of the module doc; a folder missing its manifest or data
    /// file, or holding two data files.
    pub fn load(path: &Path) -> Result<Dataset, DatasetError> {
        if path.is_dir() {
            let present: Vec<&dyn TableFormat> = FORMATS
                .iter()
                .copied()
                .filter(|f| path.join(f.file_name()).is_file())
                .collect();
            let fmt = match present.as_slice() {
                [f] => *f,
                [] => {
                    return Err(DatasetError::invalid(
                        ErrorKind::MissingFile,
                        Location::whole(&path.display().to_string()),
                        format!(
                            "dataset folder has no data file; expected one of: {}",
                            FORMATS
                                .iter()
                                .map(|f| f.file_name())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    ))
                }
                _ => {
                    return Err(DatasetError::invalid(
                        ErrorKind::AmbiguousFormat,
                        Location::whole(&path.display().to_string()),
                        format!(
                            "dataset folder has several data files ({}); keep exactly one",
                            present
                                .iter()
                                .map(|f| f.file_name())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    ))
                }
            };
            let mpath = path.join(MANIFEST);
            if !mpath.is_file() {
                return Err(DatasetError::invalid(
                    ErrorKind::MissingFile,
                    Location::whole(&mpath.display().to_string()),
                    "a dataset folder needs a manifest.toml (units, instrument, species, provenance, \
                     azimuth convention); write one, or load the data file alone",
                ));
            }
            let mtext = std::fs::read_to_string(&mpath).map_err(|e| DatasetError::io(&mpath, e))?;
            let manifest = Manifest::parse(&mtext, &mpath.display().to_string())?;
            let mut ds = read_with(fmt, &path.join(fmt.file_name()))?;
            ds.manifest = Some(manifest);
            Ok(ds)
        } else {
            match format_of_path(path) {
                Some(f) => read_with(f, path),
                None => Err(unknown_format(path)),
            }
        }
    }

    /// Write a dataset folder: `dir/data.csv` and `dir/manifest.toml` (the attached manifest,
    /// or [`Manifest::minimal`]), each atomically. Creates `dir`.
    ///
    /// # Errors
    /// A duplicate row ([`Dataset::validate`]); I/O errors.
    pub fn save(&self, dir: &Path) -> Result<(), DatasetError> {
        self.save_as(dir, &Csv)
    }

    /// [`Dataset::save`] with the data file in format `fmt` (`data.csv` or `data.parquet`).
    /// A data file of another format already in `dir` is removed afterwards, so the folder
    /// stays loadable (one data file).
    ///
    /// # Errors
    /// A duplicate row; a format not in this build; I/O errors.
    pub fn save_as(&self, dir: &Path, fmt: &dyn TableFormat) -> Result<(), DatasetError> {
        self.validate()?;
        let bytes = fmt.write(self)?;
        std::fs::create_dir_all(dir).map_err(|e| DatasetError::io(dir, e))?;
        let p = dir.join(fmt.file_name());
        write_atomic(&p, &bytes).map_err(|e| DatasetError::io(&p, e))?;
        let m = self.manifest.clone().unwrap_or_else(Manifest::minimal);
        let p = dir.join(MANIFEST);
        write_atomic(&p, m.to_toml().as_bytes()).map_err(|e| DatasetError::io(&p, e))?;
        for other in FORMATS.iter().filter(|f| f.name() != fmt.name()) {
            let q = dir.join(other.file_name());
            if q.is_file() {
                std::fs::remove_file(&q).map_err(|e| DatasetError::io(&q, e))?;
            }
        }
        Ok(())
    }

    /// Write to `path`: one file when its extension names a format (`.csv`, `.parquet`; no
    /// manifest), otherwise a dataset folder with the data file in `folder_format`
    /// ([`Dataset::save_as`]).
    ///
    /// # Errors
    /// As [`Dataset::write_file`] or [`Dataset::save_as`].
    pub fn write_to(
        &self,
        path: &Path,
        folder_format: &dyn TableFormat,
    ) -> Result<(), DatasetError> {
        if format_of_path(path).is_some() && !path.is_dir() {
            self.write_file(path)
        } else {
            self.save_as(path, folder_format)
        }
    }

    /// Write the rows as one file (no manifest), atomically, in the format its extension
    /// names (`.csv` or `.parquet`).
    ///
    /// # Errors
    /// An unknown extension; a format not in this build; a duplicate row; I/O errors.
    pub fn write_file(&self, path: &Path) -> Result<(), DatasetError> {
        let fmt = format_of_path(path).ok_or_else(|| unknown_format(path))?;
        self.validate()?;
        let bytes = fmt.write(self)?;
        write_atomic(path, &bytes).map_err(|e| DatasetError::io(path, e))
    }

    /// Write the rows as one CSV file (atomically; no manifest).
    ///
    /// # Errors
    /// A duplicate row; I/O errors.
    pub fn write_csv(&self, path: &Path) -> Result<(), DatasetError> {
        self.validate()?;
        let bytes = Csv.write(self)?;
        write_atomic(path, &bytes).map_err(|e| DatasetError::io(path, e))
    }
}

/// The table format a file name's extension names (`.csv`, `.parquet`; case-insensitive).
pub fn format_of_path(path: &Path) -> Option<&'static dyn TableFormat> {
    let name = path
        .file_name()
        .and_then(|n| n.to_str())?
        .to_ascii_lowercase();
    FORMATS
        .iter()
        .copied()
        .find(|f| name.ends_with(&format!(".{}", f.extension())))
}

/// The table format called `name` (`csv`, `parquet`).
pub fn format_named(name: &str) -> Option<&'static dyn TableFormat> {
    FORMATS.iter().copied().find(|f| f.name() == name)
}

fn unknown_format(path: &Path) -> DatasetError {
    DatasetError::invalid(
        ErrorKind::UnknownFormat,
        Location::whole(&path.display().to_string()),
        format!(
            "unknown data file type; give a dataset folder or a file ending in {}",
            FORMATS
                .iter()
                .map(|f| format!(".{}", f.extension()))
                .collect::<Vec<_>>()
                .join(", ")
        ),
    )
}

fn read_with(fmt: &dyn TableFormat, path: &Path) -> Result<Dataset, DatasetError> {
    let bytes = std::fs::read(path).map_err(|e| DatasetError::io(path, e))?;
    fmt.read(&bytes, &path.display().to_string())
}

#[cfg(test)]
mod tests;
