//! Stability where methods fail (`cuticle study stability`): a map over the truth — roughness
//! σs × wax-film thickness d × noise — and starting points, per method, of the convergence rate
//! and the bias, with the coded fit warnings ([`crate::fit_warnings`]) each cell raises.
//!
//! Each cell simulates one coffee-like leaf (SPEC §11: lc 1.2 µm, n_w 1.5, c(λ) from PROSPECT-D)
//! with [`crate::recovery::simulate_leaf`] on the thesis mirror plan at four bands (460, 550,
//! 662, 780 nm) with relative noise, then fits σs, d and n_w (plus c(λ) per band; lc held, as
//! the thesis fit) with each method from each start. The **reference** is LM started at the
//! truth: the optimum belonging to the truth. A run has **converged** when it reaches that
//! optimum — χ² within 1e-4 relative (+ 1e-3) and σs, d within 2 reference standard errors
//! (at least 1e-3 relative for σs and 0.5 nm for d) — or a better χ² (counted apart as
//! `better`). Bias is the estimate minus the truth. Cells run in parallel (rayon).
//!
//! A second, smaller map probes lc: the same leaves with lc free as well, fitted by LM from the
//! truth, recording whether `lc_unidentifiable` fires and lc's relative error.
//!
//! A third map ([`LobeGrid`]) asks whether the lobe model matters — "Cook–Torrance ≡ GHS for
//! rough surfaces": bare-wax BRF leaves under `leaf_brf_ghs` (σs × lc) and `leaf_brf_ct` (facet
//! slope) on a thesis-like plan ([`lobe_angles_deg`] at four bands, channels total/Q/U, total
//! only, or the backscatter half only; [`simulate_brf`]) are fitted with both lobe models
//! through [`crate::compare::compare`] (best of four LM starts each, held-out-geometry
//! cross-validation); Δχ² between them (equal parameter counts: ΔAIC = ΔBIC) below
//! [`crate::fit_warnings::LOBE_DCHI2`] marks them indistinguishable, and the row records
//! whether `ct_ghs_equivalent` fired on the truth's own fit. The fitted Cook–Torrance slope is
//! set beside the GHS surface's rms slope 2σs/lc.

use crate::fit::{fit_lm, fit_other, FitSpec, FitSummary};
use crate::recovery::{diffuse_c, simulate_leaf, Species, BANDS};
use crate::registry::Registry;
use crate::solve::other::OtherSolver;
use cuticle_models::model::{Geometry, Model};
use rayon::prelude::*;
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Model outputs a BRF fit uses: the reduced BRF scan's independent polarimetric set
/// (`total`, `stokes_q`, `stokes_u` channels of the data layer; SPEC §8 prefers Q and U to Lp).
pub const BRF_OUTPUTS: [&str; 3] = ["brf", "stokes_q", "stokes_u"];

/// Simulated BRF observations: `model` at `value(name)` (with `k_l` = `c[b]` in band `b`) at
/// every (θi, θr, φ) of `angles_deg` (degrees) × `bands` (nm), outputs [`BRF_OUTPUTS`], with
/// seeded Gaussian noise σ_I = `noise_rel`·max(I, 1e-4) and σ_Q = σ_U = √2·σ_I — four polarizer
/// frames of equal noise σ_L give σ_I = σ_L and σ_Q = σ_U = √2·σ_L (`reduce::radiometry`).
///
/// # Errors
/// A model without those outputs, `c` not one value per band, a model failure (in words).
pub fn simulate_brf(
    model: &Arc<dyn Model>,
    value: &dyn Fn(&str) -> f64,
    c: &[f64],
    angles_deg: &[(f64, f64, f64)],
    bands: &[f64],
    noise_rel: f64,
    seed: u64,
) -> Result<Vec<crate::problem::Observation>, String> {
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};
    if c.len() != bands.len() {
        return Err(format!(
            "{} diffuse coefficients for {} bands: give one per band",
            c.len(),
            bands.len()
        ));
    }
    let outs: Vec<&str> = model.outputs().iter().map(|o| o.name).collect();
    let ks: Vec<usize> = BRF_OUTPUTS
        .iter()
        .map(|n| {
            outs.iter()
                .position(|o| o == n)
                .ok_or_else(|| format!("model `{}` has no output `{n}`", model.id()))
        })
        .collect::<Result<_, _>>()?;
    let mut rng = rand::rngs::StdRng::seed_from_u64(seed);
    let mut obs = Vec::with_capacity(angles_deg.len() * bands.len() * ks.len());
    for (b, &wl) in bands.iter().enumerate() {
        let p: Vec<f64> = model
            .params()
            .iter()
            .map(|s| if s.name == "k_l" { c[b] } else { value(s.name) })
            .collect();
        let geoms: Vec<Geometry> = angles_deg
            .iter()
            .map(|&(ti, tr, phi)| Geometry::from_deg(ti, tr, phi, wl))
            .collect();
        let mut out = vec![0.0; geoms.len() * outs.len()];
        model
            .eval(&p, &geoms, &mut out)
            .map_err(|e| e.to_string())?;
        for (gi, g) in geoms.iter().enumerate() {
            let row = &out[gi * outs.len()..(gi + 1) * outs.len()];
            let sd_i = noise_rel * row[ks[0]].abs().max(1e-4);
            for (j, &k) in ks.iter().enumerate() {
                let sd = if j == 0 {
                    sd_i
                } else {
                    std::f64::consts::SQRT_2 * sd_i
                };
                let z: f64 = StandardNormal.sample(&mut rng);
                obs.push(crate::problem::Observation {
                    geom: *g,
                    output: k,
                    value: row[k] + sd * z,
                    sigma: sd,
                });
            }
        }
    }
    Ok(obs)
}

/// The grid of the study.
#[derive(Clone, Debug, Serialize)]
pub struct Grid {
    /// True σs (nm).
    pub sigma_nm: Vec<f64>,
    /// True film thickness (nm; 0 = bare wax).
    pub thickness_nm: Vec<f64>,
    /// Relative noise.
    pub noise: Vec<f64>,
    /// Starts: (label, σs, d, n_w, c).
    pub starts: Vec<(String, f64, f64, f64, f64)>,
    /// Methods: `lm`, `lbfgs`, `nelder-mead`, `pso`; with the suffix `/d-fixed` the thickness
    /// is held at the truth (the thesis procedure) instead of fitted.
    pub methods: Vec<String>,
    /// Seed of the simulated noise.
    pub seed: u64,
    /// The lobe-model map (GHS vs Cook–Torrance on BRF data); `None` skips it.
    pub lobe: Option<LobeGrid>,
}

/// The lobe-model map: BRF leaves under `leaf_brf_ghs` (σs × lc) and under `leaf_brf_ct`
/// (facet slope), each fitted with both lobe models ([`LOBE_ANGLES_DEG`] × [`BANDS`], channels
/// total/Q/U, bare wax).
#[derive(Clone, Debug, Serialize)]
pub struct LobeGrid {
    /// True σs of the GHS leaves (nm).
    pub sigma_nm: Vec<f64>,
    /// True lc of the GHS leaves (nm; held at the truth in their GHS fit).
    pub lc_nm: Vec<f64>,
    /// True rms facet slopes of the Cook–Torrance leaves (their GHS fit holds lc at 1200 nm).
    pub slope: Vec<f64>,
    /// Relative noise of the total (σ_Q = σ_U = √2·σ_I).
    pub noise: f64,
    /// Cross-validation folds (held-out geometries).
    pub folds: usize,
    /// Plans ([`LobePlan`]): which angles and channels the leaves are measured on.
    pub plans: Vec<LobePlan>,
}

/// A measurement plan of the lobe map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum LobePlan {
    /// [`lobe_angles_deg`] (the lobe and its wings), channels total, Stokes Q and U.
    Polarized,
    /// The same angles, total BRF only (the CLI's default channel for BRF data).
    Total,
    /// The backscatter half only (φ ≤ 70°: the forward lobe is not sampled), total only.
    OffLobe,
}

impl LobePlan {
    /// Its name in the tables.
    pub fn name(self) -> &'static str {
        match self {
            LobePlan::Polarized => "lobe_iqu",
            LobePlan::Total => "lobe_total",
            LobePlan::OffLobe => "backscatter_total",
        }
    }
}

impl LobeGrid {
    /// The committed map.
    pub fn full() -> Self {
        Self {
            sigma_nm: vec![5.0, 20.0, 50.0, 100.0, 150.0, 250.0, 400.0, 600.0, 1000.0],
            lc_nm: vec![600.0, 1200.0, 2400.0],
            slope: vec![0.05, 0.1, 0.2, 0.3, 0.5, 0.8, 1.2],
            noise: 0.02,
            folds: 5,
            plans: vec![LobePlan::Polarized, LobePlan::Total, LobePlan::OffLobe],
        }
    }
    /// Two GHS leaves and one Cook–Torrance leaf, for tests.
    pub fn quick() -> Self {
        Self {
            sigma_nm: vec![20.0, 400.0],
            lc_nm: vec![1200.0],
            slope: vec![0.3],
            noise: 0.02,
            folds: 3,
            plans: vec![LobePlan::Polarized, LobePlan::OffLobe],
        }
    }
}

impl Grid {
    /// The full study (~ 1 min in release on 2 cores).
    pub fn full(seed: u64) -> Self {
        Self {
            sigma_nm: vec![5.0, 20.0, 60.0, 120.0, 250.0],
            thickness_nm: vec![0.0, 150.0, 400.0, 1200.0, 5000.0],
            noise: vec![0.005, 0.02, 0.05],
            starts: default_starts(),
            methods: vec![
                "lm".into(),
                "lbfgs".into(),
                "nelder-mead".into(),
                "lm/d-fixed".into(),
                "lbfgs/d-fixed".into(),
            ],
            seed,
            lobe: Some(LobeGrid::full()),
        }
    }
    /// Only the lobe-model map (`cuticle study stability --lobe-only`).
    pub fn lobe_only(seed: u64, quick: bool) -> Self {
        Self {
            sigma_nm: Vec::new(),
            thickness_nm: Vec::new(),
            noise: Vec::new(),
            starts: Vec::new(),
            methods: Vec::new(),
            seed,
            lobe: Some(if quick {
                LobeGrid::quick()
            } else {
                LobeGrid::full()
            }),
        }
    }
    /// A 2 × 2 × 1 grid with two starts and two methods, for tests.
    pub fn quick(seed: u64) -> Self {
        Self {
            sigma_nm: vec![5.0, 80.0],
            thickness_nm: vec![0.0, 400.0],
            noise: vec![0.02],
            starts: default_starts().into_iter().take(2).collect(),
            methods: vec!["lm".into(), "lbfgs".into()],
            seed,
            lobe: Some(LobeGrid::quick()),
        }
    }
}

fn default_starts() -> Vec<(String, f64, f64, f64, f64)> {
    vec![
        ("thesis".into(), 30.0, 300.0, 1.45, 0.1),
        ("near".into(), f64::NAN, f64::NAN, 1.52, 0.1),
        ("far".into(), 200.0, 3000.0, 1.6, 0.5),
    ]
}

/// One fit of the study.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// True σs (nm).
    pub sigma_true: f64,
    /// True thickness (nm).
    pub thickness_true: f64,
    /// Relative noise.
    pub noise: f64,
    /// Start label (`truth` for the reference).
    pub start: String,
    /// Method.
    pub method: String,
    /// Fitted σs (nm).
    pub sigma_fit: f64,
    /// Fitted thickness (nm).
    pub thickness_fit: f64,
    /// Fitted n_w.
    pub n_w_fit: f64,
    /// χ².
    pub chi2: f64,
    /// χ² of the reference (LM from the truth).
    pub chi2_ref: f64,
    /// Reached the reference optimum.
    pub converged: bool,
    /// Found a lower χ² than the reference.
    pub better: bool,
    /// The solver's own termination said success.
    pub solver_success: bool,
    /// Wall time (s).
    pub seconds: f64,
    /// Coded warnings raised, `;`-separated.
    pub warnings: String,
}

/// One cell of the lc probe.
#[derive(Clone, Debug, Serialize)]
pub struct LcRow {
    /// True σs (nm).
    pub sigma_true: f64,
    /// True thickness (nm).
    pub thickness_true: f64,
    /// Fitted lc (nm; truth 1200).
    pub lc_fit: f64,
    /// Its relative standard error (NaN when missing).
    pub lc_rel_stderr: f64,
    /// `lc_unidentifiable` raised.
    pub warned: bool,
}

/// Per method and (σs, d): convergence rate and mean bias over noise levels and starts.
#[derive(Clone, Debug, Serialize)]
pub struct CellSummary {
    /// Method.
    pub method: String,
    /// True σs (nm).
    pub sigma_true: f64,
    /// True thickness (nm).
    pub thickness_true: f64,
    /// Fraction of runs that converged.
    pub convergence: f64,
    /// Mean σ̂ − σ over the runs (nm).
    pub sigma_bias: f64,
    /// Median |d̂ − d| over the runs (nm).
    pub thickness_abs_err: f64,
    /// Median wall time per fit (s).
    pub median_seconds: f64,
}

/// The study's result.
#[derive(Clone, Debug, Serialize)]
pub struct Stability {
    /// The grid.
    pub grid: Grid,
    /// Every fit.
    pub rows: Vec<Row>,
    /// The lc probe.
    pub lc: Vec<LcRow>,
    /// The lobe-model map (GHS vs Cook–Torrance).
    pub lobe: Vec<LobeRow>,
    /// Per-method summaries.
    pub cells: Vec<CellSummary>,
    /// Wall time (s).
    pub seconds: f64,
    /// Files written.
    pub files: Vec<String>,
}

fn species(sigma: f64, d: f64) -> Species {
    Species {
        name: "grid",
        sigma_mean: sigma,
        sigma_sd: 0.0,
        sigma_range: (sigma, sigma),
        thickness_nm: d,
    }
}

fn seed_of(seed: u64, a: usize, b: usize, c: usize) -> u64 {
    let mut z = seed
        ^ ((a as u64) << 40)
        ^ ((b as u64) << 20)
        ^ (c as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The study's fit set-up on top of the thesis one: d and n_w free as well.
fn study_spec(base: &FitSpec, lc_free: bool, d_free: bool) -> FitSpec {
    let mut s = base.clone();
    let mut free = vec!["n_w"];
    if d_free {
        free.push("thickness_nm");
        s.bounds.push(("thickness_nm".into(), 0.0, 6000.0));
    }
    if lc_free {
        free.push("lc_nm");
    }
    s.fixed.retain(|(n, _)| !free.contains(&n.as_str()));
    s.free.extend(free.iter().map(|n| n.to_string()));
    // σs bounds wide enough for the grid's ends (the thesis box is 10–250 nm).
    s.bounds.retain(|b| b.0 != "sigma_nm");
    s.bounds.push(("sigma_nm".into(), 1.0, 400.0));
    s.bounds.push(("n_w".into(), 1.3, 1.8));
    if lc_free {
        s.bounds.push(("lc_nm".into(), 100.0, 20000.0));
    }
    s
}

fn with_start(s: &FitSpec, sigma: f64, d: f64, nw: f64, c: f64, lc: Option<f64>) -> FitSpec {
    let mut s = s.clone();
    s.start = vec![
        ("sigma_nm".into(), sigma),
        ("n_w".into(), nw),
        ("k_l".into(), c),
    ];
    if s.free.iter().any(|n| n == "thickness_nm") {
        s.start.push(("thickness_nm".into(), d));
    }
    if let Some(l) = lc {
        s.start.push(("lc_nm".into(), l));
    }
    s
}

fn value(f: &FitSummary, n: &str) -> f64 {
    f.params
        .iter()
        .find(|p| p.name == n)
        .map_or(f64::NAN, |p| p.value)
}

fn stderr(f: &FitSummary, n: &str) -> Option<f64> {
    f.params.iter().find(|p| p.name == n).and_then(|p| p.stderr)
}

fn codes(f: &FitSummary) -> String {
    let mut c: Vec<&str> = f.coded_warnings.iter().map(|w| w.code).collect();
    c.dedup();
    c.join(";")
}

fn run_method(
    m: &Arc<dyn Model>,
    method: &str,
    obs: Vec<crate::problem::Observation>,
    spec: &FitSpec,
) -> Result<FitSummary, String> {
    match method {
        "lm" => fit_lm(m.clone(), obs, spec),
        "lbfgs" => fit_other(m.clone(), obs, spec, &OtherSolver::lbfgs()),
        "nelder-mead" => fit_other(m.clone(), obs, spec, &OtherSolver::nelder_mead()),
        "pso" => fit_other(m.clone(), obs, spec, &OtherSolver::particle_swarm()),
        o => {
            return Err(format!(
                "method `{o}`: choose lm, lbfgs, nelder-mead or pso"
            ))
        }
    }
    .map_err(|e| e.to_string())
}

/// Run the study on `grid`, writing `stability.csv`, `stability_lc.csv`, `stability_cells.csv`
/// and the heat maps into `out_dir`.
///
/// # Errors
/// A bad grid, I/O, a set-up failure, in words.
pub fn run(grid: &Grid, out_dir: &Path) -> Result<Stability, String> {
    let mirror_map =
        !(grid.sigma_nm.is_empty() || grid.thickness_nm.is_empty() || grid.noise.is_empty());
    if !mirror_map && grid.lobe.is_none() {
        return Err("empty grid".into());
    }
    let t0 = std::time::Instant::now();
    std::fs::create_dir_all(out_dir).map_err(|e| format!("`{}`: {e}", out_dir.display()))?;
    let reg = Registry::builtin().map_err(|e| e.to_string())?;
    let mirror = reg.get("leaf_mirror").map_err(|e| e.to_string())?;
    let c = diffuse_c(&reg, &BANDS)?;
    let cells: Vec<(usize, usize, usize)> = (0..grid.sigma_nm.len())
        .flat_map(|a| {
            (0..grid.thickness_nm.len())
                .flat_map(move |b| (0..grid.noise.len()).map(move |n| (a, b, n)))
        })
        .collect();
    let per_cell: Vec<Result<Vec<Row>, String>> = cells
        .par_iter()
        .map(|&(a, b, n)| {
            let (sig, d, noise) = (grid.sigma_nm[a], grid.thickness_nm[b], grid.noise[n]);
            let sp = species(sig, d);
            let (_, obs, base) =
                simulate_leaf(&mirror, &c, &sp, &BANDS, noise, seed_of(grid.seed, a, b, n))?;
            let mut rows = Vec::new();
            for d_free in [true, false] {
                let suffix = if d_free { "" } else { "/d-fixed" };
                let methods: Vec<&String> = grid
                    .methods
                    .iter()
                    .filter(|m| m.ends_with("/d-fixed") != d_free)
                    .collect();
                if methods.is_empty() {
                    continue;
                }
                let spec = study_spec(&base, false, d_free);
                let t = std::time::Instant::now();
                let reference = fit_lm(
                    mirror.clone(),
                    obs.clone(),
                    &with_start(&spec, sig, d, 1.5, 0.1, None),
                )
                .map_err(|e| e.to_string())?;
                let ref_seconds = t.elapsed().as_secs_f64();
                let (s_ref, d_ref, chi_ref) = (
                    value(&reference, "sigma_nm"),
                    if d_free {
                        value(&reference, "thickness_nm")
                    } else {
                        d
                    },
                    reference.chi2,
                );
                let (se_s, se_d) = (
                    stderr(&reference, "sigma_nm").unwrap_or(0.0),
                    stderr(&reference, "thickness_nm").unwrap_or(0.0),
                );
                rows.push(Row {
                    sigma_true: sig,
                    thickness_true: d,
                    noise,
                    start: "truth".into(),
                    method: format!("lm{suffix}"),
                    sigma_fit: s_ref,
                    thickness_fit: d_ref,
                    n_w_fit: value(&reference, "n_w"),
                    chi2: chi_ref,
                    chi2_ref: chi_ref,
                    converged: true,
                    better: false,
                    solver_success: reference.success,
                    seconds: ref_seconds,
                    warnings: codes(&reference),
                });
                for (label, s0, d0, nw0, c0) in &grid.starts {
                    // "near": 20 % off the truth in σs, +60 nm in d.
                    let (s0, d0) = if s0.is_nan() {
                        ((1.2 * sig).clamp(1.0, 400.0), (d + 60.0).min(6000.0))
                    } else {
                        (*s0, *d0)
                    };
                    let st = with_start(&spec, s0, d0, *nw0, *c0, None);
                    for method in &methods {
                        let solver = method.trim_end_matches("/d-fixed");
                        let t = std::time::Instant::now();
                        let f = run_method(&mirror, solver, obs.clone(), &st)?;
                        let seconds = t.elapsed().as_secs_f64();
                        let sf = value(&f, "sigma_nm");
                        let df = if d_free { value(&f, "thickness_nm") } else { d };
                        let tol = 1e-4 * chi_ref + 1e-3;
                        let better = f.chi2 < chi_ref - tol;
                        let same = (f.chi2 - chi_ref).abs() <= tol
                            && (sf - s_ref).abs() <= (2.0 * se_s).max(1e-3 * s_ref)
                            && (df - d_ref).abs() <= (2.0 * se_d).max(0.5);
                        rows.push(Row {
                            sigma_true: sig,
                            thickness_true: d,
                            noise,
                            start: label.clone(),
                            method: method.to_string(),
                            sigma_fit: sf,
                            thickness_fit: df,
                            n_w_fit: value(&f, "n_w"),
                            chi2: f.chi2,
                            chi2_ref: chi_ref,
                            converged: same || better,
                            better,
                            solver_success: f.success,
                            seconds,
                            warnings: codes(&f),
                        });
                    }
                }
            }
            Ok(rows)
        })
        .collect();
    let mut rows = Vec::new();
    for r in per_cell {
        rows.extend(r?);
    }
    // lc probe: lowest noise, LM from the truth with lc free.
    let lc_cells: Vec<(usize, usize)> = (0..grid.sigma_nm.len())
        .flat_map(|a| (0..grid.thickness_nm.len()).map(move |b| (a, b)))
        .collect();
    let lc: Vec<Result<LcRow, String>> = lc_cells
        .par_iter()
        .map(|&(a, b)| {
            let (sig, d) = (grid.sigma_nm[a], grid.thickness_nm[b]);
            let noise = grid.noise[0];
            let (_, obs, base) = simulate_leaf(
                &mirror,
                &c,
                &species(sig, d),
                &BANDS,
                noise,
                seed_of(grid.seed, a, b, 0),
            )?;
            let spec = with_start(
                &study_spec(&base, true, true),
                sig,
                d,
                1.5,
                0.1,
                Some(1200.0),
            );
            let f = fit_lm(mirror.clone(), obs, &spec).map_err(|e| e.to_string())?;
            let lcv = value(&f, "lc_nm");
            Ok(LcRow {
                sigma_true: sig,
                thickness_true: d,
                lc_fit: lcv,
                lc_rel_stderr: stderr(&f, "lc_nm").map_or(f64::NAN, |s| s / lcv),
                warned: f
                    .coded_warnings
                    .iter()
                    .any(|w| w.code == crate::fit_warnings::LC_UNIDENTIFIABLE),
            })
        })
        .collect();
    let lc: Vec<LcRow> = lc.into_iter().collect::<Result<_, _>>()?;
    let mut summaries = Vec::new();
    for method in &grid.methods {
        for &sig in &grid.sigma_nm {
            for &d in &grid.thickness_nm {
                let rs: Vec<&Row> = rows
                    .iter()
                    .filter(|r| {
                        r.method == *method
                            && r.start != "truth"
                            && r.sigma_true == sig
                            && r.thickness_true == d
                    })
                    .collect();
                let n = rs.len().max(1) as f64;
                let mut derr: Vec<f64> = rs
                    .iter()
                    .map(|r| (r.thickness_fit - r.thickness_true).abs())
                    .collect();
                derr.sort_by(f64::total_cmp);
                let mut secs: Vec<f64> = rs.iter().map(|r| r.seconds).collect();
                secs.sort_by(f64::total_cmp);
                summaries.push(CellSummary {
                    method: method.clone(),
                    sigma_true: sig,
                    thickness_true: d,
                    convergence: rs.iter().filter(|r| r.converged).count() as f64 / n,
                    sigma_bias: rs.iter().map(|r| r.sigma_fit - r.sigma_true).sum::<f64>() / n,
                    thickness_abs_err: derr.get(derr.len() / 2).copied().unwrap_or(f64::NAN),
                    median_seconds: secs.get(secs.len() / 2).copied().unwrap_or(f64::NAN),
                });
            }
        }
    }
    let lobe = match &grid.lobe {
        Some(g) => run_lobe(&reg, g, grid.seed)?,
        None => Vec::new(),
    };
    let mut out = Stability {
        grid: grid.clone(),
        rows,
        lc,
        lobe,
        cells: summaries,
        seconds: t0.elapsed().as_secs_f64(),
        files: Vec::new(),
    };
    out.files = out.write(out_dir)?;
    Ok(out)
}

/// The angles of the lobe map (degrees): θi {12, 36, 60} × φ {10, 40, …, 160, 180} × the
/// thesis view zeniths — a thesis-like BRF plan, smaller (210 angles; at four bands and three
/// channels 2520 values).
pub fn lobe_angles_deg() -> Vec<(f64, f64, f64)> {
    let mut a = Vec::new();
    for ti in [12.0, 36.0, 60.0] {
        for phi in [10.0, 40.0, 70.0, 100.0, 130.0, 160.0, 180.0] {
            for tr in crate::ghs_study::THESIS_VIEW_ZENITHS {
                a.push((ti, tr, phi));
            }
        }
    }
    a
}

/// One leaf of the lobe map: the truth, both fits and the verdict.
#[derive(Clone, Debug, Serialize)]
pub struct LobeRow {
    /// The model that made the data (`leaf_brf_ghs` or `leaf_brf_ct`).
    pub truth: String,
    /// The plan ([`LobePlan::name`]).
    pub plan: &'static str,
    /// True σs (nm; NaN for a Cook–Torrance leaf).
    pub sigma_true: f64,
    /// lc (nm): the truth's for a GHS leaf; the GHS fit's held value (1200) otherwise.
    pub lc: f64,
    /// True facet slope (NaN for a GHS leaf).
    pub slope_true: f64,
    /// Observations.
    pub n_obs: usize,
    /// χ² of the GHS fit (σs, n_w, c(λ) free; lc, d = 0 held).
    pub chi2_ghs: f64,
    /// χ² of the Cook–Torrance fit (slope, n_w, c(λ) free).
    pub chi2_ct: f64,
    /// χ²(other model) − χ²(the truth's model) (= ΔAIC = ΔBIC: equal parameter counts).
    pub delta_chi2: f64,
    /// Held-out error ⟨((model − y)/σ)²⟩ of the GHS fit.
    pub cv_ghs: f64,
    /// Held-out error of the Cook–Torrance fit.
    pub cv_ct: f64,
    /// Paired held-out difference, other − truth's model.
    pub cv_diff: f64,
    /// Its standard error.
    pub cv_diff_se: f64,
    /// Fitted σs (nm) of the GHS fit.
    pub sigma_fit: f64,
    /// Fitted slope of the Cook–Torrance fit.
    pub slope_fit: f64,
    /// The GHS surface's rms slope 2σs/lc (σs the truth's for a GHS leaf, the fit's otherwise):
    /// √2·σs/lc per axis, √2 times that over both axes — the Beckmann m of the
    /// geometric-optics limit (SPEC §5).
    pub ghs_rms_slope: f64,
    /// The relative noise at which Δχ² would fall to [`crate::fit_warnings::LOBE_DCHI2`]
    /// (Δχ² ∝ 1/σ² at fixed fits): noise·√(|Δχ²|/LOBE_DCHI2).
    pub noise_equivalent: f64,
    /// Both fits converged.
    pub converged: bool,
    /// |Δχ²| < [`crate::fit_warnings::LOBE_DCHI2`]: the data do not tell the lobes apart.
    pub equivalent: bool,
    /// `ct_ghs_equivalent` raised on the fit of the truth's model.
    pub warned: bool,
}

fn lobe_candidates(lc_ghs: f64) -> [crate::compare::Candidate; 2] {
    use crate::compare::Candidate;
    let common = |free: &str| FitSpec {
        free: vec![free.into(), "n_w".into()],
        per_band: vec!["k_l".into()],
        fixed: vec![("n_w_slope".into(), -1.25e-4)],
        start: vec![("n_w".into(), 1.5), ("k_l".into(), 0.1)],
        bounds: vec![("n_w".into(), 1.3, 1.8)],
    };
    let mut ghs = common("sigma_nm");
    ghs.fixed.extend([
        ("lc_nm".into(), lc_ghs),
        ("thickness_nm".into(), 0.0),
        ("n_sub".into(), 1.415),
    ]);
    ghs.bounds.push(("sigma_nm".into(), 1.0, 2000.0));
    let mut ct = common("slope");
    ct.bounds.push(("slope".into(), 0.01, 2.0));
    [
        Candidate {
            label: "leaf_brf_ghs".into(),
            model: "leaf_brf_ghs".into(),
            spec: ghs,
            multi_start: vec![("sigma_nm".into(), vec![10.0, 40.0, 150.0, 500.0])],
            ..Default::default()
        },
        Candidate {
            label: "leaf_brf_ct".into(),
            model: "leaf_brf_ct".into(),
            spec: ct,
            multi_start: vec![("slope".into(), vec![0.05, 0.15, 0.4, 1.0])],
            ..Default::default()
        },
    ]
}

/// Observations as a dataset of one leaf (outputs `brf`, `stokes_q`, `stokes_u` as the
/// channels total, stokes_q, stokes_u), for [`crate::compare::compare`] and the CLI.
///
/// # Errors
/// An output without a channel, an invalid row (in words).
pub fn brf_dataset(
    obs: &[crate::problem::Observation],
    output_names: &[&str],
    leaf_id: &str,
) -> Result<crate::data::Dataset, String> {
    use crate::data::{Channel, Dataset, Quantity, Row};
    let mut ds = Dataset::new(Quantity::Brf);
    for o in obs {
        let name = output_names.get(o.output).copied().unwrap_or("?");
        let channel = match name {
            "brf" => Channel::Total,
            "stokes_q" => Channel::StokesQ,
            "stokes_u" => Channel::StokesU,
            other => return Err(format!("output `{other}` has no BRF channel here")),
        };
        ds.push(Row {
            leaf_id,
            theta_i_deg: o.geom.theta_i.to_degrees(),
            theta_r_deg: o.geom.theta_r.to_degrees(),
            phi_deg: o.geom.phi.to_degrees(),
            wavelength_nm: o.geom.wavelength_nm,
            channel,
            value: o.value,
            sigma: o.sigma,
            mode: None,
        })
        .map_err(|e| e.to_string())?;
    }
    Ok(ds)
}

/// One leaf of the lobe map.
fn lobe_leaf(
    reg: &Registry,
    c: &[f64],
    g: &LobeGrid,
    truth_model: &str,
    plan: LobePlan,
    (sigma, lc, slope): (f64, f64, f64),
    seed: u64,
) -> Result<LobeRow, String> {
    let model = reg.get(truth_model).map_err(|e| e.to_string())?;
    let value = |n: &str| -> f64 {
        match n {
            "sigma_nm" => sigma,
            "lc_nm" => lc,
            "slope" => slope,
            "n_w" => 1.5075,
            "n_w_slope" => -1.25e-4,
            "thickness_nm" => 0.0,
            "n_sub" => 1.415,
            _ => f64::NAN,
        }
    };
    let mut angles = lobe_angles_deg();
    if plan == LobePlan::OffLobe {
        angles.retain(|a| a.2 <= 70.0);
    }
    let mut obs = simulate_brf(&model, &value, c, &angles, &BANDS, g.noise, seed)?;
    let outs: Vec<&str> = model.outputs().iter().map(|o| o.name).collect();
    if plan != LobePlan::Polarized {
        obs.retain(|o| outs[o.output] == "brf");
    }
    let ds = brf_dataset(&obs, &outs, "lobe")?;
    let cands = lobe_candidates(lc);
    let settings = crate::compare::CompareSettings {
        seed,
        folds: g.folds,
        evidence: None,
    };
    let cmp = crate::compare::compare(reg, &ds, &cands, &settings).map_err(|e| e.to_string())?;
    let (rg, rc) = (&cmp.rows[0], &cmp.rows[1]);
    let param = |r: &crate::compare::CompareRow, n: &str| {
        r.params.iter().find(|p| p.0 == n).map_or(f64::NAN, |p| p.1)
    };
    let ghs_truth = truth_model == "leaf_brf_ghs";
    let (own, other) = if ghs_truth { (rg, rc) } else { (rc, rg) };
    let cv = |r: &crate::compare::CompareRow| r.cv.as_ref().map_or(f64::NAN, |c| c.mse);
    let (cv_diff, cv_diff_se) = match (&other.cv, &own.cv) {
        (Some(a), Some(b)) => crate::compare::paired(&a.per_row, &b.per_row),
        _ => (f64::NAN, f64::NAN),
    };
    let delta = other.chi2 - own.chi2;
    let sigma_fit = param(rg, "sigma_nm");
    // The coded warning on the truth's own fit, started at its best optimum.
    let own_cand = if ghs_truth { &cands[0] } else { &cands[1] };
    let mut spec = own_cand.spec.clone();
    let key = if ghs_truth { "sigma_nm" } else { "slope" };
    spec.start.push((key.into(), param(own, key)));
    let f = fit_lm(model.clone(), obs.clone(), &spec).map_err(|e| e.to_string())?;
    Ok(LobeRow {
        truth: truth_model.into(),
        plan: plan.name(),
        sigma_true: if ghs_truth { sigma } else { f64::NAN },
        lc,
        slope_true: if ghs_truth { f64::NAN } else { slope },
        n_obs: obs.len(),
        chi2_ghs: rg.chi2,
        chi2_ct: rc.chi2,
        delta_chi2: delta,
        cv_ghs: cv(rg),
        cv_ct: cv(rc),
        cv_diff,
        cv_diff_se,
        sigma_fit,
        slope_fit: param(rc, "slope"),
        ghs_rms_slope: 2.0 * if ghs_truth { sigma } else { sigma_fit } / lc,
        noise_equivalent: g.noise * (delta.abs() / crate::fit_warnings::LOBE_DCHI2).sqrt(),
        converged: rg.converged && rc.converged,
        equivalent: delta.abs() < crate::fit_warnings::LOBE_DCHI2,
        warned: f
            .coded_warnings
            .iter()
            .any(|w| w.code == crate::fit_warnings::CT_GHS_EQUIVALENT),
    })
}

/// The lobe-model map: every GHS leaf (σs × lc) and Cook–Torrance leaf (slope), in parallel.
fn run_lobe(reg: &Registry, g: &LobeGrid, seed: u64) -> Result<Vec<LobeRow>, String> {
    let c = diffuse_c(reg, &BANDS)?;
    let mut leaves: Vec<(LobePlan, &str, (f64, f64, f64))> = Vec::new();
    for &plan in &g.plans {
        for &lc in &g.lc_nm {
            for &sig in &g.sigma_nm {
                leaves.push((plan, "leaf_brf_ghs", (sig, lc, f64::NAN)));
            }
        }
        for &m in &g.slope {
            leaves.push((plan, "leaf_brf_ct", (f64::NAN, 1200.0, m)));
        }
    }
    // The same noise draw for a leaf on every plan (the seed leaves the plan out).
    let per_plan = leaves.len() / g.plans.len().max(1);
    leaves
        .par_iter()
        .enumerate()
        .map(|(i, &(plan, truth, p))| {
            lobe_leaf(
                reg,
                &c,
                g,
                truth,
                plan,
                p,
                seed_of(seed, 7, i % per_plan.max(1), 0),
            )
        })
        .collect()
}

impl Stability {
    /// The lobe-model map as CSV.
    pub fn lobe_csv(&self) -> String {
        let mut s = String::from(
            "# generated by `cuticle study stability`; do not edit\n\
             plan,truth,sigma_true_nm,lc_nm,slope_true,n_obs,chi2_ghs,chi2_ct,delta_chi2,cv_ghs,cv_ct,cv_diff,cv_diff_se,sigma_fit_nm,slope_fit,ghs_rms_slope,noise_equivalent,converged,equivalent,ct_ghs_equivalent\n",
        );
        for r in &self.lobe {
            s.push_str(&format!(
                "{},{},{:?},{:?},{:?},{},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{:?},{},{},{}\n",
                r.plan,
                r.truth,
                r.sigma_true,
                r.lc,
                r.slope_true,
                r.n_obs,
                r.chi2_ghs,
                r.chi2_ct,
                r.delta_chi2,
                r.cv_ghs,
                r.cv_ct,
                r.cv_diff,
                r.cv_diff_se,
                r.sigma_fit,
                r.slope_fit,
                r.ghs_rms_slope,
                r.noise_equivalent,
                r.converged,
                r.equivalent,
                r.warned
            ));
        }
        s
    }

    /// The lobe-model map for a person.
    pub fn lobe_text(&self) -> String {
        if self.lobe.is_empty() {
            return String::new();
        }
        let mut s = format!(
            "\nlobe model (GHS vs Cook–Torrance on BRF data, {:.1} % noise): Δχ² = χ²(other) − χ²(truth's model), equivalent when |Δχ²| < {}; noise_eq = the noise at which Δχ² would reach it\n",
            100.0 * self.grid.lobe.as_ref().map_or(f64::NAN, |g| g.noise),
            crate::fit_warnings::LOBE_DCHI2
        );
        s.push_str(&format!(
            "{:<17} {:<13} {:>6} {:>6} {:>5} {:>5} {:>10} {:>7} {:>8} {:>7} {:>8} {:>9} {:>7} {:>7}  verdict\n",
            "plan", "truth", "σs nm", "lc nm", "slope", "n", "Δχ²", "Δχ²/n", "noise_eq", "Δcv/se", "σs fit", "slope fit", "2σs/lc", "ratio"
        ));
        for r in &self.lobe {
            s.push_str(&format!(
                "{:<17} {:<13} {:>6} {:>6} {:>5} {:>5} {:>10.1} {:>7.3} {:>8.3} {:>7.2} {:>8.2} {:>9.4} {:>7.4} {:>7.3}  {}{}\n",
                r.plan,
                r.truth,
                r.sigma_true,
                r.lc,
                r.slope_true,
                r.n_obs,
                r.delta_chi2,
                r.delta_chi2 / r.n_obs as f64,
                r.noise_equivalent,
                r.cv_diff / r.cv_diff_se,
                r.sigma_fit,
                r.slope_fit,
                r.ghs_rms_slope,
                r.slope_fit / r.ghs_rms_slope,
                if r.equivalent { "equivalent" } else { "distinct" },
                if r.warned { " [warned]" } else { "" }
            ));
        }
        s
    }

    /// Every fit as CSV.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "# generated by `cuticle study stability`; do not edit\n\
             sigma_true_nm,thickness_true_nm,noise,start,method,sigma_fit_nm,thickness_fit_nm,n_w_fit,chi2,chi2_ref,converged,better,solver_success,seconds,warnings\n",
        );
        for r in &self.rows {
            s.push_str(&format!(
                "{:?},{:?},{:?},{},{},{:?},{:?},{:?},{:?},{:?},{},{},{},{:?},{}\n",
                r.sigma_true,
                r.thickness_true,
                r.noise,
                r.start,
                r.method,
                r.sigma_fit,
                r.thickness_fit,
                r.n_w_fit,
                r.chi2,
                r.chi2_ref,
                r.converged,
                r.better,
                r.solver_success,
                r.seconds,
                r.warnings
            ));
        }
        s
    }

    /// Per-method cell summaries as CSV.
    pub fn cells_csv(&self) -> String {
        let mut s = String::from(
            "# generated by `cuticle study stability`; do not edit\n\
             method,sigma_true_nm,thickness_true_nm,convergence,sigma_bias_nm,thickness_median_abs_err_nm,median_seconds\n",
        );
        for c in &self.cells {
            s.push_str(&format!(
                "{},{:?},{:?},{:?},{:?},{:?},{:?}\n",
                c.method,
                c.sigma_true,
                c.thickness_true,
                c.convergence,
                c.sigma_bias,
                c.thickness_abs_err,
                c.median_seconds
            ));
        }
        s
    }

    /// The lc probe as CSV.
    pub fn lc_csv(&self) -> String {
        let mut s = String::from(
            "# generated by `cuticle study stability`; do not edit\n\
             sigma_true_nm,thickness_true_nm,lc_fit_nm,lc_rel_stderr,lc_unidentifiable\n",
        );
        for r in &self.lc {
            s.push_str(&format!(
                "{:?},{:?},{:?},{:?},{}\n",
                r.sigma_true, r.thickness_true, r.lc_fit, r.lc_rel_stderr, r.warned
            ));
        }
        s
    }

    /// How often each coded warning fired at the reference optimum, per (σs, d) (text).
    pub fn warning_map(&self) -> String {
        let mut s = String::new();
        for code in [
            crate::fit_warnings::THICKNESS_MULTIMODAL,
            crate::fit_warnings::NW_KL_CORRELATED,
            crate::fit_warnings::AT_BOUND,
            crate::fit_warnings::UNIDENTIFIABLE,
        ] {
            let hits: Vec<String> = self
                .rows
                .iter()
                .filter(|r| {
                    r.start == "truth"
                        && r.method == "lm"
                        && r.warnings.split(';').any(|w| w == code)
                })
                .map(|r| {
                    format!(
                        "(σs {}, d {}, noise {})",
                        r.sigma_true, r.thickness_true, r.noise
                    )
                })
                .collect();
            s.push_str(&format!(
                "{code}: {} of {} reference fits{}\n",
                hits.len(),
                self.rows
                    .iter()
                    .filter(|r| r.start == "truth" && r.method == "lm")
                    .count(),
                if hits.is_empty() {
                    String::new()
                } else {
                    format!(": {}", hits.join(" "))
                }
            ));
        }
        let lc_w: Vec<String> = self
            .lc
            .iter()
            .filter(|r| r.warned)
            .map(|r| format!("(σs {}, d {})", r.sigma_true, r.thickness_true))
            .collect();
        s.push_str(&format!(
            "lc_unidentifiable (lc free): {} of {}{}\n",
            lc_w.len(),
            self.lc.len(),
            if lc_w.is_empty() {
                String::new()
            } else {
                format!(": {}", lc_w.join(" "))
            }
        ));
        s
    }

    /// The summary for a person.
    pub fn text(&self) -> String {
        let g = &self.grid;
        let mut s = format!(
            "stability study: σs {:?} nm × d {:?} nm × noise {:?} × {} starts, methods {}; {} fits, {:.1} s\n",
            g.sigma_nm,
            g.thickness_nm,
            g.noise,
            g.starts.len(),
            g.methods.join(", "),
            self.rows.len(),
            self.seconds
        );
        for m in &g.methods {
            s.push_str(&format!(
                "\n{m}: convergence rate (rows d nm, columns σs nm), over noise levels and starts\n{:>8}",
                "d \\ σs"
            ));
            for sig in &g.sigma_nm {
                s.push_str(&format!(" {sig:>7}"));
            }
            s.push('\n');
            for &d in &g.thickness_nm {
                s.push_str(&format!("{d:>8}"));
                for &sig in &g.sigma_nm {
                    let c = self
                        .cells
                        .iter()
                        .find(|c| c.method == *m && c.sigma_true == sig && c.thickness_true == d)
                        .map_or(f64::NAN, |c| c.convergence);
                    s.push_str(&format!(" {c:>7.2}"));
                }
                s.push('\n');
            }
            let secs: Vec<f64> = self
                .rows
                .iter()
                .filter(|r| r.method == *m && r.start != "truth")
                .map(|r| r.seconds)
                .collect();
            let mut sorted = secs.clone();
            sorted.sort_by(f64::total_cmp);
            s.push_str(&format!(
                "median time per fit {:.4} s\n",
                sorted.get(sorted.len() / 2).copied().unwrap_or(f64::NAN)
            ));
        }
        if !self.rows.is_empty() {
            s.push_str("\nwarnings at the reference optimum:\n");
            s.push_str(&self.warning_map());
        }
        s.push_str(&self.lobe_text());
        s
    }

    fn write(&self, dir: &Path) -> Result<Vec<String>, String> {
        let mut files: Vec<PathBuf> = Vec::new();
        let mut tables = Vec::new();
        if !self.rows.is_empty() {
            tables.extend([
                ("stability.csv", self.csv()),
                ("stability_cells.csv", self.cells_csv()),
                ("stability_lc.csv", self.lc_csv()),
            ]);
        }
        if !self.lobe.is_empty() {
            tables.push(("stability_lobe.csv", self.lobe_csv()));
        }
        for (name, text) in tables {
            let p = dir.join(name);
            crate::data::write_atomic(&p, text.as_bytes())
                .map_err(|e| format!("`{}`: {e}", p.display()))?;
            files.push(p);
        }
        #[cfg(feature = "plot")]
        {
            use crate::plot::heatmap::{heatmap, HeatMap};
            let g = &self.grid;
            let xt: Vec<String> = g.sigma_nm.iter().map(|v| format!("{v}")).collect();
            let yt: Vec<String> = g.thickness_nm.iter().map(|v| format!("{v}")).collect();
            let grid_of = |m: &str, f: &dyn Fn(&CellSummary) -> f64| -> Vec<Vec<f64>> {
                g.thickness_nm
                    .iter()
                    .map(|&d| {
                        g.sigma_nm
                            .iter()
                            .map(|&sig| {
                                self.cells
                                    .iter()
                                    .find(|c| {
                                        c.method == m
                                            && c.sigma_true == sig
                                            && c.thickness_true == d
                                    })
                                    .map_or(f64::NAN, f)
                            })
                            .collect()
                    })
                    .collect()
            };
            for m in &g.methods {
                let conv = HeatMap {
                    title: format!("{m}: convergence rate to the truth's optimum"),
                    x_label: "true σs (nm)".into(),
                    y_label: "true wax thickness d (nm)".into(),
                    x_ticks: xt.clone(),
                    y_ticks: yt.clone(),
                    values: grid_of(m, &|c| c.convergence),
                    range: (0.0, 1.0),
                    diverging: false,
                    decimals: 2,
                };
                let name = m.replace('/', "-");
                let stem = dir.join(format!("stability_{name}_convergence"));
                files.extend(heatmap(&stem, &conv).map_err(|e| e.to_string())?);
                let bias = grid_of(m, &|c| c.sigma_bias);
                let lim = bias
                    .iter()
                    .flatten()
                    .filter(|v| v.is_finite())
                    .fold(1.0f64, |a, v| a.max(v.abs()));
                let b = HeatMap {
                    title: format!("{m}: mean bias of σs (nm)"),
                    values: bias,
                    range: (-lim, lim),
                    diverging: true,
                    decimals: 1,
                    ..conv
                };
                let stem = dir.join(format!("stability_{name}_sigma_bias"));
                files.extend(heatmap(&stem, &b).map_err(|e| e.to_string())?);
            }
            for plan in g
                .lobe
                .iter()
                .flat_map(|lg| lg.plans.iter().map(move |p| (lg, *p)))
            {
                let (lg, plan) = plan;
                let rows: Vec<&LobeRow> =
                    self.lobe.iter().filter(|r| r.plan == plan.name()).collect();
                // log10 |Δχ²|: below log10(LOBE_DCHI2) = 1 the lobes are indistinguishable.
                let lg10 = |v: f64| v.abs().max(1e-2).log10();
                let mut y_ticks: Vec<String> = lg.lc_nm.iter().map(|v| format!("lc {v}")).collect();
                let mut values: Vec<Vec<f64>> = lg
                    .lc_nm
                    .iter()
                    .map(|&lc| {
                        lg.sigma_nm
                            .iter()
                            .map(|&sig| {
                                rows.iter()
                                    .find(|r| r.sigma_true == sig && r.lc == lc)
                                    .map_or(f64::NAN, |r| lg10(r.delta_chi2))
                            })
                            .collect()
                    })
                    .collect();
                // The Cook–Torrance leaves as a last row, placed under the σs whose 2σs/lc
                // (lc 1200 nm) is nearest their slope.
                y_ticks.push("CT truth".into());
                values.push(
                    lg.sigma_nm
                        .iter()
                        .map(|&sig| {
                            rows.iter()
                                .filter(|r| r.truth == "leaf_brf_ct")
                                .find(|r| {
                                    let s_eq = r.slope_true * 600.0;
                                    lg.sigma_nm.iter().copied().min_by(|a, b| {
                                        (a - s_eq).abs().total_cmp(&(b - s_eq).abs())
                                    }) == Some(sig)
                                })
                                .map_or(f64::NAN, |r| lg10(r.delta_chi2))
                        })
                        .collect(),
                );
                let h = HeatMap {
                    title: format!(
                        "{}: log10 |Δχ²| between the GHS and Cook–Torrance fits (< 1: equivalent)",
                        plan.name()
                    ),
                    x_label: "true σs (nm); CT row: slope·600 nm nearest".into(),
                    y_label: "GHS truth lc (nm) / Cook–Torrance truth".into(),
                    x_ticks: lg.sigma_nm.iter().map(|v| format!("{v}")).collect(),
                    y_ticks,
                    values,
                    range: (-1.0, 5.0),
                    diverging: false,
                    decimals: 1,
                };
                let stem = dir.join(format!("stability_lobe_{}_delta_chi2", plan.name()));
                files.extend(heatmap(&stem, &h).map_err(|e| e.to_string())?);
            }
        }
        Ok(files.iter().map(|p| p.display().to_string()).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stability_quick_grid_runs_end_to_end_and_lm_from_near_converges() {
        let dir = std::env::temp_dir().join(format!("cuticle-stab-{}", std::process::id()));
        let r = run(&Grid::quick(3), &dir).unwrap();
        // 4 cells × (reference + 2 starts × 2 methods).
        assert_eq!(r.rows.len(), 4 * 5);
        assert_eq!(r.cells.len(), 2 * 4);
        assert_eq!(r.lc.len(), 4);
        for f in &r.files {
            assert!(Path::new(f).exists(), "{f}");
        }
        assert!(r
            .files
            .iter()
            .any(|f| f.ends_with("stability_lm_convergence.png")));
        // The lobe map: 2 plans × (2 GHS leaves + 1 Cook–Torrance leaf); where the plan samples
        // the lobe (total + Q + U) the two lobe models are told apart at every roughness, and
        // the warning agrees with the comparison on every leaf.
        assert_eq!(r.lobe.len(), 6);
        for l in &r.lobe {
            assert!(l.converged, "{l:?}");
            assert_eq!(l.warned, l.equivalent, "{l:?}");
            if l.plan == LobePlan::Polarized.name() {
                assert!(!l.equivalent && l.delta_chi2 > 1e3, "{l:?}");
            }
        }
        assert!(r.files.iter().any(|f| f.ends_with("stability_lobe.csv")));
        // LM from 20 % off the truth reaches the truth's optimum everywhere on this grid.
        for row in r
            .rows
            .iter()
            .filter(|r| r.method == "lm" && r.start == "near")
        {
            assert!(row.converged, "{row:?}");
        }
        println!("{}", r.text());
        std::fs::remove_dir_all(&dir).ok();
    }

    /// The committed study (`validation/stability/`); run with `--ignored` (minutes).
    #[test]
    #[ignore]
    fn stability_full_study() {
        let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("validation/stability");
        let r = run(&Grid::full(1), &dir).unwrap();
        println!("{}", r.text());
    }
}
