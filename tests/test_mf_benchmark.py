"""The multi-fidelity benchmark (benchmarks/multifidelity.py): its table from
hand-made records, the fixed noise carried to both halves' surrogates, and the
records of another noise kept apart."""

import json

import numpy as np
import pytest

from spanbo import mf_campaign, mf_loop
from spanbo.benchmarks import multifidelity as bench


def record(mode, seed, regret, noise=None, budget=10):
    r = {
        "problem": "branin-mf",
        "budget": budget,
        "mode": mode,
        "seed": seed,
        "regret": regret,
        "evaluations_per_level": {"quick": 4, "standard": 2, "fine": seed},
    }
    if noise is not None:
        r["noise"] = noise
    return r


def run_main(monkeypatch, capsys, *args):
    monkeypatch.setattr("sys.argv", ["multifidelity", *args])
    bench.main()
    return capsys.readouterr().out.splitlines()


def test_the_table_holds_the_runs_of_the_noise_asked_for(tmp_path, monkeypatch, capsys):
    path = tmp_path / "mf.jsonl"
    runs = [record("mf", s, r) for s, r in enumerate([1.0, 3.0, 2.0])]  # fitted, before --noise
    runs += [record("sf", s, r, noise=0.0) for s, r in enumerate([4.0, 6.0, 5.0])]
    runs += [record("mf", s, r, noise=1e-5) for s, r in enumerate([7.0, 9.0, 8.0])]
    runs += [record("sf", s, r, noise=1e-5) for s, r in enumerate([1.0, 2.0, 3.0])]
    path.write_text("".join(json.dumps(r) + "\n" for r in runs))
    common = ["--problems", "branin-mf", "--budgets", "10", "--records", str(path), "--table-only"]
    (_, fitted) = run_main(monkeypatch, capsys, *common)
    (_, fixed) = run_main(monkeypatch, capsys, *common, "--noise", "1e-5")
    # medians 2 against 5 (noise fitted), 8 against 2 (fixed); fine evaluations' median 1
    assert fitted.split()[:4] == ["branin-mf", "10", "2", f"{np.percentile([1, 3, 2], 90):.3g}"]
    assert fitted.split()[4] == "5" and "yes" in fitted and "(3+3 runs)" in fitted
    assert fixed.split()[2] == "8" and fixed.split()[4] == "2" and "NO" in fixed
    assert "4 / 2 / 1" in fitted


def test_bad_noise_is_refused_in_one_line(monkeypatch, capsys):
    monkeypatch.setattr("sys.argv", ["multifidelity", "--noise", "-1", "--table-only"])
    with pytest.raises(SystemExit) as e:
        bench.main()
    assert e.value.code == 2
    assert "--noise: must be in [0, 100], got -1.0" in capsys.readouterr().err


def test_the_noise_reaches_both_halves_surrogates(monkeypatch):
    seen = {}
    mf_init = mf_loop.MultiFidelityOptimizer.__init__

    def spy(self, *args, **kw):
        seen["mf"] = kw["gp_settings"].noise
        mf_init(self, *args, **kw)

    monkeypatch.setattr(mf_loop.MultiFidelityOptimizer, "__init__", spy)
    r = bench.one("forrester-mf", 5, "mf", 0, 1e-3)
    assert seen["mf"] == 1e-3 and r["noise"] == 1e-3 and r["mode"] == "mf"
    campaign = mf_campaign.Campaign

    def spy_campaign(cfg, *args, **kw):
        seen["sf"] = cfg.optimizer.gp_settings().noise
        return campaign(cfg, *args, **kw)

    monkeypatch.setattr(mf_campaign, "Campaign", spy_campaign)
    r = bench.one("forrester-mf", 2, "sf", 0, 1e-3)
    assert seen["sf"] == 1e-3 and r["noise"] == 1e-3
    bench.one("forrester-mf", 2, "sf", 0, 0.0)
    assert seen["sf"] is None  # fitted
