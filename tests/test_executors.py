"""Parallel evaluations: a local process pool and a real Dask LocalCluster, with
workers killed in the middle of an evaluation."""

import json
import os
import signal
import sys
import threading
import time

import numpy as np
import pytest

from spanbo import threads
from spanbo.campaign import Campaign
from spanbo.config import from_dict
from spanbo.executors import (
    Executor,
    InlineExecutor,
    ProcessExecutor,
    make_executor,
    threads_per_worker,
)

SLOW_COSINE = (
    f'{sys.executable} -c "import time, math; t0 = time.time(); time.sleep({{delay}}); '
    "x1 = {x1}; x2 = {x2}; open(r'{log}', 'a').write(f'{{t0}} {{time.time()}}\\n') if r'{log}' "
    "else None; "
    'print(0.1 * (math.cos(5 * math.pi * x1) + math.cos(5 * math.pi * x2)) - x1 * x1 - x2 * x2)"'
)


def _cfg(kind="local", workers=2, initial=8, iterations=4, delay=0.3, retries=1, log=""):
    command = SLOW_COSINE.replace("{delay}", str(delay)).replace("{log}", str(log))
    return from_dict(
        {
            "seed": 2,
            "objective": {"kind": "command", "command": command},
            "variables": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
            "design": {"initial": initial},
            "optimizer": {"iterations": iterations},
            "executor": {"kind": kind, "workers": workers, "retries": retries},
            "plots": {"enabled": False},
        }
    )


@pytest.mark.parametrize("n_cores", [1, 2, 3, 8, 12])
def test_threads_per_worker_divides_the_cores(monkeypatch, n_cores):
    monkeypatch.setattr(threads, "cores", lambda: n_cores)
    for workers in range(1, 2 * n_cores + 2):
        t = threads_per_worker(workers)
        assert t == max(1, n_cores // workers), (workers, t)
        if workers <= n_cores:
            # workers x threads fits the cores, and one more thread each would not
            assert workers * t <= n_cores < workers * (t + 1)
        else:
            assert t == 1
    assert threads_per_worker(2, 3) == 3  # an explicit count is kept
    assert threads_per_worker(1) == n_cores


def test_every_executor_follows_the_protocol():
    inline = InlineExecutor()
    pool = ProcessExecutor(2)
    try:
        for ex in (inline, pool, make_executor(_cfg(workers=1)), make_executor(_cfg(workers=2))):
            assert isinstance(ex, Executor), type(ex).__name__
    finally:
        pool.shutdown()

    class NoWait:
        capacity = 1

        def submit(self, objective, x):
            return 0

        def shutdown(self):
            pass

    assert not isinstance(NoWait(), Executor)


def _max_in_flight(log):
    """The largest number of evaluations that were running at one moment."""
    events = []
    for line in log.read_text().splitlines():
        t0, t1 = map(float, line.split())
        events += [(t0, 1), (t1, -1)]
    level = peak = 0
    for _, step in sorted(events):
        level += step
        peak = max(peak, level)
    return peak


def test_process_pool_keeps_workers_busy_and_hedges_every_result(tmp_path):
    log = tmp_path / "intervals.log"
    cfg = _cfg(workers=2, log=log)
    camp = Campaign(cfg, tmp_path / "run", progress=False)
    res = camp.run(make_executor(cfg))
    assert res.evaluations == 12 and res.failed == 0
    assert camp.opt.hedge.updates == 4
    assert len(log.read_text().splitlines()) == 12
    assert _max_in_flight(log) == 2  # both workers evaluating at once, never more


class _Killer(threading.Thread):
    """Kills one worker process with SIGKILL once evaluations are in flight."""

    def __init__(self, pids, delay):
        super().__init__(daemon=True)
        self.pids, self.delay, self.killed = pids, delay, None

    def run(self):
        time.sleep(self.delay)
        pids = self.pids()
        if pids:
            self.killed = pids[0]
            os.kill(pids[0], signal.SIGKILL)


def test_process_pool_survives_a_killed_worker(tmp_path):
    cfg = _cfg(workers=2, initial=6, iterations=2, delay=0.8)
    ex = make_executor(cfg)
    assert isinstance(ex, ProcessExecutor) and isinstance(ex, Executor)
    camp = Campaign(cfg, tmp_path / "run", progress=False)
    killer = _Killer(lambda: list(ex._pool._processes), 1.5)
    killer.start()
    res = camp.run(ex)
    killer.join()
    assert killer.killed is not None
    assert res.evaluations == 8  # every evaluation was retried or recorded
    statuses = [r["status"] for r in camp.rows]
    assert len(statuses) == 8 and statuses.count("ok") >= 6


def test_dask_local_cluster_finishes_after_a_worker_is_killed(tmp_path):
    pytest.importorskip("distributed")
    cfg = _cfg(kind="dask", workers=2, initial=6, iterations=3, delay=0.8, retries=2)
    ex = make_executor(cfg)
    assert isinstance(ex, Executor)

    def worker_pids():
        return sorted(ex.client.run(os.getpid).values())

    camp = Campaign(cfg, tmp_path / "run", progress=False)
    killer = _Killer(worker_pids, 2.0)
    killer.start()
    res = camp.run(ex)
    killer.join()
    assert killer.killed is not None
    assert res.evaluations == 9
    rows = camp.rows
    assert [int(r["id"]) for r in sorted(rows, key=lambda r: int(r["id"]))] == list(range(9))
    for r in rows:
        assert r["status"] == "ok" or r["error"] == "worker died"
    assert camp.opt.hedge.updates == 3
    assert np.isfinite(res.best_value)


def test_jobqueue_arguments_follow_the_config():
    from spanbo.config import load
    from spanbo.dask_executor import jobqueue_kwargs

    cfg = load(__import__("pathlib").Path(__file__).parent.parent / "configs" / "paper-slurm.toml")
    kw = jobqueue_kwargs(cfg.executor, 8)
    assert kw["cores"] == 8 and kw["processes"] == 1 and kw["queue"] == "compute"
    assert kw["walltime"] == "04:00:00" and "account" not in kw
    assert "export RAYON_NUM_THREADS=8" in kw["job_script_prologue"]
    # a worker whose scheduler is gone exits, so a killed driver leaves no job running
    assert kw["death_timeout"] > 0
    assert "log_directory" not in kw


def test_jobs_are_named_after_their_run_directory(tmp_path):
    from spanbo.config import from_dict
    from spanbo.dask_executor import job_name, jobqueue_kwargs

    e = from_dict({"executor": {"kind": "dask", "jobqueue": "slurm"}}).executor
    a = jobqueue_kwargs(e, 1, tmp_path / "a")
    again = jobqueue_kwargs(e, 1, tmp_path / "x" / ".." / "a")
    b = jobqueue_kwargs(e, 1, tmp_path / "b")
    assert a["job_name"] == again["job_name"] == job_name(tmp_path / "a")
    assert a["job_name"] != b["job_name"]
    assert a["job_name"].startswith("spanbo-")
    assert a["log_directory"] == str(tmp_path / "a" / "dask-logs")


def _children(pid):
    """Processes whose parent is ``pid`` (from /proc)."""
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = open(f"/proc/{d}/stat").read()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(d))
    return out


def _running(pid):
    try:
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize(
    "kind, sig",
    [("local", signal.SIGTERM), ("local", signal.SIGKILL), ("dask", signal.SIGKILL)],
)
def test_a_stopped_or_killed_driver_leaves_no_evaluation_running(tmp_path, kind, sig):
    """SIGTERM (a batch system's time limit) or SIGKILL to the driver of a 2-worker
    campaign: its workers (pool processes, or a LocalCluster's) and the external
    commands they were running all stop."""
    import subprocess

    if kind == "dask":
        pytest.importorskip("distributed")

    started = tmp_path / "started.log"
    command = (
        f'{sys.executable} -c "import os, time; '
        f"open(r'{started}', 'a').write(str(os.getpid()) + chr(10)); time.sleep(120); "
        'print({x1} + {x2})"'
    )
    (tmp_path / "c.toml").write_text(
        "[objective]\nkind = 'command'\ncommand = '''" + command + "'''\n"
        "[variables]\nx1 = [0.0, 1.0]\nx2 = [0.0, 1.0]\n"
        "[design]\ninitial = 4\n[optimizer]\niterations = 0\n"
        f"[executor]\nkind = '{kind}'\nworkers = 2\n[plots]\nenabled = false\n"
    )
    driver = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "from spanbo.cli import main; main()",
            "optimize",
            str(tmp_path / "c.toml"),
            "--out",
            str(tmp_path / "run"),
            "--quiet",
        ],
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 60
    while time.time() < deadline and (not started.exists() or len(started.read_text().split()) < 2):
        time.sleep(0.1)
    evaluations = [int(p) for p in started.read_text().split()]
    assert len(evaluations) == 2  # both workers evaluating
    workers = [p for p in _children(driver.pid) if p not in evaluations]
    workers = [p for p in workers if "multiprocessing.spawn" in open(f"/proc/{p}/cmdline").read()]
    assert len(workers) == 2
    driver.send_signal(sig)
    err = driver.communicate(timeout=60)[1]
    if sig == signal.SIGTERM:
        assert driver.returncode == 143 and "stopped by SIGTERM" in err
    deadline = time.time() + 30
    while time.time() < deadline and any(_running(p) for p in workers + evaluations):
        time.sleep(0.1)
    assert not [p for p in workers + evaluations if _running(p)]
    # nothing finished, so nothing was recorded: the design is still ahead
    assert (
        not (tmp_path / "run" / "history.csv").exists()
        or len((tmp_path / "run" / "history.csv").read_text().splitlines()) <= 1
    )


def test_parallel_benchmark_factors_multiply_to_its_speed_up(tmp_path, monkeypatch, capsys):
    from spanbo.benchmarks import parallel

    command = SLOW_COSINE.replace("{delay}", "0.2").replace("{log}", "")
    cfg = tmp_path / "slow-cosine.toml"
    cfg.write_text(
        "seed = 2\n"
        f"[objective]\nkind = \"command\"\ncommand = '''{command}'''\n"
        "[variables]\nx1 = [-1.0, 1.0]\nx2 = [-1.0, 1.0]\n"
        "[design]\ninitial = 4\n[optimizer]\niterations = 2\n"
    )
    out = tmp_path / "bench"
    monkeypatch.setattr(sys, "argv", ["parallel", str(cfg), "--out", str(out)])
    parallel.main()
    assert "speed-up:" in capsys.readouterr().out
    res = parallel.compare(out, 2)
    # speed-up = W x (occupancy_W / occupancy_1) x (summed eval time_1 / summed eval time_W)
    product = 2 * res["occupancy_2"] / res["occupancy_1"] * res["eval_time_ratio"]
    assert res["speed_up"] == pytest.approx(product, rel=1e-12)
    assert res["design_points"] == 4  # the same initial design in both runs
    assert 0 < res["occupancy_1"] <= 1 and 0 < res["occupancy_2"] <= 1
    from spanbo.provenance import cpu_model

    assert json.loads((out / "workers2.json").read_text())["cpu"] == cpu_model()
    # a second benchmark into the same OUT refuses rather than overwrite
    before = (out / "workers1.json").read_text()
    with pytest.raises(SystemExit) as stop:
        parallel.main()
    assert stop.value.code == 2
    assert "exists" in capsys.readouterr().err
    assert (out / "workers1.json").read_text() == before


def _tree(root):
    """``root`` and every process below it."""
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo.extend(_children(p))
    return out


def _listening_ports(pids):
    """TCP ports on which one of ``pids`` listens (from /proc/net/tcp and tcp6)."""
    inodes = set()
    for pid in pids:
        try:
            for fd in os.listdir(f"/proc/{pid}/fd"):
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    ports = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        with open(table) as f:
            for line in f.readlines()[1:]:
                cols = line.split()
                if cols[3] == "0A" and cols[9] in inodes:  # LISTEN
                    ports.add(int(cols[1].rsplit(":", 1)[1], 16))
    return sorted(ports)


def _answers_http(port):
    import socket

    try:
        with socket.create_connection(("127.0.0.1", port), timeout=2) as s:
            s.sendall(b"GET / HTTP/1.0\r\nHost: localhost\r\n\r\n")
            return s.recv(5) == b"HTTP/"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("dashboard", ["", "127.0.0.1:0"], ids=["default", "asked"])
def test_a_dask_local_cluster_serves_http_only_when_asked(tmp_path, dashboard):
    pytest.importorskip("distributed")
    command = SLOW_COSINE.replace("{delay}", "0.1").replace("{log}", "")
    raw = {
        "objective": {"kind": "command", "command": command},
        "variables": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
        "design": {"initial": 3},
        "optimizer": {"iterations": 0},
        "executor": {"kind": "dask", "workers": 2, "dashboard": dashboard},
        "plots": {"enabled": False},
    }
    cfg = from_dict(raw)
    ex = make_executor(cfg)
    try:
        ports = _listening_ports(_tree(os.getpid()))
        http = [p for p in ports if _answers_http(p)]
    except BaseException:
        ex.shutdown()
        raise
    assert len(ports) >= 3  # the scheduler's and the workers' own protocol
    if dashboard:  # the probe sees an HTTP server where there is one
        ex.shutdown()
        assert http != [], ports
        return
    assert http == [], (ports, http)
    # and while the evaluations run: every port the cluster's processes (and the
    # commands below them) listen on, probed as it appears
    log = tmp_path / "evaluations.log"
    command = SLOW_COSINE.replace("{delay}", "1.0").replace("{log}", str(log))
    cfg = from_dict({**raw, "objective": {"kind": "command", "command": command}})
    seen, probes, done = set(ports), [], threading.Event()

    def watch():
        while not done.is_set():
            for p in _listening_ports(_tree(os.getpid())):
                if p not in seen:
                    seen.add(p)
                    if _answers_http(p):
                        http.append(p)
            probes.append(time.time())
            done.wait(0.05)

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        res = Campaign(cfg, tmp_path / "run", progress=False).run(ex)  # the cluster works
    finally:
        done.set()
        watcher.join()
    assert res.evaluations == 3 and res.failed == 0
    spans = [tuple(map(float, line.split())) for line in log.read_text().splitlines()]
    during = [t for t in probes if any(t0 < t < t1 for t0, t1 in spans)]
    assert len(spans) == 3 and len(during) >= 3, (spans, probes)
    assert http == [], (sorted(seen), http)


# the cosine problem, slow on one half of the box: which of two evaluations in flight
# finishes first depends on where they are, and swapping the halves swaps it
HALVES = (
    f'{sys.executable} -c "import time, math; x1 = {{x1}}; x2 = {{x2}}; '
    "time.sleep(SLOW if x1 > 0 else FAST); "
    'print(0.1 * (math.cos(5 * math.pi * x1) + math.cos(5 * math.pi * x2)) - x1 * x1 - x2 * x2)"'
)


def _halves(tmp_path, name, slow, fast, order):
    cfg = from_dict(
        {
            "seed": 2,
            "objective": {
                "kind": "command",
                "command": HALVES.replace("SLOW", str(slow)).replace("FAST", str(fast)),
            },
            "variables": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
            "design": {"initial": 5},
            "optimizer": {"iterations": 4},
            "executor": {"workers": 2, "order": order},
            "plots": {"enabled": False},
        }
    )
    camp = Campaign(cfg, tmp_path / name, progress=False)
    camp.run(make_executor(cfg))
    keep = ("id", "x1", "x2", "objective", "member")
    arrival = [int(r["id"]) for r in camp.rows]
    return [{k: r[k] for k in keep} for r in camp.rows], arrival


def test_in_proposal_order_the_history_does_not_depend_on_which_evaluation_finishes_first(
    tmp_path,
):
    # one half of the box sleeps a second longer than the other: more than a loaded
    # machine's start-up jitter of the commands
    a, _ = _halves(tmp_path, "a", 1.0, 0.02, "proposal")
    b, _ = _halves(tmp_path, "b", 0.02, 1.0, "proposal")
    assert [r["id"] for r in a] == [str(i) for i in range(9)]
    assert a == b
    # the same two runs told in the order of arrival: the evaluations did finish in
    # different orders, and the hedged proposals differ
    ra, order_a = _halves(tmp_path, "ra", 1.0, 0.02, "arrival")
    rb, order_b = _halves(tmp_path, "rb", 0.02, 1.0, "arrival")
    assert order_a != order_b
    assert sorted(ra, key=lambda r: int(r["id"])) != sorted(rb, key=lambda r: int(r["id"]))
