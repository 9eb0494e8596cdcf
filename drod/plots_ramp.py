"""Figure of a load ramp: the DER equilibria over the reference bifurcation diagram."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["plot_ramp"]

# (record / branch field, axis label): the tip angle shows a snap best (a loop unwinds: theta(1)
# changes by ~3 rad), the clamp curvature is the measure the folds are tabulated in.
_PANELS = (("tip_angle", r"tip angle $\theta(1)$ (rad)"), ("clamp_curvature", r"clamp curvature $\theta'(0)$"))


def _branch_lines(ax, branch, key):
    a = np.asarray(branch.alpha, float)
    y = np.asarray(getattr(branch, key), float)
    st = np.asarray(branch.stable, bool)
    # each run of equal stability, sharing its first point with the previous run (no gaps)
    edges = np.flatnonzero(np.diff(st.astype(int))) + 1
    for s0, e0 in zip(np.concatenate(([0], edges)), np.concatenate((edges, [len(a)]))):
        sl = slice(max(s0 - 1, 0), e0)
        ax.plot(a[sl], y[sl], "-" if st[s0] else "--", color="0.35", lw=1.2)
    ax.plot([], [], "-", color="0.35", label="reference, stable")
    ax.plot([], [], "--", color="0.35", label="reference, unstable")
    if branch.folds:
        ax.plot([f.alpha for f in branch.folds], [getattr(f, key) for f in branch.folds], "o",
                mfc="none", mec="k", ms=7, ls="none", label="reference folds")


def plot_ramp(path, records, jumps, *, branch=None, title: str = "") -> None:
    """Tip angle and clamp curvature against alpha: the reference branch (stable solid, unstable
    dashed, folds circled), the DER equilibria of the up and down ramps, and each jump as an arrow
    from the last state before it to its landing state. ``records`` are equilibria.csv rows (dicts
    of strings or numbers); ``jumps`` are jumps.json objects."""
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8), dpi=110)
    for ax, (key, label) in zip(axes, _PANELS):
        if branch is not None:
            _branch_lines(ax, branch, key)
        for direction, color, marker in (("up", "tab:blue", "^"), ("down", "tab:orange", "v")):
            rows = [r for r in records if r["direction"] == direction]
            if rows:
                ax.plot([float(r["alpha"]) for r in rows], [float(r[key]) for r in rows], marker,
                        color=color, ms=3, ls="none", label=f"DER, ramp {direction}")
        for j in jumps:
            b, e = j["before"], j["after"]
            ax.annotate("", xy=(e["alpha"], e[key]), xytext=(b["alpha"], b[key]),
                        arrowprops=dict(arrowstyle="->", color="tab:red", lw=1.6))
        if jumps:
            ax.plot([], [], color="tab:red", label="jump (DER)")
        ax.set_xlabel(r"$\alpha = \rho g L^3 / K$")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
