"""The optimiser's settings that a configuration builds: the surrogate's
(:class:`GPSettings`, used by gp.py) and the maximiser's (:class:`MaximiserSettings`,
used by optim.py). Plain dataclasses without scipy, so that the configuration layer
imports them alone; the modules that run the optimiser import the heavy libraries."""

from __future__ import annotations

from dataclasses import dataclass

# the noise prior under ``priors``: "low", gp.py's log-normal; "log-uniform", flat in
# log sigma_n over the noise bounds (the noise by maximum likelihood, the length scales MAP)
NOISE_PRIORS = ("low", "log-uniform")
# the length scales' prior under ``priors`` with ARD: "independent", gp.py's log-normal
# on each; "shared", the same log-normal on their common level and each deviating from
# it; "evidence", the shared prior's fit or one length scale (the shared prior without
# deviation), whichever has the larger marginal likelihood (Laplace's approximation)
LENGTH_PRIORS = ("independent", "shared", "evidence")


@dataclass(frozen=True)
class GPSettings:
    """Model choices. ``kernel`` is ``"se"`` or ``"matern52"``; ``prior_mean`` is
    ``"data"`` (the sample mean, zero after standardisation) or ``"ml"`` (the constant
    that maximises the likelihood, the generalised-least-squares estimate)."""

    kernel: str = "se"
    ard: bool = False
    restarts: int = 5
    prior_mean: str = "data"
    noise: float | None = None  # fixed noise standard deviation in scaled units; None = fitted
    priors: bool = False  # MAP with the priors above instead of ML-II
    warp: str = "none"  # output warp: "none" or "yeo-johnson"
    noise_prior: str = "low"  # under priors: "low" or "log-uniform" (NOISE_PRIORS)
    length_prior: str = "independent"  # under priors with ARD: LENGTH_PRIORS


@dataclass(frozen=True)
class MaximiserSettings:
    """``raw_samples`` quasi-random points (a power of two), ``starts`` local searches,
    ``duplicate_tol`` the smallest distance (in the unit box) a candidate keeps from
    any point already evaluated or pending."""

    raw_samples: int = 1024
    starts: int = 5
    duplicate_tol: float = 1e-4
