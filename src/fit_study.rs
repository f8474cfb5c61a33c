//! Speed against accuracy for the roughness job (`cuticle study fit`): simulated coffee leaves
//! (SPEC §11, [`crate::recovery::simulate_leaf`]) fitted by every method — bounded LM at 1, 4,
//! 12 and 36 bands (model fidelity: bands used), and at 4 bands L-BFGS, Nelder–Mead, particle
//! swarm (argmin, same objective) and the ensemble sampler's posterior median — each a point at
//! (median wall time per leaf, RMSE of σs against the truth). Writes the table (CSV) and the
//! chart (PNG/SVG, log–log) when the `plot` feature is on.

use crate::demo::THESIS_BANDS;
use crate::fit::{fit_lm, fit_other, FitSummary};
use crate::recovery::{diffuse_c, simulate_leaf, SPECIES};
use crate::registry::Registry;
use crate::sample::{sample, SampleSpec};
use crate::solve::other::OtherSolver;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// A method of the study.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum Method {
    /// Bounded LM using this many bands.
    Lm(usize),
    /// argmin L-BFGS (4 bands).
    Lbfgs,
    /// argmin Nelder–Mead (4 bands).
    NelderMead,
    /// argmin particle swarm (4 bands).
    Pso,
    /// Ensemble MCMC posterior median (4 bands, ≤ 3000 steps).
    Mcmc,
}

impl Method {
    /// Every method of the study.
    pub fn all() -> Vec<Method> {
        vec![
            Method::Lm(1),
            Method::Lm(4),
            Method::Lm(12),
            Method::Lm(36),
            Method::Lbfgs,
            Method::NelderMead,
            Method::Pso,
            Method::Mcmc,
        ]
    }
    fn bands(self) -> Vec<f64> {
        let n = match self {
            Method::Lm(n) => n,
            _ => 4,
        };
        match n {
            1 => vec![550.0],
            4 => vec![460.0, 550.0, 662.0, 780.0],
            n if n >= THESIS_BANDS.len() => THESIS_BANDS.to_vec(),
            n => (0..n)
                .map(|i| THESIS_BANDS[i * (THESIS_BANDS.len() - 1) / (n - 1).max(1)])
                .collect(),
        }
    }
    /// Label in the table and chart.
    pub fn label(self) -> String {
        match self {
            Method::Lm(n) => format!("LM, {n} bands"),
            Method::Lbfgs => "L-BFGS, 4 bands".into(),
            Method::NelderMead => "Nelder-Mead, 4 bands".into(),
            Method::Pso => "particle swarm, 4 bands".into(),
            Method::Mcmc => "ensemble MCMC median, 4 bands".into(),
        }
    }
}

/// One point of the chart.
#[derive(Clone, Debug, Serialize)]
pub struct StudyPoint {
    /// Method.
    pub method: String,
    /// Bands used.
    pub bands: usize,
    /// Leaves.
    pub leaves: usize,
    /// Median wall time per leaf (s).
    pub median_seconds: f64,
    /// RMSE of σs against the truth (nm).
    pub rmse_nm: f64,
    /// Largest |σ̂ − σ| (nm).
    pub max_abs_nm: f64,
    /// Fits that did not converge (still counted in the errors).
    pub not_converged: usize,
}

/// Run the study on `leaves` coffee leaves (seeded) with `methods`, writing
/// `fit_speed_accuracy.csv` (and the chart) into `out_dir`.
///
/// # Errors
/// I/O, a set-up failure, in words.
pub fn run(
    leaves: usize,
    seed: u64,
    methods: &[Method],
    out_dir: &Path,
) -> Result<(Vec<StudyPoint>, Vec<PathBuf>), String> {
    if leaves == 0 {
        return Err("--leaves 0: give at least 1".into());
    }
    std::fs::create_dir_all(out_dir).map_err(|e| format!("`{}`: {e}", out_dir.display()))?;
    let reg = Registry::builtin().map_err(|e| e.to_string())?;
    let mirror = reg.get("leaf_mirror").map_err(|e| e.to_string())?;
    let coffee = SPECIES[0];
    let mut points = Vec::new();
    for &m in methods {
        let bands = m.bands();
        let c = diffuse_c(&reg, &bands)?;
        let mut times = Vec::with_capacity(leaves);
        let mut errs = Vec::with_capacity(leaves);
        let mut not_converged = 0;
        for leaf in 0..leaves {
            let s = seed.wrapping_mul(1_000_003).wrapping_add(leaf as u64);
            let (truth, obs, spec) = simulate_leaf(&mirror, &c, &coffee, &bands, 0.02, s)?;
            let t0 = std::time::Instant::now();
            let est = match m {
                Method::Lm(_) | Method::Lbfgs | Method::NelderMead | Method::Pso => {
                    let f: FitSummary = match m {
                        Method::Lm(_) => fit_lm(mirror.clone(), obs, &spec),
                        Method::Lbfgs => {
                            fit_other(mirror.clone(), obs, &spec, &OtherSolver::lbfgs())
                        }
                        Method::NelderMead => {
                            fit_other(mirror.clone(), obs, &spec, &OtherSolver::nelder_mead())
                        }
                        _ => fit_other(mirror.clone(), obs, &spec, &OtherSolver::particle_swarm()),
                    }
                    .map_err(|e| e.to_string())?;
                    not_converged += usize::from(!f.success);
                    f.params
                        .iter()
                        .find(|p| p.name == "sigma_nm")
                        .map_or(f64::NAN, |p| p.value)
                }
                Method::Mcmc => {
                    let r = sample(
                        mirror.clone(),
                        obs,
                        &SampleSpec {
                            fit: spec,
                            max_steps: 3000,
                            seed: s,
                            ..SampleSpec::default()
                        },
                    )
                    .map_err(|e| e.to_string())?;
                    not_converged += usize::from(!r.converged);
                    r.params
                        .iter()
                        .find(|p| p.name == "sigma_nm")
                        .map_or(f64::NAN, |p| p.median)
                }
            };
            times.push(t0.elapsed().as_secs_f64());
            errs.push(est - truth);
        }
        times.sort_by(f64::total_cmp);
        let n = errs.len() as f64;
        points.push(StudyPoint {
            method: m.label(),
            bands: bands.len(),
            leaves,
            median_seconds: times[times.len() / 2],
            rmse_nm: (errs.iter().map(|e| e * e).sum::<f64>() / n).sqrt(),
            max_abs_nm: errs.iter().map(|e| e.abs()).fold(0.0, f64::max),
            not_converged,
        });
    }
    let mut csv = String::from(
        "# generated by `cuticle study fit`; do not edit\nmethod,bands,leaves,median_seconds,rmse_nm,max_abs_nm,not_converged\n",
    );
    for p in &points {
        csv.push_str(&format!(
            "{},{},{},{:?},{:?},{:?},{}\n",
            p.method, p.bands, p.leaves, p.median_seconds, p.rmse_nm, p.max_abs_nm, p.not_converged
        ));
    }
    let path = out_dir.join("fit_speed_accuracy.csv");
    crate::data::write_atomic(&path, csv.as_bytes())
        .map_err(|e| format!("`{}`: {e}", path.display()))?;
    let mut files = vec![path];
    #[cfg(feature = "plot")]
    {
        use crate::plot::{line_chart, ChartSpec, Series};
        let mut series = Vec::new();
        let lm: Vec<(f64, f64)> = points
            .iter()
            .filter(|p| p.method.starts_with("LM"))
            .map(|p| (p.median_seconds, p.rmse_nm))
            .collect();
        if !lm.is_empty() {
            series.push(Series {
                label: "LM, 1 / 4 / 12 / 36 bands".into(),
                points: lm,
            });
        }
        for p in points.iter().filter(|p| !p.method.starts_with("LM")) {
            series.push(Series {
                label: p.method.clone(),
                points: vec![(p.median_seconds, p.rmse_nm)],
            });
        }
        let spec = ChartSpec {
            title: format!(
                "roughness job: speed vs accuracy ({leaves} simulated coffee leaves, 2 % noise)"
            ),
            x_label: "median wall time per leaf (s)".into(),
            y_label: "RMSE of σs against the truth (nm)".into(),
            log_x: true,
            log_y: true,
        };
        let chart = line_chart(&out_dir.join("fit_speed_accuracy"), &spec, &series)
            .map_err(|e| e.to_string())?;
        files.extend(chart);
    }
    Ok((points, files))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_study_lm_accuracy_improves_with_bands_and_lbfgs_matches_lm() {
        let dir = std::env::temp_dir().join(format!("cuticle-fit-study-{}", std::process::id()));
        let (pts, files) = run(
            3,
            4,
            &[Method::Lm(1), Method::Lm(12), Method::Lm(4), Method::Lbfgs],
            &dir,
        )
        .unwrap();
        assert_eq!(pts.len(), 4);
        // More bands, more information: the 12-band error is below the 1-band error.
        assert!(pts[1].rmse_nm < pts[0].rmse_nm, "{pts:?}");
        // L-BFGS on the same objective reaches the LM optimum (same leaves, same data).
        assert!((pts[3].rmse_nm - pts[2].rmse_nm).abs() < 0.05 * pts[2].rmse_nm.max(1e-3));
        assert!(files.iter().all(|f| f.exists()));
        std::fs::remove_dir_all(&dir).ok();
    }
}
