"""The figures: what their axes, colour bars and legends say, and what they mark, on
the committed quick plate campaign (docs/figures/paper-quick/history.csv) redrawn
from a run directory."""

import json
import shutil
from pathlib import Path

import matplotlib.figure
import numpy as np
import pytest

from spanbo.config import from_dict, load
from spanbo.figures import plot_run
from spanbo.history import read_rows
from spanbo.loop import STATE_VERSION
from spanbo.plots import _label_points, objective_label, pyplot, reference

ROOT = Path(__file__).resolve().parent.parent


def run_dir_from_history(history: Path, config: Path, out: Path) -> Path:
    """A run directory that `spanbo plot` and `spanbo report` read, from a finished
    campaign's history.csv and its config (the optimiser state holds its observations
    and nothing in flight)."""
    cfg = load(config)
    rows = read_rows(history)
    out.mkdir(parents=True)
    (out / "run.json").write_text(json.dumps({"config": cfg.to_dict()}))
    shutil.copy(history, out / "history.csv")
    obs = [
        {
            "id": int(r["id"]),
            "x": [float(r[n]) for n in cfg.names],
            "value": float(r["objective"]) if r["objective"] else None,
            "status": r["status"],
        }
        for r in rows
    ]
    state = {
        "version": STATE_VERSION,
        "initial": [],
        "issued_initial": sum(r["phase"] == "initial" for r in rows),
        "iteration": max(int(r["iteration"]) for r in rows),
        "next_id": len(rows),
        "observations": obs,
        "pending": [],
        "done": [],
        "hedge": {},
    }
    (out / "state.json").write_text(json.dumps(state))
    return out


def test_the_objective_is_named_and_the_reference_drawn_only_for_the_study_case():
    plate = from_dict({"objective": {"kind": "plate"}})
    assert objective_label(plate) == "PF"
    assert reference(plate) == {"value": 1.65, "x": {"A": 1.0, "k": 0.49}, "aoa": 25.0, "re": 300.0}
    assert reference(from_dict({"objective": {"kind": "plate", "aoa": 30.0}})) is None
    assert objective_label(from_dict({"objective": {"kind": "cosine"}})) == "objective"
    cmd = {"kind": "command", "command": "/bin/echo {A}"}
    v = {"A": [0.0, 1.0]}
    assert objective_label(from_dict({"objective": cmd, "variables": v})) == "echo"
    keyed = from_dict({"objective": dict(cmd, key="pf"), "variables": v})
    assert objective_label(keyed) == "echo: pf"


def test_a_cluster_of_points_gets_one_label():
    plt = pyplot()
    fig, ax = plt.subplots()
    ax.set_xlim(0, 1), ax.set_ylim(0, 1)
    cluster = [(0.5 + 1e-3 * i, 0.5) for i in range(10)]
    spread = [(0.1 + 0.2 * i, 0.2) for i in range(5)]
    assert _label_points(ax, cluster, [str(i) for i in range(10)]) == 9
    assert _label_points(ax, spread, [str(i) for i in range(5)]) == 0
    assert [t.get_text() for t in ax.texts] == ["0", "0", "1", "2", "3", "4"]
    plt.close(fig)


@pytest.fixture
def drawn(tmp_path, monkeypatch):
    """Every figure of the committed quick campaign, as saved: name -> Figure."""
    figs = {}
    save = matplotlib.figure.Figure.savefig

    def keep(fig, path, *a, **kw):
        figs[Path(path).stem] = fig
        return save(fig, path, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", keep)
    run = run_dir_from_history(
        ROOT / "docs" / "figures" / "paper-quick" / "history.csv",
        ROOT / "configs" / "paper-quick.toml",
        tmp_path / "run",
    )
    paths = plot_run(run)
    assert {p.stem for p in paths} == set(figs)
    return run, figs


def _labels(fig):
    return [a.get_ylabel() for a in fig.axes]


def _legend(fig):
    legends = list(fig.legends) + [a.get_legend() for a in fig.axes if a.get_legend()]
    return [t.get_text() for leg in legends for t in leg.get_texts()]


def test_the_plate_campaign_figures_say_what_they_show(drawn):
    from spanbo.report import report_run

    run, figs = drawn
    study = "the study: PF 1.65 at A = 1.00, k = 0.49"
    assert {"surrogate_it00", "surrogate_it15", "info_maps", "history"} <= set(figs)
    first = figs["surrogate_it00"]
    assert {"PF: GP mean", "PF: GP standard deviation"} <= set(_labels(first))
    assert [a.get_xlabel() for a in first.axes[:2]] == ["k", "k"]
    assert {"surrogate argmax", "next proposal (iteration 1)", study} <= set(_legend(first))
    # the next proposal is the point the history holds for iteration 1, at (k, A)
    rows = read_rows(run / "history.csv")
    it1 = next(r for r in rows if r["iteration"] == "1")
    cross = next(ln for ln in first.axes[0].lines if ln.get_marker() == "X")
    assert (cross.get_xdata()[0], cross.get_ydata()[0]) == (float(it1["k"]), float(it1["A"]))
    # after the last iteration: no next proposal; the argmax is report's surrogate optimum
    last = figs["surrogate_it15"]
    assert not any(t.startswith("next proposal") for t in _legend(last))
    star = next(ln for ln in last.axes[0].lines if ln.get_marker() == "*")
    _, summary = report_run(run)
    px = summary["predicted_x"]
    assert star.get_xdata()[0] == pytest.approx(px["k"], abs=1e-9)
    assert star.get_ydata()[0] == pytest.approx(px["A"], abs=1e-9)
    # hedged points numbered by iteration, the cluster at the optimum labelled once
    texts = [t.get_text() for t in last.axes[0].texts]
    assert texts and len(texts) < 15 and set(texts) <= {str(i) for i in range(1, 16)}
    maps = figs["info_maps"]
    bars = [lab for lab in _labels(maps) if "GP of 35 evaluations" in lab]
    assert [b.split(" (")[0] for b in bars] == ["$C_L$", "$C_D$", "power term"]
    hist = figs["history"]
    assert hist.axes[0].get_ylabel() == "PF" and study in _legend(hist)
    line = next(ln for ln in hist.axes[0].lines if ln.get_label() == study)
    assert np.allclose(line.get_ydata(), 1.65)
