//! Branch-free natural logarithm and exponential for the hot loops of full-spectrum kernels.
//!
//! Both follow the Sun fdlibm algorithms (`e_log.c`, `e_exp.c`, public domain since 1993:
//! argument reduction to `[√½, √2)` resp. `|r| ≤ ½ln2`, then the minimax rational/polynomial
//! kernels with their published coefficients), written so that a loop over a slice compiles to
//! vector code: the reductions use integer bit operations and the "magic number" rounding
//! `(x + 1.5·2⁵²) − 1.5·2⁵²` instead of `round`/`as i64`, and there is no table. Error < 1 ulp
//! (fdlibm's bound), checked against `std` over many arguments in the tests.
//!
//! Each function is valid only on a stated domain and returns garbage outside it; callers test
//! the domain themselves (cheaply, after the vector loop) and redo those rare elements with
//! `f64::ln`/`f64::exp`. [`ln_in_domain`] and [`exp_in_domain`] are those tests.

/// `1.5·2⁵²`: adding and subtracting it rounds a double of magnitude < 2⁵¹ to an integer
/// (ties to even), and the integer then sits in the low mantissa bits.
const MAGIC: f64 = 6_755_399_441_055_744.0;

/// fdlibm constants, as its hex bit patterns (decimal in the comments).
const LN2_HI: f64 = f64::from_bits(0x3fe62e42fee00000); // 6.93147180369123816490e-01
const LN2_LO: f64 = f64::from_bits(0x3dea39ef35793c76); // 1.90821492927058770002e-10
const INV_LN2: f64 = std::f64::consts::LOG2_E;

const LG1: f64 = f64::from_bits(0x3fe5555555555593); // 6.666666666666735130e-01
const LG2: f64 = f64::from_bits(0x3fd999999997fa04); // 3.999999999940941908e-01
const LG3: f64 = f64::from_bits(0x3fd2492494229359); // 2.857142874366239149e-01
const LG4: f64 = f64::from_bits(0x3fcc71c51d8e78af); // 2.222219843214978396e-01
const LG5: f64 = f64::from_bits(0x3fc7466496cb03de); // 1.818357216161805012e-01
const LG6: f64 = f64::from_bits(0x3fc39a09d078c69f); // 1.531383769920937332e-01
const LG7: f64 = f64::from_bits(0x3fc2f112df3e5244); // 1.479819860511658591e-01

const P1: f64 = f64::from_bits(0x3fc555555555553e); // 1.66666666666666019037e-01
const P2: f64 = f64::from_bits(0xbf66c16c16bebd93); // -2.77777777770155933842e-03
const P3: f64 = f64::from_bits(0x3f11566aaf25de2c); // 6.61375632143793436117e-05
const P4: f64 = f64::from_bits(0xbebbbd41c5d26bf1); // -1.65339022054652515390e-06
const P5: f64 = f64::from_bits(0x3e66376972bea4d0); // 4.13813679705723846039e-08

/// Whether [`ln_fast`] is valid at `x`: positive, normal, finite.
#[inline]
pub fn ln_in_domain(x: f64) -> bool {
    (f64::MIN_POSITIVE..=f64::MAX).contains(&x)
}

/// Whether [`exp_fast`] is valid at `x`: `−708 ≤ x ≤ 709` (normal results, no overflow).
#[inline]
pub fn exp_in_domain(x: f64) -> bool {
    (-708.0..=709.0).contains(&x)
}

/// `ln x` for positive normal finite `x` (see [`ln_in_domain`]); error < 1 ulp.
///
/// ```
/// use cuticle_models::special::fastmath::ln_fast;
/// assert_eq!(ln_fast(1.0), 0.0);
/// assert!((ln_fast(10.0) - 10f64.ln()).abs() <= f64::EPSILON * 10f64.ln());
/// ```
#[inline(always)]
pub fn ln_fast(x: f64) -> f64 {
    let u = x.to_bits();
    // High word shifted so that the mantissa range [√½, √2) maps to one exponent.
    let hx = (u >> 32).wrapping_add(0x3ff0_0000 - 0x3fe6_a09e);
    let k = (hx >> 20).wrapping_sub(0x3ff); // exponent, two's complement in the low bits
    let hm = (hx & 0x000f_ffff) + 0x3fe6_a09e;
    let m = f64::from_bits((hm << 32) | (u & 0xffff_ffff));
    // k as f64 without an int→float conversion (none is vectorizable before AVX-512).
    let dk = f64::from_bits(MAGIC.to_bits().wrapping_add(k)) - MAGIC;
    let f = m - 1.0;
    let hfsq = 0.5 * f * f;
    let s = f / (2.0 + f);
    let z = s * s;
    let w = z * z;
    let t1 = w * (LG2 + w * (LG4 + w * LG6));
    let t2 = z * (LG1 + w * (LG3 + w * (LG5 + w * LG7)));
    let r = t2 + t1;
    s * (hfsq + r) + dk * LN2_LO - hfsq + f + dk * LN2_HI
}

/// `eˣ` for `−708 ≤ x ≤ 709` (see [`exp_in_domain`]); error < 1 ulp.
///
/// ```
/// use cuticle_models::special::fastmath::exp_fast;
/// assert_eq!(exp_fast(0.0), 1.0);
/// assert!((exp_fast(-3.5) - (-3.5f64).exp()).abs() <= f64::EPSILON * (-3.5f64).exp());
/// ```
#[inline(always)]
pub fn exp_fast(x: f64) -> f64 {
    let t = x * INV_LN2 + MAGIC;
    let kf = t - MAGIC;
    // 2^k from the integer in t's low mantissa bits.
    let scale = f64::from_bits(t.to_bits().wrapping_sub(MAGIC.to_bits()).wrapping_add(1023) << 52);
    let hi = x - kf * LN2_HI;
    let lo = kf * LN2_LO;
    let r = hi - lo;
    let rr = r * r;
    let c = r - rr * (P1 + rr * (P2 + rr * (P3 + rr * (P4 + rr * P5))));
    let y = 1.0 - ((lo - (r * c) / (2.0 - c)) - hi);
    y * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place between two finite doubles of one sign.
    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    struct Lcg(u64);
    impl Lcg {
        fn unit(&mut self) -> f64 {
            self.0 = self
                .0
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    #[test]
    fn ln_fast_within_one_ulp_of_std_over_the_domain() {
        let mut g = Lcg(11);
        let mut worst = 0;
        for _ in 0..400_000 {
            // Log-uniform over the whole normal range, plus the region near 1.
            let x = if g.unit() < 0.5 {
                (g.unit() * 1416.0 - 708.0).exp()
            } else {
                0.5 + 1.5 * g.unit()
            };
            let (a, b) = (ln_fast(x), x.ln());
            if b == 0.0 {
                assert_eq!(a, 0.0);
                continue;
            }
            worst = worst.max(ulps(a, b));
        }
        assert!(worst <= 1, "worst {worst} ulp");
        for x in [
            f64::MIN_POSITIVE,
            f64::MAX,
            1.0,
            2.0,
            0.5,
            std::f64::consts::SQRT_2,
        ] {
            assert!(ulps(ln_fast(x), x.ln()) <= 1, "x = {x}");
        }
    }

    #[test]
    fn exp_fast_within_one_ulp_of_std_over_the_domain() {
        let mut g = Lcg(12);
        let mut worst = 0;
        for _ in 0..400_000 {
            let x = if g.unit() < 0.5 {
                g.unit() * 1417.0 - 708.0
            } else {
                g.unit() * 2.0 - 1.0
            };
            worst = worst.max(ulps(exp_fast(x), x.exp()));
        }
        assert!(worst <= 1, "worst {worst} ulp");
        for x in [-708.0, 709.0, 0.0, -0.0, 1e-300, -1e-300, 0.5 * LN2_HI] {
            assert!(ulps(exp_fast(x), x.exp()) <= 1, "x = {x}");
        }
    }

    #[test]
    fn fastmath_domain_tests_reject_what_the_kernels_cannot_do() {
        for x in [0.0, -1.0, f64::INFINITY, f64::NAN, 1e-310] {
            assert!(!ln_in_domain(x), "{x}");
        }
        for x in [-709.0, 710.0, f64::NAN, f64::INFINITY] {
            assert!(!exp_in_domain(x), "{x}");
        }
        assert!(ln_in_domain(f64::MIN_POSITIVE) && exp_in_domain(-708.0));
    }
}
