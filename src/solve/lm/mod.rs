//! # Bounded nonlinear least squares
//!
//! Minimise `½‖r(x)‖²` subject to box bounds `lower ≤ x ≤ upper` with a trust-region
//! Levenberg–Marquardt method that handles bounds by Coleman–Li scaling and reflective steps
//! (the trust-region-reflective method of Branch, Coleman & Li 1999, the algorithm of scipy's
//! `least_squares(method="trf")`), with Jacobian column scaling, tight relative tolerances,
//! optional geodesic acceleration, and failed evaluations treated as rejected steps.
//!
//! Why our own solver and not the `levenberg-marquardt` crate (a MINPACK port): it has no
//! bounds and, like every MINPACK-family LM measured for issue 4 (scipy `lm`, lmfit, Ceres),
//! stalls on the BoxBOD plateau from NIST start 1; the trust-region-reflective method is the
//! one that reached 54/54 on NIST StRD there.
//!
//! - [`solve`]: one local solve → [`LmReport`] (optimum, [`Termination`], standard errors with
//!   reasons when missing, covariance, correlation, rank/condition number of the scaled
//!   Jacobian, unidentifiable parameter combinations, bound flags).
//! - [`multi_start`]: seeded Latin-hypercube starts over the bounds, solved in parallel
//!   (rayon), clustered into distinct minima with how often each was reached.
//! - [`nist`]: the 27 NIST StRD nonlinear regression problems (embedded), the log-relative-
//!   error scoring and the validation table.
//!
//! ```
//! use cuticle::solve::lm::{solve, Bounds, EvalError, LeastSquaresProblem, LmSettings};
//!
//! /// Fit y = a·exp(−b·t) to three points.
//! struct Decay;
//! impl LeastSquaresProblem for Decay {
//!     fn n_params(&self) -> usize { 2 }
//!     fn n_residuals(&self) -> usize { 3 }
//!     fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
//!         for (i, (t, y)) in [(0.0, 2.0), (1.0, 1.2), (2.0, 0.7)].iter().enumerate() {
//!             r[i] = x[0] * (-x[1] * t).exp() - y;
//!         }
//!         Ok(())
//!     }
//!     fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
//!         self.residuals(x, r)?;
//!         for (i, t) in [0.0f64, 1.0, 2.0].iter().enumerate() {
//!             let e = (-x[1] * t).exp();
//!             j[2 * i] = e;
//!             j[2 * i + 1] = -x[0] * t * e;
//!         }
//!         Ok(())
//!     }
//! }
//!
//! let report = solve(&Decay, &[1.0, 0.1], &Bounds::unbounded(2), &LmSettings::default())
//!     .expect("valid inputs");
//! assert!(report.termination.is_success());
//! assert!((report.x[1] - 0.5200).abs() < 1e-4); // scipy curve_fit: 0.520026
//! let se_b = report.params[1].stderr.expect("dof = 1");
//! assert!((se_b - 0.008021).abs() < 1e-5); // scipy curve_fit: 0.00802071
//! ```

mod jac;
mod multistart;
pub mod nist;
mod problem;
mod qr;
mod report;
mod settings;
mod subproblem;
mod trf;

#[cfg(test)]
mod tests;

pub use multistart::{
    multi_start, DistinctMinimum, MultiStartReport, MultiStartSettings, StartRun,
};
pub use problem::{
    first_non_finite, jacobian_transposed, non_finite_jacobian_col_major, Bounds, EvalError,
    JacobianPattern, LeastSquaresProblem,
};
pub use report::{
    BoundState, ConvergenceCriterion, DirectionTerm, LmReport, MissingStderr, ParamEstimate,
    Termination, UnidentifiableDirection,
};
pub use settings::{GeodesicSettings, LmSettings, SettingsError};
pub use trf::{solve, LmError};
