//! Convergence orders of the stream-function Navier-Stokes stepper on a forced,
//! decaying 3-D Taylor-Green flow in the box [0, pi]^3.
//!
//! `u = (sin x cos y cos z, -cos x sin y cos z, 0) e^{-3 nu t}` has zero normal velocity
//! and zero tangential vorticity on the box walls (so it satisfies the stepper's
//! boundary conditions: `s` tangential = 0), `du/dt = nu lap u`, and its
//! vector potential is `psi = (0, 0, sin x sin y cos z) e^{-3 nu t}`. With the body
//! force `f = (omega x u)` it is an exact solution of the Navier-Stokes equations
//! in rotational form (the pressure takes `|u|^2 / 2`).

use spanbo_core::error::SolverError;
use spanbo_core::fluid::BodyForce;
use spanbo_core::grid::{Axis, Grid};
use spanbo_core::params::{FluidParams, FringeParams, Motion};
use spanbo_core::scheme::{Scheme, SchemeKind};
use spanbo_core::simulation::Simulation;
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

const PI: f64 = std::f64::consts::PI;

/// Counts heap allocations and their bytes (to check that a step allocates no arrays).
struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);
static BYTES: AtomicUsize = AtomicUsize::new(0);
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
        BYTES.fetch_add(l.size(), Ordering::Relaxed);
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}
#[global_allocator]
static GLOBAL: Counting = Counting;
/// Tests of this file run one at a time, so that allocation counts are their own.
static SERIAL: Mutex<()> = Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// No free stream: the walls are closed.
const AT_REST: Motion = Motion {
    speed: 0.0,
    amplitude: 0.0,
    k: 0.0,
};

/// A smoothly stretched axis of `n` cells on [0, pi].
fn axis(n: usize) -> Axis {
    Axis {
        nodes: (0..=n)
            .map(|i| i as f64 / n as f64)
            .map(|x| PI * (x + 0.05 * (2.0 * PI * x).sin()))
            .collect(),
    }
}

fn grid(n: usize) -> Grid {
    Grid::new([axis(n), axis(n), axis(n)])
}

/// `omega x u` of the Taylor-Green field at unit amplitude.
fn omega_cross_u(p: [f64; 3]) -> [f64; 3] {
    let (sx, cx) = p[0].sin_cos();
    let (sy, cy) = p[1].sin_cos();
    let (sz, cz) = p[2].sin_cos();
    [
        2.0 * sx * cx * sy * sy * cz * cz,
        2.0 * sx * sx * sy * cy * cz * cz,
        (cx * cx * sy * sy + sx * sx * cy * cy) * sz * cz,
    ]
}

/// The exact face fluxes of the unit-amplitude field (face integrals).
fn exact_fluxes(g: &Grid, sim: &Simulation) -> Vec<f64> {
    let fl = sim.ops.faces;
    let mut q = vec![0.0; fl.len];
    let (x, y, z) = (&g.axes[0].nodes, &g.axes[1].nodes, &g.axes[2].nodes);
    for c in 0..2 {
        let b = fl.blocks[c];
        for k in 0..b.shape[2] {
            for j in 0..b.shape[1] {
                for i in 0..b.shape[0] {
                    let zint = z[k + 1].sin() - z[k].sin();
                    let v = if c == 0 {
                        x[i].sin() * (y[j + 1].sin() - y[j].sin()) * zint
                    } else {
                        (x[i + 1].sin() - x[i].sin()) * -y[j].sin() * zint
                    };
                    q[b.index([i, j, k]).unwrap()] = v;
                }
            }
        }
    }
    q
}

/// Edge integrals of `psi_z` on the interior z-edges.
fn initial_stream_function(g: &Grid, sim: &Simulation) -> Vec<f64> {
    let el = sim.ops.edges;
    let mut s = vec![0.0; el.len];
    let b = el.blocks[2];
    let (x, y, z) = (&g.axes[0].nodes, &g.axes[1].nodes, &g.axes[2].nodes);
    for k in 0..b.shape[2] {
        for j in 0..b.shape[1] {
            for i in 0..b.shape[0] {
                let gi = [i + b.origin[0], j + b.origin[1], k + b.origin[2]];
                s[b.index(gi).unwrap()] =
                    x[gi[0]].sin() * y[gi[1]].sin() * (z[gi[2] + 1].sin() - z[gi[2]].sin());
            }
        }
    }
    s
}

/// Sets up the forced Taylor-Green problem.
fn taylor_green(n: usize, params: FluidParams) -> (Grid, Simulation) {
    let g = grid(n);
    let mut sim = Simulation::new(&g, params).unwrap();
    let s0 = initial_stream_function(&g, &sim);
    sim.set_state(&s0, 0.0).unwrap();
    let fl = sim.ops.faces;
    let mut f0 = vec![0.0; fl.len];
    for c in 0..3 {
        let b = fl.blocks[c];
        for k in 0..b.shape[2] {
            for j in 0..b.shape[1] {
                for i in 0..b.shape[0] {
                    f0[b.index([i, j, k]).unwrap()] = omega_cross_u(g.face_pos(c, [i, j, k]))[c];
                }
            }
        }
    }
    let nu = params.nu;
    sim.set_body_force(BodyForce {
        field: f0,
        factor: Box::new(move |t| (-6.0 * nu * t).exp()),
    })
    .unwrap();
    (g, sim)
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |a, b| a.max(b.abs()))
}

/// Runs to `t_end` and returns the fluxes; asserts the divergence every step.
fn run(sim: &mut Simulation, steps: u64) -> Vec<f64> {
    for _ in 0..steps {
        sim.step().unwrap();
        let div = sim.max_divergence();
        assert!(div < 1e-10, "divergence {div:e} at step {}", sim.steps());
    }
    let mut q = vec![0.0; sim.ops.faces.len];
    sim.fluxes(&mut q).unwrap();
    q
}

#[test]
fn initial_fluxes_are_exact_face_integrals() {
    let _serial = serial();
    let (g, sim) = taylor_green(
        10,
        FluidParams {
            nu: 0.05,
            dt: 0.01,
            motion: AT_REST,
            ..Default::default()
        },
    );
    let mut q = vec![0.0; sim.ops.faces.len];
    sim.fluxes(&mut q).unwrap();
    let ex = exact_fluxes(&g, &sim);
    let err = max_abs(&q.iter().zip(&ex).map(|(a, b)| a - b).collect::<Vec<_>>());
    assert!(err < 1e-14, "{err:e}");
}

#[test]
fn spatial_order_is_two_on_taylor_green() {
    let _serial = serial();
    let nu = 0.05;
    let (t_end, steps) = (0.3, 60u64);
    let mut errs = Vec::new();
    for n in [8usize, 16, 32] {
        let params = FluidParams {
            nu,
            dt: t_end / steps as f64,
            motion: AT_REST,
            ..Default::default()
        };
        let (g, mut sim) = taylor_green(n, params);
        let q = run(&mut sim, steps);
        let decay = (-3.0 * nu * t_end).exp();
        let ex: Vec<f64> = exact_fluxes(&g, &sim).iter().map(|v| v * decay).collect();
        // Velocity error (flux error per face area), relative to the largest velocity.
        let mut du: Vec<f64> = q.iter().zip(&ex).map(|(a, b)| a - b).collect();
        let mut ue = ex.clone();
        sim.ops.scale(
            &sim.ops.faces,
            &mut du,
            spanbo_core::operators::Operators::inv_area_weight,
        );
        sim.ops.scale(
            &sim.ops.faces,
            &mut ue,
            spanbo_core::operators::Operators::inv_area_weight,
        );
        errs.push(max_abs(&du) / max_abs(&ue));
    }
    let o1 = (errs[0] / errs[1]).log2();
    let o2 = (errs[1] / errs[2]).log2();
    println!(
        "Taylor-Green velocity errors (max, relative) {errs:?}; observed orders {o1:.3}, {o2:.3}"
    );
    assert!((o2 - 2.0).abs() <= 0.2, "spatial order {o2}");
    assert!(errs[2] < 2e-3);
}

#[test]
fn temporal_order_is_two_for_every_scheme() {
    let _serial = serial();
    // Time-dependent free stream through the walls, time-dependent forcing, viscosity
    // large enough for Crank-Nicolson to matter; errors against a 16x finer step.
    let t_end = 0.5;
    for scheme in Scheme::all() {
        let params = |steps: u64| FluidParams {
            nu: 0.05,
            dt: t_end / steps as f64,
            scheme: scheme.kind,
            motion: Motion {
                speed: 0.5,
                amplitude: 0.5,
                k: 1.0,
            },
            ..Default::default()
        };
        let base = 20u64;
        let refine = [1u64, 2, 4];
        let (_, mut r) = taylor_green(12, params(base * 64));
        let reference = run(&mut r, base * 64);
        let mut errs = Vec::new();
        for m in refine {
            let (_, mut sim) = taylor_green(12, params(base * m));
            let q = run(&mut sim, base * m);
            errs.push(
                max_abs(
                    &q.iter()
                        .zip(&reference)
                        .map(|(a, b)| a - b)
                        .collect::<Vec<_>>(),
                ) / max_abs(&reference),
            );
        }
        let o1 = (errs[0] / errs[1]).log2();
        let o2 = (errs[1] / errs[2]).log2();
        println!(
            "{}: errors {errs:?}, observed orders {o1:.3}, {o2:.3}",
            scheme.name
        );
        assert!(
            (o2 - 2.0).abs() <= 0.2,
            "{}: temporal order {o2}",
            scheme.name
        );
    }
}

#[test]
fn fringe_relaxes_to_the_free_stream_and_divergence_stays_zero() {
    let _serial = serial();
    // A random-ish initial perturbation on a stretched box with an oscillating free
    // stream: the fringe damps it where it acts, and D u = 0 to round-off every step.
    let ax = |n: usize, lo: f64, hi: f64| {
        let mut a = Axis::uniform(lo, hi, n);
        for (i, x) in a.nodes.iter_mut().enumerate() {
            let xi = i as f64 / n as f64;
            *x = lo + (hi - lo) * (xi + 0.06 * (2.0 * PI * xi).sin());
        }
        a
    };
    let g = Grid::new([ax(24, 0.0, 4.0), ax(12, -1.0, 1.0), ax(12, -1.0, 1.0)]);
    let params = FluidParams {
        nu: 0.01,
        dt: 0.02,
        motion: Motion {
            speed: 1.0,
            amplitude: 1.0,
            k: 0.49,
        },
        fringe: Some(FringeParams {
            start: 2.5,
            full: 3.5,
            strength: 5.0,
        }),
        scheme: SchemeKind::Ab2Cn,
        ..Default::default()
    };
    let mut sim = Simulation::new(&g, params).unwrap();
    let el = sim.ops.edges;
    let s0: Vec<f64> = (0..el.len)
        .map(|i| 0.001 * ((i as f64) * 0.37).sin())
        .collect();
    sim.set_state(&s0, 0.0).unwrap();
    let energy_in_fringe = |sim: &Simulation| {
        let mut q = vec![0.0; sim.ops.faces.len];
        spanbo_core::operators::Operators::curl(&sim.ops, sim.stream_function(), &mut q);
        let b = sim.ops.faces.blocks[1];
        let x = &g.axes[0];
        let mut e = 0.0;
        for k in 0..b.shape[2] {
            for j in 0..b.shape[1] {
                for i in 0..b.shape[0] {
                    if x.center(i) > 3.5 {
                        e += q[b.index([i, j, k]).unwrap()].powi(2);
                    }
                }
            }
        }
        e
    };
    let e0 = energy_in_fringe(&sim);
    for _ in 0..50 {
        sim.step().unwrap();
        let div = sim.max_divergence();
        assert!(div < 1e-10, "divergence {div:e}");
    }
    let e1 = energy_in_fringe(&sim);
    println!("perturbation energy in the fringe: {e0:.3e} -> {e1:.3e}");
    assert!(e1 < 0.05 * e0);
}

#[test]
fn blow_up_and_bad_parameters_are_typed_errors() {
    let _serial = serial();
    let g = grid(8);
    let bad = Simulation::new(
        &g,
        FluidParams {
            dt: 0.0,
            ..Default::default()
        },
    );
    assert!(matches!(
        bad,
        Err(SolverError::BadParameter { name: "dt", .. })
    ));
    let bad = Simulation::new(
        &g,
        FluidParams {
            nu: -1.0,
            ..Default::default()
        },
    );
    assert!(matches!(
        bad,
        Err(SolverError::BadParameter { name: "nu", .. })
    ));
    let bad = Simulation::new(
        &g,
        FluidParams {
            dt: 0.2,
            fringe: Some(FringeParams {
                start: 1.0,
                full: 2.0,
                strength: 10.0,
            }),
            ..Default::default()
        },
    );
    assert!(matches!(bad, Err(SolverError::BadParameter { .. })));
    // A time step far above the CFL limit.
    let params = FluidParams {
        nu: 0.01,
        dt: 5.0,
        cfl_max: 1.0,
        motion: AT_REST,
        ..Default::default()
    };
    let (_, mut sim) = taylor_green(8, params);
    match sim.step() {
        Err(SolverError::CflExceeded { cfl, limit, .. }) => assert!(cfl > limit),
        other => panic!("expected CflExceeded, got {other:?}"),
    }
    // Non-finite state.
    let (_, mut sim) = taylor_green(
        8,
        FluidParams {
            nu: 0.01,
            dt: 0.01,
            motion: AT_REST,
            ..Default::default()
        },
    );
    let mut s = sim.stream_function().to_vec();
    s[3] = f64::NAN;
    sim.set_state(&s, 0.0).unwrap();
    assert!(matches!(sim.step(), Err(SolverError::NonFinite { .. })));
}

#[test]
fn a_step_allocates_no_arrays() {
    // The solver's own code allocates nothing in a step; rayon's work queues may
    // allocate (and free) a few small buffers when they grow, which is all that is
    // allowed here: at most 4 allocations and 64 KB per step, against ~3 MB per field.
    let _serial = serial();
    let params = FluidParams {
        nu: 0.01,
        dt: 0.01,
        motion: Motion {
            speed: 1.0,
            amplitude: 0.5,
            k: 0.5,
        },
        fringe: Some(FringeParams {
            start: 2.0,
            full: 2.8,
            strength: 2.0,
        }),
        ..Default::default()
    };
    for kind in [SchemeKind::Ab2Cn, SchemeKind::Rk3Cn] {
        // Large enough for the threaded code paths.
        let (_, mut sim) = taylor_green(
            40,
            FluidParams {
                scheme: kind,
                ..params
            },
        );
        sim.advance(2).unwrap();
        // The dense products keep a per-thread packing cache (sized from the L3 cache),
        // created on a thread's first product: create it on every pool thread now.
        rayon::broadcast(|_| {
            let a = faer::Mat::<f64>::zeros(256, 256);
            let mut c = faer::Mat::<f64>::zeros(256, 256);
            faer::linalg::matmul::matmul(&mut c, faer::Accum::Replace, &a, &a, 1.0, faer::Par::Seq);
        });
        let (n0, b0) = (ALLOCS.load(Ordering::SeqCst), BYTES.load(Ordering::SeqCst));
        let steps = 5;
        sim.advance(steps).unwrap();
        let n = ALLOCS.load(Ordering::SeqCst) - n0;
        let bytes = BYTES.load(Ordering::SeqCst) - b0;
        println!("{kind:?}: {n} heap allocations, {bytes} bytes in {steps} steps");
        assert!(
            n as u64 <= 4 * steps && bytes as u64 <= 65536 * steps,
            "{kind:?}: {n} allocations, {bytes} bytes"
        );
    }
}

#[test]
fn diagnostics_match_the_taylor_green_field() {
    // Cell-centred velocity and edge vorticity of the initial field against the
    // exact values, second-order close on a 24^3 grid.
    let _serial = serial();
    let (g, sim) = taylor_green(
        24,
        FluidParams {
            nu: 0.05,
            dt: 0.01,
            motion: AT_REST,
            ..Default::default()
        },
    );
    let nc = sim.ops.cells.len();
    let mut uc = vec![0.0; 3 * nc];
    sim.cell_velocity(&mut uc).unwrap();
    let mut err: f64 = 0.0;
    for k in 0..g.cells()[2] {
        for j in 0..g.cells()[1] {
            for i in 0..g.cells()[0] {
                let p = [
                    g.axes[0].center(i),
                    g.axes[1].center(j),
                    g.axes[2].center(k),
                ];
                let ex = [
                    p[0].sin() * p[1].cos() * p[2].cos(),
                    -p[0].cos() * p[1].sin() * p[2].cos(),
                    0.0,
                ];
                let cell = sim.ops.cells.index([i, j, k]).unwrap();
                for c in 0..3 {
                    err = err.max((uc[c * nc + cell] - ex[c]).abs());
                }
            }
        }
    }
    let mut om = vec![0.0; sim.ops.edges.len];
    sim.vorticity(&mut om).unwrap();
    let mut werr: f64 = 0.0;
    for c in 0..3 {
        let b = sim.ops.edges.blocks[c];
        for k in 0..b.shape[2] {
            for j in 0..b.shape[1] {
                for i in 0..b.shape[0] {
                    let gi = [i + b.origin[0], j + b.origin[1], k + b.origin[2]];
                    let p = g.edge_pos(c, gi);
                    let (sx, cx) = p[0].sin_cos();
                    let (sy, cy) = p[1].sin_cos();
                    let (sz, cz) = p[2].sin_cos();
                    let ex = [-cx * sy * sz, -sx * cy * sz, 2.0 * sx * sy * cz][c];
                    werr = werr.max((om[b.index(gi).unwrap()] - ex).abs());
                }
            }
        }
    }
    println!("cell velocity error {err:.2e}, vorticity error {werr:.2e}");
    assert!(err < 0.02 && werr < 0.05);
}

#[test]
fn simulation_can_move_between_threads() {
    fn assert_send<T: Send>() {}
    assert_send::<Simulation>();
    assert_send::<spanbo_core::fdm::FdmSolver>();
    fn assert_sync<T: Sync>() {}
    assert_sync::<spanbo_core::fdm::FdmSolver>();
    assert_sync::<spanbo_core::operators::Operators>();
}

#[test]
fn set_fluxes_projects_onto_the_discrete_stream_functions() {
    // A discretely solenoidal field plus the free stream is reproduced exactly.
    let _serial = serial();
    let fs = Motion {
        speed: 0.7,
        amplitude: 0.3,
        k: 0.5,
    };
    let (g, mut sim) = taylor_green(
        12,
        FluidParams {
            nu: 0.05,
            dt: 0.01,
            motion: fs,
            ..Default::default()
        },
    );
    let mut q = exact_fluxes(&g, &sim);
    sim.ops.add_uniform_flux(fs.velocity(0.4), &mut q);
    sim.set_fluxes(&q, 0.4).unwrap();
    let mut back = vec![0.0; q.len()];
    sim.fluxes(&mut back).unwrap();
    let err = max_abs(&q.iter().zip(&back).map(|(a, b)| a - b).collect::<Vec<_>>()) / max_abs(&q);
    println!("projection round trip: {err:.2e}");
    assert!(err < 1e-12);
    assert!(sim.max_divergence() < 1e-12);
}
