//! Job benches (criterion): PROSPECT-D inversion of one ANGERS leaf, R and T, full range
//! (target ≤ 2 ms on one core; scipy TRF with a numpy forward model: 150 ms), and of all 276
//! ANGERS leaves in parallel (target ≤ 0.5 s on 2 cores; scipy ≈ 41 s). Also the parts: one
//! forward spectrum, one Jacobian (one-pass, 6 free parameters, 2101 bands).
//!
//! `leaf_mirror_fit`: the thesis mirror fit of one simulated coffee leaf (37 angles × 36 bands ×
//! s and p, σs + 36 per-band c(λ), bounded LM; target ≤ 10 ms), one thread.
//!
//! Needs the ANGERS folder (`../shared/data/prospect/datasets/angers`, or `CUTICLE_ANGERS`).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use cuticle::prospect_fit::{angers, invert_leaf, rt_jacobian, FreeSet, InvertOptions};
use cuticle_models::prospect_d::{self, ProspectParams};
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::Duration;

fn angers_dir() -> PathBuf {
    std::env::var_os("CUTICLE_ANGERS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../shared/data/prospect/datasets/angers"
            ))
        })
}

fn jobs(c: &mut Criterion) {
    let leaves = angers::load(&angers_dir()).expect("ANGERS data (set CUTICLE_ANGERS=DIR)");
    let opts = InvertOptions::default();
    let mut g = c.benchmark_group("prospect_inversion");
    g.measurement_time(Duration::from_secs(8));
    let p = ProspectParams::default();
    let (mut r, mut t) = (
        vec![0.0; prospect_d::N_BANDS],
        vec![0.0; prospect_d::N_BANDS],
    );
    g.bench_function("spectrum/2101", |b| {
        b.iter(|| prospect_d::spectrum(black_box(&p), &mut r, &mut t).expect("valid"))
    });
    let free = FreeSet::for_window(400.0, 2500.0);
    let wl: Vec<f64> = prospect_d::wavelengths().to_vec();
    g.bench_function("jacobian/2101x6", |b| {
        b.iter(|| rt_jacobian(black_box(&p), &free, &wl).expect("valid"))
    });
    let leaf = &leaves[0];
    g.bench_function("one_leaf/full_range", |b| {
        b.iter(|| invert_leaf(black_box(&leaf.spectra), &opts).expect("inverts"))
    });
    g.sample_size(10);
    g.bench_function("angers_276/full_range/parallel", |b| {
        b.iter(|| {
            leaves
                .par_iter()
                .map(|l| {
                    invert_leaf(&l.spectra, &opts)
                        .map(|r| r.merit)
                        .unwrap_or(f64::NAN)
                })
                .sum::<f64>()
        })
    });
    g.finish();
}

fn mirror_fit(c: &mut Criterion) {
    use cuticle::recovery::{diffuse_c, simulate_leaf, SPECIES};
    let reg = cuticle::registry::Registry::builtin().expect("registry");
    let mirror = reg.get("leaf_mirror").expect("registered");
    let bands = cuticle::demo::THESIS_BANDS;
    let cl = diffuse_c(&reg, &bands).expect("c(λ)");
    let (_, obs, spec) = simulate_leaf(&mirror, &cl, &SPECIES[0], &bands, 0.02, 7).expect("sim");
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let mut g = c.benchmark_group("leaf_mirror_fit");
    g.sample_size(10);
    g.bench_function("thesis_36_bands/one_thread", |b| {
        b.iter(|| {
            pool.install(|| {
                cuticle::fit::fit_lm(mirror.clone(), black_box(obs.clone()), &spec).expect("fit")
            })
        })
    });
    g.finish();
}

criterion_group!(benches, jobs, mirror_fit);
criterion_main!(benches);
