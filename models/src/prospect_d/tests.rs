use super::*;
use crate::model::{eval_with_jacobian, finite_difference_jacobian};
use crate::scalar::Dual;
use crate::special::expint::{e1, expn};

/// Seeded linear congruential generator (Knuth's MMIX constants): no `rand` dependency.
struct Lcg(u64);

impl Lcg {
    fn unit(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// A valid parameter vector; `margin` keeps each value that fraction of its range away
    /// from the ends (for central differences), α inside [lo_alpha, hi_alpha].
    fn params(&mut self, margin: f64, alpha: (f64, f64)) -> [f64; 8] {
        let mut p = [0.0; 8];
        for (v, s) in p.iter_mut().zip(PARAMS) {
            let w = s.max - s.min;
            *v = self.range(s.min + margin * w, s.max - margin * w);
        }
        p[7] = self.range(alpha.0, alpha.1);
        p
    }
}

fn spectrum_of(p: &[f64; 8]) -> (Vec<f64>, Vec<f64>) {
    let (mut r, mut t) = (vec![0.0; N_BANDS], vec![0.0; N_BANDS]);
    spectrum(&ProspectParams::from_slice(p).unwrap(), &mut r, &mut t).unwrap();
    (r, t)
}

fn geoms(wavelengths: &[f64]) -> Vec<Geometry> {
    wavelengths
        .iter()
        .map(|&w| Geometry {
            wavelength_nm: w,
            ..Default::default()
        })
        .collect()
}

fn eval_at(p: &[f64], w: f64) -> (f64, f64) {
    let mut o = [0.0; 2];
    ProspectD.eval(p, &geoms(&[w]), &mut o).unwrap();
    (o[0], o[1])
}

const ZERO_CONTENTS: [f64; 6] = [0.0; 6];

fn with_contents(n: f64, c: [f64; 6], alpha: f64) -> [f64; 8] {
    [n, c[0], c[1], c[2], c[3], c[4], c[5], alpha]
}

// ----------------------------------------------------------------------------------------------
// The embedded table.
// ----------------------------------------------------------------------------------------------

#[test]
fn table_parses_embedded_csv_with_finite_interfaces() {
    let t = table::parse(table::CSV).expect("embedded table parses");
    assert_eq!(t.bands.len(), N_BANDS);
    assert_eq!(wavelengths().len(), N_BANDS);
    assert_eq!(wavelengths()[0], 400.0);
    assert_eq!(wavelengths()[N_BANDS - 1], 2500.0);
    // First and last rows, as text in the file.
    let b0 = t.bands[0];
    assert_eq!(b0.nr, 1.5115);
    assert_eq!(
        b0.k,
        [
            6.48815e-02,
            1.67340e-01,
            6.66747e-02,
            5.27200e-01,
            5.80000e-05,
            1.09700e+02
        ]
    );
    let bl = t.bands[N_BANDS - 1];
    assert_eq!(bl.nr, 1.2736);
    assert_eq!(bl.k, [0.0, 0.0, 0.0, 0.0, 9.53000e+01, 3.87100e+01]);
    // The naive tav(90°) square root of a rounded zero is NaN in many bands; ours never is.
    let mut naive_nan = 0;
    for b in &t.bands {
        let n2 = b.nr * b.nr;
        let arg = (1.0 - (n2 + 1.0) / 2.0).powi(2) - (n2 - 1.0).powi(2) / 4.0;
        if arg.sqrt().is_nan() {
            naive_nan += 1;
        }
        assert!(b.t12 > 0.8 && b.t12 < 1.0, "t12 = {}", b.t12);
        assert!(b.talf40 > b.t12 && b.talf40 < 1.0, "talf40 = {}", b.talf40);
        assert!(b.t21 < b.t12 && b.r21 > b.r12);
        assert_eq!(b.r12, 1.0 - b.t12);
        assert_eq!(b.r21, 1.0 - b.t21);
        assert!(b.nr > 1.2 && b.nr < 1.6);
        assert!(b.k.iter().all(|&k| k >= 0.0));
    }
    assert!(naive_nan > 100, "naive form NaN in {naive_nan} bands");
    // The lazily parsed table is the same.
    assert_eq!(table::table().unwrap().bands, t.bands);
    // Columns mirror the rows.
    let c = &table::table().unwrap().cols;
    for (i, b) in t.bands.iter().enumerate() {
        assert_eq!(
            [c.nr[i], c.t12[i], c.t21[i], c.r12[i], c.r21[i], c.talf40[i]],
            [b.nr, b.t12, b.t21, b.r12, b.r21, b.talf40]
        );
        for j in 0..6 {
            assert_eq!(c.k[j][i], b.k[j]);
        }
    }
}

#[test]
fn table_parse_rejects_malformed_input() {
    let good_row = "400,1.5,0,0,0,0,1,1";
    let cases = [
        "".to_string(),
        format!("wavelength,nr\n{good_row}"),
        format!("{}\n400,1.5,0,0,0,0,1", table::HEADER),
        format!("{}\n400,1.5,0,0,0,0,1,1,9", table::HEADER),
        format!("{}\n400,1.5,x,0,0,0,1,1", table::HEADER),
        format!("{}\n401,1.5,0,0,0,0,1,1", table::HEADER),
        format!("{}\n400,1.0,0,0,0,0,1,1", table::HEADER),
        format!("{}\n400,1.5,-1,0,0,0,1,1", table::HEADER),
        format!("{}\n400,1.5,inf,0,0,0,1,1", table::HEADER),
        format!("{}\n{good_row}", table::HEADER), // one band only
    ];
    for c in &cases {
        assert!(table::parse(c).is_err(), "accepted {c:?}");
    }
}

// ----------------------------------------------------------------------------------------------
// tav.
// ----------------------------------------------------------------------------------------------

/// (n, α in degrees, tav) from the definition `(1/sin²α)∫₀^{sin²α} t(u) du`, integrated with
/// mpmath 1.3.0 (`mp.dps = 30`, `mpmath.quad`), rounded to f64.
const TAV_REF: &[(f64, f64, f64)] = &[
    (1.2708, 0.001, 0.985778691783865),
    (1.2708, 5.0, 0.9857785257676044),
    (1.2708, 20.0, 0.9857334303491526),
    (1.2708, 30.0, 0.9855292636187264),
    (1.2708, 40.0, 0.9848897721633626),
    (1.2708, 60.0, 0.9794491198221799),
    (1.2708, 90.0, 0.9436368184068465),
    (1.4, 0.001, 0.9722222222222222),
    (1.4, 5.0, 0.9722219629853172),
    (1.4, 20.0, 0.9721522267245182),
    (1.4, 30.0, 0.9718418063780297),
    (1.4, 40.0, 0.9708952040917468),
    (1.4, 60.0, 0.9634513748576863),
    (1.4, 90.0, 0.9231884544230471),
    (1.5115, 0.001, 0.9585213215307534),
    (1.5115, 5.0, 0.9585209999247872),
    (1.5115, 20.0, 0.9584350383398512),
    (1.5115, 30.0, 0.958056574927099),
    (1.5115, 40.0, 0.9569218055075084),
    (1.5115, 60.0, 0.9483995748501918),
    (1.5115, 90.0, 0.9065355562992267),
];

#[test]
fn tav_matches_integral_definition() {
    let mut worst = 0.0f64;
    for &(n, a, want) in TAV_REF {
        let got = tav(a * DEG, n);
        let e = ((got - want) / want).abs();
        worst = worst.max(e);
        assert!(e < 2e-14, "tav({a}°, {n}) = {got} vs {want} (rel {e:e})");
    }
    eprintln!("tav max relative error vs mpmath: {worst:e}");
    // Normal-incidence limit 4n/(n+1)², also for α underflowing sin²α.
    for n in [1.27, 1.4, 1.5] {
        let t0 = 4.0 * n / ((n + 1.0) * (n + 1.0));
        assert!((tav(1e-9, n) - t0).abs() < 1e-15);
        assert!((tav(1e-200, n) - t0).abs() < 1e-15);
    }
}

#[test]
fn tav_closed_form_and_quadrature_agree_near_switch() {
    // Above the switch the closed form is used (≈ 5e−15 rounding there); the quadrature is
    // accurate on both sides, so the two agree to the closed form's rounding.
    for n in [1.2708, 1.35, 1.45, 1.5115] {
        for s2 in [0.25, 0.3, 0.4] {
            let c = (1.0f64 - s2).sqrt();
            let a = tav_closed(s2, c, n);
            let b = tav_quadrature(s2, n);
            assert!((a - b).abs() < 1e-14, "n={n} s²={s2}: {a} vs {b}");
        }
    }
    // Continuity of tav at α = 30° (sin² = 0.25), value and α-derivative.
    let a0 = 30f64.to_radians();
    for n in [1.3, 1.5] {
        let lo = tav(Dual::var(a0 - 1e-12), Dual::cst(n));
        let hi = tav(Dual::var(a0 + 1e-12), Dual::cst(n));
        assert!((lo.re - hi.re).abs() < 2e-14);
        assert!((lo.eps - hi.eps).abs() < 1e-10 * hi.eps.abs().max(1e-3));
    }
}

#[test]
fn tav_at_90_degrees_finite_with_finite_derivative() {
    assert_eq!(
        90.0 * DEG,
        FRAC_PI_2,
        "90° maps to exactly π/2 (the special case applies)"
    );
    for b in &table::table().unwrap().bands {
        let v = tav(Dual::var(FRAC_PI_2), Dual::cst(b.nr));
        assert!(v.re.is_finite() && v.eps.is_finite());
        // (Dual division multiplies by a reciprocal: the last bits differ, amplified by the
        // closed form's cancellation.)
        assert!((v.re - b.t12).abs() < 3e-14);
        // One-sided difference from below.
        let h = 1e-7;
        let fd = (v.re - tav(FRAC_PI_2 - h, b.nr)) / h;
        assert!(
            (v.eps - fd).abs() < 1e-5 * fd.abs().max(1.0),
            "{} vs {fd}",
            v.eps
        );
    }
}

// ----------------------------------------------------------------------------------------------
// Layer transmission τ(K).
// ----------------------------------------------------------------------------------------------

#[test]
fn layer_transmission_limit_and_derivative() {
    assert_eq!(layer_transmission(0.0), 1.0);
    let d0 = layer_transmission(Dual::var(0.0));
    assert_eq!((d0.re, d0.eps), (1.0, -2.0)); // dτ/dK(0) = −2E₂(0) = −2
    for &k in &[
        1e-12, 1e-5, 0.01, 0.1, 0.249, 0.25, 0.7, 1.0, 2.0, 3.3, 9.0, 40.0, 200.0,
    ] {
        let d = layer_transmission(Dual::var(k));
        let spec = (1.0 - k) * (-k).exp() + k * k * e1(k);
        let want = 2.0 * expn(3, k);
        assert!(
            (d.re - want).abs() <= 3e-15 * want,
            "τ({k}) = {} vs {want}",
            d.re
        );
        if k <= 3.3 {
            // The SPEC expression itself loses digits to cancellation beyond that.
            assert!((d.re - spec).abs() < 2e-15, "τ({k}) vs SPEC expression");
        }
        let e2 = expn(2, k);
        assert!(
            (d.eps + 2.0 * e2).abs() <= 3e-15 * e2,
            "dτ/dK({k}) = {}",
            d.eps
        );
        if k >= 1e-3 {
            let h = 1e-6 * k;
            let fd = (layer_transmission(k + h) - layer_transmission(k - h)) / (2.0 * h);
            assert!(
                (d.eps - fd).abs() < 1e-7 * fd.abs().max(1e-300),
                "K={k}: {} vs {fd}",
                d.eps
            );
        }
        assert_eq!(layer_transmission(k), d.re);
    }
    assert!(layer_transmission(-1.0).is_nan());
    assert!(layer_transmission(f64::NAN).is_nan());
}

// ----------------------------------------------------------------------------------------------
// The pile of plates.
// ----------------------------------------------------------------------------------------------

/// Plate terms `(r, t, ε)` of `band` for layer absorption `k`.
fn plate_rte(b: &Band, k: f64) -> (f64, f64, f64) {
    let q = plate(b, b.talf40, layer_transmission(k));
    (q.r, q.t, q.eps)
}

#[test]
fn pile_absorptance_has_no_cancellation() {
    // ε = t12(1 − τ)/(1 − r21τ) equals 1 − r − t, and stays accurate where that difference
    // would cancel.
    for b in table::table().unwrap().bands.iter().step_by(50) {
        for k in [1e-3, 0.1, 1.0, 5.0] {
            let (r, t, eps) = plate_rte(b, k);
            assert!(
                (eps - (1.0 - r - t)).abs() < 1e-15,
                "ε {eps} vs {}",
                1.0 - r - t
            );
        }
        let (r, t, eps) = plate_rte(b, 0.0);
        assert_eq!(eps, 0.0);
        assert!((r + t - 1.0).abs() < 1e-15);
    }
}

#[test]
fn pile_series_and_stokes_forms_agree_near_switch() {
    let mut worst = (0.0f64, 0.0f64);
    for b in table::table().unwrap().bands.iter().step_by(10) {
        // K giving ε ≈ 1e−3 (just above and below the switch): ε ≈ 2 t12 K/(1 − r21).
        let k0 = 1e-3 * (1.0 - b.r21) / (2.0 * b.t12);
        for k in [0.5 * k0, k0, 2.0 * k0] {
            for m in [0.0, 0.3, 1.0, 1.7, 3.0] {
                let (r, t, eps) = plate_rte(b, k);
                let a = pile_series(r, t, eps, m);
                let s = pile_stokes(r, t, eps, m);
                for (x, y) in [(a.nr / a.den, s.nr / s.den), (a.nt / a.den, s.nt / s.den)] {
                    worst.0 = worst.0.max((x - y).abs());
                    assert!((x - y).abs() < 1e-13, "values {x} vs {y} (m={m}, ε={eps})");
                }
                // Derivatives along K (r, t and ε all follow K), in dual numbers.
                let q = plate(b, Dual::cst(b.talf40), layer_transmission(Dual::var(k)));
                let md = Dual::cst(m);
                let a = pile_series(q.r, q.t, q.eps, md);
                let s = pile_stokes(q.r, q.t, q.eps, md);
                for (x, y) in [(a.nr / a.den, s.nr / s.den), (a.nt / a.den, s.nt / s.den)] {
                    let e = (x.eps - y.eps).abs() / y.eps.abs().max(1e-3);
                    worst.1 = worst.1.max(e);
                    assert!(e < 1e-9, "∂/∂K {} vs {} (m={m}, ε={eps})", x.eps, y.eps);
                }
            }
        }
    }
    eprintln!(
        "pile forms at the switch: max value diff {:e}, max ∂/∂K rel diff {:e}",
        worst.0, worst.1
    );
}

#[test]
fn pile_integer_layers_match_plate_adding() {
    // For integer N the pile is N − 1 identical plates added one by one:
    // R_{j+1} = R_j + T_j² r/(1 − R_j r), T_{j+1} = T_j t/(1 − R_j r).
    let tb = table::table().unwrap();
    for b in tb.bands.iter().step_by(100) {
        for k in [0.0, 1e-9, 1e-6, 1e-3, 0.01, 0.3, 2.0, 10.0] {
            let (r, t, eps) = plate_rte(b, k);
            let (mut rj, mut tj) = (0.0f64, 1.0f64);
            for layers in 0..=3u32 {
                let (rs, ts) = pile(r, t, eps, layers as f64, k == 0.0);
                assert!(
                    (rs - rj).abs() < 5e-14 && (ts - tj).abs() < 5e-14,
                    "K={k} m={layers}: ({rs}, {ts}) vs adding ({rj}, {tj})"
                );
                let d = 1.0 - rj * r;
                (rj, tj) = (rj + tj * tj * r / d, tj * t / d);
            }
        }
    }
}

#[test]
fn pile_zero_transmittance_branch() {
    assert_eq!(pile(0.3, 0.0, 0.7, 2.0, false), (0.3, 0.0));
    let f = pile_stokes(0.3, 1e-320, 0.7, 2.0);
    assert_eq!((f.nr / f.den, f.nt / f.den), (0.3, 0.0));
}

// ----------------------------------------------------------------------------------------------
// The leaf: SPEC invariants.
// ----------------------------------------------------------------------------------------------

#[test]
fn prospect_energy_bounds_random_valid_points() {
    let mut g = Lcg(0x5eed_0001);
    let mut worst = f64::NEG_INFINITY;
    for i in 0..150 {
        let mut p = g.params(0.0, (1e-3, 90.0));
        // Every few points, put some contents at their bounds (0 or max).
        if i % 5 == 0 {
            for j in 1..7 {
                if g.unit() < 0.4 {
                    p[j] = if g.unit() < 0.5 { 0.0 } else { PARAMS[j].max };
                }
            }
        }
        let (r, t) = spectrum_of(&p);
        for (k, (&a, &b)) in r.iter().zip(&t).enumerate() {
            assert!(a.is_finite() && b.is_finite(), "NaN at band {k}, p = {p:?}");
            assert!(
                (0.0..=1.0).contains(&a) && (0.0..=1.0).contains(&b),
                "{a} {b} p = {p:?}"
            );
            worst = worst.max(a + b - 1.0);
            assert!(
                a + b <= 1.0 + 1e-15,
                "R + T = {} at band {k}, p = {p:?}",
                a + b
            );
        }
    }
    eprintln!("max R + T − 1 over random points: {worst:e}");
}

#[test]
fn prospect_lossless_when_all_contents_zero() {
    for n in [1.0, 1.5, 2.7, 4.0] {
        for alpha in [40.0, 90.0, 17.0] {
            let p = with_contents(n, ZERO_CONTENTS, alpha);
            let (r, t) = spectrum_of(&p);
            for (i, b) in table::table().unwrap().bands.iter().enumerate() {
                assert!(r[i].is_finite() && t[i].is_finite());
                assert!((r[i] + t[i] - 1.0).abs() < 1e-14, "R + T = {}", r[i] + t[i]);
                // The analytic lossless leaf (SPEC §9 with τ = 1), written out independently.
                let talf = top_transmittance(b, alpha);
                let d = 1.0 - b.r21 * b.r21;
                let (ta, ra) = (talf * b.t21 / d, 1.0 - talf + b.r21 * talf * b.t21 / d);
                let tp = b.t12 * b.t21 / d;
                let rp = b.r12 + b.r21 * tp;
                let tsub = tp / (tp + (1.0 - tp) * (n - 1.0));
                let rsub = 1.0 - tsub;
                let want_t = ta * tsub / (1.0 - rsub * rp);
                let want_r = ra + ta * rsub * tp / (1.0 - rsub * rp);
                assert!((t[i] - want_t).abs() < 1e-15 && (r[i] - want_r).abs() < 1e-15);
            }
        }
    }
}

#[test]
fn prospect_strong_absorption_finite() {
    // SPEC: finite at strong absorption for N ≠ 1 (the b^(N−1) form overflows there).
    let p = ProspectParams {
        n: 3.7,
        cab: 200.0,
        cw: 0.1,
        ..Default::default()
    };
    let (r, t) = spectrum_of(&p.to_array());
    assert!(r.iter().chain(&t).all(|v| v.is_finite() && *v >= 0.0));
    // Blue and red chlorophyll bands and the water bands: essentially opaque.
    for w in [430.0, 450.0, 670.0, 680.0, 1940.0, 2500.0] {
        let i = (w - WAVELENGTH_MIN_NM) as usize;
        assert!(t[i] < 1e-6, "T({w}) = {}", t[i]);
        // Only the first surface and plate reflect: R ≈ 1 − talf plus a little.
        assert!(r[i] > 0.01 && r[i] < 0.06, "R({w}) = {}", r[i]);
    }
    // Every content at its maximum, N at both ends.
    for n in [1.0, 4.0] {
        let p = [n, 200.0, 50.0, 50.0, 5.0, 0.1, 0.1, 40.0];
        let (r, t) = spectrum_of(&p);
        assert!(r.iter().chain(&t).all(|v| v.is_finite() && *v >= 0.0));
        let mut v = vec![0.0; 2 * 3];
        let mut j = vec![0.0; 2 * 3 * 8];
        eval_with_jacobian(
            &ProspectD,
            &p,
            &geoms(&[450.0, 1450.0, 2400.0]),
            &mut v,
            &mut j,
        )
        .unwrap();
        assert!(j.iter().all(|x| x.is_finite()));
    }
}

#[test]
fn prospect_alpha_90_no_nan() {
    let p = ProspectParams {
        alpha_deg: 90.0,
        ..Default::default()
    };
    let (r, t) = spectrum_of(&p.to_array());
    assert!(r.iter().chain(&t).all(|v| v.is_finite()));
    let w: Vec<f64> = (0..N_BANDS).step_by(7).map(|i| wavelengths()[i]).collect();
    let g = geoms(&w);
    let mut v = vec![0.0; 2 * g.len()];
    let mut j = vec![0.0; 2 * g.len() * 8];
    eval_with_jacobian(&ProspectD, &p.to_array(), &g, &mut v, &mut j).unwrap();
    assert!(j.iter().all(|x| x.is_finite()));
    // ∂/∂α at 90° against a one-sided difference.
    let h = 1e-5;
    let mut q = p.to_array();
    q[7] = 90.0 - h;
    let mut lo = vec![0.0; v.len()];
    ProspectD.eval(&q, &g, &mut lo).unwrap();
    for (row, (&a, &b)) in v.iter().zip(&lo).enumerate() {
        let fd = (a - b) / h;
        let d = j[row * 8 + 7];
        assert!(
            (d - fd).abs() < 1e-6 + 1e-4 * fd.abs(),
            "row {row}: {d} vs {fd}"
        );
    }
}

/// Compare the dual-number Jacobian with central differences: `|J − FD| ≤ atol + rtol|FD|`.
fn check_jacobian(p: &[f64], w: &[f64], rtol: f64, atol: f64) -> f64 {
    let g = geoms(w);
    let nrow = 2 * g.len();
    let mut v = vec![0.0; nrow];
    let mut j = vec![0.0; nrow * 8];
    eval_with_jacobian(&ProspectD, p, &g, &mut v, &mut j).unwrap();
    // Relative step 1e−4 (1e−7 absolute for a parameter at 0): rounding then costs ≲ 1e−9.
    let fd = finite_difference_jacobian(&ProspectD, p, &g, 1e-4).unwrap();
    let mut worst = 0.0f64;
    for (i, (&a, &b)) in j.iter().zip(&fd).enumerate() {
        let e = (a - b).abs() / (atol + rtol * b.abs());
        worst = worst.max(e);
        assert!(
            e <= 1.0,
            "∂{}/∂{} at λ = {}: dual {a:e} vs FD {b:e}; p = {p:?}",
            OUTPUTS[(i / 8) % 2].name,
            PARAMS[i % 8].name,
            w[i / 16]
        );
    }
    worst
}

#[test]
fn prospect_jacobian_matches_finite_differences() {
    let w = [
        400.0, 450.0, 531.5, 550.0, 680.0, 700.25, 750.0, 900.0, 1200.0, 1450.0, 1650.0, 1940.0,
        2100.7, 2300.0, 2500.0,
    ];
    let mut g = Lcg(0x5eed_0002);
    let mut worst = 0.0f64;
    for _ in 0..12 {
        let p = g.params(0.02, (5.0, 85.0));
        worst = worst.max(check_jacobian(&p, &w, 1e-5, 1e-9));
    }
    // Defaults (α = 40° uses the precomputed talf for values, the generic tav for ∂/∂α).
    worst = worst.max(check_jacobian(
        &ProspectParams::default().to_array(),
        &w,
        1e-5,
        1e-9,
    ));
    eprintln!("Jacobian vs central differences: worst |J − FD|/(1e−9 + 1e−5|FD|) = {worst:.3}");
}

#[test]
fn prospect_jacobian_at_zero_absorption_includes_absorption() {
    // All contents 0: K = 0 in every band. The derivatives w.r.t. the contents are the one-sided
    // (from above) derivatives of the absorbing model, not those of the lossless formula.
    let p = with_contents(1.8, ZERO_CONTENTS, 40.0);
    let w = [450.0, 800.0, 1450.0, 2200.0];
    let g = geoms(&w);
    let mut v = vec![0.0; 2 * w.len()];
    let mut j = vec![0.0; 2 * w.len() * 8];
    eval_with_jacobian(&ProspectD, &p, &g, &mut v, &mut j).unwrap();
    for (bi, &wl) in w.iter().enumerate() {
        let b = band(wl).unwrap();
        for pj in 1..7 {
            let k = b.k[pj - 1];
            if k == 0.0 {
                assert_eq!((j[2 * bi * 8 + pj], j[(2 * bi + 1) * 8 + pj]), (0.0, 0.0));
                continue;
            }
            // Step so that K moves by 1e−9 (τ has a K² ln K term, so larger steps bias the
            // difference; smaller ones drown it in rounding).
            let h = 1e-9 * p[0] / k;
            let mut q = p;
            let mut f = [[0.0; 2]; 2];
            for (s, fs) in f.iter_mut().enumerate() {
                q[pj] = (s + 1) as f64 * h;
                ProspectD.eval(&q, &g[bi..bi + 1], fs).unwrap();
            }
            for o in 0..2 {
                // Second-order one-sided difference: (−3f(0) + 4f(h) − f(2h))/(2h).
                let fd = (-3.0 * v[2 * bi + o] + 4.0 * f[0][o] - f[1][o]) / (2.0 * h);
                let d = j[(2 * bi + o) * 8 + pj];
                assert!(
                    (d - fd).abs() < 1e-5 * fd.abs(),
                    "∂{}/∂{} at {wl} nm: {d} vs {fd}",
                    OUTPUTS[o].name,
                    PARAMS[pj].name
                );
            }
        }
    }
    // R + T = 1 at K = 0 and absorption can only lower it: ∂(R + T)/∂cw < 0 where water absorbs.
    for i in 0..w.len() {
        assert!(j[(2 * i) * 8 + 5] + j[(2 * i + 1) * 8 + 5] < 0.0);
    }
}

#[test]
fn prospect_spectrum_matches_eval_to_ulps() {
    let mut g = Lcg(0x5eed_0003);
    let mut sets = vec![
        ProspectParams::default().to_array(),
        with_contents(2.2, ZERO_CONTENTS, 40.0),
        with_contents(1.7, [45.0, 12.0, 2.0, 0.2, 0.0, 0.0], 40.0),
        [2.4, 1e-9, 0.0, 0.0, 0.0, 0.0, 0.0, 40.0],
        [3.7, 200.0, 10.0, 0.0, 0.0, 0.1, 0.009, 40.0],
        [1.5, 40.0, 10.0, 0.0, 0.0, 0.012, 0.009, 90.0],
    ];
    for _ in 0..4 {
        sets.push(g.params(0.0, (1.0, 90.0)));
    }
    let gs = geoms(wavelengths());
    for p in &sets {
        let (r, t) = spectrum_of(p);
        // The per-band path (one geometry per call: below the fast path's threshold).
        let mut o = vec![0.0; 2 * N_BANDS];
        for (g, oo) in gs.iter().zip(o.chunks_exact_mut(2)) {
            ProspectD.eval(p, std::slice::from_ref(g), oo).unwrap();
        }
        // Many whole-nm geometries take the spectrum path: its numbers, in geometry order.
        let mut fast = vec![0.0; 2 * N_BANDS];
        ProspectD.eval(p, &gs, &mut fast).unwrap();
        for i in 0..N_BANDS {
            assert_eq!((fast[2 * i], fast[2 * i + 1]), (r[i], t[i]), "band {i}");
        }
        // The fast path's vectorized ln/exp (fdlibm, < 1 ulp) differ from libm's in the last
        // bit now and then; through x = b^(−m) a value v carries that as ~|ln v| ulps (the
        // condition number of exp), so the bound is 4ε(1 + |ln v|) relative.
        for i in 0..N_BANDS {
            for (a, b) in [(r[i], o[2 * i]), (t[i], o[2 * i + 1])] {
                let tol = 4.0 * f64::EPSILON * (1.0 + b.abs().max(1e-300).ln().abs());
                assert!(
                    (a - b).abs() <= tol * b.abs().max(1e-300),
                    "band {i}, p = {p:?}: {a:e} vs {b:e}"
                );
            }
        }
        // eval_dual's values are the same numbers too.
        let pd: Vec<Dual> = p.iter().map(|&x| Dual::var(x)).collect();
        let mut od = vec![Dual::default(); 2 * N_BANDS];
        ProspectD.eval_dual(&pd, &gs, &mut od).unwrap();
        // (Dual division multiplies by a reciprocal, so the last bits may differ.)
        assert!(od.iter().zip(&o).all(|(a, b)| (a.re - b).abs() <= 3e-14));
    }
}

#[test]
fn prospect_eval_fast_path_picks_bands_and_falls_back() {
    // A measured-like subset in scrambled order (whole nm) takes the spectrum path: the same
    // numbers as the full spectrum at those bands.
    let p = ProspectParams::default().to_array();
    let (r, t) = spectrum_of(&p);
    let wl: Vec<f64> = (0..600)
        .map(|k| 400.0 + ((k * 977) % 2101) as f64)
        .collect();
    let gs = geoms(&wl);
    let mut o = vec![0.0; 2 * gs.len()];
    ProspectD.eval(&p, &gs, &mut o).unwrap();
    for (k, w) in wl.iter().enumerate() {
        let i = (*w - 400.0) as usize;
        assert_eq!((o[2 * k], o[2 * k + 1]), (r[i], t[i]), "{w} nm");
    }
    // A wavelength between table rows: the per-band path (interpolated constants) for all.
    let mut wl2 = wl.clone();
    wl2[17] = 555.5;
    let gs2 = geoms(&wl2);
    let mut o2 = vec![0.0; 2 * gs2.len()];
    ProspectD.eval(&p, &gs2, &mut o2).unwrap();
    let mut one = [0.0; 2];
    ProspectD.eval(&p, &gs2[17..18], &mut one).unwrap();
    assert_eq!((o2[34], o2[35]), (one[0], one[1]));
    // Out of range: the per-band path's error, naming the wavelength.
    let mut wl3 = wl;
    wl3[3] = 2600.0;
    let gs3 = geoms(&wl3);
    let mut o3 = vec![0.0; 2 * gs3.len()];
    let e = ProspectD.eval(&p, &gs3, &mut o3).unwrap_err();
    assert!(e.to_string().contains("2600"), "{e}");
}

#[test]
fn prospect_model_is_send_sync() {
    fn assert_send_sync<T: Send + Sync>() {}
    assert_send_sync::<ProspectD>();
    assert_send_sync::<ProspectParams>();
    assert_send_sync::<Band>();
    let _: Box<dyn Model> = Box::new(ProspectD);
}

// ----------------------------------------------------------------------------------------------
// Parameters, geometry, errors.
// ----------------------------------------------------------------------------------------------

#[test]
fn prospect_params_specs_and_defaults() {
    let m = ProspectD;
    assert_eq!(m.id(), "prospect_d");
    assert_eq!(
        m.capabilities(),
        Capabilities {
            spectral: true,
            polarized: false,
            angular: false
        }
    );
    assert_eq!(m.inputs(), &[Input::Wavelength]);
    let outs: Vec<&str> = m.outputs().iter().map(|o| o.name).collect();
    assert_eq!(outs, ["reflectance", "transmittance"]);
    let want = [
        ("n", "N", "–", 1.5, 1.0, 4.0, false),
        ("cab", "Cab", "µg cm⁻²", 40.0, 0.0, 200.0, false),
        ("car", "Car", "µg cm⁻²", 10.0, 0.0, 50.0, false),
        ("anth", "Anth", "µg cm⁻²", 0.0, 0.0, 50.0, false),
        ("cbrown", "Cbrown", "–", 0.0, 0.0, 5.0, false),
        ("cw", "Cw", "g cm⁻²", 0.012, 0.0, 0.1, false),
        ("cm", "Cm", "g cm⁻²", 0.009, 0.0, 0.1, false),
        ("alpha_deg", "α", "deg", 40.0, 0.0, 90.0, true),
    ];
    assert_eq!(m.params().len(), want.len());
    for (s, w) in m.params().iter().zip(want) {
        assert_eq!(
            (s.name, s.symbol, s.unit, s.default, s.min, s.max),
            (w.0, w.1, w.2, w.3, w.4, w.5)
        );
        assert_eq!((s.min_open, s.max_open, s.per_band), (w.6, false, false));
    }
    let d: Vec<f64> = m.params().iter().map(|s| s.default).collect();
    assert_eq!(ProspectParams::default().to_array().to_vec(), d);
    assert!(m.check_params(&d).is_ok());
    let p = ProspectParams::from_slice(&d).unwrap();
    assert_eq!(p, ProspectParams::default());
    assert!(matches!(
        ProspectParams::from_slice(&d[..7]),
        Err(ModelError::Shape(_))
    ));
}

fn param_error(p: &[f64]) -> (String, f64, String) {
    match ProspectD.check_params(p) {
        Err(ModelError::Parameter {
            model,
            name,
            value,
            reason,
        }) => {
            assert_eq!(model, "prospect_d");
            (name, value, reason)
        }
        other => panic!("expected a parameter error, got {other:?}"),
    }
}

#[test]
fn prospect_unit_hint_for_cw_and_cm() {
    let p = ProspectParams {
        cw: 10.0,
        ..Default::default()
    };
    let (name, value, reason) = param_error(&p.to_array());
    assert_eq!((name.as_str(), value), ("cw", 10.0));
    assert!(
        reason.contains(
            "EWT is in g cm⁻² (0.012 g cm⁻² = 120 µm of water); did you give mg cm⁻² or µm?"
        ),
        "{reason}"
    );
    assert!(reason.contains("[0, 0.1] g cm⁻²"), "{reason}");
    assert_eq!(p.validate(), ProspectD.check_params(&p.to_array()));
    let p = ProspectParams {
        cm: 9.0,
        ..Default::default()
    };
    let (name, _, reason) = param_error(&p.to_array());
    assert_eq!(name, "cm");
    assert!(
        reason.contains("LMA is in g cm⁻²") && reason.contains("did you give mg cm⁻² or g m⁻²?")
    );
    // A negative value is not a unit slip: plain range message.
    let p = ProspectParams {
        cw: -0.01,
        ..Default::default()
    };
    let (_, _, reason) = param_error(&p.to_array());
    assert!(!reason.contains("did you give"), "{reason}");
    // spectrum() reports the same error.
    let p = ProspectParams {
        cw: 10.0,
        ..Default::default()
    };
    let (mut r, mut t) = (vec![0.0; N_BANDS], vec![0.0; N_BANDS]);
    let e = spectrum(&p, &mut r, &mut t).unwrap_err();
    assert!(e.to_string().contains("did you give mg cm⁻² or µm?"), "{e}");
}

#[test]
fn prospect_rejects_out_of_range_params() {
    let d = ProspectParams::default().to_array();
    for (j, bad) in [
        (0usize, 0.5),
        (0, 4.5),
        (1, -1.0),
        (1, 201.0),
        (3, f64::NAN),
        (4, 6.0),
        (7, 0.0),
        (7, 90.5),
        (7, -3.0),
    ] {
        let mut p = d;
        p[j] = bad;
        let (name, _, reason) = param_error(&p);
        assert_eq!(name, PARAMS[j].name);
        assert!(reason.contains(&PARAMS[j].range_text()), "{reason}");
    }
    let mut p = d;
    p[7] = 90.0;
    assert!(ProspectD.check_params(&p).is_ok());
    p[7] = 1e-6;
    assert!(ProspectD.check_params(&p).is_ok());
    assert!(matches!(
        ProspectD.check_params(&d[..3]),
        Err(ModelError::Shape(_))
    ));
}

#[test]
fn prospect_wavelength_outside_table_is_geometry_error() {
    let p = ProspectParams::default().to_array();
    for w in [399.999, 2500.001, 0.0, -5.0, f64::NAN, f64::INFINITY] {
        let g = Geometry {
            wavelength_nm: w,
            ..Default::default()
        };
        for e in [
            ProspectD.check_geometry(&g).unwrap_err(),
            ProspectD.eval(&p, &[g], &mut [0.0; 2]).unwrap_err(),
            band(w).unwrap_err(),
        ] {
            match e {
                ModelError::Geometry {
                    model,
                    field,
                    reason,
                    ..
                } => {
                    assert_eq!((model, field), ("prospect_d", "wavelength_nm"));
                    assert!(reason.contains("[400, 2500] nm"), "{reason}");
                }
                other => panic!("expected a geometry error, got {other:?}"),
            }
        }
    }
    for w in [400.0, 2500.0, 1234.5] {
        assert!(ProspectD
            .check_geometry(&Geometry {
                wavelength_nm: w,
                ..Default::default()
            })
            .is_ok());
    }
    // Shape errors.
    assert!(matches!(
        ProspectD.eval(&p, &geoms(&[500.0]), &mut [0.0; 3]),
        Err(ModelError::Shape(_))
    ));
    let (mut r, mut t) = (vec![0.0; N_BANDS - 1], vec![0.0; N_BANDS]);
    assert!(matches!(
        spectrum(&ProspectParams::default(), &mut r, &mut t),
        Err(ModelError::Shape(_))
    ));
}

#[test]
fn prospect_interpolates_non_integer_wavelengths() {
    let tb = &table::table().unwrap().bands;
    // Integer wavelengths are table rows exactly, including both ends.
    for (w, i) in [(400.0, 0usize), (550.0, 150), (2500.0, 2100)] {
        assert_eq!(band(w).unwrap(), tb[i]);
    }
    // Non-integer: nr and the k's interpolated linearly, tav from the interpolated nr.
    let (lo, hi) = (tb[150], tb[151]);
    let b = band(550.25).unwrap();
    assert!((b.nr - (0.75 * lo.nr + 0.25 * hi.nr)).abs() < 1e-15);
    for j in 0..6 {
        assert!((b.k[j] - (0.75 * lo.k[j] + 0.25 * hi.k[j])).abs() <= 1e-15 * lo.k[j].max(hi.k[j]));
    }
    assert_eq!(b.t12, tav(FRAC_PI_2, b.nr));
    // The leaf at 550.25 nm lies near the interpolation of its neighbours.
    let p = ProspectParams::default().to_array();
    let (r0, t0) = eval_at(&p, 550.0);
    let (r1, t1) = eval_at(&p, 551.0);
    let (r, t) = eval_at(&p, 550.25);
    assert!((r - (0.75 * r0 + 0.25 * r1)).abs() < 0.05 * (r1 - r0).abs() + 1e-12);
    assert!((t - (0.75 * t0 + 0.25 * t1)).abs() < 0.05 * (t1 - t0).abs() + 1e-12);
}

// ----------------------------------------------------------------------------------------------
// Golden values from prosail 2.0.5 (validation/reference/prospect/make_prospect_golden.py).
// ----------------------------------------------------------------------------------------------

const GOLDEN_PARAMS: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../validation/reference/prospect/prospect_golden_params.csv"
));
const GOLDEN_SPECTRA: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../validation/reference/prospect/prospect_golden.csv"
));

fn csv_rows(text: &str) -> Vec<Vec<f64>> {
    let mut lines = text.lines();
    let first = lines.next().unwrap_or_default();
    assert!(
        first.starts_with("# generated by validation/reference/prospect/make_prospect_golden.py")
    );
    lines.next(); // column names
    lines
        .filter(|l| !l.trim().is_empty())
        .map(|l| {
            l.split(',')
                .map(|x| x.trim().parse::<f64>().unwrap())
                .collect()
        })
        .collect()
}

#[test]
fn prospect_matches_prosail_golden() {
    let params = csv_rows(GOLDEN_PARAMS);
    let spectra = csv_rows(GOLDEN_SPECTRA);
    assert!(params.len() >= 20);
    assert_eq!(spectra.len(), params.len() * N_BANDS);
    let mut report = String::new();
    let (mut worst_strict, mut worst_weak) = (0.0f64, 0.0f64);
    for row in &params {
        let set = row[0] as usize;
        let p: [f64; 8] = std::array::from_fn(|j| row[j + 1]);
        let (r, t) = spectrum_of(&p);
        let rows = &spectra[set * N_BANDS..(set + 1) * N_BANDS];
        let mut worst = (0.0f64, 0usize);
        for (i, g) in rows.iter().enumerate() {
            assert_eq!((g[0] as usize, g[1]), (set, wavelengths()[i]));
            let d = (r[i] - g[2]).abs().max((t[i] - g[3]).abs());
            if d > worst.0 {
                worst = (d, i);
            }
        }
        // Where Cw = Cm = 0, K is tiny or 0 in the near infrared: prosail's direct Stokes form
        // loses ≈ 1e−16/√ε there (and takes r + t ≥ 1 as lossless), so only 1e−8 is asked.
        let weak = p[5] == 0.0 && p[6] == 0.0;
        let tol = if weak { 1e-8 } else { 1e-12 };
        if weak {
            worst_weak = worst_weak.max(worst.0);
        } else {
            worst_strict = worst_strict.max(worst.0);
        }
        report += &format!(
            "set {set:2} {p:?}: max |Δ| = {:.2e} at {} nm\n",
            worst.0,
            wavelengths()[worst.1]
        );
        assert!(
            worst.0 <= tol,
            "set {set}: max deviation {:e} > {tol:e}\n{report}",
            worst.0
        );
    }
    eprintln!("{report}max |Δ| vs prosail: {worst_strict:.2e} (Cw or Cm > 0), {worst_weak:.2e} (Cw = Cm = 0)");
}

const EXACT_SPECTRA: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../validation/reference/prospect/prospect_exact.csv"
));

#[test]
fn prospect_matches_exact_reference() {
    // The same formulas in 50-digit arithmetic (every 25 nm, all golden sets): this measures our
    // rounding error alone, and shows that the larger deviations from prosail are prosail's.
    let params = csv_rows(GOLDEN_PARAMS);
    let exact = csv_rows(EXACT_SPECTRA);
    let golden = csv_rows(GOLDEN_SPECTRA);
    let (mut ours, mut theirs) = (0.0f64, 0.0f64);
    let mut at = (0usize, 0.0f64);
    let mut n_rows = 0;
    for row in &exact {
        let (set, w) = (row[0] as usize, row[1]);
        let pr = &params[set];
        assert_eq!(pr[0] as usize, set);
        let p: [f64; 8] = std::array::from_fn(|j| pr[j + 1]);
        let (r, t) = eval_at(&p, w);
        let d = (r - row[2]).abs().max((t - row[3]).abs());
        if d > ours {
            (ours, at) = (d, (set, w));
        }
        assert!(
            d < 1e-14,
            "set {set}, {w} nm: ({r}, {t}) vs exact ({}, {})",
            row[2],
            row[3]
        );
        let g = &golden[set * N_BANDS + (w - WAVELENGTH_MIN_NM) as usize];
        assert_eq!(g[1], w);
        theirs = theirs.max((g[2] - row[2]).abs().max((g[3] - row[3]).abs()));
        n_rows += 1;
    }
    assert_eq!(n_rows, params.len() * 85);
    eprintln!(
        "max |Δ| vs 50-digit reference: cuticle {ours:.2e} (set {}, {} nm), prosail {theirs:.2e}",
        at.0, at.1
    );
}

#[test]
fn tav_table_matches_integral_definition_to_an_ulp() {
    let mut worst = 0.0f64;
    for &(n, a, want) in TAV_REF {
        let got = tav_table(a * DEG, n);
        let e = ((got - want) / want).abs();
        worst = worst.max(e);
        assert!(
            e < 5e-16,
            "tav_table({a}°, {n}) = {got} vs {want} (rel {e:e})"
        );
    }
    eprintln!("tav_table max relative error vs mpmath: {worst:e}");
    // The quadrature rule itself: Σw = 2 and exact for x^22.
    let gl = gauss_legendre(24);
    let s: f64 = gl.iter().map(|p| p.1).sum();
    assert!((s - 2.0).abs() < 1e-14);
    let m: f64 = gl.iter().map(|p| p.1 * p.0.powi(22)).sum();
    assert!((m - 2.0 / 23.0).abs() < 1e-15);
    for (g, h) in gl.iter().zip(gl.iter().rev()) {
        assert!((g.0 + h.0).abs() < 1e-15 && (g.1 - h.1).abs() < 1e-15);
    }
    // The 8-point constants of `tav_quadrature` are the same rule.
    for (a, b) in GAUSS_LEGENDRE_8.iter().zip(gauss_legendre(8)) {
        assert!((a.0 - b.0).abs() < 2e-16 && (a.1 - b.1).abs() < 2e-16);
    }
}

// ----------------------------------------------------------------------------------------------
// The full-spectrum path with derivatives (`spectrum_grad`).
// ----------------------------------------------------------------------------------------------

/// Parameter sets covering the regimes of the chain: defaults, zero absorption (K = 0 in
/// every band), tiny absorption (the series pile), strong absorption (K ≥ 1/4 for τ), the
/// range ends, α ≠ 40°, and seeded random points.
fn grad_sets(seed: u64) -> Vec<[f64; 8]> {
    let mut g = Lcg(seed);
    let mut sets = vec![
        ProspectParams::default().to_array(),
        with_contents(2.2, ZERO_CONTENTS, 40.0),
        [2.4, 1e-9, 0.0, 0.0, 0.0, 0.0, 0.0, 40.0],
        [1.2, 5.0, 1.0, 0.0, 0.0, 0.002, 0.001, 40.0],
        [4.0, 200.0, 50.0, 50.0, 5.0, 0.1, 0.1, 40.0],
        [1.0, 40.0, 10.0, 0.1, 0.0, 0.01, 0.01, 40.0],
        [1.5, 40.0, 10.0, 0.0, 0.0, 0.012, 0.009, 90.0],
        [1.8, 60.0, 12.0, 1.0, 0.3, 0.015, 0.006, 23.0],
    ];
    for _ in 0..4 {
        sets.push(g.params(0.02, (1.0, 90.0)));
    }
    sets
}

fn grad_of(p: &[f64; 8]) -> SpectrumGrad {
    let mut sg = SpectrumGrad::new();
    spectrum_grad(&ProspectParams::from_slice(p).unwrap(), &mut sg).unwrap();
    sg
}

#[test]
fn spectrum_grad_values_equal_spectrum_bit_for_bit() {
    for p in grad_sets(0x5eed_0101) {
        let sg = grad_of(&p);
        let (r, t) = spectrum_of(&p);
        for j in 0..N_BANDS {
            assert_eq!((sg.r[j], sg.t[j]), (r[j], t[j]), "band {j}, p = {p:?}");
        }
        let inv_n = p[0].recip();
        let b = wavelengths();
        for (j, &w) in b.iter().enumerate().step_by(97) {
            let k = absorption(
                &band(w).unwrap(),
                inv_n,
                [p[1], p[2], p[3], p[4], p[5], p[6]],
            );
            assert_eq!(sg.k[j], k, "K at band {j}");
        }
    }
}

#[test]
fn spectrum_grad_matches_dual_pass_every_band() {
    // Exact reference: one forward-mode pass per parameter through `leaf_rt` (libm ln/exp,
    // the E_n of `layer_transmission`), every band.
    let mut worst: f64 = 0.0;
    let consts: Vec<Band> = wavelengths().iter().map(|&w| band(w).unwrap()).collect();
    for p in grad_sets(0x5eed_0102) {
        let sg = grad_of(&p);
        for (i, spec) in PARAMS.iter().enumerate().take(7) {
            let pd: Vec<Dual> = p
                .iter()
                .enumerate()
                .map(|(l, &v)| if l == i { Dual::var(v) } else { Dual::cst(v) })
                .collect();
            for (j, b) in consts.iter().enumerate() {
                let (rd, td) = leaf_rt(b, &pd);
                let (dr, dt) = sg.d_param(j, i).unwrap();
                for (a, e) in [(dr, rd.eps), (dt, td.eps)] {
                    assert!(
                        a.is_finite(),
                        "non-finite ∂/∂{} at band {j}, p = {p:?}",
                        spec.name
                    );
                    // Relative to the larger of |e| and the scale of that parameter's
                    // derivatives (1/range), so zero derivatives do not divide by zero.
                    let scale = e.abs().max(1e-6 / (spec.max - spec.min));
                    worst = worst.max((a - e).abs() / scale);
                }
            }
        }
    }
    assert!(
        worst < 1e-10,
        "spectrum_grad vs dual pass: worst relative deviation {worst:e}"
    );
}

#[test]
fn spectrum_grad_matches_central_differences() {
    // Central differences of `spectrum` itself, step h = 1e-6 of each range, at points kept
    // 2 % inside the ranges; every 5th band. Error of the difference ~h²f''' + ε/h ≈ 1e-9.
    let mut worst: f64 = 0.0;
    for p in grad_sets(0x5eed_0103).into_iter().skip(8) {
        let sg = grad_of(&p);
        for i in 0..7 {
            let h = 1e-6 * (PARAMS[i].max - PARAMS[i].min);
            let (mut pp, mut pm) = (p, p);
            pp[i] += h;
            pm[i] -= h;
            let ((rp, tp), (rm, tm)) = (spectrum_of(&pp), spectrum_of(&pm));
            for j in (0..N_BANDS).step_by(5) {
                let (dr, dt) = sg.d_param(j, i).unwrap();
                let fr = (rp[j] - rm[j]) / (2.0 * h);
                let ft = (tp[j] - tm[j]) / (2.0 * h);
                let scale = 1.0 / (PARAMS[i].max - PARAMS[i].min);
                worst = worst
                    .max((dr - fr).abs() / scale)
                    .max((dt - ft).abs() / scale);
            }
        }
    }
    assert!(
        worst < 1e-6,
        "spectrum_grad vs central differences: worst {worst:e}"
    );
}

#[test]
fn spectrum_grad_rejects_bad_buffers_and_params() {
    let mut sg = SpectrumGrad::new();
    sg.dt_dm.pop();
    assert!(matches!(
        spectrum_grad(&ProspectParams::default(), &mut sg),
        Err(ModelError::Shape(_))
    ));
    let mut sg = SpectrumGrad::new();
    let bad = ProspectParams {
        cw: 10.0,
        ..ProspectParams::default()
    };
    assert!(matches!(
        spectrum_grad(&bad, &mut sg),
        Err(ModelError::Parameter { .. })
    ));
    assert_eq!(sg.d_param(0, 7), None);
    assert_eq!(sg.d_param(N_BANDS, 0), None);
}
