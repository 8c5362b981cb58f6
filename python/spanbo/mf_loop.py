"""Multi-fidelity ask/tell: the hedge proposes top-level points, a cost-aware rule
chooses the level at which to evaluate them.

Iteration n = 1, 2, ... after a nested initial design:
  * the multi-fidelity GP (mfgp.py) is fitted to every level's data; its top level is
    the surrogate of the nine-member hedge, exactly as in loop.py: every member
    maximises its acquisition of the top-level posterior, the hedge picks x;
  * the level l is the one that maximises the augmented expected improvement of
    Huang et al. (2006) at x,

        EI_top(x) * corr(f_l(x), f_top(x)) * (1 - sigma_l / sd_l(x)) * cost_top / cost_l,

    with corr from the autoregressive model (mfgp.MultiFidelityGP.correlation), sigma_l
    the level's fitted noise std and sd_l(x) its predictive std (noise included), so
    a cheap level is chosen while it still says something about the top level at x.
    EI_top(x) is common to all levels; it is kept in the record;
  * after the evaluation the model is refitted and the hedge's gains updated with the
    top-level posterior mean at every member's candidate.

The budget is counted in top-level evaluations (a level-l evaluation costs
cost_l / cost_top). A cheaper level is chosen only while a top-level evaluation still
fits after it, so the run always ends on top-level evaluations, and once no more than
defaults.MF_END_TOP top-level evaluations fit, only while as many still fit after it:
cheap evaluations do not take the place of the run's last top-level ones. The run
stops when a top-level evaluation no longer fits. The last top-level evaluation that
fits (when less than two are left and nothing is in flight) goes to the argmax of the
top-level posterior mean over the box, the model's answer, unless that point is
already evaluated at the top level, to within defaults.MF_FINAL_SAME_TOL in the unit
box (then the hedge proposes as before); a point merely within the maximiser's
duplicate_tol of an evaluated one is still taken, since no fit follows the last
evaluation.

Stop rule (``stop_tolerance`` t > 0, ``stop_rule``): D_l, the mean |y_l(x) - y_{l-1}(x)|
over the points evaluated at both levels, is the change between two levels the run
has measured; a level's error e_l is D_{l+1} below the top and D_top at the top. Before
every hedged proposal, a level whose largest EI over the box (z = 0, objective units,
over its own best value) is below t e_l takes no more evaluations: a lower level for
good (the level rule moves up), the top level ends the run, but only once the top level
has ceil(``stop_min_top_per_dim`` d) successful evaluations (defaults.py): before that
its standard deviation, which its EI reads, rests on a discrepancy GP fitted to too
few points.

The recommended point is the best top-level observation, as in loop.py, so its value
is one the run has measured. (Not the evaluated point of the largest posterior mean:
with its fitted noise the top level's mean smooths differences of order 1e-5 of the
output's range, and on branin-mf it picked points of up to ten times the best
observation's regret.) The argmax of the top-level posterior mean over the box is
reported beside it, with its standard deviation.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from .acquisition import EI, Acquisition, default_portfolio
from .defaults import (
    MF_END_TOP,
    MF_FINAL_SAME_TOL,
    MF_STOP_MIN_TOP_PER_DIM,
    PRESETS,
    SEED_METHOD,
)
from .doe import optimal_lhs
from .gp import GPSettings
from .hedge import Hedge
from .mf_design import initial_sizes
from .mfgp import MultiFidelityGP
from .objectives import MULTI_FIDELITY
from .optim import MaximiserSettings, maximise_all, maximise_mean

_FIT, _SOBOL, _DRAW, _MEAN, _FINAL, _STOP = 1, 2, 3, 4, 5, 6  # purposes of derived generators
EI0 = EI(0.0)
_SEED = PRESETS[SEED_METHOD]  # the defaults of a run that names no settings


def nested_design(bounds: np.ndarray, sizes: tuple[int, ...], seed: int) -> list[np.ndarray]:
    """Optimal Latin hypercubes per level, made nested as Le Gratiet and Garnier (2014)
    do: each point of a level's design replaces the nearest remaining point of the
    level below it (cheapest first in the returned list)."""
    bounds = np.asarray(bounds, dtype=float)
    span = bounds[:, 1] - bounds[:, 0]
    designs = [None] * len(sizes)
    designs[-1] = optimal_lhs(bounds, sizes[-1], seed)
    for lev in range(len(sizes) - 2, -1, -1):
        d = optimal_lhs(bounds, sizes[lev], seed + 7919 * (len(sizes) - lev))
        free = list(range(len(d)))
        for p in designs[lev + 1]:
            dist = np.max(np.abs((d[free] - p) / span), axis=1)
            d[free.pop(int(np.argmin(dist)))] = p
        designs[lev] = d
    return designs


@dataclass
class MFProposal:
    """A point and level handed out for evaluation."""

    id: int
    phase: str  # "initial", "bo", or "final" (the top-level posterior mean's argmax)
    iteration: int
    x: list[float]
    level: int
    cost: float
    member: int | None = None
    candidates: list[list[float]] | None = None
    scores: list[float] | None = None  # the level factor of every level (None: excluded)
    ei: float | None = None  # EI of the top level at x
    probabilities: list[float] | None = None  # the hedge's member probabilities
    gains: list[float] | None = None  # hedge gains after this proposal's update

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class MFObservation:
    id: int
    x: list[float]
    level: int
    value: float | None
    status: str


@dataclass
class _State:
    initial: list[tuple[int, list[float]]]
    issued_initial: int = 0
    iteration: int = 0
    next_id: int = 0
    observations: list[MFObservation] = field(default_factory=list)
    pending: dict[int, MFProposal] = field(default_factory=dict)
    done: list[MFProposal] = field(default_factory=list)
    # the stop rule's decisions: {"level", "at" (the ask), "max_ei", "error", "tolerance"}
    exhausted: list[dict] = field(default_factory=list)


class MultiFidelityOptimizer:
    """Hedged multi-fidelity Bayesian optimisation over ``bounds`` (maximisation).

    ``costs`` per level, cheapest first, in any unit (normalised by the top one;
    ``set_costs`` replaces them, e.g. by measured ones); ``budget`` the total cost
    allowed, in top-level evaluations. ``stop_tolerance`` > 0 turns on the stop rule
    (``stop_rule``), which ends the run only once the top level has
    ceil(``stop_min_top_per_dim`` d) successful evaluations."""

    def __init__(
        self,
        bounds,
        costs: tuple[float, ...],
        budget: float,
        seed: int = 0,
        initial: tuple[int, ...] | None = None,
        gp_settings: GPSettings | None = None,
        max_settings: MaximiserSettings | None = None,
        margin_units: str = _SEED["margin_units"],
        eta: float = _SEED["eta"],
        memory: float = _SEED["memory"],
        hedge_floor: float = _SEED["hedge_floor"],
        members: tuple[Acquisition, ...] | None = None,
        stop_tolerance: float = 0.0,
        stop_min_top_per_dim: float = MF_STOP_MIN_TOP_PER_DIM,
    ):
        self.bounds = np.asarray(bounds, dtype=float)
        self.dim = len(self.bounds)
        self.set_costs(costs)
        self.stop_tolerance = float(stop_tolerance)
        self.stop_min_top = math.ceil(float(stop_min_top_per_dim) * self.dim - 1e-9)
        self.levels = len(self.costs)
        self.top = self.levels - 1
        self.budget = float(budget)
        self.seed = int(seed)
        self.gp_settings = gp_settings or GPSettings()
        self.max_settings = max_settings or MaximiserSettings()
        self.margin_units = margin_units
        self.members = members or default_portfolio()
        self.hedge = Hedge(len(self.members), eta=eta, memory=memory, floor=hedge_floor)
        sizes = initial or initial_sizes(self.dim, self.budget, self.levels)
        if len(sizes) != self.levels or min(sizes) < 1:
            raise ValueError(f"initial: one size >= 1 per level, got {sizes}")
        design_cost = sum(n * c for n, c in zip(sizes, self.costs, strict=True))
        if design_cost > self.budget + 1e-9:
            raise ValueError(
                f"budget {self.budget:g} is below the initial design's cost {design_cost:g}"
            )
        designs = nested_design(self.bounds, tuple(sizes), self.seed)
        self.s = _State(initial=[(lev, x.tolist()) for lev, d in enumerate(designs) for x in d])
        self._cache: tuple[tuple, MultiFidelityGP] | None = None

    def _rng(self, purpose: int, counter: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, purpose, counter])

    def set_costs(self, costs) -> None:
        """The cost of one evaluation per level (cheapest first, any unit): what the
        level rule and the budget count from now on, the cost already spent included."""
        self.costs = tuple(float(c) / float(costs[-1]) for c in costs)

    @property
    def spent(self) -> float:
        """The cost of the finished evaluations (failed ones included), in top-level
        evaluations at the current costs."""
        return sum(self.costs[o.level] for o in self.s.observations)

    # -- data ----------------------------------------------------------------------
    def data(self, level: int) -> tuple[np.ndarray, np.ndarray]:
        ok = [o for o in self.s.observations if o.status == "ok" and o.level == level]
        x = np.array([o.x for o in ok], dtype=float).reshape(len(ok), self.dim)
        return x, np.array([o.value for o in ok], dtype=float)

    def model(self) -> MultiFidelityGP:
        """The model fitted to every successful observation (cached per data sizes)."""
        data = [self.data(lev) for lev in range(self.levels)]
        key = tuple(len(y) for _, y in data)
        if min(key) == 0:
            raise RuntimeError("every level needs a successful evaluation to fit the model")
        if self._cache is None or self._cache[0] != key:
            mf = MultiFidelityGP(self.bounds, self.levels, self.gp_settings)
            mf.fit([x for x, _ in data], [y for _, y in data], self._rng(_FIT, sum(key)))
            self._cache = (key, mf)
        return self._cache[1]

    def _fantasy_model(self) -> MultiFidelityGP:
        """The model with pending points believed at their level's posterior mean."""
        mf = self.model()
        if not self.s.pending:
            return mf
        xs, ys = [], []
        for lev in range(self.levels):
            x, y = self.data(lev)
            xp = [p.x for p in self.s.pending.values() if p.level == lev]
            if xp:
                xp = np.array(xp, dtype=float)
                x, y = np.vstack([x, xp]), np.concatenate([y, mf.predict(xp, lev)[0]])
            xs.append(x)
            ys.append(y)
        return MultiFidelityGP(self.bounds, self.levels, self.gp_settings).fit(
            xs, ys, None, hypers=mf.hypers
        )

    @property
    def committed(self) -> float:
        """Cost spent plus the cost of the evaluations in flight."""
        return self.spent + sum(self.costs[p.level] for p in self.s.pending.values())

    @property
    def finished(self) -> bool:
        """No top-level evaluation fits in the budget any more (nor, by the reserve
        rule, any other), and the initial design is issued."""
        return (
            self.s.issued_initial == len(self.s.initial)
            and self.committed + self.costs[self.top] > self.budget + 1e-9
        )

    def recommend(self) -> tuple[np.ndarray | None, float | None]:
        """The best top-level observation: its point and value."""
        x, y = self.data(self.top)
        if not len(y):
            return None, None
        i = int(np.argmax(y))
        return x[i], float(y[i])

    def predicted_optimum(self) -> tuple[np.ndarray, float, float]:
        """argmax of the top-level posterior mean over the box, its mean and std."""
        rng = self._rng(_MEAN, len(self.s.observations))
        return maximise_mean(self.model().view(), rng, self.max_settings)

    # -- ask -----------------------------------------------------------------------
    def ask(self) -> MFProposal | None:
        """The next (x, level), or None when the budget is spent."""
        s = self.s
        if s.issued_initial < len(s.initial):
            lev, x = s.initial[s.issued_initial]
            s.issued_initial += 1
            p = MFProposal(s.next_id, "initial", 0, list(x), lev, self.costs[lev])
        elif self.finished or self.stop_reason() is not None:
            return None
        else:
            if self.stop_tolerance > 0:
                self.stop_rule()
                if self.stop_reason() is not None:
                    return None
            p = self._ask_final() or self._ask_hedged()
        s.next_id += 1
        s.pending[p.id] = p
        return p

    def _taken(self, level: int) -> np.ndarray:
        pts = [o.x for o in self.s.observations if o.level == level]
        pts += [p.x for p in self.s.pending.values() if p.level == level]
        return np.array(pts, dtype=float).reshape(len(pts), self.dim)

    def _near(self, level: int, x: np.ndarray, tol: float) -> bool:
        """Whether x is within ``tol`` (max-norm, unit box) of a point evaluated or
        pending at ``level``."""
        taken = self._taken(level)
        span = self.bounds[:, 1] - self.bounds[:, 0]
        return bool(len(taken)) and np.min(np.max(np.abs((taken - x) / span), axis=1)) <= tol

    def level_scores(self, mf: MultiFidelityGP, x: np.ndarray) -> list[float | None]:
        """corr(f_l(x), f_top(x)) (1 - sigma_l / sd_l(x)) cost_top / cost_l for every
        level that the budget allows (a lower one: a top-level evaluation still fits
        after it, and as many as before once no more than MF_END_TOP fit) and where x
        is not already evaluated or pending (None for the others)."""
        left = self.budget - self.committed
        tol = self.max_settings.duplicate_tol
        top_left = math.floor((left + 1e-9) / self.costs[self.top])
        out: list[float | None] = []
        for lev in range(self.levels):
            need = self.costs[lev] + (0.0 if lev == self.top else self.costs[self.top])
            near = lev != self.top and self._near(lev, x, tol)
            after = math.floor((left - self.costs[lev] + 1e-9) / self.costs[self.top])
            displaces = lev != self.top and top_left <= MF_END_TOP and after < top_left
            if need > left + 1e-9 or near or displaces or self.is_exhausted(lev):
                out.append(None)
                continue
            corr = float(mf.correlation(x[None, :], lev)[0])
            _, sd = mf.predict(x[None, :], lev)
            noise = 1.0 - min(mf.noise_sd(lev) / float(sd[0]), 1.0)
            out.append(corr * noise * self.costs[self.top] / self.costs[lev])
        return out

    def _ask_final(self) -> MFProposal | None:
        """The last top-level evaluation at the argmax of the top-level posterior mean,
        when less than two top-level evaluations are left and nothing is in flight;
        None otherwise, or when that point is already evaluated at the top level."""
        s = self.s
        if s.pending or self.budget - self.committed >= 2 * self.costs[self.top] - 1e-9:
            return None
        x, _, _ = maximise_mean(
            self.model().view(), self._rng(_FINAL, len(s.observations)), self.max_settings
        )
        if self._near(self.top, x, MF_FINAL_SAME_TOL):
            return None
        return MFProposal(
            s.next_id, "final", s.iteration, [float(v) for v in x], self.top, self.costs[self.top]
        )

    def _ask_hedged(self) -> MFProposal:
        s = self.s
        n = s.iteration + 1
        mf = self._fantasy_model()
        view = mf.view()
        tau = float(np.max(view.y_raw))
        margin = view.y_std if self.margin_units == "standardised" else 1.0
        taken = self._taken(self.top)
        cands, _ = maximise_all(
            view, self.members, tau, margin, taken, self._rng(_SOBOL, n), self.max_settings
        )
        means, _ = view.predict(cands)
        j = self.hedge.choose(means, self._rng(_DRAW, n))
        probabilities = [float(v) for v in self.hedge.last_probabilities]
        x = cands[j]
        scores = self.level_scores(mf, x)
        lev = int(np.argmax([-np.inf if v is None else v for v in scores]))
        mu, sd = view.predict(x[None, :])
        ei = float(EI0.value(mu, sd, tau)[0])
        s.iteration = n
        return MFProposal(
            s.next_id,
            "bo",
            n,
            [float(v) for v in x],
            lev,
            self.costs[lev],
            member=j,
            candidates=cands.tolist(),
            scores=scores,
            ei=ei,
            probabilities=probabilities,
        )

    # -- tell ----------------------------------------------------------------------
    def tell(self, pid: int, value: float | None, status: str = "ok") -> MFProposal:
        """Record the result of proposal ``pid``; after a hedged one refit the model and
        update the gains with the top-level posterior mean at every candidate."""
        p = self.s.pending.pop(pid)
        v = None if status != "ok" else float(value)
        self.s.observations.append(MFObservation(pid, list(p.x), p.level, v, status))
        if p.phase == "bo":
            model = self.model()
            rewards, _ = model.predict(np.array(p.candidates))
            self.hedge.update(rewards, scale=model.view().y_std)
            p.gains = [float(g) for g in self.hedge.gains]
        self.s.done.append(p)
        return p

    # -- the stop rule ---------------------------------------------------------------
    def level_changes(self) -> list[float | None]:
        """D_l for l = 1 .. top (index 0 is None): the mean of |y_l(x) - y_{l-1}(x)|
        over the points x evaluated successfully at both levels (the nested design
        makes them), the change between two levels that the run has measured; None
        where no point is shared."""
        out: list[float | None] = [None]
        for lev in range(1, self.levels):
            lo = {
                tuple(o.x): o.value
                for o in self.s.observations
                if o.level == lev - 1 and o.status == "ok"
            }
            d = [
                abs(o.value - lo[tuple(o.x)])
                for o in self.s.observations
                if o.level == lev and o.status == "ok" and tuple(o.x) in lo
            ]
            out.append(float(np.mean(d)) if d else None)
        return out

    def level_errors(self) -> list[float | None]:
        """Each level's error as the run measures it: a level below the top, its change
        to the next level up (D_{l+1}); the top, the change to it from the level below
        (D_top), which is the top's own error when the error falls by half per level
        (first order in h, h halved: e_{l-1} = 2 e_l, so D_l = e_l)."""
        d = self.level_changes()
        return [d[lev + 1] for lev in range(self.levels - 1)] + [d[self.top]]

    def is_exhausted(self, level: int) -> bool:
        return any(e["level"] == level for e in self.s.exhausted)

    def stop_reason(self) -> dict | None:
        """The stop rule's decision on the top level (None: not stopped by it)."""
        return next((e for e in self.s.exhausted if e["level"] == self.top), None)

    def max_ei(self, mf: MultiFidelityGP, level: int, rng) -> float:
        """The largest expected improvement (z = 0, objective units) of a level's
        posterior over the box, over that level's own incumbent (fantasies included)."""
        view = mf.view(level)
        tau = float(np.max(view.y_raw))
        empty = np.zeros((0, self.dim))
        _, vals = maximise_all(view, (EI0,), tau, 1.0, empty, rng, self.max_settings)
        return float(vals[0])

    def stop_rule(self) -> None:
        """A level whose largest EI is below ``stop_tolerance`` times its error
        (``level_errors``; no decision while it is unknown) takes no more evaluations:
        a level below the top, for good (the level rule moves up); the top one, the
        run stops (``stop_reason``), but no decision on the top is taken before it has
        ``stop_min_top`` successful evaluations."""
        errors = self.level_errors()
        live = [lev for lev in range(self.levels) if not self.is_exhausted(lev)]
        if len(self.data(self.top)[1]) < self.stop_min_top:
            live = [lev for lev in live if lev != self.top]
        if not any(errors[lev] is not None for lev in live):
            return
        mf = self._fantasy_model()
        for lev in live:
            if errors[lev] is None:
                continue
            ei = self.max_ei(mf, lev, self._rng(_STOP, self.s.next_id * self.levels + lev))
            if ei < self.stop_tolerance * errors[lev]:
                self.s.exhausted.append(
                    {
                        "level": lev,
                        "at": self.s.next_id,
                        "max_ei": ei,
                        "error": errors[lev],
                        "tolerance": self.stop_tolerance,
                    }
                )

    # -- persistence ---------------------------------------------------------------
    def state(self) -> dict:
        s = self.s
        return {
            "version": 1,
            "kind": "multi-fidelity",
            "initial": [[lev, x] for lev, x in s.initial],
            "issued_initial": s.issued_initial,
            "iteration": s.iteration,
            "next_id": s.next_id,
            "observations": [asdict(o) for o in s.observations],
            "pending": [p.to_dict() for p in s.pending.values()],
            "done": [p.to_dict() for p in s.done],
            "hedge": self.hedge.state(),
            "exhausted": [dict(e) for e in s.exhausted],
            "costs": list(self.costs),
        }

    def load_state(self, st: dict) -> None:
        if st.get("kind") != "multi-fidelity":
            raise ValueError("not a multi-fidelity optimiser state")
        self.s = _State(
            initial=[(int(lev), list(x)) for lev, x in st["initial"]],
            issued_initial=st["issued_initial"],
            iteration=st["iteration"],
            next_id=st["next_id"],
            observations=[MFObservation(**o) for o in st["observations"]],
            pending={p["id"]: MFProposal(**p) for p in st["pending"]},
            done=[MFProposal(**p) for p in st["done"]],
            exhausted=[dict(e) for e in st.get("exhausted", [])],
        )
        self.hedge = Hedge.from_state(st["hedge"])
        self.set_costs(st["costs"])
        self._cache = None

    def counts(self) -> list[int]:
        """Evaluations per level, cheapest first."""
        return [sum(1 for o in self.s.observations if o.level == lev) for lev in range(self.levels)]


# -- runs on the analytic problems -------------------------------------------------------
def single_fidelity_initial(budget: int, dim: int) -> int:
    """The initial design of a single-fidelity run of ``budget`` evaluations: a third
    of the budget, at least d + 1 and at most the study's 20 (never the whole budget
    when it can be helped)."""
    return int(min(max(budget - 1, 2), max(dim + 1, min(20, budget // 3))))


def problem_result(problem, x, value, cost, counts, predicted, wall) -> dict:
    names = problem.names
    px, pm, ps = predicted
    return {
        "problem": problem.__class__.__name__,
        "best_value": value,
        "best_x": None if x is None else dict(zip(names, map(float, x), strict=True)),
        "regret": None if value is None else float(problem.optimum - value),
        "cost": float(cost),
        "evaluations": int(sum(counts)),
        "evaluations_per_level": dict(zip(problem.levels, map(int, counts), strict=True)),
        "predicted_x": None if px is None else dict(zip(names, map(float, px), strict=True)),
        "predicted_mean": pm,
        "predicted_sd": ps,
        "wall_s": wall,
    }


def run_multi_fidelity(kind: str, budget: float, seed: int, echo=None, noise: float = 0.0) -> dict:
    """A multi-fidelity run of problem ``kind`` (objectives.MULTI_FIDELITY) with
    ``budget`` in top-level evaluations, one evaluation at a time; ``noise`` as the
    config's ``optimizer.noise`` (0 = fitted, else every level's fixed noise standard
    deviation in standardised units)."""
    t0 = time.time()
    problem = MULTI_FIDELITY[kind]()
    gp = GPSettings(noise=noise or None)
    opt = MultiFidelityOptimizer(
        problem.default_bounds, problem.costs, budget, seed, gp_settings=gp
    )
    while (p := opt.ask()) is not None:
        ev = problem.evaluate(dict(zip(problem.names, p.x, strict=True)), p.level)
        opt.tell(p.id, ev.value, ev.status)
        if echo is not None:
            bx, bv = opt.recommend()
            pt = " ".join(f"{k}={v:+.4f}" for k, v in zip(problem.names, p.x, strict=True))
            tag = f"it {p.iteration:3d}" if p.phase != "initial" else "initial"
            who = {"initial": "LHS", "final": "argmax mu"}.get(p.phase)
            who = who or opt.members[p.member].name
            best = "-" if bv is None else f"{bv:+.6g}"
            echo(
                f"[cost {opt.spent:6.2f}/{budget:g}] {tag}  {problem.levels[p.level]:>5}  "
                f"{pt}  f={ev.value:+.6g}  best={best}  {who}"
            )
    bx, bv = opt.recommend()
    return problem_result(
        problem, bx, bv, opt.spent, opt.counts(), opt.predicted_optimum(), time.time() - t0
    )
