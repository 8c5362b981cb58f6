"""This machine's limits, measured in the running process, so that every speed figure is
stated as a fraction of what the machine allows, beside its CPU model.

The DGEMM rate is the larger of faer's (the library of the solver's transforms, on the
solver's own thread pool) and numpy's BLAS on as many threads; the copy rate is a
streaming copy much larger than the caches (bytes read plus written per second). Both
are the best of ten, so a busy moment lowers them less than it lowers a timing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from ._solver import machine_probe
from .provenance import cpu_model


def numpy_dgemm_rate(n: int = 1536, threads: int | None = None) -> float:
    """Flops per second of numpy's ``a @ b`` of order ``n`` on ``threads`` BLAS threads
    (default: the solver's thread count), best of ten."""
    threads = threads or len(os.sched_getaffinity(0))
    a = np.random.default_rng(0).random((n, n))
    b = np.random.default_rng(1).random((n, n))
    limiter = threadpool_limits(limits=threads, user_api="blas")
    try:
        a @ b
        best = float("inf")
        for _ in range(10):
            t = time.perf_counter()
            a @ b
            best = min(best, time.perf_counter() - t)
    finally:
        limiter.restore_original_limits()
    return 2.0 * n**3 / best


def limits() -> dict:
    """``cpu``, ``threads``, ``simd``, ``subnormals_flushed`` (on every solver thread),
    ``dgemm_flops`` (the larger of ``faer_dgemm_flops`` and ``numpy_dgemm_flops``) and
    ``copy_bytes_per_s``, measured now in a child process (so that the probes' arrays do
    not count in the caller's peak memory)."""
    out = subprocess.run(
        [sys.executable, "-m", "spanbo.machine"], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def measure() -> dict:
    """What :func:`limits` returns, measured in this process."""
    p = machine_probe()
    npy = numpy_dgemm_rate(threads=int(p["threads"]))
    return {
        "cpu": cpu_model(),
        "threads": int(p["threads"]),
        "simd": p["simd"],
        "faer_dgemm_flops": float(p["dgemm_flops"]),
        "numpy_dgemm_flops": npy,
        "dgemm_flops": max(float(p["dgemm_flops"]), npy),
        "copy_bytes_per_s": float(p["copy_bytes_per_s"]),
        "subnormals_flushed": bool(p["subnormals_flushed"]),
    }


def describe(m: dict) -> str:
    """One line: the CPU, threads, vector width and the two rates."""
    return (
        f"{m['cpu']} ({m['threads']} threads, {m['simd']}): DGEMM "
        f"{m['dgemm_flops'] / 1e9:.1f} GFLOP/s (faer {m['faer_dgemm_flops'] / 1e9:.1f}, "
        f"numpy {m['numpy_dgemm_flops'] / 1e9:.1f}), copy {m['copy_bytes_per_s'] / 1e9:.1f} GB/s"
    )


if __name__ == "__main__":
    import json

    print(json.dumps(measure()))
