"""Defaults: the plate case's, read from the flow solver, the configuration
`spanbo optimize` runs when given none, and the optimiser's presets.

The plate case's defaults and limits (angle of attack, Reynolds number, amplitude,
frequency, transient, periods, resolution presets) are owned by the solver
(rust/core/src/case.rs) and read here once through the binding's ``case_spec()``; no
Python module writes one of them down again.

The default configuration is the study's campaign at the quick resolution (the same as
configs/paper-quick.toml, which a test keeps equal); the plate's own parameters take the
solver's defaults. ``[optimizer] method`` names one of the presets.
"""

from __future__ import annotations

import math
import tomllib

from ._solver import case_spec

# name -> {default, min, max, min_open, integer, unit, doc, rule}; and "resolution":
# {default, choices: name -> h, doc}
CASE: dict = case_spec()
RESOLUTIONS: tuple[str, ...] = tuple(CASE["resolution"]["choices"])
RESOLUTION: str = CASE["resolution"]["default"]


def plate_default(name: str):
    """The solver's default of a plate case parameter (None where it derives one)."""
    return CASE[name]["default"]


def plate_bounds() -> tuple[tuple[float, float], tuple[float, float]]:
    """The plate's default design box: A and k from 0 to the largest values the default
    time step covers."""
    return (
        (CASE["A"]["min"], plate_default("design_a_max")),
        (CASE["k"]["min"], plate_default("design_k_max")),
    )


def design_cover(a_hi: float, k_hi: float) -> dict[str, float]:
    """The design space a campaign's time step covers when its box reaches ``a_hi`` and
    ``k_hi``: that box, and at least the default one, so that every campaign inside the
    default box shares one time step, hence one cached force system."""
    return {
        "design_a_max": max(float(a_hi), plate_default("design_a_max")),
        "design_k_max": max(float(k_hi), plate_default("design_k_max")),
    }


def within(name: str, value: float) -> bool:
    """True when the solver's limits of ``name`` hold ``value``."""
    lim = CASE[name]
    above = value > lim["min"] if lim["min_open"] else value >= lim["min"]
    whole = not lim["integer"] or float(value).is_integer()
    return bool(above and value <= lim["max"] and whole and not math.isnan(value))


def rule(name: str) -> str:
    """The solver's rule for ``name``, as in its own messages (``must be in [0, 45]
    degrees``)."""
    return CASE[name]["rule"]


DEFAULT_NAME = "paper-quick"

# Failed evaluations: "excluded" (the study's: a failed point is never proposed again)
# or "modelled" (also a classifier of success weighting the acquisitions, so that a
# region where evaluations fail is left; feasibility.py). Both act only once an
# evaluation has failed. "robust" models them: with expected improvement alone, the
# region of a failure keeps its uncertainty and is proposed again.
FAILURES = ("excluded", "modelled")

# Optimiser presets. A preset gives the optimizer keys it names the values a
# configuration does not set itself; config.py's OptimizerConfig takes the "seed"
# preset's values as its defaults.
# "seed": the study's method exactly (the isotropic squared-exponential GP, a constant
# prior mean at the sample mean, hyperparameters by maximum likelihood with fitted
# noise, the nine-member hedge with eta = 4 and memory 0.7, PI/EI margins in
# standardised units). The study's problems and the shipped configs use it.
# "robust": chosen by the benchmark suite (README, Benchmark suite) for objectives
# nobody tuned it for: Matern 5/2, MAP with the dimension-scaled prior on the length
# scales' common level, each deviating from it, or one length scale, whichever the
# marginal likelihood prefers at every fit (gp.py, length_prior = "evidence"), the
# observations Yeo-Johnson warped before
# standardisation (warping.py), and expected improvement as its only acquisition (the
# nine-member hedge drew the greedy PI members most and lagged it in 6-D). The
# "portfolio" key is named by this preset alone: the others take OptimizerConfig's,
# the study's nine members (acquisition.DEFAULT_PORTFOLIO).
SEED_METHOD = "seed"
METHOD = "robust"  # the default for a user's objective: kind = "command" or "python"
USER_KINDS = ("command", "python")
PRESETS: dict[str, dict] = {
    "seed": {
        "kernel": "se",
        "ard": False,
        "prior_mean": "data",
        "restarts": 5,
        "noise": 0.0,
        "priors": False,
        "warp": "none",
        "noise_prior": "low",
        "length_prior": "independent",
        "margin_units": "standardised",
        "eta": 4.0,
        "memory": 0.7,
        "hedge_floor": 0.0,
        "failures": "excluded",
    },
    "robust": {
        "kernel": "matern52",
        "ard": True,
        "prior_mean": "data",
        "restarts": 5,
        "noise": 0.0,
        "priors": True,
        "warp": "yeo-johnson",
        "noise_prior": "low",
        "length_prior": "evidence",
        "margin_units": "standardised",
        "eta": 4.0,
        "memory": 0.7,
        "hedge_floor": 0.0,
        "portfolio": ("EI0",),
        "failures": "modelled",
    },
}


def method_for(kind: str, multi_fidelity: bool = False) -> str:
    """The preset an objective of ``kind`` gets when the configuration names none:
    "robust" for a user's single-fidelity objective (a command, a Python function),
    "seed" for the study's problems (the plate, the analytic check problems) and for
    multi-fidelity campaigns (whose surrogate has no output warp or priors)."""
    return METHOD if kind in USER_KINDS and not multi_fidelity else SEED_METHOD


DEFAULT_TOML = """
seed = 0

[objective]
kind = "plate"

[objective.plate]
resolution = "quick"

[variables]
A = [0.0, 1.0]
k = [0.0, 1.0]

[design]
initial = 20

[optimizer]
method = "seed"
iterations = 15

[executor]
kind = "local"
workers = 1

[plots]
snapshots = [0, 5, 10, 15]
contrast_grids = [9, 17]
"""


# `spanbo evaluate --snapshot`: time units between flow snapshots (and one at the end)
SNAPSHOT_EVERY = 1.0

# `spanbo evaluate --picture`: the Q iso-surface's level, a fraction of this percentile
# of Q over the box's points more than two cells from the plate
PICTURE_Q_FRACTION = 1.5
PICTURE_Q_PERCENTILE = 99.0
# and the region it shows, (lo, hi) in chords in the plate's frame (leading edge at the
# origin): the uniform box's flow and the stretched cells' around it, at spacing h
PICTURE_REGION = ((-0.5, -1.2, -2.2), (3.0, 1.0, 2.2))


def default_config() -> dict:
    """The embedded default: A, k in [0, 1], a 20-point optimal Latin hypercube, 15
    hedged iterations, quick resolution, evaluated one at a time on this machine."""
    return tomllib.loads(DEFAULT_TOML)


# Limits of the executor, shared by the configuration and the command line's options.
MAX_WORKERS = 256  # evaluations in flight
MAX_THREADS = 1024  # threads per evaluation

# The plate's relative cost of one evaluation per resolution, a multi-fidelity
# campaign's prior until it has measured its own (fidelity.cost = "measured"): the
# README's `spanbo bench` seconds per step times the steps of A = 1, k = 0.49
# (quick 0.0122 x 1914, standard 0.073 x 3828, fine 0.406 x 7656), in quick units.
PLATE_PRIOR_COSTS = {"quick": 1.0, "standard": 12.0, "fine": 133.0}

# The multi-fidelity stop rule ends a campaign only once its top level has at least
# this many evaluations per design variable (fidelity.stop_min_top_per_dim): the rule
# reads the top level's largest expected improvement, which rests on the standard
# deviation of the top level's discrepancy GP, and a GP's hyperparameters are not
# trusted before n = 10 d points (Loeppky, Sacks and Welch 2009). Lower levels are
# dropped by the rule as before (the campaign goes on at the levels above them).
MF_STOP_MIN_TOP_PER_DIM = 10.0

# A multi-fidelity run's last top-level evaluation goes to the argmax of the top-level
# posterior mean unless that point is already evaluated at the top level, to within
# this distance in the unit box (mf_loop.py). Not the maximiser's duplicate_tol: that
# one keeps the model's matrix well conditioned for the fits after a point, and
# nothing is fitted after the last evaluation.
MF_FINAL_SAME_TOL = 1e-9

# The last top-level evaluations of a multi-fidelity run that no lower-level one may
# take the place of (mf_loop.py): once no more than this many fit in what is left of
# the budget, a lower level is chosen only where its cost fits beside them, so that the
# run ends on them (the hedge's last top-level proposal and the argmax of the mean),
# and not with the budget's last top-level evaluation spent on cheap ones.
MF_END_TOP = 2

# Progress of the evaluations in flight (progress.py): each writes its progress file
# at most every PROGRESS_WRITE_S seconds; the driver reads them every PROGRESS_POLL_S
# seconds for its bars and, when stderr is not a terminal (a batch job's log), prints
# one line per evaluation in flight every PROGRESS_LOG_S seconds. A file not updated
# for PROGRESS_STALE_S seconds is flagged as such in the bars and in `spanbo report`.
PROGRESS_WRITE_S = 1.0
PROGRESS_POLL_S = 0.5
PROGRESS_LOG_S = 60.0
PROGRESS_STALE_S = 120.0
