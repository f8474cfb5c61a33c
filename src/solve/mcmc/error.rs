//! The sampler's error type: invalid input is refused before sampling, in plain words.

use thiserror::Error;

/// Why a sampler could not be built, resumed or stepped.
///
/// Each message names the offending value and says how to fix it. Not converging is *not* an
/// error: it is reported through [`crate::solve::mcmc::SamplerWarning`] values.
#[derive(Debug, Clone, PartialEq, Error)]
#[non_exhaustive]
pub enum McmcError {
    /// Fewer walkers than twice the dimension (emcee's rule), without `live_dangerously`.
    #[error(
        "the ensemble has {n_walkers} walkers for a {dim}-dimensional target; ensemble moves \
         need at least 2·dim = {needed} walkers to explore every direction (use more walkers, \
         or set live_dangerously to accept a poorly mixing ensemble)"
    )]
    TooFewWalkers {
        /// Walkers given.
        n_walkers: usize,
        /// Dimension of the target.
        dim: usize,
        /// Minimum required (2·dim).
        needed: usize,
    },
    /// A move needs more walkers outside the group being updated than the ensemble has.
    #[error(
        "the {move_name} move needs at least {needed} walkers outside the group being updated, \
         but {n_walkers} walkers split into {n_groups} groups leave only {available}; use at \
         least {} walkers, or leave the {move_name} move out of the moves",
        min_walkers(*needed, *n_groups)
    )]
    ComplementTooSmall {
        /// The move's name.
        move_name: &'static str,
        /// Walkers it needs in the complement.
        needed: usize,
        /// Walkers in the ensemble.
        n_walkers: usize,
        /// Number of groups the ensemble is split into for this move.
        n_groups: usize,
        /// Smallest complement size that occurs.
        available: usize,
    },
    /// A position has the wrong number of coordinates.
    #[error(
        "walker {walker} has {got} coordinates but the target has dimension {dim}; give every \
         walker exactly {dim} coordinates"
    )]
    DimensionMismatch {
        /// Walker index.
        walker: usize,
        /// Coordinates given.
        got: usize,
        /// Dimension of the target.
        dim: usize,
    },
    /// A starting coordinate is NaN or infinite.
    #[error(
        "walker {walker} starts with parameter {param} = {value}; every starting coordinate must \
         be a finite number"
    )]
    NonFiniteCoordinate {
        /// Walker index.
        walker: usize,
        /// Parameter index.
        param: usize,
        /// The value.
        value: f64,
    },
    /// A walker starts where the log density is −∞ or NaN (emcee#55: such walkers never recover).
    #[error(
        "the initial log density of walker {walker} is {value} at {position:?}; start every \
         walker inside the support of the target, where the log density is finite"
    )]
    NonFiniteInitialLogDensity {
        /// Walker index (for tempered samplers: temperature · n_walkers + walker).
        walker: usize,
        /// The log density returned.
        value: f64,
        /// The walker's position.
        position: Vec<f64>,
    },
    /// The initial walkers span less than the full space (ensemble moves cannot leave the affine
    /// hull of the walkers).
    #[error(
        "the initial walkers are linearly dependent or nearly so (condition number {condition:.3e} \
         of the centred, scaled positions; the limit is 1e8, and a parameter with the same value \
         in every walker counts as infinite); ensemble moves cannot leave the subspace the \
         walkers span, so scatter the walkers in every parameter"
    )]
    LinearlyDependentWalkers {
        /// Condition number found (∞ when a parameter does not vary).
        condition: f64,
    },
    /// A hyper-parameter or argument outside its allowed range.
    #[error("invalid setting {name} = {value}: {reason}")]
    InvalidSetting {
        /// Setting name.
        name: &'static str,
        /// Value given, as text.
        value: String,
        /// What is allowed.
        reason: String,
    },
    /// The target returned NaN and the NaN policy is [`crate::solve::mcmc::NanPolicy::Raise`].
    #[error(
        "the log density returned NaN at {position:?} (step {step}, walker {walker}); return −∞ \
         outside the support instead, or use NanPolicy::Reject to count NaN as a rejected proposal"
    )]
    NanLogDensity {
        /// Step (1-based) being computed.
        step: u64,
        /// Walker index.
        walker: usize,
        /// Proposed position.
        position: Vec<f64>,
    },
    /// A saved state does not fit the sampler it is loaded into.
    #[error("the saved state does not match this sampler: {reason}")]
    StateMismatch {
        /// What differs.
        reason: String,
    },
    /// A checkpoint could not be encoded or decoded.
    #[error("the saved state could not be read or written: {0}")]
    Serialization(String),
    /// The evidence cannot be computed from what was sampled.
    #[error("cannot compute the evidence: {reason}")]
    Evidence {
        /// Why, and what to change.
        reason: String,
    },
    /// A state that should be impossible; a bug in this crate.
    #[error("internal error in the sampler (please report it): {0}")]
    Internal(String),
}

/// Shorthand used inside the module.
pub(crate) fn invalid(
    name: &'static str,
    value: impl ToString,
    reason: impl Into<String>,
) -> McmcError {
    McmcError::InvalidSetting {
        name,
        value: value.to_string(),
        reason: reason.into(),
    }
}

/// The fewest walkers whose smallest complement (`n − ⌈n/k⌉`) holds `needed` walkers.
fn min_walkers(needed: usize, n_groups: usize) -> usize {
    if n_groups < 2 {
        // One group has an empty complement: no walker count helps.
        return usize::MAX;
    }
    // n − ⌈n/k⌉ ≥ n/2 − 1 grows without bound, so the search ends by n = 2·(needed + 1)·k.
    (needed.max(n_groups)..=2 * (needed + 1) * n_groups)
        .find(|&n| n - n.div_ceil(n_groups) >= needed)
        .unwrap_or(usize::MAX)
}
