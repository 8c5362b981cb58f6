"""The benchmark suite (python -m spanbo.benchmarks.suite): its functions against
their published optima, the shifted boxes, the table, the records, and one tiny run
of spanbo's method through the runner. No peer library is needed."""

import json

import numpy as np
import pytest
from scipy.optimize import minimize

from spanbo.benchmarks import suite
from spanbo.benchmarks.functions import PROBLEMS, SHIFT, ST_F, ST_X, eggholder
from spanbo.provenance import cpu_model

NAMES = list(PROBLEMS)


def test_the_suite_has_ten_functions_in_two_to_six_dimensions_and_two_noisy_ones():
    dims = {p.dim for p in PROBLEMS.values()}
    assert len(PROBLEMS) >= 10 and min(dims) == 2 and max(dims) == 6
    assert sum(p.noise_sd > 0 for p in PROBLEMS.values()) == 2


@pytest.mark.parametrize("name", NAMES)
def test_each_function_takes_its_published_optimum_at_its_published_minimisers(name):
    p = PROBLEMS[name]
    for m in p.minimisers:
        assert abs(p.value(np.array(m)) - p.published) <= p.tolerance, m


@pytest.mark.parametrize("name", NAMES)
def test_f_star_is_the_published_optimum_and_no_local_search_goes_below_it(name):
    p = PROBLEMS[name]
    assert abs(p.f_star - p.published) <= p.tolerance
    roundoff = 1e-12 * max(1.0, abs(p.f_star))
    for m in p.minimisers:
        assert p.value(np.array(m)) >= p.f_star - roundoff
        r = minimize(
            p.value,
            np.array(m, dtype=float),
            method="L-BFGS-B",
            bounds=[tuple(b) for b in p.bounds],
            options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 5000},
        )
        assert r.fun >= p.f_star - roundoff
        # and the minimum is reached there to a few ulps of the value (not merely bounded)
        assert r.fun <= p.f_star + 1e-9 * max(1.0, abs(p.f_star))


def test_styblinski_tang_minimum_is_the_root_of_its_derivative():
    assert abs(4 * ST_X**3 - 32 * ST_X + 5) < 1e-12
    assert ST_F == 0.5 * (ST_X**4 - 16 * ST_X**2 + 5 * ST_X)
    assert PROBLEMS["styblinski-tang"].f_star == 5 * ST_F


@pytest.mark.parametrize("name", NAMES)
def test_the_box_is_shifted_off_the_textbook_centre_and_keeps_the_minimisers(name):
    p = PROBLEMS[name]
    tb = np.array(p.textbook)
    width = tb[:, 1] - tb[:, 0]
    centre = p.bounds.mean(axis=1)
    if p.box == "shift":
        assert np.allclose(p.bounds - tb, SHIFT * width[:, None])
    else:  # cut: within the textbook box, its lower tenth gone
        assert np.all(p.bounds[:, 0] >= tb[:, 0]) and np.all(p.bounds[:, 1] <= tb[:, 1])
        assert np.allclose(centre - tb.mean(axis=1), SHIFT * width / 2)
    assert np.all(np.abs(centre - tb.mean(axis=1)) >= 0.05 * width - 1e-12)
    for m in p.minimisers:
        m = np.array(m)
        assert np.all(m >= p.bounds[:, 0]) and np.all(m <= p.bounds[:, 1]), m
        assert not np.allclose(m, centre)


def test_eggholder_goes_below_its_published_minimum_on_a_translated_box():
    # why its box is cut: the translated box [-409.6, 614.4]^2 holds lower values
    assert eggholder(np.array([[614.4, 367.27]]))[0] < -1000 < PROBLEMS["eggholder"].f_star


@pytest.mark.parametrize("name", [n for n in NAMES if PROBLEMS[n].noise_sd > 0])
def test_noisy_observations_have_the_stated_standard_deviation(name):
    p = PROBLEMS[name]
    x = p.bounds.mean(axis=1)
    rng = np.random.default_rng(0)
    e = np.array([p.observe(x, rng) for _ in range(4000)]) - p.value(x)
    assert abs(e.mean()) < 4 * p.noise_sd / np.sqrt(4000)
    assert abs(e.std() / p.noise_sd - 1) < 0.05
    assert p.regret(p.minimisers[0]) == pytest.approx(0.0, abs=1e-6)


def test_every_method_gets_the_same_design_and_values_for_a_seed():
    a = suite.initial_design("branin-noisy", 3)
    b = suite.initial_design("branin-noisy", 3)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    assert a[2].standard_normal() == b[2].standard_normal()  # and the same noise after it
    c = suite.initial_design("branin-noisy", 4)
    assert not np.array_equal(a[0], c[0])


def _rec(function, method, seed, regret, dim=2, initial=20, iterations=15):
    return dict(
        function=function,
        dim=dim,
        method=method,
        seed=seed,
        initial=initial,
        iterations=iterations,
        regret=regret,
    )


def test_the_table_from_hand_made_records():
    recs = [_rec("branin", "skopt", s, float(s + 1)) for s in range(10)]  # 1 .. 10
    recs += [_rec("branin", "spanbo", s, 0.5) for s in range(3)]
    recs += [_rec("hartmann6", "spanbo", 0, 2.0, dim=6, iterations=30)]
    rows = suite.summarise(recs)
    assert [(r["function"], r["method"]) for r in rows] == [
        ("branin", "spanbo"),
        ("branin", "skopt"),
        ("hartmann6", "spanbo"),
    ]
    sk = rows[1]
    # median of 1..10 is 5.5; the 90th percentile by linear interpolation is
    # 9 + 0.1 (10 - 9) = 9.1 (position 0.9 * 9 = 8.1); the worst is 10
    assert (sk["runs"], sk["median"], sk["p90"], sk["worst"]) == (10, 5.5, pytest.approx(9.1), 10)
    lines = suite.table(recs).splitlines()
    assert lines[0].startswith("| function | d | budget | method | runs | median regret")
    assert lines[2] == "| branin | 2 | 20 + 15 | spanbo | 3 | **0.5** | 0.5 | 0.5 |"
    assert lines[3] == "| branin | 2 | 20 + 15 | skopt | 10 | 5.5 | 9.1 | 10 |"
    assert lines[4] == "| hartmann6 | 6 | 20 + 30 | spanbo | 1 | **2** | 2 | 2 |"


def test_the_table_of_records_keeps_the_seeds_functions_and_methods_asked_for(tmp_path, capsys):
    recs = [_rec("branin", "skopt", s, float(s + 1)) for s in range(10)]  # 1 .. 10
    recs += [_rec("branin", "spanbo", s, 0.5) for s in range(3)]
    recs += [_rec("hartmann6", "spanbo", 0, 2.0, dim=6, iterations=30)]
    f = tmp_path / "r.jsonl"
    f.write_text("".join(json.dumps(r) + "\n" for r in recs))
    assert suite.main(["--records", str(f), "--table", "--seeds", "0-2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    # skopt's seeds 0..2: 1, 2, 3; spanbo's three unchanged; Hartmann-6 kept
    assert "| branin | 2 | 20 + 15 | skopt | 3 | 2 | 2.8 | 3 |" in lines
    assert "| branin | 2 | 20 + 15 | spanbo | 3 | **0.5** | 0.5 | 0.5 |" in lines
    assert len(lines) == 5
    assert suite.main(["--records", str(f), "--table", "--functions", "hartmann6"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[2:] == ["| hartmann6 | 6 | 20 + 30 | spanbo | 1 | **2** | 2 | 2 |"]
    assert suite.main(["--records", str(f), "--table", "--methods", "skopt"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[2:] == ["| branin | 2 | 20 + 15 | skopt | 10 | **5.5** | 9.1 | 10 |"]
    # wide: a column per method, median (worst), the runs where they differ
    assert suite.main(["--records", str(f), "--table", "--wide"]) == 0
    assert capsys.readouterr().out.splitlines() == [
        "| function | d | budget | spanbo | skopt |",
        "| --- | --- | --- | --- | --- |",
        "| branin | 2 | 20 + 15 | **0.5** (0.5, 3 runs) | 5.5 (10, 10 runs) |",
        "| hartmann6 | 6 | 20 + 30 | **2** (2, 1 runs) | - |",
    ]
    assert suite.main(["--records", str(f), "--table", "--wide", "--seeds", "0"]) == 0
    assert (
        capsys.readouterr().out.splitlines()[2]
        == "| branin | 2 | 20 + 15 | **0.5** (0.5) | 1 (1) |"
    )
    # the columns in the order --methods names them
    argv = ["--records", str(f), "--table", "--wide", "--methods", "skopt", "spanbo"]
    assert suite.main(argv) == 0
    assert capsys.readouterr().out.splitlines()[0] == "| function | d | budget | skopt | spanbo |"


def test_records_drop_a_torn_last_line_and_refuse_a_damaged_one(tmp_path):
    f = tmp_path / "r.jsonl"
    good = json.dumps(_rec("branin", "spanbo", 0, 0.1))
    f.write_text(good + "\n" + good[:20])
    assert len(suite.read_records([f, tmp_path / "missing.jsonl"])) == 1
    f.write_text(good + "\n{not json\n" + good + "\n")
    with pytest.raises(suite.BadInput, match=r"r\.jsonl: line 2: not a benchmark record"):
        suite.read_records([f])


def test_tasks_skip_the_runs_already_recorded_and_take_each_functions_budget():
    done = [("branin", "spanbo", 0, 20, 15)]
    t = suite.tasks(["branin", "hartmann3"], ["spanbo", "skopt"], [0, 1], 20, None, done)
    assert ("branin", "spanbo", 0, 20, 15) not in t
    assert t[0] == ("branin", "skopt", 0, 20, 15)
    assert ("hartmann3", "skopt", 1, 20, 30) in t and len(t) == 7


def test_the_default_methods_are_the_presets_and_the_peers_without_the_variants():
    assert suite.DEFAULT_METHODS == [
        *("spanbo", "spanbo-seed", "skopt", "bayes_opt", "botorch", "optuna")
    ]
    assert suite._parser().parse_args([]).methods is None  # the default ones
    a = suite._parser().parse_args(["--methods", "spanbo-log-uniform"])
    assert a.methods == ["spanbo-log-uniform"]
    assert suite.tasks(["branin"], suite.DEFAULT_METHODS, [0], 20, None)[0][1] == "spanbo"


def test_seeds_and_ranges():
    assert suite.parse_seeds(["0-19"]) == list(range(20))
    assert suite.parse_seeds(["3", "5", "7-9", "5"]) == [3, 5, 7, 8, 9]
    for bad in ("5-3", "x", "-1"):
        with pytest.raises(suite.BadInput, match="--seeds"):
            suite.parse_seeds([bad])


@pytest.mark.parametrize(
    "argv, what",
    [
        (["--functions", "nope"], "--functions: unknown function 'nope'"),
        (["--methods", "spanbo", "gpyopt"], "--methods: unknown method 'gpyopt'"),
        (["--seeds", "4-2"], "--seeds: '4-2'"),
        (["--iterations", "0"], "--iterations: 0"),
        (["--table"], "--table: needs --records"),
        (["--wide"], "--wide: only with --table"),
        (["--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_input_is_one_line_and_exit_code_2(argv, what, capsys):
    assert suite.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {what}") and err.count("\n") == 1


def test_a_tiny_run_of_spanbo_through_the_runner(tmp_path, capsys):
    rec = tmp_path / "runs.jsonl"
    argv = ["--functions", "branin", "--methods", "spanbo", "--seeds", "0-1"]
    argv += ["--initial", "6", "--iterations", "2", "--workers", "1", "--records", str(rec)]
    assert suite.main(argv) == 0
    runs = suite.read_records([rec])
    assert sorted(r["seed"] for r in runs) == [0, 1]
    for r in runs:
        assert (r["function"], r["method"], r["initial"], r["iterations"]) == (
            "branin",
            "spanbo",
            6,
            2,
        )
        # the best of the design and two more points: no worse than the design's best,
        # and no better than the global minimum
        assert -1e-12 <= r["regret"] <= r["design_regret"]
        assert 0 < r["cpu_s"] and 0 < r["wall_s"]
        assert r["cpu"] == cpu_model()
        assert r["regret"] == pytest.approx(PROBLEMS["branin"].regret(np.array(r["best_x"])))
    capsys.readouterr()
    assert suite.main(argv) == 0  # resumed: nothing left to do
    out = capsys.readouterr().out
    assert out.startswith("0 runs to do (2 records read)")
    assert rec.read_text().count("\n") == 2
    assert suite.main(["--records", str(rec), "--table"]) == 0
    assert "| branin | 2 | 6 + 2 | spanbo | 2 |" in capsys.readouterr().out


def test_the_suite_runs_spanbo_with_the_default_preset_and_with_the_seed_one():
    from spanbo.acquisition import DEFAULT_PORTFOLIO
    from spanbo.benchmarks.methods import METHODS, VARIANTS
    from spanbo.config import from_dict
    from spanbo.loop import Optimizer
    from spanbo.objectives import Evaluation

    p = PROBLEMS["six-hump-camel"]
    x0, y0, _ = suite.initial_design("six-hump-camel", 0, 6)
    seen = {}
    for name in ("spanbo", "spanbo-seed", *VARIANTS):
        xs = []

        def evaluate(x, xs=xs):
            xs.append(np.array(x))
            return p.value(np.array(x))

        info = METHODS[name](p.bounds, x0, y0, 1, 0, evaluate)
        seen[name] = (info["preset"], info.get("variant", {}), xs[0])
        assert set(info["fit"]) == {"noise", "signal", "length", "warp_lambda", "kernel"}
    assert seen["spanbo"][:2] == ("robust", {}) and seen["spanbo-seed"][:2] == ("seed", {})
    hedged = {"length_prior": "independent", "portfolio": DEFAULT_PORTFOLIO}
    assert seen["spanbo-hedged"][:2] == ("robust", hedged)
    assert seen["spanbo-log-uniform"][:2] == ("robust", {**hedged, "noise_prior": "log-uniform"})
    assert seen["spanbo-hedge-floor"][:2] == ("robust", {**hedged, "hedge_floor": 1.0})
    assert seen["spanbo-noise-1e-4"][:2] == ("robust", {**hedged, "noise": 1e-4})
    assert seen["spanbo-shared-ei"][1] == {"length_prior": "shared", "portfolio": ("EI0",)}
    for name in ("spanbo-ei-margin", "spanbo-ucb", "spanbo-max-4096", "spanbo-iso-ei"):
        assert seen[name][1]["length_prior"] == "shared"  # as their records were made
    # today's robust is the evidence variant: the same first proposal
    assert seen["spanbo-evidence"][1] == {"length_prior": "evidence"}
    assert np.array_equal(seen["spanbo-evidence"][2], seen["spanbo"][2])
    # each is the project's optimiser with that preset (and keys), as a configuration
    # names it
    for name, (preset, variant, x) in seen.items():
        cfg = from_dict(
            {
                "objective": {"kind": "command", "command": "true {x1} {x2}"},
                "variables": {
                    f"x{i + 1}": [float(lo), float(hi)] for i, (lo, hi) in enumerate(p.bounds)
                },
                "design": {"initial": 6},
                "optimizer": {"method": preset, "iterations": 1, **variant},
            }
        )
        opt = Optimizer(cfg)
        for y in y0:
            q = opt.ask()
            opt.tell(q.id, Evaluation(-float(y)))
        assert np.array_equal(opt.ask().x, x), name
    assert not np.array_equal(seen["spanbo"][2], seen["spanbo-seed"][2])


def test_the_true_noise_in_warped_units_is_the_noise_times_the_warps_slope():
    from spanbo.benchmarks import noise_fits

    x, y = noise_fits.observations("branin-noisy", 0, extra=4)
    assert x.shape == (24, 2) and len(y) == 24
    x0, y0, _ = suite.initial_design("branin-noisy", 0)
    assert np.array_equal(x[:20], x0) and np.array_equal(y[:20], -y0)
    gp = noise_fits.fit("branin-noisy", x, y, 0, "log-uniform")
    assert gp.settings.noise_prior == "log-uniform" and gp.settings.kernel == "matern52"
    h = 1e-6
    slope = (gp.warp.forward(y + h) - gp.warp.forward(y - h)) / (2 * h)
    assert np.allclose(noise_fits.true_noise(gp, y, 0.5), 0.5 * slope, rtol=1e-5)
    x, y = noise_fits.observations("branin-noisy", 0, extra=0)
    assert np.array_equal(x, x0) and np.array_equal(y, -y0)
