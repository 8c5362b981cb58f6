"""Evaluations on a Dask cluster (``[executor] kind = "dask"``).

* ``address = "tcp://host:8786"``: an existing ``dask.distributed`` scheduler (for
  example one that dask-jobqueue started on a SLURM or PBS cluster);
* ``jobqueue = "slurm"`` or ``"pbs"``: spanbo starts the dask-jobqueue cluster itself
  with ``workers`` jobs of ``threads`` cores each (``queue``, ``walltime``, ``memory``,
  ``account`` passed through);
* neither: a ``LocalCluster`` of ``workers`` single-threaded worker processes on this
  machine, each evaluation limited to ``threads`` solver threads.

A worker that dies mid-evaluation makes the scheduler run the task again elsewhere, up
to ``retries`` times (Dask's allowed-failures); after that the evaluation is recorded
as failed ("worker died") and the campaign goes on.
"""

from __future__ import annotations

import functools

from .config import ConfigError
from .executors import _limit_threads, _run, threads_per_worker
from .objectives.base import Evaluation

CONNECT_TIMEOUT_S = 5.0  # to reach an existing scheduler at ``address``

INSTALL_HINT = "pip install 'spanbo[cluster]'"


def _import_distributed():
    """dask and dask.distributed, or a one-line ConfigError saying what to install."""
    try:
        import dask
        import dask.distributed
    except ImportError as e:
        raise ConfigError(
            f"executor.kind: 'dask' needs dask.distributed ({e.name or e} is not "
            f"installed): {INSTALL_HINT}"
        ) from None
    return dask, dask.distributed


def _check_reachable(address: str) -> None:
    """Refuse an address no scheduler answers on within a few seconds, before Dask's own
    connection retries (30 s by default) begin."""
    import socket

    from distributed.comm import parse_address
    from distributed.comm.addressing import parse_host_port

    key = "executor.address"
    try:
        scheme, loc = parse_address(address)
    except ValueError as e:
        raise ConfigError(f"{key}: {address!r} is not a Dask address ({e})") from None
    if scheme not in ("tcp", "tls"):
        return
    try:
        host, port = parse_host_port(loc)
    except (ValueError, TypeError) as e:
        raise ConfigError(f"{key}: {address!r} is not a host:port address ({e})") from None
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise ConfigError(
            f"{key}: no Dask scheduler answers at {address!r} ({e.strerror or e})"
        ) from None


def jobqueue_kwargs(cfg_executor, threads: int) -> dict:
    """Keyword arguments of the dask-jobqueue cluster class for an executor config."""
    e = cfg_executor
    kw = {"cores": threads, "processes": 1, "memory": e.memory or "4GB"}
    if e.queue:
        kw["queue"] = e.queue
    if e.walltime:
        kw["walltime"] = e.walltime
    if e.account:
        kw["account"] = e.account
    kw["job_script_prologue"] = [
        f"export OMP_NUM_THREADS={threads}",
        f"export RAYON_NUM_THREADS={threads}",
        f"export SPANBO_THREADS={threads}",
    ]
    return kw


def check_available(cfg_executor) -> None:
    """ConfigError unless this executor config can start: dask.distributed (and
    dask-jobqueue for ``jobqueue``) installed, a scheduler answering at ``address``."""
    e = cfg_executor
    _import_distributed()
    if e.jobqueue:
        try:
            import dask_jobqueue  # noqa: F401
        except ImportError:
            raise ConfigError(f"executor.jobqueue: needs dask-jobqueue: {INSTALL_HINT}") from None
    if e.address:
        _check_reachable(e.address)


class DaskExecutor:
    def __init__(self, cfg_executor):
        dask, distributed = _import_distributed()
        Client, LocalCluster = distributed.Client, distributed.LocalCluster

        e = cfg_executor
        self.capacity = e.workers
        self.threads = threads_per_worker(e.workers, e.threads)
        self.cluster = None
        dask.config.set({"distributed.scheduler.allowed-failures": e.retries})
        if e.address:
            _check_reachable(e.address)
            try:
                self.client = Client(e.address, timeout=CONNECT_TIMEOUT_S)
            except OSError as err:
                raise ConfigError(
                    f"executor.address: cannot connect to the Dask scheduler at "
                    f"{e.address!r} ({err})"
                ) from None
        elif e.jobqueue:
            try:
                import dask_jobqueue
            except ImportError:
                raise ConfigError(f"executor.jobqueue: needs dask-jobqueue: {INSTALL_HINT}") from None
            cls = {"slurm": dask_jobqueue.SLURMCluster, "pbs": dask_jobqueue.PBSCluster}[e.jobqueue]
            self.cluster = cls(**jobqueue_kwargs(e, self.threads))
            self.cluster.scale(jobs=e.workers)
            self.client = Client(self.cluster)
        else:
            env = {
                v: str(self.threads)
                for v in (
                    "OMP_NUM_THREADS",
                    "OPENBLAS_NUM_THREADS",
                    "MKL_NUM_THREADS",
                    "RAYON_NUM_THREADS",
                    "SPANBO_THREADS",
                )
            }
            self.cluster = LocalCluster(
                n_workers=e.workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                env=env,
            )
            self.client = Client(self.cluster)
        self.client.register_worker_callbacks(functools.partial(_limit_threads, self.threads))

    def submit(self, objective, x):
        return self.client.submit(_run, objective, x, self.threads, pure=False)

    def wait_any(self, handles):
        from dask.distributed import wait

        done, _ = wait(handles, return_when="FIRST_COMPLETED")
        out = []
        for fut in done:
            if fut.status == "finished":
                out.append((fut, fut.result()))
                continue
            try:
                exc = fut.exception()
            except Exception as e:  # noqa: BLE001 - the future itself could not be read
                exc = e
            name = type(exc).__name__
            reason = "worker died" if name == "KilledWorker" else f"{name}: {exc}"
            out.append((fut, Evaluation.failed(reason)))
        return out

    def shutdown(self) -> None:
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()
