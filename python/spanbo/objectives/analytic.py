"""Analytic test problems, all stated as maximisation."""

from __future__ import annotations

import numpy as np

from .base import Evaluation, Objective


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
    """Hartmann-3 (sign flipped to a maximum) on [0, 1]^3; maximum 3.86278."""

    names = ("x1", "x2", "x3")
    default_bounds = ((0.0, 1.0),) * 3
    optimum = 3.86278214782076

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


ANALYTIC = {"cosine": Cosine, "branin": Branin, "hartmann3": Hartmann3, "hartmann6": Hartmann6}
