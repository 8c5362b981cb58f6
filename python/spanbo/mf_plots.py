"""Figures of a multi-fidelity run (DIR/figures), drawn from its directory alone:

levels.png      every level's posterior mean over the box (1-D: mean +/- 2 sd),
                that level's evaluated points marked
top_level.png   the top level's posterior mean and standard deviation, the
                recommended point and the predicted optimum marked
cost.png        the cost spent per level (top-level evaluations at the run's measured
                costs, and wall time), and the best top-level value against the
                cumulative cost
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .mf_report import optimizer_of
from .plots import DPI, axes_order, pyplot


def _grid(cfg, g: int):
    ia, ib = axes_order(cfg)
    b = cfg.bounds
    aa, bb = np.meshgrid(np.linspace(*b[ia], g), np.linspace(*b[ib], g))
    pts = np.empty((g * g, 2))
    pts[:, ia], pts[:, ib] = aa.ravel(), bb.ravel()
    return ia, ib, aa, bb, pts


def _points(opt, level: int) -> np.ndarray:
    x = [o.x for o in opt.s.observations if o.level == level]
    return np.array(x, dtype=float).reshape(len(x), opt.dim)


def levels_figure(cfg, opt, mf, out: Path) -> Path | None:
    plt = pyplot()
    levels = cfg.fidelity.levels
    n = len(levels)
    if opt.dim == 1:
        b = cfg.bounds[0]
        xs = np.linspace(b[0], b[1], 400)[:, None]
        fig, ax = plt.subplots(figsize=(7, 4.5))
        for lev in range(n):
            mu, sd = mf.predict(xs, lev)
            ax.plot(xs[:, 0], mu, color=f"C{lev}", label=f"{levels[lev]}: mean")
            ax.fill_between(xs[:, 0], mu - 2 * sd, mu + 2 * sd, color=f"C{lev}", alpha=0.15)
            x, y = opt.data(lev)
            ax.plot(x[:, 0], y, "o", color=f"C{lev}", mec="k", ms=5)
        ax.set_xlabel(cfg.names[0]), ax.set_ylabel("objective")
        ax.legend(fontsize=8)
        ax.set_title("Posterior of every level (band: +/- 2 sd), evaluated points")
    elif opt.dim == 2:
        ia, ib, aa, bb, pts = _grid(cfg, cfg.plots.resolution)
        fig, axs = plt.subplots(1, n, figsize=(4.8 * n, 4.2), squeeze=False)
        for lev, ax in enumerate(axs[0]):
            mu, _ = mf.predict(pts, lev)
            cs = ax.contourf(aa, bb, mu.reshape(aa.shape), 30, cmap="viridis")
            fig.colorbar(cs, ax=ax)
            x = _points(opt, lev)
            ax.plot(x[:, ia], x[:, ib], "o", mfc="w", mec="k", ms=4)
            ax.set_xlabel(cfg.names[ia]), ax.set_ylabel(cfg.names[ib])
            ax.set_title(f"{levels[lev]}: posterior mean ({len(x)} evaluations)", fontsize=9)
        fig.suptitle("Response surface of every level")
    else:
        return None
    p = out / "levels.png"
    fig.tight_layout(), fig.savefig(p, dpi=DPI), plt.close(fig)
    return p


def top_level_figure(cfg, opt, mf, out: Path) -> Path | None:
    plt = pyplot()
    if opt.dim != 2:
        return None
    levels = cfg.fidelity.levels
    ia, ib, aa, bb, pts = _grid(cfg, cfg.plots.resolution)
    mu, sd = mf.predict(pts, opt.top)
    bx, _ = opt.recommend()
    px, pm, ps = opt.predicted_optimum()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, field, title in ((axs[0], mu, "mean"), (axs[1], sd, "standard deviation")):
        cs = ax.contourf(aa, bb, field.reshape(aa.shape), 30, cmap="viridis")
        fig.colorbar(cs, ax=ax)
        for lev in range(opt.levels):
            x = _points(opt, lev)
            mark = "s" if lev == opt.top else "o"
            ax.plot(x[:, ia], x[:, ib], mark, mfc="none", mec=f"C{lev}", ms=4, label=levels[lev])
        if bx is not None:
            ax.plot(bx[ia], bx[ib], "*", color="w", mec="k", ms=13, label="recommended")
        ax.plot(px[ia], px[ib], "P", color="C3", mec="k", ms=9, label="predicted optimum")
        ax.set_xlabel(cfg.names[ia]), ax.set_ylabel(cfg.names[ib])
        ax.set_title(f"{levels[-1]} posterior {title}", fontsize=9)
    axs[0].legend(fontsize=7, loc="upper right")
    fig.suptitle(f"Top level: predicted optimum {pm:.5g} +/- {ps:.2g}")
    p = out / "top_level.png"
    fig.tight_layout(), fig.savefig(p, dpi=DPI), plt.close(fig)
    return p


def cost_figure(cfg, opt, walls, rows, out: Path) -> Path:
    plt = pyplot()
    levels = cfg.fidelity.levels
    counts = opt.counts()
    cost = [n * c for n, c in zip(counts, opt.costs, strict=True)]
    secs = [
        sum(walls.get(o.id, 0.0) for o in opt.s.observations if o.level == i)
        for i in range(opt.levels)
    ]
    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    bars = axs[0].bar(levels, cost, color=[f"C{i}" for i in range(opt.levels)])
    for b_, n, s in zip(bars, counts, secs, strict=True):
        axs[0].annotate(
            f"{n} evaluations\n{s:.0f} s",
            (b_.get_x() + b_.get_width() / 2, b_.get_height()),
            ha="center",
            va="bottom",
            fontsize=8,
        )
    axs[0].set_ylabel(f"cost ({levels[-1]} evaluations)")
    axs[0].set_title(
        f"Cost per level: {sum(cost):.3g} of {opt.budget:g} ({cfg.fidelity.cost} costs)",
        fontsize=9,
    )
    axs[0].set_ylim(0, max(cost) * 1.25 if max(cost) > 0 else 1)
    # the best top-level value against the cumulative cost, in the order of the history
    index = {lev: i for i, lev in enumerate(levels)}
    cum, best, b = [], [], -np.inf
    total = 0.0
    for r in rows:
        lev = index[r["fidelity"]]
        total += opt.costs[lev]
        if lev == opt.top and r["status"] == "ok":
            b = max(b, float(r["objective"]))
        cum.append(total)
        best.append(b)
        axs[1].plot(
            total, float(r["objective"]) if r["objective"] else np.nan, "o", color=f"C{lev}", ms=3
        )
    best = np.array(best)
    fin = np.isfinite(best)
    axs[1].step(
        np.array(cum)[fin],
        best[fin],
        where="post",
        color="k",
        lw=1.5,
        label=f"best {levels[-1]} value",
    )
    for i, lev in enumerate(levels):
        axs[1].plot([], [], "o", color=f"C{i}", label=lev)
    axs[1].set_xlabel(f"cumulative cost ({levels[-1]} evaluations)")
    axs[1].set_ylabel("objective")
    axs[1].legend(fontsize=8)
    axs[1].set_title("History against cost", fontsize=9)
    p = out / "cost.png"
    fig.tight_layout(), fig.savefig(p, dpi=DPI), plt.close(fig)
    return p


def plot_mf_run(cfg, rows, state, run: Path, out: Path) -> list[Path]:
    """The figures of the multi-fidelity run in ``run`` into ``out``."""
    opt, walls = optimizer_of(cfg, state, rows, run)
    paths = [cost_figure(cfg, opt, walls, rows, out)]
    try:
        mf = opt.model()
    except RuntimeError:  # a level without a successful evaluation yet
        return paths
    for p in (levels_figure(cfg, opt, mf, out), top_level_figure(cfg, opt, mf, out)):
        if p is not None:
            paths.append(p)
    return paths
