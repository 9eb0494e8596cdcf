"""The fit's uncertainty: the profile interval of alpha, the block jackknife, and the misfit
profile of every stable piece (for profile.png). Each works on the final fit of
:mod:`drod.fit.fit` through :mod:`drod.fit.problem`.

Failures are never read as information. A profile point where the model has no stable
equilibrium (:class:`~drod.fit.problem.ModelFailure`) or the placement's least squares did not
converge (:class:`~drod.fit.problem.SolveFailure`) has an unknown misfit: it is counted as
*inside* the interval, so a failure can only widen the interval (up to the piece's end), never
narrow it, and it is listed in ``ProfileInterval.failures``. A jackknife block whose refit fails is
listed in ``Jackknife.failed`` (its alpha is NaN); the standard deviation comes from the others.
The fit reports either as status "interval_flagged".
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drod.fit.problem import ModelFailure, PlacementProblem, SolveFailure, bounds, coarse_alphas, solve

__all__ = ["CHI2_1_95", "ProfileInterval", "Jackknife", "block_refits", "autocorr_tau", "profile_threshold",
           "profile_interval", "jackknife", "combine_interval", "piece_profiles"]

# chi-square quantile, 1 degree of freedom, 95 %
CHI2_1_95 = 3.841458820694124


@dataclasses.dataclass(frozen=True)
class ProfileInterval:
    """The profile interval of alpha: ``interval`` (lo, hi); ``at_fold`` (lo, hi) True where the
    edge is the piece's end (no crossing before it); ``points`` {alpha: S} the misfit sum of
    squares (px^2) at each converged profile point; ``failures`` the alphas whose misfit is
    unknown (counted inside); ``threshold`` the rise of S that bounds the interval (px^2)."""

    interval: tuple[float, float]
    at_fold: tuple[bool, bool]
    points: dict
    failures: tuple[float, ...]
    threshold: float


@dataclasses.dataclass(frozen=True)
class Jackknife:
    """Block jackknife: ``alphas`` (K,) the refit alpha with block k left out (NaN where the
    refit failed), ``failed`` the indices of failed blocks, ``sd`` the jackknife standard
    deviation from the blocks that succeeded (NaN with fewer than 3), ``half_width`` t(0.975,
    K'-1) x sd (NaN likewise), K' the blocks that succeeded."""

    alphas: tuple[float, ...]
    failed: tuple[int, ...]
    sd: float
    half_width: float


def autocorr_tau(r, segment, max_lag):
    """Integrated autocorrelation 1 + 2 sum rho_j of residuals r (N,) along each segment (N,)
    (pooled), summed while rho_j > 0 (initial positive sequence, Geyer 1992)."""
    r = r - r.mean()
    var = float(np.mean(r * r))
    if var <= 0:
        return 1.0
    tau = 1.0
    for j in range(1, max_lag + 1):
        same = segment[j:] == segment[:-j]
        if not np.any(same):
            break
        rho = float(np.sum((r[j:] * r[:-j])[same])) / int(same.sum()) / var
        if rho <= 0:
            break
        tau += 2.0 * rho
    return tau


def profile_threshold(cost, n_points, n_params, tau):
    """The rise of the misfit S (px^2) that bounds the 95 % profile interval, for residuals
    correlated along the centreline: (threshold, nu, effective points).

    With tau the integrated autocorrelation (:func:`autocorr_tau`), the N residuals carry
    N_eff = N / tau independent points, and the P fitted parameters absorb P of them (P tau
    points' worth of a correlated noise, not P points), so S has nu = N_eff - P degrees of
    freedom and the noise per independent point is S / nu. The profile interval is then the
    F-test one of nonlinear least squares (Bates & Watts 1988, ch. 6) with nu degrees of freedom:

        S(alpha) - S_min <= t_nu(0.975)^2 S_min / nu,                                       (T)

    Student's t because the noise scale itself is estimated from nu points. For independent
    residuals (tau = 1) this is the usual t interval; it replaces chi2_1 sigma^2 tau with sigma^2
    = S / (N - P), which took the noise scale as known and its dof as N - P: with tau = 50 on
    1100 points (nu ~ 18) that interval was 1.7x too narrow against 12 seeds of smoothed noise
    (tools/bench_fit.py --coverage). nu is at least 1."""
    from scipy.special import stdtrit

    n_eff = n_points / max(tau, 1.0)
    nu = max(n_eff - n_params, 1.0)
    t = float(stdtrit(nu, 0.975))
    return t * t * cost / nu, nu, n_eff


def _profile_value(prob: PlacementProblem, a, x0, lower, upper, prm):
    """(S(a), x) or None: the placement refitted at fixed alpha = a to convergence."""
    try:
        res = solve(prob.at_alpha(a), x0, lower=lower, upper=upper, loss="linear", f_scale=1.0,
                    max_nfev=prm.max_nfev, converged=True)
    except (ModelFailure, SolveFailure):
        return None
    return float(2.0 * res.cost), res.x


def profile_interval(prob: PlacementProblem, x_fit, cost, threshold, prm) -> ProfileInterval:
    """Where S(alpha) = min over the placement of sum r^2 crosses cost + threshold, on each side
    of the fit. ``prob`` the final problem (alpha free, inliers), ``x_fit`` its optimum, ``cost``
    S there (px^2). Steps out from alpha_fit by interval_step x alpha, doubling, then bisects to
    interval_xtol; unknown points are inside (see the module docstring)."""
    models = prob.models
    alpha_fit = float(x_fit[0])
    fixed = prob.at_alpha(alpha_fit)
    plo, phi_ = bounds(fixed, models)
    points = {alpha_fit: cost}
    failures = []
    state = {}

    def value(a):
        if a in points:
            return points[a]
        got = _profile_value(prob, a, state["x"], plo, phi_, prm)
        if got is None:
            failures.append(float(a))
            return None
        points[a] = got[0]
        state["x"] = got[1]
        return got[0]

    def outside(a):
        v = value(a)
        return v is not None and v - cost > threshold

    edges, at_fold = [], []
    for direction in (+1, -1):
        bound = models.hi if direction > 0 else models.lo
        step = prm.interval_step * max(alpha_fit, 1.0)
        inner, outer = alpha_fit, None
        state["x"] = np.asarray(x_fit[1:], float).copy()
        while True:
            a = alpha_fit + direction * step
            if (a - bound) * direction >= 0:
                a = bound
            if outside(a):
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
        while abs(outer - inner) > prm.interval_xtol * max(alpha_fit, 1.0):
            mid = 0.5 * (inner + outer)
            if outside(mid):
                outer = mid
            else:
                inner = mid
        edges.append(0.5 * (inner + outer))
        at_fold.append(False)
    return ProfileInterval(interval=(min(edges), max(edges)), at_fold=(at_fold[1], at_fold[0]), points=points,
                           failures=tuple(failures), threshold=float(threshold))


def block_refits(prob: PlacementProblem, x_fit, s_used, prm) -> list:
    """The problem refitted from ``x_fit`` with each of ``jackknife_blocks`` stretches of its
    points (equal counts in model arclength order ``s_used`` (N,)) left out: the optimum x of
    each refit, None where it failed (in block order)."""
    lo, hi = bounds(prob, prob.models)
    order = np.argsort(s_used)
    out = []
    for blk in np.array_split(order, prm.jackknife_blocks):
        keep = np.ones(len(s_used), bool)
        keep[blk] = False
        try:
            rj = solve(prob.subset(keep), x_fit, lower=lo, upper=hi, loss="linear", f_scale=1.0,
                       max_nfev=prm.max_nfev, converged=True)
        except (ModelFailure, SolveFailure):
            out.append(None)
            continue
        out.append(rj.x)
    return out


def jackknife(prob: PlacementProblem, x_fit, s_used, prm) -> Jackknife:
    """Refit (alpha free) with each of ``jackknife_blocks`` stretches of the centreline (equal
    counts of the problem's points in model arclength order ``s_used`` (N,)) left out. Errors
    correlated along the filament over more than tau points (pixel locking of a centreline, a
    local misfit of the physics) move whole blocks, so the spread of these refits sees them where
    the profile, which assumes errors independent beyond tau, does not."""
    refits = block_refits(prob, x_fit, s_used, prm)
    alphas = [math.nan if x is None else float(x[0]) for x in refits]
    failed = [b for b, x in enumerate(refits) if x is None]
    ok = np.array([a for a in alphas if math.isfinite(a)])
    sd = half = math.nan
    if ok.size >= 3:
        # the t quantile from scipy.special (scipy.stats' import alone cost 1.5 s of a fit)
        from scipy.special import stdtrit

        kb = ok.size
        sd = math.sqrt((kb - 1) / kb * float(np.sum((ok - ok.mean()) ** 2)))
        half = float(stdtrit(kb - 1, 0.975)) * sd
    return Jackknife(alphas=tuple(alphas), failed=tuple(failed), sd=sd, half_width=half)


def combine_interval(alpha, prof: ProfileInterval, jack: Jackknife, lo, hi) -> tuple[float, float]:
    """The wider of the profile interval and alpha +- the jackknife half width, within [lo, hi]."""
    a_lo, a_hi = prof.interval
    if math.isfinite(jack.half_width):
        a_lo = min(a_lo, alpha - jack.half_width)
        a_hi = max(a_hi, alpha + jack.half_width)
    return (max(a_lo, lo), min(a_hi, hi))


def piece_profiles(pieces, models_by_piece, p_used, k0, k_fixed, prm, *, best_piece, best_points, n_used,
                   pack, clamp_box=None):
    """Misfit profile of every stable piece on its coarse grid (for profile.png): {piece:
    (alphas (K,), rms_px (K,))}, the placement refitted at each alpha (at most coarse_points of
    the inliers ``p_used``, each refit within max_nfev_coarse: a picture, not a measurement);
    the best piece reuses its converged interval points ``best_points`` {alpha: S over
    ``n_used`` points}. ``pack(piece_fit)`` gives the piece's parameter vector; ``clamp_box`` the
    user's clamp box (None: free)."""
    out = {}
    # coarse_points (250), not search_points: a picture of the misfit's shape, and 40 % of a
    # fit's time with 600 (measured on the hard photos)
    p_used = p_used[::max(1, int(math.ceil(len(p_used) / prm.coarse_points)))]
    for pf in pieces:
        mods = models_by_piece[pf.piece]
        pp = PlacementProblem(p_used, pf.placement.sigma, models=mods, alpha=pf.alpha, k_guess=k0, k=k_fixed,
                              clamp_box=clamp_box)
        blo, bhi = bounds(pp, mods)
        alphas = sorted(set(coarse_alphas(mods, prm)) | {pf.alpha})
        mine = pf.piece == best_piece
        if mine:
            alphas = sorted(set(alphas) | set(best_points))
        xs = pack(pf)[1:]
        # start at the piece's best and walk outwards both ways (warm starts)
        k_best = alphas.index(pf.alpha) if pf.alpha in alphas else 0
        vals = {}
        for seq in (alphas[k_best:], alphas[:k_best + 1][::-1]):
            xw = xs.copy()
            for a in seq:
                if mine and a in best_points:
                    vals[a] = best_points[a] * len(p_used) / n_used
                    continue
                try:
                    res = solve(pp.at_alpha(a), xw, lower=blo, upper=bhi, loss="linear", f_scale=1.0,
                                max_nfev=prm.max_nfev_coarse, converged=False, tol=prm.coarse_tol)
                except ModelFailure:
                    continue
                xw = res.x
                vals[a] = float(2.0 * res.cost)
        aa = np.array(sorted(vals))
        out[pf.piece] = (aa, np.sqrt(np.array([vals[a] for a in aa]) / len(p_used)))
    return out
