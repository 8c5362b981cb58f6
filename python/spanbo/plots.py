"""Figures of a run, drawn from its directory alone (config + history), so that
`spanbo plot DIR` redraws them at any time. PNG files in DIR/figures."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .campaign import load_run  # noqa: E402
from .report import fit_history_gp  # noqa: E402

DPI = 130


def _axes_order(cfg) -> tuple[int, int]:
    """Which variables go on the horizontal and vertical axes: the study draws the
    plate's design space as (k, A)."""
    if cfg.objective.kind == "plate":
        return cfg.names.index("k"), cfg.names.index("A")
    return 0, 1


def _rows_arrays(cfg, rows):
    names = cfg.names
    x = np.array([[float(r[n]) for n in names] for r in rows]).reshape(len(rows), len(names))
    val = np.array([float(r["objective"]) if r["objective"] else np.nan for r in rows])
    phase = np.array([r["phase"] for r in rows])
    it = np.array([int(r["iteration"]) for r in rows])
    return x, val, phase, it


def initial_design(cfg, rows, out: Path) -> Path:
    x, val, phase, _ = _rows_arrays(cfg, rows)
    ia, ib = _axes_order(cfg) if len(cfg.names) >= 2 else (0, 0)
    fig, ax = plt.subplots(figsize=(5, 4.5))
    init = phase == "initial"
    sc = ax.scatter(
        x[init, ia], x[init, ib], c=val[init], cmap="viridis", s=45, edgecolors="k", linewidths=0.5
    )
    for n, (a, b) in enumerate(zip(x[init, ia], x[init, ib], strict=True), start=1):
        ax.annotate(str(n), (a, b), textcoords="offset points", xytext=(4, 4), fontsize=7)
    b = cfg.bounds
    ax.set_xlim(b[ia]), ax.set_ylim(b[ib])
    ax.set_xlabel(cfg.names[ia]), ax.set_ylabel(cfg.names[ib])
    ax.set_title(f"Initial design: {int(init.sum())}-point optimal Latin hypercube")
    fig.colorbar(sc, ax=ax, label="objective")
    p = out / "initial_design.png"
    fig.tight_layout(), fig.savefig(p, dpi=DPI), plt.close(fig)
    return p


def history(cfg, rows, out: Path) -> Path:
    _, val, phase, _ = _rows_arrays(cfg, rows)
    n = np.arange(1, len(rows) + 1)
    ok = np.isfinite(val)
    best = np.fmax.accumulate(np.where(ok, val, -np.inf))
    fig, ax = plt.subplots(figsize=(6.5, 4))
    ax.plot(n[ok], val[ok], "o", ms=4, color="0.55", label="evaluation")
    fin = np.isfinite(best)
    ax.step(n[fin], best[fin], where="post", color="C3", lw=2, label="best so far")
    if (~ok).any():
        lo = np.nanmin(val) if ok.any() else 0.0
        ax.plot(n[~ok], np.full((~ok).sum(), lo), "x", color="k", label="failed")
    n0 = int((phase == "initial").sum())
    ax.axvline(n0 + 0.5, color="C0", ls="--", lw=1)
    # phase labels just above the frame, where no point can hide under them
    for x, label, ha in ((n0 + 0.7, "hedged BO", "left"), (n0 + 0.3, "initial design", "right")):
        ax.text(x, 1.01, label, transform=ax.get_xaxis_transform(), color="C0", ha=ha, va="bottom")
    if cfg.objective.kind in ("cosine", "branin", "hartmann3", "hartmann6"):
        from .objectives import ANALYTIC

        ax.axhline(
            ANALYTIC[cfg.objective.kind].optimum, color="k", lw=0.8, ls=":", label="global maximum"
        )
    ax.set_xlabel("evaluation"), ax.set_ylabel("objective")
    ax.set_title("Optimisation history", pad=16)
    ax.legend(loc="best", fontsize=8)
    p = out / "history.png"
    fig.tight_layout(), fig.savefig(p, dpi=DPI), plt.close(fig)
    return p


def _snapshot_sizes(cfg, rows) -> list[tuple[int, int, int]]:
    """(iteration s, rows told by the end of s, successful observations among them)
    for every configured snapshot that the run has reached."""
    _, val, phase, it = _rows_arrays(cfg, rows)
    ok = np.isfinite(val)
    out = []
    for s in cfg.plots.snapshots:
        where = (
            np.flatnonzero(phase == "initial")
            if s == 0
            else np.flatnonzero((phase == "bo") & (it == s))
        )
        if len(where) == 0 or (s == 0 and len(where) < cfg.design.initial):
            continue
        upto = int(where.max()) + 1
        out.append((s, upto, int(ok[:upto].sum())))
    return out


def surrogate_maps(cfg, rows, out: Path) -> list[Path]:
    """Posterior mean and standard deviation over the box (2-D problems) after the
    initial design and after the configured iterations, points marked."""
    if len(cfg.names) != 2:
        return []
    x, val, phase, it = _rows_arrays(cfg, rows)
    ok = np.isfinite(val)
    xo, yo = x[ok], val[ok]
    ia, ib = _axes_order(cfg)
    b = cfg.bounds
    g = cfg.plots.resolution
    ga, gb = np.linspace(*b[ia], g), np.linspace(*b[ib], g)
    aa, bb = np.meshgrid(ga, gb)
    pts = np.empty((g * g, 2))
    pts[:, ia], pts[:, ib] = aa.ravel(), bb.ravel()
    paths = []
    for s, upto, nobs in _snapshot_sizes(cfg, rows):
        if nobs < 2:
            continue
        gp = fit_history_gp(cfg, xo, yo, nobs)
        mu, sd = gp.predict(pts)
        fig, axs = plt.subplots(1, 2, figsize=(10, 4.2))
        for ax, field, title in ((axs[0], mu, "mean"), (axs[1], sd, "standard deviation")):
            cs = ax.contourf(aa, bb, field.reshape(g, g), 30, cmap="viridis")
            fig.colorbar(cs, ax=ax)
            used = x[:upto]
            init = phase[:upto] == "initial"
            ax.plot(used[init, ia], used[init, ib], "o", mfc="w", mec="k", ms=5, label="initial")
            if (~init).any():
                ax.plot(
                    used[~init, ia],
                    used[~init, ib],
                    "s",
                    mfc="C3",
                    mec="k",
                    ms=5,
                    label="hedged BO",
                )
                for k, (a_, b_) in enumerate(
                    zip(used[~init, ia], used[~init, ib], strict=True), start=1
                ):
                    ax.annotate(
                        str(k),
                        (a_, b_),
                        textcoords="offset points",
                        xytext=(4, 3),
                        fontsize=7,
                        color="w",
                    )
            ax.set_xlabel(cfg.names[ia]), ax.set_ylabel(cfg.names[ib])
            ax.set_title(f"GP {title}")
        axs[0].legend(loc="upper right", fontsize=7)
        label = "after the initial design" if s == 0 else f"after iteration {s}"
        fig.suptitle(f"Surrogate {label} ({nobs} observations)")
        p = out / f"surrogate_it{s:02d}.png"
        fig.tight_layout(), fig.savefig(p, dpi=DPI), plt.close(fig)
        paths.append(p)
    return paths


def contrast_grids(cfg, rows, out: Path) -> Path | None:
    """The final surrogate sampled on uniform n x n grids (the cost of a grid search of
    that resolution), beside the points the optimiser actually evaluated."""
    sizes = cfg.plots.contrast_grids
    if len(cfg.names) != 2 or not sizes:
        return None
    x, val, phase, _ = _rows_arrays(cfg, rows)
    ok = np.isfinite(val)
    if ok.sum() < 2:
        return None
    gp = fit_history_gp(cfg, x[ok], val[ok])
    ia, ib = _axes_order(cfg)
    b = cfg.bounds
    fig, axs = plt.subplots(1, len(sizes), figsize=(5 * len(sizes), 4.3), squeeze=False)
    vmin, vmax = np.nanmin(val), np.nanmax(val)
    for ax, n in zip(axs[0], sizes, strict=True):
        ga, gb = np.linspace(*b[ia], n), np.linspace(*b[ib], n)
        aa, bb = np.meshgrid(ga, gb)
        pts = np.empty((n * n, 2))
        pts[:, ia], pts[:, ib] = aa.ravel(), bb.ravel()
        mu, _ = gp.predict(pts)
        pc = ax.pcolormesh(
            aa, bb, mu.reshape(n, n), shading="nearest", cmap="viridis", vmin=vmin, vmax=vmax
        )
        ax.plot(aa.ravel(), bb.ravel(), ".", color="w", ms=2)
        ax.plot(x[ok, ia], x[ok, ib], "o", mfc="none", mec="r", ms=5)
        k = int(np.argmax(mu))
        ax.plot(pts[k, ia], pts[k, ib], "*", color="w", mec="k", ms=12)
        ax.set_title(
            f"{n} x {n} grid: {n * n} evaluations\n(best grid value {mu[k]:.4g}; "
            f"optimiser: {len(rows)} evaluations, best {np.nanmax(val):.4g})",
            fontsize=9,
        )
        ax.set_xlabel(cfg.names[ia]), ax.set_ylabel(cfg.names[ib])
        fig.colorbar(pc, ax=ax)
    fig.suptitle("Final surrogate on uniform grids (white dots) vs the evaluated points (red)")
    path = out / "contrast_grids.png"
    fig.tight_layout(), fig.savefig(path, dpi=DPI), plt.close(fig)
    return path


def member_probabilities(cfg, rows, out: Path) -> Path | None:
    bo = [r for r in rows if r["phase"] == "bo"]
    if not bo:
        return None
    members = [c[2:] for c in rows[0] if c.startswith("p_")]
    it = np.array([int(r["iteration"]) for r in bo])
    p = np.array([[float(r[f"p_{m}"]) if r[f"p_{m}"] else np.nan for m in members] for r in bo])
    fig, ax = plt.subplots(figsize=(7, 4))
    bottom = np.zeros(len(bo))
    colors = plt.cm.tab10(np.arange(len(members)) % 10)
    for j, m in enumerate(members):
        ax.bar(it, p[:, j], bottom=bottom, color=colors[j], label=m, width=0.8)
        bottom += np.nan_to_num(p[:, j])
    for k, r in enumerate(bo):
        if r["member"]:
            j = members.index(r["member"])
            ax.plot(it[k], bottom[k] + 0.04, "v", color=colors[j], mec="k", ms=7)
    ax.set_xlabel("iteration"), ax.set_ylabel("probability")
    ax.set_ylim(0, 1.12)
    ax.set_title("Hedge: member probabilities (triangle: member drawn)")
    ax.legend(ncol=5, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15))
    path = out / "member_probabilities.png"
    fig.tight_layout(), fig.savefig(path, dpi=DPI), plt.close(fig)
    return path


def plot_run(path: Path) -> list[Path]:
    """Draw every figure of the run in ``path``; returns the files written."""
    cfg, rows, state = load_run(path)
    out = Path(path) / "figures"
    out.mkdir(exist_ok=True)
    if not rows:
        return []
    if cfg.fidelity.on:
        from .mf_plots import plot_mf_run

        return plot_mf_run(cfg, rows, state, out)
    paths = [initial_design(cfg, rows, out), history(cfg, rows, out)]
    paths += surrogate_maps(cfg, rows, out)
    for extra in (contrast_grids(cfg, rows, out), member_probabilities(cfg, rows, out)):
        if extra:
            paths.append(extra)
    return paths


def is_evaluation_dir(path: Path) -> bool:
    """A `spanbo evaluate --out` directory (forces.csv and run.json, no history)."""
    path = Path(path)
    return (path / "forces.csv").exists() and (path / "run.json").exists()


def force_histories(dirs: list[Path], out: Path) -> Path:
    """C_D, C_L and C_S against t of one or several `spanbo evaluate` runs, the
    averaging window of each shaded, the legend giving the case and its PF."""
    import json

    fig, axes = plt.subplots(3, 1, figsize=(7.5, 7.5), sharex=True)
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for i, d in enumerate(dirs):
        d = Path(d)
        meta = json.loads((d / "run.json").read_text())
        f = np.loadtxt(d / "forces.csv", delimiter=",", skiprows=1, ndmin=2)
        case, res, summ = meta["case"], meta["result"], meta.get("summary", {})
        pf = res.get("pf")
        label = (
            f"{case['resolution']} (h = {meta.get('setup', {}).get('h', '?')}), "
            f"A = {case['A']:g}, k = {case['k']:g}: PF = "
            + ("undefined" if pf is None else f"{pf:.4f}")
        )
        color = f"C{i}"
        # the impulsive start's spike is left off the scale
        late = f[:, 0] >= min(1.0, 0.5 * f[-1, 0])
        if late.any():
            lo = np.minimum(lo, f[late, 1:4].min(axis=0))
            hi = np.maximum(hi, f[late, 1:4].max(axis=0))
        for ax, col in zip(axes, (1, 2, 3), strict=True):
            ax.plot(f[:, 0], f[:, col], color=color, lw=0.9, label=label if col == 1 else None)
            if "t0" in summ and "t1" in summ:
                ax.axvspan(summ["t0"], summ["t1"], color=color, alpha=0.06)
    for j, (ax, name) in enumerate(zip(axes, ("$C_D$", "$C_L$", "$C_S$"), strict=True)):
        if np.isfinite(lo[j]):
            # at least 0.05 tall, so that round-off (C_S of a symmetric case) shows flat
            mid, half = 0.5 * (lo[j] + hi[j]), 0.6 * max(hi[j] - lo[j], 0.05)
            ax.set_ylim(mid - half, mid + half)
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t (chords / U)")
    axes[0].legend(fontsize=7, loc="best")
    axes[0].set_title("force coefficients (shaded: the averaging window)", fontsize=9)
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=DPI)
    plt.close(fig)
    return out
