"""The noise the ``robust`` preset's GP fits, under each noise prior, against the
noise the observations carry.

    python -m spanbo.benchmarks.noise_fits [--functions NAME ...] [--seeds 0-2]
        [--extra N]

For every function (functions.py) and seed: the suite's design and its observations
(suite.initial_design, the same values every method starts from), plus ``--extra``
scrambled Sobol points of the box observed with the same noise generator (default:
16 in 2-D, 32 above, about a run's worth), maximised as spanbo maximises (-y); the
``robust`` GP fitted to them with ``noise_prior = "low"`` and ``"log-uniform"``. Prints
the fitted noise standard deviation (the GP's standardised, warped units), the
negative log posterior it reached (without the priors' constants, so comparable only
within a prior) and, for a noisy function, the true noise in the same units: the
noise's standard deviation times the warp's slope dz/dy at each observation, the
median over all of them and over the five best.
"""

from __future__ import annotations

import argparse

from spanbo.threads import limit_threads

limit_threads(1, keep=True)  # one thread per process unless told otherwise, before numpy

import numpy as np  # noqa: E402
from scipy.stats import qmc  # noqa: E402

from ..config import OptimizerConfig  # noqa: E402
from ..defaults import PRESETS  # noqa: E402
from ..gp import GaussianProcess  # noqa: E402
from ..settings import NOISE_PRIORS  # noqa: E402
from .functions import PROBLEMS  # noqa: E402
from .suite import initial_design, parse_seeds  # noqa: E402

_FIT = 5413  # purpose of the fit's restarts, beside the seed


def observations(name: str, seed: int, extra: int | None = None):
    """The design and ``extra`` Sobol points of function ``name`` for ``seed``, with
    their observed values (noise included), as spanbo maximises them: x (n, d), -y."""
    p = PROBLEMS[name]
    extra = (16 if p.dim <= 2 else 32) if extra is None else extra
    x0, y0, rng = initial_design(name, seed)
    if extra == 0:
        return x0, -y0
    x1 = qmc.scale(qmc.Sobol(p.dim, seed=seed).random(extra), *p.bounds.T)
    y1 = np.array([p.observe(x, rng) for x in x1])
    return np.vstack([x0, x1]), -np.concatenate([y0, y1])


def fit(name: str, x, y, seed: int, noise_prior: str) -> GaussianProcess:
    """The ``robust`` preset's GP with that noise prior, fitted to (x, y)."""
    keys = {**PRESETS["robust"], "noise_prior": noise_prior}
    settings = OptimizerConfig(**keys).gp_settings()
    rng = np.random.default_rng([seed, _FIT])
    return GaussianProcess(PROBLEMS[name].bounds, settings).fit(x, y, rng)


def true_noise(gp: GaussianProcess, y, noise_sd: float) -> np.ndarray:
    """The observation noise in the GP's working units at each observation y: the
    noise's standard deviation over the slope of the warp's inverse there."""
    z = gp.warp.forward(y)
    return noise_sd / gp.warp.inverse_slope(z)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--functions", nargs="+", default=["branin-noisy", "hartmann6-noisy"])
    ap.add_argument("--seeds", nargs="+", default=["0-2"])
    ap.add_argument("--extra", type=int, default=None)
    a = ap.parse_args(argv)
    if a.extra is not None and a.extra < 0:
        ap.error(f"--extra: {a.extra} is not >= 0")
    for name in a.functions:
        if name not in PROBLEMS:
            ap.error(f"--functions: unknown function {name!r}")
    print("| function | seed | n | noise prior | fitted noise | -log posterior | true noise |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    for name in a.functions:
        for seed in parse_seeds(a.seeds):
            x, y = observations(name, seed, a.extra)
            for prior in NOISE_PRIORS:
                gp = fit(name, x, y, seed, prior)
                truth = "0"
                if PROBLEMS[name].noise_sd:
                    t = true_noise(gp, y, PROBLEMS[name].noise_sd)
                    top = t[np.argsort(y)[-5:]]
                    truth = f"{np.median(t):.3g} (best 5: {np.median(top):.3g})"
                print(
                    f"| {name} | {seed} | {len(y)} | {prior} | {gp.hyper.noise:.3g} | "
                    f"{gp.nll:.1f} | {truth} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
