//! The exact Gaussian-ACV series for the GHS scatter function (SPEC §5).
//!
//! For ACV(r) = σs² exp(−r²/lc²), the surface transfer function
//! G(r̂) = [exp(a² e^{−r̂²/l̂c²}) − 1]/[e^{a²} − 1] expands as a sum of Gaussians, and so does its
//! Fourier transform (hats: lengths in units of λ):
//!
//! F{G}(ρ) = Σ_{m≥1} [a^{2m} / (m! (e^{a²} − 1))] · (π l̂c²/m) · exp(−π² l̂c² ρ²/m).
//!
//! Multiplying by B = 1 − e^{−a²} turns the weights into Poisson probabilities
//! e^{−a²} a^{2m}/m!, so the scatter function is a Poisson mixture of normalized 2-D Gaussians:
//!
//! S = B·F{G} = Σ_{m≥1} e^{−a²} (a^{2m}/m!) g_m(ρ),  g_m(ρ) = (π l̂c²/m) exp(−π² l̂c² ρ²/m),
//!
//! with ∬ g_m d²ρ = 1. This module evaluates the reduced form Ŝ = S/a² (finite as a → 0, where
//! Ŝ → g₁: the first-order Rayleigh–Rice limit),
//!
//! Ŝ(a², l̂c, ρ) = Σ_{m≥1} t_m,  ln t_m = −a² + (m−1) ln a² − ln m! + ln(π l̂c²/m) − π² l̂c² ρ²/m,
//!
//! in log space, starting at the largest term and summing outward with the ratio
//! t_{m+1}/t_m = (a² m/(m+1)²)·exp(q/(m(m+1))), q = π² l̂c² ρ². The sequence is log-concave
//! (ln t_{m+1} − ln t_m decreases in m), so once the ratio r is below 1 the remaining tail is
//! at most t·r/(1 − r): summation stops when that bound is below `rtol` times the partial sum.
//! This is the "a² + 12a + 40 terms" of SPEC §5 made adaptive: for a² ≈ 1 about 18 terms reach
//! 1e-16; for large a² about 17a terms around m ≈ a².

/// Value of Ŝ and its partial derivatives.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SeriesValue {
    /// Ŝ = S/a² (dimensionless, per unit direction-cosine area).
    pub value: f64,
    /// ∂Ŝ/∂a².
    pub d_a2: f64,
    /// ∂Ŝ/∂l̂c.
    pub d_lc_hat: f64,
    /// Number of terms summed.
    pub terms: usize,
}

/// ln m! for integer m ≥ 0: exact product below 30, Stirling series (error < 1e-17) above.
pub fn ln_factorial(m: usize) -> f64 {
    if m < 30 {
        let mut p = 1.0f64;
        for k in 2..=m {
            p *= k as f64;
        }
        p.ln()
    } else {
        // ln Γ(x) with x = m + 1 ≥ 31.
        let x = m as f64 + 1.0;
        let x2 = x * x;
        (x - 0.5) * x.ln() - x
            + 0.918_938_533_204_672_8 // ½ ln 2π
            + (1.0 / 12.0 - (1.0 / 360.0 - (1.0 / 1260.0 - 1.0 / (1680.0 * x2)) / x2) / x2) / x
    }
}

/// Stirling's error stirlerr(n) = ln n! − (n + ½) ln n + n − ½ ln 2π (Loader 2000), n ≥ 1.
fn stirlerr(n: usize) -> f64 {
    const S0: f64 = 1.0 / 12.0;
    const S1: f64 = 1.0 / 360.0;
    const S2: f64 = 1.0 / 1260.0;
    const S3: f64 = 1.0 / 1680.0;
    const S4: f64 = 1.0 / 1188.0;
    let x = n as f64;
    if n <= 15 {
        // Direct: ln n! ≤ 28, so the absolute error is a few 1e-15.
        ln_factorial(n) - (x + 0.5) * x.ln() + x - 0.918_938_533_204_672_8
    } else {
        let nn = x * x;
        if n > 500 {
            (S0 - S1 / nn) / x
        } else if n > 80 {
            (S0 - (S1 - S2 / nn) / nn) / x
        } else if n > 35 {
            (S0 - (S1 - (S2 - S3 / nn) / nn) / nn) / x
        } else {
            (S0 - (S1 - (S2 - (S3 - S4 / nn) / nn) / nn) / nn) / x
        }
    }
}

/// Loader's deviance bd0(x, μ) = x ln(x/μ) + μ − x ≥ 0, without cancellation for x ≈ μ.
fn bd0(x: f64, mu: f64) -> f64 {
    if (x - mu).abs() < 0.1 * (x + mu) {
        let v = (x - mu) / (x + mu);
        let mut s = (x - mu) * v;
        let mut ej = 2.0 * x * v;
        let v2 = v * v;
        let mut j = 1.0;
        loop {
            ej *= v2;
            let s1 = s + ej / (2.0 * j + 1.0);
            if s1 == s {
                return s1;
            }
            s = s1;
            j += 1.0;
        }
    } else {
        x * (x / mu).ln() + mu - x
    }
}

/// ln of the Poisson probability e^{−μ} μ^m / m!, m ≥ 1, to a few ulps absolute for any size
/// (Loader's saddle-point form −½ ln(2πm) − stirlerr(m) − bd0(m, μ)).
pub fn ln_poisson(m: usize, mu: f64) -> f64 {
    let x = m as f64;
    -0.5 * (2.0 * std::f64::consts::PI * x).ln() - stirlerr(m) - bd0(x, mu)
}

/// ln t_{m+1} − ln t_m = ln a² − 2 ln(m+1) + ln m + q/(m(m+1)) at real m (decreasing in m).
#[inline]
fn log_ratio(ln_a2: f64, q: f64, m: f64) -> f64 {
    ln_a2 - 2.0 * (m + 1.0).ln() + m.ln() + q / (m * (m + 1.0))
}

/// Size of the table of ln k and ln k! (k < `LN_TABLE`).
const LN_TABLE: usize = 64;

/// ln k and ln k! for 0 ≤ k < [`LN_TABLE`] (ln 0 stored as −∞, never read), computed once with
/// std's `ln` and [`ln_factorial`], so table and direct values are the same numbers.
struct LnTable {
    ln: [f64; LN_TABLE],
    ln_fact: [f64; LN_TABLE],
}

fn ln_table() -> &'static LnTable {
    static TABLE: std::sync::OnceLock<LnTable> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let mut t = LnTable {
            ln: [f64::NEG_INFINITY; LN_TABLE],
            ln_fact: [0.0; LN_TABLE],
        };
        for k in 1..LN_TABLE {
            t.ln[k] = (k as f64).ln();
            t.ln_fact[k] = ln_factorial(k);
        }
        t
    })
}

/// Index of the largest term t_m (m ≥ 1) of the log-concave sequence.
///
/// Near a² (the peak at q = 0) it walks the integers with ln k from [`ln_table`] — no logarithm
/// per step, where the bisection below takes two per step (it dominated the cost of Ŝ); the
/// bisection remains for peaks beyond the table or far from a².
fn peak_index(a2: f64, ln_a2: f64, q: f64) -> usize {
    let t = ln_table();
    // The same ratio as `log_ratio` at integer m < LN_TABLE − 1 (identical values).
    let lr = |m: usize| ln_a2 - 2.0 * t.ln[m + 1] + t.ln[m] + q / (m as f64 * (m as f64 + 1.0));
    if a2 < (LN_TABLE - 2) as f64 {
        let mut m = (a2 as usize).max(1);
        let mut steps = 0;
        while m > 1 && lr(m - 1) < 0.0 {
            m -= 1;
        }
        while m + 1 < LN_TABLE - 1 && steps < 48 && lr(m) > 0.0 {
            m += 1;
            steps += 1;
        }
        if lr(m) <= 0.0 {
            return m;
        }
    }
    peak_index_bisect(ln_a2, q)
}

/// [`peak_index`] by bracketing and bisection of the continuous log ratio (any size).
fn peak_index_bisect(ln_a2: f64, q: f64) -> usize {
    if log_ratio(ln_a2, q, 1.0) <= 0.0 {
        return 1;
    }
    // Bracket the root of the (continuous, decreasing) log ratio, then bisect.
    let mut lo = 1.0f64;
    let mut hi = 2.0f64;
    while log_ratio(ln_a2, q, hi) > 0.0 {
        lo = hi;
        hi *= 2.0;
        if hi > 1e15 {
            break;
        }
    }
    for _ in 0..60 {
        if hi - lo <= 0.5 {
            break;
        }
        let mid = 0.5 * (lo + hi);
        if log_ratio(ln_a2, q, mid) > 0.0 {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    // The ratio t_{m+1}/t_m crosses 1 between lo and hi: the peak is at ceil(lo) or nearby.
    let mut m = lo.ceil().max(1.0) as usize;
    while m > 1 && log_ratio(ln_a2, q, (m - 1) as f64) < 0.0 {
        m -= 1;
    }
    while log_ratio(ln_a2, q, m as f64) > 0.0 {
        m += 1;
    }
    m
}

/// Ŝ(a², l̂c, ρ) = S/a² for the Gaussian ACV, to relative accuracy ~`rtol` (≥ 1e-16 meaningful),
/// with ∂/∂a² and ∂/∂l̂c when `derivs` is set (otherwise those fields are 0).
///
/// `a2` = a²(γs) ≥ 0, `lc_hat` = lc/λ > 0, `rho` = direction-cosine distance from the specular
/// point. Never panics; returns 0 when every term underflows.
pub fn s_hat(a2: f64, lc_hat: f64, rho: f64, rtol: f64, derivs: bool) -> SeriesValue {
    let pl2 = std::f64::consts::PI * lc_hat * lc_hat; // π l̂c²
    let q = pl2 * std::f64::consts::PI * rho * rho; // π² l̂c² ρ²
    if a2 <= 0.0 {
        // Ŝ(0) = g₁; ∂Ŝ/∂a² at 0 = −t₁ + (π l̂c²/2)e^{−q/2}/2 (from m = 1 and m = 2).
        let g1 = pl2 * (-q).exp();
        let (da, dl) = if derivs {
            (
                -g1 + 0.25 * pl2 * (-0.5 * q).exp(),
                g1 * (2.0 / lc_hat) * (1.0 - q),
            )
        } else {
            (0.0, 0.0)
        };
        return SeriesValue {
            value: g1,
            d_a2: da,
            d_lc_hat: dl,
            terms: 1,
        };
    }
    let ln_a2 = a2.ln();
    let m0 = peak_index(a2, ln_a2, q);
    let mf = m0 as f64;
    // ln t_m = ln Poisson(m; a²) − ln a² + ln(π l̂c²/m) − q/m, each part of moderate size. For
    // m ≤ 15 ln Poisson = −a² + m ln a² − ln m! directly (no more cancellation than Loader's
    // form has there, and no logarithm beyond ln a²).
    let ln_t0 = if m0 <= 15 {
        let t = ln_table();
        -a2 + (mf - 1.0) * ln_a2 - t.ln_fact[m0] + pl2.ln() - t.ln[m0] - q / mf
    } else {
        ln_poisson(m0, a2) - ln_a2 + (pl2 / mf).ln() - q / mf
    };
    if ln_t0 < -745.0 - (m0 as f64 + 40.0).ln() {
        return SeriesValue {
            value: 0.0,
            d_a2: 0.0,
            d_lc_hat: 0.0,
            terms: 0,
        };
    }
    let t0 = ln_t0.exp();
    // Accumulators: Σ t, Σ t·(m−1), Σ t·(1 − q/m).
    let mut sum = t0;
    let mut sum_m = t0 * (mf - 1.0);
    let mut sum_q = t0 * (1.0 - q / mf);
    let mut terms = 1;
    // Upward.
    let mut t = t0;
    let mut m = m0;
    loop {
        let mm = m as f64;
        let r = a2 * mm / ((mm + 1.0) * (mm + 1.0)) * (q / (mm * (mm + 1.0))).exp();
        t *= r;
        m += 1;
        let mf = m as f64;
        sum += t;
        if derivs {
            sum_m += t * (mf - 1.0);
            sum_q += t * (1.0 - q / mf);
        }
        terms += 1;
        // r of the next step is smaller (log-concave): tail ≤ t·r/(1 − r).
        if r < 1.0 && t * r / (1.0 - r) <= rtol * sum {
            break;
        }
        if t == 0.0 || terms > 1_000_000 {
            break;
        }
    }
    // Downward.
    let mut t = t0;
    let mut m = m0;
    while m > 1 {
        let mm = m as f64;
        // t_{m−1}/t_m = 1/ratio(m−1).
        let r = mm * mm / ((mm - 1.0) * a2) * (-q / (mm * (mm - 1.0))).exp();
        t *= r;
        m -= 1;
        let mf = m as f64;
        sum += t;
        if derivs {
            sum_m += t * (mf - 1.0);
            sum_q += t * (1.0 - q / mf);
        }
        terms += 1;
        let rest = (m - 1) as f64;
        let bound = if r < 1.0 {
            (r / (1.0 - r)).min(rest)
        } else {
            rest
        };
        if t * bound <= rtol * sum || t == 0.0 {
            break;
        }
    }
    let (d_a2, d_lc_hat) = if derivs {
        // ∂ln t_m/∂a² = −1 + (m−1)/a²; ∂ln t_m/∂l̂c = (2/l̂c)(1 − q/m).
        (-sum + sum_m / a2, (2.0 / lc_hat) * sum_q)
    } else {
        (0.0, 0.0)
    };
    SeriesValue {
        value: sum,
        d_a2,
        d_lc_hat,
        terms,
    }
}

/// F{G}(ρ) itself (SPEC §5) = Ŝ·a²/B, B = 1 − e^{−a²}: the normalized (∬ = 1) Fourier transform
/// of the surface transfer function. For a² = 0 it is g₁ (its limit).
pub fn fg_gaussian(a2: f64, lc_hat: f64, rho: f64, rtol: f64) -> f64 {
    let v = s_hat(a2, lc_hat, rho, rtol, false).value;
    if a2 <= 0.0 {
        v
    } else {
        v * a2 / -(-a2).exp_m1()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    fn rel(x: f64, y: f64) -> f64 {
        if x == y {
            0.0
        } else {
            (x - y).abs() / y.abs().max(1e-300)
        }
    }

    /// Direct sum of the SPEC series (no log space), valid for moderate a².
    fn direct(a2: f64, lc: f64, rho: f64) -> f64 {
        let mut s = 0.0;
        let mut w = (-a2).exp(); // e^{−a²} a^{2(m−1)}/m! at m = 1 … times a² per step / (m+1)
        for m in 1..3000 {
            let mf = m as f64;
            if m > 1 {
                w *= a2 / mf;
            }
            s += w * (PI * lc * lc / mf) * (-(PI * lc * rho).powi(2) / mf).exp();
        }
        s
    }

    #[test]
    fn ghs_series_matches_direct_sum() {
        for &a2 in &[1e-6, 0.01, 0.5, 1.3, 4.0, 20.0, 60.0] {
            for &lc in &[0.02, 0.5, 2.4, 30.0] {
                for &rho in &[0.0, 0.01, 0.1, 0.5, 1.5] {
                    let d = direct(a2, lc, rho);
                    if d < 1e-280 {
                        continue;
                    }
                    let v = s_hat(a2, lc, rho, 1e-17, false).value;
                    // Both evaluate exp(−q/m), q = π²l̂c²ρ² up to 2e4, near the peak m ~ √q:
                    // ~√q·ε of conditioning each.
                    let q = (PI * lc * rho).powi(2);
                    assert!(
                        rel(v, d) < 1e-15 * (20.0 + 2.0 * q.sqrt()),
                        "a2 {a2} lc {lc} rho {rho}: {v:e} vs {d:e}"
                    );
                }
            }
        }
    }

    /// ∬ f(|ρ|) d²ρ by the 2-D trapezoid rule on a Cartesian grid of step h over ±n·h
    /// (spectrally accurate for smooth, rapidly decaying f; a 1-D radial trapezoid would not be).
    fn plane_integral(f: impl Fn(f64) -> f64, h: f64, n: i64) -> f64 {
        let mut sum = 0.0;
        for i in -n..=n {
            for j in -n..=n {
                let (x, y) = (i as f64 * h, j as f64 * h);
                sum += f((x * x + y * y).sqrt());
            }
        }
        sum * h * h
    }

    #[test]
    fn ghs_series_large_a2_log_space() {
        // a² = 2500: e^{−a²} underflows, the log-space start does not. Check the Poisson
        // normalization ∬ Ŝ d²ρ = Σ e^{−a²} a^{2(m−1)}/m! = (1 − e^{−a²})/a².
        let (a2, lc) = (2500.0, 3.0);
        let width = (a2 / 2.0f64).sqrt() / (PI * lc);
        let integral = plane_integral(|r| s_hat(a2, lc, r, 1e-16, false).value, width / 3.0, 40);
        assert!(
            rel(integral, 1.0 / a2) < 1e-12,
            "{integral} vs {}",
            1.0 / a2
        );
        let v = s_hat(a2, lc, 0.0, 1e-16, false);
        assert!(v.terms < 1200 && v.terms > 100, "terms {}", v.terms);
    }

    #[test]
    fn ghs_series_derivatives_match_finite_differences() {
        for &(a2, lc, rho) in &[
            (0.0f64, 2.0f64, 0.1f64),
            (1e-3, 2.0, 0.2),
            (1.3, 2.4, 0.05),
            (30.0, 0.7, 0.9),
        ] {
            let v = s_hat(a2, lc, rho, 1e-17, true);
            let ha = 1e-6 * a2.max(1e-3);
            let lo = if a2 > ha { a2 - ha } else { a2 };
            let fa = (s_hat(a2 + ha, lc, rho, 1e-17, false).value
                - s_hat(lo, lc, rho, 1e-17, false).value)
                / (a2 + ha - lo);
            let hl = 1e-6 * lc;
            let fl = (s_hat(a2, lc + hl, rho, 1e-17, false).value
                - s_hat(a2, lc - hl, rho, 1e-17, false).value)
                / (2.0 * hl);
            let tol = |x: f64| 1e-5 * x.abs().max(1e-6 * v.value);
            assert!((v.d_a2 - fa).abs() < tol(fa), "d/da2 {} vs {fa}", v.d_a2);
            assert!(
                (v.d_lc_hat - fl).abs() < tol(fl),
                "d/dlc {} vs {fl}",
                v.d_lc_hat
            );
        }
    }

    #[test]
    fn ghs_series_peak_walk_matches_bisection() {
        // The table walk and the bisection find the same peak (ties aside: the ratio is then
        // exactly 1 and both terms are the largest), over a² and q from tiny to beyond the table.
        let mut seed = 0x9e37_79b9_7f4a_7c15u64;
        let mut u = || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 11) as f64 / (1u64 << 53) as f64
        };
        for _ in 0..20_000 {
            let a2 = 10f64.powf(-4.0 + 7.0 * u());
            let q = if u() < 0.2 {
                0.0
            } else {
                10f64.powf(-3.0 + 8.0 * u())
            };
            let ln_a2 = a2.ln();
            let (w, b) = (peak_index(a2, ln_a2, q), peak_index_bisect(ln_a2, q));
            let tie = w.abs_diff(b) == 1 && log_ratio(ln_a2, q, w.min(b) as f64) == 0.0;
            assert!(w == b || tie, "a² = {a2}, q = {q}: walk {w}, bisection {b}");
        }
    }

    #[test]
    fn ghs_series_ln_factorial_exact_and_stirling_agree() {
        let mut acc = 0.0f64;
        for m in 1..200usize {
            acc += (m as f64).ln();
            assert!(
                (ln_factorial(m) - acc).abs() < 2e-14 * acc.max(1.0),
                "m = {m}"
            );
        }
        assert_eq!(ln_factorial(0), 0.0);
    }

    #[test]
    fn ghs_series_ln_poisson_matches_direct() {
        for &mu in &[0.3f64, 1.0, 7.5, 60.0, 2500.0] {
            for m in [1usize, 2, 5, 16, 36, 81, 501, 2400, 2500, 2600] {
                let lf = ln_factorial(m);
                let direct = -mu + m as f64 * mu.ln() - lf;
                let d = (ln_poisson(m, mu) - direct).abs();
                // The direct form is only good to ~ε times its largest part.
                let tol = 6e-16 * (mu + m as f64 * mu.ln().abs() + lf) + 1e-15;
                assert!(d < tol, "m {m} μ {mu}: {d:e}");
            }
        }
        // Near the mode the saddle-point form is accurate to ulps where the direct sum is not:
        // Σ_m Poisson(m; μ) = 1 to 1e-14 at μ = 2500.
        let s: f64 = (1..6000).map(|m| ln_poisson(m, 2500.0).exp()).sum();
        assert!((s - 1.0).abs() < 1e-14, "Σ = {s}");
    }

    #[test]
    fn ghs_fg_is_normalized_and_positive() {
        // ∬ F{G} d²ρ = G(0) = 1 over the plane.
        for &(a2, lc) in &[(0.2f64, 1.0f64), (3.0, 2.0), (40.0, 5.0)] {
            let width = (a2.max(1.0) / 2.0).sqrt() / (PI * lc);
            let f = |r: f64| {
                let v = fg_gaussian(a2, lc, r, 1e-16);
                assert!(v >= 0.0);
                v
            };
            let integral = plane_integral(f, width / 3.0, 45);
            assert!(rel(integral, 1.0) < 1e-12, "a2 {a2}: {integral}");
        }
    }
}
