"""`spanbo report`: the run's best point, the surrogate's optimum, the evaluations in
flight (the same progress line as the driver's, from the run directory's progress
files) and all evaluations."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .loop import Surrogate
from .mf_report import report_mf_run
from .rundir import checkpoints, in_flight_line, load_run, summary_array


def _hours(seconds: float) -> str:
    m = round(seconds / 60)
    return f"{m // 60} h {m % 60:02d} min" if m >= 60 else f"{max(m, 1)} min"


def report_run(path: Path) -> tuple[str, dict]:
    cfg, rows, _state = load_run(path)
    if cfg.fidelity.on:
        return report_mf_run(path, cfg, rows, _state)
    names = cfg.names
    x, y, ids = summary_array(rows, names)
    lines = []
    summary: dict = {"evaluations": len(rows), "failed": sum(r["status"] != "ok" for r in rows)}
    if len(y):
        i = int(np.argmax(y))
        summary.update(
            best_value=float(y[i]),
            best_x=dict(zip(names, map(float, x[i]), strict=True)),
            best_id=int(ids[i]),
        )
        bx = ", ".join(f"{n} = {v:.4g}" for n, v in summary["best_x"].items())
        lines.append(f"best evaluated: {y[i]:.6g} at {bx} (evaluation {ids[i]})")
    if len(y) < 2:
        lines.append("surrogate optimum: after two successful evaluations")
    else:
        # the optimiser's own GP of what it has been told, and its optimum (as the
        # campaign's result gives it)
        sur = Surrogate(cfg)
        px, pm, ps = sur.optimum_of(sur.fit_gp(x, y), len(rows))
        summary.update(
            predicted_x=dict(zip(names, map(float, px), strict=True)),
            predicted_mean=pm,
            predicted_sd=ps,
        )
        sx = ", ".join(f"{n} = {v:.4g}" for n, v in summary["predicted_x"].items())
        lines.append(f"surrogate optimum: {pm:.6g} +/- {ps:.2g} at {sx}")
    planned = summary["planned"] = cfg.planned_evaluations
    line = f"{summary['evaluations']} of {planned} evaluations"
    if planned < cfg.campaign_evaluations:
        line += f" (max_evaluations; the campaign plans {cfg.campaign_evaluations})"
    lines.append(line + f", {summary['failed']} failed")
    walls = [float(r["wall_s"]) for r in rows if r["status"] == "ok" and r["wall_s"]]
    left = planned - len(rows)
    if walls and left > 0:
        mean, workers = float(np.mean(walls)), max(1, cfg.executor.workers)
        eta = summary["eta_s"] = left * mean / min(workers, left)
        lines.append(
            f"time left: about {_hours(eta)} for {left} evaluation{'s' if left > 1 else ''}, "
            f"{min(workers, left)} at a time (mean evaluation {_hours(mean)})"
        )
    pending = _state.get("pending", [])
    arrived = {int(a["id"]): a for a in _state.get("arrived", []) if isinstance(a, dict)}
    summary["in_flight"] = [
        dict(id=p["id"], x=dict(zip(names, p["x"], strict=True))) for p in pending
    ]
    progress = checkpoints(cfg, path, pending)
    first = min((int(p["id"]) for p in pending), default=None)
    for p, prog, item in zip(pending, progress, summary["in_flight"], strict=True):
        px = ", ".join(f"{n} = {v:.4g}" for n, v in zip(names, p["x"], strict=True))
        line = f"in flight: evaluation {p['id']} ({p['phase']}) at {px}"
        done = arrived.get(int(p["id"]))
        if done is not None:
            value = "failed" if done["status"] != "ok" else f"{done['value']:.6g}"
            lines.append(
                f"{line}: finished ({value}), recorded once evaluation {first} is "
                "(results are recorded in the order of the proposals)"
            )
            item["finished"] = True
            continue
        lines.append(in_flight_line(path, int(p["id"]), line, prog, item))
    lines.append("")
    head = (
        f"{'id':>4} {'phase':>7} {'it':>3} "
        + " ".join(f"{n:>10}" for n in names)
        + f" {'objective':>12} {'status':>7} {'member':>8} {'wall_s':>9}"
    )
    lines.append(head)
    for r in rows:
        vals = " ".join(f"{float(r[n]):10.4f}" for n in names)
        obj = f"{float(r['objective']):12.6g}" if r["objective"] else f"{'-':>12}"
        lines.append(
            f"{r['id']:>4} {r['phase']:>7} {r['iteration']:>3} {vals} {obj} "
            f"{r['status']:>7} {r['member'] or 'LHS':>8} {float(r['wall_s'] or 0):9.2f}"
            + (f"  {r['error'][:60]}" if r["error"] else "")
        )
    return "\n".join(lines), summary
