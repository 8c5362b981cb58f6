"""Analytic test problems, all stated as maximisation."""

from __future__ import annotations

import numpy as np

from .base import Evaluation, Objective
from .registry import Build, Kind, NoSettings, register


class _Analytic(Objective):
    """An analytic function ``f(x: (m, d)) -> (m,)`` of the named variables."""

    @staticmethod
    def f(x: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def __call__(self, x):
        return Evaluation(float(self.f(np.array([x[n] for n in self.names]))[0]))


class Cosine(_Analytic):
    """The study's check problem: f = 0.1 (cos 5 pi x1 + cos 5 pi x2) - (x1^2 + x2^2)
    on [-1, 1]^2; global maximum 0.2 at the origin, a grid of local maxima around it."""

    names = ("x1", "x2")
    default_bounds = ((-1.0, 1.0), (-1.0, 1.0))
    optimum = 0.2

    @staticmethod
    def f(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        return 0.1 * np.cos(5 * np.pi * x).sum(axis=1) - (x * x).sum(axis=1)


class Branin(_Analytic):
    """Negated Branin-Hoo on [-5, 10] x [0, 15]; maximum -0.397887 at three points."""

    names = ("x1", "x2")
    default_bounds = ((-5.0, 10.0), (0.0, 15.0))
    optimum = -0.39788735772973816

    @staticmethod
    def f(x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(x)
        a, b, c = 1.0, 5.1 / (4 * np.pi**2), 5 / np.pi
        r, s, t = 6.0, 10.0, 1 / (8 * np.pi)
        x1, x2 = x[:, 0], x[:, 1]
        return -(a * (x2 - b * x1**2 + c * x1 - r) ** 2 + s * (1 - t) * np.cos(x1) + s)


_H3_A = np.array([[3.0, 10, 30], [0.1, 10, 35], [3.0, 10, 30], [0.1, 10, 35]])
_H3_P = 1e-4 * np.array(
    [[3689, 1170, 2673], [4699, 4387, 7470], [1091, 8732, 5547], [381, 5743, 8828]]
)
_H6_A = np.array(
    [
        [10, 3, 17, 3.5, 1.7, 8],
        [0.05, 10, 17, 0.1, 8, 14],
        [3, 3.5, 1.7, 10, 17, 8],
        [17, 8, 0.05, 10, 0.1, 14],
    ]
)
_H6_P = 1e-4 * np.array(
    [
        [1312, 1696, 5569, 124, 8283, 5886],
        [2329, 4135, 8307, 3736, 1004, 9991],
        [2348, 1451, 3522, 2883, 3047, 6650],
        [4047, 8828, 8732, 5743, 1091, 381],
    ]
)
_H_ALPHA = np.array([1.0, 1.2, 3.0, 3.2])


def _hartmann(x, a, p):
    x = np.atleast_2d(x)
    inner = np.einsum("ij,nij->ni", a, (x[:, None, :] - p[None, :, :]) ** 2)
    return np.exp(-inner) @ _H_ALPHA


class Hartmann3(_Analytic):
    """Hartmann-3 (sign flipped to a maximum) on [0, 1]^3; maximum 3.86278 (published),
    3.862779787332662 to float precision at (0.1145889, 0.5556489, 0.8525470) (L-BFGS-B
    from 300 random starts; the 3.86278214782076 sometimes quoted is 2.4e-6 above it,
    and is attained nowhere)."""

    names = ("x1", "x2", "x3")
    default_bounds = ((0.0, 1.0),) * 3
    optimum = 3.862779787332662

    @staticmethod
    def f(x):
        return _hartmann(x, _H3_A, _H3_P)


class Hartmann6(_Analytic):
    """Hartmann-6 (sign flipped to a maximum) on [0, 1]^6; maximum 3.32237."""

    names = tuple(f"x{i}" for i in range(1, 7))
    default_bounds = ((0.0, 1.0),) * 6
    optimum = 3.32236801141551

    @staticmethod
    def f(x):
        return _hartmann(x, _H6_A, _H6_P)


class _MultiFidelity(_Analytic):
    """An analytic problem with levels of fidelity, cheapest first: ``f_level(level,
    x)`` for level 0 .. L - 1 (-1: the top one), ``costs`` per evaluation in units of
    a top-level evaluation. Called like any objective, it evaluates the top level, so
    the single-fidelity optimiser runs on it unchanged."""

    levels: tuple[str, ...] = ()
    costs: tuple[float, ...] = ()

    @classmethod
    def f_level(cls, level: int, x: np.ndarray) -> np.ndarray:  # pragma: no cover
        raise NotImplementedError

    @classmethod
    def f(cls, x):
        return cls.f_level(-1, x)

    def evaluate(self, x, level: int) -> Evaluation:
        """One evaluation of ``x`` (a dict of the named variables) at ``level``."""
        return Evaluation(float(self.f_level(level, np.array([x[n] for n in self.names]))[0]))


def _forrester(x):
    return (6 * x - 2) ** 2 * np.sin(12 * x - 4)


class ForresterMF(_MultiFidelity):
    """Forrester, Sobester and Keane (2007), negated to a maximum on [0, 1]:
    f = -(6x - 2)^2 sin(12x - 4), maximum 6.02074 at x = 0.75725; the cheap level is
    -(0.5 f_F + 10 (x - 0.5) - 5) with f_F the unnegated function. The paper gives no
    cost ratio; spanbo's is 1 : 10."""

    names = ("x",)
    default_bounds = ((0.0, 1.0),)
    optimum = 6.02074005576708
    levels = ("low", "high")
    costs = (0.1, 1.0)

    @classmethod
    def f_level(cls, level, x):
        x = np.atleast_2d(x)[:, 0]
        f = _forrester(x)
        if level in (0, -2):
            return -(0.5 * f + 10 * (x - 0.5) - 5)
        return -f


class BraninMF(_MultiFidelity):
    """Branin with three fidelities, negated like ``branin``: the fidelity-dependent
    coefficients of Kandasamy et al. (2017, BOCA), b(z) = b0 - 0.01 (1 - z),
    c(z) = c0 - 0.1 (1 - z), t(z) = t0 + 0.005 (1 - z), at z = 0, 1/2, 1 (the top level
    is Branin itself, maximum -0.397887); costs 1 : 10 : 100, the ratios of
    Kandasamy et al. (2016, MF-GP-UCB) for three levels."""

    names = Branin.names
    default_bounds = Branin.default_bounds
    optimum = Branin.optimum
    levels = ("z0", "z0.5", "z1")
    costs = (0.01, 0.1, 1.0)

    @classmethod
    def f_level(cls, level, x):
        z = (0.0, 0.5, 1.0)[level]
        x = np.atleast_2d(x)
        b = 5.1 / (4 * np.pi**2) - 0.01 * (1 - z)
        c = 5 / np.pi - 0.1 * (1 - z)
        t = 1 / (8 * np.pi) + 0.005 * (1 - z)
        x1, x2 = x[:, 0], x[:, 1]
        return -((x2 - b * x1**2 + c * x1 - 6.0) ** 2 + 10.0 * (1 - t) * np.cos(x1) + 10.0)


_H3_DELTA = np.array([0.01, -0.01, -0.1, 0.1])


class Hartmann3MF(_MultiFidelity):
    """Hartmann-3 with three fidelities (Kandasamy et al. 2016, MF-GP-UCB): level m of
    M = 3 uses alpha + (M - m) (0.01, -0.01, -0.1, 0.1) in place of alpha (the top
    level is Hartmann-3 itself, maximum 3.86278); costs 1 : 10 : 100, as there."""

    names = Hartmann3.names
    default_bounds = Hartmann3.default_bounds
    optimum = Hartmann3.optimum
    levels = ("m1", "m2", "m3")
    costs = (0.01, 0.1, 1.0)

    @classmethod
    def f_level(cls, level, x):
        shift = (2, 1, 0)[level]
        x = np.atleast_2d(x)
        inner = np.einsum("ij,nij->ni", _H3_A, (x[:, None, :] - _H3_P[None, :, :]) ** 2)
        return np.exp(-inner) @ (_H_ALPHA + shift * _H3_DELTA)


MULTI_FIDELITY = {"forrester-mf": ForresterMF, "branin-mf": BraninMF, "hartmann3-mf": Hartmann3MF}


class AnalyticLevel(Objective):
    """One level (by name) of a multi-fidelity analytic problem as an objective of its
    own: what a multi-fidelity campaign evaluates at that level."""

    def __init__(self, kind: str, level: str):
        cls = MULTI_FIDELITY[kind]
        self.kind, self.level = kind, level
        self.index = cls.levels.index(level)
        self.names, self.default_bounds = cls.names, cls.default_bounds

    def __call__(self, x):
        return MULTI_FIDELITY[self.kind]().evaluate(x, self.index)


ANALYTIC = {
    "cosine": Cosine,
    "branin": Branin,
    "hartmann3": Hartmann3,
    "hartmann6": Hartmann6,
    **MULTI_FIDELITY,
}


def _register(name: str) -> None:
    cls = ANALYTIC[name]

    def build(settings: NoSettings, b: Build) -> Objective:
        if b.level is not None and name in MULTI_FIDELITY:
            return AnalyticLevel(name, b.level)
        return cls()

    def variables(settings: NoSettings):
        return tuple(
            (n, float(lo), float(hi))
            for n, (lo, hi) in zip(cls.names, cls.default_bounds, strict=True)
        )

    register(Kind(name, NoSettings, build, variables=variables, fixed_variables=True))


for _name in ANALYTIC:
    _register(_name)
