"""emcee 3.1.6 vs cuticle's ensemble sampler on the same log-densities: autocorrelation time and
effective samples per second.

A. Correlated 10-D Gaussian (condition number 1e3; `cuticle.correlated_gaussian(10, 1e3, 11)`,
   the target of the Rust tests). emcee runs a vectorised numpy log-density (`vectorize=True`,
   its fastest form); cuticle runs `cuticle.Gaussian` (the same mean and precision). Same
   walkers (40), same start, same number of steps; tau of both chains by emcee's estimator
   (`emcee.autocorr.integrated_time`, c = 5) after dropping 10 %. One log-density evaluation
   per walker per step in both, so tau per evaluation compares as tau in steps.
   Bar (enforced): tau_cuticle / tau_emcee within 20 % for the stretch and the DE move (max over
   the 10 parameters, and the mean over parameters). ESS/s = steps x walkers / tau_max / wall
   seconds of the run; the ratio (goal >= 50x) is reported (enforced with --timing-bars).

B. PROSPECT-D posterior of one leaf: R and T at 2101 bands (400-2500 nm) simulated from
   N 1.8, Cab 50, Car 12, Anth 5, Cw 0.015, Cm 0.006 with sigma = 0.005 noise (seeded); free N,
   Cab, Car, Anth, Cw, Cm, flat priors in cuticle's physical ranges. emcee's log-density is the
   numpy PROSPECT-D of `prosail` 2.0.5 (the Python peer; it agrees with cuticle's model to
   ~1e-12, validation/reference/prospect), cuticle's is `Objective.log_prob` run by cuticle's
   sampler. emcee is timed on a short run (its per-step cost does not depend on the run
   length); its ESS/s is that step rate with the tau measured by running emcee on cuticle's
   own (fast) log-density, which A shows samples identically. Ratio target >= 100x (reported;
   enforced with --timing-bars). The tau ratio on this posterior (emcee vs cuticle, same
   density) is a second tau check, reported.

    python3 validation/crosscheck/samplers.py [--quick] [--timing-bars]
"""
import argparse
import sys
import time

import numpy as np

from common import bar, import_cuticle, machine, write_table

TAU_TOL = 0.20


def tau_of(chain, discard):
    import emcee
    return emcee.autocorr.integrated_time(chain[discard:], c=5, quiet=True)


def gaussian_part(cu, emcee, quick):
    mean, cov, prec = cu.correlated_gaussian(10, 1e3, 11)
    target = cu.Gaussian(mean, prec)

    def logp_vec(x):
        d = x - mean
        return -0.5 * np.einsum("ij,jk,ik->i", d, prec, d)

    nw = 40
    rng = np.random.default_rng(21)
    sds = np.sqrt(np.diag(cov))
    p0 = mean + 0.1 * sds * rng.standard_normal((nw, 10))
    rows = []
    checks = []
    for move, emove, steps in [("stretch", emcee.moves.StretchMove(), 20_000 if quick else 100_000),
                               ("de", emcee.moves.DEMove(), 8_000 if quick else 40_000)]:
        s = emcee.EnsembleSampler(nw, 10, logp_vec, vectorize=True, moves=emove)
        t0 = time.perf_counter()
        s.run_mcmc(p0, steps, progress=False)
        t_e = time.perf_counter() - t0
        ce = s.get_chain()
        run = target.sample(p0, n_steps=steps, moves=move, seed=7)
        t_c = run["seconds"]
        cc = run["chain"]
        disc = steps // 10
        te, tc = tau_of(ce, disc), tau_of(cc, disc)
        r_max = tc.max() / te.max()
        r_mean = tc.mean() / te.mean()
        kept = steps - disc
        ess_e = kept * nw / te.max() / (t_e * kept / steps)
        ess_c = kept * nw / tc.max() / (t_c * kept / steps)
        acc_e = float(np.mean(s.acceptance_fraction))
        acc_c = float(np.mean(run["acceptance"]))
        rows.append([move, steps, nw, te.max(), tc.max(), r_max, te.mean(), tc.mean(), r_mean,
                     acc_e, acc_c, t_e, t_c, ess_e, ess_c, ess_c / ess_e])
        print(f"gaussian {move}: tau emcee {te.max():.1f} cuticle {tc.max():.1f} (ratio "
              f"{r_max:.3f}, mean-ratio {r_mean:.3f}); ESS/s {ess_e:.0f} vs {ess_c:.0f} "
              f"({ess_c / ess_e:.0f}x)", flush=True)
        checks.append((f"tau ratio {move} (max over params)", abs(r_max - 1) <= TAU_TOL, True,
                       f"{r_max:.3f}"))
        checks.append((f"tau ratio {move} (mean over params)", abs(r_mean - 1) <= TAU_TOL, True,
                       f"{r_mean:.3f}"))
        if move == "de":
            de_emcee = (steps, te, t_e, acc_e)
    # cuticle's Student-t independence move (emcee has none): against emcee's best (DE) run.
    steps, te, t_e, acc_e = de_emcee
    run = target.sample(p0, n_steps=steps, moves="t", seed=7)
    t_c = run["seconds"]
    disc = steps // 10
    tc = tau_of(run["chain"], disc)
    kept = steps - disc
    ess_e = kept * nw / te.max() / (t_e * kept / steps)
    ess_c = kept * nw / tc.max() / (t_c * kept / steps)
    rows.append(["t (emcee: de)", steps, nw, te.max(), tc.max(), tc.max() / te.max(), te.mean(),
                 tc.mean(), tc.mean() / te.mean(), acc_e, float(np.mean(run["acceptance"])), t_e,
                 t_c, ess_e, ess_c, ess_c / ess_e])
    print(f"gaussian t (vs emcee de): tau emcee {te.max():.1f} cuticle {tc.max():.1f}; ESS/s "
          f"{ess_e:.0f} vs {ess_c:.0f} ({ess_c / ess_e:.0f}x)", flush=True)
    return rows, checks


def prospect_part(cu, emcee, quick):
    import prosail
    truth = dict(n=1.8, cab=50.0, car=12.0, anth=5.0, cbrown=0.0, cw=0.015, cm=0.006,
                 alpha_deg=40.0)
    free = ["n", "cab", "car", "anth", "cw", "cm"]
    wl = np.arange(400.0, 2501.0)
    ev = cu.eval("prospect_d", truth, wavelength_nm=wl)
    rng = np.random.default_rng(3)
    sig = 0.005
    r_obs = ev["reflectance"] + sig * rng.standard_normal(len(wl))
    t_obs = ev["transmittance"] + sig * rng.standard_normal(len(wl))
    value = np.concatenate([r_obs, t_obs])
    out = ["reflectance"] * len(wl) + ["transmittance"] * len(wl)
    roles = {k: ("fixed", v) for k, v in truth.items()}
    for k in free:
        roles[k] = ("free", truth[k])
    obj = cu.Objective("prospect_d", value=value, sigma=sig, output=out,
                       wavelength_nm=np.concatenate([wl, wl]), roles=roles)
    lo, hi = obj.lower, obj.upper
    # prosail: run_prospect(n, cab, car, cbrown, cw, cm, ant=, prospect_version="D", alpha=)
    w_p, r_p, t_p = prosail.run_prospect(1.8, 50.0, 12.0, 0.0, 0.015, 0.006, ant=5.0,
                                         prospect_version="D", alpha=40.0)
    dev = max(np.max(np.abs(r_p - ev["reflectance"])), np.max(np.abs(t_p - ev["transmittance"])))
    n_obs = 2 * len(wl)
    ln_norm = -n_obs * np.log(sig) - 0.5 * n_obs * np.log(2 * np.pi) - np.sum(np.log(hi - lo))

    def logp_prosail(x):
        if np.any(x < lo) or np.any(x > hi):
            return -np.inf
        n, cab, car, anth, cw, cm = x
        _, r, t = prosail.run_prospect(n, cab, car, 0.0, cw, cm, ant=anth, prospect_version="D",
                                       alpha=40.0)
        q = np.sum((r - r_obs) ** 2) + np.sum((t - t_obs) ** 2)
        return -0.5 * q / sig ** 2 + ln_norm

    x0 = np.array([truth[k] for k in free])
    lp_cu = obj.log_prob(x0)
    lp_ps = logp_prosail(x0)
    print(f"prospect: prosail vs cuticle spectra max |diff| {dev:.1e}; log-density "
          f"{lp_ps:.6f} vs {lp_cu:.6f}", flush=True)
    fit = obj.fit()
    xm = np.array(fit["x"])
    sd = np.array([s if s else 1e-3 for s in fit["stderr"]])
    nw = 32
    rng = np.random.default_rng(9)
    p0 = xm + 0.1 * sd * rng.standard_normal((nw, len(free)))
    p0 = np.clip(p0, lo + 1e-9, hi - 1e-9)
    # emcee on prosail: per-step cost from a short run.
    n_short = 20 if quick else 60
    s = emcee.EnsembleSampler(nw, len(free), logp_prosail)
    t0 = time.perf_counter()
    s.run_mcmc(p0, n_short, progress=False)
    step_e = (time.perf_counter() - t0) / n_short
    # tau on this posterior: emcee on cuticle's density (vectorised) and cuticle's sampler.
    steps = 1000 if quick else 30_000
    s2 = emcee.EnsembleSampler(nw, len(free), obj.log_prob, vectorize=True)
    t0 = time.perf_counter()
    s2.run_mcmc(p0, steps, progress=False)
    t_e2 = time.perf_counter() - t0
    disc = steps // 10
    te = tau_of(s2.get_chain(), disc)
    kept = steps - disc
    ess_e = nw / te.max() / step_e
    ess_e2 = nw / te.max() / (t_e2 / steps)
    rows = []
    # cuticle with emcee's default move (like for like), then with its own default
    # (`cuticle sample --moves t:0.7,de:0.2,snooker:0.1`) and its previous one (de:0.8,snooker:0.2).
    for label, moves in [("stretch", "stretch"),
                         ("t:0.7,de:0.2,snooker:0.1", [("t", 0.7), ("de", 0.2), ("snooker", 0.1)]),
                         ("de:0.8,snooker:0.2", [("de", 0.8), ("snooker", 0.2)])]:
        run = obj.sample(n_walkers=nw, n_steps=steps, initial=p0, moves=moves, seed=4)
        tc = tau_of(run["chain"], disc)
        step_c = run["seconds"] / steps
        ess_c = nw / tc.max() / step_c
        rows.append([label, steps, nw, te.max(), tc.max(), tc.max() / te.max(), step_e * 1e3,
                     step_c * 1e3, ess_e, ess_e2, ess_c, ess_c / ess_e, run["threads"]])
        print(f"prospect ({label}): tau emcee {te.max():.1f}, cuticle {tc.max():.1f}; step "
              f"emcee(prosail) {step_e * 1e3:.1f} ms, cuticle {step_c * 1e3:.3f} ms; ESS/s "
              f"{ess_e:.1f} vs {ess_c:.0f} ({ess_c / ess_e:.0f}x)", flush=True)
    row = rows
    return row, dev, lp_ps - lp_cu, kept


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="shorter chains (CI)")
    ap.add_argument("--timing-bars", action="store_true", help="also enforce the speed targets")
    ap.add_argument("--skip-prospect", action="store_true", help="only part A")
    a = ap.parse_args()
    cu = import_cuticle()
    import emcee

    rows, checks = gaussian_part(cu, emcee, a.quick)
    header = ["move", "steps", "walkers", "tau_max emcee", "tau_max cuticle", "ratio (max)",
              "tau_mean emcee", "tau_mean cuticle", "ratio (mean)", "acc emcee", "acc cuticle",
              "s emcee", "s cuticle", "ESS/s emcee", "ESS/s cuticle", "ESS/s ratio"]
    notes = [f"machine: {machine()}",
             "Target: correlated 10-D Gaussian, condition number 1e3 (cuticle.correlated_gaussian"
             "(10, 1e3, 11)); emcee with a vectorised numpy log-density; cuticle's sampler on "
             "cuticle.Gaussian (Rust). tau by emcee.autocorr.integrated_time on both chains "
             "(10 % discarded). ESS = kept steps x walkers / tau_max.",
             f"Bar: tau ratio within {TAU_TOL:.0%} (stretch and DE). The issue quotes emcee at "
             "852 (stretch) and 2,309 (DE) ESS/s on its machine; goal for cuticle >= 50x. Row "
             "`t (emcee: de)`: cuticle's Student-t independence move (emcee has none) against "
             "emcee's faster move, DE (same run as the DE row)."]
    write_table("samplers_gaussian10", header, rows, "emcee vs cuticle: 10-D Gaussian", notes)
    for r in rows:
        checks.append((f"ESS/s ratio {r[0]} >= 50x", r[15] >= 50, a.timing_bars, f"{r[15]:.0f}x"))
    if not a.skip_prospect:
        row, dev, dlp, kept = prospect_part(cu, emcee, a.quick)
        header = ["cuticle moves", "steps", "walkers", "tau_max emcee (cuticle density)",
                  "tau_max cuticle",
                  "tau ratio", "ms/step emcee (prosail)", "ms/step cuticle",
                  "ESS/s emcee (prosail)", "ESS/s emcee (cuticle density)", "ESS/s cuticle",
                  "ESS/s ratio", "cuticle threads"]
        notes = [f"machine: {machine()}",
                 f"PROSPECT-D, one leaf, R and T at 2101 bands, 6 free parameters; prosail vs "
                 f"cuticle spectra max |diff| {dev:.1e}, log-density difference {dlp:.2e} at the "
                 f"truth.",
                 "ESS/s emcee (prosail) = walkers / tau_max / (wall per step of emcee on prosail's "
                 "numpy PROSPECT-D), tau_max from emcee (its default stretch move) on the same posterior "
                 "(cuticle's density). Rows: cuticle with the stretch move (like for like) and with "
                 "its `cuticle sample` default t:0.7,de:0.2,snooker:0.1 (the Student-t independence "
                 "move fitted to the other half of the ensemble, with DE and snooker), and the "
                 "previous default de:0.8,snooker:0.2. Target ratio >= 100x."]
        write_table("samplers_prospect", header, row, "emcee vs cuticle: PROSPECT-D posterior",
                    notes)
        like = row[0]
        checks.append(("tau ratio on PROSPECT-D, stretch (reported)", abs(like[5] - 1) <= TAU_TOL,
                       False, f"{like[5]:.3f}"))
        for r in row:
            checks.append((f"PROSPECT-D ESS/s ratio >= 100x ({r[0]})", r[11] >= 100,
                           a.timing_bars, f"{r[11]:.0f}x"))
    sys.exit(bar(checks))


if __name__ == "__main__":
    main()
