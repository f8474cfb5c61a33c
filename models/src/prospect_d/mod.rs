//! `prospect_d` — leaf directional-hemispherical reflectance and transmittance, 400–2500 nm
//! (PROSPECT-D, Féret et al. 2017; SPEC §9).
//!
//! The leaf is a compact plate (absorbing layer between two rough interfaces) followed by
//! `N − 1` further plates (Allen et al. 1969, 1970; Jacquemoud & Baret 1990).
//!
//! - Absorption: `K(λ) = (Cab·k_cab + Car·k_car + Anth·k_anth + Cbrown·k_brown + Cw·k_cw + Cm·k_cm)/N`.
//! - Layer transmission: `τ = (1 − K)e^{−K} + K²E₁(K) = 2E₃(K)`, `τ(0) = 1`, `dτ/dK = −2E₂(K)`
//!   ([`layer_transmission`]; `E_n` from [`crate::special::expint`]).
//! - Interfaces: `tav(α, n)`, the transmittance of isotropic light within a cone of half-angle `α`
//!   through a plane dielectric interface (Stern 1964; Allen 1973) ([`tav`]);
//!   `talf = tav(α, n)` (α = `alpha_deg`, 40° by default) for the illuminated face,
//!   `t12 = tav(90°, n)`, `t21 = t12/n²`, `r12 = 1 − t12`, `r21 = 1 − t21` inside.
//! - First plate: `Ta = talf τ t21/(1 − r21²τ²)`, `Ra = (1 − talf) + r21 τ Ta`,
//!   `t = t12 τ t21/(1 − r21²τ²)`, `r = r12 + r21 τ t` ([`plate`]).
//! - The other `N − 1` plates (Stokes 1862), `N` real: `D = √((1+r+t)(1+r−t)(1−r+t)(1−r−t))`,
//!   `a = (1 + r² − t² + D)/(2r)`, `b = (1 − r² + t² + D)/(2t)`, `x = b^{−(N−1)}`,
//!   `Rsub = a(1 − x²)/(a² − x²)`, `Tsub = x(a² − 1)/(a² − x²)`; if `K = 0` exactly,
//!   `Tsub = t/(t + (1 − t)(N − 1))`, `Rsub = 1 − Tsub`; if `t = 0`, `Rsub = r`, `Tsub = 0`
//!   ([`pile`]).
//! - Leaf: `R = Ra + Ta Rsub t/(1 − Rsub r)`, `T = Ta Tsub/(1 − Rsub r)` ([`leaf_rt`]).
//!
//! | name | symbol | unit | default | range | meaning |
//! |---|---|---|---|---|---|
//! | `n` | N | – | 1.5 | [1, 4] | leaf structure parameter (number of compact layers, real) |
//! | `cab` | Cab | µg cm⁻² | 40 | [0, 200] | chlorophyll a + b content |
//! | `car` | Car | µg cm⁻² | 10 | [0, 50] | carotenoid content |
//! | `anth` | Anth | µg cm⁻² | 0 | [0, 50] | anthocyanin content |
//! | `cbrown` | Cbrown | – | 0 | [0, 5] | brown pigment content (arbitrary units) |
//! | `cw` | Cw | g cm⁻² | 0.012 | [0, 0.1] | equivalent water thickness EWT (0.012 g cm⁻² = 120 µm of water) |
//! | `cm` | Cm | g cm⁻² | 0.009 | [0, 0.1] | dry matter per area LMA (0.009 g cm⁻² = 90 g m⁻²) |
//! | `alpha_deg` | α | deg | 40 | (0, 90] | half-angle of the cone of incident light at the top face |
//!
//! Geometry: `wavelength_nm` only, in [400, 2500] nm. The table has one row per nm; at a
//! non-integer wavelength the refractive index and the six absorption coefficients are
//! interpolated linearly between the two neighbouring rows, and `tav` is then evaluated at the
//! interpolated index (so integer wavelengths reproduce the table exactly). Outputs:
//! `reflectance`, `transmittance` (directional-hemispherical, unpolarized; `R + T ≤ 1`).
//!
//! # Numerics (the functions of SPEC §9, evaluated stably)
//!
//! - `τ` is evaluated as `2E₃(K)`, which is the SPEC expression by the recurrence
//!   `E₃ = (e^{−K} − K E₂)/2`, `E₂ = e^{−K} − K E₁`, through
//!   [`expn_fast`] (exact series below K = 1/4, interpolants
//!   of the continued fraction above; ≤ 2e−15 relative), so the cancellation of
//!   `(1 − K)e^{−K} + K²E₁(K)` at large K never occurs; `dτ/dK = −2E₂(K)` likewise.
//! - `tav`, closed form: `b₁ = √((sin²α − (n²+1)/2)² − (n²−1)²/4)` is written as its exact
//!   factorization `cos α · √(n² − sin²α)`, so there is no square root of a rounded zero: at
//!   α = 90° (`alpha_deg == 90` is read as `cos α = 0`, `sin α = 1`) and near it there is no NaN
//!   (the naive form is NaN at 90° in a few hundred bands) and the α-derivative is finite.
//!   For `sin²α < 0.25` (α < 30°) the closed form loses digits to cancellation (≈ 1e−13
//!   relative at 3°, NaN as α → 0), so `tav` is evaluated there from its definition
//!   `tav = (1/sin²α)∫₀^{sin²α} t(u) du` (`t` = unpolarized Fresnel transmittance at
//!   `sin²θ = u`) by 8-point Gauss–Legendre (error < 1e−18 on that range). Above 30° the
//!   closed form is accurate to ≈ 1e−14 relative.
//! - The per-band tables `t12 = tav(90°, n)` and `tav(40°, n)` are computed once by 24-point
//!   Gauss–Legendre quadrature of the definition in `v = cos θ` (analytic there; ≈ 3e−16
//!   relative); `alpha_deg` exactly 40 or 90 uses them (with the α-derivative from [`tav`]).
//! - The pile: with `ε = 1 − r − t`, computed without cancellation as
//!   `ε = t12 (1 − τ)/(1 − r21 τ)` (exact algebra from the plate formulas),
//!   `D² = (1+r+t)(1+r−t)(1−r+t)ε`, `a − 1 = (ε(1 − r + t) + D)/(2r)` and
//!   `b − 1 = (ε(1 + r − t) + D)/(2t)`, the SPEC form factored as
//!   `Rsub = a(1−x)(1+x)/((a−x)(a+x))`, `Tsub = x(a−1)(a+1)/((a−x)(a+x))` with
//!   `a − x = (a − 1) + (1 − x)` keeps its precision down to `ε ≈ 1e−3`. Below that (weak
//!   absorption, e.g. `Cw = Cm = 0` in the near infrared) the SPEC form divides two O(√ε)
//!   quantities, losing ≈ `1e−16/√ε` in values and ≈ `1e−16/ε` in derivatives, so the pile is
//!   evaluated from the equivalent hyperbolic form `Rsub = sinh((N−1)s)/sinh(u + (N−1)s)`,
//!   `Tsub = sinh(u)/sinh(u + (N−1)s)` (`cosh u = (1 + r² − t²)/(2r)`,
//!   `cosh s = (1 − r² + t²)/(2t)`, i.e. `a = e^u`, `b = e^s`), written through `q = u/s` and
//!   `s²`, which are analytic in `ε`, by short series. It holds at `ε = 0` too: the `K = 0`
//!   branch takes its values from the SPEC lossless formula and its derivatives from this form,
//!   so the Jacobian at zero absorption includes the first-order effect of absorption (the
//!   lossless formula alone would give `∂(R + T)/∂C = 0`).
//!
//! Accuracy (tests): against the same formulas in 50-digit arithmetic, ≤ 1e−14 absolute over
//! 22 parameter sets (every 25 nm). The Python `prosail` 2.0.5 package evaluates the SPEC form
//! directly and decides "lossless" by `r + t ≥ 1`; it differs from the 50-digit values by up to
//! ≈ 6e−9 where `Cw = Cm = 0` and ≈ 8e−14 at α = 10° (closed-form `tav`), and from this module
//! by the same amounts; elsewhere the two agree to ≈ 1e−14.
//!
//! Requirements: wavelengths in [400, 2500] nm; parameters inside their ranges
//! ([`Model::check_params`] rejects the rest, with a unit hint for `cw` and `cm`).
//!
//! Speed: [`spectrum`] evaluates all 2101 bands into caller buffers without allocating
//! (≈ 50 µs per spectrum on one core of a 2.6 GHz Xeon at α = 40° or 90°, ≈ 95 µs at other α,
//! where `tav(α, n)` is evaluated per band).
//!
//! References: Féret J.-B., Gitelson A. A., Noble S. D., Jacquemoud S. (2017), PROSPECT-D:
//! towards modeling leaf optical properties through a complete lifecycle, *Remote Sens.
//! Environ.* 193:204–215. Stern F. (1964), *Appl. Opt.* 3(1):111–113. Allen W. A. (1973),
//! *J. Opt. Soc. Am.* 63(6):664–666. Allen W. A., Gausman H. W., Richardson A. J., Thomas J. R.
//! (1969), *J. Opt. Soc. Am.* 59(10):1376–1379. Stokes G. G. (1862), *Proc. R. Soc. Lond.*
//! 11:545–556. Abramowitz & Stegun (1964), ch. 5 (E_n) and Table 25.4 (Gauss–Legendre).

mod grad;
mod table;
#[cfg(test)]
mod tests;

pub use grad::{spectrum_grad, SpectrumGrad};

use crate::model::{
    check_ranges, check_shapes, Capabilities, Geometry, Input, Model, ModelError, OutputSpec,
    ParamSpec,
};
use crate::scalar::Real;
use crate::special::expint::{e3_fast, expn_fast, expn_small_with_ln};
use crate::special::fastmath::{exp_fast, exp_in_domain, ln_fast, ln_in_domain};
use std::f64::consts::FRAC_PI_2;

/// Number of bands of the table (400–2500 nm at 1 nm).
pub const N_BANDS: usize = 2101;
/// First wavelength of the table (nm).
pub const WAVELENGTH_MIN_NM: f64 = 400.0;
/// Last wavelength of the table (nm).
pub const WAVELENGTH_MAX_NM: f64 = 2500.0;

static WAVELENGTHS: [f64; N_BANDS] = {
    let mut w = [0.0; N_BANDS];
    let mut i = 0;
    while i < N_BANDS {
        w[i] = WAVELENGTH_MIN_NM + i as f64;
        i += 1;
    }
    w
};

/// The wavelengths (nm) of the bands [`spectrum`] writes: 400, 401, …, 2500.
pub fn wavelengths() -> &'static [f64] {
    &WAVELENGTHS
}

/// Model id.
const ID: &str = "prospect_d";

/// Parameter order of [`ProspectD`] (and of [`ProspectParams::to_array`]).
/// Parameter specs, in evaluation order (n, cab, car, anth, cbrown, cw, cm, alpha_deg).
pub const PARAMS: &[ParamSpec] = &[
    ParamSpec::new(
        "n",
        "N",
        "–",
        1.5,
        1.0,
        4.0,
        "leaf structure parameter: number of compact layers (real)",
    ),
    ParamSpec::new(
        "cab",
        "Cab",
        "µg cm⁻²",
        40.0,
        0.0,
        200.0,
        "chlorophyll a + b content",
    ),
    ParamSpec::new(
        "car",
        "Car",
        "µg cm⁻²",
        10.0,
        0.0,
        50.0,
        "carotenoid content",
    ),
    ParamSpec::new(
        "anth",
        "Anth",
        "µg cm⁻²",
        0.0,
        0.0,
        50.0,
        "anthocyanin content",
    ),
    ParamSpec::new(
        "cbrown",
        "Cbrown",
        "–",
        0.0,
        0.0,
        5.0,
        "brown pigment content (arbitrary units)",
    ),
    ParamSpec::new(
        "cw",
        "Cw",
        "g cm⁻²",
        0.012,
        0.0,
        0.1,
        "equivalent water thickness EWT (0.012 g cm⁻² = 120 µm of water)",
    ),
    ParamSpec::new(
        "cm",
        "Cm",
        "g cm⁻²",
        0.009,
        0.0,
        0.1,
        "dry matter content LMA (0.009 g cm⁻² = 90 g m⁻²)",
    ),
    ParamSpec::new(
        "alpha_deg",
        "α",
        "deg",
        40.0,
        0.0,
        90.0,
        "half-angle of the cone of incident light at the top face",
    )
    .open_min(),
];

const OUTPUTS: &[OutputSpec] = &[
    OutputSpec::new(
        "reflectance",
        "–",
        "directional-hemispherical reflectance of the leaf",
    ),
    OutputSpec::new(
        "transmittance",
        "–",
        "directional-hemispherical transmittance of the leaf",
    ),
];

/// PROSPECT-D parameters in the model's units (see the module table).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProspectParams {
    /// Structure parameter N (–), [1, 4].
    pub n: f64,
    /// Chlorophyll a + b, µg cm⁻², [0, 200].
    pub cab: f64,
    /// Carotenoids, µg cm⁻², [0, 50].
    pub car: f64,
    /// Anthocyanins, µg cm⁻², [0, 50].
    pub anth: f64,
    /// Brown pigments (arbitrary units), [0, 5].
    pub cbrown: f64,
    /// Equivalent water thickness EWT, g cm⁻², [0, 0.1].
    pub cw: f64,
    /// Dry matter per area LMA, g cm⁻², [0, 0.1].
    pub cm: f64,
    /// Incidence cone half-angle α, degrees, (0, 90].
    pub alpha_deg: f64,
}

impl Default for ProspectParams {
    /// N = 1.5, Cab = 40, Car = 10, Anth = 0, Cbrown = 0, Cw = 0.012, Cm = 0.009, α = 40°.
    fn default() -> Self {
        Self {
            n: 1.5,
            cab: 40.0,
            car: 10.0,
            anth: 0.0,
            cbrown: 0.0,
            cw: 0.012,
            cm: 0.009,
            alpha_deg: 40.0,
        }
    }
}

impl ProspectParams {
    /// The values in [`ProspectD`]'s parameter order.
    pub fn to_array(&self) -> [f64; 8] {
        [
            self.n,
            self.cab,
            self.car,
            self.anth,
            self.cbrown,
            self.cw,
            self.cm,
            self.alpha_deg,
        ]
    }

    /// From a slice in [`ProspectD`]'s parameter order (not range-checked; see [`Self::validate`]).
    ///
    /// # Errors
    /// [`ModelError::Shape`] unless `p.len() == 8`.
    pub fn from_slice(p: &[f64]) -> Result<Self, ModelError> {
        match *p {
            [n, cab, car, anth, cbrown, cw, cm, alpha_deg] => Ok(Self {
                n,
                cab,
                car,
                anth,
                cbrown,
                cw,
                cm,
                alpha_deg,
            }),
            _ => Err(ModelError::Shape(format!(
                "model `{ID}` takes 8 parameters, got {}",
                p.len()
            ))),
        }
    }

    /// Check every value against its physical range.
    ///
    /// # Errors
    /// [`ModelError::Parameter`] naming the first offending parameter, its range and, for `cw`
    /// and `cm`, the likely unit mistake.
    pub fn validate(&self) -> Result<(), ModelError> {
        ProspectD.check_params(&self.to_array())
    }
}

/// Optical constants of one band: the table row (or its interpolation) and the interface
/// terms derived from the refractive index (SPEC §9).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Band {
    /// Refractive index of the leaf material.
    pub nr: f64,
    /// Specific absorption coefficients `[k_cab, k_car, k_anth, k_brown, k_cw, k_cm]`
    /// (cm² µg⁻¹ for the pigments, arbitrary for brown, cm⁻¹ = cm² g⁻¹ for water and dry matter).
    pub k: [f64; 6],
    /// `t12 = tav(90°, nr)`.
    pub t12: f64,
    /// `t21 = t12/nr²`.
    pub t21: f64,
    /// `r12 = 1 − t12`.
    pub r12: f64,
    /// `r21 = 1 − t21`.
    pub r21: f64,
    /// `tav(40°, nr)`, the top-face transmittance at the default α.
    pub talf40: f64,
}

/// The optical constants at `wavelength_nm`: the table row at an integer wavelength, linear
/// interpolation of `nr` and the `k`s between rows otherwise (interface terms recomputed).
///
/// # Errors
/// [`ModelError::Geometry`] for a wavelength outside [400, 2500] nm or not finite.
pub fn band(wavelength_nm: f64) -> Result<Band, ModelError> {
    let t = table::table().map_err(ModelError::Shape)?;
    band_in(&t.bands, wavelength_nm)
}

fn wavelength_error(wavelength_nm: f64) -> ModelError {
    ModelError::Geometry {
        model: ID,
        field: Input::Wavelength.column(),
        value: wavelength_nm,
        reason: format!(
            "the PROSPECT-D table covers [{WAVELENGTH_MIN_NM}, {WAVELENGTH_MAX_NM}] nm; \
             give wavelengths in nm inside that range"
        ),
    }
}

fn band_in(bands: &[Band], wavelength_nm: f64) -> Result<Band, ModelError> {
    if !(WAVELENGTH_MIN_NM..=WAVELENGTH_MAX_NM).contains(&wavelength_nm) {
        return Err(wavelength_error(wavelength_nm));
    }
    let x = wavelength_nm - WAVELENGTH_MIN_NM;
    let i = x.floor();
    let f = x - i;
    let i = i as usize;
    let lo = bands
        .get(i)
        .ok_or_else(|| wavelength_error(wavelength_nm))?;
    if f == 0.0 {
        return Ok(*lo);
    }
    let hi = bands
        .get(i + 1)
        .ok_or_else(|| wavelength_error(wavelength_nm))?;
    let lerp = |a: f64, b: f64| a + f * (b - a);
    let mut k = [0.0; 6];
    for (j, kj) in k.iter_mut().enumerate() {
        *kj = lerp(lo.k[j], hi.k[j]);
    }
    Ok(Band::from_constants(lerp(lo.nr, hi.nr), k))
}

// ---------------------------------------------------------------------------------------------
// Kernels, generic over the scalar.
// ---------------------------------------------------------------------------------------------

/// Below this `sin²α`, [`tav`] integrates instead of using the closed form.
const TAV_QUADRATURE_BELOW: f64 = 0.25;

/// 8-point Gauss–Legendre nodes and weights on [−1, 1] (A&S Table 25.4; recomputed with mpmath
/// to 40 digits and rounded to `f64`).
const GAUSS_LEGENDRE_8: [(f64, f64); 8] = [
    (-0.960_289_856_497_536_3, 0.101_228_536_290_376_26),
    (-0.796_666_477_413_626_7, 0.222_381_034_453_374_48),
    (-0.525_532_409_916_329, 0.313_706_645_877_887_27),
    (-0.183_434_642_495_649_8, 0.362_683_783_378_362),
    (0.183_434_642_495_649_8, 0.362_683_783_378_362),
    (0.525_532_409_916_329, 0.313_706_645_877_887_27),
    (0.796_666_477_413_626_7, 0.222_381_034_453_374_48),
    (0.960_289_856_497_536_3, 0.101_228_536_290_376_26),
];

/// Unpolarized Fresnel transmittance from air into index `n` (`n2 = n²`) at `sin²θ = u`.
#[inline]
fn fresnel_t_of_u<T: Real>(u: T, n2: T) -> T {
    let c = (-u + 1.0).sqrt();
    let q = (n2 - u).sqrt();
    let rs = (c - q) / (c + q);
    let n2c = n2 * c;
    let rp = (n2c - q) / (n2c + q);
    -(rs * rs + rp * rp) * 0.5 + 1.0
}

/// Mean transmittance of isotropic light incident within a cone of half-angle `alpha` (rad)
/// through a plane interface from air to index `n > 1` (Stern 1964; Allen 1973):
/// `tav = (1/sin²α) ∫₀^α t(θ) sin 2θ dθ`.
///
/// Closed form for `sin²α ≥ 0.25`, with `b₁ = cos α √(n² − sin²α)` and `alpha ≥ π/2` read as
/// exactly 90° (`sin = 1`, `cos = 0`); Gauss–Legendre quadrature of the definition below that
/// (see the module notes). Generic, so derivatives in `alpha` and `n` are exact.
///
/// ```
/// use cuticle_models::prospect_d::tav;
/// // At normal incidence tav → 4n/(n+1)²; the 90° value is the hemispherical average.
/// let n = 1.5f64;
/// assert!((tav(1e-9, n) - 4.0 * n / (n + 1.0).powi(2)).abs() < 1e-15);
/// assert!(tav(std::f64::consts::FRAC_PI_2, n).is_finite());
/// ```
pub fn tav<T: Real>(alpha: T, n: T) -> T {
    let (s, c) = if alpha.re() >= FRAC_PI_2 {
        // sin and cos at exactly 90°, with their derivatives (0 and −1).
        (alpha.chain(1.0, 0.0), alpha.chain(0.0, -1.0))
    } else {
        (alpha.sin(), alpha.cos())
    };
    tav_sc(s * s, c, n)
}

/// [`tav`] from `s2 = sin²α` and `c = cos α`.
#[inline]
fn tav_sc<T: Real>(s2: T, c: T, n: T) -> T {
    if s2.re() < TAV_QUADRATURE_BELOW {
        tav_quadrature(s2, n)
    } else {
        tav_closed(s2, c, n)
    }
}

/// `tav` from its definition, `(1/s²)∫₀^{s²} t(u) du` by 8-point Gauss–Legendre (`s2 = sin²α`).
#[inline]
fn tav_quadrature<T: Real>(s2: T, n: T) -> T {
    let n2 = n * n;
    let mut acc = T::cst(0.0);
    for &(x, w) in &GAUSS_LEGENDRE_8 {
        acc += fresnel_t_of_u(s2 * ((1.0 + x) * 0.5), n2) * w;
    }
    acc * 0.5
}

/// `tav` by the closed form of Stern (1964) and Allen (1973), `s2 = sin²α`, `c = cos α`.
#[inline]
fn tav_closed<T: Real>(s2: T, c: T, n: T) -> T {
    let n2 = n * n;
    let np = n2 + 1.0;
    let nm = n2 - 1.0;
    let nm2 = nm * nm;
    let a = (n + 1.0) * (n + 1.0) * 0.5;
    let k = -nm2 * 0.25;
    // √((s² − (n²+1)/2)² + k) = cos α · √(n² − s²) exactly.
    let b1 = c * (n2 - s2).sqrt();
    let b2 = s2 - np * 0.5;
    let b = b1 - b2;
    let k2 = k * k;
    let ts =
        (k2 / (b * b * b * 6.0) + k / b - b * 0.5) - (k2 / (a * a * a * 6.0) + k / a - a * 0.5);
    let tp1 = -(n2 * (b - a) * 2.0) / (np * np);
    let tp2 = -(n2 * np * (b / a).ln() * 2.0) / nm2;
    let tp3 = n2 * (b.recip() - a.recip()) * 0.5;
    let ub = np * b * 2.0 - nm2;
    let ua = np * a * 2.0 - nm2;
    let np3 = np * np * np;
    let n4 = n2 * n2;
    let tp4 = n4 * (n4 + 1.0) * (ub / ua).ln() * 16.0 / (np3 * nm2);
    let tp5 = n4 * n2 * (ub.recip() - ua.recip()) * 16.0 / np3;
    (ts + tp1 + tp2 + tp3 + tp4 + tp5) / (s2 * 2.0)
}

/// Nodes and weights of `n`-point Gauss–Legendre quadrature on [−1, 1], by Newton's method on
/// the Legendre recurrence (Press et al., *Numerical Recipes*, 3rd ed., §4.6, `gauleg`).
fn gauss_legendre(n: usize) -> Vec<(f64, f64)> {
    let mut out = vec![(0.0, 0.0); n];
    let nf = n as f64;
    for i in 0..n.div_ceil(2) {
        let mut z = (std::f64::consts::PI * (i as f64 + 0.75) / (nf + 0.5)).cos();
        let mut dp = 1.0;
        for _ in 0..100 {
            // P_n(z) and P_n'(z) by (j+1)P_{j+1} = (2j+1) z P_j − j P_{j−1}.
            let (mut p0, mut p1) = (1.0f64, z);
            for j in 1..n {
                let jf = j as f64;
                let p2 = ((2.0 * jf + 1.0) * z * p1 - jf * p0) / (jf + 1.0);
                p0 = p1;
                p1 = p2;
            }
            dp = nf * (z * p1 - p0) / (z * z - 1.0);
            let dz = p1 / dp;
            z -= dz;
            if dz.abs() <= 1e-17 {
                break;
            }
        }
        let w = 2.0 / ((1.0 - z * z) * dp * dp);
        out[i] = (-z, w);
        out[n - 1 - i] = (z, w);
    }
    out
}

/// `tav(α, n)` for the precomputed tables, accurate to about one ulp for every α ∈ (0, π/2]:
/// the definition integrated in `v = cos θ` (`u = 1 − v²`), where the integrand
/// `2v·t(1 − v²)` is analytic on `[cos α, 1]` (the square-root end point at 90° disappears),
/// by 24-point Gauss–Legendre; below 30° the `u`-form quadrature of [`tav`] is already exact.
fn tav_table(alpha: f64, n: f64) -> f64 {
    let (s, c) = if alpha >= FRAC_PI_2 {
        (1.0, 0.0)
    } else {
        (alpha.sin(), alpha.cos())
    };
    let s2 = s * s;
    if s2 < TAV_QUADRATURE_BELOW {
        return tav_quadrature(s2, n);
    }
    static NODES: std::sync::OnceLock<Vec<(f64, f64)>> = std::sync::OnceLock::new();
    let nodes = NODES.get_or_init(|| gauss_legendre(24));
    let n2 = n * n;
    let (mid, half) = (0.5 * (1.0 + c), 0.5 * (1.0 - c));
    let mut acc = 0.0;
    for &(x, w) in nodes {
        let v = mid + half * x;
        acc += w * 2.0 * v * fresnel_t_of_u(1.0 - v * v, n2);
    }
    acc * half / s2
}

/// Transmission of one compact layer with absorption `K ≥ 0`:
/// `τ = (1 − K)e^{−K} + K²E₁(K) = 2E₃(K)`, `τ(0) = 1`, with derivative `dτ/dK = −2E₂(K)`
/// (SPEC §9). Negative or NaN `K` gives NaN.
///
/// ```
/// use cuticle_models::prospect_d::layer_transmission;
/// assert_eq!(layer_transmission(0.0), 1.0);
/// let k = 0.3f64;
/// let spec = (1.0 - k) * (-k).exp() + k * k * cuticle_models::special::expint::e1(k);
/// assert!((layer_transmission(k) - spec).abs() < 1e-15);
/// ```
#[inline]
pub fn layer_transmission<T: Real>(k: T) -> T {
    let kr = k.re();
    if kr == 0.0 {
        k.chain(1.0, -2.0)
    } else if k.eps() == 0.0 {
        T::cst(2.0 * e3_fast(kr))
    } else {
        k.chain(2.0 * e3_fast(kr), -2.0 * expn_fast(2, kr))
    }
}

/// The first (illuminated) plate and the interfaces of the inner ones (SPEC §9).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plate<T> {
    /// Reflectance for light from above, `Ra = (1 − talf) + r21 τ Ta`.
    pub ra: T,
    /// Transmittance for light from above, `Ta = talf τ t21/(1 − r21²τ²)`.
    pub ta: T,
    /// Reflectance of an inner plate (isotropic light), `r = r12 + r21 τ t`.
    pub r: T,
    /// Transmittance of an inner plate, `t = t12 τ t21/(1 − r21²τ²)`.
    pub t: T,
    /// Absorptance of an inner plate, `ε = 1 − r − t = t12(1 − τ)/(1 − r21 τ)` (no cancellation).
    pub eps: T,
}

/// The plate terms from the interface constants of `band`, the top-face `talf` and the layer
/// transmission `tau` (one division: `1/(1 − r21τ) = (1 + r21τ)/(1 − r21²τ²)`).
#[inline]
pub fn plate<T: Real>(band: &Band, talf: T, tau: T) -> Plate<T> {
    plate_terms(band.t12, band.t21, band.r12, band.r21, talf, tau)
}

/// [`plate`] from the four interface constants.
#[inline]
fn plate_terms<T: Real>(t12: f64, t21: f64, r12: f64, r21: f64, talf: T, tau: T) -> Plate<T> {
    let rt = tau * r21;
    let d2 = rt + 1.0;
    let inv = ((-rt + 1.0) * d2).recip();
    let tau_inv = tau * inv;
    let ta = talf * tau_inv * t21;
    let ra = -talf + 1.0 + rt * ta;
    let t = tau_inv * (t12 * t21);
    let r = rt * t + r12;
    let eps = (-tau + 1.0) * t12 * d2 * inv;
    Plate { ra, ta, r, t, eps }
}

/// The pile of inner plates as a fraction: `Rsub = nr/den`, `Tsub = nt/den` (so that the pile
/// and the final combination need one division together).
#[derive(Clone, Copy, Debug, PartialEq)]
struct PileFraction<T> {
    nr: T,
    nt: T,
    den: T,
}

/// Below this plate absorptance ε the pile uses the hyperbolic series form.
const PILE_SERIES_BELOW: f64 = 1e-3;

/// Terms of the series in [`acosh1p_ratio`] (argument ≤ ~0.03 in use; 12 terms reach 1e−19).
const ACOSH_TERMS: usize = 12;
/// `c_k` of `arccosh(1 + y)/√(2y) = Σ c_k y^k`, `c_k = (−1)^k ((1/2)_k)² / (k! (3/2)_k 2^k)`
/// (the hypergeometric series ₂F₁(½, ½; 3/2; −y/2)): 1, −1/12, 3/160, …
const ACOSH_COEF: [f64; ACOSH_TERMS] = {
    let mut c = [0.0; ACOSH_TERMS];
    c[0] = 1.0;
    let mut k = 0;
    while k + 1 < ACOSH_TERMS {
        let kf = k as f64;
        c[k + 1] = -c[k] * (kf + 0.5) * (kf + 0.5) / ((kf + 1.0) * (kf + 1.5) * 2.0);
        k += 1;
    }
    c
};
/// Terms of the series in [`sinhc_of_square`] (argument ≤ ~0.1 in use; 10 terms reach 1e−25).
const SINHC_TERMS: usize = 10;
/// `1/(2k+1)!`, the coefficients of `sinh(√z)/√z = Σ z^k/(2k+1)!`.
const SINHC_COEF: [f64; SINHC_TERMS] = {
    let mut c = [0.0; SINHC_TERMS];
    let mut f = 1.0;
    let mut k = 0;
    while k < SINHC_TERMS {
        c[k] = 1.0 / f;
        f *= ((2 * k + 2) * (2 * k + 3)) as f64;
        k += 1;
    }
    c
};

/// Horner evaluation of `Σ c_k y^k` over [`Real`].
#[inline]
fn horner<T: Real>(coef: &[f64], y: T) -> T {
    let mut p = T::cst(0.0);
    for &c in coef.iter().rev() {
        p = p * y + c;
    }
    p
}

/// `arccosh(1 + y)/√(2y)` for small `y ≥ 0` (value 1 at `y = 0`).
#[inline]
fn acosh1p_ratio<T: Real>(y: T) -> T {
    horner(&ACOSH_COEF, y)
}

/// `sinh(√z)/√z` for small `z ≥ 0` (value 1 at `z = 0`).
#[inline]
fn sinhc_of_square<T: Real>(z: T) -> T {
    horner(&SINHC_COEF, z)
}

/// The pile of `m = N − 1` inner plates by the SPEC form (valid for `ε` not tiny), factored:
/// `Rsub = a(1−x)(1+x)/((a−x)(a+x))`, `Tsub = x(a−1)(a+1)/((a−x)(a+x))`, `x = b^{−m}`, with
/// `a − 1 = (ε(1 − r + t) + D)/(2r)` and `b − 1 = (ε(1 + r − t) + D)/(2t)` (exact rewrites of
/// SPEC's `a`, `b` that keep their relative precision as `D → 0`).
#[inline]
fn pile_stokes<T: Real>(r: T, t: T, eps: T, m: T) -> PileFraction<T> {
    let (am1, bm1) = stokes_ab(r, t, eps);
    if !bm1.re().is_finite() {
        // t so small that b overflows: the t = 0 limit.
        return PileFraction {
            nr: r,
            nt: T::cst(0.0),
            den: T::cst(1.0),
        };
    }
    // For ε ≥ 1e−3, D ≳ 0.02, so 1 − x and a − x = (a − 1) + (1 − x) keep their precision
    // without expm1/log1p.
    let x = (-(m * (bm1 + 1.0).ln())).exp();
    stokes_fraction(am1, x)
}

/// `(a − 1, b − 1)` of the SPEC pile form.
#[inline]
fn stokes_ab<T: Real>(r: T, t: T, eps: T) -> (T, T) {
    let d2 = (r + t + 1.0) * (r - t + 1.0) * (t - r + 1.0) * eps;
    let d = if d2.re() > 0.0 {
        d2.sqrt()
    } else {
        T::cst(0.0)
    };
    // 1/(2r) = 2t·w and 1/(2t) = 2r·w with w = 1/(4rt): one division.
    let w = (r * t * 4.0).recip();
    let am1 = (eps * (t - r + 1.0) + d) * (t * 2.0) * w;
    let bm1 = (eps * (r - t + 1.0) + d) * (r * 2.0) * w;
    (am1, bm1)
}

/// The SPEC pile fraction from `a − 1` and `x = b^{−m}`.
#[inline]
fn stokes_fraction<T: Real>(am1: T, x: T) -> PileFraction<T> {
    let a = am1 + 1.0;
    let one_minus_x = -x + 1.0;
    PileFraction {
        nr: a * one_minus_x * (x + 1.0),
        nt: x * am1 * (a + 1.0),
        den: (am1 + one_minus_x) * (a + x),
    }
}

/// The pile by the hyperbolic form through `q = u/s` and `w = s²` (valid for small `ε`,
/// including 0): `Rsub = m h(m²w)/((q+m) h((q+m)²w))`, `Tsub = q h(q²w)/((q+m) h((q+m)²w))`,
/// `h(z) = sinh(√z)/√z`.
#[inline]
fn pile_series<T: Real>(r: T, t: T, eps: T, m: T) -> PileFraction<T> {
    let two_t_eps = t * 2.0 + eps;
    let two_r_eps = r * 2.0 + eps;
    let u_arg = eps * two_t_eps / (r * 2.0); // cosh u − 1
    let s_arg = eps * two_r_eps / (t * 2.0); // cosh s − 1
    let gu = acosh1p_ratio(u_arg);
    let gs = acosh1p_ratio(s_arg);
    let q = (t * two_t_eps / (r * two_r_eps)).sqrt() * (gu / gs);
    let w = s_arg * gs * gs * 2.0;
    let qm = q + m;
    PileFraction {
        nr: m * sinhc_of_square(m * m * w),
        nt: q * sinhc_of_square(q * q * w),
        den: qm * sinhc_of_square(qm * qm * w),
    }
}

/// `x` with its value replaced by `v` exactly and its derivative kept.
#[inline]
fn with_value<T: Real>(x: T, v: f64) -> T {
    T::cst(v) + (x - T::cst(x.re()))
}

/// The pile as a fraction; see [`pile`].
#[inline]
fn pile_fraction<T: Real>(r: T, t: T, eps: T, m: T, lossless: bool) -> PileFraction<T> {
    if t.re() == 0.0 {
        return PileFraction {
            nr: r,
            nt: T::cst(0.0),
            den: T::cst(1.0),
        };
    }
    if lossless {
        // SPEC: Tsub = t/(t + (1 − t)m), Rsub = 1 − Tsub.
        let tr = t.re();
        let tsub = tr / (tr + (1.0 - tr) * m.re());
        let rsub = 1.0 - tsub;
        if r.eps() == 0.0 && t.eps() == 0.0 && eps.eps() == 0.0 && m.eps() == 0.0 {
            return PileFraction {
                nr: T::cst(rsub),
                nt: T::cst(tsub),
                den: T::cst(1.0),
            };
        }
        // Values from the SPEC formula, derivatives (including ∂/∂ε) from the series form.
        let f = pile_series(r, t, eps, m);
        let inv = f.den.recip();
        return PileFraction {
            nr: with_value(f.nr * inv, rsub),
            nt: with_value(f.nt * inv, tsub),
            den: T::cst(1.0),
        };
    }
    if eps.re() < PILE_SERIES_BELOW {
        pile_series(r, t, eps, m)
    } else {
        pile_stokes(r, t, eps, m)
    }
}

/// Reflectance and transmittance `(Rsub, Tsub)` of a pile of `m = N − 1` plates of reflectance
/// `r`, transmittance `t` and absorptance `eps = 1 − r − t` (SPEC §9, Stokes 1862), `m ≥ 0`
/// real. `lossless` marks `K == 0` exactly: values from the lossless formula
/// `Tsub = t/(t + (1 − t)m)`, derivatives from the series form (so they include the effect of
/// absorption). Never NaN for `0 ≤ t`, `0 < r < 1`, `eps ≥ 0`, `m ≥ 0`.
///
/// ```
/// use cuticle_models::prospect_d::pile;
/// // One extra plate (m = 1) is the plate itself.
/// let (r, t) = (0.3, 0.5);
/// let (rs, ts) = pile(r, t, 1.0 - r - t, 1.0, false);
/// assert!((rs - r).abs() < 1e-14 && (ts - t).abs() < 1e-14);
/// ```
#[inline]
pub fn pile<T: Real>(r: T, t: T, eps: T, m: T, lossless: bool) -> (T, T) {
    let f = pile_fraction(r, t, eps, m, lossless);
    let inv = f.den.recip();
    (f.nr * inv, f.nt * inv)
}

/// Leaf `(R, T)` in one band for parameters `p` in [`ProspectD`]'s order
/// `[n, cab, car, anth, cbrown, cw, cm, alpha_deg]` (SPEC §9). No range check (see
/// [`Model::check_params`]).
///
/// # Panics
/// Never; a slice shorter than 8 gives NaN outputs.
///
/// ```
/// use cuticle_models::prospect_d::{band, leaf_rt, ProspectParams};
/// let p = ProspectParams::default().to_array();
/// let (r, t) = leaf_rt(&band(800.0).unwrap(), &p);
/// assert!(r > 0.3 && t > 0.3 && r + t <= 1.0);
/// ```
pub fn leaf_rt<T: Real>(band: &Band, p: &[T]) -> (T, T) {
    let [n, cab, car, anth, cbrown, cw, cm, alpha_deg] = match *p {
        [a, b, c, d, e, f, g, h, ..] => [a, b, c, d, e, f, g, h],
        _ => return (T::cst(f64::NAN), T::cst(f64::NAN)),
    };
    let talf = top_transmittance(band, alpha_deg);
    leaf_core(band, n, [cab, car, anth, cbrown, cw, cm], talf)
}

/// `talf = tav(α, nr)`. At exactly 40° and 90° the value is the precomputed table value
/// (`talf40`, `t12`, accurate to an ulp), with the α-derivative, when asked for, from [`tav`];
/// elsewhere [`tav`] itself.
#[inline]
fn top_transmittance<T: Real>(band: &Band, alpha_deg: T) -> T {
    let a = alpha_deg.re();
    let table = if a == 40.0 {
        Some(band.talf40)
    } else if a == 90.0 {
        Some(band.t12)
    } else {
        None
    };
    match table {
        Some(v) if alpha_deg.eps() == 0.0 => T::cst(v),
        Some(v) => with_value(tav(alpha_deg * DEG, T::cst(band.nr)), v),
        None => tav(alpha_deg * DEG, T::cst(band.nr)),
    }
}

/// Degrees to radians.
const DEG: f64 = std::f64::consts::PI / 180.0;

/// `K = Σ C_i k_i / N` in one band (contents in the parameter order `cab … cm`).
#[inline]
fn absorption<T: Real>(band: &Band, inv_n: T, c: [T; 6]) -> T {
    absorption_terms(band.k, inv_n, c)
}

/// [`absorption`] from the six coefficients.
#[inline]
fn absorption_terms<T: Real>(k: [f64; 6], inv_n: T, c: [T; 6]) -> T {
    (c[0] * k[0] + c[1] * k[1] + c[2] * k[2] + c[3] * k[3] + c[4] * k[4] + c[5] * k[5]) * inv_n
}

/// The leaf from the first plate and the pile below it:
/// `R = Ra + Ta Rsub t/(1 − Rsub r)`, `T = Ta Tsub/(1 − Rsub r)`, with `Rsub = nr/den`,
/// `Tsub = nt/den`, so `1/(1 − Rsub r) = den/(den − r nr)`.
#[inline]
fn combine<T: Real>(pl: &Plate<T>, f: &PileFraction<T>) -> (T, T) {
    let inv = (f.den - pl.r * f.nr).recip();
    let refl = pl.ra + pl.ta * pl.t * f.nr * inv;
    let trans = pl.ta * f.nt * inv;
    (refl, trans)
}

/// The leaf after the top-face transmittance `talf` is known.
#[inline]
fn leaf_core<T: Real>(band: &Band, n: T, c: [T; 6], talf: T) -> (T, T) {
    let kk = absorption(band, n.recip(), c);
    let tau = layer_transmission(kk);
    let pl = plate(band, talf, tau);
    let f = pile_fraction(pl.r, pl.t, pl.eps, n - 1.0, kk.re() == 0.0);
    combine(&pl, &f)
}

/// Leaf reflectance and transmittance at all 2101 bands (400–2500 nm, see [`wavelengths`]),
/// written into `refl` and `trans`: the fast path for full spectra (no allocation, interface
/// terms precomputed, AVX2 where the CPU has it; the same numbers as [`ProspectD`]'s `eval` to a
/// few ulps: its ln/exp are the vectorizable [`crate::special::fastmath`] ones).
///
/// # Errors
/// [`ModelError::Shape`] unless both buffers hold [`N_BANDS`] values;
/// [`ModelError::Parameter`] for a parameter outside its range (with unit hints).
///
/// ```
/// use cuticle_models::prospect_d::{spectrum, ProspectParams, N_BANDS};
/// let (mut r, mut t) = (vec![0.0; N_BANDS], vec![0.0; N_BANDS]);
/// spectrum(&ProspectParams::default(), &mut r, &mut t).unwrap();
/// assert!(r.iter().zip(&t).all(|(a, b)| *a >= 0.0 && *b >= 0.0 && a + b <= 1.0));
/// ```
pub fn spectrum(p: &ProspectParams, refl: &mut [f64], trans: &mut [f64]) -> Result<(), ModelError> {
    if refl.len() != N_BANDS || trans.len() != N_BANDS {
        return Err(ModelError::Shape(format!(
            "prospect_d::spectrum needs buffers of {N_BANDS} bands, got {} and {}",
            refl.len(),
            trans.len()
        )));
    }
    p.validate()?;
    let tb = table::table().map_err(ModelError::Shape)?;
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { spectrum_avx2(p, &tb.cols, refl, trans) };
        return Ok(());
    }
    spectrum_chunks(p, &tb.cols, refl, trans);
    Ok(())
}

/// [`spectrum_chunks`] compiled for AVX2 (4-wide vectors; no FMA contraction, so the same
/// roundings as the portable build).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn spectrum_avx2(
    p: &ProspectParams,
    col: &table::Columns,
    refl: &mut [f64],
    trans: &mut [f64],
) {
    spectrum_chunks(p, col, refl, trans)
}

/// sin²α and cos α of the top face's cone half-angle (degrees), as `tav` forms them; once for
/// all bands of [`spectrum`] and `spectrum_grad`.
#[inline]
pub(crate) fn alpha_terms(alpha_deg: f64) -> (f64, f64) {
    let a = alpha_deg * DEG;
    let (s, c) = if a >= FRAC_PI_2 {
        (1.0, 0.0)
    } else {
        (a.sin(), a.cos())
    };
    (s * s, c)
}

/// The band loop of [`spectrum`] over validated parameters and full-size buffers.
#[inline(always)]
fn spectrum_chunks(p: &ProspectParams, col: &table::Columns, refl: &mut [f64], trans: &mut [f64]) {
    let c = [p.cab, p.car, p.anth, p.cbrown, p.cw, p.cm];
    let inv_n = p.n.recip();
    let m = p.n - 1.0;
    let (s2_alpha, c_alpha) = alpha_terms(p.alpha_deg);
    // The bands go through in chunks, one stage at a time over a chunk, with the same per-band
    // operations in the same order as `leaf_core` (hence the same results up to the last bits of
    // ln/exp). One
    // band's stages form a long dependency chain; short independent loops let the CPU overlap
    // bands, and the branch-free stages vectorize. The rare cases (K = 0, K ≥ 1/4 for τ;
    // K = 0, t = 0, ε < 1e−3 for the pile) are redone by the general per-band functions.
    const CHUNK: usize = 64;
    let mut kk = [0.0; CHUNK];
    let mut tau = [0.0; CHUNK];
    let mut talf = [0.0; CHUNK];
    let (mut ra, mut ta, mut r, mut t, mut eps) = (
        [0.0; CHUNK],
        [0.0; CHUNK],
        [0.0; CHUNK],
        [0.0; CHUNK],
        [0.0; CHUNK],
    );
    let (mut am1, mut bb, mut xs) = ([0.0; CHUNK], [0.0; CHUNK], [0.0; CHUNK]);
    let mut ex = [0.0; CHUNK];
    let (mut nr, mut nt, mut den) = ([0.0; CHUNK], [0.0; CHUNK], [0.0; CHUNK]);
    for (start, (refl, trans)) in (0..N_BANDS)
        .step_by(CHUNK)
        .zip(refl.chunks_mut(CHUNK).zip(trans.chunks_mut(CHUNK)))
    {
        let len = refl.len();
        let end = start + len;
        let kc: [&[f64]; 6] = std::array::from_fn(|j| &col.k[j][start..end]);
        // K.
        for (i, k) in kk[..len].iter_mut().enumerate() {
            let kj = [kc[0][i], kc[1][i], kc[2][i], kc[3][i], kc[4][i], kc[5][i]];
            *k = absorption_terms(kj, inv_n, c);
        }
        // τ = 2E₃(K): the series for 0 < K < 1/4 on every band, then the other cases.
        for (l, &k) in xs[..len].iter_mut().zip(&kk[..len]) {
            *l = ln_fast(k);
        }
        for (tu, (&k, &l)) in tau[..len].iter_mut().zip(kk[..len].iter().zip(&xs[..len])) {
            *tu = 2.0 * expn_small_with_ln(3, k, l);
        }
        for (tu, &k) in tau[..len].iter_mut().zip(&kk[..len]) {
            if !(ln_in_domain(k) && k < 0.25) {
                *tu = layer_transmission(k);
            }
        }
        // talf.
        if p.alpha_deg == 40.0 {
            talf[..len].copy_from_slice(&col.talf40[start..end]);
        } else if p.alpha_deg == 90.0 {
            talf[..len].copy_from_slice(&col.t12[start..end]);
        } else {
            for (v, &n) in talf[..len].iter_mut().zip(&col.nr[start..end]) {
                *v = tav_sc(s2_alpha, c_alpha, n);
            }
        }
        // Plate.
        for i in 0..len {
            let j = start + i;
            let q = plate_terms(
                col.t12[j], col.t21[j], col.r12[j], col.r21[j], talf[i], tau[i],
            );
            (ra[i], ta[i], r[i], t[i], eps[i]) = (q.ra, q.ta, q.r, q.t, q.eps);
        }
        // Pile, SPEC form: a − 1 and b, then x = b^{−m}, then the fraction.
        for i in 0..len {
            let (a1, b1) = stokes_ab(r[i], t[i], eps[i]);
            am1[i] = a1;
            bb[i] = b1 + 1.0;
        }
        for (x, &bi) in xs[..len].iter_mut().zip(&bb[..len]) {
            *x = -(m * ln_fast(bi));
        }
        for (e, &x) in ex[..len].iter_mut().zip(&xs[..len]) {
            *e = exp_fast(x);
        }
        for i in 0..len {
            let f = stokes_fraction(am1[i], ex[i]);
            (nr[i], nt[i], den[i]) = (f.nr, f.nt, f.den);
        }
        // Pile, the other cases.
        for i in 0..len {
            let k0 = kk[i] == 0.0;
            let fast_ok = ln_in_domain(bb[i]) && exp_in_domain(xs[i]);
            if k0 || t[i] == 0.0 || eps[i] < PILE_SERIES_BELOW || !fast_ok {
                let f = pile_fraction(r[i], t[i], eps[i], m, k0);
                (nr[i], nt[i], den[i]) = (f.nr, f.nt, f.den);
            }
        }
        // Leaf.
        for i in 0..len {
            let q = Plate {
                ra: ra[i],
                ta: ta[i],
                r: r[i],
                t: t[i],
                eps: eps[i],
            };
            let f = PileFraction {
                nr: nr[i],
                nt: nt[i],
                den: den[i],
            };
            (refl[i], trans[i]) = combine(&q, &f);
        }
    }
}

/// The registry entry: PROSPECT-D leaf reflectance and transmittance per wavelength.
#[derive(Clone, Copy, Debug, Default)]
pub struct ProspectD;

/// The unit hint for a value above the range of `cw` or `cm` (the usual mistakes).
fn unit_hint(name: &str) -> Option<&'static str> {
    match name {
        "cw" => Some(
            "EWT is in g cm⁻² (0.012 g cm⁻² = 120 µm of water); did you give mg cm⁻² or µm?",
        ),
        "cm" => Some(
            "LMA is in g cm⁻² (0.009 g cm⁻² = 90 g m⁻² = 9 mg cm⁻²); did you give mg cm⁻² or g m⁻²?",
        ),
        _ => None,
    }
}

impl ProspectD {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes(ID, p, PARAMS.len(), geoms, out, OUTPUTS.len())?;
        let t = table::table().map_err(ModelError::Shape)?;
        for (g, o) in geoms.iter().zip(out.chunks_exact_mut(OUTPUTS.len())) {
            let b = band_in(&t.bands, g.wavelength_nm)?;
            let (r, tr) = leaf_rt(&b, p);
            o[0] = r;
            o[1] = tr;
        }
        Ok(())
    }
}

impl ProspectD {
    /// The f64 evaluation through [`spectrum`] when the geometries are many whole-nm bands
    /// (a measured spectrum): one vectorised 2101-band pass, then a pick per geometry. `None`
    /// (use the per-band path) for few geometries, a wavelength between table rows or out of
    /// range, or parameters [`spectrum`] refuses — so errors and edge cases are the per-band
    /// path's. The values agree with it to a few ulps (its ln/exp are the fast ones).
    fn eval_fast(&self, p: &[f64], geoms: &[Geometry], out: &mut [f64]) -> Option<()> {
        /// Below this many geometries the per-band path is as fast (a full spectrum is ~30 µs).
        const MIN_GEOMS: usize = 200;
        if geoms.len() < MIN_GEOMS || out.len() != 2 * geoms.len() {
            return None;
        }
        let params = ProspectParams::from_slice(p).ok()?;
        thread_local! {
            static BUF: std::cell::RefCell<(Vec<f64>, Vec<f64>, Vec<usize>)> =
                std::cell::RefCell::new((vec![0.0; N_BANDS], vec![0.0; N_BANDS], Vec::new()));
        }
        BUF.with(|b| {
            let (r, t, idx) = &mut *b.borrow_mut();
            // Table rows first, so a refused wavelength costs no spectrum. A measured spectrum
            // is usually one run of consecutive whole-nm bands: then the pick is a copy.
            let row = |w: f64| -> Option<usize> {
                let x = w - WAVELENGTH_MIN_NM;
                // `x as usize` saturates (NaN → 0), so the round trip also rejects those.
                let i = x as usize;
                (x >= 0.0 && i as f64 == x && i < N_BANDS).then_some(i)
            };
            let i0 = row(geoms[0].wavelength_nm)?;
            // Without short-circuit, so the comparison vectorizes.
            let run = i0 + geoms.len() <= N_BANDS
                && geoms
                    .iter()
                    .zip(&WAVELENGTHS[i0..])
                    .fold(true, |ok, (g, &w)| ok & (g.wavelength_nm == w));
            if !run {
                idx.clear();
                for g in geoms {
                    idx.push(row(g.wavelength_nm)?);
                }
            }
            spectrum(&params, r, t).ok()?;
            if run {
                let (r, t) = (&r[i0..i0 + geoms.len()], &t[i0..i0 + geoms.len()]);
                for ((o, &ri), &ti) in out.chunks_exact_mut(2).zip(r).zip(t) {
                    o[0] = ri;
                    o[1] = ti;
                }
            } else {
                for (o, &i) in out.chunks_exact_mut(2).zip(idx.iter()) {
                    o[0] = r[i];
                    o[1] = t[i];
                }
            }
            Some(())
        })
    }
}

impl Model for ProspectD {
    fn id(&self) -> &'static str {
        ID
    }
    fn summary(&self) -> &'static str {
        "PROSPECT-D leaf reflectance and transmittance, 400–2500 nm (Féret et al. 2017)"
    }
    fn params(&self) -> &'static [ParamSpec] {
        PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &[Input::Wavelength]
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        OUTPUTS
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            spectral: true,
            polarized: false,
            angular: false,
        }
    }
    fn check_params(&self, p: &[f64]) -> Result<(), ModelError> {
        match check_ranges(ID, PARAMS, p) {
            Err(ModelError::Parameter {
                model,
                name,
                value,
                reason,
            }) => {
                let max = PARAMS
                    .iter()
                    .find(|s| s.name == name)
                    .map_or(f64::INFINITY, |s| s.max);
                let reason = match unit_hint(&name) {
                    Some(h) if value > max => format!("{h} The value is {reason}"),
                    _ => reason,
                };
                Err(ModelError::Parameter {
                    model,
                    name,
                    value,
                    reason,
                })
            }
            other => other,
        }
    }
    fn check_geometry(&self, g: &Geometry) -> Result<(), ModelError> {
        if (WAVELENGTH_MIN_NM..=WAVELENGTH_MAX_NM).contains(&g.wavelength_nm) {
            Ok(())
        } else {
            Err(wavelength_error(g.wavelength_nm))
        }
    }
    fn eval(&self, p: &[f64], geoms: &[Geometry], out: &mut [f64]) -> Result<(), ModelError> {
        match self.eval_fast(p, geoms, out) {
            Some(()) => Ok(()),
            None => self.eval_t(p, geoms, out),
        }
    }
    fn eval_dual(
        &self,
        p: &[crate::scalar::Dual],
        geoms: &[Geometry],
        out: &mut [crate::scalar::Dual],
    ) -> Result<(), ModelError> {
        self.eval_t(p, geoms, out)
    }
    fn eval_dual4(
        &self,
        p: &[crate::dualn::Dual4],
        geoms: &[Geometry],
        out: &mut [crate::dualn::Dual4],
    ) -> Result<(), ModelError> {
        self.eval_t(p, geoms, out)
    }
}
