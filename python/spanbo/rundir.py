"""The run directory: its files, taking it (the lock, the checks, what interrupted
writes left), the record of each session (run.json), and reading a run back.

  config.toml   the fully resolved configuration (every key, defaults included)
  run.json      versions, host, command line and start times
  state.json    the optimiser's state, rewritten atomically after every ask and tell
  history.csv   one row per finished evaluation (append + fsync)
  result.json   the final summary
  figures/      PNG figures
  progress/     one file per evaluation in flight (progress.py)
  .lock         held by the driver while it runs (runlock.py): one driver per directory

A damaged directory is repaired from what is intact or refused in one line naming the
file (:func:`reconcile`); history.csv and state.json never silently disagree.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from .acquisition import portfolio
from .config import Config, ConfigError, from_dict, incompatibilities, to_toml
from .durable import is_temporary, write_atomic
from .history import History, HistoryDamaged, as_float, check_rows, columns, read_rows
from .loop import STATE_VERSION
from .objectives import make_objective
from .progress import DIR_NAME as PROGRESS_DIR
from .progress import clear as clear_progress
from .progress import live_line
from .provenance import cpu_model, host, now, versions
from .runlock import LOCK_NAME, Locked, RunLock


def write_text(path: Path, text: str) -> None:
    """``path`` replaced whole by ``text`` (atomically: a reader sees the old or the new)."""
    write_atomic(path, lambda f: f.write(text))


class RunDir:
    """The files of one run."""

    def __init__(self, path: Path):
        self.path = path
        self.config = path / "config.toml"
        self.run = path / "run.json"
        self.state = path / "state.json"
        self.history = path / "history.csv"
        self.result = path / "result.json"
        self.figures = path / "figures"
        self.progress = path / PROGRESS_DIR
        self.lock = RunLock(path)

    def prepare(self, cfg: Config) -> dict | None:
        """Create the directory, take its lock, remove what interrupted writes left,
        and check that an existing one holds a compatible run. Returns the stored
        optimiser state to resume from, or None for a new run. Raises ConfigError
        (nothing written but the directory and its lock file) when it cannot be used."""
        p = self.path
        if p.exists() and not p.is_dir():
            raise ConfigError(f"--out: {p} exists and is not a directory")
        # a run that stopped before its first state was written left only these behind
        own = {
            "config.toml",
            "run.json",
            "ib-cache",
            "checkpoints",
            "figures",
            "dask-logs",
            PROGRESS_DIR,
            LOCK_NAME,
        }
        if (
            p.exists()
            and not self.state.exists()
            and any(f.name not in own and not is_temporary(f.name) for f in p.iterdir())
        ):
            raise ConfigError(f"--out: {p} is not empty and holds no spanbo run")
        try:
            p.mkdir(parents=True, exist_ok=True)
            self.lock.acquire()
        except Locked as e:
            raise ConfigError(f"--out: {e}") from None
        except OSError as e:
            raise ConfigError(f"--out: cannot write to {p} ({e.strerror or e})") from None
        for f in p.iterdir():
            if is_temporary(f.name):  # the holder of the lock is the only writer
                f.unlink(missing_ok=True)
        clear_progress(self.progress)  # of evaluations that died with an earlier driver
        if not self.state.exists():
            return None
        old = read_json(self.run, dict)
        if not isinstance(old.get("config"), dict):
            raise ConfigError(f"{self.run}: damaged (no configuration)")
        state = read_state(self.state)
        diff = incompatibilities(old["config"], cfg.to_dict())
        if diff:
            raise ConfigError(
                f"--out: {p} holds a run with another configuration; changed: " + "; ".join(diff)
            )
        return state

    def open(self, cfg: Config, resume, save) -> None:
        """Take the directory for a driver: :meth:`prepare`, ``resume(state)`` when it
        holds a run, the session's record, ``save()``; the lock is released if any of
        it fails, so a refused driver leaves the directory to the next one."""
        try:
            state = self.prepare(cfg)
            if state is not None:
                resume(state)
            self.write_meta(cfg, resumed=state is not None)
            save()
        except BaseException:
            self.lock.release()
            raise

    def sessions(self) -> list[dict]:
        """The sessions run.json records (each with its start, host and CPU), oldest
        first; none before the first."""
        if not self.run.exists():
            return []
        sessions = read_json(self.run, dict).get("sessions", [])
        return [s for s in sessions if isinstance(s, dict)] if isinstance(sessions, list) else []

    def write_meta(self, cfg: Config, resumed: bool) -> None:
        meta = {}
        if self.run.exists():
            meta = read_json(self.run, dict)
        meta.setdefault("created", now())
        meta.setdefault("sessions", []).append(
            {
                "started": now(),
                "resumed": resumed,
                "argv": sys.argv,
                "host": host(),
                "cpu": cpu_model(),
                "versions": versions(),
            }
        )
        meta["config"] = cfg.to_dict()
        write_text(self.run, json.dumps(meta, indent=1))
        write_text(self.config, to_toml(cfg))


def read_json(path: Path, kind: type):
    """A JSON file that must hold a ``kind`` (dict or list), or one ConfigError line."""
    try:
        value = json.loads(path.read_bytes().decode("utf-8"))
    except (OSError, ValueError) as e:
        raise ConfigError(f"{path}: damaged ({type(e).__name__}: {str(e)[:80]})") from None
    if not isinstance(value, kind):
        raise ConfigError(f"{path}: damaged (holds a {type(value).__name__}, not an object)")
    return value


STATE_KEYS = (
    "initial",
    "issued_initial",
    "iteration",
    "next_id",
    "observations",
    "pending",
    "done",
    "hedge",
)


def read_state(path: Path) -> dict:
    """state.json, checked to be an optimiser state of this version."""
    st = read_json(path, dict)
    if st.get("version") != STATE_VERSION:
        raise ConfigError(f"{path}: damaged or of another version (version {st.get('version')!r})")
    missing = [k for k in STATE_KEYS if k not in st]
    if missing:
        raise ConfigError(f"{path}: damaged (missing " + ", ".join(missing) + ")")
    for k in ("observations", "pending", "done"):
        if not isinstance(st[k], list) or not all(isinstance(o, dict) for o in st[k]):
            raise ConfigError(f"{path}: damaged ({k} is not a list of records)")
    return st


def _ids(items) -> list[int]:
    return [int(o["id"]) for o in items]


def reconcile(
    rd: RunDir, cols: list[str], state: dict, repair: bool, levels: tuple[str, ...] = ()
) -> list[dict]:
    """The history rows, checked against the optimiser state. Every finished evaluation
    of ``state`` must have its row, equal in point, value and status; a row may be ahead
    of the state only for an evaluation the state holds as pending (its tell was not
    saved). Rows missing from history.csv (lines lost from its middle or end) are
    rebuilt from the state when ``repair`` (their timing, error text and info are
    lost) and the file is rewritten in the order of the state; any other disagreement,
    and any field that does not parse, raises one ConfigError line naming the file.
    ``levels`` (a multi-fidelity run): the level names, whose column is checked and
    rebuilt too."""
    path = rd.history
    rows = read_rows(path)
    check_rows(path, rows, cols)
    names = cols[3 : cols.index("objective")]
    try:
        obs = {int(o["id"]): o for o in state["observations"]}
        done = {int(p["id"]): p for p in state["done"]}
        pending = set(_ids(state["pending"]))
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"{rd.state}: damaged (records without ids)") from None
    by_id = {int(r["id"]): r for r in rows}
    # a reader (not the driver) may see rows of proposals asked after the state it read
    ahead = set() if repair else {i for i in by_id if i >= int(state["next_id"])}
    extra = sorted(set(by_id) - set(obs) - pending - ahead)
    if extra:
        raise HistoryDamaged(
            f"{path}: {_list(extra)} not in {rd.state.name}; the two files are of different runs"
        )
    for i, o in obs.items():
        r = by_id.get(i)
        if r is None:
            continue
        try:
            same = (
                r["status"] == o["status"]
                and [float(r[n]) for n in names] == [float(v) for v in o["x"]]
                and (as_float(r["objective"]) == o["value"] or o["status"] != "ok")
                and (not levels or r["fidelity"] == levels[int(o["level"])])
            )
        except (KeyError, TypeError, ValueError):
            same = False
        if not same:
            raise HistoryDamaged(
                f"{path}: evaluation {i} differs from {rd.state.name} (point, value or status)"
            )
    missing = sorted(set(obs) - set(by_id))
    if not missing:
        return rows
    if not repair or set(missing) - set(done):
        raise HistoryDamaged(
            f"{path}: the rows of {_list(missing)} are missing ({len(obs)} in "
            f"{rd.state.name}); `spanbo optimize` on this directory rebuilds them"
        )
    members = [c[2:] for c in cols if c.startswith("p_")]
    rebuilt = []
    for i in _ids(state["observations"]):
        r = by_id.get(i)
        if r is None:
            r = _rebuilt_row(done[i], obs[i], names, members, cols)
            if levels:
                r["fidelity"] = levels[int(obs[i]["level"])]
        rebuilt.append(r)
    rebuilt += [r for i, r in by_id.items() if i not in obs]  # ahead of the state
    History(path, cols).rewrite(rebuilt)
    print(
        f"{path}: rebuilt the rows of {_list(missing)} from {rd.state.name} "
        "(their timing, error text and info were lost)",
        file=sys.stderr,
    )
    return read_rows(path)


def _list(ids: list[int]) -> str:
    """ "evaluation 3" or "evaluations 3, 7, ..." (at most ten named)."""
    more = f" and {len(ids) - 10} more" if len(ids) > 10 else ""
    return (
        ("evaluation " if len(ids) == 1 else "evaluations ") + ", ".join(map(str, ids[:10])) + more
    )


def _rebuilt_row(p: dict, o: dict, names, members, cols) -> dict:
    row = {c: "" for c in cols}
    row.update(id=str(p["id"]), phase=p["phase"], iteration=str(p["iteration"]))
    row.update({n: repr(float(v)) for n, v in zip(names, o["x"], strict=True)})
    row.update(status=o["status"], objective="" if o["value"] is None else repr(o["value"]))
    if p.get("member") is not None:
        row["member"] = members[p["member"]]
    for pre, key in (("p_", "probabilities"), ("G_", "gains")):
        if p.get(key) is not None:
            row.update({f"{pre}{m}": repr(float(v)) for m, v in zip(members, p[key], strict=True)})
    return row


def load_run(path: str | Path) -> tuple[Config, list[dict], dict]:
    """Read a run directory: its resolved config, history rows and optimiser state."""
    rd = RunDir(Path(path))
    if not rd.state.exists():
        raise ConfigError(f"{path}: not a spanbo run directory (no state.json)")
    meta = read_json(rd.run, dict)
    try:
        cfg = from_dict(meta["config"])
    except (KeyError, ConfigError) as e:
        raise ConfigError(f"{rd.run}: damaged configuration ({e})") from None
    # the state first: a running driver appends a row before it saves the state
    state = read_state(rd.state)
    fid = cfg.fidelity
    cols = columns(cfg.names, [m.name for m in portfolio(cfg.optimizer.portfolio)], fidelity=fid.on)
    return cfg, reconcile(rd, cols, state, repair=False, levels=fid.levels), state


def checkpoints(cfg: Config, path: Path, pending: list[dict]) -> list[dict | None]:
    """The progress saved in the checkpoints of the in-flight plate evaluations
    ``pending`` (state.json's records; a multi-fidelity run's name their level), None
    where there is none."""
    if cfg.objective.kind != "plate" or not pending:
        return [None] * len(pending)
    levels = cfg.fidelity.levels
    out = []
    for p in pending:
        obj = make_objective(cfg, path, levels[p["level"]] if levels else None)
        cp = obj.checkpoint(obj.spec(dict(zip(cfg.names, p["x"], strict=True))))
        out.append(cp.progress() if cp is not None else None)
    return out


def checkpoint_note(prog: dict) -> str:
    """Where an in-flight evaluation's last checkpoint left it (see :func:`checkpoints`)."""
    return (
        f": step {prog['step']}"
        + (f" of {prog['total_steps']}" if "total_steps" in prog else "")
        + f" (t = {prog['time']:.2f}) at its last checkpoint, "
        f"{prog['age_s'] / 60:.0f} min ago"
    )


def in_flight_line(path: Path, eid: int, line: str, prog: dict | None, item: dict) -> str:
    """`spanbo report`'s lines for an evaluation in flight: ``line`` and under it the
    progress its worker is writing (also put in ``item``, the summary's entry), or
    else where its last checkpoint left it."""
    live, meter_line = live_line(Path(path) / PROGRESS_DIR, eid, time.time())
    if live is not None:
        item["progress"] = {k: live.get(k) for k in ("step", "total", "time", "rate")}
        return f"{line}\n  {meter_line}"
    return line + (checkpoint_note(prog) if prog is not None else "")


def summary_array(rows: list[dict], names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ok = [r for r in rows if r["status"] == "ok"]
    x = np.array([[float(r[n]) for n in names] for r in ok]).reshape(len(ok), len(names))
    y = np.array([float(r["objective"]) for r in ok])
    ids = np.array([int(r["id"]) for r in ok])
    return x, y, ids
