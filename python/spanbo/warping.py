"""Output warping: a Yeo-Johnson power transform of the observations before the GP
sees them (as in HEBO, Cowen-Rivers et al. 2022).

Values far below the optimum stretch the standardised output, and a stationary GP
fitted to them smooths the narrow peaks a maximiser is after. The Yeo-Johnson
transform (Yeo and Johnson 2000) with the power lambda of maximum likelihood under a
normal model makes the observations closer to normal: for a long lower tail
lambda > 1, which compresses the tail and spreads the values near the top. The
observations are standardised first, the transformed values standardised again, so
the map is y -> (psi_lambda((y - m) / s) - m_w) / s_w, monotone increasing and
invertible in closed form.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.stats import yeojohnson, yeojohnson_llf

# the power's search interval: within it psi maps the real line onto the real line
# (for lambda > 2 the negative side is bounded below by 1 / (2 - lambda), for
# lambda < 0 the positive side above by -1 / lambda), so every value a GP predicts
# in warped units has an inverse; lambda = 2 turns a long lower tail logarithmic
LAMBDA_BOUNDS = (0.0, 2.0)


def yj(x: np.ndarray, lam: float) -> np.ndarray:
    """psi_lambda(x): ((x + 1)^lam - 1) / lam for x >= 0, -((1 - x)^(2 - lam) - 1) /
    (2 - lam) for x < 0 (logarithms at lam = 0 and lam = 2)."""
    return np.asarray(yeojohnson(np.asarray(x, dtype=float), lam), dtype=float)


def yj_inverse(w: np.ndarray, lam: float) -> np.ndarray:
    """The inverse of :func:`yj` (psi is increasing, so w >= 0 exactly where x >= 0)."""
    w = np.asarray(w, dtype=float)
    out = np.empty_like(w)
    pos = w >= 0
    # (1 + lam w)^(1 / lam) - 1 and 1 - (1 - (2 - lam) w)^(1 / (2 - lam)), through
    # log1p / expm1 so that lambda near 0 or 2 loses no digits
    if abs(lam) < 1e-12:
        out[pos] = np.expm1(w[pos])
    else:
        out[pos] = np.expm1(np.log1p(np.maximum(lam * w[pos], -1.0)) / lam)
    neg = ~pos
    b = 2.0 - lam
    if abs(b) < 1e-12:
        out[neg] = -np.expm1(-w[neg])
    else:
        out[neg] = -np.expm1(np.log1p(np.maximum(-b * w[neg], -1.0)) / b)
    return out


@dataclass(frozen=True)
class OutputWarp:
    """y -> (psi_lambda((y - mean) / std) - w_mean) / w_std, fitted by :meth:`fit`."""

    mean: float
    std: float
    lam: float
    w_mean: float
    w_std: float

    @classmethod
    def fit(cls, y: np.ndarray) -> OutputWarp:
        """The transform of maximum likelihood for the observations ``y`` (n,)."""
        y = np.asarray(y, dtype=float).ravel()
        mean = float(y.mean())
        std = float(y.std()) if len(y) > 1 and y.std() > 0 else 1.0
        x = (y - mean) / std
        if len(y) < 3 or np.ptp(x) == 0:
            lam = 1.0  # the identity
        else:
            res = minimize_scalar(
                lambda lam: -yeojohnson_llf(lam, x),
                bounds=LAMBDA_BOUNDS,
                method="bounded",
                options={"xatol": 1e-6},
            )
            lam = float(res.x)
        w = yj(x, lam)
        w_std = float(w.std()) if len(w) > 1 and w.std() > 0 else 1.0
        return cls(mean, std, lam, float(w.mean()), w_std)

    def forward(self, y: np.ndarray) -> np.ndarray:
        """Standardised warped values of observations y."""
        x = (np.asarray(y, dtype=float) - self.mean) / self.std
        return (yj(x, self.lam) - self.w_mean) / self.w_std

    def inverse(self, z: np.ndarray) -> np.ndarray:
        """Observation units of standardised warped values z."""
        w = np.asarray(z, dtype=float) * self.w_std + self.w_mean
        return self.mean + self.std * yj_inverse(w, self.lam)

    def inverse_slope(self, z: np.ndarray) -> np.ndarray:
        """d inverse / dz: the local scale that turns a standard deviation in warped
        units into one in observation units."""
        w = np.asarray(z, dtype=float) * self.w_std + self.w_mean
        x = yj_inverse(w, self.lam)
        # dpsi/dx = (x + 1)^(lam - 1) for x >= 0, (1 - x)^(1 - lam) for x < 0
        dpsi = np.where(
            x >= 0,
            np.power(np.abs(x) + 1.0, self.lam - 1.0),
            np.power(1.0 + np.abs(x), 1.0 - self.lam),
        )
        return self.std * self.w_std / dpsi
