"""The configuration `spanbo optimize` runs when given none: the study's campaign at
the quick resolution (the same as configs/paper-quick.toml, which a test keeps equal);
and the optimiser's presets, which ``[optimizer] method`` names."""

from __future__ import annotations

import tomllib

DEFAULT_NAME = "paper-quick"

# Optimiser presets. A preset gives the optimizer keys it names the values a
# configuration does not set itself; config.py's OptimizerConfig takes the default
# preset's values as its defaults. "seed": the study's method exactly (the isotropic
# squared-exponential GP, a constant prior mean at the sample mean, hyperparameters by
# maximum likelihood with fitted noise, the nine-member hedge with eta = 4 and memory
# 0.7, PI/EI margins in standardised units).
METHOD = "seed"
PRESETS: dict[str, dict] = {
    "seed": {
        "kernel": "se",
        "ard": False,
        "prior_mean": "data",
        "restarts": 5,
        "noise": 0.0,
        "margin_units": "standardised",
        "eta": 4.0,
        "memory": 0.7,
    },
}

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
method = "seed"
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
