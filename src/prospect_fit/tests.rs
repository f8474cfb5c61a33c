//! Tests of the PROSPECT-D inversion: the one-pass Jacobian against finite differences and
//! the dual-number pass, recovery of simulated leaves within their standard errors, bad input,
//! and a few ANGERS leaves (`../shared`, which CI has).

use super::*;
use rand::{rngs::StdRng, Rng, SeedableRng};
use rand_distr::StandardNormal;

fn angers_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/prospect/datasets/angers"
    ))
}

/// Simulated leaf: the model at integer wavelengths `lo..=hi` plus seeded Gaussian noise.
fn simulate(p: &ProspectParams, lo: usize, hi: usize, sigma: f64, seed: u64) -> LeafSpectra {
    let (mut r, mut t) = (vec![0.0; N_BANDS], vec![0.0; N_BANDS]);
    prospect_d::spectrum(p, &mut r, &mut t).expect("valid truth");
    let mut rng = StdRng::seed_from_u64(seed);
    let mut noisy = |v: f64| v + sigma * rng.sample::<f64, _>(StandardNormal);
    let mut s = LeafSpectra::default();
    for wl in lo..=hi {
        let i = wl - 400;
        s.reflectance.push((wl as f64, noisy(r[i])));
        s.transmittance.push((wl as f64, noisy(t[i])));
    }
    s
}

#[test]
fn jacobian_staged_matches_dual_pass() {
    let wl: Vec<f64> = prospect_d::wavelengths().to_vec();
    let consts: Vec<Band> = wl.iter().map(|&w| band(w).unwrap()).collect();
    let talf: Vec<f64> = consts.iter().map(|b| b.talf40).collect();
    let free = [0, 1, 2, 3, 4, 5, 6];
    let mut worst: f64 = 0.0;
    for p in [
        [1.5, 40.0, 10.0, 0.1, 0.0, 0.01, 0.01, 40.0],
        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 40.0],
        [2.7, 150.0, 30.0, 20.0, 1.0, 0.05, 0.03, 40.0],
        [1.2, 5.0, 1.0, 0.0, 0.0, 0.002, 0.001, 40.0],
        [4.0, 200.0, 50.0, 50.0, 5.0, 0.1, 0.1, 40.0],
    ] {
        let nb = consts.len();
        let (mut v1, mut r1, mut t1) = (vec![0.0; 2 * nb], vec![0.0; 7 * nb], vec![0.0; 7 * nb]);
        let (mut v2, mut r2, mut t2) = (v1.clone(), r1.clone(), t1.clone());
        jacobian_bands(&consts, &talf, &p, &free, &mut v1, &mut r1, &mut t1);
        jacobian_bands_dual(&consts, &talf, &p, &free, &mut v2, &mut r2, &mut t2);
        for (a, b) in v1
            .iter()
            .zip(&v2)
            .chain(r1.iter().zip(&r2))
            .chain(t1.iter().zip(&t2))
        {
            assert!(a.is_finite(), "non-finite at {p:?}");
            worst = worst.max((a - b).abs() / b.abs().max(1e-3));
        }
    }
    println!("staged vs dual: worst relative deviation {worst:e}");
    assert!(
        worst < 1e-11,
        "staged vs dual: worst relative deviation {worst:e}"
    );
}

#[test]
fn jacobian_matches_central_differences() {
    // Seeded LCG points inside the ranges, every 7th band (all regimes of K).
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let mut u = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let wl: Vec<f64> = (400..=2500).step_by(7).map(|w| w as f64).collect();
    let free = FreeSet([true, true, true, true, true, true, true]);
    let mut worst: f64 = 0.0;
    for _ in 0..6 {
        let p = ProspectParams {
            n: 1.05 + 2.5 * u(),
            cab: 1.0 + 100.0 * u(),
            car: 0.5 + 20.0 * u(),
            anth: 5.0 * u() + 0.01,
            cbrown: 0.5 * u() + 0.01,
            cw: 0.002 + 0.04 * u(),
            cm: 0.001 + 0.02 * u(),
            alpha_deg: 40.0,
        };
        let j = rt_jacobian(&p, &free, &wl).unwrap();
        let base = p.to_array();
        for (col, &pi) in free.indices().iter().enumerate() {
            let h = 1e-6 * base[pi].abs().max(1e-3);
            let eval = |sign: f64| {
                let mut q = base;
                q[pi] += sign * h;
                let pp = ProspectParams::from_slice(&q).unwrap();
                wl.iter()
                    .map(|&w| leaf_rt(&band(w).unwrap(), &pp.to_array()))
                    .collect::<Vec<_>>()
            };
            let (up, dn) = (eval(1.0), eval(-1.0));
            // Per column: the largest deviation relative to the column's largest entry.
            let (mut dev, mut big) = (0.0f64, 0.0f64);
            for (k, (a, b)) in up.iter().zip(&dn).enumerate() {
                let fr = (a.0 - b.0) / (2.0 * h);
                let ft = (a.1 - b.1) / (2.0 * h);
                dev = dev
                    .max((j.dr[k * 7 + col] - fr).abs())
                    .max((j.dt[k * 7 + col] - ft).abs());
                big = big.max(fr.abs()).max(ft.abs());
            }
            worst = worst.max(dev / big);
        }
    }
    println!("Jacobian vs central differences: worst column-relative deviation {worst:e}");
    assert!(
        worst < 1e-6,
        "Jacobian vs central differences: worst {worst:e}"
    );
}

#[test]
fn inversion_recovers_simulated_leaf_within_stderr() {
    // Three leaves × four noise seeds, white noise σ = 0.002 on R and T, sum-of-squares merit
    // (the maximum-likelihood estimate for this noise). Each free parameter within 4 standard
    // errors of the truth (a miss has probability ~6e−5 per parameter if the errors are right),
    // and the standardized errors have an RMS near 1 (so the errors are not inflated either).
    let truths = [
        ProspectParams {
            n: 1.4,
            cab: 35.0,
            car: 8.0,
            anth: 1.0,
            cbrown: 0.0,
            cw: 0.012,
            cm: 0.006,
            alpha_deg: 40.0,
        },
        ProspectParams {
            n: 1.9,
            cab: 70.0,
            car: 15.0,
            anth: 0.3,
            cbrown: 0.0,
            cw: 0.02,
            cm: 0.01,
            alpha_deg: 40.0,
        },
        ProspectParams {
            n: 1.15,
            cab: 10.0,
            car: 3.0,
            anth: 2.0,
            cbrown: 0.0,
            cw: 0.006,
            cm: 0.003,
            alpha_deg: 40.0,
        },
    ];
    let mut z2 = Vec::new();
    for (k, truth) in truths.iter().enumerate() {
        for seed in 0..4u64 {
            let s = simulate(truth, 400, 2450, 0.002, 100 * k as u64 + seed);
            let opts = InvertOptions {
                merit: Merit::LeastSquares,
                ..InvertOptions::default()
            };
            let r = invert_leaf(&s, &opts).unwrap();
            assert!(r.converged, "{:?}", r.termination);
            let t = truth.to_array();
            for (i, fp) in r.params.iter().enumerate().filter(|(_, p)| p.free) {
                let se = fp
                    .stderr
                    .unwrap_or_else(|| panic!("{}: no stderr ({:?})", fp.name, fp.stderr_missing));
                let z = (fp.value - t[i]) / se;
                assert!(
                    z.abs() < 4.0,
                    "leaf {k} seed {seed}: {} = {} ± {se}, truth {}",
                    fp.name,
                    fp.value,
                    t[i]
                );
                z2.push(z * z);
            }
            let rmse = r.rmse_r.unwrap();
            assert!(
                (rmse / 0.002 - 1.0).abs() < 0.1,
                "RMSE(R) {rmse} vs noise 0.002"
            );
        }
    }
    let rms = (z2.iter().sum::<f64>() / z2.len() as f64).sqrt();
    assert!(
        (0.6..1.5).contains(&rms),
        "RMS of standardized errors {rms}"
    );
}

#[test]
fn inversion_on_window_frees_the_convention_set_and_recovers() {
    let truth = ProspectParams {
        n: 1.6,
        cab: 45.0,
        car: 9.0,
        anth: 0.0,
        cbrown: 0.0,
        cw: 0.01,
        cm: 0.01,
        alpha_deg: 40.0,
    };
    let s = simulate(&truth, 400, 2450, 0.0005, 7);
    let r = invert_leaf(&s, &InvertOptions::window(700.0, 720.0)).unwrap();
    assert_eq!(r.n_reflectance, 21);
    let free: Vec<&str> = r.params.iter().filter(|p| p.free).map(|p| p.name).collect();
    assert_eq!(free, ["n", "cab", "car", "anth"]);
    assert_eq!(r.value("cw"), Some(0.01));
    let cab = r.param("cab").unwrap();
    assert!(
        (cab.value - 45.0).abs() < 4.0 * cab.stderr.unwrap(),
        "{cab:?}"
    );
    let r = invert_leaf(&s, &InvertOptions::window(1700.0, 2400.0)).unwrap();
    let free: Vec<&str> = r.params.iter().filter(|p| p.free).map(|p| p.name).collect();
    assert_eq!(free, ["n", "cw", "cm"]);
    assert_eq!(r.value("cab"), Some(0.0));
    for name in ["cw", "cm"] {
        let p = r.param(name).unwrap();
        assert!((p.value - 0.01).abs() < 4.0 * p.stderr.unwrap(), "{p:?}");
    }
}

#[test]
fn rmse_sum_merit_is_stationary() {
    // At the reported optimum, the merit RMSE_R + RMSE_T does not decrease along any
    // parameter (central differences, relative step 1e-4 of each value).
    let truth = ProspectParams {
        n: 1.5,
        cab: 30.0,
        car: 7.0,
        anth: 0.5,
        cbrown: 0.0,
        cw: 0.011,
        cm: 0.005,
        alpha_deg: 40.0,
    };
    let mut s = simulate(&truth, 400, 2450, 0.003, 11);
    // Unequal misfit of R and T, so the RMSE-sum optimum differs from the least-squares one.
    for v in s.transmittance.iter_mut() {
        v.1 *= 0.97;
    }
    let r = invert_leaf(&s, &InvertOptions::default()).unwrap();
    let ls = invert_leaf(
        &s,
        &InvertOptions {
            merit: Merit::LeastSquares,
            ..InvertOptions::default()
        },
    )
    .unwrap();
    assert!(r.merit <= ls.merit, "{} vs {}", r.merit, ls.merit);
    let merit_at = |q: &[f64; 8]| {
        let pp = ProspectParams::from_slice(q).unwrap();
        let ms = |l: &[(f64, f64)], pick: fn((f64, f64)) -> f64| {
            (l.iter()
                .map(|&(w, y)| (pick(leaf_rt(&band(w).unwrap(), &pp.to_array())) - y).powi(2))
                .sum::<f64>()
                / l.len() as f64)
                .sqrt()
        };
        ms(&s.reflectance, |x| x.0) + ms(&s.transmittance, |x| x.1)
    };
    let base: [f64; 8] = r.values().to_array();
    let f0 = merit_at(&base);
    for (i, p) in r
        .params
        .iter()
        .enumerate()
        .filter(|(_, p)| p.free && p.stderr.is_some())
    {
        let h = 1e-4 * base[i].abs();
        let mut up = base;
        up[i] += h;
        let mut dn = base;
        dn[i] -= h;
        let slope = (merit_at(&up) - merit_at(&dn)) / (2.0 * h);
        // Relative to the merit's change over one standard error.
        let rel = slope.abs() * p.stderr.unwrap() / f0;
        assert!(
            rel < 1e-3,
            "{}: merit slope {slope:e} (relative {rel:e})",
            p.name
        );
    }
}

#[test]
fn bad_input_is_refused_with_clear_errors() {
    let good = simulate(&ProspectParams::default(), 600, 900, 0.0, 1);
    let o = InvertOptions::default();
    let mut s = good.clone();
    s.reflectance[3].1 = f64::NAN;
    let e = invert_leaf(&s, &o).unwrap_err().to_string();
    assert!(
        e.contains("reflectance at 603 nm") && e.contains("finite"),
        "{e}"
    );
    let mut s = good.clone();
    s.transmittance[0].1 = 45.0;
    let e = invert_leaf(&s, &o).unwrap_err().to_string();
    assert!(e.contains("percent"), "{e}");
    let mut s = good.clone();
    s.reflectance.push((3000.0, 0.3));
    let e = invert_leaf(&s, &o).unwrap_err().to_string();
    assert!(e.contains("3000") && e.contains("400–2500"), "{e}");
    let mut s = good.clone();
    s.reflectance.push((650.0, 0.3));
    let e = invert_leaf(&s, &o).unwrap_err().to_string();
    assert!(e.contains("given twice"), "{e}");
    let e = invert_leaf(&good, &InvertOptions::window(1700.0, 2400.0))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no measured band") && e.contains("600–900 nm"),
        "{e}"
    );
    let e = invert_leaf(&good, &InvertOptions::window(900.0, 700.0))
        .unwrap_err()
        .to_string();
    assert!(e.contains("LO ≤ HI"), "{e}");
    let bad_values = InvertOptions {
        values: Some(ProspectParams {
            cw: 12.0,
            ..ProspectParams::default()
        }),
        ..o.clone()
    };
    let e = invert_leaf(&good, &bad_values).unwrap_err().to_string();
    assert!(e.contains("cw") && e.contains("g cm⁻²"), "{e}");
    assert!(FreeSet::from_names(&["cab", "alpha_deg"]).is_err());
    assert!(FreeSet::from_names::<&str>(&[]).is_err());
    assert_eq!(
        FreeSet::from_names(&["n", "cm"]).unwrap().names(),
        ["n", "cm"]
    );
    let e = invert_leaf(&LeafSpectra::default(), &o)
        .unwrap_err()
        .to_string();
    assert!(e.contains("no bands at all"), "{e}");
}

#[test]
fn angers_loader_reads_the_shared_copy() {
    let leaves = angers::load(&angers_dir()).expect("the ANGERS folder in ../shared (CI has it)");
    assert_eq!(leaves.len(), 276);
    let l = &leaves[0];
    assert_eq!(l.id, "an03r0001");
    assert_eq!(l.measured.cab, Some(12.54));
    assert_eq!(l.measured.lma_g_cm2, Some(0.0055));
    assert_eq!(l.spectra.reflectance.len() + l.dropped_r, 2051);
    assert_eq!(
        l.spectra.reflectance[0],
        (400.0, l.spectra.reflectance[0].1)
    );
    // PROVENANCE: an03r0045 has empty transmittance cells; they are dropped, not read as 0.
    let l45 = leaves.iter().find(|l| l.id == "an03r0045").unwrap();
    assert!(l45.dropped_t > 0);
    assert!(l45.spectra.transmittance.iter().all(|(_, v)| *v != 0.0));
}

#[test]
fn angers_leaves_invert_near_their_measured_contents() {
    // Five leaves, full range: converged, and Cab within 25 % + 5 µg cm⁻² of the measured
    // value, N within 0.1 of the database's own inversion (N_reported).
    let leaves = angers::load(&angers_dir()).expect("ANGERS in ../shared");
    for l in leaves.iter().step_by(55) {
        let r = invert_leaf(&l.spectra, &InvertOptions::default()).unwrap();
        assert!(r.converged, "{}: {:?}", l.id, r.termination);
        let cab = r.value("cab").unwrap();
        let m = l.measured.cab.unwrap();
        assert!(
            (cab - m).abs() < 0.25 * m + 5.0,
            "{}: Cab {cab} vs measured {m}",
            l.id
        );
        let n = r.value("n").unwrap();
        let nr = l.measured.n_reported.unwrap();
        assert!((n - nr).abs() < 0.1, "{}: N {n} vs reported {nr}", l.id);
        assert!(
            r.rmse_r.unwrap() < 0.03 && r.rmse_t.unwrap() < 0.03,
            "{}: {r:?}",
            l.id
        );
    }
}

#[test]
fn angers_loader_errors_name_file_and_line() {
    let dir = std::env::temp_dir().join(format!("cuticle-angers-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bio = "leaf_id,species,N_reported,Cab_ug_cm2,Car_ug_cm2,EWT_g_cm2,LMA_g_cm2\na,x,1.5,40,10,0.01,0.005\n";
    std::fs::write(dir.join("biochemistry.csv"), bio).unwrap();
    std::fs::write(
        dir.join("reflectance.csv"),
        "wavelength_nm,a\n400,0.05\n401,abc\n",
    )
    .unwrap();
    std::fs::write(
        dir.join("transmittance.csv"),
        "wavelength_nm,a\n400,0.05\n401,0.06\n",
    )
    .unwrap();
    let e = angers::load(&dir).unwrap_err().to_string();
    assert!(
        e.contains("reflectance.csv:3") && e.contains("`abc`"),
        "{e}"
    );
    std::fs::write(
        dir.join("reflectance.csv"),
        "wavelength_nm,a\n400,0.05\n401\n",
    )
    .unwrap();
    let e = angers::load(&dir).unwrap_err().to_string();
    assert!(
        e.contains("reflectance.csv:3") && e.contains("fields"),
        "{e}"
    );
    std::fs::write(dir.join("reflectance.csv"), "wavelength_nm,b\n400,0.05\n").unwrap();
    let e = angers::load(&dir).unwrap_err().to_string();
    assert!(
        e.contains("biochemistry.csv:2") && e.contains("`a` has no column"),
        "{e}"
    );
    std::fs::write(dir.join("biochemistry.csv"), "leaf_id,species\n").unwrap();
    let e = angers::load(&dir).unwrap_err().to_string();
    assert!(e.contains("missing column `N_reported`"), "{e}");
    let e = angers::load(&dir.join("nope")).unwrap_err().to_string();
    assert!(e.contains("--data DIR"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn study_summary_judges_bars() {
    let q = angers::Quantity::Cab;
    let s = angers::accuracy(
        q,
        "full",
        &[(10.0, 12.0), (20.0, 18.0), (30.0, 30.0)],
        Some(1.5),
    );
    assert_eq!(s.n, 3);
    assert!((s.rmse - (8.0f64 / 3.0).sqrt()).abs() < 1e-12);
    assert!(s.bias.abs() < 1e-12);
    assert_eq!(s.met, Some(false));
    let s = angers::accuracy(q, "full", &[(10.0, 10.5)], Some(1.0));
    assert_eq!(s.met, Some(true));
    let c = angers::window_config(700.0, 720.0);
    assert_eq!(c.targets[0], (q, Some(5.13)));
    assert!(c.targets[1..].iter().all(|t| t.1.is_none()));
    let c = angers::window_config(400.0, 2500.0);
    assert_eq!(c.targets.len(), 4);
    let c = angers::window_config(600.0, 650.0);
    assert!(c.targets.iter().all(|t| t.1.is_none()));
}

const _: () = {
    const fn send_sync<T: Send + Sync>() {}
    send_sync::<InversionReport>();
    send_sync::<InvertOptions>();
    send_sync::<LeafSpectra>();
};

/// A leaf problem over `s` on `lo..=hi` nm with the convention's free set and values.
fn problem_parts(s: &LeafSpectra, lo: f64, hi: f64) -> (Bands, Vec<usize>, [f64; 8]) {
    let free = FreeSet::for_window(lo, hi);
    let p0 = convention_values(&free).to_array();
    (build_bands(s, lo, hi, 40.0).unwrap(), free.indices(), p0)
}

#[test]
fn merit_form_residuals_square_to_the_merit_and_jacobian_matches_central_differences() {
    // Both Jacobian paths: the full-spectrum one (2051 whole-nm bands) and the chunked one
    // (a 100-band subset). Seeded points around the convention values, unequal R and T misfit.
    let truth = ProspectParams {
        n: 1.6,
        cab: 35.0,
        car: 8.0,
        anth: 0.4,
        cbrown: 0.0,
        cw: 0.012,
        cm: 0.006,
        alpha_deg: 40.0,
    };
    let mut s = simulate(&truth, 400, 2450, 0.004, 21);
    for v in s.transmittance.iter_mut() {
        v.1 *= 0.95;
    }
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut u = || {
        state = state
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let (full, free, p0) = problem_parts(&s, 400.0, 2500.0);
    let coarse = full.every(21);
    let mut worst: f64 = 0.0;
    for bands in [&full, &coarse] {
        let prob = LeafProblem {
            bands,
            free: &free,
            base: p0,
            w: [1.0, 1.0],
            merit: true,
        };
        let (m, nf) = (prob.n_residuals(), free.len());
        for _ in 0..3 {
            let x: Vec<f64> = free
                .iter()
                .map(|&i| truth.to_array()[i] * (0.8 + 0.4 * u()))
                .collect();
            let (mut res, mut jac) = (vec![0.0; m], vec![0.0; m * nf]);
            prob.jacobian(&x, &mut res, &mut jac).unwrap();
            let mut r2 = vec![0.0; m];
            prob.residuals(&x, &mut r2).unwrap();
            assert_eq!(res, r2, "jacobian and residuals give the same residuals");
            // ‖r̃‖² = F̂² with F̂ = ρ̂_R + ρ̂_T from the unweighted RMSEs.
            let (rr, rt) = rmse(bands, &prob.full(&x)).unwrap();
            let d2 = MERIT_DELTA * MERIT_DELTA;
            let fhat = (rr * rr + d2).sqrt() + (rt * rt + d2).sqrt();
            let ss: f64 = res.iter().map(|v| v * v).sum();
            assert!(
                (ss - fhat * fhat).abs() <= 1e-12 * fhat * fhat,
                "{ss} vs {}",
                fhat * fhat
            );
            for j in 0..nf {
                let h = 1e-6 * x[j].abs().max(1e-3);
                let (mut xp, mut xm) = (x.clone(), x.clone());
                xp[j] += h;
                xm[j] -= h;
                let (mut rp, mut rm) = (vec![0.0; m], vec![0.0; m]);
                prob.residuals(&xp, &mut rp).unwrap();
                prob.residuals(&xm, &mut rm).unwrap();
                let scale = (0..m).map(|i| jac[i * nf + j].abs()).fold(0.0f64, f64::max);
                for i in 0..m {
                    let fd = (rp[i] - rm[i]) / (2.0 * h);
                    worst = worst.max((jac[i * nf + j] - fd).abs() / scale);
                }
            }
        }
    }
    println!("merit-form Jacobian vs central differences: worst {worst:e} (of the column max)");
    assert!(
        worst < 1e-6,
        "merit-form Jacobian vs central differences: worst {worst:e}"
    );
}

#[test]
fn full_spectrum_jacobian_path_matches_chunked_path() {
    // The same 2051 whole-nm bands, once through `spectrum_grad` (≥ 700 bands of the table),
    // once chunk by chunk (the bands given at +0 nm offsets but without table rows).
    let truth = ProspectParams::default();
    let s = simulate(&truth, 400, 2450, 0.002, 5);
    let (full, free, p0) = problem_parts(&s, 400.0, 2500.0);
    assert!(full
        .rows
        .as_ref()
        .is_some_and(|r| r.len() >= SPECTRUM_PATH_MIN_BANDS));
    let mut chunked = full.every(1);
    chunked.rows = None;
    let x: Vec<f64> = free.iter().map(|&i| truth.to_array()[i]).collect();
    let mut worst: f64 = 0.0;
    for merit in [false, true] {
        let mk = |bands| LeafProblem {
            bands,
            free: &free,
            base: p0,
            w: [0.7, 1.3],
            merit,
        };
        let (a, b) = (mk(&full), mk(&chunked));
        let (m, nf) = (a.n_residuals(), free.len());
        let (mut ra, mut ja, mut rb, mut jb) = (
            vec![0.0; m],
            vec![0.0; m * nf],
            vec![0.0; m],
            vec![0.0; m * nf],
        );
        a.jacobian(&x, &mut ra, &mut ja).unwrap();
        b.jacobian(&x, &mut rb, &mut jb).unwrap();
        for (p, q) in ra.iter().zip(&rb).chain(ja.iter().zip(&jb)) {
            worst = worst.max((p - q).abs() / q.abs().max(1e-3));
        }
    }
    assert!(
        worst < 1e-11,
        "full-spectrum vs chunked Jacobian: worst {worst:e}"
    );
}

/// The posterior study on simulated leaves with white noise of a known σ: σ_R, σ_T come out
/// at that σ, every free parameter's truth lies within its 95 % interval and the median within
/// 4 posterior sd of it, the summary counts the leaves and judges the bar on the medians, and
/// the per-leaf CSV has one row per run with every column filled for a free parameter.
#[test]
fn posterior_study_recovers_simulated_leaves_and_tables_them() {
    use angers_posterior as ap;
    let sigma = 0.002;
    let truths = [
        ProspectParams {
            n: 1.6,
            cw: 0.012,
            cm: 0.005,
            ..ProspectParams::default()
        },
        ProspectParams {
            n: 2.1,
            cw: 0.018,
            cm: 0.009,
            ..ProspectParams::default()
        },
    ];
    let leaves: Vec<angers::AngersLeaf> = truths
        .iter()
        .enumerate()
        .map(|(i, p)| angers::AngersLeaf {
            id: format!("sim{i}"),
            species: "simulated".into(),
            measured: angers::Measured {
                n_reported: Some(p.n),
                cab: None,
                car: None,
                ewt_g_cm2: Some(p.cw),
                lma_g_cm2: Some(p.cm),
            },
            spectra: simulate(p, 1700, 2400, sigma, 40 + i as u64),
            dropped_r: 0,
            dropped_t: 0,
        })
        .collect();
    let configs = vec![angers::window_config(1700.0, 2400.0)];
    let opts = ap::PosteriorOptions {
        max_steps: 4000,
        ..Default::default()
    };
    let calls = std::sync::atomic::AtomicUsize::new(0);
    let study = ap::run_posterior_study(&leaves, &configs, &opts, &|_, t| {
        assert_eq!(t, 2);
        calls.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    });
    assert_eq!(calls.into_inner(), 2);
    assert_eq!(study.rows.len(), 2);
    assert_eq!(study.n_failed, 0);
    for (row, truth) in study.rows.iter().zip(&truths) {
        let p = row.result.as_ref().expect("sampled");
        for s in [p.sigma_r, p.sigma_t] {
            assert!((s / sigma - 1.0).abs() < 0.1, "noise level {s} vs {sigma}");
        }
        assert!(p.converged, "{}: {}", row.leaf_id, p.stop_reason);
        for (name, t) in [("n", truth.n), ("cw", truth.cw), ("cm", truth.cm)] {
            let q = p.param(name).expect("free");
            let sd = 0.5 * (q.q84 - q.q16);
            assert!(
                q.q025 <= t && t <= q.q975,
                "{name}: truth {t} outside [{}, {}]",
                q.q025,
                q.q975
            );
            assert!(
                (q.median - t).abs() < 4.0 * sd,
                "{name}: median {} truth {t} sd {sd}",
                q.median
            );
            assert!(q.ess_bulk > 100.0, "{name}: ESS {}", q.ess_bulk);
        }
        assert!(
            p.param("cab").is_none(),
            "pigments are held on 1700-2400 nm"
        );
    }
    // EWT and LMA judged on this window, on the medians; truths inside their intervals.
    assert_eq!(study.summary.len(), 2);
    for s in &study.summary {
        assert_eq!(s.medians.n, 2);
        assert!(s.medians.rmse < 0.2, "{:?}", s.medians);
        assert_eq!(s.medians.met, Some(true));
        assert!(s.cover95 == 1.0, "{s:?}");
    }
    let csv = ap::posterior_leaf_csv(&study);
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 3);
    let width = lines[0].split(',').count();
    assert!(lines.iter().all(|l| l.split(',').count() == width), "{csv}");
    let head: Vec<&str> = lines[0].split(',').collect();
    let cm = head.iter().position(|h| *h == "cm_median").unwrap();
    let v: f64 = lines[1].split(',').nth(cm).unwrap().parse().unwrap();
    assert!((v - 5.0).abs() < 0.5, "cm median {v} mg cm⁻²");
    let text = ap::posterior_summary_text(&study);
    assert!(text.contains("every published bar is met"), "{text}");
    assert_eq!(ap::posterior_summary_csv(&study).lines().count(), 3);
}

/// The LM solver takes the residuals of a Jacobian pass at a trial point in place of a residual
/// pass (`speculative_jacobian`): both forms (fixed weights and the merit), full range with the
/// spectrum path and a window of fractional bands, must agree to rounding.
#[test]
fn leaf_problem_jacobian_residuals_are_the_residuals() {
    use crate::solve::lm::LeastSquaresProblem;
    let truth = ProspectParams {
        n: 1.6,
        cab: 45.0,
        car: 9.0,
        anth: 0.5,
        cbrown: 0.0,
        cw: 0.012,
        cm: 0.006,
        alpha_deg: 40.0,
    };
    let mut shifted = simulate(&truth, 400, 2500, 0.004, 3);
    for p in shifted.reflectance.iter_mut().take(50) {
        p.0 += 0.5;
    }
    for (spectra, lo, hi) in [
        (simulate(&truth, 400, 2500, 0.004, 3), 400.0, 2500.0),
        (shifted, 400.0, 460.0),
    ] {
        let bands = build_bands(&spectra, lo, hi, 40.0).unwrap();
        let free = [0usize, 1, 2, 3, 5, 6];
        let mut base = truth.to_array();
        base[1] = 30.0;
        for merit in [false, true] {
            let prob = LeafProblem {
                bands: &bands,
                free: &free,
                base,
                w: [1.0, 0.7],
                merit,
            };
            assert!(prob.speculative_jacobian());
            let x: Vec<f64> = free.iter().map(|&i| base[i] * 1.1).collect();
            let m = prob.n_residuals();
            let (mut r, mut rj, mut j) = (vec![0.0; m], vec![0.0; m], vec![0.0; m * free.len()]);
            prob.residuals(&x, &mut r).unwrap();
            prob.jacobian(&x, &mut rj, &mut j).unwrap();
            let scale = r.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for (i, (a, b)) in rj.iter().zip(&r).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-12 * scale,
                    "window {lo}-{hi}, merit {merit}: residual {i}: {a} vs {b}"
                );
            }
        }
    }
}
