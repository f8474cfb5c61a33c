//! The least-squares problem the solver sees, its evaluation errors, and box bounds.
//!
//! The solver never sees a concrete model: it sees residuals `r(x) ∈ ℝᵐ` and their Jacobian
//! `J = ∂r/∂x ∈ ℝᵐˣⁿ` through [`LeastSquaresProblem`], and minimises the cost `½‖r(x)‖²`
//! subject to `lower ≤ x ≤ upper` ([`Bounds`]).

use serde::Serialize;

/// Why one evaluation of residuals or Jacobian did not produce usable numbers.
///
/// An evaluation failure is a *value*: the solver treats a failed trial point as a rejected
/// step (it shrinks the trust region and tries a shorter step); only a failure at the start
/// point ends the solve, as [`Termination::EvaluationFailed`](super::Termination).
#[derive(Debug, Clone, PartialEq, Serialize, thiserror::Error)]
pub enum EvalError {
    /// The model refused the parameters (outside its domain, e.g. a negative thickness).
    #[error("model refused the parameters: {0}")]
    Refused(String),
    /// A residual or Jacobian entry came out NaN or infinite.
    #[error("non-finite {what} at index {index} (value {value})")]
    NonFinite {
        /// `"residual"` or `"jacobian"`.
        what: &'static str,
        /// Flat index of the first offending entry (row-major for the Jacobian).
        index: usize,
        /// The offending value.
        value: f64,
    },
    /// The problem wrote buffers of the wrong length: a programming error in the problem.
    #[error("shape mismatch: {0}")]
    Shape(String),
}

impl From<crate::models::ModelError> for EvalError {
    fn from(e: crate::models::ModelError) -> Self {
        match e {
            crate::models::ModelError::Shape(s) => EvalError::Shape(s),
            other => EvalError::Refused(other.to_string()),
        }
    }
}

/// A nonlinear least-squares problem: minimise `½ Σᵢ rᵢ(x)²`.
///
/// Implementations must be `Sync` so that multi-start runs can share one problem across
/// threads. Buffers are allocated by the caller with the lengths the problem declares.
pub trait LeastSquaresProblem: Sync {
    /// Number of parameters `n` (length of `x`).
    fn n_params(&self) -> usize;

    /// Number of residuals `m`.
    fn n_residuals(&self) -> usize;

    /// Residuals at `x` into `r` (length `m`).
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError>;

    /// Residuals into `r` (length `m`) and the Jacobian `∂rᵢ/∂xⱼ` into `jac`, row-major
    /// `m × n` (`jac[i * n + j]`).
    fn jacobian(&self, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> Result<(), EvalError>;

    /// [`LeastSquaresProblem::jacobian`] with the Jacobian column-major (`jac[j * m + i]`),
    /// the layout the solver factors. Problems that can write it directly override this and
    /// [`LeastSquaresProblem::writes_col_major`]; the default writes row-major into a
    /// temporary and transposes ([`jacobian_transposed`]). A non-finite entry is reported with
    /// its row-major index, as by `jacobian`.
    fn jacobian_col_major(
        &self,
        x: &[f64],
        r: &mut [f64],
        jac: &mut [f64],
    ) -> Result<(), EvalError> {
        jacobian_transposed(self, x, r, jac)
    }

    /// True when [`LeastSquaresProblem::jacobian_col_major`] writes the matrix directly (no
    /// row-major temporary): the solver then asks for it instead of transposing a row-major
    /// Jacobian in its own reused buffer. The default is `false`.
    fn writes_col_major(&self) -> bool {
        false
    }

    /// True when [`LeastSquaresProblem::jacobian`] (and its column-major and sparse forms)
    /// fills the same residuals as [`LeastSquaresProblem::residuals`] (to rounding) at the cost
    /// of a few residual evaluations (dual numbers, analytic derivatives): the solver then
    /// evaluates both at the first trial point of an iteration, so an accepted step costs one
    /// pass instead of a residual pass plus a Jacobian pass (a rejected one wastes the
    /// Jacobian). Where the residuals agree bit for bit the iterates are the same either way.
    /// The default is `false` (a finite-difference Jacobian costs `n` residual evaluations,
    /// too much to risk on a step that may be rejected).
    fn speculative_jacobian(&self) -> bool {
        false
    }

    /// Name of parameter `i`, used in reports (unidentifiable directions, tables).
    /// The default is `x0`, `x1`, ….
    fn param_name(&self, i: usize) -> String {
        format!("x{i}")
    }

    /// The Jacobian's sparsity pattern, for problems whose rows each depend on a few of the
    /// parameters (per-band fits: a row sees its band's parameters and the shared ones). When
    /// given (and sparse enough, see [`JacobianPattern::is_sparse`]) the solver asks for
    /// [`LeastSquaresProblem::jacobian_sparse`] instead of the dense Jacobian and keeps every
    /// product, norm and factorisation in O(nonzeros). The default is `None` (dense).
    fn jacobian_pattern(&self) -> Option<JacobianPattern> {
        None
    }

    /// Residuals into `r` and the Jacobian entries of [`LeastSquaresProblem::jacobian_pattern`]
    /// into `vals` (row by row, in the pattern's order; entries outside the pattern must be
    /// zero). Called only when a pattern is given.
    fn jacobian_sparse(&self, x: &[f64], r: &mut [f64], vals: &mut [f64]) -> Result<(), EvalError> {
        let _ = (x, r, vals);
        Err(EvalError::Shape(
            "jacobian_sparse called on a problem without a Jacobian pattern".into(),
        ))
    }
}

/// Which Jacobian entries can be nonzero, as compressed rows: row `i`'s columns are
/// `cols[start[i]..start[i + 1]]`, strictly ascending, each `< n_params`.
#[derive(Debug, Clone, PartialEq)]
pub struct JacobianPattern {
    /// Row starts into `cols` (length `m + 1`, `start[0] = 0`).
    pub start: Vec<usize>,
    /// Column indices.
    pub cols: Vec<usize>,
}

impl JacobianPattern {
    /// Number of structural nonzeros.
    pub fn nnz(&self) -> usize {
        self.cols.len()
    }

    /// True when the pattern is worth using for an `m × n` Jacobian: at most a quarter of the
    /// entries can be nonzero (denser Jacobians are handled faster as dense matrices).
    pub fn is_sparse(&self, m: usize, n: usize) -> bool {
        4 * self.nnz() <= m * n
    }

    /// Check the shape against `m` rows and `n` columns (a programming error in the problem
    /// otherwise).
    pub(crate) fn validate(&self, m: usize, n: usize) -> Result<(), EvalError> {
        let bad = |what: String| Err(EvalError::Shape(format!("Jacobian pattern: {what}")));
        if self.start.len() != m + 1 || self.start[0] != 0 || self.start[m] != self.cols.len() {
            return bad(format!(
                "{} row starts for {m} rows and {} entries",
                self.start.len(),
                self.cols.len()
            ));
        }
        for i in 0..m {
            let (lo, hi) = (self.start[i], self.start[i + 1]);
            if lo > hi {
                return bad(format!("row {i} starts after it ends"));
            }
            let row = &self.cols[lo..hi];
            if row.iter().any(|&c| c >= n) || row.windows(2).any(|w| w[0] >= w[1]) {
                return bad(format!(
                    "row {i} has columns {row:?} (need strictly ascending, < {n})"
                ));
            }
        }
        Ok(())
    }
}

/// Box bounds `lower[i] ≤ x[i] ≤ upper[i]`; `±∞` means unbounded on that side and
/// `lower[i] == upper[i]` fixes parameter `i` (it is not varied and gets no standard error).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Bounds {
    /// Lower bounds (`-∞` allowed).
    pub lower: Vec<f64>,
    /// Upper bounds (`+∞` allowed).
    pub upper: Vec<f64>,
}

impl Bounds {
    /// No bounds on any of `n` parameters.
    pub fn unbounded(n: usize) -> Self {
        Bounds {
            lower: vec![f64::NEG_INFINITY; n],
            upper: vec![f64::INFINITY; n],
        }
    }

    /// Bounds from two vectors (validated when a solve starts).
    pub fn new(lower: Vec<f64>, upper: Vec<f64>) -> Self {
        Bounds { lower, upper }
    }

    /// Number of parameters these bounds describe (length of `lower`).
    pub fn len(&self) -> usize {
        self.lower.len()
    }

    /// True when the bounds describe no parameters.
    pub fn is_empty(&self) -> bool {
        self.lower.is_empty()
    }

    /// True when every bound is infinite.
    pub fn is_unbounded(&self) -> bool {
        self.lower.iter().all(|l| *l == f64::NEG_INFINITY)
            && self.upper.iter().all(|u| *u == f64::INFINITY)
    }
}

/// [`LeastSquaresProblem::jacobian_col_major`] through the row-major
/// [`LeastSquaresProblem::jacobian`] and a transpose (the trait's default).
///
/// # Errors
/// As [`LeastSquaresProblem::jacobian`]; a `jac` whose length is not m·n.
pub fn jacobian_transposed<P: LeastSquaresProblem + ?Sized>(
    p: &P,
    x: &[f64],
    r: &mut [f64],
    jac: &mut [f64],
) -> Result<(), EvalError> {
    let (m, n) = (r.len(), p.n_params());
    if jac.len() != m * n {
        return Err(EvalError::Shape(format!(
            "jacobian_col_major: buffer {} for {m} × {n}",
            jac.len()
        )));
    }
    let mut rows = vec![0.0; m * n];
    p.jacobian(x, r, &mut rows)?;
    for (i, row) in rows.chunks_exact(n.max(1)).enumerate().take(m) {
        for (j, &v) in row.iter().enumerate() {
            jac[j * m + i] = v;
        }
    }
    Ok(())
}

/// The error for the first non-finite entry, in row-major order, of the column-major `m × n`
/// Jacobian `jac` (`jac[j·m + i]`), with its row-major index `i·n + j` as
/// [`LeastSquaresProblem::jacobian`] reports it; `None` when every entry is finite.
pub fn non_finite_jacobian_col_major(jac: &[f64], m: usize, n: usize) -> Option<EvalError> {
    first_non_finite(jac)?;
    (0..m)
        .flat_map(|i| (0..n).map(move |j| (i, j)))
        .find(|&(i, j)| !jac[j * m + i].is_finite())
        .map(|(i, j)| EvalError::NonFinite {
            what: "jacobian",
            index: i * n + j,
            value: jac[j * m + i],
        })
}

/// Index of the first non-finite entry of `v`, if any. The common all-finite case is one
/// branch-free (vectorised) pass; the position is searched only when something is wrong.
pub fn first_non_finite(v: &[f64]) -> Option<usize> {
    // A value is ±∞ or NaN exactly when its exponent bits are all set; an integer OR over
    // the flags vectorises (a floating-point sum would not: it may not be reordered).
    const EXP: u64 = 0x7ff0_0000_0000_0000;
    let any = v
        .iter()
        .fold(0u64, |acc, x| acc | u64::from(x.to_bits() & EXP == EXP));
    if any == 0 {
        None
    } else {
        v.iter().position(|x| !x.is_finite())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// rᵢ = x₀ + i·x₁ + [i odd]·c·x₁²/2 over four rows; the Jacobian row-major only (the
    /// default column-major path transposes it); `c` may be made non-finite.
    struct Small {
        c: f64,
    }
    impl LeastSquaresProblem for Small {
        fn n_params(&self) -> usize {
            2
        }
        fn n_residuals(&self) -> usize {
            4
        }
        fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
            for (i, ri) in r.iter_mut().enumerate() {
                let odd = (i % 2) as f64;
                *ri = x[0] + i as f64 * x[1] + odd * self.c * x[1] * x[1] * 0.5;
            }
            Ok(())
        }
        fn jacobian(&self, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> Result<(), EvalError> {
            self.residuals(x, r)?;
            for i in 0..4 {
                jac[i * 2] = 1.0;
                jac[i * 2 + 1] = i as f64 + if i % 2 == 1 { self.c * x[1] } else { 0.0 };
            }
            Ok(())
        }
    }

    #[test]
    fn lm_default_column_major_jacobian_is_the_transpose_with_row_major_error_index() {
        let (x, mut r, mut rows) = ([0.5, 2.0], [0.0; 4], [0.0; 8]);
        let p = Small { c: 3.0 };
        p.jacobian(&x, &mut r, &mut rows).unwrap();
        let (mut rc, mut cols) = ([0.0; 4], [0.0; 8]);
        p.jacobian_col_major(&x, &mut rc, &mut cols).unwrap();
        assert!(!p.writes_col_major());
        assert_eq!(rc, r);
        for i in 0..4 {
            for j in 0..2 {
                assert_eq!(cols[j * 4 + i], rows[i * 2 + j]);
            }
        }
        assert!(non_finite_jacobian_col_major(&cols, 4, 2).is_none());
        // A wrong buffer length is a shape error, not a panic.
        assert!(matches!(
            p.jacobian_col_major(&x, &mut rc, &mut [0.0; 7]),
            Err(EvalError::Shape(_))
        ));
        // Non-finite entries in column 1 of rows 1 and 3 only: the first in row-major order
        // is (1, 1), index 3, as the row-major scan reports it.
        let p = Small { c: f64::INFINITY };
        p.jacobian(&x, &mut r, &mut rows).unwrap();
        p.jacobian_col_major(&x, &mut rc, &mut cols).unwrap();
        assert_eq!(first_non_finite(&rows), Some(3));
        match non_finite_jacobian_col_major(&cols, 4, 2) {
            Some(EvalError::NonFinite { what, index, value }) => {
                assert_eq!((what, index), ("jacobian", 3));
                assert_eq!(value.to_bits(), rows[index].to_bits());
            }
            other => panic!("expected a non-finite Jacobian entry, got {other:?}"),
        }
    }

    #[test]
    fn lm_first_non_finite_finds_the_first_bad_entry() {
        let mut v = vec![1.0; 37];
        assert_eq!(first_non_finite(&v), None);
        assert_eq!(first_non_finite(&[]), None);
        v[20] = f64::INFINITY;
        v[30] = f64::NAN;
        assert_eq!(first_non_finite(&v), Some(20));
        v[3] = f64::NEG_INFINITY;
        assert_eq!(first_non_finite(&v), Some(3));
        // Huge finite values whose sum would overflow are still finite.
        assert_eq!(first_non_finite(&[f64::MAX; 20]), None);
    }
}
