"""Planar discrete elastic rod (DER) in reduced edge-angle coordinates: numpy reference.

The rod of unit length is cut into ``N`` straight edges of length ``h = 1/N``. The degrees of freedom
are the ``N`` edge angles ``phi_k`` (radians, unwrapped, ``k = 0..N-1``); node positions are derived,

    x_0 = 0,   x_{k+1} = x_k + h (cos phi_k, sin phi_k),                                   (1)

so inextensibility is exact and there is no stiff stretching mode. The discrete energy (all
quantities nondimensional: lengths in L, energies in K/L) is

    E(phi) = (h/4) (2 phi_0/h - kappa0)^2                               clamp node 0      (2a)
           + sum_{i=1}^{N-1} (h/2) (psi_i/h - kappa0)^2,  psi_i = phi_i - phi_{i-1}  interior (2b)
           + alpha h sum_j W_j sin phi_j,  W_j = 1 - (j + 1/2) h                 gravity   (2c)

(2a) is the cell-centred ghost-edge clamp (ghost edge phi_{-1} = -phi_0, Voronoi length h/2); the
free end carries no bending term (natural BC theta'(1) = kappa0). (2c) is alpha * sum_k m_k y_k with
lumped node masses h (interior) and h/2 (tip): summing by parts, the mass hanging below edge j is
sum_{k > j} m_k = (N - j - 1) h + h/2 = W_j, i.e. exactly the midpoint rule of
integral alpha (1 - s) sin theta ds.

Writing the nodal bending moments m_0 = 2 phi_0/h - kappa0, m_i = psi_i/h - kappa0 (i = 1..N-1) and
m_N = 0 (free end), the gradient is local,

    g_j = dE/dphi_j = m_j - m_{j+1} + alpha h W_j cos phi_j,                                (3)

and the Hessian is tridiagonal: diag_j = c_j/h - alpha h W_j sin phi_j with c_0 = 3, c_j = 2
(0 < j < N-1), c_{N-1} = 1; offdiag = -1/h. Telescoping (3) = 0 from the tip gives the discrete
clamp moment balance m_0 = -alpha h sum_j W_j cos phi_j = -alpha sum_k m_k x_k (a trapezoid rule).

All functions here are the numpy reference that the Warp kernels (drod/kernels.py) are tested
against; they are also used on the host for observables, stability and the ramp's tangent.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "RodModel",
    "State",
    "rest_angles",
    "energy",
    "gradient",
    "hessian",
    "nodes",
    "observables",
    "min_eigenvalue",
    "tridiagonal_min_eigenvalue",
    "negative_count",
    "stable",
    "tangent",
    "thomas_solve",
    "energy_from_nodes",
]


def _check_n(n) -> float:
    if isinstance(n, bool) or not isinstance(n, numbers.Real) or not math.isfinite(float(n)) or float(n) <= 0.0:
        raise ValueError(f"n (number of windings) must be a finite real > 0, got {n!r}")
    return float(n)


def _check_segments(segments) -> int:
    if isinstance(segments, bool) or not isinstance(segments, numbers.Integral) or int(segments) < 2:
        raise ValueError(f"segments must be an integer >= 2, got {segments!r}")
    return int(segments)


def _check_alpha(alpha) -> float:
    if isinstance(alpha, bool) or not isinstance(alpha, numbers.Real) or not math.isfinite(float(alpha)):
        raise ValueError(f"alpha must be a finite real number, got {alpha!r}")
    return float(alpha)


@dataclass(frozen=True)
class RodModel:
    """Constant data of one discretised rod, built once.

    Attributes:
        n: number of windings of the rest circle (> 0, real).
        segments: number of edges N (>= 2).
        h: edge length 1/N.
        kappa0: rest curvature -2*pi*n.
        weights: (N,) W_j = 1 - (j + 1/2) h, the (nondimensional) weight hanging below edge j.
        bend_diag: (N,) bending part of the Hessian diagonal, c_j/h (see (3)).
        s_edge: (N,) arclength of edge midpoints; s_node: (N+1,) arclength of nodes.
    """

    n: float
    segments: int
    h: float = field(init=False)
    kappa0: float = field(init=False)
    weights: np.ndarray = field(init=False, repr=False)
    bend_diag: np.ndarray = field(init=False, repr=False)
    s_edge: np.ndarray = field(init=False, repr=False)
    s_node: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        n = _check_n(self.n)
        N = _check_segments(self.segments)
        h = 1.0 / N
        j = np.arange(N, dtype=np.float64)
        W = 1.0 - (j + 0.5) * h
        c = np.full(N, 2.0)
        c[0] = 3.0  # own clamp term (2/h, from (2a)) + node 1 (1/h)
        c[-1] = 1.0  # node N-1 only: the free end has no bending term
        bend = c / h
        for name, value in (
            ("n", n),
            ("segments", N),
            ("h", h),
            ("kappa0", -2.0 * math.pi * n),
            ("weights", W),
            ("bend_diag", bend),
            ("s_edge", (j + 0.5) * h),
            ("s_node", np.arange(N + 1, dtype=np.float64) * h),
        ):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    def gershgorin(self, alpha: float) -> np.ndarray:
        """(N,) phi-independent Gershgorin bound of the Hessian rows: sum_k |H_jk| <= this.

        Bending rows sum to 4/h (2/h at the tip row); gravity adds |alpha h W_j sin phi_j| <= |alpha| h W_j.
        Used as the fictitious masses of the relaxation: then every eigenvalue of M^-1 H lies in [-1, 1].
        """
        alpha = _check_alpha(alpha)
        return _bend_row_sum(self) + abs(alpha) * self.h * self.weights

    def state(self, phi=None, velocity=None) -> "State":
        """A mutable :class:`State`; ``phi`` defaults to the rest shape, ``velocity`` to zero."""
        phi = rest_angles(self) if phi is None else _check_phi(self, phi).copy()
        v = np.zeros(self.segments) if velocity is None else _check_phi(self, velocity, "velocity").copy()
        return State(phi=phi, velocity=v)


def _bend_row_sum(model: RodModel) -> np.ndarray:
    # |diag| + |offdiag| of the bending part: 3/h + 1/h at the clamp row, 2/h + 2/h inside, 1/h + 1/h at the tip.
    r = np.full(model.segments, 4.0 / model.h)
    r[-1] = 2.0 / model.h
    return r


@dataclass
class State:
    """Mutable relaxation state: ``phi`` (N,) edge angles [rad], ``velocity`` (N,) d phi / d t [rad per pseudo-time]."""

    phi: np.ndarray
    velocity: np.ndarray


def _check_phi(model: RodModel, phi, name: str = "phi") -> np.ndarray:
    a = np.asarray(phi, dtype=np.float64)
    if a.shape != (model.segments,):
        raise ValueError(f"{name} must have shape ({model.segments},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite")
    return a


def rest_angles(model: RodModel) -> np.ndarray:
    """(N,) rest-shape edge angles phi_j = kappa0 (j + 1/2) h [rad]: an exact equilibrium at alpha = 0."""
    return model.kappa0 * model.s_edge


def _moments(model: RodModel, phi: np.ndarray) -> np.ndarray:
    """(N+1,) nodal bending moments m_i (m_N = 0), see (3)."""
    m = np.empty(model.segments + 1)
    m[0] = 2.0 * phi[0] / model.h - model.kappa0
    m[1:-1] = np.diff(phi) / model.h - model.kappa0
    m[-1] = 0.0
    return m


def energy(model: RodModel, phi, alpha: float) -> float:
    """Discrete energy (2) [K/L] at edge angles ``phi`` (N,) and load ``alpha``."""
    phi = _check_phi(model, phi)
    alpha = _check_alpha(alpha)
    h = model.h
    m = _moments(model, phi)
    bend = 0.25 * h * m[0] ** 2 + 0.5 * h * np.sum(m[1:-1] ** 2)
    grav = alpha * h * np.sum(model.weights * np.sin(phi))
    return float(bend + grav)


def gradient(model: RodModel, phi, alpha: float) -> np.ndarray:
    """(N,) gradient dE/dphi_j (3) = minus the generalised forces [K/L per rad]."""
    phi = _check_phi(model, phi)
    alpha = _check_alpha(alpha)
    m = _moments(model, phi)
    return m[:-1] - m[1:] + alpha * model.h * model.weights * np.cos(phi)


def hessian(model: RodModel, phi, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Tridiagonal Hessian of (2): ``(diag (N,), offdiag (N-1,))`` [K/L per rad^2]."""
    phi = _check_phi(model, phi)
    alpha = _check_alpha(alpha)
    diag = model.bend_diag - alpha * model.h * model.weights * np.sin(phi)
    off = np.full(model.segments - 1, -1.0 / model.h)
    return diag, off


def nodes(phi) -> np.ndarray:
    """(N+1, 2) node positions (1) [L] of edge angles ``phi`` (N,), clamp node at the origin."""
    phi = np.asarray(phi, dtype=np.float64)
    if phi.ndim != 1 or phi.size < 1:
        raise ValueError(f"phi must be a non-empty 1-D array, got shape {phi.shape}")
    h = 1.0 / phi.size
    out = np.zeros((phi.size + 1, 2))
    out[1:, 0] = np.cumsum(h * np.cos(phi))
    out[1:, 1] = np.cumsum(h * np.sin(phi))
    return out


def thomas_solve(diag, off, rhs) -> np.ndarray | None:
    """Solve the symmetric tridiagonal system (diag (N,), off (N-1,)) x = rhs (N,) by the Thomas
    algorithm (no pivoting). Returns None if a pivot vanishes or the result is not finite.

    Runs the compiled Warp version (drod.kernels.tridiagonal_solve, ~50x faster than a Python loop at
    N = 100; the ramp solves one system per load step); :func:`_thomas_solve_reference` is the
    Python loop it is tested against."""
    d = np.ascontiguousarray(diag, dtype=np.float64)
    e = np.ascontiguousarray(off, dtype=np.float64)
    b = np.ascontiguousarray(rhs, dtype=np.float64)
    if d.ndim != 1 or b.shape != d.shape or e.shape != (max(d.size - 1, 0),) or d.size < 1:
        raise ValueError(f"thomas_solve needs diag (N,), off (N-1,), rhs (N,); got {d.shape}, {e.shape}, {b.shape}")
    from drod.der import kernels  # lazy: drod.kernels imports this module

    return kernels.tridiagonal_solve(d, e, b)


def _thomas_solve_reference(diag, off, rhs) -> np.ndarray | None:
    """Python-loop Thomas algorithm: the reference of :func:`thomas_solve`."""
    d = np.asarray(diag, dtype=np.float64)
    e = np.asarray(off, dtype=np.float64)
    b = np.asarray(rhs, dtype=np.float64)
    N = d.size
    cp = np.empty(N)
    dp = np.empty(N)
    piv = d[0]
    if piv == 0.0:
        return None
    cp[0] = e[0] / piv if N > 1 else 0.0
    dp[0] = b[0] / piv
    for j in range(1, N):
        piv = d[j] - e[j - 1] * cp[j - 1]
        if piv == 0.0:
            return None
        cp[j] = e[j] / piv if j < N - 1 else 0.0
        dp[j] = (b[j] - e[j - 1] * dp[j - 1]) / piv
    x = np.empty(N)
    x[-1] = dp[-1]
    for j in range(N - 2, -1, -1):
        x[j] = dp[j] - cp[j] * x[j + 1]
    return x if np.all(np.isfinite(x)) else None


def _sturm_count(d: list, e2: list, sigma: float) -> int:
    """Number of eigenvalues < sigma of the symmetric tridiagonal (d, e) (e2 = e**2), by Sylvester's
    law of inertia on the LDL^T pivots of T - sigma I."""
    count = 0
    q = d[0] - sigma
    if q < 0.0:
        count += 1
    for j in range(1, len(d)):
        if q == 0.0:
            q = 1e-300  # standard perturbation of an exactly zero pivot (LAPACK dstebz)
        q = d[j] - sigma - e2[j - 1] / q
        if q < 0.0:
            count += 1
    return count


def negative_count(model: RodModel, phi, alpha: float) -> int:
    """Number of negative eigenvalues of the Hessian (the Morse index of the equilibrium)."""
    diag, off = hessian(model, phi, alpha)
    return _sturm_count(diag.tolist(), (off**2).tolist(), 0.0)


def _gershgorin_interval(diag: np.ndarray, off: np.ndarray) -> tuple[float, float, float]:
    """(lo, hi, scale): an interval holding every eigenvalue of the symmetric tridiagonal
    (Gershgorin, with the radius bounded by twice the largest off-diagonal), and its magnitude."""
    radius = 2.0 * np.abs(off).max() if off.size else 0.0
    lo = float(np.min(diag) - radius)
    hi = float(np.max(diag) + radius)
    return lo, hi, max(abs(lo), abs(hi), np.finfo(float).tiny)


def tridiagonal_min_eigenvalue(diag, off, *, rtol: float = 0.0) -> float:
    """Smallest eigenvalue of the symmetric tridiagonal (diag (N,), off (N-1,)) by Sturm-count
    bisection inside the Gershgorin interval, down to 4 ulps of the interval's scale (float64 floor),
    or earlier once the bracket is within ``rtol`` of the eigenvalue (relative)."""
    diag = np.ascontiguousarray(diag, dtype=np.float64)
    off = np.ascontiguousarray(off, dtype=np.float64)
    lo, hi, scale = _gershgorin_interval(diag, off)
    from drod.der import kernels  # lazy: drod.kernels imports this module

    # compiled bisection (the ramp calls this once per equilibrium; the Python loop below, kept as
    # the reference, costs ~3 ms at N = 100)
    return kernels.tridiagonal_min_eigenvalue(diag, off**2, lo, hi, 4.0 * np.finfo(float).eps * scale, float(rtol))


def _tridiagonal_min_eigenvalue_reference(diag, off, *, rtol: float = 0.0) -> float:
    """Python-loop reference of :func:`tridiagonal_min_eigenvalue` (same bisection)."""
    diag = np.asarray(diag, dtype=np.float64)
    off = np.asarray(off, dtype=np.float64)
    lo, hi, scale = _gershgorin_interval(diag, off)
    d, e2 = diag.tolist(), (off**2).tolist()
    while hi - lo > 4.0 * np.finfo(float).eps * scale:
        if lo * hi > 0.0 and hi - lo <= rtol * min(abs(lo), abs(hi)):
            break
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if _sturm_count(d, e2, mid) >= 1:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def min_eigenvalue(model: RodModel, phi, alpha: float, *, per_length: bool = True) -> float:
    """Smallest eigenvalue of the tridiagonal Hessian (Sturm-count bisection).

    With ``per_length`` (default) the Hessian is divided by the edge length h (every edge carries
    length h), so the value converges as N grows to the lowest eigenvalue of the continuum operator
    -d^2/ds^2 - alpha (1-s) sin theta with dtheta(0) = 0, dtheta'(1) = 0; otherwise the raw eigenvalue.
    """
    diag, off = hessian(model, phi, alpha)
    if per_length:
        diag, off = diag / model.h, off / model.h
    return tridiagonal_min_eigenvalue(diag, off)


def stable(model: RodModel, phi, alpha: float) -> bool:
    """True iff the Hessian is positive definite (all LDL^T pivots > 0): a stable equilibrium."""
    diag, off = hessian(model, phi, alpha)
    q = diag[0]
    if not q > 0.0:
        return False
    for j in range(1, model.segments):
        q = diag[j] - off[j - 1] ** 2 / q
        if not q > 0.0:
            return False
    return True


def tangent(model: RodModel, phi, alpha: float) -> np.ndarray | None:
    """(N,) d phi / d alpha along the equilibrium branch [rad per unit alpha].

    Differentiating g(phi(alpha), alpha) = 0: H dphi/dalpha = -dg/dalpha = -h W_j cos phi_j.
    Thomas solve; None where the Hessian is singular (a fold)."""
    phi = _check_phi(model, phi)
    diag, off = hessian(model, phi, alpha)
    return thomas_solve(diag, off, -model.h * model.weights * np.cos(phi))


def _hamiltonian(model: RodModel, phi: np.ndarray, alpha: float, xy: np.ndarray) -> np.ndarray:
    """(N-1,) discrete Hamiltonian H_i = n3_i + u_i^2/2 - alpha y_i at interior nodes i = 1..N-1,
    u_i = psi_i/h, theta_i = (phi_{i-1} + phi_i)/2, n3_i = -alpha (1 - s_i) sin theta_i."""
    u = np.diff(phi) / model.h
    theta = 0.5 * (phi[:-1] + phi[1:])
    s = model.s_node[1:-1]
    return -alpha * (1.0 - s) * np.sin(theta) + 0.5 * u**2 - alpha * xy[1:-1, 1]


def observables(model: RodModel, phi, alpha: float) -> dict:
    """Second-order observables of an equilibrium ``phi``.

    Returns a dict: ``clamp_curvature`` = 2 phi_0/h (theta'(0)), ``tip_x``, ``tip_y`` (node N),
    ``tip_angle`` = phi_{N-1} + kappa0 h/2 (theta(1), using theta'(1) = kappa0 and theta''(1) = 0),
    ``hamiltonian_spread`` = max - min of the interior discrete Hamiltonian, ``energy``.
    """
    phi = _check_phi(model, phi)
    alpha = _check_alpha(alpha)
    return {**_shape_observables(model, phi, alpha, nodes(phi)), "energy": energy(model, phi, alpha)}


def _shape_observables(model: RodModel, phi: np.ndarray, alpha: float, xy: np.ndarray) -> dict:
    """The observables of :func:`observables` but the energy, from validated ``phi`` and its nodes
    ``xy`` (N+1, 2) (the relaxation has both at hand and reports the kernel's energy)."""
    H = _hamiltonian(model, phi, alpha, xy)
    return {
        "clamp_curvature": float(2.0 * phi[0] / model.h),
        "tip_x": float(xy[-1, 0]),
        "tip_y": float(xy[-1, 1]),
        "tip_angle": float(phi[-1] + 0.5 * model.kappa0 * model.h),
        "hamiltonian_spread": float(H.max() - H.min()) if H.size else 0.0,
    }


def energy_from_nodes(points, *, kappa0: float) -> float:
    """Bending energy of a FREE planar polyline (no clamp, no gravity) from its nodes (M+1, 2) [L].

    Turning angle at interior node i: psi_i = atan2(e_{i-1} x e_i, e_{i-1} . e_i) (in (-pi, pi]),
    Voronoi length l_i = (|e_{i-1}| + |e_i|)/2, E = sum_i (l_i/2) (psi_i/l_i - kappa0)^2 [K/L].
    Depends only on relative positions, so rigid translations and rotations leave it unchanged.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
        raise ValueError(f"points must have shape (M+1, 2) with M >= 2, got {p.shape}")
    kappa0 = float(kappa0)
    e = np.diff(p, axis=0)
    a, b = e[:-1], e[1:]
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = np.sum(a * b, axis=1)
    psi = np.arctan2(cross, dot)
    length = np.linalg.norm(e, axis=1)
    l = 0.5 * (length[:-1] + length[1:])
    return float(np.sum(0.5 * l * (psi / l - kappa0) ** 2))
