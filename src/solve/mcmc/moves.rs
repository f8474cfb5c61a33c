//! Ensemble proposals: stretch, differential evolution, snooker and Student-t independence,
//! mixable with weights.
//!
//! All four are red–blue ("ensemble split") moves: the walkers are dealt into groups, and each
//! group is updated in turn with proposals built from the *complement* (all walkers outside the
//! group, at their current positions). Conditional on the complement, each walker's update is a
//! Metropolis–Hastings step that leaves the target invariant, so the whole sweep does too
//! (Goodman & Weare 2010, §3; Foreman-Mackey et al. 2013). A proposal `q` for walker `x` is
//! accepted with probability `min(1, exp(f + ln π(q) − ln π(x)))`, where `f` is the move's log
//! Jacobian factor below.
//!
//! | move | proposal | factor `f` | groups | complement needs |
//! | --- | --- | --- | --- | --- |
//! | stretch (Goodman & Weare 2010, eq. 7–10) | `q = c + z (x − c)`, `g(z) ∝ 1/√z` on `[1/a, a]` | `(d − 1) ln z` | 2 | 1 walker |
//! | differential evolution (ter Braak 2006; Nelson et al. 2014; emcee `DEMove`) | `q = x + γ (c₁ − c₂)`, `γ = γ₀ (1 + σ N(0,1))` | 0 | 2 | 2 walkers |
//! | snooker (ter Braak & Vrugt 2008, eq. 4 and Fig. 1) | `q = x + γ ((c₁ − c₂)·e) e`, `e = (x − z)/‖x − z‖`, `γ ~ U[γmin, γmax]` | `(d − 1) ln(‖q − z‖ / ‖x − z‖)` | 3 | 3 walkers |
//! | Student-t independence (as emcee's `KDEMove`, with a fitted t instead of a KDE) | `q ~ t_ν(μ_c, s² S_c)`, the complement's mean and sample covariance | `ln t(x) − ln t(q)` | 2 | d + 1 walkers |
//!
//! Defaults: stretch `a = 2`; DE `γ₀ = 2.38/√(2d)`, `σ = 10⁻⁵` (as emcee, where σ scales γ
//! rather than adding isotropic noise, which keeps the move affine invariant); snooker
//! `γ ~ U[1.2, 2.2]` (ter Braak & Vrugt 2008); Student-t `ν = 10`, `s = 1`. The t proposal
//! depends on the complement only, so conditional on it each update is an independence
//! Metropolis–Hastings step (the same argument as for the other moves); its heavy tails keep it
//! safe where the fit is poor, where it is simply rarely accepted. Stretch, DE and Student-t
//! split the ensemble in two, as emcee 3.1.6's `StretchMove` and `DEMove`; snooker in three
//! (emcee's `DESnookerMove`: four). Halves keep the parallel batches even: 32 walkers in three groups of 11, 11, 10 on two
//! threads took 17 % longer per step than in two groups of 16 (PROSPECT-D posterior). The
//! assignment of walkers to groups is reshuffled every step (emcee's `randomize_split`).
//!
//! The snooker factor has exponent `d − 1`: the move is a symmetric 1-D move along the line
//! through `z`, and in polar coordinates around `z` the density of points at radius `r` carries
//! `r^(d−1)`. emcee 3.1.6's `DESnookerMove` uses `(d − 1)/2` with a non-unit direction and
//! samples too narrow a distribution (variance 0.61 of the truth in 10-D); this module's tests
//! check the snooker move against the known target instead.

use super::error::{invalid, McmcError};
use super::rng::StreamRng;
use serde::{Deserialize, Serialize};

/// One ensemble move with its hyper-parameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Move {
    /// Goodman & Weare stretch move with scale `a > 1` (default 2).
    Stretch {
        /// Stretch scale: `z` ranges over `[1/a, a]`.
        a: f64,
    },
    /// Differential evolution: `q = x + γ (c₁ − c₂)`.
    DifferentialEvolution {
        /// Mean step scale γ₀; `None` means `2.38/√(2d)` (optimal for Gaussians).
        gamma0: Option<f64>,
        /// Relative spread of γ (`γ = γ₀ (1 + σ N(0,1))`), default 10⁻⁵.
        sigma: f64,
    },
    /// ter Braak & Vrugt snooker move with `γ ~ U[gamma_min, gamma_max]`.
    Snooker {
        /// Lower end of the γ range (default 1.2).
        gamma_min: f64,
        /// Upper end of the γ range (default 2.2).
        gamma_max: f64,
    },
    /// Independence proposal from a multivariate Student-t fitted to the complement: centre its
    /// mean, shape `scale²` times its sample covariance, `df` degrees of freedom. Near-Gaussian
    /// posteriors mix in a few steps (PROSPECT-D, one leaf: τ ≈ 7 against 20 for DE); the heavy
    /// tails keep it valid and safe where the fit is poor (it is then rarely accepted).
    StudentT {
        /// Degrees of freedom ν (default 10).
        df: u32,
        /// Factor on the fitted covariance's square root (default 1).
        scale: f64,
    },
    /// Test-only: snooker with emcee 3.1.6's halved Jacobian exponent, to show the tests catch it.
    #[cfg(test)]
    #[doc(hidden)]
    SnookerHalfJacobian,
}

impl Move {
    /// Stretch move with `a = 2`.
    pub fn stretch() -> Self {
        Move::Stretch { a: 2.0 }
    }
    /// Differential evolution with `γ₀ = 2.38/√(2d)` and `σ = 10⁻⁵`.
    pub fn differential_evolution() -> Self {
        Move::DifferentialEvolution {
            gamma0: None,
            sigma: 1e-5,
        }
    }
    /// Snooker move with `γ ~ U[1.2, 2.2]`.
    pub fn snooker() -> Self {
        Move::Snooker {
            gamma_min: 1.2,
            gamma_max: 2.2,
        }
    }

    /// Student-t independence move with `ν = 10`, scale 1.
    pub fn student_t() -> Self {
        Move::StudentT { df: 10, scale: 1.0 }
    }

    /// The move with default settings for `name`: `stretch`, `de` (also
    /// `differential_evolution`, `differential-evolution`), `snooker` or `t` (also `student-t`).
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] naming an unknown move and the known ones.
    pub fn from_name(name: &str) -> Result<Self, McmcError> {
        match name {
            "stretch" => Ok(Move::stretch()),
            "de" | "differential_evolution" | "differential-evolution" => {
                Ok(Move::differential_evolution())
            }
            "snooker" => Ok(Move::snooker()),
            "t" | "student-t" | "student_t" => Ok(Move::student_t()),
            other => Err(invalid(
                "moves",
                other,
                "known moves: stretch, de, snooker, t (e.g. t:0.6,de:0.3,snooker:0.1)",
            )),
        }
    }

    /// Short name used in messages and reports.
    pub fn name(&self) -> &'static str {
        match self {
            Move::Stretch { .. } => "stretch",
            Move::DifferentialEvolution { .. } => "differential-evolution",
            Move::Snooker { .. } => "snooker",
            Move::StudentT { .. } => "student-t",
            #[cfg(test)]
            Move::SnookerHalfJacobian => "snooker-half-jacobian",
        }
    }

    /// Number of groups the ensemble is split into when this move is used (emcee's `nsplits`;
    /// see the module docs for where the counts differ from emcee's).
    pub fn n_groups(&self) -> usize {
        match self {
            Move::Stretch { .. } | Move::DifferentialEvolution { .. } | Move::StudentT { .. } => 2,
            _ => 3,
        }
    }

    /// Walkers the proposal needs from the complement, in `dim` dimensions (the Student-t
    /// move needs `dim + 1` for a full-rank covariance).
    pub fn complement_needed(&self, dim: usize) -> usize {
        match self {
            Move::Stretch { .. } => 1,
            Move::DifferentialEvolution { .. } => 2,
            Move::StudentT { .. } => dim + 1,
            _ => 3,
        }
    }

    /// Check the hyper-parameters.
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] naming the parameter and its allowed range.
    pub fn validate(&self) -> Result<(), McmcError> {
        match *self {
            Move::Stretch { a } => {
                if !(a.is_finite() && a > 1.0) {
                    return Err(invalid(
                        "stretch.a",
                        a,
                        "must be a finite number > 1 (default 2)",
                    ));
                }
            }
            Move::DifferentialEvolution { gamma0, sigma } => {
                if let Some(g) = gamma0 {
                    if !(g.is_finite() && g > 0.0) {
                        return Err(invalid(
                            "differential_evolution.gamma0",
                            g,
                            "must be a finite number > 0 (default 2.38/√(2·dim))",
                        ));
                    }
                }
                if !(sigma.is_finite() && sigma >= 0.0) {
                    return Err(invalid(
                        "differential_evolution.sigma",
                        sigma,
                        "must be a finite number ≥ 0 (default 1e-5)",
                    ));
                }
            }
            Move::Snooker {
                gamma_min,
                gamma_max,
            } => {
                if !(gamma_min.is_finite() && gamma_max.is_finite() && gamma_min > 0.0) {
                    return Err(invalid(
                        "snooker.gamma_min",
                        gamma_min,
                        "gamma_min and gamma_max must be finite and > 0 (default 1.2 and 2.2)",
                    ));
                }
                if gamma_max < gamma_min {
                    return Err(invalid(
                        "snooker.gamma_max",
                        gamma_max,
                        format!("must be ≥ gamma_min = {gamma_min}"),
                    ));
                }
            }
            Move::StudentT { df, scale } => {
                if !(1..=1000).contains(&df) {
                    return Err(invalid(
                        "student_t.df",
                        df,
                        "must be an integer in 1..=1000 (default 10)",
                    ));
                }
                if !(scale.is_finite() && scale > 0.0) {
                    return Err(invalid(
                        "student_t.scale",
                        scale,
                        "must be a finite number > 0 (default 1)",
                    ));
                }
            }
            #[cfg(test)]
            Move::SnookerHalfJacobian => {}
        }
        Ok(())
    }

    /// Per-group set-up before the group's proposals: the Student-t move fits its mean and
    /// Cholesky factor to the complement (O(n_c d² + d³), once per group, not per walker);
    /// the other moves need nothing.
    pub(crate) fn prepare(
        &self,
        positions: &[f64],
        complement: &[usize],
        d: usize,
        fit: &mut Fitted,
    ) {
        let Move::StudentT { scale, .. } = *self else {
            return;
        };
        fit.fit(positions, complement, d, scale);
    }

    /// Write a proposal for walker position `x` into `out` and return the log factor `f`.
    ///
    /// `positions` is the whole ensemble (row-major, `dim` per walker) and `complement` the
    /// indices of walkers the move may use. A factor of −∞ marks a degenerate proposal that
    /// must be rejected (probability zero for continuous targets). `fit` is the group's
    /// [`Move::prepare`] result.
    #[inline]
    pub(crate) fn propose(
        &self,
        x: &[f64],
        positions: &[f64],
        complement: &[usize],
        fit: &Fitted,
        rng: &mut StreamRng,
        out: &mut [f64],
    ) -> f64 {
        let d = x.len();
        let row = |j: usize| &positions[j * d..(j + 1) * d];
        let nc = complement.len();
        match *self {
            Move::Stretch { a } => {
                let c = row(complement[rng.below(nc)]);
                let u = rng.uniform();
                let s = (a - 1.0) * u + 1.0;
                let z = s * s / a;
                for k in 0..d {
                    out[k] = c[k] + z * (x[k] - c[k]);
                }
                (d as f64 - 1.0) * z.ln()
            }
            Move::DifferentialEvolution { gamma0, sigma } => {
                let i1 = rng.below(nc);
                let mut i2 = rng.below(nc - 1);
                if i2 >= i1 {
                    i2 += 1;
                }
                let (c1, c2) = (row(complement[i1]), row(complement[i2]));
                let g0 = gamma0.unwrap_or_else(|| 2.38 / (2.0 * d as f64).sqrt());
                let gamma = g0 * (1.0 + sigma * rng.normal());
                for k in 0..d {
                    out[k] = x[k] + gamma * (c2[k] - c1[k]);
                }
                0.0
            }
            Move::Snooker {
                gamma_min,
                gamma_max,
            } => {
                let gamma = gamma_min + (gamma_max - gamma_min) * rng.uniform();
                snooker(x, positions, complement, rng, out, gamma, d as f64 - 1.0)
            }
            Move::StudentT { df, .. } => fit.propose_t(x, df, rng, out),
            #[cfg(test)]
            Move::SnookerHalfJacobian => {
                let gamma = 1.2 + rng.uniform();
                snooker(
                    x,
                    positions,
                    complement,
                    rng,
                    out,
                    gamma,
                    0.5 * (d as f64 - 1.0),
                )
            }
        }
    }
}

/// The Student-t move's fit to one complement: mean `μ` and lower Cholesky factor `L` of
/// `scale²·S` (`S` the unbiased sample covariance), row-major. Buffers are reused across
/// groups and steps.
#[derive(Clone, Debug, Default)]
pub(crate) struct Fitted {
    mean: Vec<f64>,
    chol: Vec<f64>,
    /// Scratch: one walker's deviation from the mean.
    dev: Vec<f64>,
    /// False when the covariance is not positive definite (too few or degenerate walkers):
    /// every proposal of the group is then rejected, which leaves the target invariant.
    ok: bool,
}

impl Fitted {
    fn fit(&mut self, positions: &[f64], complement: &[usize], d: usize, scale: f64) {
        let n = complement.len();
        self.mean.clear();
        self.mean.resize(d, 0.0);
        self.chol.clear();
        self.chol.resize(d * d, 0.0);
        self.ok = false;
        if n <= d {
            return;
        }
        let row = |j: usize| &positions[j * d..(j + 1) * d];
        for &j in complement {
            for (m, v) in self.mean.iter_mut().zip(row(j)) {
                *m += v;
            }
        }
        for m in &mut self.mean {
            *m /= n as f64;
        }
        // Lower triangle of scale²·S.
        let f = scale * scale / (n - 1) as f64;
        let c = &mut self.chol;
        self.dev.clear();
        self.dev.resize(d, 0.0);
        let dev = &mut self.dev;
        for &j in complement {
            for ((e, x), m) in dev.iter_mut().zip(row(j)).zip(&self.mean) {
                *e = x - m;
            }
            for (a, crow) in c.chunks_exact_mut(d).enumerate() {
                let da = dev[a];
                for (cb, db) in crow[..=a].iter_mut().zip(dev.iter()) {
                    *cb += da * db;
                }
            }
        }
        for (a, crow) in c.chunks_exact_mut(d).enumerate() {
            for cb in &mut crow[..=a] {
                *cb *= f;
            }
        }
        // In-place Cholesky (lower), rejecting a non-positive pivot.
        for a in 0..d {
            for b in 0..=a {
                let mut sum = c[a * d + b];
                for k in 0..b {
                    sum -= c[a * d + k] * c[b * d + k];
                }
                if a == b {
                    if !(sum > 0.0 && sum.is_finite()) {
                        return;
                    }
                    c[a * d + a] = sum.sqrt();
                } else {
                    c[a * d + b] = sum / c[b * d + b];
                }
            }
        }
        self.ok = true;
    }

    /// `q = μ + L z / √(w/ν)`, `z ~ N(0, I)`, `w ~ χ²_ν`; returns `ln t(x) − ln t(q)` with
    /// `ln t(y) = −(ν + d)/2 · ln(1 + ‖L⁻¹(y − μ)‖²/ν)` (constants cancel).
    #[inline]
    fn propose_t(&self, x: &[f64], df: u32, rng: &mut StreamRng, out: &mut [f64]) -> f64 {
        let d = x.len();
        if !self.ok {
            out.copy_from_slice(x);
            return f64::NEG_INFINITY;
        }
        let nu = f64::from(df);
        let w = chi_squared(nu, rng);
        if w.is_nan() || w <= 0.0 {
            out.copy_from_slice(x);
            return f64::NEG_INFINITY;
        }
        let s = (nu / w).sqrt();
        // z into out first, then out = μ + s L z (from the last row up, so z is read before
        // it is overwritten).
        let mut zz = 0.0;
        for o in out.iter_mut() {
            let z = rng.normal();
            *o = z;
            zz += z * z;
        }
        for a in (0..d).rev() {
            let l = &self.chol[a * d..a * d + a + 1];
            let lz: f64 = l.iter().zip(&out[..=a]).map(|(l, z)| l * z).sum();
            out[a] = self.mean[a] + s * lz;
        }
        let dq = zz * s * s;
        // ‖L⁻¹(x − μ)‖² by forward substitution.
        let mut dx = 0.0;
        let mut y = [0.0f64; 64];
        let mut heap;
        let y: &mut [f64] = if d <= 64 {
            &mut y[..d]
        } else {
            heap = vec![0.0; d];
            &mut heap
        };
        for a in 0..d {
            let l = &self.chol[a * d..a * d + a];
            let sum: f64 = l.iter().zip(&y[..a]).map(|(l, v)| l * v).sum();
            let v = (x[a] - self.mean[a] - sum) / self.chol[a * d + a];
            y[a] = v;
            dx += v * v;
        }
        let k = -0.5 * (nu + d as f64);
        k * ((dx / nu).ln_1p() - (dq / nu).ln_1p())
    }
}

/// A χ²_ν deviate: 2·Gamma(ν/2) by Marsaglia & Tsang (2000) — one normal and one uniform per
/// try, ~1.02 tries at ν = 10 — with the `U^{1/a}` boost for shape a < 1 (ν = 1).
#[inline]
fn chi_squared(nu: f64, rng: &mut StreamRng) -> f64 {
    let a = 0.5 * nu;
    let (shape, boost) = if a < 1.0 {
        (a + 1.0, rng.uniform().powf(1.0 / a))
    } else {
        (a, 1.0)
    };
    let d = shape - 1.0 / 3.0;
    let c = 1.0 / (9.0 * d).sqrt();
    loop {
        let x = rng.normal();
        let v = 1.0 + c * x;
        if v <= 0.0 {
            continue;
        }
        let v = v * v * v;
        let u = rng.uniform();
        let x2 = x * x;
        if u < 1.0 - 0.0331 * x2 * x2 || u.ln() < 0.5 * x2 + d * (1.0 - v + v.ln()) {
            return 2.0 * d * v * boost;
        }
    }
}

/// Snooker proposal with a given γ and Jacobian exponent.
#[inline]
fn snooker(
    x: &[f64],
    positions: &[f64],
    complement: &[usize],
    rng: &mut StreamRng,
    out: &mut [f64],
    gamma: f64,
    exponent: f64,
) -> f64 {
    let d = x.len();
    let nc = complement.len();
    // Three distinct complement walkers: z (the snooker "cue ball" centre), z1, z2.
    let i0 = rng.below(nc);
    let mut i1 = rng.below(nc - 1);
    if i1 >= i0 {
        i1 += 1;
    }
    let mut i2 = rng.below(nc - 2);
    let (lo, hi) = if i0 < i1 { (i0, i1) } else { (i1, i0) };
    if i2 >= lo {
        i2 += 1;
    }
    if i2 >= hi {
        i2 += 1;
    }
    let row = |j: usize| &positions[j * d..(j + 1) * d];
    let (z, z1, z2) = (
        row(complement[i0]),
        row(complement[i1]),
        row(complement[i2]),
    );
    let mut norm2 = 0.0;
    for k in 0..d {
        let e = x[k] - z[k];
        norm2 += e * e;
    }
    let norm = norm2.sqrt();
    if !(norm > 0.0 && norm.is_finite()) {
        out.copy_from_slice(x);
        return f64::NEG_INFINITY;
    }
    // Projection of (z1 − z2) on the unit direction e = (x − z)/‖x − z‖.
    let mut proj = 0.0;
    for k in 0..d {
        proj += (z1[k] - z2[k]) * (x[k] - z[k]);
    }
    proj /= norm;
    let step = gamma * proj / norm;
    let mut new2 = 0.0;
    for k in 0..d {
        let e = x[k] - z[k];
        out[k] = x[k] + step * e;
        let r = out[k] - z[k];
        new2 += r * r;
    }
    if new2.is_nan() || new2 <= 0.0 {
        return f64::NEG_INFINITY;
    }
    exponent * 0.5 * (new2.ln() - norm2.ln())
}

/// A weighted list of moves; one move is drawn per step with probability ∝ its weight.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MoveSet {
    entries: Vec<(Move, f64)>,
    /// Cumulative normalised weights, for drawing.
    cumulative: Vec<f64>,
}

impl MoveSet {
    /// A weighted mixture, e.g. `[(Move::differential_evolution(), 0.8), (Move::snooker(), 0.2)]`.
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] when the list is empty, a weight is not finite and > 0, or
    /// a move's hyper-parameters are invalid.
    pub fn new(entries: Vec<(Move, f64)>) -> Result<Self, McmcError> {
        if entries.is_empty() {
            return Err(invalid("moves", "[]", "give at least one move"));
        }
        let mut total = 0.0;
        for (m, w) in &entries {
            m.validate()?;
            if !(w.is_finite() && *w > 0.0) {
                return Err(invalid(
                    "moves.weight",
                    w,
                    format!("the weight of the {} move must be finite and > 0", m.name()),
                ));
            }
            total += w;
        }
        let mut acc = 0.0;
        let cumulative = entries
            .iter()
            .map(|(_, w)| {
                acc += w / total;
                acc
            })
            .collect();
        Ok(Self {
            entries,
            cumulative,
        })
    }

    /// A single move.
    ///
    /// # Errors
    /// As [`MoveSet::new`].
    pub fn single(m: Move) -> Result<Self, McmcError> {
        Self::new(vec![(m, 1.0)])
    }

    /// Parse `NAME[:WEIGHT],…` (names as [`Move::from_name`]), e.g. `de:0.8,snooker:0.2`; a
    /// missing weight is 1.
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] naming the bad part, or as [`MoveSet::new`].
    pub fn parse(spec: &str) -> Result<Self, McmcError> {
        let mut entries = Vec::new();
        for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let (name, w) = match part.split_once(':') {
                Some((n, w)) => {
                    let w: f64 = w.trim().parse().map_err(|_| {
                        invalid("moves", part, "the weight after `:` must be a number")
                    })?;
                    (n.trim(), w)
                }
                None => (part, 1.0),
            };
            entries.push((Move::from_name(name)?, w));
        }
        Self::new(entries)
    }

    /// `cuticle sample`'s default for a `dim`-parameter posterior: [`MoveSet::t_de_snooker`] up
    /// to [`MoveSet::T_MAX_DIM`] parameters, [`MoveSet::de_snooker`] above. The Student-t
    /// proposal is fitted to half the ensemble (2·dim walkers with the default count), whose
    /// covariance estimate gets noisier with the dimension: measured τ (steps), t-mix against
    /// DE + snooker: 8.8 vs 23 at 6-D (PROSPECT-D), 21 vs 34 at 10-D (t alone, Gaussian), 269 vs
    /// 137 at 37-D (`leaf_mirror` with 36 per-band c(λ); t acceptance 0.06).
    pub fn for_dim(dim: usize) -> Self {
        if dim <= Self::T_MAX_DIM {
            Self::t_de_snooker()
        } else {
            Self::de_snooker()
        }
    }

    /// Largest dimension for which [`MoveSet::for_dim`] picks the Student-t mix.
    pub const T_MAX_DIM: usize = 10;

    /// Student-t 0.7 + differential evolution 0.2 + snooker 0.1: the default of `cuticle
    /// sample` up to [`MoveSet::T_MAX_DIM`] parameters. The Student-t independence move does
    /// most of the mixing on the near-Gaussian posteriors of leaf models (PROSPECT-D, one leaf, 32 walkers: τ 8.7 steps against 24 for
    /// [`MoveSet::de_snooker`] and 71 for stretch); DE and snooker keep the chain moving where
    /// the posterior is curved, bounded or multimodal and the fitted t is a poor proposal.
    /// Needs `dim + 1` walkers in each half of the ensemble (`cuticle sample`'s default
    /// max(32, 4·dim) has 2·dim).
    pub fn t_de_snooker() -> Self {
        Self::new(vec![
            (Move::student_t(), 0.7),
            (Move::differential_evolution(), 0.2),
            (Move::snooker(), 0.1),
        ])
        .expect("valid constant weights")
    }

    /// Differential evolution 0.8 + snooker 0.2 (the default of `cuticle sample` before the
    /// Student-t move). On the smooth, correlated posteriors of leaf models it mixes ~3×
    /// faster per step than the stretch move (PROSPECT-D, one leaf: τ 19 vs 60), and the
    /// snooker part helps between modes.
    pub fn de_snooker() -> Self {
        Self::new(vec![
            (Move::differential_evolution(), 0.8),
            (Move::snooker(), 0.2),
        ])
        .expect("valid constant weights")
    }

    /// The moves and their (unnormalised) weights.
    pub fn entries(&self) -> &[(Move, f64)] {
        &self.entries
    }

    /// Draw a move index.
    #[inline]
    pub(crate) fn draw(&self, rng: &mut StreamRng) -> usize {
        if self.entries.len() == 1 {
            return 0;
        }
        let u = rng.uniform();
        self.cumulative
            .iter()
            .position(|&c| u < c)
            .unwrap_or(self.entries.len() - 1)
    }

    /// Check that every move can run with `n_walkers` walkers in `dim` dimensions.
    pub(crate) fn check_walkers(&self, n_walkers: usize, dim: usize) -> Result<(), McmcError> {
        for (m, _) in &self.entries {
            let k = m.n_groups();
            // The largest group has ceil(n/k) walkers; its complement is the smallest.
            let available = n_walkers - n_walkers.div_ceil(k);
            if available < m.complement_needed(dim) || n_walkers < k {
                return Err(McmcError::ComplementTooSmall {
                    move_name: m.name(),
                    needed: m.complement_needed(dim),
                    n_walkers,
                    n_groups: k,
                    available,
                });
            }
        }
        Ok(())
    }
}

impl Default for MoveSet {
    /// The stretch move alone (emcee's default).
    fn default() -> Self {
        Self {
            entries: vec![(Move::stretch(), 1.0)],
            cumulative: vec![1.0],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn move_validate_rejects_bad_hyperparameters() {
        assert!(Move::Stretch { a: 1.0 }.validate().is_err());
        assert!(Move::Stretch { a: f64::NAN }.validate().is_err());
        assert!(Move::DifferentialEvolution {
            gamma0: Some(-1.0),
            sigma: 0.0
        }
        .validate()
        .is_err());
        assert!(Move::DifferentialEvolution {
            gamma0: None,
            sigma: -1.0
        }
        .validate()
        .is_err());
        assert!(Move::Snooker {
            gamma_min: 2.0,
            gamma_max: 1.0
        }
        .validate()
        .is_err());
        assert!(Move::stretch().validate().is_ok());
        assert!(MoveSet::new(vec![]).is_err());
        assert!(MoveSet::new(vec![(Move::stretch(), 0.0)]).is_err());
        let e = MoveSet::new(vec![(Move::stretch(), f64::INFINITY)]).unwrap_err();
        assert!(e.to_string().contains("stretch"), "{e}");
    }

    #[test]
    fn moveset_draw_follows_weights() {
        let set = MoveSet::new(vec![(Move::stretch(), 3.0), (Move::snooker(), 1.0)]).unwrap();
        let mut r = StreamRng::new(&[3]);
        let n = 40_000;
        let k = (0..n).filter(|_| set.draw(&mut r) == 0).count();
        assert!((k as f64 / n as f64 - 0.75).abs() < 0.01);
    }

    #[test]
    fn snooker_picks_distinct_walkers_and_stays_on_line() {
        // Walkers on distinct points; the proposal must lie on the line through x and z.
        let d = 3;
        let pos: Vec<f64> = (0..5 * d)
            .map(|i| ((i * 7919) % 13) as f64 + 0.1 * i as f64)
            .collect();
        let comp = [1usize, 2, 3, 4];
        let x = &pos[0..d];
        for s in 0..200u64 {
            let mut r = StreamRng::new(&[s]);
            let mut out = vec![0.0; d];
            let f = Move::snooker().propose(x, &pos, &comp, &Fitted::default(), &mut r, &mut out);
            assert!(f.is_finite());
            // out − x must be parallel to x − z for one of the complement walkers.
            let on_some_line = comp.iter().any(|&j| {
                let z = &pos[j * d..(j + 1) * d];
                let e: Vec<f64> = (0..d).map(|k| x[k] - z[k]).collect();
                let v: Vec<f64> = (0..d).map(|k| out[k] - x[k]).collect();
                let cross = (e[1] * v[2] - e[2] * v[1]).powi(2)
                    + (e[2] * v[0] - e[0] * v[2]).powi(2)
                    + (e[0] * v[1] - e[1] * v[0]).powi(2);
                cross < 1e-18 * (1.0 + v.iter().map(|a| a * a).sum::<f64>())
            });
            assert!(on_some_line);
        }
    }

    /// The Student-t fit and proposal against a direct computation: mean and covariance of
    /// the complement, and the factor ln t(x) − ln t(q) from `(x − μ)ᵀ Σ⁻¹ (x − μ)`.
    #[test]
    fn student_t_fit_and_factor_match_direct_formulas() {
        let d = 3;
        let pos: Vec<f64> = (0..9 * d)
            .map(|i| (((i * 7919) % 23) as f64) * 0.3 + 0.05 * (i as f64).sin())
            .collect();
        let comp: Vec<usize> = (1..9).collect();
        let scale = 1.3;
        let mv = Move::StudentT { df: 7, scale };
        let mut fit = Fitted::default();
        mv.prepare(&pos, &comp, d, &mut fit);
        assert!(fit.ok);
        let n = comp.len() as f64;
        let mean: Vec<f64> = (0..d)
            .map(|k| comp.iter().map(|&j| pos[j * d + k]).sum::<f64>() / n)
            .collect();
        let cov = nalgebra::DMatrix::from_fn(d, d, |a, b| {
            scale
                * scale
                * comp
                    .iter()
                    .map(|&j| (pos[j * d + a] - mean[a]) * (pos[j * d + b] - mean[b]))
                    .sum::<f64>()
                / (n - 1.0)
        });
        let l =
            nalgebra::DMatrix::from_fn(d, d, |a, b| if b <= a { fit.chol[a * d + b] } else { 0.0 });
        assert!((&l * l.transpose() - &cov).amax() < 1e-12 * cov.amax());
        for (a, b) in fit.mean.iter().zip(&mean) {
            assert!((a - b).abs() < 1e-12);
        }
        let inv = cov.clone().try_inverse().expect("full rank");
        let maha = |y: &[f64]| {
            let v = nalgebra::DVector::from_fn(d, |k, _| y[k] - mean[k]);
            (v.transpose() * &inv * &v)[(0, 0)]
        };
        let x = &pos[0..d];
        for s in 0..50u64 {
            let mut r = StreamRng::new(&[s]);
            let mut q = vec![0.0; d];
            let f = mv.propose(x, &pos, &comp, &fit, &mut r, &mut q);
            let lt = |m2: f64| -0.5 * (7.0 + d as f64) * (1.0 + m2 / 7.0).ln();
            let want = lt(maha(x)) - lt(maha(&q));
            assert!(
                (f - want).abs() < 1e-9 * (1.0 + want.abs()),
                "{f} vs {want}"
            );
        }
        // Too few complement walkers for a full-rank covariance: every proposal is rejected.
        let mut small = Fitted::default();
        mv.prepare(&pos, &comp[..d], d, &mut small);
        assert!(!small.ok);
        let mut q = vec![0.0; d];
        let f = mv.propose(
            x,
            &pos,
            &comp[..d],
            &small,
            &mut StreamRng::new(&[1]),
            &mut q,
        );
        assert_eq!(f, f64::NEG_INFINITY);
        assert_eq!(q, x);
        // And the walker check names the need.
        let set = MoveSet::single(Move::student_t()).unwrap();
        let e = set.check_walkers(12, 6).unwrap_err().to_string();
        assert!(
            e.contains("needs at least 7") && e.contains("use at least 14 walkers"),
            "{e}"
        );
        let e = MoveSet::single(Move::snooker())
            .unwrap()
            .check_walkers(4, 2)
            .unwrap_err();
        assert!(e.to_string().contains("use at least 5 walkers"), "{e}");
        assert!(set.check_walkers(14, 6).is_ok());
        assert!(Move::StudentT { df: 0, scale: 1.0 }.validate().is_err());
        assert!(Move::StudentT { df: 5, scale: 0.0 }.validate().is_err());
        assert_eq!(Move::from_name("t").unwrap(), Move::student_t());
    }

    /// χ²_ν deviates: mean ν and variance 2ν (ν = 1, 3, 10), within 5 standard errors.
    #[test]
    fn chi_squared_deviates_have_the_right_moments() {
        for nu in [1.0, 3.0, 10.0] {
            let mut r = StreamRng::new(&[nu as u64]);
            let n = 200_000;
            let xs: Vec<f64> = (0..n).map(|_| chi_squared(nu, &mut r)).collect();
            let m = xs.iter().sum::<f64>() / n as f64;
            let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1) as f64;
            let se_m = (2.0 * nu / n as f64).sqrt();
            // Var(s²) ≈ (μ₄ − σ⁴)/n, with μ₄ = (3 + 12/ν)σ⁴ and σ² = 2ν: (8ν² + 48ν)/n.
            let se_v = ((8.0 * nu * nu + 48.0 * nu) / n as f64).sqrt();
            assert!((m - nu).abs() < 5.0 * se_m, "ν = {nu}: mean {m}");
            assert!((v - 2.0 * nu).abs() < 5.0 * se_v, "ν = {nu}: variance {v}");
            assert!(xs.iter().all(|&x| x > 0.0));
        }
    }

    /// `cuticle sample`'s default: the Student-t mix up to 10 parameters, DE + snooker above.
    #[test]
    fn default_moves_follow_the_dimension() {
        let has_t = |m: &MoveSet| m.entries().iter().any(|(mv, _)| mv.name() == "student-t");
        assert!(has_t(&MoveSet::for_dim(6)) && has_t(&MoveSet::for_dim(MoveSet::T_MAX_DIM)));
        assert!(!has_t(&MoveSet::for_dim(MoveSet::T_MAX_DIM + 1)) && !has_t(&MoveSet::for_dim(37)));
        assert_eq!(MoveSet::for_dim(37), MoveSet::de_snooker());
    }

    #[test]
    fn moveset_check_walkers_reports_complement() {
        let set = MoveSet::single(Move::snooker()).unwrap();
        let e = set.check_walkers(4, 2).unwrap_err();
        assert!(
            matches!(e, McmcError::ComplementTooSmall { available: 2, .. }),
            "{e}"
        );
        assert!(set.check_walkers(5, 2).is_ok());
    }

    #[test]
    fn moves_parse_names_weights_and_errors() {
        let m = MoveSet::parse("de:0.8, snooker:0.2").expect("valid");
        assert_eq!(m.entries().len(), 2);
        assert_eq!(m.entries()[0].0.name(), "differential-evolution");
        assert_eq!(m.entries()[1].1, 0.2);
        assert_eq!(
            MoveSet::parse("stretch").expect("valid").entries()[0].1,
            1.0
        );
        let e = MoveSet::parse("walk:1").expect_err("unknown");
        assert!(e.to_string().contains("walk"), "{e}");
        let e = MoveSet::parse("de:x").expect_err("bad weight");
        assert!(e.to_string().contains("de:x"), "{e}");
        assert!(MoveSet::parse("").is_err());
        assert!(MoveSet::parse("de:-1").is_err());
    }
}
