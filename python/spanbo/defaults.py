"""The configuration `spanbo optimize` runs when given none: the study's campaign at
the quick resolution (the same as configs/paper-quick.toml, which a test keeps equal)."""

from __future__ import annotations

import tomllib

DEFAULT_NAME = "paper-quick"

DEFAULT_TOML = """
seed = 0

[objective]
kind = "plate"
resolution = "quick"
aoa = 25.0
re = 300.0

[variables]
A = [0.0, 1.0]
k = [0.0, 1.0]

[design]
initial = 20

[optimizer]
iterations = 15

[executor]
kind = "local"
workers = 1

[plots]
snapshots = [0, 5, 10, 15]
contrast_grids = [9, 17]
"""


def default_config() -> dict:
    """The embedded default: A, k in [0, 1], a 20-point optimal Latin hypercube, 15
    hedged iterations, quick resolution, evaluated one at a time on this machine."""
    return tomllib.loads(DEFAULT_TOML)


# The plate's relative cost of one evaluation per resolution, a multi-fidelity
# campaign's prior until it has measured its own (fidelity.cost = "measured"): the
# README's `spanbo bench` seconds per step times the steps of A = 1, k = 0.49
# (quick 0.0122 x 1914, standard 0.073 x 3828, fine 0.406 x 7656), in quick units.
PLATE_PRIOR_COSTS = {"quick": 1.0, "standard": 12.0, "fine": 133.0}
