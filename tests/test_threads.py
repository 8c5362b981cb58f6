"""Thread limits: one list of variables (spanbo.threads), set alike for a pool worker,
a command's process, a Dask job and a Dask local worker."""

import sys

from spanbo.config import load
from spanbo.dask_executor import jobqueue_kwargs
from spanbo.objectives import Command
from spanbo.threads import VARIABLES, limit_threads

ROOT = __import__("pathlib").Path(__file__).resolve().parent.parent


def test_limit_threads_sets_every_variable_and_keeps_what_it_is_told_to():
    env = {"OMP_NUM_THREADS": "7", "PATH": "/bin"}
    assert limit_threads(3, env) is env
    assert env == {"PATH": "/bin", **{v: "3" for v in VARIABLES}}
    env = {"OMP_NUM_THREADS": "7"}
    limit_threads(2, env, keep=True)
    assert env == {"OMP_NUM_THREADS": "7", **{v: "2" for v in VARIABLES[1:]}}
    assert set(VARIABLES) >= {"OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "RAYON_NUM_THREADS"}


def test_a_command_runs_with_every_variable_at_its_thread_count():
    # the command prints the sum of the variables: 3 x len(VARIABLES) when all are 3
    code = "import os; print(sum(int(os.environ[v]) for v in " + repr(VARIABLES) + "))"
    c = Command(f'{sys.executable} -c "{code}"', ("A",), [(0, 1)])
    c.set_threads(3)
    ev = c({"A": 0.5})
    assert ev.status == "ok", ev.error
    assert ev.value == 3 * len(VARIABLES)


def test_a_dask_job_exports_every_variable():
    cfg = load(ROOT / "configs" / "paper-slurm.toml")
    kw = jobqueue_kwargs(cfg.executor, 8)
    assert kw["job_script_prologue"] == [f"export {v}=8" for v in VARIABLES]
