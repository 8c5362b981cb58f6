"""Validation of the flow solver on the standard case: the stationary AR = 2 plate at
Re = 100 (Taira and Colonius' benchmark).

References, shipped in ``spanbo/data/reference``:
  * tow-tank C_L and C_D against the angle of attack (Dickson's measurements, as
    reported by Taira et al. 2007 and Taira 2008);
  * the published immersed-boundary computation at h = 0.04 near the plate, domain
    [-4, 6.1] x [-5, 5] x [-5, 5], dt = 0.01, means over t in [15, 20]:
    C_L = 0.706, C_D = 0.739 at 30 deg.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import numpy as np

from .solver import PlateSpec, run_plate, write_outputs

PUBLISHED_IB = {30.0: {"cl": 0.706, "cd": 0.739}}
ANGLES = (25.0, 30.0)  # the angles of attack validated by default


def tow_tank(quantity: str) -> np.ndarray:
    """(aoa_deg, value) rows of the tow-tank data for ``quantity`` ("cl" or "cd")."""
    name = f"taira2007_ar2_re100_{quantity}_vs_aoa.dat"
    text = resources.files("spanbo").joinpath("data", "reference", name).read_text()
    return np.loadtxt(text.splitlines(), comments="#")


def tow_tank_at(quantity: str, aoa: float) -> float:
    d = tow_tank(quantity)
    return float(np.interp(aoa, d[:, 0], d[:, 1]))


def run_re100(
    resolution: str, aoas: list[float] | None = None, t_end: float = 20.0, out=None, echo=print
) -> list[dict]:
    rows = []
    for aoa in aoas or ANGLES:
        spec = PlateSpec(
            A=0.0,
            k=0.0,
            resolution=resolution,
            aoa=aoa,
            re=100.0,
            design_a_max=0.0,
            design_k_max=0.0,
            t_skip=t_end - 5.0,
            window=5.0,
            t_end=t_end,
        )
        res, _ = run_plate(spec, None)
        if out:
            write_outputs(Path(out) / f"re100-aoa{aoa:g}-{resolution}", spec, res)
        row = {
            "aoa": aoa,
            "resolution": resolution,
            "h": res.setup["h"],
            "cl": res.cl,
            "cd": res.cd,
            "tow_tank_cl": tow_tank_at("cl", aoa),
            "tow_tank_cd": tow_tank_at("cd", aoa),
            "steps": res.steps,
            "dt": res.dt,
            "wall_s": res.wall_s,
            "t0": res.summary["t0"],
            "t1": res.summary["t1"],
        }
        ref = PUBLISHED_IB.get(float(aoa))
        if ref:
            row["ib_cl"], row["ib_cd"] = ref["cl"], ref["cd"]
        rows.append(row)
        line = (
            f"aoa {aoa:5.1f}: C_L = {res.cl:.4f} (tow tank {row['tow_tank_cl']:.3f}, "
            f"{100 * (res.cl / row['tow_tank_cl'] - 1):+.1f}%)  C_D = {res.cd:.4f} "
            f"(tow tank {row['tow_tank_cd']:.3f}, {100 * (res.cd / row['tow_tank_cd'] - 1):+.1f}%)"
        )
        if ref:
            line += (
                f"  published IB: C_L {ref['cl']} ({100 * (res.cl / ref['cl'] - 1):+.1f}%), "
                f"C_D {ref['cd']} ({100 * (res.cd / ref['cd'] - 1):+.1f}%)"
            )
        echo(line + f"  [{res.steps} steps, dt {res.dt:.4f}, {res.wall_s:.0f} s]")
    return rows
