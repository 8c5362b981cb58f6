//! Discrete identities of the exterior calculus and the exactness of the
//! fast-diagonalisation solver, on randomly stretched grids.

use spanbo_core::fdm::{FdmParams, FdmSolver, FdmWorkspace, KCoef};
use spanbo_core::grid::{Axis, Grid};
use spanbo_core::operators::{CellBox, Layout, Operators};

/// A small deterministic generator (xorshift), values in [0, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
    fn vec(&mut self, n: usize) -> Vec<f64> {
        (0..n).map(|_| 2.0 * self.next() - 1.0).collect()
    }
}

fn random_axis(rng: &mut Rng, n: usize) -> Axis {
    let mut x = vec![0.0];
    for _ in 0..n {
        let w = 0.5 + rng.next();
        x.push(x.last().unwrap() + w);
    }
    Axis { nodes: x }
}

fn random_grid(seed: u64, n: [usize; 3]) -> Grid {
    let mut rng = Rng(seed);
    Grid::new([
        random_axis(&mut rng, n[0]),
        random_axis(&mut rng, n[1]),
        random_axis(&mut rng, n[2]),
    ])
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |a, b| a.max(b.abs()))
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `(P + g) s = C^T *2 C s + *1 G_n *0^-1 G_n^T *1 s`, assembled from the operators.
fn star1_laplacian_dec(ops: &Operators, s: &[f64]) -> Vec<f64> {
    let mut q = vec![0.0; ops.faces.len];
    ops.curl(s, &mut q);
    ops.star2(&mut q);
    let mut out = vec![0.0; ops.edges.len];
    ops.curl_t(&q, &mut out);
    let mut t = s.to_vec();
    ops.star1(&mut t);
    let mut phi = vec![0.0; ops.num_nodes()];
    ops.grad_n_t(&t, &mut phi);
    ops.star0_inv(&mut phi);
    let mut g = vec![0.0; ops.edges.len];
    ops.grad_n(&phi, &mut g);
    ops.star1(&mut g);
    for (o, x) in out.iter_mut().zip(&g) {
        *o += x;
    }
    out
}

#[test]
fn div_curl_and_curl_grad_vanish() {
    let grid = random_grid(7, [9, 7, 8]);
    let ops = Operators::new(&grid);
    let mut rng = Rng(11);
    let s = rng.vec(ops.edges.len);
    let mut q = vec![0.0; ops.faces.len];
    ops.curl(&s, &mut q);
    let mut d = vec![0.0; ops.cells.len()];
    ops.div(&q, &mut d);
    let dc = max_abs(&d) / max_abs(&q);
    let phi = rng.vec(ops.num_nodes());
    let mut e = vec![0.0; ops.edges.len];
    ops.grad_n(&phi, &mut e);
    ops.curl(&e, &mut q);
    let cg = max_abs(&q) / max_abs(&e);
    println!("|D C s| / |C s| = {dc:.2e}, |C G phi| / |G phi| = {cg:.2e}");
    assert!(dc < 1e-14 && cg < 1e-14);
    assert!(max_abs(&e) > 0.1, "gradient must be non-trivial");
}

#[test]
fn transposes_are_adjoint() {
    let grid = random_grid(3, [6, 8, 5]);
    let ops = Operators::new(&grid);
    let mut rng = Rng(5);
    let s = rng.vec(ops.edges.len);
    let q = rng.vec(ops.faces.len);
    let phi = rng.vec(ops.num_nodes());
    let mut cs = vec![0.0; ops.faces.len];
    ops.curl(&s, &mut cs);
    let mut ctq = vec![0.0; ops.edges.len];
    ops.curl_t(&q, &mut ctq);
    let (a, b) = (dot(&cs, &q), dot(&s, &ctq));
    assert!((a - b).abs() < 1e-12 * a.abs().max(1.0), "{a} {b}");
    let mut gp = vec![0.0; ops.edges.len];
    ops.grad_n(&phi, &mut gp);
    let mut gts = vec![0.0; ops.num_nodes()];
    ops.grad_n_t(&s, &mut gts);
    let (a, b) = (dot(&gp, &s), dot(&phi, &gts));
    assert!((a - b).abs() < 1e-12 * a.abs().max(1.0), "{a} {b}");
}

#[test]
fn uniform_flow_has_no_circulation_and_no_divergence() {
    let grid = random_grid(9, [7, 6, 9]);
    let ops = Operators::new(&grid);
    let mut q = vec![0.0; ops.faces.len];
    ops.add_uniform_flux([1.0, -0.3, 0.7], &mut q);
    let mut d = vec![0.0; ops.cells.len()];
    ops.div(&q, &mut d);
    let mut t = q.clone();
    ops.star2(&mut t);
    let mut r = vec![0.0; ops.edges.len];
    ops.curl_t(&t, &mut r);
    assert!(max_abs(&d) < 1e-13 * max_abs(&q), "div {}", max_abs(&d));
    assert!(max_abs(&r) < 1e-13 * max_abs(&t), "circ {}", max_abs(&r));
}

#[test]
fn edge_laplacian_is_separable_per_component() {
    // *1^-1 (C^T *2 C + *1 G_n *0^-1 G_n^T *1) equals the Kronecker sum of the 1-D
    // operators that the fast diagonalisation uses, on a random stretched grid.
    let grid = random_grid(21, [7, 9, 6]);
    let ops = Operators::new(&grid);
    let fdm = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    let mut rng = Rng(2);
    let s = rng.vec(ops.edges.len);
    let mut dec = star1_laplacian_dec(&ops, &s);
    ops.star1_inv(&mut dec);
    let mut sep = vec![0.0; ops.edges.len];
    fdm.apply_laplacian(&s, &mut sep).unwrap();
    let err = dec
        .iter()
        .zip(&sep)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
        / max_abs(&dec);
    println!("separable vs DEC edge Laplacian: rel. max error {err:.2e}");
    assert!(err < 1e-12);
}

#[test]
fn vector_laplacian_commutes_with_curl() {
    // Delta_2 C = C Delta_1 with Delta_2 = C *1^-1 C^T *2 + *2^-1 D^T *3 D.
    let grid = random_grid(4, [6, 7, 8]);
    let ops = Operators::new(&grid);
    let fdm = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    let mut rng = Rng(8);
    let s = rng.vec(ops.edges.len);
    let mut q = vec![0.0; ops.faces.len];
    ops.curl(&s, &mut q);
    // Delta_2 q
    let mut t = q.clone();
    ops.star2(&mut t);
    let mut e = vec![0.0; ops.edges.len];
    ops.curl_t(&t, &mut e);
    ops.star1_inv(&mut e);
    let mut lhs = vec![0.0; ops.faces.len];
    ops.curl(&e, &mut lhs);
    let mut d = vec![0.0; ops.cells.len()];
    ops.div(&q, &mut d);
    ops.star3(&mut d);
    // D^T d: face c gets d(t - e_c) - d(t).
    let mut dtd = vec![0.0; ops.faces.len];
    for c in 0..3 {
        let fb = ops.faces.blocks[c];
        for k in 0..fb.shape[2] {
            for j in 0..fb.shape[1] {
                for i in 0..fb.shape[0] {
                    let t = [i, j, k];
                    let mut v = 0.0;
                    if let Some(ci) = ops.cells.index(t) {
                        v -= d[ci];
                    }
                    if t[c] > 0 {
                        let mut tm = t;
                        tm[c] -= 1;
                        v += d[ops.cells.index(tm).unwrap()];
                    }
                    dtd[fb.index(t).unwrap()] = v;
                }
            }
        }
    }
    ops.star2_inv(&mut dtd);
    for (a, b) in lhs.iter_mut().zip(&dtd) {
        *a += b;
    }
    // C Delta_1 s
    let mut l1 = vec![0.0; ops.edges.len];
    fdm.apply_laplacian(&s, &mut l1).unwrap();
    let mut rhs = vec![0.0; ops.faces.len];
    ops.curl(&l1, &mut rhs);
    let err = lhs
        .iter()
        .zip(&rhs)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max)
        / max_abs(&rhs);
    println!("|Delta_2 C s - C Delta_1 s| / |C Delta_1 s| = {err:.2e}");
    assert!(err < 1e-12);
}

#[test]
fn fdm_inverts_the_assembled_operator() {
    let grid = random_grid(13, [10, 8, 9]);
    let ops = Operators::new(&grid);
    let fdm = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    let mut work = FdmWorkspace::new(&fdm, 1);
    let mut rng = Rng(17);
    let rhs = rng.vec(ops.edges.len);
    for coef in [
        KCoef::implicit_stage(0.01, 1.0 / 300.0, 0.5),
        KCoef::implicit_stage(0.3, 0.1, 1.0 / 6.0),
        KCoef::poisson(),
    ] {
        let mut s = vec![0.0; ops.edges.len];
        fdm.solve(coef, &rhs, &mut s, &mut work).unwrap();
        // K s = (P + g) (a s + b *1^-1 (P + g) s), all from the DEC operators.
        let mut l = star1_laplacian_dec(&ops, &s);
        ops.star1_inv(&mut l);
        let inner: Vec<f64> = s
            .iter()
            .zip(&l)
            .map(|(x, y)| coef.a * x + coef.b * y)
            .collect();
        let ks = star1_laplacian_dec(&ops, &inner);
        let res = ks
            .iter()
            .zip(&rhs)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
            / max_abs(&rhs);
        println!("FDM residual against assembled K ({coef:?}): {res:.2e}");
        assert!(res < 1e-10);
    }
}

/// The two halves of a solve ([`FdmSolver::forward`], [`FdmSolver::inverse`]) give the
/// solve itself, bit for bit; the inverse onto a box gives the solution's restriction;
/// a box right-hand side added in the spectral form gives the sum of the two solutions.
#[test]
fn spectral_halves_compose_to_the_solve() {
    let grid = random_grid(37, [12, 10, 11]);
    let ops = Operators::new(&grid);
    let coefs = [
        KCoef::implicit_stage(0.02, 0.01, 0.5),
        KCoef::implicit_stage(0.3, 0.1, 1.0 / 6.0),
        KCoef::poisson(),
    ];
    let fdm = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    let mut prepared = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    prepared.prepare(&coefs);
    let boxes = [([3, 2, 4], [8, 6, 9]), ([1, 1, 1], [11, 9, 5])];
    let diff = |a: &[f64], b: &[f64]| {
        max_abs(&a.iter().zip(b).map(|(x, y)| x - y).collect::<Vec<_>>()) / max_abs(a)
    };
    let mut worst: f64 = 0.0;
    for (lo, hi) in boxes {
        let bx = CellBox::new(&grid, lo, hi).unwrap();
        let el = Layout::box_edges(&bx);
        for coef in coefs {
            for fdm in [&fdm, &prepared] {
                let mut rng = Rng(5);
                let rhs = rng.vec(ops.edges.len);
                let rb = rng.vec(el.len);
                let mut work = FdmWorkspace::new(fdm, 1);
                let mut sol = vec![0.0; ops.edges.len];
                fdm.solve(coef, &rhs, &mut sol, &mut work).unwrap();
                let mut spec = vec![0.0; ops.edges.len];
                fdm.forward(coef, &ops.edges, &rhs, &mut spec, false, &mut work)
                    .unwrap();
                let mut halves = vec![0.0; ops.edges.len];
                fdm.inverse(&spec, &ops.edges, &mut halves, &mut work)
                    .unwrap();
                assert_eq!(sol, halves, "forward + inverse is the solve");
                let mut on_box = vec![0.0; el.len];
                fdm.inverse(&spec, &el, &mut on_box, &mut work).unwrap();
                let mut restricted = vec![0.0; el.len];
                el.gather(&mut restricted, &ops.edges, &sol);
                worst = worst.max(diff(&restricted, &on_box));
                let mut from_box = vec![0.0; ops.edges.len];
                fdm.solve_from_box(coef, &el, &rb, &mut from_box, &mut work)
                    .unwrap();
                fdm.forward(coef, &el, &rb, &mut spec, true, &mut work)
                    .unwrap();
                fdm.inverse(&spec, &ops.edges, &mut halves, &mut work)
                    .unwrap();
                let sum: Vec<f64> = sol.iter().zip(&from_box).map(|(a, b)| a + b).collect();
                worst = worst.max(diff(&sum, &halves));
            }
        }
    }
    println!("spectral halves vs solves: {worst:.2e}");
    assert!(worst < 1e-13);
}

/// The immersed boundary's correction added in the spectral form from its box
/// right-hand side (x and y transforms on the box's rows and z-planes only) equals the
/// same right-hand side scattered into all interior edges and transformed in full, to
/// round-off, for the stage operators and a box inside the domain or touching a z end.
#[test]
fn forward_from_the_box_is_the_forward_of_the_scattered_box() {
    let grid = random_grid(41, [12, 10, 11]);
    let ops = Operators::new(&grid);
    let coefs = [
        KCoef::implicit_stage(0.02, 0.01, 0.5),
        KCoef::implicit_stage(0.3, 0.1, 1.0 / 6.0),
    ];
    let mut fdm = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    fdm.prepare(&coefs);
    let mut work = FdmWorkspace::new(&fdm, 1);
    let mut worst: f64 = 0.0;
    for (lo, hi) in [([3, 2, 4], [8, 6, 9]), ([1, 1, 1], [11, 9, 5])] {
        let el = Layout::box_edges(&CellBox::new(&grid, lo, hi).unwrap());
        for coef in coefs {
            let mut rng = Rng(9);
            let base = rng.vec(ops.edges.len);
            let rb = rng.vec(el.len);
            let mut full = vec![0.0; ops.edges.len];
            ops.edges.gather(&mut full, &el, &rb);
            for add in [false, true] {
                let mut a = vec![0.0; ops.edges.len];
                let mut b = vec![0.0; ops.edges.len];
                if add {
                    fdm.forward(coef, &ops.edges, &base, &mut a, false, &mut work)
                        .unwrap();
                    b.copy_from_slice(&a);
                }
                fdm.forward(coef, &ops.edges, &full, &mut a, add, &mut work)
                    .unwrap();
                fdm.forward(coef, &el, &rb, &mut b, add, &mut work).unwrap();
                let d: Vec<f64> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
                worst = worst.max(max_abs(&d) / max_abs(&a));
            }
        }
    }
    println!("forward from the box vs of the scattered box: {worst:.2e}");
    assert!(worst < 1e-13);
}

#[test]
fn restricted_and_batched_solves_match_the_full_solve() {
    let grid = random_grid(31, [12, 10, 11]);
    let ops = Operators::new(&grid);
    let fdm = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    // Boxes inside the domain and touching its z ends (the batched solve works on the
    // box's z-range only, with the rest of each line folded into its end rows), for the
    // implicit operator, an RK3-like one and the Poisson operator (b = 0), each with and
    // without prepared line pivots.
    let boxes = [
        ([3, 2, 4], [8, 6, 9]),
        ([1, 1, 1], [11, 9, 5]),
        ([2, 3, 6], [9, 7, 10]),
        ([1, 1, 1], [7, 9, 10]),
    ];
    let coefs = [
        KCoef::implicit_stage(0.02, 0.01, 0.5),
        KCoef::implicit_stage(0.3, 0.1, 1.0 / 6.0),
        KCoef::poisson(),
    ];
    let mut prepared = FdmSolver::new(&ops, FdmParams::default()).unwrap();
    prepared.prepare(&coefs);
    let mut worst: f64 = 0.0;
    let mut last = None;
    for (lo, hi) in boxes {
        for coef in coefs {
            for fdm in [&fdm, &prepared] {
                let bx = CellBox::new(&grid, lo, hi).unwrap();
                let el = Layout::box_edges(&bx);
                let fl = Layout::box_faces(&bx);
                let m = 3;
                let mut rng = Rng(99);
                let rhs_box = rng.vec(el.len * m);
                let mut work1 = FdmWorkspace::new(fdm, 1);
                let mut workm = FdmWorkspace::for_box_batches(fdm, &el, m);
                let mut out_box = vec![0.0; el.len * m];
                fdm.solve_box_batch(coef, &el, &rhs_box, &mut out_box, m, &mut workm)
                    .unwrap();
                for r in 0..m {
                    let rb = &rhs_box[r * el.len..(r + 1) * el.len];
                    // Full right-hand side: scatter the box vector.
                    let mut full = vec![0.0; ops.edges.len];
                    ops.edges.gather(&mut full, &el, rb);
                    let mut sol = vec![0.0; ops.edges.len];
                    fdm.solve(coef, &full, &mut sol, &mut work1).unwrap();
                    let mut sol_from_box = vec![0.0; ops.edges.len];
                    fdm.solve_from_box(coef, &el, rb, &mut sol_from_box, &mut work1)
                        .unwrap();
                    let mut restricted = vec![0.0; el.len];
                    el.gather(&mut restricted, &ops.edges, &sol);
                    let scale = max_abs(&sol);
                    worst = worst.max(
                        max_abs(
                            &sol.iter()
                                .zip(&sol_from_box)
                                .map(|(a, b)| a - b)
                                .collect::<Vec<_>>(),
                        ) / scale,
                    );
                    let ob = &out_box[r * el.len..(r + 1) * el.len];
                    worst = worst.max(
                        max_abs(
                            &restricted
                                .iter()
                                .zip(ob)
                                .map(|(a, b)| a - b)
                                .collect::<Vec<_>>(),
                        ) / scale,
                    );
                }
                last = Some((el, fl));
            }
        }
    }
    let (el, fl) = last.unwrap();
    let mut rng = Rng(7);
    println!("restricted / batched vs full solve: {worst:.2e}");
    assert!(worst < 1e-12);
    // Box curl and its transpose agree with the full operators on box faces / edges.
    let sb = rng.vec(el.len);
    let mut qb = vec![0.0; fl.len];
    ops.curl_blocks(&el, &sb, &fl, &mut qb);
    let mut sfull = vec![0.0; ops.edges.len];
    ops.edges.gather(&mut sfull, &el, &sb);
    let mut qfull = vec![0.0; ops.faces.len];
    ops.curl(&sfull, &mut qfull);
    let mut qfr = vec![0.0; fl.len];
    fl.gather(&mut qfr, &ops.faces, &qfull);
    assert!(max_abs(&qfr.iter().zip(&qb).map(|(a, b)| a - b).collect::<Vec<_>>()) < 1e-13);
    let fb = rng.vec(fl.len);
    let mut rb = vec![0.0; el.len];
    ops.curl_t_blocks(&fl, &fb, &el, &mut rb);
    let mut ffull = vec![0.0; ops.faces.len];
    ops.faces.gather(&mut ffull, &fl, &fb);
    let mut rfull = vec![0.0; ops.edges.len];
    ops.curl_t(&ffull, &mut rfull);
    // Every edge touched by a box face is a box edge: nothing is lost outside the box.
    let mut rfr = vec![0.0; el.len];
    el.gather(&mut rfr, &ops.edges, &rfull);
    let inside: f64 = rfr.iter().map(|x| x * x).sum();
    let total: f64 = rfull.iter().map(|x| x * x).sum();
    assert!((inside - total).abs() < 1e-12 * total);
    assert!(max_abs(&rfr.iter().zip(&rb).map(|(a, b)| a - b).collect::<Vec<_>>()) < 1e-13);
}

#[test]
fn poisson_solve_converges_at_second_order() {
    // *1 Delta_1 s = r for psi = (0, 0, sin(pi x) sin(pi y) cos(pi z)) on a smoothly
    // stretched unit cube: -lap psi = 3 pi^2 psi, psi_z tangential-zero on x, y walls
    // and d psi_z / dz = 0 on z walls (the gauge condition). s = edge integrals.
    let pi = std::f64::consts::PI;
    let mut errs = Vec::new();
    for n in [12usize, 24, 48] {
        let map = |xi: f64| xi + 0.08 * (2.0 * pi * xi).sin();
        let ax = |m: usize| Axis {
            nodes: (0..=m).map(|i| map(i as f64 / m as f64)).collect(),
        };
        let grid = Grid::new([ax(n), ax(n + 2), ax(n - 2)]);
        let ops = Operators::new(&grid);
        let fdm = FdmSolver::new(&ops, FdmParams::default()).unwrap();
        let mut work = FdmWorkspace::new(&fdm, 1);
        let mut exact = vec![0.0; ops.edges.len];
        let b = ops.edges.blocks[2];
        let (x, y, z) = (
            &grid.axes[0].nodes,
            &grid.axes[1].nodes,
            &grid.axes[2].nodes,
        );
        for k in 0..b.shape[2] {
            for j in 0..b.shape[1] {
                for i in 0..b.shape[0] {
                    let g = [i + b.origin[0], j + b.origin[1], k + b.origin[2]];
                    let v = (pi * x[g[0]]).sin()
                        * (pi * y[g[1]]).sin()
                        * ((pi * z[g[2] + 1]).sin() - (pi * z[g[2]]).sin())
                        / pi;
                    exact[b.index(g).unwrap()] = v;
                }
            }
        }
        let mut rhs: Vec<f64> = exact.iter().map(|v| 3.0 * pi * pi * v).collect();
        ops.star1(&mut rhs);
        let mut s = vec![0.0; ops.edges.len];
        fdm.solve(KCoef::poisson(), &rhs, &mut s, &mut work)
            .unwrap();
        let err = max_abs(&s.iter().zip(&exact).map(|(a, b)| a - b).collect::<Vec<_>>())
            / max_abs(&exact);
        errs.push(err);
    }
    let o1 = (errs[0] / errs[1]).log2();
    let o2 = (errs[1] / errs[2]).log2();
    println!("Poisson errors {errs:?}, orders {o1:.3} {o2:.3}");
    assert!((o2 - 2.0).abs() < 0.2, "order {o2}");
}

#[test]
fn rotational_convection_conserves_kinetic_energy() {
    // sum over faces of vol_c u_c N_c = 0 for N = -(omega x u), any s, on a random
    // stretched grid (closed walls: u_inf = 0).
    use spanbo_core::fluid::{convection, face_velocity, vorticity, ConvectionWork};
    let grid = random_grid(41, [8, 7, 9]);
    let ops = Operators::new(&grid);
    let mut rng = Rng(3);
    let s = rng.vec(ops.edges.len);
    let mut qs = vec![0.0; ops.faces.len];
    ops.curl(&s, &mut qs);
    let mut u = vec![0.0; ops.faces.len];
    face_velocity(&ops, &qs, [0.0; 3], &mut u);
    let (mut tmp, mut om, mut w) = (
        vec![0.0; ops.faces.len],
        vec![0.0; ops.edges.len],
        vec![0.0; ops.edges.len],
    );
    vorticity(&ops, &qs, &mut tmp, &mut om, &mut w);
    let mut n = vec![0.0; ops.faces.len];
    let mut work = ConvectionWork::new(&ops);
    convection(&ops, &om, &u, &mut work, &mut n);
    // Face volumes: area * dual length = (*2)^-1 * area^2 ... directly: h_a h_b hs_c.
    let mut vol = vec![1.0; ops.faces.len];
    ops.scale(&ops.faces, &mut vol, Operators::area_weight);
    ops.scale(&ops.faces, &mut vol, |c, d| {
        if c == d {
            spanbo_core::operators::Weight::Hs
        } else {
            spanbo_core::operators::Weight::One
        }
    });
    let p: f64 = (0..n.len()).map(|i| vol[i] * u[i] * n[i]).sum();
    let scale: f64 = (0..n.len()).map(|i| (vol[i] * u[i] * n[i]).abs()).sum();
    println!("energy exchange of the convection term: {p:.2e} (scale {scale:.2e})");
    assert!(scale > 1.0);
    assert!(p.abs() < 1e-12 * scale);
}

#[test]
fn cfl_number_of_a_uniform_flow() {
    use spanbo_core::fluid::cfl_number;
    let grid = Grid::new([
        Axis::uniform(0.0, 1.0, 10),
        Axis::uniform(0.0, 2.0, 8),
        Axis::uniform(0.0, 1.0, 5),
    ]);
    let ops = Operators::new(&grid);
    let mut u = vec![0.0; ops.faces.len];
    for (c, part) in ops.faces.split_mut(&mut u).into_iter().enumerate() {
        part.fill([1.0, -0.5, 0.25][c]);
    }
    let dt = 0.01;
    let expect = dt * (1.0 / 0.1 + 0.5 / 0.25 + 0.25 / 0.2);
    assert!((cfl_number(&ops, &u, dt) - expect).abs() < 1e-14);
    u[7] = f64::NAN;
    assert!(cfl_number(&ops, &u, dt).is_nan());
}

/// The CFL number of a random velocity on a stretched grid (rows longer and shorter
/// than a vector block) is the cell-by-cell maximum, exactly; a NaN anywhere gives NaN
/// and an infinite velocity an infinite number.
#[test]
fn cfl_number_is_the_cellwise_maximum() {
    use spanbo_core::fluid::cfl_number;
    for n in [[3, 4, 5], [13, 6, 4], [21, 5, 3]] {
        let grid = random_grid(11 + n[0] as u64, n);
        let ops = Operators::new(&grid);
        let mut rng = Rng(3);
        let u = rng.vec(ops.faces.len);
        let dt = 0.02;
        let fl = &ops.faces;
        let mut expect: f64 = 0.0;
        for k in 0..n[2] {
            for j in 0..n[1] {
                for i in 0..n[0] {
                    let mut v = 0.0;
                    for (c, g) in [[1, 0, 0], [0, 1, 0], [0, 0, 1]].iter().enumerate() {
                        let b = fl.blocks[c];
                        let at = |i: usize, j: usize, k: usize| {
                            u[b.offset + i + b.shape[0] * (j + b.shape[1] * k)]
                        };
                        let (a0, a1) = (at(i, j, k), at(i + g[0], j + g[1], k + g[2]));
                        let m = 0.5 * (a0.abs() + a1.abs() + (a0.abs() - a1.abs()).abs());
                        let h =
                            grid.axes[c].nodes[[i, j, k][c] + 1] - grid.axes[c].nodes[[i, j, k][c]];
                        v += m * (1.0 / h);
                    }
                    expect = expect.max(v);
                }
            }
        }
        let got = cfl_number(&ops, &u, dt);
        assert!(
            (got - expect * dt).abs() <= 1e-15 * got,
            "{got} vs {}",
            expect * dt
        );
        let mut bad = u.clone();
        bad[ops.faces.len / 2] = f64::NAN;
        assert!(cfl_number(&ops, &bad, dt).is_nan());
        bad[ops.faces.len / 2] = f64::INFINITY;
        assert_eq!(cfl_number(&ops, &bad, dt), f64::INFINITY);
    }
}

/// The fused passes of a stage's right-hand side (`rhs::stage_rhs`) give, bit for bit,
/// what the plain sequence gives: `C s`, the face velocity, the vorticity, the
/// convection, the fringe and a body force one pass each, then a plain loop for the
/// combination `*2 (qs / dt - nu alpha C w) + hs (gamma N + zeta N_prev)` and `C^T`;
/// random fields on stretched grids whose rows are shorter and longer than a vector
/// block, with and without a fringe and a body force.
#[test]
fn fused_stage_rhs_is_the_plain_sequence_bit_for_bit() {
    use spanbo_core::fluid::{
        convection, face_velocity, vorticity, BodyForce, ConvectionWork, Fringe,
    };
    use spanbo_core::operators::Weight;
    use spanbo_core::params::FringeParams;
    use spanbo_core::rhs::{stage_rhs, RhsFields, StageCoef};
    for (case, n) in [[3, 4, 5], [5, 6, 4], [13, 5, 6], [37, 4, 3]]
        .into_iter()
        .enumerate()
    {
        let grid = random_grid(60 + case as u64, n);
        let ops = Operators::new(&grid);
        let (ne, nf) = (ops.edges.len, ops.faces.len);
        let mut rng = Rng(5 + case as u64);
        let s = rng.vec(ne);
        let n_prev = rng.vec(nf);
        let u_inf = [1.0 - rng.next(), 0.3 * rng.next(), -0.2 * rng.next()];
        let coef = StageCoef {
            inv_dt: 1.0 / (0.01 + 0.05 * rng.next()),
            nu_alpha: 0.01 * rng.next(),
            gamma: 1.5,
            zeta: if case % 2 == 0 { -0.5 } else { 0.0 },
        };
        let x_end = *grid.axes[0].nodes.last().unwrap();
        let fringe = (case != 1).then(|| {
            Fringe::new(
                &ops,
                &FringeParams {
                    start: 0.4 * x_end,
                    full: 0.8 * x_end,
                    strength: 2.0,
                },
            )
        });
        let body = (case >= 2).then(|| BodyForce {
            field: rng.vec(nf),
            factor: Box::new(|t: f64| 0.5 + t),
        });
        let t = 0.3;

        // The plain sequence.
        let mut qs = vec![0.0; nf];
        ops.curl(&s, &mut qs);
        let mut u = vec![0.0; nf];
        face_velocity(&ops, &qs, u_inf, &mut u);
        let (mut tmp, mut om, mut w) = (vec![0.0; nf], vec![0.0; ne], vec![0.0; ne]);
        vorticity(&ops, &qs, &mut tmp, &mut om, &mut w);
        let mut nn = vec![0.0; nf];
        convection(&ops, &om, &u, &mut ConvectionWork::new(&ops), &mut nn);
        if let Some(fr) = &fringe {
            fr.add(&ops, &u, u_inf, &mut nn);
        }
        if let Some(bf) = &body {
            bf.add(t, &mut nn);
        }
        let mut f = vec![0.0; nf];
        ops.curl(&w, &mut f);
        for c in 0..3 {
            let b = ops.faces.blocks[c];
            let w1: [&[f64]; 3] =
                std::array::from_fn(|d| ops.weight(Operators::star2_weight(c, d), d));
            let w2: [&[f64]; 3] = std::array::from_fn(|d| {
                ops.weight(if d == c { Weight::Hs } else { Weight::One }, d)
            });
            for k in 0..b.shape[2] {
                for j in 0..b.shape[1] {
                    let (s1, s2) = (w1[1][j] * w1[2][k], w2[1][j] * w2[2][k]);
                    for i in 0..b.shape[0] {
                        let x = b.offset + i + b.shape[0] * (j + b.shape[1] * k);
                        f[x] = s1 * w1[0][i] * (qs[x] * coef.inv_dt - coef.nu_alpha * f[x])
                            + s2 * w2[0][i] * (coef.gamma * nn[x] + coef.zeta * n_prev[x]);
                    }
                }
            }
        }
        let mut rhs = vec![0.0; ne];
        ops.curl_t(&f, &mut rhs);

        // The fused passes, into arrays holding stale values.
        let mut fz: [Vec<f64>; 6] = [
            rng.vec(nf),
            rng.vec(nf),
            rng.vec(nf),
            rng.vec(ne),
            rng.vec(ne),
            rng.vec(nf),
        ];
        let [fq, fu, fnc, fw, frhs, ftmp] = &mut fz;
        stage_rhs(
            &ops,
            &mut ConvectionWork::new(&ops),
            fringe.as_ref(),
            body.as_ref().map(|b| (b, t)),
            u_inf,
            coef,
            RhsFields {
                s: &s,
                n_prev: &n_prev,
                qs: fq,
                u: fu,
                n_cur: fnc,
                w: fw,
                rhs: frhs,
                tmpf: ftmp,
            },
        );
        assert!(max_abs(&rhs) > 0.0 && max_abs(&nn) > 0.0, "case {case}");
        assert_eq!(&qs, fq, "qs, case {case}");
        assert_eq!(&u, fu, "u, case {case}");
        assert_eq!(&nn, fnc, "explicit terms, case {case}");
        assert_eq!(&w, fw, "w, case {case}");
        assert_eq!(&rhs, frhs, "rhs, case {case}");
    }
}
