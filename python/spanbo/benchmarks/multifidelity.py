"""Multi-fidelity against single-fidelity optimisation on the analytic problems.

    python -m spanbo.benchmarks.multifidelity [--problems branin-mf hartmann3-mf]
        [--budgets 10 20] [--seeds 20] [--workers 2] [--records FILE.jsonl]
        [--modes mf sf] [--noise SIGMA] [--table-only]

For every problem, budget C (in top-level evaluations) and seed 0 .. seeds - 1: one
multi-fidelity run at budget C (mf_loop.py) and one single-fidelity run of 3 C
top-level evaluations (loop.py, the initial design included). Prints the median and
90th percentile of the top-level regret (the global maximum less the top-level value
at the recommended point) and whether the median at C is at most the single-fidelity
median at 3 C. ``--records`` appends one JSON line per run as it finishes, and a run
already in those files is not run again (the table includes it), so a stopped
benchmark continues where it was;
``--modes`` runs only the multi-fidelity (mf) or single-fidelity (sf) half;
``--noise`` fixes the noise standard deviation of both halves' surrogates (every
level's), in standardised units, as ``optimizer.noise`` does (0, the default: fitted),
and is recorded with each run (``noise``), the table holding the runs of that value;
``--table-only`` prints the table from such files without running anything.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed

from spanbo.threads import limit_threads

limit_threads(1, keep=True)  # one thread per process unless told otherwise, before numpy

import numpy as np  # noqa: E402

from spanbo.config import MAX_NOISE  # noqa: E402
from spanbo.mf_campaign import run_single_fidelity  # noqa: E402
from spanbo.mf_loop import run_multi_fidelity  # noqa: E402
from spanbo.provenance import cpu_model  # noqa: E402

SF_FACTOR = 3


def one(kind: str, budget: int, mode: str, seed: int, noise: float) -> dict:
    if mode == "mf":
        r = run_multi_fidelity(kind, float(budget), seed, noise=noise)
    else:
        r = run_single_fidelity(kind, SF_FACTOR * budget, seed, noise=noise)
    key = {"problem": kind, "budget": budget, "mode": mode, "seed": seed, "noise": noise}
    return {**r, **key, "cpu": cpu_model()}


def noise_of(run: dict) -> float:
    """A record's fixed noise (records made before ``--noise`` existed: fitted, 0)."""
    return float(run.get("noise", 0.0))


def read_records(paths) -> list[dict]:
    """The runs recorded in ``paths`` (JSON lines; a missing file holds none)."""
    runs = []
    for path in paths:
        if os.path.exists(path):
            with open(path) as f:
                runs += [json.loads(line) for line in f if line.strip()]
    return runs


def table(runs: list[dict], problems, budgets) -> list[str]:
    lines = [
        f"{'problem':<14} {'C':>3}  {'MF regret at C: median':>22} {'p90':>9}  "
        f"{'SF regret at 3C: median':>23} {'p90':>9}  {'MF evals (per level)':<22} MF <= SF",
    ]
    for kind in problems:
        for c in budgets:
            mf = [
                r for r in runs if r["problem"] == kind and r["budget"] == c and r["mode"] == "mf"
            ]
            sf = [
                r for r in runs if r["problem"] == kind and r["budget"] == c and r["mode"] == "sf"
            ]
            if not mf or not sf:
                continue
            rm = np.array([r["regret"] for r in mf])
            rs = np.array([r["regret"] for r in sf])
            per = np.median([list(r["evaluations_per_level"].values()) for r in mf], axis=0)
            ok = np.median(rm) <= np.median(rs)
            lines.append(
                f"{kind:<14} {c:>3}  {np.median(rm):22.3g} {np.percentile(rm, 90):9.3g}  "
                f"{np.median(rs):23.3g} {np.percentile(rs, 90):9.3g}  "
                f"{' / '.join(f'{v:g}' for v in per):<22} {'yes' if ok else 'NO'}"
                f"  ({len(mf)}+{len(sf)} runs)"
            )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--problems", nargs="+", default=["branin-mf", "hartmann3-mf"])
    ap.add_argument("--budgets", nargs="+", type=int, default=[10, 20])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--records", nargs="+", default=None, help="the first one is appended to")
    ap.add_argument("--modes", nargs="+", default=["mf", "sf"], choices=["mf", "sf"])
    ap.add_argument("--noise", type=float, default=0.0, help="fixed noise std; 0 = fitted")
    ap.add_argument("--table-only", action="store_true")
    a = ap.parse_args()
    if not 0 <= a.noise <= MAX_NOISE:
        ap.error(f"--noise: must be in [0, {MAX_NOISE:g}], got {a.noise!r}")
    runs = [r for r in read_records(a.records or []) if noise_of(r) == a.noise]
    if a.table_only:
        print("\n".join(table(runs, a.problems, a.budgets)))
        return
    done = {(r["problem"], r["budget"], r["mode"], r["seed"]) for r in runs}
    tasks = [
        (kind, c, mode, seed, a.noise)
        for c in a.budgets
        for kind in a.problems
        for seed in range(a.seeds)
        for mode in a.modes
        if (kind, c, mode, seed) not in done
    ]
    t0 = time.time()
    with ProcessPoolExecutor(a.workers) as pool:
        futures = [pool.submit(one, *t) for t in tasks]
        for fut in as_completed(futures):
            r = fut.result()
            runs.append(r)
            if a.records:
                with open(a.records[0], "a") as f:
                    f.write(json.dumps(r) + "\n")
    wall = time.time() - t0
    print(
        f"top-level regret over seeds 0..{a.seeds - 1}: multi-fidelity at budget C against "
        f"single-fidelity at {SF_FACTOR} C (top-level evaluations); wall {wall:.0f} s, "
        f"{a.workers} workers" + (f", noise fixed at {a.noise:g}" if a.noise else "")
    )
    for line in table(runs, a.problems, a.budgets):
        print(line)


if __name__ == "__main__":
    main()
