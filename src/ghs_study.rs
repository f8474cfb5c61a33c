//! Speed against accuracy of the GHS routes over the thesis BRF cube (issue 3): the data behind
//! `validation/ghs_speed_accuracy/` and the command `cuticle study ghs --out DIR`.
//!
//! The cube is the thesis acquisition: θi 0…72° step 12 (7) × φ 10…180° step 10 (18) ×
//! 10 θr (0…72°) × 36 bands 460–780 nm = 45 360 geometries ([`thesis_cube`]). The quantity is
//! the GHS scatter BRF = π·R(θi)·K·S of the `ghs` registry model at its defaults (σs = 50 nm,
//! lc = 1200 nm, bare wax n_w = 1.5; the knobs below are internal to the GHS kernel, so the
//! `leaf_brf_ghs` composite, whose other parts do not change, is not re-run per knob). The
//! reference is the converged series: K to 1e-12 and the series to its full 1e-16 tail.
//!
//! Curves (each varies one knob from the registry defaults K_RTOL = 1e-8, SERIES_RTOL = 1e-13):
//! - `series: K tolerance`: K quadrature relative tolerance 1e-2 … 1e-12;
//! - `series: truncation`: series tail tolerance 1e-1 … 1e-16 ([`GhsIncidence::asf_with`]);
//! - `FFT: grid N`: N = 128 … 1024 (Nyquist band 2, Δ = λ/4), K from the series quadrature
//!   (K_RTOL). Timed on a 4-band sub-cube (460, 550, 650, 780 nm; 5 040 geometries, 280
//!   transforms) and scaled ×9 to the full cube (the cost is linear in the number of
//!   (λ, θi, θr) transforms); errors are over the sub-cube;
//! - `Hankel: nodes per interval`: the Hankel route of the models crate with fixed
//!   Gauss–Legendre rules of m = 2 … 12 nodes on every interval between its breakpoints (the
//!   scales of G and every half-period of J₀), for K (`k_norm_hankel_nodes`) and F{G}
//!   (`fg_hankel_nodes`); the CSV gives the mean nodes per F{G}. (The adaptive Hankel route
//!   already meets 1e-11 on its first pass at any tolerance, so its tolerance is no knob.) Timed
//!   on the same 4-band sub-cube and scaled ×9.
//!
//! x = CPU seconds of the evaluating thread per full cube (minimum over repetitions; thread CPU
//! time, so other load on a shared machine inflates it little), y = the largest relative
//! error over the cube entries whose reference is above 1 % of the peak of their (λ, θi) slice
//! (the agreement criterion); the CSV also gives the largest error over all entries
//! divided by that peak.

use crate::ghs_fft::{FftGrid, GhsFft, GhsFftError};
use cuticle_models::fresnel::unpolarized_air;
use cuticle_models::ghs::numeric::{
    fg_hankel_nodes, gauss_legendre, k_norm_hankel_nodes, GaussianAcv,
};
use cuticle_models::ghs::{specular_distance, GhsIncidence, K_RTOL, SERIES_RTOL};
use cuticle_models::model::{Geometry, ModelError};
use std::f64::consts::PI;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The 36 thesis bands (nm).
pub const THESIS_BANDS: [f64; 36] = [
    460., 466., 472., 478., 485., 492., 500., 510., 518., 525., 535., 550., 560., 570., 585., 600.,
    615., 628., 636., 642., 646., 650., 656., 662., 668., 674., 680., 687., 695., 703., 710., 725.,
    740., 750., 765., 780.,
];

/// The view zeniths of the thesis cube (deg).
pub const THESIS_VIEW_ZENITHS: [f64; 10] = [0., 12., 24., 36., 42., 48., 54., 60., 66., 72.];

/// The thesis BRF cube: θi 0…72° step 12 × φ 10…180° step 10 × [`THESIS_VIEW_ZENITHS`] ×
/// `bands` (ordered θi, φ, θr, λ with λ fastest).
pub fn cube_geometries(bands: &[f64]) -> Vec<Geometry> {
    let mut g = Vec::with_capacity(7 * 18 * 10 * bands.len());
    for ti in (0..7).map(|i| i as f64 * 12.0) {
        for phi in (1..=18).map(|i| i as f64 * 10.0) {
            for tr in THESIS_VIEW_ZENITHS {
                for &wl in bands {
                    g.push(Geometry::from_deg(ti, tr, phi, wl));
                }
            }
        }
    }
    g
}

/// The full thesis cube (45 360 geometries).
pub fn thesis_cube() -> Vec<Geometry> {
    cube_geometries(&THESIS_BANDS)
}

/// Failures of the study.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StudyError {
    /// Writing the outputs.
    #[error("ghs study: {path}: {source}")]
    Io {
        /// File.
        path: String,
        /// Cause.
        source: std::io::Error,
    },
    /// A model evaluation failed (a defect: the cube is valid).
    #[error("ghs study: {0}")]
    Model(#[from] ModelError),
    /// The FFT route failed.
    #[error("ghs study: {0}")]
    Fft(#[from] GhsFftError),
    /// Drawing the chart.
    #[cfg(feature = "plot")]
    #[error("ghs study: {0}")]
    Plot(#[from] crate::plot::PlotError),
}

/// One point of the study.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyRow {
    /// Route and knob (the curve).
    pub curve: &'static str,
    /// Knob value (tolerance or grid size).
    pub knob: f64,
    /// CPU seconds per full 45 360-geometry cube, one thread.
    pub seconds_per_cube: f64,
    /// Geometries actually evaluated per timed run.
    pub timed_geometries: usize,
    /// Largest relative error where the reference is above 1 % of its (λ, θi) peak.
    pub max_rel_error: f64,
    /// Largest |error| over all entries divided by the (λ, θi) peak.
    pub max_error_over_peak: f64,
    /// Route-specific work: transforms (FFT), mean nodes per F{G} (Hankel), else 0.
    pub work: f64,
}

/// What [`speed_accuracy_study`] wrote.
#[derive(Clone, Debug)]
pub struct StudyReport {
    /// All points.
    pub rows: Vec<StudyRow>,
    /// The data table.
    pub csv: PathBuf,
    /// PNG and SVG (empty without the `plot` feature).
    pub charts: Vec<PathBuf>,
}

const SIGMA: f64 = 50.0;
const LC: f64 = 1200.0;
const N_W: f64 = 1.5;
/// Bands of the sub-cube used for the slow routes.
const SUB_BANDS: [f64; 4] = [460.0, 550.0, 650.0, 780.0];

/// BRF over `geoms` by the series route with the given knobs.
fn series_cube(geoms: &[Geometry], k_rtol: f64, series_rtol: f64) -> Result<Vec<f64>, ModelError> {
    let mut out = vec![0.0; geoms.len()];
    let mut cur: Option<((u64, u64), GhsIncidence<f64>, f64)> = None;
    for (g, o) in geoms.iter().zip(out.iter_mut()) {
        let key = (g.wavelength_nm.to_bits(), g.theta_i.to_bits());
        if cur.as_ref().map(|c| c.0) != Some(key) {
            // The geometries are sorted by incidence (`by_incidence`): one K per (λ, θi).
            let inc = GhsIncidence::new(SIGMA, LC, g.theta_i, g.wavelength_nm, k_rtol)?;
            cur = Some((key, inc, unpolarized_air(N_W, g.theta_i)));
        }
        let (_, inc, r) = cur.as_ref().expect("set above");
        *o = PI * r * inc.asf_with(g.theta_r, g.phi, series_rtol);
    }
    Ok(out)
}

/// Geometries ordered so each (λ, θi) is contiguous (the series evaluator then computes each K
/// once, as the registry model's cache does).
fn by_incidence(mut g: Vec<Geometry>) -> Vec<Geometry> {
    g.sort_by(|a, b| {
        (a.wavelength_nm, a.theta_i)
            .partial_cmp(&(b.wavelength_nm, b.theta_i))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    g
}

/// BRF by the FFT route.
fn fft_cube(geoms: &[Geometry], n: usize) -> Result<(Vec<f64>, usize), StudyError> {
    let route = GhsFft {
        grid: FftGrid::with_nyquist(n, 2.0)?,
        k_rtol: K_RTOL,
    };
    let mut asf = vec![0.0; geoms.len()];
    let st = route.asf_gaussian(SIGMA, LC, geoms, &mut asf)?;
    let brf = geoms
        .iter()
        .zip(&asf)
        .map(|(g, a)| PI * unpolarized_air(N_W, g.theta_i) * a)
        .collect();
    Ok((brf, st.transforms))
}

/// BRF by the Hankel route with `m` fixed Gauss–Legendre nodes per interval (for K and F{G}),
/// and the mean nodes per F{G}.
fn hankel_cube(geoms: &[Geometry], m: usize) -> (Vec<f64>, f64) {
    let gl = gauss_legendre(m);
    let mut out = vec![0.0; geoms.len()];
    let mut nodes = 0usize;
    let mut cur: Option<((u64, u64), f64, f64, f64)> = None;
    for (g, o) in geoms.iter().zip(out.iter_mut()) {
        let lam = g.wavelength_nm;
        let corr = GaussianAcv { lc_hat: LC / lam };
        let key = (lam.to_bits(), g.theta_i.to_bits());
        if cur.as_ref().map(|c| c.0) != Some(key) {
            let sr = cuticle_models::roughness::sigma_rel(SIGMA, LC, g.theta_i, lam) / lam;
            let k = k_norm_hankel_nodes(&corr, sr, g.theta_i, &gl);
            cur = Some((key, sr, k, unpolarized_air(N_W, g.theta_i)));
        }
        let (_, sr, k, r) = cur.expect("set above");
        let a2 = (2.0 * PI * (g.theta_i.cos() + g.theta_r.cos()) * sr).powi(2);
        let rho = specular_distance(g.theta_i, g.theta_r, g.phi);
        let (fg, nd) = fg_hankel_nodes(&corr, a2, rho, &gl);
        nodes += nd;
        *o = PI * r * k * -(-a2).exp_m1() * fg;
    }
    (out, nodes as f64 / geoms.len().max(1) as f64)
}

/// (max relative error above 1 % of the slice peak, max |error|/peak) of `v` against `reference`.
fn errors(geoms: &[Geometry], v: &[f64], reference: &[f64]) -> (f64, f64) {
    use std::collections::HashMap;
    let mut peak: HashMap<(u64, u64), f64> = HashMap::new();
    for (g, &r) in geoms.iter().zip(reference) {
        let e = peak
            .entry((g.wavelength_nm.to_bits(), g.theta_i.to_bits()))
            .or_insert(0.0);
        *e = e.max(r.abs());
    }
    let (mut rel, mut abs) = (0.0f64, 0.0f64);
    for ((g, &x), &r) in geoms.iter().zip(v).zip(reference) {
        let p = peak[&(g.wavelength_nm.to_bits(), g.theta_i.to_bits())];
        if p <= 0.0 {
            continue;
        }
        let d = (x - r).abs();
        abs = abs.max(d / p);
        if r >= 0.01 * p {
            rel = rel.max(d / r);
        }
    }
    (rel, abs)
}

/// Seconds of CPU time of the calling thread (`CLOCK_THREAD_CPUTIME_ID`), so that other load
/// on a shared machine inflates the timings far less than wall time; wall time where the
/// clock is unavailable.
fn thread_seconds() -> f64 {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: `ts` is a valid, writable timespec and the clock id a constant.
        if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
            return ts.tv_sec as f64 + 1e-9 * ts.tv_nsec as f64;
        }
    }
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    START.get_or_init(Instant::now).elapsed().as_secs_f64()
}

/// Minimum thread CPU time of `f` over repetitions (at least 2, until 1.5 s or 30 runs).
fn time_min<T>(mut f: impl FnMut() -> T) -> (f64, T) {
    let mut best = f64::INFINITY;
    let mut total = 0.0;
    let mut last;
    let mut runs = 0;
    loop {
        let t0 = thread_seconds();
        last = f();
        let dt = thread_seconds() - t0;
        best = best.min(dt);
        total += dt;
        runs += 1;
        if runs >= 30 || (runs >= 2 && total > 1.5) {
            return (best, last);
        }
    }
}

/// Run the study on one thread and write `ghs_speed_accuracy.csv` (+ `.png`, `.svg` with the
/// `plot` feature) into `out_dir` (created if missing). Takes about 1–2 minutes (release build).
///
/// # Errors
/// I/O, chart, or (never for this valid cube) model errors.
pub fn speed_accuracy_study(out_dir: &Path) -> Result<StudyReport, StudyError> {
    const REF_SERIES_RTOL: f64 = 1e-16;
    let full = by_incidence(thesis_cube());
    let sub = by_incidence(cube_geometries(&SUB_BANDS));
    let scale = full.len() as f64 / sub.len() as f64;
    // The reference: K to 1e-12 and the series to its full 1e-16 tail (not the defaults).
    let ref_full = series_cube(&full, 1e-12, REF_SERIES_RTOL)?;
    let ref_sub = series_cube(&sub, 1e-12, REF_SERIES_RTOL)?;
    let mut rows = Vec::new();

    for k in 2..=12 {
        let tol = 10f64.powi(-k);
        let (t, v) = time_min(|| series_cube(&full, tol, SERIES_RTOL));
        let (rel, abs) = errors(&full, &v?, &ref_full);
        rows.push(StudyRow {
            curve: "series: K tolerance",
            knob: tol,
            seconds_per_cube: t,
            timed_geometries: full.len(),
            max_rel_error: rel,
            max_error_over_peak: abs,
            work: 0.0,
        });
    }
    for k in [1, 2, 3, 4, 6, 8, 10, 12, 14, 16] {
        let tol = 10f64.powi(-k);
        let (t, v) = time_min(|| series_cube(&full, K_RTOL, tol));
        let (rel, abs) = errors(&full, &v?, &ref_full);
        rows.push(StudyRow {
            curve: "series: truncation",
            knob: tol,
            seconds_per_cube: t,
            timed_geometries: full.len(),
            max_rel_error: rel,
            max_error_over_peak: abs,
            work: 0.0,
        });
    }
    for n in [128usize, 256, 384, 512, 768, 1024] {
        let (t, r) = time_min(|| fft_cube(&sub, n));
        let (v, transforms) = r?;
        let (rel, abs) = errors(&sub, &v, &ref_sub);
        rows.push(StudyRow {
            curve: "FFT: grid N",
            knob: n as f64,
            seconds_per_cube: t * scale,
            timed_geometries: sub.len(),
            max_rel_error: rel,
            max_error_over_peak: abs,
            work: transforms as f64,
        });
    }
    for m in [2usize, 3, 4, 5, 6, 8, 10, 12] {
        let (t, (v, nodes)) = time_min(|| hankel_cube(&sub, m));
        let (rel, abs) = errors(&sub, &v, &ref_sub);
        rows.push(StudyRow {
            curve: "Hankel: nodes per interval",
            knob: m as f64,
            seconds_per_cube: t * scale,
            timed_geometries: sub.len(),
            max_rel_error: rel,
            max_error_over_peak: abs,
            work: nodes,
        });
    }

    std::fs::create_dir_all(out_dir).map_err(|e| StudyError::Io {
        path: out_dir.display().to_string(),
        source: e,
    })?;
    let csv = out_dir.join("ghs_speed_accuracy.csv");
    write_csv(&csv, &rows).map_err(|e| StudyError::Io {
        path: csv.display().to_string(),
        source: e,
    })?;
    let charts = draw(out_dir, &rows)?;
    Ok(StudyReport { rows, csv, charts })
}

fn write_csv(path: &Path, rows: &[StudyRow]) -> std::io::Result<()> {
    let tmp = path.with_extension("csv.tmp");
    {
        let mut f = std::io::BufWriter::new(std::fs::File::create(&tmp)?);
        writeln!(
            f,
            "# generated by `cuticle study ghs` (cuticle::ghs_study::speed_accuracy_study); \
             one thread, thread CPU time; GHS BRF of sigma 50 nm, lc 1200 nm, n_w 1.5 over the \
             thesis cube (45360 geometries)"
        )?;
        writeln!(
            f,
            "curve,knob,seconds_per_cube,timed_geometries,max_rel_error_above_1pct,max_error_over_peak,work"
        )?;
        for r in rows {
            writeln!(
                f,
                "{},{},{:.6e},{},{:.6e},{:.6e},{}",
                r.curve,
                if r.knob >= 1.0 && r.knob.fract() == 0.0 {
                    format!("{}", r.knob)
                } else {
                    format!("{:e}", r.knob)
                },
                r.seconds_per_cube,
                r.timed_geometries,
                r.max_rel_error,
                r.max_error_over_peak,
                r.work
            )?;
        }
        f.flush()?;
    }
    std::fs::rename(&tmp, path)
}

#[cfg(feature = "plot")]
fn draw(out_dir: &Path, rows: &[StudyRow]) -> Result<Vec<PathBuf>, StudyError> {
    use crate::plot::{line_chart, ChartSpec, Series};
    // log₁₀ of both quantities on linear axes (clean integer ticks), points in knob order;
    // an error of exactly 0 (the reference setting itself) has no logarithm and is left out.
    let mut series: Vec<Series> = Vec::new();
    for r in rows.iter().filter(|r| r.max_rel_error > 0.0) {
        let label = r.curve.to_string();
        let pt = (r.seconds_per_cube.log10(), r.max_rel_error.log10());
        match series.iter_mut().find(|s| s.label == label) {
            Some(s) => s.points.push(pt),
            None => series.push(Series {
                label,
                points: vec![pt],
            }),
        }
    }
    let spec = ChartSpec {
        title: "GHS, thesis BRF cube (45 360 geometries): speed vs accuracy".into(),
        x_label: "log10 CPU seconds per full cube, one thread".into(),
        y_label: "log10 max relative error (where > 1 % of peak)".into(),
        log_x: false,
        log_y: false,
    };
    let paths = line_chart(&out_dir.join("ghs_speed_accuracy"), &spec, &series)?;
    Ok(paths.to_vec())
}

#[cfg(not(feature = "plot"))]
fn draw(_out_dir: &Path, _rows: &[StudyRow]) -> Result<Vec<PathBuf>, StudyError> {
    Ok(Vec::new())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ghs_study_cube_has_thesis_shape() {
        let g = thesis_cube();
        assert_eq!(g.len(), 7 * 18 * 10 * 36);
        assert_eq!(cube_geometries(&SUB_BANDS).len(), 7 * 18 * 10 * 4);
        let s = by_incidence(g);
        // Contiguous incidences: 7 × 36 runs.
        let runs = s
            .windows(2)
            .filter(|w| (w[0].wavelength_nm, w[0].theta_i) != (w[1].wavelength_nm, w[1].theta_i))
            .count()
            + 1;
        assert_eq!(runs, 7 * 36);
    }

    #[test]
    fn ghs_study_knobs_move_errors_as_expected() {
        // A small cube: the series knobs bound their errors, the reference is reproduced by
        // the registry model, and the error metric sees a scaled result.
        let g = by_incidence(cube_geometries(&[550.0]));
        let reference = series_cube(&g, 1e-12, SERIES_RTOL).unwrap();
        let reg = crate::registry::Registry::builtin().unwrap();
        let m = reg.get("ghs").unwrap();
        let mut o = vec![0.0; g.len() * m.outputs().len()];
        m.eval(&[SIGMA, LC, N_W], &g, &mut o).unwrap();
        let brf: Vec<f64> = o.chunks(m.outputs().len()).map(|r| r[2]).collect();
        let (rel, _) = errors(&g, &brf, &reference);
        assert!(rel < 1e-11, "registry vs reference {rel:e}");
        let trunc = series_cube(&g, K_RTOL, 1e-4).unwrap();
        let (rel, _) = errors(&g, &trunc, &reference);
        assert!(rel <= 1.01e-4 && rel > 0.0, "{rel:e}");
        let scaled: Vec<f64> = reference.iter().map(|v| v * (1.0 + 3e-3)).collect();
        let (rel, abs) = errors(&g, &scaled, &reference);
        assert!((rel - 3e-3).abs() < 1e-12 && (abs - 3e-3).abs() < 1e-12);
        let (h, nodes) = hankel_cube(&g[..40], 8);
        let (rel, _) = errors(&g[..40], &h, &reference[..40]);
        assert!(rel < 1e-6 && nodes > 15.0, "{rel:e} {nodes}");
    }
}
