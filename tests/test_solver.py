"""The flow solver through its Python binding: short runs on the quick grid."""

import json
import subprocess
import sys

import numpy as np
import pytest

from spanbo import _solver
from spanbo.solver import FactorCache, PlateSpec, run_plate

SHORT = dict(resolution="quick", t_skip=0.1, t_end=0.25)


def test_short_plate_run_is_divergence_free_and_cache_reproduces_it(tmp_path):
    spec = PlateSpec(A=1.0, k=0.49, **SHORT)
    res1, sim = run_plate(spec, tmp_path)
    assert not res1.from_cache and list(tmp_path.glob("*.npy"))
    assert sim.max_divergence() < 1e-10
    assert res1.steps == sim.total_steps == int(np.ceil(0.25 / res1.dt))
    h = res1.history
    assert len(h["t"]) == res1.steps and np.all(np.isfinite(h["cd"]))
    assert res1.cells == 54 * 48 * 64 and res1.points > 300
    res2, _ = run_plate(spec, tmp_path)
    assert res2.from_cache
    for key in ("cd", "cl", "cs"):
        assert np.array_equal(res2.history[key], h[key])  # the cached factor is the same system


def test_cache_skips_damaged_entries(tmp_path):
    keys = _solver.PlateSimulation.keys(0.5, 0.5, "quick")
    assert len(keys) >= 1 and all(len(k) > 16 for k in keys)
    (tmp_path / f"{keys[0]}.npy").write_bytes(b"not an array")
    assert FactorCache(tmp_path).load(keys) == []


@pytest.mark.parametrize(
    "kw,needle",
    [
        (dict(a=-0.1, k=0.5), "A = -0.1"),
        (dict(a=0.5, k=-1.0), "k = -1"),
        (dict(a=0.5, k=0.5, h=0.3), "too coarse"),
        (dict(a=0.5, k=0.5, resolution="ultra"), "resolution"),
        (dict(a=0.5, k=0.5, re=-5.0), "re = -5"),
    ],
)
def test_cases_the_solver_cannot_run_are_value_errors(kw, needle):
    with pytest.raises(ValueError, match=needle):
        _solver.PlateSimulation(**kw, t_skip=0.1, t_end=0.2)


def test_plate_objective_records_solver_failures(monkeypatch):
    from spanbo.objectives import plate

    def blow_up(*a, **k):
        raise _solver.SolverError("non-finite values in the stream function at step 12")

    monkeypatch.setattr("spanbo.solver.run_plate", blow_up)
    ev = plate.Plate()({"A": 0.5, "k": 0.5})
    assert ev.status == "failed" and "non-finite" in ev.error


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "spanbo.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_evaluate_cli_json_outputs_and_snapshot(tmp_path):
    out = tmp_path / "ev"
    p = _cli(
        "evaluate",
        "--A",
        0.8,
        "--k",
        0.6,
        "--t-skip",
        0.1,
        "--t-end",
        0.3,
        "--json",
        "--out",
        out,
        "--snapshot",
        "--cache-dir",
        tmp_path / "cache",
    )
    assert p.returncode == 0, p.stderr
    res = json.loads(p.stdout.strip().splitlines()[-1])
    for key in ("cd", "cl", "power", "pf", "steps", "dt", "wall_s"):
        assert key in res
    assert "C_D =" in p.stdout and "PF" in p.stdout
    forces = np.loadtxt(out / "forces.csv", delimiter=",", skiprows=1)
    assert forces.shape == (res["steps"], 4)
    assert (out / "flow.vtk").read_bytes().startswith(b"# vtk DataFile")
    meta = json.loads((out / "run.json").read_text())
    assert meta["case"]["A"] == 0.8


@pytest.mark.parametrize(
    "args,needle",
    [
        (("--A", -1, "--k", 0.5), "A = -1"),
        (("--A", 0.5, "--k", 0.5, "--re", 0), "re = 0"),
        (("--A", 0.5, "--k", 0.5, "--resolution", "huge"), "resolution"),
    ],
)
def test_evaluate_bad_input_exits_2(args, needle):
    p = _cli("evaluate", *args, "--t-skip", 0.1, "--t-end", 0.2)
    assert p.returncode == 2 and needle in p.stderr
    assert "Traceback" not in p.stderr


def test_bench_json(tmp_path):
    p = _cli("bench", "--resolution", "quick", "--steps", 2, "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    assert d["cells"] == 54 * 48 * 64 and d["s_per_step"] > 0 and d["peak_rss_mb"] > 0


def test_stationary_plate_averages_over_what_the_run_has():
    res, _ = run_plate(PlateSpec(A=0.0, k=0.0, **SHORT), None)
    assert res.summary["n_periods"] == 0 and res.power == 0.0
    assert res.summary["t0"] == pytest.approx(0.25 - (0.25 - 0.1), abs=res.dt)
    assert res.pf is None or res.pf > 0
