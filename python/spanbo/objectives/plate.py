"""The study's objective: the power factor of the spanwise-oscillating AR = 2 plate,
from one run of spanbo's flow solver."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict

from .. import solver
from .._solver import SolverError
from ..defaults import design_cover, plate_bounds
from ..exits import sigterm_as_exit
from ..threads import limit_threads
from .base import Evaluation, Objective


class Plate(Objective):
    """The plate case's parameters left as None take the solver's defaults (see
    ``spanbo.defaults``); the design box ``bounds`` (default: the solver's) sets the
    design space the time step covers."""

    names = ("A", "k")
    default_bounds = plate_bounds()
    optimum = None
    reports_progress = True
    # the study's largest power factor and where it found it (at aoa = 25 deg, Re = 300,
    # on its own grid; docs/METHOD.md), drawn in the figures of such campaigns
    reference = {"value": 1.65, "x": {"A": 1.00, "k": 0.49}, "aoa": 25.0, "re": 300.0}
    label = "PF"
    info_maps = (("cl", "$C_L$"), ("cd", "$C_D$"), ("power", "power term"))

    def __init__(
        self,
        resolution: str | None = None,
        aoa: float | None = None,
        re: float | None = None,
        periods: int | None = None,
        cache_dir: str | None = None,
        bounds=None,
        t_end: float | None = None,
        checkpoint_dir: str | None = None,
        checkpoint_every_s: float = 300.0,
        t_skip: float | None = None,
    ):
        self.checkpoint_dir = checkpoint_dir
        self.checkpoint_every_s = checkpoint_every_s
        self.cache_dir = cache_dir
        box = dict(
            zip(self.names, bounds if bounds is not None else self.default_bounds, strict=True)
        )
        case = {
            "resolution": resolution,
            "aoa": aoa,
            "re": re,
            "periods": periods,
            "t_skip": t_skip,
            "t_end": t_end,
            **design_cover(box["A"][1], box["k"][1]),
        }
        # the case without the design point; PlateSpec's defaults are the solver's
        self.case = {k: v for k, v in case.items() if v is not None}

    @classmethod
    def from_config(
        cls, o, bounds=None, cache_dir: str | None = None, checkpoint_dir: str | None = None
    ) -> Plate:
        return cls(
            o.resolution,
            o.aoa,
            o.re,
            o.periods,
            o.cache_dir or cache_dir,
            bounds,
            checkpoint_dir=checkpoint_dir,
        )

    def set_threads(self, n: int) -> None:
        # read by the solver's thread pool when it starts in this process
        limit_threads(n)

    def spec(self, x):
        return solver.PlateSpec(A=float(x["A"]), k=float(x["k"]), **self.case)

    def checkpoint(self, spec):
        """Where a run of ``spec`` keeps its state while it runs (None: nowhere), so an
        evaluation re-run after a crash continues instead of starting over."""
        if self.checkpoint_dir is None:
            return None
        digest = hashlib.sha256(json.dumps(asdict(spec), sort_keys=True).encode()).hexdigest()
        path = f"{self.checkpoint_dir}/{digest[:20]}.npz"
        return solver.RunCheckpoint(path, self.checkpoint_every_s)

    def __call__(self, x, progress=None) -> Evaluation:
        """One run at ``x``; ``progress(done, total, info)`` after every chunk of steps."""
        spec = self.spec(x)
        cp = self.checkpoint(spec)
        try:
            with sigterm_as_exit():
                try:
                    res, _ = solver.run_plate(spec, self.cache_dir, progress, checkpoint=cp)
                except solver.CheckpointError:
                    cp.remove()  # damaged, or of an older solver: start over
                    res, _ = solver.run_plate(spec, self.cache_dir, progress, checkpoint=cp)
        except (SolverError, ValueError) as e:
            if cp is not None:
                cp.remove()
            return Evaluation.failed(f"{type(e).__name__}: {e}")
        if cp is not None:
            cp.remove()
        info = {k: v for k, v in res.scalars().items() if k not in ("pf",)}
        if "resumed_at_step" in res.setup:
            info["resumed_at_step"] = res.setup["resumed_at_step"]
        if res.pf is None:
            return Evaluation.failed(
                f"power factor undefined: {res.summary.get('pf_undefined')}", **info
            )
        return Evaluation(float(res.pf), info=info)
