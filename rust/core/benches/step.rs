//! Times one time step of the fluid at the standard grid (h = 0.04 box around the
//! plate, far field [-4, 6] x [-5, 5] x [-5, 5], about 0.68 M cells), with and without
//! the second `K^-1` solve the immersed boundary adds (a right-hand side on the body
//! box, solution everywhere), and reports the kernels' times and the peak memory.
//!
//! Run: `cargo bench --bench step` (optional arguments: steps, resolution quick|standard|fine).
//! `spanbo bench` times a whole plate run against the machine's measured limits.

use spanbo_core::fdm::{FdmWorkspace, KCoef};
use spanbo_core::operators::{CellBox, Layout};
use spanbo_core::params::{DomainParams, FluidParams, FringeParams, Motion, Resolution};
use spanbo_core::simulation::Simulation;
use std::time::Instant;

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM"))
                .map(|l| l.to_string())
        })
        .and_then(|l| {
            l.split_whitespace()
                .nth(1)
                .and_then(|v| v.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() {
    // All solver work on one pool, entered once (as the Python binding does), so the
    // parallel loops start on pool threads instead of handing off from this one.
    spanbo_core::simd::pool_builder()
        .build()
        .expect("thread pool")
        .install(run);
}

fn run() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let steps: usize = args.first().and_then(|a| a.parse().ok()).unwrap_or(10);
    let res = match args.get(1).map(|s| s.as_str()) {
        Some("quick") => Resolution::Quick,
        Some("fine") => Resolution::Fine,
        _ => Resolution::Standard,
    };
    let dom = DomainParams::preset(res);
    let grid = dom.grid().unwrap();
    let n = grid.cells();
    let params = FluidParams {
        nu: 1.0 / 300.0,
        dt: 0.01 * res.h() / 0.04,
        motion: Motion {
            speed: 1.0,
            amplitude: 1.0,
            k: 0.49,
        },
        fringe: Some(FringeParams {
            start: 4.5,
            full: 5.5,
            strength: 2.0,
        }),
        ..Default::default()
    };
    let t0 = Instant::now();
    let mut sim = Simulation::new(&grid, params).unwrap();
    let setup = t0.elapsed().as_secs_f64();
    let fdm = sim.fdm();
    // The body box of the plate at 25 deg (leading edge at the origin, chord 1, span 2)
    // with three cells of delta support.
    let bx = CellBox::covering(&grid, [-0.12, -0.55, -1.12], [1.03, 0.12, 1.12], 0).unwrap();
    let bl = Layout::box_edges(&bx);
    let rhs_box: Vec<f64> = (0..bl.len)
        .map(|i| ((i * 7919) % 1000) as f64 * 1e-6)
        .collect();
    let mut corr = vec![0.0; sim.ops.edges.len];
    let mut work = FdmWorkspace::new(&fdm, 1);
    let coef = KCoef::implicit_stage(params.dt, params.nu, 0.5);
    // Warm-up, then mean and minimum (robust to other work on the machine) per call.
    sim.advance(2).unwrap();
    let time = |n: usize, f: &mut dyn FnMut()| {
        let mut v: Vec<f64> = (0..n)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .collect();
        v.sort_by(|a, b| a.partial_cmp(b).unwrap());
        (v.iter().sum::<f64>() / n as f64, v[0])
    };
    let rest = time(steps, &mut || {
        sim.step().unwrap();
    });
    // A wake-like state: a Gaussian vortex tube behind the body box, so that the
    // fields span many orders of magnitude (as in a plate run) rather than being zero.
    let mut s0 = vec![0.0; sim.ops.edges.len];
    let b = sim.ops.edges.blocks[2];
    for k in 0..b.shape[2] {
        for j in 0..b.shape[1] {
            for i in 0..b.shape[0] {
                let g = [i + b.origin[0], j + b.origin[1], k + b.origin[2]];
                let p = grid.edge_pos(2, g);
                let r2 = (p[0] - 1.5).powi(2) + p[1].powi(2);
                s0[b.index(g).unwrap()] = 0.05 * (-r2 / 0.1).exp() * grid.axes[2].width(g[2]);
            }
        }
    }
    sim.set_state(&s0, 0.0).unwrap();
    sim.advance(2).unwrap();
    let fluid = time(steps, &mut || {
        sim.step().unwrap();
    });
    let from_box = time(steps, &mut || {
        fdm.solve_from_box(coef, &bl, &rhs_box, &mut corr, &mut work)
            .unwrap();
    });
    let rhs = vec![1e-3; sim.ops.edges.len];
    let mut flops = 0.0;
    let full = time(steps, &mut || {
        flops = fdm.solve(coef, &rhs, &mut corr, &mut work).unwrap().flops;
    });
    // Batched box-restricted solves, the building block of the force system
    // Q = E C K^-1 C^T H (one column per Lagrangian force component).
    let m = 16;
    let mut bwork = FdmWorkspace::new(&fdm, m);
    let brhs: Vec<f64> = (0..bl.len * m)
        .map(|i| ((i * 7919) % 1000) as f64 * 1e-6)
        .collect();
    let mut bout = vec![0.0; bl.len * m];
    fdm.solve_box_batch(coef, &bl, &brhs, &mut bout, m, &mut bwork)
        .unwrap();
    let reps = 3;
    let t4 = Instant::now();
    for _ in 0..reps {
        fdm.solve_box_batch(coef, &bl, &brhs, &mut bout, m, &mut bwork)
            .unwrap();
    }
    let per_col = t4.elapsed().as_secs_f64() / (reps * m) as f64;
    let cells = grid.num_cells();
    println!(
        "grid {} x {} x {} = {} cells, edges {}, box {:?}..{:?}",
        n[0], n[1], n[2], cells, sim.ops.edges.len, bx.lo, bx.hi
    );
    println!("setup (1-D eigendecompositions, work arrays): {setup:.3} s");
    println!(
        "full K^-1 solve: mean {:.4} s, min {:.4} s ({:.1} GFlop/s at the min)",
        full.0,
        full.1,
        flops / full.1 / 1e9
    );
    println!(
        "K^-1 from box rhs: mean {:.4} s, min {:.4} s",
        from_box.0, from_box.1
    );
    println!(
        "fluid step (rhs + K^-1), fluid at rest: mean {:.4} s, min {:.4} s",
        rest.0, rest.1
    );
    println!(
        "fluid step (rhs + K^-1), with a wake: mean {:.4} s, min {:.4} s",
        fluid.0, fluid.1
    );
    let (mean, min) = (fluid.0 + from_box.0, fluid.1 + from_box.1);
    println!(
        "step incl. the IB correction solve: mean {mean:.4} s/step, min {min:.4} s/step ({:.3} s per M cell-steps at the mean)",
        mean / (cells as f64 / 1e6)
    );
    println!(
        "box-restricted batched K^-1 ({m} rhs, box {} edges): {:.2} ms per rhs, ~{:.1} s for 3 x 26 x 51 columns",
        bl.len,
        per_col * 1e3,
        per_col * 3978.0
    );
    println!(
        "div max {:.2e}, cfl {:.3}, peak RSS {:.0} MB",
        sim.max_divergence(),
        sim.last_cfl(),
        peak_rss_mb()
    );
}
