"""Executors: where evaluations run. The protocol every executor follows is
:class:`Executor` (``submit`` takes the path of the evaluation's progress file, see
progress.py). A worker that dies or an evaluation that raises becomes a failed
:class:`Evaluation` with its reason; the campaign goes on."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections.abc import Hashable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Protocol, runtime_checkable

from .dask_executor import DaskExecutor, check_available
from .durable import is_disk_error
from .exits import TERMINATED, exit_on_sigterm
from .objectives.base import Evaluation, Objective, evaluate
from .objectives.supervise import die_with_parent
from .threads import limit_threads, threads_per_worker
from .worker import run_evaluation


@runtime_checkable
class Executor(Protocol):
    """What the campaign asks of an executor (:class:`InlineExecutor`,
    :class:`ProcessExecutor`, ``dask_executor.DaskExecutor``).

    * ``capacity``: how many evaluations may be in flight at once.
    * ``submit(objective, x)``: start evaluating ``objective`` at ``x`` (variable name
      -> value); returns a handle, hashable and unique to this evaluation.
    * ``wait_any(handles)``: block until at least one of ``handles`` (all in flight)
      has finished; returns ``(handle, Evaluation)`` for each one that did. It never
      raises for a failed evaluation: a worker that died, a timeout or an exception is
      a failed ``Evaluation`` with its reason.
    * ``shutdown()``: stop; evaluations still in flight are stopped (a plate run saves
      its checkpoint first) and no worker outlives the call's return for long.
    """

    capacity: int

    def submit(
        self, objective: Objective, x: dict[str, float], progress: str | None = None
    ) -> Hashable: ...

    def wait_any(self, handles: list) -> list[tuple[Hashable, Evaluation]]: ...

    def shutdown(self) -> None: ...


def _init_worker(threads: int, driver_pid: int) -> None:
    """Set-up of a pool worker: thread limits; SIGTERM raises SystemExit, so a stopped
    evaluation cleans up (a plate run saves its checkpoint, a command's child process is
    killed); and on Linux the kernel sends that SIGTERM when the driver dies, even by
    SIGKILL, so no worker outlives its campaign."""
    limit_threads(threads)
    signal.signal(signal.SIGTERM, exit_on_sigterm)
    if not die_with_parent(driver_pid):
        os._exit(TERMINATED)


class InlineExecutor:
    """Evaluates in this process, one at a time (``workers = 1``)."""

    capacity = 1

    def __init__(self, threads: int = 0):
        self.threads = threads
        self._next = 0
        self._jobs: dict[int, tuple[Objective, dict, str | None]] = {}

    def submit(self, objective: Objective, x: dict, progress: str | None = None) -> int:
        self._next += 1
        self._jobs[self._next] = (objective, x, progress)
        return self._next

    def wait_any(self, handles):
        h = handles[0]
        objective, x, progress = self._jobs.pop(h)
        if self.threads:
            objective.set_threads(self.threads)
        return [(h, evaluate(objective, x, progress))]

    def shutdown(self) -> None:
        self._jobs.clear()


class ProcessExecutor:
    """A local process pool of ``workers`` processes (spawned, so no thread state is
    inherited), each limited to ``threads`` threads. A worker that dies breaks the pool:
    the pool is rebuilt, and the evaluations it held are re-run up to ``retries`` times
    before they are recorded as failed."""

    def __init__(self, workers: int, threads: int = 0, retries: int = 1):
        self.capacity = workers
        self.threads = threads_per_worker(workers, threads)
        self.retries = retries
        self._ctx = mp.get_context("spawn")
        self._pool = self._new_pool()
        self._jobs: dict = {}

    def _new_pool(self) -> ProcessPoolExecutor:
        return ProcessPoolExecutor(
            self.capacity,
            mp_context=self._ctx,
            initializer=_init_worker,
            initargs=(self.threads, os.getpid()),
        )

    def submit(self, objective, x, progress=None):
        fut = self._pool.submit(run_evaluation, objective, x, self.threads, progress)
        handle = object()
        self._jobs[handle] = [fut, objective, x, 0, progress]
        return handle

    def wait_any(self, handles):
        futs = {self._jobs[h][0]: h for h in handles}
        done, _ = wait(list(futs), return_when=FIRST_COMPLETED)
        out = []
        broken = False
        for fut in done:
            h = futs[fut]
            job = self._jobs[h]
            try:
                out.append((h, fut.result()))
                del self._jobs[h]
            except BrokenProcessPool:
                broken = True
            except Exception as e:  # noqa: BLE001
                if is_disk_error(e):
                    raise  # a full disk in the worker stops the campaign (objectives.base)
                out.append((h, Evaluation.failed(f"{type(e).__name__}: {e}")))
                del self._jobs[h]
            del job
        if broken:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = self._new_pool()
            for h in handles:
                job = self._jobs.get(h)
                if job is None:
                    continue
                if job[0].done() and not isinstance(job[0].exception(), BrokenProcessPool):
                    continue
                if job[3] < self.retries:
                    job[3] += 1
                    job[0] = self._pool.submit(run_evaluation, job[1], job[2], self.threads, job[4])
                else:
                    out.append((h, Evaluation.failed("worker process died")))
                    del self._jobs[h]
        return out

    def shutdown(self) -> None:
        """Stop the pool. Evaluations still in flight (the driver is stopping: Ctrl-C,
        SIGTERM) get SIGTERM, so they save their state and their workers exit."""
        if self._jobs:
            # ProcessPoolExecutor has no way to stop running calls; its processes are
            # in the (long-stable) ``_processes`` mapping
            procs = list((getattr(self._pool, "_processes", None) or {}).values())
            for proc in procs:
                proc.terminate()
            for proc in procs:
                proc.join(60)
                if proc.is_alive():
                    proc.kill()
            self._jobs.clear()
        self._pool.shutdown(wait=False, cancel_futures=True)


def preflight(cfg) -> None:
    """Refuse, in one ConfigError line and before anything starts, an executor that
    cannot start: Dask not installed, or no scheduler at ``address``."""
    e = cfg.executor
    if e.kind == "dask":
        check_available(e)


def make_executor(cfg, out=None):
    """The executor a config asks for (``out``: the run directory, if any)."""
    e = cfg.executor
    if e.kind == "dask":
        return DaskExecutor(e, out)
    if e.workers == 1:
        return InlineExecutor(e.threads)
    return ProcessExecutor(e.workers, e.threads, e.retries)
