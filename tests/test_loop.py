import json

import numpy as np
import pytest

from spanbo.campaign import Campaign
from spanbo.config import from_dict
from spanbo.loop import Optimizer, Proposal
from spanbo.objectives import Cosine, Evaluation


def _cfg(**opt):
    return from_dict(
        {
            "seed": 1,
            "objective": {"kind": "cosine"},
            "design": {"initial": 10},
            "optimizer": {"iterations": 6, **opt},
        }
    )


COSINE = Cosine()


def _drive(opt: Optimizer, n: int, f=COSINE):
    out = []
    for _ in range(n):
        p = opt.ask()
        ev = f(dict(zip(("x1", "x2"), p.x, strict=True)))
        opt.tell(p.id, ev)
        out.append((p.phase, p.member, tuple(p.x), ev.value))
    return out


def test_ask_tell_is_deterministic_for_a_seed():
    a = _drive(Optimizer(_cfg()), 16)
    b = _drive(Optimizer(_cfg()), 16)
    assert a == b
    assert [t[0] for t in a] == ["initial"] * 10 + ["bo"] * 6


@pytest.mark.parametrize("opt", [{}, {"hedge_floor": 1.0}])
def test_state_round_trip_continues_exactly(opt):
    full = _drive(Optimizer(_cfg(**opt)), 16)
    o = Optimizer(_cfg(**opt))
    first = _drive(o, 12)
    state = json.loads(json.dumps(o.state()))
    o2 = Optimizer(_cfg(**opt))
    o2.load_state(state)
    rest = _drive(o2, 4)
    assert first + rest == full
    assert ("floor" in state["hedge"]) == bool(opt)


def test_a_hedge_floor_accumulates_the_observations_standard_deviation():
    o = Optimizer(_cfg(hedge_floor=0.5))
    _drive(o, 11)  # the design and the first hedged iteration: S = s^1
    assert o.hedge.floor == 0.5 and o.hedge.scale == o.gp().y_std
    before = o.hedge.scale
    _drive(o, 1)
    assert o.hedge.scale == pytest.approx(o.gp().y_std + o.hedge.memory * before, rel=1e-15)


def test_hedge_rewards_are_the_updated_posterior_mean_at_every_candidate():
    opt = Optimizer(_cfg())
    _drive(opt, 10)
    p = opt.ask()
    opt.tell(p.id, Cosine()(dict(zip(("x1", "x2"), p.x, strict=True))))
    mu, _ = opt.gp().predict(np.array(p.candidates))
    assert np.allclose(opt.hedge.gains, mu)  # G^1 = r^1
    assert p.probabilities[p.member] == 1.0  # n = 1: the largest posterior mean
    assert p.member == int(np.argmax(p.candidate_means))
    q = opt.ask()
    opt.tell(q.id, Cosine()(dict(zip(("x1", "x2"), q.x, strict=True))))
    mu2, _ = opt.gp().predict(np.array(q.candidates))
    assert np.allclose(opt.hedge.gains, mu2 + 0.7 * mu)


def test_no_point_is_proposed_twice():
    opt = Optimizer(_cfg())
    _drive(opt, 16)
    u = (np.array([o.x for o in opt.s.observations]) + 1) / 2
    d = np.max(np.abs(u[:, None, :] - u[None, :, :]), axis=2) + np.eye(len(u))
    assert d.min() > 1e-4


def test_pending_points_are_fantasised_so_parallel_proposals_differ():
    opt = Optimizer(_cfg())
    _drive(opt, 10)
    p1, p2, p3 = opt.ask(), opt.ask(), opt.ask()
    xs = np.array([p1.x, p2.x, p3.x])
    assert np.min([np.max(np.abs(xs[i] - xs[j])) for i in range(3) for j in range(i)]) > 1e-3
    for p in (p3, p1, p2):  # results arrive out of order
        opt.tell(p.id, Cosine()(dict(zip(("x1", "x2"), p.x, strict=True))))
    assert opt.hedge.updates == 3


def test_a_believed_pending_point_raises_the_incumbent():
    """Kriging believer: a pending point at the posterior-mean maximiser, believed above
    the best observation, is the incumbent for the next proposal, so EI (sd ~ 0 there)
    and PI with a margin look elsewhere instead of proposing it again."""
    checked = 0
    for seed in range(8):
        opt = Optimizer(from_dict({"seed": seed, "design": {"initial": 10}}))
        _drive(opt, 10)
        xm, mu, _ = opt.predicted_optimum()
        if mu <= opt.best()[1] + 0.02:
            continue
        checked += 1
        opt.s.pending[99] = Proposal(99, "bo", 0, [float(v) for v in xm])
        q = opt.ask()
        kinds = [(m.kind, m.z) for m in opt.members]
        far = np.max(np.abs((np.array(q.candidates) - xm) / 2), axis=1)  # unit box
        for (kind, z), d in zip(kinds, far, strict=True):
            if kind == "EI" or (kind == "PI" and z == 0.1):
                assert d > 0.02, (seed, kind, z, d)
    assert checked >= 3


def test_failed_evaluations_are_kept_out_of_the_surrogate():
    opt = Optimizer(_cfg())
    _drive(opt, 10)
    p = opt.ask()
    opt.tell(p.id, Evaluation.failed("solver blew up"))
    x, y = opt.data()
    assert len(y) == 10 and opt.n_evaluated == 11
    q = opt.ask()  # the campaign goes on and does not return to the failed point
    assert np.max(np.abs(np.array(q.x) - np.array(p.x))) > 1e-4


def test_stop_at_target_and_budget():
    cfg = from_dict(
        {"seed": 0, "design": {"initial": 10}, "optimizer": {"iterations": 50, "target": 0.15}}
    )
    res = Campaign(cfg, progress=False).run()
    assert res.best_value >= 0.15 and res.evaluations < 60
    cfg = from_dict(
        {
            "seed": 0,
            "design": {"initial": 10},
            "optimizer": {"iterations": 50, "max_evaluations": 13},
        }
    )
    assert Campaign(cfg, progress=False).run().evaluations == 13


@pytest.mark.parametrize("margin", ["standardised", "raw"])
def test_cosine_distribution_over_seeds(margin):
    """The study's check problem over eight seeds: none trapped at a local maximum."""
    best = []
    for seed in range(8):
        cfg = from_dict({"seed": seed, "optimizer": {"margin_units": margin}})
        best.append(Campaign(cfg, progress=False).run().best_value)
    assert min(best) >= 0.19
    assert np.median(best) >= 0.1995


# The hedged proposals (member, point) on the cosine mixture, 20-point design + 4
# iterations, seeds 0..2, from the optimiser before presets existed (commit d6c8fbe).
# The same members, and the same points to round-off: on the CPU that recorded them,
# and on an Intel Xeon, they are equal bit for bit, but another CPU's BLAS kernels
# and libm round differently, and an L-BFGS-B search's end point moves with that
# rounding (by up to 3.7e-8 on an AMD EPYC of family 23; 1.5e-14 at the first proposal).
# A change of the method moves a proposal by far more than the tolerance, or its member.
SEED_METHOD_ROUNDOFF = 1e-6
SEED_METHOD_COSINE = {
    0: [
        (2, (0.005182088702641284, 0.04083209288961365)),
        (6, (0.006986497486739837, 0.0432711299535342)),
        (0, (0.008276575897196043, 0.04402738048477198)),
        (1, (-0.031970398500561714, -0.0031624697148799896)),
    ],
    1: [
        (1, (0.03375831739453989, 0.01639136385339746)),
        (1, (0.03319612680593683, 0.015177053712865972)),
        (1, (0.03381043401058988, 0.013121789478627244)),
        (0, (0.034408561830236814, 0.011374472543740216)),
    ],
    2: [
        (1, (-0.01678670827665212, -0.17512048592818952)),
        (0, (0.0071492695286280985, -0.14882514510471967)),
        (3, (0.0919707828948056, -0.1152102311308504)),
        (0, (-0.039004830713742354, -0.17288335709135275)),
    ],
}


@pytest.mark.parametrize("seed", sorted(SEED_METHOD_COSINE))
def test_the_seed_preset_proposes_what_the_optimiser_did_before_presets(seed):
    cfg = from_dict(
        {
            "seed": seed,
            "objective": {"kind": "cosine"},
            "design": {"initial": 20},
            "optimizer": {"method": "seed", "iterations": 4},
        }
    )
    got = [(m, x) for phase, m, x, _ in _drive(Optimizer(cfg), 24) if phase == "bo"]
    want = SEED_METHOD_COSINE[seed]
    assert [m for m, _ in got] == [m for m, _ in want]
    np.testing.assert_allclose(
        [x for _, x in got], [x for _, x in want], rtol=0, atol=SEED_METHOD_ROUNDOFF
    )


class _Shuffled:
    """An executor of ``capacity`` evaluations in flight that hands results back in a
    random order (seeded): what several workers do when evaluations take varying
    times."""

    def __init__(self, capacity: int, seed: int):
        self.capacity = capacity
        self.rng = np.random.default_rng(seed)
        self.jobs = {}

    def submit(self, objective, x, progress=None):
        from spanbo.objectives.base import evaluate

        handle = object()
        self.jobs[handle] = evaluate(objective, x)
        return handle

    def wait_any(self, handles):
        h = handles[int(self.rng.integers(len(handles)))]
        return [(h, self.jobs.pop(h))]

    def shutdown(self):
        pass


def _shuffled_history(order: str, workers: int, seed: int):
    cfg = from_dict(
        {
            "seed": 3,
            "design": {"initial": 6},
            "optimizer": {"iterations": 5},
            "executor": {"workers": workers, "order": order},
        }
    )
    camp = Campaign(cfg, progress=False)
    camp.run(_Shuffled(workers, seed))
    keep = ("id", "x1", "x2", "objective", "member")
    return [tuple(r[k] for k in keep) for r in camp.rows]


@pytest.mark.parametrize("workers", [2, 3])
def test_results_told_in_proposal_order_give_one_history_for_every_arrival_order(workers):
    runs = [_shuffled_history("proposal", workers, seed) for seed in range(4)]
    assert all(r == runs[0] for r in runs)
    assert [int(r[0]) for r in runs[0]] == list(range(11))
    # told as they arrive, the same arrival orders give different histories
    told = [_shuffled_history("arrival", workers, seed) for seed in range(4)]
    assert len({tuple(sorted(r)) for r in told}) > 1


def test_the_robust_preset_resumes_exactly_and_reports_in_the_objective_s_units():
    cfg = _cfg(method="robust", restarts=1)
    assert (cfg.optimizer.warp, cfg.optimizer.priors) == ("yeo-johnson", True)
    full = _drive(Optimizer(cfg), 12)
    opt = Optimizer(cfg)
    first = _drive(opt, 11)
    state = json.loads(json.dumps(opt.state()))
    opt2 = Optimizer(cfg)
    opt2.load_state(state)
    assert first + _drive(opt2, 1) == full
    # the GP models warped values; the predicted optimum is back in cosine's units,
    # near the best observation (the maximum is 0.2)
    gp = opt2.gp()
    assert gp.warp is not None and gp.warp.lam != 1.0
    x, mean, sd = opt2.predicted_optimum()
    _, best = opt2.best()
    work, _ = gp.predict(x[None, :])
    assert mean == pytest.approx(float(gp.from_work(work)[0]), rel=1e-12)
    assert mean != pytest.approx(float(work[0]), rel=1e-3)  # the warp is not the identity
    y = opt2.data()[1]
    assert y.min() <= mean <= best + 3 * sd


def test_under_a_warp_pending_points_and_the_incumbent_are_in_working_units():
    opt = Optimizer(_cfg(method="robust", iterations=3, restarts=1))
    _drive(opt, 10)
    a = opt.ask()
    gp, fantasies = opt._fantasy_gp()
    # the believed value of the pending point is the posterior mean there, in the
    # working units the acquisitions use
    assert fantasies[0] == pytest.approx(opt.gp().predict(np.array([a.x]))[0][0], rel=1e-9)
    b = opt.ask()
    assert a.x != b.x
