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
by <t, t_prev>_W > 0), predictor z + ds t (+ ds^2 (t - t_prev) / (2 ds_prev) with
``quadratic_predictor``), Newton corrector on [F(z) = 0; <t, z - z_pred>_W = 0] - a chord
(Shamanskii) Newton with ``chord``: the bordered matrix is factored once at the predictor and
refactored only when the updates stop contracting; the next tangent is solved by iterative
refinement on that same factorisation (same last row W t). A stalled iterate is accepted only
if its residual has fallen to newton_stall_residual of its start or to the problem's
``residual_floor``.
A step is rejected and ds halved when Newton fails or needs more than ``newton_max_iter``
iterations, when the angle between successive tangents exceeds ``max_angle``, or when the
corrector moved more than ``max_distance_ratio * |ds|`` from the predictor. Below ``ds_min`` the
run stops with status ``"step_too_small"``.

Those three guards are measured in the W-norm, so whether they catch a tight fold pair depends on
the weights (``p_scale``): with a coarse metric one step can jump across a whole S-curve, and
both ends of such a step look alike (the tangent's p-component, the Morse index, the sign of
det F_u are all unchanged by two folds). The **monitor guard** is the scale-free one. A problem
may provide ``monitor(u, p) -> float``, a quantity that vanishes exactly at folds and is smooth
along the branch (for the rod: the lowest eigenvalue lambda of the stability operator). Its
values at the accepted points are extrapolated linearly in arclength, and a step is rejected when

    |lambda_new - lambda_extrapolated| > monitor_rtol * max(|lambda_old|, |lambda_new|, monitor_floor)   (G)

Why this catches a pair of any width: a step that tunnels through a pair has lambda > 0 at both
ends and lambda < 0 somewhere inside, so lambda has a dip of depth > max(lambda_old, lambda_new)
inside the step; to second order (lambda = a (sigma - sigma_m)^2 + lambda_m over the step H, after
a previous step h) the linear extrapolation then misses by a H (H + h) >= a H^2 > max(lambda_old,
lambda_new), so (G) with monitor_rtol < 1 rejects it, whatever the dip's width, p_scale or
p_max. The only pairs (G) can let through hide in a dip shallower than monitor_rtol *
monitor_floor in lambda (a pair of relative width ~ (monitor_floor)^(3/2), far below the fold
accuracy). At a regular fold lambda crosses zero linearly, so (G) costs only a bounded step
there (H ~ monitor_rtol |lambda'| / |lambda''|). The monitor values are stored on the points.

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
# LAPACK's factor / solve split (getrf / getrs), which numpy does not expose (only the combined
# gesv); called directly, because scipy.linalg.lu_factor's wrapper costs ~20 us a call, a tenth of
# a solve
from scipy.linalg.lapack import dgetrf as _getrf
from scipy.linalg.lapack import dgetrs as _getrs

from drod.quantities import check_int, check_real
from drod.status import check_status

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
    """The problem protocol. Optionally also ``monitor(u, p) -> float`` (see the module
    docstring's guard (G); problems without it run without that guard) and
    ``residual_floor(u, p) -> float``, the round-off level of max|F| (a stalled Newton iterate
    is accepted only if its residual is below it or has fallen by newton_stall_residual)."""

    def residual(self, u: np.ndarray, p: float) -> np.ndarray: ...

    def jacobian(self, u: np.ndarray, p: float) -> np.ndarray: ...

    def jacobian_p(self, u: np.ndarray, p: float) -> np.ndarray: ...


class _Factor:
    """An LU factorisation of a square matrix A that can be applied many times (chord Newton)."""

    def __init__(self, A: np.ndarray):
        if not np.all(np.isfinite(A)):
            raise np.linalg.LinAlgError("non-finite matrix")
        self.lu, self.piv, info = _getrf(A)
        if info != 0:  # info > 0: an exactly zero pivot
            raise np.linalg.LinAlgError("singular matrix")

    def solve(self, b: np.ndarray) -> np.ndarray:
        x, info = _getrs(self.lu, self.piv, b)
        if info != 0:
            raise np.linalg.LinAlgError("getrs failed")
        return x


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
    # ... and only if the residual max-norm has fallen to newton_stall_residual times its value
    # at the first iterate: a stalled iterate that has not reduced F by six orders (e.g. under a
    # wrong Jacobian, whose updates are tiny but useless) is not accepted.
    newton_stall_residual: float = 1e-6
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
    # The locator's initial bracket [0, ds] along the previous tangent is widened by x1.5 up to
    # this many times until t_p changes sign in it (the quadratic predictor's step can end a
    # little beyond ds on that line); no sign change then -> the fold is reported unlocated.
    fold_max_expand: int = 4
    # Stop (status "max_folds") after this many folds have been located; None = no limit.
    max_folds: int | None = None
    # Monitor guard (G) of the module docstring (used when the problem has ``monitor``):
    # monitor_rtol < 1 is what makes (G) reject every step that tunnels through a pair (the
    # proof needs < 1; 0.5 leaves a factor 2 for the third-order terms); monitor_floor, in the
    # monitor's units, is where (G) turns from relative to absolute: above the monitor's round-
    # off (~1e-10 for the rod's eigenvalue) so that noise never rejects, and small enough that
    # a pair hidden below monitor_rtol * monitor_floor is narrower than the fold accuracy.
    monitor_rtol: float = 0.5
    monitor_floor: float = 1e-6
    # Chord (Shamanskii) Newton in the corrector: factor the bordered matrix once per step and
    # reuse it; refactor when the update shrinks by less than chord_contraction per iteration
    # (a rate worse than 0.3 costs more iterations than a fresh factorisation at these sizes).
    # Each chord iteration counts as one of newton_max_iter's (x chord_iter_factor).
    chord: bool = True
    chord_contraction: float = 0.3
    chord_iter_factor: int = 3
    # ... and a chord iterate counts as converged when its update is below newton_tol and the
    # error left by linear convergence, update * rate / (1 - rate), is below chord_error *
    # newton_tol (1e-4: as close to the quadratic Newton's ~newton_tol^2 as round-off allows;
    # the extra chord iterations cost O(N^2) each).
    chord_error: float = 1e-4
    # Tangent by iterative refinement on the corrector's factorisation (chord mode): stop when
    # the relative correction is below tangent_tol, else refactor after tangent_max_refine passes
    # (each pass gains the chord rate, ~0.01-0.3, so 8 passes are ample when it works at all).
    # 1e-9: above the refinement's own round-off floor (~1e-10 relative for the spectral rod, whose
    # bordered matrix has cond ~M^4), and a tangent error of 1e-9 moves a located fold by
    # O(1e-18) in p (p is quadratic in arclength there) and the angle guard by 1e-9 rad.
    tangent_tol: float = 1e-9
    tangent_max_refine: int = 8
    # Quadratic predictor z + ds t + ds^2 (t - t_prev) / (2 ds_prev) (the second derivative from the
    # last two tangents) instead of the linear z + ds t: its error is O(ds^3) instead of
    # O(curvature ds^2), so the chord corrector starts closer and keeps its first factorisation.
    quadratic_predictor: bool = True

    def __post_init__(self):
        # drod.quantities' one validation pattern (the generic engine imports nothing else of drod)
        check_real("ds", self.ds)
        if self.ds == 0:
            raise ValueError("ds must be nonzero (its sign sets the direction)")
        for name in ("p_min", "p_max"):
            check_real(name, getattr(self, name), finite=False)
        for name in ("ds_min", "ds_max", "u_weight", "p_scale", "newton_tol", "newton_stall_tol", "max_angle",
                     "max_distance_ratio", "fold_tol", "newton_stall_residual", "monitor_floor", "chord_error",
                     "tangent_tol"):
            check_real(name, getattr(self, name), low=0.0)
        if not (self.ds_min <= abs(self.ds) <= self.ds_max):
            raise ValueError(f"need 0 < ds_min <= |ds| <= ds_max < inf, got ds_min={self.ds_min}, "
                             f"ds={self.ds}, ds_max={self.ds_max}")
        check_real("ds_grow", self.ds_grow, low=1.0, low_open=False)
        if not self.p_min < self.p_max:
            raise ValueError(f"need p_min < p_max, got [{self.p_min}, {self.p_max}]")
        check_real("monitor_rtol", self.monitor_rtol, low=0.0, high=1.0)  # < 1: the tunnelling proof needs it
        check_real("chord_contraction", self.chord_contraction, low=0.0, high=1.0)
        for name in ("max_steps", "newton_max_iter", "newton_easy_iter", "fold_max_iter",
                     "chord_iter_factor", "tangent_max_refine", "fold_max_expand"):
            check_int(name, getattr(self, name))
        check_int("max_folds", self.max_folds, allow_none=True)


@dataclasses.dataclass(frozen=True)
class ContinuationPoint:
    """One point of the branch: u (N,), p, unit tangent (t_u (N,), t_p) in the W-norm, and the
    problem's monitor value there (None without a monitor)."""

    u: np.ndarray
    p: float
    t_u: np.ndarray
    t_p: float
    monitor: float | None = None


@dataclasses.dataclass(frozen=True)
class FoldPoint:
    """A located fold: ``index`` is the branch position of the accepted point before it,
    ``neighbours`` = (p at index, p at index + 1) (the accepted points either side along the
    branch; an upper fold's p is >= both), ``bracket`` = (lo, hi) a p interval that contains the
    fold's p: for an upper fold lo = the largest p met on the branch near it (p is a local max,
    so p_fold >= lo) and hi = lo + max|dp/dsigma| * (width of the final arclength bracket)
    (dp/dsigma is monotone across the fold, so p cannot rise more); mirrored for a lower fold.
    ``kind`` "upper" (p local max) or "lower"."""

    point: ContinuationPoint
    index: int
    bracket: tuple[float, float]
    kind: str
    located: bool  # False if the secant iteration hit fold_max_iter / Newton failure
    neighbours: tuple[float, float] = (math.nan, math.nan)


@dataclasses.dataclass(frozen=True)
class ContinuationResult:
    """The branch: accepted ``points`` in order, located ``folds``; ``status`` one of
    drod.status.CONTINUATION ("left_domain" and "max_folds" are a ``success``), ``message`` one
    sentence; ``n_rejected`` the rejected steps."""

    points: list[ContinuationPoint]
    folds: list[FoldPoint]
    status: str  # "left_domain" | "max_steps" | "max_folds" | "step_too_small" | "start_failed"
    message: str
    n_rejected: int

    def __post_init__(self):
        check_status("continuation", self.status)

    @property
    def success(self) -> bool:
        return self.status in ("left_domain", "max_folds")

    @property
    def p(self) -> np.ndarray:
        return np.array([pt.p for pt in self.points])

    @property
    def u(self) -> np.ndarray:
        return np.array([pt.u for pt in self.points])


class _Guarded:
    """The problem as the engine sees it: an evaluation that raises numpy's LinAlgError (a singular
    inner solve, e.g. the fold system's bordered matrix) returns NaNs instead, which every caller
    treats as a failed Newton step / undefined monitor (a rejected step, or start_failed), so the
    engine keeps its promise never to raise on a numerical failure."""

    def __init__(self, problem):
        self.problem = problem
        mon = getattr(problem, "monitor", None)
        if callable(mon):
            self.monitor = lambda u, p: self._call(mon, math.nan, u, p)
        fl = getattr(problem, "residual_floor", None)
        if callable(fl):
            self.residual_floor = lambda u, p: self._call(fl, 0.0, u, p)

    @staticmethod
    def _call(fn, bad, u, p):
        try:
            return fn(u, p)
        except np.linalg.LinAlgError:
            return bad

    def residual(self, u, p):
        return self._call(self.problem.residual, np.full(np.size(u), math.nan), u, p)

    def jacobian(self, u, p):
        return self._call(self.problem.jacobian, np.full((np.size(u), np.size(u)), math.nan), u, p)

    def jacobian_p(self, u, p):
        return self._call(self.problem.jacobian_p, np.full(np.size(u), math.nan), u, p)


class _Engine:
    def __init__(self, problem: ContinuationProblem, params: ContinuationParams):
        self.f = problem
        self.prm = params
        self.last_factor = None  # the corrector's latest factorisation (chord mode)
        self.n_tangent_refined = 0  # tangents obtained without a factorisation of their own
        mon = getattr(problem, "monitor", None)
        self.monitor = mon if callable(mon) else None  # optional: guard (G)

    # (W) inner product on augmented vectors z = (u, p) stored as length N+1 arrays
    def weights(self, n: int) -> np.ndarray:
        w = np.full(n + 1, self.prm.u_weight / n)
        w[-1] = 1.0 / self.prm.p_scale**2
        return w

    def bordered(self, z, row):
        """[F_u F_p; row] at z, (N+1, N+1)."""
        u, p = z[:-1], z[-1]
        n = u.size
        A = np.empty((n + 1, n + 1))
        A[:n, :n] = self.f.jacobian(u, p)
        A[:n, n] = self.f.jacobian_p(u, p)
        A[n, :] = row
        return A

    def tangent(self, z, t_prev, w, fac=None):
        """Unit tangent from the bordered system [F_u F_p; (W t_prev)^T] t = [0; 1].

        ``fac``: a factorisation of a nearby bordered matrix with the same last row (the
        corrector's, whose row is W t_prev too); the system is then solved by iterative
        refinement on it (residual with the exact matrix at z, O(N^2) per pass) until the
        correction is below tangent_tol, falling back to a fresh factorisation if that does not
        happen within tangent_max_refine passes."""
        rhs = np.zeros(z.size)
        rhs[-1] = 1.0
        t = None
        if fac is not None and self.prm.chord:
            A = self.bordered(z, w * t_prev)
            try:
                t = fac.solve(rhs)
                for _ in range(self.prm.tangent_max_refine):
                    dt = fac.solve(rhs - A @ t)
                    t = t + dt
                    if not np.all(np.isfinite(t)):
                        t = None
                        break
                    if math.sqrt(np.dot(w * dt, dt)) <= self.prm.tangent_tol * math.sqrt(np.dot(w * t, t)):
                        break
                else:
                    t = None
                self.n_tangent_refined += t is not None
            except (np.linalg.LinAlgError, ValueError):
                t = None
        if t is None:
            try:
                t = _Factor(self.bordered(z, w * t_prev)).solve(rhs)
            except (np.linalg.LinAlgError, ValueError):
                return None
        if not np.all(np.isfinite(t)):
            return None
        return t / math.sqrt(np.dot(w * t, t))

    def correct(self, z_pred, t, w):
        """Newton on [F(z) = 0; <t, z - z_pred>_W = 0]; returns (z, iterations) or (None, it).

        Chord (Shamanskii) variant when ``params.chord``: the bordered matrix is factored at the
        predictor and reused while the updates shrink by chord_contraction per iteration;
        ``iterations`` is then counted in Newton equivalents (chord iterations / chord_iter_factor,
        rounded up, plus one per extra factorisation)."""
        prm = self.prm
        z = z_pred.copy()
        n = z.size - 1
        r = np.empty(n + 1)
        row = w * t
        prev = math.inf
        res0 = None
        fac = None
        max_it = prm.newton_max_iter * (prm.chord_iter_factor if prm.chord else 1)
        n_fac = 0
        prev_fresh = False
        th_prev = 1.0
        self.last_factor = None
        for it in range(1, max_it + 1):
            u, p = z[:-1], z[-1]
            r[:n] = self.f.residual(u, p)
            r[n] = np.dot(row, z - z_pred)
            if not np.all(np.isfinite(r)):
                return None, self._count(it, n_fac)
            rn = float(np.max(np.abs(r[:n])))
            if res0 is None:
                res0 = rn
            try:
                fresh = fac is None or not prm.chord
                if fresh:
                    fac = _Factor(self.bordered(z, row))
                    n_fac += 1
                dz = fac.solve(-r)
                self.last_factor = fac  # for the tangent at the result (same last row)
            except (np.linalg.LinAlgError, ValueError):
                return None, self._count(it, n_fac)
            if not np.all(np.isfinite(dz)):
                return None, self._count(it, n_fac)
            z = z + dz
            norm = math.sqrt(np.dot(w * dz, dz))
            first = prev == math.inf
            th = 1.0 if first else norm / prev  # contraction of the last update
            if norm <= prm.newton_tol:
                if fresh:  # a full Newton step: the error left is ~ norm^2
                    return z, self._count(it, n_fac)
                # chord: linear convergence at rate th leaves an error ~ norm th / (1 - th)
                if th <= 0.5 and norm * th / (1.0 - th) <= prm.chord_error * prm.newton_tol:
                    return z, self._count(it, n_fac)
                if th > 0.5 and th_prev <= prm.chord_contraction:
                    # it contracted well and has now stopped below newton_tol: that is the
                    # round-off floor of the update (the previous iterate's error was already
                    # < norm_prev * th_prev / (1 - th_prev), below the floor), not slow chord;
                    # accepted like any stall only if the residual has really fallen
                    if self.residual_ok(z, res0):
                        return z, self._count(it, n_fac)
                    return None, self._count(it, n_fac)
                if th > 0.5:  # slow contraction: finish with one full Newton step
                    fac = None
            elif prev <= prm.newton_stall_tol and norm >= 0.5 * prev:
                # stall at the round-off floor: the update no longer halves although the previous
                # one was already tiny -> converged, provided the residual has really fallen
                if not (fresh and prev_fresh):  # a stale chord matrix, not the floor: refactor
                    fac = None
                else:
                    if self.residual_ok(z, res0):
                        return z, self._count(it, n_fac)
                    return None, self._count(it, n_fac)
            elif prm.chord and not first and th > prm.chord_contraction:
                fac = None  # slow contraction: refactor at the current iterate next time
            prev, prev_fresh, th_prev = norm, fresh, (th if not first else 1.0)
        return None, self._count(max_it, n_fac)

    def residual_ok(self, z, res0):
        """A stalled iterate's residual max-norm is at the problem's round-off floor or has
        fallen to newton_stall_residual times its value at the start (res0)."""
        r = self.f.residual(z[:-1], z[-1])
        if not np.all(np.isfinite(r)):
            return False
        return float(np.max(np.abs(r))) <= max(self.prm.newton_stall_residual * res0, self.residual_floor(z))

    def residual_floor(self, z):
        """Round-off level of the residual max-norm at z (the problem's ``residual_floor`` if it
        has one, else 0: then only a residual fallen by newton_stall_residual counts)."""
        f = getattr(self.f, "residual_floor", None)
        return float(f(z[:-1], z[-1])) if callable(f) else 0.0

    def _count(self, it, n_fac):
        if not self.prm.chord:
            return it
        return max(n_fac, -(-it // self.prm.chord_iter_factor))

    def wnorm(self, a, w):
        return math.sqrt(np.dot(w * a, a))

    def monitor_at(self, z):
        if self.monitor is None:
            return None
        v = self.monitor(z[:-1], z[-1])
        return float(v) if v is not None else None

    def locate_fold(self, z0, t0, ds, w):
        """Root of t_p(sigma) on sigma in (0, ds) by Illinois regula falsi with full corrections.
        Returns ((z, t), located, (zs, ts, sigmas) of the final bracket ends)."""
        a, fa = 0.0, t0[-1]
        za, ta = z0, t0
        b = ds
        # the accepted step came from the quadratic predictor, whose hyperplane is not the one at
        # sigma = ds of the straight line used here: the sign change may lie a little beyond ds
        for _ in range(self.prm.fold_max_expand + 1):
            zb, _ = self.correct(z0 + b * t0, t0, w)
            if zb is None:
                return None, False, None
            tb = self.tangent(zb, t0, w, self.last_factor)
            if tb is None:
                return None, False, None
            fb = tb[-1]
            if (fb > 0) != (fa > 0):
                break
            b *= 1.5
        else:
            return None, False, None
        best = (zb, tb)
        side = 0
        ends = lambda: ((za, ta, a), (zb, tb, b))  # noqa: E731
        for _ in range(self.prm.fold_max_iter):
            if abs(b - a) <= self.prm.fold_tol * abs(ds):
                return best, True, ends()
            c = b - fb * (b - a) / (fb - fa) if fb != fa else 0.5 * (a + b)
            if not (min(a, b) < c < max(a, b)):
                c = 0.5 * (a + b)
            zc, _ = self.correct(z0 + c * t0, t0, w)
            if zc is None:
                return best, False, ends()
            tc = self.tangent(zc, t0, w, self.last_factor)
            if tc is None:
                return best, False, ends()
            fc = tc[-1]
            best = (zc, tc)
            if fc == 0.0:
                return best, True, ((zc, tc, c), (zc, tc, c))
            if (fc > 0) == (fb > 0):  # c replaces b, keep a (Illinois: halve fa if repeated)
                b, fb, zb, tb = c, fc, zc, tc
                if side == -1:
                    fa *= 0.5
                side = -1
            else:
                a, fa, za, ta = b, fb, zb, tb
                b, fb, zb, tb = c, fc, zc, tc
                if side == 1:
                    fa *= 0.5
                side = 1
        return best, False, ends()


def _fold_bracket(kind, zf, ends, fallback, prm):
    """A p interval containing the fold (see FoldPoint.bracket)."""
    pf = float(zf[-1])
    if ends is None:
        lo, hi = min(fallback + (pf,)), max(fallback + (pf,))
        return (lo, hi)
    (za, ta, sa), (zb, tb, sb) = ends
    width = abs(sb - sa)
    slope = max(abs(ta[-1]), abs(tb[-1]))
    # every p here comes out of a Newton correction, exact to its convergence test only (W-norm
    # error <= chord_error * newton_tol, i.e. that times p_scale in p) and to a few ulps
    tiny = (64 * np.finfo(float).eps * abs(pf)
            + (prm.chord_error if prm.chord else prm.newton_tol) * prm.newton_tol * prm.p_scale)
    if kind == "upper":
        lo = max(pf, float(za[-1]), float(zb[-1]))
        return (lo - tiny, lo + slope * width + tiny)
    hi = min(pf, float(za[-1]), float(zb[-1]))
    return (hi - slope * width - tiny, hi + tiny)


def continue_branch(problem: ContinuationProblem, u0: np.ndarray, p0: float, *,
                    params: ContinuationParams | None = None,
                    observer: Callable[[str, dict], None] | None = None) -> ContinuationResult:
    """Follow the solution branch of F(u, p) = 0 through (u0 (N,), p0) by pseudo-arclength.

    ``u0`` need only be close to a solution: it is first corrected by Newton at fixed p0. The
    initial tangent points towards increasing p when ``params.ds > 0``. ``observer(event, info)``
    (optional) receives "step", "reject" and "fold" events. Never raises on non-convergence; the
    returned :class:`ContinuationResult` carries ``status`` and ``message``. If the problem has
    ``monitor(u, p)``, the monitor guard (G) of the module docstring is applied.
    """
    prm = params if params is not None else ContinuationParams()
    problem = _Guarded(problem)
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
    mon = eng.monitor_at(z)
    if mon is not None and not math.isfinite(mon):
        return ContinuationResult([], [], "start_failed", "the problem's monitor is undefined at the start", 0)
    points = [ContinuationPoint(z[:-1].copy(), float(z[-1]), t[:-1].copy(), float(t[-1]), mon)]
    mon_prev, ds_prev = None, None  # monitor at the point before z, and the step that led to z
    if mon is not None:
        # the first step needs a slope too (constant extrapolation cannot see a symmetric dip):
        # probe the branch a short way ahead and mirror it into a virtual point behind the start
        probe = max(1e-3 * abs(prm.ds), prm.ds_min)
        zp, _ = eng.correct(z + probe * t, t, w)
        mp = eng.monitor_at(zp) if zp is not None else None
        if mp is not None and math.isfinite(mp):
            mon_prev, ds_prev = 2.0 * mon - mp, probe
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
    t_old, h_old = None, None  # previous tangent and the step from its point to z
    while steps < prm.max_steps:
        z_pred = z + ds * t
        if prm.quadratic_predictor and t_old is not None:
            z_pred = z_pred + (ds * ds / (2.0 * h_old)) * (t - t_old)
        z_new, iters = eng.correct(z_pred, t, w)
        reason = None
        mon_new = None
        if z_new is None:
            reason = f"Newton failed ({iters} iterations)"
        else:
            t_new = eng.tangent(z_new, t, w, eng.last_factor)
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
                elif mon is not None:
                    mon_new = eng.monitor_at(z_new)
                    if mon_new is None or not math.isfinite(mon_new):
                        reason = "monitor undefined"
                    else:
                        ext = mon if mon_prev is None else mon + (mon - mon_prev) * ds / ds_prev
                        allowed = prm.monitor_rtol * max(abs(mon), abs(mon_new), prm.monitor_floor)
                        if abs(mon_new - ext) > allowed:  # guard (G)
                            reason = (f"monitor {mon_new:.6g} off its extrapolation {ext:.6g} by more "
                                      f"than monitor_rtol * max(|monitor|, floor) = {allowed:.3g}")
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
            best, ok, ends = eng.locate_fold(z, t, ds, w)
            if best is None:
                zf, tf, ok = 0.5 * (z + z_new), 0.5 * (t + t_new), False
            else:
                zf, tf = best
            kind = "upper" if t[-1] > 0 else "lower"
            if ends is not None:  # report the bracket end with the extreme p: p_fold is beyond it
                sgn = 1.0 if kind == "upper" else -1.0
                for ze, te, _ in ends:
                    if sgn * ze[-1] > sgn * zf[-1]:
                        zf, tf = ze, te
            neighbours = (float(z[-1]), float(z_new[-1]))
            fp = FoldPoint(ContinuationPoint(zf[:-1].copy(), float(zf[-1]), tf[:-1].copy(), float(tf[-1]),
                                             eng.monitor_at(zf)),
                           index=len(points) - 1, bracket=_fold_bracket(kind, zf, ends, neighbours, prm),
                           kind=kind, located=ok, neighbours=neighbours)
            folds.append(fp)
            notify("fold", {"index": fp.index, "p": fp.point.p, "kind": kind, "located": ok})
        if mon is not None:
            mon_prev, mon, ds_prev = mon, mon_new, ds
        t_old, h_old = t, ds
        z, t = z_new, t_new
        points.append(ContinuationPoint(z[:-1].copy(), float(z[-1]), t[:-1].copy(), float(t[-1]), mon))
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
                   max_iter: int = 30, stall_tol: float = 1e-6,
                   stall_residual: float = 1e-6) -> np.ndarray | None:
    """Newton on F(u, p) = 0 at fixed p from u0 (N,); the solution, or None if not converged
    (max-norm of the update below ``tol * max(1, max|u|)``; with quadratic convergence the
    remaining error is then ~tol**2, the default 1e-9 leaving round-off only; an update that no
    longer halves after one below ``stall_tol`` is the round-off floor and is accepted only if
    the residual max-norm has fallen to ``stall_residual`` times its value at u0). A problem
    evaluation raising LinAlgError counts as not converged (None), as in :func:`continue_branch`."""
    problem = problem if isinstance(problem, _Guarded) else _Guarded(problem)  # never raises LinAlgError
    u = np.asarray(u0, dtype=float).copy()
    prev = math.inf
    res0 = None
    for _ in range(max_iter):
        r = problem.residual(u, p)
        if not np.all(np.isfinite(r)):
            return None
        if res0 is None:
            res0 = float(np.max(np.abs(r)))
        try:
            du = np.linalg.solve(problem.jacobian(u, p), -r)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(du)):
            return None
        u += du
        scale = max(1.0, np.max(np.abs(u)))
        norm = np.max(np.abs(du)) / scale
        if norm <= tol:
            return u
        if prev <= stall_tol and norm >= 0.5 * prev:  # stall: see ContinuationParams
            r_end = problem.residual(u, p)
            fl = getattr(problem, "residual_floor", None)
            floor = float(fl(u, p)) if callable(fl) else 0.0
            ok = np.all(np.isfinite(r_end)) and np.max(np.abs(r_end)) <= max(stall_residual * res0, floor)
            return u if ok else None
        prev = norm
    return None
