"""Out-of-plane (bend-twist) stability of the planar equilibria: the second variation of the 3D
Kirchhoff rod restricted to perturbations out of the plane (docs/out-of-plane.md has the derivation).

The rod of :mod:`drod.reference.bvp`, now allowed to leave its plane: isotropic section (bending
stiffness K about both principal axes, K = 1 in these units), torsional stiffness C = c K with
c = 1 / (1 + nu), inextensible and unshearable, rest curvature -2 pi n about the plane's normal e_z,
clamped at s = 0 (position and frame), free at s = 1, weight alpha per unit length along -y. About
a planar state theta(s) the frame is perturbed by the small rotation psi = p1 d1 + p2 d2 + p3 d3
(d3 the tangent, d1 = (-sin theta, cos theta, 0) the in-plane normal, d2 = e_z). By the symmetry
z -> -z the second variation splits into the in-plane part (p2: operator (4) of bvp.py) and the
out-of-plane part in (p1, p3): p1 tilts the tangent out of the plane (dz/ds = -p1), p3 twists the
section. With kappa = theta', mu = theta' + 2 pi n (the bending moment / K), q = alpha (1 - s):

    Q[p] = int_0^1 [ (p1' + kappa p3)^2 + c (p3' - kappa p1)^2                        (OP1)
                     - mu (p3 p1' - p1 p3' + kappa (p1^2 + p3^2))
                     + q (cos theta p1 p3 - sin theta p1^2) ] ds,
    p1(0) = p3(0) = 0 (clamp); natural conditions at s = 1 (free end).

Q is the second derivative d^2 E / d eps^2 of the energy along the perturbation (no factor 1/2),
like the in-plane (4). Stability is measured by the lowest eigenvalue of the pencil

    Q[p] = lambda int_0^1 (p1^2 + p3^2) ds                                              (OP2)

i.e. the metric is the L2 norm of the rotation field psi (both components alike, unit density),
the same as the in-plane operator's int v^2 ds; lambda is in units of K / L^2 per unit of that
metric (the in-plane min_eigenvalue's units). lambda > 0: the planar state is a strict local
minimum against every out-of-plane perturbation.

Discretisation: the weak (Rayleigh-Ritz) form of (OP1)-(OP2) on the branch's own Chebyshev grid
(unknowns p1, p3 at nodes 1..M, p(0) = 0 imposed, the natural conditions left to the weak form),
derivatives by the Chebyshev D and integrals by the Clenshaw-Curtis weights, exactly as the
in-plane (4) in bvp.py: a symmetric pencil A x = lambda W x, spectrally accurate. The two squares
of (OP1) are kept as factors (A = Ba^T Ba + c Bb^T Bb + Z) so the eigenvalue is evaluated as a
Rayleigh quotient with sums of squares (accuracy ~eps |Z|, not eps M^4).

Nothing here imports the DER or Warp: tests/rod3d_reference.py (an independent 3D discrete
elastic rod) and the closed form of the unloaded arc (Castigliano) are held against it in
tests/test_out_of_plane.py.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.linalg import eigh as _eigh

from drod.blas import blas_threads
from drod.quantities import check_int, check_real
from drod.reference.eigen import shifted_inverse_iteration

__all__ = ["DEFAULT_POISSON", "check_poisson", "OutOfPlaneOperator", "OutOfPlaneMode", "out_of_plane_operator",
           "out_of_plane_eigenvalue", "out_of_plane_mode", "Onset", "OnsetParams", "OutOfPlaneOnsets",
           "out_of_plane_onsets", "legs_out_of_plane", "eigenvalue_gradient", "OnsetSystem", "OnsetCurve",
           "trace_onset_curve", "OnsetMap", "compute_onset_map"]

# PLA's Poisson ratio (the seed's filament); every function takes it as a keyword.
DEFAULT_POISSON = 0.35


def check_poisson(poisson) -> float:
    """nu in [0, 0.5]: an isotropic elastic solid with positive shear and bulk moduli and no
    auxetic behaviour (the issue's range; C = K / (1 + nu) for a circular section)."""
    ok = (not isinstance(poisson, bool) and isinstance(poisson, (int, float, np.floating))
          and math.isfinite(float(poisson)) and 0.0 <= float(poisson) <= 0.5)
    if not ok:
        raise ValueError(f"poisson (Poisson's ratio) must be a number in [0, 0.5], got {poisson!r}")
    return float(poisson)


@dataclasses.dataclass(frozen=True, eq=False)
class OutOfPlaneOperator:
    """The discretised (OP1)-(OP2) of one planar state.

    Unknowns x = (p1[1..M], p3[1..M]) (2M,) at the Chebyshev nodes 1..M (p(0) = 0). ``stiffness``
    (2M, 2M) symmetric: x^T A x = Q[p]; ``mass`` (2M,): the diagonal of W (Clenshaw-Curtis weights
    twice), x^T W x = int p1^2 + p3^2 ds. ``ba`` (M+1, 2M), ``bb`` (M+1, 2M), ``z`` (2M, 2M): the
    factors A = ba^T ba + c bb^T bb + z (c = 1 / (1 + poisson)). ``load_p1`` (2M,): the
    quadrature row of int_0^1 p1 ds (minus the tip's out-of-plane displacement: z(1) = -int p1)."""

    s: np.ndarray
    poisson: float
    stiffness: np.ndarray = dataclasses.field(repr=False)
    mass: np.ndarray = dataclasses.field(repr=False)
    ba: np.ndarray = dataclasses.field(repr=False)
    bb: np.ndarray = dataclasses.field(repr=False)
    z: np.ndarray = dataclasses.field(repr=False)
    load_p1: np.ndarray = dataclasses.field(repr=False)

    @property
    def twist_ratio(self) -> float:
        """c = C / K = 1 / (1 + nu)."""
        return 1.0 / (1.0 + self.poisson)

    def rayleigh(self, x: np.ndarray) -> float:
        """Q[x] / int |psi|^2 with the squares summed as squares (see the module docstring)."""
        a, b = self.ba @ x, self.bb @ x
        return float((a @ a + self.twist_ratio * (b @ b) + x @ (self.z @ x)) / (x @ (self.mass * x)))

    def tip_response(self, force: float = 1.0) -> np.ndarray:
        """The linear response x (2M,) to a tip force ``force`` (units K / L^2) along +e_z: the
        minimiser of Q[x] / 2 - force * z(1) with z(1) = -int p1 ds, i.e. A x = -force load_p1."""
        return np.linalg.solve(self.stiffness, -force * self.load_p1)


@dataclasses.dataclass(frozen=True, eq=False)
class OutOfPlaneMode:
    """The lowest out-of-plane eigenpair of a planar state. ``eigenvalue`` (K / L^2, metric (OP2));
    on the Chebyshev nodes ``s`` (M+1,): ``tilt`` p1 (rad: the tangent leaves the plane by -p1
    along e_z), ``twist`` p3 (rad: rotation of the section about the tangent), ``displacement`` z(s)
    = -int_0^s p1 (units L, along e_z). Normalised to int (p1^2 + p3^2) ds = 1, sign chosen so
    that the largest |z| is positive."""

    eigenvalue: float
    s: np.ndarray = dataclasses.field(repr=False)
    tilt: np.ndarray = dataclasses.field(repr=False)
    twist: np.ndarray = dataclasses.field(repr=False)
    displacement: np.ndarray = dataclasses.field(repr=False)

    @property
    def stable(self) -> bool:
        return self.eigenvalue > 0.0


def out_of_plane_operator(solution, *, poisson: float = DEFAULT_POISSON) -> OutOfPlaneOperator:
    """Assemble the discretised (OP1)-(OP2) of ``solution`` (a :class:`drod.reference.Solution`,
    any state of a branch) on its own Chebyshev grid. Runs with one BLAS thread (bvp.py: the
    fastest for these sizes; multithreaded OpenBLAS on a loaded machine was 10x slower here)."""
    nu = check_poisson(poisson)
    with blas_threads(1):
        return _assemble(solution, nu)


def _assemble(solution, nu) -> OutOfPlaneOperator:
    g = solution.grid
    th = np.asarray(solution.theta_nodes, dtype=float)
    m = g.m
    kappa = g.D @ th  # theta'
    mu = kappa + 2.0 * math.pi * float(solution.n)  # moment / K, zero at the free end
    q = float(solution.alpha) * (1.0 - g.s)  # weight hanging below s
    w = g.w
    sw = np.sqrt(w)
    d1 = g.D[:, 1:]  # (M+1, M): derivative of a field vanishing at node 0
    sel = np.zeros((m + 1, m))
    sel[1:, :] = np.eye(m)  # (M+1, M): node values of that field
    c = 1.0 / (1.0 + nu)
    # (p1' + kappa p3) and (p3' - kappa p1) at the nodes, weighted by sqrt(w)
    ba = sw[:, None] * np.hstack([d1, kappa[:, None] * sel])
    bb = sw[:, None] * np.hstack([-kappa[:, None] * sel, d1])
    # lower-order part Z: -mu (p3 p1' - p1 p3') is x1^T (T - T^T) x3 with T = S^T W mu D1;
    # -mu kappa (p1^2 + p3^2) and -q sin(theta) p1^2 diagonal; q cos(theta) p1 p3 a diagonal coupling
    t = ((w * mu)[:, None] * d1)[1:]  # S^T (W mu D1): rows 1..M
    x13 = (t - t.T) + np.diag((w * q * np.cos(th))[1:])
    z = np.zeros((2 * m, 2 * m))
    z[:m, m:] = 0.5 * x13
    z[m:, :m] = 0.5 * x13.T
    dmk = -(w * mu * kappa)[1:]
    z[np.arange(m), np.arange(m)] += dmk - (w * q * np.sin(th))[1:]
    z[np.arange(m, 2 * m), np.arange(m, 2 * m)] += dmk
    a = ba.T @ ba + c * (bb.T @ bb) + z
    a = 0.5 * (a + a.T)
    mass = np.concatenate([w[1:], w[1:]])
    load = np.concatenate([w[1:], np.zeros(m)])
    return OutOfPlaneOperator(s=g.s, poisson=nu, stiffness=a, mass=mass, ba=ba, bb=bb, z=z, load_p1=load)


def _lowest(op: OutOfPlaneOperator, hint=None) -> tuple[float, np.ndarray]:
    """(lambda_0, x) of the pencil, x W-normalised. With ``hint`` = (lambda, y) of a nearby state
    of the same grid: shifted inverse iteration certified by Cholesky
    (:func:`drod.reference.eigen.shifted_inverse_iteration`, as the planar operator's); otherwise
    (or if that fails) LAPACK's selected-eigenvalue solver."""
    r = 1.0 / np.sqrt(op.mass)
    cmat = r[:, None] * op.stiffness * r[None, :]  # W^-1/2 A W^-1/2
    if hint is not None:
        out = _inverse_iteration(op, cmat, r, hint)
        if out is not None:
            return out
    y = _eigh(cmat, subset_by_index=[0, 0], driver="evx", check_finite=False)[1][:, 0]
    x = r * y
    return op.rayleigh(x), x / math.sqrt(x @ (op.mass * x))


def _inverse_iteration(op, cmat, r, hint):
    lam_h, xh = hint
    if xh.shape[0] != cmat.shape[0]:
        return None

    def quotient(y):  # y = W^1/2 x
        rho = op.rayleigh(r * y)
        return rho, float(np.linalg.norm(cmat @ y - rho * y))

    out = shifted_inverse_iteration(cmat, lam_h, xh / r, quotient, max_iterations=16)
    if out is None:
        return None
    rho, y = out
    x = r * y
    return rho, x / math.sqrt(x @ (op.mass * x))


def _eigenpair(solution, poisson, hint=None):
    op = out_of_plane_operator(solution, poisson=poisson)
    with blas_threads(1):  # 1 thread: fastest at these sizes (bvp.py)
        lam, x = _lowest(op, hint)
    return op, lam, x


def out_of_plane_eigenvalue(solution, *, poisson: float = DEFAULT_POISSON) -> float:
    """Lowest eigenvalue of the out-of-plane operator (OP1)-(OP2) of the planar state
    ``solution`` (a :class:`drod.reference.Solution`), in units of K / L^2 with the metric
    int_0^1 (p1^2 + p3^2) ds (p1 the out-of-plane rotation of the tangent, p3 the twist, both in
    rad). Negative: the planar state is unstable out of its plane."""
    return _eigenpair(solution, poisson)[1]


def out_of_plane_mode(solution, *, poisson: float = DEFAULT_POISSON) -> OutOfPlaneMode:
    """The lowest out-of-plane eigenpair of ``solution`` with its mode shape (see OutOfPlaneMode)."""
    op, lam, x = _eigenpair(solution, poisson)
    return _mode(solution, lam, x)


def _mode(solution, lam, x) -> OutOfPlaneMode:
    g = solution.grid
    m = g.m
    p1 = np.concatenate([[0.0], x[:m]])
    p3 = np.concatenate([[0.0], x[m:]])
    zs = -(g.Q @ p1)
    k = int(np.argmax(np.abs(zs)))
    if zs[k] < 0:
        p1, p3, zs = -p1, -p3, -zs
    return OutOfPlaneMode(eigenvalue=float(lam), s=g.s.copy(), tilt=p1, twist=p3, displacement=zs)


# ---------------------------------------------------------------------------------------------
# onsets along a branch


@dataclasses.dataclass(frozen=True)
class OnsetParams:
    """Location of the out-of-plane onsets along a branch."""

    # Bracket in alpha at which the root search stops: |bracket| <= alpha_tol * max(1, alpha).
    # The issue asks 1e-8 in alpha like a fold; 1e-10 relative leaves two orders of margin while
    # the eigenvalue's own round-off (~1e-10 K/L^2, the Rayleigh quotient's sum of squares) over
    # its slope (>~1e-2 per unit alpha, measured) stays below it.
    alpha_tol: float = 1e-10
    max_iter: int = 200

    def __post_init__(self):
        check_real("alpha_tol", self.alpha_tol, low=0.0, high=1.0)
        check_int("max_iter", self.max_iter)


@dataclasses.dataclass(frozen=True, eq=False)
class Onset:
    """A load along a stable piece of the branch where the out-of-plane eigenvalue changes sign.
    ``kind`` "loss" (stable -> unstable out of plane as the load grows along the piece) or "regain";
    ``alpha`` the located load, ``bracket`` (lo, hi) an alpha interval holding the sign change
    (width <= OnsetParams.alpha_tol * max(1, alpha) when ``located``); ``piece`` the stable piece's
    index; ``solution`` the planar state at ``alpha`` (None if not located); ``mode`` its lowest
    out-of-plane eigenpair (eigenvalue ~0)."""

    alpha: float
    kind: str
    bracket: tuple[float, float]
    piece: int
    located: bool
    solution: object = dataclasses.field(default=None, repr=False)
    mode: OutOfPlaneMode | None = dataclasses.field(default=None, repr=False)

    def to_json(self) -> dict:
        return {"alpha": self.alpha, "kind": self.kind, "bracket": [self.bracket[0], self.bracket[1]],
                "piece": self.piece, "located": self.located,
                "tip_angle": None if self.solution is None else self.solution.tip_angle,
                "clamp_curvature": None if self.solution is None else self.solution.clamp_curvature}


@dataclasses.dataclass(frozen=True, eq=False)
class OutOfPlaneOnsets:
    """The out-of-plane stability of a branch: ``eigenvalue`` (K,) the lowest out-of-plane
    eigenvalue at every branch point (branch order, NaN where it could not be computed),
    ``onsets`` along its stable pieces in branch order, and per stable piece whether it starts
    and ends out-of-plane stable.

    ``status``: "located" (every sign change located; also when there are none), "not_located"
    (a sign change bracketed but the planar refinement inside the bracket failed: the bracket is
    still reported) or "branch_failed" (the branch itself is not a success: nothing computed)."""

    poisson: float
    eigenvalue: np.ndarray = dataclasses.field(repr=False)
    onsets: list
    status: str
    message: str
    # (piece index, alpha_lo, alpha_hi): the loads of each stable piece where it is unstable out of
    # plane (between onsets, or a piece end and an onset), ascending in alpha
    unstable_intervals: list = dataclasses.field(default_factory=list)

    @property
    def success(self) -> bool:
        return self.status == "located"

    def to_json(self) -> dict:
        return {"poisson": self.poisson, "status": self.status, "message": self.message,
                "onsets": [o.to_json() for o in self.onsets],
                "unstable_intervals": [list(iv) for iv in self.unstable_intervals]}


def _bisect(piece, branch, a_lo, f_lo, a_hi, f_hi, poisson, prm):
    """Illinois (regula falsi) on lambda_oop(alpha) along ``piece`` in [a_lo, a_hi], f = lambda
    at the ends with opposite signs. Returns (alpha, bracket, solution, mode) or None."""
    lo, hi, flo, fhi = a_lo, a_hi, f_lo, f_hi
    side = 0
    best = None
    hint = None
    for _ in range(prm.max_iter):
        if abs(hi - lo) <= prm.alpha_tol * max(1.0, abs(lo)):
            break
        a = (lo * fhi - hi * flo) / (fhi - flo)
        if not (min(lo, hi) < a < max(lo, hi)):
            a = 0.5 * (lo + hi)
        sol = piece.solution_at(branch, a)
        if sol is None:
            return None
        op = out_of_plane_operator(sol, poisson=poisson)
        with blas_threads(1):
            lam, x = _lowest(op, hint)
        hint = (lam, x)
        best = (a, sol, lam, x)
        if lam == 0.0:
            lo = hi = a
            break
        if (lam > 0) == (flo > 0):
            lo, flo = a, lam
            if side == -1:
                fhi *= 0.5
            side = -1
        else:
            hi, fhi = a, lam
            if side == 1:
                flo *= 0.5
            side = 1
    if best is None:
        a = 0.5 * (lo + hi)
        sol = piece.solution_at(branch, a)
        if sol is None:
            return None
        op, lam, x = _eigenpair(sol, poisson)
        best = (a, sol, lam, x)
    a, sol, lam, x = best
    return a, (min(lo, hi), max(lo, hi)), sol, _mode(sol, lam, x)


def out_of_plane_onsets(branch, *, poisson: float = DEFAULT_POISSON,
                        params: OnsetParams | None = None) -> OutOfPlaneOnsets:
    """Where along ``branch`` (a :class:`drod.reference.Branch`) a state that is stable in the
    plane loses (or regains) stability out of the plane.

    The lowest out-of-plane eigenvalue is computed at every branch point (``eigenvalue``); along
    each stable piece (Branch.stable_pieces: its branch points plus its bounding folds) a sign
    change between consecutive nodes is located by a bracketed Illinois iteration in alpha, each
    trial state the piece's planar equilibrium at that alpha (StablePiece.solution_at, Newton at
    fixed alpha). Sign changes are seen at the branch's sampling (ds_max of ReferenceParams: >= ~20
    points per fold loop); an unstable excursion narrower than two consecutive points would be
    missed (reported nowhere), as a fold pair would be without the branch's guard (G)."""
    nu = check_poisson(poisson)
    prm = params if params is not None else OnsetParams()
    if not isinstance(prm, OnsetParams):
        raise ValueError(f"params must be an OnsetParams, got {type(prm).__name__}")
    if not branch.success:
        return OutOfPlaneOnsets(nu, np.full(len(branch), np.nan), [], "branch_failed",
                                f"branch not a success ({branch.status}): out-of-plane stability not computed")
    with blas_threads(1):
        return _onsets(branch, nu, prm)


def _onsets(branch, nu, prm) -> OutOfPlaneOnsets:
    lam = np.full(len(branch), np.nan)
    hint = None
    for k in range(len(branch)):
        sol = branch.solution(k)
        op = out_of_plane_operator(sol, poisson=nu)
        with blas_threads(1):
            lam[k], x = _lowest(op, hint)
        hint = (lam[k], x)
    known = {(float(branch.alpha[k]), float(branch.theta_nodes[k][-1])): lam[k] for k in range(len(branch))}
    onsets, failed, intervals = [], 0, []
    for piece in branch.stable_pieces:
        vals = _piece_values(branch, piece, nu, known)
        a = piece.alphas
        first = len(onsets)
        for j in range(a.size - 1):
            f0, f1 = vals[j], vals[j + 1]
            if not (np.isfinite(f0) and np.isfinite(f1)) or (f0 > 0) == (f1 > 0):
                continue
            kind = "loss" if ((f0 > 0) == (a[j + 1] > a[j])) else "regain"
            lo, hi = sorted((float(a[j]), float(a[j + 1])))
            found = _bisect(piece, branch, float(a[j]), f0, float(a[j + 1]), f1, nu, prm)
            if found is None:
                failed += 1
                onsets.append(Onset(alpha=0.5 * (lo + hi), kind=kind, bracket=(lo, hi), piece=piece.index,
                                    located=False))
                continue
            alpha, br, sol, mode = found
            onsets.append(Onset(alpha=alpha, kind=kind, bracket=br, piece=piece.index, located=True,
                                solution=sol, mode=mode))
        intervals += _intervals(piece, vals, onsets[first:])
    if failed:
        status, message = "not_located", (f"{failed} of {len(onsets)} out-of-plane sign changes bracketed but "
                                          f"not located (planar refinement failed inside the bracket)")
    else:
        status = "located"
        message = (f"{len(onsets)} out-of-plane onsets on {len(branch.stable_pieces)} stable pieces "
                   f"(nu = {nu:g})" if onsets else
                   f"every stable planar state sampled is stable out of plane (nu = {nu:g})")
    return OutOfPlaneOnsets(nu, lam, onsets, status, message, intervals)


def _intervals(piece, vals, onsets) -> list:
    """The alpha intervals of ``piece`` where the out-of-plane eigenvalue is negative: start from
    the sign at the piece's low-alpha end and toggle at each onset (alpha is monotone on a piece)."""
    a = piece.alphas
    lo_end = 0 if a[0] <= a[-1] else a.size - 1
    negative = bool(vals[lo_end] < 0)
    cuts = sorted(o.alpha for o in onsets)
    out, start = [], piece.alpha_min
    for c in cuts:
        if negative:
            out.append((piece.index, start, c))
        negative, start = not negative, c
    if negative:
        out.append((piece.index, start, piece.alpha_max))
    return out


def _piece_values(branch, piece, nu, known) -> np.ndarray:
    """Out-of-plane eigenvalue at each node of a stable piece (branch points, whose values are in
    ``known`` by (alpha, tip angle), and bounding folds, computed here)."""
    from drod.reference.bvp import Solution

    out = np.empty(piece.alphas.size)
    hint = None
    for j, (a, th) in enumerate(zip(piece.alphas, piece.thetas)):
        v = known.get((float(a), float(th[-1])))
        if v is not None:
            out[j] = v
            continue
        sol = Solution(branch.n, float(a), th, branch.grid)
        op = out_of_plane_operator(sol, poisson=nu)
        with blas_threads(1):
            out[j], x = _lowest(op, hint)
        hint = (out[j], x)
    return out


# ---------------------------------------------------------------------------------------------
# along a quasi-static path (drod ramp): the followed states' out-of-plane stability


def legs_out_of_plane(branch, records, *, poisson: float = DEFAULT_POISSON, onsets: OutOfPlaneOnsets | None = None) -> list:
    """For each leg of a ramp (a maximal run of ``records`` with the same ``direction``), the first
    load at which the followed state was unstable out of the plane.

    ``records``: objects or dicts with ``alpha``, ``clamp_curvature`` and ``direction`` ("up" /
    "down"), in ramp order (e.g. drod.ramp Records or the rows of equilibria.csv). Each record is
    matched to the stable piece of ``branch`` whose state at its alpha (the piece's interpolant)
    has the nearest clamp curvature, and is out-of-plane unstable if its alpha lies in one of that
    piece's unstable intervals (:func:`out_of_plane_onsets`, passed as ``onsets`` or computed).
    Returns one dict per leg: ``leg``, ``direction``, ``alpha_start`` / ``alpha_end``, ``records``,
    ``unstable_records``, ``first_unstable_alpha`` (the first record's load, None if none),
    ``piece`` (its stable piece), ``onset_alpha`` (the located onset crossed just before it on the
    same piece; None when the leg starts, or lands by a snap, on an already unstable state)."""
    nu = check_poisson(poisson)
    res = onsets if onsets is not None else out_of_plane_onsets(branch, poisson=nu)
    pieces = branch.stable_pieces
    D0 = branch.grid.D[0]
    get = (lambda r, k: r[k]) if records and isinstance(records[0], dict) else (lambda r, k: getattr(r, k))
    legs, cur = [], None
    prev = None  # (piece, unstable) of the previous record in the leg
    for rec in records:
        a, kc, d = float(get(rec, "alpha")), float(get(rec, "clamp_curvature")), str(get(rec, "direction"))
        if cur is None or d != cur["direction"]:
            cur = {"leg": len(legs), "direction": d, "alpha_start": a, "alpha_end": a, "records": 0,
                   "unstable_records": 0, "first_unstable_alpha": None, "piece": None, "onset_alpha": None}
            legs.append(cur)
            prev = None
        cur["alpha_end"] = a
        cur["records"] += 1
        best = None
        for p in pieces:
            if p.alpha_min <= a <= p.alpha_max and p.alphas.size > 1:
                dk = abs(float(D0 @ p.guess(a)) - kc)
                if best is None or dk < best[0]:
                    best = (dk, p.index)
        if best is None:
            prev = None
            continue
        piece = best[1]
        unstable = any(iv[0] == piece and iv[1] <= a <= iv[2] for iv in res.unstable_intervals)
        if unstable:
            cur["unstable_records"] += 1
            if cur["first_unstable_alpha"] is None:
                cur["first_unstable_alpha"], cur["piece"] = a, piece
                if prev is not None and prev[0] == piece and not prev[1]:
                    lo, hi = sorted((prev[2], a))
                    cross = [o.alpha for o in res.onsets if o.piece == piece and lo <= o.alpha <= hi]
                    cur["onset_alpha"] = cross[0] if cross else None
        prev = (piece, unstable, a)
    return legs


# ---------------------------------------------------------------------------------------------
# onset curves in (n, alpha): the fold map's companion (drod folds --out-of-plane)


def eigenvalue_gradient(solution, x, *, poisson: float = DEFAULT_POISSON):
    """Derivatives of an out-of-plane eigenvalue lambda (a simple one, eigenvector ``x`` (2M,),
    W-normalised) with respect to the planar state: (d lambda / d theta (M+1,), d lambda / d alpha,
    d lambda / d n) by Hellmann-Feynman, lambda' = x^T A' x, differentiating (OP1) through
    kappa = D theta, mu = D theta + 2 pi n, sin / cos theta and q = alpha (1 - s)."""
    nu = check_poisson(poisson)
    c = 1.0 / (1.0 + nu)
    g = solution.grid
    th = np.asarray(solution.theta_nodes, dtype=float)
    m = g.m
    kappa = g.D @ th
    mu = kappa + 2.0 * math.pi * float(solution.n)
    oms = 1.0 - g.s
    q = float(solution.alpha) * oms
    p1 = np.concatenate([[0.0], x[:m]])
    p3 = np.concatenate([[0.0], x[m:]])
    d1, d3 = g.D @ p1, g.D @ p3
    w = g.w
    b1, b3 = d1 + kappa * p3, d3 - kappa * p1
    sq = p1 * p1 + p3 * p3
    cross = p3 * d1 - p1 * d3
    g_mu = w * (-cross - kappa * sq)  # dQ / d mu_i
    g_kappa = w * (2.0 * b1 * p3 - 2.0 * c * b3 * p1 - mu * sq) + g_mu  # dQ / d kappa_i (mu follows)
    g_theta = g.D.T @ g_kappa + w * q * (-np.sin(th) * p1 * p3 - np.cos(th) * p1 * p1)
    g_alpha = float(w @ (oms * (np.cos(th) * p1 * p3 - np.sin(th) * p1 * p1)))
    g_n = 2.0 * math.pi * float(np.sum(g_mu))
    return g_theta, g_alpha, g_n


class OnsetSystem:
    """The onset system G(theta, a; n) = [F(theta, alpha; n); lambda_oop(theta, alpha; n)] = 0 in
    the continuation protocol of drod.reference.continuation (u = (theta (M+1,), a), alpha =
    a * alpha_unit, p = n), as foldmap.FoldSystem for folds: its solutions are the planar states
    whose lowest out-of-plane eigenvalue is zero, a curve in (n, alpha)."""

    def __init__(self, grid, *, alpha_ref: float, poisson: float = DEFAULT_POISSON):
        from drod.reference.bvp import RodBVP, Solution

        self._RodBVP, self._Solution = RodBVP, Solution
        self.grid = grid
        self.poisson = check_poisson(poisson)
        self.size = grid.m + 2
        self.alpha_unit = float(alpha_ref) / math.sqrt(self.size)
        self._key, self._cache, self._hint = None, None, None

    def pack(self, theta, alpha) -> np.ndarray:
        return np.concatenate([theta, [alpha / self.alpha_unit]])

    def unpack(self, u):
        return u[:-1], float(u[-1]) * self.alpha_unit

    def _eig(self, u, n):
        key = (u.tobytes(), float(n))
        if self._key != key:
            th, alpha = self.unpack(u)
            sol = self._Solution(float(n), alpha, th, self.grid)
            op = _assemble(sol, self.poisson)
            lam, x = _lowest(op, self._hint)
            self._hint = (lam, x)
            self._key, self._cache = key, (sol, lam, x)
        return self._cache

    def residual(self, u, n):
        th, alpha = self.unpack(u)
        _, lam, _ = self._eig(u, n)
        return np.concatenate([self._RodBVP(n, self.grid).residual(th, alpha), [lam]])

    def jacobian(self, u, n):
        th, alpha = self.unpack(u)
        rod = self._RodBVP(n, self.grid)
        sol, _, x = self._eig(u, n)
        gt, ga, _ = eigenvalue_gradient(sol, x, poisson=self.poisson)
        m1 = th.size
        A = np.empty((m1 + 1, m1 + 1))
        A[:m1, :m1] = rod.jacobian(th, alpha)
        A[:m1, m1] = rod.jacobian_p(th, alpha) * self.alpha_unit
        A[m1, :m1] = gt
        A[m1, m1] = ga * self.alpha_unit
        return A

    def jacobian_p(self, u, n):
        th, alpha = self.unpack(u)
        sol, _, x = self._eig(u, n)
        _, _, gn = eigenvalue_gradient(sol, x, poisson=self.poisson)
        return np.concatenate([self._RodBVP(n, self.grid).jacobian_n(th, alpha), [gn]])

    def residual_floor(self, u, n) -> float:
        """The rod rows' round-off (RodBVP.residual_floor); the eigenvalue row's (~1e-10) is below."""
        th, alpha = self.unpack(u)
        return self._RodBVP(n, self.grid).residual_floor(th, alpha)


@dataclasses.dataclass(frozen=True, eq=False)
class OnsetCurve:
    """A curve of out-of-plane onsets in (n, alpha), in curve order: ``n``, ``alpha``, ``tip_angle``
    (K,), ``in_plane_stable`` (K,) bool (only there is it an onset of a planar-stable state: the
    curve may run on through in-plane unstable states), ``turns`` the indices where n turns
    (the curve's folds in n), ``status`` "ok" or why it stopped, ``seed`` (n0, alpha0)."""

    n: np.ndarray
    alpha: np.ndarray
    tip_angle: np.ndarray
    in_plane_stable: np.ndarray
    turns: list
    status: str
    seed: tuple
    poisson: float

    def to_json(self) -> dict:
        return {"poisson": self.poisson, "status": self.status, "seed": list(self.seed),
                "turns": [int(k) for k in self.turns],
                "points": [[float(a), float(b), float(t), bool(s)] for a, b, t, s in
                           zip(self.n, self.alpha, self.tip_angle, self.in_plane_stable)],
                "point_keys": ["n", "alpha", "tip_angle", "in_plane_stable"]}


def trace_onset_curve(grid, theta0, alpha0, n0, *, poisson: float = DEFAULT_POISSON, alpha_ref: float,
                      n_lo: float, n_hi: float, alpha_lo: float = 1.0, alpha_cap: float,
                      ds: float = 0.02, ds_max: float = 0.25, ds_min: float = 1e-9, n_scale: float = 0.28,
                      newton_tol: float = 1e-8, chunk_steps: int = 25, max_steps: int = 2000) -> OnsetCurve:
    """Follow the onset through (theta0 on ``grid``, alpha0, n0) in both directions of n by
    pseudo-arclength continuation of :class:`OnsetSystem` (drod.reference.continuation, the fold
    map's engine and step controls: ds, ds_max in its W-norm with n weighted by n_scale, as
    FoldMapParams), until n leaves [n_lo, n_hi] or alpha leaves [alpha_lo, alpha_cap]."""
    from drod.reference.continuation import ContinuationParams, continue_branch, newton_fixed_p

    system = OnsetSystem(grid, alpha_ref=alpha_ref, poisson=poisson)
    with blas_threads(1):
        u0 = newton_fixed_p(system, system.pack(np.asarray(theta0, float), float(alpha0)), n0, tol=1e-10,
                            max_iter=30)
        if u0 is None:
            return OnsetCurve(np.array([n0]), np.array([alpha0]), np.array([theta0[-1]]), np.array([True]), [],
                              "seed_failed", (float(n0), float(alpha0)), system.poisson)
        halves, statuses = [], []
        for sign in (1.0, -1.0):
            pts, turns, status = [(u0, float(n0))], [], "ok"
            u, n, step, sgn = u0, float(n0), ds, sign
            steps = 0
            while steps < max_steps:
                prm = ContinuationParams(ds=sgn * step, ds_min=ds_min, ds_max=ds_max, p_min=n_lo, p_max=n_hi,
                                         max_steps=chunk_steps, u_weight=1.0, p_scale=n_scale,
                                         newton_tol=newton_tol, newton_max_iter=10, newton_easy_iter=4,
                                         fold_tol=1e-10)
                res = continue_branch(system, u, n, params=prm)
                if len(res.points) < 2:
                    status = f"{res.status}: {res.message}"
                    break
                folds = {f.index for f in res.folds}
                out_of_range = False
                for k in range(1, len(res.points)):
                    if k - 1 in folds:
                        turns.append(len(pts))
                    a = system.unpack(res.points[k].u)[1]
                    pts.append((res.points[k].u, float(res.points[k].p)))
                    if not alpha_lo <= a <= alpha_cap:
                        out_of_range = True
                        break
                steps += len(res.points) - 1
                last = res.points[-1]
                u, n = last.u, last.p
                if out_of_range or res.status == "left_domain":
                    break
                if res.status != "max_steps":
                    status = f"{res.status}: {res.message}"
                    break
                sgn = 1.0 if last.t_p > 0 else -1.0
                step = ds_max / 2
            halves.append((pts, turns))
            statuses.append(status)
        (fw, tf), (bw, tb) = halves
        pts = bw[::-1][:-1] + fw
        turns = sorted([len(bw) - 1 - k for k in tb] + [len(bw) - 1 + k for k in tf])
        K = len(pts)
        n_arr, a_arr, tip, st = np.empty(K), np.empty(K), np.empty(K), np.empty(K, bool)
        oms = 1.0 - grid.s
        for k, (uk, nk) in enumerate(pts):
            th, a = system.unpack(uk)
            n_arr[k], a_arr[k], tip[k] = nk, a, th[-1]
            st[k] = grid.lowest_eigenvalue(a * oms * np.sin(th)) > 0  # bvp.py (4)
    status = "ok" if all(s == "ok" for s in statuses) else "; ".join(statuses)
    return OnsetCurve(n_arr, a_arr, tip, st, turns, status, (float(n0), float(alpha0)), system.poisson)


@dataclasses.dataclass(frozen=True, eq=False)
class OnsetMap:
    """The out-of-plane onset curves over windings [n_min, n_max] (drod folds --out-of-plane):
    ``curves`` (OnsetCurve), ``alpha_cap`` the load above which they are not followed, ``seeds``
    the n0 tried; ``status`` "ok" / "no_onset" (no onset found at any seed) / a curve's failure."""

    n_min: float
    n_max: float
    poisson: float
    alpha_cap: float
    n_nodes: int
    curves: list
    seeds: list
    status: str
    message: str

    @property
    def success(self) -> bool:
        return self.status in ("ok", "no_onset")

    def to_json(self) -> dict:
        return {"n_min": self.n_min, "n_max": self.n_max, "poisson": self.poisson, "alpha_cap": self.alpha_cap,
                "n_nodes": self.n_nodes, "seeds": self.seeds, "status": self.status, "message": self.message,
                "curves": [c.to_json() for c in self.curves]}


# Onset-map numerics. The first piece loses out-of-plane stability at 17-35 n (nu in [0, 0.5],
# n = 1.2 .. 8: results/out_of_plane/map.json), so a seed branch to 50 n + 20 holds that onset;
# the curve is followed up to alpha_cap = ONSET_ALPHA_FACTOR * n_max, past every first-piece onset
# of the window (the regain on the last piece, ~34-59 n^3, lies far above and is not followed: a
# grid resolving it costs ~(n^3)^(1/3) more nodes, see auto_nodes).
ONSET_SEED_FACTOR = 50.0
ONSET_ALPHA_FACTOR = 60.0


def compute_onset_map(n_min: float, n_max: float, *, poisson: float = DEFAULT_POISSON) -> OnsetMap:
    """The curve in (n, alpha) where the first stable piece (the state connected to the rest shape)
    loses out-of-plane stability, followed over [n_min, n_max] by :func:`trace_onset_curve` from
    the first seed n0 (2, then the integers of the window, then its ends) whose branch has an
    onset on its first piece. The curve turns where the window of instability is born (n ~ 1.1-1.4)
    and returns as the upper edge of that window (the regain on the same piece) until alpha_cap."""
    from drod.reference.bvp import ChebyshevGrid, auto_nodes, compute_branch

    nu = check_poisson(poisson)
    n_min, n_max = float(n_min), float(n_max)
    cap = ONSET_ALPHA_FACTOR * n_max
    m = auto_nodes(n_max, cap)
    grid = ChebyshevGrid.get(m)
    cands = [2.0] + [float(k) for k in range(math.ceil(n_min), math.floor(n_max) + 1)] + [n_min, n_max]
    seeds, seen = [], set()
    for n0 in cands:
        if not n_min <= n0 <= n_max or n0 in seen:
            continue
        seen.add(n0)
        seeds.append(n0)
        br = compute_branch(n0, alpha_max=ONSET_SEED_FACTOR * n0 + 20.0)
        if not br.success:
            continue
        res = out_of_plane_onsets(br, poisson=nu)
        first = [o for o in res.onsets if o.piece == 0 and o.kind == "loss" and o.located]
        if not first:
            continue
        o = first[0]
        curve = trace_onset_curve(grid, o.solution.theta(grid.s), o.alpha, n0, poisson=nu,
                                  alpha_ref=cap / (2 * math.pi * n_max), n_lo=n_min, n_hi=n_max, alpha_cap=cap)
        status = "ok" if curve.status == "ok" else "curve_failed"
        msg = (f"onset curve from n = {n0:g}, alpha = {o.alpha:.8g}: {len(curve.n)} points, n in "
               f"[{curve.n.min():.4g}, {curve.n.max():.4g}] ({curve.status})")
        return OnsetMap(n_min, n_max, nu, cap, m, [curve], seeds, status, msg)
    return OnsetMap(n_min, n_max, nu, cap, m, [], seeds, "no_onset",
                    f"no out-of-plane onset on the first piece below alpha = {ONSET_SEED_FACTOR:g} n + 20 at any "
                    f"seed n = {', '.join(f'{s:g}' for s in seeds)}")
