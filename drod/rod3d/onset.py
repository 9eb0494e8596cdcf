"""Out-of-plane stability of the planar DER's states, seen by the 3D rod: the lowest eigenvalue of
the 3D Hessian's out-of-plane block (rho1, theta) at a planar equilibrium, and the load where it
crosses zero along the planar branch from the rest shape.

The planar states come from the planar DER (``drod.der.relax``, its public API): the 3D rod's
energy restricted to planar states is the planar DER's exactly (drod/rod3d/model.py), so the
planar DER's equilibria are the 3D rod's planar equilibria, and by the symmetry z -> -z the 3D
Hessian there splits into the planar DER's Hessian (rho2) and the out-of-plane block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import linalg

from drod.der import RelaxParams, relax
from drod.quantities import check_alpha, check_int, check_real
from drod.rod3d import model as M
from drod.rod3d.relax import Evaluator

__all__ = ["OnsetParams", "OnsetResult", "out_of_plane_eigenvalue", "planar_out_of_plane_eigenvalue",
           "out_of_plane_onset"]


def out_of_plane_eigenvalue(model: M.Rod3DModel, quats, alpha: float, *, backend="numpy") -> float:
    """Lowest eigenvalue per unit length (H/h) of the out-of-plane block of the Hessian at a
    planar state ``quats`` (N, 4); the Hessian from ``backend`` ("numpy", "warp" or an
    :class:`drod.rod3d.relax.Evaluator`)."""
    ev = backend if isinstance(backend, Evaluator) else Evaluator(model, backend)
    ab = M.sub_block(ev.hessian(quats, alpha), [0, 2])
    return float(linalg.eigvals_banded(ab, lower=False, select="i", select_range=(0, 0))[0] / model.h)


def planar_out_of_plane_eigenvalue(model: M.Rod3DModel, phi, alpha: float, *, backend="numpy") -> float:
    """:func:`out_of_plane_eigenvalue` at the planar state of edge angles ``phi`` (N,)."""
    return out_of_plane_eigenvalue(model, M.planar_state(model, phi), alpha, backend=backend)


@dataclass(frozen=True)
class OnsetParams:
    """Numerics of the onset search (validated)."""

    # Scan step in alpha along the planar branch [alpha]: the planar DER's warm start converges
    # within a step of 2 (its ramps' default step), and the eigenvalue is smooth on that scale.
    step: float = 2.0
    # Onset located to this absolute width in alpha by the secant-bisection (Illinois) iteration:
    # 1e-9 is ~1e4 below the smallest successive difference of the convergence study (N = 400).
    alpha_tol: float = 1e-9
    # The planar states' Newton-step tolerance [rad]: the eigenvalue moves linearly with the
    # state's error, so the states are relaxed 100x tighter than the DER's default 1e-10.
    state_tol: float = 1e-12
    # Illinois iterations before giving up (it converges superlinearly: ~10 were measured).
    max_iterations: int = 100
    # A scan step whose planar state changes its curvature by more than this [1/L] has snapped
    # past a fold of the planar branch (a snap changes it by ~10/L, README "Load ramps"; a smooth
    # step of 2 by < 0.5/L at n = 2, 3 up to 1e-2 below their folds): the scan ends there.
    snap_curvature: float = 2.0

    def __post_init__(self):
        for name in ("step", "alpha_tol", "state_tol", "snap_curvature"):
            check_real(name, getattr(self, name), low=0.0)
        check_int("max_iterations", self.max_iterations)


@dataclass
class OnsetResult:
    """The first load along the planar branch from the rest shape at which the lowest out-of-plane
    eigenvalue crosses zero. ``status``: "found" (``alpha`` the crossing, within ``bracket``),
    "none" (no crossing up to ``alpha_max``, or before the scan met a snap of the planar branch at
    ``snap_bracket``), "failed" (a planar relaxation did not converge: ``message``)."""

    status: str
    success: bool
    message: str
    alpha: float = math.nan
    bracket: tuple = (math.nan, math.nan)
    snap_bracket: tuple | None = None
    scan: tuple = ()  # ((alpha, lambda_oop, lambda_in_plane), ...)
    evaluations: int = 0


def _continuity(phi_a, phi_b, h) -> float:
    """Largest curvature change [1/L] between two planar states: a snap changes it by O(1)-O(10)."""
    return float(np.max(np.abs(np.diff(phi_a - phi_b)) / h)) if phi_a.size > 1 else 0.0


def out_of_plane_onset(n, segments, *, poisson: float = M.DEFAULT_POISSON, alpha_max: float = 400.0,
                       params: OnsetParams | None = None, allow_coarse: bool = False,
                       backend: str = "numpy") -> OnsetResult:
    """The out-of-plane instability load of the planar branch of the n-covered rod with ``segments``
    edges: scan the planar DER's states from the rest shape in steps ``params.step`` (warm starts),
    bracket the first sign change of the out-of-plane eigenvalue, then Illinois (a bracketed
    secant) on it with planar states relaxed at every trial load from the nearer bracket end. The
    3D Hessian comes from ``backend`` ("numpy", the reference jets, or "warp", the kernel)."""
    params = OnsetParams() if params is None else params
    alpha_max = check_alpha(alpha_max, "alpha_max", allow_zero=False)
    model = M.Rod3DModel(n, segments, poisson)
    rp = RelaxParams(tol=params.state_tol)
    ev = Evaluator(model, backend)
    evals = 0

    def state(alpha, phi0):
        nonlocal evals
        evals += 1
        r = relax(n, alpha, segments, phi0=phi0, params=rp, allow_coarse=allow_coarse)
        if r.status != "converged":
            raise RuntimeError(f"planar relaxation at alpha = {alpha:g} ended {r.status}: {r.message}")
        return r

    try:
        a_prev = 0.0
        r_prev = state(0.0, None)
        lam_prev = planar_out_of_plane_eigenvalue(model, r_prev.phi, 0.0, backend=ev)
        scan = [(0.0, lam_prev, r_prev.min_eigenvalue)]
        if lam_prev <= 0.0:
            return OnsetResult("found", True, "the rest shape is already out-of-plane unstable", 0.0, (0.0, 0.0),
                               scan=tuple(scan), evaluations=evals)
        while a_prev < alpha_max:
            a = min(a_prev + params.step, alpha_max)
            r = state(a, r_prev.phi)
            # 0.02/L: the planar ramps' continuity_tol, far below a snap's O(1) curvature change
            if not r.stable or _continuity(r.phi, r_prev.phi, model.h) > params.snap_curvature:
                return OnsetResult("none", True, f"no out-of-plane crossing before the planar branch's snap in "
                                   f"({a_prev:g}, {a:g})", snap_bracket=(a_prev, a), scan=tuple(scan),
                                   evaluations=evals)
            lam = planar_out_of_plane_eigenvalue(model, r.phi, a, backend=ev)
            scan.append((a, lam, r.min_eigenvalue))
            if lam <= 0.0:
                break
            a_prev, r_prev, lam_prev = a, r, lam
        else:
            return OnsetResult("none", True, f"no out-of-plane crossing up to alpha = {alpha_max:g}",
                               scan=tuple(scan), evaluations=evals)
        # Illinois on lambda_oop(alpha) in [lo, hi] with lam(lo) > 0 >= lam(hi)
        lo, flo, plo = a_prev, lam_prev, r_prev.phi
        hi, fhi, phi_hi = a, lam, r.phi
        side = 0
        for _ in range(params.max_iterations):
            if hi - lo <= params.alpha_tol:
                break
            x = (lo * fhi - hi * flo) / (fhi - flo)
            # keep the trial strictly inside (bisect if the secant lands at an end)
            if not (lo < x < hi):
                x = 0.5 * (lo + hi)
            start = plo if (x - lo) <= (hi - x) else phi_hi
            rx = state(x, start)
            fx = planar_out_of_plane_eigenvalue(model, rx.phi, x, backend=ev)
            if fx > 0.0:
                lo, flo, plo = x, fx, rx.phi
                if side == +1:
                    fhi *= 0.5
                side = +1
            else:
                hi, fhi, phi_hi = x, fx, rx.phi
                if side == -1:
                    flo *= 0.5
                side = -1
        else:
            return OnsetResult("failed", False, f"the bracket did not shrink to {params.alpha_tol:g} in "
                               f"{params.max_iterations} iterations", bracket=(lo, hi), scan=tuple(scan),
                               evaluations=evals)
        alpha = (lo * fhi - hi * flo) / (fhi - flo) if fhi != flo else 0.5 * (lo + hi)
        alpha = min(max(alpha, lo), hi)
        return OnsetResult("found", True, f"out-of-plane eigenvalue crosses zero at alpha = {alpha:.10g}",
                           alpha, (lo, hi), scan=tuple(scan), evaluations=evals)
    except RuntimeError as exc:
        return OnsetResult("failed", False, str(exc), evaluations=evals)
