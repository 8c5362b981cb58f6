"""A whole optimisation run: objective + optimiser + executor + durable run directory.

The run directory holds
  config.toml   the fully resolved configuration (every key, defaults included)
  run.json      versions, host, command line and start times
  state.json    the optimiser's state, rewritten atomically after every ask and tell
  history.csv   one row per finished evaluation (append + fsync)
  result.json   the final summary
  figures/      PNG figures
  progress/     one file per evaluation in flight (progress.py)
  .lock         held by the driver while it runs (runlock.py): one driver per directory
Running again on the same directory resumes: finished evaluations are never repeated,
evaluations that were in flight are run again, the hedge and the random streams go on.
A damaged directory is repaired from what is intact or refused in one line naming the
file (:func:`reconcile`); history.csv and state.json never silently disagree.
"""

from __future__ import annotations

import json
import platform
import socket
import sys
import time
import traceback
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from . import __version__
from .acquisition import portfolio
from .config import Config, ConfigError, incompatibilities, to_toml
from .durable import is_temporary, write_atomic
from .history import History, HistoryDamaged, as_float, check_rows, columns, read_rows
from .loop import STATE_VERSION, Optimizer, Proposal
from .objectives import ANALYTIC, Command, Evaluation, Objective
from .progress import DIR_NAME as PROGRESS_DIR
from .progress import clear as clear_progress
from .result import Result, record
from .runlock import LOCK_NAME, Locked, RunLock


def make_objective(cfg: Config, out: Path | None = None) -> Objective:
    o = cfg.objective
    if o.kind in ANALYTIC:
        return ANALYTIC[o.kind]()
    if o.kind == "command":
        return Command(
            o.command,
            cfg.names,
            cfg.bounds.tolist(),
            key=o.key,
            timeout=o.timeout or None,
            shell=o.shell,
            workdir=o.workdir or None,
            sense=o.sense,
        )
    if o.kind == "plate":
        from .objectives.plate import Plate

        run = Path(out).resolve() if out is not None else None
        return Plate.from_config(
            o,
            cfg.bounds.tolist(),
            str(run / "ib-cache") if run else None,
            str(run / "checkpoints") if run else None,
        )
    if o.kind == "python":
        raise ConfigError(
            f"objective.kind: 'python' ({o.function}): a campaign of a Python function "
            "runs from Python, which passes the function (spanbo.Campaign, spanbo.maximize)"
        )
    raise ConfigError(f"objective.kind: unknown objective {o.kind!r}")


def evaluate(objective: Objective, x: dict[str, float], progress: str | None = None) -> Evaluation:
    """Run one evaluation; any exception becomes a failed evaluation with its reason.
    ``progress``: the path of its progress file (progress.py), kept while it runs."""
    from .progress import ProgressFile

    t0 = time.time()
    pf = ProgressFile(progress) if progress else None
    try:
        if pf is not None and objective.reports_progress:
            ev = objective(x, progress=pf)
        else:
            ev = objective(x)
    except Exception as e:  # noqa: BLE001 - a failed evaluation must not stop the campaign
        tb = traceback.format_exc(limit=3).strip().splitlines()
        ev = Evaluation.failed(f"{type(e).__name__}: {e}", traceback=" | ".join(tb[-3:]))
    finally:
        if pf is not None:
            pf.close()
    ev.info.setdefault("wall_s", time.time() - t0)
    return ev


def _now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds")


def _write_atomic(path: Path, text: str) -> None:
    write_atomic(path, lambda f: f.write(text))


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"spanbo": __version__, "python": platform.python_version()}
    for pkg in ("numpy", "scipy", "smt", "matplotlib", "click"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            pass
    try:
        from . import _solver

        out["spanbo._solver"] = _solver.__version__
    except ImportError:
        pass
    return out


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

    def write_meta(self, cfg: Config, resumed: bool) -> None:
        meta = {}
        if self.run.exists():
            meta = read_json(self.run, dict)
        meta.setdefault("created", _now())
        meta.setdefault("sessions", []).append(
            {
                "started": _now(),
                "resumed": resumed,
                "argv": sys.argv,
                "host": socket.gethostname(),
                "versions": versions(),
            }
        )
        meta["config"] = cfg.to_dict()
        _write_atomic(self.run, json.dumps(meta, indent=1))
        _write_atomic(self.config, to_toml(cfg))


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


class Campaign:
    """Runs an optimisation, optionally durable in a run directory.

    ``Campaign(cfg, run_dir)`` runs a :class:`Config` (what ``spanbo optimize`` runs).
    ``Campaign(objective, run_dir, bounds=..., n_initial=..., n_iter=..., seed=...,
    workers=..., minimize=..., config=...)`` runs an objective given in Python: a
    callable (of the variables as keyword arguments, or of one dict of them, returning
    a number or an :class:`Evaluation`), an :class:`Objective`, or the name of a
    registered objective ("cosine", "branin", "hartmann3", "hartmann6", "plate",
    "command", ...); the keywords are those of :func:`spanbo.maximize`
    (:func:`spanbo.problem.configure`). ``run_dir``: the run directory (None: nothing
    is written), where an existing run is resumed. :meth:`run` returns a
    :class:`~spanbo.result.Result`. ``progress``: a bar on stderr (when it is a
    terminal); ``echo``: called with one line per finished evaluation."""

    def __init__(
        self,
        cfg,
        run_dir: str | Path | None = None,
        progress: bool = True,
        echo=None,
        **settings,
    ):
        objective = None
        self._where = "--out"  # what the user named the run directory with
        if not isinstance(cfg, Config):
            from .problem import configure

            cfg, objective = configure(cfg, **settings)
            self._where = "run_dir"
        elif settings:
            raise TypeError(
                "Campaign: " + ", ".join(settings) + " only with an objective, not with a Config"
            )
        if run_dir is not None and not isinstance(run_dir, str | Path):
            raise TypeError(f"run_dir: must be a path, got {type(run_dir).__name__}")
        self.cfg = cfg
        self.out = RunDir(Path(run_dir)) if run_dir else None
        self.progress = progress
        self.echo = echo or (lambda line: None)
        self.opt = Optimizer(cfg)
        self.members = [m.name for m in self.opt.members]
        self.cols = columns(cfg.names, self.members)
        self.history = History(self.out.history, self.cols) if self.out else None
        self.objective = objective or make_objective(cfg, self.out.path if self.out else None)
        self.rows: list[dict] = []
        self._started: dict[int, str] = {}
        # finished evaluations not yet told (order = "proposal": an earlier one still
        # runs), kept in state.json so that a resumed run does not evaluate them again
        self._arrived: dict[int, Evaluation] = {}
        self._opened = False
        self._board = None
        self._progress_dir: Path | None = self.out.progress.resolve() if self.out else None

    # -- persistence ---------------------------------------------------------------
    def _save(self) -> None:
        if self.out:
            arrived = [
                {
                    "id": i,
                    "value": ev.value,
                    "status": ev.status,
                    "error": ev.error,
                    "info": ev.info,
                    "started": self._started.get(i, ""),
                }
                for i, ev in sorted(self._arrived.items())
            ]
            state = {**self.opt.state(), "arrived": arrived}
            _write_atomic(self.out.state, json.dumps(state, default=float))

    def _resume(self, state: dict) -> None:
        self.history.repair()
        rows = reconcile(self.out, self.cols, state, repair=True)
        try:
            self.opt.load_state(state)
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ConfigError(f"{self.out.state}: damaged ({type(e).__name__}: {e})") from None
        by_id = {int(r["id"]): r for r in rows}
        for pid in sorted(self.opt.pending):
            r = by_id.get(pid)
            if r is not None:  # finished and recorded, but the tell was not saved
                ev = Evaluation(as_float(r["objective"]), r["status"], r["error"])
                self.opt.tell(pid, ev)
        try:
            for a in state.get("arrived", []):
                if int(a["id"]) in self.opt.pending:
                    ev = Evaluation(a["value"], a["status"], a["error"], dict(a["info"]))
                    self._arrived[int(a["id"])] = ev
                    self._started[int(a["id"])] = a["started"] or _now()
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"{self.out.state}: damaged (arrived: {e})") from None
        self.rows = rows
        self._save()

    def open(self) -> None:
        """Take the run directory (its lock; refused in one ConfigError line while
        another driver holds it), check it, and resume what it holds. Called by
        :meth:`run` when not called before; call it first to refuse an unusable
        directory before an executor is started."""
        if self.out is None or self._opened:
            return
        try:
            state = self.out.prepare(self.cfg)
            if state is not None:
                self._resume(state)
            self.out.write_meta(self.cfg, resumed=state is not None)
            self._save()
        except ConfigError as e:
            self.out.lock.release()
            msg = str(e)
            if msg.startswith("--out: ") and self._where != "--out":
                raise ConfigError(f"{self._where}: {msg[7:]}") from None
            raise
        except BaseException:
            self.out.lock.release()
            raise
        self._opened = True

    # -- the loop ------------------------------------------------------------------
    def _stop_asking(self, t0: float) -> str | None:
        o, opt = self.cfg.optimizer, self.opt
        issued = opt.n_evaluated + len(opt.pending)
        if o.max_evaluations and issued >= o.max_evaluations:
            return "max_evaluations"
        if o.max_wall_s and time.time() - t0 >= o.max_wall_s:
            return "max_wall_s"
        _, best = opt.best()
        if best is not None and best >= o.target:
            return "target"
        if opt.initial_remaining == 0 and opt.iteration >= o.iterations:
            return "iterations"
        if opt.initial_remaining == 0 and not len(opt.data()[1]):
            return "no-data"
        return None

    def total(self) -> int:
        return self.cfg.planned_evaluations

    def _row(self, p: Proposal, ev: Evaluation, started: str) -> dict:
        row = {
            "id": p.id,
            "phase": p.phase,
            "iteration": p.iteration,
            **dict(zip(self.cfg.names, p.x, strict=True)),
            "objective": ev.value,
            "status": ev.status,
            "member": "" if p.member is None else self.members[p.member],
            "wall_s": float(ev.info.pop("wall_s", 0.0)),
            "started": started,
            "finished": _now(),
            "error": ev.error.replace("\n", " | "),
            "info": json.dumps(ev.info, default=float) if ev.info else "",
        }
        if p.probabilities is not None:
            row.update(
                {f"p_{m}": float(v) for m, v in zip(self.members, p.probabilities, strict=True)}
            )
        if p.gains is not None:
            row.update({f"G_{m}": float(v) for m, v in zip(self.members, p.gains, strict=True)})
        return row

    def _finish_one(self, p: Proposal, ev: Evaluation, bar) -> None:
        self._arrived.pop(p.id, None)
        started = self._started.pop(p.id, _now())
        self.opt.tell(p.id, ev)  # sets p.gains for hedged proposals
        row = self._row(p, ev, started)
        if self.history:
            self.history.append(row)
        self._save()
        self.rows.append({k: "" if v is None else str(v) for k, v in row.items()})
        line = self._line(p, ev)
        if bar is not None:
            bar.write(line, file=sys.stdout)
            sys.stdout.flush()  # a log file sees every evaluation as it finishes
            bar.update(1)
        self.echo(line)

    def _line(self, p: Proposal, ev: Evaluation) -> str:
        n = self.opt.n_evaluated
        pt = " ".join(f"{k}={v:+.4f}" for k, v in zip(self.cfg.names, p.x, strict=True))
        _, best = self.opt.best()
        val = f"{ev.value:+.6g}" if ev.status == "ok" else "FAILED"
        tag = f"it {p.iteration:3d}" if p.phase == "bo" else "initial"
        who = self.members[p.member] if p.member is not None else "LHS"
        best_s = f"{best:+.6g}" if best is not None else "-"
        # the evaluation's id (as in history.csv and report, from 0), then how many of
        # the planned evaluations have finished
        line = f"#{p.id:<4d} [{n:4d}/{self.total()}] {tag}  {pt}  f={val}  best={best_s}  {who}"
        if ev.status != "ok":
            line += f"  ({ev.error[:120]})"
        return line

    def run(self, executor=None) -> Result:
        """Run to a stop rule. ``executor`` (see executors.py) runs evaluations; the
        default is the configured one (``executor.workers = 1``: in this process, one
        at a time), started once the run directory is open."""
        from .executors import make_executor

        t0 = time.time()
        try:
            try:
                self.open()
            except BaseException:
                if executor is not None:
                    executor.shutdown()
                raise
            if executor is None:
                executor = make_executor(self.cfg, self.out.path if self.out else None)
            return self._run(executor, t0)
        finally:
            if self.out is not None:
                self.out.lock.release()
                self._opened = False

    def _run(self, executor, t0: float) -> Result:
        bar = None
        tmp_progress = None
        if self.progress:
            from tqdm import tqdm

            from .progress import Board

            bar = tqdm(
                total=max(self.total(), self.opt.n_evaluated),
                initial=self.opt.n_evaluated,
                unit="eval",
                dynamic_ncols=True,
                file=sys.stderr,
                leave=False,
                disable=None,  # no bar when stderr is not a terminal
            )
            if self._progress_dir is None:  # no run directory: the files live meanwhile
                import tempfile

                tmp_progress = tempfile.TemporaryDirectory(prefix="spanbo-progress-")
                self._progress_dir = Path(tmp_progress.name)
            self._board = Board(self._progress_dir, file=sys.stderr).start()
        if self._progress_dir is not None:
            self._progress_dir.mkdir(parents=True, exist_ok=True)
        ordered = self.cfg.executor.order == "proposal"
        # in proposal order a free worker may start an initial-design point before it
        # is due (no result changes it), unless a target could stop the design early:
        # then whether it had started would depend on the timing
        early = not ordered or (self.cfg.optimizer.target == float("inf"))
        cap = executor.capacity
        in_flight: dict = {}  # executor handle -> proposal
        # asked, waiting for a worker: first the proposals that were in flight when a
        # previous driver stopped (run again), then those the schedule asks ahead
        queue = sorted(
            (p for p in self.opt.pending.values() if p.id not in self._arrived),
            key=lambda p: p.id,
        )

        def ask() -> Proposal:
            p = self.opt.ask()
            self._save()
            return p

        def fill() -> None:
            while queue and len(in_flight) < cap:
                p = queue.pop(0)
                in_flight[self._submit(executor, p)] = p
            # a free worker takes the next point: in "arrival" order any, in "proposal"
            # order only an initial-design point (it does not depend on any result)
            while (
                early
                and len(in_flight) < cap
                and (not ordered or self.opt.initial_remaining > 0)
                and self._stop_asking(t0) is None
            ):
                p = ask()
                in_flight[self._submit(executor, p)] = p

        def schedule() -> None:
            # "proposal" order: proposal j is asked right after the result of j - W
            # is told (W = workers), so every proposal sees the same results and the
            # same pending points however long the evaluations take
            while ordered and len(self.opt.pending) < cap and self._stop_asking(t0) is None:
                queue.append(ask())

        try:
            schedule()
            self._tell_ready(ordered, schedule, bar)
            while True:
                schedule()
                fill()
                if not in_flight:
                    break
                for handle, ev in executor.wait_any(list(in_flight)):
                    p = in_flight.pop(handle)
                    self._arrive(p, ev)
                self._tell_ready(ordered, schedule, bar)
        finally:
            if self._board is not None:
                self._board.stop()
                self._board = None
            if bar is not None:
                bar.close()
            executor.shutdown()
            if tmp_progress is not None:
                tmp_progress.cleanup()
                self._progress_dir = None
        if self.opt.initial_remaining == 0 and not len(self.opt.data()[1]):
            obs = self.opt.s.observations
            first = next((r["error"] for r in self.rows if r.get("error")), "")
            where = f"; see {self.out.history}" if self.out else ""
            raise ConfigError(
                f"objective: all {len(obs)} evaluations of the initial design failed"
                + (f", the first with: {first[:300]}" if first else "")
                + where
            )
        return self._result(time.time() - t0)

    def _arrive(self, p: Proposal, ev: Evaluation) -> None:
        """An evaluation came back: off the progress display, its file gone (its worker
        removes it, unless the worker died)."""
        if self._board is not None:
            self._board.remove(p.id)
        if self._progress_dir is not None:
            from .progress import path_of

            path_of(self._progress_dir, p.id).unlink(missing_ok=True)
        self._arrived[p.id] = ev

    def _tell_ready(self, ordered: bool, schedule, bar) -> None:
        """Tell the optimiser what has come back: in "arrival" order all of it; in
        "proposal" order each result once every earlier proposal's is told, the
        proposals due after each tell asked before the next (see ``schedule``)."""
        if not ordered:
            for i in list(self._arrived):
                self._finish_one(self.opt.pending[i], self._arrived[i], bar)
            return
        while self.opt.pending and min(self.opt.pending) in self._arrived:
            i = min(self.opt.pending)
            self._finish_one(self.opt.pending[i], self._arrived[i], bar)
            schedule()
        if self._arrived:
            self._save()  # results waiting for an earlier one survive a crash

    def _submit(self, executor, p: Proposal):
        self._started.setdefault(p.id, _now())
        x = dict(zip(self.cfg.names, p.x, strict=True))
        path = None
        if self._progress_dir is not None:
            from .progress import path_of

            path = str(path_of(self._progress_dir, p.id))
        if self._board is not None:
            pt = " ".join(f"{k}={v:.4g}" for k, v in x.items())
            self._board.add(p.id, f"#{p.id} {pt}")
        return executor.submit(self.objective, x, path)

    def _result(self, wall: float) -> Result:
        names = self.cfg.names
        sign = -1.0 if self.cfg.objective.sense == "min" else 1.0  # the objective's sense
        bx, bv = self.opt.best()
        px = pm = ps = None
        if bv is not None:
            x, pm, ps = self.opt.predicted_optimum()
            px = dict(zip(names, map(float, x), strict=True))
            bv, pm = sign * bv, sign * pm
        failed = sum(1 for o in self.opt.s.observations if o.status != "ok")
        res = Result(
            None if bx is None else dict(zip(names, map(float, bx), strict=True)),
            bv,
            self.opt.n_evaluated,
            failed,
            self.opt.iteration,
            px,
            pm,
            ps,
            wall,
            str(self.out.path) if self.out else None,
            tuple(record({c: r.get(c, "") for c in self.cols}, names, sign) for r in self.rows),
        )
        if self.out:
            _write_atomic(self.out.result, json.dumps(res.to_dict(), indent=1))
            if self.cfg.plots.enabled:
                from .plots import plot_run

                if self.progress:
                    print(f"drawing figures in {self.out.figures} ...", file=sys.stderr, flush=True)
                t0 = time.time()
                paths = plot_run(self.out.path)
                if self.progress:
                    print(
                        f"{len(paths)} figures drawn in {time.time() - t0:.1f} s",
                        file=sys.stderr,
                        flush=True,
                    )
                if self.cfg.plots.flow_picture and bx is not None:
                    self._flow_picture(res)
        return res

    def _flow_picture(self, res: Result) -> None:
        """figures/flow_best.png: the vortex system at the best evaluated point, from
        one more flow simulation of it (a campaign keeps no flow fields; the solver is
        deterministic, so this is the evaluated flow again)."""
        from .defaults import PICTURE_REGION
        from .flow import flow_box
        from .flowpicture import draw_flow
        from .solver import run_plate

        x = ", ".join(f"{k} = {v:.4g}" for k, v in res.best_x.items())
        if self.progress:
            print(f"flow picture: running the best point ({x}) once more", file=sys.stderr)
        spec = self.objective.spec(res.best_x)
        run, sim = run_plate(spec, self.objective.cache_dir)
        self.out.figures.mkdir(parents=True, exist_ok=True)
        pf = "undefined" if run.pf is None else f"{run.pf:.4f}"
        title = f"best point: {x}, PF {pf}"
        draw_flow(flow_box(sim, spec, PICTURE_REGION), self.out.figures / "flow_best.png", title)


def load_run(path: str | Path) -> tuple[Config, list[dict], dict]:
    """Read a run directory: its resolved config, history rows and optimiser state."""
    from .config import from_dict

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


def summary_array(rows: list[dict], names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ok = [r for r in rows if r["status"] == "ok"]
    x = np.array([[float(r[n]) for n in names] for r in ok]).reshape(len(ok), len(names))
    y = np.array([float(r["objective"]) for r in ok])
    ids = np.array([int(r["id"]) for r in ok])
    return x, y, ids
