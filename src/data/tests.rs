use super::*;
use std::f64::consts::PI;

const HEAD: &str =
    "leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma";

fn csv(rows: &[&str]) -> String {
    let mut s = String::from(HEAD);
    for r in rows {
        s.push('\n');
        s.push_str(r);
    }
    s.push('\n');
    s
}

fn err(text: &str) -> DatasetError {
    Dataset::from_csv_str(text, "t.csv").unwrap_err()
}

fn assert_err(text: &str, kind: ErrorKind, line: usize, column: usize) -> String {
    let e = err(text);
    assert_eq!(e.kind(), Some(kind), "{e}");
    let loc = e.location().unwrap();
    assert_eq!(
        (loc.line(), loc.column()),
        (Some(line), Some(column)),
        "{e}"
    );
    let s = e.to_string();
    assert!(s.starts_with(&format!("t.csv:{line}:{column}: ")), "{s}");
    s
}

fn tmpdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("cuticle-data-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn sample() -> Dataset {
    let mut d = Dataset::new(Quantity::Brf);
    let mut k = 0.0;
    for (leaf, mode) in [("coffee-1", Some(Mode::Brf)), ("pothos 2", None)] {
        for ch in [Channel::Total, Channel::StokesQ, Channel::Pol] {
            for phi in [10.0, 180.0, 350.0] {
                k += 1.0;
                d.push(Row {
                    leaf_id: leaf,
                    theta_i_deg: 48.0,
                    theta_r_deg: 36.0,
                    phi_deg: phi,
                    wavelength_nm: 550.0 + k,
                    channel: ch,
                    value: 0.1 / k - 0.01,
                    sigma: 1e-7 * k,
                    mode,
                })
                .unwrap();
            }
        }
    }
    d
}

#[test]
fn dataset_csv_roundtrip_is_exact() {
    let d = sample();
    let text = d.to_csv_string();
    assert!(text.starts_with(&format!("{HEAD},mode\n")), "{text}");
    let back = Dataset::from_csv_str(&text, "x.csv").unwrap();
    assert_eq!(back, d);
    for i in 0..d.len() {
        assert_eq!(back.value()[i].to_bits(), d.value()[i].to_bits());
        assert_eq!(back.sigma()[i].to_bits(), d.sigma()[i].to_bits());
    }
    // Without any mode, no mode column.
    let nm = d.filter(|r| r.mode.is_none());
    assert!(!nm.to_csv_string().contains("mode"));
    assert_eq!(
        Dataset::from_csv_str(&nm.to_csv_string(), "y.csv").unwrap(),
        nm
    );
}

#[test]
fn dataset_folder_roundtrip_with_manifest() {
    let dir = tmpdir("folder");
    let mut d = sample();
    let mut m = Manifest::minimal();
    m.species = Some("Coffea canephora".into());
    m.instrument = Some(Instrument {
        name: "LCTF goniometer".into(),
        camera: Some("656 x 494".into()),
        polarizer: None,
        light: Some("halogen 50 W".into()),
        goniometer: None,
    });
    m.provenance = Some(Provenance {
        source: "test".into(),
        software: Some("cuticle".into()),
        raw: None,
        device: Some("sim".into()),
        plan: None,
        license: None,
        notes: vec!["a = b".into(), "quote \" and newline\n".into()],
    });
    d.set_manifest(Some(m));
    d.save(&dir).unwrap();
    let back = Dataset::load(&dir).unwrap();
    assert_eq!(back, d);
    // No temporary files left behind.
    let names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
    // A plain CSV loads without a manifest.
    let f = dir.join("plain.csv");
    d.write_csv(&f).unwrap();
    let plain = Dataset::load(&f).unwrap();
    assert!(plain.manifest().is_none());
    assert_eq!(plain.len(), d.len());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn dataset_folder_missing_manifest_is_an_error() {
    let dir = tmpdir("nomanifest");
    sample().write_csv(&dir.join(DATA_CSV)).unwrap();
    let e = Dataset::load(&dir).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::MissingFile), "{e}");
    assert!(e.to_string().contains("manifest.toml"), "{e}");
    std::fs::remove_file(dir.join(DATA_CSV)).unwrap();
    let e = Dataset::load(&dir).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::MissingFile), "{e}");
    let e = Dataset::load(&dir.join("x.xlsx")).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::UnknownFormat), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn dataset_phi_normalized_to_0_360() {
    let d = Dataset::from_csv_str(
        &csv(&[
            "a,0,10,-10,550,total,brf,0.1,0.01",
            "a,0,10,720,550,total,brf,0.1,0.01",
            "a,0,10,359.5,550,total,brf,0.1,0.01",
            "a,0,10,-0,550,s,brf,0.1,0.01",
            "a,0,10,-1e-20,550,p,brf,0.1,0.01",
        ]),
        "t.csv",
    )
    .unwrap();
    assert_eq!(d.phi_deg(), &[350.0, 0.0, 359.5, 0.0, 0.0]);
    assert!(d.phi_deg().iter().all(|p| p.is_sign_positive()));
}

#[test]
fn dataset_error_unknown_column() {
    let t = format!("{HEAD},extra\na,0,0,0,550,total,brf,0.1,0.01,1\n");
    let s = assert_err(&t, ErrorKind::UnknownColumn, 1, 10);
    assert!(s.contains("`extra`"), "{s}");
}

#[test]
fn dataset_error_missing_and_duplicate_column() {
    let t = "leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value\na,0,0,0,550,total,brf,0.1\n";
    let s = assert_err(t, ErrorKind::MissingColumn, 1, 9);
    assert!(s.contains("`sigma`"), "{s}");
    let t = format!("{HEAD},value\n");
    assert_err(&t, ErrorKind::DuplicateColumn, 1, 10);
}

#[test]
fn dataset_error_field_count_quotes_and_empty() {
    assert_err(
        &csv(&["a,0,0,0,550,total,brf,0.1"]),
        ErrorKind::FieldCount,
        2,
        9,
    );
    assert_err(
        &csv(&["\"a\",0,0,0,550,total,brf,0.1,0.01"]),
        ErrorKind::Syntax,
        2,
        1,
    );
    assert_err(&csv(&[]), ErrorKind::Empty, 1, 1);
    assert_err("# only a comment\n", ErrorKind::Empty, 1, 1);
}

#[test]
fn dataset_error_not_a_number_and_nan() {
    let s = assert_err(
        &csv(&["a,0,0,0,550,total,brf,x,0.01"]),
        ErrorKind::NotANumber,
        2,
        8,
    );
    assert!(s.contains("`value`"), "{s}");
    let s = assert_err(
        &csv(&["a,0,0,0,550,total,brf,NaN,0.01"]),
        ErrorKind::NotFinite,
        2,
        8,
    );
    assert!(s.contains("not finite"), "{s}");
    assert_err(
        &csv(&["a,0,0,inf,550,total,brf,0.1,0.01"]),
        ErrorKind::NotFinite,
        2,
        4,
    );
    assert_err(
        &csv(&["a,0,0,0,550,total,brf,0.1,nan"]),
        ErrorKind::NotFinite,
        2,
        9,
    );
}

#[test]
fn dataset_error_zenith_out_of_range() {
    let s = assert_err(
        &csv(&[
            "a,0,0,0,550,total,brf,0.1,0.01",
            "a,90.5,0,0,550,total,brf,0.1,0.01",
        ]),
        ErrorKind::ZenithOutOfRange,
        3,
        2,
    );
    assert!(s.contains("[0, 90]"), "{s}");
    assert_err(
        &csv(&["a,10,-5,0,550,total,brf,0.1,0.01"]),
        ErrorKind::ZenithOutOfRange,
        2,
        3,
    );
    // The edges are allowed.
    Dataset::from_csv_str(&csv(&["a,0,90,0,550,total,brf,0.1,0.01"]), "t.csv").unwrap();
}

#[test]
fn dataset_error_sigma_not_positive() {
    assert_err(
        &csv(&["a,0,0,0,550,total,brf,0.1,-0.01"]),
        ErrorKind::BadSigma,
        2,
        9,
    );
    let s = assert_err(
        &csv(&["a,0,0,0,550,total,brf,0.1,0"]),
        ErrorKind::BadSigma,
        2,
        9,
    );
    assert!(s.contains("> 0"), "{s}");
}

#[test]
fn dataset_error_bad_wavelength_leaf_channel_mode_quantity() {
    assert_err(
        &csv(&["a,0,0,0,0,total,brf,0.1,0.01"]),
        ErrorKind::BadWavelength,
        2,
        5,
    );
    assert_err(
        &csv(&[",0,0,0,550,total,brf,0.1,0.01"]),
        ErrorKind::BadLeafId,
        2,
        1,
    );
    let s = assert_err(
        &csv(&["a,0,0,0,550,Total,brf,0.1,0.01"]),
        ErrorKind::UnknownChannel,
        2,
        6,
    );
    assert!(s.contains("stokes_q"), "{s}");
    assert_err(
        &csv(&["a,0,0,0,550,total,reflectance,0.1,0.01"]),
        ErrorKind::UnknownQuantity,
        2,
        7,
    );
    let t = format!("{HEAD},mode\na,0,0,0,550,total,brf,0.1,0.01,specular\n");
    assert_err(&t, ErrorKind::UnknownMode, 2, 10);
    // Empty mode cell = unspecified; columns may come in any order.
    let t =
        "mode,sigma,value,quantity,channel,wavelength_nm,phi_deg,theta_r_deg,theta_i_deg,leaf_id\n\
             ,0.01,0.1,brf,total,550,0,0,0,a\nmirror,0.01,0.1,brf,s,550,180,20,20,a\n";
    let d = Dataset::from_csv_str(t, "t.csv").unwrap();
    assert_eq!(d.mode(), &[None, Some(Mode::Mirror)]);
    assert_eq!(d.theta_i_deg(), &[0.0, 20.0]);
    // Pushing an unwritable id fails too.
    let mut d = Dataset::new(Quantity::Brf);
    let mut r = d0_row();
    r.leaf_id = "a,b";
    let e = d.push(r).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::BadLeafId));
    assert!(e.to_string().starts_with("<memory>:1:1: "), "{e}");
}

fn d0_row() -> Row<'static> {
    Row {
        leaf_id: "a",
        theta_i_deg: 30.0,
        theta_r_deg: 30.0,
        phi_deg: 180.0,
        wavelength_nm: 550.0,
        channel: Channel::Total,
        value: 0.1,
        sigma: 0.01,
        mode: None,
    }
}

#[test]
fn dataset_error_duplicate_rows() {
    let s = assert_err(
        &csv(&[
            "a,30,30,180,550,total,brf,0.1,0.01",
            "a,30,30,180,550,s,brf,0.1,0.01",
            "# comment",
            "a,30,30,-180,550,total,brf,0.2,0.01",
        ]),
        ErrorKind::DuplicateRow,
        5,
        1,
    );
    assert!(s.contains("already on line 2"), "{s}");
    // Different leaf or mode is not a duplicate.
    let t = format!(
        "{HEAD},mode\na,30,30,180,550,total,brf,0.1,0.01,mirror\na,30,30,180,550,total,brf,0.1,0.01,brf\n\
         b,30,30,180,550,total,brf,0.1,0.01,brf\n"
    );
    assert_eq!(Dataset::from_csv_str(&t, "t.csv").unwrap().len(), 3);
    // save refuses a dataset built in code with duplicates.
    let mut d = Dataset::new(Quantity::Brf);
    d.push(d0_row()).unwrap();
    d.push(d0_row()).unwrap();
    let e = d.validate().unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::DuplicateRow));
    assert!(e.to_string().starts_with("<memory>:2:1: "), "{e}");
}

#[test]
fn dataset_error_mixed_brf_brdf() {
    let s = assert_err(
        &csv(&[
            "a,30,30,180,550,total,brf,0.1,0.01",
            "a,30,30,180,560,total,brdf,0.03,0.003",
        ]),
        ErrorKind::MixedQuantity,
        3,
        7,
    );
    assert!(s.contains("π"), "{s}");
}

#[test]
fn dataset_error_wavelength_outside_model_table() {
    let d = Dataset::from_csv_str(
        &csv(&[
            "a,30,30,180,450,total,brf,0.1,0.01",
            "a,30,30,180,2600,total,brf,0.1,0.01",
        ]),
        "t.csv",
    )
    .unwrap();
    let e = d.check_wavelengths(400.0..=2500.0).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::WavelengthOutOfRange));
    assert!(
        e.to_string().starts_with("t.csv:3:5: wavelength_nm = 2600"),
        "{e}"
    );
    d.check_wavelengths(400.0..=2600.0).unwrap();
    // A filtered dataset keeps file locations.
    let f = d.filter(|r| r.wavelength_nm > 500.0);
    let e = f.check_wavelengths(400.0..=2500.0).unwrap_err();
    assert!(e.to_string().starts_with("t.csv:3:5: "), "{e}");
}

#[test]
fn manifest_unknown_key_is_located() {
    let t = "azimuth_convention = \"relative_backscatter_zero\"\n[units]\nangle = \"deg\"\nwavelength = \"nm\"\ncolour = \"red\"\n";
    let e = Manifest::parse(t, "m.toml").unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::UnknownManifestKey), "{e}");
    assert_eq!(e.location().unwrap().line(), Some(5), "{e}");
    assert!(e.to_string().starts_with("m.toml:5:1: "), "{e}");
    assert!(e.to_string().contains("colour"), "{e}");
    let t = "species = \"x\"\nspecie = \"y\"\nazimuth_convention = \"relative_backscatter_zero\"\n[units]\nangle = \"deg\"\nwavelength = \"nm\"\n";
    let e = Manifest::parse(t, "m.toml").unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::UnknownManifestKey), "{e}");
    assert_eq!(e.location().unwrap().line(), Some(2), "{e}");
}

#[test]
fn manifest_values_are_checked() {
    let base = "azimuth_convention = \"relative_backscatter_zero\"\n[units]\nangle = \"deg\"\nwavelength = \"nm\"\n";
    assert_eq!(
        Manifest::parse(base, "m.toml").unwrap(),
        Manifest::minimal()
    );
    let e = Manifest::parse(&base.replace("\"deg\"", "\"rad\""), "m.toml").unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::ManifestInvalid), "{e}");
    assert_eq!(e.location().unwrap().line(), Some(3), "{e}");
    let e = Manifest::parse(
        &base.replace("relative_backscatter_zero", "absolute"),
        "m.toml",
    )
    .unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::ManifestInvalid), "{e}");
    assert_eq!(e.location().unwrap().line(), Some(1), "{e}");
    let e =
        Manifest::parse("[units]\nangle = \"deg\"\nwavelength = \"nm\"\n", "m.toml").unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::ManifestInvalid), "{e}");
    assert!(e.to_string().contains("azimuth_convention"), "{e}");
    let e = Manifest::parse("species = \n", "m.toml").unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::Syntax), "{e}");
    // A bad manifest fails a folder load, naming the manifest file.
    let dir = tmpdir("badmanifest");
    sample().write_csv(&dir.join(DATA_CSV)).unwrap();
    std::fs::write(
        dir.join(MANIFEST),
        format!("{base}[provenance]\nsource = \"x\"\nwho = 1\n"),
    )
    .unwrap();
    let e = Dataset::load(&dir).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::UnknownManifestKey), "{e}");
    assert!(e.to_string().contains("manifest.toml:7:1: "), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn observations_map_channels_to_outputs() {
    let t = format!(
        "{HEAD},mode\n\
         a,30,30,180,550,total,brf,0.5,0.01,mirror\n\
         a,30,30,180,550,s,brf,0.6,0.02,\n\
         a,30,30,180,550,p,brf,0.4,0.03,mirror\n\
         a,30,30,180,550,stokes_q,brf,-0.1,0.04,mirror\n\
         a,30,30,180,550,stokes_u,brf,0.0,0.05,mirror\n\
         a,30,30,180,550,pol,brf,0.1,0.06,mirror\n\
         a,30,30,180,550,unpol,brf,0.4,0.07,mirror\n"
    );
    let d = Dataset::from_csv_str(&t, "t.csv").unwrap();
    let outs = [
        "brf_s", "brf_p", "brf", "brf_pol", "brf_up", "stokes_q", "stokes_u",
    ];
    let obs = d.to_observations(&outs).unwrap();
    let idx: Vec<usize> = obs.iter().map(|o| o.output).collect();
    assert_eq!(idx, [2, 0, 1, 5, 6, 3, 4]);
    assert_eq!(obs[0].value, 0.5);
    assert_eq!(obs[6].sigma, 0.07);
    let g = obs[0].geom;
    assert!((g.theta_i - 30f64.to_radians()).abs() < 1e-15);
    assert!((g.phi - PI).abs() < 1e-15);
    assert_eq!(g.wavelength_nm, 550.0);
    // A model without brf_s.
    let e = d.to_observations(&["brf", "brf_p"]).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::NoModelOutput));
    assert!(e.to_string().starts_with("t.csv:3:6: channel `s`"), "{e}");
    // alpha channels have no output.
    let d2 =
        Dataset::from_csv_str(&csv(&["a,30,30,180,550,alpha0,brf,0.5,0.01"]), "u.csv").unwrap();
    let e = d2.to_observations(&outs).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::NoModelOutput));
    assert!(e.to_string().starts_with("u.csv:2:6: "), "{e}");
}

#[test]
fn observations_convert_brdf_to_brf_by_pi() {
    let d = Dataset::from_csv_str(
        &csv(&[
            "a,30,30,180,550,total,brdf,0.1,0.01",
            "a,30,30,180,550,s,brdf,0.2,0.02",
        ]),
        "t.csv",
    )
    .unwrap();
    let obs = d.to_observations(&["brf", "brf_s"]).unwrap();
    assert_eq!(obs[0].value, 0.1 * PI);
    assert_eq!(obs[0].sigma, 0.01 * PI);
    assert_eq!(obs[1].value, 0.2 * PI);
    // A model with a BRDF output takes BRDF rows as they are.
    let obs = d.to_observations(&["brdf", "brf", "brf_s"]).unwrap();
    assert_eq!((obs[0].output, obs[0].value), (0, 0.1));
    assert_eq!((obs[1].output, obs[1].value), (2, 0.2 * PI));
    // BRF rows are never converted to BRDF.
    let b = Dataset::from_csv_str(&csv(&["a,30,30,180,550,total,brf,0.1,0.01"]), "t.csv").unwrap();
    let e = b.to_observations(&["brdf"]).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::NoModelOutput));
}

#[test]
fn observations_refuse_dhrf_and_transmission_rows() {
    for m in ["dhrf", "transmission"] {
        let t = format!("{HEAD},mode\na,30,0,0,550,total,brf,0.1,0.01,{m}\n");
        let d = Dataset::from_csv_str(&t, "t.csv").unwrap();
        let e = d.to_observations(&["brf"]).unwrap_err();
        assert_eq!(e.kind(), Some(ErrorKind::NotFittable));
        assert!(e.to_string().starts_with("t.csv:2:10: "), "{e}");
        assert!(d
            .filter(|r| r.mode != Some(Mode::parse(m).unwrap()))
            .is_empty());
    }
}

#[test]
fn observations_map_dhrf_and_transmission_rows_to_prospect_outputs() {
    let t = format!(
        "{HEAD},mode\na,0,0,0,550,total,brf,0.1,0.01,dhrf\na,0,0,0,550,total,brf,0.4,0.02,transmission\n"
    );
    let d = Dataset::from_csv_str(&t, "t.csv").unwrap();
    let obs = d
        .to_observations(&["reflectance", "transmittance"])
        .unwrap();
    assert_eq!(obs.len(), 2);
    assert_eq!((obs[0].output, obs[0].value, obs[0].sigma), (0, 0.1, 0.01));
    assert_eq!((obs[1].output, obs[1].value, obs[1].sigma), (1, 0.4, 0.02));
    // A polarized channel of a hemispherical row has no PROSPECT-D output.
    let t = format!("{HEAD},mode\na,0,0,0,550,s,brf,0.1,0.01,dhrf\n");
    let d = Dataset::from_csv_str(&t, "t.csv").unwrap();
    let e = d.to_observations(&["reflectance"]).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::NotFittable));
    assert!(e.to_string().contains("prospect_d"), "{e}");
}

#[test]
fn location_from_offset_counts_characters() {
    let t = "ab\nθx = 1\n";
    let l = Location::from_offset("f", t, t.find('x').unwrap());
    assert_eq!(l.to_string(), "f:2:2");
    assert_eq!(Location::byte("b.bmp", 18).to_string(), "b.bmp:byte 18");
}

#[test]
fn write_atomic_replaces_whole_file() {
    let dir = tmpdir("atomic");
    let p = dir.join("f.txt");
    write_atomic(&p, b"first version, long").unwrap();
    write_atomic(&p, b"second").unwrap();
    assert_eq!(std::fs::read(&p).unwrap(), b"second");
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn observations_feed_a_registered_model() {
    use crate::problem::{FitProblem, Role};
    let reg = crate::registry::Registry::builtin().unwrap();
    let m = reg.get("leaf_mirror").unwrap();
    let names: Vec<&str> = m.outputs().iter().map(|o| o.name).collect();
    let mut rows = Vec::new();
    for (k, t) in [10.8, 30.6, 50.4].into_iter().enumerate() {
        for ch in ["s", "p"] {
            rows.push(format!(
                "a,{t},{t},180,550,{ch},brf,{},0.001",
                0.05 + 0.01 * k as f64
            ));
        }
    }
    let refs: Vec<&str> = rows.iter().map(String::as_str).collect();
    let d = Dataset::from_csv_str(&csv(&refs), "t.csv").unwrap();
    let obs = d.to_observations(&names).unwrap();
    assert_eq!(names[obs[0].output], "brf_s");
    assert_eq!(names[obs[1].output], "brf_p");
    let roles: Vec<Role> = m.params().iter().map(|s| Role::Fixed(s.default)).collect();
    let p = FitProblem::new(m, obs, roles).unwrap();
    assert_eq!(p.n_residuals(), 6);
}

#[test]
fn dataset_error_row_outside_a_models_table_names_file_line_column_and_fix() {
    let reg = crate::registry::Registry::builtin().unwrap();
    let d = Dataset::from_csv_str(
        &csv(&[
            "a,30,30,180,550,total,brf,0.1,0.01",
            "a,30,30,180,450,p,brf,0.1,0.01",
            "a,30,30,180,350,s,brf,0.1,0.01",
        ]),
        "t.csv",
    )
    .unwrap();
    // PROSPECT-D's table starts at 400 nm: the third data row (line 4) is refused.
    let m = reg.get("leaf_mirror_prospect").unwrap();
    let e = d.check_model_geometry(m.as_ref()).unwrap_err();
    assert_eq!(e.kind(), Some(ErrorKind::WavelengthOutOfRange), "{e}");
    let s = e.to_string();
    assert!(s.starts_with("t.csv:4:5: wavelength_nm = 350: "), "{s}");
    assert!(s.contains("model `leaf_mirror_prospect`"), "{s}");
    assert!(s.contains("[400, 2500] nm"), "{s}");
    assert!(s.contains("drop these rows"), "{s}");
    // A model without a table accepts the same rows; a filtered dataset keeps locations.
    d.check_model_geometry(reg.get("leaf_mirror").unwrap().as_ref())
        .unwrap();
    d.filter(|r| r.wavelength_nm > 400.0)
        .check_model_geometry(m.as_ref())
        .unwrap();
    let e = d
        .filter(|r| r.wavelength_nm < 500.0)
        .check_model_geometry(m.as_ref())
        .unwrap_err();
    assert!(e.to_string().starts_with("t.csv:4:5: "), "{e}");
}
