"""The figures of a run directory: those of plots.py (or mf_plots.py for a
multi-fidelity run) from its history, and for the plate the flow at the best point.
Drawn by the command line and by ``spanbo.maximize`` once a run ends (and by `spanbo
plot DIR` at any time); a :class:`~spanbo.campaign.Campaign` draws none itself."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from .defaults import PICTURE_REGION
from .flow import flow_box
from .flowpicture import draw_flow
from .loop import Surrogate
from .mf_plots import plot_mf_run
from .plots import (
    contrast_grids,
    history,
    info_maps,
    initial_design,
    member_probabilities,
    success_map,
    surrogate_maps,
)
from .rundir import load_run
from .solver import run_plate


def plot_run(path: Path) -> list[Path]:
    """Draw every figure of the run in ``path``; returns the files written."""
    cfg, rows, state = load_run(path)
    out = Path(path) / "figures"
    out.mkdir(exist_ok=True)
    if not rows:
        return []
    if cfg.fidelity.on:
        return plot_mf_run(cfg, rows, state, Path(path), out)
    opt = Surrogate(cfg)  # the optimiser's settings and seeded restarts fit the GPs
    paths = [initial_design(cfg, rows, out), history(cfg, rows, out)]
    paths += surrogate_maps(cfg, rows, out, opt)
    for extra in (
        contrast_grids(cfg, rows, out, opt),
        info_maps(cfg, rows, out, opt),
        member_probabilities(cfg, rows, out),
        success_map(cfg, rows, out),
    ):
        if extra:
            paths.append(extra)
    return paths


def flow_picture(objective, best_x: dict[str, float], figures: Path, quiet: bool = True) -> Path:
    """figures/flow_best.png: the vortex system at the best evaluated point, from one
    more flow simulation of it (a campaign keeps no flow fields; the solver is
    deterministic, so this is the evaluated flow again)."""
    x = ", ".join(f"{k} = {v:.4g}" for k, v in best_x.items())
    if not quiet:
        print(f"flow picture: running the best point ({x}) once more", file=sys.stderr)
    spec = objective.spec(best_x)
    run, sim = run_plate(spec, objective.cache_dir)
    figures.mkdir(parents=True, exist_ok=True)
    pf = "undefined" if run.pf is None else f"{run.pf:.4f}"
    path = figures / "flow_best.png"
    draw_flow(flow_box(sim, spec, PICTURE_REGION), path, f"best point: {x}, PF {pf}")
    return path


def draw_run(campaign, result, quiet: bool = True) -> list[Path]:
    """The figures of a finished ``campaign`` (a Campaign or an MFCampaign with a run
    directory) as ``[plots]`` asks: every figure of :func:`plot_run`, announced on
    stderr with the time they took unless ``quiet``, then the flow picture."""
    cfg, out = campaign.cfg, campaign.out
    if out is None or not cfg.plots.enabled:
        return []
    if not quiet:
        print(f"drawing figures in {out.figures} ...", file=sys.stderr, flush=True)
    t0 = time.time()
    paths = plot_run(out.path)
    if not quiet:
        print(
            f"{len(paths)} figures drawn in {time.time() - t0:.1f} s",
            file=sys.stderr,
            flush=True,
        )
    if cfg.plots.flow_picture and not cfg.fidelity.on and result.best_x is not None:
        paths.append(flow_picture(campaign.objective, result.best_x, out.figures, quiet))
    return paths
