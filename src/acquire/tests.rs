//! End-to-end tests of the acquisition chain: RUN folders from the simulator, resume after an
//! interruption (clean stop, simulated crash debris, SIGKILL of a child process), and the
//! serial driver against the emulated firmware with every fault.

use super::calibration::Calibration;
use super::device::{Axis, AxisSet, DeviceError, Goniometer, Polarizer, Target};
use super::frame::{Frame, FRAME_HEIGHT, FRAME_WIDTH};
use super::plan::{parse_plan, ScanMode, ScanPlan};
use super::run::{roi_rect, run_acquisition, verify_run, AutoObserver, Devices};
use super::sim::SimConfig;
use crate::registry::Registry;
use cuticle_models::model::Geometry;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

const PLANS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/datasets/plans");

fn tmp(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cuticle-acq-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn plan_text(file: &str, edits: &[(&str, &str)]) -> String {
    let mut t = std::fs::read_to_string(Path::new(PLANS).join(file)).unwrap();
    for (a, b) in edits {
        assert!(t.contains(a), "{a}");
        t = t.replace(a, b);
    }
    t
}

/// A mirror plan of 5 angles × 2 α × 3 bands + 6 white + 1 dark = 37 frames.
fn mini_mirror_text() -> String {
    plan_text(
        "thesis-mirror.toml",
        &[(
            "theta_deg = { start = 3.6, stop = 68.4, step = 1.8 }",
            "theta_deg = { start = 9, stop = 45, step = 9 }",
        )],
    )
}

fn mini_mirror() -> ScanPlan {
    parse_plan(
        &mini_mirror_text(),
        &Path::new(PLANS).join("mini-mirror.toml"),
    )
    .unwrap()
    .with_bands(&[460.0, 550.0, 660.0])
    .unwrap()
}

/// A BRF plan: θi {0, 48} × φ {30, 180} × 4 α × 3 bands for θr {0, 48}: 2 × (48 + 12 + 1).
fn mini_brf() -> ScanPlan {
    let t = plan_text(
        "thesis-brf.toml",
        &[
            (
                "theta_i_deg = { start = 0, stop = 72, step = 12 }",
                "theta_i_deg = [0, 48]",
            ),
            (
                "phi_deg = { start = 10, stop = 180, step = 10 }",
                "phi_deg = [30, 180]",
            ),
            (
                "theta_r_deg = [0, 12, 24, 36, 42, 48, 54, 60, 66, 72]",
                "theta_r_deg = [0, 48]",
            ),
        ],
    );
    parse_plan(&t, &Path::new(PLANS).join("mini-brf.toml"))
        .unwrap()
        .with_bands(&[460.0, 550.0, 660.0])
        .unwrap()
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p.strip_prefix(dir).unwrap().to_path_buf());
            }
        }
    }
    out.sort();
    out
}

fn journal_without_time(p: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(p)
        .unwrap()
        .lines()
        .map(|l| {
            let mut v: serde_json::Value = serde_json::from_str(l).unwrap();
            v.as_object_mut().unwrap().remove("unix_time_s");
            v
        })
        .collect()
}

/// Same files, same bytes (the journal's wall-clock times aside).
fn assert_same_run(a: &Path, b: &Path) {
    let (fa, fb) = (files(a), files(b));
    assert_eq!(fa, fb, "file lists differ");
    for f in &fa {
        if f == Path::new("journal.jsonl") {
            assert_eq!(
                journal_without_time(&a.join(f)),
                journal_without_time(&b.join(f))
            );
        } else {
            let (x, y) = (
                std::fs::read(a.join(f)).unwrap(),
                std::fs::read(b.join(f)).unwrap(),
            );
            assert!(x == y, "{} differs", f.display());
        }
    }
}

fn full_run(plan: &ScanPlan, out: &Path) {
    let mut dev = Devices::simulated(plan).unwrap();
    let s = run_acquisition(plan, &mut dev, out, &mut AutoObserver::default()).unwrap();
    assert!(s.complete && s.written == plan.total_frames(), "{s:?}");
}

#[derive(Debug)]
struct Row {
    kind: String,
    ti: f64,
    tr: f64,
    phi: f64,
    wl: f64,
    alpha: f64,
    gain: f64,
    exp: f64,
    file: String,
}

fn rows(run: &Path) -> Vec<Row> {
    let text = std::fs::read_to_string(run.join("frames.csv")).unwrap();
    let mut it = text.lines();
    assert_eq!(
        it.next().unwrap(),
        "frame,kind,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,alpha_deg,gain,exposure_s,file"
    );
    it.enumerate()
        .map(|(k, l)| {
            let c: Vec<&str> = l.split(',').collect();
            assert_eq!(c.len(), 10);
            assert_eq!(c[0].parse::<usize>().unwrap(), k);
            let f = |i: usize| c[i].parse::<f64>().unwrap();
            Row {
                kind: c[1].into(),
                ti: f(2),
                tr: f(3),
                phi: f(4),
                wl: f(5),
                alpha: f(6),
                gain: f(7),
                exp: f(8),
                file: c[9].into(),
            }
        })
        .collect()
}

/// A reference reduction that follows the contract of `mod.rs` step by step and compares
/// with the model, within the rigorous bound of the 10-bit rounding (noiseless simulator).
fn reduce_and_compare(plan: &ScanPlan, run: &Path) -> usize {
    let cal = Calibration::from_toml(
        &std::fs::read_to_string(run.join("calibration.toml")).unwrap(),
        "c",
    )
    .unwrap();
    let reg = Registry::builtin().unwrap();
    let model = reg.get(plan.simulator.model_id(plan.mode)).unwrap();
    let outs: Vec<&str> = model.outputs().iter().map(|o| o.name).collect();
    let rows = rows(run);
    let mut dark: BTreeMap<(u64, u64), f64> = BTreeMap::new();
    let mut white: BTreeMap<(u64, u64), (f64, f64)> = BTreeMap::new(); // (L, L per DN)
                                                                       // Per leaf geometry: (α, L, L per DN) and the white reference current at that time.
    type Group = (Vec<(f64, f64, f64)>, Vec<(f64, f64)>);
    let mut groups: BTreeMap<[u64; 4], Group> = BTreeMap::new();
    let mut checked = 0;
    for r in &rows {
        let bytes = std::fs::read(run.join(&r.file)).unwrap();
        let f = Frame::parse_csv(&bytes, &r.file).unwrap();
        let (x0, y0, w, h) = roi_rect(plan, r.tr);
        let st = f.rect_stats(x0, y0, w, h).unwrap();
        let key = (r.gain.to_bits(), r.exp.to_bits());
        if r.kind == "dark" {
            dark.insert(key, st.mean);
            continue;
        }
        let b = dark.get(&key).copied().or(cal.dark_level_dn).unwrap();
        let l = cal
            .radiance(st.mean, b, r.exp, r.gain, r.wl, r.alpha)
            .unwrap();
        let per_dn = cal
            .radiance(b + 1.0, b, r.exp, r.gain, r.wl, r.alpha)
            .unwrap();
        if r.kind == "white" {
            white.insert((r.wl.to_bits(), r.alpha.to_bits()), (l, per_dn));
            continue;
        }
        let ws: Vec<(f64, f64)> = plan
            .alpha_deg
            .iter()
            .map(|&a| white[&(r.wl.to_bits(), a.to_bits())])
            .collect();
        let g = groups
            .entry([
                r.ti.to_bits(),
                r.tr.to_bits(),
                r.phi.to_bits(),
                r.wl.to_bits(),
            ])
            .or_default();
        g.0.push((r.alpha, l, per_dn));
        g.1 = ws;
    }
    for (k, (ls, ws)) in &groups {
        let [ti, tr, phi, wl] = k.map(f64::from_bits);
        assert_eq!(ls.len(), plan.alpha_deg.len());
        let get = |a: f64| ls.iter().find(|x| x.0 == a).copied().unwrap();
        // L_Ba(0) = 2 mean_α L_white(α); L_id = L_Ba(0) cos θi / ρ_Ba.
        let l_ba0 = 2.0 * ws.iter().map(|w| w.0).sum::<f64>() / ws.len() as f64;
        let white_rel = ws.iter().map(|w| 0.5 * w.1 / w.0).fold(0.0, f64::max);
        let rho = cal.white_reflectance(wl).unwrap();
        let l_id = l_ba0 * ti.to_radians().cos() / rho;
        let (l0, l90) = (get(0.0), get(90.0));
        let (i, q, di, dq) = if plan.mode == ScanMode::Brf {
            let (l45, l135) = (get(45.0), get(135.0));
            (
                (l0.1 + l45.1 + l90.1 + l135.1) / 2.0,
                l0.1 - l90.1,
                0.25 * (l0.2 + l45.2 + l90.2 + l135.2),
                0.5 * (l0.2 + l90.2),
            )
        } else {
            (
                l0.1 + l90.1,
                l0.1 - l90.1,
                0.5 * (l0.2 + l90.2),
                0.5 * (l0.2 + l90.2),
            )
        };
        let (brf, qn) = (i / l_id, q / l_id);
        // Model values at this geometry and band.
        let g = Geometry::from_deg(ti, tr, phi, wl);
        let p: Vec<f64> = model
            .params()
            .iter()
            .map(|s| {
                plan.simulator
                    .params
                    .get(s.name)
                    .map(|v| v.at(wl).unwrap())
                    .unwrap_or(s.default)
            })
            .collect();
        let mut out = vec![0.0; outs.len()];
        model.eval(&p, &[g], &mut out).unwrap();
        let o = |n: &str| out[outs.iter().position(|x| *x == n).unwrap()];
        let want_brf = if outs.contains(&"brf") {
            o("brf")
        } else {
            0.5 * (o("brf_s") + o("brf_p"))
        };
        let want_q = 0.5 * (o("brf_p") - o("brf_s"));
        let tol_i = di / l_id + want_brf.abs() * white_rel * 1.01 + 1e-12;
        let tol_q = dq / l_id + want_q.abs() * white_rel * 1.01 + 1e-12;
        assert!(
            (brf - want_brf).abs() <= tol_i,
            "{k:?}: BRF {brf} vs {want_brf} (±{tol_i})"
        );
        assert!(
            (qn - want_q).abs() <= tol_q,
            "{k:?}: Q {qn} vs {want_q} (±{tol_q})"
        );
        // Channels: R^p = 2 L0 / L_id, R^s = 2 L90 / L_id.
        let tol_ch = 1.0 * l0.2.max(l90.2) / l_id + want_brf.abs().max(1.0) * white_rel * 2.1;
        assert!((2.0 * l0.1 / l_id - o("brf_p")).abs() <= tol_ch);
        assert!((2.0 * l90.1 / l_id - o("brf_s")).abs() <= tol_ch);
        if plan.mode == ScanMode::Brf {
            let u = (get(45.0).1 - get(135.0).1) / l_id;
            let du =
                0.5 * (get(45.0).2 + get(135.0).2) / l_id + o("stokes_u").abs() * white_rel * 1.01;
            assert!(
                (u - o("stokes_u")).abs() <= du + 1e-12,
                "U {u} vs {}",
                o("stokes_u")
            );
            assert!((qn - o("stokes_q")).abs() <= tol_q);
        }
        checked += 1;
    }
    checked
}

#[test]
fn acquire_short_sim_run_writes_the_run_contract() {
    let plan = mini_brf();
    let out = tmp("short");
    full_run(&plan, &out);
    // run.toml: exactly the contract's keys.
    let rt: toml::Table = std::fs::read_to_string(out.join("run.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let keys: Vec<&str> = rt.keys().map(|k| k.as_str()).collect();
    assert_eq!(
        keys,
        ["calibration", "camera", "leaf_id", "mode", "roi", "species"]
    );
    assert_eq!(rt["mode"].as_str(), Some("brf"));
    assert_eq!(rt["leaf_id"].as_str(), Some("pothos-01"));
    assert_eq!(rt["calibration"].as_str(), Some("calibration.toml"));
    let cam = rt["camera"].as_table().unwrap();
    assert_eq!(cam["width"].as_integer(), Some(656));
    assert_eq!(cam["height"].as_integer(), Some(494));
    assert_eq!(cam["bit_depth"].as_integer(), Some(10));
    assert_eq!(cam.len(), 3);
    let roi = rt["roi"].as_table().unwrap();
    assert_eq!(roi.len(), 4);
    assert_eq!(
        (roi["centre_x"].as_integer(), roi["centre_y"].as_integer()),
        (Some(328), Some(247))
    );
    assert_eq!(
        (roi["width"].as_integer(), roi["height"].as_integer()),
        (Some(9), Some(9))
    );
    // calibration.toml: strict parse, the run's bands, gain and angles.
    let cal = Calibration::from_toml(
        &std::fs::read_to_string(out.join("calibration.toml")).unwrap(),
        "calibration.toml",
    )
    .unwrap();
    assert_eq!(cal.coefficient.len(), 1);
    assert_eq!(cal.coefficient[0].gain, 256.0);
    assert_eq!(cal.coefficient[0].wavelength_nm, [460.0, 550.0, 660.0]);
    let pol = cal.polarizer.as_ref().unwrap();
    assert_eq!(pol.alpha_deg, [0.0, 45.0, 90.0, 135.0]);
    assert_eq!(pol.wavelength_nm, [460.0, 550.0, 660.0]);
    assert_eq!(cal.white_reference.wavelength_nm, [460.0, 550.0, 660.0]);
    // One exposure for every band: B(τe) = B₀ + d·τe = 32 + 5 × 0.2.
    assert_eq!(cal.dark_level_dn, Some(33.0));
    // frames.csv: every frame once, in order, with its file.
    let rs = rows(&out);
    assert_eq!(rs.len() as u64, plan.total_frames());
    assert_eq!(rs.len(), 2 * (2 * 2 * 4 * 3 + 4 * 3 + 1));
    let kinds = |k: &str| rs.iter().filter(|r| r.kind == k).count();
    assert_eq!((kinds("leaf"), kinds("white"), kinds("dark")), (96, 24, 2));
    for r in &rs {
        let f = Frame::parse_csv(&std::fs::read(out.join(&r.file)).unwrap(), &r.file).unwrap();
        assert!(f.width() == FRAME_WIDTH && f.height() == FRAME_HEIGHT);
        if r.kind == "white" {
            assert_eq!((r.ti, r.phi), (0.0, 0.0));
        }
    }
    assert_eq!(verify_run(&out).unwrap(), plan.total_frames());
    // Noisy frames scatter around the truth: the white ROI at 550 nm reads ≈ B + 250 DN.
    let w = rs
        .iter()
        .find(|r| r.kind == "white" && r.wl == 550.0 && r.alpha == 0.0)
        .unwrap();
    let f = Frame::parse_csv(&std::fs::read(out.join(&w.file)).unwrap(), "w").unwrap();
    let st = f.rect_stats(324, 243, 9, 9).unwrap();
    assert!((st.mean - (32.0 + 1.0 + 250.0)).abs() < 6.0, "{}", st.mean);
    assert!(st.sem > 0.3, "noise is present");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn acquire_noiseless_run_reduces_to_the_model_through_the_contract() {
    for plan in [mini_brf(), mini_mirror()] {
        let out = tmp(&format!("exact-{}", plan.mode.name()));
        let cfg: SimConfig = plan.simulator.noiseless();
        let mut dev = Devices::simulated_with(&plan, &cfg).unwrap();
        run_acquisition(&plan, &mut dev, &out, &mut AutoObserver::default()).unwrap();
        let n = reduce_and_compare(&plan, &out);
        let want = match plan.mode {
            ScanMode::Brf => 2 * 2 * 2 * 3,
            ScanMode::Mirror => 5 * 3,
        };
        assert_eq!(n, want);
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn acquire_resume_after_stops_and_crash_debris_is_bit_identical() {
    let plan = mini_mirror();
    let a = tmp("resume-a");
    let b = tmp("resume-b");
    full_run(&plan, &a);
    // Stop inside the white set, then inside the leaf frames, then finish.
    let mut dev = Devices::simulated(&plan).unwrap();
    let mut obs = AutoObserver {
        stop_after: Some(3),
        ..Default::default()
    };
    let s = run_acquisition(&plan, &mut dev, &b, &mut obs).unwrap();
    assert!(!s.complete && s.frames_done == 3);
    // A crash in the middle of frame 3: partial csv line, journal line, temporary frame.
    {
        use std::io::Write;
        let mut c = std::fs::OpenOptions::new()
            .append(true)
            .open(b.join("frames.csv"))
            .unwrap();
        c.write_all(b"3,white,0,0,180,5").unwrap();
        let mut j = std::fs::OpenOptions::new()
            .append(true)
            .open(b.join("journal.jsonl"))
            .unwrap();
        j.write_all(b"{\"frame\":3,\"file\":\"frames/000003.csv\"}\n{\"fra")
            .unwrap();
        std::fs::write(b.join("frames/.000003.csv.tmp"), b"1,2,3").unwrap();
        std::fs::write(b.join("frames/000003.csv"), b"garbage").unwrap();
    }
    let mut dev = Devices::simulated(&plan).unwrap();
    let mut obs = AutoObserver {
        stop_after: Some(17),
        ..Default::default()
    };
    let s = run_acquisition(&plan, &mut dev, &b, &mut obs).unwrap();
    assert_eq!((s.resumed_from, s.frames_done), (Some(3), 20));
    assert!(obs.notices.iter().any(|n| n.contains("resuming")));
    // The resumed state was re-established through the operator.
    assert!(obs
        .steps
        .iter()
        .any(|(st, resuming)| *resuming && *st == super::ManualStep::Present(Target::White)));
    let mut dev = Devices::simulated(&plan).unwrap();
    let mut obs = AutoObserver::default();
    let s = run_acquisition(&plan, &mut dev, &b, &mut obs).unwrap();
    assert!(s.complete && s.written == plan.total_frames() - 20);
    assert!(obs
        .steps
        .iter()
        .any(|(st, resuming)| *resuming && *st == super::ManualStep::Present(Target::Leaf)));
    assert_same_run(&a, &b);
    // A finished run resumes to nothing.
    let mut dev = Devices::simulated(&plan).unwrap();
    let s = run_acquisition(&plan, &mut dev, &b, &mut AutoObserver::default()).unwrap();
    assert_eq!((s.written, s.complete), (0, true));
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

#[test]
fn acquire_resume_refuses_another_plan_and_damaged_frames() {
    let plan = mini_mirror();
    let b = tmp("mismatch");
    let mut dev = Devices::simulated(&plan).unwrap();
    let mut obs = AutoObserver {
        stop_after: Some(5),
        ..Default::default()
    };
    run_acquisition(&plan, &mut dev, &b, &mut obs).unwrap();
    let other = plan.with_bands(&[460.0, 550.0]).unwrap();
    let mut dev = Devices::simulated(&other).unwrap();
    let e = run_acquisition(&other, &mut dev, &b, &mut AutoObserver::default()).unwrap_err();
    assert!(e.to_string().contains("another plan"), "{e}");
    // A damaged frame file among the last ones is detected by its hash.
    std::fs::write(b.join("frames/000004.csv"), b"0,0\n").unwrap();
    let mut dev = Devices::simulated(&plan).unwrap();
    let e = run_acquisition(&plan, &mut dev, &b, &mut AutoObserver::default()).unwrap_err();
    assert!(e.to_string().contains("damaged"), "{e}");
    assert!(verify_run(&b).is_err());
    // A folder that is not a RUN folder is not written into.
    let c = tmp("notrun");
    std::fs::create_dir_all(&c).unwrap();
    std::fs::write(c.join("notes.txt"), "x").unwrap();
    let mut dev = Devices::simulated(&plan).unwrap();
    let e = run_acquisition(&plan, &mut dev, &c, &mut AutoObserver::default()).unwrap_err();
    assert!(e.to_string().contains("not a RUN folder"), "{e}");
    let _ = std::fs::remove_dir_all(&b);
    let _ = std::fs::remove_dir_all(&c);
}

/// Child-process entry of the SIGKILL test (ignored in normal runs; started by the parent
/// with `--ignored --exact`).
#[test]
#[ignore = "run by acquire_sigkill_at_random_points_then_resume_equals_uninterrupted"]
fn sigkill_child_entry() {
    let out = std::env::var("CUTICLE_ACQ_CHILD_OUT").expect("set by the parent test");
    let plan = mini_mirror();
    let mut dev = Devices::simulated(&plan).unwrap();
    run_acquisition(
        &plan,
        &mut dev,
        Path::new(&out),
        &mut AutoObserver::default(),
    )
    .unwrap();
}

#[cfg(unix)]
#[test]
fn acquire_sigkill_at_random_points_then_resume_equals_uninterrupted() {
    let plan = mini_mirror();
    let total = plan.total_frames();
    let a = tmp("kill-a");
    let b = tmp("kill-b");
    full_run(&plan, &a);
    let exe = std::env::current_exe().unwrap();
    // Kill points from a seeded LCG, increasing, inside the run.
    let mut state = 0x2017u64;
    let mut points: Vec<u64> = (0..3)
        .map(|_| {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            1 + (state >> 33) % (total - 2)
        })
        .collect();
    points.sort_unstable();
    let mut killed_mid_run = 0;
    for &p in &points {
        let mut child = std::process::Command::new(&exe)
            .args([
                "acquire::tests::sigkill_child_entry",
                "--exact",
                "--ignored",
                "--test-threads=1",
                "--quiet",
            ])
            .env("CUTICLE_ACQ_CHILD_OUT", &b)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let t0 = std::time::Instant::now();
        loop {
            let n = std::fs::read_to_string(b.join("frames.csv"))
                .map(|t| t.matches('\n').count() as u64)
                .unwrap_or(0);
            if n > p || child.try_wait().unwrap().is_some() {
                break;
            }
            assert!(t0.elapsed().as_secs() < 120, "child stuck");
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        child.kill().ok(); // SIGKILL
        let status = child.wait().unwrap();
        let n = std::fs::read_to_string(b.join("frames.csv"))
            .unwrap()
            .matches('\n')
            .count() as u64
            - 1;
        if !status.success() && n < total {
            killed_mid_run += 1;
        }
    }
    assert!(killed_mid_run >= 1, "no kill landed inside the run");
    let mut dev = Devices::simulated(&plan).unwrap();
    let s = run_acquisition(&plan, &mut dev, &b, &mut AutoObserver::default()).unwrap();
    assert!(s.complete);
    assert_same_run(&a, &b);
    assert_eq!(verify_run(&b).unwrap(), total);
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

// ------------------------------------------------------------------ serial driver

#[cfg(unix)]
mod serial {
    use super::*;
    use crate::acquire::emulator::{
        EmulatorOptions, Fault, FaultKind, MemEmulator, PtyEmulator, Trigger,
    };
    use crate::acquire::marlin::{Homing, Marlin, MarlinConfig};
    use std::time::Duration;

    fn fast_cfg(homing: Homing) -> MarlinConfig {
        MarlinConfig {
            startup_timeout_s: 1.0,
            response_timeout_s: 0.25,
            move_timeout_s: 5.0,
            retries: 4,
            reconnect_attempts: 20,
            reconnect_delay_s: 0.05,
            homing,
            ..MarlinConfig::default()
        }
    }

    fn cmd(prefix: &str, nth: u32, kind: FaultKind) -> Fault {
        Fault {
            at: Trigger::Command {
                prefix: prefix.into(),
                nth,
            },
            kind,
        }
    }

    fn brf_axes() -> ScanPlan {
        mini_brf()
    }

    fn expect(plan: &ScanPlan, a: Axis, v: f64) -> f64 {
        plan.axes[&a].realized(v)
    }

    #[test]
    fn marlin_pty_survives_every_fault_and_arrives_exactly() {
        let plan = brf_axes();
        // Faults on M114 (after M400: no motion in flight) so that a reset or a hang-up is
        // recoverable without end stops; the stall comes last because its retransmitted
        // duplicates arrive late and shift the M114 count.
        let faults = vec![
            cmd("G0", 1, FaultKind::Drop),
            cmd("M400", 1, FaultKind::Busy(6)),
            cmd("M114", 2, FaultKind::Corrupt),
            cmd("G0", 3, FaultKind::LoseOk),
            cmd("M114", 6, FaultKind::Reset),
            cmd("G0", 6, FaultKind::Corrupt),
            cmd("G0", 9, FaultKind::Drop),
            cmd("M114", 10, FaultKind::Disconnect),
            cmd("M114", 15, FaultKind::Stall(Duration::from_millis(600))),
        ];
        let emu = PtyEmulator::start(EmulatorOptions {
            time_scale: 0.002,
            faults,
            ..EmulatorOptions::default()
        })
        .unwrap();
        let mut board = Marlin::open(
            Box::new(emu.connector()),
            &fast_cfg(Homing::SetZero),
            &plan.axes,
        )
        .unwrap()
        .shared();
        Goniometer::home(&mut board).unwrap();
        let targets = [
            (12.0, 30.0, 45.0),
            (24.0, 60.0, 90.0),
            (36.0, 90.0, 135.0),
            (48.0, 120.0, 0.0),
            (60.0, 150.0, 45.0),
            (72.0, 180.0, 90.0),
            (0.0, 10.0, 135.0),
            (36.0, 170.0, 45.0),
            (48.0, 20.0, 90.0),
            (12.0, 40.0, 0.0),
        ];
        for &(ti, phi, a) in &targets {
            let r = Goniometer::move_to(
                &mut board,
                &AxisSet::new()
                    .with(Axis::LightZenith, ti)
                    .with(Axis::Azimuth, phi),
            )
            .unwrap();
            assert_eq!(
                r.get(Axis::LightZenith),
                Some(expect(&plan, Axis::LightZenith, ti))
            );
            assert_eq!(
                r.get(Axis::Azimuth),
                Some(expect(&plan, Axis::Azimuth, phi))
            );
            let ra = board.set_angle(a).unwrap();
            assert_eq!(ra, expect(&plan, Axis::Polarizer, a));
            assert!((ra - a).abs() <= 1.2 + 1e-9, "within half a 2.4° step");
        }
        // The board agrees with the last targets (M114 from a fresh query).
        let p = Goniometer::position(&mut board).unwrap();
        assert_eq!(p.get(Axis::LightZenith), Some(12.0));
        assert_eq!(p.get(Axis::Azimuth), Some(40.0));
        assert_eq!(p.get(Axis::Polarizer), Some(0.0));
        let log = emu.log();
        let fired: Vec<&FaultKind> = log.fired.iter().collect();
        for k in [
            FaultKind::Drop,
            FaultKind::Busy(6),
            FaultKind::Corrupt,
            FaultKind::LoseOk,
            FaultKind::Stall(Duration::from_millis(600)),
            FaultKind::Reset,
            FaultKind::Disconnect,
        ] {
            assert!(fired.contains(&&k), "fault {k:?} did not fire: {fired:?}");
        }
        let st = board.stats();
        assert!(st.resends >= 2, "{st:?}");
        assert!(st.timeouts >= 3, "{st:?}");
        assert!(st.reconnects >= 2, "{st:?}");
        assert!(st.busy >= 6, "{st:?}");
        assert!(st.duplicates_refused >= 1, "{st:?}");
        // Boots: power-up, the reset, the new terminal after the hang-up.
        assert!(log.boots >= 3 && log.connections >= 2, "{log:?}");
        // After each reconnect the position was restored by G92 (no end stops).
        assert!(
            log.executed
                .iter()
                .filter(|c| c.starts_with("G92 X"))
                .count()
                >= 2
        );
        // Steps per degree reached the firmware (G-code units are degrees).
        assert!((log.steps_per_unit[&'E'] - 1.0 / 2.4).abs() < 1e-12);
        assert_eq!(log.steps_per_unit[&'X'], 100.0);
        // Each target move ran (retransmitted duplicates were refused, not executed twice
        // in one session).
        for &(ti, phi, _) in &targets {
            let g = format!("G0 X{} Y{}", ti, phi);
            assert!(
                log.executed.iter().any(|c| c.starts_with(&g)),
                "{g} missing"
            );
        }
    }

    #[test]
    fn marlin_reset_during_a_move_rehomes_with_end_stops() {
        let plan = brf_axes();
        let emu = MemEmulator::new(EmulatorOptions {
            time_scale: 0.002,
            faults: vec![cmd("M400", 2, FaultKind::Reset)],
            ..EmulatorOptions::default()
        });
        let mut board = Marlin::open(
            Box::new(emu.connector()),
            &fast_cfg(Homing::G28),
            &plan.axes,
        )
        .unwrap()
        .shared();
        Goniometer::home(&mut board).unwrap();
        let r = Goniometer::move_to(
            &mut board,
            &AxisSet::new()
                .with(Axis::LightZenith, 36.0)
                .with(Axis::Azimuth, 90.0),
        )
        .unwrap();
        assert_eq!(r.get(Axis::LightZenith), Some(36.0));
        assert_eq!(r.get(Axis::Azimuth), Some(90.0));
        let log = emu.log();
        assert!(log.fired.contains(&FaultKind::Reset));
        let homes = log.executed.iter().filter(|c| c.starts_with("G28")).count();
        assert_eq!(
            homes, 2,
            "initial homing and the re-home after the reset: {:?}",
            log.executed
        );
        assert_eq!(board.stats().reconnects, 1);
    }

    #[test]
    fn marlin_reset_during_a_move_without_end_stops_is_position_lost() {
        let plan = brf_axes();
        let emu = MemEmulator::new(EmulatorOptions {
            faults: vec![cmd("M400", 1, FaultKind::Reset)],
            ..EmulatorOptions::default()
        });
        let mut board = Marlin::open(
            Box::new(emu.connector()),
            &fast_cfg(Homing::SetZero),
            &plan.axes,
        )
        .unwrap()
        .shared();
        Goniometer::home(&mut board).unwrap();
        let e = Goniometer::move_to(&mut board, &AxisSet::new().with(Axis::LightZenith, 36.0))
            .unwrap_err();
        assert!(matches!(e, DeviceError::PositionLost { .. }), "{e}");
        assert!(e.to_string().contains("zero marks"), "{e}");
    }

    #[test]
    fn marlin_dead_board_gives_up_with_a_clear_error() {
        let plan = brf_axes();
        // Every line after initialisation and homing is lost, on every connection.
        let faults = (1..=400).map(|n| cmd("G0", n, FaultKind::Drop)).collect();
        let emu = MemEmulator::new(EmulatorOptions {
            faults,
            ..EmulatorOptions::default()
        });
        let mut cfg = fast_cfg(Homing::SetZero);
        cfg.response_timeout_s = 0.05;
        cfg.retries = 2;
        cfg.reconnect_attempts = 2;
        let mut board = Marlin::open(Box::new(emu.connector()), &cfg, &plan.axes)
            .unwrap()
            .shared();
        Goniometer::home(&mut board).unwrap();
        let t0 = std::time::Instant::now();
        let e =
            Goniometer::move_to(&mut board, &AxisSet::new().with(Axis::Azimuth, 10.0)).unwrap_err();
        assert!(t0.elapsed().as_secs() < 10);
        let s = e.to_string();
        assert!(s.contains("timed out") && s.contains("G0"), "{s}");
        // Refused before anything moves: beyond the axis limit.
        let e = Goniometer::move_to(&mut board, &AxisSet::new().with(Axis::LightZenith, 95.0))
            .unwrap_err();
        assert!(e.to_string().contains("outside its range"), "{e}");
    }

    #[test]
    fn marlin_pty_scan_with_disconnect_equals_the_pure_simulation() {
        let plan = mini_mirror();
        let a = tmp("serial-a");
        let b = tmp("serial-b");
        full_run(&plan, &a);
        let emu = PtyEmulator::start(EmulatorOptions {
            time_scale: 0.001,
            faults: vec![
                cmd("G0", 2, FaultKind::Corrupt),
                cmd("M114", 3, FaultKind::Drop),
                cmd("M114", 5, FaultKind::Disconnect),
                cmd("G0", 7, FaultKind::LoseOk),
                cmd("M114", 9, FaultKind::Reset),
            ],
            ..EmulatorOptions::default()
        })
        .unwrap();
        let mut p2 = plan.clone();
        p2.marlin = fast_cfg(Homing::SetZero);
        let mut dev = Devices::marlin_with_sim_camera(&p2, Box::new(emu.connector())).unwrap();
        let mut obs = AutoObserver::default();
        let s = run_acquisition(&plan, &mut dev, &b, &mut obs).unwrap();
        assert!(s.complete);
        assert!(
            obs.notices.iter().any(|n| n.contains("reconnected")),
            "{:?}",
            obs.notices
        );
        assert!(emu.log().fired.contains(&FaultKind::Disconnect));
        assert_same_run(&a, &b);
        let _ = std::fs::remove_dir_all(&a);
        let _ = std::fs::remove_dir_all(&b);
    }

    #[test]
    fn marlin_open_waits_for_start_or_refuses_when_required() {
        let plan = brf_axes();
        let emu = MemEmulator::new(EmulatorOptions {
            boot_delay: Duration::from_millis(150),
            ..EmulatorOptions::default()
        });
        let t0 = std::time::Instant::now();
        let _board = Marlin::open(
            Box::new(emu.connector()),
            &fast_cfg(Homing::SetZero),
            &plan.axes,
        )
        .unwrap();
        assert!(
            t0.elapsed() >= Duration::from_millis(150),
            "waited for `start`"
        );
        assert_eq!(
            emu.log().executed.first().map(String::as_str),
            Some("M110 N0")
        );
        // A link that never says `start`, with require_start: refused after the timeout.
        struct Silent;
        struct SilentStream;
        impl crate::acquire::marlin::ByteStream for SilentStream {
            fn read_some(&mut self, _: &mut [u8], t: Duration) -> std::io::Result<usize> {
                std::thread::sleep(t);
                Ok(0)
            }
            fn write_all_bytes(&mut self, _: &[u8]) -> std::io::Result<()> {
                Ok(())
            }
        }
        impl crate::acquire::marlin::Connect for Silent {
            fn open(&mut self) -> std::io::Result<Box<dyn crate::acquire::marlin::ByteStream>> {
                Ok(Box::new(SilentStream))
            }
            fn describe(&self) -> String {
                "silent".into()
            }
        }
        let mut cfg = fast_cfg(Homing::SetZero);
        cfg.require_start = true;
        cfg.startup_timeout_s = 0.1;
        let e = Marlin::open(Box::new(Silent), &cfg, &plan.axes)
            .err()
            .unwrap();
        assert!(e.to_string().contains("`start`"), "{e}");
    }
}

// ------------------------------------------------------------------ live reduction and fit

/// The plan's simulator truth as a fit spec: σs free, k_l per band, every other scalar
/// parameter fixed at the simulated value.
fn truth_spec(plan: &ScanPlan) -> crate::fit::FitSpec {
    use super::sim::SimParam;
    let fixed = plan
        .simulator
        .params
        .iter()
        .filter(|(n, _)| n.as_str() != "sigma_nm" && n.as_str() != "k_l")
        .map(|(n, v)| match v {
            SimParam::Value(x) => (n.clone(), *x),
            SimParam::Spectrum(_) => panic!("{n}: spectral truth"),
        })
        .collect();
    crate::fit::FitSpec {
        free: vec!["sigma_nm".into()],
        per_band: vec!["k_l".into()],
        fixed,
        ..Default::default()
    }
}

fn row_key(d: &crate::data::Dataset, i: usize) -> String {
    let r = d.row(i);
    format!(
        "{} {:?} {:?} {:?} {:?} {} {:?} {:?} {:?}",
        r.leaf_id,
        r.theta_i_deg.to_bits(),
        r.theta_r_deg.to_bits(),
        r.phi_deg.to_bits(),
        r.wavelength_nm.to_bits(),
        r.channel,
        r.value.to_bits(),
        r.sigma.to_bits(),
        r.mode
    )
}

#[test]
fn live_reduction_prefixes_are_the_finished_runs_rows() {
    use super::live::geometry_boundaries;
    use crate::reduce::{reduce_to_dataset, LiveReducer, ReduceOptions};
    for plan in [mini_mirror(), mini_brf()] {
        let out = tmp(&format!("live-red-{}", plan.mode.name()));
        full_run(&plan, &out);
        let (want, _) = reduce_to_dataset(&out, &ReduceOptions::default()).unwrap();
        let all: std::collections::HashSet<String> =
            (0..want.len()).map(|i| row_key(&want, i)).collect();
        let bounds = geometry_boundaries(&plan);
        let geoms = match plan.mode {
            ScanMode::Mirror => 5,
            ScanMode::Brf => 2 * 2 * 2,
        };
        assert_eq!(bounds.len(), geoms);
        let mut live = LiveReducer::new(&out, ReduceOptions::default());
        let mut last = 0;
        for &b in &bounds {
            let (part, _) = live.partial(b as usize).unwrap();
            assert!(part.len() > last, "a completed geometry adds rows");
            last = part.len();
            // Every row of a prefix is a row of the finished run, bit for bit.
            for i in 0..part.len() {
                assert!(all.contains(&row_key(&part, i)), "{:?}", part.row(i));
            }
            assert!(part
                .mode()
                .iter()
                .all(|m| *m != Some(crate::data::Mode::Dhrf)));
        }
        // Every frame file was read once and reused; the finish is the `reduce` dataset.
        let cached = live.cached_frames();
        let (got, _) = live.finish().unwrap();
        assert_eq!(got, want);
        assert_eq!(got.to_csv_string(), want.to_csv_string());
        assert!(cached > 0 && live.cached_frames() >= cached);
        // The non-DHRF rows of the last prefix are all rows but the DHRF ones.
        let non_dhrf = want
            .mode()
            .iter()
            .filter(|m| **m != Some(crate::data::Mode::Dhrf))
            .count();
        assert_eq!(last, non_dhrf);
        let _ = std::fs::remove_dir_all(&out);
    }
}

#[test]
fn acquire_with_live_fit_recovers_the_simulated_leaf() {
    use super::live::{LiveFit, FIT_LIVE_JSON};
    use crate::reduce::{reduce_to_dataset, ReduceOptions};
    let plan = mini_mirror();
    let out = tmp("live-fit");
    let reg = Registry::builtin().unwrap();
    let model = reg.get(plan.simulator.model_id(plan.mode)).unwrap();
    assert_eq!(model.id(), "leaf_mirror");
    let mut live = LiveFit::new(
        AutoObserver::default(),
        &plan,
        &out,
        model,
        truth_spec(&plan),
        vec![],
    );
    live.every_geometry = true;
    let mut dev = Devices::simulated(&plan).unwrap();
    let s = run_acquisition(&plan, &mut dev, &out, &mut live).unwrap();
    assert!(s.complete);
    let f = live.finish(s.total_frames).unwrap().cloned().unwrap();
    // One estimate per completed geometry before the last, then the complete run.
    assert_eq!(live.estimates.len(), 5);
    assert_eq!(
        live.estimates
            .iter()
            .map(|e| e.frames_done)
            .collect::<Vec<_>>(),
        [7 + 6, 7 + 12, 7 + 18, 7 + 24, 37]
    );
    assert!(live.estimates.iter().all(|e| e.error.is_none()));
    assert!(live.estimates.windows(2).all(|w| w[0].n_obs < w[1].n_obs));
    // Progress lines went to the observer, one per estimate, with value ± stderr.
    let lines: Vec<&String> = live
        .inner
        .notices
        .iter()
        .filter(|n| n.starts_with("fit leaf_mirror after"))
        .collect();
    assert_eq!(lines.len(), 5);
    assert!(lines[4].contains("(complete run)") && lines[4].contains("sigma_nm = "));
    assert!(lines[4].contains(" ± "), "{}", lines[4]);
    // The final fit is near the truth, σs = 71.67 nm.
    let sig = f.params.iter().find(|p| p.name == "sigma_nm").unwrap();
    let se = sig.stderr.unwrap();
    assert!(f.success, "{}", f.brief());
    assert!(
        (sig.value - 71.67).abs() < 4.0 * se && (sig.value - 71.67).abs() < 5.0,
        "{}",
        f.brief()
    );
    let chi = f.reduced_chi2.unwrap();
    assert!(chi > 0.2 && chi < 3.0, "chi2/dof = {chi}");
    // The live dataset is the `cuticle reduce` dataset.
    let (want, _) = reduce_to_dataset(&out, &ReduceOptions::default()).unwrap();
    assert_eq!(live.final_dataset.as_ref().unwrap(), &want);
    // fit_live.json: every estimate and the final fit.
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join(FIT_LIVE_JSON)).unwrap()).unwrap();
    assert_eq!(j["model"], "leaf_mirror");
    assert_eq!(j["estimates"].as_array().unwrap().len(), 5);
    assert_eq!(j["final"]["params"][0]["name"], "sigma_nm");
    assert_eq!(j["final"]["params"][0]["value"].as_f64(), Some(sig.value));
    let _ = std::fs::remove_dir_all(&out);
}

/// A scalar estimate for the warm-start tests.
fn estimate_with(
    value: f64,
    stderr: Option<f64>,
    bound: &str,
    success: bool,
) -> super::live::LiveEstimate {
    super::live::LiveEstimate {
        frames_done: 13,
        frames_total: 37,
        complete: false,
        rows: 24,
        n_obs: 24,
        params: vec![crate::fit::FittedParam {
            name: "sigma_nm".into(),
            value,
            stderr,
            stderr_missing: None,
            bound: bound.into(),
        }],
        per_band_values: 3,
        reduced_chi2: Some(1.0),
        termination: "Converged".into(),
        success,
        reduce_s: 0.0,
        fit_s: 0.0,
        error: None,
    }
}

#[test]
fn live_fit_warm_starts_only_from_sane_estimates_and_the_final_fit_also_from_cold() {
    use super::live::LiveFit;
    use crate::batch::observations_for;
    use crate::reduce::{reduce_to_dataset, ReduceOptions};
    // What may seed a fit: converged, inside the bounds, a finite stderr below the value.
    assert!(estimate_with(70.0, Some(3.0), "Free", true).is_sane_start());
    // The plateau a few-frame fit once reached (σs = 409 ± 7e12): not a start.
    assert!(!estimate_with(409.0, Some(7e12), "Free", true).is_sane_start());
    assert!(!estimate_with(70.0, None, "Free", true).is_sane_start());
    assert!(!estimate_with(70.0, Some(3.0), "AtUpper", true).is_sane_start());
    assert!(!estimate_with(70.0, Some(3.0), "Free", false).is_sane_start());
    assert!(!estimate_with(f64::NAN, Some(3.0), "Free", true).is_sane_start());

    let plan = mini_mirror();
    let out = tmp("live-warm");
    full_run(&plan, &out);
    let reg = Registry::builtin().unwrap();
    let model = reg.get("leaf_mirror").unwrap();
    let mut live = LiveFit::new(
        AutoObserver::default(),
        &plan,
        &out,
        model.clone(),
        truth_spec(&plan),
        vec![],
    );
    let start_of = |spec: &crate::fit::FitSpec| {
        spec.start
            .iter()
            .find(|(n, _)| n == "sigma_nm")
            .map(|(_, v)| *v)
    };
    assert!(live.warm_spec().is_none(), "no estimates yet");
    live.estimates
        .push(estimate_with(65.0, Some(2.0), "Free", true));
    live.estimates
        .push(estimate_with(409.0, Some(7e12), "Free", true));
    // The last sane estimate seeds, not the last one.
    assert_eq!(live.warm_spec().and_then(|s| start_of(&s)), Some(65.0));

    // A warm start on the plateau side (sane-looking, so it is taken): the final fit also
    // runs from the spec's own start and keeps the lower χ², so it is no worse than either.
    live.estimates
        .push(estimate_with(1500.0, Some(100.0), "Free", true));
    assert_eq!(live.warm_spec().and_then(|s| start_of(&s)), Some(1500.0));
    let (ds, _) = reduce_to_dataset(&out, &ReduceOptions::default()).unwrap();
    let obs = observations_for(&ds, model.as_ref(), &[]).unwrap();
    let cold = crate::fit::fit_lm(model.clone(), obs.clone(), &truth_spec(&plan)).unwrap();
    let warm = crate::fit::fit_lm(model.clone(), obs.clone(), &live.warm_spec().unwrap()).unwrap();
    // From there LM stays on the plateau where the specular term is gone.
    assert!(warm.chi2 > 10.0 * cold.chi2, "{}", warm.brief());
    let fin = live.fit_now(obs.clone(), true).unwrap();
    assert!(
        fin.chi2 <= cold.chi2 && fin.chi2 <= warm.chi2,
        "{} {} {}",
        fin.chi2,
        cold.chi2,
        warm.chi2
    );
    let sig = fin.params.iter().find(|p| p.name == "sigma_nm").unwrap();
    assert!((sig.value - 71.67).abs() < 5.0, "{}", fin.brief());
    // A partial fit takes the warm start alone.
    let part = live.fit_now(obs, false).unwrap();
    assert_eq!(part.chi2, warm.chi2);
    let _ = std::fs::remove_dir_all(&out);
}

fn live_child_run(out: &Path) {
    use super::live::LiveFit;
    let plan = mini_mirror();
    let reg = Registry::builtin().unwrap();
    let model = reg.get("leaf_mirror").unwrap();
    let mut live = LiveFit::new(
        AutoObserver::default(),
        &plan,
        out,
        model,
        truth_spec(&plan),
        vec![],
    );
    live.every_geometry = true;
    let mut dev = Devices::simulated(&plan).unwrap();
    let s = run_acquisition(&plan, &mut dev, out, &mut live).unwrap();
    live.finish(s.total_frames).unwrap();
}

#[test]
#[ignore = "child process of acquire_live_fit_survives_sigkill_and_resume"]
fn live_fit_child_entry() {
    let out = std::env::var("CUTICLE_ACQ_CHILD_OUT").expect("set by the parent test");
    live_child_run(Path::new(&out));
}

#[cfg(unix)]
#[test]
fn acquire_live_fit_survives_sigkill_and_resume() {
    use super::live::{LiveFit, FIT_LIVE_JSON};
    use crate::reduce::{reduce_to_dataset, ReduceOptions};
    let plan = mini_mirror();
    let a = tmp("live-kill-a");
    let b = tmp("live-kill-b");
    full_run(&plan, &a);
    // Kill a child (acquiring with --fit) mid-geometry, after its first live fit.
    let exe = std::env::current_exe().unwrap();
    let mut child = std::process::Command::new(&exe)
        .args([
            "acquire::tests::live_fit_child_entry",
            "--exact",
            "--ignored",
            "--test-threads=1",
            "--quiet",
        ])
        .env("CUTICLE_ACQ_CHILD_OUT", &b)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    loop {
        let n = std::fs::read_to_string(b.join("frames.csv"))
            .map(|t| t.matches('\n').count() as u64)
            .unwrap_or(0);
        if n > 16 || child.try_wait().unwrap().is_some() {
            break;
        }
        assert!(t0.elapsed().as_secs() < 120, "child stuck");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    child.kill().ok();
    let _ = child.wait();
    // Resume a stopped run too: stop 3 frames into the next call, then finish.
    let reg = Registry::builtin().unwrap();
    let model = reg.get("leaf_mirror").unwrap();
    let stopper = AutoObserver {
        stop_after: Some(3),
        ..Default::default()
    };
    let mut live = LiveFit::new(stopper, &plan, &b, model.clone(), truth_spec(&plan), vec![]);
    live.every_geometry = true;
    let mut dev = Devices::simulated(&plan).unwrap();
    let s = run_acquisition(&plan, &mut dev, &b, &mut live).unwrap();
    assert!(
        !s.complete && s.resumed_from.is_some(),
        "the kill landed after the end: {s:?}"
    );
    {
        live.write_json().unwrap();
        let mut live = LiveFit::new(
            AutoObserver::default(),
            &plan,
            &b,
            model,
            truth_spec(&plan),
            vec![],
        );
        live.every_geometry = true;
        let mut dev = Devices::simulated(&plan).unwrap();
        let s = run_acquisition(&plan, &mut dev, &b, &mut live).unwrap();
        assert!(s.complete && s.resumed_from.is_some());
        // Estimates of the resumed call cover the frames written before it.
        assert!(live.estimates.iter().all(|e| e.error.is_none()));
        let f = live.finish(s.total_frames).unwrap().cloned().unwrap();
        let sig = f.params.iter().find(|p| p.name == "sigma_nm").unwrap();
        assert!((sig.value - 71.67).abs() < 5.0, "{}", f.brief());
        // Same data as the uninterrupted run, so the same final dataset and fit.
        let (want, _) = reduce_to_dataset(&a, &ReduceOptions::default()).unwrap();
        let got = live.final_dataset.clone().unwrap();
        assert_eq!(got.to_csv_string(), want.to_csv_string());
    }
    // The RUN folder is the uninterrupted one plus the live-fit record.
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(b.join(FIT_LIVE_JSON)).unwrap()).unwrap();
    assert!(j["final"]["params"].is_array());
    std::fs::remove_file(b.join(FIT_LIVE_JSON)).unwrap();
    assert_same_run(&a, &b);
    let _ = std::fs::remove_dir_all(&a);
    let _ = std::fs::remove_dir_all(&b);
}

// ------------------------------------------------------------------ progress bars

#[test]
fn progress_bar_shows_frames_rate_and_time_left() {
    use super::run::{progress_line, Progress, ProgressBar};
    let f = super::plan::FrameSpec {
        index: 9,
        kind: Target::Leaf,
        theta_i_deg: 30.0,
        theta_r_deg: 30.0,
        phi_deg: 180.0,
        wavelength_nm: 550.0,
        alpha_deg: 0.0,
        gain: 256.0,
        exposure_s: 0.2,
    };
    let p = Progress {
        frame: &f,
        done: 10,
        total: 40,
        written: 10,
        elapsed_s: 5.0,
        rate_fps: 2.0,
        eta_s: 3725.0,
        saturated_px: 0,
    };
    assert_eq!(
        progress_line(&p),
        format!(
            "[{:<30}] 10/40 frames (25.0 %), 2.0 frames/s, 1:02:05 left",
            "#".repeat(7)
        )
    );
    // Done: a full bar; an unknown time left reads `?`, never a bogus number.
    let full = Progress {
        done: 40,
        eta_s: 0.0,
        ..p
    };
    assert!(
        progress_line(&full).starts_with(&format!("[{}] 40/40 frames (100.0 %)", "#".repeat(30)))
    );
    let unknown = Progress {
        eta_s: f64::INFINITY,
        ..p
    };
    assert!(
        progress_line(&unknown).ends_with(", ? left"),
        "{}",
        progress_line(&unknown)
    );
    // The reduction's bar measures its own rate: 300 of 1200 frames in 10 s → 30 frames/s,
    // 30 s left.
    let b = ProgressBar::new("reducing", false);
    assert_eq!(
        b.line(300, 1200, 10.0),
        format!(
            "reducing [{:<30}] 300/1200 frames (25.0 %), 30.0 frames/s, 0:00:30 left",
            "#".repeat(7)
        )
    );
    assert!(b.line(0, 1200, 0.0).ends_with("0.0 frames/s, ? left"));
    // A disabled bar draws nothing and never fails (called from reduction threads).
    b.update(5, 10);
    b.update(10, 10);
}

#[test]
fn reduce_progress_counts_every_frame_once() {
    use crate::reduce::{reduce_run_with_progress, ReduceOptions};
    use std::sync::atomic::{AtomicUsize, Ordering};
    let plan = mini_mirror();
    let out = tmp("reduce-progress");
    full_run(&plan, &out);
    let (calls, max, total) = (
        AtomicUsize::new(0),
        AtomicUsize::new(0),
        AtomicUsize::new(0),
    );
    let tick = |d: usize, t: usize| {
        calls.fetch_add(1, Ordering::Relaxed);
        max.fetch_max(d, Ordering::Relaxed);
        total.store(t, Ordering::Relaxed);
    };
    let ds = out.join("ds");
    reduce_run_with_progress(
        &out,
        &ds,
        &ReduceOptions::default(),
        &crate::data::Csv,
        Some(&tick),
    )
    .unwrap();
    let n = plan.total_frames() as usize;
    assert_eq!(total.load(Ordering::Relaxed), n);
    assert_eq!(
        max.load(Ordering::Relaxed),
        n,
        "the last call reports every frame read"
    );
    assert_eq!(calls.load(Ordering::Relaxed), n, "one call per frame");
    let _ = std::fs::remove_dir_all(&out);
}
