//! What a least-squares solve returns: the optimum, how it ended, and its uncertainty.
//!
//! Uncertainty follows the usual linearisation at the optimum: covariance
//! `C = σ̂² (JᵀJ)⁻¹` with `σ̂² = χ²/dof`, `χ² = ‖r‖²`, `dof = m − n_varied`. It is computed
//! from the SVD of the column-scaled Jacobian `J D⁻¹ = U S Vᵀ` (`D = diag(‖J_j‖)`), so
//! `C = σ̂² D⁻¹ V S⁻² Vᵀ D⁻¹`, with the pseudo-inverse (singular values below
//! `rank_rtol · s_max` dropped) when the Jacobian is rank deficient. Parameters at a bound or
//! fixed are left out of the covariance (their rows and columns are zero) and get no standard
//! error; the report says why for every missing one.

use nalgebra::DMatrix;
use serde::Serialize;

/// Which convergence test stopped the solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum ConvergenceCriterion {
    /// Gradient test (`gtol`): the residual vector is orthogonal to every free Jacobian column.
    Gradient,
    /// Relative cost reduction below `ftol`.
    Cost,
    /// Relative step below `xtol`.
    Step,
    /// Both the cost and the step tests.
    CostAndStep,
    /// All residuals are exactly zero.
    ExactFit,
    /// Every parameter is fixed (`lower == upper`): nothing to fit.
    NoFreeParameters,
}

/// How a solve ended. Only [`Termination::Converged`] counts as success; the others still
/// come with the best point found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub enum Termination {
    /// A convergence test was met.
    Converged {
        /// Which test.
        criterion: ConvergenceCriterion,
    },
    /// The residual-evaluation cap was reached first.
    MaxEvaluations,
    /// The trust region shrank to machine precision without any cost decrease (with `xtol`
    /// set below machine epsilon; otherwise that ends as `Converged { Step }`).
    NoImprovement,
    /// Residuals or Jacobian could not be evaluated at the start, or no evaluable step could
    /// be found around the current point. Carries the last evaluation error.
    EvaluationFailed(String),
}

impl Termination {
    /// True for [`Termination::Converged`].
    pub fn is_success(&self) -> bool {
        matches!(self, Termination::Converged { .. })
    }
}

/// Why a parameter has no standard error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum MissingStderr {
    /// The parameter ended at a bound: the linearised error bar is not valid there (the
    /// likelihood is cut off), so it is not reported; it is held at the bound for the others.
    AtBound,
    /// The parameter takes part in an unidentifiable direction (a zero singular value of the
    /// scaled Jacobian): the data do not constrain it. See `unidentifiable`.
    Singular,
    /// The parameter is fixed (`lower == upper`).
    Fixed,
    /// No degrees of freedom left (`m ≤ n_varied`): σ̂² = χ²/dof is undefined.
    ZeroDof,
    /// The solve did not produce a finite Jacobian at the reported point.
    NoJacobian,
    /// The uncertainty analysis was switched off for this solve
    /// ([`LmSettings::uncertainty`](super::LmSettings::uncertainty) = false), as for an
    /// intermediate stage whose error bars nobody reads.
    NotRequested,
}

/// Where a parameter ended relative to its bounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum BoundState {
    /// Inside the bounds.
    Free,
    /// At the lower bound.
    AtLower,
    /// At the upper bound.
    AtUpper,
    /// Fixed (`lower == upper`).
    Fixed,
}

/// One parameter of the result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ParamEstimate {
    /// Name from [`LeastSquaresProblem::param_name`](super::LeastSquaresProblem::param_name).
    pub name: String,
    /// Value at the optimum.
    pub value: f64,
    /// Standard error `√C_jj`, when meaningful.
    pub stderr: Option<f64>,
    /// Why `stderr` is `None`.
    pub missing: Option<MissingStderr>,
    /// Bound state at the optimum.
    pub bound: BoundState,
}

/// One term of an unidentifiable direction.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DirectionTerm {
    /// Parameter index.
    pub index: usize,
    /// Parameter name.
    pub name: String,
    /// Coefficient of the parameter step `δx_j` (in the parameter's own unit), normalised so
    /// that the largest magnitude is 1.
    pub coefficient: f64,
}

/// A direction in parameter space along which the cost does not change to first order: the
/// data cannot tell these parameter combinations apart.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct UnidentifiableDirection {
    /// Its singular value relative to the largest one (scaled Jacobian).
    pub relative_singular_value: f64,
    /// Terms with `|coefficient| ≥ 1e-3`.
    pub terms: Vec<DirectionTerm>,
    /// Human-readable form, e.g. `"+1·a −1·b"`: moving along it leaves the fit unchanged.
    pub description: String,
}

/// Result of one least-squares solve.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LmReport {
    /// Parameters at the optimum (all of them, fixed ones included).
    pub x: Vec<f64>,
    /// `½‖r‖²`.
    pub cost: f64,
    /// `χ² = ‖r‖²` (the residual sum of squares).
    pub chi2: f64,
    /// Residual evaluations (including failed ones and those of geodesic acceleration).
    pub nfev: usize,
    /// Jacobian evaluations.
    pub njev: usize,
    /// Residual or Jacobian evaluations that failed (NaN, model refusal); the solver stepped
    /// back from each.
    pub n_failed_evaluations: usize,
    /// Outer iterations (Jacobian updates attempted).
    pub iterations: usize,
    /// How it ended.
    pub termination: Termination,
    /// Largest gradient cosine at the end (see `LmSettings::gtol`).
    pub gradient_measure: f64,
    /// Per-parameter value, standard error (or why not) and bound state.
    pub params: Vec<ParamEstimate>,
    /// Degrees of freedom `m − n_varied` (may be ≤ 0).
    pub dof: i64,
    /// `σ̂² = χ²/dof` (`None` when `dof ≤ 0`).
    pub sigma2: Option<f64>,
    /// Covariance `σ̂²(JᵀJ)⁺` over all parameters (rows/columns of fixed and at-bound ones are
    /// zero); `None` when `dof ≤ 0` or no Jacobian.
    pub covariance: Option<Vec<Vec<f64>>>,
    /// Correlation matrix; entries are `None` where either parameter has no standard error.
    pub correlation: Vec<Vec<Option<f64>>>,
    /// Numerical rank of the column-scaled Jacobian of the parameters in the covariance.
    pub rank: usize,
    /// Its condition number `s_max / s_min` (∞ when singular; `null` in JSON).
    pub condition_number: f64,
    /// Its singular values, descending, divided by the largest.
    pub relative_singular_values: Vec<f64>,
    /// Directions the data cannot identify (empty when full rank).
    pub unidentifiable: Vec<UnidentifiableDirection>,
}

impl LmReport {
    /// Replace the uncertainty part (standard errors and why missing, covariance,
    /// correlation, rank, condition number, singular values, unidentifiable directions, dof,
    /// σ̂²) by that of `other`, a report on the same problem at the same point (e.g. a solve
    /// that stopped at its first evaluation, run to get the error bars of a solve made with
    /// [`LmSettings::uncertainty`](super::LmSettings::uncertainty) off). Values, bound states
    /// and termination stay.
    pub fn take_uncertainty(&mut self, other: LmReport) {
        for (p, o) in self.params.iter_mut().zip(other.params) {
            p.stderr = o.stderr;
            p.missing = o.missing;
        }
        self.dof = other.dof;
        self.sigma2 = other.sigma2;
        self.covariance = other.covariance;
        self.correlation = other.correlation;
        self.rank = other.rank;
        self.condition_number = other.condition_number;
        self.relative_singular_values = other.relative_singular_values;
        self.unidentifiable = other.unidentifiable;
    }

    /// Standard errors, one per parameter (`None` where missing; see `params[i].missing`).
    pub fn stderr(&self) -> Vec<Option<f64>> {
        self.params.iter().map(|p| p.stderr).collect()
    }
}

/// Everything the uncertainty analysis needs from the solver.
pub(crate) struct FinalState<'a> {
    pub x: Vec<f64>,
    pub names: Vec<String>,
    /// Jacobian of the free parameters, `m × n_free` (None if unavailable).
    pub jac_free: Option<&'a super::jac::Jac>,
    /// Indices (into `x`) of the free parameters, matching the columns of `jac_free`.
    pub free: &'a [usize],
    /// Bound state per parameter.
    pub bound: Vec<BoundState>,
    pub chi2: f64,
    pub m: usize,
    pub rank_rtol: f64,
    /// False: skip the SVD; every varied parameter gets [`MissingStderr::NotRequested`].
    pub uncertainty: bool,
}

pub(crate) struct Uncertainty {
    pub params: Vec<ParamEstimate>,
    pub dof: i64,
    pub sigma2: Option<f64>,
    pub covariance: Option<Vec<Vec<f64>>>,
    pub correlation: Vec<Vec<Option<f64>>>,
    pub rank: usize,
    pub condition_number: f64,
    pub relative_singular_values: Vec<f64>,
    pub unidentifiable: Vec<UnidentifiableDirection>,
}

fn describe(terms: &[DirectionTerm]) -> String {
    let mut s = String::new();
    for (k, t) in terms.iter().enumerate() {
        let sign = if t.coefficient < 0.0 { '−' } else { '+' };
        if k > 0 {
            s.push(' ');
        }
        let mag = t.coefficient.abs();
        if (mag - 1.0).abs() < 5e-4 {
            s.push_str(&format!("{sign}1·{}", t.name));
        } else {
            s.push_str(&format!("{sign}{mag:.3}·{}", t.name));
        }
    }
    s
}

/// Covariance, standard errors, rank and unidentifiable directions at the final point.
pub(crate) fn analyse(st: FinalState<'_>) -> Uncertainty {
    let n = st.x.len();
    let n_varied = st.free.len();
    let dof = st.m as i64 - n_varied as i64;
    let sigma2 = if dof > 0 {
        Some(st.chi2 / dof as f64)
    } else {
        None
    };
    let mut missing: Vec<Option<MissingStderr>> = st
        .bound
        .iter()
        .map(|b| match b {
            BoundState::Fixed => Some(MissingStderr::Fixed),
            BoundState::AtLower | BoundState::AtUpper => Some(MissingStderr::AtBound),
            BoundState::Free => None,
        })
        .collect();
    // Parameters entering the covariance: free and not at a bound (columns of jac_free).
    let cols: Vec<(usize, usize)> = st
        .free
        .iter()
        .enumerate()
        .filter(|(_, &i)| st.bound[i] == BoundState::Free)
        .map(|(k, &i)| (k, i))
        .collect();
    let mut cov_full = vec![vec![0.0; n]; n];
    let mut rank = 0;
    let mut cond = f64::INFINITY;
    let mut rel_sv = Vec::new();
    let mut unident = Vec::new();
    let mut have_cov = false;

    match st.jac_free {
        _ if !st.uncertainty => {
            for (_, i) in &cols {
                missing[*i] = Some(MissingStderr::NotRequested);
            }
        }
        None => {
            for (_, i) in &cols {
                missing[*i] = Some(MissingStderr::NoJacobian);
            }
        }
        Some(jac) if !cols.is_empty() => {
            let p = cols.len();
            let all_norms = jac.col_norms();
            let norms: Vec<f64> = cols.iter().map(|(k, _)| all_norms[*k]).collect();
            let inv = |c: usize| if norms[c] > 0.0 { 1.0 / norms[c] } else { 1.0 };
            // A tall J D⁻¹ = Q R has the singular values and right vectors of its p × p R:
            // factor first (sparse-aware, see `qr::factor`), then the small SVD.
            let js = match jac {
                super::jac::Jac::Sparse(s) if s.m() >= 2 * p => {
                    // The kept columns, scaled, as compressed rows.
                    let mut slot = vec![None; s.n];
                    for (c, (k, _)) in cols.iter().enumerate() {
                        slot[*k] = Some(c);
                    }
                    let mut kept = super::jac::SparseRows {
                        n: p,
                        start: Vec::with_capacity(s.m() + 1),
                        col: Vec::with_capacity(s.col.len()),
                        val: Vec::with_capacity(s.col.len()),
                    };
                    kept.start.push(0);
                    for i in 0..s.m() {
                        for t in s.start[i]..s.start[i + 1] {
                            if let Some(c) = slot[s.col[t]] {
                                kept.col.push(c);
                                kept.val.push(s.val[t] * inv(c));
                            }
                        }
                        kept.start.push(kept.col.len());
                    }
                    super::qr::factor_sparse(&kept, &nalgebra::DVector::zeros(s.m())).0
                }
                _ => {
                    let jf = jac.to_dense();
                    let m = jf.nrows();
                    let mut js = DMatrix::zeros(m.max(p), p);
                    for (c, (k, _)) in cols.iter().enumerate() {
                        let col = jf.column(*k);
                        let sc = inv(c);
                        for r in 0..m {
                            js[(r, c)] = col[r] * sc;
                        }
                    }
                    if m >= 2 * p {
                        super::qr::factor(&js, &nalgebra::DVector::zeros(js.nrows())).0
                    } else {
                        js
                    }
                }
            };
            let svd = nalgebra::linalg::SVD::try_new(js, false, true, f64::EPSILON, 10_000);
            match svd {
                None => {
                    for (_, i) in &cols {
                        missing[*i] = Some(MissingStderr::NoJacobian);
                    }
                }
                Some(svd) => {
                    let s = &svd.singular_values;
                    // v_t is p × p when m ≥ p (we padded rows so that it is).
                    let vt = match &svd.v_t {
                        Some(v) => v.clone(),
                        None => DMatrix::identity(p, p),
                    };
                    let smax = s.iter().cloned().fold(0.0, f64::max);
                    let smin = s.iter().cloned().fold(f64::INFINITY, f64::min);
                    cond = if smin > 0.0 {
                        smax / smin
                    } else {
                        f64::INFINITY
                    };
                    let cut = st.rank_rtol * smax;
                    let mut order: Vec<usize> = (0..s.len()).collect();
                    order.sort_by(|a, b| s[*b].total_cmp(&s[*a]));
                    rel_sv = order
                        .iter()
                        .map(|&k| if smax > 0.0 { s[k] / smax } else { 0.0 })
                        .collect();
                    // Pseudo-inverse of (J D⁻¹)ᵀ(J D⁻¹) = V S² Vᵀ.
                    let mut pinv = DMatrix::<f64>::zeros(p, p);
                    for &k in &order {
                        let sk = s[k];
                        let row = vt.row(k);
                        if sk > cut && sk > 0.0 {
                            rank += 1;
                            let w = 1.0 / (sk * sk);
                            for a in 0..p {
                                for b in 0..p {
                                    pinv[(a, b)] += w * row[a] * row[b];
                                }
                            }
                        } else {
                            // Unidentifiable direction; mark its parameters Singular.
                            // Step in original units: δx = D⁻¹ v.
                            let mut dx: Vec<f64> = (0..p)
                                .map(|a| {
                                    let inv = if norms[a] > 0.0 { 1.0 / norms[a] } else { 1.0 };
                                    row[a] * inv
                                })
                                .collect();
                            let big = dx.iter().fold(0.0f64, |acc, v| acc.max(v.abs()));
                            if big > 0.0 {
                                for v in dx.iter_mut() {
                                    *v /= big;
                                }
                            }
                            // The first term of (nearly, 1e-9) the largest magnitude positive,
                            // for a description that rounding cannot flip.
                            if let Some(first) = dx.iter().find(|v| v.abs() >= 1.0 - 1e-9) {
                                if *first < 0.0 {
                                    for v in dx.iter_mut() {
                                        *v = -*v;
                                    }
                                }
                            }
                            let mut terms = Vec::new();
                            for a in 0..p {
                                // Participation in scaled units decides "Singular".
                                if row[a].abs() >= 1e-3 {
                                    let i = cols[a].1;
                                    missing[i] = Some(MissingStderr::Singular);
                                }
                                if dx[a].abs() >= 1e-3 {
                                    let i = cols[a].1;
                                    terms.push(DirectionTerm {
                                        index: i,
                                        name: st.names[i].clone(),
                                        coefficient: dx[a],
                                    });
                                }
                            }
                            let description = describe(&terms);
                            unident.push(UnidentifiableDirection {
                                relative_singular_value: if smax > 0.0 { sk / smax } else { 0.0 },
                                terms,
                                description,
                            });
                        }
                    }
                    if let Some(s2) = sigma2 {
                        have_cov = true;
                        for (a, (_, ia)) in cols.iter().enumerate() {
                            for (b, (_, ib)) in cols.iter().enumerate() {
                                let da = if norms[a] > 0.0 { norms[a] } else { 1.0 };
                                let db = if norms[b] > 0.0 { norms[b] } else { 1.0 };
                                cov_full[*ia][*ib] = s2 * pinv[(a, b)] / (da * db);
                            }
                        }
                    }
                }
            }
        }
        Some(_) => {}
    }
    if sigma2.is_none() {
        for (_, i) in &cols {
            if missing[*i].is_none() {
                missing[*i] = Some(MissingStderr::ZeroDof);
            }
        }
    }
    let stderr: Vec<Option<f64>> = (0..n)
        .map(|i| {
            if missing[i].is_none() && have_cov {
                let v = cov_full[i][i];
                if v.is_finite() && v >= 0.0 {
                    Some(v.sqrt())
                } else {
                    None
                }
            } else {
                None
            }
        })
        .collect();
    for i in 0..n {
        if stderr[i].is_none() && missing[i].is_none() {
            missing[i] = Some(MissingStderr::Singular);
        }
    }
    let correlation = (0..n)
        .map(|a| {
            (0..n)
                .map(|b| match (stderr[a], stderr[b]) {
                    (Some(sa), Some(sb)) if sa > 0.0 && sb > 0.0 => Some(if a == b {
                        1.0
                    } else {
                        cov_full[a][b] / (sa * sb)
                    }),
                    _ => None,
                })
                .collect()
        })
        .collect();
    let params = (0..n)
        .map(|i| ParamEstimate {
            name: st.names[i].clone(),
            value: st.x[i],
            stderr: stderr[i],
            missing: missing[i],
            bound: st.bound[i],
        })
        .collect();
    Uncertainty {
        params,
        dof,
        sigma2,
        covariance: if have_cov { Some(cov_full) } else { None },
        correlation,
        rank,
        condition_number: cond,
        relative_singular_values: rel_sv,
        unidentifiable: unident,
    }
}
