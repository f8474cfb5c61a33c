//! PROSPECT-D inversion of one leaf: measured directional-hemispherical reflectance and
//! transmittance spectra → N, Cab, Car, Anth, EWT (Cw), LMA (Cm) with standard errors
//! (SPEC §9), by the project's bounded trust-region Levenberg–Marquardt ([`crate::solve::lm`]).
//!
//! # Problem
//!
//! Given measured `R(λᵢ)` at `n_R` bands and `T(λⱼ)` at `n_T` bands (any subset of 400–2500 nm,
//! restricted to a window `[lo, hi]`), find the free PROSPECT-D parameters `θ` minimising the
//! merit of SPEC §9 (Féret & de Boissieu 2024, R package `prospect`):
//!
//! `F(θ) = RMSE_R(θ) + RMSE_T(θ)`, `RMSE_R = √(Σᵢ (R_model − R)²/n_R)` (likewise T).
//!
//! `F` is not a sum of squares of fixed residuals, but `F²` is one with weights that follow
//! `θ` ([`Merit::RmseSum`]): with `d_R = R_model − R`, `ρ_c = RMSE_c` and
//! `α_c = √(F/(n_c ρ_c))`, `Σ α_R² d_R² + Σ α_T² d_T² = F(ρ_R + ρ_T) = F²` exactly. So one
//! bounded LM solve of the residuals `α_c(θ) d_c(θ)` minimises the merit itself, with the exact
//! Jacobian `α_c J_c + d_c ∇α_cᵀ`, `∇α_c = (α_c/2)(∇F/F − ∇ρ_c/ρ_c)`, `∇ρ_c = J_cᵀd_c/(n_c ρ_c)`
//! (a rank-one term per set; tested against central differences). To keep the weights finite
//! at an exact fit, `ρ_c` is taken as `√(ρ_c² + δ²)` with `δ = 10⁻⁹` and two residuals
//! `δ√n_c α_c` complete the identity (a change of ~1e−14 relative on a real leaf). At the
//! optimum the fixed-weight sum of squares `Σ w_R²(R_model − R)² + Σ w_T²(T_model − T)²`,
//! `w_c² = 1/(n_c ρ_c)`, is stationary too (compare the gradients); one solve of it from there
//! (usually stopped at its first gradient test) gives the report's χ² and standard errors, as
//! before. [`Merit::LeastSquares`] is the plain sum of squares (the maximum-likelihood
//! estimate for equal white noise on R and T, e.g. simulated leaves).
//!
//! # Free parameters and windows (the `prospect` package convention, SPEC §9)
//!
//! [`FreeSet::for_window`] picks them from the window: the pigments (Cab, Car, Anth) are free
//! when the window reaches below 800 nm (where they absorb), water and dry matter (Cw, Cm)
//! when it reaches above 800 nm; N is always free (R and T together determine it). Cbrown is
//! held at 0 (the ANGERS leaves are green) and α at 40°. Held values: pigments 0 outside their
//! range, Cw = Cm = 0.01 g cm⁻² (the package's values) on a pigment-only window. So the full
//! range frees N, Cab, Car, Anth, Cw, Cm; 700–720 nm (Cab) and 520–560 nm (Car) free N, Cab,
//! Car, Anth; 1700–2400 nm (EWT, LMA) frees N, Cw, Cm. Any subset of
//! `n, cab, car, anth, cbrown, cw, cm` may be given instead ([`InvertOptions::free`]).
//! Bounds are the model's ranges (N ∈ [1, 4], Cab ∈ [0, 200] µg cm⁻², …, see
//! [`prospect_d::PARAMS`]).
//!
//! # Jacobian in one pass
//!
//! Per band, R and T depend on the parameters only through the absorption
//! `K = Σ C_c k_c(λ)/N` and the pile size `m = N − 1` (α fixed). One forward-mode pass with a
//! two-direction dual number ([`DualN<2>`]) through `τ(K)`, the plate, the pile and the leaf
//! combination ([`prospect_d::layer_transmission`], [`prospect_d::plate`],
//! [`prospect_d::pile`]) gives `R, T, ∂/∂K, ∂/∂m`, and then exactly
//! `∂R/∂C_c = ∂R/∂K · k_c/N`, `∂R/∂N = ∂R/∂m − ∂R/∂K · K/N` for every parameter at once
//! (tested against central finite differences). When the window holds many integer-nm bands,
//! Jacobians take the vectorized full-spectrum pass with the same two partials
//! ([`prospect_d::spectrum_grad`]) and residual-only evaluations the full-spectrum fast path
//! [`prospect_d::spectrum`]; otherwise the staged chunks above and [`prospect_d::leaf_rt`] per
//! band.
//!
//! # Start values
//!
//! [`Start::Auto`] (default) starts from the package defaults (N = 1.5, Cab = 40, Car = 10,
//! Anth = 0.1 µg cm⁻², Cw = Cm = 0.01 g cm⁻²) improved by a cheap linear step: at N = 1.5
//! each of ~60 bands spread over the window has its absorption `K` read off the measured
//! transmittance (monotone in K: a few Newton steps per band), and `N·K(λ) = Σ C_c k_c(λ)` is
//! then a linear least-squares problem in the free contents (solved with the fixed ones
//! moved to the left, negative solutions clipped to the package defaults' bounds). Failure of
//! that step (too few bands, singular system) falls back to the defaults; it never fails the
//! inversion. [`Start::Given`] uses [`InvertOptions::values`] as they are.
//!
//! # Uncertainty
//!
//! Standard errors are the LM's linearised ones at the optimum, `σ̂²(JᵀWJ)⁻¹` with
//! `σ̂² = χ²_w/dof` from the final weighted solve: they treat the residuals as independent noise
//! of one (weighted) level. PROSPECT misfits of real leaves are spectrally correlated model
//! error, so on measured spectra these errors are a lower bound (far below the RMSE against
//! the measured contents); on simulated leaves with white noise they are the right size
//! (tested). A parameter at a bound or fixed has no standard error; the report says why.

pub mod angers;
pub mod angers_posterior;
#[cfg(test)]
mod tests;

pub use cuticle_models::DualN;

use crate::models::prospect_d::{
    self, band, layer_transmission, leaf_rt, pile, plate, tav, Band, ProspectParams, N_BANDS,
    PARAMS,
};
use crate::models::{ModelError, Real};
use crate::solve::lm::{
    solve, BoundState, Bounds, EvalError, LeastSquaresProblem, LmError, LmReport, LmSettings,
    MissingStderr, Termination,
};
use serde::Serialize;
use std::time::Instant;

/// Index of N in [`prospect_d::PARAMS`] order (`n, cab, car, anth, cbrown, cw, cm, alpha_deg`).
pub const IDX_N: usize = 0;
/// Index of Cab.
pub const IDX_CAB: usize = 1;
/// Index of Car.
pub const IDX_CAR: usize = 2;
/// Index of Anth.
pub const IDX_ANTH: usize = 3;
/// Index of Cbrown.
pub const IDX_CBROWN: usize = 4;
/// Index of Cw (EWT).
pub const IDX_CW: usize = 5;
/// Index of Cm (LMA).
pub const IDX_CM: usize = 6;
/// Index of α.
pub const IDX_ALPHA: usize = 7;

/// Windows with at least this many bands start with a coarse stage.
const COARSE_MIN_BANDS: usize = 400;
/// Bands of the coarse stage (about).
const COARSE_BANDS: usize = 100;
/// LM tolerances of the coarse stage.
const COARSE_TOL: f64 = 1e-6;
/// Gradient tolerance of the coarse stage.
const COARSE_GTOL: f64 = 1e-4;
/// Windows with at least this many integer-nm bands evaluate residuals through the full
/// 2101-band fast path (cheaper than per-band evaluation beyond about a third of the table).
const SPECTRUM_PATH_MIN_BANDS: usize = 700;
/// Measured values outside `[-MEASURED_SLACK, 1 + MEASURED_SLACK]` are refused (noise may put a
/// measurement slightly outside [0, 1]; far outside means percent or a wrong column).
const MEASURED_SLACK: f64 = 0.05;
/// The pigment / water–dry-matter boundary of [`FreeSet::for_window`] (nm).
const PIGMENT_EDGE_NM: f64 = 800.0;

/// Which PROSPECT-D parameters vary, in [`prospect_d::PARAMS`] order without α
/// (`n, cab, car, anth, cbrown, cw, cm`; α is always held).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct FreeSet(pub [bool; 7]);

impl FreeSet {
    /// The convention of the module doc for a window `[lo, hi]` nm: N always; Cab, Car, Anth
    /// when `lo < 800`; Cw, Cm when `hi > 800`.
    pub fn for_window(lo_nm: f64, hi_nm: f64) -> Self {
        let pig = lo_nm < PIGMENT_EDGE_NM;
        let wat = hi_nm > PIGMENT_EDGE_NM;
        FreeSet([true, pig, pig, pig, false, wat, wat])
    }

    /// From parameter names (`n, cab, car, anth, cbrown, cw, cm`).
    ///
    /// # Errors
    /// [`InversionError::Option`] for an unknown name, `alpha_deg`, or an empty list.
    pub fn from_names<S: AsRef<str>>(names: &[S]) -> Result<Self, InversionError> {
        let mut f = [false; 7];
        for s in names {
            let s = s.as_ref().trim();
            match PARAMS[..IDX_ALPHA].iter().position(|p| p.name == s) {
                Some(i) => f[i] = true,
                None => {
                    return Err(InversionError::Option(format!(
                        "free parameter `{s}`: choose among n, cab, car, anth, cbrown, cw, cm \
                         (alpha_deg is held)"
                    )))
                }
            }
        }
        if !f.iter().any(|&b| b) {
            return Err(InversionError::Option(
                "the free-parameter list is empty: name at least one of n, cab, car, anth, \
                 cbrown, cw, cm"
                    .into(),
            ));
        }
        Ok(FreeSet(f))
    }

    /// The free indices, in [`prospect_d::PARAMS`] order.
    pub fn indices(&self) -> Vec<usize> {
        (0..7).filter(|&i| self.0[i]).collect()
    }

    /// Names of the free parameters.
    pub fn names(&self) -> Vec<&'static str> {
        self.indices().into_iter().map(|i| PARAMS[i].name).collect()
    }
}

/// The merit the inversion minimises (module doc).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Default)]
pub enum Merit {
    /// `RMSE_R + RMSE_T`, the SPEC §9 / `prospect` package merit (default).
    #[default]
    RmseSum,
    /// `Σ (R_model − R)² + Σ (T_model − T)²`.
    LeastSquares,
}

/// Where the solve starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Default)]
pub enum Start {
    /// Package defaults improved by the linear absorption step (module doc).
    #[default]
    Auto,
    /// [`InvertOptions::values`] as given.
    Given,
}

/// Measured spectra of one leaf: `(wavelength nm, value)` pairs, each list in any order.
/// Either list may be empty (then N is determined by one of R and T only, less well).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LeafSpectra {
    /// Directional-hemispherical reflectance, fractions in [0, 1].
    pub reflectance: Vec<(f64, f64)>,
    /// Directional-hemispherical transmittance, fractions in [0, 1].
    pub transmittance: Vec<(f64, f64)>,
}

/// How to invert.
#[derive(Clone, Debug, PartialEq)]
pub struct InvertOptions {
    /// Bands used, `[lo, hi]` nm inclusive.
    pub window_nm: (f64, f64),
    /// Free parameters; `None`: [`FreeSet::for_window`].
    pub free: Option<FreeSet>,
    /// Values of the held parameters and, with [`Start::Given`], start values of the free
    /// ones. `None`: the window convention of the module doc (package defaults).
    pub values: Option<ProspectParams>,
    /// Start strategy.
    pub start: Start,
    /// Merit.
    pub merit: Merit,
    /// Solver settings (default: [`default_settings`], which resolve the contents far
    /// below their uncertainty).
    pub settings: LmSettings,
}

impl Default for InvertOptions {
    fn default() -> Self {
        Self::window(400.0, 2500.0)
    }
}

impl InvertOptions {
    /// The defaults on a window `[lo, hi]` nm.
    pub fn window(lo_nm: f64, hi_nm: f64) -> Self {
        InvertOptions {
            window_nm: (lo_nm, hi_nm),
            free: None,
            values: None,
            start: Start::Auto,
            merit: Merit::RmseSum,
            settings: default_settings(),
        }
    }
}

/// The inversion's default LM settings: ftol = xtol = 1e-8, gtol = 1e-5 (tightening them to
/// 1e-12/1e-10 changes no ANGERS RMSE in its fourth digit and costs 1.7× the time).
pub fn default_settings() -> LmSettings {
    LmSettings {
        ftol: 1e-8,
        xtol: 1e-8,
        gtol: 1e-5,
        max_evaluations: 400,
        ..LmSettings::default()
    }
}

/// Held and start values for a free set (module doc): package defaults; pigments 0 when not
/// free; Cw = Cm = 0.01 g cm⁻²; Cbrown 0; α = 40°.
pub fn convention_values(free: &FreeSet) -> ProspectParams {
    let pig = |i: usize, v: f64| if free.0[i] { v } else { 0.0 };
    ProspectParams {
        n: 1.5,
        cab: pig(IDX_CAB, 40.0),
        car: pig(IDX_CAR, 10.0),
        anth: pig(IDX_ANTH, 0.1),
        cbrown: 0.0,
        cw: 0.01,
        cm: 0.01,
        alpha_deg: 40.0,
    }
}

/// Inversion set-up errors (runtime outcomes such as non-convergence are not errors: they are
/// in [`InversionReport::termination`]).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum InversionError {
    /// A measured value that cannot be a reflectance or transmittance.
    #[error("{what} at {wavelength_nm} nm = {value}: {reason}")]
    BadValue {
        /// `"reflectance"` or `"transmittance"`.
        what: &'static str,
        /// Wavelength (nm).
        wavelength_nm: f64,
        /// The value.
        value: f64,
        /// Why and the fix.
        reason: String,
    },
    /// A wavelength outside the table or not finite, or given twice.
    #[error("{what}: wavelength {wavelength_nm} nm: {reason}")]
    BadWavelength {
        /// `"reflectance"` or `"transmittance"`.
        what: &'static str,
        /// Wavelength (nm).
        wavelength_nm: f64,
        /// Why and the fix.
        reason: String,
    },
    /// No measured band inside the window.
    #[error(
        "no measured band in the window {lo_nm}–{hi_nm} nm (the data cover {data}); \
         choose a window inside the data"
    )]
    EmptyWindow {
        /// Window start (nm).
        lo_nm: f64,
        /// Window end (nm).
        hi_nm: f64,
        /// The data's range, in words.
        data: String,
    },
    /// An invalid option (window, free list, values).
    #[error("{0}")]
    Option(String),
    /// A held or start value outside its range.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// The solver refused to start.
    #[error("solver: {0}")]
    Solver(#[from] LmError),
}

/// One parameter of the result.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FittedParam {
    /// Name (`n`, `cab`, …).
    pub name: &'static str,
    /// Unit.
    pub unit: &'static str,
    /// Value at the optimum (the held value for a held parameter).
    pub value: f64,
    /// Varied?
    pub free: bool,
    /// Standard error, when meaningful.
    pub stderr: Option<f64>,
    /// Why `stderr` is missing (`fixed`, `at lower bound`, `singular`, …).
    pub stderr_missing: Option<&'static str>,
}

/// The result of one leaf's inversion.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct InversionReport {
    /// Window used, nm.
    pub window_nm: [f64; 2],
    /// Reflectance bands used.
    pub n_reflectance: usize,
    /// Transmittance bands used.
    pub n_transmittance: usize,
    /// All eight PROSPECT-D parameters, [`prospect_d::PARAMS`] order.
    pub params: Vec<FittedParam>,
    /// Merit minimised.
    pub merit_kind: Merit,
    /// `RMSE_R + RMSE_T` at the optimum (the missing one counts 0).
    pub merit: f64,
    /// RMSE of the reflectance fit (`None` without reflectance bands).
    pub rmse_r: Option<f64>,
    /// RMSE of the transmittance fit.
    pub rmse_t: Option<f64>,
    /// Weighted χ² of the final solve.
    pub chi2: f64,
    /// Degrees of freedom of the final solve.
    pub dof: i64,
    /// How the final solve ended.
    pub termination: Termination,
    /// `termination` is a convergence (of every solve of the inversion, coarse stage included).
    pub converged: bool,
    /// Solves made, coarse stage included (module doc).
    pub solves: usize,
    /// Solves of the coarse stage (on every k-th band).
    pub coarse_solves: usize,
    /// Residual evaluations over all solves (the start step's included).
    pub nfev: usize,
    /// Jacobian evaluations over all solves.
    pub njev: usize,
    /// LM iterations over all solves.
    pub iterations: usize,
    /// Start values of the free parameters ([`prospect_d::PARAMS`] order, all eight).
    pub start: [f64; 8],
    /// Wall time of the inversion, s (one thread).
    pub time_s: f64,
}

impl InversionReport {
    /// The parameter named `name`.
    pub fn param(&self, name: &str) -> Option<&FittedParam> {
        self.params.iter().find(|p| p.name == name)
    }

    /// Value of `name` (`None` for an unknown name).
    pub fn value(&self, name: &str) -> Option<f64> {
        self.param(name).map(|p| p.value)
    }

    /// Standard error of `name`.
    pub fn stderr(&self, name: &str) -> Option<f64> {
        self.param(name).and_then(|p| p.stderr)
    }

    /// The fitted values as PROSPECT-D parameters.
    pub fn values(&self) -> ProspectParams {
        let v: Vec<f64> = self.params.iter().map(|p| p.value).collect();
        ProspectParams::from_slice(&v).unwrap_or_default()
    }
}

/// Termination in a few words.
pub fn termination_text(t: &Termination) -> String {
    match t {
        Termination::Converged { criterion } => format!("converged ({criterion:?})"),
        Termination::MaxEvaluations => "evaluation cap reached".into(),
        Termination::NoImprovement => "no improvement".into(),
        Termination::EvaluationFailed(m) => format!("evaluation failed: {m}"),
    }
}

// ---------------------------------------------------------------------------------------------
// Per-band kernel.
// ---------------------------------------------------------------------------------------------

/// `[R, T, ∂R/∂K, ∂T/∂K, ∂R/∂m, ∂T/∂m]` in one band at absorption `k`, pile size `m = N − 1`
/// and top-face transmittance `talf` (SPEC §9), by one [`DualN<2>`] pass.
#[inline]
pub fn band_rt_grad(b: &Band, talf: f64, k: f64, m: f64) -> [f64; 6] {
    type D = DualN<2>;
    let kd = D::var(k, 0);
    let md = D::var(m, 1);
    let tau = layer_transmission(kd);
    let pl = plate(b, D::cst(talf), tau);
    let (rs, ts) = pile(pl.r, pl.t, pl.eps, md, k == 0.0);
    let inv = (-(rs * pl.r) + 1.0).recip();
    let r = pl.ra + pl.ta * pl.t * rs * inv;
    let t = pl.ta * ts * inv;
    [r.re, t.re, r.eps[0], t.eps[0], r.eps[1], t.eps[1]]
}

/// `K = Σ C_c k_c / N` as [`prospect_d`] forms it (same operation order).
#[inline]
fn absorption(k: &[f64; 6], p: &[f64; 8]) -> f64 {
    (p[1] * k[0] + p[2] * k[1] + p[3] * k[2] + p[4] * k[3] + p[5] * k[4] + p[6] * k[5])
        * p[0].recip()
}

/// `tav(α, nr)` as [`prospect_d::leaf_rt`] takes it (table values at 40° and 90°).
fn top_transmittance(b: &Band, alpha_deg: f64) -> f64 {
    if alpha_deg == 40.0 {
        b.talf40
    } else if alpha_deg == 90.0 {
        b.t12
    } else {
        tav(alpha_deg.to_radians(), b.nr)
    }
}

/// R, T (interleaved in `vals`) and their derivatives along the `free` parameters (row-major
/// `bands × free` in `dr`, `dt`) at the full parameter vector `p`.
fn jacobian_bands(
    consts: &[Band],
    talf: &[f64],
    p: &[f64; 8],
    free: &[usize],
    vals: &mut [f64],
    dr: &mut [f64],
    dt: &mut [f64],
) {
    let nf = free.len();
    let inv_n = p[IDX_N].recip();
    let mut g = [[0.0; 6]; CHUNK];
    let mut kk = [0.0; CHUNK];
    for (c, (bc, tc)) in consts.chunks(CHUNK).zip(talf.chunks(CHUNK)).enumerate() {
        let start = c * CHUNK;
        grad_chunk(bc, tc, p, &mut kk, &mut g);
        for (i, b) in bc.iter().enumerate() {
            let k = start + i;
            let gi = &g[i];
            vals[2 * k] = gi[0];
            vals[2 * k + 1] = gi[1];
            for (j, &pi) in free.iter().enumerate() {
                let (dk, dm) = if pi == IDX_N {
                    (-kk[i] * inv_n, 1.0)
                } else {
                    (b.k[pi - 1] * inv_n, 0.0)
                };
                dr[k * nf + j] = gi[2] * dk + gi[4] * dm;
                dt[k * nf + j] = gi[3] * dk + gi[5] * dm;
            }
        }
    }
}

/// Bands per chunk of [`grad_chunk`].
const CHUNK: usize = 64;
/// Below this plate absorptance the pile takes the series form ([`prospect_d::pile`]).
const PILE_SERIES_BELOW: f64 = 1e-3;

/// [`band_rt_grad`] over a chunk of at most [`CHUNK`] bands (absorption `K` into `kk`),
/// staged like [`prospect_d::spectrum`]: each stage is a short loop over the chunk, with the
/// derivatives of the SPEC §9 chain written out (∂/∂τ through the plate, the Stokes pile and
/// the leaf combination; ∂/∂m through `x = b^{−m}`), so independent bands overlap in the CPU.
/// The rare cases of the pile (K = 0, t = 0, ε < 1e−3, D = 0, overflow of b) are redone by
/// [`band_rt_grad`]. Agrees with it to rounding (tested).
fn grad_chunk(
    bands: &[Band],
    talf: &[f64],
    p: &[f64; 8],
    kk: &mut [f64; CHUNK],
    g: &mut [[f64; 6]; CHUNK],
) {
    let len = bands.len().min(CHUNK);
    let m = p[IDX_N] - 1.0;
    // K, τ and dτ/dK = −2E₂(K).
    let mut tau = [0.0; CHUNK];
    let mut dtau = [0.0; CHUNK];
    for i in 0..len {
        let k = absorption(&bands[i].k, p);
        kk[i] = k;
        if k > 0.0 {
            let e3 = prospect_d_e3(k);
            tau[i] = 2.0 * e3;
            // E₂ = (e^{−K} − 2E₃)/K (A&S 5.1.14); below K = 1e−3 the subtraction would cost
            // more than 1e−13 relative, so E₂ is evaluated there.
            dtau[i] = if k >= 1e-3 {
                -2.0 * ((-k).exp() - 2.0 * e3) / k
            } else {
                -2.0 * prospect_d_e2(k)
            };
        } else {
            tau[i] = 1.0;
            dtau[i] = -2.0;
        }
    }
    // Plate and its τ-derivatives.
    let mut pl = [[0.0; 10]; CHUNK];
    for i in 0..len {
        let b = &bands[i];
        let (t12, t21, r12, r21) = (b.t12, b.t21, b.r12, b.r21);
        let ta_ = talf[i];
        let tu = tau[i];
        let rt = tu * r21;
        let d2 = rt + 1.0;
        let om = 1.0 - rt;
        let inv = (om * d2).recip();
        let tau_inv = tu * inv;
        let ta = ta_ * tau_inv * t21;
        let ra = -ta_ + 1.0 + rt * ta;
        let t = tau_inv * (t12 * t21);
        let r = rt * t + r12;
        let eps = (-tu + 1.0) * t12 * d2 * inv;
        let dti = (1.0 + rt * rt) * inv * inv;
        let dta = ta_ * t21 * dti;
        let dra = r21 * ta + rt * dta;
        let dt = t12 * t21 * dti;
        let dr = r21 * t + rt * dt;
        let deps = -t12 * t21 / (om * om);
        pl[i] = [ra, ta, r, t, eps, dra, dta, dr, dt, deps];
    }
    // Pile (SPEC form): a − 1, b − 1 with τ-derivatives.
    let mut ab = [[0.0; 4]; CHUNK];
    let mut lb = [0.0; CHUNK];
    let mut bad = [false; CHUNK];
    for i in 0..len {
        let [_, _, r, t, eps, _, _, dr, dt, deps] = pl[i];
        let (s1, s2, s3) = (r + t + 1.0, r - t + 1.0, t - r + 1.0);
        let (ds1, ds2, ds3) = (dr + dt, dr - dt, dt - dr);
        let q = s1 * s2 * s3;
        let d2 = q * eps;
        let dd2 = (ds1 * s2 * s3 + s1 * ds2 * s3 + s1 * s2 * ds3) * eps + q * deps;
        let d = if d2 > 0.0 { d2.sqrt() } else { 0.0 };
        let dd = 0.5 * dd2 / d;
        let w = (r * t * 4.0).recip();
        let am1 = (eps * s3 + d) * (t * 2.0) * w;
        let bm1 = (eps * s2 + d) * (r * 2.0) * w;
        let dam1 = (deps * s3 + eps * ds3 + dd - 2.0 * am1 * dr) * (t * 2.0) * w;
        let dbm1 = (deps * s2 + eps * ds2 + dd - 2.0 * bm1 * dt) * (r * 2.0) * w;
        ab[i] = [am1, bm1, dam1, dbm1];
        bad[i] = kk[i] == 0.0 || t == 0.0 || eps < PILE_SERIES_BELOW || d2 <= 0.0;
        lb[i] = (bm1 + 1.0).ln();
    }
    let mut xs = [0.0; CHUNK];
    for i in 0..len {
        xs[i] = (-(m * lb[i])).exp();
    }
    // Fraction, leaf combination, derivatives.
    for i in 0..len {
        let [ra, ta, r, t, _, dra, dta, dr, dt, _] = pl[i];
        let [am1, bm1, dam1, dbm1] = ab[i];
        let x = xs[i];
        let bb = bm1 + 1.0;
        if bad[i] || !bb.is_finite() || !x.is_finite() {
            g[i] = band_rt_grad(&bands[i], talf[i], kk[i], m);
            continue;
        }
        let dx = -m * x * dbm1 / bb;
        let xm = -lb[i] * x;
        let a = am1 + 1.0;
        let omx = 1.0 - x;
        let nr = a * omx * (x + 1.0);
        let nt = x * am1 * (a + 1.0);
        let den = (am1 + omx) * (a + x);
        let dnr = dam1 * omx * (x + 1.0) - 2.0 * a * x * dx;
        let dnt = dx * am1 * (a + 1.0) + x * dam1 * (a + 1.0) + x * am1 * dam1;
        let dden = (dam1 - dx) * (a + x) + (am1 + omx) * (dam1 + dx);
        let nr_m = -2.0 * a * x * xm;
        let nt_m = xm * am1 * (a + 1.0);
        let den_m = -2.0 * x * xm;
        let q = den - r * nr;
        let inv = q.recip();
        let tnr = ta * t * nr;
        let tnt = ta * nt;
        let refl = ra + tnr * inv;
        let trans = tnt * inv;
        let dq = dden - dr * nr - r * dnr;
        let d_refl = dra + inv * ((dta * t * nr + ta * dt * nr + ta * t * dnr) - tnr * inv * dq);
        let d_trans = inv * ((dta * nt + ta * dnt) - tnt * inv * dq);
        let q_m = den_m - r * nr_m;
        let refl_m = inv * (ta * t * nr_m - tnr * inv * q_m);
        let trans_m = inv * (ta * nt_m - tnt * inv * q_m);
        let dk = dtau[i];
        g[i] = [refl, trans, d_refl * dk, d_trans * dk, refl_m, trans_m];
    }
}

/// `E₃(K)` as [`prospect_d::layer_transmission`] takes it.
#[inline]
fn prospect_d_e3(k: f64) -> f64 {
    crate::models::special::expint::e3_fast(k)
}

/// `E₂(K)`, for `dτ/dK = −2E₂(K)`.
#[inline]
fn prospect_d_e2(k: f64) -> f64 {
    crate::models::special::expint::expn_fast(2, k)
}

/// [`jacobian_bands`] band by band through [`band_rt_grad`] (the reference for the staged
/// chain in tests).
#[cfg(test)]
fn jacobian_bands_dual(
    consts: &[Band],
    talf: &[f64],
    p: &[f64; 8],
    free: &[usize],
    vals: &mut [f64],
    dr: &mut [f64],
    dt: &mut [f64],
) {
    let nf = free.len();
    let m = p[IDX_N] - 1.0;
    let inv_n = p[IDX_N].recip();
    for (k, (b, &ta)) in consts.iter().zip(talf).enumerate() {
        let kk = absorption(&b.k, p);
        let g = band_rt_grad(b, ta, kk, m);
        vals[2 * k] = g[0];
        vals[2 * k + 1] = g[1];
        for (j, &i) in free.iter().enumerate() {
            let (dk, dm) = if i == IDX_N {
                (-kk * inv_n, 1.0)
            } else {
                (b.k[i - 1] * inv_n, 0.0)
            };
            dr[k * nf + j] = g[2] * dk + g[4] * dm;
            dt[k * nf + j] = g[3] * dk + g[5] * dm;
        }
    }
}

/// Model spectra and their exact derivatives along the free parameters
/// ([`rt_jacobian`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RtJacobian {
    /// Free parameter names, the column order of `dr` and `dt`.
    pub free: Vec<&'static str>,
    /// Reflectance per wavelength.
    pub r: Vec<f64>,
    /// Transmittance per wavelength.
    pub t: Vec<f64>,
    /// `∂R/∂θ_j`, row-major `wavelengths × free`.
    pub dr: Vec<f64>,
    /// `∂T/∂θ_j`, row-major `wavelengths × free`.
    pub dt: Vec<f64>,
}

/// PROSPECT-D R and T at `wavelengths_nm` with their derivatives along the parameters of
/// `free`, by the one-pass method of the module doc (what the inversion's Jacobian uses).
///
/// # Errors
/// [`InversionError::Model`] for parameters outside their ranges or a wavelength outside
/// 400–2500 nm.
pub fn rt_jacobian(
    p: &ProspectParams,
    free: &FreeSet,
    wavelengths_nm: &[f64],
) -> Result<RtJacobian, InversionError> {
    p.validate()?;
    let consts = wavelengths_nm
        .iter()
        .map(|&w| band(w))
        .collect::<Result<Vec<Band>, ModelError>>()?;
    let talf: Vec<f64> = consts
        .iter()
        .map(|b| top_transmittance(b, p.alpha_deg))
        .collect();
    let idx = free.indices();
    let (nb, nf) = (consts.len(), idx.len());
    let mut vals = vec![0.0; 2 * nb];
    let mut dr = vec![0.0; nb * nf];
    let mut dt = vec![0.0; nb * nf];
    jacobian_bands(
        &consts,
        &talf,
        &p.to_array(),
        &idx,
        &mut vals,
        &mut dr,
        &mut dt,
    );
    Ok(RtJacobian {
        free: free.names(),
        r: vals.iter().step_by(2).copied().collect(),
        t: vals.iter().skip(1).step_by(2).copied().collect(),
        dr,
        dt,
    })
}

// ---------------------------------------------------------------------------------------------
// The least-squares problem.
// ---------------------------------------------------------------------------------------------

/// The bands of one inversion and the measurements on them.
struct Bands {
    /// Optical constants per band (union of the R and T wavelengths, ascending).
    consts: Vec<Band>,
    /// Table row per band when every wavelength is an integer nm (fast path possible).
    rows: Option<Vec<usize>>,
    /// `tav(α, nr)` per band.
    talf: Vec<f64>,
    /// `(band position, measured R)`.
    r_obs: Vec<(usize, f64)>,
    /// `(band position, measured T)`.
    t_obs: Vec<(usize, f64)>,
    /// Per band: `(residual row, measured R)` when R is measured there.
    r_row: Vec<Option<(usize, f64)>>,
    /// Per band: `(residual row, measured T)` (rows after the R rows).
    t_row: Vec<Option<(usize, f64)>>,
}

impl Bands {
    fn new(
        consts: Vec<Band>,
        rows: Option<Vec<usize>>,
        talf: Vec<f64>,
        r_obs: Vec<(usize, f64)>,
        t_obs: Vec<(usize, f64)>,
    ) -> Bands {
        let nb = consts.len();
        let mut r_row = vec![None; nb];
        let mut t_row = vec![None; nb];
        for (row, &(k, y)) in r_obs.iter().enumerate() {
            r_row[k] = Some((row, y));
        }
        for (q, &(k, y)) in t_obs.iter().enumerate() {
            t_row[k] = Some((r_obs.len() + q, y));
        }
        Bands {
            consts,
            rows,
            talf,
            r_obs,
            t_obs,
            r_row,
            t_row,
        }
    }

    fn len(&self) -> usize {
        self.consts.len()
    }

    /// Every `k`-th band (and the measurements on them), evaluated band by band.
    fn every(&self, k: usize) -> Bands {
        let k = k.max(1);
        let keep = |i: usize| i % k == 0;
        let sub = |obs: &[(usize, f64)]| -> Vec<(usize, f64)> {
            obs.iter()
                .filter(|(i, _)| keep(*i))
                .map(|&(i, v)| (i / k, v))
                .collect()
        };
        Bands::new(
            self.consts.iter().step_by(k).copied().collect(),
            None,
            self.talf.iter().step_by(k).copied().collect(),
            sub(&self.r_obs),
            sub(&self.t_obs),
        )
    }

    /// Model R and T at every band for the full parameter vector `p`.
    fn model(&self, p: &[f64; 8], r: &mut [f64], t: &mut [f64]) -> Result<(), EvalError> {
        match &self.rows {
            Some(rows) if rows.len() >= SPECTRUM_PATH_MIN_BANDS => {
                let pp = ProspectParams::from_slice(p)?;
                let mut rf = vec![0.0; N_BANDS];
                let mut tf = vec![0.0; N_BANDS];
                prospect_d::spectrum(&pp, &mut rf, &mut tf)?;
                for (k, &row) in rows.iter().enumerate() {
                    r[k] = rf[row];
                    t[k] = tf[row];
                }
            }
            _ => {
                for (k, b) in self.consts.iter().enumerate() {
                    (r[k], t[k]) = leaf_rt(b, p);
                }
            }
        }
        Ok(())
    }
}

struct LeafProblem<'a> {
    bands: &'a Bands,
    /// Free indices into the full parameter vector.
    free: &'a [usize],
    /// Full parameter vector (held values; free ones overwritten per evaluation).
    base: [f64; 8],
    /// Residual weights of R and T (fixed-weight form; ignored when `merit` is set).
    w: [f64; 2],
    /// Minimise `RMSE_R + RMSE_T` itself (the sum-of-squares form of the module doc, with
    /// weights that follow `x`), instead of the fixed-weight sum of squares. Needs both R and
    /// T bands.
    merit: bool,
}

/// Regularisation `δ` of the merit form (module doc), in reflectance units: the RMSEs enter
/// as `ρ̂ = √(Σd²/n + δ²)`, which keeps the weights finite at an exact fit and changes the
/// merit of a real leaf (RMSE ~ 1e−2) by ~1e−14 relative.
const MERIT_DELTA: f64 = 1e-9;

/// The merit form at raw residual sums of squares `s = [S_R, S_T]` on `n = [n_R, n_T]`
/// bands: `ρ̂_c = √(S_c/n_c + δ²)`, `F̂ = ρ̂_R + ρ̂_T` and the weights `α_c = √(F̂/(n_c ρ̂_c))`,
/// returned as `(ρ̂, F̂, α)`. With them `Σ α_R² d_R² + Σ α_T² d_T² + Σ_c n_c α_c² δ² = F̂²`.
fn merit_weights(s: [f64; 2], n: [usize; 2]) -> ([f64; 2], f64, [f64; 2]) {
    let rho = [0, 1].map(|c| (s[c] / n[c] as f64 + MERIT_DELTA * MERIT_DELTA).sqrt());
    let f = rho[0] + rho[1];
    let alpha = [0, 1].map(|c| (f / (n[c] as f64 * rho[c])).sqrt());
    (rho, f, alpha)
}

/// The merit form's residuals from the raw ones: `res` holds `d = model − measured` in its
/// R rows (`0..n_R`) and T rows on entry; they are scaled by `α_c`, and the two δ rows after
/// them are written (`δ√n_c α_c`). With `jac` (row-major, `nf` columns, `∂d/∂θ` on entry) the
/// exact Jacobian too: with `g_c = J_cᵀd_c`, `∇ρ̂_c = g_c/(n_c ρ̂_c)`, `∇F̂ = ∇ρ̂_R + ∇ρ̂_T`,
/// `∇α_c = (α_c/2)(∇F̂/F̂ − ∇ρ̂_c/ρ̂_c)`, row `i` of set `c` becomes `α_c J_i + d_i ∇α_cᵀ` and
/// the δ row of `c` is `δ√n_c ∇α_cᵀ`.
fn merit_rows(res: &mut [f64], jac: Option<&mut [f64]>, n: [usize; 2], nf: usize) {
    let ranges = [0..n[0], n[0]..n[0] + n[1]];
    let mut s = [0.0; 2];
    for c in 0..2 {
        s[c] = res[ranges[c].clone()].iter().map(|d| d * d).sum();
    }
    let (rho, f, alpha) = merit_weights(s, n);
    let sq = [0, 1].map(|c| MERIT_DELTA * (n[c] as f64).sqrt());
    let Some(jac) = jac else {
        for c in 0..2 {
            res[ranges[c].clone()]
                .iter_mut()
                .for_each(|d| *d *= alpha[c]);
            res[n[0] + n[1] + c] = alpha[c] * sq[c];
        }
        return;
    };
    let mut g = [[0.0; 8]; 2];
    for c in 0..2 {
        for row in ranges[c].clone() {
            let d = res[row];
            for (gj, &jj) in g[c].iter_mut().zip(&jac[row * nf..(row + 1) * nf]) {
                *gj += jj * d;
            }
        }
    }
    let drho = [0, 1].map(|c| g[c].map(|gj| gj / (n[c] as f64 * rho[c])));
    let dalpha = [0, 1].map(|c| {
        let mut da = [0.0; 8];
        for (j, v) in da.iter_mut().enumerate().take(nf) {
            *v = 0.5 * alpha[c] * ((drho[0][j] + drho[1][j]) / f - drho[c][j] / rho[c]);
        }
        da
    });
    for c in 0..2 {
        for row in ranges[c].clone() {
            let d = res[row];
            res[row] = alpha[c] * d;
            for (jj, &da) in jac[row * nf..(row + 1) * nf].iter_mut().zip(&dalpha[c]) {
                *jj = alpha[c] * *jj + d * da;
            }
        }
        let row = n[0] + n[1] + c;
        res[row] = alpha[c] * sq[c];
        for (jj, &da) in jac[row * nf..(row + 1) * nf].iter_mut().zip(&dalpha[c]) {
            *jj = sq[c] * da;
        }
    }
}

impl LeastSquaresProblem for LeafProblem<'_> {
    fn n_params(&self) -> usize {
        self.free.len()
    }
    fn n_residuals(&self) -> usize {
        self.bands.r_obs.len() + self.bands.t_obs.len() + if self.merit { 2 } else { 0 }
    }
    fn param_name(&self, i: usize) -> String {
        self.free
            .get(i)
            .map_or_else(|| format!("x{i}"), |&k| PARAMS[k].name.to_string())
    }
    fn residuals(&self, x: &[f64], res: &mut [f64]) -> Result<(), EvalError> {
        let p = self.full(x);
        let nb = self.bands.len();
        let mut r = vec![0.0; nb];
        let mut t = vec![0.0; nb];
        self.bands.model(&p, &mut r, &mut t)?;
        let nr = self.bands.r_obs.len();
        let nt = self.bands.t_obs.len();
        let w = if self.merit { [1.0, 1.0] } else { self.w };
        for (o, &(k, y)) in res.iter_mut().zip(&self.bands.r_obs) {
            *o = w[0] * (r[k] - y);
        }
        for (o, &(k, y)) in res[nr..].iter_mut().zip(&self.bands.t_obs) {
            *o = w[1] * (t[k] - y);
        }
        if self.merit {
            merit_rows(res, None, [nr, nt], 0);
        }
        Ok(())
    }
    /// The Jacobian pass computes R and T with their derivatives (the same values as
    /// [`Bands::model`] to rounding: test `leaf_problem_jacobian_residuals_are_the_residuals`)
    /// in one pass over the bands, so the solver may take it at a trial point (one-leaf inversion
    /// 1.71 → 1.56 ms with it).
    fn speculative_jacobian(&self) -> bool {
        true
    }
    fn jacobian(&self, x: &[f64], res: &mut [f64], jac: &mut [f64]) -> Result<(), EvalError> {
        self.jacobian_rows(x, res, jac)?;
        if self.merit {
            let n = [self.bands.r_obs.len(), self.bands.t_obs.len()];
            merit_rows(res, Some(jac), n, self.free.len());
        }
        Ok(())
    }
}

impl LeafProblem<'_> {
    /// The full parameter vector at free values `x`.
    fn full(&self, x: &[f64]) -> [f64; 8] {
        let mut p = self.base;
        for (&i, &v) in self.free.iter().zip(x) {
            p[i] = v;
        }
        p
    }

    /// Residual rows and their Jacobian, weighted by `w` (raw, weight 1, in merit mode).
    /// Windows of many whole-nm bands take the full-spectrum path with derivatives
    /// ([`prospect_d::spectrum_grad`], vectorized); others go chunk by chunk through
    /// [`grad_chunk`] on their own bands.
    fn jacobian_rows(&self, x: &[f64], res: &mut [f64], jac: &mut [f64]) -> Result<(), EvalError> {
        let p = self.full(x);
        let nf = self.free.len();
        let inv_n = p[IDX_N].recip();
        let b = self.bands;
        let w = if self.merit { [1.0, 1.0] } else { self.w };
        // Band k's R residual is row r_row[k], its T residual row t_row[k] (if measured).
        let mut write =
            |row: usize, val: f64, y: f64, w: f64, dval: [f64; 2], bk: &Band, kb: f64| {
                res[row] = w * (val - y);
                let jr = &mut jac[row * nf..(row + 1) * nf];
                for (o, &pi) in jr.iter_mut().zip(self.free) {
                    let d = if pi == IDX_N {
                        dval[0] * (-kb * inv_n) + dval[1]
                    } else {
                        dval[0] * (bk.k[pi - 1] * inv_n)
                    };
                    *o = w * d;
                }
            };
        if let Some(rows) = b
            .rows
            .as_ref()
            .filter(|r| r.len() >= SPECTRUM_PATH_MIN_BANDS)
        {
            let pp = ProspectParams::from_slice(&p)?;
            return SPECTRUM_GRAD.with(|cell| {
                let mut sg = cell.borrow_mut();
                prospect_d::spectrum_grad(&pp, &mut sg)?;
                for (k, (&j, bk)) in rows.iter().zip(&b.consts).enumerate() {
                    if let Some((row, y)) = b.r_row[k] {
                        write(
                            row,
                            sg.r[j],
                            y,
                            w[0],
                            [sg.dr_dk[j], sg.dr_dm[j]],
                            bk,
                            sg.k[j],
                        );
                    }
                    if let Some((row, y)) = b.t_row[k] {
                        write(
                            row,
                            sg.t[j],
                            y,
                            w[1],
                            [sg.dt_dk[j], sg.dt_dm[j]],
                            bk,
                            sg.k[j],
                        );
                    }
                }
                Ok(())
            });
        }
        let mut g = [[0.0; 6]; CHUNK];
        let mut kk = [0.0; CHUNK];
        for (c, (bc, tc)) in b.consts.chunks(CHUNK).zip(b.talf.chunks(CHUNK)).enumerate() {
            grad_chunk(bc, tc, &p, &mut kk, &mut g);
            for (i, bk) in bc.iter().enumerate() {
                let k = c * CHUNK + i;
                let gi = g[i];
                if let Some((row, y)) = b.r_row[k] {
                    write(row, gi[0], y, w[0], [gi[2], gi[4]], bk, kk[i]);
                }
                if let Some((row, y)) = b.t_row[k] {
                    write(row, gi[1], y, w[1], [gi[3], gi[5]], bk, kk[i]);
                }
            }
        }
        Ok(())
    }
}

thread_local! {
    /// Buffers of the full-spectrum derivative path, one set per thread (no allocation per
    /// Jacobian).
    static SPECTRUM_GRAD: std::cell::RefCell<prospect_d::SpectrumGrad> =
        std::cell::RefCell::new(prospect_d::SpectrumGrad::new());
}

// ---------------------------------------------------------------------------------------------
// Input checks and band set-up.
// ---------------------------------------------------------------------------------------------

fn check_list(what: &'static str, list: &[(f64, f64)]) -> Result<(), InversionError> {
    for &(wl, v) in list {
        if !(wl.is_finite()
            && (prospect_d::WAVELENGTH_MIN_NM..=prospect_d::WAVELENGTH_MAX_NM).contains(&wl))
        {
            return Err(InversionError::BadWavelength {
                what,
                wavelength_nm: wl,
                reason: format!(
                    "PROSPECT-D covers {}–{} nm; give wavelengths in nm inside that range",
                    prospect_d::WAVELENGTH_MIN_NM,
                    prospect_d::WAVELENGTH_MAX_NM
                ),
            });
        }
        if !v.is_finite() {
            return Err(InversionError::BadValue {
                what,
                wavelength_nm: wl,
                value: v,
                reason: "not a finite number; drop the band or fill it".into(),
            });
        }
        if !(-MEASURED_SLACK..=1.0 + MEASURED_SLACK).contains(&v) {
            let hint = if v > 1.0 && v <= 100.0 {
                " (percent? divide by 100)"
            } else {
                ""
            };
            return Err(InversionError::BadValue {
                what,
                wavelength_nm: wl,
                value: v,
                reason: format!(
                    "a {what} is a fraction in [0, 1] (±{MEASURED_SLACK} of noise allowed){hint}"
                ),
            });
        }
    }
    Ok(())
}

fn data_range(spectra: &LeafSpectra) -> String {
    let all = spectra
        .reflectance
        .iter()
        .chain(&spectra.transmittance)
        .map(|p| p.0);
    let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), w| {
        (a.min(w), b.max(w))
    });
    if lo.is_finite() {
        format!("{lo}–{hi} nm")
    } else {
        "no bands at all".into()
    }
}

fn build_bands(
    spectra: &LeafSpectra,
    lo: f64,
    hi: f64,
    alpha_deg: f64,
) -> Result<Bands, InversionError> {
    check_list("reflectance", &spectra.reflectance)?;
    check_list("transmittance", &spectra.transmittance)?;
    let inside = |l: &[(f64, f64)]| -> Vec<(f64, f64)> {
        let mut v: Vec<(f64, f64)> = l
            .iter()
            .copied()
            .filter(|(w, _)| *w >= lo && *w <= hi)
            .collect();
        if !v.is_sorted_by(|a, b| a.0 <= b.0) {
            v.sort_by(|a, b| a.0.total_cmp(&b.0));
        }
        v
    };
    let r = inside(&spectra.reflectance);
    let t = inside(&spectra.transmittance);
    for (what, l) in [("reflectance", &r), ("transmittance", &t)] {
        if let Some(w) = l.windows(2).find(|w| w[0].0 == w[1].0) {
            return Err(InversionError::BadWavelength {
                what,
                wavelength_nm: w[0].0,
                reason: "given twice; keep one value per band".into(),
            });
        }
    }
    if r.is_empty() && t.is_empty() {
        return Err(InversionError::EmptyWindow {
            lo_nm: lo,
            hi_nm: hi,
            data: data_range(spectra),
        });
    }
    let mut wl: Vec<f64> = r.iter().chain(&t).map(|p| p.0).collect();
    wl.sort_unstable_by(f64::total_cmp);
    wl.dedup();
    let consts = wl
        .iter()
        .map(|&w| band(w))
        .collect::<Result<Vec<Band>, ModelError>>()?;
    let rows = wl
        .iter()
        .map(|&w| {
            let x = w - prospect_d::WAVELENGTH_MIN_NM;
            (x.fract() == 0.0).then_some(x as usize)
        })
        .collect::<Option<Vec<usize>>>();
    let pos = |w: f64| wl.partition_point(|&x| x < w);
    let talf = consts
        .iter()
        .map(|b| top_transmittance(b, alpha_deg))
        .collect();
    Ok(Bands::new(
        consts,
        rows,
        talf,
        r.iter().map(|&(w, v)| (pos(w), v)).collect(),
        t.iter().map(|&(w, v)| (pos(w), v)).collect(),
    ))
}

// ---------------------------------------------------------------------------------------------
// Start values.
// ---------------------------------------------------------------------------------------------

/// Bands used by the linear start step (spread evenly over the window).
const START_BANDS: usize = 60;

/// The linear start step of the module doc; `None` when it cannot be made.
fn linear_start(bands: &Bands, p0: &[f64; 8], free: &[usize]) -> Option<[f64; 8]> {
    let contents: Vec<usize> = free.iter().copied().filter(|&i| i != IDX_N).collect();
    if contents.is_empty() || bands.t_obs.len() < 2 * contents.len() {
        return None;
    }
    let n = p0[IDX_N];
    let m = n - 1.0;
    let step = (bands.t_obs.len() / START_BANDS).max(1);
    // Rows of the linear system Σ_free C_c k_c = N K − Σ_held C_c k_c, one per band.
    let mut a: Vec<f64> = Vec::new();
    let mut rhs: Vec<f64> = Vec::new();
    for &(k, y) in bands.t_obs.iter().step_by(step) {
        let b = &bands.consts[k];
        let talf = bands.talf[k];
        // T(K) decreases from T(0); Newton in K from the start's absorption.
        let t0 = band_rt_grad(b, talf, 0.0, m)[1];
        if !(y > 1e-4 && y < t0) {
            continue;
        }
        let mut kk = absorption(&b.k, p0).max(1e-6);
        let mut ok = false;
        for _ in 0..20 {
            let g = band_rt_grad(b, talf, kk, m);
            let (f, df) = (g[1] - y, g[3]);
            if df >= 0.0 || df.is_nan() {
                break;
            }
            let next = kk - f / df;
            let next = if next <= 0.0 {
                kk * 0.5
            } else {
                next.min(kk * 4.0)
            };
            if (next - kk).abs() <= 1e-10 * kk {
                kk = next;
                ok = true;
                break;
            }
            kk = next;
        }
        if !ok || !kk.is_finite() {
            continue;
        }
        let mut held = 0.0;
        for (c, &kc) in (IDX_CAB..=IDX_CM).zip(&b.k) {
            if !free.contains(&c) {
                held += p0[c] * kc;
            }
        }
        // Rows scaled by 1/(N K) so that every band counts about equally (relative error).
        let s = 1.0 / (n * kk).max(1e-12);
        for &c in &contents {
            a.push(b.k[c - 1] * s);
        }
        rhs.push((n * kk - held) * s);
    }
    let nc = contents.len();
    let rows = rhs.len();
    if rows < 2 * nc {
        return None;
    }
    let am = nalgebra::DMatrix::from_row_slice(rows, nc, &a);
    let bv = nalgebra::DVector::from_vec(rhs);
    let svd = am.svd(true, true);
    let x = svd.solve(&bv, 1e-10).ok()?;
    let mut p = *p0;
    for (j, &c) in contents.iter().enumerate() {
        let (lo, hi) = (PARAMS[c].min, PARAMS[c].max);
        let v = x[j];
        if !v.is_finite() {
            return None;
        }
        // A negative content is noise on an absent one: start just inside the bound.
        p[c] = v.clamp(lo, hi);
    }
    Some(p)
}

// ---------------------------------------------------------------------------------------------
// The inversion.
// ---------------------------------------------------------------------------------------------

/// Invert PROSPECT-D on one leaf's measured R and T (module doc): the fitted parameters with
/// standard errors, the merit, how the solve ended, evaluations and time.
///
/// # Errors
/// [`InversionError`] for input that cannot be inverted: a bad window, values or wavelengths
/// (non-finite, outside [0, 1] beyond noise, outside 400–2500 nm, duplicated), no band in the
/// window, held/start values outside their ranges. Non-convergence is not an error: see
/// [`InversionReport::termination`] and [`InversionReport::converged`].
pub fn invert_leaf(
    spectra: &LeafSpectra,
    opts: &InvertOptions,
) -> Result<InversionReport, InversionError> {
    let t0 = Instant::now();
    let (lo, hi) = opts.window_nm;
    if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
        return Err(InversionError::Option(format!(
            "window {lo}:{hi} nm: give LO:HI with LO ≤ HI in nm, e.g. 400:2500 or 700:720"
        )));
    }
    let free_set = opts.free.unwrap_or_else(|| FreeSet::for_window(lo, hi));
    let free = free_set.indices();
    if free.is_empty() {
        return Err(InversionError::Option(
            "no free parameter: name at least one of n, cab, car, anth, cbrown, cw, cm".into(),
        ));
    }
    let values = opts.values.unwrap_or_else(|| convention_values(&free_set));
    values.validate()?;
    let bands = build_bands(spectra, lo, hi, values.alpha_deg)?;
    let p0 = values.to_array();
    let start = match opts.start {
        Start::Given => p0,
        Start::Auto => linear_start(&bands, &p0, &free).unwrap_or(p0),
    };
    let bounds = Bounds::new(
        free.iter().map(|&i| PARAMS[i].min).collect(),
        free.iter().map(|&i| PARAMS[i].max).collect(),
    );
    let n_r = bands.r_obs.len();
    let n_t = bands.t_obs.len();
    let mut x: Vec<f64> = free.iter().map(|&i| start[i]).collect();
    let mut tally = Tally::default();
    let mut e = [1.0, 1.0];
    // Coarse stage: the same problem on every k-th band (about COARSE_BANDS of them), cheap,
    // brings x and the merit's weights close to their final values.
    if bands.len() >= COARSE_MIN_BANDS {
        let coarse = bands.every(bands.len().div_ceil(COARSE_BANDS));
        let settings = LmSettings {
            ftol: COARSE_TOL,
            xtol: COARSE_TOL,
            gtol: COARSE_GTOL,
            ..opts.settings.clone()
        };
        let st = Stage {
            bands: &coarse,
            free: &free,
            base: p0,
            bounds: &bounds,
            merit: opts.merit,
            settings: &settings,
            report_solve: false,
        };
        st.run(&mut x, &mut e, &mut tally)?;
        tally.coarse_solves = tally.solves;
    }
    let st = Stage {
        bands: &bands,
        free: &free,
        base: p0,
        bounds: &bounds,
        merit: opts.merit,
        settings: &opts.settings,
        report_solve: true,
    };
    let (report, w) = st.run(&mut x, &mut e, &mut tally)?;
    let prob = LeafProblem {
        bands: &bands,
        free: &free,
        base: p0,
        w,
        merit: false,
    };
    let pfull = prob.full(&x);
    let (rr, rt) = rmse(&bands, &pfull)?;
    let rmse_r = (n_r > 0).then_some(rr);
    let rmse_t = (n_t > 0).then_some(rt);
    let mut params = Vec::with_capacity(PARAMS.len());
    for (i, spec) in PARAMS.iter().enumerate() {
        let k = free.iter().position(|&f| f == i);
        let (stderr, missing) = match k.map(|k| &report.params[k]) {
            None => (None, Some("fixed")),
            Some(pe) => (
                pe.stderr,
                pe.missing
                    .map(|m| missing_text(m, pe.bound))
                    .or_else(|| pe.stderr.is_none().then_some("not computed")),
            ),
        };
        params.push(FittedParam {
            name: spec.name,
            unit: spec.unit,
            value: pfull[i],
            free: k.is_some(),
            stderr,
            stderr_missing: missing,
        });
    }
    Ok(InversionReport {
        window_nm: [lo, hi],
        n_reflectance: n_r,
        n_transmittance: n_t,
        params,
        merit_kind: opts.merit,
        merit: rmse_r.unwrap_or(0.0) + rmse_t.unwrap_or(0.0),
        rmse_r,
        rmse_t,
        chi2: report.chi2,
        dof: report.dof,
        termination: report.termination.clone(),
        converged: tally.all_ok && report.termination.is_success(),
        solves: tally.solves,
        coarse_solves: tally.coarse_solves,
        nfev: tally.nfev,
        njev: tally.njev,
        iterations: tally.iterations,
        start,
        time_s: t0.elapsed().as_secs_f64(),
    })
}

/// Counters summed over the solves of one inversion.
struct Tally {
    nfev: usize,
    njev: usize,
    iterations: usize,
    solves: usize,
    coarse_solves: usize,
    /// Every solve so far converged.
    all_ok: bool,
}

impl Default for Tally {
    fn default() -> Self {
        Tally {
            nfev: 0,
            njev: 0,
            iterations: 0,
            solves: 0,
            coarse_solves: 0,
            all_ok: true,
        }
    }
}

/// One stage of the inversion: the merit's solves on one band set.
struct Stage<'a> {
    bands: &'a Bands,
    free: &'a [usize],
    base: [f64; 8],
    bounds: &'a Bounds,
    merit: Merit,
    settings: &'a LmSettings,
    /// End with the fixed-weight solve that gives the report's standard errors (the final
    /// stage), or stop at the merit's optimum (the coarse stage).
    report_solve: bool,
}

impl Stage<'_> {
    /// Residual weights from the RMSEs `e` (module doc: `w² = 1/(n·RMSE)`), scaled so that
    /// only the ratio `e_R/e_T` matters.
    fn weights(&self, e: &[f64; 2]) -> [f64; 2] {
        if self.merit == Merit::LeastSquares {
            return [1.0, 1.0];
        }
        let g = (e[0] * e[1]).sqrt();
        let w = |n: usize, ei: f64| {
            if n == 0 || !(ei > 0.0 && g > 0.0) {
                1.0
            } else {
                1.0 / (n as f64 * ei / g).sqrt()
            }
        };
        [
            w(self.bands.r_obs.len(), e[0]),
            w(self.bands.t_obs.len(), e[1]),
        ]
    }

    /// This stage's problem with residual weights `w` (or the merit form).
    fn problem(&self, w: [f64; 2], merit: bool) -> LeafProblem<'_> {
        LeafProblem {
            bands: self.bands,
            free: self.free,
            base: self.base,
            w,
            merit,
        }
    }

    /// One LM solve from `x` (updated to its optimum). `uncertainty`: whether the report's
    /// error bars are wanted (the SVD at the optimum is skipped otherwise).
    fn solve_once(
        &self,
        x: &mut Vec<f64>,
        w: [f64; 2],
        merit: bool,
        uncertainty: bool,
        tally: &mut Tally,
    ) -> Result<LmReport, InversionError> {
        let settings = LmSettings {
            uncertainty,
            ..self.settings.clone()
        };
        let report = solve(&self.problem(w, merit), x, self.bounds, &settings)?;
        tally.solves += 1;
        tally.nfev += report.nfev;
        tally.njev += report.njev;
        tally.iterations += report.iterations;
        tally.all_ok &= report.termination.is_success();
        x.clone_from(&report.x);
        Ok(report)
    }

    /// Solve from `x`. For [`Merit::RmseSum`] with R and T: one solve of the merit form (module
    /// doc), then, on the final stage, the fixed-weight solve from its optimum with the
    /// weights of that optimum (a stationary point of both, so it usually stops at its first
    /// gradient test; it gives the standard errors). Otherwise one fixed-weight solve.
    /// Updates `x` and the RMSEs `e` (measured at the optimum); returns the last report and
    /// its weights.
    fn run(
        &self,
        x: &mut Vec<f64>,
        e: &mut [f64; 2],
        tally: &mut Tally,
    ) -> Result<(LmReport, [f64; 2]), InversionError> {
        let both = !self.bands.r_obs.is_empty() && !self.bands.t_obs.is_empty();
        let wanted = self.report_solve && self.settings.uncertainty;
        if self.merit != Merit::RmseSum || !both {
            let w = self.weights(e);
            let report = self.solve_once(x, w, false, wanted, tally)?;
            let (rr, rt) = rmse(self.bands, &self.full(x))?;
            *e = [rr, rt];
            return Ok((report, w));
        }
        // The merit solve's error bars are read only when it fails on the final stage: they
        // are computed then, at its end point, by a solve that stops after one evaluation.
        let mut report = self.solve_once(x, [1.0, 1.0], true, false, tally)?;
        let (rr, rt) = rmse(self.bands, &self.full(x))?;
        *e = [rr, rt];
        let w = self.weights(e);
        if !self.report_solve {
            return Ok((report, w));
        }
        if !report.termination.is_success() {
            if wanted {
                let at_end = LmSettings {
                    max_evaluations: 1,
                    ..self.settings.clone()
                };
                let unc = solve(&self.problem([1.0, 1.0], true), x, self.bounds, &at_end)?;
                tally.njev += unc.njev;
                tally.nfev += unc.nfev;
                report.take_uncertainty(unc);
            }
            return Ok((report, w));
        }
        Ok((self.solve_once(x, w, false, wanted, tally)?, w))
    }

    fn full(&self, x: &[f64]) -> [f64; 8] {
        let mut p = self.base;
        for (&i, &v) in self.free.iter().zip(x) {
            p[i] = v;
        }
        p
    }
}

fn missing_text(m: MissingStderr, b: BoundState) -> &'static str {
    match (m, b) {
        (MissingStderr::AtBound, BoundState::AtLower) => "at lower bound",
        (MissingStderr::AtBound, BoundState::AtUpper) => "at upper bound",
        (MissingStderr::AtBound, _) => "at a bound",
        (MissingStderr::Singular, _) => "singular (unidentifiable)",
        (MissingStderr::Fixed, _) => "fixed",
        (MissingStderr::ZeroDof, _) => "no degrees of freedom",
        (MissingStderr::NoJacobian, _) => "no Jacobian",
        (MissingStderr::NotRequested, _) => "not computed",
    }
}

/// Unweighted RMSE of R and T at the full parameter vector `p` (0 for an absent list).
fn rmse(bands: &Bands, p: &[f64; 8]) -> Result<(f64, f64), EvalError> {
    let nb = bands.len();
    let mut r = vec![0.0; nb];
    let mut t = vec![0.0; nb];
    bands.model(p, &mut r, &mut t)?;
    let ms = |obs: &[(usize, f64)], m: &[f64]| {
        if obs.is_empty() {
            0.0
        } else {
            (obs.iter().map(|&(k, y)| (m[k] - y).powi(2)).sum::<f64>() / obs.len() as f64).sqrt()
        }
    };
    Ok((ms(&bands.r_obs, &r), ms(&bands.t_obs, &t)))
}

impl From<EvalError> for InversionError {
    fn from(e: EvalError) -> Self {
        InversionError::Option(format!("model evaluation failed at the optimum: {e}"))
    }
}
