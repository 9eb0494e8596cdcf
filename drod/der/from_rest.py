"""The equilibrium on the branch connected to the rest shape, when one launch can reach it.

:func:`relax_on_rest_branch` is the single-equilibrium half of ``relax_from_rest`` (the ramp
package's, which runs a load ramp when this cannot decide): the branch followed from the rest shape
in one launch (:func:`drod.der.follow_batch`, tridiagonal methods) or, for the explicit methods, K
samples of the branch relaxed in one launch and checked to be one smooth branch
(:func:`one_smooth_branch`). :class:`FromRestResult` is the result type of both: it wraps the
:class:`drod.der.RelaxResult` it was made from (unchanged) and adds what the path says about it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from drod.der import model as dm
from drod.der.relax import (TRIDIAGONAL_METHODS, FollowParams, RelaxParams, RelaxResult, RodProblem, follow_batch,
                             relax, relax_batch)
from drod.quantities import check_alpha, check_n, check_segments
from drod.status import check_status

__all__ = ["FromRestResult", "relax_on_rest_branch", "one_smooth_branch", "CONTINUITY_TOL", "FROM_REST_SAMPLES",
           "FROM_REST_FOLLOW"]

# The ramps' continuity tolerance in curvature (1/L; drod.ramp.RampParams.continuity_tol, ~1/5 of
# the smallest snap seen on the n = 2 and n = 3 branches): the one-launch paths check their load
# steps to it, so that what they accept a ramp would accept too (tests hold the two equal).
CONTINUITY_TOL = 0.02
# Sample counts of the explicit methods' one-launch path, tried in turn: the trapezoid residual of
# consecutive samples of a smooth branch falls like (alpha/K)^3 (measured for n = 2, N = 100: max
# 0.022, 0.0029, 0.00036 in curvature for K = 8, 16, 32 at alpha = 100; 0.67, 0.16, 0.035 at 175, by
# the fold), so K = 16 passes the ramps' continuity_tol 0.02 where the branch is smooth, and a second
# try is all it costs before the ramp takes over.
FROM_REST_SAMPLES = (8, 16)
# The one-launch path of the tridiagonal methods checks its load steps to the ramps' continuity
# tolerance.
FROM_REST_FOLLOW = FollowParams(continuity_tol=CONTINUITY_TOL)
_DEFAULT_RELAX = RelaxParams()


@dataclass
class FromRestResult:
    """The equilibrium on the branch from the rest shape at the asked load (relax_from_rest).

    ``status`` (drod.status.FROM_REST): "converged" (``success``: the answer), "snapped" (alpha lies
    past a fold of that branch; ``relaxation`` is an equilibrium of ANOTHER branch), "failed" (the
    ramp stopped before alpha: ``relaxation`` is the last or failing state, at another load or
    unstable), "not_reached" (relax_on_rest_branch only: one launch could not decide, ``relaxation``
    None), or the failed relaxation's own "max_iterations" / "diverged" / "stalled". ``message``:
    one sentence. ``relaxation``: the :class:`RelaxResult` this was made from, never edited; its
    other fields (``phi``, ``alpha``, ``stable``, ``tip_x``, ...) read through this object.
    ``iterations`` / ``wall_s``: summed over every relaxation the path ran (s)."""

    status: str
    message: str
    relaxation: RelaxResult | None = field(repr=False)
    iterations: int
    wall_s: float

    def __post_init__(self):
        check_status("from_rest", self.status)

    @property
    def success(self) -> bool:
        return self.status == "converged"

    @property
    def converged(self) -> bool:
        """``success`` (the RelaxResult name: only "converged" is the equilibrium asked for)."""
        return self.success

    def __getattr__(self, name):
        # only called for names this class does not define: the relaxation's fields
        if name.startswith("__") or name == "relaxation":
            raise AttributeError(name)
        rel = self.relaxation
        if rel is None:
            raise AttributeError(f"{type(self).__name__} with status {self.status!r} has no relaxation, so no {name!r}")
        return getattr(rel, name)

    def as_dict(self) -> dict:
        """JSON-ready scalars: the relaxation's, with this result's status, message, iterations, wall_s."""
        d = self.relaxation.as_dict() if self.relaxation is not None else {}
        d.update(status=self.status, converged=self.converged, message=self.message, iterations=self.iterations,
                 wall_s=self.wall_s)
        return d

    @classmethod
    def of(cls, res: RelaxResult) -> "FromRestResult":
        """A plain relaxation as its own from-rest result (same status and message)."""
        return cls(res.status, res.message, res, int(res.iterations), float(res.wall_s))


def one_smooth_branch(rod, phis, tangents, alphas, tol: float, *, second=None) -> bool:
    """True if consecutive equilibria (phi_i (N,), t_i = dphi/dalpha (N,)) at loads alpha_i are
    consistent with one smooth branch: the trapezoid rule on the tangents,
    phi_{i+1} - phi_i = d (t_i + t_{i+1}) / 2 + O(d^3), d = alpha_{i+1} - alpha_i, or with the second
    derivatives ``second`` (t2_i = d^2phi/dalpha^2) the corrected one (Euler-Maclaurin)
    ... + d^2 (t2_i - t2_{i+1}) / 12 + O(d^5), holds within ``tol`` in curvature (1/L; the ramps'
    continuity measure, drod.der.model.curvature). A snap between two samples, a sample on another
    piece or a singular tangent breaks it. The numpy twin of follow_kernel's check (kernels.py)."""
    for i in range(len(alphas) - 1):
        if not (np.all(np.isfinite(tangents[i])) and np.all(np.isfinite(tangents[i + 1]))):
            return False
        d = alphas[i + 1] - alphas[i]
        pred = phis[i] + 0.5 * d * (tangents[i] + tangents[i + 1])
        if second is not None:
            pred = pred + d * d / 12.0 * (second[i] - second[i + 1])
        if np.max(np.abs(dm.curvature(rod, phis[i + 1]) - dm.curvature(rod, pred))) > tol:
            return False
    return True


def relax_on_rest_branch(n, alpha, segments, *, params: RelaxParams | None = None,
                         allow_coarse: bool = False) -> FromRestResult:
    """The equilibrium at ``alpha`` > 0 on the branch connected to the rest shape, in one launch.

    Tridiagonal methods ("preconditioned", "newton"): the branch followed from the rest shape to
    alpha inside the kernel (:func:`drod.der.follow_batch` with :data:`FROM_REST_FOLLOW`), then
    relaxed at alpha by the method. Explicit methods: K equally spaced loads in (0, alpha] (K from
    :data:`FROM_REST_SAMPLES`) relaxed from the rest shape moved along its tangent, accepted when
    every one is a stable equilibrium and :func:`one_smooth_branch` holds. Returns status
    "converged", or "not_reached" (a fold ahead or near, a snap, a sample on another piece: only a
    ramp can tell) with the steps spent in ``iterations``."""
    alpha = check_alpha(alpha)
    if alpha == 0.0:
        return FromRestResult.of(relax(n, 0.0, segments, params=params, allow_coarse=allow_coarse))
    n, segments = check_n(n), check_segments(segments)
    if not allow_coarse:
        dm.check_resolution(n, segments, alpha)
    t0 = time.perf_counter()
    params = _DEFAULT_RELAX if params is None else params
    if params.method in TRIDIAGONAL_METHODS:
        f = follow_batch([RodProblem(n, alpha, segments, allow_coarse=True)], params=params, follow=FROM_REST_FOLLOW)[0]
        if f.result is not None and f.result.converged and f.result.stable:
            res = f.result
            msg = (f"converged: the branch from the rest shape followed to alpha = {alpha:g} in one launch, "
                   f"{f.steps} load step{'' if f.steps == 1 else 's'} checked to be one smooth stable branch "
                   f"({f.rejected} refined), "
                   f"{res.iterations} steps in all")
            return FromRestResult("converged", msg, res, int(res.iterations), time.perf_counter() - t0)
        return FromRestResult("not_reached", f"one launch did not reach alpha = {alpha:g}: {f.message}", None,
                              int(f.newton), time.perf_counter() - t0)
    rod = dm.RodModel(n, segments)
    rest = dm.rest_angles(rod)
    t_rest = dm.tangent(rod, rest, 0.0)
    spent = 0
    for k in FROM_REST_SAMPLES:
        alphas = alpha * np.arange(1, k + 1) / k
        problems = [RodProblem(n, float(a), segments, rest + a * t_rest, True, eigenvalue=(i == k - 1))
                    for i, a in enumerate(alphas)]
        samples = relax_batch(problems, params=params)
        spent += sum(r.iterations for r in samples)
        if not all(r.converged and r.stable for r in samples):
            break  # a snap, a saddle or a failure: only the ramp can tell which
        if one_smooth_branch(rod, [rest] + [r.phi for r in samples], [t_rest] + [r.tangent for r in samples],
                             [0.0] + list(alphas), CONTINUITY_TOL):
            msg = (f"converged: {k} samples of the branch in (0, {alpha:g}] relaxed in one launch and "
                   f"checked to be one smooth branch, {spent} steps in all")
            return FromRestResult("converged", msg, samples[-1], spent, time.perf_counter() - t0)
    return FromRestResult("not_reached", f"{FROM_REST_SAMPLES[-1]} samples of (0, {alpha:g}] are not one smooth "
                          "stable branch", None, spent, time.perf_counter() - t0)
