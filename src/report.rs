//! Figures of a job's result (feature `plot`): the fit curves of a fitted dataset and the
//! traces and corner plot of a posterior sample, built from the job reports.

use crate::plot::figures::{corner_chart, fit_chart, trace_chart, FitCurve};
use crate::plot::PlotError;
use crate::problem::Observation;
use crate::solve::mcmc::Draws;
use std::path::{Path, PathBuf};

/// Curves of data and model per (band, output) for up to `max_bands` bands spread over the
/// range: mirror rows (θi = θr, φ = 180°) against θi, other principal-plane rows against the
/// signed view zenith (forward > 0, backscatter < 0); off-plane rows are left out.
pub fn fit_curves(
    obs: &[Observation],
    predicted: &[f64],
    output_names: &[&str],
    max_bands: usize,
) -> Vec<FitCurve> {
    let mut bands: Vec<f64> = obs.iter().map(|o| o.geom.wavelength_nm).collect();
    bands.sort_by(f64::total_cmp);
    bands.dedup();
    let pick: Vec<f64> = if bands.len() <= max_bands.max(1) {
        bands.clone()
    } else {
        let n = max_bands.max(2);
        (0..n)
            .map(|i| bands[i * (bands.len() - 1) / (n - 1)])
            .collect()
    };
    let mut outs: Vec<usize> = obs.iter().map(|o| o.output).collect();
    outs.sort_unstable();
    outs.dedup();
    let mut curves = Vec::new();
    for &b in &pick {
        for &k in &outs {
            let mut pts: Vec<(f64, f64, f64, f64)> = obs
                .iter()
                .zip(predicted)
                .filter(|(o, _)| o.geom.wavelength_nm == b && o.output == k)
                .filter_map(|(o, &m)| {
                    let g = o.geom;
                    let (ti, tr) = (g.theta_i.to_degrees(), g.theta_r.to_degrees());
                    let c = g.phi.cos();
                    let x = if (ti - tr).abs() < 1e-9 && c < -0.999_999 {
                        ti
                    } else if c < -0.999_999 {
                        tr
                    } else if c > 0.999_999 {
                        -tr
                    } else {
                        return None;
                    };
                    Some((x, o.value, o.sigma, m))
                })
                .collect();
            if pts.is_empty() {
                continue;
            }
            pts.sort_by(|a, b| a.0.total_cmp(&b.0));
            curves.push(FitCurve {
                label: format!("{} {} nm", output_names.get(k).copied().unwrap_or("?"), b),
                x: pts.iter().map(|p| p.0).collect(),
                y: pts.iter().map(|p| p.1).collect(),
                sigma: pts.iter().map(|p| p.2).collect(),
                model: pts.iter().map(|p| p.3).collect(),
            });
        }
    }
    curves
}

/// The fit figure of a fitted dataset to `stem.png` / `stem.svg`.
///
/// # Errors
/// No plottable rows (every row off the principal plane), drawing or I/O failures.
pub fn fit_figure(
    stem: &Path,
    title: &str,
    obs: &[Observation],
    predicted: &[f64],
    output_names: &[&str],
) -> Result<[PathBuf; 2], PlotError> {
    let curves = fit_curves(obs, predicted, output_names, 4);
    if curves.is_empty() {
        return Err(PlotError {
            path: stem.display().to_string(),
            message: "no row in the principal plane or mirror geometry to plot".into(),
        });
    }
    let mirror = obs
        .iter()
        .all(|o| (o.geom.theta_i - o.geom.theta_r).abs() < 1e-12);
    let x_label = if mirror {
        "θi = θr (deg), mirror geometry"
    } else {
        "view zenith θr (deg; forward > 0, backscatter < 0)"
    };
    fit_chart(stem, title, x_label, "BRF", &curves)
}

/// `stem-trace` and `stem-corner` (PNG and SVG) of a posterior sample `draws` (rows = steps
/// after burn-in or the whole chain, columns = walkers); `burn` marks the cut in the traces.
///
/// # Errors
/// Drawing or I/O failures.
pub fn chain_figures(
    stem: &Path,
    names: &[String],
    draws: &Draws,
    burn: usize,
    truth: Option<&[f64]>,
) -> Result<Vec<PathBuf>, PlotError> {
    let with = |suffix: &str| {
        let name = stem
            .file_name()
            .map(|n| n.to_string_lossy().to_string())
            .unwrap_or_else(|| "posterior".into());
        stem.with_file_name(format!("{name}-{suffix}"))
    };
    let traces: Vec<Vec<Vec<f64>>> = (0..draws.dim()).map(|k| draws.traces(k)).collect();
    let mut files = trace_chart(&with("trace"), names, &traces, burn)?.to_vec();
    let kept: Vec<Vec<f64>> = traces
        .iter()
        .map(|walkers| {
            walkers
                .iter()
                .flat_map(|t| t.iter().skip(burn).copied())
                .collect()
        })
        .collect();
    files.extend(corner_chart(&with("corner"), names, &kept, truth)?);
    Ok(files)
}
