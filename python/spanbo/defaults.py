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


# Progress of the evaluations in flight (progress.py): each writes its progress file
# at most every PROGRESS_WRITE_S seconds; the driver reads them every PROGRESS_POLL_S
# seconds for its bars and, when stderr is not a terminal (a batch job's log), prints
# one line per evaluation in flight every PROGRESS_LOG_S seconds. A file not updated
# for PROGRESS_STALE_S seconds is flagged as such in the bars and in `spanbo report`.
PROGRESS_WRITE_S = 1.0
PROGRESS_POLL_S = 0.5
PROGRESS_LOG_S = 60.0
PROGRESS_STALE_S = 120.0
