"""Flow output: the .vti snapshots, the plate's .vtp and their .pvd series read back with
VTK's own readers, and `spanbo evaluate --snapshot/--picture` on a short quick run."""

import math
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import spanbo
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkIOXML import vtkXMLImageDataReader, vtkXMLPolyDataReader

from spanbo._solver import plate_points
from spanbo.flow import FLOW_PVD, PLATE_PVD, SnapshotSeries, read_pvd, uniform_box
from spanbo.solver import PlateSpec, RunCheckpoint, run_plate

A, K = 1.0, 0.49
SPEC = PlateSpec(A=A, k=K, resolution="quick", t_skip=0.1, t_end=0.3)
EVERY = 0.1


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("ib-cache")


@pytest.fixture(scope="module")
def run(tmp_path_factory, cache):
    out = tmp_path_factory.mktemp("snapshots")
    res, sim = run_plate(SPEC, cache, snapshots=SnapshotSeries(out, EVERY, SPEC))
    return out, res, sim


def _read(reader, path):
    """The data set a VTK XML reader reads from ``path`` and its TimeValue."""
    r = reader()
    r.SetFileName(str(path))
    r.Update()
    data = r.GetOutput()
    return data, vtk_to_numpy(data.GetFieldData().GetArray("TimeValue"))[0]


def _read_vti(path):
    img, t = _read(vtkXMLImageDataReader, path)
    pd = img.GetPointData()
    arrays = {
        pd.GetArrayName(i): vtk_to_numpy(pd.GetArray(i)) for i in range(pd.GetNumberOfArrays())
    }
    return img, arrays, t


def _read_vtp(path):
    poly, t = _read(vtkXMLPolyDataReader, path)
    return poly, vtk_to_numpy(poly.GetPoints().GetData()), t


def test_the_series_lists_a_snapshot_every_interval_and_at_the_end(run):
    out, res, sim = run
    dt = res.dt
    # the first step at or after 0.1 and 0.2, and the last step (t_end = 0.3)
    steps = sorted({math.ceil(0.1 / dt), math.ceil(0.2 / dt), res.steps})
    flow, plate = read_pvd(out / FLOW_PVD), read_pvd(out / PLATE_PVD)
    assert [f for _, f in flow] == [f"flow/flow_{s:07d}.vti" for s in steps]
    assert [f for _, f in plate] == [f"flow/plate_{s:07d}.vtp" for s in steps]
    for (t, f), (tp, _), s in zip(flow, plate, steps, strict=True):
        assert t == pytest.approx(s * dt, abs=1e-9) and tp == t
        assert _read_vti(out / f)[2] == pytest.approx(t, abs=1e-12)  # its own TimeValue
    assert sorted(p.name for p in (out / "flow").iterdir()) == sorted(
        [f.split("/")[1] for _, f in flow + plate]
    )


def test_the_last_snapshot_holds_the_solver_velocity_and_its_curl(run):
    out, res, sim = run
    t, f = read_pvd(out / FLOW_PVD)[-1]
    img, arrays, _ = _read_vti(out / f)
    nodes = [np.asarray(a) for a in sim.axes()]
    h = sim.setup_info()["h"]
    box = uniform_box(nodes, h)
    n = [len(a) - 1 for a in nodes]
    dims = [b.stop - b.start for b in box]
    assert list(img.GetDimensions()) == dims
    assert img.GetSpacing() == pytest.approx((h, h, h), rel=1e-15)
    centre = [0.5 * (nodes[d][box[d].start] + nodes[d][box[d].start + 1]) for d in range(3)]
    centre[2] += A * math.sin(2 * K * t)  # the box moves with the plate
    assert img.GetOrigin() == pytest.approx(centre, abs=1e-12)
    npts = int(np.prod(dims))
    assert arrays["Q"].shape == (npts,)
    assert arrays["vorticity"].shape == arrays["velocity"].shape == (npts, 3)
    assert all(np.all(np.isfinite(a)) for a in arrays.values())
    # the velocity as the binding returns it (relative to the plate), to float32 round-off
    u = np.asarray(sim.cell_velocity()).reshape(3, n[2], n[1], n[0])
    want = np.moveaxis(u[:, box[2], box[1], box[0]], 0, -1).reshape(-1, 3)
    assert np.array_equal(arrays["velocity"], want.astype(np.float32))
    # vorticity = curl u and Q = -(1/2) du_i/dx_j du_j/dx_i, by central differences
    # inside the box
    v = arrays["velocity"].astype(float).reshape(dims[2], dims[1], dims[0], 3)
    g = np.empty((3, 3, dims[2] - 2, dims[1] - 2, dims[0] - 2))
    for i in range(3):
        c = v[..., i]
        g[i, 0] = (c[1:-1, 1:-1, 2:] - c[1:-1, 1:-1, :-2]) / (2 * h)
        g[i, 1] = (c[1:-1, 2:, 1:-1] - c[1:-1, :-2, 1:-1]) / (2 * h)
        g[i, 2] = (c[2:, 1:-1, 1:-1] - c[:-2, 1:-1, 1:-1]) / (2 * h)
    curl = np.stack([g[2, 1] - g[1, 2], g[0, 2] - g[2, 0], g[1, 0] - g[0, 1]], axis=-1)
    w = arrays["vorticity"].reshape(dims[2], dims[1], dims[0], 3)[1:-1, 1:-1, 1:-1]
    scale = np.abs(w).max()
    assert scale > 1.0
    np.testing.assert_allclose(w, curl, rtol=0, atol=1e-4 * scale)
    q = -0.5 * np.einsum("ij...,ji...->...", g, g)
    qf = arrays["Q"].reshape(dims[2], dims[1], dims[0])[1:-1, 1:-1, 1:-1]
    np.testing.assert_allclose(qf, q, rtol=0, atol=1e-4 * np.abs(qf).max())


def test_the_plate_file_holds_the_plate_where_the_motion_puts_it(run):
    out, res, sim = run
    nc, ns = 14, 26  # the quick grid's plate points: round(1 / 0.08) + 1, 2 / 0.08 + 1
    assert sim.setup_info()["points"] == nc * ns
    alpha = math.radians(SPEC.aoa)
    for t, f in read_pvd(out / PLATE_PVD):
        poly, pts, tf = _read_vtp(out / f)
        assert tf == pytest.approx(t, abs=1e-12) and poly.GetNumberOfPolys() == (nc - 1) * (ns - 1)
        assert pts.shape == (nc * ns, 3)
        zc = A * math.sin(2 * K * t)  # z_c(t) = A sin 2kt
        along = pts[:, 0] * math.cos(alpha) - pts[:, 1] * math.sin(alpha)
        assert along.min() == pytest.approx(0.0, abs=1e-12)  # the leading edge at x = y = 0
        assert along.max() == pytest.approx(1.0, abs=1e-12)  # the chord
        assert pts[:, 2].min() == pytest.approx(zc - 1.0, abs=1e-12)  # the span, 2
        assert pts[:, 2].max() == pytest.approx(zc + 1.0, abs=1e-12)
        normal = pts[:, 0] * math.sin(alpha) + pts[:, 1] * math.cos(alpha)
        assert np.abs(normal).max() < 1e-12  # flat
        cells = poly.GetPolys()
        assert cells.GetMaxCellSize() == 4
        # the solver's own points at the snapshot's time, in its order
        np.testing.assert_allclose(pts, plate_points(SPEC.case(), tf).reshape(-1, 3), atol=1e-14)


@pytest.mark.parametrize("resolution, h", [("quick", 0.08), ("standard", 0.04), ("fine", 0.02)])
def test_the_binding_lays_the_plate_out_as_the_method_says(resolution, h):
    # chord 1 from the leading edge at the origin along (cos aoa, -sin aoa, 0), span 2
    # about z_c(t) = A sin 2kt, round(c / h) + 1 by b / h + 1 points, edges included
    spec = PlateSpec(A=0.7, k=0.3, resolution=resolution, aoa=20.0)
    t = 2.1
    pts = plate_points(spec.case(), t)
    nc, ns = math.floor(1.0 / h + 0.5) + 1, round(2.0 / h) + 1  # Rust's round: half up
    assert pts.shape == (ns, nc, 3)
    a = math.radians(20.0)
    sc = np.linspace(0.0, 1.0, nc)
    want = np.empty((ns, nc, 3))
    want[..., 0], want[..., 1] = sc * math.cos(a), -sc * math.sin(a)
    want[..., 2] = (np.linspace(-1.0, 1.0, ns) + 0.7 * math.sin(2 * 0.3 * t))[:, None]
    np.testing.assert_allclose(pts, want, rtol=0, atol=1e-14)
    with pytest.raises(ValueError, match="aoa"):
        plate_points({**spec.case(), "aoa": 60.0}, t)


def test_an_interrupted_run_keeps_its_snapshots_and_takes_the_rest(run, tmp_path, cache):
    out, res, _ = run
    cp = RunCheckpoint(tmp_path / "checkpoint.npz", every_s=1e9)

    def stop_after_the_first_snapshot(done, total, info):
        if (tmp_path / FLOW_PVD).exists() and not info.get("resumed"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_plate(
            SPEC,
            cache,
            stop_after_the_first_snapshot,
            checkpoint=cp,
            snapshots=SnapshotSeries(tmp_path, EVERY, SPEC),
        )
    assert len(read_pvd(tmp_path / FLOW_PVD)) == 1
    run_plate(SPEC, cache, checkpoint=cp, snapshots=SnapshotSeries(tmp_path, EVERY, SPEC))
    assert read_pvd(tmp_path / FLOW_PVD) == read_pvd(out / FLOW_PVD)
    assert read_pvd(tmp_path / PLATE_PVD) == read_pvd(out / PLATE_PVD)
    for _, f in read_pvd(out / FLOW_PVD):
        a, b = _read_vti(tmp_path / f)[1], _read_vti(out / f)[1]
        np.testing.assert_allclose(a["velocity"], b["velocity"], rtol=0, atol=1e-6)


def test_evaluate_writes_the_series_and_the_picture(tmp_path, cache):
    out = tmp_path / "ev"
    p = spanbo(
        "evaluate", "--A", A, "--k", K, "--t-skip", 0.1, "--t-end", 0.3, "--quiet",
        "--out", out, "--snapshot", "--snapshot-every", EVERY, "--picture", "--cache-dir", cache,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert len(read_pvd(out / FLOW_PVD)) == len(read_pvd(out / PLATE_PVD)) == 3
    png = (out / "flow.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 20_000
    assert not (out / "flow.vtk").exists()


def test_the_default_interval_is_one_time_unit(tmp_path, cache):
    out = tmp_path / "ev"
    p = spanbo(
        "evaluate", "--A", A, "--k", K, "--t-skip", 0.1, "--t-end", 1.5, "--quiet",
        "--out", out, "--snapshot", "--cache-dir", cache,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr
    times = [t for t, _ in read_pvd(out / FLOW_PVD)]
    assert len(times) == 2 and 1.0 <= times[0] < 1.0 + 0.02 and times[1] >= 1.5


REFUSED = [
    (["--snapshot"], "error: --snapshot: needs --out DIR"),
    (["--picture"], "error: --picture: needs --out DIR"),
    (["--snapshot-every", "2"], "error: --snapshot-every: only with --snapshot"),
]


@pytest.mark.parametrize("flags, line", REFUSED)
def test_flow_flags_without_what_they_need_are_refused_at_once(flags, line):
    from click.testing import CliRunner

    from spanbo.cli import main

    t0 = time.time()
    r = CliRunner().invoke(main, ["evaluate", "--A", "1", "--k", "0.49", *flags])
    assert time.time() - t0 < 1.0
    assert r.exit_code == 2 and r.stdout == ""
    assert r.stderr.splitlines() == [r.stderr.strip()] and r.stderr.startswith(line)


@pytest.mark.parametrize("flags, line", REFUSED)
def test_the_refusal_comes_before_a_simulation_is_set_up(flags, line):
    # the solver's simulation replaced by one that counts what is built
    code = (
        "import sys\nimport spanbo._solver as s\nbuilt = []\n"
        "class Sim:\n    def __init__(self, *a, **k):\n        built.append(a)\n"
        "s.PlateSimulation = Sim\n"
        "from spanbo.cli import main\ntry:\n    main(sys.argv[1:])\n"
        "except SystemExit as e:\n    print(e.code, len(built))\n"
    )
    argv = ["evaluate", "--A", "1", "--k", "0.49", *flags]
    p = subprocess.run(
        [sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120
    )
    assert p.stdout.split() == ["2", "0"] and p.stderr.startswith(line)


def test_a_plate_campaign_draws_the_flow_at_its_best_point(tmp_path, cache):
    from spanbo.campaign import Campaign
    from spanbo.config import from_dict
    from spanbo.figures import flow_picture

    cfg = from_dict({"objective": {"kind": "plate"}, "plots": {"flow_picture": True}})
    camp = Campaign(cfg, tmp_path / "run", progress=False)
    camp.objective.cache_dir = str(cache)
    camp.objective.case.update(t_skip=0.1, t_end=0.3)  # a short run of the best point
    assert camp.objective.spec({"A": A, "k": K}) == SPEC  # the force systems in the cache
    path = flow_picture(camp.objective, {"A": A, "k": K}, camp.out.figures)
    assert path == tmp_path / "run" / "figures" / "flow_best.png"
    png = path.read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 20_000


def test_flow_picture_is_refused_for_an_objective_without_a_flow():
    from spanbo.config import ConfigError, from_dict

    with pytest.raises(ConfigError, match=r"^plots.flow_picture: only for objective.kind"):
        from_dict({"objective": {"kind": "cosine"}, "plots": {"flow_picture": True}})
