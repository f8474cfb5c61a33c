//! The LCTF camera through the files its vendor software writes (no SDK is available).
//!
//! A capture runs the configured hook program, then watches `watch_dir` for a new (or
//! rewritten) `.csv` or `.bmp` frame, waits until its size has been stable for `stable_s`, and
//! parses it defensively ([`Frame::parse_csv`], [`Frame::parse_bmp`]: size, range 0–1023,
//! truncation) before trusting it.
//!
//! **The hook runs only the program the configuration names**: `capture_program` (and the
//! optional `tune_program`) is a path — relative paths are resolved against the plan's folder,
//! never looked up on `PATH` — executed directly with `capture_args` as a list (no shell). No
//! data value is ever put on a command line: the requested settings reach the program as
//! environment variables `CUTICLE_FRAME`, `CUTICLE_WAVELENGTH_NM`, `CUTICLE_EXPOSURE_S`,
//! `CUTICLE_GAIN` and `CUTICLE_WATCH_DIR`. A hook that exits non-zero or outlives `timeout_s`
//! is an error with its stderr.

use super::device::{Camera, DeviceError};
use super::frame::Frame;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant, SystemTime};

/// A frame file format the vendor software writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FrameFormat {
    /// 10-bit CSV, 494 rows × 656 values.
    Csv,
    /// 8-bit BMP (scaled ×4 to the 10-bit scale).
    Bmp,
}

fn d_timeout() -> f64 {
    30.0
}
fn d_stable() -> f64 {
    0.2
}
fn d_formats() -> Vec<FrameFormat> {
    vec![FrameFormat::Csv]
}

/// `[lctf]`: the file camera.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LctfConfig {
    /// Folder the vendor software writes frames into.
    pub watch_dir: String,
    /// Program that triggers one capture (a path; relative to the plan's folder).
    pub capture_program: String,
    /// Its arguments, passed as a list.
    #[serde(default)]
    pub capture_args: Vec<String>,
    /// Program that tunes the filter (optional; else the capture hook reads
    /// `CUTICLE_WAVELENGTH_NM`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tune_program: Option<String>,
    /// Its arguments.
    #[serde(default)]
    pub tune_args: Vec<String>,
    /// Limit for a hook to finish and for the frame to appear (s).
    #[serde(default = "d_timeout")]
    pub timeout_s: f64,
    /// A frame file must keep its size this long before it is read (s).
    #[serde(default = "d_stable")]
    pub stable_s: f64,
    /// Accepted formats (`csv`, `bmp`).
    #[serde(default = "d_formats")]
    pub formats: Vec<FrameFormat>,
    /// Delete a frame file once it is parsed (it is copied into the RUN folder).
    #[serde(default)]
    pub delete_after_read: bool,
}

impl LctfConfig {
    pub(crate) fn check(&self) -> Result<(), (String, String)> {
        if self.watch_dir.trim().is_empty() {
            return Err(("watch_dir".into(), "must name a folder".into()));
        }
        if self.capture_program.trim().is_empty() {
            return Err(("capture_program".into(), "must name a program".into()));
        }
        if self
            .tune_program
            .as_deref()
            .is_some_and(|p| p.trim().is_empty())
        {
            return Err(("tune_program".into(), "must name a program".into()));
        }
        if !(self.timeout_s.is_finite() && self.timeout_s > 0.0) {
            return Err(("timeout_s".into(), "must be > 0".into()));
        }
        if !(self.stable_s.is_finite() && self.stable_s >= 0.0) {
            return Err(("stable_s".into(), "must be ≥ 0".into()));
        }
        if self.formats.is_empty() {
            return Err(("formats".into(), "name at least one of csv, bmp".into()));
        }
        Ok(())
    }

    /// Paths made absolute against `base` (the plan's folder).
    pub(crate) fn resolved(mut self, base: &Path) -> Self {
        let abs = |s: &str| -> String {
            let p = Path::new(s);
            if p.is_absolute() {
                s.to_string()
            } else {
                base.join(p).display().to_string()
            }
        };
        self.watch_dir = abs(&self.watch_dir);
        self.capture_program = abs(&self.capture_program);
        self.tune_program = self.tune_program.as_deref().map(abs);
        self
    }
}

/// The file-watching camera.
pub struct LctfFileCamera {
    cfg: LctfConfig,
    wavelength_nm: Option<f64>,
    gain: f64,
    exposure_s: f64,
    name: String,
}

type Snapshot = BTreeMap<PathBuf, (u64, SystemTime)>;

impl LctfFileCamera {
    /// Check the folder and programs exist.
    pub fn new(cfg: &LctfConfig) -> Result<Self, DeviceError> {
        let name = format!("lctf camera ({})", cfg.watch_dir);
        let refuse = |m: String| DeviceError::Refused {
            device: name.clone(),
            message: m,
        };
        if !Path::new(&cfg.watch_dir).is_dir() {
            return Err(refuse(format!(
                "watch_dir `{}` is not a folder",
                cfg.watch_dir
            )));
        }
        for p in std::iter::once(&cfg.capture_program).chain(cfg.tune_program.iter()) {
            if !Path::new(p).is_file() {
                return Err(refuse(format!("hook program `{p}` is not a file")));
            }
        }
        // A path without a directory part (`capture.sh`) would be looked up on `PATH` by exec:
        // make every program path absolute so that exactly the named file runs.
        let mut cfg = cfg.clone();
        for p in std::iter::once(&mut cfg.capture_program).chain(cfg.tune_program.iter_mut()) {
            *p = std::path::absolute(&*p)
                .map_err(|e| refuse(format!("hook program `{p}`: {e}")))?
                .display()
                .to_string();
        }
        Ok(Self {
            cfg,
            wavelength_nm: None,
            gain: 1.0,
            exposure_s: 0.1,
            name,
        })
    }

    fn env(&self, frame: Option<u64>) -> Vec<(&'static str, String)> {
        let mut v = vec![
            ("CUTICLE_EXPOSURE_S", self.exposure_s.to_string()),
            ("CUTICLE_GAIN", self.gain.to_string()),
            ("CUTICLE_WATCH_DIR", self.cfg.watch_dir.clone()),
        ];
        if let Some(w) = self.wavelength_nm {
            v.push(("CUTICLE_WAVELENGTH_NM", w.to_string()));
        }
        if let Some(k) = frame {
            v.push(("CUTICLE_FRAME", k.to_string()));
        }
        v
    }

    fn run_hook(
        &self,
        program: &str,
        args: &[String],
        env: &[(&'static str, String)],
    ) -> Result<(), DeviceError> {
        let hook_err = |m: String| DeviceError::Hook {
            device: self.name.clone(),
            program: program.to_string(),
            message: m,
        };
        // "Text file busy" (ETXTBSY) means the program file is still open for writing
        // somewhere — being written, or its descriptor inherited by a process forked meanwhile
        // (a Linux race of any multithreaded spawner): it clears within milliseconds, so retry
        // for up to ~1 s before reporting.
        let mut tries = 0;
        let mut child = loop {
            let r = Command::new(program)
                .args(args)
                .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .spawn();
            match r {
                Err(e) if e.raw_os_error() == Some(libc::ETXTBSY) && tries < 100 => {
                    tries += 1;
                    std::thread::sleep(std::time::Duration::from_millis(10));
                }
                r => break r.map_err(|e| hook_err(format!("cannot start: {e}")))?,
            }
        };
        let mut stderr = child.stderr.take();
        let (tx, rx) = std::sync::mpsc::channel::<String>();
        std::thread::spawn(move || {
            let mut s = Vec::new();
            if let Some(e) = stderr.as_mut() {
                let _ = e.by_ref().take(8192).read_to_end(&mut s);
                let _ = tx.send(String::from_utf8_lossy(&s).trim().to_string());
                // Drain the rest so the child never blocks on a full pipe.
                let _ = std::io::copy(e, &mut std::io::sink());
            }
        });
        let deadline = Instant::now() + Duration::from_secs_f64(self.cfg.timeout_s);
        let status = loop {
            match child.try_wait() {
                Ok(Some(s)) => break s,
                Ok(None) if Instant::now() >= deadline => {
                    let _ = child.kill();
                    let _ = child.wait();
                    return Err(hook_err(format!(
                        "still running after {} s; killed",
                        self.cfg.timeout_s
                    )));
                }
                Ok(None) => std::thread::sleep(Duration::from_millis(5)),
                Err(e) => return Err(hook_err(e.to_string())),
            }
        };
        // A hook that leaves a background process holding stderr must not hang the capture.
        let err = rx
            .recv_timeout(Duration::from_millis(200))
            .unwrap_or_default();
        if !status.success() {
            return Err(hook_err(format!(
                "exited with {status}{}",
                if err.is_empty() {
                    String::new()
                } else {
                    format!(": {err}")
                }
            )));
        }
        Ok(())
    }

    fn format_of(&self, p: &Path) -> Option<FrameFormat> {
        let ext = p.extension()?.to_str()?.to_ascii_lowercase();
        let f = match ext.as_str() {
            "csv" => FrameFormat::Csv,
            "bmp" => FrameFormat::Bmp,
            _ => return None,
        };
        self.cfg.formats.contains(&f).then_some(f)
    }

    fn snapshot(&self) -> Result<Snapshot, DeviceError> {
        let rd = std::fs::read_dir(&self.cfg.watch_dir).map_err(|e| DeviceError::Io {
            device: self.name.clone(),
            message: format!("{}: {e}", self.cfg.watch_dir),
        })?;
        let mut m = Snapshot::new();
        for e in rd.flatten() {
            let p = e.path();
            if self.format_of(&p).is_none() {
                continue;
            }
            if let Ok(md) = e.metadata() {
                if md.is_file() {
                    m.insert(
                        p,
                        (md.len(), md.modified().unwrap_or(SystemTime::UNIX_EPOCH)),
                    );
                }
            }
        }
        Ok(m)
    }
}

impl Camera for LctfFileCamera {
    fn tune(&mut self, wavelength_nm: f64) -> Result<(), DeviceError> {
        self.wavelength_nm = Some(wavelength_nm);
        if let Some(p) = self.cfg.tune_program.clone() {
            let env = self.env(None);
            self.run_hook(&p, &self.cfg.tune_args.clone(), &env)?;
        }
        Ok(())
    }
    fn set_exposure(&mut self, seconds: f64) -> Result<(), DeviceError> {
        self.exposure_s = seconds;
        Ok(())
    }
    fn set_gain(&mut self, gain: f64) -> Result<(), DeviceError> {
        self.gain = gain;
        Ok(())
    }
    fn capture(&mut self, frame: u64) -> Result<Frame, DeviceError> {
        let before = self.snapshot()?;
        let env = self.env(Some(frame));
        let prog = self.cfg.capture_program.clone();
        self.run_hook(&prog, &self.cfg.capture_args.clone(), &env)?;
        let deadline = Instant::now() + Duration::from_secs_f64(self.cfg.timeout_s);
        let stable = Duration::from_secs_f64(self.cfg.stable_s);
        let mut seen: Option<(PathBuf, u64, Instant)> = None;
        loop {
            let now = Instant::now();
            let snap = self.snapshot()?;
            let newest = snap
                .iter()
                .filter(|(p, v)| before.get(*p) != Some(v))
                .max_by_key(|(_, v)| v.1)
                .map(|(p, v)| (p.clone(), v.0));
            match (&seen, newest) {
                (Some((p, len, since)), Some((q, l))) if *p == q && *len == l => {
                    if now - *since >= stable && l > 0 {
                        break;
                    }
                }
                (_, Some((q, l))) => seen = Some((q, l, now)),
                (_, None) => {}
            }
            if now >= deadline {
                return Err(DeviceError::Timeout {
                    device: self.name.clone(),
                    waiting_for: format!(
                        "a new frame file in {} (frame {frame})",
                        self.cfg.watch_dir
                    ),
                    seconds: self.cfg.timeout_s,
                });
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let (path, _, _) = seen.ok_or_else(|| DeviceError::Io {
            device: self.name.clone(),
            message: "frame file vanished".into(),
        })?;
        let bytes = std::fs::read(&path).map_err(|e| DeviceError::Io {
            device: self.name.clone(),
            message: format!("{}: {e}", path.display()),
        })?;
        let src = path.display().to_string();
        let parsed = match self.format_of(&path) {
            Some(FrameFormat::Bmp) => Frame::parse_bmp(&bytes, &src),
            _ => Frame::parse_csv(&bytes, &src),
        };
        let f = parsed.map_err(|e| DeviceError::BadFrame {
            device: self.name.clone(),
            message: e.to_string(),
        })?;
        if self.cfg.delete_after_read {
            let _ = std::fs::remove_file(&path);
        }
        Ok(f)
    }
}

#[cfg(all(test, unix))]
mod tests {
    use super::*;
    use crate::acquire::frame::{FRAME_HEIGHT, FRAME_WIDTH};
    use std::os::unix::fs::PermissionsExt;

    fn tmpdir(tag: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("cuticle-lctf-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn script(dir: &Path, name: &str, body: &str) -> String {
        let p = dir.join(name);
        std::fs::write(&p, format!("#!/bin/sh\n{body}\n")).unwrap();
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755)).unwrap();
        p.display().to_string()
    }

    fn cfg(watch: &Path, prog: String, args: Vec<String>) -> LctfConfig {
        LctfConfig {
            watch_dir: watch.display().to_string(),
            capture_program: prog,
            capture_args: args,
            tune_program: None,
            tune_args: vec![],
            timeout_s: 5.0,
            stable_s: 0.05,
            formats: vec![FrameFormat::Csv, FrameFormat::Bmp],
            delete_after_read: false,
        }
    }

    fn fixture() -> Frame {
        let data = (0..FRAME_WIDTH * FRAME_HEIGHT)
            .map(|i| (i % 1000) as u16)
            .collect();
        Frame::new(FRAME_WIDTH, FRAME_HEIGHT, data).unwrap()
    }

    #[test]
    fn lctf_hook_frame_is_parsed_and_arguments_are_literal() {
        let d = tmpdir("ok");
        let watch = d.join("watch");
        std::fs::create_dir_all(&watch).unwrap();
        let src = d.join("fixture.csv");
        std::fs::write(&src, fixture().to_csv_bytes()).unwrap();
        // The hook copies the fixture under the frame number and records its argv and env.
        let prog = script(
            &d,
            "capture.sh",
            &format!(
                "printf '%s\\n' \"$@\" > {log}\necho \"$CUTICLE_WAVELENGTH_NM $CUTICLE_FRAME $CUTICLE_GAIN\" >> {log}\n\
                 cp {src} \"$CUTICLE_WATCH_DIR/f$CUTICLE_FRAME.csv.part\" && mv \"$CUTICLE_WATCH_DIR/f$CUTICLE_FRAME.csv.part\" \"$CUTICLE_WATCH_DIR/f$CUTICLE_FRAME.csv\"",
                log = d.join("argv.txt").display(),
                src = src.display()
            ),
        );
        let nasty = "$(touch pwned); rm -rf / `id`".to_string();
        let mut cam =
            LctfFileCamera::new(&cfg(&watch, prog, vec![nasty.clone(), "a b".into()])).unwrap();
        cam.tune(550.0).unwrap();
        cam.set_gain(256.0).unwrap();
        let f = cam.capture(42).unwrap();
        assert_eq!(f, fixture());
        let argv = std::fs::read_to_string(d.join("argv.txt")).unwrap();
        let lines: Vec<&str> = argv.lines().collect();
        assert_eq!(lines, [nasty.as_str(), "a b", "550 42 256"]);
        assert!(!d.join("pwned").exists() && !watch.join("pwned").exists());
        // A second capture sees the next new file, not the old one.
        let f2 = cam.capture(43).unwrap();
        assert_eq!(f2, fixture());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn lctf_hook_program_without_a_folder_runs_that_file_not_one_on_path() {
        // `Cargo.toml` exists in the test's working folder (the package root) but is not
        // executable; were it looked up on PATH the error would be "No such file".
        let d = tmpdir("bare");
        let mut cam = LctfFileCamera::new(&cfg(&d, "Cargo.toml".into(), vec![])).unwrap();
        match cam.capture(0).unwrap_err() {
            DeviceError::Hook {
                program, message, ..
            } => {
                let want = std::env::current_dir().unwrap().join("Cargo.toml");
                assert_eq!(Path::new(&program), want);
                assert!(message.contains("ermission denied"), "{message}");
            }
            e => panic!("{e}"),
        }
        // A plan given without a folder (`cuticle acquire plan.toml`) anchors its paths at
        // "", which leaves exactly such a bare name: `new` is what makes it safe.
        let c = cfg(&d, "capture.sh".into(), vec![]).resolved(Path::new(""));
        assert_eq!(c.capture_program, "capture.sh");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn lctf_refuses_truncated_out_of_range_and_missing_frames() {
        let d = tmpdir("bad");
        let watch = d.join("watch");
        std::fs::create_dir_all(&watch).unwrap();
        let mut csv = fixture().to_csv_bytes();
        csv.truncate(csv.len() / 2);
        std::fs::write(d.join("half.csv"), &csv).unwrap();
        let prog = script(
            &d,
            "half.sh",
            &format!(
                "cp {} \"$CUTICLE_WATCH_DIR/x$CUTICLE_FRAME.csv\"",
                d.join("half.csv").display()
            ),
        );
        let mut cam = LctfFileCamera::new(&cfg(&watch, prog, vec![])).unwrap();
        let e = cam.capture(1).unwrap_err().to_string();
        assert!(
            e.contains("bad frame") && e.contains("values, expected 656"),
            "{e}"
        );
        let mut big = fixture();
        big = Frame::new(FRAME_WIDTH, FRAME_HEIGHT, big.data().to_vec()).unwrap();
        let mut text = String::from_utf8(big.to_csv_bytes()).unwrap();
        text.replace_range(0..1, "2000");
        std::fs::write(d.join("big.csv"), text).unwrap();
        let prog = script(
            &d,
            "big.sh",
            &format!(
                "cp {} \"$CUTICLE_WATCH_DIR/y$CUTICLE_FRAME.csv\"",
                d.join("big.csv").display()
            ),
        );
        let mut cam = LctfFileCamera::new(&cfg(&watch, prog, vec![])).unwrap();
        let e = cam.capture(2).unwrap_err().to_string();
        assert!(e.contains("10-bit range"), "{e}");
        // The hook writes nothing: timeout.
        let prog = script(&d, "none.sh", "exit 0");
        let mut c = cfg(&watch, prog, vec![]);
        c.timeout_s = 0.3;
        let mut cam = LctfFileCamera::new(&c).unwrap();
        let e = cam.capture(3).unwrap_err().to_string();
        assert!(
            e.contains("timed out") && e.contains("new frame file"),
            "{e}"
        );
        // The hook fails: its status and stderr are reported.
        let prog = script(&d, "fail.sh", "echo 'camera busy' >&2; exit 3");
        let mut cam = LctfFileCamera::new(&cfg(&watch, prog, vec![])).unwrap();
        let e = cam.capture(4).unwrap_err().to_string();
        assert!(
            e.contains("camera busy") && e.contains("exit status: 3"),
            "{e}"
        );
        // No such program / folder.
        assert!(LctfFileCamera::new(&cfg(&watch, "/nonexistent/prog".into(), vec![])).is_err());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn lctf_waits_for_a_slowly_written_bmp() {
        let d = tmpdir("slow");
        let watch = d.join("watch");
        std::fs::create_dir_all(&watch).unwrap();
        let bmp = fixture().to_bmp8_bytes();
        let (a, b) = bmp.split_at(bmp.len() / 3);
        std::fs::write(d.join("a.part"), a).unwrap();
        std::fs::write(d.join("b.part"), b).unwrap();
        // Writes the first third, returns, and finishes the file in the background later.
        let prog = script(
            &d,
            "slow.sh",
            &format!(
                "out=\"$CUTICLE_WATCH_DIR/s$CUTICLE_FRAME.bmp\"\ncat {a} > \"$out\"\n(sleep 0.3; cat {b} >> \"$out\") &",
                a = d.join("a.part").display(),
                b = d.join("b.part").display()
            ),
        );
        let mut c = cfg(&watch, prog, vec![]);
        c.stable_s = 0.6;
        let mut cam = LctfFileCamera::new(&c).unwrap();
        let f = cam.capture(5).unwrap();
        for (x, y) in fixture().data().iter().zip(f.data()) {
            assert_eq!(x / 4 * 4, *y);
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
