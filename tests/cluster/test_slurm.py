"""spanbo's cluster path against a real SLURM cluster: ``[executor] kind = "dask"``,
``jobqueue = "slurm"``, each Dask worker a SLURM job started by dask-jobqueue. Needs
``tests/cluster/slurm.sh up`` (a one-node cluster on this machine); see conftest.py."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from spanbo.campaign import Campaign
from spanbo.config import from_dict, to_toml
from spanbo.dask_executor import job_name
from spanbo.history import read_rows
from spanbo.objectives.analytic import Cosine

pytestmark = pytest.mark.cluster

SLURM = {
    "kind": "dask",
    "jobqueue": "slurm",
    "workers": 2,
    "threads": 1,
    "memory": "1GB",
    "walltime": "00:15:00",
}
# columns that hold times or where an evaluation ran, not what was evaluated
WHEN_AND_WHERE = ("wall_s", "started", "finished", "info")


def write_config(path: Path, d: dict) -> Path:
    path.write_text(to_toml(from_dict(d)))
    return path


def by_id(rows: list[dict]) -> dict[int, dict]:
    out = {int(r["id"]): r for r in rows}
    assert len(out) == len(rows), "an evaluation id appears twice"
    return out


def jobs_of(rows: list[dict]) -> list[str]:
    return [json.loads(r["info"])["job"] for r in rows]


def slow_command(log: Path, sleep: float) -> str:
    """A command objective (x1 + x2) that logs ``job session x1 x2`` when it starts,
    then sleeps."""
    code = (
        "import os, time; "
        f"open(r'{log}', 'a').write(' '.join([os.environ.get('SLURM_JOB_ID', '-'), "
        "os.environ.get('SPANBO_TEST_SESSION', '-'), repr({x1}), repr({x2})]) + chr(10)); "
        f"time.sleep({sleep}); print({{x1}} + {{x2}})"
    )
    return f'{sys.executable} -c "{code}"'


def started(log: Path) -> list[list[str]]:
    return [line.split() for line in log.read_text().splitlines()] if log.exists() else []


def command_campaign(log: Path, sleep: float, initial: int, iterations: int) -> dict:
    return {
        "seed": 3,
        "objective": {"kind": "command", "command": slow_command(log, sleep)},
        "variables": {"x1": [0.0, 1.0], "x2": [0.0, 1.0]},
        "design": {"initial": initial},
        "optimizer": {"iterations": iterations},
        "executor": SLURM,
        "plots": {"enabled": False},
    }


def assert_sums(rows: list[dict]) -> None:
    for r in rows:
        assert r["status"] == "ok", r
        assert float(r["objective"]) == pytest.approx(float(r["x1"]) + float(r["x2"]), abs=1e-12)


def wait_for(condition, timeout: float, what: str) -> None:
    deadline = time.time() + timeout
    while time.time() < deadline:
        if condition():
            return
        time.sleep(0.2)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


COSINE = {
    "seed": 0,
    "objective": {"kind": "cosine"},
    "design": {"initial": 20},
    "optimizer": {"iterations": 15},
    "plots": {"enabled": False},
}


def local_rows(tmp_path: Path) -> list[dict]:
    cfg = from_dict({**COSINE, "executor": {"kind": "local", "workers": 1}})
    Campaign(cfg, tmp_path / "local", progress=False).run()
    return read_rows(tmp_path / "local" / "history.csv")


def test_cosine_on_two_slurm_jobs_evaluates_the_local_design(driver, tmp_path):
    """Two jobs: every evaluation ok and equal to the function at its point; the
    20-point design is the local run's. The hedged points differ from a one-at-a-time
    run's by design: each is proposed with the other job's point pending (a fantasy),
    and results arrive in the order the jobs finish them."""
    cfg = write_config(tmp_path / "c.toml", {**COSINE, "executor": SLURM})
    res = driver.run(cfg, tmp_path / "run")
    rows = read_rows(tmp_path / "run" / "history.csv")
    local = local_rows(tmp_path)
    assert res["evaluations"] == 35 and res["failed"] == 0
    assert sorted(by_id(rows)) == list(range(35))
    for r in rows:
        assert r["status"] == "ok"
        x = np.array([float(r["x1"]), float(r["x2"])])
        assert float(r["objective"]) == pytest.approx(Cosine.f(x)[0], abs=1e-15)
    design = {(r["x1"], r["x2"], r["objective"]) for r in rows if r["phase"] == "initial"}
    assert design == {(r["x1"], r["x2"], r["objective"]) for r in local if r["phase"] == "initial"}
    assert len(design) == 20
    assert sum(r["phase"] == "bo" for r in rows) == sum(r["phase"] == "bo" for r in local) == 15
    # two jobs ran (each left its log); how the evaluations, a millisecond each, fell
    # between them depends on which worker connected first
    logs = sorted((tmp_path / "run" / "dask-logs").glob("*.err"))
    assert len(logs) == 2
    assert set(jobs_of(rows)) <= {f.stem.rsplit("-", 1)[1] for f in logs}


def test_cosine_on_one_slurm_job_equals_the_local_run_row_for_row(driver, tmp_path):
    cfg = write_config(tmp_path / "c.toml", {**COSINE, "executor": {**SLURM, "workers": 1}})
    driver.run(cfg, tmp_path / "run")
    rows, local = by_id(read_rows(tmp_path / "run" / "history.csv")), by_id(local_rows(tmp_path))
    assert sorted(rows) == sorted(local) == list(range(35))
    for i, r in rows.items():
        mine = {k: v for k, v in r.items() if k not in WHEN_AND_WHERE}
        theirs = {k: v for k, v in local[i].items() if k not in WHEN_AND_WHERE}
        assert mine == theirs, f"evaluation {i} differs"
    assert len(set(jobs_of(rows.values()))) == 1


def test_a_cancelled_job_is_replaced_and_its_evaluation_retried(driver, tmp_path):
    """``scancel`` of one of two jobs in the middle of an evaluation: the evaluation
    runs again on the other job (or is recorded failed with its reason), a new job
    replaces the cancelled one, and the campaign finishes."""
    log = tmp_path / "started.log"
    cfg = write_config(tmp_path / "c.toml", command_campaign(log, 5, initial=4, iterations=3))
    proc = driver.start(cfg, tmp_path / "run")
    wait_for(lambda: len({s[0] for s in started(log)}) == 2, 600, "both jobs evaluating")
    victim, _, x1, x2 = started(log)[0]
    subprocess.run(["scancel", victim], check=True)
    stdout, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 0, stderr[-2000:]
    rows = read_rows(tmp_path / "run" / "history.csv")
    assert sorted(by_id(rows)) == list(range(7))
    for r in rows:
        assert r["status"] == "ok" or r["error"], r
    ok = [r for r in rows if r["status"] == "ok"]
    assert_sums(ok)
    hit = [r for r in rows if (repr(float(r["x1"])), repr(float(r["x2"]))) == (x1, x2)]
    assert len(hit) == 1
    assert hit[0]["status"] == "failed" or json.loads(hit[0]["info"])["job"] != victim
    jobs = set(jobs_of(ok))
    assert victim not in jobs  # nothing finished on the cancelled job
    first_two = {s[0] for s in started(log)[:2]}
    assert jobs - first_two, f"no replacement job evaluated (jobs: {sorted(jobs)})"


def test_a_killed_driver_resumes_without_loss_or_repeat(driver, tmp_path):
    """SIGKILL to the driver while both jobs evaluate, then the same command again:
    every evaluation recorded before the kill is kept as it was, only the unrecorded
    ones run again, and the queue is empty afterwards (the fixture)."""
    log = tmp_path / "started.log"
    cfg = write_config(tmp_path / "c.toml", command_campaign(log, 4, initial=6, iterations=2))
    out = tmp_path / "run"
    driver.env["SPANBO_TEST_SESSION"] = "1"
    proc = driver.start(cfg, out)

    def recorded():
        return read_rows(out / "history.csv")

    wait_for(
        lambda: len(recorded()) >= 2 and len(started(log)) >= len(recorded()) + 2,
        600,
        "two evaluations recorded and two in flight",
    )
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    before = by_id(recorded())
    assert 2 <= len(before) < 8
    driver.env["SPANBO_TEST_SESSION"] = "2"
    res = driver.run(cfg, out)
    after = by_id(recorded())
    assert res["evaluations"] == 8 and res["failed"] == 0
    assert sorted(after) == list(range(8))
    assert_sums(after.values())
    for i, r in before.items():
        assert after[i] == r, f"evaluation {i} changed on resume"
    second = [s for s in started(log) if s[1] == "2"]
    assert len(second) == 8 - len(before)  # only what was not recorded ran again
    done = {(repr(float(r["x1"])), repr(float(r["x2"]))) for r in before.values()}
    assert not done & {(s[2], s[3]) for s in second}


def test_a_campaign_cancels_the_jobs_its_killed_driver_left(driver, tmp_path):
    """A job of this run directory's name still in the queue (its driver was killed
    before it started) is cancelled when the campaign starts again."""
    out = tmp_path / "run"
    left = subprocess.run(
        ["sbatch", "--parsable", "-J", job_name(out), "-o", "/dev/null", "--wrap", "sleep 600"],
        cwd=tmp_path,
        env=driver.env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert any(j.split()[0] == left for j in driver.squeue())
    small = {**COSINE, "design": {"initial": 4}, "optimizer": {"iterations": 1}}
    cfg = write_config(tmp_path / "c.toml", {**small, "executor": {**SLURM, "workers": 1}})
    proc = driver.start(cfg, out)
    stdout, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 0, stderr[-2000:]
    assert f"cancelled 1 job(s) left by an earlier driver of this run: {left}" in stderr
    assert len(read_rows(out / "history.csv")) == 5


@pytest.mark.skipif(
    os.environ.get("SPANBO_CLUSTER_PLATE", "1") == "0", reason="SPANBO_CLUSTER_PLATE=0"
)
def test_plate_campaign_on_two_jobs_shares_one_force_system_cache(driver, tmp_path):
    """The flow solver on two jobs (quick grid, one period, high k: about 30 s of CPU an
    evaluation): the design's two evaluations run side by side on both jobs, and the
    iteration's evaluation reads the force system they wrote to the run's ib-cache/."""
    cfg = write_config(
        tmp_path / "c.toml",
        {
            "seed": 0,
            "objective": {"kind": "plate", "resolution": "quick", "periods": 1},
            "variables": {"A": [0.8, 1.0], "k": [0.8, 1.0]},
            "design": {"initial": 2},
            "optimizer": {"iterations": 1},
            # a walltime that several evaluations fit in (README: walltime and checkpoints)
            "executor": {**SLURM, "memory": "2GB", "walltime": "01:00:00"},
            "plots": {"enabled": False},
        },
    )
    res = driver.run(cfg, tmp_path / "run", timeout=1800)
    rows = by_id(read_rows(tmp_path / "run" / "history.csv"))
    assert res["evaluations"] == 3 and res["failed"] == 0
    assert sorted(rows) == [0, 1, 2]
    infos = {i: json.loads(r["info"]) for i, r in rows.items()}
    for i, r in rows.items():
        assert r["status"] == "ok" and np.isfinite(float(r["objective"]))
        assert infos[i]["steps"] > 0
    assert {infos[0]["job"], infos[1]["job"]} == set(jobs_of(rows.values()))
    assert infos[0]["job"] != infos[1]["job"]
    assert infos[2]["from_cache"] is True
    assert sorted((tmp_path / "run" / "ib-cache").glob("*.npy"))


def test_a_job_that_slurm_refuses_stops_the_campaign_with_one_line(driver, tmp_path):
    small = {**COSINE, "design": {"initial": 4}, "optimizer": {"iterations": 1}}
    executor = {**SLURM, "queue": "no-such-partition"}
    cfg = write_config(tmp_path / "c.toml", {**small, "executor": executor})
    proc = driver.start(cfg, tmp_path / "run")
    _, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 2, stderr[-2000:]
    last = stderr.strip().splitlines()[-1]
    assert last.startswith("error: executor: SLURM refuses the job: ") and "partition" in last
    assert not (tmp_path / "run" / "history.csv").exists()


def test_a_stopped_driver_cancels_its_jobs(driver, tmp_path):
    """SIGTERM to the driver (its own job's time limit, ``scancel`` of it): it exits
    with 143 and its jobs leave the queue (the fixture), the evaluations in flight
    with them."""
    log = tmp_path / "started.log"
    cfg = write_config(tmp_path / "c.toml", command_campaign(log, 60, initial=4, iterations=0))
    proc = driver.start(cfg, tmp_path / "run")
    wait_for(lambda: len({s[0] for s in started(log)}) == 2, 600, "both jobs evaluating")
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 143, stderr[-2000:]
    assert "stopped by SIGTERM" in stderr
    assert not read_rows(tmp_path / "run" / "history.csv")  # nothing had finished
