//! The Jacobian of the free parameters as the trust-region iteration holds it: a dense
//! column-major matrix, or compressed rows with a fixed pattern for problems that declare one
//! ([`super::LeastSquaresProblem::jacobian_pattern`]).
//!
//! A per-band fit's Jacobian is almost empty: the thesis mirror fit (2 664 rows, σs + 36
//! per-band c(λ)) has two nonzeros per row out of 37. Held densely, every iteration zeroes,
//! fills, copies, scans, multiplies and factors all 98 568 entries; held as rows it touches the
//! 5 328 that can be nonzero. Both forms offer the same operations with the same meaning.

use super::qr;
use nalgebra::{DMatrix, DVector};

/// Compressed rows: row `i`'s entries are `(col[t], val[t])` for `t` in `start[i]..start[i+1]`,
/// columns ascending.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SparseRows {
    /// Number of columns.
    pub n: usize,
    /// Row starts (length m + 1).
    pub start: Vec<usize>,
    /// Column of each entry.
    pub col: Vec<usize>,
    /// Value of each entry.
    pub val: Vec<f64>,
}

impl SparseRows {
    /// Number of rows.
    pub fn m(&self) -> usize {
        self.start.len() - 1
    }

    /// The dense `m × n` matrix.
    pub fn to_dense(&self) -> DMatrix<f64> {
        let mut d = DMatrix::zeros(self.m(), self.n);
        for i in 0..self.m() {
            for t in self.start[i]..self.start[i + 1] {
                d[(i, self.col[t])] = self.val[t];
            }
        }
        d
    }
}

/// The Jacobian of the free parameters (`m × n`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Jac {
    /// Dense, column-major.
    Dense(DMatrix<f64>),
    /// Compressed rows.
    Sparse(SparseRows),
}

impl Jac {
    /// `Jᵀv` (length n).
    pub fn tr_mul(&self, v: &DVector<f64>) -> DVector<f64> {
        match self {
            Jac::Dense(j) => j.tr_mul(v),
            Jac::Sparse(s) => {
                let mut g = DVector::zeros(s.n);
                for i in 0..s.m() {
                    let vi = v[i];
                    for t in s.start[i]..s.start[i + 1] {
                        g[s.col[t]] += s.val[t] * vi;
                    }
                }
                g
            }
        }
    }

    /// `Jv` (length m).
    pub fn mul(&self, v: &DVector<f64>) -> DVector<f64> {
        match self {
            Jac::Dense(j) => j * v,
            Jac::Sparse(s) => DVector::from_iterator(
                s.m(),
                (0..s.m()).map(|i| {
                    (s.start[i]..s.start[i + 1])
                        .map(|t| s.val[t] * v[s.col[t]])
                        .sum::<f64>()
                }),
            ),
        }
    }

    /// Euclidean norm of every column.
    pub fn col_norms(&self) -> DVector<f64> {
        match self {
            Jac::Dense(j) => DVector::from_iterator(j.ncols(), j.column_iter().map(|c| c.norm())),
            Jac::Sparse(s) => {
                let mut q = DVector::zeros(s.n);
                for (&c, &v) in s.col.iter().zip(&s.val) {
                    q[c] += v * v;
                }
                q.map(f64::sqrt)
            }
        }
    }

    /// Thin QR: `R` (`n × n`, `RᵀR = JᵀJ`) and the first n entries of `Qᵀf`
    /// ([`qr::factor`]).
    pub fn factor(&self, f: &DVector<f64>) -> (DMatrix<f64>, DVector<f64>) {
        match self {
            Jac::Dense(j) => qr::factor(j, f),
            Jac::Sparse(s) => qr::factor_sparse(s, f),
        }
    }

    /// The dense matrix (a copy for the sparse form; the final analysis only).
    pub fn to_dense(&self) -> std::borrow::Cow<'_, DMatrix<f64>> {
        match self {
            Jac::Dense(j) => std::borrow::Cow::Borrowed(j),
            Jac::Sparse(s) => std::borrow::Cow::Owned(s.to_dense()),
        }
    }

    /// Overwrite with `other`'s values (same form and shape; allocation reused).
    pub fn copy_from(&mut self, other: &Jac) {
        match (self, other) {
            (Jac::Dense(a), Jac::Dense(b)) => a.copy_from(b),
            (Jac::Sparse(a), Jac::Sparse(b)) if a.start == b.start => a.val.copy_from_slice(&b.val),
            (a, b) => *a = b.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    }

    /// Block-sparse rows (a shared column and one per band) plus a few random extra entries.
    fn sample(seed: &mut u64, bands: usize, per: usize) -> SparseRows {
        let n = bands + 1;
        let mut s = SparseRows {
            n,
            start: vec![0],
            col: Vec::new(),
            val: Vec::new(),
        };
        for b in 0..bands {
            for i in 0..per {
                let mut cols = vec![b + 1, n - 1];
                if i % 5 == 0 {
                    cols.insert(0, 0);
                }
                cols.sort_unstable();
                cols.dedup();
                for c in cols {
                    s.col.push(c);
                    s.val.push(lcg(seed));
                }
                s.start.push(s.col.len());
            }
        }
        s
    }

    #[test]
    fn lm_sparse_jacobian_matches_its_dense_form() {
        let mut seed = 7u64;
        let s = sample(&mut seed, 40, 9);
        let d = s.to_dense();
        let (js, jd) = (Jac::Sparse(s.clone()), Jac::Dense(d.clone()));
        let v = DVector::from_fn(d.nrows(), |_, _| lcg(&mut seed));
        let w = DVector::from_fn(d.ncols(), |_, _| lcg(&mut seed));
        assert!((js.tr_mul(&v) - jd.tr_mul(&v)).amax() <= 1e-14);
        assert!((js.mul(&w) - jd.mul(&w)).amax() <= 1e-14);
        assert!((js.col_norms() - jd.col_norms()).amax() <= 1e-14);
        assert_eq!(js.to_dense().into_owned(), d);
        // The factorisations agree up to row signs: RᵀR = JᵀJ and Rᵀ(Qᵀf) = Jᵀf.
        let (rs, qs) = js.factor(&v);
        let jtj = d.transpose() * &d;
        assert!((rs.transpose() * &rs - &jtj).amax() <= 1e-13 * jtj.amax());
        assert!((rs.transpose() * &qs - d.transpose() * &v).amax() <= 1e-13 * d.nrows() as f64);
        for c in 0..rs.ncols() {
            for r in c + 1..rs.nrows() {
                assert_eq!(rs[(r, c)], 0.0);
            }
        }
        // copy_from keeps the form and takes the values.
        let mut a = Jac::Sparse(SparseRows {
            val: vec![0.0; s.val.len()],
            ..s.clone()
        });
        a.copy_from(&js);
        assert_eq!(a, js);
    }
}
