//! The objective: a registered model + observations + a parameter layout → weighted residuals
//! and their exact Jacobian (dual numbers through the model), and on top of that the
//! statistical [`Objective`] every solver and sampler uses.
//!
//! Layers:
//! - [`FitProblem`]: model parameters are each **fixed**, **free** (one value), **per band**
//!   (one free value per distinct wavelength in the data, e.g. `k_l`) or **tied** to another
//!   ([`Tie`]: equal to it or a fixed multiple of it). Free values carry box bounds (inside the
//!   model's physical range, narrowed by ties). Residuals are r_i = (model_i − y_i)/σ_i, so
//!   ‖r‖² = χ². Without per-band parameters every distinct geometry is evaluated in one model
//!   call (2101 PROSPECT bands: one call, not 2101).
//! - [`Objective`] (`objective.rs`): a `FitProblem` + a robust [`Loss`] + an optional fitted
//!   noise scale (parameter ln s) + [`Prior`]s → χ², log-likelihood, log-prior, log-posterior
//!   and its gradient. It implements the LM's [`LeastSquaresProblem`](crate::solve::lm) (robust
//!   rows and prior rows, so LM finds the posterior mode) and the samplers'
//!   [`LogPosterior`](crate::solve::mcmc::LogPosterior) / `LogDensity`; [`Unconstrained`] is
//!   its image under the log/logit [`Transform`]s, with their Jacobian terms.

mod loss;
mod lsq;
mod objective;
mod prior;
mod transform;

#[cfg(test)]
mod tests_objective;

pub use loss::Loss;
pub use objective::{
    missing_reason, Noise, Objective, ObjectiveError, ObjectiveFit, Unconstrained, NOISE_PARAM_NAME,
};
pub use prior::{Prior, PriorError, PriorKind};
pub use transform::Transform;

use cuticle_models::model::{Geometry, Model, ModelError};
use cuticle_models::scalar::Dual;
use cuticle_models::Dual4;
use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::Arc;

/// One evaluation pass of [`FitProblem::residuals_jacobian`]: derivative parts (or values of
/// a value pass), and the values of a dual pass that also supplies the residuals (else empty).
/// One model pass's inputs and outputs in its scalar (reused across the passes of a
/// Jacobian on one thread).
#[derive(Default)]
struct PassBuffers {
    out: Vec<f64>,
    pd: Vec<Dual>,
    od: Vec<Dual>,
    pd4: Vec<Dual4>,
    od4: Vec<Dual4>,
}

/// A per-thread scratch buffer (see [`with_scratch`]).
pub(crate) type ScratchCell = std::cell::RefCell<Vec<f64>>;

thread_local! {
    /// The model's output block of [`FitProblem`]'s f64 passes: a per-thread buffer reused
    /// across calls (samplers evaluate once per proposal).
    static MODEL_OUT: ScratchCell = const { std::cell::RefCell::new(Vec::new()) };
}

/// Run `f` on the per-thread buffer `cell` (contents unspecified; `f` sizes it), or on a fresh
/// one when the buffer is already in use further up this thread's stack. Hot per-proposal
/// paths use it because a fresh full-spectrum block (> 128 KiB) is an mmap with page faults
/// on every call.
pub(crate) fn with_scratch<T: 'static, R>(
    cell: &'static std::thread::LocalKey<std::cell::RefCell<Vec<T>>>,
    f: impl FnOnce(&mut Vec<T>) -> R,
) -> R {
    cell.with(|c| match c.try_borrow_mut() {
        Ok(mut v) => f(&mut v),
        Err(_) => f(&mut Vec::new()),
    })
}

/// One observed value: a model output at a geometry, with its standard deviation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observation {
    /// Geometry (internal units).
    pub geom: Geometry,
    /// Index into the model's outputs.
    pub output: usize,
    /// Observed value.
    pub value: f64,
    /// Standard deviation (> 0).
    pub sigma: f64,
}

/// A tie of one model parameter to another (a closed set: no expression language).
///
/// Indices are positions in the model's [`Model::params`] (see [`FitProblem::param_index`]).
/// The target must be free or per band; the tied value follows it in every band.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tie {
    /// p = p_of.
    EqualTo(usize),
    /// p = factor · p_of (factor finite and ≠ 0).
    ScaleOf {
        /// The parameter followed.
        of: usize,
        /// The multiple.
        factor: f64,
    },
}

impl Tie {
    fn target(&self) -> usize {
        match *self {
            Tie::EqualTo(k) | Tie::ScaleOf { of: k, .. } => k,
        }
    }
    fn factor(&self) -> f64 {
        match *self {
            Tie::EqualTo(_) => 1.0,
            Tie::ScaleOf { factor, .. } => factor,
        }
    }
}

/// How one model parameter enters the fit.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Role {
    /// Held at a value.
    Fixed(f64),
    /// One free value, starting here.
    Free(f64),
    /// One free value per band, all starting here.
    PerBand(f64),
    /// Follows another (free or per-band) parameter.
    Tied(Tie),
}

/// Errors building a problem.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum ProblemError {
    /// Wrong number of roles or an output index out of range.
    #[error("{0}")]
    Shape(String),
    /// A σ that is not positive and finite, or a non-finite value.
    #[error("observation {index}: {reason}")]
    BadObservation {
        /// Observation index.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// A start value or bound outside the physical range.
    #[error("parameter `{name}`: {reason}")]
    BadParameter {
        /// Parameter name.
        name: String,
        /// What is wrong and the fix.
        reason: String,
    },
    /// The model refused a geometry.
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// Where one model parameter's value comes from.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Source {
    Fixed(f64),
    /// Free column.
    Free(usize),
    /// First band's free column.
    PerBand(usize),
    /// factor × model parameter `of`.
    Tied {
        of: usize,
        factor: f64,
    },
}

/// One batch of model evaluation: its distinct geometries and, per observation, where its
/// value sits in the output.
#[derive(Clone, Debug, Default)]
struct Group {
    geoms: Vec<Geometry>,
    /// (observation index, position in the group's model output block = geometry slot ·
    /// n_outputs + output index).
    obs: Vec<(usize, usize)>,
    /// The same observations as three aligned columns sorted by output-block position
    /// (position, value, 1/σ): the sum of squares streams them without touching observation
    /// order.
    at: Vec<usize>,
    val: Vec<f64>,
    inv_sigma: Vec<f64>,
    /// The positions are exactly 0, 1, …, block length − 1 (every output at every geometry
    /// observed once): the block and the columns line up, no gather is needed.
    dense: bool,
}

/// A bound least-squares problem over one model.
pub struct FitProblem {
    model: Arc<dyn Model>,
    obs: Vec<Observation>,
    /// The Jacobian's sparsity pattern, built on first use.
    pattern: std::sync::OnceLock<crate::solve::lm::JacobianPattern>,
    /// `obs[i].value` and `1 / obs[i].sigma` as flat columns (the residual loops read only
    /// these; a product is cheaper than a quotient in the samplers' hot loop).
    value: Vec<f64>,
    inv_sigma: Vec<f64>,
    /// Distinct wavelengths (nm), sorted.
    bands: Vec<f64>,
    /// One group per band when a parameter is per band, otherwise a single group.
    groups: Vec<Group>,
    per_band_groups: bool,
    roles: Vec<Role>,
    sources: Vec<Source>,
    names: Vec<String>,
    start: Vec<f64>,
    lower: Vec<f64>,
    upper: Vec<f64>,
}

impl std::fmt::Debug for FitProblem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FitProblem")
            .field("model", &self.model.id())
            .field("n_obs", &self.obs.len())
            .field("free", &self.names)
            .finish()
    }
}

fn geom_key(g: &Geometry) -> [u64; 4] {
    [
        g.theta_i.to_bits(),
        g.theta_r.to_bits(),
        g.phi.to_bits(),
        g.wavelength_nm.to_bits(),
    ]
}

impl FitProblem {
    /// Build a problem. `roles` has one entry per model parameter; bounds of free parameters are
    /// the physical ranges (narrow them with [`FitProblem::set_bounds`]), intersected with the
    /// ranges their tied parameters allow.
    ///
    /// # Errors
    /// Shape mismatches, bad observations, starts outside the physical range, a tie to a
    /// parameter that is not free/per band (or out of range, or to itself), a tie factor that
    /// is zero or not finite, geometry the model refuses.
    pub fn new(
        model: Arc<dyn Model>,
        obs: Vec<Observation>,
        roles: Vec<Role>,
    ) -> Result<Self, ProblemError> {
        let specs = model.params();
        if roles.len() != specs.len() {
            return Err(ProblemError::Shape(format!(
                "model `{}` has {} parameters, {} roles given",
                model.id(),
                specs.len(),
                roles.len()
            )));
        }
        let n_out = model.outputs().len();
        for (i, o) in obs.iter().enumerate() {
            if o.output >= n_out {
                return Err(ProblemError::Shape(format!(
                    "observation {i}: output index {} ≥ {n_out}",
                    o.output
                )));
            }
            if !(o.sigma.is_finite() && o.sigma > 0.0) {
                return Err(ProblemError::BadObservation {
                    index: i,
                    reason: format!("sigma = {} must be positive and finite", o.sigma),
                });
            }
            if !o.value.is_finite() {
                return Err(ProblemError::BadObservation {
                    index: i,
                    reason: format!("value = {} is not finite", o.value),
                });
            }
            model.check_geometry(&o.geom)?;
        }
        let mut bands: Vec<f64> = obs.iter().map(|o| o.geom.wavelength_nm).collect();
        bands.sort_by(f64::total_cmp);
        bands.dedup();
        let per_band_groups = roles.iter().any(|r| matches!(r, Role::PerBand(_)));
        let n_groups = if per_band_groups { bands.len() } else { 1 };
        let mut groups = vec![Group::default(); n_groups];
        let mut slots: Vec<HashMap<[u64; 4], usize>> = vec![HashMap::new(); n_groups];
        for (i, o) in obs.iter().enumerate() {
            let b = if per_band_groups {
                bands.partition_point(|&w| w < o.geom.wavelength_nm)
            } else {
                0
            };
            let g = &mut groups[b];
            let slot = *slots[b].entry(geom_key(&o.geom)).or_insert_with(|| {
                g.geoms.push(o.geom);
                g.geoms.len() - 1
            });
            g.obs.push((i, slot * n_out + o.output));
        }
        let bad = |name: &str, reason: String| ProblemError::BadParameter {
            name: name.into(),
            reason,
        };
        let mut sources = Vec::with_capacity(specs.len());
        let (mut names, mut start, mut lower, mut upper) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (s, r) in specs.iter().zip(&roles) {
            let v = match *r {
                Role::Fixed(v) | Role::Free(v) | Role::PerBand(v) => v,
                Role::Tied(_) => {
                    // Placeholder; resolved below once every free column exists.
                    sources.push(Source::Fixed(f64::NAN));
                    continue;
                }
            };
            if !s.contains(v) {
                return Err(bad(
                    s.name,
                    format!(
                        "start/fixed value {v} outside the physical range {} {}",
                        s.range_text(),
                        s.unit
                    ),
                ));
            }
            match *r {
                Role::Fixed(_) => sources.push(Source::Fixed(v)),
                Role::Free(v) => {
                    sources.push(Source::Free(names.len()));
                    names.push(s.name.to_string());
                    start.push(v);
                    lower.push(s.min);
                    upper.push(s.max);
                }
                Role::PerBand(v) => {
                    sources.push(Source::PerBand(names.len()));
                    for &w in &bands {
                        names.push(format!("{}[{w}]", s.name));
                        start.push(v);
                        lower.push(s.min);
                        upper.push(s.max);
                    }
                }
                Role::Tied(_) => {} // resolved below
            }
        }
        // Ties: validate, then narrow the target's bounds to what the tied range allows.
        for (k, r) in roles.iter().enumerate() {
            let Role::Tied(tie) = *r else { continue };
            let name = specs[k].name;
            let of = tie.target();
            let f = tie.factor();
            if of >= specs.len() || of == k {
                return Err(bad(
                    name,
                    format!(
                        "tied to parameter index {of}, which is {}; tie to another of the \
                         model's {} parameters (see `cuticle models show {}`)",
                        if of == k { "itself" } else { "out of range" },
                        specs.len(),
                        model.id()
                    ),
                ));
            }
            if !(f.is_finite() && f != 0.0) {
                return Err(bad(name, format!("tie factor {f} must be finite and ≠ 0")));
            }
            let cols: Vec<usize> = match sources[of] {
                Source::Free(c) => vec![c],
                Source::PerBand(c) => (c..c + bands.len()).collect(),
                _ => {
                    return Err(bad(
                        name,
                        format!(
                            "tied to `{}`, which is not free or per band; tie only to a fitted \
                             parameter (or fix both)",
                            specs[of].name
                        ),
                    ))
                }
            };
            let ts = &specs[k];
            let (mut lo, mut hi) = (ts.min / f, ts.max / f);
            if f < 0.0 {
                std::mem::swap(&mut lo, &mut hi);
            }
            for c in cols {
                if !ts.contains(f * start[c]) {
                    return Err(bad(
                        name,
                        format!(
                            "tied value {} (= {f} × start {} of `{}`) lies outside its physical \
                             range {}",
                            f * start[c],
                            start[c],
                            specs[of].name,
                            ts.range_text()
                        ),
                    ));
                }
                lower[c] = lower[c].max(lo);
                upper[c] = upper[c].min(hi);
            }
            sources[k] = Source::Tied { of, factor: f };
        }
        let value: Vec<f64> = obs.iter().map(|o| o.value).collect();
        let inv_sigma: Vec<f64> = obs.iter().map(|o| 1.0 / o.sigma).collect();
        let n_out = model.outputs().len();
        for g in &mut groups {
            let mut by_at = g.obs.clone();
            by_at.sort_unstable_by_key(|&(_, at)| at);
            g.at = by_at.iter().map(|&(_, at)| at).collect();
            g.val = by_at.iter().map(|&(i, _)| value[i]).collect();
            g.inv_sigma = by_at.iter().map(|&(i, _)| inv_sigma[i]).collect();
            g.dense = g.at.len() == g.geoms.len() * n_out
                && g.at.iter().enumerate().all(|(k, &at)| k == at);
        }
        Ok(FitProblem {
            model,
            obs,
            pattern: std::sync::OnceLock::new(),
            value,
            inv_sigma,
            bands,
            groups,
            per_band_groups,
            roles,
            sources,
            names,
            start,
            lower,
            upper,
        })
    }

    /// Index of the model parameter `name` (for [`Tie`]s).
    pub fn param_index(model: &dyn Model, name: &str) -> Option<usize> {
        model.params().iter().position(|s| s.name == name)
    }

    /// Narrow the bounds of a free parameter (by name; per-band names as `k_l[550]`, or the
    /// bare name for all its bands).
    ///
    /// # Errors
    /// Unknown name, `lo ≥ hi`, bounds outside the physical range, or a start outside them.
    pub fn set_bounds(&mut self, name: &str, lo: f64, hi: f64) -> Result<(), ProblemError> {
        if lo.is_nan() || hi.is_nan() || lo >= hi {
            return Err(ProblemError::BadParameter {
                name: name.into(),
                reason: format!("lower {lo} must be < upper {hi}"),
            });
        }
        let idx: Vec<usize> = self
            .names
            .iter()
            .enumerate()
            .filter(|(_, n)| n.as_str() == name || n.split('[').next() == Some(name))
            .map(|(i, _)| i)
            .collect();
        if idx.is_empty() {
            return Err(ProblemError::BadParameter {
                name: name.into(),
                reason: format!("not a free parameter (free: {})", self.names.join(", ")),
            });
        }
        for &i in &idx {
            if lo < self.lower[i] || hi > self.upper[i] {
                return Err(ProblemError::BadParameter {
                    name: name.into(),
                    reason: format!(
                        "bounds [{lo}, {hi}] leave the allowed range [{}, {}] (physical range, \
                         narrowed by ties)",
                        self.lower[i], self.upper[i]
                    ),
                });
            }
            if self.start[i] < lo || self.start[i] > hi {
                return Err(ProblemError::BadParameter {
                    name: name.into(),
                    reason: format!("start {} lies outside [{lo}, {hi}]", self.start[i]),
                });
            }
        }
        for i in idx {
            self.lower[i] = lo;
            self.upper[i] = hi;
        }
        Ok(())
    }

    /// Replace the start vector.
    ///
    /// # Errors
    /// Wrong length, or a value outside its bounds.
    pub fn set_start(&mut self, x: &[f64]) -> Result<(), ProblemError> {
        if x.len() != self.start.len() {
            return Err(ProblemError::Shape(format!(
                "start has {} values, the problem has {} free parameters ({})",
                x.len(),
                self.start.len(),
                self.names.join(", ")
            )));
        }
        for (i, &v) in x.iter().enumerate() {
            if !(v >= self.lower[i] && v <= self.upper[i]) {
                return Err(ProblemError::BadParameter {
                    name: self.names[i].clone(),
                    reason: format!(
                        "start {v} lies outside [{}, {}]",
                        self.lower[i], self.upper[i]
                    ),
                });
            }
        }
        self.start.copy_from_slice(x);
        Ok(())
    }

    /// The model.
    pub fn model(&self) -> &Arc<dyn Model> {
        &self.model
    }
    /// The roles, one per model parameter.
    pub fn roles(&self) -> &[Role] {
        &self.roles
    }
    /// Free parameter names (per-band ones as `name[λ]`).
    pub fn names(&self) -> &[String] {
        &self.names
    }
    /// Start vector.
    pub fn start(&self) -> &[f64] {
        &self.start
    }
    /// Lower bounds.
    pub fn lower(&self) -> &[f64] {
        &self.lower
    }
    /// Upper bounds.
    pub fn upper(&self) -> &[f64] {
        &self.upper
    }
    /// Distinct bands (nm).
    pub fn bands(&self) -> &[f64] {
        &self.bands
    }
    /// Observations.
    pub fn observations(&self) -> &[Observation] {
        &self.obs
    }
    /// Number of free parameters.
    pub fn n_free(&self) -> usize {
        self.names.len()
    }
    /// Number of residuals.
    pub fn n_residuals(&self) -> usize {
        self.obs.len()
    }

    /// Model parameter vector for group `g` at free vector `x`.
    fn model_params(&self, x: &[f64], g: usize) -> Vec<f64> {
        let mut p = Vec::with_capacity(self.sources.len());
        self.model_params_into(x, g, &mut p);
        p
    }

    /// [`FitProblem::model_params`] into `p` (cleared first; its allocation reused).
    fn model_params_into(&self, x: &[f64], g: usize, p: &mut Vec<f64>) {
        p.clear();
        p.extend(self.sources.iter().map(|s| match *s {
            Source::Fixed(v) => v,
            Source::Free(i) => x[i],
            Source::PerBand(i) => x[i + g],
            Source::Tied { .. } => f64::NAN,
        }));
        for (k, s) in self.sources.iter().enumerate() {
            if let Source::Tied { of, factor } = *s {
                p[k] = factor * p[of];
            }
        }
    }

    fn check_len(&self, x: &[f64], out: usize, what: &str) -> Result<(), ModelError> {
        if x.len() != self.n_free() || out != self.obs.len() {
            return Err(ModelError::Shape(format!(
                "{what}: x has {} values (need {}), output buffer {} (need {})",
                x.len(),
                self.n_free(),
                out,
                self.obs.len()
            )));
        }
        Ok(())
    }

    /// Model predictions for every observation at free vector `x`.
    ///
    /// # Errors
    /// A model refusal (e.g. a wax law leaving [1, 4]); wrong buffer lengths.
    pub fn predict(&self, x: &[f64], pred: &mut [f64]) -> Result<(), ModelError> {
        self.eval_picked(x, pred, false)
    }

    /// Predictions (`residual` false) or weighted residuals (true) for every observation:
    /// one model evaluation per group, each value picked straight from the output block.
    fn eval_picked(&self, x: &[f64], pred: &mut [f64], residual: bool) -> Result<(), ModelError> {
        self.check_len(x, pred.len(), "predict")?;
        self.for_each_group_output(x, |g, out| {
            if residual {
                for &(i, at) in &g.obs {
                    pred[i] = (out[at] - self.value[i]) * self.inv_sigma[i];
                }
            } else {
                for &(i, at) in &g.obs {
                    pred[i] = out[at];
                }
            }
        })
    }

    /// One f64 model evaluation per group at free vector `x`, handing `f` the group and its
    /// output block (a per-thread buffer reused across calls: samplers evaluate once per
    /// proposal).
    fn for_each_group_output(
        &self,
        x: &[f64],
        mut f: impl FnMut(&Group, &[f64]),
    ) -> Result<(), ModelError> {
        let n_out = self.model.outputs().len();
        let mut p = Vec::with_capacity(self.sources.len());
        with_scratch(&MODEL_OUT, |out| {
            for (gi, g) in self.groups.iter().enumerate() {
                self.model_params_into(x, gi, &mut p);
                self.model.check_params(&p)?;
                // Every model writes its whole output block (a registry conformance test), so
                // the buffer is resized, not cleared, per proposal.
                out.resize(g.geoms.len() * n_out, 0.0);
                self.model.eval(&p, &g.geoms, out)?;
                f(g, out);
            }
            Ok(())
        })
    }

    /// Σ rᵢ², the weighted residuals' sum of squares, without storing the residuals: the
    /// samplers' Gaussian log-likelihood needs nothing else. Summed group by group in four
    /// running sums (so its last bits may differ from summing [`FitProblem::residuals`]).
    ///
    /// # Errors
    /// As [`FitProblem::predict`].
    pub fn sum_sq_residuals(&self, x: &[f64]) -> Result<f64, ModelError> {
        self.check_len(x, self.obs.len(), "sum_sq_residuals")?;
        let mut lanes = [0.0f64; 4];
        self.for_each_group_output(x, |g, out| {
            if g.dense {
                let (o4, v4, s4) = (
                    out.chunks_exact(4),
                    g.val.chunks_exact(4),
                    g.inv_sigma.chunks_exact(4),
                );
                let (ot, vt, st) = (o4.remainder(), v4.remainder(), s4.remainder());
                for ((o, v), s) in o4.zip(v4).zip(s4) {
                    for l in 0..4 {
                        let r = (o[l] - v[l]) * s[l];
                        lanes[l] += r * r;
                    }
                }
                for ((o, v), s) in ot.iter().zip(vt).zip(st) {
                    let r = (o - v) * s;
                    lanes[0] += r * r;
                }
            } else {
                let (a4, v4, s4) = (
                    g.at.chunks_exact(4),
                    g.val.chunks_exact(4),
                    g.inv_sigma.chunks_exact(4),
                );
                let (at, vt, st) = (a4.remainder(), v4.remainder(), s4.remainder());
                for ((a, v), s) in a4.zip(v4).zip(s4) {
                    for l in 0..4 {
                        let r = (out[a[l]] - v[l]) * s[l];
                        lanes[l] += r * r;
                    }
                }
                for ((&a, v), s) in at.iter().zip(vt).zip(st) {
                    let r = (out[a] - v) * s;
                    lanes[0] += r * r;
                }
            }
        })?;
        Ok((lanes[0] + lanes[1]) + (lanes[2] + lanes[3]))
    }

    /// Weighted residuals r_i = (model_i − y_i)/σ_i (as a product with 1/σ_i).
    ///
    /// # Errors
    /// As [`FitProblem::predict`].
    pub fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), ModelError> {
        self.eval_picked(x, r, true)
    }

    /// Residuals and their Jacobian (row-major, n_residuals × n_free), exact: one dual pass per
    /// free model parameter and group (a tied parameter moves with its target in that pass).
    ///
    /// # Errors
    /// As [`FitProblem::predict`].
    pub fn residuals_jacobian(
        &self,
        x: &[f64],
        r: &mut [f64],
        jac: &mut [f64],
    ) -> Result<(), ModelError> {
        self.residuals_jacobian_strided(x, r, jac, (self.n_free(), 1), "residuals_jacobian")
    }

    /// [`FitProblem::residuals_jacobian`] with the Jacobian column-major (`jac[col · m + i]`,
    /// m = number of residuals): the solver's layout, written directly.
    ///
    /// # Errors
    /// As [`FitProblem::residuals_jacobian`].
    pub fn residuals_jacobian_col_major(
        &self,
        x: &[f64],
        r: &mut [f64],
        jac: &mut [f64],
    ) -> Result<(), ModelError> {
        let m = self.obs.len();
        self.residuals_jacobian_strided(x, r, jac, (1, m), "residuals_jacobian_col_major")
    }

    /// The dense Jacobian with entry (row i, free column c) at `i·stride.0 + c·stride.1`.
    fn residuals_jacobian_strided(
        &self,
        x: &[f64],
        r: &mut [f64],
        jac: &mut [f64],
        (row_stride, col_stride): (usize, usize),
        what: &str,
    ) -> Result<(), ModelError> {
        self.check_len(x, r.len(), what)?;
        let need = self.obs.len() * self.n_free();
        if jac.len() != need {
            return Err(ModelError::Shape(format!(
                "{what}: Jacobian buffer {} (need {need})",
                jac.len()
            )));
        }
        jac.iter_mut().for_each(|v| *v = 0.0);
        self.residuals_jacobian_into(x, r, |i, col, v| {
            jac[i * row_stride + col * col_stride] += v
        })
    }

    /// The Jacobian's sparsity pattern over the free columns (compressed rows, ascending): a
    /// row depends on the free parameters and, for per-band parameters, on its own band's
    /// column only.
    pub fn jacobian_pattern(&self) -> &crate::solve::lm::JacobianPattern {
        self.pattern.get_or_init(|| self.build_jacobian_pattern())
    }

    fn build_jacobian_pattern(&self) -> crate::solve::lm::JacobianPattern {
        let cols = |gi: usize| -> Vec<usize> {
            let mut c: Vec<usize> = self
                .sources
                .iter()
                .filter_map(|s| match *s {
                    Source::Free(c) => Some(c),
                    Source::PerBand(c) => Some(c + gi),
                    _ => None,
                })
                .collect();
            c.sort_unstable();
            c.dedup();
            c
        };
        let per_group: Vec<Vec<usize>> = (0..self.groups.len()).map(cols).collect();
        let mut row_group = vec![0usize; self.obs.len()];
        for (gi, g) in self.groups.iter().enumerate() {
            for &(i, _) in &g.obs {
                row_group[i] = gi;
            }
        }
        let mut start = Vec::with_capacity(self.obs.len() + 1);
        let mut out = Vec::new();
        start.push(0);
        for &gi in &row_group {
            out.extend_from_slice(&per_group[gi]);
            start.push(out.len());
        }
        crate::solve::lm::JacobianPattern { start, cols: out }
    }

    /// Residuals and the Jacobian entries of [`FitProblem::jacobian_pattern`] (`vals` one
    /// value per entry), by the same passes as [`FitProblem::residuals_jacobian`].
    ///
    /// # Errors
    /// As [`FitProblem::predict`]; a `vals` length that does not match the pattern.
    pub fn residuals_jacobian_sparse(
        &self,
        x: &[f64],
        r: &mut [f64],
        vals: &mut [f64],
    ) -> Result<(), ModelError> {
        let pattern = self.jacobian_pattern();
        self.check_len(x, r.len(), "residuals_jacobian_sparse")?;
        if vals.len() != pattern.nnz() || pattern.start.len() != self.obs.len() + 1 {
            return Err(ModelError::Shape(format!(
                "residuals_jacobian_sparse: {} values for a pattern of {} entries over {} rows                  (need {} rows)",
                vals.len(),
                pattern.nnz(),
                pattern.start.len().saturating_sub(1),
                self.obs.len()
            )));
        }
        vals.iter_mut().for_each(|v| *v = 0.0);
        self.residuals_jacobian_into(x, r, |i, col, v| {
            let (lo, hi) = (pattern.start[i], pattern.start[i + 1]);
            if let Some(p) = pattern.cols[lo..hi].iter().position(|&c| c == col) {
                vals[lo + p] += v;
            }
        })
    }

    /// The passes of [`FitProblem::residuals_jacobian`]; each Jacobian contribution
    /// `(row, free column, value)` goes to `add`.
    fn residuals_jacobian_into(
        &self,
        x: &[f64],
        r: &mut [f64],
        mut add: impl FnMut(usize, usize, f64),
    ) -> Result<(), ModelError> {
        let n_out = self.model.outputs().len();
        // One task per (group, pass): the value pass (None) and one dual pass per free model
        // parameter (a tied parameter moves with its target). Tasks are independent and write
        // disjoint rows, so running them on threads gives bit-identical results.
        let params: Vec<Vec<f64>> = (0..self.groups.len())
            .map(|gi| self.model_params(x, gi))
            .collect();
        for p in &params {
            self.model.check_params(p)?;
        }
        let free_params: Vec<usize> = self
            .sources
            .iter()
            .enumerate()
            .filter(|(_, s)| matches!(s, Source::Free(_) | Source::PerBand(_)))
            .map(|(k, _)| k)
            .collect();
        // With a free parameter the residuals come from the real parts of its dual pass (the
        // same arithmetic as the value pass), so a value pass is only needed without one.
        // With three or more free model parameters they go four to a pass
        // ([`Model::eval_dual4`]: the value and every shared intermediate once per geometry
        // instead of once per column); with one or two, one `Dual` pass each, where a part
        // that a parameter does not reach runs in f64 (measured: the thesis mirror fit, σs and
        // c(λ) per band, is ~10 % slower with one four-lane pass; the 6-band cross-check fit,
        // four per band, 1.5–2× faster).
        let first_free = free_params.first().copied();
        let width = if free_params.len() >= 3 { 4 } else { 1 };
        let chunks: Vec<&[usize]> = free_params.chunks(width).collect();
        let tasks: Vec<(usize, Option<usize>)> = (0..self.groups.len())
            .flat_map(|gi| {
                let value = first_free.is_none().then_some((gi, None));
                value
                    .into_iter()
                    .chain((0..chunks.len()).map(move |c| (gi, Some(c))))
            })
            .collect();
        // Derivative seed of model parameter `t` for a pass moving parameter `k`: 1 for k
        // itself, the tie factor for a parameter tied to k.
        let seed = |t: usize, k: usize| -> f64 {
            if t == k {
                return 1.0;
            }
            match self.sources[t] {
                Source::Tied { of, factor } if of == k => factor,
                _ => 0.0,
            }
        };
        let column = |k: usize, gi: usize| match self.sources[k] {
            Source::PerBand(c) => c + gi,
            Source::Free(c) => c,
            _ => unreachable!("free_params holds free and per-band parameters only"),
        };
        // One pass into `b`: the values (no free parameter), one `Dual` direction, or up to
        // four `Dual4` directions.
        let eval = |&(gi, c): &(usize, Option<usize>), b: &mut PassBuffers| {
            let (g, p) = (&self.groups[gi], &params[gi]);
            let n = g.geoms.len() * n_out;
            match c.map(|c| chunks[c]) {
                None => {
                    b.out.resize(n, 0.0);
                    self.model.eval(p, &g.geoms, &mut b.out)
                }
                Some(&[k]) => {
                    b.pd.clear();
                    b.pd.extend(p.iter().enumerate().map(|(t, &v)| Dual::new(v, seed(t, k))));
                    b.od.resize(n, Dual::default());
                    self.model.eval_dual(&b.pd, &g.geoms, &mut b.od)
                }
                Some(ks) => {
                    b.pd4.clear();
                    b.pd4.extend(p.iter().enumerate().map(|(t, &v)| {
                        let mut eps = [0.0; 4];
                        for (e, &k) in eps.iter_mut().zip(ks) {
                            *e = seed(t, k);
                        }
                        Dual4::new(v, eps)
                    }));
                    b.od4.resize(n, Dual4::new(0.0, [0.0; 4]));
                    self.model.eval_dual4(&b.pd4, &g.geoms, &mut b.od4)
                }
            }
        };
        // A pass's residuals (the value pass, or the real parts of the first free parameter's
        // pass) and Jacobian entries, straight from its buffers.
        let mut write = |&(gi, c): &(usize, Option<usize>), b: &PassBuffers| {
            let g = &self.groups[gi];
            let weighted = |i: usize, model: f64| (model - self.value[i]) * self.inv_sigma[i];
            match c.map(|c| chunks[c]) {
                None => {
                    for &(i, at) in &g.obs {
                        r[i] = weighted(i, b.out[at]);
                    }
                }
                Some(&[k]) => {
                    if Some(k) == first_free {
                        for &(i, at) in &g.obs {
                            r[i] = weighted(i, b.od[at].re);
                        }
                    }
                    let col = column(k, gi);
                    for &(i, at) in &g.obs {
                        add(i, col, b.od[at].eps * self.inv_sigma[i]);
                    }
                }
                Some(ks) => {
                    if ks.first().copied() == first_free {
                        for &(i, at) in &g.obs {
                            r[i] = weighted(i, b.od4[at].re);
                        }
                    }
                    for (j, &k) in ks.iter().enumerate() {
                        let col = column(k, gi);
                        for &(i, at) in &g.obs {
                            add(i, col, b.od4[at].eps[j] * self.inv_sigma[i]);
                        }
                    }
                }
            }
        };
        // Thread hand-off costs ~0.1 ms here (measured on the 2-core machine: the 6-band
        // cross-check fit, 570 geometry passes per Jacobian, ran 15 % slower on two threads;
        // the thesis fit, 3 996, 15 % faster). Below that the passes run here, in order, into
        // one set of reused buffers; above, each on a thread into its own, written in order.
        let work: usize =
            self.groups.iter().map(|g| g.geoms.len()).sum::<usize>() * (1 + free_params.len());
        if work < 2048 || rayon::current_num_threads() <= 1 {
            let mut b = PassBuffers::default();
            for task in &tasks {
                eval(task, &mut b)?;
                write(task, &b);
            }
        } else {
            let results: Vec<Result<PassBuffers, ModelError>> = tasks
                .par_iter()
                .map(|task| {
                    let mut b = PassBuffers::default();
                    eval(task, &mut b).map(|()| b)
                })
                .collect();
            for (task, b) in tasks.iter().zip(results) {
                write(task, &b?);
            }
        }
        Ok(())
    }

    /// True when evaluation is batched per band (some parameter is per band).
    pub fn is_per_band(&self) -> bool {
        self.per_band_groups
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::registry::Registry;

    /// A model that hides its one-pass `eval_dual4`, so the trait's default (one `eval_dual`
    /// pass per direction) runs instead.
    struct OneDirection(Arc<dyn Model>);
    impl Model for OneDirection {
        fn id(&self) -> &'static str {
            self.0.id()
        }
        fn summary(&self) -> &'static str {
            self.0.summary()
        }
        fn params(&self) -> &'static [cuticle_models::ParamSpec] {
            self.0.params()
        }
        fn inputs(&self) -> &'static [cuticle_models::Input] {
            self.0.inputs()
        }
        fn outputs(&self) -> &'static [cuticle_models::OutputSpec] {
            self.0.outputs()
        }
        fn capabilities(&self) -> cuticle_models::model::Capabilities {
            self.0.capabilities()
        }
        fn check_params(&self, p: &[f64]) -> Result<(), ModelError> {
            self.0.check_params(p)
        }
        fn eval(&self, p: &[f64], g: &[Geometry], out: &mut [f64]) -> Result<(), ModelError> {
            self.0.eval(p, g, out)
        }
        fn eval_dual(
            &self,
            p: &[Dual],
            g: &[Geometry],
            out: &mut [Dual],
        ) -> Result<(), ModelError> {
            self.0.eval_dual(p, g, out)
        }
    }

    /// Four Jacobian columns per pass (`Dual4`, with a tied parameter seeded by its factor and a
    /// fifth free parameter in a one-direction pass) give the Jacobian of one pass per column
    /// to rounding, and the same residuals.
    #[test]
    fn four_direction_passes_match_one_direction_passes() {
        let reg = Registry::builtin().unwrap();
        let m = reg.get("leaf_mirror").unwrap();
        let k_s = m.outputs().iter().position(|o| o.name == "brf_s").unwrap();
        let k_p = m.outputs().iter().position(|o| o.name == "brf_p").unwrap();
        let mut obs = Vec::new();
        for wl in [470.0, 610.0] {
            for i in 0..12 {
                let g = Geometry::from_deg(4.0 + 5.5 * i as f64, 0.0, 0.0, wl);
                for k in [k_s, k_p] {
                    obs.push(Observation {
                        geom: g,
                        output: k,
                        value: 0.1,
                        sigma: 0.01,
                    });
                }
            }
        }
        let names: Vec<&str> = m.params().iter().map(|p| p.name).collect();
        let i_nw = names.iter().position(|n| *n == "n_w").unwrap();
        let roles: Vec<Role> = m
            .params()
            .iter()
            .map(|s| match s.name {
                "sigma_nm" => Role::Free(60.0),
                "lc_nm" => Role::Free(1500.0),
                "n_w" => Role::Free(1.5),
                "thickness_nm" => Role::Free(420.0),
                "k_l" => Role::PerBand(0.1),
                "n_sub" => Role::Tied(Tie::ScaleOf {
                    of: i_nw,
                    factor: 0.94,
                }),
                _ => Role::Fixed(s.default),
            })
            .collect();
        let four = FitProblem::new(m.clone(), obs.clone(), roles.clone()).unwrap();
        let one = FitProblem::new(Arc::new(OneDirection(m)), obs, roles).unwrap();
        let nf = four.n_free();
        assert_eq!(nf, 6);
        let x = [60.0, 1500.0, 1.5, 420.0, 0.1, 0.2];
        let n = four.n_residuals();
        let (mut r4, mut j4) = (vec![0.0; n], vec![0.0; n * nf]);
        let (mut r1, mut j1) = (vec![0.0; n], vec![0.0; n * nf]);
        four.residuals_jacobian(&x, &mut r4, &mut j4).unwrap();
        one.residuals_jacobian(&x, &mut r1, &mut j1).unwrap();
        for i in 0..n {
            assert!(
                (r4[i] - r1[i]).abs() <= 1e-13 * (1.0 + r1[i].abs()),
                "r[{i}]"
            );
            for c in 0..nf {
                let (a, b) = (j4[i * nf + c], j1[i * nf + c]);
                assert!(
                    (a - b).abs() <= 1e-11 * (1.0 + b.abs()),
                    "J[{i}][{c}]: {a} vs {b}"
                );
            }
        }
        // The tie moves n_sub with n_w: the n_w column is not the one without the tie.
        assert!((0..n).any(|i| j4[i * nf + 2] != 0.0));
    }

    #[test]
    fn problem_jacobian_matches_finite_differences_with_per_band() {
        let reg = Registry::builtin().unwrap();
        let m = reg.get("leaf_mirror").unwrap();
        let k_brf_s = m.outputs().iter().position(|o| o.name == "brf_s").unwrap();
        let k_brf_p = m.outputs().iter().position(|o| o.name == "brf_p").unwrap();
        let mut obs = Vec::new();
        for wl in [460.0, 550.0, 660.0] {
            for i in 0..10 {
                let g = Geometry::from_deg(3.6 + 7.0 * i as f64, 0.0, 0.0, wl);
                for k in [k_brf_s, k_brf_p] {
                    obs.push(Observation {
                        geom: g,
                        output: k,
                        value: 0.1,
                        sigma: 0.01,
                    });
                }
            }
        }
        let roles: Vec<Role> = m
            .params()
            .iter()
            .map(|s| match s.name {
                "sigma_nm" => Role::Free(60.0),
                "k_l" => Role::PerBand(0.1),
                "n_w" => Role::Free(1.5),
                n => Role::Fixed(if n == "thickness_nm" {
                    400.0
                } else {
                    s.default
                }),
            })
            .collect();
        let prob = FitProblem::new(m, obs, roles).unwrap();
        assert_eq!(prob.n_free(), 5);
        assert_eq!(prob.names()[..2], ["sigma_nm", "n_w"]);
        let x = [60.0, 1.5, 0.1, 0.2, 0.3];
        let n = prob.n_residuals();
        let (mut r, mut j) = (vec![0.0; n], vec![0.0; n * 5]);
        prob.residuals_jacobian(&x, &mut r, &mut j).unwrap();
        for c in 0..5 {
            let h = 1e-6 * x[c].abs().max(1e-3);
            let (mut xp, mut xm) = (x, x);
            xp[c] += h;
            xm[c] -= h;
            let (mut rp, mut rm) = (vec![0.0; n], vec![0.0; n]);
            prob.residuals(&xp, &mut rp).unwrap();
            prob.residuals(&xm, &mut rm).unwrap();
            for i in 0..n {
                let fd = (rp[i] - rm[i]) / (2.0 * h);
                assert!(
                    (j[i * 5 + c] - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                    "col {c} row {i}: {} vs {fd}",
                    j[i * 5 + c]
                );
            }
        }
        // The sparse form: per row the shared columns and its band's k_l, holding exactly the
        // dense entries; every entry outside it is zero in the dense Jacobian.
        let pat = prob.jacobian_pattern().clone();
        assert_eq!(pat.nnz(), 3 * n);
        let (mut rs, mut vals) = (vec![0.0; n], vec![0.0; pat.nnz()]);
        prob.residuals_jacobian_sparse(&x, &mut rs, &mut vals)
            .unwrap();
        assert_eq!(rs, r);
        for i in 0..n {
            let row = &pat.cols[pat.start[i]..pat.start[i + 1]];
            let band = i / 20;
            assert_eq!(row, [0, 1, 2 + band]);
            for c in 0..5 {
                match row.iter().position(|&k| k == c) {
                    Some(t) => assert_eq!(vals[pat.start[i] + t], j[i * 5 + c]),
                    None => assert_eq!(j[i * 5 + c], 0.0, "row {i} col {c}"),
                }
            }
        }
        assert!(prob
            .residuals_jacobian_sparse(&x, &mut rs, &mut vals[1..])
            .is_err());
    }

    /// The LM solver takes the residuals of a Jacobian pass at a trial point in place of a
    /// residual pass (`LeastSquaresProblem::speculative_jacobian`): they must agree, to
    /// rounding. Checked over every built-in model, all parameters free at their defaults (the
    /// last one per band), for the row-major, column-major and sparse passes; for most models
    /// (`leaf_mirror` among them) they agree bit for bit, so its fit is unchanged by it.
    #[test]
    fn fit_problem_jacobian_residuals_are_the_residuals() {
        use crate::solve::lm::LeastSquaresProblem;
        let reg = Registry::builtin().unwrap();
        let (mut checked, mut identical) = (Vec::new(), Vec::new());
        for m in reg.models() {
            let mut obs = Vec::new();
            for wl in [550.0, 800.0] {
                for (ti, tr, phi) in [(10.0, 10.0, 180.0), (40.0, 40.0, 180.0), (60.0, 20.0, 90.0)]
                {
                    for k in 0..m.outputs().len() {
                        obs.push(Observation {
                            geom: Geometry::from_deg(ti, tr, phi, wl),
                            output: k,
                            value: 0.1,
                            sigma: 0.01,
                        });
                    }
                }
            }
            let specs = m.params();
            let roles: Vec<Role> = specs
                .iter()
                .enumerate()
                .map(|(i, s)| {
                    if i == specs.len() - 1 && specs.len() > 1 {
                        Role::PerBand(s.default)
                    } else {
                        Role::Free(s.default)
                    }
                })
                .collect();
            let prob = FitProblem::new(m.clone(), obs, roles).unwrap();
            assert!(LeastSquaresProblem::speculative_jacobian(&prob));
            let x = prob.start().to_vec();
            let (n, nf) = (prob.n_residuals(), prob.n_free());
            let mut r = vec![0.0; n];
            LeastSquaresProblem::residuals(&prob, &x, &mut r).unwrap();
            let (mut rj, mut j) = (vec![0.0; n], vec![0.0; n * nf]);
            let mut vals = vec![0.0; prob.jacobian_pattern().nnz()];
            let mut same = true;
            for pass in ["row-major", "col-major", "sparse"] {
                rj.fill(f64::NAN);
                match pass {
                    "row-major" => prob.residuals_jacobian(&x, &mut rj, &mut j),
                    "col-major" => prob.residuals_jacobian_col_major(&x, &mut rj, &mut j),
                    _ => prob.residuals_jacobian_sparse(&x, &mut rj, &mut vals),
                }
                .unwrap();
                for (i, (a, b)) in rj.iter().zip(&r).enumerate() {
                    assert!(
                        (a - b).abs() <= 1e-13 * b.abs(),
                        "{} {pass}: residual {i}: {a} vs {b}",
                        m.id()
                    );
                    same &= a.to_bits() == b.to_bits();
                }
            }
            checked.push(m.id());
            if same {
                identical.push(m.id());
            }
        }
        assert!(checked.len() >= 15, "{checked:?}");
        assert!(identical.contains(&"leaf_mirror"), "{identical:?}");
    }
}
