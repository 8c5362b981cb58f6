"""What every objective is: named design variables, default bounds, and an
``evaluate`` that returns an :class:`Evaluation` (never raises for a failed run)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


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
