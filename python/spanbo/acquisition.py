"""Acquisition functions for maximisation (METHOD.md, section 3).

With tau the incumbent (best observed value), z the balance parameter and Phi / phi
the standard normal cdf / pdf:

    PI  = Phi((mu - tau - z) / sigma)
    EI  = (mu - tau - z) Phi(u) + sigma phi(u),  u = (mu - tau - z) / sigma  (0 where sigma = 0)
    UCB = mu + z sigma

The margin z of PI and EI is in the objective's raw units or in units of the
observed standard deviation (``margin_units = "standardised"``); UCB's z multiplies
sigma and has no units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)


def _pdf(u):
    return INV_SQRT_2PI * np.exp(-0.5 * u * u)


@dataclass(frozen=True)
class Acquisition:
    """One portfolio member: ``kind`` in {"PI", "EI", "UCB"} and its balance z."""

    kind: str
    z: float

    @property
    def name(self) -> str:
        return f"{self.kind}{self.z:g}"

    def value(self, mu, sd, tau: float, margin: float = 1.0):
        """Acquisition values for arrays of posterior means and standard deviations.
        ``margin`` converts z to the objective's units (1 for raw units, the output
        standard deviation for standardised ones)."""
        mu = np.asarray(mu, dtype=float)
        sd = np.asarray(sd, dtype=float)
        if self.kind == "UCB":
            return mu + self.z * sd
        imp = mu - tau - self.z * margin
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.where(sd > 0, imp / np.where(sd > 0, sd, 1.0), np.sign(imp) * np.inf)
        if self.kind == "PI":
            return ndtr(u)
        if self.kind == "EI":
            return np.where(
                sd > 0, imp * ndtr(u) + sd * _pdf(np.where(sd > 0, u, 0.0)), np.maximum(imp, 0.0)
            )
        raise ValueError(f"unknown acquisition {self.kind!r}")

    def value_and_grad(self, mu: float, sd: float, dmu, dsd, tau: float, margin: float = 1.0):
        """Value and gradient at one point from the posterior's gradients (chain rule):
        dPI = phi(u) du, du = (dmu - u dsd) / sd; dEI = Phi(u) dmu + phi(u) dsd;
        dUCB = dmu + z dsd."""
        dmu = np.asarray(dmu, dtype=float)
        dsd = np.asarray(dsd, dtype=float)
        if self.kind == "UCB":
            return mu + self.z * sd, dmu + self.z * dsd
        imp = mu - tau - self.z * margin
        if sd <= 0:
            if self.kind == "PI":
                return float(imp > 0), np.zeros_like(dmu)
            return max(imp, 0.0), (dmu if imp > 0 else np.zeros_like(dmu))
        u = imp / sd
        if self.kind == "PI":
            return float(ndtr(u)), _pdf(u) * (dmu - u * dsd) / sd
        if self.kind == "EI":
            return float(imp * ndtr(u) + sd * _pdf(u)), ndtr(u) * dmu + _pdf(u) * dsd
        raise ValueError(f"unknown acquisition {self.kind!r}")


def default_portfolio() -> tuple[Acquisition, ...]:
    """The study's nine members: PI and EI with z = 0, 0.01, 0.1; UCB with z = 1, 1.5, 2."""
    return tuple(
        [Acquisition("PI", z) for z in (0.0, 0.01, 0.1)]
        + [Acquisition("EI", z) for z in (0.0, 0.01, 0.1)]
        + [Acquisition("UCB", z) for z in (1.0, 1.5, 2.0)]
    )
