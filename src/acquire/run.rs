//! The acquisition loop and the RUN folder (contract: [module documentation](super)).

use super::calibration::Calibration;
use super::device::{
    Axis, AxisSet, Camera, DeviceError, Goniometer, ManualStage, ManualStep, OperatorStage,
    Polarizer, Target,
};
use super::frame::{Frame, BIT_DEPTH, DN_MAX, FRAME_HEIGHT, FRAME_WIDTH};
use super::lctf::LctfFileCamera;
use super::marlin::{Connect, Marlin, SerialConnect};
use super::plan::{schedule, FrameSpec, PlanError, ScanMode, ScanPlan, Step, FRAMES_CSV_HEADER};
use super::rng::fnv1a64;
use super::sim::{simulated_devices_with, Shadowed, SimConfig};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Seek, SeekFrom, Write};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime, UNIX_EPOCH};

/// The instrument a run drives.
pub struct Devices {
    /// Motorized axes.
    pub goniometer: Box<dyn Goniometer>,
    /// Camera polarizer.
    pub polarizer: Box<dyn Polarizer>,
    /// LCTF camera.
    pub camera: Box<dyn Camera>,
    /// What the operator does by hand.
    pub manual: Box<dyn ManualStage>,
    /// The radiometric calibration written to `RUN/calibration.toml`.
    pub calibration: Calibration,
    /// Where the calibration comes from (its comment line in `RUN/calibration.toml`).
    pub calibration_source: String,
    /// One line for logs (`simulator (leaf_brf_ct, seed 2017)`).
    pub description: String,
}

impl std::fmt::Debug for Devices {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Devices")
            .field("description", &self.description)
            .finish_non_exhaustive()
    }
}

fn sim_source(cfg: &SimConfig) -> String {
    format!(
        "the simulated instrument's truth (cuticle acquire, simulator seed {})",
        cfg.seed
    )
}

fn setup(e: impl std::fmt::Display) -> AcquisitionError {
    AcquisitionError::Setup(e.to_string())
}

impl Devices {
    /// The simulated instrument of the plan's `[simulator]` section.
    pub fn simulated(plan: &ScanPlan) -> Result<Devices, AcquisitionError> {
        Self::simulated_with(plan, &plan.simulator)
    }

    /// The simulated instrument with another configuration (e.g. [`SimConfig::noiseless`]).
    pub fn simulated_with(plan: &ScanPlan, cfg: &SimConfig) -> Result<Devices, AcquisitionError> {
        let (h, cal) = simulated_devices_with(plan, cfg)
            .map_err(|(k, m)| setup(format!("simulator.{k}: {m}")))?;
        Ok(Devices {
            goniometer: Box::new(h.clone()),
            polarizer: Box::new(h.clone()),
            camera: Box::new(h.clone()),
            manual: Box::new(h),
            calibration: cal,
            calibration_source: sim_source(cfg),
            description: format!("simulator ({}, seed {})", cfg.model_id(plan.mode), cfg.seed),
        })
    }

    /// The thesis hardware: the Marlin board on `port` (goniometer and polarizer), the LCTF
    /// file camera of the plan's `[lctf]` section, and the calibration file of
    /// `[instrument] calibration`.
    pub fn marlin(plan: &ScanPlan, port: &str) -> Result<Devices, AcquisitionError> {
        let path = plan.calibration_file.as_ref().ok_or_else(|| {
            setup("the plan names no `[instrument] calibration` file; a hardware run needs one")
        })?;
        let cal = Calibration::load(path).map_err(setup)?;
        let lctf = plan
            .lctf
            .as_ref()
            .ok_or_else(|| setup("the plan has no `[lctf]` section for the camera"))?;
        let camera = LctfFileCamera::new(lctf).map_err(setup)?;
        let connect = SerialConnect {
            path: port.to_string(),
            baud: plan.marlin.baud,
        };
        let board = Marlin::open(Box::new(connect), &plan.marlin, &plan.axes)
            .map_err(setup)?
            .shared();
        Ok(Devices {
            goniometer: Box::new(board.clone()),
            polarizer: Box::new(board),
            camera: Box::new(camera),
            manual: Box::new(OperatorStage),
            calibration: cal,
            calibration_source: format!("laboratory calibration {}", path.display()),
            description: format!("marlin {port} + LCTF files in {}", lctf.watch_dir),
        })
    }

    /// Motion through a Marlin link (real port or emulator) with the simulated camera rendering
    /// the positions the board reports: the whole serial path without optics.
    pub fn marlin_with_sim_camera(
        plan: &ScanPlan,
        connect: Box<dyn Connect>,
    ) -> Result<Devices, AcquisitionError> {
        let (h, cal) = simulated_devices_with(plan, &plan.simulator)
            .map_err(|(k, m)| setup(format!("simulator.{k}: {m}")))?;
        let desc = format!("marlin {} + simulated camera", connect.describe());
        let board = Marlin::open(connect, &plan.marlin, &plan.axes)
            .map_err(setup)?
            .shared();
        Ok(Devices {
            goniometer: Box::new(Shadowed::new(board.clone(), h.clone())),
            polarizer: Box::new(Shadowed::new(board, h.clone())),
            camera: Box::new(h.clone()),
            manual: Box::new(h),
            calibration: cal,
            calibration_source: sim_source(&plan.simulator),
            description: desc,
        })
    }

    /// From the CLI's `--device`: `sim`, `marlin:PORT`, or `marlin-sim:PORT` (motion on the
    /// port, frames simulated).
    pub fn from_spec(plan: &ScanPlan, spec: &str) -> Result<Devices, AcquisitionError> {
        if spec == "sim" {
            return Self::simulated(plan);
        }
        if let Some(port) = spec.strip_prefix("marlin:") {
            return Self::marlin(plan, port);
        }
        if let Some(port) = spec.strip_prefix("marlin-sim:") {
            let c = SerialConnect {
                path: port.to_string(),
                baud: plan.marlin.baud,
            };
            return Self::marlin_with_sim_camera(plan, Box::new(c));
        }
        Err(setup(format!(
            "unknown device `{spec}`: use `sim`, `marlin:PORT` or `marlin-sim:PORT`"
        )))
    }
}

/// Progress of a run, given to the observer after every frame.
#[derive(Clone, Copy, Debug)]
pub struct Progress<'a> {
    /// The frame just written.
    pub frame: &'a FrameSpec,
    /// Frames in the RUN folder now.
    pub done: u64,
    /// Frames of the plan.
    pub total: u64,
    /// Frames written by this call.
    pub written: u64,
    /// Seconds since this call started.
    pub elapsed_s: f64,
    /// Frames per second of this call.
    pub rate_fps: f64,
    /// Estimated seconds left at this rate.
    pub eta_s: f64,
    /// Saturated pixels (DN 1023) inside the ROI of this frame.
    pub saturated_px: u32,
}

/// What the loop reports to, and asks of, the person running it.
pub trait AcquireObserver {
    /// An operator step: return once it is done, or `Err(reason)` to stop (the run stays
    /// resumable). `resuming` is true when the step only re-establishes the state of an
    /// interrupted run.
    fn manual(&mut self, step: &ManualStep, resuming: bool) -> Result<(), String>;
    /// After each frame; `Break` stops the run cleanly (resumable).
    fn frame_done(&mut self, progress: &Progress<'_>) -> ControlFlow<()> {
        let _ = progress;
        ControlFlow::Continue(())
    }
    /// Something worth telling (resume, reconnects, saturation).
    fn notice(&mut self, message: &str) {
        let _ = message;
    }
}

/// Accepts every manual step (simulator, tests), keeps what it was told, and can stop after a
/// number of frames.
#[derive(Clone, Debug, Default)]
pub struct AutoObserver {
    /// Manual steps seen, with their `resuming` flag.
    pub steps: Vec<(ManualStep, bool)>,
    /// Notices seen.
    pub notices: Vec<String>,
    /// Stop after this many frames written by one call.
    pub stop_after: Option<u64>,
}

impl AcquireObserver for AutoObserver {
    fn manual(&mut self, step: &ManualStep, resuming: bool) -> Result<(), String> {
        self.steps.push((*step, resuming));
        Ok(())
    }
    fn frame_done(&mut self, p: &Progress<'_>) -> ControlFlow<()> {
        match self.stop_after {
            Some(n) if p.written >= n => ControlFlow::Break(()),
            _ => ControlFlow::Continue(()),
        }
    }
    fn notice(&mut self, message: &str) {
        self.notices.push(message.to_string());
    }
}

/// Progress on stderr; with `interactive`, each operator step waits for Enter (`q` stops).
///
/// The progress bar ([`progress_line`]: frames done, percentage, rate, time left; redrawn at
/// most once a second) is drawn only when [`ConsoleObserver::progress`] is set, which
/// [`ConsoleObserver::new`] does only when stderr is a terminal: a log file or a pipe gets
/// the operator steps and notices (resume, reconnects, live-fit estimates), not carriage-return
/// noise. Writes to a closed stderr are ignored (they never stop a run).
#[derive(Debug)]
pub struct ConsoleObserver {
    /// Ask on stdin at operator steps.
    pub interactive: bool,
    /// Draw the progress bar (default: stderr is a terminal; the CLI's `--quiet` clears it).
    pub progress: bool,
    last: Option<Instant>,
    /// A bar line is on screen without its newline.
    bar_open: bool,
}

impl ConsoleObserver {
    /// A console observer; the progress bar is on when stderr is a terminal.
    pub fn new(interactive: bool) -> Self {
        Self {
            interactive,
            progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
            last: None,
            bar_open: false,
        }
    }

    /// Write to stderr, ignoring errors (a closed terminal or pipe must not stop a run).
    fn say(&mut self, text: &str) {
        let mut e = std::io::stderr().lock();
        let _ = e.write_all(text.as_bytes());
        let _ = e.flush();
    }

    /// End an open bar line so that the next message starts on its own line.
    fn close_bar(&mut self) {
        if self.bar_open {
            self.bar_open = false;
            self.say("\n");
        }
    }
}

fn hms(s: f64) -> String {
    if !s.is_finite() {
        return "?".into();
    }
    let s = s.max(0.0) as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

/// The progress bar of [`ConsoleObserver`]: `[####      ] done/total frames (pct %), rate
/// frames/s, H:MM:SS left` (30 cells; no newline).
pub fn progress_line(p: &Progress<'_>) -> String {
    bar_text(p.done, p.total, p.rate_fps, p.eta_s)
}

/// `[####      ] done/total frames (pct %), rate frames/s, H:MM:SS left` (30 cells).
fn bar_text(done: u64, total: u64, rate_fps: f64, eta_s: f64) -> String {
    let frac = (done as f64 / total.max(1) as f64).clamp(0.0, 1.0);
    format!(
        "[{:<30}] {done}/{total} frames ({:.1} %), {rate_fps:.1} frames/s, {} left",
        "#".repeat((frac * 30.0) as usize),
        100.0 * frac,
        hms(eta_s)
    )
}

/// A progress bar on stderr for work counted in frames (`cuticle reduce`), safe to update
/// from several threads; redrawn at most 4 times a second, and only when enabled (the CLI
/// enables it when stderr is a terminal and `--quiet` is not given). Rate and time left are
/// measured from its creation.
#[derive(Debug)]
pub struct ProgressBar {
    label: &'static str,
    enabled: bool,
    start: Instant,
    /// Last redraw, and whether the final line was drawn.
    state: std::sync::Mutex<(Option<Instant>, bool)>,
}

impl ProgressBar {
    /// A bar titled `label` that draws only if `enabled`.
    pub fn new(label: &'static str, enabled: bool) -> Self {
        ProgressBar {
            label,
            enabled,
            start: Instant::now(),
            state: std::sync::Mutex::new((None, false)),
        }
    }

    /// The line for `done` of `total` frames after `elapsed_s` seconds (no newline).
    pub fn line(&self, done: usize, total: usize, elapsed_s: f64) -> String {
        let rate = if elapsed_s > 0.0 {
            done as f64 / elapsed_s
        } else {
            0.0
        };
        let eta = if rate > 0.0 {
            total.saturating_sub(done) as f64 / rate
        } else {
            f64::INFINITY
        };
        format!(
            "{} {}",
            self.label,
            bar_text(done as u64, total as u64, rate, eta)
        )
    }

    /// Report progress; draws when enabled and due (always at `done == total`, once).
    pub fn update(&self, done: usize, total: usize) {
        if !self.enabled {
            return;
        }
        let Ok(mut st) = self.state.lock() else {
            return;
        };
        let now = Instant::now();
        let last = done >= total;
        let due =
            st.0.is_none_or(|t| now - t >= std::time::Duration::from_millis(250));
        if st.1 || !(due || last) {
            return;
        }
        st.0 = Some(now);
        st.1 = last;
        let mut e = std::io::stderr().lock();
        let line = self.line(done, total, (now - self.start).as_secs_f64());
        let _ = write!(e, "\r{line}   {}", if last { "\n" } else { "" });
        let _ = e.flush();
    }
}

impl AcquireObserver for ConsoleObserver {
    fn manual(&mut self, step: &ManualStep, resuming: bool) -> Result<(), String> {
        self.close_bar();
        let pre = if resuming {
            "resume: check that you "
        } else {
            ""
        };
        if self.interactive {
            self.say(&format!("{pre}{step} — then press Enter (q to stop): "));
            let mut s = String::new();
            std::io::stdin()
                .read_line(&mut s)
                .map_err(|e| format!("stdin: {e}"))?;
            if s.trim().eq_ignore_ascii_case("q") {
                return Err("stopped by the operator".into());
            }
        } else {
            self.say(&format!("operator step: {pre}{step}\n"));
        }
        Ok(())
    }
    fn frame_done(&mut self, p: &Progress<'_>) -> ControlFlow<()> {
        if !self.progress {
            return ControlFlow::Continue(());
        }
        let now = Instant::now();
        if p.done == p.total
            || self
                .last
                .is_none_or(|t| now - t >= std::time::Duration::from_secs(1))
        {
            self.last = Some(now);
            let line = format!("\r{}   ", progress_line(p));
            self.say(&line);
            self.bar_open = true;
            if p.done == p.total {
                self.close_bar();
            }
        }
        ControlFlow::Continue(())
    }
    fn notice(&mut self, message: &str) {
        self.close_bar();
        self.say(&format!("{message}\n"));
    }
}

/// What a call of [`run_acquisition`] did.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct AcquireSummary {
    /// The RUN folder.
    pub out: PathBuf,
    /// Frames of the plan.
    pub total_frames: u64,
    /// Frames in the RUN folder now.
    pub frames_done: u64,
    /// Frames written by this call.
    pub written: u64,
    /// Frames that were already done when this call started (`Some` when resuming).
    pub resumed_from: Option<u64>,
    /// Whether every frame of the plan is done.
    pub complete: bool,
    /// Seconds this call took.
    pub elapsed_s: f64,
    /// Frames per second of this call.
    pub frames_per_s: f64,
    /// Frames with saturated pixels in the ROI.
    pub saturated_frames: u64,
    /// The devices.
    pub device: String,
}

/// Why a run stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum AcquisitionError {
    /// The plan is invalid.
    #[error(transparent)]
    Plan(#[from] PlanError),
    /// The devices could not be set up (simulator model, calibration, port, camera folder).
    #[error("device setup: {0}")]
    Setup(String),
    /// A device failed during the run; the RUN folder is consistent and resumable.
    #[error("{at}: {source} (the run can be resumed)")]
    Device {
        /// `frame 123` or `homing`, `before frame 123`.
        at: String,
        /// The device error.
        source: DeviceError,
    },
    /// Reading or writing the RUN folder failed.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        message: String,
    },
    /// The RUN folder belongs to another plan, calibration or leaf.
    #[error("{path}: {message}")]
    RunMismatch {
        /// The file that differs.
        path: String,
        /// What differs and what to do.
        message: String,
    },
    /// The RUN folder is damaged beyond the last frame in flight.
    #[error("{path}: {message}")]
    Corrupt {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
    /// The operator stopped at a manual step.
    #[error("stopped at frame {frame}: {reason} (the run can be resumed)")]
    Aborted {
        /// Next frame to take.
        frame: u64,
        /// The operator's reason.
        reason: String,
    },
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> AcquisitionError {
    AcquisitionError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn dev(at: String) -> impl FnOnce(DeviceError) -> AcquisitionError {
    move |source| AcquisitionError::Device { at, source }
}

/// The `run.toml` of a plan.
#[derive(serde::Serialize)]
struct RunToml<'a> {
    leaf_id: &'a str,
    species: &'a str,
    mode: &'a str,
    calibration: &'a str,
    camera: RunCamera,
    roi: RunRoi,
}

#[derive(serde::Serialize)]
struct RunCamera {
    width: u32,
    height: u32,
    bit_depth: u32,
}

#[derive(serde::Serialize)]
struct RunRoi {
    centre_x: u32,
    centre_y: u32,
    width: u32,
    height: u32,
}

/// Column of the ROI centre (the frame centre).
pub const ROI_CENTRE_X: u32 = (FRAME_WIDTH / 2) as u32;
/// Row of the ROI centre.
pub const ROI_CENTRE_Y: u32 = (FRAME_HEIGHT / 2) as u32;

fn run_toml_text(plan: &ScanPlan) -> String {
    let r = RunToml {
        leaf_id: &plan.leaf_id,
        species: &plan.species,
        mode: plan.mode.name(),
        calibration: "calibration.toml",
        camera: RunCamera {
            width: FRAME_WIDTH as u32,
            height: FRAME_HEIGHT as u32,
            bit_depth: BIT_DEPTH,
        },
        roi: RunRoi {
            centre_x: ROI_CENTRE_X,
            centre_y: ROI_CENTRE_Y,
            width: plan.roi_width_px,
            height: plan.roi_height_px,
        },
    };
    format!(
        "# RUN folder of cuticle acquire (contract: src/acquire/mod.rs).\n{}",
        toml::to_string(&r).unwrap_or_default()
    )
}

/// The ROI rectangle `(x0, y0, w, h)` at view zenith `theta_view_deg`: `roi_width_px` wide,
/// `roi_height_px · cos θ` (at least 1) high, centred on ([`ROI_CENTRE_X`], [`ROI_CENTRE_Y`]).
pub fn roi_rect(plan: &ScanPlan, theta_view_deg: f64) -> (usize, usize, usize, usize) {
    let w = plan.roi_width_px as usize;
    let h =
        ((plan.roi_height_px as f64 * theta_view_deg.to_radians().cos()).round() as usize).max(1);
    (
        ROI_CENTRE_X as usize - w / 2,
        ROI_CENTRE_Y as usize - h / 2,
        w,
        h,
    )
}

fn content(text: &str) -> String {
    text.lines()
        .filter(|l| !l.trim_start().starts_with('#'))
        .collect::<Vec<_>>()
        .join("\n")
}

/// [`crate::data::write_atomic`] with the acquisition's error.
fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), AcquisitionError> {
    crate::data::write_atomic(path, bytes).map_err(|e| io_err(path, e))
}

fn sync_dir(dir: &Path) -> Result<(), AcquisitionError> {
    // Make renames durable (POSIX); opening a directory for sync is not possible on Windows.
    #[cfg(unix)]
    {
        File::open(dir)
            .and_then(|d| d.sync_all())
            .map_err(|e| io_err(dir, e))?;
    }
    #[cfg(not(unix))]
    let _ = dir;
    Ok(())
}

/// Cut a file after its last newline; returns the kept complete lines.
fn complete_lines(path: &Path) -> Result<Vec<String>, AcquisitionError> {
    let bytes = std::fs::read(path).map_err(|e| io_err(path, e))?;
    let keep = bytes
        .iter()
        .rposition(|&b| b == b'\n')
        .map(|i| i + 1)
        .unwrap_or(0);
    if keep < bytes.len() {
        let f = OpenOptions::new()
            .write(true)
            .open(path)
            .map_err(|e| io_err(path, e))?;
        f.set_len(keep as u64).map_err(|e| io_err(path, e))?;
        f.sync_all().map_err(|e| io_err(path, e))?;
    }
    let text =
        String::from_utf8(bytes[..keep].to_vec()).map_err(|_| AcquisitionError::Corrupt {
            path: path.display().to_string(),
            message: "not UTF-8 text".into(),
        })?;
    Ok(text.lines().map(str::to_string).collect())
}

fn truncate_lines(path: &Path, lines: &[String], keep: usize) -> Result<(), AcquisitionError> {
    let len: usize = lines[..keep].iter().map(|l| l.len() + 1).sum();
    let f = OpenOptions::new()
        .write(true)
        .open(path)
        .map_err(|e| io_err(path, e))?;
    f.set_len(len as u64).map_err(|e| io_err(path, e))?;
    f.sync_all().map_err(|e| io_err(path, e))
}

/// The open RUN folder.
struct RunFiles {
    out: PathBuf,
    frames_dir: PathBuf,
    csv: File,
    journal: File,
    done: u64,
}

fn json_str(s: &str) -> String {
    serde_json::to_string(s).unwrap_or_else(|_| "\"\"".into())
}

impl RunFiles {
    fn prepare(
        plan: &ScanPlan,
        cal: &Calibration,
        cal_source: &str,
        out: &Path,
    ) -> Result<RunFiles, AcquisitionError> {
        let frames_dir = out.join("frames");
        let csv_path = out.join("frames.csv");
        let journal_path = out.join("journal.jsonl");
        let run_text = run_toml_text(plan);
        let cal_text = cal.to_toml_with_source(cal_source);
        let plan_text = plan.to_toml();
        let fixed = [
            ("run.toml", &run_text),
            ("calibration.toml", &cal_text),
            ("plan.toml", &plan_text),
        ];
        let exists = csv_path.exists();
        if !exists {
            if out.exists() {
                let non_empty = std::fs::read_dir(out)
                    .map_err(|e| io_err(out, e))?
                    .next()
                    .is_some();
                if non_empty {
                    return Err(AcquisitionError::RunMismatch {
                        path: out.display().to_string(),
                        message: "exists, is not empty and has no frames.csv: not a RUN folder \
                                  (choose a new --out)"
                            .into(),
                    });
                }
            }
            std::fs::create_dir_all(&frames_dir).map_err(|e| io_err(&frames_dir, e))?;
            for (name, text) in fixed {
                write_atomic(&out.join(name), text.as_bytes())?;
            }
            write_atomic(&journal_path, b"")?;
            // frames.csv last: its presence marks a RUN folder.
            write_atomic(&csv_path, format!("{FRAMES_CSV_HEADER}\n").as_bytes())?;
            sync_dir(out)?;
        } else {
            for (name, text) in fixed {
                let p = out.join(name);
                let have = std::fs::read_to_string(&p).map_err(|e| io_err(&p, e))?;
                if content(&have) != content(text) {
                    return Err(AcquisitionError::RunMismatch {
                        path: p.display().to_string(),
                        message: ("differs from what this plan and device would write; the RUN \
                             folder was made by another plan, band list or instrument (resume \
                             with the same plan and --bands, or choose a new --out)")
                            .into(),
                    });
                }
            }
            std::fs::create_dir_all(&frames_dir).map_err(|e| io_err(&frames_dir, e))?;
        }
        let lines = complete_lines(&csv_path)?;
        let corrupt = |line: usize, m: String| AcquisitionError::Corrupt {
            path: format!("{}:{line}", csv_path.display()),
            message: m,
        };
        if lines.first().map(String::as_str) != Some(FRAMES_CSV_HEADER) {
            return Err(corrupt(1, format!("header is not `{FRAMES_CSV_HEADER}`")));
        }
        let done = (lines.len() - 1) as u64;
        if done > plan.total_frames() {
            return Err(corrupt(
                lines.len(),
                format!("{done} frames, but the plan has {}", plan.total_frames()),
            ));
        }
        if done > 0 {
            // Every recorded row must be the plan's row for that frame.
            let mut i = 1usize;
            for step in schedule(plan) {
                if let Step::Capture(f) = step {
                    if f.index >= done {
                        break;
                    }
                    let want = f.csv_row();
                    if lines[i] != want {
                        return Err(corrupt(
                            i + 1,
                            format!("`{}` is not the plan's row `{want}`", lines[i]),
                        ));
                    }
                    i += 1;
                }
            }
        }
        // The journal is written before frames.csv: it may hold one more (in-flight) frame.
        let jl = complete_lines(&journal_path)?;
        if (jl.len() as u64) < done {
            return Err(AcquisitionError::Corrupt {
                path: journal_path.display().to_string(),
                message: format!("{} entries for {done} frames in frames.csv", jl.len()),
            });
        }
        if jl.len() as u64 > done {
            truncate_lines(&journal_path, &jl, done as usize)?;
        }
        // Check the last frames' files against their hashes.
        for k in done.saturating_sub(3)..done {
            let entry: serde_json::Value =
                serde_json::from_str(&jl[k as usize]).map_err(|e| AcquisitionError::Corrupt {
                    path: format!("{}:{}", journal_path.display(), k + 1),
                    message: e.to_string(),
                })?;
            verify_entry(out, k, &entry)?;
        }
        // Temporary frames of an interrupted write.
        if let Ok(rd) = std::fs::read_dir(&frames_dir) {
            for e in rd.flatten() {
                if e.file_name().to_string_lossy().ends_with(".tmp") {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
        let open = |p: &Path| {
            let mut f = OpenOptions::new()
                .append(true)
                .open(p)
                .map_err(|e| io_err(p, e))?;
            f.seek(SeekFrom::End(0)).map_err(|e| io_err(p, e))?;
            Ok::<File, AcquisitionError>(f)
        };
        Ok(RunFiles {
            out: out.to_path_buf(),
            frames_dir,
            csv: open(&csv_path)?,
            journal: open(&journal_path)?,
            done,
        })
    }

    fn write(
        &mut self,
        f: &FrameSpec,
        frame: &Frame,
        realized: &AxisSet,
        saturated: u32,
    ) -> Result<(), AcquisitionError> {
        let bytes = frame.to_csv_bytes();
        let hash = fnv1a64(&bytes);
        let name = f.file();
        let path = self.out.join(&name);
        let tmp = self.frames_dir.join(format!(".{:06}.csv.tmp", f.index));
        {
            let mut t = File::create(&tmp).map_err(|e| io_err(&tmp, e))?;
            t.write_all(&bytes).map_err(|e| io_err(&tmp, e))?;
            t.sync_all().map_err(|e| io_err(&tmp, e))?;
        }
        std::fs::rename(&tmp, &path).map_err(|e| io_err(&path, e))?;
        sync_dir(&self.frames_dir)?;
        let pos: Vec<String> = realized
            .iter()
            .map(|(a, v)| format!("{}:{}", json_str(a.name()), v))
            .collect();
        let t = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map(|d| d.as_secs_f64())
            .unwrap_or(0.0);
        let line = format!(
            "{{\"frame\":{},\"kind\":{},\"file\":{},\"bytes\":{},\"fnv1a64\":\"{hash:016x}\",\
             \"saturated_px\":{saturated},\"realized_deg\":{{{}}},\"unix_time_s\":{t}}}\n",
            f.index,
            json_str(f.kind.name()),
            json_str(&name),
            bytes.len(),
            pos.join(",")
        );
        let jp = self.out.join("journal.jsonl");
        self.journal
            .write_all(line.as_bytes())
            .and_then(|_| self.journal.sync_data())
            .map_err(|e| io_err(&jp, e))?;
        let cp = self.out.join("frames.csv");
        self.csv
            .write_all(format!("{}\n", f.csv_row()).as_bytes())
            .and_then(|_| self.csv.sync_data())
            .map_err(|e| io_err(&cp, e))?;
        self.done = f.index + 1;
        Ok(())
    }
}

fn verify_entry(out: &Path, k: u64, entry: &serde_json::Value) -> Result<(), AcquisitionError> {
    let jp = out.join("journal.jsonl");
    let bad = |m: String| AcquisitionError::Corrupt {
        path: format!("{}:{}", jp.display(), k + 1),
        message: m,
    };
    if entry.get("frame").and_then(|v| v.as_u64()) != Some(k) {
        return Err(bad(format!("entry is not for frame {k}")));
    }
    let file = entry
        .get("file")
        .and_then(|v| v.as_str())
        .ok_or_else(|| bad("no `file`".into()))?;
    let want = entry
        .get("fnv1a64")
        .and_then(|v| v.as_str())
        .ok_or_else(|| bad("no `fnv1a64`".into()))?;
    let p = out.join(file);
    let bytes = std::fs::read(&p).map_err(|e| bad(format!("{}: {e}", p.display())))?;
    let got = format!("{:016x}", fnv1a64(&bytes));
    if got != want {
        return Err(bad(format!(
            "{} has hash {got}, the journal recorded {want}: the frame file is damaged",
            p.display()
        )));
    }
    Ok(())
}

/// Check every frame file of a RUN folder against the journal's size and hash; returns the
/// number of frames verified.
pub fn verify_run(out: &Path) -> Result<u64, AcquisitionError> {
    let jp = out.join("journal.jsonl");
    let text = std::fs::read_to_string(&jp).map_err(|e| io_err(&jp, e))?;
    let mut n = 0u64;
    for (k, line) in text.lines().enumerate() {
        let entry: serde_json::Value =
            serde_json::from_str(line).map_err(|e| AcquisitionError::Corrupt {
                path: format!("{}:{}", jp.display(), k + 1),
                message: e.to_string(),
            })?;
        verify_entry(out, k as u64, &entry)?;
        n += 1;
    }
    Ok(n)
}

/// Run (or resume) a scan into the RUN folder `out`.
///
/// A fresh `out` (absent or empty) gets `run.toml`, `calibration.toml`, `plan.toml`, an empty
/// `journal.jsonl` and the `frames.csv` header. An existing RUN folder is resumed: it must
/// have been written by the same plan (bands included) and calibration; its frames are checked
/// row by row against the plan, a partial last line is cut, the last frames' hashes are
/// verified, and the scan continues after the last complete frame, re-establishing the
/// operator state (θr, target) and the axes through the observer and the devices. With the
/// simulator the result is bit-identical to an uninterrupted run (the `unix_time_s` of the
/// journal aside).
pub fn run_acquisition(
    plan: &ScanPlan,
    devices: &mut Devices,
    out: &Path,
    observer: &mut dyn AcquireObserver,
) -> Result<AcquireSummary, AcquisitionError> {
    let t0 = Instant::now();
    let total = plan.total_frames();
    let bands: Vec<(f64, f64)> = plan
        .bands
        .iter()
        .map(|b| (b.wavelength_nm, b.gain))
        .collect();
    devices
        .calibration
        .covers("calibration", &bands, &plan.alpha_deg)
        .map_err(setup)?;
    let mut run = RunFiles::prepare(plan, &devices.calibration, &devices.calibration_source, out)?;
    let done0 = run.done;
    let summary = |run: &RunFiles, written: u64, sat: u64| {
        let el = t0.elapsed().as_secs_f64();
        AcquireSummary {
            out: out.to_path_buf(),
            total_frames: total,
            frames_done: run.done,
            written,
            resumed_from: (done0 > 0).then_some(done0),
            complete: run.done == total,
            elapsed_s: el,
            frames_per_s: if el > 0.0 { written as f64 / el } else { 0.0 },
            saturated_frames: sat,
            device: devices.description.clone(),
        }
    };
    if done0 == total {
        observer.notice(&format!(
            "{}: all {total} frames are already done",
            out.display()
        ));
        return Ok(summary(&run, 0, 0));
    }
    let resuming = done0 > 0;
    if resuming {
        observer.notice(&format!(
            "resuming {}: {done0} of {total} frames are done; continuing at frame {done0}",
            out.display()
        ));
    }
    let abort = |frame: u64| move |reason: String| AcquisitionError::Aborted { frame, reason };
    observer
        .manual(&ManualStep::Home, resuming)
        .map_err(abort(done0))?;
    devices
        .manual
        .performed(&ManualStep::Home)
        .map_err(dev("homing".into()))?;
    devices.goniometer.home().map_err(dev("homing".into()))?;
    let mut realized = AxisSet::new();
    let mut live = !resuming;
    let mut pend_axes: BTreeMap<Axis, f64> = BTreeMap::new();
    let mut pend_target: Option<Target> = None;
    let mut pend_move = AxisSet::new();
    let mut pend_alpha: Option<f64> = None;
    let (mut band, mut gain, mut exposure) = (None::<f64>, None::<f64>, None::<f64>);
    let mut written = 0u64;
    let mut saturated_frames = 0u64;
    let mut view = 0.0f64;
    for step in schedule(plan) {
        match step {
            Step::Manual(m) => {
                if let ManualStep::SetAxis { axis, deg } = m {
                    if axis == Axis::ViewZenith {
                        view = deg;
                    }
                }
                if live {
                    let next = run.done;
                    observer.manual(&m, false).map_err(abort(next))?;
                    devices
                        .manual
                        .performed(&m)
                        .map_err(dev(format!("before frame {next}")))?;
                    if let ManualStep::SetAxis { axis, deg } = m {
                        realized.set(axis, deg);
                    }
                } else {
                    match m {
                        ManualStep::SetAxis { axis, deg } => {
                            pend_axes.insert(axis, deg);
                        }
                        ManualStep::Present(t) => pend_target = Some(t),
                        ManualStep::Home => {}
                    }
                }
            }
            Step::Move(t) => {
                if let Some(v) = t.get(Axis::ViewZenith).or(t.get(Axis::Base)) {
                    view = v;
                }
                if live {
                    let at = format!("before frame {}", run.done);
                    let r = devices.goniometer.move_to(&t).map_err(dev(at))?;
                    realized.merge(&r);
                } else {
                    pend_move.merge(&t);
                }
            }
            Step::Polarizer(a) => {
                if live {
                    let at = format!("before frame {}", run.done);
                    let r = devices.polarizer.set_angle(a).map_err(dev(at))?;
                    realized.set(Axis::Polarizer, r);
                } else {
                    pend_alpha = Some(a);
                }
            }
            Step::Capture(f) => {
                if f.index < done0 {
                    continue;
                }
                let at = || format!("frame {}", f.index);
                if !live {
                    for (&axis, &deg) in &pend_axes {
                        let m = ManualStep::SetAxis { axis, deg };
                        observer.manual(&m, true).map_err(abort(f.index))?;
                        devices.manual.performed(&m).map_err(dev(at()))?;
                        realized.set(axis, deg);
                    }
                    if let Some(t) = pend_target {
                        let m = ManualStep::Present(t);
                        observer.manual(&m, true).map_err(abort(f.index))?;
                        devices.manual.performed(&m).map_err(dev(at()))?;
                    }
                    if !pend_move.is_empty() {
                        let r = devices.goniometer.move_to(&pend_move).map_err(dev(at()))?;
                        realized.merge(&r);
                    }
                    if let Some(a) = pend_alpha {
                        let r = devices.polarizer.set_angle(a).map_err(dev(at()))?;
                        realized.set(Axis::Polarizer, r);
                    }
                    live = true;
                }
                if band != Some(f.wavelength_nm) {
                    devices.camera.tune(f.wavelength_nm).map_err(dev(at()))?;
                    band = Some(f.wavelength_nm);
                }
                if gain != Some(f.gain) {
                    devices.camera.set_gain(f.gain).map_err(dev(at()))?;
                    gain = Some(f.gain);
                }
                if exposure != Some(f.exposure_s) {
                    devices
                        .camera
                        .set_exposure(f.exposure_s)
                        .map_err(dev(at()))?;
                    exposure = Some(f.exposure_s);
                }
                let frame = devices.camera.capture(f.index).map_err(dev(at()))?;
                if !frame.is_camera_size() {
                    return Err(AcquisitionError::Device {
                        at: at(),
                        source: DeviceError::BadFrame {
                            device: devices.description.clone(),
                            message: format!(
                                "{} × {} frame, the camera is {FRAME_WIDTH} × {FRAME_HEIGHT}",
                                frame.width(),
                                frame.height()
                            ),
                        },
                    });
                }
                let (x0, y0, w, h) = roi_rect(
                    plan,
                    if plan.mode == ScanMode::Mirror {
                        f.theta_r_deg
                    } else {
                        view
                    },
                );
                let sat = frame
                    .rect_stats(x0, y0, w, h)
                    .map(|s| s.saturated)
                    .unwrap_or(0);
                run.write(&f, &frame, &realized, sat)?;
                written += 1;
                if sat > 0 && f.kind != Target::Dark {
                    saturated_frames += 1;
                    if saturated_frames <= 5 {
                        observer.notice(&format!(
                            "frame {}: {sat} ROI pixels at DN {DN_MAX} (saturated); shorten \
                             the exposure of {} nm",
                            f.index, f.wavelength_nm
                        ));
                    }
                }
                for e in devices.goniometer.take_events() {
                    observer.notice(&e);
                }
                let el = t0.elapsed().as_secs_f64();
                let rate = if el > 0.0 { written as f64 / el } else { 0.0 };
                let p = Progress {
                    frame: &f,
                    done: run.done,
                    total,
                    written,
                    elapsed_s: el,
                    rate_fps: rate,
                    eta_s: if rate > 0.0 {
                        (total - run.done) as f64 / rate
                    } else {
                        f64::INFINITY
                    },
                    saturated_px: sat,
                };
                if observer.frame_done(&p).is_break() {
                    return Ok(summary(&run, written, saturated_frames));
                }
            }
        }
    }
    Ok(summary(&run, written, saturated_frames))
}
