//! `cuticle validate mcmc`: the seeded correctness targets of the sampler tests, run from the
//! installed library, as a table with pass/fail.
//!
//! Every check has a known answer ([`super::targets`]) and a tolerance derived from the run's
//! own Monte Carlo error (the same sizes, seeds and bars as the unit tests in `tests.rs`, where
//! each tolerance is justified):
//!
//! | check | bar |
//! | --- | --- |
//! | correlated 10-D Gaussian (cond 10³), stretch / DE / Student-t / mixtures | every mean within 3 MCSE, every sd within 5 % |
//! | Rosenbrock (emcee's), mixture of moves | means within 3 MCSE, variances within 3.5 MCSE, sd(x₁) within 5 % |
//! | bimodal mixture, tempered, 2-D and 6-D | weight of the first mode within ±0.03 of 2/3 |
//! | bimodal, plain stretch ensemble | the modes-not-mixing warning fires (and the weight is wrong) |
//! | 3-D normal, each move: KS test | correct target p > 0.01, wrong target (N(0, 1.2²)) p < 10⁻³ |
//! | snooker move, 10-D standard normal | pooled variance within 1 ± 0.03 |
//! | log evidence (TI, stepping-stone), Gaussian likelihood, N(0, 2²) prior | within 3 reported σ of the analytic value, σ < 0.03 |
//!
//! The checks run in parallel (rayon); each is serial inside, so results do not depend on the
//! thread count. About 10–20 s in a release build on two cores.

use super::diagnostics::{ess_mean, mcse_mean_ensemble, normal_cdf, SamplerWarning};
use super::targets::{
    ball, correlated_gaussian, std_normal, Bimodal, EvidencePrior, GaussEvidence, Gaussian,
    Rosenbrock,
};
use super::{
    Draws, EnsembleConfig, EnsembleSampler, EvidenceMethod, Ladder, LadderAdaptation, McmcError,
    Move, MoveSet, ParallelTempering, Parallelism, Posterior, TemperedConfig,
};
use rayon::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;

/// Kolmogorov distribution tail `Q_KS(λ) = 2 Σ (−1)^{k−1} e^{−2k²λ²}`.
pub(crate) fn kolmogorov_q(lambda: f64) -> f64 {
    if lambda < 0.2 {
        return 1.0;
    }
    let mut s = 0.0;
    for k in 1..200 {
        let kf = k as f64;
        let t =
            2.0 * (if k % 2 == 1 { 1.0 } else { -1.0 }) * (-2.0 * kf * kf * lambda * lambda).exp();
        s += t;
        if t.abs() < 1e-12 {
            break;
        }
    }
    s.clamp(0.0, 1.0)
}

/// One-sample KS test against `N(mu, sd²)`: `(D, p)` with the asymptotic p-value
/// (Numerical Recipes §14.3 small-sample correction).
pub(crate) fn ks_normal(samples: &[f64], mu: f64, sd: f64) -> (f64, f64) {
    let mut x = samples.to_vec();
    x.sort_by(f64::total_cmp);
    let n = x.len() as f64;
    let mut dmax: f64 = 0.0;
    for (i, &v) in x.iter().enumerate() {
        let f = normal_cdf((v - mu) / sd);
        dmax = dmax
            .max((f - i as f64 / n).abs())
            .max(((i + 1) as f64 / n - f).abs());
    }
    let sn = n.sqrt();
    (dmax, kolmogorov_q((sn + 0.12 + 0.11 / sn) * dmax))
}

pub(crate) fn mean_sd(x: &[f64]) -> (f64, f64) {
    let n = x.len() as f64;
    let m = x.iter().sum::<f64>() / n;
    (
        m,
        (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (n - 1.0)).sqrt(),
    )
}

/// Moments of parameter `k` over walkers: (mean, MCSE of mean, sd, relative MCSE of the variance).
pub(crate) fn moments(d: &Draws, k: usize) -> (f64, f64, f64, f64) {
    let traces = d.traces(k);
    let all: Vec<f64> = traces.iter().flatten().copied().collect();
    let (m, sd) = mean_sd(&all);
    // MCSE of E[(x − m)²] from the ESS of the squared-deviation traces.
    let sq: Vec<Vec<f64>> = traces
        .iter()
        .map(|t| t.iter().map(|v| (v - m) * (v - m)).collect())
        .collect();
    let sq_all: Vec<f64> = sq.iter().flatten().copied().collect();
    let (_, sq_sd) = mean_sd(&sq_all);
    let var_mcse = sq_sd / ess_mean(&sq).sqrt();
    (m, mcse_mean_ensemble(d, k), sd, var_mcse / (sd * sd))
}

/// One line of the validation table.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct McmcCheck {
    /// Target density.
    pub target: String,
    /// Sampler and moves.
    pub sampler: String,
    /// What was measured.
    pub quantity: String,
    /// Measured value.
    pub value: f64,
    /// Known answer (NaN where the check is a yes/no).
    pub truth: f64,
    /// The bar, in words.
    pub bar: String,
    /// Whether the bar is met.
    pub passed: bool,
    /// Wall time of the run behind the check (s).
    pub seconds: f64,
}

/// Result of [`validate_mcmc`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct McmcValidation {
    /// Every check, in table order.
    pub checks: Vec<McmcCheck>,
    /// True when every check passed.
    pub passed: bool,
    /// Total wall time (s).
    pub seconds: f64,
}

impl McmcValidation {
    /// Plain-text table and a summary line.
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{:<38} {:<32} {:<30} {:>11} {:>9} {:<5} bar",
            "target", "sampler", "quantity", "value", "truth", "pass"
        );
        for c in &self.checks {
            let _ = writeln!(
                s,
                "{:<38} {:<32} {:<30} {:>11.4} {:>9.4} {:<5} {}",
                c.target,
                c.sampler,
                c.quantity,
                c.value,
                c.truth,
                if c.passed { "yes" } else { "NO" },
                c.bar
            );
        }
        let n_pass = self.checks.iter().filter(|c| c.passed).count();
        let _ = writeln!(
            s,
            "{n_pass}/{} checks passed in {:.1} s; bar {}",
            self.checks.len(),
            self.seconds,
            if self.passed { "met" } else { "NOT met" }
        );
        s
    }

    /// CSV with a header line.
    pub fn csv(&self) -> String {
        let mut s = String::from("target,sampler,quantity,value,truth,bar,passed,seconds\n");
        for c in &self.checks {
            let _ = writeln!(
                s,
                "{},{},{},{:e},{:e},{},{},{:.3}",
                c.target,
                c.sampler,
                c.quantity,
                c.value,
                c.truth,
                c.bar.replace(',', ";"),
                c.passed,
                c.seconds
            );
        }
        s
    }
}

#[allow(clippy::too_many_arguments)] // one table row's fields, named at every call
fn check(
    target: &str,
    sampler: &str,
    quantity: &str,
    value: f64,
    truth: f64,
    bar: &str,
    passed: bool,
    seconds: f64,
) -> McmcCheck {
    McmcCheck {
        target: target.into(),
        sampler: sampler.into(),
        quantity: quantity.into(),
        value,
        truth,
        bar: bar.into(),
        passed: passed && value.is_finite(),
        seconds,
    }
}

fn failed(target: &str, sampler: &str, e: &McmcError) -> Vec<McmcCheck> {
    vec![McmcCheck {
        target: target.into(),
        sampler: sampler.into(),
        quantity: format!("run failed: {e}"),
        value: f64::NAN,
        truth: f64::NAN,
        bar: "the run completes".into(),
        passed: false,
        seconds: 0.0,
    }]
}

fn config(moves: Vec<(Move, f64)>) -> Result<EnsembleConfig, McmcError> {
    Ok(EnsembleConfig::default()
        .with_moves(MoveSet::new(moves)?)
        .with_parallelism(Parallelism::Serial))
}

/// Correlated 10-D Gaussian: worst mean z-score and worst relative sd error.
pub(super) fn gaussian10(
    name: &str,
    moves: Vec<(Move, f64)>,
    discard: usize,
    seed: u64,
) -> Vec<McmcCheck> {
    let t0 = std::time::Instant::now();
    let target = "gaussian 10-D, cond 1e3";
    let run = || -> Result<Vec<McmcCheck>, McmcError> {
        let t = correlated_gaussian(10, 1e3, 11);
        let sds: Vec<f64> = (0..10).map(|i| t.cov[i * 10 + i].sqrt()).collect();
        let scale: Vec<f64> = sds.iter().map(|s| 0.1 * s).collect();
        let start = ball(&t.mean, &scale, 40, seed);
        let mut s = EnsembleSampler::new(&t, config(moves)?.with_store_every(5), &start, seed)?;
        s.run_to(20_000)?;
        let d = s.chain().chain(discard, 1, false)?;
        let (mut zmax, mut emax) = (0.0f64, 0.0f64);
        for (k, (mu, sd_true)) in t.mean.iter().zip(&sds).enumerate() {
            let (m, mcse, sd, _) = moments(&d, k);
            zmax = zmax.max(((m - mu) / mcse).abs());
            emax = emax.max((sd / sd_true - 1.0).abs());
        }
        let el = t0.elapsed().as_secs_f64();
        Ok(vec![
            check(
                target,
                name,
                "max |mean − truth|/MCSE",
                zmax,
                0.0,
                "< 3",
                zmax < 3.0,
                el,
            ),
            check(
                target,
                name,
                "max |sd/sd_true − 1|",
                emax,
                0.0,
                "< 0.05",
                emax < 0.05,
                el,
            ),
        ])
    };
    run().unwrap_or_else(|e| failed(target, name, &e))
}

pub(super) fn rosenbrock() -> Vec<McmcCheck> {
    let t0 = std::time::Instant::now();
    let (target, name) = ("rosenbrock (emcee)", "ensemble stretch+DE+snooker");
    let run = || -> Result<Vec<McmcCheck>, McmcError> {
        let moves = vec![
            (Move::stretch(), 0.4),
            (Move::differential_evolution(), 0.4),
            (Move::snooker(), 0.2),
        ];
        let start = ball(&[1.0, 1.0], &[0.1, 0.1], 32, 6);
        let mut s =
            EnsembleSampler::new(Rosenbrock, config(moves)?.with_store_every(10), &start, 6)?;
        // 400 000 steps, as `tests::ensemble_rosenbrock_moments` (at 200 000 the far tails of
        // x₂ are not yet visited from some seeds, this one included: z −3.4 and −5.3).
        s.run_to(400_000)?;
        let d = s.chain().chain(1000, 1, false)?;
        let truth = [(1.0, 10.0), (11.0, 240.1)];
        let mut out = Vec::new();
        let el = t0.elapsed().as_secs_f64();
        for (k, &(mu, var)) in truth.iter().enumerate() {
            let (m, mcse, sd, rel) = moments(&d, k);
            let zm = (m - mu) / mcse;
            let zv = (sd * sd - var) / (rel * sd * sd);
            out.push(check(
                target,
                name,
                &format!("x{} mean z (MCSE)", k + 1),
                zm,
                0.0,
                "|z| < 3",
                zm.abs() < 3.0,
                el,
            ));
            out.push(check(
                target,
                name,
                &format!("x{} variance z (MCSE)", k + 1),
                zv,
                0.0,
                "|z| < 3.5",
                zv.abs() < 3.5,
                el,
            ));
        }
        let (_, _, sd0, _) = moments(&d, 0);
        out.push(check(
            target,
            name,
            "sd(x1)",
            sd0,
            10f64.sqrt(),
            "within 5 %",
            (sd0 / 10f64.sqrt() - 1.0).abs() < 0.05,
            el,
        ));
        Ok(out)
    };
    run().unwrap_or_else(|e| failed(target, name, &e))
}

fn tempered_bimodal(d: usize, seed: u64) -> Vec<McmcCheck> {
    let t0 = std::time::Instant::now();
    let target = format!("bimodal {d}-D (w = 2/3)");
    let name = "tempered, 8 rungs, adaptive";
    let run = || -> Result<Vec<McmcCheck>, McmcError> {
        let t = Bimodal { d, c: 5.0 };
        let (nt, nw) = (8, 32);
        let init: Vec<Vec<Vec<f64>>> = (0..nt)
            .map(|k| t.prior_draws(nw, seed * 100 + k as u64))
            .collect();
        let cfg = TemperedConfig::default()
            .with_parallelism(Parallelism::Serial)
            .with_adaptation(LadderAdaptation {
                lag: 1000.0,
                time: 50.0,
                stop_after: 2000,
            });
        let mut pt = ParallelTempering::new(t, cfg, Ladder::for_dim(d, nt)?, &init, seed)?;
        pt.run_to(16_000)?;
        let dr = pt.cold_chain().chain(2000, 1, false)?;
        let w = Bimodal::weight_of_first(&dr);
        let sum = pt.summary(2000)?;
        let warned = sum.warnings.iter().any(|w| {
            matches!(
                w,
                SamplerWarning::ModesNotMixing { .. } | SamplerWarning::SwapsRare { .. }
            )
        });
        let el = t0.elapsed().as_secs_f64();
        Ok(vec![
            check(
                &target,
                name,
                "weight of mode 1",
                w,
                Bimodal::W1,
                "±0.03",
                (w - Bimodal::W1).abs() < 0.03,
                el,
            ),
            check(
                &target,
                name,
                "mixing/swap warnings",
                if warned { 1.0 } else { 0.0 },
                0.0,
                "none",
                !warned,
                el,
            ),
        ])
    };
    run().unwrap_or_else(|e| failed(&target, name, &e))
}

fn plain_bimodal_warns() -> Vec<McmcCheck> {
    let t0 = std::time::Instant::now();
    let (target, name) = ("bimodal 2-D (w = 2/3)", "plain ensemble, stretch");
    let run = || -> Result<Vec<McmcCheck>, McmcError> {
        let t = Bimodal { d: 2, c: 5.0 };
        let start = t.prior_draws(32, 1);
        let mut s = EnsembleSampler::new(
            Posterior(&t),
            config(vec![(Move::stretch(), 1.0)])?.with_store_every(5),
            &start,
            1,
        )?;
        s.run_to(20_000)?;
        let dr = s.chain().chain(400, 1, false)?;
        let w = Bimodal::weight_of_first(&dr);
        let sum = s.summary(400)?;
        let warned = sum
            .warnings
            .iter()
            .any(|w| matches!(w, SamplerWarning::ModesNotMixing { .. }));
        let el = t0.elapsed().as_secs_f64();
        Ok(vec![
            check(
                target,
                name,
                "modes-not-mixing warning",
                if warned { 1.0 } else { 0.0 },
                1.0,
                "fires",
                warned,
                el,
            ),
            check(
                target,
                name,
                "weight of mode 1 (wrong)",
                w,
                Bimodal::W1,
                "off by > 0.1",
                (w - Bimodal::W1).abs() > 0.1,
                el,
            ),
        ])
    };
    run().unwrap_or_else(|e| failed(target, name, &e))
}

fn ks(mv: Move, seed: u64) -> Vec<McmcCheck> {
    let t0 = std::time::Instant::now();
    let name = format!("ensemble {}", mv.name());
    let run = || -> Result<Vec<McmcCheck>, McmcError> {
        let p = 1.0 / 1.44;
        let wide = Gaussian {
            mean: vec![0.0; 3],
            prec: vec![p, 0.0, 0.0, 0.0, p, 0.0, 0.0, 0.0, p],
            cov: vec![],
        };
        let mut out = Vec::new();
        for (wrong, target) in [(false, std_normal(3)), (true, wide)] {
            let start = ball(&[0.0; 3], &[0.5; 3], 32, seed);
            let mut s =
                EnsembleSampler::new(&target, config(vec![(mv.clone(), 1.0)])?, &start, seed)?;
            s.run_to(16_000)?;
            let tau = s.autocorr_time(1000).max();
            let thin = (2.0 * tau).ceil().max(1.0) as usize;
            let x = s.chain().chain(1000, thin, true)?.column(0);
            let (_, pv) = ks_normal(&x, 0.0, 1.0);
            let el = t0.elapsed().as_secs_f64();
            out.push(if wrong {
                check(
                    "normal 3-D, wrong target N(0,1.2²)",
                    &name,
                    "KS p-value vs Φ",
                    pv,
                    f64::NAN,
                    "< 1e-3 (must fail)",
                    pv < 1e-3,
                    el,
                )
            } else {
                check(
                    "normal 3-D",
                    &name,
                    "KS p-value vs Φ",
                    pv,
                    f64::NAN,
                    "> 0.01",
                    pv > 0.01,
                    el,
                )
            });
        }
        Ok(out)
    };
    run().unwrap_or_else(|e| failed("normal 3-D", &name, &e))
}

fn snooker10() -> Vec<McmcCheck> {
    let t0 = std::time::Instant::now();
    let (target, name) = ("standard normal 10-D", "ensemble snooker");
    let run = || -> Result<Vec<McmcCheck>, McmcError> {
        let t = std_normal(10);
        let start = ball(&[0.0; 10], &[1.0; 10], 40, 60);
        let mut s = EnsembleSampler::new(
            &t,
            config(vec![(Move::snooker(), 1.0)])?.with_store_every(5),
            &start,
            60,
        )?;
        s.run_to(30_000)?;
        let dr = s.chain().chain(100, 1, false)?;
        let v = (0..10).map(|k| moments(&dr, k).2.powi(2)).sum::<f64>() / 10.0;
        let el = t0.elapsed().as_secs_f64();
        Ok(vec![check(
            target,
            name,
            "pooled variance",
            v,
            1.0,
            "±0.03",
            (v - 1.0).abs() < 0.03,
            el,
        )])
    };
    run().unwrap_or_else(|e| failed(target, name, &e))
}

fn evidence() -> Vec<McmcCheck> {
    let t0 = std::time::Instant::now();
    let (target, name) = ("gauss likelihood, N(0,2²) prior, 3-D", "tempered, 10 rungs");
    let run = || -> Result<Vec<McmcCheck>, McmcError> {
        let t = GaussEvidence {
            mu: vec![1.0, -1.0, 0.5],
            sigma: 0.5,
            prior: EvidencePrior::Normal(2.0),
        };
        let (nt, nw) = (10, 24);
        let init: Vec<Vec<Vec<f64>>> = (0..nt).map(|k| t.prior_draws(nw, 60 + k as u64)).collect();
        let cfg = TemperedConfig::default()
            .with_parallelism(Parallelism::Serial)
            .with_adaptation(LadderAdaptation {
                lag: 1000.0,
                time: 50.0,
                stop_after: 1000,
            });
        let mut pt = ParallelTempering::new(&t, cfg, Ladder::for_dim(3, nt)?, &init, 62)?;
        pt.run_to(6000)?;
        let truth = t.log_z();
        let mut out = Vec::new();
        for (m, label) in [
            (
                EvidenceMethod::ThermodynamicIntegration,
                "ln Z (thermodynamic)",
            ),
            (EvidenceMethod::SteppingStone, "ln Z (stepping-stone)"),
        ] {
            let ev = pt.evidence(m, 1000)?;
            let z = (ev.log_z - truth) / ev.uncertainty;
            out.push(check(
                target,
                name,
                label,
                ev.log_z,
                truth,
                &format!("within 3σ (σ = {:.4} < 0.03)", ev.uncertainty),
                z.abs() < 3.0 && ev.uncertainty < 0.03,
                t0.elapsed().as_secs_f64(),
            ));
        }
        Ok(out)
    };
    run().unwrap_or_else(|e| failed(target, name, &e))
}

/// The 10-D Gaussian checks: (sampler name, moves, stored rows discarded, seed).
pub(super) type GaussianCase = (&'static str, Vec<(Move, f64)>, usize, u64);

/// The 10-D Gaussian rows of the table (the unit tests run them by name).
pub(super) fn gaussian10_cases() -> Vec<GaussianCase> {
    vec![
        ("ensemble stretch", vec![(Move::stretch(), 1.0)], 400, 21),
        (
            "ensemble DE",
            vec![(Move::differential_evolution(), 1.0)],
            200,
            22,
        ),
        (
            "ensemble stretch+DE+snooker",
            vec![
                (Move::stretch(), 0.4),
                (Move::differential_evolution(), 0.4),
                (Move::snooker(), 0.2),
            ],
            200,
            23,
        ),
        (
            "ensemble Student-t",
            vec![(Move::student_t(), 1.0)],
            200,
            24,
        ),
        (
            "ensemble t+DE+snooker (sample default)",
            MoveSet::t_de_snooker().entries().to_vec(),
            200,
            25,
        ),
    ]
}

/// Run every check (see the module docs) and collect the table.
pub fn validate_mcmc() -> McmcValidation {
    let t0 = std::time::Instant::now();
    type Job = Box<dyn Fn() -> Vec<McmcCheck> + Send + Sync>;
    let gaussians = gaussian10_cases();
    let mut jobs: Vec<Job> = vec![Box::new(rosenbrock)];
    for (name, moves, discard, seed) in gaussians {
        jobs.push(Box::new(move || {
            gaussian10(name, moves.clone(), discard, seed)
        }));
    }
    jobs.extend::<Vec<Job>>(vec![
        Box::new(|| tempered_bimodal(2, 31)),
        Box::new(|| tempered_bimodal(6, 32)),
        Box::new(plain_bimodal_warns),
        Box::new(|| ks(Move::stretch(), 40)),
        Box::new(|| ks(Move::differential_evolution(), 41)),
        Box::new(|| ks(Move::snooker(), 42)),
        Box::new(|| ks(Move::student_t(), 43)),
        Box::new(snooker10),
        Box::new(evidence),
    ]);
    let results: Vec<Vec<McmcCheck>> = jobs.par_iter().map(|j| j()).collect();
    let checks: Vec<McmcCheck> = results.into_iter().flatten().collect();
    McmcValidation {
        passed: !checks.is_empty() && checks.iter().all(|c| c.passed),
        checks,
        seconds: t0.elapsed().as_secs_f64(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_mcmc_evidence_and_snooker_checks_pass_and_tabulate() {
        let mut checks = evidence();
        checks.extend(ks(Move::differential_evolution(), 41));
        assert_eq!(checks.len(), 4);
        assert!(checks.iter().all(|c| c.passed), "{checks:?}");
        let v = McmcValidation {
            passed: true,
            checks,
            seconds: 1.0,
        };
        let t = v.table();
        assert!(
            t.contains("ln Z (stepping-stone)") && t.contains("4/4 checks passed"),
            "{t}"
        );
        assert_eq!(v.csv().lines().count(), 5);
        // A failed run is a failed line, not a panic.
        let f = failed("t", "s", &McmcError::Internal("x".into()));
        assert!(!f[0].passed && f[0].quantity.contains("run failed"));
    }

    /// The whole table, as `cuticle validate mcmc` prints it (≈ 4 s at opt-level 3 on two
    /// cores): `cargo test --lib validate_mcmc_full -- --nocapture`. Not ignored: the installed
    /// check must pass (session 8 found its Rosenbrock run still at the 200 000 steps the unit
    /// test had left).
    #[test]
    fn validate_mcmc_full_table() {
        let v = validate_mcmc();
        println!("{}", v.table());
        assert!(v.passed);
    }
}
