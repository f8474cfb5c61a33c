//! Recovery on simulated leaves (`cuticle validate recovery`): leaves with the thesis's species
//! values (SPEC §11: σs drawn from each species' mean ± sd, truncated to its range; lc 1.2 µm;
//! coffee 403 nm and pothos 4.2 µm wax films, strawberry none) are measured on the thesis
//! mirror plan with seeded Gaussian noise, fitted by LM (σs free, c(λ) per band, the rest
//! held at the truth, as the thesis fit), and the reported intervals are checked against the
//! truth: σs within ±1 stderr (nominal 68.3 %) and ±1.96 stderr (nominal 95 %) at their
//! nominal rates (±5 points), and recovered within its 95 % interval in ≥ 90 % of repeats.

use crate::demo::mirror_angles_deg;
use crate::fit::{fit_lm, FitSpec};
use crate::problem::Observation;
use crate::registry::Registry;
use cuticle_models::model::Geometry;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use rayon::prelude::*;
use serde::Serialize;

/// One species of SPEC §11.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct Species {
    /// Name.
    pub name: &'static str,
    /// σs mean (nm).
    pub sigma_mean: f64,
    /// σs sd (nm).
    pub sigma_sd: f64,
    /// σs range (nm).
    pub sigma_range: (f64, f64),
    /// Wax film thickness (nm; 0 = none).
    pub thickness_nm: f64,
}

/// The thesis species (SPEC §11).
pub const SPECIES: [Species; 3] = [
    Species {
        name: "coffee",
        sigma_mean: 71.67,
        sigma_sd: 12.24,
        sigma_range: (57.25, 87.22),
        thickness_nm: 403.0,
    },
    Species {
        name: "pothos",
        sigma_mean: 46.11,
        sigma_sd: 6.83,
        sigma_range: (38.7, 55.37),
        thickness_nm: 4200.0,
    },
    Species {
        name: "strawberry",
        sigma_mean: 92.41,
        sigma_sd: 9.48,
        sigma_range: (79.17, 115.0),
        thickness_nm: 0.0,
    },
];

/// Bands of the simulated measurement (four of the thesis's 36).
pub const BANDS: [f64; 4] = [460.0, 550.0, 662.0, 780.0];

/// One repeat.
#[derive(Clone, Debug, Serialize)]
pub struct Repeat {
    /// Species.
    pub species: &'static str,
    /// Repeat index.
    pub index: usize,
    /// True σs (nm).
    pub sigma_true: f64,
    /// Fitted σs (nm).
    pub sigma_fit: f64,
    /// Its standard error (nm), if reported.
    pub stderr: Option<f64>,
    /// Whether LM converged.
    pub converged: bool,
}

/// Per-species result.
#[derive(Clone, Debug, Serialize)]
pub struct SpeciesResult {
    /// Species.
    pub species: &'static str,
    /// Repeats.
    pub n: usize,
    /// Converged fits with a standard error.
    pub usable: usize,
    /// Fraction with |σ̂ − σ| ≤ stderr (nominal 0.683).
    pub cover68: f64,
    /// Fraction with |σ̂ − σ| ≤ 1.96 stderr (nominal 0.95).
    pub cover95: f64,
    /// Mean of σ̂ − σ (nm).
    pub bias: f64,
    /// RMSE of σ̂ (nm).
    pub rmse: f64,
    /// Mean reported stderr (nm).
    pub mean_stderr: f64,
    /// Every criterion met.
    pub passed: bool,
}

/// The study.
#[derive(Clone, Debug, Serialize)]
pub struct Recovery {
    /// Per species.
    pub species: Vec<SpeciesResult>,
    /// Every repeat.
    pub repeats: Vec<Repeat>,
    /// Relative noise.
    pub noise_rel: f64,
    /// Seed.
    pub seed: u64,
    /// Wall time (s).
    pub seconds: f64,
    /// All species passed.
    pub passed: bool,
}

/// A seed per (species, repeat), independent of the others (SplitMix64 of the pair).
fn seed_of(seed: u64, s: usize, r: usize) -> u64 {
    let mut z = seed ^ ((s as u64) << 48) ^ (r as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Run `repeats` simulated leaves per species with relative noise `noise_rel`.
///
/// # Errors
/// A setting out of range (in words) or an internal model failure.
pub fn run(repeats: usize, noise_rel: f64, seed: u64) -> Result<Recovery, String> {
    if repeats < 10 {
        return Err(format!(
            "--repeats {repeats}: give at least 10 (200 for the study)"
        ));
    }
    if !(noise_rel.is_finite() && noise_rel > 0.0 && noise_rel < 0.5) {
        return Err(format!(
            "--noise {noise_rel}: give the relative noise as a fraction in (0, 0.5), e.g. 0.02"
        ));
    }
    let t0 = std::time::Instant::now();
    let reg = Registry::builtin().map_err(|e| e.to_string())?;
    let mirror = reg.get("leaf_mirror").map_err(|e| e.to_string())?;
    let c = diffuse_c(&reg, &BANDS)?;
    let jobs: Vec<(usize, usize)> = (0..SPECIES.len())
        .flat_map(|s| (0..repeats).map(move |r| (s, r)))
        .collect();
    let results: Vec<Result<Repeat, String>> = jobs
        .par_iter()
        .map(|&(si, r)| {
            let sp = SPECIES[si];
            let (sigma, obs, spec) =
                simulate_leaf(&mirror, &c, &sp, &BANDS, noise_rel, seed_of(seed, si, r))?;
            let f = fit_lm(mirror.clone(), obs, &spec).map_err(|e| e.to_string())?;
            let s = f
                .params
                .iter()
                .find(|p| p.name == "sigma_nm")
                .ok_or("no sigma_nm in the fit")?;
            Ok(Repeat {
                species: sp.name,
                index: r,
                sigma_true: sigma,
                sigma_fit: s.value,
                stderr: s.stderr,
                converged: f.success,
            })
        })
        .collect();
    let repeats_out: Vec<Repeat> = results.into_iter().collect::<Result<_, _>>()?;
    let species: Vec<SpeciesResult> = SPECIES
        .iter()
        .map(|sp| {
            let rs: Vec<&Repeat> = repeats_out
                .iter()
                .filter(|r| r.species == sp.name)
                .collect();
            let ok: Vec<(f64, f64)> = rs
                .iter()
                .filter(|r| r.converged)
                .filter_map(|r| r.stderr.map(|se| (r.sigma_fit - r.sigma_true, se)))
                .collect();
            let m = ok.len().max(1) as f64;
            let cover = |k: f64| ok.iter().filter(|(d, se)| d.abs() <= k * se).count() as f64 / m;
            let (c68, c95) = (cover(1.0), cover(1.959_963_984_540_054));
            let bias = ok.iter().map(|p| p.0).sum::<f64>() / m;
            let rmse = (ok.iter().map(|p| p.0 * p.0).sum::<f64>() / m).sqrt();
            let mean_stderr = ok.iter().map(|p| p.1).sum::<f64>() / m;
            let passed = ok.len() == rs.len()
                && (c68 - 0.6827).abs() <= 0.05
                && (c95 - 0.95).abs() <= 0.05
                && c95 >= 0.90;
            SpeciesResult {
                species: sp.name,
                n: rs.len(),
                usable: ok.len(),
                cover68: c68,
                cover95: c95,
                bias,
                rmse,
                mean_stderr,
                passed,
            }
        })
        .collect();
    let passed = species.iter().all(|s| s.passed);
    Ok(Recovery {
        species,
        repeats: repeats_out,
        noise_rel,
        seed,
        seconds: t0.elapsed().as_secs_f64(),
        passed,
    })
}

/// c(λ) at `bands` (nm): the PROSPECT-D reflectance of a generic green leaf (its defaults).
///
/// # Errors
/// A model failure, in words.
pub fn diffuse_c(reg: &Registry, bands: &[f64]) -> Result<Vec<f64>, String> {
    let prospect = reg.get("prospect_d").map_err(|e| e.to_string())?;
    let pp: Vec<f64> = prospect.params().iter().map(|p| p.default).collect();
    let pg: Vec<Geometry> = bands
        .iter()
        .map(|&w| Geometry {
            wavelength_nm: w,
            ..Default::default()
        })
        .collect();
    let mut rt = vec![0.0; 2 * bands.len()];
    prospect
        .eval(&pp, &pg, &mut rt)
        .map_err(|e| e.to_string())?;
    Ok(rt.chunks(2).map(|v| v[0]).collect())
}

/// One simulated leaf of species `sp` measured on the thesis mirror plan at `bands` (nm) with
/// relative noise `noise_rel`: its true σs, the observations and the thesis fit set-up (σs
/// free in [10, 250] nm, c(λ) per band, the rest held at the truth). `c` is c(λ) per band.
///
/// # Errors
/// A model failure, in words.
pub fn simulate_leaf(
    mirror: &std::sync::Arc<dyn cuticle_models::model::Model>,
    c: &[f64],
    sp: &Species,
    bands: &[f64],
    noise_rel: f64,
    seed: u64,
) -> Result<(f64, Vec<Observation>, FitSpec), String> {
    let names: Vec<&str> = mirror.params().iter().map(|p| p.name).collect();
    let outs: Vec<&str> = mirror.outputs().iter().map(|o| o.name).collect();
    let ks = outs.iter().position(|o| *o == "brf_s").ok_or("no brf_s")?;
    let kp = outs.iter().position(|o| *o == "brf_p").ok_or("no brf_p")?;
    let angles = mirror_angles_deg();
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    // σs ~ N(mean, sd) truncated to the species' range (rejection).
    let sigma = loop {
        let z: f64 = StandardNormal.sample(&mut rng);
        let v = sp.sigma_mean + sp.sigma_sd * z;
        if (sp.sigma_range.0..=sp.sigma_range.1).contains(&v) {
            break v;
        }
    };
    let truth = |n: &str| -> f64 {
        match n {
            "sigma_nm" => sigma,
            "thickness_nm" => sp.thickness_nm,
            _ => mirror
                .params()
                .iter()
                .find(|p| p.name == n)
                .map_or(f64::NAN, |p| p.default),
        }
    };
    let mut obs = Vec::new();
    for (b, &wl) in bands.iter().enumerate() {
        let p: Vec<f64> = names
            .iter()
            .map(|n| if *n == "k_l" { c[b] } else { truth(n) })
            .collect();
        let geoms: Vec<Geometry> = angles
            .iter()
            .map(|&t| Geometry::from_deg(t, t, 180.0, wl))
            .collect();
        let mut out = vec![0.0; geoms.len() * outs.len()];
        mirror
            .eval(&p, &geoms, &mut out)
            .map_err(|e| e.to_string())?;
        for (gi, g) in geoms.iter().enumerate() {
            for k in [ks, kp] {
                let y = out[gi * outs.len() + k];
                let sd = noise_rel * y.abs().max(1e-4);
                let z: f64 = StandardNormal.sample(&mut rng);
                obs.push(Observation {
                    geom: *g,
                    output: k,
                    value: y + sd * z,
                    sigma: sd,
                });
            }
        }
    }
    Ok((sigma, obs, thesis_fit_spec(&names, truth)))
}

/// The thesis mirror fit (SPEC §8): σs free in [10, 250] nm from 30 nm, c(λ) per band from 0.1,
/// every other parameter of `names` held at `value(name)`.
pub fn thesis_fit_spec(names: &[&str], value: impl Fn(&str) -> f64) -> FitSpec {
    FitSpec {
        free: vec!["sigma_nm".into()],
        per_band: vec!["k_l".into()],
        fixed: names
            .iter()
            .filter(|n| !matches!(**n, "sigma_nm" | "k_l"))
            .map(|n| (n.to_string(), value(n)))
            .collect(),
        start: vec![("sigma_nm".into(), 30.0), ("k_l".into(), 0.1)],
        bounds: vec![("sigma_nm".into(), 10.0, 250.0)],
    }
}

impl Recovery {
    /// The table for a person.
    pub fn text(&self) -> String {
        let mut s = format!(
            "recovery of σs on simulated leaves (SPEC §11 species; thesis mirror plan at {} nm; {:.1} % noise; seed {}; LM with σs + c(λ) free)\n",
            BANDS.map(|b| b.to_string()).join(", "),
            100.0 * self.noise_rel,
            self.seed
        );
        s.push_str(&format!(
            "{:<11} {:>5} {:>7} {:>10} {:>10} {:>10} {:>9} {:>11}  verdict\n",
            "species", "n", "usable", "cover 68%", "cover 95%", "bias nm", "RMSE nm", "mean se nm"
        ));
        for r in &self.species {
            s.push_str(&format!(
                "{:<11} {:>5} {:>7} {:>10.3} {:>10.3} {:>10.4} {:>9.4} {:>11.4}  {}\n",
                r.species,
                r.n,
                r.usable,
                r.cover68,
                r.cover95,
                r.bias,
                r.rmse,
                r.mean_stderr,
                if r.passed { "met" } else { "MISSED" }
            ));
        }
        s.push_str(&format!(
            "criteria: every fit converged with a stderr; coverage within ±0.05 of 0.683 and 0.95; 95 % coverage ≥ 0.90. {:.2} s\n",
            self.seconds
        ));
        s
    }

    /// Every repeat as CSV.
    pub fn csv(&self) -> String {
        let mut s = String::from("species,repeat,sigma_true_nm,sigma_fit_nm,stderr_nm,converged\n");
        for r in &self.repeats {
            s.push_str(&format!(
                "{},{},{:?},{:?},{},{}\n",
                r.species,
                r.index,
                r.sigma_true,
                r.sigma_fit,
                r.stderr.map(|v| format!("{v:?}")).unwrap_or_default(),
                r.converged
            ));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovery_intervals_cover_the_truth_near_their_nominal_rates() {
        // 60 repeats per species: binomial sd of a 68 % rate is 0.06, so ±0.2 is a loose,
        // failing-if-wrong bound (an error bar off by 2× gives 38 % or 95 %).
        let r = run(60, 0.02, 7).unwrap();
        for s in &r.species {
            assert_eq!(s.usable, s.n, "{}", s.species);
            assert!(
                (s.cover68 - 0.683).abs() < 0.2,
                "{}: {}",
                s.species,
                s.cover68
            );
            assert!(s.cover95 > 0.8, "{}: {}", s.species, s.cover95);
            assert!(
                s.bias.abs() < 3.0 * s.mean_stderr,
                "{}: bias {}",
                s.species,
                s.bias
            );
        }
        assert_eq!(r.csv().lines().count(), 1 + 3 * 60);
        // Reproducible.
        let again = run(60, 0.02, 7).unwrap();
        assert_eq!(r.repeats[17].sigma_fit, again.repeats[17].sigma_fit);
        assert!(run(5, 0.02, 7).is_err() && run(50, 0.0, 7).is_err());
    }
}
