//! The `cuticle plot` figures of a BRF scan: polar maps of the total, polarized and
//! unpolarized BRF over the hemisphere at one incidence and band (thesis Fig. 32–33, 48–49),
//! from a measured dataset, a registry model, or both side by side; and the DHRF spectrum of a
//! scan (T6) against the PROSPECT-D reflectance (SPEC §9), given or fitted.
//!
//! # Channels
//! A measured geometry gives total = `total` (else `stokes_i`, else the mean of `alpha0` …
//! `alpha135`, else (s + p)/2); Q, U = `stokes_q`, `stokes_u` (else from the alpha channels,
//! (T8)); polarized = `pol` (else √(Q² + U²), (T9a)); unpolarized = `unpol` (else total −
//! polarized, (T9b)). A model gives total = `brf` and, from its `stokes_q`, `stokes_u`, the same
//! polarized = √(Q² + U²) and unpolarized = brf − polarized as a measurement — not the signed
//! `brf_pol` of (T45) (SPEC §8) — so data and model maps compare like with like.
//!
//! # Azimuths
//! φ is the relative azimuth (0 = backscatter). A scan whose azimuths all lie in [0°, 180°]
//! (the thesis scan, 10…180°) is taken as isotropic and mirrored, φ ↦ 360° − φ, to fill the
//! disc, as the DHRF quadrature does (SPEC §2); the subtitle says so.

use super::figures::{spectrum_chart, ErrorSeries};
use super::polar::{cells_from_nodes, polar_maps, PolarPanel};
use super::{PlotError, Series};
use crate::data::{Channel, Dataset, Mode};
use crate::fit::{fit_lm, FitSpec};
use crate::problem::Observation;
use cuticle_models::model::{Geometry, Input, Model};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Why a figure could not be made: the input (naming the option or field, the value and the
/// fix), or drawing and I/O.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FigureError {
    /// Bad or unusable input.
    #[error("{0}")]
    Input(String),
    /// Drawing or writing failed.
    #[error(transparent)]
    Plot(#[from] PlotError),
}

fn input(msg: impl Into<String>) -> FigureError {
    FigureError::Input(msg.into())
}

/// The three BRF parts over the hemisphere as (θr, φ, value) nodes (deg).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HemisphereMaps {
    /// Total BRF.
    pub total: Vec<(f64, f64, f64)>,
    /// Polarized part √(Q² + U²)/L_id (empty when the input has no polarization).
    pub pol: Vec<(f64, f64, f64)>,
    /// Unpolarized part (empty when the input has no polarization).
    pub unpol: Vec<(f64, f64, f64)>,
    /// Whether azimuths were mirrored φ ↦ 360° − φ to fill the disc.
    pub mirrored: bool,
}

impl HemisphereMaps {
    /// The outer edge (deg) of the drawn disc: the largest θr plus half the gap to the ring
    /// inside it, at most 90°.
    pub fn outer_theta_r_deg(&self) -> f64 {
        let mut t: Vec<f64> = self.total.iter().map(|n| n.0).collect();
        t.sort_by(f64::total_cmp);
        t.dedup_by(|a, b| (*a - *b).abs() < 1e-6);
        match t.len() {
            0 => 90.0,
            1 => (t[0] + 5.0).min(90.0),
            n => (t[n - 1] + (t[n - 1] - t[n - 2]) / 2.0).min(90.0),
        }
    }
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-6
}

fn list(v: &[f64]) -> String {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v.dedup_by(|a, b| close(*a, *b));
    let s: Vec<String> = v.iter().map(|x| format!("{x}")).collect();
    if s.len() > 12 {
        format!(
            "{} … {} ({} values)",
            s[..6].join(", "),
            s[s.len() - 3..].join(", "),
            s.len()
        )
    } else {
        s.join(", ")
    }
}

/// The leaf index to plot: `leaf` by name, or the only leaf.
///
/// # Errors
/// An unknown name, or several leaves and none named (both list the leaves).
pub fn pick_leaf(ds: &Dataset, leaf: Option<&str>) -> Result<u32, FigureError> {
    let ids = ds.leaf_ids();
    match leaf {
        Some(name) => ids
            .iter()
            .position(|l| l == name)
            .map(|i| i as u32)
            .ok_or_else(|| {
                input(format!(
                    "--leaf `{name}`: no such leaf in the dataset; it has {}",
                    ids.join(", ")
                ))
            }),
        None if ids.len() == 1 => Ok(0),
        None if ids.is_empty() => Err(input("the dataset has no rows")),
        None => Err(input(format!(
            "the dataset has {} leaves ({}); choose one with --leaf ID",
            ids.len(),
            ids.join(", ")
        ))),
    }
}

/// The measured maps of leaf `leaf` at θi = `theta_i_deg` and band `band_nm` (rows of mode
/// `brf` or without a mode; see the [module](self) for the channels).
///
/// # Errors
/// No BRF rows, no rows at that θi or band (the message lists those present), or no channel a
/// total BRF can be formed from.
pub fn dataset_maps(
    ds: &Dataset,
    leaf: u32,
    theta_i_deg: f64,
    band_nm: f64,
) -> Result<HemisphereMaps, FigureError> {
    let name = ds
        .leaf_ids()
        .get(leaf as usize)
        .cloned()
        .unwrap_or_default();
    let of_leaf: Vec<usize> = (0..ds.len())
        .filter(|&i| ds.leaf_index()[i] == leaf)
        .collect();
    let brf: Vec<usize> = of_leaf
        .iter()
        .copied()
        .filter(|&i| matches!(ds.mode()[i], None | Some(Mode::Brf)))
        .collect();
    if brf.is_empty() {
        let mut modes: Vec<&str> = of_leaf
            .iter()
            .filter_map(|&i| ds.mode()[i].map(|m| m.as_str()))
            .collect();
        modes.sort_unstable();
        modes.dedup();
        return Err(input(format!(
            "leaf `{name}` has no BRF rows (mode brf) to map over the hemisphere; its rows have \
             mode {}; mirror curves are drawn by `cuticle fit DATASET --plot STEM`",
            modes.join(", ")
        )));
    }
    let at_ti: Vec<usize> = brf
        .iter()
        .copied()
        .filter(|&i| close(ds.theta_i_deg()[i], theta_i_deg))
        .collect();
    if at_ti.is_empty() {
        let ti: Vec<f64> = brf.iter().map(|&i| ds.theta_i_deg()[i]).collect();
        return Err(input(format!(
            "--theta-i {theta_i_deg}: leaf `{name}` has no BRF rows at θi = {theta_i_deg}°; \
             give one of θi = {} (deg)",
            list(&ti)
        )));
    }
    let rows: Vec<usize> = at_ti
        .iter()
        .copied()
        .filter(|&i| close(ds.wavelength_nm()[i], band_nm))
        .collect();
    if rows.is_empty() {
        let b: Vec<f64> = at_ti.iter().map(|&i| ds.wavelength_nm()[i]).collect();
        return Err(input(format!(
            "--band {band_nm}: leaf `{name}` has no BRF rows at λ = {band_nm} nm and θi = \
             {theta_i_deg}°; give one of {} (nm)",
            list(&b)
        )));
    }
    // Group by geometry.
    type Channels = BTreeMap<Channel, f64>;
    let mut geo: BTreeMap<(i64, i64), (f64, f64, Channels)> = BTreeMap::new();
    for &i in &rows {
        let (t, p) = (ds.theta_r_deg()[i], ds.phi_deg()[i]);
        let e = geo
            .entry(((t * 1e6).round() as i64, (p * 1e6).round() as i64))
            .or_insert((t, p, BTreeMap::new()));
        e.2.insert(ds.channel()[i], ds.value()[i]);
    }
    let mut maps = HemisphereMaps::default();
    let mut seen: Vec<Channel> = Vec::new();
    for (t, p, ch) in geo.values() {
        seen.extend(ch.keys().copied());
        let g = |c: Channel| ch.get(&c).copied();
        let alphas = match (
            g(Channel::Alpha0),
            g(Channel::Alpha45),
            g(Channel::Alpha90),
            g(Channel::Alpha135),
        ) {
            (Some(a), Some(b), Some(c), Some(d)) => {
                // alphaN = 2 L(α)/L_id, so (T8) on them gives 2I, 2Q, 2U over L_id.
                let (i, q, u) = crate::reduce::stokes(a, b, c, d);
                Some((i / 2.0, q / 2.0, u / 2.0))
            }
            _ => None,
        };
        let total = g(Channel::Total)
            .or(g(Channel::StokesI))
            .or(alphas.map(|a| a.0))
            .or(match (g(Channel::S), g(Channel::P)) {
                (Some(s), Some(pp)) => Some((s + pp) / 2.0),
                _ => None,
            });
        let Some(total) = total else { continue };
        let qu = match (g(Channel::StokesQ), g(Channel::StokesU)) {
            (Some(q), Some(u)) => Some((q, u)),
            _ => alphas.map(|a| (a.1, a.2)),
        };
        let pol =
            g(Channel::Pol).or(qu.map(|(q, u)| crate::reduce::polarized_parts(total, q, u).0));
        let unpol = g(Channel::Unpol).or(pol.map(|lp| total - lp));
        maps.total.push((*t, *p, total));
        if let (Some(lp), Some(lup)) = (pol, unpol) {
            maps.pol.push((*t, *p, lp));
            maps.unpol.push((*t, *p, lup));
        }
    }
    if maps.total.is_empty() {
        seen.sort_unstable();
        seen.dedup();
        let s: Vec<&str> = seen.iter().map(|c| c.as_str()).collect();
        return Err(input(format!(
            "leaf `{name}` at θi = {theta_i_deg}°, λ = {band_nm} nm has channels {}; a polar map \
             needs `total` (or `stokes_i`, or alpha0/alpha45/alpha90/alpha135, or s and p)",
            s.join(", ")
        )));
    }
    // An isotropic half-circle scan is mirrored to fill the disc.
    let half = maps.total.iter().all(|n| n.1 <= 180.0 + 1e-9);
    if half && maps.total.iter().any(|n| n.1 > 1e-9 && n.1 < 180.0 - 1e-9) {
        maps.mirrored = true;
        for v in [&mut maps.total, &mut maps.pol, &mut maps.unpol] {
            let extra: Vec<(f64, f64, f64)> = v
                .iter()
                .filter(|n| n.0 > 1e-9 && n.1 > 1e-9 && n.1 < 180.0 - 1e-9)
                .map(|&(t, p, x)| (t, 360.0 - p, x))
                .collect();
            v.extend(extra);
        }
    }
    Ok(maps)
}

/// A model's maps at θi, λ on a grid: θr = 0, 1.5, …, `theta_r_max_deg` and φ every 3°.
///
/// # Errors
/// A model that does not read θr and φ or has no `brf` output; a model evaluation failure.
pub fn model_maps(
    model: &Arc<dyn Model>,
    params: &[f64],
    theta_i_deg: f64,
    band_nm: f64,
    theta_r_max_deg: f64,
) -> Result<HemisphereMaps, FigureError> {
    let id = model.id();
    let ins = model.inputs();
    if !(ins.contains(&Input::ThetaR) && ins.contains(&Input::Phi)) {
        return Err(input(format!(
            "--model {id}: it does not depend on the view direction (θr, φ), so it has no \
             hemisphere to map; use a BRF model such as leaf_brf_ghs or leaf_brf_ct"
        )));
    }
    let outs: Vec<&str> = model.outputs().iter().map(|o| o.name).collect();
    let k_brf = outs.iter().position(|o| *o == "brf").ok_or_else(|| {
        input(format!(
            "--model {id}: no `brf` output (it has {}); use a BRF model such as leaf_brf_ghs",
            outs.join(", ")
        ))
    })?;
    let k_q = outs.iter().position(|o| *o == "stokes_q");
    let k_u = outs.iter().position(|o| *o == "stokes_u");
    if !(theta_i_deg.is_finite() && (0.0..90.0).contains(&theta_i_deg)) {
        return Err(input(format!(
            "--theta-i {theta_i_deg}: the illumination zenith must lie in [0, 90) degrees"
        )));
    }
    if !(band_nm.is_finite() && band_nm > 0.0) {
        return Err(input(format!(
            "--band {band_nm}: give the wavelength in nm, > 0 (e.g. 550)"
        )));
    }
    let rmax = theta_r_max_deg.clamp(1.5, 89.9);
    let n_r = (rmax / 1.5).floor() as usize;
    let mut nodes: Vec<(f64, f64)> = vec![(0.0, 0.0)];
    for i in 1..=n_r {
        for k in 0..120 {
            nodes.push((1.5 * i as f64, 3.0 * k as f64));
        }
    }
    let n_out = outs.len();
    let values: Vec<Vec<f64>> = nodes
        .par_chunks(256)
        .map(|chunk| {
            let geoms: Vec<Geometry> = chunk
                .iter()
                .map(|&(t, p)| Geometry::from_deg(theta_i_deg, t, p, band_nm))
                .collect();
            let mut out = vec![0.0; geoms.len() * n_out];
            model.eval(params, &geoms, &mut out).map(|()| out)
        })
        .collect::<Result<_, _>>()
        .map_err(|e| {
            input(format!(
                "--model {id} at θi = {theta_i_deg}°, λ = {band_nm} nm: {e}"
            ))
        })?;
    let flat: Vec<f64> = values.into_iter().flatten().collect();
    let mut maps = HemisphereMaps::default();
    for (j, &(t, p)) in nodes.iter().enumerate() {
        let o = &flat[j * n_out..(j + 1) * n_out];
        maps.total.push((t, p, o[k_brf]));
        if let (Some(kq), Some(ku)) = (k_q, k_u) {
            let (lp, lup) = crate::reduce::polarized_parts(o[k_brf], o[kq], o[ku]);
            maps.pol.push((t, p, lp));
            maps.unpol.push((t, p, lup));
        }
    }
    Ok(maps)
}

/// Draw `data` and/or `model` maps (rows: data, then model; columns: total, polarized,
/// unpolarized — those present) to `stem.png/.svg`. Each column shares one colour scale, so a
/// measured and a modelled map of one part read alike. `label` names the leaf or model in the
/// title.
///
/// # Errors
/// Neither input given, drawing or I/O failures.
pub fn brf_map_figure(
    stem: &Path,
    label: &str,
    data: Option<&HemisphereMaps>,
    model: Option<(&str, &HemisphereMaps)>,
    theta_i_deg: f64,
    band_nm: f64,
    log: bool,
) -> Result<[PathBuf; 2], FigureError> {
    let mut rows: Vec<(String, &HemisphereMaps)> = Vec::new();
    if let Some(d) = data {
        rows.push(("measured".into(), d));
    }
    if let Some((id, m)) = model {
        rows.push((format!("model {id}"), m));
    }
    if rows.is_empty() {
        return Err(input("nothing to plot: give a DATASET, a --model, or both"));
    }
    type Pick = fn(&HemisphereMaps) -> &Vec<(f64, f64, f64)>;
    let parts: [(&str, Pick); 3] = [
        ("total BRF", |m| &m.total),
        ("polarized √(Q²+U²)", |m| &m.pol),
        ("unpolarized", |m| &m.unpol),
    ];
    let cols: Vec<(&str, Pick)> = parts
        .into_iter()
        .filter(|(_, f)| rows.iter().any(|(_, m)| !f(m).is_empty()))
        .collect();
    let rmax = data.map_or_else(
        || model.map_or(90.0, |(_, m)| m.outer_theta_r_deg()),
        HemisphereMaps::outer_theta_r_deg,
    );
    let mut panels = Vec::new();
    for (row_label, m) in &rows {
        for (name, f) in &cols {
            let range = rows
                .iter()
                .flat_map(|(_, mm)| f(mm).iter())
                .filter(|n| n.0 <= rmax + 1e-9 && n.2.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), n| {
                    (lo.min(n.2), hi.max(n.2))
                });
            let range = if range.0.is_finite() {
                range
            } else {
                (0.0, 1.0)
            };
            panels.push(PolarPanel {
                title: format!("{name} — {row_label}"),
                cells: cells_from_nodes(f(m)),
                range,
                log,
                marker: Some((theta_i_deg, 180.0)),
            });
        }
    }
    let mirrored = rows.iter().any(|(_, m)| m.mirrored);
    let subtitle = format!(
        "radius θr 0–{rmax:.0}°, angle φ: 0° backscatter (left), 180° forward (right); red ring: the \
         specular direction{}{}",
        if log { "; log colour scale" } else { "" },
        if mirrored {
            "; φ > 180° mirrored from the 0–180° scan (isotropic leaf)"
        } else {
            ""
        }
    );
    Ok(polar_maps(
        stem,
        &format!("{label}: BRF at θi = {theta_i_deg}°, λ = {band_nm} nm"),
        &subtitle,
        cols.len(),
        &panels,
        rmax,
    )?)
}

/// The DHRF spectra of one leaf at one θi.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DhrfSpectra {
    /// Leaf.
    pub leaf_id: String,
    /// θi (deg).
    pub theta_i_deg: f64,
    /// (λ nm, value, σ) of channel total, ascending λ.
    pub total: Vec<(f64, f64, f64)>,
    /// The same for `pol`.
    pub pol: Vec<(f64, f64, f64)>,
    /// The same for `unpol`.
    pub unpol: Vec<(f64, f64, f64)>,
    /// Whether the values were integrated here from BRF rows (the dataset had no DHRF rows).
    pub integrated_here: bool,
}

/// The DHRF spectra of leaf `leaf` at `theta_i_deg` (default: the smallest θi): the dataset's
/// `dhrf` rows, else the integral (T6, [`crate::reduce::dhrf`]) of its BRF rows.
///
/// # Errors
/// Neither DHRF rows nor a BRF hemisphere that can be integrated; a θi without DHRF (the
/// message lists those present).
pub fn dhrf_spectra(
    ds: &Dataset,
    leaf: u32,
    theta_i_deg: Option<f64>,
) -> Result<DhrfSpectra, FigureError> {
    let name = ds
        .leaf_ids()
        .get(leaf as usize)
        .cloned()
        .unwrap_or_default();
    let mut pts: Vec<(f64, f64, Channel, f64, f64)> = (0..ds.len())
        .filter(|&i| ds.leaf_index()[i] == leaf && ds.mode()[i] == Some(Mode::Dhrf))
        .map(|i| {
            (
                ds.theta_i_deg()[i],
                ds.wavelength_nm()[i],
                ds.channel()[i],
                ds.value()[i],
                ds.sigma()[i],
            )
        })
        .collect();
    let mut integrated_here = false;
    if pts.is_empty() {
        let one = ds.filter(|r| r.leaf_id == name);
        let res = crate::reduce::dhrf(&one, &crate::reduce::DhrfOptions::default());
        if res.values.is_empty() {
            let why = if res.skipped.is_empty() {
                "it has no BRF rows of channel total, pol or unpol".to_string()
            } else {
                format!(
                    "the integral was skipped: {}",
                    res.skipped[..res.skipped.len().min(3)].join("; ")
                )
            };
            return Err(input(format!(
                "leaf `{name}` has no DHRF rows (mode dhrf) and no BRF hemisphere to integrate: \
                 {why}; reduce a BRF scan with `cuticle reduce RUN --out DATASET` (DHRF is on by default)"
            )));
        }
        integrated_here = true;
        pts = res
            .values
            .iter()
            .map(|v| (v.theta_i_deg, v.wavelength_nm, v.channel, v.value, v.sigma))
            .collect();
    }
    let mut tis: Vec<f64> = pts.iter().map(|p| p.0).collect();
    tis.sort_by(f64::total_cmp);
    tis.dedup_by(|a, b| close(*a, *b));
    let ti = match theta_i_deg {
        Some(t) => {
            if !tis.iter().any(|&x| close(x, t)) {
                return Err(input(format!(
                    "--theta-i {t}: leaf `{name}` has DHRF at θi = {} (deg) only; give one of them",
                    list(&tis)
                )));
            }
            t
        }
        None => tis[0],
    };
    let mut out = DhrfSpectra {
        leaf_id: name,
        theta_i_deg: ti,
        integrated_here,
        ..Default::default()
    };
    for p in pts.iter().filter(|p| close(p.0, ti)) {
        let v = (p.1, p.3, p.4);
        match p.2 {
            Channel::Total => out.total.push(v),
            Channel::Pol => out.pol.push(v),
            Channel::Unpol => out.unpol.push(v),
            _ => {}
        }
    }
    for v in [&mut out.total, &mut out.pol, &mut out.unpol] {
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    Ok(out)
}

/// PROSPECT-D parameters for the DHRF figure.
#[derive(Clone, Debug, PartialEq)]
pub enum ProspectChoice {
    /// Use these values (the rest at their defaults).
    Given(Vec<(String, f64)>),
    /// Fit `free` to the unpolarized DHRF (the total where there is none), the rest at
    /// `fixed` or their defaults; SPEC §9: the unpolarized part carries the pigments.
    Fit {
        /// Parameters to fit.
        free: Vec<String>,
        /// Parameters held.
        fixed: Vec<(String, f64)>,
    },
}

impl Default for ProspectChoice {
    /// Fit N, Cab and Car (the parameters the 460–780 nm LCTF range constrains).
    fn default() -> Self {
        ProspectChoice::Fit {
            free: vec!["n".into(), "cab".into(), "car".into()],
            fixed: Vec::new(),
        }
    }
}

/// What [`dhrf_figure`] drew.
#[derive(Clone, Debug)]
pub struct DhrfFigure {
    /// The PNG and SVG.
    pub files: [PathBuf; 2],
    /// The spectra drawn.
    pub spectra: DhrfSpectra,
    /// PROSPECT-D parameters used: (name, value, stderr if fitted).
    pub prospect: Vec<(String, f64, Option<f64>)>,
    /// Whether they were fitted.
    pub fitted: bool,
    /// RMS difference, PROSPECT-D reflectance − the DHRF it was compared with, over the bands.
    pub rmse: f64,
    /// The channel compared with PROSPECT-D (`unpol`, else `total`).
    pub compared: Channel,
}

/// The DHRF spectra of a leaf (total, polarized, unpolarized, ± σ) against the PROSPECT-D
/// reflectance (`prospect`, the registry's `prospect_d`), given or fitted, to `stem.png/.svg`.
///
/// # Errors
/// As [`dhrf_spectra`]; unknown or out-of-range PROSPECT-D parameters; too few bands to fit
/// the free parameters; drawing or I/O failures.
pub fn dhrf_figure(
    stem: &Path,
    label: &str,
    spectra: DhrfSpectra,
    prospect: &Arc<dyn Model>,
    choice: &ProspectChoice,
) -> Result<DhrfFigure, FigureError> {
    let (compared, target) = if spectra.unpol.is_empty() {
        (Channel::Total, &spectra.total)
    } else {
        (Channel::Unpol, &spectra.unpol)
    };
    if target.is_empty() {
        return Err(input(format!(
            "leaf `{}` has no DHRF of channel total or unpol at θi = {}°",
            spectra.leaf_id, spectra.theta_i_deg
        )));
    }
    let pnames: Vec<&str> = prospect.params().iter().map(|p| p.name).collect();
    let k_r = prospect
        .outputs()
        .iter()
        .position(|o| o.name == "reflectance")
        .ok_or_else(|| {
            input(format!(
                "model `{}` has no `reflectance` output",
                prospect.id()
            ))
        })?;
    let (lo_nm, hi_nm) = (400.0, 2500.0);
    if let Some(b) = target.iter().find(|p| !(lo_nm..=hi_nm).contains(&p.0)) {
        return Err(input(format!(
            "band {} nm lies outside PROSPECT-D's 400–2500 nm; drop it from the dataset",
            b.0
        )));
    }
    let check_names = |given: &[(String, f64)], option: &str| -> Result<(), FigureError> {
        for (n, _) in given {
            if !pnames.contains(&n.as_str()) {
                return Err(input(format!(
                    "{option} `{n}`: PROSPECT-D has no such parameter; it has {}",
                    pnames.join(", ")
                )));
            }
        }
        Ok(())
    };
    let (params, stderr, fitted): (Vec<f64>, Vec<Option<f64>>, bool) = match choice {
        ProspectChoice::Given(given) => {
            check_names(given, "--prospect")?;
            let mut p: Vec<f64> = prospect.params().iter().map(|s| s.default).collect();
            for (n, v) in given {
                if let Some(i) = pnames.iter().position(|m| m == n) {
                    p[i] = *v;
                }
            }
            prospect
                .check_params(&p)
                .map_err(|e| input(format!("--prospect: {e}")))?;
            let n = p.len();
            (p, vec![None; n], false)
        }
        ProspectChoice::Fit { free, fixed } => {
            check_names(fixed, "--prospect")?;
            let named: Vec<(String, f64)> = free.iter().map(|n| (n.clone(), 0.0)).collect();
            check_names(&named, "--prospect-fit")?;
            if target.len() <= free.len() {
                return Err(input(format!(
                    "fitting PROSPECT-D ({}) needs more bands than parameters; leaf `{}` has {} \
                     DHRF bands — give the values with --prospect NAME=VALUE instead",
                    free.join(", "),
                    spectra.leaf_id,
                    target.len()
                )));
            }
            let obs: Vec<Observation> = target
                .iter()
                .map(|&(w, v, s)| Observation {
                    geom: Geometry {
                        wavelength_nm: w,
                        ..Default::default()
                    },
                    output: k_r,
                    value: v,
                    sigma: if s > 0.0 { s } else { 1e-4 },
                })
                .collect();
            let spec = FitSpec {
                free: free.clone(),
                fixed: fixed.clone(),
                ..FitSpec::default()
            };
            let fit = fit_lm(prospect.clone(), obs, &spec)
                .map_err(|e| input(format!("fitting PROSPECT-D to the DHRF: {e}")))?;
            let mut p: Vec<f64> = prospect.params().iter().map(|s| s.default).collect();
            let mut se = vec![None; p.len()];
            for (n, v) in fixed {
                if let Some(i) = pnames.iter().position(|m| m == n) {
                    p[i] = *v;
                }
            }
            for fp in &fit.params {
                if let Some(i) = pnames.iter().position(|m| *m == fp.name) {
                    p[i] = fp.value;
                    se[i] = fp.stderr;
                }
            }
            (p, se, true)
        }
    };
    let eval_at = |wl: &[f64]| -> Result<Vec<f64>, FigureError> {
        let g: Vec<Geometry> = wl
            .iter()
            .map(|&w| Geometry {
                wavelength_nm: w,
                ..Default::default()
            })
            .collect();
        let mut out = vec![0.0; g.len() * prospect.outputs().len()];
        prospect
            .eval(&params, &g, &mut out)
            .map_err(|e| input(format!("PROSPECT-D: {e}")))?;
        Ok(out
            .chunks(prospect.outputs().len())
            .map(|o| o[k_r])
            .collect())
    };
    let at_bands = eval_at(&target.iter().map(|p| p.0).collect::<Vec<_>>())?;
    let rmse = (target
        .iter()
        .zip(&at_bands)
        .map(|(p, m)| (m - p.1).powi(2))
        .sum::<f64>()
        / target.len() as f64)
        .sqrt();
    let all = || {
        spectra
            .total
            .iter()
            .chain(&spectra.pol)
            .chain(&spectra.unpol)
    };
    let wmin = all().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let wmax = all().map(|p| p.0).fold(f64::NEG_INFINITY, f64::max);
    let (a, b) = (
        (wmin - 10.0).max(lo_nm).floor(),
        (wmax + 10.0).min(hi_nm).ceil(),
    );
    let grid: Vec<f64> = (0..=((b - a) as usize)).map(|i| a + i as f64).collect();
    let curve = eval_at(&grid)?;
    let shown: Vec<String> = ["n", "cab", "car", "anth", "cbrown", "cw", "cm"]
        .iter()
        .filter_map(|n| {
            let i = pnames.iter().position(|m| m == n)?;
            let free = stderr[i].is_some()
                || matches!(choice, ProspectChoice::Fit { free, .. } if free.iter().any(|f| f == n));
            (free || matches!(choice, ProspectChoice::Given(g) if g.iter().any(|(m, _)| m == n)))
                .then(|| format!("{} {}", prospect.params()[i].symbol, tick(params[i])))
        })
        .collect();
    let curve_label = format!(
        "PROSPECT-D reflectance ({}{})",
        shown.join(", "),
        if fitted {
            format!("; fitted to {compared}")
        } else {
            String::new()
        }
    );
    let series = |name: &str, v: &[(f64, f64, f64)]| ErrorSeries {
        label: name.into(),
        x: v.iter().map(|p| p.0).collect(),
        y: v.iter().map(|p| p.1).collect(),
        sigma: v.iter().map(|p| p.2).collect(),
    };
    let measured: Vec<ErrorSeries> = [
        ("DHRF total", &spectra.total),
        ("DHRF polarized", &spectra.pol),
        ("DHRF unpolarized", &spectra.unpol),
    ]
    .into_iter()
    .filter(|(_, v)| !v.is_empty())
    .map(|(n, v)| series(n, v))
    .collect();
    let files = spectrum_chart(
        stem,
        &format!(
            "{label}: DHRF at θi = {}° against PROSPECT-D (RMSE {} vs {compared})",
            spectra.theta_i_deg,
            tick(rmse)
        ),
        "wavelength λ (nm)",
        "reflectance factor",
        &measured,
        &[Series {
            label: curve_label,
            points: grid.iter().copied().zip(curve).collect(),
        }],
    )?;
    Ok(DhrfFigure {
        files,
        prospect: pnames
            .iter()
            .zip(&params)
            .zip(&stderr)
            .map(|((n, v), s)| (n.to_string(), *v, *s))
            .collect(),
        spectra,
        fitted,
        rmse,
        compared,
    })
}

/// Where and how [`plot_brf`] looks: incidence, band and colour scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapView {
    /// Illumination zenith θi (deg).
    pub theta_i_deg: f64,
    /// Band (nm).
    pub band_nm: f64,
    /// Logarithmic colour scale.
    pub log: bool,
}

/// `cuticle plot brf`: the polar maps of a dataset's leaf (`dataset`, `leaf`), of a registry
/// model with `--set` values (`model` = id and assignments; the rest at defaults), or of both
/// side by side, at the [`MapView`]'s θi and band, to `stem.png/.svg`. The model grid reaches as far in θr as the data (85° without
/// data).
///
/// # Errors
/// As [`dataset_maps`], [`model_maps`] and [`brf_map_figure`]; an unknown model or parameter,
/// a value outside its range.
pub fn plot_brf(
    reg: &crate::registry::Registry,
    dataset: Option<&Dataset>,
    leaf: Option<&str>,
    model: Option<(&str, &[(String, f64)])>,
    view: &MapView,
    stem: &Path,
) -> Result<[PathBuf; 2], FigureError> {
    let (theta_i_deg, band_nm) = (view.theta_i_deg, view.band_nm);
    let (data, name) = match dataset {
        Some(ds) => {
            let l = pick_leaf(ds, leaf)?;
            (
                Some(dataset_maps(ds, l, theta_i_deg, band_nm)?),
                ds.leaf_ids()[l as usize].clone(),
            )
        }
        None => (None, String::new()),
    };
    let mm = match model {
        Some((id, sets)) => {
            let m = reg.get(id).map_err(|e| input(format!("--model: {e}")))?;
            let p = crate::eval::resolve_params(m.as_ref(), sets, None)
                .map_err(|e| input(format!("--set: {e}")))?
                .remove(0);
            let rmax = data
                .as_ref()
                .map_or(85.0, HemisphereMaps::outer_theta_r_deg);
            Some((id, model_maps(&m, &p, theta_i_deg, band_nm, rmax)?))
        }
        None => None,
    };
    let label = match (&data, &mm) {
        (Some(_), Some((id, _))) => format!("leaf `{name}` and {id}"),
        (Some(_), None) => format!("leaf `{name}`"),
        (None, Some((id, _))) => id.to_string(),
        (None, None) => String::new(),
    };
    brf_map_figure(
        stem,
        &label,
        data.as_ref(),
        mm.as_ref().map(|(id, m)| (*id, m)),
        theta_i_deg,
        band_nm,
        view.log,
    )
}

/// `cuticle plot dhrf`: the DHRF spectra of a dataset's leaf at `theta_i_deg` (default the
/// smallest) against the registry's `prospect_d`, to `stem.png/.svg`.
///
/// # Errors
/// As [`pick_leaf`], [`dhrf_spectra`] and [`dhrf_figure`].
pub fn plot_dhrf(
    reg: &crate::registry::Registry,
    dataset: &Dataset,
    leaf: Option<&str>,
    theta_i_deg: Option<f64>,
    choice: &ProspectChoice,
    stem: &Path,
) -> Result<DhrfFigure, FigureError> {
    let l = pick_leaf(dataset, leaf)?;
    let spectra = dhrf_spectra(dataset, l, theta_i_deg)?;
    let pd = reg
        .get("prospect_d")
        .map_err(|e| input(format!("PROSPECT-D: {e}")))?;
    let label = format!("leaf `{}`", spectra.leaf_id);
    dhrf_figure(stem, &label, spectra, &pd, choice)
}

fn tick(v: f64) -> String {
    super::polar::tick_label(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::Row;
    use crate::registry::Registry;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cuticle-brfmaps-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// A leaf_brf_ct scan on the thesis views × azimuths at θi 0 and 36°, bands 460…780,
    /// as the channels `chans` (total/pol/unpol from the model's Stokes, or alpha channels).
    pub(crate) fn scan(alpha: bool) -> Dataset {
        let reg = Registry::builtin().unwrap();
        let m = reg.get("leaf_brf_ct").unwrap();
        let p: Vec<f64> = m.params().iter().map(|s| s.default).collect();
        let outs: Vec<&str> = m.outputs().iter().map(|o| o.name).collect();
        let k = |n: &str| outs.iter().position(|o| *o == n).unwrap();
        let mut ds = Dataset::new(crate::data::Quantity::Brf);
        let views = [0.0, 12.0, 24.0, 36.0, 42.0, 48.0, 54.0, 60.0, 66.0, 72.0];
        for &ti in &[0.0, 36.0] {
            for &wl in &[460.0, 550.0, 600.0, 680.0, 780.0] {
                for &tr in &views {
                    for j in 1..=18 {
                        let phi = 10.0 * j as f64;
                        let mut o = vec![0.0; outs.len()];
                        m.eval(&p, &[Geometry::from_deg(ti, tr, phi, wl)], &mut o)
                            .unwrap();
                        let (i, q, u) = (o[k("brf")], o[k("stokes_q")], o[k("stokes_u")]);
                        let mut push = |c: Channel, v: f64| {
                            ds.push(Row {
                                leaf_id: "ct-leaf",
                                theta_i_deg: ti,
                                theta_r_deg: tr,
                                phi_deg: phi,
                                wavelength_nm: wl,
                                channel: c,
                                value: v,
                                sigma: 1e-3,
                                mode: Some(Mode::Brf),
                            })
                            .unwrap();
                        };
                        if alpha {
                            // alphaN = 2L(α)/L_id = I + Q cos 2α + U sin 2α.
                            push(Channel::Alpha0, i + q);
                            push(Channel::Alpha45, i + u);
                            push(Channel::Alpha90, i - q);
                            push(Channel::Alpha135, i - u);
                        } else {
                            let (lp, lup) = crate::reduce::polarized_parts(i, q, u);
                            push(Channel::Total, i);
                            push(Channel::Pol, lp);
                            push(Channel::Unpol, lup);
                        }
                    }
                }
            }
        }
        ds
    }

    #[test]
    fn maps_from_alpha_channels_equal_maps_from_total_pol_unpol() {
        let a = dataset_maps(&scan(true), 0, 36.0, 550.0).unwrap();
        let b = dataset_maps(&scan(false), 0, 36.0, 550.0).unwrap();
        assert!(a.mirrored && b.mirrored);
        // 10 views × 18 azimuths, mirrored except θr = 0 and φ = 180: 180 + 9·17.
        assert_eq!(b.total.len(), 180 + 9 * 17);
        assert_eq!(a.total.len(), b.total.len());
        for (x, y) in a
            .total
            .iter()
            .chain(&a.pol)
            .chain(&a.unpol)
            .zip(b.total.iter().chain(&b.pol).chain(&b.unpol))
        {
            assert_eq!((x.0, x.1), (y.0, y.1));
            assert!((x.2 - y.2).abs() < 1e-12, "{x:?} {y:?}");
        }
        // The measured maps equal the model's own at the same nodes.
        let reg = Registry::builtin().unwrap();
        let m = reg.get("leaf_brf_ct").unwrap();
        let p: Vec<f64> = m.params().iter().map(|s| s.default).collect();
        let mm = model_maps(&m, &p, 36.0, 550.0, 72.0).unwrap();
        let find = |v: &[(f64, f64, f64)], t: f64, ph: f64| {
            v.iter()
                .find(|n| close(n.0, t) && close(n.1, ph))
                .map(|n| n.2)
                .unwrap()
        };
        for (t, ph) in [(36.0, 180.0), (12.0, 30.0), (60.0, 90.0)] {
            assert!((find(&mm.total, t, ph) - find(&b.total, t, ph)).abs() < 1e-12);
            assert!((find(&mm.pol, t, ph) - find(&b.pol, t, ph)).abs() < 1e-12);
        }
    }

    #[test]
    fn brf_figure_of_data_model_and_both_writes_png_and_svg() {
        let d = tmp("fig");
        let ds = scan(false);
        let data = dataset_maps(&ds, 0, 36.0, 550.0).unwrap();
        let reg = Registry::builtin().unwrap();
        let m = reg.get("leaf_brf_ghs").unwrap();
        let p: Vec<f64> = m.params().iter().map(|s| s.default).collect();
        let mm = model_maps(&m, &p, 36.0, 550.0, data.outer_theta_r_deg()).unwrap();
        for (name, dd, mo) in [
            ("data", Some(&data), None),
            ("model", None, Some(("leaf_brf_ghs", &mm))),
            ("both", Some(&data), Some(("leaf_brf_ghs", &mm))),
        ] {
            let [png, svg] = brf_map_figure(
                &d.join(name),
                "ct-leaf",
                dd,
                mo,
                36.0,
                550.0,
                name == "both",
            )
            .unwrap();
            let bytes = std::fs::read(&png).unwrap();
            assert!(bytes.len() > 10_000 && &bytes[1..4] == b"PNG", "{name}");
            let s = std::fs::read_to_string(&svg).unwrap();
            assert!(
                s.contains("θi = 36°") && s.contains("unpolarized"),
                "{name}"
            );
            assert_eq!(s.contains("mirrored"), dd.is_some(), "{name}");
            assert_eq!(s.contains("log colour scale"), name == "both", "{name}");
        }
        assert!(matches!(
            brf_map_figure(&d.join("none"), "x", None, None, 36.0, 550.0, false),
            Err(FigureError::Input(_))
        ));
        std::fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn brf_maps_bad_inputs_name_the_option_value_and_choices() {
        let ds = scan(false);
        let e = dataset_maps(&ds, 0, 37.0, 550.0).unwrap_err().to_string();
        assert!(e.contains("--theta-i 37") && e.contains("0, 36"), "{e}");
        let e = dataset_maps(&ds, 0, 36.0, 551.0).unwrap_err().to_string();
        assert!(
            e.contains("--band 551") && e.contains("460, 550, 600"),
            "{e}"
        );
        let only_q = ds.filter(|r| r.channel == Channel::Pol);
        let e = dataset_maps(&only_q, 0, 36.0, 550.0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("channels pol") && e.contains("needs `total`"),
            "{e}"
        );
        let mirror = {
            let mut m = Dataset::new(crate::data::Quantity::Brf);
            m.push(Row {
                leaf_id: "mir",
                theta_i_deg: 30.0,
                theta_r_deg: 30.0,
                phi_deg: 180.0,
                wavelength_nm: 550.0,
                channel: Channel::S,
                value: 0.1,
                sigma: 0.01,
                mode: Some(Mode::Mirror),
            })
            .unwrap();
            m
        };
        let e = dataset_maps(&mirror, 0, 30.0, 550.0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("no BRF rows") && e.contains("mode mirror"),
            "{e}"
        );
        let e = pick_leaf(&ds, Some("nope")).unwrap_err().to_string();
        assert!(e.contains("--leaf `nope`") && e.contains("ct-leaf"), "{e}");
        let reg = Registry::builtin().unwrap();
        let pd = reg.get("prospect_d").unwrap();
        let p: Vec<f64> = pd.params().iter().map(|s| s.default).collect();
        let e = model_maps(&pd, &p, 36.0, 550.0, 80.0)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("--model prospect_d") && e.contains("leaf_brf_ghs"),
            "{e}"
        );
        let ct = reg.get("leaf_brf_ct").unwrap();
        let p: Vec<f64> = ct.params().iter().map(|s| s.default).collect();
        let e = model_maps(&ct, &p, 95.0, 550.0, 80.0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("--theta-i 95") && e.contains("[0, 90)"), "{e}");
    }

    #[test]
    fn dhrf_figure_fits_or_takes_prospect_and_names_bad_parameters() {
        let d = tmp("dhrf");
        let ds = scan(false);
        let sp = dhrf_spectra(&ds, 0, None).unwrap();
        assert!(sp.integrated_here);
        assert_eq!(sp.theta_i_deg, 0.0);
        assert_eq!(sp.total.len(), 5);
        // DHRF is linear in the rows (T9): pol + unpol = total.
        for ((t, p), u) in sp.total.iter().zip(&sp.pol).zip(&sp.unpol) {
            assert!((p.1 + u.1 - t.1).abs() < 1e-12);
        }
        let reg = Registry::builtin().unwrap();
        let pd = reg.get("prospect_d").unwrap();
        let fig = dhrf_figure(
            &d.join("fit"),
            "ct-leaf",
            sp.clone(),
            &pd,
            &ProspectChoice::default(),
        )
        .unwrap();
        assert!(fig.fitted && fig.compared == Channel::Unpol);
        assert!(fig
            .prospect
            .iter()
            .any(|(n, _, s)| n == "cab" && s.is_some()));
        let [png, svg] = &fig.files;
        assert_eq!(&std::fs::read(png).unwrap()[1..4], b"PNG");
        assert!(std::fs::read_to_string(svg).unwrap().contains("PROSPECT-D"));
        let given = dhrf_figure(
            &d.join("given"),
            "ct-leaf",
            sp.clone(),
            &pd,
            &ProspectChoice::Given(vec![("n".into(), 1.8), ("cab".into(), 50.0)]),
        )
        .unwrap();
        assert!(!given.fitted);
        // The fit is at least as close as a guess.
        assert!(
            fig.rmse <= given.rmse + 1e-12,
            "{} vs {}",
            fig.rmse,
            given.rmse
        );
        let e = dhrf_figure(
            &d.join("bad"),
            "x",
            sp.clone(),
            &pd,
            &ProspectChoice::Given(vec![("chl".into(), 50.0)]),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("--prospect `chl`") && e.contains("cab"), "{e}");
        let e = dhrf_figure(
            &d.join("bad"),
            "x",
            sp.clone(),
            &pd,
            &ProspectChoice::Given(vec![("cab".into(), 900.0)]),
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("cab") && e.contains("900"), "{e}");
        assert!(!d.join("bad.png").exists());
        let e = dhrf_spectra(&ds, 0, Some(12.0)).unwrap_err().to_string();
        assert!(e.contains("--theta-i 12") && e.contains("0, 36"), "{e}");
        std::fs::remove_dir_all(&d).ok();
    }
}
