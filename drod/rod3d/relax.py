"""Static equilibria of the 3D rod (drod/rod3d/model.py) by a modified Newton method on its banded
Hessian, and their stability.

Method ("newton-pd", host side, scipy's banded LAPACK: a first version; the Warp kernel is not
written yet). At each iterate the Hessian H (3N x 3N, half-bandwidth 5) is Cholesky-factorised
(``scipy.linalg.cholesky_banded``); where it is not positive definite the shift H + tau I is used,
tau raised tenfold from ``shift_start`` times the largest diagonal until the factorisation
succeeds (Levenberg's modification). The step d = -(H + tau I)^-1 g is capped at ``max_step`` rad
and halved until the energy does not rise (to its round-off floor), so the iteration descends the
energy; with tau > -lambda_min the component of the step along a negative direction is a descent
direction too, so saddles repel, unless the gradient has no component there at all (a planar
state's out-of-plane directions, by the symmetry z -> -z): then the state converges to the saddle
and the result says ``stable: False``. ``escape`` leaves such a saddle along the lowest
eigenvector (the mirror image with the tip moving to +z; if the tip does not move, the one whose
largest component is positive) and relaxes again.

Converged: the unshifted Newton step ||H^-1 g||_inf < ``tol`` rad with H positive definite, or,
at a saddle, the Newton step of the indefinite H below tol. Stability: the inertia of H (number of
eigenvalues <= 0, from ``scipy.linalg.eigvals_banded``) and its lowest eigenvalue per unit length
(H/h, as the planar DER's ``min_eigenvalue``), in the coordinates (rho1, rho2, theta) of the
model, which are the rod's exact configuration manifold (inextensibility is built in): no
constraint projection is needed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg

from drod.quantities import check_alpha
from drod.rod3d import model as M

__all__ = ["Relax3DParams", "Relax3DResult", "relax3d", "stability", "lowest_mode", "STATUSES"]

# converged: an equilibrium (stable or not: see ``stable``); max_iterations: budget spent;
# stalled: no step lowers the energy though the Newton step is above tol (round-off floor reached
# above tol); diverged: a non-finite energy or gradient.
STATUSES = ("converged", "max_iterations", "stalled", "diverged")


@dataclass(frozen=True)
class Relax3DParams:
    """Numerics of the 3D relaxation (validated, immutable)."""

    # Newton-step tolerance [rad]: the planar DER's default (drod.der.RelaxParams.tol), 1e4 below
    # the O(h^2) discretisation error at N = 400, and 1e5 above the float64 floor of the step.
    tol: float = 1e-10
    # Newton iterations per relaxation. From a neighbouring load step 4-8 suffice; from the planar
    # saddle after an escape, 30-80 were measured (n = 2, N = 100); 400 only bites on a stall.
    max_iterations: int = 400
    # Largest step component [rad]: a rotation of an edge by at most 0.3 rad keeps the chart's
    # series (drod/rod3d/model.py) far inside its range and stops a shifted Newton step from
    # throwing an edge over.
    max_step: float = 0.3
    # First Levenberg shift, relative to the largest Hessian diagonal (~4/h): 1e-10 of it is
    # ~ 1e-10 of the stiffest mode, below any eigenvalue of interest; raised tenfold per failure.
    shift_start: float = 1e-10
    # Step halvings before "stalled": 2^-40 of a step is below round-off of every coordinate.
    max_halvings: int = 40
    # Energy rise tolerated as round-off in the descent test: 1e-13 relative to |E| + 1 (the sum
    # of N terms of size <= |E| carries ~N eps |E|, < 1e-13 |E| for N <= 400).
    energy_floor: float = 1e-13
    # Leave a converged saddle along its lowest eigenvector (True: a ramp wants the stable state).
    escape: bool = False
    # Escape amplitude [rad]: the largest coordinate of the eigenvector step. 1e-3 rad: the
    # quadratic growth along the mode dominates the cubic terms, and it is 1e7 above tol.
    escape_step: float = 1e-3
    # Escapes per relaxation (a saddle of index k needs up to k).
    max_escapes: int = 8

    def __post_init__(self):
        for name in ("tol", "max_step", "shift_start", "energy_floor", "escape_step"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name} must be a finite positive number, got {v!r}")
        for name in ("max_iterations", "max_halvings", "max_escapes"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive integer, got {v!r}")


@dataclass
class Relax3DResult:
    """Outcome of one 3D relaxation. Only ``status == "converged"`` is an equilibrium.

    quats (N, 4) frames, nodes (N+1, 3) [L]; ``residual`` the last Newton step [rad];
    ``stable`` = Hessian positive definite (``morse_index`` = number of eigenvalues <= 0 is 0);
    ``min_eigenvalue`` the lowest eigenvalue of H/h; ``escapes`` how many saddles were left (each
    along its lowest mode, ``escape_signs`` the mirror image taken: +1 for the +z image);
    ``tip`` (3,) the free end; ``max_out_of_plane`` max |z| of the nodes; ``max_twist`` the largest
    |m_i| / l_i [rad/L]."""

    status: str
    success: bool
    message: str
    quats: np.ndarray
    nodes: np.ndarray
    alpha: float
    energy: float
    residual: float
    iterations: int
    stable: bool
    morse_index: int
    min_eigenvalue: float
    escapes: int = 0
    escape_signs: tuple = ()
    wall_s: float = 0.0
    tip: np.ndarray = field(default_factory=lambda: np.zeros(3))
    max_out_of_plane: float = 0.0
    max_twist: float = 0.0

    @property
    def converged(self) -> bool:
        return self.status == "converged"


def stability(model: M.Rod3DModel, quats, alpha: float) -> tuple[int, float]:
    """(morse index, lowest eigenvalue of H/h) of the Hessian at ``quats``."""
    ab = M.hessian_banded(model, quats, alpha)
    lam = linalg.eigvals_banded(ab, lower=False, select="i", select_range=(0, 0))[0] / model.h
    index = linalg.eigvals_banded(ab, lower=False, select="v", select_range=(-np.inf, 0.0)).size
    return int(index), float(lam)


def lowest_mode(model: M.Rod3DModel, quats, alpha: float) -> tuple[float, np.ndarray]:
    """(lowest eigenvalue of H/h, its unit eigenvector (3N,)) with the reproducible sign: the tip
    moves to +z along it (if it does not move in z, the largest component is positive)."""
    ab = M.hessian_banded(model, quats, alpha)
    lam, vec = linalg.eig_banded(ab, lower=False, select="i", select_range=(0, 0))
    v = vec[:, 0]
    dz = _tip_dz(model, quats, v)
    if abs(dz) > 1e-12:
        v = v * math.copysign(1.0, dz)
    else:
        v = v * math.copysign(1.0, v[np.argmax(np.abs(v))])
    return float(lam[0] / model.h), v


def _tip_dz(model, quats, v) -> float:
    """First-order tip displacement in z along the coordinates ``v`` (3N,): dt_k = F_k (rho2, -rho1, 0)
    ... computed as the tangent change of the body rotation (rho1, rho2, 0) applied to e3."""
    F = M.frames(quats)
    r = v.reshape(-1, 3)
    # body rotation (r1, r2, 0) moves e3 by (r1, r2, 0) x e3 = (r2, -r1, 0)
    dt = np.einsum("kij,kj->ki", F, np.stack([r[:, 1], -r[:, 0], np.zeros(len(r))], axis=1))
    return float(model.h * dt[:, 2].sum())


def _newton_step(model, q, alpha, params):
    """(step (3N,), unshifted: bool) of the shifted Newton iteration, or (None, False) if not finite."""
    g = M.gradient(model, q, alpha)
    ab = M.hessian_banded(model, q, alpha)
    if not (np.all(np.isfinite(g)) and np.all(np.isfinite(ab))):
        return None, False, g
    scale = float(np.max(ab[-1]))
    tau = 0.0
    for _ in range(40):
        a = ab.copy()
        a[-1] += tau
        try:
            c = linalg.cholesky_banded(a, lower=False)
            return -linalg.cho_solve_banded((c, False), g), tau == 0.0, g
        except linalg.LinAlgError:
            tau = params.shift_start * scale if tau == 0.0 else 10.0 * tau
    return None, False, g


def _plain_newton_residual(model, q, alpha) -> float:
    """||H^-1 g||_inf with the indefinite H (LDL^T-free: a banded LU), inf where singular."""
    g = M.gradient(model, q, alpha)
    ab = M.hessian_banded(model, q, alpha)
    try:
        return float(np.max(np.abs(linalg.solveh_banded(ab, g, lower=False, check_finite=False))))
    except linalg.LinAlgError:
        pass
    u = ab.shape[0] - 1
    # full band for the general banded solver
    n = ab.shape[1]
    full = np.zeros((2 * u + 1, n))
    full[:u + 1] = ab
    for k in range(1, u + 1):
        full[u + k, :n - k] = ab[u - k, k:]
    try:
        return float(np.max(np.abs(linalg.solve_banded((u, u), full, g))))
    except (linalg.LinAlgError, ValueError):
        return math.inf


def relax3d(model: M.Rod3DModel, alpha: float, quats0, *, params: Relax3DParams | None = None) -> Relax3DResult:
    """Relax the 3D rod at load ``alpha`` from the frames ``quats0`` (N, 4) (e.g.
    :func:`drod.rod3d.model.planar_state` of a planar DER state) to an equilibrium (see module)."""
    params = Relax3DParams() if params is None else params
    alpha = check_alpha(alpha)
    t0 = time.perf_counter()
    q = M._check_quats(model, quats0).copy()
    E = M.energy(model, q, alpha)
    it = 0
    escapes = 0
    signs = []
    status, message, residual = "max_iterations", "", math.inf
    while it < params.max_iterations:
        it += 1
        step, unshifted, g = _newton_step(model, q, alpha, params)
        if step is None:
            status, message = "diverged", f"non-finite gradient or Hessian at iteration {it}"
            break
        residual = float(np.max(np.abs(step)))
        if unshifted and residual < params.tol:
            status = "converged"
            break
        big = residual
        if big > params.max_step:
            step = step * (params.max_step / big)
        accepted = False
        for _ in range(params.max_halvings):
            qn = M.apply_step(model, q, step)
            En = M.energy(model, qn, alpha)
            if math.isfinite(En) and En <= E + params.energy_floor * (abs(E) + 1.0):
                accepted = True
                break
            step = 0.5 * step
        if not accepted:
            # No descent along the shifted step: a saddle whose gradient has no component along
            # its negative directions, or the round-off floor. Decide with the plain Newton step.
            residual = _plain_newton_residual(model, q, alpha)
            if residual < params.tol:
                status = "converged"
            else:
                status, message = "stalled", f"no energy-decreasing step at iteration {it} (Newton step {residual:.3g} rad)"
            break
        q, E = qn, En
        if not unshifted and residual < params.tol:
            # a saddle with zero gradient along its negative directions: the shifted step is tiny
            residual = _plain_newton_residual(model, q, alpha)
            if residual < params.tol:
                status = "converged"
                index, _ = stability(model, q, alpha)
                if params.escape and index > 0 and escapes < params.max_escapes:
                    q, E, sign = _escape(model, q, alpha, params)
                    escapes += 1
                    signs.append(sign)
                    status = "max_iterations"
                    continue
                break
    if status == "converged":
        index, lam = stability(model, q, alpha)
        if params.escape and index > 0 and escapes < params.max_escapes:
            # converged onto a saddle via an unshifted step: leave it and relax again
            q, E, sign = _escape(model, q, alpha, params)
            rest = relax3d(model, alpha, q, params=params if escapes + 1 < params.max_escapes else params)
            rest.iterations += it
            rest.escapes += escapes + 1
            rest.escape_signs = tuple(signs) + (sign,) + tuple(rest.escape_signs)
            rest.wall_s = time.perf_counter() - t0
            return rest
    else:
        index, lam = -1, math.nan
    if status == "max_iterations" and not message:
        message = f"no convergence in {params.max_iterations} Newton iterations (last step {residual:.3g} rad)"
    if status == "converged":
        message = ("converged to a stable equilibrium" if index == 0 else
                   f"converged to an UNSTABLE equilibrium (Morse index {index})")
    return _result(model, q, alpha, status, message, E, residual, it, index, lam, escapes, tuple(signs),
                   time.perf_counter() - t0)


def _escape(model, q, alpha, params):
    lam, v = lowest_mode(model, q, alpha)
    step = v * (params.escape_step / float(np.max(np.abs(v))))
    qn = M.apply_step(model, q, step)
    return qn, M.energy(model, qn, alpha), 1


def _result(model, q, alpha, status, message, E, residual, it, index, lam, escapes, signs, wall) -> Relax3DResult:
    x = M.nodes(model, q)
    m = M.twist(model, q)
    return Relax3DResult(status=status, success=status == "converged", message=message, quats=q, nodes=x,
                         alpha=alpha, energy=float(E), residual=float(residual), iterations=it,
                         stable=(index == 0), morse_index=int(index), min_eigenvalue=float(lam), escapes=escapes,
                         escape_signs=signs, wall_s=wall, tip=x[-1].copy(),
                         max_out_of_plane=float(np.max(np.abs(x[:, 2]))),
                         max_twist=float(np.max(np.abs(m) / model.lengths)))
