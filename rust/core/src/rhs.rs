//! Phase (a) of a stage: the right-hand side of `K s' = rhs` and the explicit terms, in
//! five passes over memory.
//!
//! The numbers are those of the plain sequence in [`crate::fluid`] (face velocity,
//! vorticity, convection, fringe, body force) followed by the combination
//! `F = *2 (qs / dt - nu alpha C w) + hs (gamma N + zeta N_prev)` and `rhs = C^T F`, bit
//! for bit: each pass sums the rows of one stencil ([`Stencil::row`]) and, while a row
//! is in cache, computes the pointwise terms that follow it with the same expressions
//! in the same order. Per stage (E: one pass over an interior-edge array, F: over a
//! face array):
//! 1. `qs = C s`, with `u = qs / area + u_inf` and `*2 qs` (E in, 3 F out);
//! 2. `circ = C^T *2 qs`, with `w = *1^-1 circ` and the convection's two edge products
//!    `omega_a <u_f>` (`omega = circ / dual area`, never stored) (3 F in, 3 E out);
//! 3. the convection `-(omega x u)` from the edge products, with the fringe
//!    (2 E + F in, F out);
//! 4. `C w` with the combination `F` (E + 3 F in, F out);
//! 5. `rhs = C^T F` (F in, E out);
//!
//! 8 E + 13 F, against 13 E + 19 F for the plain sequence.

#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::fluid::{convection_terms, BodyForce, ConvectionWork, Fringe};
use crate::operators::{curl_t_terms, curl_terms, Operators, Stencil, Weight};
use rayon::prelude::*;

/// Array passes of [`stage_rhs`] over interior edges and over faces (see the module
/// documentation).
pub const PASSES: (usize, usize) = (8, 13);

/// The coefficients of a stage's combination: `1 / dt`, `nu alpha`, `gamma` and `zeta`
/// (zero when there is no previous evaluation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StageCoef {
    pub inv_dt: f64,
    pub nu_alpha: f64,
    pub gamma: f64,
    pub zeta: f64,
}

/// The arrays of [`stage_rhs`]: its inputs `s` (interior edges) and `n_prev` (faces),
/// and what it writes: `qs = C s`, the face velocity `u`, the explicit terms `n_cur`,
/// `w = *1^-1 C^T *2 C s` (edges), the right-hand side `rhs` (edges), and face scratch
/// `tmpf`.
pub struct RhsFields<'a> {
    pub s: &'a [f64],
    pub n_prev: &'a [f64],
    pub qs: &'a mut [f64],
    pub u: &'a mut [f64],
    pub n_cur: &'a mut [f64],
    pub w: &'a mut [f64],
    pub rhs: &'a mut [f64],
    pub tmpf: &'a mut [f64],
}

/// The right-hand side of a stage at velocity `u_inf` (see the module documentation),
/// with the fringe and the body force `(force, t)` if given. Allocates nothing.
pub fn stage_rhs(
    ops: &Operators,
    conv: &mut ConvectionWork,
    fringe: Option<&Fringe>,
    body: Option<(&BodyForce, f64)>,
    u_inf: [f64; 3],
    coef: StageCoef,
    f: RhsFields<'_>,
) {
    velocity_pass(ops, f.s, u_inf, f.qs, f.u, f.tmpf);
    vorticity_pass(ops, f.tmpf, f.u, conv, f.w);
    convection_pass(ops, conv, f.u, fringe, u_inf, f.n_cur);
    if let Some((bf, t)) = body {
        bf.add(t, f.n_cur);
    }
    combine_pass(ops, f.w, f.qs, f.n_cur, f.n_prev, coef, f.tmpf);
    ops.curl_t(f.tmpf, f.rhs);
}

/// Pass 1: `qs = C s`, `u = qs / area + u_inf`, `t = *2 qs`.
fn velocity_pass(
    ops: &Operators,
    s: &[f64],
    u_inf: [f64; 3],
    qs: &mut [f64],
    u: &mut [f64],
    t: &mut [f64],
) {
    let fl = &ops.faces;
    let parts = fl
        .split_mut(qs)
        .into_iter()
        .zip(fl.split_mut(u))
        .zip(fl.split_mut(t));
    for (c, ((q, uu), tt)) in parts.enumerate() {
        let terms = curl_terms(&ops.edges, s, c);
        let st = Stencil::new(&fl.blocks[c], &terms);
        let slab = st.slab();
        if slab == 0 {
            continue;
        }
        let wa = ops.weights(c, Operators::inv_area_weight);
        let w2 = ops.weights(c, Operators::star2_weight);
        q.par_chunks_mut(slab)
            .zip(uu.par_chunks_mut(slab))
            .zip(tt.par_chunks_mut(slab))
            .enumerate()
            .for_each(|(k, ((q, uu), tt))| velocity_plane(k, &st, q, uu, tt, wa, w2, u_inf[c]));
    }
}

crate::wide! {
    /// Plane `k` of [`velocity_pass`] (face blocks start at the origin).
    fn velocity_plane(
        k: usize,
        st: &Stencil<'_, '_>,
        q: &mut [f64],
        u: &mut [f64],
        t: &mut [f64],
        wa: [&[f64]; 3],
        w2: [&[f64]; 3],
        uc: f64,
    ) {
        let nx = st.os[0];
        let (wax, w2x) = (&wa[0][..nx], &w2[0][..nx]);
        for j in 0..st.os[1] {
            let r = j * nx..(j + 1) * nx;
            let qr = &mut q[r.clone()];
            st.row(k, j, qr);
            let (sa, s2) = (wa[1][j] * wa[2][k], w2[1][j] * w2[2][k]);
            let (ur, tr) = (&mut u[r.clone()][..nx], &mut t[r][..nx]);
            let qr = &qr[..nx];
            for i in 0..nx {
                ur[i] = qr[i] * (sa * wax[i]) + uc;
                tr[i] = qr[i] * (s2 * w2x[i]);
            }
        }
    }
}

/// One edge product of the convection: the face velocity component `uf` (face block
/// shape `fs`) averaged across axis `g` (`stride_g` apart) with the weights `lo`, `hi`.
#[derive(Clone, Copy)]
struct Product<'a> {
    uf: &'a [f64],
    fs: [usize; 3],
    g: usize,
    stride_g: usize,
    lo: &'a [f64],
    hi: &'a [f64],
}

/// Pass 2: `circ = C^T t`, `w = *1^-1 circ`, and with `omega = circ / dual area` the
/// edge products `pa[a] = omega_a <u_{a+1}>`, `pb[a] = omega_a <u_{a+2}>`.
fn vorticity_pass(ops: &Operators, t: &[f64], u: &[f64], conv: &mut ConvectionWork, w: &mut [f64]) {
    let el = &ops.edges;
    let ConvectionWork { pa, pb, lo, hi } = conv;
    let parts = el
        .split_mut(w)
        .into_iter()
        .zip(el.split_mut(pa))
        .zip(el.split_mut(pb));
    for (a, ((wc, xa), xb)) in parts.enumerate() {
        let eb = el.blocks[a];
        let terms = curl_t_terms(&ops.faces, t, a);
        let st = Stencil::new(&eb, &terms);
        let slab = st.slab();
        if slab == 0 {
            continue;
        }
        let w1 = ops.weights(a, Operators::inv_dual_area_weight);
        let w2 = ops.weights(a, Operators::star1_inv_weight);
        let prods = [(a + 1) % 3, (a + 2) % 3].map(|f| {
            let g = 3 - a - f;
            let fs = ops.faces.blocks[f].shape;
            Product {
                uf: ops.faces.comp(u, f),
                fs,
                g,
                stride_g: [1, fs[0], fs[0] * fs[1]][g],
                lo: &lo[g],
                hi: &hi[g],
            }
        });
        wc.par_chunks_mut(slab)
            .zip(xa.par_chunks_mut(slab))
            .zip(xb.par_chunks_mut(slab))
            .enumerate()
            .for_each(|(k, ((wc, xa), xb))| {
                vorticity_plane(k, &st, eb.origin, wc, xa, xb, w1, w2, &prods)
            });
    }
}

crate::wide! {
    /// Plane `k` of [`vorticity_pass`] (`o`: the edge block's origin).
    fn vorticity_plane(
        k: usize,
        st: &Stencil<'_, '_>,
        o: [usize; 3],
        w: &mut [f64],
        pa: &mut [f64],
        pb: &mut [f64],
        w1: [&[f64]; 3],
        w2: [&[f64]; 3],
        prods: &[Product<'_>; 2],
    ) {
        let nx = st.os[0];
        let (wx1, wx2) = (&w1[0][o[0]..o[0] + nx], &w2[0][o[0]..o[0] + nx]);
        for j in 0..st.os[1] {
            let r = j * nx..(j + 1) * nx;
            let wr = &mut w[r.clone()];
            st.row(k, j, wr);
            let s1 = w1[1][o[1] + j] * w1[2][o[2] + k];
            let s2 = w2[1][o[1] + j] * w2[2][o[2] + k];
            product_row(&mut pa[r.clone()], wr, s1, wx1, &prods[0], o, j, k);
            product_row(&mut pb[r], wr, s1, wx1, &prods[1], o, j, k);
            let wr = &mut wr[..nx];
            for i in 0..nx {
                wr[i] = wr[i] * s2 * wx2[i];
            }
        }
    }
}

/// `out = omega <u_f>` on edge row `(j, k)` (`omega = circ (s1 wx1)`), as
/// [`crate::fluid::convection`] forms it.
#[inline(always)]
fn product_row(
    out: &mut [f64],
    circ: &[f64],
    s1: f64,
    wx1: &[f64],
    p: &Product<'_>,
    o: [usize; 3],
    j: usize,
    k: usize,
) {
    let nx = out.len();
    let base = o[0] + p.fs[0] * ((o[1] + j) + p.fs[1] * (o[2] + k));
    let uh = &p.uf[base..base + nx];
    let ul = &p.uf[base - p.stride_g..base - p.stride_g + nx];
    let (circ, wx1) = (&circ[..nx], &wx1[..nx]);
    if p.g == 0 {
        let (wl, wh) = (&p.lo[o[0]..o[0] + nx], &p.hi[o[0]..o[0] + nx]);
        for i in 0..nx {
            let om = circ[i] * (s1 * wx1[i]);
            out[i] = om * (wl[i] * ul[i] + wh[i] * uh[i]);
        }
    } else {
        let idx = if p.g == 1 { o[1] + j } else { o[2] + k };
        let (wl, wh) = (p.lo[idx], p.hi[idx]);
        for i in 0..nx {
            let om = circ[i] * (s1 * wx1[i]);
            out[i] = om * (wl * ul[i] + wh * uh[i]);
        }
    }
}

/// Pass 3: `n = -(omega x u)` from the edge products, then `n -= lambda (u - u_inf)`.
fn convection_pass(
    ops: &Operators,
    conv: &ConvectionWork,
    u: &[f64],
    fringe: Option<&Fringe>,
    u_inf: [f64; 3],
    n: &mut [f64],
) {
    let fl = &ops.faces;
    for (c, out) in fl.split_mut(n).into_iter().enumerate() {
        let terms = convection_terms(&ops.edges, &conv.pa, &conv.pb, c);
        let st = Stencil::new(&fl.blocks[c], &terms);
        let slab = st.slab();
        if slab == 0 {
            continue;
        }
        let uc = fl.comp(u, c);
        let rate = fringe.map(|f| f.rates(c));
        out.par_chunks_mut(slab)
            .zip(uc.par_chunks(slab))
            .enumerate()
            .for_each(|(k, (o, uu))| convection_plane(k, &st, o, uu, rate, u_inf[c]));
    }
}

crate::wide! {
    /// Plane `k` of [`convection_pass`].
    fn convection_plane(
        k: usize,
        st: &Stencil<'_, '_>,
        n: &mut [f64],
        u: &[f64],
        rate: Option<&[f64]>,
        uc: f64,
    ) {
        let nx = st.os[0];
        for j in 0..st.os[1] {
            let r = j * nx..(j + 1) * nx;
            let o = &mut n[r.clone()];
            st.row(k, j, o);
            if let Some(rate) = rate {
                let (o, uu, rt) = (&mut o[..nx], &u[r][..nx], &rate[..nx]);
                for i in 0..nx {
                    o[i] -= rt[i] * (uu[i] - uc);
                }
            }
        }
    }
}

/// Pass 4: `f = *2 (qs / dt - nu alpha C w) + hs (gamma n + zeta n_prev)` (the
/// explicit terms are velocities, and `*2` times their fluxes `area u` is `hs u`).
fn combine_pass(
    ops: &Operators,
    w: &[f64],
    qs: &[f64],
    n: &[f64],
    np: &[f64],
    coef: StageCoef,
    f: &mut [f64],
) {
    let fl = &ops.faces;
    for (c, out) in fl.split_mut(f).into_iter().enumerate() {
        let terms = curl_terms(&ops.edges, w, c);
        let st = Stencil::new(&fl.blocks[c], &terms);
        let slab = st.slab();
        if slab == 0 {
            continue;
        }
        let w1: [&[f64]; 3] = std::array::from_fn(|d| ops.weight(Operators::star2_weight(c, d), d));
        let w2: [&[f64]; 3] =
            std::array::from_fn(|d| ops.weight(if d == c { Weight::Hs } else { Weight::One }, d));
        let (qs, n, np) = (fl.comp(qs, c), fl.comp(n, c), fl.comp(np, c));
        out.par_chunks_mut(slab)
            .zip(qs.par_chunks(slab))
            .zip(n.par_chunks(slab).zip(np.par_chunks(slab)))
            .enumerate()
            .for_each(|(k, ((o, q), (nn, pp)))| combine_plane(k, &st, o, q, nn, pp, w1, w2, coef));
    }
}

crate::wide! {
    /// Plane `k` of [`combine_pass`].
    fn combine_plane(
        k: usize,
        st: &Stencil<'_, '_>,
        f: &mut [f64],
        qs: &[f64],
        n: &[f64],
        np: &[f64],
        w1: [&[f64]; 3],
        w2: [&[f64]; 3],
        coef: StageCoef,
    ) {
        let nx = st.os[0];
        let (wx1, wx2) = (&w1[0][..nx], &w2[0][..nx]);
        let StageCoef {
            inv_dt,
            nu_alpha: va,
            gamma: g,
            zeta: z,
        } = coef;
        for j in 0..st.os[1] {
            let r = j * nx..(j + 1) * nx;
            let fr = &mut f[r.clone()];
            st.row(k, j, fr);
            let (s1, s2) = (w1[1][j] * w1[2][k], w2[1][j] * w2[2][k]);
            let (fr, qr, nr, pr) = (&mut fr[..nx], &qs[r.clone()][..nx], &n[r.clone()][..nx], &np[r][..nx]);
            for i in 0..nx {
                fr[i] = s1 * wx1[i] * (qr[i] * inv_dt - va * fr[i])
                    + s2 * wx2[i] * (g * nr[i] + z * pr[i]);
            }
        }
    }
}
