"""What runs in a worker process, pool process or Dask worker alike: one evaluation
within its thread limit, by the objective contract (objectives.base.evaluate). A
worker stopped by SIGTERM (its driver is stopping or gone) leaves once the evaluation
has cleaned up, rather than return to its pool."""

from __future__ import annotations

import os

from .exits import TERMINATED
from .objectives.base import Evaluation, Objective, evaluate


def run_evaluation(
    objective: Objective, x: dict, threads: int, progress: str | None = None
) -> Evaluation:
    objective.set_threads(threads)
    try:
        return evaluate(objective, x, progress)
    except SystemExit:
        # stopped by SIGTERM after the evaluation cleaned up: leave the pool rather
        # than return to it (its driver is stopping or gone)
        os._exit(TERMINATED)
