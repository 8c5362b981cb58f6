"""Types of the flow solver's binding (rust/py/src/lib.rs)."""

from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str

class SolverError(RuntimeError):
    """The flow solver stopped: non-finite fields, CFL exceeded, or a failed
    factorisation."""

class Interrupted(RuntimeError):
    """A stop was requested (``request_stop``) before the force-system build
    finished."""

def request_stop() -> None:
    """Asks the simulation running in this process to stop at its next check (between
    the force-system build's batches, between time steps)."""

def clear_stop() -> None:
    """Withdraws a stop request (before the next simulation starts)."""

def case_spec() -> dict[str, Any]:
    """Every plate case parameter by name (``default`` (None where the solver derives
    it), ``min``, ``max``, ``min_open``, ``integer``, ``unit``, ``doc``, ``rule``), and
    ``resolution``:
    ``{"default": str, "choices": {name: h}, "doc": str}``."""

def plate_points(case: dict[str, Any], t: float) -> npt.NDArray[np.float64]:
    """The plate's Lagrangian points of ``case`` at time ``t`` as the solver lays them
    out, in the far field's frame (shifted along z by ``A sin 2kt``): ``(n_span,
    n_chord, 3)``, chord stations fastest; ``reshape(-1, 3)`` is the solver's order.
    ValueError for a case the solver cannot run."""

def machine_probe(dgemm_n: int = 1536, copy_mb: int = 256) -> dict[str, Any]:
    """``dgemm_flops``, ``copy_bytes_per_s``, ``simd``, ``threads``, ``subnormals_flushed``."""

class FactorBuffer:
    def __init__(self, capacity: int = 0) -> None: ...
    def extend(self, chunk: npt.NDArray[np.float64]) -> None: ...
    def __len__(self) -> int: ...

class FactorData:
    def __len__(self) -> int: ...
    def chunk(self, start: int, stop: int) -> npt.NDArray[np.float64]: ...

class PlateSimulation:
    def __init__(
        self,
        case: dict[str, Any],
        factors: list[tuple[str, FactorBuffer | npt.NDArray[np.float64]]] | None = None,
    ) -> None: ...
    @staticmethod
    def keys(case: dict[str, Any]) -> list[str]: ...
    def advance(self, n: int) -> dict[str, float]: ...
    @property
    def steps(self) -> int: ...
    @property
    def remaining(self) -> int: ...
    @property
    def total_steps(self) -> int: ...
    @property
    def time(self) -> float: ...
    @property
    def dt(self) -> float: ...
    def setup_info(self) -> dict[str, Any]: ...
    def history(self) -> dict[str, npt.NDArray[np.float64]]: ...
    def summary(self) -> dict[str, Any]: ...
    def factors(self) -> list[tuple[str, FactorData]]: ...
    def checkpoint(self) -> dict[str, Any]: ...
    def restore(
        self,
        s: npt.NDArray[np.float64],
        n_prev: npt.NDArray[np.float64],
        has_prev: bool,
        time: float,
        step: int,
        t: npt.NDArray[np.float64],
        force: npt.NDArray[np.float64],
    ) -> None: ...
    def step_cost(self) -> dict[str, float]: ...
    def max_divergence(self) -> float: ...
    def axes(self) -> list[npt.NDArray[np.float64]]: ...
    def cell_velocity(self) -> npt.NDArray[np.float64]: ...
