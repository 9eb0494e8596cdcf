"""The damped pseudo-dynamics of the DER in numpy: one definition of its leapfrog step and of its
lowest-mode estimate.

The explicit relaxations (drod.der.kernels.relax_kernel) integrate

    M phi'' = -grad E(phi) - c M phi'                                              (D)

with fictitious masses M = the Gershgorin row bounds of the Hessian (RodModel.gershgorin), so that
every eigenvalue of M^-1 H lies in [-1, 1] and the undamped leapfrog is stable for dt < 2. The
drag c is set from the lowest eigenvalue lam of M^-1 H: c = 2 zeta sqrt(lam) damps the slowest
mode at the ratio zeta (1 = critical). This module is the numpy side of the same scheme, used
where the motion itself is wanted (the snap animation, drod.ramp.snap) rather than its end
state: :func:`drag_factors` and :func:`leapfrog_step` are the kernel's viscous update written
once, :func:`scaled_min_eigenvalue` its lam, :func:`softest_mode` the direction of that mode.
Imports no warp.
"""

from __future__ import annotations

import math

import numpy as np

from drod.der import model as dm
from drod.der import tridiag

__all__ = ["drag_factors", "leapfrog_step", "scaled_min_eigenvalue", "softest_mode"]


def drag_factors(damping: float, dt: float) -> tuple[float, float]:
    """(keep, kick) of the semi-implicit drag of (D): v <- keep v - kick M^-1 g, with
    keep = (1 - c dt/2) / (1 + c dt/2), kick = dt / (1 + c dt/2) (the trapezoidal rule on the
    drag term, as the kernel's ``drag_keep`` / ``drag_kick``). ``damping`` c >= 0, ``dt`` > 0 in
    pseudo-time units."""
    c, dt = float(damping), float(dt)
    if not (math.isfinite(c) and c >= 0.0):
        raise ValueError(f"damping must be a finite number >= 0, got {damping!r}")
    if not (math.isfinite(dt) and dt > 0.0):
        raise ValueError(f"dt must be a finite number > 0, got {dt!r}")
    den = 1.0 + 0.5 * c * dt
    return (1.0 - 0.5 * c * dt) / den, dt / den


def leapfrog_step(model: "dm.RodModel", phi: np.ndarray, v: np.ndarray, alpha: float, inv_mass: np.ndarray,
                  keep: float, kick: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """One kick-drift step of (D): v <- keep v - kick M^-1 grad E(phi), phi <- phi + dt v.

    ``phi``, ``v``, ``inv_mass`` (N,) [rad, rad per pseudo-time, 1/M]; (keep, kick) from
    :func:`drag_factors` at the same ``dt``. Returns the new (phi, v) (fresh arrays)."""
    v = keep * v - kick * dm.gradient(model, phi, alpha) * inv_mass
    return phi + dt * v, v


def scaled_min_eigenvalue(model: "dm.RodModel", phi: np.ndarray, alpha: float, mass: np.ndarray, *,
                          rtol: float = 0.0) -> float:
    """Lowest eigenvalue lam of M^-1 H at ``phi`` (that of the symmetric M^-1/2 H M^-1/2), by
    Sturm bisection to relative ``rtol`` (drod.der.tridiag.min_eigenvalue). ``mass`` (N,) > 0."""
    diag, off = dm.hessian(model, phi, alpha)
    r = 1.0 / np.sqrt(np.asarray(mass, float))
    return tridiag.min_eigenvalue(diag * r * r, off * r[:-1] * r[1:], rtol=rtol)


def softest_mode(model: "dm.RodModel", phi: np.ndarray, alpha: float, guess: np.ndarray, *,
                 iterations: int = 6) -> np.ndarray:
    """(N,) eigenvector of the lowest eigenvalue of H at ``phi`` (max-norm 1), by inverse
    iteration from ``guess`` (Thomas solves). Near a fold that eigenvalue is ~0 and much smaller
    than the next, so a few iterations suffice; where a solve fails the last iterate is returned."""
    diag, off = dm.hessian(model, phi, alpha)
    guess = np.asarray(guess, float)
    x = guess / max(float(np.max(np.abs(guess))), 1e-300)
    for _ in range(int(iterations)):
        y = tridiag.thomas_solve(diag, off, x)
        if y is None or not np.all(np.isfinite(y)):
            return x
        x = y / max(float(np.max(np.abs(y))), 1e-300)
    return x
