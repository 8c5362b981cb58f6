"""Gaussian-process surrogate (METHOD.md, section 3).

Kernel k(x, x') = sf^2 exp(-|x - x'|^2 / (2 l^2)) (squared exponential, the study's
default) or Matern 5/2, with one length scale or one per dimension (ARD), a constant
prior mean and Gaussian observation noise sigma^2. For m prediction points given n
observations q:

    mean = m* + K*^T (K + sigma^2 I)^-1 (q - m)
    cov  = (K** + sigma^2 I) - K*^T (K + sigma^2 I)^-1 K*

Inputs are scaled to the unit box, outputs standardised (optionally warped first,
warping.py); hyperparameters maximise the log marginal likelihood (ML-II) or, with
``priors``, the log posterior (MAP): log l_d ~ N(sqrt(2) + log(d) / 2, 3) for every
length scale, the prior scaled with the dimension of Hvarfner et al. (2024) that
BoTorch uses by default, and log sigma^2 ~ N(-10, 1) for the noise variance, whose
mode (sigma = 0.0067 standard deviations of the observations) suits a deterministic
objective better than BoTorch's N(-4, 1), which smooths narrow peaks away (L-BFGS-B
with analytic gradients, several restarts). ``noise_prior = "log-uniform"`` drops the
noise's prior (flat in log sigma over its bounds), for a noisy objective: under the
low prior the fitted noise of a noisy one stays at that mode (README, Benchmark
suite). ``length_prior = "shared"`` (with ARD) puts that length-scale prior on the
length scales' common level instead, log l_bar ~ N(sqrt(2) + log(d) / 2, 3), and lets
each deviate from it, log l_d - log l_bar ~ N(0, 1): the level integrated out, the log
length scales are jointly normal with covariance I + 3 11^T, so that a dimension is
made much longer or shorter than the others only when the data ask for it (an
isotropic kernel is its limit of no deviation). ``length_prior = "evidence"`` fits that
model and its limit, one length scale under the level's prior, and keeps the one of
larger marginal likelihood p(y | model), the hyperparameters integrated out by
Laplace's approximation at the fitted mode (``log_evidence``; MacKay 1992, Rasmussen
and Williams 2006, section 5.2): one scale when the dimensions do not differ enough to
pay for d - 1 more parameters. The Cholesky factor is computed with jitter
escalation; no matrix is ever inverted.

With an output warp the GP models the warped observations; ``predict`` and
``predict_with_grad`` give the posterior in working units, y_mean + y_std * z with z
the standardised warped value (the objective's units when there is no warp), which
the acquisitions compare with the incumbent in the same units (``to_work``);
``predict_objective`` maps the posterior back to the objective's units.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.linalg import LinAlgError
from scipy.optimize import minimize

from .linalg import cho_solve_lower, cholesky_lower, solve_lower
from .settings import LENGTH_PRIORS, NOISE_PRIORS, GPSettings
from .warping import OutputWarp

SQRT5 = np.sqrt(5.0)

# Bounds of the hyperparameters, in the scaled space (unit inputs, standardised outputs).
LENGTH_BOUNDS = (1e-2, 1e1)
SIGNAL_BOUNDS = (5e-2, 2e1)
NOISE_BOUNDS = (1e-5, 1.0)

# MAP priors (``GPSettings.priors``): log l ~ N(LENGTH_PRIOR_LOC + log(d) / 2,
# LENGTH_PRIOR_SCALE^2) per length scale; log sigma_n^2 ~ N(NOISE_PRIOR_LOC,
# NOISE_PRIOR_SCALE^2)
LENGTH_PRIOR_LOC = float(np.sqrt(2.0))
LENGTH_PRIOR_SCALE = float(np.sqrt(3.0))
# ``length_prior = "shared"``: the prior above on the common level, and this standard
# deviation of each log length scale about it
LENGTH_DEVIATION_SCALE = 1.0
NOISE_PRIOR_LOC = -10.0
NOISE_PRIOR_SCALE = 1.0
WARPS = ("none", "yeo-johnson")


def _kernel(kind: str, r2: np.ndarray, sf2: float) -> np.ndarray:
    """Kernel from squared scaled distances r2 = sum_d (dx_d / l_d)^2."""
    if kind == "se":
        return sf2 * np.exp(-0.5 * r2)
    r = np.sqrt(np.maximum(r2, 0.0))
    return sf2 * (1.0 + SQRT5 * r + 5.0 / 3.0 * r2) * np.exp(-SQRT5 * r)


def _kernel_dr2(kind: str, r2: np.ndarray, sf2: float) -> np.ndarray:
    """Derivative of the kernel with respect to r2 (finite at r2 = 0 for both kernels)."""
    if kind == "se":
        return -0.5 * sf2 * np.exp(-0.5 * r2)
    r = np.sqrt(np.maximum(r2, 0.0))
    return -5.0 / 6.0 * sf2 * (1.0 + SQRT5 * r) * np.exp(-SQRT5 * r)


def _sqdist(a: np.ndarray, b: np.ndarray, ell: np.ndarray) -> np.ndarray:
    d = (a[:, None, :] - b[None, :, :]) / ell
    return np.einsum("ijk,ijk->ij", d, d)


def kernel_with_grad(
    kind: str, data: np.ndarray, u: np.ndarray, ell: np.ndarray, sf2: float
) -> tuple[np.ndarray, np.ndarray]:
    """The kernel between the points ``data`` (n, d) and one point ``u`` (d,), both in
    the unit box, (n,), and its gradient in ``u``, (n, d)."""
    r2 = _sqdist(data, u[None, :], ell)[:, 0]
    dr2_du = 2.0 * (u[None, :] - data) / ell**2
    return _kernel(kind, r2, sf2), _kernel_dr2(kind, r2, sf2)[:, None] * dr2_du


class PairSquares:
    """The per-dimension squared differences ``(u_id - u_jd)^2`` of one set of inputs,
    ``(d, n, n)``, formed once for the many likelihood evaluations of an ARD fit: each
    evaluation's ``r2`` is then one weighted sum over them and the length scales'
    gradient one contraction with ``dL/dr2``."""

    def __init__(self) -> None:
        self._u: np.ndarray | None = None
        self._sq: np.ndarray | None = None

    def of(self, u: np.ndarray) -> np.ndarray:
        if self._u is not u:
            diff = u.T[:, :, None] - u.T[:, None, :]
            self._u, self._sq = u, diff * diff
        return self._sq

    def r2(self, u: np.ndarray, ell: np.ndarray) -> np.ndarray:
        """``sum_d (u_id - u_jd)^2 / l_d^2``."""
        return np.tensordot(1.0 / (ell * ell), self.of(u), axes=1)

    def length_grads(self, u: np.ndarray, ell: np.ndarray, w_dr2: np.ndarray) -> np.ndarray:
        """``0.5 sum_ij W_ij dK_ij/d log l_d`` for every d, from ``W * dK/dr2``
        (``d r2 / d log l_d = -2 (dx_d / l_d)^2``)."""
        return -np.tensordot(self.of(u), w_dr2, axes=([1, 2], [0, 1])) / (ell * ell)


def robust_cholesky(a: np.ndarray, max_tries: int = 8) -> tuple[np.ndarray, float]:
    """Lower Cholesky factor of a symmetric positive semi-definite matrix, adding
    jitter 1e-10, 1e-9, ... times its mean diagonal until the factorisation succeeds.
    Returns (L, jitter added)."""
    jitter = 0.0
    scale = float(np.mean(np.diag(a))) or 1.0
    for attempt in range(max_tries + 1):
        try:
            return cholesky_lower(a + jitter * np.eye(len(a))), jitter
        except LinAlgError:
            jitter = scale * 10.0 ** (-10 + attempt)
    raise LinAlgError("covariance matrix is not positive definite even with jitter")


@dataclass(frozen=True)
class Hyper:
    """Hyperparameters in scaled space: length scales (per dimension), signal std, noise std."""

    length: tuple[float, ...]
    signal: float
    noise: float


class GaussianProcess:
    """A fitted GP over the box ``bounds`` (shape (d, 2)).

    ``fit(X, y, rng)`` chooses hyperparameters by maximum marginal likelihood;
    ``predict(X)`` returns the posterior mean and standard deviation in the objective's
    units; ``predict_with_grad(x)`` also returns their gradients with respect to x.
    """

    def __init__(self, bounds: np.ndarray, settings: GPSettings | None = None):
        self.bounds = np.asarray(bounds, dtype=float)
        self.settings = settings or GPSettings()
        if self.settings.kernel not in ("se", "matern52"):
            raise ValueError(f"unknown kernel {self.settings.kernel!r}")
        if self.settings.warp not in WARPS:
            raise ValueError(f"unknown warp {self.settings.warp!r}")
        if self.settings.noise_prior not in NOISE_PRIORS:
            raise ValueError(f"unknown noise prior {self.settings.noise_prior!r}")
        if self.settings.length_prior not in LENGTH_PRIORS:
            raise ValueError(f"unknown length prior {self.settings.length_prior!r}")
        self.dim = len(self.bounds)
        self.hyper: Hyper | None = None
        self.theta: np.ndarray | None = None  # the fitted log-hyperparameters
        self.kernel_choice: str | None = None  # "ard" or "one scale", when fitted here
        self.evidences: dict[str, float] = {}  # length_prior = "evidence": both models'
        self._pairs = PairSquares()

    # -- scaling -------------------------------------------------------------------
    def to_unit(self, x: np.ndarray) -> np.ndarray:
        lo, hi = self.bounds[:, 0], self.bounds[:, 1]
        return (np.asarray(x, dtype=float) - lo) / (hi - lo)

    def _span(self) -> np.ndarray:
        return self.bounds[:, 1] - self.bounds[:, 0]

    # -- likelihood ----------------------------------------------------------------
    def _unpack(self, theta: np.ndarray) -> tuple[np.ndarray, float, float]:
        nl = self.dim if self.settings.ard else 1
        ell = np.exp(theta[:nl]) * np.ones(self.dim)
        sf = float(np.exp(theta[nl]))
        sn = float(np.exp(theta[nl + 1])) if self.settings.noise is None else self.settings.noise
        return ell, sf, sn

    def _neg_lml(self, theta: np.ndarray, u: np.ndarray, z: np.ndarray):
        """Negative log marginal likelihood and its gradient in log-parameters."""
        ell, sf, sn = self._unpack(theta)
        n = len(z)
        r2 = self._pairs.r2(u, ell) if self.settings.ard else _sqdist(u, u, ell)
        kmat = _kernel(self.settings.kernel, r2, sf * sf)
        try:
            low, _ = robust_cholesky(kmat + sn * sn * np.eye(n), max_tries=4)
        except LinAlgError:
            return 1e25, np.zeros_like(theta)
        ones = np.ones(n)
        if self.settings.prior_mean == "ml":
            kinv1 = cho_solve_lower(low, ones)
            mean = float(kinv1 @ z / (ones @ kinv1))
        else:
            mean = 0.0
        resid = z - mean
        alpha = cho_solve_lower(low, resid)
        nll = 0.5 * resid @ alpha + np.log(np.diag(low)).sum() + 0.5 * n * np.log(2 * np.pi)
        kinv = cho_solve_lower(low, np.eye(n))
        w = np.outer(alpha, alpha) - kinv  # dL/dK = 0.5 * w
        grad = -self._hyper_grads(u, w, r2, kmat, ell, sf, sn)
        if self.settings.priors:
            penalty, dpen = self.neg_log_prior(theta)
            nll, grad = nll + penalty, grad + dpen
        return nll, grad

    def _hyper_grads(self, u, w, r2, kmat, ell, sf, sn) -> np.ndarray:
        """``0.5 sum_ij W_ij dK_ij / d theta`` for theta = (log l ..., log sf[, log sn]),
        from ``W = alpha alpha^T - K^-1`` (so that ``dL/dK = 0.5 W``)."""
        dr2 = _kernel_dr2(self.settings.kernel, r2, sf * sf)
        if self.settings.ard:
            grads = list(self._pairs.length_grads(u, ell, w * dr2))
        else:
            grads = [0.5 * np.sum(w * dr2 * (-2.0 * r2))]  # d r2 / d log l = -2 r2
        grads.append(0.5 * np.sum(w * 2.0 * kmat))  # d/d log sf
        if self.settings.noise is None:
            grads.append(0.5 * np.trace(w) * 2.0 * sn * sn)  # d/d log sn
        return np.array(grads)

    def neg_log_prior(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """-log p(theta) (up to a constant) of the MAP priors and its gradient, in the
        log-parameters theta = (log l ..., log sf[, log sn])."""
        nl = self.dim if self.settings.ard else 1
        loc = LENGTH_PRIOR_LOC + 0.5 * np.log(self.dim)
        t = np.asarray(theta, dtype=float)
        grad = np.zeros_like(t)
        e = t[:nl] - loc
        if nl > 1 and self.settings.length_prior in ("shared", "evidence"):
            # covariance D I + S 11^T: its inverse is (I - c 11^T) / D, c = S / (D + nl S)
            dev, lev = LENGTH_DEVIATION_SCALE**2, LENGTH_PRIOR_SCALE**2
            c = lev / (dev + nl * lev)
            grad[:nl] = (e - c * e.sum()) / dev
        else:
            grad[:nl] = e / LENGTH_PRIOR_SCALE**2
        pen = 0.5 * float(e @ grad[:nl])
        if self.settings.noise is None and self.settings.noise_prior == "low":
            en = 2.0 * t[nl + 1] - NOISE_PRIOR_LOC  # log sn^2 - loc
            pen += 0.5 * en * en / NOISE_PRIOR_SCALE**2
            grad[nl + 1] = 2.0 * en / NOISE_PRIOR_SCALE**2
        return pen, grad

    def _theta_bounds(self) -> list[tuple[float, float]]:
        nl = self.dim if self.settings.ard else 1
        b = [tuple(np.log(LENGTH_BOUNDS))] * nl + [tuple(np.log(SIGNAL_BOUNDS))]
        if self.settings.noise is None:
            b.append(tuple(np.log(NOISE_BOUNDS)))
        return b

    def fit(
        self,
        x: np.ndarray,
        y: np.ndarray,
        rng: np.random.Generator,
        hyper: Hyper | None = None,
        warp: OutputWarp | None = None,
    ) -> GaussianProcess:
        """Fit to observations (x: (n, d), y: (n,)). With ``hyper`` given the
        hyperparameters are fixed; otherwise they maximise the marginal likelihood
        (or the posterior) from one start at the centre of the bounds plus
        ``restarts`` random ones. ``warp``: the output warp to use (default: the one
        fitted to y, when the settings ask for one)."""
        x = np.atleast_2d(np.asarray(x, dtype=float))
        y = np.asarray(y, dtype=float).ravel()
        if len(x) != len(y) or len(y) == 0:
            raise ValueError("x and y must be non-empty and of the same length")
        self.x_raw, self.y_raw = x, y
        self.u = self.to_unit(x)
        self.y_mean = float(y.mean())
        self.y_std = float(y.std()) if len(y) > 1 and y.std() > 0 else 1.0
        self.warp = None
        if self.settings.warp != "none":
            self.warp = warp or OutputWarp.fit(y)
            # working units are the warp's: a GP refitted with the same warp (the
            # fantasies of pending points) keeps them
            self.y_mean, self.y_std = self.warp.mean, self.warp.std
            z = self.warp.forward(y)
        else:
            z = (y - self.y_mean) / self.y_std
        if hyper is None:
            bounds = self._theta_bounds()
            lo = np.array([b[0] for b in bounds])
            hi = np.array([b[1] for b in bounds])
            starts = [
                np.array(
                    [np.log(0.3)] * (self.dim if self.settings.ard else 1)
                    + [0.0]
                    + ([np.log(1e-2)] if self.settings.noise is None else [])
                )
            ]
            starts += [rng.uniform(lo, hi) for _ in range(self.settings.restarts)]
            best = None
            for t0 in starts:
                res = minimize(
                    self._neg_lml, t0, args=(self.u, z), jac=True, method="L-BFGS-B", bounds=bounds
                )
                if best is None or res.fun < best.fun:
                    best = res
            ell, sf, sn = self._unpack(best.x)
            hyper = Hyper(tuple(float(v) for v in ell), sf, sn)
            self.nll = float(best.fun)
            self.theta, self.z = best.x, z
            self.kernel_choice = "ard" if self.settings.ard else "one scale"
            if self._chooses_by_evidence():
                one = GaussianProcess(self.bounds, replace(self.settings, ard=False))
                one.fit(x, y, rng, warp=self.warp)
                self.evidences = {"ard": self.log_evidence(), "one scale": one.log_evidence()}
                if self.evidences["one scale"] > self.evidences["ard"]:
                    hyper, self.nll, self.theta = one.hyper, one.nll, None
                    self.kernel_choice = "one scale"
        self.hyper = hyper
        self._factor(z)
        return self

    def _chooses_by_evidence(self) -> bool:
        s = self.settings
        return s.priors and s.ard and self.dim > 1 and s.length_prior == "evidence"

    def _log_prior_norm(self, nl: int) -> float:
        """log of the normalising constant of the length scales' prior over ``nl`` log
        length scales (the part of the priors that differs between kernels)."""
        lev = LENGTH_PRIOR_SCALE**2
        if nl > 1 and self.settings.length_prior in ("shared", "evidence"):
            dev = LENGTH_DEVIATION_SCALE**2
            logdet = (nl - 1) * np.log(dev) + np.log(dev + nl * lev)  # of D I + S 11^T
        else:
            logdet = nl * np.log(lev)
        return 0.5 * (nl * np.log(2 * np.pi) + logdet)

    def log_evidence(self, step: float = 1e-4) -> float:
        """log p(y) of the fitted model by Laplace's approximation at its mode theta:
        -U(theta) + (k / 2) log 2 pi - log det(H) / 2, U the negative log posterior
        (the length scales' prior normalised), H its Hessian by central differences of
        U's analytic gradient, k = len(theta). The flat prior of the signal variance
        (and the noise's, which is the same in every model) adds the same constant to
        every model, so it is left out: compare models of one data set and priors."""
        if not self.settings.priors or self.theta is None:
            raise ValueError("log_evidence: a fit of hyperparameters under priors first")
        theta, k = np.asarray(self.theta, dtype=float), len(self.theta)
        nl = self.dim if self.settings.ard else 1
        hess = np.empty((k, k))
        for i in range(k):
            e = np.zeros(k)
            e[i] = step
            hess[i] = (
                self._neg_lml(theta + e, self.u, self.z)[1]
                - self._neg_lml(theta - e, self.u, self.z)[1]
            ) / (2 * step)
        eig = np.linalg.eigvalsh(0.5 * (hess + hess.T))
        eig = np.maximum(eig, 1e-8 * max(1.0, float(np.max(np.abs(eig)))))
        u = self.nll + self._log_prior_norm(nl)
        return float(-u + 0.5 * k * np.log(2 * np.pi) - 0.5 * np.sum(np.log(eig)))

    def _factor_kernel(self) -> None:
        """The fitted hyperparameters' length scales, variances and the Cholesky factor
        of the covariance of the observations (``low``, with the ``jitter`` it took)."""
        h = self.hyper
        self.ell = np.asarray(h.length, dtype=float) * np.ones(self.dim)
        self.sf2 = h.signal**2
        self.sn2 = h.noise**2
        kmat = _kernel(self.settings.kernel, _sqdist(self.u, self.u, self.ell), self.sf2)
        self.low, self.jitter = robust_cholesky(kmat + self.sn2 * np.eye(len(self.u)))

    def _factor(self, z: np.ndarray) -> None:
        self._factor_kernel()
        n = len(z)
        if self.settings.prior_mean == "ml":
            kinv1 = cho_solve_lower(self.low, np.ones(n))
            self.mean_z = float(kinv1 @ z / kinv1.sum())
        else:
            self.mean_z = 0.0
        self.alpha = cho_solve_lower(self.low, z - self.mean_z)

    # -- working units -------------------------------------------------------------
    def to_work(self, y):
        """Observations in the working units of ``predict`` (the identity without a
        warp)."""
        if self.warp is None:
            return y
        return self.y_mean + self.y_std * self.warp.forward(y)

    def from_work(self, v):
        """Working units back to the objective's (the identity without a warp)."""
        if self.warp is None:
            return v
        return self.warp.inverse((np.asarray(v, dtype=float) - self.y_mean) / self.y_std)

    def predict_objective(self, x: np.ndarray):
        """Posterior in the objective's units: without a warp ``predict``'s mean and
        standard deviation; with one, the back-transformed mean (the posterior median)
        and the standard deviation carried through the warp's local slope."""
        mu, sd = self.predict(x)
        if self.warp is None:
            return mu, sd
        z = (mu - self.y_mean) / self.y_std
        return self.from_work(mu), sd * self.warp.inverse_slope(z) / self.y_std

    # -- prediction ----------------------------------------------------------------
    def predict(self, x: np.ndarray, full_cov: bool = False):
        """Posterior mean and standard deviation (or covariance) at x: (m, d), in the
        objective's units. The variance includes the observation noise, as in
        METHOD.md."""
        u = self.to_unit(np.atleast_2d(x))
        ks = _kernel(self.settings.kernel, _sqdist(self.u, u, self.ell), self.sf2)
        mu_z = self.mean_z + ks.T @ self.alpha
        v = solve_lower(self.low, ks)
        mu = self.y_mean + self.y_std * mu_z
        if full_cov:
            kss = _kernel(self.settings.kernel, _sqdist(u, u, self.ell), self.sf2)
            cov = kss + self.sn2 * np.eye(len(u)) - v.T @ v
            return mu, cov * self.y_std**2
        var = self.sf2 + self.sn2 - np.einsum("ij,ij->j", v, v)
        return mu, self.y_std * np.sqrt(np.maximum(var, 1e-300))

    def predict_with_grad(self, x: np.ndarray):
        """Mean, std and their gradients at one point x: (d,) -> (mu, sd, dmu (d,), dsd (d,))."""
        u = self.to_unit(np.asarray(x, dtype=float)[None, :])[0]
        ks, dks = kernel_with_grad(self.settings.kernel, self.u, u, self.ell, self.sf2)
        mu_z = self.mean_z + ks @ self.alpha
        dmu_z = dks.T @ self.alpha
        kinv_ks = cho_solve_lower(self.low, ks)
        var = max(self.sf2 + self.sn2 - ks @ kinv_ks, 1e-300)
        sd_z = np.sqrt(var)
        dvar = -2.0 * dks.T @ kinv_ks
        dsd_z = dvar / (2.0 * sd_z)
        span = self._span()
        return (
            self.y_mean + self.y_std * mu_z,
            self.y_std * sd_z,
            self.y_std * dmu_z / span,
            self.y_std * dsd_z / span,
        )

    @property
    def n(self) -> int:
        return len(self.y_raw)
