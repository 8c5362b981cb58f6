"""A disk that fills up mid-run: one line naming the file, nothing written before it
lost, no temporary file left behind, and the same command, once there is room again,
resumes to the history an uninterrupted run writes. A full disk under an evaluation
(a plate's checkpoint) stops the run the same way, and the resumed run continues the
evaluation from its last whole checkpoint."""

import errno
import json
import os
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from spanbo import durable
from spanbo.cli import main
from spanbo.config import ExecutorConfig
from spanbo.dask_executor import DaskExecutor
from spanbo.executors import InlineExecutor, ProcessExecutor
from spanbo.history import read_rows
from spanbo.objectives.base import Evaluation, Objective, evaluate

CONFIG = "seed = 2\n[design]\ninitial = 5\n[optimizer]\niterations = 3\n[plots]\nenabled = false\n"
TIMING = {"wall_s", "started", "finished"}


class FillingDisk:
    """``os`` as durable.py sees it, on a disk with room for ``room`` more fsyncs: then
    the next write lands half (a short write) and every later write or fsync fails
    with ENOSPC. ``room=None``: never full, the fsyncs counted."""

    def __init__(self, room: int | None = None):
        self.room, self.fsyncs, self.full, self.torn = room, 0, False, False

    def __getattr__(self, name):
        return getattr(os, name)

    def _filled(self) -> bool:
        self.full = self.full or (self.room is not None and self.fsyncs >= self.room)
        return self.full

    def fsync(self, fd):
        if self._filled():
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.fsyncs += 1
        os.fsync(fd)

    def write(self, fd, data):
        if not self._filled():
            return os.write(fd, data)
        if not self.torn:
            self.torn = True
            return os.write(fd, bytes(data[: len(data) // 2]))
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def optimize(cfg: Path, out: Path):
    return CliRunner().invoke(main, ["optimize", str(cfg), "--out", str(out), "--quiet"])


def rows(out: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in read_rows(out / "history.csv")]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run: its history and the number of fsyncs it made."""
    base = tmp_path_factory.mktemp("disk")
    (base / "c.toml").write_text(CONFIG)
    disk = FillingDisk()
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(durable, "os", disk)
        r = optimize(base / "c.toml", base / "ref")
    assert r.exit_code == 0, r.output
    return base / "c.toml", rows(base / "ref"), disk.fsyncs


def _stops_in_one_line(cfg, out, disk, where, monkeypatch):
    """``spanbo optimize`` on a disk that fills: exit 1 and one line naming the file
    under ``where`` that could not be written."""
    monkeypatch.setattr(durable, "os", disk)
    r = optimize(cfg, out)
    monkeypatch.undo()
    assert disk.full and r.exit_code == 1, (r.exit_code, r.output[-500:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-800:]
    assert lines[0].startswith(f"error: cannot write {where}"), lines[0]
    assert "No space left on device" in lines[0] and "run the same command again" in lines[0]


@pytest.mark.parametrize("fraction", [0.3, 0.7])
def test_a_disk_full_mid_run_is_one_line_and_the_run_resumes(
    reference, tmp_path, monkeypatch, fraction
):
    cfg, expected, fsyncs = reference
    assert len(expected) == 8
    out = tmp_path / "run"
    _stops_in_one_line(cfg, out, FillingDisk(room=int(fraction * fsyncs)), f"{out}/", monkeypatch)
    assert not [p.name for p in out.iterdir() if durable.is_temporary(p.name)]
    # what was written before the disk filled is readable: the finished rows as an
    # uninterrupted run wrote them (a torn last line is not a row) and a whole state
    before = rows(out)
    assert 0 < len(before) < len(expected)
    assert before == expected[: len(before)]
    assert isinstance(json.loads((out / "state.json").read_text()), dict)
    r = optimize(cfg, out)
    assert r.exit_code == 0, r.output[-500:]
    assert rows(out) == expected


def test_a_failed_atomic_write_leaves_the_old_file_and_no_temporary(tmp_path, monkeypatch):
    target = tmp_path / "state.json"
    target.write_text("old")
    monkeypatch.setattr(durable, "os", FillingDisk(room=0))
    with pytest.raises(OSError) as e:
        durable.write_atomic(target, lambda f: f.write("new"))
    monkeypatch.undo()
    assert e.value.errno == errno.ENOSPC and e.value.filename == str(target)
    assert target.read_text() == "old" and sorted(os.listdir(tmp_path)) == ["state.json"]


def test_an_append_to_a_full_device_names_the_file():
    # /dev/full: every write fails with ENOSPC, from the kernel itself
    with pytest.raises(OSError) as e:
        durable.append_durable("/dev/full", b"a row\n")
    assert e.value.errno == errno.ENOSPC and e.value.filename == "/dev/full"


# --- a full disk under a plate evaluation's checkpoint -------------------------------

PLATE_CONFIG = (
    "seed = 1\n[objective]\nkind = 'plate'\n[design]\ninitial = 2\n"
    "[optimizer]\niterations = 0\n[plots]\nenabled = false\n"
)


class FillingAtCheckpoint(FillingDisk):
    """A disk that fills while the ``evaluation``-th evaluation of a run (from 0)
    writes its second checkpoint (a file whose path holds ``where``): the first is on
    disk, whole."""

    def __init__(self, evaluation: int | None, where: str = "/checkpoints/"):
        super().__init__()
        self.evaluation, self.where, self.saves = evaluation, where, {}

    def fsync(self, fd):
        name = os.readlink(f"/proc/self/fd/{fd}")
        if self.where in name and not self.full:
            digest = Path(name).name.split(".")[1]  # .<digest>.npz.<pid>.tmp
            self.saves[digest] = self.saves.get(digest, 0) + 1
            if len(self.saves) - 1 == self.evaluation and self.saves[digest] == 2:
                self.full = True
        super().fsync(fd)


@pytest.fixture(scope="module")
def ib_cache(tmp_path_factory):
    """One force-system cache for the module's plate runs."""
    return str(tmp_path_factory.mktemp("ib-cache"))


@pytest.fixture(scope="module")
def short_plate(tmp_path_factory, ib_cache):
    """The plate campaign's objective on a short run (9 steps on the quick grid), with
    a checkpoint after every chunk of steps."""
    from spanbo.objectives.plate import Plate

    cache = ib_cache
    made = Plate.from_settings.__func__

    def from_settings(cls, *a, **kw):
        obj = made(cls, *a, **kw)
        obj.case.update(resolution="quick", t_skip=0.05, t_end=0.1)
        obj.cache_dir, obj.checkpoint_every_s = cache, 0.0
        return obj

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(Plate, "from_settings", classmethod(from_settings))
        base = tmp_path_factory.mktemp("plate")
        (base / "c.toml").write_text(PLATE_CONFIG)
        disk = FillingAtCheckpoint(None)
        mp.setattr(durable, "os", disk)
        r = optimize(base / "c.toml", base / "ref")
        assert r.exit_code == 0, r.output
        assert all(n >= 2 for n in disk.saves.values()) and len(disk.saves) == 2
        mp.undo()
        mp.setattr(Plate, "from_settings", classmethod(from_settings))
        yield base / "c.toml", read_rows(base / "ref" / "history.csv")


def test_a_disk_full_in_a_plate_checkpoint_is_one_line_and_the_evaluation_resumes(
    short_plate, tmp_path, monkeypatch
):
    cfg, expected = short_plate
    out = tmp_path / "run"
    _stops_in_one_line(
        cfg, out, FillingAtCheckpoint(1), f"{out.resolve()}/checkpoints/", monkeypatch
    )
    # the evaluation is not recorded as failed: the first is in the history, the
    # second in flight in the state, its first checkpoint whole, no temporary left
    assert [row["id"] for row in read_rows(out / "history.csv")] == ["0"]
    assert [p["id"] for p in json.loads((out / "state.json").read_text())["pending"]] == [1]
    (saved,) = (out / "checkpoints").iterdir()
    step = int(np.load(saved)["step"])
    assert 0 < step < 9
    r = optimize(cfg, out)
    assert r.exit_code == 0, r.output[-500:]
    got = read_rows(out / "history.csv")
    assert [row["status"] for row in got] == ["ok", "ok"]
    assert json.loads(got[1]["info"])["resumed_at_step"] == step
    assert not list((out / "checkpoints").iterdir())
    for a, b in zip(got, expected, strict=True):
        assert {k: a[k] for k in ("id", "A", "k")} == {k: b[k] for k in ("id", "A", "k")}
        assert float(a["objective"]) == pytest.approx(float(b["objective"]), rel=1e-12)


class WritesAFile(Objective):
    """An evaluation that writes ``path``: on /dev/full, ENOSPC from the kernel, in
    whichever process runs it."""

    names, default_bounds = ("x",), ((0.0, 1.0),)

    def __init__(self, path: str = "/dev/full"):
        self.path = path

    def __call__(self, x):
        durable.append_durable(self.path, b"0.5\n")
        return Evaluation(0.5)


def _dask_executor():
    pytest.importorskip("distributed")
    return DaskExecutor(ExecutorConfig(kind="dask", workers=1))


@pytest.mark.parametrize(
    "executor",
    [InlineExecutor, lambda: ProcessExecutor(1), _dask_executor],
    ids=["inline", "pool", "dask"],
)
def test_a_full_disk_in_an_evaluation_stops_the_run_instead_of_failing_the_point(executor):
    ex = executor()
    try:
        h = ex.submit(WritesAFile(), {"x": 0.5})
        with pytest.raises(OSError) as e:
            ex.wait_any([h])
    finally:
        ex.shutdown()
    assert e.value.errno == errno.ENOSPC and e.value.filename == "/dev/full"
    # any other error is the evaluation's own: a failed evaluation, the run goes on
    ev = evaluate(WritesAFile("/no/such/dir/out.txt"), {"x": 0.5})
    assert ev.status == "failed" and "No such file or directory" in ev.error


def test_a_disk_full_in_evaluate_s_checkpoint_is_one_line_and_the_run_continues(
    ib_cache, tmp_path, monkeypatch
):
    out = tmp_path / "ev"
    argv = ["evaluate", "--A", "0.5", "--k", "0.5", "--resolution", "quick", "--t-skip"]
    argv += ["0.05", "--t-end", "0.1", "--checkpoint-every", "1e-9", "--quiet", "--json"]
    argv += ["--out", str(out), "--cache-dir", ib_cache]
    disk = FillingAtCheckpoint(0, where="/.checkpoint.npz.")
    monkeypatch.setattr(durable, "os", disk)
    r = CliRunner().invoke(main, argv)
    monkeypatch.undo()
    assert disk.full and r.exit_code == 1, (r.exit_code, r.output[-500:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-800:]
    assert lines[0].startswith(f"error: cannot write {out}/checkpoint.npz: No space left")
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.npz"]
    step = int(np.load(out / "checkpoint.npz")["step"])
    assert 0 < step < 9
    r = CliRunner().invoke(main, argv)
    assert r.exit_code == 0, r.output[-500:]
    assert f"continued from the checkpoint at step {step}" in r.stdout
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert not (out / "checkpoint.npz").exists()
    forces = np.loadtxt(out / "forces.csv", delimiter=",", skiprows=1)
    assert forces.shape == (res["steps"], 4) and np.all(np.diff(forces[:, 0]) > 0)
