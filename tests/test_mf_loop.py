import json

import numpy as np
import pytest
from click.testing import CliRunner

from spanbo.cli import main
from spanbo.mf_loop import (
    MultiFidelityOptimizer,
    initial_sizes,
    nested_design,
    run_multi_fidelity,
    single_fidelity_initial,
)
from spanbo.objectives import MULTI_FIDELITY, Branin, BraninMF, ForresterMF, Hartmann3, Hartmann3MF


def _box(cls, n, seed=0):
    b = np.array(cls.default_bounds)
    return b[:, 0] + np.random.default_rng(seed).uniform(size=(n, len(b))) * (b[:, 1] - b[:, 0])


@pytest.mark.parametrize("mf,sf", [(BraninMF, Branin), (Hartmann3MF, Hartmann3)])
def test_the_top_level_is_the_single_fidelity_problem(mf, sf):
    x = _box(mf, 500)
    assert np.array_equal(mf.f_level(-1, x), sf.f(x)) and np.array_equal(mf.f(x), sf.f(x))
    assert mf.optimum == sf.optimum
    for lev in range(len(mf.levels) - 1):
        c = np.corrcoef(mf.f_level(lev, x), sf.f(x))[0, 1]
        assert 0.99 < c < 1.0  # close, not equal: the literature's cheap levels


def test_forrester_levels_in_closed_form():
    x = np.array([[0.0], [0.5], [0.75724876], [1.0]])
    f = (6 * x[:, 0] - 2) ** 2 * np.sin(12 * x[:, 0] - 4)
    assert np.allclose(ForresterMF.f(x), -f)
    assert np.allclose(ForresterMF.f_level(0, x), -(0.5 * f + 10 * (x[:, 0] - 0.5) - 5))
    assert ForresterMF.f(x)[2] == pytest.approx(ForresterMF.optimum, abs=1e-7)
    assert np.all(ForresterMF.f(_box(ForresterMF, 5000)) <= ForresterMF.optimum + 1e-12)


@pytest.mark.parametrize("cls", list(MULTI_FIDELITY.values()))
def test_costs_are_in_top_level_units_and_increase(cls):
    assert cls.costs[-1] == 1.0 and list(cls.costs) == sorted(cls.costs)
    assert len(cls.costs) == len(cls.levels)
    ev = cls().evaluate(dict(zip(cls.names, _box(cls, 1)[0], strict=True)), 0)
    assert ev.status == "ok"


def test_the_initial_design_is_nested_and_sized_by_the_rule():
    assert initial_sizes(3, 10.0, 3) == (30, 9, 3)
    assert initial_sizes(2, 20.0, 3)[-1] == 3 and initial_sizes(3, 20.0, 3)[-1] == 4
    sizes = initial_sizes(2, 10.0, 3)
    assert sizes == (20, 8, 3)
    d = nested_design(np.array(Branin.default_bounds), sizes, 4)
    assert [len(x) for x in d] == list(sizes)
    for lo, hi in zip(d[:-1], d[1:], strict=True):
        for p in hi:
            assert np.min(np.max(np.abs(lo - p), axis=1)) == 0.0
    assert single_fidelity_initial(30, 2) == 10 and single_fidelity_initial(60, 3) == 20
    assert single_fidelity_initial(5, 3) == 4


def _drive(opt, problem):
    log = []
    while (p := opt.ask()) is not None:
        ev = problem.evaluate(dict(zip(problem.names, p.x, strict=True)), p.level)
        opt.tell(p.id, ev.value)
        log.append((p.phase, p.level, tuple(p.x), ev.value))
    return log


def test_a_run_keeps_to_its_budget_ends_at_the_top_and_repeats_for_a_seed():
    prob = ForresterMF()
    runs = []
    for _ in range(2):
        opt = MultiFidelityOptimizer(prob.default_bounds, prob.costs, 9.0, seed=0)
        runs.append(_drive(opt, prob))
        assert opt.spent <= 9.0 + 1e-9 and opt.spent > 9.0 - 1.0
        assert runs[-1][-1][1] == 1  # the last evaluation is a top-level one,
        assert opt.s.done[-1].phase == "final"  # at the argmax of the top-level mean
        x, v = opt.recommend()
        xt, yt = opt.data(1)
        assert v == float(np.max(yt))  # deterministic: the best top-level observation
    assert runs[0] == runs[1]
    assert {lev for ph, lev, _, _ in runs[0] if ph == "bo"} == {0, 1}


def test_the_final_evaluation_is_dropped_only_at_a_point_already_evaluated(monkeypatch):
    """The last top-level evaluation goes to the argmax of the top-level mean even when
    that argmax lies within the maximiser's duplicate_tol of an evaluated point (the
    matrix it would ill-condition is never fitted again); only the very point already
    evaluated there is left to the hedge."""
    import spanbo.mf_loop as mf_loop
    from spanbo.defaults import MF_FINAL_SAME_TOL

    prob = ForresterMF()
    opt = MultiFidelityOptimizer(prob.default_bounds, prob.costs, 7.0, seed=0)
    _drive(opt, prob)
    assert not opt.s.pending and opt.budget - opt.committed < 2 * opt.costs[opt.top]
    xt, _ = opt.data(opt.top)
    span = opt.bounds[:, 1] - opt.bounds[:, 0]
    near = xt[0] + 0.5 * opt.max_settings.duplicate_tol * span
    assert opt.max_settings.duplicate_tol > 1e3 * MF_FINAL_SAME_TOL
    for x, fires in ((near, True), (xt[0].copy(), False)):
        monkeypatch.setattr(mf_loop, "maximise_mean", lambda *a, x=x: (x, 0.0, 0.0))
        p = opt._ask_final()
        assert (p is not None) == fires
        if fires:
            assert p.phase == "final" and p.level == opt.top and p.x == [float(v) for v in near]


def test_the_recommendation_is_the_best_top_level_observation_whatever_the_model():
    """The recommended point is read from the top level's observations alone: with a
    model whose mean ranks them the other way round it is still the best of them."""
    prob = ForresterMF()
    opt = MultiFidelityOptimizer(prob.default_bounds, prob.costs, 7.0, seed=0)
    _drive(opt, prob)
    xt, yt = opt.data(opt.top)

    class Reversed:
        def predict(self, x, level=None):
            return -np.asarray(yt, dtype=float), np.ones(len(yt))

    opt.model = lambda: Reversed()
    x, v = opt.recommend()
    i = int(np.argmax(yt))
    assert v == float(yt[i]) and np.array_equal(x, xt[i])


def test_the_level_rule_weighs_correlation_by_cost():
    """Equal costs: the top level always wins (its correlation with itself is 1); a
    low level is excluded where it was evaluated; a cheap level wins far from its data
    when it is well correlated with the top level."""
    prob = BraninMF()
    opt = MultiFidelityOptimizer(prob.default_bounds, prob.costs, 20.0, seed=0)
    while opt.s.issued_initial < len(opt.s.initial):
        p = opt.ask()
        opt.tell(p.id, prob.evaluate(dict(zip(prob.names, p.x, strict=True)), p.level).value)
    mf = opt.model()
    far = np.array([7.7, 13.3])
    scores = opt.level_scores(mf, far)
    _, sd = mf.predict(far[None, :])
    assert scores[2] == pytest.approx(1.0 - mf.noise_sd(2) / sd[0], rel=1e-12)
    assert scores[0] > scores[2]
    x0 = np.array(opt.data(0)[0][5])
    assert opt.level_scores(mf, x0)[0] is None
    equal = MultiFidelityOptimizer(prob.default_bounds, (1.0, 1.0, 1.0), 40.0, seed=0)
    equal.s, equal._cache = opt.s, None
    s = equal.level_scores(equal.model(), far)
    assert int(np.argmax(s)) == 2


def test_lower_levels_do_not_take_the_place_of_the_last_top_level_evaluations():
    """With 2.05 top-level evaluations left (MF_END_TOP = 2 of them fit), the lowest
    level (0.01) still fits beside them and the middle one (0.1) does not; with 3.05
    left both may be chosen, with exactly 2 neither, with 1.5 both again (0.5 is left
    beside the one that fits) and with 1.05 the lowest alone."""
    from spanbo.defaults import MF_END_TOP

    prob = BraninMF()
    opt = MultiFidelityOptimizer(prob.default_bounds, prob.costs, 20.0, seed=0)
    while opt.s.issued_initial < len(opt.s.initial):
        p = opt.ask()
        opt.tell(p.id, prob.evaluate(dict(zip(prob.names, p.x, strict=True)), p.level).value)
    mf, far = opt.model(), np.array([7.7, 13.3])
    assert MF_END_TOP == 2
    for left, allowed in (
        (3.05, [0, 1, 2]),
        (2.05, [0, 2]),
        (2.0, [2]),
        (1.5, [0, 1, 2]),
        (1.05, [0, 2]),
    ):
        opt.budget = opt.committed + left
        scores = opt.level_scores(mf, far)
        assert [lev for lev, s in enumerate(scores) if s is not None] == allowed, left


def test_multi_fidelity_finds_forrester_over_seeds():
    """Forrester's problem at a budget of 8 top-level evaluations: most seeds end
    within 1e-3 of the maximum (a run may stop at the local maximum near x = 0.14:
    seeds 3 and 4 of 0..5 do)."""
    regrets = [run_multi_fidelity("forrester-mf", 8.0, seed)["regret"] for seed in range(4)]
    assert np.median(regrets) < 1e-3
    assert sum(r < 1e-3 for r in regrets) >= 3


def test_cli_budget_runs_and_bad_input():
    r = CliRunner().invoke(
        main, ["test-function", "forrester-mf", "--budget", "6", "--seed", "1", "--json"]
    )
    assert r.exit_code == 0, r.output
    d = json.loads(r.output.strip().splitlines()[-1])
    assert {"best_value", "best_x", "cost", "evaluations"} <= set(d)
    assert d["cost"] <= 6 and d["evaluations"] == sum(d["evaluations_per_level"].values())
    r = CliRunner().invoke(
        main, ["test-function", "forrester-mf", "--budget", "6", "--single-fidelity", "--json"]
    )
    d = json.loads(r.output.strip().splitlines()[-1])
    assert (
        r.exit_code == 0 and d["cost"] == 6 and d["evaluations_per_level"] == {"low": 0, "high": 6}
    )
    for argv in (
        ["test-function", "forrester-mf"],
        ["test-function", "branin", "--budget", "5"],
        ["test-function", "branin-mf", "--budget", "2"],
        ["test-function", "branin-mf", "--budget", "4.5", "--single-fidelity"],
    ):
        r = CliRunner().invoke(main, argv)
        assert r.exit_code == 2 and r.output.startswith("error: "), (argv, r.output)


@pytest.mark.parametrize("per_dim,top", [(0.0, 3), (6.0, 6), (4.5, 5)])
def test_the_top_level_stops_only_after_its_minimum_of_evaluations(per_dim, top):
    """A stop tolerance so large that every level's largest EI is below it: the cheap
    level is dropped at the first hedged proposal, and the run ends at the first ask
    after the top level has ceil(per_dim x d) evaluations (d = 1), never before; the
    nested design gives it 3."""
    prob = ForresterMF()
    opt = MultiFidelityOptimizer(
        prob.default_bounds,
        prob.costs,
        50.0,
        seed=1,
        initial=(5, 3),
        stop_tolerance=1e9,
        stop_min_top_per_dim=per_dim,
    )
    _drive(opt, prob)
    low, high = opt.s.exhausted
    assert low["level"] == 0 and low["at"] == 8  # the first ask after the design
    assert high["level"] == 1 and opt.stop_reason() is high
    assert opt.counts() == [5, top] and high["at"] == 5 + top
    assert 0 <= high["max_ei"] < high["tolerance"] * high["error"]
    assert opt.spent < 50.0 - 10.0  # the budget did not end it
