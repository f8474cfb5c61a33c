//! `cuticle sample --tempering --chains DIR [--resume]` through the installed binary: a run
//! SIGKILLed mid-way and resumed leaves the same `chain.csv`, `rungs.csv` and `state.json`
//! (byte for byte) and the same report as an uninterrupted run with the same seed; a taken
//! folder without `--resume`, another seed, a plain run's folder (and the plain sampler on a
//! tempered folder) and a folder without a saved state are refused, exit status 2, naming the
//! field and the fix.

use cuticle::recovery::{diffuse_c, simulate_leaf, SPECIES};
use cuticle::registry::Registry;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

/// Steps of the tempered runs: long enough that a kill right after the first checkpoint (step
/// 100) lands well before the end.
const STEPS: &str = "4000";

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("cuticle-cli-tres-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A one-band (550 nm) mirror dataset of a coffee leaf (d = 403 nm) with 5 % noise.
fn dataset(dir: &Path) -> PathBuf {
    let reg = Registry::builtin().unwrap();
    let m = reg.get("leaf_mirror").unwrap();
    let c = diffuse_c(&reg, &[550.0]).unwrap();
    let (_, obs, _) = simulate_leaf(&m, &c, &SPECIES[0], &[550.0], 0.05, 5).unwrap();
    let outs: Vec<&str> = m.outputs().iter().map(|o| o.name).collect();
    let mut s = String::from(
        "leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma,mode\n",
    );
    for o in &obs {
        let ch = match outs[o.output] {
            "brf_s" => "s",
            "brf_p" => "p",
            other => panic!("unexpected output {other}"),
        };
        s.push_str(&format!(
            "coffee-1,{:?},{:?},{:?},{:?},{ch},brf,{:?},{:?},mirror\n",
            o.geom.theta_i.to_degrees(),
            o.geom.theta_r.to_degrees(),
            o.geom.phi.to_degrees(),
            o.geom.wavelength_nm,
            o.value,
            o.sigma
        ));
    }
    let p = dir.join("coffee.csv");
    std::fs::write(&p, s).unwrap();
    p
}

fn base(data: &Path) -> Vec<String> {
    [
        "sample",
        data.to_str().unwrap(),
        "--model",
        "leaf_mirror",
        "--free",
        "sigma_nm,thickness_nm",
        "--per-band",
        "k_l",
        "--start",
        "sigma_nm=30",
        "--start",
        "thickness_nm=300",
        "--bounds",
        "sigma_nm=10:250",
        "--bounds",
        "thickness_nm=0:1000",
        "--quiet",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect()
}

fn tempered(data: &Path, chains: &Path, extra: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_cuticle"));
    c.args(base(data))
        .args([
            "--tempering",
            "--temps",
            "4",
            "--walkers",
            "12",
            "--tempering-steps",
            STEPS,
            "--extra-bands",
            "900",
            "--format",
            "json",
            "--chains",
            chains.to_str().unwrap(),
        ])
        .args(extra);
    c
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn ok(o: &Output) -> serde_json::Value {
    assert!(
        o.status.success(),
        "status {:?}\nstderr: {}",
        o.status,
        text(&o.stderr)
    );
    serde_json::from_slice(&o.stdout).unwrap()
}

/// Exit status 2 and the one-line message.
fn refused(o: &Output) -> String {
    assert_eq!(o.status.code(), Some(2), "stdout: {}", text(&o.stdout));
    text(&o.stderr)
}

fn folder(dir: &Path) -> Vec<(String, Vec<u8>)> {
    ["chain.csv", "rungs.csv", "state.json"]
        .iter()
        .map(|f| {
            (
                f.to_string(),
                std::fs::read(dir.join(f)).unwrap_or_default(),
            )
        })
        .collect()
}

fn state_step(dir: &Path) -> u64 {
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("state.json")).unwrap()).unwrap();
    s["state"]["step"].as_u64().unwrap()
}

#[test]
fn cli_tempered_run_killed_then_resumed_equals_an_uninterrupted_run() {
    let d = tmp("kill");
    let data = dataset(&d);
    let (a, b) = (d.join("A"), d.join("B"));
    let ra = ok(&tempered(&data, &a, &[]).output().unwrap());
    let files: Vec<String> = ra["files"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap().to_string())
        .collect();
    for f in ["chain.csv", "rungs.csv", "state.json", "summary.json"] {
        assert!(
            files.iter().any(|p| p.ends_with(f)) && a.join(f).is_file(),
            "{f}: {files:?}"
        );
    }
    assert_eq!(state_step(&a), 4000);
    // SIGKILL the CLI right after its first checkpoint.
    let mut child = tempered(&data, &b, &[])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = std::time::Instant::now();
    while !b.join("state.json").is_file() && child.try_wait().unwrap().is_none() {
        assert!(t0.elapsed().as_secs() < 120, "child stuck");
        std::thread::sleep(std::time::Duration::from_millis(1));
    }
    child.kill().unwrap();
    let st = child.wait().unwrap();
    let at = state_step(&b);
    assert!(
        !st.success() && at < 4000,
        "the kill landed after the run ended (state at step {at})"
    );
    // Without --resume the folder is refused, naming the fix; nothing changes.
    let before = folder(&b);
    let e = refused(&tempered(&data, &b, &[]).output().unwrap());
    assert!(e.contains("earlier run") && e.contains("--resume"), "{e}");
    // Another seed: refused, naming the field and both values.
    let e = refused(
        &tempered(&data, &b, &["--resume", "--seed", "2"])
            .output()
            .unwrap(),
    );
    assert!(e.contains("seed = 2") && e.contains("`1`"), "{e}");
    // The plain sampler does not resume a tempered run.
    let o = Command::new(env!("CARGO_BIN_EXE_cuticle"))
        .args(base(&data))
        .args(["--chains", b.to_str().unwrap(), "--resume"])
        .output()
        .unwrap();
    let e = refused(&o);
    assert!(
        e.contains("parallel-tempered") && e.contains("--tempering"),
        "{e}"
    );
    assert_eq!(folder(&b), before);
    // Resumed: the folder and the report equal the uninterrupted run's.
    let rb = ok(&tempered(&data, &b, &["--resume"]).output().unwrap());
    assert_eq!(rb["resumed_from"].as_u64(), Some(at));
    assert!(ra["resumed_from"].is_null());
    assert!(folder(&a) == folder(&b), "the resumed folder differs");
    for k in [
        "modes",
        "betas",
        "swap_acceptance",
        "pooled_medians",
        "steps",
        "burn",
        "warnings",
    ] {
        assert_eq!(ra[k], rb[k], "{k}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn cli_tempered_resume_refuses_a_plain_run_and_a_folder_without_a_state() {
    let d = tmp("refuse");
    let data = dataset(&d);
    let plain = d.join("P");
    let o = Command::new(env!("CARGO_BIN_EXE_cuticle"))
        .args(base(&data))
        .args([
            "--steps",
            "500",
            "--tau-factor",
            "0",
            "--walkers",
            "12",
            "--chains",
            plain.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let e = refused(&tempered(&data, &plain, &["--resume"]).output().unwrap());
    assert!(
        e.contains("plain ensemble run") && e.contains("without --tempering"),
        "{e}"
    );
    // A tempered run into the plain folder without --resume: refused, naming --resume.
    let e = refused(&tempered(&data, &plain, &[]).output().unwrap());
    assert!(e.contains("--resume"), "{e}");
    let empty = d.join("E");
    let e = refused(&tempered(&data, &empty, &["--resume"]).output().unwrap());
    assert!(
        e.contains("state.json") && e.contains("no saved run") && e.contains("without --resume"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
