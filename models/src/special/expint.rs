//! Exponential integrals `E_n(x) = ∫₁^∞ e^{−xt} t^{−n} dt` for real `x ≥ 0` (A&S 5.1.4), with
//! their derivatives `dE_n/dx = −E_{n−1}(x)` (A&S 5.1.26) and `E₀(x) = e^{−x}/x`.
//!
//! PROSPECT-D (SPEC §9) needs the layer transmission `τ(K) = (1 − K)e^{−K} + K²E₁(K) = 2E₃(K)`
//! and its derivative `dτ/dK = −2E₂(K)`.
//!
//! Methods (written from the published series and continued fraction; no third-party code):
//!
//! - `0 < x ≤ 1`: the power series `E₁(x) = −γ − ln x − Σ_{k≥1} (−x)^k / (k·k!)` (A&S 5.1.11),
//!   then the upward recurrence `E_{n+1}(x) = (e^{−x} − x E_n(x))/n` (A&S 5.1.14), which is
//!   stable for `x ≤ 1` (the subtracted term `x E_n` is at most `E_n`).
//! - `x > 1`: the continued fraction `E_n(x) = e^{−x} · 1/(x + n − 1·n/(x + n + 2 − 2(n + 1)/(x + n + 4 − …)))`
//!   (the even part of A&S 5.1.22; Press et al., *Numerical Recipes*, 3rd ed., §6.3), for each
//!   order directly (the upward recurrence would lose about `log₁₀(x/n)` digits at large `x`).
//!   For `n ≤ 20` it is evaluated backward from a fixed depth `⌈8 + 120 x^{−0.8}⌉ + n`
//!   (≈ 130 terms at `x = 1`, ≈ 10 at `x = 700`), which keeps the error near one ulp (the
//!   forward Lentz product accumulates ≈ 5e−15 near `x = 1`); higher orders use the
//!   self-terminating modified Lentz method (Lentz 1976; Thompson & Barnett 1986).
//!
//! Accuracy: against 40-digit `mpmath.expint` the relative error of `E₁, E₂, E₃` is below
//! 1e−15 over `x ∈ [1e−300, 700]` (the tests check 27 points; the worst is ≈ 3e−16).
//!
//! Fast path for per-band loops, [`expn_fast`] (`n = 1, 2, 3`, `f64` only): below `x = 1/4` the
//! exact series `E_n = (−x)^{n−1}/(n−1)!·(ψ(n) − ln x) + Σ p_k x^k` (A&S 5.1.12; 14 terms, one
//! logarithm, no exponential); from 1/4 to 1024, degree-14 Chebyshev interpolants on quarter
//! octaves of `E_n` (below 2) or `e^x E_n` (above), built on first use from the accurate
//! routine; relative error ≤ 2e−15 (tests: dense sweep against [`expn`] and mpmath values).
//!
//! Domain: `E_n(0) = 1/(n − 1)` for `n ≥ 2` and `+∞` for `n ≤ 1`; `E_n(+∞) = 0`; negative or
//! NaN arguments give NaN (these functions never panic).
//!
//! The `_t` variants are generic over [`Real`]: they return the value and carry the derivative
//! `−E_{n−1}(x)` through [`Real::chain`], so dual numbers give exact Jacobians.

use crate::scalar::Real;

/// The Euler–Mascheroni constant γ (nearest `f64`).
pub const EULER_GAMMA: f64 = 0.577_215_664_901_532_9;
/// `γ − EULER_GAMMA` (the rounding error of the `f64` value), so the series near `x = 1`, where
/// `E₁` is a small difference of O(1) terms, keeps its last bits.
const EULER_GAMMA_LO: f64 = -4.942_915_152_430_645e-18;

/// Terms kept in the E₁ power series: at `x = 1` the 20th term is 1/(20·20!) ≈ 2e−20.
const SERIES_TERMS: usize = 20;

/// `1/(k·k!)` for `k = 1..=SERIES_TERMS` (A&S 5.1.11 coefficients), computed at compile time.
const SERIES_COEF: [f64; SERIES_TERMS] = {
    let mut c = [0.0; SERIES_TERMS];
    let mut fact = 1.0;
    let mut k = 1;
    while k <= SERIES_TERMS {
        fact *= k as f64;
        c[k - 1] = 1.0 / (k as f64 * fact);
        k += 1;
    }
    c
};

/// Orders up to this use the backward continued fraction with the verified depth rule.
const MAX_BACKWARD_ORDER: u32 = 20;
/// Iteration cap of the self-terminating (Lentz) continued fraction used for higher orders.
const MAX_CF_TERMS: u32 = 1000;
/// Lentz's guard against a zero denominator.
const TINY: f64 = 1.0e-300;
/// Above this, `E_n(x) < e^{−x}/x` underflows to 0 for every `n ≥ 0`.
const UNDERFLOW_X: f64 = 746.0;

/// `E₁(x)` for `0 < x ≤ 1` by its power series (A&S 5.1.11),
/// `E₁ = −γ − ln x − Σ_{k=1}^{20} (−x)^k/(k·k!)`, the sum by Horner's rule (smallest terms first).
#[inline]
fn e1_series(x: f64) -> f64 {
    let y = -x;
    let mut p = SERIES_COEF[SERIES_TERMS - 1];
    for &c in SERIES_COEF[..SERIES_TERMS - 1].iter().rev() {
        p = p * y + c;
    }
    let sum = p * y;
    (-EULER_GAMMA - x.ln() - sum) - EULER_GAMMA_LO
}

/// Depth of the backward continued fraction for `x ≥ 1`, `n ≤ 20`: `⌈8 + 120 x^{−0.8}⌉ + n`.
///
/// Checked in 40-digit arithmetic (mpmath) on 300 log-spaced points of `x ∈ [1, 745]` for
/// `n ∈ {1, 2, 3, 4, 5, 8, 12, 20}`: the truncation error stays below 7e−19 relative, far under
/// the rounding error (the Lentz iteration would need the same number of terms).
#[inline]
fn cf_depth(n: u32, x: f64) -> u32 {
    (8.0 + 120.0 * x.powf(-0.8)).ceil() as u32 + n
}

/// `E_n(x)` for `x > 1` by the continued fraction evaluated backward from a fixed depth:
/// `f = b_d`, then `f ← b_{k−1} + a_k/f` for `k = d…1`, with `b_k = x + n + 2k` and
/// `a_k = −k(n − 1 + k)`; `E_n = e^{−x}/f`. Backward evaluation keeps the relative error near
/// one ulp (the forward Lentz product accumulates ≈ 5e−15 at `x ≈ 1`).
#[inline]
fn en_cf_backward(n: u32, x: f64) -> f64 {
    (-x).exp() * en_scaled_cf_backward(n, x)
}

/// `e^x E_n(x)` for `x > 1`, `n ≤ 20`, by the backward continued fraction (no overflow even
/// where `e^x` would).
fn en_scaled_cf_backward(n: u32, x: f64) -> f64 {
    let d = cf_depth(n, x);
    let nf = n as f64;
    let xn = x + nf;
    let mut f = xn + 2.0 * d as f64;
    let mut k = d;
    while k > 0 {
        let kf = k as f64;
        f = (xn + 2.0 * (kf - 1.0)) - kf * (nf - 1.0 + kf) / f;
        k -= 1;
    }
    1.0 / f
}

/// `E_n(x)` for `x > 1`, any `n ≥ 1`, by the self-terminating modified Lentz method.
fn en_cf_lentz(n: u32, x: f64) -> f64 {
    let nf = n as f64;
    let mut b = x + nf;
    let mut c = 1.0 / TINY;
    let mut d = 1.0 / b;
    let mut h = d;
    for i in 1..=MAX_CF_TERMS {
        let fi = i as f64;
        let an = -fi * (nf - 1.0 + fi);
        b += 2.0;
        d = an * d + b;
        if d.abs() < TINY {
            d = TINY;
        }
        c = b + an / c;
        if c.abs() < TINY {
            c = TINY;
        }
        d = 1.0 / d;
        let del = c * d;
        h *= del;
        if (del - 1.0).abs() <= 1e-17 {
            break;
        }
    }
    h * (-x).exp()
}

/// `E_n(x)` for `x > 1`, `n ≥ 1`.
#[inline]
fn en_cf(n: u32, x: f64) -> f64 {
    if n <= MAX_BACKWARD_ORDER {
        en_cf_backward(n, x)
    } else {
        en_cf_lentz(n, x)
    }
}

/// Special values shared by every order: `Some(E_n(x))` for NaN, negative, zero, huge `x`.
#[inline]
fn edge(n: u32, x: f64) -> Option<f64> {
    if x.is_nan() || x < 0.0 {
        Some(f64::NAN)
    } else if x == 0.0 {
        Some(if n <= 1 {
            f64::INFINITY
        } else {
            1.0 / (n as f64 - 1.0)
        })
    } else if x > UNDERFLOW_X {
        Some(0.0)
    } else {
        None
    }
}

/// `E₁(x)`, the exponential integral (A&S 5.1.1), for `x ≥ 0`.
///
/// `E₁(0) = +∞`; negative or NaN `x` gives NaN. Never panics.
///
/// ```
/// use cuticle_models::special::expint::e1;
/// assert!((e1(1.0) - 0.219_383_934_395_520_27).abs() < 1e-16);
/// ```
pub fn e1(x: f64) -> f64 {
    if let Some(v) = edge(1, x) {
        return v;
    }
    if x <= 1.0 {
        e1_series(x)
    } else {
        en_cf(1, x)
    }
}

/// `E_n(x)` for integer order `n ≥ 0` and `x ≥ 0` (A&S 5.1.4); `E₀(x) = e^{−x}/x`.
///
/// `E_n(0) = 1/(n − 1)` for `n ≥ 2`, `+∞` for `n ≤ 1`; negative or NaN `x` gives NaN. Never
/// panics.
///
/// ```
/// use cuticle_models::special::expint::expn;
/// // E₃(1) = 0.10969196719776013…
/// assert!((expn(3, 1.0) - 0.109_691_967_197_760_14).abs() < 1e-16);
/// ```
pub fn expn(n: u32, x: f64) -> f64 {
    if let Some(v) = edge(n, x) {
        return v;
    }
    if n == 0 {
        return (-x).exp() / x;
    }
    if x <= 1.0 {
        // Upward recurrence from the series value of E₁ (stable for x ≤ 1).
        let ex = (-x).exp();
        let mut e = e1_series(x);
        for k in 1..n {
            e = (ex - x * e) / k as f64;
        }
        e
    } else {
        en_cf(n, x)
    }
}

/// `E₂(x)`, see [`expn`].
pub fn e2(x: f64) -> f64 {
    expn(2, x)
}

/// `E₃(x)`, see [`expn`].
pub fn e3(x: f64) -> f64 {
    expn(3, x)
}

/// `E_n(x)` over [`Real`], with derivative `dE_n/dx = −E_{n−1}(x)` (A&S 5.1.26).
///
/// For `n = 0` the derivative of `e^{−x}/x` is formed by the generic arithmetic.
pub fn expn_t<T: Real>(n: u32, x: T) -> T {
    if n == 0 {
        return (-x).exp() / x;
    }
    let xr = x.re();
    x.chain_lazy(expn(n, xr), || -expn(n - 1, xr))
}

/// `E₁(x)` over [`Real`] (derivative `−e^{−x}/x`).
pub fn e1_t<T: Real>(x: T) -> T {
    expn_t(1, x)
}

/// `E₂(x)` over [`Real`] (derivative `−E₁(x)`).
pub fn e2_t<T: Real>(x: T) -> T {
    expn_t(2, x)
}

/// `E₃(x)` over [`Real`] (derivative `−E₂(x)`).
pub fn e3_t<T: Real>(x: T) -> T {
    expn_t(3, x)
}

// ---------------------------------------------------------------------------------------------
// Fast f64 evaluation of E₁, E₂, E₃ for hot loops (PROSPECT-D evaluates τ = 2E₃(K) per band).
// ---------------------------------------------------------------------------------------------

/// Below this the fast path uses the exact power series of `E_n` (no exponential needed).
const FAST_SERIES_BELOW: f64 = 0.25;
/// Degree + 1 of the fast small-`x` series: at `x = 1/4` the next term is < 1e−18 relative.
const FAST_SERIES_TERMS: usize = 14;
/// Chebyshev interpolation points per segment (error of the interpolant ≈ 1e−17 relative).
const CHEB_POINTS: usize = 15;
/// Segments: quarter octaves `2^e·[1 + q/4, 1 + (q+1)/4)`, `e = −2 … 9`, covering `[1/4, 1024)`.
const CHEB_SEGMENTS: usize = 48;
/// From this `x` on, a segment interpolates `e^x E_n(x)` (then multiplied by `e^{−x}`) instead
/// of `E_n(x)` itself, which falls too steeply for a polynomial.
const CHEB_SCALED_FROM: f64 = 2.0;

/// `ψ(n)` (digamma) for `n = 1, 2, 3`: `−γ`, `1 − γ`, `3/2 − γ`.
const DIGAMMA: [f64; 3] = [-EULER_GAMMA, 1.0 - EULER_GAMMA, 1.5 - EULER_GAMMA];

/// Coefficients `p_k` of the regular part of `E_n(x) = (−x)^{n−1}/(n−1)!·(ψ(n) − ln x) + Σ p_k x^k`,
/// `p_k = −(−1)^k/((k − n + 1)·k!)` for `k ≠ n − 1`, `p_{n−1} = 0` (A&S 5.1.12), `n = 1, 2, 3`.
const FAST_SERIES_COEF: [[f64; FAST_SERIES_TERMS]; 3] = {
    let mut c = [[0.0; FAST_SERIES_TERMS]; 3];
    let mut n = 1;
    while n <= 3 {
        let mut fact = 1.0;
        let mut k = 0;
        while k < FAST_SERIES_TERMS {
            if k > 0 {
                fact *= k as f64;
            }
            if k + 1 != n {
                let sign = if k % 2 == 0 { -1.0 } else { 1.0 };
                c[n - 1][k] = sign / ((k as f64 - n as f64 + 1.0) * fact);
            }
            k += 1;
        }
        n += 1;
    }
    c
};

/// One interpolation segment: `E_n(x) ≈ P((x − c)·inv_h)` (times `e^{−x}` when `scaled`).
#[derive(Clone, Copy, Debug)]
struct ChebSegment {
    c: f64,
    inv_h: f64,
    scaled: bool,
    /// Monomial coefficients in `t = (x − c)/h ∈ [−1, 1]`, constant term first.
    coef: [f64; CHEB_POINTS],
}

/// `cos(π m/(2N))` with the integer `m` reduced first, so the argument carries no rounding.
fn cos_half_pi_ratio(m: usize, big_n: usize) -> f64 {
    let m = m % (4 * big_n);
    (std::f64::consts::PI * m as f64 / (2 * big_n) as f64).cos()
}

/// Chebyshev interpolant of `f` on `[lo, hi]` at the first-kind points, in monomial form
/// (`f` is `E_n`, or `e^x E_n` for a `scaled` segment).
fn cheb_segment(lo: f64, hi: f64, scaled: bool, f: impl Fn(f64) -> f64) -> ChebSegment {
    const N: usize = CHEB_POINTS;
    let c = 0.5 * (lo + hi);
    let h = 0.5 * (hi - lo);
    let mut fx = [0.0; N];
    for (j, v) in fx.iter_mut().enumerate() {
        let x = c + h * cos_half_pi_ratio(2 * j + 1, N);
        *v = f(x);
    }
    // a_k = (2/N) Σ_j f_j T_k(t_j), halved for k = 0 (Kahan-summed).
    let mut a = [0.0; N];
    for (k, ak) in a.iter_mut().enumerate() {
        let (mut s, mut comp) = (0.0f64, 0.0f64);
        for (j, &v) in fx.iter().enumerate() {
            let y = v * cos_half_pi_ratio(k * (2 * j + 1), N) - comp;
            let t = s + y;
            comp = (t - s) - y;
            s = t;
        }
        *ak = s * 2.0 / N as f64;
    }
    a[0] *= 0.5;
    // Monomial form: T_0 = 1, T_1 = t, T_{k+1} = 2t T_k − T_{k−1} (integer coefficients, exact).
    let mut coef = [0.0; N];
    let mut tm1 = [0.0; N];
    let mut tk = [0.0; N];
    tm1[0] = 1.0;
    tk[1] = 1.0;
    coef[0] += a[0];
    for (j, cj) in coef.iter_mut().enumerate() {
        *cj += a[1] * tk[j];
    }
    for ak in a.iter().skip(2) {
        let mut next = [0.0; N];
        for j in 0..N {
            let up = if j > 0 { 2.0 * tk[j - 1] } else { 0.0 };
            next[j] = up - tm1[j];
        }
        tm1 = tk;
        tk = next;
        for (j, cj) in coef.iter_mut().enumerate() {
            *cj += ak * tk[j];
        }
    }
    ChebSegment {
        c,
        inv_h: 1.0 / h,
        scaled,
        coef,
    }
}

/// `Σ_{k<15} c_k t^k` by Estrin's scheme (short dependency chains; `|t| ≤ 1` and decaying
/// coefficients keep it as accurate as Horner's rule).
#[inline]
fn estrin15(c: &[f64; CHEB_POINTS], t: f64) -> f64 {
    let t2 = t * t;
    let t4 = t2 * t2;
    let t8 = t4 * t4;
    let q = |i: usize| c[i] + c[i + 1] * t;
    let r0 = q(0) + q(2) * t2;
    let r1 = q(4) + q(6) * t2;
    let r2 = q(8) + q(10) * t2;
    let r3 = q(12) + c[14] * t2;
    (r0 + r1 * t4) + (r2 + r3 * t4) * t8
}

/// The interpolation tables of `E₁, E₂, E₃`, built on first use from [`expn`].
fn fast_tables() -> &'static [[ChebSegment; CHEB_SEGMENTS]; 3] {
    static TABLES: std::sync::OnceLock<[[ChebSegment; CHEB_SEGMENTS]; 3]> =
        std::sync::OnceLock::new();
    TABLES.get_or_init(|| {
        let empty = ChebSegment {
            c: 0.0,
            inv_h: 0.0,
            scaled: false,
            coef: [0.0; CHEB_POINTS],
        };
        let mut t = [[empty; CHEB_SEGMENTS]; 3];
        for (i, order) in t.iter_mut().enumerate() {
            let n = i as u32 + 1;
            for (s, seg) in order.iter_mut().enumerate() {
                let e = (s / 4) as i32 - 2;
                let q = (s % 4) as f64;
                let base = 2f64.powi(e);
                let lo = base * (1.0 + q / 4.0);
                let hi = base * (1.0 + (q + 1.0) / 4.0);
                let scaled = lo >= CHEB_SCALED_FROM;
                *seg = cheb_segment(lo, hi, scaled, |x| {
                    if scaled {
                        en_scaled_cf_backward(n, x)
                    } else {
                        expn(n, x)
                    }
                });
            }
        }
        t
    })
}

/// `E_n(x)` for `n ∈ {1, 2, 3}`, fast (for per-band loops): the exact power series below
/// `x = 1/4`, piecewise Chebyshev interpolants of [`expn`] on quarter octaves up to 1024
/// (built once, on first use), 0 beyond 746. Other orders fall back to [`expn`].
///
/// Relative error below 2e−15 over `(0, 700]` (tests compare with mpmath and with [`expn`]);
/// same edge values as [`expn`]. Never panics.
///
/// ```
/// use cuticle_models::special::expint::{expn, expn_fast};
/// let (a, b) = (expn_fast(3, 2.7), expn(3, 2.7));
/// assert!(((a - b) / b).abs() < 2e-15);
/// ```
#[inline]
pub fn expn_fast(n: u32, x: f64) -> f64 {
    if !(1..=3).contains(&n) {
        return expn(n, x);
    }
    if x < FAST_SERIES_BELOW {
        if let Some(v) = edge(n, x) {
            return v;
        }
        return expn_small(n, x);
    }
    if x >= UNDERFLOW_X {
        return 0.0;
    }
    // NaN lands here and gets NaN from `expn` (no segment matches its bits).
    expn_segments(n, x)
}

/// `E_n(x)`, `n ∈ {1, 2, 3}`, by the exact series `(−x)^{n−1}/(n−1)!·(ψ(n) − ln x) + Σ p_k x^k`
/// for `0 < x < 1/4` (A&S 5.1.12); other `x` give unspecified values.
#[inline]
pub(crate) fn expn_small(n: u32, x: f64) -> f64 {
    expn_small_with_ln(n, x, x.ln())
}

/// [`expn_small`] with `ln x` supplied (so a loop can take the logarithms in a separate pass
/// and vectorize the rest). Branch-free in `x`.
#[inline]
pub(crate) fn expn_small_with_ln(n: u32, x: f64, ln_x: f64) -> f64 {
    let i = (n.clamp(1, 3) - 1) as usize;
    let coef = &FAST_SERIES_COEF[i];
    let mut p = coef[FAST_SERIES_TERMS - 1];
    for &c in coef[..FAST_SERIES_TERMS - 1].iter().rev() {
        p = p * x + c;
    }
    // (−x)^{n−1}/(n−1)! for n = 1, 2, 3.
    let lead = match i {
        0 => 1.0,
        1 => -x,
        _ => 0.5 * x * x,
    };
    lead * (DIGAMMA[i] - ln_x) + p
}

/// `E_n(x)`, `n ∈ {1, 2, 3}`, `1/4 ≤ x < 746`, from the quarter-octave interpolants.
#[inline]
fn expn_segments(n: u32, x: f64) -> f64 {
    // Quarter-octave index from the exponent and the top two mantissa bits.
    let idx = ((x.to_bits() >> 50) - (FAST_SERIES_BELOW.to_bits() >> 50)) as usize;
    let Some(seg) = fast_tables()[(n - 1) as usize].get(idx) else {
        return expn(n, x);
    };
    let t = (x - seg.c) * seg.inv_h;
    let p = estrin15(&seg.coef, t);
    if seg.scaled {
        p * (-x).exp()
    } else {
        p
    }
}

/// `E₃(x)`, fast; see [`expn_fast`].
#[inline]
pub fn e3_fast(x: f64) -> f64 {
    expn_fast(3, x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scalar::Dual;

    /// (x, E₁(x), E₂(x), E₃(x)) from mpmath 1.3.0 with `mp.dps = 40` (`mpmath.expint(n, x)`),
    /// each rounded to the nearest `f64` (Python `repr(float(v))`).
    const REF: &[(f64, f64, f64, f64)] = &[
        (1e-300, 690.1983122333122, 1.0, 0.5),
        (
            1e-12,
            27.053805451028015,
            0.9999999999719462,
            0.499999999999,
        ),
        (
            1e-06,
            13.23829589306249,
            0.999985761704607,
            0.49999900000736913,
        ),
        (
            0.001,
            6.331539364136149,
            0.9926689604692388,
            0.4990039154364529,
        ),
        (
            0.1,
            1.8229239584193906,
            0.7225450221940205,
            0.41629145790827876,
        ),
        (
            0.5,
            0.5597735947761608,
            0.326643862324553,
            0.22160436427517846,
        ),
        (
            0.999,
            0.21975218202294455,
            0.14871507477274132,
            0.10984057245784717,
        ),
        (
            1.0,
            0.21938393439552029,
            0.14849550677592205,
            0.10969196719776014,
        ),
        (
            1.001,
            0.2190164225274689,
            0.14827630665869726,
            0.10954358132166883,
        ),
        (
            1.1,
            0.18599090453604014,
            0.12828108870843535,
            0.0958809430594003,
        ),
        (
            1.25,
            0.1464133725259102,
            0.10348808120280238,
            0.07857234767834356,
        ),
        (
            1.5,
            0.10001958240663265,
            0.07310078653848084,
            0.056739490170354276,
        ),
        (
            1.8,
            0.06471312936386886,
            0.04881525536662259,
            0.03871571428083293,
        ),
        (
            2.0,
            0.04890051070806112,
            0.03753426182049045,
            0.03013337979781589,
        ),
        (
            2.5,
            0.024914917870269736,
            0.019797703948224457,
            0.01629536937666883,
        ),
        (
            3.0,
            0.013048381094197037,
            0.01064192508527283,
            0.008930646556022725,
        ),
        (
            3.7,
            0.005447824656770462,
            0.004566575240288675,
            0.003913599040635644,
        ),
        (
            5.0,
            0.0011482955912753257,
            0.000996469042708838,
            0.0008778008927706383,
        ),
        (
            7.5,
            6.583089326708023e-05,
            5.935267064473186e-05,
            5.396967015617234e-05,
        ),
        (
            10.0,
            4.156968929685325e-06,
            3.830240465631609e-06,
            3.548762553084382e-06,
        ),
        (
            15.0,
            1.918627892147867e-08,
            1.8108136679645743e-08,
            1.714013515356983e-08,
        ),
        (
            20.0,
            9.835525290649882e-11,
            9.404856430858148e-11,
            9.009116813346401e-11,
        ),
        (
            35.0,
            1.752705938994737e-17,
            1.7064597366540917e-17,
            1.6625384092883394e-17,
        ),
        (
            50.0,
            3.783264029550459e-24,
            3.711783318868827e-24,
            3.642909426475205e-24,
        ),
        (
            100.0,
            3.683597761682032e-46,
            3.647821433880379e-46,
            3.6127271070228844e-46,
        ),
        (
            300.0,
            1.71038427680451e-133,
            1.7047391998483434e-133,
            1.6991311433491792e-133,
        ),
        (
            700.0,
            1.406518766234033e-307,
            1.4045180121540397e-307,
            1.4025229340746378e-307,
        ),
    ];

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    #[test]
    fn expint_matches_mpmath_reference() {
        let mut worst = [0.0f64; 3];
        for &(x, r1, r2, r3) in REF {
            for (i, (got, want)) in [(e1(x), r1), (e2(x), r2), (e3(x), r3)]
                .into_iter()
                .enumerate()
            {
                let e = rel(got, want);
                worst[i] = worst[i].max(e);
                assert!(
                    e < 1e-15,
                    "E{}({x}) = {got:e}, want {want:e}, rel {e:e}",
                    i + 1
                );
            }
        }
        // The brief's reference value.
        assert!(rel(e1(1.0), 0.219_383_934_395_520_29) < 2e-16);
        eprintln!(
            "expint max relative error vs mpmath: E1 {:e}, E2 {:e}, E3 {:e}",
            worst[0], worst[1], worst[2]
        );
    }

    #[test]
    fn expint_high_order_matches_mpmath() {
        // Orders above 20 use the Lentz continued fraction (x > 1) or the recurrence (x ≤ 1).
        for &(n, x, want) in &[
            (30u32, 2.5, 0.002_599_146_696_993_710_2),
            (30, 40.0, 6.105_857_502_922_376e-20),
            (25, 0.5, 0.024_734_913_279_609_02),
        ] {
            assert!(
                rel(expn(n, x), want) < 1e-14,
                "E{n}({x}) = {:e}",
                expn(n, x)
            );
        }
    }

    #[test]
    fn expint_fast_matches_mpmath_and_reference() {
        let mut worst = 0.0f64;
        for &(x, r1, r2, r3) in REF {
            for (n, want) in [(1u32, r1), (2, r2), (3, r3)] {
                let e = rel(expn_fast(n, x), want);
                worst = worst.max(e);
                assert!(
                    e < 2e-15,
                    "fast E{n}({x}) = {:e}, want {want:e}",
                    expn_fast(n, x)
                );
            }
        }
        // Dense log-spaced sweep against the accurate routine, across every segment boundary.
        let mut x = 1e-6f64;
        while x < 700.0 {
            for n in 1..=3u32 {
                let (a, b) = (expn_fast(n, x), expn(n, x));
                let e = rel(a, b);
                worst = worst.max(e);
                assert!(e < 2e-15, "fast E{n}({x}) = {a:e} vs {b:e} ({e:e})");
            }
            x *= 1.001_7;
        }
        for &x in &[
            0.25,
            0.25 - 1e-17,
            2.0,
            1024.0,
            746.0,
            0.0,
            -1.0,
            f64::INFINITY,
        ] {
            for n in 0..5u32 {
                let (a, b) = (expn_fast(n, x), expn(n, x));
                assert!(
                    a == b || rel(a, b) < 2e-15 || (a.is_nan() && b.is_nan()),
                    "E{n}({x})"
                );
            }
        }
        assert!(expn_fast(3, f64::NAN).is_nan());
        eprintln!("expn_fast max relative error: {worst:e}");
    }

    #[test]
    fn expint_edge_values_zero_inf_negative() {
        assert_eq!(e1(0.0), f64::INFINITY);
        assert_eq!(e2(0.0), 1.0);
        assert_eq!(e3(0.0), 0.5);
        assert_eq!(expn(0, 0.0), f64::INFINITY);
        assert_eq!(expn(5, 0.0), 0.25);
        for n in 0..5 {
            assert_eq!(expn(n, f64::INFINITY), 0.0);
            assert_eq!(expn(n, 800.0), 0.0);
            assert!(expn(n, -1.0).is_nan());
            assert!(expn(n, f64::NAN).is_nan());
        }
    }

    #[test]
    fn expint_recurrence_holds_both_methods() {
        // E_{n+1}(x) = (e^{−x} − x E_n(x))/n on both sides of the method switch at x = 1.
        for &x in &[0.01, 0.3, 0.9999, 1.0001, 1.3, 2.5, 7.0, 30.0] {
            let ex = (-x).exp();
            for n in 1..6u32 {
                let lhs = expn(n + 1, x);
                let rhs = (ex - x * expn(n, x)) / n as f64;
                assert!(rel(lhs, rhs) < 5e-14, "n={n} x={x}: {lhs:e} vs {rhs:e}");
            }
        }
    }

    #[test]
    fn expint_continuous_at_method_switch() {
        let below = 1.0 - 1e-15;
        let above = 1.0 + 1e-15;
        for n in 1..4u32 {
            let (a, b) = (expn(n, below), expn(n, above));
            // The true change over 2e-15 is |E_{n−1}(1)|·2e-15 ≈ 7e-16.
            assert!(rel(a, b) < 1e-14, "n={n}: {a:e} vs {b:e}");
        }
    }

    #[test]
    fn expint_derivative_matches_finite_difference() {
        for &x in &[1e-3, 0.2, 0.999, 1.001, 1.7, 4.0, 12.0, 60.0] {
            for n in 0..4u32 {
                let d = expn_t(n, Dual::var(x));
                let h = 1e-6 * x;
                let fd = (expn(n, x + h) - expn(n, x - h)) / (2.0 * h);
                assert!(rel(d.re, expn(n, x)) < 1e-15, "value n={n} x={x}");
                assert!(rel(d.eps, fd) < 1e-7, "n={n} x={x}: {} vs {fd}", d.eps);
                if n > 0 {
                    // dE_n/dx = −E_{n−1}(x) exactly.
                    assert_eq!(d.eps, -expn(n - 1, x));
                }
            }
        }
        // Named wrappers agree with the generic one.
        let x = Dual::var(0.7);
        assert_eq!(e1_t(x), expn_t(1, x));
        assert_eq!(e2_t(x), expn_t(2, x));
        assert_eq!(e3_t(x), expn_t(3, x));
        // At x = 0: E₃'(0) = −E₂(0) = −1, finite.
        assert_eq!(e3_t(Dual::var(0.0)).eps, -1.0);
    }

    #[test]
    fn expint_layer_transmission_identity() {
        // (1 − K)e^{−K} + K²E₁(K) = 2E₃(K) (SPEC §9).
        for &k in &[1e-8, 0.05, 0.5, 1.0, 1.5, 3.0, 8.0] {
            let lhs = (1.0 - k) * (-k).exp() + k * k * e1(k);
            let rhs = 2.0 * e3(k);
            assert!(
                (lhs - rhs).abs() < 1e-15 * (1.0 + k),
                "K={k}: {lhs:e} vs {rhs:e}"
            );
        }
    }
}
