//! Parquet tests: exact round trips against CSV, the same validation errors as CSV, atomic
//! writes, and the error of a build without the feature.

use super::super::*;

fn tmpdir(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("cuticle-pq-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Rows with awkward numbers: subnormal, −0 value, 1 ulp below 360, huge, several leaves,
/// channels, modes and empty modes.
#[cfg_attr(not(feature = "parquet"), allow(dead_code))]
fn tricky() -> Dataset {
    let mut d = Dataset::new(Quantity::Brf);
    let mut k = 0u32;
    for (leaf, mode) in [
        ("coffee-1", Some(Mode::Mirror)),
        ("pothos 2", None),
        ("ß-leaf", Some(Mode::Dhrf)),
    ] {
        for ch in [Channel::S, Channel::P, Channel::StokesQ, Channel::Unpol] {
            for phi in [0.1, 180.0, f64::from_bits(360f64.to_bits() - 1)] {
                k += 1;
                let kf = f64::from(k);
                d.push(Row {
                    leaf_id: leaf,
                    theta_i_deg: 3.6 + 1.8 * kf,
                    theta_r_deg: 90.0 - 1.0 / 3.0,
                    phi_deg: phi,
                    wavelength_nm: 460.0 + kf / 7.0,
                    channel: ch,
                    value: match k % 4 {
                        0 => -0.0,
                        1 => 5e-324,
                        2 => 0.1 / kf - 0.01,
                        _ => 1.7e308,
                    },
                    sigma: 1e-300 * kf,
                    mode,
                })
                .unwrap();
            }
        }
    }
    d
}

#[cfg(feature = "parquet")]
mod with_feature {
    use super::*;
    use polars::prelude::*;

    fn bits(d: &Dataset) -> Vec<[u64; 6]> {
        (0..d.len())
            .map(|i| {
                [
                    d.theta_i_deg()[i].to_bits(),
                    d.theta_r_deg()[i].to_bits(),
                    d.phi_deg()[i].to_bits(),
                    d.wavelength_nm()[i].to_bits(),
                    d.value()[i].to_bits(),
                    d.sigma()[i].to_bits(),
                ]
            })
            .collect()
    }

    fn labels(d: &Dataset) -> Vec<(String, Channel, Option<Mode>)> {
        (0..d.len())
            .map(|i| (d.leaf_id(i).to_string(), d.channel()[i], d.mode()[i]))
            .collect()
    }

    #[test]
    fn parquet_roundtrip_is_bit_exact_and_matches_csv() {
        let d = tricky();
        let pq = Parquet.write(&d).unwrap();
        let back = Parquet.read(&pq, "t.parquet").unwrap();
        assert_eq!(back, d);
        assert_eq!(bits(&back), bits(&d));
        assert_eq!(labels(&back), labels(&d));
        assert_eq!(back.quantity(), Quantity::Brf);
        // CSV → Parquet → CSV gives the same text; Parquet ↔ CSV rows bit-identical.
        let csv = d.to_csv_string();
        let from_csv = Dataset::from_csv_str(&csv, "t.csv").unwrap();
        let via = Parquet
            .read(&Parquet.write(&from_csv).unwrap(), "v.parquet")
            .unwrap();
        assert_eq!(via.to_csv_string(), csv);
        assert_eq!(bits(&via), bits(&from_csv));
        // −0 survives both.
        assert!(d.value().iter().any(|v| v.to_bits() == (-0.0f64).to_bits()));
        // A BRDF table without any mode: no mode column, still exact.
        let mut e = Dataset::new(Quantity::Brdf);
        for r in d.rows() {
            e.push(Row { mode: None, ..r }).unwrap();
        }
        let back = Parquet
            .read(&Parquet.write(&e).unwrap(), "e.parquet")
            .unwrap();
        assert_eq!(back, e);
        assert!(!back.has_mode());
        assert_eq!(back.quantity(), Quantity::Brdf);
    }

    #[test]
    fn parquet_folder_and_file_by_extension() {
        let dir = tmpdir("folder");
        let mut d = tricky();
        let mut m = Manifest::minimal();
        m.species = Some("Coffea arabica".into());
        d.set_manifest(Some(m));
        let ds_dir = dir.join("ds");
        d.save_as(&ds_dir, &Parquet).unwrap();
        assert!(ds_dir.join(DATA_PARQUET).is_file());
        assert!(!ds_dir.join(DATA_CSV).exists());
        let back = Dataset::load(&ds_dir).unwrap();
        assert_eq!(back, d);
        assert_eq!(bits(&back), bits(&d));
        // Saving the folder as CSV replaces the Parquet file (one data file per folder).
        d.save_as(&ds_dir, &Csv).unwrap();
        assert!(!ds_dir.join(DATA_PARQUET).exists());
        assert_eq!(Dataset::load(&ds_dir).unwrap(), d);
        // Plain files: the extension picks the format (case-insensitive).
        let mut plain = d.clone();
        plain.set_manifest(None);
        for name in ["a.parquet", "b.PARQUET", "c.csv"] {
            let p = dir.join(name);
            plain.write_to(&p, &Csv).unwrap();
            let back = Dataset::load(&p).unwrap();
            assert_eq!(back, plain, "{name}");
            assert_eq!(bits(&back), bits(&plain), "{name}");
        }
        let pq = std::fs::read(dir.join("a.parquet")).unwrap();
        assert_eq!(&pq[..4], b"PAR1");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn parquet_write_is_atomic() {
        let dir = tmpdir("atomic");
        let p = dir.join("t.parquet");
        std::fs::write(&p, b"old").unwrap();
        tricky().write_file(&p).unwrap();
        // Replaced whole, no temporary left beside it.
        let names: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["t.parquet".to_string()]);
        assert_eq!(Dataset::load(&p).unwrap(), tricky());
        // A write that fails (no such folder) leaves nothing.
        let bad = dir.join("missing").join("t.parquet");
        assert!(matches!(
            tricky().write_file(&bad),
            Err(DatasetError::Io { .. })
        ));
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        // A duplicate row is refused before anything is written.
        let mut dup = tricky();
        let first = tricky();
        dup.push(first.row(0)).unwrap();
        let q = dir.join("dup.parquet");
        assert_eq!(
            dup.write_file(&q).unwrap_err().kind(),
            Some(ErrorKind::DuplicateRow)
        );
        assert!(!q.exists());
        let _ = std::fs::remove_dir_all(&dir);
    }

    const NUMERIC: [&str; 6] = [
        "theta_i_deg",
        "theta_r_deg",
        "phi_deg",
        "wavelength_nm",
        "value",
        "sigma",
    ];

    /// The Parquet twin of a CSV table: number columns whose every cell parses become
    /// Float64 (so `NaN` and `-1` are real floats), others String; an empty mode cell is null.
    fn twin(csv: &str) -> Vec<u8> {
        let lines: Vec<Vec<&str>> = csv
            .lines()
            .map(|l| l.split(',').map(str::trim).collect())
            .collect();
        let head = &lines[0];
        let body = &lines[1..];
        let cols: Vec<Column> = head
            .iter()
            .enumerate()
            .map(|(c, name)| {
                let cells: Vec<&str> = body.iter().map(|r| r[c]).collect();
                let nums: Option<Vec<f64>> = cells.iter().map(|s| s.parse().ok()).collect();
                match nums {
                    Some(v) if NUMERIC.contains(name) => Column::new((*name).into(), v),
                    _ if *name == "mode" => Column::new(
                        (*name).into(),
                        cells
                            .iter()
                            .map(|s| (!s.is_empty()).then_some(*s))
                            .collect::<Vec<_>>(),
                    ),
                    _ => Column::new((*name).into(), cells),
                }
            })
            .collect();
        to_bytes(cols)
    }

    fn to_bytes(cols: Vec<Column>) -> Vec<u8> {
        let mut df = DataFrame::new_infer_height(cols).unwrap();
        let mut buf = Vec::new();
        ParquetWriter::new(&mut buf).finish(&mut df).unwrap();
        buf
    }

    const HEAD: &str =
        "leaf_id,theta_i_deg,theta_r_deg,phi_deg,wavelength_nm,channel,quantity,value,sigma";

    fn table(rows: &[&str]) -> String {
        let mut s = String::from(HEAD);
        for r in rows {
            s.push('\n');
            s.push_str(r);
        }
        s.push('\n');
        s
    }

    /// The CSV and Parquet errors agree: kind, column, row (CSV line − 1, the header being
    /// line 1), and the message after the location.
    fn same_error(csv: &str, kind: ErrorKind, row: usize, column: usize) -> String {
        let ec = Dataset::from_csv_str(csv, "t.csv").unwrap_err();
        let ep = Parquet.read(&twin(csv), "t.parquet").unwrap_err();
        assert_eq!(ec.kind(), Some(kind), "{ec}");
        assert_eq!(ep.kind(), Some(kind), "{ep}");
        let (lc, lp) = (ec.location().unwrap(), ep.location().unwrap());
        assert_eq!(lc.column(), Some(column), "{ec}");
        assert_eq!(lp.column(), Some(column), "{ep}");
        assert_eq!(lc.line(), Some(row + 1), "{ec}");
        assert_eq!(lp.pos, Pos::RowCol(row, column), "{ep}");
        let s = ep.to_string();
        let prefix = format!("t.parquet:row {row}:column {column}: ");
        assert!(s.starts_with(&prefix), "{s}");
        let cs = ec.to_string();
        let msg_c = cs.split_once(": ").unwrap().1;
        assert_eq!(&s[prefix.len()..], msg_c, "CSV and Parquet messages differ");
        s
    }

    const GOOD: &str = "leaf1,30,30,180,550,s,brf,0.12,0.002";

    #[test]
    fn parquet_errors_equal_csv_errors() {
        // NaN value, row 2 (column 8 = value).
        let s = same_error(
            &table(&[GOOD, "leaf1,30,30,180,560,s,brf,NaN,0.002"]),
            ErrorKind::NotFinite,
            2,
            8,
        );
        assert!(s.contains("`value`"), "{s}");
        // Negative σ, row 3 (column 9 = sigma).
        let s = same_error(
            &table(&[
                GOOD,
                "leaf1,30,30,180,560,s,brf,0.1,0.002",
                "leaf1,30,30,180,570,s,brf,0.1,-0.002",
            ]),
            ErrorKind::BadSigma,
            3,
            9,
        );
        assert!(s.contains("sigma = -0.002"), "{s}");
        // Zero σ.
        same_error(
            &table(&["leaf1,30,30,180,560,s,brf,0.1,0"]),
            ErrorKind::BadSigma,
            1,
            9,
        );
        // A number column holding text: parsed like CSV, same error.
        let s = same_error(
            &table(&[GOOD, "leaf1,abc,30,180,560,s,brf,0.1,0.002"]),
            ErrorKind::NotANumber,
            2,
            2,
        );
        assert!(s.contains("`theta_i_deg`"), "{s}");
        // Zenith out of range, unknown channel / quantity / mode, mixed quantity.
        same_error(
            &table(&[GOOD, "leaf1,30,95,180,560,s,brf,0.1,0.002"]),
            ErrorKind::ZenithOutOfRange,
            2,
            3,
        );
        same_error(
            &table(&[GOOD, "leaf1,30,30,180,560,q,brf,0.1,0.002"]),
            ErrorKind::UnknownChannel,
            2,
            6,
        );
        same_error(
            &table(&[GOOD, "leaf1,30,30,180,560,s,brdf,0.1,0.002"]),
            ErrorKind::MixedQuantity,
            2,
            7,
        );
        same_error(
            &table(&["leaf1,30,30,180,560,s,bsdf,0.1,0.002"]),
            ErrorKind::UnknownQuantity,
            1,
            7,
        );
        same_error(
            &table(&["leaf1,30,30,180,560,s,brf,0.1,0.002,mirror"])
                .replacen(HEAD, &format!("{HEAD},mode"), 1)
                .replace(",mirror", ",glossy"),
            ErrorKind::UnknownMode,
            1,
            10,
        );
        same_error(
            &table(&[GOOD, "leaf1,30,30,180,-5,s,brf,0.1,0.002"]),
            ErrorKind::BadWavelength,
            2,
            5,
        );
        // Duplicate geometry: the same error, naming the first row (CSV: its line).
        let dup = table(&[GOOD, "leaf1,30,30,180,560,s,brf,0.1,0.002", GOOD]);
        let ec = Dataset::from_csv_str(&dup, "t.csv").unwrap_err();
        let ep = Parquet.read(&twin(&dup), "t.parquet").unwrap_err();
        assert_eq!(ec.kind(), Some(ErrorKind::DuplicateRow));
        assert_eq!(ep.kind(), Some(ErrorKind::DuplicateRow));
        assert_eq!(ep.location().unwrap().pos, Pos::RowCol(3, 1), "{ep}");
        assert!(ep.to_string().contains("already on row 1"), "{ep}");
        assert!(ec.to_string().contains("already on line 2"), "{ec}");
    }

    #[test]
    fn parquet_schema_errors_name_the_column() {
        let good = twin(&table(&[GOOD]));
        assert_eq!(Parquet.read(&good, "g.parquet").unwrap().len(), 1);
        let base = |skip: &str| -> Vec<Column> {
            let ok = twin(&table(&[GOOD, "leaf1,30,30,180,560,p,brf,0.1,0.002"]));
            let df = ParquetReader::new(std::io::Cursor::new(ok))
                .finish()
                .unwrap();
            df.columns()
                .iter()
                .filter(|c| c.name().as_str() != skip)
                .cloned()
                .collect()
        };
        // Missing column.
        let e = Parquet
            .read(&to_bytes(base("sigma")), "m.parquet")
            .unwrap_err();
        assert_eq!(e.kind(), Some(ErrorKind::MissingColumn), "{e}");
        assert!(e.to_string().contains("`sigma`"), "{e}");
        // Unknown column, at its column number.
        let mut cols = base("");
        cols.push(Column::new("colour".into(), vec!["green", "green"]));
        let e = Parquet.read(&to_bytes(cols), "u.parquet").unwrap_err();
        assert_eq!(e.kind(), Some(ErrorKind::UnknownColumn), "{e}");
        assert_eq!(e.location().unwrap().pos, Pos::RowCol(0, 10));
        assert!(e.to_string().contains("`colour`"), "{e}");
        // Wrong column types: a boolean angle, an integer channel.
        let mut cols = base("theta_r_deg");
        cols.insert(2, Column::new("theta_r_deg".into(), vec![true, false]));
        let e = Parquet.read(&to_bytes(cols), "b.parquet").unwrap_err();
        assert_eq!(e.kind(), Some(ErrorKind::ColumnType), "{e}");
        assert_eq!(e.location().unwrap().pos, Pos::RowCol(0, 3));
        assert!(e.to_string().contains("`theta_r_deg`"), "{e}");
        let mut cols = base("channel");
        cols.insert(5, Column::new("channel".into(), vec![1i64, 2]));
        let e = Parquet.read(&to_bytes(cols), "c.parquet").unwrap_err();
        assert_eq!(e.kind(), Some(ErrorKind::ColumnType), "{e}");
        assert!(e.to_string().contains("`channel`"), "{e}");
        // Integer angles are numbers (as "30" is in CSV), exactly.
        let mut cols = base("theta_i_deg");
        cols.insert(1, Column::new("theta_i_deg".into(), vec![30i32, 45]));
        let d = Parquet.read(&to_bytes(cols), "i.parquet").unwrap();
        assert_eq!(d.theta_i_deg(), &[30.0, 45.0]);
        // A null σ in row 2; a null channel in row 1.
        let mut cols = base("sigma");
        cols.push(Column::new("sigma".into(), vec![Some(0.002), None]));
        let e = Parquet.read(&to_bytes(cols), "n.parquet").unwrap_err();
        assert_eq!(e.kind(), Some(ErrorKind::NotANumber), "{e}");
        assert_eq!(e.location().unwrap().pos, Pos::RowCol(2, 9));
        assert!(e.to_string().contains("`sigma`") && e.to_string().contains("null"));
        let mut cols = base("channel");
        cols.insert(5, Column::new("channel".into(), vec![None, Some("s")]));
        let e = Parquet.read(&to_bytes(cols), "n2.parquet").unwrap_err();
        assert_eq!(e.kind(), Some(ErrorKind::UnknownChannel), "{e}");
        assert_eq!(e.location().unwrap().pos, Pos::RowCol(1, 6), "{e}");
        // … as an empty CSV cell does.
        let ec = Dataset::from_csv_str(&table(&["leaf1,30,30,180,550,,brf,0.12,0.002"]), "t.csv")
            .unwrap_err();
        assert_eq!(ec.kind(), Some(ErrorKind::UnknownChannel), "{ec}");
        // No rows; not Parquet at all.
        let e = Parquet
            .read(
                &to_bytes(base("").into_iter().map(|c| c.slice(0, 0)).collect()),
                "z.parquet",
            )
            .unwrap_err();
        assert_eq!(e.kind(), Some(ErrorKind::Empty), "{e}");
        let e = Parquet.read(b"leaf_id,theta\n", "x.parquet").unwrap_err();
        assert_eq!(e.kind(), Some(ErrorKind::Syntax), "{e}");
        assert!(
            e.to_string()
                .starts_with("x.parquet: not a readable Parquet file"),
            "{e}"
        );
    }
}

#[cfg(not(feature = "parquet"))]
#[test]
fn parquet_without_the_feature_names_it() {
    let dir = tmpdir("nofeature");
    let p = dir.join("t.parquet");
    std::fs::write(&p, b"PAR1").unwrap();
    for e in [
        Dataset::load(&p).unwrap_err(),
        tricky().write_file(&dir.join("u.parquet")).unwrap_err(),
        tricky().save_as(&dir.join("ds"), &Parquet).unwrap_err(),
    ] {
        assert_eq!(e.kind(), Some(ErrorKind::FormatNotBuilt), "{e}");
        assert!(e.to_string().contains("`parquet` feature"), "{e}");
    }
    assert!(!dir.join("u.parquet").exists() && !dir.join("ds").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
