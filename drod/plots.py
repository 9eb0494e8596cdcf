"""Every figure drod draws (matplotlib, Agg canvas; no pyplot global state).

Each function takes result objects (drod.reference's Branch / Solution, a ramp's records and
jumps), returns the matplotlib Figure and writes it to ``path`` when given. Physics modules never
import this one.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

__all__ = ["bifurcation_figure", "shapes_figure", "hamiltonian_figure", "pick_solutions", "plot_ramp"]


def _finish(fig: Figure, path) -> Figure:
    FigureCanvasAgg(fig)
    fig.tight_layout()
    if path is not None:
        fig.savefig(Path(path), dpi=130)
    return fig


def _draw_branch(ax, branch, *, annotate: bool, quantity: str = "clamp_curvature") -> None:
    a, c, st = branch.alpha, getattr(branch, quantity), branch.stable
    # split into runs of equal stability; the fold point joins consecutive runs
    fold_at = {f.index: f for f in branch.folds}
    drawn = {True: False, False: False}

    def flush(sa, sc, stable):
        ax.plot(sa, sc, "-" if stable else "--", color="C0" if stable else "C3", lw=1.6,
                label=None if drawn[stable] else ("stable" if stable else "unstable"))
        drawn[stable] = True

    seg_a, seg_c, seg_s = [a[0]], [c[0]], st[0]
    for k in range(1, a.size):
        if st[k] != seg_s:
            f = fold_at.get(k - 1)
            ja, jc = (f.alpha, getattr(f, quantity)) if f is not None else (a[k - 1], c[k - 1])
            seg_a.append(ja)
            seg_c.append(jc)
            flush(seg_a, seg_c, seg_s)
            seg_a, seg_c, seg_s = [ja], [jc], st[k]
        seg_a.append(a[k])
        seg_c.append(c[k])
    flush(seg_a, seg_c, seg_s)
    for f in branch.folds:
        ax.plot(f.alpha, getattr(f, quantity), "v" if f.kind == "upper" else "^", color="k", ms=6)
        if annotate:
            ax.annotate(f"{f.alpha:.1f}", (f.alpha, getattr(f, quantity)), textcoords="offset points",
                        xytext=(5, 2) if f.kind == "upper" else (-34, 2), fontsize=7)


def bifurcation_figure(branch, path=None) -> Figure:
    """Clamp curvature theta'(0) vs alpha (top; an inset zooms on the first fold pair, the loops
    are thin at full scale) and tip angle theta(1) vs alpha (bottom): stable solid, unstable
    dashed, folds marked."""
    fig = Figure(figsize=(8.0, 9.0))
    ax, ax2 = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    # the tip angle separates coexisting solutions far better than theta'(0), whose boundary
    # layer at the clamp barely feels the tip at large alpha
    _draw_branch(ax2, branch, annotate=True, quantity="tip_angle")
    ax2.set_xlabel(r"$\alpha = \rho g L^3 / K$")
    ax2.set_ylabel(r"tip angle $\theta(1)$ (unwrapped)")
    ax2.grid(alpha=0.3)
    _draw_branch(ax, branch, annotate=True)
    ax.plot([], [], "v", color="k", label="upper fold (alpha max)")
    ax.plot([], [], "^", color="k", label="lower fold (alpha min)")
    ax.set_xlabel(r"$\alpha = \rho g L^3 / K$")
    ax.set_ylabel(r"clamp curvature $\theta'(0)$")
    ax.set_title(f"n = {branch.n:g}: branch from the rest shape, {len(branch.folds)} folds")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    if len(branch.folds) >= 2:
        f0, f1 = branch.folds[0], branch.folds[1]
        da = max(abs(f0.alpha - f1.alpha), 1e-6 * f0.alpha)
        dc = max(abs(f0.clamp_curvature - f1.clamp_curvature), 1e-9)
        ins = ax.inset_axes([0.06, 0.08, 0.38, 0.38])
        _draw_branch(ins, branch, annotate=False)
        ins.set_xlim(min(f0.alpha, f1.alpha) - 0.6 * da, max(f0.alpha, f1.alpha) + 0.6 * da)
        ins.set_ylim(min(f0.clamp_curvature, f1.clamp_curvature) - 0.6 * dc,
                     max(f0.clamp_curvature, f1.clamp_curvature) + 0.6 * dc)
        ins.set_title("first fold pair", fontsize=7)
        ins.tick_params(labelsize=6)
        ins.grid(alpha=0.3)
    return _finish(fig, path)


def pick_solutions(branch, count: int = 6) -> list:
    """``count`` branch points evenly spread in branch order (first and last included)."""
    ks = np.unique(np.linspace(0, len(branch) - 1, count).round().astype(int))
    return [branch.solution(int(k)) for k in ks]


def shapes_figure(solutions: Sequence, path=None) -> Figure:
    """Configurations (x(s), y(s)) of the given solutions; solid if stable, dashed if not."""
    fig = Figure(figsize=(7.0, 6.0))
    ax = fig.add_subplot()
    s = np.linspace(0.0, 1.0, 600)
    for i, sol in enumerate(solutions):
        ax.plot(sol.x(s), sol.y(s), "-" if sol.stable else "--", color=f"C{i % 10}", lw=1.4,
                label=rf"$\alpha$ = {sol.alpha:.1f}" + ("" if sol.stable else " (unstable)"))
    ax.plot([0], [0], "ks", ms=6)
    ax.set_aspect("equal")
    ax.set_xlabel("x / L")
    ax.set_ylabel("y / L")
    n = solutions[0].n if solutions else float("nan")
    ax.set_title(f"n = {n:g}: equilibrium shapes along the branch (clamp at origin)")
    ax.legend(fontsize=7, loc="best")
    ax.grid(alpha=0.3)
    return _finish(fig, path)


def hamiltonian_figure(solutions: Sequence, path=None) -> Figure:
    """(H(s) - mean H) / scale for the given solutions, scale = sum of the magnitudes of H's terms
    (alpha max|(1-s) sin theta| + max theta'^2/2 + alpha max|y|): the relative flatness."""
    fig = Figure(figsize=(7.5, 4.5))
    ax = fig.add_subplot()
    s = np.linspace(0.0, 1.0, 400)
    worst = 0.0
    for i, sol in enumerate(solutions):
        sn = sol.s_nodes
        scale = (sol.alpha * np.max(np.abs((1 - sn) * np.sin(sol.theta(sn))))
                 + np.max(sol.curvature(sn) ** 2) / 2 + sol.alpha * np.max(np.abs(sol.y(sn))))
        h = sol.hamiltonian(s)
        rel = (h - h.mean()) / scale
        worst = max(worst, float(np.max(np.abs(rel))))
        ax.plot(s, rel, color=f"C{i % 10}", lw=1.0, label=rf"$\alpha$ = {sol.alpha:.1f}")
    ax.set_xlabel("s")
    ax.set_ylabel(r"$(H(s) - \overline{H}) / |H|_{terms}$")
    ax.set_title(f"Hamiltonian along s: relative deviation <= {worst:.1e}")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(0, 0))
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _finish(fig, path)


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


def plot_ramp(path, records, jumps, *, branch=None, title: str = "") -> Figure:
    """Tip angle and clamp curvature against alpha: the reference branch (stable solid, unstable
    dashed, folds circled), the DER equilibria of the up and down ramps, and each jump as an arrow
    from the last state before it to its landing state. ``records`` are equilibria.csv rows (dicts
    of strings or numbers); ``jumps`` are jumps.json objects."""
    fig = Figure(figsize=(12, 4.8), dpi=110)
    axes = [fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)]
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
    return _finish(fig, path)


# --------------------------------------------------------------------------------------------
# drod fit: the fitted filament (fit.png), curvature against arclength (curvature.png) and the
# misfit profile in alpha per stable piece (profile.png). Each takes a drod.fit FitResult.
# (Kept out of __all__ above so this section merges as one appended block.)
# --------------------------------------------------------------------------------------------


def fit_figure(result, path=None, *, image=None) -> Figure:
    """The photo (``image`` (H, W[, 3]) array, or a blank canvas for a CSV) with the extracted
    centreline (used points, rejected points) and the fitted model placed over it."""
    pts = result.centreline.points
    s = np.linspace(0.0, 1.0, 1500)
    sol = result.solution
    model = result.placement.to_image(np.stack([sol.x(s), sol.y(s)], axis=-1))
    allp = np.vstack([pts, model])
    if image is not None:
        h, w = image.shape[:2]
    else:
        w, h = allp[:, 0].max() + 20, allp[:, 1].max() + 20
    aspect = h / max(w, 1)
    fig = Figure(figsize=(7.0, min(max(7.0 * aspect, 4.0), 11.0) + 0.6))
    ax = fig.add_subplot()
    if image is not None:
        ax.imshow(image, cmap="gray" if image.ndim == 2 else None, interpolation="nearest")
    used = result.used
    ax.plot(pts[used, 0], pts[used, 1], ".", color="tab:orange", ms=1.5, label="centreline (used)")
    if np.any(~used):
        ax.plot(pts[~used, 0], pts[~used, 1], "x", color="tab:red", ms=3, label="rejected")
    ax.plot(model[:, 0], model[:, 1], "-", color="tab:cyan", lw=0.8, label="fitted model")
    cx, cy = result.placement.clamp_px
    ax.plot([cx], [cy], "s", mfc="none", mec="k", ms=4, label="clamp (fitted)")
    if image is None:
        ax.set_xlim(min(allp[:, 0].min() - 20, 0), w)
        ax.set_ylim(h, min(allp[:, 1].min() - 20, 0))
        ax.grid(alpha=0.3)
    ax.set_aspect("equal")
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    lo, hi = result.alpha_interval
    ax.set_title(f"n = {result.n:g}: alpha = {result.alpha:.4g} [{lo:.4g}, {hi:.4g}], stable piece "
                 f"{result.piece}, rms {result.rms_px:.2g} px", fontsize=9)
    ax.legend(fontsize=7, loc="best", markerscale=2)
    return _finish(fig, path)


def curvature_figure(result, path=None) -> Figure:
    """Curvature against arclength (units of 1/L against s in units of L): the data (cubic
    Savitzky-Golay over 4 % of L along each stretch of used points) against the model's
    theta'(s). Independent of placement and scale except through the arclength."""
    fig = Figure(figsize=(8.0, 4.5))
    ax = fig.add_subplot()
    s = np.linspace(0.0, 1.0, 800)
    first = True
    for ss, kap in result.data_curvature():
        ax.plot(ss, kap, ".", color="tab:orange", ms=1.5, label="data" if first else None)
        first = False
    ax.plot(s, result.solution.curvature(s), "-", color="tab:blue", lw=1.2,
            label=rf"model, $\alpha$ = {result.alpha:.4g}")
    ax.axhline(-2 * np.pi * result.n, color="0.5", lw=0.8, ls=":", label=r"rest curvature $-2\pi n$")
    ax.set_xlabel("s / L")
    ax.set_ylabel(r"curvature $\theta'(s)$ (1/L)")
    ax.set_title(f"n = {result.n:g}, stable piece {result.piece}: curvature against arclength")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _finish(fig, path)


def profile_figure(result, path=None) -> Figure:
    """RMS misfit (px) of the best placement against alpha, one curve per stable piece (left:
    every piece, coarse grid; right: the fitted piece at the points the interval search
    evaluated, every inlier), with the 95 % interval and its threshold marked."""
    fig = Figure(figsize=(11.0, 4.5))
    ax, az = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    lo, hi = result.alpha_interval
    for k in sorted(result.profile):
        a, rms = result.profile[k]
        style = "-" if k == result.piece else "--"
        ax.semilogy(a, rms, style, marker=".", ms=3, color=f"C{k % 10}", label=f"piece {k}")
    a, rms = result.interval_profile
    az.plot(a, rms, "-", marker=".", ms=4, color=f"C{result.piece % 10}", label=f"piece {result.piece}")
    for axx in (ax, az):
        axx.axvspan(lo, hi, color="tab:green", alpha=0.25, label="95 % interval")
        axx.axvline(result.alpha, color="k", lw=0.8)
        axx.set_xlabel(r"$\alpha$")
        axx.grid(alpha=0.3)
    az.axhline(result.profile_threshold_rms_px, color="tab:green", ls=":", lw=1.0, label="interval threshold")
    ax.set_ylabel("RMS misfit (px), placement refitted")
    ax.set_title(f"n = {result.n:g}: misfit against alpha per stable piece", fontsize=9)
    az.set_title(f"fitted piece {result.piece}: alpha = {result.alpha:.5g} [{lo:.5g}, {hi:.5g}]", fontsize=9)
    ax.legend(fontsize=7)
    az.legend(fontsize=7)
    return _finish(fig, path)
