"""Objectives: analytic test problems, an external command, and the flow solver's plate."""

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
from .base import Evaluation, Objective
from .command import Command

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
]
