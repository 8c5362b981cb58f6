//! Regularised delta functions of the immersed-boundary method.
//!
//! A 1-D kernel `phi(r)` is a function of the distance in grid spacings,
//! `r = (x - X) / h`. The 3-D discrete delta is the tensor product
//!
//! ```text
//! delta_h(x - X) = prod_d phi((x_d - X_d) / h_d) / (h_0 h_1 h_2),
//! ```
//!
//! so that on a uniform lattice `sum_x delta_h(x - X) h_0 h_1 h_2 = 1` for any `X`.
//!
//! * [`Kernel::Roma3`]: Roma, Peskin & Berger, J. Comput. Phys. 153 (1999) 509, eq. (22):
//!   support `|r| < 1.5`; for every shift `s`, `sum_j phi(s - j) = 1`,
//!   `sum_j (s - j) phi(s - j) = 0` and `sum_j phi(s - j)^2 = 1/2`.
//! * [`Kernel::Peskin4`]: Peskin, Acta Numerica 11 (2002) 479, eq. (6.27):
//!   support `|r| < 2`; `sum_j phi(s - j) = 1`, `sum_j (s - j) phi(s - j) = 0`,
//!   the even and odd sums are `1/2` each, and `sum_j phi(s - j)^2 = 3/8`.
//!
//! Neither kernel has a vanishing second moment: `sum_j (s - j)^2 phi(s - j)` depends
//! on `s`, so interpolation is exact for linear fields only.

/// A regularised 1-D delta kernel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// Roma et al. (1999) three-point kernel (the default).
    #[default]
    Roma3,
    /// Peskin (2002) four-point kernel.
    Peskin4,
}

impl Kernel {
    /// `phi(r)`, with `r` in grid spacings. Zero outside the support.
    #[inline]
    pub fn phi(self, r: f64) -> f64 {
        let a = r.abs();
        match self {
            Kernel::Roma3 => {
                if a <= 0.5 {
                    (1.0 + (1.0 - 3.0 * a * a).sqrt()) / 3.0
                } else if a < 1.5 {
                    let b = 1.0 - a;
                    (5.0 - 3.0 * a - (1.0 - 3.0 * b * b).max(0.0).sqrt()) / 6.0
                } else {
                    0.0
                }
            }
            Kernel::Peskin4 => {
                if a <= 1.0 {
                    (3.0 - 2.0 * a + (1.0 + 4.0 * a - 4.0 * a * a).sqrt()) / 8.0
                } else if a < 2.0 {
                    (5.0 - 2.0 * a - (-7.0 + 12.0 * a - 4.0 * a * a).max(0.0).sqrt()) / 8.0
                } else {
                    0.0
                }
            }
        }
    }

    /// Half-width of the support in grid spacings: `phi(r) = 0` for `|r| >= support()`.
    #[inline]
    pub fn support(self) -> f64 {
        match self {
            Kernel::Roma3 => 1.5,
            Kernel::Peskin4 => 2.0,
        }
    }

    /// Cells on each side of the cell holding a point that its stencil reaches, on a
    /// staggered lattice (nodes and cell centres): `ceil(support - 1/2)`, 1 for
    /// [`Kernel::Roma3`] and 2 for [`Kernel::Peskin4`].
    #[inline]
    pub fn reach(self) -> usize {
        match self {
            Kernel::Roma3 => 1,
            Kernel::Peskin4 => 2,
        }
    }

    /// Number of lattice points a 1-D stencil can touch (`3` or `4`).
    #[inline]
    pub fn width(self) -> usize {
        match self {
            Kernel::Roma3 => 3,
            Kernel::Peskin4 => 4,
        }
    }

    /// Dimensionless 3-D weight `prod_d phi(r_d / h_d)` for offset `r = x - X`.
    #[inline]
    pub fn weight3(self, r: [f64; 3], h: [f64; 3]) -> f64 {
        self.phi(r[0] / h[0]) * self.phi(r[1] / h[1]) * self.phi(r[2] / h[2])
    }

    /// The 3-D discrete delta `delta_h(r) = weight3(r, h) / (h_0 h_1 h_2)` (units 1/volume).
    #[inline]
    pub fn delta3(self, r: [f64; 3], h: [f64; 3]) -> f64 {
        self.weight3(r, h) / (h[0] * h[1] * h[2])
    }

    /// A stable small integer naming the kernel (used in cache keys).
    pub fn id(self) -> u64 {
        match self {
            Kernel::Roma3 => 1,
            Kernel::Peskin4 => 2,
        }
    }

    /// Human-readable name.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Roma3 => "roma3",
            Kernel::Peskin4 => "peskin4",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Sums `sum_j g(s - j) phi(s - j)` over all lattice points `j` in the support.
    fn lattice_sum(k: Kernel, s: f64, g: impl Fn(f64) -> f64) -> f64 {
        (-4..=4)
            .map(|j| s - j as f64)
            .map(|r| g(r) * k.phi(r))
            .sum()
    }

    #[test]
    fn kernels_are_continuous_at_breakpoints() {
        for k in [Kernel::Roma3, Kernel::Peskin4] {
            for &b in match k {
                Kernel::Roma3 => &[0.5, 1.5][..],
                Kernel::Peskin4 => &[1.0, 2.0][..],
            } {
                let e = 1e-12;
                assert!((k.phi(b - e) - k.phi(b + e)).abs() < 1e-5, "{k:?} at {b}");
            }
            assert_eq!(k.phi(k.support()), 0.0);
            assert_eq!(k.phi(-k.support() - 1e-9), 0.0);
        }
    }

    #[test]
    fn moment_conditions_hold_for_every_shift() {
        for k in [Kernel::Roma3, Kernel::Peskin4] {
            for i in 0..=1000 {
                let s = i as f64 / 1000.0;
                let m0 = lattice_sum(k, s, |_| 1.0);
                let m1 = lattice_sum(k, s, |r| r);
                assert!((m0 - 1.0).abs() < 1e-14, "{k:?} m0 {m0} at {s}");
                assert!(m1.abs() < 1e-14, "{k:?} m1 {m1} at {s}");
                let sq: f64 = (-4..=4).map(|j| k.phi(s - j as f64).powi(2)).sum();
                let want = if k == Kernel::Roma3 { 0.5 } else { 0.375 };
                assert!((sq - want).abs() < 1e-14, "{k:?} sum phi^2 {sq} at {s}");
            }
        }
    }

    #[test]
    fn reach_bounds_the_stencil_on_a_staggered_lattice() {
        // A point at s in [0, 1) (in cells from the node starting its cell) touches nodes k
        // and centres j + 1/2 only within the cells -reach ..= reach.
        for k in [Kernel::Roma3, Kernel::Peskin4] {
            let r = k.reach() as i64;
            let mut widest = 0;
            for i in 0..1000 {
                let s = i as f64 / 1000.0;
                for j in -5i64..=5 {
                    if k.phi(s - (j as f64 + 0.5)) != 0.0 {
                        assert!((-r..=r).contains(&j), "{k:?}: centre {j} at s = {s}");
                        widest = widest.max(j.abs());
                    }
                    if k.phi(s - j as f64) != 0.0 {
                        assert!((-r..=r + 1).contains(&j), "{k:?}: node {j} at s = {s}");
                    }
                }
            }
            assert_eq!(widest, r, "{k:?}: reach is not tight");
        }
    }
}
