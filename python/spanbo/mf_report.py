"""`spanbo report` of a multi-fidelity run: per level its evaluations, the cost spent
and the level's measured error, the recommended point, the top level's predicted
optimum with its standard deviation, why the campaign stopped, the evaluations in
flight and a table of all evaluations with their level."""

from __future__ import annotations

import json
from pathlib import Path

from .config import Config
from .mf_campaign import level_costs, make_mf_optimizer, state_sittings, summarise
from .rundir import RunDir, checkpoints, in_flight_line


def optimizer_of(cfg: Config, state: dict, rows: list[dict], path: Path):
    """The optimiser of a run (in ``path``, its history ``rows``) as its state.json left
    it, at the run's measured costs, and the wall time of every finished evaluation."""
    opt = make_mf_optimizer(cfg)
    opt.load_state(state)
    walls = {int(k): float(v) for k, v in state.get("walls", {}).items()}
    sittings = state_sittings(state, rows, RunDir(Path(path)).sessions())
    opt.set_costs(level_costs(cfg, opt.s.observations, walls, sittings))
    return opt, walls


def _stopped(path: Path, n_rows: int, pending: list) -> str:
    """The stop reason the last session recorded, if it ended with these rows."""
    try:
        res = json.loads((Path(path) / "result.json").read_text())
    except (OSError, ValueError):
        res = {}
    if not pending and res.get("evaluations") == n_rows and res.get("stop_reason"):
        return res["stop_reason"]
    return f"not stopped: running or interrupted ({len(pending)} in flight)"


def report_mf_run(path: Path, cfg: Config, rows: list[dict], state: dict) -> tuple[str, dict]:
    names, levels = cfg.names, cfg.fidelity.levels
    opt, walls = optimizer_of(cfg, state, rows, path)
    pending = state.get("pending", [])
    res = summarise(cfg, opt, walls, 0.0, None, _stopped(path, len(rows), pending))
    summary = res.to_dict()
    del summary["wall_s"], summary["out"]
    lines = []
    if res.best_value is not None:
        bx = ", ".join(f"{n} = {v:.4g}" for n, v in res.best_x.items())
        ids = [
            o.id
            for o in opt.s.observations
            if o.level == opt.top and o.status == "ok" and o.value == res.best_value
        ]
        summary["best_id"] = ids[0] if ids else None
        lines.append(
            f"recommended ({levels[-1]}): {res.best_value:.6g} at {bx} (evaluation {ids[0]})"
        )
    else:
        lines.append(f"recommended: after a successful {levels[-1]} evaluation")
    if res.predicted_x is not None:
        sx = ", ".join(f"{n} = {v:.4g}" for n, v in res.predicted_x.items())
        lines.append(
            f"{levels[-1]} surrogate optimum: {res.predicted_mean:.6g} +/- "
            f"{res.predicted_sd:.2g} at {sx}"
        )
    fails = {lev: 0 for lev in levels}
    for o in opt.s.observations:
        fails[levels[o.level]] += o.status != "ok"
    for lev in levels:
        err = res.level_errors[lev]
        lines.append(
            f"{lev}: {res.evaluations_per_level[lev]} evaluations ({fails[lev]} failed), "
            f"cost {res.cost_per_level[lev]:.4g} {levels[-1]} evaluations "
            f"({res.wall_s_per_level[lev]:.0f} s), one costs {res.costs[lev]:.4g}"
            + (", level error unknown" if err is None else f", level error {err:.4g}")
        )
    lines.append(
        f"cost: {res.cost:.4g} of {res.budget:g} {levels[-1]} evaluations "
        f"({cfg.fidelity.cost} costs)"
    )
    for e in res.stop_rule:
        if e["level"] != levels[-1]:
            lines.append(
                f"moved up from {e['level']} before evaluation {e['at']}: its largest EI "
                f"{e['max_ei']:.3g} < {e['tolerance']:g} x {e['error']:.4g}"
            )
    lines.append(f"stopped: {res.stop_reason}")
    summary["in_flight"] = [
        dict(id=p["id"], fidelity=levels[p["level"]], x=dict(zip(names, p["x"], strict=True)))
        for p in pending
    ]
    items = zip(pending, checkpoints(cfg, path, pending), summary["in_flight"], strict=True)
    for p, prog, item in items:
        px = ", ".join(f"{n} = {v:.4g}" for n, v in zip(names, p["x"], strict=True))
        line = f"in flight: evaluation {p['id']} ({p['phase']}) at {levels[p['level']]}, {px}"
        lines.append(in_flight_line(path, int(p["id"]), line, prog, item))
    lines.append("")
    width = max(8, *(len(lev) for lev in levels))
    lines.append(
        f"{'id':>4} {'phase':>7} {'it':>3} {'fidelity':>{width}} "
        + " ".join(f"{n:>10}" for n in names)
        + f" {'objective':>12} {'status':>7} {'member':>11} {'wall_s':>9}"
    )
    for r in rows:
        vals = " ".join(f"{float(r[n]):10.4f}" for n in names)
        obj = f"{float(r['objective']):12.6g}" if r["objective"] else f"{'-':>12}"
        who = r["member"] or {"initial": "LHS", "final": "argmax_mean"}.get(r["phase"], "")
        lines.append(
            f"{r['id']:>4} {r['phase']:>7} {r['iteration']:>3} {r['fidelity']:>{width}} {vals} "
            f"{obj} {r['status']:>7} {who:>11} {float(r['wall_s'] or 0):9.2f}"
            + (f"  {r['error'][:60]}" if r["error"] else "")
        )
    return "\n".join(lines), summary
