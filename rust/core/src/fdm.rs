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
//! eigenproblems) and `lambda = lambda_x + lambda_y + lambda_z > 0`. Applying `V^T`
//! and `V` is six dense matrix products along the axes (faer, BLAS-3, threads by
//! rayon): `O(N (n_x + n_y + n_z))` flops, no iterations.
//!
//! Inputs and outputs may be restricted to sub-blocks (a [`Layout`] inside the
//! interior edges, e.g. [`Layout::box_edges`]) and batched over many right-hand
//! sides; a restriction only drops rows of the 1-D eigenvector matrices, so the
//! restricted solve is exactly `R_out K^-1 R_in^T`.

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
        KCoef { a: 1.0 / dt, b: nu * beta }
    }
    /// The Poisson operator `*1 Delta_1`.
    pub fn poisson() -> KCoef {
        KCoef { a: 1.0, b: 0.0 }
    }
    /// `1 / (lambda (a + b lambda))`.
    #[inline(always)]
    fn inv(&self, lambda: f64) -> f64 {
        1.0 / (lambda * (self.a + self.b * lambda))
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
        FdmParams { check_finite: true, threads: 0 }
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
        let evd = w.self_adjoint_eigen(Side::Lower).map_err(|_| SolverError::Factorisation { what: "1-D eigenproblem" })?;
        let s = evd.S().column_vector();
        let lambda: Vec<f64> = (0..n).map(|i| s[i].max(0.0)).collect();
        let u = evd.U();
        let v = Mat::from_fn(n, n, |i, j| u[(i, j)] / b[i].sqrt());
        let vt = v.transpose().to_owned();
        let l = Mat::from_fn(n, n, |i, j| m(i, j) / b[i]);
        Ok(Axis1d { lambda, v, vt, l, b })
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
    buf: [Vec<f64>; 2],
    rhs: usize,
}

impl FdmWorkspace {
    /// Buffers for solves of up to `rhs` right-hand sides at once.
    pub fn new(solver: &FdmSolver, rhs: usize) -> FdmWorkspace {
        let m = solver.layout.blocks.iter().map(|b| b.len()).max().unwrap() * rhs.max(1);
        FdmWorkspace { buf: [vec![0.0; m], vec![0.0; m]], rhs: rhs.max(1) }
    }
    /// Largest batch these buffers hold.
    pub fn max_rhs(&self) -> usize {
        self.rhs
    }
}

/// `dst = A . src` along axis `d` of the x-fastest array `src` of shape `[s0, s1, s2]`
/// times `m` (slowest). `A` is `p x s_d`; `dst` has `s_d` replaced by `p`.
fn apply_axis(a: MatRef<'_, f64>, d: usize, src: &[f64], shape: [usize; 3], m: usize, dst: &mut [f64], accum: bool, par: Par) {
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
    match d {
        0 => {
            let cols = shape[1] * shape[2] * m;
            let x = MatRef::from_column_major_slice(src, q, cols);
            let y = MatMut::from_column_major_slice_mut(dst, p, cols);
            matmul(y, acc, a, x, 1.0, par);
        }
        1 => {
            let s0 = shape[0];
            let f = |(y, x): (&mut [f64], &[f64])| {
                let x = MatRef::from_column_major_slice(x, s0, q);
                let y = MatMut::from_column_major_slice_mut(y, s0, p);
                matmul(y, acc, x, a.transpose(), 1.0, Par::Seq);
            };
            if matches!(par, Par::Seq) {
                dst.chunks_mut(s0 * p).zip(src.chunks(s0 * q)).for_each(f);
            } else {
                dst.par_chunks_mut(s0 * p).zip(src.par_chunks(s0 * q)).for_each(f);
            }
        }
        _ => {
            let rows = shape[0] * shape[1];
            for (y, x) in dst.chunks_mut(rows * p).zip(src.chunks(rows * q)) {
                let x = MatRef::from_column_major_slice(x, rows, q);
                let y = MatMut::from_column_major_slice_mut(y, rows, p);
                matmul(y, acc, x, a.transpose(), 1.0, par);
            }
        }
    }
}

/// The axis order (a permutation) that minimises the flops of transforming shape
/// `from` into shape `to`, one axis at a time; returns it and its flop count.
fn best_order(from: [usize; 3], to: [usize; 3]) -> ([usize; 3], f64) {
    const PERMS: [[usize; 3]; 6] = [[0, 1, 2], [0, 2, 1], [1, 0, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0]];
    let mut best = (PERMS[0], f64::INFINITY);
    for p in PERMS {
        let mut s = from.map(|x| x as f64);
        let mut cost = 0.0;
        for &d in &p {
            cost += 2.0 * s[0] * s[1] * s[2] * to[d] as f64;
            s[d] = to[d] as f64;
        }
        if cost < best.1 {
            best = (p, cost);
        }
    }
    best
}

impl FdmSolver {
    /// Builds the 1-D eigendecompositions of every component and axis.
    pub fn new(ops: &Operators, params: FdmParams) -> Result<FdmSolver, SolverError> {
        let n = ops.n;
        for d in 0..3 {
            require(n[d] >= 2, "cells per axis", n[d] as f64, "must be at least 2")?;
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
                            if i + 1 <= nd - 1 {
                                v += 1.0 / hs[i + 1];
                            }
                            v / (h[i] * h[i])
                        })
                        .collect();
                    let off: Vec<f64> = (0..nd - 1).map(|i| -1.0 / (h[i] * h[i + 1] * hs[i + 1])).collect();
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
        Ok(FdmSolver { axes: axes.try_into().unwrap(), layout: ops.edges, params })
    }

    fn par(&self) -> Par {
        Par::rayon(self.params.threads)
    }

    /// Smallest eigenvalue of `Delta_1` over all components (> 0).
    pub fn min_eigenvalue(&self) -> f64 {
        (0..3).map(|c| (0..3).map(|d| self.axes[c][d].lambda[0]).sum::<f64>()).fold(f64::INFINITY, f64::min)
    }

    /// Largest eigenvalue of `Delta_1` over all components.
    pub fn max_eigenvalue(&self) -> f64 {
        (0..3)
            .map(|c| (0..3).map(|d| *self.axes[c][d].lambda.last().unwrap()).sum::<f64>())
            .fold(0.0, f64::max)
    }

    /// Interior-index ranges of block `c` of a layout inside the interior edges.
    fn ranges(&self, l: &Layout, c: usize) -> Result<([usize; 3], [usize; 3]), SolverError> {
        let full = &self.layout.blocks[c];
        let b = &l.blocks[c];
        let mut lo = [0; 3];
        for d in 0..3 {
            if b.origin[d] < full.origin[d] || b.origin[d] + b.shape[d] > full.origin[d] + full.shape[d] {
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
        require(m <= work.rhs, "batch size", m as f64, "must not exceed the workspace's max_rhs")?;
        require(coef.a >= 0.0 && coef.b >= 0.0 && coef.a + coef.b > 0.0, "K coefficients", coef.a, "need a, b >= 0, not both 0")?;
        let par = self.par();
        let mut flops = 0.0;
        for c in 0..3 {
            let (ilo, ishape) = self.ranges(in_l, c)?;
            let (olo, oshape) = self.ranges(out_l, c)?;
            let full = self.layout.blocks[c].shape;
            let ax = &self.axes[c];
            let [b0, b1] = &mut work.buf;
            // Gather the component into a contiguous [shape, m] array.
            let ilen = ishape[0] * ishape[1] * ishape[2];
            let olen = oshape[0] * oshape[1] * oshape[2];
            let in_off = in_l.blocks[c].offset;
            let out_off = out_l.blocks[c].offset;
            let direct_in = m == 1;
            if !direct_in {
                for r in 0..m {
                    let s = r * in_l.len + in_off;
                    b1[r * ilen..(r + 1) * ilen].copy_from_slice(&rhs[s..s + ilen]);
                }
            }
            // Forward: V^T restricted to the input rows.
            let (order, f1) = best_order(ishape, full);
            let mut shape = ishape;
            // `cur_is_b0`: the data lives in b0 (else in b1, or in `rhs` before step 0).
            let mut cur_is_b0 = false;
            for (step, &d) in order.iter().enumerate() {
                let a = ax[d].vt.as_ref().submatrix(0, ilo[d], full[d], ishape[d]);
                if step == 0 && direct_in {
                    apply_axis(a, d, &rhs[in_off..in_off + ilen], shape, m, &mut b0[..], false, par);
                    cur_is_b0 = true;
                } else if cur_is_b0 {
                    apply_axis(a, d, &b0[..], shape, m, &mut b1[..], false, par);
                    cur_is_b0 = false;
                } else {
                    apply_axis(a, d, &b1[..], shape, m, &mut b0[..], false, par);
                    cur_is_b0 = true;
                }
                shape[d] = full[d];
            }
            // Spectral scaling.
            {
                let data: &mut [f64] = if cur_is_b0 { &mut b0[..] } else { &mut b1[..] };
                let (l0, l1, l2) = (&ax[0].lambda, &ax[1].lambda, &ax[2].lambda);
                let n0 = full[0];
                let slab = full[0] * full[1];
                data[..slab * full[2] * m].par_chunks_mut(slab).enumerate().for_each(|(kr, plane)| {
                    let k = kr % full[2];
                    for j in 0..full[1] {
                        let ljk = l1[j] + l2[k];
                        for (v, li) in plane[j * n0..(j + 1) * n0].iter_mut().zip(l0) {
                            *v *= coef.inv(li + ljk);
                        }
                    }
                });
            }
            // Inverse: V restricted to the output rows.
            let (order2, f2) = best_order(full, oshape);
            let direct_out = m == 1;
            for (step, &d) in order2.iter().enumerate() {
                let a = ax[d].v.as_ref().submatrix(olo[d], 0, oshape[d], full[d]);
                let last = step == 2;
                if last && direct_out {
                    let src: &[f64] = if cur_is_b0 { &b0[..] } else { &b1[..] };
                    apply_axis(a, d, src, shape, m, &mut out[out_off..out_off + olen], false, par);
                } else {
                    let (src, dst): (&[f64], &mut [f64]) = if cur_is_b0 { (&b0[..], &mut b1[..]) } else { (&b1[..], &mut b0[..]) };
                    apply_axis(a, d, src, shape, m, dst, false, par);
                    cur_is_b0 = !cur_is_b0;
                }
                shape[d] = oshape[d];
            }
            if !direct_out {
                let src: &[f64] = if cur_is_b0 { &b0[..] } else { &b1[..] };
                for r in 0..m {
                    let s = r * out_l.len + out_off;
                    out[s..s + olen].copy_from_slice(&src[r * olen..(r + 1) * olen]);
                }
            }
            flops += (f1 + f2) * m as f64;
        }
        if self.params.check_finite && out.iter().any(|x| !x.is_finite()) {
            return Err(SolverError::NonFinite { field: "K^-1 solution", step: 0, time: f64::NAN });
        }
        Ok(SolveInfo { flops, rhs: m })
    }

    /// `out = K(a, b)^-1 rhs` on all interior edges (one right-hand side).
    pub fn solve(&self, coef: KCoef, rhs: &[f64], out: &mut [f64], work: &mut FdmWorkspace) -> Result<SolveInfo, SolverError> {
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
                apply_axis(self.axes[c][d].l.as_ref(), d, sc, b.shape, 1, oc, d > 0, par);
            }
        }
        Ok(())
    }

    /// `out = K(a, b) s = *1 Delta_1 (a s + b Delta_1 s)`, using `tmp` (interior-edge
    /// length) as scratch.
    pub fn apply_k(&self, coef: KCoef, s: &[f64], out: &mut [f64], tmp: &mut [f64], ops: &Operators) -> Result<(), SolverError> {
        self.apply_laplacian(s, tmp)?;
        for (t, x) in tmp.iter_mut().zip(s) {
            *t = coef.a * x + coef.b * *t;
        }
        self.apply_laplacian(tmp, out)?;
        ops.star1(out);
        Ok(())
    }
}
