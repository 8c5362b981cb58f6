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

With ``jobqueue``, a job that ends (cancelled, its walltime reached, its node lost) is
replaced by a new one, so the campaign keeps ``workers`` jobs; the jobs are stopped when
the campaign ends or is stopped. A driver killed outright cannot stop them, so two
things do: each worker exits when its connection to the scheduler breaks (and one that
cannot reach its scheduler gives up after ``DEATH_TIMEOUT_S``), and on SLURM, a
campaign starting in a run directory first cancels the jobs that an earlier driver of
the same directory left in the queue (the jobs are named after it). Before it submits
anything, a SLURM campaign has ``sbatch --test-only`` check its job script, so a
partition, account or limit the site refuses stops it with one line.
"""

from __future__ import annotations

import functools
import getpass
import hashlib
import importlib.util
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from urllib.parse import urlsplit

from .durable import is_disk_error
from .exits import ConfigError
from .objectives.base import Evaluation
from .threads import VARIABLES, limit_threads, threads_per_worker
from .worker import run_evaluation

# seconds a job's worker may take to start and reach its scheduler before it exits
# (importing numpy, scipy and dask from a busy shared file system can take minutes)
DEATH_TIMEOUT_S = 300
# seconds between checks that the cluster still has its jobs
CHECK_S = 10.0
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
    try:
        return importlib.util.find_spec(module) is not None
    except ValueError:  # already imported, without a spec
        return True


def _check_reachable(address: str) -> None:
    """Refuse an address no scheduler answers on within a few seconds, before Dask's own
    connection retries (30 s by default) begin."""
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


def job_name(out: str | Path | None) -> str:
    """The batch-system name of a campaign's jobs: one per run directory."""
    if out is None:
        return "spanbo"
    path = str(Path(out).resolve())
    return f"spanbo-{hashlib.sha256(path.encode()).hexdigest()[:10]}"


def jobqueue_kwargs(cfg_executor, threads: int, out: str | Path | None = None) -> dict:
    """Keyword arguments of the dask-jobqueue cluster class for an executor config
    (``out``: the run directory, which gets the jobs' logs in ``dask-logs/``)."""
    e = cfg_executor
    kw = {
        "cores": threads,
        "processes": 1,
        "memory": e.memory or "4GB",
        "job_name": job_name(out),
        "death_timeout": DEATH_TIMEOUT_S,
    }
    if out is not None:
        kw["log_directory"] = str(Path(out).resolve() / "dask-logs")
    if e.queue:
        kw["queue"] = e.queue
    if e.walltime:
        kw["walltime"] = e.walltime
    if e.account:
        kw["account"] = e.account
    kw["job_script_prologue"] = [f"export {v}={threads}" for v in VARIABLES]
    return kw


def cancel_leftover_jobs(name: str) -> list[str]:
    """Cancel this user's SLURM jobs called ``name`` (left behind by a driver that was
    killed); returns their ids."""
    user = getpass.getuser()
    try:
        ids = subprocess.run(
            ["squeue", "-h", "-u", user, "-n", name, "-o", "%i"],
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        ).stdout.split()
        if ids:
            subprocess.run(["scancel", *ids], capture_output=True, check=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as e:
        raise ConfigError(f"executor.jobqueue: cannot query the SLURM queue ({e})") from None
    return ids


def test_job_script(script: str) -> str | None:
    """What SLURM says against a job script (``sbatch --test-only``: a wrong partition,
    account, walltime or memory), or None when it would accept it."""
    with tempfile.NamedTemporaryFile("w", suffix=".sh") as f:
        f.write(script)
        f.flush()
        try:
            p = subprocess.run(
                ["sbatch", "--test-only", f.name], capture_output=True, text=True, timeout=60
            )
        except (OSError, subprocess.SubprocessError) as e:
            return f"sbatch: {e}"
    if p.returncode == 0:
        return None
    lines = [line.strip() for line in p.stderr.splitlines() if line.strip()]
    return lines[0] if lines else f"sbatch --test-only exited with {p.returncode}"


def _run_in_job(objective, x: dict, threads: int, progress: str | None = None) -> Evaluation:
    """An evaluation on a Dask worker; a batch job's id goes into its info."""
    ev = run_evaluation(objective, x, threads, progress)
    job = os.environ.get("SLURM_JOB_ID") or os.environ.get("PBS_JOBID")
    if job:
        ev.info.setdefault("job", job)
    return ev


class DaskExecutor:
    def __init__(self, cfg_executor, out: str | Path | None = None):
        dask, distributed = _import_distributed()
        Client, LocalCluster = distributed.Client, distributed.LocalCluster

        e = cfg_executor
        self.capacity = e.workers
        self.threads = threads_per_worker(e.workers, e.threads)
        self.cluster = None
        self.jobs = 0  # batch jobs kept running (jobqueue only)
        self._checked = time.monotonic()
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
            kw = jobqueue_kwargs(e, self.threads, out)
            if e.jobqueue == "slurm" and out is not None:
                left = cancel_leftover_jobs(kw["job_name"])
                if left:
                    print(
                        f"cancelled {len(left)} job(s) left by an earlier driver of this run: "
                        + " ".join(left),
                        file=sys.stderr,
                    )
            if "log_directory" in kw:
                Path(kw["log_directory"]).mkdir(parents=True, exist_ok=True)
            self.cluster = cls(**kw)
            self.jobs = e.workers
            if e.jobqueue == "slurm":
                problem = test_job_script(self.cluster.job_script())
                if problem:
                    self.cluster.close()
                    raise ConfigError(f"executor: SLURM refuses the job: {problem}")
            self.cluster.scale(jobs=self.jobs)
            self.client = Client(self.cluster)
        else:
            env = dict(limit_threads(self.threads, {}))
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
                from .dask_quiet import quiet_local_cluster  # needs distributed

                self.cluster = quiet_local_cluster(e.workers, env)
            self.client = Client(self.cluster)
        self.client.register_worker_callbacks(functools.partial(limit_threads, self.threads))

    def submit(self, objective, x, progress=None):
        return self.client.submit(_run_in_job, objective, x, self.threads, progress, pure=False)

    def _keep_jobs(self) -> None:
        """Submit again the jobs that ended: dask-jobqueue forgets a job whose worker
        has been gone for ``distributed.deploy.lost-worker-timeout`` and starts its
        replacement on the next ``scale``."""
        if self.jobs and time.monotonic() - self._checked >= CHECK_S:
            self._checked = time.monotonic()
            self.cluster.scale(jobs=self.jobs)

    def wait_any(self, handles):
        from dask.distributed import TimeoutError, wait

        while True:
            self._keep_jobs()
            try:
                done, _ = wait(handles, timeout=CHECK_S, return_when="FIRST_COMPLETED")
            except TimeoutError:
                done = set()
            if done:
                break
        out = []
        for fut in done:
            if fut.status == "finished":
                out.append((fut, fut.result()))
                continue
            try:
                exc = fut.exception()
            except Exception as e:  # noqa: BLE001 - the future itself could not be read
                exc = e
            if is_disk_error(exc):
                raise exc  # a full disk on the worker stops the campaign (objectives.base)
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
