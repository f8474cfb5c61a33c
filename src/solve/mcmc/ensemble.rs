//! The affine-invariant ensemble sampler (Goodman & Weare 2010; emcee's red–blue scheme).
//!
//! ```
//! use cuticle::solve::mcmc::{EnsembleConfig, EnsembleSampler, LogDensity};
//! struct Normal2;
//! impl LogDensity for Normal2 {
//!     fn dim(&self) -> usize { 2 }
//!     fn log_density(&self, x: &[f64]) -> f64 { -0.5 * (x[0] * x[0] + x[1] * x[1]) }
//! }
//! let start: Vec<Vec<f64>> = (0..8).map(|i| vec![0.1 * i as f64, 0.05 * (i * i % 7) as f64]).collect();
//! let mut s = EnsembleSampler::new(Normal2, EnsembleConfig::default(), &start, 42).unwrap();
//! s.run_to(2000).unwrap();
//! let draws = s.chain().chain(500, 1, true).unwrap();
//! let m: f64 = draws.column(0).iter().sum::<f64>() / draws.n_rows() as f64;
//! assert!(m.abs() < 0.2);
//! ```

use super::core::{
    check_independent, check_walker_count, evaluate_initial, f64_bits, flatten_initial, sweep,
    use_threads, NanPolicy, Parallelism, Scratch, WalkersMut,
};
use super::diagnostics::{self, AutocorrTime, Summary};
use super::error::{invalid, McmcError};
use super::moves::MoveSet;
use super::LogDensity;
use serde::{Deserialize, Serialize};
use std::ops::ControlFlow;

/// Settings of an [`EnsembleSampler`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnsembleConfig {
    /// The weighted moves; one is drawn per step (default: stretch).
    pub moves: MoveSet,
    /// Allow fewer than 2·dim walkers (the ensemble may then not explore every direction).
    pub live_dangerously: bool,
    /// What a NaN log density does (default: rejected and reported).
    pub nan_policy: NanPolicy,
    /// Threads or not (speed only; results are identical).
    pub parallelism: Parallelism,
    /// Keep steps in the in-memory [`Chain`] (default `true`).
    pub store_chain: bool,
    /// Store only steps whose number is a multiple of this (emcee's `thin_by`; default 1).
    #[serde(default = "one")]
    pub store_every: u64,
}

fn one() -> u64 {
    1
}

impl Default for EnsembleConfig {
    fn default() -> Self {
        Self {
            moves: MoveSet::default(),
            live_dangerously: false,
            nan_policy: NanPolicy::Reject,
            parallelism: Parallelism::Auto,
            store_chain: true,
            store_every: 1,
        }
    }
}

impl EnsembleConfig {
    /// Use these moves.
    #[must_use]
    pub fn with_moves(mut self, moves: MoveSet) -> Self {
        self.moves = moves;
        self
    }
    /// Allow fewer than 2·dim walkers.
    #[must_use]
    pub fn with_live_dangerously(mut self, yes: bool) -> Self {
        self.live_dangerously = yes;
        self
    }
    /// Set the NaN policy.
    #[must_use]
    pub fn with_nan_policy(mut self, p: NanPolicy) -> Self {
        self.nan_policy = p;
        self
    }
    /// Set the parallelism.
    #[must_use]
    pub fn with_parallelism(mut self, p: Parallelism) -> Self {
        self.parallelism = p;
        self
    }
    /// Store only every `k`-th step (for long runs; diagnostics then count stored rows).
    #[must_use]
    pub fn with_store_every(mut self, k: u64) -> Self {
        self.store_every = k;
        self
    }
    /// Store the chain in memory or not.
    #[must_use]
    pub fn with_store_chain(mut self, yes: bool) -> Self {
        self.store_chain = yes;
        self
    }
}

/// A block of draws, row-major `[row][column][dim]`.
///
/// From [`Chain::chain`] with `flat = false`, rows are steps and columns are walkers; with
/// `flat = true` there is one column and `steps × walkers` rows (step-major, as emcee's
/// `get_chain(flat=True)`). Log probabilities come as `dim = 1`.
#[derive(Clone, Debug, PartialEq)]
pub struct Draws {
    n_rows: usize,
    n_cols: usize,
    dim: usize,
    data: Vec<f64>,
}

impl Draws {
    /// Build from raw parts (`data.len()` must be `n_rows · n_cols · dim`).
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] when the length does not match.
    pub fn from_parts(
        n_rows: usize,
        n_cols: usize,
        dim: usize,
        data: Vec<f64>,
    ) -> Result<Self, McmcError> {
        if data.len() != n_rows * n_cols * dim {
            return Err(invalid(
                "draws",
                data.len(),
                format!(
                    "length must be n_rows·n_cols·dim = {}",
                    n_rows * n_cols * dim
                ),
            ));
        }
        Ok(Self {
            n_rows,
            n_cols,
            dim,
            data,
        })
    }
    /// Rows: steps (or samples when flat).
    pub fn n_rows(&self) -> usize {
        self.n_rows
    }
    /// Columns: walkers (1 when flat).
    pub fn n_cols(&self) -> usize {
        self.n_cols
    }
    /// Values per draw.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// One draw.
    ///
    /// # Panics
    /// When an index is out of range (as slice indexing does).
    pub fn get(&self, row: usize, col: usize) -> &[f64] {
        let o = (row * self.n_cols + col) * self.dim;
        &self.data[o..o + self.dim]
    }
    /// All values, row-major.
    pub fn as_slice(&self) -> &[f64] {
        &self.data
    }
    /// Parameter `k` of every draw, in storage order.
    pub fn column(&self, k: usize) -> Vec<f64> {
        self.data
            .iter()
            .skip(k)
            .step_by(self.dim)
            .copied()
            .collect()
    }
    /// Parameter `k` of column (walker) `col` over the rows: one walker's trace.
    ///
    /// # Panics
    /// When an index is out of range (as slice indexing does).
    pub fn trace(&self, col: usize, k: usize) -> Vec<f64> {
        (0..self.n_rows).map(|r| self.get(r, col)[k]).collect()
    }
    /// Parameter `k` as one trace per column (walker): the input of the R̂/ESS functions.
    pub fn traces(&self, k: usize) -> Vec<Vec<f64>> {
        (0..self.n_cols).map(|c| self.trace(c, k)).collect()
    }
}

/// The in-memory chain: positions and log densities of every walker at every stored step.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Chain {
    n_walkers: usize,
    dim: usize,
    /// Steps made before this chain began (0 for a fresh run).
    start_step: u64,
    #[serde(with = "f64_bits")]
    positions: Vec<f64>,
    #[serde(with = "f64_bits")]
    log_probs: Vec<f64>,
}

/// Map the unused capacity of `v` (a chain's reserved storage) from a background thread
/// (Linux `madvise(MADV_POPULATE_WRITE)`, kernel ≥ 5.14; nothing happens elsewhere, on a
/// failure, or with one CPU). A long chain is hundreds of MB written once, front to back; the
/// first write to each 4 KiB page costs a page fault and the kernel's zeroing of the page,
/// ~40 ns per stored walker step of the 10-D Gaussian cross-check (30 % of the step). Done
/// ahead on an idle core, that work no longer stalls the sampler; pages it has not reached yet
/// fault as before. Only for reservations of at least 16 MiB.
fn prefault_in_background(v: &mut Vec<f64>) {
    #[cfg(target_os = "linux")]
    {
        const PAGE: usize = 4096;
        let spare = v.spare_capacity_mut();
        let bytes = std::mem::size_of_val(spare);
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        if bytes < (16 << 20) || cores < 2 {
            return;
        }
        let start = (spare.as_mut_ptr() as usize).next_multiple_of(PAGE);
        let end = (spare.as_mut_ptr() as usize + bytes) / PAGE * PAGE;
        if end <= start {
            return;
        }
        // The thread holds only the address range, never a reference into `v`.
        let spawned = std::thread::Builder::new()
            .name("chain-prefault".into())
            .spawn(move || {
                // SAFETY: MADV_POPULATE_WRITE only maps pages (as a write fault would) and never
                // reads or changes their contents, so it cannot race with the sampler's writes
                // in the sense of the memory model; the kernel serializes it with the faults of
                // the writing thread. Should the range be freed meanwhile (the chain dropped or
                // grown), madvise fails on the unmapped part or maps pages of the allocator's,
                // again without touching any contents.
                unsafe {
                    libc::madvise(
                        start as *mut libc::c_void,
                        end - start,
                        libc::MADV_POPULATE_WRITE,
                    );
                }
            });
        drop(spawned);
    }
    #[cfg(not(target_os = "linux"))]
    let _ = v;
}

impl Chain {
    pub(crate) fn new(n_walkers: usize, dim: usize, start_step: u64) -> Self {
        Self {
            n_walkers,
            dim,
            start_step,
            positions: Vec::new(),
            log_probs: Vec::new(),
        }
    }
    pub(crate) fn push(&mut self, positions: &[f64], log_probs: &[f64]) {
        self.positions.extend_from_slice(positions);
        self.log_probs.extend_from_slice(log_probs);
    }
    /// Room for `n_steps` more stored steps (one allocation instead of repeated doubling).
    pub(crate) fn reserve_steps(&mut self, n_steps: usize) {
        self.positions.reserve(n_steps * self.n_walkers * self.dim);
        self.log_probs.reserve(n_steps * self.n_walkers);
        prefault_in_background(&mut self.positions);
        prefault_in_background(&mut self.log_probs);
    }
    pub(crate) fn truncate_steps(&mut self, n_steps: usize) {
        self.positions.truncate(n_steps * self.n_walkers * self.dim);
        self.log_probs.truncate(n_steps * self.n_walkers);
    }
    /// Stored steps.
    pub fn n_steps(&self) -> usize {
        self.log_probs
            .len()
            .checked_div(self.n_walkers)
            .unwrap_or(0)
    }
    /// Walkers.
    pub fn n_walkers(&self) -> usize {
        self.n_walkers
    }
    /// Dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Steps the sampler had made before the first stored row (non-zero after a resume that did
    /// not carry the earlier chain).
    pub fn start_step(&self) -> u64 {
        self.start_step
    }

    fn select(
        &self,
        values: &[f64],
        per_step: usize,
        discard: usize,
        thin: usize,
        flat: bool,
        dim: usize,
    ) -> Result<Draws, McmcError> {
        if thin == 0 {
            return Err(invalid("thin", 0, "must be ≥ 1 (1 keeps every step)"));
        }
        let n = self.n_steps();
        let mut data = Vec::new();
        let mut rows = 0;
        let mut s = discard;
        while s < n {
            data.extend_from_slice(&values[s * per_step..(s + 1) * per_step]);
            rows += 1;
            s += thin;
        }
        let (n_rows, n_cols) = if flat {
            (rows * self.n_walkers, 1)
        } else {
            (rows, self.n_walkers)
        };
        Ok(Draws {
            n_rows,
            n_cols,
            dim,
            data,
        })
    }

    /// Positions after dropping the first `discard` stored steps and keeping every `thin`-th
    /// (emcee's `get_chain(discard, thin, flat)`).
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] when `thin` is 0.
    pub fn chain(&self, discard: usize, thin: usize, flat: bool) -> Result<Draws, McmcError> {
        self.select(
            &self.positions,
            self.n_walkers * self.dim,
            discard,
            thin,
            flat,
            self.dim,
        )
    }

    /// Log densities of the same selection as [`Chain::chain`] (`dim = 1`).
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] when `thin` is 0.
    pub fn log_prob(&self, discard: usize, thin: usize, flat: bool) -> Result<Draws, McmcError> {
        self.select(&self.log_probs, self.n_walkers, discard, thin, flat, 1)
    }
}

/// Everything needed to continue a run bit-identically: positions, log densities, step count,
/// seed and acceptance counters. Serialisable (floats are stored as bit patterns).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnsembleState {
    n_walkers: usize,
    dim: usize,
    #[serde(with = "f64_bits")]
    positions: Vec<f64>,
    #[serde(with = "f64_bits")]
    log_probs: Vec<f64>,
    step: u64,
    seed: u64,
    accepted: Vec<u64>,
    nan_count: u64,
}

impl EnsembleState {
    /// Walkers.
    pub fn n_walkers(&self) -> usize {
        self.n_walkers
    }
    /// Dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Steps made so far.
    pub fn step(&self) -> u64 {
        self.step
    }
    /// The run's seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }
    /// Position of one walker.
    ///
    /// # Panics
    /// When an index is out of range (as slice indexing does).
    pub fn position(&self, walker: usize) -> &[f64] {
        &self.positions[walker * self.dim..(walker + 1) * self.dim]
    }
    /// All positions, row-major.
    pub fn positions(&self) -> &[f64] {
        &self.positions
    }
    /// Current log densities.
    pub fn log_probs(&self) -> &[f64] {
        &self.log_probs
    }
    /// Accepted proposals per walker since the run began.
    pub fn accepted(&self) -> &[u64] {
        &self.accepted
    }
    /// Proposals whose log density was NaN or +∞ (rejected).
    pub fn nan_count(&self) -> u64 {
        self.nan_count
    }
}

/// A state together with its settings and chain: what to save to continue after a crash.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// Settings of the run.
    pub config: EnsembleConfig,
    /// Walkers and counters.
    pub state: EnsembleState,
    /// The stored chain.
    pub chain: Chain,
}

impl Checkpoint {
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
    /// [`McmcError::Serialization`] if the text is not a checkpoint.
    pub fn from_json(s: &str) -> Result<Self, McmcError> {
        serde_json::from_str(s).map_err(|e| McmcError::Serialization(e.to_string()))
    }
}

/// What one step did.
#[derive(Clone, Debug, PartialEq)]
pub struct StepInfo {
    /// Steps made so far, including this one.
    pub step: u64,
    /// The move drawn for this step.
    pub move_name: &'static str,
    /// Walkers whose proposal was accepted.
    pub accepted: usize,
    /// Walkers in the ensemble.
    pub n_walkers: usize,
    /// Proposals rejected because the log density was NaN or +∞.
    pub nan_count: usize,
}

impl StepInfo {
    /// Fraction of walkers that moved in this step.
    pub fn acceptance(&self) -> f64 {
        self.accepted as f64 / self.n_walkers as f64
    }
}

/// The ensemble sampler over a [`LogDensity`].
///
/// Build with [`EnsembleSampler::new`] (validates the start) or [`EnsembleSampler::resume`] /
/// [`EnsembleSampler::from_checkpoint`]; advance with [`step`](Self::step),
/// [`run`](Self::run), [`run_to`](Self::run_to) ("continue to a total of N steps"),
/// [`run_with`](Self::run_with) (a callback that may stop the run) or the iterator
/// [`steps`](Self::steps).
pub struct EnsembleSampler<D: LogDensity> {
    density: D,
    config: EnsembleConfig,
    state: EnsembleState,
    zeros: Vec<f64>,
    chain: Chain,
    threads: bool,
    scratch: Scratch,
    first_nan: Option<(u64, usize, Vec<f64>)>,
}

impl<D: LogDensity> EnsembleSampler<D> {
    /// A sampler starting from `initial` (one position per walker).
    ///
    /// # Errors
    /// Refuses, before sampling: fewer than 2·dim walkers (unless `live_dangerously`), too few
    /// walkers for a move, positions of the wrong length or with non-finite coordinates, walkers
    /// that are linearly dependent, and any walker whose log density is not finite.
    pub fn new(
        density: D,
        config: EnsembleConfig,
        initial: &[Vec<f64>],
        seed: u64,
    ) -> Result<Self, McmcError> {
        let dim = density.dim();
        let n = initial.len();
        check_walker_count(n, dim, &config.moves, config.live_dangerously)?;
        check_store_every(config.store_every)?;
        let positions = flatten_initial(initial, dim, 0)?;
        check_independent(&positions, n, dim)?;
        let eval = |x: &[f64]| (density.log_density(x), 0.0);
        let (log_probs, _, per_eval) = evaluate_initial(&positions, dim, &eval);
        for (w, &lp) in log_probs.iter().enumerate() {
            if !lp.is_finite() {
                return Err(McmcError::NonFiniteInitialLogDensity {
                    walker: w,
                    value: lp,
                    position: positions[w * dim..(w + 1) * dim].to_vec(),
                });
            }
        }
        let state = EnsembleState {
            n_walkers: n,
            dim,
            positions,
            log_probs,
            step: 0,
            seed,
            accepted: vec![0; n],
            nan_count: 0,
        };
        Ok(Self::assemble(
            density,
            config,
            state,
            Chain::new(n, dim, 0),
            per_eval,
        ))
    }

    /// Continue from a saved state with a fresh (empty) chain starting at the state's step.
    ///
    /// The log densities are recomputed and must equal the saved ones bit for bit, which catches
    /// a target that changed between runs.
    ///
    /// # Errors
    /// [`McmcError::StateMismatch`] when dimension, walker count or log densities do not match;
    /// the walker-count checks of [`EnsembleSampler::new`].
    pub fn resume(
        density: D,
        config: EnsembleConfig,
        state: EnsembleState,
    ) -> Result<Self, McmcError> {
        let chain = Chain::new(state.n_walkers, state.dim, state.step);
        Self::from_checkpoint(
            density,
            Checkpoint {
                config,
                state,
                chain,
            },
        )
    }

    /// Continue from a [`Checkpoint`] (settings, state and chain), as if never stopped.
    ///
    /// # Errors
    /// As [`EnsembleSampler::resume`], plus a chain that does not end at the state's step.
    pub fn from_checkpoint(density: D, checkpoint: Checkpoint) -> Result<Self, McmcError> {
        let Checkpoint {
            config,
            state,
            chain,
        } = checkpoint;
        let dim = density.dim();
        let n = state.n_walkers;
        if state.dim != dim {
            return Err(McmcError::StateMismatch {
                reason: format!(
                    "the state has dimension {} but the target has {dim}",
                    state.dim
                ),
            });
        }
        if state.positions.len() != n * dim
            || state.log_probs.len() != n
            || state.accepted.len() != n
        {
            return Err(McmcError::StateMismatch {
                reason: "array lengths do not match the walker count".into(),
            });
        }
        check_walker_count(n, dim, &config.moves, config.live_dangerously)?;
        check_store_every(config.store_every)?;
        if chain.n_walkers != n || chain.dim != dim {
            return Err(McmcError::StateMismatch {
                reason: "the chain's walkers or dimension differ from the state's".into(),
            });
        }
        let e = config.store_every;
        let expected = state.step / e - chain.start_step / e;
        if config.store_chain && chain.n_steps() as u64 != expected {
            return Err(McmcError::StateMismatch {
                reason: format!(
                    "the chain holds {} stored steps but the state at step {} (storing every {e}) \
                     implies {expected}",
                    chain.n_steps(),
                    state.step
                ),
            });
        }
        let eval = |x: &[f64]| (density.log_density(x), 0.0);
        let (lps, _, per_eval) = evaluate_initial(&state.positions, dim, &eval);
        for (w, (&a, &b)) in lps.iter().zip(&state.log_probs).enumerate() {
            if a.to_bits() != b.to_bits() {
                return Err(McmcError::StateMismatch {
                    reason: format!(
                        "walker {w}: the target gives log density {a} but the state saved {b}; \
                         resume with the same target (and data) that produced the state"
                    ),
                });
            }
        }
        Ok(Self::assemble(density, config, state, chain, per_eval))
    }

    fn assemble(
        density: D,
        config: EnsembleConfig,
        state: EnsembleState,
        chain: Chain,
        per_eval: f64,
    ) -> Self {
        let group = state.n_walkers.div_ceil(2);
        let threads = use_threads(config.parallelism, per_eval, group);
        let zeros = vec![0.0; state.n_walkers];
        Self {
            density,
            config,
            state,
            zeros,
            chain,
            threads,
            scratch: Scratch::default(),
            first_nan: None,
        }
    }

    /// Advance every walker once.
    ///
    /// # Errors
    /// [`McmcError::NanLogDensity`] under [`NanPolicy::Raise`]; the step is then undone.
    pub fn step(&mut self) -> Result<StepInfo, McmcError> {
        let raise = self.config.nan_policy == NanPolicy::Raise;
        let snapshot = if raise {
            Some((
                self.state.positions.clone(),
                self.state.log_probs.clone(),
                self.state.accepted.clone(),
            ))
        } else {
            None
        };
        let step = self.state.step + 1;
        let density = &self.density;
        let eval = |x: &[f64]| (density.log_density(x), 0.0);
        let out = sweep(
            WalkersMut {
                dim: self.state.dim,
                pos: &mut self.state.positions,
                lp: &mut self.state.log_probs,
                ll: &mut self.zeros,
                accepted: &mut self.state.accepted,
            },
            1.0,
            &eval,
            &self.config.moves,
            [self.state.seed, step, 0],
            self.threads,
            raise,
            &mut self.scratch,
        );
        if out.bad_count > 0 {
            if let (Some((p, l, a)), Some((walker, position))) = (snapshot, out.first_bad.clone()) {
                self.state.positions = p;
                self.state.log_probs = l;
                self.state.accepted = a;
                return Err(McmcError::NanLogDensity {
                    step,
                    walker,
                    position,
                });
            }
            self.state.nan_count += out.bad_count as u64;
            if self.first_nan.is_none() {
                if let Some((w, x)) = out.first_bad {
                    self.first_nan = Some((step, w, x));
                }
            }
        }
        self.state.step = step;
        if self.config.store_chain && step % self.config.store_every == 0 {
            self.chain
                .push(&self.state.positions, &self.state.log_probs);
        }
        Ok(StepInfo {
            step,
            move_name: self.config.moves.entries()[out.move_index].0.name(),
            accepted: out.accepted,
            n_walkers: self.state.n_walkers,
            nan_count: out.bad_count,
        })
    }

    /// Reserve chain storage for a run to `total_steps` (at most 2²⁸ values ahead, so a huge
    /// step count asked for does not allocate everything up front).
    fn reserve_for(&mut self, total_steps: u64) {
        if !self.config.store_chain {
            return;
        }
        let every = self.config.store_every.max(1);
        let rows = (total_steps / every).saturating_sub(self.state.step / every);
        let per_row = (self.state.n_walkers * (self.state.dim + 1)).max(1) as u64;
        let rows = rows.min((1u64 << 28) / per_row) as usize;
        self.chain.reserve_steps(rows);
    }

    /// Make `n_steps` more steps.
    ///
    /// # Errors
    /// As [`EnsembleSampler::step`].
    pub fn run(&mut self, n_steps: u64) -> Result<(), McmcError> {
        self.reserve_for(self.state.step.saturating_add(n_steps));
        for _ in 0..n_steps {
            self.step()?;
        }
        Ok(())
    }

    /// Continue until the run has made `total_steps` steps in all (no-op if already there).
    ///
    /// # Errors
    /// As [`EnsembleSampler::step`].
    pub fn run_to(&mut self, total_steps: u64) -> Result<(), McmcError> {
        self.reserve_for(total_steps);
        while self.state.step < total_steps {
            self.step()?;
        }
        Ok(())
    }

    /// Continue to `total_steps`, calling `observe` after every step; it may stop the run early
    /// by returning `ControlFlow::Break(())` (e.g. once τ is stable) or save a checkpoint.
    /// Returns the number of steps made by this call.
    ///
    /// # Errors
    /// As [`EnsembleSampler::step`].
    pub fn run_with<F>(&mut self, total_steps: u64, mut observe: F) -> Result<u64, McmcError>
    where
        F: FnMut(&StepInfo, &Self) -> ControlFlow<()>,
    {
        self.reserve_for(total_steps);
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

    /// An iterator making up to `n_steps` steps, yielding each step's [`StepInfo`].
    pub fn steps(&mut self, n_steps: u64) -> Steps<'_, D> {
        Steps {
            sampler: self,
            remaining: n_steps,
        }
    }

    /// The target.
    pub fn density(&self) -> &D {
        &self.density
    }
    /// The settings.
    pub fn config(&self) -> &EnsembleConfig {
        &self.config
    }
    /// The current state.
    pub fn state(&self) -> &EnsembleState {
        &self.state
    }
    /// The stored chain.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }
    /// Whether walker updates run on threads (decided by [`Parallelism`]).
    pub fn uses_threads(&self) -> bool {
        self.threads
    }
    /// Settings, state and chain, for saving.
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            config: self.config.clone(),
            state: self.state.clone(),
            chain: self.chain.clone(),
        }
    }
    /// Drop stored steps beyond `n_steps` (frees memory; the state is unaffected).
    pub fn truncate_chain(&mut self, n_steps: usize) {
        self.chain.truncate_steps(n_steps);
    }
    /// Fraction of accepted proposals per walker since the run began.
    pub fn acceptance_fraction(&self) -> Vec<f64> {
        let s = self.state.step.max(1) as f64;
        self.state.accepted.iter().map(|&a| a as f64 / s).collect()
    }
    /// The first proposal whose log density was NaN/+∞: (step, walker, position).
    pub fn first_nan(&self) -> Option<&(u64, usize, Vec<f64>)> {
        self.first_nan.as_ref()
    }

    /// Integrated autocorrelation time per parameter after `discard` stored rows (emcee's
    /// estimator, `c = 5`, `tol = 50`); a too-short chain gives a warning, not an error.
    ///
    /// τ, `n_steps` and the warning's step counts are in sampler **steps** (stored rows ×
    /// `store_every`).
    pub fn autocorr_time(&self, discard: usize) -> AutocorrTime {
        match self.chain.chain(discard, 1, false) {
            Ok(d) => scale_autocorr(
                diagnostics::autocorr_time(&d, 5.0, 50.0),
                self.config.store_every,
            ),
            Err(_) => AutocorrTime::empty(self.state.dim),
        }
    }

    /// Per-parameter summary (mean, sd, quantiles, MCSE, τ, R̂, bulk/tail ESS) and warnings
    /// (chain too short, walkers not mixing between modes, low acceptance, NaN proposals).
    /// `discard` counts stored rows; τ is in steps, ESS in stored draws.
    ///
    /// # Errors
    /// [`McmcError::InvalidSetting`] when fewer than 4 stored rows remain after `discard`.
    pub fn summary(&self, discard: usize) -> Result<Summary, McmcError> {
        let d = self.chain.chain(discard, 1, false)?;
        if d.n_rows() < 4 {
            return Err(invalid(
                "discard",
                discard,
                format!("leaves {} stored steps; at least 4 are needed", d.n_rows()),
            ));
        }
        let mut s = diagnostics::summarize(&d, &self.acceptance_fraction());
        let e = self.config.store_every;
        if e > 1 {
            s.autocorr = scale_autocorr(s.autocorr, e);
            for p in s.params.iter_mut() {
                p.tau *= e as f64;
            }
            for w in s.warnings.iter_mut() {
                if let diagnostics::SamplerWarning::Autocorr(a) = w {
                    *a = scale_warning(a.clone(), e);
                }
            }
        }
        if self.state.nan_count > 0 {
            if let Some((step, walker, x)) = &self.first_nan {
                s.warnings.push(diagnostics::SamplerWarning::NanProposals {
                    count: self.state.nan_count,
                    first_step: *step,
                    first_walker: *walker,
                    first_position: x.clone(),
                });
            }
        }
        Ok(s)
    }
}

/// Express an estimate made on rows stored every `e` steps in steps.
fn scale_autocorr(mut a: AutocorrTime, e: u64) -> AutocorrTime {
    if e > 1 {
        a.tau.iter_mut().for_each(|t| *t *= e as f64);
        a.n_steps *= e as usize;
        a.warnings = a
            .warnings
            .into_iter()
            .map(|w| scale_warning(w, e))
            .collect();
    }
    a
}

fn scale_warning(w: diagnostics::AutocorrWarning, e: u64) -> diagnostics::AutocorrWarning {
    match w {
        diagnostics::AutocorrWarning::ChainTooShort {
            n_steps,
            tol,
            tau_max,
            needed_steps,
        } => diagnostics::AutocorrWarning::ChainTooShort {
            n_steps: n_steps * e as usize,
            tol,
            tau_max: tau_max * e as f64,
            needed_steps: needed_steps * e as usize,
        },
        other => other,
    }
}

fn check_store_every(k: u64) -> Result<(), McmcError> {
    if k == 0 {
        return Err(invalid(
            "store_every",
            0,
            "must be ≥ 1 (1 stores every step)",
        ));
    }
    Ok(())
}

/// Iterator over steps, from [`EnsembleSampler::steps`]; stops after the first error.
pub struct Steps<'s, D: LogDensity> {
    sampler: &'s mut EnsembleSampler<D>,
    remaining: u64,
}

impl<D: LogDensity> Steps<'_, D> {
    /// The sampler, between steps (to read the state or save a checkpoint).
    pub fn sampler(&self) -> &EnsembleSampler<D> {
        self.sampler
    }
}

impl<D: LogDensity> Iterator for Steps<'_, D> {
    type Item = Result<StepInfo, McmcError>;
    fn next(&mut self) -> Option<Self::Item> {
        if self.remaining == 0 {
            return None;
        }
        self.remaining -= 1;
        let r = self.sampler.step();
        if r.is_err() {
            self.remaining = 0;
        }
        Some(r)
    }
}
