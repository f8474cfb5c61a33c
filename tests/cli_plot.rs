//! `cuticle plot brf|dhrf` end to end through the installed binary: a small BRF scan (the
//! `leaf_brf_ct` model on the thesis views and azimuths) written as a dataset, the figures
//! drawn from it, from a model and from both, and bad input refused with exit status 2 and a
//! one-line message naming the option, the value and the fix.

use cuticle::data::{Channel, Dataset, Mode, Quantity, Row};
use cuticle::models::Geometry;
use cuticle::registry::Registry;
use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cuticle-cli-plot-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// θi 0 and 36°, four bands, thesis views × φ 10…180°, channels total/pol/unpol, as
/// `dir/scan/` (data.csv + manifest.toml).
fn scan(dir: &Path) -> PathBuf {
    let reg = Registry::builtin().unwrap();
    let m = reg.get("leaf_brf_ct").unwrap();
    let p: Vec<f64> = m.params().iter().map(|s| s.default).collect();
    let outs: Vec<&str> = m.outputs().iter().map(|o| o.name).collect();
    let k = |n: &str| outs.iter().position(|o| *o == n).unwrap();
    let mut ds = Dataset::new(Quantity::Brf);
    for ti in [0.0, 36.0] {
        for wl in [460.0, 550.0, 680.0, 780.0] {
            for tr in [0.0, 12.0, 24.0, 36.0, 42.0, 48.0, 54.0, 60.0, 66.0, 72.0] {
                for j in 1..=18 {
                    let phi = 10.0 * j as f64;
                    let mut o = vec![0.0; outs.len()];
                    m.eval(&p, &[Geometry::from_deg(ti, tr, phi, wl)], &mut o)
                        .unwrap();
                    let (i, q, u) = (o[k("brf")], o[k("stokes_q")], o[k("stokes_u")]);
                    let lp = q.hypot(u);
                    for (c, v) in [
                        (Channel::Total, i),
                        (Channel::Pol, lp),
                        (Channel::Unpol, i - lp),
                    ] {
                        ds.push(Row {
                            leaf_id: "leaf-a",
                            theta_i_deg: ti,
                            theta_r_deg: tr,
                            phi_deg: phi,
                            wavelength_nm: wl,
                            channel: c,
                            value: v,
                            sigma: 1e-3,
                            mode: Some(Mode::Brf),
                        })
                        .unwrap();
                    }
                }
            }
        }
    }
    let out = dir.join("scan");
    ds.save(&out).unwrap();
    out
}

fn cuticle(args: &[&str]) -> (bool, i32, String, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_cuticle"))
        .args(args)
        .output()
        .unwrap();
    (
        o.status.success(),
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

fn figure_ok(stem: &Path) {
    let png = std::fs::read(stem.with_extension("png")).unwrap();
    assert!(
        png.len() > 10_000 && &png[1..4] == b"PNG",
        "{}",
        stem.display()
    );
    let svg = std::fs::read_to_string(stem.with_extension("svg")).unwrap();
    assert!(
        svg.len() > 10_000 && svg.contains("<svg"),
        "{}",
        stem.display()
    );
}

#[test]
fn plot_brf_and_dhrf_draw_data_models_and_refuse_bad_input() {
    let d = tmp("all");
    let ds = scan(&d);
    let dss = ds.to_str().unwrap();
    let stem = |n: &str| d.join(n).to_str().unwrap().to_string();

    // Data, model, both.
    let (ok, _, out, err) = cuticle(&[
        "plot",
        "brf",
        dss,
        "--theta-i",
        "36",
        "--band",
        "550",
        "--out",
        &stem("data"),
    ]);
    assert!(ok, "{err}");
    assert!(
        out.contains("data.png") && out.contains("data.svg"),
        "{out}"
    );
    figure_ok(&d.join("data"));
    let (ok, _, _, err) = cuticle(&[
        "plot",
        "brf",
        "--model",
        "leaf_brf_ghs",
        "--set",
        "sigma_nm=71.67,thickness_nm=403",
        "--set",
        "k_l=0.13",
        "--theta-i",
        "36",
        "--band",
        "550",
        "--out",
        &stem("model"),
    ]);
    assert!(ok, "{err}");
    figure_ok(&d.join("model"));
    let (ok, _, _, err) = cuticle(&[
        "plot",
        "brf",
        dss,
        "--model",
        "leaf_brf_ct",
        "--theta-i",
        "0",
        "--band",
        "680",
        "--out",
        &stem("both"),
    ]);
    assert!(ok, "{err}");
    figure_ok(&d.join("both"));
    let svg = std::fs::read_to_string(d.join("both.svg")).unwrap();
    assert!(svg.contains("measured") && svg.contains("model leaf_brf_ct"));

    // DHRF: PROSPECT-D fitted (default) and given.
    let (ok, _, out, err) = cuticle(&["plot", "dhrf", dss, "--out", &stem("dhrf")]);
    assert!(ok, "{err}");
    assert!(out.contains("fitted") && out.contains("θi = 0°"), "{out}");
    figure_ok(&d.join("dhrf"));
    let (ok, _, out, err) = cuticle(&[
        "plot",
        "dhrf",
        dss,
        "--theta-i",
        "36",
        "--prospect",
        "n=1.8,cab=50",
        "--out",
        &stem("dhrf36"),
    ]);
    assert!(ok, "{err}");
    assert!(out.contains("given") && out.contains("cab = 50"), "{out}");
    figure_ok(&d.join("dhrf36"));

    // Bad input: exit 2, one line naming the option, the value and the choices or fix.
    for (args, needles) in [
        (
            vec!["plot", "brf", dss, "--theta-i", "30", "--band", "550"],
            vec!["--theta-i 30", "0, 36"],
        ),
        (
            vec!["plot", "brf", dss, "--theta-i", "36", "--band", "551"],
            vec!["--band 551", "460, 550, 680, 780"],
        ),
        (
            vec![
                "plot",
                "brf",
                "--model",
                "leaf_brf_ghs",
                "--set",
                "sigma=3",
                "--theta-i",
                "36",
                "--band",
                "550",
            ],
            vec!["sigma", "cuticle models show leaf_brf_ghs"],
        ),
        (
            vec![
                "plot",
                "brf",
                "--model",
                "leaf_brf_ghs",
                "--set",
                "sigma_nm=-3",
                "--theta-i",
                "36",
                "--band",
                "550",
            ],
            vec!["sigma_nm", "-3"],
        ),
        (
            vec![
                "plot",
                "brf",
                "--model",
                "prospect_d",
                "--theta-i",
                "36",
                "--band",
                "550",
            ],
            vec!["--model prospect_d", "leaf_brf_ghs"],
        ),
        (
            vec![
                "plot",
                "brf",
                "--set",
                "k_l=0.1",
                "--theta-i",
                "36",
                "--band",
                "550",
            ],
            vec!["--set needs --model"],
        ),
        (
            vec!["plot", "dhrf", dss, "--prospect", "cab=900"],
            vec!["cab", "900", "[0, 200]"],
        ),
        (
            vec!["plot", "dhrf", dss, "--prospect", "chl=40"],
            vec!["--prospect `chl`", "cab"],
        ),
        (
            vec!["plot", "dhrf", dss, "--theta-i", "12"],
            vec!["--theta-i 12", "0, 36"],
        ),
    ] {
        let mut a = args.clone();
        let bad = stem("bad");
        a.extend(["--out", bad.as_str()]);
        let (ok, code, _, err) = cuticle(&a);
        assert!(!ok && code == 2, "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "{err}");
        for n in needles {
            assert!(err.contains(n), "{args:?}: `{n}` not in {err}");
        }
        assert!(!d.join("bad.png").exists() && !d.join("bad.svg").exists());
    }
    std::fs::remove_dir_all(&d).ok();
}
