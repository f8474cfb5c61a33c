//! `cuticle demo`: a virtual coffee leaf (thesis values, SPEC §11) measured by the simulated
//! instrument on the thesis plans, reduced, fitted, sampled and compared — the main job end to
//! end on embedded inputs, no files needed.
//!
//! 1. **Acquire** ([`crate::acquire::run_acquisition`], `--device sim`): the thesis mirror plan
//!    (`datasets/plans/thesis-mirror.toml`, embedded: θ = 3.6…68.4° step 1.8°, s and p, 36
//!    LCTF bands; 2,737 frames) and a short thesis BRF plan (`thesis-brf.toml` at θi = 36°,
//!    five bands, every θr and φ of the thesis: 3,810 frames; its simulator set to the same
//!    coffee leaf under `leaf_brf_ghs`). The simulator renders 10-bit frames with shot, read and dark noise, lamp
//!    drift and the polarizer's gearing.
//! 2. **Reduce** ([`crate::reduce::reduce_run`]): frames → BRF rows with σ, DHRF (T6).
//! 3. **Fit** the mirror curves (s, p) by the thesis procedure (SPEC §8): σs free in
//!    [10, 250] nm, c(λ) per band, the rest held at the simulator's values; bounded LM.
//! 4. **Sample** σs and c(λ) on four bands (ensemble MCMC), **compare** the thesis model with
//!    one lacking diffuse polarization (χ²/dof, AIC/BIC, held-out error, log evidence).
//! 5. **Figures**: fit curves, traces and corner plot, the polar BRF maps of the BRF scan beside
//!    the simulator's model, and its DHRF against PROSPECT-D fitted to the unpolarized part.
//!
//! Truth = the simulator's parameters (the plan's `[simulator.params]`): σs = 71.67 nm,
//! lc = 1200 nm, wax 403 nm on n_sub = 1.415, n_w = 1.52 → 1.48 over 460–780 nm, Ω_d = 1 sr,
//! c(λ) the plan's spectrum. The RUN folders (≈ 1.3 MB per frame) go to `out_dir/runs/` and
//! are removed after reduction unless [`DemoOptions::keep_runs`]. Outputs in `out_dir`:
//! `plans/` (the effective plans, for `cuticle acquire`), `mirror/` and `brf/` (the reduced
//! datasets), `fit.json`, `fit_params.csv` (truth, value, stderr), `fit_mirror.png/.svg`,
//! `chains/`, `posterior-trace/-corner.png/.svg`, `compare.json`, `brf_map.png/.svg`,
//! `dhrf_prospect.png/.svg`, `report.md`.

use crate::acquire::{parse_plan, run_acquisition, AutoObserver, Devices, ScanPlan};
use crate::compare::{compare, Candidate, CompareSettings, EvidenceSettings};
use crate::data::{Channel, Dataset};
use crate::fit::{fit_lm, FitSpec};
use crate::problem::Observation;
use crate::reduce::{reduce_run, ReduceOptions, ReduceSummary};
use crate::registry::Registry;
use crate::sample::{sample, SampleSpec};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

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

/// The thesis mirror plan, as shipped in `datasets/plans/`.
pub const THESIS_MIRROR_PLAN: &str = include_str!("../datasets/plans/thesis-mirror.toml");
/// The thesis BRF plan, as shipped in `datasets/plans/`.
pub const THESIS_BRF_PLAN: &str = include_str!("../datasets/plans/thesis-brf.toml");

/// The four bands the posterior and the comparison use (and the quick mirror scan measures).
pub const SUB_BANDS: [f64; 4] = [460.0, 550.0, 662.0, 780.0];
/// Bands of the demo's BRF scan (its DHRF spectrum).
pub const BRF_BANDS: [f64; 5] = [460.0, 550.0, 600.0, 680.0, 780.0];
/// Illumination zenith of the demo's BRF scan (deg).
pub const BRF_THETA_I_DEG: f64 = 36.0;
/// Band of the polar BRF map (nm).
pub const MAP_BAND_NM: f64 = 550.0;

/// Demo settings.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// Output folder (created).
    pub out_dir: PathBuf,
    /// Seed of the simulated instrument's noise and of the samplers.
    pub seed: u64,
    /// A short run for tests and a first look: the mirror scan at [`SUB_BANDS`] only and the
    /// BRF scan at 550 and 680 nm with φ every 20°.
    pub quick: bool,
    /// Keep the RUN folders (frames) in `out_dir/runs/` after reduction.
    pub keep_runs: bool,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            out_dir: PathBuf::from("cuticle-demo"),
            seed: 2017,
            quick: false,
            keep_runs: false,
        }
    }
}

/// One stage's wall time.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Stage {
    /// What ran.
    pub name: String,
    /// Seconds.
    pub seconds: f64,
}

/// What the demo found.
#[derive(Clone, Debug, serde::Serialize)]
pub struct DemoSummary {
    /// True σs (nm), from the simulator.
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
    /// Frames acquired (mirror, BRF).
    pub frames: (u64, u64),
    /// Posterior median of σs on the four-band subset (nm).
    pub sigma_posterior_median_nm: f64,
    /// Its 95 % credible interval (nm).
    pub sigma_posterior_95_nm: (f64, f64),
    /// Whether the sampler met its convergence rule.
    pub posterior_converged: bool,
    /// The comparison's verdict, in words.
    pub comparison_verdict: String,
    /// PROSPECT-D fitted to the BRF scan's unpolarized DHRF: (name, value, stderr).
    pub prospect: Vec<(String, f64, Option<f64>)>,
    /// Wall time of each stage.
    pub stages: Vec<Stage>,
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

fn internal(e: &dyn std::fmt::Display) -> DemoError {
    DemoError(format!("internal error (please report): {e}"))
}

fn num_array(v: &[f64]) -> toml::Value {
    toml::Value::Array(v.iter().map(|&x| toml::Value::Float(x)).collect())
}

/// The demo's two plans (mirror, BRF) from the embedded thesis plans: the seed set, the BRF
/// scan cut to θi = [`BRF_THETA_I_DEG`] and [`BRF_BANDS`], its simulator replaced by the
/// mirror plan's coffee leaf under `leaf_brf_ghs` (the BRF model with the same roughness, film
/// and diffuse parameters; Ω_d belongs to the mirror form only). Returned as TOML text, so the
/// effective plans can be written out and re-run with `cuticle acquire`.
fn demo_plans(opts: &DemoOptions) -> Result<(String, String), DemoError> {
    let parse = |t: &str| -> Result<toml::Table, DemoError> {
        t.parse::<toml::Table>().map_err(|e| internal(&e))
    };
    let mut mirror = parse(THESIS_MIRROR_PLAN)?;
    let mut brf = parse(THESIS_BRF_PLAN)?;
    let table = |t: &toml::Table, k: &str| -> Result<toml::Table, DemoError> {
        t.get(k)
            .and_then(|v| v.as_table())
            .cloned()
            .ok_or_else(|| internal(&format!("plan without [{k}]")))
    };
    let mut msim = table(&mirror, "simulator")?;
    msim.insert("seed".into(), toml::Value::Integer(opts.seed as i64));
    mirror.insert("simulator".into(), toml::Value::Table(msim.clone()));
    let mut mscan = table(&mirror, "scan")?;
    if opts.quick {
        mscan.insert("wavelength_nm".into(), num_array(&SUB_BANDS));
    }
    mirror.insert("scan".into(), toml::Value::Table(mscan));

    let mut bplan = table(&brf, "plan")?;
    let mplan = table(&mirror, "plan")?;
    for k in ["leaf_id", "species"] {
        if let Some(v) = mplan.get(k) {
            bplan.insert(k.into(), v.clone());
        }
    }
    bplan.insert(
        "description".into(),
        toml::Value::String(
            "Short BRF scan of the demo's virtual coffee leaf (thesis BRF plan at one θi)".into(),
        ),
    );
    brf.insert("plan".into(), toml::Value::Table(bplan));
    let mut bscan = table(&brf, "scan")?;
    bscan.insert("theta_i_deg".into(), num_array(&[BRF_THETA_I_DEG]));
    if opts.quick {
        bscan.insert("wavelength_nm".into(), num_array(&[550.0, 680.0]));
        let phi: Vec<f64> = (0..=9).map(|k| 20.0 * k as f64).collect();
        bscan.insert("phi_deg".into(), num_array(&phi));
    } else {
        bscan.insert("wavelength_nm".into(), num_array(&BRF_BANDS));
    }
    brf.insert("scan".into(), toml::Value::Table(bscan));
    let mut bsim = table(&brf, "simulator")?;
    bsim.insert("seed".into(), toml::Value::Integer(opts.seed as i64));
    bsim.insert("model".into(), toml::Value::String("leaf_brf_ghs".into()));
    let mut params = msim
        .get("params")
        .and_then(|v| v.as_table())
        .cloned()
        .ok_or_else(|| internal(&"mirror plan without [simulator.params]"))?;
    params.remove("omega_sr");
    bsim.insert("params".into(), toml::Value::Table(params));
    brf.insert("simulator".into(), toml::Value::Table(bsim));
    let head = |what: &str| {
        format!(
            "# The demo's {what} plan (generated by `cuticle demo` from datasets/plans/; \
             run it with `cuticle acquire FILE --device sim --out RUN`).\n"
        )
    };
    let text = |t: &toml::Table| toml::to_string(t).map_err(|e| internal(&e));
    Ok((head("mirror") + &text(&mirror)?, head("BRF") + &text(&brf)?))
}

/// Acquire `plan` on the simulator into `run_dir` (emptied first) and reduce it to the
/// dataset folder `ds_dir`; the RUN folder is removed afterwards unless `keep`.
fn measure(
    plan: &ScanPlan,
    run_dir: &Path,
    ds_dir: &Path,
    keep: bool,
    stages: &mut Vec<Stage>,
) -> Result<(Dataset, u64, ReduceSummary), DemoError> {
    let t0 = Instant::now();
    if run_dir.join("run.toml").exists() || run_dir.join("frames.csv").exists() {
        // A RUN folder this demo wrote before (another seed or plan would refuse to resume).
        std::fs::remove_dir_all(run_dir)
            .map_err(|e| DemoError(format!("cannot remove `{}`: {e}", run_dir.display())))?;
    }
    let mut dev = Devices::simulated(plan).map_err(|e| internal(&e))?;
    let acq = run_acquisition(plan, &mut dev, run_dir, &mut AutoObserver::default())
        .map_err(|e| DemoError(format!("acquisition into `{}`: {e}", run_dir.display())))?;
    if !acq.complete {
        return Err(internal(&format!(
            "acquisition stopped after {} of {} frames",
            acq.frames_done, acq.total_frames
        )));
    }
    stages.push(Stage {
        name: format!("acquire `{}` ({} frames)", plan.name, acq.frames_done),
        seconds: t0.elapsed().as_secs_f64(),
    });
    let t1 = Instant::now();
    let red = reduce_run(run_dir, ds_dir, &ReduceOptions::default())
        .map_err(|e| DemoError(format!("reduction of `{}`: {e}", run_dir.display())))?;
    if !keep {
        std::fs::remove_dir_all(run_dir)
            .map_err(|e| DemoError(format!("cannot remove `{}`: {e}", run_dir.display())))?;
    }
    stages.push(Stage {
        name: format!("reduce `{}` ({} rows)", plan.name, red.rows),
        seconds: t1.elapsed().as_secs_f64(),
    });
    let ds = Dataset::load(ds_dir).map_err(|e| internal(&e))?;
    Ok((ds, acq.frames_done, red))
}

/// Run the demo.
///
/// # Errors
/// I/O failures (the embedded inputs are fixed).
pub fn run_demo(opts: &DemoOptions) -> Result<DemoSummary, DemoError> {
    let t_all = Instant::now();
    let reg = Registry::builtin().map_err(|e| internal(&e))?;
    let mirror = reg.get("leaf_mirror").map_err(|e| internal(&e))?;
    let out = &opts.out_dir;
    std::fs::create_dir_all(out.join("plans"))
        .map_err(|e| DemoError(format!("cannot create `{}`: {e}", out.display())))?;
    let mut files = Vec::new();
    let mut stages = Vec::new();

    // Plans, written out so the measurement can be repeated with `cuticle acquire`.
    let (mirror_text, brf_text) = demo_plans(opts)?;
    let mirror_plan_path = out.join("plans").join("demo-mirror.toml");
    let brf_plan_path = out.join("plans").join("demo-brf.toml");
    write_atomic(&mirror_plan_path, &mirror_text)?;
    write_atomic(&brf_plan_path, &brf_text)?;
    files.push(mirror_plan_path.display().to_string());
    files.push(brf_plan_path.display().to_string());
    let mirror_plan = parse_plan(&mirror_text, &mirror_plan_path).map_err(|e| internal(&e))?;
    let brf_plan = parse_plan(&brf_text, &brf_plan_path).map_err(|e| internal(&e))?;

    // Truth: the simulator's parameters (others at the model's defaults).
    let sim_params = mirror_plan.simulator.params.clone();
    let truth_at = |name: &str, wl: f64| -> f64 {
        match sim_params.get(name) {
            Some(p) => p.at(wl).unwrap_or(f64::NAN),
            None => mirror
                .params()
                .iter()
                .find(|p| p.name == name)
                .map_or(f64::NAN, |p| p.default),
        }
    };
    let truth_of = |name: &str| -> f64 {
        match name.strip_prefix("k_l[") {
            Some(b) => truth_at("k_l", b.trim_end_matches(']').parse().unwrap_or(f64::NAN)),
            None => truth_at(name, 550.0),
        }
    };
    let sigma_true = truth_of("sigma_nm");

    // 1–2. Measure and reduce.
    let runs = out.join("runs");
    let (measured_ds, mirror_frames, mirror_red) = measure(
        &mirror_plan,
        &runs.join("mirror"),
        &out.join("mirror"),
        opts.keep_runs,
        &mut stages,
    )?;
    files.push(out.join("mirror").join("data.csv").display().to_string());
    let (brf_ds, brf_frames, brf_red) = measure(
        &brf_plan,
        &runs.join("brf"),
        &out.join("brf"),
        opts.keep_runs,
        &mut stages,
    )?;
    files.push(out.join("brf").join("data.csv").display().to_string());
    if !opts.keep_runs {
        let _ = std::fs::remove_dir(&runs);
    }

    // 3. The thesis fit of the mirror curves: σs and c(λ) free, the rest held at the truth.
    let t_fit = Instant::now();
    let names: Vec<&str> = mirror.params().iter().map(|s| s.name).collect();
    let out_names: Vec<&str> = mirror.outputs().iter().map(|o| o.name).collect();
    let sp_ds = measured_ds.filter(|r| matches!(r.channel, Channel::S | Channel::P));
    let obs: Vec<Observation> = sp_ds
        .to_observations(&out_names)
        .map_err(|e| internal(&e))?;
    let n_obs = obs.len();
    let spec = crate::recovery::thesis_fit_spec(&names, truth_of);
    let fit = fit_lm(mirror.clone(), obs.clone(), &spec).map_err(|e| internal(&e))?;
    let json = serde_json::to_string_pretty(&fit).map_err(|e| internal(&e))?;
    let fit_json = out.join("fit.json");
    write_atomic(&fit_json, &json)?;
    files.push(fit_json.display().to_string());
    let report = &fit.lm;

    let mut pcsv = String::from("parameter,truth,value,stderr\n");
    for (i, name) in fit.params.iter().map(|p| &p.name).enumerate() {
        let se = report.params[i]
            .stderr
            .map(|s| s.to_string())
            .unwrap_or_default();
        let _ = writeln!(pcsv, "{name},{},{},{se}", truth_of(name), report.x[i]);
    }
    let fit_csv = out.join("fit_params.csv");
    write_atomic(&fit_csv, &pcsv)?;
    files.push(fit_csv.display().to_string());
    stages.push(Stage {
        name: format!("fit leaf_mirror ({n_obs} values, LM)"),
        seconds: t_fit.elapsed().as_secs_f64(),
    });

    // The fit figure: s and p at four bands, data ± σ, model, residuals.
    #[cfg(feature = "plot")]
    {
        let figs = crate::report::fit_figure(
            &out.join("fit_mirror"),
            "virtual coffee leaf: measured mirror curves and the leaf_mirror fit",
            &obs,
            &fit.predicted,
            &out_names,
        )
        .map_err(|e| internal(&e))?;
        files.extend(figs.iter().map(|p| p.display().to_string()));
    }

    // 4. The posterior of σs and c(λ) on four bands (5 parameters; the full 37-parameter
    // posterior is `cuticle sample` on mirror/).
    let t_post = Instant::now();
    let sub_obs: Vec<Observation> = obs
        .iter()
        .filter(|o| SUB_BANDS.contains(&o.geom.wavelength_nm))
        .copied()
        .collect();
    let chain_dir = out.join("chains");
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
        let truth: Vec<f64> = post.names.iter().map(|n| truth_of(n)).collect();
        let figs = crate::report::chain_figures(
            &out.join("posterior"),
            &post.names,
            d,
            post.burn as usize,
            Some(&truth),
        )
        .map_err(|e| internal(&e))?;
        files.extend(figs.iter().map(|p| p.display().to_string()));
    }
    stages.push(Stage {
        name: format!(
            "sample σs, c(λ) at {} bands (ensemble MCMC)",
            SUB_BANDS.len()
        ),
        seconds: t_post.elapsed().as_secs_f64(),
    });

    // Model comparison on the same four bands: the thesis model against the same model
    // without diffuse polarization (unpolarized Lambertian diffuse part).
    let t_cmp = Instant::now();
    let sub_ds = sp_ds.filter(|r| SUB_BANDS.contains(&r.wavelength_nm));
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
    let cmp_json = out.join("compare.json");
    write_atomic(
        &cmp_json,
        &serde_json::to_string_pretty(&cmp).map_err(|e| internal(&e))?,
    )?;
    files.push(cmp_json.display().to_string());
    stages.push(Stage {
        name: "compare leaf_mirror vs leaf_mirror_lambert".into(),
        seconds: t_cmp.elapsed().as_secs_f64(),
    });

    // 5. The BRF scan: polar maps beside the simulator's model, DHRF against PROSPECT-D.
    #[allow(unused_mut)]
    let mut prospect: Vec<(String, f64, Option<f64>)> = Vec::new();
    #[allow(unused_mut)]
    let mut brf_md = String::new();
    #[cfg(feature = "plot")]
    {
        use crate::plot::brf::{plot_brf, plot_dhrf, MapView, ProspectChoice};
        let t_fig = Instant::now();
        let ghs = reg.get("leaf_brf_ghs").map_err(|e| internal(&e))?;
        let sets: Vec<(String, f64)> = ghs
            .params()
            .iter()
            .map(|p| (p.name.to_string(), truth_at(p.name, MAP_BAND_NM)))
            .collect();
        let figs = plot_brf(
            &reg,
            Some(&brf_ds),
            None,
            Some(("leaf_brf_ghs", &sets)),
            &MapView {
                theta_i_deg: BRF_THETA_I_DEG,
                band_nm: MAP_BAND_NM,
                log: true,
            },
            &out.join("brf_map"),
        )
        .map_err(|e| internal(&e))?;
        files.extend(figs.iter().map(|p| p.display().to_string()));
        let _ = writeln!(
            brf_md,
            "\n## BRF scan (thesis BRF plan at θi = {BRF_THETA_I_DEG}°)\n\n\
             Measured (top: reduced from the simulated frames; φ 0–180° mirrored) against the \
             simulator's own `leaf_brf_ghs` at the truth (bottom), {MAP_BAND_NM} nm, one colour \
             scale per part, logarithmic (thesis Fig. 32–33, 48–49, drawn flat):\n\n![polar BRF maps](brf_map.png)\n"
        );
        let bands = brf_ds.bands().len();
        let choice = ProspectChoice::Fit {
            free: if bands > 3 {
                vec!["n".into(), "cab".into(), "car".into()]
            } else {
                vec!["cab".into()]
            },
            fixed: Vec::new(),
        };
        match plot_dhrf(
            &reg,
            &brf_ds,
            None,
            None,
            &choice,
            &out.join("dhrf_prospect"),
        ) {
            Ok(fig) => {
                files.extend(fig.files.iter().map(|p| p.display().to_string()));
                let shown: Vec<String> = fig
                    .prospect
                    .iter()
                    .filter(|(_, _, se)| se.is_some())
                    .map(|(n, v, se)| format!("{n} = {v:.3} ± {:.3}", se.unwrap_or(f64::NAN)))
                    .collect();
                let _ = writeln!(
                    brf_md,
                    "### DHRF against PROSPECT-D\n\nDHRF (T6) of the scan at θi = {}° over {} bands; \
                     PROSPECT-D fitted to the unpolarized part (SPEC §9): {} (RMSE {:.4}). The \
                     simulated leaf's diffuse part is the plan's c(λ), not PROSPECT-D, so this is \
                     an estimate, not a recovery.\n\n![DHRF vs PROSPECT-D](dhrf_prospect.png)\n",
                    fig.spectra.theta_i_deg,
                    fig.spectra.unpol.len(),
                    if shown.is_empty() {
                        "no standard errors (a parameter at its bound)".to_string()
                    } else {
                        shown.join(", ")
                    },
                    fig.rmse
                );
                prospect = fig.prospect;
            }
            Err(e) => {
                let _ = writeln!(brf_md, "### DHRF against PROSPECT-D\n\nnot drawn: {e}\n");
            }
        }
        stages.push(Stage {
            name: "figures of the BRF scan (polar maps, DHRF vs PROSPECT-D)".into(),
            seconds: t_fig.elapsed().as_secs_f64(),
        });
    }

    let post_sigma = post
        .params
        .iter()
        .find(|p| p.name == "sigma_nm")
        .ok_or_else(|| internal(&"sigma_nm missing from the posterior"))?;
    let sigma_fit = report.x[0];
    let sigma_se = report.params[0].stderr;
    let red = report.sigma2;

    let mut md = String::new();
    let _ = writeln!(
        md,
        "# cuticle demo — a virtual coffee leaf through the simulated instrument\n"
    );
    let _ = writeln!(
        md,
        "Truth (the simulator's parameters, thesis values, SPEC §11): σs = {sigma_true} nm, lc = {} nm, \
         wax film {} nm on n_sub = {}, n_w {:.3} → {:.3} over 460–780 nm, Ω_d = {} sr, c(λ) the plan's spectrum.\n",
        truth_of("lc_nm"),
        truth_of("thickness_nm"),
        truth_of("n_sub"),
        truth_at("n_w", 460.0) + truth_at("n_w_slope", 460.0) * (460.0 - 550.0),
        truth_at("n_w", 780.0) + truth_at("n_w_slope", 780.0) * (780.0 - 550.0),
        truth_of("omega_sr"),
    );
    let _ = writeln!(md, "## Measurement (`--device sim`) and reduction\n");
    let _ = writeln!(
        md,
        "| scan | plan | frames | geometries × bands | rows |\n|---|---|---|---|---|"
    );
    for (what, plan, frames, r) in [
        ("mirror", &mirror_plan, mirror_frames, &mirror_red),
        ("BRF", &brf_plan, brf_frames, &brf_red),
    ] {
        let _ = writeln!(
            md,
            "| {what} | `plans/{}` | {frames} | {} × {} | {} ({} DHRF) |",
            plan.source
                .file_name()
                .map(|n| n.to_string_lossy().to_string())
                .unwrap_or_default(),
            r.geometries / r.bands.max(1),
            r.bands,
            r.rows,
            r.dhrf_rows
        );
    }
    let _ = writeln!(
        md,
        "\nShot, read and dark noise, lamp drift, 10-bit rounding and the 2.4° polarizer gearing are \
         simulated (seed {}); σ of every row comes from the reduction (first-order propagation). \
         Datasets: `mirror/`, `brf/`.\n",
        opts.seed
    );
    let _ = writeln!(
        md,
        "## Truth against estimate\n\n| parameter | truth | LM fit (± stderr) | posterior median [95 %] |\n|---|---|---|---|"
    );
    let _ = writeln!(
        md,
        "| σs (nm) | {sigma_true} | {sigma_fit:.3} ± {} | {:.3} [{:.3}, {:.3}] |",
        sigma_se
            .map(|s| format!("{s:.3}"))
            .unwrap_or_else(|| "n/a".into()),
        post_sigma.median,
        post_sigma.q025,
        post_sigma.q975
    );
    for b in SUB_BANDS {
        let name = format!("k_l[{b}]");
        let Some(i) = fit.params.iter().position(|p| p.name == name) else {
            continue;
        };
        let pm = post.params.iter().find(|p| p.name == name);
        let _ = writeln!(
            md,
            "| c({b} nm) | {:.4} | {:.4} ± {} | {} |",
            truth_of(&name),
            report.x[i],
            report.params[i]
                .stderr
                .map(|s| format!("{s:.4}"))
                .unwrap_or_else(|| "n/a".into()),
            pm.map(|p| format!("{:.4} [{:.4}, {:.4}]", p.median, p.q025, p.q975))
                .unwrap_or_default()
        );
    }
    if let Some(se) = sigma_se {
        let _ = writeln!(
            md,
            "\nσs − truth = {:+.3} nm = {:+.1} stderr. The row σ carry the frames' noise only; the \
             simulator also drifts the lamp after the white reference, passes 99.8 % of the \
             polarized part and reaches 90° as the nearest 2.4° gear step, so at the full plan's \
             precision such systematic errors can exceed the statistical one.",
            sigma_fit - sigma_true,
            (sigma_fit - sigma_true) / se
        );
    }
    let _ = writeln!(
        md,
        "\nEvery parameter against its truth: `fit_params.csv`.\n"
    );
    let _ = writeln!(
        md,
        "## Fit (bounded Levenberg–Marquardt, σs + c(λ) per band, s and p)\n"
    );
    let _ = writeln!(md, "| quantity | value |\n|---|---|");
    let _ = writeln!(
        md,
        "| χ²/dof | {} |",
        red.map(|r| format!("{r:.4}"))
            .unwrap_or_else(|| "n/a".into())
    );
    let _ = writeln!(md, "| values | {n_obs} |");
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
        SUB_BANDS.map(|b| b.to_string()).join(", ")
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
    md.push_str(&brf_md);
    let total_s = t_all.elapsed().as_secs_f64();
    let _ = writeln!(md, "\n## Wall time\n\n| stage | s |\n|---|---|");
    for st in &stages {
        let _ = writeln!(md, "| {} | {:.1} |", st.name, st.seconds);
    }
    let _ = writeln!(md, "| **total** | **{total_s:.1}** |");
    let _ = writeln!(md, "\nFiles: {}", files.join(", "));
    let report_md = out.join("report.md");
    write_atomic(&report_md, &md)?;
    files.push(report_md.display().to_string());
    Ok(DemoSummary {
        sigma_true_nm: sigma_true,
        sigma_fit_nm: sigma_fit,
        sigma_stderr_nm: sigma_se,
        reduced_chi2: red,
        termination: format!("{:?}", report.termination),
        n_obs,
        frames: (mirror_frames, brf_frames),
        sigma_posterior_median_nm: post_sigma.median,
        sigma_posterior_95_nm: (post_sigma.q025, post_sigma.q975),
        posterior_converged: post.converged,
        comparison_verdict: cmp.verdict.text.clone(),
        prospect,
        stages,
        files,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn demo_quick_measures_reduces_and_recovers_roughness_with_uncertainty() {
        let dir = std::env::temp_dir().join(format!("cuticle-demo-test-{}", std::process::id()));
        let s = run_demo(&DemoOptions {
            out_dir: dir.clone(),
            quick: true,
            ..Default::default()
        })
        .unwrap();
        // The truth is the simulator's (the embedded thesis mirror plan).
        assert_eq!(s.sigma_true_nm, 71.67);
        // Quick mirror scan: 37 angles × 2 α × 4 bands + 8 white + 1 dark.
        assert_eq!(s.frames.0, 37 * 2 * 4 + 8 + 1);
        assert_eq!(s.n_obs, 37 * 2 * 4);
        let se = s
            .sigma_stderr_nm
            .expect("interior optimum has a standard error");
        assert!(se > 0.0 && se < 2.0, "stderr {se}");
        assert!(
            (s.sigma_fit_nm - s.sigma_true_nm).abs() < 4.0 * se,
            "{} ± {se}",
            s.sigma_fit_nm
        );
        let red = s.reduced_chi2.unwrap();
        assert!(red > 0.5 && red < 2.0, "χ²/dof {red}");
        for f in &s.files {
            assert!(Path::new(f).exists(), "{f}");
        }
        // The reduced datasets are valid datasets; the RUN folders are gone.
        let brf = Dataset::load(&dir.join("brf")).unwrap();
        assert!(brf.mode().contains(&Some(crate::data::Mode::Dhrf)));
        assert!(!dir.join("runs").exists());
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
        let md = std::fs::read_to_string(dir.join("report.md")).unwrap();
        assert!(md.contains("Truth against estimate") && md.contains("| σs (nm) | 71.67 |"));
        #[cfg(feature = "plot")]
        {
            assert!(
                md.contains("brf_map.png") && md.contains("dhrf_prospect.png"),
                "{md}"
            );
            assert!(s.prospect.iter().any(|(n, _, _)| n == "cab"));
            assert!(std::fs::metadata(dir.join("brf_map.png")).unwrap().len() > 10_000);
        }
        // The written plans re-parse as plans (what `cuticle acquire` reads).
        for p in ["demo-mirror.toml", "demo-brf.toml"] {
            crate::acquire::load_plan(&dir.join("plans").join(p)).unwrap();
        }
        std::fs::remove_dir_all(&dir).ok();
    }
}
