//! `ghs` — Generalized Harvey–Shack surface scatter of a Gaussian random surface (SPEC §5),
//! exact series route (no FFT).
//!
//! # Equations
//!
//! Hats are lengths divided by λ; directions are direction cosines α = sinθ cosφ,
//! β = sinθ sinφ, γ = cosθ (SPEC §1). The specular direction of incidence θi sits at
//! (α, β) = (−sinθi, 0) (φ = 0 is backscatter, so specular is θr = θi at φ = π), and
//! ρ = √((α + sinθi)² + β²) is the distance from it.
//!
//! - σrel from [`crate::roughness::sigma_rel`] (Marcum Q, SPEC §4), at the incidence angle.
//! - a²(γs) = [2π(γi + γs)σ̂rel]², A = exp(−a²(γi)), B(γs) = 1 − exp(−a²(γs)), TIS = B(γi).
//! - S(α, β) = B(γs)·F{G}(ρ) with the exact Gaussian-ACV series ([`series`]):
//!   F{G}(ρ) = Σ_{m≥1} [a^{2m}/(m!(e^{a²} − 1))]·(π l̂c²/m)·exp(−π² l̂c² ρ²/m).
//! - K(γi) = B(γi)/∬_{α²+β²≤1} S dα dβ by adaptive 2-D quadrature ([`knorm`]).
//! - ASF = K·S (sr⁻¹ per unit projected solid angle; the coherent δ term A·δ is reported
//!   separately as `specular_fraction`), BRDF = R(θi)·K·S, BRF = π·BRDF, R = Fresnel (or
//!   thin-film, via the kernels) reflectance at θi.
//!
//! Invariants (all tested): A + B = 1; ∬K·S dα dβ = B (to ~1e-14 against an independent
//! quadrature); S ≥ 0 and even in β; σ → 0 gives the first-order Rayleigh–Rice shape
//! (PSD-shaped, ∝ σ², with obliquity (γi + γs)² in place of Rayleigh–Rice's 4γiγs, equal at
//! the specular direction); at normal incidence and large roughness the exponent is −tan²β/m²
//! with m = 2σ/lc (geometric optics); at θi = 0 and extreme roughness
//! ASF → 1/[2π(ln 2 − ½)(1 + cosθs)²]. **GHS is not reciprocal** (K and σrel depend on θi), and
//! a test asserts that it is not.
//!
//! K ≥ 1 and grows with θi **up to a turnover angle** (≈ 50° for lc/λ ≈ 0.65, 65–70° for the
//! thesis surface σs = 50 nm, lc = 1200 nm at 550 nm, beyond 85° for lc/λ ≳ 9). Past it K falls,
//! below 1 near grazing (0.71 at 80° for the thesis surface): with K = B(γi)/∬B(γs)F{G}, views
//! with γs > γi carry a larger B(γs) than the specular one, which near grazing outweighs the
//! part of F{G} lost outside the unit disc. SPEC §5's "K ≥ 1, growing with θi" holds only below
//! the turnover; energy is conserved at every angle (∬K·S = B is tested up to θi = 85°).
//!
//! | name | symbol | unit | default | range | meaning |
//! |---|---|---|---|---|---|
//! | `sigma_nm` | σs | nm | 50 | [0, 2000] | rms surface height |
//! | `lc_nm` | lc | nm | 1200 | [10, 1e5] | Gaussian correlation length |
//! | `n_w` | n_w | – | 1.5 | [1, 4] | wax refractive index, for the bare Fresnel R(θi) |
//!
//! Geometry: `theta_i_deg` (< 90°), `theta_r_deg`, `phi_deg`, `wavelength_nm`. Outputs: `asf`
//! (K·S, sr⁻¹, no δ, no R), `brdf` (R·K·S, sr⁻¹), `brf` (π·R·K·S), `specular_fraction` (A),
//! `k_norm` (K), `sigma_rel_nm` (σrel).
//!
//! # Cost
//!
//! Within one [`Model::eval`] call, σrel and K are computed once per distinct (λ, θi) and
//! shared by every direction; K is computed to relative tolerance [`K_RTOL`] = 1e-8 (achieved
//! error ≤ 6e-12 against a 1e-13 evaluation over the thesis cube's 252 incidences at σs 50 nm,
//! lc 1200 nm; the QUADPACK estimate is pessimistic). The scatter function at one direction is a series of about 20
//! terms for a² ≈ 1 (≈ 17a for large a²): ~0.2–0.6 µs per direction, ~15–90 µs per K at 1e-8
//! for leaf-like surfaces (release build, ad hoc timing on a shared 2-core machine).
//!
//! # Routes
//!
//! This module is the exact Gaussian-ACV route ([`series`], [`knorm`]). [`numeric`] computes
//! F{G} and K for any isotropic correlation function by Hankel transforms (one per distinct γs,
//! at the requested ρ), validated against the series for the Gaussian surface and against an
//! exact series for the exponential ACV; it is ~100× slower and f64-only. Its surfaces beyond
//! the Gaussian and exponential ACV — the ABC / K-correlation PSD (Matérn ACV, [`special`]) and
//! a tabulated PSD with its ACV by numerical Hankel transform — are in [`surfaces`], and
//! [`numeric_models`] has the registry entries `ghs_exponential` and `ghs_abc`. The 2-D FFT
//! route lives in the engine crate (`cuticle::ghs_fft`, rustfft).
//!
//! References: A. Krywonos, *Predicting surface scatter using a linear systems formulation of
//! non-paraxial scalar diffraction*, PhD thesis, Univ. Central Florida (2006); A. Krywonos,
//! J. E. Harvey, N. Choi, "Linear systems formulation of scattering theory for rough surfaces
//! with arbitrary incident and scattering angles", *J. Opt. Soc. Am. A* 28 (2011) 1121; thesis
//! eqs. (T14)–(T24), (T31).

pub mod knorm;
pub mod numeric;
pub mod numeric_models;
pub mod quad;
pub mod series;
pub mod special;
pub mod surfaces;

use crate::forward_eval;
use crate::fresnel::unpolarized_air;
use crate::model::{
    check_geometry_default, check_shapes, Capabilities, Geometry, Input, Model, ModelError,
    OutputSpec, ParamSpec,
};
use crate::roughness::sigma_rel;
use crate::scalar::Real;
use knorm::{e_ratio_t, k_norm_t, KNorm};
use series::s_hat;
use std::collections::HashMap;
use std::f64::consts::PI;

/// Relative tolerance of K used by the registry model.
pub const K_RTOL: f64 = 1e-8;
/// Relative truncation tolerance of the F{G} series for ASF values (the tail bound keeps the
/// truncation error below it; 1e-13 is ~500 ulp, far below any measurement's resolution).
pub const SERIES_RTOL: f64 = 1e-13;

/// Direction-cosine distance ρ from the specular point of incidence θi to the view (θr, φ)
/// (rad; φ = 0 backscatter): ρ² = (sinθr cosφ + sinθi)² + (sinθr sinφ)².
#[inline]
pub fn specular_distance(theta_i: f64, theta_r: f64, phi: f64) -> f64 {
    let sr = theta_r.sin();
    let da = sr * phi.cos() + theta_i.sin();
    let db = sr * phi.sin();
    (da * da + db * db).sqrt()
}

/// a²(γs) = [2π(γi + γs)σ̂rel]² (SPEC §5), σ̂rel = σrel/λ.
#[inline]
pub fn a2<T: Real>(sigma_rel_hat: T, gamma_i: f64, gamma_s: f64) -> T {
    (sigma_rel_hat * (2.0 * PI * (gamma_i + gamma_s))).sq()
}

/// Ŝ = S/a² for any [`Real`] (see [`series::s_hat`]); ρ is geometry.
#[inline]
pub fn s_hat_t<T: Real>(a2: T, lc_hat: T, rho: f64, rtol: f64) -> T {
    let d = a2.eps() != 0.0 || lc_hat.eps() != 0.0;
    let v = s_hat(a2.re(), lc_hat.re(), rho, rtol, d);
    if !d {
        return T::cst(v.value);
    }
    a2.chain(v.value, v.d_a2) + lc_hat.chain(0.0, v.d_lc_hat)
}

/// The unnormalized scatter function S(α, β) = B(γs)·F{G}(ρ) = a²(γs)·Ŝ (SPEC §5), for
/// σrel and lc in nm, angles in rad, λ in nm.
pub fn scatter_s<T: Real>(
    sigma_rel_nm: T,
    lc_nm: T,
    theta_i: f64,
    theta_r: f64,
    phi: f64,
    lambda_nm: f64,
) -> T {
    let a = a2(sigma_rel_nm / lambda_nm, theta_i.cos(), theta_r.cos());
    let rho = specular_distance(theta_i, theta_r, phi);
    a * s_hat_t(a, lc_nm / lambda_nm, rho, SERIES_RTOL)
}

/// Everything that depends only on (σs, lc, λ, θi): computed once, then
/// [`GhsIncidence::asf`] evaluates any number of view directions.
#[derive(Clone, Debug)]
pub struct GhsIncidence<T> {
    /// Incidence zenith θi (rad).
    pub theta_i: f64,
    /// Wavelength (nm).
    pub lambda_nm: f64,
    /// σrel (nm).
    pub sigma_rel_nm: T,
    /// σ̂rel = σrel/λ.
    pub sigma_rel_hat: T,
    /// l̂c = lc/λ.
    pub lc_hat: T,
    /// a²(γi) = (4π cosθi σ̂rel)².
    pub a2_i: T,
    /// K(γi).
    pub k: T,
    /// The quadrature report for K.
    pub k_report: KNorm,
}

impl<T: Real> GhsIncidence<T> {
    /// Prepare σrel and K for one incidence angle θi ∈ [0, π/2) (rad) and wavelength (nm),
    /// with K to relative tolerance `k_rtol`.
    ///
    /// # Errors
    /// `ModelError::Geometry` for θi ≥ 90° (TIS and K degenerate at grazing incidence) or if the
    /// quadrature for K does not reach its tolerance.
    pub fn new(
        sigma_nm: T,
        lc_nm: T,
        theta_i: f64,
        lambda_nm: f64,
        k_rtol: f64,
    ) -> Result<Self, ModelError> {
        if !(0.0..std::f64::consts::FRAC_PI_2).contains(&theta_i) {
            return Err(grazing_error(theta_i));
        }
        let s_rel = sigma_rel(sigma_nm, lc_nm, T::cst(theta_i), T::cst(lambda_nm));
        let sh = s_rel / lambda_nm;
        let lh = lc_nm / lambda_nm;
        let (k, rep) = k_norm_t(sh, lh, theta_i, k_rtol);
        if !rep.converged || !k.re().is_finite() {
            return Err(ModelError::Geometry {
                model: "ghs",
                field: "theta_i_deg",
                value: theta_i.to_degrees(),
                reason: format!(
                    "the GHS renormalization K did not reach relative tolerance {k_rtol:e} \
                     (σrel/λ = {}, lc/λ = {}); use a smaller incidence angle or report this case",
                    sh.re(),
                    lh.re()
                ),
            });
        }
        Ok(Self {
            theta_i,
            lambda_nm,
            sigma_rel_nm: s_rel,
            sigma_rel_hat: sh,
            lc_hat: lh,
            a2_i: a2(sh, theta_i.cos(), theta_i.cos()),
            k,
            k_report: rep,
        })
    }

    /// Coherent (specular) fraction A = exp(−a²(γi)).
    pub fn specular_fraction(&self) -> T {
        (-self.a2_i).exp()
    }

    /// TIS = B(γi) = 1 − A, computed as a²·E(a²) (no cancellation for small a²).
    pub fn tis(&self) -> T {
        self.a2_i * e_ratio_t(self.a2_i)
    }

    /// S at view (θr, φ) (rad).
    pub fn s(&self, theta_r: f64, phi: f64) -> T {
        let a = a2(self.sigma_rel_hat, self.theta_i.cos(), theta_r.cos());
        let rho = specular_distance(self.theta_i, theta_r, phi);
        a * s_hat_t(a, self.lc_hat, rho, SERIES_RTOL)
    }

    /// ASF at a view given by γs = cos θr and its direction-cosine distance ρ from the
    /// specular point ([`specular_distance`]), for callers that already have the trigonometry.
    #[inline]
    pub fn asf_at(&self, gamma_s: f64, rho: f64) -> T {
        let a = a2(self.sigma_rel_hat, self.theta_i.cos(), gamma_s);
        self.k * (a * s_hat_t(a, self.lc_hat, rho, SERIES_RTOL))
    }

    /// ASF = K·S at view (θr, φ) (rad), sr⁻¹ per unit projected solid angle, without R and δ.
    pub fn asf(&self, theta_r: f64, phi: f64) -> T {
        self.k * self.s(theta_r, phi)
    }

    /// ASF with the series truncated at relative tail tolerance `series_rtol` instead of
    /// [`SERIES_RTOL`] (the truncation knob of the speed-versus-accuracy study; the tail bound
    /// of [`series::s_hat`] keeps the relative error below `series_rtol`).
    pub fn asf_with(&self, theta_r: f64, phi: f64, series_rtol: f64) -> T {
        let a = a2(self.sigma_rel_hat, self.theta_i.cos(), theta_r.cos());
        let rho = specular_distance(self.theta_i, theta_r, phi);
        self.k * (a * s_hat_t(a, self.lc_hat, rho, series_rtol))
    }
}

fn grazing_error(theta_i: f64) -> ModelError {
    ModelError::Geometry {
        model: "ghs",
        field: "theta_i_deg",
        value: theta_i.to_degrees(),
        reason: "GHS needs an incidence zenith in [0, 90) deg: at grazing incidence B(γi) = 0 \
                 and K is undefined"
            .into(),
    }
}

const PARAMS: &[ParamSpec] = &[
    ParamSpec::new(
        "sigma_nm",
        "σs",
        "nm",
        50.0,
        0.0,
        2000.0,
        "rms surface height of the Gaussian random surface",
    ),
    ParamSpec::new(
        "lc_nm",
        "lc",
        "nm",
        1200.0,
        10.0,
        1e5,
        "Gaussian correlation length",
    ),
    ParamSpec::new(
        "n_w",
        "n_w",
        "–",
        1.5,
        1.0,
        4.0,
        "wax refractive index (bare Fresnel reflectance R at θi)",
    ),
];
const OUTPUTS: &[OutputSpec] = &[
    OutputSpec::new(
        "asf",
        "sr⁻¹",
        "angle spread function K·S per unit projected solid angle (no δ, no R)",
    ),
    OutputSpec::new("brdf", "sr⁻¹", "scatter BRDF R(θi)·K·S"),
    OutputSpec::new("brf", "–", "scatter reflectance factor π·R(θi)·K·S"),
    OutputSpec::new(
        "specular_fraction",
        "–",
        "coherent fraction A = exp(−(4π cosθi σrel/λ)²)",
    ),
    OutputSpec::new("k_norm", "–", "renormalization K(γi) ≥ 1"),
    OutputSpec::new("sigma_rel_nm", "nm", "relevant roughness σrel at θi"),
];

/// Registry entry for the GHS scatter of a Gaussian surface with bare-Fresnel R.
#[derive(Clone, Copy, Debug, Default)]
pub struct Ghs;

impl Ghs {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes(self.id(), p, PARAMS.len(), geoms, out, OUTPUTS.len())?;
        let (sigma, lc, n_w) = (p[0], p[1], p[2]);
        // K and σrel once per distinct (λ, θi) in this batch.
        let mut index: HashMap<(u64, u64), usize> = HashMap::new();
        let mut cache: Vec<(GhsIncidence<T>, T)> = Vec::new();
        for (g, o) in geoms.iter().zip(out.chunks_exact_mut(OUTPUTS.len())) {
            let key = (g.wavelength_nm.to_bits(), g.theta_i.to_bits());
            let i = match index.get(&key) {
                Some(&i) => i,
                None => {
                    let inc = GhsIncidence::new(sigma, lc, g.theta_i, g.wavelength_nm, K_RTOL)?;
                    let r = unpolarized_air(n_w, T::cst(g.theta_i));
                    cache.push((inc, r));
                    index.insert(key, cache.len() - 1);
                    cache.len() - 1
                }
            };
            let (inc, r) = &cache[i];
            let asf = inc.asf(g.theta_r, g.phi);
            let brdf = *r * asf;
            o[0] = asf;
            o[1] = brdf;
            o[2] = brdf * PI;
            o[3] = inc.specular_fraction();
            o[4] = inc.k;
            o[5] = inc.sigma_rel_nm;
        }
        Ok(())
    }
}

impl Model for Ghs {
    fn id(&self) -> &'static str {
        "ghs"
    }
    fn summary(&self) -> &'static str {
        "Generalized Harvey–Shack scatter of a Gaussian random surface (exact series, K by quadrature)"
    }
    fn params(&self) -> &'static [ParamSpec] {
        PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &Input::ALL
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        OUTPUTS
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            spectral: true,
            polarized: false,
            angular: true,
        }
    }
    fn check_geometry(&self, g: &Geometry) -> Result<(), ModelError> {
        check_geometry_default(self.id(), self.inputs(), g)?;
        if g.theta_i >= std::f64::consts::FRAC_PI_2 {
            return Err(grazing_error(g.theta_i));
        }
        Ok(())
    }
    forward_eval!();
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod truncation_tests {
    use super::*;

    #[test]
    fn ghs_asf_with_truncation_error_below_its_tolerance() {
        let inc = GhsIncidence::<f64>::new(71.67, 1200.0, 0.8, 550.0, 1e-10).unwrap();
        for &rtol in &[1e-2, 1e-4, 1e-8, 1e-12] {
            for &(tr, ph) in &[(0.8, PI), (0.5, 2.9), (0.2, 0.3), (1.2, 3.0)] {
                let full = inc.asf(tr, ph);
                let cut = inc.asf_with(tr, ph, rtol);
                assert!(
                    cut <= full * (1.0 + 1e-15),
                    "the series has only positive terms"
                );
                assert!((full - cut) <= rtol * full, "rtol {rtol}: {cut} vs {full}");
            }
        }
        assert_eq!(inc.asf_with(0.5, 2.9, SERIES_RTOL), inc.asf(0.5, 2.9));
    }
}
