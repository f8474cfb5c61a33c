//! `cuticle sample --residual-correlation` through the installed binary: on a PROSPECT-D leaf
//! with smooth (AR(1)) noise the report measures the residuals' correlation per output, warns
//! with independent residuals, scales σ with `ar1` (wider intervals), and refuses an unknown
//! name or `ar1` with `--tempering`, naming the field.

mod common;

use common::cuticle as run;
use cuticle::registry::Registry;
use cuticle_models::model::Geometry;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// One leaf's R and T at 400–2500 nm every 2 nm (N 1.5, Cab 35, Cw 0.011, Cm 0.0045) with
/// AR(1) noise, ρ = 0.95 between neighbouring rows, sd 0.004, in the data-layer schema.
fn leaf_csv() -> String {
    let m = Registry::builtin().unwrap().get("prospect_d").unwrap();
    let names: Vec<&str> = m.params().iter().map(|s| s.name).collect();
    let mut p: Vec<f64> = m.params().iter().map(|s| s.default).collect();
    for (k, v) in [("n", 1.5), ("cab", 35.0), ("cw", 0.011), ("cm", 0.0045)] {
        p[names.iter().position(|n| *n == k).unwrap()] = v;
    }
    let geoms: Vec<Geometry> = (200..=1250)
        .map(|k| Geometry {
            wavelength_nm: 2.0 * k as f64,
            ..Default::default()
        })
        .collect();
    let mut out = vec![0.0; 2 * geoms.len()];
    m.eval(&p, &geoms, &mut out).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(17);
    let (rho, sd) = (0.95f64, 0.004);
    let mut s = String::from(
        "leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma,mode\n",
    );
    for (o, mode) in [(0usize, "dhrf"), (1, "transmission")] {
        let mut e = 0.0;
        for (g, geom) in geoms.iter().enumerate() {
            let z: f64 = StandardNormal.sample(&mut rng);
            e = if g == 0 {
                sd * z
            } else {
                rho * e + (1.0 - rho * rho).sqrt() * sd * z
            };
            s.push_str(&format!(
                "leaf,0,0,0,{:?},total,brf,{:?},{sd:?},{mode}\n",
                geom.wavelength_nm,
                out[2 * g + o] + e
            ));
        }
    }
    s
}

#[test]
fn sample_measures_correlated_residuals_and_ar1_widens_the_intervals() {
    let dir = std::env::temp_dir().join(format!("cuticle-cli-ar1-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let data = dir.join("leaf.csv");
    std::fs::write(&data, leaf_csv()).unwrap();
    let d = data.to_str().unwrap();
    let common = [
        "sample",
        d,
        "--model",
        "prospect_d",
        "--free",
        "n,cab,cw,cm",
        "--steps",
        "2000",
        "--quiet",
        "--format",
        "json",
    ];
    let report = |rc: &str| -> serde_json::Value {
        let mut a = common.to_vec();
        a.extend_from_slice(&["--residual-correlation", rc]);
        let (code, out, err) = run(&a);
        assert_eq!(code, 0, "{rc}: {err}");
        serde_json::from_str(&out).unwrap()
    };
    let (white, ar1) = (report("white"), report("ar1"));
    let f_true = (1.95f64 / 0.05).sqrt();
    for (r, applied) in [(&white, false), (&ar1, true)] {
        let c = r["output_correlation"].as_array().unwrap();
        assert_eq!(c.len(), 2, "{c:?}");
        for o in c {
            let rho = o["rho"].as_f64().unwrap();
            assert!((rho - 0.95).abs() < 0.03, "{o}");
            assert!(
                (o["factor"].as_f64().unwrap() / f_true - 1.0).abs() < 0.3,
                "{o}"
            );
            assert_eq!(o["applied"].as_bool(), Some(applied), "{o}");
        }
    }
    let warned = |r: &serde_json::Value| {
        r["warnings"]
            .as_array()
            .unwrap()
            .iter()
            .any(|w| w.as_str().unwrap().contains("correlated along wavelength"))
    };
    assert!(warned(&white) && !warned(&ar1));
    let width = |r: &serde_json::Value, name: &str| {
        let p = r["params"]
            .as_array()
            .unwrap()
            .iter()
            .find(|p| p["name"] == name)
            .unwrap()
            .clone();
        p["q975"].as_f64().unwrap() - p["q025"].as_f64().unwrap()
    };
    for name in ["cab", "cw"] {
        let ratio = width(&ar1, name) / width(&white, name);
        assert!(
            ratio > 0.6 * f_true && ratio < 1.5 * f_true,
            "{name}: {ratio}"
        );
    }
    // Refusals name the flag.
    let mut a = common.to_vec();
    a.extend_from_slice(&["--residual-correlation", "pink"]);
    let (code, _, err) = run(&a);
    assert_ne!(code, 0);
    assert!(
        err.contains("--residual-correlation") && err.contains("`pink`"),
        "{err}"
    );
    let mut a = common.to_vec();
    a.extend_from_slice(&["--residual-correlation", "ar1", "--tempering"]);
    let (code, _, err) = run(&a);
    assert_ne!(code, 0);
    assert!(err.contains("--tempering"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
