"""End-to-end tests of the command line, run as a user would run it."""

import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from helpers import ROOT, killed_mid_run, optimize, spanbo

from spanbo.provenance import cpu_model

TIMING = {"wall_s", "started", "finished"}


def _rows(d: Path):
    from spanbo.history import read_rows

    return [{k: v for k, v in r.items() if k not in TIMING} for r in read_rows(d / "history.csv")]


def test_test_function_json_summary():
    p = spanbo(
        "test-function",
        "cosine",
        "--seed",
        3,
        "--initial",
        12,
        "--iterations",
        4,
        "--json",
        "--quiet",
        check=True,
    )
    res = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["evaluations"] == 16
    assert set(res["best_x"]) == {"x1", "x2"}
    from spanbo.objectives import Cosine

    assert res["best_value"] == pytest.approx(
        Cosine.f(np.array([res["best_x"]["x1"], res["best_x"]["x2"]]))[0]
    )


def test_optimize_writes_history_config_and_figures(tmp_path):
    out = tmp_path / "run"
    p = spanbo("optimize", ROOT / "configs" / "cosine.toml", "--out", out, check=True)
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("#")]
    assert len(lines) == 35 and "best=" in lines[-1]
    rows = _rows(out)
    assert len(rows) == 35 and [r["id"] for r in rows] == [str(i) for i in range(35)]
    # one numbering: the terminal line leads with the id that history.csv and report use
    assert [ln.split()[0] for ln in lines] == [f"#{r['id']}" for r in rows]
    assert {r["phase"] for r in rows[:20]} == {"initial"}
    assert all(r["member"] for r in rows[20:])
    assert abs(sum(float(rows[25][c]) for c in rows[25] if c.startswith("p_")) - 1) < 1e-12
    for f in ("config.toml", "run.json", "result.json", "state.json"):
        assert (out / f).exists()
    for f in (
        "initial_design",
        "history",
        "member_probabilities",
        "surrogate_it00",
        "surrogate_it05",
        "surrogate_it10",
        "surrogate_it15",
    ):
        assert (out / "figures" / f"{f}.png").stat().st_size > 10_000
    assert not (out / "figures" / "info_maps.png").exists()  # the plate's only
    # the figures are announced, not drawn in silence (the last line: how long they took)
    err = p.stderr.splitlines()
    assert any(ln.startswith("drawing figures in ") for ln in err)
    assert err[-1].startswith("8 figures drawn in ")
    meta = json.loads((out / "run.json").read_text())
    assert meta["sessions"][0]["versions"]["numpy"]
    assert meta["sessions"][0]["cpu"] == cpu_model()  # beside every wall time of the run
    r = spanbo("report", out, "--json", check=True)
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["evaluations"] == 35 and summary["best_value"] > 0.19
    (out / "figures" / "history.png").unlink()
    redrawn = spanbo("plot", out, check=True).stdout.split()
    assert str(out / "figures" / "history.png") in redrawn
    assert (out / "figures" / "history.png").stat().st_size > 10_000
    # a second run on the finished directory resumes, repeats nothing and ends the same
    # (without its figures again: [plots] may change on resume)
    text = (ROOT / "configs" / "cosine.toml").read_text()
    assert text.count("\n[plots]\n") == 1
    cfg = _write(
        tmp_path, "cosine.toml", text.replace("\n[plots]\n", "\n[plots]\nenabled = false\n")
    )
    again = spanbo("optimize", cfg, "--out", out, check=True)
    assert _rows(out) == rows
    assert "#" not in "".join(ln[:1] for ln in again.stdout.splitlines())


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_bad_input_exits_2_with_one_line_and_keeps_the_directory(tmp_path):
    # as a user's shell sees it (the kinds of bad input: tests/test_bad_input.py)
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    p = spanbo("optimize", _write(tmp_path, "c.toml", "[optimizer]\nitertions = 3\n"), "--out", out)
    assert p.returncode == 2
    err = p.stderr.splitlines()
    assert len(err) == 1 and err[0].startswith("error: optimizer.itertions: unknown key"), err
    assert sorted(os.listdir(out)) == ["keep.txt"]


def test_workers_override_is_recorded_and_may_change_on_resume(tmp_path):
    import tomllib

    cfg = _write(
        tmp_path,
        "c.toml",
        "[objective]\nkind = 'cosine'\n[variables]\nx1 = [-1.0, 1.0]\nx2 = [-1.0, 1.0]\n"
        "[design]\ninitial = 4\n[optimizer]\niterations = 1\n[plots]\nenabled = false\n",
    )
    out = tmp_path / "run"
    spanbo("optimize", cfg, "--out", out, "--workers", 2, "--max-evaluations", 4, check=True)
    resolved = tomllib.loads((out / "config.toml").read_text())
    assert resolved["executor"]["workers"] == 2
    assert [r["phase"] for r in _rows(out)] == ["initial"] * 4
    capped = spanbo("report", out, check=True).stdout
    assert "4 of 4 evaluations (max_evaluations; the campaign plans 5)" in capped
    assert "time left" not in capped
    spanbo("optimize", cfg, "--out", out, "--workers", 2, "--quiet", check=True)
    assert len(_rows(out)) == 5
    p = spanbo("optimize", cfg, "--out", out, "--workers", 0)
    assert p.returncode == 2 and "--workers" in p.stderr
    spanbo("optimize", cfg, "--out", out, "--workers", 1, "--quiet", check=True)
    assert tomllib.loads((out / "config.toml").read_text())["executor"]["workers"] == 1
    # a report names what is still in flight
    state = json.loads((out / "state.json").read_text())
    state["pending"] = [{"id": 5, "phase": "bo", "iteration": 2, "x": [0.25, -0.5]}]
    (out / "state.json").write_text(json.dumps(state))
    r = spanbo("report", out, "--json", check=True)
    assert "5 of 5 evaluations" in r.stdout
    assert "in flight: evaluation 5 (bo) at x1 = 0.25, x2 = -0.5" in r.stdout
    assert json.loads(r.stdout.strip().splitlines()[-1])["in_flight"][0]["id"] == 5


def test_the_help_of_optimize_says_what_runs_without_a_config():
    from click.testing import CliRunner

    from spanbo.cli import main
    from spanbo.config import from_dict
    from spanbo.defaults import default_config

    text = " ".join(CliRunner().invoke(main, ["optimize", "--help"]).output.split())
    cfg = from_dict(default_config())
    assert cfg.objective.kind == "plate" and cfg.campaign_evaluations == 35
    assert "configs/paper-quick.toml), 35 flow simulations" in text


def test_missing_config_and_unknown_function_exit_2(tmp_path):
    p = spanbo("optimize", tmp_path / "none.toml", "--out", tmp_path / "r")
    assert p.returncode == 2 and "cannot read" in p.stderr
    assert not (tmp_path / "r").exists()
    assert spanbo("test-function", "rosenbrock").returncode == 2


def test_incompatible_config_is_refused_and_nothing_is_overwritten(tmp_path):
    out = tmp_path / "run"
    cfg1 = _write(
        tmp_path,
        "a.toml",
        "seed = 1\n[design]\ninitial = 8\n[optimizer]\niterations = 2\n[plots]\nenabled = false\n",
    )
    spanbo("optimize", cfg1, "--out", out, "--quiet", check=True)
    before = {f: (out / f).read_bytes() for f in os.listdir(out) if (out / f).is_file()}
    cfg2 = _write(
        tmp_path,
        "b.toml",
        "seed = 2\n[design]\ninitial = 8\n[optimizer]\niterations = 2\n[plots]\nenabled = false\n",
    )
    p = spanbo("optimize", cfg2, "--out", out)
    assert p.returncode == 2 and "seed (1 -> 2)" in p.stderr
    assert {f: (out / f).read_bytes() for f in before} == before
    # extending the iterations is a compatible change: the run continues
    cfg3 = _write(
        tmp_path,
        "c.toml",
        "seed = 1\n[design]\ninitial = 8\n[optimizer]\niterations = 4\n[plots]\nenabled = false\n",
    )
    spanbo("optimize", cfg3, "--out", out, "--quiet", check=True)
    rows = _rows(out)
    assert len(rows) == 12 and rows[:10] == [
        {k: v for k, v in r.items() if k not in TIMING}
        for r in __import__("spanbo.history", fromlist=["x"]).read_rows(
            _write(tmp_path, "h.csv", before["history.csv"].decode())
        )
    ]


def test_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path):
    text = (
        "seed = 4\n[design]\ninitial = 10\n[optimizer]\niterations = 10\n[plots]\nenabled = false\n"
    )
    cfg = _write(tmp_path, "c.toml", text)
    # the driver killed is a process of its own; the uninterrupted run and the resumed
    # ones run in this one (the same code, without a Python start-up each)
    ref = tmp_path / "ref"
    optimize(cfg, ref)
    expected = _rows(ref)
    assert len(expected) == 20
    rng = np.random.default_rng(11)
    for trial in range(3):
        out = tmp_path / f"killed{trial}"
        partial = killed_mid_run(cfg, out, float(rng.uniform(0.0, 1.5)))
        optimize(cfg, out)
        got = _rows(out)
        assert got == expected, f"trial {trial}: killed after {partial} rows"
        print(f"trial {trial}: killed after {partial} of {len(expected)} rows")


# the cosine problem as a command that takes a random time, so that with two workers
# the evaluations finish in a different order in every run
JITTERED = (
    f'{sys.executable} -c "import random, time, math; x1 = {{x1}}; x2 = {{x2}}; '
    "time.sleep(random.uniform(0.0, 0.25)); "
    'print(0.1 * (math.cos(5 * math.pi * x1) + math.cos(5 * math.pi * x2)) - x1 * x1 - x2 * x2)"'
)


def test_resume_after_sigkill_with_two_workers_equals_an_uninterrupted_run(tmp_path):
    """With results told in the order of the proposals (executor.order, the default),
    the equality holds for several workers too: which evaluation finishes first, and
    where the driver was killed, do not show in the history."""
    import tomli_w

    doc = {
        "seed": 5,
        "objective": {"kind": "command", "command": JITTERED},
        "variables": {"x1": [-1.0, 1.0], "x2": [-1.0, 1.0]},
        "design": {"initial": 6},
        "optimizer": {"iterations": 5},
        "executor": {"workers": 2},
        "plots": {"enabled": False},
    }
    cfg = _write(tmp_path, "c.toml", tomli_w.dumps(doc))
    keep = lambda rows: [{k: v for k, v in r.items() if k != "info"} for r in rows]  # noqa: E731
    ref = tmp_path / "ref"
    optimize(cfg, ref)
    expected = keep(_rows(ref))
    assert [r["id"] for r in expected] == [str(i) for i in range(11)]
    rng = np.random.default_rng(3)
    for trial in range(2):
        out = tmp_path / f"killed{trial}"
        partial = killed_mid_run(cfg, out, float(rng.uniform(0.3, 2.0)))
        optimize(cfg, out)
        assert keep(_rows(out)) == expected, f"trial {trial}: killed after {partial} rows"
