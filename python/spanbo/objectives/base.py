"""What every objective is: named design variables, default bounds, and a call that
returns an :class:`Evaluation`; and the contract every executor keeps,
:func:`evaluate`, which never raises for a failed run."""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from typing import Any

from ..durable import is_disk_error
from ..progress import ProgressFile


@dataclass
class Evaluation:
    """The outcome of one evaluation. ``status`` is "ok" or "failed"; a failed one has
    ``value = None`` and its reason in ``error``. ``info`` holds extra outputs
    (forces, steps, ...) that go into the history."""

    value: float | None
    status: str = "ok"
    error: str = ""
    info: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def failed(cls, reason: str, **info) -> Evaluation:
        return cls(None, "failed", reason, dict(info))


class Objective:
    """Base class. Subclasses set ``names``, ``default_bounds`` and implement
    ``__call__(x: dict[str, float]) -> Evaluation``; they must be picklable so that
    process pools and Dask workers can run them."""

    names: tuple[str, ...] = ()
    default_bounds: tuple[tuple[float, float], ...] = ()
    optimum: float | None = None  # known global maximum, where there is one
    deterministic: bool = True
    # ``__call__(x, progress=callback)`` calls ``callback(done, total, info)`` as it
    # goes (progress.ProgressFile); objectives without steps to count leave it False
    reports_progress: bool = False

    def __call__(self, x: dict[str, float]) -> Evaluation:  # pragma: no cover - interface
        raise NotImplementedError

    def set_threads(self, n: int) -> None:
        """Limit the threads one evaluation may use (default: nothing to limit)."""


def evaluate(objective: Objective, x: dict[str, float], progress: str | None = None) -> Evaluation:
    """Run one evaluation; any exception becomes a failed evaluation with its reason,
    but a write the disk refused (a full disk under a plate's checkpoint or force-system
    cache) is raised: the point is not at fault, so the campaign stops with what it
    wrote intact and evaluates the point again when it resumes.
    ``progress``: the path of its progress file (progress.py), kept while it runs."""
    t0 = time.time()
    pf = ProgressFile(progress) if progress else None
    try:
        if pf is not None and objective.reports_progress:
            ev = objective(x, progress=pf)
        else:
            ev = objective(x)
    except Exception as e:  # noqa: BLE001 - a failed evaluation must not stop the campaign
        if is_disk_error(e):
            raise
        tb = traceback.format_exc(limit=3).strip().splitlines()
        ev = Evaluation.failed(f"{type(e).__name__}: {e}", traceback=" | ".join(tb[-3:]))
    finally:
        if pf is not None:
            pf.close()
    ev.info.setdefault("wall_s", time.time() - t0)
    return ev
