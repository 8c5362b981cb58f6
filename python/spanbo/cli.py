"""The spanbo command line."""

from __future__ import annotations

import functools
import json
import math
import sys
from pathlib import Path

import click

from . import __version__
from .config import ConfigError


class BadInput(click.ClickException):
    """Bad input: one line on stderr, exit code 2."""

    exit_code = 2

    def show(self, file=None) -> None:
        click.echo(f"error: {self.format_message()}", err=True)


def guarded(fn):
    """Turns configuration errors into one-line messages with exit code 2 and
    Ctrl-C into a hint on how to resume."""

    @functools.wraps(fn)
    def wrapper(*a, **kw):
        try:
            return fn(*a, **kw)
        except ConfigError as e:
            raise BadInput(str(e)) from None
        except KeyboardInterrupt:
            click.echo("interrupted; run the same command again to resume", err=True)
            sys.exit(130)

    return wrapper


def _limit_blas_threads() -> None:
    """One process, many small dense operations: BLAS threads only oversubscribe."""
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1, user_api="blas")
    except ImportError:  # pragma: no cover
        pass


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
        px = ", ".join(f"{k} = {v:.6g}" for k, v in res.predicted_x.items())
        click.echo(
            f"best evaluated: {res.best_value:.6g} at {bx} "
            f"({res.evaluations} evaluations, {res.failed} failed)"
        )
        click.echo(
            f"surrogate optimum: {res.predicted_mean:.6g} +/- {res.predicted_sd:.2g} at {px}"
        )
        if res.out:
            click.echo(f"run directory: {res.out}")
    if as_json:
        click.echo(json.dumps(_jsonable(res.to_dict())))


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="spanbo")
def main() -> None:
    """Hedged Bayesian optimisation of a spanwise-oscillating flat plate."""


def _run_campaign(cfg, out, quiet: bool, as_json: bool) -> None:
    from .campaign import Campaign
    from .executors import make_executor

    _limit_blas_threads()
    camp = Campaign(cfg, out, progress=not quiet)
    res = camp.run(make_executor(cfg))
    _print_result(res, as_json)


@main.command()
@click.argument("config", required=False, type=click.Path(dir_okay=False))
@click.option(
    "--out",
    type=click.Path(file_okay=False),
    help="Run directory (default: runs/<config name>). An existing run there is resumed.",
)
@click.option("--quiet", is_flag=True, help="No progress bar or per-evaluation lines.")
@click.option("--json", "as_json", is_flag=True, help="Last stdout line: the result as JSON.")
@guarded
def optimize(config, out, quiet, as_json):
    """Run the optimisation that CONFIG (TOML) describes; without CONFIG, the default."""
    from .config import from_dict, load
    from .defaults import DEFAULT_NAME, default_config

    if config is None:
        cfg, name = from_dict(default_config()), DEFAULT_NAME
    else:
        cfg, name = load(config), Path(config).stem
    _run_campaign(cfg, out or Path("runs") / name, quiet, as_json)


@main.command("test-function")
@click.argument("name", type=click.Choice(["cosine", "branin", "hartmann3", "hartmann6"]))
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
    "--out",
    type=click.Path(file_okay=False),
    help="Run directory (default: none, nothing is written).",
)
@click.option("--quiet", is_flag=True, help="No progress bar or per-evaluation lines.")
@click.option("--json", "as_json", is_flag=True, help="Last stdout line: the result as JSON.")
@guarded
def test_function(name, seed, initial, iterations, margin_units, out, quiet, as_json):
    """Run the optimiser on an analytic problem (the study's check problem: cosine)."""
    from .config import from_dict

    cfg = from_dict(
        {
            "seed": seed,
            "objective": {"kind": name},
            "design": {"initial": initial},
            "optimizer": {"iterations": iterations, "margin_units": margin_units},
        }
    )
    _run_campaign(cfg, out, quiet, as_json)


@main.command()
@click.argument("run_dir", type=click.Path(file_okay=False))
@guarded
def plot(run_dir):
    """(Re)draw the figures of a run directory from its history."""
    from .campaign import load_run
    from .plots import plot_run

    load_run(run_dir)
    _limit_blas_threads()
    for p in plot_run(Path(run_dir)):
        click.echo(str(p))


@main.command()
@click.argument("run_dir", type=click.Path(file_okay=False))
@click.option("--json", "as_json", is_flag=True, help="Last stdout line: the summary as JSON.")
@guarded
def report(run_dir, as_json):
    """Best evaluated point, the surrogate's optimum and a table of all evaluations."""
    from .report import report_run

    _limit_blas_threads()
    text, summary = report_run(Path(run_dir))
    click.echo(text)
    if as_json:
        click.echo(json.dumps(_jsonable(summary)))


if __name__ == "__main__":  # pragma: no cover
    main()
