"""A problem stated in Python (an objective, its bounds, a few settings) as the
validated :class:`Config` a campaign runs, and the objective that evaluates it.

Every value is checked by config.py, as a TOML file's would be; a bad one raises
TypeError or ValueError (a :class:`ConfigError`) whose one line names the argument
the caller gave (``bounds['x']``, ``n_iter``, ``config['optimizer']['eta']``), not
the configuration key behind it. Defaults are config.py's, the study's: a 20-point
optimal Latin hypercube, 15 hedged iterations of the nine-member portfolio, seed 0.
"""

from __future__ import annotations

import copy
import math
import numbers
from collections.abc import Mapping, Sequence

from .config import Config, ConfigError, from_dict
from .executors import preflight
from .objectives.base import Objective
from .objectives.function import Function, describe
from .objectives.registry import KINDS

# configuration keys -> the arguments that set them
ARGUMENTS = {
    "seed": "seed",
    "design.initial": "n_initial",
    "optimizer.iterations": "n_iter",
    "executor.workers": "workers",
    "objective.sense": "minimize",
    "objective.python.sense": "minimize",
    "objective.command.sense": "minimize",
}


def _registered() -> tuple[str, ...]:
    """The registered objectives a campaign can name (not "python": a callable)."""
    return tuple(k for k in KINDS if k != "python")


def _set(raw: dict, kind: str | None = None, **keys) -> None:
    """Set ``objective.kind`` and keys of its table ``[objective.<kind>]``."""
    obj = raw["objective"]
    if kind is not None:
        obj["kind"] = kind
    name = obj.get("kind", "cosine")
    table = obj.get(name)
    obj[name] = {**(table if isinstance(table, Mapping) else {}), **keys}


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def _bounds(bounds) -> tuple[dict[str, list[float]], bool]:
    """``bounds`` as {name: [low, high]} and whether it was a list of pairs (whose
    variables are then named x1, x2, ...). Type errors raise TypeError."""
    if isinstance(bounds, Mapping):
        items, as_list = list(bounds.items()), False
    elif isinstance(bounds, Sequence) and not isinstance(bounds, str | bytes):
        items, as_list = [(f"x{i + 1}", b) for i, b in enumerate(bounds)], True
    else:
        raise TypeError(
            "bounds: must be a dict of name -> (low, high) or a list of (low, high) pairs, "
            f"got {type(bounds).__name__}"
        )
    out = {}
    for i, (name, b) in enumerate(items):
        where = f"bounds[{i}]" if as_list else f"bounds[{name!r}]"
        if not isinstance(name, str):
            raise TypeError(f"{where}: a variable name must be a string")
        if isinstance(b, str | bytes) or not isinstance(b, Sequence) or len(b) != 2:
            raise TypeError(f"{where}: must be a pair (low, high), got {_short(b)}")
        for v in b:
            if isinstance(v, bool) or not isinstance(v, numbers.Real):
                raise TypeError(f"{where}: bounds must be numbers, got {_short(v)}")
        out[name] = [float(b[0]), float(b[1])]
    return out, as_list


def _short(v) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _argument(key: str, as_list: bool, names: list[str]) -> str:
    """The argument behind a configuration key, as the caller wrote it."""
    if key in ARGUMENTS:
        return ARGUMENTS[key]
    if key == "variables":
        return "bounds"
    if key.startswith("variables."):
        name = key.split(".", 1)[1]
        return f"bounds[{names.index(name)}]" if as_list and name in names else f"bounds[{name!r}]"
    if key == "objective.kind":
        return "objective"
    section, _, rest = key.partition(".")
    return f"config[{section!r}]" + "".join(f"[{p!r}]" for p in rest.split(".") if p)


def _translate(e: ConfigError, as_list: bool, names: list[str]) -> ConfigError:
    key, sep, msg = str(e).partition(": ")
    if not sep:
        return e
    return ConfigError(f"{_argument(key, as_list, names)}: {msg}")


def configure(
    objective,
    bounds=None,
    *,
    n_initial: int | None = None,
    n_iter: int | None = None,
    seed: int | None = None,
    workers: int | None = None,
    minimize: bool = False,
    config: Mapping | None = None,
) -> tuple[Config, Objective | None]:
    """The configuration of a campaign of ``objective`` and, for a callable, the
    objective that calls it (None for a registered one: the campaign makes it).

    ``objective``: a callable (see objectives/function.py), an :class:`Objective`
    instance, a registered objective's name, or None for an optimiser driven by hand
    (ask/tell). ``bounds``: {name: (low, high)}, or a list of (low, high) pairs for
    variables x1, x2, ...; optional for a registered objective (its own box) and for
    an Objective with ``names`` and ``default_bounds``. ``n_initial`` (points of the
    optimal Latin hypercube), ``n_iter`` (hedged iterations), ``seed``, ``workers``
    (evaluations in flight; more than one runs them in worker processes, which need
    a picklable callable): None leaves config.py's default. ``minimize``: minimise
    instead of maximise (a callable or a command). ``config``: any further settings,
    as the sections of a TOML file, e.g. ``{"optimizer": {"kernel": "matern52"},
    "plots": {"enabled": False}}``."""
    if config is None:
        raw: dict = {}
    elif isinstance(config, Mapping):
        raw = copy.deepcopy(dict(config))
    else:
        raise TypeError(f"config: must be a dict of TOML sections, got {type(config).__name__}")
    for sec in ("objective", "design", "optimizer", "executor"):
        if sec in raw and not isinstance(raw[sec], Mapping):
            raise TypeError(f"config[{sec!r}]: must be a dict, got {type(raw[sec]).__name__}")
        raw[sec] = dict(raw.get(sec, {}))

    # the objective
    func = None
    if objective is None:  # ask/tell: the caller evaluates
        _set(raw, kind="python", function="(ask/tell)")
        if bounds is None and "variables" not in raw:
            raise TypeError("bounds: required (a dict of name -> (low, high))")
    elif isinstance(objective, str):
        if objective == "python" or objective not in _registered():
            raise ValueError(
                f"objective: unknown objective {_short(objective)} (a callable, or one of "
                + ", ".join(_registered())
                + ")"
            )
        raw["objective"]["kind"] = objective
    elif callable(objective):
        func = objective
        _set(raw, kind="python", function=describe(func)[:200])
        if bounds is None and getattr(func, "names", None):
            defaults = getattr(func, "default_bounds", ())
            if len(defaults) == len(func.names):
                bounds = dict(zip(func.names, defaults, strict=True))
        if bounds is None and "variables" not in raw:
            raise TypeError("bounds: required for a callable (a dict of name -> (low, high))")
    else:
        raise TypeError(
            "objective: must be a callable or the name of a registered objective, "
            f"got {type(objective).__name__}"
        )

    # the arguments: types here, values by config.py
    as_list, names = False, []
    if bounds is not None:
        if "variables" in raw:
            raise ValueError("bounds: also given as config['variables']; give them once")
        variables, as_list = _bounds(bounds)
        names = list(variables)
        raw["variables"] = variables
    for arg, value, sec, key in (
        ("n_initial", n_initial, "design", "initial"),
        ("n_iter", n_iter, "optimizer", "iterations"),
        ("seed", seed, None, "seed"),
        ("workers", workers, "executor", "workers"),
    ):
        if value is None:
            continue
        if not _is_int(value):
            raise TypeError(f"{arg}: must be an integer, got {_short(value)}")
        table = raw if sec is None else raw[sec]
        if key in table:
            where = f"config[{key!r}]" if sec is None else f"config[{sec!r}][{key!r}]"
            raise ValueError(f"{arg}: also given as {where}; give it once")
        table[key] = int(value)
    if not isinstance(minimize, bool):
        raise TypeError(f"minimize: must be True or False, got {_short(minimize)}")
    if minimize:
        if raw["objective"].get("kind") not in ("python", "command"):
            raise ValueError(
                f"minimize: objective {raw['objective'].get('kind')!r} is a maximisation "
                "problem; minimize is for a callable or a command"
            )
        _set(raw, sense="min")
    try:
        cfg = from_dict(raw)
    except ConfigError as e:
        raise _translate(e, as_list, names) from None
    ex = cfg.executor
    if ex.kind == "dask":
        try:
            preflight(cfg)  # dask installed, its scheduler reachable
        except ConfigError as e:
            raise _translate(e, as_list, names) from None
    if func is None:
        return cfg, None
    obj = Function(func, cfg.names, cfg.bounds.tolist(), cfg.objective.sense, as_list)
    if ex.kind == "local" and ex.workers > 1:  # a process pool pickles it (Dask: cloudpickle)
        obj.check_picklable(f"worker processes (workers = {ex.workers})")
    return cfg, obj


def check_finite(name: str, value) -> float:
    """``value`` as a float; TypeError or ValueError, in one line naming ``name``,
    unless it is a finite real number."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name}: must be a number, got {_short(value)}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{name}: must be finite, got {v}")
    return v
