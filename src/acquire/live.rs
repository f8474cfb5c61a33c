//! Feeding the fitter while a scan runs (`cuticle acquire PLAN --out RUN --fit MODEL`).
//!
//! [`LiveFit`] wraps the run's observer. The plan fixes the frame order, so it knows the frames
//! after which a leaf geometry (θi, θr, φ: every polarizer angle × band of one pose) is
//! complete; at such a frame it reduces the RUN folder's prefix with
//! [`LiveReducer`](crate::reduce::LiveReducer) (each frame file is read once; the rows equal
//! those of `cuticle reduce` on the finished run), fits the model with bounded LM
//! ([`fit::problem`](crate::fit::problem) through [`fit_lm`]), and reports the free parameters
//! ± standard error (or why it is missing) as a notice. Fits are throttled so that fitting
//! takes at most about half the wall time: a completed geometry is refitted only when at least
//! as much time as the last reduce + fit took has passed since it ended. [`LiveFit::finish`]
//! (after the run is complete) reduces the whole run — DHRF included, the same dataset as
//! `cuticle reduce` — fits it, and writes `RUN/fit_live.json` atomically with every estimate.
//! A resumed run starts a new `LiveFit`; its first reduction reads the frames already there.
//! Each fit starts from the last estimate that converged to a determined point (finite standard
//! errors, inside the bounds); the final fit also runs from the spec's own start and keeps the
//! lower χ², so a partial fit stuck on a plateau cannot decide the result of the run.

use super::plan::{schedule, ScanPlan, Step};
use super::run::{AcquireObserver, Progress};
use super::{device::ManualStep, device::Target};
use crate::batch::observations_for;
use crate::data::{Channel, Dataset};
use crate::fit::{fit_lm, FitSpec, FitSummary};
use crate::reduce::{LiveReducer, ReduceOptions};
use cuticle_models::model::Model;
use serde::Serialize;
use std::collections::BTreeSet;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// Name of the live-fit record inside RUN.
pub const FIT_LIVE_JSON: &str = "fit_live.json";

/// One estimate of a live fit.
#[derive(Clone, Debug, Serialize)]
pub struct LiveEstimate {
    /// Frames in the RUN folder when it was made.
    pub frames_done: u64,
    /// Frames of the plan.
    pub frames_total: u64,
    /// Whether it is the fit of the finished run.
    pub complete: bool,
    /// Dataset rows reduced.
    pub rows: usize,
    /// Observations fitted (the selected channels).
    pub n_obs: usize,
    /// Scalar free parameters: value ± standard error or why it is missing.
    pub params: Vec<crate::fit::FittedParam>,
    /// Per-band free values fitted (not listed).
    pub per_band_values: usize,
    /// χ²/dof, when defined.
    pub reduced_chi2: Option<f64>,
    /// Solver termination.
    pub termination: String,
    /// Whether the solver converged.
    pub success: bool,
    /// Seconds to reduce.
    pub reduce_s: f64,
    /// Seconds to fit.
    pub fit_s: f64,
    /// Why there is no fit this time (set-up error, too few data), if so.
    pub error: Option<String>,
}

impl LiveEstimate {
    /// Whether this estimate may seed the next fit: converged, inside the bounds, and every
    /// scalar parameter determined (finite standard error no larger than its value).
    pub fn is_sane_start(&self) -> bool {
        self.success
            && !self.params.is_empty()
            && self.params.iter().all(|p| {
                p.value.is_finite()
                    && p.bound == "Free"
                    && p.stderr
                        .is_some_and(|se| se.is_finite() && se <= p.value.abs())
            })
    }
}

/// The JSON written to `RUN/fit_live.json`.
#[derive(Serialize)]
struct LiveRecord<'a> {
    model: &'a str,
    channels: Vec<&'static str>,
    estimates: &'a [LiveEstimate],
    #[serde(rename = "final")]
    final_fit: Option<&'a FitSummary>,
}

/// Reduces and refits as frames arrive; wraps the run's observer (see the [module doc](self)).
pub struct LiveFit<O: AcquireObserver> {
    /// The wrapped observer (progress, operator steps, notices).
    pub inner: O,
    model: Arc<dyn Model>,
    spec: FitSpec,
    channels: Vec<Channel>,
    reducer: LiveReducer,
    out: PathBuf,
    /// `done` counts at which a leaf geometry is complete.
    boundaries: BTreeSet<u64>,
    /// Wall time of the last reduce + fit, and when it ended.
    last: Option<(f64, Instant)>,
    /// Every estimate so far, in order.
    pub estimates: Vec<LiveEstimate>,
    /// The fit of the finished run ([`LiveFit::finish`]).
    pub final_fit: Option<FitSummary>,
    /// The finished run's dataset ([`LiveFit::finish`]).
    pub final_dataset: Option<Dataset>,
    /// Refit at every completed geometry, never throttled (tests; the result does not depend
    /// on timing).
    pub every_geometry: bool,
}

impl<O: AcquireObserver> std::fmt::Debug for LiveFit<O> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LiveFit")
            .field("model", &self.model.id())
            .field("out", &self.out)
            .field("estimates", &self.estimates.len())
            .finish_non_exhaustive()
    }
}

/// The `done` counts (frames written) after which a leaf geometry of `plan` is complete.
pub fn geometry_boundaries(plan: &ScanPlan) -> BTreeSet<u64> {
    let caps: Vec<_> = schedule(plan)
        .filter_map(|s| match s {
            Step::Capture(f) => Some(f),
            _ => None,
        })
        .collect();
    let pose = |f: &super::plan::FrameSpec| {
        (
            f.theta_i_deg.to_bits(),
            f.theta_r_deg.to_bits(),
            f.phi_deg.to_bits(),
        )
    };
    let mut out = BTreeSet::new();
    for (k, f) in caps.iter().enumerate() {
        if f.kind != Target::Leaf {
            continue;
        }
        let last = caps
            .get(k + 1)
            .is_none_or(|n| n.kind != Target::Leaf || pose(n) != pose(f));
        if last {
            out.insert(f.index + 1);
        }
    }
    out
}

impl<O: AcquireObserver> LiveFit<O> {
    /// A live fit of `model` (with `spec`, on `channels`: empty = s, p when present, else
    /// total) for the run of `plan` into `out`, reporting through `inner`.
    pub fn new(
        inner: O,
        plan: &ScanPlan,
        out: &Path,
        model: Arc<dyn Model>,
        spec: FitSpec,
        channels: Vec<Channel>,
    ) -> Self {
        LiveFit {
            inner,
            model,
            spec,
            channels,
            reducer: LiveReducer::new(out, ReduceOptions::default()),
            out: out.to_path_buf(),
            boundaries: geometry_boundaries(plan),
            last: None,
            estimates: Vec::new(),
            final_fit: None,
            final_dataset: None,
            every_geometry: false,
        }
    }

    /// Warm start: the scalar estimates of the last fit that converged to a sane point (see
    /// [`LiveEstimate::is_sane_start`]), unless the user gave a start or fixed value; `None`
    /// when no earlier fit qualifies (the spec's own start is used).
    ///
    /// Early fits see few frames; one that lands on a degenerate plateau (σs so large the
    /// specular term vanishes, its standard error 1e12) must not seed every later fit.
    pub(super) fn warm_spec(&self) -> Option<FitSpec> {
        let e = self.estimates.iter().rev().find(|e| e.is_sane_start())?;
        let mut spec = self.spec.clone();
        for p in &e.params {
            let given = spec
                .start
                .iter()
                .chain(&spec.fixed)
                .any(|(n, _)| *n == p.name);
            if !given {
                spec.start.push((p.name.clone(), p.value));
            }
        }
        Some(spec)
    }

    /// The fit of `obs`: from the warm start when there is one; the final fit (`complete`)
    /// also from the spec's own start, keeping the lower χ² (so the result of the whole run
    /// does not depend on which partial fits happened to converge where).
    pub(super) fn fit_now(
        &self,
        obs: Vec<crate::problem::Observation>,
        complete: bool,
    ) -> Result<FitSummary, String> {
        let fit =
            |obs, spec: &FitSpec| fit_lm(self.model.clone(), obs, spec).map_err(|e| e.to_string());
        let Some(warm_spec) = self.warm_spec() else {
            return fit(obs, &self.spec);
        };
        if !complete {
            return fit(obs, &warm_spec);
        }
        match (fit(obs.clone(), &warm_spec), fit(obs, &self.spec)) {
            (Ok(w), Ok(c)) => {
                // Prefer the converged one; among equals, the lower χ².
                let better_cold =
                    (c.success && !w.success) || (c.success == w.success && c.chi2 < w.chi2);
                Ok(if better_cold { c } else { w })
            }
            (Ok(w), Err(_)) => Ok(w),
            (Err(_), c) => c,
        }
    }

    /// Reduce (prefix of `done` frames, or the whole run) and fit; record and report.
    fn estimate(&mut self, done: u64, total: u64, complete: bool) -> Option<FitSummary> {
        let t0 = Instant::now();
        let red = if complete {
            self.reducer.finish()
        } else {
            self.reducer.partial(done as usize)
        };
        let reduce_s = t0.elapsed().as_secs_f64();
        let mut e = LiveEstimate {
            frames_done: done,
            frames_total: total,
            complete,
            rows: 0,
            n_obs: 0,
            params: Vec::new(),
            per_band_values: 0,
            reduced_chi2: None,
            termination: String::new(),
            success: false,
            reduce_s,
            fit_s: 0.0,
            error: None,
        };
        let mut summary = None;
        match red {
            Err(err) => e.error = Some(format!("reduction: {err}")),
            Ok((ds, _)) => {
                e.rows = ds.len();
                let fit = ds
                    .check_model_geometry(self.model.as_ref())
                    .and_then(|()| observations_for(&ds, self.model.as_ref(), &self.channels))
                    .map_err(|err| err.to_string())
                    .and_then(|obs| {
                        e.n_obs = obs.len();
                        self.fit_now(obs, complete)
                    });
                match fit {
                    Err(err) => e.error = Some(format!("fit: {err}")),
                    Ok(f) => {
                        e.params = f
                            .params
                            .iter()
                            .filter(|p| !p.name.contains('[') && p.bound != "Fixed")
                            .cloned()
                            .collect();
                        e.per_band_values = f
                            .params
                            .iter()
                            .filter(|p| p.name.contains('[') && p.bound != "Fixed")
                            .count();
                        e.reduced_chi2 = f.reduced_chi2;
                        e.termination = f.termination.clone();
                        e.success = f.success;
                        e.fit_s = f.seconds;
                        summary = Some(f);
                    }
                }
                if complete {
                    self.final_dataset = Some(ds);
                }
            }
        }
        self.inner.notice(&estimate_line(&e, self.model.id()));
        self.last = Some((t0.elapsed().as_secs_f64(), Instant::now()));
        self.estimates.push(e);
        summary
    }

    /// After the run is complete: reduce all of it, fit, and write `RUN/fit_live.json`
    /// (atomically). Returns the final fit, if it could be made (the reason is in the last
    /// estimate otherwise).
    ///
    /// # Errors
    /// Writing the JSON file.
    pub fn finish(&mut self, total: u64) -> Result<Option<&FitSummary>, std::io::Error> {
        self.final_fit = self.estimate(total, total, true);
        self.write_json()?;
        Ok(self.final_fit.as_ref())
    }

    /// Write `RUN/fit_live.json` with the estimates so far.
    ///
    /// # Errors
    /// I/O errors.
    pub fn write_json(&self) -> Result<(), std::io::Error> {
        let chans = if self.channels.is_empty() {
            Vec::new()
        } else {
            self.channels.iter().map(|c| c.as_str()).collect()
        };
        let rec = LiveRecord {
            model: self.model.id(),
            channels: chans,
            estimates: &self.estimates,
            final_fit: self.final_fit.as_ref(),
        };
        let text = serde_json::to_string_pretty(&rec).map_err(std::io::Error::other)?;
        crate::data::write_atomic(&self.out.join(FIT_LIVE_JSON), text.as_bytes())
    }
}

/// The progress line of one estimate.
pub fn estimate_line(e: &LiveEstimate, model: &str) -> String {
    let head = format!(
        "fit {model} after {}/{} frames{}",
        e.frames_done,
        e.frames_total,
        if e.complete { " (complete run)" } else { "" }
    );
    if let Some(err) = &e.error {
        return format!("{head}: no estimate ({err})");
    }
    let ps: Vec<String> = e
        .params
        .iter()
        .map(crate::fit::FittedParam::brief)
        .collect();
    format!(
        "{head}, {} values: {}{}; chi2/dof = {}; {} (reduce {:.2} s, fit {:.2} s)",
        e.n_obs,
        ps.join(", "),
        if e.per_band_values > 0 {
            format!(" (+{} per-band values)", e.per_band_values)
        } else {
            String::new()
        },
        e.reduced_chi2
            .map(|r| format!("{r:.3}"))
            .unwrap_or_else(|| "n/a".into()),
        e.termination,
        e.reduce_s,
        e.fit_s
    )
}

impl<O: AcquireObserver> AcquireObserver for LiveFit<O> {
    fn manual(&mut self, step: &ManualStep, resuming: bool) -> Result<(), String> {
        self.inner.manual(step, resuming)
    }
    fn frame_done(&mut self, p: &Progress<'_>) -> ControlFlow<()> {
        let flow = self.inner.frame_done(p);
        // The last frame is fitted by `finish` (the whole run, DHRF included).
        if p.done < p.total && self.boundaries.contains(&p.done) {
            let due = self.every_geometry
                || self
                    .last
                    .is_none_or(|(took, ended)| ended.elapsed().as_secs_f64() >= took);
            if due {
                self.estimate(p.done, p.total, false);
            }
        }
        flow
    }
    fn notice(&mut self, message: &str) {
        self.inner.notice(message);
    }
}
