//! Leaf components of the thesis chapter-4 model (SPEC §5, §7, §8), each with s/p channels and
//! Stokes Q/U (frame: [`crate::polarization`]). The engine's declared composites
//! (`leaf_mirror`, `leaf_brf_ct`) sum them; all their outputs are additive (incoherent sum).
//!
//! Shared conventions:
//! - Wax index law: n_w(λ) = `n_w` + `n_w_slope`·(λ − 550 nm) (SPEC §4; thesis range 1.52 at
//!   460 nm to 1.48 at 780 nm is `n_w` = 1.5075, `n_w_slope` = −1.25e-4 nm⁻¹).
//! - Surface reflectance R^{s,p}(θ): the thin film of thickness `thickness_nm` on the substrate
//!   `n_sub` (SPEC §7, [`crate::thin_film`]); `thickness_nm = 0` selects the **bare wax
//!   interface** (Fresnel at n_w, no interference) — not a vanishing film, which would expose
//!   the substrate. The same R is used everywhere it appears (SPEC §8).
//! - Channels: `brf_s` = R^s = 2L90/L_id, `brf_p` = R^p = 2L0/L_id, `brf` = (brf_s + brf_p)/2,
//!   `stokes_q` = Q/L_id (so brf_p = brf + Q, brf_s = brf − Q), `stokes_u` = U/L_id,
//!   `brf_pol` = the thesis' signed polarized BRF Q·BRF (T45), `brf_up` = brf − brf_pol.
//!
//! ## `lambertian_cuticle` — diffuse light leaving through the cuticle (T41–T44)
//! R_diff^{s,p}(θi, θr, λ) = k_L(θi, λ)·t21^{s,p}(θr), k_L = c(λ)·(1 − F(θi)), t21 = 1 − R(θr),
//! Q_diff = (t21^s − t21^p)/(t21^s + t21^p) ≤ 0. The light exits in the view plane (U = 0).
//!
//! | name | symbol | unit | default | range | meaning |
//! |---|---|---|---|---|---|
//! | `k_l` | c(λ) | – | 0.2 | [0, 1] | diffuse coefficient c(λ) of (T42); per band when fitting |
//! | `n_w` | n_w | – | 1.5 | [1, 4] | wax index at 550 nm |
//! | `n_w_slope` | dn_w/dλ | nm⁻¹ | 0 | [−0.001, 0.001] | linear dispersion of n_w |
//! | `thickness_nm` | d | nm | 0 | [0, 20000] | wax film thickness (0 = bare wax, no film) |
//! | `n_sub` | n_sub | – | 1.415 | [1, 4] | epidermis (substrate) index under the film |
//!
//! ## `prospect_cuticle` — the same, with c(λ) from PROSPECT-D (SPEC §8–§9)
//! c(λ) = R_PROSPECT(λ; N, Cab, Car, Anth, Cbrown, Cw, Cm) at α = 40°: the leaf's hemispherical
//! reflectance stands in for the diffuse coefficient, so the pigments are fitted through the
//! diffuse (unpolarized) part. Parameters: the seven PROSPECT-D contents of [`crate::prospect_d`]
//! (same names, units and ranges) plus `n_w`, `n_w_slope`, `thickness_nm`, `n_sub`.
//!
//! ## `specular_mirror` — coherent specular reflection in mirror geometry (T33, SPEC §5)
//! BRF^{s,p} = π·R^{s,p}(θi)·A/Ω_d with A = exp(−(4π cosθi σrel/λ)²) the coherent fraction and
//! σrel the band-limited roughness ([`crate::roughness::sigma_rel`]). The thesis form is
//! Ω_d = 1 sr. Only the δ (coherent) term is modelled: the incoherent GHS lobe seen by a
//! small detector at the mirror angle is the `ghs` model's business.
//!
//! | name | symbol | unit | default | range | meaning |
//! |---|---|---|---|---|---|
//! | `sigma_nm` | σs | nm | 50 | [0, 2000] | rms surface height |
//! | `lc_nm` | lc | nm | 1200 | [10, 1e5] | correlation length |
//! | `n_w`, `n_w_slope`, `thickness_nm`, `n_sub` | | | | | as above |
//! | `omega_sr` | Ω_d | sr | 1 | (0, 2π] | detector projected solid angle (1 = thesis) |
//!
//! ## `ghs_pol` — polarized GHS scatter lobe (SPEC §5, §8; the thesis chapter-4 specular part)
//! BRF_spec = π·F(θi)·K·S (SPEC §5) with F = (R_s + R_p)/2 of the film or bare wax at θi,
//! K and S from [`crate::ghs`] (Gaussian surface, exact series, K to `ghs::K_RTOL`), cached
//! per distinct (λ, θi) within a batch. Polarization as for Cook–Torrance: the scattered light
//! is treated as reflected by the facet that maps the source to the view, Q_spec from R_s, R_p
//! at θa (same surface), facet Stokes rotated by ψ. The coherent (δ) term is not part of this
//! lobe (it is `specular_mirror`'s, in mirror geometry).
//!
//! | name | symbol | unit | default | range | meaning |
//! |---|---|---|---|---|---|
//! | `sigma_nm`, `lc_nm` | | | | | as `specular_mirror` |
//! | `n_w`, `n_w_slope`, `thickness_nm`, `n_sub` | | | | | as above |
//!
//! ## `cook_torrance_pol` — polarized Cook–Torrance specular lobe (SPEC §6, §8)
//! BRF_spec from [`crate::cook_torrance`], Q_spec = (Rs − Rp)/(Rs + Rp) at θa; facet Stokes
//! (I, −Q_spec·I, 0) rotated by ψ into the camera frame ([`crate::polarization::facet_rotation`]).
//!
//! | name | symbol | unit | default | range | meaning |
//! |---|---|---|---|---|---|
//! | `n_w`, `n_w_slope` | | | | | as above |
//! | `slope` | σ | – | 0.2 | (0, 2] | rms facet slope |

use crate::complex::Complex;
use crate::forward_eval;
use crate::model::{
    check_shapes, Capabilities, Geometry, Input, Model, ModelError, OutputSpec, ParamSpec,
};
use crate::scalar::Real;
use crate::{cook_torrance, fresnel, ghs, polarization, prospect_d, roughness, thin_film};
use std::collections::HashMap;
use std::f64::consts::PI;

/// Reference wavelength of the n_w law (nm).
pub const N_W_REF_NM: f64 = 550.0;

/// n_w(λ) = n_w + slope·(λ − 550 nm).
#[inline]
pub fn wax_index<T: Real>(n_w: T, slope: T, lambda_nm: f64) -> T {
    n_w + slope * (lambda_nm - N_W_REF_NM)
}

/// Surface power reflectances (R_s, R_p) at `theta` (rad): thin film when `thickness_nm > 0`,
/// the bare wax interface when it is 0.
#[inline]
pub fn surface_reflectance<T: Real>(
    n_w: T,
    thickness_nm: T,
    n_sub: T,
    theta: T,
    lambda_nm: f64,
) -> (T, T) {
    // Inputs without a derivative part (a dual pass for another parameter, e.g. σs or k_L): the
    // pair is a constant of that pass, so compute it in plain f64 (a film in dual arithmetic
    // costs ~2.5× its f64 value) — the same values, derivative exactly 0.
    if n_w.eps() == 0.0 && thickness_nm.eps() == 0.0 && n_sub.eps() == 0.0 && theta.eps() == 0.0 {
        let (nw, d, ns, th) = (n_w.re(), thickness_nm.re(), n_sub.re(), theta.re());
        let (rs, rp) = if d > 0.0 {
            film_memo(nw, d, ns, th, lambda_nm)
        } else {
            surface_reflectance_of(nw, d, ns, th, lambda_nm)
        };
        return (T::cst(rs), T::cst(rp));
    }
    if let Some(pair) = surface_reflectance_narrow(n_w, thickness_nm, n_sub, theta, lambda_nm) {
        return pair;
    }
    if thickness_nm.re() > 0.0 {
        return film_memo_dual(n_w, thickness_nm, n_sub, theta, lambda_nm);
    }
    surface_reflectance_of(n_w, thickness_nm, n_sub, theta, lambda_nm)
}

/// [`surface_reflectance_of`] for a four-direction [`Dual4`](crate::dualn::Dual4) pass whose
/// inputs carry derivatives along at most two of the directions (a per-band fit's pass for
/// σs, n_w, d, k_L: only n_w and d reach the film), computed in two-direction duals and
/// widened back; `None` otherwise. Dual arithmetic works direction by direction, so the
/// numbers are the same bits as the four-direction evaluation, for half its derivative work.
fn surface_reflectance_narrow<T: Real>(
    n_w: T,
    thickness_nm: T,
    n_sub: T,
    theta: T,
    lambda_nm: f64,
) -> Option<(T, T)> {
    use crate::dualn::{Dual4, DualN};
    if std::mem::size_of::<T>() != std::mem::size_of::<Dual4>() {
        return None;
    }
    let ins = [
        n_w.lanes()?,
        thickness_nm.lanes()?,
        n_sub.lanes()?,
        theta.lanes()?,
    ];
    // The lanes (1..=4 of `lanes()`) carried into the two narrow directions; 0 = idle.
    let mut dirs = [0usize; 2];
    let mut used = 0;
    for k in 1..5 {
        if ins.iter().any(|l| l[k] != 0.0) {
            if used == 2 {
                return None;
            }
            dirs[used] = k;
            used += 1;
        }
    }
    let narrow = |l: [f64; 5]| {
        let lane = |j: usize| if dirs[j] == 0 { 0.0 } else { l[dirs[j]] };
        DualN::<2>::new(l[0], [lane(0), lane(1)])
    };
    let (rs, rp) = surface_reflectance_of(
        narrow(ins[0]),
        narrow(ins[1]),
        narrow(ins[2]),
        narrow(ins[3]),
        lambda_nm,
    );
    let widen = |x: DualN<2>| {
        let mut l = [x.re, 0.0, 0.0, 0.0, 0.0];
        for (j, &k) in dirs.iter().enumerate() {
            if k != 0 {
                l[k] = x.eps[j];
            }
        }
        T::from_lanes(l)
    };
    Some((widen(rs)?, widen(rp)?))
}

/// The film pair with derivative parts, memoised like [`film_memo`] on the exact bits of every
/// input's value and derivative part: within one dual pass the specular and the diffuse part
/// of a composite evaluate the same film at the same θi (a pass for n_w or d), so the second
/// is a hit. Same numbers as computing it (values and derivatives rebuilt exactly).
///
/// One-direction duals only: for a four-direction [`Dual4`](crate::dualn::Dual4) pass a miss
/// (hashing, comparing and inserting the five-times wider key) costs more than the film
/// itself (callgrind, the 6-band cross-check fit: 5 % more instructions with such a memo).
fn film_memo_dual<T: Real>(n_w: T, d: T, n_sub: T, theta: T, lambda_nm: f64) -> (T, T) {
    use crate::memo::SetMemo;
    // At most one derivative lane (f64, Dual): the key's lanes 2.. are then always 0.
    if std::mem::size_of::<T>() > std::mem::size_of::<crate::scalar::Dual>() {
        return surface_reflectance_of(n_w, d, n_sub, theta, lambda_nm);
    }
    let (Some(a), Some(b), Some(c), Some(e)) =
        (n_w.lanes(), d.lanes(), n_sub.lanes(), theta.lanes())
    else {
        return surface_reflectance_of(n_w, d, n_sub, theta, lambda_nm);
    };
    use std::cell::RefCell;
    thread_local! {
        // Key [0; 9] (d = 0) never occurs here (d > 0), so the initial entries never match.
        static MEMO: RefCell<SetMemo<9, [f64; 4], 4>> =
            RefCell::new(SetMemo::new(8, [0; 9], [0.0; 4]));
    }
    let key = [
        a[0].to_bits(),
        a[1].to_bits(),
        b[0].to_bits(),
        b[1].to_bits(),
        c[0].to_bits(),
        c[1].to_bits(),
        e[0].to_bits(),
        e[1].to_bits(),
        lambda_nm.to_bits(),
    ];
    let v = MEMO.with(|m| {
        m.borrow_mut().get_or_insert_with(key, || {
            let (rs, rp) = surface_reflectance_of(n_w, d, n_sub, theta, lambda_nm);
            let l = |x: T| x.lanes().unwrap_or([x.re(), 0.0, 0.0, 0.0, 0.0]);
            let (ls, lp) = (l(rs), l(rp));
            [ls[0], ls[1], lp[0], lp[1]]
        })
    });
    let part =
        |re: f64, eps: f64| T::from_lanes([re, eps, 0.0, 0.0, 0.0]).unwrap_or_else(|| T::cst(re));
    (part(v[0], v[1]), part(v[2], v[3]))
}

/// The film pair (f64) through a small per-thread, 4-way set-associative memo keyed by the exact
/// bits of (n_w, d, n_sub, θ, λ): the same numbers, computed once. A fit re-evaluates the same
/// geometries every iteration and in every dual pass, and mirror models evaluate the film at
/// θi for the specular term and again for the diffuse term's transmission; with the wax held
/// (the thesis fit) each pair is then computed once per fit. A miss only recomputes; memory
/// is fixed (1024 × 4 entries, 224 KiB per thread); see [`crate::memo::SetMemo`].
fn film_memo(n_w: f64, d: f64, n_sub: f64, theta: f64, lambda_nm: f64) -> (f64, f64) {
    use crate::memo::SetMemo;
    use std::cell::RefCell;
    thread_local! {
        // Key [0; 5] (d = 0) never occurs here (d > 0), so the initial entries never match.
        static MEMO: RefCell<SetMemo<5, (f64, f64), 4>> =
            RefCell::new(SetMemo::new(10, [0; 5], (0.0, 0.0)));
    }
    let key = [
        n_w.to_bits(),
        d.to_bits(),
        n_sub.to_bits(),
        theta.to_bits(),
        lambda_nm.to_bits(),
    ];
    MEMO.with(|m| {
        m.borrow_mut().get_or_insert_with(key, || {
            surface_reflectance_of(n_w, d, n_sub, theta, lambda_nm)
        })
    })
}

/// [`surface_reflectance`] in the scalar given (no constant shortcut).
#[inline]
fn surface_reflectance_of<T: Real>(
    n_w: T,
    thickness_nm: T,
    n_sub: T,
    theta: T,
    lambda_nm: f64,
) -> (T, T) {
    if thickness_nm.re() > 0.0 {
        thin_film::reflectance_air(
            Complex::real(n_w),
            thickness_nm,
            Complex::real(n_sub),
            theta,
            T::cst(lambda_nm),
        )
    } else {
        fresnel::reflectance_air(n_w, T::cst(0.0), theta)
    }
}

/// [`surface_reflectance`] at the facet angle θa given by `cos2a` = cos 2θa: the bare interface
/// by real arithmetic from cos θa = √((1 + cos 2θa)/2) and sin²θa = (1 − cos 2θa)/2 (no
/// inverse cosine), the film (or an index below 1) through θa itself.
#[inline]
fn surface_reflectance_half_angle<T: Real>(
    n_w: T,
    thickness_nm: T,
    n_sub: T,
    cos2a: f64,
    lambda_nm: f64,
) -> (T, T) {
    let sin2 = 0.5 * (1.0 - cos2a);
    if thickness_nm.re() > 0.0 || n_w.re() * n_w.re() < sin2 {
        let theta_a = 0.5 * cos2a.acos();
        return surface_reflectance(n_w, thickness_nm, n_sub, T::cst(theta_a), lambda_nm);
    }
    fresnel::reflectance_air_real(n_w, (0.5 * (1.0 + cos2a)).sqrt(), sin2)
}

/// The seven additive channel outputs from (brf_s, brf_p, Q, U, brf_pol).
#[inline]
fn channels<T: Real>(o: &mut [T], s: T, p: T, q: T, u: T, pol: T) {
    let tot = (s + p) * 0.5;
    o[0] = s;
    o[1] = p;
    o[2] = tot;
    o[3] = pol;
    o[4] = tot - pol;
    o[5] = q;
    o[6] = u;
}

const CHANNEL_OUTPUTS: [OutputSpec; 7] = [
    OutputSpec::new(
        "brf_s",
        "–",
        "s channel reflectance factor R^s = 2 L90 / L_id",
    ),
    OutputSpec::new(
        "brf_p",
        "–",
        "p channel reflectance factor R^p = 2 L0 / L_id",
    ),
    OutputSpec::new("brf", "–", "total BRF (brf_s + brf_p)/2"),
    OutputSpec::new(
        "brf_pol",
        "–",
        "signed polarized BRF Q·BRF of (T45); < 0 where p exceeds s",
    ),
    OutputSpec::new("brf_up", "–", "unpolarized BRF, brf − brf_pol (T45)"),
    OutputSpec::new(
        "stokes_q",
        "–",
        "Stokes Q / L_id, camera frame (Q = L0 − L90)",
    ),
    OutputSpec::new(
        "stokes_u",
        "–",
        "Stokes U / L_id, camera frame (U = L45 − L135)",
    ),
];

macro_rules! outputs_with {
    ($($extra:expr),* $(,)?) => {
        &[
            CHANNEL_OUTPUTS[0], CHANNEL_OUTPUTS[1], CHANNEL_OUTPUTS[2], CHANNEL_OUTPUTS[3],
            CHANNEL_OUTPUTS[4], CHANNEL_OUTPUTS[5], CHANNEL_OUTPUTS[6], $($extra),*
        ]
    };
}

const P_N_W: ParamSpec = ParamSpec::new(
    "n_w",
    "n_w",
    "–",
    1.5,
    1.0,
    4.0,
    "wax refractive index at 550 nm",
);
const P_N_W_SLOPE: ParamSpec = ParamSpec::new(
    "n_w_slope",
    "dn_w/dλ",
    "nm⁻¹",
    0.0,
    -1e-3,
    1e-3,
    "linear dispersion of n_w: n_w + slope·(λ − 550)",
);
const P_THICK: ParamSpec = ParamSpec::new(
    "thickness_nm",
    "d",
    "nm",
    0.0,
    0.0,
    20000.0,
    "wax film thickness; 0 = bare wax interface (no film)",
);
const P_N_SUB: ParamSpec = ParamSpec::new(
    "n_sub",
    "n_sub",
    "–",
    1.415,
    1.0,
    4.0,
    "epidermis (substrate) index under the wax film",
);

fn check_index(
    model: &'static str,
    n_w: f64,
    slope: f64,
    lambda_nm: f64,
) -> Result<(), ModelError> {
    let n = n_w + slope * (lambda_nm - N_W_REF_NM);
    if !(1.0..=4.0).contains(&n) {
        return Err(ModelError::Parameter {
            model,
            name: "n_w_slope".into(),
            value: slope,
            reason: format!(
                "gives n_w({lambda_nm} nm) = {n}, outside [1, 4]; reduce |n_w_slope| (thesis: −1.25e-4 nm⁻¹)"
            ),
        });
    }
    Ok(())
}

/// Range check of `p` against `specs`, then the wax law n_w(λ) (at `p[i_nw]`, slope at
/// `p[i_nw + 1]`) inside [1, 4] at both ends of the supported band range, 400–2500 nm.
fn check_with_wax_law(
    model: &'static str,
    specs: &[ParamSpec],
    p: &[f64],
    i_nw: usize,
) -> Result<(), ModelError> {
    crate::model::check_ranges(model, specs, p)?;
    check_index(model, p[i_nw], p[i_nw + 1], 400.0)?;
    check_index(model, p[i_nw], p[i_nw + 1], 2500.0)
}

// ---------------------------------------------------------------------------------------------

const LC_PARAMS: &[ParamSpec] = &[
    ParamSpec::new(
        "k_l",
        "c(λ)",
        "–",
        0.2,
        0.0,
        1.0,
        "diffuse reflectance coefficient c(λ) of (T42)",
    )
    .per_band(),
    P_N_W,
    P_N_W_SLOPE,
    P_THICK,
    P_N_SUB,
];
const LC_OUTPUTS: &[OutputSpec] = outputs_with!(
    OutputSpec::new("q_diff", "–", "Q_diff = (t21s − t21p)/(t21s + t21p) ≤ 0"),
    OutputSpec::new("k_l_eff", "–", "k_L(θi) = c(λ)·(1 − F(θi)) (T42)"),
);

/// `lambertian_cuticle`: diffuse light leaving through the cuticle.
#[derive(Clone, Copy, Debug, Default)]
pub struct LambertianCuticle;

impl LambertianCuticle {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes(self.id(), p, LC_PARAMS.len(), geoms, out, LC_OUTPUTS.len())?;
        let (c, n_w0, slope, d, n_sub) = (p[0], p[1], p[2], p[3], p[4]);
        // Without dispersion or film the Fresnel pairs depend on the angle only: the last ones
        // are kept while θi (θr) repeats, as it does across the bands of a cube.
        let lambda_free = wax_is_lambda_free(slope, d);
        let mut last_i: Option<(u64, (T, T))> = None;
        let mut last_r: Option<(u64, (T, T))> = None;
        for (g, o) in geoms.iter().zip(out.chunks_exact_mut(LC_OUTPUTS.len())) {
            let n_w = wax_index(n_w0, slope, g.wavelength_nm);
            let at = |theta: f64, last: &mut Option<(u64, (T, T))>| match *last {
                Some((k, v)) if lambda_free && k == theta.to_bits() => v,
                _ => {
                    let v = surface_reflectance(n_w, d, n_sub, T::cst(theta), g.wavelength_nm);
                    *last = Some((theta.to_bits(), v));
                    v
                }
            };
            let incident = at(g.theta_i, &mut last_i);
            // Mirror geometry views at the incidence angle: the same pair.
            let view = if g.theta_r == g.theta_i {
                incident
            } else {
                at(g.theta_r, &mut last_r)
            };
            diffuse_at(c, incident, view, o);
        }
        Ok(())
    }
}

/// `lambertian_cuticle`'s outputs at one geometry from c(λ) and the surface pairs
/// (R_s, R_p) at θi (`incident`) and θr (`view`).
#[inline(always)]
fn diffuse_at<T: Real>(c: T, incident: (T, T), view: (T, T), o: &mut [T]) {
    let ((rsi, rpi), (rsr, rpr)) = (incident, view);
    let kl = c * (T::cst(1.0) - (rsi + rpi) * 0.5);
    let (ts, tp) = (T::cst(1.0) - rsr, T::cst(1.0) - rpr);
    let (s, pp) = (kl * ts, kl * tp);
    let pol = (s - pp) * 0.5;
    channels(o, s, pp, -pol, T::cst(0.0), pol);
    let den = ts + tp;
    o[7] = if den.re() > 0.0 {
        (ts - tp) / den
    } else {
        T::cst(0.0)
    };
    o[8] = kl;
}

impl Model for LambertianCuticle {
    fn id(&self) -> &'static str {
        "lambertian_cuticle"
    }
    fn summary(&self) -> &'static str {
        "diffuse interior light leaving through the cuticle, s/p (T41-T44)"
    }
    fn params(&self) -> &'static [ParamSpec] {
        LC_PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &[Input::ThetaI, Input::ThetaR, Input::Wavelength]
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        LC_OUTPUTS
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            spectral: true,
            polarized: true,
            angular: true,
        }
    }
    fn check_params(&self, p: &[f64]) -> Result<(), ModelError> {
        check_with_wax_law(self.id(), LC_PARAMS, p, 1)
    }
    forward_eval!();
}

// ---------------------------------------------------------------------------------------------

const PC_PARAMS: &[ParamSpec] = &[
    prospect_d::PARAMS[0],
    prospect_d::PARAMS[1],
    prospect_d::PARAMS[2],
    prospect_d::PARAMS[3],
    prospect_d::PARAMS[4],
    prospect_d::PARAMS[5],
    prospect_d::PARAMS[6],
    P_N_W,
    P_N_W_SLOPE,
    P_THICK,
    P_N_SUB,
];
const PC_OUTPUTS: &[OutputSpec] = outputs_with!(
    OutputSpec::new("q_diff", "–", "Q_diff = (t21s − t21p)/(t21s + t21p) ≤ 0"),
    OutputSpec::new(
        "k_l_eff",
        "–",
        "k_L(θi) = c(λ)·(1 − F(θi)) (T42), c(λ) from PROSPECT-D"
    ),
);

/// `prospect_cuticle`: diffuse light through the cuticle with c(λ) from PROSPECT-D.
#[derive(Clone, Copy, Debug, Default)]
pub struct ProspectCuticle;

impl ProspectCuticle {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes(self.id(), p, PC_PARAMS.len(), geoms, out, PC_OUTPUTS.len())?;
        let pro = [p[0], p[1], p[2], p[3], p[4], p[5], p[6], T::cst(40.0)];
        let lc = [T::cst(0.0), p[7], p[8], p[9], p[10]];
        let mut last: Option<(f64, T)> = None;
        for (g, o) in geoms.iter().zip(out.chunks_exact_mut(PC_OUTPUTS.len())) {
            let c = match last {
                Some((w, c)) if w == g.wavelength_nm => c,
                _ => {
                    let b = prospect_d::band(g.wavelength_nm)?;
                    let c = prospect_d::leaf_rt(&b, &pro).0;
                    last = Some((g.wavelength_nm, c));
                    c
                }
            };
            let mut q = lc;
            q[0] = c;
            let mut tmp = [T::cst(0.0); 9];
            LambertianCuticle.eval_t(&q, std::slice::from_ref(g), &mut tmp)?;
            o.copy_from_slice(&tmp);
        }
        Ok(())
    }
}

impl Model for ProspectCuticle {
    fn id(&self) -> &'static str {
        "prospect_cuticle"
    }
    fn summary(&self) -> &'static str {
        "diffuse light through the cuticle, s/p, with c(lambda) = PROSPECT-D reflectance (T41-T42)"
    }
    fn params(&self) -> &'static [ParamSpec] {
        PC_PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &[Input::ThetaI, Input::ThetaR, Input::Wavelength]
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        PC_OUTPUTS
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            spectral: true,
            polarized: true,
            angular: true,
        }
    }
    fn check_params(&self, p: &[f64]) -> Result<(), ModelError> {
        crate::model::check_ranges(self.id(), PC_PARAMS, p)?;
        let mut pro = [0.0; 8];
        pro[..7].copy_from_slice(&p[..7]);
        pro[7] = 40.0;
        prospect_d::ProspectD.check_params(&pro)?;
        check_index(self.id(), p[7], p[8], 400.0)?;
        check_index(self.id(), p[7], p[8], 2500.0)
    }
    fn check_geometry(&self, g: &Geometry) -> Result<(), ModelError> {
        crate::model::check_geometry_default(self.id(), self.inputs(), g)?;
        prospect_d::band(g.wavelength_nm).map(|_| ())
    }
    forward_eval!();
}

// ---------------------------------------------------------------------------------------------

const SM_PARAMS: &[ParamSpec] = &[
    ParamSpec::new(
        "sigma_nm",
        "σs",
        "nm",
        50.0,
        0.0,
        2000.0,
        "rms surface height",
    ),
    ParamSpec::new(
        "lc_nm",
        "lc",
        "nm",
        1200.0,
        10.0,
        1e5,
        "surface correlation length",
    ),
    P_N_W,
    P_N_W_SLOPE,
    P_THICK,
    P_N_SUB,
    ParamSpec::new(
        "omega_sr",
        "Ω_d",
        "sr",
        1.0,
        0.0,
        2.0 * PI,
        "detector projected solid angle (1 = thesis (T33))",
    )
    .open_min(),
];
const SM_OUTPUTS: &[OutputSpec] = outputs_with!(
    OutputSpec::new(
        "specular_fraction",
        "–",
        "coherent fraction A = exp(−(4π cosθi σrel/λ)²) (T31)"
    ),
    OutputSpec::new("sigma_rel_nm", "nm", "band-limited roughness σrel (T17)"),
);

/// `specular_mirror`: coherent specular reflection seen in mirror geometry.
#[derive(Clone, Copy, Debug, Default)]
pub struct SpecularMirror;

impl SpecularMirror {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes(self.id(), p, SM_PARAMS.len(), geoms, out, SM_OUTPUTS.len())?;
        let (n_w0, slope, d, n_sub) = (p[2], p[3], p[4], p[5]);
        for (g, o) in geoms.iter().zip(out.chunks_exact_mut(SM_OUTPUTS.len())) {
            let n_w = wax_index(n_w0, slope, g.wavelength_nm);
            let film = surface_reflectance(n_w, d, n_sub, T::cst(g.theta_i), g.wavelength_nm);
            specular_at(p, g, film, o);
        }
        Ok(())
    }
}

/// `specular_mirror`'s outputs at one geometry from its parameters `p` and the surface pair
/// (R_s, R_p) at θi.
#[inline(always)]
fn specular_at<T: Real>(p: &[T], g: &Geometry, (rs, rp): (T, T), o: &mut [T]) {
    let (sig, lc, omega) = (p[0], p[1], p[6]);
    let th = T::cst(g.theta_i);
    let srel = roughness::sigma_rel(sig, lc, th, T::cst(g.wavelength_nm));
    let x = srel * (4.0 * PI * g.theta_i.cos() / g.wavelength_nm);
    let a = (-(x * x)).exp();
    let k = a * PI / omega;
    let (s, pp) = (rs * k, rp * k);
    let pol = (s - pp) * 0.5;
    channels(o, s, pp, -pol, T::cst(0.0), pol);
    o[7] = a;
    o[8] = srel;
}

/// Positions of the wax parameters (n_w, n_w_slope, thickness_nm, n_sub) among
/// `specular_mirror`'s and `lambertian_cuticle`'s parameters: the two ranges
/// [`mirror_pair`] requires equal.
pub const MIRROR_PAIR_WAX: (std::ops::Range<usize>, std::ops::Range<usize>) = (2..6, 1..5);

/// `specular_mirror` (parameters `spec`) and `lambertian_cuticle` (`diff`) at the mirror
/// geometries `geoms` (θr = θi), handing `sink` each geometry's index and the two parts'
/// output blocks. The wax of the two parts must be one ([`MIRROR_PAIR_WAX`], value
/// and derivative parts: n_w, n_w_slope, thickness_nm, n_sub): the surface pair at θi is then
/// the same for both, and is computed once per geometry instead of once per part — the film
/// is most of either part's cost. The same numbers as evaluating the two models.
///
/// # Errors
/// [`ModelError::Shape`] for parameter vectors of the wrong length, a wax that differs, or a
/// scalar without [`Real::lanes`] (whose equality cannot be checked).
pub fn mirror_pair<T: Real>(
    spec: &[T],
    diff: &[T],
    geoms: &[Geometry],
    mut sink: impl FnMut(usize, &[T], &[T]),
) -> Result<(), ModelError> {
    let same = |a: &T, b: &T| match (a.lanes(), b.lanes()) {
        (Some(x), Some(y)) => x.iter().zip(&y).all(|(u, v)| u.to_bits() == v.to_bits()),
        _ => false,
    };
    if spec.len() != SM_PARAMS.len()
        || diff.len() != LC_PARAMS.len()
        || !spec[MIRROR_PAIR_WAX.0]
            .iter()
            .zip(&diff[MIRROR_PAIR_WAX.1])
            .all(|(a, b)| same(a, b))
    {
        return Err(ModelError::Shape(format!(
            "mirror_pair: {} specular and {} diffuse parameters with one wax expected",
            spec.len(),
            diff.len()
        )));
    }
    let (n_w0, slope, d, n_sub) = (spec[2], spec[3], spec[4], spec[5]);
    let mut so = [T::cst(0.0); SM_OUTPUTS.len()];
    let mut dout = [T::cst(0.0); LC_OUTPUTS.len()];
    for (i, g) in geoms.iter().enumerate() {
        let n_w = wax_index(n_w0, slope, g.wavelength_nm);
        let film = surface_reflectance(n_w, d, n_sub, T::cst(g.theta_i), g.wavelength_nm);
        specular_at(spec, g, film, &mut so);
        diffuse_at(diff[0], film, film, &mut dout);
        sink(i, &so, &dout);
    }
    Ok(())
}

impl Model for SpecularMirror {
    fn id(&self) -> &'static str {
        "specular_mirror"
    }
    fn summary(&self) -> &'static str {
        "coherent specular reflection in mirror geometry: pi R A / Omega_d (T33), film or bare wax"
    }
    fn params(&self) -> &'static [ParamSpec] {
        SM_PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &[Input::ThetaI, Input::Wavelength]
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        SM_OUTPUTS
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            spectral: true,
            polarized: true,
            angular: true,
        }
    }
    fn check_params(&self, p: &[f64]) -> Result<(), ModelError> {
        check_with_wax_law(self.id(), SM_PARAMS, p, 2)
    }
    forward_eval!();
}

// ---------------------------------------------------------------------------------------------

const CP_PARAMS: &[ParamSpec] = &[
    P_N_W,
    P_N_W_SLOPE,
    ParamSpec::new(
        "slope",
        "σ",
        "–",
        0.2,
        0.0,
        2.0,
        "rms facet slope (not a length)",
    )
    .open_min(),
];
const CP_OUTPUTS: &[OutputSpec] = outputs_with!(OutputSpec::new(
    "q_spec",
    "–",
    "Q_spec = (Rs − Rp)/(Rs + Rp) at θa"
),);

/// `cook_torrance_pol`: the Cook–Torrance specular lobe with s/p channels and Stokes Q/U.
#[derive(Clone, Copy, Debug, Default)]
pub struct CookTorrancePol;

impl CookTorrancePol {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes(self.id(), p, CP_PARAMS.len(), geoms, out, CP_OUTPUTS.len())?;
        for (g, o) in geoms.iter().zip(out.chunks_exact_mut(CP_OUTPUTS.len())) {
            let n_w = wax_index(p[0], p[1], g.wavelength_nm);
            let (ti, tr, ph) = (T::cst(g.theta_i), T::cst(g.theta_r), T::cst(g.phi));
            let ct = cook_torrance::cook_torrance(n_w, p[2], ti, tr, ph);
            let den = ct.rs + ct.rp;
            let q_spec = if den.re() > 0.0 {
                (ct.rs - ct.rp) / den
            } else {
                T::cst(0.0)
            };
            let (c2, s2) = polarization::facet_rotation(ti, tr, ph);
            let i = ct.brf;
            let qf = -(q_spec * i);
            let (q, u) = (qf * c2, qf * s2);
            channels(o, i - q, i + q, q, u, q_spec * i);
            o[7] = q_spec;
        }
        Ok(())
    }
}

impl Model for CookTorrancePol {
    fn id(&self) -> &'static str {
        "cook_torrance_pol"
    }
    fn summary(&self) -> &'static str {
        "Cook-Torrance specular lobe (Bousquet) with s/p channels and Stokes Q/U (facet frame rotated)"
    }
    fn params(&self) -> &'static [ParamSpec] {
        CP_PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &[Input::ThetaI, Input::ThetaR, Input::Phi, Input::Wavelength]
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        CP_OUTPUTS
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            spectral: true,
            polarized: true,
            angular: true,
        }
    }
    fn check_params(&self, p: &[f64]) -> Result<(), ModelError> {
        check_with_wax_law(self.id(), CP_PARAMS, p, 0)
    }
    forward_eval!();
}

// ---------------------------------------------------------------------------------------------

const GP_PARAMS: &[ParamSpec] = &[
    ParamSpec::new(
        "sigma_nm",
        "σs",
        "nm",
        50.0,
        0.0,
        2000.0,
        "rms surface height",
    ),
    ParamSpec::new(
        "lc_nm",
        "lc",
        "nm",
        1200.0,
        10.0,
        1e5,
        "surface correlation length",
    ),
    P_N_W,
    P_N_W_SLOPE,
    P_THICK,
    P_N_SUB,
];
const GP_OUTPUTS: &[OutputSpec] = outputs_with!(
    OutputSpec::new("q_spec", "–", "Q_spec = (Rs − Rp)/(Rs + Rp) at θa"),
    OutputSpec::new("asf", "sr⁻¹", "GHS angle spread function K·S (no δ, no R)"),
    OutputSpec::new(
        "specular_fraction",
        "–",
        "coherent fraction A = exp(−a²(γi))"
    ),
);

/// `ghs_pol`: the GHS scatter lobe with s/p channels and Stokes Q/U.
#[derive(Clone, Copy, Debug, Default)]
pub struct GhsPol;

/// Whether the wax surface's Fresnel pair is the same at every wavelength for one angle: no
/// dispersion (slope exactly 0, in its derivative part too) and no film (d ≤ 0 selects the
/// bare interface in [`surface_reflectance`]). Then per-angle values may be kept across bands.
#[inline]
fn wax_is_lambda_free<T: Real>(slope: T, thickness_nm: T) -> bool {
    slope.re() == 0.0 && slope.eps() == 0.0 && thickness_nm.re() <= 0.0
}

/// The trigonometry of one (θi, θr, φ) for [`GhsPol`]: γs = cos θr, the specular distance ρ,
/// cos 2θa of the facet, the Stokes rotation (cos 2η, sin 2η) and, where λ-free, the facet's
/// Fresnel pair.
struct ViewTrig<T> {
    key: [u64; 3],
    cr: f64,
    rho: f64,
    cos2a: f64,
    c2: f64,
    s2: f64,
    facet: Option<(T, T)>,
}

impl<T: Real> ViewTrig<T> {
    fn new(key: [u64; 3], g: &Geometry) -> Self {
        let (si, ci) = g.theta_i.sin_cos();
        let (sr, cr) = g.theta_r.sin_cos();
        let (sp, cp) = g.phi.sin_cos();
        let (da, db) = (sr * cp + si, sr * sp);
        let (c2, s2) = polarization::facet_rotation_trig([si, ci], [sr, cr], [sp, cp]);
        Self {
            key,
            cr,
            rho: (da * da + db * db).sqrt(),
            cos2a: (ci * cr + si * sr * cp).clamp(-1.0, 1.0),
            c2,
            s2,
            facet: None,
        }
    }
}

impl GhsPol {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes(self.id(), p, GP_PARAMS.len(), geoms, out, GP_OUTPUTS.len())?;
        let (sig, lc, n_w0, slope, d, n_sub) = (p[0], p[1], p[2], p[3], p[4], p[5]);
        // Incidences (λ, θi) → GHS state, F(θi) and n_w(λ); the last hit is tried first (cubes
        // come band by band or angle by angle), then the index.
        let mut index: HashMap<(u64, u64), usize> = HashMap::new();
        let mut cache: Vec<(ghs::GhsIncidence<T>, T, T)> = Vec::new();
        let mut last: Option<((u64, u64), usize)> = None;
        let mut angles: Option<ViewTrig<T>> = None;
        let lambda_free = wax_is_lambda_free(slope, d);
        for (g, o) in geoms.iter().zip(out.chunks_exact_mut(GP_OUTPUTS.len())) {
            let key = (g.wavelength_nm.to_bits(), g.theta_i.to_bits());
            let idx = match last {
                Some((k, i)) if k == key => i,
                _ => match index.get(&key) {
                    Some(&i) => i,
                    None => {
                        let inc = ghs::GhsIncidence::new(
                            sig,
                            lc,
                            g.theta_i,
                            g.wavelength_nm,
                            ghs::K_RTOL,
                        )?;
                        let n_w = wax_index(n_w0, slope, g.wavelength_nm);
                        let (rs, rp) =
                            surface_reflectance(n_w, d, n_sub, T::cst(g.theta_i), g.wavelength_nm);
                        cache.push((inc, (rs + rp) * 0.5, n_w));
                        index.insert(key, cache.len() - 1);
                        cache.len() - 1
                    }
                },
            };
            last = Some((key, idx));
            let (inc, f_i, n_w) = &cache[idx];
            // One set of sines and cosines for the lobe, the facet angle and the rotation, kept
            // while (θi, θr, φ) repeat (cubes list the bands of one direction together).
            let akey = [g.theta_i.to_bits(), g.theta_r.to_bits(), g.phi.to_bits()];
            if angles.as_ref().is_none_or(|a| a.key != akey) {
                angles = Some(ViewTrig::new(akey, g));
            }
            let ang = angles.as_mut().expect("set above");
            let asf = inc.asf_at(ang.cr, ang.rho);
            let i = *f_i * asf * PI;
            // Polarization of the facet mapping the source to the view: cos 2θa = ωi·ωr. The
            // facet's Fresnel pair depends on λ only through n_w(λ) and a film: without either
            // it is kept with the angles.
            let (rs, rp) = match ang.facet {
                Some(f) if lambda_free => f,
                _ => {
                    let f =
                        surface_reflectance_half_angle(*n_w, d, n_sub, ang.cos2a, g.wavelength_nm);
                    ang.facet = Some(f);
                    f
                }
            };
            let den = rs + rp;
            let q_spec = if den.re() > 0.0 {
                (rs - rp) / den
            } else {
                T::cst(0.0)
            };
            let (c2, s2) = (T::cst(ang.c2), T::cst(ang.s2));
            let qf = -(q_spec * i);
            let (q, u) = (qf * c2, qf * s2);
            channels(o, i - q, i + q, q, u, q_spec * i);
            o[7] = q_spec;
            o[8] = asf;
            o[9] = inc.specular_fraction();
        }
        Ok(())
    }
}

impl Model for GhsPol {
    fn id(&self) -> &'static str {
        "ghs_pol"
    }
    fn summary(&self) -> &'static str {
        "GHS scatter lobe pi F(theta_i) K S (SPEC 5) with s/p channels and Stokes Q/U, film or bare wax"
    }
    fn params(&self) -> &'static [ParamSpec] {
        GP_PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &[Input::ThetaI, Input::ThetaR, Input::Phi, Input::Wavelength]
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        GP_OUTPUTS
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities {
            spectral: true,
            polarized: true,
            angular: true,
        }
    }
    fn check_params(&self, p: &[f64]) -> Result<(), ModelError> {
        check_with_wax_law(self.id(), GP_PARAMS, p, 2)
    }
    fn check_geometry(&self, g: &Geometry) -> Result<(), ModelError> {
        crate::model::check_geometry_default(self.id(), self.inputs(), g)?;
        if g.theta_i >= std::f64::consts::FRAC_PI_2 {
            return Err(ModelError::Geometry {
                model: "ghs_pol",
                field: "theta_i_deg",
                value: g.theta_i.to_degrees(),
                reason:
                    "GHS needs θi < 90 deg (grazing incidence has no specular point on the disc)"
                        .into(),
            });
        }
        Ok(())
    }
    forward_eval!();
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{eval_with_jacobian, finite_difference_jacobian};

    fn g(ti: f64, tr: f64, phi: f64, wl: f64) -> Geometry {
        Geometry::from_deg(ti, tr, phi, wl)
    }

    #[test]
    fn lambertian_cuticle_transmission_is_one_minus_r_and_q_diff_nonpositive() {
        let m = LambertianCuticle;
        let p = [0.4, 1.5, 0.0, 0.0, 1.415];
        let gs: Vec<Geometry> = (0..=17)
            .map(|i| g(30.0, i as f64 * 5.0, 0.0, 550.0))
            .collect();
        let mut o = vec![0.0; gs.len() * LC_OUTPUTS.len()];
        m.eval(&p, &gs, &mut o).unwrap();
        let f_i = fresnel::unpolarized_air(1.5, 30f64.to_radians());
        for (k, row) in o.chunks(LC_OUTPUTS.len()).enumerate() {
            let (rs, rp) = fresnel::reflectance_air(1.5, 0.0, gs[k].theta_r);
            let kl = 0.4 * (1.0 - f_i);
            assert!((row[0] - kl * (1.0 - rs)).abs() < 1e-15);
            assert!((row[1] - kl * (1.0 - rp)).abs() < 1e-15);
            assert!(row[7] <= 1e-15, "Q_diff ≤ 0");
            assert!(
                (row[3] - row[7] * row[2]).abs() < 1e-15,
                "brf_pol = Q_diff·BRF_diff"
            );
            assert!((row[2] + row[5] - row[1]).abs() < 1e-15, "R^p = I + Q");
        }
    }

    #[test]
    fn specular_mirror_smooth_limit_is_pi_fresnel_over_omega() {
        let m = SpecularMirror;
        let p = [0.0, 1200.0, 1.5, 0.0, 0.0, 1.415, 0.5];
        let gs = [g(40.0, 0.0, 0.0, 600.0)];
        let mut o = vec![0.0; SM_OUTPUTS.len()];
        m.eval(&p, &gs, &mut o).unwrap();
        let (rs, rp) = fresnel::reflectance_air(1.5, 0.0, 40f64.to_radians());
        assert!((o[0] - PI * rs / 0.5).abs() < 1e-14 && (o[1] - PI * rp / 0.5).abs() < 1e-14);
        assert_eq!(o[7], 1.0);
        // Roughness damps the coherent part and never raises it.
        let p2 = [80.0, 1200.0, 1.5, 0.0, 0.0, 1.415, 0.5];
        let mut o2 = vec![0.0; SM_OUTPUTS.len()];
        m.eval(&p2, &gs, &mut o2).unwrap();
        assert!(o2[7] < 1.0 && o2[7] > 0.0 && o2[0] < o[0]);
    }

    #[test]
    fn cook_torrance_pol_principal_plane_channels_match_fresnel_split() {
        let m = CookTorrancePol;
        let p = [1.5, 0.0, 0.3];
        let gs = [g(50.0, 40.0, 180.0, 550.0), g(50.0, 40.0, 120.0, 550.0)];
        let mut o = vec![0.0; 2 * CP_OUTPUTS.len()];
        m.eval(&p, &gs, &mut o).unwrap();
        let ct = cook_torrance::cook_torrance(1.5, 0.3, gs[0].theta_i, gs[0].theta_r, gs[0].phi);
        let f = (ct.rs + ct.rp) / 2.0;
        assert!(
            (o[0] - ct.brf * ct.rs / f).abs() < 1e-14,
            "s channel = BRF·Rs/F in plane"
        );
        assert!((o[1] - ct.brf * ct.rp / f).abs() < 1e-14);
        assert!(o[6].abs() < 1e-15, "U = 0 in the principal plane");
        let off = &o[CP_OUTPUTS.len()..];
        assert!(off[6].abs() > 0.0, "U ≠ 0 off the plane");
        let dolp = (off[5].powi(2) + off[6].powi(2)).sqrt() / off[2];
        assert!(
            (dolp - off[7].abs()).abs() < 1e-12,
            "DoLP = |Q_spec| for a pure specular term"
        );
    }

    #[test]
    fn leaf_components_jacobians_match_finite_differences() {
        let gs = [
            g(20.0, 35.0, 150.0, 480.0),
            g(55.0, 10.0, 60.0, 700.0),
            g(3.6, 3.6, 180.0, 550.0),
        ];
        let cases: Vec<(Box<dyn Model>, Vec<f64>)> = vec![
            (
                Box::new(LambertianCuticle),
                vec![0.3, 1.49, -1e-4, 403.0, 1.43],
            ),
            (
                Box::new(LambertianCuticle),
                vec![0.3, 1.49, -1e-4, 0.0, 1.43],
            ),
            (
                Box::new(SpecularMirror),
                vec![70.0, 1500.0, 1.5, -1e-4, 403.0, 1.43, 0.8],
            ),
            (Box::new(CookTorrancePol), vec![1.52, -5e-5, 0.25]),
            (
                Box::new(GhsPol),
                vec![70.0, 1200.0, 1.5, -1e-4, 403.0, 1.43],
            ),
            (
                Box::new(ProspectCuticle),
                vec![
                    1.7, 45.0, 9.0, 1.0, 0.1, 0.012, 0.006, 1.5, -1e-4, 0.0, 1.415,
                ],
            ),
        ];
        for (m, p) in cases {
            m.check_params(&p).unwrap();
            let n = gs.len() * m.outputs().len();
            let mut v = vec![0.0; n];
            let mut j = vec![0.0; n * p.len()];
            eval_with_jacobian(m.as_ref(), &p, &gs, &mut v, &mut j).unwrap();
            let fd = finite_difference_jacobian(m.as_ref(), &p, &gs, 1e-6).unwrap();
            for (k, (a, b)) in j.iter().zip(&fd).enumerate() {
                let param = &m.params()[k % p.len()];
                if param.name == "thickness_nm" && p[k % p.len()] == 0.0 {
                    continue; // branch point: d = 0 selects the bare interface
                }
                assert!(
                    (a - b).abs() <= 1e-6 * (1.0 + b.abs()),
                    "{} d/d{}: {a} vs {b}",
                    m.id(),
                    param.name
                );
            }
        }
    }

    #[test]
    fn prospect_cuticle_equals_lambertian_with_prospect_reflectance() {
        let pp = [1.7, 45.0, 9.0, 1.0, 0.1, 0.012, 0.006];
        let lc = [1.49, -1e-4, 403.0, 1.43];
        let gs = [g(20.0, 35.0, 0.0, 480.0), g(55.0, 10.0, 0.0, 700.0)];
        let mut a = vec![0.0; 2 * PC_OUTPUTS.len()];
        let p: Vec<f64> = pp.iter().chain(&lc).copied().collect();
        ProspectCuticle.eval(&p, &gs, &mut a).unwrap();
        for (k, geo) in gs.iter().enumerate() {
            let b = prospect_d::band(geo.wavelength_nm).unwrap();
            let mut q = pp.to_vec();
            q.push(40.0);
            let c = prospect_d::leaf_rt(&b, &q).0;
            let mut o = vec![0.0; LC_OUTPUTS.len()];
            LambertianCuticle
                .eval(
                    &[c, lc[0], lc[1], lc[2], lc[3]],
                    std::slice::from_ref(geo),
                    &mut o,
                )
                .unwrap();
            assert_eq!(&a[k * PC_OUTPUTS.len()..(k + 1) * PC_OUTPUTS.len()], &o[..]);
        }
        let e = ProspectCuticle
            .check_geometry(&g(10.0, 10.0, 0.0, 300.0))
            .unwrap_err();
        assert!(e.to_string().contains("wavelength_nm"), "{e}");
    }

    #[test]
    fn surface_film_memo_returns_the_computed_pairs_bit_for_bit() {
        // More distinct pairs than the memo holds (evictions), each asked twice.
        let keys: Vec<(f64, f64, f64, f64, f64)> = (0..6000)
            .map(|k| {
                let x = k as f64;
                (
                    1.3 + 1e-4 * x,
                    50.0 + x,
                    1.415,
                    1e-3 * (x % 1500.0),
                    400.0 + x % 400.0,
                )
            })
            .collect();
        for _ in 0..2 {
            for &(nw, d, ns, th, wl) in &keys {
                let m = film_memo(nw, d, ns, th, wl);
                let direct = surface_reflectance_of(nw, d, ns, th, wl);
                assert_eq!(
                    (m.0.to_bits(), m.1.to_bits()),
                    (direct.0.to_bits(), direct.1.to_bits())
                );
            }
        }
        // The public entry point (memo for a film) agrees with a dual pass's values.
        let (rs, rp) = surface_reflectance(1.5, 403.0, 1.415, 0.6, 550.0);
        let d = surface_reflectance(
            crate::scalar::Dual::var(1.5),
            crate::scalar::Dual::cst(403.0),
            crate::scalar::Dual::cst(1.415),
            crate::scalar::Dual::cst(0.6),
            550.0,
        );
        assert!((d.0.re - rs).abs() < 1e-15 && (d.1.re - rp).abs() < 1e-15);
    }

    #[test]
    fn surface_film_in_two_directions_gives_the_four_direction_bits() {
        use crate::dualn::Dual4;
        // Derivatives along zero, one, two (taken narrow) and three (taken wide) directions, in
        // every position; films, the bare interface and a substrate below sin θ.
        let dirs: [&[usize]; 7] = [&[], &[0], &[3], &[1, 2], &[0, 3], &[2, 0], &[0, 1, 2]];
        for (t, used) in dirs.iter().enumerate() {
            for (k, &(d, ns, th)) in [(403.0, 1.415, 0.3), (0.0, 1.415, 1.1), (150.0, 0.9, 1.2)]
                .iter()
                .enumerate()
            {
                let mut e = [[0.0; 4]; 4];
                for (j, &dir) in used.iter().enumerate() {
                    e[j % 4][dir] = 1.0 + j as f64; // input j % 4 varies along `dir`
                }
                e[1][used.first().copied().unwrap_or(0)] *= (k % 2) as f64;
                let nw = Dual4::new(1.5, e[0]);
                let dd = Dual4::new(d, if d > 0.0 { e[1] } else { [0.0; 4] });
                let nsd = Dual4::new(ns, e[2]);
                let thd = Dual4::new(th, e[3]);
                let got = surface_reflectance(nw, dd, nsd, thd, 550.0);
                let want = surface_reflectance_of(nw, dd, nsd, thd, 550.0);
                // Bits, with −0 and +0 one (a constant direction's derivative is ±0).
                let bits = |a: Dual4| (a.re.to_bits(), a.eps.map(|e| (e + 0.0).to_bits()));
                assert_eq!(
                    (bits(got.0), bits(got.1)),
                    (bits(want.0), bits(want.1)),
                    "case {t}/{k}"
                );
            }
        }
        // Two directions take the narrow path (three do not).
        let two = Dual4::new(1.5, [0.0, 1.0, 0.0, 0.0]);
        let d = Dual4::new(400.0, [0.0, 0.0, 0.0, 1.0]);
        assert!(
            surface_reflectance_narrow(two, d, Dual4::cst(1.4), Dual4::cst(0.3), 550.0).is_some()
        );
        let three = Dual4::new(1.5, [1.0, 1.0, 0.0, 0.0]);
        assert!(
            surface_reflectance_narrow(three, d, Dual4::cst(1.4), Dual4::cst(0.3), 550.0).is_none()
        );
    }

    #[test]
    fn surface_film_memo_dual_returns_the_computed_duals_bit_for_bit() {
        use crate::scalar::Dual;
        // Passes for n_w, d and θ (different derivative parts of the same values must not
        // share an entry), more distinct keys than the memo holds, each asked twice.
        let seeds = [
            (1.0, 0.0, 0.0),
            (0.0, 1.0, 0.0),
            (0.0, 0.0, 1.0),
            (2.0, 0.0, 0.0),
        ];
        for _ in 0..2 {
            for k in 0..1500 {
                let x = k as f64;
                let (e_nw, e_d, e_th) = seeds[k % 4];
                let (nw, d, ns, th) = (
                    Dual::new(1.3 + 1e-4 * (x % 300.0), e_nw),
                    Dual::new(50.0 + x % 700.0, e_d),
                    Dual::cst(1.415),
                    Dual::new(1e-3 * (x % 1200.0), e_th),
                );
                let wl = 400.0 + x % 7.0;
                let m = surface_reflectance(nw, d, ns, th, wl);
                let direct = surface_reflectance_of(nw, d, ns, th, wl);
                let bits = |a: Dual| (a.re.to_bits(), a.eps.to_bits());
                assert_eq!(
                    (bits(m.0), bits(m.1)),
                    (bits(direct.0), bits(direct.1)),
                    "key {k}"
                );
            }
        }
    }

    #[test]
    fn surface_film_memo_four_direction_duals_match_direct_and_one_direction_passes() {
        use crate::dualn::Dual4;
        use crate::scalar::Dual;
        // Four-direction passes (n_w, d, θ and a mixed seed), interleaved with one-direction
        // passes of the same values: every memo answer equals the direct computation bit for
        // bit, and each lane equals the one-direction pass to rounding.
        for rep in 0..2 {
            for k in 0..1200 {
                let x = k as f64;
                let (nw, d, th) = (
                    1.3 + 1e-4 * (x % 300.0),
                    50.0 + x % 700.0,
                    1e-3 * (x % 1200.0),
                );
                let wl = 400.0 + x % 7.0;
                let v4 = |v: f64, e: [f64; 4]| Dual4::new(v, e);
                let args = (
                    v4(nw, [1.0, 0.0, 0.0, 0.5]),
                    v4(d, [0.0, 1.0, 0.0, 0.0]),
                    v4(1.415, [0.0; 4]),
                    v4(th, [0.0, 0.0, 1.0, 0.0]),
                );
                let m = surface_reflectance(args.0, args.1, args.2, args.3, wl);
                let direct = surface_reflectance_of(args.0, args.1, args.2, args.3, wl);
                assert_eq!(m, direct, "key {k}, round {rep}");
                for lane in 0..4 {
                    let one = |v: Dual4| Dual::new(v.re, v.eps[lane]);
                    let o =
                        surface_reflectance(one(args.0), one(args.1), one(args.2), one(args.3), wl);
                    for (a, b) in [(o.0, m.0), (o.1, m.1)] {
                        assert!((a.re - b.re).abs() <= 1e-15, "value, lane {lane}");
                        assert!(
                            (a.eps - b.eps[lane]).abs() <= 1e-12 * (1.0 + a.eps.abs()),
                            "lane {lane}: {} vs {}",
                            a.eps,
                            b.eps[lane]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn ghs_pol_and_lambertian_cuticle_band_caches_change_nothing() {
        // Values kept across the bands of one direction (trigonometry; λ-free Fresnel pairs) give
        // bit for bit what a one-geometry evaluation gives, with and without dispersion or film.
        let mut gs = Vec::new();
        for ti in [0.0, 36.0] {
            for phi in [10.0, 180.0] {
                for tr in [12.0, 54.0] {
                    for wl in [460.0, 550.0, 780.0] {
                        gs.push(g(ti, tr, phi, wl));
                    }
                }
            }
        }
        // GhsPol: σ, lc, n_w, slope, d, n_sub.
        for p in [
            [60.0, 1200.0, 1.5, 0.0, 0.0, 1.415],
            [60.0, 1200.0, 1.5, 0.02, 0.0, 1.415],
            [60.0, 1200.0, 1.5, 0.0, 400.0, 1.415],
        ] {
            let n = GP_OUTPUTS.len();
            let mut all = vec![0.0; gs.len() * n];
            GhsPol.eval(&p, &gs, &mut all).unwrap();
            for (k, geo) in gs.iter().enumerate() {
                let mut one = vec![0.0; n];
                GhsPol
                    .eval(&p, std::slice::from_ref(geo), &mut one)
                    .unwrap();
                assert_eq!(&all[k * n..(k + 1) * n], &one[..], "ghs_pol {p:?} at {k}");
            }
        }
        // LambertianCuticle: c, n_w, slope, d, n_sub.
        for p in [
            [0.4, 1.5, 0.0, 0.0, 1.415],
            [0.4, 1.5, 0.02, 0.0, 1.415],
            [0.4, 1.5, 0.0, 400.0, 1.415],
        ] {
            let n = LC_OUTPUTS.len();
            let mut all = vec![0.0; gs.len() * n];
            LambertianCuticle.eval(&p, &gs, &mut all).unwrap();
            for (k, geo) in gs.iter().enumerate() {
                let mut one = vec![0.0; n];
                LambertianCuticle
                    .eval(&p, std::slice::from_ref(geo), &mut one)
                    .unwrap();
                assert_eq!(&all[k * n..(k + 1) * n], &one[..], "cuticle {p:?} at {k}");
            }
        }
        // The dispersion slope's derivative disables the cache even where the slope is 0.
        let p = [60.0, 1200.0, 1.5, 0.0, 0.0, 1.415];
        let rows = gs.len() * GP_OUTPUTS.len();
        let (mut v, mut jac) = (vec![0.0; rows], vec![0.0; rows * p.len()]);
        eval_with_jacobian(&GhsPol, &p, &gs, &mut v, &mut jac).unwrap();
        let fd = finite_difference_jacobian(&GhsPol, &p, &gs, 1e-6).unwrap();
        let col = 3; // n_w_slope
        for r in 0..jac.len() / p.len() {
            let (a, b) = (jac[r * p.len() + col], fd[r * p.len() + col]);
            assert!(
                (a - b).abs() <= 1e-5 * b.abs().max(1e-3),
                "row {r}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn ghs_pol_total_is_pi_f_times_asf_and_principal_plane_has_no_u() {
        let p = [70.0, 1200.0, 1.5, 0.0, 0.0, 1.415];
        let gs = [
            g(40.0, 30.0, 180.0, 550.0),
            g(40.0, 50.0, 180.0, 550.0),
            g(40.0, 30.0, 130.0, 550.0),
        ];
        let mut o = vec![0.0; 3 * GP_OUTPUTS.len()];
        GhsPol.eval(&p, &gs, &mut o).unwrap();
        let f = fresnel::unpolarized_air(1.5, 40f64.to_radians());
        for k in 0..3 {
            let row = &o[k * GP_OUTPUTS.len()..(k + 1) * GP_OUTPUTS.len()];
            assert!((row[2] - PI * f * row[8]).abs() < 1e-14 * row[2].abs().max(1.0));
            if k < 2 {
                assert!(row[6].abs() < 1e-14, "U = 0 in plane");
                assert!(row[0] > row[1], "s dominates specular scatter");
            }
        }
        assert!(o[2 * GP_OUTPUTS.len() + 6].abs() > 0.0, "U ≠ 0 off plane");
    }

    #[test]
    fn leaf_wax_law_out_of_range_is_an_error() {
        let e = LambertianCuticle
            .check_params(&[0.3, 1.1, 1e-3, 0.0, 1.415])
            .unwrap_err();
        assert!(e.to_string().contains("n_w_slope"), "{e}");
    }
}
