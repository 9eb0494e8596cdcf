"""Every figure drod draws (matplotlib, Agg canvas; no pyplot global state).

Each function takes result objects (drod.reference's Branch / Solution, a ramp's records and
jumps), returns the matplotlib Figure and writes it to ``path`` when given. Physics modules never
import this one.

Sections: shared helpers; the reference branch (bifurcation, shapes, Hamiltonian); the load ramp.
Further analyses append their own section at the end.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from drod.blas import blas_threads

__all__ = ["bifurcation_figure", "shapes_figure", "hamiltonian_figure", "pick_solutions", "pick_shapes",
           "smooth_branch", "plot_ramp", "foldmap_figure", "fit_figure", "curvature_figure", "profile_figure",
           "out_of_plane_map_figure", "out_of_plane_branch_figure", "plot_ramp3d", "series_figure", "extraction_figure"]

# ---------------------------------------------------------------------------------------------
# shared helpers

# Figures are read in the README at ~800 px wide and in a paper at one or two columns: a width of
# 8-9 in at this resolution and fonts of 9-11 pt stay legible at both.
DPI = 130
# zlib level 3, not PIL's 6: a photo figure (fit.png, extraction.png) encodes in 0.25 s against
# 0.43 s for an 11 % larger file (measured on a 1172 x 1563 photo at this DPI)
_PNG = {"pil_kwargs": {"compress_level": 3}}
_ALPHA_LABEL = r"load $\alpha = \rho g L^3 / K$"
_TIP_LABEL = r"tip angle $\theta(1)$ (rad)"
_CLAMP_LABEL = r"clamp curvature $\theta'(0)$ ($1/L$)"
_STABLE, _UNSTABLE = "C0", "C3"
_OOP_STABLE, _OOP_UNSTABLE = "tab:green", "tab:red"  # out-of-plane stability (issue 22)
_UP, _DOWN, _JUMP = "tab:blue", "tab:orange", "tab:purple"


def _finish(fig: Figure, path, *, tight: bool = True) -> Figure:
    FigureCanvasAgg(fig)
    if tight:
        fig.tight_layout()
    if path is not None:
        path = Path(path)
        fig.savefig(path, dpi=DPI, **(_PNG if path.suffix.lower() == ".png" else {}))
    return fig


def _clamp(ax, *, size: float = 0.04) -> None:
    """The clamp at the origin: a wall at x = 0 with hatching behind it (rod leaves along +x)."""
    ax.plot([0, 0], [-size, size], color="k", lw=1.5, zorder=5)
    for y in np.linspace(-size, size * 0.6, 5):
        ax.plot([0, -0.4 * size], [y, y + 0.4 * size], color="k", lw=0.8, zorder=5)


# ---------------------------------------------------------------------------------------------
# the reference branch


def smooth_branch(branch, quantity: str = "clamp_curvature", *, per_segment: int = 12):
    """The branch as a smooth curve (alpha, q) for ``quantity`` "clamp_curvature" or "tip_angle":
    cubic Hermite interpolation between consecutive branch points (the located folds inserted),
    with the exact tangent of the branch at each point (the null vector of [dF/dtheta, dF/dalpha]
    of the collocation problem), in the branch's own arclength. Returns a list of runs
    ``(stable, alpha (K,), q (K,))`` in branch order; consecutive runs meet at the folds.
    Polylines through the branch points show kinks where the points are sparse (at the folds the
    curve turns within a few points); this curve is exact to O(h^4) in the point spacing h."""
    if quantity not in ("clamp_curvature", "tip_angle"):
        raise ValueError(f"quantity must be 'clamp_curvature' or 'tip_angle', got {quantity!r}")
    prob = branch.problem()
    g = branch.grid
    # q is linear in theta: clamp curvature = D[0] . theta, tip angle = theta[M]
    w = g.D[0] if quantity == "clamp_curvature" else np.eye(g.m + 1)[-1]
    branch_nodes = branch.nodes()
    nodes = [(nd.alpha, nd.theta, nd.stable) for nd in branch_nodes]  # stable None at a fold
    if len(nodes) < 2:
        return [(bool(branch.stable[0]), branch.alpha.copy(), np.asarray(getattr(branch, quantity)))] if len(branch) else []
    U = np.array([np.concatenate((th, [a])) for a, th, _ in nodes])  # (K, M+2): theta nodes, alpha
    T = np.empty_like(U)
    rhs = np.zeros(U.shape[1])
    rhs[-1] = 1.0
    # one BLAS thread: threaded LAPACK on these ~100-400 unknowns is up to 25x slower on a
    # loaded machine (measured: 99 s against 4 s for n = 5), as the reference solver found
    with blas_threads(1):
        for i, (a, th, _) in enumerate(nodes):
            sec = U[min(i + 1, len(U) - 1)] - U[max(i - 1, 0)]
            t = branch_nodes[i].tangent  # the continuation's own, stored on the branch
            if t is None:
                # the tangent solves [dF/dtheta, dF/dalpha] t = 0, normalised by sec . t = 1: the
                # bordered matrix is regular on the branch, folds included (pseudo-arclength's own)
                A = np.vstack([np.column_stack([prob.jacobian(th, a), prob.jacobian_p(th, a)]), sec])
                t = np.linalg.solve(A, rhs)
            t = t if sec @ t > 0 else -t  # oriented along the branch
            T[i] = t / np.linalg.norm(t)
    tau = np.linspace(0.0, 1.0, per_segment + 1)[:-1]
    h00, h10, h01, h11 = 2 * tau**3 - 3 * tau**2 + 1, tau**3 - 2 * tau**2 + tau, -2 * tau**3 + 3 * tau**2, tau**3 - tau**2
    proj = lambda u: np.array([u[:-1] @ w, u[-1]])  # noqa: E731  (q, alpha) of a state or tangent
    runs, cur_a, cur_q, cur_st = [], [], [], None
    for i in range(len(nodes) - 1):
        st_i = nodes[i][2] if nodes[i][2] is not None else nodes[i + 1][2]
        st_i = bool(st_i) if st_i is not None else True
        if cur_st is not None and st_i != cur_st:
            runs.append((cur_st, np.array(cur_a), np.array(cur_q)))
            cur_a, cur_q = [cur_a[-1]], [cur_q[-1]]
        cur_st = st_i
        L = float(np.linalg.norm(U[i + 1] - U[i]))
        p0, p1 = proj(U[i]), proj(U[i + 1])
        m0, m1 = L * proj(T[i]), L * proj(T[i + 1])
        seg = np.outer(h00, p0) + np.outer(h10, m0) + np.outer(h01, p1) + np.outer(h11, m1)
        cur_q.extend(seg[:, 0])
        cur_a.extend(seg[:, 1])
    last = proj(U[-1])
    cur_q.append(last[0])
    cur_a.append(last[1])
    runs.append((cur_st, np.array(cur_a), np.array(cur_q)))
    return runs


def _draw_branch(ax, runs, *, labels: bool = True, lw: float = 1.6) -> None:
    drawn = set()
    for stable, a, q in runs:
        lab = None
        if labels and stable not in drawn:
            lab = "stable" if stable else "unstable"
            drawn.add(stable)
        ax.plot(a, q, "-" if stable else "--", color=_STABLE if stable else _UNSTABLE, lw=lw, label=lab)


def _draw_folds(ax, branch, quantity: str, *, annotate: bool, labels: bool = False) -> None:
    for kind, marker, lab in (("upper", "v", r"upper fold (local max of $\alpha$)"),
                              ("lower", "^", r"lower fold (local min of $\alpha$)")):
        fs = [f for f in branch.folds if f.kind == kind]
        if fs:
            ax.plot([f.alpha for f in fs], [getattr(f, quantity) for f in fs], marker, color="k", ms=6, ls="none",
                    label=lab if labels else None, zorder=4)
    if annotate:
        for f in branch.folds:
            ax.annotate(f"{f.alpha:.1f}", (f.alpha, getattr(f, quantity)), textcoords="offset points",
                        xytext=(6, -3) if f.kind == "upper" else (-8, 3), ha="left" if f.kind == "upper" else "right",
                        fontsize=8)


def bifurcation_figure(branch, path=None, *, onsets=None) -> Figure:
    """Tip angle theta(1) vs alpha (top: the coexisting states stand apart, each snap changes it
    by ~3 rad) and clamp curvature theta'(0) vs alpha (bottom, with an inset on the first fold
    pair, whose loop is thin at full scale): stable solid, unstable dashed, folds marked and their
    alpha written. Curves are the branch's smooth interpolant (:func:`smooth_branch`).
    ``onsets``: drod.reference Onset objects (out-of-plane stability lost / regained on a stable
    piece), marked as diamonds with their alpha."""
    fig = Figure(figsize=(8.0, 8.4))
    ax_tip, ax_k = fig.add_subplot(2, 1, 1), fig.add_subplot(2, 1, 2)
    _draw_branch(ax_tip, smooth_branch(branch, "tip_angle"))
    _draw_folds(ax_tip, branch, "tip_angle", annotate=True, labels=True)
    for ax, quantity in ((ax_tip, "tip_angle"), (ax_k, "clamp_curvature")):
        drawn = set()
        for o in (onsets or []):
            if o.solution is None:
                continue
            lab = None
            if quantity == "tip_angle" and o.kind not in drawn:
                lab = "out of plane: stability " + ("lost" if o.kind == "loss" else "regained")
                drawn.add(o.kind)
            ax.plot([o.alpha], [getattr(o.solution, quantity)], "D", ms=6, ls="none", zorder=5,
                    mfc=_OOP_UNSTABLE if o.kind == "loss" else _OOP_STABLE, mec="k", label=lab)
            if quantity == "tip_angle":
                ax.annotate(f"{o.alpha:.2f}", (o.alpha, o.solution.tip_angle), textcoords="offset points",
                            xytext=(5, 5), fontsize=8, color=_OOP_UNSTABLE if o.kind == "loss" else _OOP_STABLE)
    ax_tip.set_ylabel(r"tip angle $\theta(1)$ (rad, unwrapped)")
    ax_tip.set_title(rf"(a) $n = {branch.n:g}$: branch from the rest shape, {len(branch.folds)} folds", loc="left")
    ax_tip.legend(fontsize=8, loc="lower right")
    runs_k = smooth_branch(branch, "clamp_curvature")
    _draw_branch(ax_k, runs_k, labels=False)
    _draw_folds(ax_k, branch, "clamp_curvature", annotate=False)
    ax_k.set_ylabel(_CLAMP_LABEL)
    ax_k.set_title(r"(b) the same branch in clamp curvature", loc="left")
    for ax in (ax_tip, ax_k):
        ax.set_xlabel(_ALPHA_LABEL)
        ax.grid(alpha=0.3)
    if len(branch.folds) >= 2:
        f0, f1 = branch.folds[0], branch.folds[1]
        da = max(abs(f0.alpha - f1.alpha), 1e-6 * f0.alpha)
        dc = max(abs(f0.clamp_curvature - f1.clamp_curvature), 1e-9)
        # the inset sits in the empty upper right of the panel (theta'(0) falls with alpha)
        ins = ax_k.inset_axes([0.58, 0.56, 0.39, 0.39])
        _draw_branch(ins, runs_k, labels=False, lw=1.3)
        _draw_folds(ins, branch, "clamp_curvature", annotate=True)
        ins.set_xlim(min(f0.alpha, f1.alpha) - 0.5 * da, max(f0.alpha, f1.alpha) + 0.5 * da)
        ins.set_ylim(min(f0.clamp_curvature, f1.clamp_curvature) - 0.8 * dc,
                     max(f0.clamp_curvature, f1.clamp_curvature) + 0.8 * dc)
        ins.set_title("first fold pair", fontsize=8)
        ins.tick_params(labelsize=7)
        ins.xaxis.set_major_locator(MaxNLocator(4))
        ins.yaxis.set_major_locator(MaxNLocator(4))
        ins.grid(alpha=0.3)
        ax_k.indicate_inset_zoom(ins, edgecolor="0.4")
    return _finish(fig, path)


def pick_solutions(branch, count: int = 6) -> list:
    """``count`` branch points evenly spread in branch order (first and last included)."""
    ks = np.unique(np.linspace(0, len(branch) - 1, count).round().astype(int))
    return [branch.solution(int(k)) for k in ks]


def pick_shapes(branch, *, count: int = 6) -> list:
    """Up to ``count`` stable equilibria that show the unwinding: the rest shape, then the middle
    point (in branch order) of each stable piece, thinned evenly if there are more pieces."""
    pieces = []
    fold_at = sorted(f.index for f in branch.folds)
    bounds = [0] + [k + 1 for k in fold_at] + [len(branch)]
    for lo, hi in zip(bounds, bounds[1:]):
        ks = [k for k in range(lo, hi) if branch.stable[k]]
        if ks:
            pieces.append(ks[len(ks) // 2])
    picks = [0] + [k for k in pieces if k != 0]
    if len(picks) > count:
        keep = np.unique(np.linspace(0, len(picks) - 1, count).round().astype(int))
        picks = [picks[i] for i in keep]
    return [branch.solution(int(k)) for k in picks]


def shapes_figure(solutions: Sequence, path=None) -> Figure:
    """Configurations (x(s), y(s)) as small multiples, one panel per solution, on common axes with
    equal scales (clamp at the origin, gravity down); an unstable solution is dashed and says so."""
    sols = list(solutions)
    if not sols:
        raise ValueError("shapes_figure needs at least one solution")
    s = np.linspace(0.0, 1.0, 800)
    xy = [(sol.x(s), sol.y(s)) for sol in sols]
    x0 = min(min(x.min() for x, _ in xy), -0.02)
    x1 = max(max(x.max() for x, _ in xy), 0.02)
    y0 = min(min(y.min() for _, y in xy), -0.05)
    y1 = max(max(y.max() for _, y in xy), 0.0)
    pad = 0.06 * max(x1 - x0, y1 - y0)
    x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
    k = len(sols)
    height = 4.8
    # each panel as wide as its data at equal scale, but never so narrow that its ticks collide
    panel_w = max(height * 0.82 * (x1 - x0) / (y1 - y0), 1.15)
    fig = Figure(figsize=(min(max(panel_w * k + 0.9, 5.0), 12.0), height))
    axes = fig.subplots(1, k, sharex=True, sharey=True, squeeze=False)[0]
    for i, (ax, sol, (x, y)) in enumerate(zip(axes, sols, xy)):
        ax.plot(x, y, "-" if sol.stable else "--", color=f"C{i % 10}" if sol.stable else _UNSTABLE, lw=1.5)
        ax.plot(x[-1], y[-1], "o", color=f"C{i % 10}" if sol.stable else _UNSTABLE, ms=3.5)  # the free end
        _clamp(ax, size=0.03 * (y1 - y0))
        ax.set_title(rf"$\alpha = {sol.alpha:.4g}$" + ("" if sol.stable else "\n(unstable)"), fontsize=10)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.xaxis.set_major_locator(MaxNLocator(2, symmetric=False))
        ax.tick_params(labelsize=8)
        ax.grid(alpha=0.3)
        ax.set_xlabel(r"$x / L$", fontsize=9)
    axes[0].set_ylabel(r"$y / L$")
    fig.suptitle(rf"$n = {sols[0].n:g}$: equilibrium shapes along the branch (clamp at the origin; dot: free end)",
                 fontsize=11)
    return _finish(fig, path)


def hamiltonian_figure(solutions: Sequence, path=None) -> Figure:
    """(H(s) - mean H) / H_scale along s for the given solutions, where H = n3 + theta'^2/2 -
    alpha y is the first integral (constant along s for an exact solution) and H_scale = alpha
    max|(1-s) sin theta| + max theta'^2/2 + alpha max|y| is the sum of its three terms'
    magnitudes: the relative flatness, i.e. how far below round-off-of-the-terms H varies."""
    fig = Figure(figsize=(8.0, 4.4))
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
        ax.plot(s, rel, color=f"C{i % 10}", lw=1.0, label=rf"$\alpha = {sol.alpha:.1f}$")
    ax.set_xlabel(r"arclength $s$ (units of $L$)")
    ax.set_ylabel(r"$(H(s) - \overline{H})\;/\;H_{\mathrm{scale}}$")
    ax.set_title(rf"First integral $H = n_3 + \theta'^2/2 - \alpha y$ along the rod: flat to {worst:.1e}",
                 fontsize=11)
    ax.text(0.01, 0.03, r"$H_{\mathrm{scale}} = \alpha\max|(1-s)\sin\theta| + \max\theta'^2/2 + \alpha\max|y|$"
            "\n(the sum of the magnitudes of $H$'s three terms)", transform=ax.transAxes, fontsize=8,
            va="bottom", bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    ax.ticklabel_format(axis="y", style="sci", scilimits=(0, 0))
    ax.legend(fontsize=8, ncol=2, loc="upper left")
    ax.grid(alpha=0.3)
    return _finish(fig, path)


# ---------------------------------------------------------------------------------------------
# the load ramp


def _row_value(row, key) -> float:
    return float(row[key])


def _snap_shapes(jumps, snaps, branch):
    """(before (K, 2), after (K, 2)) node positions for each jump, or None where unknown: from
    ``snaps`` (the ramp's Jump objects, whose records carry ``nodes``) where they have them, else
    the reference's stable solution at the jump's alpha nearest in tip angle to the DER's."""
    out = []
    for i, j in enumerate(jumps):
        pair = None
        if snaps is not None and i < len(snaps):
            b, a = snaps[i].before, snaps[i].after
            if getattr(b, "nodes", None) is not None and getattr(a, "nodes", None) is not None:
                pair = (np.asarray(b.nodes, float), np.asarray(a.nodes, float))
        if pair is None and branch is not None:
            sides = []
            for side in ("before", "after"):
                row = j[side]
                # the reference state of the same shape (Branch.match_state, the one matching rule);
                # the DER's fold is O(h^2) past the reference's: its last state before a jump may
                # have no reference counterpart at its alpha; the nearest reference fold stands in
                m = branch.match_state(float(row["alpha"]), tip_angle=float(row["tip_angle"]))
                if m is not None:
                    sol = m[1]
                elif branch.folds:
                    sol = min((f.solution for f in branch.folds),
                              key=lambda sol: abs(sol.tip_angle - float(row["tip_angle"]))
                              + abs(sol.alpha - float(row["alpha"])) / max(float(row["alpha"]), 1.0))
                else:
                    break
                s = np.linspace(0.0, 1.0, 400)
                sides.append(np.column_stack([sol.x(s), sol.y(s)]))
            if len(sides) == 2:
                pair = (sides[0], sides[1])
        out.append(pair)
    return out


def plot_ramp(path, records, jumps, *, branch=None, title: str = "", snaps=None) -> Figure:
    """A load ramp in two panels: (a) tip angle theta(1) against alpha: the reference branch
    (stable solid, unstable dashed, folds marked), the DER equilibria of the up and down ramps,
    and each jump as an arrow from the last state before it to its landing state; (b) small
    multiples, one per jump, of the shape just before (dashed) and just after (solid) it.
    ``records`` are equilibria.csv rows (dicts of strings or numbers); ``jumps`` are jumps.json
    objects; ``snaps`` (optional) the ramp's Jump objects, whose records carry the DER shapes
    (else the reference's shapes at the same alpha are drawn, matched by tip angle)."""
    jumps = list(jumps)
    n_j = len(jumps)
    # small multiples: one row for up to two jumps, else two (or more) rows of at most four
    cols = n_j if n_j <= 2 else min(4, -(-n_j // 2))
    rows_ = -(-n_j // cols) if cols else 0
    fig = Figure(figsize=(11.0 if n_j else 7.5, 4.8 if rows_ <= 1 else 1.4 + 3.2 * rows_))
    if n_j:
        gs = fig.add_gridspec(max(rows_, 1), 1 + cols, width_ratios=[2.4] + [1.0] * cols, wspace=0.35)
        ax = fig.add_subplot(gs[:, 0])
    else:
        ax = fig.add_subplot()
    if branch is not None:
        _draw_branch(ax, smooth_branch(branch, "tip_angle"), labels=False, lw=1.2)
        ax.plot([], [], "-", color=_STABLE, label="reference, stable")
        ax.plot([], [], "--", color=_UNSTABLE, label="reference, unstable")
        if branch.folds:
            ax.plot([f.alpha for f in branch.folds], [f.tip_angle for f in branch.folds], "o", mfc="none",
                    mec="k", ms=7, ls="none", label="reference folds")
    for direction, color, marker in (("up", _UP, "^"), ("down", _DOWN, "v")):
        rs = [r for r in records if r["direction"] == direction]
        if rs:
            ax.plot([_row_value(r, "alpha") for r in rs], [_row_value(r, "tip_angle") for r in rs], marker,
                    color=color, ms=3, ls="none", label=f"DER, loading {direction}", alpha=0.8)
    for k, j in enumerate(jumps, start=1):
        b, e = j["before"], j["after"]
        ax.annotate("", xy=(e["alpha"], e["tip_angle"]), xytext=(b["alpha"], b["tip_angle"]),
                    arrowprops=dict(arrowstyle="-|>", color=_JUMP, lw=1.6))
        ax.annotate(str(k), (b["alpha"], 0.5 * (b["tip_angle"] + e["tip_angle"])), textcoords="offset points",
                    xytext=(5 if j["direction"] == "up" else -5, 0), ha="left" if j["direction"] == "up" else "right",
                    va="center", fontsize=9, color=_JUMP)
    if jumps:
        ax.plot([], [], color=_JUMP, label="jump (DER), numbered")
    ax.set_xlabel(_ALPHA_LABEL)
    ax.set_ylabel(_TIP_LABEL)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)  # the branch climbs from lower left to upper right
    if n_j:
        shapes = _snap_shapes(jumps, snaps, branch)
        known = [p for p in shapes if p is not None]
        allp = np.concatenate([np.concatenate(p) for p in known]) if known else np.zeros((1, 2))
        x0, x1 = min(allp[:, 0].min(), -0.05), max(allp[:, 0].max(), 0.05)
        y0, y1 = min(allp[:, 1].min(), -0.05), max(allp[:, 1].max(), 0.0)
        pad = 0.08 * max(x1 - x0, y1 - y0)
        first = None
        for k, (j, pair) in enumerate(zip(jumps, shapes)):
            sub = fig.add_subplot(gs[k // cols, 1 + k % cols], sharex=first, sharey=first)
            first = first or sub
            color = _UP if j["direction"] == "up" else _DOWN
            if pair is not None:
                sub.plot(pair[0][:, 0], pair[0][:, 1], "--", color="0.45", lw=1.2, label="just before")
                sub.plot(pair[1][:, 0], pair[1][:, 1], "-", color=color, lw=1.6, label="just after")
            _clamp(sub, size=0.03 * (y1 - y0))
            sub.set_aspect("equal", adjustable="box")
            sub.set_xlim(x0 - pad, x1 + pad)
            sub.set_ylim(y0 - pad, y1 + pad)
            sub.set_title(rf"{k + 1}: {j['direction']}, $\alpha = {j['alpha']:.5g}$", fontsize=9)
            sub.tick_params(labelsize=8)
            sub.xaxis.set_major_locator(MaxNLocator(3))
            sub.grid(alpha=0.3)
            sub.set_xlabel(r"$x / L$", fontsize=8)
            if k % cols == 0:
                sub.set_ylabel(r"$y / L$", fontsize=8)
            if k == 0:
                sub.legend(fontsize=7, loc="lower left")
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.11 if rows_ <= 1 else 0.08, top=0.86 if rows_ <= 1 else 0.9,
                        hspace=0.35)
    # panel titles in one row above the panels, each aligned with its panel's left edge
    FigureCanvasAgg(fig).draw()
    fig.text(ax.get_position().x0, 0.97, "(a) tip angle along the load path" + (f" ({title})" if title else ""),
             fontsize=11, ha="left", va="top")
    if n_j:
        left = min(a.get_position().x0 for a in fig.axes[1:])
        fig.text(left, 0.97, "(b) the shape just before and just after each jump", fontsize=11, ha="left", va="top")
    return _finish(fig, path, tight=False)


# --- fold map (drod folds) --------------------------------------------------------------------

def foldmap_figure(fmap, path=None, *, n_samples: int = 1200, alpha_samples: int = 400, onset_curves=None) -> Figure:
    """The fold map of a :class:`drod.reference.foldmap.FoldMap`. Top: alpha of every fold against
    n (log alpha; upper folds solid, lower folds dashed, cusps starred), the (n, alpha) plane shaded
    by the number of coexisting stable states, integer n dotted. Bottom: the number of folds
    against n (sampled on ``n_samples`` points) with the seed's rule 2(n - 1) at integer n."""
    from matplotlib.colors import BoundaryNorm, ListedColormap

    fig = Figure(figsize=(9.0, 8.5))
    ax = fig.add_subplot(3, 1, (1, 2))
    axc = fig.add_subplot(3, 1, 3, sharex=ax)
    n_lo, n_hi = fmap.n_min, fmap.n_max
    alphas = np.concatenate([c.alpha for c in fmap.curves]) if fmap.curves else np.array([1.0, 10.0])
    a_lo = max(0.5 * float(alphas.min()), 1.0)
    a_hi = 1.5 * float(alphas.max())
    ns = np.linspace(n_lo, n_hi, max(n_samples // 4, 50))
    ag = np.geomspace(a_lo, a_hi, alpha_samples)
    counts = np.array([fmap.stable_count(float(n), ag) for n in ns]).T  # (alpha, n)
    top = max(int(counts.max()), 2)
    greys = ["#ffffff", "#dbe9f6", "#9ecae1", "#4292c6", "#2171b5", "#08519c", "#08306b"]
    cmap = ListedColormap(greys[:top])
    norm = BoundaryNorm(np.arange(0.5, top + 1.0), cmap.N)
    ax.pcolormesh(ns, ag, counts, cmap=cmap, norm=norm, shading="nearest", rasterized=True)
    from matplotlib.patches import Patch

    shades = [Patch(facecolor=greys[k - 1], edgecolor="0.6", lw=0.5,
                    label=f"{k} coexisting stable state{'s' if k > 1 else ''}") for k in range(1, top + 1)]
    for c in fmap.curves:
        for i, j in c.pieces():
            kinds = [k for k in c.kind[i:j + 1] if k != "cusp"]
            upper = bool(kinds) and kinds[len(kinds) // 2] == "upper"
            ax.plot(c.n[i:j + 1], c.alpha[i:j + 1], "-" if upper else "--", color="k", lw=1.1)
    ax.plot([], [], "-", color="k", label="upper fold (snap on loading)")
    ax.plot([], [], "--", color="k", label="lower fold (snap on unloading)")
    if fmap.cusps:
        ax.plot([c.n for c in fmap.cusps], [c.alpha for c in fmap.cusps], "*", color="tab:red", ms=10,
                ls="none", label="cusp: a fold pair is born")
    for k in range(int(np.ceil(n_lo)), int(np.floor(n_hi)) + 1):
        ax.axvline(k, color="0.4", ls=":", lw=0.8)
        axc.axvline(k, color="0.4", ls=":", lw=0.8)
    for i, c in enumerate(onset_curves or []):
        # only where the state is stable in the plane is it an onset of a planar-stable state
        a = np.where(c.in_plane_stable, c.alpha, np.nan)
        ax.plot(c.n, a, "-", color=_OOP_UNSTABLE, lw=2.0,
                label=rf"out-of-plane stability lost / regained ($\nu = {c.poisson:g}$)" if i == 0 else None)
    ax.set_yscale("log")
    ax.set_ylim(a_lo if not onset_curves else min(a_lo, 10.0), a_hi)
    ax.set_xlim(n_lo, n_hi)
    ax.set_ylabel(r"load $\alpha = \rho g L^3 / K$ (dimensionless)")
    ax.set_title("Folds of the branch from the rest shape over the winding number n")
    handles, _ = ax.get_legend_handles_labels()
    # below the lowest fold curve on the right: the one corner free of data
    ax.legend(handles=handles + shades, loc="lower right", fontsize=8, framealpha=0.95)
    ax.tick_params(labelbottom=False)
    nf = np.linspace(n_lo, n_hi, n_samples)
    cnt = [fmap.fold_count(float(n)) for n in nf]
    axc.step(nf, cnt, where="mid", color="k", lw=1.4, label="folds (this map)")
    ints = np.arange(max(1, int(np.ceil(n_lo))), int(np.floor(n_hi)) + 1)
    axc.plot(ints, 2 * (ints - 1), "o", mfc="none", mec="tab:red", ms=7, ls="none",
             label=r"seed's rule $2(n-1)$")
    axc.set_xlabel(r"winding number $n$ of the rest shape (turns)")
    axc.set_ylabel("number of folds")
    axc.grid(alpha=0.3)
    axc.legend(loc="upper left", fontsize=8)
    return _finish(fig, path)


# --------------------------------------------------------------------------------------------
# drod fit: the fitted filament (fit.png), curvature against arclength (curvature.png) and the
# misfit profile in alpha per stable piece (profile.png). Each takes a drod.fit FitResult.
# --------------------------------------------------------------------------------------------



def fit_figure(result, path=None, *, image=None, band=False) -> Figure:
    """The photo (``image`` (H, W[, 3]) array, or a blank canvas for a CSV) with the extracted
    centreline (used points, rejected points) and the fitted model placed over it. ``band``:
    alpha is the band fit's (drod.fit.band), the title says so and that the rms is the
    centreline's misfit to it."""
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
        _show_photo(ax, image)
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
                 f"{result.piece}, " + (f"fitted on the photo's band (centreline's rms {result.rms_px:.2g} px)"
                                          if band else f"rms {result.rms_px:.2g} px"), fontsize=9)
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


# --------------------------------------------------------------------------------------------
# out-of-plane stability (issue 22): the map of planar-stable states unstable out of plane, and
# the eigenvalues along one branch. Inputs: rows of tools/out_of_plane_map.py's map.json, and
# drod.reference.OutOfPlaneOnsets results.
# --------------------------------------------------------------------------------------------


def out_of_plane_map_figure(rows: Sequence[dict], path=None) -> Figure:
    """One panel per Poisson ratio: for every n sampled, each stable piece of the planar branch as a
    vertical bar over its alpha range (log alpha), green where it is also stable out of plane, red
    where it is unstable out of plane; the first loss of piece 0 joined across n."""
    nus = sorted({r["poisson"] for r in rows})
    fig = Figure(figsize=(4.0 * max(len(nus), 1), 6.0))
    for i, nu in enumerate(nus):
        ax = fig.add_subplot(1, len(nus), i + 1)
        sel = sorted((r for r in rows if r["poisson"] == nu), key=lambda r: r["n"])
        first = []
        for r in sel:
            n = r["n"]
            for idx, lo, hi in r["pieces"]:
                dx = 0.07 * idx  # piece k drawn k * 0.07 to the right of its n
                ax.plot([n + dx, n + dx], [max(lo, 1.0), hi], color=_OOP_STABLE, lw=3, solid_capstyle="butt")
            for idx, lo, hi in r["unstable_intervals"]:
                dx = 0.07 * idx  # piece k drawn k * 0.07 to the right of its n
                ax.plot([n + dx, n + dx], [max(lo, 1.0), hi], color=_OOP_UNSTABLE, lw=3, solid_capstyle="butt")
            f = [o["alpha"] for o in r["onsets"] if o["piece"] == 0 and o["kind"] == "loss"]
            if f:
                first.append((n, f[0]))
        if first:
            ax.plot(*np.array(first).T, "k.-", lw=1, ms=4, label="first loss of out-of-plane stability")
        ax.axhline(15.3, color="0.3", ls=":", lw=1)
        ax.text(sel[0]["n"] if sel else 1.0, 16.5, r"seed's $\alpha = 15.3$", fontsize=7, color="0.3")
        ax.set_yscale("log")
        ax.set_xlabel(r"winding number $n$")
        if i == 0:
            ax.set_ylabel(r"load $\alpha = \rho g L^3 / K$ of the planar-stable states")
        ax.set_title(rf"$\nu = {nu:g}$", loc="left")
        ax.grid(alpha=0.3)
        ax.plot([], [], color=_OOP_STABLE, lw=3, label="stable in 3D")
        ax.plot([], [], color=_OOP_UNSTABLE, lw=3, label="stable in plane, unstable out of plane")
        if i == 0:
            ax.legend(fontsize=7, loc="lower right", framealpha=0.95)
    fig.suptitle("Stable planar states: stable in 3D (green) or unstable out of plane (red). One bar per stable "
                 "piece, piece k offset 0.07 k to the right of its n", fontsize=10)
    return _finish(fig, path)


def out_of_plane_branch_figure(branch, results: dict, path=None) -> Figure:
    """Top: along ``branch``, the in-plane lowest eigenvalue and the out-of-plane one for each
    Poisson ratio in ``results`` ({nu: OutOfPlaneOnsets}) against alpha, branch order; onsets
    marked. Bottom: the mode shape (tilt p1, twist p3, displacement z) at the first onset of the
    middle nu."""
    fig = Figure(figsize=(8.0, 7.5))
    ax = fig.add_subplot(2, 1, 1)
    ax.plot(branch.alpha, branch.min_eigenvalue, color="k", lw=1.4, label="in plane (bvp.py (4))")
    for nu, res in sorted(results.items()):
        line, = ax.plot(branch.alpha, res.eigenvalue, lw=1.2, label=rf"out of plane, $\nu = {nu:g}$")
        for o in res.onsets:
            ax.plot([o.alpha], [0.0], "o", color=line.get_color(), ms=5)
            ax.annotate(f"{o.alpha:.2f}", (o.alpha, 0.0), xytext=(3, 6), textcoords="offset points", fontsize=7,
                        color=line.get_color())
    for f in branch.folds:
        ax.axvline(f.alpha, color="0.5", ls="--", lw=0.8)
    ax.axhline(0.0, color="0.3", lw=0.8)
    ax.axvline(15.3, color="0.3", ls=":", lw=1)
    ax.set_xlabel(_ALPHA_LABEL)
    ax.set_ylabel(r"lowest eigenvalue ($K/L^2$)")
    ax.set_title(rf"(a) $n = {branch.n:g}$: stability in and out of the plane along the branch (folds dashed)",
                 loc="left", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax2 = fig.add_subplot(2, 1, 2)
    nus = sorted(results)
    res = results[nus[len(nus) // 2]] if nus else None
    onset = next((o for o in res.onsets if o.mode is not None), None) if res is not None else None
    if onset is not None:
        m = onset.mode
        ax2.plot(m.s, m.tilt, label=r"tilt $p_1$ (rad)")
        ax2.plot(m.s, m.twist, label=r"twist $p_3$ (rad)")
        ax2.plot(m.s, m.displacement, label=r"out-of-plane displacement $z$ ($L$)")
        ax2.set_title(rf"(b) the mode at the onset $\alpha = {onset.alpha:.4f}$ ($\nu = {res.poisson:g}$)",
                      loc="left", fontsize=9)
    ax2.set_xlabel(r"arclength $s$ (from the clamp)")
    ax2.legend(fontsize=7)
    ax2.grid(alpha=0.3)
    return _finish(fig, path)


# ---------------------------------------------------------------------------------------------
# the 3D rod's ramp (drod.rod3d)


def plot_ramp3d(path, records, events, *, title: str = "", planar_records=None) -> Figure:
    """The figure of a 3D ramp: (a) the out-of-plane tip displacement z(1) against alpha (loading
    blue, unloading orange; events marked), (b) the tip height y(1) against alpha, with the planar
    DER's ramp on the same path when ``planar_records`` (rows with alpha, tip_y, direction) are
    given, (c) the rod seen from the side (x-y) and (d) from below the clamp (x-z) at a few loads.
    ``records``: drod.rod3d.ramp.Record3D (or rows with their keys); ``events``: jumps.json dicts."""
    fig = Figure(figsize=(9.0, 7.2))
    axs = fig.subplots(2, 2)
    rows = [r if isinstance(r, dict) else r.row() for r in records]
    for ax, key, label in ((axs[0, 0], "tip_z", r"out-of-plane tip displacement $z(1)$ ($L$)"),
                           (axs[0, 1], "tip_y", r"tip height $y(1)$ ($L$)")):
        for direction, color in (("up", _UP), ("down", _DOWN)):
            pts = [(float(r["alpha"]), float(r[key])) for r in rows if r["direction"] == direction]
            if pts:
                a, v = np.array(pts).T
                ax.plot(a, v, "^" if direction == "up" else "v", ms=3, color=color, label=f"3D, {direction}")
        ax.set_xlabel(_ALPHA_LABEL)
        ax.set_ylabel(label)
    if planar_records:
        for direction, color in (("up", "0.55"), ("down", "0.3")):
            pts = [(float(r["alpha"]), float(r["tip_y"])) for r in planar_records if r["direction"] == direction]
            if pts:
                a, v = np.array(pts).T
                axs[0, 1].plot(a, v, "-", lw=1.0, color=color, label=f"planar DER, {direction}")
    for e in events:
        for ax, key in ((axs[0, 0], "tip_z"), (axs[0, 1], "tip_y")):
            ax.axvline(e["alpha"], color=_JUMP, lw=0.8, ls=":")
        axs[0, 0].annotate(e["kind"], (e["alpha"], e["landing"]["tip_z"]), xytext=(6, 6),
                           textcoords="offset points", fontsize=8, color=_JUMP)
    axs[0, 0].axhline(0.0, color="0.7", lw=0.6)
    axs[0, 0].legend(fontsize=8, loc="best")
    axs[0, 1].legend(fontsize=8, loc="best")
    shaped = [r for r in records if not isinstance(r, dict) and r.nodes is not None]
    if shaped:
        ups = [r for r in shaped if r.direction == "up"]
        pick = ups if ups else shaped
        idx = np.unique(np.linspace(0, len(pick) - 1, 6).round().astype(int))
        cmap = [(0.1 + 0.8 * k / max(len(idx) - 1, 1)) for k in range(len(idx))]
        for c, k in zip(cmap, idx):
            r = pick[k]
            x = np.asarray(r.nodes)
            col = (c, 0.3, 1.0 - c)
            axs[1, 0].plot(x[:, 0], x[:, 1], color=col, lw=1.2, label=rf"$\alpha$ = {r.alpha:.4g}")
            axs[1, 1].plot(x[:, 0], x[:, 2], color=col, lw=1.2)
        for ax, yl in ((axs[1, 0], r"$y$ ($L$)"), (axs[1, 1], r"$z$ ($L$), out of the rest plane")):
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel(r"$x$ ($L$)")
            ax.set_ylabel(yl)
            ax.plot([0], [0], "ks", ms=5)
        axs[1, 0].legend(fontsize=7, loc="best")
        axs[1, 0].set_title("side view (x-y), loading", fontsize=9)
        axs[1, 1].set_title("seen from below (x-z), loading", fontsize=9)
    for ax, letter in zip(axs.flat, "abcd"):
        ax.set_title(f"({letter})", loc="left", fontsize=10)
    if title:
        fig.suptitle(title, fontsize=11)
    return _finish(fig, path)


def series_figure(doc: dict, path=None) -> Figure:
    """Young's modulus per photo of a series (``doc``: the series.json document of
    :func:`drod.fit.series.fit_series`) with its 95 % interval (thin; thick: the part that
    differs between photos, without a diameter error common to all), the joint value and its
    95 % band (light; dark: without the common diameter), each photo's pull in sigma; failed
    photos are marked on the axis. GPa."""
    fig = Figure(figsize=(7.5, 4.5))
    ax = fig.add_subplot(1, 1, 1)
    photos = doc["photos"]
    xs = np.arange(len(photos))
    joint = doc.get("joint")
    if joint is not None:
        lo, hi = joint["young_modulus_interval"]
        ax.axhspan(lo / 1e9, hi / 1e9, color="tab:green", alpha=0.25, label="joint E, 95 %")
        ax.axhline(joint["young_modulus_pa"] / 1e9, color="tab:green", lw=1.2)
        ej, si = joint["young_modulus_pa"] / 1e9, 1.959963984540054 * joint["sigma_independent_pa"] / 1e9
        ax.axhspan(ej - si, ej + si, color="tab:green", alpha=0.35, label="joint E, 95 %, without the common d")
    outlier = (doc.get("consistency") or {}).get("outlier") or {}
    for x, p in zip(xs, photos):
        if "young_modulus_pa" not in p:
            ax.annotate("failed", (x, 0.0), xycoords=("data", "axes fraction"), xytext=(0, 6),
                        textcoords="offset points", ha="center", fontsize=7, color="tab:red")
            continue
        e = p["young_modulus_pa"] / 1e9
        lo, hi = (v / 1e9 for v in p["young_modulus_interval"])
        colour = "tab:red" if p["name"] == outlier.get("name") else "k"
        ax.errorbar([x], [e], yerr=[[e - lo], [hi - e]], fmt="o", color=colour, capsize=4, ms=5, lw=0.8)
        if "sigma_independent_pa" in p:  # the part that differs between photos (thick)
            sd, su = (1.959963984540054 * v / 1e9 for v in p["sigma_independent_pa"])
            ax.errorbar([x], [e], yerr=[[sd], [su]], fmt="none", color=colour, lw=4, alpha=0.6)
        if "pull_sigma" in p:
            ax.annotate(f"{p['pull_sigma']:+.1f}σ", (x, hi), xytext=(0, 4), textcoords="offset points",
                        ha="center", fontsize=7, color=colour)
    ax.set_xticks(xs)
    ax.set_xticklabels([f"{p['name']}\nn = {p['n']:g}" for p in photos], fontsize=8)
    ax.set_ylabel("Young's modulus E (GPa)")
    cons = doc.get("consistency")
    title = "E per photo, 95 % intervals"
    if cons is not None:
        title = (f"chi² = {cons['chi2']:.3g}, dof = {cons['dof']}, p = {cons['p_value']:.3g}"
                 + ("" if cons["consistent"] else f": {outlier.get('name')} stands out"))
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    if joint is not None:
        ax.legend(fontsize=8)
    return _finish(fig, path)


# ---------------------------------------------------------------------------------------------
# the photo front end (drod fit's extraction)

# a photo is shown at most this many pixels (every k-th row and column): the figure is ~900 px
# wide, and a 50 Mpx photo drawn whole would cost matplotlib a float copy of ~1 GB
_SHOW_PIXELS = 0.6e6


def _show_photo(ax, image) -> None:
    """The photo (H, W[, C]) uint8/uint16/float, in its own pixel coordinates, decimated for
    display; an opacity channel is dropped (shown composited over grey)."""
    img = np.asarray(image)
    h, w = img.shape[:2]
    k = max(1, int(np.ceil(np.sqrt(h * w / _SHOW_PIXELS))))
    sub = img[::k, ::k]
    if sub.ndim == 3 and sub.shape[2] in (2, 4):
        a = sub[..., -1:].astype(np.float32) / (255.0 if sub.dtype == np.uint8 else 65535.0)
        col = sub[..., :-1].astype(np.float32)
        sub = col * a + (1.0 - a) * 0.5 * col.max(initial=1.0)
    if sub.ndim == 3 and sub.shape[2] == 1:
        sub = sub[..., 0]
    if sub.dtype != np.uint8:
        top = float(sub.max()) if sub.size else 1.0
        sub = np.clip(sub / max(top, 1e-12) * 255.0, 0, 255).astype(np.uint8)
    ax.imshow(sub, cmap="gray" if sub.ndim == 2 else None, interpolation="nearest",
              extent=(-0.5, w - 0.5, h - 0.5, -0.5))


def extraction_figure(extracted, path=None, *, image=None) -> Figure:
    """What the photo front end saw (``extracted``: drod.fit.image.ExtractedCentreline; ``image``:
    the photo): the mask (translucent), the kept centreline coloured from the clamp (blue) to the
    tip (green) in chain order, the rejected pieces in red with their count by reason, the clamp
    (square) and the sleeve's box. Drawn for a failed extraction too (its title says why)."""
    h, w = extracted.shape if extracted.shape != (0, 0) else (image.shape[:2] if image is not None else (100, 100))
    aspect = h / max(w, 1)
    fig = Figure(figsize=(7.0, min(max(7.0 * aspect, 4.0), 11.0) + 0.8))
    ax = fig.add_subplot()
    if image is not None:
        _show_photo(ax, image)
    if extracted.mask is not None and np.any(extracted.mask):
        f = extracted.factor
        x0, y0 = extracted.origin
        mh, mw = extracted.mask.shape
        k = max(1, int(np.ceil(np.sqrt(mh * mw / _SHOW_PIXELS))))
        m = extracted.mask[::k, ::k]
        rgba = np.zeros(m.shape + (4,), np.float32)
        rgba[m] = (1.0, 0.85, 0.0, 0.35)
        ax.imshow(rgba, interpolation="nearest",
                  extent=(x0 - 0.5, x0 + mw * f - 0.5, y0 + mh * f - 0.5, y0 - 0.5))
    from matplotlib import colormaps

    cmap = colormaps["winter"]
    total = sum(len(p.points) for p in extracted.kept)
    done = 0
    for i, p in enumerate(extracted.kept):
        c = cmap(0.85 * done / max(total, 1))
        ax.plot(p.points[:, 0], p.points[:, 1], "-", color=c, lw=1.2,
                label="centreline, clamp (blue) to tip (green)" if i == 0 else None)
        done += len(p.points)
    reasons: dict = {}
    for p in extracted.rejected:
        key = p.reason.split(" ")[0] if p.reason else "?"
        reasons[key] = reasons.get(key, 0) + 1
        ax.plot(p.points[:, 0], p.points[:, 1], "-", color="tab:red", lw=0.9,
                label="rejected" if len(reasons) == 1 and reasons[key] == 1 else None)
    if extracted.sleeve_px is not None:
        x0, y0, x1, y1 = extracted.sleeve_px
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "-", color="tab:green", lw=1.0, label="sleeve")
    if extracted.clamp_px is not None:
        cx, cy = extracted.clamp_px
        ax.plot([cx], [cy], "s", mfc="none", mec="lime", mew=1.5, ms=7,
                label=f"clamp ({extracted.clamp_source})")
    ax.set_xlim(-0.5, w - 0.5)
    ax.set_ylim(h - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    why = ", ".join(f"{v} {k}" for k, v in sorted(reasons.items()))
    head = "extracted" if extracted.success else f"FAILED ({extracted.status})"
    ax.set_title(f"{head}: {extracted.message}"[:160] + (f"\nrejected pieces: {why}" if why else "")
                 + (f"; found at 1/{extracted.factor} scale" if extracted.factor > 1 else ""), fontsize=8)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, loc="best")
    return _finish(fig, path)
