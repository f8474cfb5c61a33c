//! The full-spectrum fast path with first derivatives: leaf `R`, `T` at all 2101 bands and
//! their derivatives along the band's absorption `K` and the pile size `m = N − 1`, in one
//! staged, vectorizable pass (the Jacobian of a PROSPECT-D inversion, SPEC §9).
//!
//! Per band, `R` and `T` depend on the parameters only through `K = Σ C_c k_c/N` and `m`
//! (α fixed), so the derivative along any parameter follows exactly from the two partials:
//! `∂/∂C_c = ∂/∂K · k_c/N`, `∂/∂N = ∂/∂m − ∂/∂K · K/N` ([`SpectrumGrad::d_param`]).
//!
//! The chain, written out (every stage a short loop over a chunk of bands, as in
//! [`super::spectrum`], so the branch-free stages vectorize):
//! - `dτ/dK = −2E₂(K)` (SPEC §9), `E₂` by the same series as `τ = 2E₃(K)` below `K = 1/4`;
//! - the plate (`r21τ = ρ`): `d(τ/(1 − ρ²))/dτ = (1 + ρ²)/(1 − ρ²)²`, so
//!   `dTa/dτ = talf t21 (1 + ρ²)/(1 − ρ²)²`, `dt/dτ = t12 t21 (1 + ρ²)/(1 − ρ²)²`,
//!   `dRa/dτ = r21 Ta + ρ dTa/dτ`, `dr/dτ = r21 t + ρ dt/dτ`, `dε/dτ = −t12 t21/(1 − ρ)²`;
//! - the pile (factored SPEC form of [`super::pile`]): `D² = (1+r+t)(1+r−t)(1−r+t)ε`
//!   differentiated term by term, `dD = d(D²)/(2D)`, then `a − 1`, `b − 1` by the quotient
//!   rule through `w = 1/(4rt)`; `x = b^{−m}` gives `dx/dτ = −m x (db/dτ)/b` and
//!   `∂x/∂m = −x ln b`;
//! - the fraction `nr = a(1−x)(1+x)`, `nt = x(a−1)(a+1)`, `den = (a−x)(a+x)` and the leaf
//!   `R = Ra + Ta t nr/q`, `T = Ta nt/q`, `q = den − r nr`, by the quotient rule.
//!
//! The values are the [`super::spectrum`] ones bit for bit (the same operations in the same
//! order). Where that path takes the general `E_n` for τ (`K = 0`, `K ≥ 1/4`), `dτ/dK` comes
//! from the general `E₂` too. The rare bands where it takes the general pile (`K = 0`, `t = 0`,
//! `ε < 1e−3`, overflow of `b`; here also `D = 0`) get their derivatives from two forward-mode
//! [`Dual`] passes through those functions (one along `K`, one along `m`).

use super::table::{self, Columns};
use super::{
    combine, layer_transmission, pile_fraction, plate, plate_terms, stokes_ab, stokes_fraction,
    tav_sc, ProspectParams, N_BANDS, PILE_SERIES_BELOW,
};
use crate::model::ModelError;
use crate::scalar::{Dual, Real};
use crate::special::expint::{expn_fast, expn_small_with_ln};
use crate::special::fastmath::{exp_fast, exp_in_domain, ln_fast, ln_in_domain};

/// `R`, `T`, `K` and the partial derivatives of `R` and `T` along `K` and `m = N − 1` at every
/// table band (400–2500 nm at 1 nm, [`super::wavelengths`]); all vectors hold
/// [`N_BANDS`] values. Fill with [`spectrum_grad`].
#[derive(Clone, Debug, PartialEq)]
pub struct SpectrumGrad {
    /// `N` of the last fill.
    pub n: f64,
    /// Absorption `K = Σ C_c k_c/N` per band (dimensionless).
    pub k: Vec<f64>,
    /// Reflectance.
    pub r: Vec<f64>,
    /// Transmittance.
    pub t: Vec<f64>,
    /// `∂R/∂K`.
    pub dr_dk: Vec<f64>,
    /// `∂T/∂K`.
    pub dt_dk: Vec<f64>,
    /// `∂R/∂m` (`m = N − 1`, the number of inner plates).
    pub dr_dm: Vec<f64>,
    /// `∂T/∂m`.
    pub dt_dm: Vec<f64>,
}

impl Default for SpectrumGrad {
    fn default() -> Self {
        Self::new()
    }
}

impl SpectrumGrad {
    /// Zeroed buffers of [`N_BANDS`] values.
    pub fn new() -> Self {
        let z = || vec![0.0; N_BANDS];
        SpectrumGrad {
            n: f64::NAN,
            k: z(),
            r: z(),
            t: z(),
            dr_dk: z(),
            dt_dk: z(),
            dr_dm: z(),
            dt_dm: z(),
        }
    }

    /// `(∂R/∂θ, ∂T/∂θ)` at table band `j` for parameter `i` in [`super::PARAMS`] order
    /// (`0 = n`, `1..=6 = cab, car, anth, cbrown, cw, cm`; units: per unit of the parameter,
    /// e.g. per µg cm⁻² for `cab`, per g cm⁻² for `cw`). `None` for `alpha_deg` (held in this
    /// path), an index out of range, or a band out of range.
    pub fn d_param(&self, j: usize, i: usize) -> Option<(f64, f64)> {
        if j >= N_BANDS || i >= 7 {
            return None;
        }
        let inv_n = self.n.recip();
        let (dk, dm) = if i == 0 {
            (-self.k[j] * inv_n, 1.0)
        } else {
            let col = &table::table().ok()?.cols;
            (col.k[i - 1][j] * inv_n, 0.0)
        };
        Some((
            self.dr_dk[j] * dk + self.dr_dm[j] * dm,
            self.dt_dk[j] * dk + self.dt_dm[j] * dm,
        ))
    }
}

/// Fill `g` with `R`, `T`, `K` and `∂R/∂K`, `∂T/∂K`, `∂R/∂m`, `∂T/∂m` at all 2101 bands for
/// `p` (module doc). No allocation; AVX2 where the CPU has it.
///
/// # Errors
/// [`ModelError::Shape`] unless every buffer of `g` holds [`N_BANDS`] values;
/// [`ModelError::Parameter`] for a parameter outside its range.
///
/// ```
/// use cuticle_models::prospect_d::{spectrum, spectrum_grad, ProspectParams, SpectrumGrad, N_BANDS};
/// let p = ProspectParams::default();
/// let mut g = SpectrumGrad::new();
/// spectrum_grad(&p, &mut g).unwrap();
/// let (mut r, mut t) = (vec![0.0; N_BANDS], vec![0.0; N_BANDS]);
/// spectrum(&p, &mut r, &mut t).unwrap();
/// assert_eq!(g.r, r);
/// assert!(g.dt_dk.iter().all(|d| *d <= 0.0)); // more absorption, less transmission
/// ```
pub fn spectrum_grad(p: &ProspectParams, g: &mut SpectrumGrad) -> Result<(), ModelError> {
    let lens = [
        g.k.len(),
        g.r.len(),
        g.t.len(),
        g.dr_dk.len(),
        g.dt_dk.len(),
        g.dr_dm.len(),
        g.dt_dm.len(),
    ];
    if lens.iter().any(|&l| l != N_BANDS) {
        return Err(ModelError::Shape(format!(
            "prospect_d::spectrum_grad needs buffers of {N_BANDS} bands, got {lens:?}"
        )));
    }
    p.validate()?;
    let tb = table::table().map_err(ModelError::Shape)?;
    g.n = p.n;
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2 (checked just above).
        unsafe { grad_avx2(p, &tb.cols, &tb.bands, g) };
        return Ok(());
    }
    grad_chunks(p, &tb.cols, &tb.bands, g);
    Ok(())
}

/// [`grad_chunks`] compiled for AVX2 (no FMA contraction, as [`super::spectrum`]).
///
/// # Safety
/// The CPU must support AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn grad_avx2(
    p: &ProspectParams,
    col: &Columns,
    bands: &[super::Band],
    g: &mut SpectrumGrad,
) {
    grad_chunks(p, col, bands, g)
}

/// `[R, T, ∂R/∂K, ∂T/∂K, ∂R/∂m, ∂T/∂m]` in one band by two [`Dual`] passes through the
/// general per-band functions (the rare cases of the module doc; the values are not used).
fn band_dual(b: &super::Band, talf: f64, k: f64, m: f64) -> [f64; 6] {
    let pass = |kd: Dual, md: Dual| {
        let tau = layer_transmission(kd);
        let pl = plate(b, Dual::cst(talf), tau);
        let f = pile_fraction(pl.r, pl.t, pl.eps, md, k == 0.0);
        combine(&pl, &f)
    };
    let (rk, tk) = pass(Dual::var(k), Dual::cst(m));
    let (rm, tm) = pass(Dual::cst(k), Dual::var(m));
    [rk.re, tk.re, rk.eps, tk.eps, rm.eps, tm.eps]
}

/// The staged band loop of [`spectrum_grad`] (validated parameters, full-size buffers).
#[inline(always)]
fn grad_chunks(p: &ProspectParams, col: &Columns, bands: &[super::Band], g: &mut SpectrumGrad) {
    let c = [p.cab, p.car, p.anth, p.cbrown, p.cw, p.cm];
    let inv_n = p.n.recip();
    let m = p.n - 1.0;
    let (s2_alpha, c_alpha) = super::alpha_terms(p.alpha_deg);
    const CHUNK: usize = 64;
    let z = [0.0; CHUNK];
    let (mut tau, mut dtau, mut talf, mut lk) = (z, z, z, z);
    let (mut ra, mut ta, mut r, mut t, mut eps) = (z, z, z, z, z);
    let (mut dra, mut dta, mut dr, mut dt, mut deps) = (z, z, z, z, z);
    let (mut am1, mut bb, mut dam1, mut dbb, mut lb, mut ex) = (z, z, z, z, z, z);
    let mut bad = [false; CHUNK];
    for start in (0..N_BANDS).step_by(CHUNK) {
        let end = (start + CHUNK).min(N_BANDS);
        let len = end - start;
        let kk = &mut g.k[start..end];
        // K.
        for (i, k) in kk.iter_mut().enumerate() {
            let j = start + i;
            let kj = [
                col.k[0][j],
                col.k[1][j],
                col.k[2][j],
                col.k[3][j],
                col.k[4][j],
                col.k[5][j],
            ];
            *k = super::absorption_terms(kj, inv_n, c);
        }
        // τ = 2E₃(K) and dτ/dK = −2E₂(K): the series below K = 1/4, then the other cases.
        for (l, &k) in lk[..len].iter_mut().zip(kk.iter()) {
            *l = ln_fast(k);
        }
        for i in 0..len {
            tau[i] = 2.0 * expn_small_with_ln(3, kk[i], lk[i]);
            dtau[i] = -2.0 * expn_small_with_ln(2, kk[i], lk[i]);
        }
        for i in 0..len {
            let k = kk[i];
            if !(ln_in_domain(k) && k < 0.25) {
                tau[i] = layer_transmission(k);
                dtau[i] = if k == 0.0 {
                    -2.0
                } else {
                    -2.0 * expn_fast(2, k)
                };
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
        // Plate: values as `spectrum`, τ-derivatives.
        for i in 0..len {
            let j = start + i;
            let (t12, t21, r12, r21) = (col.t12[j], col.t21[j], col.r12[j], col.r21[j]);
            let q = plate_terms(t12, t21, r12, r21, talf[i], tau[i]);
            (ra[i], ta[i], r[i], t[i], eps[i]) = (q.ra, q.ta, q.r, q.t, q.eps);
            let rt = tau[i] * r21;
            let om = 1.0 - rt;
            let inv = (om * (rt + 1.0)).recip();
            let dti = (1.0 + rt * rt) * inv * inv;
            dta[i] = talf[i] * t21 * dti;
            dra[i] = r21 * q.ta + rt * dta[i];
            dt[i] = t12 * t21 * dti;
            dr[i] = r21 * q.t + rt * dt[i];
            deps[i] = -t12 * t21 / (om * om);
        }
        // Pile, SPEC form: a − 1, b with τ-derivatives, ln b, x = b^{−m}.
        for i in 0..len {
            let (a1, b1) = stokes_ab(r[i], t[i], eps[i]);
            am1[i] = a1;
            bb[i] = b1 + 1.0;
            let (ri, ti, ei) = (r[i], t[i], eps[i]);
            let (s1, s2, s3) = (ri + ti + 1.0, ri - ti + 1.0, ti - ri + 1.0);
            let (ds1, ds2, ds3) = (dr[i] + dt[i], dr[i] - dt[i], dt[i] - dr[i]);
            let q = s1 * s2 * s3;
            let d2 = q * ei;
            let dd2 = (ds1 * s2 * s3 + s1 * ds2 * s3 + s1 * s2 * ds3) * ei + q * deps[i];
            let d = if d2 > 0.0 { d2.sqrt() } else { 0.0 };
            let dd = 0.5 * dd2 / d;
            let w = (ri * ti * 4.0).recip();
            dam1[i] = (deps[i] * s3 + ei * ds3 + dd - 2.0 * a1 * dr[i]) * (ti * 2.0) * w;
            dbb[i] = (deps[i] * s2 + ei * ds2 + dd - 2.0 * b1 * dt[i]) * (ri * 2.0) * w;
            bad[i] = d2 <= 0.0;
        }
        for (l, &bi) in lb[..len].iter_mut().zip(&bb[..len]) {
            *l = ln_fast(bi);
        }
        for (e, &l) in ex[..len].iter_mut().zip(&lb[..len]) {
            *e = -(m * l);
        }
        for e in ex[..len].iter_mut() {
            *e = exp_fast(*e);
        }
        // Fraction, leaf, derivatives.
        for i in 0..len {
            let j = start + i;
            let x = ex[i];
            let f = stokes_fraction(am1[i], x);
            let pl = super::Plate {
                ra: ra[i],
                ta: ta[i],
                r: r[i],
                t: t[i],
                eps: eps[i],
            };
            let (refl, trans) = combine(&pl, &f);
            g.r[j] = refl;
            g.t[j] = trans;
            let (a1, a) = (am1[i], am1[i] + 1.0);
            let dx = -m * x * dbb[i] / bb[i];
            let xm = -lb[i] * x;
            let omx = 1.0 - x;
            let (nr, nt, den) = (f.nr, f.nt, f.den);
            let dnr = dam1[i] * omx * (x + 1.0) - 2.0 * a * x * dx;
            let dnt = dx * a1 * (a + 1.0) + x * dam1[i] * (a + 1.0) + x * a1 * dam1[i];
            let dden = (dam1[i] - dx) * (a + x) + (a1 + omx) * (dam1[i] + dx);
            let nr_m = -2.0 * a * x * xm;
            let nt_m = xm * a1 * (a + 1.0);
            let den_m = -2.0 * x * xm;
            let q = den - r[i] * nr;
            let inv = q.recip();
            let tnr = ta[i] * t[i] * nr;
            let tnt = ta[i] * nt;
            let dq = dden - dr[i] * nr - r[i] * dnr;
            let d_refl = dra[i]
                + inv
                    * ((dta[i] * t[i] * nr + ta[i] * dt[i] * nr + ta[i] * t[i] * dnr)
                        - tnr * inv * dq);
            let d_trans = inv * ((dta[i] * nt + ta[i] * dnt) - tnt * inv * dq);
            let q_m = den_m - r[i] * nr_m;
            g.dr_dk[j] = d_refl * dtau[i];
            g.dt_dk[j] = d_trans * dtau[i];
            g.dr_dm[j] = inv * (ta[i] * t[i] * nr_m - tnr * inv * q_m);
            g.dt_dm[j] = inv * (ta[i] * nt_m - tnt * inv * q_m);
        }
        // The other cases of the pile, per band: values where `spectrum` takes the general
        // functions, derivatives also where D = 0 (K ≥ 1/4 needs nothing more: τ and dτ/dK
        // came from the general E_n above and the staged chain holds).
        for i in 0..len {
            let j = start + i;
            let k = g.k[j];
            let fast_ok = ln_in_domain(bb[i]) && exp_in_domain(-(m * lb[i]));
            let pile_general = k == 0.0 || t[i] == 0.0 || eps[i] < PILE_SERIES_BELOW || !fast_ok;
            if pile_general || bad[i] {
                let v = band_dual(&bands[j], talf[i], k, m);
                if pile_general {
                    // Values by the f64 functions `spectrum` takes (Dual division rounds
                    // differently in the last bit).
                    let f = pile_fraction(r[i], t[i], eps[i], m, k == 0.0);
                    let pl = super::Plate {
                        ra: ra[i],
                        ta: ta[i],
                        r: r[i],
                        t: t[i],
                        eps: eps[i],
                    };
                    (g.r[j], g.t[j]) = combine(&pl, &f);
                }
                g.dr_dk[j] = v[2];
                g.dt_dk[j] = v[3];
                g.dr_dm[j] = v[4];
                g.dt_dm[j] = v[5];
            }
        }
    }
}
