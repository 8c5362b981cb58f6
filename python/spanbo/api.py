"""The Python front door: :func:`maximize` / :func:`minimize` a function, or drive the
optimiser by hand with :class:`Optimizer` (ask/tell).

Both run the optimiser of ``spanbo optimize`` (loop.py) with the study's defaults
(config.py: a 20-point optimal Latin hypercube, then 15 iterations of the hedged
nine-member portfolio), so the same problem, seed and budget give the same points and
values as the command line, bit for bit. Bad arguments raise TypeError or ValueError
with one line naming the argument.

    >>> import spanbo
    >>> res = spanbo.maximize(lambda x, y: -(x - 0.3) ** 2 - y**2,
    ...                       {"x": (0, 1), "y": (-1, 1)}, n_initial=8, n_iter=5)
    >>> res.best_x, res.best_value                              # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from . import loop
from .campaign import Campaign
from .config import Config
from .figures import draw_run
from .objectives.base import Evaluation
from .problem import check_finite, configure
from .result import Result
from .threads import blas_one_thread

__all__ = ["Campaign", "Optimizer", "Result", "maximize", "minimize"]


def maximize(
    func,
    bounds=None,
    *,
    n_initial: int | None = None,
    n_iter: int | None = None,
    seed: int | None = None,
    run_dir: str | Path | None = None,
    workers: int | None = None,
    config: Mapping | None = None,
    progress: bool = False,
    verbose: bool = False,
) -> Result:
    """Maximise ``func`` over ``bounds``; returns a :class:`Result`.

    ``func``: a function of the variables as keyword arguments (``f(x=..., y=...)``)
    or of one argument holding them (a dict; a list when ``bounds`` is a list),
    returning a number or an :class:`~spanbo.objectives.Evaluation`. An exception in
    it, or a value that is not a finite number, is recorded as a failed evaluation
    with its one-line reason, and the run goes on. ``func`` may also be the name of a
    registered objective ("cosine", "branin", "plate", ...; ``bounds`` then default
    to its own).

    ``bounds``: {name: (low, high)}, or a list of (low, high) pairs for variables
    x1, x2, .... ``n_initial`` points of the optimal Latin hypercube [20], then
    ``n_iter`` hedged iterations [15]; ``seed`` [0]. ``run_dir``: a run directory,
    written exactly as ``spanbo optimize`` writes one (history.csv, state.json,
    config.toml, the lock, figures), so ``spanbo report DIR`` reads it and a second
    call with the same arguments resumes it (``n_iter`` may grow). ``workers`` [1]:
    evaluations in flight; above one they run in worker processes, and ``func`` must
    be picklable (defined at module level, in a script guarded by ``if __name__ ==
    "__main__"``). ``config``: further settings as TOML sections, e.g.
    ``{"optimizer": {"kernel": "matern52"}}``. ``progress``: a bar on stderr;
    ``verbose``: one line per evaluation on stdout."""
    settings = dict(n_initial=n_initial, n_iter=n_iter, seed=seed, workers=workers, config=config)
    return _run(func, bounds, run_dir, progress, verbose, minimize=False, **settings)


def minimize(
    func,
    bounds=None,
    *,
    n_initial: int | None = None,
    n_iter: int | None = None,
    seed: int | None = None,
    run_dir: str | Path | None = None,
    workers: int | None = None,
    config: Mapping | None = None,
    progress: bool = False,
    verbose: bool = False,
) -> Result:
    """Minimise ``func``: :func:`maximize` of -func, with the result (best value,
    surrogate optimum, history) in ``func``'s own values. The run directory's
    history.csv holds -func, the value maximised, as a command objective's with
    ``sense = "min"`` does."""
    settings = dict(n_initial=n_initial, n_iter=n_iter, seed=seed, workers=workers, config=config)
    return _run(func, bounds, run_dir, progress, verbose, minimize=True, **settings)


def _run(func, bounds, run_dir, progress: bool, verbose: bool, **settings) -> Result:
    for name, v in (("progress", progress), ("verbose", verbose)):
        if not isinstance(v, bool):
            raise TypeError(f"{name}: must be True or False, got {v!r}")
    echo = print if verbose else None
    camp = Campaign(func, run_dir, progress=progress, echo=echo, bounds=bounds, **settings)
    with blas_one_thread():  # as the command line has; restored afterwards
        res = camp.run()
        draw_run(camp, res, quiet=not progress)  # the run directory's figures, if any
    return res


class Optimizer:
    """The optimiser driven by hand: ``x = opt.ask()`` gives the next point as a dict
    {name: value}, ``opt.tell(x, y)`` gives its value back.

    The first ``n_initial`` points [20] are the optimal Latin hypercube; each later
    one is the hedged choice among the nine acquisition members' candidates on the
    GP fitted to every value told. Several points may be asked before their values
    are told (pending points enter the GP as fantasies, so they differ). ``bounds``,
    ``seed``, ``minimize`` and ``config`` are as for :func:`maximize`; asking and
    telling one point at a time reproduces :func:`maximize`'s run exactly."""

    def __init__(
        self,
        bounds,
        *,
        n_initial: int | None = None,
        seed: int | None = None,
        minimize: bool = False,
        config: Mapping | None = None,
    ):
        cfg, _ = configure(
            None, bounds, n_initial=n_initial, seed=seed, minimize=minimize, config=config
        )
        self.config: Config = cfg
        self.names: tuple[str, ...] = cfg.names
        self._sign = -1.0 if minimize else 1.0
        self._opt = loop.Optimizer(cfg)
        self._asked: dict[tuple[float, ...], list[int]] = {}

    def ask(self) -> dict[str, float]:
        """The next point to evaluate. Once the initial design is all asked, the
        next needs at least one successful value told (RuntimeError otherwise)."""
        o = self._opt
        if o.initial_remaining == 0 and o.best()[1] is None:
            raise RuntimeError(
                f"ask: the {len(o.s.initial)} points of the initial design are asked and "
                "no value has been told yet; tell at least one before asking again"
            )
        with blas_one_thread():
            p = self._opt.ask()
        self._asked.setdefault(tuple(p.x), []).append(p.id)
        return dict(zip(self.names, p.x, strict=True))

    def tell(self, x, y) -> None:
        """The value ``y`` of ``func`` at ``x``, a point :meth:`ask` returned (the
        dict, or its values in order). ``y``: a finite number; None, or a failed
        :class:`~spanbo.objectives.Evaluation`, records a failed evaluation (it
        leaves the GP alone; the point is not asked again)."""
        key = self._key(x)
        ids = self._asked.get(key)
        if not ids:
            raise ValueError(
                "x: not a point that ask() returned and that has no value yet: "
                + _point(self.names, key)
            )
        if y is None:
            ev = Evaluation.failed("no value (told None)")
        elif isinstance(y, Evaluation):
            if y.status == "ok":
                ev = Evaluation(self._sign * check_finite("y", y.value), info=dict(y.info))
            else:
                ev = Evaluation(None, y.status, y.error, dict(y.info))
        else:
            ev = Evaluation(self._sign * check_finite("y", y))
        pid = ids.pop(0)
        if not ids:
            del self._asked[key]
        with blas_one_thread():
            self._opt.tell(pid, ev)

    def _key(self, x) -> tuple[float, ...]:
        if isinstance(x, Mapping):
            unknown = [str(k) for k in x if k not in self.names]
            missing = [n for n in self.names if n not in x]
            if unknown or missing:
                raise ValueError(
                    "x: "
                    + (f"unknown variables {', '.join(unknown)}" if unknown else "")
                    + ("; " if unknown and missing else "")
                    + (f"missing {', '.join(missing)}" if missing else "")
                )
            values = [x[n] for n in self.names]
        elif isinstance(x, Sequence) and not isinstance(x, str | bytes):
            if len(x) != len(self.names):
                raise ValueError(f"x: {len(x)} values for {len(self.names)} variables")
            values = list(x)
        else:
            try:  # a numpy array
                if isinstance(x, str | bytes):
                    raise TypeError
                values = [float(v) for v in x]
            except (TypeError, ValueError):
                what = type(x).__name__
                raise TypeError(f"x: must be the dict ask() returned, got {what}") from None
            return self._key(values)
        return tuple(check_finite(f"x[{n!r}]", v) for n, v in zip(self.names, values, strict=True))

    @property
    def pending(self) -> list[dict[str, float]]:
        """The points asked and not told yet."""
        return [
            dict(zip(self.names, p.x, strict=True))
            for p in sorted(self._opt.pending.values(), key=lambda p: p.id)
        ]

    @property
    def n_told(self) -> int:
        """Values told so far (failed ones included)."""
        return self._opt.n_evaluated

    def best(self) -> tuple[dict[str, float] | None, float | None]:
        """The best point told and its value (None, None before the first value)."""
        x, v = self._opt.best()
        if x is None:
            return None, None
        return dict(zip(self.names, map(float, x), strict=True)), self._sign * v

    def predicted_optimum(self) -> tuple[dict[str, float], float, float]:
        """The optimum of the GP's posterior mean over the box (the maximum; for
        ``minimize``, the minimum), with its mean and standard deviation."""
        if self._opt.best()[1] is None:
            raise ValueError("predicted_optimum: no value told yet")
        with blas_one_thread():
            x, mean, sd = self._opt.predicted_optimum()
        return dict(zip(self.names, map(float, x), strict=True)), self._sign * mean, sd


def _point(names, values) -> str:
    return ", ".join(f"{n} = {v!r}" for n, v in zip(names, values, strict=True))
