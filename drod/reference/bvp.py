"""Spectral reference solver: the branch of hanging naturally-curved filaments, with its folds.

Equilibria of the clamped-free planar Kirchhoff rod (unit length, rest curvature -2*pi*n, load
alpha = rho g L^3 / K) solve

    theta'' = alpha (1 - s) cos theta,   theta(0) = 0,   theta'(1) = -2 pi n          (1)

with x' = cos theta, y' = sin theta, x(0) = y(0) = 0. (1) is discretised by Chebyshev collocation
on the M + 1 Chebyshev-Lobatto points s_j = (1 - cos(pi j / M)) / 2, j = 0..M (unknowns theta_j;
row 0 is the clamp, rows 1..M-1 the ODE, row M the natural condition) and followed in alpha by the
generic pseudo-arclength engine :mod:`drod.continuation` from the analytic rest shape
theta = -2 pi n s at alpha = 0. Shooting is not used: its sensitivity grows like
exp((2/3) sqrt(alpha)) and alpha reaches thousands for n >= 5.

Derived quantities (all spectral): clamp curvature theta'(0) = (D theta)_0, tip angle theta(1)
(unwrapped: the accumulated turning), x(s), y(s) by exact integration of the Chebyshev interpolant
of cos/sin theta, the energy

    E = int_0^1 [ 1/2 (theta' + 2 pi n)^2 + alpha (1 - s) sin theta ] ds                (2)

by Clenshaw-Curtis quadrature (the same integration matrix), the Hamiltonian

    H(s) = n3 + theta'^2 / 2 - alpha y,   n3 = -alpha (1 - s) sin theta                   (3)

(dH/ds = 0 on solutions of (1)), and stability: the smallest eigenvalue of

    L = -d^2/ds^2 - alpha (1 - s) sin theta,   v(0) = 0,  v'(1) = 0                       (4)

L is self-adjoint, and it is discretised in its weak (Rayleigh-Ritz) form on the same nodes:
int v'^2 - q v^2 ds with q = alpha (1 - s) sin theta, the derivative by the Chebyshev D and the
integral by the Clenshaw-Curtis weights w (v_0 = 0 imposed, v'(1) = 0 natural), i.e. the
symmetric pencil K v = lambda W v with K = D1^T W D1 - W q, or C = W^-1/2 K W^-1/2 =
C0 - diag(q) with C0 fixed per grid. Its lowest eigenvalue agrees with the collocation
operator's to ~1e-10 (n = 5 along the whole branch; both are spectrally accurate), costs a tenth
of a nonsymmetric eigensolve, and is symmetric, so its inertia is exact. L is minus the
linearisation of (1), so its lowest eigenvalue crosses zero where the continuation Jacobian is
singular, i.e. at folds; the continuation uses it as the scale-free monitor of its tunnelling
guard (:mod:`drod.reference.continuation`, guard (G)).

Threads: all dense linear algebra here is on matrices of size ~100-300, where multithreaded
OpenBLAS only loses (thread start-up and, on a loaded machine, spin-waiting: n = 3 measured 144 s
with default threads vs 2.2 s with one under a load of ~10 on 2 cores). The public functions
therefore run with ``ReferenceParams.blas_threads`` (default 1) BLAS threads and restore the
previous setting on return (drod.blas.blas_threads, threadpoolctl).

Resolution: the solution develops layers of width ~ alpha^(-1/3) (the Airy scale of (1)), so the
default number of intervals grows like alpha_max^(1/3) (see :func:`auto_nodes`). A run whose
default resolution would exceed the cap (:data:`MAX_NODES`) is refused up front (ValueError), and
a branch whose Chebyshev tail exceeds ``ReferenceParams.max_tail`` anywhere is reported with
status "unresolved" (not a success).
"""

from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from functools import cached_property
from typing import Callable

import numpy as np
from numpy.polynomial import chebyshev as C

from drod.blas import blas_threads
from drod.quantities import check_alpha, check_int, check_n, check_real
from drod.status import NumericalFailure, check_status
from drod.reference.continuation import ContinuationParams, continue_branch, newton_fixed_p
from drod.reference.eigen import shifted_inverse_iteration

# LAPACK's selected-eigenvalue symmetric solver (syevx) and Cholesky (potrf / potrs), called
# directly (no wrapper cost): numpy has only all eigenvalues and no reusable factorisation
from scipy.linalg import eigh as _eigh

__all__ = [
    "ReferenceParams",
    "ChebyshevGrid",
    "RodBVP",
    "Solution",
    "Fold",
    "StablePiece",
    "BranchNode",
    "Branch",
    "compute_branch",
    "default_alpha_max",
    "equilibrium",
    "stable_solutions",
    "auto_nodes",
    "MAX_NODES",
    "STATE_MATCH_TOL",
    "fold_pieces",
    "match_state",
]

# Largest max-norm distance (rad) between a discrete rod's edge angles and a reference solution's
# theta at the edge midpoints for the two to be the same equilibrium (Branch.match_state). The value
# the rerun recorder used (drod/ramp/observers.py): coexisting stable states differ by a coil's
# worth (~3 rad at the tip), while the DER's own error is ~0.7 n^2 h^2 rad (< 0.01 at the
# resolution rule N >= 10 n) and the landing states of the committed scenarios lie within 0.052 rad
# of their reference states (measured: their jumps.json, landing_shape_error).
STATE_MATCH_TOL = 0.5

# Largest default number of Chebyshev intervals: dense solves are O(M^3) per step (M = 400 is
# ~10 ms on this machine), and round-off of the spectral D2 (entries ~M^4) reaches ~1e-9 there.
MAX_NODES = 400


def default_alpha_max(n: float) -> float:
    """25 n^3: just past the last upper fold. The last (highest) upper fold of n = 2..7 sits at
    22.8 n^3 to within 0.5 % (results/reference/folds.md), and the branch must pass it before it can
    leave [0, alpha_max], so 25 n^3 goes just past the last fold with a ~10 % margin."""
    return 25.0 * n**3


def auto_nodes(n: float, alpha_max: float) -> int:
    """Default number of Chebyshev intervals M for windings ``n`` up to load ``alpha_max``.

    M = 48 + 6 * (alpha_max^(1/3) + 2 n), rounded up to a multiple of 8, capped at 400. The
    alpha^(1/3) term resolves the Airy-scale layer of (1), the n term the rest curvature's
    oscillation (n full turns of cos theta). The constants were fitted so that doubling M changes
    every fold of n = 2..7 by < 1e-10 relative (tests/test_reference.py checks < 1e-8) -
    Chebyshev coefficients of theta then decay to ~1e-14 before the last mode.
    """
    return int(min(MAX_NODES, _nodes_needed(n, alpha_max)))


def _nodes_needed(n: float, alpha_max: float) -> int:
    m = 48 + 6.0 * (max(alpha_max, 0.0) ** (1.0 / 3.0) + 2.0 * n)
    return 8 * math.ceil(m / 8)


def nodes_needed(n: float, alpha_max: float) -> int:
    """The Chebyshev intervals the rule of :func:`auto_nodes` asks for, before the cap
    :data:`MAX_NODES`: compute_branch refuses an (n, alpha_max) above the cap unless n_nodes is
    given (the command line checks this up front, with its own advice)."""
    return _nodes_needed(n, alpha_max)


@dataclasses.dataclass(frozen=True)
class ReferenceParams:
    """Discretisation and continuation controls of the reference solver."""

    # Chebyshev intervals M (M + 1 nodes); None = auto_nodes(n, alpha_max).
    n_nodes: int | None = None
    # Arclength weight: alpha_scale is the change in alpha counting like an RMS change of 1 rad
    # in theta (p_scale of drod.continuation). None = alpha_max / (2 pi n): over the whole run alpha
    # sweeps alpha_max while theta changes by O(2 pi n), so both parts weigh alike. This weight
    # sets the step economy only: which folds are found does not depend on it (guard (G) on the
    # stability eigenvalue, tests with alpha_scale 3 and 1e4).
    alpha_scale: float | None = None
    # Initial / maximal step in that weighted arclength. The whole branch has length
    # ~ 2 pi n * sqrt(2) * (1 + number of folds); ds_max = 0.4 gives >= ~20 points per fold
    # loop for n = 2..7 while the guards (angle, distance, Newton count) keep it honest.
    ds: float = 0.05
    ds_max: float = 0.4
    # Floor: below this the run fails with status "step_too_small" (never silently).
    ds_min: float = 1e-8
    max_steps: int = 5000
    # Newton on the W-norm of the update (see drod.continuation); quadratic convergence puts the
    # remaining error at ~1e-18, i.e. round-off. Not smaller: the round-off floor of an update
    # with the Chebyshev D2 (entries ~M^4) is ~1e-11 (M = 112) to ~3e-10 (M = 400).
    newton_tol: float = 1e-9
    newton_max_iter: int = 8
    # step growth: x ds_grow after a step that needed <= newton_easy_iter Newton iterations
    # (ContinuationParams defaults: 1.5 and 3).
    ds_grow: float = 1.5
    newton_easy_iter: int = 3
    # max angle between successive tangents (rad) and corrector distance ratio: see
    # ContinuationParams (same defaults, same reasoning).
    max_angle: float = 0.3
    max_distance_ratio: float = 0.25
    # relative bracket in arclength at which fold location stops; p is quadratic in arclength at
    # a fold, so the fold alpha is then exact to round-off (<< the 1e-10 relative asked for).
    fold_tol: float = 1e-10
    # BLAS threads for the dense solves / eigenvalues (None = leave the process setting alone);
    # 1 is fastest for these matrix sizes, see the module docstring.
    blas_threads: int | None = 1
    # Tunnelling guard (G) on the lowest stability eigenvalue (drod.reference.continuation):
    # rtol < 1 is what the proof needs (0.5 leaves a factor 2); the floor 1e-6 (eigenvalue units
    # 1/L^2; pi^2/4 at the rest shape) sits four orders above the eigenvalue's round-off
    # (~1e-10, measured) and hides only pairs of relative width ~1e-9 or less.
    monitor_rtol: float = 0.5
    monitor_floor: float = 1e-6
    # Chord (Shamanskii) Newton in the corrector (see ContinuationParams.chord).
    chord: bool = True
    # equilibrium() follows the branch only to reach alpha (its answer is a final Newton solve at
    # alpha), so it may take long steps: ds_max 4 (initial ds = ds_max / 8) with all guards on
    # (angle, distance, monitor (G), stop at the first fold). Measured n = 2, alpha = 100: 13 ms
    # instead of 39 ms at ds_max 0.4, the same solution to 1e-11.
    equilibrium_ds_max: float = 4.0
    # A branch whose Chebyshev tail (Solution.chebyshev_tail) exceeds this at any point is
    # "unresolved": a resolved theta has its top modes at round-off (< 1e-12 at the default M,
    # tests), while e.g. n = 2 at alpha 1e9 with M = 400 has 6e-5.
    max_tail: float = 1e-8

    def __post_init__(self):
        check_int("n_nodes", self.n_nodes, low=8, high=2000, allow_none=True)
        check_real("alpha_scale", self.alpha_scale, low=0.0, allow_none=True)
        check_real("max_tail", self.max_tail, low=0.0, high=1.0)
        check_int("blas_threads", self.blas_threads, allow_none=True)
        check_real("equilibrium_ds_max", self.equilibrium_ds_max, low=0.0)
        # remaining fields are validated by ContinuationParams (same names and rules)
        self.continuation(p_scale=1.0, p_max=1.0)

    def continuation(self, *, p_scale: float, p_max: float, max_folds=None) -> ContinuationParams:
        return ContinuationParams(
            ds=self.ds, ds_min=self.ds_min, ds_max=self.ds_max, p_min=0.0, p_max=p_max,
            max_steps=self.max_steps, u_weight=1.0, p_scale=p_scale, newton_tol=self.newton_tol,
            newton_max_iter=self.newton_max_iter, ds_grow=self.ds_grow,
            newton_easy_iter=self.newton_easy_iter, max_angle=self.max_angle,
            max_distance_ratio=self.max_distance_ratio, fold_tol=self.fold_tol, max_folds=max_folds,
            monitor_rtol=self.monitor_rtol, monitor_floor=self.monitor_floor, chord=self.chord)


class ChebyshevGrid:
    """Chebyshev-Lobatto grid on [0, 1] with M intervals: nodes s (M+1,), d/ds matrix D, D2,
    integration-from-0 matrix Q (exact for the interpolant), Clenshaw-Curtis weights w (M+1,).
    Read-only once built; :meth:`get` shares one per M."""

    # a few grids are in use at once (one per resolution of a run); bound the memory of sweeps
    _cache: "OrderedDict[int, ChebyshevGrid]" = OrderedDict()
    _CACHE_SIZE = 8

    @classmethod
    def get(cls, m: int) -> "ChebyshevGrid":
        g = cls._cache.get(m)
        if g is None:
            g = cls._cache[m] = cls(m)
            while len(cls._cache) > cls._CACHE_SIZE:
                cls._cache.popitem(last=False)
        else:
            cls._cache.move_to_end(m)
        return g

    def __init__(self, m: int):
        self.m = m
        j = np.arange(m + 1)
        x = np.cos(np.pi * j / m)  # 1 .. -1 (Trefethen, Spectral Methods in MATLAB, cheb.m)
        c = np.where((j == 0) | (j == m), 2.0, 1.0) * (-1.0) ** j
        # x_i - x_j via the trigonometric identity (Don & Solomonoff): no cancellation
        jj = j[:, None]
        dX = 2.0 * np.sin(np.pi * (jj + j) / (2 * m)) * np.sin(np.pi * (j - jj) / (2 * m))
        Dx = np.outer(c, 1.0 / c) / (dX + np.eye(m + 1))
        Dx -= np.diag(Dx.sum(axis=1))  # negative-sum trick: exact derivative of constants
        self.s = (1.0 - x) / 2.0  # 0 .. 1
        self.s[0], self.s[-1] = 0.0, 1.0
        self.D = -2.0 * Dx  # ds = -dx / 2
        self.D2 = self.D @ self.D
        t = 2.0 * self.s - 1.0  # Chebyshev variable of numpy's series, ascending
        self.V_inv = np.linalg.inv(C.chebvander(t, m))  # values -> coefficients
        cint = np.zeros((m + 2, m + 1))
        for k in range(m + 1):
            e = np.zeros(m + 1)
            e[k] = 1.0
            cint[:, k] = C.chebint(e, lbnd=-1.0)
        self.Q = 0.5 * C.chebvander(t, m + 1) @ cint @ self.V_inv
        self.Q[0] = 0.0
        self.w = self.Q[-1].copy()  # Clenshaw-Curtis weights on [0, 1]
        # elimination of the eigenproblem's boundary rows: v = P v_int, v_0 = 0,
        # D[m] v = 0  =>  v_m = -D[m, 1:m] v_int / D[m, m]
        P = np.zeros((m + 1, m - 1))
        P[1:m, :] = np.eye(m - 1)
        P[m, :] = -self.D[m, 1:m] / self.D[m, m]
        self.P = P
        # weak form of (4) on nodes 1..M (v_0 = 0): C0 = W^-1/2 D1^T W D1 W^-1/2 (M, M)
        d1 = self.D[:, 1:]
        r = 1.0 / np.sqrt(self.w[1:])
        self.B = np.sqrt(self.w)[:, None] * d1 * r[None, :]  # (M+1, M): C0 = B^T B
        c0 = self.B.T @ self.B
        self.C0 = 0.5 * (c0 + c0.T)  # symmetric up to round-off; make it exactly so
        self.d2_norm = float(np.max(np.sum(np.abs(self.D2), axis=1)))  # inf-norm of D2

    def stability_matrix(self, q: np.ndarray) -> np.ndarray:
        """C = C0 - diag(q[1:]) (M, M), symmetric: the weak form of (4) for the potential
        q = alpha (1 - s) sin theta at the nodes (M+1,)."""
        c = self.C0.copy()
        c[np.diag_indices(self.m)] -= q[1:]
        return c

    def _rayleigh(self, q, v):
        bv = self.B @ v
        return float((bv @ bv - np.dot(q[1:] * v, v)) / (v @ v))

    def lowest_eigenpair(self, q: np.ndarray, hint=None) -> tuple[float, np.ndarray]:
        """(lambda_0, v) of (4) for the potential q (M+1,); ``hint`` = a previous (lambda, v) of a
        nearby potential (along a branch) makes it ~2x cheaper: shifted inverse iteration.

        With a hint: sigma = lambda_hint - (0.05 |lambda_hint| + 0.5) is certified below every
        eigenvalue by a successful Cholesky factorisation of C - sigma I (Sylvester: C - sigma I
        is positive definite), so inverse iteration from v_hint converges to lambda_0 (the
        eigenvalue nearest sigma) at the rate (lambda_0 - sigma) / (lambda_1 - sigma); it stops
        when the residual |C x - rho x| is below 1e-8 (1 + |rho|) (rho then exact to ~r^2 / gap),
        and a second Cholesky at rho - 2 r certifies that no eigenvalue lies below, i.e. that rho is
        lambda_0 and not a higher one. Anything failing falls back to :meth:`lowest_eigenvalue`'s
        direct solve. Same value either way to ~1e-13."""
        if hint is not None:
            out = self._inverse_iteration(q, hint)
            if out is not None:
                return out
        c = self.stability_matrix(q)
        v = _eigh(c, subset_by_index=[0, 0], driver="evx", check_finite=False)[1][:, 0]
        return self._rayleigh(q, v), v

    def _inverse_iteration(self, q, hint):
        lam_h, v = hint
        qi = q[1:]

        def quotient(x):
            bx = self.B @ x
            rho = float(bx @ bx - np.dot(qi * x, x))
            return rho, float(np.linalg.norm(self.B.T @ bx - qi * x - rho * x))

        return shifted_inverse_iteration(self.stability_matrix(q), lam_h, v, quotient, max_iterations=12)

    def lowest_eigenvalue(self, q: np.ndarray) -> float:
        """Lowest eigenvalue of (4) for the potential q (M+1,) at the nodes (1/L^2).

        The eigenvector comes from LAPACK (selected-eigenvalue syevx); the eigenvalue is its
        Rayleigh quotient evaluated as (|B v|^2 - sum q v^2) / |v|^2 with C0 = B^T B: a sum of
        squares, accurate to ~eps |q|, where the eigensolver's own value is only accurate to
        ~eps |C0| ~ eps M^4 (4e-7 at M = 400, measured); the quotient's error is quadratic in the
        eigenvector's."""
        return self.lowest_eigenpair(q)[0]

    def coefficients(self, values: np.ndarray) -> np.ndarray:
        return self.V_inv @ values

    def interpolant(self, values: np.ndarray) -> Callable:
        coef = self.coefficients(values)

        def f(s):
            return C.chebval(2.0 * np.asarray(s, dtype=float) - 1.0, coef)

        return f


class RodBVP:
    """The rod problem (1) on a Chebyshev grid: F(theta, alpha) = 0 with theta the node values
    (M+1,) [rad]. Rows: 0 the clamp theta(0) = 0, 1..M-1 the ODE, M the natural condition
    theta'(1) + 2 pi n = 0. Implements the continuation protocol in alpha (``residual``,
    ``jacobian``, ``jacobian_p`` = dF/dalpha) and also dF/dn (``jacobian_n``: n enters only through
    the natural condition, so it is 2 pi in row M). ``n`` may be changed in place (``with_n``
    returns a copy), which a continuation in n uses."""

    def __init__(self, n: float, grid: "ChebyshevGrid"):
        self.n, self.g = float(n), grid
        self.k0 = 2.0 * math.pi * self.n
        self.one_minus_s = 1.0 - grid.s
        self._eig_hint = None  # last (eigenvalue, eigenvector) of monitor()

    @property
    def grid(self) -> "ChebyshevGrid":
        return self.g

    def with_n(self, n: float) -> "RodBVP":
        return RodBVP(n, self.g)

    def monitor(self, th, alpha) -> float:
        """Lowest eigenvalue of the stability operator (4) at (theta, alpha): the scale-free
        quantity of the continuation's tunnelling guard (zero exactly at folds). Runs with the
        caller's BLAS threads (compute_branch sets ReferenceParams.blas_threads around the whole
        run; a per-call threadpool_limits re-reads the thread pools and cost ~1.5 ms a call)."""
        lam, v = self.g.lowest_eigenpair(alpha * self.one_minus_s * np.sin(th), self._eig_hint)
        self._eig_hint = (lam, v)  # the next call is usually a nearby point of the same branch
        return lam

    def residual_floor(self, th, alpha) -> float:
        """Round-off level of max|F| at (theta, alpha): 64 eps times the largest term, the
        spectral D2 (row sums ~M^4) acting on theta, or the load alpha."""
        return 64.0 * np.finfo(float).eps * (self.g.d2_norm * float(np.max(np.abs(th))) + alpha + self.k0)

    def rest_shape(self) -> np.ndarray:
        """theta = -2 pi n s at the nodes: the exact solution at alpha = 0."""
        return -self.k0 * self.g.s

    def jacobian_n(self, th, alpha):
        """dF/dn (M+1,): 2 pi in the natural-condition row, zero elsewhere."""
        jn = np.zeros(self.g.m + 1)
        jn[-1] = 2.0 * math.pi
        return jn

    def jacobian_alpha(self, th, alpha):
        """dF/dalpha (M+1,) (alias of the protocol's ``jacobian_p``)."""
        return self.jacobian_p(th, alpha)

    def residual(self, th, alpha):
        g = self.g
        r = g.D2 @ th - alpha * self.one_minus_s * np.cos(th)
        r[0] = th[0]
        r[-1] = g.D[-1] @ th + self.k0
        return r

    def jacobian(self, th, alpha):
        g = self.g
        J = g.D2 + np.diag(alpha * self.one_minus_s * np.sin(th))
        J[0] = 0.0
        J[0, 0] = 1.0
        J[-1] = g.D[-1]
        return J

    def jacobian_p(self, th, alpha):
        jp = -self.one_minus_s * np.cos(th)
        jp[0] = 0.0
        jp[-1] = 0.0
        return jp

    def alpha_tangent(self, th, alpha):
        """The branch tangent d theta / d alpha (M+1,) at a solution (theta, alpha) that is not a
        fold: -F_theta^-1 F_alpha, the direction the continuation stores as ``Branch.tangent``
        (there t_u / t_p), at any alpha (the fit's model curves off the branch points)."""
        return -np.linalg.solve(self.jacobian(th, alpha), self.jacobian_p(th, alpha))


@dataclasses.dataclass(frozen=True, eq=False)
class Solution:
    """One equilibrium: node values ``theta_nodes`` (M+1,) on the Chebyshev grid, windings n, load
    alpha. ``theta(s)``, ``x(s)``, ``y(s)``, ``hamiltonian(s)`` are vectorised spectral
    interpolants (s in [0, 1], any shape), as is ``curvature(s)`` = theta'(s). Lengths in units
    of L, angles in radians, energy in units of K/L."""

    n: float
    alpha: float
    theta_nodes: np.ndarray
    grid: ChebyshevGrid = dataclasses.field(repr=False)
    # lowest eigenvalue of (4) if already known (the continuation computes it at every point)
    known_min_eigenvalue: float | None = dataclasses.field(default=None, repr=False)

    @property
    def s_nodes(self) -> np.ndarray:
        return self.grid.s

    @cached_property
    def _derived(self):
        g, th, a = self.grid, self.theta_nodes, self.alpha
        dth = g.D @ th
        xs = g.Q @ np.cos(th)
        ys = g.Q @ np.sin(th)
        integrand = 0.5 * (dth + 2.0 * math.pi * self.n) ** 2 + a * (1.0 - g.s) * np.sin(th)  # (2)
        energy = float(g.w @ integrand)
        q = a * (1.0 - g.s) * np.sin(th)
        h = -q + 0.5 * dth**2 - a * ys  # (3)
        if self.known_min_eigenvalue is not None:
            lam = float(self.known_min_eigenvalue)
        else:
            with blas_threads(1):
                lam = g.lowest_eigenvalue(q)  # (4), weak form
        # resolution diagnostic: largest Chebyshev coefficient of theta among the top 10 % of
        # modes, relative to the largest (round-off level ~1e-15 when resolved)
        c = np.abs(g.coefficients(th))
        tail = float(np.max(c[-max(2, (g.m + 1) // 10):]) / max(np.max(c), 1e-300))
        return dth, xs, ys, energy, h, lam, tail

    @property
    def clamp_curvature(self) -> float:
        return float(self._derived[0][0])

    @property
    def tip_angle(self) -> float:
        return float(self.theta_nodes[-1])

    @property
    def tip_x(self) -> float:
        return float(self._derived[1][-1])

    @property
    def tip_y(self) -> float:
        return float(self._derived[2][-1])

    @property
    def energy(self) -> float:
        return self._derived[3]

    @property
    def min_eigenvalue(self) -> float:
        return self._derived[5]

    @property
    def stable(self) -> bool:
        return self.min_eigenvalue > 0.0

    @property
    def chebyshev_tail(self) -> float:
        """max |c_k| over the top 10 % of Chebyshev modes of theta / max |c_k| (resolution check)."""
        return self._derived[6]

    @property
    def hamiltonian_nodes(self) -> np.ndarray:
        return self._derived[4]

    @property
    def hamiltonian_spread(self) -> float:
        h = self._derived[4]
        return float(h.max() - h.min())

    def theta(self, s):
        return self.grid.interpolant(self.theta_nodes)(s)

    def curvature(self, s):
        """theta'(s) (1/L), spectral interpolant of D theta."""
        return self.grid.interpolant(self._derived[0])(s)

    def x(self, s):
        return self.grid.interpolant(self._derived[1])(s)

    def y(self, s):
        return self.grid.interpolant(self._derived[2])(s)

    def hamiltonian(self, s):
        return self.grid.interpolant(self._derived[4])(s)


@dataclasses.dataclass(frozen=True, eq=False)
class Fold:
    """A fold of the branch: ``kind`` "upper" (alpha local max along the branch: an up-ramp jumps
    here) or "lower" (local min); ``bracket`` = (lo, hi), an alpha interval that contains the
    fold (see drod.reference.continuation.FoldPoint.bracket; width ~1e-10 relative when
    ``located``; when not, the secant locator failed and ``alpha`` is only known to lie in the
    bracket: consumers do not use it as exact); ``neighbours`` = (alpha at branch point ``index``, alpha at ``index + 1``), the
    accepted points on either side along the branch: the fold lies between them in arclength, so
    its alpha is >= both (upper) or <= both (lower)."""

    solution: Solution
    kind: str
    bracket: tuple[float, float]
    index: int
    located: bool = True
    neighbours: tuple[float, float] = (math.nan, math.nan)
    # the continuation's unit tangent (dtheta (M+1,), dalpha) at the fold, in its weighted arclength
    tangent: np.ndarray | None = dataclasses.field(default=None, repr=False)

    @property
    def alpha(self) -> float:
        return self.solution.alpha

    @property
    def clamp_curvature(self) -> float:
        return self.solution.clamp_curvature

    @property
    def tip_angle(self) -> float:
        return self.solution.tip_angle

    @property
    def tip_x(self) -> float:
        return self.solution.tip_x

    @property
    def tip_y(self) -> float:
        return self.solution.tip_y


_COLUMNS = ("alpha", "clamp_curvature", "tip_angle", "tip_x", "tip_y", "energy", "min_eigenvalue",
            "stable", "hamiltonian_spread", "chebyshev_tail")


@dataclasses.dataclass(frozen=True, eq=False)
class Branch:
    """The branch from the rest shape: K points in branch order. Arrays have shape (K,)."""

    n: float
    alpha_max: float
    n_nodes: int
    alpha: np.ndarray
    clamp_curvature: np.ndarray
    tip_angle: np.ndarray
    tip_x: np.ndarray
    tip_y: np.ndarray
    energy: np.ndarray
    min_eigenvalue: np.ndarray
    stable: np.ndarray
    hamiltonian_spread: np.ndarray
    chebyshev_tail: np.ndarray  # resolution check, see Solution.chebyshev_tail
    folds: list[Fold]
    status: str
    message: str
    n_rejected: int
    theta_nodes: np.ndarray = dataclasses.field(repr=False)  # (K, M+1)
    grid: ChebyshevGrid = dataclasses.field(repr=False)
    # the continuation's unit tangents (dtheta (M+1,), dalpha) at the points, (K, M+2), in its
    # weighted arclength (drod.reference.continuation, inner product (W)); None if not known
    tangent: np.ndarray | None = dataclasses.field(default=None, repr=False)

    @property
    def success(self) -> bool:
        """True for status "left_domain" / "max_folds"; "unresolved" (Chebyshev tail above
        ReferenceParams.max_tail), "unlocated_fold" (a fold only bracketed), "step_too_small",
        "max_steps", "start_failed" are failures (drod.status.BRANCH)."""
        return self.status in ("left_domain", "max_folds")

    def __len__(self) -> int:
        return self.alpha.size

    def solution(self, k: int) -> Solution:
        return Solution(self.n, float(self.alpha[k]), self.theta_nodes[k], self.grid,
                        float(self.min_eigenvalue[k]))

    def problem(self) -> "RodBVP":
        """The discretised problem this branch solves (same n, same grid)."""
        return RodBVP(self.n, self.grid)

    def nodes(self) -> "list[BranchNode]":
        """The branch points in branch order with each located fold inserted between the two points
        that bracket it in arclength (``stable`` None and ``fold`` set at a fold, which joins the
        runs on either side): the one walk of the branch that pieces, plots and recordings use."""
        fold_after = {f.index: f for f in self.folds}
        out = []
        tan = self.tangent
        for k in range(len(self)):
            out.append(BranchNode(float(self.alpha[k]), self.theta_nodes[k], bool(self.stable[k]), None,
                                  None if tan is None else tan[k]))
            f = fold_after.get(k)
            if f is not None and k + 1 < len(self):
                out.append(BranchNode(f.alpha, f.solution.theta_nodes, None, f, f.tangent))
        return out

    @cached_property
    def stable_pieces(self) -> "list[StablePiece]":
        """The stable pieces of the branch in branch order: piece 0 is connected to the rest shape,
        piece k is the one a slowly loaded filament reaches after k upward snaps (each upper fold
        ends a piece; the next stable piece begins at the following lower fold). A piece is a
        maximal run of stable points not crossing a fold, with the bounding folds as its ends."""
        return _stable_pieces(self)

    def solutions_at(self, alpha: float) -> "list[tuple[StablePiece, Solution]]":
        """Every stable equilibrium at load ``alpha``: one (piece, Solution) per stable piece whose
        alpha range holds ``alpha``, refined by Newton at fixed alpha from the linear
        interpolation along that piece. A piece whose refinement fails or lands on an unstable
        state (within round-off of a fold) is left out."""
        alpha = check_alpha(alpha)
        out = []
        for piece in self.stable_pieces:
            if not piece.alpha_min <= alpha <= piece.alpha_max:
                continue
            sol = piece.solution_at(self, alpha)
            if sol is not None:
                out.append((piece, sol))
        return out

    def match_state(self, alpha: float, *, edge_angles: np.ndarray | None = None, tip_angle: float | None = None,
                    tol: float | None = STATE_MATCH_TOL, refine: bool = True):
        """:func:`match_state` on this branch."""
        return match_state(self, alpha, edge_angles=edge_angles, tip_angle=tip_angle, tol=tol, refine=refine)

    def to_rows(self) -> list[dict]:
        rows = []
        for k in range(len(self)):
            row = {c: getattr(self, c)[k].item() for c in _COLUMNS}
            row["stable"] = "true" if self.stable[k] else "false"
            rows.append(row)
        return rows


def match_state(branch, alpha: float, *, edge_angles: np.ndarray | None = None, tip_angle: float | None = None,
                tol: float | None = STATE_MATCH_TOL, refine: bool = True):
    """The stable reference state a discrete state at load ``alpha`` sits on (``branch``: a
    :class:`Branch`, or anything with its ``solutions_at`` / ``stable_pieces``): among the stable
    pieces holding ``alpha``, the one closest in shape. With the discrete rod's edge angles
    ``edge_angles`` (N,) (at the edge midpoints s = (j + 1/2)/N) the distance is
    max_j |phi_j - theta(s_j)| (rad); without them, |tip angle difference| (rad). ``refine``:
    each piece's state by Newton at fixed alpha (:meth:`solutions_at`); False: the piece's
    linear interpolation (:meth:`StablePiece.guess`, microseconds, ~1e-3 rad off). Returns
    (piece, Solution, distance) or None when no stable state exists at alpha or the nearest is
    farther than ``tol`` (default :data:`STATE_MATCH_TOL`; None: no threshold).

    Not the clamp curvature: states at the same tip height share it (first integral
    kappa0^2 = 4 pi^2 n^2 - 2 alpha y_tip), so it cannot tell the branch a rod landed on from
    the one it left. The one answer to "which reference state is this DER state?" (the ramp
    check, the recorder and the plots)."""
    if edge_angles is None and tip_angle is None:
        raise ValueError("match_state needs the edge angles or the tip angle")
    alpha = check_alpha(alpha)
    if refine:
        cands = branch.solutions_at(alpha)
    else:
        cands = [(p, Solution(branch.n, alpha, p.guess(alpha), branch.grid)) for p in branch.stable_pieces
                 if p.alpha_min <= alpha <= p.alpha_max and p.alphas.size >= 2]
    if edge_angles is not None:
        phi = np.asarray(edge_angles, dtype=float)
        s = (np.arange(phi.size) + 0.5) / phi.size
        dists = [float(np.max(np.abs(phi - th))) for th in _thetas_at([sol for _, sol in cands], s)]
    else:
        dists = [abs(float(tip_angle) - sol.tip_angle) for _, sol in cands]
    best = None
    for (piece, sol), dist in zip(cands, dists):
        if best is None or dist < best[2]:
            best = (piece, sol, dist)
    if best is not None and tol is not None and best[2] > tol:
        return None
    return best


def _thetas_at(sols, s: np.ndarray) -> list[np.ndarray]:
    """[sol.theta(s) for sol in sols], bit for bit, at ~1/2 to 1/K of the cost: match_state's cost
    is numpy's Clenshaw recurrence (chebval: 3 array operations per Chebyshev mode, ~0.4 ms for
    M = 120 and 50 points), so K Solutions on one grid are evaluated in one recurrence over (K,
    s.size) arrays (numpy's own chebval, elementwise the same operations), and a single one with
    its coefficients as Python floats (the same IEEE double operations, without numpy's scalar
    indexing). Other solution types (a duck-typed branch's) through their own ``theta``."""
    if not sols or not all(isinstance(x, Solution) and x.grid is sols[0].grid for x in sols) or sols[0].grid.m < 2:
        return [x.theta(s) for x in sols]
    x = 2.0 * np.asarray(s, dtype=float) - 1.0  # as ChebyshevGrid.interpolant
    if len(sols) > 1:
        coef = np.array([g.grid.coefficients(g.theta_nodes) for g in sols])  # (K, M+1)
        return list(C.chebval(x, coef.T))
    c = sols[0].grid.coefficients(sols[0].theta_nodes).tolist()
    # numpy.polynomial.chebyshev.chebval's recurrence, line for line (len(c) >= 3)
    x2 = 2 * x
    c0, c1 = c[-2], c[-1]
    for i in range(3, len(c) + 1):
        tmp = c0
        c0 = c[-i] - c1
        c1 = tmp + c1 * x2
    return [c0 + c1 * x]


@dataclasses.dataclass(frozen=True, eq=False)
class StablePiece:
    """One stable piece of a branch: ``index`` in branch order (0 = connected to the rest shape),
    its alpha range [alpha_min, alpha_max], and the nodes it interpolates (branch points, with the
    bounding fold points added): ``alphas`` (K,) monotonic and ``thetas`` (K, M+1). ``lower_fold``
    / ``upper_fold`` are the bounding folds (None at the rest shape / the end of the branch)."""

    index: int
    alphas: np.ndarray = dataclasses.field(repr=False)
    thetas: np.ndarray = dataclasses.field(repr=False)
    lower_fold: "Fold | None" = None
    upper_fold: "Fold | None" = None

    @property
    def located(self) -> bool:
        """Both bounding folds located (an unlocated one's alpha is only bracketed: the piece's
        ends are then not exact)."""
        return all(f is None or f.located for f in (self.lower_fold, self.upper_fold))

    @property
    def alpha_min(self) -> float:
        return float(min(self.alphas[0], self.alphas[-1]))

    @property
    def alpha_max(self) -> float:
        return float(max(self.alphas[0], self.alphas[-1]))

    def guess(self, alpha: float) -> np.ndarray:
        """Linear interpolation of theta along the piece at ``alpha`` (M+1,)."""
        a = self.alphas
        order = 1 if a[-1] >= a[0] else -1
        aa, th = (a, self.thetas) if order == 1 else (a[::-1], self.thetas[::-1])
        k = int(np.searchsorted(aa, alpha))
        k = min(max(k, 1), aa.size - 1)
        lam = 0.0 if aa[k] == aa[k - 1] else (alpha - aa[k - 1]) / (aa[k] - aa[k - 1])
        return (1 - lam) * th[k - 1] + lam * th[k]

    def solution_at(self, branch: "Branch", alpha: float) -> "Solution | None":
        """The equilibrium of this piece at ``alpha`` (Newton from :meth:`guess`), None if Newton
        fails or lands on an unstable state."""
        if self.alphas.size == 1:
            return None
        sol = _refine(branch, self.guess(alpha), alpha)
        if sol is None or not sol.stable:
            return None
        return sol


@dataclasses.dataclass(frozen=True, eq=False)
class BranchNode:
    """A point of :meth:`Branch.nodes`: load ``alpha``, node values ``theta`` (M+1,), ``stable``
    (None at a fold), the ``fold`` (None at an ordinary branch point) and the branch's stored unit
    tangent there (M+2,) (dtheta, dalpha) (None if the branch has none)."""

    alpha: float
    theta: np.ndarray = dataclasses.field(repr=False)
    stable: bool | None
    fold: "Fold | None" = None
    tangent: np.ndarray | None = dataclasses.field(default=None, repr=False)


def fold_pieces(folds) -> "list[tuple[int, Fold | None, Fold | None]]":
    """The stable pieces that bare folds (``kind``, ``alpha``, in branch order) imply, for a branch
    from the rest shape whose every piece between its folds is stable: folds alternate upper,
    lower, upper, ..., and piece k runs from the k-th lower fold to the k-th upper fold (piece 0
    from the rest shape, the last to infinity). Returns (index, lower fold or None, upper fold or
    None) per piece: the one rule of drod.ramp.check's predictions from folds and
    drod.reference.FoldMap.stable_count (a fold's ``located`` flag travels with it)."""
    uppers = [f for f in folds if f.kind == "upper"]
    lowers = [f for f in folds if f.kind == "lower"]
    out = []
    for k in range(len(uppers) + 1):
        lo = lowers[k - 1] if 0 < k <= len(lowers) else None
        if k > 0 and lo is None:
            break
        out.append((k, lo, uppers[k] if k < len(uppers) else None))
    return out


def _stable_pieces(branch) -> "list[StablePiece]":
    pieces, run, lower = [], [], None
    for node in branch.nodes():
        a, u, st, f = node.alpha, node.theta, node.stable, node.fold
        if f is not None:
            if run:
                run.append((f.alpha, u))
                pieces.append((run, lower, f))
                run = []
            lower = f
            continue
        if st:
            if not run and lower is not None:
                run.append((lower.alpha, lower.solution.theta_nodes))
            run.append((a, u))
        elif run:
            pieces.append((run, lower, None))
            run = []
    if run:
        pieces.append((run, lower, None))
    out = []
    for run, lo, hi in pieces:
        if len(run) < 2:
            continue
        out.append(StablePiece(index=len(out), alphas=np.array([a for a, _ in run]),
                               thetas=np.array([u for _, u in run]),
                               lower_fold=lo if lo is not None and lo.kind == "lower" else None,
                               upper_fold=hi if hi is not None and hi.kind == "upper" else None))
    return out


def _make_branch(n, alpha_max, grid, res, max_tail) -> Branch:
    sols = [Solution(n, pt.p, pt.u, grid, pt.monitor) for pt in res.points]
    arr = lambda name: np.array([getattr(s, name) for s in sols], dtype=float)  # noqa: E731
    folds = [Fold(Solution(n, f.point.p, f.point.u, grid, f.point.monitor), f.kind, f.bracket, f.index,
                  f.located, f.neighbours, np.append(f.point.t_u, f.point.t_p)) for f in res.folds]
    lam = arr("min_eigenvalue")
    theta = np.array([s.theta_nodes for s in sols]) if sols else np.zeros((0, grid.m + 1))
    tail = arr("chebyshev_tail")
    status, message = res.status, res.message
    if tail.size and res.success and float(np.max(tail)) > max_tail:
        k = int(np.argmax(tail))
        status = "unresolved"
        message = (f"unresolved: Chebyshev tail {tail[k]:.1e} > max_tail = {max_tail:g} at alpha = "
                   f"{res.points[k].p:.6g} with M = {grid.m} intervals (n_nodes too small for this "
                   f"n / alpha_max); {res.message}")
    elif res.success and not all(f.located for f in folds):
        bad = [f for f in folds if not f.located]
        status = "unlocated_fold"
        message = (f"unlocated_fold: {len(bad)} fold(s) only bracketed, not located (the first near alpha = "
                   f"{bad[0].alpha:.6g} in [{bad[0].bracket[0]:.6g}, {bad[0].bracket[1]:.6g}]); {res.message}")
    check_status("branch", status)
    return Branch(n=n, alpha_max=alpha_max, n_nodes=grid.m, alpha=arr("alpha"),
                  clamp_curvature=arr("clamp_curvature"), tip_angle=arr("tip_angle"),
                  tip_x=arr("tip_x"), tip_y=arr("tip_y"), energy=arr("energy"),
                  min_eigenvalue=lam, stable=lam > 0, hamiltonian_spread=arr("hamiltonian_spread"),
                  chebyshev_tail=tail,
                  folds=folds, status=status, message=message, n_rejected=res.n_rejected,
                  theta_nodes=theta, grid=grid,
                  tangent=np.array([np.append(pt.t_u, pt.t_p) for pt in res.points]) if sols else None)


def _setup(n, alpha_max, params):
    prm = params if params is not None else ReferenceParams()
    if not isinstance(prm, ReferenceParams):
        raise ValueError(f"params must be a ReferenceParams, got {type(prm).__name__}")
    if prm.n_nodes is None and _nodes_needed(n, alpha_max) > MAX_NODES:
        raise ValueError(
            f"n = {n:g} up to alpha_max = {alpha_max:g} needs ~{_nodes_needed(n, alpha_max)} Chebyshev "
            f"intervals, above the cap {MAX_NODES} (the resolution grows like alpha_max^(1/3) + 2 n): "
            "lower n or alpha_max, or set ReferenceParams(n_nodes=...) explicitly")
    m = prm.n_nodes if prm.n_nodes is not None else auto_nodes(n, alpha_max)
    grid = ChebyshevGrid.get(m)
    scale = prm.alpha_scale if prm.alpha_scale is not None else max(alpha_max, 1.0) / (2 * math.pi * n)
    return prm, grid, scale


def compute_branch(n, *, alpha_max, params: ReferenceParams | None = None,
                   observer: Callable[[str, dict], None] | None = None,
                   max_folds: int | None = None) -> Branch:
    """Follow the branch from the rest shape (alpha = 0) until alpha leaves [0, alpha_max].

    ``n`` windings (> 0, any real), ``alpha_max`` > 0. ``observer(event, info)`` gets the
    continuation engine's "step"/"reject"/"fold" events. Never raises on non-convergence: check
    ``Branch.status`` ("left_domain" = success, "unresolved", "step_too_small", "max_steps",
    ...). Raises ValueError for bad input, including an (n, alpha_max) whose default resolution
    exceeds :data:`MAX_NODES`.
    """
    n = check_n(n)
    alpha_max = check_alpha(alpha_max, "alpha_max", allow_zero=False)
    prm, grid, scale = _setup(n, alpha_max, params)
    problem = RodBVP(n, grid)
    theta0 = problem.rest_shape()  # analytic, exact at alpha = 0
    with blas_threads(prm.blas_threads):
        res = continue_branch(problem, theta0, 0.0,
                              params=prm.continuation(p_scale=scale, p_max=alpha_max, max_folds=max_folds),
                              observer=observer)
        return _make_branch(n, alpha_max, grid, res, prm.max_tail)


def _refine(branch: Branch, guess: np.ndarray, alpha: float) -> Solution | None:
    with blas_threads(1):
        th = newton_fixed_p(branch.problem(), guess, alpha, tol=1e-9, max_iter=40)  # tol: as newton_tol
    if th is None:
        return None
    return Solution(branch.n, alpha, th, branch.grid)


def equilibrium(n, alpha, *, params: ReferenceParams | None = None) -> Solution:
    """The equilibrium at load ``alpha`` on the stable piece connected to the rest shape.

    Continues from alpha = 0; raises ValueError if ``alpha`` lies beyond the first (upper) fold,
    naming that fold's alpha (no such equilibrium: an impossible request), and
    :class:`drod.status.NumericalFailure` (a solver failure, not bad input: the CLI reports it as one
    line, exit 1) if the continuation or the final Newton refinement does not converge or the
    solution is unresolved. Returns a :class:`Solution`.
    """
    n = check_n(n)
    alpha = check_alpha(alpha)
    if alpha == 0.0:
        prm, grid, _ = _setup(n, 1.0, params)
        return Solution(n, 0.0, -2.0 * math.pi * n * grid.s, grid)
    prm = params if params is not None else ReferenceParams()
    if not isinstance(prm, ReferenceParams):
        raise ValueError(f"params must be a ReferenceParams, got {type(prm).__name__}")
    prm = dataclasses.replace(prm, ds=max(prm.equilibrium_ds_max / 8, prm.ds_min),
                              ds_max=prm.equilibrium_ds_max)
    branch = compute_branch(n, alpha_max=alpha, params=prm, max_folds=1)
    if branch.folds:
        f = branch.folds[0]
        raise ValueError(f"alpha = {alpha:g} lies beyond the first upper fold of n = {n:g} at "
                         f"alpha = {f.alpha:.10g}: no equilibrium connected to the rest shape")
    if branch.status != "left_domain":
        raise NumericalFailure(f"reference continuation to alpha = {alpha:g} failed for n = {n:g} "
                         f"({branch.status}): {branch.message}")
    a = branch.alpha
    k = int(np.searchsorted(a, alpha))  # a increasing before the first fold; a[k-1] < alpha <= a[k]
    k = min(max(k, 1), a.size - 1)
    lam = (alpha - a[k - 1]) / (a[k] - a[k - 1])
    guess = (1 - lam) * branch.theta_nodes[k - 1] + lam * branch.theta_nodes[k]
    sol = _refine(branch, guess, alpha)
    if sol is None:
        raise NumericalFailure(f"reference Newton refinement at alpha = {alpha:g} did not converge for n = {n:g}")
    return sol


def stable_solutions(n, alpha, *, branch: Branch | None = None,
                     params: ReferenceParams | None = None) -> list[Solution]:
    """Every stable equilibrium on the branch at load ``alpha``, in branch order (one per stable
    piece holding ``alpha``; see :meth:`Branch.solutions_at`). ``branch`` defaults to
    compute_branch(n, alpha_max=max(1.25 alpha, default_alpha_max(n))), which lies past the last
    fold, so every piece of the branch that reaches this alpha is included. Pass ``branch`` to
    avoid recomputing it."""
    n = check_n(n)
    alpha = check_alpha(alpha)
    if branch is None:
        branch = compute_branch(n, alpha_max=max(1.25 * alpha, default_alpha_max(n), 1.0), params=params)
    elif abs(branch.n - n) > 0:
        raise ValueError(f"branch was computed for n = {branch.n:g}, not n = {n:g}")
    return [sol for _, sol in branch.solutions_at(alpha)]
