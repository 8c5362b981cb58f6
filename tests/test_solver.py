"""The flow solver through its Python binding: short runs on the quick grid."""

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
from helpers import spanbo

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
    keys = _solver.PlateSimulation.keys({"A": 0.5, "k": 0.5, "resolution": "quick"})
    assert len(keys) >= 1 and all(len(k) > 16 for k in keys)
    (tmp_path / f"{keys[0]}.npy").write_bytes(b"not an array")
    assert FactorCache(tmp_path).load(keys) == []


@pytest.mark.parametrize(
    "kw,needle",
    [
        (dict(A=-0.1, k=0.5), "A = -0.1"),
        (dict(A=0.5, k=-1.0), "k = -1"),
        (dict(A=0.5, k=0.5, h=0.3), "too coarse"),
        (dict(A=0.5, k=0.5, resolution="ultra"), "resolution"),
        (dict(A=0.5, k=0.5, re=-5.0), "re = -5"),
        (dict(A=0.5, k=0.5, periods=-1), "periods = -1"),
        (dict(A=0.5, k=0.5, aoa=60.0), "aoa = 60: must be in \\[0, 45\\] degrees"),
        (dict(A=0.5, k=0.5, design_a_max=5.0), "design_a_max = 5"),
        (dict(A=0.5, k=0.5, bogus=1.0), "bogus: not a plate case parameter"),
    ],
)
def test_cases_the_solver_cannot_run_are_value_errors(kw, needle):
    with pytest.raises(ValueError, match=needle):
        _solver.PlateSimulation({**kw, "t_skip": 0.1, "t_end": 0.2})
    with pytest.raises(ValueError, match=needle):
        _solver.PlateSimulation.keys(kw)


def test_plate_objective_records_solver_failures(monkeypatch):
    from spanbo.objectives import plate

    def blow_up(*a, **k):
        raise _solver.SolverError("non-finite values in the stream function at step 12")

    monkeypatch.setattr("spanbo.solver.run_plate", blow_up)
    ev = plate.Plate()({"A": 0.5, "k": 0.5})
    assert ev.status == "failed" and "non-finite" in ev.error


def test_evaluate_cli_json_outputs_and_snapshot(tmp_path):
    out = tmp_path / "ev"
    p = spanbo(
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
    assert (out / "flow.pvd").read_text().startswith('<?xml version="1.0"?>')
    assert (out / "plate.pvd").exists() and not (out / "flow.vtk").exists()
    meta = json.loads((out / "run.json").read_text())
    assert meta["case"]["A"] == 0.8
    assert (out / "forces.png").stat().st_size > 10_000
    both = spanbo("plot", out, out)
    assert both.returncode == 2 and "--out" in both.stderr
    cmp = spanbo("plot", out, out, "--out", tmp_path / "cmp.png")
    assert cmp.returncode == 0 and (tmp_path / "cmp.png").stat().st_size > 10_000


@pytest.mark.parametrize(
    "args,needle",
    [
        (("--A", -1, "--k", 0.5), "--A: must be a number >= 0 (got -1)"),
        (("--A", 0.5, "--k", 0.5, "--re", 0), "--re: must be in (0, 5000] (got 0)"),
        (("--A", 0.5, "--k", 0.5, "--resolution", "huge"), "resolution"),
    ],
)
def test_evaluate_bad_input_exits_2(args, needle):
    p = spanbo("evaluate", *args, "--t-skip", 0.1, "--t-end", 0.2)
    assert p.returncode == 2 and needle in p.stderr
    assert "Traceback" not in p.stderr


def test_bench_json(tmp_path):
    p = spanbo("bench", "--resolution", "quick", "--steps", 2, "--json")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    assert d["cells"] == 54 * 48 * 64 and d["s_per_step"] > 0 and d["peak_rss_mb"] > 0
    assert d["subnormals_flushed"] is True


def test_the_solver_pool_flushes_subnormals_and_this_thread_does_not():
    """The far field of a long run decays into subnormal numbers, which cost a microcode
    assist per instruction on Intel CPUs: the solver's threads flush them (MXCSR), the
    Python thread keeps IEEE arithmetic."""
    from spanbo._solver import machine_probe

    assert machine_probe(dgemm_n=64, copy_mb=1)["subnormals_flushed"] is True
    tiny = np.float64(np.finfo(np.float64).tiny)
    assert tiny / 4.0 > 0.0


def test_stationary_plate_averages_over_what_the_run_has():
    res, _ = run_plate(PlateSpec(A=0.0, k=0.0, **SHORT), None)
    assert res.summary["n_periods"] == 0 and res.power == 0.0
    assert res.summary["t0"] == pytest.approx(0.25 - (0.25 - 0.1), abs=res.dt)
    # the impulsive start pushes the plate downstream and up (as in rust tests/ib_fluid.rs),
    # so PF is defined, and without motion it is mean(C_L)^1.5 / mean(C_D)
    assert res.cl > 0 and res.cd > 0, (res.cl, res.cd)
    assert res.summary["pf_undefined"] is None
    assert res.pf == pytest.approx(res.cl**1.5 / res.cd, rel=1e-12)


def _interrupt_after(steps):
    def progress(done, total, info):
        if done >= steps and not info.get("resumed"):
            raise KeyboardInterrupt

    return progress


def test_an_interrupted_run_continues_from_its_checkpoint(tmp_path):
    from spanbo.solver import RunCheckpoint

    spec = PlateSpec(A=1.0, k=0.49, **SHORT)
    whole, _ = run_plate(spec, tmp_path / "cache")
    cp = RunCheckpoint(tmp_path / "cp.npz", every_s=1e9)
    # chunks of a step or two, so the interruption comes before the end on any machine
    with pytest.raises(KeyboardInterrupt):
        run_plate(spec, tmp_path / "cache", _interrupt_after(5), checkpoint=cp, chunk_seconds=1e-6)
    assert cp.path.exists()
    prog = cp.progress()
    assert prog["step"] >= 5 and prog["total_steps"] == whole.steps and prog["age_s"] >= 0
    assert prog["time"] == pytest.approx(prog["step"] * whole.dt)
    seen = []
    res, _ = run_plate(spec, tmp_path / "cache", lambda d, t, i: seen.append(d), checkpoint=cp)
    at = res.setup["resumed_at_step"]
    assert 5 <= at < whole.steps and seen[0] == at
    assert res.steps == whole.steps
    assert np.array_equal(res.history["t"], whole.history["t"])
    for key in ("cd", "cl", "cs"):
        np.testing.assert_allclose(res.history[key], whole.history[key], rtol=0, atol=1e-12)
    assert res.pf == pytest.approx(whole.pf, rel=1e-12)


def test_a_checkpoint_of_another_case_is_refused(tmp_path):
    from spanbo.solver import CheckpointError, RunCheckpoint

    cp = RunCheckpoint(tmp_path / "cp.npz")
    with pytest.raises(KeyboardInterrupt):
        run_plate(PlateSpec(A=1.0, k=0.49, **SHORT), None, _interrupt_after(3), checkpoint=cp)
    before = cp.path.read_bytes()
    with pytest.raises(CheckpointError, match="differs in A"):
        run_plate(PlateSpec(A=0.5, k=0.49, **SHORT), None, checkpoint=cp)
    assert cp.path.read_bytes() == before
    cp.path.write_bytes(b"PK not really")
    with pytest.raises(CheckpointError, match="damaged"):
        run_plate(PlateSpec(A=1.0, k=0.49, **SHORT), None, checkpoint=cp)


def test_evaluate_cli_stops_within_3_s_of_sigterm_and_resumes(tmp_path):
    import signal
    import time

    from spanbo.solver import RunCheckpoint

    out = tmp_path / "ev"
    args = [sys.executable, "-m", "spanbo.cli", "evaluate", "--A", "0.8", "--k", "0.6"]
    args += ["--t-skip", "0.1", "--t-end", "6", "--quiet", "--json", "--out", str(out)]
    args += ["--cache-dir", str(tmp_path / "cache")]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 300
    while not list((tmp_path / "cache").glob("*.npy")) and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(1.5)  # some steps past the setup
    sent = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=300)
    took = time.monotonic() - sent
    assert proc.returncode == 143, err
    assert took < 3.0, f"exited {took:.1f} s after SIGTERM"
    assert "state saved" in err and (out / "checkpoint.npz").exists()
    assert RunCheckpoint(out / "checkpoint.npz").progress()["step"] > 0
    assert not (out / "run.json").exists()
    p = spanbo(*args[3:])
    assert p.returncode == 0, p.stderr
    assert "continued from the checkpoint at step" in p.stdout
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert not (out / "checkpoint.npz").exists()
    forces = np.loadtxt(out / "forces.csv", delimiter=",", skiprows=1)
    assert forces.shape == (res["steps"], 4) and np.all(np.diff(forces[:, 0]) > 0)
    again = spanbo(*args[3:])
    assert again.returncode == 2 and "not empty" in again.stderr


def test_a_second_sigterm_does_not_break_off_the_save_of_the_first():
    """A pool worker gets SIGTERM from the batch system and again from its stopping
    driver; the second arrives while the first one's checkpoint is being saved."""
    import os
    import signal
    import time

    from spanbo.exits import sigterm_as_exit

    before = signal.getsignal(signal.SIGTERM)
    saved = []
    with pytest.raises(SystemExit) as stop, sigterm_as_exit():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)  # the handler raises at once
        except SystemExit:
            os.kill(os.getpid(), signal.SIGTERM)  # the second, during the "save"
            time.sleep(0.2)
            saved.append(True)
            raise
    assert stop.value.code == 143 and saved == [True]
    assert signal.getsignal(signal.SIGTERM) is before  # the handler before is back


def test_sigterm_stops_the_force_system_build_at_once(tmp_path):
    """The standard grid's build takes seconds in one call into the solver; SIGTERM
    (as SystemExit, the way `evaluate` and pool workers take it) ends it within a
    batch, and the solver runs normally afterwards."""
    import os
    import signal
    import threading
    import time

    from spanbo.exits import sigterm_as_exit
    from spanbo.solver import call_stoppable

    spec = PlateSpec(A=1.0, k=0.49, resolution="standard", t_skip=0.1, t_end=0.2)
    timer = threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM))
    t0 = time.monotonic()
    try:
        with pytest.raises(SystemExit), sigterm_as_exit():
            timer.start()
            call_stoppable(_solver.PlateSimulation, spec.case())  # 9-19 s on 2 cores
    finally:
        timer.cancel()
    took = time.monotonic() - t0
    assert 1.0 <= took < 3.0, f"the build went on {took - 1.0:.1f} s after SIGTERM"
    # the request is withdrawn: the next call runs to its end
    quick = dataclasses.replace(spec, resolution="quick")
    sim = call_stoppable(_solver.PlateSimulation, quick.case())
    call_stoppable(sim.advance, 3)
    assert sim.steps == 3


def test_plate_objective_keeps_one_checkpoint_per_case(tmp_path):
    from spanbo.objectives.plate import Plate

    obj = Plate(checkpoint_dir=str(tmp_path))
    a = obj.checkpoint(obj.spec({"A": 0.5, "k": 0.5}))
    assert a.path == obj.checkpoint(obj.spec({"A": 0.5, "k": 0.5})).path
    assert a.path != obj.checkpoint(obj.spec({"A": 0.5, "k": 0.51})).path
    assert a.path.parent == tmp_path and a.every_s == 300.0
    assert Plate().checkpoint(obj.spec({"A": 0.5, "k": 0.5})) is None


def test_plate_objective_continues_an_interrupted_evaluation(tmp_path):
    from spanbo.objectives.plate import Plate

    obj = Plate(checkpoint_dir=str(tmp_path / "cp"), t_skip=0.1, t_end=0.25)
    x = {"A": 1.0, "k": 0.49}
    cp = obj.checkpoint(obj.spec(x))
    with pytest.raises(KeyboardInterrupt):
        run_plate(obj.spec(x), None, _interrupt_after(4), checkpoint=cp)
    assert cp.path.exists()
    ev = obj(x)
    assert ev.status == "ok" and ev.info["resumed_at_step"] >= 4
    assert not cp.path.exists()
    whole, _ = run_plate(obj.spec(x), None)
    assert ev.value == pytest.approx(whole.pf, rel=1e-12)


def test_plate_forces_match_the_reference():
    """Force histories of two short quick-grid runs against those the solver gave before
    its kernels were vectorised and its force-system build restructured
    (tests/data/plate_reference.json, written by tests/data/make_plate_reference.py):
    equal to 1e-10 relative, i.e. the same discretisation to round-off."""
    from pathlib import Path

    ref = json.loads((Path(__file__).parent / "data" / "plate_reference.json").read_text())
    for case in ref["cases"]:
        spec = PlateSpec(
            A=case["A"], k=case["k"], resolution=ref["resolution"], t_skip=0.1, t_end=ref["t_end"]
        )
        res, _ = run_plate(spec, None)
        h = res.history
        assert len(h["t"]) == len(case["t"])
        for key in ("cd", "cl", "cs"):
            want = np.asarray(case[key])
            scale = np.max(np.abs(want))
            err = np.max(np.abs(h[key] - want)) / scale
            assert err < 1e-10, f"{key} at A={case['A']}, k={case['k']}: {err:.1e}"
