//! Interpolation `E` and spreading `H = E^T W` (see the module [`super`] for their
//! definition and the adjoint relation they satisfy).

use super::*;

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
    pub(super) row_ptr: Vec<usize>,
    pub(super) cols: Vec<usize>,
    pub(super) vals: Vec<f64>,
    /// Lagrangian volume weights `w_l = dA_l h`.
    pub(super) weights: Vec<f64>,
    /// CSR of `H = E^T W` over the faces it touches: `t_faces` ascending and unique.
    t_faces: Vec<usize>,
    t_ptr: Vec<usize>,
    t_rows: Vec<usize>,
    t_vals: Vec<f64>,
}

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
        for &sp in &body.spacings {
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
