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
crossing S_min + t_nu(0.975)^2 S_min / nu, the F-test interval of nonlinear least squares with
nu = N / tau - P degrees of freedom: tau = 1 + 2 sum rho_j the integrated autocorrelation of the
residuals along the centreline (neighbouring pixels of a centreline do not err independently;
tau counts how many of them make one independent point, N / tau are independent), P the fitted
parameters (:func:`drod.fit.uncertainty.profile_threshold`), widened where needed to alpha +- t x the standard deviation of a block jackknife (10 stretches
of the centreline left out in turn), which also sees errors correlated over long stretches
(:mod:`drod.fit.uncertainty`; a profile point that fails counts inside, a failed block is listed:
status "interval_flagged").

Perspective: after the final fit the placement is refitted with the two projective parameters
(H) of :mod:`drod.fit.problem` (a camera pitched or yawed against the wall), kept when they
explain a significant and sizeable part of the misfit; ``FitResult.systematic`` says how much.

Statuses: :data:`FIT_STATUSES`, the one list. Order: the points must be one curve in order
(:func:`order_problem`); :meth:`Centreline.from_points` and :func:`read_centreline_csv` put
points in order where that is unambiguous (:func:`order_along_curve`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Callable

import numpy as np

from drod.blas import blas_threads
from drod.fit.problem import (ModelFailure, PieceModels, PlacementProblem, SolveFailure, bounds, coarse_alphas,
                              mad_sigma, sampler, solve)
from drod.fit.uncertainty import (autocorr_tau, block_refits, combine_interval, jackknife, piece_profiles,
                                  profile_interval, profile_threshold)
from drod.quantities import check_real

__all__ = ["FitParams", "Centreline", "Placement", "PieceFit", "FitResult", "fit_centreline",
           "read_centreline_csv", "young_modulus", "STANDARD_GRAVITY", "FIT_STATUSES", "FitError", "FitRefused",
           "FitFailed", "NeighbourFit", "NeighbourCheck", "neighbour_n"]

# m/s^2, the conventional value (CGPM 1901); local g differs by < 0.3 %
STANDARD_GRAVITY = 9.80665

# The fit's statuses, the one list (FitResult.status and FitError.status): status -> (success,
# meaning). A success is returned as a FitResult; a failure is raised as a FitError, which is a
# ValueError for a refusal of the input (exit 2 in the CLI) and a RuntimeError for a numerical
# failure (exit 1).
FIT_STATUSES = {
    "fitted": (True, "alpha, piece and interval from converged fits; every jackknife block refitted"),
    "interval_flagged": (True, "alpha and piece fitted; the interval crossed profile points with no stable "
                               "equilibrium or an unconverged placement (counted inside: widened, never "
                               "narrowed), jackknife blocks that failed (listed), or the residual has fewer "
                               "than two independent points per fitted parameter (mostly systematic)"),
    "bad_input": (False, "n <= 0, too few points, coincident points, a scale <= 0"),
    "unordered": (False, "the points are not one curve in order along the filament"),
    "no_equilibrium": (False, "the best fit misses the points (RMS, inliers) or no stable piece could be fitted"),
    "at_bound": (False, "the best fit needs the largest rotation, a scale on its bound or runs into the "
                        "search limit in alpha"),
    "not_converged": (False, "the final least squares did not converge within max_nfev"),
    "reference_failed": (False, "the reference continuation failed"),
}


class FitError(Exception):
    """A fit that gave no answer: ``status`` (a failure of :data:`FIT_STATUSES`), ``message``."""

    def __init__(self, status: str, message: str):
        if status not in FIT_STATUSES or FIT_STATUSES[status][0]:
            raise ValueError(f"not a failure status of the fit: {status!r}")
        super().__init__(message)
        self.status, self.message, self.success = status, message, False


class FitRefused(FitError, ValueError):
    """The input fits no equilibrium or is unusable (statuses bad_input, unordered,
    no_equilibrium, at_bound)."""


class FitFailed(FitError, RuntimeError):
    """A numerical failure (statuses not_converged, reference_failed)."""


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
    # ... or, for a centreline of known width (a photo's), max_rms_widths filament widths: the
    # photos' fits miss by 0.005-0.14 w (the hard benchmark: 0.05-1.5 px at 4-16 px); a fit
    # that misses by more than half a width follows something else (hard33's inverted twin,
    # a mirrored n = 4 coil fitted with 14 px RMS at 11 px)
    max_rms_widths: float = 0.5
    # ... unless the fit misses by at most max_rms_widths_camera widths and the camera's
    # perspective, fitted, brings it within max_rms_widths (a 2 % pitch displaces the frame's
    # edges by 1 % of their distance from the centre: 3 px, 0.6 w, on a 5 px filament 700 px
    # tall); a fit missing by more follows something else (hard33's inverted twin: 1.3 w)
    max_rms_widths_camera: float = 1.0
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
    # the coarse stages (ranking starts, the per-piece misfit pictures) stop at a relative change
    # of the cost or the parameters below coarse_tol (scipy's default 1e-8 spent 15-20 of the
    # 30 evaluations per start polishing digits that only rank starts; the refinement and the
    # final fit run to 1e-8 from the best starts)
    coarse_tol: float = 1e-4
    # order along the filament: the polyline through the points in their order must be at most
    # max_order_length_ratio x their Euclidean minimum spanning tree. Measured on digitised
    # centrelines (n = 0.5-3, alpha = 10-400, 2 px spacing): 1.00-1.19 in order with 0.5 px
    # noise, up to 2.07 with 4 px noise; sorted by x 23-260, shuffled 55-370
    max_order_length_ratio: float = 5.0
    # neighbouring n (scale fitted): another n "fits clearly better" when its inlier RMS is
    # below the given n's by this factor. Measured (scale fitted, 0.5 px noise): with the right
    # n, n -+ 1/2 fit 2.6-11x worse; n = 2 data (alpha = 15.3) fitted with n = 3 give 1.90 px,
    # with n = 2.5 1.31 px (1.45x better)
    n_better_factor: float = 1.2
    # perspective (H) of drod.fit.problem: after the final fit, the placement is refitted with
    # the two projective parameters of a pitched / yawed camera free (each within
    # +-max_perspective: a 10 % scale change from the data's centre to its edge, 5x the issue's
    # 2 % pitch); they are kept when they lower the misfit by more than perspective_chi2 sigma^2
    # tau (the chi-square of 2 degrees of freedom at 99.9 %: a level camera keeps the plain fit
    # but in 1 of 1000 photos)
    max_perspective: float = 0.1
    perspective_chi2: float = 13.815510557964274
    # ... and when they explain at least this share of the misfit S: a 2 % pitch explains 45-93 %
    # at 0.5 px noise (n = 1.5-3, alpha = 15-400), while the curvature bias of 2 px noise at 2 px
    # spacing on a level camera (n = 1.5, alpha = 400) passes the chi-square with 2.7 % and
    # would move alpha by 2.6 % (pitch and alpha are correlated there)
    perspective_min_explained: float = 0.2
    # ... and, about a photo's centre, when the camera's pitch or yaw (the scale at the frame's
    # top / right edge against its centre) is at least this (%): below it, ignoring the camera
    # moves alpha by < 0.2 % (the hard benchmark's 2 % pitch moved it 1.7 %: hard11's plain
    # fit), while on unpitched photos a perspective of 0.01-0.1 % passed both tests above,
    # absorbing the extraction's own misfit into the anisotropy it makes at the clamp, and moved
    # alpha by up to 0.13 % (hard14, whose interval then missed the truth)
    perspective_min_percent: float = 0.25
    # ... and when the block jackknife confirms it: the perspective refitted with each of
    # jackknife_blocks stretches of the centreline left out, its two parameters' Hotelling T^2
    # against their jackknife covariance above the F(2, K - 2) quantile at this level (K the
    # blocks refitted). A camera's perspective moves every stretch alike; an extraction's local
    # misfit absorbed by it moves with the stretch left out. Measured on the hard benchmark's
    # photos: a 2 % pitch gives T^2 = 2.6e4-8.3e5, while a yaw of 3 % fitted on a square camera
    # (a held-out photo, alpha 593.1 -> 579.1 for 590) gave 3.5 and one of 0.25 % 30; the
    # threshold at K = 10 is 41.6
    perspective_jackknife_level: float = 0.999
    # ... and an unordered set is put in order only when every point hangs off the tree's
    # longest path by at most order_spur_factor x the tree's median edge (noise of 2 px at 2 px
    # spacing makes spurs of ~1-2 edges; a crossing strand makes spurs of ~100)
    order_spur_factor: float = 5.0
    # a clamp given by the user (--clamp X,Y: the pixel where the filament leaves the clamp) holds
    # the fitted clamp within max(clamp_tol_px, the filament's measured width) of it in every
    # stage: a click on the clamp is good to a few pixels, and where the filament leaves a
    # sleeve is only defined to about its width
    clamp_tol_px: float = 5.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            check_real(f.name, getattr(self, f.name), low=0.0, prefix="FitParams.")


@dataclasses.dataclass(frozen=True, eq=False)
class Centreline:
    """Data: ``points`` (N, 2) image pixels (x right, y down), in order along the filament from
    one end to the other; ``segment`` (N,) int, the contiguous run each point belongs to (gaps,
    e.g. dropped crossings, separate runs). ``diameter_px``: the filament's width where measured
    (photo), else None."""

    points: np.ndarray
    segment: np.ndarray
    diameter_px: float | None = None
    # True when the points were put in order along the curve (Centreline.from_points, a CSV
    # whose points were not in order)
    reordered: bool = False

    def __post_init__(self):
        p = np.asarray(self.points, float)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"centreline points must have shape (N, 2), got {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError("centreline points must be finite numbers")
        if np.asarray(self.segment).shape != (p.shape[0],):
            raise ValueError("segment must have one entry per point")

    @classmethod
    def from_stretches(cls, stretches, diameter_px=None) -> "Centreline":
        """Stretches (each (K, 2), in order along the filament) joined, one segment each."""
        return cls(np.vstack(stretches), np.concatenate([np.full(len(q), i) for i, q in enumerate(stretches)]),
                   diameter_px)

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

    @classmethod
    def from_points(cls, points, *, params: "FitParams | None" = None, diameter_px=None) -> "Centreline":
        """Points along the filament in order, or in any order (sorted by x, shuffled) when the
        order along the curve is unambiguous (:func:`order_along_curve`; ``reordered`` is then
        True). Raises FitRefused (status "unordered") when the points are not in order and their
        order is ambiguous (a curve that crosses or passes close to itself)."""
        prm = params if params is not None else FitParams()
        p = np.asarray(points, float)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"centreline points must have shape (N, 2), got {p.shape}")
        why = order_problem(p, max_length_ratio=prm.max_order_length_ratio)
        if why is None:
            return cls.from_ordered(p, gap_factor=prm.gap_factor, diameter_px=diameter_px)
        order, why2 = order_along_curve(p, spur_factor=prm.order_spur_factor,
                                        max_length_ratio=prm.max_order_length_ratio)
        if order is None:
            raise FitRefused("unordered", f"the points are not in order along the filament ({why}) and cannot be "
                                          f"put in order: {why2}; give them in order from one end to the other")
        c = cls.from_ordered(p[order], gap_factor=prm.gap_factor, diameter_px=diameter_px)
        return dataclasses.replace(c, reordered=True)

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


def read_centreline_csv(path, *, gap_factor: float = 4.0, params: "FitParams | None" = None) -> Centreline:
    """A centreline CSV with header ``x,y`` (more columns allowed; a ``used`` column of 0/1, as
    drod fit writes, keeps only used points), image pixels, in order along the filament; points
    in another order (sorted by x, shuffled) are put in order where that is unambiguous
    (``reordered`` True), else FitRefused (status "unordered", naming the file)."""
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
    prm = dataclasses.replace(params if params is not None else FitParams(), gap_factor=gap_factor)
    try:
        return Centreline.from_points(np.array(pts, float).reshape(-1, 2), params=prm)
    except FitRefused as exc:
        raise FitRefused(exc.status, f"{path}: {exc.message}") from None


def _emst(points):
    """The Euclidean minimum spanning tree of points (N, 2): a scipy sparse matrix (N, N) of edge
    lengths (upper triangle), from the Delaunay triangulation (which holds every EMST edge).
    Duplicate points are joined by zero-length edges implicitly (they are merged first)."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import minimum_spanning_tree
    from scipy.spatial import Delaunay, QhullError

    try:
        tri = Delaunay(points, qhull_options="QJ")  # QJ: joggle collinear/duplicate points
    except (QhullError, ValueError):
        order = np.lexsort((points[:, 1], points[:, 0]))  # collinear: the line in order
        i, j = order[:-1], order[1:]
    else:
        s = tri.simplices
        i = np.concatenate([s[:, 0], s[:, 1], s[:, 2]])
        j = np.concatenate([s[:, 1], s[:, 2], s[:, 0]])
    a, b = np.minimum(i, j), np.maximum(i, j)
    key = np.unique(a.astype(np.int64) * len(points) + b)
    a, b = key // len(points), key % len(points)
    w = np.hypot(*(points[a] - points[b]).T) + 1e-12  # > 0: a zero weight is "no edge" to scipy
    g = coo_matrix((w, (a, b)), shape=(len(points), len(points))).tocsr()
    return minimum_spanning_tree(g)


def order_problem(points, *, max_length_ratio: float) -> str | None:
    """Why ``points`` (N, 2) are not in order along one curve, or None if they are: the polyline
    through them in the given order is longer than ``max_length_ratio`` x their Euclidean minimum
    spanning tree (the shortest network joining them, which follows the curve whatever the order;
    gaps are bridged by both). Points in order along a curve give a ratio near 1 (pixel noise adds
    the zig-zag of neighbouring points); sorted by x or shuffled, the polyline jumps between
    strands and the ratio is many times larger."""
    p = np.asarray(points, float)
    if len(p) < 3:
        return None
    ratio = _order_length_ratio(p)
    if ratio > max_length_ratio:
        return (f"the path through the points in their order is {ratio:.3g} times the length of the shortest "
                f"network joining them (at most {max_length_ratio:g} for a curve in order)")
    return None


def _order_length_ratio(p):
    poly = float(np.sum(np.hypot(*np.diff(p, axis=0).T)))
    tree = float(_emst(p).sum())
    return poly / max(tree, 1e-300)


def order_along_curve(points, *, spur_factor: float, max_length_ratio: float):
    """(order (N,) int, None) putting ``points`` (N, 2) in order along the curve when that order
    is unambiguous, else (None, why). The order is the longest path of the Euclidean minimum
    spanning tree (its two ends are the curve's ends); every other point must hang off that path
    by at most ``spur_factor`` x the tree's median edge (pixel noise makes such short spurs). A
    curve that crosses or touches itself, or has gaps where a strand passes close, makes long
    branches: its order is ambiguous."""
    from scipy.sparse.csgraph import dijkstra

    p = np.asarray(points, float)
    if len(p) < 3:
        return np.arange(len(p)), None
    t = _emst(p)
    edge = float(np.median(t.data)) if t.nnz else 0.0
    t = t + t.T
    d0 = dijkstra(t, indices=0)
    a = int(np.argmax(np.where(np.isfinite(d0), d0, -1.0)))
    da, pred = dijkstra(t, indices=a, return_predecessors=True)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1.0)))
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    path = np.array(path[::-1])
    # sources: the path node each point hangs from
    dist, _, src = dijkstra(t, indices=path, min_only=True, return_predecessors=True)
    spur = float(np.max(dist))
    if spur > spur_factor * max(edge, 1e-300):
        return None, (f"the points branch off one curve by up to {spur:.3g} px ({spur / max(edge, 1e-300):.3g} "
                      f"point spacings; a curve crossing or passing close to itself): its order is ambiguous")
    pos = np.empty(len(p))
    pos[path] = np.arange(len(path), dtype=float)
    where = pos[src] + 0.5 * dist / max(float(np.max(dist)), 1e-300)
    where[path] = np.arange(len(path), dtype=float)
    order = np.argsort(where, kind="stable")
    why = order_problem(p[order], max_length_ratio=max_length_ratio)
    if why is not None:
        return None, why
    return order, None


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
    index to (alphas (K,), rms_px (K,)) on the coarse grid (at most ``coarse_points`` inliers, each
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
    # "fitted" or "interval_flagged" (FIT_STATUSES), and one sentence
    status: str = "fitted"
    message: str = ""
    # profile points whose misfit is unknown (no stable equilibrium or an unconverged placement;
    # counted inside the interval), the jackknife blocks whose refit failed, and the refit alpha
    # of each block (NaN where failed)
    profile_failures: tuple = ()
    jackknife_failed: tuple = ()
    jackknife_alphas: tuple = ()
    # warm starts of the model's Newton rejected because they landed on an unstable state
    unstable_warm_starts: int = 0
    # how much of the residual is systematic: the perspective refit (see _perspective), JSON-able
    systematic: dict | None = None
    # the clamp the user gave ((x, y) px, y down) and the box half width (px) the fitted clamp
    # was held in, or None
    clamp_given: tuple | None = None
    clamp_tol_px: float | None = None
    # independent points among the inliers (N / tau) and the degrees of freedom of the profile
    # interval's noise estimate (N / tau - P; see drod.fit.uncertainty.profile_threshold)
    effective_points: float = math.nan
    interval_dof: float = math.nan

    @property
    def success(self) -> bool:
        return FIT_STATUSES[self.status][0]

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



def fit_centreline(centreline: Centreline, n, *, k_px_per_length: float | None = None,
                   params: FitParams | None = None, branch=None,
                   log: Callable[[str], None] | None = None, uncertainty: bool = True,
                   clamp_px=None, principal_px=None) -> FitResult:
    """Fit the reference model to ``centreline`` for windings ``n``.

    ``k_px_per_length``: pixels per filament length L, when known (pixel scale and L both given);
    None fits it. ``branch``: a drod.reference Branch of this n to reuse (its alpha_max bounds
    the search). ``uncertainty=False`` skips the interval, the jackknife and the per-piece
    profiles (the interval is then (alpha, alpha) and the status "fitted": for quick comparisons
    such as :func:`neighbour_n`). ``clamp_px``: (x, y) image pixels (y down) of the clamp, when
    the user knows it: the clamp is then the data end nearest it, and the fitted clamp stays
    within max(clamp_tol_px, the measured width) of it in every stage (the rotation, i.e. the
    clamp's tangent direction, is fitted there); a fit that wants it farther is refused
    (status "at_bound"). Returns a FitResult with ``success`` True (status "fitted" or
    "interval_flagged", see :data:`FIT_STATUSES`). ``principal_px``: (x, y) image pixels (y down)
    of the photo's centre, when the points come from a photo: a pitched camera's perspective is
    then fitted about it, and with the scale fixed, the scale is taken to hold at the clamp
    (without it, about the data's centre, the scale holding there). Raises :class:`FitRefused` (a ValueError) for
    unusable input or a curve that fits no stable equilibrium, :class:`FitFailed` (a
    RuntimeError) for a numerical failure. ``log(msg)`` receives progress lines.
    """
    # the dense solves here are ~100-300 wide: one BLAS thread is fastest (drod.blas)
    with blas_threads(1):
        return _fit_centreline(centreline, n, k_px_per_length=k_px_per_length, params=params,
                               branch=branch, log=log, uncertainty=uncertainty, clamp_px=clamp_px,
                               principal_px=principal_px)


def _clamp_box(clamp_px, centreline, prm):
    """((x, y) y-up px, half width px) the clamp must stay in, from the user's clamp pixel (y
    down), or None."""
    if clamp_px is None:
        return None
    try:
        cx, cy = (float(v) for v in clamp_px)
    except (TypeError, ValueError):
        raise FitRefused("bad_input", f"the clamp must be two numbers (x, y) in pixels, got {clamp_px!r}") from None
    if not (math.isfinite(cx) and math.isfinite(cy)):
        raise FitRefused("bad_input", f"the clamp must be finite pixels, got {clamp_px!r}")
    d = centreline.diameter_px
    tol = max(prm.clamp_tol_px, float(d) if d is not None and math.isfinite(d) else 0.0)
    return ((cx, -cy), tol)


def _fit_centreline(centreline, n, *, k_px_per_length, params, branch, log, uncertainty, clamp_px=None,
                    principal_px=None):
    t_start = time.perf_counter()
    prm = params if params is not None else FitParams()
    say = log if log is not None else (lambda msg: None)
    if isinstance(n, bool) or not isinstance(n, (int, float, np.integer, np.floating)) \
            or not math.isfinite(float(n)) or float(n) <= 0:
        raise FitRefused("bad_input", f"n (number of windings) must be a finite number > 0, got {n!r}")
    n = float(n)
    pts = np.asarray(centreline.points, float)
    if len(pts) < prm.min_points:
        raise FitRefused("bad_input", f"too few centreline points: {len(pts)} (at least {prm.min_points} needed)")
    span = float(np.max(np.ptp(pts, axis=0)))
    if span <= 0:
        raise FitRefused("bad_input", "the centreline points all coincide")
    if k_px_per_length is not None and not (math.isfinite(k_px_per_length) and k_px_per_length > 0):
        raise FitRefused("bad_input", f"pixels per length must be > 0, got {k_px_per_length!r}")
    why = order_problem(pts, max_length_ratio=prm.max_order_length_ratio)
    if why is not None:
        raise FitRefused("unordered", f"the centreline is not one curve in order along the filament: {why} "
                                      "(give the points in order from one end to the other; "
                                      "Centreline.from_points orders them where the order is unambiguous)")
    p_up = np.stack([pts[:, 0], -pts[:, 1]], axis=1)
    seg = np.asarray(centreline.segment)
    k0 = k_px_per_length if k_px_per_length is not None else max(centreline.path_length, span)
    box = _clamp_box(clamp_px, centreline, prm)

    alpha_window = None  # the search's first window, unless a final fit ran into its end
    while True:
        branch, best, pieces, models_by_piece, problems = _search(n, branch, p_up, k0, k_px_per_length, prm,
                                                                  say, box, alpha_max=alpha_window)
        final = _final_fit(n, best, models_by_piece[best.piece], problems[best.piece], p_up, k0,
                           k_px_per_length, prm, say, box, width_px=centreline.diameter_px)
        prob, x, used, cost, n_used, placement = (final[k] for k in ("prob", "x", "used", "cost", "n_used",
                                                                       "placement"))
        prob, x, cost, systematic = _perspective(prob, x, cost, lambda r, n_par: (
            float(r @ r) / max(n_used - n_par, 1) * autocorr_tau(r, seg[used], prm.max_lag)), prm, say,
            centre_px=principal_px)
        if final["too_far"] is not None:
            # the square camera's fit missed by more than max_rms_widths: refused, unless the
            # camera's perspective was fitted (all of _perspective's tests passed) and the fit
            # with it is within the limit (held14 fresh02, 2 % pitch: 3.1 px, 0.59 w, square)
            rms_p = math.sqrt(cost / n_used)
            if prob.perspective is None or rms_p > prm.max_rms_widths * centreline.diameter_px:
                raise final["too_far"]
            say(f"the square camera's fit missed the points by {math.sqrt(final['cost'] / n_used):.3g} px RMS, over "
                f"{prm.max_rms_widths:g} filament widths; with the camera's perspective {rms_p:.3g} px")
        # the search's best sat below the branch's computed end, but the final fit (its inliers, a
        # camera's perspective) may run into it: the end of the computed branch is no optimum,
        # so the branch is extended and everything fitted again (held-out fresh22, a pitched
        # camera: the plain fit at 486.7, the perspective's at the branch's end 504.0, truth 520)
        if _at_branch_top(branch, best.piece, float(x[0]), prm) and branch.alpha_max < prm.alpha_cap:
            alpha_window = min(2.0 * branch.alpha_max, prm.alpha_cap)
            say(f"the final fit reached the branch's end (alpha = {float(x[0]):.6g}): the branch extended to "
                f"{alpha_window:g}")
            branch = None
            continue
        break
    # residuals in data order along the centreline (for the autocorrelation)
    r_used, _, s_used, mdl = prob.evaluate(x)
    sigma2 = cost / max(n_used - x.size, 1)
    tau = autocorr_tau(r_used, seg[used], prm.max_lag)
    alpha_fit = float(x[0])
    rms = math.sqrt(cost / n_used)
    threshold, nu, n_eff = profile_threshold(cost, n_used, x.size, tau)
    say(f"best: piece {best.piece}, alpha = {alpha_fit:.6g}, rms = {rms:.3g} px, tau = {tau:.3g}")
    models = models_by_piece[best.piece]

    status, notes = "fitted", []
    if uncertainty:
        prof = profile_interval(prob, x, cost, threshold, prm)
        jack = jackknife(prob, x, s_used, prm)
        interval = combine_interval(alpha_fit, prof, jack, models.lo, models.hi)
        if prof.failures:
            notes.append(f"{len(prof.failures)} profile point(s) had no stable equilibrium or an unconverged "
                         f"placement (alpha = {', '.join(f'{a:.5g}' for a in prof.failures[:4])}"
                         f"{', ...' if len(prof.failures) > 4 else ''}; counted inside the interval)")
        if jack.failed:
            notes.append(f"jackknife block(s) {', '.join(str(b) for b in jack.failed)} of {prm.jackknife_blocks} "
                         "failed to refit" + (" (fewer than 3 left: profile interval only)"
                                              if not math.isfinite(jack.sd) else ""))
        if nu <= x.size:
            # fewer than two independent points per fitted parameter: the residual is one
            # systematic pattern more than noise, and the t quantile of so few degrees of
            # freedom makes the interval wide; say so rather than let it pass as noise
            notes.append(f"only {n_eff:.3g} independent points along the centreline (tau = {tau:.3g}) for "
                         f"{x.size} parameters: the misfit is mostly systematic and the interval is wide")
        if notes:
            status = "interval_flagged"
        profiles = piece_profiles(pieces, models_by_piece, p_up[used], k0, k_px_per_length, prm,
                                  best_piece=best.piece, best_points=prof.points, n_used=n_used,
                                  pack=lambda pf: _pack(pf, k_px_per_length), clamp_box=box)
        pts_sorted = sorted(prof.points)
        interval_profile = (np.array(pts_sorted), np.sqrt(np.array([prof.points[a] for a in pts_sorted]) / n_used))
        at_fold, prof_iv, jack_sd = prof.at_fold, prof.interval, jack.sd
        failures, jfailed, jalphas = prof.failures, jack.failed, jack.alphas
    else:
        interval = prof_iv = (alpha_fit, alpha_fit)
        at_fold, jack_sd, profiles = (False, False), math.nan, {}
        interval_profile = (np.array([alpha_fit]), np.array([rms]))
        failures, jfailed, jalphas = (), (), ()
        notes.append("no interval computed (uncertainty=False)")

    # every point's residual and foot at the final placement (used or not)
    prob_all = problems[best.piece].with_perspective(prob.perspective)
    placement = _placement(prob, x, best)
    x_all = _pack_values(alpha_fit, placement, k_px_per_length)
    if prob.perspective is not None:
        x_all = np.concatenate([x_all, x[-2:]])
    r_all, _, s_all, _ = prob_all.evaluate(x_all)
    message = (f"piece {best.piece}, alpha = {alpha_fit:.6g}, rms {rms:.3g} px"
               + ("; " + "; ".join(notes) if notes else ""))
    return FitResult(n=n, alpha=alpha_fit, alpha_interval=interval, interval_at_fold=at_fold,
                     profile_interval=prof_iv, jackknife_sd=jack_sd,
                     piece=best.piece, placement=placement, solution=mdl.sol, centreline=centreline,
                     residual_px=r_all, used=used, s_foot=s_all, rms_px=rms, sigma_px=math.sqrt(sigma2),
                     tau=tau, pieces=pieces, profile=profiles, interval_profile=interval_profile,
                     profile_threshold_rms_px=math.sqrt((cost + threshold) / n_used),
                     alpha_search_max=float(branch.alpha_max), scale_given=k_px_per_length is not None,
                     wall_s=time.perf_counter() - t_start, status=status, message=message,
                     profile_failures=failures, jackknife_failed=jfailed, jackknife_alphas=jalphas,
                     unstable_warm_starts=sum(m.unstable_warm_starts for m in models_by_piece.values()),
                     systematic=systematic,
                     clamp_given=None if box is None else (float(box[0][0]), float(-box[0][1])),
                     effective_points=float(n_eff), interval_dof=float(nu),
                     clamp_tol_px=None if box is None else float(box[1]))


def _placement(prob, x, best) -> Placement:
    _, phi, cx, cy, k = prob.unpack(x)
    return Placement(phi=float(phi), c_up=(float(cx), float(cy)), k=float(k), sigma=best.placement.sigma,
                     clamp_first=best.placement.clamp_first)


def _perspective(prob, x, cost, noise2, prm, say, centre_px=None):
    """The final fit refitted with the perspective (H) of a pitched or yawed camera free. Returns
    (problem, x, cost, systematic): the perspective problem and its optimum when it lowers the
    misfit S by more than perspective_chi2 x sigma^2 tau of the perspective fit's residuals
    (``noise2(r, n_par)``, px^2: the noise is estimated under the larger model, as an F-test
    does, since a systematic misfit left in the plain fit's residuals inflates both sigma and
    tau), else the plain ones;
    ``systematic`` (JSON-able) says how much of the residual is the camera's: pitch_percent /
    yaw_percent the photo's scale at the data's top / right edge relative to its centre, - 1 (%;
    the bottom / left edge has about minus that), with ``centre_px`` (the photo's centre, y down:
    (H) is then about it, and with the scale fixed the scale holds at the clamp) also
    camera_pitch_percent / camera_yaw_percent, the same at the photo's edges against its centre
    (a camera's own pitch, kept only from perspective_min_percent up), explained_fraction the share of S the perspective explains, significant,
    alpha_plain / alpha_perspective, and a message."""
    p = prob.p
    lo_b, hi_b = p.min(axis=0), p.max(axis=0)
    h = 0.5 * float(np.max(hi_b - lo_b))
    if centre_px is None:  # a camera pitched about the data's centre
        centre = 0.5 * (lo_b + hi_b)
        persp = ((float(centre[0]), float(centre[1])), h)
    else:
        # about the photo's centre (the principal point), and with the scale fixed, the given
        # scale held at the clamp ((A) of drod.fit.problem: where it is measured); centred on
        # the data's middle with the scale held there, a 2 % pitch left alpha 1.5 % off and
        # its interval missing the truth (hard11 of the hard benchmark)
        persp = ((float(centre_px[0]), -float(centre_px[1])), h)
        if prob.k_fixed is not None:
            _, _, ccx, ccy, _ = prob.unpack(x)
            persp = persp + ((float(ccx), float(ccy)),)
    pprob = prob.with_perspective(persp)
    lo, hi = bounds(pprob, prob.models)
    out = {"perspective_fitted": False, "alpha_plain": float(x[0])}
    try:
        res = solve(pprob, np.concatenate([x, [0.0, 0.0]]), lower=lo, upper=hi, loss="linear", f_scale=1.0,
                    max_nfev=prm.max_nfev, converged=True)
    except (ModelFailure, SolveFailure) as exc:
        out.update({"pitch_percent": None, "yaw_percent": None, "explained_fraction": None, "significant": None,
                    "alpha_perspective": None,
                    "message": f"the perspective refit failed ({exc}): the plain fit is kept"})
        return prob, x, cost, out
    cost_p = float(2.0 * res.cost)
    gx, gy = pprob.perspective_of(res.x)
    # the photo's scale at the data's top (right) edge relative to its centre, - 1, in %: the
    # correction (H) shrinks what the camera enlarged, so the camera's is minus g's
    half = 0.5 * (hi_b - lo_b)
    pitch, yaw = -100.0 * gy * half[1] / h, -100.0 * gx * half[0] / h
    drop = cost - cost_p
    significant = bool(drop > prm.perspective_chi2 * noise2(pprob.fun(res.x), res.x.size))
    explained = drop / cost if cost > 0 else 0.0
    use = significant and explained >= prm.perspective_min_explained
    camera = None
    if centre_px is not None:  # the camera's own pitch and yaw: at the frame's edges (%)
        camera = (-100.0 * gy * (float(centre_px[1]) + 0.5) / h, -100.0 * gx * (float(centre_px[0]) + 0.5) / h)
        small = max(abs(camera[0]), abs(camera[1])) < prm.perspective_min_percent
        out.update({"camera_pitch_percent": camera[0], "camera_yaw_percent": camera[1]})
    else:
        small = False
    use = use and not small
    confirmed = None
    if use:  # the third test, only where the first two pass (10 more refits)
        t2, t2_max = _perspective_jackknife(pprob, res.x, prm)
        confirmed = bool(t2 > t2_max)
        out.update({"jackknife_t2": t2, "jackknife_t2_threshold": t2_max})
        use = confirmed
    out.update({"pitch_percent": pitch, "yaw_percent": yaw, "explained_fraction": explained,
                "significant": significant, "alpha_perspective": float(res.x[0]), "perspective_fitted": use})
    if use:
        where = ("the photo's top / right edge against its centre" if camera is not None
                 else "the data's top / right edge against their centre")
        tp, ty = camera if camera is not None else (pitch, yaw)
        out["message"] = (f"{100 * explained:.0f} % of the misfit is a camera not square to the wall (scale "
                          f"{tp:+.2g} % / {ty:+.2g} % at {where}): fitted and "
                          f"corrected (alpha {x[0]:.5g} -> {res.x[0]:.5g}); re-take the photo with the camera "
                          "square to the wall for a better one")
        say(out["message"])
        return pprob, res.x, cost_p, out
    why = ("not significant against the noise" if not significant
           else f"below {100 * prm.perspective_min_explained:g} %" if explained < prm.perspective_min_explained
           else (f"not confirmed by the block jackknife: T^2 = {out['jackknife_t2']:.3g} against "
                 f"{out['jackknife_t2_threshold']:.3g}, it moves with the stretch of centreline left out")
           if confirmed is False
           else f"a camera pitch / yaw of {camera[0]:+.2g} / {camera[1]:+.2g} % at the frame's edges, under the "
                f"{prm.perspective_min_percent:g} % that would move alpha by 0.2 %")
    out["message"] = (f"no perspective fitted: a scale {pitch:+.2g} % at the top, {yaw:+.2g} % at the right "
                      f"would explain {100 * explained:.2g} % of the misfit ({why}): the plain fit is kept")
    return prob, x, cost, out


def _perspective_jackknife(pprob, x, prm) -> tuple[float, float]:
    """(T^2, its threshold) of the perspective parameters of ``pprob`` at its optimum ``x``:
    refitted with each of jackknife_blocks stretches of the points (in model arclength order)
    left out, T^2 = g' C^-1 g with C the jackknife covariance of g over the K refits, the
    threshold Hotelling's at perspective_jackknife_level for K - 1 degrees of freedom (NaN, inf
    with fewer than 4 refits: not confirmed)."""
    from scipy.special import fdtri

    _, _, s_used, _ = pprob.evaluate(x)
    gs = [pprob.perspective_of(xj) for xj in block_refits(pprob, x, s_used, prm) if xj is not None]
    kb = len(gs)
    if kb < 4:
        return math.nan, math.inf
    gs = np.array(gs)
    dev = gs - gs.mean(axis=0)
    cov = (kb - 1) / kb * dev.T @ dev
    g = np.array(pprob.perspective_of(x))
    try:
        t2 = float(g @ np.linalg.solve(cov, g))
    except np.linalg.LinAlgError:
        return math.nan, math.inf
    t2_max = float(fdtri(2, kb - 2, prm.perspective_jackknife_level)) * 2.0 * (kb - 1) / (kb - 2)
    return t2, t2_max


@dataclasses.dataclass(frozen=True)
class NeighbourFit:
    """The fit of the same centreline at another ``n``: ``status`` (FIT_STATUSES), its alpha,
    stable piece and inlier RMS (px; NaN / -1 when it failed), ``message``."""

    n: float
    status: str
    alpha: float
    piece: int
    rms_px: float
    message: str


@dataclasses.dataclass(frozen=True)
class NeighbourCheck:
    """The given ``n``'s fit against its neighbours: ``rms_px`` the given n's inlier RMS,
    ``fits`` one NeighbourFit per neighbour, ``better_n`` the neighbour that fits clearly better
    (RMS below rms_px / n_better_factor; the best such) or None, ``message`` one sentence."""

    n: float
    rms_px: float
    fits: tuple[NeighbourFit, ...]
    better_n: float | None
    message: str

    def to_json(self) -> dict:
        return {"n": self.n, "rms_residual_px": self.rms_px, "better_n": self.better_n, "message": self.message,
                "fits": [dataclasses.asdict(f) for f in self.fits]}


def neighbour_n(centreline: Centreline, result: FitResult, *, k_px_per_length: float | None = None,
                params: FitParams | None = None, offsets=(-0.5, 0.5),
                log: Callable[[str], None] | None = None) -> NeighbourCheck:
    """Fit ``centreline`` again at n + each of ``offsets`` (n - 1/2 and n + 1/2; offsets that
    leave n <= 0 are skipped) without the interval, and say whether one fits clearly better than
    ``result`` (the fit at the given n). With the scale fitted a wrong n still finds a plausible
    alpha (a coil of more windings, drawn larger, at a larger load), so only the misfit tells."""
    prm = params if params is not None else FitParams()
    say = log if log is not None else (lambda msg: None)
    fits = []
    for off in offsets:
        m = result.n + off
        if m <= 0:
            continue
        say(f"neighbouring n = {m:g}")
        try:
            r = fit_centreline(centreline, m, k_px_per_length=k_px_per_length, params=prm, uncertainty=False,
                               clamp_px=result.clamp_given)
        except FitError as exc:
            fits.append(NeighbourFit(n=m, status=exc.status, alpha=math.nan, piece=-1, rms_px=math.nan,
                                     message=exc.message))
            continue
        fits.append(NeighbourFit(n=m, status=r.status, alpha=r.alpha, piece=r.piece, rms_px=r.rms_px,
                                 message=r.message))
    better = [f for f in fits if math.isfinite(f.rms_px) and f.rms_px * prm.n_better_factor < result.rms_px]
    best = min(better, key=lambda f: f.rms_px) if better else None
    if best is not None:
        # the misfit need not fall monotonically towards the true n (n = 2 data fitted at
        # n = 2.5, 3, 3.5: 1.31, 1.90, 1.24 px), so no direction is suggested
        msg = (f"n = {best.n:g} fits clearly better than the given n = {result.n:g} (RMS "
               + ", ".join(f"{f.rms_px:.3g} px at n = {f.n:g}" for f in sorted(better, key=lambda f: f.rms_px))
               + f" against {result.rms_px:.3g} px): the given n is probably wrong; check it")
    else:
        parts = ", ".join(f"n = {f.n:g}: " + (f"{f.rms_px:.3g} px" if math.isfinite(f.rms_px) else f.status)
                          for f in fits)
        msg = f"the given n = {result.n:g} fits best ({result.rms_px:.3g} px; {parts})"
    return NeighbourCheck(n=result.n, rms_px=result.rms_px, fits=tuple(fits),
                          better_n=None if best is None else best.n, message=msg)


def _at_branch_top(branch, piece, alpha, prm) -> bool:
    """A fit at ``alpha`` on ``piece`` sits at the computed branch's end, not at a fold: within
    edge_fraction of the top piece's upper end when that piece has no upper fold."""
    top = branch.stable_pieces[-1]
    return piece == top.index and top.upper_fold is None and alpha >= (1 - prm.edge_fraction) * top.alpha_max


def first_window(n, prm: FitParams | None = None) -> float:
    """The point fit's first search window (its branch's alpha_max):
    max(alpha_floor, 1.25 default_alpha_max(n))."""
    from drod.reference import default_alpha_max

    prm = prm if prm is not None else FitParams()
    return max(prm.alpha_floor, 1.25 * default_alpha_max(float(n)))


def _search(n, branch, p_up, k0, k_fixed, prm, say, box=None, alpha_max=None):
    """Every stable piece searched on a branch that reaches past the best fit (doubling
    alpha_max while the best fit sits at its top): (branch, best PieceFit, pieces, models by
    piece, the all-points problem by piece). ``alpha_max``: the first window (None: ``branch``'s,
    else :func:`first_window`)."""
    from drod.reference import compute_branch

    if alpha_max is None:
        alpha_max = branch.alpha_max if branch is not None else first_window(n, prm)
    while True:
        if branch is None or branch.alpha_max < alpha_max:
            say(f"reference branch n = {n:g} up to alpha = {alpha_max:g}")
            branch = cached_branch(n, alpha_max, compute_branch)
            if not branch.success:
                raise FitFailed("reference_failed", f"reference continuation failed for n = {n:g}: {branch.message}")
        best, pieces, models_by_piece, problems = _fit_on_branch(branch, p_up, k0, k_fixed, prm, say, box)
        at_top = _at_branch_top(branch, best.piece, best.alpha, prm)
        if at_top and alpha_max < prm.alpha_cap:
            alpha_max = min(2.0 * alpha_max, prm.alpha_cap)
            branch = None
            continue
        break
    if at_top:
        raise FitRefused("at_bound", f"the centreline fits no equilibrium of n = {n:g} up to alpha = {alpha_max:g} "
                                     f"(the best fit runs into the search limit)")
    return branch, best, pieces, models_by_piece, problems


# the last few reference branches, by (n, alpha_max): a series of photos of one n, the
# neighbouring-n check of a series, or a refit of the same photo reuse them instead of
# recomputing (0.1-0.4 s each). A Branch is immutable; each holds ~K (M+1) floats (~1-2 MB)
_BRANCHES: dict = {}
_BRANCH_CACHE_SIZE = 6


def cached_branch(n, alpha_max, compute_branch):
    """The reference branch of ``n`` up to ``alpha_max`` (``compute_branch(n, alpha_max=...)``),
    from the cache of the last few when there (a failure is returned, never cached)."""
    key = (float(n), float(alpha_max))
    hit = _BRANCHES.pop(key, None)
    if hit is None:
        hit = compute_branch(n, alpha_max=alpha_max)
        if not hit.success:
            return hit  # a failure is reported, never cached
    _BRANCHES[key] = hit  # most recently used last
    while len(_BRANCHES) > _BRANCH_CACHE_SIZE:
        _BRANCHES.pop(next(iter(_BRANCHES)))
    return hit


def _final_fit(n, best, models, prob_all, p_up, k0, k_fixed, prm, say, box=None, width_px=None):
    """Inliers of the best piece's fit, refitted by plain least squares to convergence; the
    refusals of a fit that misses. Returns a dict: prob (inliers, alpha free), x, used (N,),
    cost (px^2), n_used, placement, and too_far: the refusal of a fit that misses by more than
    max_rms_widths but less than max_rms_widths_camera (the caller raises it unless the
    camera's perspective accounts for the misfit), else None."""
    x = _pack(best, k_fixed)
    r, _, _, _ = prob_all.evaluate(x)
    sig = mad_sigma(r)
    used = np.abs(r) <= max(prm.reject_mad * sig, prm.reject_floor)
    if used.mean() < prm.min_inlier_fraction or not np.any(used):
        raise FitRefused("no_equilibrium", f"the centreline fits no equilibrium of n = {n:g}: only "
                                           f"{100 * used.mean():.0f} % of the points lie near the best model "
                                           f"(alpha = {best.alpha:.4g})")
    prob = PlacementProblem(p_up[used], best.placement.sigma, models=models, k_guess=k0, k=k_fixed, clamp_box=box)
    lo, hi = bounds(prob, models)
    try:
        sol_ls = solve(prob, x, lower=lo, upper=hi, loss="linear", f_scale=1.0, max_nfev=prm.max_nfev,
                       converged=True)
    except SolveFailure as exc:
        raise FitFailed("not_converged", f"the final fit (piece {best.piece}, alpha near {best.alpha:.4g}) did "
                                         f"not converge: {exc}") from None
    except ModelFailure as exc:
        raise FitFailed("not_converged", f"the final fit (piece {best.piece}) left the piece's solutions: "
                                         f"{exc}") from None
    x = sol_ls.x
    r_used = prob.fun(x)
    n_used = int(used.sum())
    cost = float(r_used @ r_used)
    rms = math.sqrt(cost / n_used)
    if rms > prm.max_rms_fraction * best.placement.k:
        raise FitRefused("no_equilibrium", f"the centreline fits no equilibrium of n = {n:g}: the best fit (piece "
                                           f"{best.piece}, alpha = {best.alpha:.4g}) misses the points by "
                                           f"{rms:.3g} px RMS, {100 * rms / best.placement.k:.2g} % of the filament "
                                           f"length (limit {100 * prm.max_rms_fraction:g} %)")
    too_far = None
    if width_px is not None and math.isfinite(width_px) and width_px > 0 and rms > prm.max_rms_widths * width_px:
        too_far = FitRefused("no_equilibrium", f"the centreline fits no equilibrium of n = {n:g}: the best fit (piece "
                                               f"{best.piece}, alpha = {best.alpha:.4g}) misses the points by "
                                               f"{rms:.3g} px RMS, {rms / width_px:.2g} filament widths (limit "
                                               f"{prm.max_rms_widths:g})")
        if rms > prm.max_rms_widths_camera * width_px:
            raise too_far
    alpha_fit, phi, cx, cy, k = prob.unpack(x)
    if abs(phi) >= prob.max_rotation * (1 - 1e-6):
        raise FitRefused("at_bound", f"the centreline fits no equilibrium of n = {n:g}: the best fit (piece "
                                     f"{best.piece}, alpha = {alpha_fit:.4g}) needs the largest rotation allowed, "
                                     f"{prm.max_rotation_deg:g} degrees (a level camera is within a few)")
    if box is not None and max(abs(cx - box[0][0]), abs(cy - box[0][1])) >= box[1] * (1 - 1e-6):
        raise FitRefused("at_bound", f"the centreline fits no equilibrium of n = {n:g} with its clamp within "
                                     f"{box[1]:.3g} px of the clamp given at ({box[0][0]:.1f}, {-box[0][1]:.1f}) px: "
                                     f"the best fit (piece {best.piece}, alpha = {alpha_fit:.4g}) runs into that "
                                     "limit (check the clamp's pixel)")
    if k_fixed is None and not (prob.logk_range[0] + 1e-6 < math.log(k) < prob.logk_range[1] - 1e-6):
        raise FitRefused("at_bound", f"the centreline fits no equilibrium of n = {n:g}: the best fit's size "
                                     f"({k:.4g} px per length) ends on its bound, {prm.scale_below:g}x below to "
                                     f"{prm.scale_above:g}x above the data's path length")
    placement = Placement(phi=float(phi), c_up=(float(cx), float(cy)), k=float(k),
                          sigma=best.placement.sigma, clamp_first=best.placement.clamp_first)
    return {"prob": prob, "x": x, "used": used, "cost": cost, "n_used": n_used, "placement": placement,
            "too_far": too_far}



def _pack(pf: PieceFit, k_fixed):
    return _pack_values(pf.alpha, pf.placement, k_fixed)


def _pack_values(alpha, pl: Placement, k_fixed):
    x = [alpha, pl.phi, pl.c_up[0], pl.c_up[1]]
    if k_fixed is None:
        x.append(math.log(pl.k))
    return np.array(x, float)


def _initial_placements(p_up, k0, k_fixed, lead_px, box=None):
    """Start placements: the clamp at either end of the data (with a clamp given, ``box``: at
    the given clamp, the end nearest it), no rotation, the mirror sigma from the direction the
    data leave that end in (the clamp tangent is horizontal, +x for sigma = 1): the first points
    within ``lead_px`` of the end."""
    out = []
    ends = (True, False)
    if box is not None:
        g = np.asarray(box[0])
        ends = (bool(np.hypot(*(p_up[0] - g)) <= np.hypot(*(p_up[-1] - g))),)
    for clamp_first in ends:
        q = p_up if clamp_first else p_up[::-1]
        c = q[0] if box is None else np.asarray(box[0], float)
        # the leading run of points within lead_px of the end, not every such point: a stray
        # piece near the clamp listed later (a sleeve's shadow edge appended after the filament,
        # dev02 of the photo development set) gave the mirror from its own direction
        beyond = np.flatnonzero(np.hypot(*(q - c).T) > lead_px)
        j = int(beyond[0]) - 1 if beyond.size else len(q) - 1
        j = max(j, min(1, len(q) - 1))
        # a data set that leaves its end vertically gives no hint: try both mirrors
        dx = q[j, 0] - c[0]
        sigmas = (1, -1) if abs(dx) < 0.3 * np.hypot(*(q[j] - c)) else ((1,) if dx > 0 else (-1,))
        for sigma in sigmas:
            out.append(Placement(phi=0.0, c_up=(float(c[0]), float(c[1])),
                                 k=float(k_fixed if k_fixed is not None else k0), sigma=sigma,
                                 clamp_first=clamp_first))
    return out


def _fit_on_branch(branch, p_up, k0, k_fixed, prm: FitParams, say, box=None):
    smp = sampler(branch.grid, prm.samples)
    step = max(1, int(math.ceil(len(p_up) / prm.coarse_points)))
    p_coarse = p_up[::step]
    p_search = p_up[::max(1, int(math.ceil(len(p_up) / prm.search_points)))]
    starts = _initial_placements(p_up, k0, k_fixed, prm.lead_fraction * k0, box)
    models_by_piece, problems, pieces = {}, {}, []
    for piece in branch.stable_pieces:
        models = PieceModels(branch, piece, prm, smp)
        models_by_piece[piece.index] = models
        # coarse: placement fitted at each grid alpha, for every start (a small budget: the
        # coarse stage ranks starts, an unconverged placement is accepted)
        coarse = []
        for pl in starts:
            prob = PlacementProblem(p_coarse, pl.sigma, models=models, k_guess=k0, k=k_fixed,
                                    clamp_box=(pl.c_up, prm.clamp_box_fraction * k0) if box is None else box)
            x_start = _pack_values(0.0, pl, k_fixed)[1:]
            for a in coarse_alphas(models, prm):
                pa = prob.at_alpha(a)
                lo, hi = bounds(pa, models)
                try:
                    res = solve(pa, x_start, lower=lo, upper=hi, loss="soft_l1",
                                f_scale=prm.coarse_loss_fraction * k0, max_nfev=prm.max_nfev_coarse,
                                converged=False, tol=prm.coarse_tol)
                except ModelFailure:
                    continue
                coarse.append((res.cost, a, res.x.copy(), pl))
        if not coarse:
            continue
        # refine the best `refine_starts` coarse points (distinct alphas), alpha free, robust
        # loss; then once more at the MAD scale; keep the best (the final fit of the best piece
        # converges from here and is checked; another piece's result only ranks it)
        coarse.sort(key=lambda c: c[0])
        picked = []
        for c in coarse:
            if all(c[1] != p[1] for p in picked):
                picked.append(c)
            if len(picked) == prm.refine_starts:
                break
        best = None
        for _, a, xp, pl in picked:
            prob = PlacementProblem(p_search, pl.sigma, models=models, k_guess=k0, k=k_fixed, clamp_box=box)
            lo, hi = bounds(prob, models)
            x0 = np.concatenate([[a], xp])
            try:
                res = solve(prob, x0, lower=lo, upper=hi, loss="soft_l1", f_scale=prm.loss_scale_px,
                            max_nfev=prm.max_nfev, converged=False)
                r = prob.fun(res.x)
                fs = max(prm.loss_scale_mad * mad_sigma(r), prm.loss_scale_floor)
                res = solve(prob, res.x, lower=lo, upper=hi, loss="soft_l1", f_scale=fs, max_nfev=prm.max_nfev,
                            converged=False)
            except ModelFailure:
                continue
            r = prob.fun(res.x)
            score = float(np.sum(2.0 * (np.sqrt(1.0 + (r / prm.loss_scale_px) ** 2) - 1.0)))
            if best is None or score < best[0]:
                best = (score, res, pl)
        if best is None:
            continue
        _, res, pl = best
        prob = PlacementProblem(p_up, pl.sigma, models=models, k_guess=k0, k=k_fixed, clamp_box=box)
        r = prob.fun(res.x)
        sig = mad_sigma(r)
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
        raise FitRefused("no_equilibrium", "the centreline fits no stable equilibrium (no piece could be fitted)")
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
