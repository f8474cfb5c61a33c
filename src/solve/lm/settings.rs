//! Solver settings, validated when built (no panics, no silently clamped values).

use serde::Serialize;

/// A rejected setting: names the setting, the value and what is allowed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SettingsError {
    /// A value outside its allowed range (negative tolerance, NaN, zero cap, …).
    #[error("setting `{name}` = {value}: {allowed}")]
    OutOfRange {
        /// Setting name, as in the `with_*` method.
        name: &'static str,
        /// Offending value.
        value: f64,
        /// What is allowed.
        allowed: &'static str,
    },
    /// `ftol`, `xtol` and `gtol` all below machine epsilon: no criterion could ever stop the
    /// solver except the evaluation cap.
    #[error(
        "ftol = {ftol}, xtol = {xtol}, gtol = {gtol}: at least one tolerance must be \
         ≥ machine epsilon (2.2e-16), otherwise only the evaluation cap can stop the solver"
    )]
    NoUsableTolerance {
        /// Relative cost tolerance.
        ftol: f64,
        /// Relative step tolerance.
        xtol: f64,
        /// Gradient (cosine) tolerance.
        gtol: f64,
    },
}

/// Geodesic acceleration (Transtrum & Sethna 2012, "Improvements to the Levenberg–Marquardt
/// algorithm for nonlinear least-squares minimization", arXiv:1201.5885): a second-order
/// correction `a` added to each trust-region step `v` as `v + a/2`, using a finite-difference
/// directional second derivative of the residuals (one extra residual evaluation per step).
/// Helps in long curved valleys; off by default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GeodesicSettings {
    /// Reject the correction when `2‖a‖/‖v‖` exceeds this (Transtrum's α, 0.75).
    pub max_ratio: f64,
    /// Relative finite-difference step `h` for the second directional derivative (0.1).
    pub fd_step: f64,
}

impl Default for GeodesicSettings {
    fn default() -> Self {
        GeodesicSettings {
            max_ratio: 0.75,
            fd_step: 0.1,
        }
    }
}

/// Settings of the bounded trust-region Levenberg–Marquardt solver.
///
/// Defaults are tight (relative tolerances 1e-15): MINPACK's 1e-8 defaults lose 2–3 digits on
/// NIST StRD. Build with [`LmSettings::default`] and the `with_*` methods, each of which
/// validates its value.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LmSettings {
    /// Stop when an accepted step reduces the cost by less than `ftol · cost` (with a
    /// reduction ratio above ¼).
    pub ftol: f64,
    /// Stop when the step norm is below `xtol · (xtol + ‖x‖)`.
    pub xtol: f64,
    /// Stop when the largest cosine between the residual vector and a Jacobian column
    /// (MINPACK's scale-free gradient test; for a component pushing against a bound, weighted
    /// by the relative cost change still possible before that bound) is below `gtol`.
    pub gtol: f64,
    /// Cap on residual evaluations (Jacobian evaluations are counted separately).
    pub max_evaluations: usize,
    /// Scale variables by the Jacobian column norms (Moré 1978), updated to the running
    /// maximum; makes the solver invariant to parameter units. On by default.
    pub jacobian_scaling: bool,
    /// Factor on the initial trust radius (1 = `‖x₀‖` in scaled units, as scipy `trf`).
    pub initial_radius_factor: f64,
    /// Optional geodesic acceleration.
    pub geodesic: Option<GeodesicSettings>,
    /// Singular values of the column-scaled Jacobian below `rank_rtol · s_max` count as zero:
    /// they define the rank, the pseudo-inverse, and the unidentifiable directions.
    pub rank_rtol: f64,
    /// A parameter is reported at a bound when its distance to it is below
    /// `active_rtol · max(|bound|, |x|)`, or when the gradient pushes into the bound and the
    /// first-order cost change left before reaching it is below `active_rtol · ‖r‖²`.
    pub active_rtol: f64,
    /// Compute the covariance, standard errors, rank and unidentifiable directions at the
    /// optimum (one SVD of the scaled Jacobian). Off for intermediate solves whose error bars
    /// are not reported; parameters then carry [`MissingStderr::NotRequested`](super::MissingStderr::NotRequested).
    /// On by default.
    pub uncertainty: bool,
}

impl Default for LmSettings {
    fn default() -> Self {
        LmSettings {
            ftol: 1e-15,
            xtol: 1e-15,
            gtol: 1e-15,
            max_evaluations: 10_000,
            jacobian_scaling: true,
            initial_radius_factor: 1.0,
            geodesic: None,
            rank_rtol: 1e-10,
            active_rtol: 1e-8,
            uncertainty: true,
        }
    }
}

fn check_tol(name: &'static str, v: f64) -> Result<f64, SettingsError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(SettingsError::OutOfRange {
            name,
            value: v,
            allowed: "must be finite and ≥ 0",
        })
    }
}

impl LmSettings {
    fn check_tolerances(self) -> Result<Self, SettingsError> {
        let eps = f64::EPSILON;
        if self.ftol < eps && self.xtol < eps && self.gtol < eps {
            return Err(SettingsError::NoUsableTolerance {
                ftol: self.ftol,
                xtol: self.xtol,
                gtol: self.gtol,
            });
        }
        Ok(self)
    }

    /// Relative cost tolerance (≥ 0; values below 2.2e-16 disable the criterion).
    pub fn with_ftol(mut self, ftol: f64) -> Result<Self, SettingsError> {
        self.ftol = check_tol("ftol", ftol)?;
        self.check_tolerances()
    }

    /// Relative step tolerance (≥ 0).
    pub fn with_xtol(mut self, xtol: f64) -> Result<Self, SettingsError> {
        self.xtol = check_tol("xtol", xtol)?;
        self.check_tolerances()
    }

    /// Gradient cosine tolerance (≥ 0).
    pub fn with_gtol(mut self, gtol: f64) -> Result<Self, SettingsError> {
        self.gtol = check_tol("gtol", gtol)?;
        self.check_tolerances()
    }

    /// Set `ftol`, `xtol` and `gtol` at once.
    pub fn with_tolerances(mut self, tol: f64) -> Result<Self, SettingsError> {
        let t = check_tol("tolerances", tol)?;
        self.ftol = t;
        self.xtol = t;
        self.gtol = t;
        self.check_tolerances()
    }

    /// Cap on residual evaluations (≥ 1).
    pub fn with_max_evaluations(mut self, n: usize) -> Result<Self, SettingsError> {
        if n == 0 {
            return Err(SettingsError::OutOfRange {
                name: "max_evaluations",
                value: 0.0,
                allowed: "must be ≥ 1",
            });
        }
        self.max_evaluations = n;
        Ok(self)
    }

    /// Jacobian column scaling on or off.
    pub fn with_jacobian_scaling(mut self, on: bool) -> Result<Self, SettingsError> {
        self.jacobian_scaling = on;
        Ok(self)
    }

    /// Factor on the initial trust radius (finite, > 0).
    pub fn with_initial_radius_factor(mut self, f: f64) -> Result<Self, SettingsError> {
        if !(f.is_finite() && f > 0.0) {
            return Err(SettingsError::OutOfRange {
                name: "initial_radius_factor",
                value: f,
                allowed: "must be finite and > 0",
            });
        }
        self.initial_radius_factor = f;
        Ok(self)
    }

    /// Geodesic acceleration on (with the given settings) or off (`None`).
    pub fn with_geodesic(mut self, g: Option<GeodesicSettings>) -> Result<Self, SettingsError> {
        if let Some(g) = g {
            if !(g.max_ratio.is_finite() && g.max_ratio > 0.0) {
                return Err(SettingsError::OutOfRange {
                    name: "geodesic.max_ratio",
                    value: g.max_ratio,
                    allowed: "must be finite and > 0 (0.75 is usual)",
                });
            }
            if !(g.fd_step.is_finite() && g.fd_step > 0.0 && g.fd_step <= 1.0) {
                return Err(SettingsError::OutOfRange {
                    name: "geodesic.fd_step",
                    value: g.fd_step,
                    allowed: "must be in (0, 1] (0.1 is usual)",
                });
            }
        }
        self.geodesic = g;
        Ok(self)
    }

    /// Relative singular-value cut-off for rank and pseudo-inverse (in `[0, 1)`).
    pub fn with_rank_rtol(mut self, r: f64) -> Result<Self, SettingsError> {
        if !(r.is_finite() && (0.0..1.0).contains(&r)) {
            return Err(SettingsError::OutOfRange {
                name: "rank_rtol",
                value: r,
                allowed: "must be in [0, 1)",
            });
        }
        self.rank_rtol = r;
        Ok(self)
    }

    /// Relative tolerance for reporting a parameter at a bound (in `[0, 1)`).
    pub fn with_active_rtol(mut self, r: f64) -> Result<Self, SettingsError> {
        if !(r.is_finite() && (0.0..1.0).contains(&r)) {
            return Err(SettingsError::OutOfRange {
                name: "active_rtol",
                value: r,
                allowed: "must be in [0, 1)",
            });
        }
        self.active_rtol = r;
        Ok(self)
    }
}
