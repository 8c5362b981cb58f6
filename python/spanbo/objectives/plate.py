"""The study's objective: the power factor of the spanwise-oscillating AR = 2 plate,
from one run of spanbo's flow solver."""

from __future__ import annotations

from .base import Evaluation, Objective


class Plate(Objective):
    names = ("A", "k")
    default_bounds = ((0.0, 1.0), (0.0, 1.0))
    optimum = None

    def __init__(
        self,
        resolution: str = "quick",
        aoa: float = 25.0,
        re: float = 300.0,
        periods: int = 0,
        cache_dir: str | None = None,
        bounds=None,
        t_end: float | None = None,
    ):
        self.resolution = resolution
        self.aoa = aoa
        self.re = re
        self.periods = periods
        self.cache_dir = cache_dir
        self.t_end = t_end
        b = bounds if bounds is not None else self.default_bounds
        self.design_a_max = max(1.0, float(b[0][1]))
        self.design_k_max = max(1.0, float(b[1][1]))

    @classmethod
    def from_config(cls, o, bounds=None, cache_dir: str | None = None) -> Plate:
        return cls(o.resolution, o.aoa, o.re, o.periods, o.cache_dir or cache_dir, bounds)

    def set_threads(self, n: int) -> None:
        import os

        # read by the solver's thread pool when it starts in this process
        os.environ["RAYON_NUM_THREADS"] = str(n)

    def spec(self, x):
        from ..solver import PlateSpec

        return PlateSpec(
            A=float(x["A"]),
            k=float(x["k"]),
            resolution=self.resolution,
            aoa=self.aoa,
            re=self.re,
            design_a_max=self.design_a_max,
            design_k_max=self.design_k_max,
            periods=self.periods,
            t_end=self.t_end,
        )

    def __call__(self, x) -> Evaluation:
        from .._solver import SolverError
        from ..solver import run_plate

        try:
            res, _ = run_plate(self.spec(x), self.cache_dir)
        except (SolverError, ValueError) as e:
            return Evaluation.failed(f"{type(e).__name__}: {e}")
        info = {k: v for k, v in res.scalars().items() if k not in ("pf",)}
        if res.pf is None:
            return Evaluation.failed(
                f"power factor undefined: {res.summary.get('pf_undefined')}", **info
            )
        return Evaluation(float(res.pf), info=info)
