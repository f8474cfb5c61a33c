//! Tests of the batch fit and the sampling job on small simulated leaves (seeded).

use crate::batch::{fit_folder, observations_for, species_table};
use crate::data::Dataset;
use crate::fit::FitSpec;
use crate::registry::Registry;
use crate::sample::{sample, SampleSpec};
use cuticle_models::model::{Geometry, Model};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use std::path::PathBuf;
use std::sync::Arc;

/// A mirror-mode CSV for one leaf of `leaf_mirror` (bands 550 and 660 nm, θ = 10…70°), with
/// 1 % seeded noise.
fn mirror_csv(leaf: &str, sigma_nm: f64, seed: u64, header: bool) -> String {
    let reg = Registry::builtin().unwrap();
    let m = reg.get("leaf_mirror").unwrap();
    let mut p: Vec<f64> = m.params().iter().map(|s| s.default).collect();
    let i = m
        .params()
        .iter()
        .position(|s| s.name == "sigma_nm")
        .unwrap();
    p[i] = sigma_nm;
    let outs: Vec<&str> = m.outputs().iter().map(|o| o.name).collect();
    let (is, ip) = (
        outs.iter().position(|o| *o == "brf_s").unwrap(),
        outs.iter().position(|o| *o == "brf_p").unwrap(),
    );
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut s = String::new();
    if header {
        s.push_str("leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma,mode\n");
    }
    for lam in [550.0, 660.0] {
        for k in 0..13 {
            let th = 10.0 + 5.0 * k as f64;
            let g = Geometry::from_deg(th, th, 180.0, lam);
            let mut o = vec![0.0; outs.len()];
            m.eval(&p, &[g], &mut o).unwrap();
            for (ch, v) in [("s", o[is]), ("p", o[ip])] {
                let z: f64 = StandardNormal.sample(&mut rng);
                let sd = 0.01 * v;
                s.push_str(&format!(
                    "{leaf},{th},{th},180,{lam},{ch},brf,{:?},{sd:?},mirror\n",
                    v + sd * z
                ));
            }
        }
    }
    s
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cuticle-jobs-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn batch_fits_every_leaf_of_every_file_and_summarizes_species() {
    let dir = tmpdir("batch");
    let truths = [60.0, 75.0, 90.0];
    // Two leaves in one file, one in another.
    let a = mirror_csv("leaf-a", truths[0], 1, true) + &mirror_csv("leaf-b", truths[1], 2, false);
    std::fs::write(dir.join("one.csv"), a).unwrap();
    std::fs::write(
        dir.join("two.csv"),
        mirror_csv("leaf-c", truths[2], 3, true),
    )
    .unwrap();
    std::fs::write(dir.join("notes.txt"), "not a dataset").unwrap();
    let m = Registry::builtin().unwrap().get("leaf_mirror").unwrap();
    let seen = std::sync::atomic::AtomicUsize::new(0);
    let rep = fit_folder(&dir, m, &FitSpec::default(), &[], &|_, total| {
        assert_eq!(total, 3);
        seen.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(seen.into_inner(), 3);
    let ids: Vec<&str> = rep.leaves.iter().map(|l| l.leaf_id.as_str()).collect();
    assert_eq!(ids, ["leaf-a", "leaf-b", "leaf-c"]);
    let mut fitted = Vec::new();
    for (l, t) in rep.leaves.iter().zip(truths) {
        let f = l.fit.as_ref().unwrap();
        assert!(f.success, "{}", f.termination);
        let s = f.params.iter().find(|p| p.name == "sigma_nm").unwrap();
        let se = s.stderr.unwrap();
        assert!((s.value - t).abs() < 5.0 * se, "{} vs {t} ± {se}", s.value);
        fitted.push(s.value);
    }
    let st = rep.species.iter().find(|r| r.param == "sigma_nm").unwrap();
    assert_eq!((st.species.as_str(), st.n), ("unknown", 3));
    let mean = fitted.iter().sum::<f64>() / 3.0;
    assert!((st.mean - mean).abs() < 1e-12);
    assert_eq!(st.max, fitted.iter().copied().fold(f64::MIN, f64::max));
    assert_eq!(st.min, fitted.iter().copied().fold(f64::MAX, f64::min));
    // Per-band parameters are not summarized; the CSV has a row per leaf.
    assert!(rep.species.iter().all(|r| !r.param.contains('[')));
    assert_eq!(rep.leaves_csv().lines().count(), 4);
    assert_eq!(species_table(&rep.leaves).len(), rep.species.len());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn batch_of_a_folder_without_datasets_is_an_error_naming_it() {
    let dir = tmpdir("empty");
    let m = Registry::builtin().unwrap().get("leaf_mirror").unwrap();
    let e = fit_folder(&dir, m, &FitSpec::default(), &[], &|_, _| {}).unwrap_err();
    assert!(e.to_string().contains("holds no dataset"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn one_leaf(seed: u64) -> (Arc<dyn Model>, Vec<crate::problem::Observation>) {
    let m = Registry::builtin().unwrap().get("leaf_mirror").unwrap();
    let ds = Dataset::from_csv_str(&mirror_csv("leaf", 72.0, seed, true), "sim").unwrap();
    let obs = observations_for(&ds, m.as_ref(), &[]).unwrap();
    (m, obs)
}

#[test]
fn sample_posterior_agrees_with_lm_and_covers_the_truth() {
    let (m, obs) = one_leaf(7);
    let spec = SampleSpec {
        max_steps: 3000,
        seed: 11,
        ..SampleSpec::default()
    };
    let r = sample(m, obs, &spec).unwrap();
    let s = r.params.iter().find(|p| p.name == "sigma_nm").unwrap();
    let se = s.mode_stderr.unwrap();
    // Nearly Gaussian posterior: its sd matches the LM error bar, its median the mode.
    assert!((s.sd / se - 1.0).abs() < 0.2, "sd {} vs LM {se}", s.sd);
    assert!((s.median - s.mode).abs() < 0.3 * se);
    assert!(s.q025 < s.q16 && s.q16 < s.median && s.median < s.q84 && s.q84 < s.q975);
    assert!(
        (s.median - 72.0).abs() < 4.0 * s.sd,
        "{} ± {}",
        s.median,
        s.sd
    );
    assert!(r.tau_max.is_finite() && r.acceptance > 0.2 && r.acceptance < 0.9);
    assert!(r.log_posterior_max <= r.log_posterior_mode + 1e-6);
    assert!(r.burn >= r.steps / 10);
}

#[test]
fn sample_resumed_from_a_crash_equals_one_straight_run() {
    let dir = tmpdir("resume");
    let (m, obs) = one_leaf(8);
    let spec = |dir: PathBuf, steps: u64, resume: bool| SampleSpec {
        max_steps: steps,
        tau_factor: 0.0,
        seed: 5,
        chain_dir: Some(dir),
        resume,
        ..SampleSpec::default()
    };
    let (a, b) = (dir.join("a"), dir.join("b"));
    sample(m.clone(), obs.clone(), &spec(a.clone(), 600, false)).unwrap();
    // A crash after the last checkpoint: a torn line at the end of chain.csv.
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(a.join("chain.csv"))
        .unwrap();
    std::io::Write::write_all(&mut f, b"601,0,72.1,0.0").unwrap();
    drop(f);
    let ra = sample(m.clone(), obs.clone(), &spec(a.clone(), 1000, true)).unwrap();
    let rb = sample(m.clone(), obs.clone(), &spec(b.clone(), 1000, false)).unwrap();
    let ca = std::fs::read(a.join("chain.csv")).unwrap();
    let cb = std::fs::read(b.join("chain.csv")).unwrap();
    assert!(ca == cb, "resumed chain differs from the straight run");
    assert_eq!(ra.steps, 1000);
    assert_eq!(ra.params[0].median, rb.params[0].median);
    // Starting over into a used folder is refused.
    let e = sample(m, obs, &spec(b, 1000, false)).unwrap_err();
    assert!(e.to_string().contains("--resume"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A plain run records its moves in `state.json`: a resume without moves continues with them
/// (the same chain as one straight run with those moves), and other moves asked for by name
/// are refused naming `moves` and the saved ones.
#[test]
fn sample_resume_keeps_the_saved_moves_and_refuses_others() {
    use crate::solve::mcmc::MoveSet;
    let dir = tmpdir("resume-moves");
    let (m, obs) = one_leaf(8);
    let spec = |dir: PathBuf, steps: u64, resume: bool, moves: Option<MoveSet>| SampleSpec {
        max_steps: steps,
        tau_factor: 0.0,
        seed: 6,
        chain_dir: Some(dir),
        resume,
        moves,
        ..SampleSpec::default()
    };
    let stretch = || Some(MoveSet::parse("stretch").unwrap());
    let (a, b) = (dir.join("a"), dir.join("b"));
    sample(
        m.clone(),
        obs.clone(),
        &spec(a.clone(), 300, false, stretch()),
    )
    .unwrap();
    let e = sample(
        m.clone(),
        obs.clone(),
        &spec(a.clone(), 600, true, Some(MoveSet::de_snooker())),
    )
    .unwrap_err();
    let msg = e.to_string();
    assert!(
        msg.starts_with("moves = ") && msg.contains("`stretch:1`"),
        "{msg}"
    );
    sample(m.clone(), obs.clone(), &spec(a.clone(), 600, true, None)).unwrap();
    sample(m, obs, &spec(b.clone(), 600, false, stretch())).unwrap();
    let ca = std::fs::read(a.join("chain.csv")).unwrap();
    let cb = std::fs::read(b.join("chain.csv")).unwrap();
    assert!(
        ca == cb,
        "resumed chain (saved moves) differs from the straight run"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn sample_bad_settings_are_errors_naming_the_field() {
    let (m, obs) = one_leaf(9);
    let e = sample(
        m.clone(),
        obs.clone(),
        &SampleSpec {
            walkers: Some(2),
            ..SampleSpec::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().starts_with("walkers = 2"), "{e}");
    let e = sample(
        m,
        obs,
        &SampleSpec {
            resume: true,
            ..SampleSpec::default()
        },
    )
    .unwrap_err();
    assert!(e.to_string().contains("--chains"), "{e}");
}

#[test]
fn prior_parse_accepts_the_documented_forms_and_names_bad_ones() {
    use crate::problem::Prior;
    assert!(Prior::parse("normal(70, 10)").is_ok());
    assert!(Prior::parse("lognormal(4.2,0.3)").is_ok());
    assert!(Prior::parse("uniform(0,1)").is_ok());
    assert!(Prior::parse("halfcauchy(2)").is_ok());
    assert!(Prior::parse("truncnormal(1,1,0,5)").is_ok());
    assert!(Prior::parse("normal(1)").unwrap_err().contains("takes 2"));
    assert!(Prior::parse("beta(1,2)")
        .unwrap_err()
        .contains("unknown family"));
    assert!(Prior::parse("normal(1,x)")
        .unwrap_err()
        .contains("not a number"));
    assert!(Prior::parse("normal(1,-2)").is_err());
}

#[test]
fn fit_other_solvers_report_point_estimates_and_lbfgs_meets_lm() {
    use crate::fit::{fit_lm, fit_other};
    use crate::solve::other::OtherSolver;
    let (m, obs) = one_leaf(10);
    let spec = FitSpec::default();
    let lm = fit_lm(m.clone(), obs.clone(), &spec).unwrap();
    let bf = fit_other(m.clone(), obs.clone(), &spec, &OtherSolver::lbfgs()).unwrap();
    assert_eq!(bf.solver, "lbfgs");
    let s_lm = lm.params.iter().find(|p| p.name == "sigma_nm").unwrap();
    let s_bf = bf.params.iter().find(|p| p.name == "sigma_nm").unwrap();
    let se = s_lm.stderr.unwrap();
    assert!(
        (s_bf.value - s_lm.value).abs() < 0.05 * se,
        "{} vs {}",
        s_bf.value,
        s_lm.value
    );
    assert!((bf.chi2 - lm.chi2).abs() < 1e-6 * lm.chi2);
    for p in &bf.params {
        assert!(p.stderr.is_none());
        assert!(p
            .stderr_missing
            .as_deref()
            .unwrap()
            .contains("point estimate"));
    }
    let nm = fit_other(m, obs, &spec, &OtherSolver::nelder_mead()).unwrap();
    assert!(nm.chi2.is_finite() && nm.chi2 >= lm.chi2 * (1.0 - 1e-9));
    assert_eq!(nm.predicted.len(), nm.n_obs);
}

/// A PROSPECT-D leaf (N 1.6, Cab 45, Cw 0.012, Cm 0.005) at 400–2500 nm with smooth noise:
/// AR(1) along wavelength, lag-1 ρ = `rho`, marginal sd 0.004 (seeded), as R and T observations.
fn prospect_leaf_ar1(rho: f64, seed: u64) -> (Arc<dyn Model>, Vec<crate::problem::Observation>) {
    let m = Registry::builtin().unwrap().get("prospect_d").unwrap();
    let names: Vec<&str> = m.params().iter().map(|s| s.name).collect();
    let mut p: Vec<f64> = m.params().iter().map(|s| s.default).collect();
    for (k, v) in [("n", 1.6), ("cab", 45.0), ("cw", 0.012), ("cm", 0.005)] {
        p[names.iter().position(|n| *n == k).unwrap()] = v;
    }
    let geoms: Vec<Geometry> = (400..=2500)
        .map(|w| Geometry {
            wavelength_nm: w as f64,
            ..Default::default()
        })
        .collect();
    let no = m.outputs().len();
    let mut out = vec![0.0; geoms.len() * no];
    m.eval(&p, &geoms, &mut out).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let sd = 0.004;
    let mut obs = Vec::new();
    for o in 0..2 {
        let z0: f64 = StandardNormal.sample(&mut rng);
        let mut e = sd * z0;
        for (g, geom) in geoms.iter().enumerate() {
            if g > 0 {
                let z: f64 = StandardNormal.sample(&mut rng);
                e = rho * e + (1.0 - rho * rho).sqrt() * sd * z;
            }
            obs.push(crate::problem::Observation {
                geom: *geom,
                output: o,
                value: out[g * no + o] + e,
                sigma: sd,
            });
        }
    }
    (m, obs)
}

#[test]
fn ar1_residual_correlation_is_measured_reported_and_widens_the_posterior() {
    let rho = 0.98;
    let (m, obs) = prospect_leaf_ar1(rho, 5);
    let spec = |rc| SampleSpec {
        fit: FitSpec {
            free: ["n", "cab", "cw", "cm"].map(String::from).to_vec(),
            start: vec![
                ("n".into(), 1.5),
                ("cab".into(), 40.0),
                ("cw".into(), 0.01),
                ("cm".into(), 0.006),
            ],
            ..Default::default()
        },
        max_steps: 3000,
        seed: 3,
        residual_correlation: rc,
        ..SampleSpec::default()
    };
    use crate::sample::ResidualCorrelation as Rc;
    let white = sample(m.clone(), obs.clone(), &spec(Rc::White)).unwrap();
    let ar1 = sample(m, obs, &spec(Rc::Ar1)).unwrap();
    let f_true = ((1.0 + rho) / (1.0 - rho)).sqrt();
    for r in [&white, &ar1] {
        assert_eq!(r.output_correlation.len(), 2);
        for c in &r.output_correlation {
            assert_eq!(c.pairs, 2100, "{c:?}");
            assert!((c.rho - rho).abs() < 0.01, "{c:?}");
            assert!((c.factor / f_true - 1.0).abs() < 0.3, "{c:?}");
        }
    }
    // Independent residuals: not applied, and the report says the intervals are too narrow.
    assert!(white.output_correlation.iter().all(|c| !c.applied));
    assert!(
        white
            .warnings
            .iter()
            .any(|w| w.contains("correlated along wavelength")),
        "{:?}",
        white.warnings
    );
    // AR(1): applied, no such warning, and the posterior is wider by about the factor.
    assert!(ar1.output_correlation.iter().all(|c| c.applied));
    assert!(!ar1
        .warnings
        .iter()
        .any(|w| w.contains("correlated along wavelength")));
    let f = ar1.output_correlation[0].factor;
    for name in ["cab", "cw", "cm"] {
        let sd =
            |r: &crate::sample::SampleReport| r.params.iter().find(|p| p.name == name).unwrap().sd;
        let ratio = sd(&ar1) / sd(&white);
        assert!(
            (ratio / f - 1.0).abs() < 0.3,
            "{name}: sd ratio {ratio} vs factor {f}"
        );
    }
    // The wider posterior still holds the truth.
    let cab = ar1.params.iter().find(|p| p.name == "cab").unwrap();
    assert!(cab.q025 < 45.0 && 45.0 < cab.q975, "{cab:?}");
}

#[test]
fn tempered_sampling_refuses_the_ar1_likelihood_by_name() {
    let (m, obs) = one_leaf(3);
    let spec = SampleSpec {
        residual_correlation: crate::sample::ResidualCorrelation::Ar1,
        ..SampleSpec::default()
    };
    let e = crate::modes::sample_tempered(m, obs, &spec, &Default::default()).unwrap_err();
    assert!(e.to_string().contains("residual-correlation"), "{e}");
}

#[test]
fn sum_of_squares_without_residuals_equals_the_sum_over_residuals() {
    // Dense (PROSPECT-D: R and T at every band) and gathered (leaf_mirror: s and p of a model
    // with more outputs) layouts, and a subset of observations in scrambled order.
    let (mp, mut op) = prospect_leaf_ar1(0.5, 2);
    let (mm, om) = one_leaf(4);
    let sub: Vec<_> = (0..op.len()).rev().step_by(3).map(|i| op[i]).collect();
    op.reverse();
    for (m, obs) in [(mp.clone(), op), (mp, sub), (mm, om)] {
        let prob = crate::fit::problem(m, obs, &FitSpec::default()).unwrap();
        let x = prob.start().to_vec();
        let mut r = vec![0.0; prob.n_residuals()];
        prob.residuals(&x, &mut r).unwrap();
        let direct: f64 = r.iter().map(|v| v * v).sum();
        let q = prob.sum_sq_residuals(&x).unwrap();
        assert!((q - direct).abs() <= 1e-12 * direct, "{q} vs {direct}");
    }
}
