//! Multimodal posteriors of one parameter (the wax-thickness job, `cuticle sample --tempering`):
//! parallel tempering over ensembles ([`crate::solve::mcmc::ParallelTempering`]) on the same
//! objective as the fit and `cuticle sample`, the modes of one parameter's cold-chain draws
//! with their weights, what LM from one start and from many starts finds, and which extra bands
//! or angles would remove the ambiguity.
//!
//! **Why.** The thin-film reflectance depends on the wax thickness d through the phase
//! δ = 2π n_w d cos θ_w / λ (SPEC §7): a mirror curve at one band shows a few fringes whose
//! interference order m is ambiguous, so several d fit about as well (the thesis's 80, 242 or
//! 403 nm from one minimum). A sampler that does not jump between them, and LM from one start,
//! report one of them with an error bar that ignores the others.
//!
//! **Modes** ([`find_modes`]): the draws of the parameter are sorted and cut at every gap wider
//! than the spread of the `m` draws on either side of it (`m` = the smallest mode kept, a
//! fraction `min_weight` of the draws); inside one mode of any smooth shape no gap comes near
//! that, while separate interference orders are separated by gaps of tens of nm against widths
//! of a few nm. Groups smaller than `m` join the neighbour across the smaller gap. A mode's
//! weight is its fraction of the cold-chain draws (with a Monte Carlo error from the
//! autocorrelation of the per-step fraction); its median and 68 % / 95 % intervals are of the
//! draws inside it.
//!
//! **Extra data.** For each candidate band (default 400–1000 nm every 25 nm, at the data's
//! angles and channels) and each pair of modes (a, b): the model at mode a's medians (per-band
//! parameters at the new band interpolated linearly from a's fitted bands) is the synthetic
//! measurement, with the data's relative noise; mode b's per-band parameters at the new band
//! are refitted to it by LM (the scalars held at b's medians), and the separation is the χ²
//! left, Δχ²(a → b). A pair's separation is the smaller of the two directions; a candidate's
//! score is the smallest separation over the pairs of modes. For mirror data the same is done
//! for extra angles (at the data's bands, both modes at their own fitted per-band values, no
//! refit). A score ≫ 10 means the added measurement alone would tell the modes apart.

use crate::fit::{problem, roles};
use crate::problem::{FitProblem, Objective, Observation, Role};
use crate::sample::{
    run_tempered, RunSetup, SampleError, SampleSpec, SavedTemperedRun, TemperedChainFiles,
};
use crate::solve::lm::{self, LmSettings, MultiStartSettings};
use crate::solve::mcmc::diagnostics::{integrated_time, quantile};
use crate::solve::mcmc::{
    Ladder, LadderAdaptation, ParallelTempering, Parallelism, TemperedConfig,
};
use cuticle_models::model::{Geometry, Model};
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

/// Initial walkers of a tempered run, per rung of `betas`: around the optimum `x_hat` with the
/// LM standard errors `se` widened by 1/√β, uniform in the box `[lo, hi]` where that spread
/// reaches a quarter of the box (and on the β = 0 rung). A point `valid` refuses (a
/// cross-parameter limit inside the box) is drawn again, up to 1000 times; then `x_hat`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn tempered_start(
    betas: &[f64],
    walkers: usize,
    x_hat: &[f64],
    se: &[f64],
    lo: &[f64],
    hi: &[f64],
    rng: &mut rand::rngs::StdRng,
    valid: impl Fn(&[f64]) -> bool,
) -> Vec<Vec<Vec<f64>>> {
    let dim = x_hat.len();
    betas
        .iter()
        .map(|&beta| {
            (0..walkers)
                .map(|_| {
                    for _ in 0..1000 {
                        let x: Vec<f64> = (0..dim)
                            .map(|j| {
                                let w = hi[j] - lo[j];
                                let spread = if beta > 0.0 {
                                    se[j] / beta.sqrt()
                                } else {
                                    f64::INFINITY
                                };
                                if spread >= 0.25 * w {
                                    lo[j] + w * rand::Rng::random::<f64>(rng)
                                } else {
                                    let z: f64 = StandardNormal.sample(rng);
                                    (x_hat[j] + spread * z)
                                        .clamp(lo[j] + 1e-9 * w, hi[j] - 1e-9 * w)
                                }
                            })
                            .collect();
                        if valid(&x) {
                            return x;
                        }
                    }
                    x_hat.to_vec()
                })
                .collect()
        })
        .collect()
}
use serde::Serialize;
use std::sync::Arc;

/// Settings of the tempered run and the mode analysis.
#[derive(Clone, Debug)]
pub struct TemperSettings {
    /// The parameter whose modes are reported (default `thickness_nm`).
    pub param: String,
    /// Rungs with a finite temperature (geometric from 1 to `t_max`); a β = 0 rung (the prior)
    /// is added.
    pub temps: usize,
    /// Hottest finite temperature.
    pub t_max: f64,
    /// Smallest mode kept, as a fraction of the draws.
    pub min_weight: f64,
    /// Latin-hypercube starts of the LM multistart.
    pub starts: usize,
    /// Candidate extra bands (nm).
    pub extra_bands: Vec<f64>,
    /// Candidate extra angles (deg; mirror data only).
    pub extra_angles_deg: Vec<f64>,
}

impl Default for TemperSettings {
    fn default() -> Self {
        Self {
            param: "thickness_nm".into(),
            temps: 8,
            t_max: 100.0,
            min_weight: 0.01,
            starts: 16,
            extra_bands: (0..=24).map(|i| 400.0 + 25.0 * i as f64).collect(),
            extra_angles_deg: (0..=17).map(|i| 5.0 * i as f64).collect(),
        }
    }
}

/// One mode of the parameter's posterior.
#[derive(Clone, Debug, Serialize)]
pub struct Mode {
    /// Fraction of the cold-chain draws in it.
    pub weight: f64,
    /// Monte Carlo standard error of the weight.
    pub weight_mcse: f64,
    /// Draws in it.
    pub n_draws: usize,
    /// Median of the parameter in it.
    pub median: f64,
    /// 2.5 % quantile.
    pub q025: f64,
    /// 16 % quantile.
    pub q16: f64,
    /// 84 % quantile.
    pub q84: f64,
    /// 97.5 % quantile.
    pub q975: f64,
    /// Smallest and largest draw in it.
    pub range: (f64, f64),
    /// Median of every free parameter over the draws in it (in the objective's order).
    pub medians: Vec<f64>,
    /// χ² at those medians.
    pub chi2_at_medians: f64,
    /// LM started at the medians: the local optimum's value of the parameter and its χ².
    pub lm_value: Option<f64>,
    /// χ² of that optimum.
    pub lm_chi2: Option<f64>,
}

/// What LM found, against the modes.
#[derive(Clone, Debug, Serialize)]
pub struct LmAgainstModes {
    /// LM from the set-up's start: the parameter's value.
    pub single_start_value: f64,
    /// Its χ².
    pub single_start_chi2: f64,
    /// Its standard error (if LM gave one).
    pub single_start_stderr: Option<f64>,
    /// The mode it landed in (index into `modes`; None: in none of them).
    pub single_start_mode: Option<usize>,
    /// Multistart: starts made.
    pub multistart_starts: usize,
    /// Multistart: how many converged starts ended in each mode (same order as `modes`).
    pub multistart_hits: Vec<usize>,
    /// Multistart: converged starts that ended in none of the modes.
    pub multistart_elsewhere: usize,
}

/// How well one candidate extra measurement separates the modes.
#[derive(Clone, Debug, Serialize)]
pub struct ExtraData {
    /// `band` (value in nm) or `angle` (value in degrees).
    pub kind: &'static str,
    /// Band (nm) or angle (deg).
    pub value: f64,
    /// Smallest separation Δχ² over the pairs of modes (the score).
    pub min_delta_chi2: f64,
    /// Separation of the two heaviest modes.
    pub top_pair_delta_chi2: f64,
    /// Observations the candidate adds.
    pub n_added: usize,
}

/// The report of a tempered run.
#[derive(Clone, Debug, Serialize)]
pub struct ModesReport {
    /// Model id.
    pub model: String,
    /// The parameter analysed.
    pub param: String,
    /// Free parameter names.
    pub names: Vec<String>,
    /// Posterior medians of every free parameter (all modes pooled).
    pub pooled_medians: Vec<f64>,
    /// The modes, heaviest first.
    pub modes: Vec<Mode>,
    /// LM from one start and from many, against the modes.
    pub lm: LmAgainstModes,
    /// Candidate extra bands, best first.
    pub extra_bands: Vec<ExtraData>,
    /// Candidate extra angles, best first (mirror data only).
    pub extra_angles: Vec<ExtraData>,
    /// Walkers per temperature.
    pub walkers: usize,
    /// The ladder (β) at the end of the run.
    pub betas: Vec<f64>,
    /// Swap acceptance per adjacent pair after burn-in.
    pub swap_acceptance: Vec<f64>,
    /// Steps made.
    pub steps: u64,
    /// Burn-in discarded (ladder adaptation stops there).
    pub burn: u64,
    /// Log-posterior evaluations (all temperatures).
    pub evaluations: u64,
    /// Warnings.
    pub warnings: Vec<String>,
    /// Wall time (s).
    pub seconds: f64,
    /// The saved run's step count when this run resumed one.
    pub resumed_from: Option<u64>,
    /// Files written (with a chain folder).
    pub files: Vec<String>,
}

/// Split `values` into modes (see the module docs): index sets, in increasing value order.
/// `min_weight` is the smallest mode as a fraction of the draws (at least 5 draws).
pub fn find_modes(values: &[f64], min_weight: f64) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..values.len())
        .filter(|&i| values[i].is_finite())
        .collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let n = order.len();
    let m = ((min_weight.clamp(0.0, 0.5) * n as f64).ceil() as usize).max(5);
    if n < 2 * m {
        return if n == 0 { Vec::new() } else { vec![order] };
    }
    let s: Vec<f64> = order.iter().map(|&i| values[i]).collect();
    // Cut between s[i−1] and s[i] when the gap beats the spread of m draws on each side.
    let mut cuts: Vec<usize> = Vec::new();
    for i in m..=n - m {
        let gap = s[i] - s[i - 1];
        let left = s[i - 1] - s[i - m];
        let right = s[i + m - 1] - s[i];
        if gap > 0.0 && gap > left.max(right) {
            cuts.push(i);
        }
    }
    let mut groups: Vec<(usize, usize)> = Vec::new();
    let mut a = 0;
    for &c in &cuts {
        groups.push((a, c));
        a = c;
    }
    groups.push((a, n));
    // Small groups join the neighbour across the smaller gap.
    while groups.len() > 1 {
        let Some(k) = groups.iter().position(|g| g.1 - g.0 < m) else {
            break;
        };
        let gap_left = (k > 0).then(|| s[groups[k].0] - s[groups[k].0 - 1]);
        let gap_right = (k + 1 < groups.len()).then(|| s[groups[k].1] - s[groups[k].1 - 1]);
        let into_left = match (gap_left, gap_right) {
            (Some(l), Some(r)) => l <= r,
            (Some(_), None) => true,
            _ => false,
        };
        if into_left {
            groups[k - 1].1 = groups[k].1;
        } else {
            groups[k + 1].0 = groups[k].0;
        }
        groups.remove(k);
    }
    groups.iter().map(|&(a, b)| order[a..b].to_vec()).collect()
}

/// The mode containing `v`: inside a mode's draw range, else the nearest within 3 of its
/// half-widths (q84 − q16)/2 (at least 1e-9 of the value); None otherwise.
pub fn mode_of(modes: &[Mode], v: f64) -> Option<usize> {
    let mut best: Option<(usize, f64)> = None;
    for (k, m) in modes.iter().enumerate() {
        let d = if v < m.range.0 {
            m.range.0 - v
        } else if v > m.range.1 {
            v - m.range.1
        } else {
            0.0
        };
        let hw = (0.5 * (m.q84 - m.q16)).max(1e-9 * v.abs().max(1.0));
        let z = d / hw;
        if z <= 3.0 && best.is_none_or(|b| z < b.1) {
            best = Some((k, z));
        }
    }
    best.map(|b| b.0)
}

fn setting(field: &'static str, value: impl ToString, reason: String) -> SampleError {
    SampleError::Setting {
        field,
        value: value.to_string(),
        reason,
    }
}

/// Sample the posterior of `model` given `obs` by parallel tempering and report the modes of
/// `ts.param` (see the module docs). Uses `spec.fit`, `spec.priors`, `spec.walkers`,
/// `spec.max_steps` (steps in all), `spec.burn` (default a third of the steps; the ladder
/// adapts until then) and `spec.seed`. With `spec.chain_dir` the run is written there as it
/// goes (the tempered layout of [`crate::sample`]: `chain.csv`, `rungs.csv`, `state.json`,
/// and `summary.json` at the end); with `spec.resume` the run saved there continues to
/// `spec.max_steps` steps in all, bit for bit as if never stopped. A resume keeps the saved
/// run's walkers and burn-in unless they are given, and refuses any difference in the model,
/// free set, data, priors, bounds, temperatures, walkers, seed or burn-in.
///
/// # Errors
/// Set-up errors (names, priors, settings; the parameter not free); sampler refusals; chain
/// folder refusals (an earlier run without resume, a saved run that does not match, a plain
/// run's folder, no saved state).
pub fn sample_tempered(
    model: Arc<dyn Model>,
    obs: Vec<Observation>,
    spec: &SampleSpec,
    ts: &TemperSettings,
) -> Result<ModesReport, SampleError> {
    let t0 = std::time::Instant::now();
    if spec.residual_correlation != crate::sample::ResidualCorrelation::White {
        return Err(setting(
            "residual-correlation",
            "ar1",
            "the tempered run uses the σ as given; sample without tempering for ar1".into(),
        ));
    }
    let mut obj = Objective::new(problem(model.clone(), obs.clone(), &spec.fit)?);
    for (name, prior) in &spec.priors {
        obj = obj.with_prior(name, *prior)?;
    }
    let dim = obj.dim();
    let names: Vec<String> = obj.names().to_vec();
    let k = names.iter().position(|n| *n == ts.param).ok_or_else(|| {
        setting(
            "modes-param",
            &ts.param,
            format!(
                "not a free scalar parameter of this set-up (free: {}); add it with --free",
                names.join(", ")
            ),
        )
    })?;
    if ts.temps < 2 || !(ts.t_max.is_finite() && ts.t_max > 1.0) {
        return Err(setting(
            "temps",
            ts.temps,
            format!(
                "need ≥ 2 finite temperatures and t_max > 1 (got t_max = {})",
                ts.t_max
            ),
        ));
    }
    if !(ts.min_weight > 0.0 && ts.min_weight < 0.5) {
        return Err(setting(
            "min-weight",
            ts.min_weight,
            "give a fraction in (0, 0.5), e.g. 0.01".into(),
        ));
    }
    let steps = spec.max_steps;
    let saved = match (&spec.chain_dir, spec.resume) {
        (Some(dir), true) => Some(SavedTemperedRun::read(dir)?),
        (None, true) => {
            return Err(setting(
                "resume",
                "true",
                "resuming needs the --chains folder of the earlier run".into(),
            ))
        }
        _ => None,
    };
    // A resume keeps the saved burn-in (and walkers) unless they are given.
    let saved_num = |field: &str| -> Option<u64> {
        saved
            .as_ref()
            .and_then(|r| r.setup_value(field))
            .and_then(|v| v.parse().ok())
    };
    let burn = spec.burn.or_else(|| saved_num("burn")).unwrap_or(steps / 3);
    if let Some(r) = &saved {
        if r.step() > steps {
            return Err(setting(
                "tempering-steps",
                steps,
                format!(
                    "the saved run has made {} steps already; give at least that many (the total, not the steps to add)",
                    r.step()
                ),
            ));
        }
    }
    if steps < 100 || burn + 50 > steps {
        return Err(setting(
            "steps",
            steps,
            format!("give at least 100 steps and keep ≥ 50 after the burn-in ({burn})"),
        ));
    }
    let nw = spec
        .walkers
        .or_else(|| saved_num("walkers").map(|w| w as usize))
        .unwrap_or((4 * dim).max(16));
    let nw = nw + nw % 2;
    if nw < 2 * dim {
        return Err(setting(
            "walkers",
            nw,
            format!("need at least 2·dim = {} walkers", 2 * dim),
        ));
    }
    // LM from the set-up's start: the single-start answer, and the walkers' centre.
    let mode_fit = obj.fit(None, &LmSettings::default())?;
    let x_hat = mode_fit.report.x.clone();
    let se: Vec<f64> = mode_fit
        .report
        .params
        .iter()
        .map(|p| p.stderr.unwrap_or(f64::INFINITY))
        .collect();
    let (lo, hi) = (obj.lower().to_vec(), obj.upper().to_vec());
    let ladder = Ladder::geometric(ts.temps, ts.t_max, true)?;
    let cfg = TemperedConfig::default()
        .with_parallelism(Parallelism::Auto)
        .with_adaptation(LadderAdaptation {
            lag: 1000.0,
            time: 50.0,
            stop_after: burn,
        });
    let run_setup = tempered_setup(model.as_ref(), &obj, &obs, spec, ts, nw, burn);
    let (mut pt, mut files, resumed_from) = match saved {
        Some(r) => {
            let from = r.step();
            let (files, ckpt) = r.resume(&names, &run_setup, &cfg)?;
            let pt = ParallelTempering::from_checkpoint(&obj, ckpt)?;
            (pt, Some(files), Some(from))
        }
        None => {
            let mut rng = rand::rngs::StdRng::seed_from_u64(spec.seed ^ 0x7465_6d70_6572_0001);
            let initial =
                tempered_start(ladder.betas(), nw, &x_hat, &se, &lo, &hi, &mut rng, |x| {
                    obj.log_likelihood(x).is_finite()
                });
            let pt = ParallelTempering::new(&obj, cfg, ladder, &initial, spec.seed)?;
            let files = match &spec.chain_dir {
                Some(dir) => Some(TemperedChainFiles::create(dir, &names, nw, &run_setup)?),
                None => None,
            };
            (pt, files, None)
        }
    };
    run_tempered(&mut pt, files.as_mut(), steps)?;
    let draws = pt.cold_chain().chain(burn as usize, 1, false)?;
    let (n_rows, n_cols) = (draws.n_rows(), draws.n_cols());
    let mut warnings: Vec<String> = pt
        .summary(burn as usize)
        .map(|s| s.warnings.iter().map(|w| w.to_string()).collect())
        .unwrap_or_default();
    let col = draws.column(k);
    let all_cols: Vec<Vec<f64>> = (0..dim).map(|j| draws.column(j)).collect();
    let median_of = |idx: &[usize], j: usize| -> f64 {
        let mut v: Vec<f64> = idx.iter().map(|&i| all_cols[j][i]).collect();
        v.sort_by(f64::total_cmp);
        quantile(&v, 0.5)
    };
    let groups = find_modes(&col, ts.min_weight);
    let total = col.len().max(1) as f64;
    let prob = obj.problem();
    let chi2_at = |x: &[f64]| obj.chi2(x).unwrap_or(f64::NAN);
    let mut modes: Vec<Mode> = groups
        .iter()
        .map(|idx| {
            let mut v: Vec<f64> = idx.iter().map(|&i| col[i]).collect();
            v.sort_by(f64::total_cmp);
            let medians: Vec<f64> = (0..dim).map(|j| median_of(idx, j)).collect();
            // The weight's Monte Carlo error: the per-step fraction of walkers in the mode.
            let mut in_mode = vec![false; col.len()];
            for &i in idx {
                in_mode[i] = true;
            }
            // `column` is step-major (row = step, walkers within).
            let series: Vec<f64> = (0..n_rows)
                .map(|r| {
                    (0..n_cols).filter(|&c| in_mode[r * n_cols + c]).count() as f64 / n_cols as f64
                })
                .collect();
            let w = idx.len() as f64 / total;
            let tau = integrated_time(&series, 5.0, 50.0).max().max(1.0);
            let var = series.iter().map(|f| (f - w).powi(2)).sum::<f64>() / n_rows.max(1) as f64;
            Mode {
                weight: w,
                weight_mcse: (var * tau / n_rows.max(1) as f64).sqrt(),
                n_draws: idx.len(),
                median: quantile(&v, 0.5),
                q025: quantile(&v, 0.025),
                q16: quantile(&v, 0.16),
                q84: quantile(&v, 0.84),
                q975: quantile(&v, 0.975),
                range: (v[0], v[v.len() - 1]),
                chi2_at_medians: chi2_at(&medians),
                medians,
                lm_value: None,
                lm_chi2: None,
            }
        })
        .collect();
    modes.sort_by(|a, b| b.weight.total_cmp(&a.weight));
    let lms = LmSettings::default();
    for m in &mut modes {
        if let Ok(f) = obj.fit(Some(&m.medians), &lms) {
            m.lm_value = Some(f.report.x[k]);
            m.lm_chi2 = Some(f.chi2);
        }
    }
    let single_value = x_hat[k];
    let single_mode = mode_of(&modes, single_value);
    let bounds = obj.lm_bounds(0.0);
    let ms = MultiStartSettings::default()
        .with_n_starts(ts.starts.max(1))
        .and_then(|s| s.with_seed(spec.seed))
        .map_err(|e| setting("starts", ts.starts, e.to_string()))?;
    let mut hits = vec![0usize; modes.len()];
    let mut elsewhere = 0usize;
    match lm::multi_start(&obj, &bounds, &lms, &ms) {
        Ok(r) => {
            for run in r.runs.iter().filter(|r| r.termination.is_success()) {
                match mode_of(&modes, run.x[k]) {
                    Some(i) => hits[i] += 1,
                    None => elsewhere += 1,
                }
            }
        }
        Err(e) => warnings.push(format!("LM multistart could not run: {e}")),
    }
    let lm_rep = LmAgainstModes {
        single_start_value: single_value,
        single_start_chi2: mode_fit.chi2,
        single_start_stderr: mode_fit.report.params[k].stderr,
        single_start_mode: single_mode,
        multistart_starts: ts.starts.max(1),
        multistart_hits: hits.clone(),
        multistart_elsewhere: elsewhere,
    };
    let mut extra_bands = Vec::new();
    let mut extra_angles = Vec::new();
    if modes.len() >= 2 {
        let where_lm = match single_mode {
            Some(i) => format!(
                "LM from one start landed in mode {} ({} = {:.4}{}, weight {:.3})",
                i + 1,
                ts.param,
                single_value,
                lm_rep
                    .single_start_stderr
                    .map(|s| format!(" ± {s:.3}"))
                    .unwrap_or_default(),
                modes[i].weight
            ),
            None => format!(
                "LM from one start ended at {} = {single_value:.4}, in none of the modes",
                ts.param
            ),
        };
        let found: Vec<String> = hits
            .iter()
            .enumerate()
            .filter(|(_, &h)| h > 0)
            .map(|(i, h)| format!("mode {} ×{h}", i + 1))
            .collect();
        warnings.push(format!(
            "the posterior of `{}` has {} modes ({}); {where_lm}: its error bar covers that mode only. \
             LM multistart ({} starts) reached {}. Report every mode, or add the data ranked below.",
            ts.param,
            modes.len(),
            modes
                .iter()
                .enumerate()
                .map(|(i, m)| format!("{}: {:.4} at weight {:.3}", i + 1, m.median, m.weight))
                .collect::<Vec<_>>()
                .join("; "),
            ts.starts.max(1),
            if found.is_empty() {
                "none of them".to_string()
            } else {
                found.join(", ")
            }
        ));
        let spec_roles = roles(model.as_ref(), &spec.fit)?;
        let ctx = ExtraCtx::new(prob, &spec_roles, &names);
        let sig: Vec<&Mode> = modes.iter().filter(|m| m.weight >= ts.min_weight).collect();
        let meds: Vec<&[f64]> = sig.iter().map(|m| m.medians.as_slice()).collect();
        for &b in &ts.extra_bands {
            if let Some(e) = ctx.band_score(&meds, b) {
                extra_bands.push(e);
            }
        }
        if ctx.mirror {
            for &a in &ts.extra_angles_deg {
                if let Some(e) = ctx.angle_score(&meds, a) {
                    extra_angles.push(e);
                }
            }
        }
        let by_score = |a: &ExtraData, b: &ExtraData| b.min_delta_chi2.total_cmp(&a.min_delta_chi2);
        extra_bands.sort_by(by_score);
        extra_angles.sort_by(by_score);
    }
    let pooled: Vec<f64> = (0..dim)
        .map(|j| {
            let mut v = all_cols[j].clone();
            v.sort_by(f64::total_cmp);
            quantile(&v, 0.5)
        })
        .collect();
    let mut report = ModesReport {
        model: model.id().to_string(),
        param: ts.param.clone(),
        pooled_medians: pooled,
        names,
        modes,
        lm: lm_rep,
        extra_bands,
        extra_angles,
        walkers: nw,
        betas: pt.state().betas().to_vec(),
        swap_acceptance: pt.swap_acceptance(burn as usize),
        steps: pt.state().step(),
        burn,
        evaluations: steps * (nw * pt.state().n_temps()) as u64,
        warnings,
        seconds: t0.elapsed().as_secs_f64(),
        resumed_from,
        files: Vec::new(),
    };
    if let Some(dir) = &spec.chain_dir {
        let sp = dir.join("summary.json");
        report.files = vec![
            dir.join("chain.csv").display().to_string(),
            TemperedChainFiles::rungs_path(dir).display().to_string(),
            dir.join("state.json").display().to_string(),
            sp.display().to_string(),
        ];
        let json = serde_json::to_string_pretty(&report).map_err(|e| SampleError::Chain {
            path: sp.display().to_string(),
            reason: e.to_string(),
        })?;
        crate::data::write_atomic(&sp, json.as_bytes()).map_err(|e| SampleError::Chain {
            path: sp.display().to_string(),
            reason: e.to_string(),
        })?;
    }
    Ok(report)
}

/// What identifies a tempered run in its chain folder (compared on resume): the model, the
/// free parameters, a fingerprint of the observations (every geometry, output, value and σ, bit
/// for bit), the fixed values, the bounds and priors, the ladder (`temps`, `t_max`), walkers,
/// seed and burn-in (the ladder adapts until then).
fn tempered_setup(
    model: &dyn Model,
    obj: &Objective,
    obs: &[Observation],
    spec: &SampleSpec,
    ts: &TemperSettings,
    nw: usize,
    burn: u64,
) -> RunSetup {
    // FNV-1a over the observations' bits.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |v: u64| {
        for b in v.to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for o in obs {
        for v in [
            o.geom.theta_i,
            o.geom.theta_r,
            o.geom.phi,
            o.geom.wavelength_nm,
            o.value,
            o.sigma,
        ] {
            eat(v.to_bits());
        }
        eat(o.output as u64);
    }
    let mut fixed: Vec<String> = spec
        .fit
        .fixed
        .iter()
        .map(|(n, v)| format!("{n}={v:?}"))
        .collect();
    fixed.sort();
    let bounds: Vec<String> = obj
        .names()
        .iter()
        .zip(obj.lower().iter().zip(obj.upper()))
        .map(|(n, (l, u))| format!("{n}={l:?}:{u:?}"))
        .collect();
    let priors: Vec<String> = spec
        .priors
        .iter()
        .map(|(n, p)| format!("{n}={}", serde_json::to_string(p).unwrap_or_default()))
        .collect();
    vec![
        ("model", model.id().to_string()),
        ("free", obj.names().join(",")),
        (
            "dataset",
            format!("{} observations, fingerprint {h:016x}", obs.len()),
        ),
        ("fix", fixed.join(",")),
        ("bounds", bounds.join(",")),
        ("prior", priors.join(",")),
        ("temps", ts.temps.to_string()),
        ("t_max", format!("{:?}", ts.t_max)),
        ("walkers", nw.to_string()),
        ("seed", spec.seed.to_string()),
        ("burn", burn.to_string()),
    ]
}

/// What the extra-data analysis needs from the problem.
struct ExtraCtx<'a> {
    model: &'a Arc<dyn Model>,
    roles: &'a [Role],
    names: &'a [String],
    bands: Vec<f64>,
    /// Distinct (θi, θr, φ) of the data.
    geoms: Vec<(f64, f64, f64)>,
    /// Distinct output indices of the data.
    outputs: Vec<usize>,
    /// Median relative noise σ/|y| and the smallest σ.
    rel: f64,
    sigma_floor: f64,
    /// Every observation has θi = θr and φ = π.
    mirror: bool,
}

impl<'a> ExtraCtx<'a> {
    fn new(prob: &'a FitProblem, roles: &'a [Role], names: &'a [String]) -> Self {
        let obs = prob.observations();
        let mut geoms: Vec<(f64, f64, f64)> = Vec::new();
        let mut outputs: Vec<usize> = Vec::new();
        for o in obs {
            let g = (o.geom.theta_i, o.geom.theta_r, o.geom.phi);
            if !geoms.contains(&g) {
                geoms.push(g);
            }
            if !outputs.contains(&o.output) {
                outputs.push(o.output);
            }
        }
        let mut rels: Vec<f64> = obs
            .iter()
            .filter(|o| o.value.abs() > 0.0)
            .map(|o| o.sigma / o.value.abs())
            .collect();
        rels.sort_by(f64::total_cmp);
        let mirror = obs.iter().all(|o| {
            (o.geom.theta_i - o.geom.theta_r).abs() < 1e-9
                && (o.geom.phi - std::f64::consts::PI).abs() < 1e-9
        });
        Self {
            model: prob.model(),
            roles,
            names,
            bands: prob.bands().to_vec(),
            geoms,
            outputs,
            rel: if rels.is_empty() {
                0.02
            } else {
                quantile(&rels, 0.5)
            },
            sigma_floor: obs.iter().map(|o| o.sigma).fold(f64::INFINITY, f64::min),
            mirror,
        }
    }

    /// Model parameters at free vector `x` for wavelength `wl`: per-band values interpolated
    /// linearly in λ between the fitted bands (held constant beyond them). None with ties.
    fn params_at(&self, x: &[f64], wl: f64) -> Option<Vec<f64>> {
        let specs = self.model.params();
        let mut p = Vec::with_capacity(specs.len());
        for (s, r) in specs.iter().zip(self.roles) {
            p.push(match *r {
                Role::Fixed(v) => v,
                Role::Free(_) => x[self.names.iter().position(|n| n == s.name)?],
                Role::PerBand(_) => {
                    let pre = format!("{}[", s.name);
                    let i0 = self.names.iter().position(|n| n.starts_with(&pre))?;
                    let b = &self.bands;
                    let v = |g: usize| x[i0 + g];
                    if wl <= b[0] {
                        v(0)
                    } else if wl >= b[b.len() - 1] {
                        v(b.len() - 1)
                    } else {
                        let g = b.iter().position(|&w| w >= wl)?;
                        if b[g] == wl {
                            v(g)
                        } else {
                            let t = (wl - b[g - 1]) / (b[g] - b[g - 1]);
                            (1.0 - t) * v(g - 1) + t * v(g)
                        }
                    }
                }
                Role::Tied(_) => return None,
            });
        }
        Some(p)
    }

    fn eval(&self, p: &[f64], geoms: &[Geometry]) -> Option<Vec<f64>> {
        let n_out = self.model.outputs().len();
        let mut out = vec![0.0; geoms.len() * n_out];
        self.model.eval(p, geoms, &mut out).ok()?;
        Some(out)
    }

    /// Δχ²(a → b) at a new band: a's prediction as the measurement, b's per-band parameters
    /// refitted by LM with b's scalars held.
    fn band_sep(&self, a: &[f64], b: &[f64], wl: f64) -> Option<f64> {
        let geoms: Vec<Geometry> = self
            .geoms
            .iter()
            .map(|&(ti, tr, ph)| Geometry {
                theta_i: ti,
                theta_r: tr,
                phi: ph,
                wavelength_nm: wl,
            })
            .collect();
        let pa = self.params_at(a, wl)?;
        let ya = self.eval(&pa, &geoms)?;
        let n_out = self.model.outputs().len();
        let obs: Vec<Observation> = geoms
            .iter()
            .enumerate()
            .flat_map(|(gi, g)| self.outputs.iter().map(move |&k| (gi, *g, k)))
            .map(|(gi, g, k)| {
                let y = ya[gi * n_out + k];
                Observation {
                    geom: g,
                    output: k,
                    value: y,
                    sigma: (self.rel * y.abs()).max(self.sigma_floor),
                }
            })
            .collect();
        let pb = self.params_at(b, wl)?;
        let specs = self.model.params();
        let rb: Vec<Role> = specs
            .iter()
            .zip(self.roles)
            .zip(&pb)
            .map(|((_, r), &v)| match r {
                Role::PerBand(_) => Role::PerBand(v),
                _ => Role::Fixed(v),
            })
            .collect();
        let has_free = rb.iter().any(|r| matches!(r, Role::PerBand(_)));
        let chi2 = |r: &[f64]| r.iter().map(|v| v * v).sum::<f64>();
        if !has_free {
            let yb = self.eval(&pb, &geoms)?;
            let r: Vec<f64> = obs
                .iter()
                .enumerate()
                .map(|(i, o)| {
                    let gi = i / self.outputs.len();
                    (yb[gi * n_out + o.output] - o.value) / o.sigma
                })
                .collect();
            return Some(chi2(&r));
        }
        let prob = FitProblem::new(self.model.clone(), obs, rb).ok()?;
        let bounds = lm::Bounds::new(prob.lower().to_vec(), prob.upper().to_vec());
        let rep = lm::solve(&prob, prob.start(), &bounds, &LmSettings::default()).ok()?;
        Some(rep.chi2)
    }

    fn band_score(&self, modes: &[&[f64]], wl: f64) -> Option<ExtraData> {
        let mut min = f64::INFINITY;
        let mut top = f64::NAN;
        for i in 0..modes.len() {
            for j in i + 1..modes.len() {
                let ab = self.band_sep(modes[i], modes[j], wl)?;
                let ba = self.band_sep(modes[j], modes[i], wl)?;
                let s = ab.min(ba);
                if i == 0 && j == 1 {
                    top = s;
                }
                min = min.min(s);
            }
        }
        Some(ExtraData {
            kind: "band",
            value: wl,
            min_delta_chi2: min,
            top_pair_delta_chi2: top,
            n_added: self.geoms.len() * self.outputs.len(),
        })
    }

    /// Δχ² between two modes at one extra mirror angle, over the data's bands.
    fn angle_score(&self, modes: &[&[f64]], deg: f64) -> Option<ExtraData> {
        let t = deg.to_radians();
        if self
            .geoms
            .iter()
            .any(|g| (g.0 - t).abs() < 0.5f64.to_radians())
        {
            return None;
        }
        let sep = |a: &[f64], b: &[f64]| -> Option<f64> {
            let mut s = 0.0;
            for &wl in &self.bands {
                let g = [Geometry::from_deg(deg, deg, 180.0, wl)];
                let ya = self.eval(&self.params_at(a, wl)?, &g)?;
                let yb = self.eval(&self.params_at(b, wl)?, &g)?;
                for &k in &self.outputs {
                    let sd = (self.rel * ya[k].abs()).max(self.sigma_floor);
                    s += ((ya[k] - yb[k]) / sd).powi(2);
                }
            }
            Some(s)
        };
        let mut min = f64::INFINITY;
        let mut top = f64::NAN;
        for i in 0..modes.len() {
            for j in i + 1..modes.len() {
                let s = sep(modes[i], modes[j])?;
                if i == 0 && j == 1 {
                    top = s;
                }
                min = min.min(s);
            }
        }
        Some(ExtraData {
            kind: "angle",
            value: deg,
            min_delta_chi2: min,
            top_pair_delta_chi2: top,
            n_added: self.bands.len() * self.outputs.len(),
        })
    }
}

impl ModesReport {
    /// The report for a person.
    pub fn text(&self) -> String {
        let mut s = format!(
            "tempered posterior of `{}`: {} temperatures × {} walkers × {} steps (burn-in {}), {} evaluations, {:.2} s\n",
            self.model,
            self.betas.len(),
            self.walkers,
            self.steps,
            self.burn,
            self.evaluations,
            self.seconds
        );
        if let Some(r) = self.resumed_from {
            s.push_str(&format!("resumed after step {r} of the saved run\n"));
        }
        s.push_str(&format!(
            "swap acceptance (cold → hot): {}\n",
            self.swap_acceptance
                .iter()
                .map(|a| format!("{a:.2}"))
                .collect::<Vec<_>>()
                .join(" ")
        ));
        s.push_str(&format!("\nmodes of `{}`:\n", self.param));
        s.push_str(&format!(
            "{:>4} {:>8} {:>8} {:>14} {:>32} {:>32} {:>12} {:>14}\n",
            "mode",
            "weight",
            "± mcse",
            "median",
            "68 % interval",
            "95 % interval",
            "chi2",
            "LM optimum"
        ));
        for (i, m) in self.modes.iter().enumerate() {
            s.push_str(&format!(
                "{:>4} {:>8.4} {:>8.4} {:>14.6} {:>32} {:>32} {:>12.3} {:>14}\n",
                i + 1,
                m.weight,
                m.weight_mcse,
                m.median,
                format!("[{:.6}, {:.6}]", m.q16, m.q84),
                format!("[{:.6}, {:.6}]", m.q025, m.q975),
                m.lm_chi2.unwrap_or(m.chi2_at_medians),
                m.lm_value
                    .map(|v| format!("{v:.4}"))
                    .unwrap_or_else(|| "-".into())
            ));
        }
        s.push_str(&format!(
            "\nLM from one start: {} = {:.6}{} (chi2 {:.3}) -> {}\n",
            self.param,
            self.lm.single_start_value,
            self.lm
                .single_start_stderr
                .map(|v| format!(" ± {v:.4}"))
                .unwrap_or_default(),
            self.lm.single_start_chi2,
            self.lm
                .single_start_mode
                .map(|i| format!("mode {}", i + 1))
                .unwrap_or_else(|| "no mode".into())
        ));
        s.push_str(&format!(
            "LM multistart ({} Latin-hypercube starts): {}{}\n",
            self.lm.multistart_starts,
            self.lm
                .multistart_hits
                .iter()
                .enumerate()
                .map(|(i, h)| format!("mode {} ×{h}", i + 1))
                .collect::<Vec<_>>()
                .join(", "),
            if self.lm.multistart_elsewhere > 0 {
                format!(", elsewhere ×{}", self.lm.multistart_elsewhere)
            } else {
                String::new()
            }
        ));
        let table = |title: &str, unit: &str, rows: &[ExtraData], s: &mut String| {
            if rows.is_empty() {
                return;
            }
            s.push_str(&format!(
                "\n{title} that would separate the modes (Δχ² of the closest pair; ≫ 10 removes the ambiguity), best first:\n"
            ));
            s.push_str(&format!(
                "{:>10} {:>14} {:>16} {:>8}\n",
                unit, "min Δχ²", "modes 1-2 Δχ²", "added"
            ));
            for e in rows.iter().take(8) {
                s.push_str(&format!(
                    "{:>10.1} {:>14.2} {:>16.2} {:>8}\n",
                    e.value, e.min_delta_chi2, e.top_pair_delta_chi2, e.n_added
                ));
            }
        };
        table("extra bands", "band nm", &self.extra_bands, &mut s);
        table(
            "extra mirror angles",
            "angle deg",
            &self.extra_angles,
            &mut s,
        );
        for w in &self.warnings {
            s.push_str(&format!("warning: {w}\n"));
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recovery::{diffuse_c, simulate_leaf, SPECIES};
    use crate::registry::Registry;

    #[test]
    fn modes_split_separated_groups_and_keep_one_gaussian_whole() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut v: Vec<f64> = (0..6000)
            .map(|_| {
                400.0
                    + 5.0 * {
                        let z: f64 = StandardNormal.sample(&mut rng);
                        z
                    }
            })
            .collect();
        assert_eq!(find_modes(&v, 0.01).len(), 1);
        v.extend((0..3000).map(|_| {
            630.0
                + 4.0 * {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    z
                }
        }));
        v.extend((0..1000).map(|_| {
            170.0
                + 8.0 * {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    z
                }
        }));
        let m = find_modes(&v, 0.01);
        assert_eq!(m.len(), 3);
        let w: Vec<usize> = m.iter().map(Vec::len).collect();
        assert_eq!(w, vec![1000, 6000, 3000]);
        // A few stray draws do not make a mode.
        v.extend([900.0, 901.0, 950.0]);
        assert_eq!(find_modes(&v, 0.01).len(), 3);
        assert!(find_modes(&[], 0.01).is_empty());
    }

    /// One band at 550 nm with 5 % noise: d ∈ [0, 1000] nm is multimodal (SPEC §7).
    fn one_band_setup(bands: &[f64], seed: u64) -> (Arc<dyn Model>, Vec<Observation>, SampleSpec) {
        let reg = Registry::builtin().unwrap();
        let mirror = reg.get("leaf_mirror").unwrap();
        let c = diffuse_c(&reg, bands).unwrap();
        let (_, obs, mut fs) = simulate_leaf(&mirror, &c, &SPECIES[0], bands, 0.05, seed).unwrap();
        fs.fixed.retain(|(n, _)| n != "thickness_nm");
        fs.free.push("thickness_nm".into());
        fs.start.push(("thickness_nm".into(), 300.0));
        fs.bounds.push(("thickness_nm".into(), 0.0, 1000.0));
        let spec = SampleSpec {
            fit: fs,
            max_steps: 2400,
            burn: Some(800),
            seed: 11,
            ..SampleSpec::default()
        };
        (mirror, obs, spec)
    }

    #[test]
    fn tempered_sampler_finds_thickness_modes_and_the_top_extra_band_removes_them() {
        let truth = SPECIES[0].thickness_nm;
        let (m, obs, spec) = one_band_setup(&[550.0], 5);
        let spec = SampleSpec {
            max_steps: 1000,
            burn: Some(350),
            ..spec
        };
        let r = sample_tempered(m.clone(), obs, &spec, &TemperSettings::default()).unwrap();
        println!("{}", r.text());
        assert!(r.modes.len() >= 2, "{}", r.text());
        let wsum: f64 = r.modes.iter().map(|m| m.weight).sum();
        assert!((wsum - 1.0).abs() < 1e-12);
        let hit = r
            .modes
            .iter()
            .position(|m| m.q025 <= truth && truth <= m.q975)
            .expect("the truth is in one mode");
        assert!(r.modes[hit].weight > 0.2, "{}", r.text());
        assert!(r.warnings.iter().any(|w| w.contains("modes")));
        assert!(r.lm.multistart_hits.iter().filter(|&&h| h > 0).count() >= 2);
        let best = &r.extra_bands[0];
        assert!(best.min_delta_chi2 > 10.0, "{best:?}");
        // The same leaf measured at the top-ranked band too: one mode, at the truth.
        let (m2, obs2, spec2) = one_band_setup(&[550.0, best.value], 5);
        let spec2 = SampleSpec {
            max_steps: 1000,
            burn: Some(350),
            ..spec2
        };
        let r2 = sample_tempered(m2, obs2, &spec2, &TemperSettings::default()).unwrap();
        println!("{}", r2.text());
        assert_eq!(r2.modes.len(), 1, "{}", r2.text());
        assert!(
            r2.modes[0].q025 <= truth && truth <= r2.modes[0].q975,
            "{}",
            r2.text()
        );
        assert!(!r2.warnings.iter().any(|w| w.contains("modes (")));
    }

    #[test]
    fn tempered_run_is_reproducible_and_refuses_a_fixed_parameter() {
        let (m, obs, spec) = one_band_setup(&[550.0], 5);
        let spec = SampleSpec {
            max_steps: 200,
            burn: Some(100),
            ..spec
        };
        let ts = TemperSettings {
            starts: 2,
            extra_bands: vec![900.0],
            extra_angles_deg: vec![75.0],
            ..TemperSettings::default()
        };
        let a = sample_tempered(m.clone(), obs.clone(), &spec, &ts).unwrap();
        let b = sample_tempered(m.clone(), obs.clone(), &spec, &ts).unwrap();
        assert_eq!(
            serde_json::to_string(&a.modes).unwrap(),
            serde_json::to_string(&b.modes).unwrap()
        );
        let bad = TemperSettings {
            param: "n_w".into(),
            ..ts
        };
        let e = sample_tempered(m, obs, &spec, &bad)
            .unwrap_err()
            .to_string();
        assert!(e.contains("n_w") && e.contains("--free"), "{e}");
    }

    fn tmp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!(
            "cuticle-modes-chains-{}-{name}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    fn folder_bytes(dir: &std::path::Path) -> Vec<Vec<u8>> {
        ["chain.csv", "rungs.csv", "state.json"]
            .iter()
            .map(|f| std::fs::read(dir.join(f)).unwrap())
            .collect()
    }

    #[test]
    fn tempered_run_continued_from_its_folder_equals_the_uninterrupted_run_and_refuses_a_different_one(
    ) {
        let (m, obs, spec) = one_band_setup(&[550.0], 5);
        let ts = TemperSettings {
            temps: 4,
            starts: 2,
            extra_bands: vec![900.0],
            extra_angles_deg: vec![75.0],
            ..TemperSettings::default()
        };
        let (da, db) = (tmp("a"), tmp("b"));
        let run = |dir: &std::path::Path, steps: u64, resume: bool| {
            let spec = SampleSpec {
                max_steps: steps,
                burn: Some(100),
                walkers: Some(12),
                chain_dir: Some(dir.to_path_buf()),
                resume,
                ..spec.clone()
            };
            sample_tempered(m.clone(), obs.clone(), &spec, &ts)
        };
        let a = run(&da, 260, false).unwrap();
        assert_eq!(a.steps, 260);
        assert_eq!(a.resumed_from, None);
        assert_eq!(a.files.len(), 4);
        let summary: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(da.join("summary.json")).unwrap())
                .unwrap();
        assert_eq!(summary["steps"], 260);
        // 160 steps, then continued to 260: the same run.
        let first = run(&db, 160, false).unwrap();
        assert_eq!(first.steps, 160);
        let b = run(&db, 260, true).unwrap();
        assert_eq!(b.resumed_from, Some(160));
        assert_eq!(folder_bytes(&da), folder_bytes(&db));
        let j = |r: &ModesReport| {
            serde_json::to_string(&(
                &r.modes,
                &r.betas,
                &r.swap_acceptance,
                &r.pooled_medians,
                &r.warnings,
            ))
            .unwrap()
        };
        assert_eq!(j(&a), j(&b));
        let before = folder_bytes(&da);
        // Refusals, each naming the field and the fix; none touches the folder.
        let e = run(&da, 300, false).unwrap_err().to_string();
        assert!(e.contains("earlier run") && e.contains("--resume"), "{e}");
        let e = run(&da, 200, true).unwrap_err().to_string();
        assert!(
            e.starts_with("tempering-steps = 200") && e.contains("260"),
            "{e}"
        );
        let other_seed = SampleSpec {
            max_steps: 300,
            burn: Some(100),
            walkers: Some(12),
            seed: 12,
            chain_dir: Some(da.clone()),
            resume: true,
            ..spec.clone()
        };
        let e = sample_tempered(m.clone(), obs.clone(), &other_seed, &ts)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("seed = 12") && e.contains("`11`"), "{e}");
        let more_temps = TemperSettings {
            temps: 5,
            ..ts.clone()
        };
        let same = SampleSpec {
            max_steps: 300,
            burn: None,
            walkers: None,
            chain_dir: Some(da.clone()),
            resume: true,
            ..spec.clone()
        };
        let e = sample_tempered(m.clone(), obs.clone(), &same, &more_temps)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("temps = 5") && e.contains("`4`"), "{e}");
        let mut other_obs = obs.clone();
        other_obs[0].value *= 1.0 + 1e-12;
        let e = sample_tempered(m.clone(), other_obs, &same, &ts)
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("dataset = ") && e.contains("fingerprint"),
            "{e}"
        );
        let e = sample_tempered(
            m.clone(),
            obs.clone(),
            &SampleSpec {
                burn: Some(120),
                ..same.clone()
            },
            &ts,
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("burn = 120") && e.contains("`100`"), "{e}");
        assert_eq!(folder_bytes(&da), before);
        // Walkers and burn-in come from the saved run when not given: this continues it.
        let c = sample_tempered(m.clone(), obs.clone(), &same, &ts).unwrap();
        assert_eq!((c.steps, c.walkers, c.burn), (300, 12, 100));
        // Nothing saved: refused, naming the fix.
        let e = sample_tempered(
            m,
            obs,
            &SampleSpec {
                chain_dir: Some(tmp("none")),
                ..same
            },
            &ts,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("no saved run"), "{e}");
        let _ = std::fs::remove_dir_all(&da);
        let _ = std::fs::remove_dir_all(&db);
    }
}
