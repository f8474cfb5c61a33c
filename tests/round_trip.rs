//! Round trip of issue 5: a leaf with known parameters → the simulated instrument (shot, read
//! and dark noise, 10-bit quantization, polarizer efficiency and axis error, lamp drift) →
//! `acquire` → `reduce` → the reduced reflectance equals the model at the true parameters
//! within the injected noise: χ²/dof ≈ 1 with the reduction's own σ.

use cuticle::acquire::{load_plan, parse_plan, run_acquisition, AutoObserver, Devices, ScanPlan};
use cuticle::data::{Channel, Dataset};
use cuticle::reduce::{reduce_to_dataset, ReduceOptions};
use cuticle::registry::Registry;
use cuticle_models::model::Geometry;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cuticle-rt-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn plan(file: &str, bands: &[f64]) -> ScanPlan {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("datasets/plans")
        .join(file);
    load_plan(&p).unwrap().with_bands(bands).unwrap()
}

/// χ² at the simulator's true parameters over the rows of `channels`, and the row count.
fn chi2_at_truth(plan: &ScanPlan, ds: &Dataset, channels: &[Channel]) -> (f64, usize) {
    let reg = Registry::builtin().unwrap();
    let model = reg.get(plan.simulator.model_id(plan.mode)).unwrap();
    let outs: Vec<&str> = model.outputs().iter().map(|o| o.name).collect();
    let (mut chi2, mut n) = (0.0, 0);
    for i in 0..ds.len() {
        let r = ds.row(i);
        if !channels.contains(&r.channel) {
            continue;
        }
        let wl = r.wavelength_nm;
        let p: Vec<f64> = model
            .params()
            .iter()
            .map(|s| {
                plan.simulator
                    .params
                    .get(s.name)
                    .map(|v| v.at(wl).unwrap())
                    .unwrap_or(s.default)
            })
            .collect();
        let g = Geometry::from_deg(r.theta_i_deg, r.theta_r_deg, r.phi_deg, wl);
        let mut out = vec![0.0; outs.len()];
        model.eval(&p, &[g], &mut out).unwrap();
        let name = r.channel.model_output().unwrap();
        let want = out[outs.iter().position(|o| *o == name).unwrap()];
        chi2 += ((r.value - want) / r.sigma).powi(2);
        n += 1;
    }
    (chi2, n)
}

fn round_trip(plan: &ScanPlan, name: &str, channels: &[Channel]) -> f64 {
    let out = tmp(name);
    let mut dev = Devices::simulated(plan).unwrap();
    let s = run_acquisition(plan, &mut dev, &out, &mut AutoObserver::default()).unwrap();
    assert!(s.complete);
    let (ds, _) = reduce_to_dataset(&out, &ReduceOptions::default()).unwrap();
    let (chi2, n) = chi2_at_truth(plan, &ds, channels);
    let _ = std::fs::remove_dir_all(&out);
    let r = chi2 / n as f64;
    // χ²/N of N independent unit normals has mean 1 and spread √(2/N) (0.09–0.16 here). The
    // reduction's σ is slightly conservative (a 1/√12 DN quantization floor on every ROI mean,
    // the white reference's error counted in every row), and rows sharing a white set are
    // correlated, so the band is [0.6, 1.4]: σ wrong by a factor 1.3 either way, or noise the
    // reduction does not account for, fails it. (Seeded: measured 0.755 mirror, 0.876 BRF.)
    assert!(
        (0.6..=1.4).contains(&r),
        "{name}: chi2/N = {r:.3} over {n} rows, outside [0.6, 1.4]"
    );
    eprintln!("{name}: chi2/N = {r:.4} over {n} rows");
    r
}

#[test]
fn round_trip_mirror_scan_reduces_to_the_model_within_the_noise() {
    let p = plan("thesis-mirror.toml", &[460.0, 550.0, 660.0]);
    round_trip(&p, "mirror", &[Channel::S, Channel::P]);
}

#[test]
fn round_trip_brf_scan_reduces_to_the_model_within_the_noise() {
    // The thesis BRF plan with fewer poses (3 θi × 3 φ × 3 θr, all four α, one band) keeps
    // the test short; everything else (camera, references, simulator truth) is the shipped plan.
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("datasets/plans/thesis-brf.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    let edit = |t: String, key: &str, value: &str| {
        let start = t.find(&format!("\n{key} = ")).unwrap() + 1;
        let end = start + t[start..].find('\n').unwrap();
        format!("{}{key} = {value}{}", &t[..start], &t[end..])
    };
    let text = edit(text, "theta_i_deg", "[0, 36, 60]");
    let text = edit(text, "phi_deg", "[10, 90, 180]");
    let text = edit(text, "theta_r_deg", "[0, 36, 60]");
    let p = parse_plan(&text, &path)
        .unwrap()
        .with_bands(&[550.0])
        .unwrap();
    assert_eq!(p.theta_i_deg, [0.0, 36.0, 60.0]);
    round_trip(
        &p,
        "brf",
        &[Channel::Total, Channel::StokesQ, Channel::StokesU],
    );
}
