//! `thin_film` — one absorbing film (the wax cuticle) on a substrate, seen from air (SPEC §7).
//!
//! Air (n₀ = 1), a film of complex index `n_w + i k_w` and thickness `d`, and a semi-infinite
//! substrate `n_sub + i k_sub` (epidermis/mesophyll, n_sub ≈ 1.415–1.45, possibly absorbing).
//! With the tangential invariant `s = sin θ` and the normal components
//! `qⱼ = nⱼ cos θⱼ = √(nⱼ² − s²)` (principal root, `Im qⱼ ≥ 0`;
//! [`fresnel::normal_component`](crate::fresnel::normal_component)), per polarization (Airy
//! summation of the multiply reflected waves; Born & Wolf §1.6.4, and ch. 14 for absorbing
//! films):
//!
//! - `r = (r₀₁ + r₁₂ e^{2iδ}) / (1 + r₀₁ r₁₂ e^{2iδ})`, `R = |r|²` (SPEC §7),
//! - `δ = 2π q_w d / λ = 2π n_w d cos θ_w / λ` (complex for an absorbing film: `Im δ ≥ 0`),
//! - `r₀₁`, `r₁₂` the Fresnel amplitudes of SPEC §3 for air → film and film → substrate
//!   ([`fresnel::interface_r`](crate::fresnel::interface_r)): `r_s = (qᵢ − qⱼ)/(qᵢ + qⱼ)`,
//!   `r_p = (nⱼ² qᵢ − nᵢ² qⱼ)/(nⱼ² qᵢ + nᵢ² qⱼ)`.
//!
//! The p amplitude uses the sign convention of [`fresnel`](crate::fresnel) (SPEC §3: at normal
//! incidence `r_p = −r_s`), so `d = 0` gives the bare-substrate amplitudes of
//! [`fresnel::amplitudes_air`](crate::fresnel::amplitudes_air) (to rounding, ≤ 1e-15). The
//! phase factor is evaluated as `e^{2iδ} = e^{−2 Im δ} (cos 2Re δ + i sin 2Re δ)`: it never
//! overflows, and an opaque film (`Im δ` large) tends smoothly to the bare film's `r₀₁`.
//!
//! Consequences checked in the tests: `d → 0` gives the bare substrate; a half-wave layer
//! (`2 n_w d cos θ_w = λ`) is absentee; a quarter-wave layer with `n_w = √n_sub` gives
//! `R(0) = 0`; for `n_w > n_sub` there is one π phase flip, so at fixed θ the minima of R(d)
//! sit exactly at `2 n_w d cos θ_w = mλ` and the maxima half-way; adjacent fringes are
//! `Δcos θ_w = λ/(2 n_w d)` apart ([`fringe_spacing_cos`]). With the defaults (n_w = 1.5,
//! n_sub = 1.415) a 4.2 µm film at 550 nm has maxima of `R_s(θ)` at 17.03, 31.64, 42.51, 52.57
//! and 63.48° (SPEC §7: 17.0, 31.6, 42.5, 52.6, 63.5°). In angle the maxima drift from the
//! half-integer orders as the bare `R_s` rises steeply: the gaps in `cos θ_w` are 0.6, 0.9 and
//! 1.7 % wider than `λ/(2 n_w d)` up to 52.6°, and 4.9 % for 52.6° → 63.5°. A single minimum does
//! not fix the order m: the thickness is ambiguous unless several wavelengths and angles
//! constrain it.
//!
//! A lossless film transmits what it does not reflect: `T = 1 − R` into the substrate (SPEC §8
//! uses this for `t21`). An absorbing film has `R + T < 1`.
//!
//! | name | symbol | unit | default | range | meaning |
//! |---|---|---|---|---|---|
//! | `n_film` | n_w | – | 1.5 | [1, 4] | real part of the film (wax) index |
//! | `k_film` | k_w | – | 0 | [0, 10] | film extinction coefficient (≥ 0 absorbs) |
//! | `thickness_nm` | d | nm | 400 | [0, 20000] | film thickness |
//! | `n_sub` | n_sub | – | 1.415 | [1, 4] | real part of the substrate index |
//! | `k_sub` | k_sub | – | 0 | [0, 10] | substrate extinction coefficient (≥ 0 absorbs) |
//!
//! Geometry: `theta_i_deg` (angle of incidence in air), `wavelength_nm` (vacuum wavelength).
//! Outputs: `Rs`, `Rp`, `rs_re`, `rs_im`, `rp_re`, `rp_im`.
//!
//! # Requirements
//!
//! The film is coherent: its thickness is uniform over the illuminated spot and the source is
//! narrow-band. The LCTF bandwidth and the beam divergence wash out the fringes of thick films;
//! average over them outside this kernel where a scene needs it (SPEC §7). Roughness damps the
//! coherent part (Debye–Waller factor A, SPEC §4–§5), also outside this kernel.
//!
//! # Validation
//!
//! Golden values from tmm 0.2.0 (`tmm.coh_tmm`, transfer-matrix method) in
//! `validation/reference/thin_film/`: 1620 geometries (d = 0…4200 nm, θ = 0…85°, λ = 460–780 nm,
//! real and absorbing film and substrate). tmm uses the same conventions as this module
//! (`n + ik` with k > 0 absorbing, forward waves with `Im n cos θ > 0`, and
//! `r_p = (n_f cos θ_i − n_i cos θ_f)/(n_f cos θ_i + n_i cos θ_f)`), so its complex `r_s` and
//! `r_p` are compared directly, without a sign change. The tests require 1e-12 (absolute) for R
//! and r; the deviations found are 1.5e-15 (R) and 1.8e-15 (r).
//!
//! # References
//!
//! Born & Wolf, *Principles of Optics* (7th ed.), §1.6.4 (a homogeneous film) and ch. 14
//! (absorbing media); S. J. Byrnes, "Multilayer optical calculations", arXiv:1603.02720 (the tmm
//! package).

use crate::complex::Complex;
use crate::forward_eval;
use crate::fresnel::{interface_r, normal_component};
use crate::model::{
    check_shapes, Capabilities, Geometry, Input, Model, ModelError, OutputSpec, ParamSpec,
};
use crate::scalar::Real;
use std::f64::consts::PI;

/// The round-trip phase factor `e^{2iδ}`, `δ = 2π q_film d / λ`, evaluated as
/// `e^{−2 Im δ}(cos 2Re δ + i sin 2Re δ)` so that an absorbing film (`Im δ ≥ 0`) never overflows.
#[inline]
fn round_trip_factor<T: Real>(q_film: Complex<T>, thickness_nm: T, lambda_nm: T) -> Complex<T> {
    // 2δ = 4π q d / λ.
    let k = thickness_nm * (4.0 * PI) / lambda_nm;
    let two_delta_re = q_film.re * k;
    let two_delta_im = q_film.im * k;
    let damp = (-two_delta_im).exp();
    Complex::new(damp * two_delta_re.cos(), damp * two_delta_re.sin())
}

/// Airy sum of one film: `(r01 + r12 e) / (1 + r01 r12 e)` with `e = e^{2iδ}`.
#[inline]
fn airy<T: Real>(r01: Complex<T>, r12: Complex<T>, e: Complex<T>) -> Complex<T> {
    let r12e = r12 * e;
    (r01 + r12e) / (Complex::cst(1.0, 0.0) + r01 * r12e)
}

/// Reflection amplitudes `(r_s, r_p)` from air (n₀ = 1) onto a film of complex index `n_film`
/// and thickness `thickness_nm` (nm) on a substrate of complex index `n_sub`, at incidence
/// `theta` (rad, in air) and vacuum wavelength `lambda_nm` (nm). SPEC §7.
///
/// Indices are `n + ik` with `k ≥ 0` absorbing. The p sign convention is that of
/// [`crate::fresnel::amplitudes_air`] (`r_p = −r_s` at normal incidence), so `thickness_nm = 0`
/// returns the bare-substrate amplitudes.
///
/// # Panics
///
/// Never. Inputs outside the physical ranges (checked by [`ThinFilm`]) give unphysical but
/// finite numbers, except `lambda_nm = 0` (division by zero: non-finite output).
///
/// # Examples
///
/// ```
/// use cuticle_models::complex::Complex;
/// use cuticle_models::thin_film::amplitudes_air;
/// // A quarter-wave layer with n_w = √n_sub cancels the normal reflection.
/// let n_sub = 1.415_f64;
/// let n_w = n_sub.sqrt();
/// let lambda = 550.0;
/// let d = lambda / (4.0 * n_w);
/// let (rs, rp) = amplitudes_air(Complex::real(n_w), d, Complex::real(n_sub), 0.0, lambda);
/// assert!(rs.norm_sqr() < 1e-15 && rp.norm_sqr() < 1e-15);
/// ```
#[inline]
pub fn amplitudes_air<T: Real>(
    n_film: Complex<T>,
    thickness_nm: T,
    n_sub: Complex<T>,
    theta: T,
    lambda_nm: T,
) -> (Complex<T>, Complex<T>) {
    let n0 = Complex::cst(1.0, 0.0);
    let s = theta.sin();
    let q0 = Complex::real(theta.cos());
    let qf = normal_component(n_film, s);
    let qs = normal_component(n_sub, s);
    let (r01s, r01p) = interface_r(n0, q0, n_film, qf);
    let (r12s, r12p) = interface_r(n_film, qf, n_sub, qs);
    let e = round_trip_factor(qf, thickness_nm, lambda_nm);
    (airy(r01s, r12s, e), airy(r01p, r12p, e))
}

/// Power reflectances `(R_s, R_p) = (|r_s|², |r_p|²)` of the film stack of [`amplitudes_air`]
/// (same arguments: complex indices, thickness and wavelength in nm, `theta` in rad). SPEC §7.
///
/// # Panics
///
/// Never (see [`amplitudes_air`]).
///
/// # Examples
///
/// ```
/// use cuticle_models::complex::Complex;
/// use cuticle_models::thin_film::reflectance_air;
/// // A half-wave layer is absentee: the bare substrate's ((n−1)/(n+1))² comes back.
/// let (n_w, n_sub, lambda) = (1.5_f64, 1.415_f64, 550.0);
/// let d = lambda / (2.0 * n_w);
/// let (rs, rp) = reflectance_air(Complex::real(n_w), d, Complex::real(n_sub), 0.0, lambda);
/// let bare = ((n_sub - 1.0) / (n_sub + 1.0)).powi(2);
/// assert!((rs - bare).abs() < 1e-15 && (rp - bare).abs() < 1e-15);
/// ```
#[inline]
pub fn reflectance_air<T: Real>(
    n_film: Complex<T>,
    thickness_nm: T,
    n_sub: Complex<T>,
    theta: T,
    lambda_nm: T,
) -> (T, T) {
    let real = |z: Complex<T>| z.im.re() == 0.0 && z.im.eps() == 0.0;
    if real(n_film) && real(n_sub) {
        let s2 = theta.sin().sq();
        let (nf2, ns2) = (n_film.re.sq(), n_sub.re.sq());
        if nf2.re() > s2.re() && ns2.re() > s2.re() {
            return reflectance_air_real(nf2, ns2, s2, theta.cos(), thickness_nm, lambda_nm);
        }
    }
    let (rs, rp) = amplitudes_air(n_film, thickness_nm, n_sub, theta, lambda_nm);
    (rs.norm_sqr(), rp.norm_sqr())
}

/// [`reflectance_air`] for a lossless film on a lossless substrate without total internal
/// reflection (`n_f², n_sub² > sin²θ`): every amplitude is real, and
/// `R = (a² + b² + 2ab cos 2δ)/(1 + a²b² + 2ab cos 2δ)` with `a = r₀₁`, `b = r₁₂` (the modulus
/// of the Airy sum in real arithmetic; the same R as the complex path to rounding, at a
/// fraction of the cost: no complex division or square root). `nf2`, `ns2`, `s2` are n_f²,
/// n_sub², sin²θ; `cos_t` is cos θ.
#[inline]
fn reflectance_air_real<T: Real>(
    nf2: T,
    ns2: T,
    s2: T,
    cos_t: T,
    thickness_nm: T,
    lambda_nm: T,
) -> (T, T) {
    let qf = (nf2 - s2).sqrt();
    let qs = (ns2 - s2).sqrt();
    let c = (qf * thickness_nm * (4.0 * PI) / lambda_nm).cos();
    let film = |a: T, b: T| {
        let ab2 = a * b * 2.0;
        let abc = ab2 * c;
        (a.sq() + b.sq() + abc) / ((a * b).sq() + abc + 1.0)
    };
    let rs = film((cos_t - qf) / (cos_t + qf), (qf - qs) / (qf + qs));
    let (p0, p1) = (nf2 * cos_t, ns2 * qf);
    let (p2, p3) = (nf2 * qs, qf);
    let rp = film((p0 - p3) / (p0 + p3), (p1 - p2) / (p1 + p2));
    (rs, rp)
}

/// Spacing `Δcos θ_w = λ / (2 n_w d)` between adjacent interference fringes (maxima or minima),
/// in the cosine of the refraction angle inside a film of real index `n_film` and thickness
/// `thickness_nm` (nm) at vacuum wavelength `lambda_nm` (nm). SPEC §7.
///
/// Thicker films have denser fringes; a fringe pattern measured in angle therefore constrains
/// `n_w d / λ`, and one minimum alone leaves the order (hence d) ambiguous.
///
/// # Panics
///
/// Never. `thickness_nm = 0` (no fringes) returns `+∞`.
///
/// # Examples
///
/// ```
/// use cuticle_models::thin_film::fringe_spacing_cos;
/// let dc = fringe_spacing_cos(1.5, 4200.0, 550.0);
/// assert!((dc - 550.0 / 12600.0).abs() < 1e-15);
/// ```
pub fn fringe_spacing_cos(n_film: f64, thickness_nm: f64, lambda_nm: f64) -> f64 {
    lambda_nm / (2.0 * n_film * thickness_nm)
}

const PARAMS: &[ParamSpec] = &[
    ParamSpec::new(
        "n_film",
        "n_w",
        "–",
        1.5,
        1.0,
        4.0,
        "real part of the film (wax) refractive index",
    ),
    ParamSpec::new(
        "k_film",
        "k_w",
        "–",
        0.0,
        0.0,
        10.0,
        "film extinction coefficient (≥ 0 absorbs)",
    ),
    ParamSpec::new(
        "thickness_nm",
        "d",
        "nm",
        400.0,
        0.0,
        20000.0,
        "film (wax) thickness",
    ),
    ParamSpec::new(
        "n_sub",
        "n_sub",
        "–",
        1.415,
        1.0,
        4.0,
        "real part of the substrate (epidermis) refractive index",
    ),
    ParamSpec::new(
        "k_sub",
        "k_sub",
        "–",
        0.0,
        0.0,
        10.0,
        "substrate extinction coefficient (≥ 0 absorbs)",
    ),
];
const OUTPUTS: &[OutputSpec] = &[
    OutputSpec::new(
        "Rs",
        "–",
        "s (TE, ⊥) power reflectance |r_s|² of the film stack",
    ),
    OutputSpec::new(
        "Rp",
        "–",
        "p (TM, ∥) power reflectance |r_p|² of the film stack",
    ),
    OutputSpec::new("rs_re", "–", "Re r_s"),
    OutputSpec::new("rs_im", "–", "Im r_s"),
    OutputSpec::new("rp_re", "–", "Re r_p (sign convention of `fresnel`)"),
    OutputSpec::new("rp_im", "–", "Im r_p"),
];

/// Registry entry for [`amplitudes_air`]: one film on a substrate, from air.
#[derive(Clone, Copy, Debug, Default)]
pub struct ThinFilm;

impl ThinFilm {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes(self.id(), p, PARAMS.len(), geoms, out, OUTPUTS.len())?;
        let n_film = Complex::new(p[0], p[1]);
        let d = p[2];
        let n_sub = Complex::new(p[3], p[4]);
        for (g, o) in geoms.iter().zip(out.chunks_exact_mut(OUTPUTS.len())) {
            let (rs, rp) =
                amplitudes_air(n_film, d, n_sub, T::cst(g.theta_i), T::cst(g.wavelength_nm));
            o[0] = rs.norm_sqr();
            o[1] = rp.norm_sqr();
            o[2] = rs.re;
            o[3] = rs.im;
            o[4] = rp.re;
            o[5] = rp.im;
        }
        Ok(())
    }
}

impl Model for ThinFilm {
    fn id(&self) -> &'static str {
        "thin_film"
    }
    fn summary(&self) -> &'static str {
        "one absorbing film (wax) on a substrate, from air: s/p amplitudes and reflectances"
    }
    fn params(&self) -> &'static [ParamSpec] {
        PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &[Input::ThetaI, Input::Wavelength]
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        OUTPUTS
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            spectral: true,
            polarized: true,
            angular: true,
        }
    }
    forward_eval!();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fresnel;
    use crate::model::{eval_with_jacobian, finite_difference_jacobian};

    const _: () = {
        const fn send_sync<T: Send + Sync>() {}
        send_sync::<ThinFilm>();
    };

    fn c(re: f64, im: f64) -> Complex<f64> {
        Complex::cst(re, im)
    }

    fn cdist(a: Complex<f64>, b: Complex<f64>) -> f64 {
        (a - b).abs()
    }

    /// cos θ_w inside a real film of index `n` for incidence `theta` from air.
    fn cos_in_film(n: f64, theta: f64) -> f64 {
        (1.0 - (theta.sin() / n).powi(2)).sqrt()
    }

    /// Inline LCG (Numerical Recipes constants), uniform in [0, 1).
    struct Lcg(u64);
    impl Lcg {
        fn next(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.next()
        }
    }

    #[test]
    fn thin_film_zero_thickness_is_bare_substrate() {
        let films = [c(1.5, 0.0), c(1.38, 0.0), c(2.0, 0.7), c(1.0, 0.0)];
        let subs = [c(1.415, 0.0), c(1.52, 0.0), c(1.43, 0.05), c(3.5, 3.0)];
        let mut worst = 0.0f64;
        for &nf in &films {
            for &ns in &subs {
                for i in 0..=89 {
                    let th = (i as f64).to_radians();
                    for lam in [460.0, 550.0, 780.0] {
                        let (rs, rp) = amplitudes_air(nf, 0.0, ns, th, lam);
                        let (bs, bp) = fresnel::amplitudes_air(ns.re, ns.im, th);
                        worst = worst.max(cdist(rs, bs)).max(cdist(rp, bp));
                        let (rrs, rrp) = reflectance_air(nf, 0.0, ns, th, lam);
                        let (brs, brp) = fresnel::reflectance_air(ns.re, ns.im, th);
                        worst = worst.max((rrs - brs).abs()).max((rrp - brp).abs());
                    }
                }
            }
        }
        assert!(
            worst <= 1e-15,
            "d = 0 deviates from bare substrate by {worst:e}"
        );
    }

    #[test]
    fn thin_film_half_wave_layer_is_absentee() {
        // Normal incidence: d = λ/(2 n_w); oblique: 2 n_w d cos θ_w = λ at that angle.
        let ns = c(1.415, 0.0);
        for nw in [1.3, 1.5, 1.52, 2.2] {
            for lam in [460.0, 550.0, 780.0] {
                for deg in [0.0, 25.0, 48.0, 70.0] {
                    let th = f64::to_radians(deg);
                    let d = lam / (2.0 * nw * cos_in_film(nw, th));
                    for m in [1.0, 3.0] {
                        let (rs, rp) = amplitudes_air(c(nw, 0.0), m * d, ns, th, lam);
                        let (bs, bp) = fresnel::amplitudes_air(ns.re, 0.0, th);
                        let dev = cdist(rs, bs).max(cdist(rp, bp));
                        assert!(dev < 1e-13, "n_w {nw}, λ {lam}, θ {deg}, m {m}: {dev:e}");
                    }
                }
            }
        }
    }

    #[test]
    fn thin_film_quarter_wave_antireflection_normal() {
        for ns in [1.415, 1.45, 2.25, 4.0] {
            let nw = f64::sqrt(ns);
            for lam in [460.0, 550.0, 662.0, 780.0] {
                let d = lam / (4.0 * nw);
                let (rs, rp) = reflectance_air(c(nw, 0.0), d, c(ns, 0.0), 0.0, lam);
                assert!(
                    rs <= 1e-15 && rp <= 1e-15,
                    "n_sub {ns}, λ {lam}: R = {rs:e}"
                );
                // Not zero off the design wavelength: the test can fail.
                let (off, _) = reflectance_air(c(nw, 0.0), d, c(ns, 0.0), 0.0, 1.3 * lam);
                assert!(off > 1e-4, "off-design R = {off:e}");
            }
        }
    }

    /// Angles (deg) of the local maxima of R_s(θ) on [0, max_deg], sampled every 0.005° and
    /// refined by a parabola through the three samples.
    fn rs_maxima_deg(nw: f64, ns: f64, d: f64, lam: f64, max_deg: f64) -> Vec<f64> {
        let step = 0.005;
        let n = (max_deg / step) as usize;
        let r: Vec<f64> = (0..=n)
            .map(|i| {
                reflectance_air(
                    c(nw, 0.0),
                    d,
                    c(ns, 0.0),
                    (i as f64 * step).to_radians(),
                    lam,
                )
                .0
            })
            .collect();
        let mut out = Vec::new();
        for i in 1..n {
            if r[i] > r[i - 1] && r[i] > r[i + 1] {
                let den = r[i - 1] - 2.0 * r[i] + r[i + 1];
                let off = 0.5 * (r[i - 1] - r[i + 1]) / den;
                out.push((i as f64 + off) * step);
            }
        }
        out
    }

    #[test]
    fn thin_film_fringe_maxima_spec_angles_4200nm() {
        // SPEC §7: a 4.2 µm film at 550 nm has R_s maxima near 17.0, 31.6, 42.5, 52.6, 63.5°.
        // Reproduced by the defaults n_w = 1.5, n_sub = 1.415.
        let (nw, ns, d, lam) = (1.5, 1.415, 4200.0, 550.0);
        let spec = [17.0, 31.6, 42.5, 52.6, 63.5];
        let maxima = rs_maxima_deg(nw, ns, d, lam, 70.0);
        assert_eq!(maxima.len(), spec.len(), "maxima found: {maxima:?}");
        for (m, s) in maxima.iter().zip(spec) {
            assert!((m - s).abs() <= 0.5, "maximum at {m:.3}°, SPEC says {s}°");
        }
        // Adjacent maxima are Δcos θ_w = λ/(2 n_w d) apart. The interference term alone gives
        // this exactly; R_s(θ) also rises steeply with θ, which pulls each maximum to a larger
        // angle (lower order) the more the steeper the rise: the gaps are 0.6, 0.9, 1.7 % wide
        // up to 52.6° and 4.9 % for 52.6° → 63.5° (orders 19.44 and 18.39 instead of 19.5, 18.5).
        let dc = fringe_spacing_cos(nw, d, lam);
        for (i, w) in maxima.windows(2).enumerate() {
            let gap = cos_in_film(nw, w[0].to_radians()) - cos_in_film(nw, w[1].to_radians());
            let tol = if i < 3 { 0.02 } else { 0.06 };
            assert!(
                (gap / dc - 1.0).abs() <= tol,
                "Δcos θ_w = {gap} between {:.2}° and {:.2}°, expected {dc} ± {tol}",
                w[0],
                w[1]
            );
        }
        // The maxima sit near half-integer orders 2 n_w d cos θ_w / λ (one π flip).
        for m in &maxima {
            let order = 2.0 * nw * d * cos_in_film(nw, m.to_radians()) / lam;
            assert!((order - order.floor() - 0.5).abs() < 0.15, "order {order}");
        }
    }

    #[test]
    fn thin_film_minima_at_integer_order_one_phase_flip() {
        // n_w > n_sub: r01 and r12 have opposite signs, minima of R(d) at 2 n_w d = mλ (normal
        // incidence; 2 n_w d cos θ_w = mλ obliquely), where R equals the bare substrate; maxima
        // half-way. For n_w < n_sub the roles swap (no net flip). At fixed θ the Fresnel
        // amplitudes do not depend on d, so these positions are exact in d.
        let lam = 550.0;
        for (nw, ns, flip) in [(1.5, 1.415, true), (1.52, 1.45, true), (1.38, 1.52, false)] {
            for deg in [0.0f64, 48.0] {
                let th = deg.to_radians();
                let r = |d: f64| reflectance_air(c(nw, 0.0), d, c(ns, 0.0), th, lam).0;
                let bare = fresnel::reflectance_air(ns, 0.0, th).0;
                let half = lam / (2.0 * nw * cos_in_film(nw, th));
                for m in 1..=8 {
                    let dm = m as f64 * half;
                    let dh = (m as f64 + 0.5) * half;
                    assert!((r(dm) - bare).abs() < 1e-14);
                    for eps in [0.5, 5.0, 30.0] {
                        if flip {
                            assert!(r(dm) < r(dm + eps) && r(dm) < r(dm - eps), "m {m}");
                            assert!(r(dh) > r(dh + eps) && r(dh) > r(dh - eps), "m {m}");
                        } else {
                            assert!(r(dm) > r(dm + eps) && r(dm) > r(dm - eps), "m {m}");
                            assert!(r(dh) < r(dh + eps) && r(dh) < r(dh - eps), "m {m}");
                        }
                    }
                }
            }
        }
    }

    /// Transmitted power into the substrate, from the same Airy sum for the transmitted
    /// amplitude: t = t01 t12 e^{iδ}/(1 + r01 r12 e^{2iδ}), tᵢⱼ = 2wᵢ/(wᵢ + wⱼ), with w = q for s
    /// (E field) and w = q/n² for p (H field, whose reflection coefficient is our r_p);
    /// T = Re(w_sub)/w₀ |t|² (z-component of the Poynting vector).
    fn transmittance(nf: Complex<f64>, d: f64, ns: Complex<f64>, th: f64, lam: f64) -> (f64, f64) {
        let s = th.sin();
        let n0 = c(1.0, 0.0);
        let q = [
            Complex::real(th.cos()),
            fresnel::normal_component(nf, s),
            fresnel::normal_component(ns, s),
        ];
        let n = [n0, nf, ns];
        let delta = q[1].scale(2.0 * PI * d / lam);
        let e1 = (Complex::new(-delta.im, delta.re)).exp(); // e^{iδ}
        let e2 = e1 * e1;
        let one = c(1.0, 0.0);
        let two = c(2.0, 0.0);
        let t_of = |w: [Complex<f64>; 3]| {
            let r01 = (w[0] - w[1]) / (w[0] + w[1]);
            let r12 = (w[1] - w[2]) / (w[1] + w[2]);
            let t01 = two * w[0] / (w[0] + w[1]);
            let t12 = two * w[1] / (w[1] + w[2]);
            let t = t01 * t12 * e1 / (one + r01 * r12 * e2);
            w[2].re / w[0].re * t.norm_sqr()
        };
        let ts = t_of(q);
        let tp = t_of([
            q[0] / (n[0] * n[0]),
            q[1] / (n[1] * n[1]),
            q[2] / (n[2] * n[2]),
        ]);
        (ts, tp)
    }

    #[test]
    fn thin_film_energy_conserved_lossless_film() {
        // Lossless film: R + T = 1, on a transparent and on an absorbing substrate.
        let mut worst = 0.0f64;
        for (nf, ns) in [
            (c(1.5, 0.0), c(1.415, 0.0)),
            (c(1.38, 0.0), c(1.52, 0.0)),
            (c(2.4, 0.0), c(1.43, 0.05)),
            (c(1.5, 0.0), c(3.5, 3.0)),
        ] {
            for d in [0.0, 80.0, 403.0, 4200.0] {
                for i in 0..=88 {
                    let th = (i as f64).to_radians();
                    for lam in [460.0, 550.0, 780.0] {
                        let (rs, rp) = reflectance_air(nf, d, ns, th, lam);
                        let (ts, tp) = transmittance(nf, d, ns, th, lam);
                        worst = worst.max((rs + ts - 1.0).abs()).max((rp + tp - 1.0).abs());
                    }
                }
            }
        }
        assert!(worst < 1e-13, "|R + T − 1| up to {worst:e}");
    }

    #[test]
    fn thin_film_absorbing_film_loses_energy() {
        let (nf, ns) = (c(1.5, 0.05), c(1.415, 0.0));
        for d in [80.0, 403.0, 4200.0] {
            for i in (0..=85).step_by(5) {
                let th = (i as f64).to_radians();
                let (rs, rp) = reflectance_air(nf, d, ns, th, 550.0);
                let (ts, tp) = transmittance(nf, d, ns, th, 550.0);
                assert!(rs + ts < 1.0 - 1e-6 && rp + tp < 1.0 - 1e-6, "d {d}, θ {i}");
                assert!(rs >= 0.0 && rp >= 0.0 && ts >= 0.0 && tp >= 0.0);
            }
        }
    }

    #[test]
    fn thin_film_opaque_film_is_semi_infinite() {
        // k_w = 10, d = 20 µm: Im δ ~ 10³, the stable phase factor underflows to 0 and r = r01,
        // the bare film's amplitude; derivatives stay finite.
        let (nf, ns) = (c(2.0, 10.0), c(1.415, 0.0));
        for i in (0..=85).step_by(5) {
            let th = (i as f64).to_radians();
            let (rs, rp) = amplitudes_air(nf, 20000.0, ns, th, 460.0);
            let (bs, bp) = fresnel::amplitudes_air(2.0, 10.0, th);
            assert!(cdist(rs, bs) < 1e-15 && cdist(rp, bp) < 1e-15);
        }
        let geoms: Vec<Geometry> = (0..=85)
            .step_by(17)
            .map(|a| Geometry::from_deg(a as f64, 0.0, 0.0, 460.0))
            .collect();
        let p = [2.0, 10.0, 20000.0, 1.415, 0.0];
        let n = geoms.len() * OUTPUTS.len();
        let (mut v, mut j) = (vec![0.0; n], vec![0.0; n * p.len()]);
        eval_with_jacobian(&ThinFilm, &p, &geoms, &mut v, &mut j).unwrap();
        assert!(v.iter().chain(&j).all(|x| x.is_finite()));
    }

    #[test]
    fn thin_film_jacobian_matches_finite_differences() {
        let model = ThinFilm;
        let mut rng = Lcg(0x7431_f11e);
        let mut worst = 0.0f64;
        for trial in 0..24 {
            // Every fourth point transparent, the others with absorbing film and/or substrate.
            let absorb = trial % 4 != 0;
            let p = [
                rng.range(1.0, 2.5),
                if absorb && trial % 2 == 1 {
                    rng.range(0.001, 0.5)
                } else {
                    0.0
                },
                rng.range(0.0, if trial % 3 == 0 { 20000.0 } else { 1500.0 }),
                rng.range(1.2, 3.0),
                if absorb && trial % 3 != 1 {
                    rng.range(0.001, 3.0)
                } else {
                    0.0
                },
            ];
            model.check_params(&p).unwrap();
            let geoms: Vec<Geometry> = (0..4)
                .map(|_| {
                    Geometry::from_deg(rng.range(0.0, 85.0), 0.0, 0.0, rng.range(460.0, 780.0))
                })
                .collect();
            let n = geoms.len() * OUTPUTS.len();
            let (mut v, mut jac) = (vec![0.0; n], vec![0.0; n * p.len()]);
            eval_with_jacobian(&model, &p, &geoms, &mut v, &mut jac).unwrap();
            // Step 3e-7 (relative; 3e-10 absolute at k = 0) balances the truncation error of
            // the fast phase of 20 µm films against rounding: worst FD error ≈ 6e-7.
            let fd = finite_difference_jacobian(&model, &p, &geoms, 3e-7).unwrap();
            for (k, (a, f)) in jac.iter().zip(&fd).enumerate() {
                let err = (a - f).abs() / (1.0 + a.abs());
                worst = worst.max(err);
                assert!(
                    err < 1e-5,
                    "trial {trial}, row {}, param {}: dual {a} vs fd {f} at {p:?}",
                    k / p.len(),
                    PARAMS[k % p.len()].name
                );
            }
        }
        assert!(worst > 0.0, "the comparison ran");
    }

    #[test]
    fn thin_film_outputs_consistent_and_bounded() {
        let model = ThinFilm;
        let geoms: Vec<Geometry> = (0..=89)
            .map(|a| Geometry::from_deg(a as f64, 0.0, 0.0, 550.0))
            .collect();
        for p in [
            [1.5, 0.0, 400.0, 1.415, 0.0],
            [1.52, 0.3, 4200.0, 1.45, 0.02],
            [4.0, 10.0, 20000.0, 4.0, 10.0],
            [1.0, 0.0, 0.0, 1.0, 0.0],
        ] {
            model.check_params(&p).unwrap();
            let mut out = vec![0.0; geoms.len() * OUTPUTS.len()];
            model.eval(&p, &geoms, &mut out).unwrap();
            for o in out.chunks_exact(OUTPUTS.len()) {
                assert!(o.iter().all(|x| x.is_finite()));
                assert!((o[0] - (o[2] * o[2] + o[3] * o[3])).abs() < 1e-15);
                assert!((o[1] - (o[4] * o[4] + o[5] * o[5])).abs() < 1e-15);
                assert!((0.0..=1.0 + 1e-14).contains(&o[0]) && (0.0..=1.0 + 1e-14).contains(&o[1]));
            }
        }
    }

    #[test]
    fn thin_film_params_rejected_outside_range() {
        let model = ThinFilm;
        let names: Vec<&str> = model.params().iter().map(|s| s.name).collect();
        assert_eq!(
            names,
            ["n_film", "k_film", "thickness_nm", "n_sub", "k_sub"]
        );
        let defaults: Vec<f64> = model.params().iter().map(|s| s.default).collect();
        assert!(model.check_params(&defaults).is_ok());
        for (i, bad) in [
            (0, 0.9),
            (1, -0.1),
            (2, -1.0),
            (2, 20001.0),
            (3, 4.5),
            (4, f64::NAN),
        ] {
            let mut p = defaults.clone();
            p[i] = bad;
            match model.check_params(&p) {
                Err(ModelError::Parameter { name, .. }) => assert_eq!(name, names[i]),
                other => panic!("expected a parameter error for {}, got {other:?}", names[i]),
            }
        }
        assert!(matches!(
            model.check_params(&defaults[..4]),
            Err(ModelError::Shape(_))
        ));
        let mut out = vec![0.0; 5];
        let g = [Geometry::from_deg(10.0, 0.0, 0.0, 550.0)];
        assert!(matches!(
            model.eval(&defaults, &g, &mut out),
            Err(ModelError::Shape(_))
        ));
        let bad_g = Geometry::from_deg(10.0, 0.0, 0.0, -550.0);
        assert!(model.check_geometry(&bad_g).is_err());
        let caps = model.capabilities();
        assert!(caps.spectral && caps.polarized && caps.angular);
    }

    #[test]
    fn thin_film_matches_tmm_golden() {
        let text = include_str!(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../validation/reference/thin_film/thin_film_tmm.csv"
        ));
        let mut lines = text.lines().filter(|l| !l.starts_with('#'));
        let header = lines.next().unwrap();
        assert_eq!(
            header,
            "n_film,k_film,thickness_nm,n_sub,k_sub,theta_i_deg,wavelength_nm,Rs,Rp,rs_re,rs_im,rp_re,rp_im"
        );
        let model = ThinFilm;
        let (mut dev_r, mut dev_amp, mut rows) = (0.0f64, 0.0f64, 0);
        let mut out = [0.0; 6];
        for line in lines {
            let v: Vec<f64> = line.split(',').map(|x| x.parse().unwrap()).collect();
            assert_eq!(v.len(), 13);
            let p = [v[0], v[1], v[2], v[3], v[4]];
            model.check_params(&p).unwrap();
            let g = [Geometry::from_deg(v[5], 0.0, 0.0, v[6])];
            model.eval(&p, &g, &mut out).unwrap();
            dev_r = dev_r.max((out[0] - v[7]).abs()).max((out[1] - v[8]).abs());
            for k in 2..6 {
                dev_amp = dev_amp.max((out[k] - v[7 + k]).abs());
            }
            rows += 1;
        }
        assert_eq!(rows, 1620);
        assert!(dev_r <= 1e-12, "max |R − R_tmm| = {dev_r:e}");
        assert!(dev_amp <= 1e-12, "max |r − r_tmm| = {dev_amp:e}");
    }
}
