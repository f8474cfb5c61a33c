//! The ANGERS 2003 leaf database (276 leaves; Féret et al. 2008) and the PROSPECT-D
//! inversion study on it (`cuticle validate angers`): every leaf inverted on the full range
//! and on the published optimal windows, the per-leaf table and the accuracy summary against
//! SPEC §9.
//!
//! # Data folder
//!
//! Three CSV files (see `PROVENANCE.md` beside the shared copy):
//! - `biochemistry.csv`: one row per leaf, columns found by name: `leaf_id`, `species`,
//!   `N_reported`, `Cab_ug_cm2`, `Car_ug_cm2`, `EWT_g_cm2`, `LMA_g_cm2` (empty = unknown);
//! - `reflectance.csv`, `transmittance.csv`: `wavelength_nm` then one column per leaf id, one
//!   row per band (400–2450 nm at 1 nm). Empty cells and exact zeros are dropped per leaf
//!   (PROVENANCE "Known quirks": missing or failed readings), and the count is kept.
//!
//! Every error names `file:line` and what is wrong; nothing panics on bad input.
//!
//! # Study
//!
//! [`default_configs`]: the full range (all four contents, bars of the full-range column),
//! and the optimal windows of the `prospect` package (Spafford et al. 2021): Cab on 700–720 nm,
//! Car on 520–560 nm, EWT and LMA on 1700–2400 nm. Free parameters follow
//! [`FreeSet::for_window`](super::FreeSet::for_window). The published accuracy (SPEC §9,
//! Féret & de Boissieu 2024, merit RMSE(R) + RMSE(T)): Cab RMSE 5.73 / 5.13 µg cm⁻², Car
//! 2.77 / 2.2 µg cm⁻², EWT 2.03 / 1.41 mg cm⁻², LMA 2.54 / 0.93 mg cm⁻² (full range / window).
//! A bar is met when our RMSE is at most the published one.

use super::{invert_leaf, termination_text, InversionReport, InvertOptions, LeafSpectra, Merit};
use rayon::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A data-folder problem, located.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}{}: {message}", path.display(), line.map(|l| format!(":{l}")).unwrap_or_default())]
pub struct AngersError {
    /// File.
    pub path: PathBuf,
    /// 1-based line, when the problem is on one.
    pub line: Option<usize>,
    /// What is wrong and the fix.
    pub message: String,
}

/// The measured contents of one leaf (`None` = not measured).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Measured {
    /// N given by the database (itself an inversion result).
    pub n_reported: Option<f64>,
    /// Chlorophyll a + b, µg cm⁻².
    pub cab: Option<f64>,
    /// Carotenoids, µg cm⁻².
    pub car: Option<f64>,
    /// EWT, g cm⁻².
    pub ewt_g_cm2: Option<f64>,
    /// LMA, g cm⁻².
    pub lma_g_cm2: Option<f64>,
}

/// One ANGERS leaf.
#[derive(Clone, Debug, PartialEq)]
pub struct AngersLeaf {
    /// Leaf id (`an03rNNNN`).
    pub id: String,
    /// Species.
    pub species: String,
    /// Measured contents.
    pub measured: Measured,
    /// Measured R and T (bands with values only).
    pub spectra: LeafSpectra,
    /// Reflectance bands dropped (empty or exactly zero).
    pub dropped_r: usize,
    /// Transmittance bands dropped.
    pub dropped_t: usize,
}

fn err(path: &Path, line: Option<usize>, message: impl Into<String>) -> AngersError {
    AngersError {
        path: path.to_path_buf(),
        line,
        message: message.into(),
    }
}

fn read(path: &Path) -> Result<String, AngersError> {
    std::fs::read_to_string(path).map_err(|e| {
        err(
            path,
            None,
            format!("cannot read ({e}); pass the ANGERS folder with --data DIR"),
        )
    })
}

/// Non-empty, non-comment lines with their 1-based numbers.
fn lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim_end_matches('\r')))
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'))
}

fn parse_opt(path: &Path, line: usize, col: &str, s: &str) -> Result<Option<f64>, AngersError> {
    let s = s.trim();
    if s.is_empty() {
        return Ok(None);
    }
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(Some(v)),
        _ => Err(err(
            path,
            Some(line),
            format!(
                "column `{col}`: `{s}` is not a finite number (leave the cell empty if unknown)"
            ),
        )),
    }
}

/// A wide spectra file: wavelengths and, per leaf column, `(wavelength, value)` pairs kept.
struct Wide {
    ids: Vec<String>,
    /// Per leaf: kept pairs and the dropped count.
    cols: Vec<(Vec<(f64, f64)>, usize)>,
}

fn parse_wide(path: &Path, text: &str) -> Result<Wide, AngersError> {
    let mut it = lines(text);
    let (hl, header) = it.next().ok_or_else(|| {
        err(
            path,
            None,
            "empty file; expected a header `wavelength_nm,<leaf ids>`",
        )
    })?;
    let head: Vec<String> = header.split(',').map(|s| s.trim().to_string()).collect();
    if head.first().map(String::as_str) != Some("wavelength_nm") {
        return Err(err(
            path,
            Some(hl),
            format!(
                "the first column must be `wavelength_nm`, found `{}`",
                head.first().map_or("", String::as_str)
            ),
        ));
    }
    let ids: Vec<String> = head[1..].to_vec();
    if ids.is_empty() {
        return Err(err(path, Some(hl), "no leaf columns after `wavelength_nm`"));
    }
    if let Some(d) = ids
        .iter()
        .enumerate()
        .find_map(|(i, a)| ids[i + 1..].iter().find(|b| *b == a).map(|_| a.clone()))
    {
        return Err(err(
            path,
            Some(hl),
            format!("leaf column `{d}` appears twice"),
        ));
    }
    let mut cols: Vec<(Vec<(f64, f64)>, usize)> = vec![(Vec::new(), 0); ids.len()];
    let mut last_wl = f64::NEG_INFINITY;
    for (ln, l) in it {
        let fields: Vec<&str> = l.split(',').collect();
        if fields.len() != head.len() {
            return Err(err(
                path,
                Some(ln),
                format!(
                    "{} fields, the header has {}; every row needs one value (or an empty cell) per leaf",
                    fields.len(),
                    head.len()
                ),
            ));
        }
        let wl = parse_opt(path, ln, "wavelength_nm", fields[0])?
            .ok_or_else(|| err(path, Some(ln), "empty `wavelength_nm`"))?;
        if wl <= last_wl {
            return Err(err(
                path,
                Some(ln),
                format!("wavelength {wl} nm does not increase (previous {last_wl} nm)"),
            ));
        }
        last_wl = wl;
        for (k, f) in fields[1..].iter().enumerate() {
            match parse_opt(path, ln, &ids[k], f)? {
                Some(v) if v != 0.0 => cols[k].0.push((wl, v)),
                _ => cols[k].1 += 1,
            }
        }
    }
    Ok(Wide { ids, cols })
}

/// Load the ANGERS folder (module doc).
///
/// # Errors
/// [`AngersError`] naming the file (and line) for a missing file, a missing column, a value that
/// is not a number, ragged rows, leaves without spectra, or spectra without a biochemistry row.
pub fn load(dir: &Path) -> Result<Vec<AngersLeaf>, AngersError> {
    if !dir.is_dir() {
        return Err(err(
            dir,
            None,
            "not a folder; pass the ANGERS data folder (biochemistry.csv, reflectance.csv, \
             transmittance.csv) with --data DIR",
        ));
    }
    let bio_path = dir.join("biochemistry.csv");
    let r_path = dir.join("reflectance.csv");
    let t_path = dir.join("transmittance.csv");
    let bio = read(&bio_path)?;
    let r = parse_wide(&r_path, &read(&r_path)?)?;
    let t = parse_wide(&t_path, &read(&t_path)?)?;

    let mut it = lines(&bio);
    let (hl, header) = it
        .next()
        .ok_or_else(|| err(&bio_path, None, "empty file; expected a header row"))?;
    let head: Vec<&str> = header.split(',').map(str::trim).collect();
    let col = |name: &str| {
        head.iter().position(|h| *h == name).ok_or_else(|| {
            err(
                &bio_path,
                Some(hl),
                format!("missing column `{name}` (columns: {})", head.join(", ")),
            )
        })
    };
    let (c_id, c_sp, c_n, c_cab, c_car, c_ewt, c_lma) = (
        col("leaf_id")?,
        col("species")?,
        col("N_reported")?,
        col("Cab_ug_cm2")?,
        col("Car_ug_cm2")?,
        col("EWT_g_cm2")?,
        col("LMA_g_cm2")?,
    );
    let mut leaves = Vec::new();
    for (ln, l) in it {
        let f: Vec<&str> = l.split(',').collect();
        if f.len() != head.len() {
            return Err(err(
                &bio_path,
                Some(ln),
                format!(
                    "{} fields, the header has {} (quoted fields with commas are not supported)",
                    f.len(),
                    head.len()
                ),
            ));
        }
        let id = f[c_id].trim().to_string();
        if id.is_empty() {
            return Err(err(&bio_path, Some(ln), "empty `leaf_id`"));
        }
        let num = |c: usize, name: &str| parse_opt(&bio_path, ln, name, f[c]);
        let measured = Measured {
            n_reported: num(c_n, "N_reported")?,
            cab: num(c_cab, "Cab_ug_cm2")?,
            car: num(c_car, "Car_ug_cm2")?,
            ewt_g_cm2: num(c_ewt, "EWT_g_cm2")?,
            lma_g_cm2: num(c_lma, "LMA_g_cm2")?,
        };
        let find = |w: &Wide, p: &Path| {
            w.ids.iter().position(|x| *x == id).ok_or_else(|| {
                err(
                    &bio_path,
                    Some(ln),
                    format!("leaf `{id}` has no column in `{}`", p.display()),
                )
            })
        };
        let kr = find(&r, &r_path)?;
        let kt = find(&t, &t_path)?;
        let (rv, dr) = r.cols[kr].clone();
        let (tv, dt) = t.cols[kt].clone();
        if rv.is_empty() && tv.is_empty() {
            return Err(err(
                &bio_path,
                Some(ln),
                format!("leaf `{id}` has no reflectance or transmittance value at all"),
            ));
        }
        if leaves.iter().any(|x: &AngersLeaf| x.id == id) {
            return Err(err(
                &bio_path,
                Some(ln),
                format!("leaf `{id}` listed twice"),
            ));
        }
        leaves.push(AngersLeaf {
            id,
            species: f[c_sp].trim().to_string(),
            measured,
            spectra: LeafSpectra {
                reflectance: rv,
                transmittance: tv,
            },
            dropped_r: dr,
            dropped_t: dt,
        });
    }
    if leaves.is_empty() {
        return Err(err(&bio_path, None, "no leaf rows after the header"));
    }
    for (w, p) in [(&r, &r_path), (&t, &t_path)] {
        if let Some(extra) = w.ids.iter().find(|i| !leaves.iter().any(|l| &l.id == *i)) {
            return Err(err(
                p,
                None,
                format!(
                    "leaf column `{extra}` has no row in `{}`",
                    bio_path.display()
                ),
            ));
        }
    }
    Ok(leaves)
}

/// A content compared against measurements.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Quantity {
    /// Chlorophyll a + b, µg cm⁻².
    Cab,
    /// Carotenoids, µg cm⁻².
    Car,
    /// EWT, mg cm⁻² (Cw × 1000).
    Ewt,
    /// LMA, mg cm⁻² (Cm × 1000).
    Lma,
}

impl Quantity {
    /// All four.
    pub const ALL: [Quantity; 4] = [Quantity::Cab, Quantity::Car, Quantity::Ewt, Quantity::Lma];

    /// Name in tables.
    pub fn name(self) -> &'static str {
        match self {
            Quantity::Cab => "Cab",
            Quantity::Car => "Car",
            Quantity::Ewt => "EWT",
            Quantity::Lma => "LMA",
        }
    }

    /// Unit in tables.
    pub fn unit(self) -> &'static str {
        match self {
            Quantity::Cab | Quantity::Car => "µg cm⁻²",
            Quantity::Ewt | Quantity::Lma => "mg cm⁻²",
        }
    }

    /// The PROSPECT-D parameter.
    pub fn param(self) -> &'static str {
        match self {
            Quantity::Cab => "cab",
            Quantity::Car => "car",
            Quantity::Ewt => "cw",
            Quantity::Lma => "cm",
        }
    }

    /// Factor from the parameter's unit to the table unit.
    pub fn factor(self) -> f64 {
        match self {
            Quantity::Cab | Quantity::Car => 1.0,
            Quantity::Ewt | Quantity::Lma => 1000.0,
        }
    }

    /// The measured value in the table unit.
    pub fn measured(self, m: &Measured) -> Option<f64> {
        match self {
            Quantity::Cab => m.cab,
            Quantity::Car => m.car,
            Quantity::Ewt => m.ewt_g_cm2.map(|v| v * 1000.0),
            Quantity::Lma => m.lma_g_cm2.map(|v| v * 1000.0),
        }
    }

    /// Published RMSE (SPEC §9): `(full range, optimal window)` and the window (nm).
    pub fn published(self) -> (f64, f64, (f64, f64)) {
        match self {
            Quantity::Cab => (5.73, 5.13, (700.0, 720.0)),
            Quantity::Car => (2.77, 2.2, (520.0, 560.0)),
            Quantity::Ewt => (2.03, 1.41, (1700.0, 2400.0)),
            Quantity::Lma => (2.54, 0.93, (1700.0, 2400.0)),
        }
    }
}

/// One inversion configuration of the study.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Config {
    /// Name in tables (`full`, `700-720`, …).
    pub name: String,
    /// Window, nm.
    pub window_nm: (f64, f64),
    /// Quantities judged on this configuration, with their bar (`None`: reported only).
    pub targets: Vec<(Quantity, Option<f64>)>,
}

/// The full range and the three published windows (module doc).
pub fn default_configs() -> Vec<Config> {
    let mut v = vec![Config {
        name: "full".into(),
        window_nm: (400.0, 2500.0),
        targets: Quantity::ALL
            .iter()
            .map(|&q| (q, Some(q.published().0)))
            .collect(),
    }];
    for group in [
        vec![Quantity::Cab],
        vec![Quantity::Car],
        vec![Quantity::Ewt, Quantity::Lma],
    ] {
        let (lo, hi) = group[0].published().2;
        v.push(Config {
            name: format!("{lo}-{hi}"),
            window_nm: (lo, hi),
            targets: group.iter().map(|&q| (q, Some(q.published().1))).collect(),
        });
    }
    v
}

/// One user window: judged against the full-range bars when it covers 400–2450 nm (all of
/// ANGERS), against a window bar when it is that published window, else reported only
/// (the quantities its free set fits).
pub fn window_config(lo: f64, hi: f64) -> Config {
    let full = lo <= 400.0 && hi >= 2450.0;
    let free = super::FreeSet::for_window(lo, hi);
    let targets = Quantity::ALL
        .iter()
        .filter(|q| {
            let i = super::prospect_d::PARAMS
                .iter()
                .position(|p| p.name == q.param())
                .unwrap_or(0);
            free.0.get(i).copied().unwrap_or(false)
        })
        .map(|&q| {
            let (bf, bw, w) = q.published();
            let bar = if full {
                Some(bf)
            } else if w == (lo, hi) {
                Some(bw)
            } else {
                None
            };
            (q, bar)
        })
        .collect();
    Config {
        name: format!("{lo}-{hi}"),
        window_nm: (lo, hi),
        targets,
    }
}

/// One leaf × configuration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LeafRow {
    /// Leaf id.
    pub leaf_id: String,
    /// Species.
    pub species: String,
    /// Configuration name.
    pub config: String,
    /// Measured contents.
    pub measured: Measured,
    /// The inversion, or the reason it could not be made.
    pub result: Result<InversionReport, String>,
}

/// Accuracy of one quantity on one configuration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SummaryRow {
    /// Quantity.
    pub quantity: Quantity,
    /// Configuration name.
    pub config: String,
    /// Leaves compared (inversion made and content measured).
    pub n: usize,
    /// RMSE, table unit.
    pub rmse: f64,
    /// Mean of fitted − measured.
    pub bias: f64,
    /// Coefficient of determination `1 − Σ(fit − meas)²/Σ(meas − mean)²`.
    pub r2: f64,
    /// Published RMSE.
    pub bar: Option<f64>,
    /// `Some(true)` met, `Some(false)` missed, `None` no bar.
    pub met: Option<bool>,
}

/// The study's results.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Study {
    /// Configurations run.
    pub configs: Vec<Config>,
    /// Per leaf and configuration, leaf order then configuration order.
    pub rows: Vec<LeafRow>,
    /// Accuracy per configuration and quantity.
    pub summary: Vec<SummaryRow>,
    /// Leaves.
    pub n_leaves: usize,
    /// Inversions that did not converge.
    pub n_not_converged: usize,
    /// Inversions that could not be made (input refused).
    pub n_failed: usize,
    /// Wall time of all inversions, s.
    pub wall_s: f64,
    /// Wall time per configuration (all leaves in parallel), s.
    pub wall_per_config_s: Vec<f64>,
    /// rayon threads.
    pub threads: usize,
    /// Merit used.
    pub merit: Merit,
}

impl Study {
    /// Every bar that applies is met.
    pub fn all_met(&self) -> bool {
        self.summary.iter().all(|s| s.met != Some(false))
    }
}

/// Invert every leaf on every configuration, leaves in parallel (rayon), and summarise.
pub fn run_study(leaves: &[AngersLeaf], configs: &[Config], merit: Merit) -> Study {
    let t0 = Instant::now();
    let mut rows = Vec::with_capacity(leaves.len() * configs.len());
    let mut per_cfg: Vec<Vec<LeafRow>> = Vec::new();
    let mut wall_per_config_s = Vec::new();
    for c in configs {
        let tc = Instant::now();
        let opts = InvertOptions {
            merit,
            ..InvertOptions::window(c.window_nm.0, c.window_nm.1)
        };
        let r: Vec<LeafRow> = leaves
            .par_iter()
            .map(|l| LeafRow {
                leaf_id: l.id.clone(),
                species: l.species.clone(),
                config: c.name.clone(),
                measured: l.measured.clone(),
                result: invert_leaf(&l.spectra, &opts).map_err(|e| e.to_string()),
            })
            .collect();
        wall_per_config_s.push(tc.elapsed().as_secs_f64());
        per_cfg.push(r);
    }
    let wall_s = t0.elapsed().as_secs_f64();
    for i in 0..leaves.len() {
        for c in &per_cfg {
            rows.push(c[i].clone());
        }
    }
    let mut summary = Vec::new();
    for (c, r) in configs.iter().zip(&per_cfg) {
        for &(q, bar) in &c.targets {
            let pairs: Vec<(f64, f64)> = r
                .iter()
                .filter_map(|row| {
                    let rep = row.result.as_ref().ok()?;
                    let fit = rep.value(q.param())? * q.factor();
                    Some((fit, q.measured(&row.measured)?))
                })
                .collect();
            summary.push(accuracy(q, &c.name, &pairs, bar));
        }
    }
    let n_failed = rows.iter().filter(|r| r.result.is_err()).count();
    let n_not_converged = rows
        .iter()
        .filter(|r| r.result.as_ref().is_ok_and(|x| !x.converged))
        .count();
    Study {
        configs: configs.to_vec(),
        rows,
        summary,
        n_leaves: leaves.len(),
        n_not_converged,
        n_failed,
        wall_s,
        wall_per_config_s,
        threads: rayon::current_num_threads(),
        merit,
    }
}

/// RMSE, bias and R² of `(fitted, measured)` pairs.
pub fn accuracy(q: Quantity, config: &str, pairs: &[(f64, f64)], bar: Option<f64>) -> SummaryRow {
    let n = pairs.len();
    let nf = n as f64;
    let (rmse, bias, r2) = if n == 0 {
        (f64::NAN, f64::NAN, f64::NAN)
    } else {
        let ss: f64 = pairs.iter().map(|(f, m)| (f - m).powi(2)).sum();
        let bias = pairs.iter().map(|(f, m)| f - m).sum::<f64>() / nf;
        let mean = pairs.iter().map(|p| p.1).sum::<f64>() / nf;
        let st: f64 = pairs.iter().map(|p| (p.1 - mean).powi(2)).sum();
        ((ss / nf).sqrt(), bias, 1.0 - ss / st)
    };
    SummaryRow {
        quantity: q,
        config: config.to_string(),
        n,
        rmse,
        bias,
        r2,
        bar,
        met: bar.map(|b| rmse <= b),
    }
}

fn opt(v: Option<f64>, scale: f64) -> String {
    v.map(|x| format!("{}", x * scale)).unwrap_or_default()
}

/// The per-leaf table as CSV: one row per leaf and configuration; every PROSPECT-D parameter's
/// value and standard error (EWT and LMA in mg cm⁻²; empty where missing, with the reasons in
/// `stderr_missing`), the measured contents, RMSE of R and T, termination, evaluations, time.
pub fn leaf_csv(study: &Study) -> String {
    let mut s = String::from(
        "leaf_id,species,config,window_lo_nm,window_hi_nm,n,n_se,cab_ug_cm2,cab_se,car_ug_cm2,car_se,\
         anth_ug_cm2,anth_se,ewt_mg_cm2,ewt_se,lma_mg_cm2,lma_se,stderr_missing,\
         measured_cab_ug_cm2,measured_car_ug_cm2,measured_ewt_mg_cm2,measured_lma_mg_cm2,n_reported,\
         n_r_bands,n_t_bands,rmse_r,rmse_t,converged,termination,solves,nfev,njev,time_ms\n",
    );
    for row in &study.rows {
        let m = &row.measured;
        let _ = write!(s, "{},{},{},", row.leaf_id, row.species, row.config);
        match &row.result {
            Ok(r) => {
                let _ = write!(s, "{},{},", r.window_nm[0], r.window_nm[1]);
                for (name, f) in [
                    ("n", 1.0),
                    ("cab", 1.0),
                    ("car", 1.0),
                    ("anth", 1.0),
                    ("cw", 1000.0),
                    ("cm", 1000.0),
                ] {
                    let _ = write!(s, "{},{},", opt(r.value(name), f), opt(r.stderr(name), f));
                }
                let missing: Vec<String> = r
                    .params
                    .iter()
                    .filter(|p| p.free)
                    .filter_map(|p| p.stderr_missing.map(|w| format!("{}: {w}", p.name)))
                    .collect();
                let _ = write!(s, "{},", missing.join("; "));
                let _ = write!(
                    s,
                    "{},{},{},{},{},",
                    opt(m.cab, 1.0),
                    opt(m.car, 1.0),
                    opt(m.ewt_g_cm2, 1000.0),
                    opt(m.lma_g_cm2, 1000.0),
                    opt(m.n_reported, 1.0)
                );
                let _ = writeln!(
                    s,
                    "{},{},{},{},{},{},{},{},{},{:.4}",
                    r.n_reflectance,
                    r.n_transmittance,
                    opt(r.rmse_r, 1.0),
                    opt(r.rmse_t, 1.0),
                    r.converged,
                    termination_text(&r.termination).replace(',', ";"),
                    r.solves,
                    r.nfev,
                    r.njev,
                    r.time_s * 1e3
                );
            }
            Err(e) => {
                let _ = writeln!(
                    s,
                    ",,,,,,,,,,,,,,,{},{},{},{},{},,,,,false,refused: {},,,,",
                    opt(m.cab, 1.0),
                    opt(m.car, 1.0),
                    opt(m.ewt_g_cm2, 1000.0),
                    opt(m.lma_g_cm2, 1000.0),
                    opt(m.n_reported, 1.0),
                    e.replace(',', ";")
                );
            }
        }
    }
    s
}

/// The accuracy summary as a text table, with the published bars, met/missed by how much, and
/// timings.
pub fn summary_text(study: &Study) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "PROSPECT-D inversion of ANGERS ({} leaves), R and T, merit {}; published accuracy: SPEC §9 \
         (Féret & de Boissieu 2024)",
        study.n_leaves,
        match study.merit {
            Merit::RmseSum => "RMSE(R) + RMSE(T)",
            Merit::LeastSquares => "sum of squares",
        }
    );
    let _ = writeln!(
        s,
        "{:<4} {:<10} {:>9} {:>4} {:>8} {:>8} {:>6} {:>8}  verdict",
        "", "config", "window", "n", "RMSE", "bias", "R²", "bar"
    );
    for r in &study.summary {
        let c = study.configs.iter().find(|c| c.name == r.config);
        let w = c.map_or(String::new(), |c| {
            format!("{}-{}", c.window_nm.0, c.window_nm.1)
        });
        let verdict = match (r.met, r.bar) {
            (Some(true), Some(b)) => format!("met ({:.0} % of the bar)", 100.0 * r.rmse / b),
            (Some(false), Some(b)) => format!(
                "MISSED by {:.2} {} ({:.0} %)",
                r.rmse - b,
                r.quantity.unit(),
                100.0 * (r.rmse - b) / b
            ),
            _ => "no published bar".into(),
        };
        let _ = writeln!(
            s,
            "{:<4} {:<10} {:>9} {:>4} {:>8.3} {:>8.3} {:>6.3} {:>8}  {verdict}",
            r.quantity.name(),
            r.config,
            w,
            r.n,
            r.rmse,
            r.bias,
            r.r2,
            r.bar.map_or("–".into(), |b| format!("{b}")),
        );
    }
    let _ = writeln!(
        s,
        "units: Cab, Car µg cm⁻²; EWT, LMA mg cm⁻² (g cm⁻² × 1000). bias = mean(fitted − measured); \
         R² = 1 − SSres/SStot"
    );
    let n_inv = study.rows.len();
    let cpu: f64 = study
        .rows
        .iter()
        .filter_map(|r| r.result.as_ref().ok().map(|x| x.time_s))
        .sum();
    let _ = writeln!(
        s,
        "inversions: {n_inv} ({} leaves × {} configs), not converged: {}, refused: {}",
        study.n_leaves,
        study.configs.len(),
        study.n_not_converged,
        study.n_failed
    );
    let _ = writeln!(
        s,
        "wall time: {:.3} s total on {} threads, {:.2} ms per leaf (all configs); per config:",
        study.wall_s,
        study.threads,
        1e3 * study.wall_s / study.n_leaves.max(1) as f64
    );
    for (c, w) in study.configs.iter().zip(&study.wall_per_config_s) {
        let times: Vec<f64> = study
            .rows
            .iter()
            .filter(|r| r.config == c.name)
            .filter_map(|r| r.result.as_ref().ok().map(|x| x.time_s))
            .collect();
        let mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
        let _ = writeln!(
            s,
            "  {:<10} {:.3} s for all leaves; {:.3} ms per inversion on one thread (mean)",
            c.name,
            w,
            1e3 * mean
        );
    }
    let _ = writeln!(s, "CPU time in inversions: {cpu:.3} s");
    let verdict = if study.all_met() {
        "every published bar is met"
    } else {
        "some published bars are MISSED"
    };
    let _ = writeln!(s, "{verdict}");
    s
}

/// The accuracy summary as CSV.
pub fn summary_csv(study: &Study) -> String {
    let mut s =
        String::from("quantity,unit,config,window_lo_nm,window_hi_nm,n,rmse,bias,r2,bar,met\n");
    for r in &study.summary {
        let w = study
            .configs
            .iter()
            .find(|c| c.name == r.config)
            .map_or((f64::NAN, f64::NAN), |c| c.window_nm);
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{}",
            r.quantity.name(),
            r.quantity.unit(),
            r.config,
            w.0,
            w.1,
            r.n,
            r.rmse,
            r.bias,
            r.r2,
            r.bar.map_or(String::new(), |b| b.to_string()),
            r.met.map_or(String::new(), |b| b.to_string())
        );
    }
    s
}
