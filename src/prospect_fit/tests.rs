use super::*;

#[test]
#[ignore]
fn explore() {
    let dir = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/prospect/datasets/angers"));
    let leaves = angers::load(dir).unwrap();
    for (tol, gtol, merit, start) in [(1e-10, 1e-10, Merit::RmseSum, Start::Auto), (1e-10, 1e-10, Merit::LeastSquares, Start::Auto),(1e-10, 1e-10, Merit::LeastSquares, Start::Given), (1e-8, 1e-6, Merit::LeastSquares, Start::Auto), (1e-8, 1e-6, Merit::RmseSum, Start::Auto)] {
        let mut o = InvertOptions::default();
        o.settings.ftol = tol; o.settings.xtol = tol; o.settings.gtol = gtol; o.merit = merit; o.start = start;
        let mut tot = (0, 0, 0, 0, 0.0);
        let mut sq = 0.0;
        for l in leaves.iter().take(40) {
            let r = invert_leaf(&l.spectra, &o).unwrap();
            tot.0 += r.nfev; tot.1 += r.njev; tot.2 += r.iterations; tot.3 += r.solves; tot.4 += r.time_s;
            sq += (r.value("cab").unwrap() - l.measured.cab.unwrap()).powi(2);
            if l.id == "an03r0001" { println!("{:?}", r.params.iter().map(|p| (p.value, p.stderr)).collect::<Vec<_>>()); println!("start {:?}", r.start); }
        }
        println!("tol {tol} gtol {gtol} {merit:?} {start:?}: nfev {} njev {} it {} solves {} time {:.3} ms; cab rmse {:.4}", tot.0 as f64/40.0, tot.1 as f64/40.0, tot.2 as f64/40.0, tot.3 as f64/40.0, tot.4/40.0*1e3, (sq/40.0f64).sqrt());
    }
}
