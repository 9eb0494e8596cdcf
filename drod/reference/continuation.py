"""Generic pseudo-arclength continuation of F(u, p) = 0 (knows nothing about rods).

Problem protocol (:class:`ContinuationProblem`): a vector unknown ``u`` of shape ``(N,)``, a scalar
parameter ``p`` and

* ``residual(u, p) -> (N,)``        F(u, p)
* ``jacobian(u, p) -> (N, N)``      dF/du
* ``jacobian_p(u, p) -> (N,)``      dF/dp

The branch is parametrised by a weighted arclength. With the augmented point z = (u, p) the inner
product used everywhere (tangent normalisation, arclength constraint, step and angle measures) is

    <a, b>_W = u_weight * mean(a_u * b_u) + (a_p * b_p) / p_scale**2            (W)

``mean`` (not ``sum``) makes the u-part independent of the discretisation size N (an RMS change of
u), and ``p_scale`` is the parameter change that counts as much as an RMS change of 1 in u. Pick
``p_scale`` as (range of p) / (range of u) so that neither part dominates: if p dominates the
step degenerates to natural continuation (fails at folds), if u dominates the steps crawl in p.

Each step: tangent t from the bordered system [F_u F_p; (W t_prev)^T] t = [0; 1] (orientation kept
by <t, t_prev>_W > 0), predictor z + ds t, Newton corrector on [F(z) = 0; <t, z - z_pred>_W = 0].
A step is rejected and ds halved when Newton fails or needs more than ``newton_max_iter``
iterations, when the angle between successive tangents exceeds ``max_angle``, or when the
corrector moved more than ``max_distance_ratio * |ds|`` from the predictor. These three guards
stop the step from tunnelling through a tight fold pair (two folds in one step leave the sign of
the tangent's p-component unchanged, but turn the tangent by ~180 degrees). Below ``ds_min`` the
run stops with status ``"step_too_small"``.

Folds are detected by a sign change of the tangent's p-component between accepted points and
located by a bracketed secant (Illinois) iteration on the arclength sigma in (0, ds) from the point
before: each trial sigma gets a full Newton correction on the hyperplane <t, z - (z0 + sigma
t)>_W = 0 and its own tangent, and the root of t_p(sigma) is the fold. Near a fold p is quadratic
in sigma, so an error delta in sigma gives an error O(delta**2) in p.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Protocol

import numpy as np

__all__ = [
    "ContinuationProblem",
    "ContinuationParams",
    "ContinuationPoint",
    "FoldPoint",
    "ContinuationResult",
    "continue_branch",
    "newton_fixed_p",
]


class ContinuationProblem(Protocol):
    def residual(self, u: np.ndarray, p: float) -> np.ndarray: ...

    def jacobian(self, u: np.ndarray, p: float) -> np.ndarray: ...

    def jacobian_p(self, u: np.ndarray, p: float) -> np.ndarray: ...


@dataclasses.dataclass(frozen=True)
class ContinuationParams:
    """Step control and stopping rules of :func:`continue_branch` (all lengths in the W-norm)."""

    # Initial signed step; the sign sets the direction (+ = increasing p at the start).
    ds: float = 0.05
    # Floor for |ds|: hitting it is a failure ("step_too_small"). 1e-9 of a unit-scale branch is
    # far below any feature a correct problem needs, so reaching it means a genuine breakdown.
    ds_min: float = 1e-9
    # Ceiling for |ds|: bounds the chord error of the linear predictor.
    ds_max: float = 0.5
    # Growth factor after an easy step (<= newton_easy_iter iterations); 1.5 is the usual
    # compromise between few steps and few rejections.
    ds_grow: float = 1.5
    # Parameter window: the run stops (successfully, status "left_domain") at the first point
    # whose p lies outside [p_min, p_max].
    p_min: float = -math.inf
    p_max: float = math.inf
    # Maximum number of accepted steps (status "max_steps").
    max_steps: int = 10_000
    # Weights of the inner product (W) in the module docstring.
    u_weight: float = 1.0
    p_scale: float = 1.0
    # Newton converges when the W-norm of the update is below newton_tol: a quadratically
    # converging Newton then has an error ~newton_tol**2, i.e. at round-off for 1e-9.
    newton_tol: float = 1e-9
    # A Newton update that fails to halve after an update below newton_stall_tol means the
    # iteration sits on its round-off floor (ill-conditioned discretisations, e.g. spectral D2
    # with entries ~M^4, have floors ~1e-9): accept. 1e-6 is far inside the quadratic basin, so
    # a genuinely diverging iteration is not mistaken for a stall.
    newton_stall_tol: float = 1e-6
    # More iterations than this and the step is rejected (the predictor was too far off).
    newton_max_iter: int = 8
    # At most this many iterations counts as an "easy" step that may grow ds.
    newton_easy_iter: int = 3
    # Largest angle (radians) between successive unit tangents; 0.3 rad (17 degrees) keeps the
    # linear predictor inside the Newton basin and cannot be met when passing two folds at once.
    max_angle: float = 0.3
    # Largest corrector distance |z - z_pred|_W relative to |ds|: a chord error of a smooth
    # branch is ~ curvature * ds**2 / 2, so a ratio above 0.25 means the predictor is unreliable.
    max_distance_ratio: float = 0.25
    detect_folds: bool = True
    # Fold location stops when the bracket in sigma is below fold_tol * |ds| ...
    fold_tol: float = 1e-10
    # ... or after this many secant iterations (Illinois converges superlinearly; 60 is ample).
    fold_max_iter: int = 60
    # Stop (status "max_folds") after this many folds have been located; None = no limit.
    max_folds: int | None = None

    def __post_init__(self):
        def fail(msg):
            raise ValueError(msg)

        for name in ("ds", "ds_min", "ds_max", "ds_grow", "u_weight", "p_scale", "newton_tol",
                     "newton_stall_tol",
                     "max_angle", "max_distance_ratio", "fold_tol", "p_min", "p_max"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or math.isnan(v):
                fail(f"{name} must be a real number, got {v!r}")
        if self.ds == 0:
            fail("ds must be nonzero (its sign sets the direction)")
        if not (0 < self.ds_min <= abs(self.ds) <= self.ds_max < math.inf):
            fail(f"need 0 < ds_min <= |ds| <= ds_max < inf, got ds_min={self.ds_min}, "
                 f"ds={self.ds}, ds_max={self.ds_max}")
        if self.ds_grow < 1:
            fail(f"ds_grow must be >= 1, got {self.ds_grow}")
        if not self.p_min < self.p_max:
            fail(f"need p_min < p_max, got [{self.p_min}, {self.p_max}]")
        for name in ("u_weight", "p_scale", "newton_tol", "newton_stall_tol", "max_angle",
                     "max_distance_ratio", "fold_tol"):
            if not (0 < getattr(self, name) < math.inf):
                fail(f"{name} must be positive and finite, got {getattr(self, name)}")
        for name in ("max_steps", "newton_max_iter", "newton_easy_iter", "fold_max_iter"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                fail(f"{name} must be a positive integer, got {v!r}")
        if self.max_folds is not None and (not isinstance(self.max_folds, int) or self.max_folds < 1):
            fail(f"max_folds must be None or a positive integer, got {self.max_folds!r}")


@dataclasses.dataclass(frozen=True)
class ContinuationPoint:
    """One point of the branch: u (N,), p, unit tangent (t_u (N,), t_p) in the W-norm."""

    u: np.ndarray
    p: float
    t_u: np.ndarray
    t_p: float


@dataclasses.dataclass(frozen=True)
class FoldPoint:
    """A located fold: ``index`` is the branch position of the accepted point before it,
    ``bracket`` = (p at index, p at index + 1), ``kind`` "upper" (p local max) or "lower"."""

    point: ContinuationPoint
    index: int
    bracket: tuple[float, float]
    kind: str
    located: bool  # False if the secant iteration hit fold_max_iter / Newton failure


@dataclasses.dataclass(frozen=True)
class ContinuationResult:
    points: list[ContinuationPoint]
    folds: list[FoldPoint]
    status: str  # "left_domain" | "max_steps" | "max_folds" | "step_too_small" | "start_failed"
    message: str
    n_rejected: int

    @property
    def success(self) -> bool:
        return self.status in ("left_domain", "max_folds")

    @property
    def p(self) -> np.ndarray:
        return np.array([pt.p for pt in self.points])

    @property
    def u(self) -> np.ndarray:
        return np.array([pt.u for pt in self.points])


class _Engine:
    def __init__(self, problem: ContinuationProblem, params: ContinuationParams):
        self.f = problem
        self.prm = params

    # (W) inner product on augmented vectors z = (u, p) stored as length N+1 arrays
    def weights(self, n: int) -> np.ndarray:
        w = np.full(n + 1, self.prm.u_weight / n)
        w[-1] = 1.0 / self.prm.p_scale**2
        return w

    def tangent(self, z, t_prev, w):
        """Unit tangent from the bordered system [F_u F_p; (W t_prev)^T] t = [0; 1]."""
        u, p = z[:-1], z[-1]
        n = u.size
        A = np.empty((n + 1, n + 1))
        A[:n, :n] = self.f.jacobian(u, p)
        A[:n, n] = self.f.jacobian_p(u, p)
        A[n, :] = w * t_prev
        rhs = np.zeros(n + 1)
        rhs[n] = 1.0
        try:
            t = np.linalg.solve(A, rhs)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(t)):
            return None
        return t / math.sqrt(np.dot(w * t, t))

    def correct(self, z_pred, t, w):
        """Newton on [F(z) = 0; <t, z - z_pred>_W = 0]; returns (z, iterations) or (None, it)."""
        z = z_pred.copy()
        n = z.size - 1
        A = np.empty((n + 1, n + 1))
        r = np.empty(n + 1)
        prev = math.inf
        for it in range(1, self.prm.newton_max_iter + 1):
            u, p = z[:-1], z[-1]
            r[:n] = self.f.residual(u, p)
            r[n] = np.dot(w * t, z - z_pred)
            A[:n, :n] = self.f.jacobian(u, p)
            A[:n, n] = self.f.jacobian_p(u, p)
            A[n, :] = w * t
            try:
                dz = np.linalg.solve(A, -r)
            except np.linalg.LinAlgError:
                return None, it
            if not np.all(np.isfinite(dz)):
                return None, it
            z = z + dz
            norm = math.sqrt(np.dot(w * dz, dz))
            if norm <= self.prm.newton_tol:
                return z, it
            # stall at the round-off floor: quadratic convergence has ended (the update no
            # longer halves) although the previous update was already tiny -> converged
            if prev <= self.prm.newton_stall_tol and norm >= 0.5 * prev:
                return z, it
            prev = norm
        return None, self.prm.newton_max_iter

    def wnorm(self, a, w):
        return math.sqrt(np.dot(w * a, a))

    def locate_fold(self, z0, t0, ds, w):
        """Root of t_p(sigma) on sigma in (0, ds) by Illinois regula falsi with full corrections."""
        a, fa = 0.0, t0[-1]
        b = ds
        zb, _ = self.correct(z0 + b * t0, t0, w)
        if zb is None:
            return None, False
        tb = self.tangent(zb, t0, w)
        if tb is None:
            return None, False
        fb = tb[-1]
        best = (zb, tb)
        side = 0
        for _ in range(self.prm.fold_max_iter):
            if abs(b - a) <= self.prm.fold_tol * abs(ds):
                return best, True
            c = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
            if not (min(a, b) < c < max(a, b)):
                c = 0.5 * (a + b)
            zc, _ = self.correct(z0 + c * t0, t0, w)
            if zc is None:
                return best, False
            tc = self.tangent(zc, t0, w)
            if tc is None:
                return best, False
            fc = tc[-1]
            best = (zc, tc)
            if fc == 0.0:
                return best, True
            if (fc > 0) == (fb > 0):  # c replaces b, keep a (Illinois: halve fa if repeated)
                b, fb = c, fc
                if side == -1:
                    fa *= 0.5
                side = -1
            else:
                a, fa = b, fb
                b, fb = c, fc
                if side == 1:
                    fa *= 0.5
                side = 1
        return best, False


def continue_branch(problem: ContinuationProblem, u0: np.ndarray, p0: float, *,
                    params: ContinuationParams | None = None,
                    observer: Callable[[str, dict], None] | None = None) -> ContinuationResult:
    """Follow the solution branch of F(u, p) = 0 through (u0 (N,), p0) by pseudo-arclength.

    ``u0`` need only be close to a solution: it is first corrected by Newton at fixed p0. The
    initial tangent points towards increasing p when ``params.ds > 0``. ``observer(event, info)``
    (optional) receives "step", "reject" and "fold" events. Never raises on non-convergence; the
    returned :class:`ContinuationResult` carries ``status`` and ``message``.
    """
    prm = params if params is not None else ContinuationParams()
    eng = _Engine(problem, prm)
    notify = observer if observer is not None else (lambda event, info: None)
    u0 = np.asarray(u0, dtype=float)
    n = u0.size
    w = eng.weights(n)

    sol = newton_fixed_p(problem, u0, p0, tol=prm.newton_tol,
                         max_iter=4 * prm.newton_max_iter)
    if sol is None:
        return ContinuationResult([], [], "start_failed",
                                  f"Newton at fixed p = {p0} did not converge from the start guess", 0)
    direction = 1.0 if prm.ds > 0 else -1.0
    e_p = np.zeros(n + 1)
    e_p[-1] = 1.0  # initial tangent: the one with <t, e_p>_W > 0 (a nonzero p-component)
    z = np.concatenate([sol, [p0]])
    t = eng.tangent(z, e_p, w)
    if t is None:
        return ContinuationResult([], [], "start_failed", "singular bordered system at the start", 0)
    t = direction * t if t[-1] > 0 else -direction * t
    points = [ContinuationPoint(z[:-1].copy(), float(z[-1]), t[:-1].copy(), float(t[-1]))]
    folds: list[FoldPoint] = []
    ds = abs(prm.ds)
    n_rej = 0
    status, message = "max_steps", f"reached max_steps = {prm.max_steps}"

    def inside(p):
        return prm.p_min <= p <= prm.p_max

    if not inside(z[-1]):
        return ContinuationResult(points, folds, "left_domain",
                                  f"start p = {p0} lies outside [{prm.p_min}, {prm.p_max}]", 0)
    steps = 0
    while steps < prm.max_steps:
        z_pred = z + ds * t
        z_new, iters = eng.correct(z_pred, t, w)
        reason = None
        if z_new is None:
            reason = f"Newton failed ({iters} iterations)"
        else:
            t_new = eng.tangent(z_new, t, w)
            if t_new is None:
                reason = "singular bordered system"
            else:
                cosang = float(np.clip(np.dot(w * t, t_new), -1.0, 1.0))
                angle = math.acos(cosang)
                dist = eng.wnorm(z_new - z_pred, w)
                if angle > prm.max_angle:
                    reason = f"tangent angle {angle:.3g} > max_angle"
                elif dist > prm.max_distance_ratio * ds:
                    reason = f"corrector distance {dist:.3g} > max_distance_ratio * ds"
        if reason is not None:
            n_rej += 1
            notify("reject", {"step": steps, "ds": ds, "reason": reason, "p": float(z[-1])})
            ds *= 0.5
            if ds < prm.ds_min:
                status = "step_too_small"
                message = (f"step size fell below ds_min = {prm.ds_min} at p = {z[-1]:.12g} "
                           f"after {steps} steps (last rejection: {reason})")
                break
            continue
        steps += 1
        # fold detection: sign change of the tangent's p-component
        if prm.detect_folds and (t[-1] > 0) != (t_new[-1] > 0):
            best, ok = eng.locate_fold(z, t, ds, w)
            if best is None:
                zf, tf, ok = 0.5 * (z + z_new), 0.5 * (t + t_new), False
            else:
                zf, tf = best
            kind = "upper" if t[-1] > 0 else "lower"
            fp = FoldPoint(ContinuationPoint(zf[:-1].copy(), float(zf[-1]), tf[:-1].copy(), float(tf[-1])),
                           index=len(points) - 1, bracket=(float(z[-1]), float(z_new[-1])),
                           kind=kind, located=ok)
            folds.append(fp)
            notify("fold", {"index": fp.index, "p": fp.point.p, "kind": kind, "located": ok})
        z, t = z_new, t_new
        points.append(ContinuationPoint(z[:-1].copy(), float(z[-1]), t[:-1].copy(), float(t[-1])))
        notify("step", {"step": steps, "p": float(z[-1]), "ds": ds, "iterations": iters})
        if not inside(z[-1]):
            status, message = "left_domain", (f"p = {z[-1]:.12g} left [{prm.p_min}, {prm.p_max}] "
                                              f"after {steps} steps, {len(folds)} folds")
            break
        if prm.max_folds is not None and len(folds) >= prm.max_folds:
            status, message = "max_folds", f"stopped after {len(folds)} folds at p = {z[-1]:.12g}"
            break
        if iters <= prm.newton_easy_iter:
            ds = min(ds * prm.ds_grow, prm.ds_max)
    return ContinuationResult(points, folds, status, message, n_rej)


def newton_fixed_p(problem: ContinuationProblem, u0: np.ndarray, p: float, *, tol: float = 1e-9,
                   max_iter: int = 30, stall_tol: float = 1e-6) -> np.ndarray | None:
    """Newton on F(u, p) = 0 at fixed p from u0 (N,); the solution, or None if not converged
    (max-norm of the update below ``tol * max(1, max|u|)``; with quadratic convergence the
    remaining error is then ~tol**2, the default 1e-9 leaving round-off only; an update that no
    longer halves after one below ``stall_tol`` is the round-off floor and also accepted)."""
    u = np.asarray(u0, dtype=float).copy()
    prev = math.inf
    for _ in range(max_iter):
        try:
            du = np.linalg.solve(problem.jacobian(u, p), -problem.residual(u, p))
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(du)):
            return None
        u += du
        scale = max(1.0, np.max(np.abs(u)))
        norm = np.max(np.abs(du)) / scale
        if norm <= tol or (prev <= stall_tol and norm >= 0.5 * prev):  # stall: see ContinuationParams
            return u
        prev = norm
    return None
