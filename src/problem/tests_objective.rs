//! Tests of the objective: priors, losses, noise scale, ties, least-squares view, gradient,
//! transforms, the LM on it, and sampling it.

use super::*;
use crate::registry::Registry;
use crate::solve::lm::{BoundState, LeastSquaresProblem, LmSettings, MissingStderr};
use crate::solve::mcmc::{EnsembleConfig, EnsembleSampler, LogDensity, LogPosterior};
use cuticle_models::forward_eval;
use cuticle_models::model::{
    check_shapes, Capabilities, Geometry, Input, Model, ModelError, OutputSpec, ParamSpec,
};
use cuticle_models::scalar::Real;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

/// Counts evaluations of [`Quad`] (per test instance, so parallel tests do not interfere).
struct Quad {
    evals: AtomicUsize,
}

const QUAD_PARAMS: [ParamSpec; 3] = [
    ParamSpec::new("a", "a", "–", 0.0, -10.0, 10.0, "offset"),
    ParamSpec::new("b", "b", "–", 1.0, -5.0, 5.0, "slope"),
    ParamSpec::new("c", "c", "–", 1.0, 0.1, 10.0, "curvature"),
];
const QUAD_OUT: [OutputSpec; 1] = [OutputSpec::new("y", "–", "a + b t + c t²")];

impl Quad {
    fn eval_t<T: Real>(
        &self,
        p: &[T],
        geoms: &[Geometry],
        out: &mut [T],
    ) -> Result<(), ModelError> {
        check_shapes("quad", p, 3, geoms, out, 1)?;
        self.evals.fetch_add(1, Ordering::Relaxed);
        for (o, g) in out.iter_mut().zip(geoms) {
            let t = g.theta_i;
            *o = p[0] + p[1] * t + p[2] * (t * t);
        }
        Ok(())
    }
}

impl Model for Quad {
    fn id(&self) -> &'static str {
        "quad"
    }
    fn summary(&self) -> &'static str {
        "test: y = a + b t + c t²"
    }
    fn params(&self) -> &'static [ParamSpec] {
        &QUAD_PARAMS
    }
    fn inputs(&self) -> &'static [Input] {
        &[Input::ThetaI]
    }
    fn outputs(&self) -> &'static [OutputSpec] {
        &QUAD_OUT
    }
    fn capabilities(&self) -> Capabilities {
        Capabilities::default()
    }
    forward_eval!();
}

/// Seeded normal deviates (LCG + Box–Muller; no rand dependency in tests).
fn normals(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1);
    let mut u = || {
        s = s
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((s >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    (0..n)
        .map(|_| (-2.0 * u().ln()).sqrt() * (2.0 * std::f64::consts::PI * u()).cos())
        .collect()
}

/// 31 points of y = 1 + 2t + 0.5t² with σ = 0.1 noise; `outlier` adds +3 to point 10.
fn quad_problem(roles: Vec<Role>, outlier: bool) -> (Arc<Quad>, FitProblem) {
    let m = Arc::new(Quad {
        evals: AtomicUsize::new(0),
    });
    let e = normals(31, 7);
    let obs: Vec<Observation> = (0..31)
        .map(|i| {
            let t = 0.05 * i as f64;
            let mut v = 1.0 + 2.0 * t + 0.5 * t * t + 0.1 * e[i];
            if outlier && i == 10 {
                v += 3.0;
            }
            Observation {
                geom: Geometry {
                    theta_i: t,
                    wavelength_nm: 550.0,
                    ..Default::default()
                },
                output: 0,
                value: v,
                sigma: 0.1,
            }
        })
        .collect();
    let p = FitProblem::new(m.clone(), obs, roles).unwrap();
    (m, p)
}

fn free3() -> Vec<Role> {
    vec![Role::Free(0.5), Role::Free(1.0), Role::Free(1.0)]
}

fn lsq_cost(o: &Objective, x: &[f64]) -> f64 {
    let mut r = vec![0.0; LeastSquaresProblem::n_residuals(o)];
    LeastSquaresProblem::residuals(o, x, &mut r).unwrap();
    0.5 * r.iter().map(|v| v * v).sum::<f64>()
}

/// The full objective: Huber loss, fitted noise scale, a prior of every family.
fn rich_objective() -> Objective {
    let (_, p) = quad_problem(free3(), true);
    Objective::new(p)
        .with_loss(Loss::huber(1.5))
        .unwrap()
        .with_prior("a", Prior::normal(1.0, 2.0).unwrap())
        .unwrap()
        .with_prior("b", Prior::truncated_normal(2.0, 1.0, -1.0, 4.0).unwrap())
        .unwrap()
        .with_prior("c", Prior::log_normal(0.0, 1.0).unwrap())
        .unwrap()
        .with_noise(Noise::Scale {
            prior: Prior::half_cauchy(1.0).unwrap(),
            start: 1.0,
        })
        .unwrap()
}

#[test]
fn objective_lsq_cost_is_neg_log_posterior_up_to_constant() {
    // Without a fitted noise scale, ½‖rows‖² + ln posterior is constant: LM minimises −ln post.
    for loss in [
        Loss::Linear,
        Loss::huber(1.0),
        Loss::cauchy(2.0),
        Loss::soft_l1(0.5),
    ] {
        let (_, p) = quad_problem(free3(), true);
        let o = Objective::new(p)
            .with_loss(loss)
            .unwrap()
            .with_prior("a", Prior::normal(1.0, 2.0).unwrap())
            .unwrap()
            .with_prior("b", Prior::half_cauchy(3.0).unwrap())
            .unwrap()
            .with_prior("c", Prior::log_normal(0.0, 1.0).unwrap())
            .unwrap();
        assert_eq!(LeastSquaresProblem::n_residuals(&o), 31 + 3);
        let pts = [
            [0.5, 1.0, 1.0],
            [1.2, 2.5, 0.3],
            [-3.0, 0.1, 7.0],
            [0.9, 2.0, 0.5],
        ];
        let c0 = lsq_cost(&o, &pts[0]) + o.log_posterior(&pts[0]);
        for x in &pts {
            let c = lsq_cost(&o, x) + o.log_posterior(x);
            assert!(
                (c - c0).abs() < 1e-9 * c0.abs().max(1.0),
                "{loss:?} {x:?}: {c} vs {c0}"
            );
        }
    }
    // With the noise pinned at s, the same holds at that s.
    let o = rich_objective();
    let pts = [
        [0.5, 1.0, 1.0, 0.3],
        [1.2, 2.5, 0.3, 0.3],
        [-3.0, 0.1, 7.0, 0.3],
    ];
    let c0 = lsq_cost(&o, &pts[0]) + o.log_posterior(&pts[0]);
    for x in &pts {
        let c = lsq_cost(&o, x) + o.log_posterior(x);
        assert!((c - c0).abs() < 1e-9 * c0.abs().max(1.0));
    }
}

#[test]
fn objective_gradient_and_lsq_jacobian_match_finite_differences() {
    let o = rich_objective();
    let n = o.dim();
    assert_eq!(o.names()[3], NOISE_PARAM_NAME);
    for x in [
        [0.5, 1.0, 1.0, 0.1],
        [1.3, 2.2, 0.4, -1.5],
        [-0.4, 3.5, 2.0, 0.9],
    ] {
        let mut g = vec![0.0; n];
        let f = o.neg_log_posterior_gradient(&x, &mut g).unwrap();
        assert!((f + o.log_posterior(&x)).abs() < 1e-12 * f.abs());
        for j in 0..n {
            let h = 1e-6 * x[j].abs().max(1e-2);
            let (mut xp, mut xm) = (x, x);
            xp[j] += h;
            xm[j] -= h;
            let fd = -(o.log_posterior(&xp) - o.log_posterior(&xm)) / (2.0 * h);
            assert!(
                (g[j] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                "x {x:?} j {j}: {} vs {fd}",
                g[j]
            );
        }
        // Least-squares rows and their Jacobian.
        let m = LeastSquaresProblem::n_residuals(&o);
        let (mut r, mut jac) = (vec![0.0; m], vec![0.0; m * n]);
        LeastSquaresProblem::jacobian(&o, &x, &mut r, &mut jac).unwrap();
        for j in 0..n {
            let h = 1e-6 * x[j].abs().max(1e-2);
            let (mut xp, mut xm) = (x, x);
            xp[j] += h;
            xm[j] -= h;
            let (mut rp, mut rm) = (vec![0.0; m], vec![0.0; m]);
            LeastSquaresProblem::residuals(&o, &xp, &mut rp).unwrap();
            LeastSquaresProblem::residuals(&o, &xm, &mut rm).unwrap();
            for i in 0..m {
                let fd = (rp[i] - rm[i]) / (2.0 * h);
                assert!(
                    (jac[i * n + j] - fd).abs() < 1e-6 * (1.0 + fd.abs()),
                    "row {i} col {j}: {} vs {fd}",
                    jac[i * n + j]
                );
            }
        }
    }
}

#[test]
fn objective_outside_support_is_minus_infinity_without_model_evaluation() {
    let (m, p) = quad_problem(free3(), false);
    let o = Objective::new(p)
        .with_prior("b", Prior::uniform(0.0, 3.0).unwrap())
        .unwrap()
        .with_prior("c", Prior::log_normal(0.0, 1.0).unwrap())
        .unwrap();
    assert_eq!(o.lower()[1], 0.0);
    assert_eq!(o.upper()[1], 3.0);
    let before = m.evals.load(Ordering::Relaxed);
    for x in [
        [0.5, 3.5, 1.0],  // outside the uniform prior
        [0.5, 1.0, 0.05], // below c's physical range (0.1)
        [11.0, 1.0, 1.0], // above a's physical range
        [0.5, -0.1, 1.0],
    ] {
        assert_eq!(o.log_posterior(&x), f64::NEG_INFINITY, "{x:?}");
        assert_eq!(LogDensity::log_density(&o, &x), f64::NEG_INFINITY);
        assert_eq!(LogPosterior::log_prior(&o, &x), f64::NEG_INFINITY);
    }
    assert_eq!(
        m.evals.load(Ordering::Relaxed),
        before,
        "the model was evaluated"
    );
    assert!(o.log_posterior(&[0.5, 1.0, 1.0]).is_finite());
    assert!(m.evals.load(Ordering::Relaxed) > before);
    assert!(o.log_posterior(&[f64::NAN, 1.0, 1.0]).is_nan());
}

#[test]
fn objective_prior_is_normalised_over_the_box_in_x_and_in_u() {
    // a: truncated by the box [−10, 10] of a normal; b: implicit uniform; c: log-normal ∩ [0.1, 10].
    let (_, p) = quad_problem(free3(), false);
    let o = Objective::new(p)
        .with_prior("a", Prior::normal(8.0, 3.0).unwrap())
        .unwrap()
        .with_prior("c", Prior::log_normal(0.0, 1.0).unwrap())
        .unwrap();
    assert!(o.prior_is_proper());
    let u = o.unconstrained();
    let base = [0.5, 1.0, 1.0];
    let ub = o.to_u(&base);
    for j in 0..3 {
        // ln p_j(base_j), the normalised marginal prior density of parameter j.
        let lpj = match o.prior(j) {
            Some(pr) => pr.ln_pdf(base[j]) - pr.ln_mass(o.lower()[j], o.upper()[j]),
            None => -(o.upper()[j] - o.lower()[j]).ln(),
        };
        // ∫ exp(π(x) − π(base)) dx_j over the box = 1/p_j(base) when p_j is normalised.
        let (lo, hi) = (o.lower()[j], o.upper()[j]);
        let n = 200_000;
        let h = (hi - lo) / n as f64;
        let mut total = 0.0;
        for i in 0..=n {
            let mut v = base;
            v[j] = lo + h * i as f64;
            let w = if i == 0 || i == n { 0.5 } else { 1.0 };
            total += w * (o.log_prior(&v) - o.log_prior(&base)).exp();
        }
        assert!(
            (total * h * lpj.exp() - 1.0).abs() < 1e-6,
            "param {j}: {}",
            total * h * lpj.exp()
        );
        // The same in u over ℝ, with the transform's Jacobian term.
        let lim = 40.0;
        let h = 2.0 * lim / n as f64;
        let ref_u = LogPosterior::log_prior(&u, &ub);
        let mut total = 0.0;
        for i in 0..=n {
            let mut v = ub.clone();
            v[j] = -lim + h * i as f64;
            let w = if i == 0 || i == n { 0.5 } else { 1.0 };
            total += w * (LogPosterior::log_prior(&u, &v) - ref_u).exp();
        }
        let lpu = lpj + o.transforms()[j].ln_jacobian(ub[j]);
        assert!((total * h * lpu.exp() - 1.0).abs() < 1e-6, "u param {j}");
    }
}

#[test]
fn objective_fit_with_normal_prior_matches_closed_form_map() {
    // Linear-Gaussian model: the posterior mode solves (AᵀA/σ² + P) θ = Aᵀy/σ² + P μ.
    let (_, p) = quad_problem(free3(), false);
    let obs = p.observations().to_vec();
    let o = Objective::new(p)
        .with_prior("a", Prior::normal(0.9, 0.05).unwrap())
        .unwrap()
        .with_prior("b", Prior::normal(2.1, 0.2).unwrap())
        .unwrap();
    let fit = o.fit(None, &LmSettings::default()).unwrap();
    assert!(
        fit.report.termination.is_success(),
        "{:?}",
        fit.report.termination
    );
    assert!(
        fit.missing_reasons.iter().all(Option::is_none),
        "{:?}",
        fit.missing_reasons
    );
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut aty = nalgebra::Vector3::<f64>::zeros();
    for ob in &obs {
        let t = ob.geom.theta_i;
        let a = nalgebra::Vector3::new(1.0, t, t * t) / ob.sigma;
        ata += a * a.transpose();
        aty += a * (ob.value / ob.sigma);
    }
    ata[(0, 0)] += 1.0 / 0.05f64.powi(2);
    ata[(1, 1)] += 1.0 / 0.2f64.powi(2);
    aty[0] += 0.9 / 0.05f64.powi(2);
    aty[1] += 2.1 / 0.2f64.powi(2);
    let theta = ata.lu().solve(&aty).unwrap();
    for j in 0..3 {
        assert!(
            (fit.report.x[j] - theta[j]).abs() < 1e-9,
            "{j}: {} vs {}",
            fit.report.x[j],
            theta[j]
        );
    }
    // The covariance of a linear-Gaussian posterior is (AᵀA/σ² + P)⁻¹ (before χ²/dof scaling).
    let cov = ata.try_inverse().unwrap();
    let s2 = fit.report.sigma2.unwrap();
    let c = fit.report.covariance.as_ref().unwrap();
    for j in 0..3 {
        assert!((c[j][j] / s2 / cov[(j, j)] - 1.0).abs() < 1e-8);
    }
    assert!(fit.missing_reasons.iter().all(Option::is_none));
}

#[test]
fn objective_fitted_noise_scale_is_profiled_exactly() {
    // Uniform prior on s: d/du[ℓ + ln p + u] = χ²/s² − n + 1 = 0 ⇒ s² = χ²/(n − 1).
    let (_, p) = quad_problem(free3(), false);
    let o = Objective::new(p)
        .with_noise(Noise::Scale {
            prior: Prior::uniform(1e-3, 1e3).unwrap(),
            start: 1.0,
        })
        .unwrap();
    assert_eq!(o.dim(), 4);
    let fit = o.fit(None, &LmSettings::default()).unwrap();
    let s = fit.noise_scale.unwrap();
    assert!(
        (s * s - fit.chi2 / 30.0).abs() < 1e-9 * s * s,
        "{s} vs {}",
        (fit.chi2 / 30.0).sqrt()
    );
    assert_eq!(fit.report.params[3].missing, Some(MissingStderr::Fixed));
    assert!(fit.missing_reasons[3]
        .as_ref()
        .unwrap()
        .contains("profiled"));
    // The gradient vanishes at the joint optimum.
    let mut g = vec![0.0; 4];
    o.neg_log_posterior_gradient(&fit.report.x, &mut g).unwrap();
    assert!(g.iter().all(|v| v.abs() < 1e-6), "{g:?}");
    // With priors the rounds alternate to the joint mode: the gradient vanishes there too.
    let o = rich_objective();
    let fit = o.fit(None, &LmSettings::default()).unwrap();
    o.neg_log_posterior_gradient(&fit.report.x, &mut g).unwrap();
    assert!(g.iter().all(|v| v.abs() < 1e-5), "{g:?}");
}

#[test]
fn objective_robust_loss_resists_outlier() {
    let truth = [1.0, 2.0, 0.5];
    let err = |x: &[f64]| (0..3).map(|j| (x[j] - truth[j]).abs()).fold(0.0, f64::max);
    let (_, p) = quad_problem(free3(), true);
    let plain = Objective::new(p).fit(None, &LmSettings::default()).unwrap();
    for loss in [Loss::huber(1.0), Loss::cauchy(1.0), Loss::soft_l1(1.0)] {
        let (_, p) = quad_problem(free3(), true);
        let o = Objective::new(p).with_loss(loss).unwrap();
        let fit = o.fit(None, &LmSettings::default()).unwrap();
        assert!(fit.report.termination.is_success());
        // The robust cost is minimised: its gradient vanishes.
        let mut g = vec![0.0; 3];
        o.neg_log_posterior_gradient(&fit.report.x, &mut g).unwrap();
        assert!(g.iter().all(|v| v.abs() < 1e-6), "{loss:?}: {g:?}");
        assert!(
            err(&fit.report.x) < 0.5 * err(&plain.report.x),
            "{loss:?}: {} vs plain {}",
            err(&fit.report.x),
            err(&plain.report.x)
        );
    }
}

#[test]
fn objective_reports_why_at_bound_error_bar_is_missing() {
    // Truth a = 1; force a ≤ 0.5: it ends at its upper bound.
    let (_, mut p) = quad_problem(free3(), false);
    p.set_bounds("a", -1.0, 0.5).unwrap();
    let o = Objective::new(p);
    let fit = o
        .fit(Some(&[0.0, 1.0, 1.0]), &LmSettings::default())
        .unwrap();
    assert_eq!(fit.report.params[0].bound, BoundState::AtUpper);
    assert_eq!(fit.report.params[0].missing, Some(MissingStderr::AtBound));
    let why = fit.missing_reasons[0].as_ref().unwrap();
    assert!(
        why.contains("upper bound 0.5") && why.contains("not a stationary point"),
        "{why}"
    );
    assert!(fit.report.params[1].stderr.is_some());
}

#[test]
fn objective_builder_rejects_inconsistent_settings() {
    let (_, p) = quad_problem(free3(), false);
    let o = Objective::new(p);
    let e = o
        .with_prior("zz", Prior::normal(0.0, 1.0).unwrap())
        .unwrap_err();
    assert!(e.to_string().contains("not a free parameter"), "{e}");
    let (_, p) = quad_problem(free3(), false);
    // Support [20, 30] misses c's bounds [0.1, 10].
    let e = Objective::new(p)
        .with_prior("c", Prior::uniform(20.0, 30.0).unwrap())
        .unwrap_err();
    assert!(matches!(e, ObjectiveError::Prior { .. }), "{e}");
    let (_, p) = quad_problem(free3(), false);
    // Start a = 0.5 outside a uniform prior on [2, 3].
    assert!(Objective::new(p)
        .with_prior("a", Prior::uniform(2.0, 3.0).unwrap())
        .is_err());
    let (_, p) = quad_problem(free3(), false);
    let o = Objective::new(p);
    assert!(o.with_loss(Loss::huber(-1.0)).is_err());
    let (_, p) = quad_problem(free3(), false);
    let e = Objective::new(p)
        .with_loss(Loss::cauchy(1.0))
        .unwrap()
        .with_noise(Noise::Scale {
            prior: Prior::half_cauchy(1.0).unwrap(),
            start: 1.0,
        })
        .unwrap_err();
    assert!(e.to_string().contains("Cauchy"), "{e}");
    let (_, p) = quad_problem(free3(), false);
    assert!(Objective::new(p)
        .with_noise(Noise::Scale {
            prior: Prior::normal(1.0, 1.0).unwrap(),
            start: 1.0
        })
        .is_err());
}

#[test]
fn problem_ties_follow_target_with_exact_jacobian() {
    // c = 0.25·b: y = a + b (t + 0.25 t²).
    let roles = vec![
        Role::Free(0.5),
        Role::Free(2.0),
        Role::Tied(Tie::ScaleOf {
            of: 1,
            factor: 0.25,
        }),
    ];
    let (_, p) = quad_problem(roles, false);
    assert_eq!(p.n_free(), 2);
    // c ∈ [0.1, 10] narrows b to [0.4, 5] (b's own range is [−5, 5]).
    assert_eq!(p.lower()[1], 0.4);
    assert_eq!(p.upper()[1], 5.0);
    let x = [0.7, 1.6];
    let mut pred = vec![0.0; 31];
    p.predict(&x, &mut pred).unwrap();
    let t = 0.05 * 7.0;
    assert!((pred[7] - (0.7 + 1.6 * t + 0.4 * t * t)).abs() < 1e-14);
    let (mut r, mut j) = (vec![0.0; 31], vec![0.0; 62]);
    p.residuals_jacobian(&x, &mut r, &mut j).unwrap();
    assert!((j[7 * 2 + 1] - (t + 0.25 * t * t) / 0.1).abs() < 1e-12);
    assert!((j[7 * 2] - 1.0 / 0.1).abs() < 1e-12);
    // Invalid ties.
    let m: Arc<dyn Model> = Arc::new(Quad {
        evals: AtomicUsize::new(0),
    });
    let obs = p.observations().to_vec();
    for (roles, what) in [
        (
            vec![
                Role::Fixed(0.5),
                Role::Free(1.0),
                Role::Tied(Tie::EqualTo(0)),
            ],
            "not free",
        ),
        (
            vec![
                Role::Free(0.5),
                Role::Free(1.0),
                Role::Tied(Tie::EqualTo(2)),
            ],
            "itself",
        ),
        (
            vec![
                Role::Free(0.5),
                Role::Free(1.0),
                Role::Tied(Tie::EqualTo(9)),
            ],
            "out of range",
        ),
        (
            vec![
                Role::Free(0.5),
                Role::Free(1.0),
                Role::Tied(Tie::ScaleOf { of: 1, factor: 0.0 }),
            ],
            "factor",
        ),
        (
            vec![
                Role::Free(0.5),
                Role::Free(-1.0),
                Role::Tied(Tie::ScaleOf { of: 1, factor: 1.0 }),
            ],
            "physical range",
        ),
    ] {
        let e = FitProblem::new(m.clone(), obs.clone(), roles).unwrap_err();
        assert!(e.to_string().contains(what), "{what}: {e}");
    }
}

#[test]
fn problem_ties_on_leaf_mirror_jacobian_matches_finite_differences() {
    let reg = Registry::builtin().unwrap();
    let m = reg.get("leaf_mirror").unwrap();
    let k_s = m.outputs().iter().position(|o| o.name == "brf_s").unwrap();
    let k_p = m.outputs().iter().position(|o| o.name == "brf_p").unwrap();
    let i_nw = FitProblem::param_index(m.as_ref(), "n_w").unwrap();
    let mut obs = Vec::new();
    for wl in [460.0, 660.0] {
        for i in 0..8 {
            let th = 5.0 + 8.0 * i as f64;
            for k in [k_s, k_p] {
                obs.push(Observation {
                    geom: Geometry::from_deg(th, th, 180.0, wl),
                    output: k,
                    value: 0.1,
                    sigma: 0.01,
                });
            }
        }
    }
    let roles: Vec<Role> = m
        .params()
        .iter()
        .map(|s| match s.name {
            "sigma_nm" => Role::Free(60.0),
            "n_w" => Role::Free(1.5),
            "k_l" => Role::PerBand(0.1),
            "n_sub" => Role::Tied(Tie::ScaleOf {
                of: i_nw,
                factor: 0.95,
            }),
            "thickness_nm" => Role::Fixed(400.0),
            _ => Role::Fixed(s.default),
        })
        .collect();
    let p = FitProblem::new(m, obs, roles).unwrap();
    assert_eq!(p.n_free(), 4);
    let x = [60.0, 1.5, 0.1, 0.2];
    let n = p.n_residuals();
    let (mut r, mut j) = (vec![0.0; n], vec![0.0; n * 4]);
    p.residuals_jacobian(&x, &mut r, &mut j).unwrap();
    for c in 0..4 {
        let h = 1e-6 * x[c].abs();
        let (mut xp, mut xm) = (x, x);
        xp[c] += h;
        xm[c] -= h;
        let (mut rp, mut rm) = (vec![0.0; n], vec![0.0; n]);
        p.residuals(&xp, &mut rp).unwrap();
        p.residuals(&xm, &mut rm).unwrap();
        for i in 0..n {
            let fd = (rp[i] - rm[i]) / (2.0 * h);
            assert!(
                (j[i * 4 + c] - fd).abs() < 1e-5 * (1.0 + fd.abs()),
                "col {c} row {i}"
            );
        }
    }
}

#[test]
fn objective_sampled_posterior_matches_linear_gaussian_truth() {
    // a, b free with normal priors, c fixed: the posterior is Gaussian with known moments.
    let roles = vec![Role::Free(0.8), Role::Free(2.0), Role::Fixed(0.5)];
    let (_, p) = quad_problem(roles, false);
    let obs = p.observations().to_vec();
    let o = Objective::new(p)
        .with_prior("a", Prior::normal(1.0, 0.1).unwrap())
        .unwrap();
    let mut ata = nalgebra::Matrix2::<f64>::zeros();
    for ob in &obs {
        let t = ob.geom.theta_i;
        let a = nalgebra::Vector2::new(1.0, t) / ob.sigma;
        ata += a * a.transpose();
    }
    ata[(0, 0)] += 100.0;
    let cov = ata.try_inverse().unwrap();
    let mode = o.fit(None, &LmSettings::default()).unwrap().report.x;
    // Sample in x and in u (a, b are bounded: logit coordinates).
    for unconstrained in [false, true] {
        let start: Vec<Vec<f64>> = (0..16)
            .map(|i| {
                let e = normals(2, 100 + i);
                let x = vec![mode[0] + 0.02 * e[0], mode[1] + 0.05 * e[1]];
                if unconstrained {
                    o.to_u(&x)
                } else {
                    x
                }
            })
            .collect();
        let draws: Vec<Vec<f64>> = if unconstrained {
            let mut s =
                EnsembleSampler::new(o.unconstrained(), EnsembleConfig::default(), &start, 3)
                    .unwrap();
            s.run_to(6000).unwrap();
            let d = s.chain().chain(1000, 1, true).unwrap();
            (0..d.n_rows()).map(|r| o.to_x(d.get(r, 0))).collect()
        } else {
            let mut s = EnsembleSampler::new(&o, EnsembleConfig::default(), &start, 3).unwrap();
            s.run_to(6000).unwrap();
            let d = s.chain().chain(1000, 1, true).unwrap();
            (0..d.n_rows()).map(|r| d.get(r, 0).to_vec()).collect()
        };
        let n = draws.len() as f64;
        for j in 0..2 {
            let m = draws.iter().map(|x| x[j]).sum::<f64>() / n;
            let v = draws.iter().map(|x| (x[j] - m).powi(2)).sum::<f64>() / n;
            let sd = cov[(j, j)].sqrt();
            // 80 000 draws, τ ≈ 30 steps → ESS ≈ 2 600: MCSE of the mean ≈ 0.02 sd, of the sd ≈ 1.4 %.
            assert!(
                (m - mode[j]).abs() < 0.1 * sd,
                "{unconstrained} {j}: mean {m} vs {}",
                mode[j]
            );
            assert!(
                (v.sqrt() / sd - 1.0).abs() < 0.07,
                "{unconstrained} {j}: sd {} vs {sd}",
                v.sqrt()
            );
        }
    }
}

#[test]
fn problem_threaded_jacobian_is_bit_identical_to_serial() {
    // 4 bands × 40 angles × 2 outputs, 3 free model parameters (k_l per band): 160 geometries
    // × 4 passes = 640 geometry evaluations, above the threading threshold.
    let reg = Registry::builtin().unwrap();
    let m = reg.get("leaf_mirror").unwrap();
    let k_s = m.outputs().iter().position(|o| o.name == "brf_s").unwrap();
    let k_p = m.outputs().iter().position(|o| o.name == "brf_p").unwrap();
    let mut obs = Vec::new();
    for wl in [460.0, 550.0, 660.0, 780.0] {
        for i in 0..40 {
            let th = 2.0 + 1.6 * i as f64;
            for k in [k_s, k_p] {
                obs.push(Observation {
                    geom: Geometry::from_deg(th, th, 180.0, wl),
                    output: k,
                    value: 0.05,
                    sigma: 0.01,
                });
            }
        }
    }
    let roles: Vec<Role> = m
        .params()
        .iter()
        .map(|s| match s.name {
            "sigma_nm" => Role::Free(60.0),
            "n_w" => Role::Free(1.5),
            "k_l" => Role::PerBand(0.1),
            "thickness_nm" => Role::Fixed(400.0),
            _ => Role::Fixed(s.default),
        })
        .collect();
    let p = FitProblem::new(m, obs, roles).unwrap();
    let x = [65.0, 1.49, 0.1, 0.2, 0.3, 0.4];
    let n = p.n_residuals();
    let eval_in = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let (mut r, mut j) = (vec![0.0; n], vec![0.0; n * 6]);
            p.residuals_jacobian(&x, &mut r, &mut j).unwrap();
            (r, j)
        })
    };
    let (r1, j1) = eval_in(1);
    let (r3, j3) = eval_in(3);
    assert!(r1.iter().zip(&r3).all(|(a, b)| a.to_bits() == b.to_bits()));
    assert!(j1.iter().zip(&j3).all(|(a, b)| a.to_bits() == b.to_bits()));
    // And the values are those of the plain residual path.
    let mut r = vec![0.0; n];
    p.residuals(&x, &mut r).unwrap();
    assert!(r.iter().zip(&r1).all(|(a, b)| a.to_bits() == b.to_bits()));
    // A Jacobian column against central differences (k_l of the third band).
    let h = 1e-7;
    let (mut xp, mut xm) = (x, x);
    xp[4] += h;
    xm[4] -= h;
    let (mut rp, mut rm) = (vec![0.0; n], vec![0.0; n]);
    p.residuals(&xp, &mut rp).unwrap();
    p.residuals(&xm, &mut rm).unwrap();
    for i in 0..n {
        let fd = (rp[i] - rm[i]) / (2.0 * h);
        assert!(
            (j1[i * 6 + 4] - fd).abs() < 1e-5 * (1.0 + fd.abs()),
            "row {i}"
        );
    }
}

/// A per-band leaf_mirror objective (20 bands × 10 angles × s/p; σs, n_w, per-band k_l free)
/// with a robust loss, a prior and a fitted noise scale: the sparse least-squares view holds
/// exactly the dense view's nonzero entries.
#[test]
fn objective_sparse_lsq_jacobian_matches_the_dense_one() {
    let reg = Registry::builtin().unwrap();
    let m = reg.get("leaf_mirror").unwrap();
    let ks = m.outputs().iter().position(|o| o.name == "brf_s").unwrap();
    let kp = m.outputs().iter().position(|o| o.name == "brf_p").unwrap();
    let mut obs = Vec::new();
    for b in 0..20 {
        for i in 0..10 {
            let g = Geometry::from_deg(3.6 + 7.0 * i as f64, 0.0, 0.0, 450.0 + 15.0 * b as f64);
            for (k, v) in [(ks, 0.1), (kp, 0.05)] {
                obs.push(Observation {
                    geom: g,
                    output: k,
                    value: v + 0.001 * i as f64,
                    sigma: 0.01,
                });
            }
        }
    }
    let roles: Vec<Role> = m
        .params()
        .iter()
        .map(|s| match s.name {
            "sigma_nm" => Role::Free(60.0),
            "k_l" => Role::PerBand(0.1),
            "n_w" => Role::Free(1.5),
            n => Role::Fixed(if n == "thickness_nm" {
                400.0
            } else {
                s.default
            }),
        })
        .collect();
    let obj = Objective::new(FitProblem::new(m, obs, roles).unwrap())
        .with_loss(Loss::huber(1.5))
        .unwrap()
        .with_prior("sigma_nm", Prior::normal(60.0, 20.0).unwrap())
        .unwrap()
        .with_noise(Noise::Scale {
            prior: Prior::half_cauchy(1.0).unwrap(),
            start: 1.2,
        })
        .unwrap();
    let pat = obj.jacobian_pattern().expect("sparse enough");
    let (mres, n) = (obj.n_residuals(), obj.n_params());
    let mut x = obj.start().to_vec();
    x[0] = 55.0;
    x[n - 1] = 0.3_f64.ln();
    let (mut rd, mut jd) = (vec![0.0; mres], vec![0.0; mres * n]);
    obj.jacobian(&x, &mut rd, &mut jd).unwrap();
    let (mut rs, mut vals) = (vec![0.0; mres], vec![0.0; pat.nnz()]);
    obj.jacobian_sparse(&x, &mut rs, &mut vals).unwrap();
    assert_eq!(rs, rd);
    let mut seen = 0;
    for i in 0..mres {
        let row = &pat.cols[pat.start[i]..pat.start[i + 1]];
        for c in 0..n {
            match row.iter().position(|&k| k == c) {
                Some(t) => {
                    assert_eq!(vals[pat.start[i] + t], jd[i * n + c], "row {i} col {c}");
                    seen += 1;
                }
                None => assert_eq!(jd[i * n + c], 0.0, "row {i} col {c} outside the pattern"),
            }
        }
    }
    assert_eq!(seen, pat.nnz());
    // The fits agree (the solver takes the sparse view).
    let fit = obj.fit(None, &LmSettings::default()).unwrap();
    assert!(fit.report.termination.is_success());
}
