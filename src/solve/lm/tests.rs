//! Tests of the least-squares solver, its uncertainty report, multi-start and the NIST suite.

use std::sync::atomic::{AtomicUsize, Ordering};

use nalgebra::{DMatrix, DVector};

use super::nist::*;
use super::subproblem::{select_step, solve_trust_region, step_to_bound, Quadratic, SvdParts};
use super::*;

/// Simple seeded LCG in [0, 1) (tests only; no rand dependency needed for data).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Extended Rosenbrock with `n` parameters: `r₂ᵢ = 10(xᵢ₊₁ − xᵢ²)`, `r₂ᵢ₊₁ = 1 − xᵢ`.
struct Rosenbrock {
    n: usize,
}

impl LeastSquaresProblem for Rosenbrock {
    fn n_params(&self) -> usize {
        self.n
    }
    fn n_residuals(&self) -> usize {
        2 * (self.n - 1)
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        for i in 0..self.n - 1 {
            r[2 * i] = 10.0 * (x[i + 1] - x[i] * x[i]);
            r[2 * i + 1] = 1.0 - x[i];
        }
        Ok(())
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
        self.residuals(x, r)?;
        let n = self.n;
        j.fill(0.0);
        for i in 0..n - 1 {
            j[(2 * i) * n + i] = -20.0 * x[i];
            j[(2 * i) * n + i + 1] = 10.0;
            j[(2 * i + 1) * n + i] = -1.0;
        }
        Ok(())
    }
}

/// Linear model `r = A x − y`.
struct Linear {
    a: DMatrix<f64>,
    y: DVector<f64>,
}

impl LeastSquaresProblem for Linear {
    fn n_params(&self) -> usize {
        self.a.ncols()
    }
    fn n_residuals(&self) -> usize {
        self.a.nrows()
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        let xv = DVector::from_column_slice(x);
        let res = &self.a * xv - &self.y;
        r.copy_from_slice(res.as_slice());
        Ok(())
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
        self.residuals(x, r)?;
        let n = self.a.ncols();
        for i in 0..self.a.nrows() {
            for k in 0..n {
                j[i * n + k] = self.a[(i, k)];
            }
        }
        Ok(())
    }
}

/// `y = (a + b)·t + c`: `a` and `b` enter only as their sum.
struct SumOnly {
    t: Vec<f64>,
    y: Vec<f64>,
}

impl LeastSquaresProblem for SumOnly {
    fn n_params(&self) -> usize {
        3
    }
    fn n_residuals(&self) -> usize {
        self.t.len()
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        for (ri, (t, y)) in r.iter_mut().zip(self.t.iter().zip(&self.y)) {
            *ri = (x[0] + x[1]) * t + x[2] - y;
        }
        Ok(())
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
        self.residuals(x, r)?;
        for i in 0..self.t.len() {
            j[3 * i] = self.t[i];
            j[3 * i + 1] = self.t[i];
            j[3 * i + 2] = 1.0;
        }
        Ok(())
    }
    fn param_name(&self, i: usize) -> String {
        ["a", "b", "c"][i].to_string()
    }
}

fn sum_only() -> SumOnly {
    let t: Vec<f64> = (0..10).map(|i| i as f64).collect();
    let noise = [
        0.05, -0.03, 0.02, -0.04, 0.01, 0.03, -0.02, 0.04, -0.01, -0.05,
    ];
    let y = t
        .iter()
        .zip(noise)
        .map(|(t, e)| 2.0 * t + 1.0 + e)
        .collect();
    SumOnly { t, y }
}

/// Decay `y = exp(−k t)` with true `k = 0.6`; evaluations with `k < 0.5` fail (as an error,
/// or as NaN residuals), counted.
struct FailingDecay {
    nan_instead_of_error: bool,
    failures: AtomicUsize,
}

impl FailingDecay {
    fn new(nan: bool) -> Self {
        FailingDecay {
            nan_instead_of_error: nan,
            failures: AtomicUsize::new(0),
        }
    }
    fn t(i: usize) -> f64 {
        i as f64 * 0.5
    }
}

impl LeastSquaresProblem for FailingDecay {
    fn n_params(&self) -> usize {
        2
    }
    fn n_residuals(&self) -> usize {
        12
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        if x[1] < 0.5 {
            self.failures.fetch_add(1, Ordering::Relaxed);
            if self.nan_instead_of_error {
                r.fill(f64::NAN);
                return Ok(());
            }
            return Err(EvalError::Refused(format!("k = {} < 0.5", x[1])));
        }
        for (i, ri) in r.iter_mut().enumerate() {
            let t = Self::t(i);
            *ri = x[0] * (-x[1] * t).exp() - 3.0 * (-0.6 * t).exp();
        }
        Ok(())
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
        self.residuals(x, r)?;
        for i in 0..12 {
            let t = Self::t(i);
            let e = (-x[1] * t).exp();
            j[2 * i] = e;
            j[2 * i + 1] = -x[0] * t * e;
        }
        Ok(())
    }
}

/// Two minima: `r = [x² − 1, 0.3 (x − 0.2), y − 0.5]`, near `x = +1` (lower cost) and `x = −1`.
struct TwoWells;

impl LeastSquaresProblem for TwoWells {
    fn n_params(&self) -> usize {
        2
    }
    fn n_residuals(&self) -> usize {
        3
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        r[0] = x[0] * x[0] - 1.0;
        r[1] = 0.3 * (x[0] - 0.2);
        r[2] = x[1] - 0.5;
        Ok(())
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
        self.residuals(x, r)?;
        j.copy_from_slice(&[2.0 * x[0], 0.0, 0.3, 0.0, 0.0, 1.0]);
        Ok(())
    }
}

fn unbounded(n: usize) -> Bounds {
    Bounds::unbounded(n)
}

fn defaults() -> LmSettings {
    LmSettings::default()
}

// ---------------------------------------------------------------------------------------
// Settings and input validation
// ---------------------------------------------------------------------------------------

#[test]
fn settings_reject_negative_or_nan_tolerances() {
    assert!(matches!(
        defaults().with_ftol(-1e-10),
        Err(SettingsError::OutOfRange { name: "ftol", .. })
    ));
    assert!(defaults().with_xtol(f64::NAN).is_err());
    assert!(defaults().with_gtol(f64::INFINITY).is_err());
    assert!(defaults().with_max_evaluations(0).is_err());
    assert!(defaults().with_initial_radius_factor(0.0).is_err());
    assert!(defaults().with_rank_rtol(1.0).is_err());
    assert!(defaults().with_active_rtol(-0.1).is_err());
    let bad_geo = GeodesicSettings {
        max_ratio: -1.0,
        fd_step: 0.1,
    };
    assert!(defaults().with_geodesic(Some(bad_geo)).is_err());
    let ok = defaults()
        .with_ftol(1e-12)
        .and_then(|s| s.with_max_evaluations(50))
        .expect("valid settings");
    assert_eq!(ok.ftol, 1e-12);
    assert_eq!(ok.max_evaluations, 50);
}

#[test]
fn settings_reject_all_tolerances_below_epsilon() {
    let e = defaults().with_tolerances(0.0).unwrap_err();
    assert!(matches!(e, SettingsError::NoUsableTolerance { .. }), "{e}");
    // One usable tolerance is enough.
    let s = defaults()
        .with_ftol(0.0)
        .and_then(|s| s.with_xtol(0.0))
        .expect("gtol still 1e-15");
    assert_eq!(s.gtol, 1e-15);
}

#[test]
fn solve_rejects_invalid_inputs_with_named_errors() {
    let p = Rosenbrock { n: 2 };
    let s = defaults();
    assert!(matches!(
        solve(&p, &[1.0], &unbounded(2), &s),
        Err(LmError::StartLength {
            expected: 2,
            got: 1
        })
    ));
    assert!(matches!(
        solve(&p, &[1.0, 1.0], &unbounded(3), &s),
        Err(LmError::BoundsLength { .. })
    ));
    let inverted = Bounds::new(vec![1.0, 0.0], vec![0.0, 1.0]);
    assert!(matches!(
        solve(&p, &[0.5, 0.5], &inverted, &s),
        Err(LmError::InvalidBounds { index: 0, .. })
    ));
    let b = Bounds::new(vec![0.0, 0.0], vec![1.0, 1.0]);
    let e = solve(&p, &[0.5, 2.0], &b, &s).unwrap_err();
    assert!(matches!(e, LmError::InvalidStart { index: 1, .. }));
    assert!(e.to_string().contains("x1"), "{e}");
    assert!(matches!(
        solve(&p, &[f64::NAN, 0.0], &unbounded(2), &s),
        Err(LmError::InvalidStart { index: 0, .. })
    ));
}

// ---------------------------------------------------------------------------------------
// Trust-region pieces
// ---------------------------------------------------------------------------------------

#[test]
fn trust_region_subproblem_matches_damped_normal_equations() {
    let mut rng = Lcg(7);
    let (m, n) = (9, 4);
    let j = DMatrix::from_fn(m, n, |_, _| rng.next() - 0.5);
    let f = DVector::from_fn(m, |_, _| 3.0 * (rng.next() - 0.5));
    let svd = nalgebra::linalg::SVD::new(j.clone(), true, true);
    let u = svd.u.clone().expect("u");
    let parts = SvdParts {
        uf: u.transpose() * &f,
        v: svd.v_t.clone().expect("v").transpose(),
        s: svd.singular_values.clone(),
        m,
    };
    // Gauss–Newton step inside a large region.
    let (p, alpha) = solve_trust_region(&parts, 1e6, 0.0);
    let gn = (j.transpose() * &j)
        .cholesky()
        .expect("full rank")
        .solve(&(-(j.transpose() * &f)));
    assert_eq!(alpha, 0.0);
    assert!((&p - &gn).norm() < 1e-12 * gn.norm());
    // A small region: ‖p‖ = Δ and (JᵀJ + αI)p = −Jᵀf.
    let delta = 0.1 * gn.norm();
    let (p, alpha) = solve_trust_region(&parts, delta, 0.0);
    assert!(alpha > 0.0);
    assert!((p.norm() - delta).abs() < 1e-12 * delta);
    let lhs = (j.transpose() * &j + DMatrix::identity(n, n) * alpha) * &p;
    let rhs = -(j.transpose() * &f);
    assert!((lhs - &rhs).norm() < 0.05 * rhs.norm());
}

#[test]
fn select_step_stays_strictly_inside_bounds_random() {
    let mut rng = Lcg(11);
    let (m, n) = (6, 3);
    for _ in 0..200 {
        let x = DVector::from_fn(n, |_, _| rng.next());
        let lower = vec![0.0; n];
        let upper = vec![1.0; n];
        // A consistent quadratic model: Ĵ, f, ĝ = Ĵᵀf, curvature c ≥ 0, and its exact
        // trust-region step from the SVD of [Ĵ; diag(√c)].
        let jh = DMatrix::from_fn(m, n, |_, _| rng.next() - 0.5);
        let f = DVector::from_fn(m, |_, _| 2.0 * (rng.next() - 0.5));
        let c = DVector::from_fn(n, |_, _| rng.next() * 0.1);
        let g_hat = jh.transpose() * &f;
        let r_hat = jh.clone().qr().r();
        let mut aug = DMatrix::zeros(m + n, n);
        aug.rows_mut(0, m).copy_from(&jh);
        let mut f_aug = DVector::zeros(m + n);
        f_aug.rows_mut(0, m).copy_from(&f);
        for i in 0..n {
            aug[(m + i, i)] = c[i].sqrt();
        }
        let svd = nalgebra::linalg::SVD::new(aug, true, true);
        let parts = SvdParts {
            uf: svd.u.clone().expect("u").transpose() * &f_aug,
            v: svd.v_t.clone().expect("v").transpose(),
            s: svd.singular_values.clone(),
            m,
        };
        let delta = 3.0 * rng.next();
        let (p_hat, _) = solve_trust_region(&parts, delta, 0.0);
        let q = Quadratic {
            r_hat: &r_hat,
            g_hat: &g_hat,
            c_diag: &c,
        };
        let d = DVector::from_element(n, 1.0);
        let st = select_step(&x, &q, &p_hat, &d, delta, &lower, &upper, 0.995);
        let xn = &x + &st.step;
        for i in 0..n {
            assert!(xn[i] > 0.0 && xn[i] < 1.0, "{xn} left the box from {x}");
        }
        // The chosen step never increases the model above its value at 0.
        assert!(
            st.predicted_reduction >= -1e-14,
            "{}",
            st.predicted_reduction
        );
        assert!((q.value(&st.step_hat) + st.predicted_reduction).abs() < 1e-12);
    }
    let (t, hits) = step_to_bound(
        &DVector::from_vec(vec![0.5, 0.5]),
        &DVector::from_vec(vec![1.0, -0.25]),
        &[0.0, 0.0],
        &[1.0, 1.0],
    );
    assert_eq!(t, 0.5);
    assert_eq!(hits, vec![1, 0]);
}

// ---------------------------------------------------------------------------------------
// Solves
// ---------------------------------------------------------------------------------------

#[test]
fn rosenbrock_converges_unbounded_from_standard_start() {
    let p = Rosenbrock { n: 2 };
    let r = solve(&p, &[-1.2, 1.0], &unbounded(2), &defaults()).expect("valid");
    assert!(r.termination.is_success(), "{:?}", r.termination);
    for xi in &r.x {
        assert!((xi - 1.0).abs() < 1e-12, "{:?}", r.x);
    }
    assert!(r.cost < 1e-25);
}

#[test]
fn rosenbrock_optimum_on_bound_is_flagged_at_bound() {
    let p = Rosenbrock { n: 3 };
    let bounds = Bounds::new(
        vec![f64::NEG_INFINITY; 3],
        vec![0.5, f64::INFINITY, f64::INFINITY],
    );
    let r = solve(&p, &[-1.2, 1.0, 1.0], &bounds, &defaults()).expect("valid");
    assert!(r.termination.is_success(), "{:?}", r.termination);
    assert!((r.x[0] - 0.5).abs() < 1e-9, "{:?}", r.x);
    assert_eq!(r.params[0].bound, BoundState::AtUpper);
    assert_eq!(r.params[0].stderr, None);
    assert_eq!(r.params[0].missing, Some(MissingStderr::AtBound));
    for k in 1..3 {
        assert_eq!(r.params[k].bound, BoundState::Free);
        assert!(r.params[k].stderr.is_some(), "{:?}", r.params[k]);
    }
    let cov = r.covariance.as_ref().expect("dof = 1");
    assert!(cov[0].iter().all(|v| *v == 0.0));

    // Same optimum when x0 is fixed at the bound instead.
    let fixed = Bounds::new(
        vec![0.5, f64::NEG_INFINITY, f64::NEG_INFINITY],
        vec![0.5, f64::INFINITY, f64::INFINITY],
    );
    let rf = solve(&p, &[0.5, 1.0, 1.0], &fixed, &defaults()).expect("valid");
    assert!(rf.termination.is_success());
    assert_eq!(rf.x[0], 0.5);
    assert_eq!(rf.params[0].bound, BoundState::Fixed);
    assert_eq!(rf.params[0].missing, Some(MissingStderr::Fixed));
    assert_eq!(rf.dof, 2);
    for k in 1..3 {
        assert!((r.x[k] - rf.x[k]).abs() < 1e-8, "{:?} vs {:?}", r.x, rf.x);
    }
    assert!((r.cost - rf.cost).abs() < 1e-12 * rf.cost);
}

#[test]
fn bounded_interior_optimum_is_not_flagged() {
    // Bounds that do not bind: same answer as unbounded, no flags.
    let p = Rosenbrock { n: 3 };
    let b = Bounds::new(vec![-2.0; 3], vec![2.0; 3]);
    let r = solve(&p, &[-1.2, 1.0, 0.5], &b, &defaults()).expect("valid");
    assert!(r.termination.is_success());
    for pe in &r.params {
        assert!((pe.value - 1.0).abs() < 1e-10, "{:?}", r.x);
        assert_eq!(pe.bound, BoundState::Free);
    }
}

#[test]
fn uncertainty_off_gives_the_same_optimum_and_says_why_error_bars_are_missing() {
    // Misra1a: a nonzero residual at the optimum, so the error bars are not trivially zero.
    let data = embedded_datasets().expect("embedded data parse");
    let d = data.iter().find(|d| d.name == "Misra1a").expect("Misra1a");
    let p = NistProblem::new(d);
    let b = unbounded(2);
    let x0 = d.start1.clone();
    let on = solve(&p, &x0, &b, &defaults()).expect("valid");
    let off_settings = LmSettings {
        uncertainty: false,
        ..defaults()
    };
    let mut off = solve(&p, &x0, &b, &off_settings).expect("valid");
    assert_eq!(off.x, on.x);
    assert_eq!(off.nfev, on.nfev);
    assert!(on.params.iter().all(|pe| pe.stderr.is_some()));
    for pe in &off.params {
        assert_eq!(pe.stderr, None);
        assert_eq!(pe.missing, Some(MissingStderr::NotRequested));
    }
    assert!(off.covariance.is_none());
    // The error bars of a solve that stops at its first evaluation, taken over.
    let at_end = LmSettings {
        max_evaluations: 1,
        ..defaults()
    };
    let unc = solve(&p, &off.x, &b, &at_end).expect("valid");
    off.take_uncertainty(unc);
    for (a, b) in off.params.iter().zip(&on.params) {
        let (sa, sb) = (a.stderr.expect("taken over"), b.stderr.expect("on"));
        assert!(sb > 0.0 && (sa - sb).abs() <= 1e-8 * sb, "{sa} vs {sb}");
    }
    assert_eq!(off.termination, on.termination);
}

#[test]
fn start_on_a_bound_is_moved_inside_and_solved() {
    let p = Rosenbrock { n: 2 };
    let b = Bounds::new(vec![0.0, 0.0], vec![2.0, 2.0]);
    let r = solve(&p, &[0.0, 2.0], &b, &defaults()).expect("a start on the bound is valid");
    assert!(r.termination.is_success());
    assert!((r.x[0] - 1.0).abs() < 1e-10 && (r.x[1] - 1.0).abs() < 1e-10);
}

#[test]
fn rank_deficient_sum_names_unidentifiable_direction() {
    let p = sum_only();
    let r = solve(&p, &[0.3, 0.2, 0.0], &unbounded(3), &defaults()).expect("valid");
    assert!(r.termination.is_success(), "{:?}", r.termination);
    assert_eq!(r.rank, 2);
    assert!(r.condition_number > 1e10, "{}", r.condition_number);
    assert_eq!(r.unidentifiable.len(), 1);
    let dir = &r.unidentifiable[0];
    assert_eq!(dir.terms.len(), 2, "{dir:?}");
    assert_eq!(dir.terms[0].name, "a");
    assert_eq!(dir.terms[1].name, "b");
    assert!((dir.terms[0].coefficient - 1.0).abs() < 1e-9, "{dir:?}");
    assert!((dir.terms[1].coefficient + 1.0).abs() < 1e-9);
    assert_eq!(dir.description, "+1·a −1·b");
    assert_eq!(r.params[0].missing, Some(MissingStderr::Singular));
    assert_eq!(r.params[1].missing, Some(MissingStderr::Singular));
    // The identifiable parts are right: a + b and c from ordinary linear regression.
    let (n, st, sy) = (10.0, 45.0, p.y.iter().sum::<f64>());
    let stt: f64 = p.t.iter().map(|t| t * t).sum();
    let sty: f64 = p.t.iter().zip(&p.y).map(|(t, y)| t * y).sum();
    let det = n * stt - st * st;
    let slope = (n * sty - st * sy) / det;
    let icpt = (stt * sy - st * sty) / det;
    assert!((r.x[0] + r.x[1] - slope).abs() < 1e-10);
    assert!((r.x[2] - icpt).abs() < 1e-10);
    // The intercept is estimable: its pseudo-inverse variance is exact (dof = 10 − 3).
    let s2 = r.chi2 / 7.0;
    let var_c = s2 * stt / det;
    let se_c = r.params[2].stderr.expect("c is identifiable");
    assert!(
        (se_c - var_c.sqrt()).abs() < 1e-8 * se_c,
        "{se_c} vs {}",
        var_c.sqrt()
    );
}

#[test]
fn failing_region_error_is_stepped_back_from() {
    let p = FailingDecay::new(false);
    let r = solve(&p, &[1.0, 5.0], &unbounded(2), &defaults()).expect("valid");
    assert!(r.termination.is_success(), "{:?}", r.termination);
    assert!(
        p.failures.load(Ordering::Relaxed) > 0,
        "the test must hit the region"
    );
    assert_eq!(r.n_failed_evaluations, p.failures.load(Ordering::Relaxed));
    assert!(
        (r.x[0] - 3.0).abs() < 1e-10 && (r.x[1] - 0.6).abs() < 1e-10,
        "{:?}",
        r.x
    );
}

#[test]
fn failing_region_nan_is_stepped_back_from() {
    let p = FailingDecay::new(true);
    let r = solve(&p, &[1.0, 5.0], &unbounded(2), &defaults()).expect("valid");
    assert!(r.termination.is_success(), "{:?}", r.termination);
    assert!(r.n_failed_evaluations > 0);
    assert!((r.x[1] - 0.6).abs() < 1e-10, "{:?}", r.x);
}

#[test]
fn failure_at_start_is_a_termination_not_a_panic() {
    let p = FailingDecay::new(false);
    let r = solve(&p, &[1.0, 0.1], &unbounded(2), &defaults()).expect("inputs are valid");
    assert!(matches!(r.termination, Termination::EvaluationFailed(ref m) if m.contains("start")));
    assert!(!r.termination.is_success());
    assert!(r.params.iter().all(|p| p.stderr.is_none()));
}

#[test]
fn linear_least_squares_matches_closed_form_covariance() {
    let mut rng = Lcg(3);
    let (m, n) = (25, 4);
    let a = DMatrix::from_fn(m, n, |_, _| rng.next() * 2.0 - 1.0);
    let x_true = DVector::from_vec(vec![1.0, -2.0, 0.5, 3.0]);
    let noise = DVector::from_fn(m, |_, _| 0.1 * (rng.next() - 0.5));
    let y = &a * &x_true + noise;
    let p = Linear {
        a: a.clone(),
        y: y.clone(),
    };
    let r = solve(&p, &[0.0; 4], &unbounded(n), &defaults()).expect("valid");
    assert!(r.termination.is_success(), "{:?}", r.termination);
    let ata = a.transpose() * &a;
    let inv = ata.clone().try_inverse().expect("full rank");
    let xhat = &inv * (a.transpose() * &y);
    let res = &a * &xhat - &y;
    let s2 = res.norm_squared() / (m - n) as f64;
    let cov = r.covariance.as_ref().expect("dof > 0");
    for i in 0..n {
        assert!((r.x[i] - xhat[i]).abs() < 1e-12 * (1.0 + xhat[i].abs()));
        for k in 0..n {
            let c = s2 * inv[(i, k)];
            assert!(
                (cov[i][k] - c).abs() < 1e-9 * s2 * (inv[(i, i)] * inv[(k, k)]).sqrt(),
                "cov[{i}][{k}] {} vs {c}",
                cov[i][k]
            );
        }
        let se = r.params[i].stderr.expect("full rank");
        assert!((se - (s2 * inv[(i, i)]).sqrt()).abs() < 1e-9 * se);
        assert_eq!(r.correlation[i][i], Some(1.0));
    }
    assert!((r.chi2 - res.norm_squared()).abs() < 1e-12 * r.chi2);
    assert_eq!(r.rank, n);
    assert!(r.unidentifiable.is_empty());
    assert!(r.condition_number.is_finite() && r.condition_number >= 1.0);
}

#[test]
fn zero_dof_reports_missing_stderr_reason() {
    let p = Rosenbrock { n: 2 };
    let r = solve(&p, &[-1.2, 1.0], &unbounded(2), &defaults()).expect("valid");
    assert_eq!(r.dof, 0);
    assert!(r.covariance.is_none());
    assert!(r
        .params
        .iter()
        .all(|p| p.missing == Some(MissingStderr::ZeroDof)));
}

#[test]
fn all_fixed_parameters_evaluate_once() {
    let p = Rosenbrock { n: 2 };
    let b = Bounds::new(vec![0.5, 0.25], vec![0.5, 0.25]);
    let r = solve(&p, &[0.5, 0.25], &b, &defaults()).expect("valid");
    assert_eq!(
        r.termination,
        Termination::Converged {
            criterion: ConvergenceCriterion::NoFreeParameters
        }
    );
    assert_eq!(r.nfev, 1);
    assert!((r.chi2 - 0.25).abs() < 1e-15);
    assert!(r
        .params
        .iter()
        .all(|p| p.missing == Some(MissingStderr::Fixed)));
}

#[test]
fn evaluation_cap_ends_with_max_evaluations() {
    let p = Rosenbrock { n: 2 };
    let s = defaults().with_max_evaluations(4).expect("valid");
    let r = solve(&p, &[-1.2, 1.0], &unbounded(2), &s).expect("valid");
    assert_eq!(r.termination, Termination::MaxEvaluations);
    assert!(!r.termination.is_success());
    assert!(r.nfev <= 4, "{}", r.nfev);
}

#[test]
fn geodesic_acceleration_converges_on_rosenbrock_valley() {
    let p = Rosenbrock { n: 5 };
    let s = defaults()
        .with_geodesic(Some(GeodesicSettings::default()))
        .expect("valid");
    let r = solve(&p, &[-1.2, 1.0, -1.2, 1.0, -1.2], &unbounded(5), &s).expect("valid");
    assert!(r.termination.is_success(), "{:?}", r.termination);
    for xi in &r.x {
        assert!((xi - 1.0).abs() < 1e-10, "{:?}", r.x);
    }
}

#[test]
fn solve_is_invariant_under_parameter_units() {
    // Misra1a with b2 expressed in units of 1e-4: with Jacobian scaling the iteration is the
    // same, so evaluations agree and the solution agrees after unit conversion.
    struct Rescaled<'a>(NistProblem<'a>, f64);
    impl LeastSquaresProblem for Rescaled<'_> {
        fn n_params(&self) -> usize {
            2
        }
        fn n_residuals(&self) -> usize {
            self.0.n_residuals()
        }
        fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
            self.0.residuals(&[x[0], x[1] * self.1], r)
        }
        fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
            self.0.jacobian(&[x[0], x[1] * self.1], r, j)?;
            for i in 0..r.len() {
                j[2 * i + 1] *= self.1;
            }
            Ok(())
        }
    }
    let data = embedded_datasets().expect("embedded data parse");
    let d = data.iter().find(|d| d.name == "Misra1a").expect("Misra1a");
    let s = defaults().with_tolerances(1e-10).expect("valid");
    let plain = solve(&NistProblem::new(d), &d.start1, &unbounded(2), &s).expect("ok");
    let unit = 1e-4;
    let resc = Rescaled(NistProblem::new(d), unit);
    let x0 = [d.start1[0], d.start1[1] / unit];
    let r = solve(&resc, &x0, &unbounded(2), &s).expect("ok");
    assert!(r.termination.is_success());
    assert!((r.x[1] * unit - plain.x[1]).abs() < 1e-9 * plain.x[1]);
    assert!((r.x[0] - plain.x[0]).abs() < 1e-9 * plain.x[0]);
    assert_eq!(r.nfev, plain.nfev);
    assert_eq!(r.termination, plain.termination);
}

#[test]
fn report_serializes_to_json() {
    let p = sum_only();
    let r = solve(&p, &[0.3, 0.2, 0.0], &unbounded(3), &defaults()).expect("valid");
    let js = serde_json::to_string(&r).expect("serializable");
    assert!(js.contains("\"termination\""));
    assert!(js.contains("\"unidentifiable\""));
    assert!(js.contains("Singular"));
}

#[test]
fn public_types_are_send_and_sync() {
    fn check<T: Send + Sync>() {}
    check::<LmReport>();
    check::<LmSettings>();
    check::<MultiStartReport>();
    check::<NistResult>();
    check::<NistProblem<'static>>();
    check::<Bounds>();
}

// ---------------------------------------------------------------------------------------
// Multi-start
// ---------------------------------------------------------------------------------------

#[test]
fn multi_start_finds_both_wells_and_counts_them() {
    let b = Bounds::new(vec![-2.0, -1.0], vec![2.0, 1.0]);
    let ms = MultiStartSettings::default()
        .with_n_starts(24)
        .and_then(|s| s.with_seed(42))
        .expect("valid");
    let r = multi_start(&TwoWells, &b, &defaults(), &ms).expect("valid");
    assert_eq!(r.runs.len(), 24);
    assert_eq!(
        r.minima.len(),
        2,
        "{:?}",
        r.minima.iter().map(|m| &m.x).collect::<Vec<_>>()
    );
    assert!(r.minima[0].cost < r.minima[1].cost);
    assert!(r.minima[0].x[0] > 0.9 && r.minima[1].x[0] < -0.9);
    assert_eq!(
        r.minima.iter().map(|m| m.count).sum::<usize>(),
        r.n_converged
    );
    assert_eq!(r.n_converged, 24);
    assert!(r.minima.iter().all(|m| m.count >= 2));
    assert_eq!(r.best.x, r.minima[0].x);
    assert_eq!(r.runs[r.best_index].minimum, Some(0));
    // Latin hypercube: one start per stratum of each parameter.
    let mut strata: Vec<usize> = r
        .runs
        .iter()
        .map(|run| ((run.start[0] + 2.0) / 4.0 * 24.0).floor() as usize)
        .collect();
    strata.sort();
    assert_eq!(strata, (0..24).collect::<Vec<_>>());
}

#[test]
fn multi_start_is_reproducible_for_a_seed() {
    let b = Bounds::new(vec![-2.0, -1.0], vec![2.0, 1.0]);
    let ms = MultiStartSettings::default()
        .with_n_starts(10)
        .expect("valid");
    let a = multi_start(&TwoWells, &b, &defaults(), &ms).expect("valid");
    let c = multi_start(&TwoWells, &b, &defaults(), &ms).expect("valid");
    assert_eq!(a, c);
    let other = multi_start(
        &TwoWells,
        &b,
        &defaults(),
        &ms.clone().with_seed(1).expect("valid"),
    )
    .expect("valid");
    assert_ne!(a.runs[0].start, other.runs[0].start);
}

#[test]
fn multi_start_requires_finite_bounds() {
    let b = Bounds::new(vec![-2.0, f64::NEG_INFINITY], vec![2.0, 1.0]);
    let e = multi_start(&TwoWells, &b, &defaults(), &MultiStartSettings::default()).unwrap_err();
    assert!(
        matches!(e, LmError::UnboundedForSampling { index: 1, .. }),
        "{e}"
    );
    assert!(MultiStartSettings::default().with_n_starts(0).is_err());
}

// ---------------------------------------------------------------------------------------
// NIST StRD
// ---------------------------------------------------------------------------------------

#[test]
fn nist_embedded_files_parse_with_expected_shapes() {
    let data = embedded_datasets().expect("embedded files parse");
    assert_eq!(data.len(), 27);
    let get = |n: &str| data.iter().find(|d| d.name == n).expect(n);
    let m = get("Misra1a");
    assert_eq!((m.y.len(), m.start1.len()), (14, 2));
    assert_eq!(m.start1, vec![500.0, 1e-4]);
    assert_eq!(m.certified[0], 2.3894212918e2);
    assert_eq!(m.certified_stderr[1], 7.2668688436e-6);
    assert_eq!(m.certified_rss, 1.2455138894e-1);
    let nel = get("Nelson");
    assert_eq!(nel.x[0].len(), 2);
    assert_eq!(nel.y.len(), 128);
    assert_eq!(get("Roszman1").certified[0], 2.0196866396e-1);
    assert_eq!(get("ENSO").start1.len(), 9);
    assert_eq!(get("Bennett5").y.len(), 154);
    let per_level = |l: Difficulty| data.iter().filter(|d| d.difficulty == l).count();
    assert_eq!(
        (
            per_level(Difficulty::Lower),
            per_level(Difficulty::Average),
            per_level(Difficulty::Higher)
        ),
        (8, 11, 8)
    );
    for d in &data {
        assert!(d.certified_digits.iter().all(|&k| k == 11), "{}", d.name);
        assert_eq!(d.certified_rss_digits, 11, "{}", d.name);
        assert_eq!(d.x.len(), d.y.len());
    }
}

#[test]
fn nist_parser_rejects_malformed_files() {
    let data = embedded_datasets().expect("parse");
    let text = include_str!("../../../validation/nist_strd/Misra1a.dat");
    let truncated: String = text.lines().take(50).collect::<Vec<_>>().join("\n");
    assert!(matches!(
        parse_nist("t.dat", &truncated),
        Err(NistError::Parse { .. })
    ));
    let renamed = text.replace("Misra1a  ", "Misra9z  ");
    assert!(matches!(
        parse_nist("r.dat", &renamed),
        Err(NistError::UnknownModel { .. })
    ));
    let bad_number = text.replace("10.07E0", "10.07Q0");
    let e = parse_nist("b.dat", &bad_number).unwrap_err();
    assert!(e.to_string().contains("10.07Q0"), "{e}");
    assert_eq!(data.len(), 27);
}

#[test]
fn nist_models_reproduce_certified_rss_at_certified_values() {
    for d in embedded_datasets().expect("parse") {
        let p = NistProblem::new(&d);
        let mut r = vec![0.0; p.n_residuals()];
        p.residuals(&d.certified, &mut r).expect("evaluable");
        let rss: f64 = r.iter().map(|v| v * v).sum();
        let digits = lre(rss, d.certified_rss, d.certified_rss_digits);
        if d.name == "Lanczos1" {
            // 1.4e-25 is below what 11-digit parameters can reproduce in double precision.
            assert!(rss < 1e-19, "Lanczos1 rss {rss}");
        } else {
            assert!(
                digits >= 9.0,
                "{}: rss {rss} vs {} ({digits:.2} digits)",
                d.name,
                d.certified_rss
            );
        }
    }
}

#[test]
fn nist_jacobians_match_central_differences() {
    for d in embedded_datasets().expect("parse") {
        let p = NistProblem::new(&d);
        let (m, n) = (p.n_residuals(), p.n_params());
        let y_scale = d.y.iter().fold(0.0f64, |a, y| a.max(y.abs()));
        for b in [&d.certified, &d.start1, &d.start2] {
            let mut r = vec![0.0; m];
            let mut j = vec![0.0; m * n];
            p.jacobian(b, &mut r, &mut j).expect("evaluable");
            for k in 0..n {
                let h = 1e-6 * b[k].abs().max(1e-8);
                let (mut bp, mut bm) = (b.clone(), b.clone());
                bp[k] += h;
                bm[k] -= h;
                let (mut rp, mut rm) = (vec![0.0; m], vec![0.0; m]);
                p.residuals(&bp, &mut rp).expect("evaluable");
                p.residuals(&bm, &mut rm).expect("evaluable");
                let col_scale = (0..m).map(|i| j[i * n + k].abs()).fold(0.0, f64::max);
                for i in 0..m {
                    let fd = (rp[i] - rm[i]) / (2.0 * h);
                    let err = (fd - j[i * n + k]).abs();
                    // Rounding of f and y (both up to y_scale) over the difference step.
                    let noise = 20.0 * f64::EPSILON * (rp[i].abs() + y_scale) / h;
                    assert!(
                        err <= 1e-6 * col_scale + noise,
                        "{} b{} row {i}: analytic {} vs fd {fd}",
                        d.name,
                        k + 1,
                        j[i * n + k]
                    );
                }
            }
        }
    }
}

#[test]
fn lre_counts_agreeing_digits_and_clips() {
    assert_eq!(lre(1.0, 1.0, 11), 11.0);
    assert!((lre(1.000001, 1.0, 11) - 6.0).abs() < 1e-6);
    assert_eq!(lre(2.0, 1.0, 11), 0.0);
    assert_eq!(lre(f64::NAN, 1.0, 11), 0.0);
    assert_eq!(lre(1.0 + 1e-14, 1.0, 11), 11.0);
    assert!((lre(-2.00002, -2.0, 11) - 5.0).abs() < 1e-6);
}

/// The bar of issue 4: ≥ 6 digits on every parameter of all 27 problems from both starts and
/// ≥ 2 digits on every certified standard error.
#[test]
fn nist_suite_meets_bar_54_of_54() {
    let results = run_nist_suite();
    let table = nist_table(&results);
    assert_eq!(results.len(), 54, "{table}");
    for r in &results {
        assert!(r.error.is_none(), "{}", table);
        assert!(
            r.termination.is_success(),
            "{} start {}: {:?}\n{table}",
            r.problem,
            r.start,
            r.termination
        );
        assert!(
            r.min_param_lre >= PARAM_DIGITS_BAR,
            "{} start {}: {:.2} digits on parameters\n{table}",
            r.problem,
            r.start,
            r.min_param_lre
        );
        assert!(
            r.min_stderr_lre >= STDERR_DIGITS_BAR,
            "{} start {}: {:.2} digits on standard errors\n{table}",
            r.problem,
            r.start,
            r.min_stderr_lre
        );
        if r.problem != "Lanczos1" {
            assert!(
                r.rss_lre >= 9.0,
                "{} start {}: RSS {:.2}\n{table}",
                r.problem,
                r.start,
                r.rss_lre
            );
        }
    }
    let s = nist_summary(&results);
    assert!(s.meets_bar);
    // Regression guard well above the bar: 9.19 digits (Lanczos3, start 1) when written; the
    // Gauss–Newton polish is what lifts ENSO, Thurber and Rat43 from 6–8 to 10+ digits.
    assert!(
        s.min_param_lre >= 8.0,
        "min parameter LRE {:.2}\n{table}",
        s.min_param_lre
    );
    assert_eq!((s.params_pass, s.stderr_pass, s.all_pass), (54, 54, 54));
    assert!(table.contains("54/54"));
    let csv = nist_csv(&results);
    assert_eq!(
        csv.lines().count(),
        1 + results.iter().map(|r| r.x.len()).sum::<usize>()
    );
}

#[test]
fn nist_load_dir_reads_the_committed_files() {
    let dir = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/validation/nist_strd"));
    let from_dir = load_nist_dir(dir).expect("readable");
    let embedded = embedded_datasets().expect("parse");
    assert_eq!(from_dir.len(), 27);
    for d in &embedded {
        let e = from_dir
            .iter()
            .find(|x| x.name == d.name)
            .expect("same names");
        assert_eq!(e, d);
    }
    assert!(matches!(
        load_nist_dir(std::path::Path::new("/nonexistent/nist")),
        Err(NistError::Io { .. })
    ));
}

#[test]
fn non_smooth_minimum_ends_with_no_improvement_when_xtol_disabled() {
    // r = |x| + 1: the gradient never vanishes, the cost cannot drop below ½; with the step
    // test disabled the trust region collapses and the solver says so.
    struct Abs;
    impl LeastSquaresProblem for Abs {
        fn n_params(&self) -> usize {
            1
        }
        fn n_residuals(&self) -> usize {
            2
        }
        fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
            r[0] = x[0].abs() + 1.0;
            r[1] = 0.0;
            Ok(())
        }
        fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
            self.residuals(x, r)?;
            j[0] = x[0].signum();
            j[1] = 0.0;
            Ok(())
        }
    }
    let s = defaults()
        .with_xtol(0.0)
        .and_then(|s| s.with_ftol(0.0))
        .expect("gtol remains");
    let r = solve(&Abs, &[1.0], &unbounded(1), &s).expect("valid");
    assert_eq!(r.termination, Termination::NoImprovement);
    assert!(!r.termination.is_success());
    assert!(r.x[0].abs() < 1e-12, "{:?}", r.x);
}

#[test]
fn unused_parameter_and_underdetermined_problem_do_not_panic() {
    // Parameter 1 never enters the residuals: a zero Jacobian column.
    struct Unused;
    impl LeastSquaresProblem for Unused {
        fn n_params(&self) -> usize {
            2
        }
        fn n_residuals(&self) -> usize {
            3
        }
        fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
            for (i, ri) in r.iter_mut().enumerate() {
                *ri = x[0] - i as f64;
            }
            Ok(())
        }
        fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
            self.residuals(x, r)?;
            for i in 0..3 {
                j[2 * i] = 1.0;
                j[2 * i + 1] = 0.0;
            }
            Ok(())
        }
    }
    let r = solve(&Unused, &[5.0, 2.0], &unbounded(2), &defaults()).expect("valid");
    assert!(r.termination.is_success(), "{:?}", r.termination);
    assert!(
        (r.x[0] - 1.0).abs() < 1e-12,
        "{:?} {:?} nfev {}",
        r.x,
        r.termination,
        r.nfev
    );
    assert_eq!(r.x[1], 2.0);
    assert_eq!(r.rank, 1);
    assert_eq!(r.unidentifiable.len(), 1);
    assert_eq!(r.unidentifiable[0].description, "+1·x1");
    assert_eq!(r.params[1].missing, Some(MissingStderr::Singular));
    assert!(r.params[0].stderr.is_some());

    // One residual, two parameters: m < n.
    struct Under;
    impl LeastSquaresProblem for Under {
        fn n_params(&self) -> usize {
            2
        }
        fn n_residuals(&self) -> usize {
            1
        }
        fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
            r[0] = x[0] * x[0] + x[1] - 2.0;
            Ok(())
        }
        fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
            self.residuals(x, r)?;
            j[0] = 2.0 * x[0];
            j[1] = 1.0;
            Ok(())
        }
    }
    let r = solve(&Under, &[3.0, 3.0], &unbounded(2), &defaults()).expect("valid");
    assert!(r.termination.is_success(), "{:?}", r.termination);
    assert!(r.cost < 1e-25);
    assert_eq!(r.dof, -1);
    assert!(r.covariance.is_none());
    assert_eq!(r.rank, 1);
}

/// A per-band problem: band `b` has `per` points `yᵢ = a·exp(−k_b tᵢ) + c·tᵢ` with a shared
/// amplitude `a` (column 0), a shared slope `c` (last column) and one rate `k_b` per band;
/// optionally with a sparsity pattern, a malformed one, or a NaN entry in the sparse values.
struct Bands {
    bands: usize,
    per: usize,
    y: Vec<f64>,
    sparse: bool,
    bad_pattern: bool,
    nan_at: Option<usize>,
}

impl Bands {
    fn new(bands: usize, per: usize, sparse: bool) -> Self {
        let mut rng = Lcg(99);
        let mut y = Vec::new();
        for b in 0..bands {
            let k = 0.3 + 0.05 * b as f64;
            for i in 0..per {
                let t = 0.25 * i as f64;
                y.push(2.0 * (-k * t).exp() + 0.1 * t + 0.01 * (rng.next() - 0.5));
            }
        }
        Bands {
            bands,
            per,
            y,
            sparse,
            bad_pattern: false,
            nan_at: None,
        }
    }
    fn n(&self) -> usize {
        self.bands + 2
    }
    /// (residual, ∂/∂a, ∂/∂k_b, ∂/∂c) of row i.
    fn row(&self, x: &[f64], i: usize) -> (f64, f64, f64, f64) {
        let (b, t) = (i / self.per, 0.25 * (i % self.per) as f64);
        let (a, k, c) = (x[0], x[1 + b], x[self.n() - 1]);
        let e = (-k * t).exp();
        (a * e + c * t - self.y[i], e, -a * t * e, t)
    }
}

impl LeastSquaresProblem for Bands {
    fn n_params(&self) -> usize {
        self.n()
    }
    fn n_residuals(&self) -> usize {
        self.bands * self.per
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        for (i, ri) in r.iter_mut().enumerate() {
            *ri = self.row(x, i).0;
        }
        Ok(())
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
        let n = self.n();
        j.iter_mut().for_each(|v| *v = 0.0);
        for (i, ri) in r.iter_mut().enumerate() {
            let (v, da, dk, dc) = self.row(x, i);
            *ri = v;
            j[i * n] = da;
            j[i * n + 1 + i / self.per] = dk;
            j[i * n + n - 1] = dc;
        }
        Ok(())
    }
    fn jacobian_pattern(&self) -> Option<JacobianPattern> {
        if !self.sparse {
            return None;
        }
        let n = self.n();
        let mut p = JacobianPattern {
            start: vec![0],
            cols: Vec::new(),
        };
        for i in 0..self.n_residuals() {
            p.cols.extend([0, 1 + i / self.per, n - 1]);
            p.start.push(p.cols.len());
        }
        if self.bad_pattern {
            p.cols.swap(0, 1);
        }
        Some(p)
    }
    fn jacobian_sparse(&self, x: &[f64], r: &mut [f64], vals: &mut [f64]) -> Result<(), EvalError> {
        for (i, ri) in r.iter_mut().enumerate() {
            let (v, da, dk, dc) = self.row(x, i);
            *ri = v;
            vals[3 * i..3 * i + 3].copy_from_slice(&[da, dk, dc]);
        }
        if let Some(t) = self.nan_at {
            vals[t] = f64::NAN;
        }
        Ok(())
    }
}

#[test]
fn sparse_jacobian_path_matches_the_dense_one() {
    let (bands, per) = (30, 12);
    let x0: Vec<f64> = std::iter::once(1.0)
        .chain(std::iter::repeat_n(0.5, bands))
        .chain(std::iter::once(0.0))
        .collect();
    let n = x0.len();
    let mut b = Bounds::new(vec![0.0; n], vec![10.0; n]);
    b.lower[n - 1] = -1.0;
    let dense = solve(&Bands::new(bands, per, false), &x0, &b, &defaults()).unwrap();
    let sparse = solve(&Bands::new(bands, per, true), &x0, &b, &defaults()).unwrap();
    assert!(dense.termination.is_success() && sparse.termination.is_success());
    for (p, q) in dense.params.iter().zip(&sparse.params) {
        assert!(
            (p.value - q.value).abs() <= 1e-9 * p.value.abs().max(1.0),
            "{p:?} {q:?}"
        );
        let (se, sq) = (p.stderr.unwrap(), q.stderr.unwrap());
        assert!((se - sq).abs() <= 1e-6 * se, "{}: {se} vs {sq}", p.name);
    }
    assert_eq!(dense.rank, sparse.rank);
    // A fixed parameter (lower = upper) drops its column from the sparse form.
    let mut bf = b.clone();
    bf.lower[3] = 0.5;
    bf.upper[3] = 0.5;
    let df = solve(&Bands::new(bands, per, false), &x0, &bf, &defaults()).unwrap();
    let sf = solve(&Bands::new(bands, per, true), &x0, &bf, &defaults()).unwrap();
    assert_eq!(sf.params[3].missing, Some(MissingStderr::Fixed));
    for (p, q) in df.params.iter().zip(&sf.params) {
        assert!((p.value - q.value).abs() <= 1e-9 * p.value.abs().max(1.0));
    }
    // A malformed pattern is refused up front; a NaN entry is a failed evaluation at the start
    // (reported with its row-major index), not a panic.
    let mut bad = Bands::new(bands, per, true);
    bad.bad_pattern = true;
    assert!(matches!(
        solve(&bad, &x0, &b, &defaults()),
        Err(LmError::Problem(_))
    ));
    let mut nan = Bands::new(bands, per, true);
    nan.nan_at = Some(3 * 5 + 1);
    let rep = solve(&nan, &x0, &b, &defaults()).unwrap();
    match rep.termination {
        Termination::EvaluationFailed(msg) => {
            assert!(
                msg.contains(&format!("index {}", 5 * n + 1 + 5 / per)),
                "{msg}"
            )
        }
        t => panic!("expected a failed start, got {t:?}"),
    }
    // As on the dense path, a non-finite entry in a fixed parameter's column is not used and
    // does not fail the evaluation (band 2's rows hold k_2 = column 3 in entry 1).
    let mut nan_fixed = Bands::new(bands, per, true);
    nan_fixed.nan_at = Some(3 * (2 * per) + 1);
    let rep = solve(&nan_fixed, &x0, &bf, &defaults()).unwrap();
    assert!(rep.termination.is_success(), "{:?}", rep.termination);
    for (p, q) in sf.params.iter().zip(&rep.params) {
        assert_eq!(p.value, q.value);
    }
}

/// `P` with [`LeastSquaresProblem::speculative_jacobian`] set as given (everything else
/// delegated), and optionally a Jacobian that fails where `x[0] > jac_fails_above` while the
/// residuals stay fine.
struct Speculating<'a, P> {
    inner: &'a P,
    speculate: bool,
    jac_fails_above: f64,
}

impl<P: LeastSquaresProblem> LeastSquaresProblem for Speculating<'_, P> {
    fn n_params(&self) -> usize {
        self.inner.n_params()
    }
    fn n_residuals(&self) -> usize {
        self.inner.n_residuals()
    }
    fn residuals(&self, x: &[f64], r: &mut [f64]) -> Result<(), EvalError> {
        self.inner.residuals(x, r)
    }
    fn jacobian(&self, x: &[f64], r: &mut [f64], j: &mut [f64]) -> Result<(), EvalError> {
        self.inner.jacobian(x, r, j)?;
        if x[0] > self.jac_fails_above {
            j[0] = f64::NAN;
        }
        Ok(())
    }
    fn speculative_jacobian(&self) -> bool {
        self.speculate
    }
}

/// Evaluating the Jacobian with the residuals at the first trial point of an iteration changes
/// nothing but the number of Jacobian evaluations: the same iterates, residual evaluations,
/// failure records and termination, on smooth problems, on one whose residuals fail in a
/// region (error and NaN), and on one whose Jacobian alone fails there.
#[test]
fn lm_speculative_jacobian_changes_only_the_jacobian_count() {
    fn check<P: LeastSquaresProblem>(name: &str, inner: &P, x0: &[f64], jac_fails_above: f64) {
        let run = |speculate| {
            let p = Speculating {
                inner,
                speculate,
                jac_fails_above,
            };
            solve(&p, x0, &unbounded(x0.len()), &defaults()).unwrap()
        };
        let (plain, spec) = (run(false), run(true));
        let xs = |r: &LmReport| {
            r.params
                .iter()
                .map(|p| p.value.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(xs(&spec), xs(&plain), "{name}: iterates");
        assert_eq!(spec.chi2.to_bits(), plain.chi2.to_bits(), "{name}");
        assert_eq!(spec.nfev, plain.nfev, "{name}: residual evaluations");
        assert_eq!(spec.iterations, plain.iterations, "{name}");
        assert_eq!(
            spec.n_failed_evaluations, plain.n_failed_evaluations,
            "{name}"
        );
        assert_eq!(
            format!("{:?}", spec.termination),
            format!("{:?}", plain.termination),
            "{name}"
        );
        assert!(spec.njev >= plain.njev, "{name}");
    }
    let rosen = Rosenbrock { n: 2 };
    check("rosenbrock", &rosen, &[-1.2, 1.0], f64::INFINITY);
    check(
        "rosenbrock, Jacobian fails at x > 0.5",
        &rosen,
        &[-1.2, 1.0],
        0.5,
    );
    check(
        "failing decay (error)",
        &FailingDecay::new(false),
        &[1.0, 5.0],
        f64::INFINITY,
    );
    check(
        "failing decay (NaN)",
        &FailingDecay::new(true),
        &[1.0, 5.0],
        f64::INFINITY,
    );
    check("two wells", &TwoWells, &[-0.3, 0.0], f64::INFINITY);
}
