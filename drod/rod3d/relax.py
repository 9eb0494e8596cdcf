"""Static equilibria of the 3D rod (drod/rod3d/model.py) by a modified Newton method on its banded
Hessian, and their stability.

Method ("newton-pd"): the node terms, their gradients and Hessians come from one Warp kernel launch
per iterate (drod/rod3d/kernels.py; or the numpy reference, ``backend="numpy"``); the banded algebra
is LAPACK's on the host. At each iterate the Hessian H (3N x 3N, half-bandwidth 5) is
Cholesky-factorised (LAPACK's dpbtrf, as ``scipy.linalg.cholesky_banded``); where it is not positive
definite the shift H + tau I is used, tau raised tenfold from ``shift_start`` times the largest
diagonal until the factorisation succeeds (Levenberg's modification). The step d = -(H + tau I)^-1 g
is capped at ``max_step`` rad and halved until the energy does not rise (to its round-off floor), so
the iteration descends the energy; with tau > -lambda_min the component of the step along a negative
direction is a descent direction too, so saddles repel, unless the gradient has no component there
at all (a planar state's out-of-plane directions, by the symmetry z -> -z): then the state converges
to the saddle and the result says ``stable: False``. ``escape`` leaves such a saddle along the
lowest eigenvector (the mirror image with the tip moving to +z; if the tip does not move, the one
whose largest component is positive) and relaxes again.

Converged: the unshifted Newton step ||H^-1 g||_inf < ``tol`` rad with H positive definite, or, at a
saddle, the Newton step of the indefinite H below tol. Stability: H positive definite (its Cholesky
factor, already computed by the last iteration, exists), otherwise the number of its eigenvalues <=
0 (``scipy.linalg.eigvals_banded``); its lowest eigenvalue per unit length (H/h, as the planar DER's
``min_eigenvalue``) by inverse iteration on that factor, certified lowest by one shifted
factorisation (LAPACK's banded eigensolver where that does not converge: nearly degenerate lowest
pairs), in the coordinates (rho1, rho2, theta) of the model, which are the rod's exact configuration
manifold (inextensibility is built in): no constraint projection is needed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from scipy import linalg
from scipy.linalg import lapack

from drod.quantities import check_alpha, check_int, check_real
from drod.rod3d import model as M

__all__ = ["Relax3DParams", "Relax3DResult", "relax3d", "stability", "banded_stability", "lowest_mode", "tip_dz",
           "Evaluator", "branch_tangent", "STATUSES", "BACKENDS"]

# "warp": the node terms by the Warp kernel (drod/rod3d/kernels.py); "numpy": by the numpy jets
# (drod/rod3d/model.py), the reference. The banded solves are scipy's in both (host side).
BACKENDS = ("warp", "numpy")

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
    # Newton iterations per relaxation. From a neighbouring load step 3-5 suffice (the n = 2 ramp
    # of results/rod3d/bench.md: 1937 iterations for 519 relaxations); from the rest shape at
    # alpha = 60 with an escape, 15 (n = 2, N = 100); 400 only bites on a stall.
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
    # Who evaluates the node terms and their derivatives (BACKENDS).
    backend: str = "warp"

    def __post_init__(self):
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        for name in ("tol", "max_step", "shift_start", "energy_floor", "escape_step"):
            check_real(name, getattr(self, name), low=0.0)
        for name in ("max_iterations", "max_halvings", "max_escapes"):
            check_int(name, getattr(self, name))


@dataclass
class Relax3DResult:
    """Outcome of one 3D relaxation. Only ``status == "converged"`` is an equilibrium.

    quats (N, 4) frames, nodes (N+1, 3) [L]; ``residual`` the last Newton step [rad];
    ``stable`` = Hessian positive definite (``morse_index`` = number of eigenvalues <= 0 is 0);
    ``min_eigenvalue`` the lowest eigenvalue of H/h; ``escapes`` how many saddles were left (each
    along its lowest mode, ``escape_signs`` the mirror image taken: +1 for the +z image);
    ``tip`` (3,) the free end; ``max_out_of_plane`` max |z| of the nodes; ``max_twist`` the largest
    |m_i| / l_i [rad/L]; ``energy`` [K/L]."""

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
    # (3N,) dq/dalpha at a stable end state (None otherwise): the ramps' predictor
    tangent: np.ndarray | None = field(default=None, repr=False)

    @property
    def converged(self) -> bool:
        return self.status == "converged"


class Evaluator:
    """Energy, gradient and banded Hessian of one model by the Warp kernel ("warp",
    drod.rod3d.launch) or the numpy jets ("numpy", drod.rod3d.model): the same formulas, equal to
    round-off (tests/test_rod3d_kernels.py)."""

    def __init__(self, model: M.Rod3DModel, backend: str = "warp"):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
        self.model = model
        self.backend = backend
        if backend == "warp":
            from drod.rod3d import launch  # Warp is loaded only when the kernel backend is used
            self._ws = launch.workspace(model)

    def terms(self, q, alpha, dq=None):
        if self.backend == "warp":
            e, g, h, ga = self._ws.node_terms_alpha(q, alpha, dq)
            self._last = (np.array(q, copy=True), ga)
            return e, g, h
        return M.node_derivatives(self.model, q, alpha, dq)

    def evaluate(self, q, alpha):
        """(energy, gradient (3N,), upper banded Hessian (6, 3N)) at the chart's centre q, from one
        evaluation of the node terms."""
        e, g, h = self.terms(q, alpha)
        return float(np.sum(e)), M.assemble_gradient(self.model, g), M.assemble_banded(self.model, h)

    def energy(self, q, alpha) -> float:
        # The line search's energy is the numpy sum of the node terms' values in both backends
        # (no derivatives: ~0.5 ms at N = 100, against ~3.5 ms for a kernel launch with its jets);
        # the descent test compares energies of that one function.
        return M.energy(self.model, q, alpha)

    def load_gradient(self, q) -> np.ndarray:
        """(3N,) dg/dalpha at q (the gravity term's gradient per unit alpha)."""
        if self.backend == "warp":
            last = getattr(self, "_last", None)
            if last is not None and np.array_equal(last[0], q):
                return M.assemble_gradient(self.model, last[1])  # the kernel's last launch had it
            return M.assemble_gradient(self.model, self._ws.node_terms_alpha(q, 0.0)[3])
        return M.gradient_alpha(self.model, q)

    def gradient_hessian(self, q, alpha):
        """(gradient (3N,), upper banded Hessian (6, 3N))."""
        _, g, h = self.terms(q, alpha)
        return M.assemble_gradient(self.model, g), M.assemble_banded(self.model, h)

    def hessian(self, q, alpha) -> np.ndarray:
        return self.gradient_hessian(q, alpha)[1]


def _evaluator(model, backend) -> Evaluator:
    return backend if isinstance(backend, Evaluator) else Evaluator(model, backend)


def banded_stability(ab: np.ndarray, h: float, *, factor: np.ndarray | None = None) -> tuple[int, float]:
    """(number of eigenvalues <= 0, lowest eigenvalue / h) of an upper banded symmetric matrix.
    The index is 0 iff the Cholesky factorisation succeeds (positive definite: drod's one
    definition of stable, as the planar DER's LDL^T pivots); otherwise it is counted from the
    eigenvalues <= 0. ``factor``: the Cholesky factor of ``ab`` if the caller has it (then ab is
    positive definite and is not factorised again)."""
    if factor is not None:
        lam = _lowest_eigenvalue_pd(ab, factor)
        if lam is not None:
            return 0, lam / h
    lam = float(linalg.eigvals_banded(ab, lower=False, select="i", select_range=(0, 0))[0] / h)
    if factor is not None:
        return 0, lam
    try:
        linalg.cholesky_banded(ab, lower=False)
        return 0, lam
    except linalg.LinAlgError:
        pass
    index = linalg.eigvals_banded(ab, lower=False, select="v", select_range=(-np.inf, 0.0)).size
    return max(int(index), 1), lam


# Lowest eigenvalue of a positive definite H from its Cholesky factor (inverse iteration): at most
# EIG_ITERATIONS solves (each ~1/100 of LAPACK's banded eigenvalue call at N = 100); it stops when
# the Rayleigh quotient's estimated remaining error, Delta_k r / (1 - r) with Delta_k its last change
# and r = Delta_k / Delta_{k-1} the observed contraction, is below EIG_REL_TOL of it (1e-13: the
# round-off of LAPACK's own value, eps ||H|| ~ 1e-13 against lambda ~ 1e-2). 30 solves reach that
# where lambda_1 / lambda_2 <= 0.6 (post-buckled states: 0.1-0.45); nearly degenerate pairs (the
# planar rod at low alpha, ratio 0.8-0.98) fall back to LAPACK.
EIG_ITERATIONS = 30
EIG_REL_TOL = 1e-13
# The estimate rho is a Rayleigh quotient, so rho >= lambda_min; H - (1 - EIG_CERTIFY) rho I positive
# definite certifies lambda_min > (1 - EIG_CERTIFY) rho: rho is the LOWEST eigenvalue, not a higher
# one the iteration stalled at. 1e-6: far above the factorisation's round-off (~1e-13 ||H|| ~ 4e-11
# against 1e-6 rho ~ 1e-8) and below any gap that matters (a closer pair falls back to LAPACK).
EIG_CERTIFY = 1e-6


def _lowest_eigenvalue_pd(ab: np.ndarray, factor: np.ndarray) -> float | None:
    """Lowest eigenvalue of the positive definite upper banded ``ab`` (its Cholesky ``factor``
    given) by inverse iteration from a fixed start (deterministic), certified lowest by one
    shifted factorisation; None where it did not converge or certify (the caller then asks LAPACK)."""
    n = ab.shape[1]
    v = np.full(n, 1.0 / math.sqrt(n))
    rho_prev, delta_prev = math.inf, math.inf
    for _ in range(EIG_ITERATIONS):
        w = _cho_solve(factor, v)
        ww = float(w @ w)
        rho = float(w @ v) / ww  # Rayleigh quotient of w = H^-1 v: (w.Hw)/(w.w) = (w.v)/(w.w)
        v = w / math.sqrt(ww)
        delta = rho_prev - rho
        if math.isfinite(delta) and delta >= 0.0:
            r = delta / delta_prev if math.isfinite(delta_prev) and delta_prev > 0 else 1.0
            if delta == 0.0 or (r < 1.0 and delta * r / (1.0 - r) <= EIG_REL_TOL * rho):
                break
        rho_prev, delta_prev = rho, delta
    else:
        return None
    if not (rho > 0.0 and math.isfinite(rho)):
        return None
    shifted = ab.copy()
    shifted[-1] -= (1.0 - EIG_CERTIFY) * rho
    return rho if _cholesky(shifted) is not None else None


# scipy.linalg.cholesky_banded / cho_solve_banded call these LAPACK routines (dpbtrf, dpbtrs); called
# directly they skip the wrappers' checks, a third of a relaxation's host time at N = 100. The
# inputs are the relaxation's own finite arrays (checked once per iterate in _descend).
def _cholesky(ab: np.ndarray) -> np.ndarray | None:
    """Upper banded Cholesky factor of ``ab``, None where it is not positive definite."""
    c, info = lapack.dpbtrf(ab, lower=0)
    return c if info == 0 else None


def _cho_solve(c: np.ndarray, b: np.ndarray) -> np.ndarray:
    x, info = lapack.dpbtrs(c, b, lower=0)
    if info != 0:
        raise ValueError(f"dpbtrs: illegal argument {-info}")
    return x


def branch_tangent(ev: "Evaluator", q, alpha: float) -> np.ndarray | None:
    """(3N,) dq/dalpha = -H^-1 dg/dalpha at an equilibrium q (None where H is singular)."""
    _, ab = ev.gradient_hessian(q, alpha)
    try:
        return -linalg.solveh_banded(ab, ev.load_gradient(q), lower=False)
    except linalg.LinAlgError:
        return _plain_newton_step(ab, ev.load_gradient(q))


def stability(model: M.Rod3DModel, quats, alpha: float, *, backend="numpy") -> tuple[int, float]:
    """(Morse index, lowest eigenvalue of H/h) of the Hessian at ``quats``."""
    return banded_stability(_evaluator(model, backend).hessian(quats, alpha), model.h)


def lowest_mode(model: M.Rod3DModel, quats, alpha: float, *, backend="numpy") -> tuple[float, np.ndarray]:
    """(lowest eigenvalue of H/h, its unit eigenvector (3N,)) with the reproducible sign: the tip
    moves to +z along it (if it does not move in z, the largest component is positive)."""
    ab = _evaluator(model, backend).hessian(quats, alpha)
    lam, vec = linalg.eig_banded(ab, lower=False, select="i", select_range=(0, 0))
    v = vec[:, 0]
    dz = tip_dz(model, quats, v)
    if abs(dz) > 1e-12:  # a tip motion above round-off of a unit vector's components
        v = v * math.copysign(1.0, dz)
    else:
        v = v * math.copysign(1.0, v[np.argmax(np.abs(v))])
    return float(lam[0] / model.h), v


def tip_dz(model: M.Rod3DModel, quats, v) -> float:
    """First-order z displacement of the tip along the coordinates ``v`` (3N,): the body rotation
    (rho1, rho2, 0) moves each tangent by F_k (rho2, -rho1, 0), and the tip by h times their sum."""
    F = M.frames(quats)
    r = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    dt = np.einsum("kij,kj->ki", F, np.stack([r[:, 1], -r[:, 0], np.zeros(len(r))], axis=1))
    return float(model.h * dt[:, 2].sum())


def _shifted_step(ab, g, params):
    """(step, factor) of the Levenberg-modified Newton iteration: ``factor`` the Cholesky factor of
    the unshifted H where it is positive definite (None where a shift was needed); (None, None)
    where no shift helped."""
    scale = float(np.max(ab[-1]))
    tau = 0.0
    for _ in range(40):  # 40 tenfold raises from 1e-10 x scale: far beyond any negative eigenvalue
        a = ab if tau == 0.0 else ab + np.pad(np.full((1, ab.shape[1]), tau), ((ab.shape[0] - 1, 0), (0, 0)))
        c = _cholesky(a)
        if c is not None:
            return -_cho_solve(c, g), (c if tau == 0.0 else None)
        tau = params.shift_start * scale if tau == 0.0 else 10.0 * tau
    return None, None


def _plain_newton_step(ab, g):
    """-H^-1 g with the indefinite H (a banded LU), None where singular or not finite."""
    u = ab.shape[0] - 1
    n = ab.shape[1]
    full = np.zeros((2 * u + 1, n))
    full[:u + 1] = ab
    for k in range(1, u + 1):
        full[u + k, :n - k] = ab[u - k, k:]
    try:
        x = linalg.solve_banded((u, u), full, g)
    except (linalg.LinAlgError, ValueError):
        return None
    return -x if np.all(np.isfinite(x)) else None


def _plain_newton_residual(ab, g) -> float:
    """||H^-1 g||_inf with the indefinite H, inf where singular."""
    x = _plain_newton_step(ab, g)
    return math.inf if x is None else float(np.max(np.abs(x)))


def _descend(ev: Evaluator, q, alpha, params, budget: int):
    """Modified Newton from q until converged (at a minimum or a gradient-free saddle), stalled,
    diverged or ``budget`` iterations. Each trial point is evaluated once (energy, gradient and
    Hessian together); an accepted trial's derivatives serve the next iteration. Returns
    (status, message, q, E, ab, residual, iterations, factor), ab the Hessian at the returned q,
    factor its Cholesky factor when the end state is a minimum (None otherwise)."""
    E, g, ab = ev.evaluate(q, alpha)
    residual = math.inf
    factor = None
    for it in range(1, budget + 1):
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(ab)) and math.isfinite(E)):
            return "diverged", f"non-finite energy, gradient or Hessian at iteration {it}", q, E, ab, residual, it, None
        step, factor = _shifted_step(ab, g, params)
        if step is None:
            return ("diverged", f"no positive definite shift of the Hessian at iteration {it}", q, E, ab, residual,
                    it, None)
        residual = float(np.max(np.abs(step)))
        if residual < params.tol:
            if factor is not None:
                return "converged", "", q, E, ab, residual, it, factor
            # Near a saddle whose gradient has no component along its negative directions (a
            # planar state past its out-of-plane onset) the shift damps every component of the
            # step: finish with plain Newton steps, which converge there quadratically.
            plain = _plain_newton_step(ab, g)
            if plain is None:
                return "stalled", "singular Hessian at a saddle", q, E, ab, residual, it, None
            residual = float(np.max(np.abs(plain)))
            if residual < params.tol:
                return "converged", "", q, E, ab, residual, it, None
            step = plain
        if residual > params.max_step:
            step = step * (params.max_step / residual)
        for _ in range(params.max_halvings):
            qn = M._apply_step(ev.model, q, step)
            En, gn, abn = ev.evaluate(qn, alpha)
            if math.isfinite(En) and En <= E + params.energy_floor * (abs(E) + 1.0):
                break
            step = 0.5 * step
        else:
            residual = _plain_newton_residual(ab, g)
            if residual < params.tol:
                return "converged", "", q, E, ab, residual, it, factor
            return ("stalled", f"no energy-decreasing step at iteration {it} (Newton step {residual:.3g} rad)",
                    q, E, ab, residual, it, None)
        q, E, g, ab = qn, En, gn, abn
    return ("max_iterations", f"no convergence in {params.max_iterations} Newton iterations (last step "
            f"{residual:.3g} rad)", q, E, ab, residual, budget, None)


def relax3d(model: M.Rod3DModel, alpha: float, quats0, *, params: Relax3DParams | None = None) -> Relax3DResult:
    """Relax the 3D rod at load ``alpha`` from the frames ``quats0`` (N, 4) (e.g.
    :func:`drod.rod3d.model.planar_state` of a planar DER state) to an equilibrium (see module)."""
    params = Relax3DParams() if params is None else params
    alpha = check_alpha(alpha)
    t0 = time.perf_counter()
    ev = Evaluator(model, params.backend)
    q = M._check_quats(model, quats0).copy()
    used, escapes, signs = 0, 0, []
    while True:
        status, message, q, E, ab, residual, it, factor = _descend(ev, q, alpha, params, params.max_iterations - used)
        used += it
        index, lam = (banded_stability(ab, model.h, factor=factor) if status == "converged" else (-1, math.nan))
        if not (status == "converged" and index > 0 and params.escape and escapes < params.max_escapes
                and used < params.max_iterations):
            break
        # leave the saddle along its lowest mode (+z image), then descend again
        _, v = lowest_mode(model, q, alpha, backend=ev)
        q = M._apply_step(model, q, v * (params.escape_step / float(np.max(np.abs(v)))))
        escapes += 1
        signs.append(1)
    if status == "converged":
        message = ("converged to a stable equilibrium" if index == 0 else
                   f"converged to an UNSTABLE equilibrium (Morse index {index})")
    tangent = None
    if status == "converged" and index == 0:
        # the branch tangent dq/dalpha = -H^-1 dg/dalpha at the end state (a ramp's predictor)
        if factor is None:  # converged at a minimum through the plain-Newton path: factorise here
            factor = linalg.cholesky_banded(ab, lower=False)
        tangent = _cho_solve(factor, -ev.load_gradient(q))
    res = _result(model, q, alpha, status, message, E, residual, used, index, lam, escapes, tuple(signs),
                  time.perf_counter() - t0)
    res.tangent = tangent
    return res


def _result(model, q, alpha, status, message, E, residual, it, index, lam, escapes, signs, wall) -> Relax3DResult:
    x = M.nodes(model, q)
    m = M.twist(model, q)
    return Relax3DResult(status=status, success=status == "converged", message=message, quats=q, nodes=x,
                         alpha=alpha, energy=float(E), residual=float(residual), iterations=it,
                         stable=(index == 0), morse_index=int(index), min_eigenvalue=float(lam), escapes=escapes,
                         escape_signs=signs, wall_s=wall, tip=x[-1].copy(),
                         max_out_of_plane=float(np.max(np.abs(x[:, 2]))),
                         max_twist=float(np.max(np.abs(m) / model.lengths)))
