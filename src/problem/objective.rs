//! The one objective: [`FitProblem`] + robust [`Loss`] + [`Noise`] model + [`Prior`]s.
//!
//! Parameters x = (free model parameters of the problem…, [ln s]) where the last entry exists
//! only with a fitted noise scale ([`Noise::Scale`]); every σ_i is then multiplied by s.
//! With zᵢ = rᵢ/s, rᵢ = (modelᵢ − yᵢ)/σᵢ and n observations:
//!
//! - log-likelihood ℓ(x) = −½ Σ ρ(zᵢ²) − n ln s − Σ ln σᵢ − n ln C_ρ (a normalised density of
//!   the data for the linear, Huber and soft-L1 losses; for Cauchy, which has no normaliser,
//!   the C_ρ term is left out — see [`Loss::ln_normaliser`]);
//! - log-prior π(x) = Σⱼ [ln pⱼ(xⱼ) − ln Pⱼ(box)] over the free parameters: a prior truncated to
//!   the parameter's box and renormalised, or, without a prior, the uniform density of a
//!   finite box (flat, improper, when a bound is infinite: [`Objective::prior_is_proper`]);
//!   for ln s: ln p_s(eᵘ) + u (the prior is given on s; +u is the Jacobian of s = eᵘ);
//! - log-posterior π + ℓ, −∞ outside the box or a prior's support, where the model is **not**
//!   evaluated.
//!
//! The box of each parameter is the problem's bounds intersected with its prior's support.
//!
//! **Least-squares view** ([`LeastSquaresProblem`]): rows sign(zᵢ)√ρ(zᵢ²) (see [`Loss`]) and
//! one row per non-uniform prior ([`Prior::lsq_row`], Ceres's `NormalPrior` generalised), so
//! ½‖rows‖² = −(π + ℓ) + const at fixed s, and the LM finds the posterior mode. ln s is not a
//! least-squares parameter (n ln s is no square); [`Objective::fit`] pins it, profiles it
//! (maximises the posterior in s with the rest held) and alternates until both settle.
//!
//! **Samplers**: [`Objective`] is a [`LogPosterior`] and a [`LogDensity`] in x (walkers must
//! start inside the box); [`Unconstrained`] is the same posterior in u = T⁻¹(x) with the
//! log/logit [`Transform`]s and their ln|dx/du| terms added to the prior.

use super::lsq::check_finite;
use super::{FitProblem, Loss, Prior, ProblemError, Transform};
use crate::solve::lm::{
    self, BoundState, Bounds, EvalError, JacobianPattern, LeastSquaresProblem, LmError, LmReport,
    LmSettings, MissingStderr, ParamEstimate,
};
use crate::solve::mcmc::{LogDensity, LogPosterior};
use serde::Serialize;

/// Name of the noise parameter (ln s) in [`Objective::names`].
pub const NOISE_PARAM_NAME: &str = "ln_noise_scale";

/// The noise model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Noise {
    /// σᵢ as given in the observations.
    Known,
    /// σᵢ · s with s fitted: an extra parameter ln s (last in x), with a prior on s.
    Scale {
        /// Prior on s (support within [0, ∞); e.g. `half_cauchy(1)` or `log_normal(0, 1)`).
        prior: Prior,
        /// Start value of s (> 0, inside the prior's support).
        start: f64,
    },
}

/// Why an objective could not be built or fitted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum ObjectiveError {
    /// From building the underlying problem.
    #[error(transparent)]
    Problem(#[from] ProblemError),
    /// A prior that does not fit its parameter.
    #[error("prior on `{name}`: {reason}")]
    Prior {
        /// Parameter name.
        name: String,
        /// What is wrong and the fix.
        reason: String,
    },
    /// An invalid loss or noise setting.
    #[error("{0}")]
    Setting(String),
    /// A vector of the wrong length.
    #[error("{0}")]
    Shape(String),
    /// The least-squares solve could not start.
    #[error(transparent)]
    Lm(#[from] LmError),
}

/// The statistical objective over one [`FitProblem`].
#[derive(Debug)]
pub struct Objective {
    problem: FitProblem,
    loss: Loss,
    noise: Noise,
    /// One per free model parameter.
    priors: Vec<Option<Prior>>,
    names: Vec<String>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    start: Vec<f64>,
    /// Per parameter: constant added to its log prior (−ln mass of the box, or −ln width).
    ln_norm: Vec<f64>,
    proper: bool,
    /// Σ ln σᵢ.
    ln_sigma_sum: f64,
    /// ln C_ρ of the loss, if it exists.
    ln_c: Option<f64>,
    /// Free parameters with a least-squares prior row.
    prior_rows: Vec<usize>,
    transforms: Vec<Transform>,
}

impl Objective {
    /// Plain χ² objective: linear loss, σᵢ as given, no priors (flat in the box).
    pub fn new(problem: FitProblem) -> Objective {
        let n = problem.n_free();
        let mut o = Objective {
            ln_sigma_sum: problem.observations().iter().map(|o| o.sigma.ln()).sum(),
            problem,
            loss: Loss::Linear,
            noise: Noise::Known,
            priors: vec![None; n],
            names: Vec::new(),
            lower: Vec::new(),
            upper: Vec::new(),
            start: Vec::new(),
            ln_norm: Vec::new(),
            proper: true,
            ln_c: Loss::Linear.ln_normaliser(),
            prior_rows: Vec::new(),
            transforms: Vec::new(),
        };
        // Cannot fail without priors or noise scale.
        let _ = o.refresh();
        o
    }

    /// Use a robust loss.
    ///
    /// # Errors
    /// A scale that is not positive and finite; Cauchy together with a fitted noise scale
    /// (no normalisable likelihood in s).
    pub fn with_loss(mut self, loss: Loss) -> Result<Objective, ObjectiveError> {
        loss.validate().map_err(ObjectiveError::Setting)?;
        self.loss = loss;
        self.ln_c = loss.ln_normaliser();
        self.check_loss_noise()?;
        self.refresh()?;
        Ok(self)
    }

    /// Set the noise model.
    ///
    /// # Errors
    /// A prior on s whose support reaches below 0, a start outside that support, Cauchy loss.
    pub fn with_noise(mut self, noise: Noise) -> Result<Objective, ObjectiveError> {
        if let Noise::Scale { prior, start } = noise {
            let (lo, hi) = prior.support();
            if lo < 0.0 {
                return Err(ObjectiveError::Prior {
                    name: NOISE_PARAM_NAME.into(),
                    reason: format!(
                        "the noise scale s is positive, but {} extends to {lo}; use a prior on \
                         [0, ∞) (half_cauchy, log_normal, uniform on positive values)",
                        prior.describe()
                    ),
                });
            }
            if !(start > 0.0
                && start >= lo
                && start <= hi
                && prior.ln_pdf(start) > f64::NEG_INFINITY)
            {
                return Err(ObjectiveError::Prior {
                    name: NOISE_PARAM_NAME.into(),
                    reason: format!(
                        "start s = {start} must be > 0 and inside the support of {}",
                        prior.describe()
                    ),
                });
            }
        }
        self.noise = noise;
        self.check_loss_noise()?;
        self.refresh()?;
        Ok(self)
    }

    /// Put a prior on free parameter `name` (per-band names as `k_l[550]`, or the bare name for
    /// every band).
    ///
    /// # Errors
    /// Unknown name; a prior whose support misses the parameter's bounds or its start.
    pub fn with_prior(mut self, name: &str, prior: Prior) -> Result<Objective, ObjectiveError> {
        let idx: Vec<usize> = self
            .problem
            .names()
            .iter()
            .enumerate()
            .filter(|(_, n)| n.as_str() == name || n.split('[').next() == Some(name))
            .map(|(i, _)| i)
            .collect();
        if idx.is_empty() {
            return Err(ObjectiveError::Prior {
                name: name.into(),
                reason: format!(
                    "not a free parameter (free: {}); the noise scale's prior is set with \
                     with_noise",
                    self.problem.names().join(", ")
                ),
            });
        }
        let old = self.priors.clone();
        for i in idx {
            self.priors[i] = Some(prior);
        }
        if let Err(e) = self.refresh() {
            self.priors = old;
            let _ = self.refresh();
            return Err(e);
        }
        Ok(self)
    }

    fn check_loss_noise(&self) -> Result<(), ObjectiveError> {
        if matches!(self.noise, Noise::Scale { .. }) && matches!(self.loss, Loss::Cauchy { .. }) {
            return Err(ObjectiveError::Setting(
                "a fitted noise scale needs a normalisable likelihood, and the Cauchy loss has \
                 none (exp(−½ρ) decays as 1/|z|); use huber or soft_l1, or keep the noise known"
                    .into(),
            ));
        }
        Ok(())
    }

    /// Recompute names, boxes, normalisers, rows and transforms.
    fn refresh(&mut self) -> Result<(), ObjectiveError> {
        let p = &self.problem;
        let nf = p.n_free();
        let mut names = p.names().to_vec();
        let (mut lower, mut upper, mut start) =
            (p.lower().to_vec(), p.upper().to_vec(), p.start().to_vec());
        let mut ln_norm = vec![0.0; nf];
        let mut proper = true;
        let mut rows = Vec::new();
        for j in 0..nf {
            match self.priors[j] {
                Some(pr) => {
                    let (slo, shi) = pr.support();
                    let (lo, hi) = (lower[j].max(slo), upper[j].min(shi));
                    if lo.is_nan() || hi.is_nan() || lo >= hi {
                        return Err(ObjectiveError::Prior {
                            name: names[j].clone(),
                            reason: format!(
                                "{} has support [{slo}, {shi}], which misses the bounds [{}, {}]",
                                pr.describe(),
                                lower[j],
                                upper[j]
                            ),
                        });
                    }
                    if !(start[j] >= lo && start[j] <= hi && pr.ln_pdf(start[j]).is_finite()) {
                        return Err(ObjectiveError::Prior {
                            name: names[j].clone(),
                            reason: format!(
                                "start {} lies outside the support of {} within [{lo}, {hi}]; \
                                 set a start inside it",
                                start[j],
                                pr.describe()
                            ),
                        });
                    }
                    let m = pr.ln_mass(lo, hi);
                    if m == f64::NEG_INFINITY {
                        return Err(ObjectiveError::Prior {
                            name: names[j].clone(),
                            reason: format!(
                                "{} puts no probability mass on [{lo}, {hi}] in double precision",
                                pr.describe()
                            ),
                        });
                    }
                    ln_norm[j] = -m;
                    lower[j] = lo;
                    upper[j] = hi;
                    if pr.lsq_row(start[j]).is_some() {
                        rows.push(j);
                    }
                }
                None => {
                    if lower[j].is_finite() && upper[j].is_finite() {
                        ln_norm[j] = -(upper[j] - lower[j]).ln();
                    } else {
                        proper = false;
                    }
                }
            }
        }
        if let Noise::Scale { prior, start: s0 } = self.noise {
            let (slo, shi) = prior.support();
            names.push(NOISE_PARAM_NAME.into());
            lower.push(if slo > 0.0 {
                slo.ln()
            } else {
                f64::NEG_INFINITY
            });
            upper.push(shi.ln());
            start.push(s0.ln());
            ln_norm.push(0.0);
        }
        self.transforms = lower
            .iter()
            .zip(&upper)
            .map(|(&l, &u)| Transform::for_bounds(l, u))
            .collect();
        self.names = names;
        self.lower = lower;
        self.upper = upper;
        self.start = start;
        self.ln_norm = ln_norm;
        self.proper = proper;
        self.prior_rows = rows;
        Ok(())
    }

    /// The underlying problem.
    pub fn problem(&self) -> &FitProblem {
        &self.problem
    }
    /// The loss.
    pub fn loss(&self) -> Loss {
        self.loss
    }
    /// The noise model.
    pub fn noise(&self) -> Noise {
        self.noise
    }
    /// Prior of free model parameter `j` (None: flat in its box).
    pub fn prior(&self, j: usize) -> Option<Prior> {
        self.priors.get(j).copied().flatten()
    }
    /// Number of parameters (free model parameters, plus ln s when the noise is fitted).
    pub fn dim(&self) -> usize {
        self.names.len()
    }
    /// Parameter names (the noise parameter is [`NOISE_PARAM_NAME`]).
    pub fn names(&self) -> &[String] {
        &self.names
    }
    /// Lower ends of the boxes (bounds ∩ prior supports; for ln s, ln of the prior's).
    pub fn lower(&self) -> &[f64] {
        &self.lower
    }
    /// Upper ends of the boxes.
    pub fn upper(&self) -> &[f64] {
        &self.upper
    }
    /// Start vector (the problem's, then ln of the noise start).
    pub fn start(&self) -> &[f64] {
        &self.start
    }
    /// The sampler transforms, one per parameter.
    pub fn transforms(&self) -> &[Transform] {
        &self.transforms
    }
    /// True when the prior integrates to one (every parameter has a prior or a finite box):
    /// required for evidence.
    pub fn prior_is_proper(&self) -> bool {
        self.proper
    }
    /// True when the log-likelihood is a normalised density of the data (not for Cauchy).
    pub fn likelihood_is_normalised(&self) -> bool {
        self.ln_c.is_some()
    }
    /// True when the least-squares rows are the problem's own: no noise column, no robust
    /// loss, no prior rows (the Jacobian is then the problem's, written in place).
    fn plain_least_squares(&self) -> bool {
        self.problem.n_free() == self.dim()
            && self.loss == Loss::Linear
            && self.prior_rows.is_empty()
    }
    /// Index of the noise parameter, if fitted.
    pub fn noise_index(&self) -> Option<usize> {
        match self.noise {
            Noise::Known => None,
            Noise::Scale { .. } => Some(self.problem.n_free()),
        }
    }
    /// Number of observations.
    pub fn n_observations(&self) -> usize {
        self.problem.n_residuals()
    }

    fn check_dim(&self, x: &[f64]) -> Result<(), ObjectiveError> {
        if x.len() != self.dim() {
            return Err(ObjectiveError::Shape(format!(
                "x has {} values but the objective has {} parameters ({})",
                x.len(),
                self.dim(),
                self.names.join(", ")
            )));
        }
        Ok(())
    }

    /// Whether x lies in every box (false for NaN).
    pub fn in_box(&self, x: &[f64]) -> bool {
        x.len() == self.dim()
            && x.iter()
                .zip(self.lower.iter().zip(&self.upper))
                .all(|(v, (l, u))| *v >= *l && *v <= *u)
    }

    fn scale(&self, x: &[f64]) -> f64 {
        match self.noise_index() {
            Some(k) => x[k].exp(),
            None => 1.0,
        }
    }

    /// Weighted residuals rᵢ = (modelᵢ − yᵢ)/σᵢ (without s or the loss).
    ///
    /// # Errors
    /// Wrong length; a model refusal.
    pub fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), ObjectiveError> {
        self.check_dim(x)?;
        if r.len() != self.n_observations() {
            return Err(ObjectiveError::Shape(format!(
                "residual buffer has {} entries, need {}",
                r.len(),
                self.n_observations()
            )));
        }
        self.problem
            .residuals(&x[..self.problem.n_free()], r)
            .map_err(|e| ObjectiveError::Problem(e.into()))
    }

    /// χ² = Σ rᵢ² (plain, without s or the loss).
    ///
    /// # Errors
    /// As [`Objective::residuals`].
    pub fn chi2(&self, x: &[f64]) -> Result<f64, ObjectiveError> {
        let mut r = vec![0.0; self.n_observations()];
        self.residuals(x, &mut r)?;
        Ok(r.iter().map(|v| v * v).sum())
    }

    /// Log prior (normalised where [`Objective::prior_is_proper`]); −∞ outside the boxes or a
    /// support, NaN for a NaN coordinate or wrong length.
    pub fn log_prior(&self, x: &[f64]) -> f64 {
        if x.len() != self.dim() || x.iter().any(|v| v.is_nan()) {
            return f64::NAN;
        }
        if !self.in_box(x) {
            return f64::NEG_INFINITY;
        }
        let nf = self.problem.n_free();
        let mut lp = 0.0;
        for ((&xj, norm), prior) in x.iter().zip(&self.ln_norm).zip(&self.priors).take(nf) {
            lp += norm;
            if let Some(p) = prior {
                lp += p.ln_pdf(xj);
            }
        }
        if let Noise::Scale { prior, .. } = self.noise {
            let u = x[nf];
            lp += prior.ln_pdf(u.exp()) + u;
        }
        lp
    }

    fn ll_from_residuals(&self, r: &[f64], x: &[f64]) -> f64 {
        if self.loss == Loss::Linear {
            // Plain χ²: four running sums (vectorisable).
            let mut lanes = [0.0f64; 4];
            let chunks = r.chunks_exact(4);
            let tail = chunks.remainder();
            for c in chunks {
                for (l, &ri) in lanes.iter_mut().zip(c) {
                    *l += ri * ri;
                }
            }
            let mut acc = (lanes[0] + lanes[1]) + (lanes[2] + lanes[3]);
            for &ri in tail {
                acc += ri * ri;
            }
            return self.ll_from_chi2(acc, x);
        }
        let s = self.scale(x);
        let inv = 1.0 / s;
        let n = r.len() as f64;
        let mut acc = 0.0;
        for &ri in r {
            let z = ri * inv;
            acc += self.loss.rho(z * z)[0];
        }
        -0.5 * acc - n * s.ln() - self.ln_sigma_sum - n * self.ln_c.unwrap_or(0.0)
    }

    /// The Gaussian log-likelihood from χ² = Σ rᵢ² (plain loss): −χ²/(2s²) − n ln s − Σ ln σᵢ
    /// − n ln √(2π).
    fn ll_from_chi2(&self, chi2: f64, x: &[f64]) -> f64 {
        let s = self.scale(x);
        let inv = 1.0 / s;
        let n = self.n_observations() as f64;
        -0.5 * (chi2 * inv * inv) - n * s.ln() - self.ln_sigma_sum - n * self.ln_c.unwrap_or(0.0)
    }

    /// Log-likelihood (see the module docs). A model refusal inside the box gives −∞ (the
    /// data are impossible there); NaN residuals give NaN.
    pub fn log_likelihood(&self, x: &[f64]) -> f64 {
        if x.len() != self.dim() {
            return f64::NAN;
        }
        if self.loss == Loss::Linear {
            // Plain χ²: the sum of squares straight from the model's output block.
            return match self.problem.sum_sq_residuals(&x[..self.problem.n_free()]) {
                Ok(q) => self.ll_from_chi2(q, x),
                Err(_) => f64::NEG_INFINITY,
            };
        }
        // Per-thread residual buffer (one log-likelihood per sampler proposal).
        thread_local! {
            static R: super::ScratchCell = const { std::cell::RefCell::new(Vec::new()) };
        }
        super::with_scratch(&R, |r| {
            // Every residual is written (each observation belongs to one group): resized, not
            // cleared.
            r.resize(self.n_observations(), 0.0);
            match self.problem.residuals(&x[..self.problem.n_free()], r) {
                Ok(()) => self.ll_from_residuals(r, x),
                Err(_) => f64::NEG_INFINITY,
            }
        })
    }

    /// Log posterior: prior + likelihood, −∞ (model not evaluated) outside the boxes or a
    /// prior's support.
    pub fn log_posterior(&self, x: &[f64]) -> f64 {
        let lp = self.log_prior(x);
        if lp == f64::NEG_INFINITY || lp.is_nan() {
            return lp;
        }
        lp + self.log_likelihood(x)
    }

    /// −log posterior and its gradient (`grad.len() == dim`), in x. +∞ (gradient untouched)
    /// outside the box.
    ///
    /// # Errors
    /// Wrong lengths; a model refusal (inside the box: a cross-parameter constraint).
    pub fn neg_log_posterior_gradient(
        &self,
        x: &[f64],
        grad: &mut [f64],
    ) -> Result<f64, ObjectiveError> {
        self.check_dim(x)?;
        if grad.len() != self.dim() {
            return Err(ObjectiveError::Shape(format!(
                "gradient buffer has {} entries, need {}",
                grad.len(),
                self.dim()
            )));
        }
        let lp = self.log_prior(x);
        if lp == f64::NEG_INFINITY || lp.is_nan() {
            return Ok(-lp);
        }
        let nf = self.problem.n_free();
        let m = self.n_observations();
        let mut r = vec![0.0; m];
        let mut jac = vec![0.0; m * nf];
        self.problem
            .residuals_jacobian(&x[..nf], &mut r, &mut jac)
            .map_err(|e| ObjectiveError::Problem(e.into()))?;
        let ll = self.ll_from_residuals(&r, x);
        let s = self.scale(x);
        grad.iter_mut().for_each(|g| *g = 0.0);
        let mut sum_rho1_z2 = 0.0;
        for i in 0..m {
            let z = r[i] / s;
            let d1 = self.loss.rho(z * z)[1];
            sum_rho1_z2 += d1 * z * z;
            let w = d1 * z / s;
            for j in 0..nf {
                grad[j] += w * jac[i * nf + j];
            }
        }
        for j in 0..nf {
            if let Some(p) = self.priors[j] {
                grad[j] -= p.d_ln_pdf(x[j]);
            }
        }
        if let Noise::Scale { prior, .. } = self.noise {
            // d(−ℓ)/du = n − Σρ′z²; d(−ln p_s(eᵘ) − u)/du = −p_s′/p_s·s − 1.
            grad[nf] = m as f64 - sum_rho1_z2 - prior.d_ln_pdf(s) * s - 1.0;
        }
        Ok(-(lp + ll))
    }

    /// The posterior in unconstrained coordinates (for samplers).
    pub fn unconstrained(&self) -> Unconstrained<'_> {
        Unconstrained { obj: self }
    }

    /// x(u) for every coordinate.
    pub fn to_x(&self, u: &[f64]) -> Vec<f64> {
        u.iter()
            .zip(&self.transforms)
            .map(|(&v, t)| t.to_x(v))
            .collect()
    }

    /// u(x) for every coordinate (±∞ at a bound).
    pub fn to_u(&self, x: &[f64]) -> Vec<f64> {
        x.iter()
            .zip(&self.transforms)
            .map(|(&v, t)| t.to_u(v))
            .collect()
    }

    /// Bounds for the least-squares view with ln s pinned at `ln_s` (ignored without noise).
    pub fn lm_bounds(&self, ln_s: f64) -> Bounds {
        let (mut lo, mut hi) = (self.lower.clone(), self.upper.clone());
        if let Some(k) = self.noise_index() {
            lo[k] = ln_s;
            hi[k] = ln_s;
        }
        Bounds::new(lo, hi)
    }

    /// The posterior-maximising ln s with the model parameters of `x` held: solves
    /// d(π + ℓ)/du = 0 by bisection on the box of ln s (the derivative decreases in u for
    /// the losses and usual priors here; the box end is returned when it does not change sign).
    fn profile_noise(&self, x: &[f64]) -> Option<f64> {
        let k = self.noise_index()?;
        let Noise::Scale { prior, .. } = self.noise else {
            return None;
        };
        let mut r = vec![0.0; self.n_observations()];
        self.problem.residuals(&x[..k], &mut r).ok()?;
        let m = r.len() as f64;
        let g = |u: f64| -> f64 {
            let s = u.exp();
            let mut acc = 0.0;
            for &ri in &r {
                let z = ri / s;
                acc += self.loss.rho(z * z)[1] * z * z;
            }
            acc - m + prior.d_ln_pdf(s) * s + 1.0
        };
        // Bracket around the linear-loss estimate √(χ²/m).
        let chi2: f64 = r.iter().map(|v| v * v).sum();
        let guess = (0.5 * (chi2 / m).max(1e-300).ln()).clamp(-700.0, 700.0);
        let (lo_box, hi_box) = (self.lower[k], self.upper[k]);
        let mut a = (guess - 5.0).max(lo_box.max(-745.0));
        let mut b = (guess + 5.0).min(hi_box.min(709.0));
        let mut ga = g(a);
        let mut gb = g(b);
        let mut tries = 0;
        while ga < 0.0 && a > lo_box.max(-745.0) && tries < 60 {
            a = (a - 10.0).max(lo_box.max(-745.0));
            ga = g(a);
            tries += 1;
        }
        while gb > 0.0 && b < hi_box.min(709.0) && tries < 120 {
            b = (b + 10.0).min(hi_box.min(709.0));
            gb = g(b);
            tries += 1;
        }
        if ga <= 0.0 {
            return Some(a);
        }
        if gb >= 0.0 {
            return Some(b);
        }
        for _ in 0..200 {
            let c = 0.5 * (a + b);
            if c <= a || c >= b {
                break;
            }
            if g(c) > 0.0 {
                a = c;
            } else {
                b = c;
            }
        }
        Some(0.5 * (a + b))
    }

    /// Posterior mode by the bounded LM on the least-squares view, from `x0` (or the start).
    ///
    /// With a fitted noise scale, alternates an LM solve at fixed s with profiling s (at most
    /// 30 rounds, until ln s changes by < 1e-12): one round when there are no priors on model
    /// parameters and the loss is linear (the model optimum does not depend on s then).
    ///
    /// # Errors
    /// Wrong start length, a start outside the boxes, invalid bounds (from the LM).
    pub fn fit(
        &self,
        x0: Option<&[f64]>,
        settings: &LmSettings,
    ) -> Result<ObjectiveFit, ObjectiveError> {
        let mut x = x0.unwrap_or(&self.start).to_vec();
        self.check_dim(&x)?;
        let rounds = match self.noise_index() {
            None => 1,
            Some(_) => 30,
        };
        let mut report: Option<LmReport> = None;
        for round in 0..rounds {
            let ln_s = self.noise_index().map_or(0.0, |k| x[k]);
            let rep = lm::solve(self, &x, &self.lm_bounds(ln_s), settings)?;
            x = rep.x.clone();
            let mut done = true;
            if let (Some(k), Some(u)) = (self.noise_index(), self.profile_noise(&x)) {
                done = (u - x[k]).abs() < 1e-12 * (1.0 + u.abs())
                    || (round == 0 && self.prior_rows.is_empty() && self.loss == Loss::Linear);
                x[k] = u;
            }
            report = Some(rep);
            if done {
                break;
            }
        }
        let mut report = report.ok_or_else(|| ObjectiveError::Setting("no LM round ran".into()))?;
        if let Some(k) = self.noise_index() {
            report.x[k] = x[k];
            report.params[k].value = x[k];
        }
        let reasons = report
            .params
            .iter()
            .enumerate()
            .map(|(i, p)| {
                if Some(i) == self.noise_index() {
                    Some(format!(
                        "the noise scale is not a least-squares parameter: it was profiled \
                         (set to its posterior-maximising value s = {:.6e} given the other \
                         parameters); its uncertainty comes from sampling (sample())",
                        x[i].exp()
                    ))
                } else {
                    missing_reason(p, self.lower[i], self.upper[i], &report)
                }
            })
            .collect();
        let log_posterior = self.log_posterior(&x);
        Ok(ObjectiveFit {
            chi2: self.chi2(&x).unwrap_or(f64::NAN),
            log_posterior,
            noise_scale: self.noise_index().map(|k| x[k].exp()),
            missing_reasons: reasons,
            report,
        })
    }
}

/// What [`Objective::fit`] returns.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ObjectiveFit {
    /// The LM report (x includes ln s when the noise is fitted, set to its profiled value).
    pub report: LmReport,
    /// Plain χ² = Σ rᵢ² at the optimum.
    pub chi2: f64,
    /// Log posterior at the optimum.
    pub log_posterior: f64,
    /// Fitted noise scale s, if any.
    pub noise_scale: Option<f64>,
    /// Per parameter: why its standard error is missing, in words (None when present).
    pub missing_reasons: Vec<Option<String>>,
}

/// In words, why parameter `p` of `report` has no standard error (None when it has one).
/// `lower`/`upper` are its bounds, named in the at-bound text.
pub fn missing_reason(
    p: &ParamEstimate,
    lower: f64,
    upper: f64,
    report: &LmReport,
) -> Option<String> {
    let m = p.missing?;
    Some(match m {
        MissingStderr::AtBound => {
            let (side, b) = match p.bound {
                BoundState::AtUpper => ("upper", upper),
                _ => ("lower", lower),
            };
            format!(
                "ended at its {side} bound {b}: the cost still falls beyond the bound, so the \
                 optimum is not a stationary point and the curvature (JᵀJ) error bar does not \
                 describe it (the likelihood is cut off there); it was held at the bound for the \
                 other parameters' errors. Widen the bound if it is not physical, or sample the \
                 posterior for a one-sided interval"
            )
        }
        MissingStderr::Singular => {
            let dirs: Vec<&str> = report
                .unidentifiable
                .iter()
                .filter(|d| d.terms.iter().any(|t| t.name == p.name))
                .map(|d| d.description.as_str())
                .collect();
            if dirs.is_empty() {
                "the Jacobian is singular in this parameter's direction: the data do not \
                 constrain it"
                    .to_string()
            } else {
                format!(
                    "unidentifiable: moving along {} leaves the fit unchanged to first order, so \
                     the data cannot tell these parameters apart (fix one, add a prior, or add \
                     data that separates them)",
                    dirs.join("; ")
                )
            }
        }
        MissingStderr::Fixed => "fixed (lower bound = upper bound): not fitted".to_string(),
        MissingStderr::ZeroDof => format!(
            "no degrees of freedom left (dof = {}): χ²/dof, which scales the covariance, is \
             undefined; add data or fix parameters",
            report.dof
        ),
        MissingStderr::NoJacobian => {
            "the Jacobian at the optimum was not finite, so no covariance could be formed"
                .to_string()
        }
        MissingStderr::NotRequested => {
            "not computed: the uncertainty analysis was switched off for this solve \
             (LmSettings::uncertainty)"
                .to_string()
        }
    })
}

fn eval_err(e: ObjectiveError) -> EvalError {
    match e {
        ObjectiveError::Shape(s) => EvalError::Shape(s),
        other => EvalError::Refused(other.to_string()),
    }
}

impl LeastSquaresProblem for Objective {
    fn n_params(&self) -> usize {
        self.dim()
    }
    fn n_residuals(&self) -> usize {
        self.n_observations() + self.prior_rows.len()
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        let m = self.n_observations();
        if r.len() != self.n_residuals() || x.len() != self.dim() {
            return Err(EvalError::Shape(format!(
                "objective: x {} (need {}), r {} (need {})",
                x.len(),
                self.dim(),
                r.len(),
                self.n_residuals()
            )));
        }
        Objective::residuals(self, x, &mut r[..m]).map_err(eval_err)?;
        let inv = 1.0 / self.scale(x);
        for v in r[..m].iter_mut() {
            *v = self.loss.row(*v * inv).0;
        }
        for (q, &j) in self.prior_rows.iter().enumerate() {
            r[m + q] = self.priors[j]
                .and_then(|p| p.lsq_row(x[j]))
                .map_or(f64::NAN, |v| v.0);
        }
        check_finite("residual", r)
    }
    fn jacobian_col_major(
        &self,
        x: &[f64],
        r: &mut [f64],
        jac: &mut [f64],
    ) -> Result<(), EvalError> {
        if self.plain_least_squares() && x.len() == self.dim() && r.len() == self.n_residuals() {
            // The problem's residuals and Jacobian, written in place.
            return LeastSquaresProblem::jacobian_col_major(&self.problem, x, r, jac);
        }
        crate::solve::lm::jacobian_transposed(self, x, r, jac)
    }
    fn writes_col_major(&self) -> bool {
        self.plain_least_squares()
    }
    fn speculative_jacobian(&self) -> bool {
        self.plain_least_squares() && LeastSquaresProblem::speculative_jacobian(&self.problem)
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> Result<(), EvalError> {
        let m = self.n_observations();
        let n = self.dim();
        let nf = self.problem.n_free();
        if r.len() != self.n_residuals() || x.len() != n || jac.len() != self.n_residuals() * n {
            return Err(EvalError::Shape(format!(
                "objective: x {} (need {n}), r {} (need {}), jacobian {} (need {})",
                x.len(),
                r.len(),
                self.n_residuals(),
                jac.len(),
                self.n_residuals() * n
            )));
        }
        if self.plain_least_squares() {
            // Plain least squares (no noise column, loss or prior rows): the problem's
            // residuals and Jacobian are the objective's, written in place.
            return LeastSquaresProblem::jacobian(&self.problem, x, r, jac);
        }
        let mut jf = vec![0.0; m * nf];
        self.problem
            .residuals_jacobian(&x[..nf], &mut r[..m], &mut jf)?;
        let inv = 1.0 / self.scale(x);
        jac.iter_mut().for_each(|v| *v = 0.0);
        for i in 0..m {
            let z = r[i] * inv;
            let (row, d) = self.loss.row(z);
            r[i] = row;
            for j in 0..nf {
                jac[i * n + j] = d * jf[i * nf + j] * inv;
            }
            if let Some(k) = self.noise_index() {
                jac[i * n + k] = -d * z;
            }
        }
        for (q, &j) in self.prior_rows.iter().enumerate() {
            let (v, d) = self.priors[j]
                .and_then(|p| p.lsq_row(x[j]))
                .unwrap_or((f64::NAN, f64::NAN));
            r[m + q] = v;
            jac[(m + q) * n + j] = d;
        }
        check_finite("residual", r)?;
        check_finite("jacobian", jac)
    }
    fn param_name(&self, i: usize) -> String {
        self.names[i].clone()
    }
    /// The problem's per-band pattern, plus the noise-scale column on every observation row
    /// and one column per prior row.
    fn jacobian_pattern(&self) -> Option<JacobianPattern> {
        let base = self.problem.jacobian_pattern();
        let noise = self.noise_index();
        let mut start = Vec::with_capacity(self.n_residuals() + 1);
        let mut cols = Vec::with_capacity(base.nnz() + self.n_observations());
        start.push(0);
        for i in 0..self.n_observations() {
            cols.extend_from_slice(&base.cols[base.start[i]..base.start[i + 1]]);
            cols.extend(noise);
            start.push(cols.len());
        }
        for &j in &self.prior_rows {
            cols.push(j);
            start.push(cols.len());
        }
        let p = JacobianPattern { start, cols };
        p.is_sparse(self.n_residuals(), self.dim()).then_some(p)
    }
    fn jacobian_sparse(&self, x: &[f64], r: &mut [f64], vals: &mut [f64]) -> Result<(), EvalError> {
        let m = self.n_observations();
        let nf = self.problem.n_free();
        let base = self.problem.jacobian_pattern();
        let noise = self.noise_index();
        let per_noise = usize::from(noise.is_some());
        let need = base.nnz() + m * per_noise + self.prior_rows.len();
        if r.len() != self.n_residuals() || x.len() != self.dim() || vals.len() != need {
            return Err(EvalError::Shape(format!(
                "objective: x {} (need {}), r {} (need {}), sparse Jacobian {} (need {need})",
                x.len(),
                self.dim(),
                r.len(),
                self.n_residuals(),
                vals.len()
            )));
        }
        // The problem's entries first (into the front of vals), then spread row by row from
        // the back so that each row gains its noise entry without overwriting unread ones.
        self.problem
            .residuals_jacobian_sparse(&x[..nf], &mut r[..m], &mut vals[..base.nnz()])?;
        let inv = 1.0 / self.scale(x);
        let mut out = base.nnz() + m * per_noise;
        for i in (0..m).rev() {
            let (lo, hi) = (base.start[i], base.start[i + 1]);
            let z = r[i] * inv;
            let (row, d) = self.loss.row(z);
            r[i] = row;
            if noise.is_some() {
                out -= 1;
                vals[out] = -d * z;
            }
            for t in (lo..hi).rev() {
                out -= 1;
                vals[out] = d * vals[t] * inv;
            }
        }
        let first = base.nnz() + m * per_noise;
        for (q, &j) in self.prior_rows.iter().enumerate() {
            let (v, d) = self.priors[j]
                .and_then(|p| p.lsq_row(x[j]))
                .unwrap_or((f64::NAN, f64::NAN));
            r[m + q] = v;
            vals[first + q] = d;
        }
        Ok(())
    }
}

impl LogPosterior for Objective {
    fn dim(&self) -> usize {
        Objective::dim(self)
    }
    fn log_prior(&self, x: &[f64]) -> f64 {
        Objective::log_prior(self, x)
    }
    fn log_likelihood(&self, x: &[f64]) -> f64 {
        Objective::log_likelihood(self, x)
    }
}

impl LogDensity for Objective {
    fn dim(&self) -> usize {
        Objective::dim(self)
    }
    fn log_density(&self, x: &[f64]) -> f64 {
        self.log_posterior(x)
    }
}

/// The objective's posterior in unconstrained coordinates u (x = T(u), see [`Transform`]):
/// log prior(u) = π(T(u)) + Σ ln|dxⱼ/duⱼ|, log likelihood(u) = ℓ(T(u)). Every u ∈ ℝᵈ is
/// inside the box, so samplers need no bounds.
#[derive(Clone, Copy, Debug)]
pub struct Unconstrained<'a> {
    obj: &'a Objective,
}

impl Unconstrained<'_> {
    /// The objective.
    pub fn objective(&self) -> &Objective {
        self.obj
    }
    /// Σ ln|dxⱼ/duⱼ|.
    pub fn ln_jacobian(&self, u: &[f64]) -> f64 {
        u.iter()
            .zip(self.obj.transforms())
            .map(|(&v, t)| t.ln_jacobian(v))
            .sum()
    }
}

impl LogPosterior for Unconstrained<'_> {
    fn dim(&self) -> usize {
        self.obj.dim()
    }
    fn log_prior(&self, u: &[f64]) -> f64 {
        if u.len() != self.obj.dim() {
            return f64::NAN;
        }
        let x = self.obj.to_x(u);
        let lp = self.obj.log_prior(&x);
        if lp == f64::NEG_INFINITY || lp.is_nan() {
            return lp;
        }
        lp + self.ln_jacobian(u)
    }
    fn log_likelihood(&self, u: &[f64]) -> f64 {
        if u.len() != self.obj.dim() {
            return f64::NAN;
        }
        self.obj.log_likelihood(&self.obj.to_x(u))
    }
}

impl LogDensity for Unconstrained<'_> {
    fn dim(&self) -> usize {
        self.obj.dim()
    }
    fn log_density(&self, u: &[f64]) -> f64 {
        let lp = LogPosterior::log_prior(self, u);
        if lp == f64::NEG_INFINITY || lp.is_nan() {
            return lp;
        }
        lp + LogPosterior::log_likelihood(self, u)
    }
}

#[allow(dead_code)]
fn assert_send_sync() {
    fn is<T: Send + Sync>() {}
    is::<Objective>();
    is::<Unconstrained<'static>>();
    is::<ObjectiveFit>();
}
