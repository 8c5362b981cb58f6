"""Configuration: TOML -> validated frozen dataclasses -> objects.

Every key is checked once here. Unknown keys, wrong types and out-of-range values
raise :class:`ConfigError`, whose message names the key (``optimizer.iterations``).
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

import numpy as np
import tomli_w

from .acquisition import DEFAULT_PORTFOLIO, portfolio
from .defaults import (
    FAILURES,
    MAX_THREADS,
    MAX_WORKERS,
    MF_STOP_MIN_TOP_PER_DIM,
    PLATE_PRIOR_COSTS,
    PRESETS,
    SEED_METHOD,
    method_for,
)
from .exits import ConfigError, require, short
from .extras import missing_library
from .history import is_reserved
from .mf_design import design_cost
from .objectives import KINDS, MULTI_FIDELITY
from .settings import LENGTH_PRIORS, NOISE_PRIORS, GPSettings, MaximiserSettings

_SEED = PRESETS[SEED_METHOD]
_MAX = MaximiserSettings()  # the maximiser's defaults, owned by settings.py


MF_KINDS = ("forrester-mf", "branin-mf", "hartmann3-mf")


# Upper limits, so that an extreme value is refused at once rather than run for hours
# or allocate without end.
MAX_STRING = 100_000  # characters of any string (a command line is at most 128 KiB)
MAX_INITIAL = 1000  # the optimal Latin hypercube's cost grows quickly with its size
MAX_ITERATIONS = 100_000
MAX_GRID = 1000  # plots.resolution, plots.contrast_grids: points per axis
MAX_NOISE = 100.0  # optimizer.noise, in standard deviations of the objective


_check = require


@dataclass(frozen=True)
class ObjectiveConfig:
    """``[objective]``: ``kind`` names a registered objective (objectives.registry:
    cosine, branin, hartmann3, hartmann6, command, plate; the multi-fidelity problems
    forrester-mf, branin-mf, hartmann3-mf, whose top level alone is then the
    objective; python, a Python callable that the Python API passes), and
    ``settings`` holds its own table ``[objective.<kind>]`` (the kind's settings
    class, owned by its module; default: that class's defaults)."""

    kind: str = "cosine"
    settings: Any = None

    def __post_init__(self) -> None:
        if self.settings is None and self.kind in KINDS:
            object.__setattr__(self, "settings", KINDS[self.kind].settings())

    @property
    def sense(self) -> str:
        """ "max", or "min" for a kind whose settings minimise (a command, a function)."""
        return getattr(self.settings, "sense", "max")


def nest_objective(raw: dict[str, Any]) -> tuple[dict[str, Any], str, list[str]]:
    """The one reader of both forms of ``[objective]``: the table form ``kind = K``
    plus ``[objective.K]``, and the flat form, whose keys sit in ``[objective]``
    itself (``kind = "plate"``, ``resolution = "quick"``). Returns the table form
    ``{"kind": K, K: {...}}``, the key prefix the kind's keys were read under (for
    messages: ``objective`` for the flat form) and the problems found, each a line
    ``key: what is wrong`` (a key of no kind, another kind's table or a key of another
    kind set to other than its default, a key given in both forms). Configurations and
    run directories written before the kinds had tables of their own hold the flat
    form with every kind's keys side by side, each at its default unless it is the
    named kind's: those of the other kinds are dropped."""
    kind = raw.get("kind", "cosine")
    spec = KINDS.get(kind) if isinstance(kind, str) else None
    own = {f.name for f in fields(spec.settings)} if spec else set()
    # the kind's table; a kind may have a key of its own name (command's command)
    table = raw.get(kind) if isinstance(kind, str) else None
    table = table if isinstance(table, dict) else None
    nested = dict(table) if table is not None else {}
    problems = []
    if isinstance(kind, str) and kind in raw and table is None and kind not in own:
        problems.append(f"objective.{kind}: must be a table")
    flat = []
    for k, v in raw.items():
        if k == "kind" or (k == kind and (table is not None or k not in own)):
            continue
        if k in own:
            if k in nested:
                problems.append(f"objective.{k[:60]}: given twice, here and in [objective.{kind}]")
            nested[k] = v
            flat.append(k)
            continue
        if k in KINDS and isinstance(v, dict):
            problems.append(
                f"objective.{k[:60]}: the table of objective {k!r}, not of kind = {kind!r}"
            )
            continue
        legacy = [n for n in KINDS if n != kind and k in _fields_of(n)]
        if legacy and any(v == _fields_of(n)[k] for n in legacy):
            continue  # another kind's key at its default, as the flat form wrote it
        if legacy:
            problems.append(
                f"objective.{k[:60]}: a key of objective {legacy[0]!r}, not of kind = {kind!r}"
                + (f" (its keys: {', '.join(sorted(own))})" if own else " (it has no keys)")
            )
            continue
        known = ["kind", *([kind] if own else []), *sorted(own)]
        problems.append(f"objective.{k[:60]}: unknown key (known: " + ", ".join(known) + ")")
    out: dict[str, Any] = {"kind": kind}
    if nested or table is not None:
        out[kind] = nested
    prefix = "objective" if flat else f"objective.{kind}"
    return out, prefix, problems


def _fields_of(kind: str) -> dict[str, Any]:
    """A registered kind's settings keys and their defaults."""
    return {f.name: f.default for f in fields(KINDS[kind].settings)}


@dataclass(frozen=True)
class DesignConfig:
    initial: int = 20
    criterion: str = "ese"

    def validate(self, p: str) -> None:
        _check(2 <= self.initial <= MAX_INITIAL, f"{p}.initial", f"must be in [2, {MAX_INITIAL}]")
        _check(
            self.criterion in ("ese", "maximin", "center", "centermaximin", "correlation"),
            f"{p}.criterion",
            "must be one of ese, maximin, center, centermaximin, correlation",
        )


@dataclass(frozen=True)
class OptimizerConfig:
    """``method`` names a preset (defaults.PRESETS) that fills the keys it names which
    the configuration leaves out (``from_dict`` picks the objective's default preset,
    defaults.method_for); the defaults here are the "seed" preset's."""

    method: str = SEED_METHOD
    iterations: int = 15
    max_evaluations: int = 0  # 0 = no limit beyond iterations
    max_wall_s: float = 0.0  # 0 = no limit
    target: float = math.inf  # stop once the best value reaches it
    kernel: str = _SEED["kernel"]
    ard: bool = _SEED["ard"]
    prior_mean: str = _SEED["prior_mean"]
    restarts: int = _SEED["restarts"]
    noise: float = _SEED["noise"]  # fixed noise std (standardised units); 0 = fitted
    priors: bool = _SEED["priors"]  # MAP with the GP's priors instead of ML-II
    warp: str = _SEED["warp"]  # output warp before standardisation: none or yeo-johnson
    noise_prior: str = _SEED["noise_prior"]  # under priors: low or log-uniform
    length_prior: str = _SEED["length_prior"]  # under priors with ARD: LENGTH_PRIORS
    margin_units: str = _SEED["margin_units"]
    eta: float = _SEED["eta"]
    memory: float = _SEED["memory"]
    hedge_floor: float = _SEED["hedge_floor"]  # hedge.py: in standard deviations; 0 = none
    raw_samples: int = _MAX.raw_samples
    starts: int = _MAX.starts
    duplicate_tol: float = _MAX.duplicate_tol
    fantasy: str = "believer"  # pending points in parallel runs: believer or liar
    portfolio: tuple[str, ...] = DEFAULT_PORTFOLIO  # the hedge's members, by name
    # failed evaluations: "excluded" (never proposed again) or "modelled" (also a
    # classifier of success weighting the acquisitions, feasibility.py)
    failures: str = _SEED["failures"]

    def gp_settings(self) -> GPSettings:
        """The surrogate's settings (kernel, ARD, restarts, prior mean, noise, priors,
        output warping)."""
        return GPSettings(
            kernel=self.kernel,
            ard=self.ard,
            restarts=self.restarts,
            prior_mean=self.prior_mean,
            noise=self.noise or None,
            priors=self.priors,
            warp=self.warp,
            noise_prior=self.noise_prior,
            length_prior=self.length_prior,
        )

    def max_settings(self) -> MaximiserSettings:
        """The settings of the maximisation of the acquisitions and the mean."""
        return MaximiserSettings(self.raw_samples, self.starts, self.duplicate_tol)

    def validate(self, p: str) -> None:
        _check(self.method in PRESETS, f"{p}.method", "must be one of " + ", ".join(PRESETS))
        _check(
            0 <= self.iterations <= MAX_ITERATIONS,
            f"{p}.iterations",
            f"must be in [0, {MAX_ITERATIONS}]",
        )
        _check(self.max_evaluations >= 0, f"{p}.max_evaluations", "must be >= 0")
        _check(self.max_wall_s >= 0, f"{p}.max_wall_s", "must be >= 0")
        _check(not math.isnan(self.target), f"{p}.target", "must be a number")
        _check(self.kernel in ("se", "matern52"), f"{p}.kernel", "must be 'se' or 'matern52'")
        _check(self.prior_mean in ("data", "ml"), f"{p}.prior_mean", "must be 'data' or 'ml'")
        _check(0 <= self.restarts <= 100, f"{p}.restarts", "must be in [0, 100]")
        _check(self.warp in ("none", "yeo-johnson"), f"{p}.warp", "must be 'none' or 'yeo-johnson'")
        _check(
            self.noise_prior in NOISE_PRIORS,
            f"{p}.noise_prior",
            "must be " + " or ".join(repr(v) for v in NOISE_PRIORS),
        )
        _check(
            self.length_prior in LENGTH_PRIORS,
            f"{p}.length_prior",
            "must be " + " or ".join(repr(v) for v in LENGTH_PRIORS),
        )
        _check(
            0 <= self.noise <= MAX_NOISE,
            f"{p}.noise",
            f"must be in [0, {MAX_NOISE:g}] (standardised units; 0 = fitted)",
        )
        _check(
            self.margin_units in ("standardised", "raw"),
            f"{p}.margin_units",
            "must be 'standardised' or 'raw'",
        )
        _check(0 < self.eta < math.inf, f"{p}.eta", "must be > 0 and finite")
        _check(0 <= self.memory <= 1, f"{p}.memory", "must be in [0, 1]")
        _check(0 <= self.hedge_floor < math.inf, f"{p}.hedge_floor", "must be >= 0 and finite")
        _check(
            16 <= self.raw_samples <= 2**20 and (self.raw_samples & (self.raw_samples - 1)) == 0,
            f"{p}.raw_samples",
            "must be a power of two in [16, 2^20]",
        )
        _check(1 <= self.starts <= 100, f"{p}.starts", "must be in [1, 100]")
        _check(0 <= self.duplicate_tol < 0.5, f"{p}.duplicate_tol", "must be in [0, 0.5)")
        _check(self.fantasy in ("believer", "liar"), f"{p}.fantasy", "must be 'believer' or 'liar'")
        _check(
            self.failures in FAILURES,
            f"{p}.failures",
            "must be " + " or ".join(repr(v) for v in FAILURES),
        )
        try:
            portfolio(self.portfolio)
        except ValueError as e:
            raise ConfigError(f"{p}.portfolio: {e}") from None


@dataclass(frozen=True)
class ExecutorConfig:
    kind: str = "local"
    workers: int = 1
    threads: int = 0  # threads per evaluation; 0 = cores // workers
    address: str = ""  # dask scheduler address; empty = start a cluster
    dashboard: str = ""  # a LocalCluster's dashboard address; empty = no HTTP server
    retries: int = 1  # re-runs of an evaluation whose worker died
    # "proposal": results are told to the optimiser in the order the points were
    # proposed, so the history does not depend on which evaluation finishes first;
    # "arrival": as they come back (no worker waits for an earlier evaluation)
    order: str = "proposal"
    jobqueue: str = ""  # "slurm" or "pbs": start a dask-jobqueue cluster
    queue: str = ""
    walltime: str = ""
    memory: str = ""
    account: str = ""

    def validate(self, p: str) -> None:
        _check(self.jobqueue in ("", "slurm", "pbs"), f"{p}.jobqueue", "must be 'slurm' or 'pbs'")
        _check(
            not (self.jobqueue and self.address),
            f"{p}.address",
            "give either address or jobqueue, not both",
        )
        _check(
            self.kind == "dask" or not (self.jobqueue or self.address),
            f"{p}.kind",
            "address and jobqueue need kind = 'dask'",
        )
        _check(self.kind in ("local", "dask"), f"{p}.kind", "must be 'local' or 'dask'")
        _check(
            not self.dashboard or (self.kind == "dask" and not self.address and not self.jobqueue),
            f"{p}.dashboard",
            "only for a Dask LocalCluster (kind = 'dask' without address or jobqueue)",
        )
        _check(1 <= self.workers <= MAX_WORKERS, f"{p}.workers", f"must be in [1, {MAX_WORKERS}]")
        _check(0 <= self.threads <= MAX_THREADS, f"{p}.threads", f"must be in [0, {MAX_THREADS}]")
        _check(0 <= self.retries <= 100, f"{p}.retries", "must be in [0, 100]")
        _check(
            self.order in ("proposal", "arrival"), f"{p}.order", "must be 'proposal' or 'arrival'"
        )


@dataclass(frozen=True)
class PlotsConfig:
    enabled: bool = True
    snapshots: tuple[int, ...] = (0, 5, 10, 15)
    resolution: int = 60
    contrast_grids: tuple[int, ...] = (9, 17)
    flow_picture: bool = False

    def validate(self, p: str) -> None:
        _check(all(s >= 0 for s in self.snapshots), f"{p}.snapshots", "must be >= 0")
        _check(5 <= self.resolution <= MAX_GRID, f"{p}.resolution", f"must be in [5, {MAX_GRID}]")
        _check(
            all(2 <= g <= MAX_GRID for g in self.contrast_grids),
            f"{p}.contrast_grids",
            f"must be in [2, {MAX_GRID}]",
        )


PLATE_LEVELS = ("quick", "standard", "fine")  # the solver's resolutions, coarsest first
COST_SOURCES = ("measured", "prior")
MAX_BUDGET = 1e6  # fidelity.budget, in top-level evaluations


@dataclass(frozen=True)
class FidelityConfig:
    """``[fidelity]``: the levels of a multi-fidelity campaign, cheapest first (none:
    a single-fidelity campaign). ``budget`` is the campaign's total cost in top-level
    evaluations; ``prior_costs`` the relative cost of one evaluation per level, used
    until a level has been measured (``cost = "measured"``: the mean wall time of its
    evaluations) or throughout (``cost = "prior"``); ``initial`` the nested design's
    points per level (empty: mf_loop.initial_sizes); ``stop_tolerance`` the stop rule's
    tolerance, relative to each level's error (0 = off); ``stop_min_top_per_dim`` the
    top-level evaluations per design variable before the rule may end the campaign."""

    levels: tuple[str, ...] = ()
    budget: float = 0.0
    prior_costs: tuple[float, ...] = ()
    cost: str = "measured"
    initial: tuple[int, ...] = ()
    stop_tolerance: float = 0.0
    stop_min_top_per_dim: float = MF_STOP_MIN_TOP_PER_DIM

    @property
    def on(self) -> bool:
        return bool(self.levels)

    def _check_per_level(self, values, key: str, what: str) -> None:
        n = len(self.levels)
        _check(len(values) == n, key, f"one {what} per level ({n}), got {len(values)}")

    def validate(self, p: str) -> None:
        _check(len(self.levels) >= 2, f"{p}.levels", "at least two levels, cheapest first")
        for i, name in enumerate(self.levels):
            _check(
                re.fullmatch(r"[A-Za-z0-9_.+-]{1,40}", name) is not None,
                f"{p}.levels[{i}]",
                f"{_short(name)} is not a level name (letters, digits, _ . + -)",
            )
        _check(len(set(self.levels)) == len(self.levels), f"{p}.levels", "a level is named twice")
        _check(
            math.isfinite(self.budget) and 0 < self.budget <= MAX_BUDGET,
            f"{p}.budget",
            f"the total cost in top-level evaluations, required, in (0, {MAX_BUDGET:g}]",
        )
        if self.prior_costs:
            self._check_per_level(self.prior_costs, f"{p}.prior_costs", "cost")
            _check(
                all(math.isfinite(c) and 0 < c <= 1e12 for c in self.prior_costs),
                f"{p}.prior_costs",
                "every cost must be > 0 and finite",
            )
        _check(self.cost in COST_SOURCES, f"{p}.cost", "must be 'measured' or 'prior'")
        if self.initial:
            self._check_per_level(self.initial, f"{p}.initial", "size")
            _check(
                all(2 <= n <= MAX_INITIAL for n in self.initial),
                f"{p}.initial",
                f"every size must be in [2, {MAX_INITIAL}]",
            )
            _check(
                list(self.initial) == sorted(self.initial, reverse=True),
                f"{p}.initial",
                "the design is nested: a level cannot have more points than the one below",
            )
        _check(
            math.isfinite(self.stop_tolerance) and 0 <= self.stop_tolerance <= 1e6,
            f"{p}.stop_tolerance",
            "must be >= 0 and finite (0 = off)",
        )
        _check(
            math.isfinite(self.stop_min_top_per_dim) and 0 <= self.stop_min_top_per_dim <= 1e6,
            f"{p}.stop_min_top_per_dim",
            "must be >= 0 and finite (0 = no minimum)",
        )


@dataclass(frozen=True)
class Config:
    seed: int = 0
    objective: ObjectiveConfig = field(default_factory=ObjectiveConfig)
    variables: tuple[tuple[str, float, float], ...] = ()
    design: DesignConfig = field(default_factory=DesignConfig)
    optimizer: OptimizerConfig = field(default_factory=OptimizerConfig)
    executor: ExecutorConfig = field(default_factory=ExecutorConfig)
    plots: PlotsConfig = field(default_factory=PlotsConfig)
    fidelity: FidelityConfig = field(default_factory=FidelityConfig)

    # -- derived -------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v[0] for v in self.variables)

    @property
    def bounds(self):
        return np.array([[v[1], v[2]] for v in self.variables], dtype=float)

    @property
    def campaign_evaluations(self) -> int:
        """The initial design plus the iterations."""
        return self.design.initial + self.optimizer.iterations

    @property
    def planned_evaluations(self) -> int:
        """The campaign's evaluations, capped by max_evaluations."""
        n = self.campaign_evaluations
        if self.optimizer.max_evaluations:
            n = min(n, self.optimizer.max_evaluations)
        return n

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["variables"] = {n: [lo, hi] for n, lo, hi in self.variables}
        for sec in ("optimizer", "plots"):
            for k, v in d[sec].items():
                if isinstance(v, tuple):
                    d[sec][k] = list(v)
        if math.isinf(d["optimizer"]["target"]):
            del d["optimizer"]["target"]
        # [objective] kind = K and its table [objective.K] (none for a kind without keys)
        kind = self.objective.kind
        table = {
            k: list(v) if isinstance(v, tuple) else v
            for k, v in d["objective"].pop("settings").items()
        }
        d["objective"] = {"kind": kind, **({kind: table} if table else {})}
        if not self.fidelity.on:
            del d["fidelity"]  # a single-fidelity run's files are as they were
        else:
            for k, v in d["fidelity"].items():
                if isinstance(v, tuple):
                    d["fidelity"][k] = list(v)
            # keys the levels and the budget replace (refused when given)
            for sec, k in FIDELITY_REPLACES:
                (d[sec].get(kind, {}) if sec == "objective" else d[sec]).pop(k, None)
        return d


SECTIONS = {
    "objective": ObjectiveConfig,  # read by _objective: its kind's table
    "design": DesignConfig,
    "optimizer": OptimizerConfig,
    "executor": ExecutorConfig,
    "plots": PlotsConfig,
    "fidelity": FidelityConfig,
}

# Keys that [fidelity] replaces: the levels name the plate's resolutions, the budget
# and the nested design count the evaluations.
FIDELITY_REPLACES = (
    ("objective", "resolution"),
    ("design", "initial"),
    ("optimizer", "iterations"),
)


_short = short


def _coerce(key: str, value: Any, typ: Any) -> Any:
    origin = get_origin(typ)
    if origin is tuple:
        _check(isinstance(value, list | tuple), key, f"must be a list, got {type(value).__name__}")
        (inner, _ell) = get_args(typ)
        return tuple(_coerce(f"{key}[{i}]", v, inner) for i, v in enumerate(value))
    if typ is bool:
        _check(isinstance(value, bool), key, f"must be true or false, got {_short(value)}")
        return value
    if typ is int:
        _check(
            isinstance(value, int) and not isinstance(value, bool),
            key,
            f"must be an integer, got {_short(value)}",
        )
        return value
    if typ is float:
        _check(
            isinstance(value, int | float) and not isinstance(value, bool),
            key,
            f"must be a number, got {_short(value)}",
        )
        return float(value)
    if typ is str:
        _check(isinstance(value, str), key, f"must be a string, got {_short(value)}")
        _check(
            len(value) <= MAX_STRING,
            key,
            f"a string of {len(value)} characters (at most {MAX_STRING})",
        )
        return value
    raise TypeError(typ)  # pragma: no cover - schema error


def _section(cls, raw: Any, name: str):
    _check(isinstance(raw, dict), name, "must be a table")
    hints = get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    for k in raw:
        _check(
            k in known, f"{name}.{k[:60]}", "unknown key (known: " + ", ".join(sorted(known)) + ")"
        )
    obj = cls(**{k: _coerce(f"{name}.{k}", v, hints[k]) for k, v in raw.items()})
    obj.validate(name)
    return obj


def _with_preset(raw: dict[str, Any], kind: str, multi_fidelity: bool) -> dict[str, Any]:
    """The optimizer table with its preset's values for the keys it leaves out (the
    preset it names, else the default of an objective of ``kind``)."""
    default = method_for(kind, multi_fidelity)
    method = _coerce("optimizer.method", raw.get("method", default), str)
    _check(
        method in PRESETS,
        "optimizer.method",
        f"unknown method {_short(method)} (one of " + ", ".join(PRESETS) + ")",
    )
    return {**PRESETS[method], "method": method, **raw}


def _variables(raw: Any) -> tuple[tuple[str, float, float], ...]:
    _check(isinstance(raw, dict), "variables", "must be a table of name = [low, high]")
    out = []
    for name, b in raw.items():
        key = f"variables.{name[:60]}"
        _check(name.isidentifier(), key, "a variable name must be an identifier")
        _check(not is_reserved(name), key, "the name of a history.csv column; choose another")
        _check(isinstance(b, list) and len(b) == 2, key, "must be [low, high]")
        lo, hi = (_coerce(key, v, float) for v in b)
        _check(math.isfinite(lo) and math.isfinite(hi), key, "bounds must be finite")
        _check(lo < hi, key, f"empty or inverted bounds [{lo:g}, {hi:g}]")
        _check(math.isfinite(hi - lo), key, f"the width of [{lo:g}, {hi:g}] overflows")
        out.append((name, lo, hi))
    return tuple(out)


def default_variables(obj: ObjectiveConfig) -> tuple[tuple[str, float, float], ...]:
    """The kind's own design variables (none for a command or a function)."""
    kind = KINDS[obj.kind]
    return kind.variables(obj.settings) if kind.variables is not None else ()


def _objective(raw: Any) -> tuple[ObjectiveConfig, str]:
    """``[objective]`` in either form (:func:`nest_objective`), validated, and the key
    prefix of its kind's settings."""
    _check(isinstance(raw, dict), "objective", "must be a table")
    kind = _coerce("objective.kind", raw.get("kind", "cosine"), str)
    _check(
        kind in KINDS,
        "objective.kind",
        f"unknown objective {_short(kind)} (one of " + ", ".join(KINDS) + ")",
    )
    nested, prefix, problems = nest_objective(raw)
    if problems:
        raise ConfigError(problems[0])
    settings = _section(KINDS[kind].settings, nested.get(kind, {}), prefix)
    return ObjectiveConfig(kind, settings), prefix


def from_dict(raw: dict[str, Any]) -> Config:
    """Validate a parsed TOML document."""
    top = {"seed", "variables", *SECTIONS}
    for k in raw:
        _check(k in top, k[:60], "unknown key (known: " + ", ".join(sorted(top)) + ")")
    kw: dict[str, Any] = {}
    if "seed" in raw:
        kw["seed"] = _coerce("seed", raw["seed"], int)
        _check(kw["seed"] >= 0, "seed", "must be >= 0")
    obj, prefix = _objective(raw.get("objective", {}))
    kw["objective"] = obj
    for name, cls in SECTIONS.items():
        if name in raw and name not in ("objective", "optimizer"):
            kw[name] = _section(cls, raw[name], name)
    sec = raw.get("optimizer", {})
    fid = kw.get("fidelity", FidelityConfig())
    kw["optimizer"] = _section(
        OptimizerConfig,
        _with_preset(sec, obj.kind, fid.on) if isinstance(sec, dict) else sec,
        "optimizer",
    )
    if fid.on:
        o = kw["optimizer"]
        _check(o.warp == "none", "optimizer.warp", "not available with [fidelity]")
        _check(not o.priors, "optimizer.priors", "not available with [fidelity]")
    if "variables" in raw:
        kw["variables"] = _variables(raw["variables"])
    else:
        kw["variables"] = default_variables(obj)
    _check(len(kw["variables"]) >= 1, "variables", "at least one design variable is required")
    kind = KINDS[obj.kind]
    if kind.fixed_variables:
        want = tuple(n for n, _, _ in default_variables(obj))
        got = tuple(n for n, _, _ in kw["variables"])
        _check(
            got == want,
            "variables",
            f"objective {obj.kind!r} takes variables "
            + ", ".join(want)
            + ", got "
            + ", ".join(got),
        )
    fid = kw.get("fidelity", FidelityConfig())
    if fid.on:  # the levels first: the kind's checks run at each of them
        _check_fidelity(raw, obj, prefix, fid, kw)
    local = kw.get("executor", ExecutorConfig()).kind == "local"
    kind.check(obj.settings, kw["variables"], fid.levels, prefix, local)
    if kw.get("plots", PlotsConfig()).flow_picture:
        _check(obj.kind == "plate", "plots.flow_picture", "only for objective.kind = 'plate'")

        missing = missing_library()
        _check(missing is None, "plots.flow_picture", str(missing))
    return Config(**kw)


def _check_fidelity(
    raw: dict, obj: ObjectiveConfig, prefix: str, fid: FidelityConfig, kw: dict
) -> None:
    """[fidelity] against the objective: the plate's levels are its resolutions, an
    analytic problem's its own levels, a command's any names that its ``{fidelity}``
    placeholder receives; the keys the levels replace are not given; the budget holds
    the initial design."""
    given = nest_objective(raw.get("objective") or {})[0].get(obj.kind, {})
    for sec, k in FIDELITY_REPLACES:
        if sec == "objective" and obj.kind != "plate":
            continue
        _check(
            k not in (given if sec == "objective" else raw.get(sec) or {}),
            f"{prefix if sec == 'objective' else sec}.{k}",
            "not used with [fidelity] (set by fidelity.levels"
            + (")" if k == "resolution" else " and fidelity.budget)")
            + "; remove it",
        )
    levels = fid.levels
    if obj.kind == "plate":
        for i, name in enumerate(levels):
            _check(
                name in PLATE_LEVELS,
                f"fidelity.levels[{i}]",
                f"{_short(name)}: the plate's levels are its resolutions "
                + ", ".join(PLATE_LEVELS),
            )
        order = [PLATE_LEVELS.index(n) for n in levels]
        _check(order == sorted(order), "fidelity.levels", "cheapest first: quick, standard, fine")
    elif obj.kind in MF_KINDS:
        own = MULTI_FIDELITY[obj.kind].levels
        for i, name in enumerate(levels):
            _check(
                name in own,
                f"fidelity.levels[{i}]",
                f"{_short(name)}: {obj.kind}'s levels are " + ", ".join(own),
            )
        order = [own.index(n) for n in levels]
        _check(order == sorted(order), "fidelity.levels", "cheapest first: " + ", ".join(own))
    elif obj.kind == "command":
        _check(
            "{fidelity}" in obj.settings.command,
            f"{prefix}.command",
            "names no {fidelity} placeholder, which receives the level of fidelity.levels",
        )
        _check(
            bool(fid.prior_costs),
            "fidelity.prior_costs",
            "required for a command objective (the relative cost of one evaluation per level)",
        )
    else:
        _check(
            False,
            "fidelity.levels",
            f"objective {obj.kind!r} has no levels of fidelity (plate, command, "
            + ", ".join(MF_KINDS)
            + ")",
        )
    o = kw.get("optimizer", OptimizerConfig())
    _check(o.fantasy == "believer", "optimizer.fantasy", "only 'believer' with [fidelity]")

    costs = prior_costs(obj, fid)
    dim = len(kw["variables"])
    need = design_cost(dim, fid.budget, costs, fid.initial or None)
    _check(
        need <= fid.budget + 1e-9,
        "fidelity.budget",
        f"{fid.budget:g} is below the initial design's cost, {need:.4g} top-level evaluations "
        "at the prior costs",
    )


def prior_costs(obj: ObjectiveConfig, fid: FidelityConfig) -> tuple[float, ...]:
    """The prior relative cost of one evaluation per level: fidelity.prior_costs, else
    the analytic problem's own costs or the plate's (defaults.PLATE_PRIOR_COSTS)."""
    if fid.prior_costs:
        return tuple(fid.prior_costs)
    if obj.kind == "plate":
        return tuple(PLATE_PRIOR_COSTS[n] for n in fid.levels)
    if obj.kind in MF_KINDS:
        cls = MULTI_FIDELITY[obj.kind]
        return tuple(cls.costs[cls.levels.index(n)] for n in fid.levels)
    return (1.0,) * len(fid.levels)  # pragma: no cover - refused by _check_fidelity


def load(path: str | Path) -> Config:
    """Read and validate a TOML file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise ConfigError(f"{path}: line {line}: bytes that are not UTF-8 text") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: malformed TOML ({e})") from None
    return from_dict(raw)


# -- writing ---------------------------------------------------------------------------
def to_toml(cfg: Config) -> str:
    """The fully resolved configuration as TOML (every key, defaults included), written
    by tomli-w so that any string (newlines, quotes, non-ASCII names) reads back."""
    d = cfg.to_dict()
    doc = {"seed": d["seed"]}
    for sec in ("objective", "variables", "design", "optimizer", "executor", "plots"):
        doc[sec] = d[sec]
    if "fidelity" in d:
        doc["fidelity"] = d["fidelity"]
    return tomli_w.dumps(doc)


# Keys that may change when a run is resumed: they extend or steer it, not the study.
RESUMABLE = {
    ("optimizer", "iterations"),
    ("optimizer", "max_evaluations"),
    ("optimizer", "max_wall_s"),
    ("optimizer", "target"),
    ("executor", "*"),
    ("plots", "*"),
    ("objective.command", "timeout"),
    ("objective.plate", "cache_dir"),
    ("fidelity", "budget"),
    # the cost rule steers the accounting: a campaign resumed on machines or at loads
    # whose wall times do not compare with its earlier ones can go on at prior costs
    ("fidelity", "cost"),
    ("fidelity", "stop_tolerance"),
    ("fidelity", "stop_min_top_per_dim"),
}


def _default(sec: str, key: str) -> Any:
    """The default of ``sec.key`` as ``Config.to_dict`` writes it (None if unknown);
    ``objective.K``: the table of kind K."""
    if sec.startswith("objective.") and sec.split(".", 1)[1] in KINDS:
        found = {f.name: f for f in fields(KINDS[sec.split(".", 1)[1]].settings)}
        f = found.get(key)
    else:
        cls = SECTIONS.get(sec)
        f = {f.name: f for f in fields(cls)}.get(key) if cls else None
    if f is None or f.default is dataclasses.MISSING:
        return None
    return list(f.default) if isinstance(f.default, tuple) else f.default


# Keys added after runs were made, with the value every run made before them had.
ADDED = {("optimizer", "method"): "seed", ("optimizer", "failures"): "excluded"}


def normalised(d: dict[str, Any]) -> dict[str, Any]:
    """A resolved configuration as stored (config.toml, run.json; in either form of
    ``[objective]``) with its objective as sections ``objective`` (the kind) and
    ``objective.<kind>`` (its table), so that the flat form of a run made before the
    kinds had tables compares equal to the table form of the same configuration."""
    out = dict(d)
    obj = d.get("objective")
    if isinstance(obj, dict):
        nested = nest_objective(obj)[0]
        kind = nested["kind"]
        out["objective"] = {"kind": kind}
        if isinstance(kind, str):
            out[f"objective.{kind}"] = nested.get(kind, {})
    return out


def incompatibilities(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Keys whose values differ between a stored and a new resolved config and that
    define the study (so a run cannot be resumed with them changed), compared in
    their normalised form (:func:`normalised`). A key of ``ADDED`` missing from the
    stored one has the value it had before the key existed."""
    old, new = normalised(old), normalised(new)
    out = []
    for sec in sorted(set(old) | set(new)):
        a, b = old.get(sec), new.get(sec)
        if isinstance(a, dict) or isinstance(b, dict):
            a, b = a or {}, b or {}
            for k in sorted(set(a) | set(b)):
                if (sec, "*") in RESUMABLE or (sec, k) in RESUMABLE:
                    continue
                va, vb = a.get(k, ADDED.get((sec, k))), b.get(k, ADDED.get((sec, k)))
                if k not in a and (sec, k) not in ADDED and vb == _default(sec, k):
                    continue  # a key added since the run began, at its default
                if va != vb:
                    out.append(f"{sec}.{k} ({va!r} -> {vb!r})")
        elif a != b:
            out.append(f"{sec} ({a!r} -> {b!r})")
    return out
