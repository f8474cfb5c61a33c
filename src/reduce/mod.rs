//! Reduction: camera frames of one acquisition RUN → a dataset of reflectance factors
//! (`cuticle reduce RUN --out DATASET`), SPEC §2 and thesis (T26), (T8), (T9), (T5), (T10),
//! (T6), (T28).
//!
//! # The RUN folder (the contract with acquisition)
//!
//! ```text
//! RUN/
//!   run.toml           plan echo and camera/ROI set-up             (RunInfo)
//!   calibration.toml   constants of (T26) and (T5), the file run.toml names  (Calibration)
//!   frames.csv         one row per frame                           (FrameIndex)
//!   frames/…           the frame files, 10-bit CSV or 8-bit BMP    (Frame)
//! ```
//!
//! **`run.toml`** (strict: unknown keys are errors; [`RunInfo`]):
//! ```toml
//! leaf_id = "coffee-01"          # required; becomes the dataset's leaf_id
//! species = "Coffea canephora"   # optional
//! mode = "brf"                   # required: brf | mirror | transmission
//! calibration = "calibration.toml"   # required: a file name inside RUN
//! device = "sim"                 # optional, provenance
//! plan = "thesis-brf.toml"       # optional, provenance
//! seed = 2017                    # optional, provenance
//! [camera]
//! width = 656                    # px
//! height = 494                   # px
//! bit_depth = 10                 # DN bits the calibration refers to: 10 (CSV frames) or 8 (BMP frames)
//! [roi]
//! center_x = 328                 # optional, default width/2 (column, 0-based); `centre_x` accepted
//! center_y = 247                 # optional, default height/2 (row, 0-based from the top); `centre_y` accepted
//! width = 9                      # px
//! height = 9                     # px at nadir; round(height·cos θr) rows at θr, never under min_pixels
//! min_pixels = 45                # optional, default 45 (SPEC §2)
//! ```
//!
//! **`calibration.toml`** (strict; [`Calibration`]). Tables are linear in λ between nodes
//! (exact at a node) and an error outside; gain and α must match exactly.
//! ```toml
//! dark_level_dn = 0.0            # optional B (DN), only for frames without a dark frame of their gain and exposure
//! [[coefficient]]                # one per gain: C(G, λ), W m⁻² sr⁻¹ nm⁻¹ per (DN s⁻¹)
//! gain = 256.0
//! wavelength_nm = [460.0, 550.0, 780.0]
//! c = [0.012, 0.010, 0.011]
//! [polarizer]                    # required if any frame has alpha_deg
//! wavelength_nm = [460.0, 780.0]
//! transmission = [0.40, 0.45]    # T(λ), the film's transmittance for unpolarized light, (0, 1]
//! alpha_deg = [0.0, 45.0, 90.0, 135.0]
//! adjust = [1.0, 1.0, 1.0, 1.0]  # A_adj(α) > 0
//! [white_reference]
//! wavelength_nm = [460.0, 780.0]
//! reflectance = [0.992, 0.995]   # ρ_Ba(λ), (0, 1]
//! ```
//!
//! **`frames.csv`** ([`FrameIndex`], header [`FRAMES_CSV_HEADER`], columns in any order, `#`
//! comments allowed):
//! `frame,kind,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,alpha_deg,gain,exposure_s,file`
//! - `frame`: unique non-negative integer. `kind`: `leaf`, `white` or `dark`.
//! - `leaf`: θi in [0, 90), θr in [0, 90], φ any finite (relative azimuth, 0 = backscatter),
//!   λ > 0 — the **nominal** geometry, identical for the frames of one geometry (grouped to
//!   1e-6). `alpha_deg` ∈ {0, 45, 90, 135} or empty (no polarizer). One geometry has all four
//!   angles, or α = 0 and 90 only, or one frame without polarizer; anything else is an error.
//! - `white`: the BaSO4 plate; θi = the lamp zenith θw in [0, 90) (0 for the L_Ba(0, λ) of
//!   T5; otherwise L_Ba(0, λ) = L_Ba(θw, λ)/cos θw, a Lambertian plate), θr in [0, 90] (the
//!   ROI at that view is used), λ required, α as for leaf frames: per band all four angles
//!   (I by T8), or α = 0 and 90 (I = L0 + L90), or one frame without polarizer. Repeats of a
//!   (λ, α) within one reference block are averaged.
//! - `dark`: per (gain, exposure) used; its angle, band and α cells are ignored (may be
//!   empty). The darks of one (gain, exposure) within a reference block are averaged pixel by
//!   pixel.
//! - **Reference blocks**: maximal runs of consecutive non-leaf rows. References are used
//!   time-locally, to follow lamp and dark drift: a leaf geometry uses the whites of its band
//!   from the latest block before its first frame (else the first block after); a frame uses
//!   the darks of its (gain, exposure) from its own block, else the latest block before it,
//!   else the first after it. A run with one block at the start uses that block throughout.
//! - `gain` > 0 (matches a `[[coefficient]]`), `exposure_s` > 0 (seconds).
//! - `file`: path relative to RUN, under `frames/`, ending `.csv` or `.bmp`; no `..`.
//!   Every listed file must exist and be complete (write it, then list it). A last line
//!   without its newline is a row being written: it is not read, and the notes say so.
//!
//! **Frame files** ([`Frame`]): CSV = `camera.height` lines of `camera.width` comma-separated
//! integers in 0 ..= 2^bit_depth − 1, line 1 = top row; BMP = uncompressed 8-bit grayscale
//! palette or 24-bit gray (R = G = B), requires `bit_depth = 8`. A pixel at the maximum DN is
//! saturated: an error unless [`SaturationPolicy::Skip`].
//!
//! # What the reduction computes
//!
//! 1. Per frame: DN − B pixel by pixel over the ROI (B = the mean dark frame of the frame's
//!    gain and exposure, chosen as above, else `dark_level_dn`), mean and standard error
//!    ([`RoiStats`]).
//! 2. Radiance (T26): L(λ, α) = C(G, λ)/τe · (DN − B) · A_adj(α)/(2T(λ)); without polarizer
//!    L = C/τe · (DN − B).
//! 3. Stokes (T8), Lp and Lup (T9); L_id(θi, λ) = L_Ba(0, λ) cos θi/ρ_Ba(λ) (T5); channels
//!    total = I/L_id, stokes_q, stokes_u, pol = Lp/L_id, unpol = Lup/L_id (T10), and in mirror
//!    mode s = 2·L90/L_id, p = 2·L0/L_id (SPEC §2). Rows of one geometry in different channels
//!    are linear combinations of the same frames: fit an independent subset.
//! 4. σ: first order through every step. The white reference's part is common to all rows
//!    that use one white set (they are correlated; the manifest says so).
//! 5. DHRF (mode brf only, [`dhrf()`]): rows with mode `dhrf`, channels total/pol/unpol.
//! 6. `DATASET/data.csv` (or `data.parquet`, [`reduce_run_to`]) + `DATASET/manifest.toml`,
//!    every method and assumption written to the manifest's provenance notes. [`LiveReducer`]
//!    reduces a run in progress, prefix by prefix, to the same rows. [`stats`] gives the T28 table (`cuticle stats DATASET`).

mod dhrf;
mod frame;
pub mod live;
mod radiometry;
pub(crate) mod run;
mod stats;

pub use dhrf::{dhrf, DhrfOptions, DhrfResult, DhrfValue};
pub use frame::{roi_stats, Dark, Frame, RoiStats};
pub use live::LiveReducer;
pub use radiometry::{polarized_parts, stokes, Meas};
pub use run::{
    Calibration, CameraInfo, FrameIndex, FrameKind, FrameRecord, GainCoefficients,
    PolarizerCalibration, Roi, RoiSpec, RunInfo, RunMode, WhiteReference, FRAMES_CSV_HEADER,
    POLARIZER_ANGLES,
};
pub use stats::{stats, StatsRow, StatsTable};

use crate::data::{
    AzimuthConvention, Dataset, DatasetError, Instrument, Location, Manifest, Mode, Provenance,
    Quantity, Row, Units,
};
use dhrf::DhrfPoint;
use radiometry::PolSet;
use rayon::prelude::*;
use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

/// Name of the run description inside RUN.
pub const RUN_TOML: &str = "run.toml";
/// Name of the frame index inside RUN.
pub const FRAMES_CSV: &str = "frames.csv";

/// Which part of the input failed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ReduceErrorKind {
    /// `run.toml` or `calibration.toml`.
    Config,
    /// `frames.csv`.
    Index,
    /// A frame file's content.
    Frame,
    /// Something a frame needs is absent: a white or dark frame, a calibration entry.
    Missing,
    /// The frames of a geometry do not form a polarizer set, or break the mode's geometry.
    Geometry,
    /// Saturated pixels in an ROI.
    Saturated,
}

/// Errors of the reduction.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReduceError {
    /// Invalid input, located.
    #[error("{loc}: {message}")]
    Invalid {
        /// What failed.
        kind: ReduceErrorKind,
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
    /// Building or writing the dataset failed.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
}

impl ReduceError {
    /// The kind, for an `Invalid` error.
    pub fn kind(&self) -> Option<ReduceErrorKind> {
        match self {
            ReduceError::Invalid { kind, .. } => Some(*kind),
            _ => None,
        }
    }
    /// The location, for an `Invalid` error.
    pub fn location(&self) -> Option<&Location> {
        match self {
            ReduceError::Invalid { loc, .. } => Some(loc),
            _ => None,
        }
    }
}

/// What to do with a leaf frame that has saturated ROI pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum SaturationPolicy {
    /// Stop with an error naming the frame.
    #[default]
    Error,
    /// Leave out every channel of that frame's geometry and list the frames in the summary
    /// and the manifest. A saturated white frame is always an error.
    Skip,
}

/// Reduction settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReduceOptions {
    /// Compute DHRF rows (brf-mode runs).
    pub dhrf: bool,
    /// DHRF quadrature settings.
    pub dhrf_options: DhrfOptions,
    /// Saturated leaf frames.
    pub saturated: SaturationPolicy,
}

impl Default for ReduceOptions {
    fn default() -> Self {
        ReduceOptions {
            dhrf: true,
            dhrf_options: DhrfOptions::default(),
            saturated: SaturationPolicy::Error,
        }
    }
}

/// What a reduction did.
#[derive(Clone, Debug, PartialEq)]
pub struct ReduceSummary {
    /// Frames in the index.
    pub frames: usize,
    /// Leaf frames.
    pub leaf_frames: usize,
    /// White frames.
    pub white_frames: usize,
    /// Dark frames.
    pub dark_frames: usize,
    /// Distinct leaf geometries (θi, θr, φ, λ) written.
    pub geometries: usize,
    /// Distinct bands.
    pub bands: usize,
    /// Rows written (including DHRF rows).
    pub rows: usize,
    /// DHRF rows.
    pub dhrf_rows: usize,
    /// Frames left out for saturation ([`SaturationPolicy::Skip`]), with their geometry's
    /// other frames.
    pub skipped_frames: Vec<u64>,
    /// Methods, assumptions and anything left out, as written to the manifest.
    pub notes: Vec<String>,
    /// Wall time of the reduction, s.
    pub elapsed_s: f64,
}

impl ReduceSummary {
    /// Frames reduced per second of wall time.
    pub fn frames_per_second(&self) -> f64 {
        if self.elapsed_s > 0.0 {
            self.frames as f64 / self.elapsed_s
        } else {
            f64::INFINITY
        }
    }
}

impl fmt::Display for ReduceSummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "reduced {} frames ({} leaf, {} white, {} dark) in {:.2} s ({:.0} frames/s)",
            self.frames,
            self.leaf_frames,
            self.white_frames,
            self.dark_frames,
            self.elapsed_s,
            self.frames_per_second()
        )?;
        writeln!(
            f,
            "{} geometries × {} bands → {} rows ({} DHRF)",
            self.geometries, self.bands, self.rows, self.dhrf_rows
        )?;
        if !self.skipped_frames.is_empty() {
            writeln!(
                f,
                "skipped (saturated): {} frames",
                self.skipped_frames.len()
            )?;
        }
        for n in &self.notes {
            writeln!(f, "note: {n}")?;
        }
        Ok(())
    }
}

fn io_err(path: &Path, source: std::io::Error) -> ReduceError {
    ReduceError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn invalid(kind: ReduceErrorKind, loc: Location, message: impl Into<String>) -> ReduceError {
    ReduceError::Invalid {
        kind,
        loc,
        message: message.into(),
    }
}

/// Reduce the RUN folder `raw_dir` and write `out_dir/data.csv` and `out_dir/manifest.toml`
/// (atomically; `out_dir` is created).
///
/// # Errors
/// Every check of the [module contract](self), located at file:line:column; I/O errors.
pub fn reduce_run(
    raw_dir: &Path,
    out_dir: &Path,
    opts: &ReduceOptions,
) -> Result<ReduceSummary, ReduceError> {
    reduce_run_to(raw_dir, out_dir, opts, &crate::data::Csv)
}

/// [`reduce_run`] writing to `out` by [`Dataset::write_to`]: a plain `.csv`/`.parquet` file
/// (no manifest) when the extension says so, else a dataset folder whose data file is in
/// `folder_format` (`data.csv` or `data.parquet`).
///
/// # Errors
/// As [`reduce_run`]; a format not in this build.
pub fn reduce_run_to(
    raw_dir: &Path,
    out: &Path,
    opts: &ReduceOptions,
    folder_format: &dyn crate::data::TableFormat,
) -> Result<ReduceSummary, ReduceError> {
    reduce_run_with_progress(raw_dir, out, opts, folder_format, None)
}

/// Called with (frames read, frames of the run) as the frame files are read, from the worker
/// threads (in no particular order of calls; `done` counts up to `total`), so that a long
/// reduction can show a progress bar. It must be cheap: throttle any drawing.
pub type ReduceProgress<'a> = &'a (dyn Fn(usize, usize) + Sync);

/// [`reduce_run_to`] reporting progress to `progress` (see [`ReduceProgress`]).
///
/// # Errors
/// As [`reduce_run_to`].
pub fn reduce_run_with_progress(
    raw_dir: &Path,
    out: &Path,
    opts: &ReduceOptions,
    folder_format: &dyn crate::data::TableFormat,
    progress: Option<ReduceProgress<'_>>,
) -> Result<ReduceSummary, ReduceError> {
    let t0 = std::time::Instant::now();
    let (ds, mut summary) = reduce_impl(raw_dir, opts, None, None, progress)?;
    ds.write_to(out, folder_format)?;
    summary.elapsed_s = t0.elapsed().as_secs_f64();
    Ok(summary)
}

/// Key of a nominal value, to 1e-6.
fn q6(x: f64) -> i64 {
    (x * 1e6).round() as i64
}

/// One white (λ) band: I_Ba and its σ.
struct White {
    i: f64,
    sigma: f64,
    rho: f64,
}

/// Reduce a RUN folder to a [`Dataset`] (with its manifest) without writing it, e.g. to refit
/// while data arrive.
///
/// # Errors
/// As [`reduce_run`].
pub fn reduce_to_dataset(
    raw_dir: &Path,
    opts: &ReduceOptions,
) -> Result<(Dataset, ReduceSummary), ReduceError> {
    reduce_impl(raw_dir, opts, None, None, None)
}

/// A dark epoch's identity: the reference block (first and last record) and (gain, exposure)
/// bits. A closed block's mean dark never changes as a run grows.
type DarkId = ((usize, usize), (u64, u64));

/// Frame statistics kept between reductions of a growing RUN folder ([`live`]): the ROI
/// statistics of each frame under the dark it used, and each dark epoch's mean. Entries are
/// keyed by everything they depend on, so a reuse gives bit-identical numbers.
#[derive(Clone, Debug, Default)]
pub struct ReduceCache {
    stats: HashMap<(usize, String, Option<DarkId>), RoiStats>,
    darks: HashMap<DarkId, Vec<f64>>,
}

impl ReduceCache {
    /// Frames whose ROI statistics are kept.
    pub fn frames(&self) -> usize {
        self.stats.len()
    }
}

/// The reduction of [`reduce_to_dataset`]; `limit` = reduce only the first `limit` frames
/// (a prefix of a run in progress: no DHRF); `cache` = reuse and keep frame statistics;
/// `progress` = told (frames read, frames) as frame files are read.
pub(crate) fn reduce_impl(
    raw_dir: &Path,
    opts: &ReduceOptions,
    limit: Option<usize>,
    mut cache: Option<&mut ReduceCache>,
    progress: Option<ReduceProgress<'_>>,
) -> Result<(Dataset, ReduceSummary), ReduceError> {
    let t0 = std::time::Instant::now();
    let read_text = |p: &Path| -> Result<String, ReduceError> {
        let bytes = std::fs::read(p).map_err(|e| io_err(p, e))?;
        Ok(crate::data::csv::utf8(&bytes, &p.display().to_string())?.to_string())
    };
    let run_path = raw_dir.join(RUN_TOML);
    let run_src = run_path.display().to_string();
    let run_text = read_text(&run_path)?;
    let run = RunInfo::parse(&run_text, &run_src)?;
    if run.calibration.is_empty()
        || run.calibration.contains('/')
        || run.calibration.contains('\\')
        || run.calibration.starts_with('.')
    {
        return Err(invalid(
            ReduceErrorKind::Config,
            run::key_location(&run_text, &run_src, None, 0, "calibration"),
            format!(
                "calibration = `{}` must be a file name inside the RUN folder",
                run.calibration
            ),
        ));
    }
    let cal_path = raw_dir.join(&run.calibration);
    let cal = Calibration::parse(&read_text(&cal_path)?, &cal_path.display().to_string())?;
    let idx_path = raw_dir.join(FRAMES_CSV);
    let mut index = FrameIndex::parse(&read_text(&idx_path)?, &idx_path.display().to_string())?;
    if let Some(n) = limit {
        index.records.truncate(n);
        index.lines.truncate(n);
    }
    let recs = &index.records;
    let bit_depth = run.camera.bit_depth;

    // Pre-checks located in frames.csv: formats, calibration entries.
    let mut factor = vec![0.0; recs.len()];
    for (i, r) in recs.iter().enumerate() {
        if r.file.to_ascii_lowercase().ends_with(".bmp") && bit_depth != 8 {
            return Err(invalid(
                ReduceErrorKind::Index,
                index.location(i, 9),
                format!(
                    "`{}` is an 8-bit BMP frame but run.toml says camera.bit_depth = {bit_depth}; \
                     a run's frames and calibration share one DN scale",
                    r.file
                ),
            ));
        }
        if r.kind == FrameKind::Dark {
            continue;
        }
        let wl = r.wavelength_nm.unwrap_or(0.0);
        let c = cal.coefficient_at(r.gain, wl).map_err(|m| {
            invalid(
                ReduceErrorKind::Missing,
                index.location(i, 7),
                format!("frame {}: {m}", r.frame),
            )
        })?;
        let p = match r.alpha_deg {
            Some(a) => cal.polarizer_factor(a, wl).map_err(|m| {
                invalid(
                    ReduceErrorKind::Missing,
                    index.location(i, 6),
                    format!("frame {}: {m}", r.frame),
                )
            })?,
            None => 1.0,
        };
        factor[i] = c / r.exposure_s * p;
        if r.kind == FrameKind::White {
            cal.white_reflectance(wl).map_err(|m| {
                invalid(
                    ReduceErrorKind::Missing,
                    index.location(i, 5),
                    format!("frame {}: {m}", r.frame),
                )
            })?;
        }
    }

    let load = |i: usize| -> Result<Frame, ReduceError> {
        let r = &recs[i];
        let path = raw_dir.join(&r.file);
        let bytes = std::fs::read(&path).map_err(|e| io_err(&path, e))?;
        let src = path.display().to_string();
        if r.file.to_ascii_lowercase().ends_with(".bmp") {
            Frame::parse_bmp(&bytes, &src, run.camera.width, run.camera.height)
        } else {
            Frame::parse_csv(&bytes, &src, run.camera.width, run.camera.height, bit_depth)
        }
    };

    // Reference blocks: maximal runs of consecutive non-leaf frames (darks and whites taken
    // together between leaf scans). References are used time-locally (lamp and dark drift).
    let n_rec = recs.len();
    let mut blocks: Vec<(usize, usize)> = Vec::new();
    let mut block_of = vec![usize::MAX; n_rec];
    for (i, r) in recs.iter().enumerate() {
        if r.kind != FrameKind::Leaf {
            match blocks.last_mut() {
                Some(b) if b.1 + 1 == i => b.1 = i,
                _ => blocks.push((i, i)),
            }
            block_of[i] = blocks.len() - 1;
        }
    }
    // The block to use for frame `i` among `cands` (sorted block ids): its own block, else the
    // latest block before it, else the first after it.
    let pick = |cands: &[usize], i: usize| -> Option<usize> {
        if cands.contains(&block_of[i]) {
            return Some(block_of[i]);
        }
        cands
            .iter()
            .rev()
            .find(|&&c| blocks[c].1 < i)
            .or_else(|| cands.iter().find(|&&c| blocks[c].0 > i))
            .copied()
    };
    // Every ROI lies inside the nadir ROI (same centre and width, height ≤ the nadir height).
    let roi_box = run.roi_at(0.0).ok_or_else(|| {
        invalid(
            ReduceErrorKind::Config,
            Location::whole(&run_src),
            "the nadir ROI leaves the frame",
        )
    })?;

    // Dark epochs: the dark frames of one block and one (gain, exposure), averaged pixel by
    // pixel over the ROI box.
    type DKey = (u64, u64);
    let dkey = |r: &FrameRecord| (r.gain.to_bits(), r.exposure_s.to_bits());
    let mut dark_epochs: HashMap<(usize, DKey), Vec<usize>> = HashMap::new();
    let mut dark_blocks: HashMap<DKey, Vec<usize>> = HashMap::new();
    for (i, r) in recs.iter().enumerate() {
        if r.kind == FrameKind::Dark {
            let e = dark_epochs.entry((block_of[i], dkey(r))).or_default();
            if e.is_empty() {
                dark_blocks.entry(dkey(r)).or_default().push(block_of[i]);
            }
            e.push(i);
        }
    }
    let mut epoch_keys: Vec<(usize, DKey)> = dark_epochs.keys().copied().collect();
    epoch_keys.sort_unstable();
    let dark_id = |k: &(usize, DKey)| -> DarkId { (blocks[k.0], k.1) };
    let shared = cache.as_deref();
    let read = std::sync::atomic::AtomicUsize::new(0);
    let tick = |n: usize| {
        if let Some(p) = progress {
            let done = read.fetch_add(n, std::sync::atomic::Ordering::Relaxed) + n;
            p(done, n_rec);
        }
    };
    let dark_data: Vec<Result<Vec<f64>, ReduceError>> = epoch_keys
        .par_iter()
        .map(|k| {
            let list = &dark_epochs[k];
            if let Some(d) = shared.and_then(|c| c.darks.get(&dark_id(k))) {
                tick(list.len());
                return Ok(d.clone());
            }
            let mut acc = vec![0.0; roi_box.pixels()];
            for &i in list {
                tick(1);
                let f = load(i)?;
                for y in 0..roi_box.height {
                    for x in 0..roi_box.width {
                        acc[y * roi_box.width + x] +=
                            f64::from(f.get(roi_box.x0 + x, roi_box.y0 + y));
                    }
                }
            }
            let n = list.len() as f64;
            acc.iter_mut().for_each(|a| *a /= n);
            Ok(acc)
        })
        .collect();
    let mut darks: HashMap<(usize, DKey), Vec<f64>> = HashMap::new();
    for (k, d) in epoch_keys.iter().zip(dark_data) {
        let d = d?;
        if let Some(c) = cache.as_deref_mut() {
            c.darks.entry(dark_id(k)).or_insert_with(|| d.clone());
        }
        darks.insert(*k, d);
    }

    // Which dark each frame uses (located errors before the heavy work).
    let mut dark_of: Vec<Option<(usize, DKey)>> = vec![None; n_rec];
    let mut used_level = 0usize;
    for (i, r) in recs.iter().enumerate() {
        if r.kind == FrameKind::Dark {
            continue;
        }
        match dark_blocks.get(&dkey(r)).and_then(|c| pick(c, i)) {
            Some(b) => dark_of[i] = Some((b, dkey(r))),
            None if cal.dark_level_dn.is_some() => used_level += 1,
            None => {
                return Err(invalid(
                    ReduceErrorKind::Missing,
                    index.location(i, 8),
                    format!(
                        "frame {}: no dark frame with gain {} and exposure_s {}, and calibration.toml has no \
                         dark_level_dn; record a dark frame per (gain, exposure) or give B",
                        r.frame, r.gain, r.exposure_s
                    ),
                ))
            }
        }
    }

    // ROI statistics of every leaf and white frame, in parallel; errors in index order.
    let work: Vec<usize> = (0..n_rec)
        .filter(|&i| recs[i].kind != FrameKind::Dark)
        .collect();
    let stat_key = |i: usize| (i, recs[i].file.clone(), dark_of[i].map(|k| dark_id(&k)));
    let shared = cache.as_deref();
    let stats_res: Vec<Result<RoiStats, ReduceError>> = work
        .par_iter()
        .map(|&i| {
            tick(1);
            if let Some(s) = shared.and_then(|c| c.stats.get(&stat_key(i))) {
                return Ok(*s);
            }
            let r = &recs[i];
            let tr = r.theta_r_deg.unwrap_or(0.0);
            let roi = run.roi_at(tr).ok_or_else(|| {
                invalid(
                    ReduceErrorKind::Config,
                    index.location(i, 3),
                    format!("the ROI at θr = {tr}° leaves the frame"),
                )
            })?;
            let f = load(i)?;
            let dark = match dark_of[i].and_then(|k| darks.get(&k)) {
                Some(d) => Dark::Region {
                    values: d,
                    region: roi_box,
                },
                None => Dark::Level(cal.dark_level_dn.unwrap_or(0.0)),
            };
            Ok(roi_stats(&f, &roi, dark))
        })
        .collect();
    let mut fstats: Vec<Option<RoiStats>> = vec![None; n_rec];
    for (&i, s) in work.iter().zip(stats_res) {
        let s = s?;
        if let Some(c) = cache.as_deref_mut() {
            c.stats.entry(stat_key(i)).or_insert(s);
        }
        fstats[i] = Some(s);
    }
    let radiance = |i: usize| -> Meas {
        let s = fstats[i].unwrap_or(RoiStats {
            mean: f64::NAN,
            sem: f64::NAN,
            n: 0,
            saturated: 0,
        });
        Meas {
            value: factor[i] * s.mean,
            sigma: factor[i] * s.sem,
        }
    };

    // Saturation.
    let mut saturated_frames: std::collections::HashSet<usize> = std::collections::HashSet::new();
    for &i in &work {
        let s = fstats[i].map_or(0, |s| s.saturated);
        if s > 0 {
            let r = &recs[i];
            if r.kind == FrameKind::White || opts.saturated == SaturationPolicy::Error {
                return Err(invalid(
                    ReduceErrorKind::Saturated,
                    index.location(i, 9),
                    format!(
                        "frame {} ({}): {s} ROI pixels at the maximum DN (saturated); lower the exposure or gain{}",
                        r.frame,
                        r.file,
                        if r.kind == FrameKind::White { "" } else { ", or skip saturated geometries" }
                    ),
                ));
            }
            saturated_frames.insert(i);
        }
    }

    // White references: per block and band, L_Ba(0, λ) = I/cos θw of the plate, I from the
    // four angles (T8), from α = 0 and 90 (I = L0 + L90), or from one frame without polarizer;
    // repeats of a (λ, α) in one block are averaged.
    let mut white_sets: HashMap<(usize, i64), HashMap<Option<i64>, Vec<usize>>> = HashMap::new();
    let mut white_blocks: HashMap<i64, Vec<usize>> = HashMap::new();
    let mut white_order: Vec<(usize, i64)> = Vec::new();
    for (i, r) in recs.iter().enumerate() {
        if r.kind == FrameKind::White {
            let k = (block_of[i], q6(r.wavelength_nm.unwrap_or(0.0)));
            if !white_sets.contains_key(&k) {
                white_order.push(k);
                white_blocks.entry(k.1).or_default().push(k.0);
            }
            white_sets
                .entry(k)
                .or_default()
                .entry(r.alpha_deg.map(q6))
                .or_default()
                .push(i);
        }
    }
    let mut whites: HashMap<(usize, i64), White> = HashMap::new();
    let mut white_repeats = 0usize;
    for k in &white_order {
        let by_alpha = &white_sets[k];
        let first = by_alpha.values().flatten().copied().min().unwrap_or(0);
        // Radiance of the plate normalized to θw = 0 (Lambertian plate: L_Ba ∝ cos θw).
        let avg = |list: &Vec<usize>| {
            let n = list.len() as f64;
            let m = |i: usize| {
                let c = recs[i].theta_i_deg.unwrap_or(0.0).to_radians().cos();
                let l = radiance(i);
                (l.value / c, l.sigma / c)
            };
            let v = list.iter().map(|&i| m(i).0).sum::<f64>() / n;
            let s = list.iter().map(|&i| m(i).1.powi(2)).sum::<f64>().sqrt() / n;
            Meas { value: v, sigma: s }
        };
        white_repeats += by_alpha.values().map(|l| l.len() - 1).sum::<usize>();
        let get = |a: f64| by_alpha.get(&Some(q6(a))).map(avg);
        let m = match (
            get(0.0),
            get(45.0),
            get(90.0),
            get(135.0),
            by_alpha.get(&None).map(avg),
        ) {
            (Some(a), Some(b), Some(c), Some(d), _) => Meas {
                value: (a.value + b.value + c.value + d.value) / 2.0,
                sigma: (a.sigma.powi(2) + b.sigma.powi(2) + c.sigma.powi(2) + d.sigma.powi(2))
                    .sqrt()
                    / 2.0,
            },
            (_, _, _, _, Some(u)) => u,
            (Some(a), _, Some(c), _, None) => Meas {
                value: a.value + c.value,
                sigma: a.sigma.hypot(c.sigma),
            },
            _ => {
                let mut have: Vec<f64> =
                    by_alpha.keys().flatten().map(|&a| a as f64 / 1e6).collect();
                have.sort_by(f64::total_cmp);
                return Err(invalid(
                    ReduceErrorKind::Missing,
                    index.location(first, 6),
                    format!(
                        "white frames at λ = {} nm have α = {have:?}; the reference needs α = 0, 45, 90, 135 \
                         (I by T8), or 0 and 90 (I = L0 + L90), or one frame without polarizer",
                        k.1 as f64 / 1e6
                    ),
                ));
            }
        };
        if m.value.is_nan() || m.value <= 0.0 {
            return Err(invalid(
                ReduceErrorKind::Missing,
                index.location(first, 9),
                format!(
                    "white reference radiance at λ = {} nm is {} (DN − B ≤ 0): check the white frames and the dark level",
                    k.1 as f64 / 1e6,
                    m.value
                ),
            ));
        }
        let rho = cal.white_reflectance(k.1 as f64 / 1e6).unwrap_or(1.0);
        whites.insert(
            *k,
            White {
                i: m.value,
                sigma: m.sigma,
                rho,
            },
        );
    }

    // Leaf geometries.
    type GKey = (i64, i64, i64, i64);
    let mut groups: HashMap<GKey, Vec<usize>> = HashMap::new();
    for (i, r) in recs.iter().enumerate() {
        if r.kind == FrameKind::Leaf {
            let k = (
                q6(r.theta_i_deg.unwrap_or(0.0)),
                q6(r.theta_r_deg.unwrap_or(0.0)),
                q6(r.phi_deg.unwrap_or(0.0)),
                q6(r.wavelength_nm.unwrap_or(0.0)),
            );
            groups.entry(k).or_default().push(i);
        }
    }
    let mut keys: Vec<GKey> = groups.keys().copied().collect();
    // Rows sorted by θi, λ, φ, θr.
    keys.sort_by_key(|k| (k.0, k.3, k.2, k.1));
    let mode = match run.mode {
        RunMode::Brf => Mode::Brf,
        RunMode::Mirror => Mode::Mirror,
        RunMode::Transmission => Mode::Transmission,
    };
    let mut ds = Dataset::new(Quantity::Brf);
    let mut dpts: Vec<DhrfPoint> = Vec::new();
    let mut skipped: Vec<u64> = Vec::new();
    let mut geometries = 0usize;
    let mut rel_range = (f64::INFINITY, 0.0f64);
    for k in &keys {
        let list = &groups[k];
        let first = list[0];
        let r0 = &recs[first];
        if list.iter().any(|i| saturated_frames.contains(i)) {
            skipped.extend(list.iter().map(|&i| recs[i].frame));
            continue;
        }
        let (ti, tr, phi, wl) = (
            r0.theta_i_deg.unwrap_or(0.0),
            r0.theta_r_deg.unwrap_or(0.0),
            r0.phi_deg.unwrap_or(0.0),
            r0.wavelength_nm.unwrap_or(0.0),
        );
        if run.mode == RunMode::Mirror && ((ti - tr).abs() > 1e-6 || (phi - 180.0).abs() > 1e-6) {
            return Err(invalid(
                ReduceErrorKind::Geometry,
                index.location(first, 2),
                format!("frame {}: a mirror-mode run needs θi = θr and φ = 180°, got θi = {ti}, θr = {tr}, φ = {phi}", r0.frame),
            ));
        }
        // The polarizer set.
        let mut by_alpha: Vec<(Option<f64>, usize)> = Vec::new();
        for &i in list {
            let a = recs[i].alpha_deg;
            if let Some(&(_, j)) = by_alpha.iter().find(|(b, _)| *b == a) {
                return Err(invalid(
                    ReduceErrorKind::Geometry,
                    index.location(i, 0),
                    format!(
                        "frame {} repeats frame {} (same geometry θi = {ti}, θr = {tr}, φ = {phi}, λ = {wl} nm, α = {}); \
                         keep one frame per geometry and polarizer angle",
                        recs[i].frame,
                        recs[j].frame,
                        a.map_or("none".into(), |a| a.to_string())
                    ),
                ));
            }
            by_alpha.push((a, i));
        }
        let get = |a: f64| {
            by_alpha
                .iter()
                .find(|(b, _)| *b == Some(a))
                .map(|&(_, i)| radiance(i))
        };
        let set = if by_alpha.len() == 1 && by_alpha[0].0.is_none() {
            PolSet::Unpolarized(radiance(by_alpha[0].1))
        } else if by_alpha.iter().any(|(a, _)| a.is_none()) {
            return Err(invalid(
                ReduceErrorKind::Geometry,
                index.location(first, 6),
                format!("geometry θi = {ti}, θr = {tr}, φ = {phi}, λ = {wl} nm mixes frames with and without polarizer"),
            ));
        } else {
            match (by_alpha.len(), get(0.0), get(45.0), get(90.0), get(135.0)) {
                (4, Some(a), Some(b), Some(c), Some(d)) => PolSet::Full([a, b, c, d]),
                (2, Some(a), None, Some(c), None) => PolSet::Pair([a, c]),
                _ => {
                    let mut have: Vec<f64> = by_alpha.iter().filter_map(|(a, _)| *a).collect();
                    have.sort_by(f64::total_cmp);
                    return Err(invalid(
                        ReduceErrorKind::Geometry,
                        index.location(first, 6),
                        format!(
                            "geometry θi = {ti}, θr = {tr}, φ = {phi}, λ = {wl} nm has α = {have:?}; \
                             need 0, 45, 90, 135 (T8), or 0 and 90 (s and p), or one frame without polarizer"
                        ),
                    ));
                }
            }
        };
        let i0 = list.iter().copied().min().unwrap_or(first);
        let w = white_blocks
            .get(&k.3)
            .and_then(|c| pick(c, i0))
            .and_then(|b| whites.get(&(b, k.3)));
        let Some(w) = w else {
            return Err(invalid(
                ReduceErrorKind::Missing,
                index.location(first, 5),
                format!(
                    "frame {}: no white reference frame at λ = {wl} nm (L_Ba(0, λ) of T5)",
                    r0.frame
                ),
            ));
        };
        let l_id = w.i * ti.to_radians().cos() / w.rho;
        let rel = w.sigma / w.i;
        rel_range = (rel_range.0.min(rel), rel_range.1.max(rel));
        for cv in radiometry::channels(&set, l_id, run.mode == RunMode::Mirror) {
            let sigma = cv.sigma_meas.hypot(cv.value * rel);
            ds.push(Row {
                leaf_id: &run.leaf_id,
                theta_i_deg: ti,
                theta_r_deg: tr,
                phi_deg: phi,
                wavelength_nm: wl,
                channel: cv.channel,
                value: cv.value,
                sigma,
                mode: Some(mode),
            })?;
            if run.mode == RunMode::Brf
                && matches!(
                    cv.channel,
                    crate::data::Channel::Total
                        | crate::data::Channel::Pol
                        | crate::data::Channel::Unpol
                )
            {
                dpts.push(DhrfPoint {
                    leaf: 0,
                    theta_i_deg: ti,
                    theta_r_deg: tr,
                    phi_deg: phi,
                    wavelength_nm: wl,
                    channel: cv.channel,
                    value: cv.value,
                    sigma_meas: cv.sigma_meas,
                    rel_common: rel,
                });
            }
        }
        geometries += 1;
    }

    // Notes: every method and assumption, for the manifest.
    let (cx, cy) = run.center();
    let mut notes = vec![
        format!(
            "radiance (T26): L = C(G,λ)/τe·(DN − B)·A_adj(α)/(2T(λ)); B = pixel-by-pixel mean of the dark frames of the \
             same gain and exposure in the frame's own reference block, else the latest block before it, else the first \
             after it ({} dark epochs){}",
            dark_epochs.len(),
            if used_level > 0 {
                format!("; {used_level} frames had no such dark frame and used dark_level_dn = {}", cal.dark_level_dn.unwrap_or(0.0))
            } else {
                String::new()
            }
        ),
        format!(
            "ROI: {} × {} px at nadir centred on column {cx}, row {cy}; at view zenith θr the height is round({}·cos θr) \
             rows but at least ⌈{}/{}⌉ (fixed leaf area, the pixel footprint grows as 1/cos θr); value = ROI mean, \
             σ = standard error of the mean with a 1/√12 DN quantization floor",
            run.roi.width, run.roi.height, run.roi.height, run.roi.min_pixels, run.roi.width
        ),
        "Stokes (T8): I = (L0 + L45 + L90 + L135)/2, Q = L0 − L90, U = L45 − L135 (α from the camera vertical; \
         α = 0 passes p); pol = √(Q² + U²)/L_id, unpol = I/L_id − pol (T9, T10); s = 2·L90/L_id, p = 2·L0/L_id \
         (mirror mode, SPEC §2); pol is biased upward at low signal — fit stokes_q/stokes_u where noise matters"
            .to_string(),
        format!(
            "reference (T5): L_id(θi, λ) = L_Ba(0, λ)·cos θi/ρ_Ba(λ); L_Ba(0, λ) = I/cos θw of the BaSO4 frames \
             (I by T8, or L0 + L90, or the unpolarized frame; θw the plate's lamp zenith) of the latest reference \
             block before each geometry, else the first after it ({} white sets of (block, band))",
            whites.len()
        ),
        format!(
            "σ: first-order propagation of the ROI standard errors and of the white reference; the white part \
             (relative {:.3e} to {:.3e}) is shared by all rows that use one white set, so those rows are correlated \
             (DHRF σ treats it as shared by the whole integral, a conservative bound); rows of one \
             geometry in different channels derive from the same frames (fit an independent subset)",
            if rel_range.0.is_finite() { rel_range.0 } else { 0.0 },
            rel_range.1
        ),
    ];
    if run.roi.min_pixels < 45 {
        notes.push(format!(
            "ROI min_pixels = {} is below the 45 px of SPEC §2",
            run.roi.min_pixels
        ));
    }
    if white_repeats > 0 {
        notes.push(format!(
            "{white_repeats} repeated white frames were averaged with their (block, λ, α)"
        ));
    }
    if !skipped.is_empty() {
        notes.push(format!(
            "{} frames left out: their geometry had saturated ROI pixels (frames {})",
            skipped.len(),
            skipped
                .iter()
                .map(u64::to_string)
                .collect::<Vec<_>>()
                .join(" ")
        ));
    }
    if let Some(l) = index.unterminated_line {
        notes.push(format!(
            "{FRAMES_CSV} line {l} has no newline (a row being written by a run in progress) and was not read"
        ));
    }
    if let Some(s) = run.seed {
        notes.push(format!("simulator seed {s}"));
    }

    // DHRF.
    let mut dhrf_rows = 0;
    if run.mode == RunMode::Brf && opts.dhrf && limit.is_none() && !dpts.is_empty() {
        let res = dhrf::dhrf_points(
            &dpts,
            std::slice::from_ref(&run.leaf_id),
            &opts.dhrf_options,
        );
        for v in &res.values {
            ds.push(Row {
                leaf_id: &run.leaf_id,
                theta_i_deg: v.theta_i_deg,
                theta_r_deg: 0.0,
                phi_deg: 0.0,
                wavelength_nm: v.wavelength_nm,
                channel: v.channel,
                value: v.value,
                sigma: v.sigma,
                mode: Some(Mode::Dhrf),
            })?;
            dhrf_rows += 1;
        }
        if !res.values.is_empty() {
            let fmin = res
                .values
                .iter()
                .map(|v| v.constant_factor)
                .fold(f64::INFINITY, f64::min);
            let fmax = res
                .values
                .iter()
                .map(|v| v.constant_factor)
                .fold(0.0, f64::max);
            let tmax = res
                .values
                .iter()
                .map(|v| v.max_theta_r_deg)
                .fold(0.0, f64::max);
            let mirrored = res.values.iter().any(|v| v.mirrored);
            notes.push(format!(
                "DHRF (T6), rows with mode dhrf (theta_r_deg and phi_deg 0, meaningless): trapezoid in θr over the \
                 measured views, integrand BRF·cos θr·sin θr linear from the last view (up to {tmax}°) to 0 at 90°; {}; \
                 quadrature value for a constant BRF of 1: {fmin:.6}{}",
                if mirrored {
                    "azimuths φ ∈ [0°, 180°] mirrored to 360° − φ (isotropic leaf assumed) and 0°–10° filled from the \
                     nearest measured azimuth (periodic trapezoid)"
                } else {
                    "azimuths not mirrored (scan beyond 180°), periodic trapezoid"
                },
                if fmax > fmin { format!(" to {fmax:.6}") } else { String::new() }
            ));
        }
        notes.extend(res.skipped);
    }

    ds.validate()?;
    let manifest = Manifest {
        species: run.species.clone(),
        description: Some(format!(
            "{} run of leaf {}",
            match run.mode {
                RunMode::Brf => "BRF",
                RunMode::Mirror => "mirror-mode",
                RunMode::Transmission => "transmission",
            },
            run.leaf_id
        )),
        azimuth_convention: AzimuthConvention::RelativeBackscatterZero,
        units: Units {
            angle: crate::data::AngleUnit::Deg,
            wavelength: crate::data::WavelengthUnit::Nm,
        },
        instrument: Some(Instrument {
            name: "LCTF spectro-polarimetric goniometer (SPEC §10)".into(),
            camera: Some(format!(
                "{} × {} px, {}-bit DN",
                run.camera.width, run.camera.height, run.camera.bit_depth
            )),
            polarizer: Some(
                "rotating linear polarizer, α = 0/45/90/135° from the camera vertical".into(),
            ),
            light: None,
            goniometer: None,
        }),
        provenance: Some(Provenance {
            source: "cuticle reduce".into(),
            software: Some(format!("cuticle {}", env!("CARGO_PKG_VERSION"))),
            raw: Some(raw_dir.display().to_string()),
            device: run.device.clone(),
            plan: run.plan.clone(),
            license: None,
            notes: notes.clone(),
        }),
    };
    ds.set_manifest(Some(manifest));
    let count = |k: FrameKind| recs.iter().filter(|r| r.kind == k).count();
    let summary = ReduceSummary {
        frames: recs.len(),
        leaf_frames: count(FrameKind::Leaf),
        white_frames: count(FrameKind::White),
        dark_frames: count(FrameKind::Dark),
        geometries,
        bands: ds.bands().len(),
        rows: ds.len(),
        dhrf_rows,
        skipped_frames: skipped,
        notes,
        elapsed_s: t0.elapsed().as_secs_f64(),
    };
    Ok((ds, summary))
}

#[cfg(test)]
mod tests;
