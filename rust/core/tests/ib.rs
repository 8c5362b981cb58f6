//! Interpolation, spreading and the implicit force system of the immersed boundary.

use faer::linalg::triangular_solve::{
    solve_lower_triangular_in_place, solve_upper_triangular_in_place,
};
use faer::{Mat, MatMut, Par, Side};
use spanbo_core::body::{Body, PlateParams};
use spanbo_core::delta::Kernel;
use spanbo_core::grid::{lin, Axis, AxisParams, Grid};
use spanbo_core::ib::{
    face_offsets, required_uniform_box, IbError, IbKey, IbParams, IbSystem, Interpolation,
    StreamOperator,
};

/// Deterministic pseudo-random numbers in [-1, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
    fn below(&mut self, n: usize) -> usize {
        (((self.next() + 1.0) * 0.5) * n as f64) as usize % n
    }
}

/// A uniform grid of spacing `h` holding the study plate and the largest kernel support.
fn grid_for_plate(h: f64) -> Grid {
    let ax = |lo: f64, hi: f64| {
        let n = ((hi - lo) / h).round() as usize;
        Axis::uniform(lo, lo + n as f64 * h, n)
    };
    Grid::new([
        ax(-8.0 * h, 1.0 + 8.0 * h),
        ax(-0.5 - 8.0 * h, 8.0 * h),
        ax(-1.0 - 8.0 * h, 1.0 + 8.0 * h),
    ])
}

fn kernels() -> [Kernel; 2] {
    [Kernel::Roma3, Kernel::Peskin4]
}

#[test]
fn interpolation_is_exact_for_linear_velocity_fields() {
    let h = 0.125;
    let grid = grid_for_plate(h);
    let body = Body::flat_plate(&PlateParams::default(), h).unwrap();
    let offs = face_offsets(&grid);
    let (a, b) = (
        [0.3, -1.2, 0.7],
        [[0.5, -0.25, 2.0], [1.5, 0.1, -0.4], [-0.8, 0.9, 0.33]],
    );
    for kernel in kernels() {
        let e = Interpolation::new(&grid, &body, kernel).unwrap();
        let mut q = vec![0.0; offs[3]];
        for c in 0..3 {
            let s = grid.face_shape(c);
            for k in 0..s[2] {
                for j in 0..s[1] {
                    for i in 0..s[0] {
                        let x = grid.face_pos(c, [i, j, k]);
                        let u = a[c] + b[c][0] * x[0] + b[c][1] * x[1] + b[c][2] * x[2];
                        q[offs[c] + lin(s, i, j, k)] = u * grid.face_area(c, [i, j, k]);
                    }
                }
            }
        }
        let n = body.n_points();
        let mut u = vec![0.0; 3 * n];
        e.interpolate(&q, &mut u);
        let mut worst = 0.0f64;
        for c in 0..3 {
            for (l, x) in body.points.iter().enumerate() {
                let want = a[c] + b[c][0] * x[0] + b[c][1] * x[1] + b[c][2] * x[2];
                worst = worst.max((u[c * n + l] - want).abs());
            }
        }
        println!("{kernel:?}: linear-field interpolation error {worst:e}");
        assert!(
            worst < 1e-13,
            "{kernel:?}: linear field interpolated with error {worst:e}"
        );
        // Stencil sizes: 3^3 or 4^3 faces per point and component.
        let per_row = e.nnz() as f64 / (3 * n) as f64;
        assert!(
            per_row <= (kernel.width().pow(3)) as f64
                && per_row >= (kernel.width().pow(3) as f64) * 0.4
        );
    }
}

#[test]
fn interpolation_and_spreading_are_adjoint() {
    let h = 0.1;
    let grid = grid_for_plate(h);
    let body = Body::flat_plate(&PlateParams::with_alpha_deg(30.0), h).unwrap();
    let mut rng = Rng(0x9e3779b97f4a7c15);
    for kernel in kernels() {
        let e = Interpolation::new(&grid, &body, kernel).unwrap();
        let (nf, nd, n) = (e.n_faces(), e.n_dof(), e.n_points());
        let q: Vec<f64> = (0..nf).map(|_| rng.next()).collect();
        let f: Vec<f64> = (0..nd).map(|_| rng.next()).collect();
        let mut u = vec![0.0; nd];
        e.interpolate(&q, &mut u);
        let mut hf = vec![1.0; nf];
        e.spread(&f, &mut hf);
        let lhs: f64 = (0..nd).map(|r| e.weights()[r % n] * u[r] * f[r]).sum();
        let rhs: f64 = q.iter().zip(&hf).map(|(a, b)| a * b).sum();
        let scale: f64 = (0..nd)
            .map(|r| (e.weights()[r % n] * u[r] * f[r]).abs())
            .sum();
        let rel = (lhs - rhs).abs() / scale;
        println!("{kernel:?}: adjointness relative error {rel:e}");
        assert!(
            rel < 1e-14,
            "{kernel:?}: <Eq,f>_W = {lhs}, <q,Hf> = {rhs}, rel {rel:e}"
        );
        // spread overwrote everything outside the support with zeros.
        let support = e.support_faces();
        let untouched = hf
            .iter()
            .enumerate()
            .filter(|(i, _)| support.binary_search(i).is_err());
        assert!(untouched.clone().all(|(_, v)| *v == 0.0));
        // spread_add accumulates.
        let mut twice = hf.clone();
        e.spread_add(&f, &mut twice);
        assert!(twice
            .iter()
            .zip(&hf)
            .all(|(a, b)| (a - 2.0 * b).abs() <= 1e-15 * b.abs().max(1e-300)));
    }
}

#[test]
fn spreading_conserves_the_total_force() {
    // sum_f (H f)_f A_f over faces of component c = sum_l w_l f_(c,l): the zeroth moment.
    let h = 0.1;
    let grid = grid_for_plate(h);
    let body = Body::flat_plate(&PlateParams::default(), h).unwrap();
    let offs = face_offsets(&grid);
    let mut rng = Rng(42);
    for kernel in kernels() {
        let e = Interpolation::new(&grid, &body, kernel).unwrap();
        let n = e.n_points();
        let f: Vec<f64> = (0..3 * n).map(|_| rng.next()).collect();
        let mut hf = vec![0.0; e.n_faces()];
        e.spread(&f, &mut hf);
        let w = e.weights();
        assert!(
            (w.iter().sum::<f64>() - 2.0 * h).abs() < 1e-13,
            "volume weights sum to area x h"
        );
        for c in 0..3 {
            let s = grid.face_shape(c);
            let mut total = 0.0;
            for k in 0..s[2] {
                for j in 0..s[1] {
                    for i in 0..s[0] {
                        // (H f)_f A_f = sum_l phi-weight * w_l f_l: the force given to face f.
                        total += hf[offs[c] + lin(s, i, j, k)] * grid.face_area(c, [i, j, k]);
                    }
                }
            }
            let want: f64 = (0..n).map(|l| w[l] * f[c * n + l]).sum();
            assert!(
                (total - want).abs() < 1e-13 * want.abs().max(1.0),
                "{kernel:?} c={c}: {total} vs {want}"
            );
        }
    }
}

#[test]
fn support_leaving_the_uniform_box_is_an_error() {
    let h = 0.1;
    let body = Body::flat_plate(&PlateParams::default(), h).unwrap();
    // Too small a box in z: the span tips' supports leave the domain.
    let g = grid_for_plate(h);
    let tight = Grid::new([
        g.axes[0].clone(),
        g.axes[1].clone(),
        Axis::uniform(-1.2, 1.2, 24),
    ]);
    match Interpolation::new(&tight, &body, Kernel::Roma3) {
        Err(IbError::SupportOutsideUniformBox { axis: 2, .. }) => {}
        other => panic!(
            "expected a support error on axis 2, got {:?}",
            other.map(|_| ())
        ),
    }
    // Stretching that starts inside the support of the trailing edge.
    let p = AxisParams {
        lo: -3.0,
        hi: 4.0,
        box_lo: -0.8,
        box_hi: 1.0,
        h,
        ratio: 1.1,
        max_width: 0.5,
    };
    let stretched = Grid::new([Axis::stretched(&p), g.axes[1].clone(), g.axes[2].clone()]);
    assert!(matches!(
        Interpolation::new(&stretched, &body, Kernel::Roma3),
        Err(IbError::SupportOutsideUniformBox { axis: 0, .. })
    ));
    // The same stretching with a box that holds the support is accepted.
    let p = AxisParams { box_hi: 1.6, ..p };
    let ok = Grid::new([Axis::stretched(&p), g.axes[1].clone(), g.axes[2].clone()]);
    assert!(Interpolation::new(&ok, &body, Kernel::Peskin4).is_ok());
    // Points much sparser than the grid.
    let coarse = Body::flat_plate(&PlateParams::default(), 4.0 * h).unwrap();
    assert!(matches!(
        Interpolation::new(&g, &coarse, Kernel::Roma3),
        Err(IbError::SpacingMismatch { .. })
    ));
}

/// A test operator: a random sparse "curl" onto the support faces and a dense SPD `K`.
/// With `subset`, its faces are only the support faces (numbered in their order).
struct DenseOp {
    nf: usize,
    cols: Vec<Vec<(usize, f64)>>,
    k_factor: Mat<f64>,
    k: Mat<f64>,
    subset: Option<Vec<usize>>,
}

impl DenseOp {
    fn new(e: &Interpolation, m: usize, seed: u64) -> DenseOp {
        let mut rng = Rng(seed);
        let support = e.support_faces();
        let cols = (0..m)
            .map(|_| {
                (0..6)
                    .map(|_| (support[rng.below(support.len())], rng.next().signum()))
                    .collect()
            })
            .collect();
        let b = Mat::<f64>::from_fn(m, m, |_, _| rng.next());
        let k = Mat::<f64>::from_fn(m, m, |i, j| {
            (0..m).map(|l| b[(i, l)] * b[(j, l)]).sum::<f64>() / m as f64
                + if i == j { 0.5 } else { 0.0 }
        });
        let k_factor = k.llt(Side::Lower).unwrap().L().to_owned();
        DenseOp {
            nf: e.n_faces(),
            cols,
            k_factor,
            k,
            subset: None,
        }
    }

    /// The same operator on the support faces only.
    fn on_support(mut self, e: &Interpolation) -> DenseOp {
        let support = e.support_faces().to_vec();
        for col in &mut self.cols {
            for (f, _) in col.iter_mut() {
                *f = support.binary_search(f).unwrap();
            }
        }
        self.nf = support.len();
        self.subset = Some(support);
        self
    }
}

impl StreamOperator for DenseOp {
    fn n_edges(&self) -> usize {
        self.cols.len()
    }
    fn n_faces(&self) -> usize {
        self.nf
    }
    fn face_index(&self, face: usize) -> Option<usize> {
        match &self.subset {
            Some(s) => s.binary_search(&face).ok(),
            None => (face < self.nf).then_some(face),
        }
    }
    fn curl(&self, s: &[f64], q: &mut [f64]) {
        q.iter_mut().for_each(|v| *v = 0.0);
        for (e, col) in self.cols.iter().enumerate() {
            for &(f, v) in col {
                q[f] += v * s[e];
            }
        }
    }
    fn curl_t(&self, q: &[f64], s: &mut [f64]) {
        for (e, col) in self.cols.iter().enumerate() {
            s[e] = col.iter().map(|&(f, v)| v * q[f]).sum();
        }
    }
    fn solve_k_batch(&self, rhs: &[f64], out: &mut [f64], m: usize) -> Result<(), IbError> {
        out.copy_from_slice(rhs);
        let mut x = MatMut::from_column_major_slice_mut(out, self.n_edges(), m);
        solve_lower_triangular_in_place(self.k_factor.as_ref(), x.as_mut(), Par::Seq);
        solve_upper_triangular_in_place(self.k_factor.as_ref().transpose(), x.as_mut(), Par::Seq);
        Ok(())
    }
    fn fingerprint(&self) -> u64 {
        0x5eed
    }
}

/// `Q f = E C K^-1 C^T H f` through the operators, without the factor.
fn apply_q(e: &Interpolation, op: &DenseOp, f: &[f64]) -> Vec<f64> {
    let mut hf = vec![0.0; e.n_faces()];
    e.spread(f, &mut hf);
    let mut s = vec![0.0; op.n_edges()];
    op.curl_t(&hf, &mut s);
    let mut x = vec![0.0; op.n_edges()];
    op.solve_k_batch(&s, &mut x, 1).unwrap();
    let s = x;
    let mut q = vec![0.0; e.n_faces()];
    op.curl(&s, &mut q);
    let mut u = vec![0.0; e.n_dof()];
    e.interpolate(&q, &mut u);
    u
}

#[test]
fn force_system_is_spd_and_solves_exactly() {
    let h = 0.25;
    let grid = grid_for_plate(h);
    let body = Body::flat_plate(&PlateParams::default(), h).unwrap();
    for kernel in kernels() {
        let e = Interpolation::new(&grid, &body, kernel).unwrap();
        let n = e.n_dof();
        assert_eq!(n, 3 * 5 * 9);
        let op = DenseOp::new(&e, 2 * n + 13, 7);
        // The operator's K is SPD and its solve is exact.
        let x: Vec<f64> = (0..op.n_edges()).map(|i| (i as f64).sin()).collect();
        let kx: Vec<f64> = (0..op.n_edges())
            .map(|i| (0..op.n_edges()).map(|j| op.k[(i, j)] * x[j]).sum())
            .collect();
        let mut kx_solved = vec![0.0; op.n_edges()];
        op.solve_k_batch(&kx, &mut kx_solved, 1).unwrap();
        let kx = kx_solved;
        assert!(kx.iter().zip(&x).all(|(a, b)| (a - b).abs() < 1e-10));

        let mut factors = Vec::new();
        for batch in [1, 7, 1000] {
            let params = IbParams {
                max_batch: batch,
                ..Default::default()
            };
            let sys = IbSystem::build_with(&grid, &body, kernel, &op, &params).unwrap();
            let info = sys.info();
            assert_eq!(info.n_dof, n);
            assert_eq!(info.batch, batch.min(n));
            assert!(info.asymmetry < 1e-13, "S asymmetric: {:e}", info.asymmetry);
            assert!(info.cond_lower_bound.is_finite() && info.cond_lower_bound >= 1.0);
            factors.push(sys.factor_data().to_vec());
            // Solve: Q f = b to round-off, with Q applied through the operators.
            let b: Vec<f64> = (0..n).map(|i| (0.37 * i as f64).cos()).collect();
            let mut f = vec![0.0; n];
            sys.solve_forces(&b, &mut f);
            let qf = apply_q(&e, &op, &f);
            let res = qf
                .iter()
                .zip(&b)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            println!(
                "{kernel:?} batch {batch}: asymmetry {:e}, residual |Q f - b| {res:e}",
                info.asymmetry
            );
            assert!(res < 1e-9, "{kernel:?} batch {batch}: residual {res:e}");
            // S = L L^T is SPD: x^T S x > 0 and S W f = Q f.
            let w = e.weights();
            let g: Vec<f64> = (0..n).map(|r| w[r % e.n_points()] * f[r]).collect();
            let mut sg = vec![0.0; n];
            sys.apply_s(&g, &mut sg);
            assert!(sg.iter().zip(&b).all(|(a, b)| (a - b).abs() < 1e-9));
            assert!(g.iter().zip(&sg).map(|(a, b)| a * b).sum::<f64>() > 0.0);
        }
        // The batch size does not change the factor beyond round-off.
        for other in &factors[1..] {
            let d = factors[0]
                .iter()
                .zip(other)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            let scale = factors[0].iter().map(|a| a.abs()).fold(0.0, f64::max);
            assert!(d <= 1e-12 * scale, "factor depends on the batch: {d:e}");
        }
    }
}

#[test]
fn q_is_symmetric_in_the_weighted_inner_product() {
    // Q W^-1 = E C K^-1 C^T E^T: <Q f, g>_W-dual symmetric, i.e. (W f)^T ... checked as
    // a^T Q W^-1 b = b^T Q W^-1 a through the operators.
    let h = 0.25;
    let grid = grid_for_plate(h);
    let body = Body::flat_plate(&PlateParams::default(), h).unwrap();
    let e = Interpolation::new(&grid, &body, Kernel::Roma3).unwrap();
    let op = DenseOp::new(&e, 400, 11);
    let (n, np) = (e.n_dof(), e.n_points());
    let mut rng = Rng(5);
    let a: Vec<f64> = (0..n).map(|_| rng.next()).collect();
    let b: Vec<f64> = (0..n).map(|_| rng.next()).collect();
    let winv = |v: &[f64]| {
        (0..n)
            .map(|r| v[r] / e.weights()[r % np])
            .collect::<Vec<_>>()
    };
    let qa = apply_q(&e, &op, &winv(&a));
    let qb = apply_q(&e, &op, &winv(&b));
    let ab: f64 = b.iter().zip(&qa).map(|(x, y)| x * y).sum();
    let ba: f64 = a.iter().zip(&qb).map(|(x, y)| x * y).sum();
    assert!(
        (ab - ba).abs() < 1e-12 * ab.abs().max(ba.abs()),
        "{ab} vs {ba}"
    );
    let aa: f64 = a.iter().zip(&qa).map(|(x, y)| x * y).sum();
    assert!(aa > 0.0);
}

#[test]
fn factor_round_trips_through_flat_data() {
    let h = 0.25;
    let grid = grid_for_plate(h);
    let body = Body::flat_plate(&PlateParams::default(), h).unwrap();
    let kernel = Kernel::Roma3;
    let e = Interpolation::new(&grid, &body, kernel).unwrap();
    let op = DenseOp::new(&e, 300, 3);
    let sys = IbSystem::build(&grid, &body, kernel, &op).unwrap();
    let data = sys.factor_data().to_vec();
    let n = sys.n_dof();
    assert_eq!(data.len(), 2 + n * (n + 1) / 2);
    let key = sys.key();
    assert_eq!(key, IbKey::new(&grid, &body, kernel, op.fingerprint()));
    let back =
        IbSystem::from_factor(&grid, &body, kernel, op.fingerprint(), &key, data.clone()).unwrap();
    let b: Vec<f64> = (0..n).map(|i| 1.0 + (i % 7) as f64).collect();
    let (mut f1, mut f2) = (vec![0.0; n], vec![0.0; n]);
    sys.solve_forces(&b, &mut f1);
    back.solve_forces(&b, &mut f2);
    assert_eq!(f1, f2);
    // Another operator, body or kernel: a different key.
    assert!(matches!(
        IbSystem::from_factor(&grid, &body, kernel, 0x1234, &key, data.clone()),
        Err(IbError::KeyMismatch { .. })
    ));
    let other = Body::flat_plate(&PlateParams::with_alpha_deg(30.0), h).unwrap();
    assert_ne!(
        IbKey::new(&grid, &other, kernel, 1),
        IbKey::new(&grid, &body, kernel, 1)
    );
    assert_ne!(
        IbKey::new(&grid, &body, Kernel::Peskin4, 1),
        IbKey::new(&grid, &body, kernel, 1)
    );
    assert_ne!(key.to_hex(), IbKey::new(&grid, &body, kernel, 1).to_hex());
    assert!(key
        .to_hex()
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '-'));
    // Malformed data.
    assert!(matches!(
        IbSystem::from_factor(
            &grid,
            &body,
            kernel,
            op.fingerprint(),
            &key,
            data[..data.len() - 1].to_vec()
        ),
        Err(IbError::BadFactorData(_))
    ));
    let mut bad = data.clone();
    bad[2] = f64::NAN;
    assert!(matches!(
        IbSystem::from_factor(&grid, &body, kernel, op.fingerprint(), &key, bad),
        Err(IbError::BadFactorData(_))
    ));
}

#[test]
fn rank_deficient_system_is_a_typed_error() {
    // A "curl" with fewer edges than Lagrangian unknowns cannot give an SPD system.
    let h = 0.25;
    let grid = grid_for_plate(h);
    let body = Body::flat_plate(&PlateParams::default(), h).unwrap();
    let e = Interpolation::new(&grid, &body, Kernel::Roma3).unwrap();
    let op = DenseOp::new(&e, 20, 9);
    match IbSystem::build(&grid, &body, Kernel::Roma3, &op) {
        Err(IbError::NotPositiveDefinite { .. }) => {}
        Err(other) => panic!("unexpected error {other}"),
        Ok(_) => panic!("a rank-20 system of size 135 was factorised"),
    }
}

#[test]
fn factor_reproduces_s_and_s_is_positive_definite() {
    // S = E C K^-1 C^T E^T column by column through the operators (Q W^-1), against the
    // stored factor L L^T, and its spectrum.
    let h = 0.25;
    let grid = grid_for_plate(h);
    let body = Body::flat_plate(&PlateParams::default(), h).unwrap();
    for kernel in kernels() {
        let e = Interpolation::new(&grid, &body, kernel).unwrap();
        let (n, np) = (e.n_dof(), e.n_points());
        let op = DenseOp::new(&e, 300, 3);
        let mut s = Mat::<f64>::zeros(n, n);
        for j in 0..n {
            let mut v = vec![0.0; n];
            v[j] = 1.0 / e.weights()[j % np];
            let col = apply_q(&e, &op, &v);
            for i in 0..n {
                s[(i, j)] = col[i];
            }
        }
        let ev = s.self_adjoint_eigenvalues(Side::Lower).unwrap();
        assert!(
            ev[0] > 1e-6 * ev[n - 1],
            "{kernel:?}: eigenvalues {:e} .. {:e}",
            ev[0],
            ev[n - 1]
        );
        let sys = IbSystem::build_with(
            &grid,
            &body,
            kernel,
            &op,
            &IbParams {
                max_batch: 16,
                ..Default::default()
            },
        )
        .unwrap();
        let scale = (0..n).map(|i| s[(i, i)]).fold(0.0, f64::max);
        let mut worst = 0.0f64;
        for j in 0..n {
            let mut ej = vec![0.0; n];
            ej[j] = 1.0;
            let mut col = vec![0.0; n];
            sys.apply_s(&ej, &mut col);
            for i in 0..n {
                worst = worst.max((col[i] - s[(i, j)]).abs());
            }
        }
        println!(
            "{kernel:?}: eigenvalues of S {:e} .. {:e}, |L L^T - S| / max S_ii = {:e}",
            ev[0],
            ev[n - 1],
            worst / scale
        );
        assert!(
            worst < 1e-13 * scale,
            "{kernel:?}: |L L^T - S| = {worst:e} (scale {scale:e})"
        );
        assert!(sys.info().cond_lower_bound <= ev[n - 1] / ev[0] * (1.0 + 1e-9));
    }
}

#[test]
fn operator_on_a_face_subset_gives_the_same_factor() {
    let h = 0.25;
    let grid = grid_for_plate(h);
    let body = Body::flat_plate(&PlateParams::default(), h).unwrap();
    let e = Interpolation::new(&grid, &body, Kernel::Peskin4).unwrap();
    let full = DenseOp::new(&e, 320, 21);
    let sub = DenseOp::new(&e, 320, 21).on_support(&e);
    assert!(sub.n_faces() < full.n_faces() / 10);
    let a = IbSystem::build(&grid, &body, Kernel::Peskin4, &full)
        .unwrap()
        .factor_data()
        .to_vec();
    let b = IbSystem::build(&grid, &body, Kernel::Peskin4, &sub)
        .unwrap()
        .factor_data()
        .to_vec();
    let d = a
        .iter()
        .zip(b.iter())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max);
    let scale = a.iter().map(|x| x.abs()).fold(0.0, f64::max);
    assert!(d <= 1e-13 * scale, "{d:e}");
    // An operator lacking some stencil faces is rejected.
    let mut short = DenseOp::new(&e, 320, 21).on_support(&e);
    short.subset.as_mut().unwrap().pop();
    short.nf -= 1;
    for col in &mut short.cols {
        col.retain(|&(f, _)| f < short.nf);
    }
    assert!(matches!(
        IbSystem::build(&grid, &body, Kernel::Peskin4, &short),
        Err(IbError::DimensionMismatch { .. })
    ));
}

#[test]
fn required_uniform_box_holds_every_stencil() {
    let h = 0.1;
    for kernel in kernels() {
        for alpha in [0.0, 10.0, 25.0, 30.0, 45.0] {
            for plate in [
                PlateParams::with_alpha_deg(alpha),
                PlateParams::with_alpha_deg(alpha).centred(),
            ] {
                let body = Body::flat_plate(&plate, h).unwrap();
                let (lo, hi) = required_uniform_box(&body, kernel);
                let axis = |d: usize, shrink_lo: f64| {
                    Axis::stretched(&AxisParams {
                        lo: lo[d] - 2.0,
                        hi: hi[d] + 2.0,
                        box_lo: lo[d] + shrink_lo,
                        box_hi: hi[d],
                        h,
                        ratio: 1.3,
                        max_width: 0.5,
                    })
                };
                let grid = Grid::new([axis(0, 0.0), axis(1, 0.0), axis(2, 0.0)]);
                let e = Interpolation::new(&grid, &body, kernel);
                assert!(e.is_ok(), "{kernel:?} alpha {alpha}: {:?}", e.err());
                // Half a cell short of the reach below the lowest points: rejected.
                let short = (kernel.reach() as f64 + 0.5) * h;
                let grid = Grid::new([axis(0, 0.0), axis(1, short), axis(2, 0.0)]);
                assert!(
                    matches!(
                        Interpolation::new(&grid, &body, kernel),
                        Err(IbError::SupportOutsideUniformBox { axis: 1, .. })
                    ),
                    "{kernel:?} alpha {alpha}: a box short in y was accepted"
                );
            }
        }
    }
}
