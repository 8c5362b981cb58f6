"""Evaluations on a Dask cluster (``[executor] kind = "dask"``).

* ``address = "tcp://host:8786"``: an existing ``dask.distributed`` scheduler (for
  example one that dask-jobqueue started on a SLURM or PBS cluster);
* ``jobqueue = "slurm"`` or ``"pbs"``: spanbo starts the dask-jobqueue cluster itself
  with ``workers`` jobs of ``threads`` cores each (``queue``, ``walltime``, ``memory``,
  ``account`` passed through);
* neither: a ``LocalCluster`` of ``workers`` single-threaded worker processes on this
  machine, each evaluation limited to ``threads`` solver threads. It serves no HTTP
  (no dashboard, no worker status pages; dask_quiet.py) unless ``dashboard`` gives an
  address for the scheduler's dashboard (``"127.0.0.1:8787"``).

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


def _installed(module: str) -> bool:
    """Whether ``module`` can be imported, without importing it (distributed is slow to
    import)."""
    import importlib.util

    try:
        return importlib.util.find_spec(module) is not None
    except ValueError:  # already imported, without a spec
        return True


def _check_reachable(address: str) -> None:
    """Refuse an address no scheduler answers on within a few seconds, before Dask's own
    connection retries (30 s by default) begin."""
    import socket
    from urllib.parse import urlsplit

    key = "executor.address"
    url = urlsplit(address if "://" in address else "tcp://" + address)
    if url.scheme not in ("tcp", "tls"):
        raise ConfigError(f"{key}: {address!r}: only tcp:// and tls:// addresses are supported")
    try:
        host, port = url.hostname, url.port
    except ValueError as e:
        raise ConfigError(f"{key}: {address!r} is not host:port ({e})") from None
    if not host or port is None:
        raise ConfigError(f"{key}: {address!r} is not host:port")
    try:
        socket.create_connection((host, port), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as e:
        raise ConfigError(
            f"{key}: no Dask scheduler answers at {address!r} ({e.strerror or e})"
        ) from None


def check_available(cfg_executor) -> None:
    """ConfigError unless this executor config can start: dask.distributed (and
    dask-jobqueue for ``jobqueue``) installed, a scheduler answering at ``address``."""
    e = cfg_executor
    for module in ("dask", "distributed"):
        if not _installed(module):
            raise ConfigError(
                f"executor.kind: 'dask' needs {module}, which is not installed: {INSTALL_HINT}"
            )
    if e.jobqueue and not _installed("dask_jobqueue"):
        raise ConfigError(f"executor.jobqueue: needs dask-jobqueue: {INSTALL_HINT}")
    if e.address:
        _check_reachable(e.address)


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
                raise ConfigError(
                    f"executor.jobqueue: needs dask-jobqueue: {INSTALL_HINT}"
                ) from None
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
            if e.dashboard:
                self.cluster = LocalCluster(
                    n_workers=e.workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=e.dashboard,
                    env=env,
                )
            else:
                from .dask_quiet import quiet_local_cluster

                self.cluster = quiet_local_cluster(e.workers, env)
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
