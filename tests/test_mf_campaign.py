"""Multi-fidelity campaigns (`spanbo optimize` with [fidelity]): the history's level and
wall-time columns, measured costs, several (x, level) pairs in flight, resume after
SIGKILL equal to an uninterrupted run, the report, the stop rule, bad [fidelity]."""

import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from helpers import ROOT, killed_mid_run, optimize, python

from spanbo.cli import main
from spanbo.config import ConfigError, from_dict
from spanbo.history import read_rows
from spanbo.mf_loop import MFObservation, MultiFidelityOptimizer
from spanbo.objectives import BraninMF, ForresterMF

SCRIPT = ROOT / "tests" / "data" / "mf_command.py"
TIMING = {"wall_s", "started", "finished"}
FAST = "[optimizer]\nraw_samples = 64\nrestarts = 1\nstarts = 2\n[plots]\nenabled = false\n"


def command_config(problem="forrester-mf", extra="", fidelity="", levels=("low", "high")):
    var = "[variables]\nx = [0.0, 1.0]\n"
    if problem == "branin-mf":
        var = "[variables]\nx1 = [-5.0, 10.0]\nx2 = [0.0, 15.0]\n"
    xs = " ".join("{" + n + "}" for n in (["x"] if problem == "forrester-mf" else ["x1", "x2"]))
    return (
        "seed = 2\n[objective]\nkind = 'command'\n"
        f"command = '''{sys.executable} -S {SCRIPT} {problem} {{fidelity}} {xs}{extra}'''\n"
        + var
        + FAST
        + "[fidelity]\n"
        + ("initial = [5, 3]\n" if levels == ("low", "high") else "")
        + ("" if levels is None else "levels = [" + ", ".join(f"'{v}'" for v in levels) + "]\n")
        + fidelity
    )


def rows_of(d: Path):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in read_rows(d / "history.csv")]


def test_the_history_names_each_evaluations_level_and_its_wall_time(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        command_config(extra=" --sleep 0 0.3", fidelity="budget = 30\nprior_costs = [1, 10]\n")
    )
    optimize(cfg, tmp_path / "run", "--max-evaluations", "10")
    rows = read_rows(tmp_path / "run" / "history.csv")
    head = list(rows[0])
    assert head[head.index("member") + 1] == "fidelity" and "wall_s" in head
    levels = [r["fidelity"] for r in rows]
    assert set(levels) == {"low", "high"}
    for r in rows:  # each value is the named level's function at the point
        x = np.array([[float(r["x"])]])
        want = ForresterMF.f_level(0 if r["fidelity"] == "low" else 1, x)[0]
        assert float(r["objective"]) == pytest.approx(want, rel=1e-12, abs=1e-12)
        assert float(r["wall_s"]) >= (0.0 if r["fidelity"] == "low" else 0.3)
    res = json.loads((tmp_path / "run" / "result.json").read_text())
    assert res["evaluations_per_level"] == {lev: levels.count(lev) for lev in ("low", "high")}
    # the measured cost of a level: the mean wall time of its evaluations, relative to
    # the top level's; the cost spent counts them so
    mean = {
        lev: np.mean([float(r["wall_s"]) for r in rows if r["fidelity"] == lev])
        for lev in ("low", "high")
    }
    assert res["costs"]["high"] == 1.0
    assert res["costs"]["low"] == pytest.approx(mean["low"] / mean["high"], rel=1e-9)
    spent = sum(res["evaluations_per_level"][lev] * res["costs"][lev] for lev in mean)
    assert res["cost"] == pytest.approx(spent, rel=1e-9)
    assert len(rows) == 10 and sum(r["phase"] == "bo" for r in rows) == 2
    assert res["stop_reason"] == "max_evaluations: 10 evaluations issued"


class NewestFirst:
    """An executor of two slots that returns the newest evaluation first, so results
    arrive out of order, and records how many were in flight at each submission."""

    capacity = 2

    def __init__(self):
        self.jobs, self.count, self.depths = {}, 0, []

    def submit(self, objective, x, progress=None):
        self.count += 1
        self.jobs[self.count] = (objective, x)
        self.depths.append((len(self.jobs), objective.level))
        return self.count

    def wait_any(self, handles):
        from spanbo.objectives.base import evaluate

        h = max(handles)
        objective, x = self.jobs.pop(h)
        return [(h, evaluate(objective, x))]

    def shutdown(self):
        self.jobs.clear()


def test_two_slots_keep_two_point_and_level_pairs_in_flight(tmp_path):
    from spanbo.mf_campaign import MFCampaign

    cfg = from_dict(
        {
            "seed": 2,
            "objective": {"kind": "forrester-mf"},
            "optimizer": {"raw_samples": 64, "restarts": 1, "starts": 2},
            "plots": {"enabled": False},
            "fidelity": {
                "levels": ["low", "high"],
                "budget": 5,
                "cost": "prior",
                "initial": [5, 3],
            },
        }
    )
    ex = NewestFirst()
    res = MFCampaign(cfg, tmp_path / "run", progress=False).run(ex)
    rows = read_rows(tmp_path / "run" / "history.csv")
    assert res.evaluations == len(rows) == len(ex.depths) > 8
    # every submission after the first found the other slot busy, hedged ones included
    assert [d for d, _ in ex.depths] == [1] + [2] * (len(ex.depths) - 1)
    assert {lev for _, lev in ex.depths[8:]} <= {"low", "high"}
    assert [int(r["id"]) for r in rows] != sorted(int(r["id"]) for r in rows)  # out of order


def test_a_process_pool_of_two_runs_the_campaign(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        command_config(fidelity="budget = 5\nprior_costs = [1, 10]\ncost = 'prior'\n")
        + "[executor]\nworkers = 2\n"
    )
    optimize(cfg, tmp_path / "run")
    rows = read_rows(tmp_path / "run" / "history.csv")
    assert len(rows) > 8 and all(r["status"] == "ok" for r in rows)
    assert {r["fidelity"] for r in rows if r["phase"] == "initial"} == {"low", "high"}


def test_resume_after_sigkill_equals_an_uninterrupted_run(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(command_config(fidelity="budget = 6\nprior_costs = [1, 10]\ncost = 'prior'\n"))
    ref = tmp_path / "ref"
    optimize(cfg, ref)
    expected = rows_of(ref)
    assert len(expected) > 8 and any(r["phase"] == "bo" for r in expected)
    rng = np.random.default_rng(5)
    for trial in range(2):
        out = tmp_path / f"killed{trial}"
        partial = killed_mid_run(cfg, out, float(rng.uniform(0.2, 1.5)))
        optimize(cfg, out)
        assert rows_of(out) == expected, f"trial {trial}: killed after {partial} rows"
        assert json.loads((out / "result.json").read_text())["cost"] == pytest.approx(
            json.loads((ref / "result.json").read_text())["cost"], rel=1e-12
        )


def test_a_run_resumes_with_its_cost_rule_changed(tmp_path):
    """fidelity.cost steers the accounting, not the study: a campaign measured at
    wall times that do not compare goes on at its prior costs, and its cost spent is
    then counted at those; its levels still may not change."""
    cfg = tmp_path / "c.toml"
    out = tmp_path / "run"
    cfg.write_text(command_config(fidelity="budget = 5\nprior_costs = [1, 10]\n"))
    optimize(cfg, out)
    first = len(read_rows(out / "history.csv"))
    state = json.loads((out / "state.json").read_text())
    assert sorted(state["sittings"].values()) == [0] * first
    # a state written before sittings were kept: they are read from the records (each
    # row's finished time against the sessions' starts, to the second)
    del state["sittings"]
    (out / "state.json").write_text(json.dumps(state))
    time.sleep(1.1)
    cfg.write_text(command_config(fidelity="budget = 7\nprior_costs = [1, 10]\ncost = 'prior'\n"))
    optimize(cfg, out)
    rows = read_rows(out / "history.csv")
    res = json.loads((out / "result.json").read_text())
    state = json.loads((out / "state.json").read_text())
    assert len(json.loads((out / "run.json").read_text())["sessions"]) == 2
    assert state["sittings"] == {r["id"]: int(i >= first) for i, r in enumerate(rows)}
    n = {lev: sum(r["fidelity"] == lev for r in rows) for lev in ("low", "high")}
    assert len(rows) > first and res["costs"] == {"low": 0.1, "high": 1.0}
    assert res["cost"] == pytest.approx(0.1 * n["low"] + n["high"], rel=1e-12) and res["cost"] <= 7
    cfg.write_text(
        command_config(fidelity="budget = 7\nprior_costs = [1, 10]\n", levels=("lo", "hi"))
    )
    r = CliRunner().invoke(main, ["optimize", str(cfg), "--out", str(out), "--quiet"])
    assert r.exit_code == 2 and "fidelity.levels" in r.output + r.stderr


def test_a_campaign_over_two_sittings_counts_its_cost_per_sitting(tmp_path):
    """The campaign's own accounting (result.json's cost) is what mf_costs computes
    from the run's records."""
    from spanbo.benchmarks.mf_costs import spent_by_rule

    cfg = tmp_path / "c.toml"
    out = tmp_path / "run"
    # both levels take about the same wall time (the process dominates): the design of
    # 5 + 3 costs about 8
    cfg.write_text(command_config(fidelity="budget = 9\nprior_costs = [1, 10]\n"))
    optimize(cfg, out)
    cfg.write_text(command_config(fidelity="budget = 11\nprior_costs = [1, 10]\n"))
    optimize(cfg, out)
    res = json.loads((out / "result.json").read_text())
    lines = spent_by_rule(out)
    state = json.loads((out / "state.json").read_text())
    assert sorted(ln["sitting"] for ln in lines) == sorted(state["sittings"].values())
    assert {ln["sitting"] for ln in lines} == {0, 1}
    assert lines[-1]["sittings"]["spent"] == pytest.approx(res["cost"], rel=1e-12)
    assert lines[-1]["sittings"]["costs"] == pytest.approx(list(res["costs"].values()), rel=1e-12)


def test_report_prints_levels_costs_and_the_top_level_optimum(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(command_config(fidelity="budget = 5\nprior_costs = [1, 10]\ncost = 'prior'\n"))
    optimize(cfg, tmp_path / "run")
    r = CliRunner().invoke(main, ["report", str(tmp_path / "run"), "--json"])
    assert r.exit_code == 0, r.output
    out = r.stdout.strip().splitlines()
    summary = json.loads(out[-1])
    rows = read_rows(tmp_path / "run" / "history.csv")
    n = {lev: sum(r["fidelity"] == lev for r in rows) for lev in ("low", "high")}
    assert summary["evaluations_per_level"] == n
    assert summary["cost"] == pytest.approx(0.1 * n["low"] + n["high"], rel=1e-12)
    assert summary["cost"] <= 5 + 1e-9 and summary["stop_reason"].startswith("budget")
    text = "\n".join(out)
    assert f"low: {n['low']} evaluations (0 failed), cost {0.1 * n['low']:.4g}" in text
    assert f"high: {n['high']} evaluations (0 failed), cost {n['high']:.4g}" in text
    top = [float(r["objective"]) for r in rows if r["fidelity"] == "high"]
    assert summary["best_value"] == max(top)
    assert f"high surrogate optimum: {summary['predicted_mean']:.6g} +/- " in text
    assert summary["predicted_sd"] >= 0 and "stopped: budget" in text
    assert len([line for line in out if line.strip().split(" ")[0].isdigit()]) == len(rows)
    p = CliRunner().invoke(main, ["plot", str(tmp_path / "run")])
    assert p.exit_code == 0, p.output
    assert {Path(f).name for f in p.stdout.split()} == {"cost.png", "levels.png"}


def stop_rule_run(tmp_path: Path, extra: str, budget: str, tolerance: float, min_top: float = 0):
    """A campaign of the command script (``extra``: its options) with the stop rule at
    ``tolerance``, the top level's minimum of evaluations at ``min_top`` per dimension:
    the CLI's result and result.json."""
    cfg = tmp_path / "c.toml"
    fidelity = (
        f"{budget}\nprior_costs = [1, 10]\ncost = 'prior'\nstop_tolerance = {tolerance}\n"
        f"stop_min_top_per_dim = {min_top}\n"
    )
    cfg.write_text(command_config(extra=extra, fidelity=fidelity))
    r = optimize(cfg, tmp_path / "run")
    return r, json.loads((tmp_path / "run" / "result.json").read_text())


def test_stop_rule_fires_when_every_level_is_far_within_its_error(tmp_path):
    # the cheap level is the top one shifted by 1000, so each level's measured error
    # is exactly 1000; the largest EI of a posterior over this range is far below
    # 1 x 1000, so the rule must stop the campaign at its first hedged proposal
    r, res = stop_rule_run(tmp_path, " --low-is-high --low-shift 1000", "budget = 8", 1.0)
    assert res["evaluations"] == 8  # the nested design: 5 low, 3 high, nothing after
    assert res["stop_reason"].startswith("stop rule: the largest expected improvement at high")
    assert "stopped: stop rule" in r.stdout
    assert [e["level"] for e in res["stop_rule"]] == ["low", "high"]
    for e in res["stop_rule"]:
        assert e["error"] == pytest.approx(1000.0, rel=1e-12)
        assert 0 <= e["max_ei"] < e["tolerance"] * e["error"]
    assert res["cost"] < 8


def test_stop_rule_never_fires_where_the_levels_agree(tmp_path):
    # both levels are the same function: every level's error is 0, no EI is below 0
    _, res = stop_rule_run(tmp_path, " --low-is-high", "budget = 5", 1e6)
    assert res["stop_rule"] == [] and res["stop_reason"].startswith("budget")
    assert res["level_errors"] == {"low": 0.0, "high": 0.0}
    assert res["evaluations"] > 8 and res["cost"] > 5 - 1.0  # until no top one fits


def test_a_lower_level_far_from_the_next_is_dropped_while_the_top_continues(tmp_path):
    # three levels of branin-mf, the cheapest shifted by 1e6: its error (the change
    # to z0.5) is about 1e6, so its largest EI (Branin spans a few hundred) is far
    # below 1e-3 x 1e6 and the rule drops it; the top's error, the natural z0.5 -> z1
    # change, is of order 1, so 1e-3 of it is far below the top's largest EI and
    # the top level goes on to the budget, the middle level taking the lower role
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        command_config(
            problem="branin-mf",
            extra=" --lowest-shift 1e6",
            levels=("z0", "z0.5", "z1"),
            fidelity="initial = [6, 4, 3]\nbudget = 6\nprior_costs = [1, 10, 100]\n"
            "cost = 'prior'\nstop_tolerance = 1e-3\n",
        )
    )
    optimize(cfg, tmp_path / "run")
    res = json.loads((tmp_path / "run" / "result.json").read_text())
    assert [e["level"] for e in res["stop_rule"]] == ["z0"]
    (drop,) = res["stop_rule"]
    assert drop["error"] == pytest.approx(1e6, rel=1e-3)
    assert 0 <= drop["max_ei"] < drop["tolerance"] * drop["error"]
    assert res["stop_reason"].startswith("budget")
    rows = read_rows(tmp_path / "run" / "history.csv")
    after = [r for r in rows if int(r["id"]) >= drop["at"]]
    assert after and not [r for r in after if r["fidelity"] == "z0"]
    assert [r for r in after if r["fidelity"] == "z1"]  # the top goes on after the drop
    assert [r for r in after if r["fidelity"] == "z0.5"]  # the lower role moves up
    assert res["evaluations_per_level"]["z1"] > 3


def test_level_errors_are_the_mean_change_at_shared_points():
    opt = MultiFidelityOptimizer([[0.0, 1.0]], (1.0, 10.0, 100.0), 100.0, initial=(4, 3, 2))
    obs = [
        (0, [0.1], 0, 1.0),
        (1, [0.5], 0, 2.0),
        (2, [0.9], 0, 3.0),
        (3, [0.1], 1, 1.5),
        (4, [0.5], 1, 1.0),
        (5, [0.3], 1, 7.0),  # no low-level evaluation there: not compared
        (6, [0.5], 2, 4.0),
    ]
    opt.s.observations = [MFObservation(i, x, lev, v, "ok") for i, x, lev, v in obs]
    # D_1 = mean(|1.5 - 1|, |1 - 2|) = 0.75; D_2 = |4 - 1| = 3
    assert opt.level_changes() == [None, 0.75, 3.0]
    assert opt.level_errors() == [0.75, 3.0, 3.0]


def test_the_command_script_computes_the_packages_levels():
    cases = [(ForresterMF, "forrester-mf", [0.3]), (BraninMF, "branin-mf", [1.5, 4.0])]
    for problem, name, x in cases:
        for lev, level in enumerate(problem.levels):
            p = python("-S", SCRIPT, name, level, *(f"{v:g}" for v in x))
            assert p.returncode == 0, p.stderr
            assert json.loads(p.stdout)["objective"] == pytest.approx(
                problem.f_level(lev, np.array([x]))[0], rel=1e-13
            )


def test_an_analytic_problem_runs_at_its_own_levels_and_costs(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        "seed = 1\n[objective]\nkind = 'branin-mf'\n"
        + FAST
        + "[fidelity]\nlevels = ['z0', 'z1']\nbudget = 4\ncost = 'prior'\ninitial = [6, 3]\n"
    )
    optimize(cfg, tmp_path / "run")
    res = json.loads((tmp_path / "run" / "result.json").read_text())
    assert res["costs"] == {"z0": 0.01, "z1": 1.0}  # branin-mf's own, 1 : 100
    for r in read_rows(tmp_path / "run" / "history.csv"):
        x = np.array([[float(r["x1"]), float(r["x2"])]])
        lev = BraninMF.levels.index(r["fidelity"])
        assert float(r["objective"]) == BraninMF.f_level(lev, x)[0]


def test_a_campaign_without_fidelity_writes_no_fidelity_anywhere(tmp_path):
    cfg = from_dict({"objective": {"kind": "cosine"}})
    assert "fidelity" not in cfg.to_dict() and not cfg.fidelity.on


@pytest.mark.parametrize(
    "fidelity, key",
    [
        ("levels = ['low']\nbudget = 5\nprior_costs = [1]\n", "fidelity.levels"),
        ("levels = ['low', 'low']\nbudget = 5\nprior_costs = [1, 2]\n", "fidelity.levels"),
        ("levels = ['low', 'high']\nprior_costs = [1, 10]\n", "fidelity.budget"),
        ("levels = ['low', 'high']\nbudget = 1\nprior_costs = [1, 10]\n", "fidelity.budget"),
        ("levels = ['low', 'high']\nbudget = 5\n", "fidelity.prior_costs"),
        ("levels = ['low', 'high']\nbudget = 5\nprior_costs = [1]\n", "fidelity.prior_costs"),
        ("levels = ['low', 'high']\nbudget = 5\nprior_costs = [0, 1]\n", "fidelity.prior_costs"),
        ("levels = ['a b', 'high']\nbudget = 5\nprior_costs = [1, 10]\n", "fidelity.levels[0]"),
        (
            "levels = ['low', 'high']\nbudget = 5\nprior_costs = [1, 10]\ncost = 'x'\n",
            "fidelity.cost",
        ),
    ],
)
def test_bad_fidelity_tables_name_their_key(fidelity, key):
    import tomllib

    with pytest.raises(ConfigError) as e:
        from_dict(tomllib.loads(command_config(fidelity=fidelity, levels=None)))
    assert str(e.value).startswith(key + ":"), str(e.value)


def test_measured_costs_are_mean_wall_times_and_priors_scaled_until_measured():
    from spanbo.mf_campaign import level_costs

    cfg = from_dict(
        {
            "objective": {"kind": "plate"},
            "fidelity": {"levels": ["quick", "standard"], "budget": 14},
        }
    )
    obs = [MFObservation(0, [0.1, 0.1], 0, 1.0, "ok"), MFObservation(1, [0.2, 0.2], 0, 1.1, "ok")]
    walls = {0: 10.0, 1: 20.0}
    # quick measured (mean 15 s), standard not yet: its prior 12 x 15 s per prior unit
    assert level_costs(cfg, obs, walls) == (15.0, 180.0)
    obs += [
        MFObservation(2, [0.3, 0.3], 1, 1.2, "ok"),
        MFObservation(3, [0.4, 0.4], 1, None, "failed"),  # not a measurement
    ]
    walls.update({2: 300.0, 3: 5.0})
    assert level_costs(cfg, obs, walls) == (15.0, 300.0)
    prior = replace(cfg, fidelity=replace(cfg.fidelity, cost="prior"))
    assert level_costs(prior, obs, walls) == (1.0, 12.0)


def test_sittings_are_read_from_the_records_of_an_older_state():
    from spanbo.mf_campaign import sittings_of

    sessions = [{"started": "2026-12-20T01:06:03+00:00"}, {"started": "2026-12-20T05:42:41+00:00"}]
    rows = [
        {"id": "0", "finished": "2026-12-20T01:07:51+00:00"},
        {"id": "1", "finished": "2026-12-20T05:42:40+00:00"},
        {"id": "2", "finished": "2026-12-20T05:42:41+00:00"},
        {"id": "3", "finished": ""},  # a row rebuilt from the state
        {"id": "4", "finished": "not a time"},
        {"id": "5", "finished": "2026-12-21T00:00:00+00:00"},
    ]
    assert sittings_of(rows, sessions) == {0: 0, 1: 0, 2: 1, 3: 0, 4: 0, 5: 1}
    assert sittings_of(rows, []) == dict.fromkeys(range(6), 0)


def test_wall_times_compare_only_within_a_sitting():
    """Levels' true costs 2, 20 and 300 s; a first sitting three times slower measured
    the two lower levels, a second at full speed the two upper ones (a campaign resumed
    on another machine): the costs come out as the second sitting's seconds, where
    pooling every wall time makes the lowest level three times too dear."""
    from spanbo.mf_campaign import level_costs, sitting_costs

    cfg = from_dict(
        {
            "objective": {"kind": "branin-mf"},
            "fidelity": {"levels": ["z0", "z0.5", "z1"], "budget": 9},
        }
    )
    walls_of = {  # (sitting, level): wall times, their mean 3 (or 1) x the true cost
        (0, 0): [5.0, 7.0],
        (0, 1): [60.0, 50.0, 70.0],
        (1, 1): [20.0],
        (1, 2): [250.0, 350.0],
    }
    obs, walls, sittings = [], {}, {}
    for (sitting, lev), ws in walls_of.items():
        for w in ws:
            i = len(obs)
            obs.append(MFObservation(i, [0.1 * i, 0.2], lev, -1.0, "ok"))
            walls[i], sittings[i] = w, sitting
    assert level_costs(cfg, obs, walls, sittings) == pytest.approx((2.0, 20.0, 300.0), rel=1e-12)
    pooled = level_costs(cfg, obs, walls)
    assert pooled[0] / pooled[2] == pytest.approx(6.0 / 300.0, rel=1e-12)
    prior = (0.01, 0.1, 1.0)
    # a third sitting, twice as fast, that measured the lowest level alone: its seconds
    three = {**walls_of, (2, 0): [1.0]}
    assert sitting_costs(prior, three) == pytest.approx((1.0, 10.0, 150.0), rel=1e-12)
    # levels never measured in one sitting: linked by their priors (0.01 : 1)
    apart = {(0, 0): [6.0], (1, 2): [300.0]}
    assert sitting_costs(prior, apart) == pytest.approx((3.0, 30.0, 300.0), rel=1e-12)
    # one sitting: each level's mean wall time, exactly
    one = {(4, 0): [5.0, 7.0], (4, 2): [300.0]}
    assert sitting_costs(prior, one) == (6.0, 0.1 * ((6.0 + 300.0) / (0.01 + 1.0)), 300.0)


def test_the_multi_fidelity_result_is_a_result_with_its_own_fields():
    from dataclasses import fields

    from spanbo.mf_campaign import MFResult
    from spanbo.result import Result

    mf = {
        "cost": 2.5,
        "budget": 4.0,
        "evaluations_per_level": {"low": 3, "high": 1},
        "cost_per_level": {"low": 1.5, "high": 1.0},
        "wall_s_per_level": {"low": 0.3, "high": 0.1},
        "costs": {"low": 0.5, "high": 1.0},
        "level_errors": {"low": 0.1, "high": None},
        "stop_reason": "budget",
        "stop_rule": [],
    }
    base = (None, None, 4, 0, 0, None, None, None, 1.5, "/runs/x")
    res = MFResult(*base, **mf)
    assert isinstance(res, Result) and {f.name for f in fields(res)} >= set(mf)
    d = res.to_dict()
    # the keys of result.json: Result's (the run directory as ``out``, last), then MF's
    assert list(d) == [*list(Result(*base).to_dict())[:-1], *mf, "out"]
    assert d["out"] == "/runs/x" and "run_dir" not in d and "history" not in d
