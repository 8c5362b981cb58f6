"""The evaluation history: one CSV row per finished evaluation, appended and fsynced
at once so that nothing finished is lost on a crash; a torn last line (a crash while
writing) is dropped on read. Any other damage (bytes that are not UTF-8, a row with
the wrong number of fields, a field that does not parse) raises
:class:`HistoryDamaged`, whose message names the file and the line."""

from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path

from .durable import append_durable, write_atomic
from .exits import ConfigError

FIXED = ("id", "phase", "iteration")
TAIL = ("wall_s", "started", "finished", "error", "info")


class HistoryDamaged(ConfigError):
    """history.csv cannot be read as spanbo wrote it; one line naming the file."""


RESULT = ("objective", "status", "member")
FIDELITY = "fidelity"  # the level's name, in multi-fidelity campaigns
PHASES = ("initial", "bo")
MF_PHASES = (*PHASES, "final")  # final: the top-level posterior mean's argmax


def is_reserved(name: str) -> bool:
    """A name a design variable may not take: it is, or may become, a history column
    (or, ``fidelity``, a command template's placeholder)."""
    return name in (*FIXED, *RESULT, FIDELITY, *TAIL) or name.startswith(("p_", "G_"))


def columns(names, members, fidelity: bool = False) -> list[str]:
    """The history's columns; ``fidelity`` adds the level column after ``member``."""
    return [
        *FIXED,
        *names,
        *RESULT,
        *([FIDELITY] if fidelity else []),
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
        append_durable(self.path, text.encode())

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

    def rewrite(self, rows: list[dict]) -> None:
        """Replace the whole file by the header and ``rows``, atomically."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(self.cols)
        for row in rows:
            w.writerow([_fmt(row.get(c)) for c in self.cols])
        write_atomic(self.path, lambda f: f.write(buf.getvalue()))

    def read(self) -> list[dict[str, str]]:
        """All complete rows, as strings (a torn last line is ignored)."""
        return read_rows(self.path)


def read_rows(path: str | Path) -> list[dict[str, str]]:
    """Every complete row, as strings; a torn last line (no newline yet) is ignored.
    Raises :class:`HistoryDamaged` for anything else that is not as written."""
    path = Path(path)
    if not path.exists():
        return []
    data = path.read_bytes()
    if data and not data.endswith(b"\n"):
        data = data[: data.rfind(b"\n") + 1]
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise HistoryDamaged(f"{path}: line {line}: bytes that are not UTF-8 text") from None
    if "\0" in text:
        line = text[: text.index("\0")].count("\n") + 1
        raise HistoryDamaged(f"{path}: line {line}: a NUL byte") from None
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader, None)
        if header is None:
            return []
        rows = []
        for fields_ in reader:
            if len(fields_) != len(header):
                raise HistoryDamaged(
                    f"{path}: line {reader.line_num}: {len(fields_)} fields where the header "
                    f"has {len(header)}"
                )
            rows.append(dict(zip(header, fields_, strict=True)))
    except csv.Error as e:
        raise HistoryDamaged(f"{path}: line {reader.line_num}: {e}") from None
    return rows


def check_rows(path: str | Path, rows: list[dict[str, str]], cols: list[str]) -> None:
    """Raise :class:`HistoryDamaged` unless ``rows`` have exactly the columns ``cols``
    and their fields parse: integer ids (each once), finite design variables, a status
    of ok (with a finite objective) or failed, numbers or nothing in the numeric
    columns, JSON or nothing in ``info``. Line numbers count the header as line 1."""
    if rows and list(rows[0]) != list(cols):
        raise HistoryDamaged(f"{path}: line 1: the header is not this run's columns")
    variables = cols[len(FIXED) : cols.index("objective")]
    optional = [c for c in cols if c.startswith(("p_", "G_"))] + ["wall_s"]
    seen: set[int] = set()
    phases = MF_PHASES if FIDELITY in cols else PHASES
    for line, r in enumerate(rows, start=2):

        def bad(what: str, line=line) -> HistoryDamaged:
            return HistoryDamaged(f"{path}: line {line}: {what}")

        try:
            rid, _ = int(r["id"]), int(r["iteration"])
        except ValueError:
            raise bad("id or iteration is not an integer") from None
        if rid in seen:
            raise bad(f"evaluation {rid} appears twice")
        seen.add(rid)
        if r["status"] not in ("ok", "failed"):
            raise bad(f"status {r['status'][:40]!r} is neither ok nor failed")
        if r["phase"] not in phases:
            raise bad(f"phase {r['phase'][:40]!r} is neither " + " nor ".join(phases))
        must = variables + (["objective"] if r["status"] == "ok" else [])
        for c in must + optional + ["objective"]:
            v = r[c]
            if v == "" and c not in must:
                continue
            try:
                f = float(v)
            except ValueError:
                raise bad(f"{c} {v[:40]!r} is not a number") from None
            if c in must and not math.isfinite(f):
                raise bad(f"{c} {v[:40]!r} is not finite")
        if r["info"]:
            try:
                json.loads(r["info"])
            except ValueError:
                raise bad("info is not JSON") from None


def as_float(v: str) -> float | None:
    return None if v in ("", None) else float(v)


def parse_info(v: str) -> dict:
    return json.loads(v) if v else {}
