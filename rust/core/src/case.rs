//! One evaluation of the study's objective: the AR = 2 plate oscillating along its span.
//!
//! A [`PlateCase`] is the whole description of a run (motion, flow, resolution, time
//! step rule, averaging rule); [`PlateRun`] assembles it (grid from the resolution
//! preset, body, time step, fringe, immersed boundary, stepper), advances it in chunks
//! and reduces the force history to the period means and the power factor.
//!
//! The time step is chosen from the largest far-field speed of the whole design space
//! (`design_amplitude_max`, `design_k_max`), not of the case alone, so that every
//! evaluation of a campaign shares one `dt` and hence one factorised force system.
//!
//! [`LIMITS`] is the case's specification: every parameter's default, the interval the
//! solver accepts, its unit and meaning. [`PlateCase::new`] takes its defaults from it
//! and [`PlateCase::validate`] its limits; the Python side reads the same table through
//! the binding (`spanbo._solver.case_spec()`), so a default or a limit is written once.

use std::fmt;
use std::sync::{Arc, Mutex};

use crate::body::{Body, BodyError, PlateParams};
use crate::delta::Kernel;
use crate::error::SolverError;
use crate::forces::{
    summarize, summarize_window, Averaging, ForceError, ForceRecord, ForceSummary, Reference,
};
use crate::grid::Grid;
use crate::ib::{
    operator_fingerprint, required_uniform_box, IbError, IbKey, IbSystem, ImmersedBoundary,
    ImmersedBoundaryParams,
};
use crate::operators::Operators;
use crate::params::{cfl_dt, design_space_dt, DomainParams, FluidParams, Motion, Resolution};
use crate::scheme::{Scheme, SchemeKind};
use crate::simulation::{stage_coefs, FluidState, Simulation, StepInfo};

/// One parameter of a plate case: its default and the values the solver accepts, the
/// interval `[min, max]` (`(min, max]` when `min_open`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limit {
    /// The parameter's name, as the binding and the Python side spell it.
    pub name: &'static str,
    /// `None`: no default (the design point `A`, `k`; `h` and `t_end`, which follow from
    /// the resolution and the averaging rule).
    pub default: Option<f64>,
    pub min: f64,
    pub max: f64,
    pub min_open: bool,
    /// Whole numbers only.
    pub integer: bool,
    pub unit: &'static str,
    pub doc: &'static str,
}

impl Limit {
    /// The default (for parameters that have one).
    pub fn default_value(&self) -> f64 {
        self.default
            .unwrap_or_else(|| panic!("{} has no default", self.name))
    }

    /// True when the solver accepts `v`.
    pub fn contains(&self, v: f64) -> bool {
        let above = if self.min_open {
            v > self.min
        } else {
            v >= self.min
        };
        above && v <= self.max && (!self.integer || v.fract() == 0.0)
    }

    /// The rule as a sentence: `must be in [0, 45] degrees`, `must be >= 0`.
    pub fn rule(&self) -> String {
        let unit = if self.unit.is_empty() {
            String::new()
        } else {
            format!(" {}", self.unit)
        };
        let open = if self.min_open { "(" } else { "[" };
        if self.max.is_infinite() {
            let op = if self.min_open { ">" } else { ">=" };
            format!("must be {op} {}{unit}", self.min)
        } else {
            format!("must be in {open}{}, {}]{unit}", self.min, self.max)
        }
    }

    /// `Ok` when the solver accepts `v`, else the error naming this parameter.
    pub fn check(&self, v: f64) -> Result<(), CaseError> {
        if self.contains(v) {
            Ok(())
        } else {
            Err(CaseError::BadCase {
                name: self.name,
                value: v,
                rule: self.rule(),
            })
        }
    }
}

const fn limit(
    name: &'static str,
    default: Option<f64>,
    min: f64,
    max: f64,
    unit: &'static str,
    doc: &'static str,
) -> Limit {
    Limit {
        name,
        default,
        min,
        max,
        min_open: false,
        integer: false,
        unit,
        doc,
    }
}

/// Spanwise amplitude: `z_c = A sin 2kt`.
pub const AMPLITUDE: Limit = limit(
    "A",
    None,
    0.0,
    4.0,
    "chords",
    "spanwise amplitude A, z_c = A sin 2kt",
);
/// Reduced frequency.
pub const K: Limit = limit("k", None, 0.0, 4.0, "", "reduced frequency k = pi f c / U");
/// The largest amplitude of the design space the time step covers.
pub const DESIGN_A_MAX: Limit = limit(
    "design_a_max",
    Some(1.0),
    0.0,
    4.0,
    "chords",
    "largest A of the design space the time step covers",
);
/// The largest reduced frequency of the design space the time step covers.
pub const DESIGN_K_MAX: Limit = limit(
    "design_k_max",
    Some(1.0),
    0.0,
    4.0,
    "",
    "largest k of the design space the time step covers",
);
/// Angle of attack.
pub const AOA: Limit = limit("aoa", Some(25.0), 0.0, 45.0, "degrees", "angle of attack");
/// Reynolds number `U c / nu`.
pub const RE: Limit = Limit {
    min_open: true,
    ..limit(
        "re",
        Some(300.0),
        0.0,
        5000.0,
        "",
        "Reynolds number U c / nu",
    )
};
/// The coarsest uniform spacing the plate accepts: ten cells per chord.
pub const H: Limit = Limit {
    min_open: true,
    ..limit(
        "h",
        None,
        0.0,
        0.1,
        "chords",
        "uniform grid spacing around the plate (default: the resolution preset's)",
    )
};
/// Start-up transient left out of the means.
pub const T_SKIP: Limit = limit(
    "t_skip",
    Some(10.0),
    0.0,
    f64::INFINITY,
    "time units",
    "start-up transient left out of the means",
);
/// Whole periods averaged over.
pub const PERIODS: Limit = Limit {
    integer: true,
    ..limit(
        "periods",
        Some(0.0),
        0.0,
        f64::INFINITY,
        "",
        "whole periods averaged over; 0 = two when they fit in the window, else one",
    )
};
/// The averaging window of a stationary plate, and the longest whole-period window.
pub const WINDOW: Limit = Limit {
    min_open: true,
    ..limit(
        "window",
        Some(30.0),
        0.0,
        f64::INFINITY,
        "time units",
        "averaging window of a stationary plate; periods longer than it are not whole-period averaged",
    )
};
/// The end time.
pub const T_END: Limit = Limit {
    min_open: true,
    ..limit(
        "t_end",
        None,
        0.0,
        f64::INFINITY,
        "time units",
        "end time (default: t_skip plus the averaging window); must exceed t_skip",
    )
};

/// The case's specification: every parameter a caller may set, with its default and
/// limits (the resolution presets are [`Resolution::ALL`], the default [`RESOLUTION`]).
pub const LIMITS: [Limit; 11] = [
    AMPLITUDE,
    K,
    AOA,
    RE,
    DESIGN_A_MAX,
    DESIGN_K_MAX,
    H,
    T_SKIP,
    PERIODS,
    WINDOW,
    T_END,
];

/// The default resolution preset.
pub const RESOLUTION: Resolution = Resolution::Quick;

/// A plate run.
#[derive(Clone, Debug, PartialEq)]
pub struct PlateCase {
    /// Spanwise amplitude `A` (chords) and reduced frequency `k`: `z_c = A sin 2kt`.
    pub amplitude: f64,
    pub k: f64,
    /// Angle of attack (degrees) and Reynolds number `U c / nu`.
    pub alpha_deg: f64,
    pub re: f64,
    /// Grid: the resolution preset's domain (its uniform box enlarged, if needed, to hold
    /// the plate and its delta support).
    pub domain: DomainParams,
    pub kernel: Kernel,
    pub scheme: SchemeKind,
    /// The design space the time step must cover (largest `A` and `k`).
    pub design_amplitude_max: f64,
    pub design_k_max: f64,
    /// CFL target of the time step, and the factor by which the flow near the plate may
    /// exceed the far-field speed.
    pub cfl: f64,
    pub overspeed: f64,
    /// The smallest reference speed of the time step: the impulsive start drives the
    /// flow round the plate's edges to about three times the free stream.
    pub speed_floor: f64,
    /// A step whose CFL number exceeds this stops the run.
    pub cfl_max: f64,
    /// Start-up transient skipped before averaging.
    pub t_skip: f64,
    /// Whole periods averaged over; 0 = the rule of [`PlateCase::periods`].
    pub periods: usize,
    /// Averaging window for a stationary plate (`A = 0` or `k = 0`), and for periods
    /// longer than it (then the window is not a whole period).
    pub window: f64,
    /// End time; `None` = `t_skip` plus the averaging window.
    pub t_end: Option<f64>,
}

impl PlateCase {
    /// The study's case (the defaults of [`LIMITS`]: Re = 300, 25 deg) at a resolution
    /// preset.
    pub fn new(amplitude: f64, k: f64, resolution: Resolution) -> PlateCase {
        PlateCase {
            amplitude,
            k,
            alpha_deg: AOA.default_value(),
            re: RE.default_value(),
            domain: DomainParams::preset(resolution),
            kernel: Kernel::default(),
            scheme: SchemeKind::Ab2Cn,
            design_amplitude_max: DESIGN_A_MAX.default_value(),
            design_k_max: DESIGN_K_MAX.default_value(),
            cfl: 0.5,
            overspeed: 1.5,
            speed_floor: 3.0,
            cfl_max: 1.0,
            t_skip: T_SKIP.default_value(),
            periods: PERIODS.default_value() as usize,
            window: WINDOW.default_value(),
            t_end: None,
        }
    }

    /// Sets the design space the time step covers to `[0, a_max] x [0, k_max]` (`None`:
    /// the default box), widened to hold this case's own `A` and `k`.
    pub fn cover_design(&mut self, a_max: Option<f64>, k_max: Option<f64>) {
        let a = a_max.unwrap_or(DESIGN_A_MAX.default_value());
        let k = k_max.unwrap_or(DESIGN_K_MAX.default_value());
        self.design_amplitude_max = a.max(self.amplitude);
        self.design_k_max = k.max(self.k);
    }

    /// The motion: unit forward speed, `z_c = A sin 2kt`.
    pub fn motion(&self) -> Motion {
        Motion::new(self.amplitude, self.k)
    }

    /// Rejects what the solver cannot run: a parameter outside its [`Limit`], or the
    /// design point outside the design space.
    pub fn validate(&self) -> Result<(), CaseError> {
        let bad = |name: &'static str, value: f64, rule: &str| {
            Err(CaseError::BadCase {
                name,
                value,
                rule: rule.to_string(),
            })
        };
        if !(self.amplitude >= AMPLITUDE.min && self.amplitude <= self.design_amplitude_max) {
            return bad("A", self.amplitude, "must be in [0, design_amplitude_max]");
        }
        if !(self.k >= K.min && self.k <= self.design_k_max) {
            return bad("k", self.k, "must be in [0, design_k_max]");
        }
        DESIGN_A_MAX.check(self.design_amplitude_max)?;
        DESIGN_K_MAX.check(self.design_k_max)?;
        AOA.check(self.alpha_deg)?;
        RE.check(self.re)?;
        if !H.contains(self.domain.h) {
            let rule = format!(
                "too coarse for the body: at most {} (ten cells per chord)",
                H.max
            );
            return bad("h", self.domain.h, &rule);
        }
        if !(self.cfl > 0.0 && self.cfl <= self.cfl_max) {
            return bad("cfl", self.cfl, "must be in (0, cfl_max]");
        }
        if !(1.0..).contains(&self.overspeed) {
            return bad("overspeed", self.overspeed, "must be >= 1");
        }
        T_SKIP.check(self.t_skip)?;
        WINDOW.check(self.window)?;
        PERIODS.check(self.periods as f64)?;
        if let Some(t) = self.t_end {
            T_END.check(t)?;
            if t.is_nan() || t <= self.t_skip {
                return bad("t_end", t, "must exceed t_skip");
            }
        }
        Ok(())
    }

    /// Number of whole periods averaged over: as configured, else two when two fit in
    /// the window (so the period-to-period change is reported), else one; zero when the
    /// plate is stationary or a period is longer than the window.
    pub fn periods(&self) -> usize {
        match self.motion().period() {
            None => 0,
            Some(t) if t > self.window => 0,
            Some(t) => {
                if self.periods > 0 {
                    self.periods
                } else if 2.0 * t <= self.window {
                    2
                } else {
                    1
                }
            }
        }
    }

    /// The averaging rule for [`summarize`].
    pub fn averaging(&self) -> Averaging {
        let n = self.periods();
        Averaging {
            t_skip: self.t_skip,
            n_periods: if n > 0 { Some(n) } else { None },
            fixed_window: if n > 0 { 0.0 } else { self.window },
        }
    }

    /// The end time: the transient and the averaging window.
    pub fn t_end(&self) -> f64 {
        if let Some(t) = self.t_end {
            return t;
        }
        let n = self.periods();
        let window = match self.motion().period() {
            Some(t) if n > 0 => n as f64 * t,
            _ => self.window,
        };
        self.t_skip + window
    }

    /// The plate.
    pub fn plate(&self) -> PlateParams {
        PlateParams::with_alpha_deg(self.alpha_deg)
    }

    /// The plate's Lagrangian points at the grid spacing.
    pub fn body(&self) -> Result<Body, CaseError> {
        Ok(Body::flat_plate(&self.plate(), self.domain.h)?)
    }

    /// The body's points at time `t` in the frame of the far field at rest along the
    /// span: the solver's points (in the plate's frame, where they never move) shifted
    /// along z by the displacement `z_c(t)`.
    pub fn body_at(&self, t: f64) -> Result<Body, CaseError> {
        let mut body = self.body()?;
        let dz = self.motion().displacement(t);
        for p in &mut body.points {
            p[2] += dz;
        }
        body.bounds.0[2] += dz;
        body.bounds.1[2] += dz;
        Ok(body)
    }

    /// The grid: the domain with its uniform box grown to hold the plate and its
    /// delta-function support.
    pub fn grid(&self) -> Result<Grid, CaseError> {
        let mut dom = self.domain;
        let (lo, hi) = required_uniform_box(&self.body()?, self.kernel);
        for d in 0..3 {
            dom.box_lo[d] = dom.box_lo[d].min(lo[d]);
            dom.box_hi[d] = dom.box_hi[d].max(hi[d]);
        }
        Ok(dom.grid()?)
    }

    /// The time step over the whole design space: the CFL target for the largest
    /// far-field speed times `overspeed`, or for `speed_floor` if that is larger.
    pub fn dt(&self, grid: &Grid) -> f64 {
        let design = design_space_dt(
            grid,
            1.0,
            self.design_amplitude_max,
            self.design_k_max,
            self.overspeed,
            self.cfl,
        );
        design.min(cfl_dt(grid, self.speed_floor, self.cfl))
    }

    /// Parameters of the stepper on `grid`.
    pub fn fluid_params(&self, grid: &Grid) -> FluidParams {
        let dt = self.dt(grid);
        let mut fringe = self.domain.default_fringe();
        fringe.strength = fringe.strength.min(0.5 / dt);
        FluidParams {
            nu: 1.0 / self.re,
            dt,
            motion: self.motion(),
            fringe: Some(fringe),
            scheme: self.scheme,
            cfl_max: self.cfl_max,
            check_finite: true,
        }
    }
}

/// Why a plate run could not be set up or went wrong.
#[derive(Debug)]
pub enum CaseError {
    BadCase {
        name: &'static str,
        value: f64,
        rule: String,
    },
    Solver(SolverError),
    Ib(IbError),
    Body(BodyError),
    Forces(ForceError),
    /// A cached force-system factor does not fit this run.
    Cache(String),
    /// A checkpoint does not fit this run.
    Checkpoint(String),
}

impl fmt::Display for CaseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            CaseError::BadCase { name, value, rule } => write!(f, "{name} = {value}: {rule}"),
            CaseError::Solver(e) => write!(f, "{e}"),
            CaseError::Ib(e) => write!(f, "immersed boundary: {e}"),
            CaseError::Body(e) => write!(f, "body: {e}"),
            CaseError::Forces(e) => write!(f, "forces: {e}"),
            CaseError::Cache(s) => write!(f, "cached factor: {s}"),
            CaseError::Checkpoint(s) => write!(f, "checkpoint: {s}"),
        }
    }
}

impl std::error::Error for CaseError {}

impl From<SolverError> for CaseError {
    fn from(e: SolverError) -> Self {
        CaseError::Solver(e)
    }
}
impl From<IbError> for CaseError {
    fn from(e: IbError) -> Self {
        CaseError::Ib(e)
    }
}
impl From<BodyError> for CaseError {
    fn from(e: BodyError) -> Self {
        CaseError::Body(e)
    }
}
impl From<ForceError> for CaseError {
    fn from(e: ForceError) -> Self {
        CaseError::Forces(e)
    }
}

/// What setting up a run cost and produced.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SetupInfo {
    pub cells: [usize; 3],
    pub dt: f64,
    pub points: usize,
    pub t_end: f64,
    pub total_steps: u64,
    /// Seconds spent building the fluid operators and the force systems.
    pub fluid_setup_s: f64,
    pub ib_setup_s: f64,
    /// True when every force system came from the given factors.
    pub from_cache: bool,
}

/// A plate run in progress.
pub struct PlateRun {
    pub case: PlateCase,
    pub grid: Grid,
    pub body: Body,
    pub sim: Simulation,
    record: Arc<Mutex<ForceRecord>>,
    systems: Vec<(String, Arc<Vec<f64>>)>,
    pub setup: SetupInfo,
}

/// A cached force-system factor: its key (hex) and flat data.
pub type Factor = (String, Vec<f64>);

/// A run part-way: the fluid state and the force history so far. Restored into a
/// fresh [`PlateRun`] of the same case, it continues exactly where this one was.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub fluid: FluidState,
    /// Times and body forces of the steps taken (one sample per step).
    pub t: Vec<f64>,
    pub force: Vec<[f64; 3]>,
}

impl PlateRun {
    /// Sets up a run. `cached` holds factors of earlier runs (matched by key; others are
    /// ignored); the force systems not found there are built and factorised.
    ///
    /// The force systems are made (or read) before the fluid's work arrays exist, and a
    /// cached factor's data is moved, not copied, so the run's peak memory is the
    /// larger of the square force system being factorised and the running fluid with
    /// its packed factor.
    pub fn new(case: PlateCase, cached: Vec<Factor>) -> Result<PlateRun, CaseError> {
        case.validate()?;
        let t0 = std::time::Instant::now();
        let grid = case.grid()?;
        let params = case.fluid_params(&grid);
        let body = case.body()?;
        let ops = Operators::new(&grid);
        let fdm = Simulation::solver(&ops, &params)?;
        if crate::interrupt::requested() {
            return Err(IbError::Interrupted.into());
        }
        let fluid_setup_s = t0.elapsed().as_secs_f64();
        let t1 = std::time::Instant::now();
        let coefs = stage_coefs(&Scheme::new(params.scheme), &params);
        let keys = ImmersedBoundary::keys(&grid, &body, case.kernel, &coefs);
        let mut cached = cached;
        let mut found = Vec::with_capacity(coefs.len());
        for (coef, key) in coefs.iter().zip(&keys) {
            let hex = key.to_hex();
            if let Some(i) = cached.iter().position(|(k, _)| *k == hex) {
                let (_, data) = cached.swap_remove(i);
                let fp = operator_fingerprint(&grid, *coef);
                let sys = IbSystem::from_factor(&grid, &body, case.kernel, fp, key, data)
                    .map_err(|e| CaseError::Cache(e.to_string()))?;
                found.push((*coef, sys));
            }
        }
        drop(cached);
        let from_cache = found.len() == coefs.len();
        let ib = if from_cache {
            ImmersedBoundary::from_systems(&ops, &body, case.kernel, found)?
        } else {
            drop(found);
            let p = ImmersedBoundaryParams {
                kernel: case.kernel,
                ..Default::default()
            };
            ImmersedBoundary::build(&ops, &fdm, &coefs, &body, &p)?
        };
        let factors = ib
            .systems()
            .iter()
            .map(|(_, s)| (s.key().to_hex(), s.factor_data().clone()))
            .collect();
        let mut sim = Simulation::with_solver(ops, fdm, params)?;
        let record = ib.record();
        sim.set_forcing(Box::new(ib));
        let ib_setup_s = t1.elapsed().as_secs_f64();
        let t_end = case.t_end();
        let total_steps = (t_end / params.dt).ceil() as u64;
        let setup = SetupInfo {
            cells: grid.cells(),
            dt: params.dt,
            points: body.n_points(),
            t_end,
            total_steps,
            fluid_setup_s,
            ib_setup_s,
            from_cache,
        };
        Ok(PlateRun {
            case,
            grid,
            body,
            sim,
            record,
            systems: factors,
            setup,
        })
    }

    /// The keys of the force systems a case needs (to look factors up before `new`).
    pub fn keys(case: &PlateCase) -> Result<Vec<IbKey>, CaseError> {
        case.validate()?;
        let grid = case.grid()?;
        let params = case.fluid_params(&grid);
        let body = case.body()?;
        let coefs = stage_coefs(&Scheme::new(params.scheme), &params);
        Ok(ImmersedBoundary::keys(&grid, &body, case.kernel, &coefs))
    }

    /// The factorised force systems, for a cache: each key (hex) and its data (shared
    /// with the running system, see [`IbSystem::factor_data`]).
    pub fn factors(&self) -> &[(String, Arc<Vec<f64>>)] {
        &self.systems
    }

    /// The model cost of one step (see [`crate::probe`]): the fluid's, one correction
    /// solve per stage, and per stage the force-system solve, which reads the packed
    /// factor twice (`8 n (n + 1)` bytes, `n = 3` points).
    pub fn step_cost(&self) -> crate::probe::StepCost {
        let mut c = self.sim.step_cost(1);
        let n = 3.0 * self.body.n_points() as f64;
        c.stream_bytes += self.sim.scheme.stages.len() as f64 * 8.0 * n * (n + 1.0);
        c
    }

    /// Steps taken so far.
    pub fn steps(&self) -> u64 {
        self.sim.steps()
    }

    /// Steps left to `t_end`.
    pub fn remaining(&self) -> u64 {
        self.setup.total_steps.saturating_sub(self.sim.steps())
    }

    /// Advances by at most `n` steps (never past `t_end`), fewer when a stop is
    /// requested ([`crate::interrupt`]; at least one). On return the discrete
    /// divergence is zero to round-off; an error (non-finite fields, CFL exceeded)
    /// leaves the run stopped.
    pub fn advance(&mut self, n: u64) -> Result<StepInfo, CaseError> {
        let n = n.min(self.remaining());
        if n == 0 {
            return Ok(StepInfo {
                time: self.sim.time(),
                ..Default::default()
            });
        }
        // whole steps only, so a stop request leaves a state to save and continue from
        let mut last = self.sim.advance(1)?;
        for _ in 1..n {
            if crate::interrupt::requested() {
                break;
            }
            last = self.sim.advance(1)?;
        }
        Ok(last)
    }

    /// The state to continue this run from later (see [`PlateRun::restore`]).
    pub fn checkpoint(&self) -> Checkpoint {
        let r = self.record.lock().expect("force record poisoned");
        Checkpoint {
            fluid: self.sim.state(),
            t: r.t.clone(),
            force: r.force.clone(),
        }
    }

    /// Continues from a checkpoint of a run of the same case. The caller matches the
    /// case; this checks what the state itself can show: its shapes, one force sample
    /// per step, and times on this run's step grid before its end.
    pub fn restore(&mut self, cp: &Checkpoint) -> Result<(), CaseError> {
        let bad = |s: String| Err(CaseError::Checkpoint(s));
        let n = cp.fluid.step;
        if cp.t.len() as u64 != n || cp.force.len() as u64 != n {
            return bad(format!(
                "{} steps but {} force samples",
                n,
                cp.t.len().min(cp.force.len())
            ));
        }
        if n > self.setup.total_steps {
            return bad(format!(
                "{n} steps, more than this run's {}",
                self.setup.total_steps
            ));
        }
        let dt = self.setup.dt;
        let expected = n as f64 * dt;
        if (cp.fluid.time - expected).abs() > 1e-6 * dt.max(expected) {
            return bad(format!(
                "t = {} after {n} steps of dt = {dt}: a different time step",
                cp.fluid.time
            ));
        }
        self.sim.restore(&cp.fluid).map_err(|e| match e {
            SolverError::ShapeMismatch {
                what,
                expected,
                got,
            } => CaseError::Checkpoint(format!(
                "{what} has {got} values, this grid {expected}: a different grid"
            )),
            e => CaseError::Solver(e),
        })?;
        let mut r = self.record.lock().expect("force record poisoned");
        r.t.clone_from(&cp.t);
        r.force.clone_from(&cp.force);
        Ok(())
    }

    /// Times and `[C_D, C_L, C_S]` histories so far.
    pub fn history(&self) -> (Vec<f64>, [Vec<f64>; 3]) {
        let r = self.record.lock().expect("force record poisoned");
        (r.t.clone(), r.coefficients(&Reference::default()))
    }

    /// Period means, power term, power factor and period-to-period change: over whole
    /// periods when the averaging rule has them (see [`PlateCase::periods`]); otherwise
    /// (a period longer than the window, or an explicit `t_end` too short for whole
    /// periods) over the fixed window from `t_skip` to the end.
    pub fn summary(&self) -> Result<ForceSummary, CaseError> {
        let (t, [cd, cl, cs]) = self.history();
        let c = &self.case;
        let t_last = t.last().copied().unwrap_or(0.0);
        let whole = match c.motion().period() {
            None => true,
            Some(p) => {
                let n = c.periods();
                n > 0 && t_last - c.t_skip >= n as f64 * p * (1.0 - 1e-9)
            }
        };
        if whole && c.motion().period().is_some() {
            Ok(summarize(&t, &cd, &cl, &cs, &c.motion(), &c.averaging())?)
        } else if whole {
            let mut avg = c.averaging();
            avg.fixed_window = avg.fixed_window.min(t_last - c.t_skip);
            Ok(summarize(&t, &cd, &cl, &cs, &c.motion(), &avg)?)
        } else {
            let len = (t_last - c.t_skip).min(c.window);
            Ok(summarize_window(
                &t,
                &cd,
                &cl,
                &cs,
                &c.motion(),
                c.t_skip,
                len,
            )?)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_body_at_a_time_is_the_solvers_body_shifted_by_the_displacement() {
        let c = PlateCase::new(0.8, 0.6, Resolution::Quick);
        let fixed = c.body().unwrap();
        let [ns, nc] = fixed.lattice;
        assert_eq!(ns * nc, fixed.n_points());
        assert_eq!([ns, nc], [26, 14]); // h = 0.08: 2 / h + 1 by round(12.5) + 1
        let t: f64 = 1.3;
        let dz = 0.8 * (2.0 * 0.6 * t).sin();
        let moved = c.body_at(t).unwrap();
        for (p, q) in fixed.points.iter().zip(&moved.points) {
            assert_eq!([p[0], p[1]], [q[0], q[1]]);
            assert!((q[2] - p[2] - dz).abs() < 1e-15);
        }
        // point j * nc + i: chord station i of span station j
        let (first, last) = (moved.points[0], moved.points[nc - 1]);
        assert!((first[2] - last[2]).abs() < 1e-15 && (last[0] - first[0]) > 0.9);
        assert!((moved.points[nc][2] - first[2] - 2.0 / (ns - 1) as f64).abs() < 1e-12);
        assert_eq!(c.body_at(0.0).unwrap().points, fixed.points);
    }

    #[test]
    fn averaging_rule_uses_whole_periods() {
        let mut c = PlateCase::new(1.0, 0.49, Resolution::Quick);
        let t = std::f64::consts::PI / 0.49;
        assert_eq!(c.periods(), 2);
        assert!((c.t_end() - (10.0 + 2.0 * t)).abs() < 1e-12);
        c.k = 0.1; // T = 31.4 > window
        assert_eq!(c.periods(), 0);
        assert!((c.t_end() - 40.0).abs() < 1e-12);
        c.k = 0.15; // T = 20.9: one period fits the window
        assert_eq!(c.periods(), 1);
        c.amplitude = 0.0;
        assert_eq!(c.periods(), 0);
        assert_eq!(c.averaging().fixed_window, 30.0);
    }

    #[test]
    fn bad_cases_are_typed_errors() {
        let mut c = PlateCase::new(1.5, 0.49, Resolution::Quick);
        assert!(matches!(
            c.validate(),
            Err(CaseError::BadCase { name: "A", .. })
        ));
        c.amplitude = 0.5;
        c.domain.h = 0.2;
        assert!(matches!(
            c.validate(),
            Err(CaseError::BadCase { name: "h", .. })
        ));
        c.domain.h = 0.08;
        c.k = -0.1;
        assert!(matches!(
            c.validate(),
            Err(CaseError::BadCase { name: "k", .. })
        ));
        c.k = 0.5;
        assert!(c.validate().is_ok());
    }

    #[test]
    fn time_step_covers_the_design_space() {
        let c = PlateCase::new(0.0, 0.0, Resolution::Quick);
        let g = c.grid().unwrap();
        let dt = c.dt(&g);
        assert!((dt - 0.5 * 0.08 / (1.5 * 5f64.sqrt())).abs() < 1e-12);
        let mut stationary = c.clone();
        stationary.design_amplitude_max = 0.0;
        stationary.design_k_max = 0.0;
        assert!((stationary.dt(&g) - 0.5 * 0.08 / 3.0).abs() < 1e-12);
        let c2 = PlateCase::new(1.0, 1.0, Resolution::Quick);
        assert_eq!(c2.dt(&c2.grid().unwrap()), dt);
    }
}
