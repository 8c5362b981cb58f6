"""Objectives: analytic test problems, an external command, and the flow solver's plate;
:func:`make_objective`, the one a configuration names."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..exits import ConfigError
from .analytic import (
    ANALYTIC,
    MULTI_FIDELITY,
    AnalyticLevel,
    Branin,
    BraninMF,
    Cosine,
    ForresterMF,
    Hartmann3,
    Hartmann3MF,
    Hartmann6,
)
from .base import Evaluation, Objective, evaluate
from .command import Command
from .plate import Plate

__all__ = [
    "ANALYTIC",
    "MULTI_FIDELITY",
    "AnalyticLevel",
    "Branin",
    "BraninMF",
    "Command",
    "Cosine",
    "Evaluation",
    "ForresterMF",
    "Hartmann3",
    "Hartmann3MF",
    "Hartmann6",
    "Objective",
    "Plate",
    "evaluate",
    "make_objective",
]


def make_objective(cfg, out: Path | None = None, level: str | None = None) -> Objective:
    """The objective of a configuration (a :class:`~spanbo.config.Config`); ``out``:
    the run directory, which holds a plate's force-system cache and checkpoints;
    ``level``: one level of ``[fidelity] levels``, evaluated as an objective of its own
    (the plate at that resolution, a command given it as ``{fidelity}``)."""
    o = cfg.objective
    if level is not None and o.kind in MULTI_FIDELITY:
        return AnalyticLevel(o.kind, level)
    if o.kind in ANALYTIC:
        return ANALYTIC[o.kind]()
    if o.kind == "command":
        return Command(
            o.command,
            cfg.names,
            cfg.bounds.tolist(),
            key=o.key,
            timeout=o.timeout or None,
            shell=o.shell,
            workdir=o.workdir or None,
            sense=o.sense,
            fields=None if level is None else {"fidelity": level},
        )
    if o.kind == "plate":
        run = Path(out).resolve() if out is not None else None
        return Plate.from_config(
            o if level is None else dataclasses.replace(o, resolution=level),
            cfg.bounds.tolist(),
            str(run / "ib-cache") if run else None,
            str(run / "checkpoints") if run else None,
        )
    if o.kind == "python":
        raise ConfigError(
            f"objective.kind: 'python' ({o.function}): a campaign of a Python function "
            "runs from Python, which passes the function (spanbo.Campaign, spanbo.maximize)"
        )
    raise ConfigError(f"objective.kind: unknown objective {o.kind!r}")
