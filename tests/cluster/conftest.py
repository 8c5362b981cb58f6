"""Fixtures of the tests against a real SLURM cluster (``tests/cluster/slurm.sh up``).

The tests run when the cluster answers (``sinfo`` through ``SLURM_CONF``, by default
the script's ``/tmp/spanbo-slurm/slurm.conf``); otherwise they are skipped, unless
``SPANBO_CLUSTER_TESTS=1``, which makes a missing cluster an error. After every test,
the queue must be empty and no process started by the test (the driver, the jobs'
Dask workers, the commands they ran) may be left."""

from __future__ import annotations

import getpass
import json
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest

SCRIPT = Path(__file__).with_name("slurm.sh")
# the processes a test starts carry this variable (SLURM jobs inherit the environment)
TAG = "SPANBO_TEST_TAG"


def slurm_conf() -> str:
    if os.environ.get("SLURM_CONF"):
        return os.environ["SLURM_CONF"]
    return str(Path(os.environ.get("SPANBO_SLURM_DIR", "/tmp/spanbo-slurm")) / "slurm.conf")


def _cluster_problem(conf: str) -> str | None:
    """Why the cluster tests cannot run (None: they can)."""
    if not Path(conf).exists():
        return f"no SLURM cluster: {conf} is missing (tests/cluster/slurm.sh up)"
    try:
        out = subprocess.run(
            ["sinfo", "-h", "-o", "%T"],
            env={**os.environ, "SLURM_CONF": conf},
            capture_output=True,
            text=True,
            timeout=30,
        )
    except (OSError, subprocess.SubprocessError) as e:
        return f"no SLURM cluster: sinfo: {e}"
    if out.returncode or not out.stdout.split():
        return f"no SLURM cluster: sinfo: {out.stderr.strip() or 'no node'}"
    try:
        import dask_jobqueue  # noqa: F401
    except ImportError:
        return "dask-jobqueue is not installed (pip install '.[cluster]')"
    return None


@pytest.fixture(scope="session")
def slurm() -> str:
    conf = slurm_conf()
    problem = _cluster_problem(conf)
    if problem:
        if os.environ.get("SPANBO_CLUSTER_TESTS") == "1":
            pytest.fail(problem)
        pytest.skip(problem)
    os.environ["SLURM_CONF"] = conf
    # The scheduler and its workers talk over loopback only (the one node is this
    # machine; a real cluster uses its own network interface).
    os.environ.setdefault("DASK_JOBQUEUE__SLURM__INTERFACE", "lo")
    return conf


def squeue() -> list[str]:
    """This user's jobs in the queue, one ``id name state`` line each."""
    out = subprocess.run(
        ["squeue", "-h", "-u", getpass.getuser(), "-o", "%i %j %T"],
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.split("\n")[:-1] if out.stdout else []


def tagged_processes(tag: str) -> list[str]:
    """Processes (pid and command line) whose environment holds ``TAG=tag``."""
    needle = f"{TAG}={tag}".encode()
    found = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == os.getpid():
            continue
        try:
            env = Path(f"/proc/{d}/environ").read_bytes().split(b"\0")
            if needle not in env:
                continue
            stat = Path(f"/proc/{d}/stat").read_text()
            if stat.rsplit(")", 1)[1].split()[0] in ("Z", "X"):
                continue
            cmd = Path(f"/proc/{d}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        found.append(f"{d}: {cmd[:160]}")
    return found


class Driver:
    """Starts ``spanbo optimize`` as a process of its own, at nice 19, tagged."""

    squeue = staticmethod(squeue)

    def __init__(self, env: dict, cwd: Path):
        self.env, self.cwd = env, cwd

    def start(self, config: Path, out: Path) -> subprocess.Popen:
        return subprocess.Popen(
            [sys.executable, "-m", "spanbo.cli", "optimize", str(config), "--out", str(out)]
            + ["--quiet", "--json"],
            cwd=self.cwd,
            env=self.env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            preexec_fn=lambda: os.nice(19),
        )

    def run(self, config: Path, out: Path, timeout: float = 900) -> dict:
        proc = self.start(config, out)
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            stdout, stderr = proc.communicate()
            raise AssertionError(
                f"spanbo optimize did not finish in {timeout} s: {stderr[-2000:]}"
            ) from None
        assert proc.returncode == 0, stderr[-2000:]
        return json.loads(stdout.strip().splitlines()[-1])


@pytest.fixture
def driver(slurm, tmp_path):
    """A :class:`Driver`; afterwards, the queue is empty and none of the test's processes
    is left (waiting up to two minutes for jobs that are being cancelled)."""
    tag = uuid.uuid4().hex
    env = {
        **os.environ,
        TAG: tag,
        "SLURM_CONF": slurm,
        "OMP_NUM_THREADS": "1",
        "OPENBLAS_NUM_THREADS": "1",
        "MKL_NUM_THREADS": "1",
        # a cancelled job's replacement is submitted within seconds rather than 15 s
        "DASK_DISTRIBUTED__DEPLOY__LOST_WORKER_TIMEOUT": "2s",
    }
    if env.get("PYTHONPATH"):  # the driver and the jobs run in other directories
        env["PYTHONPATH"] = os.pathsep.join(
            os.path.abspath(p) for p in env["PYTHONPATH"].split(os.pathsep) if p
        )
    assert not squeue(), f"jobs in the queue before the test: {squeue()}"
    yield Driver(env, tmp_path)
    # a worker busy in a solver step takes up to about 75 s to close once its scheduler
    # is gone (its own close timeout, then its nanny's)
    deadline = time.time() + 120
    while time.time() < deadline and (squeue() or tagged_processes(tag)):
        time.sleep(1)
    left_jobs, left_procs = squeue(), tagged_processes(tag)
    if left_jobs:
        subprocess.run(["scancel", *[j.split()[0] for j in left_jobs]], check=False)
    assert not left_jobs, f"jobs left in the queue: {left_jobs}"
    assert not left_procs, f"processes left: {left_procs}"
