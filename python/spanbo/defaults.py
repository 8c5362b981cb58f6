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
