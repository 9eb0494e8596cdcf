"""Where drod's methods fail: outcome maps over their control parameters (drod issue 6).

One command, figures + JSON into results/failure/ (default), findings summarised in
results/failure/README.md (written by hand from the JSON this tool prints).

Sections (each writes <name>.json and <name>.png):
  reference_cost   full reference branch (collocation + pseudo-arclength) for n = 1..8: folds,
                   points, wall time (the n = 8 branch has 14 folds).
  der_error        DER shape error vs the reference, N = 25..400, n = 1..8: second-order constant C
                   of  max_j |phi_j - theta(s_j)| = C h^2  (s_j edge midpoints). It sets the
                   "right state" tolerance tol(N, n) = TOL_SAFETY * C_n h^2 used by every map.
  dt_damping       relaxation from the rest shape (load applied at once), n = 2, alpha = 100, N = 100,
                   over dt / (stability bound 2) x damping, for every method in drod.relax.METHODS.
  n_N              relaxation at alpha = 0.9 x first upper fold (n = 1: alpha = 150), n = 1..8,
                   N = 25..400: load applied at once from rest vs the ramp (relax_from_rest).
  fold_distance    the same two starts at alpha = alpha_fold (1 - delta_rel), n = 2..5, N = 100.
  slowing          critical slowing down: n = 2, N = 50, warm starts at alpha = alpha_fold - delta
                   (absolute delta 1e-6 .. 10; alpha_fold = the DER's own fold at N = 50), fitted
                   exponent of steps vs delta per scheme and start.
  ramp_step        the load ramp (drod.ramp.run_ramp) 0 -> past the last upper fold -> 0 with
                   largest steps 2 .. 1000, n = 2..5 (N = 100): does it find the reference's jumps
                   (drod.ramp.expected_jumps, within 1 %)?
  shooting         tools/shooting.py along the n = 2 branch to alpha ~ 1500: sensitivity
                   ~ exp((2/3) sqrt(alpha)) and where Newton shooting stops converging, vs collocation.
  natural          natural-parameter continuation (fixed alpha steps, Newton from the previous
                   solution) of the collocation problem for n = 2, 4: what happens at the folds.
  unstable         every method, load at once from rest across the fold region (n = 2, 4), and
                   started 0.01 rad off an unstable equilibrium: who converges to an unstable state.

Methods: every entry of drod.relax.METHODS (the dt x damping map covers those with a time step,
DT_METHODS; the others are mapped over their own controls in the same section).

Outcome classes of a relaxation: "right" (converged, and the nearest reference equilibrium at the
same alpha is the target one; ``within_tol`` records whether it also agrees to tol(N, n) - cells
drawn with a "*" do not), "wrong_branch" (converged to another reference
equilibrium, or to one not on the reference branch at all), "unconverged" (max_iterations),
"diverged".

The maps pass allow_coarse=True wherever they relax rods below drod's resolution rule (N >= 10 n and
the clamp-curvature error bound, drod.der.model.check_resolution): mapping them is the point.

Usage: python tools/failure_maps.py [--quick] [--out results/failure] [--only name,name]
--quick shrinks every grid (smoke run, ~5 min); the full run takes ~25 min of CPU on the shared
2-core machine (~12 min wall as two processes splitting the sections with --only).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

# One BLAS thread: the dense collocation solves are small (M ~ 100-400), and on a shared 2-core
# machine a multi-threaded BLAS oversubscribes it - measured 45x slower (n = 2 branch: 194 s vs 4 s).
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from drod import reference as R  # noqa: E402
from drod.reference.continuation import ContinuationParams, continue_branch, newton_fixed_p  # noqa: E402
from drod.der.model import RodModel, gradient, hessian, min_eigenvalue, rest_angles  # noqa: E402
from drod.der.tridiag import thomas_solve  # noqa: E402
from drod.der.relax import METHODS, RelaxParams, RodProblem, relax, relax_batch
from drod.ramp import relax_from_rest  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))  # tools/ is not a package
from shooting import ShootingParams, shoot, solve_shooting  # noqa: E402

# "right state" tolerance = TOL_SAFETY * C_n * h^2: C_n is the measured constant (der_error) at
# alpha = 0.5 and 0.9 x the first fold; 3 covers its variation with alpha away from folds while
# staying orders of magnitude below the O(1) rad separating distinct equilibria.
TOL_SAFETY = 3.0
# A converged state farther than this [rad] from every equilibrium of the reference branch is not
# on that branch at all (distinct equilibria differ by O(1) rad; discretisation error <= 0.05 rad
# at N >= 50; at N = 25, n >= 4 the discretisation error itself exceeds it, so off_branch() uses
# max(OFF_BRANCH, 2 tol(N, n)) - see der_error.json).
OFF_BRANCH = 0.1
OUTCOMES = ["right", "wrong_branch", "unstable_state", "unconverged", "diverged"]
COLORS = {"right": "#2ca02c", "wrong_branch": "#ff7f0e", "unconverged": "#7f7f7f", "diverged": "#d62728",
          "unstable_state": "#9467bd",
          "no_reference": "#ffffff"}


def machine() -> dict:
    return {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version(),
            "load_average": list(os.getloadavg())}


# ----------------------------------------------------------------------------------- reference
class Ref:
    """Reference branch of one n with all equilibria at a given alpha, labelled by segment
    (segment k = the part of the branch between fold k-1 and fold k; segment 0 starts at rest)."""

    _cache: dict = {}

    def __init__(self, branch: R.Branch):
        self.b = branch
        self.n = branch.n
        self.problem = branch.problem()
        a, u, seg = [], [], []
        folds = sorted(branch.folds, key=lambda f: f.index)
        k_f = 0
        s = 0
        for i in range(len(branch)):
            a.append(float(branch.alpha[i]))
            u.append(branch.theta_nodes[i])
            seg.append(s)
            while k_f < len(folds) and folds[k_f].index == i:
                a.append(folds[k_f].alpha)
                u.append(folds[k_f].solution.theta_nodes)
                seg.append(s)  # a fold point closes its segment
                s += 1
                k_f += 1
        self.nodes_a, self.nodes_u, self.nodes_seg = np.array(a), u, seg
        self.upper = [f.alpha for f in folds if f.kind == "upper"]
        self.folds = folds
        self._memo = {}

    @classmethod
    def get(cls, n, alpha_max, max_folds=None):
        key = (n, alpha_max, max_folds)
        if key not in cls._cache:
            cls._cache[key] = cls(R.compute_branch(n, alpha_max=alpha_max, max_folds=max_folds))
        return cls._cache[key]

    def candidates(self, alpha):
        """[(segment, Solution)] of every branch equilibrium at ``alpha`` (Newton-refined)."""
        key = round(float(alpha), 12)
        if key in self._memo:
            return self._memo[key]
        out = []
        a = self.nodes_a
        for k in range(a.size - 1):
            a0, a1 = a[k], a[k + 1]
            if a0 == a1 or not (min(a0, a1) <= alpha <= max(a0, a1)):
                continue
            lam = (alpha - a0) / (a1 - a0)
            guess = (1 - lam) * self.nodes_u[k] + lam * self.nodes_u[k + 1]
            th = newton_fixed_p(self.problem, guess, float(alpha), tol=1e-9, max_iter=40)
            if th is None:
                continue
            sol = R.Solution(self.n, float(alpha), th, self.b.grid)
            seg = self.nodes_seg[k + 1]
            if any(abs(sol.clamp_curvature - s.clamp_curvature) < 1e-7 * max(1, abs(s.clamp_curvature))
                   for _, s in out):
                continue
            out.append((seg, sol))
        self._memo[key] = out
        return out

    def nearest(self, phi, alpha):
        """(segment, distance [rad], stable) of the branch equilibrium nearest to DER angles phi."""
        s_edge = (np.arange(phi.size) + 0.5) / phi.size
        best = (None, math.inf, False)
        for seg, sol in self.candidates(alpha):
            d = float(np.max(np.abs(phi - sol.theta(s_edge))))
            if d < best[1]:
                best = (seg, d, sol.stable)
        return best


def first_fold(n):
    """Reference branch of n up to its first (upper) fold; n = 1 has none below alpha = 3000."""
    return Ref.get(n, 3000.0, max_folds=1)


AMAX = {1: 200, 2: 400, 3: 1000, 4: 2000, 5: 4000, 6: 6000, 7: 10000, 8: 14000}


def full_ref(n):
    """The whole branch of n (as reference_cost computes it; cached)."""
    return Ref.get(n, float(AMAX[n]))


def target_alpha_first(n, frac=0.9):
    ref = first_fold(n)
    return frac * ref.upper[0] if ref.upper else 150.0


ERR_C: dict = {}  # n -> measured C_n (filled by der_error or its quick version)


def tol_for(n, N):
    return TOL_SAFETY * ERR_C[n] / N**2


# ... but never more than this [rad]: a state 1 rad from every reference equilibrium is not any of
# them, however coarse N is (n = 7, 8 at N = 25 - 3.5 edges per turn - land 5-7 rad off).
MAX_OFF_BRANCH = 1.0


def off_branch(tol):
    return min(max(OFF_BRANCH, 2.0 * tol), MAX_OFF_BRANCH)


def classify(r, ref: Ref, target_seg: int, tol: float) -> dict:
    """Outcome of a RelaxResult ``r`` against the reference (see module docstring)."""
    out = {"status": r.status, "iterations": int(r.iterations)}
    if r.status == "diverged":
        out["outcome"] = "diverged"
        return out
    if not r.converged:  # "max_iterations" or "stalled" (preconditioned / newton)
        out["outcome"] = "unconverged"
        return out
    seg, d, st = ref.nearest(np.asarray(r.phi), r.alpha)
    if seg is None:  # Newton found no reference equilibrium at this alpha (seen once, n = 3 at
        out["outcome"] = "no_reference"  # 0.999 x fold): the tool's failure, not the method's
        return out
    out.update(landed_segment=seg if d <= off_branch(tol) else None, distance=d, ref_stable=bool(st),
               der_stable=bool(r.stable))
    # "right": the nearest reference equilibrium is the target one. within_tol says whether the
    # shape also agrees to the DER's discretisation error; near a fold it need not: there the
    # O(h^2) shift of the DER's fold is amplified like h^2 / sqrt(alpha_fold - alpha).
    out["within_tol"] = bool(d <= tol)
    if target_seg == "stable":  # any stable reference equilibrium is a right answer
        ok = st and d <= off_branch(tol)
    else:
        ok = seg == target_seg and d <= off_branch(tol)
    out["outcome"] = ("right" if ok else "unstable_state" if (d <= off_branch(tol) and not st)
                      else "wrong_branch")
    return out


def cell_text(o):
    """Steps (k = thousands), '*' if a 'right' state misses the discretisation tolerance, and the
    reference segment reached by a wrong-branch run (s?, '-' = not on the reference branch)."""
    it = o["iterations"]
    t = f"{it / 1000:.0f}k" if it >= 1000 else str(it)
    if o["outcome"] == "right" and not o.get("within_tol", True):
        t += "*"
    if o["outcome"] == "wrong_branch":
        seg = o.get("landed_segment")
        t += f"\ns{seg}" if seg is not None else "\n-"
    return t


# ----------------------------------------------------------------------------------- sections
BIG_N = False  # --big-n: include n = 7, 8 in reference_cost (each takes many minutes)


def sec_reference_cost(quick):
    """Full branches for n = 1..6 (7, 8 with --big-n), alpha_max past the last fold, timed."""
    # alpha_max: the last upper fold of n = 2..6 lies at 181, 615, 1458, 2848, 4921 (growing by
    # ~x1.7-2.4 per winding), so 6000 covers n = 6; n = 7, 8 get 10000 and 14000
    amax = AMAX
    ns = [1, 2, 3] if quick else list(range(1, 9 if BIG_N else 7))
    rows = []
    for n in ns:
        t0 = time.perf_counter()
        b = R.compute_branch(n, alpha_max=float(amax[n]))
        wall = time.perf_counter() - t0
        rows.append({"n": n, "alpha_max": amax[n], "status": b.status, "points": len(b), "M": b.n_nodes,
                     "rejected": b.n_rejected, "folds": [{"kind": f.kind, "alpha": f.alpha, "located": f.located}
                                                         for f in b.folds],
                     "n_folds": len(b.folds), "wall_s": wall,
                     "max_hamiltonian_spread": float(np.max(b.hamiltonian_spread))})
        print(f"  reference n={n}: {b.status}, {len(b.folds)} folds, {len(b)} points, M={b.n_nodes}, "
              f"{wall:.1f} s; folds {[round(f.alpha, 1) for f in b.folds]}", flush=True)
        Ref._cache[(n, float(amax[n]), None)] = Ref(b)
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for r in rows:
        b = Ref._cache[(r["n"], float(amax[r["n"]]), None)].b
        ax[0].plot(b.alpha, b.clamp_curvature / (2 * math.pi * r["n"]), lw=1, label=f"n={r['n']}")
        for f in b.folds:
            ax[0].plot(f.alpha, f.clamp_curvature / (2 * math.pi * r["n"]), "k.", ms=3)
    ax[0].set(xscale="log", xlabel="alpha", ylabel="theta'(0) / (2 pi n)", title="reference branches, folds (dots)")
    ax[0].legend(fontsize=7)
    ax[1].plot([r["n"] for r in rows], [r["wall_s"] for r in rows], "o-")
    for r in rows:
        ax[1].annotate(f"{r['n_folds']} folds", (r["n"], r["wall_s"]), fontsize=7)
    ax[1].set(yscale="log", xlabel="n", ylabel="wall time [s]", title="reference cost (whole branch)")
    return {"rows": rows}, fig


def der_newton(n, N, alpha, phi0):
    """DER equilibrium by numpy Newton (tridiagonal) from phi0; None if not converged."""
    m = RodModel(n, N)
    phi = np.array(phi0, float)
    for _ in range(60):
        step = thomas_solve(*hessian(m, phi, alpha), gradient(m, phi, alpha))
        if step is None:
            return None
        phi = phi - step
        if np.max(np.abs(step)) < 1e-12:
            return phi
    return None


def sec_der_error(quick):
    ns = [1, 2, 4] if quick else list(range(1, 9))
    Ns = [25, 50, 100, 200, 400]
    rows = []
    for n in ns:
        for frac in (0.5, 0.9):
            alpha = target_alpha_first(n, frac) if n > 1 else (75.0 if frac == 0.5 else 150.0)
            ref = first_fold(n)
            sol = [s for seg, s in ref.candidates(alpha) if seg == 0][0]
            errs = []
            for N in Ns:
                s_edge = (np.arange(N) + 0.5) / N
                phi = der_newton(n, N, alpha, sol.theta(s_edge))
                errs.append(float(np.max(np.abs(phi - sol.theta(s_edge)))) if phi is not None else math.nan)
            # Newton finds no DER equilibrium near the reference shape when N is too coarse (the
            # DER's own fold has moved below alpha): fit the order on the resolutions that have one
            ok = np.isfinite(errs)
            slope = float(np.polyfit(np.log(1 / np.array(Ns, float)[ok]), np.log(np.array(errs)[ok]), 1)[0]) \
                if ok.sum() >= 2 else math.nan
            C = [e * N**2 for e, N in zip(errs, Ns)]
            rows.append({"n": n, "alpha": alpha, "frac_of_first_fold": frac, "N": Ns, "error": errs,
                         "order": slope, "C": C})
            print(f"  der_error n={n} alpha={alpha:.1f}: order {slope:.2f}, C(N=400)={C[-1]:.3g}, "
                  f"err(25)={errs[0]:.2e}", flush=True)
    for n in ns:
        ERR_C[n] = max(max(r["C"][2:]) for r in rows if r["n"] == n)  # N >= 100: asymptotic
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for r in rows:
        if r["frac_of_first_fold"] == 0.9:
            ax[0].loglog(r["N"], r["error"], "o-", ms=3, label=f"n={r['n']}")
    ax[0].loglog(Ns, [1e1 / N**2 for N in Ns], "k--", label="h^2")
    ax[0].set(xlabel="N", ylabel="max |phi_j - theta(s_j)| [rad]", title="DER error at 0.9 x first fold")
    ax[0].legend(fontsize=7)
    ax[1].semilogy(ns, [ERR_C[n] for n in ns], "o-")
    ax[1].set(xlabel="n", ylabel="C_n  (error = C_n h^2)", title="second-order constant")
    cfit = np.polyfit(np.log(ns), np.log([ERR_C[n] for n in ns]), 1)
    return {"rows": rows, "C": {str(n): ERR_C[n] for n in ns}, "C_vs_n_exponent": float(cfit[0]),
            "tol_safety": TOL_SAFETY}, fig


# methods with an explicit pseudo-time step (the others are mapped over their own controls)
DT_METHODS = [m for m in METHODS if m in ("viscous", "kinetic")]


def sec_dt_damping(quick):
    n, alpha, N = 2.0, 100.0, 100
    ref = first_fold(2)
    tol = tol_for(2, N)
    dtf = [0.1, 0.5, 0.9, 1.0, 1.05, 1.5, 3.0] if quick else \
        [0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 0.95, 0.99, 1.0, 1.01, 1.05, 1.2, 1.5, 2.0, 3.0]
    damp = [0.05, 1.0, 20.0] if quick else [0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 20.0]
    max_it = 100_000 if quick else 400_000
    grid = {}
    for method in DT_METHODS:
        # "kinetic" has no damping coefficient (velocities reset at kinetic-energy peaks)
        dlist = damp if method == "viscous" else [1.0]
        for d in dlist:
            for f in dtf:
                r = relax(n, alpha, N, params=RelaxParams(method=method, dt_factor=f, damping=d,
                                                          max_iterations=max_it))
                grid[(method, d, f)] = classify(r, ref, 0, tol)
    print("  dt_damping done", flush=True)
    methods = list(DT_METHODS)
    fig, axes = plt.subplots(1, len(methods), figsize=(6 * len(methods), 4.5),
                             gridspec_kw={"width_ratios": [len(damp) if m == "viscous" else 2 for m in methods]})
    axes = np.atleast_1d(axes)
    for ax, method in zip(axes, methods):
        dlist = damp if method == "viscous" else [1.0]
        for i, d in enumerate(dlist):
            for j, f in enumerate(dtf):
                c = grid[(method, d, f)]
                ax.add_patch(plt.Rectangle((i - 0.5, j - 0.5), 1, 1, color=COLORS[c["outcome"]]))
                ax.text(i, j, cell_text(c), ha="center", va="center", fontsize=6)
        ax.set_xlim(-0.5, len(dlist) - 0.5)
        ax.set_ylim(-0.5, len(dtf) - 0.5)
        ax.set_xticks(range(len(dlist)), [str(d) for d in dlist] if method == "viscous" else ["-"])
        ax.set_yticks(range(len(dtf)), [str(f) for f in dtf])
        ax.set(xlabel="damping (x critical)" if method == "viscous" else "(no damping parameter)",
               ylabel="dt / stability bound (2)", title=f"{method}: n=2, alpha=100, N=100 from rest")
    handles = [plt.Rectangle((0, 0), 1, 1, color=COLORS[o]) for o in OUTCOMES]
    axes[-1].legend(handles, OUTCOMES, fontsize=7, loc="upper right", bbox_to_anchor=(1.0, -0.12), ncol=4)
    fig.tight_layout()
    data = [{"method": m, "damping": d, "dt_factor": f, **v} for (m, d, f), v in grid.items()]
    # methods without a time step: their own control parameter, same case
    other = []
    for method, name, values in (("preconditioned", "momentum", [0.0, 0.3, 0.6, 0.9, 0.99]),
                                 ("newton", "newton_max_step", [0.03, 0.1, 0.3, 1.0, 3.0, 10.0])):
        if method not in METHODS:
            continue
        for v in values:
            r = relax(n, alpha, N, params=RelaxParams(method=method, max_iterations=max_it, **{name: v}), allow_coarse=True)
            other.append({"method": method, "parameter": name, "value": v, **classify(r, ref, 0, tol)})
    return {"other_methods": other,"case": {"n": n, "alpha": alpha, "N": N, "tol_rad": tol, "max_iterations": max_it},
            "cells": data}, fig


def _method_start_grids(cells, xkey, xs, ykey, ys, ylabels, *, xlabel, ylabel, title):
    """One outcome grid per (method, start in "direct"/"ramp"): cell (xs.index(c[xkey]),
    ys.index(c[ykey])) coloured by c[start]["outcome"], labelled by cell_text; returns the figure."""
    fig, axes = plt.subplots(1, 2 * len(METHODS), figsize=(5 * 2 * len(METHODS), 4))
    for k, (method, start) in enumerate([(m, s) for m in METHODS for s in ("direct", "ramp")]):
        ax = axes[k]
        for c in cells:
            if c["method"] != method:
                continue
            i, j = xs.index(c[xkey]), ys.index(c[ykey])
            o = c[start]
            ax.add_patch(plt.Rectangle((i - 0.5, j - 0.5), 1, 1, color=COLORS[o["outcome"]]))
            ax.text(i, j, cell_text(o), ha="center", va="center", fontsize=6)
        ax.set_xlim(-0.5, len(xs) - 0.5)
        ax.set_ylim(-0.5, len(ys) - 0.5)
        ax.set_xticks(range(len(xs)), [str(x) for x in xs])
        ax.set_yticks(range(len(ys)), ylabels)
        ax.set(xlabel=xlabel, ylabel=ylabel, title=f"{method}, {title(start)}")
    handles = [plt.Rectangle((0, 0), 1, 1, color=COLORS[o]) for o in OUTCOMES]
    axes[-1].legend(handles, OUTCOMES, fontsize=7)
    fig.tight_layout()
    return fig


def sec_n_N(quick):
    ns = [1, 2, 4] if quick else list(range(1, 9))
    Ns = [25, 100] if quick else [25, 50, 100, 200, 400]
    cells = []
    for method in METHODS:
        for n in ns:
            alpha = target_alpha_first(n, 0.9)
            ref = first_fold(n)
            for N in Ns:
                tol = tol_for(n, N)
                t0 = time.perf_counter()
                direct = relax(n, alpha, N, params=RelaxParams(method=method), allow_coarse=True)
                t1 = time.perf_counter()
                ramp = relax_from_rest(n, alpha, N, params=RelaxParams(method=method), allow_coarse=True)
                t2 = time.perf_counter()
                cells.append({"method": method, "n": n, "N": N, "alpha": alpha, "tol_rad": tol,
                              "direct": {**classify(direct, ref, 0, tol), "wall_s": t1 - t0},
                              "ramp": {**classify(ramp, ref, 0, tol), "wall_s": t2 - t1,
                                       "message": ramp.message}})
        print(f"  n_N {method} done", flush=True)
    fig = _method_start_grids(
        cells, "n", ns, "N", Ns, [str(N) for N in Ns], xlabel="n (windings)", ylabel="N (edges)",
        title=lambda start: f"{'load at once' if start == 'direct' else 'ramp'}: alpha=0.9 fold1",
    )
    return {"cells": cells}, fig


def sec_fold_distance(quick):
    ns = [2, 4] if quick else [2, 3, 4, 5]
    N = 100
    deltas = [0.3, 0.1, 0.01, 1e-3] if quick else [0.5, 0.2, 0.1, 0.03, 0.01, 3e-3, 1e-3, 3e-4, 1e-4]
    cells = []
    for method in METHODS:
        for n in ns:
            # the whole branch: a state that snaps near the fold may land on any later segment
            ref = full_ref(n)
            af = ref.upper[0]
            tol = tol_for(n, N)
            for dl in deltas:
                alpha = af * (1 - dl)
                direct = relax(n, alpha, N, params=RelaxParams(method=method), allow_coarse=True)
                ramp = relax_from_rest(n, alpha, N, params=RelaxParams(method=method), allow_coarse=True)
                cells.append({"method": method, "n": n, "delta_rel": dl, "alpha": alpha, "alpha_fold": af,
                              "direct": classify(direct, ref, 0, tol),
                              "ramp": {**classify(ramp, ref, 0, tol), "message": ramp.message}})
        print(f"  fold_distance {method} done", flush=True)
    fig = _method_start_grids(
        cells, "n", ns, "delta_rel", deltas, [f"{d:g}" for d in deltas], xlabel="n",
        ylabel="(alpha_fold - alpha) / alpha_fold",
        title=lambda start: f"{'load at once' if start == 'direct' else 'ramp'}, N=100",
    )
    return {"N": N, "cells": cells}, fig


class DerProblem:
    """The DER equilibrium equations g(phi, alpha) = 0 in the continuation protocol (dense)."""

    def __init__(self, n, N):
        self.m = RodModel(n, N)

    def residual(self, phi, a):
        return gradient(self.m, phi, a)

    def jacobian(self, phi, a):
        d, o = hessian(self.m, phi, a)
        return np.diag(d) + np.diag(o, 1) + np.diag(o, -1)

    def jacobian_p(self, phi, a):
        return self.m.h * self.m.weights * np.cos(phi)


def der_first_fold(n, N):
    prob = DerProblem(n, N)
    prm = ContinuationParams(ds=0.05, ds_max=0.3, p_min=0.0, p_max=3000.0, p_scale=400 / (2 * math.pi * n),
                             max_folds=1)
    res = continue_branch(prob, rest_angles(prob.m), 0.0, params=prm)
    f = res.folds[0]
    return f.point.p, f.point.u, res


def sec_slowing(quick):
    n, N = 2.0, 50
    af, phif, res = der_first_fold(n, N)
    m = RodModel(n, N)
    deltas = np.logspace(-6, 1, 8 if quick else 15)
    # viscous from the fold state needs 1.8e6 steps at delta = 1e-6; 5e6 leaves room, and caps
    # the stalled kinetic runs (see README) at ~10 s each
    max_it = 2_000_000 if quick else 5_000_000
    # equilibria at alpha_f - delta and alpha_f - 2 delta by Newton from the fold shifted along
    # the branch (phi ~ phi_f -/+ sqrt(delta) v near the fold: start on the stable side, v from the
    # branch points just before the fold)
    prev = res.points[res.folds[0].index]  # last accepted point before the fold: the stable side
    dirv = prev.u - phif
    dirv /= math.sqrt(af - prev.p)  # phi - phi_f ~ sqrt(af - alpha) * dirv
    eq = {}
    for dl in sorted(set(np.concatenate([deltas, 2 * deltas]))):
        guess = phif + math.sqrt(dl) * dirv
        eq[dl] = der_newton(n, N, af - dl, guess)
    lam = {}
    for dl in deltas:
        lam[float(dl)] = min_eigenvalue(m, eq[dl], af - dl)
    rows = []
    for method in METHODS:
        for start in ("fold_state", "previous_equilibrium"):
            probs = []
            for dl in deltas:
                phi0 = phif if start == "fold_state" else eq[2 * dl]
                probs.append(RodProblem(n, af - dl, N, phi0, allow_coarse=True))
            rs = relax_batch(probs, params=RelaxParams(method=method, max_iterations=max_it))
            for dl, r in zip(deltas, rs):
                ok = r.converged and eq[dl] is not None and float(np.max(np.abs(r.phi - eq[dl]))) < 1e-6
                rows.append({"method": method, "start": start, "delta": float(dl), "alpha": af - dl,
                             "status": r.status, "iterations": r.iterations, "residual": r.residual,
                             "on_stable_equilibrium": bool(ok),
                             "min_eigenvalue": lam[float(dl)]})
            print(f"  slowing {method}/{start} done", flush=True)
    fits = {}
    for method in METHODS:
        for start in ("fold_state", "previous_equilibrium"):
            sel = [r for r in rows if r["method"] == method and r["start"] == start and r["status"] == "converged"
                   and r["delta"] <= 1e-1]
            if len(sel) >= 3:
                fits[f"{method}/{start}"] = float(np.polyfit(np.log([r["delta"] for r in sel]),
                                                            np.log([r["iterations"] for r in sel]), 1)[0])
    lam_fit = float(np.polyfit(np.log(deltas[deltas <= 1e-1]), np.log([lam[float(d)] for d in deltas if d <= 1e-1]),
                               1)[0])
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    for method in METHODS:
        for start, mk in (("fold_state", "o-"), ("previous_equilibrium", "s--")):
            sel = [r for r in rows if r["method"] == method and r["start"] == start]
            x = [r["delta"] for r in sel]
            y = [r["iterations"] for r in sel]
            key = f"{method}/{start}"
            ax[0].loglog(x, y, mk, ms=4, label=f"{key} (slope {fits.get(key, math.nan):.2f})")
            bad = [r for r in sel if r["status"] != "converged"]
            ax[0].loglog([r["delta"] for r in bad], [r["iterations"] for r in bad], "rx")
    x = np.array(deltas)
    ax[0].loglog(x, 3e3 * x**-0.5, "k:", label="delta^-1/2")
    ax[0].loglog(x, 3e3 * x**-0.25, "k-.", label="delta^-1/4")
    ax[0].set(xlabel="alpha_fold - alpha (absolute)", ylabel="pseudo-time steps",
              title=f"critical slowing down, n=2, N={N}, alpha_fold={af:.4f}")
    ax[0].legend(fontsize=6)
    ax[1].loglog(x, [lam[float(d)] for d in deltas], "o-", label=f"slope {lam_fit:.3f}")
    ax[1].set(xlabel="alpha_fold - alpha", ylabel="lowest eigenvalue (per length)",
              title="lowest stiffness ~ delta^(1/2)")
    ax[1].legend()
    fig.tight_layout()
    return {"n": n, "N": N, "alpha_fold_der": af, "alpha_fold_reference": first_fold(2).upper[0],
            "delta_kind": "absolute", "fit_range": "delta <= 0.1, converged runs", "exponents": fits,
            "min_eigenvalue_exponent": lam_fit, "max_iterations": max_it, "rows": rows}, fig


def sec_ramp_step(quick):
    """drod.ramp.run_ramp up past the last upper fold and back to 0, over the largest load step."""
    from drod.ramp import RampParams, expected_jumps, run_ramp

    # each run costs ~40-60 s (dominated by the bisection of every jump down to fold_tol), so the
    # full grid is kept to n = 2..4 and four steps spanning 2 .. 1000 (the quick grid adds 5, 50, 400)
    cases = {2: 250.0, 4: 1600.0} if quick else {2: 250.0, 3: 700.0, 4: 1600.0}
    steps = [5, 50, 400] if quick else [2, 20, 200, 1000]
    N = 100
    out = []
    for n, aend in cases.items():
        ref = full_ref(n)
        path = (0.0, aend, 0.0)
        exp = expected_jumps(path, ref.folds)
        for step in steps:
            t0 = time.perf_counter()
            res = run_ramp(n, N, RampParams(path=path, step=float(step)), allow_coarse=True)
            wall = time.perf_counter() - t0
            got = [(j.direction, j.alpha) for j in res.jumps]
            # DER folds sit O(h^2) from the reference's: measured 6e-4 relative at N = 100 (n = 2,
            # slowing.json), so 1 % tells a found fold from a neighbouring one (tightest pair of
            # n = 4: 3 % apart) - and from a step over a pair
            matched = len(got) == len(exp) and all(
                d == de and abs(a_ - ae) <= 0.01 * ae for (d, a_), (de, ae) in zip(got, exp))
            outcome = ("failed" if not res.success else "all_jumps_found" if matched
                       else "missed_jumps" if len(got) < len(exp) else "wrong_jumps")
            out.append({"n": n, "step": step, "N": N, "path": path, "status": res.status, "message": res.message,
                        "outcome": outcome, "expected": exp, "found": got, "relaxations": res.relaxations,
                        "iterations": res.iterations, "wall_s": wall,
                        "max_rel_error": max((abs(a_ - ae) / ae for (_, a_), (_, ae) in zip(got, exp)), default=None)})
            print(f"  ramp n={n} step={step}: {outcome}, {len(got)}/{len(exp)} jumps, {wall:.1f} s", flush=True)
    ns = list(cases)
    fig, ax = plt.subplots(figsize=(7, 4))
    cmap = {"all_jumps_found": COLORS["right"], "wrong_jumps": COLORS["wrong_branch"],
            "missed_jumps": "#9467bd", "failed": COLORS["diverged"]}
    for o in out:
        i, j = ns.index(o["n"]), steps.index(o["step"])
        ax.add_patch(plt.Rectangle((j - 0.5, i - 0.5), 1, 1, color=cmap[o["outcome"]]))
        ax.text(j, i, f"{len(o['found'])}/{len(o['expected'])}\n{o['relaxations']} rlx", ha="center",
                va="center", fontsize=6)
    ax.set_xlim(-0.5, len(steps) - 0.5)
    ax.set_ylim(-0.5, len(ns) - 0.5)
    ax.set_xticks(range(len(steps)), [str(x) for x in steps])
    ax.set_yticks(range(len(ns)), [str(n) for n in ns])
    ax.set(xlabel="ramp step (largest d alpha)", ylabel="n",
           title=f"drod.ramp up past the last fold and back, N={N}: jumps found / expected")
    ax.legend([plt.Rectangle((0, 0), 1, 1, color=c) for c in cmap.values()], list(cmap), fontsize=6,
              loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return {"runs": out}, fig


def sec_shooting(quick):
    n = 2
    ref = Ref.get(n, 1500.0) if not quick else Ref.get(n, 700.0)
    b = ref.b
    prm = ShootingParams()
    rows = []
    idx = [k for k in range(len(b)) if b.alpha[k] >= 5.0]
    idx = idx[:: max(1, len(idx) // (8 if quick else 20))]
    for k in idx:
        a, c = float(b.alpha[k]), float(b.clamp_curvature[k])
        t0 = time.perf_counter()
        F, dF, ok = shoot(n, a, c, params=prm)
        rs = {}
        for pert in (1e-8, 1e-3):
            r = solve_shooting(n, a, c * (1 + pert), params=prm)
            rs[f"{pert:g}"] = {"status": r.status, "residual": r.residual, "c_error_rel": abs(r.c - c) / abs(c),
                               "iterations": r.iterations}
        # collocation's residual at the same point: max |F| of the discrete equations (1)
        col = float(np.max(np.abs(ref.problem.residual(b.theta_nodes[k], a))))
        rows.append({"alpha": a, "c_ref": c, "residual_at_reference_c": abs(F), "sensitivity": abs(dF),
                     "wkb": math.exp(2 / 3 * math.sqrt(a)), "newton": rs, "collocation_residual": col,
                     "collocation_hamiltonian_spread": float(b.hamiltonian_spread[k]),
                     "wall_s": time.perf_counter() - t0})
        print(f"  shooting alpha={a:.0f}: S={abs(dF):.2e}, {rs['1e-08']['status']}/{rs['0.001']['status']}",
              flush=True)
    sel = [r for r in rows if r["alpha"] >= 200]
    slope = float(np.polyfit([math.sqrt(r["alpha"]) for r in sel], np.log([r["sensitivity"] for r in sel]), 1)[0]) \
        if len(sel) >= 3 else math.nan
    fails = {p: min([r["alpha"] for r in rows if r["newton"][p]["status"] != "converged"], default=None)
             for p in ("1e-08", "0.001")}
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    al = np.array([r["alpha"] for r in rows])
    ax[0].semilogy(al, [r["sensitivity"] for r in rows], "o-", ms=3, label=f"|d theta'(1)/d c| (fit slope in sqrt(alpha): {slope:.3f})")
    ax[0].semilogy(al, [r["wkb"] for r in rows], "k--", label="exp((2/3) sqrt(alpha))")
    ax[0].set(xlabel="alpha (along the n=2 branch)", ylabel="sensitivity", title="shooting conditioning")
    ax[0].legend(fontsize=7)
    for p, mk in (("1e-08", "o"), ("0.001", "s")):
        y = [r["newton"][p]["residual"] for r in rows]
        colr = ["g" if r["newton"][p]["status"] == "converged" else "r" for r in rows]
        ax[1].scatter(al, y, c=colr, marker=mk, s=14, label=f"shooting from c_ref (1 + {p})")
    ax[1].semilogy(al, [r["residual_at_reference_c"] for r in rows], "k-", lw=0.8,
                   label="shooting |F| at the collocation c")
    ax[1].semilogy(al, [max(r["collocation_residual"], 1e-16) for r in rows], "b-", lw=0.8,
                   label="collocation max residual")
    ax[1].axhline(prm.tol * 2 * math.pi * n, color="gray", ls=":", label="shooting tolerance")
    ax[1].set(yscale="log", xlabel="alpha", ylabel="|theta'(1) + 2 pi n|", title="green: converged, red: not")
    ax[1].legend(fontsize=6)
    fig.tight_layout()
    return {"n": n, "params": {"rtol": prm.rtol, "atol": prm.atol, "tol": prm.tol},
            "log_sensitivity_slope_in_sqrt_alpha": slope, "first_failure_alpha": fails, "rows": rows}, fig


def sec_natural(quick):
    # tip angle, not clamp curvature, on the y axis: the segments of n = 2's fold loop differ by
    # < 0.1 in theta'(0) but by ~1.5 rad in theta(1)
    cases = [(2, 400.0, [1.0, 5.0, 20.0])] if quick else [(2, 400.0, [0.5, 2.0, 5.0, 20.0]), (4, 2000.0, [2.0, 10.0])]
    out = []
    fig, axes = plt.subplots(2, len(cases), figsize=(6 * len(cases), 8.5), squeeze=False)
    for ax, zoom, (n, amax, steps) in zip(axes[0], axes[1], cases):
        ref = Ref._cache.get((n, amax, None)) or Ref.get(n, amax)
        b = ref.b
        ax.plot(b.alpha, b.tip_angle, "k-", lw=0.6, label="pseudo-arclength branch")
        st = b.stable
        ax.plot(np.where(st, b.alpha, np.nan), np.where(st, b.tip_angle, np.nan), "k-", lw=2)
        for f in ref.folds:
            ax.plot(f.alpha, f.tip_angle, "ko", ms=3)
        for step in steps:
            th = -2 * math.pi * n * b.grid.s
            a = 0.0
            pts = []
            fail = None
            jumps = []
            prev_seg = 0
            while a + step <= amax:
                a_new = a + step
                th_new = newton_fixed_p(ref.problem, th, a_new, tol=1e-9, max_iter=30)
                if th_new is None:
                    fail = a_new
                    break
                sol = R.Solution(n, a_new, th_new, b.grid)
                seg, d = None, math.inf
                for s_, c_ in ref.candidates(a_new):
                    dd = float(np.max(np.abs(c_.theta_nodes - th_new)))
                    if dd < d:
                        seg, d = s_, dd
                seg = seg if d < 1e-6 else None
                if seg != prev_seg:
                    jumps.append({"bracket": [a, a_new], "from_segment": prev_seg, "to_segment": seg,
                                  "to_stable": bool(sol.stable)})
                prev_seg = seg
                pts.append((a_new, sol.tip_angle, seg, bool(sol.stable)))
                th, a = th_new, a_new
            out.append({"n": n, "step": step, "newton_failed_at": fail, "jumps": jumps, "points": len(pts),
                        "reached": a, "upper_folds": ref.upper})
            ax.plot([p[0] for p in pts], [p[1] for p in pts], ".", ms=4, label=f"natural, d alpha={step}"
                    + (f" (Newton fails at {fail:g})" if fail else ""))
        ax.set(xlabel="alpha", ylabel="tip angle theta(1) [rad]", title=f"natural-parameter continuation, n={n}")
        ax.legend(fontsize=6)
        # zoom on the first fold pair: the loop is narrow (n = 2: 158.5 .. 180.5)
        lo, up = ref.folds[1].alpha, ref.folds[0].alpha
        for line in ax.get_lines():
            zoom.plot(*line.get_data(), line.get_linestyle() if line.get_linestyle() != "None" else "",
                      marker=line.get_marker(), ms=line.get_markersize(), lw=line.get_linewidth(),
                      color=line.get_color())
        cc = [f.tip_angle for f in ref.folds[:2]]
        pad = 0.5 * abs(cc[0] - cc[1]) + 0.2
        zoom.set(xlim=(lo - 0.15 * (up - lo) - 5, up + 0.15 * (up - lo) + 5),
                 ylim=(min(cc) - pad, max(cc) + pad), xlabel="alpha", ylabel="tip angle theta(1) [rad]",
                 title=f"zoom: first fold pair (upper {up:.2f}, lower {lo:.2f})")
    fig.tight_layout()
    return {"runs": out}, fig


def sec_unstable(quick):
    """Load applied at once from the rest shape, alpha across the fold region: which methods end
    on an UNSTABLE equilibrium (Newton can: it solves g = 0 without descending the energy)."""
    cases = {2: np.linspace(120, 260, 8 if quick else 29), 4: np.linspace(300, 1600, 6 if quick else 27)}
    if quick:
        cases.pop(4)
    N = 100
    cells = []
    for n, alphas in cases.items():
        ref = full_ref(n)
        tol = tol_for(n, N) if n in ERR_C else 0.05
        for method in METHODS:
            rs = relax_batch([RodProblem(n, float(a), N, allow_coarse=True) for a in alphas], params=RelaxParams(method=method))
            for a, r in zip(alphas, rs):
                c = classify(r, ref, "stable", tol)
                cells.append({"n": n, "alpha": float(a), "method": method, "start": "rest", **c})
        # start 0.01 rad (a smooth sin(pi s / 2) bump) off the UNSTABLE equilibrium of segment 1 -
        # what a ramp predictor overshooting a fold hands the solver
        lo, up = ref.folds[1].alpha, ref.folds[0].alpha
        a_uns = np.linspace(lo, up, 7 if quick else 12)[1:-1]
        s_edge = (np.arange(N) + 0.5) / N
        probs, keep = [], []
        for a in a_uns:
            sols = [sol for seg, sol in ref.candidates(float(a)) if seg == 1]
            if sols:
                probs.append(RodProblem(n, float(a), N, sols[0].theta(s_edge) + 0.01 * np.sin(0.5 * np.pi * s_edge), allow_coarse=True))
                keep.append(float(a))
        for method in METHODS:
            if not probs:
                break
            rs = relax_batch(probs, params=RelaxParams(method=method))
            for a, r in zip(keep, rs):
                c = classify(r, ref, "stable", tol)
                cells.append({"n": n, "alpha": a, "method": method, "start": "near_unstable", **c})
        print(f"  unstable n={n} done", flush=True)
    fig, axes = plt.subplots(len(cases), 1, figsize=(12, 2.2 * len(cases) + 1), squeeze=False)
    for ax, (n, alphas) in zip(axes[:, 0], cases.items()):
        ms = list(METHODS)
        w = alphas[1] - alphas[0]
        for c in cells:
            if c["n"] != n or c["start"] != "rest":
                continue
            i = ms.index(c["method"])
            ax.add_patch(plt.Rectangle((c["alpha"] - w / 2, i - 0.5), w, 1, color=COLORS[c["outcome"]]))
            seg = c.get("landed_segment")
            ax.text(c["alpha"], i, "-" if seg is None else str(seg), ha="center", va="center", fontsize=6)
        for f in full_ref(n).folds:
            ax.axvline(f.alpha, color="k", lw=0.6, ls="--" if f.kind == "upper" else ":")
        # near-unstable starts: one marker row per method above the map (o = stable end, x = unstable)
        for c in cells:
            if c["n"] != n or c["start"] != "near_unstable":
                continue
            i = ms.index(c["method"])
            ax.plot(c["alpha"], len(ms) + i * 0.6, "x" if c["outcome"] == "unstable_state" else "o",
                    color=COLORS[c["outcome"]], ms=5)
        ax.set_xlim(alphas[0] - w / 2, alphas[-1] + w / 2)
        ax.set_ylim(-0.5, len(ms) + 0.6 * len(ms))
        ax.set_yticks(list(range(len(ms))) + [len(ms) + 0.6 * i for i in range(len(ms))],
                      ms + [f"{m} (from unstable+0.01)" for m in ms], fontsize=6)
        ax.set(xlabel="alpha (load applied at once from the rest shape)",
               title=f"n={n}, N={N}: reached segment (number); folds dashed (upper) / dotted (lower)")
    axes[0, 0].legend([plt.Rectangle((0, 0), 1, 1, color=COLORS[o]) for o in OUTCOMES], OUTCOMES, fontsize=6,
                      loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    return {"N": N, "cells": cells}, fig


SECTIONS = {
    "reference_cost": sec_reference_cost,
    "der_error": sec_der_error,
    "dt_damping": sec_dt_damping,
    "n_N": sec_n_N,
    "fold_distance": sec_fold_distance,
    "slowing": sec_slowing,
    "ramp_step": sec_ramp_step,
    "shooting": sec_shooting,
    "natural": sec_natural,
    "unstable": sec_unstable,
}


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small grids: a smoke run of every section")
    ap.add_argument("--out", default="results/failure")
    ap.add_argument("--only", default="", help="comma-separated section names (default: all)")
    ap.add_argument("--big-n", action="store_true", help="reference_cost also for n = 7, 8 (slow)")
    args = ap.parse_args(argv)
    global BIG_N
    BIG_N = args.big_n
    names = [s for s in args.only.split(",") if s] or list(SECTIONS)
    for s in names:
        if s not in SECTIONS:
            ap.error(f"unknown section {s!r}; choose from {', '.join(SECTIONS)}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    relax(2, 10.0, 20)  # compile/load the Warp kernels outside any timing
    needs_c = {"dt_damping", "n_N", "fold_distance", "unstable"}
    if needs_c & set(names) and "der_error" not in names:
        names.insert(0, "der_error")
    summary = {}
    t_all = time.perf_counter()
    for s in [x for x in SECTIONS if x in names]:
        t0 = time.perf_counter()
        print(f"[{s}]", flush=True)
        data, fig = SECTIONS[s](args.quick)
        data = {"section": s, "quick": args.quick, "machine": machine(), "wall_s": time.perf_counter() - t0, **data}
        (out / f"{s}.json").write_text(json.dumps(_jsonable(data), indent=1))
        fig.savefig(out / f"{s}.png", dpi=110)
        plt.close(fig)
        summary[s] = data["wall_s"]
        print(f"[{s}] {data['wall_s']:.1f} s -> {out / s}.json/.png", flush=True)
    print(json.dumps({"sections_wall_s": summary, "total_s": time.perf_counter() - t_all}, indent=1))


if __name__ == "__main__":
    main()
