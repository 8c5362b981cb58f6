"""The optimiser on the study's check problem over many seeds.

    python -m spanbo.benchmarks.cosine_seeds [--seeds 20] [--initial 20] [--iterations 15]
        [--margin-units standardised|raw] [--workers 2]

Prints one row per seed (best value, where, which members were chosen) and the
summary: median, minimum, and how many runs ended below 0.19 (trapped at a local
maximum of the cosine mixture; the global maximum is 0.2 at the origin).
"""

from __future__ import annotations

import argparse
import time
from concurrent.futures import ProcessPoolExecutor

from spanbo.threads import limit_threads

limit_threads(1, keep=True)  # one thread per process unless told otherwise, before numpy

import numpy as np  # noqa: E402

from spanbo.campaign import Campaign  # noqa: E402
from spanbo.config import from_dict  # noqa: E402


def one(seed: int, initial: int, iterations: int, margin: str) -> dict:
    cfg = from_dict(
        {
            "seed": seed,
            "objective": {"kind": "cosine"},
            "design": {"initial": initial},
            "optimizer": {"iterations": iterations, "margin_units": margin},
        }
    )
    t0 = time.time()
    camp = Campaign(cfg, None, progress=False)
    res = camp.run()
    chosen = [camp.members[p.member] for p in camp.opt.history if p.member is not None]
    return {
        "seed": seed,
        "best": res.best_value,
        "x": res.best_x,
        "wall": time.time() - t0,
        "chosen": chosen,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--initial", type=int, default=20)
    ap.add_argument("--iterations", type=int, default=15)
    ap.add_argument("--margin-units", default="standardised", choices=["standardised", "raw"])
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    with ProcessPoolExecutor(a.workers) as pool:
        runs = list(
            pool.map(
                one,
                range(a.seeds),
                [a.initial] * a.seeds,
                [a.iterations] * a.seeds,
                [a.margin_units] * a.seeds,
            )
        )
    print(
        f"cosine mixture, {a.initial}-point design + {a.iterations} iterations, "
        f"margins in {a.margin_units} units"
    )
    print(f"{'seed':>4} {'best':>10} {'x1':>9} {'x2':>9} {'wall_s':>7}  members chosen")
    for r in runs:
        counts = {m: r["chosen"].count(m) for m in dict.fromkeys(r["chosen"])}
        ms = " ".join(f"{m}x{c}" for m, c in counts.items())
        print(
            f"{r['seed']:4d} {r['best']:10.6f} {r['x']['x1']:9.5f} {r['x']['x2']:9.5f} "
            f"{r['wall']:7.2f}  {ms}"
        )
    best = np.array([r["best"] for r in runs])
    print(
        f"median {np.median(best):.6f}  min {best.min():.6f}  max {best.max():.6f}  "
        f"runs below 0.19: {int((best < 0.19).sum())} of {len(best)}"
    )


if __name__ == "__main__":
    main()
