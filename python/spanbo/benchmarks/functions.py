"""Standard test functions for the benchmark suite, each on a box shifted off its
textbook centre.

Every function is stated as in the literature, for minimisation, vectorised over the
rows of ``x`` (m, d). The published optima and minimisers are those of Surjanovic and
Bingham's Virtual Library of Simulation Experiments (VLSE, sfu.ca/~ssurjano), which
cites the original sources; each function's docstring gives them.
``tests/test_benchmark_suite.py`` evaluates every function at its published minimiser
against its published optimum.

The box. Each function runs on its textbook box translated by ``SHIFT`` (a tenth) of
its width in every dimension, towards larger values: the optimum of a function that
is centred on its textbook box (Rastrigin, Griewank) then sits at 0.4 of the width,
and no method gains from a bias toward the centre. The translation keeps the
published minimum the minimum over the new box, since all these functions but one
have their published minimum as their minimum over all of R^d (stated per function)
and the minimiser stays inside (the tests check both). The exception is Eggholder:
its minimum lies on its textbook bound (x1 = 512) and the function goes lower beyond
the textbook box (-1023.6 on the translated box), so its box is the textbook box
with the lower tenth of every side cut off instead; it stays within the textbook box
and its centre moves by a twentieth of the width.

``f_star`` is the minimum to the precision of a float, used for the regret; it agrees
with the published value to the published digits (Styblinski-Tang aside, see there).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..objectives.analytic import _H3_A, _H3_P, _H6_A, _H6_P, _H_ALPHA, Hartmann3

SHIFT = 0.1  # of the box width: the translation of every textbook box (see above)


def branin(x: np.ndarray) -> np.ndarray:
    """Branin (Branin-Hoo; Dixon and Szego 1978), 2-D, textbook box x1 in [-5, 10],
    x2 in [0, 15]. Published minimum f* = 0.397887 at (-pi, 12.275), (pi, 2.275) and
    (9.42478, 2.475) (VLSE). It is the minimum over R^2: the squared term is >= 0 and
    s (1 - t) cos x1 + s >= s t = 10 / (8 pi) = 0.3978873577..., reached where
    cos x1 = -1 and the square vanishes."""
    x = np.atleast_2d(x)
    b, c, t = 5.1 / (4 * np.pi**2), 5 / np.pi, 1 / (8 * np.pi)
    x1, x2 = x[:, 0], x[:, 1]
    return (x2 - b * x1**2 + c * x1 - 6.0) ** 2 + 10.0 * (1 - t) * np.cos(x1) + 10.0


def eggholder(x: np.ndarray) -> np.ndarray:
    """Eggholder, 2-D, textbook box [-512, 512]^2. Published minimum f* = -959.6407 at
    (512, 404.2319) (VLSE), on the textbook bound x1 = 512; lower values exist outside
    the textbook box, so this function's box is cut, not translated (module docstring)."""
    x = np.atleast_2d(x)
    x1, x2 = x[:, 0], x[:, 1]
    return -(x2 + 47) * np.sin(np.sqrt(np.abs(x2 + x1 / 2 + 47))) - x1 * np.sin(
        np.sqrt(np.abs(x1 - (x2 + 47)))
    )


def rastrigin(x: np.ndarray) -> np.ndarray:
    """Rastrigin, d-D, textbook box [-5.12, 5.12]^d. Published minimum f* = 0 at the
    origin (VLSE); 10 d + sum (x_i^2 - 10 cos 2 pi x_i) >= 0 on all of R^d."""
    x = np.atleast_2d(x)
    return 10.0 * x.shape[1] + np.sum(x * x - 10.0 * np.cos(2 * np.pi * x), axis=1)


def six_hump_camel(x: np.ndarray) -> np.ndarray:
    """Six-hump camel, 2-D, textbook box x1 in [-3, 3], x2 in [-2, 2]. Published
    minimum f* = -1.0316 at (0.0898, -0.7126) and (-0.0898, 0.7126) (VLSE; Molga and
    Smutnicki 2005); the function grows like x1^6 / 3 + 4 x2^4, and these are its
    minima over R^2."""
    x = np.atleast_2d(x)
    x1, x2 = x[:, 0], x[:, 1]
    return (4 - 2.1 * x1**2 + x1**4 / 3) * x1**2 + x1 * x2 + (-4 + 4 * x2**2) * x2**2


def hartmann3(x: np.ndarray) -> np.ndarray:
    """Hartmann-3, textbook box [0, 1]^3. Published minimum f* = -3.86278 at
    (0.114614, 0.555649, 0.852547) (VLSE). Every term is a Gaussian well centred in
    the unit box, so moving any coordinate from outside the box toward it lowers every
    term: the minimum over R^3 lies in the unit box. Its value to float precision is
    -3.862779787332662 at (0.1145889, 0.5556489, 0.8525470) (L-BFGS-B from 300
    random starts; the -3.86278214782076 sometimes quoted is 2.4e-6 below it)."""
    x = np.atleast_2d(x)
    inner = np.einsum("ij,nij->ni", _H3_A, (x[:, None, :] - _H3_P[None, :, :]) ** 2)
    return -(np.exp(-inner) @ _H_ALPHA)


def hartmann6(x: np.ndarray) -> np.ndarray:
    """Hartmann-6, textbook box [0, 1]^6. Published minimum f* = -3.32237 at
    (0.20169, 0.150011, 0.476874, 0.275332, 0.311652, 0.6573) (VLSE); like Hartmann-3,
    its minimum over R^6 lies in the unit box."""
    x = np.atleast_2d(x)
    inner = np.einsum("ij,nij->ni", _H6_A, (x[:, None, :] - _H6_P[None, :, :]) ** 2)
    return -(np.exp(-inner) @ _H_ALPHA)


_SHEKEL_BETA = 0.1 * np.array([1.0, 2, 2, 4, 4, 6, 3, 7, 5, 5])
_SHEKEL_C = np.array(
    [
        [4.0, 1, 8, 6, 3, 2, 5, 8, 6, 7],
        [4.0, 1, 8, 6, 7, 9, 3, 1, 2, 3.6],
        [4.0, 1, 8, 6, 3, 2, 5, 8, 6, 7],
        [4.0, 1, 8, 6, 7, 9, 3, 1, 2, 3.6],
    ]
)


def shekel5(x: np.ndarray) -> np.ndarray:
    """Shekel with m = 5 terms, 4-D, textbook box [0, 10]^4. Published minimum
    f* = -10.1532 at (4, 4, 4, 4) (VLSE). Every term is a negative well centred in
    [1, 8]^4, so as for Hartmann the minimum over R^4 lies there."""
    x = np.atleast_2d(x)
    c = _SHEKEL_C[:, :5]
    d2 = np.sum((x[:, :, None] - c[None, :, :]) ** 2, axis=1)
    return -np.sum(1.0 / (d2 + _SHEKEL_BETA[None, :5]), axis=1)


def rosenbrock(x: np.ndarray) -> np.ndarray:
    """Rosenbrock, d-D, textbook box [-5, 10]^d. Published minimum f* = 0 at
    (1, ..., 1) (VLSE); a sum of squares, so the minimum over R^d."""
    x = np.atleast_2d(x)
    return np.sum(100.0 * (x[:, 1:] - x[:, :-1] ** 2) ** 2 + (x[:, :-1] - 1) ** 2, axis=1)


def griewank(x: np.ndarray) -> np.ndarray:
    """Griewank, d-D, textbook box [-600, 600]^d. Published minimum f* = 0 at the
    origin (VLSE); sum x_i^2 / 4000 >= 0 and 1 - prod cos(x_i / sqrt i) >= 0."""
    x = np.atleast_2d(x)
    i = np.arange(1, x.shape[1] + 1)
    return np.sum(x * x, axis=1) / 4000.0 - np.prod(np.cos(x / np.sqrt(i)), axis=1) + 1.0


ST_X = -2.903534027771177  # the root of 4 x^3 - 32 x + 5 = 0 near -2.9
ST_F = -39.16616570377141  # 0.5 (x^4 - 16 x^2 + 5 x) there


def styblinski_tang(x: np.ndarray) -> np.ndarray:
    """Styblinski-Tang, d-D, textbook box [-5, 5]^d. Published minimum
    f* = -39.16599 d at x_i = -2.903534 (VLSE). The function is a sum of one-variable
    quartics, each minimal over R at the root of 4 x^3 - 32 x + 5 = 0 near -2.9035,
    where it is -39.1661657 (``ST_F``): the published -39.16599 is 1.7e-4 above it
    (the value at the published minimiser is -39.16617 to its digits), so the regret
    uses ``ST_F`` d."""
    x = np.atleast_2d(x)
    return 0.5 * np.sum(x**4 - 16.0 * x**2 + 5.0 * x, axis=1)


@dataclass(frozen=True)
class Problem:
    """A test function on its benchmark box, for minimisation.

    ``textbook`` is the literature's box (d, 2); ``bounds`` the box the suite uses
    (translated by ``SHIFT`` of the width, or cut for ``box = "cut"``).
    ``published`` is the optimum as the literature prints it, good to ``tolerance``
    at the published ``minimisers``; ``f_star`` the minimum to float precision, from
    which the regret is measured. ``noise_sd`` > 0 adds Gaussian noise of that
    standard deviation to every observation (the regret stays noise-free)."""

    name: str
    f: Callable[[np.ndarray], np.ndarray]
    textbook: tuple[tuple[float, float], ...]
    published: float
    tolerance: float
    minimisers: tuple[tuple[float, ...], ...]
    f_star: float
    noise_sd: float = 0.0
    box: str = "shift"

    @property
    def dim(self) -> int:
        return len(self.textbook)

    @property
    def bounds(self) -> np.ndarray:
        tb = np.array(self.textbook, dtype=float)
        width = tb[:, 1] - tb[:, 0]
        if self.box == "cut":
            return np.column_stack([tb[:, 0] + SHIFT * width, tb[:, 1]])
        return tb + SHIFT * width[:, None]

    def value(self, x: np.ndarray) -> float:
        """The noise-free value at one point x (d,)."""
        return float(self.f(np.asarray(x, dtype=float)[None, :])[0])

    def observe(self, x: np.ndarray, rng: np.random.Generator) -> float:
        """What an optimiser sees at x: the value, plus noise for a noisy problem."""
        v = self.value(x)
        return v + self.noise_sd * float(rng.standard_normal()) if self.noise_sd else v

    def regret(self, x: np.ndarray) -> float:
        """Simple regret of the point x: f(x) - f*, noise-free."""
        return self.value(x) - self.f_star


def _box(lo: float, hi: float, d: int) -> tuple[tuple[float, float], ...]:
    return ((lo, hi),) * d


_BRANIN = dict(
    f=branin,
    textbook=((-5.0, 10.0), (0.0, 15.0)),
    published=0.397887,
    tolerance=5e-7,
    minimisers=((-np.pi, 12.275), (np.pi, 2.275), (9.42478, 2.475)),
    f_star=10.0 / (8 * np.pi),
)
_HARTMANN6 = dict(
    f=hartmann6,
    textbook=_box(0.0, 1.0, 6),
    published=-3.32237,
    tolerance=5e-6,
    minimisers=((0.20169, 0.150011, 0.476874, 0.275332, 0.311652, 0.6573),),
    f_star=-3.32236801141551,
)

PROBLEMS: dict[str, Problem] = {
    p.name: p
    for p in (
        Problem("branin", **_BRANIN),
        Problem(
            "eggholder",
            eggholder,
            _box(-512.0, 512.0, 2),
            -959.6407,
            5e-5,
            ((512.0, 404.2319),),
            -959.6406627208507,
            box="cut",
        ),
        Problem("rastrigin", rastrigin, _box(-5.12, 5.12, 2), 0.0, 0.0, ((0.0, 0.0),), 0.0),
        Problem(
            "six-hump-camel",
            six_hump_camel,
            ((-3.0, 3.0), (-2.0, 2.0)),
            -1.0316,
            5e-5,
            ((0.0898, -0.7126), (-0.0898, 0.7126)),
            -1.031628453489877,
        ),
        Problem("branin-noisy", **_BRANIN, noise_sd=0.5),
        Problem(
            "hartmann3",
            hartmann3,
            _box(0.0, 1.0, 3),
            -3.86278,
            5e-6,
            ((0.114614, 0.555649, 0.852547),),
            -Hartmann3.optimum,
        ),
        Problem("rosenbrock", rosenbrock, _box(-5.0, 10.0, 4), 0.0, 0.0, ((1.0,) * 4,), 0.0),
        Problem(
            "shekel5",
            shekel5,
            _box(0.0, 10.0, 4),
            -10.1532,
            5e-5,
            ((4.0,) * 4,),
            -10.153199679058226,
        ),
        Problem("griewank", griewank, _box(-600.0, 600.0, 4), 0.0, 0.0, ((0.0,) * 4,), 0.0),
        Problem(
            "styblinski-tang",
            styblinski_tang,
            _box(-5.0, 5.0, 5),
            -39.16599 * 5,
            2e-4 * 5,
            ((-2.903534,) * 5,),
            ST_F * 5,
        ),
        Problem("hartmann6", **_HARTMANN6),
        Problem("hartmann6-noisy", **_HARTMANN6, noise_sd=0.05),
    )
}
