//! The fluid's explicit terms and diagnostics, on top of [`Operators`].
//!
//! Fields: the stream function `s` on interior edges; fluxes `q = C s + q_inf` and
//! face velocities `u_c = q_c / area_c` on faces; the vorticity `omega` on interior
//! edges (`omega_c = (C^T *2 C s)_c / dual area`, zero on boundary edges).
//!
//! Convection is in rotational form, `-(omega x u)` (the gradient `|u|^2 / 2` is
//! absorbed by the pressure and removed by `C^T`), discretised so that it exchanges
//! no kinetic energy `sum_faces vol_c u_c N_c`: face velocities reach an edge by a
//! volume-weighted average across one axis, products return to faces by the adjoint
//! (plain) average. Both are second order on smoothly stretched grids.

#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::operators::{
    kron_map, kron_split, stencil_sum, Block, Layout, Operators, Term, Weight, PAR_MIN,
};
use crate::params::FringeParams;
use rayon::prelude::*;

/// `u = qs / area + u_inf`: face velocities from the fluxes `qs = C s` (one pass).
pub fn face_velocity(ops: &Operators, qs: &[f64], u_inf: [f64; 3], u: &mut [f64]) {
    for (c, part) in ops.faces.split_mut(u).into_iter().enumerate() {
        let w = ops.weights(c, Operators::inv_area_weight);
        let uc = u_inf[c];
        kron_map(
            &ops.faces.blocks[c],
            w,
            ops.faces.comp(qs, c),
            part,
            |q, w| q * w + uc,
        );
    }
}

/// `circ = C^T *2 qs` (circulation around the dual face of every interior edge),
/// then `omega = circ / dual area` and `w = *1^-1 circ` (vorticity integrated along
/// the edge). `tmp` is face-sized scratch.
pub fn vorticity(ops: &Operators, qs: &[f64], tmp: &mut [f64], omega: &mut [f64], w: &mut [f64]) {
    for (c, part) in ops.faces.split_mut(tmp).into_iter().enumerate() {
        let wt = ops.weights(c, Operators::star2_weight);
        kron_map(
            &ops.faces.blocks[c],
            wt,
            ops.faces.comp(qs, c),
            part,
            |q, w| q * w,
        );
    }
    ops.curl_t(tmp, omega);
    let el = ops.edges;
    for (c, (om, wc)) in el
        .split_mut(omega)
        .into_iter()
        .zip(el.split_mut(w))
        .enumerate()
    {
        let w1 = ops.weights(c, Operators::inv_dual_area_weight);
        let w2 = ops.weights(c, Operators::star1_inv_weight);
        kron_split(&el.blocks[c], w1, w2, om, wc);
    }
}

/// Scratch of the convection kernel.
#[derive(Clone, Debug)]
pub struct ConvectionWork {
    /// `pa[a] = omega_a * <u_{a+1}>`, `pb[a] = omega_a * <u_{a+2}>` on edges `a`.
    pub(crate) pa: Vec<f64>,
    pub(crate) pb: Vec<f64>,
    /// Volume-weighted averaging from cells `i-1`, `i` to node `i`, per axis:
    /// `lo[d][i] = h[i-1] / (2 hs[i])`, `hi[d][i] = h[i] / (2 hs[i])` (interior nodes).
    pub(crate) lo: [Vec<f64>; 3],
    pub(crate) hi: [Vec<f64>; 3],
}

impl ConvectionWork {
    pub fn new(ops: &Operators) -> ConvectionWork {
        let lo = std::array::from_fn(|d| {
            let (h, hs) = (ops.widths(d), ops.dual_widths(d));
            (0..hs.len())
                .map(|i| {
                    if i == 0 || i == h.len() {
                        0.0
                    } else {
                        h[i - 1] / (2.0 * hs[i])
                    }
                })
                .collect()
        });
        let hi = std::array::from_fn(|d| {
            let (h, hs) = (ops.widths(d), ops.dual_widths(d));
            (0..hs.len())
                .map(|i| {
                    if i == 0 || i == h.len() {
                        0.0
                    } else {
                        h[i] / (2.0 * hs[i])
                    }
                })
                .collect()
        });
        ConvectionWork {
            pa: vec![0.0; ops.edges.len],
            pb: vec![0.0; ops.edges.len],
            lo,
            hi,
        }
    }
}

/// `out[e] = omega[e] * <u_f>` on edge component `a`, the face velocity `u_f`
/// averaged (volume-weighted) across the axis `g` that separates face and edge.
fn edge_product(
    ops: &Operators,
    a: usize,
    f: usize,
    omega: &[f64],
    u: &[f64],
    lo: &[f64],
    hi: &[f64],
    out: &mut [f64],
) {
    let g = 3 - a - f;
    let fb = ops.faces.blocks[f];
    let eb = ops.edges.blocks[a];
    let uf = ops.faces.comp(u, f);
    let om = ops.edges.comp(omega, a);
    let es = eb.shape;
    let fs = fb.shape;
    let stride_g = [1, fs[0], fs[0] * fs[1]][g];
    let o = eb.origin;
    let body = |(k, plane): (usize, &mut [f64])| {
        edge_product_plane(k, plane, [es, fs, o], g, stride_g, om, uf, lo, hi)
    };
    let slab = es[0] * es[1];
    if out.len() >= PAR_MIN {
        out.par_chunks_mut(slab).enumerate().for_each(body);
    } else {
        out.chunks_mut(slab).enumerate().for_each(body);
    }
}

crate::wide! {
    /// Plane `k` of [`edge_product`] (`dims`: the edge block's shape, the face block's
    /// shape, the edge block's origin).
    fn edge_product_plane(
        k: usize,
        plane: &mut [f64],
        dims: [[usize; 3]; 3],
        g: usize,
        stride_g: usize,
        om: &[f64],
        uf: &[f64],
        lo: &[f64],
        hi: &[f64],
    ) {
        let [es, fs, o] = dims;
        for j in 0..es[1] {
            // Face-local index of the edge's "upper" cell (global coordinates: faces
            // start at the origin).
            let base = (o[0]) + fs[0] * ((o[1] + j) + fs[1] * (o[2] + k));
            let row = j * es[0];
            let orow = &mut plane[row..row + es[0]];
            let omrow = &om[k * es[0] * es[1] + row..k * es[0] * es[1] + row + es[0]];
            let uh = &uf[base..base + es[0]];
            let ul = &uf[base - stride_g..base - stride_g + es[0]];
            if g == 0 {
                let (wl, wh) = (&lo[o[0]..o[0] + es[0]], &hi[o[0]..o[0] + es[0]]);
                for i in 0..es[0] {
                    orow[i] = omrow[i] * (wl[i] * ul[i] + wh[i] * uh[i]);
                }
            } else {
                let idx = if g == 1 { o[1] + j } else { o[2] + k };
                let (wl, wh) = (lo[idx], hi[idx]);
                for i in 0..es[0] {
                    orow[i] = omrow[i] * (wl * ul[i] + wh * uh[i]);
                }
            }
        }
        }
}

/// `n = -(omega x u)` on faces (velocity units). Only faces whose normal node is
/// interior are meaningful (the others never reach an interior edge through `C^T`).
pub fn convection(
    ops: &Operators,
    omega: &[f64],
    u: &[f64],
    work: &mut ConvectionWork,
    n: &mut [f64],
) {
    let el = ops.edges;
    {
        let pa = el.split_mut(&mut work.pa);
        let pb = el.split_mut(&mut work.pb);
        for (a, (xa, xb)) in pa.into_iter().zip(pb).enumerate() {
            let (f1, f2) = ((a + 1) % 3, (a + 2) % 3);
            edge_product(
                ops,
                a,
                f1,
                omega,
                u,
                &work.lo[3 - a - f1],
                &work.hi[3 - a - f1],
                xa,
            );
            edge_product(
                ops,
                a,
                f2,
                omega,
                u,
                &work.lo[3 - a - f2],
                &work.hi[3 - a - f2],
                xb,
            );
        }
    }
    for (c, out) in ops.faces.split_mut(n).into_iter().enumerate() {
        stencil_sum(
            out,
            &ops.faces.blocks[c],
            &convection_terms(&el, &work.pa, &work.pb, c),
        );
    }
}

/// The stencil of face component `c` of the convection from the edge products `pa`,
/// `pb` (layout `el`): `(omega x u)_c = omega_a u_b - omega_b u_a`, `(c, a, b)` cyclic;
/// `omega_a <u_b> = pa[a]` (`b = a + 1`) averaged to face `c` across `b`, and
/// `omega_b <u_a> = pb[b]` (`a = b + 2`) averaged to face `c` across `a`.
pub(crate) fn convection_terms<'a>(
    el: &'a Layout,
    pa: &'a [f64],
    pb: &'a [f64],
    c: usize,
) -> [Term<'a>; 4] {
    let (a, b) = ((c + 1) % 3, (c + 2) % 3);
    let mut eb = [0isize; 3];
    eb[b] = 1;
    let mut ea = [0isize; 3];
    ea[a] = 1;
    let (pa, pb) = (el.comp(pa, a), el.comp(pb, b));
    let (ba, bb): (&Block, &Block) = (&el.blocks[a], &el.blocks[b]);
    [
        Term {
            src: pa,
            sb: ba,
            shift: [0, 0, 0],
            w: -0.5,
        },
        Term {
            src: pa,
            sb: ba,
            shift: eb,
            w: -0.5,
        },
        Term {
            src: pb,
            sb: bb,
            shift: [0, 0, 0],
            w: 0.5,
        },
        Term {
            src: pb,
            sb: bb,
            shift: ea,
            w: 0.5,
        },
    ]
}

/// The fringe rates `lambda(x)` at the x-positions of every face component.
#[derive(Clone, Debug)]
pub struct Fringe {
    /// `rate[c][i]`: rate at x-index `i` of face component `c` (nodes for `c = 0`,
    /// cell centres otherwise).
    rate: [Vec<f64>; 3],
}

impl Fringe {
    pub fn new(ops: &Operators, p: &FringeParams) -> Fringe {
        let x = &ops.grid.axes[0];
        let nodes: Vec<f64> = x.nodes.iter().map(|&v| p.rate(v)).collect();
        let cells: Vec<f64> = x.centers().iter().map(|&v| p.rate(v)).collect();
        Fringe {
            rate: [nodes, cells.clone(), cells],
        }
    }

    /// `n += -lambda(x) (u - u_inf)` on every face.
    pub fn add(&self, ops: &Operators, u: &[f64], u_inf: [f64; 3], n: &mut [f64]) {
        for (c, out) in ops.faces.split_mut(n).into_iter().enumerate() {
            let b = ops.faces.blocks[c];
            let uc = ops.faces.comp(u, c);
            let r = &self.rate[c];
            let nx = b.shape[0];
            out.par_chunks_mut(nx)
                .zip(uc.par_chunks(nx))
                .for_each(|(o, uu)| {
                    for i in 0..nx {
                        o[i] -= r[i] * (uu[i] - u_inf[c]);
                    }
                });
        }
    }

    /// The rates of face component `c`, by x-index.
    pub(crate) fn rates(&self, c: usize) -> &[f64] {
        &self.rate[c]
    }

    /// Largest rate.
    pub fn max_rate(&self) -> f64 {
        self.rate.iter().flatten().fold(0.0, |a: f64, &b| a.max(b))
    }
}

/// A body force `f(x, t) = g(t) f0(x)` on faces (velocity units per time), e.g. for
/// manufactured solutions.
pub struct BodyForce {
    /// `f0` on all faces.
    pub field: Vec<f64>,
    /// `g(t)`.
    pub factor: Box<dyn Fn(f64) -> f64 + Send + Sync>,
}

impl BodyForce {
    /// `n += g(t) f0`.
    pub fn add(&self, t: f64, n: &mut [f64]) {
        let g = (self.factor)(t);
        n.par_iter_mut()
            .zip(self.field.par_iter())
            .for_each(|(a, b)| *a += g * b);
    }
}

/// The larger of two non-negative numbers, NaN if either is NaN.
#[inline(always)]
fn max_nan(x: f64, y: f64) -> f64 {
    0.5 * (x + y + (x - y).abs())
}

crate::wide! {
    /// The largest `max(|u0_i|, |u0_i+1|) ih0_i + max(|b0_i|, |b1_i|) cy
    /// + max(|c0_i|, |c1_i|) cz` over a row of `ih0.len()` cells (from 0), NaN if any
    /// term is NaN.
    fn cfl_row(
        u0: &[f64],
        ih0: &[f64],
        b0: &[f64],
        b1: &[f64],
        cy: f64,
        c0: &[f64],
        c1: &[f64],
        cz: f64,
    ) -> f64 {
        const L: usize = 8;
        let n = ih0.len();
        let (u0, b0, b1, c0, c1) = (&u0[..n + 1], &b0[..n], &b1[..n], &c0[..n], &c1[..n]);
        // A macro, not a closure: a closure would be compiled without the body's
        // target features and called per cell.
        macro_rules! cell {
            ($i:expr) => {{
                let i = $i;
                max_nan(u0[i].abs(), u0[i + 1].abs()) * ih0[i]
                    + max_nan(b0[i].abs(), b1[i].abs()) * cy
                    + max_nan(c0[i].abs(), c1[i].abs()) * cz
            }};
        }
        let mut m = [0.0f64; L];
        let mut nan = [false; L];
        let mut i = 0;
        while i + L <= n {
            for l in 0..L {
                let v = cell!(i + l);
                m[l] = if v > m[l] { v } else { m[l] };
                nan[l] |= v.is_nan();
            }
            i += L;
        }
        let (mut best, mut any_nan) = (0.0f64, false);
        for l in 0..L {
            best = best.max(m[l]);
            any_nan |= nan[l];
        }
        for i in i..n {
            let v = cell!(i);
            best = if v > best { v } else { best };
            any_nan |= v.is_nan();
        }
        if any_nan {
            f64::NAN
        } else {
            best
        }
    }
}

/// The CFL number `dt * max over cells of sum_c max(|u_c|) / h_c` (the larger of a
/// cell's two face velocities per axis); NaN if a velocity is.
pub fn cfl_number(ops: &Operators, u: &[f64], dt: f64) -> f64 {
    let n = ops.n;
    let fl = &ops.faces;
    let (u0, u1, u2) = (fl.comp(u, 0), fl.comp(u, 1), fl.comp(u, 2));
    let (s0, s1, s2) = (fl.blocks[0].shape, fl.blocks[1].shape, fl.blocks[2].shape);
    let ih = [
        ops.weight(Weight::InvH, 0),
        ops.weight(Weight::InvH, 1),
        ops.weight(Weight::InvH, 2),
    ];
    let nan_max = |a: f64, b: f64| {
        if a.is_nan() || b.is_nan() {
            f64::NAN
        } else {
            a.max(b)
        }
    };
    let m = (0..n[2])
        .into_par_iter()
        .map(|k| {
            (0..n[1]).fold(0.0f64, |m, j| {
                let r0 = s0[0] * (j + s0[1] * k);
                let r1 = s1[0] * (j + s1[1] * k);
                let r1p = s1[0] * (j + 1 + s1[1] * k);
                let r2 = s2[0] * (j + s2[1] * k);
                let r2p = s2[0] * (j + s2[1] * (k + 1));
                let v = cfl_row(
                    &u0[r0..],
                    &ih[0][..n[0]],
                    &u1[r1..],
                    &u1[r1p..],
                    ih[1][j],
                    &u2[r2..],
                    &u2[r2p..],
                    ih[2][k],
                );
                nan_max(m, v)
            })
        })
        .reduce(|| 0.0, nan_max);
    m * dt
}

/// `max |D q| / volume` over cells: the discrete divergence of the velocity.
pub fn max_divergence(ops: &Operators, q: &[f64], cells: &mut [f64]) -> f64 {
    ops.div(q, cells);
    ops.star3(cells);
    cells.par_iter().map(|x| x.abs()).reduce(|| 0.0, max_nan)
}

/// True if every entry is finite.
pub fn all_finite(v: &[f64]) -> bool {
    v.par_iter().all(|x| x.is_finite())
}
