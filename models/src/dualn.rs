//! `DualN<N>`: a forward-mode dual number carrying `N` directional derivatives at once.
//!
//! `x = re + Σ_k eps[k]·ε_k` with `ε_j ε_k = 0`. Evaluating a kernel generic over
//! [`Real`] on `DualN<N>` inputs seeded with unit vectors gives `N` columns of the exact
//! Jacobian in one pass: the value and every shared intermediate are computed once, where `N`
//! passes of the one-direction [`Dual`](crate::scalar::Dual) would recompute them `N` times.
//! The engine's PROSPECT-D inversion uses `N = 2` per band (the directions `K` and
//! `m = N − 1`); fits use [`Dual4`] through [`Model::eval_dual4`](crate::model::Model::eval_dual4)
//! (four Jacobian columns per pass).
//!
//! [`Real::eps`] returns one number for the whole derivative part: the L1 norm
//! `Σ|eps[k]|`. The kernels use `eps()` only to ask "is this a constant?" (`eps() == 0`
//! skips derivative work), and the norm is zero exactly when every component is, so those
//! branches behave as with [`Dual`](crate::scalar::Dual). It is not a derivative value; read
//! [`DualN::eps`] (the field) for those.

use crate::scalar::Real;
use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

/// Four directions: the width of [`Model::eval_dual4`](crate::model::Model::eval_dual4).
pub type Dual4 = DualN<4>;

/// A value with `N` directional derivatives (forward mode).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DualN<const N: usize> {
    /// Value.
    pub re: f64,
    /// Derivatives along the `N` seeded directions.
    pub eps: [f64; N],
}

impl<const N: usize> DualN<N> {
    /// A value with the given derivative vector.
    #[inline]
    pub const fn new(re: f64, eps: [f64; N]) -> Self {
        Self { re, eps }
    }

    /// The independent variable number `k` (derivative 1 along direction `k`, 0 elsewhere);
    /// `k ≥ N` gives a constant.
    #[inline]
    pub fn var(re: f64, k: usize) -> Self {
        let mut eps = [0.0; N];
        if let Some(e) = eps.get_mut(k) {
            *e = 1.0;
        }
        Self { re, eps }
    }
}

impl<const N: usize> Real for DualN<N> {
    #[inline]
    fn cst(x: f64) -> Self {
        Self::new(x, [0.0; N])
    }
    #[inline]
    fn re(self) -> f64 {
        self.re
    }
    /// The L1 norm of the derivative part: zero exactly when the value is a constant (see the
    /// module doc; not a derivative).
    #[inline]
    fn eps(self) -> f64 {
        self.eps.iter().map(|e| e.abs()).sum()
    }
    #[inline]
    fn lanes(self) -> Option<[f64; 5]> {
        if N > 4 {
            return None;
        }
        let mut l = [0.0; 5];
        l[0] = self.re;
        l[1..=N].copy_from_slice(&self.eps);
        Some(l)
    }
    #[inline]
    fn from_lanes(l: [f64; 5]) -> Option<Self> {
        if N > 4 {
            return None;
        }
        let mut eps = [0.0; N];
        eps.copy_from_slice(&l[1..=N]);
        Some(Self::new(l[0], eps))
    }
    #[inline]
    fn chain_lazy(self, f0: f64, df: impl FnOnce() -> f64) -> Self {
        // A constant skips g' (as `Dual::chain_lazy`); otherwise exactly `chain`.
        if self.eps.iter().all(|&e| e == 0.0) {
            Self::cst(f0)
        } else {
            self.chain(f0, df())
        }
    }
    #[inline]
    fn chain(self, f0: f64, df: f64) -> Self {
        // As `Dual::chain`: a zero derivative stays zero even where df is infinite.
        let mut eps = [0.0; N];
        for (o, &e) in eps.iter_mut().zip(&self.eps) {
            *o = if e == 0.0 { 0.0 } else { df * e };
        }
        Self::new(f0, eps)
    }
}

impl<const N: usize> Add for DualN<N> {
    type Output = Self;
    #[inline]
    fn add(self, o: Self) -> Self {
        let mut eps = self.eps;
        for (a, b) in eps.iter_mut().zip(&o.eps) {
            *a += b;
        }
        Self::new(self.re + o.re, eps)
    }
}
impl<const N: usize> Sub for DualN<N> {
    type Output = Self;
    #[inline]
    fn sub(self, o: Self) -> Self {
        let mut eps = self.eps;
        for (a, b) in eps.iter_mut().zip(&o.eps) {
            *a -= b;
        }
        Self::new(self.re - o.re, eps)
    }
}
impl<const N: usize> Mul for DualN<N> {
    type Output = Self;
    #[inline]
    fn mul(self, o: Self) -> Self {
        let mut eps = [0.0; N];
        for ((e, a), b) in eps.iter_mut().zip(&self.eps).zip(&o.eps) {
            *e = self.re * b + a * o.re;
        }
        Self::new(self.re * o.re, eps)
    }
}
impl<const N: usize> Div for DualN<N> {
    type Output = Self;
    #[inline]
    fn div(self, o: Self) -> Self {
        // The value as f64 division rounds it (see `Dual`'s division).
        let inv = 1.0 / o.re;
        let v = self.re / o.re;
        let mut eps = [0.0; N];
        for ((e, a), b) in eps.iter_mut().zip(&self.eps).zip(&o.eps) {
            *e = (a - v * b) * inv;
        }
        Self::new(v, eps)
    }
}
impl<const N: usize> Neg for DualN<N> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        let mut eps = self.eps;
        for e in eps.iter_mut() {
            *e = -*e;
        }
        Self::new(-self.re, eps)
    }
}
impl<const N: usize> Add<f64> for DualN<N> {
    type Output = Self;
    #[inline]
    fn add(self, o: f64) -> Self {
        Self::new(self.re + o, self.eps)
    }
}
impl<const N: usize> Sub<f64> for DualN<N> {
    type Output = Self;
    #[inline]
    fn sub(self, o: f64) -> Self {
        Self::new(self.re - o, self.eps)
    }
}
impl<const N: usize> Mul<f64> for DualN<N> {
    type Output = Self;
    #[inline]
    fn mul(self, o: f64) -> Self {
        let mut eps = self.eps;
        for e in eps.iter_mut() {
            *e *= o;
        }
        Self::new(self.re * o, eps)
    }
}
impl<const N: usize> Div<f64> for DualN<N> {
    type Output = Self;
    #[inline]
    fn div(self, o: f64) -> Self {
        let mut eps = self.eps;
        for e in eps.iter_mut() {
            *e /= o;
        }
        Self::new(self.re / o, eps)
    }
}
impl<const N: usize> AddAssign for DualN<N> {
    #[inline]
    fn add_assign(&mut self, o: Self) {
        *self = *self + o;
    }
}
impl<const N: usize> SubAssign for DualN<N> {
    #[inline]
    fn sub_assign(&mut self, o: Self) {
        *self = *self - o;
    }
}
impl<const N: usize> MulAssign for DualN<N> {
    #[inline]
    fn mul_assign(&mut self, o: Self) {
        *self = *self * o;
    }
}
impl<const N: usize> DivAssign for DualN<N> {
    #[inline]
    fn div_assign(&mut self, o: Self) {
        *self = *self / o;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scalar::Dual;

    /// A function of two variables exercising every operation and `chain`-based functions.
    fn g<T: Real>(x: T, y: T) -> T {
        let a = (x * y + x.sin() * 2.0 - y / 3.0) / (x.exp() + 1.0);
        let b = (x.sqrt() * y.ln()).atan() - (-x + 4.0).recip() * 0.5;
        let mut c = a * b;
        c += x;
        c -= y * 0.25;
        c *= x + y;
        c /= y.powi(3) + 1.0;
        c
    }

    #[test]
    fn dualn_matches_two_dual_passes() {
        for &(x, y) in &[(0.3, 1.7), (1.2, 0.4), (2.5, 3.1)] {
            let d2 = g(DualN::<2>::var(x, 0), DualN::<2>::var(y, 1));
            let dx = g(Dual::var(x), Dual::new(y, 0.0));
            let dy = g(Dual::new(x, 0.0), Dual::var(y));
            assert_eq!(d2.re, dx.re);
            assert!((d2.eps[0] - dx.eps).abs() <= 1e-15 * dx.eps.abs().max(1.0));
            assert!((d2.eps[1] - dy.eps).abs() <= 1e-15 * dy.eps.abs().max(1.0));
        }
    }

    #[test]
    fn dualn_constant_has_zero_eps_and_chain_keeps_it() {
        let c = DualN::<3>::cst(0.0);
        assert_eq!(c.eps(), 0.0);
        // sqrt'(0) = ∞, but a constant keeps derivative 0, not NaN.
        assert_eq!(c.sqrt().eps, [0.0; 3]);
        let v = DualN::<3>::var(2.0, 1);
        assert_eq!(v.eps(), 1.0);
        assert_eq!(DualN::<3>::var(2.0, 7).eps(), 0.0);
    }
}
