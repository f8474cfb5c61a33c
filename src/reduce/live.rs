//! Incremental reduction of a RUN folder while it is being acquired (`cuticle acquire --fit`).
//!
//! A scan writes frames block by block: the reference frames (darks, whites) of a block first,
//! then for each leaf geometry (θi, θr, φ) every polarizer angle × band. Once the last frame of
//! a geometry is written, every frame it needs is in `frames.csv` and every reference block
//! before it is closed, so reducing the **prefix** of the first `n` frames gives, for each
//! geometry in the prefix, exactly the rows the reduction of the finished run gives (same
//! white set, same dark epochs, same numbers — the reduction's reference rules only look
//! backwards for a geometry that has references before it). [`LiveReducer::partial`] reduces
//! such a prefix (no DHRF: it integrates over every view) and [`LiveReducer::finish`] the whole
//! run, both reusing the ROI statistics of frames already reduced ([`ReduceCache`]), so each
//! frame file is read once.
//!
//! The prefix must end at a complete geometry (or a complete reference block followed by
//! nothing): a prefix that cuts a polarizer set is an error (the set is incomplete), as it
//! would be for `cuticle reduce`.

use super::{reduce_impl, ReduceCache, ReduceError, ReduceOptions, ReduceSummary};
use crate::data::Dataset;
use std::path::{Path, PathBuf};

/// Reduces a growing RUN folder again and again without re-reading frames.
#[derive(Debug)]
pub struct LiveReducer {
    raw: PathBuf,
    opts: ReduceOptions,
    cache: ReduceCache,
}

impl LiveReducer {
    /// A reducer of the RUN folder `raw_dir`.
    pub fn new(raw_dir: &Path, opts: ReduceOptions) -> Self {
        LiveReducer {
            raw: raw_dir.to_path_buf(),
            opts,
            cache: ReduceCache::default(),
        }
    }

    /// Reduce the first `frames` frames of `frames.csv` (a prefix ending after a complete
    /// geometry): the rows of every geometry in it, as the finished run's reduction gives
    /// them; no DHRF rows.
    ///
    /// # Errors
    /// As [`super::reduce_to_dataset`] on those frames.
    pub fn partial(&mut self, frames: usize) -> Result<(Dataset, ReduceSummary), ReduceError> {
        reduce_impl(
            &self.raw,
            &self.opts,
            Some(frames),
            Some(&mut self.cache),
            None,
        )
    }

    /// Reduce the whole RUN folder: the same dataset as [`super::reduce_to_dataset`] (DHRF
    /// included), reusing the frames already reduced.
    ///
    /// # Errors
    /// As [`super::reduce_to_dataset`].
    pub fn finish(&mut self) -> Result<(Dataset, ReduceSummary), ReduceError> {
        reduce_impl(&self.raw, &self.opts, None, Some(&mut self.cache), None)
    }

    /// Frames whose ROI statistics are cached.
    pub fn cached_frames(&self) -> usize {
        self.cache.frames()
    }
}
