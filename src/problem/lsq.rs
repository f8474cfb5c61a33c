//! [`FitProblem`] as the least-squares problem the LM solver sees.

use super::FitProblem;
use crate::solve::lm::{EvalError, JacobianPattern, LeastSquaresProblem};

/// The first non-finite entry of `v` as the LM's `NonFinite` error (`what`: "residual" or
/// "jacobian"; `index` into `v`).
pub(super) fn check_finite(what: &'static str, v: &[f64]) -> Result<(), EvalError> {
    match crate::solve::lm::first_non_finite(v) {
        Some(index) => Err(EvalError::NonFinite {
            what,
            index,
            value: v[index],
        }),
        None => Ok(()),
    }
}

impl LeastSquaresProblem for FitProblem {
    fn n_params(&self) -> usize {
        self.n_free()
    }
    fn n_residuals(&self) -> usize {
        FitProblem::n_residuals(self)
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        FitProblem::residuals(self, x, r)?;
        check_finite("residual", r)
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], jac: &mut [f64]) -> Result<(), EvalError> {
        self.residuals_jacobian(x, r, jac)?;
        check_finite("residual", r)?;
        check_finite("jacobian", jac)
    }
    fn jacobian_col_major(
        &self,
        x: &[f64],
        r: &mut [f64],
        jac: &mut [f64],
    ) -> Result<(), EvalError> {
        self.residuals_jacobian_col_major(x, r, jac)?;
        check_finite("residual", r)?;
        match crate::solve::lm::non_finite_jacobian_col_major(jac, r.len(), self.n_free()) {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
    fn writes_col_major(&self) -> bool {
        true
    }
    /// Dual-number passes carry the residuals as their real parts (equal to the f64 pass's to
    /// rounding, bit for bit for most models: test `fit_problem_jacobian_residuals_are_the_
    /// residuals`); the Jacobian of the 6-band `leaf_mirror` cross-check fit costs 3 residual
    /// passes.
    fn speculative_jacobian(&self) -> bool {
        true
    }
    fn param_name(&self, i: usize) -> String {
        self.names()[i].clone()
    }
    fn jacobian_pattern(&self) -> Option<JacobianPattern> {
        let p = FitProblem::jacobian_pattern(self);
        p.is_sparse(self.n_residuals(), self.n_free())
            .then(|| p.clone())
    }
    fn jacobian_sparse(&self, x: &[f64], r: &mut [f64], vals: &mut [f64]) -> Result<(), EvalError> {
        self.residuals_jacobian_sparse(x, r, vals)?;
        check_finite("residual", r)?;
        check_finite("jacobian", vals)
    }
}
