"""A whole optimisation run: objective + optimiser + executor + durable run directory
(rundir.py). Running again on the same directory resumes: finished evaluations are
never repeated, evaluations that were in flight are run again, the hedge and the
random streams go on. The figures of a finished run are the caller's (figures.py)."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from .config import Config, ConfigError
from .executors import make_executor
from .history import History, as_float, columns
from .loop import Optimizer, Proposal
from .objectives import Evaluation, make_objective
from .problem import configure
from .progress import Feed, label
from .provenance import now
from .result import Result, record
from .rundir import RunDir, reconcile, write_text


def evaluation_row(
    p, ev: Evaluation, names, members, started: str, wall_s: float, fidelity: str | None = None
) -> dict:
    """The history row of a finished evaluation of proposal ``p`` (a loop.Proposal or
    an mf_loop.MFProposal; ``fidelity``: its level's name, in a multi-fidelity run)."""
    row = {
        "id": p.id,
        "phase": p.phase,
        "iteration": p.iteration,
        **dict(zip(names, p.x, strict=True)),
        "objective": ev.value,
        "status": ev.status,
        "member": "" if p.member is None else members[p.member],
        "wall_s": wall_s,
        "started": started,
        "finished": now(),
        "error": ev.error.replace("\n", " | "),
        "info": json.dumps(ev.info, default=float) if ev.info else "",
    }
    if fidelity is not None:
        row["fidelity"] = fidelity
    for pre, vals in (("p_", p.probabilities), ("G_", p.gains)):
        if vals is not None:
            row.update({f"{pre}{m}": float(v) for m, v in zip(members, vals, strict=True)})
    return row


def as_text(row: dict) -> dict[str, str]:
    """A history row as history.csv reads back (every value a string, None empty)."""
    return {k: "" if v is None else str(v) for k, v in row.items()}


def show_line(line: str, bar, echo) -> None:
    """A finished evaluation's line: on stdout above the progress bar (if any, which
    counts it), and to ``echo``."""
    if bar is not None:
        bar.write(line, file=sys.stdout)
        sys.stdout.flush()  # a log file sees every evaluation as it finishes
        bar.update(1)
    echo(line)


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
        self._feed = Feed(None, False)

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
            write_text(self.out.state, json.dumps(state, default=float))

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
                    self._started[int(a["id"])] = a["started"] or now()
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
            self.out.open(self.cfg, self._resume, self._save)
        except ConfigError as e:
            msg = str(e)
            if msg.startswith("--out: ") and self._where != "--out":
                raise ConfigError(f"{self._where}: {msg[7:]}") from None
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

    def _finish_one(self, p: Proposal, ev: Evaluation, bar) -> None:
        self._arrived.pop(p.id, None)
        started = self._started.pop(p.id, now())
        self.opt.tell(p.id, ev)  # sets p.gains for hedged proposals
        wall = float(ev.info.pop("wall_s", 0.0))
        row = evaluation_row(p, ev, self.cfg.names, self.members, started, wall)
        if self.history:
            self.history.append(row)
        self._save()
        self.rows.append(as_text(row))
        show_line(self._line(p, ev), bar, self.echo)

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
        self._feed = Feed(
            self.out.progress if self.out else None,
            self.progress,
            total=max(self.total(), self.opt.n_evaluated),
            initial=self.opt.n_evaluated,
        )
        with self._feed as feed:
            try:
                self._loop(executor, t0, feed.bar)
            finally:
                executor.shutdown()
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

    def _loop(self, executor, t0: float, bar) -> None:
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

    def _arrive(self, p: Proposal, ev: Evaluation) -> None:
        """An evaluation came back: off the progress display, its file gone (its worker
        removes it, unless the worker died)."""
        self._feed.arrived(p.id)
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
        self._started.setdefault(p.id, now())
        x = dict(zip(self.cfg.names, p.x, strict=True))
        path = self._feed.submitted(p.id, f"#{p.id} {label(x)}")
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
            write_text(self.out.result, json.dumps(res.to_dict(), indent=1))
        return res
