//! Statistical correctness tests of the samplers on targets with known answers.
//!
//! All tests are seeded (deterministic) and use tolerances derived from the run's own Monte
//! Carlo error where possible; each states its tolerance and why it is not flaky. Sizes are kept
//! small enough for the test profile (opt-level 2) on two cores.

#![allow(clippy::needless_range_loop)] // index loops over parameters read clearer in tests

use super::diagnostics::{mcse_mean_ensemble, mcse_mean_series, SamplerWarning};
use super::targets::*;
use super::validate::{ks_normal, mean_sd, moments};
use super::*;

// ---------------------------------------------------------------------------------------------
// Helpers (the targets are in `targets.rs`, the statistics in `validate.rs`).

fn config(moves: Vec<(Move, f64)>) -> EnsembleConfig {
    EnsembleConfig::default().with_moves(MoveSet::new(moves).unwrap())
}

// ---------------------------------------------------------------------------------------------
// Validation and mechanics.

#[test]
fn ensemble_new_refuses_bad_starts() {
    let t = std_normal(3);
    let good = ball(&[0.0; 3], &[1.0; 3], 8, 1);
    // Too few walkers.
    let e = EnsembleSampler::new(&t, EnsembleConfig::default(), &good[..5], 0)
        .err()
        .unwrap();
    assert!(
        matches!(
            e,
            McmcError::TooFewWalkers {
                n_walkers: 5,
                dim: 3,
                needed: 6
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("live_dangerously"));
    // ... allowed when living dangerously.
    assert!(EnsembleSampler::new(
        &t,
        EnsembleConfig::default().with_live_dangerously(true),
        &good[..5],
        0
    )
    .is_ok());
    // Wrong length and non-finite coordinate.
    let mut bad = good.clone();
    bad[2] = vec![0.0; 2];
    assert!(matches!(
        EnsembleSampler::new(&t, EnsembleConfig::default(), &bad, 0)
            .err()
            .unwrap(),
        McmcError::DimensionMismatch {
            walker: 2,
            got: 2,
            dim: 3
        }
    ));
    let mut bad = good.clone();
    bad[1][2] = f64::NAN;
    assert!(matches!(
        EnsembleSampler::new(&t, EnsembleConfig::default(), &bad, 0)
            .err()
            .unwrap(),
        McmcError::NonFiniteCoordinate {
            walker: 1,
            param: 2,
            ..
        }
    ));
    // Linearly dependent walkers (all on a plane x₂ = x₀ + x₁).
    let plane: Vec<Vec<f64>> = good.iter().map(|w| vec![w[0], w[1], w[0] + w[1]]).collect();
    assert!(matches!(
        EnsembleSampler::new(&t, EnsembleConfig::default(), &plane, 0)
            .err()
            .unwrap(),
        McmcError::LinearlyDependentWalkers { .. }
    ));
    // A walker outside the support.
    struct Positive;
    impl LogDensity for Positive {
        fn dim(&self) -> usize {
            1
        }
        fn log_density(&self, x: &[f64]) -> f64 {
            if x[0] > 0.0 {
                -x[0]
            } else {
                f64::NEG_INFINITY
            }
        }
    }
    let start = vec![vec![1.0], vec![2.0], vec![-1.0], vec![0.5]];
    let e = EnsembleSampler::new(Positive, EnsembleConfig::default(), &start, 0)
        .err()
        .unwrap();
    assert!(
        matches!(e, McmcError::NonFiniteInitialLogDensity { walker: 2, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("inside the support"));
    // Snooker needs 3 complement walkers.
    let cfg = config(vec![(Move::snooker(), 1.0)]).with_live_dangerously(true);
    assert!(matches!(
        EnsembleSampler::new(&t, cfg, &good[..4], 0).err().unwrap(),
        McmcError::ComplementTooSmall { .. }
    ));
}

#[test]
fn ensemble_thread_count_does_not_change_chain() {
    let t = correlated_gaussian(4, 100.0, 3);
    let start = ball(&t.mean, &[0.5; 4], 16, 2);
    let moves = vec![
        (Move::stretch(), 0.4),
        (Move::differential_evolution(), 0.3),
        (Move::snooker(), 0.2),
        (Move::student_t(), 0.1),
    ];
    let mut serial = EnsembleSampler::new(
        &t,
        config(moves.clone()).with_parallelism(Parallelism::Serial),
        &start,
        9,
    )
    .unwrap();
    serial.run_to(150).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let threaded = pool.install(|| {
        let mut s = EnsembleSampler::new(
            &t,
            config(moves).with_parallelism(Parallelism::Threads),
            &start,
            9,
        )
        .unwrap();
        s.run_to(150).unwrap();
        s.chain().clone()
    });
    assert!(
        threaded == *serial.chain(),
        "chains differ between 1 and 3 threads"
    );
}

#[test]
fn ensemble_resume_to_total_is_bit_identical() {
    let t = correlated_gaussian(3, 10.0, 4);
    let start = ball(&t.mean, &[0.3; 3], 10, 5);
    let moves = vec![
        (Move::stretch(), 0.4),
        (Move::differential_evolution(), 0.3),
        (Move::student_t(), 0.3),
    ];
    let mut full = EnsembleSampler::new(&t, config(moves.clone()), &start, 77).unwrap();
    full.run_to(200).unwrap();

    // Stop at 120, save through JSON, resume "to a total of 200".
    let mut first = EnsembleSampler::new(&t, config(moves.clone()), &start, 77).unwrap();
    first.run_to(120).unwrap();
    let json = first.checkpoint().to_json().unwrap();
    let state_json = serde_json::to_string(first.state()).unwrap();
    drop(first);
    let mut resumed =
        EnsembleSampler::from_checkpoint(&t, Checkpoint::from_json(&json).unwrap()).unwrap();
    resumed.run_to(200).unwrap();
    assert!(resumed.chain() == full.chain(), "resumed chain differs");
    assert_eq!(resumed.state(), full.state());

    // State-only resume: a fresh chain holding steps 121..=200, equal to the tail of the full run.
    let state: EnsembleState = serde_json::from_str(&state_json).unwrap();
    let mut tail = EnsembleSampler::resume(&t, config(moves), state).unwrap();
    tail.run_to(200).unwrap();
    assert_eq!(tail.chain().start_step(), 120);
    assert_eq!(
        tail.chain().chain(0, 1, false).unwrap().as_slice(),
        full.chain().chain(120, 1, false).unwrap().as_slice()
    );
    assert_eq!(
        tail.chain().log_prob(0, 1, true).unwrap(),
        full.chain().log_prob(120, 1, true).unwrap()
    );

    // A different target is refused.
    let other = correlated_gaussian(3, 10.0, 5);
    let e = EnsembleSampler::from_checkpoint(&other, Checkpoint::from_json(&json).unwrap())
        .err()
        .unwrap();
    assert!(matches!(e, McmcError::StateMismatch { .. }), "{e}");
}

#[test]
fn ensemble_iterator_callback_and_chain_views() {
    let t = std_normal(2);
    let start = ball(&[0.0; 2], &[1.0; 2], 6, 8);
    let mut s = EnsembleSampler::new(&t, EnsembleConfig::default(), &start, 1).unwrap();
    let mut seen = 0;
    for info in s.steps(30) {
        let info = info.unwrap();
        seen += 1;
        assert_eq!(info.step, seen);
        assert!(info.accepted <= 6);
    }
    // Stop early from the callback.
    let made = s
        .run_with(1000, |info, _| {
            if info.step >= 50 {
                std::ops::ControlFlow::Break(())
            } else {
                std::ops::ControlFlow::Continue(())
            }
        })
        .unwrap();
    assert_eq!(made, 20);
    assert_eq!(s.state().step(), 50);
    let c = s.chain().chain(10, 4, false).unwrap();
    assert_eq!((c.n_rows(), c.n_cols(), c.dim()), (10, 6, 2));
    let f = s.chain().chain(10, 4, true).unwrap();
    assert_eq!((f.n_rows(), f.n_cols()), (60, 1));
    assert_eq!(c.get(3, 5), f.get(3 * 6 + 5, 0));
    assert_eq!(
        c.get(3, 5),
        s.chain().chain(0, 1, false).unwrap().get(10 + 12, 5)
    );
    assert!(s.chain().chain(0, 0, false).is_err());
    assert_eq!(s.chain().chain(500, 1, false).unwrap().n_rows(), 0);
    let lp = s.chain().log_prob(49, 1, false).unwrap();
    assert_eq!(lp.as_slice(), s.state().log_probs());
}

#[test]
fn ensemble_nan_is_rejected_and_reported_or_raised() {
    // NaN for x₀ > 1.5: proposals there are rejected, counted, and the chain stays below 1.5.
    struct NanAbove;
    impl LogDensity for NanAbove {
        fn dim(&self) -> usize {
            2
        }
        fn log_density(&self, x: &[f64]) -> f64 {
            if x[0] > 1.5 {
                f64::NAN
            } else {
                -0.5 * (x[0] * x[0] + x[1] * x[1])
            }
        }
    }
    let start = ball(&[0.0; 2], &[0.5; 2], 8, 3);
    let start: Vec<Vec<f64>> = start
        .into_iter()
        .map(|w| vec![w[0].min(1.0), w[1]])
        .collect();
    let mut s = EnsembleSampler::new(NanAbove, EnsembleConfig::default(), &start, 2).unwrap();
    s.run_to(300).unwrap();
    assert!(s.state().nan_count() > 0);
    assert!(s
        .chain()
        .chain(0, 1, true)
        .unwrap()
        .column(0)
        .iter()
        .all(|&v| v <= 1.5));
    let sum = s.summary(100).unwrap();
    let w = sum
        .warnings
        .iter()
        .find(|w| matches!(w, SamplerWarning::NanProposals { .. }))
        .unwrap();
    assert!(w.to_string().contains("NaN"));
    // Under Raise the first NaN stops the run and the state stays at the previous step.
    let mut r = EnsembleSampler::new(
        NanAbove,
        EnsembleConfig::default().with_nan_policy(NanPolicy::Raise),
        &start,
        2,
    )
    .unwrap();
    let err = r.run_to(300).err().unwrap();
    let McmcError::NanLogDensity { step, position, .. } = err else {
        panic!("{err}")
    };
    assert!(position[0] > 1.5);
    assert_eq!(r.state().step(), step - 1);
    assert!(r.state().log_probs().iter().all(|v| v.is_finite()));
}

// ---------------------------------------------------------------------------------------------
// Known targets.

/// One row of `cuticle validate mcmc`'s 10-D Gaussian checks, by sampler name: means within
/// 3 MCSE and sds within 5 %. The run and its bars live in `validate::gaussian10`, so the
/// tests and the installed check cannot drift apart.
fn gaussian10_case(sampler: &str) {
    let (name, moves, discard, seed) = super::validate::gaussian10_cases()
        .into_iter()
        .find(|c| c.0 == sampler)
        .unwrap_or_else(|| panic!("no 10-D Gaussian check named {sampler}"));
    let checks = super::validate::gaussian10(name, moves, discard, seed);
    assert_eq!(checks.len(), 2, "{checks:?}");
    for c in &checks {
        println!("{}: {:.3} ({})", c.quantity, c.value, c.bar);
        assert!(c.passed, "{}: {} fails {}", c.quantity, c.value, c.bar);
    }
}

/// Correlated 10-D Gaussian, condition number 10³, stretch move. The ensemble is affine
/// invariant, so conditioning does not matter. 20 000 steps (≈ 180 τ for stretch), 40 walkers.
/// Tolerances: |mean − truth| < 3 MCSE ([`mcse_mean_ensemble`]) for each of the 10 means, and sd
/// within 5 % (the sd's own MC error is ≈ 0.7 %, so 5 % is > 6σ). A correct sampler fails the
/// 10 mean checks of one seed with probability ≈ 3 %; over 16 seeds × 10 parameters at this
/// length the mean z² was 1.07 (DE) and 0.99 (stretch) (session 8, also the Student-t move:
/// 1.07, DE 0.91, stretch 0.99), i.e. the MCSE is calibrated. (At
/// 5 000 steps it was 1.4: short chains underestimate τ, hence the length.)
#[test]
fn ensemble_stretch_gaussian10_moments() {
    gaussian10_case("ensemble stretch");
}

/// Same target, differential evolution (τ ≈ 33 steps).
#[test]
fn ensemble_de_gaussian10_moments() {
    gaussian10_case("ensemble DE");
}

/// Same target, the Student-t independence move alone (40 walkers: complements of 20 for a
/// 10-D covariance).
#[test]
fn ensemble_student_t_gaussian10_moments() {
    gaussian10_case("ensemble Student-t");
}

/// Same target, a weighted mixture of all three moves.
#[test]
fn ensemble_mixture_gaussian10_moments() {
    gaussian10_case("ensemble stretch+DE+snooker");
}

/// Rosenbrock with a mixture of moves (the ridge is strongly curved, so τ ≈ 1300 steps; a
/// single affine move needs far longer chains to visit the tails at |x₁ − 1| ≳ 3√10). 400 000
/// steps (≈ 250 τ), every 10th stored: at 200 000 steps 3 of 47 seeds (either group count for
/// DE) had not yet visited the far tails of x₂ and missed by 3.2–5.3 MCSE; at 400 000 those
/// seeds pass. Tolerances: means within 3 MCSE; sd of x₁ within 5 %
/// (its MCSE is ≈ 1.5 %); variances within 3.5 MCSE of the variance (for x₂, whose marginal is
/// heavy-tailed (x₁² with x₁ ~ N(1, 10)), that MCSE is ≈ 7 %, so no 5 % claim is made).
#[test]
fn ensemble_rosenbrock_moments() {
    // The run and its bars live in `validate::rosenbrock` (what `cuticle validate mcmc` runs),
    // so the test and the installed check cannot drift apart again.
    let checks = super::validate::rosenbrock();
    assert_eq!(checks.len(), 5, "{checks:?}");
    for c in &checks {
        println!("{}: {:.3} ({})", c.quantity, c.value, c.bar);
        assert!(c.passed, "{}: {} fails {}", c.quantity, c.value, c.bar);
    }
}

/// Calibration run behind the Gaussian tests' claim (mean z² ≈ 1 at 20 000 steps); ~40 s.
#[test]
#[ignore]
fn calibration_gaussian10_mean_z_scores() {
    let t = correlated_gaussian(10, 1e3, 11);
    let sds: Vec<f64> = (0..10).map(|i| t.cov[i * 10 + i].sqrt()).collect();
    let n_steps: u64 = std::env::var("NSTEPS")
        .map(|v| v.parse().unwrap())
        .unwrap_or(20000);
    for (name, mv) in [
        ("student-t", Move::student_t()),
        ("de", Move::differential_evolution()),
        ("stretch", Move::stretch()),
    ] {
        let (mut z2e, mut z2b, mut cnt) = (0.0, 0.0, 0.0);
        for seed in 0..16u64 {
            let start = ball(
                &t.mean,
                &sds.iter().map(|s| 0.1 * s).collect::<Vec<_>>(),
                40,
                10 + seed,
            );
            let mut s =
                EnsembleSampler::new(&t, config(vec![(mv.clone(), 1.0)]), &start, 10 + seed)
                    .unwrap();
            s.run_to(n_steps).unwrap();
            let d = s.chain().chain(1000, 1, false).unwrap();
            let n = d.n_rows();
            for k in 0..10 {
                let m: Vec<f64> = (0..n)
                    .map(|r| (0..40).map(|c| d.get(r, c)[k]).sum::<f64>() / 40.0)
                    .collect();
                let mu = m.iter().sum::<f64>() / n as f64;
                let nb = 20;
                let bl = n / nb;
                let bms: Vec<f64> = (0..nb)
                    .map(|b| m[b * bl..(b + 1) * bl].iter().sum::<f64>() / bl as f64)
                    .collect();
                let (_, sdb) = mean_sd(&bms);
                let ze = (mu - t.mean[k]) / mcse_mean_ensemble(&d, k);
                let zb = (mu - t.mean[k]) / (sdb / (nb as f64).sqrt());
                z2e += ze * ze;
                z2b += zb * zb;
                cnt += 1.0;
            }
        }
        println!("{name} {n_steps}: mean z² ens {:.3}, batch {:.3} (batch-means z² expectation (nb-1)/(nb-3) = 1.118)", z2e / cnt, z2b / cnt);
    }
}

/// Tempered run on the bimodal target; returns (weight of the first mode, its MCSE).
fn tempered_bimodal_weight(d: usize, seed: u64) -> (f64, f64, ParallelTempering<Bimodal>) {
    let target = Bimodal { d, c: 5.0 };
    let (nt, nw) = (8, 32);
    let init: Vec<Vec<Vec<f64>>> = (0..nt)
        .map(|t| target.prior_draws(nw, seed * 100 + t as u64))
        .collect();
    let cfg = TemperedConfig::default().with_adaptation(LadderAdaptation {
        lag: 1000.0,
        time: 50.0,
        stop_after: 2000,
    });
    let mut pt =
        ParallelTempering::new(target, cfg, Ladder::for_dim(d, nt).unwrap(), &init, seed).unwrap();
    pt.run_to(16_000).unwrap();
    let dr = pt.cold_chain().chain(2000, 1, false).unwrap();
    let ind: Vec<f64> = (0..dr.n_rows())
        .flat_map(|r| (0..dr.n_cols()).map(move |c| (r, c)))
        .map(|(r, c)| {
            if dr.get(r, c).iter().sum::<f64>() < 0.0 {
                1.0
            } else {
                0.0
            }
        })
        .collect();
    let id = Draws::from_parts(dr.n_rows(), dr.n_cols(), 1, ind).unwrap();
    let w = id.as_slice().iter().sum::<f64>() / id.as_slice().len() as f64;
    (w, mcse_mean_series(&id, 0), pt)
}

/// The tempered ensemble recovers the mixture weight 2/3 within ±0.03 (the bar). Modes
/// at ±5·(1, …, 1), unit covariance, prior U[−10, 10]^d; 8 temperatures (for_dim ladder with a
/// prior rung, adapted for 2 000 steps), 32 walkers, 14 000 steps kept. The weight's MCSE is
/// ≈ 0.003 (2-D) and 0.007 (6-D), so ±0.03 is ≥ 4 MCSE. No mode-mixing or swap warning may fire.
#[test]
fn tempered_bimodal_weights_2d() {
    let (w, mcse, pt) = tempered_bimodal_weight(2, 31);
    let sum = pt.summary(2000).unwrap();
    println!(
        "2-D: weight {w:.4} ± {mcse:.4}, swaps {:.3?}, warnings {:?}",
        pt.swap_acceptance(2000),
        sum.warnings
    );
    assert!((w - Bimodal::W1).abs() < 0.03, "weight {w}");
    assert!(!sum.warnings.iter().any(|w| matches!(
        w,
        SamplerWarning::ModesNotMixing { .. } | SamplerWarning::SwapsRare { .. }
    )));
}

/// As above in 6-D.
#[test]
fn tempered_bimodal_weights_6d() {
    let (w, mcse, pt) = tempered_bimodal_weight(6, 32);
    let sum = pt.summary(2000).unwrap();
    println!(
        "6-D: weight {w:.4} ± {mcse:.4}, swaps {:.3?}, warnings {:?}",
        pt.swap_acceptance(2000),
        sum.warnings
    );
    assert!((w - Bimodal::W1).abs() < 0.03, "weight {w}");
    assert!(!sum.warnings.iter().any(|w| matches!(
        w,
        SamplerWarning::ModesNotMixing { .. } | SamplerWarning::SwapsRare { .. }
    )));
}

/// What a plain ensemble does on the same target (documented behaviour, with the warning that
/// must fire). Started from prior draws, the stretch move cannot cross between modes 14 (2-D)
/// or 24 (6-D) sds apart: walkers stay where burn-in put them, the "weight" is the initial split
/// (0.45 in 2-D, 0.47 in 6-D with these seeds; truth 0.667), and τ and acceptance look
/// healthy. [`SamplerWarning::ModesNotMixing`] must fire. (Differential evolution in 2-D does
/// jump between modes, γ ≈ 1.19 lands near the other mode, and recovers 0.670; in 6-D,
/// γ ≈ 0.69, it mixes slowly: weight 0.715, τ ≈ 280 steps, R̂ ≈ 1.3, which R̂ flags.)
#[test]
fn ensemble_bimodal_plain_stretch_warns_modes_not_mixing() {
    for d in [2usize, 6] {
        let target = Bimodal { d, c: 5.0 };
        let start = target.prior_draws(32, 1);
        let mut s = EnsembleSampler::new(
            Posterior(&target),
            config(vec![(Move::stretch(), 1.0)]).with_store_every(5),
            &start,
            1,
        )
        .unwrap();
        s.run_to(20_000).unwrap();
        let dr = s.chain().chain(400, 1, false).unwrap();
        let w = Bimodal::weight_of_first(&dr);
        let sum = s.summary(400).unwrap();
        let acc = s.acceptance_fraction().iter().sum::<f64>() / 32.0;
        println!(
            "plain stretch {d}-D: weight {w:.3}, acceptance {acc:.2}, τ {:.0}",
            sum.autocorr.max()
        );
        let warning = sum
            .warnings
            .iter()
            .find(|w| matches!(w, SamplerWarning::ModesNotMixing { .. }));
        let warning =
            warning.unwrap_or_else(|| panic!("no mode warning in {d}-D: {:?}", sum.warnings));
        println!("  {warning}");
        assert!(
            (w - Bimodal::W1).abs() > 0.1,
            "the plain ensemble unexpectedly mixed: {w}"
        );
    }
}

/// emcee `test_proposal.py` style: sample a 3-D standard normal with each move, thin by ≈ 2 τ,
/// and KS-test the first coordinate against Φ. A correct target must pass (p > 0.01) and a
/// wrong one — the same sampler on N(0, 1.2²) tested against Φ — must fail (p < 10⁻³); with
/// ≈ 5 000 nearly independent draws the expected KS distance 0.044 gives p ≈ 10⁻⁸.
/// Acceptance must lie in (0.1, 0.9), |mean| < 0.08 and |sd − 1| < 0.05 (emcee's bounds).
#[test]
fn ensemble_ks_correct_target_passes_wrong_target_fails() {
    let p = 1.0 / 1.44;
    let wide = Gaussian {
        mean: vec![0.0; 3],
        prec: vec![p, 0.0, 0.0, 0.0, p, 0.0, 0.0, 0.0, p],
        cov: vec![],
    };
    for (i, mv) in [
        Move::stretch(),
        Move::differential_evolution(),
        Move::snooker(),
        Move::student_t(),
    ]
    .into_iter()
    .enumerate()
    {
        let name = mv.name();
        for (wrong, target) in [(false, std_normal(3)), (true, wide.clone())] {
            let start = ball(&[0.0; 3], &[0.5; 3], 32, 40 + i as u64);
            let mut s = EnsembleSampler::new(
                &target,
                config(vec![(mv.clone(), 1.0)]),
                &start,
                40 + i as u64,
            )
            .unwrap();
            s.run_to(16_000).unwrap();
            let tau = s.autocorr_time(1000).max();
            let thin = (2.0 * tau).ceil() as usize;
            let x = s.chain().chain(1000, thin, true).unwrap().column(0);
            let (d, p) = ks_normal(&x, 0.0, 1.0);
            let (m, sd) = mean_sd(&x);
            let acc = s.acceptance_fraction().iter().sum::<f64>() / 32.0;
            println!("{name} {}: n = {}, τ = {tau:.1}, KS D = {d:.4}, p = {p:.2e}, mean {m:.3}, sd {sd:.3}, acc {acc:.2}", if wrong { "wrong" } else { "right" }, x.len());
            assert!(acc > 0.1 && acc < 0.9);
            if wrong {
                assert!(p < 1e-3, "{name}: the wrong target passed KS (p = {p})");
            } else {
                assert!(p > 0.01, "{name}: the correct target failed KS (p = {p})");
                assert!(
                    m.abs() < 0.08 && (sd - 1.0).abs() < 0.05,
                    "{name}: mean {m}, sd {sd}"
                );
            }
        }
    }
}

/// The snooker move against the truth: standard normals in 2, 5 and 10-D must have variance
/// 1.00 ± 0.03 (pooled over coordinates). Runs of ≈ 200 τ give an MC error of the pooled variance
/// of 0.5–0.8 %, so ±0.03 is ≥ 4σ. The same check must FAIL for a snooker move with emcee
/// 3.1.6's halved Jacobian exponent (variance 0.79, 0.62, 0.56 here): the test can tell.
#[test]
fn ensemble_snooker_variance_matches_truth() {
    for (d, steps) in [(2usize, 8000u64), (5, 16_000), (10, 30_000)] {
        let t = std_normal(d);
        let nw = 4 * d.max(4);
        for (mv, good) in [(Move::snooker(), true), (Move::SnookerHalfJacobian, false)] {
            let start = ball(&vec![0.0; d], &vec![1.0; d], nw, 50 + d as u64);
            let mut s = EnsembleSampler::new(
                &t,
                config(vec![(mv.clone(), 1.0)]).with_store_every(5),
                &start,
                50 + d as u64,
            )
            .unwrap();
            s.run_to(steps).unwrap();
            let dr = s.chain().chain(100, 1, false).unwrap();
            let mut v = 0.0;
            let mut rel2 = 0.0;
            for k in 0..d {
                let (_, _, sd, rel) = moments(&dr, k);
                v += sd * sd / d as f64;
                rel2 += rel * rel / (d * d) as f64;
            }
            let tau = s.autocorr_time(100).max();
            println!(
                "{} {d}-D: variance {v:.4} ± {:.4}, τ {tau:.0} steps ({:.0} τ)",
                mv.name(),
                rel2.sqrt() * v,
                steps as f64 / tau
            );
            if good {
                assert!((v - 1.0).abs() < 0.03, "snooker {d}-D variance {v}");
            } else {
                assert!(
                    (v - 1.0).abs() > 0.1,
                    "the halved Jacobian went unnoticed in {d}-D: {v}"
                );
            }
        }
    }
}

/// Log evidence of a Gaussian likelihood (σ = 0.5, 3-D) under a uniform prior on [−5, 5]³
/// (ln Z = −3 ln 10, truncation < 10⁻¹⁵) and under a N(0, 2²) prior (ln Z = ln N(μ; 0, 4.25 I)),
/// by thermodynamic integration and stepping-stone over a 10-rung ladder (adapted for 1 000
/// steps, 5 000 kept). Tolerance: |ln Z − truth| < 3 × the reported uncertainty, and the
/// uncertainty must be < 0.03 so the check has teeth. (Over 20 seeds the reported uncertainties
/// gave mean z² of 0.8 (SS) and 0.8 (TI): calibrated, slightly conservative.)
#[test]
fn tempered_evidence_matches_analytic() {
    let targets = [
        GaussEvidence {
            mu: vec![0.5, -0.3, 1.0],
            sigma: 0.5,
            prior: EvidencePrior::Uniform(5.0),
        },
        GaussEvidence {
            mu: vec![1.0, -1.0, 0.5],
            sigma: 0.5,
            prior: EvidencePrior::Normal(2.0),
        },
    ];
    for (i, t) in targets.iter().enumerate() {
        let (nt, nw) = (10, 24);
        let init: Vec<Vec<Vec<f64>>> = (0..nt).map(|k| t.prior_draws(nw, 60 + k as u64)).collect();
        let cfg = TemperedConfig::default().with_adaptation(LadderAdaptation {
            lag: 1000.0,
            time: 50.0,
            stop_after: 1000,
        });
        let mut pt = ParallelTempering::new(
            t,
            cfg,
            Ladder::for_dim(3, nt).unwrap(),
            &init,
            61 + i as u64,
        )
        .unwrap();
        pt.run_to(6000).unwrap();
        let truth = t.log_z();
        for method in [
            EvidenceMethod::ThermodynamicIntegration,
            EvidenceMethod::SteppingStone,
        ] {
            let ev = pt.evidence(method, 1000).unwrap();
            let z = (ev.log_z - truth) / ev.uncertainty;
            println!("{method:?} prior {i}: ln Z = {:.4} ± {:.4} (mc {:.4}, disc {:.4}), truth {truth:.4}, z = {z:+.2}", ev.log_z, ev.uncertainty, ev.monte_carlo_error, ev.discretisation_error);
            assert!(z.abs() < 3.0, "{method:?}: {} vs {truth}", ev.log_z);
            assert!(
                ev.uncertainty < 0.03,
                "uncertainty {} too large to test anything",
                ev.uncertainty
            );
        }
        // The ladder changed during adaptation: a window that includes it is refused.
        assert!(matches!(
            pt.evidence(EvidenceMethod::SteppingStone, 500),
            Err(McmcError::Evidence { .. })
        ));
    }
    // Stepping-stone needs a prior rung; TI extrapolates without one.
    let t = &targets[1];
    let ladder = Ladder::geometric(6, 200.0, false).unwrap();
    let init: Vec<Vec<Vec<f64>>> = (0..6).map(|k| t.prior_draws(24, 70 + k as u64)).collect();
    let mut pt = ParallelTempering::new(t, TemperedConfig::default(), ladder, &init, 7).unwrap();
    pt.run_to(300).unwrap();
    let e = pt
        .evidence(EvidenceMethod::SteppingStone, 100)
        .err()
        .unwrap();
    assert!(e.to_string().contains("β = 0"), "{e}");
    assert!(pt
        .evidence(EvidenceMethod::ThermodynamicIntegration, 100)
        .is_ok());
}

/// Tempered runs are independent of the thread count and resume bit-identically.
#[test]
fn tempered_resume_and_threads_bit_identical() {
    let t = Bimodal { d: 2, c: 3.0 };
    let init: Vec<Vec<Vec<f64>>> = (0..4).map(|k| t.prior_draws(8, 80 + k as u64)).collect();
    let cfg = TemperedConfig::default()
        .with_moves(
            MoveSet::new(vec![
                (Move::stretch(), 0.5),
                (Move::differential_evolution(), 0.5),
            ])
            .unwrap(),
        )
        .with_adaptation(LadderAdaptation {
            lag: 100.0,
            time: 10.0,
            stop_after: 150,
        })
        .with_store_all_temperatures(true);
    let ladder = Ladder::for_dim(2, 4).unwrap();
    let mut full = ParallelTempering::new(
        &t,
        cfg.clone().with_parallelism(Parallelism::Serial),
        ladder.clone(),
        &init,
        5,
    )
    .unwrap();
    full.run_to(200).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(3)
        .build()
        .unwrap();
    let threaded = pool.install(|| {
        let mut p = ParallelTempering::new(
            &t,
            cfg.clone().with_parallelism(Parallelism::Threads),
            ladder.clone(),
            &init,
            5,
        )
        .unwrap();
        p.run_to(200).unwrap();
        p.checkpoint()
    });
    assert!(
        threaded.state == *full.state() && threaded.history == *full.history(),
        "threads changed the tempered run"
    );
    let mut first = ParallelTempering::new(&t, cfg, ladder, &init, 5).unwrap();
    first.run_to(120).unwrap();
    let json = first.checkpoint().to_json().unwrap();
    let mut resumed =
        ParallelTempering::from_checkpoint(&t, TemperedCheckpoint::from_json(&json).unwrap())
            .unwrap();
    resumed.run_to(200).unwrap();
    assert!(
        resumed.state() == full.state() && resumed.history() == full.history(),
        "resumed tempered run differs"
    );
    assert!(full.history().chain(3).is_some());
}

/// Adaptive Metropolis on a correlated 3-D Gaussian (condition number 100): means within
/// 3 MCSE, sds within 5 %; resuming from a saved state is bit-identical.
#[test]
fn adaptive_metropolis_gaussian_moments_and_resume() {
    let t = correlated_gaussian(3, 100.0, 90);
    let sds: Vec<f64> = (0..3).map(|i| t.cov[i * 3 + i].sqrt()).collect();
    let cfg = AdaptiveMetropolisConfig::new(vec![0.5; 3]);
    let mut am = AdaptiveMetropolis::new(&t, cfg.clone(), &t.mean, 3).unwrap();
    am.run_to(200_000).unwrap();
    let d = am.chain().chain(5000, 1, false).unwrap();
    for k in 0..3 {
        let (m, mcse, sd, _) = moments(&d, k);
        let z = (m - t.mean[k]) / mcse;
        println!(
            "AM x{k}: mean {m:.3} ± {mcse:.3} (z {z:+.2}), sd {sd:.3} / {:.3}",
            sds[k]
        );
        assert!(z.abs() < 3.0 && (sd / sds[k] - 1.0).abs() < 0.05);
    }
    let acc = am.acceptance_fraction();
    assert!(acc > 0.1 && acc < 0.6, "acceptance {acc}");
    // Resume.
    let mut a = AdaptiveMetropolis::new(&t, cfg.clone(), &t.mean, 4).unwrap();
    a.run_to(700).unwrap();
    let saved = serde_json::to_string(a.state()).unwrap();
    a.run_to(1000).unwrap();
    let mut b = AdaptiveMetropolis::resume(&t, cfg, serde_json::from_str(&saved).unwrap()).unwrap();
    b.run_to(1000).unwrap();
    assert_eq!(a.state(), b.state());
    assert_eq!(
        b.chain().chain(0, 1, true).unwrap().as_slice(),
        a.chain().chain(700, 1, true).unwrap().as_slice()
    );
}

/// Calibration run behind the evidence test's claim (mean z² of the reported uncertainty).
#[test]
#[ignore]
fn calibration_evidence_z_scores() {
    let t = GaussEvidence {
        mu: vec![1.0, -1.0, 0.5],
        sigma: 0.5,
        prior: EvidencePrior::Normal(2.0),
    };
    let truth = t.log_z();
    for adapt in [false, true] {
        let (mut zt, mut zs, mut et, mut es, mut n) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for seed in 0..20u64 {
            let nt = 10;
            let nw = 24;
            let init: Vec<Vec<Vec<f64>>> = (0..nt)
                .map(|k| t.prior_draws(nw, 100 * seed + k as u64))
                .collect();
            let mut cfg = TemperedConfig::default();
            if adapt {
                cfg = cfg.with_adaptation(LadderAdaptation {
                    lag: 1000.0,
                    time: 50.0,
                    stop_after: 1000,
                });
            }
            let mut pt =
                ParallelTempering::new(&t, cfg, Ladder::for_dim(3, nt).unwrap(), &init, seed)
                    .unwrap();
            pt.run_to(6000).unwrap();
            let ti = pt
                .evidence(EvidenceMethod::ThermodynamicIntegration, 1000)
                .unwrap();
            let ss = pt.evidence(EvidenceMethod::SteppingStone, 1000).unwrap();
            zt += ((ti.log_z - truth) / ti.uncertainty).powi(2);
            zs += ((ss.log_z - truth) / ss.uncertainty).powi(2);
            et += ti.log_z - truth;
            es += ss.log_z - truth;
            n += 1.0;
        }
        println!(
            "adapt {adapt}: TI mean err {:.4} z² {:.2}; SS mean err {:.4} z² {:.2}",
            et / n,
            zt / n,
            es / n,
            zs / n
        );
    }
}

/// Ad-hoc measurements for the report, not a test of anything (no timing is asserted):
/// `cargo test --release -p cuticle --lib measure_ -- --ignored --nocapture`.
#[test]
#[ignore]
fn measure_overhead_and_ess_per_second() {
    use std::hint::black_box;
    use std::time::Instant;
    struct Cheap;
    impl LogDensity for Cheap {
        fn dim(&self) -> usize {
            10
        }
        fn log_density(&self, x: &[f64]) -> f64 {
            -0.5 * x.iter().map(|v| v * v).sum::<f64>()
        }
    }
    // Cost of the target alone.
    let x: Vec<f64> = (0..10).map(|i| 0.1 * i as f64).collect();
    let t0 = Instant::now();
    let mut acc = 0.0;
    for i in 0..10_000_000 {
        let mut y = black_box(x.clone());
        y[0] = i as f64 * 1e-9;
        acc += Cheap.log_density(black_box(&y));
    }
    black_box(acc);
    let eval_ns = t0.elapsed().as_secs_f64() / 1e7 * 1e9;
    println!("cheap 10-D target incl. a 10-element Vec clone: {eval_ns:.1} ns per evaluation");
    for par in [Parallelism::Serial, Parallelism::Threads] {
        for mv in [
            Move::stretch(),
            Move::differential_evolution(),
            Move::snooker(),
        ] {
            for store in [true, false] {
                let nw = 40;
                let start = ball(&[0.0; 10], &[1.0; 10], nw, 1);
                let cfg = config(vec![(mv.clone(), 1.0)])
                    .with_parallelism(par)
                    .with_store_chain(store);
                let mut s = EnsembleSampler::new(Cheap, cfg, &start, 1).unwrap();
                s.run_to(500).unwrap();
                let n = 20_000u64;
                let t0 = Instant::now();
                s.run_to(500 + n).unwrap();
                let per = t0.elapsed().as_secs_f64() / (n as f64 * nw as f64) * 1e9;
                println!("{par:?} {:<22} store {store:<5}: {per:6.1} ns per walker step (sampler + target)", mv.name());
            }
        }
    }
    // ESS per second on the correlated 10-D Gaussian (condition number 1e3).
    let t = correlated_gaussian(10, 1e3, 11);
    let sds: Vec<f64> = (0..10).map(|i| t.cov[i * 10 + i].sqrt()).collect();
    let t0 = Instant::now();
    let mut acc = 0.0;
    for i in 0..2_000_000 {
        let mut y = black_box(t.mean.clone());
        y[0] += i as f64 * 1e-9;
        acc += t.log_density(black_box(&y));
    }
    black_box(acc);
    println!(
        "10-D Gaussian target: {:.1} ns per evaluation",
        t0.elapsed().as_secs_f64() / 2e6 * 1e9
    );
    for mv in [Move::stretch(), Move::differential_evolution()] {
        let nw = 32;
        let n = 50_000u64;
        let start = ball(&t.mean, &sds, nw, 3);
        let mut s = EnsembleSampler::new(
            &t,
            config(vec![(mv.clone(), 1.0)])
                .with_parallelism(Parallelism::Serial)
                .with_store_every(5),
            &start,
            3,
        )
        .unwrap();
        let t0 = Instant::now();
        s.run_to(n).unwrap();
        let el = t0.elapsed().as_secs_f64();
        let discard = 1000; // stored rows = 5 000 steps
        let d = s.chain().chain(discard, 1, false).unwrap();
        let kept = (n - 5000) as f64;
        let ess_bulk = (0..10)
            .map(|k| super::diagnostics::ess_bulk(&d.traces(k)))
            .fold(f64::INFINITY, f64::min);
        let tau = s.autocorr_time(discard).max();
        let ess_emcee = kept * nw as f64 / tau;
        let frac = kept / n as f64;
        println!(
            "{:<22}: {n} steps × {nw} walkers in {el:.3} s; τ_max = {tau:.1} steps; ESS (n·W/τ) = {ess_emcee:.0} → {:.0} ESS/s; min bulk-ESS = {ess_bulk:.0} → {:.0} ESS/s (time of the kept part)",
            mv.name(),
            ess_emcee / (el * frac),
            ess_bulk / (el * frac)
        );
    }
}

/// A reservation large enough to be mapped ahead by the background thread
/// (`prefault_in_background`, 16 MiB and up): values written while it runs read back intact,
/// step by step.
#[test]
fn chain_reserved_storage_mapped_ahead_keeps_every_value() {
    let (walkers, dim, steps) = (64, 16, 5000); // 41 MB of positions
    let mut c = super::ensemble::Chain::new(walkers, dim, 0);
    c.reserve_steps(steps);
    let value = |s: usize, k: usize| (s * 7919 + k) as f64 * 0.5;
    let mut pos = vec![0.0; walkers * dim];
    let mut lp = vec![0.0; walkers];
    for s in 0..steps {
        for (k, p) in pos.iter_mut().enumerate() {
            *p = value(s, k);
        }
        for (k, l) in lp.iter_mut().enumerate() {
            *l = -value(s, k);
        }
        c.push(&pos, &lp);
    }
    assert_eq!(c.n_steps(), steps);
    let all = c.chain(0, 1, false).unwrap();
    let all = all.as_slice();
    for s in (0..steps).step_by(97).chain([steps - 1]) {
        for k in 0..walkers * dim {
            assert_eq!(
                all[s * walkers * dim + k],
                value(s, k),
                "step {s}, entry {k}"
            );
        }
    }
}
