"""The configuration `spanbo optimize` runs when given none."""

from __future__ import annotations

DEFAULT_NAME = "cosine"


def default_config() -> dict:
    """The study's check problem: the cosine mixture, a 20-point optimal Latin
    hypercube and 15 hedged iterations."""
    return {
        "seed": 0,
        "objective": {"kind": "cosine"},
        "design": {"initial": 20},
        "optimizer": {"iterations": 15},
    }
