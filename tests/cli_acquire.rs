//! The acquisition chain from the command line (issue 5's proof): `cuticle acquire` on the
//! shipped mirror plan with the simulated instrument and `--bands 460,550,660`, `cuticle
//! reduce` to a dataset in the data-layer schema, `cuticle stats`, `acquire --fit` (estimates
//! with uncertainty, `fit_live.json`), the progress bar (only on a terminal, not with
//! `--quiet`), output into a closed pipe (a quiet exit, never a panic), located validation
//! errors, and `--format parquet` (with the `parquet` feature; without it, a clear refusal).

use cuticle::data::{Channel, Dataset, Mode, Quantity};
use std::os::fd::{FromRawFd, OwnedFd};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;

const BANDS: &str = "460,550,660";

fn plan(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("datasets/plans")
        .join(name)
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cuticle-cli-acq-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn cuticle(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cuticle"));
    c.args(args);
    c
}

fn run(args: &[&str]) -> Output {
    cuticle(args).output().unwrap()
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "status {:?}\nstdout: {}\nstderr: {}",
        o.status,
        text(&o.stdout),
        text(&o.stderr)
    );
    text(&o.stdout)
}

/// One short simulated run and its reduction, shared by the tests: (RUN, DATASET).
fn short_run() -> &'static (PathBuf, PathBuf) {
    static RUN: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    RUN.get_or_init(|| {
        let d = tmp("shared");
        let (run_dir, ds) = (d.join("RUN"), d.join("DATASET"));
        let p = plan("thesis-mirror.toml");
        let o = run(&[
            "acquire",
            p.to_str().unwrap(),
            "--device",
            "sim",
            "--out",
            run_dir.to_str().unwrap(),
            "--bands",
            BANDS,
        ]);
        let out = ok(&o);
        // The plan estimate comes first, then the summary.
        let first = out.lines().next().unwrap();
        assert!(
            first.contains("229 frames (222 leaf, 6 white, 1 dark)") && first.contains(" h, "),
            "{out}"
        );
        assert!(out.contains("229 of 229 frames (229 written now)"), "{out}");
        // stderr is not a terminal here: operator steps, but no progress bar.
        let err = text(&o.stderr);
        assert!(err.contains("operator step:"), "{err}");
        assert!(!err.contains('\r') && !err.contains("frames/s"), "{err}");
        let o = run(&[
            "reduce",
            run_dir.to_str().unwrap(),
            "--out",
            ds.to_str().unwrap(),
        ]);
        let out = ok(&o);
        assert!(out.starts_with("reduced 229 frames"), "{out}");
        assert!(!text(&o.stderr).contains("reducing ["));
        (run_dir, ds)
    })
}

#[test]
fn cli_acquire_then_reduce_gives_a_dataset_in_the_schema() {
    let (_, ds_dir) = short_run();
    assert!(ds_dir.join("data.csv").is_file() && ds_dir.join("manifest.toml").is_file());
    let header = std::fs::read_to_string(ds_dir.join("data.csv")).unwrap();
    assert_eq!(
        header.lines().next().unwrap(),
        "leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma,mode"
    );
    let ds = Dataset::load(ds_dir).unwrap();
    // 37 mirror angles × 3 bands, channels total, s, p and stokes_q, BRF, mode mirror.
    assert_eq!(ds.len(), 37 * 3 * 4);
    assert_eq!(ds.quantity(), Quantity::Brf);
    let mut chans: Vec<Channel> = ds.channel().to_vec();
    chans.sort_by_key(|c| c.as_str());
    chans.dedup();
    assert_eq!(
        chans,
        [Channel::P, Channel::S, Channel::StokesQ, Channel::Total]
    );
    assert!(ds.mode().iter().all(|m| *m == Some(Mode::Mirror)));
    let mut wl: Vec<f64> = ds.wavelength_nm().to_vec();
    wl.sort_by(f64::total_cmp);
    wl.dedup();
    assert_eq!(wl, [460.0, 550.0, 660.0]);
    assert!(ds.leaf_ids().iter().all(|l| l.as_str() == "coffee-01"));
    for i in 0..ds.len() {
        let r = ds.row(i);
        assert!(r.theta_i_deg == r.theta_r_deg && r.phi_deg == 180.0);
        assert!(r.sigma > 0.0 && r.value.is_finite());
    }
    // The mirror run has no unpolarized channel: stats says so and exits 0.
    let o = run(&["stats", ds_dir.to_str().unwrap()]);
    assert!(ok(&o).contains("no unpolarized rows"));
}

#[test]
fn cli_acquire_fit_prints_estimates_with_uncertainty_and_writes_fit_live_json() {
    let d = tmp("fit");
    let run_dir = d.join("RUN");
    let p = plan("thesis-mirror.toml");
    // σs and k_l(λ) free, the rest at the simulator's truth (the plan's [simulator.params]).
    let o = run(&[
        "acquire",
        p.to_str().unwrap(),
        "--device",
        "sim",
        "--out",
        run_dir.to_str().unwrap(),
        "--bands",
        BANDS,
        "--fit",
        "leaf_mirror",
        "--fix",
        "lc_nm=1200",
        "--fix",
        "n_w=1.5075",
        "--fix",
        "n_w_slope=-1.25e-4",
        "--fix",
        "thickness_nm=403",
        "--fix",
        "n_sub=1.415",
        "--fix",
        "omega_sr=1",
    ]);
    let out = ok(&o);
    assert!(out.contains("229 of 229 frames"), "{out}");
    let err = text(&o.stderr);
    let lines: Vec<&str> = err
        .lines()
        .filter(|l| l.starts_with("fit leaf_mirror after "))
        .collect();
    assert!(
        lines.len() >= 2,
        "live estimates while the data arrive:\n{err}"
    );
    let last = lines.last().unwrap();
    assert!(last.contains("229/229 frames (complete run)"), "{last}");
    assert!(
        last.contains("sigma_nm = ") && last.contains(" ± "),
        "{last}"
    );
    assert!(err.contains("fit_live.json"), "{err}");
    let j: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run_dir.join("fit_live.json")).unwrap())
            .unwrap();
    assert_eq!(j["model"], "leaf_mirror");
    assert_eq!(j["estimates"].as_array().unwrap().len(), lines.len());
    let f = &j["final"];
    assert_eq!(f["success"], true);
    let sig = f["params"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == "sigma_nm")
        .unwrap();
    let (v, se) = (
        sig["value"].as_f64().unwrap(),
        sig["stderr"].as_f64().unwrap(),
    );
    // The simulated leaf has σs = 71.67 nm.
    assert!(se > 0.0 && se < 5.0, "stderr {se}");
    assert!((v - 71.67).abs() < 5.0 * se, "σs = {v} ± {se}");
    let chi = f["reduced_chi2"].as_f64().unwrap();
    assert!(chi > 0.5 && chi < 2.0, "chi2/dof {chi}");
    // A parameter the model does not have is refused before anything moves.
    let o = run(&[
        "acquire",
        p.to_str().unwrap(),
        "--out",
        d.join("RUN2").to_str().unwrap(),
        "--bands",
        BANDS,
        "--fit",
        "leaf_mirror",
        "--fix",
        "sigma_s=3",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o.stderr).contains("sigma_s"), "{}", text(&o.stderr));
    assert!(!d.join("RUN2").join("frames.csv").exists());
    let _ = std::fs::remove_dir_all(&d);
}

/// A pipe whose reading end is already closed: every write to it fails with EPIPE.
fn closed_pipe() -> Stdio {
    let mut fds = [0; 2];
    assert_eq!(unsafe { libc::pipe(fds.as_mut_ptr()) }, 0);
    unsafe {
        libc::close(fds[0]);
        Stdio::from(OwnedFd::from_raw_fd(fds[1]))
    }
}

#[test]
fn cli_output_into_a_closed_pipe_exits_quietly() {
    let (run_dir, ds) = short_run();
    let d = tmp("pipe");
    let mirror = plan("thesis-mirror.toml");
    let out_ds = d.join("DS");
    let cases: Vec<Vec<&str>> = vec![
        vec![
            "reduce",
            run_dir.to_str().unwrap(),
            "--out",
            out_ds.to_str().unwrap(),
        ],
        vec!["stats", ds.to_str().unwrap()],
        vec!["acquire", mirror.to_str().unwrap(), "--dry-run"],
        vec!["models"],
        vec!["models", "--format", "json"],
        vec!["models", "show", "leaf_mirror"],
        vec![
            "fit",
            ds.to_str().unwrap(),
            "--model",
            "leaf_mirror",
            "--format",
            "json",
        ],
        vec!["eval", "fresnel", "--geom", "theta_i_deg=30"],
    ];
    for args in &cases {
        let o = cuticle(args)
            .stdout(closed_pipe())
            .stderr(Stdio::piped())
            .output()
            .unwrap();
        let err = text(&o.stderr);
        assert!(
            o.status.success(),
            "{args:?}: status {:?}, stderr: {err}",
            o.status
        );
        assert!(
            !err.contains("panicked") && !err.contains("Broken pipe"),
            "{args:?}: {err}"
        );
    }
    // The work was still done: the reduction wrote its dataset.
    assert!(out_ds.join("data.csv").is_file());
    // A closed stderr does not stop an acquisition either.
    let run2 = d.join("RUN");
    let o = cuticle(&[
        "acquire",
        mirror.to_str().unwrap(),
        "--bands",
        "550",
        "--out",
        run2.to_str().unwrap(),
    ])
    .stdout(closed_pipe())
    .stderr(closed_pipe())
    .status()
    .unwrap();
    assert!(o.success(), "{o:?}");
    assert_eq!(
        std::fs::read_to_string(run2.join("frames.csv"))
            .unwrap()
            .lines()
            .count(),
        1 + 77
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// Run `cuticle args` with stderr on a pseudo-terminal; returns what it drew there.
fn stderr_on_a_terminal(args: &[&str]) -> String {
    let (mut master, mut slave) = (0, 0);
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            std::ptr::null_mut(),
            std::ptr::null(),
            std::ptr::null(),
        )
    };
    assert_eq!(r, 0, "openpty");
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
    let mut child = cuticle(args)
        .stdout(Stdio::null())
        .stderr(Stdio::from(slave))
        .spawn()
        .unwrap();
    // The parent's copy of the slave went into the Command, which is dropped after spawn, so
    // reading the master ends (EIO) when the child exits.
    let reader = std::thread::spawn(move || {
        let mut f = std::fs::File::from(master);
        let mut buf = Vec::new();
        let mut chunk = [0u8; 4096];
        loop {
            match std::io::Read::read(&mut f, &mut chunk) {
                Ok(0) | Err(_) => break,
                Ok(n) => buf.extend_from_slice(&chunk[..n]),
            }
        }
        buf
    });
    let st = child.wait().unwrap();
    assert!(st.success(), "{args:?}: {st:?}");
    text(&reader.join().unwrap())
}

#[test]
fn cli_progress_bar_is_drawn_on_a_terminal_and_not_with_quiet() {
    let d = tmp("bar");
    let mirror = plan("thesis-mirror.toml");
    let (a, b) = (d.join("A"), d.join("B"));
    let base = |out: &Path| {
        vec![
            "acquire".to_string(),
            mirror.to_str().unwrap().into(),
            "--bands".into(),
            "550".into(),
            "--out".into(),
            out.to_str().unwrap().into(),
        ]
    };
    let args = base(&a);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let tty = stderr_on_a_terminal(&args);
    // The final bar: frames done, rate and time left.
    assert!(
        tty.contains(&format!("\r[{}] 77/77 frames (100.0 %), ", "#".repeat(30))),
        "{tty:?}"
    );
    assert!(tty.contains(" frames/s, 0:00:00 left"), "{tty:?}");
    assert!(tty.contains("operator step:"), "{tty:?}");
    let mut args = base(&b);
    args.push("--quiet".into());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let quiet = stderr_on_a_terminal(&args);
    assert!(
        !quiet.contains("frames/s") && !quiet.contains("\r["),
        "{quiet:?}"
    );
    assert!(quiet.contains("operator step:"), "{quiet:?}");
    // The reduction's bar, and its absence with --quiet.
    let ds = d.join("DS");
    let tty = stderr_on_a_terminal(&["reduce", a.to_str().unwrap(), "--out", ds.to_str().unwrap()]);
    assert!(
        tty.contains("reducing [") && tty.contains("77/77 frames (100.0 %)"),
        "{tty:?}"
    );
    let tty = stderr_on_a_terminal(&[
        "reduce",
        a.to_str().unwrap(),
        "--out",
        ds.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(!tty.contains("reducing ["), "{tty:?}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn cli_fit_refuses_a_row_outside_the_models_table_at_file_line_column() {
    let d = tmp("table");
    let f = d.join("leaf.csv");
    std::fs::write(
        &f,
        "leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma\n\
         a,30,30,180,550,s,brf,0.1,0.01\n\
         a,30,30,180,350,s,brf,0.1,0.01\n\
         a,30,30,180,650,s,brf,0.1,0.01\n",
    )
    .unwrap();
    for cmd in [
        vec![
            "fit",
            f.to_str().unwrap(),
            "--model",
            "leaf_mirror_prospect",
        ],
        vec![
            "sample",
            f.to_str().unwrap(),
            "--model",
            "leaf_mirror_prospect",
            "--steps",
            "10",
        ],
        vec![
            "compare",
            f.to_str().unwrap(),
            "--models",
            "leaf_mirror_prospect",
            "--channels",
            "s",
            "--no-evidence",
        ],
    ] {
        let o = run(&cmd);
        let err = text(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{cmd:?}: {err}");
        assert!(
            err.starts_with(&format!(
                "error: {}:3:5: wavelength_nm = 350: ",
                f.display()
            )),
            "{cmd:?}: {err}"
        );
        assert!(
            err.contains("[400, 2500] nm") && err.contains("drop these rows"),
            "{err}"
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[cfg(feature = "parquet")]
#[test]
fn cli_reduce_format_parquet_round_trips_the_csv_dataset_exactly() {
    let (run_dir, ds) = short_run();
    let d = tmp("parquet");
    let pq = d.join("DSP");
    let o = run(&[
        "reduce",
        run_dir.to_str().unwrap(),
        "--out",
        pq.to_str().unwrap(),
        "--format",
        "parquet",
    ]);
    ok(&o);
    assert!(pq.join("data.parquet").is_file() && pq.join("manifest.toml").is_file());
    assert!(!pq.join("data.csv").exists());
    let (a, b) = (Dataset::load(ds).unwrap(), Dataset::load(&pq).unwrap());
    assert_eq!(a.to_csv_string(), b.to_csv_string());
    // The commands read it like the CSV dataset.
    let s1 = ok(&run(&[
        "fit",
        ds.to_str().unwrap(),
        "--model",
        "leaf_mirror",
        "--format",
        "brief",
    ]));
    let s2 = ok(&run(&[
        "fit",
        pq.to_str().unwrap(),
        "--model",
        "leaf_mirror",
        "--format",
        "brief",
    ]));
    let strip = |s: &str| s.split(" (").next().unwrap_or("").to_string();
    assert_eq!(strip(&s1), strip(&s2));
    let _ = std::fs::remove_dir_all(&d);
}

#[cfg(not(feature = "parquet"))]
#[test]
fn cli_reduce_format_parquet_without_the_feature_says_how_to_get_it() {
    let (run_dir, _) = short_run();
    let d = tmp("noparquet");
    let o = run(&[
        "reduce",
        run_dir.to_str().unwrap(),
        "--out",
        d.join("DSP").to_str().unwrap(),
        "--format",
        "parquet",
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = text(&o.stderr);
    assert!(err.contains("--features parquet"), "{err}");
    let _ = std::fs::remove_dir_all(&d);
}

/// Every file of a RUN folder except the journal (whose wall-clock times differ), with bytes.
fn run_files(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else if p.file_name().unwrap() != "journal.jsonl" {
                let rel = p.strip_prefix(dir).unwrap().to_path_buf();
                out.push((rel, std::fs::read(&p).unwrap()));
            }
        }
    }
    out.sort();
    out
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

#[test]
fn cli_acquire_killed_then_resumed_equals_an_uninterrupted_run() {
    let d = tmp("kill");
    let mirror = plan("thesis-mirror.toml");
    let (a, b) = (d.join("A"), d.join("B"));
    let args = |out: &Path| {
        vec![
            "acquire".to_string(),
            mirror.to_str().unwrap().into(),
            "--bands".into(),
            "550,660".into(),
            "--out".into(),
            out.to_str().unwrap().into(),
        ]
    };
    ok(&run(&strs(&args(&a))));
    // SIGKILL the CLI once a third of the frames are written.
    let mut child = cuticle(&strs(&args(&b)))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let lines = || {
        std::fs::read_to_string(b.join("frames.csv"))
            .map(|t| t.lines().count())
            .unwrap_or(0)
    };
    let t0 = std::time::Instant::now();
    while lines() < 50 && child.try_wait().unwrap().is_none() {
        assert!(t0.elapsed().as_secs() < 120, "child stuck");
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap();
    let st = child.wait().unwrap();
    let total = std::fs::read_to_string(a.join("frames.csv"))
        .unwrap()
        .lines()
        .count();
    assert!(
        !st.success() && lines() < total,
        "the kill landed after the run ended"
    );
    // Without --resume the partial folder is refused, naming the fix; nothing changes.
    let before = run_files(&b);
    let o = run(&strs(&args(&b)));
    assert_eq!(o.status.code(), Some(2));
    let err = text(&o.stderr);
    assert!(
        err.contains("already holds") && err.contains("--resume"),
        "{err}"
    );
    assert_eq!(run_files(&b), before);
    // With --resume it finishes; the RUN folder equals the uninterrupted one byte for byte.
    let mut resume = args(&b);
    resume.push("--resume".into());
    let out = ok(&run(&strs(&resume)));
    assert!(out.contains(", resumed after "), "{out}");
    assert_eq!(run_files(&a), run_files(&b));
    let _ = std::fs::remove_dir_all(&d);
}
