//! The Cholesky factor of the immersed boundary's force system, kept packed.
//!
//! The force system `S` is dense, symmetric positive definite and of order `3 N` (`N`
//! Lagrangian points: 15 453 on the fine grid, so `S` alone is 1.9 GB). Its factor
//! `S = L L^T` is stored as the lower triangle only, column by column (`n (n + 1) / 2`
//! numbers, behind a two-number header `[FACTOR_FORMAT, n]`), which is also the form
//! it takes on disk: half the memory of a square matrix, and every solve reads each
//! entry of `L` once per triangular sweep.
//!
//! The factorisation itself is faer's dense Cholesky on the square matrix, done in the
//! buffer the system was assembled in; the lower triangle is then moved into packed
//! order in place and the buffer shrunk, so building never holds more than the square
//! matrix. The triangular solves are written here because no maintained Rust library
//! solves with packed storage: they are blocked, the update of the rows below a block
//! (forward) and the dot products above it (backward) run on all threads, and their
//! loops run at the CPU's full vector width ([`crate::wide!`]).

use crate::error::SolverError;
use faer::{MatMut, Par};
use rayon::prelude::*;
use std::sync::Arc;

/// Version of the packed layout (first number of the data).
pub const FACTOR_FORMAT: u64 = 1;

/// Columns per block of the triangular solves.
const BLOCK: usize = 128;

/// A lower Cholesky factor in packed column order, shared read-only (a cache can hold
/// the same data without a copy).
#[derive(Clone, Debug)]
pub struct PackedCholesky {
    data: Arc<Vec<f64>>,
    n: usize,
}

/// What a factorisation found.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct FactorStats {
    /// `max |S_ij - S_ji| / max |S_ii|` before symmetrisation.
    pub asymmetry: f64,
    /// `(max L_ii / min L_ii)^2`, a lower bound of the condition number of `S`.
    pub cond_lower_bound: f64,
}

/// Why a matrix could not be factorised or a stored factor not read.
#[derive(Clone, Debug, PartialEq)]
pub enum FactorError {
    NonFinite,
    NotPositiveDefinite { pivot: usize },
    BadData(&'static str),
}

/// Offset of column `j` of an order-`n` packed lower triangle (without the header).
#[inline(always)]
fn col_offset(n: usize, j: usize) -> usize {
    j * n - j * j.saturating_sub(1) / 2
}

impl PackedCholesky {
    /// The buffer to assemble an order-`n` matrix in: `2 + n^2` numbers, the matrix
    /// column-major from index 2 (see [`PackedCholesky::factor_in_place`]).
    pub fn square_buffer(n: usize) -> Vec<f64> {
        vec![0.0; 2 + n * n]
    }

    /// The square matrix of a [`PackedCholesky::square_buffer`].
    pub fn square_view(buf: &mut [f64], n: usize) -> MatMut<'_, f64> {
        MatMut::from_column_major_slice_mut(&mut buf[2..2 + n * n], n, n)
    }

    /// Symmetrises (the mean of `S` and `S^T`), factorises and packs the matrix held in
    /// `buf` (a [`PackedCholesky::square_buffer`]), reusing its memory. `pivot_tol`: a
    /// pivot `d` with `d^2 <= pivot_tol max |S_ii|` means `S` is numerically singular.
    pub fn factor_in_place(
        mut buf: Vec<f64>,
        n: usize,
        pivot_tol: f64,
        par: Par,
    ) -> Result<(PackedCholesky, FactorStats), FactorError> {
        assert_eq!(buf.len(), 2 + n * n, "square buffer length");
        let mut diag_max = 0.0f64;
        let mut asym = 0.0f64;
        {
            let mut s = Self::square_view(&mut buf, n);
            for j in 0..n {
                diag_max = diag_max.max(s[(j, j)].abs());
                for i in j + 1..n {
                    let (a, b) = (s[(i, j)], s[(j, i)]);
                    if !(a.is_finite() && b.is_finite()) {
                        return Err(FactorError::NonFinite);
                    }
                    asym = asym.max((a - b).abs());
                    s[(i, j)] = 0.5 * (a + b);
                }
            }
            if !diag_max.is_finite() {
                return Err(FactorError::NonFinite);
            }
            let req = faer::linalg::cholesky::llt::factor::cholesky_in_place_scratch::<f64>(
                n,
                par,
                Default::default(),
            );
            let mut mem = faer::dyn_stack::MemBuffer::new(req);
            faer::linalg::cholesky::llt::factor::cholesky_in_place(
                s.as_mut(),
                Default::default(),
                par,
                faer::dyn_stack::MemStack::new(&mut mem),
                Default::default(),
            )
            .map_err(|e| match e {
                faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index } => {
                    FactorError::NotPositiveDefinite { pivot: index }
                }
            })?;
        }
        // Pack: column j's rows j..n move from 2 + j n + j to 2 + col_offset(j), never
        // to the right, so moving the columns in order overwrites nothing still needed.
        for j in 0..n {
            let src = 2 + j * n + j;
            let dst = 2 + col_offset(n, j);
            buf.copy_within(src..src + (n - j), dst);
        }
        buf.truncate(2 + n * (n + 1) / 2);
        buf.shrink_to_fit();
        buf[0] = FACTOR_FORMAT as f64;
        buf[1] = n as f64;
        let f = PackedCholesky {
            data: Arc::new(buf),
            n,
        };
        let (mut dmin, mut dmax) = (f64::INFINITY, 0.0f64);
        for j in 0..n {
            let d = f.col(j)[0];
            if d.is_nan() || d * d <= pivot_tol * diag_max {
                return Err(FactorError::NotPositiveDefinite { pivot: j });
            }
            dmin = dmin.min(d);
            dmax = dmax.max(d);
        }
        let stats = FactorStats {
            asymmetry: if diag_max > 0.0 { asym / diag_max } else { 0.0 },
            cond_lower_bound: if n > 0 { (dmax / dmin).powi(2) } else { 1.0 },
        };
        Ok((f, stats))
    }

    /// A factor from its data (`[FACTOR_FORMAT, n, columns]`, as [`PackedCholesky::data`]
    /// gives it), checked: the header, the length, finite entries and a positive
    /// diagonal. Returns the factor and `(min L_ii, max L_ii)`.
    pub fn from_data(data: Vec<f64>, n: usize) -> Result<(PackedCholesky, f64, f64), FactorError> {
        if data.len() < 2 || data[0] != FACTOR_FORMAT as f64 {
            return Err(FactorError::BadData("format header"));
        }
        if data[1] != n as f64 {
            return Err(FactorError::BadData("size does not match the body"));
        }
        if data.len() != 2 + n * (n + 1) / 2 {
            return Err(FactorError::BadData("length"));
        }
        if !crate::fdm::all_finite(&data) {
            return Err(FactorError::BadData("non-finite entry"));
        }
        let f = PackedCholesky {
            data: Arc::new(data),
            n,
        };
        let (mut dmin, mut dmax) = (f64::INFINITY, 0.0f64);
        for j in 0..n {
            let d = f.col(j)[0];
            if d <= 0.0 {
                return Err(FactorError::BadData("non-positive diagonal"));
            }
            dmin = dmin.min(d);
            dmax = dmax.max(d);
        }
        Ok((f, dmin, dmax))
    }

    /// The order of the factor.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The whole data: `[FACTOR_FORMAT, n, L packed by columns (lower part)]`.
    pub fn data(&self) -> &Arc<Vec<f64>> {
        &self.data
    }

    /// Rows `j..n` of column `j` of `L`.
    #[inline]
    pub fn col(&self, j: usize) -> &[f64] {
        let o = 2 + col_offset(self.n, j);
        &self.data[o..o + (self.n - j)]
    }

    /// Solves `L L^T x = b` in place (`x` holds `b` on entry).
    pub fn solve_in_place(&self, x: &mut [f64]) -> Result<(), SolverError> {
        crate::error::check_len("packed solve", self.n, x.len())?;
        self.forward(x);
        self.backward(x);
        Ok(())
    }

    /// `L y = b` in place, by blocks of columns: the block's triangle, then the rows
    /// below it updated in parallel.
    fn forward(&self, x: &mut [f64]) {
        let n = self.n;
        let mut j0 = 0;
        while j0 < n {
            let j1 = (j0 + BLOCK).min(n);
            for j in j0..j1 {
                let c = self.col(j);
                x[j] /= c[0];
                let xj = x[j];
                axpy(&mut x[j + 1..j1], -xj, &c[1..j1 - j]);
            }
            let (head, tail) = x.split_at_mut(j1);
            let xb = &head[j0..j1];
            let rows = tail.len();
            if rows > 0 {
                let chunk = rows.div_ceil(rayon::current_num_threads()).max(512);
                tail.par_chunks_mut(chunk).enumerate().for_each(|(t, seg)| {
                    let r0 = j1 + t * chunk;
                    for (jj, &xj) in xb.iter().enumerate() {
                        let j = j0 + jj;
                        let c = self.col(j);
                        axpy(seg, -xj, &c[r0 - j..r0 - j + seg.len()]);
                    }
                });
            }
            j0 = j1;
        }
    }

    /// `L^T x = y` in place, by blocks of columns from the last: the dot products with
    /// the solved rows below the block in parallel, then the block's triangle.
    fn backward(&self, x: &mut [f64]) {
        let n = self.n;
        let nblocks = n.div_ceil(BLOCK);
        let mut part = [0.0f64; BLOCK];
        for b in (0..nblocks).rev() {
            let (j0, j1) = (b * BLOCK, ((b + 1) * BLOCK).min(n));
            let (head, tail) = x.split_at_mut(j1);
            let below: &[f64] = tail;
            let w = j1 - j0;
            part[..w].par_iter_mut().enumerate().for_each(|(jj, p)| {
                let j = j0 + jj;
                let c = self.col(j);
                *p = dot(&c[j1 - j..], below);
            });
            for jj in (0..w).rev() {
                let j = j0 + jj;
                let c = self.col(j);
                let inner = dot(&c[1..j1 - j], &head[j + 1..j1]);
                head[j] = (head[j] - part[jj] - inner) / c[0];
            }
        }
    }

    /// `y = L L^T x` (for tests and diagnostics).
    pub fn apply(&self, x: &[f64], y: &mut [f64]) {
        let n = self.n;
        let t: Vec<f64> = (0..n).map(|j| dot(self.col(j), &x[j..])).collect();
        y.iter_mut().for_each(|v| *v = 0.0);
        for (j, tj) in t.iter().enumerate() {
            axpy(&mut y[j..], *tj, self.col(j));
        }
    }
}

crate::wide! {
    /// `y += a x`.
    fn axpy(y: &mut [f64], a: f64, x: &[f64]) {
        for (y, x) in y.iter_mut().zip(x) {
            *y += a * x;
        }
    }
}

crate::wide! {
    /// `sum a_i b_i`, in eight interleaved partial sums (the same at every width).
    fn dot(a: &[f64], b: &[f64]) -> f64 {
        const W: usize = 8;
        let n = a.len().min(b.len());
        let mut acc = [0.0f64; W];
        let mut i = 0;
        while i + W <= n {
            let (x, y): ([f64; W], [f64; W]) =
                (a[i..i + W].try_into().unwrap(), b[i..i + W].try_into().unwrap());
            for l in 0..W {
                acc[l] += x[l] * y[l];
            }
            i += W;
        }
        let mut s = ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7]));
        while i < n {
            s += a[i] * b[i];
            i += 1;
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spd(n: usize, seed: u64) -> Vec<f64> {
        // S = A A^T + n I with a deterministic pseudo-random A.
        let mut state = seed;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        };
        let a: Vec<f64> = (0..n * n).map(|_| next()).collect();
        let mut buf = PackedCholesky::square_buffer(n);
        let mut s = PackedCholesky::square_view(&mut buf, n);
        for j in 0..n {
            for i in 0..n {
                let v: f64 = (0..n).map(|k| a[i + k * n] * a[j + k * n]).sum();
                s[(i, j)] = v + if i == j { n as f64 } else { 0.0 };
            }
        }
        buf
    }

    #[test]
    fn packed_solve_inverts_the_matrix_it_factorised() {
        // Orders around the block size, so every branch of the blocked sweeps runs.
        for n in [1, 2, 7, BLOCK - 1, BLOCK, BLOCK + 1, 2 * BLOCK + 37] {
            let buf = spd(n, n as u64);
            let s: Vec<f64> = buf[2..].to_vec();
            let (f, stats) = PackedCholesky::factor_in_place(buf, n, 1e-13, Par::Seq).unwrap();
            assert_eq!(f.data().len(), 2 + n * (n + 1) / 2);
            assert!(stats.asymmetry == 0.0 && stats.cond_lower_bound >= 1.0);
            let b: Vec<f64> = (0..n).map(|i| (i as f64 * 0.7).cos()).collect();
            let mut x = b.clone();
            f.solve_in_place(&mut x).unwrap();
            let res = (0..n)
                .map(|i| ((0..n).map(|j| s[i + j * n] * x[j]).sum::<f64>() - b[i]).abs())
                .fold(0.0, f64::max);
            assert!(res < 1e-12 * n as f64, "n = {n}: residual {res:.2e}");
            // apply() is S to round-off, and the data round-trips through from_data.
            let mut y = vec![0.0; n];
            f.apply(&x, &mut y);
            let err = y
                .iter()
                .zip(&b)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(err < 1e-12 * n as f64);
            let (g, dmin, dmax) = PackedCholesky::from_data(f.data().to_vec(), n).unwrap();
            assert!(dmin > 0.0 && dmax >= dmin);
            let mut x2 = b.clone();
            g.solve_in_place(&mut x2).unwrap();
            assert_eq!(x, x2);
        }
    }

    #[test]
    fn damaged_data_and_indefinite_matrices_are_refused() {
        let n = 5;
        let (f, _) = PackedCholesky::factor_in_place(spd(n, 3), n, 1e-13, Par::Seq).unwrap();
        let good = f.data().to_vec();
        let mut bad = good.clone();
        bad[0] = 9.0;
        assert_eq!(
            PackedCholesky::from_data(bad, n).unwrap_err(),
            FactorError::BadData("format header")
        );
        assert!(PackedCholesky::from_data(good.clone(), n + 1).is_err());
        assert!(PackedCholesky::from_data(good[..good.len() - 1].to_vec(), n).is_err());
        let mut nan = good.clone();
        nan[4] = f64::NAN;
        assert!(PackedCholesky::from_data(nan, n).is_err());
        let mut neg = good;
        neg[2] = -1.0;
        assert!(PackedCholesky::from_data(neg, n).is_err());
        let mut buf = PackedCholesky::square_buffer(2);
        buf[2..].copy_from_slice(&[1.0, 2.0, 2.0, 1.0]);
        assert!(matches!(
            PackedCholesky::factor_in_place(buf, 2, 1e-13, Par::Seq),
            Err(FactorError::NotPositiveDefinite { .. })
        ));
    }
}
