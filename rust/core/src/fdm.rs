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
//!
//! Speed: the Thomas pivots depend on the operator only, so [`FdmSolver::prepare`]
//! keeps them for a run's operators and a step's line solves do no division; every
//! loop of the line solves runs at the CPU's full vector width ([`crate::wide!`]). A
//! batch from a box to itself (the force-system build) transforms only the z-planes
//! where each right-hand side is not zero and solves each z-line on the box's range
//! only, exactly (partial fractions and a Schur complement, see
//! [`FdmSolver::batch_restricted`]); its transforms act on the whole batch.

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
    /// Line pivots of the operators given to [`FdmSolver::prepare`].
    lines: Vec<LineFactors>,
}

/// Work arrays of a solve, sized once for given input/output layouts and batch size.
#[derive(Clone, Debug)]
pub struct FdmWorkspace {
    buf: [Vec<f64>; 3],
    rhs: usize,
}

impl FdmWorkspace {
    /// Buffers for solves of up to `rhs` right-hand sides at once, of any layouts.
    pub fn new(solver: &FdmSolver, rhs: usize) -> FdmWorkspace {
        let m = solver.layout.blocks.iter().map(|b| b.len()).max().unwrap() * rhs.max(1);
        FdmWorkspace {
            buf: [vec![0.0; m], vec![0.0; m], vec![0.0; m]],
            rhs: rhs.max(1),
        }
    }

    /// Buffers for batches of up to `rhs` right-hand sides from `box_l` to `box_l` (the
    /// force-system build): two arrays of the spectral size of the box's z-range per
    /// right-hand side, and one component for a single right-hand side.
    pub fn for_box_batches(solver: &FdmSolver, box_l: &Layout, rhs: usize) -> FdmWorkspace {
        let rhs = rhs.max(1);
        let single = solver.layout.blocks.iter().map(|b| b.len()).max().unwrap();
        let spec = (0..3)
            .map(|c| {
                let f = solver.layout.blocks[c].shape;
                f[0] * f[1] * box_l.blocks[c].shape[2]
            })
            .max()
            .unwrap();
        let m = (spec * rhs).max(single);
        FdmWorkspace {
            buf: [vec![0.0; m], vec![0.0; m], vec![0.0; single]],
            rhs,
        }
    }

    /// Bytes per right-hand side that [`FdmWorkspace::for_box_batches`] needs.
    pub fn box_batch_bytes(solver: &FdmSolver, box_l: &Layout) -> usize {
        let spec = (0..3)
            .map(|c| {
                let f = solver.layout.blocks[c].shape;
                f[0] * f[1] * box_l.blocks[c].shape[2]
            })
            .max()
            .unwrap();
        16 * spec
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

/// The Thomas pivots of the z-lines of one component for one operator `K(a, b)`: for
/// every spectral pair `(p, q)` and plane `k`, the reciprocal pivots of `T1 = mu B + M`
/// (`inv1`) and of `T2 = (a + b mu) B + b M` (`inv2`), laid out `[q][k][p]` so that one
/// x-row of lines reads one contiguous block. They depend on the operator only, so a
/// solver keeps them for the operators of a run ([`FdmSolver::prepare`]) and the line
/// solves of every step need no division.
#[derive(Clone, Debug)]
struct LinePivots {
    inv1: Vec<f64>,
    inv2: Vec<f64>,
}

/// The pivots of all three components for one operator.
#[derive(Clone, Debug)]
struct LineFactors {
    coef: KCoef,
    comp: [LinePivots; 3],
}

/// The coefficients of one z-line problem: the 1-D operator along z and the spectral
/// shifts `lambda_x[p] + lambda_y[q]`.
struct ZLines<'a> {
    coef: KCoef,
    lx: &'a [f64],
    ly: &'a [f64],
    az: &'a Axis1d,
}

impl ZLines<'_> {
    /// `M_z`'s super-diagonal entry `(k, k + 1)` (0 past the end).
    #[inline(always)]
    fn off(&self, k: usize, nz: usize) -> f64 {
        if k + 1 < nz {
            self.az.m_off[k]
        } else {
            0.0
        }
    }

    /// The reciprocal pivots of row `q` (`inv1`, `inv2`: `nz x n0`, `[k][p]`).
    #[inline(always)]
    fn pivots_row(&self, q: usize, n0: usize, nz: usize, inv1: &mut [f64], inv2: &mut [f64]) {
        let (bz, md, mo) = (&self.az.b, &self.az.m_diag, &self.az.m_off);
        let (a, b) = (self.coef.a, self.coef.b);
        let lx = &self.lx[..n0];
        let lq = self.ly[q];
        {
            let (i1, i2) = (&mut inv1[..n0], &mut inv2[..n0]);
            let (b0, m0) = (bz[0], md[0]);
            for ((i1, i2), l) in i1.iter_mut().zip(i2.iter_mut()).zip(lx) {
                *i1 = 1.0 / ((l + lq) * b0 + m0);
                *i2 = 1.0 / ((a + b * (l + lq)) * b0 + b * m0);
            }
        }
        for k in 1..nz {
            let (p1, c1) = inv1[(k - 1) * n0..(k + 1) * n0].split_at_mut(n0);
            let (p2, c2) = inv2[(k - 1) * n0..(k + 1) * n0].split_at_mut(n0);
            let (o, on, bk, mk) = (mo[k - 1], self.off(k - 1, nz), bz[k], md[k]);
            let (o2, on2, mk2) = (b * mo[k - 1], b * self.off(k - 1, nz), b * md[k]);
            for (((((c1, c2), p1), p2), l), _) in c1
                .iter_mut()
                .zip(c2.iter_mut())
                .zip(p1.iter())
                .zip(p2.iter())
                .zip(lx)
                .zip(0..n0)
            {
                // The previous row's modified super-diagonal, exactly as the sweep forms it.
                let (cp1, cp2) = (on * *p1, on2 * *p2);
                *c1 = 1.0 / ((l + lq) * bk + mk - o * cp1);
                *c2 = 1.0 / ((a + b * (l + lq)) * bk + mk2 - o2 * cp2);
            }
        }
    }
}

crate::wide! {
    /// [`ZLines::pivots_row`] at the CPU's full vector width.
    fn pivots_row_wide(z: &ZLines<'_>, q: usize, n0: usize, nz: usize, inv1: &mut [f64], inv2: &mut [f64]) {
        z.pivots_row(q, n0, nz, inv1, inv2)
    }
}

crate::wide! {
    /// [`line_row_factored`] at the CPU's full vector width.
    fn line_row_wide<'d>(
        z: &ZLines<'_>,
        n0: usize,
        nz: usize,
        inv1: &[f64],
        inv2: &[f64],
        row: &dyn Fn(usize) -> &'d mut [f64],
    ) {
        line_row_factored(z, n0, nz, inv1, inv2, row)
    }
}

/// Row kernels of the Thomas sweeps, inlined into the [`crate::wide!`] functions that
/// call them. Each works in blocks of [`rows::W`] entries that it loads, combines and
/// stores as whole arrays, so the compiler vectorises a block at the CPU's width
/// without having to prove that the rows do not overlap; the tail is the same formula
/// one entry at a time.
mod rows {
    /// Entries per block (a multiple of every vector width).
    pub const W: usize = 8;

    #[inline(always)]
    fn load(s: &[f64], i: usize) -> [f64; W] {
        s[i..i + W].try_into().unwrap()
    }

    /// Runs `$block` for `$i` = 0, W, 2W, ... while a whole block fits in `$n`, then
    /// `$one` for each remaining entry `$i`.
    macro_rules! blocks {
        ($n:expr, |$i:ident| $block:block, |$j:ident| $one:expr $(,)?) => {{
            let n = $n;
            let mut $i = 0;
            while $i + W <= n {
                $block
                $i += W;
            }
            let mut $j = $i;
            while $j < n {
                $one;
                $j += 1;
            }
        }};
    }

    /// `d = d (s inv)`.
    #[inline(always)]
    pub fn scale(d: &mut [f64], inv: &[f64], s: f64) {
        let n = d.len().min(inv.len());
        blocks!(
            n,
            |i| {
                let (x, v) = (load(d, i), load(inv, i));
                d[i..i + W]
                    .copy_from_slice(&std::array::from_fn::<f64, W, _>(|l| x[l] * (s * v[l])));
            },
            |i| d[i] *= s * inv[i],
        );
    }
    /// `d = (d - o dp) inv`.
    #[inline(always)]
    pub fn forward(d: &mut [f64], dp: &[f64], inv: &[f64], o: f64) {
        let n = d.len().min(dp.len()).min(inv.len());
        blocks!(
            n,
            |i| {
                let (x, p, v) = (load(d, i), load(dp, i), load(inv, i));
                d[i..i + W].copy_from_slice(&std::array::from_fn::<f64, W, _>(|l| {
                    (x[l] - o * p[l]) * v[l]
                }));
            },
            |i| d[i] = (d[i] - o * dp[i]) * inv[i],
        );
    }
    /// `d = (d bk - o dp) inv`.
    #[inline(always)]
    pub fn forward_scaled(d: &mut [f64], dp: &[f64], inv: &[f64], o: f64, bk: f64) {
        let n = d.len().min(dp.len()).min(inv.len());
        blocks!(
            n,
            |i| {
                let (x, p, v) = (load(d, i), load(dp, i), load(inv, i));
                d[i..i + W].copy_from_slice(&std::array::from_fn::<f64, W, _>(|l| {
                    (x[l] * bk - o * p[l]) * v[l]
                }));
            },
            |i| d[i] = (d[i] * bk - o * dp[i]) * inv[i],
        );
    }
    /// `d = d - (on inv) dn`.
    #[inline(always)]
    pub fn backward(d: &mut [f64], dn: &[f64], inv: &[f64], on: f64) {
        let n = d.len().min(dn.len()).min(inv.len());
        blocks!(
            n,
            |i| {
                let (x, q, v) = (load(d, i), load(dn, i), load(inv, i));
                d[i..i + W].copy_from_slice(&std::array::from_fn::<f64, W, _>(|l| {
                    x[l] - on * v[l] * q[l]
                }));
            },
            |i| d[i] -= on * inv[i] * dn[i],
        );
    }
    /// Two systems' forward step from one right-hand side row `d`: `t = (d - o tp) i3`,
    /// then `d = (d - o dp) i1`.
    #[inline(always)]
    pub fn forward2(
        d: &mut [f64],
        t: &mut [f64],
        dp: &[f64],
        tp: &[f64],
        i1: &[f64],
        i3: &[f64],
        o: f64,
    ) {
        let n = d
            .len()
            .min(t.len())
            .min(dp.len())
            .min(tp.len())
            .min(i1.len())
            .min(i3.len());
        blocks!(
            n,
            |i| {
                let (x, p, r) = (load(d, i), load(dp, i), load(tp, i));
                let (v1, v3) = (load(i1, i), load(i3, i));
                let y3: [f64; W] = std::array::from_fn(|l| (x[l] - o * r[l]) * v3[l]);
                let y1: [f64; W] = std::array::from_fn(|l| (x[l] - o * p[l]) * v1[l]);
                t[i..i + W].copy_from_slice(&y3);
                d[i..i + W].copy_from_slice(&y1);
            },
            |i| {
                let x = d[i];
                t[i] = (x - o * tp[i]) * i3[i];
                d[i] = (x - o * dp[i]) * i1[i];
            },
        );
    }
    /// Two systems' back substitution at one row, the next rows' solutions in `a`, `b`
    /// (updated to this row's), and `d = (a - b) s`.
    #[inline(always)]
    pub fn backward2(
        d: &mut [f64],
        t: &[f64],
        i1: &[f64],
        i3: &[f64],
        a: &mut [f64],
        b: &mut [f64],
        o: f64,
        s: f64,
    ) {
        let n = d
            .len()
            .min(t.len())
            .min(i1.len())
            .min(i3.len())
            .min(a.len())
            .min(b.len());
        blocks!(
            n,
            |i| {
                let (x, y, v1, v3) = (load(d, i), load(t, i), load(i1, i), load(i3, i));
                let (pa, pb) = (load(a, i), load(b, i));
                let y1: [f64; W] = std::array::from_fn(|l| x[l] - o * v1[l] * pa[l]);
                let y3: [f64; W] = std::array::from_fn(|l| y[l] - o * v3[l] * pb[l]);
                a[i..i + W].copy_from_slice(&y1);
                b[i..i + W].copy_from_slice(&y3);
                d[i..i + W]
                    .copy_from_slice(&std::array::from_fn::<f64, W, _>(|l| (y1[l] - y3[l]) * s));
            },
            |i| {
                let y1 = d[i] - o * i1[i] * a[i];
                let y3 = t[i] - o * i3[i] * b[i];
                a[i] = y1;
                b[i] = y3;
                d[i] = (y1 - y3) * s;
            },
        );
    }
}

/// One x-row `q` of the z-lines with its reciprocal pivots (`inv1`, `inv2`, `[k][p]`):
/// `T1 B^-1 T2 x = r` in place, by forward elimination and back substitution with `T1`,
/// a multiplication by `B`, and the same with `T2`. `row(k)` is the row's slice of
/// plane `k`.
#[inline(always)]
fn line_row_factored<'d>(
    z: &ZLines<'_>,
    n0: usize,
    nz: usize,
    inv1: &[f64],
    inv2: &[f64],
    row: &dyn Fn(usize) -> &'d mut [f64],
) {
    let (bz, mo) = (&z.az.b, &z.az.m_off);
    let b = z.coef.b;
    // T1: forward, then back substitution with the modified super-diagonal `on * inv`.
    rows::scale(row(0), &inv1[..n0], 1.0);
    for k in 1..nz {
        rows::forward(row(k), row(k - 1), &inv1[k * n0..(k + 1) * n0], mo[k - 1]);
    }
    for k in (0..nz - 1).rev() {
        rows::backward(
            row(k),
            row(k + 1),
            &inv1[k * n0..(k + 1) * n0],
            z.off(k, nz),
        );
    }
    // B, then T2: forward and back substitution.
    rows::scale(row(0), &inv2[..n0], bz[0]);
    for k in 1..nz {
        let i = &inv2[k * n0..(k + 1) * n0];
        rows::forward_scaled(row(k), row(k - 1), i, b * mo[k - 1], bz[k]);
    }
    for k in (0..nz - 1).rev() {
        rows::backward(
            row(k),
            row(k + 1),
            &inv2[k * n0..(k + 1) * n0],
            b * z.off(k, nz),
        );
    }
}

/// Solves, for every spectral pair `(p, q)` of the x-y planes of `data` (shape
/// `[n0, n1, n2]`), the z-line problem `T1 B^-1 T2 x = r` in place:
/// `T1 = mu B + M`, `T2 = (a + b mu) B + b M`, `mu = lx[p] + ly[q]` (Thomas
/// algorithm, one x-row of lines at a time, vectorised along x at the CPU's full
/// width). With `pivots` (this component's, for `coef`) no division is done and
/// nothing is allocated; without, each row's pivots are formed first (in a buffer of
/// the row's size).
fn line_solves(z: &ZLines<'_>, n: [usize; 3], data: &mut [f64], pivots: Option<&LinePivots>) {
    let plane = n[0] * n[1];
    let (n0, nz) = (n[0], n[2]);
    let row_len = n0 * nz;
    let data_ptr = SyncPtr(data.as_mut_ptr());
    (0..n[1]).into_par_iter().for_each(|q| {
        // Safety: row q of every plane is touched by this iteration only.
        let row = |k: usize| unsafe {
            std::slice::from_raw_parts_mut(data_ptr.get().add(k * plane + q * n0), n0)
        };
        match pivots {
            Some(pv) => {
                let r = q * row_len..(q + 1) * row_len;
                let (inv1, inv2) = (&pv.inv1[r.clone()], &pv.inv2[r]);
                line_row_wide(z, n0, nz, inv1, inv2, &row);
            }
            None => {
                let mut scratch = vec![0.0; 2 * row_len];
                let (inv1, inv2) = scratch.split_at_mut(row_len);
                pivots_row_wide(z, q, n0, nz, inv1, inv2);
                line_row_wide(z, n0, nz, inv1, inv2, &row);
            }
        }
    });
}

impl ZLines<'_> {
    /// The reciprocal Thomas pivots (`nb x n0`, `[k][p]`) of the block `[lo, lo + nb)` of
    /// `T = (shift + mu) B + M` for row `q` (`mu = lambda_x[p] + lambda_y[q]`), with the
    /// Schur complement of the rows outside the block folded into its first and last
    /// diagonal entries, so that a solve with them is `R T^-1 R^T` exactly.
    #[inline(always)]
    fn restricted_pivots(
        &self,
        q: usize,
        n0: usize,
        nz: usize,
        lo: usize,
        nb: usize,
        shift: f64,
        inv: &mut [f64],
    ) {
        let (bz, md, mo) = (&self.az.b, &self.az.m_diag, &self.az.m_off);
        let hi = lo + nb;
        let lq = self.ly[q] + shift;
        let lx = &self.lx[..n0];
        // The block's diagonal, into inv (rows k - lo).
        for k in lo..hi {
            let (bk, mk) = (bz[k], md[k]);
            for (d, l) in inv[(k - lo) * n0..(k - lo + 1) * n0].iter_mut().zip(lx) {
                *d = (l + lq) * bk + mk;
            }
        }
        // Elimination of the rows above (first diagonal entry) and below (last one).
        if lo > 0 {
            let mut piv: Vec<f64> = lx.iter().map(|l| (l + lq) * bz[0] + md[0]).collect();
            for k in 1..lo {
                let (bk, mk, o2) = (bz[k], md[k], mo[k - 1] * mo[k - 1]);
                for (p, l) in piv.iter_mut().zip(lx) {
                    *p = (l + lq) * bk + mk - o2 / *p;
                }
            }
            let o2 = mo[lo - 1] * mo[lo - 1];
            for (d, p) in inv[..n0].iter_mut().zip(&piv) {
                *d -= o2 / p;
            }
        }
        if hi < nz {
            let last = nz - 1;
            let mut piv: Vec<f64> = lx.iter().map(|l| (l + lq) * bz[last] + md[last]).collect();
            for k in (hi..last).rev() {
                let (bk, mk, o2) = (bz[k], md[k], mo[k] * mo[k]);
                for (p, l) in piv.iter_mut().zip(lx) {
                    *p = (l + lq) * bk + mk - o2 / *p;
                }
            }
            let o2 = mo[hi - 1] * mo[hi - 1];
            for (d, p) in inv[(nb - 1) * n0..nb * n0].iter_mut().zip(&piv) {
                *d -= o2 / p;
            }
        }
        // Forward elimination of the block: reciprocal pivots.
        for d in inv[..n0].iter_mut() {
            *d = 1.0 / *d;
        }
        for k in 1..nb {
            let o2 = mo[lo + k - 1] * mo[lo + k - 1];
            let (prev, cur) = inv[(k - 1) * n0..(k + 1) * n0].split_at_mut(n0);
            for (d, p) in cur.iter_mut().zip(prev.iter()) {
                *d = 1.0 / (*d - o2 * p);
            }
        }
    }
}

crate::wide! {
    /// The z-lines of y mode `q` of every right-hand side of a restricted batch (see
    /// [`FdmSolver::batch_restricted`]): right-hand side `r` is `data[r spec..]` laid out
    /// `[p][k][q]` (`n0` x modes, the box's z-range `[lo, lo + nb)` of lines `nz` long),
    /// non-zero on the planes `ranges[r]` only; `scratch` holds `3 nb n0 + 2 n0`.
    fn restricted_lines(
        z: &ZLines<'_>,
        q: usize,
        dims: [usize; 5],
        ranges: &[(usize, usize)],
        data: SyncPtr,
        scratch: &mut [f64],
    ) {
        let [n0, nz, lo, nb, spec] = dims;
        let (inv, tmp) = scratch.split_at_mut(2 * nb * n0);
        let (inv1, inv3) = inv.split_at_mut(nb * n0);
        let two = z.coef.b > 0.0;
        z.restricted_pivots(q, n0, nz, lo, nb, 0.0, inv1);
        if two {
            z.restricted_pivots(q, n0, nz, lo, nb, z.coef.a / z.coef.b, inv3);
        }
        let inv_a = 1.0 / z.coef.a;
        let off = &z.az.m_off[lo..];
        let (t, prev) = tmp.split_at_mut(nb * n0);
        let (p1, p3) = prev.split_at_mut(n0);
        for (r, &(k0, k1)) in ranges.iter().enumerate() {
            if k0 >= k1 {
                continue;
            }
            // Safety: block q of right-hand side r is touched by this task only.
            let block = unsafe {
                std::slice::from_raw_parts_mut(data.get().add(r * spec + q * nb * n0), nb * n0)
            };
            // Forward elimination: the rows below k0 stay zero.
            block[..k0 * n0].fill(0.0);
            if !two {
                let (d0, rest) = block[k0 * n0..].split_at_mut(n0);
                rows::scale(d0, &inv1[k0 * n0..(k0 + 1) * n0], 1.0);
                let mut prev_row: &mut [f64] = d0;
                for (j, d) in rest.chunks_exact_mut(n0).enumerate() {
                    let k = k0 + 1 + j;
                    if k >= k1 {
                        d.fill(0.0);
                    }
                    rows::forward(d, prev_row, &inv1[k * n0..(k + 1) * n0], off[k - 1]);
                    prev_row = d;
                }
                for k in (0..nb - 1).rev() {
                    let (a, b) = block[k * n0..(k + 2) * n0].split_at_mut(n0);
                    rows::backward(a, b, &inv1[k * n0..(k + 1) * n0], off[k]);
                }
                for d in block.iter_mut() {
                    *d *= inv_a;
                }
                continue;
            }
            // Both systems in one pass each way: T1 in the block, T3 in `t`.
            {
                let (d, t0) = (&mut block[k0 * n0..(k0 + 1) * n0], &mut t[k0 * n0..(k0 + 1) * n0]);
                t0.copy_from_slice(d);
                rows::scale(t0, &inv3[k0 * n0..(k0 + 1) * n0], 1.0);
                rows::scale(d, &inv1[k0 * n0..(k0 + 1) * n0], 1.0);
            }
            for k in k0 + 1..nb {
                let (i1, i3) = (&inv1[k * n0..(k + 1) * n0], &inv3[k * n0..(k + 1) * n0]);
                let (tp, tk) = t.split_at_mut(k * n0);
                let (tk, tp) = (&mut tk[..n0], &tp[(k - 1) * n0..]);
                let (dp, dk) = block.split_at_mut(k * n0);
                let (dk, dp) = (&mut dk[..n0], &dp[(k - 1) * n0..]);
                if k >= k1 {
                    dk.fill(0.0);
                }
                rows::forward2(dk, tk, dp, tp, i1, i3, off[k - 1]);
            }
            if k0 > 0 {
                t[..k0 * n0].fill(0.0);
            }
            // Back substitution of both, keeping the next rows' solutions in p1, p3, and
            // the difference (T1^-1 - T3^-1) r / a in the block.
            {
                let k = nb - 1;
                let d = &mut block[k * n0..(k + 1) * n0];
                p1.copy_from_slice(d);
                p3.copy_from_slice(&t[k * n0..(k + 1) * n0]);
                for ((d, a), b) in d.iter_mut().zip(p1.iter()).zip(p3.iter()) {
                    *d = (a - b) * inv_a;
                }
            }
            for k in (0..nb - 1).rev() {
                let (i1, i3) = (&inv1[k * n0..(k + 1) * n0], &inv3[k * n0..(k + 1) * n0]);
                let tk = &t[k * n0..(k + 1) * n0];
                rows::backward2(&mut block[k * n0..(k + 1) * n0], tk, i1, i3, p1, p3, off[k], inv_a);
            }
        }
    }
}

crate::wide! {
    /// The range `[k0, k1)` of the planes of `plane` entries of `x` that hold a non-zero
    /// (`k0 >= k1` if none does).
    fn nonzero_planes(x: &[f64], plane: usize) -> (usize, usize) {
        let nz = |p: &[f64]| p.iter().fold(0.0f64, |a, v| a + v.abs()) != 0.0;
        let n = x.len() / plane.max(1);
        let k0 = (0..n).find(|&k| nz(&x[k * plane..(k + 1) * plane])).unwrap_or(n);
        let k1 = (k0..n)
            .rev()
            .find(|&k| nz(&x[k * plane..(k + 1) * plane]))
            .map_or(k0, |k| k + 1);
        (k0, k1)
    }
}

crate::wide! {
    /// Whether every entry is finite (`x - x` is 0 for finite `x`, NaN otherwise).
    #[allow(clippy::eq_op)] // x - x is the test, branch-free at the vector width
    pub(crate) fn all_finite(v: &[f64]) -> bool {
        v.chunks(64)
            .all(|c| c.iter().fold(0.0, |acc, x| acc + (x - x)) == 0.0)
    }
}

crate::wide! {
    /// `y += x` entrywise.
    fn add_rows(y: &mut [f64], x: &[f64]) {
        for (a, b) in y.iter_mut().zip(x) {
            *a += *b;
        }
    }
}

/// `y += x` entrywise, in parallel.
fn add_assign(y: &mut [f64], x: &[f64]) {
    const CHUNK: usize = 1 << 14;
    y.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK))
        .for_each(|(a, b)| add_rows(a, b));
}

/// `K(a, b)` is positive definite for `a, b >= 0`, not both 0.
fn check_coef(coef: KCoef) -> Result<(), SolverError> {
    require(
        coef.a >= 0.0 && coef.b >= 0.0 && coef.a + coef.b > 0.0,
        "K coefficients",
        coef.a,
        "need a, b >= 0, not both 0",
    )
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
            lines: Vec::new(),
        })
    }

    /// Keeps the z-line pivots of the operators `coefs` (a run's stage operators), so
    /// that their solves do no division and allocate nothing: two numbers per interior
    /// edge and operator.
    pub fn prepare(&mut self, coefs: &[KCoef]) {
        for &coef in coefs {
            if self.lines.iter().any(|f| f.coef == coef) {
                continue;
            }
            let comp = std::array::from_fn(|c| {
                let full = self.layout.blocks[c].shape;
                let (n0, n1, nz) = (full[0], full[1], full[2]);
                let ax = &self.axes[c];
                let z = ZLines {
                    coef,
                    lx: &ax[0].lambda,
                    ly: &ax[1].lambda,
                    az: &ax[2],
                };
                let row = n0 * nz;
                let mut inv1 = vec![0.0; row * n1];
                let mut inv2 = vec![0.0; row * n1];
                inv1.par_chunks_mut(row)
                    .zip(inv2.par_chunks_mut(row))
                    .enumerate()
                    .for_each(|(q, (i1, i2))| pivots_row_wide(&z, q, n0, nz, i1, i2));
                LinePivots { inv1, inv2 }
            });
            self.lines.push(LineFactors { coef, comp });
        }
    }

    /// The model cost of one solve on all interior edges: the flops of its dense x and y
    /// transforms (`4 N_c (n_x + n_y)` per component) and the bytes of its other passes
    /// (right-hand side read, solution written, each z-line read and written once, the
    /// two pivot arrays read: 48 bytes per unknown). See [`crate::probe`].
    pub fn solve_cost(&self) -> (f64, f64) {
        let mut flops = 0.0;
        let mut bytes = 0.0;
        for b in &self.layout.blocks {
            let n = b.len() as f64;
            flops += 4.0 * n * (b.shape[0] + b.shape[1]) as f64;
            bytes += 48.0 * n;
        }
        (flops, bytes)
    }

    /// The operators [`FdmSolver::prepare`] was given.
    pub fn prepared(&self) -> Vec<KCoef> {
        self.lines.iter().map(|f| f.coef).collect()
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
    /// taken as zero. Does not allocate for one right-hand side of a prepared operator
    /// ([`FdmSolver::prepare`]).
    ///
    /// Per component: dense transforms `V^T` along x and y (restricted to the input
    /// rows), then along z, per spectral pair `(p, q)` with `mu = lambda_x + lambda_y`,
    /// the line problem `T1 B_z^-1 T2 s = r` with the tridiagonals
    /// `T1 = mu B_z + M_z`, `T2 = (a + b mu) B_z + b M_z` (two Thomas sweeps, exact),
    /// then `V` along y and x (restricted to the output rows). A batch (`m > 1`) whose
    /// input and output share one z-range solves only that range of each line, exactly
    /// (see [`FdmSolver::batch_restricted`]).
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
        check_coef(coef)?;
        let mut flops = 0.0;
        for c in 0..3 {
            let (ilo, ishape) = self.ranges(in_l, c)?;
            let (olo, oshape) = self.ranges(out_l, c)?;
            let same_z = ilo[2] == olo[2] && ishape[2] == oshape[2];
            if m > 1 && coef.a > 0.0 && same_z {
                flops += self.batch_restricted(coef, c, in_l, rhs, out_l, out, m, work)?;
                continue;
            }
            for r in 0..m {
                flops += self.component_single(
                    coef,
                    c,
                    in_l,
                    &rhs[r * in_l.len..(r + 1) * in_l.len],
                    out_l,
                    &mut out[r * out_l.len..(r + 1) * out_l.len],
                    work,
                )?;
            }
        }
        if self.params.check_finite && !all_finite(out) {
            return Err(SolverError::NonFinite {
                field: "K^-1 solution",
                step: 0,
                time: f64::NAN,
            });
        }
        Ok(SolveInfo { flops, rhs: m })
    }

    /// The prepared line pivots of component `c` for `coef`, if any.
    fn pivots(&self, coef: KCoef, c: usize) -> Option<&LinePivots> {
        self.lines
            .iter()
            .find(|f| f.coef == coef)
            .map(|f| &f.comp[c])
    }

    /// Component `c` of one right-hand side (`rhs` of layout `in_l`, `out` of `out_l`),
    /// through full z-lines, the spectral data held in the third work buffer. Returns
    /// the flops.
    fn component_single(
        &self,
        coef: KCoef,
        c: usize,
        in_l: &Layout,
        rhs: &[f64],
        out_l: &Layout,
        out: &mut [f64],
        work: &mut FdmWorkspace,
    ) -> Result<f64, SolverError> {
        let nfull = self.layout.blocks[c].len();
        let [b0, b1, b2] = &mut work.buf;
        let have = b0.len().min(b1.len()).min(b2.len());
        require(
            have >= nfull,
            "workspace length",
            have as f64,
            "smaller than a component",
        )?;
        let spec = &mut b2[..nfull];
        let f1 = self.forward_component(coef, c, in_l, rhs, spec, false, b0, b1)?;
        let f2 = self.inverse_component(c, spec, out_l, out, b0)?;
        Ok(f1 + f2)
    }

    /// Forward half of component `c` of a solve: `spec` (the component's spectral
    /// vector, `[n_x][n_y][n_z]` x fastest) becomes (or, with `add`, gains)
    /// `L^-1 V_y^T V_x^T R_in^T rhs`, with `L` the z-line operators (see
    /// [`FdmSolver::solve_blocks`]). `t0`, `t1`: scratch of a component's length.
    /// Returns the flops.
    #[allow(clippy::too_many_arguments)]
    fn forward_component(
        &self,
        coef: KCoef,
        c: usize,
        in_l: &Layout,
        rhs: &[f64],
        spec: &mut [f64],
        add: bool,
        t0: &mut [f64],
        t1: &mut [f64],
    ) -> Result<f64, SolverError> {
        let par = self.par();
        let (ilo, ishape) = self.ranges(in_l, c)?;
        let full = self.layout.blocks[c].shape;
        let ax = &self.axes[c];
        let plane = full[0] * full[1];
        let nfull = plane * full[2];
        check_len("spectral component", nfull, spec.len())?;
        let ilen = ishape[0] * ishape[1] * ishape[2];
        let in_off = in_l.blocks[c].offset;
        // (1) V^T along x and y, into the z-lines' rows [n0, n1, ishape2]: straight into
        // `spec` when the input has every z-plane and nothing is to be added.
        let zin_full = ishape[2] == full[2];
        let direct = zin_full && !add;
        let mid = [full[0], full[1], ishape[2]];
        let (order, f1) = best_order2(ishape, mid);
        {
            let mut shape = ishape;
            let d = order[0];
            let a = ax[d].vt.as_ref().submatrix(0, ilo[d], full[d], ishape[d]);
            apply_axis(a, d, &rhs[in_off..in_off + ilen], shape, 1, t0, false, par);
            shape[d] = full[d];
            let d = order[1];
            let a = ax[d].vt.as_ref().submatrix(0, ilo[d], full[d], ishape[d]);
            let dst: &mut [f64] = if direct { spec } else { t1 };
            apply_axis(a, d, t0, shape, 1, dst, false, par);
        }
        // (2) Embed the z-range into full lines, (3) solve them along z, then add.
        let z = ZLines {
            coef,
            lx: &ax[0].lambda,
            ly: &ax[1].lambda,
            az: &ax[2],
        };
        let zr = ilo[2] * plane..(ilo[2] + ishape[2]) * plane;
        let embed = |dst: &mut [f64], src: &[f64]| {
            dst[..zr.start].fill(0.0);
            dst[zr.end..].fill(0.0);
            dst[zr.clone()].copy_from_slice(&src[..zr.len()]);
        };
        let pivots = self.pivots(coef, c);
        if add {
            let lines: &mut [f64] = if zin_full {
                &mut t1[..nfull]
            } else {
                embed(&mut t0[..nfull], t1);
                &mut t0[..nfull]
            };
            line_solves(&z, full, lines, pivots);
            add_assign(spec, lines);
        } else {
            if !direct {
                embed(spec, t1);
            }
            line_solves(&z, full, spec, pivots);
        }
        Ok(f1 + 16.0 * nfull as f64)
    }

    /// Inverse half of component `c`: `out`'s block of layout `out_l` becomes
    /// `R_out V_x V_y spec` (`spec` as [`FdmSolver::forward_component`] leaves it; `t`:
    /// scratch of a component's length). Returns the flops.
    fn inverse_component(
        &self,
        c: usize,
        spec: &[f64],
        out_l: &Layout,
        out: &mut [f64],
        t: &mut [f64],
    ) -> Result<f64, SolverError> {
        let par = self.par();
        let (olo, oshape) = self.ranges(out_l, c)?;
        let full = self.layout.blocks[c].shape;
        let ax = &self.axes[c];
        let plane = full[0] * full[1];
        check_len("spectral component", plane * full[2], spec.len())?;
        let olen = oshape[0] * oshape[1] * oshape[2];
        let out_off = out_l.blocks[c].offset;
        // The output's z-planes are contiguous in `spec` (z slowest).
        let src = &spec[olo[2] * plane..(olo[2] + oshape[2]) * plane];
        let (order, f2) = best_order2([full[0], full[1], oshape[2]], oshape);
        let mut shape = [full[0], full[1], oshape[2]];
        let d = order[0];
        let a = ax[d].v.as_ref().submatrix(olo[d], 0, oshape[d], full[d]);
        apply_axis(a, d, src, shape, 1, t, false, par);
        shape[d] = oshape[d];
        let d = order[1];
        let a = ax[d].v.as_ref().submatrix(olo[d], 0, oshape[d], full[d]);
        apply_axis(
            a,
            d,
            t,
            shape,
            1,
            &mut out[out_off..out_off + olen],
            false,
            par,
        );
        Ok(f2)
    }

    /// Component `c` of a batch of `m > 1` right-hand sides whose input and output share
    /// the z-range `[lo, hi)` (the box of the force-system build): all transforms act on
    /// the whole batch, and each z-line is solved on `[lo, hi)` only, exactly.
    ///
    /// For `a > 0` the line operator's inverse splits into partial fractions,
    /// `(T1 B^-1 T2)^-1 = (T1^-1 - T3^-1) / a` with `T3 = (a / b + mu) B + M` (both sides
    /// are `V diag(1 / ((mu + l)(a + b mu + b l))) V^T` in the z eigenbasis; for `b = 0`
    /// only `T1^-1 / a` remains), and the restriction of the inverse of a tridiagonal `T`
    /// to a range is the inverse of the range's tridiagonal block whose first and last
    /// diagonal entries lose `T_{lo,lo-1}^2 / P_{lo-1}` and `T_{hi-1,hi}^2 / Q_hi`, with
    /// `P` the pivots of eliminating from the first row down and `Q` from the last row up
    /// (the Schur complement of the rows outside the range). Returns the flops.
    fn batch_restricted(
        &self,
        coef: KCoef,
        c: usize,
        in_l: &Layout,
        rhs: &[f64],
        out_l: &Layout,
        out: &mut [f64],
        m: usize,
        work: &mut FdmWorkspace,
    ) -> Result<f64, SolverError> {
        let par = self.par();
        let (ilo, ishape) = self.ranges(in_l, c)?;
        let (olo, oshape) = self.ranges(out_l, c)?;
        let full = self.layout.blocks[c].shape;
        let ax = &self.axes[c];
        let nb = ishape[2];
        let spec = full[0] * full[1] * nb;
        let [b0, b1, _] = &mut work.buf;
        let have = b0.len().min(b1.len());
        require(
            have >= spec * m,
            "batch workspace length",
            have as f64,
            "too small for the batch",
        )?;
        let ilen = ishape[0] * ishape[1] * ishape[2];
        let olen = oshape[0] * oshape[1] * oshape[2];
        let (in_off, out_off) = (in_l.blocks[c].offset, out_l.blocks[c].offset);
        // Spectral data of right-hand side r: slot r of b1, laid out [p][k][q] (x mode
        // fastest, then the box's z-planes, then the y mode), so that one y mode's lines
        // are contiguous for the z stage.
        let (n0, n1, nz) = (full[0], full[1], full[2]);
        let col = n0 * nb;
        // V_x^T and V_y^T per right-hand side (in parallel), on the z-planes where it is
        // not zero only (a force-system column is the curl of one point's stencil: a few
        // planes of the box); b0: scratch.
        let plane_in = ishape[0] * ishape[1];
        let (ax_t, ay_t) = (
            ax[0].vt.as_ref().submatrix(0, ilo[0], full[0], ishape[0]),
            ax[1].vt.as_ref().submatrix(0, ilo[1], full[1], ishape[1]),
        );
        let mut ranges = vec![(0usize, 0usize); m];
        let fwd_flops: f64 = b1[..spec * m]
            .par_chunks_mut(spec)
            .zip(b0[..spec * m].par_chunks_mut(spec))
            .zip(ranges.par_iter_mut())
            .enumerate()
            .map(|(r, ((slot, scratch), range))| {
                let s = r * in_l.len + in_off;
                let x = &rhs[s..s + ilen];
                let (k0, k1) = nonzero_planes(x, plane_in);
                *range = (k0, k1.max(k0));
                if k0 >= k1 {
                    return 0.0;
                }
                let kk = k1 - k0;
                let s0 = [ishape[0], ishape[1], kk];
                apply_axis(
                    ax_t,
                    0,
                    &x[k0 * plane_in..k1 * plane_in],
                    s0,
                    1,
                    scratch,
                    false,
                    Par::Seq,
                );
                let pl = n0 * ishape[1];
                let mut dst = MatMut::from_column_major_slice_mut(slot, col, n1);
                for (j, k) in (k0..k1).enumerate() {
                    let src = MatRef::from_column_major_slice(
                        &scratch[j * pl..(j + 1) * pl],
                        n0,
                        ishape[1],
                    );
                    let d = dst.as_mut().submatrix_mut(k * n0, 0, n0, n1);
                    matmul(d, Accum::Replace, src, ay_t.transpose(), 1.0, Par::Seq);
                }
                2.0 * (n0 * plane_in * kk + n1 * n0 * ishape[1] * kk) as f64
            })
            .sum();
        let mut flops = fwd_flops;
        // The restricted z-lines: one y mode of every right-hand side per task.
        let z = ZLines {
            coef,
            lx: &ax[0].lambda,
            ly: &ax[1].lambda,
            az: &ax[2],
        };
        let lo = ilo[2];
        let data = SyncPtr(b1.as_mut_ptr());
        let ranges = &ranges;
        (0..n1).into_par_iter().for_each(|q| {
            let mut scratch = vec![0.0; 3 * nb * n0 + 2 * n0];
            restricted_lines(&z, q, [n0, nz, lo, nb, spec], ranges, data, &mut scratch);
        });
        flops += 14.0 * (spec * m) as f64;
        // V_y per right-hand side and plane ([p][k][q] -> [n0, o1, nb] in b0), V_x on the
        // whole batch (b0 -> b1), then scatter.
        let ay = ax[1].v.as_ref().submatrix(olo[1], 0, oshape[1], full[1]);
        let o1 = oshape[1];
        let pl = n0 * o1;
        b0[..pl * nb * m]
            .par_chunks_mut(pl)
            .enumerate()
            .for_each(|(rk, d)| {
                let (r, k) = (rk / nb, rk % nb);
                let (k0, k1) = ranges[r];
                let dst = MatMut::from_column_major_slice_mut(d, n0, o1);
                if k0 >= k1 {
                    let mut dst = dst;
                    dst.fill(0.0);
                    return;
                }
                let slot = &b1[r * spec..(r + 1) * spec];
                let src =
                    MatRef::from_column_major_slice(slot, col, n1).submatrix(k * n0, 0, n0, n1);
                matmul(dst, Accum::Replace, src, ay.transpose(), 1.0, Par::Seq);
            });
        let s2 = [n0, o1, nb];
        let a = ax[0].v.as_ref().submatrix(olo[0], 0, oshape[0], full[0]);
        apply_axis(a, 0, b0, s2, m, b1, false, par);
        flops += 2.0 * m as f64 * (o1 * spec + oshape[0] * s2.iter().product::<usize>()) as f64;
        for r in 0..m {
            let s = r * out_l.len + out_off;
            out[s..s + olen].copy_from_slice(&b1[r * olen..(r + 1) * olen]);
        }
        Ok(flops)
    }

    /// The forward half of a solve of one right-hand side of layout `in_l` (zero
    /// outside it): `spec` becomes, or with `add` gains, `L^-1 V_y^T V_x^T R_in^T rhs`,
    /// the solution in the eigenbasis of the x and y transforms (`spec` has the length
    /// of [`FdmSolver::layout`], component `c` at its block's offset, x fastest).
    /// [`FdmSolver::inverse`] completes the solve: forward then inverse computes what
    /// [`FdmSolver::solve_blocks`] does, in the same operations. Corrections known in
    /// the spectral form are added before one inverse instead of solved and added
    /// after. Does not allocate for a prepared operator.
    pub fn forward(
        &self,
        coef: KCoef,
        in_l: &Layout,
        rhs: &[f64],
        spec: &mut [f64],
        add: bool,
        work: &mut FdmWorkspace,
    ) -> Result<SolveInfo, SolverError> {
        check_len("solve right-hand side", in_l.len, rhs.len())?;
        check_len("spectral vector", self.layout.len, spec.len())?;
        check_coef(coef)?;
        let [b0, b1, _] = &mut work.buf;
        let mut flops = 0.0;
        for c in 0..3 {
            let blk = &self.layout.blocks[c];
            let n = blk.len();
            require(
                b0.len().min(b1.len()) >= n,
                "workspace length",
                b0.len().min(b1.len()) as f64,
                "smaller than a component",
            )?;
            let sc = &mut spec[blk.offset..blk.offset + n];
            flops += self.forward_component(coef, c, in_l, rhs, sc, add, b0, b1)?;
        }
        Ok(SolveInfo { flops, rhs: 1 })
    }

    /// The inverse half of a solve: `out = R_out V_x V_y spec` on the layout `out_l`
    /// (`spec` as [`FdmSolver::forward`] leaves it). A small `out_l` (the body's box)
    /// costs a small part of the whole.
    pub fn inverse(
        &self,
        spec: &[f64],
        out_l: &Layout,
        out: &mut [f64],
        work: &mut FdmWorkspace,
    ) -> Result<SolveInfo, SolverError> {
        check_len("spectral vector", self.layout.len, spec.len())?;
        check_len("solve output", out_l.len, out.len())?;
        let t = &mut work.buf[0];
        let mut flops = 0.0;
        for c in 0..3 {
            let blk = &self.layout.blocks[c];
            let n = blk.len();
            require(
                t.len() >= n,
                "workspace length",
                t.len() as f64,
                "smaller than a component",
            )?;
            let sc = &spec[blk.offset..blk.offset + n];
            flops += self.inverse_component(c, sc, out_l, out, t)?;
        }
        Ok(SolveInfo { flops, rhs: 1 })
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
