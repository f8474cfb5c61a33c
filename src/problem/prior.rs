//! Priors on single parameters, with validated constructors (statrs style: the value cannot be
//! built invalid, so nothing downstream re-checks it).
//!
//! | prior | density p(x) | support | least-squares row r(x), ½r² = −ln p + const |
//! | --- | --- | --- | --- |
//! | `normal(μ, σ)` | φ((x−μ)/σ)/σ | ℝ | (x − μ)/σ (Ceres `NormalPrior`) |
//! | `truncated_normal(μ, σ, a, b)` | φ((x−μ)/σ)/(σ Z), Z = Φ(b′) − Φ(a′) | [a, b] | (x − μ)/σ |
//! | `log_normal(μ, σ)` (of ln x) | φ((ln x − μ)/σ)/(σ x) | (0, ∞) | (ln x − μ)/σ + σ |
//! | `half_cauchy(γ)` | 2/(πγ(1 + (x/γ)²)) | [0, ∞) | sign(x)·√(2 ln(1 + (x/γ)²)) |
//! | `uniform(a, b)` | 1/(b − a) | [a, b] | none (bounds only) |
//!
//! The log-normal row follows from `ln p = −½z² − ln x + c` with `ln x = μ + σz`:
//! `½z² + σz = ½(z + σ)² − ½σ²`, so −ln p is exactly one square plus a constant, and its
//! minimum is the mode `exp(μ − σ²)`. The half-Cauchy's −ln p = ln(1 + (x/γ)²) + c is
//! non-negative, so its square root is a smooth row (≈ √2·x/γ near 0). Every prior therefore
//! enters the least-squares view of the objective exactly, up to a constant, and the LM finds
//! the maximum a posteriori point.
//!
//! When a parameter's box bounds cut a prior's support, the prior is truncated to the box and
//! renormalised with [`Prior::ln_mass`], so the log prior stays a normalised density (needed by
//! the evidence of [`crate::solve::mcmc::ParallelTempering`]).

use serde::Serialize;

/// Why a prior could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum PriorError {
    /// A location or bound that is NaN (or an infinite location).
    #[error("prior {prior}: `{name}` = {value} must be finite")]
    NotFinite {
        /// Prior family.
        prior: &'static str,
        /// Argument name.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// A scale that is not positive and finite.
    #[error("prior {prior}: `{name}` = {value} must be positive and finite")]
    NotPositive {
        /// Prior family.
        prior: &'static str,
        /// Argument name.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// `lower ≥ upper` (or a NaN bound).
    #[error("prior {prior}: lower {lower} must be < upper {upper}")]
    EmptyInterval {
        /// Prior family.
        prior: &'static str,
        /// Lower end.
        lower: f64,
        /// Upper end.
        upper: f64,
    },
    /// A truncation interval carrying no probability mass in double precision.
    #[error(
        "prior {prior}: the interval [{lower}, {upper}] holds no probability mass of \
         N({mean}, {sd}²) in double precision; move the interval or widen the normal"
    )]
    NoMass {
        /// Prior family.
        prior: &'static str,
        /// Mean of the underlying normal.
        mean: f64,
        /// Its standard deviation.
        sd: f64,
        /// Lower end.
        lower: f64,
        /// Upper end.
        upper: f64,
    },
}

/// The prior families (read-only view; build with the [`Prior`] constructors).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[non_exhaustive]
pub enum PriorKind {
    /// Normal N(mean, sd²).
    Normal {
        /// Mean.
        mean: f64,
        /// Standard deviation (> 0).
        sd: f64,
    },
    /// Log-normal: ln x ~ N(mu, sigma²).
    LogNormal {
        /// Mean of ln x.
        mu: f64,
        /// Standard deviation of ln x (> 0).
        sigma: f64,
    },
    /// Uniform on [lower, upper].
    Uniform {
        /// Lower end (finite).
        lower: f64,
        /// Upper end (finite, > lower).
        upper: f64,
    },
    /// Half-Cauchy on [0, ∞) with scale γ.
    HalfCauchy {
        /// Scale γ (> 0).
        scale: f64,
    },
    /// Normal N(mean, sd²) truncated to [lower, upper] (either end may be infinite).
    TruncatedNormal {
        /// Mean of the untruncated normal.
        mean: f64,
        /// Its standard deviation (> 0).
        sd: f64,
        /// Lower end.
        lower: f64,
        /// Upper end.
        upper: f64,
    },
}

/// A validated prior on one parameter.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Prior {
    kind: PriorKind,
    /// ln of the normalising mass of a truncated normal (0 otherwise).
    #[serde(skip)]
    ln_z: f64,
}

const LN_SQRT_2PI: f64 = 0.918_938_533_204_672_8;

fn finite(prior: &'static str, name: &'static str, v: f64) -> Result<f64, PriorError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(PriorError::NotFinite {
            prior,
            name,
            value: v,
        })
    }
}

fn positive(prior: &'static str, name: &'static str, v: f64) -> Result<f64, PriorError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(PriorError::NotPositive {
            prior,
            name,
            value: v,
        })
    }
}

/// Complementary error function, fractional error < 1.2e-7 everywhere (Numerical Recipes
/// `erfcc`, Chebyshev fit), accurate in the far tail where `1 − erf` would cancel.
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let r = t
        * (-z * z - 1.265_512_23
            + t * (1.000_023_68
                + t * (0.374_091_96
                    + t * (0.096_784_18
                        + t * (-0.186_288_06
                            + t * (0.278_868_07
                                + t * (-1.135_203_98
                                    + t * (1.488_515_87
                                        + t * (-0.822_152_23 + t * 0.170_872_77)))))))))
            .exp();
    if x >= 0.0 {
        r
    } else {
        2.0 - r
    }
}

/// Upper tail of the standard normal, `1 − Φ(x)`.
fn norm_sf(x: f64) -> f64 {
    if x == f64::INFINITY {
        0.0
    } else if x == f64::NEG_INFINITY {
        1.0
    } else {
        0.5 * erfc(x / std::f64::consts::SQRT_2)
    }
}

/// Standard normal mass of `[a, b]`, computed from the tail nearest the interval (no
/// cancellation when both ends lie far out in one tail).
fn norm_mass(a: f64, b: f64) -> f64 {
    if a >= 0.0 {
        norm_sf(a) - norm_sf(b)
    } else if b <= 0.0 {
        norm_sf(-b) - norm_sf(-a)
    } else {
        1.0 - norm_sf(b) - norm_sf(-a)
    }
}

impl Prior {
    /// Normal prior N(mean, sd²).
    ///
    /// # Errors
    /// Non-finite mean; sd not positive and finite.
    pub fn normal(mean: f64, sd: f64) -> Result<Prior, PriorError> {
        Ok(Prior {
            kind: PriorKind::Normal {
                mean: finite("normal", "mean", mean)?,
                sd: positive("normal", "sd", sd)?,
            },
            ln_z: 0.0,
        })
    }

    /// Log-normal prior: ln x ~ N(mu, sigma²) (mode `exp(mu − sigma²)`, median `exp(mu)`).
    ///
    /// # Errors
    /// Non-finite mu; sigma not positive and finite.
    pub fn log_normal(mu: f64, sigma: f64) -> Result<Prior, PriorError> {
        Ok(Prior {
            kind: PriorKind::LogNormal {
                mu: finite("log_normal", "mu", mu)?,
                sigma: positive("log_normal", "sigma", sigma)?,
            },
            ln_z: 0.0,
        })
    }

    /// Uniform prior on `[lower, upper]`.
    ///
    /// # Errors
    /// A non-finite end, or `lower ≥ upper`.
    pub fn uniform(lower: f64, upper: f64) -> Result<Prior, PriorError> {
        finite("uniform", "lower", lower)?;
        finite("uniform", "upper", upper)?;
        if lower >= upper {
            return Err(PriorError::EmptyInterval {
                prior: "uniform",
                lower,
                upper,
            });
        }
        Ok(Prior {
            kind: PriorKind::Uniform { lower, upper },
            ln_z: 0.0,
        })
    }

    /// Half-Cauchy prior on `[0, ∞)` with scale γ (Gelman 2006's default for scale parameters).
    ///
    /// # Errors
    /// γ not positive and finite.
    pub fn half_cauchy(scale: f64) -> Result<Prior, PriorError> {
        Ok(Prior {
            kind: PriorKind::HalfCauchy {
                scale: positive("half_cauchy", "scale", scale)?,
            },
            ln_z: 0.0,
        })
    }

    /// Normal N(mean, sd²) truncated to `[lower, upper]` (`±∞` allowed for one-sided).
    ///
    /// # Errors
    /// Non-finite mean, sd not positive, NaN or empty interval, or an interval with no mass
    /// in double precision.
    pub fn truncated_normal(
        mean: f64,
        sd: f64,
        lower: f64,
        upper: f64,
    ) -> Result<Prior, PriorError> {
        let p = "truncated_normal";
        finite(p, "mean", mean)?;
        positive(p, "sd", sd)?;
        if lower.is_nan() || upper.is_nan() || lower >= upper {
            return Err(PriorError::EmptyInterval {
                prior: p,
                lower,
                upper,
            });
        }
        let z = norm_mass((lower - mean) / sd, (upper - mean) / sd);
        if z.is_nan() || z <= 0.0 {
            return Err(PriorError::NoMass {
                prior: p,
                mean,
                sd,
                lower,
                upper,
            });
        }
        Ok(Prior {
            kind: PriorKind::TruncatedNormal {
                mean,
                sd,
                lower,
                upper,
            },
            ln_z: z.ln(),
        })
    }

    /// Parse the command-line form `family(a, b, …)`: `normal(mean, sd)`,
    /// `lognormal(mu, sigma)` (of ln x), `uniform(lower, upper)`, `halfcauchy(scale)`,
    /// `truncnormal(mean, sd, lower, upper)`.
    ///
    /// # Errors
    /// An unknown family, a wrong argument count or a non-number, in words with the accepted
    /// forms; the constructors' own checks.
    pub fn parse(text: &str) -> Result<Prior, String> {
        const FORMS: &str = "normal(mean,sd), lognormal(mu,sigma), uniform(lower,upper), \
                             halfcauchy(scale), truncnormal(mean,sd,lower,upper)";
        let t = text.trim();
        let (fam, rest) = t
            .split_once('(')
            .ok_or_else(|| format!("prior `{t}`: expected one of {FORMS}"))?;
        let args = rest
            .strip_suffix(')')
            .ok_or_else(|| format!("prior `{t}`: missing `)`; expected one of {FORMS}"))?;
        let vals: Vec<f64> = args
            .split(',')
            .map(|a| {
                a.trim()
                    .parse::<f64>()
                    .map_err(|_| format!("prior `{t}`: `{}` is not a number", a.trim()))
            })
            .collect::<Result<_, _>>()?;
        let fam = fam.trim().to_ascii_lowercase().replace(['-', '_'], "");
        let need = |n: usize| -> Result<(), String> {
            if vals.len() == n {
                Ok(())
            } else {
                Err(format!(
                    "prior `{t}`: {fam} takes {n} argument(s), got {}; forms: {FORMS}",
                    vals.len()
                ))
            }
        };
        let r = match fam.as_str() {
            "normal" | "gauss" | "gaussian" => {
                need(2)?;
                Prior::normal(vals[0], vals[1])
            }
            "lognormal" => {
                need(2)?;
                Prior::log_normal(vals[0], vals[1])
            }
            "uniform" => {
                need(2)?;
                Prior::uniform(vals[0], vals[1])
            }
            "halfcauchy" => {
                need(1)?;
                Prior::half_cauchy(vals[0])
            }
            "truncnormal" | "truncatednormal" => {
                need(4)?;
                Prior::truncated_normal(vals[0], vals[1], vals[2], vals[3])
            }
            _ => {
                return Err(format!(
                    "prior `{t}`: unknown family `{fam}`; forms: {FORMS}"
                ))
            }
        };
        r.map_err(|e| e.to_string())
    }

    /// The family and its arguments.
    pub fn kind(&self) -> PriorKind {
        self.kind
    }

    /// Short name of the family (`normal`, `log_normal`, …).
    pub fn family(&self) -> &'static str {
        match self.kind {
            PriorKind::Normal { .. } => "normal",
            PriorKind::LogNormal { .. } => "log_normal",
            PriorKind::Uniform { .. } => "uniform",
            PriorKind::HalfCauchy { .. } => "half_cauchy",
            PriorKind::TruncatedNormal { .. } => "truncated_normal",
        }
    }

    /// Closed hull `[lo, hi]` of the support (`(0, ∞)` of the log-normal is reported as
    /// `[0, ∞]`; its density is −∞ at 0).
    pub fn support(&self) -> (f64, f64) {
        match self.kind {
            PriorKind::Normal { .. } => (f64::NEG_INFINITY, f64::INFINITY),
            PriorKind::LogNormal { .. } | PriorKind::HalfCauchy { .. } => (0.0, f64::INFINITY),
            PriorKind::Uniform { lower, upper }
            | PriorKind::TruncatedNormal { lower, upper, .. } => (lower, upper),
        }
    }

    /// ln p(x): normalised log density, −∞ outside the support (NaN for NaN).
    pub fn ln_pdf(&self, x: f64) -> f64 {
        if x.is_nan() {
            return f64::NAN;
        }
        let (lo, hi) = self.support();
        if x < lo || x > hi {
            return f64::NEG_INFINITY;
        }
        match self.kind {
            PriorKind::Normal { mean, sd } => {
                let z = (x - mean) / sd;
                -0.5 * z * z - sd.ln() - LN_SQRT_2PI
            }
            PriorKind::TruncatedNormal { mean, sd, .. } => {
                let z = (x - mean) / sd;
                -0.5 * z * z - sd.ln() - LN_SQRT_2PI - self.ln_z
            }
            PriorKind::LogNormal { mu, sigma } => {
                if x <= 0.0 {
                    return f64::NEG_INFINITY;
                }
                let lx = x.ln();
                let z = (lx - mu) / sigma;
                -0.5 * z * z - sigma.ln() - LN_SQRT_2PI - lx
            }
            PriorKind::HalfCauchy { scale } => {
                let t = x / scale;
                (2.0 / std::f64::consts::PI).ln() - scale.ln() - (t * t).ln_1p()
            }
            PriorKind::Uniform { lower, upper } => -(upper - lower).ln(),
        }
    }

    /// d ln p / dx inside the support (0 for the uniform).
    pub fn d_ln_pdf(&self, x: f64) -> f64 {
        match self.kind {
            PriorKind::Normal { mean, sd } | PriorKind::TruncatedNormal { mean, sd, .. } => {
                -(x - mean) / (sd * sd)
            }
            PriorKind::LogNormal { mu, sigma } => {
                let z = (x.ln() - mu) / sigma;
                -(z / sigma + 1.0) / x
            }
            PriorKind::HalfCauchy { scale } => {
                let t = x / scale;
                -2.0 * t / (scale * (1.0 + t * t))
            }
            PriorKind::Uniform { .. } => 0.0,
        }
    }

    /// Cumulative distribution function F(x).
    pub fn cdf(&self, x: f64) -> f64 {
        let (lo, hi) = self.support();
        if x <= lo {
            return 0.0;
        }
        if x >= hi {
            return 1.0;
        }
        match self.kind {
            PriorKind::Normal { mean, sd } => 1.0 - norm_sf((x - mean) / sd),
            PriorKind::TruncatedNormal {
                mean, sd, lower, ..
            } => norm_mass((lower - mean) / sd, (x - mean) / sd) / self.ln_z.exp(),
            PriorKind::LogNormal { mu, sigma } => 1.0 - norm_sf((x.ln() - mu) / sigma),
            PriorKind::HalfCauchy { scale } => 2.0 / std::f64::consts::PI * (x / scale).atan(),
            PriorKind::Uniform { lower, upper } => (x - lower) / (upper - lower),
        }
    }

    /// ln of the prior mass of `[lo, hi]` (ln(F(hi) − F(lo)), tail-accurate for the normal
    /// families); −∞ when the interval holds none.
    pub fn ln_mass(&self, lo: f64, hi: f64) -> f64 {
        let (slo, shi) = self.support();
        let (a, b) = (lo.max(slo), hi.min(shi));
        if a.is_nan() || b.is_nan() || a >= b {
            return f64::NEG_INFINITY;
        }
        if a == slo && b == shi {
            return 0.0;
        }
        let m = match self.kind {
            PriorKind::Normal { mean, sd } => norm_mass((a - mean) / sd, (b - mean) / sd),
            PriorKind::TruncatedNormal { mean, sd, .. } => {
                norm_mass((a - mean) / sd, (b - mean) / sd) / self.ln_z.exp()
            }
            PriorKind::LogNormal { mu, sigma } => {
                let za = if a > 0.0 {
                    (a.ln() - mu) / sigma
                } else {
                    f64::NEG_INFINITY
                };
                norm_mass(za, (b.ln() - mu) / sigma)
            }
            _ => self.cdf(b) - self.cdf(a),
        };
        if m > 0.0 {
            m.ln()
        } else {
            f64::NEG_INFINITY
        }
    }

    /// The least-squares row `(r, dr/dx)` with `½r² = −ln p(x) + const` inside the support
    /// (see the module table); `None` for the uniform, which only bounds the parameter.
    pub fn lsq_row(&self, x: f64) -> Option<(f64, f64)> {
        match self.kind {
            PriorKind::Normal { mean, sd } | PriorKind::TruncatedNormal { mean, sd, .. } => {
                Some(((x - mean) / sd, 1.0 / sd))
            }
            PriorKind::LogNormal { mu, sigma } => {
                Some(((x.ln() - mu) / sigma + sigma, 1.0 / (sigma * x)))
            }
            PriorKind::HalfCauchy { scale } => {
                let t = x / scale;
                let r = (2.0 * (t * t).ln_1p()).sqrt().copysign(x);
                let dr = if t == 0.0 {
                    std::f64::consts::SQRT_2 / scale
                } else {
                    2.0 * t / ((1.0 + t * t) * scale * r)
                };
                Some((r, dr))
            }
            PriorKind::Uniform { .. } => None,
        }
    }

    /// One-line description, e.g. `normal(mean 1.5, sd 0.1)`.
    pub fn describe(&self) -> String {
        match self.kind {
            PriorKind::Normal { mean, sd } => format!("normal(mean {mean}, sd {sd})"),
            PriorKind::LogNormal { mu, sigma } => format!("log_normal(mu {mu}, sigma {sigma})"),
            PriorKind::Uniform { lower, upper } => format!("uniform({lower}, {upper})"),
            PriorKind::HalfCauchy { scale } => format!("half_cauchy(scale {scale})"),
            PriorKind::TruncatedNormal {
                mean,
                sd,
                lower,
                upper,
            } => format!("truncated_normal(mean {mean}, sd {sd}, [{lower}, {upper}])"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all() -> Vec<Prior> {
        vec![
            Prior::normal(1.0, 0.5).unwrap(),
            Prior::log_normal(0.3, 0.4).unwrap(),
            Prior::uniform(-1.0, 3.0).unwrap(),
            Prior::half_cauchy(2.0).unwrap(),
            Prior::truncated_normal(0.5, 1.0, 0.0, 2.0).unwrap(),
            Prior::truncated_normal(0.0, 1.0, 1.0, f64::INFINITY).unwrap(),
        ]
    }

    /// Trapezoid integral of exp(ln_pdf) over [a, b] with n panels.
    fn integrate(p: &Prior, a: f64, b: f64, n: usize) -> f64 {
        let h = (b - a) / n as f64;
        (0..=n)
            .map(|i| {
                let w = if i == 0 || i == n { 0.5 } else { 1.0 };
                w * p.ln_pdf(a + h * i as f64).exp()
            })
            .sum::<f64>()
            * h
    }

    #[test]
    fn prior_constructors_reject_invalid_arguments() {
        assert!(matches!(
            Prior::normal(f64::NAN, 1.0),
            Err(PriorError::NotFinite { name: "mean", .. })
        ));
        assert!(matches!(
            Prior::normal(0.0, 0.0),
            Err(PriorError::NotPositive { name: "sd", .. })
        ));
        assert!(Prior::log_normal(0.0, -1.0).is_err());
        assert!(Prior::half_cauchy(f64::INFINITY).is_err());
        assert!(matches!(
            Prior::uniform(2.0, 1.0),
            Err(PriorError::EmptyInterval { .. })
        ));
        assert!(Prior::uniform(0.0, f64::INFINITY).is_err());
        assert!(matches!(
            Prior::truncated_normal(0.0, 1.0, 50.0, 60.0),
            Err(PriorError::NoMass { .. })
        ));
        assert!(Prior::truncated_normal(0.0, 1.0, 1.0, 1.0).is_err());
        let e = Prior::normal(0.0, -2.0).unwrap_err().to_string();
        assert!(e.contains("sd") && e.contains("-2"), "{e}");
    }

    #[test]
    fn prior_densities_integrate_to_one_and_match_cdf() {
        // Integration windows covering all but a negligible (or known) tail.
        for p in all() {
            let (lo, hi) = p.support();
            let (a, b) = match p.kind() {
                PriorKind::Normal { .. } => (-4.0, 6.0),
                PriorKind::LogNormal { .. } => (1e-9, 20.0),
                PriorKind::HalfCauchy { .. } => (0.0, 400.0),
                PriorKind::TruncatedNormal { .. } if hi.is_infinite() => (lo, 12.0),
                _ => (lo, hi),
            };
            let mass = integrate(&p, a, b, 400_000);
            let expect = p.cdf(b) - p.cdf(a);
            assert!(
                (mass - expect).abs() < 2e-6,
                "{}: ∫ = {mass}, F(b) − F(a) = {expect}",
                p.describe()
            );
            // F at an interior point against the integral up to it.
            let mid = 0.5 * (a + b.min(a + 5.0));
            let part = integrate(&p, a, mid, 200_000);
            assert!(
                (part - (p.cdf(mid) - p.cdf(a))).abs() < 2e-6,
                "{}: cdf({mid})",
                p.describe()
            );
        }
        // Known tail of the half-Cauchy beyond 400γ: 1 − (2/π) atan(200).
        let hc = Prior::half_cauchy(2.0).unwrap();
        assert!((hc.cdf(400.0) - 2.0 / std::f64::consts::PI * 200f64.atan()).abs() < 1e-15);
    }

    #[test]
    fn prior_gradient_matches_finite_differences() {
        for p in all() {
            for &x in &[0.2, 0.7, 1.3, 1.9] {
                if p.ln_pdf(x - 1e-5) == f64::NEG_INFINITY || p.ln_pdf(x + 1e-5).is_infinite() {
                    continue;
                }
                let h = 1e-6;
                let fd = (p.ln_pdf(x + h) - p.ln_pdf(x - h)) / (2.0 * h);
                assert!(
                    (p.d_ln_pdf(x) - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                    "{} at {x}: {} vs {fd}",
                    p.describe(),
                    p.d_ln_pdf(x)
                );
            }
        }
    }

    /// ½r² + ln p must be the same constant everywhere in the support, and dr/dx must be r's
    /// derivative: the least-squares view then minimises exactly −ln p.
    #[test]
    fn prior_lsq_row_is_minus_log_density_up_to_constant() {
        for p in all() {
            if p.lsq_row(1.0).is_none() {
                assert_eq!(p.family(), "uniform");
                continue;
            }
            let xs: Vec<f64> = [0.05, 0.3, 0.9, 1.1, 1.4, 1.95]
                .into_iter()
                .filter(|&x| p.ln_pdf(x - 1e-5).is_finite() && p.ln_pdf(x + 1e-5).is_finite())
                .collect();
            assert!(xs.len() >= 3);
            let c0 = {
                let (r, _) = p.lsq_row(xs[0]).unwrap();
                0.5 * r * r + p.ln_pdf(xs[0])
            };
            for &x in &xs {
                let (r, dr) = p.lsq_row(x).unwrap();
                let c = 0.5 * r * r + p.ln_pdf(x);
                assert!(
                    (c - c0).abs() < 1e-12,
                    "{} at {x}: {c} vs {c0}",
                    p.describe()
                );
                let h = 1e-6;
                let fd = (p.lsq_row(x + h).unwrap().0 - p.lsq_row(x - h).unwrap().0) / (2.0 * h);
                assert!(
                    (dr - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                    "{}",
                    p.describe()
                );
            }
        }
        // Half-Cauchy row is smooth through 0.
        let hc = Prior::half_cauchy(0.5).unwrap();
        let (r0, d0) = hc.lsq_row(0.0).unwrap();
        let (r1, d1) = hc.lsq_row(1e-9).unwrap();
        assert_eq!(r0, 0.0);
        assert!((d0 - d1).abs() < 1e-9 && (r1 - d0 * 1e-9).abs() < 1e-18);
    }

    #[test]
    fn prior_ln_mass_of_box_matches_cdf_and_tails() {
        let n = Prior::normal(0.0, 1.0).unwrap();
        assert_eq!(n.ln_mass(f64::NEG_INFINITY, f64::INFINITY), 0.0);
        // Far tail: mass of [10, ∞) is 7.62e-24 (erfc(10/√2)/2); a cdf difference would give 0.
        let m = n.ln_mass(10.0, f64::INFINITY).exp();
        assert!((m / 7.619_853_024_160_583e-24 - 1.0).abs() < 1e-6, "{m}");
        let u = Prior::uniform(0.0, 4.0).unwrap();
        assert!((u.ln_mass(1.0, 2.0) - 0.25f64.ln()).abs() < 1e-15);
        assert_eq!(u.ln_mass(5.0, 6.0), f64::NEG_INFINITY);
        let ln = Prior::log_normal(0.0, 1.0).unwrap();
        assert!((ln.ln_mass(0.0, 1.0) - 0.5f64.ln()).abs() < 1e-7);
        assert_eq!(ln.ln_pdf(0.0), f64::NEG_INFINITY);
        assert_eq!(ln.ln_pdf(-1.0), f64::NEG_INFINITY);
    }
}
