"""Initial design: an optimal Latin hypercube.

smt's enhanced stochastic evolutionary algorithm (ESE; Jin, Chen and Sudjianto 2005)
minimises the phi_p criterion (p = 10) over Latin hypercubes, which approximates the
maximin distance design.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import pdist
from smt.sampling_methods import LHS


def phi_p(x: np.ndarray, p: float = 10.0) -> float:
    """phi_p = (sum_{i<j} d_ij^-p)^(1/p) of the points x (n, d); smaller is more space-filling."""
    d = pdist(np.asarray(x, dtype=float))
    return float(np.sum(d ** (-p)) ** (1.0 / p))


def optimal_lhs(bounds: np.ndarray, n: int, seed: int, criterion: str = "ese") -> np.ndarray:
    """n points (n, d) of a Latin hypercube over ``bounds`` (d, 2), optimised by
    ``criterion`` ("ese"; or one of smt's others, e.g. "maximin", "center", for comparison)."""
    bounds = np.asarray(bounds, dtype=float)
    if n < 1:
        raise ValueError("the initial design needs at least one point")
    sampler = LHS(xlimits=bounds, criterion=criterion, seed=int(seed))
    return np.asarray(sampler(n), dtype=float)


def random_lhs(bounds: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """A plain (unoptimised) Latin hypercube, for comparison: one point per stratum
    in every dimension, uniformly placed within it."""
    bounds = np.asarray(bounds, dtype=float)
    d = len(bounds)
    u = np.empty((n, d))
    for j in range(d):
        u[:, j] = (rng.permutation(n) + rng.uniform(size=n)) / n
    return bounds[:, 0] + u * (bounds[:, 1] - bounds[:, 0])
