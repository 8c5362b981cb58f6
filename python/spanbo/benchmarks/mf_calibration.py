"""Calibration of the multi-fidelity GP's top level on the analytic problems.

    python -m spanbo.benchmarks.mf_calibration [--problems forrester-mf:30 branin-mf:10]
        [--budget 10] [--near-low 2]

For every problem and seed 0 .. n - 1: the nested initial design of a run at budget C
(mf_loop.initial_sizes), plus ``--near-low`` top-level points scattered (3% of the box)
around the cheapest level's maximum (best of 20000 random points), where a campaign
whose cheap level leads it puts its first top-level points; the multi-fidelity GP
(mfgp.py) fitted to every level's values; the top level's z-scores (truth less mean,
over the standard deviation) at 1000 random points. Prints, over the seeds: the
coverage of the 2-sd interval (median, mean, min; 0.954 when calibrated), its mean over
the tenth of the points with the largest true values, the median rms z (1 when
calibrated) and |z| at the best of the 1000 points (median, and how often above 2).
"""

from __future__ import annotations

import argparse

import numpy as np

from spanbo.mf_loop import initial_sizes, nested_design
from spanbo.mfgp import MultiFidelityGP
from spanbo.objectives import MULTI_FIDELITY


def scores(kind: str, seed: int, budget: float, near_low: int) -> tuple[float, ...]:
    """(2-sd coverage, top-decile coverage, rms z, |z| at the best point) of one seed."""
    prob = MULTI_FIDELITY[kind]()
    b = np.asarray(prob.default_bounds, dtype=float)
    span = b[:, 1] - b[:, 0]
    levels = len(prob.levels)
    xs = nested_design(b, initial_sizes(len(b), budget, levels), seed)
    rng = np.random.default_rng(1000 + seed)
    if near_low:
        xc = b[:, 0] + rng.uniform(size=(20000, len(b))) * span
        xl = xc[np.argmax(prob.f_level(0, xc))]
        near = xl + 0.03 * span * rng.standard_normal((near_low, len(b)))
        xs[-1] = np.vstack([xs[-1], np.clip(near, b[:, 0], b[:, 1])])
    ys = [np.asarray(prob.f_level(lev, x)) for lev, x in enumerate(xs)]
    xt = b[:, 0] + rng.uniform(size=(1000, len(b))) * span
    yt = prob.f_level(levels - 1, xt)
    mu, sd = MultiFidelityGP(b, levels).fit(xs, ys, np.random.default_rng(seed)).predict(xt)
    z = (yt - mu) / sd
    top = yt >= np.quantile(yt, 0.9)
    return (
        float(np.mean(np.abs(z) < 2)),
        float(np.mean(np.abs(z[top]) < 2)),
        float(np.sqrt(np.mean(z * z))),
        float(abs(z[np.argmax(yt)])),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="+", default=["forrester-mf:30", "branin-mf:10"])
    ap.add_argument("--budget", type=float, default=10.0)
    ap.add_argument("--near-low", type=int, default=2)
    a = ap.parse_args()
    for item in a.problems:
        kind, _, n = item.partition(":")
        r = np.array([scores(kind, s, a.budget, a.near_low) for s in range(int(n or 10))])
        print(
            f"{kind} C = {a.budget:g}, +{a.near_low} near the cheap maximum, {len(r)} seeds: "
            f"2-sd coverage median {np.median(r[:, 0]):.3f} mean {np.mean(r[:, 0]):.3f} "
            f"min {r[:, 0].min():.3f}; top tenth {np.mean(r[:, 1]):.3f}; "
            f"rms z median {np.median(r[:, 2]):.2f}; |z| at the best point median "
            f"{np.median(r[:, 3]):.2f}, above 2 in {np.mean(r[:, 3] > 2):.2f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
