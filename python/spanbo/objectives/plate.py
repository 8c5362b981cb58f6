"""The study's objective: the power factor of the spanwise-oscillating AR = 2 plate,
from one run of spanbo's flow solver."""

from __future__ import annotations

import dataclasses
import hashlib
import json
from dataclasses import asdict, dataclass

from .. import solver
from .._solver import SolverError
from ..defaults import (
    RESOLUTION,
    RESOLUTIONS,
    design_cover,
    plate_bounds,
    plate_default,
    rule,
    within,
)
from ..exits import ConfigError, require, sigterm_as_exit
from ..threads import limit_threads
from .base import Evaluation, Objective
from .registry import Build, Kind, register


@dataclass(frozen=True)
class PlateSettings:
    """``[objective.plate]``: the flow case besides the design point. Defaults and
    limits are the solver's (rust/core/src/case.rs, through ``spanbo.defaults``);
    ``periods = 0``: the solver's averaging rule; ``cache_dir`` empty: the run
    directory's ``ib-cache/``."""

    resolution: str = RESOLUTION
    aoa: float = plate_default("aoa")
    re: float = plate_default("re")
    periods: int = int(plate_default("periods"))
    cache_dir: str = ""

    def validate(self, key: str) -> None:
        require(
            self.resolution in RESOLUTIONS,
            f"{key}.resolution",
            "must be " + ", ".join(RESOLUTIONS[:-1]) + " or " + RESOLUTIONS[-1],
        )
        for name in ("aoa", "re", "periods"):
            value = getattr(self, name)
            require(within(name, value), f"{key}.{name}", f"{rule(name)} (got {value:g})")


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
    def from_settings(
        cls,
        o: PlateSettings,
        bounds=None,
        cache_dir: str | None = None,
        checkpoint_dir: str | None = None,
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


def _build(o: PlateSettings, b: Build) -> Plate:
    """The plate of a campaign: the force systems cached and the evaluations in flight
    checkpointed in the run directory; a level of ``[fidelity]`` is a resolution."""
    run = b.run_dir.resolve() if b.run_dir is not None else None
    return Plate.from_settings(
        o if b.level is None else dataclasses.replace(o, resolution=b.level),
        b.bounds,
        str(run / "ib-cache") if run else None,
        str(run / "checkpoints") if run else None,
    )


def _variables(o: PlateSettings):
    return tuple((n, lo, hi) for n, (lo, hi) in zip(Plate.names, plate_bounds(), strict=True))


def _check(o: PlateSettings, variables, levels, key: str, local: bool) -> None:
    """The design box lies within the solver's limits of A and k, and the solver accepts
    its corners (A and k at both bounds) with this angle of attack, Reynolds number and
    each resolution the campaign runs."""
    b = {n: (lo, hi) for n, lo, hi in variables}
    for name in ("A", "k"):
        lo, hi = b[name]
        require(
            within(name, lo) and within(name, hi),
            f"variables.{name}",
            f"[{lo:g}, {hi:g}] leaves the solver's limits: {name} {rule(name)}",
        )
    keys = {"A": "variables.A", "k": "variables.k", "aoa": f"{key}.aoa", "re": f"{key}.re"}
    for resolution in levels or (o.resolution,):
        for a in b["A"]:
            for k in b["k"]:
                spec = solver.PlateSpec(
                    A=a,
                    k=k,
                    resolution=resolution,
                    aoa=o.aoa,
                    re=o.re,
                    periods=o.periods,
                    **design_cover(b["A"][1], b["k"][1]),
                )
                try:
                    solver.check_spec(spec)
                except solver.SpecError as e:
                    what = f"{e.param} = {e.what}" if e.param else e.what
                    raise ConfigError(f"{keys.get(e.param, key)}: {what}") from None


register(
    Kind(
        "plate",
        PlateSettings,
        _build,
        variables=_variables,
        fixed_variables=True,
        check=_check,
    )
)
