//! Fitting a registered model to observations (the `cuticle fit` job): parameter set-up from
//! the command line (`--free`, `--fix`, `--bounds`), the bounded LM solve, and the fit report in
//! two forms — one line ([`FitSummary::brief`]) and full ([`FitSummary::full`]) — plus JSON.
//!
//! Information criteria assume Gaussian errors with the given σ: AIC = χ² + 2k,
//! BIC = χ² + k ln n (additive constants dropped; compare them only between models fitted to
//! the same data). k counts varied parameters (per-band ones once per band).

use crate::problem::{FitProblem, Observation, ProblemError, Role};
use crate::solve::lm::{self, LmReport, LmSettings};
use cuticle_models::model::Model;
use serde::Serialize;
use std::sync::Arc;

/// What the user asked to vary, fix and bound.
#[derive(Clone, Debug, Default)]
pub struct FitSpec {
    /// Parameters to vary (scalar). Empty: the model's default free set.
    pub free: Vec<String>,
    /// Parameters to vary per band.
    pub per_band: Vec<String>,
    /// Parameters held at a value.
    pub fixed: Vec<(String, f64)>,
    /// Start values.
    pub start: Vec<(String, f64)>,
    /// Narrowed bounds.
    pub bounds: Vec<(String, f64, f64)>,
}

/// Fit set-up errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum FitError {
    /// A name that is not a parameter of the model.
    #[error("model `{model}` has no parameter `{name}` (used in {option}); `cuticle models show {model}` lists them")]
    UnknownParameter {
        /// Model id.
        model: String,
        /// Name.
        name: String,
        /// The option it came from.
        option: &'static str,
    },
    /// Contradictory options.
    #[error("parameter `{name}`: {reason}")]
    Conflict {
        /// Name.
        name: String,
        /// What clashes and the fix.
        reason: String,
    },
    /// The problem could not be built.
    #[error(transparent)]
    Problem(#[from] ProblemError),
    /// The solver refused to start.
    #[error("solver: {0}")]
    Solver(String),
}

/// The default free set when the user names none: the roughness-like parameters (σs, slope)
/// and every per-band parameter (`k_l`), as the thesis fit does (SPEC §8).
pub fn default_free(model: &dyn Model) -> (Vec<String>, Vec<String>) {
    let mut free = Vec::new();
    let mut per_band = Vec::new();
    for s in model.params() {
        if s.per_band {
            per_band.push(s.name.to_string());
        } else if matches!(s.name, "sigma_nm" | "slope" | "spec_slope") {
            free.push(s.name.to_string());
        }
    }
    (free, per_band)
}

/// Parameter roles from a spec.
///
/// # Errors
/// Unknown names, a parameter both fixed and free.
pub fn roles(model: &dyn Model, spec: &FitSpec) -> Result<Vec<Role>, FitError> {
    let known = |n: &str, option: &'static str| -> Result<(), FitError> {
        if model.params().iter().any(|p| p.name == n) {
            Ok(())
        } else {
            Err(FitError::UnknownParameter {
                model: model.id().into(),
                name: n.into(),
                option,
            })
        }
    };
    let (free, per_band) = if spec.free.is_empty() && spec.per_band.is_empty() {
        let (f, p) = default_free(model);
        let fixed: Vec<&str> = spec.fixed.iter().map(|(n, _)| n.as_str()).collect();
        (
            f.into_iter()
                .filter(|n| !fixed.contains(&n.as_str()))
                .collect(),
            p.into_iter()
                .filter(|n| !fixed.contains(&n.as_str()))
                .collect(),
        )
    } else {
        (spec.free.clone(), spec.per_band.clone())
    };
    for n in &free {
        known(n, "--free")?;
    }
    for n in &per_band {
        known(n, "--per-band")?;
    }
    for (n, _) in &spec.fixed {
        known(n, "--fix")?;
        if free.contains(n) || per_band.contains(n) {
            return Err(FitError::Conflict {
                name: n.clone(),
                reason: "both fixed and free; give it in one place".into(),
            });
        }
    }
    for (n, _) in &spec.start {
        known(n, "--start")?;
    }
    let value = |n: &str, default: f64| -> f64 {
        spec.fixed
            .iter()
            .chain(&spec.start)
            .find(|(m, _)| m == n)
            .map(|(_, v)| *v)
            .unwrap_or(default)
    };
    Ok(model
        .params()
        .iter()
        .map(|s| {
            let v = value(s.name, s.default);
            if per_band.iter().any(|n| n == s.name) {
                Role::PerBand(v)
            } else if free.iter().any(|n| n == s.name) {
                Role::Free(v)
            } else {
                Role::Fixed(v)
            }
        })
        .collect())
}

/// One fitted parameter in the report.
#[derive(Clone, Debug, Serialize)]
pub struct FittedParam {
    /// Name (`k_l[550]` for per-band).
    pub name: String,
    /// Value.
    pub value: f64,
    /// Standard error.
    pub stderr: Option<f64>,
    /// Why the standard error is missing, in words.
    pub stderr_missing: Option<String>,
    /// Bound state.
    pub bound: String,
}

impl FittedParam {
    /// `name = value ± stderr`, or `name = value (no stderr: why)` — one parameter of a one-line
    /// report.
    pub fn brief(&self) -> String {
        match self.stderr {
            Some(se) => format!("{} = {:.6} ± {:.3e}", self.name, self.value, se),
            None => format!(
                "{} = {:.6} (no stderr: {})",
                self.name,
                self.value,
                self.stderr_missing.as_deref().unwrap_or("?")
            ),
        }
    }
}

/// A fit report.
#[derive(Clone, Debug, Serialize)]
pub struct FitSummary {
    /// Model id.
    pub model: String,
    /// Solver id.
    pub solver: &'static str,
    /// Parameters.
    pub params: Vec<FittedParam>,
    /// χ² with the given σ.
    pub chi2: f64,
    /// Degrees of freedom.
    pub dof: i64,
    /// χ²/dof.
    pub reduced_chi2: Option<f64>,
    /// Akaike information criterion χ² + 2k.
    pub aic: f64,
    /// Bayesian information criterion χ² + k ln n.
    pub bic: f64,
    /// Number of observations.
    pub n_obs: usize,
    /// Termination, in words.
    pub termination: String,
    /// Whether the solver converged.
    pub success: bool,
    /// Residual evaluations.
    pub nfev: usize,
    /// Jacobian evaluations.
    pub njev: usize,
    /// Wall time (s).
    pub seconds: f64,
    /// Correlations with |ρ| ≥ 0.5: (a, b, ρ).
    pub strong_correlations: Vec<(String, String, f64)>,
    /// Warnings (unidentifiable directions, parameters at bounds).
    pub warnings: Vec<String>,
    /// The warnings with stable codes where a fit lands in a known failure region
    /// ([`crate::fit_warnings`]: `lc_unidentifiable`, `thickness_multimodal`,
    /// `nw_kl_correlated`, `at_bound`, `unidentifiable_direction`).
    pub coded_warnings: Vec<crate::fit_warnings::FitWarning>,
    /// The full solver report.
    pub lm: LmReport,
    /// The model at the optimum for each observation, in order (for plots; not serialized).
    #[serde(skip)]
    pub predicted: Vec<f64>,
}

impl FitSummary {
    /// One line.
    pub fn brief(&self) -> String {
        let main: Vec<String> = self
            .params
            .iter()
            .filter(|p| !p.name.contains('['))
            .map(FittedParam::brief)
            .collect();
        let nb = self.params.iter().filter(|p| p.name.contains('[')).count();
        format!(
            "{} [{}]: {}{}; chi2/dof = {}; {} ({} evals, {:.3} s)",
            self.model,
            self.solver,
            main.join(", "),
            if nb > 0 {
                format!(" (+{nb} per-band values)")
            } else {
                String::new()
            },
            self.reduced_chi2
                .map(|r| format!("{r:.4}"))
                .unwrap_or_else(|| "n/a".into()),
            self.termination,
            self.nfev,
            self.seconds
        )
    }

    /// Full multi-line report.
    pub fn full(&self) -> String {
        let mut s = format!(
            "fit of `{}` with {} ({} observations)\n",
            self.model, self.solver, self.n_obs
        );
        s += &format!(
            "termination: {} (success: {})\n",
            self.termination, self.success
        );
        s += &format!(
            "evaluations: nfev {}, njev {}; wall time {:.4} s\n",
            self.nfev, self.njev, self.seconds
        );
        s += &format!(
            "chi2 = {:.6}, dof = {}, chi2/dof = {}, AIC = {:.4}, BIC = {:.4}\n\nparameters:\n",
            self.chi2,
            self.dof,
            self.reduced_chi2
                .map(|r| format!("{r:.6}"))
                .unwrap_or_else(|| "n/a".into()),
            self.aic,
            self.bic
        );
        let w = self.params.iter().map(|p| p.name.len()).max().unwrap_or(4);
        for p in &self.params {
            let se = match (p.stderr, &p.stderr_missing) {
                (Some(v), _) => format!("± {v:.6e}"),
                (None, Some(why)) => format!("(no stderr: {why})"),
                (None, None) => "(no stderr)".into(),
            };
            s += &format!(
                "  {:w$}  {:>16.9}  {}  [{}]\n",
                p.name, p.value, se, p.bound
            );
        }
        if !self.strong_correlations.is_empty() {
            s += "\ncorrelations |rho| >= 0.5:\n";
            for (a, b, r) in &self.strong_correlations {
                s += &format!("  {a} ~ {b}: {r:+.4}\n");
            }
        }
        for wmsg in &self.warnings {
            s += &format!("warning: {wmsg}\n");
        }
        s
    }
}

fn missing_text(m: &lm::MissingStderr) -> String {
    match m {
        lm::MissingStderr::AtBound => "the optimum lies on a bound; the error bar would be one-sided (widen the bound or fix it)".into(),
        lm::MissingStderr::Singular => "the data do not constrain it (singular Jacobian direction; see warnings)".into(),
        lm::MissingStderr::Fixed => "fixed".into(),
        lm::MissingStderr::ZeroDof => "no degrees of freedom left (more parameters than observations)".into(),
        lm::MissingStderr::NoJacobian => "no finite Jacobian at the reported point".into(),
        lm::MissingStderr::NotRequested => "uncertainty analysis switched off for this solve".into(),
    }
}

/// The fit problem of `spec` (roles and narrowed bounds) on `obs`, shared by every job.
///
/// # Errors
/// Unknown names, contradictory options, bad bounds or observations.
pub fn problem(
    model: Arc<dyn Model>,
    obs: Vec<Observation>,
    spec: &FitSpec,
) -> Result<FitProblem, FitError> {
    let r = roles(model.as_ref(), spec)?;
    let mut prob = FitProblem::new(model, obs, r)?;
    for (n, lo, hi) in &spec.bounds {
        prob.set_bounds(n, *lo, *hi)?;
    }
    Ok(prob)
}

/// The model at `x` for each observation of `prob` (NaN everywhere if it cannot be evaluated).
fn predictions(prob: &FitProblem, x: &[f64]) -> Vec<f64> {
    let mut predicted = vec![f64::NAN; prob.observations().len()];
    if prob.predict(x, &mut predicted).is_err() {
        predicted.fill(f64::NAN);
    }
    predicted
}

/// Fit `model` to `obs` with the bounded LM solver.
///
/// # Errors
/// Set-up errors (unknown names, bad bounds or observations); not converging is reported in the
/// summary, not an error.
pub fn fit_lm(
    model: Arc<dyn Model>,
    obs: Vec<Observation>,
    spec: &FitSpec,
) -> Result<FitSummary, FitError> {
    let n_obs = obs.len();
    let prob = problem(model.clone(), obs, spec)?;
    let bounds = lm::Bounds::new(prob.lower().to_vec(), prob.upper().to_vec());
    let t0 = std::time::Instant::now();
    let rep = lm::solve(&prob, prob.start(), &bounds, &LmSettings::default())
        .map_err(|e| FitError::Solver(e.to_string()))?;
    let seconds = t0.elapsed().as_secs_f64();
    let k = rep
        .params
        .iter()
        .filter(|p| !matches!(p.bound, lm::BoundState::Fixed))
        .count() as f64;
    let params: Vec<FittedParam> = rep
        .params
        .iter()
        .map(|p| FittedParam {
            name: p.name.clone(),
            value: p.value,
            stderr: p.stderr,
            stderr_missing: p.missing.as_ref().map(missing_text),
            bound: format!("{:?}", p.bound),
        })
        .collect();
    let mut strong = Vec::new();
    for (i, row) in rep.correlation.iter().enumerate() {
        for (j, c) in row.iter().enumerate().skip(i + 1) {
            if let Some(c) = c {
                if c.abs() >= 0.5 {
                    strong.push((params[i].name.clone(), params[j].name.clone(), *c));
                }
            }
        }
    }
    let mut warnings: Vec<String> = rep
        .unidentifiable
        .iter()
        .map(|u| format!("unidentifiable direction: {}", u.description))
        .collect();
    for p in &params {
        if p.bound.starts_with("At") {
            warnings.push(format!(
                "`{}` ended at a bound ({}); its error bar is not reported",
                p.name, p.bound
            ));
        }
    }
    let predicted = predictions(&prob, &rep.x);
    let coded_warnings = crate::fit_warnings::diagnose(&prob, &rep);
    warnings.extend(crate::fit_warnings::texts(&coded_warnings));
    Ok(FitSummary {
        coded_warnings,
        predicted,
        model: model.id().to_string(),
        solver: "lm",
        chi2: rep.chi2,
        dof: rep.dof,
        reduced_chi2: rep.sigma2,
        aic: rep.chi2 + 2.0 * k,
        bic: rep.chi2 + k * (n_obs as f64).ln(),
        n_obs,
        termination: format!("{:?}", rep.termination),
        success: rep.termination.is_success(),
        nfev: rep.nfev,
        njev: rep.njev,
        seconds,
        strong_correlations: strong,
        warnings,
        params,
        lm: rep,
    })
}

/// Fit `model` to `obs` with one of the argmin solvers (Nelder–Mead, L-BFGS, particle swarm)
/// on the same objective as [`fit_lm`] (−log posterior = χ²/2 with flat priors in the box),
/// for comparison runs. These solvers give a point estimate only: every standard error is
/// missing with that reason (use LM or `cuticle sample` for uncertainties).
///
/// # Errors
/// Set-up errors; a solver that cannot start (e.g. a non-finite cost at the start). Not
/// converging is reported in the summary.
pub fn fit_other(
    model: Arc<dyn Model>,
    obs: Vec<Observation>,
    spec: &FitSpec,
    solver: &crate::solve::other::OtherSolver,
) -> Result<FitSummary, FitError> {
    use crate::problem::Objective;
    use crate::solve::other::{minimize, OtherSettings, OtherTermination};
    let n_obs = obs.len();
    let prob = problem(model.clone(), obs, spec)?;
    let obj = Objective::new(prob);
    // The swarm's iterations cost one evaluation per particle: 1000 of them (40,000
    // evaluations) is its budget here; the others keep the default cap.
    let settings = match solver {
        crate::solve::other::OtherSolver::ParticleSwarm { .. } => OtherSettings {
            max_iters: 1000,
            ..OtherSettings::default()
        },
        _ => OtherSettings::default(),
    };
    let rep = minimize(&obj, solver, &settings).map_err(|e| FitError::Solver(e.to_string()))?;
    let chi2 = obj.chi2(&rep.x).unwrap_or(f64::NAN);
    let k = rep.x.len() as f64;
    let dof = n_obs as i64 - rep.x.len() as i64;
    let why = format!(
        "the {} solver gives a point estimate only; use --solver lm (covariance) or \
         `cuticle sample` (posterior) for error bars",
        solver.name()
    );
    let params: Vec<FittedParam> = rep
        .names
        .iter()
        .zip(&rep.x)
        .enumerate()
        .map(|(i, (name, &value))| {
            let (lo, hi) = (obj.lower()[i], obj.upper()[i]);
            let bound = if value <= lo {
                "AtLower"
            } else if value >= hi {
                "AtUpper"
            } else {
                "Interior"
            };
            FittedParam {
                name: name.clone(),
                value,
                stderr: None,
                stderr_missing: Some(why.clone()),
                bound: bound.into(),
            }
        })
        .collect();
    let predicted = predictions(obj.problem(), &rep.x);
    // The LM report slot carries the LM's view of the same point (no iterations), so the
    // report has one shape for every solver.
    let lm_view = lm::solve(
        obj.problem(),
        &rep.x,
        &lm::Bounds::new(obj.lower().to_vec(), obj.upper().to_vec()),
        &LmSettings {
            max_evaluations: 1,
            ..LmSettings::default()
        },
    )
    .map_err(|e| FitError::Solver(e.to_string()))?;
    let success = matches!(rep.termination, OtherTermination::Converged);
    let coded_warnings = crate::fit_warnings::diagnose(obj.problem(), &lm_view);
    let mut warnings = vec![why];
    warnings.extend(crate::fit_warnings::texts(&coded_warnings));
    Ok(FitSummary {
        coded_warnings,
        predicted,
        model: model.id().to_string(),
        solver: solver.name(),
        chi2,
        dof,
        reduced_chi2: (dof > 0).then(|| chi2 / dof as f64),
        aic: chi2 + 2.0 * k,
        bic: chi2 + k * (n_obs as f64).ln(),
        n_obs,
        termination: format!("{:?}", rep.termination),
        success,
        nfev: rep.cost_evaluations as usize,
        njev: rep.gradient_evaluations as usize,
        seconds: rep.seconds,
        strong_correlations: Vec::new(),
        warnings,
        params,
        lm: lm_view,
    })
}
