//! The stream-function Navier-Stokes stepper.
//!
//! The velocity is `u = C s + u_inf(t)` with `s` on interior edges, so its discrete
//! divergence `D u` is zero to round-off at all times (`D C = 0`, and the uniform
//! `u_inf` has zero net flux through every cell). Boundary-tangential edges carry
//! `s = 0`, so the boundary-normal fluxes are exactly `u_inf(t)`'s (inflow, lateral
//! and outflow faces); a fringe region before the outflow relaxes the wake to `u_inf`.
//!
//! One stage of a [`Scheme`] (see `scheme.rs`), multiplied by `C^T *2` (which removes
//! the pressure gradient, and the uniform frame acceleration with it, because
//! `C^T D^T = 0`):
//!
//! `K s' = C^T [ *2 (C s / dt - nu alpha C w) + *2 A (gamma N + zeta N_prev) ]`,
//! `K = *1 Delta_1 (1/dt + nu beta Delta_1)` (the Crank-Nicolson stream-function
//! operator with the Coulomb gauge term), `w = *1^-1 C^T *2 C s`, and
//! `N = -(omega x u) - lambda(x) (u - u_inf) + f` the explicit terms (velocities per
//! time on faces; `A` the face areas turns them into fluxes). `u_inf` drops out of
//! the linear terms exactly (`C^T *2 q_inf = 0` on interior edges, and `D q_inf = 0`).
//!
//! [`Simulation::step`] runs, per stage: (a) the right-hand side (`build_rhs`), (b)
//! `s* = K^-1 rhs`, (c) the [`ForcingSystem`] correction if one is attached (the
//! immersed boundary: the force `f` from `Q f = U_b - E u*`, `Q = E C K^-1 C^T H`, then
//! `s = s* + K^-1 C^T H f`), (d) the update of time and history.
//!
//! # Interface for an implicit forcing (the immersed boundary)
//! * `K^-1`: [`FdmSolver::solve`] (all interior edges), [`FdmSolver::solve_from_box`]
//!   (right-hand side on the box edges of a [`crate::operators::CellBox`], solution
//!   everywhere), [`FdmSolver::solve_box_batch`] (many right-hand sides, box to box);
//!   the stage's operator is [`Correction::coef`], all of a run's operators
//!   [`Simulation::stage_coefs`].
//! * `C`, `C^T`: [`Operators::curl`], [`Operators::curl_t`] (full arrays) and
//!   [`Operators::curl_blocks`], [`Operators::curl_t_blocks`] with
//!   [`crate::operators::Layout::box_edges`] / [`crate::operators::Layout::box_faces`].
//! * Layouts: interior edges `ops.edges` (components 0, 1, 2 one after the other,
//!   each x-fastest of shape `grid.interior_edge_shape(c)`), faces `ops.faces`
//!   (likewise, shapes `grid.face_shape(c)`).

#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::error::{check_len, require, SolverError};
use crate::fdm::{FdmParams, FdmSolver, FdmWorkspace, KCoef};
use crate::fluid::{self, BodyForce, ConvectionWork, Fringe};
use crate::grid::Grid;
use crate::operators::Operators;
use crate::params::FluidParams;
use crate::rhs::{self, RhsFields, StageCoef};
use crate::scheme::{Scheme, Stage};
use rayon::prelude::*;
use std::sync::Arc;

/// What a [`ForcingSystem`] gets at the end of each stage, after `s* = K^-1 rhs`.
pub struct Correction<'a> {
    pub ops: &'a Operators,
    /// The solver of the stage's operator `K`; use it with `coef`.
    pub fdm: &'a FdmSolver,
    /// The stage's `K = *1 Delta_1 (coef.a + coef.b Delta_1)`.
    pub coef: KCoef,
    /// Stage index within the step and the number of stages.
    pub stage: usize,
    pub stages: usize,
    /// Step number (0-based) and the time at the end of this stage.
    pub step: u64,
    pub time: f64,
    pub dt: f64,
    /// `u_inf` at `time` (the velocity is `C s + u_inf`).
    pub u_inf: [f64; 3],
    /// On entry `s*` in the spectral form of [`FdmSolver::forward`]; on return the
    /// corrected stream function in that form (the stage's inverse transforms follow).
    /// [`FdmSolver::inverse`] gives its values on any layout (the body's box).
    pub s_hat: &'a mut [f64],
    /// A workspace for single-right-hand-side solves with `fdm`.
    pub work: &'a mut FdmWorkspace,
}

/// An implicit forcing that corrects the intermediate stream function of every
/// stage (the immersed boundary). Post-condition of `correct`: `s_hat` is the
/// spectral form of the stage's final stream function. Whatever it adds, `D C s = 0`
/// keeps the velocity divergence-free; adding only elements of the range of
/// `K^-1 C^T` also keeps `s` in the Coulomb gauge.
pub trait ForcingSystem: Send {
    fn correct(&mut self, c: Correction<'_>) -> Result<(), SolverError>;
}

/// The implicit operators of `scheme`'s stages for `params` (see
/// [`Simulation::stage_coefs`]).
pub fn stage_coefs(scheme: &Scheme, params: &FluidParams) -> Vec<KCoef> {
    scheme
        .betas()
        .into_iter()
        .map(|b| KCoef::implicit_stage(params.dt, params.nu, b))
        .collect()
}

/// Diagnostics of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepInfo {
    /// Time at the end of the step.
    pub time: f64,
    /// CFL number of the velocity at the start of the step.
    pub cfl: f64,
    /// Flops of the elliptic solves of the fluid (the forcing system's not included).
    pub solve_flops: f64,
}

/// The evolving part of a [`Simulation`]: the stream function, the previous step's
/// explicit terms (for multistep schemes), the time and the step count.
#[derive(Clone, Debug, PartialEq)]
pub struct FluidState {
    pub s: Vec<f64>,
    pub n_prev: Vec<f64>,
    pub has_prev: bool,
    pub time: f64,
    pub step: u64,
}

/// The fluid state and everything needed to advance it.
pub struct Simulation {
    pub ops: Operators,
    fdm: Arc<FdmSolver>,
    pub params: FluidParams,
    pub scheme: Scheme,
    fringe: Option<Fringe>,
    body_force: Option<BodyForce>,
    forcing: Option<Box<dyn ForcingSystem>>,
    // State.
    s: Vec<f64>,
    time: f64,
    step: u64,
    n_prev: Vec<f64>,
    has_prev: bool,
    // Work arrays (faces).
    qs: Vec<f64>,
    u: Vec<f64>,
    n_cur: Vec<f64>,
    tmpf: Vec<f64>,
    // Work arrays (edges).
    w: Vec<f64>,
    rhs: Vec<f64>,
    /// A stage's stream function in the spectral form of [`FdmSolver::forward`].
    s_hat: Vec<f64>,
    conv: ConvectionWork,
    work: FdmWorkspace,
    cells: Vec<f64>,
    last_cfl: f64,
}

impl Simulation {
    /// A fluid at rest in the plate frame (`s = 0`, so `u = u_inf(0)`), on `grid`.
    /// Builds the 1-D eigendecompositions and allocates every work array.
    pub fn new(grid: &Grid, params: FluidParams) -> Result<Simulation, SolverError> {
        params.validate()?;
        let ops = Operators::new(grid);
        let fdm = Self::solver(&ops, &params)?;
        Self::with_solver(ops, fdm, params)
    }

    /// The elliptic solver of a simulation on `ops` with `params`, prepared for its
    /// stage operators (the one [`Simulation::new`] makes): build it first when
    /// something large (a force system) is to be made with it before the fluid's work
    /// arrays exist.
    pub fn solver(ops: &Operators, params: &FluidParams) -> Result<FdmSolver, SolverError> {
        let mut fdm = FdmSolver::new(ops, FdmParams::default())?;
        fdm.prepare(&stage_coefs(&Scheme::new(params.scheme), params));
        Ok(fdm)
    }

    /// A fluid at rest on `ops` with the solver from [`Simulation::solver`]; allocates
    /// every work array.
    pub fn with_solver(
        ops: Operators,
        fdm: FdmSolver,
        params: FluidParams,
    ) -> Result<Simulation, SolverError> {
        params.validate()?;
        let scheme = Scheme::new(params.scheme);
        let fdm = Arc::new(fdm);
        let fringe = params.fringe.as_ref().map(|p| Fringe::new(&ops, p));
        let (ne, nf) = (ops.edges.len, ops.faces.len);
        let work = FdmWorkspace::new(&fdm, 1);
        let conv = ConvectionWork::new(&ops);
        let cells = vec![0.0; ops.cells.len()];
        Ok(Simulation {
            fdm,
            params,
            scheme,
            fringe,
            body_force: None,
            forcing: None,
            s: vec![0.0; ne],
            time: 0.0,
            step: 0,
            n_prev: vec![0.0; nf],
            has_prev: false,
            qs: vec![0.0; nf],
            u: vec![0.0; nf],
            n_cur: vec![0.0; nf],
            tmpf: vec![0.0; nf],
            w: vec![0.0; ne],
            rhs: vec![0.0; ne],
            s_hat: vec![0.0; ne],
            conv,
            work,
            cells,
            ops,
            last_cfl: 0.0,
        })
    }

    /// The elliptic solver (shared: the immersed boundary builds its matrix with it).
    pub fn fdm(&self) -> Arc<FdmSolver> {
        self.fdm.clone()
    }

    /// The implicit operators of the scheme's stages, `K = *1 Delta_1 (1/dt + nu beta
    /// Delta_1)`, one per distinct `beta` (start-up step included). A forcing system
    /// builds its matrix for each.
    pub fn stage_coefs(&self) -> Vec<KCoef> {
        stage_coefs(&self.scheme, &self.params)
    }

    /// The model cost of one step after the start-up (see [`crate::probe`]), with
    /// `extra_solves` more full `K^-1` solves per stage (a forcing system's correction)
    /// that also read and write `s` once. Bytes of the explicit phase, per stage, in
    /// array passes (E: interior edges, F: faces): the fused passes of [`crate::rhs`],
    /// 8 E + 13 F ([`crate::rhs::PASSES`]); and once per step the CFL and finiteness
    /// checks (F + E).
    pub fn step_cost(&self, extra_solves: usize) -> crate::probe::StepCost {
        let (sf, sb) = self.fdm.solve_cost();
        let (e, f) = (self.ops.edges.len as f64, self.ops.faces.len as f64);
        let stages = self.scheme.stages.len() as f64;
        let solves = (1 + extra_solves) as f64;
        let (pe, pf) = (crate::rhs::PASSES.0 as f64, crate::rhs::PASSES.1 as f64);
        crate::probe::StepCost {
            transform_flops: stages * solves * sf,
            stream_bytes: stages
                * (8.0 * (pe * e + pf * f) + solves * sb + extra_solves as f64 * 16.0 * e)
                + 8.0 * (e + f),
        }
    }

    /// Attaches the implicit forcing (immersed boundary).
    pub fn set_forcing(&mut self, f: Box<dyn ForcingSystem>) {
        self.forcing = Some(f);
    }

    /// Detaches and returns the forcing system.
    pub fn take_forcing(&mut self) -> Option<Box<dyn ForcingSystem>> {
        self.forcing.take()
    }

    /// The attached forcing system.
    pub fn forcing_mut(&mut self) -> Option<&mut (dyn ForcingSystem + 'static)> {
        self.forcing.as_deref_mut()
    }

    /// Sets an explicit body force `g(t) f0` (`f0` on all faces, velocity per time).
    pub fn set_body_force(&mut self, f: BodyForce) -> Result<(), SolverError> {
        check_len("body force", self.ops.faces.len, f.field.len())?;
        self.body_force = Some(f);
        Ok(())
    }

    /// Current time.
    pub fn time(&self) -> f64 {
        self.time
    }
    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }
    /// The stream function on interior edges (layout `ops.edges`).
    pub fn stream_function(&self) -> &[f64] {
        &self.s
    }

    /// Sets the stream function (interior edges) and time, and restarts the scheme's
    /// history (the next step is a start-up step).
    pub fn set_state(&mut self, s: &[f64], time: f64) -> Result<(), SolverError> {
        check_len("stream function", self.s.len(), s.len())?;
        self.s.copy_from_slice(s);
        self.time = time;
        self.has_prev = false;
        self.step = 0;
        Ok(())
    }

    /// Everything a restart needs: with it, [`Simulation::restore`] on a simulation of
    /// the same grid and parameters continues exactly as this one would.
    pub fn state(&self) -> FluidState {
        FluidState {
            s: self.s.clone(),
            n_prev: self.n_prev.clone(),
            has_prev: self.has_prev,
            time: self.time,
            step: self.step,
        }
    }

    /// Restores a [`FluidState`] taken from a simulation of the same grid and parameters.
    pub fn restore(&mut self, state: &FluidState) -> Result<(), SolverError> {
        check_len("stream function", self.s.len(), state.s.len())?;
        check_len("convection history", self.n_prev.len(), state.n_prev.len())?;
        require(
            state.time.is_finite() && state.time >= 0.0,
            "time",
            state.time,
            "must be finite and non-negative",
        )?;
        if !fluid::all_finite(&state.s) || !fluid::all_finite(&state.n_prev) {
            return Err(SolverError::NonFinite {
                field: "restored state",
                step: state.step,
                time: state.time,
            });
        }
        self.s.copy_from_slice(&state.s);
        self.n_prev.copy_from_slice(&state.n_prev);
        self.has_prev = state.has_prev;
        self.time = state.time;
        self.step = state.step;
        Ok(())
    }

    /// Sets `s` so that `C s` is the discretely divergence-free part of the fluxes
    /// `q - q_inf(t)` (the `*2`-orthogonal projection: `s = (*1 Delta_1)^-1 C^T *2 q`).
    pub fn set_fluxes(&mut self, q: &[f64], time: f64) -> Result<(), SolverError> {
        check_len("fluxes", self.ops.faces.len, q.len())?;
        self.tmpf.copy_from_slice(q);
        self.ops.star2(&mut self.tmpf);
        self.ops.curl_t(&self.tmpf, &mut self.rhs);
        self.fdm
            .solve(KCoef::poisson(), &self.rhs, &mut self.s, &mut self.work)?;
        self.time = time;
        self.has_prev = false;
        self.step = 0;
        Ok(())
    }

    /// The fluxes `q = C s + q_inf(t)` on all faces (layout `ops.faces`).
    pub fn fluxes(&self, q: &mut [f64]) -> Result<(), SolverError> {
        check_len("fluxes", self.ops.faces.len, q.len())?;
        self.ops.curl(&self.s, q);
        self.ops
            .add_uniform_flux(self.params.motion.velocity(self.time), q);
        Ok(())
    }

    /// The face velocities `u = C s / area + u_inf(t)` (a diagnostic; allocates).
    pub fn velocity(&self, u: &mut [f64]) -> Result<(), SolverError> {
        check_len("velocity", self.ops.faces.len, u.len())?;
        let mut qs = vec![0.0; self.ops.faces.len];
        self.ops.curl(&self.s, &mut qs);
        fluid::face_velocity(&self.ops, &qs, self.params.motion.velocity(self.time), u);
        Ok(())
    }

    /// Cell-centred velocity, `out[c * n_cells + cell]` = mean of the two face
    /// velocities of component `c` of the cell (x-fastest cell order; a diagnostic
    /// for visualisation; allocates).
    pub fn cell_velocity(&self, out: &mut [f64]) -> Result<(), SolverError> {
        let nc = self.ops.cells.len();
        check_len("cell velocity", 3 * nc, out.len())?;
        let mut u = vec![0.0; self.ops.faces.len];
        self.velocity(&mut u)?;
        let n = self.ops.n;
        for c in 0..3 {
            let fb = self.ops.faces.blocks[c];
            let uc = self.ops.faces.comp(&u, c);
            let stride = [1, fb.shape[0], fb.shape[0] * fb.shape[1]][c];
            let oc = &mut out[c * nc..(c + 1) * nc];
            oc.par_chunks_mut(n[0] * n[1])
                .enumerate()
                .for_each(|(k, plane)| {
                    for j in 0..n[1] {
                        for i in 0..n[0] {
                            let f = i + fb.shape[0] * (j + fb.shape[1] * k);
                            plane[i + n[0] * j] = 0.5 * (uc[f] + uc[f + stride]);
                        }
                    }
                });
        }
        Ok(())
    }

    /// The vorticity on interior edges (layout `ops.edges`): circulation of the
    /// velocity around each edge's dual face over its area (a diagnostic; allocates).
    pub fn vorticity(&self, omega: &mut [f64]) -> Result<(), SolverError> {
        check_len("vorticity", self.ops.edges.len, omega.len())?;
        let mut qs = vec![0.0; self.ops.faces.len];
        self.ops.curl(&self.s, &mut qs);
        let mut tmp = vec![0.0; self.ops.faces.len];
        let mut w = vec![0.0; self.ops.edges.len];
        fluid::vorticity(&self.ops, &qs, &mut tmp, omega, &mut w);
        Ok(())
    }

    /// `max |D u|` over cells (1 / time): zero to round-off by construction.
    pub fn max_divergence(&mut self) -> f64 {
        self.ops.curl(&self.s, &mut self.tmpf);
        self.ops
            .add_uniform_flux(self.params.motion.velocity(self.time), &mut self.tmpf);
        fluid::max_divergence(&self.ops, &self.tmpf, &mut self.cells)
    }

    /// CFL number of the velocity at the start of the last step.
    pub fn last_cfl(&self) -> f64 {
        self.last_cfl
    }

    /// Phase (a) of a stage starting at time `t`: the right-hand side of `K s' = rhs`
    /// into `self.rhs`, and the explicit terms of this evaluation (face velocities per
    /// time) into `self.n_cur`, in the fused passes of [`crate::rhs`]. On return
    /// `self.u` holds the face velocity at `t`.
    fn build_rhs(&mut self, st: &Stage, t: f64, use_prev: bool) {
        let p = &self.params;
        let coef = StageCoef {
            inv_dt: 1.0 / p.dt,
            nu_alpha: p.nu * st.alpha,
            gamma: st.gamma,
            zeta: if use_prev { st.zeta } else { 0.0 },
        };
        rhs::stage_rhs(
            &self.ops,
            &mut self.conv,
            self.fringe.as_ref(),
            self.body_force.as_ref().map(|bf| (bf, t)),
            p.motion.velocity(t),
            coef,
            RhsFields {
                s: &self.s,
                n_prev: &self.n_prev,
                qs: &mut self.qs,
                u: &mut self.u,
                n_cur: &mut self.n_cur,
                w: &mut self.w,
                rhs: &mut self.rhs,
                tmpf: &mut self.tmpf,
            },
        );
    }

    /// Advances one time step `dt` with the scheme's stages.
    ///
    /// Post-conditions: the time is `t + dt`; the velocity `C s + u_inf(t + dt)` has
    /// zero discrete divergence to round-off (exactly `D C = 0`, whatever the forcing
    /// system adds from the range of `K^-1 C^T`); with a forcing system attached, its
    /// correction holds at the end of every stage. Does not allocate.
    ///
    /// Errors: [`SolverError::CflExceeded`] if the CFL number of the velocity at the
    /// start exceeds `params.cfl_max`, [`SolverError::NonFinite`] if a field blows up.
    pub fn step(&mut self) -> Result<StepInfo, SolverError> {
        let stages = self.scheme.stages_for(self.has_prev);
        let dt = self.params.dt;
        let t0 = self.time;
        let mut info = StepInfo {
            time: t0 + dt,
            ..Default::default()
        };
        for (k, st) in stages.iter().enumerate() {
            let tk = t0 + Scheme::stage_times(stages, k) * dt;
            let use_prev = k > 0 || self.has_prev;
            // (a) right-hand side.
            self.build_rhs(st, tk, use_prev);
            if k == 0 {
                let cfl = fluid::cfl_number(&self.ops, &self.u, dt);
                self.last_cfl = cfl;
                info.cfl = cfl;
                if cfl.is_nan() {
                    return Err(SolverError::NonFinite {
                        field: "velocity",
                        step: self.step,
                        time: t0,
                    });
                }
                if cfl > self.params.cfl_max {
                    return Err(SolverError::CflExceeded {
                        cfl,
                        limit: self.params.cfl_max,
                        step: self.step,
                        time: t0,
                    });
                }
            }
            // (b) s* = K^-1 rhs, held in the spectral form until the forcing has
            // corrected it.
            let coef = KCoef::implicit_stage(dt, self.params.nu, st.beta);
            let layout = self.fdm.layout;
            let si = self.fdm.forward(
                coef,
                &layout,
                &self.rhs,
                &mut self.s_hat,
                false,
                &mut self.work,
            )?;
            info.solve_flops += si.flops;
            // (c) implicit forcing (immersed boundary).
            let t_end = t0 + Scheme::stage_times(stages, k + 1) * dt;
            if let Some(f) = self.forcing.as_mut() {
                f.correct(Correction {
                    ops: &self.ops,
                    fdm: &self.fdm,
                    coef,
                    stage: k,
                    stages: stages.len(),
                    step: self.step,
                    time: t_end,
                    dt,
                    u_inf: self.params.motion.velocity(t_end),
                    s_hat: &mut self.s_hat,
                    work: &mut self.work,
                })?;
            }
            // (d) s = V s_hat.
            let si = self
                .fdm
                .inverse(&self.s_hat, &layout, &mut self.s, &mut self.work)?;
            info.solve_flops += si.flops;
            // (e) history.
            std::mem::swap(&mut self.n_cur, &mut self.n_prev);
        }
        self.has_prev = true;
        self.time = t0 + dt;
        self.step += 1;
        if self.params.check_finite && !fluid::all_finite(&self.s) {
            return Err(SolverError::NonFinite {
                field: "stream function",
                step: self.step,
                time: self.time,
            });
        }
        Ok(info)
    }

    /// Advances `n` steps (stops at the first error).
    pub fn advance(&mut self, n: u64) -> Result<StepInfo, SolverError> {
        let mut last = StepInfo {
            time: self.time,
            ..Default::default()
        };
        for _ in 0..n {
            last = self.step()?;
        }
        Ok(last)
    }
}
