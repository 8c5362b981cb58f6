"""The outcome of a campaign (:class:`Result`) and its history as typed records."""

from __future__ import annotations

import json
from dataclasses import dataclass, field

FLOATS = ("wall_s",)
STRINGS = ("phase", "status", "member", "started", "finished", "error")


def record(row: dict[str, str], names, sign: float = 1.0) -> dict:
    """One history.csv row (all strings) as a record: ``id`` and ``iteration`` int, the
    design variables, ``objective`` (None for a failed evaluation, else in the
    objective's own sense: ``sign`` = -1 undoes a minimisation's negation), the hedge's
    ``p_*`` and ``G_*`` and ``wall_s`` float or None, ``info`` a dict, the rest str."""
    out: dict = {}
    for k, v in row.items():
        if k in ("id", "iteration"):
            out[k] = int(v)
        elif k in names:
            out[k] = float(v)
        elif k == "objective":
            out[k] = None if v == "" else sign * float(v)
        elif k.startswith(("p_", "G_")) or k in FLOATS:
            out[k] = None if v == "" else float(v)
        elif k == "info":
            out[k] = json.loads(v) if v else {}
        else:
            out[k] = v
    return out


@dataclass(frozen=True)
class Result:
    """What a campaign found.

    ``best_x``, ``best_value``: the best evaluated point and its value (observed, not
    predicted). ``predicted_x``, ``predicted_mean``, ``predicted_sd``: the argmax (for
    a minimisation, the argmin) of the final surrogate's posterior mean, with its mean
    and standard deviation, as ``spanbo report`` gives them. Values are in the
    objective's own sense: a minimisation reports its minimum (its history.csv, like a
    command objective's with ``sense = "min"``, holds -f, the value maximised).
    ``evaluations`` done, of which ``failed``; ``iterations``: hedged iterations after
    the initial design; ``wall_s`` of this session; ``run_dir``: the run directory, if
    one was used; ``history``: one record per evaluation (see :func:`record`), in the
    order they finished. All None when no evaluation succeeded."""

    best_x: dict[str, float] | None
    best_value: float | None
    evaluations: int
    failed: int
    iterations: int
    predicted_x: dict[str, float] | None
    predicted_mean: float | None
    predicted_sd: float | None
    wall_s: float
    run_dir: str | None
    history: tuple[dict, ...] = field(default=(), repr=False, compare=False)

    def to_dict(self) -> dict:
        """The summary that ``--json`` prints and result.json holds (no history)."""
        return {
            "best_x": self.best_x,
            "best_value": self.best_value,
            "evaluations": self.evaluations,
            "failed": self.failed,
            "iterations": self.iterations,
            "predicted_x": self.predicted_x,
            "predicted_mean": self.predicted_mean,
            "predicted_sd": self.predicted_sd,
            "wall_s": self.wall_s,
            "out": self.run_dir,
        }
