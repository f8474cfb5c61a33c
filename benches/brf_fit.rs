//! A `leaf_brf_ghs` fit of the full thesis BRF cube (jobs issue target: ≤ 5 s).
//!
//! The cube is the plan `datasets/plans/thesis-brf.toml`: θi 0…72° step 12 × φ 10…180° step 10
//! × 10 view zeniths × 36 LCTF bands = 45 360 geometries ([`cuticle::ghs_study::thesis_cube`]),
//! observed in the reduced scan's independent channels total, Stokes Q and U
//! ([`cuticle::stability::BRF_OUTPUTS`]; 136 080 values). The leaf is the thesis coffee leaf
//! (SPEC §11: σs 71.67 nm, lc 1200 nm, a 403 nm wax film, n_w 1.5075 − 1.25e-4·(λ − 550),
//! n_sub 1.415, c(λ) from PROSPECT-D as `cuticle validate recovery`), with 2 % relative noise on
//! the total (σ_Q = σ_U = √2·σ_I), seeded. The fit is the default LM (`cuticle::fit::fit_lm`)
//! with σs ∈ [10, 250] nm, n_w ∈ [1.3, 1.8], d ∈ [0, 2000] nm and c(λ) per band free (39
//! parameters; lc, n_w_slope and n_sub held at the truth), started at σs 50 nm, n_w 1.48,
//! d 380 nm, c 0.1 — within half an interference fringe of the truth, where LM is known to
//! converge (`validation/stability/README.md`, item 1).
//!
//! Each configuration is timed as a whole `fit_lm` call (the solve plus the coded-warning
//! diagnosis, whose `thickness_multimodal` scan runs χ² over d) in wall and process CPU time;
//! the solver's own time (`FitSummary::seconds`) is printed beside it.
//!
//! Run: `cargo bench --bench brf_fit` (options after `--`: `--threads 1,2`, `--repeats 2`,
//! `--bare` for the same leaf without its film, d held at 0 — the fit then also runs the
//! `ct_ghs_equivalent` refit with `leaf_brf_ct` —,
//! `--csv PATH` to also write the simulated cube as a data-layer CSV for
//! `cuticle fit PATH --model leaf_brf_ghs …`, printed with the flags that give the same fit).

use cuticle::fit::{fit_lm, FitSpec};
use cuticle::ghs_study::thesis_cube;
use cuticle::problem::Observation;
use cuticle::recovery::{diffuse_c, thesis_fit_spec, SPECIES};
use cuticle::registry::Registry;
use cuticle::stability::{brf_dataset, simulate_brf};
use std::time::Instant;

/// Process CPU time (s), all threads.
fn cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec; the clock id is a constant Linux supports.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime(CLOCK_PROCESS_CPUTIME_ID) failed");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "?".into())
}

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

/// The coffee leaf's parameter values (SPEC §11; thesis wax index law); `bare`: without its
/// wax film.
fn truth(name: &str, bare: bool) -> f64 {
    let coffee = SPECIES[0];
    match name {
        "sigma_nm" => coffee.sigma_mean,
        "lc_nm" => 1200.0,
        "thickness_nm" if bare => 0.0,
        "thickness_nm" => coffee.thickness_nm,
        "n_w" => 1.5075,
        "n_w_slope" => -1.25e-4,
        "n_sub" => 1.415,
        _ => f64::NAN,
    }
}

/// The thesis fit set-up with n_w and d freed as well (what a user fits on a BRF scan); `bare`:
/// d held at 0 (a leaf without a film), which also runs the `ct_ghs_equivalent` refit.
fn user_spec(names: &[&str], bare: bool) -> FitSpec {
    let mut s = thesis_fit_spec(names, |n| truth(n, bare));
    s.fixed
        .retain(|(n, _)| n != "n_w" && (bare || n != "thickness_nm"));
    s.free.push("n_w".into());
    s.start = vec![
        ("sigma_nm".into(), 50.0),
        ("n_w".into(), 1.48),
        ("k_l".into(), 0.1),
    ];
    s.bounds.push(("n_w".into(), 1.3, 1.8));
    if !bare {
        s.free.push("thickness_nm".into());
        s.start.push(("thickness_nm".into(), 380.0));
        s.bounds.push(("thickness_nm".into(), 0.0, 2000.0));
    }
    s
}

fn write_csv(path: &str, obs: &[Observation], out_names: &[&str]) {
    let ds = brf_dataset(obs, out_names, "coffee-sim").expect("valid rows");
    ds.write_csv(std::path::Path::new(path)).expect("write CSV");
    println!(
        "wrote {path} ({} rows). Same fit from the CLI:\n  cuticle fit {path} --model leaf_brf_ghs \
         --channels total,stokes_q,stokes_u --free sigma_nm,n_w,thickness_nm --per-band k_l \
         --fix lc_nm=1200 --fix n_w_slope=-0.000125 --fix n_sub=1.415 --start sigma_nm=50 \
         --start n_w=1.48 --start thickness_nm=380 --start k_l=0.1 --bounds sigma_nm=10:250 \
         --bounds n_w=1.3:1.8 --bounds thickness_nm=0:2000 --format brief",
        obs.len()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let threads: Vec<usize> = arg(&args, "--threads")
        .unwrap_or_else(|| "1,2".into())
        .split(',')
        .map(|t| t.trim().parse().expect("--threads N,M"))
        .collect();
    let repeats: usize = arg(&args, "--repeats").map_or(2, |r| r.parse().expect("--repeats N"));
    let bare = args.iter().any(|a| a == "--bare");
    let reg = Registry::builtin().expect("registry");
    let model = reg.get("leaf_brf_ghs").expect("leaf_brf_ghs");
    let names: Vec<&str> = model.params().iter().map(|p| p.name).collect();
    let out_names: Vec<&str> = model.outputs().iter().map(|o| o.name).collect();
    let bands = cuticle::ghs_study::THESIS_BANDS;
    let c = diffuse_c(&reg, &bands).expect("c(λ)");
    // The cube's angles, once (bands innermost in `thesis_cube`).
    let mut angles: Vec<(f64, f64, f64)> = thesis_cube()
        .iter()
        .filter(|g| g.wavelength_nm == bands[0])
        .map(|g| {
            (
                g.theta_i.to_degrees(),
                g.theta_r.to_degrees(),
                g.phi.to_degrees(),
            )
        })
        .collect();
    angles.iter_mut().for_each(|a| {
        *a = (a.0.round(), a.1.round(), a.2.round());
    });
    let value = |n: &str| truth(n, bare);
    let obs = simulate_brf(&model, &value, &c, &angles, &bands, 0.02, 2017).expect("simulate");
    println!(
        "leaf_brf_ghs fit of the thesis BRF cube: {} geometries × {} channels = {} values; \
         load average {}",
        angles.len() * bands.len(),
        3,
        obs.len(),
        loadavg()
    );
    if let Some(p) = arg(&args, "--csv") {
        write_csv(&p, &obs, &out_names);
    }
    let spec = user_spec(&names, bare);
    for &n in &threads {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .expect("thread pool");
        for rep in 0..repeats {
            let (w0, c0) = (Instant::now(), cpu_s());
            let f = pool.install(|| fit_lm(model.clone(), obs.clone(), &spec).expect("fit"));
            let (wall, cpu) = (w0.elapsed().as_secs_f64(), cpu_s() - c0);
            let v = |n: &str| {
                f.params
                    .iter()
                    .find(|p| p.name == n)
                    .map_or(f64::NAN, |p| p.value)
            };
            println!(
                "threads {n} repeat {rep}: wall {wall:.3} s, CPU {cpu:.3} s (solver {:.3} s, \
                 diagnosis {:.3} s); nfev {} njev {}; {}; σs {:.3} (truth 71.67), n_w {:.5}, \
                 d {:.2} ({}), χ²/dof {:.4}; warnings [{}]; load average {}",
                f.seconds,
                wall - f.seconds,
                f.nfev,
                f.njev,
                f.termination,
                v("sigma_nm"),
                v("n_w"),
                v("thickness_nm"),
                truth("thickness_nm", bare),
                f.reduced_chi2.unwrap_or(f64::NAN),
                f.coded_warnings
                    .iter()
                    .map(|w| w.code)
                    .collect::<Vec<_>>()
                    .join(","),
                loadavg()
            );
        }
    }
}
