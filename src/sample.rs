//! Posterior sampling of a registered model against observations (the `cuticle sample` job):
//! the same parameter set-up as [`crate::fit`], priors, the posterior mode by LM as the start,
//! the affine-invariant ensemble sampler ([`crate::solve::mcmc`]), and a report of medians,
//! 68 % / 95 % credible intervals and convergence diagnostics.
//!
//! # Chains on disk
//! With a chain folder the run writes, as it goes:
//! - `chain.csv` — append-only, one row per stored step and walker
//!   (`step,walker,<parameters…>,log_posterior`), flushed every [`FLUSH_EVERY`] steps;
//! - `state.json` — the sampler state (walkers, counters, RNG seed) and the moves after the
//!   last flushed step, replaced atomically (temp file + rename) so it is never half-written;
//!   a resume continues with the saved moves and refuses other moves asked for by name;
//! - `summary.json` — the report, at the end.
//!
//! A run that dies loses at most the unflushed steps: `resume` reads `state.json`, keeps the
//! `chain.csv` rows up to its step (rewriting the file atomically if a partial tail follows),
//! and continues bit for bit as if never stopped (the sampler's resume check recomputes the
//! saved log densities).
//!
//! # Tempered runs on disk
//! A parallel-tempered run ([`TemperedChainFiles`], [`run_tempered`]; `cuticle sample
//! --tempering --chains DIR`) writes the same way, with the same cadence:
//! - `chain.csv` — the β = 1 chain in exactly the layout above (`step,walker,<parameters…>,
//!   log_posterior`, the log posterior being ln prior + ln L);
//! - `rungs.csv` — append-only, one row per stored step and rung (coldest first):
//!   `step,rung,beta,swaps_accepted,log_likelihood_0,…,log_likelihood_{W−1}`: the rung's β
//!   after the step (the adaptive ladder), the swaps accepted in that step between this rung and
//!   the next hotter one (empty on the hottest rung) and every walker's ln L — what the evidence
//!   and the swap statistics are computed from;
//! - `state.json` — `{"sampler": "parallel_tempering", "setup": [[field, value], …], "config":
//!   …, "state": …}`: what identifies the run (model, free set, data fingerprint, priors,
//!   bounds, temperatures, walkers, seed, burn-in; a resume that differs is refused naming the
//!   field), the sampler settings, and the [`TemperedState`] after the last flushed step — every
//!   rung's walker positions, ln prior and ln L (bit patterns), the current ladder, acceptance
//!   and swap counters, the step and the seed. The random streams are keyed by (seed, step,
//!   rung, walker), so nothing else is needed to continue. Replaced atomically after the two
//!   CSV files are flushed and synced;
//! - `summary.json` — the report, at the end.
//!
//! Resuming cuts both CSV files back to the state's step and continues to the requested total
//! number of steps; the chain, the ladder, the swap counts and the evidence then equal an
//! uninterrupted run's bit for bit. A plain run's `state.json` has no `sampler` key, so each
//! kind refuses to resume the other.
//!
//! # Stopping
//! The run goes to `max_steps`, or stops earlier once, at a check every [`CHECK_EVERY`] steps
//! (every 2 % of the run beyond 5,000 steps),
//! the steps kept after the default burn-in (2τ, at least 10 % of the run) are more than
//! `tau_factor`·τ and τ changed by less than 1 % since the previous check (emcee's recipe, τ
//! measured on the chain after its first 10 %). Burn-in is 2τ (at least 10 %) unless given.

use crate::fit::{problem, FitError, FitSpec};
use crate::problem::{Objective, ObjectiveError, Observation, Prior};
use crate::solve::lm::{BoundState, LmSettings};
use crate::solve::mcmc::diagnostics::{autocorr_time, quantile, summarize, RHAT_LIMIT};
use crate::solve::mcmc::{
    Draws, EnsembleConfig, EnsembleSampler, EnsembleState, LogPosterior, McmcError, MoveSet,
    ParallelTempering, TemperedChain, TemperedCheckpoint, TemperedConfig, TemperedState,
};
use cuticle_models::model::Model;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Steps between flushes of `chain.csv` (and rewrites of `state.json`).
pub const FLUSH_EVERY: u64 = 100;
/// Steps between convergence checks: 100, as in emcee's recipe (τ stable to 1 % between
/// checks 100 steps apart; with checks 250 steps apart the 1 % test fails on τ's own
/// estimation noise and a converged one-leaf PROSPECT-D run went on to its step limit for
/// some seeds). Beyond 5,000 steps the spacing grows to 2 % of the chain's length (a check
/// costs O(steps)).
pub const CHECK_EVERY: u64 = 100;

/// What to sample and how.
#[derive(Clone, Debug)]
pub struct SampleSpec {
    /// Free/fixed/bounds as for a fit.
    pub fit: FitSpec,
    /// Priors by parameter name (others: uniform over their bounds).
    pub priors: Vec<(String, Prior)>,
    /// Walkers (default: max(32, 4·dim), even).
    pub walkers: Option<usize>,
    /// Most steps.
    pub max_steps: u64,
    /// Stop once the chain is longer than this many τ (and τ is stable); 0 = never early.
    pub tau_factor: f64,
    /// Burn-in steps discarded (default 2τ, at least 10 % of the run).
    pub burn: Option<u64>,
    /// Seed of the sampler and of the walkers' start.
    pub seed: u64,
    /// Folder for `chain.csv`, `state.json`, `summary.json`.
    pub chain_dir: Option<PathBuf>,
    /// Continue the run saved in `chain_dir`.
    pub resume: bool,
    /// Draw a progress bar on standard error.
    pub progress: bool,
    /// Ensemble moves; `None` (the default): [`MoveSet::for_dim`] of the free parameter count.
    pub moves: Option<MoveSet>,
    /// How the likelihood treats residuals that are correlated along wavelength (default
    /// independent; see [`ResidualCorrelation`]).
    pub residual_correlation: ResidualCorrelation,
}

/// The likelihood's treatment of residuals that are correlated along a spectrum.
///
/// A model's misfit of a measured spectrum is rarely white: PROSPECT-D's residual on a real
/// leaf is smooth over hundreds of nm (lag-1 autocorrelation ρ ≈ 0.99 at 1 nm on ANGERS), so an
/// independent-residual likelihood over 2000 bands counts each piece of information ~(1+ρ)/(1−ρ)
/// times and its credible intervals are too narrow by √((1+ρ)/(1−ρ)). With [`Ar1`], each
/// output's σ is scaled by that factor, ρ being the lag-1 autocorrelation of the output's
/// weighted residuals at the LM mode between neighbouring wavelengths of one geometry (the
/// variance of a least-squares estimate under AR(1) errors with a smooth design; Bartlett's
/// effective sample size n(1−ρ)/(1+ρ)). ρ is taken in [0, 0.999] (negative correlation does
/// not narrow the intervals) and the factor is at most √n (an output's n residuals count as at
/// least one independent observation). The mode is then refitted (the outputs' relative
/// weights change).
///
/// [`Ar1`]: ResidualCorrelation::Ar1
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ResidualCorrelation {
    /// Independent residuals: the σ as given. The report still measures ρ and warns when the
    /// intervals are too narrow by more than 2×.
    #[default]
    White,
    /// σ of each output scaled by √((1+ρ)/(1−ρ)).
    Ar1,
}

impl ResidualCorrelation {
    /// Parse `white` or `ar1`.
    ///
    /// # Errors
    /// The accepted names, in words.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s.trim().to_ascii_lowercase().as_str() {
            "white" | "independent" => Ok(Self::White),
            "ar1" => Ok(Self::Ar1),
            other => Err(format!(
                "residual correlation `{other}`: give `white` (independent residuals) or `ar1` \
                 (σ scaled by √((1+ρ)/(1−ρ)) per output)"
            )),
        }
    }
}

/// The measured correlation of one output's residuals at the LM mode (see
/// [`ResidualCorrelation`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct OutputCorrelation {
    /// Model output name.
    pub output: String,
    /// Neighbouring-wavelength pairs the estimate used.
    pub pairs: usize,
    /// Lag-1 autocorrelation of the weighted residuals (NaN with fewer than 10 pairs).
    pub rho: f64,
    /// √((1+ρ)/(1−ρ)) with ρ in [0, 0.999], at most √(residuals of the output); 1 without an
    /// estimate.
    pub factor: f64,
    /// Whether σ was scaled by `factor`.
    pub applied: bool,
}

/// Fewest neighbouring-wavelength pairs for a ρ estimate.
const MIN_RHO_PAIRS: usize = 10;

/// Lag-1 autocorrelation per output of the weighted residuals `r` of `obs`: observations
/// grouped by output and geometry, ordered by wavelength; ρ = Σ rₖ rₖ₊₁ / Σ rₖ², the numerator
/// over pairs of neighbouring wavelengths within one geometry, the denominator over every
/// residual of the output (the usual estimator, |ρ| ≤ 1; residuals at an LM mode have mean
/// ≈ 0 per output). Returns (output index, residuals, pairs, ρ) for every output observed.
pub fn residual_lag1(obs: &[Observation], r: &[f64]) -> Vec<(usize, usize, usize, f64)> {
    let mut idx: Vec<usize> = (0..obs.len().min(r.len())).collect();
    let key = |i: usize| {
        let g = &obs[i].geom;
        (obs[i].output, g.theta_i, g.theta_r, g.phi, g.wavelength_nm)
    };
    idx.sort_by(|&a, &b| {
        key(a)
            .partial_cmp(&key(b))
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    let mut out: Vec<(usize, usize, usize, f64)> = Vec::new();
    let (mut num, mut den, mut pairs, mut n) = (0.0, 0.0, 0usize, 0usize);
    for (k, &i) in idx.iter().enumerate() {
        let o = obs[i].output;
        n += 1;
        if r[i].is_finite() {
            den += r[i] * r[i];
        }
        let next = idx.get(k + 1).copied();
        if let Some(j) = next {
            let (a, b) = (&obs[i].geom, &obs[j].geom);
            let same_spectrum = obs[j].output == o
                && a.theta_i == b.theta_i
                && a.theta_r == b.theta_r
                && a.phi == b.phi
                && b.wavelength_nm > a.wavelength_nm;
            if same_spectrum && r[i].is_finite() && r[j].is_finite() {
                num += r[i] * r[j];
                pairs += 1;
            }
        }
        if next.is_none_or(|j| obs[j].output != o) {
            let rho = if pairs >= MIN_RHO_PAIRS && den > 0.0 {
                num / den
            } else {
                f64::NAN
            };
            out.push((o, n, pairs, rho));
            (num, den, pairs, n) = (0.0, 0.0, 0, 0);
        }
    }
    out
}

/// √((1+ρ)/(1−ρ)) with ρ in [0, 0.999], and at most √n: an output's `n` residuals count as at
/// least one independent observation (n_eff = n(1−ρ)/(1+ρ) ≥ 1). 1 for NaN.
pub fn ar1_factor(rho: f64, n: usize) -> f64 {
    if rho.is_nan() {
        return 1.0;
    }
    let p = rho.clamp(0.0, 0.999);
    ((1.0 + p) / (1.0 - p)).sqrt().min((n.max(1) as f64).sqrt())
}

impl Default for SampleSpec {
    fn default() -> Self {
        Self {
            fit: FitSpec::default(),
            priors: Vec::new(),
            walkers: None,
            max_steps: 20_000,
            tau_factor: 50.0,
            burn: None,
            seed: 1,
            chain_dir: None,
            resume: false,
            progress: false,
            moves: None,
            residual_correlation: ResidualCorrelation::White,
        }
    }
}

/// Why a sampling run could not start.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SampleError {
    /// Parameter set-up.
    #[error(transparent)]
    Fit(#[from] FitError),
    /// Objective set-up (priors, start).
    #[error(transparent)]
    Objective(#[from] ObjectiveError),
    /// Sampler refusal. Not marked as the error's source: the message already holds it, and
    /// a chained report (`{:#}`) would print it twice.
    #[error("sampler: {0}")]
    Mcmc(McmcError),
    /// A setting out of range.
    #[error("{field} = {value}: {reason}")]
    Setting {
        /// Option name.
        field: &'static str,
        /// Its value.
        value: String,
        /// What is allowed, and the fix.
        reason: String,
    },
    /// Chain files.
    #[error("chain file `{path}`: {reason}")]
    Chain {
        /// File.
        path: String,
        /// What went wrong.
        reason: String,
    },
}

impl From<McmcError> for SampleError {
    fn from(e: McmcError) -> Self {
        SampleError::Mcmc(e)
    }
}

/// One parameter of the posterior.
#[derive(Clone, Debug, Serialize)]
pub struct PosteriorParam {
    /// Name.
    pub name: String,
    /// Median.
    pub median: f64,
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub sd: f64,
    /// 2.5 % quantile.
    pub q025: f64,
    /// 16 % quantile.
    pub q16: f64,
    /// 84 % quantile.
    pub q84: f64,
    /// 97.5 % quantile.
    pub q975: f64,
    /// Integrated autocorrelation time (steps).
    pub tau: f64,
    /// Bulk effective sample size.
    pub ess_bulk: f64,
    /// Tail effective sample size.
    pub ess_tail: f64,
    /// Split R̂.
    pub rhat: f64,
    /// Posterior mode from LM (the start).
    pub mode: f64,
    /// LM standard error at the mode, if any.
    pub mode_stderr: Option<f64>,
}

/// The report of a sampling run.
#[derive(Clone, Debug, Serialize)]
pub struct SampleReport {
    /// Model id.
    pub model: String,
    /// Parameters.
    pub params: Vec<PosteriorParam>,
    /// Walkers.
    pub walkers: usize,
    /// Steps made in total (including earlier runs when resumed).
    pub steps: u64,
    /// Burn-in discarded.
    pub burn: u64,
    /// Mean acceptance fraction.
    pub acceptance: f64,
    /// Largest τ over parameters.
    pub tau_max: f64,
    /// Whether the run stopped on its convergence rule (steps > tau_factor·τ, τ stable) with
    /// every split-R̂ over walkers below [`RHAT_LIMIT`] (1.05: ensemble walkers are short,
    /// correlated chains whose R̂ scatters by a few hundredths around 1).
    pub converged: bool,
    /// Why the run stopped, in words.
    pub stop_reason: String,
    /// Warnings (short chain, R̂, walkers in separate modes, parameters at bounds).
    pub warnings: Vec<String>,
    /// Log-posterior evaluations.
    pub evaluations: u64,
    /// Largest log posterior met in the chain (compare with the mode's).
    pub log_posterior_max: f64,
    /// Log posterior at the LM mode.
    pub log_posterior_mode: f64,
    /// Wall time (s).
    pub seconds: f64,
    /// Files written.
    pub files: Vec<String>,
    /// The likelihood's treatment of correlated residuals, and the correlation measured per
    /// output at the mode.
    pub residual_correlation: ResidualCorrelation,
    /// Per output: lag-1 autocorrelation of the residuals at the mode and the σ factor.
    pub output_correlation: Vec<OutputCorrelation>,
    /// Parameter names, in the order of `draws`.
    #[serde(skip)]
    pub names: Vec<String>,
    /// The whole chain (rows = steps including burn-in, columns = walkers), for figures.
    #[serde(skip)]
    pub draws: Option<Draws>,
}

impl SampleReport {
    /// The table: name, median, 68 % and 95 % intervals, τ, ESS, R̂.
    pub fn table(&self) -> String {
        let mut s = format!(
            "posterior of `{}`: {} walkers × {} steps (burn-in {}), acceptance {:.3}, τ_max {:.1}, {:.2} s\n",
            self.model, self.walkers, self.steps, self.burn, self.acceptance, self.tau_max, self.seconds
        );
        s.push_str(&format!(
            "{:<16} {:>14} {:>30} {:>30} {:>8} {:>9} {:>9} {:>7}\n",
            "parameter",
            "median",
            "68 % interval",
            "95 % interval",
            "tau",
            "ESS bulk",
            "ESS tail",
            "R-hat"
        ));
        for p in &self.params {
            s.push_str(&format!(
                "{:<16} {:>14.6e} {:>30} {:>30} {:>8.1} {:>9.0} {:>9.0} {:>7.4}\n",
                p.name,
                p.median,
                format!("[{:.6e}, {:.6e}]", p.q16, p.q84),
                format!("[{:.6e}, {:.6e}]", p.q025, p.q975),
                p.tau,
                p.ess_bulk,
                p.ess_tail,
                p.rhat
            ));
        }
        s.push_str(&format!(
            "{}: {}\n",
            if self.converged {
                "converged"
            } else {
                "NOT converged"
            },
            self.stop_reason
        ));
        for c in &self.output_correlation {
            s.push_str(&format!(
                "residuals of `{}`: lag-1 ρ = {:.4} over {} wavelength pairs at the mode; σ factor \
                 √((1+ρ)/(1−ρ)) = {:.2} {}\n",
                c.output,
                c.rho,
                c.pairs,
                c.factor,
                if c.applied {
                    "applied (--residual-correlation ar1)"
                } else {
                    "not applied (independent residuals)"
                }
            ));
        }
        for w in &self.warnings {
            s.push_str(&format!("warning: {w}\n"));
        }
        s
    }
}

/// The chain folder's writer: append-only CSV plus the atomically replaced state.
struct ChainFiles {
    dir: PathBuf,
    csv: std::io::BufWriter<std::fs::File>,
}

/// A plain run's `state.json`: the sampler state and, since session 8, the moves it ran with
/// (absent in older files; then a resume uses the moves it is given).
#[derive(Serialize)]
struct PlainStateOut<'a> {
    #[serde(flatten)]
    state: &'a EnsembleState,
    moves: &'a MoveSet,
}

/// [`PlainStateOut`] read back.
#[derive(Deserialize)]
struct PlainStateIn {
    #[serde(flatten)]
    state: EnsembleState,
    #[serde(default)]
    moves: Option<MoveSet>,
}

impl ChainFiles {
    fn csv_path(dir: &Path) -> PathBuf {
        dir.join("chain.csv")
    }
    fn state_path(dir: &Path) -> PathBuf {
        dir.join("state.json")
    }

    fn chain_err(path: &Path, e: impl std::fmt::Display) -> SampleError {
        SampleError::Chain {
            path: path.display().to_string(),
            reason: e.to_string(),
        }
    }

    /// A fresh folder (refuses to overwrite an earlier run unless it is resumed).
    fn create(dir: &Path, names: &[String]) -> Result<Self, SampleError> {
        std::fs::create_dir_all(dir).map_err(|e| Self::chain_err(dir, e))?;
        let p = Self::csv_path(dir);
        if p.exists() {
            return Err(SampleError::Chain {
                path: p.display().to_string(),
                reason: "an earlier run is there; pass --resume to continue it or choose another \
                         --chains folder"
                    .into(),
            });
        }
        let f = std::fs::File::create(&p).map_err(|e| Self::chain_err(&p, e))?;
        let mut csv = std::io::BufWriter::new(f);
        writeln!(csv, "step,walker,{},log_posterior", names.join(","))
            .map_err(|e| Self::chain_err(&p, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            csv,
        })
    }

    /// Reopen for appending after `resume_prefix` has cut the file at the saved state.
    fn append(dir: &Path) -> Result<Self, SampleError> {
        let p = Self::csv_path(dir);
        let f = std::fs::OpenOptions::new()
            .append(true)
            .open(&p)
            .map_err(|e| Self::chain_err(&p, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            csv: std::io::BufWriter::new(f),
        })
    }

    fn write_step(
        &mut self,
        step: u64,
        pos: &[f64],
        lp: &[f64],
        dim: usize,
    ) -> Result<(), SampleError> {
        for (w, (x, l)) in pos.chunks_exact(dim).zip(lp).enumerate() {
            let mut line = format!("{step},{w}");
            for v in x {
                line.push(',');
                line.push_str(&format!("{v:?}"));
            }
            line.push_str(&format!(",{l:?}\n"));
            self.csv
                .write_all(line.as_bytes())
                .map_err(|e| Self::chain_err(&Self::csv_path(&self.dir), e))?;
        }
        Ok(())
    }

    /// Flush the CSV and sync it to disk.
    fn sync(&mut self) -> Result<(), SampleError> {
        sync_csv(&mut self.csv, &Self::csv_path(&self.dir))
    }

    /// Flush the CSV, then replace `state.json` (so the state never runs ahead of the chain)
    /// with the sampler's state and the moves it runs with.
    fn checkpoint(&mut self, state: &EnsembleState, moves: &MoveSet) -> Result<(), SampleError> {
        self.sync()?;
        let out = PlainStateOut { state, moves };
        let json =
            serde_json::to_string(&out).map_err(|e| McmcError::Serialization(e.to_string()))?;
        write_atomic(&Self::state_path(&self.dir), json.as_bytes())
    }
}

/// Flush an append-only CSV and sync it to disk (before the state that points into it).
fn sync_csv(csv: &mut std::io::BufWriter<std::fs::File>, path: &Path) -> Result<(), SampleError> {
    csv.flush().map_err(|e| ChainFiles::chain_err(path, e))?;
    csv.get_ref()
        .sync_data()
        .map_err(|e| ChainFiles::chain_err(path, e))
}

/// `state.json` of a folder, or a refusal that says there is no saved run to resume.
fn read_state_text(dir: &Path) -> Result<String, SampleError> {
    let sp = ChainFiles::state_path(dir);
    match std::fs::read_to_string(&sp) {
        Ok(t) => Ok(t),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Err(SampleError::Chain {
            path: sp.display().to_string(),
            reason: "no saved run to resume (the file is missing); run without --resume to \
                     start one, or give the --chains folder of the earlier run"
                .into(),
        }),
        Err(e) => Err(ChainFiles::chain_err(&sp, e)),
    }
}

/// Whether a `state.json` text is a tempered run's (its `sampler` key).
fn is_tempered_state(text: &str) -> bool {
    serde_json::from_str::<serde_json::Value>(text)
        .ok()
        .and_then(|v| v.get("sampler").and_then(|s| s.as_str()).map(str::to_owned))
        .is_some_and(|s| s == TEMPERED_SAMPLER)
}

/// Keep the first `keep_rows` data rows of the CSV at `path`, whose header must be `header`,
/// handing each row's fields to `row` (which says what is wrong with a row, if anything), and
/// rewrite the file atomically with exactly those rows: a run that died after its last
/// checkpoint leaves whole or torn rows behind, which are dropped.
fn keep_csv_prefix(
    path: &Path,
    header: &str,
    keep_rows: usize,
    state_step: u64,
    mut row: impl FnMut(usize, &[&str]) -> Result<(), String>,
) -> Result<(), SampleError> {
    let f = std::fs::File::open(path).map_err(|e| ChainFiles::chain_err(path, e))?;
    let mut lines = std::io::BufReader::new(f).lines();
    let found = lines
        .next()
        .transpose()
        .map_err(|e| ChainFiles::chain_err(path, e))?
        .unwrap_or_default();
    if found != header {
        return Err(SampleError::Chain {
            path: path.display().to_string(),
            reason: format!("header `{found}` does not match this set-up (`{header}`)"),
        });
    }
    let mut kept = vec![found];
    for (i, line) in lines.enumerate() {
        if i >= keep_rows {
            break;
        }
        let line = line.map_err(|e| ChainFiles::chain_err(path, e))?;
        let fields: Vec<&str> = line.split(',').collect();
        row(i, &fields).map_err(|what| SampleError::Chain {
            path: path.display().to_string(),
            reason: format!("line {}: {what}", i + 2),
        })?;
        kept.push(line);
    }
    if kept.len() - 1 != keep_rows {
        return Err(SampleError::Chain {
            path: path.display().to_string(),
            reason: format!(
                "holds {} rows but the saved state is at step {state_step} ({keep_rows} rows); the files do not belong together",
                kept.len() - 1,
            ),
        });
    }
    let mut text = kept.join("\n");
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// Read the `chain.csv` rows of steps `1..=steps` (positions and log posteriors, step-major)
/// and cut the file there.
fn chain_prefix(
    dir: &Path,
    names: &[String],
    nw: usize,
    steps: u64,
) -> Result<(Vec<f64>, Vec<f64>), SampleError> {
    let dim = names.len();
    let keep_rows = steps as usize * nw;
    let (mut pos, mut lp) = (
        Vec::with_capacity(keep_rows * dim),
        Vec::with_capacity(keep_rows),
    );
    let header = format!("step,walker,{},log_posterior", names.join(","));
    keep_csv_prefix(
        &ChainFiles::csv_path(dir),
        &header,
        keep_rows,
        steps,
        |i, f| {
            if f.len() != dim + 3 {
                return Err(format!("{} fields, expected {}", f.len(), dim + 3));
            }
            let step: u64 = f[0].parse().map_err(|_| "step is not an integer")?;
            let walker: usize = f[1].parse().map_err(|_| "walker is not an integer")?;
            if step as usize != i / nw + 1 || walker != i % nw {
                return Err(format!(
                    "expected step {} walker {}, found step {step} walker {walker}",
                    i / nw + 1,
                    i % nw
                ));
            }
            for v in &f[2..2 + dim] {
                pos.push(v.parse().map_err(|_| "a parameter value is not a number")?);
            }
            lp.push(
                f[2 + dim]
                    .parse()
                    .map_err(|_| "log_posterior is not a number")?,
            );
            Ok(())
        },
    )?;
    Ok((pos, lp))
}

/// [`crate::data::write_atomic`] with the chain-file error.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), SampleError> {
    crate::data::write_atomic(path, bytes).map_err(|e| ChainFiles::chain_err(path, e))
}

/// Read a saved run: the state and the chain rows up to its step (positions and log
/// posteriors, step-major). Cuts a longer `chain.csv` back to the state (atomically).
#[allow(clippy::type_complexity)] // internal: the saved state, its moves, the chain prefix
fn resume_prefix(
    dir: &Path,
    names: &[String],
) -> Result<(EnsembleState, Option<MoveSet>, Vec<f64>, Vec<f64>), SampleError> {
    let sp = ChainFiles::state_path(dir);
    let text = read_state_text(dir)?;
    if is_tempered_state(&text) {
        return Err(SampleError::Chain {
            path: sp.display().to_string(),
            reason: "holds a parallel-tempered run (cuticle sample --tempering); add --tempering \
                     to resume it, or give another --chains folder"
                .into(),
        });
    }
    let PlainStateIn { state, moves } =
        serde_json::from_str(&text).map_err(|e| ChainFiles::chain_err(&sp, e))?;
    let (nw, dim) = (state.n_walkers(), state.dim());
    if dim != names.len() {
        return Err(SampleError::Chain {
            path: sp.display().to_string(),
            reason: format!(
                "the saved run has {dim} parameters, this set-up {} ({}); use the same --free/--fix",
                names.len(),
                names.join(", ")
            ),
        });
    }
    let (pos, lp) = chain_prefix(dir, names, nw, state.step())?;
    Ok((state, moves, pos, lp))
}

/// The `sampler` value in a tempered run's `state.json`.
pub const TEMPERED_SAMPLER: &str = "parallel_tempering";

/// `state.json` of a tempered run (see the module docs).
#[derive(Clone, Debug, Serialize, Deserialize)]
struct TemperedStateFile {
    sampler: String,
    setup: Vec<(String, String)>,
    config: TemperedConfig,
    state: TemperedState,
}

/// What identifies a tempered run: `(field, value)` pairs (field = the option or input it comes
/// from, e.g. `seed`, `temps`, `dataset`), saved in `state.json` and compared on resume.
pub type RunSetup = Vec<(&'static str, String)>;

/// A tempered run's chain folder being written (see the module docs): `chain.csv` (β = 1),
/// `rungs.csv` and `state.json`.
pub struct TemperedChainFiles {
    cold: ChainFiles,
    rungs: std::io::BufWriter<std::fs::File>,
    setup: Vec<(String, String)>,
    /// Steps written since the last checkpoint.
    pending: u64,
}

impl TemperedChainFiles {
    /// `rungs.csv` in `dir`.
    pub fn rungs_path(dir: &Path) -> PathBuf {
        dir.join("rungs.csv")
    }

    fn rungs_header(n_walkers: usize) -> String {
        let mut h = String::from("step,rung,beta,swaps_accepted");
        for j in 0..n_walkers {
            h.push_str(&format!(",log_likelihood_{j}"));
        }
        h
    }

    /// A fresh folder for a run of `n_walkers` walkers per rung over the parameters `names`;
    /// refuses a folder that already holds a run (plain or tempered), naming `--resume`.
    ///
    /// # Errors
    /// [`SampleError::Chain`] for an earlier run or a file that cannot be created.
    pub fn create(
        dir: &Path,
        names: &[String],
        n_walkers: usize,
        setup: &RunSetup,
    ) -> Result<Self, SampleError> {
        for p in [Self::rungs_path(dir), ChainFiles::state_path(dir)] {
            if p.exists() {
                return Err(SampleError::Chain {
                    path: p.display().to_string(),
                    reason: "an earlier run is there; pass --resume to continue it or choose \
                             another --chains folder"
                        .into(),
                });
            }
        }
        let cold = ChainFiles::create(dir, names)?;
        let p = Self::rungs_path(dir);
        let f = std::fs::File::create(&p).map_err(|e| ChainFiles::chain_err(&p, e))?;
        let mut rungs = std::io::BufWriter::new(f);
        writeln!(rungs, "{}", Self::rungs_header(n_walkers))
            .map_err(|e| ChainFiles::chain_err(&p, e))?;
        Ok(Self {
            cold,
            rungs,
            setup: owned_setup(setup),
            pending: 0,
        })
    }

    /// Append the last step of `pt` (whose history must hold its β = 1 chain, as every
    /// history does).
    ///
    /// # Errors
    /// [`SampleError::Chain`] when a file cannot be written; [`SampleError::Mcmc`] for an
    /// empty history.
    pub fn write_step<P: LogPosterior>(
        &mut self,
        pt: &ParallelTempering<P>,
    ) -> Result<(), SampleError> {
        let h = pt.history();
        let n = h.n_steps();
        let cold = h.chain(0).ok_or_else(|| {
            McmcError::Internal("the tempered history holds no β = 1 chain".into())
        })?;
        if n == 0 {
            return Err(McmcError::Internal("no step to write".into()).into());
        }
        let s = n - 1;
        let step = h.start_step() + n as u64;
        let (pos, lp) = (cold.chain(s, 1, false)?, cold.log_prob(s, 1, false)?);
        self.cold
            .write_step(step, pos.as_slice(), lp.as_slice(), cold.dim())?;
        let (betas, swaps) = (h.betas(s), h.swaps(s));
        let mut text = String::new();
        for (t, beta) in betas.iter().enumerate() {
            text.push_str(&format!("{step},{t},{beta:?},"));
            if let Some(sw) = swaps.get(t) {
                text.push_str(&sw.to_string());
            }
            for l in h.log_likes(s, t) {
                text.push_str(&format!(",{l:?}"));
            }
            text.push('\n');
        }
        let p = Self::rungs_path(&self.cold.dir);
        self.rungs
            .write_all(text.as_bytes())
            .map_err(|e| ChainFiles::chain_err(&p, e))?;
        self.pending += 1;
        Ok(())
    }

    /// Flush and sync both CSV files, then replace `state.json` with the state of `pt`.
    ///
    /// # Errors
    /// [`SampleError::Chain`] when a file cannot be written.
    pub fn checkpoint<P: LogPosterior>(
        &mut self,
        pt: &ParallelTempering<P>,
    ) -> Result<(), SampleError> {
        self.cold.sync()?;
        sync_csv(&mut self.rungs, &Self::rungs_path(&self.cold.dir))?;
        let file = TemperedStateFile {
            sampler: TEMPERED_SAMPLER.into(),
            setup: self.setup.clone(),
            config: pt.config().clone(),
            state: pt.state().clone(),
        };
        let json =
            serde_json::to_string(&file).map_err(|e| McmcError::Serialization(e.to_string()))?;
        write_atomic(&ChainFiles::state_path(&self.cold.dir), json.as_bytes())?;
        self.pending = 0;
        Ok(())
    }
}

fn owned_setup(setup: &RunSetup) -> Vec<(String, String)> {
    setup
        .iter()
        .map(|(k, v)| ((*k).to_string(), v.clone()))
        .collect()
}

/// A tempered run saved in a chain folder, read for resuming.
#[derive(Clone, Debug)]
pub struct SavedTemperedRun {
    dir: PathBuf,
    file: TemperedStateFile,
}

impl SavedTemperedRun {
    /// Read `state.json` of `dir`; refuses a missing state and a plain (non-tempered) run.
    ///
    /// # Errors
    /// [`SampleError::Chain`].
    pub fn read(dir: &Path) -> Result<Self, SampleError> {
        let sp = ChainFiles::state_path(dir);
        let text = read_state_text(dir)?;
        if !is_tempered_state(&text) {
            let plain = serde_json::from_str::<EnsembleState>(&text).is_ok();
            return Err(SampleError::Chain {
                path: sp.display().to_string(),
                reason: if plain {
                    "holds a plain ensemble run (cuticle sample without --tempering); resume it \
                     without --tempering, or give --tempering another --chains folder"
                        .into()
                } else {
                    "is not the state of a cuticle sampler run; give the --chains folder of the \
                     earlier run"
                        .into()
                },
            });
        }
        let file: TemperedStateFile =
            serde_json::from_str(&text).map_err(|e| ChainFiles::chain_err(&sp, e))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            file,
        })
    }

    /// The saved value of a setup field.
    pub fn setup_value(&self, field: &str) -> Option<&str> {
        self.file
            .setup
            .iter()
            .find(|(k, _)| k == field)
            .map(|(_, v)| v.as_str())
    }

    /// Steps the saved run has made.
    pub fn step(&self) -> u64 {
        self.file.state.step()
    }

    /// Check the saved run against the requested `setup` and `config` (the parallelism may
    /// differ: results do not depend on it), cut `chain.csv` and `rungs.csv` back to the saved
    /// step, and return the folder open for appending with the checkpoint to continue from
    /// ([`ParallelTempering::from_checkpoint`]).
    ///
    /// # Errors
    /// [`SampleError::Setting`] naming the first setup field or setting that differs, with
    /// both values; [`SampleError::Chain`] for files that do not fit the state.
    pub fn resume(
        self,
        names: &[String],
        setup: &RunSetup,
        config: &TemperedConfig,
    ) -> Result<(TemperedChainFiles, TemperedCheckpoint), SampleError> {
        let dir = self.dir.display().to_string();
        let refuse = |field: &'static str, value: String, saved: &str| SampleError::Setting {
            field,
            value,
            reason: format!(
                "the run saved in `{dir}` has {saved}; resume with the saved value, or start a \
                 new run in another --chains folder"
            ),
        };
        for (field, value) in setup {
            match self.setup_value(field) {
                Some(saved) if saved == value => {}
                Some(saved) => return Err(refuse(field, value.clone(), &format!("`{saved}`"))),
                None => return Err(refuse(field, value.clone(), "no value for it")),
            }
        }
        let saved = &self.file.config;
        let settings: [(&'static str, String, String); 5] = [
            (
                "moves",
                format!("{:?}", config.moves),
                format!("{:?}", saved.moves),
            ),
            (
                "adaptation",
                format!("{:?}", config.adaptation),
                format!("{:?}", saved.adaptation),
            ),
            (
                "nan_policy",
                format!("{:?}", config.nan_policy),
                format!("{:?}", saved.nan_policy),
            ),
            (
                "live_dangerously",
                config.live_dangerously.to_string(),
                saved.live_dangerously.to_string(),
            ),
            (
                "store_all_temperatures",
                config.store_all_temperatures.to_string(),
                saved.store_all_temperatures.to_string(),
            ),
        ];
        for (field, want, have) in settings {
            if want != have {
                return Err(refuse(field, want, &format!("`{have}`")));
            }
        }
        let state = self.file.state;
        let (k, nw, dim, steps) = (
            state.n_temps(),
            state.n_walkers(),
            state.dim(),
            state.step(),
        );
        if dim != names.len() {
            return Err(refuse(
                "free",
                names.join(","),
                &format!("{dim} free parameters"),
            ));
        }
        let (cold_pos, cold_lp) = chain_prefix(&self.dir, names, nw, steps)?;
        let keep_rows = steps as usize * k;
        let (mut log_likes, mut betas, mut swaps) = (
            Vec::with_capacity(keep_rows * nw),
            Vec::with_capacity(keep_rows),
            Vec::with_capacity(steps as usize * (k - 1)),
        );
        let rp = TemperedChainFiles::rungs_path(&self.dir);
        keep_csv_prefix(
            &rp,
            &TemperedChainFiles::rungs_header(nw),
            keep_rows,
            steps,
            |i, f| {
                if f.len() != nw + 4 {
                    return Err(format!("{} fields, expected {}", f.len(), nw + 4));
                }
                let step: u64 = f[0].parse().map_err(|_| "step is not an integer")?;
                let rung: usize = f[1].parse().map_err(|_| "rung is not an integer")?;
                if step as usize != i / k + 1 || rung != i % k {
                    return Err(format!(
                        "expected step {} rung {}, found step {step} rung {rung}",
                        i / k + 1,
                        i % k
                    ));
                }
                betas.push(f[2].parse().map_err(|_| "beta is not a number")?);
                match (rung + 1 < k, f[3]) {
                    (true, v) => swaps.push(
                        v.parse()
                            .map_err(|_| "swaps_accepted is not a count (integer ≥ 0)")?,
                    ),
                    (false, "") => {}
                    (false, _) => {
                        return Err("the hottest rung has no swaps_accepted (leave it empty)".into())
                    }
                }
                for v in &f[4..] {
                    log_likes.push(
                        v.parse()
                            .map_err(|_| "a log_likelihood value is not a number")?,
                    );
                }
                Ok(())
            },
        )?;
        // The last stored step must be the state's (a cheap guard against mixed-up files).
        if steps > 0 {
            let s = steps as usize - 1;
            let same = |a: &[f64], b: &[f64]| {
                a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
            };
            let cold_now: Vec<f64> = (0..nw)
                .flat_map(|j| state.position(0, j).to_vec())
                .collect();
            if !same(&betas[s * k..], state.betas())
                || !same(&log_likes[s * k * nw..], state.log_likes())
                || !same(&cold_pos[s * nw * dim..], &cold_now)
            {
                return Err(SampleError::Chain {
                    path: rp.display().to_string(),
                    reason: format!(
                        "its step {steps} does not match the saved state; the files do not belong together"
                    ),
                });
            }
        }
        let history = TemperedChain::from_cold_rows(
            k, nw, dim, 0, &cold_pos, &cold_lp, log_likes, betas, swaps,
        )?;
        let cold = ChainFiles::append(&self.dir)?;
        let f = std::fs::OpenOptions::new()
            .append(true)
            .open(&rp)
            .map_err(|e| ChainFiles::chain_err(&rp, e))?;
        let files = TemperedChainFiles {
            cold,
            rungs: std::io::BufWriter::new(f),
            setup: self.file.setup,
            pending: 0,
        };
        let checkpoint = TemperedCheckpoint {
            config: TemperedConfig {
                parallelism: config.parallelism,
                ..self.file.config
            },
            state,
            history,
        };
        Ok((files, checkpoint))
    }
}

/// Run `pt` on until it has made `total_steps` steps in all, appending every step to `files`
/// (if given), checkpointing every [`FLUSH_EVERY`] steps and after the last one. Returns the
/// steps made by this call.
///
/// # Errors
/// Sampler errors; [`SampleError::Chain`] when a file cannot be written (the folder then holds
/// the run up to its last checkpoint, ready for resuming).
pub fn run_tempered<P: LogPosterior>(
    pt: &mut ParallelTempering<P>,
    mut files: Option<&mut TemperedChainFiles>,
    total_steps: u64,
) -> Result<u64, SampleError> {
    let mut io_error: Option<SampleError> = None;
    let made = pt.run_with(total_steps, |info, s| {
        if let Some(f) = files.as_deref_mut() {
            let r = f.write_step(s).and_then(|()| {
                if info.step % FLUSH_EVERY == 0 {
                    f.checkpoint(s)
                } else {
                    Ok(())
                }
            });
            if let Err(e) = r {
                io_error = Some(e);
                return ControlFlow::Break(());
            }
        }
        ControlFlow::Continue(())
    })?;
    if let Some(e) = io_error {
        return Err(e);
    }
    if let Some(f) = files {
        if f.pending > 0 {
            f.checkpoint(pt)?;
        }
    }
    Ok(made)
}

/// Sample the posterior of `model` given `obs`.
///
/// # Errors
/// Set-up errors (names, priors, settings, chain files); a chain that does not converge is a
/// reported outcome (`converged = false` with the reason), not an error.
pub fn sample(
    model: Arc<dyn Model>,
    obs: Vec<Observation>,
    spec: &SampleSpec,
) -> Result<SampleReport, SampleError> {
    let t0 = std::time::Instant::now();
    let build = |obs: Vec<Observation>| -> Result<Objective, SampleError> {
        let mut obj = Objective::new(problem(model.clone(), obs, &spec.fit)?);
        for (name, prior) in &spec.priors {
            obj = obj.with_prior(name, *prior)?;
        }
        Ok(obj)
    };
    let keep = (spec.residual_correlation == ResidualCorrelation::Ar1).then(|| obs.clone());
    let mut obj = build(obs)?;
    let dim = obj.dim();
    let names: Vec<String> = obj.names().to_vec();
    let nw = spec.walkers.unwrap_or((4 * dim).max(32));
    let nw = nw + nw % 2;
    if nw < 2 * dim {
        return Err(SampleError::Setting {
            field: "walkers",
            value: nw.to_string(),
            reason: format!(
                "need at least 2·dim = {} walkers for {dim} parameters",
                2 * dim
            ),
        });
    }
    if spec.max_steps < 2 * CHECK_EVERY {
        return Err(SampleError::Setting {
            field: "steps",
            value: spec.max_steps.to_string(),
            reason: format!("give at least {} steps", 2 * CHECK_EVERY),
        });
    }
    // The mode by LM: the start of the walkers and the reference in the report.
    let mut mode = obj.fit(None, &LmSettings::default())?;
    let mut r = vec![0.0; obj.n_observations()];
    obj.residuals(&mode.report.x, &mut r)?;
    let outputs = model.outputs();
    let lag1 = residual_lag1(obj.problem().observations(), &r);
    let mut output_correlation: Vec<OutputCorrelation> = lag1
        .iter()
        .map(|&(o, n, pairs, rho)| OutputCorrelation {
            output: outputs
                .get(o)
                .map_or_else(|| o.to_string(), |s| s.name.to_string()),
            pairs,
            rho,
            factor: ar1_factor(rho, n),
            applied: false,
        })
        .collect();
    if let Some(mut obs) = keep {
        // Scale each output's σ, rebuild the objective and refit the mode from the first one.
        for ob in &mut obs {
            if let Some(k) = lag1.iter().position(|&(o, ..)| o == ob.output) {
                ob.sigma *= output_correlation[k].factor;
            }
        }
        for c in &mut output_correlation {
            c.applied = true;
        }
        let x_first = mode.report.x.clone();
        obj = build(obs)?;
        mode = obj.fit(Some(&x_first), &LmSettings::default())?;
    }
    let x0 = mode.report.x.clone();
    let stderr: Vec<Option<f64>> = mode.report.params.iter().map(|p| p.stderr).collect();
    let (lo, hi) = (obj.lower().to_vec(), obj.upper().to_vec());

    let mut config = EnsembleConfig::default()
        .with_store_chain(false)
        .with_moves(spec.moves.clone().unwrap_or_else(|| MoveSet::for_dim(dim)));
    let (mut sampler, mut pos_all, mut lp_all, mut files) = match (&spec.chain_dir, spec.resume) {
        (Some(dir), true) => {
            let (state, saved_moves, pos, lp) = resume_prefix(dir, &names)?;
            if state.n_walkers() != nw && spec.walkers.is_some() {
                return Err(SampleError::Setting {
                    field: "walkers",
                    value: nw.to_string(),
                    reason: format!("the saved run has {} walkers", state.n_walkers()),
                });
            }
            // The saved run's moves continue it; other moves asked for by name are refused
            // (the continuation would not be the uninterrupted run's chain).
            match (&spec.moves, saved_moves) {
                (Some(asked), Some(saved)) if *asked != saved => {
                    return Err(SampleError::Setting {
                        field: "moves",
                        value: move_names(asked),
                        reason: format!(
                            "the saved run used `{}`; resume without --moves (or with those), or \
                             start a new run in another --chains folder",
                            move_names(&saved)
                        ),
                    });
                }
                (_, Some(saved)) => config = config.with_moves(saved),
                (_, None) => {}
            }
            let s = EnsembleSampler::resume(obj, config, state)?;
            (s, pos, lp, Some(ChainFiles::append(dir)?))
        }
        (dir, resume) => {
            if resume {
                return Err(SampleError::Setting {
                    field: "resume",
                    value: "true".into(),
                    reason: "resuming needs the --chains folder of the earlier run".into(),
                });
            }
            let mut rng = rand::rngs::StdRng::seed_from_u64(spec.seed ^ 0x5a4d_504c_4520_0001);
            let initial: Vec<Vec<f64>> = (0..nw)
                .map(|_| {
                    (0..dim)
                        .map(|j| {
                            let width = (hi[j] - lo[j]).abs();
                            let scale = match stderr[j] {
                                Some(se) if se.is_finite() && se > 0.0 => 0.1 * se,
                                _ => 1e-4 * (x0[j].abs().max(1e-3 * width.min(1e300))),
                            }
                            .min(0.01 * width);
                            let z: f64 = StandardNormal.sample(&mut rng);
                            let v = x0[j] + scale * z;
                            // Reflect into the box, a hair inside.
                            let (a, b) = (lo[j], hi[j]);
                            let margin = 1e-9 * width.min(1e300);
                            if v < a {
                                (2.0 * a - v).min(b - margin).max(a + margin)
                            } else if v > b {
                                (2.0 * b - v).max(a + margin).min(b - margin)
                            } else {
                                v
                            }
                        })
                        .collect()
                })
                .collect();
            let files = match dir {
                Some(d) => Some(ChainFiles::create(d, &names)?),
                None => None,
            };
            let s = EnsembleSampler::new(obj, config, &initial, spec.seed)?;
            (s, Vec::new(), Vec::new(), files)
        }
    };

    let mut bar = spec
        .progress
        .then(|| crate::solve::mcmc::Progress::stderr(spec.max_steps));
    let mut last_tau: Option<f64> = None;
    let mut next_check = CHECK_EVERY;
    let mut stop_reason = format!("reached the step limit ({})", spec.max_steps);
    let mut stopped_on_rule = false;
    let mut io_error: Option<SampleError> = None;
    let mut pending = 0u64;
    sampler.run_with(spec.max_steps, |info, s| {
        let st = s.state();
        pos_all.extend_from_slice(st.positions());
        lp_all.extend_from_slice(st.log_probs());
        if let Some(f) = files.as_mut() {
            if let Err(e) = f.write_step(info.step, st.positions(), st.log_probs(), dim) {
                io_error = Some(e);
                return ControlFlow::Break(());
            }
            pending += 1;
            if info.step % FLUSH_EVERY == 0 {
                if let Err(e) = f.checkpoint(st, &s.config().moves) {
                    io_error = Some(e);
                    return ControlFlow::Break(());
                }
                pending = 0;
            }
        }
        if let Some(b) = bar.as_mut() {
            if info.step % 50 == 0 || info.step == spec.max_steps {
                let acc = s.acceptance_fraction();
                let a = acc.iter().sum::<f64>() / acc.len().max(1) as f64;
                b.draw(info.step, a, "");
            }
        }
        if spec.tau_factor > 0.0 && info.step % CHECK_EVERY == 0 && info.step >= next_check {
            // Every CHECK_EVERY steps, and at most every 2 % of the chain's length once it is
            // long (each τ estimate costs O(steps), so fixed spacing would cost O(steps²)).
            next_check = (info.step + CHECK_EVERY).max(info.step + info.step / 50);
            // τ of the chain after the default burn-in, and the rule on what the report keeps.
            let n = info.step as usize;
            let cut = n / 10;
            if let Ok(d) = Draws::from_parts(n - cut, nw, dim, pos_all[cut * nw * dim..].to_vec()) {
                let tau = autocorr_time(&d, 5.0, 50.0).max();
                let kept = n as f64 - (2.0 * tau).max(cut as f64);
                if tau.is_finite() {
                    if let Some(prev) = last_tau {
                        if kept > spec.tau_factor * tau && (prev - tau).abs() < 0.01 * tau {
                            stop_reason = format!(
                                "the {kept:.0} steps kept after burn-in are > {} τ (τ = {tau:.1}), τ stable to 1 %",
                                spec.tau_factor
                            );
                            stopped_on_rule = true;
                            return ControlFlow::Break(());
                        }
                    }
                    last_tau = Some(tau);
                }
            }
        }
        ControlFlow::Continue(())
    })?;
    if let Some(e) = io_error {
        return Err(e);
    }
    if let Some(f) = files.as_mut() {
        if pending > 0 {
            f.checkpoint(sampler.state(), &sampler.config().moves)?;
        }
    }
    if spec.progress {
        eprintln!();
    }
    let steps = sampler.state().step();
    let n = steps as usize;
    let all = Draws::from_parts(n, nw, dim, pos_all)?;
    let tau_all = autocorr_time(&all, 5.0, 50.0).max();
    let burn = spec.burn.unwrap_or_else(|| {
        let b = if tau_all.is_finite() {
            (2.0 * tau_all).ceil() as u64
        } else {
            steps / 2
        };
        b.max(steps / 10)
    });
    if burn >= steps {
        return Err(SampleError::Setting {
            field: "burn",
            value: burn.to_string(),
            reason: format!("must be below the {steps} steps made"),
        });
    }
    let b = burn as usize;
    let kept = Draws::from_parts(n - b, nw, dim, all.as_slice()[b * nw * dim..].to_vec())?;
    let acceptance = sampler.acceptance_fraction();
    let summary = summarize(&kept, &acceptance);
    let mut warnings: Vec<String> = summary.warnings.iter().map(|w| w.to_string()).collect();
    for c in output_correlation
        .iter()
        .filter(|c| !c.applied && c.factor > 2.0)
    {
        warnings.push(format!(
            "residuals of `{}` are correlated along wavelength (lag-1 ρ = {:.3} at the mode): \
             with independent residuals the credible intervals are too narrow by about {:.1}×; \
             `--residual-correlation ar1` scales σ to account for it",
            c.output, c.rho, c.factor
        ));
    }
    let mut params = Vec::with_capacity(dim);
    for (k, ps) in summary.params.iter().enumerate() {
        let mut v = kept.column(k);
        v.sort_by(f64::total_cmp);
        let p = &mode.report.params[k];
        if matches!(p.bound, BoundState::AtLower | BoundState::AtUpper) {
            warnings.push(format!(
                "`{}`: the mode sits at a bound ({:?}); the posterior is cut there",
                names[k], p.bound
            ));
        }
        params.push(PosteriorParam {
            name: names[k].clone(),
            median: ps.q50,
            mean: ps.mean,
            sd: ps.sd,
            q025: quantile(&v, 0.025),
            q16: ps.q16,
            q84: ps.q84,
            q975: quantile(&v, 0.975),
            tau: ps.tau,
            ess_bulk: ps.ess_bulk,
            ess_tail: ps.ess_tail,
            rhat: ps.rhat,
            mode: p.value,
            mode_stderr: p.stderr,
        });
    }
    let rhat_max = params.iter().map(|p| p.rhat).fold(f64::NAN, f64::max);
    let rhat_ok = params
        .iter()
        .all(|p| p.rhat.is_finite() && p.rhat < RHAT_LIMIT);
    if stopped_on_rule && !rhat_ok {
        stop_reason.push_str(&format!(
            "; but R̂ max = {rhat_max:.4} ≥ {RHAT_LIMIT}: run longer (--steps, --tau-factor) or check \
             the walkers for separate modes"
        ));
    }
    if !stopped_on_rule {
        stop_reason.push_str(&format!(
            "; the chain is {:.0} τ long (τ_max = {tau_all:.1}), the rule asks {} τ",
            steps as f64 / tau_all,
            spec.tau_factor
        ));
    }
    let evaluations = steps * nw as u64;
    let lp_max = lp_all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut report = SampleReport {
        model: model.id().to_string(),
        params,
        walkers: nw,
        steps,
        burn,
        acceptance: acceptance.iter().sum::<f64>() / acceptance.len().max(1) as f64,
        tau_max: tau_all,
        converged: stopped_on_rule && rhat_ok,
        stop_reason,
        warnings,
        evaluations,
        log_posterior_max: lp_max,
        log_posterior_mode: mode.log_posterior,
        seconds: t0.elapsed().as_secs_f64(),
        files: Vec::new(),
        residual_correlation: spec.residual_correlation,
        output_correlation,
        names: names.clone(),
        draws: Some(all),
    };
    if let Some(dir) = &spec.chain_dir {
        let sp = dir.join("summary.json");
        report.files = vec![
            ChainFiles::csv_path(dir).display().to_string(),
            ChainFiles::state_path(dir).display().to_string(),
            sp.display().to_string(),
        ];
        let json =
            serde_json::to_string_pretty(&report).map_err(|e| ChainFiles::chain_err(&sp, e))?;
        write_atomic(&sp, json.as_bytes())?;
    }
    Ok(report)
}

/// `NAME:WEIGHT,…` of a move set, in the form `--moves` takes.
fn move_names(m: &MoveSet) -> String {
    m.entries()
        .iter()
        .map(|(mv, w)| format!("{}:{w}", mv.name()))
        .collect::<Vec<_>>()
        .join(",")
}

#[cfg(test)]
mod correlation_tests {
    use super::{ar1_factor, residual_lag1, ResidualCorrelation};
    use crate::problem::Observation;
    use cuticle_models::model::Geometry;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn lag1_is_per_output_and_geometry_in_wavelength_order() {
        // Two outputs × two view angles × 3000 bands of AR(1) residuals with ρ = 0.9 (output 0)
        // and independent ones (output 1), given in scrambled order.
        let mut rng = rand::rngs::StdRng::seed_from_u64(9);
        let mut items = Vec::new();
        for (o, rho) in [(0usize, 0.9), (1, 0.0)] {
            for th in [0.1, 0.5] {
                let mut e = 0.0;
                for k in 0..3000 {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    e = rho * e + (1.0f64 - rho * rho).sqrt() * z;
                    let geom = Geometry {
                        theta_r: th,
                        wavelength_nm: 400.0 + k as f64,
                        ..Default::default()
                    };
                    items.push((
                        Observation {
                            geom,
                            output: o,
                            value: 0.0,
                            sigma: 1.0,
                        },
                        e,
                    ));
                }
            }
        }
        // A fixed scramble (a stride coprime with the length).
        let n = items.len();
        let order: Vec<usize> = (0..n).map(|i| (i * 7919) % n).collect();
        let obs: Vec<Observation> = order.iter().map(|&i| items[i].0).collect();
        let r: Vec<f64> = order.iter().map(|&i| items[i].1).collect();
        let got = residual_lag1(&obs, &r);
        assert_eq!(got.len(), 2);
        // 2 geometries × 2999 pairs each: no pair across the two view angles.
        assert_eq!((got[0].0, got[0].1, got[0].2), (0, 6000, 5998));
        assert_eq!((got[1].0, got[1].1, got[1].2), (1, 6000, 5998));
        assert!((got[0].3 - 0.9).abs() < 0.02, "{got:?}");
        assert!(got[1].3.abs() < 0.04, "{got:?}");
        // Too few pairs: no estimate.
        assert!(residual_lag1(&obs[..3], &r[..3])
            .iter()
            .all(|g| g.3.is_nan()));
        // A residual that only trends (a straight line over a short window) stays ≤ 1.
        let line: Vec<Observation> = (0..21)
            .map(|k| Observation {
                geom: Geometry {
                    wavelength_nm: 700.0 + k as f64,
                    ..Default::default()
                },
                output: 0,
                value: 0.0,
                sigma: 1.0,
            })
            .collect();
        let trend: Vec<f64> = (0..21).map(|k| 1.0 + 0.1 * k as f64).collect();
        let g = residual_lag1(&line, &trend);
        assert!(g[0].3 > 0.8 && g[0].3 <= 1.0, "{g:?}");
    }

    #[test]
    fn ar1_factor_is_the_effective_sample_size_ratio_clamped() {
        let n = 1_000_000;
        assert_eq!(ar1_factor(0.0, n), 1.0);
        assert_eq!(ar1_factor(-0.5, n), 1.0);
        assert_eq!(ar1_factor(f64::NAN, n), 1.0);
        assert!((ar1_factor(0.99, n) - 199f64.sqrt()).abs() < 1e-12);
        assert_eq!(ar1_factor(1.0, n), ar1_factor(0.999, n));
        assert!((ar1_factor(0.999, n) - 1999f64.sqrt()).abs() < 1e-9);
        // At most √n: 21 bands count as at least one observation.
        assert!((ar1_factor(0.999, 21) - 21f64.sqrt()).abs() < 1e-12);
        assert!((ar1_factor(0.5, 21) - 3f64.sqrt()).abs() < 1e-12);
    }

    #[test]
    fn residual_correlation_parses_by_name() {
        assert_eq!(
            ResidualCorrelation::parse("AR1"),
            Ok(ResidualCorrelation::Ar1)
        );
        assert_eq!(
            ResidualCorrelation::parse("white"),
            Ok(ResidualCorrelation::White)
        );
        let e = ResidualCorrelation::parse("ar2").unwrap_err();
        assert!(
            e.contains("`ar2`") && e.contains("white") && e.contains("ar1"),
            "{e}"
        );
    }
}
