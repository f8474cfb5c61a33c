//! End to end through the installed binary: `cuticle sample --tempering` on a simulated
//! one-band coffee leaf (multimodal wax thickness, SPEC §7) and `cuticle study stability --quick`.

use cuticle::recovery::{diffuse_c, simulate_leaf, SPECIES};
use cuticle::registry::Registry;
use std::path::PathBuf;
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cuticle-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A one-band (550 nm) mirror dataset of a coffee leaf (d = 403 nm) with 5 % noise.
fn dataset(dir: &std::path::Path) -> PathBuf {
    let reg = Registry::builtin().unwrap();
    let m = reg.get("leaf_mirror").unwrap();
    let c = diffuse_c(&reg, &[550.0]).unwrap();
    let (_, obs, _) = simulate_leaf(&m, &c, &SPECIES[0], &[550.0], 0.05, 5).unwrap();
    let outs: Vec<&str> = m.outputs().iter().map(|o| o.name).collect();
    let mut s = String::from(
        "leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma,mode\n",
    );
    for o in &obs {
        let ch = match outs[o.output] {
            "brf_s" => "s",
            "brf_p" => "p",
            other => panic!("unexpected output {other}"),
        };
        s.push_str(&format!(
            "coffee-1,{:?},{:?},{:?},{:?},{ch},brf,{:?},{:?},mirror\n",
            o.geom.theta_i.to_degrees(),
            o.geom.theta_r.to_degrees(),
            o.geom.phi.to_degrees(),
            o.geom.wavelength_nm,
            o.value,
            o.sigma
        ));
    }
    let p = dir.join("coffee.csv");
    std::fs::write(&p, s).unwrap();
    p
}

#[test]
fn cli_sample_tempering_reports_thickness_modes_as_json_and_text() {
    let dir = tmp("modes");
    let data = dataset(&dir);
    let args = [
        "sample",
        data.to_str().unwrap(),
        "--model",
        "leaf_mirror",
        "--free",
        "sigma_nm,thickness_nm",
        "--per-band",
        "k_l",
        "--start",
        "sigma_nm=30",
        "--start",
        "thickness_nm=300",
        "--bounds",
        "sigma_nm=10:250",
        "--bounds",
        "thickness_nm=0:1000",
        "--tempering",
        "--tempering-steps",
        "900",
        "--extra-bands",
        "460,700,950",
        "--quiet",
    ];
    let out = Command::new(env!("CARGO_BIN_EXE_cuticle"))
        .args(args)
        .args(["--format", "json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let j: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let modes = j["modes"].as_array().unwrap();
    assert!(modes.len() >= 2, "{j}");
    let w: f64 = modes.iter().map(|m| m["weight"].as_f64().unwrap()).sum();
    assert!((w - 1.0).abs() < 1e-9);
    assert!(modes
        .iter()
        .any(|m| { m["q025"].as_f64().unwrap() <= 403.0 && 403.0 <= m["q975"].as_f64().unwrap() }));
    assert_eq!(j["extra_bands"].as_array().unwrap().len(), 3);
    let out = Command::new(env!("CARGO_BIN_EXE_cuticle"))
        .args(args)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("modes of `thickness_nm`") && text.contains("extra bands"),
        "{text}"
    );
    assert!(
        text.contains("warning: the posterior of `thickness_nm` has"),
        "{text}"
    );
    // A parameter that is not free is a one-line error, exit 2.
    let out = Command::new(env!("CARGO_BIN_EXE_cuticle"))
        .args(args)
        .args(["--modes-param", "n_w"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--free"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn cli_study_stability_quick_writes_the_table_and_heat_maps() {
    let dir = tmp("stability");
    let out = Command::new(env!("CARGO_BIN_EXE_cuticle"))
        .args([
            "study",
            "stability",
            "--quick",
            "--out",
            dir.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("convergence rate"), "{text}");
    let csv = std::fs::read_to_string(dir.join("stability.csv")).unwrap();
    assert_eq!(csv.lines().count(), 2 + 4 * 5);
    for f in [
        "stability_cells.csv",
        "stability_lc.csv",
        "stability_lm_convergence.png",
        "stability_lm_convergence.svg",
        "stability_lbfgs_sigma_bias.png",
    ] {
        assert!(dir.join(f).exists(), "{f}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}
