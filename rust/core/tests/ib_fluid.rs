//! The immersed boundary on the fluid solver's operators: the box-restricted force system
//! against the full-grid one, and no-slip, zero divergence and the force in a plate run.

use spanbo_core::body::{Body, PlateParams};
use spanbo_core::delta::Kernel;
use spanbo_core::fdm::{FdmParams, FdmSolver, FdmWorkspace, KCoef};
use spanbo_core::forces::{coefficients, Reference};
use spanbo_core::grid::{Axis, AxisParams, Grid};
use spanbo_core::ib::{
    operator_fingerprint, required_uniform_box, CorrectionSolve, FdmBoxOperator, IbError, IbParams,
    IbSystem, ImmersedBoundary, ImmersedBoundaryParams, Interpolation, StreamOperator,
};
use spanbo_core::operators::Operators;
use spanbo_core::params::{cfl_dt, FluidParams, Motion};
use spanbo_core::scheme::SchemeKind;
use spanbo_core::simulation::Simulation;
use std::sync::Mutex;

/// A stretched grid whose uniform box (spacing `h`) holds the plate and its delta support.
fn plate_grid(plate: &PlateParams, kernel: Kernel, h: f64, far: f64) -> Grid {
    let (lo, hi) = required_uniform_box(&Body::flat_plate(plate, h).unwrap(), kernel);
    let axes = std::array::from_fn(|d| {
        Axis::stretched(&AxisParams {
            lo: lo[d] - far,
            hi: hi[d] + far,
            box_lo: lo[d],
            box_hi: hi[d],
            h,
            ratio: 1.2,
            max_width: 0.5,
        })
    });
    Grid::new(axes)
}

/// `K^-1` on all interior edges and `C` on all faces: the unrestricted operator.
struct FullOperator<'a> {
    ops: &'a Operators,
    fdm: &'a FdmSolver,
    coef: KCoef,
    work: Mutex<FdmWorkspace>,
}

impl StreamOperator for FullOperator<'_> {
    fn n_edges(&self) -> usize {
        self.ops.edges.len
    }
    fn n_faces(&self) -> usize {
        self.ops.faces.len
    }
    fn curl(&self, s: &[f64], q: &mut [f64]) {
        self.ops.curl(s, q);
    }
    fn curl_t(&self, q: &[f64], s: &mut [f64]) {
        self.ops.curl_t(q, s);
    }
    fn max_batch(&self) -> usize {
        8
    }
    fn solve_k_batch(&self, rhs: &[f64], out: &mut [f64], m: usize) -> Result<(), IbError> {
        let l = &self.ops.edges;
        let mut w = self.work.lock().unwrap();
        self.fdm
            .solve_blocks(self.coef, l, rhs, l, out, m, &mut w)
            .map(|_| ())
            .map_err(|e| IbError::Operator(e.to_string()))
    }
    fn fingerprint(&self) -> u64 {
        operator_fingerprint(&self.ops.grid, self.coef)
    }
}

#[test]
fn box_restricted_system_equals_the_full_grid_system() {
    let h = 0.25;
    let plate = PlateParams::default();
    let kernel = Kernel::Roma3;
    let grid = plate_grid(&plate, kernel, h, 1.5);
    let body = Body::flat_plate(&plate, h).unwrap();
    let ops = Operators::new(&grid);
    let fdm = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    let coef = KCoef::implicit_stage(0.05, 0.01, 0.5);
    let interp = Interpolation::new(&grid, &body, kernel).unwrap();
    let boxed = FdmBoxOperator::new(&ops, &fdm, coef, &interp, 16).unwrap();
    assert!(boxed.n_edges() < ops.edges.len / 2);
    let full = FullOperator {
        ops: &ops,
        fdm: &fdm,
        coef,
        work: Mutex::new(FdmWorkspace::new(&fdm, 8)),
    };
    let a = IbSystem::build(&grid, &body, kernel, &boxed).unwrap();
    let b = IbSystem::build(&grid, &body, kernel, &full).unwrap();
    assert_eq!(a.key(), b.key());
    let (fa, fb) = (a.factor_data(), b.factor_data());
    let d = fa
        .iter()
        .zip(fb.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let scale = fa.iter().map(|x| x.abs()).fold(0.0, f64::max);
    println!(
        "box vs full factor: {:e} relative, asymmetry {:e}",
        d / scale,
        a.info().asymmetry
    );
    assert!(
        d <= 1e-11 * scale,
        "box vs full factor: {d:e} (scale {scale:e})"
    );
    assert!(
        a.info().asymmetry < 1e-12,
        "asymmetry {:e}",
        a.info().asymmetry
    );
}

/// Maximum over the points of `|E q|`, `q` the fluxes of the simulation (`u_inf` included).
fn max_slip(sim: &Simulation, interp: &Interpolation) -> f64 {
    let mut q = vec![0.0; sim.ops.faces.len];
    sim.fluxes(&mut q).unwrap();
    let mut u = vec![0.0; interp.n_dof()];
    interp.interpolate(&q, &mut u);
    u.iter().fold(0.0, |m, v| m.max(v.abs()))
}

fn plate_run(
    scheme: SchemeKind,
    kernel: Kernel,
    correction_solve: CorrectionSolve,
    steps: u64,
    plate: PlateParams,
) -> (Vec<[f64; 3]>, f64, f64) {
    let h = 0.125;
    let grid = plate_grid(&plate, kernel, h, 2.0);
    let body = Body::flat_plate(&plate, h).unwrap();
    let params = FluidParams {
        nu: 1.0 / 100.0,
        dt: cfl_dt(&grid, 2.0, 0.5),
        motion: Motion {
            speed: 1.0,
            amplitude: 0.5,
            k: 0.5,
        },
        scheme,
        ..Default::default()
    };
    let mut sim = Simulation::new(&grid, params).unwrap();
    let ib = ImmersedBoundary::build(
        &sim.ops,
        &sim.fdm(),
        &sim.stage_coefs(),
        &body,
        &ImmersedBoundaryParams {
            kernel,
            correction_solve,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(ib.systems().len(), sim.stage_coefs().len());
    let record = ib.record();
    sim.set_forcing(Box::new(ib));
    let interp = Interpolation::new(&grid, &body, kernel).unwrap();
    let mut worst_slip = 0.0f64;
    let mut worst_div = 0.0f64;
    for _ in 0..steps {
        sim.step().unwrap();
        worst_slip = worst_slip.max(max_slip(&sim, &interp));
        worst_div = worst_div.max(sim.max_divergence());
    }
    let r = record.lock().unwrap();
    assert_eq!(r.len() as u64, steps);
    assert!((r.t[r.len() - 1] - sim.time()).abs() < 1e-12);
    (r.force.clone(), worst_slip, worst_div)
}

#[test]
fn plate_run_holds_no_slip_and_zero_divergence() {
    let mut last = Vec::new();
    for (scheme, kernel, solve) in [
        (SchemeKind::Ab2Cn, Kernel::Roma3, CorrectionSolve::Full),
        (SchemeKind::Ab2Cn, Kernel::Roma3, CorrectionSolve::FromBox),
        (SchemeKind::Rk3Cn, Kernel::Peskin4, CorrectionSolve::Full),
    ] {
        let (force, slip, div) = plate_run(scheme, kernel, solve, 4, PlateParams::default());
        last.push(force[force.len() - 1]);
        println!("{scheme:?} {kernel:?}: max slip {slip:e}, max divergence {div:e}");
        assert!(slip < 1e-10, "{scheme:?}: slip {slip:e}");
        assert!(div < 1e-10, "{scheme:?}: divergence {div:e}");
        // The impulsive start: the plate stops the stream (1, 0, -2Ak) at its points, so
        // the fluid pushes it downstream, up (the normal component sin a (sin a, cos a))
        // and along -z.
        let c = coefficients(force[0], &Reference::default());
        println!(
            "{scheme:?} {kernel:?}: first C = {c:?}, last C = {:?}",
            coefficients(force[force.len() - 1], &Reference::default())
        );
        assert!(
            c[0] > 0.0 && c[1] > 0.0 && c[2] < 0.0,
            "{scheme:?}: first C_D, C_L, C_S = {c:?}"
        );
        for f in &force {
            assert!(f.iter().all(|v| v.is_finite()));
        }
    }
    // The two ways of solving the correction agree to round-off over the run.
    let d = (0..3)
        .map(|k| (last[0][k] - last[1][k]).abs())
        .fold(0.0, f64::max);
    println!("Full vs FromBox correction: force difference {d:e} after 4 steps");
    assert!(
        d < 1e-9 * last[0][0].abs(),
        "{:?} vs {:?}",
        last[0],
        last[1]
    );
}

/// A second shape through the body's constructor: a rectangular plate of aspect ratio
/// 1/2 (chord 1, span 0.5) at 15 deg holds the same identities as the study's plate.
#[test]
fn a_plate_of_another_aspect_ratio_holds_no_slip_and_zero_divergence() {
    let plate = PlateParams {
        span: 0.5,
        ..PlateParams::with_alpha_deg(15.0)
    };
    let body = Body::flat_plate(&plate, 0.125).unwrap();
    assert_eq!(body.n_points(), 9 * 5);
    assert!((body.area() - 0.5).abs() < 1e-14);
    let steps = 4;
    let (force, slip, div) = plate_run(
        SchemeKind::Ab2Cn,
        Kernel::Roma3,
        CorrectionSolve::FromBox,
        steps,
        plate,
    );
    println!("AR = 1/2: max slip {slip:e}, max divergence {div:e}");
    assert_eq!(force.len() as u64, steps);
    assert!(slip < 1e-10, "slip {slip:e}");
    assert!(div < 1e-10, "divergence {div:e}");
    for f in &force {
        assert!(f.iter().all(|v| v.is_finite()), "{f:?}");
    }
    // The impulsive start pushes the plate downstream, up and along -z, as for AR = 2.
    let c = coefficients(force[0], &Reference::default());
    assert!(
        c[0] > 0.0 && c[1] > 0.0 && c[2] < 0.0,
        "first C_D, C_L, C_S = {c:?}"
    );
}

#[test]
fn cached_factors_rebuild_the_same_forcing() {
    let h = 0.25;
    let plate = PlateParams::default();
    let kernel = Kernel::Roma3;
    let grid = plate_grid(&plate, kernel, h, 1.0);
    let body = Body::flat_plate(&plate, h).unwrap();
    let ops = Operators::new(&grid);
    let fdm = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    let coefs = [
        KCoef::implicit_stage(0.05, 0.01, 0.5),
        KCoef::implicit_stage(0.05, 0.01, 0.25),
    ];
    let params = ImmersedBoundaryParams {
        kernel,
        build: IbParams {
            max_batch: 32,
            ..Default::default()
        },
        ..Default::default()
    };
    let ib = ImmersedBoundary::build(&ops, &fdm, &coefs, &body, &params).unwrap();
    assert_ne!(ib.systems()[0].1.key(), ib.systems()[1].1.key());
    let rebuilt: Vec<_> = ib
        .systems()
        .iter()
        .map(|(coef, sys)| {
            let fp = operator_fingerprint(&grid, *coef);
            (
                *coef,
                IbSystem::from_factor(
                    &grid,
                    &body,
                    kernel,
                    fp,
                    &sys.key(),
                    sys.factor_data().to_vec(),
                )
                .unwrap(),
            )
        })
        .collect();
    let again = ImmersedBoundary::from_systems(&ops, &body, kernel, rebuilt).unwrap();
    assert_eq!(again.cell_box(), ib.cell_box());
    // A system paired with the wrong stage operator is rejected.
    let swapped: Vec<_> = ib
        .systems()
        .iter()
        .rev()
        .map(|(_, sys)| sys)
        .zip(coefs)
        .map(|(sys, coef)| {
            let fp =
                operator_fingerprint(&grid, if coef == coefs[0] { coefs[1] } else { coefs[0] });
            (
                coef,
                IbSystem::from_factor(
                    &grid,
                    &body,
                    kernel,
                    fp,
                    &sys.key(),
                    sys.factor_data().to_vec(),
                )
                .unwrap(),
            )
        })
        .collect();
    assert!(matches!(
        ImmersedBoundary::from_systems(&ops, &body, kernel, swapped),
        Err(IbError::KeyMismatch { .. })
    ));
}

/// Timing of the force-system build and of steps with and without the immersed boundary
/// on the study's domain (run by hand:
/// `SPANBO_IB_H=0.08 cargo test --release --test ib_fluid build_time -- --ignored --nocapture`).
#[test]
#[ignore]
fn build_time_on_the_study_domain() {
    use spanbo_core::params::{DomainParams, Resolution};
    use std::time::Instant;
    let h: f64 = std::env::var("SPANBO_IB_H")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.08);
    let res = if h >= 0.08 {
        Resolution::Quick
    } else if h >= 0.04 {
        Resolution::Standard
    } else {
        Resolution::Fine
    };
    let plate = PlateParams::default();
    let kernel = Kernel::Roma3;
    let mut dom = DomainParams::preset(res);
    dom.h = h;
    let (lo, hi) = required_uniform_box(&Body::flat_plate(&plate, h).unwrap(), kernel);
    for d in 0..3 {
        dom.box_lo[d] = dom.box_lo[d].min(lo[d]);
        dom.box_hi[d] = dom.box_hi[d].max(hi[d]);
    }
    let grid = dom.grid().unwrap();
    let body = Body::flat_plate(&plate, h).unwrap();
    // dt for a speed of 3 at CFL 0.5: the impulsive start with the plate in the flow
    // reaches a CFL number of 1.0 at h = 0.04 with a speed of 2.
    let params = FluidParams {
        dt: cfl_dt(&grid, 3.0, 0.5),
        motion: Motion {
            speed: 1.0,
            amplitude: 1.0,
            k: 0.49,
        },
        ..Default::default()
    };
    let t = Instant::now();
    let mut sim = Simulation::new(&grid, params).unwrap();
    let setup_s = t.elapsed().as_secs_f64();
    // Minimum over repetitions: robust to other work on the machine.
    let min_time = |n: usize, f: &mut dyn FnMut()| {
        (0..n)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .fold(f64::INFINITY, f64::min)
    };
    let steps = 10;
    sim.advance(2).unwrap();
    let fluid_step = min_time(steps, &mut || {
        sim.step().unwrap();
    });
    let t = Instant::now();
    let ib = ImmersedBoundary::build(
        &sim.ops,
        &sim.fdm(),
        &sim.stage_coefs(),
        &body,
        &ImmersedBoundaryParams {
            kernel,
            ..Default::default()
        },
    )
    .unwrap();
    let total = t.elapsed().as_secs_f64();
    let info = ib.systems()[0].1.info();
    let b = ib.cell_box();
    let n = info.n_dof;
    let mut f = vec![0.0; n];
    let rhs = vec![1.0; n];
    let solve_s = min_time(10, &mut || ib.systems()[0].1.solve_forces(&rhs, &mut f));
    // Spectrum of S = L L^T (small systems only).
    let spectrum = if n <= 2000 {
        let sys = &ib.systems()[0].1;
        let mut sm = faer::Mat::<f64>::zeros(n, n);
        let mut col = vec![0.0; n];
        for j in 0..n {
            let mut e = vec![0.0; n];
            e[j] = 1.0;
            sys.apply_s(&e, &mut col);
            for i in 0..n {
                sm[(i, j)] = col[i];
            }
        }
        let ev = sm.self_adjoint_eigenvalues(faer::Side::Lower).unwrap();
        format!(
            "eigenvalues of S {:.4e} .. {:.4e} (condition {:.1})",
            ev[0],
            ev[n - 1],
            ev[n - 1] / ev[0]
        )
    } else {
        String::from("spectrum not computed")
    };
    // The plate in the flow from t = 0 (the impulsive start).
    let mut sim = Simulation::new(&grid, params).unwrap();
    sim.set_forcing(Box::new(ib));
    sim.advance(2).unwrap();
    let ib_step = min_time(steps, &mut || {
        sim.step().unwrap();
    });
    let cfl = sim.last_cfl();
    // The same developed flow without the forcing.
    drop(sim.take_forcing());
    let fluid_step_developed = min_time(5, &mut || {
        sim.step().unwrap();
    });
    // The solves of a step: the fluid's full K^-1, and the IB's K^-1 from the box.
    let fdm = sim.fdm();
    let coef = sim.stage_coefs()[0];
    let mut work = FdmWorkspace::new(&fdm, 1);
    let box_l = spanbo_core::operators::Layout::box_edges(&b);
    let rhs_box = vec![1.0; box_l.len];
    let rhs_full = vec![1.0; sim.ops.edges.len];
    let mut out = vec![0.0; sim.ops.edges.len];
    let full_solve = min_time(5, &mut || {
        fdm.solve(coef, &rhs_full, &mut out, &mut work).unwrap();
    });
    let box_solve = min_time(5, &mut || {
        fdm.solve_from_box(coef, &box_l, &rhs_box, &mut out, &mut work)
            .unwrap();
    });
    println!(
        "h = {h}: cells {:?} = {}, IB box {:?}..{:?}, points {}, dof {n}, batch {}, fluid setup {setup_s:.2} s, \
         IB assemble {:.2} s, factor {:.2} s, total {total:.2} s, solve_forces {:.4} s, cond >= {:.3e}; \
         step without IB {fluid_step:.3} s, with IB {ib_step:.3} s (CFL {cfl:.3} at step 12; minima over 10 steps), \
         without IB on that flow {fluid_step_developed:.3} s; \
         full K^-1 {full_solve:.4} s, K^-1 from the box {box_solve:.4} s; {spectrum}",
        grid.cells(),
        grid.num_cells(),
        b.lo,
        b.hi,
        body.n_points(),
        info.batch,
        info.assemble_s,
        info.factor_s,
        solve_s,
        info.cond_lower_bound
    );
}

/// The stationary AR = 2 plate at Re = 100 and 30 deg against the published values it
/// is compared with (a slow test, 10 to 15 minutes on 2 cores:
/// `cargo test --release --test ib_fluid re100 -- --ignored --nocapture`):
///
/// * the published immersed-boundary computation of this benchmark (Taira and Colonius)
///   at the same spacing h = 0.04, means over t in [15, 20]: C_L = 0.706, C_D = 0.739
///   (`python/spanbo/validation.py`); this solver must be
///   within 5 % of both (measured: C_D = 0.7557, C_L = 0.7277, +2.3 % and +3.1 %;
///   678 024 cells, 3000 steps);
/// * the tow-tank measurements (Dickson's, reported by Taira et al. 2007 and Taira 2008;
///   `python/spanbo/data/reference/`) at 30 deg: C_L = 0.758, within 10 % (measured
///   -4.0 %). The tow tank's C_D = 0.639 is not
///   asserted: a regularised delta thickens the plate by about a cell at this spacing,
///   and the published immersed-boundary C_D is 16 % above it as well.
///
/// `SPANBO_IB_H` and `SPANBO_T_END` change the spacing and the end time for a quicker
/// look (the assertions then compare with values of another resolution and window).
#[test]
#[ignore]
fn re100_plate_forces_match_the_published_values() {
    use spanbo_core::forces::{summarize, Averaging};
    use spanbo_core::params::{DomainParams, FringeParams, Resolution};
    use std::time::Instant;
    let t_end: f64 = std::env::var("SPANBO_T_END")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20.0);
    let h: f64 = std::env::var("SPANBO_IB_H")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.04);
    let plate = PlateParams::with_alpha_deg(30.0);
    let kernel = Kernel::Roma3;
    let mut dom = DomainParams::preset(Resolution::Quick);
    dom.h = h;
    let (lo, hi) = required_uniform_box(&Body::flat_plate(&plate, h).unwrap(), kernel);
    for d in 0..3 {
        dom.box_lo[d] = dom.box_lo[d].min(lo[d]);
        dom.box_hi[d] = dom.box_hi[d].max(hi[d]);
    }
    let grid = dom.grid().unwrap();
    let body = Body::flat_plate(&plate, h).unwrap();
    let dt = cfl_dt(&grid, 3.0, 0.5);
    let params = FluidParams {
        nu: 1.0 / 100.0,
        dt,
        motion: Motion {
            speed: 1.0,
            amplitude: 0.0,
            k: 0.0,
        },
        fringe: Some(FringeParams {
            start: 4.0,
            full: 5.5,
            strength: (0.5 / dt).min(5.0),
        }),
        ..Default::default()
    };
    let mut sim = Simulation::new(&grid, params).unwrap();
    let t = Instant::now();
    let ib = ImmersedBoundary::build(
        &sim.ops,
        &sim.fdm(),
        &sim.stage_coefs(),
        &body,
        &ImmersedBoundaryParams {
            kernel,
            ..Default::default()
        },
    )
    .unwrap();
    let build = t.elapsed().as_secs_f64();
    let record = ib.record();
    sim.set_forcing(Box::new(ib));
    let steps = (t_end / dt).round() as u64;
    let t = Instant::now();
    sim.advance(steps).unwrap();
    let run = t.elapsed().as_secs_f64();
    let r = record.lock().unwrap();
    let [cd, cl, cs] = r.coefficients(&Reference::default());
    let t_skip = (t_end - 5.0).max(0.5 * t_end);
    let avg = Averaging {
        t_skip,
        n_periods: None,
        fixed_window: 0.0,
    };
    let s = summarize(&r.t, &cd, &cl, &cs, &Motion::new(0.0, 0.0), &avg).unwrap();
    for i in (0..r.len()).step_by((r.len() / 12).max(1)) {
        println!(
            "t = {:.2}: C_D = {:.4}, C_L = {:.4}, C_S = {:.2e}",
            r.t[i], cd[i], cl[i], cs[i]
        );
    }
    println!(
        "h = {h}, dt = {dt:.4}, {steps} steps, {} cells: means over [{:.1}, {:.1}]: C_D = {:.4}, C_L = {:.4}, C_S = {:.2e}; \
         build {build:.1} s, run {run:.1} s",
        grid.num_cells(),
        s.t0,
        s.t1,
        s.cd,
        s.cl,
        s.cs
    );
    // Published values (see the test's documentation) and the tolerances held.
    const IB_CL: f64 = 0.706;
    const IB_CD: f64 = 0.739;
    const TOW_TANK_CL: f64 = 0.758;
    let rel = |x: f64, r: f64| (x - r) / r;
    println!(
        "against the published IB: C_L {:+.1} %, C_D {:+.1} %; against the tow tank: C_L {:+.1} %",
        100.0 * rel(s.cl, IB_CL),
        100.0 * rel(s.cd, IB_CD),
        100.0 * rel(s.cl, TOW_TANK_CL)
    );
    assert!(s.cl.is_finite() && s.cd.is_finite() && s.cs.abs() < 1e-3 * s.cl.abs());
    assert!(
        rel(s.cl, IB_CL).abs() < 0.05,
        "C_L = {:.4}, published IB {IB_CL}",
        s.cl
    );
    assert!(
        rel(s.cd, IB_CD).abs() < 0.05,
        "C_D = {:.4}, published IB {IB_CD}",
        s.cd
    );
    assert!(
        rel(s.cl, TOW_TANK_CL).abs() < 0.10,
        "C_L = {:.4}, tow tank {TOW_TANK_CL}",
        s.cl
    );
}
