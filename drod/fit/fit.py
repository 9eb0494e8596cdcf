"""Centreline -> alpha, stable piece, placement and scale (and Young's modulus).

The model is the reference equilibrium at (n, alpha) on one stable piece of the branch
(:func:`drod.reference.compute_branch`, computed once per fit), placed in the photo by (P) of
:mod:`drod.fit.synthetic`:

    P_up = C + k R(phi) diag(sigma, 1) m(s),   image (X, Y) = (P_up_x, -P_up_y)            (P)

m(s) the model centreline in units of L (y up, clamp at the origin, clamp tangent +x), C the
clamp in y-up pixels, phi the rotation (counter-clockwise as seen in the photo), k pixels per L
(fitted unless both the pixel scale and L are given) and sigma = -1 when the photo shows the
filament from behind. The misfit of a data point p is its distance to the placed model curve,

    r = k u . (q - f),   q = diag(sigma, 1) R(-phi) (p - C) / k,                            (R)

f the foot of q on the model polyline and u the unit normal there (the unit vector q - f at an
end cap): the residual is measured in pixels in the model frame, so a model polyline and its
k-d tree serve every placement at one alpha. (R) is minimised with scipy's ``least_squares``
(trust-region reflective, analytic Jacobian: d f / d alpha from the continuation tangent
d theta / d alpha = -F_theta^-1 F_alpha, the foot's own motion drops out to first order), first
under a robust soft-L1 loss over all points, then by plain least squares over the inliers.

Search: a coarse grid in alpha over every stable piece, both ends of the data as the clamp and
both sigma, with the placement fitted at each grid point; the best start on each piece is refined
with alpha free inside the piece's range. The piece of least misfit is the answer, the others'
best misfits are reported.

Interval: the profile of the misfit S(alpha) = min over the placement of sum r^2 (inliers),
crossing S_min + chi2_1(0.95) sigma^2 tau: sigma^2 the residual variance and tau = 1 + 2 sum rho_j
the integrated autocorrelation of the residuals along the centreline (neighbouring pixels of a
centreline do not err independently; tau counts how many of them make one independent point),
widened where needed to alpha +- t x the standard deviation of a block jackknife (10 stretches
of the centreline left out in turn), which also sees errors correlated over long stretches.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import numpy as np

__all__ = ["FitParams", "Centreline", "Placement", "PieceFit", "FitResult", "fit_centreline",
           "read_centreline_csv", "young_modulus", "STANDARD_GRAVITY"]

# m/s^2, the conventional value (CGPM 1901); local g differs by < 0.3 %
STANDARD_GRAVITY = 9.80665
# chi-square quantile, 1 degree of freedom, 95 %
_CHI2_1_95 = 3.841458820694124


@dataclasses.dataclass(frozen=True)
class FitParams:
    """Controls of :func:`fit_centreline`. Pixel quantities are in image pixels."""

    # first search window [0, alpha_max]: max(alpha_floor, 1.25 * default_alpha_max(n)) covers
    # every fold of n (the last upper fold is at 22.8 n^3) and the alpha <= 400; a best
    # fit within `edge_fraction` of the window's top doubles it, up to alpha_cap
    alpha_floor: float = 500.0
    alpha_cap: float = 8000.0
    edge_fraction: float = 0.02
    # coarse grid: spacing in t = log(1 + alpha / grid_alpha_ref) (uniform in alpha at small
    # alpha, where the shape moves linearly with it; uniform in log alpha at large alpha, where
    # the boundary layer scales like alpha^(-1/3)); at least grid_min points per piece
    grid_alpha_ref: float = 10.0
    grid_step: float = 0.12
    grid_min: int = 5
    # the coarse stage uses at most this many points (every k-th): placement only needs shape
    coarse_points: int = 250
    # refinements started per piece from its best coarse points (a second start guards against
    # a coarse grid point that lands in a neighbouring basin)
    refine_starts: int = 2
    # ... and the refinement on each piece at most this many (the final fit and the interval
    # use every point)
    search_points: int = 600
    # the camera is level to within max_rotation_deg (the photo's vertical is gravity's; the
    # seed's tilt was 3 degrees, a hand-held phone is within a few): a bound, not a prior
    max_rotation_deg: float = 20.0
    # pixels per L within [k0 / scale_below, k0 * scale_above] of the data's path length k0
    # (gaps bridged straight, so k0 underestimates; hidden ends make it shorter still)
    scale_below: float = 1.5
    scale_above: float = 3.0
    # coarse stage: the clamp stays within clamp_box_fraction * k0 of the data end taken as
    # the clamp (the data start at the clamp or within a few % of L of it), and the loss scale
    # is coarse_loss_fraction * k0 (the coarse stage compares global shapes)
    clamp_box_fraction: float = 0.05
    coarse_loss_fraction: float = 0.01
    # the mirror is read from the direction the data leave the clamp end in, over this fraction
    # of the length (2 %: well inside the clamp's boundary layer alpha^(-1/3) L for alpha < 1e5)
    lead_fraction: float = 0.02
    # model polyline samples: chord error k kappa / (8 S^2) < 0.01 px for k ~ 5000 px, kappa ~ 40/L
    samples: int = 2048
    # robust stage: soft-L1 loss scale (px) before the noise is known, then loss_scale_mad times
    # the MAD-estimated noise (floor loss_scale_floor)
    loss_scale_px: float = 2.0
    loss_scale_mad: float = 2.0
    loss_scale_floor: float = 0.25
    # a point is rejected (an outlier: crossing, stray pixels) when |r| > reject_mad * sigma_MAD
    # and > reject_floor px; 4 sigma rejects 6e-5 of Gaussian inliers
    reject_mad: float = 4.0
    reject_floor: float = 1.0
    # CSV gaps: a jump > gap_factor x the median spacing starts a new segment
    gap_factor: float = 4.0
    # the fit is refused (ValueError: fits no equilibrium) when the inlier RMS exceeds this
    # fraction of the filament length in pixels (0.5 %: a filament diameter at L ~ 350 d; the
    # synthetic photos fit to 0.005 %), when fewer than min_inlier_fraction are inliers, or when
    # the rotation or the scale ends on its bound
    max_rms_fraction: float = 0.005
    min_inlier_fraction: float = 0.6
    min_points: int = 20
    # interval: profile search starts at this relative step from the optimum, bisection to xtol
    interval_step: float = 2e-3
    interval_xtol: float = 1e-4
    # block jackknife over this many stretches of the centreline; the interval is the wider of
    # the profile's and alpha +- t(0.975, K-1) x the jackknife's standard deviation
    jackknife_blocks: int = 10
    # autocorrelation: lags up to max_lag points, summed while rho_j > 0 (initial positive
    # sequence, Geyer 1992)
    max_lag: int = 400
    # least_squares budgets
    max_nfev_coarse: int = 30
    max_nfev: int = 200

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"FitParams.{f.name} must be a finite number > 0, got {v!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class Centreline:
    """Data: ``points`` (N, 2) image pixels (x right, y down), in order along the filament from
    one end to the other; ``segment`` (N,) int, the contiguous run each point belongs to (gaps,
    e.g. dropped crossings, separate runs). ``diameter_px``: the filament's width where measured
    (photo), else None."""

    points: np.ndarray
    segment: np.ndarray
    diameter_px: float | None = None

    def __post_init__(self):
        p = np.asarray(self.points, float)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"centreline points must have shape (N, 2), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("centreline points must be finite numbers")
        if np.asarray(self.segment).shape != (p.shape[0],):
            raise ValueError("segment must have one entry per point")

    @classmethod
    def from_ordered(cls, points, *, gap_factor: float = 4.0, diameter_px=None) -> "Centreline":
        """Points in order along the filament; a jump > ``gap_factor`` x the median spacing
        starts a new segment."""
        p = np.asarray(points, float)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"centreline points must have shape (N, 2), got {p.shape}")
        if len(p) < 2:
            return cls(p, np.zeros(len(p), int), diameter_px)
        d = np.hypot(*np.diff(p, axis=0).T)
        med = float(np.median(d)) if d.size else 0.0
        seg = np.concatenate([[0], np.cumsum(d > gap_factor * max(med, 1e-9))])
        return cls(p, seg.astype(int), diameter_px)

    @property
    def path_length(self) -> float:
        """Length of the polyline through the points in order, gaps bridged straight (px),
        decimated to steps of >= 3 % of the data's extent so that noise does not inflate it (a
        noise sigma adds ~sigma^2 / step per step; a chord of 3 % of a coil's extent is short
        of its arc by ~0.1 %)."""
        p = self.points
        if len(p) < 2:
            return 0.0
        step = 0.03 * float(np.max(np.ptp(p, axis=0)))
        kept = [p[0]]
        for q in p[1:-1]:
            if np.hypot(*(q - kept[-1])) >= step:
                kept.append(q)
        kept.append(p[-1])
        return float(np.sum(np.hypot(*np.diff(np.array(kept), axis=0).T)))


def read_centreline_csv(path, *, gap_factor: float = 4.0) -> Centreline:
    """A centreline CSV with header ``x,y`` (more columns allowed; a ``used`` column of 0/1, as
    drod fit writes, keeps only used points), image pixels, in order along the filament."""
    import csv

    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise ValueError(f"{path}: empty CSV (expected a header x,y)")
    head = [h.strip().lower() for h in rows[0]]
    if "x" not in head or "y" not in head:
        raise ValueError(f"{path}: the header must name columns x and y, got {rows[0]!r}")
    ix, iy = head.index("x"), head.index("y")
    iu = head.index("used") if "used" in head else None
    pts = []
    for k, r in enumerate(rows[1:], start=2):
        if not r or all(not c.strip() for c in r):
            continue
        try:
            x, y = float(r[ix]), float(r[iy])
        except (ValueError, IndexError):
            raise ValueError(f"{path}: line {k}: x and y must be numbers, got {r!r}") from None
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"{path}: line {k}: x and y must be finite, got {r!r}")
        if iu is not None and r[iu].strip().lower() in ("0", "false", "no"):
            continue
        pts.append((x, y))
    return Centreline.from_ordered(np.array(pts, float).reshape(-1, 2), gap_factor=gap_factor)


@dataclasses.dataclass(frozen=True)
class Placement:
    """(P): rotation ``phi`` (rad), clamp ``c_up`` (2,) y-up pixels, ``k`` pixels per L,
    ``sigma`` +1 / -1 (mirrored), ``clamp_first``: the clamp is at the data's first point."""

    phi: float
    c_up: tuple[float, float]
    k: float
    sigma: int
    clamp_first: bool

    @property
    def clamp_px(self) -> tuple[float, float]:
        return (float(self.c_up[0]), float(-self.c_up[1]))

    def to_image(self, m: np.ndarray) -> np.ndarray:
        """Model points (..., 2) in L -> image pixels (..., 2), y down."""
        c, s = math.cos(self.phi), math.sin(self.phi)
        mx, my = self.sigma * m[..., 0], m[..., 1]
        x = self.c_up[0] + self.k * (c * mx - s * my)
        y = self.c_up[1] + self.k * (s * mx + c * my)
        return np.stack([x, -y], axis=-1)

    def to_model(self, p_img: np.ndarray) -> np.ndarray:
        """Image pixels (..., 2) -> model frame (..., 2) in L (the inverse of :meth:`to_image`)."""
        c, s = math.cos(self.phi), math.sin(self.phi)
        dx, dy = p_img[..., 0] - self.c_up[0], -p_img[..., 1] - self.c_up[1]
        return np.stack([self.sigma * (c * dx + s * dy), -s * dx + c * dy], axis=-1) / self.k


class _Model:
    """The model at one alpha on one piece: polyline (S, 2) in L, its d/dalpha, a k-d tree."""

    def __init__(self, sol, dtheta, sampler, samples):
        from scipy.spatial import cKDTree

        g = sol.grid
        th = sol.theta_nodes
        xs, ys = g.Q @ np.cos(th), g.Q @ np.sin(th)
        dxs, dys = g.Q @ (-np.sin(th) * dtheta), g.Q @ (np.cos(th) * dtheta)
        vals = sampler @ np.stack([xs, ys, dxs, dys], axis=1)
        self.sol = sol
        self.alpha = sol.alpha
        self.dtheta = dtheta
        self.m = np.ascontiguousarray(vals[:, :2])
        self.dm = np.ascontiguousarray(vals[:, 2:])
        self.s = np.linspace(0.0, 1.0, samples)
        self.tree = cKDTree(self.m)

    def project(self, q):
        """Feet of q (N, 2) on the polyline: (foot (N,2), d foot/d alpha (N,2), unit u (N,2),
        foot arclength s (N,))."""
        m = self.m
        S = m.shape[0]
        _, j = self.tree.query(q)
        best = None
        for a in (np.maximum(j - 1, 0), np.minimum(j, S - 2)):
            b = a + 1
            e = m[b] - m[a]
            ee = np.maximum(np.einsum("ij,ij->i", e, e), 1e-300)
            t = np.clip(np.einsum("ij,ij->i", q - m[a], e) / ee, 0.0, 1.0)
            f = m[a] + t[:, None] * e
            d2 = np.einsum("ij,ij->i", q - f, q - f)
            cand = (d2, a, t, f, e)
            if best is None:
                best = cand
            else:
                sel = cand[0] < best[0]
                best = tuple(np.where(sel[:, None], c, bb) if np.ndim(c) == 2 else np.where(sel, c, bb)
                             for c, bb in zip(cand, best))
        d2, a, t, f, e = best
        a = a.astype(int)
        df = self.dm[a] + t[:, None] * (self.dm[a + 1] - self.dm[a])
        en = e / np.sqrt(np.maximum(np.einsum("ij,ij->i", e, e), 1e-300))[:, None]
        u = np.stack([-en[:, 1], en[:, 0]], axis=1)
        cap = ((a == 0) & (t <= 0.0)) | ((a == S - 2) & (t >= 1.0))
        if np.any(cap):
            w = q[cap] - f[cap]
            nw = np.sqrt(np.maximum(np.einsum("ij,ij->i", w, w), 1e-300))
            u[cap] = w / nw[:, None]
        s = self.s[a] + t * (self.s[1] - self.s[0])
        return f, df, u, s


class _PieceModels:
    """Solutions on one stable piece, cached by alpha; a new alpha starts Newton from the
    nearest cached one moved along its tangent (a few ms), falling back to the piece's own
    interpolation (StablePiece.solution_at)."""

    def __init__(self, branch, piece, params: FitParams, sampler):
        self.branch, self.piece, self.params, self.sampler = branch, piece, params, sampler
        self.problem = branch.problem()
        self.cache: dict[float, _Model] = {}
        lo, hi = piece.alpha_min, piece.alpha_max
        # stay off the bounding folds, where d theta / d alpha is infinite
        pad = 1e-6 * max(hi - lo, 1.0)
        self.lo = lo + (pad if piece.lower_fold is not None else 0.0)
        self.hi = hi - (pad if piece.upper_fold is not None else 0.0)

    def _tangent(self, th, alpha):
        J = self.problem.jacobian(th, alpha)
        return -np.linalg.solve(J, self.problem.jacobian_p(th, alpha))

    def get(self, alpha: float) -> "_Model | None":
        from drod.reference import Solution
        from drod.reference.continuation import newton_fixed_p

        alpha = float(min(max(alpha, self.lo), self.hi))
        hit = self.cache.get(alpha)
        if hit is not None:
            return hit
        sol = None
        if self.cache:
            a0 = min(self.cache, key=lambda a: abs(a - alpha))
            # a warm start is trusted within 2 % of the piece's range (the branch's own points
            # are further apart); beyond that the piece's interpolation is the safer guess
            if abs(a0 - alpha) <= 0.02 * max(self.hi - self.lo, 1e-9):
                m0 = self.cache[a0]
                th = newton_fixed_p(self.problem, m0.sol.theta_nodes + m0.dtheta * (alpha - a0), alpha,
                                    tol=1e-9, max_iter=20)  # tol: the reference's own Newton tolerance
                if th is not None:
                    sol = Solution(self.branch.n, alpha, th, self.branch.grid)
        if sol is None:
            sol = self.piece.solution_at(self.branch, alpha)
            if sol is None:
                return None
        mdl = _Model(sol, self._tangent(sol.theta_nodes, alpha), self.sampler, self.params.samples)
        if len(self.cache) > 400:
            self.cache.pop(next(iter(self.cache)))
        self.cache[alpha] = mdl
        return mdl


def _rot(phi):
    c, s = math.cos(phi), math.sin(phi)
    return c, s


class _Problem:
    """Residuals (R) and their Jacobian for one piece, one orientation; parameter vector
    [alpha?, phi, cx, cy, log k?] (alpha absent at fixed alpha, log k absent at fixed scale)."""

    def __init__(self, p_up, sigma, *, models: _PieceModels, k_guess: float, alpha=None, k=None,
                 clamp_box=None):
        self.p = p_up
        self.sigma = sigma
        self.models = models
        self.alpha_fixed = alpha
        self.k_fixed = k
        # the scale stays within a factor 10 of the data's path length (a start that is off by
        # more is not a fit of this filament)
        prm = models.params
        self.logk_range = (math.log(k_guess / prm.scale_below), math.log(k_guess * prm.scale_above))
        self.max_rotation = math.radians(prm.max_rotation_deg)
        # coarse stage: ((cx, cy), half width) box the clamp must stay in, else None
        self.clamp_box = clamp_box
        self._last = None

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

    def evaluate(self, x):
        key = tuple(np.asarray(x, float))
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        alpha, phi, cx, cy, k = self.unpack(x)
        mdl = self.models.get(alpha)
        if mdl is None:
            raise _ModelFailure(alpha)
        c, s = _rot(phi)
        dx, dy = self.p[:, 0] - cx, self.p[:, 1] - cy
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
        J = np.stack(cols, axis=1)
        out = (r, J, sfoot, mdl)
        self._last = (key, out)
        return out

    def fun(self, x):
        return self.evaluate(x)[0]

    def jac(self, x):
        return self.evaluate(x)[1]


class _ModelFailure(Exception):
    def __init__(self, alpha):
        super().__init__(f"no stable equilibrium found at alpha = {alpha:g}")
        self.alpha = alpha


@dataclasses.dataclass(frozen=True, eq=False)
class PieceFit:
    """The best fit on one stable piece: ``alpha``, the placement, the RMS misfit of the inliers
    (px), whether alpha sits at an end of the piece's range (``at_bound``), and the cost (sum of
    squared inlier residuals)."""

    piece: int
    alpha: float
    placement: Placement
    rms_px: float
    cost: float
    at_bound: bool
    alpha_range: tuple[float, float]


@dataclasses.dataclass(frozen=True, eq=False)
class FitResult:
    """Outcome of :func:`fit_centreline`. ``residual_px`` (N,) signed misfit of every point,
    ``used`` (N,) bool, ``s_foot`` (N,) each point's model arclength; ``profile`` maps each piece
    index to (alphas (K,), rms_px (K,)) on the coarse grid (at most ``search_points`` inliers, each
    placement refitted within ``max_nfev_coarse``), ``interval_profile`` is (alphas, rms_px) of
    every inlier at the points the interval search evaluated; ``solution`` is the fitted
    reference Solution."""

    n: float
    alpha: float
    alpha_interval: tuple[float, float]
    interval_at_fold: tuple[bool, bool]
    profile_interval: tuple[float, float]
    jackknife_sd: float
    piece: int
    placement: Placement
    solution: object
    centreline: Centreline
    residual_px: np.ndarray
    used: np.ndarray
    s_foot: np.ndarray
    rms_px: float
    sigma_px: float
    tau: float
    pieces: list[PieceFit]
    profile: dict
    interval_profile: tuple
    profile_threshold_rms_px: float
    alpha_search_max: float
    scale_given: bool
    wall_s: float

    @property
    def points_used(self) -> int:
        return int(self.used.sum())

    @property
    def points_rejected(self) -> int:
        return int((~self.used).sum())

    @property
    def rotation_deg(self) -> float:
        return math.degrees(self.placement.phi)

    def data_curvature(self, *, window_fraction: float = 0.04, min_points: int = 9):
        """Curvature of the data against the model arclength: list of (s (K,), kappa (K,)) per
        segment, kappa in 1/L (model sign convention: the rest curvature is -2 pi n), from a
        cubic Savitzky-Golay fit over ``window_fraction`` of L (used points only)."""
        from scipy.signal import savgol_filter

        q = self.placement.to_model(self.centreline.points)
        # stretches: runs of used points in data order whose feet advance steadily along s (a
        # jump in s, e.g. points that project onto a neighbouring strand, starts a new run)
        seg = self.centreline.segment
        runs, cur = [], []
        for i in np.flatnonzero(self.used):
            if cur and (seg[i] != seg[cur[-1]] or i != cur[-1] + 1):
                runs.append(cur)
                cur = []
            cur.append(i)
        if cur:
            runs.append(cur)
        pieces = []
        for run in runs:
            run = np.array(run)
            ds = np.diff(self.s_foot[run])
            if ds.size == 0:
                continue
            med = np.median(np.abs(ds))
            sign = 1.0 if np.median(ds) >= 0 else -1.0
            cut = np.flatnonzero((ds * sign <= 0) | (np.abs(ds) > 5.0 * max(med, 1e-12))) + 1
            pieces += [p for p in np.split(run, cut) if p.size >= min_points]
        out = []
        for idx in pieces:
            qq, ss = q[idx], self.s_foot[idx]
            order = np.argsort(ss)
            qq, ss = qq[order], ss[order]
            # points per window: the segment's point density along s
            span = ss[-1] - ss[0]
            if span <= 0:
                continue
            w = int(round(window_fraction * (idx.size - 1) / span))
            w = max(min_points, w | 1)
            if w >= idx.size:
                continue
            d1 = [savgol_filter(qq[:, i], w, 3, deriv=1) for i in range(2)]
            d2 = [savgol_filter(qq[:, i], w, 3, deriv=2) for i in range(2)]
            kap = (d1[0] * d2[1] - d1[1] * d2[0]) / np.maximum(d1[0] ** 2 + d1[1] ** 2, 1e-300) ** 1.5
            h = w // 2
            out.append((ss[h:-h], kap[h:-h]))
        return out


def _sampler(grid, samples):
    from numpy.polynomial import chebyshev as C

    s = np.linspace(0.0, 1.0, samples)
    return C.chebvander(2.0 * s - 1.0, grid.m) @ grid.coefficients(np.eye(grid.m + 1))


def _coarse_alphas(models: _PieceModels, prm: FitParams):
    a_ref = prm.grid_alpha_ref
    t0, t1 = math.log1p(models.lo / a_ref), math.log1p(models.hi / a_ref)
    count = max(prm.grid_min, int(math.ceil((t1 - t0) / prm.grid_step)) + 1)
    return [a_ref * math.expm1(t) for t in np.linspace(t0, t1, count)]


def _solve(prob: _Problem, x0, *, lower, upper, loss, f_scale, max_nfev):
    from scipy.optimize import least_squares

    x0 = np.clip(np.asarray(x0, float), lower, upper)
    return least_squares(prob.fun, x0, jac=prob.jac, bounds=(lower, upper), loss=loss, f_scale=f_scale,
                         x_scale="jac", max_nfev=max_nfev, method="trf")


def _bounds(prob: _Problem, models: _PieceModels):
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
    return np.array(lo), np.array(hi)


def _mad_sigma(r):
    return 1.4826 * float(np.median(np.abs(r - np.median(r)))) if r.size else 0.0


def _autocorr_tau(r, segment, max_lag):
    """Integrated autocorrelation 1 + 2 sum rho_j of residuals along each segment (pooled),
    summed while rho_j > 0."""
    r = r - r.mean()
    var = float(np.mean(r * r))
    if var <= 0:
        return 1.0
    tau = 1.0
    for j in range(1, max_lag + 1):
        num, cnt = 0.0, 0
        same = segment[j:] == segment[:-j]
        if not np.any(same):
            break
        num = float(np.sum((r[j:] * r[:-j])[same]))
        cnt = int(same.sum())
        rho = num / cnt / var
        if rho <= 0:
            break
        tau += 2.0 * rho
    return tau


def fit_centreline(centreline: Centreline, n, *, k_px_per_length: float | None = None,
                   params: FitParams | None = None, branch=None,
                   log: Callable[[str], None] | None = None) -> FitResult:
    """Fit the reference model to ``centreline`` for windings ``n``.

    ``k_px_per_length``: pixels per filament length L, when known (pixel scale and L both given);
    None fits it. ``branch``: a drod.reference Branch of this n to reuse (its alpha_max bounds
    the search). Raises ValueError for unusable input: n <= 0, too few points, a curve that fits
    no stable equilibrium. ``log(msg)`` receives progress lines.
    """
    from threadpoolctl import threadpool_limits

    # the dense solves here are ~100-300 wide: one BLAS thread is fastest (drod.reference's note)
    with threadpool_limits(limits=1, user_api="blas"):
        return _fit_centreline(centreline, n, k_px_per_length=k_px_per_length, params=params,
                               branch=branch, log=log)


def _fit_centreline(centreline, n, *, k_px_per_length, params, branch, log):
    from drod.reference import compute_branch, default_alpha_max

    t_start = time.perf_counter()
    prm = params if params is not None else FitParams()
    say = log if log is not None else (lambda msg: None)
    if isinstance(n, bool) or not isinstance(n, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(n)) or float(n) <= 0:
        raise ValueError(f"n (number of windings) must be a finite number > 0, got {n!r}")
    n = float(n)
    pts = np.asarray(centreline.points, float)
    if len(pts) < prm.min_points:
        raise ValueError(f"too few centreline points: {len(pts)} (at least {prm.min_points} needed)")
    span = float(np.max(np.ptp(pts, axis=0)))
    if span <= 0:
        raise ValueError("the centreline points all coincide")
    if k_px_per_length is not None and not (math.isfinite(k_px_per_length) and k_px_per_length > 0):
        raise ValueError(f"pixels per length must be > 0, got {k_px_per_length!r}")
    p_up = np.stack([pts[:, 0], -pts[:, 1]], axis=1)
    seg = np.asarray(centreline.segment)
    k0 = k_px_per_length if k_px_per_length is not None else max(centreline.path_length, span)

    alpha_max = max(prm.alpha_floor, 1.25 * default_alpha_max(n))
    if branch is not None:
        alpha_max = branch.alpha_max
    while True:
        if branch is None or branch.alpha_max < alpha_max:
            say(f"reference branch n = {n:g} up to alpha = {alpha_max:g}")
            branch = compute_branch(n, alpha_max=alpha_max)
            if not branch.success:
                raise RuntimeError(f"reference continuation failed for n = {n:g}: {branch.message}")
        result = _fit_on_branch(branch, p_up, seg, centreline, k0, k_px_per_length, prm, say)
        best = result[0]
        top = branch.stable_pieces[-1]
        if (best.piece == top.index and top.upper_fold is None
                and best.alpha >= (1 - prm.edge_fraction) * top.alpha_max and alpha_max < prm.alpha_cap):
            alpha_max = min(2.0 * alpha_max, prm.alpha_cap)
            branch = None
            continue
        break
    best, pieces, models_by_piece, problems = result
    fit_rms_limit = prm.max_rms_fraction * best.placement.k
    if best.piece == top.index and top.upper_fold is None and best.alpha >= (1 - prm.edge_fraction) * top.alpha_max:
        raise ValueError(f"the centreline fits no equilibrium of n = {n:g} up to alpha = {alpha_max:g} "
                         f"(the best fit runs into the search limit)")
    # final: inliers, plain least squares, profile interval
    models = models_by_piece[best.piece]
    prob_all = problems[best.piece]
    x = _pack(best, k_px_per_length)
    r, _, sfoot, _ = prob_all.evaluate(x)
    sig = _mad_sigma(r)
    used = np.abs(r) <= max(prm.reject_mad * sig, prm.reject_floor)
    if used.mean() < prm.min_inlier_fraction or not np.any(used):
        raise ValueError(f"the centreline fits no equilibrium of n = {n:g}: only {100 * used.mean():.0f} % "
                         f"of the points lie near the best model (alpha = {best.alpha:.4g})")
    prob = _Problem(p_up[used], best.placement.sigma, models=models, k_guess=k0, k=k_px_per_length)
    lo, hi = _bounds(prob, models)
    sol_ls = _solve(prob, x, lower=lo, upper=hi, loss="linear", f_scale=1.0, max_nfev=prm.max_nfev)
    x = sol_ls.x
    r_used, _, _, mdl = prob.evaluate(x)
    n_used = int(used.sum())
    n_par = x.size
    cost = float(r_used @ r_used)
    rms = math.sqrt(cost / n_used)
    if rms > fit_rms_limit:
        raise ValueError(f"the centreline fits no equilibrium of n = {n:g}: the best fit (piece "
                         f"{best.piece}, alpha = {best.alpha:.4g}) misses the points by {rms:.3g} px RMS, "
                         f"{100 * rms / best.placement.k:.2g} % of the filament length "
                         f"(limit {100 * prm.max_rms_fraction:g} %)")
    alpha_fit, phi, cx, cy, k = prob.unpack(x)
    if abs(phi) >= prob.max_rotation * (1 - 1e-6):
        raise ValueError(f"the centreline fits no equilibrium of n = {n:g}: the best fit (piece {best.piece}, "
                         f"alpha = {alpha_fit:.4g}) needs the largest rotation allowed, "
                         f"{prm.max_rotation_deg:g} degrees (a level camera is within a few)")
    if k_px_per_length is None and not (prob.logk_range[0] + 1e-6 < math.log(k) < prob.logk_range[1] - 1e-6):
        raise ValueError(f"the centreline fits no equilibrium of n = {n:g}: the best fit's size ({k:.4g} px "
                         f"per length) ends on its bound, {prm.scale_below:g}x below to {prm.scale_above:g}x "
                         f"above the data's path length")
    placement = Placement(phi=float(phi), c_up=(float(cx), float(cy)), k=float(k),
                          sigma=best.placement.sigma, clamp_first=best.placement.clamp_first)
    sigma2 = cost / max(n_used - n_par, 1)
    # order of the used points along the data (for the autocorrelation)
    tau = _autocorr_tau(r_used, seg[used], prm.max_lag)
    threshold = _CHI2_1_95 * sigma2 * tau
    say(f"best: piece {best.piece}, alpha = {alpha_fit:.6g}, rms = {rms:.3g} px, tau = {tau:.3g}")

    prof_prob = _Problem(p_up[used], placement.sigma, models=models, alpha=alpha_fit, k_guess=k0, k=k_px_per_length)
    plo, phi_ = _bounds(prof_prob, models)
    state = {"x": x[1:].copy()}
    prof_pts: dict[float, float] = {alpha_fit: cost}

    def profile(a):
        if a in prof_pts:
            return prof_pts[a]
        prof_prob.alpha_fixed = a
        prof_prob._last = None
        res = _solve(prof_prob, state["x"], lower=plo, upper=phi_, loss="linear", f_scale=1.0,
                     max_nfev=prm.max_nfev)
        state["x"] = res.x
        val = float(2.0 * res.cost)
        prof_pts[a] = val
        return val

    edges = []
    at_fold = []
    for direction in (+1, -1):
        bound = models.hi if direction > 0 else models.lo
        step = prm.interval_step * max(alpha_fit, 1.0)
        inner, outer = alpha_fit, None
        state["x"] = x[1:].copy()
        while True:
            a = alpha_fit + direction * step
            if (a - bound) * direction >= 0:
                a = bound
            try:
                val = profile(a)
            except _ModelFailure:
                val = math.inf
            if val - cost > threshold:
                outer = a
                break
            inner = a
            if a == bound:
                break
            step *= 2.0
        if outer is None:
            edges.append(bound)
            at_fold.append(True)
            continue
        # bisection between inner (inside) and outer (outside)
        while abs(outer - inner) > prm.interval_xtol * max(alpha_fit, 1.0):
            mid = 0.5 * (inner + outer)
            try:
                val = profile(mid)
            except _ModelFailure:
                val = math.inf
            if val - cost > threshold:
                outer = mid
            else:
                inner = mid
        edges.append(0.5 * (inner + outer))
        at_fold.append(False)
    interval_profile = (min(edges), max(edges))
    interval_at_fold = (at_fold[1], at_fold[0])

    # block jackknife: refit with each of `jackknife_blocks` stretches of the centreline (equal
    # counts of used points in arclength order) left out. Errors that are correlated along the
    # filament over more than tau points (pixel locking of a centreline, a local misfit of the
    # physics) move whole blocks, so the spread of these refits sees them where the profile,
    # which assumes errors independent beyond tau, does not.
    _, _, s_used, _ = prob.evaluate(x)
    order = np.argsort(s_used)
    blocks = np.array_split(order, prm.jackknife_blocks)
    p_in = p_up[used]
    jack = []
    for blk in blocks:
        keep = np.ones(n_used, bool)
        keep[blk] = False
        pj = _Problem(p_in[keep], placement.sigma, models=models, k_guess=k0, k=k_px_per_length)
        try:
            rj = _solve(pj, x, lower=lo, upper=hi, loss="linear", f_scale=1.0, max_nfev=prm.max_nfev)
        except _ModelFailure:
            continue
        jack.append(float(rj.x[0]))
    jack_sd = math.nan
    interval = interval_profile
    if len(jack) >= 3:
        kb = len(jack)
        jack_sd = math.sqrt((kb - 1) / kb * float(np.sum((np.array(jack) - np.mean(jack)) ** 2)))
        from scipy.stats import t as student_t

        half = float(student_t.ppf(0.975, kb - 1)) * jack_sd
        interval = (max(min(interval_profile[0], alpha_fit - half), models.lo),
                    min(max(interval_profile[1], alpha_fit + half), models.hi))

    # every point's residual and foot at the final placement (used or not)
    prob_all.alpha_fixed = None
    prob_all._last = None
    r_all, _, s_all, _ = prob_all.evaluate(_pack_values(alpha_fit, placement, k_px_per_length))

    # profile curves per piece (inliers, placement refitted at each coarse alpha)
    profiles = {}
    for pf in pieces:
        mods = models_by_piece[pf.piece]
        p_used = p_up[used]
        p_used = p_used[::max(1, int(math.ceil(len(p_used) / prm.search_points)))]
        pp = _Problem(p_used, pf.placement.sigma, models=mods, alpha=pf.alpha, k_guess=k0, k=k_px_per_length)
        blo, bhi = _bounds(pp, mods)
        alphas = sorted(set(_coarse_alphas(mods, prm)) | {pf.alpha})
        if pf.piece == best.piece:
            alphas = sorted(set(alphas) | set(prof_pts))
        xs = _pack(pf, k_px_per_length)[1:]
        # start at the piece's best and walk outwards both ways (warm starts)
        k_best = alphas.index(pf.alpha) if pf.alpha in alphas else 0
        vals = {}
        for seq in (alphas[k_best:], alphas[:k_best + 1][::-1]):
            xw = xs.copy()
            for a in seq:
                if pf.piece == best.piece and a in prof_pts:
                    vals[a] = prof_pts[a] * len(p_used) / n_used
                    continue
                pp.alpha_fixed = a
                pp._last = None
                try:
                    res = _solve(pp, xw, lower=blo, upper=bhi, loss="linear", f_scale=1.0,
                                 max_nfev=prm.max_nfev_coarse)
                except _ModelFailure:
                    continue
                xw = res.x
                vals[a] = float(2.0 * res.cost)
        aa = np.array(sorted(vals))
        profiles[pf.piece] = (aa, np.sqrt(np.array([vals[a] for a in aa]) / len(p_used)))

    final_sol = mdl.sol
    return FitResult(n=n, alpha=float(alpha_fit), alpha_interval=interval, interval_at_fold=interval_at_fold,
                     profile_interval=interval_profile, jackknife_sd=jack_sd,
                     piece=best.piece, placement=placement, solution=final_sol, centreline=centreline,
                     residual_px=r_all, used=used, s_foot=s_all, rms_px=rms, sigma_px=math.sqrt(sigma2),
                     tau=tau, pieces=pieces, profile=profiles,
                     interval_profile=(np.array(sorted(prof_pts)),
                                       np.sqrt(np.array([prof_pts[a] for a in sorted(prof_pts)]) / n_used)),
                     profile_threshold_rms_px=math.sqrt((cost + threshold) / n_used),
                     alpha_search_max=float(branch.alpha_max), scale_given=k_px_per_length is not None,
                     wall_s=time.perf_counter() - t_start)


def _pack(pf: PieceFit, k_fixed):
    return _pack_values(pf.alpha, pf.placement, k_fixed)


def _pack_values(alpha, pl: Placement, k_fixed):
    x = [alpha, pl.phi, pl.c_up[0], pl.c_up[1]]
    if k_fixed is None:
        x.append(math.log(pl.k))
    return np.array(x, float)


def _initial_placements(p_up, k0, k_fixed, lead_px):
    """Start placements: the clamp at either end of the data, no rotation, the mirror sigma from
    the direction the data leave that end in (the clamp tangent is horizontal, +x for sigma = 1):
    the first points within ``lead_px`` of the end."""
    out = []
    for clamp_first in (True, False):
        q = p_up if clamp_first else p_up[::-1]
        c = q[0]
        near = np.flatnonzero(np.hypot(*(q - c).T) <= lead_px)
        j = int(near[-1]) if near.size > 1 else min(1, len(q) - 1)
        # a data set that leaves its end vertically gives no hint: try both mirrors
        dx = q[j, 0] - c[0]
        sigmas = (1, -1) if abs(dx) < 0.3 * np.hypot(*(q[j] - c)) else ((1,) if dx > 0 else (-1,))
        for sigma in sigmas:
            out.append(Placement(phi=0.0, c_up=(float(c[0]), float(c[1])),
                                 k=float(k_fixed if k_fixed is not None else k0), sigma=sigma,
                                 clamp_first=clamp_first))
    return out


def _fit_on_branch(branch, p_up, seg, centreline, k0, k_fixed, prm: FitParams, say):
    sampler = _sampler(branch.grid, prm.samples)
    step = max(1, int(math.ceil(len(p_up) / prm.coarse_points)))
    p_coarse = p_up[::step]
    p_search = p_up[::max(1, int(math.ceil(len(p_up) / prm.search_points)))]
    starts = _initial_placements(p_up, k0, k_fixed, prm.lead_fraction * k0)
    models_by_piece, problems, pieces = {}, {}, []
    for piece in branch.stable_pieces:
        models = _PieceModels(branch, piece, prm, sampler)
        models_by_piece[piece.index] = models
        # coarse: placement fitted at each grid alpha, for every start
        coarse = []
        for pl in starts:
            prob = _Problem(p_coarse, pl.sigma, models=models, k_guess=k0, k=k_fixed,
                            clamp_box=(pl.c_up, prm.clamp_box_fraction * k0))
            x_start = _pack_values(0.0, pl, k_fixed)[1:]
            for a in _coarse_alphas(models, prm):
                prob.alpha_fixed = a
                prob._last = None
                lo, hi = _bounds(prob, models)
                try:
                    res = _solve(prob, x_start, lower=lo, upper=hi, loss="soft_l1",
                                 f_scale=prm.coarse_loss_fraction * k0, max_nfev=prm.max_nfev_coarse)
                except _ModelFailure:
                    continue
                coarse.append((res.cost, a, res.x.copy(), pl))
        if not coarse:
            continue
        # refine the best `refine_starts` coarse points (distinct alphas), alpha free, robust
        # loss; then once more at the MAD scale; keep the best
        coarse.sort(key=lambda c: c[0])
        picked = []
        for c in coarse:
            if all(c[1] != p[1] for p in picked):
                picked.append(c)
            if len(picked) == prm.refine_starts:
                break
        best = None
        for _, a, xp, pl in picked:
            prob = _Problem(p_search, pl.sigma, models=models, k_guess=k0, k=k_fixed)
            lo, hi = _bounds(prob, models)
            x0 = np.concatenate([[a], xp])
            try:
                res = _solve(prob, x0, lower=lo, upper=hi, loss="soft_l1", f_scale=prm.loss_scale_px,
                             max_nfev=prm.max_nfev)
                r = prob.fun(res.x)
                fs = max(prm.loss_scale_mad * _mad_sigma(r), prm.loss_scale_floor)
                res = _solve(prob, res.x, lower=lo, upper=hi, loss="soft_l1", f_scale=fs, max_nfev=prm.max_nfev)
            except _ModelFailure:
                continue
            r = prob.fun(res.x)
            score = float(np.sum(2.0 * (np.sqrt(1.0 + (r / prm.loss_scale_px) ** 2) - 1.0)))
            if best is None or score < best[0]:
                best = (score, res, pl)
        if best is None:
            continue
        _, res, pl = best
        prob = _Problem(p_up, pl.sigma, models=models, k_guess=k0, k=k_fixed)
        r = prob.fun(res.x)
        sig = _mad_sigma(r)
        inl = np.abs(r) <= max(prm.reject_mad * sig, prm.reject_floor)
        rms = math.sqrt(float(np.mean(r[inl] ** 2))) if np.any(inl) else math.inf
        alpha, phi, cx, cy, k = prob.unpack(res.x)
        pad = 1e-4 * max(models.hi - models.lo, 1.0)
        at_bound = alpha <= models.lo + pad or alpha >= models.hi - pad
        placement = Placement(phi=float(phi), c_up=(float(cx), float(cy)), k=float(k), sigma=pl.sigma,
                              clamp_first=pl.clamp_first)
        # cost comparable across pieces: soft-L1 cost at a common loss scale over all points
        cost = float(np.sum(2.0 * (np.sqrt(1.0 + (r / prm.loss_scale_px) ** 2) - 1.0)))
        pf = PieceFit(piece=piece.index, alpha=float(alpha), placement=placement, rms_px=rms, cost=cost,
                      at_bound=bool(at_bound), alpha_range=(piece.alpha_min, piece.alpha_max))
        pieces.append(pf)
        problems[piece.index] = prob
        say(f"piece {piece.index} [{piece.alpha_min:.4g}, {piece.alpha_max:.4g}]: alpha = {alpha:.6g}, "
            f"rms = {rms:.3g} px{' (at the end of the piece)' if at_bound else ''}")
    if not pieces:
        raise ValueError("the centreline fits no stable equilibrium (no piece could be fitted)")
    best = min(pieces, key=lambda p: p.cost)
    return best, pieces, models_by_piece, problems


def young_modulus(alpha: float, alpha_interval: tuple[float, float], *, length_mm: float,
                  diameter_mm: float, density: float, length_tol_mm: float, diameter_tol_mm: float,
                  gravity: float = STANDARD_GRAVITY) -> dict:
    """Young's modulus from alpha = w L^3 / (E I), w = rho g pi d^2 / 4, I = pi d^4 / 64, i.e.

        E = 16 rho g L^3 / (alpha d^2)    [Pa; L, d in m, rho in kg/m^3]

    with a first-order error budget: relative half-widths delta_alpha (from the 95 % interval,
    each side), 3 tol_L / L and 2 tol_d / d (the tolerances read as 95 % half-widths), combined in
    quadrature (independent errors). Returns young_modulus_pa, young_modulus_interval and
    error_budget (each source's share of the variance)."""
    for name, v in (("length", length_mm), ("diameter", diameter_mm), ("density", density)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
    if not (alpha > 0):
        raise ValueError(f"alpha must be > 0 to give a Young's modulus, got {alpha!r}")
    L, d = length_mm * 1e-3, diameter_mm * 1e-3
    E = 16.0 * density * gravity * L**3 / (alpha * d**2)
    a_lo, a_hi = alpha_interval
    up_a = alpha / max(a_lo, 1e-300) - 1.0  # E's upper side comes from alpha's lower end
    dn_a = 1.0 - alpha / a_hi
    dl = 3.0 * length_tol_mm / length_mm
    dd = 2.0 * diameter_tol_mm / diameter_mm
    up = math.sqrt(up_a**2 + dl**2 + dd**2)
    dn = math.sqrt(dn_a**2 + dl**2 + dd**2)
    da = 0.5 * (up_a + dn_a)
    total = da**2 + dl**2 + dd**2
    share = {"alpha": da**2 / total, "length": dl**2 / total, "diameter": dd**2 / total} if total > 0 \
        else {"alpha": 0.0, "length": 0.0, "diameter": 0.0}
    return {"young_modulus_pa": E, "young_modulus_interval": [E * max(1.0 - dn, 0.0), E * (1.0 + up)],
            "error_budget": share,
            "relative_uncertainty": {"alpha": da, "length": dl, "diameter": dd}}
