"""A Python callable as the objective.

The callable takes the design variables as keyword arguments (``f(A=0.3, k=0.5)``),
or one argument holding them all: a dict by name, or, when the bounds were given as a
list of pairs, a list in their order. It returns a number, or an :class:`Evaluation`
(a value with extra outputs for the history's ``info``, or a failure of its own). As
for every objective, a call never raises: an exception, a value that is not a finite
number, or anything else returned, is a failed evaluation with a one-line reason.
"""

from __future__ import annotations

import inspect
import math
import numbers
import pickle
import traceback
from dataclasses import dataclass

import numpy as np

from ..exits import ConfigError, require
from .base import Evaluation, Objective
from .registry import Build, Kind, register

KEYWORDS, MAPPING, SEQUENCE = "keywords", "dict", "list"


def describe(func) -> str:
    """``module:qualname`` of a callable (of its class for an instance), for messages
    and for the run's configuration."""
    target = func if inspect.isfunction(func) or inspect.ismethod(func) else type(func)
    if inspect.isbuiltin(func) or isinstance(func, type):
        target = func
    module = getattr(target, "__module__", None) or "?"
    name = getattr(target, "__qualname__", None) or type(func).__qualname__
    return f"{module}:{name}"


def call_style(func, names: tuple[str, ...], as_list: bool = False) -> str:
    """How ``func`` takes the point: by keyword when it accepts every variable name
    (or ``**kwargs``), else as one positional argument (a dict, or a list when
    ``as_list``). Raises TypeError, in one line, when it can take neither."""
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):  # some builtins: assume one argument
        return SEQUENCE if as_list else MAPPING
    params = list(sig.parameters.values())
    by_kw = {
        p.name
        for p in params
        if p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY)
    }
    takes_kwargs = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)
    required = {
        p.name
        for p in params
        if p.default is inspect.Parameter.empty
        and p.kind not in (inspect.Parameter.VAR_POSITIONAL, inspect.Parameter.VAR_KEYWORD)
    }
    if (takes_kwargs or set(names) <= by_kw) and required <= set(names):
        return KEYWORDS
    positional = [
        p
        for p in params
        if p.kind in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    ]
    star = any(p.kind is inspect.Parameter.VAR_POSITIONAL for p in params)
    if (positional or star) and len(required) <= 1:
        return SEQUENCE if as_list else MAPPING
    raise TypeError(
        f"objective: {describe(func)}{sig} takes neither the variables "
        + ", ".join(names)
        + " as keyword arguments nor one argument holding them all"
    )


def one_line(text: str, limit: int = 300) -> str:
    """``text`` on one line (its lines joined by " | "), at most ``limit`` characters."""
    s = " | ".join(line.strip() for line in str(text).splitlines() if line.strip())
    return s if len(s) <= limit else s[: limit - 3] + "..."


class Function(Objective):
    """``func`` (see the module's docstring) over the variables ``names`` within
    ``bounds``; ``sense = "min"`` minimises it (the optimiser maximises -f, and the
    history records -f, as for a command objective)."""

    def __init__(
        self,
        func,
        names,
        bounds,
        sense: str = "max",
        as_list: bool = False,
        deterministic: bool = True,
    ):
        if not callable(func):
            raise TypeError(f"objective: must be callable, got {type(func).__name__}")
        self.func = func
        self.names = tuple(names)
        self.default_bounds = tuple(tuple(map(float, b)) for b in bounds)
        self.sign = 1.0 if sense == "max" else -1.0
        self.style = call_style(func, self.names, as_list)
        self.deterministic = deterministic
        self.description = describe(func)

    def check_picklable(self, why: str) -> None:
        """Raise TypeError, in one line, unless the callable can be sent to another
        process (``why``: what sends it, for the message)."""
        try:
            pickle.dumps(self.func)
        except Exception as e:  # noqa: BLE001 - pickling fails in many ways
            raise TypeError(
                f"objective: {self.description} cannot be pickled ({type(e).__name__}), "
                f"which {why} need: define it at module level (not as a lambda, closure "
                "or local function), or use workers = 1"
            ) from None

    def __call__(self, x: dict[str, float]) -> Evaluation:
        point = {n: float(x[n]) for n in self.names}
        try:
            if self.style == KEYWORDS:
                out = self.func(**point)
            elif self.style == SEQUENCE:
                out = self.func([point[n] for n in self.names])
            else:
                out = self.func(point)
        except Exception as e:  # noqa: BLE001 - an objective never raises
            frame = traceback.extract_tb(e.__traceback__)[-1]
            reason = one_line(f"{type(e).__name__}: {e}" if str(e) else type(e).__name__)
            return Evaluation.failed(reason, where=f"{frame.filename}:{frame.lineno}")
        return self._evaluation(out)

    def _evaluation(self, out) -> Evaluation:
        if isinstance(out, Evaluation):
            if out.status != "ok":
                return Evaluation(None, out.status, one_line(out.error), dict(out.info))
            out, info = out.value, dict(out.info)
        else:
            info = {}
        if isinstance(out, bool) or not isinstance(out, numbers.Real):
            # a numpy scalar or 0-d array is a number too
            if not (
                isinstance(out, np.ndarray | np.generic)
                and np.ndim(out) == 0
                and np.asarray(out).dtype.kind in "iuf"  # integers and reals
            ):
                what = type(out).__name__
                return Evaluation.failed(f"the objective returned a {what}, not a number")
        value = float(out)
        if not math.isfinite(value):
            return Evaluation.failed(f"objective is not finite: {value}")
        return Evaluation(self.sign * value, info=info)


@dataclass(frozen=True)
class FunctionSettings:
    """``[objective.python]``: a Python function's campaign, which only Python can
    start (spanbo.Campaign, spanbo.maximize pass the function): ``function`` records
    its ``module:name``, for the record and for resume; ``sense``: "max" or "min"."""

    function: str = ""
    sense: str = "max"

    def validate(self, key: str) -> None:
        require(bool(self.function), f"{key}.function", "required for kind = 'python'")
        require(self.sense in ("max", "min"), f"{key}.sense", "must be 'max' or 'min'")


def _build(o: FunctionSettings, b: Build) -> Objective:
    raise ConfigError(
        f"objective.kind: 'python' ({o.function}): a campaign of a Python function "
        "runs from Python, which passes the function (spanbo.Campaign, spanbo.maximize)"
    )


register(Kind("python", FunctionSettings, _build))
