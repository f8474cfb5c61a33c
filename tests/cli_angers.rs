//! `cuticle validate angers --posterior` end to end through the installed binary: refusals of
//! bad settings (named, before any sampling), and a run on a two-leaf copy of ANGERS (shared
//! data, which CI has) that writes the per-leaf table and the summary.

mod common;

use common::cuticle;
use std::path::{Path, PathBuf};

fn angers_dir() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/prospect/datasets/angers"
    ))
}

/// A copy of the ANGERS folder with its first `n` leaves only.
fn subset(dir: &Path, n: usize) {
    std::fs::create_dir_all(dir).unwrap();
    let src = angers_dir();
    for f in ["reflectance.csv", "transmittance.csv"] {
        let text = std::fs::read_to_string(src.join(f)).unwrap();
        let out: Vec<String> = text
            .lines()
            .map(|l| l.split(',').take(n + 1).collect::<Vec<_>>().join(","))
            .collect();
        std::fs::write(dir.join(f), out.join("\n") + "\n").unwrap();
    }
    let text = std::fs::read_to_string(src.join("biochemistry.csv")).unwrap();
    let out: Vec<&str> = text.lines().take(n + 1).collect();
    std::fs::write(dir.join("biochemistry.csv"), out.join("\n") + "\n").unwrap();
}

#[test]
fn posterior_refuses_bad_settings_and_runs_on_two_leaves() {
    let tmp = std::env::temp_dir().join(format!("cuticle-cli-angers-{}", std::process::id()));
    let data = tmp.join("angers2");
    subset(&data, 2);
    let d = data.to_str().unwrap();
    for (extra, needle) in [
        (&["--merit", "lsq"][..], "--merit"),
        (&["--steps", "10"][..], "--steps 10"),
        (&["--tau-factor=-1"][..], "--tau-factor -1"),
        (&["--residual-correlation", "ar2"][..], "`ar2`"),
    ] {
        let mut args = vec!["validate", "angers", "--data", d, "--posterior"];
        args.extend_from_slice(extra);
        let (code, _, err) = cuticle(&args);
        assert_ne!(code, 0, "{extra:?} accepted");
        assert!(err.contains(needle), "{extra:?}: {err}");
    }
    let (leaves, summary) = (tmp.join("leaves.csv"), tmp.join("summary.csv"));
    let (code, out, err) = cuticle(&[
        "validate",
        "angers",
        "--data",
        d,
        "--posterior",
        "--window",
        "1700:2400",
        "--steps",
        "1500",
        "--residual-correlation",
        "ar1",
        "--quiet",
        "--out",
        leaves.to_str().unwrap(),
        "--summary-csv",
        summary.to_str().unwrap(),
    ]);
    // Exit 0 when the window's bars are met on these two leaves, 1 when missed: either way a
    // judged result, never a crash.
    assert!(code == 0 || code == 1, "exit {code}: {err}");
    assert!(
        out.contains("PROSPECT-D posterior of ANGERS (2 leaves)"),
        "{out}"
    );
    assert!(
        out.contains("EWT  1700-2400") && out.contains("LMA  1700-2400"),
        "{out}"
    );
    let table = std::fs::read_to_string(&leaves).unwrap();
    let rows: Vec<&str> = table.lines().filter(|l| !l.starts_with('#')).collect();
    assert_eq!(rows.len(), 3, "{table}");
    let head: Vec<&str> = rows[0].split(',').collect();
    let col = |name: &str| head.iter().position(|h| *h == name).unwrap();
    let (cw, rho, fac) = (col("cw_median"), col("rho_r"), col("sigma_factor_r"));
    for r in &rows[1..] {
        let cells: Vec<&str> = r.split(',').collect();
        assert_eq!(cells.len(), head.len(), "{r}");
        let v: f64 = cells[cw].parse().unwrap();
        assert!(v > 1.0 && v < 60.0, "EWT median {v} mg cm⁻²");
        // PROSPECT-D's misfit of a real leaf is smooth: strongly correlated, σ widened.
        let (rho, fac): (f64, f64) = (cells[rho].parse().unwrap(), cells[fac].parse().unwrap());
        assert!(rho > 0.5 && rho < 1.0, "ρ_R {rho}");
        assert!(
            (fac - ((1.0 + rho) / (1.0 - rho)).sqrt()).abs() < 1e-2 * fac,
            "{fac} vs ρ {rho}"
        );
    }
    assert!(out.contains("AR(1) residuals"), "{out}");
    let s = std::fs::read_to_string(&summary).unwrap();
    assert!(s.lines().any(|l| l.starts_with("EWT,1700-2400,2,")), "{s}");
    // No temporary file is left beside the outputs.
    let names: Vec<String> = std::fs::read_dir(&tmp)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.contains(".tmp")), "{names:?}");
    let _ = std::fs::remove_dir_all(&tmp);
}
