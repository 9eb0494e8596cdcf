"""The filament's true shape, solved independently of drod (seed report, section III).

The seed's six-variable BVP in units of L (prime = d/ds, s in [0, 1], e1 up, e3 right)::

    x' = cos th,  y' = sin th,  th' = u2,
    n1' = -n3 u2 + alpha cos th,  n3' = n1 u2 + alpha sin th,  u2' = -n1,
    x(0) = y(0) = th(0) = 0,  n1(1) = n3(1) = 0,  u2(1) = -2 pi n,

solved with ``scipy.integrate.solve_bvp``. The branch is followed from the rest shape (alpha = 0:
th = -2 pi n s, eq. 77-79) by natural continuation in the tip angle th(1), alpha being solved
for: th(1) moves monotonically along the branch through its folds in alpha.

Stability: the second variation of E = int 1/2 (th' + 2 pi n)^2 + alpha (1 - s) sin th ds is
int dth'^2 - alpha (1 - s) sin th dth^2 ds, i.e. the operator -d2/ds2 - alpha (1 - s) sin th with
dth(0) = 0 (clamp) and dth'(1) = 0 (free end); its lowest eigenvalue is computed with linear
finite elements (lumped mass) on a uniform grid. Stable pieces are numbered in branch order
(0 = connected to the rest shape), as drod numbers them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.integrate import solve_bvp
from scipy.linalg import eigh_tridiagonal

TWO_PI = 2.0 * np.pi


@dataclass(frozen=True)
class ShapeParams:
    """Numerical settings of the shape solver (each chosen as commented)."""

    # solve_bvp's relative residual tolerance along the branch: 1e-6 keeps each step < 1 s; the
    # states handed to the renderer are re-solved at ``tol_final``.
    tol_branch: float = 1e-6
    # final solves: 1e-8 puts the centreline within ~1e-7 L of the exact one (checked in
    # tests/test_photoreal.py against the Hamiltonian and against drod.reference to 1e-6 L)
    tol_final: float = 1e-8
    # when the tol_final polish exceeds max_nodes (large alpha), keep the tol_branch state
    # (its centreline error is ~1e-6 L, below a tenth of a pixel at <= 6000 px per L)
    require_final: bool = False
    # the polish gives up past this many nodes: a solve_bvp iteration on 1e5 nodes takes
    # minutes on a loaded machine (n = 4, alpha = 459), 3e4 is ~10x what alpha <= 300 needs
    polish_max_nodes: int = 30000
    # steps in the scaled plane (alpha / alpha_scale, th(1)): alpha_scale = 40 because th(1)
    # moves by ~1 rad while alpha moves by ~40 on the branch's monotone stretches (n = 2, 3).
    # h_max = 0.5 (alpha steps <= 20, tip steps <= 0.5 rad) keeps solve_bvp's start close;
    # the free coordinate may move by at most max_jump = 4 steps (the largest seen on the
    # branch was ~2, a jump off it moves by ~2 pi); floor 1e-4
    alpha_scale: float = 40.0
    h_first: float = 0.05
    h_max: float = 0.5
    h_min: float = 1e-4
    max_jump: float = 4.0
    # solve_bvp's mesh only grows; past mesh_cap nodes the next step restarts on a uniform one
    mesh_cap: int = 1500
    max_steps: int = 3000
    max_nodes: int = 100000
    # stability grid: 4000 linear elements put the lowest eigenvalue's discretisation error
    # (O(h^2) relative) near 1e-6 of its scale, far below the margins away from folds
    eig_elements: int = 4000
    # initial mesh for the continuation (solve_bvp refines it where needed)
    mesh_nodes: int = 201


def rest_state(n: float, s: np.ndarray) -> np.ndarray:
    """The closed-form rest shape (seed eq. 73-79), shape (6, len(s)): x, y, th, n1, n3, u2."""
    k = TWO_PI * n
    s = np.asarray(s, dtype=float)
    return np.array([
        np.sin(k * s) / k,
        (np.cos(k * s) - 1.0) / k,
        -k * s,
        np.zeros_like(s),
        np.zeros_like(s),
        np.full_like(s, -k),
    ])


def _rhs(s, z, p):
    alpha = p[0]
    _, _, th, n1, n3, u = z
    c, sn = np.cos(th), np.sin(th)
    return np.vstack([c, sn, u, -n3 * u + alpha * c, n1 * u + alpha * sn, -n1])


def _rhs_jac(s, z, p):
    alpha = p[0]
    _, _, th, n1, n3, u = z
    c, sn = np.cos(th), np.sin(th)
    m = z.shape[1]
    J = np.zeros((6, 6, m))
    J[0, 2] = -sn
    J[1, 2] = c
    J[2, 5] = 1.0
    J[3, 2] = -alpha * sn
    J[3, 4] = -u
    J[3, 5] = -n3
    J[4, 2] = alpha * c
    J[4, 3] = u
    J[4, 5] = n1
    J[5, 3] = -1.0
    Jp = np.zeros((6, 1, m))
    Jp[3, 0] = c
    Jp[4, 0] = sn
    return J, Jp


def _bc_common(za, zb, n):
    return [za[0], za[1], za[2], zb[3], zb[4], zb[5] + TWO_PI * n]


def min_eigenvalue(alpha: float, theta_of_s, *, elements: int = 4000) -> float:
    """Lowest eigenvalue of -d2/ds2 - alpha (1 - s) sin th(s), dth(0) = 0, dth'(1) = 0.

    Linear finite elements on a uniform grid of ``elements`` cells with a lumped mass matrix
    (weight h, h/2 at the free end), symmetrised as M^-1/2 K M^-1/2 - V: a symmetric
    tridiagonal problem solved by LAPACK's stebz/stein (scipy ``eigh_tridiagonal``).
    """
    h = 1.0 / elements
    s = np.arange(1, elements + 1) * h
    th = theta_of_s(s)
    w = np.full(elements, h)
    w[-1] = h / 2.0
    diag_k = np.full(elements, 2.0 / h)
    diag_k[-1] = 1.0 / h
    off_k = np.full(elements - 1, -1.0 / h)
    sq = np.sqrt(w)
    d = diag_k / w - alpha * (1.0 - s) * np.sin(th)
    e = off_k / (sq[:-1] * sq[1:])
    return float(eigh_tridiagonal(d, e, select="i", select_range=(0, 0), eigvals_only=True)[0])


@dataclass
class State:
    """One equilibrium: load ``alpha``, windings ``n`` and scipy's solution object (``sol(s)``
    gives the six variables, shape (6, len(s))). Lengths in units of L."""

    n: float
    alpha: float
    sol: object
    min_eig: float = float("nan")

    @property
    def kappa0(self) -> float:
        return float(self.sol.sol(0.0)[5])

    def centreline(self, s: np.ndarray) -> np.ndarray:
        """(len(s), 2) positions x (right), y (up) in units of L."""
        z = self.sol.sol(np.asarray(s, dtype=float))
        return np.stack([z[0], z[1]], axis=1)

    def theta(self, s):
        return self.sol.sol(np.asarray(s, dtype=float))[2]

    def hamiltonian(self, s):
        """H = n3 + u2^2 / 2 - alpha y (seed eq. 80), constant along s at an equilibrium."""
        z = self.sol.sol(np.asarray(s, dtype=float))
        return z[4] + 0.5 * z[5] ** 2 - self.alpha * z[1]


@dataclass
class ShapeBranch:
    """The branch from the rest shape: states in branch order, their stability, the stable
    pieces (lists of indices into ``states``) and the fold loads."""

    n: float
    states: list = field(default_factory=list)
    status: str = "unfinished"
    pieces: list = field(default_factory=list)
    folds: list = field(default_factory=list)

    def piece_range(self, k: int) -> tuple[float, float]:
        a = [self.states[i].alpha for i in self.pieces[k]]
        return min(a), max(a)

    def pieces_at(self, alpha: float) -> list[int]:
        """Indices of the stable pieces whose alpha range holds ``alpha``."""
        out = []
        for k in range(len(self.pieces)):
            lo, hi = self.piece_range(k)
            if lo <= alpha <= hi:
                out.append(k)
        return out


def _solve_fixed(n, alpha, guess_mesh, guess_z, *, tol, max_nodes):
    def bc(za, zb):
        return np.array(_bc_common(za, zb, n))

    def fun(s, z):
        return _rhs(s, z, (alpha,))

    def jac(s, z):
        return _rhs_jac(s, z, (alpha,))[0]

    return solve_bvp(fun, bc, guess_mesh, guess_z, fun_jac=jac, tol=tol, max_nodes=max_nodes,
                     bc_tol=tol)


def compute_branch(n: float, alpha_max: float, *, params: ShapeParams | None = None) -> ShapeBranch:
    """Follow the branch from the rest shape (alpha = 0) until alpha > ``alpha_max``.

    Natural continuation with parameter switching between alpha and the tip angle c = th(1):
    each step fixes whichever of alpha / ``alpha_scale`` and c moved more over the last step
    (a c-step makes alpha an unknown of solve_bvp, with the extra boundary condition th(1) =
    c), so the folds in alpha are passed in c. A step is accepted when solve_bvp converges and
    the free coordinate moved by less than ``max_jump`` times the step (a bigger move means the
    corrector left the branch); the step grows x1.5 after a quick convergence and halves on
    failure down to ``h_min``.
    """
    p = params or ShapeParams()
    br = ShapeBranch(n=float(n))
    mesh = np.linspace(0.0, 1.0, p.mesh_nodes)
    z = rest_state(n, mesh)
    rest = _solve_fixed(n, 0.0, mesh, z, tol=p.tol_branch, max_nodes=p.max_nodes)
    if not rest.success:
        br.status = "start_failed"
        return br
    states = [State(n, 0.0, rest)]
    tip = [-TWO_PI * n]
    h = p.h_first
    d_prev = np.array([1.0, 0.0])  # (d alpha / alpha_scale, d c): start along alpha
    br.status = "max_steps"
    for _ in range(p.max_steps):
        last = states[-1]
        mesh, z = last.sol.x, last.sol.y
        if mesh.size > p.mesh_cap:
            # solve_bvp only refines: start from a fresh mesh
            mesh = np.linspace(0.0, 1.0, p.mesh_cap // 2)
            z = last.sol.sol(mesh)
        by_alpha = abs(d_prev[0]) >= abs(d_prev[1])
        sgn = np.sign(d_prev[0] if by_alpha else d_prev[1])
        while True:
            if by_alpha:
                a2 = last.alpha + sgn * h * p.alpha_scale
                res = _solve_fixed(n, a2, mesh, z, tol=p.tol_branch, max_nodes=p.max_nodes)
                if res.success:
                    c2 = float(res.sol(1.0)[2])
                    moved = abs(c2 - tip[-1])
            else:
                c2 = tip[-1] + sgn * h

                def bc(za, zb, pp, c2=c2):
                    return np.array(_bc_common(za, zb, n) + [zb[2] - c2])

                res = solve_bvp(_rhs, bc, mesh, z, p=[last.alpha], fun_jac=_rhs_jac,
                                tol=p.tol_branch, bc_tol=p.tol_branch, max_nodes=p.max_nodes)
                if res.success:
                    a2 = float(res.p[0])
                    moved = abs(a2 - last.alpha) / p.alpha_scale
            if res.success and moved < p.max_jump * h:
                break
            h *= 0.5
            if h < p.h_min:
                br.status = "step_too_small"
                br.states = states
                _classify(br, p)
                return br
        states.append(State(n, float(a2), res))
        d_prev = np.array([(a2 - last.alpha) / p.alpha_scale, c2 - tip[-1]])
        tip.append(c2)
        if res.niter <= 3:
            h = min(h * 1.5, p.h_max)
        if a2 > alpha_max:
            br.status = "left_domain"
            break
        if a2 < 0.0:
            br.status = "returned_below_zero"
            break
    br.states = states
    _classify(br, p)
    return br


def _classify(br: ShapeBranch, p: ShapeParams) -> None:
    for st in br.states:
        st.min_eig = min_eigenvalue(st.alpha, st.theta, elements=p.eig_elements)
    stable = [st.min_eig > 0.0 for st in br.states]
    pieces, cur = [], []
    for i, ok in enumerate(stable):
        if ok:
            cur.append(i)
        elif cur:
            pieces.append(cur)
            cur = []
    if cur:
        pieces.append(cur)
    br.pieces = pieces
    a = np.array([st.alpha for st in br.states])
    da = np.diff(a)
    br.folds = [float(a[i + 1]) for i in range(len(da) - 1) if da[i] * da[i + 1] < 0]


def solve_state(branch: ShapeBranch, piece: int, alpha: float, *,
                params: ShapeParams | None = None) -> State:
    """The equilibrium of stable piece ``piece`` at ``alpha``, re-solved at ``tol_final``.

    Raises ValueError when the piece does not hold ``alpha`` or the solve fails / lands on an
    unstable state.
    """
    p = params or ShapeParams()
    idx = branch.pieces[piece]
    lo, hi = branch.piece_range(piece)
    if not lo <= alpha <= hi:
        raise ValueError(f"piece {piece} spans alpha {lo:.3f}..{hi:.3f}, not {alpha}")
    # the bracketing pair of consecutive branch states inside the piece
    best = None
    for i, j in zip(idx[:-1], idx[1:]):
        ai, aj = branch.states[i].alpha, branch.states[j].alpha
        if min(ai, aj) <= alpha <= max(ai, aj):
            best = (i, j)
            break
    if best is None:
        best = (idx[0], idx[0])
    si, sj = branch.states[best[0]], branch.states[best[1]]
    w = 0.0 if sj.alpha == si.alpha else (alpha - si.alpha) / (sj.alpha - si.alpha)
    mesh = np.union1d(si.sol.x, sj.sol.x)
    # the union of two refined meshes holds near-coincident nodes (spacings ~1e-15 where both
    # refined the same spot): solve_bvp divides by the spacing (0/0 warnings) and keeps refining
    # for minutes near a fold (n = 3, alpha = 291); nodes closer than 1e-9 L are merged
    mesh = mesh[np.concatenate(([True], np.diff(mesh) > 1e-9))]
    mesh[-1] = 1.0
    guess = (1 - w) * si.sol.sol(mesh) + w * sj.sol.sol(mesh)
    res = _solve_fixed(branch.n, alpha, mesh, guess, tol=p.tol_branch, max_nodes=p.max_nodes)
    if res.success:
        # polish from the converged state: solve_bvp reaches tol_final from there with far
        # fewer nodes than from the interpolated guess
        res2 = _solve_fixed(branch.n, alpha, res.x, res.y, tol=p.tol_final,
                            max_nodes=p.polish_max_nodes)
        if res2.success:
            res = res2
        elif p.require_final:
            res = res2
    if not res.success:
        raise ValueError(f"solve_bvp failed at n={branch.n}, alpha={alpha}: {res.message}")
    st = State(branch.n, float(alpha), res)
    st.min_eig = min_eigenvalue(alpha, st.theta, elements=p.eig_elements)
    if not st.min_eig > 0.0:
        raise ValueError(f"n={branch.n}, alpha={alpha}, piece {piece}: landed on an unstable state")
    # the guess came from the piece; landing on another piece would show as a large jump
    s = np.linspace(0, 1, 401)
    jump = np.max(np.abs(st.centreline(s) - ((1 - w) * si.centreline(s) + w * sj.centreline(s))))
    if jump > 0.05:
        raise ValueError(f"n={branch.n}, alpha={alpha}, piece {piece}: left the piece (jump {jump:.3f} L)")
    return st
