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

The load (2c) is one object, :class:`Gravity` (its energy, gradient, Hessian diagonal, dg/dalpha
and Gershgorin bound); the bending terms never mention it. A second load would be a second such
object here and its ``load_*`` Warp functions in drod/der/kernels.py.

All functions here are the numpy reference that the Warp kernels (drod/der/kernels.py) are tested
against; the tridiagonal algebra they need is drod/der/tridiag.py. Nothing here imports Warp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drod.der import tridiag
from drod.quantities import check_alpha, check_n, check_segments

__all__ = [
    "RodModel",
    "State",
    "second_tangent",
    "Gravity",
    "GRAVITY",
    "check_resolution",
    "estimated_curvature_error",
    "MAX_TURN_PER_EDGE",
    "MAX_CURVATURE_ERROR",
    "rest_angles",
    "energy",
    "gradient",
    "hessian",
    "nodes",
    "observables",
    "shape_observables",
    "curvature",
    "min_eigenvalue",
    "morse_index",
    "stable",
    "tangent",
    "energy_from_nodes",
]


# Resolution limits of the DER (check_resolution). An edge may turn by at most 2 pi / 10 of the rest
# circle: N >= 10 n, the rule of thumb of results/failure/README.md (n x N map: every method ends
# far from every reference state below it for n >= 5; at N <= n the polygon aliases, e.g. n = 10,
# N = 10 relaxes to a rod folded back on itself).
MAX_TURN_PER_EDGE = 2.0 * math.pi / 10.0
# The clamp curvature's discretisation error, estimated as 0.066 alpha^1.5 / N^2 (the largest
# constant measured for alpha = 50..620, n = 2, 3: tests/test_ramp.py), may be at most this fraction
# of the clamp curvature's scale sqrt(4 pi^2 n^2 + 2 alpha) (first integral kappa0^2 = 4 pi^2 n^2 -
# 2 alpha y_tip with |y_tip| <= 1). Beyond 5 % the rod is not a quantitative model of the filament.
MAX_CURVATURE_ERROR = 0.05
_CURVATURE_ERROR_CONSTANT = 0.066


def estimated_curvature_error(n: float, segments: int, alpha: float) -> float:
    """Relative discretisation error of the clamp curvature, estimated (see MAX_CURVATURE_ERROR)."""
    scale = math.sqrt(4.0 * math.pi**2 * n**2 + 2.0 * abs(alpha))
    return _CURVATURE_ERROR_CONSTANT * abs(alpha) ** 1.5 / segments**2 / scale


def check_resolution(n: float, segments: int, alpha_max: float) -> None:
    """Refuse (ValueError, naming the N needed) a rod of ``segments`` edges too coarse for ``n``
    windings (N < 10 n) or for loads up to ``alpha_max`` (estimated clamp-curvature error above
    MAX_CURVATURE_ERROR). Callers offer an explicit override (``allow_coarse``)."""
    need_turn = math.ceil(2.0 * math.pi * n / MAX_TURN_PER_EDGE - 1e-9)
    scale = math.sqrt(4.0 * math.pi**2 * n**2 + 2.0 * abs(alpha_max))
    need_load = math.ceil(math.sqrt(_CURVATURE_ERROR_CONSTANT * abs(alpha_max) ** 1.5 / (MAX_CURVATURE_ERROR * scale)))
    need = max(need_turn, need_load)
    if segments < need:
        why = (f"each edge would turn by {360.0 * n / segments:.3g} degrees of the rest circle (at most 36)"
               if segments < need_turn else
               f"the clamp curvature's estimated error at alpha = {alpha_max:g} is "
               f"{100 * estimated_curvature_error(n, segments, alpha_max):.3g} % (at most {100 * MAX_CURVATURE_ERROR:g} %)")
        raise ValueError(f"{segments} segments are too coarse for n = {n:g} up to alpha = {alpha_max:g}: {why}; "
                         f"use at least {need} segments (or allow_coarse / --allow-coarse to run it anyway)")


@dataclass(frozen=True)
class Gravity:
    """The weight of the rod, alpha per unit length along -y: the energy (2c)
    alpha h sum_j W_j sin phi_j with W_j the weight hanging below edge j. Its derivatives in phi are
    local (diagonal), so the Hessian stays tridiagonal. All arrays (N,)."""

    def energy(self, model: "RodModel", phi: np.ndarray, alpha: float) -> float:
        return float(alpha * model.h * np.sum(model.weights * np.sin(phi)))

    def gradient(self, model: "RodModel", phi: np.ndarray, alpha: float) -> np.ndarray:
        return alpha * model.h * model.weights * np.cos(phi)

    def hessian_diag(self, model: "RodModel", phi: np.ndarray, alpha: float) -> np.ndarray:
        return -alpha * model.h * model.weights * np.sin(phi)

    def gradient_alpha(self, model: "RodModel", phi: np.ndarray) -> np.ndarray:
        """d(gradient)/d(alpha): the load direction of the branch tangent."""
        return model.h * model.weights * np.cos(phi)

    def hessian_alpha(self, model: "RodModel", phi: np.ndarray) -> np.ndarray:
        """d(hessian_diag)/d(alpha) = d(gradient_alpha)/d(phi) (diagonal)."""
        return -model.h * model.weights * np.sin(phi)

    def third_diag(self, model: "RodModel", phi: np.ndarray, alpha: float) -> np.ndarray:
        """d(hessian_diag)/d(phi): the third derivative of the load energy (diagonal)."""
        return -alpha * model.h * model.weights * np.cos(phi)

    def gershgorin(self, model: "RodModel", alpha: float) -> np.ndarray:
        """phi-independent bound of |hessian_diag|."""
        return abs(alpha) * model.h * model.weights


GRAVITY = Gravity()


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
    load: Gravity = field(default=GRAVITY, repr=False)

    def __post_init__(self):
        n = check_n(self.n)
        N = check_segments(self.segments)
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

        Bending rows sum to 4/h (2/h at the tip row); the load adds its own bound (gravity: |alpha| h W_j).
        Used as the fictitious masses of the relaxation: then every eigenvalue of M^-1 H lies in [-1, 1].
        """
        alpha = check_alpha(alpha)
        return _bend_row_sum(self) + self.load.gershgorin(self, alpha)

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
    alpha = check_alpha(alpha)
    h = model.h
    m = _moments(model, phi)
    bend = 0.25 * h * m[0] ** 2 + 0.5 * h * np.sum(m[1:-1] ** 2)
    return float(bend + model.load.energy(model, phi, alpha))


def gradient(model: RodModel, phi, alpha: float) -> np.ndarray:
    """(N,) gradient dE/dphi_j (3) = minus the generalised forces [K/L per rad]."""
    phi = _check_phi(model, phi)
    alpha = check_alpha(alpha)
    m = _moments(model, phi)
    return m[:-1] - m[1:] + model.load.gradient(model, phi, alpha)


def hessian(model: RodModel, phi, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """Tridiagonal Hessian of (2): ``(diag (N,), offdiag (N-1,))`` [K/L per rad^2]."""
    phi = _check_phi(model, phi)
    alpha = check_alpha(alpha)
    diag = model.bend_diag + model.load.hessian_diag(model, phi, alpha)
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


def min_eigenvalue(model: RodModel, phi, alpha: float, *, per_length: bool = True) -> float:
    """Smallest eigenvalue of the tridiagonal Hessian (Sturm-count bisection, drod.der.tridiag).

    With ``per_length`` (default) the Hessian is divided by the edge length h (every edge carries
    length h), so the value converges as N grows to the lowest eigenvalue of the continuum operator
    -d^2/ds^2 - alpha (1-s) sin theta with dtheta(0) = 0, dtheta'(1) = 0; otherwise the raw eigenvalue.
    """
    diag, off = hessian(model, phi, alpha)
    if per_length:
        diag, off = diag / model.h, off / model.h
    return tridiag.min_eigenvalue(diag, off)


def morse_index(model: RodModel, phi, alpha: float) -> int:
    """Number of Hessian eigenvalues <= 0 (LDL^T pivots <= 0; drod.der.tridiag.inertia)."""
    return tridiag.inertia(*hessian(model, phi, alpha))


def stable(model: RodModel, phi, alpha: float) -> bool:
    """True iff the Hessian is positive definite (every LDL^T pivot > 0): drod's one definition of
    a stable equilibrium, used by the kernels, the ramps' acceptance and their records alike."""
    return morse_index(model, phi, alpha) == 0


def tangent(model: RodModel, phi, alpha: float) -> np.ndarray | None:
    """(N,) d phi / d alpha along the equilibrium branch [rad per unit alpha].

    Differentiating g(phi(alpha), alpha) = 0: H dphi/dalpha = -dg/dalpha (for gravity
    -h W_j cos phi_j). Thomas solve; None where the Hessian is singular (a fold)."""
    phi = _check_phi(model, phi)
    diag, off = hessian(model, phi, alpha)
    return tridiag.thomas_solve(diag, off, -model.load.gradient_alpha(model, phi))


def second_tangent(model: RodModel, phi, alpha: float, t=None) -> np.ndarray | None:
    """(N,) d^2 phi / d alpha^2 along the equilibrium branch at the equilibrium ``phi``.

    Differentiating H dphi/dalpha + dg/dalpha = 0 once more (bending is quadratic, the load linear
    in alpha): H phi'' = -(E3 t^2 + 2 G t), elementwise diagonals E3 = load.third_diag (the third
    derivative of the load energy) and G = load.hessian_alpha, with t = dphi/dalpha (computed
    unless given). None where the Hessian is singular."""
    phi = _check_phi(model, phi)
    if t is None:
        t = tangent(model, phi, alpha)
        if t is None:
            return None
    t = np.asarray(t, dtype=np.float64)
    diag, off = hessian(model, phi, alpha)
    rhs = -(model.load.third_diag(model, phi, alpha) * t * t + 2.0 * model.load.hessian_alpha(model, phi) * t)
    return tridiag.thomas_solve(diag, off, rhs)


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
    alpha = check_alpha(alpha)
    return {**shape_observables(model, phi, alpha, nodes(phi)), "energy": energy(model, phi, alpha)}


def curvature(model: RodModel, phi) -> np.ndarray:
    """(N,) discrete curvature at the nodes 0..N-1 [1/L]: 2 phi_0/h at the clamp (the ghost edge
    -phi_0), (phi_i - phi_{i-1})/h inside."""
    phi = np.asarray(phi, dtype=np.float64)
    return np.concatenate(([2.0 * phi[0] / model.h], np.diff(phi) / model.h))


def shape_observables(model: RodModel, phi: np.ndarray, alpha: float, xy: np.ndarray) -> dict:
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
