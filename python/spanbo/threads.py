"""Thread limits: the environment variables that bound the threads of a process's
numerical libraries (OpenMP, OpenBLAS, MKL, the flow solver's Rayon pool, each read
when the library starts), the threads one evaluation may use, and one BLAS thread for
the optimiser itself."""

from __future__ import annotations

import os
from collections.abc import MutableMapping

from threadpoolctl import threadpool_limits

VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "RAYON_NUM_THREADS")


def limit_threads(
    n: int, env: MutableMapping[str, str] | None = None, keep: bool = False
) -> MutableMapping[str, str]:
    """Set every variable of :data:`VARIABLES` to ``n`` in ``env`` (default: this
    process's environment, read by libraries not yet started and by child processes);
    ``keep``: leave those already set. Returns ``env``."""
    env = os.environ if env is None else env
    for var in VARIABLES:
        if not (keep and var in env):
            env[var] = str(n)
    return env


def cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - non-Linux
        return os.cpu_count() or 1


def threads_per_worker(workers: int, threads: int = 0) -> int:
    """Threads one evaluation may use so that workers x threads <= cores."""
    return threads if threads > 0 else max(1, cores() // max(1, workers))


def blas_one_thread():
    """One BLAS thread in this process (the optimiser does many small dense operations:
    more threads only oversubscribe the cores); a context manager that restores the
    limits on exit, or, not used as one, a limit for the rest of the process."""
    return threadpool_limits(1, user_api="blas")
