"""The flow solver from Python: one plate run, its force-system cache, its outputs.

`run_plate(spec)` sets up `spanbo._solver.PlateSimulation`, takes its factorised
immersed-boundary force systems from an on-disk cache when one matches the
(grid, body, time step) key (and stores them there otherwise), advances it in chunks
of about half a second with the GIL released (in a helper thread, so SIGTERM and
Ctrl-C are answered within a step, see `call_stoppable`, and a progress callback sees
every chunk), and returns the period-averaged
coefficients, the power term and the power factor. Given a `RunCheckpoint`, it saves
the run's state every few minutes and when interrupted, and a later `run_plate` of the
same case continues from there.
"""

from __future__ import annotations

import json
import os
import resource
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from . import _solver
from ._solver import FactorBuffer, PlateSimulation
from .defaults import RESOLUTION, plate_default
from .durable import write_atomic
from .provenance import versions

CHECKPOINT_NAME = "checkpoint.npz"
# what `spanbo evaluate --out DIR` writes at the end of the run, before it removes the
# checkpoint (so a run stopped while writing them continues from it)
FORCES_PNG = "forces.png"
FLOW_PNG = "flow.png"
OUTPUTS = ("forces.csv", "run.json", FORCES_PNG, FLOW_PNG)


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "spanbo" / "ib"


@dataclass(frozen=True)
class PlateSpec:
    """One plate run, as the solver's case (``spanbo._solver.case_spec()`` holds every
    field's default and limits). ``design_a_max`` and ``design_k_max`` bound the design
    space the time step is chosen for (every run of a campaign shares one dt, hence one
    cached force system; see ``defaults.design_cover``); the solver widens them to hold
    the case's own A and k.
    ``t_end`` None: the transient ``t_skip`` plus the averaging window (two periods when
    they fit in ``window``, else one, else the fixed ``window``)."""

    A: float
    k: float
    resolution: str = RESOLUTION
    aoa: float = plate_default("aoa")
    re: float = plate_default("re")
    h: float | None = plate_default("h")
    design_a_max: float = plate_default("design_a_max")
    design_k_max: float = plate_default("design_k_max")
    t_skip: float = plate_default("t_skip")
    periods: int = int(plate_default("periods"))
    window: float = plate_default("window")
    t_end: float | None = plate_default("t_end")

    def case(self) -> dict:
        """The case as the binding takes it (``PlateSimulation(case)``, ``.keys(case)``)."""
        return asdict(self)


# the solver's names for the parameters it refuses -> PlateSpec's fields
_SOLVER_NAMES = {
    "A": "A",
    "design_a_max": "A",
    "k": "k",
    "design_k_max": "k",
    "aoa": "aoa",
    "re": "re",
    "resolution": "resolution",
    "t_skip": "t_skip",
    "t_end": "t_end",
}


class SpecError(ValueError):
    """A case the solver refuses. ``param`` is the PlateSpec field at fault (A, k, aoa,
    re, resolution, t_skip, t_end; None when the solver names another) and ``what`` the rest of its
    message (``"5: must be in [0, 4] chords"``), so that callers can name their own key."""

    def __init__(self, message: str):
        super().__init__(message)
        name, _, rest = message.partition(" = ")
        self.param = _SOLVER_NAMES.get(name.strip()) if rest else None
        self.what = rest if rest else message


def check_spec(spec: PlateSpec) -> None:
    """Raise :class:`SpecError` when the solver would refuse ``spec`` (a few ms: no
    grid is built)."""
    try:
        PlateSimulation.keys(spec.case())
    except ValueError as e:
        raise SpecError(str(e)) from None


class FactorCache:
    """Factorised force systems on disk, one ``<key>.npy`` (1-D float64) per system.
    Writes are atomic (temporary file + rename), so concurrent workers may share a
    directory. Both directions stream in chunks, so a factor is in memory once (the
    fine grid's is 0.95 GB): loading fills a :class:`FactorBuffer` that the solver takes
    without a copy, saving writes the running solver's data piece by piece."""

    CHUNK = 1 << 23  # numbers per read or write (64 MiB)

    def __init__(self, path: str | Path | None):
        self.path = Path(path) if path else None

    def load(self, keys: list[str]) -> list[tuple[str, object]]:
        out = []
        if self.path is None:
            return out
        for k in keys:
            f = self.path / f"{k}.npy"
            if f.exists():
                try:
                    out.append((k, self._read(f)))
                except (OSError, ValueError):
                    pass  # a damaged entry is rebuilt and overwritten
        return out

    def _read(self, path: Path):
        with open(path, "rb") as fh:
            version = np.lib.format.read_magic(fh)
            if version == (1, 0):
                shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
            else:
                shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
            if len(shape) != 1 or fortran or dtype != np.dtype("<f8"):
                raise ValueError(f"{path.name}: not a 1-D float64 array")
            (n,) = shape
            buf = FactorBuffer(n)
            left = n
            while left:
                chunk = np.fromfile(fh, dtype="<f8", count=min(self.CHUNK, left))
                if chunk.size == 0:
                    raise ValueError(f"{path.name}: truncated")
                buf.extend(chunk)
                left -= chunk.size
        return buf

    def save(self, factors) -> None:
        if self.path is None:
            return
        self.path.mkdir(parents=True, exist_ok=True)
        for k, data in factors:
            f = self.path / f"{k}.npy"
            if not f.exists():
                write_atomic(f, lambda fh, d=data: self._write(fh, d), binary=True)

    def _write(self, fh, data) -> None:
        n = len(data)
        header = {"descr": "<f8", "fortran_order": False, "shape": (n,)}
        np.lib.format.write_array_header_1_0(fh, header)
        if isinstance(data, np.ndarray):
            fh.write(np.ascontiguousarray(data, dtype="<f8").data)
            return
        for a in range(0, n, self.CHUNK):
            fh.write(data.chunk(a, a + self.CHUNK).data)


def call_stoppable(fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` (a long solver call: the force-system build, a chunk of
    steps) such that SIGTERM and Ctrl-C are answered within a step. Python runs signal
    handlers in the main thread only, and only between its own instructions, never
    while that thread is inside the solver; so the call runs in a helper thread while
    the main thread waits. A KeyboardInterrupt or SystemExit raised while it waits asks
    the solver to stop at its next check (``_solver.request_stop``: between the build's
    batches, between steps), waits for the call to return and is raised again; the
    simulation is then in a state to checkpoint. Outside the main thread (a Dask
    worker) no signal arrives, and ``fn`` runs directly."""
    if threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    box: dict = {}
    lock = threading.Lock()
    done = threading.Event()

    def target():
        # a stop that came before this thread began (while it was being started)
        # cancels the call: the main thread is already on its way out
        with lock:
            if box.get("cancelled"):
                done.set()
                return
            box["began"] = True
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as e:  # noqa: BLE001 - handed to the main thread
            box["error"] = e
        finally:
            done.set()

    try:
        _solver.clear_stop()
        threading.Thread(target=target, name="spanbo-solver", daemon=True).start()
        while not done.wait(0.1):
            pass
    except BaseException:
        with lock:
            box["cancelled"] = True
            began = box.get("began", False)
        if began:
            _solver.request_stop()
            while not done.is_set():  # a step at most; a second signal waits too
                try:
                    done.wait()
                except BaseException:  # noqa: BLE001, S110
                    pass
            _solver.clear_stop()
        raise
    if "error" in box:
        raise box["error"]
    return box["value"]


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed here: another case, or a damaged file."""


class RunCheckpoint:
    """A part-way plate run on disk (one ``.npz``): the case, the keys of its force
    systems (grid, body, time step), the fluid state and the force history. Saved
    atomically (temporary file, fsync, rename), so a crash leaves the previous one."""

    def __init__(self, path: str | Path, every_s: float = 600.0):
        self.path = Path(path)
        self.every_s = float(every_s)

    @staticmethod
    def identity(spec: PlateSpec, keys: list[str]) -> dict:
        return {"case": asdict(spec), "keys": list(keys)}

    def load(self, spec: PlateSpec, keys: list[str]) -> dict | None:
        """The saved state if there is one; CheckpointError if it is damaged or
        belongs to another case."""
        if not self.path.exists():
            return None
        try:
            with np.load(self.path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            ident = json.loads(str(data.pop("identity")))
        except (OSError, ValueError, KeyError, EOFError) as e:
            raise CheckpointError(f"checkpoint {self.path} is damaged ({e}); delete it") from None
        want = self.identity(spec, keys)
        if ident != want:
            diff = sorted(
                k for k in want["case"] if ident.get("case", {}).get(k) != want["case"][k]
            )
            what = ", ".join(diff) if diff else "the grid, body or time step"
            raise CheckpointError(
                f"checkpoint {self.path} is of another run (differs in {what}); "
                "use another --out or delete it"
            )
        return data

    def save(self, sim, spec: PlateSpec, keys: list[str], wall_s: float = 0.0) -> None:
        """Saves the state of ``sim``; ``wall_s`` is the wall time spent on it so far."""
        cp = dict(sim.checkpoint())
        self.path.parent.mkdir(parents=True, exist_ok=True)
        arrays = {
            "identity": np.array(json.dumps(self.identity(spec, keys))),
            **{k: np.asarray(v) for k, v in cp.items()},
            "wall_s": np.array(wall_s),
            "total_steps": np.array(sim.total_steps),
        }
        write_atomic(self.path, lambda f: np.savez(f, **arrays), binary=True)

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)

    def progress(self) -> dict | None:
        """Steps done and in all, simulated time and the file's age (s), read from the
        saved state without loading it; None without a readable checkpoint."""
        try:
            with np.load(self.path, allow_pickle=False) as z:
                out = {"step": int(z["step"]), "time": float(z["time"])}
                if "total_steps" in z.files:
                    out["total_steps"] = int(z["total_steps"])
            out["age_s"] = time.time() - self.path.stat().st_mtime
        except (OSError, ValueError, KeyError, EOFError):
            return None
        return out


def restore(sim, data: dict) -> None:
    sim.restore(
        data["s"],
        data["n_prev"],
        bool(data["has_prev"]),
        float(data["time"]),
        int(data["step"]),
        data["t"],
        data["force"],
    )


@dataclass
class PlateResult:
    cd: float
    cl: float
    cs: float
    power: float
    pf: float | None
    steps: int
    dt: float
    wall_s: float
    setup_s: float
    from_cache: bool
    cells: int
    points: int
    t_end: float
    summary: dict = field(default_factory=dict)
    history: dict = field(default_factory=dict, repr=False)
    setup: dict = field(default_factory=dict)

    def scalars(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k not in ("summary", "history", "setup")}
        d["period_change"] = self.summary.get("period_change", {}).get("max")
        d["pf_undefined"] = self.summary.get("pf_undefined")
        return d


def run_plate(
    spec: PlateSpec,
    cache_dir: str | Path | None = None,
    progress=None,
    chunk_seconds: float = 0.5,
    checkpoint: RunCheckpoint | None = None,
    snapshots=None,
) -> tuple[PlateResult, object]:
    """Runs one plate simulation to its end time. ``progress(steps_done, total, info)``
    is called after every chunk. With ``checkpoint``, a saved state of the same case is
    continued from, the state is saved every ``checkpoint.every_s`` seconds and when
    the run is interrupted (KeyboardInterrupt, SystemExit), and the file is left for
    the caller to remove once the results are safe. With ``snapshots`` (a
    :class:`spanbo.flow.SnapshotSeries`), the run stops at every step a snapshot is due
    and writes it. Returns the result and the
    simulation handle (for snapshots). Raises ValueError for a case the solver does not
    accept (CheckpointError for a checkpoint it cannot continue) and
    ``spanbo._solver.SolverError`` when the run blows up."""
    t0 = time.time()
    cache = FactorCache(cache_dir)
    keys = PlateSimulation.keys(spec.case()) if cache.path or checkpoint else []
    saved = checkpoint.load(spec, keys) if checkpoint is not None else None
    factors = cache.load(keys) if cache.path else []
    sim = call_stoppable(PlateSimulation, spec.case(), factors=factors or None)
    del factors
    setup = dict(sim.setup_info())
    if not setup["from_cache"]:
        cache.save(sim.factors())
    if saved is not None:
        try:
            restore(sim, saved)
        except ValueError as e:
            raise CheckpointError(f"checkpoint {checkpoint.path}: {e}") from None
        setup["resumed_at_step"] = int(sim.steps)
        setup["wall_s_before"] = float(saved.get("wall_s", 0.0))
        if progress is not None:
            progress(sim.steps, sim.total_steps, {"time": sim.time, "resumed": True})
    before = setup.get("wall_s_before", 0.0)
    setup_s = time.time() - t0
    chunk = 2
    total = sim.total_steps
    last_save = time.time()
    if snapshots is not None:
        snapshots.start(sim)
    try:
        while sim.remaining > 0:
            n = chunk if snapshots is None else min(chunk, snapshots.steps_to_next(sim))
            c0 = time.time()
            info = call_stoppable(sim.advance, n)
            spent = time.time() - c0
            if snapshots is not None:
                snapshots.after_steps(sim)
            if progress is not None:
                progress(sim.steps, total, info)
            chunk = int(max(1, min(500, n * chunk_seconds / max(spent, 1e-3))))
            if checkpoint is not None and time.time() - last_save >= checkpoint.every_s:
                checkpoint.save(sim, spec, keys, before + time.time() - t0)
                last_save = time.time()
    except (KeyboardInterrupt, SystemExit):
        if checkpoint is not None and sim.steps > 0:
            checkpoint.save(sim, spec, keys, before + time.time() - t0)
        raise
    s = dict(sim.summary())
    hist = {k: np.asarray(v) for k, v in sim.history().items()}
    res = PlateResult(
        cd=s["cd"],
        cl=s["cl"],
        cs=s["cs"],
        power=s["power"],
        pf=s["pf"],
        steps=int(sim.steps),
        dt=float(sim.dt),
        wall_s=before + time.time() - t0,
        setup_s=setup_s,
        from_cache=bool(setup["from_cache"]),
        cells=int(setup["n_cells"]),
        points=int(setup["points"]),
        t_end=float(setup["t_end"]),
        summary=s,
        history=hist,
        setup=setup,
    )
    return res, sim


def write_outputs(out: Path, spec: PlateSpec, res: PlateResult, extra: dict | None = None) -> None:
    """forces.csv (t, C_D, C_L, C_S) and run.json (the case, setup, summary) in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    h = res.history
    table = np.column_stack([h["t"], h["cd"], h["cl"], h["cs"]])
    fmt = {"delimiter": ",", "header": "t,cd,cl,cs", "comments": "", "fmt": "%.10g"}
    write_atomic(out / "forces.csv", lambda f: np.savetxt(f, table, **fmt))
    meta = {
        "case": asdict(spec),
        "result": res.scalars(),
        "summary": res.summary,
        "setup": res.setup,
        "versions": versions(),
        **(extra or {}),
    }
    text = json.dumps(meta, indent=1, default=float)
    write_atomic(out / "run.json", lambda f: f.write(text))


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
