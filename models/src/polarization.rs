//! Polarization conventions and the facet-frame rotation (SPEC §1, §8).
//!
//! **Frame.** The surface normal is +z. The camera views along −ω_r, with
//! ω_r = (sin θr, 0, cos θr) (view azimuth 0); the source sits at
//! ω_i = (sin θi cos φ, sin θi sin φ, cos θi), so φ = 0 is backscatter and φ = π forward.
//! Stokes vectors are given in the camera's frame, observed from the camera looking back along
//! the propagation direction (towards the leaf). The camera's vertical axis lies in the view
//! plane (the plane containing +z and ω_r, normal ŷ): polarizer angle α = 0° passes the
//! component in that plane (**p**), α = 90° the perpendicular one (**s**).
//!
//! **Stokes and channels** (T8, SPEC §2): I = L0 + L90, Q = L0 − L90 = Lp − Ls, U = L45 − L135.
//! Reflectance-factor channels are R^p = 2 L0 / L_id and R^s = 2 L90 / L_id, so with the Stokes
//! parameters divided by L_id: I = (R^s + R^p)/2 (the total BRF), R^p = I + Q, R^s = I − Q.
//! Specular reflection from a dielectric gives Q < 0 (s dominates): DoLP = −Q/I (T8.d).
//!
//! **Off the principal plane** the specular facet's plane of incidence (spanned by ω_r and the
//! facet normal h ∝ ω_i + ω_r) is rotated about ω_r by an angle ψ from the view plane; a facet
//! Stokes vector (I, Q_f, 0) reaches the camera as (I, Q_f cos 2ψ, Q_f sin 2ψ) (Mueller rotator
//! R(2ψ); Goldstein, *Polarized Light*, 3rd ed., eq. 5.37, with ψ measured in the same sense as
//! α). In the principal plane (φ = 0 or π) ψ = 0. Light leaving the leaf interior through the
//! cuticle exits in the view plane itself, so its ψ = 0 (U = 0).
//!
//! The signed polarized BRF of the thesis, BRF_pol = Q_spec·BRF_spec + Q_diff·BRF_diff (T45),
//! is rotation invariant; the measured Rp = √(Q² + U²) ≥ 0 compares with |BRF_pol| only where
//! one term dominates — fit Q and U instead (SPEC §8).

use crate::scalar::Real;

/// `(cos 2ψ, sin 2ψ)` of the specular facet's plane of incidence relative to the camera's view
/// plane, for illumination zenith `theta_i`, view zenith `theta_r` and relative azimuth `phi`
/// (rad). Degenerate cases (facet normal along the view, e.g. the backscatter hot spot, where
/// the facet does not polarize) return `(1, 0)`.
pub fn facet_rotation<T: Real>(theta_i: T, theta_r: T, phi: T) -> (T, T) {
    let (si, ci) = (theta_i.sin(), theta_i.cos());
    let (sr, cr) = (theta_r.sin(), theta_r.cos());
    facet_rotation_trig([si, ci], [sr, cr], [phi.sin(), phi.cos()])
}

/// [`facet_rotation`] from `[sin, cos]` of θi, θr and φ (for callers that already have them).
#[inline]
pub fn facet_rotation_trig<T: Real>(i: [T; 2], r: [T; 2], phi: [T; 2]) -> (T, T) {
    let ([si, ci], [sr, cr], [sphi, cphi]) = (i, r, phi);
    let wr = [sr, T::cst(0.0), cr];
    let h = [si * cphi + sr, si * sphi, ci + cr];
    // n_f = ω_r × h; n_c = ŷ (normal of the view plane).
    let nf = [
        wr[1] * h[2] - wr[2] * h[1],
        wr[2] * h[0] - wr[0] * h[2],
        wr[0] * h[1] - wr[1] * h[0],
    ];
    let norm2 = nf[0] * nf[0] + nf[1] * nf[1] + nf[2] * nf[2];
    if norm2.re() < 1e-28 {
        return (T::cst(1.0), T::cst(0.0));
    }
    let inv = norm2.sqrt().recip();
    // cos ψ = ŷ·n̂_f; sin ψ = ω_r·(ŷ × n̂_f), with ŷ × n = (n_z, 0, −n_x).
    let cos_psi = nf[1] * inv;
    let sin_psi = (wr[0] * nf[2] - wr[2] * nf[0]) * inv;
    (
        cos_psi * cos_psi - sin_psi * sin_psi,
        cos_psi * sin_psi * 2.0,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn polarization_principal_plane_has_no_rotation() {
        for ti in [0.1f64, 0.5, 1.0] {
            for tr in [0.0f64, 0.3, 1.2] {
                for phi in [0.0, std::f64::consts::PI] {
                    let (c, s) = facet_rotation(ti, tr, phi);
                    if (ti - tr).abs() < 1e-12 && phi == 0.0 {
                        continue; // hot spot: degenerate
                    }
                    assert!(
                        (c - 1.0).abs() < 1e-12 && s.abs() < 1e-12,
                        "{ti} {tr} {phi}: {c} {s}"
                    );
                }
            }
        }
    }

    #[test]
    fn polarization_rotation_is_unit_and_odd_in_azimuth() {
        let (c, s) = facet_rotation(0.6f64, 0.4, 2.0);
        let (c2, s2) = facet_rotation(0.6f64, 0.4, -2.0);
        assert!((c * c + s * s - 1.0).abs() < 1e-14);
        assert!(s.abs() > 1e-3, "off-plane rotation is non-zero");
        assert!(
            (c - c2).abs() < 1e-14 && (s + s2).abs() < 1e-14,
            "mirror symmetry flips ψ"
        );
    }

    #[test]
    fn polarization_nadir_view_rotation_follows_azimuth() {
        // Nadir view: the facet plane contains the source azimuth, so ψ = φ (mod π).
        for phi in [0.3f64, 1.0, 2.5] {
            let (c, s) = facet_rotation(0.7f64, 0.0, phi);
            assert!((c - (2.0 * phi).cos()).abs() < 1e-12, "{phi}");
            assert!((s.abs() - (2.0 * phi).sin().abs()).abs() < 1e-12, "{phi}");
        }
    }
}
