//! A text progress bar for long runs, as an observer for `run_with`.
//!
//! ```no_run
//! # use cuticle::solve::mcmc::*;
//! # struct T; impl LogDensity for T { fn dim(&self) -> usize { 1 } fn log_density(&self, x: &[f64]) -> f64 { -x[0] * x[0] } }
//! # let start: Vec<Vec<f64>> = (0..4).map(|i| vec![i as f64]).collect();
//! let mut s = EnsembleSampler::new(T, EnsembleConfig::default(), &start, 1).unwrap();
//! let mut bar = Progress::stderr(10_000);
//! s.run_with(10_000, |info, s| bar.ensemble(info, s)).unwrap();
//! ```

use super::ensemble::{EnsembleSampler, StepInfo};
use super::tempering::{ParallelTempering, TemperedStepInfo};
use super::{LogDensity, LogPosterior};
use std::io::Write;
use std::ops::ControlFlow;

/// Writes `[#####.....] step/total  acc 0.41  τ ≈ 35 (34 τ)` lines, redrawn in place.
///
/// The acceptance is the mean since the start; τ is re-estimated (by FFT) at most 20 times per
/// run, on the second half of the stored chain, so the bar costs little.
pub struct Progress {
    total: u64,
    redraw_every: u64,
    tau_every: u64,
    tau: Option<f64>,
    out: Box<dyn Write + Send>,
}

impl Progress {
    /// A bar on standard error for a run to `total` steps.
    pub fn stderr(total: u64) -> Self {
        Self::new(total, Box::new(std::io::stderr()))
    }

    /// A bar written to `out` (a file, a buffer).
    pub fn new(total: u64, out: Box<dyn Write + Send>) -> Self {
        let total = total.max(1);
        Self {
            total,
            redraw_every: (total / 200).max(1),
            tau_every: (total / 20).max(1),
            tau: None,
            out,
        }
    }

    /// Redraw the bar at `step` with acceptance `acc` and an `extra` note (for observers
    /// written elsewhere, e.g. `cuticle sample`).
    pub fn draw(&mut self, step: u64, acc: f64, extra: &str) {
        let frac = (step as f64 / self.total as f64).min(1.0);
        let filled = (frac * 30.0).round() as usize;
        let tau = match self.tau {
            Some(t) if t.is_finite() => format!("  τ ≈ {t:.1} ({:.0} τ)", step as f64 / t),
            _ => String::new(),
        };
        let end = if step >= self.total { "\n" } else { "" };
        // Progress output is best effort: a closed stream must not stop the run.
        let _ = write!(
            self.out,
            "\r[{}{}] {step}/{}  acc {acc:.3}{tau}{extra}{end}",
            "#".repeat(filled),
            ".".repeat(30 - filled),
            self.total
        );
        let _ = self.out.flush();
    }

    /// Observer for [`EnsembleSampler::run_with`]; never stops the run.
    pub fn ensemble<D: LogDensity>(
        &mut self,
        info: &StepInfo,
        s: &EnsembleSampler<D>,
    ) -> ControlFlow<()> {
        if info.step % self.tau_every == 0 {
            let n = s.chain().n_steps();
            self.tau = Some(s.autocorr_time(n / 2).max());
        }
        if info.step % self.redraw_every == 0 || info.step >= self.total {
            let a = s.acceptance_fraction();
            let acc = a.iter().sum::<f64>() / a.len().max(1) as f64;
            self.draw(info.step, acc, "");
        }
        ControlFlow::Continue(())
    }

    /// Observer for [`ParallelTempering::run_with`] (cold-chain acceptance and τ, and the lowest
    /// swap acceptance); never stops the run.
    pub fn tempered<P: LogPosterior>(
        &mut self,
        info: &TemperedStepInfo,
        s: &ParallelTempering<P>,
    ) -> ControlFlow<()> {
        if info.step % self.tau_every == 0 {
            let n = s.cold_chain().n_steps();
            if let Ok(d) = s.cold_chain().chain(n / 2, 1, false) {
                self.tau = Some(super::diagnostics::autocorr_time(&d, 5.0, 50.0).max());
            }
        }
        if info.step % self.redraw_every == 0 || info.step >= self.total {
            let a = s.acceptance_fraction(0);
            let acc = a.iter().sum::<f64>() / a.len().max(1) as f64;
            let n = s.history().n_steps();
            let swaps = s.swap_acceptance(n / 2);
            let min_swap = swaps.iter().copied().fold(f64::INFINITY, f64::min);
            self.draw(info.step, acc, &format!("  swap ≥ {min_swap:.2}"));
        }
        ControlFlow::Continue(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solve::mcmc::EnsembleConfig;
    use std::sync::{Arc, Mutex};

    struct Buf(Arc<Mutex<Vec<u8>>>);
    impl Write for Buf {
        fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
            self.0
                .lock()
                .map_err(|_| std::io::Error::other("poisoned"))?
                .extend_from_slice(b);
            Ok(b.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn progress_reports_acceptance_and_tau() {
        struct N;
        impl LogDensity for N {
            fn dim(&self) -> usize {
                1
            }
            fn log_density(&self, x: &[f64]) -> f64 {
                -0.5 * x[0] * x[0]
            }
        }
        let start: Vec<Vec<f64>> = (0..6).map(|i| vec![0.3 * i as f64 - 0.7]).collect();
        let mut s = EnsembleSampler::new(N, EnsembleConfig::default(), &start, 2).unwrap();
        let shared = Arc::new(Mutex::new(Vec::new()));
        let mut bar = Progress::new(400, Box::new(Buf(shared.clone())));
        s.run_with(400, |i, s| bar.ensemble(i, s)).unwrap();
        let text = String::from_utf8(shared.lock().unwrap().clone()).unwrap();
        let last = text.rsplit('\r').next().unwrap();
        assert!(
            last.starts_with("[##############################] 400/400  acc 0."),
            "{last}"
        );
        assert!(last.contains("τ ≈"), "{last}");
        assert!(last.ends_with('\n'));
    }
}
