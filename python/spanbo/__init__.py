"""spanbo: hedged Bayesian optimisation of a spanwise-oscillating flat plate.

The Python API (imported on first use, so ``import spanbo`` stays light):

- :func:`maximize` / :func:`minimize` ``(func, bounds, n_initial=, n_iter=, seed=,
  run_dir=, workers=)``: optimise a Python function; returns a :class:`Result`.
- :class:`Optimizer` ``(bounds)``: the same optimiser driven by hand, ``x = ask()``,
  ``tell(x, y)``.
- :class:`Campaign` ``(objective, run_dir, bounds=...)``: a whole run of a callable or
  a registered objective ("cosine", "branin", "plate", ...), as ``spanbo optimize``
  runs a configuration.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"
__all__ = ["Campaign", "Optimizer", "Result", "maximize", "minimize"]

if TYPE_CHECKING:  # pragma: no cover
    from .api import Campaign, Optimizer, Result, maximize, minimize


def __getattr__(name: str):
    if name in __all__:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'spanbo' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
