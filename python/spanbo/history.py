"""The evaluation history: one CSV row per finished evaluation, appended and fsynced
at once so that nothing finished is lost on a crash; a torn last line (a crash while
writing) is dropped on read."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

FIXED = ("id", "phase", "iteration")
TAIL = ("wall_s", "started", "finished", "error", "info")


def columns(names, members) -> list[str]:
    return [
        *FIXED,
        *names,
        "objective",
        "status",
        "member",
        *[f"p_{m}" for m in members],
        *[f"G_{m}" for m in members],
        *TAIL,
    ]


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


class History:
    """Append-only CSV at ``path`` with the given columns."""

    def __init__(self, path: str | Path, cols: list[str]):
        self.path = Path(path)
        self.cols = list(cols)

    def _ensure_header(self) -> None:
        if not self.path.exists() or self.path.stat().st_size == 0:
            self._append_text(",".join(self.cols) + "\n")

    def _append_text(self, text: str) -> None:
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, text.encode())
            os.fsync(fd)
        finally:
            os.close(fd)

    def repair(self) -> int:
        """Drop a torn last line left by a crash; returns the bytes dropped."""
        if not self.path.exists():
            return 0
        data = self.path.read_bytes()
        if not data or data.endswith(b"\n"):
            return 0
        keep = data[: data.rfind(b"\n") + 1]
        with open(self.path, "r+b") as f:
            f.truncate(len(keep))
            f.flush()
            os.fsync(f.fileno())
        return len(data) - len(keep)

    def append(self, row: dict) -> None:
        """Write one row (missing columns empty) and fsync it."""
        self._ensure_header()
        unknown = set(row) - set(self.cols)
        if unknown:
            raise KeyError(f"unknown history columns: {sorted(unknown)}")
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerow([_fmt(row.get(c)) for c in self.cols])
        self._append_text(buf.getvalue())

    def read(self) -> list[dict[str, str]]:
        """All complete rows, as strings (a torn last line is ignored)."""
        return read_rows(self.path)


def read_rows(path: str | Path) -> list[dict[str, str]]:
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.DictReader(io.StringIO(text)))
    return [r for r in rows if None not in r and all(v is not None for v in r.values())]


def as_float(v: str) -> float | None:
    return None if v in ("", None) else float(v)


def parse_info(v: str) -> dict:
    return json.loads(v) if v else {}
