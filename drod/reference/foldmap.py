"""The fold map: every fold of the branch from the rest shape, followed through the (n, alpha) plane.

A fold of (1) (see :mod:`drod.reference.bvp`) at windings n is a point (theta, alpha) with
F(theta, alpha; n) = 0 and J = dF/dtheta singular. Folds therefore form curves in the (n, alpha)
plane; they are followed here by the generic engine :func:`drod.reference.continuation.continue_branch`
applied to the minimally augmented system (Govaerts, *Numerical Methods for Bifurcations of
Dynamical Equilibria*, SIAM 2000, ch. 4)

    G(theta, a; n) = [ F(theta, alpha; n) ; g(theta, alpha) ] = 0,    alpha = a * alpha_unit   (5)

where g is the last component of the bordered solve

    [ J  b ] [ v ]   [ 0 ]            [ J^T  c ] [ w ]   [ 0 ]
    [ c^T 0] [ g ] = [ 1 ] ,          [ b^T  0 ] [ h ] = [ 1 ]                              (6)

(g = 0 exactly where J is singular, as long as the bordered matrix is not). Its derivatives are
g_x = -w^T (dJ/dx) v; J depends on theta and alpha only through the diagonal alpha (1-s) sin theta
of the ODE rows, so

    g_theta_i = -w_i alpha (1 - s_i) cos(theta_i) v_i,   g_alpha = -sum_i w_i (1 - s_i) sin(theta_i) v_i

(interior rows i only), and g does not depend on n (n enters F only through theta'(1) = -2 pi n,
dF/dn = 2 pi e_M). The borders b, c are reset to the current left / right null vectors at the
start of each chunk of ``FoldMapParams.chunk_steps`` steps, so the bordered matrix stays well
conditioned however far the fold curve goes.

Kind. Near a fold the branch is alpha(sigma) = alpha_f - (q / 2) sigma^2 + ..., with

    q = w^T F_thetatheta[v, v] / (w^T F_alpha),   F_thetatheta[v, v]_i = alpha (1 - s_i) cos(theta_i) v_i^2   (7)

q > 0: upper fold (alpha local maximum, an up-ramp snaps there); q < 0: lower fold.

Cusps. A cusp is where a fold pair is born or dies: a fold of the fold curve in n, i.e. where the
n-component of the curve's tangent changes sign. The engine detects it as a fold of (5) in its
parameter n and locates it by its bracketed secant on the tangent's n-component (error
O(bracket^2) in n). At a cusp q = 0 (the two folds of the pair merge), which is reported as an
independent check (``Cusp.q_relative``). An "n minimum" of the curve is a birth (the pair exists
for n > n_cusp), an "n maximum" a death.

Fold order. Along the branch from the rest shape the tip angle theta(1) increases monotonically
(each snap unwinds a coil), so the folds at one n are ranked in branch order by their tip angle
(``fold_index`` 0 = the first fold met from the rest shape, always an upper fold); the tests hold
this against :func:`compute_branch`.

Guards. The engine's angle / distance / Newton guards apply, a cusp passed within one step is seen
(the tangent's n-component changes sign), and (5) has a ``monitor`` (:meth:`FoldSystem.monitor`,
the signed cusp residual, zero exactly at cusps) for the engine's tunnelling guard: a step over
two cusps at once (a swallowtail) sees the monitor keep its sign at both ends but miss its
extrapolation, and is refused, as a branch step over a fold pair is on the stability eigenvalue.
Every cusp is also confirmed by compute_branch either side, and the fold counts agree with
compute_branch in the tests.

Seeds. The curves are started from the folds of :func:`compute_branch` at a few n0 (the integers
in the window and its ends, ``FoldMapParams.seed_spacing``), each followed in both directions of n
until it leaves the window or closes on itself; a seed fold already on a traced curve is skipped.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Callable

import numpy as np

from drod.reference.bvp import (MAX_NODES, ChebyshevGrid, ReferenceParams, RodBVP, auto_nodes, compute_branch,
                                default_alpha_max, fold_pieces, nodes_needed)
from drod.reference.continuation import ContinuationParams, continue_branch, newton_fixed_p
from drod.blas import blas_threads as limit_blas  # its fields and arguments are named blas_threads
from drod.quantities import check_int, check_real
from drod.status import check_status, code_versions

__all__ = ["FoldMapParams", "FoldSystem", "FoldCurve", "Cusp", "FoldMap", "MapFold", "compute_fold_map", "trace_fold_curve",
           "seed_rule"]


def seed_rule(n: float) -> int:
    """The seed report's hypothesis: 2 (n - 1) folds for n windings (defined for integer n)."""
    return 2 * (int(round(n)) - 1)


@dataclasses.dataclass(frozen=True)
class FoldMapParams:
    """Numerics of the fold map (validated on construction)."""

    # Chebyshev intervals M for every curve; None = auto_nodes(n_hi, default_alpha_max(n_hi)) of
    # the window's top: the whole map on one grid, resolved (Chebyshev tail < 1e-12, see
    # auto_nodes) at the largest alpha any fold of the window reaches.
    n_nodes: int | None = None
    # Seeds: compute_branch at every multiple of seed_spacing inside (n_min, n_max) and at both
    # ends. A pair lives >= ~1.3 in n in every map measured (results/foldmap/README.md), so a
    # spacing of 1 meets every pair at least once.
    seed_spacing: float = 1.0
    # The curves are followed over [n_min - margin, n_max + margin] so that a cusp just outside the
    # window is still seen (and a fold near the edge is never cut by the domain test).
    margin: float = 0.05
    # Pseudo-arclength steps in the engine's W-norm (u = (theta, a), RMS over the M+2 entries, n
    # weighted by n_scale): a unit of n is ~5-6 long in it, so ds_max 0.25 keeps >= ~20 points
    # per unit of n (the plotted curves are smooth at that density; every point is an exact fold).
    ds: float = 0.02
    ds_max: float = 0.25
    ds_min: float = 1e-9
    # the change of n counting like an RMS change of 1 rad of theta: theta ~ -2 pi n s has RMS
    # 2 pi / sqrt(3) = 3.6 per unit n, so 0.28 weighs both alike.
    n_scale: float = 0.28
    # Borders b, c of (6) are reset after this many steps (cheap: one chunk restart = one Newton).
    chunk_steps: int = 25
    # Safety stop per traced direction.
    max_steps: int = 4000
    # Newton tolerance on the W-norm of the update. The round-off floor of (5)'s Newton update
    # is ~1e-9 (theta) / ~1e-8 (a) at M = 304 (the bordered solves add to the D2 floor of
    # ReferenceParams.newton_tol), so 1e-8: with quadratic convergence the error left is then
    # ~1e-16, and iterations do not run into the floor.
    newton_tol: float = 1e-8
    # Iterations: measured, a corrector of (5) takes 3-4 iterations down to that floor, so a step
    # needing <= 4 may grow (with the engine's default 3 the step never grew: 3x the points);
    # more than newton_max_iter and the step is rejected.
    newton_max_iter: int = 10
    newton_easy_iter: int = 4
    # Cusp location: relative arclength bracket of the engine's secant (n is quadratic in
    # arclength at a cusp: n exact to ~1e-16, far below the 1e-6 the issue asks).
    fold_tol: float = 1e-10
    # Cusp confirmation: compute_branch at n_cusp -/+ confirm_dn, counting folds within
    # confirm_window * alpha_cusp of the cusp's alpha. The pair's width grows like dn^(3/2):
    # 0.01 past a birth it is ~0.1-5 in alpha, resolved by the reference's steps.
    confirm_dn: float = 0.01
    confirm_window: float = 0.05
    # BLAS threads (1: fastest for these sizes, and results independent of the process setting).
    blas_threads: int = 1

    def __post_init__(self):
        check_int("n_nodes", self.n_nodes, low=8, high=2000, allow_none=True)
        for name in ("seed_spacing", "ds", "ds_max", "ds_min", "n_scale", "newton_tol", "fold_tol",
                     "confirm_dn", "confirm_window"):
            check_real(name, getattr(self, name), low=0.0)
        check_real("margin", self.margin, low=0.0, low_open=False)
        if not self.ds_min <= self.ds <= self.ds_max:
            raise ValueError(f"need ds_min <= ds <= ds_max, got {self.ds_min}, {self.ds}, {self.ds_max}")
        for name in ("chunk_steps", "max_steps", "blas_threads", "newton_max_iter", "newton_easy_iter"):
            check_int(name, getattr(self, name))


class FoldSystem:
    """The minimally augmented fold system (5)-(6) in the continuation protocol: u = (theta (M+1,),
    a) with alpha = a * alpha_unit, p = n. ``alpha_unit`` makes the one alpha entry weigh, in the
    engine's RMS norm over M+2 entries, like alpha / alpha_ref: alpha_unit = alpha_ref / sqrt(M+2)."""

    def __init__(self, grid: ChebyshevGrid, *, alpha_ref: float):
        self.grid = grid
        self.size = grid.m + 2
        self.alpha_unit = float(alpha_ref) / math.sqrt(self.size)
        self.one_minus_s = 1.0 - grid.s
        self.interior = np.zeros(grid.m + 1)
        self.interior[1:-1] = 1.0
        self._key = None
        self._cache = None
        self.b = self.c = None

    # --- packing -----------------------------------------------------------------------
    def pack(self, theta, alpha) -> np.ndarray:
        return np.concatenate([theta, [alpha / self.alpha_unit]])

    def unpack(self, u):
        return u[:-1], float(u[-1]) * self.alpha_unit

    # --- bordered solves ---------------------------------------------------------------
    def set_borders(self, u, n) -> None:
        """b, c := the current left / right null-vector estimates (normalised), so that (6) is
        well conditioned near this point."""
        th, alpha = self.unpack(u)
        J = RodBVP(n, self.grid).jacobian(th, alpha)
        if self.b is None:
            _, _, vt = np.linalg.svd(J)
            c = vt[-1]
            _, _, wt = np.linalg.svd(J.T)
            b = wt[-1]
        else:
            _, v, w, _ = self._solve(u, n)
            c, b = v, w
        self.c = c / np.linalg.norm(c)
        self.b = b / np.linalg.norm(b)
        self._key = None

    def _solve(self, u, n):
        key = (u.tobytes(), float(n))
        if self._key == key:
            return self._cache
        th, alpha = self.unpack(u)
        rod = RodBVP(n, self.grid)
        J = rod.jacobian(th, alpha)
        m1 = J.shape[0]
        A = np.zeros((m1 + 1, m1 + 1))
        A[:m1, :m1] = J
        A[:m1, m1] = self.b
        A[m1, :m1] = self.c
        e = np.zeros(m1 + 1)
        e[-1] = 1.0
        x = np.linalg.solve(A, e)
        y = np.linalg.solve(A.T, e)
        v, g, w = x[:m1], x[m1], y[:m1]
        self._key, self._cache = key, (rod, v, w, float(g))
        return self._cache

    # --- protocol ----------------------------------------------------------------------
    def residual(self, u, n):
        th, alpha = self.unpack(u)
        rod, _, _, g = self._solve(u, n)
        return np.concatenate([rod.residual(th, alpha), [g]])

    def jacobian(self, u, n):
        th, alpha = self.unpack(u)
        rod, v, w, _ = self._solve(u, n)
        m1 = th.size
        A = np.empty((m1 + 1, m1 + 1))
        A[:m1, :m1] = rod.jacobian(th, alpha)
        A[:m1, m1] = rod.jacobian_p(th, alpha) * self.alpha_unit
        oms = self.one_minus_s * self.interior
        A[m1, :m1] = -w * alpha * oms * np.cos(th) * v
        A[m1, m1] = -float(np.sum(w * oms * np.sin(th) * v)) * self.alpha_unit
        return A

    def residual_floor(self, u, n) -> float:
        """Round-off level of max|G| (the engine accepts a stalled Newton below it): the rod rows'
        (RodBVP.residual_floor: D2 acting on theta); the fold row g is O(1) and far below that."""
        th, alpha = self.unpack(u)
        return RodBVP(n, self.grid).residual_floor(th, alpha)

    def jacobian_p(self, u, n):
        th, alpha = self.unpack(u)
        rod = RodBVP(n, self.grid)
        return np.concatenate([rod.jacobian_n(th, alpha), [0.0]])

    def monitor(self, u, n) -> float:
        """The engine's tunnelling monitor (guard (G) of drod.reference.continuation): the cusp
        residual of :meth:`curvature_q` signed by w.F_alpha, i.e. q |w.F_alpha| / (|w| |F_tt[v,v]|).
        It vanishes exactly at cusps (q = 0, the folds of (5) in n), is O(1) at regular folds,
        and does not depend on the signs or scales of the null vectors v, w (so not on the
        borders either): a step over two cusps at once would see it keep its sign at both ends
        while the extrapolation from the last two points does not."""
        q, rel = self.curvature_q(u, n)
        return math.copysign(abs(rel), q)  # = rel sign(w.F_alpha), as q = w.F_tt[v,v] / w.F_alpha

    # --- fold properties ---------------------------------------------------------------
    def curvature_q(self, u, n) -> tuple[float, float]:
        """(q, cosine): q of (7) (its sign gives the fold's kind) and the scale-free cusp residual
        w.F_tt[v,v] / (|w| |F_tt[v,v]|) (0 at a cusp, order 1 at a regular fold)."""
        th, alpha = self.unpack(u)
        rod, v, w, _ = self._solve(u, n)
        ftt = alpha * self.one_minus_s * self.interior * np.cos(th) * v * v
        fa = rod.jacobian_p(th, alpha)
        den = float(w @ fa)
        q = float(w @ ftt) / den
        rel = float(w @ ftt) / (np.linalg.norm(w) * np.linalg.norm(ftt))
        return q, rel


@dataclasses.dataclass(frozen=True, eq=False)
class Cusp:
    """A cusp of a fold curve: (n, alpha), ``kind`` "birth" (a pair exists for n > n_cusp) or
    "death"; ``q_relative``: the cosine w.F_tt[v,v] / (|w| |F_tt[v,v]|) at the cusp (0 at an
    exact cusp, (7)); ``located``: the engine's secant locator converged (else n is only
    bracketed); ``confirmed`` and the fold counts near alpha found by compute_branch at
    n -/+ dn (``folds_below`` / ``folds_above``), None until confirmed. ``status`` / ``success`` /
    ``message`` (drod.status.CUSP) say both flags in the result vocabulary."""

    n: float
    alpha: float
    kind: str
    curve: int
    tip_angle: float
    q_relative: float
    located: bool
    confirm_dn: float | None = None
    folds_below: list | None = None  # fold alphas within the window at n - dn
    folds_above: list | None = None  # ... at n + dn
    confirmed: bool | None = None

    @property
    def status(self) -> str:
        """drod.status.CUSP: "unlocated" (the locator's own flag), else "confirmed" / "refuted" /
        "unconfirmed" from ``confirmed`` (True / False / None)."""
        if not self.located:
            return "unlocated"
        return {True: "confirmed", False: "refuted"}.get(self.confirmed, "unconfirmed")

    @property
    def success(self) -> bool:
        return self.status == "confirmed"

    @property
    def message(self) -> str:
        where = f"cusp ({self.kind}) at n = {self.n:.9g}, alpha = {self.alpha:.6g}"
        return {"unlocated": f"{where}: only bracketed (the secant locator did not converge)",
                "confirmed": f"{where}: confirmed by compute_branch at n -/+ {self.confirm_dn}",
                "refuted": (f"{where}: NOT confirmed by compute_branch at n -/+ {self.confirm_dn} (folds "
                            f"{self.folds_below} below, {self.folds_above} above)"),
                "unconfirmed": f"{where}: not confirmed (no check run, or a check branch failed)"}[self.status]

    def to_json(self) -> dict:
        return {"n": self.n, "alpha": self.alpha, "kind": self.kind, "curve": self.curve,
                "tip_angle": self.tip_angle, "q_relative": self.q_relative, "located": self.located,
                "confirm_dn": self.confirm_dn, "folds_below": self.folds_below,
                "folds_above": self.folds_above, "confirmed": self.confirmed}

    @classmethod
    def from_json(cls, d: dict) -> "Cusp":
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True, eq=False)
class FoldCurve:
    """One fold curve in curve order: K points, arrays (K,); ``theta`` (K, M+1). ``is_cusp``
    marks the located cusps (inserted in order). ``closed``: the curve returned to its start
    (a loop born and dying inside the window). ``status``: "ok" or why a direction stopped."""

    index: int
    n: np.ndarray
    alpha: np.ndarray
    kind: np.ndarray  # "upper" / "lower" per point (q of (7)); "cusp" at a cusp
    tip_angle: np.ndarray
    clamp_curvature: np.ndarray
    is_cusp: np.ndarray
    theta: np.ndarray = dataclasses.field(repr=False)
    closed: bool = False
    status: str = "ok"  # drod.status.FOLD_CURVE: "ok", "seed_failed", "failed"
    seed: tuple[float, float] = (math.nan, math.nan)  # (n0, alpha0) of the seed fold
    message: str = ""
    # per point (K,): False where a cusp's locator did not converge (None: every point located)
    located: np.ndarray | None = dataclasses.field(default=None, repr=False)

    @property
    def success(self) -> bool:
        return self.status == "ok"

    def cusp_located(self, k: int) -> bool:
        """Whether the cusp at curve point ``k`` was located (not only bracketed)."""
        return True if self.located is None else bool(self.located[k])

    def pieces(self) -> list[tuple[int, int]]:
        """Index ranges [i, j] (inclusive) on which n is monotonic: split at cusps (and, for a
        closed curve, the wrap-around joins the last piece to the first)."""
        cuts = [0] + [k for k in range(1, len(self.n) - 1) if self.is_cusp[k]] + [len(self.n) - 1]
        return [(cuts[i], cuts[i + 1]) for i in range(len(cuts) - 1)]

    def crossings(self, n: float) -> list[tuple[float, float, str, np.ndarray, int]]:
        """Every point of the curve at windings ``n``, linearly interpolated between the bracketing
        points: (alpha, tip_angle, kind, theta guess (M+1,), index of the bracketing curve point
        nearer in n). Exactly one per monotonic piece whose open n-range holds n."""
        out = []
        for i, j in self.pieces():
            seg = self.n[i:j + 1]
            lo, hi = float(seg.min()), float(seg.max())
            if not lo < n < hi:
                continue
            inc = seg[-1] > seg[0]
            ns = seg if inc else seg[::-1]
            k = int(np.searchsorted(ns, n))
            k = min(max(k, 1), ns.size - 1)
            if not inc:
                ka, kb = j - (k - 1), j - k  # indices in the curve
            else:
                ka, kb = i + k - 1, i + k
            na, nb = self.n[ka], self.n[kb]
            lam = 0.0 if nb == na else (n - na) / (nb - na)
            kind = self.kind[ka] if self.kind[ka] != "cusp" else self.kind[kb]
            near = ka if lam <= 0.5 else kb
            out.append(((1 - lam) * self.alpha[ka] + lam * self.alpha[kb],
                        (1 - lam) * self.tip_angle[ka] + lam * self.tip_angle[kb], str(kind),
                        (1 - lam) * self.theta[ka] + lam * self.theta[kb], near))
        return out

    def to_npz(self, path) -> None:
        np.savez(path, index=self.index, n=self.n, alpha=self.alpha, kind=self.kind.astype("U5"),
                 tip_angle=self.tip_angle, clamp_curvature=self.clamp_curvature, is_cusp=self.is_cusp,
                 theta=self.theta, closed=self.closed, status=self.status, seed=np.array(self.seed),
                 message=self.message,
                 located=np.ones(len(self.n), bool) if self.located is None else self.located)

    @classmethod
    def from_npz(cls, path) -> "FoldCurve":
        z = np.load(path)
        return cls(index=int(z["index"]), n=z["n"], alpha=z["alpha"], kind=z["kind"].astype(str),
                   tip_angle=z["tip_angle"], clamp_curvature=z["clamp_curvature"], is_cusp=z["is_cusp"],
                   theta=z["theta"], closed=bool(z["closed"]), status=str(z["status"]),
                   seed=tuple(float(x) for x in z["seed"]),
                   message=str(z["message"]) if "message" in z else "",
                   located=z["located"] if "located" in z else None)


@dataclasses.dataclass(frozen=True, eq=False)
class MapFold:
    """A fold at one n read off the map: alpha, kind, ``fold_index`` (branch order), tip angle,
    the curve it lies on, and whether the Newton refinement converged."""

    n: float
    alpha: float
    kind: str
    fold_index: int
    tip_angle: float
    curve: int
    refined: bool


@dataclasses.dataclass(frozen=True, eq=False)
class FoldMap:
    """The fold map over [n_min, n_max]: fold curves, cusps, and the grid they live on; ``status`` /
    ``success`` / ``message`` (drod.status.FOLD_MAP) from its cusps' flags."""

    n_min: float
    n_max: float
    n_nodes: int
    curves: list[FoldCurve]
    cusps: list[Cusp]
    seeds: dict  # n0 -> number of folds compute_branch found there
    alpha_ref: float

    @property
    def grid(self) -> ChebyshevGrid:
        return ChebyshevGrid.get(self.n_nodes)

    @property
    def status(self) -> str:
        """drod.status.FOLD_MAP: "unlocated" if a cusp was only bracketed, else "refuted" if a
        confirmation failed, "unconfirmed" if a cusp was not confirmed (confirm=False, or its
        check branch failed), else "complete"."""
        st = {c.status for c in self.cusps}
        for bad in ("unlocated", "refuted", "unconfirmed"):
            if bad in st:
                return bad
        return "complete"

    @property
    def success(self) -> bool:
        return self.status == "complete"

    @property
    def message(self) -> str:
        bad = [c for c in self.cusps if not c.success]
        head = (f"{len(self.curves)} fold curves, {len(self.cusps)} cusps over n in [{self.n_min:g}, {self.n_max:g}]")
        return head if not bad else f"{head}; {len(bad)} cusp(s) not confirmed, first: {bad[0].message}"

    def fold_count(self, n: float) -> int:
        """Number of folds of the branch from the rest shape at windings ``n`` (not at a cusp)."""
        return sum(len(c.crossings(float(n))) for c in self.curves)

    def folds_at(self, n: float, *, refine: bool = True) -> list[MapFold]:
        """The folds at windings ``n`` in branch order (``fold_index`` 0 first), each refined by
        Newton on (5) at fixed n from the curve's interpolation (``refine=False``: interpolated)."""
        n = float(n)
        raw = []
        system = FoldSystem(self.grid, alpha_ref=self.alpha_ref)
        with limit_blas(1):
            for c in self.curves:
                for alpha, tip, kind, th, near in c.crossings(n):
                    ok = False
                    if refine:
                        u = _walk_to(system, c, near, n)
                        if u is not None:
                            th, alpha = system.unpack(u)
                            q, _ = system.curvature_q(u, n)
                            kind, tip, ok = ("upper" if q > 0 else "lower"), float(th[-1]), True
                    raw.append((tip, float(alpha), kind, c.index, ok))
        raw.sort()
        return [MapFold(n, a, k, i, t, ci, ok) for i, (t, a, k, ci, ok) in enumerate(raw)]

    def stable_count(self, n: float, alpha: np.ndarray) -> np.ndarray:
        """Number of coexisting stable states at (n, alpha) for an array of alpha: stable piece 0
        is [0, U_0], piece k is [L_k, U_k] between the k-th lower and upper fold in branch order,
        the last [L_last, inf) (folds interpolated along the curves)."""
        folds = self.folds_at(n, refine=False)
        alpha = np.asarray(alpha, float)
        count = np.zeros(alpha.shape, int)
        for _, lo, hi in fold_pieces(folds):
            count += (alpha >= (0.0 if lo is None else lo.alpha)) & (alpha <= (math.inf if hi is None else hi.alpha))
        return count

    def rows(self) -> list[dict]:
        """folds_vs_n.csv rows: one per curve point (cusps included), in curve order."""
        out = []
        for c in self.curves:
            for k in range(len(c.n)):
                n = float(c.n[k])
                tip = float(c.tip_angle[k])
                # branch order at this n: how many other folds have a lower tip angle
                below = 0
                for d in self.curves:
                    for _, t, _, _, _ in d.crossings(n):
                        if d.index == c.index and abs(t - tip) < 1e-9:
                            continue
                        below += t < tip
                out.append({"n": n, "alpha": float(c.alpha[k]), "kind": str(c.kind[k]),
                            "fold_index": below, "curve": c.index, "point": k, "tip_angle": tip,
                            "clamp_curvature": float(c.clamp_curvature[k])})
        return out


# ------------------------------------------------------------------------------------------
# tracing


def _walk_to(system: FoldSystem, curve: FoldCurve, k: int, n: float, *, substeps: int = 4,
             max_substeps: int = 256):
    """The fold of ``curve`` at windings ``n`` exactly: natural continuation of (5) in n from curve
    point ``k`` (same monotonic piece) in ``substeps`` equal steps with a secant predictor, the
    steps doubled on a Newton failure (the fold system is singular at a cusp, so a point close to
    one needs short steps). Newton as the engine's (W-norm floor ~1e-9, see newton_tol). Returns
    u (M+2,) or None."""
    n0 = float(curve.n[k])
    u_start = system.pack(curve.theta[k], curve.alpha[k])
    if n0 == n:
        return u_start
    while substeps <= max_substeps:
        u, u_prev, ok = u_start.copy(), None, True
        system.b = None
        system.set_borders(u, n0)
        for j in range(1, substeps + 1):
            nj = n0 + (n - n0) * j / substeps
            guess = u if u_prev is None else 2 * u - u_prev
            new = newton_fixed_p(system, guess, nj, tol=1e-10, max_iter=20)
            if new is None:
                ok = False
                break
            u_prev, u = u, new
            system.set_borders(u, nj)
        if ok:
            return u
        substeps *= 2
    return None


def _continuation_params(prm: FoldMapParams, ds, n_lo, n_hi, steps) -> ContinuationParams:
    return ContinuationParams(ds=ds, ds_min=prm.ds_min, ds_max=prm.ds_max, p_min=n_lo, p_max=n_hi,
                              max_steps=steps, u_weight=1.0, p_scale=prm.n_scale,
                              newton_tol=prm.newton_tol, newton_max_iter=prm.newton_max_iter,
                              newton_easy_iter=prm.newton_easy_iter, fold_tol=prm.fold_tol)


def _trace_direction(system: FoldSystem, u0, n0, sign, prm, n_lo, n_hi, alpha_cap):
    """Follow the fold curve from (u0, n0) with the n-tangent's sign ``sign`` until it leaves
    [n_lo, n_hi] or alpha leaves (0, alpha_cap) or it closes on its start. Returns (points
    [(u, n, is_cusp, located)], status, closed)."""
    pts = [(u0.copy(), float(n0), False, True)]
    ds = prm.ds
    u, n, t_sign = u0, float(n0), sign
    steps = 0
    cusps_seen = 0
    a0 = system.unpack(u0)[1]
    while steps < prm.max_steps:
        system.b = None if steps == 0 else system.b
        system.set_borders(u, n)
        last_ds = [ds]

        def obs(event, info):
            if event == "step":
                last_ds[0] = info["ds"]

        res = continue_branch(system, u, n, params=_continuation_params(
            prm, t_sign * ds, n_lo, n_hi, prm.chunk_steps), observer=obs)
        if not res.points:
            return pts, f"start_failed: {res.message}", False
        folds = {f.index: f for f in res.folds}
        new = []
        for k in range(1, len(res.points)):
            f = folds.get(k - 1)
            if f is not None:
                new.append((f.point.u.copy(), float(f.point.p), True, f.located))
            new.append((res.points[k].u.copy(), float(res.points[k].p), False, True))
        # closure: back at the start (n0, alpha0) after turning at >= 2 cusps
        closed_at = None
        prev = pts[-1]
        for idx, q in enumerate(new):
            if q[2]:
                cusps_seen += 1
            elif cusps_seen >= 2 and (prev[1] - n0) * (q[1] - n0) <= 0 and prev[1] != q[1]:
                lam = (n0 - prev[1]) / (q[1] - prev[1])
                a = (1 - lam) * system.unpack(prev[0])[1] + lam * system.unpack(q[0])[1]
                if abs(a - a0) < 1e-3 * a0:
                    closed_at = idx
                    break
            prev = q
        if closed_at is not None:
            pts.extend(new[:closed_at])
            return pts, "ok", True
        pts.extend(new)
        steps += len(res.points) - 1
        last = res.points[-1]
        u, n = last.u, last.p
        alpha = system.unpack(u)[1]
        if res.status == "left_domain":
            return pts, "ok", False
        if not (0 < alpha < alpha_cap):
            return pts, f"alpha = {alpha:.6g} left (0, {alpha_cap:.6g})", False
        if res.status != "max_steps":
            return pts, f"{res.status}: {res.message}", False
        t_sign = 1.0 if last.t_p > 0 else -1.0
        ds = min(abs(last_ds[0]) * 1.0, prm.ds_max)
    return pts, f"max_steps ({prm.max_steps})", False


def _make_curve(index, system: FoldSystem, pts, closed, status, seed) -> FoldCurve:
    """The curve of traced points [(u, n, is_cusp, located)]; ``status`` "ok" or a reason (then the
    curve's status is "failed", or "seed_failed", and the reason its message)."""
    message = "" if status == "ok" else status
    if status not in ("ok", "seed_failed"):
        status = "failed"
    K = len(pts)
    m1 = system.grid.m + 1
    theta = np.empty((K, m1))
    n = np.empty(K)
    alpha = np.empty(K)
    kind = np.empty(K, dtype="U5")
    is_cusp = np.zeros(K, bool)
    cc = np.empty(K)
    D0 = system.grid.D[0]
    system.b = None  # first point: null vectors by SVD
    located = np.array([bool(p[3]) for p in pts], bool)
    for k, (u, nk, cusp, _) in enumerate(pts):
        th, a = system.unpack(u)
        theta[k], n[k], alpha[k] = th, nk, a
        is_cusp[k] = cusp
        cc[k] = float(D0 @ th)
        # borders from the previous point's null vectors: cheap, and (6) stays well conditioned
        system.set_borders(u, nk)
        if cusp:
            kind[k] = "cusp"
        else:
            q, _ = system.curvature_q(u, nk)
            kind[k] = "upper" if q > 0 else "lower"
    check_status("fold_curve", status)
    return FoldCurve(index=index, n=n, alpha=alpha, kind=kind, tip_angle=theta[:, -1].copy(),
                     clamp_curvature=cc, is_cusp=is_cusp, theta=theta, closed=closed, status=status,
                     seed=seed, message=message or ("seed Newton on (5) failed" if status == "seed_failed" else ""),
                     located=located)


def trace_fold_curve(grid: ChebyshevGrid, theta0, alpha0, n0, *, index=0, alpha_ref, n_lo, n_hi,
                     alpha_cap, params: FoldMapParams | None = None) -> FoldCurve:
    """Follow the fold curve through the fold (theta0 (M+1,) on ``grid``, alpha0) at n0 in both
    directions of n over [n_lo, n_hi]. Returns the :class:`FoldCurve` in curve order."""
    prm = params if params is not None else FoldMapParams()
    system = FoldSystem(grid, alpha_ref=alpha_ref)
    u0 = system.pack(np.asarray(theta0, float), float(alpha0))
    try:
        return _trace_fold_curve(system, u0, alpha0, n0, index, n_lo, n_hi, alpha_cap, prm)
    except np.linalg.LinAlgError as exc:  # a singular bordered system (6) outside the engine
        th, a = system.unpack(u0)
        one = lambda v: np.array([v], float)  # noqa: E731
        return FoldCurve(index=index, n=one(n0), alpha=one(a), kind=np.array([""], dtype="U5"),
                         tip_angle=one(th[-1]), clamp_curvature=one(grid.D[0] @ th), is_cusp=np.zeros(1, bool),
                         theta=th[None, :].copy(), closed=False, status="failed", seed=(float(n0), float(alpha0)),
                         message=f"the bordered fold system (6) is singular: {exc}", located=np.ones(1, bool))


def _trace_fold_curve(system, u0, alpha0, n0, index, n_lo, n_hi, alpha_cap, prm) -> FoldCurve:
    with limit_blas(prm.blas_threads):
        system.b = None
        system.set_borders(u0, n0)
        u = newton_fixed_p(system, u0, n0, tol=1e-11, max_iter=30)
        if u is None:
            return _make_curve(index, system, [(u0, n0, False, False)], False, "seed_failed",
                               (float(n0), float(alpha0)))
        fwd, st1, closed = _trace_direction(system, u, n0, 1.0, prm, n_lo, n_hi, alpha_cap)
        if closed:
            pts, status = fwd, st1
        else:
            bwd, st2, _ = _trace_direction(system, u, n0, -1.0, prm, n_lo, n_hi, alpha_cap)
            pts = bwd[::-1][:-1] + fwd
            status = "ok" if st1 == st2 == "ok" else f"forward: {st1}; backward: {st2}"
        return _make_curve(index, system, pts, closed, status, (float(n0), float(alpha0)))


# ------------------------------------------------------------------------------------------
# the map


def _seed_ns(n_min, n_max, spacing) -> list[float]:
    ks = range(math.floor(n_min / spacing) + 1, math.ceil(n_max / spacing))
    inner = [k * spacing for k in ks if n_min < k * spacing < n_max]
    return sorted(set([float(n_max)] + [float(x) for x in inner] + [float(n_min)]), reverse=True)


def _on_curve(curve: FoldCurve, n0, alpha0, tip0) -> bool:
    """Whether the fold (n0, alpha0, tip0) lies on ``curve`` (interpolated: 2 % in alpha, 0.5 rad
    in tip angle; folds of different curves at one n differ by >= ~1.5 rad in tip angle)."""
    for a, t, _, _, _ in curve.crossings(n0):
        if abs(a - alpha0) < 0.02 * alpha0 and abs(t - tip0) < 0.5:
            return True
    # the seed may be a curve's end point (n0 at the window's edge) or its start
    for k in range(len(curve.n)):
        if abs(curve.n[k] - n0) < 1e-9 and abs(curve.alpha[k] - alpha0) < 1e-6 * alpha0:
            return True
    return False


def _seed_task(n0: float, blas_threads: int) -> dict:
    """compute_branch's folds at n0 (run in a worker): arrays of alpha, tip angle, kind, theta."""
    br = compute_branch(n0, alpha_max=default_alpha_max(n0),
                        params=ReferenceParams(blas_threads=blas_threads))
    if not br.success:
        raise RuntimeError(f"seed branch at n = {n0:g} failed: {br.message}")
    m1 = br.grid.m + 1
    return {"m": br.grid.m, "alpha": np.array([f.alpha for f in br.folds]),
            "tip": np.array([f.tip_angle for f in br.folds]),
            "kind": np.array([f.kind for f in br.folds], dtype="U5"),
            "theta": np.array([f.solution.theta_nodes for f in br.folds]).reshape(len(br.folds), m1)}


def _trace_task(m, seed_m, seed_theta, alpha0, n0, alpha_ref, n_lo, n_hi, alpha_cap, prm) -> FoldCurve:
    grid = ChebyshevGrid.get(m)
    th = ChebyshevGrid.get(seed_m).interpolant(seed_theta)(grid.s)
    return trace_fold_curve(grid, th, alpha0, n0, alpha_ref=alpha_ref, n_lo=n_lo, n_hi=n_hi,
                            alpha_cap=alpha_cap, params=prm)


def _confirm_task(cusp: Cusp, dn: float, window: float, blas_threads: int) -> Cusp:
    """compute_branch at n -/+ dn: the folds within window * alpha of the cusp; a birth needs
    none below and a pair (upper + lower) above, a death the reverse."""
    res = []
    for n in (cusp.n - dn, cusp.n + dn):
        amax = min(default_alpha_max(n), cusp.alpha * (1 + 2 * window))
        br = compute_branch(n, alpha_max=amax, params=ReferenceParams(blas_threads=blas_threads))
        near = [float(f.alpha) for f in br.folds if abs(f.alpha - cusp.alpha) <= window * cusp.alpha] \
            if br.success else None
        res.append(near)
    below, above = res
    ok = None
    if below is not None and above is not None:
        pair_side, empty_side = (above, below) if cusp.kind == "birth" else (below, above)
        ok = len(pair_side) == 2 and len(empty_side) == 0
    return dataclasses.replace(cusp, confirm_dn=dn, folds_below=below, folds_above=above, confirmed=ok)


class _Inline:
    """A stand-in for a process pool with one worker: runs each task when its result is asked."""

    class _Future:
        def __init__(self, fn, args):
            self.fn, self.args = fn, args

        def result(self):
            return self.fn(*self.args)

    def submit(self, fn, *args):
        return self._Future(fn, args)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _worker_init(parent_pid: int) -> None:
    """Start of each worker process: Ctrl-C is the main process's to handle (the terminal sends
    SIGINT to the whole process group; a worker would print its own traceback), and a worker
    must not outlive its parent (kill -9 of the main process): on Linux the kernel sends it
    SIGKILL when the parent dies (prctl PR_SET_PDEATHSIG), elsewhere a thread polls the parent."""
    import os
    import signal
    import sys

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1  # linux/prctl.h
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):  # no prctl in this libc: fall back to polling below
            pass
        else:
            if os.getppid() != parent_pid:  # the parent died before prctl took effect
                os._exit(1)
            return
    import threading
    import time

    def watch():
        while os.getppid() == parent_pid:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()


class _Pool:
    """A process pool of ``workers`` (concurrent.futures, whose futures raise BrokenProcessPool if
    a worker dies, e.g. of the OOM killer) started with :func:`_worker_init`. Leaving the block by
    an exception (a failed task, Ctrl-C) cancels the pending tasks and kills the running ones at
    once, instead of waiting for every task submitted (a failed seed at n = 1000 used to wait
    for all the others: 46 s)."""

    def __init__(self, workers: int):
        import os
        from concurrent.futures import ProcessPoolExecutor

        self._ex = ProcessPoolExecutor(max_workers=workers, initializer=_worker_init, initargs=(os.getpid(),))

    def submit(self, fn, *args):
        return self._ex.submit(fn, *args)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc):
        if exc_type is None:
            self._ex.shutdown(wait=True)
            return False
        # the executor's own table of its processes: it has no public way to stop running tasks
        procs = list((getattr(self._ex, "_processes", None) or {}).values())
        self._ex.shutdown(wait=False, cancel_futures=True)
        for p in procs:
            p.kill()
        for p in procs:
            p.join()
        return False


def compute_fold_map(n_min: float, n_max: float, *, params: FoldMapParams | None = None,
                     store: str | Path | None = None, confirm: bool = True, workers: int = 1,
                     observer: Callable[[str, dict], None] | None = None) -> FoldMap:
    """The fold map over windings [n_min, n_max] (0 < n_min < n_max).

    Seeds compute_branch at n_max, the multiples of ``params.seed_spacing`` inside and n_min,
    follows each fold not yet on a traced curve in both directions of n, locates every cusp and
    (``confirm``) checks it by compute_branch either side. ``workers`` > 1 runs seeds, curves and
    confirmations in that many processes (same results: every task is deterministic and the
    curves are numbered by seed, not by completion). ``store``: a directory in which every seed,
    curve and confirmed cusp is written as soon as it is obtained and read back on a re-run
    (resume). ``observer(event, info)`` gets "seed", "curve" and "cusp" events. Raises
    RuntimeError if a seed branch or a curve fails (never returns a partial map silently).
    """
    for name, v in (("n_min", n_min), ("n_max", n_max)):
        if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) \
                or not (0 < float(v) < math.inf):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    n_min, n_max = float(n_min), float(n_max)
    if not n_min < n_max:
        raise ValueError(f"need n_min < n_max, got {n_min:g}, {n_max:g}")
    prm = params if params is not None else FoldMapParams()
    if not isinstance(prm, FoldMapParams):
        raise ValueError(f"params must be a FoldMapParams, got {type(prm).__name__}")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    # every seed branch uses compute_branch's default resolution: the one at n_max is refused
    # there, so refuse the map before any work instead of after the seeds below it
    if nodes_needed(n_max, default_alpha_max(n_max)) > MAX_NODES:
        raise ValueError(f"n_max = {n_max:g} needs ~{nodes_needed(n_max, default_alpha_max(n_max))} Chebyshev "
                         f"intervals for its seed branch (up to 25 n^3), above the cap {MAX_NODES}: lower n_max")
    notify = observer if observer is not None else (lambda e, i: None)
    store = Path(store) if store is not None else None
    if store is not None:
        store.mkdir(parents=True, exist_ok=True)
        versions = code_versions()
        meta = {"n_min": n_min, "n_max": n_max, "params": dataclasses.asdict(prm), "versions": versions}
        mf = store / "meta.json"
        if mf.exists():
            try:
                theirs = json.loads(mf.read_text())
            except (UnicodeDecodeError, ValueError):
                raise ValueError(f"{mf} is not a fold-map store's meta.json; use another directory") from None
            if not isinstance(theirs, dict):
                raise ValueError(f"{mf} is not a fold-map store's meta.json; use another directory")
            if theirs.get("versions") != versions:
                said = ", ".join(f"{k} {v}" for k, v in sorted(theirs["versions"].items())) \
                    if isinstance(theirs.get("versions"), dict) else "a drod that recorded no versions"
                raise ValueError(
                    f"{store} was written by {said}, this is {', '.join(f'{k} {v}' for k, v in sorted(versions.items()))}: "
                    "its seeds and curves need not be this code's; remove it (drod folds: run without --resume)")
            if theirs != json.loads(json.dumps(meta)):
                raise ValueError(f"{store} holds a map with other settings ({mf}); use another directory")
        mf.write_text(json.dumps(meta, indent=1) + "\n")
    n_lo, n_hi = max(n_min - prm.margin, 1e-3), n_max + prm.margin
    m = prm.n_nodes if prm.n_nodes is not None else auto_nodes(n_hi, default_alpha_max(n_hi))
    grid = ChebyshevGrid.get(m)
    alpha_ref = default_alpha_max(n_hi) / (2 * math.pi * n_hi)  # as compute_branch's alpha_scale
    alpha_cap = 2.0 * default_alpha_max(n_hi)  # every fold of the window lies below 25 n^3

    if workers > 1:
        pool_cm = _Pool(workers)
    else:
        pool_cm = _Inline()

    def seed_file(n0):
        return store / f"seed-n{n0!r}.npz" if store is not None else None

    def curve_file(n0, k):
        return store / f"curve-n{n0!r}-f{k:02d}.npz" if store is not None else None

    curves: list[FoldCurve] = []
    seeds: dict[float, int] = {}
    with pool_cm as pool, limit_blas(prm.blas_threads):
        seed_jobs = {}
        for n0 in _seed_ns(n_min, n_max, prm.seed_spacing):
            f = seed_file(n0)
            seed_jobs[n0] = None if f is not None and f.exists() else pool.submit(_seed_task, n0, prm.blas_threads)
        for n0, job in seed_jobs.items():  # descending n
            if job is None:
                z = dict(np.load(seed_file(n0)))
            else:
                z = job.result()
                if store is not None:
                    np.savez(seed_file(n0), **z)
            seeds[n0] = int(z["alpha"].size)
            notify("seed", {"n": n0, "folds": seeds[n0]})
            todo = list(range(z["alpha"].size))
            while todo:
                todo = [k for k in todo
                        if not any(_on_curve(c, n0, z["alpha"][k], z["tip"][k]) for c in curves)]
                if not todo:
                    break
                # one wave: the upper folds (the lower fold of a pair usually lies on its upper
                # fold's curve, so tracing both at once would do the work twice)
                wave = [k for k in todo if z["kind"][k] == "upper"] or todo
                jobs = {}
                for k in wave:
                    cf = curve_file(n0, k)
                    jobs[k] = None if cf is not None and cf.exists() else pool.submit(
                        _trace_task, m, int(z["m"]), z["theta"][k], float(z["alpha"][k]), n0, alpha_ref,
                        n_lo, n_hi, alpha_cap, prm)
                for k in wave:
                    cf = curve_file(n0, k)
                    if jobs[k] is None:
                        curve = FoldCurve.from_npz(cf)
                    else:
                        curve = jobs[k].result()
                        if not curve.success:
                            raise RuntimeError(f"fold curve from n = {n0:g}, alpha = {z['alpha'][k]:.8g} "
                                               f"failed: {curve.message or curve.status}")
                        if cf is not None:
                            curve.to_npz(cf)
                    if any(_on_curve(c, n0, z["alpha"][k], z["tip"][k]) for c in curves):
                        continue  # two folds of one wave on one curve: keep the first
                    curve = dataclasses.replace(curve, index=len(curves))
                    curves.append(curve)
                    notify("curve", {"index": curve.index, "n0": n0, "alpha0": float(z["alpha"][k]),
                                     "points": len(curve.n), "cusps": int(curve.is_cusp.sum()),
                                     "closed": curve.closed})
                todo = [k for k in todo if k not in wave]

        cusps = []
        system = FoldSystem(grid, alpha_ref=alpha_ref)
        for c in curves:
            for k in np.flatnonzero(c.is_cusp):
                if not n_min <= c.n[k] <= n_max:
                    continue
                u = system.pack(c.theta[k], c.alpha[k])
                system.b = None
                system.set_borders(u, c.n[k])
                _, rel = system.curvature_q(u, c.n[k])
                # n minimum of the curve (neighbours at larger n): the pair exists for n > n_cusp
                kind = "birth" if c.n[k - 1] > c.n[k] else "death"
                cusps.append(Cusp(n=float(c.n[k]), alpha=float(c.alpha[k]), kind=kind, curve=c.index,
                                  tip_angle=float(c.tip_angle[k]), q_relative=float(rel),
                                  located=c.cusp_located(k)))
        cusps.sort(key=lambda c: c.n)
        if confirm:
            done = {}
            cfile = store / "cusps-confirmed.json" if store is not None else None
            if cfile is not None and cfile.exists():
                done = {(d["curve"], round(d["n"], 9)): Cusp.from_json(d) for d in json.loads(cfile.read_text())}
            jobs = [None if (cu.curve, round(cu.n, 9)) in done else
                    pool.submit(_confirm_task, cu, prm.confirm_dn, prm.confirm_window, prm.blas_threads)
                    for cu in cusps]
            out = []
            for cu, job in zip(cusps, jobs):
                cc = done[(cu.curve, round(cu.n, 9))] if job is None else job.result()
                out.append(cc)
                notify("cusp", cc.to_json())
                if cfile is not None:
                    cfile.write_text(json.dumps([x.to_json() for x in out], indent=1) + "\n")
            cusps = out
    return FoldMap(n_min=n_min, n_max=n_max, n_nodes=m, curves=curves, cusps=cusps, seeds=seeds,
                   alpha_ref=alpha_ref)
