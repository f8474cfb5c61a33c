//! The scalar type every kernel is written over.
//!
//! Each physics function is written once, generic over [`Real`], and instantiated with
//! `f64` (values) and [`Dual`] (a forward-mode dual number: value plus one directional
//! derivative). Evaluating a kernel on `Dual` inputs whose `eps` is 1 for parameter *j* and
//! 0 elsewhere gives column *j* of the exact Jacobian (Ceres "Jets", num-dual). Special
//! functions without a generic form (E1, Marcum Q, Bessel I) go through [`Real::chain`],
//! which applies a hand-written derivative.
//!
//! Comparisons and branches use the real part ([`Real::re`]); derivatives of a branch are the
//! derivatives of the branch taken, as for any piecewise function.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real scalar: `f64` or a dual number.
pub trait Real:
    Copy
    + Debug
    + Send
    + Sync
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + Add<f64, Output = Self>
    + Sub<f64, Output = Self>
    + Mul<f64, Output = Self>
    + Div<f64, Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
{
    /// A constant (derivative 0).
    fn cst(x: f64) -> Self;
    /// The value (real part).
    fn re(self) -> f64;
    /// The derivative part (0 for `f64`).
    fn eps(self) -> f64;
    /// `g(self)` for a function `g` with `g(re) = f0` and `g'(re) = df` (chain rule).
    fn chain(self, f0: f64, df: f64) -> Self;
    /// [`Real::chain`] with the derivative computed only when the scalar carries one (so an
    /// `f64` pass skips a costly `g'`, e.g. the I₁ Bessel function behind d(e^{−x}I₀)/dx).
    #[inline]
    fn chain_lazy(self, f0: f64, df: impl FnOnce() -> f64) -> Self {
        self.chain(f0, df())
    }
    /// The value and up to four derivative lanes `[re, ε₁, …, ε₄]` (unused lanes 0), for
    /// memo keys: `Some` for scalars they describe completely (`f64`, [`Dual`],
    /// [`DualN`](crate::dualn::DualN) with N ≤ 4), so a memoised result is rebuilt exactly by
    /// [`Real::from_lanes`]. `None` (the default) for any other scalar.
    fn lanes(self) -> Option<[f64; 5]> {
        None
    }
    /// The scalar of [`Real::lanes`] `l` (lanes beyond the scalar's width are ignored: they
    /// are 0 for lanes it produced); `None` where [`Real::lanes`] is `None`.
    fn from_lanes(l: [f64; 5]) -> Option<Self> {
        let _ = l;
        None
    }

    /// Square root.
    fn sqrt(self) -> Self {
        let s = self.re().sqrt();
        self.chain_lazy(s, || 0.5 / s)
    }
    /// Exponential.
    fn exp(self) -> Self {
        let e = self.re().exp();
        self.chain(e, e)
    }
    /// Natural logarithm.
    fn ln(self) -> Self {
        let x = self.re();
        self.chain_lazy(x.ln(), || 1.0 / x)
    }
    /// Sine (radians).
    fn sin(self) -> Self {
        let x = self.re();
        // Not lazy: sin and cos of one angle are computed together (one sincos), and kernels
        // ask for both.
        self.chain(x.sin(), x.cos())
    }
    /// Cosine (radians).
    fn cos(self) -> Self {
        let x = self.re();
        self.chain(x.cos(), -x.sin())
    }
    /// Tangent (radians).
    fn tan(self) -> Self {
        let t = self.re().tan();
        self.chain_lazy(t, || 1.0 + t * t)
    }
    /// Arc sine.
    fn asin(self) -> Self {
        let x = self.re();
        self.chain_lazy(x.asin(), || 1.0 / (1.0 - x * x).sqrt())
    }
    /// Arc cosine.
    fn acos(self) -> Self {
        let x = self.re();
        self.chain_lazy(x.acos(), || -1.0 / (1.0 - x * x).sqrt())
    }
    /// Arc tangent.
    fn atan(self) -> Self {
        let x = self.re();
        self.chain_lazy(x.atan(), || 1.0 / (1.0 + x * x))
    }
    /// `self^n`, integer power.
    fn powi(self, n: i32) -> Self {
        let x = self.re();
        let d = if n == 0 {
            0.0
        } else {
            n as f64 * x.powi(n - 1)
        };
        self.chain(x.powi(n), d)
    }
    /// `self^p`, real constant power.
    fn powf(self, p: f64) -> Self {
        let x = self.re();
        self.chain_lazy(x.powf(p), || p * x.powf(p - 1.0))
    }
    /// `self^p`, both varying: exp(p ln self).
    fn powr(self, p: Self) -> Self {
        (p * self.ln()).exp()
    }
    /// Absolute value.
    fn abs(self) -> Self {
        if self.re() < 0.0 {
            -self
        } else {
            self
        }
    }
    /// Square.
    fn sq(self) -> Self {
        self * self
    }
    /// The smaller of two values (by real part; ties keep `self`).
    fn min_r(self, o: Self) -> Self {
        if o.re() < self.re() {
            o
        } else {
            self
        }
    }
    /// The larger of two values (by real part; ties keep `self`).
    fn max_r(self, o: Self) -> Self {
        if o.re() > self.re() {
            o
        } else {
            self
        }
    }
    /// `1/self`.
    fn recip(self) -> Self {
        Self::cst(1.0) / self
    }
}

impl Real for f64 {
    #[inline]
    fn cst(x: f64) -> Self {
        x
    }
    #[inline]
    fn re(self) -> f64 {
        self
    }
    #[inline]
    fn eps(self) -> f64 {
        0.0
    }
    #[inline]
    fn chain(self, f0: f64, _df: f64) -> Self {
        f0
    }
    #[inline]
    fn chain_lazy(self, f0: f64, _df: impl FnOnce() -> f64) -> Self {
        f0
    }
    #[inline]
    fn lanes(self) -> Option<[f64; 5]> {
        Some([self, 0.0, 0.0, 0.0, 0.0])
    }
    #[inline]
    fn from_lanes(l: [f64; 5]) -> Option<Self> {
        Some(l[0])
    }
    #[inline]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline]
    fn exp(self) -> Self {
        f64::exp(self)
    }
    #[inline]
    fn ln(self) -> Self {
        f64::ln(self)
    }
    #[inline]
    fn sin(self) -> Self {
        f64::sin(self)
    }
    #[inline]
    fn cos(self) -> Self {
        f64::cos(self)
    }
    #[inline]
    fn tan(self) -> Self {
        f64::tan(self)
    }
    #[inline]
    fn asin(self) -> Self {
        f64::asin(self)
    }
    #[inline]
    fn acos(self) -> Self {
        f64::acos(self)
    }
    #[inline]
    fn atan(self) -> Self {
        f64::atan(self)
    }
    #[inline]
    fn powi(self, n: i32) -> Self {
        f64::powi(self, n)
    }
    #[inline]
    fn powf(self, p: f64) -> Self {
        f64::powf(self, p)
    }
    #[inline]
    fn powr(self, p: Self) -> Self {
        f64::powf(self, p)
    }
    #[inline]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline]
    fn recip(self) -> Self {
        1.0 / self
    }
}

/// Forward-mode dual number `re + eps·ε` with ε² = 0: a value and one directional derivative.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct Dual {
    /// Value.
    pub re: f64,
    /// Derivative along the seeded direction.
    pub eps: f64,
}

impl Dual {
    /// A dual number from its parts.
    #[inline]
    pub const fn new(re: f64, eps: f64) -> Self {
        Self { re, eps }
    }
    /// The independent variable `x` (seed derivative 1).
    #[inline]
    pub const fn var(x: f64) -> Self {
        Self { re: x, eps: 1.0 }
    }
}

impl Real for Dual {
    #[inline]
    fn cst(x: f64) -> Self {
        Dual::new(x, 0.0)
    }
    #[inline]
    fn re(self) -> f64 {
        self.re
    }
    #[inline]
    fn eps(self) -> f64 {
        self.eps
    }
    #[inline]
    fn chain(self, f0: f64, df: f64) -> Self {
        // Avoid 0·∞ = NaN when the derivative part is exactly zero (constant inputs).
        let e = if self.eps == 0.0 { 0.0 } else { df * self.eps };
        Dual::new(f0, e)
    }
    #[inline]
    fn chain_lazy(self, f0: f64, df: impl FnOnce() -> f64) -> Self {
        // A constant (a geometry angle in a parameter pass) skips g' (e.g. the cosine of a
        // sine); the result is the same as `chain`'s, derivative exactly 0.
        if self.eps == 0.0 {
            Dual::new(f0, 0.0)
        } else {
            Dual::new(f0, df() * self.eps)
        }
    }
    #[inline]
    fn lanes(self) -> Option<[f64; 5]> {
        Some([self.re, self.eps, 0.0, 0.0, 0.0])
    }
    #[inline]
    fn from_lanes(l: [f64; 5]) -> Option<Self> {
        Some(Dual::new(l[0], l[1]))
    }
}

impl Add for Dual {
    type Output = Dual;
    #[inline]
    fn add(self, o: Dual) -> Dual {
        Dual::new(self.re + o.re, self.eps + o.eps)
    }
}
impl Sub for Dual {
    type Output = Dual;
    #[inline]
    fn sub(self, o: Dual) -> Dual {
        Dual::new(self.re - o.re, self.eps - o.eps)
    }
}
impl Mul for Dual {
    type Output = Dual;
    #[inline]
    fn mul(self, o: Dual) -> Dual {
        Dual::new(self.re * o.re, self.re * o.eps + self.eps * o.re)
    }
}
impl Div for Dual {
    type Output = Dual;
    #[inline]
    fn div(self, o: Dual) -> Dual {
        // The value as f64 division rounds it (not re·(1/o.re)): a dual pass's values are
        // those of the f64 pass, bit for bit.
        let inv = 1.0 / o.re;
        let v = self.re / o.re;
        Dual::new(v, (self.eps - v * o.eps) * inv)
    }
}
impl Neg for Dual {
    type Output = Dual;
    #[inline]
    fn neg(self) -> Dual {
        Dual::new(-self.re, -self.eps)
    }
}
impl Add<f64> for Dual {
    type Output = Dual;
    #[inline]
    fn add(self, o: f64) -> Dual {
        Dual::new(self.re + o, self.eps)
    }
}
impl Sub<f64> for Dual {
    type Output = Dual;
    #[inline]
    fn sub(self, o: f64) -> Dual {
        Dual::new(self.re - o, self.eps)
    }
}
impl Mul<f64> for Dual {
    type Output = Dual;
    #[inline]
    fn mul(self, o: f64) -> Dual {
        Dual::new(self.re * o, self.eps * o)
    }
}
impl Div<f64> for Dual {
    type Output = Dual;
    #[inline]
    fn div(self, o: f64) -> Dual {
        Dual::new(self.re / o, self.eps / o)
    }
}
impl AddAssign for Dual {
    #[inline]
    fn add_assign(&mut self, o: Dual) {
        *self = *self + o;
    }
}
impl SubAssign for Dual {
    #[inline]
    fn sub_assign(&mut self, o: Dual) {
        *self = *self - o;
    }
}
impl MulAssign for Dual {
    #[inline]
    fn mul_assign(&mut self, o: Dual) {
        *self = *self * o;
    }
}
impl DivAssign for Dual {
    #[inline]
    fn div_assign(&mut self, o: Dual) {
        *self = *self / o;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fd(f: impl Fn(f64) -> f64, x: f64) -> f64 {
        let h = 1e-6 * x.abs().max(1.0);
        (f(x + h) - f(x - h)) / (2.0 * h)
    }

    #[test]
    fn dual_derivatives_match_finite_differences() {
        let x = 0.37;
        let g = |t: Dual| {
            (t.sin() * t.exp() + t.sqrt().ln() - t.powi(3) / t.cos()).atan()
                + t.acos()
                + t.powf(1.7)
        };
        let h = |t: f64| {
            (t.sin() * t.exp() + t.sqrt().ln() - t.powi(3) / t.cos()).atan()
                + t.acos()
                + t.powf(1.7)
        };
        let d = g(Dual::var(x));
        assert!((d.re - h(x)).abs() < 1e-15);
        assert!((d.eps - fd(h, x)).abs() < 1e-8, "{} vs {}", d.eps, fd(h, x));
    }

    #[test]
    fn dual_chain_constant_has_zero_derivative() {
        let c = Dual::cst(0.0);
        // sqrt'(0) = inf, but a constant input must keep derivative 0, not NaN.
        assert_eq!(c.sqrt().eps, 0.0);
    }
}
