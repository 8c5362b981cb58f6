//! Fast-diagonalisation direct solver for the stream-function operator.
//!
//! On interior edges the edge Hodge Laplacian `Delta_1 = *1^-1 C^T *2 C + G_n *0^-1 G_n^T *1`
//! couples no two components and is, per component `c`, a Kronecker sum of 1-D
//! operators `L_d = B_d^-1 M_d` (`M_d` symmetric tridiagonal, `B_d` diagonal):
//! * along `d = c` (edges at cell centres, `n_c` entries): the gauge part,
//!   `B = diag(1/h)`, `M = W1 D0 W0^-1 D0^T W1` with `W1 = diag(1/h)`, `W0 = diag(hs)` on
//!   interior nodes (the gauge potential vanishes on boundary nodes);
//! * along `d != c` (edges at interior nodes, `n_d - 1` entries): the node second
//!   difference with zero end values, `B = diag(hs)`, `M = tridiag(-1/h_{j-1},
//!   1/h_{j-1} + 1/h_j, -1/h_j)`.
//!
//! `*1 = B_x (x) B_y (x) B_z`, so the operator solved here,
//! `K(a, b) = *1 Delta_1 (a + b Delta_1)` (with the Coulomb gauge term, the
//! Crank-Nicolson stream-function operator `C^T A C + gauge` for `a = 1/dt`,
//! `b = nu beta`), has the exact inverse
//! `K^-1 = V diag(1 / (lambda (a + b lambda))) V^T`, `V = V_x (x) V_y (x) V_z`,
//! where `M_d V_d = B_d V_d Lambda_d`, `V_d^T B_d V_d = I` (1-D generalised symmetric
//! eigenproblems) and `lambda = lambda_x + lambda_y + lambda_z > 0`.
//!
//! The solve diagonalises x and y only (dense products with `V_x^T`, `V_y^T`, then
//! `V_y`, `V_x`: faer, BLAS-3, threads by rayon) and, for every spectral pair
//! `(p, q)`, solves the z-lines exactly with two tridiagonal (Thomas) sweeps, using
//! `*1 Delta_1 (a + b Delta_1) = T1 B_z^-1 T2` on a line with
//! `T1 = mu B_z + M_z`, `T2 = (a + b mu) B_z + b M_z`, `mu = lambda_x + lambda_y`.
//! Cost `O(N (n_x + n_y))` flops, no iterations, exact to round-off.
//!
//! Inputs and outputs may be restricted to sub-blocks (a [`Layout`] inside the
//! interior edges, e.g. [`Layout::box_edges`]) and batched over many right-hand
//! sides; a restriction only drops rows of the 1-D eigenvector matrices (and, along z,
//! embeds or extracts the box range of the lines), so the
//! restricted solve is exactly `R_out K^-1 R_in^T`.

#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::error::{check_len, require, SolverError};
use crate::operators::{Layout, Operators};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par, Side};
use rayon::prelude::*;

/// Coefficients of `K(a, b) = *1 Delta_1 (a + b Delta_1)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KCoef {
    pub a: f64,
    pub b: f64,
}

impl KCoef {
    /// The implicit operator of a Crank-Nicolson-type stage:
    /// `(1/dt) *1 Delta_1 (1 + dt nu beta Delta_1)`, i.e. `a = 1/dt`, `b = nu beta`.
    pub fn implicit_stage(dt: f64, nu: f64, beta: f64) -> KCoef {
        KCoef {
            a: 1.0 / dt,
            b: nu * beta,
        }
    }
    /// The Poisson operator `*1 Delta_1`.
    pub fn poisson() -> KCoef {
        KCoef { a: 1.0, b: 0.0 }
    }
}

/// Options of the solver.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FdmParams {
    /// Check the solution for NaN/inf and return [`SolverError::NonFinite`].
    pub check_finite: bool,
    /// Threads (0 = rayon's global pool size).
    pub threads: usize,
}

impl Default for FdmParams {
    fn default() -> Self {
        FdmParams {
            check_finite: true,
            threads: 0,
        }
    }
}

/// What a solve did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SolveInfo {
    /// Floating-point operations of the dense transforms.
    pub flops: f64,
    /// Number of right-hand sides.
    pub rhs: usize,
}

/// One axis of one component: eigenpairs of `M v = lambda B v` and the operator itself.
#[derive(Clone, Debug)]
pub struct Axis1d {
    /// Eigenvalues (ascending, >= 0).
    pub lambda: Vec<f64>,
    /// Eigenvectors as columns, `V^T B V = I`.
    pub v: Mat<f64>,
    /// `V^T`, stored for contiguous access.
    pub vt: Mat<f64>,
    /// The dense 1-D operator `B^-1 M` (for applying `Delta_1`).
    pub l: Mat<f64>,
    /// Diagonal of `B`.
    pub b: Vec<f64>,
    /// Diagonal and first off-diagonal of the tridiagonal `M`.
    pub m_diag: Vec<f64>,
    pub m_off: Vec<f64>,
}

impl Axis1d {
    fn new(m_diag: &[f64], m_off: &[f64], b: Vec<f64>) -> Result<Axis1d, SolverError> {
        let n = b.len();
        let m = |i: usize, j: usize| {
            if i == j {
                m_diag[i]
            } else if i + 1 == j {
                m_off[i]
            } else if j + 1 == i {
                m_off[j]
            } else {
                0.0
            }
        };
        let w = Mat::from_fn(n, n, |i, j| m(i, j) / (b[i] * b[j]).sqrt());
        let evd = w
            .self_adjoint_eigen(Side::Lower)
            .map_err(|_| SolverError::Factorisation {
                what: "1-D eigenproblem",
            })?;
        let s = evd.S().column_vector();
        let lambda: Vec<f64> = (0..n).map(|i| s[i].max(0.0)).collect();
        let u = evd.U();
        let v = Mat::from_fn(n, n, |i, j| u[(i, j)] / b[i].sqrt());
        let vt = v.transpose().to_owned();
        let l = Mat::from_fn(n, n, |i, j| m(i, j) / b[i]);
        Ok(Axis1d {
            lambda,
            v,
            vt,
            l,
            b,
            m_diag: m_diag.to_vec(),
            m_off: m_off.to_vec(),
        })
    }
}

/// The fast-diagonalisation solver of `K(a, b)` on the interior edges of a grid.
/// Immutable after construction (shareable between threads); buffers live in an
/// [`FdmWorkspace`].
#[derive(Clone, Debug)]
pub struct FdmSolver {
    /// `axes[c][d]`: component `c`, axis `d`.
    pub axes: [[Axis1d; 3]; 3],
    /// The interior-edge layout the solver works on.
    pub layout: Layout,
    pub params: FdmParams,
}

/// Work arrays of a solve, sized once for given input/output layouts and batch size.
#[derive(Clone, Debug)]
pub struct FdmWorkspace {
    buf: [Vec<f64>; 3],
    rhs: usize,
}

impl FdmWorkspace {
    /// Buffers for solves of up to `rhs` right-hand sides at once.
    pub fn new(solver: &FdmSolver, rhs: usize) -> FdmWorkspace {
        let m = solver.layout.blocks.iter().map(|b| b.len()).max().unwrap() * rhs.max(1);
        FdmWorkspace {
            buf: [vec![0.0; m], vec![0.0; m], vec![0.0; m]],
            rhs: rhs.max(1),
        }
    }
    /// Largest batch these buffers hold.
    pub fn max_rhs(&self) -> usize {
        self.rhs
    }
}

/// `dst = A . src` along axis `d` of the x-fastest array `src` of shape `[s0, s1, s2]`
/// times `m` (slowest). `A` is `p x s_d`; `dst` has `s_d` replaced by `p`.
///
/// Threads split the products into independent blocks, each a sequential faer
/// product (faer's own threaded path allocates; this one does not).
fn apply_axis(
    a: MatRef<'_, f64>,
    d: usize,
    src: &[f64],
    shape: [usize; 3],
    m: usize,
    dst: &mut [f64],
    accum: bool,
    par: Par,
) {
    let p = a.nrows();
    let q = a.ncols();
    debug_assert_eq!(shape[d], q);
    let mut out = shape;
    out[d] = p;
    let n_in = shape[0] * shape[1] * shape[2] * m;
    let n_out = out[0] * out[1] * out[2] * m;
    let src = &src[..n_in];
    let dst = &mut dst[..n_out];
    let acc = if accum { Accum::Add } else { Accum::Replace };
    let threaded = !matches!(par, Par::Seq);
    let pieces = if threaded {
        4 * rayon::current_num_threads()
    } else {
        1
    };
    match d {
        0 => {
            // dst (p x cols) = A (p x q) . src (q x cols), split by columns.
            let cols = shape[1] * shape[2] * m;
            let per = cols.div_ceil(pieces).max(1);
            let f = |(y, x): (&mut [f64], &[f64])| {
                let cc = x.len() / q;
                let x = MatRef::from_column_major_slice(x, q, cc);
                let y = MatMut::from_column_major_slice_mut(y, p, cc);
                matmul(y, acc, a, x, 1.0, Par::Seq);
            };
            if threaded {
                dst.par_chunks_mut(per * p)
                    .zip(src.par_chunks(per * q))
                    .for_each(f);
            } else {
                dst.chunks_mut(per * p).zip(src.chunks(per * q)).for_each(f);
            }
        }
        1 => {
            let s0 = shape[0];
            let f = |(y, x): (&mut [f64], &[f64])| {
                let x = MatRef::from_column_major_slice(x, s0, q);
                let y = MatMut::from_column_major_slice_mut(y, s0, p);
                matmul(y, acc, x, a.transpose(), 1.0, Par::Seq);
            };
            if threaded {
                dst.par_chunks_mut(s0 * p)
                    .zip(src.par_chunks(s0 * q))
                    .for_each(f);
            } else {
                dst.chunks_mut(s0 * p).zip(src.chunks(s0 * q)).for_each(f);
            }
        }
        _ => {
            // dst (rows x p) = src (rows x q) . A^T, split by rows.
            let rows = shape[0] * shape[1];
            let min_rows = rows.div_ceil(pieces).max(16);
            for (y, x) in dst.chunks_mut(rows * p).zip(src.chunks(rows * q)) {
                let x = MatRef::from_column_major_slice(x, rows, q);
                let y = MatMut::from_column_major_slice_mut(y, rows, p);
                rows_product(y, x, a, acc, min_rows, threaded);
            }
        }
    }
}

/// `y = x . a^T` by halving the rows until blocks are small, in parallel.
fn rows_product(
    y: MatMut<'_, f64>,
    x: MatRef<'_, f64>,
    a: MatRef<'_, f64>,
    acc: Accum,
    min_rows: usize,
    threaded: bool,
) {
    let rows = x.nrows();
    if !threaded || rows <= min_rows {
        matmul(y, acc, x, a.transpose(), 1.0, Par::Seq);
        return;
    }
    let h = rows / 2;
    let (y0, y1) = y.split_at_row_mut(h);
    let (x0, x1) = x.split_at_row(h);
    rayon::join(
        || rows_product(y0, x0, a, acc, min_rows, true),
        || rows_product(y1, x1, a, acc, min_rows, true),
    );
}

/// The cheaper of the two orders (x then y, or y then x) of transforming the first
/// two axes of `from` into `to` (the z extent is carried along); returns the order
/// and its flops.
fn best_order2(from: [usize; 3], to: [usize; 3]) -> ([usize; 2], f64) {
    let cost = |first: usize, second: usize| {
        let mut s = from.map(|x| x as f64);
        let mut c = 2.0 * s[0] * s[1] * s[2] * to[first] as f64;
        s[first] = to[first] as f64;
        c += 2.0 * s[0] * s[1] * s[2] * to[second] as f64;
        c
    };
    let (c01, c10) = (cost(0, 1), cost(1, 0));
    if c01 <= c10 {
        ([0, 1], c01)
    } else {
        ([1, 0], c10)
    }
}

/// Copies z-planes `lo..lo+n` of `src` (`nz` planes per right-hand side) into `dst`.
fn restrict_z(
    src: &[f64],
    dst: &mut [f64],
    plane: usize,
    nz: usize,
    lo: usize,
    n: usize,
    m: usize,
) {
    for r in 0..m {
        for k in 0..n {
            let s = (r * nz + lo + k) * plane;
            let d = (r * n + k) * plane;
            dst[d..d + plane].copy_from_slice(&src[s..s + plane]);
        }
    }
}

/// Solves, for every spectral pair `(p, q)` of the x-y planes of `data` (shape
/// `[n0, n1, n2]`), the z-line problem `T1 B^-1 T2 x = r` in place:
/// `T1 = mu B + M`, `T2 = (a + b mu) B + b M`, `mu = lx[p] + ly[q]` (Thomas
/// algorithm, one x-row of lines at a time, vectorised along x); `cp` is scratch.
fn line_solves(
    coef: KCoef,
    lx: &[f64],
    ly: &[f64],
    az: &Axis1d,
    n: [usize; 3],
    data: &mut [f64],
    cp: &mut [f64],
) {
    let plane = n[0] * n[1];
    let (n0, nz) = (n[0], n[2]);
    let (bz, md, mo) = (&az.b, &az.m_diag, &az.m_off);
    let data_ptr = SyncPtr(data.as_mut_ptr());
    let cp_ptr = SyncPtr(cp.as_mut_ptr());
    let (a, b) = (coef.a, coef.b);
    (0..n[1]).into_par_iter().for_each(|q| {
        // Safety: row q of every plane is touched by this iteration only.
        let at = |p: &SyncPtr, k: usize| unsafe {
            std::slice::from_raw_parts_mut(p.get().add(k * plane + q * n0), n0)
        };
        let lx = &lx[..n0];
        let lq = ly[q];
        let mo_at = |k: usize| if k + 1 < nz { mo[k] } else { 0.0 };
        // T1 x = r: forward elimination (cp holds the modified super-diagonal).
        {
            let (d, c) = (at(&data_ptr, 0), at(&cp_ptr, 0));
            let (b0, m0, on) = (bz[0], md[0], mo_at(0));
            for ((d, c), l) in d.iter_mut().zip(c.iter_mut()).zip(lx) {
                let inv = 1.0 / ((l + lq) * b0 + m0);
                *c = on * inv;
                *d *= inv;
            }
        }
        for k in 1..nz {
            let (d, c) = (at(&data_ptr, k), at(&cp_ptr, k));
            let (dp, cpp) = (at(&data_ptr, k - 1), at(&cp_ptr, k - 1));
            let (o, on, bk, mk) = (mo[k - 1], mo_at(k), bz[k], md[k]);
            for ((((d, c), l), dp), cpp) in d
                .iter_mut()
                .zip(c.iter_mut())
                .zip(lx)
                .zip(dp.iter())
                .zip(cpp.iter())
            {
                let inv = 1.0 / ((l + lq) * bk + mk - o * cpp);
                *c = on * inv;
                *d = (*d - o * dp) * inv;
            }
        }
        for k in (0..nz - 1).rev() {
            let (d, c, dn) = (at(&data_ptr, k), at(&cp_ptr, k), at(&data_ptr, k + 1));
            for ((d, c), dn) in d.iter_mut().zip(c.iter()).zip(dn.iter()) {
                *d -= c * dn;
            }
        }
        // Multiply by B, then T2 x = r.
        {
            let (d, c) = (at(&data_ptr, 0), at(&cp_ptr, 0));
            let (b0, m0, on) = (bz[0], b * md[0], b * mo_at(0));
            for ((d, c), l) in d.iter_mut().zip(c.iter_mut()).zip(lx) {
                let inv = 1.0 / ((a + b * (l + lq)) * b0 + m0);
                *c = on * inv;
                *d *= b0 * inv;
            }
        }
        for k in 1..nz {
            let (d, c) = (at(&data_ptr, k), at(&cp_ptr, k));
            let (dp, cpp) = (at(&data_ptr, k - 1), at(&cp_ptr, k - 1));
            let (o, on, bk, mk) = (b * mo[k - 1], b * mo_at(k), bz[k], b * md[k]);
            for ((((d, c), l), dp), cpp) in d
                .iter_mut()
                .zip(c.iter_mut())
                .zip(lx)
                .zip(dp.iter())
                .zip(cpp.iter())
            {
                let inv = 1.0 / ((a + b * (l + lq)) * bk + mk - o * cpp);
                *c = on * inv;
                *d = (*d * bk - o * dp) * inv;
            }
        }
        for k in (0..nz - 1).rev() {
            let (d, c, dn) = (at(&data_ptr, k), at(&cp_ptr, k), at(&data_ptr, k + 1));
            for ((d, c), dn) in d.iter_mut().zip(c.iter()).zip(dn.iter()) {
                *d -= c * dn;
            }
        }
    });
}

/// A raw pointer shared by the line-solve rows (each writes a disjoint range).
#[derive(Clone, Copy)]
struct SyncPtr(*mut f64);
unsafe impl Send for SyncPtr {}
unsafe impl Sync for SyncPtr {}
impl SyncPtr {
    fn get(&self) -> *mut f64 {
        self.0
    }
}

impl FdmSolver {
    /// Builds the 1-D eigendecompositions of every component and axis.
    pub fn new(ops: &Operators, params: FdmParams) -> Result<FdmSolver, SolverError> {
        let n = ops.n;
        for d in 0..3 {
            require(
                n[d] >= 2,
                "cells per axis",
                n[d] as f64,
                "must be at least 2",
            )?;
        }
        let mut axes: Vec<[Axis1d; 3]> = Vec::with_capacity(3);
        for c in 0..3 {
            let mut per: Vec<Axis1d> = Vec::with_capacity(3);
            for d in 0..3 {
                let h = ops.widths(d);
                let hs = ops.dual_widths(d);
                let nd = n[d];
                let ax = if d == c {
                    // Gauge part along the edge direction (cell-centred).
                    let diag: Vec<f64> = (0..nd)
                        .map(|i| {
                            let mut v = 0.0;
                            if i >= 1 {
                                v += 1.0 / hs[i];
                            }
                            if i + 1 < nd {
                                v += 1.0 / hs[i + 1];
                            }
                            v / (h[i] * h[i])
                        })
                        .collect();
                    let off: Vec<f64> = (0..nd - 1)
                        .map(|i| -1.0 / (h[i] * h[i + 1] * hs[i + 1]))
                        .collect();
                    Axis1d::new(&diag, &off, h.iter().map(|x| 1.0 / x).collect())?
                } else {
                    // Node second difference with zero values on the boundary nodes.
                    let m = nd - 1;
                    let diag: Vec<f64> = (0..m).map(|k| 1.0 / h[k] + 1.0 / h[k + 1]).collect();
                    let off: Vec<f64> = (0..m.saturating_sub(1)).map(|k| -1.0 / h[k + 1]).collect();
                    Axis1d::new(&diag, &off, (1..nd).map(|j| hs[j]).collect())?
                };
                per.push(ax);
            }
            axes.push(per.try_into().unwrap());
        }
        Ok(FdmSolver {
            axes: axes.try_into().unwrap(),
            layout: ops.edges,
            params,
        })
    }

    fn par(&self) -> Par {
        Par::rayon(self.params.threads)
    }

    /// Smallest eigenvalue of `Delta_1` over all components (> 0).
    pub fn min_eigenvalue(&self) -> f64 {
        (0..3)
            .map(|c| (0..3).map(|d| self.axes[c][d].lambda[0]).sum::<f64>())
            .fold(f64::INFINITY, f64::min)
    }

    /// Largest eigenvalue of `Delta_1` over all components.
    pub fn max_eigenvalue(&self) -> f64 {
        (0..3)
            .map(|c| {
                (0..3)
                    .map(|d| *self.axes[c][d].lambda.last().unwrap())
                    .sum::<f64>()
            })
            .fold(0.0, f64::max)
    }

    /// Interior-index ranges of block `c` of a layout inside the interior edges.
    fn ranges(&self, l: &Layout, c: usize) -> Result<([usize; 3], [usize; 3]), SolverError> {
        let full = &self.layout.blocks[c];
        let b = &l.blocks[c];
        let mut lo = [0; 3];
        for d in 0..3 {
            if b.origin[d] < full.origin[d]
                || b.origin[d] + b.shape[d] > full.origin[d] + full.shape[d]
            {
                return Err(SolverError::ShapeMismatch {
                    what: "layout block outside the interior edges",
                    expected: full.shape[d],
                    got: b.origin[d] + b.shape[d],
                });
            }
            lo[d] = b.origin[d] - full.origin[d];
        }
        Ok((lo, b.shape))
    }

    /// `out = R_out K(a, b)^-1 R_in^T rhs` for `m` right-hand sides.
    ///
    /// `rhs` holds `m` vectors of layout `in_l` one after the other (each with its
    /// three components in order), `out` `m` vectors of layout `out_l`; both layouts
    /// must lie inside the interior edges (e.g. [`FdmSolver::layout`] itself, or
    /// [`Layout::box_edges`]). Entries of the full right-hand side outside `in_l` are
    /// taken as zero. Does not allocate.
    ///
    /// Per component: dense transforms `V^T` along x and y (restricted to the input
    /// rows), then along z, per spectral pair `(p, q)` with `mu = lambda_x + lambda_y`,
    /// the line problem `T1 B_z^-1 T2 s = r` with the tridiagonals
    /// `T1 = mu B_z + M_z`, `T2 = (a + b mu) B_z + b M_z` (two Thomas sweeps, exact),
    /// then `V` along y and x (restricted to the output rows).
    pub fn solve_blocks(
        &self,
        coef: KCoef,
        in_l: &Layout,
        rhs: &[f64],
        out_l: &Layout,
        out: &mut [f64],
        m: usize,
        work: &mut FdmWorkspace,
    ) -> Result<SolveInfo, SolverError> {
        check_len("solve right-hand side", in_l.len * m, rhs.len())?;
        check_len("solve output", out_l.len * m, out.len())?;
        require(
            m >= 1 && m <= work.rhs,
            "batch size",
            m as f64,
            "must be in 1..=workspace max_rhs",
        )?;
        require(
            coef.a >= 0.0 && coef.b >= 0.0 && coef.a + coef.b > 0.0,
            "K coefficients",
            coef.a,
            "need a, b >= 0, not both 0",
        )?;
        let par = self.par();
        let mut flops = 0.0;
        for c in 0..3 {
            let (ilo, ishape) = self.ranges(in_l, c)?;
            let (olo, oshape) = self.ranges(out_l, c)?;
            let full = self.layout.blocks[c].shape;
            let ax = &self.axes[c];
            let [b0, b1, b2] = &mut work.buf;
            let ilen = ishape[0] * ishape[1] * ishape[2];
            let olen = oshape[0] * oshape[1] * oshape[2];
            let in_off = in_l.blocks[c].offset;
            let out_off = out_l.blocks[c].offset;
            if m > 1 {
                flops += self.component_batch(coef, c, in_l, rhs, out_l, out, m, work, par);
                continue;
            }
            let direct = m == 1;
            // (1) Forward V^T along x and y; the data ends in b1 with shape
            // [n0, n1, ishape2] x m.
            let mid = [full[0], full[1], ishape[2]];
            let (order, f1) = best_order2(ishape, mid);
            {
                let src: &[f64] = if direct {
                    &rhs[in_off..in_off + ilen]
                } else {
                    for r in 0..m {
                        let s = r * in_l.len + in_off;
                        b1[r * ilen..(r + 1) * ilen].copy_from_slice(&rhs[s..s + ilen]);
                    }
                    &b1[..]
                };
                let mut shape = ishape;
                let d = order[0];
                let a = ax[d].vt.as_ref().submatrix(0, ilo[d], full[d], ishape[d]);
                apply_axis(a, d, src, shape, m, b0, false, par);
                shape[d] = full[d];
                let d = order[1];
                let a = ax[d].vt.as_ref().submatrix(0, ilo[d], full[d], ishape[d]);
                apply_axis(a, d, b0, shape, m, b1, false, par);
            }
            // (2) Embed the z-range into full lines (b1 -> b0 if restricted).
            let plane = full[0] * full[1];
            let zfull = ishape[2] == full[2];
            let (lines, scratch): (&mut [f64], &mut [f64]) = if zfull {
                (&mut b1[..plane * full[2] * m], &mut b0[..])
            } else {
                let dst = &mut b0[..plane * full[2] * m];
                dst.fill(0.0);
                for r in 0..m {
                    for k in 0..ishape[2] {
                        let sidx = (r * ishape[2] + k) * plane;
                        let didx = (r * full[2] + ilo[2] + k) * plane;
                        dst[didx..didx + plane].copy_from_slice(&b1[sidx..sidx + plane]);
                    }
                }
                (dst, &mut b2[..])
            };
            // (3) Tridiagonal line solves along z, per right-hand side.
            let (lx, ly) = (&ax[0].lambda, &ax[1].lambda);
            let az = &ax[2];
            for r in 0..m {
                let block = &mut lines[r * plane * full[2]..(r + 1) * plane * full[2]];
                let cp = &mut scratch[r * plane * full[2]..(r + 1) * plane * full[2]];
                line_solves(coef, lx, ly, az, full, block, cp);
            }
            flops += (16.0 * plane as f64 * full[2] as f64) * m as f64;
            // (4) Restrict the z-range to the output (into b2 or b1), then V along y, x.
            let (order2, f2) = best_order2([full[0], full[1], oshape[2]], oshape);
            {
                let zout_full = oshape[2] == full[2];
                let (src, free_a, free_b): (&[f64], &mut [f64], &mut [f64]) = if zfull {
                    // Data in b1; b0 is scratch (cp), b2 free.
                    if zout_full {
                        (&b1[..], &mut b0[..], &mut b2[..])
                    } else {
                        restrict_z(&b1[..], b2, plane, full[2], olo[2], oshape[2], m);
                        (&b2[..], &mut b0[..], &mut b1[..])
                    }
                } else {
                    // Data in b0; b2 is scratch, b1 free.
                    if zout_full {
                        (&b0[..], &mut b1[..], &mut b2[..])
                    } else {
                        restrict_z(&b0[..], b1, plane, full[2], olo[2], oshape[2], m);
                        (&b1[..], &mut b2[..], &mut b0[..])
                    }
                };
                let mut shape = [full[0], full[1], oshape[2]];
                let d = order2[0];
                let a = ax[d].v.as_ref().submatrix(olo[d], 0, oshape[d], full[d]);
                apply_axis(a, d, src, shape, m, free_a, false, par);
                shape[d] = oshape[d];
                let d = order2[1];
                let a = ax[d].v.as_ref().submatrix(olo[d], 0, oshape[d], full[d]);
                if direct {
                    apply_axis(
                        a,
                        d,
                        free_a,
                        shape,
                        m,
                        &mut out[out_off..out_off + olen],
                        false,
                        par,
                    );
                } else {
                    apply_axis(a, d, free_a, shape, m, free_b, false, par);
                    for r in 0..m {
                        let s = r * out_l.len + out_off;
                        out[s..s + olen].copy_from_slice(&free_b[r * olen..(r + 1) * olen]);
                    }
                }
            }
            flops += (f1 + f2) * m as f64;
        }
        if self.params.check_finite && out.iter().any(|x| !x.is_finite()) {
            return Err(SolverError::NonFinite {
                field: "K^-1 solution",
                step: 0,
                time: f64::NAN,
            });
        }
        Ok(SolveInfo { flops, rhs: m })
    }

    /// Component `c` of a batched solve (`m > 1`): the x transforms act on the whole
    /// batch (box-sized data), the y transforms and z-line solves one right-hand side
    /// at a time so that the full-size intermediates stay in cache. Returns the flops.
    fn component_batch(
        &self,
        coef: KCoef,
        c: usize,
        in_l: &Layout,
        rhs: &[f64],
        out_l: &Layout,
        out: &mut [f64],
        m: usize,
        work: &mut FdmWorkspace,
        par: Par,
    ) -> f64 {
        let (ilo, ishape) = self.ranges(in_l, c).expect("checked by the caller");
        let (olo, oshape) = self.ranges(out_l, c).expect("checked by the caller");
        let full = self.layout.blocks[c].shape;
        let ax = &self.axes[c];
        let [b0, b1, b2] = &mut work.buf;
        let ilen = ishape[0] * ishape[1] * ishape[2];
        let olen = oshape[0] * oshape[1] * oshape[2];
        let (in_off, out_off) = (in_l.blocks[c].offset, out_l.blocks[c].offset);
        let plane = full[0] * full[1];
        let nfull = plane * full[2];
        // Gather, then V_x^T on the whole batch: b1 -> b0, shape [n0, i1, i2] x m.
        for r in 0..m {
            let s = r * in_l.len + in_off;
            b1[r * ilen..(r + 1) * ilen].copy_from_slice(&rhs[s..s + ilen]);
        }
        let a = ax[0].vt.as_ref().submatrix(0, ilo[0], full[0], ishape[0]);
        apply_axis(a, 0, b1, ishape, m, b0, false, par);
        let mut flops = 2.0 * (full[0] * ilen * m) as f64;
        let s_in = [full[0], ishape[1], ishape[2]];
        let len_in = s_in[0] * s_in[1] * s_in[2];
        let s_out = [full[0], oshape[1], oshape[2]];
        let len_out = s_out[0] * s_out[1] * s_out[2];
        let (t1, rest) = b2.split_at_mut(nfull);
        let (t2, rest) = rest.split_at_mut(nfull);
        let t3 = &mut rest[..nfull];
        for r in 0..m {
            // V_y^T: [n0, i1, i2] -> [n0, n1, i2] (t1), embed into full lines (t2).
            let ay = ax[1].vt.as_ref().submatrix(0, ilo[1], full[1], ishape[1]);
            apply_axis(
                ay,
                1,
                &b0[r * len_in..(r + 1) * len_in],
                s_in,
                1,
                t1,
                false,
                par,
            );
            t2.fill(0.0);
            t2[ilo[2] * plane..(ilo[2] + ishape[2]) * plane]
                .copy_from_slice(&t1[..plane * ishape[2]]);
            line_solves(coef, &ax[0].lambda, &ax[1].lambda, &ax[2], full, t2, t3);
            // Restrict the z-range, V_y: [n0, n1, o2] -> [n0, o1, o2] into b1 slot r.
            let zr = &t2[olo[2] * plane..(olo[2] + oshape[2]) * plane];
            let ay = ax[1].v.as_ref().submatrix(olo[1], 0, oshape[1], full[1]);
            apply_axis(
                ay,
                1,
                zr,
                [full[0], full[1], oshape[2]],
                1,
                &mut b1[r * len_out..(r + 1) * len_out],
                false,
                par,
            );
        }
        flops += m as f64
            * (2.0 * (full[0] * ishape[1] * ishape[2] * full[1]) as f64
                + 16.0 * nfull as f64
                + 2.0 * (full[0] * full[1] * oshape[2] * oshape[1]) as f64);
        // V_x on the whole batch: b1 -> b0, then scatter.
        let a = ax[0].v.as_ref().submatrix(olo[0], 0, oshape[0], full[0]);
        apply_axis(a, 0, b1, s_out, m, b0, false, par);
        flops += 2.0 * (oshape[0] * len_out * m) as f64;
        for r in 0..m {
            let s = r * out_l.len + out_off;
            out[s..s + olen].copy_from_slice(&b0[r * olen..(r + 1) * olen]);
        }
        flops
    }

    /// `out = K(a, b)^-1 rhs` on all interior edges (one right-hand side).
    pub fn solve(
        &self,
        coef: KCoef,
        rhs: &[f64],
        out: &mut [f64],
        work: &mut FdmWorkspace,
    ) -> Result<SolveInfo, SolverError> {
        self.solve_blocks(coef, &self.layout, rhs, &self.layout, out, 1, work)
    }

    /// `out = K^-1 R^T rhs`: a right-hand side given only on the box edges `box_l`
    /// (zero elsewhere), the solution on all interior edges. About half the cost
    /// of [`FdmSolver::solve`].
    pub fn solve_from_box(
        &self,
        coef: KCoef,
        box_l: &Layout,
        rhs: &[f64],
        out: &mut [f64],
        work: &mut FdmWorkspace,
    ) -> Result<SolveInfo, SolverError> {
        self.solve_blocks(coef, box_l, rhs, &self.layout, out, 1, work)
    }

    /// `out_j = R K^-1 R^T rhs_j`, `j < m`: `m` right-hand sides on the box edges
    /// `box_l`, solutions on the same box edges (the building block of the
    /// immersed-boundary matrix `Q = E C K^-1 C^T H`). `rhs` and `out` are
    /// `m` consecutive vectors of layout `box_l` (column-major `len x m`).
    pub fn solve_box_batch(
        &self,
        coef: KCoef,
        box_l: &Layout,
        rhs: &[f64],
        out: &mut [f64],
        m: usize,
        work: &mut FdmWorkspace,
    ) -> Result<SolveInfo, SolverError> {
        self.solve_blocks(coef, box_l, rhs, box_l, out, m, work)
    }

    /// `out = Delta_1 s` (the separable edge Laplacian), on all interior edges.
    pub fn apply_laplacian(&self, s: &[f64], out: &mut [f64]) -> Result<(), SolverError> {
        check_len("Laplacian input", self.layout.len, s.len())?;
        check_len("Laplacian output", self.layout.len, out.len())?;
        let par = self.par();
        for c in 0..3 {
            let b = &self.layout.blocks[c];
            let sc = &s[b.offset..b.offset + b.len()];
            let oc = &mut out[b.offset..b.offset + b.len()];
            for d in 0..3 {
                apply_axis(
                    self.axes[c][d].l.as_ref(),
                    d,
                    sc,
                    b.shape,
                    1,
                    oc,
                    d > 0,
                    par,
                );
            }
        }
        Ok(())
    }

    /// `out = K(a, b) s = *1 Delta_1 (a s + b Delta_1 s)`, using `tmp` (interior-edge
    /// length) as scratch.
    pub fn apply_k(
        &self,
        coef: KCoef,
        s: &[f64],
        out: &mut [f64],
        tmp: &mut [f64],
        ops: &Operators,
    ) -> Result<(), SolverError> {
        self.apply_laplacian(s, tmp)?;
        for (t, x) in tmp.iter_mut().zip(s) {
            *t = coef.a * x + coef.b * *t;
        }
        self.apply_laplacian(tmp, out)?;
        ops.star1(out);
        Ok(())
    }
}
