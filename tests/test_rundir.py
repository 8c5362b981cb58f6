"""The run directory: one driver at a time (its lock), and damaged files either repaired
so that history.csv and state.json agree, or refused in one line naming the file."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ENV = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
TIMING = ("wall_s", "started", "finished", "error", "info")

FAST = (
    "seed = 3\n[design]\ninitial = 6\n[optimizer]\niterations = 3\nraw_samples = 64\n"
    "restarts = 1\n[plots]\nenabled = false\n"
)


def gated(tmp_path) -> tuple[Path, Path]:
    """A config whose every evaluation waits until the file ``go`` exists, so that a
    test decides when a driver may go on however slowly processes start; and ``go``."""
    go = tmp_path / "go"
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        "seed = 3\n[objective]\nkind = 'command'\nshell = true\n"
        f"command = 'while [ ! -e {go} ]; do sleep 0.02; done; "
        f'{sys.executable} -S -c "print({{x1}} - {{x2}} ** 2)"\'\n'
        "[variables]\nx1 = [-1.0, 1.0]\nx2 = [-1.0, 1.0]\n"
        "[design]\ninitial = 4\n[optimizer]\niterations = 1\nraw_samples = 64\nrestarts = 1\n"
        "[plots]\nenabled = false\n"
    )
    return cfg, go


def driver(cfg, out, **kw):
    return subprocess.Popen(
        [sys.executable, "-m", "spanbo.cli", "optimize", str(cfg), "--out", str(out), "--quiet"],
        env=ENV,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


class _Run:
    def __init__(self, r):
        self.returncode, self.stdout, self.stderr = r.exit_code, r.stdout, r.stderr


def spanbo(*args):
    """The command line, in this process (fast): exit code, stdout and stderr."""
    from click.testing import CliRunner

    from spanbo.cli import main

    return _Run(CliRunner().invoke(main, [str(a) for a in args]))


def spanbo_process(*args):
    return subprocess.run(
        [sys.executable, "-m", "spanbo.cli", *map(str, args)],
        env=ENV,
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        timeout=120,
    )


def rows(d: Path):
    from spanbo.history import read_rows

    return read_rows(d / "history.csv")


def agree(d: Path) -> bool:
    """history.csv holds exactly the evaluations of state.json, with their values."""
    st = json.loads((d / "state.json").read_text())
    hist = {int(r["id"]): r for r in rows(d)}
    obs = {o["id"]: o for o in st["observations"]}
    return set(hist) == set(obs) and all(
        (float(hist[i]["objective"]) if hist[i]["objective"] else None) == o["value"]
        for i, o in obs.items()
    )


def files(d: Path) -> dict:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    base = tmp_path_factory.mktemp("finished")
    (base / "c.toml").write_text(FAST)
    p = spanbo("optimize", base / "c.toml", "--out", base / "run", "--quiet")
    assert p.returncode == 0, p.stderr
    return base


def copy(finished, tmp_path) -> Path:
    shutil.copytree(finished / "run", tmp_path / "run")
    return tmp_path / "run"


# -- the lock --------------------------------------------------------------------------
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="flock")
def test_two_drivers_started_together_the_second_is_refused(tmp_path):
    cfg, go = gated(tmp_path)
    out = tmp_path / "run"
    a, b = driver(cfg, out), driver(cfg, out)
    deadline = time.time() + 120
    while time.time() < deadline and a.poll() is None and b.poll() is None:
        time.sleep(0.05)
    go.touch()  # one driver was refused; the other may now evaluate
    (_, ae), (_, be) = a.communicate(timeout=120), b.communicate(timeout=120)
    codes = sorted([a.returncode, b.returncode])
    assert codes == [0, 2], (ae, be)
    winner, err = (a, be) if a.returncode == 0 else (b, ae)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err
    assert lines[0].startswith("error: --out:") and f"process {winner.pid}" in lines[0]
    ids = [int(r["id"]) for r in rows(out)]
    assert ids == list(range(5))  # every evaluation once
    assert agree(out)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="flock")
def test_a_resubmitted_driver_takes_the_lock_of_a_killed_one_and_resumes(tmp_path):
    cfg, go = gated(tmp_path)
    out = tmp_path / "run"
    go.touch()
    first = driver(cfg, out)
    deadline = time.time() + 120
    while time.time() < deadline and len(rows(out) if (out / "history.csv").exists() else []) < 2:
        time.sleep(0.02)
    go.unlink()  # the first driver's next evaluations wait
    # while it runs, a second driver is refused and the history is left as it is
    before = (out / "history.csv").read_bytes()
    refused = spanbo_process("optimize", cfg, "--out", out, "--quiet")
    assert refused.returncode == 2 and f"in use by process {first.pid}" in refused.stderr
    # (the first driver may have finished the evaluation that passed the gate)
    assert (out / "history.csv").read_bytes().startswith(before)
    first.send_signal(signal.SIGKILL)
    first.wait()
    assert len(rows(out)) < 5
    go.touch()
    again = spanbo("optimize", cfg, "--out", out, "--quiet")
    assert again.returncode == 0, again.stderr
    assert [int(r["id"]) for r in rows(out)] == list(range(5)) and agree(out)


# -- damaged files ---------------------------------------------------------------------
def _drop_lines(d, *numbers):  # 1-based line numbers, the header is line 1
    lines = (d / "history.csv").read_bytes().splitlines(keepends=True)
    (d / "history.csv").write_bytes(b"".join(x for i, x in enumerate(lines, 1) if i not in numbers))


@pytest.mark.parametrize(
    "damage, lost",
    [
        (lambda d: _drop_lines(d, 5), [3]),  # a line from the middle
        (lambda d: _drop_lines(d, 4, 5, 6, 7, 8), [2, 3, 4, 5, 6]),  # five rows
        (lambda d: _drop_lines(d, 10), [8]),  # the last complete row
    ],
    ids=["middle-line", "five-rows", "last-row"],
)
def test_lost_history_rows_are_rebuilt_from_the_state(finished, tmp_path, damage, lost):
    d = copy(finished, tmp_path)
    original = {int(r["id"]): r for r in rows(d)}
    damage(d)
    assert not agree(d)
    rep = spanbo("report", d)
    assert rep.returncode == 2 and "history.csv" in rep.stderr and "missing" in rep.stderr
    assert len(rep.stderr.strip().splitlines()) == 1
    p = spanbo("optimize", finished / "c.toml", "--out", d, "--quiet")
    assert p.returncode == 0, p.stderr
    assert "rebuilt the rows of" in p.stderr
    assert agree(d)
    back = {int(r["id"]): r for r in rows(d)}
    assert list(back) == list(original)  # in the order they finished
    for i in lost:  # all but timing, error text and info is recovered
        keep = [c for c in original[i] if c not in TIMING]
        assert [back[i][c] for c in keep] == [original[i][c] for c in keep]
    assert spanbo("report", d).returncode == 0


def _set_field(d, line, col, value):
    import csv
    import io

    text = (d / "history.csv").read_text()
    table = list(csv.reader(io.StringIO(text)))
    table[line - 1][table[0].index(col)] = value
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(table)
    (d / "history.csv").write_text(buf.getvalue())


def _binary(d):
    data = (d / "history.csv").read_bytes()
    at = data.index(b"\n", 200) + 5
    (d / "history.csv").write_bytes(data[:at] + b"\xff\xfe\x00\x81" + data[at + 4 :])


@pytest.mark.parametrize(
    "damage, file, needle",
    [
        (lambda d: _set_field(d, 4, "objective", "abc"), "history.csv", "line 4: objective"),
        (lambda d: _set_field(d, 3, "x1", "nan"), "history.csv", "line 3: x1"),
        (lambda d: _set_field(d, 6, "status", "okay"), "history.csv", "line 6: status"),
        (lambda d: _set_field(d, 5, "id", "x"), "history.csv", "line 5: id"),
        (lambda d: _set_field(d, 5, "id", "2"), "history.csv", "appears twice"),
        (lambda d: _set_field(d, 7, "objective", "0.125"), "history.csv", "differs from"),
        (lambda d: _set_field(d, 7, "info", "{not json"), "history.csv", "line 7: info"),
        (_binary, "history.csv", "not UTF-8"),
        (lambda d: (d / "history.csv").write_text("a,b\n1,2,3\n"), "history.csv", "line 2"),
        (lambda d: (d / "state.json").write_text("{}"), "state.json", "damaged"),
        (lambda d: (d / "state.json").write_text("[1, 2]"), "state.json", "holds a list"),
        (lambda d: (d / "state.json").write_text('{"vers'), "state.json", "damaged"),
        (lambda d: (d / "run.json").write_text("[]"), "run.json", "holds a list"),
    ],
    ids=[
        "objective-text",
        "x-nan",
        "status",
        "id-text",
        "id-twice",
        "value-changed",
        "info",
        "binary",
        "fields",
        "state-empty",
        "state-list",
        "state-torn",
        "run-list",
    ],
)
def test_damaged_files_are_refused_in_one_line_naming_the_file(
    finished, tmp_path, damage, file, needle
):
    d = copy(finished, tmp_path)
    damage(d)
    before = files(d)
    for args in (["optimize", finished / "c.toml", "--out", d, "--quiet"], ["report", d]):
        p = spanbo(*args)
        lines = p.stderr.strip().splitlines()
        assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
        assert lines[0].startswith(f"error: {d / file}") and needle in lines[0], lines[0]
        assert files(d) == before


def test_stale_temporary_files_are_removed_on_start(finished, tmp_path):
    d = copy(finished, tmp_path)
    stale = [d / ".state.json.999999.tmp", d / ".history.csv.4242.tmp"]
    for f in stale:
        f.write_text('{"half')
    p = spanbo("optimize", finished / "c.toml", "--out", d, "--quiet")
    assert p.returncode == 0, p.stderr
    assert not any(f.exists() for f in stale)
    assert agree(d)
