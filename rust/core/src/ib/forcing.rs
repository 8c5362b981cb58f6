//! The immersed boundary as the fluid solver's implicit forcing ([`ForcingSystem`]): per
//! stage, the force that enforces no slip at the points, spread back to the fluid.

use super::*;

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
/// edges, the result on all interior edges). Both are exact (equal to round-off: they
/// sum the same products in other groupings); they differ in speed only.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CorrectionSolve {
    /// Scatter `b` into a full interior-edge vector and transform all of it (the x and y
    /// transforms of every z-plane, most of them zero).
    Full,
    /// The forward half of [`FdmSolver::solve_from_box`]: the x and y transforms act on
    /// the box's rows and z-planes only (a small part of a full transform), then the
    /// z-lines are solved in full.
    #[default]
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
/// the factorised solve (not measured in the step: the tests measure it after every step
/// of plate runs, `tests/ib_fluid.rs`). All of it works on the box of cells around the
/// body; the last solve returns `s` on all interior edges.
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
    correction_solve: CorrectionSolve,
    /// Interior-edge index of every box edge, and a full right-hand side that is zero
    /// outside the box (for [`CorrectionSolve::Full`] only: empty otherwise), of
    /// `n_interior` entries.
    box_to_interior: Vec<usize>,
    full_rhs: Vec<f64>,
    n_interior: usize,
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
        Ok(ImmersedBoundary {
            correction_solve: CorrectionSolve::FromBox,
            box_to_interior,
            full_rhs: Vec::new(),
            n_interior: ops.edges.len,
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
        }
        .with_correction_solve(CorrectionSolve::default()))
    }

    /// Chooses how the per-stage correction is solved.
    pub fn with_correction_solve(mut self, c: CorrectionSolve) -> Self {
        self.correction_solve = c;
        let n = match c {
            CorrectionSolve::Full => self.n_interior,
            CorrectionSolve::FromBox => 0,
        };
        self.full_rhs = vec![0.0; n];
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
    /// The Lagrangian forces `f` (component-major, force per unit mass on the fluid) of the
    /// last stage.
    pub fn lagrangian_forces(&self) -> &[f64] {
        &self.f
    }

    /// `u = E C s + u_inf` at the points (into `u`), from the box values of `s` held
    /// in `box_s`.
    fn slip_from_box(&mut self, ops: &Operators, u_inf: [f64; 3]) {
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
        // u* from the box values of s*, and the slip right-hand side U_b - u* (U_b = 0).
        c.fdm
            .inverse(c.s_hat, &self.edges, &mut self.box_s, c.work)?;
        self.slip_from_box(c.ops, c.u_inf);
        self.u.iter_mut().for_each(|v| *v = -*v);
        self.systems[idx].1.solve_forces(&self.u, &mut self.f);
        // s += K^-1 C^T H f, added to the spectral form of s*.
        self.interp.spread(&self.f, &mut self.box_q);
        c.ops
            .curl_t_blocks(&self.faces, &self.box_q, &self.edges, &mut self.box_s);
        match self.correction_solve {
            CorrectionSolve::FromBox => {
                c.fdm
                    .forward(c.coef, &self.edges, &self.box_s, c.s_hat, true, c.work)?;
            }
            CorrectionSolve::Full => {
                // Entries outside the box stay zero from construction.
                for (&gi, &v) in self.box_to_interior.iter().zip(&self.box_s) {
                    self.full_rhs[gi] = v;
                }
                c.fdm
                    .forward(c.coef, &c.fdm.layout, &self.full_rhs, c.s_hat, true, c.work)?;
            }
        }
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
