"""What each command of the command line does (cli.py holds the commands' options,
help and error handling): loaded when a command runs, so that ``spanbo --help`` and
a refused option import none of the optimiser, the solver's runs or the figures. Bad
input raises :class:`~spanbo.exits.ConfigError`, which the command line turns into
one line and exit code 2."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import click
from tqdm import tqdm

from ._solver import PlateSimulation
from .campaign import Campaign
from .config import MF_KINDS, from_dict, load
from .defaults import DEFAULT_NAME, PICTURE_REGION, SNAPSHOT_EVERY, default_config
from .durable import writable_dir
from .executors import make_executor, preflight
from .exits import INTERRUPTED, TERMINATED, ConfigError, sigterm_as_exit
from .figures import draw_run, plot_run
from .flow import FLOW_DIR, FLOW_PVD, PLATE_PVD, SnapshotSeries, flow_box
from .flowpicture import draw_flow
from .machine import describe, limits
from .mf_campaign import MFCampaign, run_single_fidelity
from .mf_loop import run_multi_fidelity
from .plots import force_histories, is_evaluation_dir
from .report import report_run
from .rundir import load_run
from .solver import (
    CHECKPOINT_NAME,
    FLOW_PNG,
    FORCES_PNG,
    OUTPUTS,
    FactorCache,
    PlateSpec,
    RunCheckpoint,
    SpecError,
    check_spec,
    default_cache_dir,
    peak_rss_mb,
    run_plate,
    write_outputs,
)
from .threads import blas_one_thread
from .validation import run_re100


def _writable_out(out) -> None:
    """--out made and written to before anything runs; one line naming it if it cannot."""
    try:
        writable_dir(out)
    except OSError as e:
        raise ConfigError(f"--out: cannot write to {out} ({e.strerror or e})") from None


def _jsonable(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    return v


def _print_result(res, as_json: bool) -> None:
    if res.best_value is None:
        click.echo("no successful evaluation")
    else:
        bx = ", ".join(f"{k} = {v:.6g}" for k, v in res.best_x.items())
        px = ", ".join(f"{k} = {v:.6g}" for k, v in (res.predicted_x or {}).items())
        top = "top-level " if hasattr(res, "describe") else ""
        click.echo(
            f"best {top}evaluated: {res.best_value:.6g} at {bx} "
            f"({res.evaluations} evaluations, {res.failed} failed)"
        )
        if res.predicted_x is not None:
            click.echo(
                f"{top}surrogate optimum: {res.predicted_mean:.6g} +/- "
                f"{res.predicted_sd:.2g} at {px}"
            )
        if res.run_dir:
            click.echo(f"run directory: {res.run_dir}")
    for line in res.describe() if hasattr(res, "describe") else ():
        click.echo(line)
    if as_json:
        click.echo(json.dumps(_jsonable(res.to_dict())))


def _run_campaign(cfg, out, quiet: bool, as_json: bool) -> None:
    blas_one_thread()  # for the rest of the process
    preflight(cfg)
    if cfg.fidelity.on:
        camp = MFCampaign(cfg, out, progress=not quiet)
    else:
        camp = Campaign(cfg, out, progress=not quiet)
    try:
        with sigterm_as_exit():
            camp.open()  # the run directory's lock and checks, before any worker starts
            res = camp.run(make_executor(cfg, out))
            draw_run(camp, res, quiet)
    except SystemExit as e:
        if e.code != TERMINATED:
            raise
        # SIGTERM (a batch system's time limit): the evaluations in flight were stopped
        # and saved their state; history.csv holds every finished one
        where = f" (--out {out})" if out else ""
        click.echo(f"stopped by SIGTERM; run the same command{where} again to resume", err=True)
        sys.exit(TERMINATED)
    _print_result(res, as_json)


def optimize(config, out, workers, threads, max_evaluations, quiet, as_json):
    """`spanbo optimize`."""
    if config is None:
        cfg, name = from_dict(default_config()), DEFAULT_NAME
    else:
        cfg, name = load(config), Path(config).stem
    ex = cfg.executor
    ex = replace(ex, workers=ex.workers if workers is None else workers)
    ex = replace(ex, threads=ex.threads if threads is None else threads)
    ex.validate("executor")
    cfg = replace(cfg, executor=ex)
    if max_evaluations is not None:
        cfg = replace(cfg, optimizer=replace(cfg.optimizer, max_evaluations=max_evaluations))
    _run_campaign(cfg, out or Path("runs") / name, quiet, as_json)


def test_function(
    name, seed, initial, iterations, margin_units, budget, single_fidelity, out, quiet, as_json
):
    """`spanbo test-function`."""
    if name in MF_KINDS:
        _run_multi_fidelity(name, budget, single_fidelity, seed, out, quiet, as_json)
        return
    if budget is not None or single_fidelity:
        raise ConfigError("--budget, --single-fidelity: only for " + ", ".join(MF_KINDS))
    cfg = from_dict(
        {
            "seed": seed,
            "objective": {"kind": name},
            "design": {"initial": initial},
            "optimizer": {"iterations": iterations, "margin_units": margin_units},
        }
    )
    _run_campaign(cfg, out, quiet, as_json)


def _run_multi_fidelity(name, budget, single_fidelity, seed, out, quiet, as_json) -> None:
    if budget is None:
        raise ConfigError(f"--budget: required for {name}")
    if out is not None:
        raise ConfigError(f"--out: not available for {name}")
    blas_one_thread()  # for the rest of the process
    echo = None if quiet else click.echo
    if single_fidelity:
        if budget != int(budget) or budget < 3:
            raise ConfigError("--budget: a whole number of evaluations >= 3 with --single-fidelity")
        res = run_single_fidelity(name, int(budget), seed, echo)
    else:
        try:
            res = run_multi_fidelity(name, budget, seed, echo)
        except ValueError as e:
            raise ConfigError(f"--budget: {e}") from None
    bx = ", ".join(f"{k} = {v:.6g}" for k, v in res["best_x"].items())
    per = ", ".join(f"{k}: {v}" for k, v in res["evaluations_per_level"].items())
    click.echo(
        f"recommended: {res['best_value']:.6g} at {bx} (top-level regret {res['regret']:.3g}); "
        f"cost {res['cost']:.4g} of {budget:g}, {res['evaluations']} evaluations ({per})"
    )
    px = ", ".join(f"{k} = {v:.6g}" for k, v in res["predicted_x"].items())
    click.echo(
        f"top-level surrogate optimum: {res['predicted_mean']:.6g} +/- "
        f"{res['predicted_sd']:.2g} at {px}"
    )
    if as_json:
        click.echo(json.dumps(_jsonable(res)))


def plot(dirs, out):
    """`spanbo plot`."""
    if all(is_evaluation_dir(Path(d)) for d in dirs):
        if out is None and len(dirs) > 1:
            raise ConfigError("--out: give the figure file when comparing several runs")
        target = Path(out) if out else Path(dirs[0]) / "forces.png"
        if out and target.exists():
            raise ConfigError(f"--out: {target} exists")
        click.echo(str(force_histories([Path(d) for d in dirs], target)))
        return
    if len(dirs) > 1:
        raise ConfigError("plot: several directories only for `spanbo evaluate` runs")
    load_run(dirs[0])
    blas_one_thread()  # for the rest of the process
    for p in plot_run(Path(dirs[0])):
        click.echo(str(p))


def report(run_dir, as_json):
    """`spanbo report`."""
    blas_one_thread()  # for the rest of the process
    text, summary = report_run(Path(run_dir))
    click.echo(text)
    if as_json:
        click.echo(json.dumps(_jsonable(summary)))


# PlateSpec's fields -> the flags of `spanbo evaluate` that set them
_FLAGS = {
    "A": "--A",
    "k": "--k",
    "aoa": "--aoa",
    "re": "--re",
    "resolution": "--resolution",
    "t_skip": "--t-skip",
    "t_end": "--t-end",
}


def _check_spec_flags(spec) -> None:
    """A case the solver refuses, as one BadInput line naming the flag the user typed."""
    try:
        check_spec(spec)
    except SpecError as e:
        flag = _FLAGS.get(e.param)
        if flag is None:
            raise ConfigError(str(e)) from None
        value, _, reason = e.what.partition(": ")
        # the solver widens the CLI's design box to hold A and k: only 0 bounds them
        reason = reason.replace("in [0, design_amplitude_max]", "a number >= 0")
        reason = reason.replace("in [0, design_k_max]", "a number >= 0")
        raise ConfigError(f"{flag}: {reason} (got {value})") from None


def _solver_progress(quiet: bool, total_hint: int | None = None):
    """A tqdm bar over time steps on stderr (redrawn every 30 s into a log file that is
    not a terminal), or nothing."""
    if quiet:
        return None, None
    tty = sys.stderr.isatty()
    bar = tqdm(
        total=total_hint,
        unit="step",
        file=sys.stderr,
        dynamic_ncols=tty,
        ncols=None if tty else 100,
        mininterval=0.1 if tty else 30.0,
        leave=not tty,
    )

    def update(done, total, info):
        if bar.total != total:
            bar.total = total
        if info.get("resumed"):
            bar.initial = bar.n = done
            return
        bar.update(done - bar.n)
        bar.set_postfix(t=f"{info['time']:.2f}", cfl=f"{info['cfl']:.2f}", refresh=False)

    return bar, update


def evaluate(
    amplitude,
    k,
    resolution,
    aoa,
    re,
    t_end,
    t_skip,
    out,
    checkpoint_every,
    snapshot,
    snapshot_every,
    picture,
    cache_dir,
    quiet,
    as_json,
):
    """`spanbo evaluate`."""
    checkpoint = None
    if out:
        outp = Path(out)
        if outp.exists() and not outp.is_dir():
            raise ConfigError(f"--out: {outp} is not a directory")
        held = set()
        if outp.exists():
            held = {f.name for f in outp.iterdir() if not f.name.startswith(".")}
        # an interrupted run leaves its checkpoint and the snapshots taken so far
        # (and, when a full disk stopped it at the end, the outputs written before)
        resumable = {CHECKPOINT_NAME, FLOW_DIR, FLOW_PVD, PLATE_PVD, *OUTPUTS}
        if held and (CHECKPOINT_NAME not in held or held - resumable):
            raise ConfigError(f"--out: {outp} is not empty")
        checkpoint = RunCheckpoint(outp / CHECKPOINT_NAME, 60.0 * checkpoint_every)
    spec = PlateSpec(
        A=amplitude,
        k=k,
        resolution=resolution,
        aoa=aoa,
        re=re,
        t_end=t_end,
        t_skip=t_skip,
    )
    _check_spec_flags(spec)
    if out:
        _writable_out(out)
    series = None
    if snapshot:
        every = SNAPSHOT_EVERY if snapshot_every is None else snapshot_every
        series = SnapshotSeries(out, every, spec)
    bar, update = _solver_progress(quiet)
    try:
        with sigterm_as_exit():
            res, sim = run_plate(
                spec,
                cache_dir or default_cache_dir(),
                update,
                checkpoint=checkpoint,
                snapshots=series,
            )
    except ValueError as e:
        raise ConfigError(str(e)) from None
    except (KeyboardInterrupt, SystemExit) as e:
        if checkpoint is not None and checkpoint.path.exists():
            click.echo(
                f"\nstopped; state saved in {checkpoint.path}: "
                "run the same command again to continue",
                err=True,
            )
            sys.exit(TERMINATED if isinstance(e, SystemExit) else INTERRUPTED)
        raise
    finally:
        if bar is not None:
            bar.close()
    if out:
        write_outputs(Path(out), spec, res)
        force_histories([Path(out)], Path(out) / FORCES_PNG)
        if picture:
            title = f"A = {amplitude:g}, k = {k:g}, {resolution} grid"
            if not quiet:
                click.echo(f"drawing {Path(out) / 'flow.png'}", err=True)
            draw_flow(flow_box(sim, spec, PICTURE_REGION), Path(out) / FLOW_PNG, title)
        checkpoint.remove()
    resumed = res.setup.get("resumed_at_step")
    if resumed is not None:
        click.echo(f"continued from the checkpoint at step {resumed}")
    pf = (
        "undefined (" + str(res.summary.get("pf_undefined")) + ")"
        if res.pf is None
        else f"{res.pf:.4f}"
    )
    change = res.summary["period_change"]["max"]
    click.echo(
        f"A = {amplitude:g}, k = {k:g}, {resolution} (h = {res.setup['h']:g}, "
        f"{res.cells} cells, {res.points} points), Re = {re:g}, {aoa:g} deg"
    )
    click.echo(
        f"C_D = {res.cd:.4f}  C_L = {res.cl:.4f}  mean C_S = {res.cs:.4f}  "
        f"power = {res.power:.4f}  PF = {pf}"
    )
    click.echo(
        f"means over t in [{res.summary['t0']:.2f}, {res.summary['t1']:.2f}] "
        f"({res.summary['n_periods']} periods); period-to-period change: "
        + ("n/a" if change is None else f"{100 * change:.2f}%")
    )
    click.echo(
        f"{res.steps} steps, dt = {res.dt:.5f}, wall {res.wall_s:.1f} s "
        f"(setup {res.setup_s:.1f} s{', force system from cache' if res.from_cache else ''})"
    )
    if as_json:
        click.echo(json.dumps(_jsonable(res.scalars())))


def bench(resolution, steps, amplitude, k, cache_dir, as_json):
    """`spanbo bench`."""
    m = limits()
    click.echo(f"machine: {describe(m)}")
    spec = PlateSpec(A=amplitude, k=k, resolution=resolution, t_end=1e6)
    t0 = time.time()
    cache = FactorCache(cache_dir)
    factors = cache.load(PlateSimulation.keys(spec.case())) if cache_dir else []
    sim = PlateSimulation(spec.case(), factors=factors or None)
    setup_s = time.time() - t0
    del factors
    cache.save(sim.factors())
    sim.advance(3)  # start-up step and warm caches
    t1 = time.perf_counter()
    sim.advance(steps)
    per = (time.perf_counter() - t1) / steps
    info = sim.setup_info()
    cost = sim.step_cost()
    cells = int(info["n_cells"])
    compute_s = cost["transform_flops"] / m["dgemm_flops"]
    roofline_s = compute_s + cost["stream_bytes"] / m["copy_bytes_per_s"]
    rayon = os.environ.get("RAYON_NUM_THREADS", "all cores")
    d = {
        "resolution": resolution,
        "cells": cells,
        "points": int(info["points"]),
        "s_per_step": per,
        "s_per_mcell_step": per / (cells / 1e6),
        "setup_s": setup_s,
        "from_cache": bool(info["from_cache"]),
        "peak_rss_mb": peak_rss_mb(),
        "steps": steps,
        "threads": rayon,
        "transform_flops": cost["transform_flops"],
        "stream_bytes": cost["stream_bytes"],
        "compute_s": compute_s,
        "roofline_s": roofline_s,
        "efficiency": roofline_s / per,
        **{k: v for k, v in m.items() if k != "threads"},
        "solver_threads": m["threads"],
    }
    click.echo(
        f"{resolution}: {cells} cells {tuple(info['cells'])}, {info['points']} points, "
        f"dt = {info['dt']:.5f}"
    )
    click.echo(f"setup {setup_s:.2f} s{' (force system from cache)' if d['from_cache'] else ''}")
    click.echo(
        f"{per:.4f} s per step ({d['s_per_mcell_step']:.4f} s per million cell-steps) over "
        f"{steps} steps, threads: {rayon}"
    )
    click.echo(
        f"step model: {cost['transform_flops'] / 1e9:.2f} GFLOP of transforms "
        f"({compute_s:.4f} s at the DGEMM rate) + {cost['stream_bytes'] / 1e9:.2f} GB moved: "
        f"roofline {roofline_s:.4f} s"
    )
    click.echo(
        f"achieved: {per / roofline_s:.2f}x the roofline (efficiency {d['efficiency']:.2f}), "
        f"{per / compute_s:.2f}x the compute limit"
    )
    click.echo(f"peak memory {d['peak_rss_mb']:.0f} MB")
    if as_json:
        click.echo(json.dumps(d))


def validate(case, resolution, aoa, t_end, out, as_json):
    """`spanbo validate`."""
    if out:
        _writable_out(out)
    rows = run_re100(resolution, list(aoa), t_end, out, echo=lambda s: click.echo(s))
    if as_json:
        click.echo(json.dumps(rows))
