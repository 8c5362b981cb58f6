//! Discrete exterior calculus on the staggered grid, as matrix-free stencils.
//!
//! The incidence operators (entries 0 and +-1) are named by where they live:
//! * `grad_n` = d0 = G_n: interior nodes -> interior edges;
//! * `curl` = d1 = C: interior edges -> faces (the discrete curl; edge values are
//!   circulations, face values are fluxes);
//! * `div` = d2 = D: faces -> cells;
//!
//! and their transposes `grad_n_t`, `curl_t`. Because they are incidence matrices,
//! `D C = 0` and `C G_n = 0` hold exactly. The metric lives only in the diagonal Hodge
//! stars (`star0`..`star3`), each a Kronecker product of 1-D weights, so stretching
//! enters nowhere else:
//! * `*0` (interior nodes) = dual volume `hs_x hs_y hs_z`;
//! * `*1` (edge `c`) = dual area / primal length = `hs_a hs_b / h_c`;
//! * `*2` (face `c`) = dual length / primal area = `hs_c / (h_a h_b)`;
//! * `*3` (cells) = 1 / cell volume.
//!
//! Here `h` are cell widths, `hs` dual widths at nodes, and `(c, a, b)` cyclic.
//!
//! # Layouts
//! A field is one flat `&[f64]` holding its three components one after the other
//! (component 0, then 1, then 2), each an x-fastest 3-D block. A [`Layout`] records,
//! per component, the block's shape and the global integer coordinates of its first
//! entry. Global coordinates index cells along an axis where the entity sits at cell
//! centres and nodes where it sits at nodes (the convention of `grid.rs`): an edge of
//! component `c` at `(i, j, k)` is the full edge `(i, j, k)`, and its interior-edge
//! array index is `(i, j, k)` minus one along the two node axes. The same stencil code
//! serves full arrays and sub-boxes ([`CellBox`]).

#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::grid::Grid;
use rayon::prelude::*;

/// One component of a field block: its shape, global origin and offset in the flat vector.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Block {
    pub origin: [usize; 3],
    pub shape: [usize; 3],
    pub offset: usize,
}

impl Block {
    /// Number of entries.
    pub fn len(&self) -> usize {
        self.shape[0] * self.shape[1] * self.shape[2]
    }
    /// True if the block holds no entries.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Flat index (within the whole vector) of the entry at global coordinates `g`,
    /// or `None` if `g` is outside the block.
    pub fn index(&self, g: [usize; 3]) -> Option<usize> {
        let mut l = [0usize; 3];
        for d in 0..3 {
            if g[d] < self.origin[d] || g[d] >= self.origin[d] + self.shape[d] {
                return None;
            }
            l[d] = g[d] - self.origin[d];
        }
        Some(self.offset + l[0] + self.shape[0] * (l[1] + self.shape[1] * l[2]))
    }
}

/// A three-component field layout (edges or faces, full or a sub-box).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    pub blocks: [Block; 3],
    pub len: usize,
}

impl Layout {
    fn from_parts(parts: [([usize; 3], [usize; 3]); 3]) -> Layout {
        let mut off = 0;
        let blocks = parts.map(|(origin, shape)| {
            let b = Block {
                origin,
                shape,
                offset: off,
            };
            off += b.len();
            b
        });
        Layout { blocks, len: off }
    }

    /// The stream-function unknowns: interior edges (boundary-tangential edges
    /// dropped), component `c` of shape `grid.interior_edge_shape(c)`, origin 1 along
    /// the two node axes.
    pub fn interior_edges(grid: &Grid) -> Layout {
        Layout::from_parts(std::array::from_fn(|c| {
            let mut o = [1, 1, 1];
            o[c] = 0;
            (o, grid.interior_edge_shape(c))
        }))
    }

    /// All faces, component `c` of shape `grid.face_shape(c)`.
    pub fn faces(grid: &Grid) -> Layout {
        Layout::from_parts(std::array::from_fn(|c| ([0, 0, 0], grid.face_shape(c))))
    }

    /// Edges of a cell box: component `c` spans cells `lo..hi` along `c` and nodes
    /// `lo..=hi` along the other two axes (all interior: see [`CellBox::new`]).
    pub fn box_edges(b: &CellBox) -> Layout {
        Layout::from_parts(std::array::from_fn(|c| {
            let mut s = [0; 3];
            for d in 0..3 {
                s[d] = b.hi[d] - b.lo[d] + usize::from(d != c);
            }
            (b.lo, s)
        }))
    }

    /// Faces of a cell box: component `c` spans nodes `lo..=hi` along `c` and cells
    /// `lo..hi` along the other two. Every edge of a box face is a box edge, so
    /// `curl_t` of a box-face field is exact on box edges, and `curl` of box edges is
    /// exact on box faces.
    pub fn box_faces(b: &CellBox) -> Layout {
        Layout::from_parts(std::array::from_fn(|c| {
            let mut s = [0; 3];
            for d in 0..3 {
                s[d] = b.hi[d] - b.lo[d] + usize::from(d == c);
            }
            (b.lo, s)
        }))
    }

    /// Component `c` of `v`.
    pub fn comp<'a>(&self, v: &'a [f64], c: usize) -> &'a [f64] {
        let b = &self.blocks[c];
        &v[b.offset..b.offset + b.len()]
    }

    /// The three components of `v`, mutably.
    pub fn split_mut<'a>(&self, v: &'a mut [f64]) -> [&'a mut [f64]; 3] {
        let (a, rest) = v.split_at_mut(self.blocks[1].offset);
        let (b, c) = rest.split_at_mut(self.blocks[2].offset - self.blocks[1].offset);
        [a, b, &mut c[..self.blocks[2].len()]]
    }

    /// Copies the entries of `src` (layout `sl`) that lie in `self` into `dst`;
    /// entries of `self` outside `sl` are set to zero.
    pub fn gather(&self, dst: &mut [f64], sl: &Layout, src: &[f64]) {
        let parts = self.split_mut(dst);
        for (c, out) in parts.into_iter().enumerate() {
            out.fill(0.0);
            stencil_add(
                out,
                &self.blocks[c],
                sl.comp(src, c),
                &sl.blocks[c],
                [0, 0, 0],
                1.0,
            );
        }
    }
}

/// A box of cells `lo..hi` (per axis) around the body, used to restrict operators and
/// solves to where the immersed boundary acts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CellBox {
    pub lo: [usize; 3],
    pub hi: [usize; 3],
}

impl CellBox {
    /// A box of cells `lo..hi`. Its nodes must be interior (`lo >= 1`, `hi <= n - 1`),
    /// so that all box edges are stream-function unknowns.
    pub fn new(grid: &Grid, lo: [usize; 3], hi: [usize; 3]) -> Option<CellBox> {
        let n = grid.cells();
        (0..3)
            .all(|d| lo[d] >= 1 && lo[d] < hi[d] && hi[d] < n[d])
            .then_some(CellBox { lo, hi })
    }

    /// The smallest box whose cells cover `[lo, hi]` (coordinates), grown by `margin`
    /// cells on every side; `None` if it does not fit inside the grid's interior.
    pub fn covering(grid: &Grid, lo: [f64; 3], hi: [f64; 3], margin: usize) -> Option<CellBox> {
        let mut l = [0; 3];
        let mut u = [0; 3];
        for d in 0..3 {
            let x = &grid.axes[d].nodes;
            let i0 = x.partition_point(|&v| v <= lo[d]).saturating_sub(1);
            let i1 = x.partition_point(|&v| v < hi[d]).max(i0 + 1);
            l[d] = i0.checked_sub(margin)?;
            u[d] = i1 + margin;
        }
        CellBox::new(grid, l, u)
    }
}

/// `out[t] += w * src[t + shift]` in global coordinates, for every entry `t` of `ob`
/// whose shifted position lies in `sb`.
pub(crate) fn stencil_add(
    out: &mut [f64],
    ob: &Block,
    src: &[f64],
    sb: &Block,
    shift: [isize; 3],
    w: f64,
) {
    let os = ob.shape;
    let ss = sb.shape;
    let d: [isize; 3] =
        std::array::from_fn(|k| ob.origin[k] as isize + shift[k] - sb.origin[k] as isize);
    let i0 = (-d[0]).max(0) as usize;
    let i1 = (ss[0] as isize - d[0]).min(os[0] as isize).max(i0 as isize) as usize;
    if i0 >= i1 || os[0] * os[1] == 0 {
        return;
    }
    let slab = os[0] * os[1];
    let body =
        |(k, plane): (usize, &mut [f64])| stencil_add_plane(k, plane, os, ss, d, (i0, i1), src, w);
    if out.len() >= PAR_MIN {
        out.par_chunks_mut(slab).enumerate().for_each(body);
    } else {
        out.chunks_mut(slab).enumerate().for_each(body);
    }
}

crate::wide! {
    /// Plane `k` of [`stencil_add`].
    fn stencil_add_plane(
        k: usize,
        plane: &mut [f64],
        os: [usize; 3],
        ss: [usize; 3],
        d: [isize; 3],
        range: (usize, usize),
        src: &[f64],
        w: f64,
    ) {
        let (i0, i1) = range;
        let sk = k as isize + d[2];
        if sk < 0 || sk >= ss[2] as isize {
            return;
        }
        for j in 0..os[1] {
            let sj = j as isize + d[1];
            if sj < 0 || sj >= ss[1] as isize {
                continue;
            }
            let srow = (sj as usize + ss[1] * sk as usize) * ss[0];
            let s0 = (srow as isize + d[0] + i0 as isize) as usize;
            let o = &mut plane[j * os[0] + i0..j * os[0] + i1];
            add_scaled(o, &src[s0..s0 + (i1 - i0)], w);
        }
    }
}

/// One term of [`stencil_sum`]: `w * src[t + shift]` (global coordinates).
#[derive(Clone, Copy)]
pub(crate) struct Term<'a> {
    pub src: &'a [f64],
    pub sb: &'a Block,
    pub shift: [isize; 3],
    pub w: f64,
}

/// A stencil `out[t] = sum_terms w * src[t + shift]` on the entries of an output block
/// (terms whose shifted position falls outside their block contribute zero), prepared
/// once: per term its local offset and valid x-range. [`Stencil::row`] sums one output
/// row; [`stencil_sum`] runs it over a whole block, and the fused passes of a stage's
/// explicit terms (`rhs.rs`) combine each row with others while it is in cache.
pub(crate) struct Stencil<'a, 'b> {
    terms: &'b [Term<'a>],
    pre: [([isize; 3], usize, usize); 8],
    /// The output block's shape.
    pub os: [usize; 3],
}

impl<'a, 'b> Stencil<'a, 'b> {
    pub(crate) fn new(ob: &Block, terms: &'b [Term<'a>]) -> Stencil<'a, 'b> {
        let os = ob.shape;
        let mut pre = [([0isize; 3], 0usize, 0usize); 8];
        assert!(terms.len() <= pre.len());
        for (p, t) in pre.iter_mut().zip(terms) {
            let d: [isize; 3] = std::array::from_fn(|k| {
                ob.origin[k] as isize + t.shift[k] - t.sb.origin[k] as isize
            });
            let i0 = (-d[0]).max(0) as usize;
            let i1 = (t.sb.shape[0] as isize - d[0])
                .min(os[0] as isize)
                .max(i0 as isize) as usize;
            *p = (d, i0, i1);
        }
        Stencil { terms, pre, os }
    }

    /// Entries per z-plane of the output block.
    pub(crate) fn slab(&self) -> usize {
        self.os[0] * self.os[1]
    }

    /// Output row `(j, k)` into `row` (`os[0]` entries): zero, then the terms in order.
    #[inline(always)]
    pub(crate) fn row(&self, k: usize, j: usize, row: &mut [f64]) {
        row.fill(0.0);
        for (t, &(d, i0, i1)) in self.terms.iter().zip(self.pre.iter()) {
            let ss = t.sb.shape;
            let sk = k as isize + d[2];
            let sj = j as isize + d[1];
            if i0 >= i1 || sk < 0 || sk >= ss[2] as isize || sj < 0 || sj >= ss[1] as isize {
                continue;
            }
            let s0 = ((sj as usize + ss[1] * sk as usize) * ss[0]) as isize + d[0] + i0 as isize;
            let src = &t.src[s0 as usize..s0 as usize + (i1 - i0)];
            add_scaled(&mut row[i0..i1], src, t.w);
        }
    }
}

/// `out[t] = sum_terms w * src[t + shift]` (terms whose shifted position falls outside
/// their block contribute zero), in one pass over `out`.
pub(crate) fn stencil_sum(out: &mut [f64], ob: &Block, terms: &[Term<'_>]) {
    let st = Stencil::new(ob, terms);
    let slab = st.slab();
    if slab == 0 {
        return;
    }
    let body = |(k, plane): (usize, &mut [f64])| stencil_sum_plane(k, plane, &st);
    if out.len() >= PAR_MIN {
        out.par_chunks_mut(slab).enumerate().for_each(body);
    } else {
        out.chunks_mut(slab).enumerate().for_each(body);
    }
}

crate::wide! {
    /// Plane `k` of [`stencil_sum`].
    fn stencil_sum_plane(k: usize, plane: &mut [f64], st: &Stencil<'_, '_>) {
        let nx = st.os[0];
        for j in 0..st.os[1] {
            st.row(k, j, &mut plane[j * nx..(j + 1) * nx]);
        }
    }
}

/// `o += w s`, exactly `o + s` or `o - s` for `w = 1` or `-1` (inlined into the
/// stencils' full-width loops).
#[inline(always)]
fn add_scaled(o: &mut [f64], s: &[f64], w: f64) {
    if w == 1.0 {
        o.iter_mut().zip(s).for_each(|(a, b)| *a += *b);
    } else if w == -1.0 {
        o.iter_mut().zip(s).for_each(|(a, b)| *a -= *b);
    } else {
        o.iter_mut().zip(s).for_each(|(a, b)| *a += w * *b);
    }
}

/// Arrays smaller than this are processed on one thread.
pub(crate) const PAR_MIN: usize = 1 << 15;

/// `data[t] *= w0[g0] * w1[g1] * w2[g2]` with `g` the global coordinates of entry `t`.
pub(crate) fn scale_block(data: &mut [f64], b: &Block, w: [&[f64]; 3]) {
    let s = b.shape;
    let o = b.origin;
    let slab = s[0] * s[1];
    if slab == 0 {
        return;
    }
    let wx = &w[0][o[0]..o[0] + s[0]];
    let body = |(k, plane): (usize, &mut [f64])| scale_plane(plane, wx, w[1], w[2][o[2] + k], s, o);
    if data.len() >= PAR_MIN {
        data.par_chunks_mut(slab).enumerate().for_each(body);
    } else {
        data.chunks_mut(slab).enumerate().for_each(body);
    }
}

crate::wide! {
    /// Plane `k` of [`scale_block`]: `wk = w2[o2 + k]`.
    fn scale_plane(plane: &mut [f64], wx: &[f64], wy: &[f64], wk: f64, s: [usize; 3], o: [usize; 3]) {
        for j in 0..s[1] {
            let wjk = wk * wy[o[1] + j];
            for (v, x) in plane[j * s[0]..(j + 1) * s[0]].iter_mut().zip(wx) {
                *v *= wjk * x;
            }
        }
    }
}

/// `dst[t] = f(src[t], w0[g0] w1[g1] w2[g2])` with `g` the global coordinates of
/// entry `t` of block `b`, in one pass.
pub(crate) fn kron_map(
    b: &Block,
    w: [&[f64]; 3],
    src: &[f64],
    dst: &mut [f64],
    f: impl Fn(f64, f64) -> f64 + Sync,
) {
    let (s, o) = (b.shape, b.origin);
    let nx = s[0];
    if nx == 0 || s[1] * s[2] == 0 {
        return;
    }
    let wx = &w[0][o[0]..o[0] + nx];
    let body = |(row, d): (usize, &mut [f64])| {
        let (j, k) = (row % s[1], row / s[1]);
        let wjk = w[1][o[1] + j] * w[2][o[2] + k];
        let x = &src[row * nx..(row + 1) * nx];
        for i in 0..nx {
            d[i] = f(x[i], wjk * wx[i]);
        }
    };
    if dst.len() >= PAR_MIN {
        dst[..b.len()].par_chunks_mut(nx).enumerate().for_each(body);
    } else {
        dst[..b.len()].chunks_mut(nx).enumerate().for_each(body);
    }
}

crate::wide! {
    /// One row of [`kron_split`].
    fn split_row(a: &mut [f64], c: &mut [f64], wx1: &[f64], wx2: &[f64], s1: f64, s2: f64) {
        for (((a, c), w1), w2) in a.iter_mut().zip(c.iter_mut()).zip(wx1).zip(wx2) {
            *c = *a * s2 * w2;
            *a *= s1 * w1;
        }
    }
}

/// In one pass: `b2[t] = x[t] * W2(t)` and then `x[t] *= W1(t)` (Kronecker weights
/// `W1`, `W2` as in [`kron_map`]).
pub(crate) fn kron_split(
    b: &Block,
    w1: [&[f64]; 3],
    w2: [&[f64]; 3],
    x: &mut [f64],
    b2: &mut [f64],
) {
    let (s, o) = (b.shape, b.origin);
    let nx = s[0];
    if nx == 0 || s[1] * s[2] == 0 {
        return;
    }
    let (wx1, wx2) = (&w1[0][o[0]..o[0] + nx], &w2[0][o[0]..o[0] + nx]);
    let body = |(row, (a, c)): (usize, (&mut [f64], &mut [f64]))| {
        let (j, k) = (row % s[1], row / s[1]);
        let s1 = w1[1][o[1] + j] * w1[2][o[2] + k];
        let s2 = w2[1][o[1] + j] * w2[2][o[2] + k];
        split_row(a, c, wx1, wx2, s1, s2);
    };
    let n = b.len();
    if n >= PAR_MIN {
        x[..n]
            .par_chunks_mut(nx)
            .zip(b2[..n].par_chunks_mut(nx))
            .enumerate()
            .for_each(body);
    } else {
        x[..n]
            .chunks_mut(nx)
            .zip(b2[..n].chunks_mut(nx))
            .enumerate()
            .for_each(body);
    }
}

/// The stencil of face component `c` of `C s` (`s` of layout `sl`):
/// `q_c = s_a(t) + s_b(t + e_a) - s_a(t + e_b) - s_b(t)` with `(c, a, b)` cyclic.
pub(crate) fn curl_terms<'a>(sl: &'a Layout, s: &'a [f64], c: usize) -> [Term<'a>; 4] {
    let (a, b) = ((c + 1) % 3, (c + 2) % 3);
    let (sa, sb) = (sl.comp(s, a), sl.comp(s, b));
    let (ba, bb) = (&sl.blocks[a], &sl.blocks[b]);
    [
        Term {
            src: sa,
            sb: ba,
            shift: [0, 0, 0],
            w: 1.0,
        },
        Term {
            src: sb,
            sb: bb,
            shift: e(a),
            w: 1.0,
        },
        Term {
            src: sa,
            sb: ba,
            shift: e(b),
            w: -1.0,
        },
        Term {
            src: sb,
            sb: bb,
            shift: [0, 0, 0],
            w: -1.0,
        },
    ]
}

/// The stencil of edge component `ed` of `C^T q` (`q` of layout `ql`).
pub(crate) fn curl_t_terms<'a>(ql: &'a Layout, q: &'a [f64], ed: usize) -> [Term<'a>; 4] {
    // Faces c1 with a = ed: r_a(x) += q_c1(x) - q_c1(x - e_b), b = c1 + 2.
    let c1 = (ed + 2) % 3;
    let b = (c1 + 2) % 3;
    // Faces c2 with b = ed: r_b(x) += q_c2(x - e_a) - q_c2(x), a = c2 + 1.
    let c2 = (ed + 1) % 3;
    let a = (c2 + 1) % 3;
    let (q1, q2) = (ql.comp(q, c1), ql.comp(q, c2));
    let (b1, b2) = (&ql.blocks[c1], &ql.blocks[c2]);
    [
        Term {
            src: q1,
            sb: b1,
            shift: [0, 0, 0],
            w: 1.0,
        },
        Term {
            src: q1,
            sb: b1,
            shift: neg(e(b)),
            w: -1.0,
        },
        Term {
            src: q2,
            sb: b2,
            shift: neg(e(a)),
            w: 1.0,
        },
        Term {
            src: q2,
            sb: b2,
            shift: [0, 0, 0],
            w: -1.0,
        },
    ]
}

/// Unit vector along axis `d` as a signed shift.
fn e(d: usize) -> [isize; 3] {
    let mut v = [0; 3];
    v[d] = 1;
    v
}

fn neg(v: [isize; 3]) -> [isize; 3] {
    v.map(|x| -x)
}

/// Which 1-D weight to use along an axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Weight {
    One,
    /// Cell widths `h` (indexed by cell).
    H,
    /// `1 / h`.
    InvH,
    /// Dual widths `hs` (indexed by node).
    Hs,
    /// `1 / hs`.
    InvHs,
}

/// The grid's metric and the stencils of the exterior calculus.
#[derive(Clone, Debug)]
pub struct Operators {
    pub grid: Grid,
    /// Cells per axis.
    pub n: [usize; 3],
    /// Interior-edge layout (the stream-function unknowns).
    pub edges: Layout,
    /// Full face layout (fluxes).
    pub faces: Layout,
    /// Interior-node shape (gauge potentials), origin 1 on every axis.
    pub nodes: Block,
    /// Cell shape.
    pub cells: Block,
    h: [Vec<f64>; 3],
    inv_h: [Vec<f64>; 3],
    hs: [Vec<f64>; 3],
    inv_hs: [Vec<f64>; 3],
    ones: Vec<f64>,
}

impl Operators {
    pub fn new(grid: &Grid) -> Operators {
        let n = grid.cells();
        let h = std::array::from_fn(|d| grid.axes[d].widths());
        let hs: [Vec<f64>; 3] = std::array::from_fn(|d| grid.axes[d].dual_widths());
        let inv_h =
            std::array::from_fn(|d: usize| grid.axes[d].widths().iter().map(|x| 1.0 / x).collect());
        let inv_hs = std::array::from_fn(|d| hs[d].iter().map(|x| 1.0 / x).collect());
        let m = n.iter().max().unwrap() + 1;
        Operators {
            grid: grid.clone(),
            n,
            edges: Layout::interior_edges(grid),
            faces: Layout::faces(grid),
            nodes: Block {
                origin: [1, 1, 1],
                shape: n.map(|x| x - 1),
                offset: 0,
            },
            cells: Block {
                origin: [0, 0, 0],
                shape: n,
                offset: 0,
            },
            h,
            inv_h,
            hs,
            inv_hs,
            ones: vec![1.0; m],
        }
    }

    /// The 1-D weight vector `w` along axis `d`, indexed by global coordinate.
    pub fn weight(&self, w: Weight, d: usize) -> &[f64] {
        match w {
            Weight::One => &self.ones,
            Weight::H => &self.h[d],
            Weight::InvH => &self.inv_h[d],
            Weight::Hs => &self.hs[d],
            Weight::InvHs => &self.inv_hs[d],
        }
    }

    /// Cell widths along axis `d`.
    pub fn widths(&self, d: usize) -> &[f64] {
        &self.h[d]
    }

    /// Dual widths (at nodes `0..=n`) along axis `d`.
    pub fn dual_widths(&self, d: usize) -> &[f64] {
        &self.hs[d]
    }

    /// The three 1-D weight vectors of component `c` for the weight rule `w(c, d)`.
    pub fn weights(&self, c: usize, w: impl Fn(usize, usize) -> Weight) -> [&[f64]; 3] {
        [
            self.weight(w(c, 0), 0),
            self.weight(w(c, 1), 1),
            self.weight(w(c, 2), 2),
        ]
    }

    /// Multiplies every component `c` of `v` (layout `l`) by the Kronecker weight
    /// `w(c, d)` (component, axis).
    pub fn scale(&self, l: &Layout, v: &mut [f64], w: impl Fn(usize, usize) -> Weight) {
        for (c, part) in l.split_mut(v).into_iter().enumerate() {
            let ws = [
                self.weight(w(c, 0), 0),
                self.weight(w(c, 1), 1),
                self.weight(w(c, 2), 2),
            ];
            scale_block(part, &l.blocks[c], ws);
        }
    }

    /// Edge Hodge star `*1` weights: `hs_a hs_b / h_c` for edge component `c`.
    pub fn star1_weight(c: usize, d: usize) -> Weight {
        if c == d {
            Weight::InvH
        } else {
            Weight::Hs
        }
    }
    /// `*1^-1`.
    pub fn star1_inv_weight(c: usize, d: usize) -> Weight {
        if c == d {
            Weight::H
        } else {
            Weight::InvHs
        }
    }
    /// Face Hodge star `*2` weights: `hs_c / (h_a h_b)` for face component `c`.
    pub fn star2_weight(c: usize, d: usize) -> Weight {
        if c == d {
            Weight::Hs
        } else {
            Weight::InvH
        }
    }
    /// Inverse face area `1 / (h_a h_b)` (flux -> velocity).
    pub fn inv_area_weight(c: usize, d: usize) -> Weight {
        if c == d {
            Weight::One
        } else {
            Weight::InvH
        }
    }
    /// Face area `h_a h_b` (velocity -> flux).
    pub fn area_weight(c: usize, d: usize) -> Weight {
        if c == d {
            Weight::One
        } else {
            Weight::H
        }
    }
    /// Inverse dual area `1 / (hs_a hs_b)` of edge `c` (circulation -> vorticity).
    pub fn inv_dual_area_weight(c: usize, d: usize) -> Weight {
        if c == d {
            Weight::One
        } else {
            Weight::InvHs
        }
    }

    /// `s <- *1 s` on interior edges.
    pub fn star1(&self, s: &mut [f64]) {
        self.scale(&self.edges, s, Self::star1_weight);
    }
    /// `s <- *1^-1 s` on interior edges.
    pub fn star1_inv(&self, s: &mut [f64]) {
        self.scale(&self.edges, s, Self::star1_inv_weight);
    }
    /// `q <- *2 q` on faces.
    pub fn star2(&self, q: &mut [f64]) {
        self.scale(&self.faces, q, Self::star2_weight);
    }
    /// `q <- *2^-1 q` on faces.
    pub fn star2_inv(&self, q: &mut [f64]) {
        self.scale(&self.faces, q, |c, d| {
            if c == d {
                Weight::InvHs
            } else {
                Weight::H
            }
        });
    }
    /// `phi <- *0 phi` on interior nodes (dual volumes).
    pub fn star0(&self, phi: &mut [f64]) {
        scale_block(phi, &self.nodes, [&self.hs[0], &self.hs[1], &self.hs[2]]);
    }
    /// `phi <- *0^-1 phi` on interior nodes.
    pub fn star0_inv(&self, phi: &mut [f64]) {
        scale_block(
            phi,
            &self.nodes,
            [&self.inv_hs[0], &self.inv_hs[1], &self.inv_hs[2]],
        );
    }
    /// `p <- *3 p` on cells (1 / volume).
    pub fn star3(&self, p: &mut [f64]) {
        scale_block(
            p,
            &self.cells,
            [&self.inv_h[0], &self.inv_h[1], &self.inv_h[2]],
        );
    }

    /// Number of interior nodes.
    pub fn num_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// `q = C s` (d1): circulations on the edges of layout `sl` to fluxes on the faces
    /// of layout `ql`; `q_c = s_a(t) + s_b(t + e_a) - s_a(t + e_b) - s_b(t)` with
    /// `(c, a, b)` cyclic. Edges absent from `sl` count as zero (with the interior
    /// layout these are exactly the boundary-tangential edges, `s = 0`).
    pub fn curl_blocks(&self, sl: &Layout, s: &[f64], ql: &Layout, q: &mut [f64]) {
        for (c, out) in ql.split_mut(q).into_iter().enumerate() {
            stencil_sum(out, &ql.blocks[c], &curl_terms(sl, s, c));
        }
    }

    /// `r = C^T q`: fluxes on the faces of `ql` to the edges of layout `rl` (the
    /// transpose of [`Operators::curl_blocks`]; faces absent from `ql` count as zero).
    pub fn curl_t_blocks(&self, ql: &Layout, q: &[f64], rl: &Layout, r: &mut [f64]) {
        for (ed, out) in rl.split_mut(r).into_iter().enumerate() {
            stencil_sum(out, &rl.blocks[ed], &curl_t_terms(ql, q, ed));
        }
    }

    /// `q = C s` from all interior edges to all faces. On return every face holds
    /// the flux of the velocity `C s`; boundary-normal faces hold zero.
    pub fn curl(&self, s: &[f64], q: &mut [f64]) {
        self.curl_blocks(&self.edges, s, &self.faces, q);
    }

    /// `r = C^T q` from all faces to all interior edges.
    pub fn curl_t(&self, q: &[f64], r: &mut [f64]) {
        self.curl_t_blocks(&self.faces, q, &self.edges, r);
    }

    /// `d = D q` (d2): the net outflux of every cell.
    pub fn div(&self, q: &[f64], d: &mut [f64]) {
        d.fill(0.0);
        for c in 0..3 {
            let qc = self.faces.comp(q, c);
            stencil_add(d, &self.cells, qc, &self.faces.blocks[c], e(c), 1.0);
            stencil_add(d, &self.cells, qc, &self.faces.blocks[c], [0, 0, 0], -1.0);
        }
    }

    /// `s = G_n phi` (d0): node differences along every interior edge; the gauge
    /// potential `phi` lives on interior nodes and is zero on boundary nodes.
    pub fn grad_n(&self, phi: &[f64], s: &mut [f64]) {
        for (c, out) in self.edges.split_mut(s).into_iter().enumerate() {
            out.fill(0.0);
            let ob = &self.edges.blocks[c];
            stencil_add(out, ob, phi, &self.nodes, e(c), 1.0);
            stencil_add(out, ob, phi, &self.nodes, [0, 0, 0], -1.0);
        }
    }

    /// `phi = G_n^T s`: interior edges to interior nodes.
    pub fn grad_n_t(&self, s: &[f64], phi: &mut [f64]) {
        phi.fill(0.0);
        for c in 0..3 {
            let sc = self.edges.comp(s, c);
            let sb = &self.edges.blocks[c];
            stencil_add(phi, &self.nodes, sc, sb, neg(e(c)), 1.0);
            stencil_add(phi, &self.nodes, sc, sb, [0, 0, 0], -1.0);
        }
    }

    /// Adds the fluxes of the uniform velocity `u` to `q` (every face, boundary faces
    /// included): `q_c += u_c * area_c`.
    pub fn add_uniform_flux(&self, u: [f64; 3], q: &mut [f64]) {
        for (c, part) in self.faces.split_mut(q).into_iter().enumerate() {
            if u[c] == 0.0 {
                continue;
            }
            let b = &self.faces.blocks[c];
            let (a, bb) = ((c + 1) % 3, (c + 2) % 3);
            let s = b.shape;
            let body = |(k, plane): (usize, &mut [f64])| {
                for j in 0..s[1] {
                    for (i, v) in plane[j * s[0]..(j + 1) * s[0]].iter_mut().enumerate() {
                        let idx = [i, j, k];
                        *v += u[c] * self.h[a][idx[a]] * self.h[bb][idx[bb]];
                    }
                }
            };
            part.par_chunks_mut(s[0] * s[1]).enumerate().for_each(body);
        }
    }
}
