use super::*;

#[test]
#[ignore]
fn explore() {
    let dir = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/prospect/datasets/angers"));
    let leaves = angers::load(dir).unwrap();
    let nl = 40;
    for merit in [Merit::LeastSquares, Merit::RmseSum] {
        let mut o = InvertOptions::default();
        o.merit = merit;
        o.settings.ftol = 1e-13; o.settings.xtol = 1e-13; o.settings.gtol = 1e-13;
        let refs: Vec<_> = leaves.iter().take(nl).map(|l| invert_leaf(&l.spectra, &o).unwrap()).collect();
        for (tol, gtol) in [(1e-8, 1e-5), (1e-8, 1e-4)] {
            o.settings.ftol = tol; o.settings.xtol = tol; o.settings.gtol = gtol;
            let mut tot = (0, 0, 0, 0, 0.0, 0);
            let mut worst: f64 = 0.0;
            for (l, rf) in leaves.iter().take(nl).zip(&refs) {
                let r = invert_leaf(&l.spectra, &o).unwrap();
                tot.0 += r.nfev; tot.1 += r.njev; tot.2 += r.iterations; tot.3 += r.solves; tot.4 += r.time_s; tot.5 += r.coarse_solves;
                for (a, b) in r.params.iter().zip(&rf.params) {
                    if let Some(se) = b.stderr { worst = worst.max((a.value - b.value).abs() / se); }
                }
            }
            let f = nl as f64;
            println!("{merit:?} tol {tol} gtol {gtol}: nfev {} njev {} it {} solves {} (coarse {}) time {:.3} ms; worst dev {:.2e} se", tot.0 as f64/f, tot.1 as f64/f, tot.2 as f64/f, tot.3 as f64/f, tot.5 as f64/f, tot.4/f*1e3, worst);
        }
    }
}
