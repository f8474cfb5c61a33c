//! One conformance harness for every registered model (built-ins and composites), looping over
//! the registry (statrs' shared checker, emcee's shared `_test_normal`): finite outputs at
//! random valid points, the exact (dual-number) Jacobian against central finite differences,
//! declared output/param shapes, and `Send + Sync`.

use super::Registry;
use cuticle_models::model::{eval_with_jacobian, Geometry, Input, Model, ParamSpec};
use cuticle_models::scalar::Dual;
use cuticle_models::Dual4;
use std::sync::Arc;

/// Deterministic 64-bit LCG (Knuth MMIX) → uniform [0, 1).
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

/// A random value inside a spec's range, kept away from the ends (and from huge spans).
fn draw(s: &ParamSpec, rng: &mut Lcg) -> f64 {
    let (lo, hi) = match s.name {
        n if n.ends_with("n_w_slope") => (-1e-4, 1e-4),
        n if n.ends_with("thickness_nm") => (0.0, 5000.0),
        n if n.ends_with("lc_nm") => (300.0, 5000.0),
        n if n.ends_with("sigma_nm") => (5.0, 250.0),
        n if n.ends_with("slope") => (0.05, 0.8),
        _ => (s.min, s.max.min(s.min.abs().max(1.0) * 1e3)),
    };
    let u = 0.05 + 0.9 * rng.next();
    lo + u * (hi - lo)
}

fn draw_geometry(m: &dyn Model, rng: &mut Lcg) -> Geometry {
    let spectral = m.inputs().contains(&Input::Wavelength);
    Geometry::from_deg(
        5.0 + 70.0 * rng.next(),
        5.0 + 70.0 * rng.next(),
        360.0 * rng.next(),
        if spectral {
            450.0 + 1500.0 * rng.next()
        } else {
            550.0
        },
    )
}

fn assert_send_sync<T: Send + Sync + ?Sized>() {}

#[test]
fn conformance_registry_is_send_sync() {
    assert_send_sync::<Registry>();
    assert_send_sync::<Arc<dyn Model>>();
}

#[test]
fn conformance_every_model_finite_and_jacobian_matches_finite_differences() {
    let reg = Registry::builtin().unwrap();
    let mut rng = Lcg(0x5eed_cafe);
    let mut checked = 0;
    for m in reg.models() {
        let m = m.as_ref();
        assert!(!m.outputs().is_empty(), "{}: no outputs", m.id());
        assert!(!m.summary().is_empty());
        for s in m.params() {
            assert!(
                s.contains(s.default),
                "{}: default of {} outside its range",
                m.id(),
                s.name
            );
        }
        for _point in 0..6 {
            let p: Vec<f64> = loop {
                let p: Vec<f64> = m.params().iter().map(|s| draw(s, &mut rng)).collect();
                if m.check_params(&p).is_ok() {
                    break p;
                }
            };
            let geoms: Vec<Geometry> = (0..3).map(|_| draw_geometry(m, &mut rng)).collect();
            for g in &geoms {
                m.check_geometry(g).unwrap();
            }
            let n = geoms.len() * m.outputs().len();
            let mut v = vec![0.0; n];
            let mut j = vec![0.0; n * p.len()];
            eval_with_jacobian(m, &p, &geoms, &mut v, &mut j).unwrap();
            assert!(
                v.iter().all(|x| x.is_finite()),
                "{}: non-finite output at {p:?}",
                m.id()
            );
            assert!(
                j.iter().all(|x| x.is_finite()),
                "{}: non-finite Jacobian at {p:?}",
                m.id()
            );
            // Central differences at two step sizes; a disagreement between them marks a kink
            // (shadowing min, branch), where the check is skipped for that entry.
            let fd1 =
                cuticle_models::model::finite_difference_jacobian(m, &p, &geoms, 1e-5).unwrap();
            let fd2 =
                cuticle_models::model::finite_difference_jacobian(m, &p, &geoms, 1e-6).unwrap();
            for k in 0..j.len() {
                let scale = 1.0 + fd2[k].abs();
                if (fd1[k] - fd2[k]).abs() > 1e-4 * scale {
                    continue;
                }
                assert!(
                    (j[k] - fd2[k]).abs() <= 2e-5 * scale,
                    "{}: d out[{}]/d {} = {} (dual) vs {} (FD) at {p:?}",
                    m.id(),
                    k / p.len(),
                    m.params()[k % p.len()].name,
                    j[k],
                    fd2[k]
                );
                checked += 1;
            }
        }
    }
    assert!(
        checked > 1000,
        "too few Jacobian entries checked: {checked}"
    );
}

/// Every model writes its whole output block: an evaluation into a buffer full of NaN gives
/// bit for bit what one into zeros gives (f64 and dual), at random geometries and on a run of
/// 250 whole-nm bands (the spectrum fast paths). The objective's per-thread output buffers rely
/// on this: they are resized, not cleared, per proposal.
#[test]
fn conformance_every_model_writes_every_output() {
    let reg = Registry::builtin().unwrap();
    let mut rng = Lcg(0x0f11_10c5);
    for m in reg.models() {
        let m = m.as_ref();
        let p: Vec<f64> = loop {
            let p: Vec<f64> = m.params().iter().map(|s| draw(s, &mut rng)).collect();
            if m.check_params(&p).is_ok() {
                break p;
            }
        };
        let random: Vec<Geometry> = (0..5).map(|_| draw_geometry(m, &mut rng)).collect();
        let spectral = m.inputs().contains(&Input::Wavelength);
        let run: Vec<Geometry> = (0..250)
            .map(|k| {
                Geometry::from_deg(
                    30.0,
                    30.0,
                    180.0,
                    if spectral { 450.0 + k as f64 } else { 550.0 },
                )
            })
            .collect();
        for geoms in [random, run] {
            if geoms.iter().any(|g| m.check_geometry(g).is_err()) {
                continue;
            }
            let n = geoms.len() * m.outputs().len();
            let (mut zero, mut nan) = (vec![0.0; n], vec![f64::NAN; n]);
            m.eval(&p, &geoms, &mut zero).unwrap();
            m.eval(&p, &geoms, &mut nan).unwrap();
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(
                bits(&zero),
                bits(&nan),
                "{}: an output is left unwritten",
                m.id()
            );
            let pd: Vec<Dual> = p
                .iter()
                .enumerate()
                .map(|(k, &v)| Dual::new(v, if k == 0 { 1.0 } else { 0.0 }))
                .collect();
            let (mut zd, mut nd) = (
                vec![Dual::new(0.0, 0.0); n],
                vec![Dual::new(f64::NAN, f64::NAN); n],
            );
            m.eval_dual(&pd, &geoms, &mut zd).unwrap();
            m.eval_dual(&pd, &geoms, &mut nd).unwrap();
            let dbits = |v: &[Dual]| {
                v.iter()
                    .map(|x| (x.re.to_bits(), x.eps.to_bits()))
                    .collect::<Vec<_>>()
            };
            assert_eq!(
                dbits(&zd),
                dbits(&nd),
                "{}: a dual output is left unwritten",
                m.id()
            );
            // Four directions at once (the first four parameters): every output written, and
            // each lane the one-direction pass of its parameter (to rounding), values those
            // of the f64 pass.
            let np = p.len().min(4);
            let p4: Vec<Dual4> = p
                .iter()
                .enumerate()
                .map(|(k, &v)| {
                    let mut e = [0.0; 4];
                    if k < np {
                        e[k] = 1.0;
                    }
                    Dual4::new(v, e)
                })
                .collect();
            let (mut z4, mut n4) = (
                vec![Dual4::new(0.0, [0.0; 4]); n],
                vec![Dual4::new(f64::NAN, [f64::NAN; 4]); n],
            );
            m.eval_dual4(&p4, &geoms, &mut z4).unwrap();
            m.eval_dual4(&p4, &geoms, &mut n4).unwrap();
            let qbits = |v: &[Dual4]| {
                v.iter()
                    .map(|x| (x.re.to_bits(), x.eps.map(f64::to_bits)))
                    .collect::<Vec<_>>()
            };
            assert_eq!(
                qbits(&z4),
                qbits(&n4),
                "{}: a four-lane output is left unwritten",
                m.id()
            );
            for lane in 0..np {
                let pl: Vec<Dual> = p
                    .iter()
                    .enumerate()
                    .map(|(k, &v)| Dual::new(v, if k == lane { 1.0 } else { 0.0 }))
                    .collect();
                m.eval_dual(&pl, &geoms, &mut zd).unwrap();
                for (i, (a, b)) in z4.iter().zip(&zd).enumerate() {
                    let tol = 1e-9 * (1.0 + b.eps.abs());
                    assert!(
                        (a.eps[lane] - b.eps).abs() <= tol
                            || (a.eps[lane].is_nan() && b.eps.is_nan()),
                        "{}: output {i}, lane {lane}: {} vs {}",
                        m.id(),
                        a.eps[lane],
                        b.eps
                    );
                    assert!(
                        (a.re - zero[i]).abs() <= 1e-12 * (1.0 + zero[i].abs()),
                        "{}: output {i} value {} vs {}",
                        m.id(),
                        a.re,
                        zero[i]
                    );
                }
            }
        }
    }
}

/// Rows of a golden CSV (comment lines and the header skipped), with the header.
fn golden(name: &str) -> (Vec<String>, Vec<Vec<f64>>) {
    let path = format!(
        "{}/validation/reference/leaf/{name}",
        env!("CARGO_MANIFEST_DIR")
    );
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"));
    let t = crate::table::NumTable::parse(&text, &path).unwrap();
    (t.header, t.rows)
}

/// Evaluate registry model `id` on golden rows: parameters by column name, geometry from the
/// `*_deg` / `wavelength_nm` columns; returns the worst relative deviation over `outputs`.
fn worst_deviation(id: &str, file: &str, outputs: &[&str]) -> f64 {
    let reg = Registry::builtin().unwrap();
    let m = reg.get(id).unwrap();
    let (h, rows) = golden(file);
    let col = |n: &str| h.iter().position(|c| c == n);
    let mut worst = 0.0f64;
    for r in &rows {
        let p: Vec<f64> = m
            .params()
            .iter()
            .map(|s| col(s.name).map(|i| r[i]).unwrap_or(s.default))
            .collect();
        m.check_params(&p).unwrap();
        let get = |n: &str| col(n).map(|i| r[i]).unwrap_or(0.0);
        let g = Geometry::from_deg(
            get("theta_i_deg"),
            get("theta_r_deg"),
            get("phi_deg"),
            get("wavelength_nm"),
        );
        let mut out = vec![0.0; m.outputs().len()];
        m.eval(&p, &[g], &mut out).unwrap();
        for o in outputs {
            let k = m.outputs().iter().position(|s| s.name == *o).unwrap();
            let want = r[col(o).unwrap()];
            let dev = (out[k] - want).abs() / want.abs().max(1e-3);
            worst = worst.max(dev);
        }
    }
    worst
}

#[test]
fn leaf_mirror_matches_independent_tmm_scipy_evaluation() {
    let w = worst_deviation("leaf_mirror", "leaf_mirror_golden.csv", &["brf_s", "brf_p"]);
    eprintln!("leaf_mirror worst relative deviation {w:e}");
    assert!(w < 1e-12, "leaf_mirror worst relative deviation {w:e}");
}

#[test]
fn leaf_brf_ct_matches_pyscatmech_mueller_including_off_plane_stokes() {
    let w = worst_deviation(
        "leaf_brf_ct",
        "leaf_brf_ct_golden.csv",
        &["brf", "brf_s", "brf_p", "stokes_q", "stokes_u"],
    );
    eprintln!("leaf_brf_ct worst relative deviation {w:e}");
    assert!(w < 1e-10, "leaf_brf_ct worst relative deviation {w:e}");
}
