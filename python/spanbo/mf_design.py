"""The size of a multi-fidelity campaign's nested initial design and its cost, for
the configuration (which checks that the budget holds the design) and for mf_loop."""

from __future__ import annotations

import numpy as np


def initial_sizes(dim: int, budget: float, levels: int) -> tuple[int, ...]:
    """Points of the nested initial design per level, cheapest first: the top level gets
    d + 1 points but at most a quarter of the budget, and never fewer than 3 (enough to
    estimate rho and the constant with a residual); the cheapest 10 d; the levels
    between them are geometric. For 2 levels and d = 1: 10 and 3."""
    top = max(3, min(dim + 1, int(budget // 4)))
    low = max(10 * dim, top)
    if levels == 1:
        return (top,)
    sizes = np.geomspace(low, top, levels)
    return tuple(int(round(s)) for s in sizes)


def design_cost(dim: int, budget: float, costs, initial: tuple[int, ...] | None = None) -> float:
    """The cost of the nested initial design in top-level evaluations, given the
    relative ``costs`` per level (cheapest first; normalised by the top one)."""
    sizes = initial or initial_sizes(dim, budget, len(costs))
    return sum(n * float(c) / float(costs[-1]) for n, c in zip(sizes, costs, strict=True))
