use super::*;

fn reg() -> Registry {
    Registry::builtin().unwrap()
}

const BANDS: [f64; 3] = [460.0, 550.0, 660.0];
const K_L: [f64; 3] = [0.06, 0.12, 0.08];

fn angles() -> Vec<f64> {
    (0..9).map(|i| 8.0 + 7.0 * i as f64).collect()
}

/// A rough leaf (σs = 70 nm), diffuse light through the cuticle, constant n_w, optional film.
fn leaf(thickness_nm: f64, seed: u64) -> Dataset {
    simulate_mirror(
        &reg(),
        &MirrorSim {
            model: "leaf_mirror",
            truth: &[
                ("sigma_nm", 70.0),
                ("n_w", 1.5),
                ("thickness_nm", thickness_nm),
            ],
            k_l: &K_L,
            angles_deg: &angles(),
            bands_nm: &BANDS,
            noise_rel: 0.02,
            seed,
        },
    )
    .unwrap()
}

#[test]
fn folds_partition_geometries_seeded() {
    let ds = leaf(0.0, 1);
    let (fold, k, n_geo) = fold_assignment(&ds, 0, 7);
    assert_eq!(n_geo, 9);
    assert_eq!(k, 9, "auto folds: leave one geometry out");
    let mut per_fold = vec![std::collections::BTreeSet::new(); k];
    for i in 0..ds.len() {
        per_fold[fold[i]].insert((ds.theta_i_deg()[i] * 1e6) as i64);
    }
    assert!(per_fold.iter().all(|s| s.len() == 1), "one θi per fold");
    let (f2, k2, _) = fold_assignment(&ds, 4, 7);
    assert_eq!(k2, 4);
    assert_eq!(f2, fold_assignment(&ds, 4, 7).0, "same seed, same folds");
    assert_ne!(
        f2,
        fold_assignment(&ds, 4, 8).0,
        "another seed, other folds"
    );
    // Rows of one geometry share a fold.
    for i in 0..ds.len() {
        for j in 0..ds.len() {
            if ds.theta_i_deg()[i] == ds.theta_i_deg()[j] {
                assert_eq!(f2[i], f2[j]);
            }
        }
    }
}

#[test]
fn compare_mirror_model_on_brf_rows_is_an_error_naming_the_field() {
    let mut ds = Dataset::new(crate::data::Quantity::Brf);
    for (t, r) in [(30.0, 30.0), (30.0, 10.0)] {
        ds.push(crate::data::Row {
            leaf_id: "x",
            theta_i_deg: t,
            theta_r_deg: r,
            phi_deg: 180.0,
            wavelength_nm: 550.0,
            channel: crate::data::Channel::S,
            value: 0.1,
            sigma: 0.01,
            mode: None,
        })
        .unwrap();
    }
    let e = compare(
        &reg(),
        &ds,
        &[Candidate::of("leaf_mirror")],
        &CompareSettings {
            evidence: None,
            ..Default::default()
        },
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("theta_r_deg = 10") && e.contains("leaf_brf_ct"),
        "{e}"
    );
    let e = compare(
        &reg(),
        &ds,
        &[Candidate::of("leaf_mirorr")],
        &CompareSettings::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("leaf_mirorr") && e.contains("leaf_mirror"),
        "{e}"
    );
}

#[test]
fn compare_table_ranks_the_true_model_first_without_evidence() {
    let ds = leaf(0.0, 3);
    let lad = mirror_ladder();
    let mut truth = Candidate::of("leaf_mirror");
    truth.spec.free = vec!["sigma_nm".into(), "n_w".into()];
    truth.spec.per_band = vec!["k_l".into()];
    truth.spec.bounds = vec![("sigma_nm".into(), 0.0, 500.0), ("n_w".into(), 1.3, 2.0)];
    truth.label = "truth".into();
    let c = compare(
        &reg(),
        &ds,
        &[lad.base.clone(), truth],
        &CompareSettings {
            evidence: None,
            ..Default::default()
        },
    )
    .unwrap();
    let (b, t) = (&c.rows[0], &c.rows[1]);
    assert_eq!(t.k, 2 + 3);
    assert_eq!(b.k, 1 + 3);
    assert!(t.converged);
    let red = t.reduced_chi2.unwrap();
    assert!((red - 1.0).abs() < 0.4, "χ²/dof of the truth {red}");
    assert_eq!(c.verdict.by_bic.as_deref(), Some("truth"));
    assert_eq!(c.verdict.by_cv.as_deref(), Some("truth"));
    assert_eq!(t.delta_bic, Some(0.0));
    assert!(b.delta_bic.unwrap() > 10.0);
    let cv = t.cv.as_ref().unwrap();
    assert!(cv.mse > 0.5 && cv.mse < 2.0, "held-out {}", cv.mse);
    assert!(b.cv.as_ref().unwrap().mse > cv.mse);
    // AICc ≥ AIC, BIC = χ² + k ln n.
    assert!(t.aicc.unwrap() > t.aic);
    assert!((t.bic - (t.chi2 + 5.0 * (t.n_obs as f64).ln())).abs() < 1e-9);
    assert!(c.text().contains("verdict:"));
    assert_eq!(c.csv().lines().count(), 3);
}

fn accepted(s: &Selection) -> Vec<&str> {
    s.steps
        .iter()
        .filter(|st| st.accepted)
        .map(|st| st.rung.as_str())
        .collect()
}

#[test]
fn select_adds_roughness_and_diffuse_polarization_but_no_film_or_dispersion_when_truth_lacks_them()
{
    let ds = leaf(0.0, 11);
    let s = select(&reg(), &ds, &mirror_ladder(), &SelectSettings::default()).unwrap();
    eprintln!("{}", s.text());
    let acc = accepted(&s);
    assert!(acc.contains(&"+ roughness σs"), "{acc:?}");
    assert!(acc.contains(&"+ diffuse polarization"), "{acc:?}");
    assert!(!acc.contains(&"+ wax film d"), "{acc:?}");
    assert!(!acc.contains(&"+ λ-dependent n_w"), "{acc:?}");
    assert_eq!(s.chosen_model, "leaf_mirror");
    // Every accepted step is backed by its numbers.
    for st in s.steps.iter().filter(|st| st.accepted) {
        let (d, u) = st.delta_log_z.unwrap();
        assert!(
            d > std::f64::consts::LN_10 && d > 2.0 * u,
            "{}: {d} ± {u}",
            st.rung
        );
    }
    // The evidence estimators agree on the chosen model.
    let last = s
        .steps
        .iter()
        .rev()
        .find(|st| st.accepted)
        .and_then(|st| st.rows[0].evidence.clone())
        .unwrap();
    let tol = 4.0 * (last.uncertainty.powi(2) + last.uncertainty_ti.powi(2)).sqrt();
    assert!(
        (last.log_z - last.log_z_ti).abs() < tol.max(1.0),
        "{last:?}"
    );
}

#[test]
fn select_adds_the_wax_film_when_truth_has_one() {
    let ds = leaf(800.0, 12);
    let s = select(&reg(), &ds, &mirror_ladder(), &SelectSettings::default()).unwrap();
    eprintln!("{}", s.text());
    let acc = accepted(&s);
    assert!(acc.contains(&"+ roughness σs"), "{acc:?}");
    assert!(acc.contains(&"+ wax film d"), "{acc:?}");
    assert!(!acc.contains(&"+ λ-dependent n_w"), "{acc:?}");
    let film = s.steps.iter().find(|st| st.rung == "+ wax film d").unwrap();
    let d = film.rows[0]
        .params
        .iter()
        .find(|p| p.0 == "thickness_nm")
        .map(|p| p.1)
        .unwrap();
    assert!((d - 800.0).abs() < 40.0, "fitted thickness {d}");
}

#[test]
fn select_without_evidence_uses_held_out_error() {
    let ds = leaf(0.0, 13);
    let s = select(
        &reg(),
        &ds,
        &mirror_ladder(),
        &SelectSettings {
            compare: CompareSettings {
                evidence: None,
                ..Default::default()
            },
            rule: SelectRule::HeldOut,
            ..Default::default()
        },
    )
    .unwrap();
    eprintln!("{}", s.text());
    let acc = accepted(&s);
    assert!(acc.contains(&"+ roughness σs"), "{acc:?}");
    assert!(!acc.contains(&"+ wax film d"), "{acc:?}");
    assert!(!acc.contains(&"+ λ-dependent n_w"), "{acc:?}");
    assert!(s.csv().lines().count() == 1 + s.steps.len());
}
