"""A multi-fidelity campaign: the run directory, history, resume and executors of
campaign.py around mf_loop.MultiFidelityOptimizer, for a config with ``[fidelity]``.

* Levels: ``fidelity.levels``, cheapest first: the plate's resolutions, an analytic
  problem's own levels, or the names a command's ``{fidelity}`` placeholder receives.
  One objective per level; the executor runs whichever the proposal names, so several
  workers keep several (x, level) pairs in flight.
* Costs: with ``fidelity.cost = "measured"`` the cost of one evaluation at a level is
  the mean ``wall_s`` of that level's successful evaluations so far; a level not yet
  measured costs its prior (``fidelity.prior_costs``) times the seconds per prior unit
  of the measured levels (their summed means over their summed priors). Wall times
  compare only within one sitting (a resume may run on another machine, or beside
  other work): over several sittings the levels' ratios come from the sittings that
  measured more than one level (``sitting_costs``), and a level never measured beside
  another in a sitting is linked to it by the priors. With ``"prior"``, the priors
  throughout. The costs are set again before every proposal; the budget and the cost
  spent are in top-level evaluations at the current costs, so at the end a lower-level
  evaluation counts as the ratio of the two levels' mean wall times measured in this
  campaign.
* History: the columns of a single-fidelity run plus ``fidelity`` (the level's name)
  after ``member``; ``wall_s`` is each evaluation's wall time. state.json is the
  optimiser's state plus every finished evaluation's wall time (``walls``) and sitting
  (``sittings``: the index in run.json's sessions), so a resumed run counts the same
  costs.
* Stop: the budget (no top-level evaluation fits any more), the stop rule of
  mf_loop (``fidelity.stop_tolerance``), or the stop rules ``max_evaluations``,
  ``max_wall_s``, ``target`` (on the best top-level value) of [optimizer]. The reason
  is printed and kept in result.json (``stop_reason``).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, fields
from datetime import datetime
from pathlib import Path

import numpy as np
from scipy.sparse.csgraph import connected_components

from .acquisition import portfolio
from .campaign import Campaign, as_text, evaluation_row, show_line
from .config import Config, ConfigError, from_dict, prior_costs
from .executors import InlineExecutor
from .history import History, as_float, columns
from .mf_loop import MFProposal, MultiFidelityOptimizer, problem_result, single_fidelity_initial
from .objectives import MULTI_FIDELITY, Evaluation, Objective, make_objective
from .progress import Feed, label
from .provenance import now
from .result import Result
from .rundir import RunDir, reconcile, write_text


def make_mf_optimizer(cfg: Config) -> MultiFidelityOptimizer:
    """The multi-fidelity optimiser a config describes (at the prior costs)."""
    o, fid = cfg.optimizer, cfg.fidelity
    return MultiFidelityOptimizer(
        cfg.bounds,
        prior_costs(cfg.objective, fid),
        fid.budget,
        cfg.seed,
        initial=tuple(fid.initial) or None,
        gp_settings=o.gp_settings(),
        max_settings=o.max_settings(),
        margin_units=o.margin_units,
        eta=o.eta,
        memory=o.memory,
        hedge_floor=o.hedge_floor,
        members=portfolio(o.portfolio),
        stop_tolerance=fid.stop_tolerance,
        stop_min_top_per_dim=fid.stop_min_top_per_dim,
    )


def level_objectives(cfg: Config, out: Path | None = None) -> list[Objective]:
    """One objective per level of ``cfg.fidelity.levels``, cheapest first."""
    return [make_objective(cfg, out, lev) for lev in cfg.fidelity.levels]


def level_costs(
    cfg: Config, observations, walls: dict[int, float], sittings: dict[int, int] | None = None
) -> tuple[float, ...]:
    """The cost of one evaluation per level (module docstring), in seconds of the latest
    sitting that measured any when a level is measured, else in prior units.
    ``sittings``: the sitting in which each evaluation finished (missing: sitting 0)."""
    prior = prior_costs(cfg.objective, cfg.fidelity)
    if cfg.fidelity.cost == "prior":
        return prior
    sittings = sittings or {}
    walls_at: dict[tuple[int, int], list[float]] = {}
    for o in observations:
        if o.status == "ok" and walls.get(o.id, 0.0) > 0:
            walls_at.setdefault((sittings.get(o.id, 0), o.level), []).append(walls[o.id])
    return sitting_costs(prior, walls_at)


def sitting_costs(
    prior: tuple[float, ...], walls_at: dict[tuple[int, int], list[float]]
) -> tuple[float, ...]:
    """Per-level costs from wall times grouped by (sitting, level): wall times compare
    only within a sitting (one machine, one load), so the log of a level's mean wall
    time in sitting s is modelled as c_l + a_s, a cost per level and a slowness per
    sitting, fitted by least squares weighted by the evaluations' count (the slowness of
    the latest sitting of each set of levels linked by shared sittings taken as 0: its
    seconds). One sitting gives each level's mean wall time exactly. A set not linked
    to the latest sitting's keeps its own ratios, scaled so that its costs sum to its
    priors' sum times the seconds per prior unit of the latest sitting's set; a level
    never measured costs its prior times that."""
    n = len(prior)
    cells = {key: (float(np.mean(w)), len(w)) for key, w in walls_at.items() if w}
    if not cells:
        return prior
    # the sets of levels linked by sittings in which both were measured
    by_sitting: dict[int, list[int]] = {}
    for s, lev in cells:
        by_sitting.setdefault(s, []).append(lev)
    linked = np.eye(n)
    for levs in by_sitting.values():
        linked[np.ix_(levs, levs)] = 1.0
    group_of = connected_components(linked, directed=False)[1]
    latest = max(by_sitting)
    ref = group_of[by_sitting[latest][0]]
    cost: dict[int, float] = {}
    for group in {group_of[lev] for _, lev in cells}:
        levs = sorted({lev for _, lev in cells if group_of[lev] == group})
        sits = sorted({s for s, lev in cells if group_of[lev] == group})
        if len(sits) == 1:
            cost.update({lev: cells[sits[0], lev][0] for lev in levs})
            continue
        gauge = sits[-1]  # the latest sitting of the set: a_s = 0
        cols = levs + [("a", s) for s in sits if s != gauge]
        rows, rhs, wts = [], [], []
        for (s, lev), (mean, count) in cells.items():
            if group_of[lev] != group:
                continue
            row = np.zeros(len(cols))
            row[cols.index(lev)] = 1.0
            if s != gauge:
                row[cols.index(("a", s))] = 1.0
            rows.append(row)
            rhs.append(math.log(mean))
            wts.append(math.sqrt(count))
        w = np.array(wts)
        sol = np.linalg.lstsq(np.array(rows) * w[:, None], np.array(rhs) * w, rcond=None)[0]
        cost.update({lev: math.exp(float(sol[i])) for i, lev in enumerate(levs)})

    def per_unit(group: int) -> float:
        levs = [lev for lev in cost if group_of[lev] == group]
        return sum(cost[lev] for lev in levs) / sum(prior[lev] for lev in levs)

    unit = per_unit(ref)
    out = []
    for lev in range(n):
        if lev not in cost:
            out.append(prior[lev] * unit)
        elif group_of[lev] == ref:
            out.append(cost[lev])
        else:
            out.append(cost[lev] * unit / per_unit(group_of[lev]))
    return tuple(out)


def state_sittings(state: dict, rows: list[dict], sessions: list[dict]) -> dict[int, int]:
    """Each finished evaluation's sitting: state.json's ``sittings``, or for a state
    written before they were kept, read from the records (:func:`sittings_of`)."""
    if "sittings" in state:
        return {int(k): int(v) for k, v in state["sittings"].items()}
    return sittings_of(rows, sessions)


def sittings_of(rows: list[dict], sessions: list[dict]) -> dict[int, int]:
    """Each recorded evaluation's sitting from the records alone (for a state written
    before sittings were kept): the last session of run.json that started at or before
    the row's ``finished`` time; 0 for a row without a readable one (a row rebuilt from
    the state has none)."""
    starts = [_time(s.get("started")) for s in sessions]
    out = {}
    for r in rows:
        end = _time(r.get("finished"))
        out[int(r["id"])] = max(
            (k for k, t in enumerate(starts) if end and t and t <= end), default=0
        )
    return out


def _time(text) -> datetime | None:
    try:
        return datetime.fromisoformat(text) if isinstance(text, str) and text else None
    except ValueError:
        return None


@dataclass(frozen=True, kw_only=True)
class MFResult(Result):
    """The summary of a multi-fidelity campaign (result.json; ``--json``): a
    :class:`~spanbo.result.Result` of the top level, with the cost and, per level, the
    evaluations, cost, wall time, cost of one evaluation and measured error, and why the
    campaign stopped."""

    cost: float
    budget: float
    evaluations_per_level: dict[str, int]
    cost_per_level: dict[str, float]
    wall_s_per_level: dict[str, float]
    costs: dict[str, float]
    level_errors: dict[str, float | None]
    stop_reason: str
    stop_rule: list[dict]

    def to_dict(self) -> dict:
        d = super().to_dict()
        out = d.pop("out")
        own = {f.name for f in fields(Result)}
        d.update({f.name: getattr(self, f.name) for f in fields(self) if f.name not in own})
        d["out"] = out
        return d

    def describe(self) -> list[str]:
        """Lines for the terminal: per level, then why the campaign stopped."""
        out = []
        for lev, n in self.evaluations_per_level.items():
            err = self.level_errors.get(lev)
            out.append(
                f"  {lev}: {n} evaluations, cost {self.cost_per_level[lev]:.4g} top-level "
                f"evaluations ({self.wall_s_per_level[lev]:.0f} s), "
                f"one costs {self.costs[lev]:.4g}"
                + ("" if err is None else f", level error {err:.4g}")
            )
        out.append(f"cost: {self.cost:.4g} of {self.budget:g} top-level evaluations")
        out.append(f"stopped: {self.stop_reason}")
        return out


class MFCampaign:
    """Runs a configured multi-fidelity optimisation, optionally durable in a run
    directory (the interface of campaign.Campaign)."""

    def __init__(
        self, cfg: Config, out: str | Path | None = None, progress: bool = True, echo=None
    ):
        self.cfg = cfg
        self.levels = cfg.fidelity.levels
        self.out = RunDir(Path(out)) if out else None
        self.progress = progress
        self.echo = echo or (lambda line: None)
        try:
            self.opt = make_mf_optimizer(cfg)
        except ValueError as e:
            raise ConfigError(f"fidelity: {e}") from None
        self.members = [m.name for m in self.opt.members]
        self.cols = columns(cfg.names, self.members, fidelity=True)
        self.history = History(self.out.history, self.cols) if self.out else None
        self.objectives = level_objectives(cfg, self.out.path if self.out else None)
        self.walls: dict[int, float] = {}
        # the sitting each evaluation finished in: its session's index in run.json
        self.sitting = 0
        self.sittings: dict[int, int] = {}
        self.rows: list[dict] = []
        self._started: dict[int, str] = {}
        self._opened = False
        self._t0 = time.time()
        self._feed = Feed(None, False)

    # -- persistence ---------------------------------------------------------------
    def state(self) -> dict:
        st = self.opt.state()
        st["walls"] = {str(k): v for k, v in sorted(self.walls.items())}
        st["sittings"] = {str(k): v for k, v in sorted(self.sittings.items())}
        return st

    def _save(self) -> None:
        if self.out:
            write_text(self.out.state, json.dumps(self.state()))

    def _resume(self, state: dict) -> None:
        if state.get("kind") != "multi-fidelity":
            raise ConfigError(f"{self.out.state}: not a multi-fidelity run")
        self.history.repair()
        rows = reconcile(self.out, self.cols, state, repair=True, levels=self.levels)
        try:
            self.opt.load_state(state)
            self.walls = {int(k): float(v) for k, v in state.get("walls", {}).items()}
            sessions = self.out.sessions()
            self.sitting = len(sessions)
            self.sittings = state_sittings(state, rows, sessions)
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise ConfigError(f"{self.out.state}: damaged ({type(e).__name__}: {e})") from None
        by_id = {int(r["id"]): r for r in rows}
        for pid in sorted(self.opt.s.pending):
            r = by_id.get(pid)
            if r is not None:  # finished and recorded, but the tell was not saved
                self.walls[pid] = float(r["wall_s"] or 0.0)
                self.sittings[pid] = self.sitting - 1
                self.opt.tell(pid, as_float(r["objective"]), r["status"])
        self.rows = rows
        self._save()

    def open(self) -> None:
        """As campaign.Campaign.open: the lock, the checks, the resume."""
        if self.out is None or self._opened:
            return
        self.out.open(self.cfg, self._resume, self._save)
        self._opened = True

    # -- the loop ------------------------------------------------------------------
    def _set_costs(self) -> None:
        self.opt.set_costs(
            level_costs(self.cfg, self.opt.s.observations, self.walls, self.sittings)
        )

    def _best_top(self) -> float | None:
        _, y = self.opt.data(self.opt.top)
        return float(np.max(y)) if len(y) else None

    def _no_data(self) -> bool:
        return self.opt.s.issued_initial == len(self.opt.s.initial) and any(
            not len(self.opt.data(lev)[1]) for lev in range(self.opt.levels)
        )

    def _stop_asking(self, t0: float) -> str | None:
        o, opt = self.cfg.optimizer, self.opt
        issued = len(opt.s.observations) + len(opt.s.pending)
        if o.max_evaluations and issued >= o.max_evaluations:
            return f"max_evaluations: {issued} evaluations issued"
        if o.max_wall_s and time.time() - t0 >= o.max_wall_s:
            return f"max_wall_s: {o.max_wall_s:g} s of this session"
        best = self._best_top()
        if best is not None and best >= o.target:
            return f"target: the best top-level value {best:.6g} >= {o.target:g}"
        if self._no_data() and not opt.s.pending:
            return "no successful evaluation at some level: the model cannot be fitted"
        return None

    def stop_reason(self, t0: float) -> str:
        opt = self.opt
        why = self._stop_asking(t0)
        if why:
            return why
        rule = opt.stop_reason()
        if rule is not None:
            return (
                f"stop rule: the largest expected improvement at {self.levels[rule['level']]} "
                f"({rule['max_ei']:.3g}) fell below fidelity.stop_tolerance x its error = "
                f"{rule['tolerance']:g} x {rule['error']:.4g} = "
                f"{rule['tolerance'] * rule['error']:.3g} (before evaluation {rule['at']})"
            )
        return (
            f"budget: {opt.spent:.4g} of {opt.budget:g} top-level evaluations spent; "
            "another top-level evaluation does not fit"
        )

    def _finish_one(self, p: MFProposal, ev: Evaluation, bar) -> None:
        started = self._started.pop(p.id, now())
        self.walls[p.id] = float(ev.info.pop("wall_s", 0.0))
        self.sittings[p.id] = self.sitting
        self.opt.tell(p.id, ev.value, ev.status)
        row = evaluation_row(
            p, ev, self.cfg.names, self.members, started, self.walls[p.id], self.levels[p.level]
        )
        if self.history:
            self.history.append(row)
        self._save()
        self.rows.append(as_text(row))
        self._set_costs()
        show_line(self._line(p, ev), bar, self.echo)

    def _line(self, p: MFProposal, ev: Evaluation) -> str:
        opt = self.opt
        pt = " ".join(f"{k}={v:+.4f}" for k, v in zip(self.cfg.names, p.x, strict=True))
        best = self._best_top()
        val = f"{ev.value:+.6g}" if ev.status == "ok" else "FAILED"
        tag = "initial" if p.phase == "initial" else f"it {p.iteration:3d}"
        who = {"initial": "LHS", "final": "argmax mean"}.get(p.phase)
        who = who or self.members[p.member]
        best_s = f"{best:+.6g}" if best is not None else "-"
        line = (
            f"#{p.id:<4d} [cost {opt.spent:7.3f}/{opt.budget:g}] {tag}  "
            f"{self.levels[p.level]:>8}  {pt}  f={val}  top best={best_s}  {who}"
        )
        if ev.status != "ok":
            line += f"  ({ev.error[:120]})"
        return line

    def run(self, executor=None) -> MFResult:
        """Run to a stop rule (see campaign.Campaign.run)."""
        t0 = self._t0 = time.time()
        try:
            try:
                self.open()
            except BaseException:
                if executor is not None:
                    executor.shutdown()
                raise
            return self._run(executor or InlineExecutor(), t0)
        finally:
            if self.out is not None:
                self.out.lock.release()
                self._opened = False

    def _ask(self) -> MFProposal | None:
        self._set_costs()
        p = self.opt.ask()
        self._save()  # the stop rule's decisions too, when it returns None
        return p

    def _run(self, executor, t0: float) -> MFResult:
        self._feed = Feed(
            self.out.progress if self.out else None,
            self.progress,
            initial=len(self.opt.s.observations),
        )
        with self._feed as feed:
            try:
                self._loop(executor, t0, feed.bar)
            finally:
                executor.shutdown()
        if self._no_data():
            first = next((r["error"] for r in self.rows if r.get("error")), "")
            where = f"; see {self.out.history}" if self.out else ""
            raise ConfigError(
                "objective: every evaluation of the initial design failed at some level"
                + (f", the first failure: {first[:300]}" if first else "")
                + where
            )
        return self._result(time.time() - t0)

    def _loop(self, executor, t0: float, bar) -> None:
        in_flight: dict = {}
        resubmit = sorted(self.opt.s.pending.values(), key=lambda p: p.id)
        self._set_costs()
        while True:
            while resubmit and len(in_flight) < executor.capacity:
                p = resubmit.pop(0)
                in_flight[self._submit(executor, p)] = p
            while (
                not resubmit
                and len(in_flight) < executor.capacity
                and self._stop_asking(t0) is None
                and not (self._no_data() and in_flight)
            ):
                p = self._ask()
                if p is None:
                    break
                in_flight[self._submit(executor, p)] = p
            if not in_flight:
                break
            for handle, ev in executor.wait_any(list(in_flight)):
                p = in_flight.pop(handle)
                self._feed.arrived(p.id)
                self._finish_one(p, ev, bar)

    def _submit(self, executor, p: MFProposal):
        self._started[p.id] = now()
        x = dict(zip(self.cfg.names, p.x, strict=True))
        path = self._feed.submitted(p.id, f"#{p.id} {self.levels[p.level]} {label(x)}")
        return executor.submit(self.objectives[p.level], x, path)

    def _result(self, wall: float) -> MFResult:
        self._set_costs()
        res = summarise(self.cfg, self.opt, self.walls, wall, self.out, self.stop_reason(self._t0))
        if self.out:
            write_text(self.out.result, json.dumps(res.to_dict(), indent=1))
        return res


def summarise(cfg, opt, walls, wall, out, stop_reason) -> MFResult:
    """The summary of an optimiser's state (also what `spanbo report` prints)."""
    names, levels = cfg.names, cfg.fidelity.levels
    bx, bv = opt.recommend()
    px = pm = ps = None
    if bv is not None:
        try:
            x, pm, ps = opt.predicted_optimum()
            px = dict(zip(names, map(float, x), strict=True))
        except RuntimeError:  # a level without a successful evaluation: no model
            pass
    obs = opt.s.observations
    counts = opt.counts()
    errors = opt.level_errors()
    return MFResult(
        best_x=None if bx is None else dict(zip(names, map(float, bx), strict=True)),
        best_value=bv,
        evaluations=len(obs),
        failed=sum(1 for o in obs if o.status != "ok"),
        iterations=opt.s.iteration,
        predicted_x=px,
        predicted_mean=pm,
        predicted_sd=ps,
        wall_s=wall,
        run_dir=str(out.path) if out else None,
        cost=opt.spent,
        budget=opt.budget,
        evaluations_per_level=dict(zip(levels, counts, strict=True)),
        cost_per_level={lev: n * c for lev, n, c in zip(levels, counts, opt.costs, strict=True)},
        wall_s_per_level={
            lev: float(sum(walls.get(o.id, 0.0) for o in obs if o.level == i))
            for i, lev in enumerate(levels)
        },
        costs=dict(zip(levels, opt.costs, strict=True)),
        level_errors=dict(zip(levels, errors, strict=True)),
        stop_reason=stop_reason,
        stop_rule=[dict(e, level=levels[e["level"]]) for e in opt.s.exhausted],
    )


def run_single_fidelity(kind: str, budget: int, seed: int, echo=None, noise: float = 0.0) -> dict:
    """The single-fidelity optimiser (loop.py, unchanged) on the top level of problem
    ``kind`` with ``budget`` evaluations, the initial design included; ``noise`` is
    the config's ``optimizer.noise``."""
    t0 = time.time()
    problem = MULTI_FIDELITY[kind]()
    n0 = single_fidelity_initial(int(budget), len(problem.names))
    cfg = from_dict(
        {
            "seed": seed,
            "objective": {"kind": kind},
            "design": {"initial": n0},
            "optimizer": {"iterations": int(budget) - n0, "noise": noise},
        }
    )
    res = Campaign(cfg, None, progress=False, echo=echo).run()
    counts = [0] * (len(problem.levels) - 1) + [res.evaluations]
    bx = None if res.best_x is None else [res.best_x[n] for n in problem.names]
    px = None if res.predicted_x is None else [res.predicted_x[n] for n in problem.names]
    return problem_result(
        problem,
        bx,
        res.best_value,
        float(res.evaluations),
        counts,
        (px, res.predicted_mean, res.predicted_sd),
        time.time() - t0,
    )
