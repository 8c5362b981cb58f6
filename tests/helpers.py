"""What several test files share: Python and the command line run in a child process as
a user runs them, and a driver killed with SIGKILL part-way through a run."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")


def python(*args, cwd=ROOT, timeout=600) -> subprocess.CompletedProcess:
    """``python ARGS`` in a child process (output captured, no stdin)."""
    return subprocess.run(
        [sys.executable, *map(str, args)],
        capture_output=True,
        text=True,
        env=ENV,
        cwd=cwd,
        stdin=subprocess.DEVNULL,
        timeout=timeout,
    )


def spanbo(*args, cwd=None, check=False) -> subprocess.CompletedProcess:
    """``spanbo ARGS`` in a child process; ``check``: fail on a non-zero exit."""
    p = python("-m", "spanbo.cli", *args, cwd=cwd)
    if check and p.returncode != 0:
        raise AssertionError(p.stderr)
    return p


def killed_mid_run(cfg: Path, out: Path, delay: float) -> int:
    """Starts ``spanbo optimize CFG --out OUT``, kills it with SIGKILL ``delay`` seconds
    after it has begun to write its history, and returns the rows it had finished."""
    from spanbo.history import read_rows

    argv = [sys.executable, "-m", "spanbo.cli", "optimize", str(cfg), "--out", str(out)]
    proc = subprocess.Popen(
        [*argv, "--quiet"], env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.time() + 60
    while not (out / "history.csv").exists() and time.time() < deadline:
        time.sleep(0.02)
    time.sleep(delay)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return len(read_rows(out / "history.csv")) if (out / "history.csv").exists() else 0


def optimize(cfg: Path, out: Path, *extra):
    """``spanbo optimize CFG --out OUT --quiet`` in this process (click's runner, the
    modules already imported); its exit code 0 asserted."""
    from click.testing import CliRunner

    from spanbo.cli import main

    argv = ["optimize", str(cfg), "--out", str(out), "--quiet", *map(str, extra)]
    r = CliRunner().invoke(main, argv)
    assert r.exit_code == 0, (r.output, r.stderr, r.exception)
    return r
