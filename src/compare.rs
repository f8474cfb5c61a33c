//! Model comparison and selection (`cuticle compare`): several candidate models fitted to one
//! dataset, ranked in one table by χ²/dof, AIC, AICc, BIC, held-out-geometry cross-validation
//! error and the log evidence from a parallel-tempering ladder; and [`select`], which climbs a
//! declared nesting ladder ("model no more than a scene needs").
//!
//! # The table ([`compare`])
//!
//! Every candidate ([`Candidate`]: a registered model + its fit set-up, defaults from
//! [`fit::default_free`]) is fitted with the bounded LM ([`fit::fit_lm`]), from every start of
//! its multi-start grid (the best χ² wins; wax thickness is multimodal, SPEC §7). With n
//! observations, k varied parameters (per-band ones once per band) and Gaussian errors of the
//! given σ (additive constants dropped, as in [`fit`]):
//!
//! - AIC = χ² + 2k, AICc = AIC + 2k(k+1)/(n − k − 1) (Hurvich & Tsai 1989), BIC = χ² + k ln n;
//! - **held-out error**: the distinct angular geometries (θi, θr, φ; every band and channel of a
//!   geometry stay together, so per-band parameters remain fitted) are shuffled with the seed and
//!   dealt into K folds (K = number of geometries: leave-one-θi-out for a mirror curve). Each
//!   fold is refitted on the other folds (LM from the full-data optimum) and its rows predicted;
//!   the score is the mean squared standardised held-out residual ⟨((model − y)/σ)²⟩ (≈ 1 for a
//!   model that is right and not over-fitted) with its standard error over rows. The folds depend
//!   only on the dataset and the seed, so candidates are compared **paired**, row by row;
//! - **log evidence** ln Z = ln ∫ L(x) π(x) dx with π uniform over each free parameter's bounds
//!   (a prior can be given per parameter), by parallel tempering
//!   ([`ParallelTempering`], ensembles of stretch-move walkers on a geometric β ladder from 1 down
//!   to β_min = min_j (se_j / width_j)² — where the tempered posterior fills the prior box — plus
//!   a β = 0 rung, adapted during burn-in) and the **stepping-stone** estimator (Xie et al.
//!   2011) ± its Monte Carlo error; thermodynamic integration is reported beside it as a check.
//!   The likelihood is the normalised Gaussian one (Σ ln σᵢ included), so ln Z is comparable
//!   between models fitted to the same rows. Walkers start around the LM optimum (spread
//!   se/√β, the prior box where that is wider); hot rungs reach the whole box, so other modes are
//!   found. The budget ([`EvidenceSettings`]) is seeded and bit-reproducible.
//!
//! Δ columns are against the best row of each criterion. A fit that does not converge, or a
//! model that refuses the data during the fit, is a row with its reason, not an error.
//!
//! # The verdict
//!
//! Best model by ln Z (Jeffreys' scale on Δ ln Z = ln Bayes factor: < 1.15 barely worth
//! mentioning, 1.15–2.3 substantial, 2.3–3.45 strong, 3.45–4.6 very strong, > 4.6 decisive), by
//! BIC (Kass & Raftery 1995 on ΔBIC: < 2 weak, 2–6 positive, 6–10 strong, > 10 very strong), by
//! AICc and by held-out error (paired difference against the runner-up in its standard errors).
//!
//! # Selection ([`select`])
//!
//! A [`SelectLadder`] starts from its simplest candidate and tries its rungs in order; each rung
//! adds one component (frees a parameter, or switches to a composite with one more term) to the
//! model accepted so far, possibly as alternatives (GHS vs Cook–Torrance: the best alternative
//! by the criterion is tried). A rung is **accepted** by the rule [`SelectRule`]:
//!
//! - `Evidence`: Δ ln Z > [`SelectSettings::log_z_threshold`] (default **2.3** = ln 10, a Bayes
//!   factor of 10: "strong" on Jeffreys' scale) and Δ ln Z > 2 σ(Δ ln Z);
//! - `HeldOut`: the paired held-out improvement exceeds 2 standard errors;
//! - `Both` (the default with evidence): the evidence rule, and the held-out error not worse by
//!   more than 2 standard errors.
//!
//! A rejected rung is not kept, and the next rung is tried on the model accepted so far. A rung
//! that does not apply to the current model (a wax film on a Cook–Torrance lobe, which has no
//! film parameter) is reported as not applicable.
//!
//! The built-in ladders ([`mirror_ladder`], [`brf_ladder`]; [`ladder_for`] picks by the
//! dataset's geometry) use the composites `leaf_mirror_lambert`, `leaf_brf_ct_lambert`,
//! `leaf_brf_ghs_lambert` (diffuse term unpolarized: `diff_n_w = 1`, so no interface) declared in
//! `registry/composites.toml`. In mirror geometry the specular term is the coherent one (T33):
//! lobe shapes (GHS vs Cook–Torrance) are told apart only off the specular direction, so that
//! rung belongs to the BRF ladder.

use crate::data::Dataset;
use crate::fit::{self, FitSpec, FitSummary};
use crate::problem::{FitProblem, Objective, Observation, Prior};
use crate::registry::Registry;
use crate::solve::lm::{self, LmSettings};
use crate::solve::mcmc::{
    EvidenceMethod, Ladder, LadderAdaptation, ParallelTempering, Parallelism, TemperedConfig,
};
use cuticle_models::model::{Input, Model};
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::Arc;

/// One candidate: a registered model and how it is fitted.
#[derive(Clone, Debug, Default)]
pub struct Candidate {
    /// Display name (a model id, or a ladder rung's name).
    pub label: String,
    /// Registry id.
    pub model: String,
    /// Free, per-band, fixed, start and bounds (empty free sets: [`fit::default_free`]).
    pub spec: FitSpec,
    /// Priors for the evidence (default: uniform over the parameter's bounds).
    pub priors: Vec<(String, Prior)>,
    /// Multi-start grid: every combination of these start values is an LM start.
    pub multi_start: Vec<(String, Vec<f64>)>,
}

impl Candidate {
    /// A model with its default fit set-up.
    pub fn of(model: &str) -> Candidate {
        Candidate {
            label: model.to_string(),
            model: model.to_string(),
            ..Default::default()
        }
    }
}

/// Sampling budget of the evidence (seeded with [`CompareSettings::seed`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvidenceSettings {
    /// Walkers per temperature (0: 2·dim + 2, at least 12).
    pub walkers: usize,
    /// Temperature ratio between adjacent finite rungs (β_{k+1} = β_k / ratio).
    pub ratio: f64,
    /// Most finite rungs (the ladder stops at β_min or here).
    pub max_temps: usize,
    /// Steps per rung after burn-in.
    pub steps: u64,
    /// Burn-in steps (the ladder adapts during them; they are discarded).
    pub burn: u64,
}

impl Default for EvidenceSettings {
    /// The fast default: ratio 1.6 (stepping-stone's per-rung variance grows as
    /// exp((ratio − 1)² d/2), so larger ratios need far more steps), ≤ 40 rungs, 100 burn-in +
    /// 200 steps.
    fn default() -> Self {
        Self {
            walkers: 0,
            ratio: 1.6,
            max_temps: 40,
            steps: 200,
            burn: 100,
        }
    }
}

/// Settings of a comparison.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompareSettings {
    /// Seed of the folds and the samplers.
    pub seed: u64,
    /// Cross-validation folds (0: one per distinct geometry, at most [`MAX_AUTO_FOLDS`]).
    pub folds: usize,
    /// Evidence budget; `None` skips the evidence.
    pub evidence: Option<EvidenceSettings>,
}

/// Most folds chosen automatically.
pub const MAX_AUTO_FOLDS: usize = 40;

impl Default for CompareSettings {
    fn default() -> Self {
        Self {
            seed: 1,
            folds: 0,
            evidence: Some(EvidenceSettings::default()),
        }
    }
}

/// Set-up errors (the whole comparison stops; failed fits are rows instead).
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CompareError {
    /// From the registry (unknown model).
    #[error(transparent)]
    Registry(#[from] crate::registry::RegistryError),
    /// The model cannot see the dataset's geometry or channels.
    #[error("model `{model}`: {reason}")]
    Incompatible {
        /// Model id.
        model: String,
        /// What, with the value and the fix.
        reason: String,
    },
    /// A fit set-up error (unknown parameter, bad bounds).
    #[error("candidate `{label}`: {source}")]
    Fit {
        /// Candidate label.
        label: String,
        /// The error.
        source: fit::FitError,
    },
    /// Nothing to compare.
    #[error("{0}")]
    Empty(String),
}

/// Held-out-geometry cross-validation result.
#[derive(Clone, Debug, Serialize)]
pub struct CrossValidation {
    /// Folds used.
    pub folds: usize,
    /// Held-out rows scored.
    pub n_rows: usize,
    /// Mean squared standardised held-out residual.
    pub mse: f64,
    /// Its standard error over rows.
    pub se: f64,
    /// Folds whose refit did not converge (still scored).
    pub unconverged_folds: usize,
    /// Per-row squared standardised residuals (row order of the dataset), for paired tests.
    #[serde(skip)]
    pub per_row: Vec<f64>,
}

/// Log-evidence result.
#[derive(Clone, Debug, Serialize)]
pub struct EvidenceResult {
    /// ln Z by stepping-stone (natural log).
    pub log_z: f64,
    /// Its uncertainty (Monte Carlo).
    pub uncertainty: f64,
    /// ln Z by thermodynamic integration (check).
    pub log_z_ti: f64,
    /// Its uncertainty (Monte Carlo and discretisation).
    pub uncertainty_ti: f64,
    /// Rungs (finite + the β = 0 one).
    pub n_temps: usize,
    /// Walkers per rung.
    pub n_walkers: usize,
    /// Steps per rung used (after burn-in).
    pub steps: u64,
    /// β_min of the finite rungs.
    pub beta_min: f64,
    /// Sampler warnings.
    pub warnings: Vec<String>,
    /// Wall time (s).
    pub seconds: f64,
}

/// One row of the comparison table.
#[derive(Clone, Debug, Serialize)]
pub struct CompareRow {
    /// Candidate label.
    pub label: String,
    /// Model id.
    pub model: String,
    /// Varied parameters (per-band ones by their base name).
    pub free: Vec<String>,
    /// Number of varied parameters.
    pub k: usize,
    /// Observations.
    pub n_obs: usize,
    /// χ².
    pub chi2: f64,
    /// Degrees of freedom.
    pub dof: i64,
    /// χ²/dof.
    pub reduced_chi2: Option<f64>,
    /// AIC.
    pub aic: f64,
    /// AICc (None when n − k − 1 ≤ 0).
    pub aicc: Option<f64>,
    /// BIC.
    pub bic: f64,
    /// Cross-validation.
    pub cv: Option<CrossValidation>,
    /// Why the cross-validation is missing.
    pub cv_missing: Option<String>,
    /// Evidence.
    pub evidence: Option<EvidenceResult>,
    /// Why the evidence is missing.
    pub evidence_missing: Option<String>,
    /// Whether the fit converged.
    pub converged: bool,
    /// Termination or failure, in words.
    pub termination: String,
    /// Fitted scalar parameters (name, value, stderr).
    pub params: Vec<(String, f64, Option<f64>)>,
    /// LM starts tried.
    pub starts: usize,
    /// Fit wall time (s) over all starts.
    pub fit_seconds: f64,
    /// ΔAIC against the best.
    pub delta_aic: Option<f64>,
    /// ΔAICc against the best.
    pub delta_aicc: Option<f64>,
    /// ΔBIC against the best.
    pub delta_bic: Option<f64>,
    /// Δ held-out error against the best.
    pub delta_cv: Option<f64>,
    /// ln Z − ln Z(best) (≤ 0).
    pub delta_log_z: Option<f64>,
    /// The fitted free vector (problem order), for reuse.
    #[serde(skip)]
    pub x: Vec<f64>,
}

impl CompareRow {
    fn usable(&self) -> bool {
        self.chi2.is_finite() && !self.x.is_empty()
    }
}

/// The comparison: rows, verdict.
#[derive(Clone, Debug, Serialize)]
pub struct Comparison {
    /// Observations (rows of the dataset used).
    pub n_obs: usize,
    /// Distinct angular geometries.
    pub n_geometries: usize,
    /// Settings used.
    pub settings: CompareSettings,
    /// One row per candidate, in the order given.
    pub rows: Vec<CompareRow>,
    /// Best row per criterion and the verdict line.
    pub verdict: Verdict,
    /// Wall time (s).
    pub seconds: f64,
}

/// Best candidate per criterion.
#[derive(Clone, Debug, Serialize)]
pub struct Verdict {
    /// By ln Z.
    pub by_evidence: Option<String>,
    /// By BIC.
    pub by_bic: Option<String>,
    /// By AICc (AIC where AICc is undefined).
    pub by_aicc: Option<String>,
    /// By held-out error.
    pub by_cv: Option<String>,
    /// The verdict in words.
    pub text: String,
}

/// Jeffreys' scale on ln B (Δ ln Z).
pub fn jeffreys(delta_log_z: f64) -> &'static str {
    match delta_log_z {
        d if d < 1.15 => "barely worth mentioning",
        d if d < 2.3 => "substantial",
        d if d < 3.45 => "strong",
        d if d < 4.6 => "very strong",
        _ => "decisive",
    }
}

/// Kass–Raftery scale on ΔBIC.
pub fn kass_raftery(delta_bic: f64) -> &'static str {
    match delta_bic {
        d if d < 2.0 => "weak",
        d if d < 6.0 => "positive",
        d if d < 10.0 => "strong",
        _ => "very strong",
    }
}

/// Geometry key of a row: (θi, θr, φ) in degrees, rounded to 1e-9.
fn geom_key(ds: &Dataset, i: usize) -> (i64, i64, i64) {
    let q = |v: f64| (v * 1e9).round() as i64;
    (
        q(ds.theta_i_deg()[i]),
        q(ds.theta_r_deg()[i]),
        q(ds.phi_deg()[i]),
    )
}

/// Fold of every row: distinct geometries shuffled with `seed`, dealt into `k` folds.
/// Returns (fold per row, folds used, distinct geometries).
pub fn fold_assignment(ds: &Dataset, folds: usize, seed: u64) -> (Vec<usize>, usize, usize) {
    let mut keys: Vec<(i64, i64, i64)> = (0..ds.len()).map(|i| geom_key(ds, i)).collect();
    let row_keys = keys.clone();
    keys.sort_unstable();
    keys.dedup();
    let n_geo = keys.len();
    let k = if folds == 0 {
        n_geo.min(MAX_AUTO_FOLDS)
    } else {
        folds.min(n_geo)
    };
    let mut order: Vec<usize> = (0..n_geo).collect();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed ^ 0x9e37_79b9_7f4a_7c15);
    order.shuffle(&mut rng);
    let mut fold_of_geo = vec![0; n_geo];
    for (pos, &g) in order.iter().enumerate() {
        fold_of_geo[g] = pos % k.max(1);
    }
    let fold = row_keys
        .iter()
        .map(|key| fold_of_geo[keys.binary_search(key).unwrap_or(0)])
        .collect();
    (fold, k, n_geo)
}

/// Check that `model` can see the dataset: a model without θr and φ inputs (mirror geometry)
/// needs θr = θi and φ = 180° on every row.
///
/// # Errors
/// [`CompareError::Incompatible`] naming the row, the value and the fix.
pub fn check_geometry(model: &dyn Model, ds: &Dataset) -> Result<(), CompareError> {
    let ins = model.inputs();
    if ins.contains(&Input::ThetaR) && ins.contains(&Input::Phi) {
        return Ok(());
    }
    let mirror_only = !ins.contains(&Input::ThetaR);
    for i in 0..ds.len() {
        let (ti, tr, ph) = (ds.theta_i_deg()[i], ds.theta_r_deg()[i], ds.phi_deg()[i]);
        let off_mirror = (tr - ti).abs() > 1e-6 || ((ph - 180.0).abs() > 1e-6 && ti > 1e-9);
        if mirror_only && off_mirror {
            return Err(CompareError::Incompatible {
                model: model.id().into(),
                reason: format!(
                    "sees only θi and λ (mirror geometry: θr = θi, φ = 180°), but row {} has \
                     theta_i_deg = {ti}, theta_r_deg = {tr}, phi_deg = {ph}; compare a BRF model \
                     (leaf_brf_ct, leaf_brf_ghs) or keep only the mirror rows",
                    i + 1
                ),
            });
        }
    }
    Ok(())
}

/// Observations of `model` from `ds` (with the geometry check).
///
/// # Errors
/// Geometry the model cannot see; a channel it has no output for.
pub fn observations(model: &dyn Model, ds: &Dataset) -> Result<Vec<Observation>, CompareError> {
    check_geometry(model, ds)?;
    let names: Vec<&str> = model.outputs().iter().map(|o| o.name).collect();
    ds.to_observations(&names)
        .map_err(|e| CompareError::Incompatible {
            model: model.id().into(),
            reason: format!("{e} (choose the channels with --channels)"),
        })
}

/// Every combination of the multi-start grid as start lists (one empty list without a grid).
fn start_grid(c: &Candidate) -> Vec<Vec<(String, f64)>> {
    let mut combos: Vec<Vec<(String, f64)>> = vec![Vec::new()];
    for (name, vals) in &c.multi_start {
        if vals.is_empty() {
            continue;
        }
        let mut next = Vec::with_capacity(combos.len() * vals.len());
        for base in &combos {
            for &v in vals {
                let mut s = base.clone();
                s.push((name.clone(), v));
                next.push(s);
            }
        }
        combos = next;
    }
    combos
}

fn spec_with_starts(spec: &FitSpec, starts: &[(String, f64)]) -> FitSpec {
    let mut s = spec.clone();
    for (n, v) in starts {
        s.start.retain(|(m, _)| m != n);
        s.start.push((n.clone(), *v));
    }
    s
}

/// Build the problem of a candidate on `obs`, bounds applied, optionally starting at `x`.
fn build_problem(
    model: &Arc<dyn Model>,
    spec: &FitSpec,
    obs: Vec<Observation>,
) -> Result<FitProblem, fit::FitError> {
    let roles = fit::roles(model.as_ref(), spec)?;
    let mut p = FitProblem::new(model.clone(), obs, roles)?;
    for (n, lo, hi) in &spec.bounds {
        p.set_bounds(n, *lo, *hi)?;
    }
    Ok(p)
}

/// The best LM fit over the candidate's start grid.
fn fit_best(
    model: &Arc<dyn Model>,
    c: &Candidate,
    obs: &[Observation],
) -> Result<(FitSummary, usize, f64), CompareError> {
    let grid = start_grid(c);
    let t0 = std::time::Instant::now();
    let fits: Vec<Result<FitSummary, fit::FitError>> = grid
        .par_iter()
        .map(|starts| {
            fit::fit_lm(
                model.clone(),
                obs.to_vec(),
                &spec_with_starts(&c.spec, starts),
            )
        })
        .collect();
    let secs = t0.elapsed().as_secs_f64();
    let mut best: Option<FitSummary> = None;
    let mut first_err = None;
    for f in fits {
        match f {
            Ok(s) => {
                let better = match &best {
                    None => true,
                    Some(b) => {
                        (s.success && !b.success)
                            || (s.success == b.success && s.chi2 < b.chi2)
                            || (!b.chi2.is_finite() && s.chi2.is_finite())
                    }
                };
                if better {
                    best = Some(s);
                }
            }
            Err(e) => {
                if first_err.is_none() {
                    first_err = Some(e);
                }
            }
        }
    }
    match (best, first_err) {
        (Some(b), _) => Ok((b, grid.len(), secs)),
        (None, Some(e @ fit::FitError::Solver(_))) => Err(CompareError::Fit {
            label: c.label.clone(),
            source: e,
        }),
        (None, Some(e)) => Err(CompareError::Fit {
            label: c.label.clone(),
            source: e,
        }),
        (None, None) => Err(CompareError::Empty("no start to fit from".into())),
    }
}

fn free_vector(s: &FitSummary) -> Vec<f64> {
    // The LM report lists the problem's free parameters in problem order.
    s.lm.x.clone()
}

/// One fold's scored rows (row index, squared standardised residual) and whether its refit
/// converged.
type FoldScore = Result<(Vec<(usize, f64)>, bool), String>;

/// Held-out-geometry cross-validation of a fitted candidate.
fn cross_validate(
    model: &Arc<dyn Model>,
    c: &Candidate,
    obs: &[Observation],
    fold: &[usize],
    k: usize,
    full: &FitSummary,
) -> Result<CrossValidation, String> {
    let names_full: Vec<String> = full.params.iter().map(|p| p.name.clone()).collect();
    let x_full = free_vector(full);
    let value_of: BTreeMap<&str, f64> = names_full
        .iter()
        .map(|s| s.as_str())
        .zip(x_full.iter().copied())
        .collect();
    let results: Vec<FoldScore> = (0..k)
        .into_par_iter()
        .map(|f| {
            let train: Vec<Observation> = obs
                .iter()
                .zip(fold)
                .filter(|(_, &g)| g != f)
                .map(|(o, _)| *o)
                .collect();
            let test_idx: Vec<usize> = (0..obs.len()).filter(|&i| fold[i] == f).collect();
            if test_idx.is_empty() {
                return Ok((Vec::new(), true));
            }
            let mut prob = build_problem(model, &c.spec, train).map_err(|e| e.to_string())?;
            let start: Vec<f64> = prob
                .names()
                .iter()
                .zip(prob.start())
                .map(|(n, &s)| value_of.get(n.as_str()).copied().unwrap_or(s))
                .collect();
            prob.set_start(&start).map_err(|e| e.to_string())?;
            let bounds = lm::Bounds::new(prob.lower().to_vec(), prob.upper().to_vec());
            let rep = lm::solve(&prob, prob.start(), &bounds, &LmSettings::default())
                .map_err(|e| format!("fold {f}: {e}"))?;
            let fitted: BTreeMap<&str, f64> = prob
                .names()
                .iter()
                .map(|s| s.as_str())
                .zip(rep.x.iter().copied())
                .collect();
            let test: Vec<Observation> = test_idx.iter().map(|&i| obs[i]).collect();
            let tprob = build_problem(model, &c.spec, test).map_err(|e| e.to_string())?;
            let mut xt = Vec::with_capacity(tprob.n_free());
            for n in tprob.names() {
                match fitted.get(n.as_str()) {
                    Some(&v) => xt.push(v),
                    None => {
                        return Err(format!(
                            "fold {f}: `{n}` is not fitted by the other folds (a band measured \
                             at one geometry only); use fewer folds"
                        ))
                    }
                }
            }
            let mut r = vec![0.0; tprob.n_residuals()];
            tprob
                .residuals(&xt, &mut r)
                .map_err(|e| format!("fold {f}: {e}"))?;
            Ok((
                test_idx.into_iter().zip(r.iter().map(|v| v * v)).collect(),
                rep.termination.is_success(),
            ))
        })
        .collect();
    let mut per_row = vec![f64::NAN; obs.len()];
    let mut unconverged = 0;
    for r in results {
        let (rows, ok) = r?;
        if !ok {
            unconverged += 1;
        }
        for (i, v) in rows {
            per_row[i] = v;
        }
    }
    let n = per_row.len() as f64;
    if per_row.iter().any(|v| !v.is_finite()) {
        return Err("a held-out prediction is not finite".into());
    }
    let mse = per_row.iter().sum::<f64>() / n;
    let var = per_row.iter().map(|v| (v - mse) * (v - mse)).sum::<f64>() / (n - 1.0).max(1.0);
    Ok(CrossValidation {
        folds: k,
        n_rows: per_row.len(),
        mse,
        se: (var / n).sqrt(),
        unconverged_folds: unconverged,
        per_row,
    })
}

/// Log evidence of a fitted candidate by parallel tempering.
fn evidence(
    model: &Arc<dyn Model>,
    c: &Candidate,
    obs: &[Observation],
    full: &FitSummary,
    es: &EvidenceSettings,
    seed: u64,
) -> Result<EvidenceResult, String> {
    let t0 = std::time::Instant::now();
    let prob = build_problem(model, &c.spec, obs.to_vec()).map_err(|e| e.to_string())?;
    let mut objective = Objective::new(prob);
    for (n, p) in &c.priors {
        objective = objective.with_prior(n, *p).map_err(|e| e.to_string())?;
    }
    if !objective.prior_is_proper() {
        return Err("a free parameter has an infinite bound and no prior; give --bounds".into());
    }
    let dim = objective.dim();
    let (lo, hi) = (objective.lower().to_vec(), objective.upper().to_vec());
    let x_hat: Vec<f64> = free_vector(full)
        .iter()
        .zip(lo.iter().zip(&hi))
        .map(|(&v, (&l, &h))| v.clamp(l, h))
        .collect();
    // Known-σ standard errors (the LM's are scaled by χ²/dof).
    let s2 = full.lm.sigma2.unwrap_or(1.0).max(1e-300);
    let se: Vec<f64> = full
        .lm
        .params
        .iter()
        .zip(lo.iter().zip(&hi))
        .map(|(p, (&l, &h))| match p.stderr {
            Some(s) if s.is_finite() && s > 0.0 => s / s2.sqrt(),
            _ => (h - l) * 1e-3,
        })
        .collect();
    let beta_min = se
        .iter()
        .zip(lo.iter().zip(&hi))
        .map(|(&s, (&l, &h))| (s / (h - l)).powi(2))
        .fold(1.0f64, f64::min)
        .clamp(1e-14, 1e-2);
    let ratio = es.ratio.max(1.05);
    let n_finite =
        (((1.0 / beta_min).ln() / ratio.ln()).ceil() as usize + 1).clamp(2, es.max_temps.max(2));
    let t_max = ratio.powi(n_finite as i32 - 1);
    let ladder = Ladder::geometric(n_finite, t_max, true).map_err(|e| e.to_string())?;
    let walkers = if es.walkers == 0 {
        (2 * dim + 2).max(12)
    } else {
        es.walkers.max(2 * dim)
    };
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    // A point the model refuses (a cross-parameter limit inside the box) is drawn again; the
    // optimum itself is always valid.
    let initial = crate::modes::tempered_start(
        ladder.betas(),
        walkers,
        &x_hat,
        &se,
        &lo,
        &hi,
        &mut rng,
        |x| objective.log_likelihood(x).is_finite(),
    );
    let cfg = TemperedConfig::default()
        .with_parallelism(Parallelism::Auto)
        .with_adaptation(LadderAdaptation {
            lag: 1000.0,
            time: 50.0,
            stop_after: es.burn,
        });
    let mut pt = ParallelTempering::new(&objective, cfg, ladder, &initial, seed)
        .map_err(|e| e.to_string())?;
    pt.run_to(es.burn + es.steps).map_err(|e| e.to_string())?;
    let discard = es.burn as usize;
    let ss = pt
        .evidence(EvidenceMethod::SteppingStone, discard)
        .map_err(|e| e.to_string())?;
    let ti = pt
        .evidence(EvidenceMethod::ThermodynamicIntegration, discard)
        .map_err(|e| e.to_string())?;
    let mut warnings: Vec<String> = ss.warnings.iter().map(|w| w.to_string()).collect();
    let diff = (ss.log_z - ti.log_z).abs();
    if diff > 3.0 * (ss.uncertainty.powi(2) + ti.uncertainty.powi(2)).sqrt() {
        warnings.push(format!(
            "stepping-stone and thermodynamic integration differ by {diff:.2} (more than 3σ); \
             raise the budget (--evidence-steps) or lower --evidence-ratio"
        ));
    }
    Ok(EvidenceResult {
        log_z: ss.log_z,
        uncertainty: ss.uncertainty,
        log_z_ti: ti.log_z,
        uncertainty_ti: ti.uncertainty,
        n_temps: ss.betas.len(),
        n_walkers: walkers,
        steps: es.steps,
        beta_min,
        warnings,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

/// Everything one candidate needs, resolved before fitting.
struct Prepared {
    model: Arc<dyn Model>,
    obs: Vec<Observation>,
}

fn prepare(reg: &Registry, c: &Candidate, ds: &Dataset) -> Result<Prepared, CompareError> {
    let model = reg.get(&c.model)?;
    let obs = observations(model.as_ref(), ds)?;
    // Set-up errors (unknown names, bounds) surface here, not as rows.
    build_problem(&model, &c.spec, obs.clone()).map_err(|e| CompareError::Fit {
        label: c.label.clone(),
        source: e,
    })?;
    Ok(Prepared { model, obs })
}

fn failed_row(c: &Candidate, n_obs: usize, why: String) -> CompareRow {
    CompareRow {
        label: c.label.clone(),
        model: c.model.clone(),
        free: Vec::new(),
        k: 0,
        n_obs,
        chi2: f64::NAN,
        dof: 0,
        reduced_chi2: None,
        aic: f64::NAN,
        aicc: None,
        bic: f64::NAN,
        cv: None,
        cv_missing: Some("the fit failed".into()),
        evidence: None,
        evidence_missing: Some("the fit failed".into()),
        converged: false,
        termination: why,
        params: Vec::new(),
        starts: 0,
        fit_seconds: 0.0,
        delta_aic: None,
        delta_aicc: None,
        delta_bic: None,
        delta_cv: None,
        delta_log_z: None,
        x: Vec::new(),
    }
}

/// Fit, cross-validate and (optionally) sample one prepared candidate.
fn evaluate(
    p: &Prepared,
    c: &Candidate,
    fold: &[usize],
    k_folds: usize,
    settings: &CompareSettings,
    index: usize,
) -> CompareRow {
    let n = p.obs.len();
    let (full, starts, fit_seconds) = match fit_best(&p.model, c, &p.obs) {
        Ok(v) => v,
        Err(e) => return failed_row(c, n, format!("fit failed: {e}")),
    };
    let mut free: Vec<String> = Vec::new();
    for q in &full.params {
        if q.bound == "Fixed" {
            continue;
        }
        let base = q.name.split('[').next().unwrap_or(&q.name).to_string();
        if !free.contains(&base) {
            free.push(base);
        }
    }
    let k = full
        .lm
        .params
        .iter()
        .filter(|q| !matches!(q.bound, lm::BoundState::Fixed))
        .count();
    let aicc = if n as f64 - k as f64 - 1.0 > 0.0 {
        Some(full.aic + 2.0 * (k * (k + 1)) as f64 / (n as f64 - k as f64 - 1.0))
    } else {
        None
    };
    let (cv, cv_missing) = if k_folds >= 2 {
        match cross_validate(&p.model, c, &p.obs, fold, k_folds, &full) {
            Ok(v) => (Some(v), None),
            Err(e) => (None, Some(e)),
        }
    } else {
        (None, Some("fewer than two distinct geometries".into()))
    };
    let (evidence, evidence_missing) = match &settings.evidence {
        None => (None, Some("not requested (--no-evidence)".into())),
        Some(es) => {
            let seed = settings
                .seed
                .wrapping_mul(1_000_003)
                .wrapping_add(index as u64);
            match evidence(&p.model, c, &p.obs, &full, es, seed) {
                Ok(v) => (Some(v), None),
                Err(e) => (None, Some(e)),
            }
        }
    };
    let params = full
        .params
        .iter()
        .filter(|q| !q.name.contains('[') && q.bound != "Fixed")
        .map(|q| (q.name.clone(), q.value, q.stderr))
        .collect();
    CompareRow {
        label: c.label.clone(),
        model: c.model.clone(),
        free,
        k,
        n_obs: n,
        chi2: full.chi2,
        dof: full.dof,
        reduced_chi2: full.reduced_chi2,
        aic: full.aic,
        aicc,
        bic: full.bic,
        cv,
        cv_missing,
        evidence,
        evidence_missing,
        converged: full.success,
        termination: full.termination.clone(),
        params,
        starts,
        fit_seconds,
        delta_aic: None,
        delta_aicc: None,
        delta_bic: None,
        delta_cv: None,
        delta_log_z: None,
        x: free_vector(&full),
    }
}

fn argbest(
    rows: &[CompareRow],
    key: impl Fn(&CompareRow) -> Option<f64>,
    max: bool,
) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (i, r) in rows.iter().enumerate() {
        if !r.usable() {
            continue;
        }
        if let Some(v) = key(r).filter(|v| v.is_finite()) {
            let better = match best {
                None => true,
                Some((_, b)) => (max && v > b) || (!max && v < b),
            };
            if better {
                best = Some((i, v));
            }
        }
    }
    best.map(|(i, _)| i)
}

/// Fill the Δ columns and the verdict.
fn finish(rows: &mut [CompareRow]) -> Verdict {
    let aicc_or_aic = |r: &CompareRow| r.aicc.or(Some(r.aic));
    let b_aic = argbest(rows, |r| Some(r.aic), false);
    let b_aicc = argbest(rows, aicc_or_aic, false);
    let b_bic = argbest(rows, |r| Some(r.bic), false);
    let b_cv = argbest(rows, |r| r.cv.as_ref().map(|c| c.mse), false);
    let b_z = argbest(rows, |r| r.evidence.as_ref().map(|e| e.log_z), true);
    let snapshot: Vec<CompareRow> = rows.to_vec();
    for r in rows.iter_mut() {
        if !r.usable() {
            continue;
        }
        r.delta_aic = b_aic.map(|b| r.aic - snapshot[b].aic);
        r.delta_aicc = b_aicc.and_then(|b| Some(aicc_or_aic(r)? - aicc_or_aic(&snapshot[b])?));
        r.delta_bic = b_bic.map(|b| r.bic - snapshot[b].bic);
        r.delta_cv = b_cv.and_then(|b| Some(r.cv.as_ref()?.mse - snapshot[b].cv.as_ref()?.mse));
        r.delta_log_z = b_z
            .and_then(|b| Some(r.evidence.as_ref()?.log_z - snapshot[b].evidence.as_ref()?.log_z));
    }
    let label = |i: Option<usize>| i.map(|i| rows[i].label.clone());
    let mut text = String::new();
    let runner_up = |best: usize, key: &dyn Fn(&CompareRow) -> Option<f64>, max: bool| {
        let mut ru: Option<(usize, f64)> = None;
        for (i, r) in rows.iter().enumerate() {
            if i == best || !r.usable() {
                continue;
            }
            if let Some(v) = key(r).filter(|v| v.is_finite()) {
                let better = match ru {
                    None => true,
                    Some((_, b)) => (max && v > b) || (!max && v < b),
                };
                if better {
                    ru = Some((i, v));
                }
            }
        }
        ru.map(|(i, _)| i)
    };
    if let Some(b) = b_z {
        let e = rows[b].evidence.as_ref().map(|e| (e.log_z, e.uncertainty));
        match (
            e,
            runner_up(b, &|r| r.evidence.as_ref().map(|e| e.log_z), true),
        ) {
            (Some((z, u)), Some(ru)) => {
                let (z2, u2) = rows[ru]
                    .evidence
                    .as_ref()
                    .map(|e| (e.log_z, e.uncertainty))
                    .unwrap_or((f64::NAN, f64::NAN));
                let d = z - z2;
                let _ = write!(
                    text,
                    "`{}` by evidence: Δ ln Z = {:.2} ± {:.2} over `{}` ({} on Jeffreys' scale)",
                    rows[b].label,
                    d,
                    (u * u + u2 * u2).sqrt(),
                    rows[ru].label,
                    jeffreys(d)
                );
            }
            _ => {
                let _ = write!(
                    text,
                    "`{}` by evidence (no other row has one)",
                    rows[b].label
                );
            }
        }
    }
    if let Some(b) = b_bic {
        if !text.is_empty() {
            text += "; ";
        }
        match runner_up(b, &|r| Some(r.bic), false) {
            Some(ru) => {
                let d = rows[ru].bic - rows[b].bic;
                let _ = write!(
                    text,
                    "`{}` by BIC: ΔBIC = {:.1} to `{}` ({})",
                    rows[b].label,
                    d,
                    rows[ru].label,
                    kass_raftery(d)
                );
            }
            None => {
                let _ = write!(text, "`{}` by BIC", rows[b].label);
            }
        }
    }
    if let Some(b) = b_aicc {
        let _ = write!(text, "; `{}` by AICc", rows[b].label);
    }
    if let Some(b) = b_cv {
        let cvb = rows[b].cv.clone();
        match (cvb, runner_up(b, &|r| r.cv.as_ref().map(|c| c.mse), false)) {
            (Some(cb), Some(ru)) => {
                let (d, se) = rows[ru]
                    .cv
                    .as_ref()
                    .map(|c| paired(&c.per_row, &cb.per_row))
                    .unwrap_or((f64::NAN, f64::NAN));
                let _ = write!(
                    text,
                    "; `{}` by held-out error ({:.3} vs {:.3} for `{}`, paired Δ = {:.1} se)",
                    rows[b].label,
                    cb.mse,
                    rows[ru].cv.as_ref().map(|c| c.mse).unwrap_or(f64::NAN),
                    rows[ru].label,
                    d / se
                );
            }
            _ => {
                let _ = write!(text, "; `{}` by held-out error", rows[b].label);
            }
        }
    }
    if text.is_empty() {
        text = "no candidate could be fitted".into();
    }
    Verdict {
        by_evidence: label(b_z),
        by_bic: label(b_bic),
        by_aicc: label(b_aicc),
        by_cv: label(b_cv),
        text,
    }
}

/// Paired mean difference a − b of per-row scores and its standard error.
pub fn paired(a: &[f64], b: &[f64]) -> (f64, f64) {
    let d: Vec<f64> = a.iter().zip(b).map(|(x, y)| x - y).collect();
    let n = d.len() as f64;
    if n < 2.0 {
        return (f64::NAN, f64::NAN);
    }
    let m = d.iter().sum::<f64>() / n;
    let v = d.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0);
    (m, (v / n).sqrt())
}

/// Compare candidates on one dataset (see the module docs).
///
/// # Errors
/// Set-up errors: an unknown model, a model that cannot see the dataset's geometry or
/// channels, an unknown parameter or bad bounds in a candidate, no candidates. A fit that does
/// not converge is a row.
pub fn compare(
    reg: &Registry,
    ds: &Dataset,
    candidates: &[Candidate],
    settings: &CompareSettings,
) -> Result<Comparison, CompareError> {
    let t0 = std::time::Instant::now();
    if ds.is_empty() {
        return Err(CompareError::Empty(
            "the dataset has no rows to fit (after the channel selection); pick channels it holds \
             with --channels (e.g. s,p or total)"
                .into(),
        ));
    }
    if candidates.is_empty() {
        return Err(CompareError::Empty(
            "no candidate models; give --models a,b,c or --select".into(),
        ));
    }
    let prepared: Vec<Prepared> = candidates
        .iter()
        .map(|c| prepare(reg, c, ds))
        .collect::<Result<_, _>>()?;
    let (fold, k, n_geo) = fold_assignment(ds, settings.folds, settings.seed);
    let mut rows: Vec<CompareRow> = prepared
        .iter()
        .zip(candidates)
        .enumerate()
        .map(|(i, (p, c))| evaluate(p, c, &fold, k, settings, i))
        .collect();
    let verdict = finish(&mut rows);
    Ok(Comparison {
        n_obs: ds.len(),
        n_geometries: n_geo,
        settings: settings.clone(),
        rows,
        verdict,
        seconds: t0.elapsed().as_secs_f64(),
    })
}

fn fmt_opt(v: Option<f64>, prec: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.prec$}"),
        _ => "–".into(),
    }
}

impl Comparison {
    /// The table and verdict as text.
    pub fn text(&self) -> String {
        let mut s = format!(
            "model comparison: {} observations, {} distinct geometries, {} folds, seed {}\n\n",
            self.n_obs,
            self.n_geometries,
            self.rows
                .iter()
                .find_map(|r| r.cv.as_ref().map(|c| c.folds))
                .unwrap_or(0),
            self.settings.seed
        );
        s += &table_text(&self.rows);
        s += &format!("\nverdict: {}\n", self.verdict.text);
        for r in &self.rows {
            if !r.converged {
                s += &format!("note: `{}`: {}\n", r.label, r.termination);
            }
            if let Some(m) = &r.cv_missing {
                if r.usable() {
                    s += &format!("note: `{}`: no held-out error: {m}\n", r.label);
                }
            }
            if let Some(m) = &r.evidence_missing {
                if r.usable() && self.settings.evidence.is_some() {
                    s += &format!("note: `{}`: no evidence: {m}\n", r.label);
                }
            }
            if let Some(e) = &r.evidence {
                for w in &e.warnings {
                    s += &format!("warning: `{}` evidence: {w}\n", r.label);
                }
            }
        }
        s += &format!("({:.2} s)\n", self.seconds);
        s
    }

    /// The table as CSV (one row per candidate).
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "label,model,k,n_obs,chi2,dof,reduced_chi2,aic,aicc,bic,cv_mse,cv_se,log_z,log_z_err,log_z_ti,delta_aic,delta_aicc,delta_bic,delta_cv,delta_log_z,converged,termination\n",
        );
        let o = |v: Option<f64>| {
            v.filter(|x| x.is_finite())
                .map(|x| x.to_string())
                .unwrap_or_default()
        };
        for r in &self.rows {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
                r.label,
                r.model,
                r.k,
                r.n_obs,
                o(Some(r.chi2)),
                r.dof,
                o(r.reduced_chi2),
                o(Some(r.aic)),
                o(r.aicc),
                o(Some(r.bic)),
                o(r.cv.as_ref().map(|c| c.mse)),
                o(r.cv.as_ref().map(|c| c.se)),
                o(r.evidence.as_ref().map(|e| e.log_z)),
                o(r.evidence.as_ref().map(|e| e.uncertainty)),
                o(r.evidence.as_ref().map(|e| e.log_z_ti)),
                o(r.delta_aic),
                o(r.delta_aicc),
                o(r.delta_bic),
                o(r.delta_cv),
                o(r.delta_log_z),
                r.converged,
                r.termination.replace(',', ";")
            );
        }
        s
    }
}

fn table_text(rows: &[CompareRow]) -> String {
    let w = rows.iter().map(|r| r.label.len()).max().unwrap_or(5).max(5);
    let mut s = format!(
        "{:w$}  {:>4}  {:>12}  {:>9}  {:>11}  {:>11}  {:>11}  {:>15}  {:>19}  {:>8}  {:>8}  {:>9}  conv\n",
        "model", "k", "chi2", "chi2/dof", "AIC", "AICc", "BIC", "held-out ± se", "ln Z ± err", "ΔAICc", "ΔBIC", "Δln Z"
    );
    for r in rows {
        let cv =
            r.cv.as_ref()
                .map(|c| format!("{:.3} ± {:.3}", c.mse, c.se))
                .unwrap_or_else(|| "–".into());
        let z = r
            .evidence
            .as_ref()
            .map(|e| format!("{:.2} ± {:.2}", e.log_z, e.uncertainty))
            .unwrap_or_else(|| "–".into());
        let _ = writeln!(
            s,
            "{:w$}  {:>4}  {:>12}  {:>9}  {:>11}  {:>11}  {:>11}  {:>15}  {:>19}  {:>8}  {:>8}  {:>9}  {}",
            r.label,
            r.k,
            fmt_opt(Some(r.chi2), 2),
            fmt_opt(r.reduced_chi2, 4),
            fmt_opt(Some(r.aic), 2),
            fmt_opt(r.aicc, 2),
            fmt_opt(Some(r.bic), 2),
            cv,
            z,
            fmt_opt(r.delta_aicc, 2),
            fmt_opt(r.delta_bic, 2),
            fmt_opt(r.delta_log_z, 2),
            if r.converged { "yes" } else { "no" }
        );
    }
    s
}

// ---------------------------------------------------------------------------------------------
// Selection
// ---------------------------------------------------------------------------------------------

/// One way to add a component to the current model.
#[derive(Clone, Debug, Default)]
pub struct Change {
    /// Name of the resulting model, e.g. "+ roughness σs".
    pub label: String,
    /// Switch the model: (from, to) pairs; the first whose `from` is the current model applies.
    /// Empty: keep the model. Parameters carry over by name (fixed values, starts, bounds).
    pub switch: Vec<(String, String)>,
    /// Parameters to free: (name, lower, upper) — the bounds are the evidence prior's box.
    pub free: Vec<(String, f64, f64)>,
    /// Start values.
    pub start: Vec<(String, f64)>,
    /// Multi-start grids added.
    pub multi_start: Vec<(String, Vec<f64>)>,
}

/// One rung of the ladder: alternatives for the same step.
#[derive(Clone, Debug)]
pub struct Rung {
    /// What the rung adds, in words.
    pub label: String,
    /// Alternatives (usually one).
    pub alternatives: Vec<Change>,
}

/// A declared nesting ladder.
#[derive(Clone, Debug)]
pub struct SelectLadder {
    /// Name.
    pub name: String,
    /// The simplest candidate.
    pub base: Candidate,
    /// Rungs, in order.
    pub rungs: Vec<Rung>,
}

/// Acceptance rule (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SelectRule {
    /// Δ ln Z.
    Evidence,
    /// Paired held-out improvement.
    HeldOut,
    /// Evidence, and held-out not worse.
    Both,
}

/// Selection settings.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SelectSettings {
    /// Fit, fold and evidence settings.
    pub compare: CompareSettings,
    /// Acceptance rule.
    pub rule: SelectRule,
    /// Δ ln Z needed to add a component (default ln 10 ≈ 2.3: Bayes factor 10).
    pub log_z_threshold: f64,
    /// Standard errors of paired held-out improvement needed (HeldOut) or tolerated as worse
    /// (Both).
    pub cv_sigmas: f64,
}

impl Default for SelectSettings {
    fn default() -> Self {
        Self {
            compare: CompareSettings::default(),
            rule: SelectRule::Both,
            log_z_threshold: std::f64::consts::LN_10,
            cv_sigmas: 2.0,
        }
    }
}

/// One step of the selection.
#[derive(Clone, Debug, Serialize)]
pub struct SelectStep {
    /// Rung.
    pub rung: String,
    /// Candidate tried (None: not applicable).
    pub candidate: Option<String>,
    /// Whether it was accepted.
    pub accepted: bool,
    /// Δ ln Z against the current model, with its uncertainty.
    pub delta_log_z: Option<(f64, f64)>,
    /// Paired held-out change (current − candidate: > 0 is better) and its standard error.
    pub cv_gain: Option<(f64, f64)>,
    /// ΔBIC (candidate − current).
    pub delta_bic: Option<f64>,
    /// Why, in words.
    pub reason: String,
    /// Rows of the alternatives tried.
    pub rows: Vec<CompareRow>,
}

/// The selection result.
#[derive(Clone, Debug, Serialize)]
pub struct Selection {
    /// Ladder name.
    pub ladder: String,
    /// Rule used.
    pub rule: SelectRule,
    /// Threshold on Δ ln Z.
    pub log_z_threshold: f64,
    /// The base model's row.
    pub base: CompareRow,
    /// Steps.
    pub steps: Vec<SelectStep>,
    /// The chosen candidate's label.
    pub chosen: String,
    /// Its model id and free parameters.
    pub chosen_model: String,
    /// Its free parameters.
    pub chosen_free: Vec<String>,
    /// Why, in words.
    pub why: String,
    /// Wall time (s).
    pub seconds: f64,
    /// The chosen candidate (for reuse).
    #[serde(skip)]
    pub chosen_candidate: Option<Candidate>,
}

/// Apply a change to a candidate; `None` when it does not apply.
fn apply(reg: &Registry, cur: &Candidate, ch: &Change) -> Option<Candidate> {
    let mut c = cur.clone();
    if !ch.switch.is_empty() {
        let (_, to) = ch.switch.iter().find(|(from, _)| *from == cur.model)?;
        c.model = to.clone();
    }
    let model = reg.get(&c.model).ok()?;
    let has = |n: &str| model.params().iter().any(|p| p.name == n);
    for (n, _, _) in &ch.free {
        if !has(n) {
            return None;
        }
    }
    // A change that frees something already free adds nothing.
    if ch.switch.is_empty() && ch.free.iter().all(|(n, _, _)| cur.spec.free.contains(n)) {
        return None;
    }
    let keep = |n: &String| has(n);
    c.spec.free.retain(keep);
    c.spec.per_band.retain(keep);
    c.spec.fixed.retain(|(n, _)| has(n));
    c.spec.start.retain(|(n, _)| has(n));
    c.spec.bounds.retain(|(n, _, _)| has(n));
    c.multi_start.retain(|(n, _)| has(n));
    c.priors.retain(|(n, _)| has(n));
    for (n, lo, hi) in &ch.free {
        c.spec.fixed.retain(|(m, _)| m != n);
        if !c.spec.free.contains(n) {
            c.spec.free.push(n.clone());
        }
        c.spec.bounds.retain(|(m, _, _)| m != n);
        c.spec.bounds.push((n.clone(), *lo, *hi));
    }
    for (n, v) in &ch.start {
        c.spec.start.retain(|(m, _)| m != n);
        c.spec.start.push((n.clone(), *v));
    }
    for (n, v) in &ch.multi_start {
        c.multi_start.retain(|(m, _)| m != n);
        c.multi_start.push((n.clone(), v.clone()));
    }
    c.label = format!("{} {}", cur.label, ch.label);
    Some(c)
}

/// Decide one step: (accepted, Δ ln Z ± σ, paired CV gain ± se, ΔBIC, reason).
type Decision = (
    bool,
    Option<(f64, f64)>,
    Option<(f64, f64)>,
    Option<f64>,
    String,
);

fn decide(cur: &CompareRow, cand: &CompareRow, s: &SelectSettings) -> Decision {
    if !cand.usable() {
        return (
            false,
            None,
            None,
            None,
            format!("the fit failed: {}", cand.termination),
        );
    }
    let dz = match (&cand.evidence, &cur.evidence) {
        (Some(a), Some(b)) => Some((
            a.log_z - b.log_z,
            (a.uncertainty.powi(2) + b.uncertainty.powi(2)).sqrt(),
        )),
        _ => None,
    };
    let gain = match (&cur.cv, &cand.cv) {
        (Some(a), Some(b)) => Some(paired(&a.per_row, &b.per_row)),
        _ => None,
    };
    let dbic = Some(cand.bic - cur.bic);
    let ev_ok = dz.map(|(d, u)| d > s.log_z_threshold && d > 2.0 * u);
    let cv_better = gain.map(|(g, se)| g > s.cv_sigmas * se && g > 0.0);
    let cv_not_worse = gain.map(|(g, se)| g >= -s.cv_sigmas * se);
    let ztxt = dz
        .map(|(d, u)| {
            let side = if d < 0.0 { "against: " } else { "" };
            format!("Δ ln Z = {d:.2} ± {u:.2} ({side}{})", jeffreys(d.abs()))
        })
        .unwrap_or_else(|| "no evidence".into());
    let cvtxt = gain
        .map(|(g, se)| format!("held-out gain {g:.4} ± {se:.4} ({:.1} se)", g / se))
        .unwrap_or_else(|| "no held-out error".into());
    let (ok, why) = match s.rule {
        SelectRule::Evidence => match ev_ok {
            Some(true) => (true, format!("{ztxt} > {:.2}", s.log_z_threshold)),
            Some(false) => (
                false,
                format!("{ztxt}: not above {:.2} and 2σ", s.log_z_threshold),
            ),
            None => (false, "no evidence to decide by".into()),
        },
        SelectRule::HeldOut => match cv_better {
            Some(true) => (true, format!("{cvtxt} > {} se", s.cv_sigmas)),
            Some(false) => (false, format!("{cvtxt}: not above {} se", s.cv_sigmas)),
            None => (false, "no held-out error to decide by".into()),
        },
        SelectRule::Both => match (ev_ok, cv_not_worse) {
            (Some(true), Some(true) | None) => (
                true,
                format!("{ztxt} > {:.2}; {cvtxt} (not worse)", s.log_z_threshold),
            ),
            (Some(true), Some(false)) => (
                false,
                format!(
                    "{ztxt}, but {cvtxt}: held-out error worse by more than {} se",
                    s.cv_sigmas
                ),
            ),
            (Some(false), _) => (
                false,
                format!("{ztxt}: not above {:.2} and 2σ; {cvtxt}", s.log_z_threshold),
            ),
            (None, _) => match cv_better {
                Some(true) => (true, format!("no evidence; {cvtxt} > {} se", s.cv_sigmas)),
                Some(false) => (
                    false,
                    format!("no evidence; {cvtxt}: not above {} se", s.cv_sigmas),
                ),
                None => (false, "neither evidence nor held-out error".into()),
            },
        },
    };
    (
        ok,
        dz,
        gain,
        dbic,
        format!("{why}; ΔBIC = {:.1}", cand.bic - cur.bic),
    )
}

fn score(row: &CompareRow, rule: SelectRule) -> f64 {
    if !row.usable() {
        return f64::NEG_INFINITY;
    }
    match (rule, &row.evidence, &row.cv) {
        (SelectRule::HeldOut, _, Some(c)) => -c.mse,
        (_, Some(e), _) => e.log_z,
        (_, None, Some(c)) => -c.mse,
        _ => -row.bic,
    }
}

/// Climb `ladder` on `ds` (see the module docs).
///
/// # Errors
/// As [`compare`] for the base candidate (a rung whose model is unknown or cannot see the data
/// is a step marked not applicable).
pub fn select(
    reg: &Registry,
    ds: &Dataset,
    ladder: &SelectLadder,
    s: &SelectSettings,
) -> Result<Selection, CompareError> {
    let t0 = std::time::Instant::now();
    if ds.is_empty() {
        return Err(CompareError::Empty(
            "the dataset has no rows to fit (after the channel selection); pick channels it holds \
             with --channels (e.g. s,p or total)"
                .into(),
        ));
    }
    let (fold, k, _) = fold_assignment(ds, s.compare.folds, s.compare.seed);
    let base_p = prepare(reg, &ladder.base, ds)?;
    let mut idx = 0usize;
    let mut cur_c = ladder.base.clone();
    let mut cur = evaluate(&base_p, &cur_c, &fold, k, &s.compare, idx);
    let base = cur.clone();
    if !cur.usable() {
        return Err(CompareError::Empty(format!(
            "the ladder's base `{}` could not be fitted: {}",
            cur_c.label, cur.termination
        )));
    }
    let mut steps = Vec::new();
    for rung in &ladder.rungs {
        let mut tried: Vec<(Candidate, CompareRow)> = Vec::new();
        for alt in &rung.alternatives {
            let Some(c) = apply(reg, &cur_c, alt) else {
                continue;
            };
            let Ok(p) = prepare(reg, &c, ds) else {
                continue;
            };
            idx += 1;
            let row = evaluate(&p, &c, &fold, k, &s.compare, idx);
            tried.push((c, row));
        }
        if tried.is_empty() {
            steps.push(SelectStep {
                rung: rung.label.clone(),
                candidate: None,
                accepted: false,
                delta_log_z: None,
                cv_gain: None,
                delta_bic: None,
                reason: format!("not applicable to `{}` ({})", cur_c.label, cur_c.model),
                rows: Vec::new(),
            });
            continue;
        }
        let best = (0..tried.len())
            .max_by(|&a, &b| score(&tried[a].1, s.rule).total_cmp(&score(&tried[b].1, s.rule)))
            .unwrap_or(0);
        let (ok, dz, gain, dbic, mut reason) = decide(&cur, &tried[best].1, s);
        if tried.len() > 1 {
            let others: Vec<String> = tried
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != best)
                .map(|(_, (c, r))| {
                    format!(
                        "`{}` scored {}",
                        c.label,
                        r.evidence
                            .as_ref()
                            .map(|e| format!("ln Z {:.2}", e.log_z))
                            .or(r.cv.as_ref().map(|c| format!("held-out {:.3}", c.mse)))
                            .unwrap_or_else(|| "nothing".into())
                    )
                })
                .collect();
            reason += &format!(
                "; best of {} alternatives ({})",
                tried.len(),
                others.join(", ")
            );
        }
        let label = tried[best].0.label.clone();
        let rows: Vec<CompareRow> = tried.iter().map(|(_, r)| r.clone()).collect();
        if ok {
            let (c, r) = tried.swap_remove(best);
            cur_c = c;
            cur = r;
        }
        steps.push(SelectStep {
            rung: rung.label.clone(),
            candidate: Some(label),
            accepted: ok,
            delta_log_z: dz,
            cv_gain: gain,
            delta_bic: dbic,
            reason,
            rows,
        });
    }
    let added: Vec<&str> = steps
        .iter()
        .filter(|st| st.accepted)
        .map(|st| st.rung.as_str())
        .collect();
    let refused: Vec<&str> = steps
        .iter()
        .filter(|st| !st.accepted && st.candidate.is_some())
        .map(|st| st.rung.as_str())
        .collect();
    let why = format!(
        "added {} (each supported by the rule); left out {}",
        if added.is_empty() {
            "nothing".to_string()
        } else {
            added.join(", ")
        },
        if refused.is_empty() {
            "nothing".to_string()
        } else {
            refused.join(", ")
        }
    );
    Ok(Selection {
        ladder: ladder.name.clone(),
        rule: s.rule,
        log_z_threshold: s.log_z_threshold,
        base,
        steps,
        chosen: cur_c.label.clone(),
        chosen_model: cur_c.model.clone(),
        chosen_free: cur.free.clone(),
        why,
        seconds: t0.elapsed().as_secs_f64(),
        chosen_candidate: Some(cur_c),
    })
}

impl Selection {
    /// The steps as CSV.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "step,rung,candidate,accepted,delta_log_z,delta_log_z_err,cv_gain,cv_gain_se,delta_bic,reason\n",
        );
        let o = |v: Option<f64>| {
            v.filter(|x| x.is_finite())
                .map(|x| x.to_string())
                .unwrap_or_default()
        };
        for (i, st) in self.steps.iter().enumerate() {
            let _ = writeln!(
                s,
                "{},{},{},{},{},{},{},{},{},{}",
                i + 1,
                st.rung,
                st.candidate.as_deref().unwrap_or(""),
                st.accepted,
                o(st.delta_log_z.map(|d| d.0)),
                o(st.delta_log_z.map(|d| d.1)),
                o(st.cv_gain.map(|d| d.0)),
                o(st.cv_gain.map(|d| d.1)),
                o(st.delta_bic),
                st.reason.replace(',', ";")
            );
        }
        s
    }

    /// The selection as text.
    pub fn text(&self) -> String {
        let mut s = format!(
            "model selection (ladder `{}`, rule {:?}, Δ ln Z threshold {:.2})\n",
            self.ladder, self.rule, self.log_z_threshold
        );
        let b = &self.base;
        s += &format!(
            "start: `{}` ({}; free {}): chi2/dof {}, BIC {:.1}{}\n",
            b.label,
            b.model,
            b.free.join(", "),
            fmt_opt(b.reduced_chi2, 4),
            b.bic,
            b.evidence
                .as_ref()
                .map(|e| format!(", ln Z {:.2} ± {:.2}", e.log_z, e.uncertainty))
                .unwrap_or_default()
        );
        for (i, st) in self.steps.iter().enumerate() {
            s += &format!(
                "{}. {:<28} {:<9} {}\n",
                i + 1,
                st.rung,
                match (&st.candidate, st.accepted) {
                    (None, _) => "n/a",
                    (_, true) => "ACCEPTED",
                    (_, false) => "rejected",
                },
                st.reason
            );
            for r in &st.rows {
                if let (Some(m), true) = (&r.evidence_missing, r.usable()) {
                    s += &format!("   note: `{}`: no evidence: {m}\n", r.label);
                }
            }
        }
        s += &format!(
            "chosen: `{}` ({}; free {})\nwhy: {}\n({:.2} s)\n",
            self.chosen,
            self.chosen_model,
            self.chosen_free.join(", "),
            self.why,
            self.seconds
        );
        s
    }
}

/// Thickness starts for the film rung: 30 … 2970 nm every 60 nm (fringe period ≈ λ/(2 n_w) ≥
/// 150 nm in the visible, so every order has a start within its basin).
fn thickness_starts() -> Vec<f64> {
    (0..50).map(|i| 30.0 + 60.0 * i as f64).collect()
}

/// The rung that adds a wax film (thickness free in [0, 3000] nm, multi-start over orders).
fn film_rung() -> Rung {
    Rung {
        label: "+ wax film d".into(),
        alternatives: vec![Change {
            label: "+film".into(),
            free: vec![("thickness_nm".into(), 0.0, 3000.0)],
            multi_start: vec![("thickness_nm".into(), thickness_starts())],
            ..Default::default()
        }],
    }
}

/// The rung that frees the λ-law slope of n_w (prior box ±1.5e-4 nm⁻¹, see the module docs).
fn wax_law_rung() -> Rung {
    Rung {
        label: "+ λ-dependent n_w".into(),
        alternatives: vec![Change {
            label: "+dn/dλ".into(),
            free: vec![("n_w_slope".into(), -1.5e-4, 1.5e-4)],
            start: vec![("n_w_slope".into(), 0.0)],
            ..Default::default()
        }],
    }
}

/// The mirror-geometry ladder: `leaf_mirror_lambert` (bare Fresnel specular, unpolarized
/// Lambertian diffuse; n_w and per-band c(λ) free) → + roughness σs ∈ [0, 500] nm → + wax film
/// d ∈ [0, 3000] nm → + diffuse polarization (`leaf_mirror`: the diffuse light crosses the
/// cuticle) → + λ-dependent n_w (slope ∈ [−1.5e-4, 1.5e-4] nm⁻¹ with n_w ∈ [1.3, 2]: every point of the
/// box keeps the wax law n_w(λ) ≥ 1 over 400–2500 nm that the leaf models enforce, so the
/// uniform prior holds no point the model refuses; the thesis' −1.25e-4 lies inside). lc = 1200 nm, n_sub = 1.415 and
/// Ω_d = 1 sr stay fixed.
pub fn mirror_ladder() -> SelectLadder {
    SelectLadder {
        name: "mirror".into(),
        base: Candidate {
            label: "Lambertian+Fresnel".into(),
            model: "leaf_mirror_lambert".into(),
            spec: FitSpec {
                free: vec!["n_w".into()],
                per_band: vec!["k_l".into()],
                fixed: vec![
                    ("sigma_nm".into(), 0.0),
                    ("thickness_nm".into(), 0.0),
                    ("n_w_slope".into(), 0.0),
                ],
                start: vec![("n_w".into(), 1.5), ("k_l".into(), 0.1)],
                bounds: vec![("n_w".into(), 1.3, 2.0)],
            },
            ..Default::default()
        },
        rungs: vec![
            Rung {
                label: "+ roughness σs".into(),
                alternatives: vec![Change {
                    label: "+σs".into(),
                    free: vec![("sigma_nm".into(), 0.0, 500.0)],
                    multi_start: vec![("sigma_nm".into(), vec![20.0, 80.0, 200.0])],
                    ..Default::default()
                }],
            },
            film_rung(),
            Rung {
                label: "+ diffuse polarization".into(),
                alternatives: vec![Change {
                    label: "+diffpol".into(),
                    switch: vec![("leaf_mirror_lambert".into(), "leaf_mirror".into())],
                    ..Default::default()
                }],
            },
            wax_law_rung(),
        ],
    }
}

/// The BRF-geometry ladder: `leaf_brf_ct_lambert` (Cook–Torrance lobe with Fresnel, slope and
/// n_w free; unpolarized Lambertian diffuse, c(λ) per band) → GHS vs Cook–Torrance (switch to
/// `leaf_brf_ghs_lambert`, σs ∈ [0, 500] nm, lc fixed 1200 nm) → + wax film (GHS only) →
/// + diffuse polarization (`leaf_brf_ct` / `leaf_brf_ghs`) → + λ-dependent n_w.
pub fn brf_ladder() -> SelectLadder {
    SelectLadder {
        name: "brf".into(),
        base: Candidate {
            label: "CT+Lambertian".into(),
            model: "leaf_brf_ct_lambert".into(),
            spec: FitSpec {
                free: vec!["n_w".into(), "slope".into()],
                per_band: vec!["k_l".into()],
                fixed: vec![("n_w_slope".into(), 0.0)],
                start: vec![
                    ("n_w".into(), 1.5),
                    ("slope".into(), 0.3),
                    ("k_l".into(), 0.1),
                ],
                bounds: vec![("n_w".into(), 1.3, 2.0), ("slope".into(), 0.01, 1.0)],
            },
            ..Default::default()
        },
        rungs: vec![
            Rung {
                label: "GHS vs Cook–Torrance".into(),
                alternatives: vec![Change {
                    label: "→GHS".into(),
                    switch: vec![("leaf_brf_ct_lambert".into(), "leaf_brf_ghs_lambert".into())],
                    free: vec![("sigma_nm".into(), 0.0, 500.0)],
                    multi_start: vec![("sigma_nm".into(), vec![30.0, 100.0, 250.0])],
                    ..Default::default()
                }],
            },
            film_rung(),
            Rung {
                label: "+ diffuse polarization".into(),
                alternatives: vec![Change {
                    label: "+diffpol".into(),
                    switch: vec![
                        ("leaf_brf_ct_lambert".into(), "leaf_brf_ct".into()),
                        ("leaf_brf_ghs_lambert".into(), "leaf_brf_ghs".into()),
                    ],
                    ..Default::default()
                }],
            },
            wax_law_rung(),
        ],
    }
}

/// The ladder for a dataset: mirror when every row has θr = θi and φ = 180°, else BRF.
pub fn ladder_for(ds: &Dataset) -> SelectLadder {
    let mirror = (0..ds.len()).all(|i| {
        let (ti, tr, ph) = (ds.theta_i_deg()[i], ds.theta_r_deg()[i], ds.phi_deg()[i]);
        (tr - ti).abs() <= 1e-6 && ((ph - 180.0).abs() <= 1e-6 || ti <= 1e-9)
    });
    if mirror {
        mirror_ladder()
    } else {
        brf_ladder()
    }
}

/// A simulated mirror-mode measurement (for tests and examples).
#[derive(Clone, Debug)]
pub struct MirrorSim<'a> {
    /// A mirror composite id, e.g. `leaf_mirror`.
    pub model: &'a str,
    /// Parameter values (others at their defaults; `k_l` from [`MirrorSim::k_l`]).
    pub truth: &'a [(&'a str, f64)],
    /// c(λ) per band.
    pub k_l: &'a [f64],
    /// θ = θi = θr (deg).
    pub angles_deg: &'a [f64],
    /// Bands (nm).
    pub bands_nm: &'a [f64],
    /// Gaussian noise σ = `noise_rel` × value.
    pub noise_rel: f64,
    /// Noise seed.
    pub seed: u64,
}

/// Simulate `sim`: the model at θ × bands, channels s and p, seeded Gaussian noise.
///
/// # Errors
/// An unknown model or parameter, a model refusal.
pub fn simulate_mirror(reg: &Registry, sim: &MirrorSim<'_>) -> Result<Dataset, String> {
    let MirrorSim {
        model,
        truth,
        k_l,
        angles_deg,
        bands_nm,
        noise_rel,
        seed,
    } = *sim;
    let m = reg.get(model).map_err(|e| e.to_string())?;
    for (n, _) in truth {
        if !m.params().iter().any(|p| p.name == *n) {
            return Err(format!("model `{model}` has no parameter `{n}`"));
        }
    }
    let out_idx = |name: &str| {
        m.outputs()
            .iter()
            .position(|o| o.name == name)
            .ok_or_else(|| format!("model `{model}` has no output `{name}`"))
    };
    let (ks, kp) = (out_idx("brf_s")?, out_idx("brf_p")?);
    let n_out = m.outputs().len();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let unit = Normal::new(0.0, 1.0).map_err(|e| e.to_string())?;
    let mut ds = Dataset::new(crate::data::Quantity::Brf);
    for (b, &wl) in bands_nm.iter().enumerate() {
        let p: Vec<f64> = m
            .params()
            .iter()
            .map(|s| {
                if s.name == "k_l" {
                    k_l.get(b).copied().unwrap_or(s.default)
                } else {
                    truth
                        .iter()
                        .find(|(n, _)| *n == s.name)
                        .map(|(_, v)| *v)
                        .unwrap_or(s.default)
                }
            })
            .collect();
        let geoms: Vec<cuticle_models::model::Geometry> = angles_deg
            .iter()
            .map(|&t| cuticle_models::model::Geometry::from_deg(t, t, 180.0, wl))
            .collect();
        let mut out = vec![0.0; geoms.len() * n_out];
        m.eval(&p, &geoms, &mut out).map_err(|e| e.to_string())?;
        for (gi, &t) in angles_deg.iter().enumerate() {
            for (k, ch) in [(ks, crate::data::Channel::S), (kp, crate::data::Channel::P)] {
                let y = out[gi * n_out + k];
                let sigma = noise_rel * y.abs().max(1e-4);
                ds.push(crate::data::Row {
                    leaf_id: "simulated",
                    theta_i_deg: t,
                    theta_r_deg: t,
                    phi_deg: 180.0,
                    wavelength_nm: wl,
                    channel: ch,
                    value: y + sigma * unit.sample(&mut rng),
                    sigma,
                    mode: Some(crate::data::Mode::Mirror),
                })
                .map_err(|e| e.to_string())?;
            }
        }
    }
    Ok(ds)
}

#[cfg(test)]
mod tests;
