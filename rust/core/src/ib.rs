//! The immersed boundary: interpolation `E`, spreading `H` and the implicit force system.
//!
//! # Spaces and layouts
//! * Face vectors (`q`, fluxes = velocity x primal face area) concatenate the three face
//!   components `c = 0, 1, 2`, each in the grid layout of [`Grid::face_shape`]`(c)`
//!   (`i + n0 * (j + n1 * k)`); [`face_offsets`] gives where each component starts.
//! * Lagrangian vectors (velocities `U`, forces `f`) are component-major: entry
//!   `c * N + l` is component `c` at point `l` of the body (`N` points).
//!
//! # Operators
//! With `phi` the 1-D kernel, `h_d` the (uniform) grid spacing along `d` at the point and
//! `A_f` the primal area of face `f` (component `c`, position `x_f`):
//!
//! ```text
//! E[(c,l), f] = prod_d phi((x_f,d - X_l,d) / h_d) / A_f          (velocity at X_l from fluxes)
//! H           = E^T W,   W = diag(w_l),   w_l = dA_l * h            (Lagrangian volume weight)
//! ```
//!
//! so `E` interpolates the velocity `q_f / A_f` with the dimensionless tensor-product
//! kernel, and `(H f)_f = l*_f * sum_l delta_h(x_f - X_l) f_l w_l` with `l*_f` the dual edge
//! length through `f` and `delta_h = prod phi / (A_f l*_f)` (`= prod phi / h^3` in the uniform
//! box): `H f` is the body force integrated along the dual edge, i.e. it lives where the
//! `*2`-weighted (dual-circulation) momentum equation lives, the space `C^T` acts on.
//! The exact adjoint relation, tested to round-off, is
//!
//! ```text
//! <E q, f>_W = sum_l w_l sum_c (E q)_(c,l) f_(c,l) = sum_f q_f (H f)_f = <q, H f>,
//! ```
//!
//! both sides being the discrete power `integral u . f dV`.
//!
//! # The force system
//! The fluid side provides `K = C^T A C` (symmetric positive definite on interior edges,
//! gauge included) through [`StreamOperator`]. A step with the implicit boundary force reads
//!
//! ```text
//! K s* = C^T r                                   provisional stream function
//! Q f  = U_b - E q*,   Q = E C K^-1 C^T H         q* = C s* + q_inf, the provisional flux
//! s    = s* + K^-1 C^T H f                        so that E (C s + q_inf) = U_b
//! ```
//!
//! where `r` is the right-hand side of the `*2`-weighted momentum equation per unit time
//! (so that `K` contains `*2 / dt`), to which `H f` is added. `f` is then the force per unit
//! mass the body exerts on the fluid (an acceleration density); the force of the fluid on the
//! body is `-rho sum_l w_l f_l` ([`crate::forces::body_force`]).
//!
//! `Q = S W` with `S = E C K^-1 C^T E^T` symmetric positive definite (when `E C` has full
//! row rank). [`IbSystem`] stores the Cholesky factor of `S`; a solve is
//! `f = W^-1 S^-1 b`. The product `g = W f = S^-1 b` (what is spread, and what sums to the
//! force) does not depend on the choice of surface weights.

use crate::body::{Body, PlateParams};
use crate::delta::Kernel;
use crate::error::SolverError;
use crate::fdm::{FdmSolver, FdmWorkspace, KCoef};
use crate::forces::{body_force, ForceRecord};
use crate::grid::{count, lin, Grid};
use crate::operators::{CellBox, Layout, Operators};
use crate::packed::{FactorError, PackedCholesky};
use crate::simulation::{Correction, ForcingSystem};
use faer::Par;
use rayon::prelude::*;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// What the fluid solver provides to build the force system.
///
/// Edge vectors are the stream-function unknowns the operator works on (all interior
/// edges, or those of a box around the body) in its own layout; face vectors are the
/// operator's faces. [`StreamOperator::face_index`] maps a face of the global layout
/// ([`face_offsets`]) to the operator's face index; every face the delta stencils touch
/// must be one of the operator's faces, and `C^T` of a field on those faces, and `C` of
/// the operator's edges on them, must be exact (true for the full grid, and for the
/// edges and faces of a box of cells).
pub trait StreamOperator: Sync {
    /// Number of edge unknowns.
    fn n_edges(&self) -> usize;
    /// Number of faces.
    fn n_faces(&self) -> usize;
    /// The operator's index of the global face `face`, `None` if it has no such face.
    fn face_index(&self, face: usize) -> Option<usize> {
        (face < self.n_faces()).then_some(face)
    }
    /// `q = C s` (overwrites `q`).
    fn curl(&self, s: &[f64], q: &mut [f64]);
    /// `s = C^T q` (overwrites `s`).
    fn curl_t(&self, q: &[f64], s: &mut [f64]);
    /// Largest number of right-hand sides [`StreamOperator::solve_k_batch`] takes.
    fn max_batch(&self) -> usize {
        usize::MAX
    }
    /// `out = K^-1 rhs` for `m` right-hand sides, both column-major `n_edges x m`.
    fn solve_k_batch(&self, rhs: &[f64], out: &mut [f64], m: usize) -> Result<(), IbError>;
    /// A hash of everything `K` depends on (grid, time step, viscosity, scheme), used in
    /// the cache key of the factorised force system.
    fn fingerprint(&self) -> u64;
}

/// Typed errors of the immersed-boundary module.
#[derive(Clone, Debug, PartialEq)]
pub enum IbError {
    /// The kernel support of a point leaves the uniform part of the grid (or the domain).
    SupportOutsideUniformBox {
        point: usize,
        axis: usize,
        position: f64,
    },
    /// The body's point spacing and the grid spacing differ too much for a well-posed
    /// force system (ratio allowed: 0.5 to 2).
    SpacingMismatch {
        body_spacing: f64,
        grid_spacing: f64,
    },
    /// A vector or matrix has the wrong size.
    DimensionMismatch {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// The force system is not numerically positive definite (Cholesky failed at `pivot`).
    NotPositiveDefinite { pivot: usize },
    /// The force system contains non-finite values.
    NonFinite,
    /// A cached factor was made for another grid, body, kernel or operator.
    KeyMismatch { expected: String, got: String },
    /// A cached factor's data is malformed.
    BadFactorData(&'static str),
    /// The stream operator failed (its own error, as text).
    Operator(String),
    /// A stop was requested ([`crate::interrupt`]) before the build finished.
    Interrupted,
}

impl std::fmt::Display for IbError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            IbError::SupportOutsideUniformBox {
                point,
                axis,
                position,
            } => write!(
                f,
                "delta support of Lagrangian point {point} (coordinate {position} on axis {axis}) \
                 leaves the uniform grid box: enlarge the box"
            ),
            IbError::SpacingMismatch {
                body_spacing,
                grid_spacing,
            } => write!(
                f,
                "body point spacing {body_spacing} does not match grid spacing {grid_spacing}"
            ),
            IbError::DimensionMismatch {
                what,
                expected,
                got,
            } => {
                write!(f, "{what}: expected size {expected}, got {got}")
            }
            IbError::NotPositiveDefinite { pivot } => {
                write!(
                    f,
                    "immersed-boundary force system not positive definite (pivot {pivot})"
                )
            }
            IbError::NonFinite => {
                write!(f, "immersed-boundary force system has non-finite entries")
            }
            IbError::KeyMismatch { expected, got } => {
                write!(f, "cached force factor key {got} does not match {expected}")
            }
            IbError::BadFactorData(why) => write!(f, "cached force factor is malformed: {why}"),
            IbError::Operator(why) => write!(f, "stream operator failed: {why}"),
            IbError::Interrupted => write!(f, "force-system build interrupted"),
        }
    }
}

impl std::error::Error for IbError {}

/// Start of each face component in a face vector, and the total: `[0, n_0, n_0 + n_1, n]`.
pub fn face_offsets(grid: &Grid) -> [usize; 4] {
    let n: [usize; 3] = [0, 1, 2].map(|c| count(grid.face_shape(c)));
    [0, n[0], n[0] + n[1], n[0] + n[1] + n[2]]
}

/// FNV-1a 64-bit hash, stable across platforms and versions (cache keys).
#[derive(Clone, Copy, Debug)]
pub struct Fnv64(u64);

impl Default for Fnv64 {
    fn default() -> Self {
        Fnv64(0xcbf2_9ce4_8422_2325)
    }
}

impl Fnv64 {
    pub fn new() -> Self {
        Self::default()
    }
    pub fn write_u64(&mut self, v: u64) {
        for b in v.to_le_bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    pub fn write_f64(&mut self, v: f64) {
        self.write_u64(v.to_bits());
    }
    pub fn write_str(&mut self, s: &str) {
        self.write_u64(s.len() as u64);
        for b in s.bytes() {
            self.0 ^= b as u64;
            self.0 = self.0.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    pub fn finish(&self) -> u64 {
        self.0
    }
}

/// Hash of the grid's node coordinates.
pub fn grid_fingerprint(grid: &Grid) -> u64 {
    let mut h = Fnv64::new();
    for a in &grid.axes {
        h.write_u64(a.nodes.len() as u64);
        for &x in &a.nodes {
            h.write_f64(x);
        }
    }
    h.finish()
}

/// Hash of the body's points and weights.
pub fn body_fingerprint(body: &Body) -> u64 {
    let mut h = Fnv64::new();
    h.write_u64(body.n_points() as u64);
    for (p, w) in body.points.iter().zip(&body.area_weights) {
        p.iter().for_each(|&x| h.write_f64(x));
        h.write_f64(*w);
    }
    h.finish()
}

/// Version of the factor layout and of the force-system definition (part of the key).
pub use crate::packed::FACTOR_FORMAT;

/// Cache key of a factorised force system.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct IbKey {
    pub grid: u64,
    pub body: u64,
    pub kernel: u64,
    pub operator: u64,
    pub format: u64,
}

impl IbKey {
    pub fn new(grid: &Grid, body: &Body, kernel: Kernel, operator_fingerprint: u64) -> IbKey {
        IbKey {
            grid: grid_fingerprint(grid),
            body: body_fingerprint(body),
            kernel: kernel.id(),
            operator: operator_fingerprint,
            format: FACTOR_FORMAT,
        }
    }
    /// A file-name-safe hexadecimal form.
    pub fn to_hex(&self) -> String {
        let mut h = Fnv64::new();
        for v in [
            self.grid,
            self.body,
            self.kernel,
            self.operator,
            self.format,
        ] {
            h.write_u64(v);
        }
        format!(
            "ib{}-{:016x}-{:016x}-{:x}-{:016x}-{:016x}",
            self.format,
            self.grid,
            self.body,
            self.kernel,
            self.operator,
            h.finish()
        )
    }
}

/// A raw pointer that may be shared between threads writing disjoint entries.
#[derive(Clone, Copy)]
struct SharedMut(*mut f64);
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}
impl SharedMut {
    /// The pointer (a method, so that closures capture the whole `Sync` wrapper).
    fn get(self) -> *mut f64 {
        self.0
    }
}

/// Sparse interpolation `E` and spreading `H = E^T W` for one body on one grid.
#[derive(Clone, Debug)]
pub struct Interpolation {
    n_points: usize,
    n_faces: usize,
    kernel: Kernel,
    /// Grid spacing at the body.
    h: f64,
    /// CSR of `E`: rows `c * N + l`, columns = faces (ascending within a row).
    row_ptr: Vec<usize>,
    cols: Vec<usize>,
    vals: Vec<f64>,
    /// Lagrangian volume weights `w_l = dA_l h`.
    weights: Vec<f64>,
    /// CSR of `H = E^T W` over the faces it touches: `t_faces` ascending and unique.
    t_faces: Vec<usize>,
    t_ptr: Vec<usize>,
    t_rows: Vec<usize>,
    t_vals: Vec<f64>,
}

/// Smallest squared Cholesky pivot accepted, relative to the largest diagonal entry of `S`.
const PIVOT_TOL: f64 = 1e-13;

/// Relative tolerance on the uniformity of the grid around the body.
const UNIFORM_TOL: f64 = 1e-9;

impl Interpolation {
    /// Builds the stencils. Errors if a kernel support leaves the uniform box or if the
    /// body's point spacing is far from the grid spacing.
    pub fn new(grid: &Grid, body: &Body, kernel: Kernel) -> Result<Interpolation, IbError> {
        let n_points = body.n_points();
        let offs = face_offsets(grid);
        // Cells on each side of a point's cell that its stencil can reach.
        let w = kernel.reach() as isize;
        // Kernel scale per point and axis, checking uniformity around the point.
        let mut scales = vec![[0.0f64; 3]; n_points];
        for (l, x) in body.points.iter().enumerate() {
            for d in 0..3 {
                let nodes = &grid.axes[d].nodes;
                let n = nodes.len() - 1;
                let cell = nodes.partition_point(|&v| v <= x[d]) as isize - 1;
                let err = IbError::SupportOutsideUniformBox {
                    point: l,
                    axis: d,
                    position: x[d],
                };
                let (lo, hi) = (cell - w, cell + w);
                if cell < 0 || lo < 1 || hi > n as isize - 2 {
                    return Err(err);
                }
                let hd = nodes[cell as usize + 1] - nodes[cell as usize];
                for i in lo..=hi {
                    let wi = nodes[i as usize + 1] - nodes[i as usize];
                    if (wi - hd).abs() > UNIFORM_TOL * hd {
                        return Err(err);
                    }
                }
                scales[l][d] = hd;
            }
        }
        let hmean = if n_points > 0 {
            scales
                .iter()
                .map(|s| (s[0] * s[1] * s[2]).cbrt())
                .sum::<f64>()
                / n_points as f64
        } else {
            body.h
        };
        let (dc, ds) = body.spacing();
        for sp in [dc, ds] {
            if !(0.5 * hmean..=2.0 * hmean).contains(&sp) {
                return Err(IbError::SpacingMismatch {
                    body_spacing: sp,
                    grid_spacing: hmean,
                });
            }
        }
        // Rows of E, built in parallel per (component, point).
        let rows: Vec<(Vec<usize>, Vec<f64>)> = (0..3 * n_points)
            .into_par_iter()
            .map(|r| {
                let (c, l) = (r / n_points, r % n_points);
                let x = body.points[l];
                let hs = scales[l];
                let shape = grid.face_shape(c);
                let mut lists: [Vec<(usize, f64)>; 3] = Default::default();
                for d in 0..3 {
                    let ax = &grid.axes[d];
                    let cell = ax.nodes.partition_point(|&v| v <= x[d]) as isize - 1;
                    for i in (cell - w)..=(cell + w + 1) {
                        let i = i as usize;
                        let xf = if d == c { ax.nodes[i] } else { ax.center(i) };
                        let p = kernel.phi((xf - x[d]) / hs[d]);
                        if p != 0.0 {
                            lists[d].push((i, p));
                        }
                    }
                }
                let mut cols = Vec::with_capacity(lists[0].len() * lists[1].len() * lists[2].len());
                let mut vals = Vec::with_capacity(cols.capacity());
                for &(k, pk) in &lists[2] {
                    for &(j, pj) in &lists[1] {
                        for &(i, pi) in &lists[0] {
                            cols.push(offs[c] + lin(shape, i, j, k));
                            vals.push(pi * pj * pk / grid.face_area(c, [i, j, k]));
                        }
                    }
                }
                (cols, vals)
            })
            .collect();
        let mut row_ptr = Vec::with_capacity(3 * n_points + 1);
        row_ptr.push(0);
        let nnz: usize = rows.iter().map(|r| r.0.len()).sum();
        let mut cols = Vec::with_capacity(nnz);
        let mut vals = Vec::with_capacity(nnz);
        for (c, v) in rows {
            cols.extend(c);
            vals.extend(v);
            row_ptr.push(cols.len());
        }
        let weights: Vec<f64> = (0..n_points)
            .map(|l| body.area_weights[l] * (scales[l][0] * scales[l][1] * scales[l][2]).cbrt())
            .collect();
        Ok(Self::from_rows(
            n_points, offs[3], kernel, hmean, row_ptr, cols, vals, weights,
        ))
    }

    /// Completes the operator from the rows of `E`: the transpose `H = E^T W`.
    #[allow(clippy::too_many_arguments)]
    fn from_rows(
        n_points: usize,
        n_faces: usize,
        kernel: Kernel,
        h: f64,
        row_ptr: Vec<usize>,
        cols: Vec<usize>,
        vals: Vec<f64>,
        weights: Vec<f64>,
    ) -> Interpolation {
        let nnz = vals.len();
        let mut trip: Vec<(usize, usize, f64)> = Vec::with_capacity(nnz);
        for r in 0..3 * n_points {
            let wl = weights[r % n_points];
            for e in row_ptr[r]..row_ptr[r + 1] {
                trip.push((cols[e], r, vals[e] * wl));
            }
        }
        trip.par_sort_unstable_by_key(|t| (t.0, t.1));
        let mut t_faces = Vec::new();
        let mut t_ptr = vec![0];
        let mut t_rows = Vec::with_capacity(nnz);
        let mut t_vals = Vec::with_capacity(nnz);
        for (e, &(f, r, v)) in trip.iter().enumerate() {
            if e == 0 || trip[e - 1].0 != f {
                if e > 0 {
                    t_ptr.push(t_rows.len());
                }
                t_faces.push(f);
            }
            t_rows.push(r);
            t_vals.push(v);
        }
        if !t_faces.is_empty() {
            t_ptr.push(t_rows.len());
        }
        Interpolation {
            n_points,
            n_faces,
            kernel,
            h,
            row_ptr,
            cols,
            vals,
            weights,
            t_faces,
            t_ptr,
            t_rows,
            t_vals,
        }
    }

    /// The same operators on another face numbering (a subset of the faces, e.g. those
    /// of a box of cells): `map(f)` is the new index of global face `f`, `n_faces` the new
    /// length of a face vector. Errors if a stencil face has no new index.
    pub fn restricted(
        &self,
        n_faces: usize,
        map: impl Fn(usize) -> Option<usize>,
    ) -> Result<Interpolation, IbError> {
        let mut cols = Vec::with_capacity(self.cols.len());
        for &f in &self.cols {
            match map(f) {
                Some(i) if i < n_faces => cols.push(i),
                _ => {
                    return Err(IbError::DimensionMismatch {
                        what: "a stencil face outside the restricted faces",
                        expected: n_faces,
                        got: f,
                    })
                }
            }
        }
        Ok(Self::from_rows(
            self.n_points,
            n_faces,
            self.kernel,
            self.h,
            self.row_ptr.clone(),
            cols,
            self.vals.clone(),
            self.weights.clone(),
        ))
    }

    /// Number of Lagrangian points `N`.
    pub fn n_points(&self) -> usize {
        self.n_points
    }
    /// Number of Lagrangian unknowns `3 N`.
    pub fn n_dof(&self) -> usize {
        3 * self.n_points
    }
    /// Length of a face vector.
    pub fn n_faces(&self) -> usize {
        self.n_faces
    }
    /// The kernel.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }
    /// Grid spacing at the body.
    pub fn h(&self) -> f64 {
        self.h
    }
    /// Lagrangian volume weights `w_l = dA_l h` (length `N`).
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }
    /// Stored entries of `E`.
    pub fn nnz(&self) -> usize {
        self.vals.len()
    }
    /// Faces touched by the stencils, ascending.
    pub fn support_faces(&self) -> &[usize] {
        &self.t_faces
    }
    /// Row `r` of `E` as (face indices, weights).
    pub fn row(&self, r: usize) -> (&[usize], &[f64]) {
        let (a, b) = (self.row_ptr[r], self.row_ptr[r + 1]);
        (&self.cols[a..b], &self.vals[a..b])
    }

    /// `u = E q`: velocities at the points (length `3 N`) from face fluxes `q`.
    pub fn interpolate(&self, q: &[f64], u: &mut [f64]) {
        assert_eq!(q.len(), self.n_faces, "interpolate: face vector length");
        assert_eq!(
            u.len(),
            3 * self.n_points,
            "interpolate: Lagrangian vector length"
        );
        u.par_iter_mut()
            .enumerate()
            .with_min_len(64)
            .for_each(|(r, ur)| {
                let (a, b) = (self.row_ptr[r], self.row_ptr[r + 1]);
                *ur = self.cols[a..b]
                    .iter()
                    .zip(&self.vals[a..b])
                    .map(|(&f, &v)| v * q[f])
                    .sum();
            });
    }

    /// `q += H f` (only the support faces are touched).
    pub fn spread_add(&self, f: &[f64], q: &mut [f64]) {
        assert_eq!(q.len(), self.n_faces, "spread: face vector length");
        assert_eq!(
            f.len(),
            3 * self.n_points,
            "spread: Lagrangian vector length"
        );
        let out = SharedMut(q.as_mut_ptr());
        self.t_faces
            .par_iter()
            .enumerate()
            .with_min_len(256)
            .for_each(|(e, &face)| {
                let (a, b) = (self.t_ptr[e], self.t_ptr[e + 1]);
                let s: f64 = self.t_rows[a..b]
                    .iter()
                    .zip(&self.t_vals[a..b])
                    .map(|(&r, &v)| v * f[r])
                    .sum();
                // SAFETY: `t_faces` holds unique indices below `q.len()` (built from sorted,
                // grouped face indices of the stencils), so each entry is written by exactly
                // one iteration, and `q` is exclusively borrowed for the whole call.
                unsafe { *out.get().add(face) += s };
            });
    }

    /// `q = H f` (overwrites the whole face vector).
    pub fn spread(&self, f: &[f64], q: &mut [f64]) {
        q.par_iter_mut().with_min_len(4096).for_each(|v| *v = 0.0);
        self.spread_add(f, q);
    }
}

/// Parameters of the force-system build.
#[derive(Clone, Copy, Debug)]
pub struct IbParams {
    /// Largest number of right-hand sides per batch of `K` solves.
    pub max_batch: usize,
    /// Memory allowed for a batch of edge vectors, in bytes (bounds the batch size).
    pub max_batch_bytes: usize,
    /// Parallelism of the Cholesky factorisation and of the force solves.
    pub par: Par,
}

impl Default for IbParams {
    fn default() -> Self {
        IbParams {
            max_batch: 128,
            max_batch_bytes: 256 << 20,
            par: Par::rayon(0),
        }
    }
}

/// What the build did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct IbBuildInfo {
    /// Size of the force system `3 N`.
    pub n_dof: usize,
    /// Right-hand sides per batch of `K` solves.
    pub batch: usize,
    /// Seconds spent forming `S = E C K^-1 C^T E^T`.
    pub assemble_s: f64,
    /// Seconds spent in the Cholesky factorisation.
    pub factor_s: f64,
    /// `max |S_ij - S_ji| / max |S_ii|` before symmetrisation.
    pub asymmetry: f64,
    /// `(max L_ii / min L_ii)^2`, a lower bound of the condition number of `S`.
    pub cond_lower_bound: f64,
}

impl From<FactorError> for IbError {
    fn from(e: FactorError) -> IbError {
        match e {
            FactorError::NonFinite => IbError::NonFinite,
            FactorError::NotPositiveDefinite { pivot } => IbError::NotPositiveDefinite { pivot },
            FactorError::BadData(what) => IbError::BadFactorData(what),
        }
    }
}

/// The factorised implicit force system of one body on one grid with one operator `K`.
pub struct IbSystem {
    interp: Interpolation,
    /// Lower Cholesky factor of `S`, packed.
    chol: PackedCholesky,
    key: IbKey,
    info: IbBuildInfo,
}

impl IbSystem {
    /// Builds and factorises the force system with default parameters.
    pub fn build(
        grid: &Grid,
        body: &Body,
        kernel: Kernel,
        op: &dyn StreamOperator,
    ) -> Result<IbSystem, IbError> {
        Self::build_with(grid, body, kernel, op, &IbParams::default())
    }

    /// Builds `S = E C K^-1 C^T E^T` column by column with batched `K` solves, then
    /// factorises it. `Q = S W`; see the module documentation.
    pub fn build_with(
        grid: &Grid,
        body: &Body,
        kernel: Kernel,
        op: &dyn StreamOperator,
        params: &IbParams,
    ) -> Result<IbSystem, IbError> {
        let interp = Interpolation::new(grid, body, kernel)?;
        let (nf, ne, n) = (op.n_faces(), op.n_edges(), interp.n_dof());
        let t0 = Instant::now();
        // Rows of E in the operator's face numbering.
        let mut local = Vec::with_capacity(interp.nnz());
        for &f in &interp.cols {
            match op.face_index(f) {
                Some(i) if i < nf => local.push(i),
                _ => {
                    return Err(IbError::DimensionMismatch {
                        what: "a stencil face outside the operator's faces",
                        expected: nf,
                        got: f,
                    })
                }
            }
        }
        let row = |r: usize| {
            let (a, b) = (interp.row_ptr[r], interp.row_ptr[r + 1]);
            (&local[a..b], &interp.vals[a..b])
        };
        let batch = (params.max_batch_bytes / (8 * ne.max(1)))
            .clamp(1, params.max_batch.max(1))
            .min(op.max_batch().max(1))
            .min(n.max(1));
        let groups = rayon::current_num_threads().clamp(1, batch);
        let mut face_bufs = vec![vec![0.0f64; nf]; groups];
        let mut rhs_buf = vec![0.0f64; ne * batch];
        let mut edge_buf = vec![0.0f64; ne * batch];
        let mut out_buf = vec![0.0f64; n * batch];
        let mut s_buf = PackedCholesky::square_buffer(n);
        let mut j0 = 0;
        while j0 < n {
            if crate::interrupt::requested() {
                return Err(IbError::Interrupted);
            }
            let m = batch.min(n - j0);
            let per = m.div_ceil(groups);
            // B = C^T E^T e_j for the batch's columns.
            rhs_buf[..ne * m]
                .par_chunks_mut(ne * per)
                .zip(face_bufs.par_iter_mut())
                .enumerate()
                .for_each(|(g, (cols, fb))| {
                    for (jj, col) in cols.chunks_mut(ne).enumerate() {
                        let (fi, fv) = row(j0 + g * per + jj);
                        fi.iter().zip(fv).for_each(|(&f, &v)| fb[f] = v);
                        op.curl_t(fb, col);
                        fi.iter().for_each(|&f| fb[f] = 0.0);
                    }
                });
            op.solve_k_batch(&rhs_buf[..ne * m], &mut edge_buf[..ne * m], m)?;
            // Columns of S: E C K^-1 B.
            out_buf[..n * m]
                .par_chunks_mut(n * per)
                .zip(edge_buf[..ne * m].par_chunks(ne * per))
                .zip(face_bufs.par_iter_mut())
                .for_each(|((outs, xs), fb)| {
                    for (out, x) in outs.chunks_mut(n).zip(xs.chunks(ne)) {
                        op.curl(x, fb);
                        for (r, o) in out.iter_mut().enumerate() {
                            let (fi, fv) = row(r);
                            *o = fi.iter().zip(fv).map(|(&f, &v)| v * fb[f]).sum();
                        }
                    }
                    // The first phase relies on zeroed face buffers.
                    fb.iter_mut().for_each(|v| *v = 0.0);
                });
            let cols = 2 + j0 * n..2 + (j0 + m) * n;
            s_buf[cols].copy_from_slice(&out_buf[..n * m]);
            j0 += m;
        }
        drop((face_bufs, rhs_buf, edge_buf, out_buf, local));
        if crate::interrupt::requested() {
            return Err(IbError::Interrupted);
        }
        let assemble_s = t0.elapsed().as_secs_f64();
        let key = IbKey::new(grid, body, kernel, op.fingerprint());
        let mut sys = Self::factorise(interp, s_buf, n, key, params.par)?;
        sys.info.batch = batch;
        sys.info.assemble_s = assemble_s;
        Ok(sys)
    }

    /// Symmetrises, factorises and packs `S` (in `buf`, see
    /// [`PackedCholesky::square_buffer`]) in place.
    fn factorise(
        interp: Interpolation,
        buf: Vec<f64>,
        n: usize,
        key: IbKey,
        par: Par,
    ) -> Result<IbSystem, IbError> {
        let t0 = Instant::now();
        let (chol, stats) =
            PackedCholesky::factor_in_place(buf, n, PIVOT_TOL, par).map_err(IbError::from)?;
        let info = IbBuildInfo {
            n_dof: n,
            batch: 0,
            assemble_s: 0.0,
            factor_s: t0.elapsed().as_secs_f64(),
            asymmetry: stats.asymmetry,
            cond_lower_bound: stats.cond_lower_bound,
        };
        Ok(IbSystem {
            interp,
            chol,
            key,
            info,
        })
    }

    /// Solves `Q f = rhs_slip` (`rhs_slip = U_b - E q*`, length `3 N`); `f` is the force per
    /// unit mass on the fluid at the points. Does not allocate.
    pub fn solve_forces(&self, rhs_slip: &[f64], f: &mut [f64]) {
        let n = self.chol.n();
        assert_eq!(rhs_slip.len(), n, "solve_forces: right-hand side length");
        assert_eq!(f.len(), n, "solve_forces: force length");
        f.copy_from_slice(rhs_slip);
        self.chol
            .solve_in_place(f)
            .expect("solve_forces: lengths checked");
        let np = self.interp.n_points();
        for (r, v) in f.iter_mut().enumerate() {
            *v /= self.interp.weights[r % np];
        }
    }

    /// The interpolation and spreading operators.
    pub fn interpolation(&self) -> &Interpolation {
        &self.interp
    }
    /// The cache key.
    pub fn key(&self) -> IbKey {
        self.key
    }
    /// What the build did.
    pub fn info(&self) -> IbBuildInfo {
        self.info
    }
    /// Size of the force system `3 N`.
    pub fn n_dof(&self) -> usize {
        self.chol.n()
    }
    /// Applies the factorised `S = L L^T` to `x` (a check of the factor: `Q f = S (W f)`).
    pub fn apply_s(&self, x: &[f64], y: &mut [f64]) {
        self.chol.apply(x, y)
    }

    /// The factor as a flat vector: `[FACTOR_FORMAT, n, L packed by columns (lower part)]`,
    /// `n (n + 1) / 2` factor entries, shared (no copy). Store it with
    /// [`IbSystem::key`]'s [`IbKey::to_hex`].
    pub fn factor_data(&self) -> &Arc<Vec<f64>> {
        self.chol.data()
    }

    /// Rebuilds a system from [`IbSystem::factor_data`]. `key` is the key the data was
    /// stored under; it must equal the key of (`grid`, `body`, `kernel`,
    /// `operator_fingerprint`).
    pub fn from_factor(
        grid: &Grid,
        body: &Body,
        kernel: Kernel,
        operator_fingerprint: u64,
        key: &IbKey,
        data: Vec<f64>,
    ) -> Result<IbSystem, IbError> {
        let want = IbKey::new(grid, body, kernel, operator_fingerprint);
        if want != *key {
            return Err(IbError::KeyMismatch {
                expected: want.to_hex(),
                got: key.to_hex(),
            });
        }
        let interp = Interpolation::new(grid, body, kernel)?;
        let n = interp.n_dof();
        let (chol, dmin, dmax) = PackedCholesky::from_data(data, n).map_err(IbError::from)?;
        let info = IbBuildInfo {
            n_dof: n,
            cond_lower_bound: if n > 0 { (dmax / dmin).powi(2) } else { 1.0 },
            ..Default::default()
        };
        Ok(IbSystem {
            interp,
            chol,
            key: want,
            info,
        })
    }
}

/// The smallest uniform box `(lo, hi)` that holds `plate` and the delta support of its
/// points at spacing `h`: the plate's bounding box grown by `(reach + 1) h` (2 h for
/// [`Kernel::Roma3`], 3 h for [`Kernel::Peskin4`]), whatever the cells' alignment.
pub fn required_uniform_box(plate: &PlateParams, kernel: Kernel, h: f64) -> ([f64; 3], [f64; 3]) {
    let (lo, hi) = plate.bounding_box();
    let m = (kernel.reach() as f64 + 1.0) * h;
    (lo.map(|v| v - m), hi.map(|v| v + m))
}

/// The global face `f` (layout of [`face_offsets`]) as (component, grid index).
fn decode_face(grid: &Grid, offs: &[usize; 4], f: usize) -> (usize, [usize; 3]) {
    let c = (0..3)
        .find(|&c| f < offs[c + 1])
        .expect("face index out of range");
    let s = grid.face_shape(c);
    let r = f - offs[c];
    (c, [r % s[0], (r / s[0]) % s[1], r / (s[0] * s[1])])
}

/// The smallest box of cells whose faces hold every face the stencils touch.
fn support_box(grid: &Grid, interp: &Interpolation) -> Result<CellBox, IbError> {
    let offs = face_offsets(grid);
    let (mut lo, mut hi) = ([usize::MAX; 3], [0usize; 3]);
    for &f in interp.support_faces() {
        let (c, g) = decode_face(grid, &offs, f);
        for d in 0..3 {
            lo[d] = lo[d].min(g[d]);
            hi[d] = hi[d].max(if d == c { g[d] } else { g[d] + 1 });
        }
    }
    CellBox::new(grid, lo, hi).ok_or(IbError::SupportOutsideUniformBox {
        point: 0,
        axis: (0..3)
            .find(|&d| lo[d] < 1 || hi[d] >= grid.cells()[d])
            .unwrap_or(0),
        position: f64::NAN,
    })
}

/// Fingerprint of the fluid solver's `K = *1 Delta_1 (a + b Delta_1)` on `grid`.
pub fn operator_fingerprint(grid: &Grid, coef: KCoef) -> u64 {
    let mut h = Fnv64::new();
    h.write_str("fdm K = *1 Delta_1 (a + b Delta_1), interior edges, Coulomb gauge");
    h.write_u64(grid_fingerprint(grid));
    h.write_f64(coef.a);
    h.write_f64(coef.b);
    h.finish()
}

/// The fluid solver's `K` restricted to the edges and faces of a box of cells around the
/// body: `solve_k_batch` is `R K^-1 R^T` (exact, see [`FdmSolver::solve_box_batch`]), and
/// `C`, `C^T` between box edges and box faces are exact on the faces the stencils touch.
pub struct FdmBoxOperator<'a> {
    ops: &'a Operators,
    fdm: &'a FdmSolver,
    coef: KCoef,
    cell_box: CellBox,
    edges: Layout,
    faces: Layout,
    offs: [usize; 4],
    work: Mutex<FdmWorkspace>,
    max_rhs: usize,
}

impl<'a> FdmBoxOperator<'a> {
    /// The operator on the smallest box holding the stencils of `interp`; batches of up to
    /// `max_rhs` right-hand sides (see [`FdmWorkspace::for_box_batches`] for the memory;
    /// [`FdmBoxOperator::batch_for_bytes`] chooses `max_rhs` for a budget).
    pub fn new(
        ops: &'a Operators,
        fdm: &'a FdmSolver,
        coef: KCoef,
        interp: &Interpolation,
        max_rhs: usize,
    ) -> Result<FdmBoxOperator<'a>, IbError> {
        let cell_box = support_box(&ops.grid, interp)?;
        let max_rhs = max_rhs.max(1);
        Ok(FdmBoxOperator {
            ops,
            fdm,
            coef,
            cell_box,
            edges: Layout::box_edges(&cell_box),
            faces: Layout::box_faces(&cell_box),
            offs: face_offsets(&ops.grid),
            work: Mutex::new(FdmWorkspace::for_box_batches(
                fdm,
                &Layout::box_edges(&cell_box),
                max_rhs,
            )),
            max_rhs,
        })
    }
    /// The box of cells.
    pub fn cell_box(&self) -> CellBox {
        self.cell_box
    }

    /// The largest batch whose solve workspace fits in `bytes` (at least 1, at most 256).
    pub fn batch_for_bytes(
        ops: &Operators,
        fdm: &FdmSolver,
        interp: &Interpolation,
        bytes: usize,
    ) -> Result<usize, IbError> {
        let b = Layout::box_edges(&support_box(&ops.grid, interp)?);
        Ok((bytes / FdmWorkspace::box_batch_bytes(fdm, &b).max(1)).clamp(1, 256))
    }
}

impl StreamOperator for FdmBoxOperator<'_> {
    fn n_edges(&self) -> usize {
        self.edges.len
    }
    fn n_faces(&self) -> usize {
        self.faces.len
    }
    fn face_index(&self, face: usize) -> Option<usize> {
        if face >= self.offs[3] {
            return None;
        }
        let (c, g) = decode_face(&self.ops.grid, &self.offs, face);
        self.faces.blocks[c].index(g)
    }
    fn curl(&self, s: &[f64], q: &mut [f64]) {
        self.ops.curl_blocks(&self.edges, s, &self.faces, q);
    }
    fn curl_t(&self, q: &[f64], s: &mut [f64]) {
        self.ops.curl_t_blocks(&self.faces, q, &self.edges, s);
    }
    fn max_batch(&self) -> usize {
        self.max_rhs
    }
    fn solve_k_batch(&self, rhs: &[f64], out: &mut [f64], m: usize) -> Result<(), IbError> {
        let mut work = self
            .work
            .lock()
            .map_err(|_| IbError::Operator("workspace poisoned".into()))?;
        self.fdm
            .solve_box_batch(self.coef, &self.edges, rhs, out, m, &mut work)
            .map(|_| ())
            .map_err(|e| IbError::Operator(e.to_string()))
    }
    fn fingerprint(&self) -> u64 {
        operator_fingerprint(&self.ops.grid, self.coef)
    }
}

/// Parameters of [`ImmersedBoundary::build`].
#[derive(Clone, Copy, Debug)]
pub struct ImmersedBoundaryParams {
    pub kernel: Kernel,
    /// Force-system build parameters.
    pub build: IbParams,
    /// Memory for the batched `K` solves' workspace, in bytes.
    pub solve_bytes: usize,
    /// How the per-stage correction `K^-1 C^T H f` is solved.
    pub correction_solve: CorrectionSolve,
}

/// How [`ImmersedBoundary`] solves its per-stage correction `K^-1 R^T b` (`b` on the box
/// edges, the result on all interior edges). Both are exact; they differ in speed only.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CorrectionSolve {
    /// Scatter `b` into a full interior-edge vector and use [`FdmSolver::solve`].
    #[default]
    Full,
    /// [`FdmSolver::solve_from_box`] on the box layout.
    FromBox,
}

impl Default for ImmersedBoundaryParams {
    fn default() -> Self {
        ImmersedBoundaryParams {
            kernel: Kernel::default(),
            build: IbParams::default(),
            solve_bytes: 256 << 20,
            correction_solve: CorrectionSolve::default(),
        }
    }
}

/// The immersed boundary as the fluid solver's implicit forcing.
///
/// In each stage, after `s* = K^-1 rhs` ([`ForcingSystem::correct`]):
/// `u* = E C s* + u_inf` at the points (exact for the uniform `u_inf`: `sum phi = 1`),
/// `f = Q^-1 (U_b - u*)` with `U_b = 0` (the points are at rest in the plate frame), and
/// `s = s* + K^-1 C^T H f`, so that on return `E (C s + q_inf) = U_b` to the accuracy of
/// the factorised solve. All of it works on the box of cells around the body; the last
/// solve returns `s` on all interior edges.
///
/// The force of the fluid on the body after each step, `-sum_l w_l sum_k f_l^(k)` summed
/// over the stages `k` of the step (each stage's force acts over the whole `dt` of its
/// stage equation), is appended to [`ImmersedBoundary::record`].
pub struct ImmersedBoundary {
    /// `E` and `H` on the box faces.
    interp: Interpolation,
    systems: Vec<(KCoef, IbSystem)>,
    cell_box: CellBox,
    edges: Layout,
    faces: Layout,
    box_s: Vec<f64>,
    box_q: Vec<f64>,
    u: Vec<f64>,
    f: Vec<f64>,
    f_step: Vec<f64>,
    record: Arc<Mutex<ForceRecord>>,
    last_slip: f64,
    correction_solve: CorrectionSolve,
    /// Interior-edge index of every box edge, and a full right-hand side that is zero
    /// outside the box (for [`CorrectionSolve::Full`]).
    box_to_interior: Vec<usize>,
    full_rhs: Vec<f64>,
}

impl ImmersedBoundary {
    /// Builds and factorises the force system for every stage operator in `coefs`
    /// (see [`crate::simulation::Simulation::stage_coefs`]).
    pub fn build(
        ops: &Operators,
        fdm: &FdmSolver,
        coefs: &[KCoef],
        body: &Body,
        params: &ImmersedBoundaryParams,
    ) -> Result<ImmersedBoundary, IbError> {
        let interp = Interpolation::new(&ops.grid, body, params.kernel)?;
        let max_rhs = FdmBoxOperator::batch_for_bytes(ops, fdm, &interp, params.solve_bytes)?;
        let mut systems = Vec::with_capacity(coefs.len());
        for &coef in coefs {
            let op = FdmBoxOperator::new(ops, fdm, coef, &interp, max_rhs)?;
            let sys = IbSystem::build_with(&ops.grid, body, params.kernel, &op, &params.build)?;
            systems.push((coef, sys));
        }
        Ok(Self::from_systems(ops, body, params.kernel, systems)?
            .with_correction_solve(params.correction_solve))
    }

    /// Assembles the forcing from already factorised systems (for example rebuilt from a
    /// cache with [`IbSystem::from_factor`] and [`operator_fingerprint`]).
    pub fn from_systems(
        ops: &Operators,
        body: &Body,
        kernel: Kernel,
        systems: Vec<(KCoef, IbSystem)>,
    ) -> Result<ImmersedBoundary, IbError> {
        let global = Interpolation::new(&ops.grid, body, kernel)?;
        for (coef, sys) in &systems {
            let want = IbKey::new(
                &ops.grid,
                body,
                kernel,
                operator_fingerprint(&ops.grid, *coef),
            );
            if sys.key() != want {
                return Err(IbError::KeyMismatch {
                    expected: want.to_hex(),
                    got: sys.key().to_hex(),
                });
            }
        }
        let cell_box = support_box(&ops.grid, &global)?;
        let edges = Layout::box_edges(&cell_box);
        let faces = Layout::box_faces(&cell_box);
        let offs = face_offsets(&ops.grid);
        let interp = global.restricted(faces.len, |f| {
            let (c, g) = decode_face(&ops.grid, &offs, f);
            faces.blocks[c].index(g)
        })?;
        let n = interp.n_dof();
        let mut box_to_interior = Vec::with_capacity(edges.len);
        for (c, b) in edges.blocks.iter().enumerate() {
            for k in 0..b.shape[2] {
                for j in 0..b.shape[1] {
                    for i in 0..b.shape[0] {
                        let g = [b.origin[0] + i, b.origin[1] + j, b.origin[2] + k];
                        let gi =
                            ops.edges.blocks[c]
                                .index(g)
                                .ok_or(IbError::DimensionMismatch {
                                    what: "a box edge outside the interior edges",
                                    expected: ops.edges.len,
                                    got: b.offset,
                                })?;
                        box_to_interior.push(gi);
                    }
                }
            }
        }
        let correction_solve = CorrectionSolve::default();
        Ok(ImmersedBoundary {
            correction_solve,
            box_to_interior,
            full_rhs: vec![0.0; ops.edges.len],
            interp,
            systems,
            cell_box,
            edges,
            faces,
            box_s: vec![0.0; edges.len],
            box_q: vec![0.0; faces.len],
            u: vec![0.0; n],
            f: vec![0.0; n],
            f_step: vec![0.0; n],
            record: Arc::new(Mutex::new(ForceRecord::default())),
            last_slip: 0.0,
        })
    }

    /// Chooses how the per-stage correction is solved.
    pub fn with_correction_solve(mut self, c: CorrectionSolve) -> Self {
        self.correction_solve = c;
        self
    }

    /// The cache keys of the systems [`ImmersedBoundary::build`] would make, one per
    /// stage operator (look them up before building; see [`IbKey::to_hex`]).
    pub fn keys(grid: &Grid, body: &Body, kernel: Kernel, coefs: &[KCoef]) -> Vec<IbKey> {
        coefs
            .iter()
            .map(|&c| IbKey::new(grid, body, kernel, operator_fingerprint(grid, c)))
            .collect()
    }

    /// The per-step force history (shared: keep a clone before handing the forcing to the
    /// simulation).
    pub fn record(&self) -> Arc<Mutex<ForceRecord>> {
        self.record.clone()
    }
    /// The factorised systems, one per stage operator.
    pub fn systems(&self) -> &[(KCoef, IbSystem)] {
        &self.systems
    }
    /// The box of cells the forcing works on.
    pub fn cell_box(&self) -> CellBox {
        self.cell_box
    }
    /// Largest `|E (C s + q_inf) - U_b|` after the last correction.
    pub fn last_slip(&self) -> f64 {
        self.last_slip
    }
    /// The Lagrangian forces `f` (component-major, force per unit mass on the fluid) of the
    /// last stage.
    pub fn lagrangian_forces(&self) -> &[f64] {
        &self.f
    }

    /// `u = E C s + u_inf` at the points, `s` on all interior edges.
    fn slip_velocity(&mut self, ops: &Operators, s: &[f64], u_inf: [f64; 3]) {
        self.edges.gather(&mut self.box_s, &ops.edges, s);
        ops.curl_blocks(&self.edges, &self.box_s, &self.faces, &mut self.box_q);
        self.interp.interpolate(&self.box_q, &mut self.u);
        let np = self.interp.n_points();
        for (c, part) in self.u.chunks_mut(np).enumerate() {
            part.iter_mut().for_each(|v| *v += u_inf[c]);
        }
    }
}

impl ForcingSystem for ImmersedBoundary {
    fn correct(&mut self, c: Correction<'_>) -> Result<(), SolverError> {
        let Some(idx) = self.systems.iter().position(|(k, _)| *k == c.coef) else {
            return Err(SolverError::Factorisation {
                what: "no immersed-boundary system for this stage operator",
            });
        };
        // u* and the slip right-hand side U_b - u* (U_b = 0).
        self.slip_velocity(c.ops, c.s, c.u_inf);
        self.u.iter_mut().for_each(|v| *v = -*v);
        self.systems[idx].1.solve_forces(&self.u, &mut self.f);
        // s += K^-1 C^T H f.
        self.interp.spread(&self.f, &mut self.box_q);
        c.ops
            .curl_t_blocks(&self.faces, &self.box_q, &self.edges, &mut self.box_s);
        match self.correction_solve {
            CorrectionSolve::FromBox => {
                c.fdm
                    .solve_from_box(c.coef, &self.edges, &self.box_s, c.scratch, c.work)?;
            }
            CorrectionSolve::Full => {
                // Entries outside the box stay zero from construction.
                for (&gi, &v) in self.box_to_interior.iter().zip(&self.box_s) {
                    self.full_rhs[gi] = v;
                }
                c.fdm.solve(c.coef, &self.full_rhs, c.scratch, c.work)?;
            }
        }
        c.s.par_iter_mut()
            .zip(c.scratch.par_iter())
            .for_each(|(a, b)| *a += b);
        // Post-condition check and force bookkeeping.
        self.slip_velocity(c.ops, c.s, c.u_inf);
        self.last_slip = self.u.iter().fold(0.0, |m, v| m.max(v.abs()));
        if c.stage == 0 {
            self.f_step.iter_mut().for_each(|v| *v = 0.0);
        }
        self.f_step
            .iter_mut()
            .zip(&self.f)
            .for_each(|(a, b)| *a += b);
        if c.stage + 1 == c.stages {
            let force = body_force(&self.f_step, self.interp.weights(), 1.0);
            if !force.iter().all(|v| v.is_finite()) {
                return Err(SolverError::NonFinite {
                    field: "body force",
                    step: c.step,
                    time: c.time,
                });
            }
            if let Ok(mut r) = self.record.lock() {
                r.push(c.time, force);
            }
        }
        Ok(())
    }
}
