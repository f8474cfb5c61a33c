//! # Acquisition: scan plans, instrument drivers, and the RUN folder
//!
//! `cuticle acquire PLAN.toml --device sim|marlin:PORT --out RUN` runs a scan plan
//! ([`plan`]) on an instrument ([`Devices`]: the simulator [`sim`], or the thesis hardware —
//! the Marlin G-code board [`marlin`] and the LCTF file camera [`lctf`]) and writes a **RUN
//! folder**, the input of `cuticle reduce`. [`run_acquisition`] is resumable: run it again on
//! the same folder and it continues after the last complete frame.
//!
//! ```no_run
//! use cuticle::acquire::{load_plan, plan_estimate, run_acquisition, AutoObserver, Devices};
//! let plan = load_plan("datasets/plans/thesis-mirror.toml".as_ref())?
//!     .with_bands(&[460.0, 550.0, 660.0])?;
//! let e = plan_estimate(&plan);
//! println!("{} frames, {:.1} h, {:.1} GB", e.frames, e.duration_s / 3600.0, e.disk_bytes as f64 / 1e9);
//! let mut devices = Devices::simulated(&plan)?;
//! let s = run_acquisition(&plan, &mut devices, "RUN".as_ref(), &mut AutoObserver::default())?;
//! assert!(s.complete);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # The RUN folder contract
//!
//! Everything the reduction needs, and nothing it must guess. All angles in degrees, all
//! wavelengths in nm, numbers written in shortest round-trip form (full f64 precision).
//!
//! ```text
//! RUN/
//!   run.toml            what was measured (below)
//!   calibration.toml    the radiometric calibration (below)
//!   frames.csv          one row per completed frame, append-only
//!   frames/000000.csv   one 10-bit frame per row of frames.csv
//!   plan.toml           the effective plan (for resuming; the reduction may ignore it)
//!   journal.jsonl       per-frame integrity record (for resuming; the reduction may ignore it)
//!   fit_live.json       with `--fit MODEL`: every live estimate and the final fit ([`live`])
//! ```
//!
//! ## `RUN/run.toml`
//! ```toml
//! leaf_id = "pothos-01"          # from the plan
//! species = "Epipremnum aureum"  # from the plan
//! mode = "brf"                   # "brf" | "mirror"
//! calibration = "calibration.toml"   # path relative to the RUN folder
//! [camera]
//! width = 656                    # pixels per row (columns)
//! height = 494                   # rows
//! bit_depth = 10                 # DN range 0–1023
//! [roi]                          # region of interest at nadir (θr = 0)
//! centre_x = 328                 # column of the ROI centre (0-based)
//! centre_y = 247                 # row of the ROI centre (0-based)
//! width = 9                      # columns: centre_x − ⌊width/2⌋ … centre_x − ⌊width/2⌋ + width − 1
//! height = 9                     # rows at nadir, same rule around centre_y; the leaf's image
//!                                # shrinks vertically by cos θr (the pixel footprint grows
//!                                # as 1/cos θr), so at θr use about height·cos θr rows (SPEC §2)
//! ```
//! No other keys are written.
//!
//! ## `RUN/calibration.toml`
//! The layout the reduction reads (`src/reduce/run.rs`). Every table has its own wavelength
//! axis and is interpolated linearly in λ between its nodes (exact at a node; a band outside a
//! table is an error); gains and polarizer angles match exactly. The simulator writes every
//! table at the run's bands; a hardware run copies the laboratory file named by the plan's
//! `[instrument] calibration` (checked to cover every band, gain and angle before anything
//! moves). A comment line at the top names the source.
//! ```toml
//! dark_level_dn = 33.0               # B (DN) for frames without a dark frame of their gain and
//!                                    # exposure; written only when every band has one exposure
//!                                    # (simulator: B₀ + dark current × τe)
//! [[coefficient]]                    # one table per gain used
//! gain = 256.0                       # G, as in frames.csv
//! wavelength_nm = [460.0, 550.0, 660.0]
//! c = [...]                          # C(G, λ): W m⁻² sr⁻¹ nm⁻¹ per (DN s⁻¹), > 0
//! [polarizer]
//! wavelength_nm = [460.0, 550.0, 660.0]
//! transmission = [...]               # T(λ): film transmittance for unpolarized light, (0, 1]
//! alpha_deg = [0.0, 45.0, 90.0, 135.0]   # the plan's angles, as in frames.csv
//! adjust = [...]                     # A_adj(α) > 0, one per alpha_deg
//! [white_reference]
//! wavelength_nm = [460.0, 550.0, 660.0]
//! reflectance = [...]                # ρ_Ba(λ) of the BaSO₄ plate, (0, 1] (≈ 0.99)
//! ```
//! Unknown keys are an error for [`Calibration::from_toml`].
//!
//! ## `RUN/frames.csv`
//! Header `frame,kind,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,alpha_deg,gain,exposure_s,file`,
//! then one row per frame in frame order, `frame` = 0, 1, 2, … without gaps. `kind` is
//! `leaf`, `white` (BaSO₄ plate) or `dark` (lens capped). Angles and settings are the
//! **commanded (nominal)** values, so the four polarizer angles read exactly 0/45/90/135
//! (the realized ones, e.g. 45.6° on the 2.4° polarizer, are in the journal). `file` is the
//! frame's path relative to the RUN folder. A row is appended (and fsynced) only after its
//! frame file is complete, so a crash loses at most the frame in flight; a reader may meet a
//! last line without its newline while a run is in progress — ignore it.
//! - `leaf` rows: the geometry of the measurement. Mirror mode: θi = θr = θ, φ = 180.
//! - `white` rows: `theta_i_deg` is the lamp zenith of the reference (0 in the shipped plans:
//!   the L_Ba(0, λ) of (T5)); `theta_r_deg` the view; `phi_deg` 0 (BRF mode) or 180 (mirror).
//!   One white frame per (band, α) at the start of every block (every θr in BRF mode; once in
//!   mirror mode).
//! - `dark` rows: `dark_repeats` frames per distinct (gain, exposure_s) at the start of every
//!   block; geometry columns as for the white rows, `alpha_deg` the first α of the plan
//!   (irrelevant for dark frames).
//!
//! ## `RUN/frames/NNNNNN.csv`
//! 494 lines of 656 comma-separated integers 0–1023, `\n` line ends, no header; row 0 is the
//! top of the image. Written under a temporary name (`.NNNNNN.csv.tmp`), fsynced, then renamed.
//!
//! ## From frames to reflectance (what the reduction does; SPEC §2)
//! For a frame with gain G, exposure τe, band λ and angle α, and DN the ROI mean:
//! 1. B: the ROI mean of the `dark` frames with the same `gain` and `exposure_s` (the
//!    simulator's dark current makes B depend on τe), or `dark_level_dn` when there are none.
//! 2. (T26) L(λ, α) = C(G, λ)/τe · (DN − B) · A_adj(α) / (2 T(λ)). This is the radiance an
//!    ideal polarizer at α passes: L0 + L90 = L45 + L135 = I.
//! 3. White: L_Ba(θw, λ) = 2 · mean over the block's `white` frames of band λ of L(λ, α) (an
//!    unpolarized plate passes half at every α; BRF mode: (L0 + L45 + L90 + L135)/2, mirror:
//!    L0 + L90). With θw the white rows' `theta_i_deg`, L_Ba(0, λ) = L_Ba(θw, λ)/cos θw.
//! 4. (T5) L_id(θi, λ) = L_Ba(0, λ) cos θi / ρ_Ba(λ), θi of the leaf row.
//! 5. (T8) I = (L0 + L45 + L90 + L135)/2, Q = L0 − L90, U = L45 − L135; BRF = I / L_id,
//!    R^p = 2 L0 / L_id, R^s = 2 L90 / L_id (mirror mode has α = 0, 90 only: I = L0 + L90).
//!
//! The simulator renders DN by the exact inverse of these steps ([`sim`], derivation there):
//! DN = B(τe) + τe · L(λ, α) · 2T(λ) / (C(G, λ) · A_adj(α)), B(τe) = B₀ + dark current·τe, with
//! L(λ, α) = L_id (I + Q cos 2α + U sin 2α)/2 and (I, Q, U) = the model's (`brf`,
//! `stokes_q`, `stokes_u`), so a noiseless reduction recovers the model's `brf`, `brf_s`,
//! `brf_p`, `stokes_q`, `stokes_u` exactly up to the 10-bit rounding of each pixel
//! (|ΔDN| ≤ 0.5).
//!
//! ## `RUN/journal.jsonl` and `RUN/plan.toml` (resume bookkeeping)
//! One JSON object per frame, written and fsynced before its `frames.csv` row:
//! `{"frame", "kind", "file", "bytes", "fnv1a64", "saturated_px", "realized_deg": {axis: deg},
//! "unix_time_s"}`. `fnv1a64` is the FNV-1a 64 hash of the frame file ([`verify_run`] checks
//! them all). `plan.toml` is the effective plan (after `--bands`); a resume with a different
//! plan, band list or calibration is refused.

pub mod calibration;
pub mod device;
#[cfg(unix)]
pub mod emulator;
pub mod frame;
pub mod lctf;
pub mod live;
pub mod marlin;
pub mod plan;
pub mod rng;
pub mod run;
pub mod sim;

#[cfg(test)]
mod tests;

pub use calibration::{Calibration, CalibrationError};
pub use device::{
    Axis, AxisSet, Camera, DeviceError, Goniometer, ManualStage, ManualStep, Polarizer, Target,
};
pub use frame::{Frame, FrameError};
pub use live::{geometry_boundaries, LiveEstimate, LiveFit, FIT_LIVE_JSON};
pub use plan::{load_plan, parse_plan, plan_estimate, PlanError, PlanEstimate, ScanMode, ScanPlan};
pub use run::{
    progress_line, run_acquisition, verify_run, AcquireObserver, AcquireSummary, AcquisitionError,
    AutoObserver, ConsoleObserver, Devices, Progress, ProgressBar,
};
pub use sim::SimConfig;
