"""Wall time of one campaign with 1 and with W workers at the same thread budget per
evaluation (each evaluation uses ``--threads`` solver threads in both runs).

    python -m spanbo.benchmarks.parallel CONFIG.toml [--workers 2] [--threads 1]
        [--initial N] [--iterations N] [--out DIR]

``--initial`` / ``--iterations`` shorten the campaign (defaults: the config's). Prints
the wall time of each run, the speed-up, and both runs' best points.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")


def run(raw: dict, workers: int, threads: int, out: Path) -> tuple[float, object]:
    from spanbo.campaign import Campaign
    from spanbo.config import from_dict
    from spanbo.executors import make_executor

    raw = {
        **raw,
        "executor": {
            **raw.get("executor", {}),
            "kind": "local",
            "workers": workers,
            "threads": threads,
        },
        "plots": {**raw.get("plots", {}), "enabled": False},
    }
    cfg = from_dict(raw)
    t0 = time.time()
    res = Campaign(cfg, out, progress=False).run(make_executor(cfg))
    return time.time() - t0, res


def main() -> None:
    import tomllib

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--initial", type=int)
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--out", default="runs/parallel-bench")
    a = ap.parse_args()
    raw = tomllib.loads(Path(a.config).read_text())
    if a.initial:
        raw.setdefault("design", {})["initial"] = a.initial
    if a.iterations is not None:
        raw.setdefault("optimizer", {})["iterations"] = a.iterations
    out = Path(a.out)
    if out.exists() and any(out.iterdir()):
        raise SystemExit(f"error: --out: {out} is not empty")
    # both runs share one force-system cache, built by the first run's first evaluation
    raw.setdefault("objective", {})["cache_dir"] = str((out / "ib-cache").resolve())
    t1, r1 = run(raw, 1, a.threads, out / "workers1")
    tw, rw = run(raw, a.workers, a.threads, out / f"workers{a.workers}")
    n = r1.evaluations
    print(f"{a.config}: {n} evaluations, {a.threads} solver thread(s) per evaluation")
    print(f"workers = 1: {t1:.1f} s (best {r1.best_value:.4f} at {r1.best_x})")
    print(f"workers = {a.workers}: {tw:.1f} s (best {rw.best_value:.4f} at {rw.best_x})")
    print(f"speed-up: {t1 / tw:.2f}x")


if __name__ == "__main__":
    main()
