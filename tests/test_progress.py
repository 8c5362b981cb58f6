"""Progress of the evaluations in flight: the progress files, the driver's lines (one
per evaluation, from pool workers too), the same line in `spanbo report`, and the
files gone when the evaluations end."""

import io
import json
import threading
import time

import numpy as np
import pytest

from spanbo import defaults
from spanbo.campaign import Campaign
from spanbo.config import from_dict
from spanbo.executors import InlineExecutor, ProcessExecutor
from spanbo.objectives.analytic import ForresterMF
from spanbo.objectives.base import Evaluation, Objective
from spanbo.progress import Board, ProgressFile, meter, path_of, read


class Stepping(Objective):
    """The cosine problem, reached in ``steps`` steps of ``dt`` seconds each, reported
    as the plate reports its time steps."""

    names = ("x1", "x2")
    default_bounds = ((-1.0, 1.0), (-1.0, 1.0))
    reports_progress = True

    def __init__(self, steps: int = 12, dt: float = 0.1):
        self.steps, self.dt = steps, dt

    def __call__(self, x, progress=None):
        for i in range(self.steps):
            time.sleep(self.dt)
            if progress is not None:
                progress(i + 1, self.steps, {"time": 0.5 * (i + 1)})
        x1, x2 = x["x1"], x["x2"]
        v = 0.1 * (np.cos(5 * np.pi * x1) + np.cos(5 * np.pi * x2)) - x1 * x1 - x2 * x2
        return Evaluation(float(v))


def test_a_progress_file_is_throttled_replaced_whole_and_removed(tmp_path):
    path = tmp_path / "3.json"
    pf = ProgressFile(path, every_s=60.0)
    rec = read(path)
    assert rec["pid"] > 0 and "step" not in rec  # written at once: the evaluation started
    pf(1, 100, {"time": 0.01})
    assert read(path)["step"] == 1  # the first step is written at once
    pf(2, 100, {"time": 0.02})
    assert read(path)["step"] == 1  # then at most every 60 s
    pf(100, 100, {"time": 1.0})
    assert read(path)["step"] == 100  # and the last step always
    assert [f.name for f in tmp_path.iterdir()] == ["3.json"]  # no temporary left
    pf.close()
    assert not path.exists()
    ProgressFile(tmp_path / "missing" / "4.json")(1, 2, {})  # nowhere to write: no error


def test_the_meter_shows_the_time_left_at_the_measured_rate():
    now = 1000.0
    rec = {"started": now - 48.0, "updated": now, "step": 1200, "total": 1914, "rate": 24.0}
    rec["time"] = 14.3
    line = meter("#22", rec, now - 50.0, now, ncols=100)
    # (1914 - 1200) / 24 = 29.75 s left, 48 s so far
    assert "1200/1914" in line and "[00:48<00:29" in line and "t = 14.30" in line
    assert line.startswith("#22:")
    # without steps (a command): how long it has run, from when it was handed out
    assert meter("#5", None, now - 75.0, now) == "#5: running 01:15"
    stale = dict(rec, updated=now - 3 * defaults.PROGRESS_STALE_S)
    assert "no update for" in meter("#22", stale, now, now)


class ReportWatcher:
    """`spanbo report` of ``out`` every 0.25 s in a thread, until ``stop()``."""

    def __init__(self, out):
        from spanbo.report import report_run

        self.seen: list[str] = []
        self._stop = threading.Event()

        def watch():
            while not self._stop.wait(0.25):
                try:
                    self.seen.append(report_run(out)[0])
                except Exception:  # noqa: BLE001 - the directory is being created
                    pass

        self._thread = threading.Thread(target=watch)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def _cfg(workers: int, initial: int):
    return from_dict(
        {
            "seed": 1,
            "objective": {"kind": "cosine"},
            "design": {"initial": initial},
            "optimizer": {"iterations": 0},
            "executor": {"workers": workers},
            "plots": {"enabled": False},
        }
    )


@pytest.mark.parametrize("workers", [1, 2])
def test_every_evaluation_in_flight_has_a_line_in_the_log_and_in_report(
    tmp_path, monkeypatch, workers
):
    """workers = 1 evaluates in the driver's own thread; 2, in spawned pool workers
    whose progress reaches the driver through the run directory."""
    monkeypatch.setattr(defaults, "PROGRESS_LOG_S", 0.3)
    monkeypatch.setattr(defaults, "PROGRESS_POLL_S", 0.1)
    log = io.StringIO()  # not a terminal: periodic lines
    monkeypatch.setattr("sys.stderr", log)
    out = tmp_path / "run"
    camp = Campaign(_cfg(workers, initial=2 * workers), out, progress=True)
    camp.objective = Stepping(steps=12, dt=0.1)
    watcher = ReportWatcher(out)
    try:
        ex = InlineExecutor() if workers == 1 else ProcessExecutor(2, 1)
        res = camp.run(ex)
    finally:
        watcher.stop()
    reports = watcher.seen
    assert res.evaluations == 2 * workers
    lines = [ln for ln in log.getvalue().splitlines() if ln.startswith("progress: ")]
    for eid in range(2 * workers):
        mine = [ln for ln in lines if ln.startswith(f"progress: #{eid} ")]
        assert mine, f"no progress line for evaluation {eid}:\n{log.getvalue()}"
        assert any("/12 steps" in ln and "<" in ln for ln in mine), mine
    if workers == 2:  # two evaluations side by side, each on its own line
        pairs = zip(lines, lines[1:], strict=False)
        assert any(
            a.startswith("progress: #0 ") and b.startswith("progress: #1 ") for a, b in pairs
        )
    seen = [r for r in reports if "/12 steps" in r]
    assert seen, "report never showed an evaluation in flight with its steps"
    assert any("in flight: evaluation" in r and "steps [" in r for r in seen)
    assert not list((out / "progress").iterdir())  # every file removed at its end


class SteppingLevel(Stepping):
    """A level of the Forrester pair, reached in steps as ``Stepping``'s problem."""

    names = ("x",)
    default_bounds = ((0.0, 1.0),)

    def __init__(self, level: int, steps: int = 12, dt: float = 0.1):
        super().__init__(steps, dt)
        self.level = level

    def __call__(self, x, progress=None):
        super().__call__({"x1": 0.0, "x2": 0.0}, progress)
        return Evaluation(float(ForresterMF.f_level(self.level, np.array([[x["x"]]]))[0]))


def test_a_multi_fidelity_campaign_has_the_same_progress_lines(tmp_path, monkeypatch):
    """An evaluation of any level in flight has its line in a log (a level's runs can
    take hours), and its file is gone when it ends."""
    from spanbo.mf_campaign import MFCampaign

    monkeypatch.setattr(defaults, "PROGRESS_LOG_S", 0.3)
    monkeypatch.setattr(defaults, "PROGRESS_POLL_S", 0.1)
    log = io.StringIO()
    monkeypatch.setattr("sys.stderr", log)
    cfg = from_dict(
        {
            "seed": 2,
            "objective": {"kind": "forrester-mf"},
            "optimizer": {"max_evaluations": 3},
            "plots": {"enabled": False},
            "fidelity": {"levels": ["low", "high"], "budget": 5, "cost": "prior"},
        }
    )
    out = tmp_path / "run"
    camp = MFCampaign(cfg, out, progress=True)
    camp.objectives = [SteppingLevel(0), SteppingLevel(1)]
    reports = ReportWatcher(out)
    try:
        res = camp.run(InlineExecutor())
    finally:
        reports.stop()
    assert res.evaluations == 3
    assert any("in flight: evaluation" in r and "/12 steps [" in r for r in reports.seen)
    lines = [ln for ln in log.getvalue().splitlines() if ln.startswith("progress: ")]
    for eid in range(3):
        mine = [ln for ln in lines if ln.startswith(f"progress: #{eid} ")]
        assert mine, f"no progress line for evaluation {eid}:\n{log.getvalue()}"
        assert any("/12 steps" in ln and "<" in ln for ln in mine), mine
        assert all(" low " in ln or " high " in ln for ln in mine), mine
    assert not list((out / "progress").iterdir())


def test_the_driver_removes_what_a_dead_worker_left(tmp_path):
    out = tmp_path / "run"
    (out / "progress").mkdir(parents=True)
    (out / "progress" / "7.json").write_text(json.dumps({"started": 0.0}))
    camp = Campaign(_cfg(1, initial=2), out, progress=False)
    camp.open()  # takes the lock: the files are of evaluations no driver runs
    try:
        assert not path_of(out / "progress", 7).exists()
    finally:
        camp.out.lock.release()


def test_the_board_draws_one_line_per_evaluation_on_a_terminal(tmp_path):
    class Tty(io.StringIO):
        def isatty(self):
            return True

    f = Tty()
    pf = ProgressFile(path_of(tmp_path, 4))
    pf(5, 10, {"time": 1.0})
    board = Board(tmp_path, file=f)
    board.add(4, "#4 A=0.5 k=0.5")
    board.add(5, "#5 A=0.1 k=0.9")
    board.refresh()
    text = f.getvalue()
    assert "#4 A=0.5 k=0.5:" in text and "5/10" in text and "#5 A=0.1 k=0.9: running" in text
    board.stop()
    pf.close()


def test_a_plate_evaluation_reports_every_chunk_of_its_time_steps(tmp_path):
    """The plate objective hands the solver's progress to the callback the executor
    gives it (a ProgressFile): the step, the steps in all and the simulated time."""
    from spanbo.objectives.plate import Plate

    obj = Plate(resolution="quick", t_skip=0.05, t_end=0.1, cache_dir=str(tmp_path))
    calls = []
    ev = obj({"A": 0.5, "k": 0.5}, progress=lambda *c: calls.append(c))
    assert obj.reports_progress and ev.status == "ok"
    steps, dt = ev.info["steps"], ev.info["dt"]
    assert len(calls) >= 2 and {total for _, total, _ in calls} == {steps}
    done = [d for d, _, _ in calls]
    assert done == sorted(set(done)) and done[-1] == steps
    for d, _, info in calls:
        assert info["time"] == pytest.approx(d * dt, rel=1e-9)
