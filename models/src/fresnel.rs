//! `fresnel` — reflection at a smooth interface, complex index allowed (SPEC §3).
//!
//! With the tangential invariant `s = n₀ sin θ₀` and `qⱼ = nⱼ cos θⱼ = √(nⱼ² − s²)`
//! (principal root, so `Im qⱼ ≥ 0`: decaying field for `k ≥ 0` and for total internal reflection):
//!
//! - `r_s = (q₀ − q₁)/(q₀ + q₁)` (s ≡ ⊥ ≡ TE),
//! - `r_p = (n₁² q₀ − n₀² q₁)/(n₁² q₀ + n₀² q₁)` (p ≡ ∥ ≡ TM; equal to
//!   `(n₁c₀ − n₀c₁)/(n₁c₀ + n₀c₁)` of SPEC §3),
//! - `R_s = |r_s|²`, `R_p = |r_p|²`, `F = (R_s + R_p)/2`.
//!
//! The thesis (T29) prints the p formula under the ⊥ label; here s is the larger one, as its text
//! means. Cook–Torrance's F(n, θa) (T13) is this `F` at angle θa.
//!
//! | name | symbol | unit | default | range | meaning |
//! |---|---|---|---|---|---|
//! | `n` | n | – | 1.5 | [1, 4] | real part of the index of the second medium (ambient: air, n₀ = 1) |
//! | `k` | k | – | 0 | [0, 10] | extinction coefficient (imaginary part, ≥ 0 absorbs) |
//!
//! Geometry: `theta_i_deg` (angle of incidence). Outputs: `Rs`, `Rp`, `F`, `rs_re`, `rs_im`,
//! `rp_re`, `rp_im`.
//!
//! References: Born & Wolf, *Principles of Optics*, §1.5.2 (eqs. 20–21) and §14.2 (absorbing media).

use crate::complex::Complex;
use crate::forward_eval;
use crate::model::{
    check_shapes, Capabilities, Geometry, Input, Model, ModelError, OutputSpec, ParamSpec,
};
use crate::scalar::Real;

/// Normal component `n cos θ = √(n² − s²)` with `Im ≥ 0`, for tangential invariant `s = n₀ sin θ₀`.
#[inline]
pub fn normal_component<T: Real>(n: Complex<T>, s: T) -> Complex<T> {
    let n2 = n * n;
    Complex::new(n2.re - s * s, n2.im).sqrt()
}

/// Amplitude coefficients `(r_s, r_p)` for the interface from medium `n0` to `n1`, given the
/// normal components `q0 = n0 cos θ0`, `q1 = n1 cos θ1` (see [`normal_component`]).
#[inline]
pub fn interface_r<T: Real>(
    n0: Complex<T>,
    q0: Complex<T>,
    n1: Complex<T>,
    q1: Complex<T>,
) -> (Complex<T>, Complex<T>) {
    let rs = (q0 - q1) / (q0 + q1);
    let a = n1 * n1 * q0;
    let b = n0 * n0 * q1;
    let rp = (a - b) / (a + b);
    (rs, rp)
}

/// Amplitude coefficients from air (n₀ = 1) onto a medium `n + ik` at incidence `theta` (rad).
#[inline]
pub fn amplitudes_air<T: Real>(n: T, k: T, theta: T) -> (Complex<T>, Complex<T>) {
    let n0 = Complex::cst(1.0, 0.0);
    let n1 = Complex::new(n, k);
    let s = theta.sin();
    let q0 = Complex::real(theta.cos());
    let q1 = normal_component(n1, s);
    interface_r(n0, q0, n1, q1)
}

/// Power reflectances `(R_s, R_p)` from air onto `n + ik` at incidence `theta` (rad).
#[inline]
pub fn reflectance_air<T: Real>(n: T, k: T, theta: T) -> (T, T) {
    let (rs, rp) = amplitudes_air(n, k, theta);
    (rs.norm_sqr(), rp.norm_sqr())
}

/// Power reflectances `(R_s, R_p)` from air onto a real index `n` at the angle with cosine
/// `cos_t` and squared sine `sin2_t` (real arithmetic: for callers that have the angle's
/// trigonometry, not the angle). Same values as [`reflectance_air`] with `k = 0` to rounding.
#[inline]
pub fn reflectance_air_real<T: Real>(n: T, cos_t: f64, sin2_t: f64) -> (T, T) {
    let n2 = n * n;
    let w = (n2 - sin2_t).sqrt(); // n cos θt
    let rs = (-w + cos_t) / (w + cos_t);
    let nc = n2 * cos_t;
    let rp = (nc - w) / (nc + w);
    (rs * rs, rp * rp)
}

/// Unpolarized reflectance `F = (R_s + R_p)/2` from air onto a real index `n` at `theta` (rad).
#[inline]
pub fn unpolarized_air<T: Real>(n: T, theta: T) -> T {
    let (rs, rp) = reflectance_air(n, T::cst(0.0), theta);
    (rs + rp) * 0.5
}

/// Power transmittances `(t21_s, t21_p) = 1 − R(θr)` of a lossless interface (reciprocity;
/// SPEC §3, (T43–T44) corrected): light leaving the leaf through the cuticle towards view θr.
#[inline]
pub fn transmittance_out<T: Real>(n: T, theta_r: T) -> (T, T) {
    let (rs, rp) = reflectance_air(n, T::cst(0.0), theta_r);
    (T::cst(1.0) - rs, T::cst(1.0) - rp)
}

const PARAMS: &[ParamSpec] = &[
    ParamSpec::new(
        "n",
        "n",
        "–",
        1.5,
        1.0,
        4.0,
        "real part of the refractive index (ambient is air)",
    ),
    ParamSpec::new(
        "k",
        "k",
        "–",
        0.0,
        0.0,
        10.0,
        "extinction coefficient (≥ 0 absorbs)",
    ),
];
const OUTPUTS: &[OutputSpec] = &[
    OutputSpec::new("Rs", "–", "s (TE, ⊥) power reflectance |r_s|²"),
    OutputSpec::new("Rp", "–", "p (TM, ∥) power reflectance |r_p|²"),
    OutputSpec::new("F", "–", "unpolarized reflectance (Rs + Rp)/2"),
    OutputSpec::new("rs_re", "–", "Re r_s"),
    OutputSpec::new("rs_im", "–", "Im r_s"),
    OutputSpec::new("rp_re", "–", "Re r_p"),
    OutputSpec::new("rp_im", "–", "Im r_p"),
];

/// Registry entry for [`amplitudes_air`].
#[derive(Clone, Copy, Debug, Default)]
pub struct Fresnel;

impl Fresnel {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes(self.id(), p, PARAMS.len(), geoms, out, OUTPUTS.len())?;
        for (g, o) in geoms.iter().zip(out.chunks_exact_mut(OUTPUTS.len())) {
            let (rs, rp) = amplitudes_air(p[0], p[1], T::cst(g.theta_i));
            let (a, b) = (rs.norm_sqr(), rp.norm_sqr());
            o[0] = a;
            o[1] = b;
            o[2] = (a + b) * 0.5;
            o[3] = rs.re;
            o[4] = rs.im;
            o[5] = rp.re;
            o[6] = rp.im;
        }
        Ok(())
    }
}

impl Model for Fresnel {
    fn id(&self) -> &'static str {
        "fresnel"
    }
    fn summary(&self) -> &'static str {
        "smooth interface from air, complex index: s/p amplitudes and power reflectances"
    }
    fn params(&self) -> &'static [ParamSpec] {
        PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &[Input::ThetaI]
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        OUTPUTS
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            spectral: false,
            polarized: true,
            angular: true,
        }
    }
    forward_eval!();
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn fresnel_normal_incidence_closed_form() {
        for n in [1.0, 1.33, 1.5, 2.4, 4.0] {
            let (rs, rp) = reflectance_air(n, 0.0, 0.0);
            let r0 = ((n - 1.0) / (n + 1.0)).powi(2);
            assert!((rs - r0).abs() < 1e-15 && (rp - r0).abs() < 1e-15);
        }
        // Absorbing: R(0) = ((n−1)² + k²)/((n+1)² + k²).
        let (n, k) = (2.0, 3.0);
        let (rs, _) = reflectance_air(n, k, 0.0);
        assert!(
            (rs - ((n - 1.0f64).powi(2) + k * k) / ((n + 1.0f64).powi(2) + k * k)).abs() < 1e-14
        );
    }

    #[test]
    fn fresnel_brewster_zero_p_and_s_dominates() {
        for n in [1.3, 1.48, 1.52, 2.0] {
            let tb = f64::atan(n);
            let (_, rp) = reflectance_air(n, 0.0, tb);
            assert!(rp < 1e-28, "Rp at Brewster = {rp}");
            for i in 0..=89 {
                let (rs, rp) = reflectance_air(n, 0.0, (i as f64).to_radians());
                assert!(rs >= rp - 1e-16, "Rs ≥ Rp fails at {i} deg");
            }
        }
    }

    #[test]
    fn fresnel_grazing_tends_to_one() {
        let (rs, rp) = reflectance_air(1.5, 0.0, FRAC_PI_2 - 1e-7);
        assert!(rs > 0.9999 && rp > 0.9999);
    }

    #[test]
    fn fresnel_energy_conserved_lossless() {
        let n1 = Complex::cst(1.5, 0.0);
        let n0 = Complex::cst(1.0, 0.0);
        for i in 0..89 {
            let th = (i as f64).to_radians();
            let q0 = Complex::real(th.cos());
            let q1 = normal_component(n1, th.sin());
            let (rs, _) = interface_r(n0, q0, n1, q1);
            let ts = (q0 + q0) / (q0 + q1);
            let t_pow = q1.re / q0.re * ts.norm_sqr();
            assert!((rs.norm_sqr() + t_pow - 1.0).abs() < 1e-14);
        }
    }

    #[test]
    fn fresnel_total_internal_reflection_is_unity() {
        // From glass (1.5) to air beyond the critical angle.
        let n0 = Complex::cst(1.5, 0.0);
        let n1 = Complex::cst(1.0, 0.0);
        let th: f64 = 60f64.to_radians();
        let s = 1.5 * th.sin();
        let (rs, rp) = interface_r(n0, normal_component(n0, s), n1, normal_component(n1, s));
        assert!((rs.norm_sqr() - 1.0).abs() < 1e-14 && (rp.norm_sqr() - 1.0).abs() < 1e-14);
    }
}
