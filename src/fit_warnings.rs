//! Warnings with stable codes for a fit that lands where the method is known to fail (the
//! regions mapped by `cuticle study stability`, `validation/stability/README.md`).
//!
//! | code | when | why |
//! |---|---|---|
//! | `lc_unidentifiable` | `lc_nm` free and its relative standard error > 0.5, or it is in a singular direction of the scaled Jacobian | σrel (SPEC §4) depends on lc only through the band limit; for small σs (the coherent fraction A ≈ 1) or lc ≫ λ the data barely see it |
//! | `thickness_multimodal` | `thickness_nm` free and another local optimum of d (found by a χ² scan over d at the fit's other values, refined by LM) fits within Δχ² < [`MULTIMODAL_DCHI2`], or better | the interference order is ambiguous with few bands (SPEC §7) |
//! | `nw_kl_correlated` | `n_w` and a per-band `k_l` both free with \|ρ\| > [`STRONG_RHO`] | near Brewster the specular p channel vanishes and n_w trades off against the diffuse level |
//! | `at_bound` | a parameter ended on a bound | the error bar is one-sided there |
//! | `unidentifiable_direction` | a singular direction of the scaled Jacobian not involving lc | the data cannot tell those parameters apart |
//! | `specular_lost` | `sigma_nm` free in a mirror-geometry model and the coherent fraction A = exp(−(4π cos θi σrel/λ)²) below [`SPECULAR_LOST_A`] at every observation | the specular term is gone: any larger σs fits the same (a plateau), so σs is only bounded below — a fit that started too rough, or data without a specular peak |
//! | `poor_fit` | χ²/dof > 1 + 5·√(2/dof) for the given σ | a local optimum (thick films make n_w and d order-ambiguous, SPEC §7) or a wrong model/noise |
//! | `ct_ghs_equivalent` | a `leaf_brf_ghs` fit (bare wax) or `leaf_brf_ct` fit whose refit with the other lobe model on the same data is less than [`LOBE_DCHI2`] worse (σs ↔ slope by m = 2σs/lc) | the data do not constrain the lobe's shape — measured only where the plan misses the specular lobe (backscatter azimuths, σs ≲ 20 nm); where the lobe is sampled GHS and Cook–Torrance differ at every roughness (`validation/stability/README.md` item 6) |
//!
//! Codes are part of the JSON report (`coded_warnings[].code`) and do not change; the messages
//! may.

use crate::problem::{FitProblem, Observation, Role};
use crate::solve::lm::{self, BoundState, LmReport, LmSettings, MissingStderr};
use rayon::prelude::*;
use serde::Serialize;

/// `lc_nm` is not constrained by the data.
pub const LC_UNIDENTIFIABLE: &str = "lc_unidentifiable";
/// Another wax thickness fits about as well (interference order).
pub const THICKNESS_MULTIMODAL: &str = "thickness_multimodal";
/// n_w and a per-band k_L are strongly correlated.
pub const NW_KL_CORRELATED: &str = "nw_kl_correlated";
/// A parameter ended on a bound.
pub const AT_BOUND: &str = "at_bound";
/// A singular direction of the scaled Jacobian (other than lc's).
pub const UNIDENTIFIABLE: &str = "unidentifiable_direction";

/// χ²/dof far above 1 for the given σ.
pub const POOR_FIT: &str = "poor_fit";
/// The coherent specular term vanished at every observation (σs on its plateau).
pub const SPECULAR_LOST: &str = "specular_lost";
/// Largest coherent fraction A over the observations below which `specular_lost` is raised: the
/// specular part is then below 1e-4 of its smooth-surface value everywhere, under any realistic
/// noise.
pub const SPECULAR_LOST_A: f64 = 1e-4;
/// The other lobe model (GHS ↔ Cook–Torrance) fits the same BRF data as well.
pub const CT_GHS_EQUIVALENT: &str = "ct_ghs_equivalent";

/// Δχ² below which the other lobe model counts as fitting as well. Both BRF composites vary
/// the same number of parameters (σs or the slope, plus the shared ones), so Δχ² = ΔAIC = ΔBIC:
/// below 10 the evidence for either lobe is at most "strong", not "very strong" (Kass &
/// Raftery 1995), the same bar as [`MULTIMODAL_DCHI2`].
pub const LOBE_DCHI2: f64 = 10.0;
/// lc (nm) of the GHS refit of a Cook–Torrance fit: the thesis value (SPEC §11), as the thesis
/// fits hold it.
pub const LOBE_LC_NM: f64 = 1200.0;

/// Δχ² below which another thickness optimum counts as a competing mode (posterior weight
/// ratio e^{−Δχ²/2} ≳ 0.7 %).
pub const MULTIMODAL_DCHI2: f64 = 10.0;
/// |ρ| above which n_w–k_L is flagged.
pub const STRONG_RHO: f64 = 0.95;
/// Relative standard error of lc above which it is flagged.
pub const LC_RELATIVE_STDERR: f64 = 0.5;

/// One coded warning.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct FitWarning {
    /// Stable code (see the module table).
    pub code: &'static str,
    /// In words, with the numbers and the fix.
    pub message: String,
    /// Parameters concerned.
    pub params: Vec<String>,
}

/// The value of scalar model parameter `name` at the report's point: fitted (free) or held
/// (fixed); `None` when the model lacks it or it is per band or tied.
fn scalar_value(prob: &FitProblem, rep: &LmReport, name: &str) -> Option<f64> {
    match prob.roles()[FitProblem::param_index(prob.model().as_ref(), name)?] {
        Role::Fixed(v) => Some(v),
        Role::Free(_) => prob
            .names()
            .iter()
            .position(|m| m == name)
            .map(|i| rep.x[i]),
        _ => None,
    }
}

/// The coded warnings of an LM report `rep` on `prob` (`rep.x` is the point judged).
pub fn diagnose(prob: &FitProblem, rep: &LmReport) -> Vec<FitWarning> {
    let mut out = Vec::new();
    let names = prob.names();
    let idx = |n: &str| names.iter().position(|m| m == n);
    let value = |n: &str| idx(n).map(|i| rep.x[i]);
    // lc.
    if let Some(i) = idx("lc_nm") {
        let p = &rep.params[i];
        let singular = matches!(p.missing, Some(MissingStderr::Singular))
            || rep.unidentifiable.iter().any(|u| {
                u.terms
                    .iter()
                    .any(|t| t.index == i && t.coefficient.abs() >= 0.1)
            });
        let rel = p.stderr.map(|s| s / p.value.abs().max(1e-300));
        if singular || rel.is_some_and(|r| r > LC_RELATIVE_STDERR) {
            let sig = value("sigma_nm")
                .map(|s| format!(" at σs = {s:.3} nm"))
                .unwrap_or_default();
            out.push(FitWarning {
                code: LC_UNIDENTIFIABLE,
                message: format!(
                    "lc_nm = {:.1} nm is not constrained by the data{sig} ({}): the band-limited \
                     roughness σrel barely depends on lc when σs is small or lc ≫ λ (SPEC §4); \
                     fix it (--fix lc_nm=1200, the thesis value) or add data at large angles",
                    p.value,
                    match rel {
                        Some(r) if !singular => format!("relative stderr {r:.2}"),
                        _ => "singular Jacobian direction".into(),
                    }
                ),
                params: vec!["lc_nm".into()],
            });
        }
    }
    // Other singular directions.
    for u in &rep.unidentifiable {
        if idx("lc_nm").is_some_and(|i| u.terms.iter().any(|t| t.index == i)) {
            continue;
        }
        out.push(FitWarning {
            code: UNIDENTIFIABLE,
            message: format!(
                "the data do not constrain the combination {} (relative singular value {:.1e}); \
                 fix one of its parameters",
                u.description, u.relative_singular_value
            ),
            params: u.terms.iter().map(|t| t.name.clone()).collect(),
        });
    }
    // n_w – k_L.
    if let Some(i) = idx("n_w") {
        let mut worst: Option<(String, f64)> = None;
        for (j, n) in names.iter().enumerate() {
            if !n.starts_with("k_l[") {
                continue;
            }
            if let Some(Some(r)) = rep.correlation.get(i).and_then(|row| row.get(j)) {
                if r.abs() > STRONG_RHO && worst.as_ref().is_none_or(|w| r.abs() > w.1.abs()) {
                    worst = Some((n.clone(), *r));
                }
            }
        }
        if let Some((n, r)) = worst {
            out.push(FitWarning {
                code: NW_KL_CORRELATED,
                message: format!(
                    "n_w and {n} are correlated (ρ = {r:+.3}): near Brewster's angle the specular \
                     p channel vanishes and the wax index trades off against the diffuse level; \
                     fix n_w (SPEC §4: 1.52 → 1.48), or use angles away from Brewster and the s channel"
                ),
                params: vec!["n_w".into(), n],
            });
        }
    }
    // Bounds.
    for p in &rep.params {
        if matches!(p.bound, BoundState::AtLower | BoundState::AtUpper) {
            out.push(FitWarning {
                code: AT_BOUND,
                message: format!(
                    "`{}` = {} ended at its {} bound: the error bar is one-sided; widen the \
                     bound or fix the parameter",
                    p.name,
                    p.value,
                    if p.bound == BoundState::AtLower {
                        "lower"
                    } else {
                        "upper"
                    }
                ),
                params: vec![p.name.clone()],
            });
        }
    }
    if let Some(w) = thickness_check(prob, rep) {
        out.push(w);
    }
    if let Some(w) = specular_lost(prob, rep) {
        out.push(w);
    }
    if let Some(w) = poor_fit(prob, rep) {
        out.push(w);
    }
    if let Some(w) = lobe_check(prob, rep) {
        out.push(w);
    }
    out
}

/// `ct_ghs_equivalent`: a `leaf_brf_ghs` fit (bare wax, d held at 0) or a `leaf_brf_ct` fit is
/// refitted with the other lobe on the same observations — the shared parameters (n_w,
/// n_w_slope, c(λ)) in the same roles, bounds and starting at the fit's values; σs ↔ slope by
/// the rms slope of the Gaussian surface m = 2σs/lc (lc from the GHS fit, or [`LOBE_LC_NM`]),
/// from m (then m/2 and 2m, or the σs equivalents, unless that refit is conclusive) — and raised when its best χ² is less than
/// [`LOBE_DCHI2`] above the fit's. Fits with a wax film (CT has none) and ties are skipped.
fn lobe_check(prob: &FitProblem, rep: &LmReport) -> Option<FitWarning> {
    let model = prob.model();
    let (other_id, ghs_fit) = match model.id() {
        "leaf_brf_ghs" => ("leaf_brf_ct", true),
        "leaf_brf_ct" => ("leaf_brf_ghs", false),
        _ => return None,
    };
    if !rep.chi2.is_finite() {
        return None;
    }
    let names = prob.names();
    let specs = model.params();
    let role_of = |n: &str| {
        specs
            .iter()
            .position(|s| s.name == n)
            .map(|k| prob.roles()[k])
    };
    let scalar = |n: &str| scalar_value(prob, rep, n);
    if ghs_fit && scalar("thickness_nm") != Some(0.0) {
        return None;
    }
    let lc = if ghs_fit {
        scalar("lc_nm")?
    } else {
        LOBE_LC_NM
    };
    let (sigma, m) = if ghs_fit {
        let s = scalar("sigma_nm")?;
        (s, 2.0 * s / lc)
    } else {
        let m = scalar("slope")?;
        (m * lc / 2.0, m)
    };
    let reg = crate::registry::Registry::builtin().ok()?;
    let other = reg.get(other_id).ok()?;
    let (lobe, lo, hi, x_lobe) = if ghs_fit {
        ("slope", 0.01, 2.0, m)
    } else {
        ("sigma_nm", 1.0, 2000.0, sigma)
    };
    let mut roles = Vec::with_capacity(other.params().len());
    for s in other.params() {
        roles.push(match s.name {
            "n_w" | "n_w_slope" | "k_l" => match role_of(s.name)? {
                Role::Tied(_) => return None,
                r => r,
            },
            "slope" | "sigma_nm" => Role::Free(x_lobe.clamp(lo, hi)),
            "lc_nm" => Role::Fixed(lc),
            "thickness_nm" => Role::Fixed(0.0),
            "n_sub" => Role::Fixed(1.415),
            _ => return None,
        });
    }
    let mut op = FitProblem::new(other.clone(), prob.observations().to_vec(), roles).ok()?;
    op.set_bounds(lobe, lo, hi).ok()?;
    let onames = op.names().to_vec();
    let mut x0 = op.start().to_vec();
    for (j, n) in onames.iter().enumerate() {
        if let Some(i) = names.iter().position(|m| m == n) {
            op.set_bounds(n, prob.lower()[i], prob.upper()[i]).ok()?;
            x0[j] = rep.x[i];
        }
    }
    let k = onames.iter().position(|n| n == lobe)?;
    let bounds = lm::Bounds::new(op.lower().to_vec(), op.upper().to_vec());
    let mut best: Option<(f64, f64)> = None;
    for f in [1.0, 0.5, 2.0] {
        // Retry from m/2 and 2m only when the refit from m is not already conclusive: within
        // the threshold (warn) or more than 100× it worse. On the lobe map this agrees with the
        // 4-start comparison on every leaf (`validation/stability/stability_lobe.csv`).
        if best.is_some_and(|b| b.0 - rep.chi2 < LOBE_DCHI2 || b.0 - rep.chi2 > 100.0 * LOBE_DCHI2)
        {
            break;
        }
        let mut x = x0.clone();
        x[k] = (x_lobe * f).clamp(lo, hi);
        let Ok(r) = lm::solve(&op, &x, &bounds, &LmSettings::default()) else {
            continue;
        };
        if r.chi2.is_finite() && best.is_none_or(|b| r.chi2 < b.0) {
            best = Some((r.chi2, r.x[k]));
        }
    }
    let (chi_other, lobe_fit) = best?;
    let dchi = chi_other - rep.chi2;
    if dchi >= LOBE_DCHI2 {
        return None;
    }
    let (this, that) = if ghs_fit {
        ("GHS", "Cook–Torrance")
    } else {
        ("Cook–Torrance", "GHS")
    };
    let equiv = if ghs_fit {
        format!("slope = {lobe_fit:.4} (2σs/lc = {m:.4}, the rms slope of this Gaussian surface)")
    } else {
        format!(
            "σs = {lobe_fit:.2} nm at lc = {lc} nm (2σs/lc = {:.4})",
            2.0 * lobe_fit / lc
        )
    };
    Some(FitWarning {
        code: CT_GHS_EQUIVALENT,
        message: format!(
            "the {that} lobe fits these data as well as the {this} lobe (Δχ² = {dchi:+.2} < \
             {LOBE_DCHI2}, equal parameter counts; its best {equiv}): the data do not constrain \
             the shape of the specular lobe, so neither the lobe model nor its roughness \
             parameter is supported. On the lobe map this happens only where the plan misses \
             the lobe (backscatter azimuths, smooth surfaces); wherever the forward lobe is \
             sampled the two differ by Δχ² ≥ 8 per value at 2 % noise \
             (`validation/stability/README.md` item 6): add geometries near the specular \
             direction (φ near 180°, θr near θi)"
        ),
        params: vec![if ghs_fit { "sigma_nm" } else { "slope" }.into()],
    })
}

/// `specular_lost`: σs free in a mirror-geometry model (no θr input) with σs and lc, and the
/// coherent fraction A (SPEC §4, T31) below [`SPECULAR_LOST_A`] at every observation.
fn specular_lost(prob: &FitProblem, rep: &LmReport) -> Option<FitWarning> {
    use cuticle_models::model::Input;
    use cuticle_models::roughness;
    if prob.model().inputs().contains(&Input::ThetaR) {
        return None;
    }
    let free = |n: &str| prob.names().iter().any(|m| m == n);
    if !free("sigma_nm") {
        return None;
    }
    let sigma = scalar_value(prob, rep, "sigma_nm")?;
    let lc = scalar_value(prob, rep, "lc_nm")?;
    if !(sigma.is_finite() && lc.is_finite()) || prob.observations().is_empty() {
        return None;
    }
    // f64::max skips NaN (a geometry the formula cannot take): A is judged where it is defined.
    let a_max = prob
        .observations()
        .iter()
        .map(|o| {
            let (th, lam) = (o.geom.theta_i, o.geom.wavelength_nm);
            let srel = roughness::sigma_rel(sigma, lc, th, lam);
            roughness::specular_fraction(srel, th, lam)
        })
        .fold(0.0f64, f64::max);
    if a_max >= SPECULAR_LOST_A {
        return None;
    }
    Some(FitWarning {
        code: SPECULAR_LOST,
        message: format!(
            "σs = {sigma:.1} nm leaves no coherent specular reflection at any measured \
             geometry (largest coherent fraction A = {a_max:.1e}): every larger σs fits the \
             same, so σs is only bounded below here; if the data show a specular peak the fit \
             started too rough — refit with a smaller start (e.g. --start sigma_nm=50)"
        ),
        params: vec!["sigma_nm".into()],
    })
}

/// χ²/dof more than 5 standard deviations of the χ² distribution above 1.
fn poor_fit(prob: &FitProblem, rep: &LmReport) -> Option<FitWarning> {
    let r = rep.sigma2?;
    let dof = rep.dof as f64;
    let limit = 1.0 + 5.0 * (2.0 / dof).sqrt();
    if r.is_nan() || r <= limit {
        return None;
    }
    let names = prob.names();
    // The film thickness, fitted or held.
    let d = scalar_value(prob, rep, "thickness_nm");
    let lam = prob.bands().iter().copied().fold(f64::INFINITY, f64::min);
    let hint = match d {
        Some(d) if d > 0.0 && names.iter().any(|n| n == "n_w") => format!(
            "; with a {d:.0} nm film n_w has interference orders too, ≈ λ/(2d) = {:.3} apart at              {lam} nm: start n_w within half of that of the truth, or fix it",
            lam / (2.0 * d)
        ),
        _ => String::new(),
    };
    Some(FitWarning {
        code: POOR_FIT,
        message: format!(
            "χ²/dof = {r:.3} for the given σ (expected ≤ {limit:.3} at 5σ): the fit is in a              local optimum (try other --start values) or the model or the noise is wrong{hint}"
        ),
        params: Vec::new(),
    })
}

/// χ² at `x` (NaN where the model refuses).
fn chi2(prob: &FitProblem, x: &[f64], r: &mut [f64]) -> f64 {
    match prob.residuals(x, r) {
        Ok(()) => r.iter().map(|v| v * v).sum(),
        Err(_) => f64::NAN,
    }
}

/// The χ² of `prob` at `x` split by band with only the thickness moving: one problem per band
/// of [`FitProblem::bands`], its observations, `thickness_nm` free (x = [d]) and every other
/// parameter fixed at its value in that band. `None` when a parameter is tied or a name is not
/// found (the caller then evaluates the whole problem).
fn band_problems(prob: &FitProblem, x: &[f64]) -> Option<Vec<FitProblem>> {
    let model = prob.model();
    let names = prob.names();
    let col = |n: &str| names.iter().position(|m| m == n);
    prob.bands()
        .iter()
        .map(|&w| {
            let mut roles = Vec::with_capacity(model.params().len());
            for (s, r) in model.params().iter().zip(prob.roles()) {
                let v = match *r {
                    Role::Fixed(v) => v,
                    Role::Free(_) => x[col(s.name)?],
                    Role::PerBand(_) => x[col(&format!("{}[{w}]", s.name))?],
                    Role::Tied(_) => return None,
                };
                roles.push(if s.name == "thickness_nm" {
                    Role::Free(v)
                } else {
                    Role::Fixed(v)
                });
            }
            let obs: Vec<Observation> = prob
                .observations()
                .iter()
                .filter(|o| o.geom.wavelength_nm == w)
                .copied()
                .collect();
            FitProblem::new(model.clone(), obs, roles).ok()
        })
        .collect()
}

/// Competing thickness optima: a χ² scan over d (others at the fit), its local minima
/// refined by LM.
fn thickness_check(prob: &FitProblem, rep: &LmReport) -> Option<FitWarning> {
    let k = prob.names().iter().position(|n| n == "thickness_nm")?;
    let (lo, hi) = (prob.lower()[k], prob.upper()[k]);
    let usable = lo.is_finite() && hi.is_finite() && hi > lo && rep.chi2.is_finite();
    if !usable {
        return None;
    }
    let bands = prob.bands();
    let lam = bands.iter().copied().fold(f64::INFINITY, f64::min);
    let nw = prob
        .names()
        .iter()
        .position(|n| n == "n_w")
        .map_or(1.5, |i| rep.x[i]);
    // A fringe in d is λ/(2 n_w cos θ_w) ≥ λ/(2 n_w): eight points per fringe, at most 500
    // (coarser over very wide boxes; LM refines every candidate).
    let step = (lam / (16.0 * nw)).max((hi - lo) / 500.0);
    let n = ((hi - lo) / step).ceil() as usize + 1;
    // Only minima with χ² − χ²_fit < max(χ²_fit, 200) are kept below, so a point's χ² need not
    // be summed past that: its partial sum is then already too high to be kept, and higher than
    // any kept neighbour (the test below sees the same order), so the candidates are those of
    // the full sums. Band by band (one single-parameter problem per band, d moving) the scan
    // stops early far from the fit — on a 36-band BRF cube most of the 100+ points stop after
    // a few bands. Points run in parallel (rayon); each is independent.
    let margin = rep.chi2.max(200.0);
    let parts = band_problems(prob, &rep.x);
    let chi2_at = |d: f64| -> f64 {
        match &parts {
            Some(ps) => {
                let mut total = 0.0;
                for p in ps {
                    let mut r = vec![0.0; p.n_residuals()];
                    if p.residuals(&[d], &mut r).is_err() {
                        return f64::NAN;
                    }
                    total += r.iter().map(|v| v * v).sum::<f64>();
                    if total - rep.chi2 >= margin {
                        break;
                    }
                }
                total
            }
            None => {
                let mut x = rep.x.clone();
                x[k] = d;
                chi2(prob, &x, &mut vec![0.0; prob.n_residuals()])
            }
        }
    };
    let scan: Vec<(f64, f64)> = (0..n)
        .into_par_iter()
        .map(|i| {
            let d = (lo + step * i as f64).min(hi);
            (d, chi2_at(d))
        })
        .collect();
    let d_fit = rep.x[k];
    let mut cands: Vec<(f64, f64)> = (0..n)
        .filter(|&i| {
            let c = scan[i].1;
            c.is_finite()
                && (i == 0 || scan[i - 1].1 >= c || scan[i - 1].1.is_nan())
                && (i + 1 == n || scan[i + 1].1 >= c || scan[i + 1].1.is_nan())
                && (scan[i].0 - d_fit).abs() > 2.0 * step
        })
        .map(|i| scan[i])
        .collect();
    // The scan holds the other parameters, so its χ² bounds the refit's from above: keep the
    // two lowest minima, and only those not hopelessly worse than the fit.
    cands.retain(|c| c.1 - rep.chi2 < margin);
    cands.sort_by(|a, b| a.1.total_cmp(&b.1));
    cands.truncate(2);
    let bounds = lm::Bounds::new(prob.lower().to_vec(), prob.upper().to_vec());
    let se = rep.params[k].stderr.unwrap_or(0.0);
    let mut alts: Vec<(f64, f64)> = Vec::new();
    for (d0, _) in cands {
        let mut x0 = rep.x.clone();
        x0[k] = d0;
        let Ok(f) = lm::solve(prob, &x0, &bounds, &LmSettings::default()) else {
            continue;
        };
        let d = f.x[k];
        let dchi = f.chi2 - rep.chi2;
        if (d - d_fit).abs() > (2.0 * step).max(3.0 * se)
            && dchi < MULTIMODAL_DCHI2
            && !alts.iter().any(|a| (a.0 - d).abs() < 2.0 * step)
        {
            alts.push((d, dchi));
        }
    }
    if alts.is_empty() {
        return None;
    }
    alts.sort_by(|a, b| a.1.total_cmp(&b.1));
    let better = alts[0].1 < -1e-6 * rep.chi2.max(1.0);
    let list = alts
        .iter()
        .map(|(d, c)| format!("d = {d:.1} nm (Δχ² = {c:+.2})"))
        .collect::<Vec<_>>()
        .join(", ");
    Some(FitWarning {
        code: THICKNESS_MULTIMODAL,
        message: format!(
            "the wax thickness is ambiguous with {} band(s): besides d = {d_fit:.1} nm, {list} fit{} \
             (interference order, SPEC §7){}; run `cuticle sample --tempering` for every mode's \
             weight, or add bands/angles (it ranks them)",
            bands.len(),
            if alts.len() == 1 { "s" } else { "" },
            if better {
                "; the fit itself is NOT the best optimum"
            } else {
                ""
            }
        ),
        params: vec!["thickness_nm".into()],
    })
}

/// The report lines of `w` (`[code] message`), leaving out `at_bound`, which the fit report
/// already words.
pub fn texts(w: &[FitWarning]) -> Vec<String> {
    w.iter()
        .filter(|w| w.code != AT_BOUND)
        .map(|w| format!("[{}] {}", w.code, w.message))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::demo::mirror_angles_deg;
    use crate::fit::{fit_lm, FitSpec, FitSummary};
    use crate::problem::Observation;
    use crate::recovery::{diffuse_c, BANDS};
    use crate::registry::Registry;
    use cuticle_models::model::Geometry;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// `leaf_mirror` on the thesis mirror plan at `bands` with `truth` over the defaults
    /// (c(λ) from PROSPECT-D), relative noise `noise`; and a spec with `free` (plus c per band)
    /// free and the rest fixed at the truth.
    fn setup(
        truth: &[(&str, f64)],
        bands: &[f64],
        noise: f64,
        free: &[&str],
        bounds: &[(&str, f64, f64)],
    ) -> (Vec<Observation>, FitSpec) {
        setup_at(
            truth,
            bands,
            &mirror_angles_deg(),
            &["brf_s", "brf_p"],
            noise,
            free,
            bounds,
        )
    }

    fn setup_at(
        truth: &[(&str, f64)],
        bands: &[f64],
        angles: &[f64],
        chans: &[&str],
        noise: f64,
        free: &[&str],
        bounds: &[(&str, f64, f64)],
    ) -> (Vec<Observation>, FitSpec) {
        let reg = Registry::builtin().unwrap();
        let m = reg.get("leaf_mirror").unwrap();
        let c = diffuse_c(&reg, bands).unwrap();
        let specs = m.params();
        let val = |n: &str| {
            truth.iter().find(|t| t.0 == n).map_or_else(
                || specs.iter().find(|s| s.name == n).unwrap().default,
                |t| t.1,
            )
        };
        let outs: Vec<&str> = m.outputs().iter().map(|o| o.name).collect();
        let ks: Vec<usize> = chans
            .iter()
            .map(|c| outs.iter().position(|o| o == c).unwrap())
            .collect();
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let mut obs = Vec::new();
        for (b, &wl) in bands.iter().enumerate() {
            let p: Vec<f64> = specs
                .iter()
                .map(|s| if s.name == "k_l" { c[b] } else { val(s.name) })
                .collect();
            let g: Vec<Geometry> = angles
                .iter()
                .map(|&t| Geometry::from_deg(t, t, 180.0, wl))
                .collect();
            let mut out = vec![0.0; g.len() * outs.len()];
            m.eval(&p, &g, &mut out).unwrap();
            for (gi, geom) in g.iter().enumerate() {
                for &k in &ks {
                    let y = out[gi * outs.len() + k];
                    let sd = noise * y.abs().max(1e-4);
                    let z: f64 = StandardNormal.sample(&mut rng);
                    obs.push(Observation {
                        geom: *geom,
                        output: k,
                        value: y + sd * z,
                        sigma: sd,
                    });
                }
            }
        }
        let spec = FitSpec {
            free: free.iter().map(|s| s.to_string()).collect(),
            per_band: vec!["k_l".into()],
            fixed: specs
                .iter()
                .filter(|s| s.name != "k_l" && !free.contains(&s.name))
                .map(|s| (s.name.to_string(), val(s.name)))
                .collect(),
            start: vec![("k_l".into(), 0.1)],
            bounds: bounds.iter().map(|b| (b.0.to_string(), b.1, b.2)).collect(),
        };
        (obs, spec)
    }

    fn fit(obs: Vec<Observation>, spec: &FitSpec) -> FitSummary {
        let m = Registry::builtin().unwrap().get("leaf_mirror").unwrap();
        fit_lm(m, obs, spec).unwrap()
    }

    fn has(f: &FitSummary, code: &str) -> bool {
        f.coded_warnings.iter().any(|w| w.code == code)
    }

    fn show(f: &FitSummary) -> String {
        format!("{}\n{:?}", f.full(), f.coded_warnings)
    }

    #[test]
    fn warning_lc_unidentifiable_at_small_sigma_and_not_where_lc_shapes_the_curve() {
        let b = [("lc_nm", 100.0, 20000.0), ("sigma_nm", 1.0, 250.0)];
        let (obs, mut spec) = setup(
            &[("sigma_nm", 5.0)],
            &BANDS,
            0.02,
            &["sigma_nm", "lc_nm"],
            &b,
        );
        spec.start.push(("sigma_nm".into(), 10.0));
        let f = fit(obs, &spec);
        assert!(has(&f, LC_UNIDENTIFIABLE), "{}", show(&f));
        // lc ≈ λ/3 and a moderate σs: the band limit of σrel depends on lc (SPEC §4).
        let (obs, mut spec) = setup(
            &[("sigma_nm", 50.0), ("lc_nm", 150.0)],
            &BANDS,
            0.01,
            &["sigma_nm", "lc_nm"],
            &b,
        );
        spec.start
            .extend([("sigma_nm".into(), 45.0), ("lc_nm".into(), 200.0)]);
        let f = fit(obs, &spec);
        assert!(!has(&f, LC_UNIDENTIFIABLE), "{}", show(&f));
    }

    #[test]
    fn warning_thickness_multimodal_with_one_band_and_not_with_four() {
        let b = [("thickness_nm", 0.0, 1000.0), ("sigma_nm", 10.0, 250.0)];
        let truth = [("sigma_nm", 70.0), ("thickness_nm", 403.0)];
        let (obs, mut spec) = setup(&truth, &[550.0], 0.05, &["sigma_nm", "thickness_nm"], &b);
        spec.start
            .extend([("sigma_nm".into(), 30.0), ("thickness_nm".into(), 300.0)]);
        let f = fit(obs, &spec);
        assert!(has(&f, THICKNESS_MULTIMODAL), "{}", show(&f));
        let (obs, mut spec) = setup(&truth, &BANDS, 0.02, &["sigma_nm", "thickness_nm"], &b);
        spec.start
            .extend([("sigma_nm".into(), 60.0), ("thickness_nm".into(), 390.0)]);
        let f = fit(obs, &spec);
        assert!(!has(&f, THICKNESS_MULTIMODAL), "{}", show(&f));
        assert!((f.params[1].value - 403.0).abs() < 10.0, "{}", show(&f));
    }

    #[test]
    fn warning_nw_kl_correlated_without_specular_signal_and_not_with_it() {
        let b = [("n_w", 1.3, 1.8)];
        // σs = 250 nm: A = exp(−(4π cosθ σ/λ)²) ≈ 0, only the diffuse part is left, where n_w
        // enters through (1 − F(θi))·t21(θr) next to c(λ). In the p channel at angles around
        // Brewster's (56°), t21^p ≈ 1 and (1 − F) changes with n_w by an almost constant
        // factor: n_w and c(λ) trade off (ρ depends on the Jacobian only; 0.2 % noise keeps n_w
        // off its bounds). Measured: with s and p at one band on 54–58° the correlation is
        // 0.89; on the whole plan at four bands 0.72.
        let near: Vec<f64> = (0..5).map(|i| 54.0 + 1.0 * i as f64).collect();
        let (obs, mut spec) = setup_at(
            &[("sigma_nm", 250.0)],
            &[550.0],
            &near,
            &["brf_p"],
            0.002,
            &["n_w"],
            &b,
        );
        spec.start.push(("n_w".into(), 1.45));
        let f = fit(obs, &spec);
        println!("p near Brewster, no specular signal:\n{}", show(&f));
        assert!(has(&f, NW_KL_CORRELATED), "{}", show(&f));
        // The whole mirror plan without specular signal: correlated, but below the threshold.
        let (obs, mut spec) = setup(&[("sigma_nm", 250.0)], &BANDS, 0.02, &["n_w"], &b);
        spec.start.push(("n_w".into(), 1.45));
        let f = fit(obs, &spec);
        assert!(!has(&f, NW_KL_CORRELATED), "{}", show(&f));
        let (obs, mut spec) = setup(&[("sigma_nm", 40.0)], &BANDS, 0.02, &["n_w"], &b);
        spec.start.push(("n_w".into(), 1.45));
        let f = fit(obs, &spec);
        assert!(!has(&f, NW_KL_CORRELATED), "{}", show(&f));
    }

    #[test]
    fn warning_specular_lost_on_the_rough_plateau_and_not_near_the_truth() {
        // The live-fit test's small plan: 5 angles × 3 bands, s and p.
        let b = [("sigma_nm", 1.0, 2000.0)];
        let (obs, mut spec) = setup_at(
            &[("sigma_nm", 70.0)],
            &[460.0, 550.0, 660.0],
            &[9.0, 18.0, 27.0, 36.0, 45.0],
            &["brf_s", "brf_p"],
            0.02,
            &["sigma_nm"],
            &b,
        );
        let f = fit(obs.clone(), &spec);
        assert!(!has(&f, SPECULAR_LOST), "{}", show(&f));
        // Started far too rough: LM stays where the specular term is gone.
        spec.start.push(("sigma_nm".into(), 1500.0));
        let f = fit(obs, &spec);
        let w = f
            .coded_warnings
            .iter()
            .find(|w| w.code == SPECULAR_LOST)
            .unwrap_or_else(|| panic!("{}", show(&f)));
        assert!(w.message.contains("--start sigma_nm"), "{}", w.message);
        let sig = f.params.iter().find(|p| p.name == "sigma_nm").unwrap();
        assert!(sig.value > 500.0, "{}", show(&f));
    }

    #[test]
    fn warning_poor_fit_from_a_wrong_interference_order_of_n_w_and_not_from_near_the_truth() {
        // A 5 µm film, d held at the truth: n_w started 0.1 off lands in another order.
        let b = [("n_w", 1.3, 1.8), ("sigma_nm", 1.0, 400.0)];
        let truth = [("sigma_nm", 60.0), ("thickness_nm", 5000.0)];
        let (obs, mut spec) = setup(&truth, &BANDS, 0.02, &["sigma_nm", "n_w"], &b);
        spec.start
            .extend([("sigma_nm".into(), 70.0), ("n_w".into(), 1.6)]);
        let f = fit(obs.clone(), &spec);
        assert!(has(&f, POOR_FIT), "{}", show(&f));
        let w = f
            .coded_warnings
            .iter()
            .find(|w| w.code == POOR_FIT)
            .unwrap();
        assert!(w.message.contains("interference orders"), "{}", w.message);
        spec.start = vec![
            ("k_l".into(), 0.1),
            ("sigma_nm".into(), 70.0),
            ("n_w".into(), 1.5),
        ];
        let f = fit(obs, &spec);
        assert!(!has(&f, POOR_FIT), "{}", show(&f));
    }

    /// A bare-wax `leaf_brf_ghs` leaf (σs 5 nm, lc 1200 nm) on the lobe map's angles at
    /// `BANDS` with 2 % noise, `backscatter` keeping φ ≤ 70° and the total channel only; and the
    /// spec fitting `lobe` (`sigma_nm` or `slope`), n_w and c(λ).
    fn brf_setup(backscatter: bool, lobe: &str) -> (Vec<Observation>, FitSpec) {
        use crate::stability::{lobe_angles_deg, simulate_brf};
        let reg = Registry::builtin().unwrap();
        let m = reg.get("leaf_brf_ghs").unwrap();
        let c = diffuse_c(&reg, &BANDS).unwrap();
        let truth = |n: &str| match n {
            "sigma_nm" => 5.0,
            "lc_nm" => 1200.0,
            "n_w" => 1.5075,
            "n_w_slope" => -1.25e-4,
            "thickness_nm" => 0.0,
            "n_sub" => 1.415,
            _ => f64::NAN,
        };
        let mut angles = lobe_angles_deg();
        if backscatter {
            angles.retain(|a| a.2 <= 70.0);
        }
        let mut obs = simulate_brf(&m, &truth, &c, &angles, &BANDS, 0.02, 11).unwrap();
        if backscatter {
            obs.retain(|o| o.output == 0); // brf
        }
        let mut fixed = vec![("n_w_slope".to_string(), -1.25e-4)];
        let mut bounds = vec![("n_w".to_string(), 1.3, 1.8)];
        if lobe == "sigma_nm" {
            fixed.extend([
                ("lc_nm".into(), 1200.0),
                ("thickness_nm".into(), 0.0),
                ("n_sub".into(), 1.415),
            ]);
            bounds.push(("sigma_nm".into(), 1.0, 2000.0));
        } else {
            bounds.push(("slope".into(), 0.01, 2.0));
        }
        let start = if lobe == "sigma_nm" { 8.0 } else { 0.05 };
        let spec = FitSpec {
            free: vec![lobe.into(), "n_w".into()],
            per_band: vec!["k_l".into()],
            fixed,
            start: vec![
                (lobe.into(), start),
                ("n_w".into(), 1.5),
                ("k_l".into(), 0.1),
            ],
            bounds,
        };
        (obs, spec)
    }

    #[test]
    fn warning_ct_ghs_equivalent_where_the_plan_misses_the_lobe_and_not_where_it_samples_it() {
        let reg = Registry::builtin().unwrap();
        let ghs = reg.get("leaf_brf_ghs").unwrap();
        let ct = reg.get("leaf_brf_ct").unwrap();
        // Backscatter azimuths only, smooth wax: the GHS lobe (width ~ λ/lc around the
        // specular direction) is not seen, and a Cook–Torrance lobe fits as well — from either
        // side (lobe map: Δχ² = 0.2 on 360 values).
        let (obs, spec) = brf_setup(true, "sigma_nm");
        let f = fit_lm(ghs.clone(), obs.clone(), &spec).unwrap();
        assert!(has(&f, CT_GHS_EQUIVALENT), "{}", show(&f));
        let w = f
            .coded_warnings
            .iter()
            .find(|w| w.code == CT_GHS_EQUIVALENT)
            .unwrap();
        assert!(
            w.message.contains("Cook–Torrance lobe fits"),
            "{}",
            w.message
        );
        let (_, ct_spec) = brf_setup(true, "slope");
        let f = fit_lm(ct.clone(), obs, &ct_spec).unwrap();
        assert!(has(&f, CT_GHS_EQUIVALENT), "{}", show(&f));
        // The same leaf on the whole plan (the forward lobe sampled, total + Q + U): the lobes
        // differ by Δχ² ~ 7.7e4; silent for both fits.
        let (obs, spec) = brf_setup(false, "sigma_nm");
        let f = fit_lm(ghs, obs.clone(), &spec).unwrap();
        assert!(!has(&f, CT_GHS_EQUIVALENT), "{}", show(&f));
        let (_, ct_spec) = brf_setup(false, "slope");
        let f = fit_lm(ct, obs, &ct_spec).unwrap();
        assert!(!has(&f, CT_GHS_EQUIVALENT), "{}", show(&f));
    }

    #[test]
    fn warning_at_bound_when_sigma_is_below_its_box_and_not_inside() {
        let b = [("sigma_nm", 10.0, 250.0)];
        let (obs, mut spec) = setup(&[("sigma_nm", 3.0)], &BANDS, 0.02, &["sigma_nm"], &b);
        spec.start.push(("sigma_nm".into(), 30.0));
        let f = fit(obs, &spec);
        assert!(has(&f, AT_BOUND), "{}", show(&f));
        assert!(f.coded_warnings.iter().any(|w| w.params == ["sigma_nm"]));
        let (obs, mut spec) = setup(&[("sigma_nm", 70.0)], &BANDS, 0.02, &["sigma_nm"], &b);
        spec.start.push(("sigma_nm".into(), 30.0));
        let f = fit(obs, &spec);
        assert!(f.coded_warnings.is_empty(), "{}", show(&f));
        // The codes travel in the JSON report.
        let j = serde_json::to_string(&f).unwrap();
        assert!(j.contains("\"coded_warnings\":[]"));
    }
}
