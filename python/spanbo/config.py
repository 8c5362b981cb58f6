"""Configuration: TOML -> validated frozen dataclasses -> objects.

Every key is checked once here. Unknown keys, wrong types and out-of-range values
raise :class:`ConfigError`, whose message names the key (``optimizer.iterations``).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints


MF_KINDS = ("forrester-mf", "branin-mf", "hartmann3-mf")


class ConfigError(ValueError):
    """A bad configuration value; ``str()`` is one line naming the key."""


# Upper limits, so that an extreme value is refused at once rather than run for hours
# or allocate without end.
MAX_STRING = 100_000  # characters of any string (a command line is at most 128 KiB)
MAX_WORKERS = 256  # evaluations in flight
MAX_THREADS = 1024
MAX_INITIAL = 1000  # the optimal Latin hypercube's cost grows quickly with its size
MAX_ITERATIONS = 100_000
MAX_GRID = 1000  # plots.resolution, plots.contrast_grids: points per axis
MAX_NOISE = 100.0  # optimizer.noise, in standard deviations of the objective


def _check(cond: bool, key: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"{key}: {msg}")


@dataclass(frozen=True)
class ObjectiveConfig:
    """``kind``: cosine, branin, hartmann3, hartmann6, command or plate; or one of the
    multi-fidelity problems forrester-mf, branin-mf, hartmann3-mf, whose top level
    alone is then the objective."""

    kind: str = "cosine"
    # command objective
    command: str = ""
    key: str = "objective"
    timeout: float = 0.0  # seconds; 0 = none
    shell: bool = False
    workdir: str = ""
    sense: str = "max"
    # plate objective (the flow solver)
    resolution: str = "quick"
    aoa: float = 25.0
    re: float = 300.0
    periods: int = 0  # 0 = the solver's default
    cache_dir: str = ""

    def validate(self, p: str) -> None:
        kinds = ("cosine", "branin", "hartmann3", "hartmann6", "command", "plate", *MF_KINDS)
        _check(
            self.kind in kinds,
            f"{p}.kind",
            f"unknown objective {self.kind!r} (one of " + ", ".join(kinds) + ")",
        )
        if self.kind == "command":
            _check(bool(self.command.strip()), f"{p}.command", "required for kind = 'command'")
        _check(
            math.isfinite(self.timeout) and self.timeout >= 0,
            f"{p}.timeout",
            "must be >= 0 seconds and finite (0 = none)",
        )
        _check(self.sense in ("max", "min"), f"{p}.sense", "must be 'max' or 'min'")
        _check(
            self.resolution in ("quick", "standard", "fine"),
            f"{p}.resolution",
            "must be quick, standard or fine",
        )
        _check(0 <= self.aoa <= 90, f"{p}.aoa", "must be in [0, 90] degrees")
        _check(math.isfinite(self.re) and self.re > 0, f"{p}.re", "must be > 0 and finite")
        _check(self.periods >= 0, f"{p}.periods", "must be >= 0")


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
    iterations: int = 15
    max_evaluations: int = 0  # 0 = no limit beyond iterations
    max_wall_s: float = 0.0  # 0 = no limit
    target: float = math.inf  # stop once the best value reaches it
    kernel: str = "se"
    ard: bool = False
    prior_mean: str = "data"
    restarts: int = 5
    noise: float = 0.0  # fixed noise std (standardised units); 0 = fitted
    margin_units: str = "standardised"
    eta: float = 4.0
    memory: float = 0.7
    raw_samples: int = 1024
    starts: int = 5
    duplicate_tol: float = 1e-4
    fantasy: str = "believer"  # pending points in parallel runs: believer or liar

    def validate(self, p: str) -> None:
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
        _check(
            16 <= self.raw_samples <= 2**20 and (self.raw_samples & (self.raw_samples - 1)) == 0,
            f"{p}.raw_samples",
            "must be a power of two in [16, 2^20]",
        )
        _check(1 <= self.starts <= 100, f"{p}.starts", "must be in [1, 100]")
        _check(0 <= self.duplicate_tol < 0.5, f"{p}.duplicate_tol", "must be in [0, 0.5)")
        _check(self.fantasy in ("believer", "liar"), f"{p}.fantasy", "must be 'believer' or 'liar'")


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

    def validate(self, p: str) -> None:
        _check(all(s >= 0 for s in self.snapshots), f"{p}.snapshots", "must be >= 0")
        _check(5 <= self.resolution <= MAX_GRID, f"{p}.resolution", f"must be in [5, {MAX_GRID}]")
        _check(
            all(2 <= g <= MAX_GRID for g in self.contrast_grids),
            f"{p}.contrast_grids",
            f"must be in [2, {MAX_GRID}]",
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

    # -- derived -------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(v[0] for v in self.variables)

    @property
    def bounds(self):
        import numpy as np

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
        for sec in ("plots",):
            for k, v in d[sec].items():
                if isinstance(v, tuple):
                    d[sec][k] = list(v)
        if math.isinf(d["optimizer"]["target"]):
            del d["optimizer"]["target"]
        return d


SECTIONS = {
    "objective": ObjectiveConfig,
    "design": DesignConfig,
    "optimizer": OptimizerConfig,
    "executor": ExecutorConfig,
    "plots": PlotsConfig,
}


def _short(value: Any) -> str:
    """``repr`` of a value for a message, at most 60 characters."""
    r = repr(value)
    return r if len(r) <= 60 else r[:57] + "..."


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


def _variables(raw: Any) -> tuple[tuple[str, float, float], ...]:
    from .history import is_reserved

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
    from .objectives import ANALYTIC

    if obj.kind in ANALYTIC:
        cls = ANALYTIC[obj.kind]
        return tuple(
            (n, float(lo), float(hi))
            for n, (lo, hi) in zip(cls.names, cls.default_bounds, strict=True)
        )
    if obj.kind == "plate":
        return (("A", 0.0, 1.0), ("k", 0.0, 1.0))
    return ()


def from_dict(raw: dict[str, Any]) -> Config:
    """Validate a parsed TOML document."""
    top = {"seed", "variables", *SECTIONS}
    for k in raw:
        _check(k in top, k[:60], "unknown key (known: " + ", ".join(sorted(top)) + ")")
    kw: dict[str, Any] = {}
    if "seed" in raw:
        kw["seed"] = _coerce("seed", raw["seed"], int)
        _check(kw["seed"] >= 0, "seed", "must be >= 0")
    for name, cls in SECTIONS.items():
        if name in raw:
            kw[name] = _section(cls, raw[name], name)
    obj = kw.get("objective", ObjectiveConfig())
    if "variables" in raw:
        kw["variables"] = _variables(raw["variables"])
    else:
        kw["variables"] = default_variables(obj)
    _check(len(kw["variables"]) >= 1, "variables", "at least one design variable is required")
    if obj.kind in ("cosine", "branin", "hartmann3", "hartmann6", "plate", *MF_KINDS):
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
    if obj.kind == "command":
        _check_template(obj.command, kw["variables"])
        if kw.get("executor", ExecutorConfig()).kind == "local":
            _check_program(obj, kw["variables"])
    if obj.kind == "plate":
        _check_plate(obj, kw["variables"])
    return Config(**kw)


def _check_template(command: str, variables) -> None:
    """The command template names only design variables and renders (as the command
    objective renders it) with every variable at its bounds."""
    import string

    key = "objective.command"
    try:
        used = {f for _, f, _, _ in string.Formatter().parse(command) if f is not None}
    except ValueError as e:
        raise ConfigError(f"{key}: not a template ({e}; write {{{{ and }}}} for braces)") from None
    unknown = used - {n for n, _, _ in variables}
    _check(
        not unknown,
        key,
        "template names undefined variables: " + ", ".join(sorted(_short(u) for u in unknown)),
    )
    for i in (1, 2):
        try:
            command.format(**{n: repr(float(b[i - 1])) for n, *b in variables})
        except (ValueError, KeyError, IndexError, AttributeError, TypeError) as e:
            raise ConfigError(
                f"{key}: cannot fill in the template ({type(e).__name__}: {e})"
            ) from None


def _check_program(obj: ObjectiveConfig, variables) -> None:
    """On this machine (a local executor): ``workdir`` exists, and without a shell the
    program is found (by path, or on PATH)."""
    import os
    import shlex
    import shutil

    if obj.workdir:
        _check(Path(obj.workdir).is_dir(), "objective.workdir", f"no directory {obj.workdir!r}")
    if obj.shell:
        return
    try:
        argv = shlex.split(obj.command.format(**{n: repr(float(lo)) for n, lo, _ in variables}))
    except ValueError as e:
        raise ConfigError(f"objective.command: cannot be split into words ({e})") from None
    _check(bool(argv), "objective.command", "is empty")
    prog = argv[0]
    if os.sep in prog:
        path = Path(obj.workdir or ".") / prog
        ok = path.is_file() and os.access(path, os.X_OK)
    else:
        ok = shutil.which(prog) is not None
    _check(ok, "objective.command", f"no program {_short(prog)} (not found or not executable)")


def _check_plate(obj: ObjectiveConfig, variables) -> None:
    """The solver accepts the corners of the design box (A and k at both bounds) with
    this angle of attack, Reynolds number and resolution."""
    try:
        from .solver import PlateSpec, SpecError, check_spec

        check_spec(PlateSpec(A=0.0, k=0.0))
    except ImportError:  # pragma: no cover - a build without the solver
        return
    b = {n: (lo, hi) for n, lo, hi in variables}
    keys = {"A": "variables.A", "k": "variables.k", "aoa": "objective.aoa", "re": "objective.re"}
    for a in b["A"]:
        for k in b["k"]:
            spec = PlateSpec(
                A=a,
                k=k,
                resolution=obj.resolution,
                aoa=obj.aoa,
                re=obj.re,
                design_a_max=max(1.0, b["A"][1]),
                design_k_max=max(1.0, b["k"][1]),
            )
            try:
                check_spec(spec)
            except SpecError as e:
                what = f"{e.param} = {e.what}" if e.param else e.what
                raise ConfigError(f"{keys.get(e.param, 'objective')}: {what}") from None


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
    import tomli_w

    d = cfg.to_dict()
    doc = {"seed": d["seed"]}
    for sec in ("objective", "variables", "design", "optimizer", "executor", "plots"):
        doc[sec] = d[sec]
    return tomli_w.dumps(doc)


# Keys that may change when a run is resumed: they extend or steer it, not the study.
RESUMABLE = {
    ("optimizer", "iterations"),
    ("optimizer", "max_evaluations"),
    ("optimizer", "max_wall_s"),
    ("optimizer", "target"),
    ("executor", "*"),
    ("plots", "*"),
    ("objective", "timeout"),
    ("objective", "cache_dir"),
}


def incompatibilities(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """Keys whose values differ between a stored and a new resolved config and that
    define the study (so a run cannot be resumed with them changed)."""
    out = []
    for sec in sorted(set(old) | set(new)):
        a, b = old.get(sec), new.get(sec)
        if isinstance(a, dict) or isinstance(b, dict):
            a, b = a or {}, b or {}
            for k in sorted(set(a) | set(b)):
                if (sec, "*") in RESUMABLE or (sec, k) in RESUMABLE:
                    continue
                if a.get(k) != b.get(k):
                    out.append(f"{sec}.{k} ({a.get(k)!r} -> {b.get(k)!r})")
        elif a != b:
            out.append(f"{sec} ({a!r} -> {b!r})")
    return out
