"""Wall time of one campaign with 1 and with W workers at the same thread budget per
evaluation (each evaluation uses ``--threads`` solver threads in both runs).

    python -m spanbo.benchmarks.parallel CONFIG.toml [--workers 2] [--threads 1]
        [--initial N] [--iterations N] [--out DIR] [--only 1|W]

``--initial`` / ``--iterations`` shorten the campaign (defaults: the config's). Each run
goes to OUT/workersN and leaves its record in OUT/workersN.json (wall time, evaluations,
best point, versions); ``--only N`` runs just one of the two into the same OUT. Prints
each run's wall time and, once both records are there and describe the same campaign,
the speed-up and its three factors (``--compare`` prints them again from OUT alone):

    speed-up = W x (occupancy_W / occupancy_1) x (eval time_1 / eval time_W)

where the occupancy is the summed evaluation wall time over W x the campaign's wall
time (what the driver's own work and waiting cost) and the eval-time ratio is the
summed evaluation wall time of the two runs (what sharing the machine costs each
evaluation). The initial designs of the two runs are the same points, so their
per-point time ratio is the drift check: it is the cost of running two at once plus
any change of the machine's speed between the runs (median 0.98 for the pair in
``docs/runs/parallel-bench``). Run the two back to back on an otherwise idle
machine: on shared virtual machines the speed of a core drifts over hours (the same
quick evaluation has taken 58 to 164 s on one machine in one day), so runs from
different sittings do not compare.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import tomllib
from pathlib import Path

from spanbo.threads import limit_threads

limit_threads(1, keep=True)  # one thread per process unless told otherwise, before numpy

from spanbo.campaign import Campaign  # noqa: E402
from spanbo.config import from_dict  # noqa: E402
from spanbo.durable import write_atomic  # noqa: E402
from spanbo.executors import make_executor  # noqa: E402
from spanbo.history import as_float, read_rows  # noqa: E402
from spanbo.provenance import cpu_model, versions  # noqa: E402


def run(raw: dict, workers: int, threads: int, out: Path) -> tuple[float, object]:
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
    res = Campaign(cfg, out, progress=False).run(make_executor(cfg, out))
    return time.time() - t0, res


def _fail(message: str) -> None:
    """Bad input: one line on stderr, exit code 2."""
    print(message, file=sys.stderr)
    raise SystemExit(2)


def _record(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _evals(run_dir: Path) -> list[dict]:
    """Each evaluation's phase, point (the columns between iteration and objective) and
    wall time."""
    rows = read_rows(run_dir / "history.csv")
    if not rows:
        return []
    cols = list(rows[0])
    names = cols[cols.index("iteration") + 1 : cols.index("objective")]
    return [
        {
            "phase": r["phase"],
            "x": tuple(r[n] for n in names),
            "wall_s": as_float(r["wall_s"]) or 0.0,
        }
        for r in rows
    ]


def compare(out: Path, workers: int) -> dict | None:
    """Print the speed-up of OUT's two records and its factors; None if they do not compare."""
    one, many = _record(out / "workers1.json"), _record(out / f"workers{workers}.json")
    if not (one and many):
        return None
    same = all(one[k] == many[k] for k in ("raw", "threads"))
    if not same or one["evaluations"] != many["evaluations"]:
        print("the two records describe different campaigns: no speed-up")
        return None
    e1, ew = _evals(out / "workers1"), _evals(out / f"workers{workers}")
    s1, sw = sum(e["wall_s"] for e in e1), sum(e["wall_s"] for e in ew)
    occ1, occw = s1 / one["wall_s"], sw / (workers * many["wall_s"])
    t1 = {e["x"]: e["wall_s"] for e in e1 if e["phase"] == "initial"}
    ratios = [e["wall_s"] / t1[e["x"]] for e in ew if e["phase"] == "initial" and t1.get(e["x"])]
    res = {
        "speed_up": one["wall_s"] / many["wall_s"],
        "occupancy_1": occ1,
        f"occupancy_{workers}": occw,
        "eval_time_ratio": s1 / sw,
        "design_points": len(ratios),
        "design_ratio_median": statistics.median(ratios) if ratios else None,
        "design_ratio_min": min(ratios) if ratios else None,
        "design_ratio_max": max(ratios) if ratios else None,
    }
    print(
        f"{one['config']}: {one['evaluations']} evaluations, {one['threads']} solver thread(s) each"
    )
    print(
        f"workers = 1: {one['wall_s']:.1f} s (finished {one.get('finished', '?')}); "
        f"workers = {workers}: {many['wall_s']:.1f} s (finished {many.get('finished', '?')})"
    )
    print(
        f"occupancy: {occ1:.3f} with 1 worker, {occw:.3f} with {workers}; "
        f"summed evaluation time {s1:.0f} s vs {sw:.0f} s (ratio {s1 / sw:.3f})"
    )
    if ratios:
        print(
            f"same design points ({len(ratios)}): time with {workers} workers / with 1: median "
            f"{res['design_ratio_median']:.3f} (range {res['design_ratio_min']:.3f} to "
            f"{res['design_ratio_max']:.3f})"
        )
    print(f"speed-up: {res['speed_up']:.2f}x = {workers} x {occw / occ1:.3f} x {s1 / sw:.3f}")
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("config")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--initial", type=int)
    ap.add_argument("--iterations", type=int)
    ap.add_argument("--out", default="runs/parallel-bench")
    ap.add_argument("--only", type=int, help="run only this worker count (1 or --workers)")
    ap.add_argument(
        "--compare",
        action="store_true",
        help="only print the speed-up and its factors from the records in OUT",
    )
    a = ap.parse_args()
    if a.workers < 2:
        _fail("error: --workers: must be at least 2")
    if a.compare:
        if compare(Path(a.out), a.workers) is None:
            _fail(f"error: --out: {a.out} holds no two comparable records")
        return
    if a.only is not None and a.only not in (1, a.workers):
        _fail(f"error: --only: must be 1 or --workers ({a.workers})")
    raw = tomllib.loads(Path(a.config).read_text())
    if a.initial:
        raw.setdefault("design", {})["initial"] = a.initial
    if a.iterations is not None:
        raw.setdefault("optimizer", {})["iterations"] = a.iterations
    out = Path(a.out)
    counts = [a.only] if a.only else [1, a.workers]
    for w in counts:
        target = out / f"workers{w}"
        if target.exists() or (out / f"workers{w}.json").exists():
            _fail(f"error: --out: {target} exists (a run of {w} worker(s) is there)")
    # both plate runs share one force-system cache, built by the first run's first
    # evaluation ([objective.plate] cache_dir, or the flat form's)
    obj = raw.setdefault("objective", {})
    if obj.get("kind") == "plate":
        table = obj["plate"] if isinstance(obj.get("plate"), dict) else obj
        table["cache_dir"] = str((out / "ib-cache").resolve())
    campaign = {"config": a.config, "raw": raw, "threads": a.threads}
    for w in counts:
        wall, res = run(raw, w, a.threads, out / f"workers{w}")
        rec = {
            **campaign,
            "workers": w,
            "wall_s": wall,
            "evaluations": res.evaluations,
            "failed": res.failed,
            "best_value": res.best_value,
            "best_x": res.best_x,
            "cores": os.cpu_count(),
            "cpu": cpu_model(),
            "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "versions": versions(),
        }
        write_atomic(out / f"workers{w}.json", lambda f, r=rec: json.dump(r, f, indent=1))
        print(
            f"workers = {w}: {wall:.1f} s, {res.evaluations} evaluations "
            f"(best {res.best_value:.4f} at {res.best_x})",
            flush=True,
        )
    compare(out, a.workers)


if __name__ == "__main__":
    main()
