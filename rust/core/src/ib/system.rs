//! The implicit force system `S = E C K^-1 C^T E^T` of one body on one grid: its build
//! from the fluid operator (batched solves restricted to the box of cells around the
//! body), its packed Cholesky factor and the factor's data for a cache.

use super::*;

/// Smallest squared Cholesky pivot accepted, relative to the largest diagonal entry of `S`.
const PIVOT_TOL: f64 = 1e-13;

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
