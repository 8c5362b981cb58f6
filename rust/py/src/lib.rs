//! The only file that knows Python: converts types and releases the GIL.
//!
//! `case_spec()` hands Python the case's specification (every parameter's default and
//! limits, the resolution presets) from [`spanbo_core::case::LIMITS`], so Python copies
//! none of them. A case crosses the seam once, as a dict of those parameters
//! ([`case_from`]), for both `PlateSimulation(case)` and `PlateSimulation.keys(case)`.
//!
//! `PlateSimulation` wraps [`spanbo_core::case::PlateRun`]: Python advances it in
//! chunks (the GIL is released while a chunk runs, so Ctrl-C is answered between
//! chunks), reads force histories as numpy arrays and the period summary as a dict,
//! and keeps the factorised force systems in its own on-disk cache. No file I/O here.
//!
//! All solver work runs inside one rayon pool per process (its size from
//! `RAYON_NUM_THREADS` when the first simulation starts, all cores otherwise), entered
//! once per call, so the solver's parallel loops start on a pool thread. Called from
//! the Python thread directly, each of the many parallel loops of a time step hands its
//! work to the pool and puts the caller to sleep until it is done; on a virtual machine
//! whose other core is idle every hand-off waits for that core to wake. Measured on a
//! one-thread quick evaluation (A = 0.70, k = 0.87, 1448 steps) on 2 cores: 74 and 66 s
//! alone against 54 and 57 s with a second one beside it when called directly; 55 and
//! 52 s alone, 48 and 52 s side by side, through the pool.

use numpy::{PyArray1, PyArray3, PyArrayMethods, PyReadonlyArray1};
use pyo3::create_exception;
use pyo3::exceptions::{PyRuntimeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use std::sync::{Arc, Mutex, OnceLock};

use spanbo_core::case::{
    CaseError, Checkpoint, Factor, PlateCase, PlateRun, AMPLITUDE, H, K, LIMITS, PERIODS,
    RESOLUTION,
};
use spanbo_core::forces::PowerFactor;
use spanbo_core::ib::IbError;
use spanbo_core::interrupt;
use spanbo_core::params::Resolution;
use spanbo_core::simulation::FluidState;

/// A new dict of `key => value` pairs (each value anything pyo3 converts); `?` on a
/// failed insertion, so only inside a function returning `PyResult`.
macro_rules! dict {
    ($py:expr; $($key:expr => $value:expr),+ $(,)?) => {{
        let d = PyDict::new($py);
        $(d.set_item($key, $value)?;)+
        d
    }};
}

create_exception!(
    _solver,
    SolverError,
    PyRuntimeError,
    "The flow solver stopped: non-finite fields, CFL exceeded, or a failed factorisation."
);

create_exception!(
    _solver,
    Interrupted,
    PyRuntimeError,
    "The call returned early because `request_stop()` was called (SIGTERM or Ctrl-C)."
);

fn to_py(e: CaseError) -> PyErr {
    match e {
        CaseError::Ib(IbError::Interrupted) => Interrupted::new_err(e.to_string()),
        CaseError::BadCase { .. } | CaseError::Checkpoint(_) => {
            PyValueError::new_err(e.to_string())
        }
        other => SolverError::new_err(other.to_string()),
    }
}

fn resolution(name: &str) -> PyResult<Resolution> {
    Resolution::from_name(name).ok_or_else(|| {
        PyValueError::new_err(format!(
            "resolution = {name:?}: must be quick, standard or fine"
        ))
    })
}

/// The names a case dict may hold: the parameters of [`LIMITS`] and `resolution`.
fn case_keys() -> Vec<&'static str> {
    let mut keys: Vec<&str> = LIMITS.iter().map(|l| l.name).collect();
    keys.push("resolution");
    keys
}

/// The case a dict describes: `A` and `k` (required), `resolution` and any parameter of
/// [`LIMITS`]; a key left out or None takes the default of `spanbo_core::case`. The
/// design space is widened by [`PlateCase::cover_design`]. Raises ValueError (naming
/// the parameter, `name = value: rule`) for a case the solver cannot run.
fn case_from(d: &Bound<'_, PyDict>) -> PyResult<PlateCase> {
    let known = case_keys();
    for key in d.keys() {
        let key: String = key.extract()?;
        if !known.contains(&key.as_str()) {
            return Err(PyValueError::new_err(format!(
                "{key}: not a plate case parameter (known: {})",
                known.join(", ")
            )));
        }
    }
    let number = |name: &str| -> PyResult<Option<f64>> {
        match d.get_item(name)? {
            Some(v) if !v.is_none() => Ok(Some(v.extract()?)),
            _ => Ok(None),
        }
    };
    let required = |name: &str| -> PyResult<f64> {
        number(name)?.ok_or_else(|| PyValueError::new_err(format!("{name}: required")))
    };
    let res = match d.get_item("resolution")? {
        Some(v) if !v.is_none() => resolution(&v.extract::<String>()?)?,
        _ => RESOLUTION,
    };
    let mut c = PlateCase::new(required(AMPLITUDE.name)?, required(K.name)?, res);
    if let Some(v) = number("aoa")? {
        c.alpha_deg = v;
    }
    if let Some(v) = number("re")? {
        c.re = v;
    }
    if let Some(v) = number(H.name)? {
        c.domain.h = v;
    }
    c.cover_design(number("design_a_max")?, number("design_k_max")?);
    if let Some(v) = number("t_skip")? {
        c.t_skip = v;
    }
    if let Some(v) = number(PERIODS.name)? {
        PERIODS.check(v).map_err(to_py)?;
        c.periods = v as usize;
    }
    if let Some(v) = number("window")? {
        c.window = v;
    }
    c.t_end = number("t_end")?;
    c.validate().map_err(to_py)?;
    Ok(c)
}

/// The case's specification: for every parameter a dict of `default` (None where the
/// solver derives it), `min`, `max`, `min_open`, `integer`, `unit`, `doc`, `rule` (the
/// sentence of its error messages); and
/// `resolution`: `default` and `choices` (name -> uniform spacing h).
#[pyfunction]
fn case_spec(py: Python<'_>) -> PyResult<Bound<'_, PyDict>> {
    let d = PyDict::new(py);
    for l in LIMITS {
        let e = dict![py;
            "default" => l.default,
            "min" => l.min,
            "max" => l.max,
            "min_open" => l.min_open,
            "integer" => l.integer,
            "unit" => l.unit,
            "doc" => l.doc,
            "rule" => l.rule(),
        ];
        d.set_item(l.name, e)?;
    }
    let choices = PyDict::new(py);
    for p in Resolution::ALL {
        choices.set_item(p.name(), p.h())?;
    }
    let r = dict![py;
        "default" => RESOLUTION.name(),
        "choices" => choices,
        "doc" => "grid preset: the uniform spacing h around the plate",
    ];
    d.set_item("resolution", r)?;
    Ok(d)
}

/// The process's solver pool (see the module documentation).
fn pool() -> &'static rayon::ThreadPool {
    static POOL: OnceLock<rayon::ThreadPool> = OnceLock::new();
    POOL.get_or_init(|| {
        spanbo_core::simd::pool_builder()
            .thread_name(|i| format!("spanbo-solver-{i}"))
            .build()
            .expect("the solver's thread pool could not start")
    })
}

/// Runs `f` with the GIL released, on the solver pool.
fn solve<T: Send, F: FnOnce() -> T + Send>(py: Python<'_>, f: F) -> T {
    py.detach(|| pool().install(f))
}

/// A force-system factor being read from a cache: the caller appends its numbers in
/// chunks (`extend`), then hands the buffer to `PlateSimulation`, which takes the data
/// without copying it (the buffer is empty afterwards). So a cached factor is in memory
/// once, never twice, while a run starts.
#[pyclass(module = "spanbo._solver")]
struct FactorBuffer {
    data: Mutex<Vec<f64>>,
}

#[pymethods]
impl FactorBuffer {
    /// An empty buffer with room for `capacity` numbers.
    #[new]
    #[pyo3(signature = (capacity = 0))]
    fn new(capacity: usize) -> Self {
        FactorBuffer {
            data: Mutex::new(Vec::with_capacity(capacity)),
        }
    }

    /// Appends the numbers of a 1-D float64 array.
    fn extend(&self, chunk: PyReadonlyArray1<'_, f64>) -> PyResult<()> {
        let c = chunk.as_slice()?;
        self.data
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .extend_from_slice(c);
        Ok(())
    }

    fn __len__(&self) -> usize {
        self.data.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

/// A factorised force system held by a running simulation (shared, read-only): its
/// length and copies of ranges of it, for writing it to a cache in chunks.
#[pyclass(module = "spanbo._solver", frozen)]
struct FactorData {
    data: Arc<Vec<f64>>,
}

#[pymethods]
impl FactorData {
    fn __len__(&self) -> usize {
        self.data.len()
    }

    /// A copy of numbers `start..stop` (clipped to the data).
    fn chunk<'py>(&self, py: Python<'py>, start: usize, stop: usize) -> Bound<'py, PyArray1<f64>> {
        let n = self.data.len();
        let (a, b) = (start.min(n), stop.min(n).max(start.min(n)));
        PyArray1::from_slice(py, &self.data[a..b])
    }
}

/// A cached factor handed to `PlateSimulation`: a `FactorBuffer` (taken without a
/// copy) or any 1-D float64 array (copied).
#[derive(FromPyObject)]
enum CachedFactor<'py> {
    Buffer(Bound<'py, FactorBuffer>),
    Array(PyReadonlyArray1<'py, f64>),
}

impl CachedFactor<'_> {
    fn take(self) -> PyResult<Vec<f64>> {
        match self {
            CachedFactor::Buffer(b) => Ok(std::mem::take(
                &mut *b.borrow().data.lock().unwrap_or_else(|e| e.into_inner()),
            )),
            CachedFactor::Array(a) => Ok(a.as_slice()?.to_vec()),
        }
    }
}

/// One plate run (see `spanbo_core::case`).
#[pyclass(module = "spanbo._solver")]
struct PlateSimulation {
    run: Mutex<PlateRun>,
}

impl PlateSimulation {
    fn lock(&self) -> std::sync::MutexGuard<'_, PlateRun> {
        self.run.lock().unwrap_or_else(|e| e.into_inner())
    }
}

#[pymethods]
impl PlateSimulation {
    /// Sets up the run of `case` (a dict, see `case_spec()`): grid, operators and the
    /// factorised force systems (taken from `factors`, a list of `(key, FactorBuffer or
    /// array)` holding an earlier run's `factors()`, when one matches; built otherwise).
    /// Raises ValueError for a case the solver cannot run.
    #[new]
    #[pyo3(signature = (case, factors = None))]
    fn new(
        py: Python<'_>,
        case: &Bound<'_, PyDict>,
        factors: Option<Vec<(String, CachedFactor<'_>)>>,
    ) -> PyResult<Self> {
        // NumPy's C API is looked up here, as a run is set up, rather than at the first
        // array the run returns: the look-up runs Python code, and a signal handled during
        // it (a second SIGTERM while a stopped run saves its checkpoint) would abort the
        // save. Not at the module's import, which the command line's does without numpy.
        let _ = PyArray1::<f64>::zeros(py, 0, false);
        let case = case_from(case)?;
        let cached: Vec<Factor> = factors
            .unwrap_or_default()
            .into_iter()
            .map(|(key, f)| Ok((key, f.take()?)))
            .collect::<PyResult<_>>()?;
        let run = solve(py, || PlateRun::new(case, cached)).map_err(to_py)?;
        Ok(PlateSimulation {
            run: Mutex::new(run),
        })
    }

    /// Keys (hex) of the force systems `case` needs, for looking up a cache (no
    /// simulation is built). Raises ValueError for a case the solver cannot run.
    #[staticmethod]
    fn keys(py: Python<'_>, case: &Bound<'_, PyDict>) -> PyResult<Vec<String>> {
        let case = case_from(case)?;
        let keys = solve(py, || PlateRun::keys(&case)).map_err(to_py)?;
        Ok(keys.iter().map(|k| k.to_hex()).collect())
    }

    /// Advances by at most `n` steps with the GIL released. Returns the time reached and
    /// the CFL number of the last step; raises SolverError on a blow-up.
    fn advance<'py>(&mut self, py: Python<'py>, n: u64) -> PyResult<Bound<'py, PyDict>> {
        let cell = &self.run;
        let info = solve(py, || {
            cell.lock().unwrap_or_else(|e| e.into_inner()).advance(n)
        })
        .map_err(to_py)?;
        Ok(dict![py; "time" => info.time, "cfl" => info.cfl])
    }

    #[getter]
    fn steps(&self) -> u64 {
        self.lock().steps()
    }
    #[getter]
    fn remaining(&self) -> u64 {
        self.lock().remaining()
    }
    #[getter]
    fn total_steps(&self) -> u64 {
        self.lock().setup.total_steps
    }
    #[getter]
    fn time(&self) -> f64 {
        self.lock().sim.time()
    }
    #[getter]
    fn dt(&self) -> f64 {
        self.lock().setup.dt
    }

    /// Setup facts: cells, dt, points, t_end, total_steps, setup seconds, from_cache.
    fn setup_info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let run = self.lock();
        let s = run.setup;
        Ok(dict![py;
            "cells" => s.cells.to_vec(),
            "n_cells" => s.cells.iter().product::<usize>(),
            "dt" => s.dt,
            "points" => s.points,
            "t_end" => s.t_end,
            "total_steps" => s.total_steps,
            "fluid_setup_s" => s.fluid_setup_s,
            "ib_setup_s" => s.ib_setup_s,
            "from_cache" => s.from_cache,
            "h" => run.case.domain.h,
            "t_skip" => run.case.t_skip,
            "periods" => run.case.periods(),
        ])
    }

    /// Force histories: `t`, `cd`, `cl`, `cs` as numpy arrays.
    fn history<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let (t, [cd, cl, cs]) = self.lock().history();
        Ok(dict![py;
            "t" => PyArray1::from_vec(py, t),
            "cd" => PyArray1::from_vec(py, cd),
            "cl" => PyArray1::from_vec(py, cl),
            "cs" => PyArray1::from_vec(py, cs),
        ])
    }

    /// Period means over the averaging window: `cd, cl, cs, power, pf` (None when
    /// undefined, with `pf_undefined` saying why), `t0, t1, period, n_periods`, the
    /// per-period means and the period-to-period change.
    fn summary<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.lock().summary().map_err(to_py)?;
        let why = match s.pf {
            PowerFactor::Value(_) => None,
            PowerFactor::NegativeLift { cl } => Some(format!("negative mean lift {cl:.4}")),
            PowerFactor::NonPositiveDenominator { denominator } => {
                Some(format!("mean drag + power = {denominator:.4} <= 0"))
            }
        };
        let periods = PyList::empty(py);
        for w in &s.periods {
            periods.append(dict![py;
                "t0" => w.t0,
                "t1" => w.t1,
                "cd" => w.cd,
                "cl" => w.cl,
                "cs" => w.cs,
                "power" => w.power,
                "pf" => w.pf().value(),
            ])?;
        }
        let change = dict![py;
            "cd" => s.change.cd,
            "cl" => s.change.cl,
            "denominator" => s.change.denominator,
            "pf" => s.change.pf,
            "max" => s.change.max(),
        ];
        Ok(dict![py;
            "cd" => s.cd,
            "cl" => s.cl,
            "cs" => s.cs,
            "power" => s.power,
            "pf" => s.pf.value(),
            "pf_undefined" => why,
            "t0" => s.t0,
            "t1" => s.t1,
            "period" => s.period,
            "n_periods" => s.n_periods,
            "windows" => periods,
            "period_change" => change,
        ])
    }

    /// The factorised force systems: a list of `(key, FactorData)` for an on-disk
    /// cache (the data is shared with the run, not copied).
    fn factors(&self) -> Vec<(String, FactorData)> {
        self.lock()
            .factors()
            .iter()
            .map(|(k, v)| (k.clone(), FactorData { data: v.clone() }))
            .collect()
    }

    /// The state to continue from later: a dict of `s`, `n_prev` (numpy arrays),
    /// `has_prev`, `time`, `step`, and the force history so far as `t` (n) and `force`
    /// (n x 3, flat).
    fn checkpoint<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let cp = self.lock().checkpoint();
        let flat: Vec<f64> = cp.force.iter().flatten().copied().collect();
        Ok(dict![py;
            "s" => PyArray1::from_vec(py, cp.fluid.s),
            "n_prev" => PyArray1::from_vec(py, cp.fluid.n_prev),
            "has_prev" => cp.fluid.has_prev,
            "time" => cp.fluid.time,
            "step" => cp.fluid.step,
            "t" => PyArray1::from_vec(py, cp.t),
            "force" => PyArray1::from_vec(py, flat),
        ])
    }

    /// Continues from what `checkpoint()` returned for a run of the same case (the
    /// caller matches the case). Raises ValueError when the state cannot belong to this
    /// run (another grid or time step, a force history of the wrong length).
    #[allow(clippy::too_many_arguments)]
    fn restore(
        &mut self,
        s: PyReadonlyArray1<'_, f64>,
        n_prev: PyReadonlyArray1<'_, f64>,
        has_prev: bool,
        time: f64,
        step: u64,
        t: PyReadonlyArray1<'_, f64>,
        force: PyReadonlyArray1<'_, f64>,
    ) -> PyResult<()> {
        let force = force.as_slice()?;
        if force.len() % 3 != 0 {
            return Err(PyValueError::new_err(format!(
                "checkpoint: force has {} values, not a multiple of 3",
                force.len()
            )));
        }
        let cp = Checkpoint {
            fluid: FluidState {
                s: s.as_slice()?.to_vec(),
                n_prev: n_prev.as_slice()?.to_vec(),
                has_prev,
                time,
                step,
            },
            t: t.as_slice()?.to_vec(),
            force: force.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        };
        self.lock().restore(&cp).map_err(to_py)
    }

    /// The model cost of one step: `transform_flops` (the dense transforms of its
    /// solves) and `stream_bytes` (what its other phases move at least); see
    /// `spanbo_core::probe`.
    fn step_cost<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let c = self.lock().step_cost();
        Ok(dict![py;
            "transform_flops" => c.transform_flops,
            "stream_bytes" => c.stream_bytes,
        ])
    }

    /// `max |D u|` over the cells: zero to round-off.
    fn max_divergence(&self) -> f64 {
        self.lock().sim.max_divergence()
    }

    /// Node coordinates of the three axes.
    fn axes<'py>(&self, py: Python<'py>) -> Vec<Bound<'py, PyArray1<f64>>> {
        self.lock()
            .grid
            .axes
            .iter()
            .map(|a| PyArray1::from_slice(py, &a.nodes))
            .collect()
    }

    /// Cell-centred velocity, flat `(3, nz, ny, nx)` in C order (x fastest).
    fn cell_velocity<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let n = 3 * self.lock().grid.num_cells();
        let mut out = vec![0.0; n];
        let cell = &self.run;
        solve(py, || {
            cell.lock()
                .unwrap_or_else(|e| e.into_inner())
                .sim
                .cell_velocity(&mut out)
        })
        .map_err(|e| SolverError::new_err(e.to_string()))?;
        Ok(PyArray1::from_vec(py, out))
    }
}

/// This machine's limits, measured now on the solver's pool: `dgemm_flops` (an order-
/// `dgemm_n` product with faer, best of 10), `copy_bytes_per_s` (a parallel copy of
/// `copy_mb` MiB, bytes read + written, best of 10), the vector instruction set of the
/// solver's own loops (`simd`), the pool's `threads` and whether every one of them
/// flushes subnormal numbers to zero (`subnormals_flushed`).
#[pyfunction]
#[pyo3(signature = (dgemm_n = 1536, copy_mb = 256))]
fn machine_probe<'py>(
    py: Python<'py>,
    dgemm_n: usize,
    copy_mb: usize,
) -> PyResult<Bound<'py, PyDict>> {
    let (g, c, t, flushed) = solve(py, || {
        (
            spanbo_core::probe::dgemm_rate(dgemm_n, 10),
            spanbo_core::probe::copy_rate(copy_mb, 10),
            rayon::current_num_threads(),
            rayon::broadcast(|_| spanbo_core::simd::subnormals_flushed())
                .into_iter()
                .all(|f| f),
        )
    });
    Ok(dict![py;
        "dgemm_flops" => g,
        "copy_bytes_per_s" => c,
        "simd" => spanbo_core::simd::width_name(),
        "threads" => t,
        "subnormals_flushed" => flushed,
    ])
}

/// The plate's Lagrangian points of `case` (a dict, see `case_spec()`) at time `t`, as
/// the solver lays them out, in the frame of the far field at rest along the span (the
/// solver's points, fixed in the plate's frame, shifted along z by `A sin 2kt`): an
/// array `(n_span, n_chord, 3)`, chord stations varying fastest, whose
/// `reshape(-1, 3)` is the solver's point order. Raises ValueError for a case the
/// solver cannot run.
#[pyfunction]
fn plate_points<'py>(
    py: Python<'py>,
    case: &Bound<'_, PyDict>,
    t: f64,
) -> PyResult<Bound<'py, PyArray3<f64>>> {
    let body = case_from(case)?.body_at(t).map_err(to_py)?;
    let [rows, cols] = body.lattice;
    let flat: Vec<f64> = body.points.iter().flatten().copied().collect();
    PyArray1::from_vec(py, flat).reshape([rows, cols, 3])
}

/// Asks the simulation running in this process to stop at its next check (between
/// the force-system build's batches, between time steps): its `PlateSimulation(...)`
/// raises `Interrupted`, its `advance` returns after the last whole step. Safe to call
/// from any thread while another is inside the solver; for SIGTERM and Ctrl-C.
#[pyfunction]
fn request_stop() {
    interrupt::request();
}

/// Withdraws a stop request, so the next call runs to its end.
#[pyfunction]
fn clear_stop() {
    interrupt::clear();
}

#[pymodule]
fn _solver(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(machine_probe, m)?)?;
    m.add_function(wrap_pyfunction!(case_spec, m)?)?;
    m.add_function(wrap_pyfunction!(plate_points, m)?)?;
    m.add_function(wrap_pyfunction!(request_stop, m)?)?;
    m.add_function(wrap_pyfunction!(clear_stop, m)?)?;
    m.add("__version__", spanbo_core::VERSION)?;
    m.add("SolverError", m.py().get_type::<SolverError>())?;
    m.add("Interrupted", m.py().get_type::<Interrupted>())?;
    m.add_class::<PlateSimulation>()?;
    m.add_class::<FactorBuffer>()?;
    m.add_class::<FactorData>()?;
    Ok(())
}
