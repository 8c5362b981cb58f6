//! The machine's own limits, measured in the running process, and the cost model of a
//! time step, so that a speed can be stated as a fraction of what this machine allows.
//!
//! * [`dgemm_rate`]: a dense product `C = A B` of order `n` with faer on all threads of
//!   the current rayon pool (the kernels the solver's transforms use), best of a few.
//! * [`copy_rate`]: a streaming copy of two arrays much larger than the caches, split
//!   over the pool's threads; bytes read plus bytes written per second.
//! * [`StepCost`]: the flops of the dense transforms of a step's elliptic solves and
//!   the bytes its other phases must move at least (every array pass counted once at
//!   memory speed); `roofline_s = flops / dgemm + bytes / copy` is then a lower bound
//!   of the step's time on this machine.

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use rayon::prelude::*;
use std::time::Instant;

/// Flops per second of an order-`n` double-precision product on all threads of the
/// current pool (best of `reps` after one warm-up).
pub fn dgemm_rate(n: usize, reps: usize) -> f64 {
    let a = Mat::<f64>::from_fn(n, n, |i, j| ((i * 7 + j * 13) % 17) as f64 * 0.01);
    let b = Mat::<f64>::from_fn(n, n, |i, j| ((i * 5 + j * 3) % 11) as f64 * 0.02);
    let mut c = Mat::<f64>::zeros(n, n);
    let par = Par::rayon(0);
    matmul(c.as_mut(), Accum::Replace, a.as_ref(), b.as_ref(), 1.0, par);
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        matmul(c.as_mut(), Accum::Replace, a.as_ref(), b.as_ref(), 1.0, par);
        best = best.min(t.elapsed().as_secs_f64());
    }
    std::hint::black_box(&c);
    2.0 * (n as f64).powi(3) / best
}

/// Bytes per second (read + written) of copying `mb` MiB between two arrays, split over
/// the pool's threads (best of `reps` after one warm-up pass that also maps the pages).
pub fn copy_rate(mb: usize, reps: usize) -> f64 {
    let n = (mb << 20) / 8;
    let src: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let mut dst = vec![0.0f64; n];
    let chunk = n.div_ceil(4 * rayon::current_num_threads()).max(1 << 16);
    let pass = |dst: &mut [f64]| {
        dst.par_chunks_mut(chunk)
            .zip(src.par_chunks(chunk))
            .for_each(|(d, s)| d.copy_from_slice(s));
    };
    pass(&mut dst);
    let mut best = f64::INFINITY;
    for _ in 0..reps.max(1) {
        let t = Instant::now();
        pass(&mut dst);
        best = best.min(t.elapsed().as_secs_f64());
    }
    std::hint::black_box(&dst);
    16.0 * n as f64 / best
}

/// The model cost of one time step (see the module documentation).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepCost {
    /// Flops of the dense x and y transforms of the step's `K^-1` solves.
    pub transform_flops: f64,
    /// Bytes the other phases move at least: the explicit terms and right-hand side,
    /// the z-line solves, and the force-system solve.
    pub stream_bytes: f64,
}

impl StepCost {
    /// `transform_flops / dgemm + stream_bytes / copy`, seconds.
    pub fn roofline_s(&self, dgemm: f64, copy: f64) -> f64 {
        self.transform_flops / dgemm + self.stream_bytes / copy
    }
    /// `transform_flops / dgemm`, seconds: the transforms alone at the DGEMM rate.
    pub fn compute_s(&self, dgemm: f64) -> f64 {
        self.transform_flops / dgemm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn probes_measure_positive_finite_rates() {
        let g = dgemm_rate(64, 2);
        let c = copy_rate(8, 2);
        assert!(g.is_finite() && g > 1e6, "dgemm {g}");
        assert!(c.is_finite() && c > 1e6, "copy {c}");
        let s = StepCost {
            transform_flops: 2e9,
            stream_bytes: 1e9,
        };
        assert_eq!(s.roofline_s(1e9, 1e9), 3.0);
        assert_eq!(s.compute_s(2e9), 1.0);
    }
}
