"""A multi-fidelity run's cost spent after each of its evaluations, at measured costs
by two rules: every wall time pooled, and the levels' ratios taken within sittings.

    python -m spanbo.benchmarks.mf_costs RUN_DIR

One line per finished evaluation, in the order they finished: its id, level and
sitting (the index of its session in run.json), then the cost spent so far in
top-level evaluations and the lower levels' costs relative to the top, pooled
(``mf_campaign.level_costs`` without sittings, the rule before sittings were kept)
and per sitting (``mf_campaign.sitting_costs``, today's rule), whatever the run's
``fidelity.cost``. The sittings are the run's (``mf_campaign.state_sittings``).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from spanbo.config import ConfigError
from spanbo.history import as_float
from spanbo.mf_campaign import level_costs, state_sittings
from spanbo.mf_loop import MFObservation
from spanbo.rundir import RunDir, load_run


def spent_by_rule(path: Path) -> list[dict]:
    """Per finished evaluation (in the order they finished): ``id``, ``level``,
    ``sitting``, and for each rule (``pooled``, ``sittings``) the cost spent so far and
    the costs per level relative to the top."""
    cfg, rows, state = load_run(path)
    if not cfg.fidelity.on:
        raise ConfigError(f"{path}: not a multi-fidelity run")
    cfg = replace(cfg, fidelity=replace(cfg.fidelity, cost="measured"))
    levels = list(cfg.fidelity.levels)
    sittings = state_sittings(state, rows, RunDir(Path(path)).sessions())
    walls = {int(k): float(v) for k, v in state.get("walls", {}).items()}
    obs: list[MFObservation] = []
    out = []
    for r in sorted(rows, key=lambda r: r["finished"] or ""):
        i, lev = int(r["id"]), levels.index(r["fidelity"])
        obs.append(MFObservation(i, [], lev, as_float(r["objective"]), r["status"]))
        line = {"id": i, "level": levels[lev], "sitting": sittings[i]}
        for rule, sit in (("pooled", None), ("sittings", sittings)):
            c = level_costs(cfg, obs, walls, sit)
            line[rule] = {
                "spent": sum(c[o.level] for o in obs) / c[-1],
                "costs": [v / c[-1] for v in c],
            }
        out.append(line)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m spanbo.benchmarks.mf_costs")
    ap.add_argument("run_dir", type=Path)
    a = ap.parse_args(argv)
    try:
        lines = spent_by_rule(a.run_dir)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{'id':>4} {'level':>9} sitting  pooled: spent  costs  |  per sitting: spent  costs")
    for ln in lines:
        p, s = ln["pooled"], ln["sittings"]
        print(
            f"{ln['id']:>4} {ln['level']:>9} {ln['sitting']:>7}  {p['spent']:13.3f}  "
            + " ".join(f"{v:.4f}" for v in p["costs"][:-1])
            + f"  |  {s['spent']:18.3f}  "
            + " ".join(f"{v:.4f}" for v in s["costs"][:-1])
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
