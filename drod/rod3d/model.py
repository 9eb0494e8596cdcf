"""A 3D discrete elastic rod (Bergou et al. 2008, 2010) in reduced, exactly inextensible
coordinates: numpy reference of its energy, gradient and banded Hessian.

Geometry and frames (lengths in L, energies in K/L). The rod has N edges of length h = 1/N. Each
edge k carries its material frame F_k = [d1, d2, d3] (a rotation, stored as a unit quaternion
q_k = (w, x, y, z)), with d3 = t_k its unit tangent; the nodes follow from the tangents exactly as
in the planar DER (drod/der/model.py, eq. (1)),

    x_0 = 0,   x_{k+1} = x_k + h t_k,                                                        (1)

so inextensibility is exact (a constraint built into the coordinates: no stretching stiffness,
nothing to measure). World axes: x along the clamp tangent, y up (gravity along -y), z out of the
rest plane. The clamp frame is F_c = [e_y, e_z, e_x] (d1 the in-plane normal, d2 = e_z the rest
plane's normal, d3 = e_x horizontal). A planar state with edge angles phi_k (the planar DER's
coordinates) has F_k = R_z(phi_k) F_c: d2 = e_z on every edge.

Energy: one term per node i = 0..N-1 between "edge" i-1 (the clamp frame for i = 0) and edge i,
with Voronoi length l_0 = h/2 (the clamp node: from s = 0 to the first edge's midpoint) and l_i = h,

    E_i = (1/(2 l_i)) |kb_i - l_i kappa0 d2avg|^2 (bending, isotropic K = 1)                     (2a)
        + (C/(2 l_i)) m_i^2                       (twist, C = 1/(1 + nu))                       (2b)
        + alpha h W_i (t_i . e_y)                 (gravity, W_i = 1 - (i + 1/2) h as planar)    (2c)

with kb_i the discrete curvature binormal of Bergou et al. (2008, eq. (1)) taken with magnitude
the turning angle psi_i between t_{i-1} and t_i (kb = psi b, b = t_{i-1} x t_i / |.|) rather than
2 tan(psi/2): both are second order, and the turning angle makes (2a) on a planar state exactly the
planar DER's (h/2)(psi_i/h - kappa0)^2 (and the clamp term (h/4)(2 phi_0/h - kappa0)^2), so a
planar state of this rod IS a state of the planar DER with the same energy. Its material components
are averaged over the two edges (Bergou 2008, eq. (7)): the rest curvature kappa0 = -2 pi n lies
about d2 (in the rest plane, with the planar DER's sign), and because kb is normal to both tangents
|(kb.d1_k, kb.d2_k)| = |kb|, so (2a) reads (1/(2l)) [psi^2 - l kappa0 (kb.d2_{i-1} + kb.d2_i) +
l^2 kappa0^2]. m_i is Bergou's material twist: the angle about t_i from the parallel transport of
d1_{i-1} (from t_{i-1} to t_i) to d1_i; at the clamp the clamp frame is held (position and frame).
The free end carries no bending or twist term (natural boundary conditions). With F_A^T F_B = Q the
relative rotation of two adjacent frames, Q = S T is its swing-twist decomposition (S the minimal
rotation taking t_A to t_B, T a rotation by m about d3), and with Q's quaternion (w, x, y, z),
w >= 0:

    psi = 2 asin(sigma), sigma = sqrt(x^2 + y^2),   m = 2 atan(z / w),
    kb.d2_A = (psi/sigma) (w y + z x) / sqrt(w^2 + z^2),   kb.d2_B = (psi/sigma) (w y - z x) / sqrt(w^2 + z^2).  (3)

Reference frame and coordinates (time-parallel transport, Bergou et al. 2010). A state stores
each edge's material frame; a change of state is given in local coordinates (rho1, rho2, theta) per
edge: the tangent moves along the great circle exp([rho]) (rho = rho1 d1 + rho2 d2, i.e. the frame
is parallel-transported to the new tangent: the time-parallel reference frame) and the material
frame then turns by the twist angle theta about it,

    F_k(rho, theta) = exp([rho]) exp(theta [t_k]) F_k  =  F_k exp([(rho1, rho2, 0)]) exp([(0, 0, theta)]).

After every accepted step the frames absorb the step (the chart is re-centred), so theta is always
measured from the parallel transport of the last state. This keeps each energy term a function of
the coordinates of two adjacent edges only, and the Hessian block tridiagonal (3 x 3 blocks,
half-bandwidth 5). Space-parallel transport from the clamp (Bergou 2008's Bishop frame) would make
every edge's reference frame depend on every tangent before it: a dense Hessian. On a planar state
rho2 is exactly the planar DER's edge angle change (R_z), and (rho1, theta) the out-of-plane
degrees of freedom (tilt of the tangent out of the plane and twist), which the symmetry z -> -z
decouples from rho2 in the Hessian.

Derivatives are exact: each term is evaluated on second-order jets (drod/rod3d/jets.py) in its six
local coordinates. Nothing here imports Warp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drod.quantities import check_alpha, check_n, check_segments
from drod.rod3d import jets as J

__all__ = [
    "Rod3DModel",
    "DEFAULT_POISSON",
    "CLAMP_QUATERNION",
    "check_poisson",
    "planar_state",
    "rest_state",
    "frames",
    "tangents",
    "nodes",
    "apply_step",
    "energy",
    "gradient",
    "hessian_banded",
    "hessian_dense",
    "gradient_alpha",
    "node_terms",
    "node_derivatives",
    "assemble_gradient",
    "assemble_banded",
    "twist",
    "turning_angles",
    "out_of_plane_block",
    "in_plane_block",
    "sub_block",
    "BANDWIDTH",
]

# Poisson ratio of PLA (issue 22/23's default); the torsional stiffness is K / (1 + nu).
DEFAULT_POISSON = 0.35
# Half-bandwidth of the Hessian: node i couples the 3 + 3 coordinates of edges i-1 and i.
BANDWIDTH = 5
# The clamp frame [d1, d2, d3] = [e_y, e_z, e_x]: the rotation by 120 degrees about (1, 1, 1).
CLAMP_QUATERNION = np.array([0.5, 0.5, 0.5, 0.5])

# Taylor coefficients (in r^2) of cos(r/2) and sin(r/2)/r: the exponential of a rotation vector of
# length r as a quaternion. 14 terms: the first omitted term is below 1e-24 for r <= pi.
_COS_HALF = [(-1.0) ** k / (4.0**k * math.factorial(2 * k)) for k in range(14)]
_SINC_HALF = [(-1.0) ** k / (2.0 * 4.0**k * math.factorial(2 * k + 1)) for k in range(14)]
# asin(sqrt(u))/sqrt(u) = sum_k (2k)! / (4^k (k!)^2 (2k+1)) u^k, used below u = 1e-2 (turning
# angles below 11.5 degrees, where sqrt(u) would make the jets lose digits near a straight pair of
# edges); 10 terms leave < 1e-20 there. Above it the closed form is exact and well conditioned.
_ASIN_SERIES = [math.factorial(2 * k) / (4.0**k * math.factorial(k) ** 2 * (2 * k + 1)) for k in range(10)]
_ASIN_SERIES_MAX_U = 1e-2
# At the chart's centre (dq = 0) r^2 is a jet with zero value and gradient: every power r^(2k),
# k >= 2, has zero value, gradient and Hessian there, so two terms of the exponential's series
# give its exact jets (the relaxation always differentiates at the centre; the tests at dq != 0
# use the full series).
CENTRED_TERMS = 2


def check_poisson(nu) -> float:
    """Poisson's ratio nu, finite and in [0, 0.5) (the torsional stiffness K / (1 + nu) must stay
    positive and an isotropic solid has nu <= 0.5; negative nu is outside this model's intent)."""
    if isinstance(nu, bool) or not isinstance(nu, (int, float)) or not math.isfinite(float(nu)) \
            or not (0.0 <= float(nu) <= 0.5):
        raise ValueError(f"poisson (Poisson's ratio) must be a finite real number in [0, 0.5], got {nu!r}")
    return float(nu)


@dataclass(frozen=True)
class Rod3DModel:
    """Constant data of one discretised 3D rod.

    Attributes:
        n: windings of the rest circle (> 0). segments: edges N (>= 2). poisson: nu in [0, 0.5].
        h: 1/N. kappa0: rest curvature -2 pi n about d2. twist_stiffness: C = 1/(1 + nu) [K].
        lengths: (N,) Voronoi lengths l_i of the nodes 0..N-1 (h/2 at the clamp, h inside).
        weights: (N,) W_j = 1 - (j + 1/2) h, the weight hanging below edge j (as in the planar DER).
    """

    n: float
    segments: int
    poisson: float = DEFAULT_POISSON
    h: float = field(init=False)
    kappa0: float = field(init=False)
    twist_stiffness: float = field(init=False)
    lengths: np.ndarray = field(init=False, repr=False)
    weights: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        n = check_n(self.n)
        N = check_segments(self.segments)
        nu = check_poisson(self.poisson)
        h = 1.0 / N
        j = np.arange(N, dtype=np.float64)
        lengths = np.full(N, h)
        lengths[0] = 0.5 * h
        for name, value in (("n", n), ("segments", N), ("poisson", nu), ("h", h), ("kappa0", -2.0 * math.pi * n),
                            ("twist_stiffness", 1.0 / (1.0 + nu)), ("lengths", lengths),
                            ("weights", 1.0 - (j + 0.5) * h)):
            if isinstance(value, np.ndarray):
                value.setflags(write=False)
            object.__setattr__(self, name, value)

    @property
    def size(self) -> int:
        """Number of coordinates, 3N."""
        return 3 * self.segments


# ----------------------------------------------------------------------------- quaternions (plain)
def _qmul(a, b):
    """Hamilton product of quaternion arrays (..., 4)."""
    a, b = np.asarray(a), np.asarray(b)
    if a.ndim != 2 or b.ndim != 2:
        w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
        w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
        return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                         w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                         w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                         w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=-1)
    # (M, 4) arrays, the relaxation's case: the same arithmetic into one preallocated array
    w1, x1, y1, z1 = a.T
    w2, x2, y2, z2 = b.T
    out = np.empty((max(a.shape[0], b.shape[0]), 4))
    out[:, 0] = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    out[:, 1] = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    out[:, 2] = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    out[:, 3] = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
    return out


def _check_quats(model: Rod3DModel, quats) -> np.ndarray:
    q = np.asarray(quats, dtype=np.float64)
    if q.shape != (model.segments, 4):
        raise ValueError(f"quats must have shape ({model.segments}, 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError("quats must be finite")
    norm = np.linalg.norm(q, axis=1)
    # Unit quaternions to round-off: every state this package makes is normalised after each step.
    if np.max(np.abs(norm - 1.0)) > 1e-12:
        raise ValueError("quats must be unit quaternions")
    return q


def planar_state(model: Rod3DModel, phi) -> np.ndarray:
    """(N, 4) frames of the planar state with edge angles ``phi`` (N,) [rad] (the planar DER's
    coordinates): F_k = R_z(phi_k) F_c, so d2 = e_z and t_k = (cos phi_k, sin phi_k, 0)."""
    phi = np.asarray(phi, dtype=np.float64)
    if phi.shape != (model.segments,):
        raise ValueError(f"phi must have shape ({model.segments},), got {phi.shape}")
    qz = np.zeros((model.segments, 4))
    qz[:, 0] = np.cos(0.5 * phi)
    qz[:, 3] = np.sin(0.5 * phi)
    return _qmul(qz, CLAMP_QUATERNION)


def rest_state(model: Rod3DModel) -> np.ndarray:
    """(N, 4) the rest shape: the planar n-covered circle phi_k = kappa0 (k + 1/2) h."""
    return planar_state(model, model.kappa0 * (np.arange(model.segments) + 0.5) * model.h)


def frames(quats) -> np.ndarray:
    """(N, 3, 3) rotation matrices [d1 d2 d3] (columns) of unit quaternions (N, 4)."""
    w, x, y, z = np.moveaxis(np.asarray(quats, dtype=np.float64), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], axis=-1),
        np.stack([2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)], axis=-1),
        np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=-1)


def tangents(quats) -> np.ndarray:
    """(N, 3) unit tangents d3 of the frames (the third column of :func:`frames`, computed alone)."""
    q = np.asarray(quats, dtype=np.float64)
    if q.ndim != 2:
        return frames(q)[:, :, 2]
    w, x, y, z = q.T
    out = np.empty((q.shape[0], 3))
    out[:, 0] = 2 * (x * z + w * y)
    out[:, 1] = 2 * (y * z - w * x)
    out[:, 2] = 1 - 2 * (x * x + y * y)
    return out


def nodes(model: Rod3DModel, quats) -> np.ndarray:
    """(N+1, 3) node positions (1) [L], clamp node at the origin."""
    t = tangents(_check_quats(model, quats))
    out = np.zeros((model.segments + 1, 3))
    out[1:] = np.cumsum(model.h * t, axis=0)
    return out


def apply_step(model: Rod3DModel, quats, dq) -> np.ndarray:
    """(N, 4) the frames moved by the local coordinates ``dq`` (N, 3) = (rho1, rho2, theta) per edge:
    q <- q exp((rho1, rho2, 0)/2) exp((0, 0, theta)/2) (body frame), renormalised. The result is the
    new centre of the chart (time-parallel transport)."""
    return _apply_step(model, _check_quats(model, quats), dq)


def _apply_step(model: Rod3DModel, q: np.ndarray, dq) -> np.ndarray:
    """:func:`apply_step` on frames already checked (unit quaternions (N, 4): the relaxation's own
    iterates, each the normalised output of this function)."""
    dq = np.asarray(dq, dtype=np.float64).reshape(model.segments, 3)
    r = np.hypot(dq[:, 0], dq[:, 1])
    qr = np.zeros((model.segments, 4))
    qr[:, 0] = np.cos(0.5 * r)
    # sin(r/2)/r, with its limit 1/2 at r = 0
    s = np.where(r > 1e-8, np.sin(0.5 * r) / np.where(r > 1e-8, r, 1.0), 0.5 - r * r / 48.0)
    qr[:, 1] = s * dq[:, 0]
    qr[:, 2] = s * dq[:, 1]
    qt = np.zeros((model.segments, 4))
    qt[:, 0] = np.cos(0.5 * dq[:, 2])
    qt[:, 3] = np.sin(0.5 * dq[:, 2])
    out = _qmul(_qmul(q, qr), qt)
    return out / np.linalg.norm(out, axis=1)[:, None]


# ----------------------------------------------------------------------------- the energy on jets
def _local_quaternion(qa, coords, terms: int = len(_COS_HALF)):
    """Jets of q_a exp((rho1, rho2, 0)/2) exp((0, 0, theta)/2) for constant q_a (M, 4) and jets
    coords = (rho1, rho2, theta); the exponential's series truncated to ``terms`` terms."""
    r1, r2, th = coords
    rr = r1 * r1 + r2 * r2
    C = J.series(rr, _COS_HALF[:terms])
    S = J.series(rr, _SINC_HALF[:terms])
    ct, st = (0.5 * th).cos(), (0.5 * th).sin()
    # (C, S r1, S r2, 0) (x) (ct, 0, 0, st)
    p = (C * ct, S * (r1 * ct + r2 * st), S * (r2 * ct - r1 * st), C * st)
    w, x, y, z = (qa[:, k] for k in range(4))
    pw, px, py, pz = p
    # q_a (x) p (Hamilton product, q_a constant on the left)
    return (pw * w - px * x - py * y - pz * z,
            px * w + pw * x + pz * y - py * z,
            py * w - pz * x + pw * y + px * z,
            pz * w + py * x - px * y + pw * z)


def _psi_over_sigma(u):
    """Jet of psi/sigma = 2 asin(sqrt(u))/sqrt(u) (eq. (3)), series below _ASIN_SERIES_MAX_U."""
    small = u.v < _ASIN_SERIES_MAX_U
    # the series and its first two derivatives by Horner's rule on the values, then one chain rule
    # (the kernel's psi_over_sigma, operation for operation)
    c = _ASIN_SERIES
    f0 = np.full(u.v.shape, c[-1])
    f1 = np.zeros(u.v.shape)
    f2 = np.zeros(u.v.shape)
    for ck in reversed(c[:-1]):
        f2 = f2 * u.v + 2.0 * f1
        f1 = f1 * u.v + f0
        f0 = f0 * u.v + ck
    ser = u.apply(2.0 * f0, 2.0 * f1, 2.0 * f2)
    if np.all(small):
        return ser
    V = u.g.shape[1]
    safe = J.where(small, J.constant(np.full(u.v.shape, 0.25), V), u)
    sq = safe.sqrt()
    closed = 2.0 * sq.asin() / sq
    return J.where(small, ser, closed)


def _stencils(model: Rod3DModel, q: np.ndarray, dq: np.ndarray | None):
    """Anchor frames and local coordinates of the N node stencils: A = edge i-1 (the clamp for
    i = 0), B = edge i; values (N, 6) = (coords of A, coords of B)."""
    N = model.segments
    qa = np.vstack([CLAMP_QUATERNION[None, :], q[:-1]])
    vals = np.zeros((N, 6))
    if dq is not None:
        d = np.asarray(dq, dtype=np.float64).reshape(N, 3)
        vals[1:, :3] = d[:-1]
        vals[:, 3:] = d
    return qa, q, vals


def _node_jets(model: Rod3DModel, q: np.ndarray, alpha: float, dq=None, *, V: int = 6, parts: bool = False):
    """Jets of the node terms (2) in the six local coordinates of each stencil (V = 6) or values only
    (V = 0). Returns the total per node, or (bend, twist, gravity, psi, m) with ``parts``."""
    qa, qb, vals = _stencils(model, q, dq)
    if V == 6:
        xs = J.variables(vals)
    else:
        xs = [J.constant(vals[:, k], 0) for k in range(6)]
    terms = CENTRED_TERMS if dq is None else len(_COS_HALF)
    QA = _local_quaternion(qa, xs[:3], terms)
    QB = _local_quaternion(qb, xs[3:], terms)
    # The clamp's frame is fixed: its coordinates are zero and its derivatives are dropped on assembly.
    aw, ax, ay, az = QA
    bw, bx, by, bz = QB
    # Q = conj(QA) (x) QB: the rotation from frame A to frame B in A's body frame.
    w = aw * bw + ax * bx + ay * by + az * bz
    x = aw * bx - ax * bw - ay * bz + az * by
    y = aw * by + ax * bz - ay * bw - az * bx
    z = aw * bz - ax * by + ay * bx - az * bw
    sign = np.where(w.v < 0.0, -1.0, 1.0)  # q and -q are the same rotation: take w >= 0
    w, x, y, z = (c * sign for c in (w, x, y, z))
    u = x * x + y * y
    ps = _psi_over_sigma(u)
    psi2 = ps * ps * u
    c = (w * w + z * z).sqrt()
    kb_b = ps * (w * y - z * x) / c
    kb_a = ps * (z * x + w * y) / c
    m = 2.0 * (z / w).atan()
    l = model.lengths
    k0 = model.kappa0
    bend = (psi2 - (l * k0) * (kb_a + kb_b) + l * l * k0 * k0) * (0.5 / l)
    tw = (m * m) * (0.5 * model.twist_stiffness / l)
    # gravity of edge i (the B edge): t_y = 2 (y z - w x) of its frame
    gw, gx, gy, gz = QB
    grav = (gy * gz - gw * gx) * (2.0 * alpha * model.h * model.weights)
    if parts:
        return bend, tw, grav, 2.0 * np.arcsin(np.sqrt(u.v)), m
    return bend + tw + grav


def node_terms(model: Rod3DModel, quats, alpha: float) -> dict:
    """Per-node values (N,) of the bending (2a), twist (2b) and gravity (2c) terms, the turning
    angles psi_i and the material twists m_i [rad] of a state (no derivatives)."""
    q = _check_quats(model, quats)
    alpha = check_alpha(alpha)
    bend, tw, grav, psi, m = _node_jets(model, q, alpha, V=0, parts=True)
    return {"bend": bend.v, "twist": tw.v, "gravity": grav.v, "psi": psi, "m": m.v}


def twist(model: Rod3DModel, quats) -> np.ndarray:
    """(N,) material twist m_i [rad] between edge i-1 (the clamp for i = 0) and edge i.

    Plain numpy, without jets: the same operations as :func:`_node_jets`' values at the chart's
    centre (there the local quaternions equal the frames exactly, and z/w is z * (1/w) as the jets
    divide), so it equals ``node_terms(...)["m"]`` bit for bit at a twentieth of the cost (the
    ramps call it twice per load step)."""
    q = _check_quats(model, quats)
    qa = np.vstack([CLAMP_QUATERNION[None, :], q[:-1]])
    aw, ax, ay, az = qa.T
    bw, bx, by, bz = q.T
    # Q = conj(q_A) (x) q_B, w >= 0 (eq. (3))
    w = aw * bw + ax * bx + ay * by + az * bz
    z = aw * bz - ax * by + ay * bx - az * bw
    sign = np.where(w < 0.0, -1.0, 1.0)
    w, z = w * sign, z * sign
    return np.arctan(z * (1.0 / w)) * 2.0


def turning_angles(model: Rod3DModel, quats) -> np.ndarray:
    """(N,) unsigned turning angles psi_i [rad] between edge i-1 (the clamp for i = 0) and edge i."""
    return node_terms(model, quats, 0.0)["psi"]


def energy(model: Rod3DModel, quats, alpha: float, dq=None) -> float:
    """Energy (2) [K/L] of the state ``quats`` (N, 4) moved by local coordinates ``dq`` (N, 3)
    (default zero)."""
    q = _check_quats(model, quats)
    alpha = check_alpha(alpha)
    return float(np.sum(_node_jets(model, q, alpha, dq, V=0).v))


def node_derivatives(model: Rod3DModel, quats, alpha: float, dq=None):
    """(values (N,), gradients (N, 6), Hessians (N, 6, 6)) of the node terms (2) in the local
    coordinates (edge i-1's, then edge i's) of each stencil: the numpy reference of the Warp
    kernel drod.rod3d.kernels.node_terms_kernel."""
    q = _check_quats(model, quats)
    alpha = check_alpha(alpha)
    e = _node_jets(model, q, alpha, dq)
    return e.v, e.g, e.h


def assemble_gradient(model: Rod3DModel, local_g: np.ndarray) -> np.ndarray:
    """(3N,) gradient from the stencils' local gradients (N, 6); node 0's clamp part is dropped."""
    N = model.segments
    g = np.zeros((N, 3))
    g += local_g[:, 3:]
    g[:-1] += local_g[1:, :3]  # node i's A edge is edge i-1
    return g.reshape(-1)


def assemble_banded(model: Rod3DModel, local_h: np.ndarray) -> np.ndarray:
    """The Hessian (3N x 3N, symmetric, half-bandwidth 5) from the stencils' local Hessians
    (N, 6, 6), in upper banded storage (6, 3N): ab[5 + r - c, c] = H[r, c] for r <= c (scipy.linalg's
    solveh_banded / eigvals_banded layout)."""
    N = model.segments
    u = BANDWIDTH
    src, dst = _banded_scatter(N)
    # one scatter-add of the upper triangles of all stencils (np.bincount sums in index order)
    ab = np.bincount(dst, weights=np.asarray(local_h).reshape(-1)[src], minlength=(u + 1) * 3 * N)
    return ab.reshape(u + 1, 3 * N)


_SCATTER: dict = {}


def _banded_scatter(N: int):
    """(src, dst): flat indices into local Hessians (N, 6, 6) and into the banded (6, 3N) array of
    every upper-triangle entry (a <= b) of every stencil, node 0's clamp rows (a < 3) left out."""
    out = _SCATTER.get(N)
    if out is None:
        u = BANDWIDTH
        src, dst = [], []
        base = 3 * (np.arange(N) - 1)  # global index of the stencil's local coordinate 0
        for a in range(6):
            for b in range(a, 6):
                k = np.arange(1 if a < 3 else 0, N)  # node 0: the clamp's coordinates are not unknowns
                src.append(k * 36 + a * 6 + b)
                dst.append((u + a - b) * 3 * N + base[k] + b)
        out = _SCATTER[N] = (np.concatenate(src), np.concatenate(dst))
        if len(_SCATTER) > 16:
            _SCATTER.pop(next(iter(_SCATTER)))
    return out


def gradient(model: Rod3DModel, quats, alpha: float, dq=None) -> np.ndarray:
    """(3N,) gradient of the energy in the local coordinates (rho1, rho2, theta) of each edge, at
    ``dq`` (default zero, the chart's centre) [K/L per rad]."""
    return assemble_gradient(model, node_derivatives(model, quats, alpha, dq)[1])


def gradient_alpha(model: Rod3DModel, quats) -> np.ndarray:
    """(3N,) d(gradient)/d(alpha) at the chart's centre: the gravity term's gradient at alpha = 1
    (bending and twist do not depend on alpha)."""
    q = _check_quats(model, quats)
    return gradient(model, q, 1.0) - gradient(model, q, 0.0)


def hessian_banded(model: Rod3DModel, quats, alpha: float, dq=None) -> np.ndarray:
    """The Hessian in upper banded storage (6, 3N) (see :func:`assemble_banded`)."""
    return assemble_banded(model, node_derivatives(model, quats, alpha, dq)[2])


def hessian_dense(model: Rod3DModel, quats, alpha: float, dq=None) -> np.ndarray:
    """The Hessian as a dense (3N, 3N) array (for tests and small N)."""
    ab = hessian_banded(model, quats, alpha, dq)
    n = ab.shape[1]
    u = ab.shape[0] - 1
    H = np.zeros((n, n))
    for k in range(u + 1):
        d = ab[u - k, k:]
        idx = np.arange(n - k)
        H[idx, idx + k] = d
        H[idx + k, idx] = d
    return H


def sub_block(ab: np.ndarray, keep: list[int]) -> np.ndarray:
    """The sub-Hessian on the coordinates ``keep`` (a subset of (0, 1, 2)) of every edge, in upper
    banded storage of half-bandwidth 2 len(keep) - 1."""
    n = ab.shape[1]
    u = ab.shape[0] - 1
    idx = np.array([3 * k + a for k in range(n // 3) for a in keep])
    m = len(keep)
    uu = 2 * m - 1
    out = np.zeros((uu + 1, idx.size))
    for c in range(idx.size):
        for r in range(max(0, c - uu), c + 1):
            gr, gc = idx[r], idx[c]
            if gc - gr <= u:
                out[uu + r - c, c] = ab[u + gr - gc, gc]
    return out


def out_of_plane_block(model: Rod3DModel, quats, alpha: float) -> np.ndarray:
    """The Hessian restricted to the out-of-plane coordinates (rho1, theta) of each edge (2N x 2N,
    upper banded, half-bandwidth 3). At a planar state these decouple exactly from rho2 (the
    symmetry z -> -z), so its lowest eigenvalue is the planar state's out-of-plane stability."""
    return sub_block(hessian_banded(model, quats, alpha), [0, 2])


def in_plane_block(model: Rod3DModel, quats, alpha: float) -> np.ndarray:
    """The Hessian restricted to rho2 (N x N, upper banded, half-bandwidth 1): at a planar state the
    planar DER's tridiagonal Hessian in its edge angles."""
    return sub_block(hessian_banded(model, quats, alpha), [1])
