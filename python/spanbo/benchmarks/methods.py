"""The optimisers the benchmark suite compares: spanbo and four peers.

Every adapter has the signature ``adapter(bounds, x0, y0, iterations, seed,
evaluate)``: ``bounds`` (d, 2), the initial design ``x0`` (n, d) with its observed
values ``y0`` (n,), already evaluated and handed over as initial points; then
``iterations`` calls of ``evaluate(x) -> y``, each at the point the method proposes.
It may return a dict of extra facts for the run's record (spanbo: how often the hedge
chose each member, and the final fit: noise and signal standard deviations in the
GP's standardised, warped units, length scales on the unit box, the warp's power).
All values are for minimisation. The peers' libraries are the ``bench`` extra
(``pip install ".[bench]"``) and are imported only here, inside their adapters.

- ``spanbo``: the project's optimiser (loop.py) with the preset a user's objective
  gets by default (``method = "robust"``, as ``spanbo.minimize`` runs a Python
  function); ``spanbo-seed``: with the study's preset (``method = "seed"``, as
  ``spanbo test-function`` runs its problems). It maximises, so it is told -y.
- Variants, run when named: ``spanbo-hedged``: ``robust`` as it was until
  24 December 2026 (``ROBUST_HEDGED``: independent length-scale priors and the
  nine-member hedge), and relative to it ``spanbo-log-uniform`` (``noise_prior =
  "log-uniform"``: the noise by maximum likelihood, the length scales MAP),
  ``spanbo-hedge-floor`` (``hedge_floor = 1``: gain differences under one standard
  deviation of the observations do not decide the hedge's draw, hedge.py),
  ``spanbo-noise-1e-3``, ``spanbo-noise-1e-4`` (the noise fixed at that many standard
  deviations of the (warped) observations instead of fitted under its prior, as for
  an objective known to be deterministic), ``spanbo-shared-length`` (``length_prior =
  "shared"``: the length-scale prior on their common level, each length scale
  deviating from it, gp.py), ``spanbo-iso`` (one length scale, ``ard = false``),
  ``spanbo-ei`` (EI with z = 0 as the only member, no hedge); relative to
  ``robust`` as it was later on 24 December 2026 (``ROBUST_SHARED``: the shared
  length prior): ``spanbo-shared-ei`` (that preset itself, the name its
  measurements were recorded under), ``spanbo-shared-no-pi`` (the hedge over the six
  EI and UCB members), ``spanbo-ei-margin`` (EI with z = 0.1 alone), ``spanbo-ucb``
  (UCB with z = 2 alone), ``spanbo-ei-ucb`` (the hedge over EI with z = 0 and UCB
  with z = 2), ``spanbo-max-4096`` (the acquisition maximised from 4096
  quasi-random points and 10 local searches instead of 1024 and 5) and
  ``spanbo-iso-ei`` (one length scale, ``ard = false``); ``spanbo-evidence``: today's
  ``robust`` (``length_prior = "evidence"``: at every fit the shared prior's or one
  length scale, by their Laplace evidence, gp.py), the name its measurements were
  recorded under.
- ``skopt``: scikit-optimize ``gp_minimize(acq_func="gp_hedge", x0, y0,
  n_initial_points=0)``, its defaults otherwise.
- ``bayes_opt``: bayesian-optimization's ``GPHedge`` over the nine members of
  spanbo's portfolio (PI and EI with xi = 0, 0.01, 0.1; UCB with kappa = 1, 1.5, 2,
  xi in the objective's units as the library defines it), the design registered,
  then ``suggest`` / ``register``; it maximises, so it is told -y.
- ``botorch``: ``SingleTaskGP`` with its default priors and outcome standardisation,
  on inputs scaled to the unit cube, fitted by ``fit_gpytorch_mll``; the next point
  maximises ``LogExpectedImprovement`` (best_f the best observed -y) by
  ``optimize_acqf(q=1, num_restarts=10, raw_samples=512)``, double precision.
- ``optuna``: Optuna's ``GPSampler(seed=seed)``, its defaults otherwise; the design is
  enqueued (``enqueue_trial``) and those trials return the design's values.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np

from ..acquisition import DEFAULT_PORTFOLIO
from ..config import Config, DesignConfig, OptimizerConfig
from ..defaults import PRESETS, method_for
from ..loop import Optimizer
from ..objectives import Evaluation

Evaluate = Callable[[np.ndarray], float]


def _told(y: float | None) -> Evaluation:
    """What spanbo is told of a value to minimise: its negative, or a failure for None
    or NaN (benchmarks/failures.py)."""
    if y is None or y != y:
        return Evaluation.failed("the function fails here")
    return Evaluation(-float(y))


def run_spanbo(
    bounds,
    x0,
    y0,
    iterations: int,
    seed: int,
    evaluate: Evaluate,
    method: str | None = None,
    variant: dict | None = None,
) -> dict:
    """``method``: the preset (default: the one a user's objective gets); ``variant``:
    optimizer keys set over the preset's, as a configuration sets them."""
    method = method or method_for("python")
    keys = {**PRESETS[method], **(variant or {})}
    cfg = Config(
        seed=seed,
        variables=tuple((f"x{i + 1}", float(lo), float(hi)) for i, (lo, hi) in enumerate(bounds)),
        design=DesignConfig(initial=len(x0)),
        optimizer=OptimizerConfig(method=method, iterations=iterations, **keys),
    )
    opt = Optimizer(cfg)
    if not np.array_equal(np.array(opt.s.initial), x0):
        raise RuntimeError("spanbo's initial design differs from the suite's")
    for y in y0:
        p = opt.ask()
        opt.tell(p.id, _told(y))
    chosen = []
    for _ in range(iterations):
        p = opt.ask()
        opt.tell(p.id, _told(evaluate(np.array(p.x))))
        chosen.append(opt.members[p.member].name)
    gp = opt.gp()  # the fit to every observation, as the last gain update used it
    return {
        "preset": method,
        **({"variant": variant} if variant else {}),
        "members": {m: chosen.count(m) for m in dict.fromkeys(chosen)},
        "fit": {
            "noise": gp.hyper.noise,
            "signal": gp.hyper.signal,
            "length": list(gp.hyper.length),
            "warp_lambda": None if gp.warp is None else gp.warp.lam,
            "kernel": gp.kernel_choice,
        },
    }


def run_spanbo_seed(bounds, x0, y0, iterations: int, seed: int, evaluate: Evaluate) -> dict:
    return run_spanbo(bounds, x0, y0, iterations, seed, evaluate, method="seed")


def robust_with(variant: dict) -> Callable:
    """The adapter of ``robust`` with the optimizer keys ``variant`` set over it."""

    def adapter(bounds, x0, y0, iterations: int, seed: int, evaluate: Evaluate) -> dict:
        return run_spanbo(bounds, x0, y0, iterations, seed, evaluate, variant=variant)

    return adapter


# the robust preset as it was until 24 December 2026, when the suite chose the shared
# length prior and expected improvement alone; the variants measured before then are
# kept relative to it, so that each name still runs what its records measured
ROBUST_HEDGED = {"length_prior": "independent", "portfolio": DEFAULT_PORTFOLIO}

# the robust preset from 24 December 2026 until the suite chose the kernel by its
# evidence that day; the variants measured in between are kept relative to it
ROBUST_SHARED = {"length_prior": "shared"}

# variants of the default preset, measured when named (``--methods``), not by default
ROBUST_VARIANTS = {
    "spanbo-hedged": ROBUST_HEDGED,
    "spanbo-log-uniform": {**ROBUST_HEDGED, "noise_prior": "log-uniform"},
    "spanbo-hedge-floor": {**ROBUST_HEDGED, "hedge_floor": 1.0},
    "spanbo-noise-1e-3": {**ROBUST_HEDGED, "noise": 1e-3},
    "spanbo-noise-1e-4": {**ROBUST_HEDGED, "noise": 1e-4},
    "spanbo-shared-length": {**ROBUST_HEDGED, "length_prior": "shared"},
    "spanbo-iso": {**ROBUST_HEDGED, "ard": False},
    "spanbo-ei": {**ROBUST_HEDGED, "portfolio": ("EI0",)},
    "spanbo-shared-ei": {"length_prior": "shared", "portfolio": ("EI0",)},
    "spanbo-shared-no-pi": {
        "length_prior": "shared",
        "portfolio": ("EI0", "EI0.01", "EI0.1", "UCB1", "UCB1.5", "UCB2"),
    },
    "spanbo-ei-margin": {**ROBUST_SHARED, "portfolio": ("EI0.1",)},
    "spanbo-ucb": {**ROBUST_SHARED, "portfolio": ("UCB2",)},
    "spanbo-ei-ucb": {**ROBUST_SHARED, "portfolio": ("EI0", "UCB2")},
    "spanbo-max-4096": {**ROBUST_SHARED, "raw_samples": 4096, "starts": 10},
    "spanbo-iso-ei": {**ROBUST_SHARED, "ard": False},
    "spanbo-evidence": {"length_prior": "evidence"},
}


def run_skopt(bounds, x0, y0, iterations: int, seed: int, evaluate: Evaluate) -> None:
    from skopt import gp_minimize

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "The objective has been evaluated at this point before."
        gp_minimize(
            lambda x: evaluate(np.array(x, dtype=float)),
            [(float(lo), float(hi)) for lo, hi in bounds],
            acq_func="gp_hedge",
            n_calls=iterations,
            n_initial_points=0,
            x0=[list(map(float, x)) for x in x0],
            y0=[float(y) for y in y0],
            random_state=seed,
        )


def _bayes_opt_hedge():
    from bayes_opt import acquisition as acq

    return acq.GPHedge(
        [acq.ProbabilityOfImprovement(xi=z) for z in (0.0, 0.01, 0.1)]
        + [acq.ExpectedImprovement(xi=z) for z in (0.0, 0.01, 0.1)]
        + [acq.UpperConfidenceBound(kappa=z) for z in (1.0, 1.5, 2.0)]
    )


def run_bayes_opt(bounds, x0, y0, iterations: int, seed: int, evaluate: Evaluate) -> None:
    from bayes_opt import BayesianOptimization

    names = [f"x{i + 1}" for i in range(len(bounds))]
    opt = BayesianOptimization(
        f=None,
        pbounds={n: (float(lo), float(hi)) for n, (lo, hi) in zip(names, bounds, strict=True)},
        acquisition_function=_bayes_opt_hedge(),
        random_state=seed,
        verbose=0,
        allow_duplicate_points=True,
    )
    for x, y in zip(x0, y0, strict=True):
        opt.register(params=dict(zip(names, map(float, x), strict=True)), target=-float(y))
    for _ in range(iterations):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # sklearn's convergence warnings
            p = opt.suggest()
        x = np.array([p[n] for n in names], dtype=float)
        opt.register(params=p, target=-evaluate(x))


def run_botorch(bounds, x0, y0, iterations: int, seed: int, evaluate: Evaluate) -> None:
    import torch
    from botorch.acquisition import LogExpectedImprovement
    from botorch.fit import fit_gpytorch_mll
    from botorch.models import SingleTaskGP
    from botorch.optim import optimize_acqf
    from gpytorch.mlls import ExactMarginalLogLikelihood

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    lo, hi = np.asarray(bounds, dtype=float).T
    d = len(lo)
    unit = torch.stack([torch.zeros(d, dtype=torch.double), torch.ones(d, dtype=torch.double)])
    xs = torch.tensor((np.asarray(x0) - lo) / (hi - lo), dtype=torch.double)
    ys = torch.tensor(-np.asarray(y0, dtype=float), dtype=torch.double).unsqueeze(-1)
    for _ in range(iterations):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # fitting and optimisation warnings
            model = SingleTaskGP(xs, ys)
            fit_gpytorch_mll(ExactMarginalLogLikelihood(model.likelihood, model))
            acqf = LogExpectedImprovement(model, best_f=ys.max())
            cand, _ = optimize_acqf(acqf, bounds=unit, q=1, num_restarts=10, raw_samples=512)
        u = cand.detach().numpy().reshape(d)
        y = evaluate(lo + u * (hi - lo))
        xs = torch.cat([xs, cand.detach().reshape(1, d)])
        ys = torch.cat([ys, torch.tensor([[-y]], dtype=torch.double)])


def run_optuna(bounds, x0, y0, iterations: int, seed: int, evaluate: Evaluate) -> None:
    import optuna
    import torch

    torch.set_num_threads(1)  # the GP under GPSampler
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    names = [f"x{i + 1}" for i in range(len(bounds))]
    n0 = len(x0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ExperimentalWarning
        study = optuna.create_study(
            direction="minimize", sampler=optuna.samplers.GPSampler(seed=seed)
        )
    for x in x0:
        study.enqueue_trial(dict(zip(names, map(float, x), strict=True)))

    def objective(trial):
        x = np.array(
            [
                trial.suggest_float(n, float(lo), float(hi))
                for n, (lo, hi) in zip(names, bounds, strict=True)
            ]
        )
        if trial.number < n0:
            if not np.array_equal(x, x0[trial.number]):
                raise RuntimeError("an enqueued design point came back changed")
            return float(y0[trial.number])
        return evaluate(x)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        study.optimize(objective, n_trials=n0 + iterations)


METHODS: dict[str, Callable] = {
    "spanbo": run_spanbo,
    "spanbo-seed": run_spanbo_seed,
    **{name: robust_with(keys) for name, keys in ROBUST_VARIANTS.items()},
    "skopt": run_skopt,
    "bayes_opt": run_bayes_opt,
    "botorch": run_botorch,
    "optuna": run_optuna,
}

VARIANTS = tuple(ROBUST_VARIANTS)

# the package each method needs (None: this project), for the version in each record
# and the check that it is installed before a run starts
PACKAGES = {
    "spanbo": None,
    "spanbo-seed": None,
    **dict.fromkeys(ROBUST_VARIANTS),
    "skopt": ("skopt", "scikit-optimize"),
    "bayes_opt": ("bayes_opt", "bayesian-optimization"),
    "botorch": ("botorch", "botorch"),
    "optuna": ("optuna", "optuna"),
}
