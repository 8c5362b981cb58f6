"""Objectives: analytic test problems, an external command, the flow solver's plate and
a Python function, each registered (``registry.KINDS``) with its own settings table;
:func:`make_objective`, the one a configuration names."""

from __future__ import annotations

from pathlib import Path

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
from .command import Command, CommandSettings
from .function import FunctionSettings
from .plate import Plate, PlateSettings
from .registry import KINDS, Build, Kind, NoSettings, register

__all__ = [
    "ANALYTIC",
    "KINDS",
    "MULTI_FIDELITY",
    "AnalyticLevel",
    "Branin",
    "BraninMF",
    "Build",
    "Command",
    "CommandSettings",
    "Cosine",
    "Evaluation",
    "ForresterMF",
    "FunctionSettings",
    "Hartmann3",
    "Hartmann3MF",
    "Hartmann6",
    "Kind",
    "NoSettings",
    "Objective",
    "Plate",
    "PlateSettings",
    "evaluate",
    "make_objective",
    "register",
]


def make_objective(cfg, out: Path | None = None, level: str | None = None) -> Objective:
    """The objective of a configuration (a :class:`~spanbo.config.Config`), built by its
    kind's constructor; ``out``: the run directory, which holds a plate's force-system
    cache and checkpoints; ``level``: one level of ``[fidelity] levels``, evaluated as
    an objective of its own (the plate at that resolution, a command given it as
    ``{fidelity}``)."""
    o = cfg.objective
    run = Path(out) if out is not None else None
    return KINDS[o.kind].build(o.settings, Build(cfg.names, cfg.bounds.tolist(), run, level))
