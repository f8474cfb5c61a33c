//! Marcum Q-function Q₁(a, b), its complement P₁ = 1 − Q₁, and the exponentially scaled
//! modified Bessel functions e^{−x}I₀(x), e^{−x}I₁(x).
//!
//! # Definition
//!
//! Q₁(a, b) = ∫_b^∞ x exp(−(x² + a²)/2) I₀(a x) dx, for a, b ≥ 0: the probability that a 2-D
//! Gaussian vector of unit variance per axis and mean at distance `a` from the origin lies
//! **outside** the disc of radius `b`. P₁ = 1 − Q₁ is the probability of lying inside; SPEC §4
//! uses it for the relevant roughness σrel² = σs²·P₁(√2 π lc sinθi/λ, √2 π lc/λ).
//!
//! # Method (positive-term Bessel series, no cancellation)
//!
//! With z = ab and the Skellam identity (Pr(K − J = d) for independent Poisson K, J),
//!
//! - Q₁(a, b) = e^{−(b−a)²/2} Σ_{d≥0} (a/b)^d · e^{−z} I_d(z),
//! - P₁(a, b) = e^{−(b−a)²/2} Σ_{d≥1} (b/a)^d · e^{−z} I_d(z),
//!
//! both valid for all a, b > 0 and both sums of positive terms. The one with the smaller value
//! is summed directly (Q₁ when b > a, unless that gives Q₁ > ½; P₁ otherwise) and the other is
//! 1 minus it, so each is returned to full relative precision, including tiny tails down to
//! the underflow threshold. The ratios r_d = I_d/I_{d−1} come from the backward recurrence
//! r_d = 1/(2d/z + r_{d+1}) (Miller's algorithm in ratio form, stable for the minimal solution
//! I_d), started at the Amos lower bound r̂ = z/(d + √(d² + z²)) at a depth N chosen so that the
//! start error is damped by e^{−45} and the neglected terms are below e^{−45} of the largest;
//! the sum is accumulated by Horner's rule in the same backward pass. The cost is O(N) with
//! N ≈ √(90 ab) for large ab (about 100 steps for typical roughness arguments).
//!
//! e^{−x}I₀ and e^{−x}I₁ are piecewise Chebyshev interpolants (four pieces, 12–29 terms)
//! whose coefficients were computed with mpmath (`validation/reference/roughness/
//! make_bessel_chebyshev.py`, which also checks that the block here is what it generates).
//!
//! # Accuracy
//!
//! At most 2.2e-15 relative for both Q₁ and P₁ over a 370-point grid with a, b from 0 to 1500
//! (tails down to 1e-300, the near-diagonal a ≈ b, a ≫ b, b ≫ a), against a 40-digit mpmath
//! evaluation (`validation/reference/roughness/`); SciPy's non-central χ² agrees to ~1e-14 in
//! the bulk and ~1e-10 in far tails. Results below ~1e-308 underflow to 0. Two roundings that
//! large arguments would otherwise amplify are compensated: the exponent −(b − a)²/2 is carried
//! in double-double, and the rounding of ρ = a/b (raised to powers d ~ 1000) is corrected to
//! first order. Like any function with a Gaussian tail, the *condition number* with respect to
//! the inputs grows as b·|b − a|: an input that is itself rounded carries that error along.
//!
//! # Derivatives
//!
//! ∂Q₁/∂a = b e^{−(a²+b²)/2} I₁(ab), ∂Q₁/∂b = −b e^{−(a²+b²)/2} I₀(ab) (and P₁ the negatives),
//! applied by the generic [`marcum_q1_t`] / [`marcum_p1_t`] through [`Real::chain`].
//!
//! References: J. I. Marcum, *IRE Trans. Inf. Theory* 6 (1960) 59; A. Gil, J. Segura,
//! N. M. Temme, "Computation of the Marcum Q-function", *ACM TOMS* 40 (2014) 20; D. E. Amos,
//! *Math. Comp.* 28 (1974) 239 (bounds on I_{ν+1}/I_ν); Abramowitz & Stegun 9.6.10, 9.7.1.

use crate::scalar::Real;

/// Exponent margin (e^{−45} ≈ 2.9e-20) for the series depth in [`marcum_q1_p1`].
const DEPTH_MARGIN: f64 = 45.0;
/// Below e^{−745.2} a double underflows to 0.
const LN_UNDERFLOW: f64 = -745.2;

/// Chebyshev series Σ c_k T_k(y) by Clenshaw's recurrence (`c[0]` is the plain constant term).
#[inline]
fn clenshaw(c: &[f64], y: f64) -> f64 {
    let y2 = 2.0 * y;
    let (mut b1, mut b2) = (0.0, 0.0);
    for &ck in c[1..].iter().rev() {
        let b0 = ck + y2 * b1 - b2;
        b2 = b1;
        b1 = b0;
    }
    c[0] + y * b1 - b2
}

/// Piecewise Chebyshev evaluation shared by e^{−x}I₀ and e^{−x}I₁ (x ≥ 0, finite): the three
/// finite pieces give f(x) directly, the last gives √x·f(x) in t = 25/x.
#[inline]
fn scaled_bessel_pieces(x: f64, p0: &[f64], p1: &[f64], p2: &[f64], p3: &[f64]) -> f64 {
    if x <= 4.0 {
        clenshaw(p0, 0.5 * x - 1.0)
    } else if x <= 10.0 {
        clenshaw(p1, (x - 7.0) / 3.0)
    } else if x <= 25.0 {
        clenshaw(p2, (x - 17.5) / 7.5)
    } else {
        clenshaw(p3, 50.0 / x - 1.0) / x.sqrt()
    }
}

/// e^{−|x|} I₀(x), the exponentially scaled modified Bessel function of order 0 (even in x).
///
/// Piecewise Chebyshev interpolants (pieces [0, 4], [4, 10], [10, 25] in x and [25, ∞) in
/// 25/x for √x e^{−x}I₀), coefficients computed with mpmath by
/// `validation/reference/roughness/make_bessel_chebyshev.py`; about 2 ulp against SciPy.
/// Never panics; NaN in gives NaN out; ±∞ gives 0.
pub fn bessel_i0e(x: f64) -> f64 {
    let x = x.abs();
    if x.is_nan() {
        return f64::NAN;
    }
    if x.is_infinite() {
        return 0.0;
    }
    if x == 0.0 {
        return 1.0;
    }
    scaled_bessel_pieces(
        x,
        &CHEB_I0E_0_4,
        &CHEB_I0E_4_10,
        &CHEB_I0E_10_25,
        &CHEB_I0E_25_INF,
    )
}

/// e^{−|x|} I₁(x), the exponentially scaled modified Bessel function of order 1 (odd in x).
///
/// As [`bessel_i0e`]; on [0, 4] the interpolant is of e^{−x}I₁(x)/x (½ at 0), so small
/// arguments keep full relative precision. Never panics; NaN in gives NaN out; ±∞ gives ±0.
pub fn bessel_i1e(x: f64) -> f64 {
    let s = if x < 0.0 { -1.0 } else { 1.0 };
    let x = x.abs();
    if x.is_nan() {
        return f64::NAN;
    }
    if x.is_infinite() {
        return s * 0.0;
    }
    let v = if x <= 4.0 {
        x * clenshaw(&CHEB_I1E_0_4, 0.5 * x - 1.0)
    } else {
        scaled_bessel_pieces(
            x,
            &CHEB_I1E_0_4,
            &CHEB_I1E_4_10,
            &CHEB_I1E_10_25,
            &CHEB_I1E_25_INF,
        )
    };
    s * v
}

// BEGIN GENERATED CHEBYSHEV
// generated by validation/reference/roughness/make_bessel_chebyshev.py; do not edit
const CHEB_I0E_0_4: [f64; 25] = [
    0.43575531065981604,
    -0.33202257884344955,
    0.1458282921167695,
    -0.05789604500626871,
    0.020161998599181642,
    -0.0061610752697204615,
    0.001664917239711114,
    -0.0004015951758536933,
    8.7252745027489e-05,
    -1.7216786906094277e-05,
    3.10814445353311e-06,
    -5.167090657983112e-07,
    7.955602157053456e-08,
    -1.1401940405046484e-08,
    1.527955971831708e-09,
    -1.9222216251807436e-10,
    2.278283134618097e-11,
    -2.5522140543334914e-12,
    2.7101240144897284e-13,
    -2.7350382300221243e-14,
    2.6295200115290067e-15,
    -2.413654276519157e-16,
    2.119467004002923e-17,
    -1.7837289947423554e-18,
    1.441176926882585e-19,
];
const CHEB_I0E_4_10: [f64; 25] = [
    0.1602864691554157,
    -0.03814934140428445,
    0.006825467535786587,
    -0.0013674607610087892,
    0.00029047243199762854,
    -6.403138290039825e-05,
    1.4438896355899682e-05,
    -3.2852639569221375e-06,
    7.438526901765959e-07,
    -1.6546433666019443e-07,
    3.577620731809215e-08,
    -7.459326216429751e-09,
    1.49168739027556e-09,
    -2.851687831911551e-10,
    5.2027331976009434e-11,
    -9.053376706193067e-12,
    1.5028327348480389e-12,
    -2.381313044897821e-13,
    3.605339530910991e-14,
    -5.221513639602556e-15,
    7.242791492170059e-16,
    -9.634547839858566e-17,
    1.230639310307505e-17,
    -1.5113124780599652e-18,
    1.7866399008863327e-19,
];
const CHEB_I0E_10_25: [f64; 29] = [
    0.09988978577499281,
    -0.023026663832999655,
    0.003965893268510717,
    -0.0007586137777022289,
    0.00015241215919048338,
    -3.151457164447291e-05,
    6.642159367045781e-06,
    -1.4194280145898785e-06,
    3.065781760342595e-07,
    -6.679064604774353e-08,
    1.4657713297956327e-08,
    -3.2376167833452817e-09,
    7.1939861022479e-10,
    -1.607610625172243e-10,
    3.6125733977161836e-11,
    -8.163510955472787e-12,
    1.8550842880920612e-12,
    -4.238676126977562e-13,
    9.734771308013092e-14,
    -2.245648180550936e-14,
    5.197264970034235e-15,
    -1.2048045131131687e-15,
    2.791733155633035e-16,
    -6.450862686670053e-17,
    1.4826815302671393e-17,
    -3.381111628164651e-18,
    7.631356946152969e-19,
    -1.7010596543650904e-19,
    3.7374747638309823e-20,
];
const CHEB_I0E_25_INF: [f64; 12] = [
    0.399957084709127,
    0.0010207271127948736,
    5.988247141423437e-06,
    6.652984899606146e-08,
    1.1123088931022473e-09,
    2.5205513991662993e-11,
    7.296915464944496e-13,
    2.5992225051776957e-14,
    1.1104724501403417e-15,
    5.588161753573544e-17,
    3.2693590747943003e-18,
    2.2032148541626045e-19,
];
const CHEB_I1E_0_4: [f64; 25] = [
    0.18142058230071564,
    -0.19682987517970651,
    0.08182016882091878,
    -0.028447633978094543,
    0.00854663180184914,
    -0.002260959640348992,
    0.0005337954852493472,
    -0.00011366635576318096,
    2.2021888277601513e-05,
    -3.910710113272514e-06,
    6.406226772173248e-07,
    -9.734298151999355e-08,
    1.3787319061338465e-08,
    -1.8281051416928955e-09,
    2.277910075734226e-10,
    -2.6765745562023917e-11,
    2.9749059612193794e-12,
    -3.136411829006076e-13,
    3.1445740021323975e-14,
    -3.005140690448797e-15,
    2.743227508210233e-16,
    -2.3966092841911957e-17,
    2.0074680994009635e-18,
    -1.6148580430049589e-19,
    1.2494522330629865e-20,
];
const CHEB_I1E_4_10: [f64; 25] = [
    0.14608765164599105,
    -0.028212151127861743,
    0.0038607267864602746,
    -0.0005308938656348677,
    6.065320468889505e-05,
    -2.057639520152719e-06,
    -1.942387951506306e-06,
    9.328939997246643e-07,
    -3.0619981825941824e-07,
    8.54792723780962e-08,
    -2.149028115675537e-08,
    4.976234034579865e-09,
    -1.0730754974204507e-09,
    2.168923456139828e-10,
    -4.127276806332333e-11,
    7.419320322856781e-12,
    -1.2635002425540472e-12,
    2.0434988618098523e-13,
    -3.145813120877914e-14,
    4.618933321845851e-15,
    -6.480746003730025e-16,
    8.704616015640913e-17,
    -1.1210658906734203e-17,
    1.3865605651674335e-18,
    -1.64930022801154e-19,
];
const CHEB_I1E_10_25: [f64; 29] = [
    0.09649369871232139,
    -0.020737624765635773,
    0.0033141628319677836,
    -0.0005847177868773938,
    0.00010757274480933306,
    -2.0191550622820095e-05,
    3.822173845192654e-06,
    -7.238619802103157e-07,
    1.3619161474890594e-07,
    -2.525805387460118e-08,
    4.568702527187238e-09,
    -7.922600714197996e-10,
    1.273970706018609e-10,
    -1.7479903311070284e-11,
    1.4292110806103038e-12,
    2.482414026103813e-13,
    -1.8739478656832443e-13,
    7.285844952595072e-14,
    -2.359818401709311e-14,
    7.00055763356913e-15,
    -1.969124312609052e-15,
    5.334884191160639e-16,
    -1.403106936462394e-16,
    3.596752072448505e-17,
    -9.004282457774868e-18,
    2.203418025924018e-18,
    -5.272178780666245e-19,
    1.233495393194346e-19,
    -2.8215873900746516e-20,
];
const CHEB_I1E_25_INF: [f64; 12] = [
    0.3959213011865414,
    -0.003030764719322018,
    -9.876272097374673e-06,
    -9.215266571049617e-08,
    -1.4146418524072417e-09,
    -3.046697245404546e-11,
    -8.526545256402133e-13,
    -2.964594987057328e-14,
    -1.2437126006651081e-15,
    -6.17015863429836e-17,
    -3.568647036635422e-18,
    -2.382173073195112e-19,
];
// END GENERATED CHEBYSHEV

/// ∫ asinh(t/z) dt from 0 to n, i.e. z·G(n/z) with G(u) = u asinh u − √(1+u²) + 1 (a lower
/// bound of Σ_{k=1}^{n} asinh(k/z) = −Σ ln r̂_k).
fn asinh_integral(n: f64, z: f64) -> f64 {
    let u = n / z;
    let g = if u < 1e-3 {
        // Series, avoiding the cancellation of the closed form: u²/2 − u⁴/24 + u⁶/80.
        let u2 = u * u;
        u2 * (0.5 - u2 * (1.0 / 24.0 - u2 / 80.0))
    } else {
        u * u.asinh() - (1.0 + u * u).sqrt() + 1.0
    };
    z * g
}

/// Depth N of the backward recurrence for Σ_{d≥start} ρ^d I_d(z)/I₀(z): the start error is
/// damped by at least e^{−45} down to d = 1 and the neglected terms beyond N are below e^{−45}
/// of the largest term.
fn series_depth(z: f64, rho: f64, start: usize) -> usize {
    let ln_rho = rho.ln();
    // Index of the largest term: ln ρ = asinh(d/z) ⇒ d = z sinh(ln ρ) = z(ρ − 1/ρ)/2.
    let peak = if rho > 1.0 {
        (0.5 * z * (rho - 1.0 / rho)).floor()
    } else {
        0.0
    };
    let m = peak.max(start as f64);
    let ok = |n: f64| {
        asinh_integral(n, z) >= DEPTH_MARGIN
            && asinh_integral(n, z) - asinh_integral(m, z) - (n - m) * ln_rho >= DEPTH_MARGIN
    };
    let mut lo = m.max(1.0);
    let mut hi = lo + 8.0;
    while !ok(hi) {
        lo = hi;
        hi *= 2.0;
        if hi > 1e9 {
            break;
        }
    }
    // Bisect to the smallest integer depth that passes.
    while hi - lo > 1.0 {
        let mid = (0.5 * (lo + hi)).floor();
        if ok(mid) {
            hi = mid;
        } else {
            lo = mid;
        }
    }
    hi as usize + 2
}

/// Σ_{d≥start} ρ^d I_d(z)/I₀(z) for z > 0, ρ = num/den > 0, `start` ∈ {0, 1}, by backward
/// recurrence of the ratios r_d = I_d/I_{d−1} with Horner accumulation.
///
/// The rounding of ρ = num/den (relative δ ≤ ε/2) would be raised to the power d, i.e.
/// amplified by the mean index of the sum (~1000 for ab ~ 1e6); it is removed to first order by
/// carrying ∂h/∂ln ρ along the Horner pass and adding δ·∂h/∂ln ρ, with δ from an FMA residual.
fn bessel_ratio_series(z: f64, num: f64, den: f64, start: usize) -> f64 {
    let rho = num / den;
    // num − ρ·den = res exactly (FMA), so ρ_true = ρ + res/den and δ = res/(ρ·den) ≈ res/num.
    let delta = (-rho).mul_add(den, num) / num;
    let n = series_depth(z, rho, start);
    // Backward recurrence r_d = 1/(c_d + r_{d+1}), c_d = 2d/z. The ratios grow as d falls;
    // once r > ½ the recurrence switches to the complements s_d = 1 − r_d,
    //   s_d = (c_d − s_{d+1})/(1 + c_d − s_{d+1}),
    // where c_d − s_{d+1} = 1/r_d − 1 > 0 never cancels by more than a factor ~4. For large z
    // the ratios are close to 1, and this keeps their rounding at ε·s_d instead of ε, which
    // would otherwise be carried (undamped, as r_d² ≈ 1) through the whole recurrence.
    // Start: Amos lower bound r̂_{n+1} = z/(n+1 + √((n+1)² + z²)) = 1/(t + √(t²+1)),
    // t = (n+1)/z, and its complement (t + √(t²+1) − 1)/(t + √(t²+1)) with
    // √(t²+1) − 1 = t²/(√(t²+1) + 1).
    let t = (n as f64 + 1.0) / z;
    let root = (t * t + 1.0).sqrt();
    let mut r = 1.0 / (t + root);
    let mut h = 0.0;
    let mut g = 0.0; // ∂h/∂ln ρ
    let two_over_z = 2.0 / z;
    let mut d = n;
    while d >= 1 && r < 0.5 {
        r = 1.0 / (d as f64 * two_over_z + r);
        let f = rho * r;
        h = f * (1.0 + h);
        g = h + f * g;
        d -= 1;
    }
    if d >= 1 {
        let mut s = if d == n {
            (t + t * t / (root + 1.0)) / (t + root)
        } else {
            1.0 - r // exact for r in [½, 1]
        };
        while d >= 1 {
            let c = d as f64 * two_over_z - s;
            s = c / (1.0 + c);
            let f = rho * (1.0 - s);
            h = f * (1.0 + h);
            g = h + f * g;
            d -= 1;
        }
    }
    h += delta * g;
    if start == 0 {
        1.0 + h
    } else {
        h
    }
}

/// exp(−(x − y)²/2) for x ≥ y ≥ 0, with the exponent carried in double-double so that a large
/// exponent does not amplify its own rounding (for (x − y)²/2 = 72 a plain evaluation loses
/// 72·ε ≈ 1.6e-14 relative). Exact difference by Fast2Sum, exact square by FMA, then
/// exp(hi)·(1 + lo) with |lo| ≲ 1e-13.
fn exp_neg_half_sq_diff(x: f64, y: f64) -> f64 {
    let d = x - y;
    let d_err = (x - d) - y; // x − y = d + d_err exactly (|x| ≥ |y|)
    let sq = d * d;
    let sq_err = d.mul_add(d, -sq); // d² = sq + sq_err exactly
    let hi = -0.5 * sq; // exact
    let lo = -0.5 * (sq_err + 2.0 * d * d_err);
    hi.exp() * (1.0 + lo)
}

/// (Q₁(a, b), P₁(a, b)) = (Q₁, 1 − Q₁), each to full relative precision.
///
/// Defined for a, b ≥ 0 (either may be +∞ when the other is finite). Invalid input (negative,
/// NaN, or both infinite) gives (NaN, NaN); never panics.
pub fn marcum_q1_p1(a: f64, b: f64) -> (f64, f64) {
    if a.is_nan() || b.is_nan() || a < 0.0 || b < 0.0 || (a.is_infinite() && b.is_infinite()) {
        return (f64::NAN, f64::NAN);
    }
    if b == 0.0 || a.is_infinite() {
        return (1.0, 0.0);
    }
    if b.is_infinite() {
        return (0.0, 1.0);
    }
    if a == 0.0 {
        let q = exp_neg_half_sq_diff(b, 0.0);
        return (q, -(-0.5 * b * b).exp_m1());
    }
    let z = a * b;
    let d = b - a;
    let ln_pre = -0.5 * d * d;
    // Both sums times e^{−z}I₀(z) are ≤ 1, so e^{ln_pre} bounds the directly summed one.
    if b > a {
        if ln_pre < LN_UNDERFLOW {
            return (0.0, 1.0);
        }
        let scale = exp_neg_half_sq_diff(b, a) * bessel_i0e(z);
        let q = scale * bessel_ratio_series(z, a, b, 0);
        if q <= 0.5 {
            return (q, 1.0 - q);
        }
        let p = scale * bessel_ratio_series(z, b, a, 1);
        (1.0 - p, p)
    } else {
        if ln_pre < LN_UNDERFLOW {
            return (1.0, 0.0);
        }
        let p = exp_neg_half_sq_diff(a, b) * bessel_i0e(z) * bessel_ratio_series(z, b, a, 1);
        (1.0 - p, p)
    }
}

/// Marcum Q-function Q₁(a, b), a, b ≥ 0 (see the module doc). NaN for invalid input.
pub fn marcum_q1(a: f64, b: f64) -> f64 {
    marcum_q1_p1(a, b).0
}

/// P₁(a, b) = 1 − Q₁(a, b), computed without cancellation (accurate when Q₁ ≈ 1).
pub fn marcum_p1(a: f64, b: f64) -> f64 {
    marcum_q1_p1(a, b).1
}

/// (∂Q₁/∂a, ∂Q₁/∂b) = (b e^{−(a²+b²)/2} I₁(ab), −b e^{−(a²+b²)/2} I₀(ab)), evaluated as
/// b e^{−(b−a)²/2}·e^{−ab}I_n(ab) so that nothing overflows.
pub fn marcum_q1_grad(a: f64, b: f64) -> (f64, f64) {
    if b.is_infinite() || a.is_infinite() {
        return (0.0, 0.0);
    }
    let z = a * b;
    let w = b * (-0.5 * (b - a) * (b - a)).exp();
    (w * bessel_i1e(z), -w * bessel_i0e(z))
}

/// True when the scalar carries a derivative (always false for `f64`).
#[inline]
fn has_eps<T: Real>(x: T) -> bool {
    x.eps() != 0.0
}

/// Q₁(a, b) for any [`Real`] (values and exact derivatives in both arguments).
pub fn marcum_q1_t<T: Real>(a: T, b: T) -> T {
    let (q, _) = marcum_q1_p1(a.re(), b.re());
    if !(has_eps(a) || has_eps(b)) {
        return T::cst(q);
    }
    let (da, db) = marcum_q1_grad(a.re(), b.re());
    a.chain(q, da) + b.chain(0.0, db)
}

/// P₁(a, b) = 1 − Q₁(a, b) for any [`Real`], without cancellation.
pub fn marcum_p1_t<T: Real>(a: T, b: T) -> T {
    let (_, p) = marcum_q1_p1(a.re(), b.re());
    if !(has_eps(a) || has_eps(b)) {
        return T::cst(p);
    }
    let (da, db) = marcum_q1_grad(a.re(), b.re());
    a.chain(p, -da) + b.chain(0.0, -db)
}

/// e^{−|x|}I₀(x) for any [`Real`]; d/dx = e^{−x}(I₁ − I₀) for x ≥ 0.
pub fn bessel_i0e_t<T: Real>(x: T) -> T {
    let v = x.re();
    let f = bessel_i0e(v);
    x.chain_lazy(f, || bessel_i1e(v) - v.signum() * f)
}

/// e^{−|x|}I₁(x) for any [`Real`]; d/dx = e^{−|x|}(I₀ − I₁/x) − sign(x) e^{−|x|}I₁, ½ at 0.
pub fn bessel_i1e_t<T: Real>(x: T) -> T {
    let v = x.re();
    let f = bessel_i1e(v);
    x.chain_lazy(f, || {
        if v == 0.0 {
            0.5
        } else {
            bessel_i0e(v) - f / v - v.signum() * f
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scalar::Dual;

    const GOLDEN: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../validation/reference/roughness/marcum_golden.csv"
    );
    const GOLDEN_BESSEL: &str = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../validation/reference/roughness/bessel_golden.csv"
    );

    fn read_csv(path: &str) -> Vec<Vec<f64>> {
        let text = std::fs::read_to_string(path).expect("golden file is committed");
        text.lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
            .skip(1)
            .map(|l| {
                l.split(',')
                    .map(|v| v.trim().parse::<f64>().expect("number"))
                    .collect()
            })
            .collect()
    }

    fn rel(x: f64, y: f64) -> f64 {
        if x == y {
            0.0
        } else {
            (x - y).abs() / y.abs()
        }
    }

    #[test]
    fn marcum_golden_matches_mpmath_and_scipy() {
        let rows = read_csv(GOLDEN);
        assert!(rows.len() > 300, "golden grid too small: {}", rows.len());
        let (mut wm, mut ws) = (0.0f64, 0.0f64);
        for r in &rows {
            let (a, b) = (r[0], r[1]);
            let (q, p) = marcum_q1_p1(a, b);
            // 40-digit mpmath reference: the algorithm is good to a few ulps (max seen 2.2e-15).
            let em = rel(q, r[2]).max(rel(p, r[3]));
            assert!(
                em <= 4e-15,
                "Q1/P1({a}, {b}) = {q:e}/{p:e}, mpmath {:e}/{:e}, rel {em:e}",
                r[2],
                r[3]
            );
            // SciPy (Boost ncx2) is itself only good to ~1e-14 in the bulk and ~1e-10 in the
            // far tails, growing with b·|b − a|.
            let es = rel(q, r[4]).max(rel(p, r[5]));
            let tol = 5e-14 * (1.0 + b * (b - a).abs()).min(1e4);
            assert!(es <= tol, "Q1/P1({a}, {b}) vs scipy: rel {es:e} > {tol:e}");
            wm = wm.max(em);
            ws = ws.max(es);
        }
        eprintln!("marcum golden: max rel err vs mpmath {wm:e}, vs scipy {ws:e}");
    }

    #[test]
    fn bessel_scaled_golden_matches_scipy() {
        let rows = read_csv(GOLDEN_BESSEL);
        assert!(rows.len() > 50);
        for r in &rows {
            let (x, i0e, i1e) = (r[0], r[1], r[2]);
            assert!(rel(bessel_i0e(x), i0e) < 2e-15, "i0e({x})");
            assert!(rel(bessel_i1e(x), i1e) < 2e-15, "i1e({x})");
        }
    }

    #[test]
    fn marcum_closed_forms_edges() {
        // a = 0: Q1 = exp(-b²/2).
        for b in [1e-8, 0.1, 1.0, 5.0, 30.0] {
            assert!(rel(marcum_q1(0.0, b), (-0.5 * b * b).exp()) < 1e-15);
            assert!(rel(marcum_p1(0.0, b), -(-0.5 * b * b).exp_m1()) < 1e-15);
        }
        // a = b: Q1 = (1 + e^{-a²} I0(a²))/2.
        for a in [1e-3f64, 0.3, 1.0, 4.0, 20.0, 300.0] {
            let z = a * a;
            let expect = 0.5 * (1.0 + bessel_i0e(z));
            assert!(rel(marcum_q1(a, a), expect) < 1e-14, "a = b = {a}");
            // 1 − e^{−z}I₀(z) without cancellation for small z: −expm1(−z) − e^{−z}(z²/4 + z⁴/64).
            let one_minus = if z < 0.01 {
                -(-z).exp_m1() - (-z).exp() * (z * z / 4.0 + z.powi(4) / 64.0)
            } else {
                1.0 - bessel_i0e(z)
            };
            assert!(rel(marcum_p1(a, a), 0.5 * one_minus) < 1e-14, "a = b = {a}");
        }
        assert_eq!(marcum_q1_p1(3.0, 0.0), (1.0, 0.0));
        assert_eq!(marcum_q1_p1(0.0, 0.0), (1.0, 0.0));
        assert_eq!(marcum_q1_p1(1.0, f64::INFINITY), (0.0, 1.0));
        assert!(marcum_q1(-1.0, 1.0).is_nan() && marcum_p1(1.0, f64::NAN).is_nan());
        // Deep tails underflow to exactly 0 and the complement is exactly 1.
        assert_eq!(marcum_q1_p1(1.0, 60.0), (0.0, 1.0));
        assert_eq!(marcum_q1_p1(60.0, 1.0), (1.0, 0.0));
    }

    #[test]
    fn marcum_small_arguments_complement_accurate() {
        // For a, b → 0, P1 ≈ (b²/2)·e^{-a²/2}(1 + …): check against the double series
        // P1 = Σ_k e^{-x} x^k/k! · P(k+1, y), x = a²/2, y = b²/2, summed in f64 (positive terms).
        for &(a, b) in &[(1e-4, 2e-4), (1e-3, 5e-4), (0.02, 0.03), (0.3, 0.1)] {
            let (x, y) = (0.5 * a * a, 0.5 * b * b);
            let mut p = 0.0;
            let mut wk = (-x).exp();
            for k in 0..60 {
                // P(k+1, y) = Σ_{j>k} e^{-y} y^j / j!
                let mut t = (-y).exp();
                for j in 1..=k + 1 {
                    t *= y / j as f64;
                }
                let mut tail: f64 = 0.0;
                let mut j = k + 1;
                while t > 1e-40 * tail.max(1e-300) {
                    tail += t;
                    j += 1;
                    t *= y / j as f64;
                }
                p += wk * tail;
                wk *= x / (k + 1) as f64;
            }
            assert!(rel(marcum_p1(a, b), p) < 1e-14, "P1({a},{b})");
        }
    }

    #[test]
    fn marcum_monotone_in_both_arguments() {
        let bs: Vec<f64> = (0..200).map(|i| 0.05 * i as f64).collect();
        for a in [0.0, 0.5, 2.0, 6.0] {
            let mut prev = 1.0 + 1e-15;
            for &b in &bs {
                let q = marcum_q1(a, b);
                assert!(q <= prev, "Q1 not decreasing in b at a={a}, b={b}");
                prev = q;
            }
        }
        for b in [0.3, 2.0, 7.0] {
            let mut prev = 0.0;
            for i in 0..100 {
                let q = marcum_q1(0.1 * i as f64, b);
                assert!(q >= prev, "Q1 not increasing in a");
                prev = q;
            }
        }
    }

    #[test]
    fn marcum_q_plus_p_is_one() {
        for i in 0..40 {
            for j in 0..40 {
                let (a, b) = (0.37 * i as f64, 0.41 * j as f64);
                let (q, p) = marcum_q1_p1(a, b);
                assert!((q + p - 1.0).abs() < 2e-16, "Q+P at ({a},{b})");
            }
        }
    }

    #[test]
    fn marcum_derivatives_match_finite_differences() {
        for &(a, b) in &[
            (0.3f64, 1.2f64),
            (2.0, 1.5),
            (5.0, 6.0),
            (10.0, 10.5),
            (0.0, 2.0),
        ] {
            let ha = 1e-6 * a.max(1.0);
            let hb = 1e-6 * b;
            let fa = if a > 0.0 {
                (marcum_q1(a + ha, b) - marcum_q1(a - ha, b)) / (2.0 * ha)
            } else {
                0.0
            };
            let fb = (marcum_q1(a, b + hb) - marcum_q1(a, b - hb)) / (2.0 * hb);
            let qa = marcum_q1_t(Dual::var(a), Dual::cst(b)).eps;
            let qb = marcum_q1_t(Dual::cst(a), Dual::var(b)).eps;
            let pb = marcum_p1_t(Dual::cst(a), Dual::var(b)).eps;
            assert!((qa - fa).abs() < 1e-7 * (1.0 + fa.abs()), "dQ/da ({a},{b})");
            assert!((qb - fb).abs() < 1e-7 * (1.0 + fb.abs()), "dQ/db ({a},{b})");
            assert!((pb + qb).abs() < 1e-18, "dP/db = -dQ/db");
        }
        let g = bessel_i0e_t(Dual::var(3.0)).eps;
        let fd = (bessel_i0e(3.0 + 1e-6) - bessel_i0e(3.0 - 1e-6)) / 2e-6;
        assert!((g - fd).abs() < 1e-8);
        let g = bessel_i1e_t(Dual::var(30.0)).eps;
        let fd = (bessel_i1e(30.0 + 1e-5) - bessel_i1e(30.0 - 1e-5)) / 2e-5;
        assert!((g - fd).abs() < 1e-9);
    }

    #[test]
    fn marcum_large_arguments_consistent() {
        // Large z: the direct sum and the complement of the other sum must agree.
        for &(a, b) in &[(200.0, 201.0), (1000.0, 1000.5), (1500.0, 1490.0)] {
            let (q, p) = marcum_q1_p1(a, b);
            assert!(q > 0.0 && p > 0.0 && (q + p - 1.0).abs() < 1e-15);
        }
        // Q1(a, a + t) → Φc(t − 1/(2a))-like normal limit: check it is near erfc(t/√2)/2.
        let (q, _) = marcum_q1_p1(1000.0, 1001.0);
        assert!((q - 0.158_655).abs() < 2e-3, "Q1(1000, 1001) = {q}");
    }
}
