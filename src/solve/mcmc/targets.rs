//! Target densities with known answers, for the sampler tests, `cuticle validate mcmc`
//! ([`super::validate_mcmc`]) and the emcee cross-checks (`validation/crosscheck/`).
//!
//! - [`correlated_gaussian`]: d-dimensional normal, covariance eigenvalues log-spaced from 1 to
//!   `cond`, rotated by a seeded random orthogonal matrix (the "10-D, condition number 10³"
//!   target of issue 4);
//! - [`std_normal`]; [`Rosenbrock`] (emcee's); [`Bimodal`] (mixture with known weights, as a
//!   [`LogPosterior`] for tempering); [`GaussEvidence`] (analytic log evidence);
//! - [`ball`]: seeded initial walkers.
//!
//! Everything is seeded through the samplers' own counter-based generator, so the same
//! `(d, cond, seed)` gives the same matrices on every machine.

use super::rng::StreamRng;
use super::{Draws, LogDensity, LogPosterior};

/// Multivariate normal `N(mean, Σ)` through its precision matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct Gaussian {
    /// Mean.
    pub mean: Vec<f64>,
    /// Precision matrix Σ⁻¹, row-major d × d.
    pub prec: Vec<f64>,
    /// Covariance Σ, row-major d × d (may be empty when only the precision is known).
    pub cov: Vec<f64>,
}

impl LogDensity for Gaussian {
    fn dim(&self) -> usize {
        self.mean.len()
    }
    fn log_density(&self, x: &[f64]) -> f64 {
        // −½ δᵀPδ with δ = x − μ. Dimensions up to 16 take a path compiled for their size
        // (fixed-length loops that the compiler unrolls and vectorizes: the cross-check's
        // 10-D target is ~2× cheaper than through runtime-length slices).
        macro_rules! fixed {
            ($($n:literal)*) => {
                match self.mean.len() {
                    $($n => return quad_fixed::<$n>(&self.prec, &self.mean, x),)*
                    _ => {}
                }
            };
        }
        fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
        let d = self.mean.len();
        let dx: Vec<f64> = x.iter().zip(&self.mean).map(|(xi, mi)| xi - mi).collect();
        let mut q = 0.0;
        for (row, di) in self.prec.chunks_exact(d).zip(dx.iter()) {
            let s: f64 = row.iter().zip(dx.iter()).map(|(p, v)| p * v).sum();
            q += di * s;
        }
        -0.5 * q
    }
}

/// `−½ δᵀPδ` for an `N`-dimensional target: `s = P δ` accumulated column by column (P is
/// symmetric: row j is column j), then `δ·s`.
#[inline]
fn quad_fixed<const N: usize>(prec: &[f64], mean: &[f64], x: &[f64]) -> f64 {
    let (Some(prec), Some(mean), Some(x)) = (
        prec.get(..N * N),
        mean.get(..N).and_then(|m| <&[f64; N]>::try_from(m).ok()),
        x.get(..N).and_then(|v| <&[f64; N]>::try_from(v).ok()),
    ) else {
        return f64::NAN;
    };
    let mut dx = [0.0; N];
    for k in 0..N {
        dx[k] = x[k] - mean[k];
    }
    let mut s = [0.0; N];
    for (j, row) in prec.chunks_exact(N).enumerate() {
        let row: &[f64; N] = row.try_into().expect("chunks of N");
        for k in 0..N {
            s[k] += row[k] * dx[j];
        }
    }
    let mut q = 0.0;
    for k in 0..N {
        q += s[k] * dx[k];
    }
    -0.5 * q
}

/// A `d`-dimensional normal with covariance eigenvalues log-spaced from 1 to `cond`, rotated by
/// a seeded random orthogonal matrix, and mean `(0.5, 1.0, 1.5, …)`.
pub fn correlated_gaussian(d: usize, cond: f64, seed: u64) -> Gaussian {
    use nalgebra::{DMatrix, DVector};
    let mut r = StreamRng::new(&[seed, 0xC0]);
    let a = DMatrix::from_fn(d, d, |_, _| r.normal());
    let q = a.qr().q();
    let lam = DVector::from_iterator(d, (0..d).map(|i| cond.powf(i as f64 / (d as f64 - 1.0))));
    let cov = &q * DMatrix::from_diagonal(&lam) * q.transpose();
    let prec = &q * DMatrix::from_diagonal(&lam.map(|l| 1.0 / l)) * q.transpose();
    Gaussian {
        mean: (0..d).map(|i| 0.5 * (i as f64 + 1.0)).collect(),
        prec: prec.transpose().as_slice().to_vec(),
        cov: cov.transpose().as_slice().to_vec(),
    }
}

/// Standard normal in `d` dimensions.
pub fn std_normal(d: usize) -> Gaussian {
    let mut eye = vec![0.0; d * d];
    for i in 0..d {
        eye[i * d + i] = 1.0;
    }
    Gaussian {
        mean: vec![0.0; d],
        prec: eye.clone(),
        cov: eye,
    }
}

/// `n` walkers in a Gaussian ball of per-parameter radius `scale` around `center`.
pub fn ball(center: &[f64], scale: &[f64], n: usize, seed: u64) -> Vec<Vec<f64>> {
    let mut r = StreamRng::new(&[seed, 0xBA11]);
    (0..n)
        .map(|_| {
            center
                .iter()
                .zip(scale)
                .map(|(c, s)| c + s * r.normal())
                .collect()
        })
        .collect()
}

/// emcee's Rosenbrock density `−(100 (x₂ − x₁²)² + (1 − x₁)²)/20`. Integrating x₂ first:
/// x₁ ~ N(1, 10) and x₂ | x₁ ~ N(x₁², 0.1), so E x₁ = 1, Var x₁ = 10, E x₂ = 11,
/// Var x₂ = 0.1 + Var(x₁²) = 240.1 (x₁² = 1 + 2√10 Z + 10 Z²: 40 + 200).
#[derive(Clone, Copy, Debug, Default)]
pub struct Rosenbrock;
impl LogDensity for Rosenbrock {
    fn dim(&self) -> usize {
        2
    }
    fn log_density(&self, x: &[f64]) -> f64 {
        let a = x[1] - x[0] * x[0];
        let b = 1.0 - x[0];
        -(100.0 * a * a + b * b) / 20.0
    }
}

/// Two-component Gaussian mixture likelihood `(2/3) N(−c·1, I) + (1/3) N(c·1, I)` with a
/// uniform prior on `[−10, 10]^d`.
#[derive(Clone, Copy, Debug)]
pub struct Bimodal {
    /// Dimension.
    pub d: usize,
    /// Mode offset: modes at ∓c·(1, …, 1).
    pub c: f64,
}

impl Bimodal {
    /// Weight of the first (negative) mode.
    pub const W1: f64 = 2.0 / 3.0;
    /// Fraction of draws in the first (negative) mode, by the side of the hyperplane Σx = 0.
    pub fn weight_of_first(draws: &Draws) -> f64 {
        let n = draws.n_rows() * draws.n_cols();
        let mut k = 0;
        for r in 0..draws.n_rows() {
            for c in 0..draws.n_cols() {
                if draws.get(r, c).iter().sum::<f64>() < 0.0 {
                    k += 1;
                }
            }
        }
        k as f64 / n as f64
    }
    /// `n` seeded draws from the uniform prior.
    pub fn prior_draws(&self, n: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut r = StreamRng::new(&[seed, 0x9219]);
        (0..n)
            .map(|_| (0..self.d).map(|_| -10.0 + 20.0 * r.uniform()).collect())
            .collect()
    }
}

impl LogPosterior for Bimodal {
    fn dim(&self) -> usize {
        self.d
    }
    fn log_prior(&self, x: &[f64]) -> f64 {
        if x.iter().all(|v| v.abs() <= 10.0) {
            -(self.d as f64) * 20f64.ln()
        } else {
            f64::NEG_INFINITY
        }
    }
    fn log_likelihood(&self, x: &[f64]) -> f64 {
        let (mut a, mut b) = (0.0, 0.0);
        for &v in x {
            a += (v + self.c) * (v + self.c);
            b += (v - self.c) * (v - self.c);
        }
        let la = Self::W1.ln() - 0.5 * a;
        let lb = (1.0 - Self::W1).ln() - 0.5 * b;
        let m = la.max(lb);
        m + ((la - m).exp() + (lb - m).exp()).ln()
            - 0.5 * self.d as f64 * (2.0 * std::f64::consts::PI).ln()
    }
}

/// Gaussian likelihood `N(x; mu, σ² I)` (normalised in x) with either a uniform prior on
/// `[−b, b]^d` or a Gaussian prior `N(0, s² I)`.
#[derive(Clone, Debug)]
pub struct GaussEvidence {
    /// Likelihood centre.
    pub mu: Vec<f64>,
    /// Likelihood standard deviation (isotropic).
    pub sigma: f64,
    /// The prior.
    pub prior: EvidencePrior,
}

/// Prior of [`GaussEvidence`].
#[derive(Clone, Copy, Debug)]
pub enum EvidencePrior {
    /// Uniform on [−b, b]^d.
    Uniform(f64),
    /// N(0, s² I).
    Normal(f64),
}

impl GaussEvidence {
    /// Analytic ln Z.
    pub fn log_z(&self) -> f64 {
        let d = self.mu.len() as f64;
        match self.prior {
            // ∫ N(x; μ, σ²) / (2b) dx over the box = Π [Φ((b−μ)/σ) − Φ((−b−μ)/σ)] / (2b); the
            // bracket is 1 − O(1e−20) here, so ln Z = −d ln(2b).
            EvidencePrior::Uniform(b) => -d * (2.0 * b).ln(),
            // ∫ N(x; 0, s²) N(μ; x, σ²) dx = N(μ; 0, s² + σ²).
            EvidencePrior::Normal(s) => {
                let v = s * s + self.sigma * self.sigma;
                -0.5 * d * (2.0 * std::f64::consts::PI * v).ln()
                    - self.mu.iter().map(|m| m * m).sum::<f64>() / (2.0 * v)
            }
        }
    }
    /// `n` seeded draws from the prior.
    pub fn prior_draws(&self, n: usize, seed: u64) -> Vec<Vec<f64>> {
        let mut r = StreamRng::new(&[seed, 0xE71]);
        let d = self.mu.len();
        (0..n)
            .map(|_| {
                (0..d)
                    .map(|_| match self.prior {
                        EvidencePrior::Uniform(b) => -b + 2.0 * b * r.uniform(),
                        EvidencePrior::Normal(s) => s * r.normal(),
                    })
                    .collect()
            })
            .collect()
    }
}

impl LogPosterior for GaussEvidence {
    fn dim(&self) -> usize {
        self.mu.len()
    }
    fn log_prior(&self, x: &[f64]) -> f64 {
        let d = x.len() as f64;
        match self.prior {
            EvidencePrior::Uniform(b) => {
                if x.iter().all(|v| v.abs() <= b) {
                    -d * (2.0 * b).ln()
                } else {
                    f64::NEG_INFINITY
                }
            }
            EvidencePrior::Normal(s) => {
                -0.5 * d * (2.0 * std::f64::consts::PI * s * s).ln()
                    - x.iter().map(|v| v * v).sum::<f64>() / (2.0 * s * s)
            }
        }
    }
    fn log_likelihood(&self, x: &[f64]) -> f64 {
        let d = x.len() as f64;
        let q: f64 = x.iter().zip(&self.mu).map(|(a, m)| (a - m) * (a - m)).sum();
        -0.5 * d * (2.0 * std::f64::consts::PI * self.sigma * self.sigma).ln()
            - q / (2.0 * self.sigma * self.sigma)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The size-specialised path and the general one give −½ δᵀPδ (direct double sum), for
    /// sizes on both sides of the specialisation limit.
    #[test]
    fn gaussian_log_density_matches_the_quadratic_form() {
        for d in [1usize, 3, 10, 16, 17, 24] {
            let t = correlated_gaussian(d.max(2), 50.0, 3);
            let t = if d == 1 {
                Gaussian {
                    mean: vec![0.5],
                    prec: vec![2.0],
                    cov: vec![0.5],
                }
            } else {
                t
            };
            let n = t.mean.len();
            let x: Vec<f64> = (0..n).map(|k| 0.3 * k as f64 - 1.1).collect();
            let mut q = 0.0;
            for a in 0..n {
                for b in 0..n {
                    q += (x[a] - t.mean[a]) * t.prec[a * n + b] * (x[b] - t.mean[b]);
                }
            }
            let got = t.log_density(&x);
            assert!(
                (got + 0.5 * q).abs() <= 1e-12 * q.abs().max(1.0),
                "d = {n}: {got} vs {}",
                -0.5 * q
            );
        }
    }
}
