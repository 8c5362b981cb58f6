"""A disk that fills up mid-run: one line naming the file, nothing written before it
lost, no temporary file left behind, and the same command, once there is room again,
resumes to the history an uninterrupted run writes."""

import errno
import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner

from spanbo import durable
from spanbo.cli import main
from spanbo.history import read_rows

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


@pytest.mark.parametrize("fraction", [0.3, 0.7])
def test_a_disk_full_mid_run_is_one_line_and_the_run_resumes(
    reference, tmp_path, monkeypatch, fraction
):
    cfg, expected, fsyncs = reference
    assert len(expected) == 8
    out = tmp_path / "run"
    disk = FillingDisk(room=int(fraction * fsyncs))
    monkeypatch.setattr(durable, "os", disk)
    r = optimize(cfg, out)
    monkeypatch.undo()
    assert disk.full and r.exit_code == 1, (r.exit_code, r.output[-500:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr[-800:]
    assert lines[0].startswith(f"error: cannot write {out}/"), lines[0]
    assert "No space left on device" in lines[0] and "run the same command again" in lines[0]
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
