"""The spanbo command line: its commands, their options and help, and how they end
(one line and exit code 2 for bad input, a hint on how to resume after Ctrl-C). What
each command does is :mod:`spanbo.commands`, loaded when the command runs, so that
``spanbo --help`` and the options' checks import neither the optimiser nor the
figures."""

from __future__ import annotations

import functools
import sys

import click

from . import __version__
from ._solver import SolverError
from .defaults import (
    MAX_THREADS,
    MAX_WORKERS,
    RESOLUTION,
    RESOLUTIONS,
    SNAPSHOT_EVERY,
    plate_default,
)
from .durable import DISK_ERRORS
from .exits import BAD_INPUT, INTERRUPTED, SOLVER_STOPPED, WRITE_FAILED, ConfigError
from .extras import missing_library


class BadInput(click.ClickException):
    """Bad input: one line on stderr, exit code 2."""

    exit_code = BAD_INPUT

    def show(self, file=None) -> None:
        # one line, whatever the message quotes (a key or a value with a newline)
        click.echo("error: " + " ".join(self.format_message().splitlines()), err=True)


def guarded(fn):
    """Turns configuration errors into one-line messages with exit code 2 and
    Ctrl-C into a hint on how to resume."""

    @functools.wraps(fn)
    def wrapper(*a, **kw):
        try:
            return fn(*a, **kw)
        except ConfigError as e:
            raise BadInput(str(e)) from None
        except SolverError as e:
            click.echo(f"error: solver stopped: {e}", err=True)
            sys.exit(SOLVER_STOPPED)
        except KeyboardInterrupt:
            click.echo("interrupted; run the same command again to resume", err=True)
            sys.exit(INTERRUPTED)
        except OSError as e:
            if e.errno not in DISK_ERRORS:
                raise
            # a full disk mid-run: every file is written whole or not at all, so what
            # was written before stays readable and the run resumes from it
            where = f" {e.filename}" if e.filename else ""
            click.echo(
                f"error: cannot write{where}: {e.strerror or e}; what was written before "
                "is intact: free space and run the same command again to resume",
                err=True,
            )
            sys.exit(WRITE_FAILED)

    return wrapper


def _commands():
    """:mod:`spanbo.commands`, imported on the first command that runs (the one import
    inside a function of the package's own modules besides ``spanbo.__getattr__``;
    tests/test_imports.py names it)."""
    from . import commands

    return commands


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="spanbo")
def main() -> None:
    """Hedged Bayesian optimisation of a spanwise-oscillating flat plate."""


@main.command()
@click.argument("config", required=False, type=click.Path(dir_okay=False))
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    help="Run directory (default: runs/<config name>). An existing run there is resumed.",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1, max=MAX_WORKERS),
    default=None,
    help="Override executor.workers (evaluations in flight); may change on resume.",
)
@click.option(
    "--threads",
    type=click.IntRange(min=0, max=MAX_THREADS),
    default=None,
    help="Override executor.threads (solver threads per evaluation, 0 = cores / workers).",
)
@click.option(
    "--max-evaluations",
    type=click.IntRange(min=0),
    default=None,
    help="Override optimizer.max_evaluations (0 = no limit): stop this session after "
    "that many evaluations in all, for example to run the initial design wider.",
)
@click.option("--quiet", is_flag=True, help="No progress bar or per-evaluation lines.")
@click.option("--json", "as_json", is_flag=True, help="Last stdout line: the result as JSON.")
@guarded
def optimize(config, out, workers, threads, max_evaluations, quiet, as_json):
    """Run the optimisation that CONFIG (TOML) describes. Without CONFIG: the study's
    campaign at the quick resolution (configs/paper-quick.toml), 35 flow simulations,
    13 to 27 minutes on 2 idle cores (measured; README), in runs/paper-quick."""
    _commands().optimize(config, out, workers, threads, max_evaluations, quiet, as_json)


MF_PROBLEMS = ("forrester-mf", "branin-mf", "hartmann3-mf")  # config.MF_KINDS


@main.command("test-function")
@click.argument(
    "name", type=click.Choice(["cosine", "branin", "hartmann3", "hartmann6", *MF_PROBLEMS])
)
@click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0))
@click.option("--initial", default=20, show_default=True, type=click.IntRange(min=2))
@click.option("--iterations", default=15, show_default=True, type=click.IntRange(min=0))
@click.option(
    "--margin-units",
    type=click.Choice(["standardised", "raw"]),
    default="standardised",
    show_default=True,
    help="Units of the PI/EI margins.",
)
@click.option(
    "--budget",
    type=click.FloatRange(min=0.0, min_open=True),
    default=None,
    help="Multi-fidelity problems (required there): the total cost, in top-level "
    "evaluations; replaces --initial and --iterations.",
)
@click.option(
    "--single-fidelity",
    is_flag=True,
    help="Multi-fidelity problems: evaluate the top level only, --budget evaluations.",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    help="Run directory (default: none, nothing is written).",
)
@click.option("--quiet", is_flag=True, help="No progress bar or per-evaluation lines.")
@click.option("--json", "as_json", is_flag=True, help="Last stdout line: the result as JSON.")
@guarded
def test_function(
    name, seed, initial, iterations, margin_units, budget, single_fidelity, out, quiet, as_json
):
    """Run the optimiser on an analytic problem (the study's check problem: cosine)."""
    _commands().test_function(
        name, seed, initial, iterations, margin_units, budget, single_fidelity, out, quiet, as_json
    )


@main.command()
@click.argument("dirs", nargs=-1, required=True, type=click.Path(file_okay=False))
@click.option(
    "--out",
    type=click.Path(dir_okay=False),
    default=None,
    help="Evaluation directories: the figure file (default DIR/forces.png for one).",
)
@guarded
def plot(dirs, out):
    """(Re)draw the figures of a run directory from its history; or, for `spanbo
    evaluate --out` directories, their force histories in one figure."""
    _commands().plot(dirs, out)


@main.command()
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Last stdout line: the summary as JSON.")
@guarded
def report(run_dir, as_json):
    """Best evaluated point, the surrogate's optimum and a table of all evaluations."""
    _commands().report(run_dir, as_json)


@main.command()
@click.option("--A", "amplitude", type=float, required=True, help="Spanwise amplitude A (chords).")
@click.option("--k", "k", type=float, required=True, help="Reduced frequency k.")
@click.option(
    "--resolution",
    type=click.Choice(RESOLUTIONS),
    default=RESOLUTION,
    show_default=True,
    help="h = 0.08, 0.04, 0.02 around the plate.",
)
@click.option(
    "--aoa",
    type=float,
    default=plate_default("aoa"),
    show_default=True,
    help="Angle of attack (deg).",
)
@click.option(
    "--re", type=float, default=plate_default("re"), show_default=True, help="Reynolds number."
)
@click.option(
    "--t-end", type=float, default=None, help="End time (default: transient + whole periods)."
)
@click.option(
    "--t-skip",
    type=float,
    default=plate_default("t_skip"),
    show_default=True,
    help="Start-up transient left out of the means.",
)
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    help="Write forces.csv and run.json here, and a checkpoint while running: the same "
    "command with the same --out continues an interrupted run.",
)
@click.option(
    "--checkpoint-every",
    type=click.FloatRange(min=0.0, min_open=True),
    default=10.0,
    show_default=True,
    help="With --out: minutes between checkpoints (also saved on Ctrl-C and SIGTERM).",
)
@click.option(
    "--snapshot",
    is_flag=True,
    help="With --out: the flow (Q, vorticity, velocity on the uniform box, .vti) and the "
    "plate (.vtp) every --snapshot-every time units and at the end, indexed by flow.pvd "
    "and plate.pvd, for ParaView.",
)
@click.option(
    "--snapshot-every",
    type=click.FloatRange(min=0.0, min_open=True, max=1e6),
    default=None,
    help=f"With --snapshot: time units between snapshots [default: {SNAPSHOT_EVERY:g}].",
)
@click.option(
    "--picture",
    is_flag=True,
    help="With --out: flow.png, the vortex system at the end (a Q iso-surface coloured "
    "by spanwise vorticity, with the plate).",
)
@click.option(
    "--cache-dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Force-system cache (default: ~/.cache/spanbo/ib).",
)
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option("--json", "as_json", is_flag=True, help="Last stdout line: the result as JSON.")
@guarded
def evaluate(**flags):
    """One flow simulation of the plate: forces and power factor."""
    out, snapshot, picture = flags["out"], flags["snapshot"], flags["picture"]
    # the flags alone, refused at once
    if snapshot and not out:
        raise BadInput("--snapshot: needs --out DIR (where the flow files are written)")
    if picture and not out:
        raise BadInput("--picture: needs --out DIR (where flow.png is written)")
    if flags["snapshot_every"] is not None and not snapshot:
        raise BadInput("--snapshot-every: only with --snapshot")
    if picture and (missing := missing_library()):
        raise BadInput(f"--picture: {missing}")
    _commands().evaluate(**flags)


@main.command()
@click.option(
    "--resolution",
    type=click.Choice(RESOLUTIONS),
    default="standard",
    show_default=True,
)
@click.option("--steps", type=click.IntRange(min=1), default=20, show_default=True)
@click.option("--A", "amplitude", type=float, default=1.0, show_default=True)
@click.option("--k", "k", type=float, default=0.49, show_default=True)
@click.option(
    "--cache-dir",
    type=click.Path(file_okay=False),
    default=None,
    help="Force-system cache (default: none: the setup is timed in full).",
)
@click.option("--json", "as_json", is_flag=True, help="Last stdout line: the figures as JSON.")
@guarded
def bench(resolution, steps, amplitude, k, cache_dir, as_json):
    """Time N steps of the plate after setup against this machine's own limits, measured
    in the same run: seconds per step, the step's model flops and bytes, its roofline
    (transforms at the DGEMM rate plus the other passes at the copy rate) and the
    fraction of it achieved; setup time (force-system build) and peak memory."""
    _commands().bench(resolution, steps, amplitude, k, cache_dir, as_json)


@main.command()
@click.argument("case", type=click.Choice(["plate-re100"]))
@click.option(
    "--resolution",
    type=click.Choice(RESOLUTIONS),
    default="standard",
    show_default=True,
)
@click.option("--aoa", type=float, multiple=True, help="Angles of attack (default: 25 and 30).")
@click.option("--t-end", type=float, default=20.0, show_default=True)
@click.option("--out", type=click.Path(file_okay=False), help="Write each run's forces here.")
@click.option("--json", "as_json", is_flag=True, help="Last stdout line: the table as JSON.")
@guarded
def validate(case, resolution, aoa, t_end, out, as_json):
    """The stationary AR = 2 plate at Re = 100 against the published data: C_L and C_D
    averaged over the last 5 time units (t in [15, 20] by default)."""
    _commands().validate(case, resolution, aoa, t_end, out, as_json)


if __name__ == "__main__":  # pragma: no cover
    main()
