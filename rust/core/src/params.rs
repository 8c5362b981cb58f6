//! Parameters of the fluid solver and the grid presets, with validation.

#![allow(clippy::needless_range_loop, clippy::too_many_arguments)]

use crate::error::{require, SolverError};
use crate::grid::{Axis, AxisParams, Grid};
use crate::scheme::SchemeKind;

/// The motion of the plate and, in the plate's frame, of the far field (METHOD.md
/// section 1): the plate glides at speed `U` and oscillates along its span,
/// `z_c(t) = A sin 2kt`, so the far field moves with `u_inf(t) = (U, 0, -w_p(t))`,
/// `w_p(t) = 2 A k cos(2 k t)`. The one description of the motion law: the stepper's
/// far field, the time step's largest speed and the power term all read it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Motion {
    /// Forward speed `U`.
    pub speed: f64,
    /// Spanwise amplitude `A` (chords).
    pub amplitude: f64,
    /// Reduced frequency `k`.
    pub k: f64,
}

impl Default for Motion {
    /// A plate gliding at unit speed without oscillating.
    fn default() -> Self {
        Motion {
            speed: 1.0,
            amplitude: 0.0,
            k: 0.0,
        }
    }
}

impl Motion {
    /// Unit forward speed, amplitude `A` and reduced frequency `k`.
    pub fn new(amplitude: f64, k: f64) -> Motion {
        Motion {
            amplitude,
            k,
            ..Default::default()
        }
    }
    /// The plate's spanwise displacement `z_c(t) = A sin(2 k t)`.
    pub fn displacement(&self, t: f64) -> f64 {
        self.amplitude * (2.0 * self.k * t).sin()
    }
    /// The plate's spanwise velocity `w_p(t) = 2 A k cos(2 k t)`.
    pub fn plate_velocity(&self, t: f64) -> f64 {
        2.0 * self.amplitude * self.k * (2.0 * self.k * t).cos()
    }
    /// `u_inf(t)`.
    pub fn velocity(&self, t: f64) -> [f64; 3] {
        [self.speed, 0.0, -self.plate_velocity(t)]
    }
    /// Largest `|u_inf(t)|` over time.
    pub fn max_speed(&self) -> f64 {
        self.speed.hypot(2.0 * self.amplitude * self.k)
    }
    /// The period `pi / k`, or `None` for a stationary plate (`A = 0` or `k = 0`).
    pub fn period(&self) -> Option<f64> {
        if self.amplitude == 0.0 || self.k == 0.0 {
            None
        } else {
            Some(std::f64::consts::PI / self.k)
        }
    }
    /// Weight of `C_S` in the power integrand: `2 A k (-cos 2kt)`, minus the plate's
    /// spanwise velocity.
    pub fn power_weight(&self, t: f64) -> f64 {
        -self.plate_velocity(t)
    }
}

/// A fringe region before the outflow face: the explicit forcing
/// `-lambda(x) (u - u_inf)` relaxes the wake to the free stream, with
/// `lambda(x) = strength * S((x - start) / (full - start))` rising smoothly
/// (`S` the C-infinity step) from 0 at `start` to `strength` at `full` and beyond.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FringeParams {
    pub start: f64,
    pub full: f64,
    /// Relaxation rate (1 / time).
    pub strength: f64,
}

impl FringeParams {
    /// `lambda(x)`.
    pub fn rate(&self, x: f64) -> f64 {
        let r = (x - self.start) / (self.full - self.start);
        self.strength * smooth_step(r)
    }
}

/// The C-infinity step: 0 for `x <= 0`, 1 for `x >= 1`.
pub fn smooth_step(x: f64) -> f64 {
    if x <= 0.0 {
        0.0
    } else if x >= 1.0 {
        1.0
    } else {
        1.0 / (1.0 + (1.0 / (x - 1.0) + 1.0 / x).exp())
    }
}

/// Parameters of the stream-function Navier-Stokes stepper.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FluidParams {
    /// Kinematic viscosity `nu = U c / Re`.
    pub nu: f64,
    /// Time step.
    pub dt: f64,
    /// The plate's motion, hence the far field `u_inf(t)`.
    pub motion: Motion,
    pub fringe: Option<FringeParams>,
    pub scheme: SchemeKind,
    /// A step whose CFL number exceeds this stops the run.
    pub cfl_max: f64,
    /// Check the fields for NaN / inf every step.
    pub check_finite: bool,
}

impl Default for FluidParams {
    fn default() -> Self {
        FluidParams {
            nu: 1.0 / 300.0,
            dt: 0.01,
            motion: Motion::default(),
            fringe: None,
            scheme: SchemeKind::Ab2Cn,
            cfl_max: 1.0,
            check_finite: true,
        }
    }
}

impl FluidParams {
    /// Rejects parameters the solver cannot run with.
    pub fn validate(&self) -> Result<(), SolverError> {
        require(
            self.dt > 0.0 && self.dt.is_finite(),
            "dt",
            self.dt,
            "must be positive and finite",
        )?;
        require(
            self.nu > 0.0 && self.nu.is_finite(),
            "nu",
            self.nu,
            "must be positive and finite",
        )?;
        require(
            self.cfl_max > 0.0,
            "cfl_max",
            self.cfl_max,
            "must be positive",
        )?;
        let fs = self.motion;
        require(
            fs.speed.is_finite(),
            "motion.speed",
            fs.speed,
            "must be finite",
        )?;
        require(
            fs.amplitude >= 0.0 && fs.amplitude.is_finite(),
            "motion.amplitude",
            fs.amplitude,
            "must be >= 0",
        )?;
        require(
            fs.k >= 0.0 && fs.k.is_finite(),
            "motion.k",
            fs.k,
            "must be >= 0",
        )?;
        if let Some(f) = self.fringe {
            require(
                f.full > f.start,
                "fringe.full",
                f.full,
                "must exceed fringe.start",
            )?;
            require(
                f.strength >= 0.0,
                "fringe.strength",
                f.strength,
                "must be >= 0",
            )?;
            // The explicit fringe term is stable under AB2 for lambda dt < 1; keep a margin.
            require(
                f.strength * self.dt <= 0.5,
                "fringe.strength * dt",
                f.strength * self.dt,
                "must be <= 0.5 (explicit fringe)",
            )?;
        }
        Ok(())
    }
}

/// The CFL-limited time step `dt = cfl * h_min / u_max`, with `u_max` the largest
/// velocity expected anywhere (for a plate, a multiple of the largest free-stream speed
/// of the design space).
pub fn cfl_dt(grid: &Grid, u_max: f64, cfl: f64) -> f64 {
    let hmin = grid
        .axes
        .iter()
        .flat_map(|a| a.widths())
        .fold(f64::INFINITY, f64::min);
    cfl * hmin / u_max
}

/// One time step for a whole design space (so that the immersed-boundary matrix,
/// which depends on `dt`, is shared by every evaluation on a grid):
/// `dt = cfl * h_min / (overspeed * max |u_inf|)` with `max |u_inf| =
/// sqrt(U^2 + (2 A_max k_max)^2)` and `overspeed` the largest local speed over the
/// free-stream speed expected near the body (about 1.5 for a plate at these angles).
pub fn design_space_dt(
    grid: &Grid,
    speed: f64,
    a_max: f64,
    k_max: f64,
    overspeed: f64,
    cfl: f64,
) -> f64 {
    let fs = Motion {
        speed,
        amplitude: a_max,
        k: k_max,
    };
    cfl_dt(grid, overspeed * fs.max_speed(), cfl)
}

/// Resolution presets of the plate runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Resolution {
    /// h = 0.08
    Quick,
    /// h = 0.04
    Standard,
    /// h = 0.02
    Fine,
}

impl Resolution {
    /// Every preset, coarsest first.
    pub const ALL: [Resolution; 3] = [Resolution::Quick, Resolution::Standard, Resolution::Fine];

    /// Uniform spacing near the plate.
    pub fn h(&self) -> f64 {
        match self {
            Resolution::Quick => 0.08,
            Resolution::Standard => 0.04,
            Resolution::Fine => 0.02,
        }
    }
    /// The preset's name: `quick`, `standard` or `fine`.
    pub fn name(&self) -> &'static str {
        match self {
            Resolution::Quick => "quick",
            Resolution::Standard => "standard",
            Resolution::Fine => "fine",
        }
    }
    /// The preset of that name.
    pub fn from_name(name: &str) -> Option<Resolution> {
        Resolution::ALL.into_iter().find(|r| r.name() == name)
    }
}

/// The computational domain: far-field bounds, the uniform box around the plate and
/// the stretching outside it (axes x streamwise, y normal, z span).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DomainParams {
    pub far_lo: [f64; 3],
    pub far_hi: [f64; 3],
    pub box_lo: [f64; 3],
    pub box_hi: [f64; 3],
    pub h: f64,
    /// Geometric growth ratio outside the box.
    pub ratio: f64,
    /// Largest cell width.
    pub max_width: f64,
}

impl DomainParams {
    /// The far field of the published AR = 2 runs, about `[-4, 6] x [-5, 5] x [-5, 5]`,
    /// and a uniform box `[-0.3, 1.3] x [-0.76, 0.28] x [-1.28, 1.28]`: it holds the
    /// study's plate (leading edge at the origin, chord 1 along `(cos a, -sin a, 0)`,
    /// span 2 centred on z = 0) at angles up to 30 deg with three cells of delta
    /// support margin at every preset resolution, and the near wake. Growth 1.12
    /// outside the box. At `Standard` this is 86 x 73 x 108 = 0.68 M cells.
    pub fn preset(res: Resolution) -> DomainParams {
        let h = res.h();
        DomainParams {
            far_lo: [-4.0, -5.0, -5.0],
            far_hi: [6.0, 5.0, 5.0],
            box_lo: [-0.3, -0.76, -1.28],
            box_hi: [1.3, 0.28, 1.28],
            h,
            ratio: 1.12,
            max_width: 0.5,
        }
    }

    pub fn validate(&self) -> Result<(), SolverError> {
        require(self.h > 0.0, "h", self.h, "must be positive")?;
        require(
            self.ratio >= 1.0 && self.ratio < 2.0,
            "ratio",
            self.ratio,
            "must be in [1, 2)",
        )?;
        require(
            self.max_width >= self.h,
            "max_width",
            self.max_width,
            "must be >= h",
        )?;
        for d in 0..3 {
            require(
                self.far_lo[d] <= self.box_lo[d]
                    && self.box_lo[d] < self.box_hi[d]
                    && self.box_hi[d] <= self.far_hi[d],
                "box",
                self.box_lo[d],
                "need far_lo <= box_lo < box_hi <= far_hi on every axis",
            )?;
        }
        Ok(())
    }

    /// The outflow fringe: rising over the chord before the last half chord of the
    /// domain (`[x_max - 1.5, x_max - 0.5]`), rate 2 (the wake is relaxed by `e^-2`
    /// per unit time; stable for `dt <= 0.25`).
    pub fn default_fringe(&self) -> FringeParams {
        let x = self.far_hi[0];
        FringeParams {
            start: x - 1.5,
            full: x - 0.5,
            strength: 2.0,
        }
    }

    /// The stretched grid.
    pub fn grid(&self) -> Result<Grid, SolverError> {
        self.validate()?;
        let axes = std::array::from_fn(|d| {
            Axis::stretched(&AxisParams {
                lo: self.far_lo[d],
                hi: self.far_hi[d],
                box_lo: self.box_lo[d],
                box_hi: self.box_hi[d],
                h: self.h,
                ratio: self.ratio,
                max_width: self.max_width,
            })
        });
        Ok(Grid::new(axes))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn free_stream_follows_the_plate_frame() {
        let fs = Motion {
            speed: 1.0,
            amplitude: 1.0,
            k: 0.49,
        };
        let w = 2.0 * 1.0 * 0.49;
        assert_eq!(fs.velocity(0.0), [1.0, 0.0, -w]);
        let t = std::f64::consts::PI / (2.0 * 0.49) / 2.0; // quarter period: cos = 0
        assert!(fs.velocity(t)[2].abs() < 1e-15);
        assert!((fs.max_speed() - (1.0f64 + w * w).sqrt()).abs() < 1e-15);
    }

    #[test]
    fn fringe_rate_rises_smoothly() {
        let f = FringeParams {
            start: 1.0,
            full: 2.0,
            strength: 3.0,
        };
        assert_eq!(f.rate(0.5), 0.0);
        assert_eq!(f.rate(2.5), 3.0);
        assert!((f.rate(1.5) - 1.5).abs() < 1e-12);
        let mut last = 0.0;
        for i in 0..=100 {
            let r = f.rate(1.0 + i as f64 / 100.0);
            assert!(r >= last);
            last = r;
        }
    }

    #[test]
    fn presets_build_the_documented_grids() {
        let dom = DomainParams::preset(Resolution::Standard);
        let g = dom.grid().unwrap();
        assert_eq!(g.cells(), [86, 73, 108]);
        for d in 0..3 {
            let a = &g.axes[d];
            assert!(a.nodes[0] <= dom.far_lo[d] && *a.nodes.last().unwrap() >= dom.far_hi[d]);
            let i0 = a
                .nodes
                .iter()
                .position(|&x| (x - dom.box_lo[d]).abs() < 1e-12)
                .unwrap();
            let mut i = i0;
            while a.nodes[i + 1] <= dom.box_hi[d] + 1e-12 {
                assert!((a.width(i) - 0.04).abs() < 1e-12);
                i += 1;
            }
        }
        let p = FluidParams {
            dt: 0.01,
            fringe: Some(dom.default_fringe()),
            ..Default::default()
        };
        p.validate().unwrap();
        // A = k = 1 with U = 1, overspeed 1.5, CFL 0.5: dt = 0.5 h / (1.5 sqrt 5).
        let dt = design_space_dt(&g, 1.0, 1.0, 1.0, 1.5, 0.5);
        assert!((dt - 0.5 * 0.04 / (1.5 * 5f64.sqrt())).abs() < 1e-12);
        assert!(DomainParams { ratio: 0.9, ..dom }.grid().is_err());
    }
}
