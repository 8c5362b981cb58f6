"""Objectives: analytic test problems, an external command, and the flow solver's plate."""

from .analytic import ANALYTIC, Branin, Cosine, Hartmann3, Hartmann6
from .base import Evaluation, Objective
from .command import Command

__all__ = [
    "ANALYTIC",
    "Branin",
    "Command",
    "Cosine",
    "Evaluation",
    "Hartmann3",
    "Hartmann6",
    "Objective",
]
