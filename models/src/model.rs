//! The contract every physics model implements: parameter specs, geometry inputs, outputs,
//! and one evaluation kernel written over [`Real`] (so values and exact Jacobians share code).
//!
//! Units inside this crate are fixed: angles in **radians**, lengths and wavelengths in **nm**,
//! pigment contents in µg cm⁻², water and dry matter in g cm⁻². Unit strings exist only as
//! documentation in [`ParamSpec::unit`]; conversion from degrees happens at the API boundary.

use crate::dualn::Dual4;
use crate::scalar::{Dual, Real};
use std::fmt;

/// One model parameter: name, display symbol, unit, default and physical range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ParamSpec {
    /// snake_case key used in configs, the CLI and reports.
    pub name: &'static str,
    /// Community symbol for display (`Cab`, `σs`, …).
    pub symbol: &'static str,
    /// Unit, as text (`nm`, `µg cm⁻²`, `–` for dimensionless).
    pub unit: &'static str,
    /// Default value (used when a caller does not set the parameter).
    pub default: f64,
    /// Lower end of the physical range.
    pub min: f64,
    /// Upper end of the physical range.
    pub max: f64,
    /// `true` when `min` itself is excluded, as in (0, 2].
    pub min_open: bool,
    /// `true` when `max` itself is excluded.
    pub max_open: bool,
    /// Whether a fit gives this parameter one value per band by default (e.g. `k_l`).
    pub per_band: bool,
    /// One-line meaning.
    pub doc: &'static str,
}

impl ParamSpec {
    /// A closed-range scalar parameter.
    pub const fn new(
        name: &'static str,
        symbol: &'static str,
        unit: &'static str,
        default: f64,
        min: f64,
        max: f64,
        doc: &'static str,
    ) -> Self {
        Self {
            name,
            symbol,
            unit,
            default,
            min,
            max,
            min_open: false,
            max_open: false,
            per_band: false,
            doc,
        }
    }
    /// Exclude the lower end of the range.
    pub const fn open_min(mut self) -> Self {
        self.min_open = true;
        self
    }
    /// Exclude the upper end of the range.
    pub const fn open_max(mut self) -> Self {
        self.max_open = true;
        self
    }
    /// Mark as one value per band by default when fitting.
    pub const fn per_band(mut self) -> Self {
        self.per_band = true;
        self
    }
    /// Whether `v` lies in the physical range (NaN never does).
    pub fn contains(&self, v: f64) -> bool {
        let lo = if self.min_open {
            v > self.min
        } else {
            v >= self.min
        };
        let hi = if self.max_open {
            v < self.max
        } else {
            v <= self.max
        };
        lo && hi
    }
    /// The range in interval notation, e.g. `(0, 2]`.
    pub fn range_text(&self) -> String {
        format!(
            "{}{}, {}{}",
            if self.min_open { "(" } else { "[" },
            fmt_num(self.min),
            fmt_num(self.max),
            if self.max_open { ")" } else { "]" }
        )
    }
}

fn fmt_num(x: f64) -> String {
    if x == f64::INFINITY {
        "inf".into()
    } else if x == f64::NEG_INFINITY {
        "-inf".into()
    } else {
        format!("{x}")
    }
}

/// A geometry column a model reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Input {
    /// Illumination zenith θi.
    ThetaI,
    /// View zenith θr.
    ThetaR,
    /// Relative azimuth φ = φi − φr; 0 = backscatter, π = forward/specular half-plane.
    Phi,
    /// Wavelength λ (nm).
    Wavelength,
}

impl Input {
    /// The file/CLI column name (with its unit).
    pub const fn column(self) -> &'static str {
        match self {
            Input::ThetaI => "theta_i_deg",
            Input::ThetaR => "theta_r_deg",
            Input::Phi => "phi_deg",
            Input::Wavelength => "wavelength_nm",
        }
    }
    /// All inputs, in canonical column order.
    pub const ALL: [Input; 4] = [Input::ThetaI, Input::ThetaR, Input::Phi, Input::Wavelength];
}

/// One model output.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OutputSpec {
    /// Output name, as written in CSV/JSON.
    pub name: &'static str,
    /// Unit (`–`, `sr⁻¹`, `deg`, …).
    pub unit: &'static str,
    /// One-line meaning.
    pub doc: &'static str,
}

impl OutputSpec {
    /// Construct an output spec.
    pub const fn new(name: &'static str, unit: &'static str, doc: &'static str) -> Self {
        Self { name, unit, doc }
    }
}

/// One measurement geometry in internal units (radians, nm). Inputs a model does not read are
/// ignored.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Geometry {
    /// Illumination zenith θi (rad).
    pub theta_i: f64,
    /// View zenith θr (rad).
    pub theta_r: f64,
    /// Relative azimuth φ (rad); 0 = backscatter, π = forward.
    pub phi: f64,
    /// Wavelength λ (nm).
    pub wavelength_nm: f64,
}

impl Geometry {
    /// Build from degrees (the public convention) and nm.
    pub fn from_deg(theta_i_deg: f64, theta_r_deg: f64, phi_deg: f64, wavelength_nm: f64) -> Self {
        Self {
            theta_i: theta_i_deg.to_radians(),
            theta_r: theta_r_deg.to_radians(),
            phi: phi_deg.to_radians(),
            wavelength_nm,
        }
    }
}

/// Why a model refused to evaluate.
#[derive(Clone, Debug, PartialEq)]
#[non_exhaustive]
pub enum ModelError {
    /// A parameter value outside the model's physical range, or inconsistent with another.
    Parameter {
        /// Model id.
        model: &'static str,
        /// Parameter name.
        name: String,
        /// Offending value.
        value: f64,
        /// What is allowed and how to fix it.
        reason: String,
    },
    /// A geometry value the model cannot use (angle out of range, wavelength outside a table).
    Geometry {
        /// Model id.
        model: &'static str,
        /// Column name (`theta_i_deg`, `wavelength_nm`, …).
        field: &'static str,
        /// Offending value, in the column's unit.
        value: f64,
        /// What is allowed and how to fix it.
        reason: String,
    },
    /// Wrong number of parameters or buffer sizes: a programming error of the caller.
    Shape(String),
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ModelError::Parameter {
                model,
                name,
                value,
                reason,
            } => {
                write!(f, "model `{model}`: parameter `{name}` = {value}: {reason}")
            }
            ModelError::Geometry {
                model,
                field,
                value,
                reason,
            } => {
                write!(f, "model `{model}`: `{field}` = {value}: {reason}")
            }
            ModelError::Shape(s) => write!(f, "shape error: {s}"),
        }
    }
}

impl std::error::Error for ModelError {}

/// What a model can do, declared (a non-polarized model cannot be fitted to polarized data).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct Capabilities {
    /// Outputs depend on wavelength.
    pub spectral: bool,
    /// Outputs include s/p channels or Stokes Q/U.
    pub polarized: bool,
    /// Outputs depend on the angular geometry.
    pub angular: bool,
}

/// A physics model. Object-safe; every registered model implements it.
///
/// `eval` and `eval_dual` take the parameters in the order of [`Model::params`], already
/// checked against their ranges by [`Model::check_params`], and a batch of geometries; they write
/// `geoms.len() × outputs().len()` values, row-major (all outputs of geometry 0 first).
pub trait Model: Send + Sync {
    /// Stable snake_case id (`fresnel`, `prospect_d`, …).
    fn id(&self) -> &'static str;
    /// One line: what the model is.
    fn summary(&self) -> &'static str;
    /// Parameter specs, in evaluation order.
    fn params(&self) -> &'static [ParamSpec];
    /// Geometry columns the model reads.
    fn inputs(&self) -> &'static [Input];
    /// Outputs, in the order written.
    fn outputs(&self) -> &'static [OutputSpec];
    /// Declared capabilities.
    fn capabilities(&self) -> Capabilities;

    /// Check a parameter vector: every value inside its range. Models with cross-parameter
    /// constraints override and call [`check_ranges`] first.
    fn check_params(&self, p: &[f64]) -> Result<(), ModelError> {
        check_ranges(self.id(), self.params(), p)
    }
    /// Check one geometry (angles, wavelength inside a table). Default: finite, zenith angles in
    /// [0°, 90°], wavelength > 0 where read.
    fn check_geometry(&self, g: &Geometry) -> Result<(), ModelError> {
        check_geometry_default(self.id(), self.inputs(), g)
    }

    /// Evaluate in `f64`.
    fn eval(&self, p: &[f64], geoms: &[Geometry], out: &mut [f64]) -> Result<(), ModelError>;
    /// Evaluate in dual numbers (one directional derivative).
    fn eval_dual(&self, p: &[Dual], geoms: &[Geometry], out: &mut [Dual])
        -> Result<(), ModelError>;
    /// Evaluate with four directional derivatives at once ([`Dual4`]): a fit's Jacobian takes
    /// four columns per pass, the value and every shared intermediate computed once.
    ///
    /// The default makes one f64 pass for the values and one [`Model::eval_dual`] pass per
    /// direction that any parameter carries, so every model supports it with the same
    /// numbers; models written over [`Real`] override it with one pass ([`forward_eval!`]).
    fn eval_dual4(
        &self,
        p: &[Dual4],
        geoms: &[Geometry],
        out: &mut [Dual4],
    ) -> Result<(), ModelError> {
        eval_as_constants(self, p, geoms, out)?;
        let mut pd: Vec<Dual> = p.iter().map(|v| Dual::new(v.re, 0.0)).collect();
        let mut od = vec![Dual::default(); out.len()];
        for k in 0..4 {
            if p.iter().all(|v| v.eps[k] == 0.0) {
                continue;
            }
            for (d, v) in pd.iter_mut().zip(p) {
                d.eps = v.eps[k];
            }
            self.eval_dual(&pd, geoms, &mut od)?;
            for (o, d) in out.iter_mut().zip(&od) {
                o.eps[k] = d.eps;
            }
        }
        Ok(())
    }
}

/// `m` evaluated in f64 at the values of `p`, written to `out` as constants of `T`
/// (derivative parts 0): the values of a dual pass, or a part of a composite that no
/// parameter of the pass reaches.
///
/// # Errors
/// As [`Model::eval`].
pub fn eval_as_constants<T: Real>(
    m: &(impl Model + ?Sized),
    p: &[T],
    geoms: &[Geometry],
    out: &mut [T],
) -> Result<(), ModelError> {
    let pf: Vec<f64> = p.iter().map(|v| v.re()).collect();
    let mut of = vec![0.0; out.len()];
    m.eval(&pf, geoms, &mut of)?;
    for (o, v) in out.iter_mut().zip(of) {
        *o = T::cst(v);
    }
    Ok(())
}

/// Range check of a parameter vector against specs, naming the parameter, value, range and unit.
pub fn check_ranges(model: &'static str, specs: &[ParamSpec], p: &[f64]) -> Result<(), ModelError> {
    if p.len() != specs.len() {
        return Err(ModelError::Shape(format!(
            "model `{model}` takes {} parameters, got {}",
            specs.len(),
            p.len()
        )));
    }
    for (s, &v) in specs.iter().zip(p) {
        if !s.contains(v) {
            return Err(ModelError::Parameter {
                model,
                name: s.name.to_string(),
                value: v,
                reason: format!(
                    "outside the physical range {}{}; set a value inside it (default {})",
                    s.range_text(),
                    if s.unit == "–" {
                        String::new()
                    } else {
                        format!(" {}", s.unit)
                    },
                    s.default
                ),
            });
        }
    }
    Ok(())
}

/// Default geometry check: finite values, zenith angles in [0°, 90°], λ > 0.
pub fn check_geometry_default(
    model: &'static str,
    inputs: &[Input],
    g: &Geometry,
) -> Result<(), ModelError> {
    for &inp in inputs {
        let (v, ok, why) = match inp {
            Input::ThetaI => (
                g.theta_i.to_degrees(),
                (0.0..=std::f64::consts::FRAC_PI_2 + 1e-12).contains(&g.theta_i),
                "zenith angles lie in [0, 90] deg",
            ),
            Input::ThetaR => (
                g.theta_r.to_degrees(),
                (0.0..=std::f64::consts::FRAC_PI_2 + 1e-12).contains(&g.theta_r),
                "zenith angles lie in [0, 90] deg; a view on the other side of the normal is phi + 180",
            ),
            Input::Phi => (g.phi.to_degrees(), g.phi.is_finite(), "azimuth must be finite (deg)"),
            Input::Wavelength => (
                g.wavelength_nm,
                g.wavelength_nm.is_finite() && g.wavelength_nm > 0.0,
                "wavelength must be positive, in nm",
            ),
        };
        if !ok {
            return Err(ModelError::Geometry {
                model,
                field: inp.column(),
                value: v,
                reason: why.into(),
            });
        }
    }
    Ok(())
}

/// Values and the exact Jacobian of `model` at `p` (forward mode, one pass per parameter).
///
/// `values` gets `geoms.len() × n_out` entries; `jac` gets `values.len() × p.len()`, row-major:
/// `jac[row * p.len() + j] = ∂values[row] / ∂p[j]`.
pub fn eval_with_jacobian(
    model: &dyn Model,
    p: &[f64],
    geoms: &[Geometry],
    values: &mut [f64],
    jac: &mut [f64],
) -> Result<(), ModelError> {
    let np = p.len();
    let nrow = geoms.len() * model.outputs().len();
    if values.len() != nrow || jac.len() != nrow * np {
        return Err(ModelError::Shape(format!(
            "eval_with_jacobian: expected {nrow} values and {} Jacobian entries",
            nrow * np
        )));
    }
    model.eval(p, geoms, values)?;
    let mut pd: Vec<Dual> = p.iter().map(|&x| Dual::cst(x)).collect();
    let mut od = vec![Dual::default(); nrow];
    for j in 0..np {
        pd[j].eps = 1.0;
        model.eval_dual(&pd, geoms, &mut od)?;
        pd[j].eps = 0.0;
        for (r, o) in od.iter().enumerate() {
            jac[r * np + j] = o.eps;
        }
    }
    Ok(())
}

/// Central finite-difference Jacobian with relative step `h` (for checking analytic ones).
pub fn finite_difference_jacobian(
    model: &dyn Model,
    p: &[f64],
    geoms: &[Geometry],
    h: f64,
) -> Result<Vec<f64>, ModelError> {
    let np = p.len();
    let nrow = geoms.len() * model.outputs().len();
    let mut jac = vec![0.0; nrow * np];
    let mut plus = vec![0.0; nrow];
    let mut minus = vec![0.0; nrow];
    let mut q = p.to_vec();
    for j in 0..np {
        let step = h * p[j].abs().max(1e-3);
        q[j] = p[j] + step;
        model.eval(&q, geoms, &mut plus)?;
        q[j] = p[j] - step;
        model.eval(&q, geoms, &mut minus)?;
        q[j] = p[j];
        for r in 0..nrow {
            jac[r * np + j] = (plus[r] - minus[r]) / (2.0 * step);
        }
    }
    Ok(jac)
}

/// Implement [`Model::eval`], [`Model::eval_dual`] and [`Model::eval_dual4`] by forwarding to one generic method
/// `fn eval_t<T: Real>(&self, p: &[T], geoms: &[Geometry], out: &mut [T]) -> Result<(), ModelError>`.
#[macro_export]
macro_rules! forward_eval {
    () => {
        fn eval(
            &self,
            p: &[f64],
            geoms: &[$crate::model::Geometry],
            out: &mut [f64],
        ) -> Result<(), $crate::model::ModelError> {
            self.eval_t(p, geoms, out)
        }
        fn eval_dual(
            &self,
            p: &[$crate::scalar::Dual],
            geoms: &[$crate::model::Geometry],
            out: &mut [$crate::scalar::Dual],
        ) -> Result<(), $crate::model::ModelError> {
            self.eval_t(p, geoms, out)
        }
        fn eval_dual4(
            &self,
            p: &[$crate::dualn::Dual4],
            geoms: &[$crate::model::Geometry],
            out: &mut [$crate::dualn::Dual4],
        ) -> Result<(), $crate::model::ModelError> {
            self.eval_t(p, geoms, out)
        }
    };
}

/// Check `out.len() == geoms.len() * n_out` and `p.len() == n_param` (programming errors).
pub fn check_shapes<T>(
    model: &str,
    p: &[T],
    n_param: usize,
    geoms: &[Geometry],
    out: &[T],
    n_out: usize,
) -> Result<(), ModelError> {
    if p.len() != n_param {
        return Err(ModelError::Shape(format!(
            "model `{model}` takes {n_param} parameters, got {}",
            p.len()
        )));
    }
    if out.len() != geoms.len() * n_out {
        return Err(ModelError::Shape(format!(
            "model `{model}`: output buffer holds {}, need {} geometries × {n_out} outputs",
            out.len(),
            geoms.len()
        )));
    }
    Ok(())
}
