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
        _check(self.timeout >= 0, f"{p}.timeout", "must be >= 0")
        _check(self.sense in ("max", "min"), f"{p}.sense", "must be 'max' or 'min'")
        _check(
            self.resolution in ("quick", "standard", "fine"),
            f"{p}.resolution",
            "must be quick, standard or fine",
        )
        _check(0 <= self.aoa <= 90, f"{p}.aoa", "must be in [0, 90] degrees")
        _check(self.re > 0, f"{p}.re", "must be > 0")
        _check(self.periods >= 0, f"{p}.periods", "must be >= 0")


@dataclass(frozen=True)
class DesignConfig:
    initial: int = 20
    criterion: str = "ese"

    def validate(self, p: str) -> None:
        _check(self.initial >= 2, f"{p}.initial", "must be >= 2")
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
        _check(self.iterations >= 0, f"{p}.iterations", "must be >= 0")
        _check(self.max_evaluations >= 0, f"{p}.max_evaluations", "must be >= 0")
        _check(self.max_wall_s >= 0, f"{p}.max_wall_s", "must be >= 0")
        _check(not math.isnan(self.target), f"{p}.target", "must be a number")
        _check(self.kernel in ("se", "matern52"), f"{p}.kernel", "must be 'se' or 'matern52'")
        _check(self.prior_mean in ("data", "ml"), f"{p}.prior_mean", "must be 'data' or 'ml'")
        _check(self.restarts >= 0, f"{p}.restarts", "must be >= 0")
        _check(self.noise >= 0, f"{p}.noise", "must be >= 0")
        _check(
            self.margin_units in ("standardised", "raw"),
            f"{p}.margin_units",
            "must be 'standardised' or 'raw'",
        )
        _check(self.eta > 0, f"{p}.eta", "must be > 0")
        _check(0 <= self.memory <= 1, f"{p}.memory", "must be in [0, 1]")
        _check(
            self.raw_samples >= 16 and (self.raw_samples & (self.raw_samples - 1)) == 0,
            f"{p}.raw_samples",
            "must be a power of two >= 16",
        )
        _check(self.starts >= 1, f"{p}.starts", "must be >= 1")
        _check(0 <= self.duplicate_tol < 0.5, f"{p}.duplicate_tol", "must be in [0, 0.5)")
        _check(self.fantasy in ("believer", "liar"), f"{p}.fantasy", "must be 'believer' or 'liar'")


@dataclass(frozen=True)
class ExecutorConfig:
    kind: str = "local"
    workers: int = 1
    threads: int = 0  # threads per evaluation; 0 = cores // workers
    address: str = ""  # dask scheduler address; empty = start a cluster
    retries: int = 1  # re-runs of an evaluation whose worker died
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
        _check(self.workers >= 1, f"{p}.workers", "must be >= 1")
        _check(self.threads >= 0, f"{p}.threads", "must be >= 0")
        _check(self.retries >= 0, f"{p}.retries", "must be >= 0")


@dataclass(frozen=True)
class PlotsConfig:
    enabled: bool = True
    snapshots: tuple[int, ...] = (0, 5, 10, 15)
    resolution: int = 60
    contrast_grids: tuple[int, ...] = (9, 17)

    def validate(self, p: str) -> None:
        _check(all(s >= 0 for s in self.snapshots), f"{p}.snapshots", "must be >= 0")
        _check(self.resolution >= 5, f"{p}.resolution", "must be >= 5")
        _check(all(g >= 2 for g in self.contrast_grids), f"{p}.contrast_grids", "must be >= 2")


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


def _coerce(key: str, value: Any, typ: Any) -> Any:
    origin = get_origin(typ)
    if origin is tuple:
        _check(isinstance(value, list | tuple), key, f"must be a list, got {type(value).__name__}")
        (inner, _ell) = get_args(typ)
        return tuple(_coerce(f"{key}[{i}]", v, inner) for i, v in enumerate(value))
    if typ is bool:
        _check(isinstance(value, bool), key, f"must be true or false, got {value!r}")
        return value
    if typ is int:
        _check(
            isinstance(value, int) and not isinstance(value, bool),
            key,
            f"must be an integer, got {value!r}",
        )
        return value
    if typ is float:
        _check(
            isinstance(value, int | float) and not isinstance(value, bool),
            key,
            f"must be a number, got {value!r}",
        )
        return float(value)
    if typ is str:
        _check(isinstance(value, str), key, f"must be a string, got {value!r}")
        return value
    raise TypeError(typ)  # pragma: no cover - schema error


def _section(cls, raw: Any, name: str):
    _check(isinstance(raw, dict), name, "must be a table")
    hints = get_type_hints(cls)
    known = {f.name for f in fields(cls)}
    for k in raw:
        _check(k in known, f"{name}.{k}", "unknown key (known: " + ", ".join(sorted(known)) + ")")
    obj = cls(**{k: _coerce(f"{name}.{k}", v, hints[k]) for k, v in raw.items()})
    obj.validate(name)
    return obj


def _variables(raw: Any) -> tuple[tuple[str, float, float], ...]:
    _check(isinstance(raw, dict), "variables", "must be a table of name = [low, high]")
    out = []
    for name, b in raw.items():
        key = f"variables.{name}"
        _check(name.isidentifier(), key, "a variable name must be an identifier")
        _check(isinstance(b, list) and len(b) == 2, key, "must be [low, high]")
        lo, hi = (_coerce(key, v, float) for v in b)
        _check(math.isfinite(lo) and math.isfinite(hi), key, "bounds must be finite")
        _check(lo < hi, key, f"empty or inverted bounds [{lo:g}, {hi:g}]")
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
        _check(k in top, k, "unknown key (known: " + ", ".join(sorted(top)) + ")")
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
        import string

        used = {f for _, f, _, _ in string.Formatter().parse(obj.command) if f}
        unknown = used - {n for n, _, _ in kw["variables"]}
        _check(
            not unknown,
            "objective.command",
            "template names undefined variables: " + ", ".join(sorted(unknown)),
        )
    return Config(**kw)


def load(path: str | Path) -> Config:
    """Read and validate a TOML file."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: malformed TOML ({e})") from None
    return from_dict(raw)


# -- writing ---------------------------------------------------------------------------
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(type(v))


def to_toml(cfg: Config) -> str:
    """The fully resolved configuration as TOML (every key, defaults included)."""
    d = cfg.to_dict()
    lines = [f"seed = {d['seed']}", ""]
    for sec in ("objective", "variables", "design", "optimizer", "executor", "plots"):
        lines.append(f"[{sec}]")
        for k, v in d[sec].items():
            lines.append(f"{k} = {_toml_value(v)}")
        lines.append("")
    return "\n".join(lines)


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
