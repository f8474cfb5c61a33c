//! Tempered runs on disk (`cuticle::sample`'s tempered layout: `chain.csv`, `rungs.csv`,
//! `state.json`): a run stopped after k steps, or killed with its files ahead of the last
//! checkpoint and a torn last row, then resumed from the folder, equals an uninterrupted run
//! with the same seed bit for bit — chain, ladder, swap counts, state, evidence and the files
//! themselves; and the refusals (a folder that holds a run, a saved run that differs, a plain
//! run's folder, no saved state) name the field, the value and the fix.

use cuticle::sample::{
    run_tempered, RunSetup, SampleError, SavedTemperedRun, TemperedChainFiles, FLUSH_EVERY,
};
use cuticle::solve::mcmc::targets::{EvidencePrior, GaussEvidence};
use cuticle::solve::mcmc::{
    EvidenceMethod, Ladder, LadderAdaptation, ParallelTempering, Parallelism, TemperedConfig,
};
use std::path::{Path, PathBuf};

const TOTAL: u64 = 260;
const SEED: u64 = 17;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "cuticle-tempered-resume-{}-{name}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn target() -> GaussEvidence {
    GaussEvidence {
        mu: vec![0.5, -0.25],
        sigma: 0.3,
        prior: EvidencePrior::Uniform(3.0),
    }
}

fn names() -> Vec<String> {
    vec!["a".into(), "b".into()]
}

fn config() -> TemperedConfig {
    TemperedConfig::default()
        .with_parallelism(Parallelism::Serial)
        .with_adaptation(LadderAdaptation {
            lag: 1000.0,
            time: 50.0,
            stop_after: 150,
        })
}

fn setup(seed: u64) -> RunSetup {
    vec![
        ("model", "gauss_evidence".into()),
        ("temps", "4".into()),
        ("seed", seed.to_string()),
    ]
}

/// A fresh sampler: 4 finite rungs to T = 50 plus β = 0, 8 walkers from the prior.
fn fresh(t: &GaussEvidence) -> ParallelTempering<&GaussEvidence> {
    let ladder = Ladder::geometric(4, 50.0, true).unwrap();
    let initial: Vec<Vec<Vec<f64>>> = (0..ladder.len())
        .map(|r| t.prior_draws(8, SEED + r as u64))
        .collect();
    ParallelTempering::new(t, config(), ladder, &initial, SEED).unwrap()
}

/// Continue the run saved in `dir` to `TOTAL` steps.
fn resume<'a>(t: &'a GaussEvidence, dir: &Path) -> ParallelTempering<&'a GaussEvidence> {
    let saved = SavedTemperedRun::read(dir).unwrap();
    let (mut files, ckpt) = saved.resume(&names(), &setup(SEED), &config()).unwrap();
    let mut pt = ParallelTempering::from_checkpoint(t, ckpt).unwrap();
    run_tempered(&mut pt, Some(&mut files), TOTAL).unwrap();
    pt
}

fn files_of(dir: &Path) -> Vec<(String, Vec<u8>)> {
    ["chain.csv", "rungs.csv", "state.json"]
        .iter()
        .map(|f| (f.to_string(), std::fs::read(dir.join(f)).unwrap()))
        .collect()
}

fn evidence_bits(pt: &ParallelTempering<&GaussEvidence>) -> Vec<u64> {
    let mut v = Vec::new();
    for m in [
        EvidenceMethod::SteppingStone,
        EvidenceMethod::ThermodynamicIntegration,
    ] {
        let e = pt.evidence(m, 150).unwrap();
        v.extend([e.log_z.to_bits(), e.uncertainty.to_bits()]);
        v.extend(e.betas.iter().map(|b| b.to_bits()));
    }
    v
}

fn assert_same_run(
    a: &ParallelTempering<&GaussEvidence>,
    b: &ParallelTempering<&GaussEvidence>,
    da: &Path,
    db: &Path,
) {
    assert_eq!(a.state(), b.state(), "state differs");
    assert_eq!(a.history(), b.history(), "history differs");
    let (ca, cb) = (
        a.cold_chain().chain(0, 1, false).unwrap(),
        b.cold_chain().chain(0, 1, false).unwrap(),
    );
    let bits = |d: &cuticle::solve::mcmc::Draws| -> Vec<u64> {
        d.as_slice().iter().map(|x| x.to_bits()).collect()
    };
    assert_eq!(bits(&ca), bits(&cb), "β = 1 draws differ");
    assert_eq!(evidence_bits(a), evidence_bits(b), "evidence differs");
    assert_eq!(a.swap_acceptance(0), b.swap_acceptance(0));
    for ((fa, ba), (_, bb)) in files_of(da).iter().zip(files_of(db).iter()) {
        assert!(ba == bb, "{fa} differs between the two folders");
    }
}

#[test]
fn tempered_files_stopped_then_resumed_equal_an_uninterrupted_run() {
    let t = target();
    let (da, db) = (tmp("a"), tmp("b"));
    let mut a = fresh(&t);
    let mut fa = TemperedChainFiles::create(&da, &names(), 8, &setup(SEED)).unwrap();
    assert_eq!(run_tempered(&mut a, Some(&mut fa), TOTAL).unwrap(), TOTAL);
    // The files: one chain.csv row per step and walker, one rungs.csv row per step and rung.
    let chain = std::fs::read_to_string(da.join("chain.csv")).unwrap();
    assert_eq!(
        chain.lines().next().unwrap(),
        "step,walker,a,b,log_posterior"
    );
    assert_eq!(chain.lines().count(), 1 + TOTAL as usize * 8);
    let rungs = std::fs::read_to_string(da.join("rungs.csv")).unwrap();
    let header = rungs.lines().next().unwrap();
    assert!(
        header.starts_with("step,rung,beta,swaps_accepted,log_likelihood_0,")
            && header.ends_with(",log_likelihood_7"),
        "{header}"
    );
    assert_eq!(rungs.lines().count(), 1 + TOTAL as usize * 5);
    let last: Vec<&str> = rungs.lines().last().unwrap().split(',').collect();
    assert_eq!(&last[..2], ["260", "4"]);
    assert_eq!(last[2], "0.0", "the hottest rung is the prior");
    assert_eq!(last[3], "", "the hottest rung has no swap partner above it");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(da.join("state.json")).unwrap()).unwrap();
    assert_eq!(state["sampler"], "parallel_tempering");
    assert_eq!(state["state"]["step"], TOTAL);
    // The ladder adapted, then stayed fixed.
    let h = a.history();
    assert_ne!(h.betas(0), h.betas(149));
    assert_eq!(h.betas(150), h.betas(TOTAL as usize - 1));

    // Stopped after 130 steps (checkpoints at 100 and 130), resumed to the total.
    let mut b = fresh(&t);
    let mut fb = TemperedChainFiles::create(&db, &names(), 8, &setup(SEED)).unwrap();
    assert_eq!(run_tempered(&mut b, Some(&mut fb), 130).unwrap(), 130);
    drop((b, fb));
    let saved = SavedTemperedRun::read(&db).unwrap();
    assert_eq!(saved.step(), 130);
    assert_eq!(saved.setup_value("seed"), Some("17"));
    let b = resume(&t, &db);
    assert_same_run(&a, &b, &da, &db);
    let _ = std::fs::remove_dir_all(&da);
    let _ = std::fs::remove_dir_all(&db);
}

#[test]
fn tempered_files_killed_past_the_checkpoint_with_a_torn_row_resume_exactly() {
    let t = target();
    let (da, dc) = (tmp("ka"), tmp("kc"));
    let mut a = fresh(&t);
    let mut fa = TemperedChainFiles::create(&da, &names(), 8, &setup(SEED)).unwrap();
    run_tempered(&mut a, Some(&mut fa), TOTAL).unwrap();
    // A run that dies at step 170: state.json at its last checkpoint (100), both CSV files
    // synced further, and a row torn in half at the end of each.
    let mut c = fresh(&t);
    let mut fc = TemperedChainFiles::create(&dc, &names(), 8, &setup(SEED)).unwrap();
    run_tempered(&mut c, Some(&mut fc), FLUSH_EVERY).unwrap();
    let at_100 = std::fs::read(dc.join("state.json")).unwrap();
    run_tempered(&mut c, Some(&mut fc), 170).unwrap();
    drop((c, fc));
    std::fs::write(dc.join("state.json"), at_100).unwrap();
    for (f, torn) in [
        ("chain.csv", "171,0,0.12"),
        ("rungs.csv", "171,0,1.0,3,-2.5"),
    ] {
        let mut text = std::fs::read_to_string(dc.join(f)).unwrap();
        text.push_str(torn);
        std::fs::write(dc.join(f), text).unwrap();
    }
    assert_eq!(SavedTemperedRun::read(&dc).unwrap().step(), 100);
    let c = resume(&t, &dc);
    assert_same_run(&a, &c, &da, &dc);
    let _ = std::fs::remove_dir_all(&da);
    let _ = std::fs::remove_dir_all(&dc);
}

fn err_text(r: Result<impl Sized, SampleError>) -> String {
    match r {
        Ok(_) => panic!("expected a refusal"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn tempered_files_refuse_a_taken_folder_a_different_run_a_plain_run_and_no_state() {
    let t = target();
    let d = tmp("refuse");
    let mut a = fresh(&t);
    let mut fa = TemperedChainFiles::create(&d, &names(), 8, &setup(SEED)).unwrap();
    run_tempered(&mut a, Some(&mut fa), 120).unwrap();
    drop(fa);
    let before = files_of(&d);
    // A new run into the folder: refused, naming --resume.
    let e = err_text(TemperedChainFiles::create(&d, &names(), 8, &setup(SEED)));
    assert!(
        e.contains("an earlier run") && e.contains("--resume"),
        "{e}"
    );
    // Another seed: the field, both values and the fix.
    let e = err_text(SavedTemperedRun::read(&d).unwrap().resume(
        &names(),
        &setup(SEED + 1),
        &config(),
    ));
    assert!(
        e.contains("seed = 18") && e.contains("`17`") && e.contains("another --chains folder"),
        "{e}"
    );
    // Another free set.
    let e = err_text(SavedTemperedRun::read(&d).unwrap().resume(
        &["a".into(), "b".into(), "c".into()],
        &setup(SEED),
        &config(),
    ));
    assert!(e.contains("free = a,b,c") && e.contains("2 free"), "{e}");
    // Another ladder adaptation (a sampler setting).
    let other = TemperedConfig {
        adaptation: Some(LadderAdaptation::until(10)),
        ..config()
    };
    let e = err_text(
        SavedTemperedRun::read(&d)
            .unwrap()
            .resume(&names(), &setup(SEED), &other),
    );
    assert!(e.starts_with("adaptation = "), "{e}");
    // A setup field the saved run lacks.
    let mut more = setup(SEED);
    more.push(("walkers", "8".into()));
    let e = err_text(
        SavedTemperedRun::read(&d)
            .unwrap()
            .resume(&names(), &more, &config()),
    );
    assert!(e.contains("walkers = 8") && e.contains("no value"), "{e}");
    // Refusals change nothing.
    assert_eq!(files_of(&d), before);
    // A plain run's state.json: refused, naming --tempering.
    let plain = tmp("plain");
    std::fs::create_dir_all(&plain).unwrap();
    let es = cuticle::solve::mcmc::EnsembleSampler::new(
        cuticle::solve::mcmc::targets::std_normal(2),
        cuticle::solve::mcmc::EnsembleConfig::default(),
        &cuticle::solve::mcmc::targets::ball(&[0.0, 0.0], &[1.0, 1.0], 8, 3),
        3,
    )
    .unwrap();
    std::fs::write(
        plain.join("state.json"),
        serde_json::to_string(es.state()).unwrap(),
    )
    .unwrap();
    let e = err_text(SavedTemperedRun::read(&plain));
    assert!(
        e.contains("plain ensemble run") && e.contains("without --tempering"),
        "{e}"
    );
    // No saved state.
    let e = err_text(SavedTemperedRun::read(&tmp("empty")));
    assert!(
        e.contains("state.json") && e.contains("no saved run") && e.contains("without --resume"),
        "{e}"
    );
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_dir_all(&plain);
}
