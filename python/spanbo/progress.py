"""Progress of the evaluations in flight, shared through the run directory.

An evaluation in flight keeps ``DIR/progress/<id>.json`` (:class:`ProgressFile`):
when it started and, for an objective that reports steps (the plate: the solver's
time steps), the step, the steps in all, the simulated time and the rate measured in
this session. The file is replaced whole (temporary file and rename), at most every
``PROGRESS_WRITE_S`` seconds, and removed when the evaluation ends; the driver removes
what a dead worker left. Readers are the driver (:class:`Board`: one line per
evaluation in flight under the run's bar, or a periodic line in a log) and `spanbo
report`; both draw the same line (:func:`meter`). A worker that cannot write there (a
Dask worker without the run directory on its file system) writes nothing, and the
driver shows how long the evaluation has run.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

from tqdm import tqdm

from . import defaults
from .defaults import PROGRESS_STALE_S, PROGRESS_WRITE_S

DIR_NAME = "progress"
BAR_FORMAT = "{l_bar}{bar}| {n_fmt}/{total_fmt} steps [{elapsed}<{remaining}, {rate_fmt}{postfix}]"


def path_of(directory: str | Path, eid: int) -> Path:
    return Path(directory) / f"{eid}.json"


class ProgressFile:
    """The progress of one evaluation, written by whatever runs it. Call it as a
    solver progress callback, ``pf(steps_done, total_steps, info)``; ``close()``
    removes the file. Never raises: progress must not fail an evaluation."""

    def __init__(self, path: str | Path, every_s: float = PROGRESS_WRITE_S):
        self.path = Path(path)
        self.every_s = float(every_s)
        self.started = time.time()
        self._rec = {"pid": os.getpid(), "started": self.started}
        self._last = -float("inf")
        self._base: tuple[float, int] | None = None  # (time, step) the rate counts from
        self._write()
        self._last = -float("inf")  # the first step is written at once too

    def __call__(self, done: int, total: int, info: dict) -> None:
        now = time.time()
        if self._base is None or info.get("resumed"):
            self._base = (now, int(done))
        t0, s0 = self._base
        rate = (done - s0) / (now - t0) if done > s0 and now > t0 else None
        self._rec.update(step=int(done), total=int(total), rate=rate, time=info.get("time"))
        if now - self._last >= self.every_s or done >= total:
            self._write()

    def _write(self) -> None:
        self._last = time.time()
        rec = dict(self._rec, updated=self._last)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            tmp.write_text(json.dumps(rec))
            os.replace(tmp, self.path)
        except OSError:
            pass

    def close(self) -> None:
        try:
            self.path.unlink(missing_ok=True)
        except OSError:
            pass


def read(path: str | Path) -> dict | None:
    """A progress record, or None (no file, or one being replaced)."""
    try:
        rec = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def clear(directory: str | Path) -> None:
    """Remove every progress file (by the driver that holds the run's lock)."""
    d = Path(directory)
    if d.is_dir():
        for f in d.iterdir():
            f.unlink(missing_ok=True)


def meter(label: str, rec: dict | None, since: float, now: float | None = None, **fmt) -> str:
    """One line for an evaluation in flight: a bar over its steps with the time left
    (at the rate its worker measured), or how long it has run. ``since``: when the
    driver handed it out (used without a record). ``fmt``: tqdm.format_meter options
    (``ncols``, ``ascii``)."""
    now = time.time() if now is None else now
    started = float(rec.get("started", since)) if rec else since
    elapsed = max(0.0, now - started)
    note = ""
    if rec and now - float(rec.get("updated", now)) > PROGRESS_STALE_S:
        note = f"no update for {tqdm.format_interval(now - float(rec['updated']))}"
    if rec and rec.get("total"):
        post = [f"t = {rec['time']:.2f}"] if rec.get("time") is not None else []
        post += [note] if note else []
        return tqdm.format_meter(
            int(rec["step"]),
            int(rec["total"]),
            elapsed,
            prefix=label,
            unit=" step",
            rate=rec.get("rate"),
            postfix=", ".join(post) or None,
            bar_format=BAR_FORMAT,
            **fmt,
        )
    return f"{label}: running {tqdm.format_interval(elapsed)}" + (f" ({note})" if note else "")


class Board:
    """The driver's view of the evaluations in flight, redrawn every
    ``PROGRESS_POLL_S`` seconds by a thread of its own, so it moves while the driver
    itself waits or evaluates. On a terminal, one tqdm line per evaluation under the
    run's bar; otherwise (a log file) one plain line per evaluation every ``log_s``
    seconds, prefixed ``progress:`` (defaults.py's PROGRESS_POLL_S, PROGRESS_LOG_S)."""

    def __init__(
        self,
        directory: Path | None,
        file=None,
        tty: bool | None = None,
        log_s: float | None = None,
        poll_s: float | None = None,
    ):
        self.directory = Path(directory) if directory is not None else None
        self.file = file or sys.stderr
        self.tty = self.file.isatty() if tty is None else tty
        self.log_s = float(defaults.PROGRESS_LOG_S if log_s is None else log_s)
        self.poll_s = float(defaults.PROGRESS_POLL_S if poll_s is None else poll_s)
        self._lock = threading.Lock()
        self._items: dict[int, tuple[str, float]] = {}  # id -> (label, handed out at)
        self._bars: dict = {}
        self._last_log = time.time()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> Board:
        self._thread = threading.Thread(target=self._loop, name="spanbo-progress", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        with self._lock:
            for bar in self._bars.values():
                bar.close()
            self._bars.clear()
            self._items.clear()

    def add(self, eid: int, label: str) -> None:
        with self._lock:
            self._items[eid] = (label, time.time())

    def remove(self, eid: int) -> None:
        with self._lock:
            self._items.pop(eid, None)
            bar = self._bars.pop(eid, None)
            if bar is not None:
                bar.close()

    def _loop(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                self.refresh()
            except Exception:  # noqa: BLE001 - the display must never stop the run
                pass

    def lines(self, **fmt) -> list[tuple[int, str]]:
        now = time.time()
        out = []
        for eid, (label, since) in sorted(self._items.items()):
            rec = read(path_of(self.directory, eid)) if self.directory else None
            out.append((eid, meter(label, rec, since, now, **fmt)))
        return out

    def refresh(self) -> None:
        with self._lock:
            if self.tty:
                for eid, line in self.lines(ncols=_columns(self.file)):
                    bar = self._bars.get(eid)
                    if bar is None:
                        bar = self._bars[eid] = tqdm(
                            total=0, bar_format="{desc}", leave=False, file=self.file
                        )
                    bar.set_description_str(line, refresh=True)
            elif time.time() - self._last_log >= self.log_s:
                self._last_log = time.time()
                for _, line in self.lines(ncols=100, ascii=True):
                    print(f"progress: {line}", file=self.file, flush=True)


def _columns(file) -> int:
    try:
        return max(40, os.get_terminal_size(file.fileno()).columns - 1)
    except (OSError, ValueError, AttributeError):
        return 100


def label(x: dict) -> str:
    """A point as the progress lines name it: ``A=0.836 k=0.557``."""
    return " ".join(f"{k}={v:.4g}" for k, v in x.items())


class Feed:
    """The driver's side of a campaign's progress, one for the single- and the
    multi-fidelity campaign: the bar of evaluations done (on a terminal only), the
    progress directory the workers write to (the run's, or a temporary one without a
    run directory) and the :class:`Board` of the evaluations in flight. Off
    (``enabled`` false), it hands out no progress file and draws nothing.

    Use as a context manager around the campaign's loop: ``submitted(id, label)``
    when an evaluation is handed out (the path its worker writes to, or None),
    ``arrived(id)`` when it comes back (its file gone: its worker removes it, unless
    the worker died)."""

    def __init__(
        self, directory: Path | None, enabled: bool, total: int | None = None, initial: int = 0
    ):
        self.enabled = bool(enabled)
        self.directory = Path(directory).resolve() if directory is not None else None
        self.total, self.initial = total, int(initial)
        self.bar = None
        self._board: Board | None = None
        self._tmp = None

    def __enter__(self) -> Feed:
        if self.enabled:
            self.bar = tqdm(
                total=self.total,
                initial=self.initial,
                unit="eval",
                dynamic_ncols=True,
                file=sys.stderr,
                leave=False,
                disable=None,  # no bar when stderr is not a terminal
            )
            if self.directory is None:  # no run directory: the files live meanwhile
                self._tmp = tempfile.TemporaryDirectory(prefix="spanbo-progress-")
                self.directory = Path(self._tmp.name)
            self._board = Board(self.directory, file=sys.stderr).start()
        if self.directory is not None:
            self.directory.mkdir(parents=True, exist_ok=True)
        return self

    def __exit__(self, *exc) -> None:
        if self._board is not None:
            self._board.stop()
            self._board = None
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None
            self.directory = None

    def submitted(self, eid: int, label: str) -> str | None:
        if self._board is not None:
            self._board.add(eid, label)
        return str(path_of(self.directory, eid)) if self.directory is not None else None

    def arrived(self, eid: int) -> None:
        if self._board is not None:
            self._board.remove(eid)
        if self.directory is not None:
            path_of(self.directory, eid).unlink(missing_ok=True)


def live_line(directory: Path, eid: int, now: float) -> tuple[dict | None, str | None]:
    """`spanbo report`'s second line for an evaluation in flight: its progress record
    and meter, or (None, None) without a progress file."""
    rec = read(path_of(directory, eid))
    if rec is None:
        return None, None
    since = float(rec.get("started", now))
    return rec, meter(f"#{eid}", rec, since, now, ncols=100)
