"""The fit's least-squares problem: the model curve at one alpha, the solutions of one stable
piece, the residuals (R) of :mod:`drod.fit.fit` with their Jacobian, and one checked call of
scipy's ``least_squares``. Shared by the fit (:mod:`drod.fit.fit`) and its uncertainty
(:mod:`drod.fit.uncertainty`); internal to :mod:`drod.fit` (not exported from it).

Caching, and what each cache depends on:
- :class:`PieceModels` caches model curves by alpha. A curve depends on (branch, piece, alpha,
  sampler, samples), and everything but alpha is fixed when the object is made.
- :class:`PlacementProblem` caches its last evaluation by the parameter vector x. Everything
  else an evaluation reads (the points, the mirror, the fixed alpha, the fixed scale, the piece's
  models) is fixed when the problem is made: a problem at another alpha is another object
  (:meth:`PlacementProblem.at_alpha`), so the cache cannot go stale and needs no resets.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["ModelCurve", "PieceModels", "PlacementProblem", "ModelFailure", "SolveFailure", "solve",
           "bounds", "sampler", "coarse_alphas", "mad_sigma"]


class ModelFailure(Exception):
    """No stable equilibrium of the piece could be computed at ``alpha``."""

    def __init__(self, alpha):
        super().__init__(f"no stable equilibrium found at alpha = {alpha:g}")
        self.alpha = alpha


class SolveFailure(Exception):
    """``least_squares`` ended without converging (``status`` its status: 0 = max_nfev reached,
    -1 = improper input)."""

    def __init__(self, status: int, message: str):
        super().__init__(f"least_squares did not converge (status {status}: {message})")
        self.status = status


class ModelCurve:
    """The model at one alpha on one piece: polyline ``m`` (S, 2) in L, its d/dalpha ``dm``
    (S, 2), a k-d tree; ``sol`` the reference Solution, ``dtheta`` (M+1,) d theta / d alpha.
    The polyline's segments (edge vectors, squared lengths, unit normals, d/dalpha of the edges)
    are computed once here, not at every projection."""

    def __init__(self, sol, dtheta, sampler_matrix, samples):
        from scipy.spatial import cKDTree

        g = sol.grid
        th = sol.theta_nodes
        xs, ys = g.Q @ np.cos(th), g.Q @ np.sin(th)
        dxs, dys = g.Q @ (-np.sin(th) * dtheta), g.Q @ (np.cos(th) * dtheta)
        vals = sampler_matrix @ np.stack([xs, ys, dxs, dys], axis=1)
        self.sol = sol
        self.alpha = sol.alpha
        self.dtheta = dtheta
        self.m = np.ascontiguousarray(vals[:, :2])
        self.dm = np.ascontiguousarray(vals[:, 2:])
        self.s = np.linspace(0.0, 1.0, samples)
        self.tree = cKDTree(self.m)
        e = self.m[1:] - self.m[:-1]
        self._e = e
        self._ee = np.maximum(e[:, 0] ** 2 + e[:, 1] ** 2, 1e-300)
        en = e / np.sqrt(self._ee)[:, None]
        self._u = np.stack([-en[:, 1], en[:, 0]], axis=1)
        self._de = self.dm[1:] - self.dm[:-1]

    def project(self, q):
        """Feet of q (N, 2) on the polyline: (foot (N,2), d foot/d alpha (N,2), unit u (N,2),
        foot arclength s (N,)). The foot lies on one of the two segments at the nearest vertex
        (the k-d tree's answer); of the two, the nearer (the first on a tie)."""
        m = self.m
        S = m.shape[0]
        _, j = self.tree.query(q)
        cands = []
        for a in (np.maximum(j - 1, 0), np.minimum(j, S - 2)):
            e = self._e[a]
            w = q - m[a]
            t = np.clip((w[:, 0] * e[:, 0] + w[:, 1] * e[:, 1]) / self._ee[a], 0.0, 1.0)
            g = w - t[:, None] * e
            cands.append((a, t, g[:, 0] ** 2 + g[:, 1] ** 2))
        (a0, t0, d0), (a1, t1, d1) = cands
        sel = d1 < d0
        a = np.where(sel, a1, a0)
        t = np.where(sel, t1, t0)
        f = m[a] + t[:, None] * self._e[a]
        df = self.dm[a] + t[:, None] * self._de[a]
        u = self._u[a]
        cap = ((a == 0) & (t <= 0.0)) | ((a == S - 2) & (t >= 1.0))
        if np.any(cap):
            w = q[cap] - f[cap]
            nw = np.sqrt(np.maximum(np.einsum("ij,ij->i", w, w), 1e-300))
            u[cap] = w / nw[:, None]
        s = self.s[a] + t * (self.s[1] - self.s[0])
        return f, df, u, s


class PieceModels:
    """Solutions on one stable piece, cached by alpha. A new alpha starts Newton from the nearest
    cached one moved along its tangent (a few ms) when that is near, else from the cubic Hermite
    interpolant of the two branch points that bracket it, built from their stored branch
    tangents (``Branch.tangent``: d theta / d alpha = t_u / t_p; error O(h^4) in the branch
    step h against O(h^2) for the piece's linear interpolation, so Newton needs fewer steps),
    falling back to the piece's own refinement (StablePiece.solution_at). A Newton started
    near a fold can converge to the unstable state that shares the piece's range; its result is
    kept only if it is stable (``Solution.stable``, the lowest eigenvalue of the reference's
    stability operator > 0, the test ``solution_at`` applies), else the next start is tried.

    The cache depends on (branch, piece, sampler, samples), all fixed when the object is made,
    and on alpha, its key."""

    def __init__(self, branch, piece, params, sampler_matrix):
        self.branch, self.piece, self.params, self.sampler = branch, piece, params, sampler_matrix
        self.problem = branch.problem()
        self.cache: dict[float, ModelCurve] = {}
        # warm starts rejected because Newton landed on an unstable state (a diagnostic)
        self.unstable_warm_starts = 0
        # ... and because it landed on another stable piece's state at the same alpha
        self.other_piece_starts = 0
        lo, hi = piece.alpha_min, piece.alpha_max
        # stay off the bounding folds, where d theta / d alpha is infinite
        pad = 1e-6 * max(hi - lo, 1.0)
        self.lo = lo + (pad if piece.lower_fold is not None else 0.0)
        self.hi = hi - (pad if piece.upper_fold is not None else 0.0)
        self._seeds = _piece_seeds(branch, piece)

    def _tangent(self, th, alpha):
        return self.problem.alpha_tangent(th, alpha)

    def warm_start(self, alpha: float, near: ModelCurve):
        """Newton at ``alpha`` from ``near`` moved along its tangent: the Solution (stable or
        not: the caller checks), or None if Newton did not converge."""
        return self._newton(alpha, near.sol.theta_nodes + near.dtheta * (alpha - near.alpha))

    def _newton(self, alpha, guess):
        from drod.reference import Solution
        from drod.reference.continuation import newton_fixed_p

        th = newton_fixed_p(self.problem, guess, alpha, tol=1e-9, max_iter=20)  # tol: the reference's own
        return None if th is None else Solution(self.branch.n, alpha, th, self.branch.grid)

    def _hermite(self, alpha):
        """Cubic Hermite guess (M+1,) at alpha from the two bracketing branch points with their
        stored tangents, or None (no such pair: alpha beyond the interior points, a piece
        without stored tangents)."""
        sd = self._seeds
        if sd is None:
            return None
        a, th, dth = sd
        k = int(np.searchsorted(a, alpha))
        if k <= 0 or k >= a.size:
            return None
        a0, a1 = a[k - 1], a[k]
        h = a1 - a0
        if not h > 0:
            return None
        t = (alpha - a0) / h
        h00, h10, h01, h11 = (2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t, -2 * t**3 + 3 * t**2, t**3 - t**2)
        return h00 * th[k - 1] + h10 * h * dth[k - 1] + h01 * th[k] + h11 * h * dth[k]

    def get(self, alpha: float) -> "ModelCurve | None":
        alpha = float(min(max(alpha, self.lo), self.hi))
        hit = self.cache.get(alpha)
        if hit is not None:
            return hit
        sol = None
        guess = self._hermite(alpha)
        ref = self._reference(alpha, guess)
        if self.cache:
            a0 = min(self.cache, key=lambda a: abs(a - alpha))
            # a warm start is trusted within 2 % of the piece's range (the branch's own points
            # are further apart); beyond that the branch points' interpolant is the safer guess
            if abs(a0 - alpha) <= 0.02 * max(self.hi - self.lo, 1e-9):
                sol = self._checked(self.warm_start(alpha, self.cache[a0]), ref)
        if sol is None and guess is not None:
            sol = self._checked(self._newton(alpha, guess), ref)
        if sol is None:
            sol = self._checked(self.piece.solution_at(self.branch, alpha), ref)
            if sol is None:
                return None
        return self.add(sol)

    def _checked(self, sol, ref):
        """``sol`` if it is a stable state of this piece, else None. Where two stable pieces
        share a range of alpha (a bistable window: n = 4 at alpha = 459, pieces 0 and 1), a
        Newton started on one can converge to the other's state, stable too: it must lie within
        ``ref``'s tolerance of this piece's own interpolant (hard36 of the hard benchmark was
        fitted as piece 1 with piece 0's shape)."""
        if sol is None:
            return None
        if not sol.stable:
            self.unstable_warm_starts += 1
            return None
        if ref is not None and float(np.max(np.abs(sol.theta_nodes - ref[0]))) > ref[1]:
            self.other_piece_starts += 1
            return None
        return sol

    def _reference(self, alpha, guess):
        """(theta (M+1,), tolerance in rad) that a state of this piece at ``alpha`` lies within:
        ``guess``, the cubic Hermite interpolant of the bracketing branch points (_hermite's,
        computed once by the caller), within twice their own
        difference (the interpolant's error is O(h^4); another piece's state at the same alpha
        is across a fold and back, at least the fold's loop away: 2.8 rad at the tip for n = 4,
        alpha = 459), at least 0.1 rad. Beyond the piece's interior points: the nearest one,
        within twice its step to the next. None without stored tangents."""
        sd = self._seeds
        if sd is None:
            return None
        a, th, _ = sd
        k = int(np.searchsorted(a, alpha))
        if 0 < k < a.size and guess is not None:
            gap = float(np.max(np.abs(th[k] - th[k - 1])))
            return guess, max(2.0 * gap, 0.1)
        j, j2 = (0, 1) if k <= 0 else (a.size - 1, a.size - 2)
        gap = float(np.max(np.abs(th[j] - th[j2])))
        return th[j], max(2.0 * gap, 0.1)

    def add(self, sol) -> ModelCurve:
        """Cache the curve of the Solution ``sol`` (at ``sol.alpha``) and return it."""
        mdl = ModelCurve(sol, self._tangent(sol.theta_nodes, sol.alpha), self.sampler, self.params.samples)
        if len(self.cache) > 400:
            self.cache.pop(next(iter(self.cache)))
        self.cache[float(sol.alpha)] = mdl
        return mdl


def _piece_seeds(branch, piece):
    """The branch points inside ``piece`` (not its fold ends) with their stored tangents:
    (alphas (K,) increasing, thetas (K, M+1), d theta / d alpha (K, M+1)), or None when the
    branch stores no tangents or fewer than two such points exist. A point belongs to the piece
    when it is stable and is one of the piece's own nodes (same alpha and theta)."""
    tan = branch.tangent
    if tan is None:
        return None
    members = {float(a): th for a, th in zip(piece.alphas, piece.thetas)}
    al, th, dth = [], [], []
    for node in branch.nodes():
        if node.fold is not None or not node.stable or node.tangent is None:
            continue
        mine = members.get(float(node.alpha))
        if mine is None or not np.array_equal(mine, node.theta):
            continue
        tp = float(node.tangent[-1])
        if tp == 0.0:
            continue
        al.append(float(node.alpha))
        th.append(node.theta)
        dth.append(node.tangent[:-1] / tp)  # d theta / d alpha = t_u / t_p (the tangent's direction)
    if len(al) < 2:
        return None
    order = np.argsort(al)
    a = np.array(al)[order]
    keep = np.concatenate([[True], np.diff(a) > 0])
    return a[keep], np.array(th)[order][keep], np.array(dth)[order][keep]


class PlacementProblem:
    """Residuals (R) and their Jacobian for one piece, one orientation; parameter vector
    [alpha?, phi, cx, cy, log k?] (alpha absent at fixed alpha, log k absent at fixed scale).
    Immutable: :meth:`at_alpha` makes the same problem at another fixed alpha (or alpha free)."""

    def __init__(self, p_up, sigma, *, models: PieceModels, k_guess: float, alpha=None, k=None,
                 clamp_box=None, perspective=None):
        self.p = p_up
        # perspective: None, or (centre (2,) y-up px, half extent px): two more parameters
        # (g_x, g_y) at the end of x, the data corrected by the homography (H) before (P):
        #   p' = c + (p - c) / (1 - g . (p - c) / h)                                       (H)
        # g_y = +-0.02 is a scale changing by -+2 % from the centre to the top / bottom of
        # the data (a pitched camera), g_x the same across (yaw)
        self.perspective = perspective
        self.sigma = sigma
        self.models = models
        self.alpha_fixed = alpha
        self.k_fixed = k
        self.k_guess = k_guess
        # the scale stays within [k0 / scale_below, k0 * scale_above] of the data's path length
        # (a start that is off by more is not a fit of this filament)
        prm = models.params
        self.logk_range = (math.log(k_guess / prm.scale_below), math.log(k_guess * prm.scale_above))
        self.max_rotation = math.radians(prm.max_rotation_deg)
        # coarse stage: ((cx, cy), half width) box the clamp must stay in, else None
        self.clamp_box = clamp_box
        self._last = None
        self._frozen = True  # from here on only the evaluation cache changes

    def __setattr__(self, name, value):
        if getattr(self, "_frozen", False) and name != "_last":
            raise AttributeError(f"PlacementProblem is immutable (use at_alpha): cannot set {name}")
        object.__setattr__(self, name, value)

    def at_alpha(self, alpha) -> "PlacementProblem":
        """The same points, mirror, models, scale and clamp box at fixed ``alpha`` (None: free)."""
        return PlacementProblem(self.p, self.sigma, models=self.models, k_guess=self.k_guess, alpha=alpha,
                                k=self.k_fixed, clamp_box=self.clamp_box, perspective=self.perspective)

    def subset(self, keep) -> "PlacementProblem":
        """The same problem on the points ``p[keep]``."""
        return self.with_points(self.p[keep])

    def with_points(self, p_up) -> "PlacementProblem":
        """The same problem on other points (N', 2)."""
        return PlacementProblem(p_up, self.sigma, models=self.models, k_guess=self.k_guess,
                                alpha=self.alpha_fixed, k=self.k_fixed, clamp_box=self.clamp_box,
                                perspective=self.perspective)

    def with_perspective(self, perspective) -> "PlacementProblem":
        """The same problem with the perspective (H) parameters (None: without)."""
        return PlacementProblem(self.p, self.sigma, models=self.models, k_guess=self.k_guess,
                                alpha=self.alpha_fixed, k=self.k_fixed, clamp_box=self.clamp_box,
                                perspective=perspective)

    def unpack(self, x):
        i = 0
        if self.alpha_fixed is None:
            alpha = x[0]
            i = 1
        else:
            alpha = self.alpha_fixed
        phi, cx, cy = x[i], x[i + 1], x[i + 2]
        k = self.k_fixed if self.k_fixed is not None else math.exp(x[i + 3])
        return alpha, phi, cx, cy, k

    def perspective_of(self, x):
        """(g_x, g_y) of (H) at x ((0, 0) without perspective parameters)."""
        return (float(x[-2]), float(x[-1])) if self.perspective is not None else (0.0, 0.0)

    def corrected(self, x):
        """The points corrected by (H) at x (N, 2) y-up px, and d p' / d g (N, 2, 2) or None.

        ``perspective`` is (centre, h) or (centre, h, anchor): with an anchor (a y-up photo
        point, the clamp), the corrected points are moved and scaled about it so that the
        anchor stays put and the local x-scale there is 1,

            p'' = a + (p' - p'(a)) / s,   s = d p'_x / d p_x at a,                           (A)

        i.e. a scale given for the photo at the clamp (the length of the horizontal sleeve, a
        ruler there) holds there, whatever the camera's pitch about the centre."""
        if self.perspective is None:
            return self.p, None
        (c0, c1), h = self.perspective[:2]
        anchor = self.perspective[2] if len(self.perspective) > 2 else None
        gx, gy = self.perspective_of(x)
        cc = np.array([c0, c1])
        d = self.p - cc
        t = (gx * d[:, 0] + gy * d[:, 1]) / h
        den = 1.0 - t
        pc = cc + d / den[:, None]
        # d p' / d g_j = d (d_j / h) / den^2
        dg = d[:, :, None] * (d[:, None, :] / h) / (den ** 2)[:, None, None]
        if anchor is None:
            return pc, dg
        da = np.asarray(anchor, float) - cc
        dena = 1.0 - (gx * da[0] + gy * da[1]) / h
        pa = cc + da / dena
        dpa = da[:, None] * (da[None, :] / h) / dena ** 2  # (2, 2): d p'(a) / d g_j
        sc = 1.0 / dena + da[0] * gx / (h * dena ** 2)
        # d s / d g_j = da_j / (h dena^2) + da_x [j = x] / (h dena^2) + 2 da_x g_x da_j / (h^2 dena^3)
        dsc = np.array([da[j] / (h * dena ** 2) + (da[0] / (h * dena ** 2) if j == 0 else 0.0)
                        + 2.0 * da[0] * gx * da[j] / (h ** 2 * dena ** 3) for j in range(2)])
        rel = pc - pa
        out = np.asarray(anchor, float) + rel / sc
        dout = (dg - dpa[None, :, :]) / sc - rel[:, :, None] * dsc[None, None, :] / sc ** 2
        return out, dout

    def evaluate(self, x):
        """(r (N,) px, J (N, P), foot arclength (N,), ModelCurve) at parameters x (P,)."""
        key = tuple(np.asarray(x, float))
        last = self._last
        if last is not None and last[0] == key:
            return last[1]
        alpha, phi, cx, cy, k = self.unpack(x)
        mdl = self.models.get(alpha)
        if mdl is None:
            raise ModelFailure(alpha)
        c, s = math.cos(phi), math.sin(phi)
        pc, dg = self.corrected(x)
        dx, dy = pc[:, 0] - cx, pc[:, 1] - cy
        sg = self.sigma
        q = np.stack([sg * (c * dx + s * dy), -s * dx + c * dy], axis=1) / k
        f, df, u, sfoot = mdl.project(q)
        r = k * np.einsum("ij,ij->i", u, q - f)
        cols = []
        if self.alpha_fixed is None:
            cols.append(-k * np.einsum("ij,ij->i", u, df))
        # d q / d phi (times k): diag(sg,1) dR(-phi)/dphi (p - C)
        dqphi = np.stack([sg * (-s * dx + c * dy), -c * dx - s * dy], axis=1)
        cols.append(np.einsum("ij,ij->i", u, dqphi))
        # d q / d C (times k) = -diag(sg,1) R(-phi)
        cols.append(-(u[:, 0] * sg * c - u[:, 1] * s))
        cols.append(-(u[:, 0] * sg * s + u[:, 1] * c))
        if self.k_fixed is None:
            cols.append(-k * np.einsum("ij,ij->i", u, f))
        if dg is not None:
            # d r / d g_j = u . diag(sg,1) R(-phi) d p' / d g_j
            for j in range(2):
                v = dg[:, :, j]
                cols.append(u[:, 0] * sg * (c * v[:, 0] + s * v[:, 1]) + u[:, 1] * (-s * v[:, 0] + c * v[:, 1]))
        J = np.stack(cols, axis=1)
        out = (r, J, sfoot, mdl)
        self._last = (key, out)
        return out

    def fun(self, x):
        return self.evaluate(x)[0]

    def jac(self, x):
        return self.evaluate(x)[1]


def sampler(grid, samples):
    """(samples, M+1) matrix: node values on the Chebyshev grid -> values at s uniform in [0, 1]."""
    from numpy.polynomial import chebyshev as C

    s = np.linspace(0.0, 1.0, samples)
    return C.chebvander(2.0 * s - 1.0, grid.m) @ grid.coefficients(np.eye(grid.m + 1))


def coarse_alphas(models: PieceModels, prm):
    """The coarse grid of the piece: uniform in t = log(1 + alpha / grid_alpha_ref)."""
    a_ref = prm.grid_alpha_ref
    t0, t1 = math.log1p(models.lo / a_ref), math.log1p(models.hi / a_ref)
    count = max(prm.grid_min, int(math.ceil((t1 - t0) / prm.grid_step)) + 1)
    return [a_ref * math.expm1(t) for t in np.linspace(t0, t1, count)]


def solve(prob: PlacementProblem, x0, *, lower, upper, loss, f_scale, max_nfev, converged: bool,
          tol: float = 1e-8):
    """scipy ``least_squares`` (trust-region reflective) on ``prob`` from x0 within the bounds,
    with ``ftol = xtol = tol`` (default 1e-8, scipy's). ``converged=True``: a result that did not
    converge (status <= 0: max_nfev reached, improper input) raises :class:`SolveFailure`;
    ``converged=False`` accepts it (the coarse stages, which only rank starts within a small
    budget, at a looser ``tol``). ModelFailure propagates."""
    from scipy.optimize import least_squares

    x0 = np.clip(np.asarray(x0, float), lower, upper)
    res = least_squares(prob.fun, x0, jac=prob.jac, bounds=(lower, upper), loss=loss, f_scale=f_scale,
                        x_scale="jac", max_nfev=max_nfev, method="trf", ftol=tol, xtol=tol)
    if converged and res.status <= 0:
        raise SolveFailure(int(res.status), str(res.message))
    return res


def bounds(prob: PlacementProblem, models: PieceModels):
    """(lower, upper) bounds of prob's parameter vector."""
    lo, hi = [], []
    if prob.alpha_fixed is None:
        lo.append(models.lo)
        hi.append(models.hi)
    rot = prob.max_rotation
    box = prob.clamp_box
    if box is None:
        lo += [-rot, -np.inf, -np.inf]
        hi += [rot, np.inf, np.inf]
    else:
        (c0x, c0y), half = box
        lo += [-rot, c0x - half, c0y - half]
        hi += [rot, c0x + half, c0y + half]
    if prob.k_fixed is None:
        lo.append(prob.logk_range[0])
        hi.append(prob.logk_range[1])
    if prob.perspective is not None:
        g = models.params.max_perspective
        lo += [-g, -g]
        hi += [g, g]
    return np.array(lo), np.array(hi)


def mad_sigma(r):
    """Noise estimate 1.4826 x the median absolute deviation (the Gaussian sigma)."""
    return 1.4826 * float(np.median(np.abs(r - np.median(r)))) if r.size else 0.0
