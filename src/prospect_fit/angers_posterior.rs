//! Posterior medians on ANGERS (`cuticle validate angers --posterior`): every leaf's
//! PROSPECT-D posterior sampled on each configuration of the study, and the accuracy of the
//! posterior medians, the coverage of the credible intervals and the sampler's convergence.
//!
//! # Posterior
//!
//! Per leaf and configuration (window and free set as in [`super::angers`]):
//! - the likelihood is Gaussian per band, with one noise level per face: σ_R for every
//!   reflectance band and σ_T for every transmittance band, set to the RMSE of that face at the
//!   SPEC §9 merit optimum (the study's least-squares inversion). ANGERS gives no measurement
//!   σ, so the scale is taken from the data (empirical Bayes); with ~2000 bands per face the
//!   posterior of a fitted scale would be within ~2 % of it anyway. With
//!   [`ResidualCorrelation::White`] the bands are independent; with
//!   [`ResidualCorrelation::Ar1`] each face's σ is further scaled by √((1+ρ)/(1−ρ)), ρ the
//!   lag-1 autocorrelation of that face's residuals at the mode (≈ 0.99 on ANGERS: the misfit
//!   is smooth), which counts ~(1−ρ)/(1+ρ) of the bands as independent information;
//! - priors are uniform over the model's physical ranges (the inversion's bounds); held
//!   parameters keep the study's values (Cbrown 0, α 40°, the window conventions);
//! - the ensemble sampler (`cuticle sample`'s default moves,
//!   [`MoveSet::for_dim`](crate::solve::mcmc::MoveSet::for_dim): Student-t 0.7 + DE 0.2 +
//!   snooker 0.1 at these ≤ 6 free parameters; max(32, 4·dim) walkers) starts around the
//!   posterior mode (LM) and stops once the chain is longer than `tau_factor`·τ with τ stable,
//!   or at `max_steps` (then the row says it did not converge, and why).
//!
//! The point of the study is the one the issue asks for: do posterior medians reach the
//! published accuracy, and do the intervals mean anything against measured contents? They
//! are narrow with independent residuals: PROSPECT's misfit of a real leaf is spectrally
//! correlated model error, not white noise, so a white-noise likelihood over 2000 bands makes
//! the posterior far narrower than the error against the laboratory contents. The coverage
//! columns measure that, and the AR(1) likelihood's.

use super::angers::{accuracy, AngersLeaf, Config, Measured, Quantity, SummaryRow};
use super::{invert_leaf, FreeSet, InvertOptions};
use crate::fit::FitSpec;
use crate::problem::Observation;
use crate::sample::{sample, ResidualCorrelation, SampleSpec};
use cuticle_models::prospect_d::PARAMS;
use cuticle_models::Geometry;
use rayon::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// Sampler settings of the study.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PosteriorOptions {
    /// Most steps per leaf and configuration.
    pub max_steps: u64,
    /// Stop rule: chain length in units of τ.
    pub tau_factor: f64,
    /// Base seed; leaf `i`, configuration `c` uses `seed + 16 i + c`.
    pub seed: u64,
    /// Independent residuals (σ = each face's RMSE) or AR(1): each face's σ scaled by
    /// √((1+ρ)/(1−ρ)), ρ the lag-1 autocorrelation of its residuals at the mode
    /// ([`ResidualCorrelation`]).
    pub residual_correlation: ResidualCorrelation,
}

impl Default for PosteriorOptions {
    fn default() -> Self {
        Self {
            max_steps: 6000,
            tau_factor: 50.0,
            seed: 1,
            residual_correlation: ResidualCorrelation::White,
        }
    }
}

/// The posterior summary of one parameter (model units).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ParamPosterior {
    /// Parameter name (`n`, `cab`, …).
    pub name: String,
    /// Value at the merit optimum (the study's inversion).
    pub point: f64,
    /// Posterior median.
    pub median: f64,
    /// 2.5 % quantile.
    pub q025: f64,
    /// 16 % quantile.
    pub q16: f64,
    /// 84 % quantile.
    pub q84: f64,
    /// 97.5 % quantile.
    pub q975: f64,
    /// Bulk effective sample size.
    pub ess_bulk: f64,
    /// Split R̂.
    pub rhat: f64,
}

/// One leaf's posterior on one configuration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LeafPosterior {
    /// Noise level of the reflectance bands (RMSE of R at the merit optimum).
    pub sigma_r: f64,
    /// Noise level of the transmittance bands.
    pub sigma_t: f64,
    /// Lag-1 autocorrelation of the reflectance residuals at the mode (before any scaling).
    pub rho_r: f64,
    /// Lag-1 autocorrelation of the transmittance residuals at the mode.
    pub rho_t: f64,
    /// Factor applied to σ_R (1 with independent residuals).
    pub factor_r: f64,
    /// Factor applied to σ_T.
    pub factor_t: f64,
    /// Free parameters.
    pub params: Vec<ParamPosterior>,
    /// Walkers.
    pub walkers: usize,
    /// Steps made.
    pub steps: u64,
    /// Mean acceptance fraction.
    pub acceptance: f64,
    /// Largest τ (steps).
    pub tau_max: f64,
    /// Whether the stop rule was met (with every R̂ below the sampler's limit).
    pub converged: bool,
    /// Why the run stopped.
    pub stop_reason: String,
    /// Sampler warnings.
    pub warnings: Vec<String>,
    /// Wall time (s) of the inversion and the sampling.
    pub seconds: f64,
}

impl LeafPosterior {
    /// The summary of parameter `name`, when it was free.
    pub fn param(&self, name: &str) -> Option<&ParamPosterior> {
        self.params.iter().find(|p| p.name == name)
    }
}

/// One row of the study.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PosteriorRow {
    /// Leaf id.
    pub leaf_id: String,
    /// Species.
    pub species: String,
    /// Configuration name.
    pub config: String,
    /// Measured contents.
    pub measured: Measured,
    /// The posterior, or why it could not be sampled.
    pub result: Result<LeafPosterior, String>,
}

/// Accuracy of the posterior medians and coverage of the intervals, one quantity on one
/// configuration.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PosteriorSummaryRow {
    /// RMSE, bias, R² of the posterior medians and the published bar.
    pub medians: SummaryRow,
    /// RMSE of the merit-optimum point estimates on the same leaves.
    pub rmse_point: f64,
    /// Fraction of leaves whose measured content is inside the central 68 % interval.
    pub cover68: f64,
    /// … inside the central 95 % interval.
    pub cover95: f64,
    /// Median width of the 95 % interval (table unit).
    pub width95_median: f64,
    /// Median bulk ESS of this parameter over the leaves.
    pub ess_median: f64,
}

/// The study's results.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PosteriorStudy {
    /// Configurations run.
    pub configs: Vec<Config>,
    /// Sampler settings.
    pub options: PosteriorOptions,
    /// Leaf order, then configuration order.
    pub rows: Vec<PosteriorRow>,
    /// Per configuration and quantity.
    pub summary: Vec<PosteriorSummaryRow>,
    /// Leaves.
    pub n_leaves: usize,
    /// Runs that met the stop rule.
    pub n_converged: usize,
    /// Runs that could not be made.
    pub n_failed: usize,
    /// Wall time, s.
    pub wall_s: f64,
    /// rayon threads.
    pub threads: usize,
}

impl PosteriorStudy {
    /// Every published bar that applies is met by the posterior medians.
    pub fn all_met(&self) -> bool {
        self.summary.iter().all(|s| s.medians.met != Some(false))
    }
}

/// Sample one leaf on one configuration (module doc).
///
/// # Errors
/// In words: an inversion or sampler set-up refusal (bad spectra, an empty window).
pub fn sample_leaf(
    leaf: &AngersLeaf,
    config: &Config,
    options: &PosteriorOptions,
    seed: u64,
) -> Result<LeafPosterior, String> {
    let t0 = Instant::now();
    let (lo, hi) = config.window_nm;
    let inv =
        invert_leaf(&leaf.spectra, &InvertOptions::window(lo, hi)).map_err(|e| e.to_string())?;
    let in_window = |w: f64| w >= lo && w <= hi;
    let mut obs = Vec::new();
    let faces = [
        (&leaf.spectra.reflectance, 0usize, inv.rmse_r),
        (&leaf.spectra.transmittance, 1usize, inv.rmse_t),
    ];
    let mut sig = [f64::NAN; 2];
    for (spec, output, rmse) in faces {
        let pts: Vec<&(f64, f64)> = spec.iter().filter(|p| in_window(p.0)).collect();
        if pts.is_empty() {
            continue;
        }
        let s =
            rmse.filter(|s| s.is_finite() && *s > 0.0).ok_or_else(|| {
                format!(
                "the {} RMSE at the merit optimum is {rmse:?}: no noise level for the likelihood",
                if output == 0 { "reflectance" } else { "transmittance" }
            )
            })?;
        sig[output] = s;
        obs.extend(pts.into_iter().map(|&(w, v)| Observation {
            geom: Geometry {
                wavelength_nm: w,
                ..Default::default()
            },
            output,
            value: v,
            sigma: s,
        }));
    }
    let free = FreeSet::for_window(lo, hi);
    let free_names = free.names();
    let mut fit = FitSpec {
        free: free_names.iter().map(|s| s.to_string()).collect(),
        ..Default::default()
    };
    for p in &inv.params {
        if free_names.contains(&p.name) {
            fit.start.push((p.name.to_string(), p.value));
        } else {
            fit.fixed.push((p.name.to_string(), p.value));
        }
    }
    let spec = SampleSpec {
        fit,
        max_steps: options.max_steps,
        tau_factor: options.tau_factor,
        seed,
        moves: None,
        residual_correlation: options.residual_correlation,
        ..Default::default()
    };
    let model: Arc<dyn cuticle_models::model::Model> =
        Arc::new(cuticle_models::prospect_d::ProspectD);
    let rep = sample(model, obs, &spec).map_err(|e| e.to_string())?;
    let params = rep
        .params
        .iter()
        .map(|p| ParamPosterior {
            name: p.name.clone(),
            point: inv.value(&p.name).unwrap_or(f64::NAN),
            median: p.median,
            q025: p.q025,
            q16: p.q16,
            q84: p.q84,
            q975: p.q975,
            ess_bulk: p.ess_bulk,
            rhat: p.rhat,
        })
        .collect();
    let corr = |name: &str| rep.output_correlation.iter().find(|c| c.output == name);
    let rho = |name: &str| corr(name).map_or(f64::NAN, |c| c.rho);
    let factor = |name: &str| corr(name).filter(|c| c.applied).map_or(1.0, |c| c.factor);
    Ok(LeafPosterior {
        sigma_r: sig[0],
        sigma_t: sig[1],
        rho_r: rho("reflectance"),
        rho_t: rho("transmittance"),
        factor_r: factor("reflectance"),
        factor_t: factor("transmittance"),
        params,
        walkers: rep.walkers,
        steps: rep.steps,
        acceptance: rep.acceptance,
        tau_max: rep.tau_max,
        converged: rep.converged,
        stop_reason: rep.stop_reason,
        warnings: rep.warnings,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Sample every leaf on every configuration (leaves × configurations in parallel, rayon),
/// calling `progress(done, total)` after each run, and summarise.
pub fn run_posterior_study(
    leaves: &[AngersLeaf],
    configs: &[Config],
    options: &PosteriorOptions,
    progress: &(dyn Fn(usize, usize) + Sync),
) -> PosteriorStudy {
    let t0 = Instant::now();
    let total = leaves.len() * configs.len();
    let done = AtomicUsize::new(0);
    let rows: Vec<PosteriorRow> = (0..total)
        .into_par_iter()
        .map(|k| {
            let (i, c) = (k / configs.len(), k % configs.len());
            let (leaf, config) = (&leaves[i], &configs[c]);
            let seed = options.seed.wrapping_add(16 * i as u64 + c as u64);
            let result = sample_leaf(leaf, config, options, seed);
            progress(done.fetch_add(1, Ordering::Relaxed) + 1, total);
            PosteriorRow {
                leaf_id: leaf.id.clone(),
                species: leaf.species.clone(),
                config: config.name.clone(),
                measured: leaf.measured.clone(),
                result,
            }
        })
        .collect();
    let mut summary = Vec::new();
    for c in configs {
        let of_cfg: Vec<&PosteriorRow> = rows.iter().filter(|r| r.config == c.name).collect();
        for &(q, bar) in &c.targets {
            summary.push(summarise(q, &c.name, &of_cfg, bar));
        }
    }
    let ok = || rows.iter().filter_map(|r| r.result.as_ref().ok());
    PosteriorStudy {
        configs: configs.to_vec(),
        options: options.clone(),
        n_leaves: leaves.len(),
        n_converged: ok().filter(|p| p.converged).count(),
        n_failed: rows.iter().filter(|r| r.result.is_err()).count(),
        rows,
        summary,
        wall_s: t0.elapsed().as_secs_f64(),
        threads: rayon::current_num_threads(),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn summarise(
    q: Quantity,
    config: &str,
    rows: &[&PosteriorRow],
    bar: Option<f64>,
) -> PosteriorSummaryRow {
    let f = q.factor();
    // (posterior summary, measured) per leaf with both.
    let items: Vec<(&ParamPosterior, f64)> = rows
        .iter()
        .filter_map(|r| {
            let p = r.result.as_ref().ok()?.param(q.param())?;
            Some((p, q.measured(&r.measured)?))
        })
        .collect();
    let medians: Vec<(f64, f64)> = items.iter().map(|(p, m)| (p.median * f, *m)).collect();
    let points: Vec<(f64, f64)> = items.iter().map(|(p, m)| (p.point * f, *m)).collect();
    let n = items.len().max(1) as f64;
    let inside = |lo: fn(&ParamPosterior) -> f64, hi: fn(&ParamPosterior) -> f64| {
        items
            .iter()
            .filter(|(p, m)| lo(p) * f <= *m && *m <= hi(p) * f)
            .count() as f64
            / n
    };
    PosteriorSummaryRow {
        medians: accuracy(q, config, &medians, bar),
        rmse_point: accuracy(q, config, &points, None).rmse,
        cover68: inside(|p| p.q16, |p| p.q84),
        cover95: inside(|p| p.q025, |p| p.q975),
        width95_median: median(items.iter().map(|(p, _)| (p.q975 - p.q025) * f).collect()),
        ess_median: median(items.iter().map(|(p, _)| p.ess_bulk).collect()),
    }
}

fn num(v: f64) -> String {
    if v.is_finite() {
        format!("{v}")
    } else {
        String::new()
    }
}

/// The per-leaf table as CSV: one row per leaf and configuration; per PROSPECT-D parameter
/// (EWT, LMA in mg cm⁻²) the merit-optimum value, the posterior median and its 2.5/16/84/97.5 %
/// quantiles and bulk ESS (empty where the parameter was held); the noise levels, sampler
/// steps, τ, acceptance, convergence and the stop reason.
pub fn posterior_leaf_csv(study: &PosteriorStudy) -> String {
    let names: Vec<&str> = PARAMS[..7]
        .iter()
        .map(|p| p.name)
        .filter(|n| *n != "cbrown")
        .collect();
    let mut s = String::from("leaf_id,species,config");
    for n in &names {
        let _ = write!(
            s,
            ",{n}_point,{n}_median,{n}_q025,{n}_q16,{n}_q84,{n}_q975,{n}_ess"
        );
    }
    s.push_str(
        ",measured_cab_ug_cm2,measured_car_ug_cm2,measured_ewt_mg_cm2,measured_lma_mg_cm2,\
         sigma_r,sigma_t,rho_r,rho_t,sigma_factor_r,sigma_factor_t,walkers,steps,tau_max,\
         acceptance,converged,stop_reason,seconds\n",
    );
    for row in &study.rows {
        let _ = write!(s, "{},{},{}", row.leaf_id, row.species, row.config);
        let m = &row.measured;
        let meas = [
            m.cab,
            m.car,
            m.ewt_g_cm2.map(|v| v * 1000.0),
            m.lma_g_cm2.map(|v| v * 1000.0),
        ];
        match &row.result {
            Ok(p) => {
                for n in &names {
                    let f = if matches!(*n, "cw" | "cm") {
                        1000.0
                    } else {
                        1.0
                    };
                    match p.param(n) {
                        Some(q) => {
                            let _ = write!(
                                s,
                                ",{},{},{},{},{},{},{:.0}",
                                q.point * f,
                                q.median * f,
                                q.q025 * f,
                                q.q16 * f,
                                q.q84 * f,
                                q.q975 * f,
                                q.ess_bulk
                            );
                        }
                        None => s.push_str(",,,,,,,"),
                    }
                }
                for v in meas {
                    let _ = write!(s, ",{}", v.map(num).unwrap_or_default());
                }
                let _ = writeln!(
                    s,
                    ",{},{},{:.5},{:.5},{:.4},{:.4},{},{},{:.2},{:.4},{},{},{:.3}",
                    p.sigma_r,
                    p.sigma_t,
                    p.rho_r,
                    p.rho_t,
                    p.factor_r,
                    p.factor_t,
                    p.walkers,
                    p.steps,
                    p.tau_max,
                    p.acceptance,
                    p.converged,
                    p.stop_reason.replace(',', ";"),
                    p.seconds
                );
            }
            Err(e) => {
                s.push_str(&",".repeat(7 * names.len()));
                for v in meas {
                    let _ = write!(s, ",{}", v.map(num).unwrap_or_default());
                }
                let _ = writeln!(s, ",,,,,,,,,,,false,refused: {},", e.replace(',', ";"));
            }
        }
    }
    s
}

/// The summary as text: per configuration and quantity the RMSE of the posterior medians
/// against the published bar (met / missed by how much), the merit optimum's RMSE beside it,
/// the coverage of the 68 % and 95 % intervals and the median ESS; then convergence and time.
pub fn posterior_summary_text(study: &PosteriorStudy) -> String {
    let mut s = String::new();
    let likelihood = match study.options.residual_correlation {
        ResidualCorrelation::White => "independent residuals",
        ResidualCorrelation::Ar1 => {
            "AR(1) residuals: each σ × √((1+ρ)/(1−ρ)), ρ = lag-1 autocorrelation of that face's \
             residuals at the mode"
        }
    };
    let _ = writeln!(
        s,
        "PROSPECT-D posterior of ANGERS ({} leaves), R and T, σ_R and σ_T = each face's RMSE at the \
         merit optimum, {likelihood}; uniform priors over the model ranges; published accuracy: \
         SPEC §9",
        study.n_leaves
    );
    let (rhos, factors): (Vec<f64>, Vec<f64>) = study
        .rows
        .iter()
        .filter_map(|r| r.result.as_ref().ok())
        .flat_map(|p| [(p.rho_r, p.factor_r), (p.rho_t, p.factor_t)])
        .unzip();
    let _ = writeln!(
        s,
        "residual lag-1 autocorrelation at the mode, median over faces: {:.4}; σ factor applied, \
         median: {:.2}",
        median(rhos),
        median(factors)
    );
    let _ = writeln!(
        s,
        "{:<4} {:<10} {:>4} {:>13} {:>11} {:>8} {:>6} {:>6} {:>6} {:>9} {:>7}  verdict",
        "",
        "config",
        "n",
        "RMSE(median)",
        "RMSE(point)",
        "bias",
        "R²",
        "cov68",
        "cov95",
        "width95",
        "ESS"
    );
    for r in &study.summary {
        let m = &r.medians;
        let verdict = match (m.bar, m.met) {
            (Some(b), Some(true)) => format!("met (bar {b})"),
            (Some(b), _) => format!(
                "MISSED bar {b} by {:.2} {} ({:.0} %)",
                m.rmse - b,
                m.quantity.unit(),
                100.0 * (m.rmse - b) / b
            ),
            _ => "no bar".into(),
        };
        let _ = writeln!(
            s,
            "{:<4} {:<10} {:>4} {:>13.3} {:>11.3} {:>8.3} {:>6.3} {:>6.3} {:>6.3} {:>9.4} {:>7.0}  {verdict}",
            m.quantity.name(),
            m.config,
            m.n,
            m.rmse,
            r.rmse_point,
            m.bias,
            m.r2,
            r.cover68,
            r.cover95,
            r.width95_median,
            r.ess_median
        );
    }
    let runs = study.rows.len();
    let steps = median(
        study
            .rows
            .iter()
            .filter_map(|r| r.result.as_ref().ok().map(|p| p.steps as f64))
            .collect(),
    );
    let _ = writeln!(
        s,
        "units: Cab, Car µg cm⁻²; EWT, LMA mg cm⁻². cov68/cov95: fraction of leaves whose measured \
         content lies in the central 68 %/95 % interval; width95: median 95 % interval width"
    );
    let _ = writeln!(
        s,
        "runs: {runs} ({} leaves × {} configs), converged {}, not converged {}, refused {}; \
         median steps {steps:.0} (limit {}, stop at {} τ); seeds {}+16·leaf+config",
        study.n_leaves,
        study.configs.len(),
        study.n_converged,
        runs - study.n_converged - study.n_failed,
        study.n_failed,
        study.options.max_steps,
        study.options.tau_factor,
        study.options.seed
    );
    let _ = writeln!(
        s,
        "wall time: {:.1} s on {} threads",
        study.wall_s, study.threads
    );
    if study.all_met() {
        s.push_str("every published bar is met by the posterior medians\n");
    } else {
        s.push_str("some published bars are MISSED by the posterior medians\n");
    }
    s
}

/// The summary as CSV (one row per configuration and quantity).
pub fn posterior_summary_csv(study: &PosteriorStudy) -> String {
    let mut s = String::from(
        "quantity,config,n,rmse_median,rmse_point,bias,r2,cover68,cover95,width95_median,ess_median,bar,met\n",
    );
    for r in &study.summary {
        let m = &r.medians;
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{},{}",
            m.quantity.name(),
            m.config,
            m.n,
            num(m.rmse),
            num(r.rmse_point),
            num(m.bias),
            num(m.r2),
            r.cover68,
            r.cover95,
            num(r.width95_median),
            num(r.ess_median),
            m.bar.map(num).unwrap_or_default(),
            m.met.map(|b| b.to_string()).unwrap_or_default()
        );
    }
    s
}
