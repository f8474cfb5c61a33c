//! The text files of a RUN folder: `run.toml` ([`RunInfo`]), `calibration.toml`
//! ([`Calibration`]) and `frames.csv` ([`FrameIndex`]). Each has a parser that checks every
//! value (errors at `file:line:column`) and a writer whose output the parser accepts, so an
//! acquisition program can write them with these types.

use super::{ReduceError, ReduceErrorKind};
use crate::data::csv::{check_count, map_header, parse_num, records, Record};
use crate::data::{normalize_phi_deg, DatasetError, Location};
use serde::{Deserialize, Serialize};
use std::fmt::Write as _;

/// The polarizer angles of (T8), degrees.
pub const POLARIZER_ANGLES: [f64; 4] = [0.0, 45.0, 90.0, 135.0];

/// Instrument mode of a run (plan echo).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunMode {
    /// Hemispherical BRF scan.
    Brf,
    /// Mirror mode, θi = θr, φ = 180°.
    Mirror,
    /// Transmission through the leaf.
    Transmission,
}

/// `[camera]` of `run.toml`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraInfo {
    /// Frame width, px (LCTF camera: 656).
    pub width: usize,
    /// Frame height, px (LCTF camera: 494).
    pub height: usize,
    /// Bits per DN of the frames the calibration refers to: 10 for the camera's CSV frames,
    /// 8 for its BMP frames (BMP frames need 8).
    pub bit_depth: u32,
}

/// `[roi]` of `run.toml`: the rectangle averaged on the leaf spot.
///
/// The ROI covers a fixed leaf area: each pixel's ground footprint grows as 1/cos θr (SPEC
/// §10), so at view zenith θr the ROI is `width` × max(round(`height`·cos θr),
/// ⌈`min_pixels`/`width`⌉) pixels (9 × 9 at nadir, 9 × 6 at 48°, never under `min_pixels`).
/// White frames (nadir) use `width` × `height`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RoiSpec {
    /// Column of the leaf spot's centre, 0-based (default: `camera.width / 2`; `centre_x`
    /// is accepted too).
    #[serde(default, alias = "centre_x", skip_serializing_if = "Option::is_none")]
    pub center_x: Option<usize>,
    /// Row of the leaf spot's centre, 0-based from the top (default: `camera.height / 2`).
    #[serde(default, alias = "centre_y", skip_serializing_if = "Option::is_none")]
    pub center_y: Option<usize>,
    /// Width, px.
    pub width: usize,
    /// Height at nadir, px.
    pub height: usize,
    /// Fewest pixels averaged (SPEC §2: 45).
    #[serde(default = "default_min_pixels")]
    pub min_pixels: usize,
}

fn default_min_pixels() -> usize {
    45
}

/// A pixel rectangle: columns `x0 .. x0 + width`, rows `y0 .. y0 + height` (row 0 = top).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Roi {
    /// First column.
    pub x0: usize,
    /// First row.
    pub y0: usize,
    /// Columns.
    pub width: usize,
    /// Rows.
    pub height: usize,
}

impl Roi {
    /// Pixels inside.
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }
}

/// `run.toml`: the plan echo and the camera/ROI set-up of one run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunInfo {
    /// Sample name (becomes `leaf_id`).
    pub leaf_id: String,
    /// Species.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub species: Option<String>,
    /// Instrument mode.
    pub mode: RunMode,
    /// Calibration file name, relative to the RUN folder (normally `calibration.toml`).
    pub calibration: String,
    /// Acquisition device (`sim`, a port name), for provenance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub device: Option<String>,
    /// Scan plan file or name, for provenance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plan: Option<String>,
    /// Simulator seed, for provenance.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Camera.
    pub camera: CameraInfo,
    /// Region of interest.
    pub roi: RoiSpec,
}

/// Location of `key` in TOML `text`: inside the `occurrence`-th (0-based) `[table]` /
/// `[[table]]`, or at top level for `table = None`. Falls back to the whole file.
pub(crate) fn key_location(
    text: &str,
    source: &str,
    table: Option<&str>,
    occurrence: usize,
    key: &str,
) -> Location {
    let mut current: Option<String> = None;
    let mut seen: usize = 0;
    for (i, line) in text.lines().enumerate() {
        let t = line.trim_start();
        if t.starts_with('[') {
            let name = t
                .trim_end()
                .trim_start_matches('[')
                .trim_end_matches(']')
                .trim();
            let name = name.split(']').next().unwrap_or(name).trim().to_string();
            if Some(name.as_str()) == table {
                seen += 1;
            }
            current = Some(name);
            continue;
        }
        let in_table = match (table, &current) {
            (None, None) => true,
            (Some(t0), Some(c)) => t0 == c && seen == occurrence + 1,
            _ => false,
        };
        if in_table {
            if let Some(rest) = t.strip_prefix(key) {
                if rest.trim_start().starts_with('=') {
                    let col = line.len() - t.len() + 1;
                    return Location::at(source, i + 1, col);
                }
            }
        }
    }
    Location::whole(source)
}

fn config_err(loc: Location, message: String) -> ReduceError {
    ReduceError::Invalid {
        kind: ReduceErrorKind::Config,
        loc,
        message,
    }
}

fn toml_parse<T: for<'de> Deserialize<'de>>(
    text: &str,
    source: &str,
    what: &str,
) -> Result<T, ReduceError> {
    toml::from_str::<T>(text).map_err(|e| {
        let d = crate::data::manifest::toml_error(&e, text, source, what);
        match d {
            DatasetError::Invalid { loc, message, .. } => config_err(loc, message),
            other => ReduceError::Dataset(other),
        }
    })
}

impl RunInfo {
    /// Parse and check `run.toml`.
    ///
    /// # Errors
    /// Unknown keys, missing keys, wrong types; a leaf id the dataset cannot hold; camera
    /// sizes of 0; `bit_depth` outside 1–16; an ROI under `min_pixels` (or under 2 pixels) or
    /// outside the frame.
    pub fn parse(text: &str, source: &str) -> Result<RunInfo, ReduceError> {
        let r: RunInfo = toml_parse(text, source, "run.toml")?;
        let at = |table: Option<&str>, key: &str| key_location(text, source, table, 0, key);
        if let Some(p) = crate::data::leaf_id_problem(&r.leaf_id) {
            return Err(config_err(
                at(None, "leaf_id"),
                format!("leaf_id `{}` {p}", r.leaf_id),
            ));
        }
        if r.camera.width == 0 || r.camera.height == 0 {
            return Err(config_err(
                at(
                    Some("camera"),
                    if r.camera.width == 0 {
                        "width"
                    } else {
                        "height"
                    },
                ),
                "camera width and height must be > 0 px (LCTF camera: 656 × 494)".into(),
            ));
        }
        if !(1..=16).contains(&r.camera.bit_depth) {
            return Err(config_err(
                at(Some("camera"), "bit_depth"),
                format!(
                    "bit_depth = {} must be in 1–16 (10 for the camera's CSV frames, 8 for BMP)",
                    r.camera.bit_depth
                ),
            ));
        }
        let roi = &r.roi;
        if roi.min_pixels < 2 {
            return Err(config_err(
                at(Some("roi"), "min_pixels"),
                format!(
                    "min_pixels = {} must be ≥ 2 (σ is the standard error of the mean)",
                    roi.min_pixels
                ),
            ));
        }
        if roi.width == 0 || roi.width * roi.height < roi.min_pixels {
            return Err(config_err(
                at(Some("roi"), "height"),
                format!(
                    "the nadir ROI {} × {} = {} px is under min_pixels = {} (SPEC §2: average at least 45 px)",
                    roi.width,
                    roi.height,
                    roi.width * roi.height,
                    roi.min_pixels
                ),
            ));
        }
        let nadir = r.roi_at(0.0);
        if nadir.is_none() {
            return Err(config_err(
                at(Some("roi"), "width"),
                format!(
                    "the nadir ROI {} × {} centred on ({}, {}) leaves the {} × {} frame",
                    roi.width,
                    roi.height,
                    r.center().0,
                    r.center().1,
                    r.camera.width,
                    r.camera.height
                ),
            ));
        }
        Ok(r)
    }

    /// ROI centre (column, row).
    pub fn center(&self) -> (usize, usize) {
        (
            self.roi.center_x.unwrap_or(self.camera.width / 2),
            self.roi.center_y.unwrap_or(self.camera.height / 2),
        )
    }

    /// The ROI at view zenith `theta_r_deg` (see [`RoiSpec`]); `None` if it leaves the frame.
    pub fn roi_at(&self, theta_r_deg: f64) -> Option<Roi> {
        let w = self.roi.width;
        let h0 = self.roi.height;
        let min_rows = self.roi.min_pixels.div_ceil(w.max(1));
        let scaled = (h0 as f64 * theta_r_deg.to_radians().cos())
            .round()
            .max(0.0) as usize;
        let h = scaled.max(min_rows).min(h0.max(min_rows));
        let (cx, cy) = self.center();
        let x0 = cx.checked_sub(w / 2)?;
        let y0 = cy.checked_sub(h / 2)?;
        if x0 + w > self.camera.width || y0 + h > self.camera.height {
            return None;
        }
        Some(Roi {
            x0,
            y0,
            width: w,
            height: h,
        })
    }

    /// TOML text (parses back to an equal value).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

/// `[[coefficient]]` of `calibration.toml`: C(G, λ) at one gain.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainCoefficients {
    /// Camera gain G (as the camera reports it, e.g. 256).
    pub gain: f64,
    /// Band centres, nm, strictly increasing.
    pub wavelength_nm: Vec<f64>,
    /// C(G, λ), radiance per DN rate: W m⁻² sr⁻¹ nm⁻¹ per (DN s⁻¹), > 0.
    pub c: Vec<f64>,
}

/// `[polarizer]` of `calibration.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolarizerCalibration {
    /// Band centres of `transmission`, nm, strictly increasing.
    pub wavelength_nm: Vec<f64>,
    /// T(λ): the film's transmittance for unpolarized light (about half its pass-axis
    /// transmittance, SPEC §2), in (0, 1].
    pub transmission: Vec<f64>,
    /// Polarizer angles α of `adjust`, degrees, distinct, in [0, 180).
    pub alpha_deg: Vec<f64>,
    /// A_adj(α) > 0, the polarizer-axis adjustment of (T26).
    pub adjust: Vec<f64>,
}

/// `[white_reference]` of `calibration.toml`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WhiteReference {
    /// Band centres, nm, strictly increasing.
    pub wavelength_nm: Vec<f64>,
    /// ρ_Ba(λ) of the BaSO4 plate, in (0, 1] (≥ 0.992 in 460–780 nm, SPEC §2).
    pub reflectance: Vec<f64>,
}

/// `calibration.toml`: the constants of (T26) and (T5).
///
/// Tables are looked up by linear interpolation in λ inside their range (exact at a node);
/// a λ outside is an error. Gains and polarizer angles must match exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// Constant dark level B (DN), used only for frames with no dark frame of the same gain
    /// and exposure.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dark_level_dn: Option<f64>,
    /// C(G, λ), one table per gain.
    pub coefficient: Vec<GainCoefficients>,
    /// Polarizer constants (needed when any frame has a polarizer angle).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polarizer: Option<PolarizerCalibration>,
    /// White reference reflectance.
    pub white_reference: WhiteReference,
}

/// Where a [`Calibration`] breaks its rules: the TOML table (None: top level) and its
/// occurrence, the key (None: the file as a whole) and the message.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct CalibrationFault {
    pub(crate) table: Option<&'static str>,
    pub(crate) occurrence: usize,
    pub(crate) key: Option<&'static str>,
    pub(crate) message: String,
}

/// Linear interpolation on strictly increasing `xs`; exact at nodes; `None` outside (or when
/// the table's lengths differ).
pub(crate) fn interp(xs: &[f64], ys: &[f64], x: f64) -> Option<f64> {
    let k = xs.partition_point(|&v| v < x);
    if k < xs.len() && xs[k] == x {
        return ys.get(k).copied();
    }
    if k == 0 || k == xs.len() || ys.len() != xs.len() {
        return None;
    }
    let t = (x - xs[k - 1]) / (xs[k] - xs[k - 1]);
    Some(ys[k - 1] + t * (ys[k] - ys[k - 1]))
}

impl Calibration {
    /// Parse and check `calibration.toml`.
    ///
    /// # Errors
    /// Unknown or missing keys; arrays of unequal length or empty; wavelengths not strictly
    /// increasing or ≤ 0; C, A_adj ≤ 0; T, ρ outside (0, 1]; repeated gains or angles; a
    /// negative dark level.
    pub fn parse(text: &str, source: &str) -> Result<Calibration, ReduceError> {
        let c: Calibration = toml_parse(text, source, "calibration.toml")?;
        c.fault().map_or(Ok(c), |f| {
            let loc = match f.key {
                Some(key) => key_location(text, source, f.table, f.occurrence, key),
                None => Location::whole(source),
            };
            Err(config_err(loc, f.message))
        })
    }

    /// The first violation of the rules of [`Calibration::parse`] in this value, if any (the
    /// one check behind both the reduction's located errors and the acquisition's
    /// [`crate::acquire::CalibrationError`]).
    pub(crate) fn fault(&self) -> Option<CalibrationFault> {
        let fault =
            |table: Option<&'static str>, occurrence: usize, key: &'static str, m: String| {
                Some(CalibrationFault {
                    table,
                    occurrence,
                    key: Some(key),
                    message: m,
                })
            };
        let table = |t: &'static str,
                     occ: usize,
                     xk: &'static str,
                     xs: &[f64],
                     yk: &'static str,
                     ys: &[f64],
                     lo: f64,
                     hi: f64| {
            if xs.is_empty() || xs.len() != ys.len() {
                return fault(
                    Some(t),
                    occ,
                    yk,
                    format!(
                        "`{yk}` has {} values and `{xk}` {}; give one per band (at least one)",
                        ys.len(),
                        xs.len()
                    ),
                );
            }
            for (k, &x) in xs.iter().enumerate() {
                if !(x.is_finite() && x > 0.0) || (k > 0 && x <= xs[k - 1]) {
                    return fault(
                        Some(t),
                        occ,
                        xk,
                        format!("`{xk}`[{k}] = {x}: wavelengths must be finite, > 0 and strictly increasing"),
                    );
                }
            }
            for (k, &y) in ys.iter().enumerate() {
                if !(y.is_finite() && y > lo && y <= hi) {
                    let range = if hi.is_finite() {
                        format!("({lo}, {hi}]")
                    } else {
                        format!("> {lo}")
                    };
                    return fault(
                        Some(t),
                        occ,
                        yk,
                        format!("`{yk}`[{k}] = {y} must be finite and {range}"),
                    );
                }
            }
            None
        };
        if self.coefficient.is_empty() {
            return Some(CalibrationFault {
                table: None,
                occurrence: 0,
                key: None,
                message: "no [[coefficient]] table; give C(G, λ) for each gain used".into(),
            });
        }
        for (k, g) in self.coefficient.iter().enumerate() {
            if !(g.gain.is_finite() && g.gain > 0.0) {
                return fault(
                    Some("coefficient"),
                    k,
                    "gain",
                    format!("gain = {} must be > 0", g.gain),
                );
            }
            if self.coefficient[..k].iter().any(|o| o.gain == g.gain) {
                return fault(
                    Some("coefficient"),
                    k,
                    "gain",
                    format!("gain {} has two [[coefficient]] tables; keep one", g.gain),
                );
            }
            let f = table(
                "coefficient",
                k,
                "wavelength_nm",
                &g.wavelength_nm,
                "c",
                &g.c,
                0.0,
                f64::INFINITY,
            );
            if f.is_some() {
                return f;
            }
        }
        if let Some(p) = &self.polarizer {
            let f = table(
                "polarizer",
                0,
                "wavelength_nm",
                &p.wavelength_nm,
                "transmission",
                &p.transmission,
                0.0,
                1.0,
            );
            if f.is_some() {
                return f;
            }
            if p.alpha_deg.is_empty() || p.alpha_deg.len() != p.adjust.len() {
                return fault(
                    Some("polarizer"),
                    0,
                    "adjust",
                    format!(
                        "`adjust` has {} values and `alpha_deg` {}; give one per angle",
                        p.adjust.len(),
                        p.alpha_deg.len()
                    ),
                );
            }
            for (k, &a) in p.alpha_deg.iter().enumerate() {
                if !(a.is_finite() && (0.0..180.0).contains(&a)) || p.alpha_deg[..k].contains(&a) {
                    return fault(
                        Some("polarizer"),
                        0,
                        "alpha_deg",
                        format!("alpha_deg[{k}] = {a}: angles must be distinct, in [0, 180)"),
                    );
                }
            }
            for (k, &v) in p.adjust.iter().enumerate() {
                if !(v.is_finite() && v > 0.0) {
                    return fault(
                        Some("polarizer"),
                        0,
                        "adjust",
                        format!("adjust[{k}] = {v} must be > 0"),
                    );
                }
            }
        }
        let w = &self.white_reference;
        let f = table(
            "white_reference",
            0,
            "wavelength_nm",
            &w.wavelength_nm,
            "reflectance",
            &w.reflectance,
            0.0,
            1.0,
        );
        if f.is_some() {
            return f;
        }
        if let Some(b) = self.dark_level_dn {
            if !(b.is_finite() && b >= 0.0) {
                return fault(
                    None,
                    0,
                    "dark_level_dn",
                    format!("dark_level_dn = {b} must be finite and ≥ 0"),
                );
            }
        }
        None
    }

    /// C(G, λ).
    ///
    /// # Errors
    /// A message naming the gain or the band that has no coefficient.
    pub fn coefficient_at(&self, gain: f64, wavelength_nm: f64) -> Result<f64, String> {
        let Some(t) = self.coefficient.iter().find(|t| t.gain == gain) else {
            return Err(format!(
                "calibration has no C(G, λ) table for gain {gain} (gains: {})",
                self.coefficient
                    .iter()
                    .map(|t| t.gain.to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ));
        };
        interp(&t.wavelength_nm, &t.c, wavelength_nm).ok_or_else(|| {
            format!(
                "C(G = {gain}, λ) is tabulated on {}–{} nm, not at {wavelength_nm} nm",
                t.wavelength_nm[0],
                t.wavelength_nm[t.wavelength_nm.len() - 1]
            )
        })
    }

    /// A_adj(α)/(2·T(λ)), the polarizer factor of (T26).
    ///
    /// # Errors
    /// No `[polarizer]` table, an angle without A_adj, or a band outside T(λ).
    pub fn polarizer_factor(&self, alpha_deg: f64, wavelength_nm: f64) -> Result<f64, String> {
        let Some(p) = &self.polarizer else {
            return Err(
                "a frame has a polarizer angle but calibration.toml has no [polarizer] table"
                    .into(),
            );
        };
        let Some(k) = p.alpha_deg.iter().position(|&a| a == alpha_deg) else {
            return Err(format!(
                "calibration [polarizer] has no A_adj for α = {alpha_deg}°"
            ));
        };
        let t = interp(&p.wavelength_nm, &p.transmission, wavelength_nm).ok_or_else(|| {
            format!(
                "T(λ) is tabulated on {}–{} nm, not at {wavelength_nm} nm",
                p.wavelength_nm[0],
                p.wavelength_nm[p.wavelength_nm.len() - 1]
            )
        })?;
        Ok(p.adjust[k] / (2.0 * t))
    }

    /// ρ_Ba(λ).
    ///
    /// # Errors
    /// A band outside the table.
    pub fn white_reflectance(&self, wavelength_nm: f64) -> Result<f64, String> {
        let w = &self.white_reference;
        interp(&w.wavelength_nm, &w.reflectance, wavelength_nm).ok_or_else(|| {
            format!(
                "ρ_Ba(λ) is tabulated on {}–{} nm, not at {wavelength_nm} nm",
                w.wavelength_nm[0],
                w.wavelength_nm[w.wavelength_nm.len() - 1]
            )
        })
    }

    /// TOML text (parses back to an equal value).
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).unwrap_or_default()
    }
}

/// What a frame shows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FrameKind {
    /// The leaf.
    Leaf,
    /// The BaSO4 white reference at nadir.
    White,
    /// Dark (shutter closed / lamp off): the background B of (T26).
    Dark,
}

impl FrameKind {
    /// File spelling.
    pub fn as_str(self) -> &'static str {
        match self {
            FrameKind::Leaf => "leaf",
            FrameKind::White => "white",
            FrameKind::Dark => "dark",
        }
    }
}

/// One row of `frames.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRecord {
    /// Frame number, unique in the run.
    pub frame: u64,
    /// Leaf, white or dark.
    pub kind: FrameKind,
    /// θi (deg): leaf and white (the lamp zenith of the reference, 0 for L_Ba(0, λ)); `None`
    /// for dark.
    pub theta_i_deg: Option<f64>,
    /// θr (deg): leaf and white (the view of the plate); `None` for dark.
    pub theta_r_deg: Option<f64>,
    /// φ (deg, normalized to [0, 360)): leaf; optional otherwise.
    pub phi_deg: Option<f64>,
    /// λ (nm): leaf and white.
    pub wavelength_nm: Option<f64>,
    /// Polarizer angle α (0, 45, 90 or 135), or `None` without a polarizer.
    pub alpha_deg: Option<f64>,
    /// Camera gain G.
    pub gain: f64,
    /// Exposure τe (s).
    pub exposure_s: f64,
    /// Frame file, relative to the RUN folder, under `frames/` (`.csv` or `.bmp`).
    pub file: String,
}

/// Header of `frames.csv`.
pub const FRAMES_CSV_HEADER: &str =
    "frame,kind,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,alpha_deg,gain,exposure_s,file";

fn opt_num(s: &mut String, v: Option<f64>) {
    s.push(',');
    if let Some(v) = v {
        let _ = write!(s, "{v:?}");
    }
}

impl FrameRecord {
    /// The `frames.csv` line (no newline), in [`FRAMES_CSV_HEADER`] order.
    pub fn to_csv_line(&self) -> String {
        let mut s = format!("{},{}", self.frame, self.kind.as_str());
        for v in [
            self.theta_i_deg,
            self.theta_r_deg,
            self.phi_deg,
            self.wavelength_nm,
            self.alpha_deg,
        ] {
            opt_num(&mut s, v);
        }
        let _ = write!(s, ",{:?},{:?},{}", self.gain, self.exposure_s, self.file);
        s
    }
}

/// Parsed `frames.csv`: records with their source lines.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameIndex {
    /// File name used in messages.
    pub source: String,
    /// The frames, in file order.
    pub records: Vec<FrameRecord>,
    /// 1-based line of each record.
    pub lines: Vec<usize>,
    /// 1-based column of each header name, in [`FRAMES_CSV_HEADER`] order.
    pub columns: [usize; 10],
    /// The line number of a last line without its newline, which was not read: a run in
    /// progress appends a row only after its frame is complete, so an unterminated last line
    /// is a row being written.
    pub unterminated_line: Option<usize>,
}

const FRAME_COLS: [&str; 10] = [
    "frame",
    "kind",
    "theta_i_deg",
    "theta_r_deg",
    "phi_deg",
    "wavelength_nm",
    "alpha_deg",
    "gain",
    "exposure_s",
    "file",
];

fn index_err(e: DatasetError) -> ReduceError {
    match e {
        DatasetError::Invalid { loc, message, .. } => ReduceError::Invalid {
            kind: ReduceErrorKind::Index,
            loc,
            message,
        },
        other => ReduceError::Dataset(other),
    }
}

/// Check a frame path: relative, under `frames/`, no `..`, no empty parts, `.csv` or `.bmp`.
pub(crate) fn frame_path_problem(p: &str) -> Option<&'static str> {
    let lower = p.to_ascii_lowercase();
    if !p.starts_with("frames/") {
        Some("must be a path relative to the RUN folder under `frames/` (e.g. frames/000001.csv)")
    } else if p.contains('\\') || p.split('/').any(|c| c.is_empty() || c == "." || c == "..") {
        Some("must not contain `..`, `.`, empty parts or backslashes")
    } else if !(lower.ends_with(".csv") || lower.ends_with(".bmp")) {
        Some("must end in .csv (10-bit CSV frame) or .bmp (8-bit BMP frame)")
    } else {
        None
    }
}

impl FrameIndex {
    /// Parse and check `frames.csv` (columns in any order; `#` comments and blank lines
    /// skipped). A last line without a newline is not read and is reported in
    /// [`FrameIndex::unterminated_line`].
    ///
    /// # Errors
    /// Unknown, missing or repeated columns; bad numbers; a repeated frame number; a bad kind;
    /// gain or exposure ≤ 0; a leaf or white frame without θi, θr (and φ for leaf) or λ, or
    /// with zenith angles outside [0, 90) / [0, 90]; α other than 0, 45, 90,
    /// 135; a file path outside `frames/` or listed twice; an empty index.
    pub fn parse(text: &str, source: &str) -> Result<FrameIndex, ReduceError> {
        let (text, unterminated_line) = match text.rfind('\n') {
            Some(p) if p + 1 < text.len() && !text[p + 1..].trim().is_empty() => {
                (&text[..=p], Some(text[..=p].matches('\n').count() + 1))
            }
            _ => (text, None),
        };
        let recs = records(text, source).map_err(index_err)?;
        let Some(head) = recs.first() else {
            return Err(ReduceError::Invalid {
                kind: ReduceErrorKind::Index,
                loc: Location::at(source, 1, 1),
                message: format!("empty frame index; it needs the header `{FRAMES_CSV_HEADER}` and one row per frame"),
            });
        };
        let cols =
            map_header(head, source, &FRAME_COLS, &[true; 10], "frames.csv").map_err(index_err)?;
        let cols: Vec<usize> = cols.into_iter().map(|c| c.unwrap_or(0)).collect();
        let mut columns = [0usize; 10];
        for (k, c) in cols.iter().enumerate() {
            columns[k] = c + 1;
        }
        let mut out = FrameIndex {
            source: source.to_string(),
            records: Vec::with_capacity(recs.len()),
            lines: Vec::with_capacity(recs.len()),
            columns,
            unterminated_line,
        };
        let mut seen = std::collections::HashMap::new();
        let mut files: std::collections::HashMap<String, usize> = std::collections::HashMap::new();
        for rec in &recs[1..] {
            let r = parse_record(rec, &cols, source)?;
            if let Some(l) = files.insert(r.file.clone(), rec.line) {
                return Err(ReduceError::Invalid {
                    kind: ReduceErrorKind::Index,
                    loc: Location::at(source, rec.line, cols[9] + 1),
                    message: format!(
                        "file `{}` is already listed on line {l}; each frame has its own file",
                        r.file
                    ),
                });
            }
            if let Some(l) = seen.insert(r.frame, rec.line) {
                return Err(ReduceError::Invalid {
                    kind: ReduceErrorKind::Index,
                    loc: Location::at(source, rec.line, cols[0] + 1),
                    message: format!(
                        "frame {} is already listed on line {l}; frame numbers must be unique",
                        r.frame
                    ),
                });
            }
            out.records.push(r);
            out.lines.push(rec.line);
        }
        if out.records.is_empty() {
            return Err(ReduceError::Invalid {
                kind: ReduceErrorKind::Index,
                loc: Location::at(source, head.line, 1),
                message: "the frame index lists no frames".into(),
            });
        }
        Ok(out)
    }

    /// Location of column `k` (in [`FRAMES_CSV_HEADER`] order) of record `i`.
    pub fn location(&self, i: usize, k: usize) -> Location {
        Location::at(&self.source, self.lines[i], self.columns[k])
    }

    /// The whole `frames.csv` text for `records`.
    pub fn to_csv(records: &[FrameRecord]) -> String {
        let mut s = String::from(FRAMES_CSV_HEADER);
        s.push('\n');
        for r in records {
            s.push_str(&r.to_csv_line());
            s.push('\n');
        }
        s
    }
}

fn parse_record(
    rec: &Record<'_>,
    cols: &[usize],
    source: &str,
) -> Result<FrameRecord, ReduceError> {
    check_count(rec, rec_len(cols), source).map_err(index_err)?;
    let field = |k: usize| rec.fields[cols[k]];
    let loc = |k: usize| Location::at(source, rec.line, cols[k] + 1);
    let bad = |k: usize, m: String| ReduceError::Invalid {
        kind: ReduceErrorKind::Index,
        loc: loc(k),
        message: m,
    };
    let opt = |k: usize| -> Result<Option<f64>, ReduceError> {
        let s = field(k);
        if s.is_empty() {
            Ok(None)
        } else {
            parse_num(s, || loc(k), FRAME_COLS[k])
                .map(Some)
                .map_err(index_err)
        }
    };
    let frame: u64 = field(0).parse().map_err(|_| {
        bad(
            0,
            format!("frame `{}` must be a non-negative integer", field(0)),
        )
    })?;
    let kind = match field(1) {
        "leaf" => FrameKind::Leaf,
        "white" => FrameKind::White,
        "dark" => FrameKind::Dark,
        k => return Err(bad(1, format!("kind `{k}` must be leaf, white or dark"))),
    };
    let (mut ti, mut tr, mut phi, mut wl, mut alpha) =
        (opt(2)?, opt(3)?, opt(4)?, opt(5)?, opt(6)?);
    let gain = opt(7)?.ok_or_else(|| bad(7, "gain is required".into()))?;
    let exposure_s = opt(8)?.ok_or_else(|| bad(8, "exposure_s is required".into()))?;
    if gain <= 0.0 {
        return Err(bad(7, format!("gain = {gain} must be > 0")));
    }
    if exposure_s <= 0.0 {
        return Err(bad(
            8,
            format!("exposure_s = {exposure_s} must be > 0 (seconds)"),
        ));
    }
    let file = field(9).to_string();
    if let Some(p) = frame_path_problem(&file) {
        return Err(bad(9, format!("file `{file}` {p}")));
    }
    if let Some(a) = alpha {
        match POLARIZER_ANGLES.iter().find(|&&p| (p - a).abs() <= 1e-6) {
            Some(&p) => alpha = Some(p),
            None => {
                return Err(bad(
                    6,
                    format!(
                    "alpha_deg = {a} must be 0, 45, 90 or 135 (T8), or empty without a polarizer"
                ),
                ))
            }
        }
    }
    match kind {
        FrameKind::Leaf => {
            for (k, v, name) in [
                (2, ti, "theta_i_deg"),
                (3, tr, "theta_r_deg"),
                (4, phi, "phi_deg"),
                (5, wl, "wavelength_nm"),
            ] {
                if v.is_none() {
                    return Err(bad(k, format!("a leaf frame needs {name}")));
                }
            }
            let (a, b) = (ti.unwrap_or(0.0), tr.unwrap_or(0.0));
            if !(0.0..90.0).contains(&a) {
                return Err(bad(
                    2,
                    format!("theta_i_deg = {a} must be in [0, 90) (L_id ∝ cos θi, T5)"),
                ));
            }
            if !(0.0..=90.0).contains(&b) {
                return Err(bad(3, format!("theta_r_deg = {b} must be in [0, 90]")));
            }
            phi = phi.map(normalize_phi_deg);
        }
        FrameKind::White => {
            let (a, b) = match (ti, tr) {
                (Some(a), Some(b)) => (a, b),
                _ => {
                    return Err(bad(
                        if ti.is_none() { 2 } else { 3 },
                        "a white frame needs theta_i_deg and theta_r_deg (0 and 0 at nadir)".into(),
                    ))
                }
            };
            if !(0.0..90.0).contains(&a) {
                return Err(bad(
                    2,
                    format!(
                        "theta_i_deg = {a} of a white frame must be in [0, 90) (L_Ba ∝ cos θi)"
                    ),
                ));
            }
            if !(0.0..=90.0).contains(&b) {
                return Err(bad(3, format!("theta_r_deg = {b} must be in [0, 90]")));
            }
            if wl.is_none() {
                return Err(bad(5, "a white frame needs wavelength_nm".into()));
            }
            phi = phi.map(normalize_phi_deg);
        }
        FrameKind::Dark => {
            // Dark frames depend on gain and exposure only; their angles and band are not used.
            ti = None;
            tr = None;
            phi = None;
            wl = None;
            alpha = None;
        }
    }
    if let Some(w) = wl {
        if w <= 0.0 {
            return Err(bad(5, format!("wavelength_nm = {w} must be > 0")));
        }
    }
    Ok(FrameRecord {
        frame,
        kind,
        theta_i_deg: ti.map(|v| v + 0.0),
        theta_r_deg: tr.map(|v| v + 0.0),
        phi_deg: phi,
        wavelength_nm: wl,
        alpha_deg: alpha,
        gain,
        exposure_s,
        file,
    })
}

fn rec_len(cols: &[usize]) -> usize {
    cols.iter().copied().max().map_or(0, |m| m + 1)
}
