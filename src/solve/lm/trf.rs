//! The bounded trust-region Levenberg–Marquardt iteration (trust-region reflective).
//!
//! Each outer iteration, with residuals `f`, Jacobian `J` and gradient `g = Jᵀf` at the
//! current strictly feasible `x`:
//!
//! 1. Coleman–Li scaling `v` (distance to the bound the anti-gradient points at) and Jacobian
//!    column scaling `scale = 1/max_k‖J_j‖` (running maximum over iterations, Moré 1978) give
//!    the change of variables `x = x_k + d ⊙ p̂` with `d = √v ⊙ scale`.
//! 2. In those variables the bound-constrained problem looks locally unconstrained; the
//!    Coleman–Li term adds `diag(g ⊙ dv ⊙ scale)` to the Gauss–Newton Hessian. The trust-region
//!    subproblem `min q(p̂), ‖p̂‖ ≤ Δ` is solved exactly from one SVD of the augmented scaled
//!    Jacobian (Moré 1977), obtained cheaply from the QR factor of `J`.
//! 3. If the step leaves the box, the reflective step selection picks the best of the
//!    truncated, reflected and anti-gradient steps (see `subproblem::select_step`).
//! 4. Trial points that cannot be evaluated (NaN, model refusal) are rejected steps: the
//!    radius shrinks to a quarter of the step and the solver tries again.
//! 5. Ratio test `ρ = actual/predicted`: `ρ < ¼` shrinks `Δ` to `¼‖p̂‖`; `ρ > ¾` with the step
//!    on the trust boundary doubles it.
//!
//! Termination (relative, scale-free): cost decrease `< ftol·cost` with `ρ > ¼` on two
//! consecutive accepted steps; scaled step `‖D δx‖ < xtol·(xtol + ‖D x‖)` with `D = 1/scale`;
//! gradient cosine `< gtol`; the evaluation cap.
//!
//! After convergence, a short Gauss–Newton *polish* judged by the gradient instead of the cost
//! (see the comment at its code): near the optimum of a large-residual problem the remaining
//! cost decrease is below the cost's own rounding noise, so ratio tests stall with 6–8
//! correct digits (ENSO, Thurber, Rat43) although the gradient still carries information.
//!
//! The algorithm follows Branch, Coleman & Li (1999) as scipy's `least_squares(method="trf")`
//! does (re-derived here, not translated), with these differences: the step test in scaled
//! variables, the scale-free gradient test, the minimum-norm Gauss–Newton step on rank-deficient
//! Jacobians (scipy stretches every such step to the trust radius), failed evaluations and
//! failed Jacobians as rejected steps, the two-step cost test, and the polish.
//!
//! Evaluation: for problems whose Jacobian pass yields the residuals too
//! ([`LeastSquaresProblem::speculative_jacobian`]), the first trial point of each iteration
//! gets residuals and Jacobian in one pass; an accepted step (the common case) then needs no
//! second evaluation. Later trials after a rejection evaluate the residuals only.

use nalgebra::{DMatrix, DVector};

use super::jac::{Jac, SparseRows};
use super::problem::{
    first_non_finite, non_finite_jacobian_col_major, Bounds, EvalError, JacobianPattern,
    LeastSquaresProblem,
};
use super::report::{analyse, BoundState, ConvergenceCriterion, FinalState, LmReport, Termination};
use super::settings::LmSettings;
use super::subproblem::{
    coleman_li, in_bounds, make_strictly_feasible, select_step, solve_damped, solve_trust_region,
    Quadratic, SvdParts,
};

/// Inputs a solve cannot start from. Runtime outcomes (no convergence, failed evaluations)
/// are not errors: they are [`Termination`] values in the report.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LmError {
    /// `x0` has the wrong length.
    #[error("x0 has {got} entries but the problem has {expected} parameters")]
    StartLength {
        /// `n_params()`.
        expected: usize,
        /// `x0.len()`.
        got: usize,
    },
    /// The bounds have the wrong length.
    #[error(
        "bounds have {lower} lower and {upper} upper entries but the problem has {expected} \
         parameters; give one lower and one upper bound per parameter (±inf for none)"
    )]
    BoundsLength {
        /// `n_params()`.
        expected: usize,
        /// `lower.len()`.
        lower: usize,
        /// `upper.len()`.
        upper: usize,
    },
    /// `lower > upper`, a NaN bound, `lower = +∞` or `upper = −∞`.
    #[error(
        "bounds of parameter {index} (`{name}`) are [{lower}, {upper}]: need lower ≤ upper, \
         no NaN, lower < +inf and upper > -inf"
    )]
    InvalidBounds {
        /// Parameter index.
        index: usize,
        /// Parameter name.
        name: String,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// A start value is NaN/infinite or outside its bounds.
    #[error(
        "start value of parameter {index} (`{name}`) = {value} is not a finite number inside \
         its bounds [{lower}, {upper}]; move it inside or widen the bounds"
    )]
    InvalidStart {
        /// Parameter index.
        index: usize,
        /// Parameter name.
        name: String,
        /// Offending value.
        value: f64,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// The problem declares zero residuals.
    #[error("the problem has no residuals: nothing to fit")]
    NoResiduals,
    /// Multi-start sampling needs finite bounds for every free parameter.
    #[error(
        "multi-start: parameter {index} (`{name}`) has bounds [{lower}, {upper}]; starts are \
         sampled inside the bounds, so give it finite bounds"
    )]
    UnboundedForSampling {
        /// Parameter index.
        index: usize,
        /// Parameter name.
        name: String,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// Multi-start with zero starts.
    #[error("multi-start: n_starts must be ≥ 1")]
    NoStarts,
    /// The problem's Jacobian pattern is malformed (a programming error in the problem).
    #[error("{0}")]
    Problem(EvalError),
}

/// Check lengths, bounds and start; returns the indices of the varied parameters.
pub(crate) fn validate<P: LeastSquaresProblem + ?Sized>(
    problem: &P,
    x0: &[f64],
    bounds: &Bounds,
) -> Result<Vec<usize>, LmError> {
    let n = problem.n_params();
    if x0.len() != n {
        return Err(LmError::StartLength {
            expected: n,
            got: x0.len(),
        });
    }
    if bounds.lower.len() != n || bounds.upper.len() != n {
        return Err(LmError::BoundsLength {
            expected: n,
            lower: bounds.lower.len(),
            upper: bounds.upper.len(),
        });
    }
    if problem.n_residuals() == 0 {
        return Err(LmError::NoResiduals);
    }
    let mut free = Vec::with_capacity(n);
    for (i, &v) in x0.iter().enumerate() {
        let (l, u) = (bounds.lower[i], bounds.upper[i]);
        if l.is_nan() || u.is_nan() || l > u || l == f64::INFINITY || u == f64::NEG_INFINITY {
            return Err(LmError::InvalidBounds {
                index: i,
                name: problem.param_name(i),
                lower: l,
                upper: u,
            });
        }
        if !v.is_finite() || v < l || v > u {
            return Err(LmError::InvalidStart {
                index: i,
                name: problem.param_name(i),
                value: v,
                lower: l,
                upper: u,
            });
        }
        if l < u {
            free.push(i);
        }
    }
    Ok(free)
}

/// Evaluation bookkeeping over the free parameters.
struct Evaluator<'a, P: ?Sized> {
    problem: &'a P,
    m: usize,
    n_full: usize,
    free: &'a [usize],
    x_full: Vec<f64>,
    jac_buf: Vec<f64>,
    r_scratch: Vec<f64>,
    /// The problem's sparsity pattern when it declares a sparse one.
    sparse: Option<SparseMode>,
    nfev: usize,
    njev: usize,
    n_failed: usize,
    last_error: Option<EvalError>,
}

/// The Jacobian asked for as pattern entries ([`LeastSquaresProblem::jacobian_sparse`]).
struct SparseMode {
    /// The problem's pattern over all parameters.
    pattern: JacobianPattern,
    /// Its entries' values, as the problem writes them.
    vals: Vec<f64>,
    /// The free-parameter form (fixed parameters' columns dropped), values zero.
    template: SparseRows,
    /// For each pattern entry, its slot in `template` (None: a fixed parameter's column);
    /// empty when every parameter is free (the slots are the entries).
    keep: Vec<Option<usize>>,
}

impl SparseMode {
    /// The sparse mode for `problem` when it declares a pattern that is sparse over the free
    /// columns (`free` ascending); None otherwise.
    fn new<P: LeastSquaresProblem + ?Sized>(
        problem: &P,
        free: &[usize],
        m: usize,
        n_full: usize,
    ) -> Result<Option<SparseMode>, EvalError> {
        let Some(pattern) = problem.jacobian_pattern() else {
            return Ok(None);
        };
        pattern.validate(m, n_full)?;
        let mut slot = vec![None; n_full];
        for (k, &i) in free.iter().enumerate() {
            slot[i] = Some(k);
        }
        let mut template = SparseRows {
            n: free.len(),
            start: Vec::with_capacity(m + 1),
            col: Vec::new(),
            val: Vec::new(),
        };
        template.start.push(0);
        let mut keep = Vec::with_capacity(pattern.nnz());
        for i in 0..m {
            for &c in &pattern.cols[pattern.start[i]..pattern.start[i + 1]] {
                keep.push(slot[c].map(|k| {
                    template.col.push(k);
                    template.col.len() - 1
                }));
            }
            template.start.push(template.col.len());
        }
        if !(JacobianPattern {
            start: template.start.clone(),
            cols: template.col.clone(),
        })
        .is_sparse(m, free.len())
        {
            return Ok(None);
        }
        template.val = vec![0.0; template.col.len()];
        if keep.iter().all(Option::is_some) {
            keep.clear();
        }
        Ok(Some(SparseMode {
            vals: vec![0.0; pattern.nnz()],
            pattern,
            template,
            keep,
        }))
    }
}

impl<'a, P: LeastSquaresProblem + ?Sized> Evaluator<'a, P> {
    /// A zero Jacobian of the form this evaluator fills.
    fn new_jac(&self) -> Jac {
        match &self.sparse {
            Some(s) => Jac::Sparse(s.template.clone()),
            None => Jac::Dense(DMatrix::zeros(self.m, self.free.len())),
        }
    }

    fn set_x(&mut self, x: &DVector<f64>) {
        for (k, &i) in self.free.iter().enumerate() {
            self.x_full[i] = x[k];
        }
    }

    fn fail(&mut self, e: EvalError) -> bool {
        self.n_failed += 1;
        self.last_error = Some(e);
        false
    }

    /// Residuals at `x` into `r`; false (and the error recorded) on failure.
    fn residuals(&mut self, x: &DVector<f64>, r: &mut DVector<f64>) -> bool {
        self.set_x(x);
        self.nfev += 1;
        if let Err(e) = self.problem.residuals(&self.x_full, r.as_mut_slice()) {
            return self.fail(e);
        }
        match non_finite_residual(r.as_slice()) {
            Some(e) => self.fail(e),
            None => true,
        }
    }

    /// Jacobian of the free parameters at `x` into `jac` (`m × n_free`); the residuals the
    /// problem fills alongside go to `r` when given.
    fn jacobian(&mut self, x: &DVector<f64>, r: Option<&mut DVector<f64>>, jac: &mut Jac) -> bool {
        self.set_x(x);
        self.njev += 1;
        if self.sparse.is_some() {
            return self.jacobian_sparse(r, jac);
        }
        let Jac::Dense(jac) = jac else {
            unreachable!("a dense evaluator fills dense Jacobians (new_jac)")
        };
        // Every parameter varies and the problem writes column-major: the matrix the
        // iteration factors, in place (no row-major buffer, no transpose). Otherwise
        // row-major into the reused buffer, and the free columns copied out below.
        let all_free = self.free.len() == self.n_full && self.problem.writes_col_major();
        let res = if all_free {
            self.problem
                .jacobian_col_major(&self.x_full, &mut self.r_scratch, jac.as_mut_slice())
        } else {
            self.problem
                .jacobian(&self.x_full, &mut self.r_scratch, &mut self.jac_buf)
        };
        if let Err(e) = res {
            return self.fail(e);
        }
        if let Some(e) = non_finite_residual(&self.r_scratch) {
            return self.fail(e);
        }
        let nf = self.n_full;
        if all_free {
            if let Some(e) = non_finite_jacobian_col_major(jac.as_slice(), self.m, nf) {
                return self.fail(e);
            }
        } else {
            if first_non_finite(&self.jac_buf).is_some() {
                let free = self.free;
                let bad = (0..self.m)
                    .flat_map(|i| free.iter().map(move |&j| i * nf + j))
                    .find(|&t| !self.jac_buf[t].is_finite());
                if let Some(t) = bad {
                    let value = self.jac_buf[t];
                    return self.fail(EvalError::NonFinite {
                        what: "jacobian",
                        index: t,
                        value,
                    });
                }
            }
            self.copy_free_columns(jac);
        }
        if let Some(r) = r {
            r.as_mut_slice().copy_from_slice(&self.r_scratch);
        }
        true
    }

    /// The free columns of the row-major buffer into the column-major matrix `jac`.
    fn copy_free_columns(&self, jac: &mut DMatrix<f64>) {
        let nf = self.n_full;
        // Row-major buffer → column-major matrix in blocks of rows that stay in cache.
        const BLOCK: usize = 64;
        for i0 in (0..self.m).step_by(BLOCK) {
            let i1 = (i0 + BLOCK).min(self.m);
            for (k, &j) in self.free.iter().enumerate() {
                let dst = &mut jac.column_mut(k);
                for i in i0..i1 {
                    dst[i] = self.jac_buf[i * nf + j];
                }
            }
        }
    }

    /// [`Evaluator::jacobian`] through the problem's pattern (x already set).
    fn jacobian_sparse(&mut self, r: Option<&mut DVector<f64>>, jac: &mut Jac) -> bool {
        let sp = self.sparse.as_mut().expect("sparse mode");
        let res = self
            .problem
            .jacobian_sparse(&self.x_full, &mut self.r_scratch, &mut sp.vals);
        if let Err(e) = res {
            return self.fail(e);
        }
        if let Some(e) = non_finite_residual(&self.r_scratch) {
            return self.fail(e);
        }
        if first_non_finite(&sp.vals).is_some() {
            // As the dense path: only the free columns count (a fixed parameter's column is
            // dropped), and the entry is reported by its row-major index.
            let bad = (0..sp.vals.len())
                .find(|&t| !sp.vals[t].is_finite() && sp.keep.get(t).is_none_or(Option::is_some));
            if let Some(t) = bad {
                let row = sp.pattern.start.partition_point(|&s| s <= t) - 1;
                let (index, value) = (row * self.n_full + sp.pattern.cols[t], sp.vals[t]);
                return self.fail(EvalError::NonFinite {
                    what: "jacobian",
                    index,
                    value,
                });
            }
        }
        let Jac::Sparse(dst) = jac else {
            unreachable!("a sparse evaluator fills sparse Jacobians (new_jac)")
        };
        if sp.keep.is_empty() {
            dst.val.copy_from_slice(&sp.vals);
        } else {
            for (&k, &v) in sp.keep.iter().zip(&sp.vals) {
                if let Some(k) = k {
                    dst.val[k] = v;
                }
            }
        }
        if let Some(r) = r {
            r.as_mut_slice().copy_from_slice(&self.r_scratch);
        }
        true
    }
}

/// The first non-finite residual as an evaluation error.
fn non_finite_residual(r: &[f64]) -> Option<EvalError> {
    first_non_finite(r).map(|index| EvalError::NonFinite {
        what: "residual",
        index,
        value: r[index],
    })
}

/// Maximum number of polishing Gauss–Newton steps after convergence.
const POLISH_STEPS: usize = 20;
/// Polishing stops after this many steps without a new smallest gradient measure.
const POLISH_PATIENCE: usize = 3;
/// Relative cost increase tolerated while polishing. The cost's rounding noise is about
/// `eps · |f|/|r|` relative (model values `f` much larger than residuals `r`): 1e-12 on
/// Lanczos3, whose residuals are 1e-5 of its data; 1e-10 leaves room for that and is
/// statistically irrelevant (a shift of ~1e-5 standard errors).
const POLISH_COST_RTOL: f64 = 1e-10;
/// Largest polishing step, relative to `‖D x‖` (scaled): polishing refines, never travels.
const POLISH_MAX_STEP: f64 = 1e-4;

/// The full Gauss–Newton step `−R⁻¹ Qᵀf` from the QR factor (None when `R` is numerically
/// singular or `m < n`).
fn gauss_newton_step(r: &DMatrix<f64>, qtf: &DVector<f64>, m: usize) -> Option<DVector<f64>> {
    let n = r.ncols();
    if m < n {
        return None;
    }
    let dmax = (0..n).map(|i| r[(i, i)].abs()).fold(0.0, f64::max);
    if (0..n).any(|i| r[(i, i)].abs() <= f64::EPSILON * (m as f64) * dmax) {
        return None;
    }
    let p = r.solve_upper_triangular(qtf)?;
    if p.iter().all(|v| v.is_finite()) {
        Some(-p)
    } else {
        None
    }
}

/// Strictly inside the bounds.
fn in_bounds_strict(x: &DVector<f64>, lower: &[f64], upper: &[f64]) -> bool {
    x.iter()
        .zip(lower.iter().zip(upper))
        .all(|(xi, (l, u))| *xi > *l && *xi < *u)
}

/// Column norms of `J`.
/// Gradient cosine measure (see [`LmSettings::gtol`]).
fn gradient_measure(
    g: &DVector<f64>,
    norms: &DVector<f64>,
    fnorm: f64,
    v: &DVector<f64>,
    dv: &DVector<f64>,
) -> f64 {
    if fnorm == 0.0 {
        return 0.0;
    }
    let mut worst = 0.0f64;
    for j in 0..g.len() {
        if norms[j] == 0.0 {
            continue;
        }
        let mut c = g[j].abs() / (norms[j] * fnorm);
        if dv[j] != 0.0 {
            c *= (v[j] * norms[j] / fnorm).min(1.0);
        }
        worst = worst.max(c);
    }
    worst
}

fn weighted_norm(w: &DVector<f64>, x: &DVector<f64>) -> f64 {
    w.component_mul(x).norm()
}

/// Minimise `½‖r(x)‖²` subject to `bounds`, from `x0`, with the bounded trust-region
/// Levenberg–Marquardt method (trust-region reflective; see the module docs).
///
/// Returns `Err` only for inputs it cannot start from (wrong lengths, invalid bounds, a start
/// outside the bounds). Everything that happens during the solve — convergence, the
/// evaluation cap, failed evaluations — is reported in [`LmReport::termination`], with the
/// best point found and its uncertainty analysis.
pub fn solve<P: LeastSquaresProblem + ?Sized>(
    problem: &P,
    x0: &[f64],
    bounds: &Bounds,
    settings: &LmSettings,
) -> Result<LmReport, LmError> {
    let free = validate(problem, x0, bounds)?;
    let n_full = problem.n_params();
    let m = problem.n_residuals();
    let names: Vec<String> = (0..n_full).map(|i| problem.param_name(i)).collect();
    let x_start: Vec<f64> = x0
        .iter()
        .zip(bounds.lower.iter().zip(&bounds.upper))
        .map(|(x, (l, u))| if l == u { *l } else { *x })
        .collect();
    let n = free.len();
    let lb: Vec<f64> = free.iter().map(|&i| bounds.lower[i]).collect();
    let ub: Vec<f64> = free.iter().map(|&i| bounds.upper[i]).collect();
    let sparse = SparseMode::new(problem, &free, m, n_full).map_err(LmError::Problem)?;
    let mut ev = Evaluator {
        problem,
        m,
        n_full,
        free: &free,
        x_full: x_start.clone(),
        jac_buf: if sparse.is_some() {
            Vec::new()
        } else {
            vec![0.0; m * n_full]
        },
        r_scratch: vec![0.0; m],
        sparse,
        nfev: 0,
        njev: 0,
        n_failed: 0,
        last_error: None,
    };
    let fixed_state = |i: usize| {
        if bounds.lower[i] == bounds.upper[i] {
            BoundState::Fixed
        } else {
            BoundState::Free
        }
    };

    // Nothing to vary: evaluate once and report.
    if n == 0 {
        let mut r = DVector::zeros(m);
        let ok = ev.residuals(&DVector::zeros(0), &mut r);
        let chi2 = if ok { r.norm_squared() } else { f64::NAN };
        let termination = if ok {
            Termination::Converged {
                criterion: ConvergenceCriterion::NoFreeParameters,
            }
        } else {
            Termination::EvaluationFailed(
                ev.last_error
                    .as_ref()
                    .map_or(String::new(), |e| e.to_string()),
            )
        };
        let unc = analyse(FinalState {
            x: x_start.clone(),
            names,
            jac_free: None,
            free: &free,
            bound: (0..n_full).map(fixed_state).collect(),
            chi2,
            m,
            rank_rtol: settings.rank_rtol,
            uncertainty: settings.uncertainty,
        });
        return Ok(assemble(x_start, chi2, &ev, 0, termination, 0.0, unc));
    }

    let mut x = DVector::from_iterator(n, free.iter().map(|&i| x_start[i]));
    make_strictly_feasible(&mut x, &lb, &ub, 1e-10);
    let mut f = DVector::zeros(m);
    let mut jac = ev.new_jac();
    ev.nfev += 1;
    if !ev.jacobian(&x, Some(&mut f), &mut jac) {
        let msg = ev
            .last_error
            .as_ref()
            .map_or(String::new(), |e| e.to_string());
        ev.set_x(&x);
        let x_full = ev.x_full.clone();
        let unc = analyse(FinalState {
            x: x_full.clone(),
            names,
            jac_free: None,
            free: &free,
            bound: (0..n_full).map(fixed_state).collect(),
            chi2: f64::NAN,
            m,
            rank_rtol: settings.rank_rtol,
            uncertainty: settings.uncertainty,
        });
        return Ok(assemble(
            x_full,
            f64::NAN,
            &ev,
            0,
            Termination::EvaluationFailed(format!("at the start point: {msg}")),
            f64::NAN,
            unc,
        ));
    }

    let eps = f64::EPSILON;
    let mut cost = 0.5 * f.norm_squared();
    let mut g = jac.tr_mul(&f);
    let mut norms = jac.col_norms();
    let mut scale_inv = if settings.jacobian_scaling {
        norms.map(|c| if c > 0.0 { c } else { 1.0 })
    } else {
        DVector::from_element(n, 1.0)
    };
    let (mut factor_r, mut qtf) = jac.factor(&f);

    let mut delta = {
        let (v, dv) = coleman_li(&x, &g, &lb, &ub);
        let mut s = 0.0;
        for j in 0..n {
            let vj = if dv[j] != 0.0 {
                v[j] * scale_inv[j]
            } else {
                v[j]
            };
            s += (x[j] * scale_inv[j]).powi(2) / vj;
        }
        let d = settings.initial_radius_factor * s.sqrt();
        if d > 0.0 && d.is_finite() {
            d
        } else {
            settings.initial_radius_factor
        }
    };
    let mut alpha = 0.0;
    let mut ftol_streak = 0usize;
    let mut iterations = 0;
    let mut termination: Option<Termination> = None;
    let mut g_measure;
    let mut f_new = DVector::zeros(m);
    let mut f_aux = DVector::zeros(m);
    let mut jac_new = ev.new_jac();
    let speculative = problem.speculative_jacobian();

    loop {
        let (mut v, dv) = coleman_li(&x, &g, &lb, &ub);
        let fnorm = f.norm();
        g_measure = gradient_measure(&g, &norms, fnorm, &v, &dv);
        // Step-back factor from the bounds: 0.995, closer to 1 as the scaled gradient vanishes.
        let g_inf = g
            .iter()
            .zip(v.iter())
            .fold(0.0f64, |a, (gi, vi)| a.max((gi * vi).abs()));
        let theta = (1.0 - g_inf).max(0.995);
        if termination.is_none() {
            if cost == 0.0 {
                termination = Some(Termination::Converged {
                    criterion: ConvergenceCriterion::ExactFit,
                });
            } else if g_measure < settings.gtol {
                termination = Some(Termination::Converged {
                    criterion: ConvergenceCriterion::Gradient,
                });
            } else if ev.nfev >= settings.max_evaluations {
                termination = Some(Termination::MaxEvaluations);
            }
        }
        if termination.is_some() {
            break;
        }

        // Change of variables x = x_k + d ⊙ p̂.
        for j in 0..n {
            if dv[j] != 0.0 {
                v[j] *= scale_inv[j];
            }
        }
        let d = DVector::from_iterator(n, (0..n).map(|j| v[j].sqrt() / scale_inv[j]));
        let c_diag = DVector::from_iterator(n, (0..n).map(|j| g[j] * dv[j] / scale_inv[j]));
        let g_hat = d.component_mul(&g);
        let mut r_hat = factor_r.clone();
        for j in 0..n {
            let dj = d[j];
            r_hat.column_mut(j).scale_mut(dj);
        }
        let augmented = c_diag.iter().any(|c| *c > 0.0);
        let (r2, qtf2) = if augmented {
            let mut stacked = DMatrix::zeros(2 * n, n);
            stacked.rows_mut(0, n).copy_from(&r_hat);
            for j in 0..n {
                stacked[(n + j, j)] = c_diag[j].max(0.0).sqrt();
            }
            let mut rhs = DVector::zeros(2 * n);
            rhs.rows_mut(0, n).copy_from(&qtf);
            let qr = stacked.qr();
            qr.q_tr_mul(&mut rhs);
            (qr.r(), rhs.rows(0, n).into_owned())
        } else {
            (r_hat.clone(), qtf.clone())
        };
        let svd = match nalgebra::linalg::SVD::try_new(r2, true, true, eps, 10_000) {
            Some(s) => s,
            None => {
                termination = Some(Termination::EvaluationFailed(
                    "the SVD of the scaled Jacobian did not converge".into(),
                ));
                break;
            }
        };
        let (u, vt) = match (&svd.u, &svd.v_t) {
            (Some(u), Some(vt)) => (u, vt),
            _ => {
                termination = Some(Termination::EvaluationFailed(
                    "the SVD of the scaled Jacobian returned no vectors".into(),
                ));
                break;
            }
        };
        let parts = SvdParts {
            uf: u.tr_mul(&qtf2),
            v: vt.transpose(),
            s: svd.singular_values.clone(),
            m,
        };
        let quad = Quadratic {
            r_hat: &r_hat,
            g_hat: &g_hat,
            c_diag: &c_diag,
        };
        let x_scaled_norm = weighted_norm(&scale_inv, &x);

        let mut actual_reduction = -1.0;
        let mut cost_new = cost;
        let mut x_new = x.clone();
        let mut step_h_norm = 0.0;
        // Whether `jac_new` holds the Jacobian at `x_new` (evaluated with the residuals).
        let mut jac_ready = false;
        let mut first_trial = true;
        while actual_reduction <= 0.0 && ev.nfev < settings.max_evaluations {
            let (p_hat, a) = solve_trust_region(&parts, delta, alpha);
            alpha = a;
            let mut st = select_step(&x, &quad, &p_hat, &d, delta, &lb, &ub, theta);

            // Optional geodesic acceleration on an interior step.
            if let (Some(geo), true) = (settings.geodesic, st.interior) {
                if ev.nfev + 1 < settings.max_evaluations {
                    let h = geo.fd_step;
                    let xh = &x + &st.step * h;
                    if ev.residuals(&xh, &mut f_aux) {
                        let jv = jac.mul(&st.step);
                        let rvv = ((&f_aux - &f) / h - jv) * (2.0 / h);
                        let b = d.component_mul(&jac.tr_mul(&rvv));
                        let a_hat = solve_damped(&parts, &b, alpha);
                        let ratio = 2.0 * a_hat.norm() / st.step_hat.norm();
                        if ratio.is_finite() && ratio <= geo.max_ratio {
                            let sh = &st.step_hat + &a_hat * 0.5;
                            let s = d.component_mul(&sh);
                            if in_bounds(&(&x + &s), &lb, &ub) {
                                st.predicted_reduction = -quad.value(&sh);
                                st.step_hat = sh;
                                st.step = s;
                            }
                        }
                    }
                }
            }

            x_new = &x + &st.step;
            make_strictly_feasible(&mut x_new, &lb, &ub, 0.0);
            step_h_norm = st.step_hat.norm();
            let step_norm_s = weighted_norm(&scale_inv, &st.step);
            // The first trial after an accepted step is usually accepted too: a problem whose
            // Jacobian pass yields the residuals at little extra cost gets both in one pass, so
            // the accepted step needs no second evaluation. Later trials of the iteration
            // (after a rejection) and other problems evaluate the residuals only. If the joint
            // pass fails, it is as if it had not been tried (it counts as a Jacobian
            // evaluation only) and the residuals alone decide, so evaluation counts, failure
            // records and iterates are those of the plain path.
            jac_ready = false;
            let speculate = first_trial && speculative;
            first_trial = false;
            if speculate {
                let (failed, last) = (ev.n_failed, ev.last_error.take());
                jac_ready = ev.jacobian(&x_new, Some(&mut f_new), &mut jac_new);
                ev.last_error = last;
                if jac_ready {
                    ev.nfev += 1;
                } else {
                    ev.n_failed = failed;
                }
            }
            let evaluated = jac_ready || ev.residuals(&x_new, &mut f_new);
            if !evaluated {
                delta = 0.25 * step_h_norm;
                if step_norm_s <= eps * (eps + x_scaled_norm) {
                    let msg = ev
                        .last_error
                        .as_ref()
                        .map_or(String::new(), |e| e.to_string());
                    termination = Some(Termination::EvaluationFailed(format!(
                        "no evaluable step could be found near the current point: {msg}"
                    )));
                    break;
                }
                continue;
            }
            cost_new = 0.5 * f_new.norm_squared();
            actual_reduction = cost - cost_new;
            let pred = st.predicted_reduction;
            let ratio = if pred > 0.0 {
                actual_reduction / pred
            } else if pred == 0.0 && actual_reduction == 0.0 {
                1.0
            } else {
                0.0
            };
            let delta_new = if ratio < 0.25 {
                0.25 * step_h_norm
            } else if ratio > 0.75 && step_h_norm > 0.95 * delta {
                2.0 * delta
            } else {
                delta
            };
            let ftol_hit = actual_reduction < settings.ftol * cost && ratio > 0.25;
            // The cost test must hold on two consecutive accepted steps (or on a step that
            // changes nothing): one tiny decrease can follow a step that still moved the
            // parameters noticeably along a flat direction.
            let ftol_ok = ftol_hit && (ftol_streak >= 1 || actual_reduction <= 0.0);
            if actual_reduction > 0.0 {
                ftol_streak = if ftol_hit { ftol_streak + 1 } else { 0 };
            }
            let xtol_ok = step_norm_s < settings.xtol * (settings.xtol + x_scaled_norm);
            let crit = match (ftol_ok, xtol_ok) {
                (true, true) => Some(ConvergenceCriterion::CostAndStep),
                (true, false) => Some(ConvergenceCriterion::Cost),
                (false, true) => Some(ConvergenceCriterion::Step),
                (false, false) => None,
            };
            if let Some(criterion) = crit {
                termination = Some(Termination::Converged { criterion });
                break;
            }
            if actual_reduction <= 0.0 && step_norm_s <= eps * (eps + x_scaled_norm) {
                termination = Some(Termination::NoImprovement);
                break;
            }
            if delta_new > 0.0 {
                alpha *= delta / delta_new;
            }
            delta = delta_new;
        }

        if actual_reduction > 0.0 {
            if jac_ready || ev.jacobian(&x_new, None, &mut jac_new) {
                x = x_new.clone();
                std::mem::swap(&mut f, &mut f_new);
                std::mem::swap(&mut jac, &mut jac_new);
                cost = cost_new;
                g = jac.tr_mul(&f);
                norms = jac.col_norms();
                if settings.jacobian_scaling {
                    for j in 0..n {
                        scale_inv[j] = scale_inv[j].max(norms[j]);
                    }
                }
                let fr = jac.factor(&f);
                factor_r = fr.0;
                qtf = fr.1;
            } else {
                // The Jacobian failed where the residuals did not: reject the step.
                delta = 0.25 * step_h_norm;
                if matches!(termination, Some(Termination::Converged { .. })) {
                    // Convergence was declared at a point we cannot use; keep going.
                    termination = None;
                }
                if step_h_norm == 0.0 || delta <= eps {
                    let msg = ev
                        .last_error
                        .as_ref()
                        .map_or(String::new(), |e| e.to_string());
                    termination = Some(Termination::EvaluationFailed(format!(
                        "the Jacobian could not be evaluated near the current point: {msg}"
                    )));
                }
            }
        }
        iterations += 1;
        if termination.is_some() {
            break;
        }
    }

    let termination = termination.unwrap_or(Termination::MaxEvaluations);

    // Polish: near the optimum the cost decrease still available drops below the rounding
    // noise of the cost itself, so the ratio test can no longer tell good steps from bad ones
    // while the gradient still points somewhere (large-residual problems, where Gauss–Newton
    // converges only linearly, stop there with 6–8 correct digits). Full Gauss–Newton steps,
    // judged by the gradient measure instead, recover the remaining digits: take up to
    // `POLISH_STEPS` small steps while the cost stays within its noise, keep the point with
    // the smallest gradient measure, stop after `POLISH_PATIENCE` steps without a new best.
    if matches!(
        termination,
        Termination::Converged {
            criterion: ConvergenceCriterion::Cost
                | ConvergenceCriterion::Step
                | ConvergenceCriterion::CostAndStep
        }
    ) && g_measure >= settings.gtol
    {
        let cost_ref = cost;
        let noise = POLISH_COST_RTOL * cost_ref;
        let mut cur_x = x.clone();
        let mut cur_r = factor_r.clone();
        let mut cur_qtf = qtf.clone();
        let mut best_gm = g_measure;
        let mut since_best = 0;
        let mut f_try = DVector::zeros(m);
        let mut jac_try = ev.new_jac();
        for _ in 0..POLISH_STEPS {
            if ev.nfev >= settings.max_evaluations || since_best >= POLISH_PATIENCE {
                break;
            }
            let Some(p) = gauss_newton_step(&cur_r, &cur_qtf, m) else {
                break;
            };
            let x_scaled = weighted_norm(&scale_inv, &cur_x);
            if weighted_norm(&scale_inv, &p) > POLISH_MAX_STEP * (x_scaled + eps) {
                break;
            }
            let x_try = &cur_x + &p;
            if !in_bounds_strict(&x_try, &lb, &ub) {
                break;
            }
            ev.nfev += 1;
            if !ev.jacobian(&x_try, Some(&mut f_try), &mut jac_try) {
                break;
            }
            let cost_try = 0.5 * f_try.norm_squared();
            if cost_try > cost_ref + noise {
                break;
            }
            let g_try = jac_try.tr_mul(&f_try);
            let norms_try = jac_try.col_norms();
            let (v_try, dv_try) = coleman_li(&x_try, &g_try, &lb, &ub);
            let gm_try = gradient_measure(&g_try, &norms_try, f_try.norm(), &v_try, &dv_try);
            let fr = jac_try.factor(&f_try);
            cur_r = fr.0;
            cur_qtf = fr.1;
            cur_x = x_try.clone();
            if gm_try < best_gm {
                best_gm = gm_try;
                since_best = 0;
                x = x_try;
                f.copy_from(&f_try);
                jac.copy_from(&jac_try);
                g = g_try;
                g_measure = gm_try;
                if gm_try < settings.gtol {
                    break;
                }
            } else {
                since_best += 1;
            }
        }
    }

    // Final bound states.
    let fnorm2 = f.norm_squared();
    let mut bound: Vec<BoundState> = (0..n_full).map(fixed_state).collect();
    for (k, &i) in free.iter().enumerate() {
        let (l, u, xi) = (lb[k], ub[k], x[k]);
        let tol = settings.active_rtol;
        let near = |dist: f64, b: f64| dist <= tol * b.abs().max(xi.abs());
        // Pushed against a bound: close to it, and the gradient points outwards with a cost
        // change left before reaching it that is negligible *and* the gradient itself is not
        // negligible (an interior optimum has g ≈ 0, which must not count as "at the bound").
        let g_significant = g[k].abs() * (u - l).abs().min(xi.abs().max(1.0))
            > tol.sqrt() * fnorm2.max(f64::MIN_POSITIVE);
        if l.is_finite() {
            let dist = xi - l;
            if near(dist, l) || (g[k] > 0.0 && g_significant && g[k] * dist <= tol * fnorm2) {
                bound[i] = BoundState::AtLower;
            }
        }
        if u.is_finite() && bound[i] == BoundState::Free {
            let dist = u - xi;
            if near(dist, u) || (g[k] < 0.0 && g_significant && -g[k] * dist <= tol * fnorm2) {
                bound[i] = BoundState::AtUpper;
            }
        }
    }
    ev.set_x(&x);
    let x_full = ev.x_full.clone();
    let chi2 = f.norm_squared();
    let unc = analyse(FinalState {
        x: x_full.clone(),
        names,
        jac_free: Some(&jac),
        free: &free,
        bound,
        chi2,
        m,
        rank_rtol: settings.rank_rtol,
        uncertainty: settings.uncertainty,
    });
    Ok(assemble(
        x_full,
        chi2,
        &ev,
        iterations,
        termination,
        g_measure,
        unc,
    ))
}

fn assemble<P: ?Sized>(
    x: Vec<f64>,
    chi2: f64,
    ev: &Evaluator<'_, P>,
    iterations: usize,
    termination: Termination,
    gradient_measure: f64,
    unc: super::report::Uncertainty,
) -> LmReport {
    LmReport {
        x,
        cost: 0.5 * chi2,
        chi2,
        nfev: ev.nfev,
        njev: ev.njev,
        n_failed_evaluations: ev.n_failed,
        iterations,
        termination,
        gradient_measure,
        params: unc.params,
        dof: unc.dof,
        sigma2: unc.sigma2,
        covariance: unc.covariance,
        correlation: unc.correlation,
        rank: unc.rank,
        condition_number: unc.condition_number,
        relative_singular_values: unc.relative_singular_values,
        unidentifiable: unc.unidentifiable,
    }
}
