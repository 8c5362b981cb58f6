import numpy as np

from spanbo.history import History, as_float, columns, read_rows


def test_round_trip_is_exact(tmp_path):
    cols = columns(("A", "k"), ["PI0", "EI0"])
    h = History(tmp_path / "h.csv", cols)
    rng = np.random.default_rng(0)
    rows = []
    for i in range(5):
        r = {
            "id": i,
            "phase": "bo",
            "iteration": i,
            "A": float(rng.uniform()),
            "k": float(rng.uniform()),
            "objective": float(rng.normal()) if i != 2 else None,
            "status": "ok" if i != 2 else "failed",
            "member": "EI0",
            "p_PI0": 0.25,
            "p_EI0": 0.75,
            "error": 'boom, "quoted"' if i == 2 else "",
        }
        h.append(r)
        rows.append(r)
    back = h.read()
    assert len(back) == 5
    for r, b in zip(rows, back, strict=True):
        assert float(b["A"]) == r["A"] and float(b["k"]) == r["k"]
        assert as_float(b["objective"]) == r["objective"]
        assert b["error"] == r["error"]


def test_torn_last_line_is_dropped_and_repaired(tmp_path):
    cols = columns(("x1",), ["UCB1"])
    h = History(tmp_path / "h.csv", cols)
    h.append(
        {"id": 0, "phase": "initial", "iteration": 0, "x1": 0.5, "objective": 1.0, "status": "ok"}
    )
    with open(h.path, "a") as f:
        f.write("1,initial,0,0.25,2.")  # a crash in the middle of a write
    assert [r["id"] for r in read_rows(h.path)] == ["0"]
    assert h.repair() > 0
    h.append(
        {"id": 1, "phase": "initial", "iteration": 0, "x1": 0.25, "objective": 2.0, "status": "ok"}
    )
    assert [r["objective"] for r in h.read()] == ["1.0", "2.0"]
