//! Parallel tempering over ensembles (ptemcee-style) with an adaptive ladder, and the evidence.
//!
//! One ensemble runs at each inverse temperature `1 = β₀ > β₁ > … > β_{K−1} ≥ 0` on the
//! tempered target `ln π_β(x) = ln prior(x) + β ln L(x)`. Each step every ensemble makes one
//! red–blue sweep (its own move draw and random streams), then adjacent temperatures exchange
//! walkers, hottest pair first: walker `a` at `β_i` and a randomly paired walker `b` at
//! `β_{i−1}` swap with probability `min(1, exp((β_{i−1} − β_i)(ln L(a) − ln L(b))))` (ptemcee's
//! `_temperature_swaps`). A rung at β = 0 samples the prior, where multimodal likelihoods pose
//! no barrier.
//!
//! Every random number comes from a stream keyed by (seed, step, rung[, walker]) (the sweeps'
//! `TAG_STEP`/`TAG_WALKER` keys, the swaps' `TAG_SWAP` key), so a [`TemperedState`] plus the
//! history continue a run exactly ([`ParallelTempering::from_checkpoint`]); a chain folder
//! stores both append-only (`crate::sample`, "Tempered runs on disk").
//!
//! **Adaptive ladder** (Vousden, Farr & Mandel 2016, eq. 5–8; ptemcee `_get_ladder_adjustment`):
//! with `S_i = ln(T_i − T_{i−1})`, after each step
//! `S_i += κ(t) (A_{i−1,i} − A_{i,i+1})`, `κ(t) = lag / (time · (t + lag))`,
//! where `A` are the step's swap acceptance fractions; the coldest (T = 1) and hottest rungs stay
//! fixed. The rule equalises swap rates. It breaks detailed balance, so it stops after
//! [`LadderAdaptation::stop_after`] steps: discard at least that many before using the chain or
//! the evidence (the evidence refuses a window in which the ladder changed).
//!
//! **Evidence.** With `E_β = ⟨ln L⟩_β` and `V_β = Var_β(ln L) = dE_β/dβ`:
//! * thermodynamic integration `ln Z = ∫₀¹ E_β dβ` by the trapezoid rule with the
//!   derivative end correction of Friel, Hurn & Wyse (2014, eq. 8):
//!   `ln Z ≈ Σ Δβ_k (E_k + E_{k+1})/2 − Σ Δβ_k² (V_{k+1} − V_k)/12`;
//! * stepping-stone (Xie et al. 2011, eq. 7–9):
//!   `ln Z = Σ_k ln ⟨exp((β_{k+1} − β_k) ln L)⟩_{β_k}` (needs the β = 0 rung).
//!
//! The Monte Carlo error of each ⟨·⟩ uses the walker-averaged series' autocorrelation time
//! (`Var/n · τ`), rungs treated as independent. For TI the discretisation error is estimated as
//! ptemcee does, `|ln Z(all rungs) − ln Z(every other rung)|`, which is conservative. The reported
//! `uncertainty` is the root sum of squares of both.

use super::core::{
    check_independent, check_walker_count, evaluate_initial, f64_bits, flatten_initial, sweep,
    use_threads, NanPolicy, Parallelism, Scratch, WalkersMut,
};
use super::diagnostics::{self, integrated_time, SamplerWarning, Summary, LOW_SWAP_ACCEPTANCE};
use super::ensemble::Chain;
use super::error::{invalid, McmcError};
use super::moves::MoveSet;
use super::rng::{StreamRng, TAG_SWAP};
use super::LogPosterior;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;

/// Inverse temperatures, from β = 1 (the posterior) down.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Ladder {
    #[serde(with = "f64_bits")]
    betas: Vec<f64>,
}

impl Ladder {
    /// An explicit ladder.
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] unless there are ≥ 2 rungs, the first is 1, and they are
    /// strictly decreasing and ≥ 0.
    pub fn from_betas(betas: Vec<f64>) -> Result<Self, McmcError> {
        if betas.len() < 2 {
            return Err(invalid(
                "ladder",
                format!("{betas:?}"),
                "needs at least two temperatures",
            ));
        }
        if betas[0] != 1.0 {
            return Err(invalid(
                "ladder[0]",
                betas[0],
                "the first rung must be β = 1 (the posterior)",
            ));
        }
        for k in 1..betas.len() {
            let b = betas[k];
            if !(b.is_finite() && b >= 0.0 && b < betas[k - 1]) {
                return Err(invalid(
                    "ladder",
                    format!("{betas:?}"),
                    format!("β must be finite, ≥ 0 and strictly decreasing; rung {k} is {b}"),
                ));
            }
        }
        Ok(Self { betas })
    }

    /// `n_finite` rungs with temperatures geometric from 1 to `t_max`, plus a β = 0 rung (the
    /// prior) when `prior_rung`.
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] when `n_finite` is 0, `t_max` is not finite and > 1 (with
    /// `n_finite` > 1), or the ladder has fewer than two rungs.
    pub fn geometric(n_finite: usize, t_max: f64, prior_rung: bool) -> Result<Self, McmcError> {
        if n_finite == 0 {
            return Err(invalid("n_finite", 0, "at least the β = 1 rung is needed"));
        }
        if n_finite > 1 && !(t_max.is_finite() && t_max > 1.0) {
            return Err(invalid("t_max", t_max, "must be finite and > 1"));
        }
        let mut betas: Vec<f64> = (0..n_finite)
            .map(|k| {
                if k == 0 {
                    1.0
                } else {
                    t_max.powf(-(k as f64) / (n_finite - 1) as f64)
                }
            })
            .collect();
        if prior_rung {
            betas.push(0.0);
        }
        Self::from_betas(betas)
    }

    /// A default ladder for a `dim`-dimensional target: `n_temps − 1` rungs with the temperature
    /// ratio `1 + 2√(ln 4 / d)` (ptemcee's rule, aiming at 25 % swap acceptance between
    /// Gaussians) and a β = 0 rung.
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] when `n_temps < 2` or `dim == 0`.
    pub fn for_dim(dim: usize, n_temps: usize) -> Result<Self, McmcError> {
        if dim == 0 {
            return Err(invalid("dim", 0, "must be ≥ 1"));
        }
        if n_temps < 2 {
            return Err(invalid("n_temps", n_temps, "must be ≥ 2"));
        }
        let ratio = 1.0 + 2.0 * (4f64.ln() / dim as f64).sqrt();
        let n_finite = n_temps - 1;
        let mut betas: Vec<f64> = (0..n_finite).map(|k| ratio.powi(-(k as i32))).collect();
        betas.push(0.0);
        Self::from_betas(betas)
    }

    /// The β values, coldest (1) first.
    pub fn betas(&self) -> &[f64] {
        &self.betas
    }
    /// Number of rungs.
    pub fn len(&self) -> usize {
        self.betas.len()
    }
    /// Always false (a ladder has ≥ 2 rungs).
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }
}

/// Settings of the adaptive ladder (Vousden et al. 2016; ptemcee's defaults are lag 10 000 and
/// time 100).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LadderAdaptation {
    /// Lag `t₀` of the hyperbolic decay `t₀/(t + t₀)`.
    pub lag: f64,
    /// Time scale `ν` of the adjustments (larger = slower).
    pub time: f64,
    /// Last step at which the ladder changes; later steps sample a fixed ladder.
    pub stop_after: u64,
}

impl LadderAdaptation {
    /// ptemcee's lag and time, adapting for the first `stop_after` steps.
    pub fn until(stop_after: u64) -> Self {
        Self {
            lag: 10_000.0,
            time: 100.0,
            stop_after,
        }
    }
    fn validate(&self) -> Result<(), McmcError> {
        if !(self.lag.is_finite() && self.lag > 0.0) {
            return Err(invalid(
                "adaptation.lag",
                self.lag,
                "must be finite and > 0 (ptemcee: 10000)",
            ));
        }
        if !(self.time.is_finite() && self.time > 0.0) {
            return Err(invalid(
                "adaptation.time",
                self.time,
                "must be finite and > 0 (ptemcee: 100)",
            ));
        }
        Ok(())
    }
}

/// Settings of [`ParallelTempering`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TemperedConfig {
    /// Moves of every ensemble.
    pub moves: MoveSet,
    /// Allow fewer than 2·dim walkers per temperature.
    pub live_dangerously: bool,
    /// NaN handling.
    pub nan_policy: NanPolicy,
    /// Threads (over temperatures) or not; results are identical.
    pub parallelism: Parallelism,
    /// Ladder adaptation; `None` keeps the ladder fixed.
    pub adaptation: Option<LadderAdaptation>,
    /// Store positions of every temperature (default: only β = 1).
    pub store_all_temperatures: bool,
}

impl Default for TemperedConfig {
    fn default() -> Self {
        Self {
            moves: MoveSet::default(),
            live_dangerously: false,
            nan_policy: NanPolicy::Reject,
            parallelism: Parallelism::Auto,
            adaptation: None,
            store_all_temperatures: false,
        }
    }
}

impl TemperedConfig {
    /// Use these moves.
    #[must_use]
    pub fn with_moves(mut self, moves: MoveSet) -> Self {
        self.moves = moves;
        self
    }
    /// Adapt the ladder.
    #[must_use]
    pub fn with_adaptation(mut self, a: LadderAdaptation) -> Self {
        self.adaptation = Some(a);
        self
    }
    /// Set the parallelism.
    #[must_use]
    pub fn with_parallelism(mut self, p: Parallelism) -> Self {
        self.parallelism = p;
        self
    }
    /// Set the NaN policy.
    #[must_use]
    pub fn with_nan_policy(mut self, p: NanPolicy) -> Self {
        self.nan_policy = p;
        self
    }
    /// Allow fewer than 2·dim walkers.
    #[must_use]
    pub fn with_live_dangerously(mut self, yes: bool) -> Self {
        self.live_dangerously = yes;
        self
    }
    /// Store every temperature's positions.
    #[must_use]
    pub fn with_store_all_temperatures(mut self, yes: bool) -> Self {
        self.store_all_temperatures = yes;
        self
    }
}

/// Everything needed to continue a tempered run bit-identically.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TemperedState {
    n_temps: usize,
    n_walkers: usize,
    dim: usize,
    #[serde(with = "f64_bits")]
    betas: Vec<f64>,
    #[serde(with = "f64_bits")]
    positions: Vec<f64>,
    #[serde(with = "f64_bits")]
    log_priors: Vec<f64>,
    #[serde(with = "f64_bits")]
    log_likes: Vec<f64>,
    step: u64,
    seed: u64,
    accepted: Vec<u64>,
    swaps_accepted: Vec<u64>,
    nan_count: u64,
    /// The first NaN/+∞ proposal, for the run's warning (absent in states saved before it was
    /// kept here).
    #[serde(default)]
    first_nan: Option<FirstBad>,
}

/// Where a run met its first NaN/+∞ proposal.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct FirstBad {
    step: u64,
    walker: usize,
    #[serde(with = "f64_bits")]
    position: Vec<f64>,
}

impl TemperedState {
    /// Temperatures.
    pub fn n_temps(&self) -> usize {
        self.n_temps
    }
    /// Walkers per temperature.
    pub fn n_walkers(&self) -> usize {
        self.n_walkers
    }
    /// Dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Current β values.
    pub fn betas(&self) -> &[f64] {
        &self.betas
    }
    /// Steps made.
    pub fn step(&self) -> u64 {
        self.step
    }
    /// The run's seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Position of `walker` at temperature `temp`.
    ///
    /// # Panics
    /// When an index is out of range (as slice indexing does).
    pub fn position(&self, temp: usize, walker: usize) -> &[f64] {
        let o = (temp * self.n_walkers + walker) * self.dim;
        &self.positions[o..o + self.dim]
    }
    /// Log likelihoods, `[temp][walker]` row-major.
    pub fn log_likes(&self) -> &[f64] {
        &self.log_likes
    }
    /// Log priors, `[temp][walker]` row-major.
    pub fn log_priors(&self) -> &[f64] {
        &self.log_priors
    }
    /// Accepted swaps per adjacent pair (colder index) since the start.
    pub fn swaps_accepted(&self) -> &[u64] {
        &self.swaps_accepted
    }
    /// Accepted moves per walker, `[temp][walker]` row-major, since the start.
    pub fn accepted(&self) -> &[u64] {
        &self.accepted
    }
    /// NaN/+∞ proposals met since the start (rejected under [`NanPolicy::Reject`]).
    pub fn nan_count(&self) -> u64 {
        self.nan_count
    }
}

/// The stored history of a tempered run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TemperedChain {
    start_step: u64,
    n_temps: usize,
    n_walkers: usize,
    stored_temps: Vec<usize>,
    chains: Vec<Chain>,
    #[serde(with = "f64_bits")]
    log_likes: Vec<f64>,
    #[serde(with = "f64_bits")]
    betas: Vec<f64>,
    swaps: Vec<u32>,
}

impl TemperedChain {
    fn new(n_temps: usize, n_walkers: usize, dim: usize, all: bool, start_step: u64) -> Self {
        let stored_temps: Vec<usize> = if all { (0..n_temps).collect() } else { vec![0] };
        let chains = stored_temps
            .iter()
            .map(|_| Chain::new(n_walkers, dim, start_step))
            .collect();
        Self {
            start_step,
            n_temps,
            n_walkers,
            stored_temps,
            chains,
            log_likes: Vec::new(),
            betas: Vec::new(),
            swaps: Vec::new(),
        }
    }
    /// Stored steps.
    pub fn n_steps(&self) -> usize {
        self.betas.len() / self.n_temps.max(1)
    }
    /// The chain of temperature `temp` (index into the ladder), if it was stored.
    pub fn chain(&self, temp: usize) -> Option<&Chain> {
        self.stored_temps
            .iter()
            .position(|&t| t == temp)
            .map(|i| &self.chains[i])
    }
    /// Log likelihoods of every walker of temperature `temp` at stored step `s`.
    ///
    /// # Panics
    /// When an index is out of range (as slice indexing does).
    pub fn log_likes(&self, s: usize, temp: usize) -> &[f64] {
        let o = (s * self.n_temps + temp) * self.n_walkers;
        &self.log_likes[o..o + self.n_walkers]
    }
    /// The ladder at stored step `s`.
    ///
    /// # Panics
    /// When an index is out of range (as slice indexing does).
    pub fn betas(&self, s: usize) -> &[f64] {
        &self.betas[s * self.n_temps..(s + 1) * self.n_temps]
    }
    /// Swap acceptance fraction per adjacent pair over stored steps `discard..`.
    pub fn swap_acceptance(&self, discard: usize) -> Vec<f64> {
        let k = self.n_temps - 1;
        let n = self.n_steps();
        let mut acc = vec![0u64; k];
        for s in discard..n {
            for (i, a) in acc.iter_mut().enumerate() {
                *a += self.swaps[s * k + i] as u64;
            }
        }
        let denom = (n.saturating_sub(discard) * self.n_walkers).max(1) as f64;
        acc.iter().map(|&a| a as f64 / denom).collect()
    }
    /// Steps the sampler had made before the first stored row.
    pub fn start_step(&self) -> u64 {
        self.start_step
    }
    /// Accepted swaps per adjacent pair (colder index) at stored step `s`.
    ///
    /// # Panics
    /// When an index is out of range (as slice indexing does).
    pub fn swaps(&self, s: usize) -> &[u32] {
        let k = self.n_temps - 1;
        &self.swaps[s * k..(s + 1) * k]
    }

    /// A history that stores the β = 1 chain only, rebuilt from its rows (what a chain folder
    /// holds, `crate::sample`'s tempered layout): per stored step, `cold_positions` (walkers ×
    /// dim), `cold_log_probs` (walkers; ln prior + ln L), `log_likes` (temperatures × walkers),
    /// `betas` (temperatures) and `swaps` (temperatures − 1), all step-major. Together with the
    /// [`TemperedState`] at its last step this continues a run exactly
    /// ([`ParallelTempering::from_checkpoint`]).
    ///
    /// # Errors
    /// [`McmcError::StateMismatch`] when a count is zero or the lengths disagree on the number
    /// of steps.
    #[allow(clippy::too_many_arguments)]
    pub fn from_cold_rows(
        n_temps: usize,
        n_walkers: usize,
        dim: usize,
        start_step: u64,
        cold_positions: &[f64],
        cold_log_probs: &[f64],
        log_likes: Vec<f64>,
        betas: Vec<f64>,
        swaps: Vec<u32>,
    ) -> Result<Self, McmcError> {
        if n_temps < 2 || n_walkers == 0 || dim == 0 {
            return Err(McmcError::StateMismatch {
                reason: format!(
                    "{n_temps} temperatures × {n_walkers} walkers × {dim} parameters: every count must be ≥ 1 (temperatures ≥ 2)"
                ),
            });
        }
        let n = betas.len() / n_temps;
        if betas.len() != n * n_temps
            || cold_positions.len() != n * n_walkers * dim
            || cold_log_probs.len() != n * n_walkers
            || log_likes.len() != n * n_temps * n_walkers
            || swaps.len() != n * (n_temps - 1)
        {
            return Err(McmcError::StateMismatch {
                reason: format!(
                    "the stored rows do not agree on the number of steps ({} ladder values for {n_temps} temperatures, {} positions, {} log posteriors, {} log likelihoods, {} swap counts)",
                    betas.len(),
                    cold_positions.len(),
                    cold_log_probs.len(),
                    log_likes.len(),
                    swaps.len()
                ),
            });
        }
        let mut cold = Chain::new(n_walkers, dim, start_step);
        cold.push(cold_positions, cold_log_probs);
        Ok(Self {
            start_step,
            n_temps,
            n_walkers,
            stored_temps: vec![0],
            chains: vec![cold],
            log_likes,
            betas,
            swaps,
        })
    }
}

/// Settings, state and history: what to save to continue a tempered run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TemperedCheckpoint {
    /// Settings.
    pub config: TemperedConfig,
    /// State.
    pub state: TemperedState,
    /// History.
    pub history: TemperedChain,
}

impl TemperedCheckpoint {
    /// Encode as JSON.
    ///
    /// # Errors
    /// [`McmcError::Serialization`] if encoding fails.
    pub fn to_json(&self) -> Result<String, McmcError> {
        serde_json::to_string(self).map_err(|e| McmcError::Serialization(e.to_string()))
    }
    /// Decode from JSON.
    ///
    /// # Errors
    /// [`McmcError::Serialization`] if the text is not a tempered checkpoint.
    pub fn from_json(s: &str) -> Result<Self, McmcError> {
        serde_json::from_str(s).map_err(|e| McmcError::Serialization(e.to_string()))
    }
}

/// What one tempered step did.
#[derive(Clone, Debug, PartialEq)]
pub struct TemperedStepInfo {
    /// Steps made so far, including this one.
    pub step: u64,
    /// Accepted moves per temperature.
    pub accepted: Vec<usize>,
    /// Accepted swaps per adjacent pair (colder index).
    pub swaps: Vec<usize>,
    /// NaN/+∞ proposals (rejected) in this step.
    pub nan_count: usize,
}

/// Which evidence estimator.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum EvidenceMethod {
    /// Thermodynamic integration (corrected trapezoid).
    ThermodynamicIntegration,
    /// Stepping-stone sampling.
    SteppingStone,
}

/// A log-evidence estimate with its uncertainty.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Evidence {
    /// Estimator used.
    pub method: EvidenceMethod,
    /// ln Z (natural log), `∫ prior × likelihood` with the prior as given (it must be normalised).
    pub log_z: f64,
    /// Total standard uncertainty, `√(mc² + discretisation²)`.
    pub uncertainty: f64,
    /// Monte Carlo part.
    pub monte_carlo_error: f64,
    /// Quadrature part (TI: fine vs every-other-rung difference; stepping-stone: 0).
    pub discretisation_error: f64,
    /// Steps used per rung.
    pub n_steps: usize,
    /// The ladder used.
    pub betas: Vec<f64>,
    /// Problems found (series too short for τ, rare swaps).
    pub warnings: Vec<SamplerWarning>,
}

/// One temperature's slices for a sweep: (index, ((((positions, log priors), log likelihoods),
/// accepted), scratch)), as produced by zipping the chunked state.
type TempTask<'a> = (
    usize,
    (
        (
            ((&'a mut [f64], &'a mut [f64]), &'a mut [f64]),
            &'a mut [u64],
        ),
        &'a mut Scratch,
    ),
);

/// Parallel tempering over ensemble samplers (see the module docs).
pub struct ParallelTempering<P: LogPosterior> {
    posterior: P,
    config: TemperedConfig,
    state: TemperedState,
    history: TemperedChain,
    threads: bool,
    scratch: Vec<Scratch>,
}

impl<P: LogPosterior> ParallelTempering<P> {
    /// A tempered sampler with `initial[t]` the walkers of temperature `t` (same count for all).
    ///
    /// # Errors
    /// As [`crate::solve::mcmc::EnsembleSampler::new`] for every temperature (walker index
    /// reported as `temp · n_walkers + walker`), plus a ladder/initial-set count mismatch and
    /// invalid adaptation settings.
    pub fn new(
        posterior: P,
        config: TemperedConfig,
        ladder: Ladder,
        initial: &[Vec<Vec<f64>>],
        seed: u64,
    ) -> Result<Self, McmcError> {
        let dim = posterior.dim();
        let k = ladder.len();
        if initial.len() != k {
            return Err(invalid(
                "initial",
                initial.len(),
                format!("give one set of walkers per temperature ({k})"),
            ));
        }
        let w = initial[0].len();
        if let Some(a) = &config.adaptation {
            a.validate()?;
        }
        check_walker_count(w, dim, &config.moves, config.live_dangerously)?;
        let mut positions = Vec::with_capacity(k * w * dim);
        for (t, set) in initial.iter().enumerate() {
            if set.len() != w {
                return Err(invalid(
                    "initial",
                    set.len(),
                    format!(
                        "temperature {t} has {} walkers; every temperature needs {w}",
                        set.len()
                    ),
                ));
            }
            let flat = flatten_initial(set, dim, t * w)?;
            check_independent(&flat, w, dim)?;
            positions.extend(flat);
        }
        let eval = |x: &[f64]| eval_posterior(&posterior, x);
        let (log_priors, log_likes, per_eval) = evaluate_initial(&positions, dim, &eval);
        for i in 0..k * w {
            let beta = ladder.betas[i / w];
            let v = super::core::tempered(log_priors[i], log_likes[i], beta);
            let bad_ll = beta > 0.0 && !log_likes[i].is_finite();
            if !v.is_finite() || bad_ll || log_priors[i].is_nan() {
                return Err(McmcError::NonFiniteInitialLogDensity {
                    walker: i,
                    value: if bad_ll { log_likes[i] } else { v },
                    position: positions[i * dim..(i + 1) * dim].to_vec(),
                });
            }
        }
        let state = TemperedState {
            n_temps: k,
            n_walkers: w,
            dim,
            betas: ladder.betas,
            positions,
            log_priors,
            log_likes,
            step: 0,
            seed,
            accepted: vec![0; k * w],
            swaps_accepted: vec![0; k - 1],
            nan_count: 0,
            first_nan: None,
        };
        let history = TemperedChain::new(k, w, dim, config.store_all_temperatures, 0);
        Ok(Self::assemble(posterior, config, state, history, per_eval))
    }

    /// Continue from a [`TemperedCheckpoint`]; log priors and likelihoods are recomputed and
    /// must match the saved ones bit for bit.
    ///
    /// # Errors
    /// [`McmcError::StateMismatch`] when the checkpoint does not fit the target.
    pub fn from_checkpoint(
        posterior: P,
        checkpoint: TemperedCheckpoint,
    ) -> Result<Self, McmcError> {
        let TemperedCheckpoint {
            config,
            state,
            history,
        } = checkpoint;
        let dim = posterior.dim();
        let (k, w) = (state.n_temps, state.n_walkers);
        if state.dim != dim {
            return Err(McmcError::StateMismatch {
                reason: format!(
                    "the state has dimension {} but the target has {dim}",
                    state.dim
                ),
            });
        }
        if state.positions.len() != k * w * dim
            || state.log_likes.len() != k * w
            || state.log_priors.len() != k * w
            || state.betas.len() != k
            || state.accepted.len() != k * w
            || state.swaps_accepted.len() + 1 != k
        {
            return Err(McmcError::StateMismatch {
                reason: "array lengths do not match the walker and temperature counts".into(),
            });
        }
        if history.n_temps != k
            || history.n_walkers != w
            || history.start_step + history.n_steps() as u64 != state.step
        {
            return Err(McmcError::StateMismatch {
                reason: "the history does not end at the state's step".into(),
            });
        }
        check_walker_count(w, dim, &config.moves, config.live_dangerously)?;
        let eval = |x: &[f64]| eval_posterior(&posterior, x);
        let (lps, lls, per_eval) = evaluate_initial(&state.positions, dim, &eval);
        for i in 0..k * w {
            if lps[i].to_bits() != state.log_priors[i].to_bits()
                || lls[i].to_bits() != state.log_likes[i].to_bits()
            {
                return Err(McmcError::StateMismatch {
                    reason: format!("walker {i}: the target's log prior/likelihood differ from the saved ones; resume with the same target"),
                });
            }
        }
        Ok(Self::assemble(posterior, config, state, history, per_eval))
    }

    /// Continue from a state with an empty history starting at the state's step.
    ///
    /// # Errors
    /// As [`ParallelTempering::from_checkpoint`].
    pub fn resume(
        posterior: P,
        config: TemperedConfig,
        state: TemperedState,
    ) -> Result<Self, McmcError> {
        let history = TemperedChain::new(
            state.n_temps,
            state.n_walkers,
            state.dim,
            config.store_all_temperatures,
            state.step,
        );
        Self::from_checkpoint(
            posterior,
            TemperedCheckpoint {
                config,
                state,
                history,
            },
        )
    }

    fn assemble(
        posterior: P,
        config: TemperedConfig,
        state: TemperedState,
        history: TemperedChain,
        per_eval: f64,
    ) -> Self {
        // Work per parallel task is a whole temperature's sweep.
        let threads = use_threads(config.parallelism, per_eval, state.n_walkers);
        let scratch = vec![Scratch::default(); state.n_temps];
        Self {
            posterior,
            config,
            state,
            history,
            threads,
            scratch,
        }
    }

    /// One step: a sweep at every temperature, swaps, then (while adapting) a ladder update.
    ///
    /// # Errors
    /// [`McmcError::NanLogDensity`] under [`NanPolicy::Raise`]; the step is then undone.
    pub fn step(&mut self) -> Result<TemperedStepInfo, McmcError> {
        let raise = self.config.nan_policy == NanPolicy::Raise;
        let snapshot = if raise {
            Some(self.state.clone())
        } else {
            None
        };
        let step = self.state.step + 1;
        let (w, d) = (self.state.n_walkers, self.state.dim);
        let seed = self.state.seed;
        let posterior = &self.posterior;
        let moves = &self.config.moves;
        let eval = |x: &[f64]| eval_posterior(posterior, x);
        let st = &mut self.state;
        let betas = &st.betas;
        let run_one = |(t, ((((pos, lp), ll), acc), scr)): TempTask<'_>| {
            sweep(
                WalkersMut {
                    dim: d,
                    pos,
                    lp,
                    ll,
                    accepted: acc,
                },
                betas[t],
                &eval,
                moves,
                [seed, step, t as u64],
                false,
                raise,
                scr,
            )
        };
        let outcomes: Vec<_> = if self.threads {
            st.positions
                .par_chunks_mut(w * d)
                .zip(st.log_priors.par_chunks_mut(w))
                .zip(st.log_likes.par_chunks_mut(w))
                .zip(st.accepted.par_chunks_mut(w))
                .zip(self.scratch.par_iter_mut())
                .enumerate()
                .map(run_one)
                .collect()
        } else {
            st.positions
                .chunks_mut(w * d)
                .zip(st.log_priors.chunks_mut(w))
                .zip(st.log_likes.chunks_mut(w))
                .zip(st.accepted.chunks_mut(w))
                .zip(self.scratch.iter_mut())
                .enumerate()
                .map(run_one)
                .collect()
        };
        let nan_count: usize = outcomes.iter().map(|o| o.bad_count).sum();
        if nan_count > 0 {
            let (t, (walker, position)) = outcomes
                .iter()
                .enumerate()
                .find_map(|(t, o)| o.first_bad.clone().map(|b| (t, b)))
                .ok_or_else(|| McmcError::Internal("NaN counted but not recorded".into()))?;
            if let Some(s) = snapshot {
                self.state = s;
                return Err(McmcError::NanLogDensity {
                    step,
                    walker: t * w + walker,
                    position,
                });
            }
            self.state.nan_count += nan_count as u64;
            if self.state.first_nan.is_none() {
                self.state.first_nan = Some(FirstBad {
                    step,
                    walker: t * w + walker,
                    position,
                });
            }
        }
        let swaps = self.swap(step);
        self.adapt(step, &swaps);
        self.state.step = step;
        self.record(&swaps);
        Ok(TemperedStepInfo {
            step,
            accepted: outcomes.iter().map(|o| o.accepted).collect(),
            swaps,
            nan_count,
        })
    }

    fn swap(&mut self, step: u64) -> Vec<usize> {
        let st = &mut self.state;
        let (k, w, d) = (st.n_temps, st.n_walkers, st.dim);
        let mut counts = vec![0usize; k - 1];
        let mut pa: Vec<usize> = Vec::with_capacity(w);
        let mut pb: Vec<usize> = Vec::with_capacity(w);
        for i in (1..k).rev() {
            let mut rng = StreamRng::new(&[TAG_SWAP, st.seed, step, i as u64]);
            pa.clear();
            pa.extend(0..w);
            pb.clear();
            pb.extend(0..w);
            rng.shuffle(&mut pa);
            rng.shuffle(&mut pb);
            let dbeta = st.betas[i - 1] - st.betas[i];
            for j in 0..w {
                let a = i * w + pa[j]; // hotter
                let b = (i - 1) * w + pb[j]; // colder
                let ln_u = rng.uniform().ln();
                let p = dbeta * (st.log_likes[a] - st.log_likes[b]);
                if ln_u < p {
                    for c in 0..d {
                        st.positions.swap(a * d + c, b * d + c);
                    }
                    st.log_likes.swap(a, b);
                    st.log_priors.swap(a, b);
                    counts[i - 1] += 1;
                }
            }
        }
        for (s, &c) in st.swaps_accepted.iter_mut().zip(&counts) {
            *s += c as u64;
        }
        counts
    }

    fn adapt(&mut self, step: u64, swaps: &[usize]) {
        let Some(a) = &self.config.adaptation else {
            return;
        };
        let k = self.state.n_temps;
        if step > a.stop_after || k < 3 {
            return;
        }
        let w = self.state.n_walkers as f64;
        let ratios: Vec<f64> = swaps.iter().map(|&s| s as f64 / w).collect();
        let decay = a.lag / (step as f64 + a.lag);
        let kappa = decay / a.time;
        let b = &mut self.state.betas;
        // ΔT_i = T_i − T_{i−1} for i = 1..k−2 (the hottest rung is fixed, possibly at T = ∞).
        let mut t_prev = 1.0 / b[0];
        let mut new_t = 1.0 / b[0];
        let mut newb = b.clone();
        for i in 1..k - 1 {
            let t_i = 1.0 / b[i];
            let dt = (t_i - t_prev) * (kappa * (ratios[i - 1] - ratios[i])).exp();
            t_prev = t_i;
            new_t += dt;
            newb[i] = 1.0 / new_t;
        }
        // Keep the ladder strictly decreasing (the hottest rung is fixed).
        if newb.windows(2).all(|p| p[1] < p[0]) {
            *b = newb;
        }
    }

    fn record(&mut self, swaps: &[usize]) {
        let st = &self.state;
        let (w, d) = (st.n_walkers, st.dim);
        for (ci, &t) in self.history.stored_temps.iter().enumerate() {
            let tempered: Vec<f64> = (0..w)
                .map(|j| {
                    super::core::tempered(
                        st.log_priors[t * w + j],
                        st.log_likes[t * w + j],
                        st.betas[t],
                    )
                })
                .collect();
            self.history.chains[ci].push(&st.positions[t * w * d..(t + 1) * w * d], &tempered);
        }
        self.history.log_likes.extend_from_slice(&st.log_likes);
        self.history.betas.extend_from_slice(&st.betas);
        self.history.swaps.extend(swaps.iter().map(|&s| s as u32));
    }

    /// Make `n_steps` more steps.
    ///
    /// # Errors
    /// As [`ParallelTempering::step`].
    pub fn run(&mut self, n_steps: u64) -> Result<(), McmcError> {
        for _ in 0..n_steps {
            self.step()?;
        }
        Ok(())
    }

    /// Continue until `total_steps` steps have been made in all.
    ///
    /// # Errors
    /// As [`ParallelTempering::step`].
    pub fn run_to(&mut self, total_steps: u64) -> Result<(), McmcError> {
        while self.state.step < total_steps {
            self.step()?;
        }
        Ok(())
    }

    /// Continue to `total_steps`, calling `observe` after each step (break to stop early).
    /// Returns the steps made by this call.
    ///
    /// # Errors
    /// As [`ParallelTempering::step`].
    pub fn run_with<F>(&mut self, total_steps: u64, mut observe: F) -> Result<u64, McmcError>
    where
        F: FnMut(&TemperedStepInfo, &Self) -> ControlFlow<()>,
    {
        let mut made = 0;
        while self.state.step < total_steps {
            let info = self.step()?;
            made += 1;
            if observe(&info, self).is_break() {
                break;
            }
        }
        Ok(made)
    }

    /// The target.
    pub fn posterior(&self) -> &P {
        &self.posterior
    }
    /// The settings.
    pub fn config(&self) -> &TemperedConfig {
        &self.config
    }
    /// The current state.
    pub fn state(&self) -> &TemperedState {
        &self.state
    }
    /// The stored history.
    pub fn history(&self) -> &TemperedChain {
        &self.history
    }
    /// The β = 1 chain (always stored).
    pub fn cold_chain(&self) -> &Chain {
        &self.history.chains[0]
    }
    /// Settings, state and history, for saving.
    pub fn checkpoint(&self) -> TemperedCheckpoint {
        TemperedCheckpoint {
            config: self.config.clone(),
            state: self.state.clone(),
            history: self.history.clone(),
        }
    }
    /// Whether temperatures run on threads.
    pub fn uses_threads(&self) -> bool {
        self.threads
    }
    /// Acceptance fraction per walker of temperature `temp`.
    ///
    /// # Panics
    /// When an index is out of range (as slice indexing does).
    pub fn acceptance_fraction(&self, temp: usize) -> Vec<f64> {
        let w = self.state.n_walkers;
        let s = self.state.step.max(1) as f64;
        self.state.accepted[temp * w..(temp + 1) * w]
            .iter()
            .map(|&a| a as f64 / s)
            .collect()
    }
    /// Swap acceptance per adjacent pair after `discard` stored steps.
    pub fn swap_acceptance(&self, discard: usize) -> Vec<f64> {
        self.history.swap_acceptance(discard)
    }

    /// Summary of the β = 1 chain after `discard` steps, with tempering warnings (rare swaps).
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] when fewer than 4 steps remain after `discard`.
    pub fn summary(&self, discard: usize) -> Result<Summary, McmcError> {
        let d = self.cold_chain().chain(discard, 1, false)?;
        if d.n_rows() < 4 {
            return Err(invalid(
                "discard",
                discard,
                format!("leaves {} stored steps; at least 4 are needed", d.n_rows()),
            ));
        }
        let mut s = diagnostics::summarize_with(&d, &self.acceptance_fraction(0), true);
        s.warnings.extend(self.swap_warnings(discard));
        if let Some(b) = &self.state.first_nan {
            s.warnings.push(SamplerWarning::NanProposals {
                count: self.state.nan_count,
                first_step: b.step,
                first_walker: b.walker,
                first_position: b.position.clone(),
            });
        }
        Ok(s)
    }

    fn swap_warnings(&self, discard: usize) -> Vec<SamplerWarning> {
        let n = self.history.n_steps();
        if n <= discard {
            return Vec::new();
        }
        let betas = self.history.betas(n - 1);
        self.swap_acceptance(discard)
            .iter()
            .enumerate()
            .filter(|(_, &r)| r < LOW_SWAP_ACCEPTANCE)
            .map(|(i, &r)| SamplerWarning::SwapsRare {
                colder: i,
                beta_colder: betas[i],
                beta_hotter: betas[i + 1],
                rate: r,
            })
            .collect()
    }

    /// Log evidence from the stored steps after `discard` (see the module docs).
    ///
    /// # Errors
    /// [`McmcError::Evidence`] when fewer than 10 steps remain, the ladder changed inside the
    /// window (discard past the adaptation), a log likelihood is not finite, or — for
    /// stepping-stone — the ladder has no β = 0 rung.
    pub fn evidence(&self, method: EvidenceMethod, discard: usize) -> Result<Evidence, McmcError> {
        let h = &self.history;
        let n = h.n_steps();
        if n < discard + 10 {
            return Err(McmcError::Evidence {
                reason: format!(
                    "{} stored steps remain after discarding {discard}; at least 10 are needed",
                    n.saturating_sub(discard)
                ),
            });
        }
        let betas = h.betas(discard).to_vec();
        for s in discard + 1..n {
            if h.betas(s) != betas.as_slice() {
                return Err(McmcError::Evidence {
                    reason: format!(
                        "the temperature ladder changed at stored step {s}, inside the window; discard at least the adaptation steps ({})",
                        self.config.adaptation.as_ref().map_or(0, |a| a.stop_after)
                    ),
                });
            }
        }
        let (k, w) = (h.n_temps, h.n_walkers);
        let m = n - discard;
        // Per rung: log-likelihood samples and the walker-averaged series.
        let mut samples: Vec<Vec<f64>> = vec![Vec::with_capacity(m * w); k];
        for s in discard..n {
            for (t, v) in samples.iter_mut().enumerate() {
                v.extend_from_slice(h.log_likes(s, t));
            }
        }
        for (t, v) in samples.iter().enumerate() {
            if let Some(bad) = v.iter().find(|x| !x.is_finite()) {
                return Err(McmcError::Evidence {
                    reason: format!("rung {t} (β = {}) holds a log likelihood of {bad}; ⟨ln L⟩ is undefined there", betas[t]),
                });
            }
        }
        let mut warnings = self.swap_warnings(discard);
        // The estimators are (after linearisation) averages of one per-walker, per-step quantity
        // u[step][walker] = Σ_rungs c_t · g_t(sample); its MC error comes from the
        // walker-averaged series u(t), which carries the correlation between rungs that swaps
        // create, and that series' own autocorrelation time. (The walkers' averaged τ would be
        // wrong here: swaps shuffle states between walker slots, so a slot's trace decorrelates
        // faster than the rung's mean; it underestimated the error 1.5–2× in tests.)
        let mut mc_error = |c: &[f64], g: &dyn Fn(usize, f64) -> f64| -> Result<f64, McmcError> {
            let mut u = vec![0.0; m * w];
            for (t, v) in samples.iter().enumerate() {
                if c[t] != 0.0 {
                    for (ui, &x) in u.iter_mut().zip(v) {
                        *ui += c[t] * g(t, x);
                    }
                }
            }
            let series: Vec<f64> = u
                .chunks(w)
                .map(|c| c.iter().sum::<f64>() / w as f64)
                .collect();
            let mu = series.iter().sum::<f64>() / m as f64;
            let var = series.iter().map(|x| (x - mu) * (x - mu)).sum::<f64>() / (m as f64 - 1.0);
            let at = integrated_time(&series, 5.0, 50.0);
            for wn in &at.warnings {
                if !warnings
                    .iter()
                    .any(|x| matches!(x, SamplerWarning::Autocorr(_)))
                {
                    warnings.push(SamplerWarning::Autocorr(wn.clone()));
                }
            }
            let tau = if at.tau[0].is_finite() {
                at.tau[0].max(1.0)
            } else {
                1.0
            };
            Ok((var * tau / m as f64).sqrt())
        };
        match method {
            EvidenceMethod::ThermodynamicIntegration => {
                // Ascending β with E and V per rung (rung index kept for the weights).
                let mut pts: Vec<(f64, f64, f64, f64)> = (0..k)
                    .rev()
                    .map(|t| {
                        let v = &samples[t];
                        let e = v.iter().sum::<f64>() / v.len() as f64;
                        let var = v.iter().map(|x| (x - e) * (x - e)).sum::<f64>()
                            / (v.len() as f64 - 1.0);
                        (betas[t], e, var, t as f64)
                    })
                    .collect();
                let extended = pts[0].0 > 0.0;
                if extended {
                    // No prior rung: extend flat to β = 0 (ptemcee's guess); the coarse/fine
                    // comparison then shows the cost.
                    let p = pts[0];
                    pts.insert(0, (0.0, p.1, p.2, p.3));
                }
                let fine = ti_rule(&pts);
                // Every other rung counted from β = 1, always keeping β = 0.
                let mut coarse_pts: Vec<(f64, f64, f64, f64)> =
                    pts.iter().rev().step_by(2).copied().collect();
                if coarse_pts.last().map(|p| p.0) != Some(0.0) {
                    coarse_pts.push(pts[0]);
                }
                coarse_pts.reverse();
                let coarse = ti_rule(&coarse_pts);
                // The rule is linear in the E values; collect each rung's weight.
                let mut c = vec![0.0; k];
                for i in 0..pts.len() {
                    let unit: Vec<(f64, f64, f64, f64)> = pts
                        .iter()
                        .enumerate()
                        .map(|(j, p)| (p.0, if i == j { 1.0 } else { 0.0 }, 0.0, 0.0))
                        .collect();
                    c[pts[i].3 as usize] += ti_rule(&unit);
                }
                let mc = mc_error(&c, &|_, x| x)?;
                let disc = (fine - coarse).abs();
                Ok(Evidence {
                    method,
                    log_z: fine,
                    uncertainty: (mc * mc + disc * disc).sqrt(),
                    monte_carlo_error: mc,
                    discretisation_error: disc,
                    n_steps: m,
                    betas,
                    warnings,
                })
            }
            EvidenceMethod::SteppingStone => {
                if *betas.last().unwrap_or(&1.0) != 0.0 {
                    return Err(McmcError::Evidence {
                        reason: "stepping-stone needs a rung at β = 0 (the prior); build the ladder with a prior rung (Ladder::geometric(.., true) or Ladder::for_dim)".into(),
                    });
                }
                // Stone from β_t to β_{t−1} uses the samples at β_t:
                // r_t = ⟨exp(Δβ ln L)⟩ = exp(Δβ L_max) ⟨exp(Δβ (ln L − L_max))⟩.
                let mut log_z = 0.0;
                let mut scale = vec![0.0; k];
                let mut lmax = vec![0.0; k];
                let mut c = vec![0.0; k];
                for t in 1..k {
                    let db = betas[t - 1] - betas[t];
                    let v = &samples[t];
                    lmax[t] = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    scale[t] = db;
                    let mw =
                        v.iter().map(|&l| (db * (l - lmax[t])).exp()).sum::<f64>() / v.len() as f64;
                    log_z += db * lmax[t] + mw.ln();
                    // δ ln Z ≈ Σ δ⟨w_t⟩ / ⟨w_t⟩.
                    c[t] = 1.0 / mw;
                }
                let mc = mc_error(&c, &|t, x| (scale[t] * (x - lmax[t])).exp())?;
                Ok(Evidence {
                    method,
                    log_z,
                    uncertainty: mc,
                    monte_carlo_error: mc,
                    discretisation_error: 0.0,
                    n_steps: m,
                    betas,
                    warnings,
                })
            }
        }
    }
}

/// Thermodynamic-integration rule over ascending `(β, E, V, ·)` points starting at β = 0.
///
/// Between positive rungs it integrates `g(s) = β E(β)` over `s = ln β` (∫ E dβ = ∫ g ds) by
/// the trapezoid rule with the derivative end correction `−h²/12 (g′_{k+1} − g′_k)`,
/// `g′ = β E + β² V` (Friel, Hurn & Wyse 2014 use the same correction in β; on a geometric
/// ladder the integrand is far smoother in ln β: on a 3-D Gaussian with ratio 2.36 the error
/// drops from 3·10⁻² to 5·10⁻⁴). The first segment `[0, β₁]` uses the corrected trapezoid in β.
fn ti_rule(pts: &[(f64, f64, f64, f64)]) -> f64 {
    if pts.len() < 2 {
        return 0.0;
    }
    let (b0, e0, v0, _) = pts[0];
    let (b1, e1, v1, _) = pts[1];
    let h = b1 - b0;
    let mut z = h * (e0 + e1) / 2.0 - h * h * (v1 - v0) / 12.0;
    for p in pts[1..].windows(2) {
        let (ba, ea, va, _) = p[0];
        let (bb, eb, vb, _) = p[1];
        let h = bb.ln() - ba.ln();
        let (ga, gb) = (ba * ea, bb * eb);
        let (dga, dgb) = (ba * ea + ba * ba * va, bb * eb + bb * bb * vb);
        z += h * (ga + gb) / 2.0 - h * h * (dgb - dga) / 12.0;
    }
    z
}

/// `(log prior, log likelihood)`, skipping the likelihood outside the prior's support.
#[inline]
fn eval_posterior<P: LogPosterior>(p: &P, x: &[f64]) -> (f64, f64) {
    let lp = p.log_prior(x);
    if lp == f64::NEG_INFINITY {
        (lp, 0.0)
    } else {
        (lp, p.log_likelihood(x))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ladder_constructors_validate() {
        assert!(Ladder::from_betas(vec![1.0]).is_err());
        assert!(Ladder::from_betas(vec![0.9, 0.5]).is_err());
        assert!(Ladder::from_betas(vec![1.0, 0.5, 0.5]).is_err());
        assert!(Ladder::from_betas(vec![1.0, -0.1]).is_err());
        let g = Ladder::geometric(3, 100.0, true).unwrap();
        assert_eq!(g.betas().len(), 4);
        assert!((g.betas()[1] - 0.1).abs() < 1e-15 && (g.betas()[2] - 0.01).abs() < 1e-15);
        assert_eq!(g.betas()[3], 0.0);
        let d = Ladder::for_dim(4, 6).unwrap();
        assert_eq!(d.len(), 6);
        assert!(Ladder::geometric(3, f64::INFINITY, false).is_err());
    }

    /// ⟨ln L⟩_β and Var_β(ln L) for the prior N(0, 4 I₃) and likelihood N(μ; x, 0.25 I₃).
    fn gauss_ev(b: f64) -> (f64, f64) {
        let mu = [1.0, -1.0, 0.5];
        let (s2, sg2) = (4.0, 0.25);
        let v = 1.0 / (1.0 / s2 + b / sg2);
        let r2: f64 = mu.iter().map(|m| ((b / sg2) * m * v - m).powi(2)).sum();
        let e = -1.5 * (2.0 * std::f64::consts::PI * sg2).ln() - (3.0 * v + r2) / (2.0 * sg2);
        let var = (6.0 * v * v + 4.0 * v * r2) / (4.0 * sg2 * sg2);
        (e, var)
    }

    #[test]
    fn ti_rule_gaussian_quadrature_error_small() {
        // Exact E and V at the rungs of Ladder::for_dim(3, 12): the rule's error alone.
        let ladder = Ladder::for_dim(3, 12).unwrap();
        let mut pts: Vec<(f64, f64, f64, f64)> = ladder
            .betas()
            .iter()
            .rev()
            .map(|&b| {
                let (e, v) = gauss_ev(b);
                (b, e, v, 0.0)
            })
            .collect();
        let truth = -1.5 * (2.0 * std::f64::consts::PI * 4.25).ln() - 2.25 / (2.0 * 4.25);
        let z = ti_rule(&pts);
        assert!((z - truth).abs() < 1e-3, "{z} vs {truth}");
        // With half the rungs the error grows but stays below 0.01.
        pts = pts.iter().rev().step_by(2).copied().collect();
        pts.push((0.0, gauss_ev(0.0).0, gauss_ev(0.0).1, 0.0));
        pts.reverse();
        assert!((ti_rule(&pts) - truth).abs() < 1e-2);
    }
}
