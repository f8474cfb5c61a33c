//! `cuticle demo`: a virtual coffee leaf (thesis values, SPEC §11) measured in mirror mode,
//! then fitted — the main job end to end on an embedded default, no files needed.
//!
//! Truth: σs = 71.67 nm, lc = 1200 nm, wax 403 nm on n_sub = 1.415, n_w = 1.52 → 1.48 over
//! 460–780 nm, Ω_d = 1 sr (thesis form), c(λ) = PROSPECT-D reflectance of a coffee-like leaf.
//! Plan: the thesis mirror scan (θ = 3.6…68.4° step 1.8°, 36 LCTF bands, s and p). Noise:
//! Gaussian, `noise_rel` of each value, seeded. Fit: the thesis procedure (SPEC §8) — n_w,
//! lc, d fixed, σs free in [10, 250] nm, c(λ) free per band — by bounded LM, with standard
//! errors from the Jacobian. Then the posterior of σs and c(λ) on four bands by ensemble MCMC.
//! Outputs in `out_dir`: `mirror_measured.csv` (a valid dataset), `mirror_truth.csv`,
//! `fit.json`, `fit_params.csv`, `fit_mirror.png/.svg`, `chains/` (chain.csv, state.json,
//! summary.json), `posterior-trace/-corner.png/.svg`, `report.md`.

use crate::compare::{compare, Candidate, CompareSettings, EvidenceSettings};
use crate::fit::{fit_lm, FitSpec};
use crate::problem::Observation;
use crate::registry::Registry;
use crate::sample::{sample, SampleSpec};
use cuticle_models::model::Geometry;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// The 36 LCTF bands of the thesis (SPEC §10), nm.
pub const THESIS_BANDS: [f64; 36] = [
    460., 466., 472., 478., 485., 492., 500., 510., 518., 525., 535., 550., 560., 570., 585., 600.,
    615., 628., 636., 642., 646., 650., 656., 662., 668., 674., 680., 687., 695., 703., 710., 725.,
    740., 750., 765., 780.,
];

/// Mirror-mode angles of the thesis: 3.6° … 68.4° in 1.8° steps (37 angles).
pub fn mirror_angles_deg() -> Vec<f64> {
    (0..37).map(|i| 3.6 + 1.8 * i as f64).collect()
}

/// Demo settings.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// Output folder (created).
    pub out_dir: PathBuf,
    /// Noise seed.
    pub seed: u64,
    /// Relative noise (σ / value) of each measured channel.
    pub noise_rel: f64,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            out_dir: PathBuf::from("cuticle-demo"),
            seed: 2017,
            noise_rel: 0.02,
        }
    }
}

/// What the demo found.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DemoSummary {
    /// True σs (nm).
    pub sigma_true_nm: f64,
    /// Fitted σs (nm).
    pub sigma_fit_nm: f64,
    /// Its standard error (nm), if available.
    pub sigma_stderr_nm: Option<f64>,
    /// χ²/dof of the fit.
    pub reduced_chi2: Option<f64>,
    /// Termination, as text.
    pub termination: String,
    /// Number of observations.
    pub n_obs: usize,
    /// Posterior median of σs on the four-band subset (nm).
    pub sigma_posterior_median_nm: f64,
    /// Its 95 % credible interval (nm).
    pub sigma_posterior_95_nm: (f64, f64),
    /// Whether the sampler met its convergence rule.
    pub posterior_converged: bool,
    /// The comparison's verdict, in words.
    pub comparison_verdict: String,
    /// Files written.
    pub files: Vec<String>,
}

/// Demo failures (I/O or an internal inconsistency), as text with the path.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct DemoError(pub String);

/// [`crate::data::write_atomic`] with the demo's error.
fn write_atomic(path: &Path, text: &str) -> Result<(), DemoError> {
    crate::data::write_atomic(path, text.as_bytes())
        .map_err(|e| DemoError(format!("cannot write `{}`: {e}", path.display())))
}

/// Run the demo.
///
/// # Errors
/// Only I/O failures (the embedded inputs are fixed).
pub fn run_demo(opts: &DemoOptions) -> Result<DemoSummary, DemoError> {
    let internal =
        |e: &dyn std::fmt::Display| DemoError(format!("internal error (please report): {e}"));
    let reg = Registry::builtin().map_err(|e| internal(&e))?;
    let mirror = reg.get("leaf_mirror").map_err(|e| internal(&e))?;
    let prospect = reg.get("prospect_d").map_err(|e| internal(&e))?;
    std::fs::create_dir_all(&opts.out_dir)
        .map_err(|e| DemoError(format!("cannot create `{}`: {e}", opts.out_dir.display())))?;

    // c(λ) from PROSPECT-D for a coffee-like leaf (N 1.8, Cab 50, Car 12, EWT 0.015, LMA 0.006).
    let pp = [1.8, 50.0, 12.0, 0.0, 0.0, 0.015, 0.006, 40.0];
    let pg: Vec<Geometry> = THESIS_BANDS
        .iter()
        .map(|&w| Geometry {
            wavelength_nm: w,
            ..Default::default()
        })
        .collect();
    let mut pr = vec![0.0; pg.len() * 2];
    prospect.eval(&pp, &pg, &mut pr).map_err(|e| internal(&e))?;
    let c_true: Vec<f64> = pr.chunks(2).map(|rt| rt[0]).collect();

    let names: Vec<&str> = mirror.params().iter().map(|s| s.name).collect();
    let truth_of = |name: &str| -> f64 {
        match name {
            "sigma_nm" => 71.67,
            "lc_nm" => 1200.0,
            "n_w" => 1.5075,
            "n_w_slope" => -1.25e-4,
            "thickness_nm" => 403.0,
            "n_sub" => 1.415,
            "omega_sr" => 1.0,
            _ => f64::NAN,
        }
    };
    let k_s = mirror
        .outputs()
        .iter()
        .position(|o| o.name == "brf_s")
        .ok_or_else(|| internal(&"brf_s"))?;
    let k_p = mirror
        .outputs()
        .iter()
        .position(|o| o.name == "brf_p")
        .ok_or_else(|| internal(&"brf_p"))?;
    let n_out = mirror.outputs().len();
    let angles = mirror_angles_deg();
    let mut rng = rand::rngs::StdRng::seed_from_u64(opts.seed);
    let unit = Normal::new(0.0, 1.0).map_err(|e| internal(&e))?;
    let mut obs = Vec::new();
    let mut csv = String::from(
        "# virtual coffee leaf, thesis mirror plan; generated by `cuticle demo`\n\
         leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma,mode\n",
    );
    // The noiseless truth beside it (the measured file stays a valid dataset: no extra column).
    let mut truth_csv = String::from(
        "# noiseless truth of mirror_measured.csv; generated by `cuticle demo`\n\
         theta_i_deg,wavelength_nm,channel,truth\n",
    );
    for (b, &wl) in THESIS_BANDS.iter().enumerate() {
        let p: Vec<f64> = names
            .iter()
            .map(|n| if *n == "k_l" { c_true[b] } else { truth_of(n) })
            .collect();
        let geoms: Vec<Geometry> = angles
            .iter()
            .map(|&t| Geometry::from_deg(t, t, 180.0, wl))
            .collect();
        let mut out = vec![0.0; geoms.len() * n_out];
        mirror
            .eval(&p, &geoms, &mut out)
            .map_err(|e| internal(&e))?;
        for (gi, g) in geoms.iter().enumerate() {
            for (k, ch) in [(k_s, "s"), (k_p, "p")] {
                let y = out[gi * n_out + k];
                let sigma = opts.noise_rel * y.abs().max(1e-4);
                let v = y + sigma * unit.sample(&mut rng);
                obs.push(Observation {
                    geom: *g,
                    output: k,
                    value: v,
                    sigma,
                });
                let _ = writeln!(
                    csv,
                    "coffee-virtual,{},{},180,{wl},{ch},brf,{v},{sigma},mirror",
                    angles[gi], angles[gi]
                );
                let _ = writeln!(truth_csv, "{},{wl},{ch},{y}", angles[gi]);
            }
        }
    }
    let mut files = Vec::new();
    let measured = opts.out_dir.join("mirror_measured.csv");
    write_atomic(&measured, &csv)?;
    files.push(measured.display().to_string());
    let truth_path = opts.out_dir.join("mirror_truth.csv");
    write_atomic(&truth_path, &truth_csv)?;
    files.push(truth_path.display().to_string());

    // Thesis fit: σs and c(λ) free, the rest fixed at their (known) values.
    let n_obs = obs.len();
    let spec = FitSpec {
        free: vec!["sigma_nm".into()],
        per_band: vec!["k_l".into()],
        fixed: names
            .iter()
            .filter(|n| !matches!(**n, "sigma_nm" | "k_l"))
            .map(|n| (n.to_string(), truth_of(n)))
            .collect(),
        start: vec![("sigma_nm".into(), 30.0), ("k_l".into(), 0.1)],
        bounds: vec![("sigma_nm".into(), 10.0, 250.0)],
    };
    let fit = fit_lm(mirror.clone(), obs.clone(), &spec).map_err(|e| internal(&e))?;
    let json = serde_json::to_string_pretty(&fit).map_err(|e| internal(&e))?;
    let fit_json = opts.out_dir.join("fit.json");
    write_atomic(&fit_json, &json)?;
    files.push(fit_json.display().to_string());
    let report = &fit.lm;

    let mut pcsv = String::from("parameter,truth,value,stderr\n");
    for (i, name) in fit.params.iter().map(|p| &p.name).enumerate() {
        let truth = if let Some(b) = name.strip_prefix("k_l[") {
            let wl: f64 = b.trim_end_matches(']').parse().unwrap_or(f64::NAN);
            THESIS_BANDS
                .iter()
                .position(|&w| w == wl)
                .map(|j| c_true[j])
                .unwrap_or(f64::NAN)
        } else {
            truth_of(name)
        };
        let se = report.params[i]
            .stderr
            .map(|s| s.to_string())
            .unwrap_or_default();
        let _ = writeln!(pcsv, "{name},{truth},{},{se}", report.x[i]);
    }
    let fit_csv = opts.out_dir.join("fit_params.csv");
    write_atomic(&fit_csv, &pcsv)?;
    files.push(fit_csv.display().to_string());

    // The fit figure: s and p at four bands, data ± σ, model, residuals.
    #[cfg(feature = "plot")]
    {
        let out_names: Vec<&str> = mirror.outputs().iter().map(|o| o.name).collect();
        let figs = crate::report::fit_figure(
            &opts.out_dir.join("fit_mirror"),
            "virtual coffee leaf: mirror curves and the leaf_mirror fit",
            &obs,
            &fit.predicted,
            &out_names,
        )
        .map_err(|e| internal(&e))?;
        files.extend(figs.iter().map(|p| p.display().to_string()));
    }

    // The posterior of σs and c(λ) on four bands (5 parameters; the full 37-parameter
    // posterior is `cuticle sample` on mirror_measured.csv).
    let sub_bands = [
        THESIS_BANDS[0],
        THESIS_BANDS[11],
        THESIS_BANDS[23],
        THESIS_BANDS[35],
    ];
    let sub_obs: Vec<Observation> = obs
        .iter()
        .filter(|o| sub_bands.contains(&o.geom.wavelength_nm))
        .copied()
        .collect();
    let chain_dir = opts.out_dir.join("chains");
    for f in ["chain.csv", "state.json", "summary.json"] {
        // Only the files this demo writes there; a fresh posterior each run.
        let _ = std::fs::remove_file(chain_dir.join(f));
    }
    let sspec = SampleSpec {
        fit: spec.clone(),
        max_steps: 6000,
        seed: opts.seed,
        chain_dir: Some(chain_dir),
        ..SampleSpec::default()
    };
    let post = sample(mirror.clone(), sub_obs, &sspec).map_err(|e| internal(&e))?;
    files.extend(post.files.iter().cloned());
    #[cfg(feature = "plot")]
    if let Some(d) = post.draws.as_ref() {
        let truth: Vec<f64> = post
            .names
            .iter()
            .map(|n| match n.strip_prefix("k_l[") {
                Some(b) => {
                    let wl: f64 = b.trim_end_matches(']').parse().unwrap_or(f64::NAN);
                    THESIS_BANDS
                        .iter()
                        .position(|&w| w == wl)
                        .map_or(f64::NAN, |j| c_true[j])
                }
                None => truth_of(n),
            })
            .collect();
        let figs = crate::report::chain_figures(
            &opts.out_dir.join("posterior"),
            &post.names,
            d,
            post.burn as usize,
            Some(&truth),
        )
        .map_err(|e| internal(&e))?;
        files.extend(figs.iter().map(|p| p.display().to_string()));
    }

    // Model comparison on the same four bands: the thesis model against the same model
    // without diffuse polarization (unpolarized Lambertian diffuse part).
    let measured_ds = crate::data::Dataset::load(&measured).map_err(|e| internal(&e))?;
    let sub_ds = measured_ds.filter(|r| sub_bands.contains(&r.wavelength_nm));
    let cands: Vec<Candidate> = ["leaf_mirror", "leaf_mirror_lambert"]
        .iter()
        .map(|id| -> Result<Candidate, DemoError> {
            let m = reg.get(id).map_err(|e| internal(&e))?;
            let has = |n: &str| m.params().iter().any(|p| p.name == n);
            let mut c = Candidate::of(id);
            c.spec = FitSpec {
                free: spec.free.clone(),
                per_band: spec.per_band.clone(),
                fixed: spec.fixed.iter().filter(|(n, _)| has(n)).cloned().collect(),
                start: spec.start.clone(),
                bounds: spec.bounds.clone(),
            };
            Ok(c)
        })
        .collect::<Result<_, _>>()?;
    let cmp = compare(
        &reg,
        &sub_ds,
        &cands,
        &CompareSettings {
            seed: opts.seed,
            evidence: Some(EvidenceSettings {
                steps: 400,
                ..EvidenceSettings::default()
            }),
            ..CompareSettings::default()
        },
    )
    .map_err(|e| internal(&e))?;
    let cmp_json = opts.out_dir.join("compare.json");
    write_atomic(
        &cmp_json,
        &serde_json::to_string_pretty(&cmp).map_err(|e| internal(&e))?,
    )?;
    files.push(cmp_json.display().to_string());

    let post_sigma = post
        .params
        .iter()
        .find(|p| p.name == "sigma_nm")
        .ok_or_else(|| internal(&"sigma_nm missing from the posterior"))?;
    let sigma_fit = report.x[0];
    let sigma_se = report.params[0].stderr;
    let red = report.sigma2;
    let summary = DemoSummary {
        sigma_true_nm: 71.67,
        sigma_fit_nm: sigma_fit,
        sigma_stderr_nm: sigma_se,
        reduced_chi2: red,
        termination: format!("{:?}", report.termination),
        n_obs,
        sigma_posterior_median_nm: post_sigma.median,
        sigma_posterior_95_nm: (post_sigma.q025, post_sigma.q975),
        posterior_converged: post.converged,
        comparison_verdict: cmp.verdict.text.clone(),
        files: files.clone(),
    };
    let mut md = String::new();
    let _ = writeln!(md, "# cuticle demo — virtual coffee leaf, mirror mode\n");
    let _ = writeln!(
        md,
        "Truth (thesis values, SPEC §11): σs = 71.67 nm, lc = 1200 nm, wax film 403 nm on n_sub = 1.415, \
         n_w 1.52 → 1.48 over 460–780 nm, c(λ) from PROSPECT-D. Plan: {} angles × {} bands × s/p = {} values, \
         {:.1} % Gaussian noise (seed {}).\n",
        angles.len(),
        THESIS_BANDS.len(),
        n_obs,
        100.0 * opts.noise_rel,
        opts.seed
    );
    let _ = writeln!(
        md,
        "## Fit (bounded Levenberg–Marquardt, σs + c(λ) per band)\n"
    );
    let _ = writeln!(md, "| quantity | value |\n|---|---|");
    let _ = writeln!(
        md,
        "| σs | {:.3} ± {} nm (truth 71.67) |",
        sigma_fit,
        sigma_se
            .map(|s| format!("{s:.3}"))
            .unwrap_or_else(|| "n/a".into())
    );
    let _ = writeln!(
        md,
        "| χ²/dof | {} |",
        red.map(|r| format!("{r:.4}"))
            .unwrap_or_else(|| "n/a".into())
    );
    let _ = writeln!(md, "| termination | {:?} |", report.termination);
    let _ = writeln!(
        md,
        "| evaluations | nfev {}, njev {} |",
        report.nfev, report.njev
    );
    let _ = writeln!(md, "\n```text\n{}```", fit.full());
    if cfg!(feature = "plot") {
        let _ = writeln!(md, "\n![mirror-curve fit](fit_mirror.png)\n");
    }
    let _ = writeln!(
        md,
        "## Posterior (ensemble MCMC from the LM mode; σs and c(λ) at {} nm)\n",
        sub_bands.map(|b| b.to_string()).join(", ")
    );
    let _ = writeln!(md, "```text\n{}```", post.table());
    if cfg!(feature = "plot") {
        let _ = writeln!(
            md,
            "\n![traces](posterior-trace.png)\n\n![corner plot, truth in red](posterior-corner.png)\n"
        );
    }
    let _ = writeln!(
        md,
        "\n## Model comparison (same four bands): with and without diffuse polarization\n"
    );
    let _ = writeln!(md, "```text\n{}```", cmp.text());
    let _ = writeln!(md, "\nFiles: {}", files.join(", "));
    let report_md = opts.out_dir.join("report.md");
    write_atomic(&report_md, &md)?;
    let mut summary = summary;
    summary.files.push(report_md.display().to_string());
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demo_recovers_roughness_with_uncertainty() {
        let dir = std::env::temp_dir().join(format!("cuticle-demo-test-{}", std::process::id()));
        let s = run_demo(&DemoOptions {
            out_dir: dir.clone(),
            ..Default::default()
        })
        .unwrap();
        let se = s
            .sigma_stderr_nm
            .expect("interior optimum has a standard error");
        assert!(se > 0.0 && se < 1.0, "stderr {se}");
        assert!(
            (s.sigma_fit_nm - s.sigma_true_nm).abs() < 4.0 * se,
            "{} ± {se}",
            s.sigma_fit_nm
        );
        let red = s.reduced_chi2.unwrap();
        assert!((red - 1.0).abs() < 0.1, "χ²/dof {red}");
        for f in &s.files {
            assert!(Path::new(f).exists(), "{f}");
        }
        // What the demo writes as measured data is a valid dataset.
        crate::data::Dataset::load(&dir.join("mirror_measured.csv")).unwrap();
        let (lo, hi) = s.sigma_posterior_95_nm;
        assert!(lo < s.sigma_posterior_median_nm && s.sigma_posterior_median_nm < hi);
        assert!(s.posterior_converged);
        // The truth has diffuse polarization: the comparison must prefer the model with it.
        assert!(
            s.comparison_verdict
                .starts_with("`leaf_mirror` by evidence"),
            "{}",
            s.comparison_verdict
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
