"""The lowest eigenpair of a symmetric matrix near a known one: certified shifted inverse iteration.

Both stability operators of the reference (the planar one of bvp.py's ChebyshevGrid, the
out-of-plane pencil of out_of_plane.py) are followed along a branch, where the previous state's
eigenpair is an excellent start. One rule serves both (issue 20):

1. a shift sigma = lambda_hint - delta, with delta = 0.05 |lambda_hint| + 0.5, widened x4 (at most
   four tries) until the Cholesky factorisation of C - sigma I succeeds: then sigma lies below
   every eigenvalue (Sylvester), and inverse iteration converges to lambda_0, the one nearest;
2. iterate x <- (C - sigma I)^-1 x / |.| until the caller's residual |C x - rho x| is below
   1e-8 (1 + |rho|) (rho then exact to ~r^2 / gap);
3. a second Cholesky at rho - 2 r - 1e-12 (1 + |rho|) certifies that nothing lies below rho, i.e.
   that rho is lambda_0 and not a higher eigenvalue.

Anything failing returns None: the caller falls back to a direct (LAPACK selected-eigenvalue)
solve. The Rayleigh quotient and the residual are the caller's, since each operator has its own
accurate form of them (bvp.py's sum of squares |B x|^2 - sum q x^2).
"""

from __future__ import annotations

import math
from typing import Callable

import numpy as np
from scipy.linalg.lapack import dpotrf as _potrf
from scipy.linalg.lapack import dpotrs as _potrs

__all__ = ["shifted_inverse_iteration"]

# Residual test of step 2, relative to 1 + |rho|: rho's error is ~r^2 / gap, so 1e-8 gives an
# eigenvalue to ~1e-16 relative for gaps of order one (the branches' stability margins).
RESIDUAL_TOL = 1e-8
# Step 1's margin below the previous eigenvalue (units of the operator): 5 % of it plus 0.5, so a
# shift is rarely refused along a branch followed at the continuation's step sizes.
MARGIN_REL, MARGIN_ABS = 0.05, 0.5
MARGIN_TRIES = 4


def _is_positive_definite(c: np.ndarray, idx, sigma: float) -> tuple[bool, np.ndarray]:
    c_s = c.copy()
    c_s[idx] -= sigma
    u, info = _potrf(c_s, lower=0, clean=0, overwrite_a=1)
    return info == 0, u


def shifted_inverse_iteration(c: np.ndarray, lam_hint: float, x0: np.ndarray,
                              quotient: Callable[[np.ndarray], tuple[float, float]], *,
                              max_iterations: int) -> tuple[float, np.ndarray] | None:
    """(rho, x) the lowest eigenpair of the symmetric (m, m) matrix ``c``, certified, or None.

    ``lam_hint``, ``x0`` (m,): an eigenpair of a nearby matrix (x0 need not be normalised).
    ``quotient(x)`` -> (rho, r): the Rayleigh quotient of the unit vector x and the norm of
    its residual c x - rho x, each in the caller's most accurate form. ``max_iterations``
    inverse-iteration steps at most. x is returned with unit 2-norm."""
    idx = np.diag_indices(c.shape[0])
    delta = MARGIN_REL * abs(lam_hint) + MARGIN_ABS
    cf = None
    for _ in range(MARGIN_TRIES):  # widen the margin x4 until the shift is below the spectrum
        ok, u = _is_positive_definite(c, idx, lam_hint - delta)
        if ok:
            cf = u
            break
        delta *= 4.0
    if cf is None:
        return None
    x = x0 / np.linalg.norm(x0)
    for _ in range(int(max_iterations)):
        x, info = _potrs(cf, x, lower=0)
        if info != 0:
            return None
        nx = np.linalg.norm(x)
        if not (nx > 0 and math.isfinite(nx)):
            return None
        x /= nx
        rho, r = quotient(x)
        if r <= RESIDUAL_TOL * (1.0 + abs(rho)):
            # certificate: c - (rho - 2 r) I positive definite, nothing below, rho is lambda_0
            if not _is_positive_definite(c, idx, rho - 2.0 * r - 1e-12 * (1.0 + abs(rho)))[0]:
                return None
            return rho, x
    return None
