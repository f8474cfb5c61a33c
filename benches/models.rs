//! Model kernel benches (criterion). Targets from the foundation issue: PROSPECT-D full
//! spectrum (2101 bands, R and T) ≤ 40 µs on one core (beside it, the same with the derivatives
//! along K and N − 1, the inversion's Jacobian pass); thin film ≤ 100 ns per (angle, λ,
//! polarization pair).

use criterion::{black_box, criterion_group, criterion_main, Criterion};
use cuticle::registry::Registry;
use cuticle_models::complex::Complex;
use cuticle_models::model::Geometry;
use cuticle_models::{cook_torrance, fresnel, ghs, prospect_d, thin_film};

fn kernels(c: &mut Criterion) {
    let mut g = c.benchmark_group("models");
    g.bench_function("fresnel/rs_rp/1", |b| {
        b.iter(|| fresnel::reflectance_air(black_box(1.5f64), 0.0, black_box(0.7)))
    });
    g.bench_function("thin_film/rs_rp/1", |b| {
        b.iter(|| {
            thin_film::reflectance_air(
                Complex::<f64>::cst(black_box(1.5), 0.0),
                black_box(403.0),
                Complex::cst(1.415, 0.0),
                black_box(0.7),
                black_box(550.0),
            )
        })
    });
    g.bench_function("cook_torrance/brdf/1", |b| {
        b.iter(|| cook_torrance::cook_torrance(black_box(1.5f64), 0.2, black_box(0.7), 0.5, 2.0))
    });
    let p = prospect_d::ProspectParams::default();
    let n = prospect_d::N_BANDS;
    let (mut r, mut t) = (vec![0.0; n], vec![0.0; n]);
    g.bench_function("prospect_d/spectrum/2101", |b| {
        b.iter(|| prospect_d::spectrum(black_box(&p), &mut r, &mut t).expect("valid defaults"))
    });
    // R, T and ∂/∂K, ∂/∂(N − 1) at every band: the Jacobian pass of a PROSPECT-D inversion.
    let mut sg = prospect_d::SpectrumGrad::new();
    g.bench_function("prospect_d/spectrum_grad/2101", |b| {
        b.iter(|| prospect_d::spectrum_grad(black_box(&p), &mut sg).expect("valid defaults"))
    });
    g.bench_function("ghs/k_norm/thesis_48deg", |b| {
        b.iter(|| {
            ghs::GhsIncidence::<f64>::new(black_box(71.67), 1200.0, 48f64.to_radians(), 550.0, 1e-8)
                .expect("valid")
                .k
        })
    });
    let inc = ghs::GhsIncidence::<f64>::new(71.67, 1200.0, 48f64.to_radians(), 550.0, 1e-8)
        .expect("valid");
    g.bench_function("ghs/asf/1", |b| {
        b.iter(|| inc.asf(black_box(0.8), black_box(2.9)))
    });
    g.finish();
}

fn cubes(c: &mut Criterion) {
    let reg = Registry::builtin().expect("registry");
    // Thesis BRF cube: θi 0..72 step 12 (7) × φ 10..180 step 10 (18) × 10 θr × 36 bands.
    const BANDS: [f64; 36] = [
        460., 466., 472., 478., 485., 492., 500., 510., 518., 525., 535., 550., 560., 570., 585.,
        600., 615., 628., 636., 642., 646., 650., 656., 662., 668., 674., 680., 687., 695., 703.,
        710., 725., 740., 750., 765., 780.,
    ];
    let mut geoms = Vec::new();
    for ti in (0..7).map(|i| i as f64 * 12.0) {
        for phi in (1..=18).map(|i| i as f64 * 10.0) {
            for tr in [0., 12., 24., 36., 42., 48., 54., 60., 66., 72.] {
                for &wl in &BANDS {
                    geoms.push(Geometry::from_deg(ti, tr, phi, wl));
                }
            }
        }
    }
    let mut g = c.benchmark_group("cube");
    g.sample_size(20);
    for id in ["leaf_brf_ct", "leaf_brf_ghs"] {
        let m = reg.get(id).expect("registered");
        let p: Vec<f64> = m.params().iter().map(|s| s.default).collect();
        let mut out = vec![0.0; geoms.len() * m.outputs().len()];
        g.bench_function(format!("{id}/eval/45360"), |b| {
            b.iter(|| m.eval(black_box(&p), &geoms, &mut out).expect("eval"))
        });
    }
    g.finish();
}

criterion_group!(benches, kernels, cubes);
criterion_main!(benches);
