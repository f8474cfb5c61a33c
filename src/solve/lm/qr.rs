//! Thin QR factorisations of the Jacobian for the trust-region iteration and the covariance.

use super::jac::SparseRows;
use nalgebra::{DMatrix, DVector};

/// Thin QR of `J`: an upper-triangular `n × n` factor `R` (`RᵀR = JᵀJ`, zero rows where
/// `m < n` or `J` is rank deficient) and the first `n` entries of `Qᵀf` for the same `Q`.
///
/// A dense or small `J` (at least half its entries nonzero, or m·n² < 10⁵) is factored by
/// Householder reflections. A sparse one by Givens rotations folding `J` into `R` row by row,
/// with the columns taken in order of how many rows they touch (fewest first), skipping zero
/// entries. For a dense `J` this is ordinary Givens QR (as stable as Householder); for the
/// block-sparse Jacobians of per-band fits (a row touches its band's columns and the shared
/// ones) a row costs O(n) instead of O(n²): the thesis mirror fit (2 664 × 37) factors ~30×
/// faster than by dense Householder. The rows' nonzeros are gathered first by one contiguous
/// pass over the (column-major) columns. When the order differs from the natural one, `R P` is
/// brought back to triangular form by one dense `n × n` QR (negligible).
pub(crate) fn factor(j: &DMatrix<f64>, f: &DVector<f64>) -> (DMatrix<f64>, DVector<f64>) {
    let (m, n) = j.shape();
    // Column-major storage: column c is data[c·m..(c+1)·m].
    let data = j.as_slice();
    let col = |c: usize| &data[c * m..(c + 1) * m];
    // Nonzeros per column, and per row (in `start[i + 1]`, for the compressed rows below).
    let mut start = vec![0usize; m + 1];
    let nnz: Vec<usize> = (0..n)
        .map(|c| {
            let mut count = 0;
            for (s, v) in start[1..].iter_mut().zip(col(c)) {
                let nz = usize::from(*v != 0.0);
                *s += nz;
                count += nz;
            }
            count
        })
        .collect();
    let total: usize = nnz.iter().sum();
    // Dense (or small) J: Householder, the path the NIST StRD validation was measured on.
    if m < n || 2 * total > m * n || m * n * n < 100_000 {
        return factor_householder(j, f);
    }
    // Column order: ascending count of nonzero rows (stable, so dense J keeps its order).
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&c| nnz[c]);
    let natural = order.iter().enumerate().all(|(k, &c)| k == c);
    // The rows' nonzeros (pivot index in the permuted order, value), sorted by pivot index:
    // compressed rows built column by column.
    for i in 0..m {
        start[i + 1] += start[i];
    }
    let mut fill = start[..m].to_vec();
    let mut idx = vec![0usize; total];
    let mut val = vec![0.0; total];
    for (k, &c) in order.iter().enumerate() {
        // Runs of 8 zeros are skipped by one (vectorisable) test.
        for (ch, chunk) in col(c).chunks(8).enumerate() {
            if chunk.iter().all(|v| *v == 0.0) {
                continue;
            }
            for (t, &v) in chunk.iter().enumerate() {
                if v != 0.0 {
                    let i = 8 * ch + t;
                    idx[fill[i]] = k;
                    val[fill[i]] = v;
                    fill[i] += 1;
                }
            }
        }
    }
    givens(n, &start, &idx, &val, f.as_slice(), &order, natural)
}

/// [`factor`] of a Jacobian held as compressed rows ([`SparseRows`]): the same Givens path,
/// without ever forming the dense `m × n` matrix (Householder on a dense copy when it is small
/// or not sparse, as [`factor`] decides).
pub(crate) fn factor_sparse(j: &SparseRows, f: &DVector<f64>) -> (DMatrix<f64>, DVector<f64>) {
    let (m, n) = (j.m(), j.n);
    let mut nnz = vec![0usize; n];
    for (&c, &v) in j.col.iter().zip(&j.val) {
        nnz[c] += usize::from(v != 0.0);
    }
    let total: usize = nnz.iter().sum();
    if m < n || 2 * total > m * n || m * n * n < 100_000 {
        return factor_householder(&j.to_dense(), f);
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&c| nnz[c]);
    let natural = order.iter().enumerate().all(|(k, &c)| k == c);
    let mut rank = vec![0usize; n];
    for (k, &c) in order.iter().enumerate() {
        rank[c] = k;
    }
    // Rows in pivot order (sorted by rank within each row; rows are short).
    let mut idx: Vec<usize> = j.col.iter().map(|&c| rank[c]).collect();
    let mut val = j.val.clone();
    if !natural {
        for i in 0..m {
            let (lo, hi) = (j.start[i], j.start[i + 1]);
            for a in lo + 1..hi {
                let mut b = a;
                while b > lo && idx[b - 1] > idx[b] {
                    idx.swap(b - 1, b);
                    val.swap(b - 1, b);
                    b -= 1;
                }
            }
        }
    }
    givens(n, &j.start, &idx, &val, f.as_slice(), &order, natural)
}

/// Givens QR over compressed rows whose entries are (pivot index in `order`, value), sorted by
/// pivot index: `R` in the original column order and `Qᵀf`.
fn givens(
    n: usize,
    start: &[usize],
    idx: &[usize],
    val: &[f64],
    f: &[f64],
    order: &[usize],
    natural: bool,
) -> (DMatrix<f64>, DVector<f64>) {
    let m = start.len() - 1;
    // R in the permuted order, row-major (row k = pivot k), its right-hand side, whether a row
    // has been placed, and each placed row's pattern (its nonzero columns right of the
    // diagonal, sorted). A rotation touches only the union of the two rows' patterns, so a
    // row of a per-band fit (its band's column and the shared ones) costs O(its nonzeros).
    let mut r = vec![0.0; n * n];
    let mut qtf = vec![0.0; n];
    let mut placed = vec![false; n];
    let mut pat: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut w = vec![0.0; n];
    let mut wp: Vec<usize> = Vec::with_capacity(n);
    let mut merged: Vec<usize> = Vec::with_capacity(n);
    for i in 0..m {
        let (lo, hi) = (start[i], start[i + 1]);
        wp.clear();
        for t in lo..hi {
            w[idx[t]] = val[t];
            wp.push(idx[t]);
        }
        let mut wf = f[i];
        // The next pivot: w's first nonzero (exact zeros leave the pattern).
        while let Some(first) = wp.iter().position(|&t| w[t] != 0.0) {
            let k = wp[first];
            let rest = &wp[first + 1..];
            let row = &mut r[k * n..(k + 1) * n];
            if !placed[k] {
                row[k] = w[k];
                for &t in rest {
                    row[t] = w[t];
                }
                pat[k].clear();
                pat[k].extend_from_slice(rest);
                qtf[k] = wf;
                placed[k] = true;
                break;
            }
            // Rotate (row, w) so that w[k] vanishes: [c s; −s c] on (row_k, w).
            let (a, b) = (row[k], w[k]);
            let h = hypot_fast(a, b);
            let inv = 1.0 / h;
            let (cs, sn) = (a * inv, b * inv);
            row[k] = h;
            w[k] = 0.0;
            merged.clear();
            let (pa, pb) = (&pat[k], rest);
            let (mut x, mut y) = (0, 0);
            while x < pa.len() || y < pb.len() {
                let t = match (pa.get(x), pb.get(y)) {
                    (Some(&u), Some(&v)) if u == v => {
                        x += 1;
                        y += 1;
                        u
                    }
                    (Some(&u), Some(&v)) if u < v => {
                        x += 1;
                        u
                    }
                    (Some(&u), None) => {
                        x += 1;
                        u
                    }
                    (_, Some(&v)) => {
                        y += 1;
                        v
                    }
                    (None, None) => unreachable!("loop condition"),
                };
                merged.push(t);
            }
            for &t in &merged {
                let (x, y) = (row[t], w[t]);
                row[t] = cs * x + sn * y;
                w[t] = cs * y - sn * x;
            }
            pat[k].clear();
            pat[k].extend_from_slice(&merged);
            std::mem::swap(&mut wp, &mut merged);
            let (x, y) = (qtf[k], wf);
            qtf[k] = cs * x + sn * y;
            wf = cs * y - sn * x;
        }
        // Whatever the row left behind (placed values, rounding residue) is cleared.
        for &t in &wp {
            w[t] = 0.0;
        }
        for t in lo..hi {
            w[idx[t]] = 0.0;
        }
    }
    let rp = DMatrix::from_row_slice(n, n, &r);
    let qtf = DVector::from_vec(qtf);
    if natural {
        return (rp, qtf);
    }
    // R_p is triangular in the permuted order: A = R_p Pᵀ has the original column order and
    // AᵀA = JᵀJ; one small QR makes it triangular again, its Qᵀ applied to Qᵀf.
    let mut a = DMatrix::zeros(n, n);
    for (k, &c) in order.iter().enumerate() {
        a.set_column(c, &rp.column(k));
    }
    let qr = a.qr();
    let mut b = qtf;
    qr.q_tr_mul(&mut b);
    (qr.r(), b)
}

/// √(a² + b²) without the cost of `hypot` where squaring can neither overflow nor underflow
/// (all Jacobian entries of a sane problem); `hypot` otherwise.
#[inline]
fn hypot_fast(a: f64, b: f64) -> f64 {
    let s = a * a + b * b;
    if s > 1e-290 && s < 1e290 {
        s.sqrt()
    } else {
        a.hypot(b)
    }
}

/// [`factor`] by Householder reflections (LAPACK `dgeqr2` conventions, padded with zero rows
/// when `m < n`), on contiguous columns so that the dot products and updates vectorize.
pub(crate) fn factor_householder(
    j: &DMatrix<f64>,
    f: &DVector<f64>,
) -> (DMatrix<f64>, DVector<f64>) {
    let (m, n) = j.shape();
    // Column-major working copy, padded with zero rows to at least n (a wide J has an n × n
    // R with zero rows below its rank).
    let rows = m.max(n);
    let mut a = vec![0.0; rows * n];
    for c in 0..n {
        a[c * rows..c * rows + m].copy_from_slice(j.column(c).as_slice());
    }
    let mut b = vec![0.0; rows];
    b[..m].copy_from_slice(f.as_slice());
    let mut diag = vec![0.0; n];
    for k in 0..n {
        let (head, tail) = a.split_at_mut((k + 1) * rows);
        // x = column k from row k down; the reflector H = I − τ v vᵀ with v₀ = 1 and the rest
        // of v stored over x (LAPACK dlarfg), so that H x = β e₀.
        let x = &mut head[k * rows + k..];
        let alpha = x[0];
        let sigma = sum_sq(&x[1..]);
        if sigma == 0.0 {
            // Nothing below the diagonal: H = I (τ = 0), R_kk = α.
            diag[k] = alpha;
            continue;
        }
        let norm = (alpha * alpha + sigma).sqrt();
        let beta = if alpha > 0.0 { -norm } else { norm };
        let tau = (beta - alpha) / beta;
        let scale = 1.0 / (alpha - beta);
        for v in &mut x[1..] {
            *v *= scale;
        }
        diag[k] = beta;
        let v = &x[1..];
        let apply = |y: &mut [f64]| {
            let w = tau * (y[0] + dot(v, &y[1..]));
            y[0] -= w;
            for (yi, vi) in y[1..].iter_mut().zip(v) {
                *yi -= w * vi;
            }
        };
        for c in 0..n - k - 1 {
            apply(&mut tail[c * rows + k..(c + 1) * rows]);
        }
        apply(&mut b[k..]);
    }
    let r = DMatrix::from_fn(n, n, |i, c| match i.cmp(&c) {
        std::cmp::Ordering::Less => a[c * rows + i],
        std::cmp::Ordering::Equal => diag[c],
        std::cmp::Ordering::Greater => 0.0,
    });
    (r, DVector::from_column_slice(&b[..n]))
}

/// Σ xᵢ² with four running sums (vectorizes; as accurate as the serial sum or better).
fn sum_sq(x: &[f64]) -> f64 {
    dot(x, x)
}

/// Σ xᵢ yᵢ over the common length, with four running sums.
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &y[..n]);
    let mut acc = [0.0f64; 4];
    let mut xc = x.chunks_exact(4);
    let mut yc = y.chunks_exact(4);
    for (a, b) in (&mut xc).zip(&mut yc) {
        for l in 0..4 {
            acc[l] += a[l] * b[l];
        }
    }
    let mut s = (acc[0] + acc[2]) + (acc[1] + acc[3]);
    for (a, b) in xc.remainder().iter().zip(yc.remainder()) {
        s += a * b;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::{factor, factor_householder};
    use nalgebra::{DMatrix, DVector};

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }

    /// RᵀR = JᵀJ, Rᵀ(Qᵀf) = Jᵀf, R upper triangular, ‖Qᵀf‖ ≤ ‖f‖.
    fn check(j: &DMatrix<f64>, f: &DVector<f64>) {
        let (r, qtf) = factor(j, f);
        check_pair(j, f, &r, &qtf);
    }

    fn check_pair(j: &DMatrix<f64>, f: &DVector<f64>, r: &DMatrix<f64>, qtf: &DVector<f64>) {
        let n = j.ncols();
        assert_eq!(r.shape(), (n, n));
        for c in 0..n {
            for row in c + 1..n {
                assert_eq!(r[(row, c)], 0.0, "below the diagonal at ({row}, {c})");
            }
        }
        let jtj = j.transpose() * j;
        let scale = jtj.amax().max(1e-300);
        assert!((r.transpose() * r - &jtj).amax() <= 1e-13 * scale);
        let jtf = j.transpose() * f;
        let gscale = (j.amax() * f.amax()).max(1e-300) * j.nrows() as f64;
        assert!((r.transpose() * qtf - jtf).amax() <= 1e-13 * gscale);
        assert!(qtf.norm() <= f.norm() * (1.0 + 1e-12));
    }

    #[test]
    fn lm_factor_dense_block_sparse_rank_deficient_and_short() {
        let mut seed = 42u64;
        // Dense (the natural order is kept).
        let j = DMatrix::from_fn(50, 6, |_, _| lcg(&mut seed));
        let f = DVector::from_fn(50, |_, _| lcg(&mut seed));
        check(&j, &f);
        // Per-band block structure with the shared column first (it is reordered last); large
        // and sparse enough for the Givens path, which must agree with Householder's R up to
        // row signs.
        let (bands, per) = (40, 8);
        let mut j = DMatrix::zeros(bands * per, bands + 1);
        for b in 0..bands {
            for i in 0..per {
                j[(b * per + i, 0)] = lcg(&mut seed);
                j[(b * per + i, b + 1)] = lcg(&mut seed);
            }
        }
        let f = DVector::from_fn(bands * per, |_, _| lcg(&mut seed));
        check(&j, &f);
        let (rg, _) = factor(&j, &f);
        let (rh, _) = factor_householder(&j, &f);
        for k in 0..bands + 1 {
            let sign = rg[(k, k)].signum() * rh[(k, k)].signum();
            let d = (rg.row(k) - rh.row(k) * sign).amax();
            assert!(d <= 1e-12 * rh.amax(), "row {k}: {d:e}");
        }
        // Random sparse rows (3 nonzeros at random columns, fill-in everywhere), with an
        // empty row and a row that duplicates another: the pattern-tracking Givens path.
        let (m, n) = (400, 30);
        let mut j = DMatrix::zeros(m, n);
        for i in 0..m {
            for _ in 0..3 {
                let c = ((lcg(&mut seed) + 0.5) * n as f64) as usize % n;
                j[(i, c)] = lcg(&mut seed);
            }
        }
        j.row_mut(7).fill(0.0);
        let r5 = j.row(5).into_owned();
        j.set_row(9, &r5);
        let f = DVector::from_fn(m, |_, _| lcg(&mut seed));
        check(&j, &f);
        // A zero column and two equal columns (rank deficient), and m < n.
        let mut j = DMatrix::from_fn(20, 5, |_, _| lcg(&mut seed));
        j.column_mut(2).fill(0.0);
        let c1 = j.column(1).into_owned();
        j.set_column(4, &c1);
        check(&j, &DVector::from_fn(20, |_, _| lcg(&mut seed)));
        let j = DMatrix::from_fn(3, 6, |_, _| lcg(&mut seed));
        check(&j, &DVector::from_fn(3, |_, _| lcg(&mut seed)));
        // The Gauss–Newton solution agrees with nalgebra's Householder QR.
        let j = DMatrix::from_fn(40, 5, |_, _| lcg(&mut seed));
        let f = DVector::from_fn(40, |_, _| lcg(&mut seed));
        let (r, qtf) = factor(&j, &f);
        let x = r.solve_upper_triangular(&qtf).unwrap();
        let qr = j.clone().qr();
        let mut b = f.clone();
        qr.q_tr_mul(&mut b);
        let x2 = qr
            .r()
            .solve_upper_triangular(&b.rows(0, 5).into_owned())
            .unwrap();
        assert!((&x - &x2).amax() <= 1e-12 * x2.amax());
    }
}
