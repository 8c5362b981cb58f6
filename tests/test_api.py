"""The Python API (spanbo.maximize / minimize / Optimizer / Campaign) and the scripts
in examples/: the same optimiser as the command line (equal results for the same
problem, seed and budget), run directories that `spanbo report` reads and a second
call resumes, failed evaluations instead of exceptions, one-line argument errors."""

import ast
import json
import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, python
from helpers import spanbo as spanbo_cli

import spanbo
from spanbo.campaign import Campaign
from spanbo.config import from_dict
from spanbo.history import read_rows
from spanbo.objectives import Branin, Cosine, Evaluation

COSINE_BOX = {"x1": (-1.0, 1.0), "x2": (-1.0, 1.0)}
NO_PLOTS = {"plots": {"enabled": False}}
TIMING = ("wall_s", "started", "finished")


def cosine(x1, x2):
    """The study's check problem, exactly as spanbo's own cosine objective computes it."""
    return float(Cosine.f(np.array([x1, x2]))[0])


def neg_cosine(x1, x2):
    return -cosine(x1, x2)


def _points(history):
    return [(r["id"], r["x1"], r["x2"], r["objective"], r["member"]) for r in history]


# -- the same optimiser as the command line ------------------------------------------
SEED = {"optimizer": {"method": "seed"}}


def test_a_python_function_and_ask_tell_default_to_the_robust_preset():
    assert spanbo.Optimizer(COSINE_BOX).config.optimizer.method == "robust"
    assert spanbo.Optimizer(COSINE_BOX, config=SEED).config.optimizer.method == "seed"
    ref = spanbo.maximize(cosine, COSINE_BOX, n_initial=6, n_iter=2, seed=2)
    # the registered cosine keeps the study's preset; named, the robust one runs alike
    named = {"optimizer": {"method": "robust"}}
    by_name = Campaign("cosine", n_initial=6, n_iter=2, seed=2, config=named, progress=False)
    assert _points(by_name.run().history) == _points(ref.history)
    seed = spanbo.maximize(cosine, COSINE_BOX, n_initial=6, n_iter=2, seed=2, config=SEED)
    assert _points(seed.history)[:6] == _points(ref.history)[:6]  # the same design
    assert _points(seed.history) != _points(ref.history)


def test_maximize_equals_test_function_cosine_bit_for_bit():
    p = spanbo_cli(
        "test-function", "cosine", "--seed", 1, "--initial", 8, "--iterations", 4, "--json",
        "--quiet",
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    cli = json.loads(p.stdout.strip().splitlines()[-1])
    # a Python function gets the robust preset by default; named, the study's
    res = spanbo.maximize(cosine, COSINE_BOX, n_initial=8, n_iter=4, seed=1, config=SEED)
    for key in ("best_x", "best_value", "predicted_x", "predicted_mean", "predicted_sd"):
        assert getattr(res, key) == cli[key], key
    assert (res.evaluations, res.failed, res.iterations) == (12, 0, 4)
    assert len(res.history) == 12 and [r["id"] for r in res.history] == list(range(12))
    assert [r["phase"] for r in res.history] == ["initial"] * 8 + ["bo"] * 4
    assert all(r["objective"] == cosine(r["x1"], r["x2"]) for r in res.history)
    assert max(r["objective"] for r in res.history) == res.best_value


def test_ask_tell_registered_name_and_list_bounds_give_the_same_run():
    ref = spanbo.maximize(cosine, COSINE_BOX, n_initial=6, n_iter=3, seed=2, config=SEED)
    opt = spanbo.Optimizer(COSINE_BOX, n_initial=6, seed=2, config=SEED)
    told = []
    for _ in range(9):
        x = opt.ask()
        assert list(x) == ["x1", "x2"]
        opt.tell(x, cosine(**x))
        told.append((x["x1"], x["x2"]))
    assert told == [(r["x1"], r["x2"]) for r in ref.history]
    assert opt.best() == (ref.best_x, ref.best_value) and opt.n_told == 9
    assert opt.predicted_optimum() == (ref.predicted_x, ref.predicted_mean, ref.predicted_sd)
    by_name = Campaign("cosine", n_initial=6, n_iter=3, seed=2, progress=False).run()
    by_list = spanbo.maximize(
        lambda v: cosine(*v), [(-1.0, 1.0), (-1.0, 1.0)], n_initial=6, n_iter=3, seed=2, config=SEED
    )
    cfg = from_dict({"seed": 2, "design": {"initial": 6}, "optimizer": {"iterations": 3}})
    by_cfg = Campaign(cfg, progress=False).run()
    for other in (by_name, by_list, by_cfg):
        assert _points(other.history) == _points(ref.history)
        assert other.predicted_mean == ref.predicted_mean


def test_minimize_is_maximize_of_the_negation_in_the_functions_own_values(tmp_path):
    up = spanbo.maximize(cosine, COSINE_BOX, n_initial=6, n_iter=3, seed=0)
    down = spanbo.minimize(
        neg_cosine, COSINE_BOX, n_initial=6, n_iter=3, seed=0, run_dir=tmp_path / "r",
        config=NO_PLOTS,
    )  # fmt: skip
    assert [(r["x1"], r["x2"]) for r in down.history] == [(r["x1"], r["x2"]) for r in up.history]
    assert [r["objective"] for r in down.history] == [-r["objective"] for r in up.history]
    assert down.best_value == -up.best_value == min(r["objective"] for r in down.history)
    assert down.best_value == neg_cosine(**down.best_x)
    assert (down.predicted_x, down.predicted_mean) == (up.predicted_x, -up.predicted_mean)
    # history.csv holds the value maximised, as for a command with sense = "min"
    rows = read_rows(tmp_path / "r" / "history.csv")
    assert [float(r["objective"]) for r in rows] == [-r["objective"] for r in down.history]


# -- run directories ---------------------------------------------------------------------
def test_a_run_directory_is_a_campaigns_that_report_reads_and_a_second_call_resumes(tmp_path):
    calls = []

    def f(x1, x2):
        calls.append((x1, x2))
        return cosine(x1, x2)

    d = tmp_path / "run"
    kw = dict(n_initial=6, seed=3, run_dir=d)
    few = {"plots": {"snapshots": [0], "contrast_grids": [], "resolution": 20}}
    first = spanbo.maximize(f, COSINE_BOX, n_iter=2, config=few, **kw)
    assert first.run_dir == str(d) and len(calls) == 8
    for name in ("history.csv", "state.json", "config.toml", "run.json", "result.json", ".lock"):
        assert (d / name).exists(), name
    assert sorted(p.name for p in (d / "figures").iterdir())  # as spanbo optimize draws them
    kw["config"] = NO_PLOTS  # [plots] may change on resume
    again = spanbo.maximize(f, COSINE_BOX, n_iter=5, **kw)  # resumes: 3 more iterations
    assert len(calls) == 11 and len(again.history) == 11
    assert calls[:8] == [(r["x1"], r["x2"]) for r in first.history]
    whole = spanbo.maximize(cosine, COSINE_BOX, n_iter=5, n_initial=6, seed=3)
    assert _points(again.history) == _points(whole.history)
    assert again.predicted_mean == whole.predicted_mean
    done = spanbo.maximize(f, COSINE_BOX, n_iter=5, **kw)  # nothing left to evaluate
    assert len(calls) == 11 and _points(done.history) == _points(whole.history)
    p = spanbo_cli("report", d, "--json")
    assert p.returncode == 0, p.stderr
    rep = json.loads(p.stdout.strip().splitlines()[-1])
    assert rep["evaluations"] == 11 and rep["best_value"] == whole.best_value
    assert rep["predicted_mean"] == pytest.approx(whole.predicted_mean, abs=1e-12)
    # the command line does not run a Python function's campaign: one line, exit 2
    p = spanbo_cli("optimize", d / "config.toml", "--out", d, "--quiet")
    assert p.returncode == 2 and p.stderr.count("\n") == 1
    assert p.stderr.startswith("error: objective.kind: 'python' (test_api:")
    # another function is another study: refused, the directory untouched
    before = (d / "history.csv").read_bytes()
    with pytest.raises(ValueError, match=r"^run_dir: .* changed: objective.python.function"):
        spanbo.maximize(cosine, COSINE_BOX, n_iter=6, **kw)
    assert (d / "history.csv").read_bytes() == before


class Interrupt:
    """A function that raises KeyboardInterrupt (Ctrl-C) at its n-th call."""

    def __init__(self, n):
        self.n, self.calls = n, 0

    def __call__(self, x1, x2):
        self.calls += 1
        if self.calls == self.n:
            raise KeyboardInterrupt
        return cosine(x1, x2)


@pytest.mark.parametrize("stop_at", [4, 8])
def test_an_interrupted_run_directory_resumes_to_the_uninterrupted_run(tmp_path, stop_at):
    d = tmp_path / "run"
    kw = dict(n_initial=6, n_iter=3, seed=4, config=NO_PLOTS)
    with pytest.raises(KeyboardInterrupt):
        spanbo.maximize(Interrupt(stop_at), COSINE_BOX, run_dir=d, **kw)
    assert len(read_rows(d / "history.csv")) == stop_at - 1
    resumed = spanbo.maximize(Interrupt(0), COSINE_BOX, run_dir=d, **kw)
    whole = spanbo.maximize(cosine, COSINE_BOX, **kw)
    assert _points(resumed.history) == _points(whole.history)
    assert [{k: v for k, v in r.items() if k not in TIMING} for r in resumed.history] == [
        {k: v for k, v in r.items() if k not in TIMING} for r in whole.history
    ]


# -- what a callable may do -----------------------------------------------------------------
def test_exceptions_and_bad_values_are_failed_evaluations_with_one_line_reasons():
    def f(p):  # one dict argument
        x = p["x"]
        if x < 0.2:
            raise ValueError("x too small\nsecond line")
        if x < 0.4:
            return float("nan")
        if x < 0.6:
            return "a string"
        if x < 0.8:
            return Evaluation(None, "failed", "own reason")
        return Evaluation(np.float64(1.0 - x), info={"drag": 2 * x})

    res = spanbo.maximize(f, {"x": (0.0, 1.0)}, n_initial=10, n_iter=2, seed=0)
    errors = {r["error"] for r in res.history if r["status"] == "failed"}
    assert errors == {
        "ValueError: x too small | second line",
        "objective is not finite: nan",
        "the objective returned a str, not a number",
        "own reason",
    }
    for r in res.history:
        x = r["x"]
        assert (r["status"] == "ok") == (x >= 0.8)
        if r["status"] == "ok":
            assert r["objective"] == 1.0 - x and r["info"] == {"drag": 2 * x}
        else:
            assert r["objective"] is None
        if x < 0.2:  # where it raised
            assert re.fullmatch(r".*test_api\.py:\d+", r["info"]["where"])
    assert res.best_value == max(1.0 - r["x"] for r in res.history if r["x"] >= 0.8)


def test_a_campaign_whose_every_evaluation_fails_is_one_line():
    def broken(x):
        raise RuntimeError("no licence")

    with pytest.raises(ValueError, match="^objective: all 4 evaluations .* RuntimeError: no lic"):
        spanbo.maximize(broken, {"x": (0, 1)}, n_initial=4, n_iter=2)


os.environ.setdefault("SPANBO_TEST_DRIVER", str(os.getpid()))  # kept by worker processes


def sign_by_process(x):
    """x in the driver's process, -x in any other."""
    return x if str(os.getpid()) == os.environ["SPANBO_TEST_DRIVER"] else -x


def test_process_workers_need_a_picklable_callable():
    unpicklable = r"^objective: .*<lambda> cannot be pickled .* worker processes \(workers = 2\)"
    with pytest.raises(TypeError, match=unpicklable):
        spanbo.maximize(lambda x: x, {"x": (0, 1)}, workers=2)
    res = spanbo.maximize(sign_by_process, {"x": (0.5, 1.0)}, n_initial=4, n_iter=0, workers=2)
    assert all(r["objective"] == -r["x"] for r in res.history)  # evaluated in the workers
    res = spanbo.maximize(sign_by_process, {"x": (0.5, 1.0)}, n_initial=4, n_iter=0)
    assert all(r["objective"] == r["x"] for r in res.history)  # workers = 1: in this process


# -- bad arguments ---------------------------------------------------------------------
def f2(x, y):
    return x + y


BAD = [
    (dict(bounds={"x": (1, 0), "y": (0, 1)}), ValueError, "bounds['x']: empty or inverted"),
    (dict(bounds={"x": (0, math.inf), "y": (0, 1)}), ValueError, "bounds['x']: bounds must be"),
    (dict(bounds={"x": (math.nan, 1), "y": (0, 1)}), ValueError, "bounds['x']: bounds must be"),
    (dict(bounds={"x": (-1e308, 1e308), "y": (0, 1)}), ValueError, "bounds['x']: the width"),
    (dict(bounds={"x": (0,), "y": (0, 1)}), TypeError, "bounds['x']: must be a pair"),
    (dict(bounds={"x": ("0", 1), "y": (0, 1)}), TypeError, "bounds['x']: bounds must be numbers"),
    (dict(bounds={"x": (True, 1), "y": (0, 1)}), TypeError, "bounds['x']: bounds must be numbers"),
    (dict(bounds={}), ValueError, "bounds: at least one design variable"),
    (dict(bounds="x"), TypeError, "bounds: must be a dict"),
    (dict(bounds={"x": (0, 1), "id": (0, 1)}), ValueError, "bounds['id']: the name of a hist"),
    (dict(bounds={"x": (0, 1), "y z": (0, 1)}), ValueError, "bounds['y z']: a variable name"),
    (dict(bounds={"x": (0, 1), 3: (0, 1)}), TypeError, "bounds[3]: a variable name must be"),
    (dict(bounds=[(0, 1), (2, 1)]), ValueError, "bounds[1]: empty or inverted"),
    (dict(n_iter=-1), ValueError, "n_iter: must be in [0, "),
    (dict(n_iter=2.5), TypeError, "n_iter: must be an integer"),
    (dict(n_initial=1), ValueError, "n_initial: must be in [2, "),
    (dict(n_initial="5"), TypeError, "n_initial: must be an integer"),
    (dict(seed=-1), ValueError, "seed: must be >= 0"),
    (dict(workers=0), ValueError, "workers: must be in [1, "),
    (dict(minimize="yes"), TypeError, "minimize: must be True or False"),
    (dict(config=[1]), TypeError, "config: must be a dict"),
    (dict(config={"optimizer": {"eta": math.inf}}), ValueError, "config['optimizer']['eta']:"),
    (dict(config={"optimizer": {"bogus": 1}}), ValueError, "config['optimizer']['bogus']: unkn"),
    (dict(config={"colour": 1}), ValueError, "config['colour']: unknown key"),
    (dict(n_iter=3, config={"optimizer": {"iterations": 4}}), ValueError, "n_iter: also given"),
    (dict(func="nonesuch"), ValueError, "objective: unknown objective 'nonesuch'"),
    (dict(func=3), TypeError, "objective: must be a callable or the name"),
    (dict(func=lambda a, b: 0.0), TypeError, "objective: "),
    (dict(func="branin", bounds={"a": (0, 1)}), ValueError, "bounds: objective 'branin' takes"),
    (dict(func="branin", bounds=None, minimize=True), ValueError, "minimize: objective 'branin'"),
    (dict(bounds=None), TypeError, "bounds: required for a callable"),
    (dict(run_dir=3), TypeError, "run_dir: must be a path"),
]


@pytest.mark.parametrize("kw, exc, start", BAD, ids=[b[2][:30] for b in BAD])
def test_bad_arguments_raise_one_line_naming_the_argument(tmp_path, kw, exc, start):
    kw = dict(kw)
    func = kw.pop("func", f2)
    bounds = kw.pop("bounds", {"x": (0, 1), "y": (0, 1)})
    run_dir = kw.pop("run_dir", tmp_path / "run")
    minimize = kw.pop("minimize", False)
    with pytest.raises(exc) as info:
        if minimize is True:
            spanbo.minimize(func, bounds, run_dir=run_dir, **kw)
        elif isinstance(run_dir, Path):
            Campaign(func, run_dir, bounds=bounds, minimize=minimize, **kw)
        else:
            spanbo.maximize(func, bounds, run_dir=run_dir, **kw)
    msg = str(info.value)
    assert msg.startswith(start) and "\n" not in msg, msg
    assert not (tmp_path / "run").exists()  # refused before anything is written


def test_optimizer_refuses_bad_tells_in_one_line():
    opt = spanbo.Optimizer({"x": (0, 1), "y": (0, 1)}, n_initial=4)
    x = opt.ask()
    cases = [
        ({"x": 0.123, "y": 0.5}, 1.0, ValueError, "x: not a point that ask() returned"),
        ({"x": x["x"]}, 1.0, ValueError, "x: missing y"),
        ({**x, "z": 1}, 1.0, ValueError, "x: unknown variables z"),
        ("x", 1.0, TypeError, "x: must be the dict ask() returned"),
        (x, math.nan, ValueError, "y: must be finite"),
        (x, "1", TypeError, "y: must be a number"),
    ]
    for point, y, exc, start in cases:
        with pytest.raises(exc) as info:
            opt.tell(point, y)
        assert str(info.value).startswith(start) and "\n" not in str(info.value)
    assert opt.pending == [x] and opt.n_told == 0  # nothing was told
    opt.tell([x["x"], x["y"]], None)  # its values in order; None: a failed evaluation
    assert opt.pending == [] and opt.n_told == 1 and opt.best() == (None, None)
    for _ in range(3):
        opt.ask()
    with pytest.raises(RuntimeError, match="^ask: the 4 points of the initial design are asked"):
        opt.ask()
    with pytest.raises(ValueError, match="^x: not a point"):
        opt.tell(x, 1.0)  # told already
    with pytest.raises(ValueError, match="^predicted_optimum: no value told yet"):
        opt.predicted_optimum()
    with pytest.raises(TypeError, match="^Campaign: bounds only with an objective"):
        Campaign(from_dict({}), bounds={"x": (0, 1)})


def test_a_campaign_draws_no_figures_maximize_does(tmp_path):
    few = {"plots": {"snapshots": [0], "contrast_grids": [], "resolution": 20}}
    kw = dict(bounds=COSINE_BOX, n_initial=4, n_iter=0, seed=1, config=few)
    res = Campaign(cosine, tmp_path / "camp", progress=False, **kw).run()
    assert res.evaluations == 4 and (tmp_path / "camp" / "history.csv").exists()
    assert not (tmp_path / "camp" / "figures").exists()
    spanbo.maximize(cosine, run_dir=tmp_path / "max", **kw)
    assert {p.name for p in (tmp_path / "max" / "figures").iterdir()} >= {"history.png"}


def test_import_spanbo_is_light():
    code = (
        "import sys, spanbo; light = set(sys.modules); spanbo.Optimizer; "
        "r = spanbo.maximize(lambda x: -x * x, {'x': (-1, 1)}, n_initial=3, n_iter=1); "
        "print(sorted(m for m in light if m.startswith(('numpy', 'scipy', 'spanbo.')))); "
        "print(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('matplotlib', 'dask', 'distributed')))"
    )
    # A run loads the extension (the config reads the solver's case spec), never the
    # plotting or cluster libraries; `import spanbo` alone loads none of them.
    p = python("-X", "importtime", "-c", code)
    assert p.returncode == 0, p.stderr
    assert p.stdout.splitlines() == ["[]", "[]"]
    imported = {line.rsplit("|", 1)[-1].strip() for line in p.stderr.splitlines() if "|" in line}
    assert "spanbo.api" in imported
    assert not any(m.startswith(("matplotlib", "dask", "distributed")) for m in imported)


# -- the examples --------------------------------------------------------------------
def test_example_maximize_branin():
    p = python(ROOT / "examples" / "maximize_branin.py")
    assert p.returncode == 0, p.stderr
    m = re.match(r"best evaluated: (\S+) at (\{.*\}) \(25 evaluations\)$", p.stdout.splitlines()[0])
    best, x = float(m[1]), ast.literal_eval(m[2])
    assert best == pytest.approx(Branin.f(np.array([x["x1"], x["x2"]]))[0], abs=1e-6)
    assert Branin.optimum - best < 0.1  # near the maximum, -0.397887 (the box's range: 308)
    assert p.stdout.splitlines()[1].startswith("surrogate optimum: ")


def test_example_ask_tell():
    p = python(ROOT / "examples" / "ask_tell.py")
    assert p.returncode == 0, p.stderr
    m = re.match(r"best evaluated: (\S+) at x = (\S+), y = (\S+)$", p.stdout.splitlines()[0])
    best, x, y = map(float, m.groups())
    assert best == pytest.approx((x - 0.5) ** 2 + 2 * (y - 1) ** 2, abs=1e-3)
    assert best < 0.05  # the minimum is 0 at (0.5, 1)
    assert p.stdout.splitlines()[1].startswith("surrogate optimum: ")


def test_example_own_objective_campaign(tmp_path):
    d = tmp_path / "run"
    p = python(ROOT / "examples" / "own_objective_campaign.py", d)
    assert p.returncode == 0, p.stderr
    rows = read_rows(d / "history.csv")
    assert len(rows) == 18
    failed = [r for r in rows if r["status"] == "failed"]
    assert all(float(r["alpha"]) > 14 for r in failed)
    assert all(r["error"].startswith("RuntimeError: solver did not converge") for r in failed)
    (best,) = [line for line in p.stdout.splitlines() if line.startswith("best L/D")]
    assert best.endswith(f"; {len(failed)} evaluations failed")
    assert len([line for line in p.stdout.splitlines() if line.startswith("#")]) == 18
    assert "18 of 18 evaluations" in p.stdout  # the report
    table = [line for line in p.stdout.splitlines() if re.match(r"\s+\d+\s+(initial|bo)", line)]
    assert len(table) == 18
    before = (d / "history.csv").read_bytes()
    again = python(ROOT / "examples" / "own_objective_campaign.py", d)  # resumes: nothing to do
    assert again.returncode == 0, again.stderr
    assert again.stdout.splitlines()[0] == best  # no evaluation ran
    assert (d / "history.csv").read_bytes() == before
    rep = spanbo_cli("report", d)
    assert rep.returncode == 0 and "18 of 18 evaluations" in rep.stdout
