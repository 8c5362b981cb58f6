"""The flow around the plate as files ParaView opens: VTK XML image data of the uniform
box (.vti), the plate as a polygon (.vtp) and ParaView time series of both (.pvd).

`flow_box(sim, spec)` takes the fields from a running `spanbo._solver.PlateSimulation`
of the case `spec`: the cell-centred velocity on the uniform box around the plate
(spacing h), the vorticity and the Q criterion Q = (|Omega|^2 - |S|^2) / 2 from
second-order differences of it (the box's outer cells use the stretched cells beyond
it), and the plate's Lagrangian points (as the solver lays them out,
`spanbo._solver.plate_points`). The solver works in the plate's frame, where
the plate never moves; the files place box and plate in the frame of the far field,
shifted along the span by the motion's displacement z_c(t) = A sin 2kt, so that
ParaView shows the plate moving. The velocity is the solver's, relative to the plate:
add (0, 0, 2 A k cos 2kt) for the far field's frame. Vorticity and Q are the same in
both. `flow_box(sim, spec, region)` gives the same fields on a larger region at
spacing h, interpolated from the stretched cells around the box (for the picture).

`SnapshotSeries` writes a snapshot every `every` time units of a run and at its end:
``flow/flow_<step>.vti`` and ``flow/plate_<step>.vtp``, indexed with their times by
``flow.pvd`` and ``plate.pvd``. The XML is written with the standard library
(zlib-compressed appended raw data, the format VTK itself writes by default).
"""

from __future__ import annotations

import math
import struct
import xml.etree.ElementTree as ET
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import map_coordinates

from ._solver import plate_points
from .durable import write_atomic

FLOW_DIR = "flow"
FLOW_PVD = "flow.pvd"
PLATE_PVD = "plate.pvd"
BLOCK = 1 << 16  # bytes per compressed block


@dataclass
class FlowBox:
    """The fields on the uniform box at one time: point ``[k, j, i]`` (x fastest) sits
    at ``origin + h * (i, j, k)`` in the far field's frame."""

    time: float
    step: int
    origin: np.ndarray  # (3,)
    h: float
    velocity: np.ndarray  # (3, nz, ny, nx), relative to the plate
    vorticity: np.ndarray  # (3, nz, ny, nx)
    q: np.ndarray  # (nz, ny, nx)
    plate: np.ndarray  # (n_span, n_chord, 3) Lagrangian points, far field's frame
    displacement: float  # the plate's spanwise shift z_c(t)

    @property
    def shape(self) -> tuple[int, int, int]:
        """(nx, ny, nz)."""
        nz, ny, nx = self.q.shape
        return nx, ny, nz

    def axes(self) -> list[np.ndarray]:
        """Point coordinates along x, y, z."""
        return [self.origin[d] + self.h * np.arange(n) for d, n in enumerate(self.shape)]


def uniform_box(axes, h: float) -> list[slice]:
    """The cells of width h along each axis (the uniform box), as slices of cells."""
    out = []
    for a in axes:
        w = np.diff(np.asarray(a))
        uni = np.flatnonzero(np.abs(w - h) < 1e-9 * h)
        out.append(slice(int(uni.min()), int(uni.max()) + 1))
    return out


def _derived(u: np.ndarray, centres, cells) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Velocity, vorticity and Q on the cells ``cells`` (slices along x, y, z) of the
    cell-centred velocity ``u`` (3, nz, ny, nx): second-order differences on the
    stretched spacing (np.gradient), with one cell more on each side where there is
    one, so that the outer cells get central differences too."""
    n = u.shape[:0:-1]
    pad = [slice(max(c.start - 1, 0), min(c.stop + 1, m)) for c, m in zip(cells, n, strict=True)]
    inner = [slice(c.start - p.start, c.stop - p.start) for c, p in zip(cells, pad, strict=True)]
    up = u[:, pad[2], pad[1], pad[0]]
    cz, cy, cx = (centres[d][pad[d]] for d in (2, 1, 0))
    # grads[i, j] = d u_i / d x_j
    grads = np.empty((3, 3) + tuple(c.stop - c.start for c in cells[::-1]))
    for i in range(3):
        gz, gy, gx = np.gradient(up[i], cz, cy, cx)
        for j, g in enumerate((gx, gy, gz)):
            grads[i, j] = g[inner[2], inner[1], inner[0]]
    sym = 0.5 * (grads + grads.transpose(1, 0, 2, 3, 4))
    anti = 0.5 * (grads - grads.transpose(1, 0, 2, 3, 4))
    q = 0.5 * (np.sum(anti**2, axis=(0, 1)) - np.sum(sym**2, axis=(0, 1)))
    vort = np.stack(
        [grads[2, 1] - grads[1, 2], grads[0, 2] - grads[2, 0], grads[1, 0] - grads[0, 1]]
    )
    vel = np.ascontiguousarray(u[:, cells[2], cells[1], cells[0]])
    return vel, vort, q


def _resample(a: np.ndarray, centres, axes) -> np.ndarray:
    """Trilinear interpolation of ``a`` (..., nz, ny, nx) on the rectilinear points
    ``centres`` (x, y, z) at the uniform points ``axes`` (x, y, z)."""
    idx = [np.interp(axes[d], centres[d], np.arange(len(centres[d]))) for d in range(3)]
    z, y, x = np.meshgrid(idx[2], idx[1], idx[0], indexing="ij")
    coords = np.stack([z, y, x])
    if a.ndim == 3:
        return map_coordinates(a, coords, order=1)
    return np.stack([map_coordinates(c, coords, order=1) for c in a])


def flow_box(sim, spec, region=None) -> FlowBox:
    """Velocity, vorticity, Q and the plate from ``sim`` (a run of the PlateSpec
    ``spec``) at its current time: on the
    uniform box (the solver's own cells), or, given ``region`` = (lo, hi) in the plate's
    frame, on points of spacing h filling it, interpolated (trilinear) from the cells,
    which beyond the uniform box are stretched and so coarser than h."""
    nodes = [np.asarray(a) for a in sim.axes()]
    n = [len(a) - 1 for a in nodes]
    centres = [0.5 * (a[:-1] + a[1:]) for a in nodes]
    h = float(sim.setup_info()["h"])
    u = np.asarray(sim.cell_velocity()).reshape(3, n[2], n[1], n[0])
    if region is None:
        cells = uniform_box(nodes, h)
    else:
        lo, hi = (np.asarray(v, dtype=float) for v in region)
        cells = []
        for d in range(3):
            i0 = max(int(np.searchsorted(centres[d], lo[d])) - 1, 0)
            i1 = min(int(np.searchsorted(centres[d], hi[d])) + 1, n[d])
            cells.append(slice(i0, i1))
    vel, vort, q = _derived(u, centres, cells)
    sub = [centres[d][cells[d]] for d in range(3)]
    if region is None:
        origin = np.array([c[0] for c in sub])
    else:
        lo = np.maximum(lo, [c[0] for c in sub])
        hi = np.minimum(hi, [c[-1] for c in sub])
        counts = [int(np.floor((hi[d] - lo[d]) / h + 1e-9)) + 1 for d in range(3)]
        axes = [lo[d] + h * np.arange(counts[d]) for d in range(3)]
        vel, vort, q = (_resample(a, sub, axes) for a in (vel, vort, q))
        origin = lo.copy()
    plate = plate_points(spec.case(), float(sim.time))
    dz = 0.5 * (plate[0, 0, 2] + plate[-1, 0, 2])  # the span's ends are +-b/2 about z_c(t)
    origin[2] += dz
    return FlowBox(
        time=float(sim.time),
        step=int(sim.steps),
        origin=origin,
        h=h,
        velocity=vel,
        vorticity=vort,
        q=q,
        plate=plate,
        displacement=dz,
    )


# --- VTK XML ------------------------------------------------------------------------

_VTK_TYPES = {
    np.dtype("<f4"): "Float32",
    np.dtype("<f8"): "Float64",
    np.dtype("<i8"): "Int64",
    np.dtype("<u1"): "UInt8",
}


def _compressed(a: np.ndarray) -> bytes:
    """One appended array in VTK's zlib block format with UInt64 headers: number of
    blocks, block size, size of the last block (0: full), compressed sizes, blocks."""
    raw = np.ascontiguousarray(a).tobytes()
    blocks = [raw[i : i + BLOCK] for i in range(0, len(raw), BLOCK)] or [b""]
    packed = [zlib.compress(b, 6) for b in blocks]
    last = len(blocks[-1]) if len(blocks[-1]) != BLOCK else 0
    header = struct.pack(f"<{3 + len(packed)}Q", len(packed), BLOCK, last, *map(len, packed))
    return header + b"".join(packed)


class _Appended:
    """DataArray elements whose data go to one appended block at the file's end."""

    def __init__(self):
        self.chunks: list[bytes] = []
        self.offset = 0

    def array(self, parent: ET.Element, name: str, a: np.ndarray, ncomp: int = 1) -> None:
        a = np.asarray(a)
        dt = a.dtype.newbyteorder("<")
        ET.SubElement(
            parent,
            "DataArray",
            type=_VTK_TYPES[dt],
            Name=name,
            NumberOfComponents=str(ncomp),
            format="appended",
            offset=str(self.offset),
        )
        data = _compressed(a.astype(dt, copy=False))
        self.chunks.append(data)
        self.offset += len(data)

    def write(self, path: Path, root: ET.Element) -> None:
        ET.SubElement(root, "AppendedData", encoding="raw").text = "\n_"
        ET.indent(root)
        text = ET.tostring(root, encoding="unicode")
        head, tail = text.rsplit("</AppendedData>", 1)

        def write(f):
            f.write(b'<?xml version="1.0"?>\n')
            f.write(head.encode())
            for c in self.chunks:
                f.write(c)
            f.write(b"\n</AppendedData>" + tail.encode() + b"\n")

        write_atomic(path, write, binary=True)


def _vtkfile(kind: str) -> ET.Element:
    return ET.Element(
        "VTKFile",
        type=kind,
        version="1.0",
        byte_order="LittleEndian",
        header_type="UInt64",
        compressor="vtkZLibDataCompressor",
    )


def _time_field(parent: ET.Element, t: float) -> None:
    fd = ET.SubElement(parent, "FieldData")
    el = ET.SubElement(
        fd, "DataArray", type="Float64", Name="TimeValue", NumberOfTuples="1", format="ascii"
    )
    el.text = repr(float(t))


def _vectors(v: np.ndarray) -> np.ndarray:
    """(3, nz, ny, nx) -> (nz * ny * nx, 3) float32, x fastest."""
    return np.moveaxis(v, 0, -1).reshape(-1, 3).astype("<f4")


def write_vti(path: str | Path, box: FlowBox) -> Path:
    """The box's Q (scalar), vorticity and velocity (vectors) as VTK XML image data."""
    path = Path(path)
    nx, ny, nz = box.shape
    extent = f"0 {nx - 1} 0 {ny - 1} 0 {nz - 1}"
    root = _vtkfile("ImageData")
    img = ET.SubElement(
        root,
        "ImageData",
        WholeExtent=extent,
        Origin=" ".join(repr(float(o)) for o in box.origin),
        Spacing=" ".join([repr(box.h)] * 3),
        Direction="1 0 0 0 1 0 0 0 1",
    )
    _time_field(img, box.time)
    piece = ET.SubElement(img, "Piece", Extent=extent)
    pd = ET.SubElement(piece, "PointData", Scalars="Q", Vectors="vorticity")
    app = _Appended()
    app.array(pd, "Q", box.q.reshape(-1).astype("<f4"))
    app.array(pd, "vorticity", _vectors(box.vorticity), 3)
    app.array(pd, "velocity", _vectors(box.velocity), 3)
    ET.SubElement(piece, "CellData")
    app.write(path, root)
    return path


def plate_quads(n_span: int, n_chord: int) -> np.ndarray:
    """(n_quads, 4) point indices of the quads between neighbouring Lagrangian points
    (point ``i + n_chord * j``), counter-clockwise seen from the suction side."""
    i, j = np.meshgrid(np.arange(n_chord - 1), np.arange(n_span - 1))
    a = (i + n_chord * j).ravel()
    return np.stack([a, a + n_chord, a + n_chord + 1, a + 1], axis=1)


def write_vtp(path: str | Path, box: FlowBox) -> Path:
    """The plate's surface at the box's time as VTK XML polygon data: its Lagrangian
    points and the quads between them."""
    path = Path(path)
    ns, nc, _ = box.plate.shape
    quads = plate_quads(ns, nc)
    root = _vtkfile("PolyData")
    poly = ET.SubElement(root, "PolyData")
    _time_field(poly, box.time)
    piece = ET.SubElement(
        poly,
        "Piece",
        NumberOfPoints=str(ns * nc),
        NumberOfVerts="0",
        NumberOfLines="0",
        NumberOfStrips="0",
        NumberOfPolys=str(len(quads)),
    )
    app = _Appended()
    app.array(ET.SubElement(piece, "Points"), "Points", box.plate.reshape(-1, 3), 3)
    polys = ET.SubElement(piece, "Polys")
    app.array(polys, "connectivity", quads.reshape(-1).astype("<i8"))
    app.array(polys, "offsets", (4 * np.arange(1, len(quads) + 1)).astype("<i8"))
    app.write(path, root)
    return path


def write_pvd(path: str | Path, entries: list[tuple[float, str]]) -> Path:
    """A ParaView collection: one data set per (time, file relative to the .pvd)."""
    root = ET.Element("VTKFile", type="Collection", version="1.0", byte_order="LittleEndian")
    col = ET.SubElement(root, "Collection")
    for t, f in entries:
        ET.SubElement(col, "DataSet", timestep=repr(float(t)), part="0", file=f)
    ET.indent(root)
    text = '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    write_atomic(Path(path), lambda fh: fh.write(text))
    return Path(path)


def read_pvd(path: str | Path) -> list[tuple[float, str]]:
    """The (time, file) entries of a collection written by :func:`write_pvd`."""
    root = ET.parse(path).getroot()
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


class SnapshotSeries:
    """Flow and plate snapshots of one run into ``out``: at the first step at or after
    every multiple of ``every`` time units, and at the run's last step. A run continued
    from a checkpoint keeps the snapshots up to its step and rewrites the later ones."""

    def __init__(self, out: str | Path, every: float, spec):
        self.spec = spec
        if not (math.isfinite(every) and every > 0):
            raise ValueError(f"every = {every}: must be a positive number of time units")
        self.out = Path(out)
        self.every = float(every)
        self.flow: list[tuple[float, str]] = []
        self.plate: list[tuple[float, str]] = []

    @staticmethod
    def _step_of(name: str) -> int:
        return int(Path(name).stem.rsplit("_", 1)[1])

    def start(self, sim) -> None:
        """Before the run's first step (or its first after a restore)."""
        (self.out / FLOW_DIR).mkdir(parents=True, exist_ok=True)
        here = int(sim.steps)
        for attr, name in (("flow", FLOW_PVD), ("plate", PLATE_PVD)):
            p = self.out / name
            old = read_pvd(p) if p.exists() else []
            setattr(self, attr, [e for e in old if self._step_of(e[1]) <= here])

    def _due_step(self, sim) -> int | None:
        """The step of the next snapshot after the last one taken (None: the last step's
        is taken)."""
        dt, total = float(sim.dt), int(sim.total_steps)
        last = self._step_of(self.flow[-1][1]) if self.flow else 0
        if last >= total:
            return None
        t_last = last * dt
        m = math.floor(t_last / self.every + 1e-9) + 1
        step = math.ceil(m * self.every / dt - 1e-9)
        return min(max(step, last + 1), total)

    def steps_to_next(self, sim) -> int:
        """Steps the run may take before the next snapshot is due (at least 1)."""
        due = self._due_step(sim)
        return max(1, (int(sim.total_steps) if due is None else due) - int(sim.steps))

    def after_steps(self, sim) -> None:
        """Writes a snapshot if one is due at the run's current step."""
        due = self._due_step(sim)
        if due is not None and int(sim.steps) >= due:
            self.take(sim)

    def take(self, sim, box: FlowBox | None = None) -> FlowBox:
        box = flow_box(sim, self.spec) if box is None else box
        tag = f"{box.step:07d}"
        vti = f"{FLOW_DIR}/flow_{tag}.vti"
        vtp = f"{FLOW_DIR}/plate_{tag}.vtp"
        write_vti(self.out / vti, box)
        write_vtp(self.out / vtp, box)
        self.flow = [e for e in self.flow if e[1] != vti] + [(box.time, vti)]
        self.plate = [e for e in self.plate if e[1] != vtp] + [(box.time, vtp)]
        write_pvd(self.out / FLOW_PVD, self.flow)
        write_pvd(self.out / PLATE_PVD, self.plate)
        return box
