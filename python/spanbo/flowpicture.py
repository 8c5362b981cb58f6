"""A picture of the vortex system: an iso-surface of the Q criterion, coloured by the
spanwise vorticity, with the plate, on the uniform box around it (`spanbo evaluate
--picture`).

The surface is scikit-image's marching cubes on the box's Q (`spanbo.flow.flow_box`);
its triangles and the plate's quads are drawn as one matplotlib `Poly3DCollection`, so
that they are depth-sorted together, lit by one light from above. The level is a fixed
fraction of a high percentile of Q away from the plate (the points within two cells of
it hold the regularised plate's own shear layer, whose Q is large and not a vortex),
so that it follows the flow's strength rather than its single largest value.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.ndimage import map_coordinates

from .defaults import PICTURE_Q_FRACTION, PICTURE_Q_PERCENTILE
from .flow import FlowBox, plate_quads

MAX_TRIANGLES = 60_000  # a coarser marching step above this, so drawing stays quick
VIEW = (35.0, -55.0)  # elevation and azimuth (degrees) of the camera, y up


def plate_distance(box: FlowBox) -> np.ndarray:
    """Distance of every box point (nz, ny, nx) to the plate's surface."""
    pts = box.plate
    le = pts[:, 0, :].mean(axis=0)  # the leading edge's mid-span point
    chord_v = pts[0, -1] - pts[0, 0]
    chord = float(np.linalg.norm(chord_v))
    e_c = chord_v / chord
    span = float(pts[-1, 0, 2] - pts[0, 0, 2])
    x, y, z = np.meshgrid(*box.axes(), indexing="ij")
    p = np.stack([x, y, z], axis=-1).transpose(2, 1, 0, 3) - le  # (nz, ny, nx, 3)
    s = np.clip(p @ e_c, 0.0, chord)
    w = np.clip(p[..., 2], -0.5 * span, 0.5 * span)
    closest = s[..., None] * e_c + w[..., None] * np.array([0.0, 0.0, 1.0])
    return np.linalg.norm(p - closest, axis=-1)


def q_level(box: FlowBox) -> tuple[float, float]:
    """The iso-surface's level and the percentile of Q (away from the plate) it is a
    fraction of."""
    off = box.q[plate_distance(box) > 2.0 * box.h]
    ref = float(np.percentile(off, PICTURE_Q_PERCENTILE))
    return PICTURE_Q_FRACTION * ref, ref


def _shade(rgba: np.ndarray, normals: np.ndarray) -> np.ndarray:
    light = np.array([0.3, 1.0, 0.5])
    light /= np.linalg.norm(light)
    n = normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-30)
    k = 0.45 + 0.55 * np.abs(n @ light)
    out = rgba.copy()
    out[:, :3] *= k[:, None]
    return out


def draw_flow(box: FlowBox, path: str | Path, title: str = "") -> Path:
    """Writes the picture of ``box`` to ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import cm, colors
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    from skimage.measure import marching_cubes

    level, ref = q_level(box)
    q = box.q.transpose(2, 1, 0)  # (nx, ny, nz): marching cubes' vertices come out as x, y, z
    faces = np.empty((0, 3), dtype=int)
    verts = np.empty((0, 3))
    if ref > 0 and q.max() > level:
        step = 1
        while True:
            verts, faces, _, _ = marching_cubes(q, level, step_size=step)
            if len(faces) <= MAX_TRIANGLES or step >= 4:
                break
            step += 1
    wz = box.vorticity[2].transpose(2, 1, 0)
    vz = map_coordinates(wz, verts.T, order=1) if len(verts) else np.empty(0)
    xyz = box.origin + box.h * verts
    tri = xyz[faces]
    lim = max(float(np.percentile(np.abs(vz), 98)) if len(vz) else 1.0, 1e-12)
    norm = colors.Normalize(-lim, lim)
    cmap = matplotlib.colormaps["RdBu_r"]
    face_rgba = cmap(norm(vz[faces].mean(axis=1))) if len(faces) else np.empty((0, 4))
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])

    # the plate, cut into its point quads so it is depth-sorted with the surface
    ns, nc, _ = box.plate.shape
    pts = box.plate.reshape(-1, 3)
    quads = pts[plate_quads(ns, nc)]
    q_normals = np.cross(quads[:, 1] - quads[:, 0], quads[:, 3] - quads[:, 0])
    q_rgba = np.tile(colors.to_rgba("0.55"), (len(quads), 1))

    polys = list(tri) + list(quads)
    rgba = np.vstack([_shade(face_rgba, normals), _shade(q_rgba, q_normals)])
    fig = plt.figure(figsize=(8.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    coll = Poly3DCollection(polys, facecolors=rgba, edgecolors="none", linewidths=0)
    ax.add_collection3d(coll)
    axes = box.axes()
    lo = [a[0] for a in axes]
    hi = [a[-1] for a in axes]
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect([hi[d] - lo[d] for d in range(3)])
    ax.view_init(elev=VIEW[0], azim=VIEW[1], vertical_axis="y")
    ax.set_xlabel("x / c (free stream)")
    ax.set_ylabel("y / c")
    ax.set_zlabel("z / c (span)")
    sm = cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.6, pad=0.08, label=r"spanwise vorticity $\omega_z c / U$")
    head = f"{title}, " if title else ""
    ax.set_title(
        f"{head}t = {box.time:.2f}\niso-surface Q = {level:.3g} (U/c)$^2$ "
        f"({PICTURE_Q_FRACTION:g} x the {PICTURE_Q_PERCENTILE:g}th percentile of Q "
        "off the plate)",
        fontsize=9,
    )
    path = Path(path)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
