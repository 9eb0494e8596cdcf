"""Symmetric tridiagonal algebra on plain arrays: the numpy references.

Every algorithm here is written once more, compiled, in :mod:`drod.der.kernels` (the ``tri_*``
Warp functions), which the relaxation kernels use in place; the tests hold the compiled twins
against these. Nothing here knows about rods: a matrix is ``diag`` (N,) and ``off`` (N-1,).

Definitions shared by both implementations:

* LDL^T pivots q_0 = d_0, q_j = d_j - e_{j-1}^2 / q_{j-1} (no pivoting). A pivot that is exactly
  zero is replaced by +-``TINY`` to continue the recurrence (LAPACK dstebz's perturbation), with
  the sign of the side it was counted on: positive for the strict count (< sigma), negative for
  the inertia (<= 0), so a zero pivot is counted exactly once.
* ``inertia(d, e)`` = number of pivots <= 0 = number of eigenvalues <= 0 (Sylvester's law of
  inertia). The matrix is positive definite iff it is 0: that is drod's one definition of a
  *stable* equilibrium (a Hessian with a zero eigenvalue, a fold, is not stable).
* ``sturm_count(d, e, sigma)`` = number of eigenvalues < sigma (pivots of T - sigma I below 0).
* ``min_eigenvalue`` bisects on the Sturm count inside the Gershgorin interval, down to 4 ulps of
  the interval's magnitude (the float64 floor), or until the bracket is within ``rtol`` of the
  eigenvalue.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["TINY", "thomas_solve", "inertia", "sturm_count", "gershgorin_interval", "min_eigenvalue"]

# Replacement of an exactly zero pivot (LAPACK dstebz): keeps the recurrence finite; the count of
# the pivot as non-positive is decided before the replacement.
TINY = 1e-300


def _check(diag, off):
    d = np.asarray(diag, dtype=np.float64)
    e = np.asarray(off, dtype=np.float64)
    if d.ndim != 1 or d.size < 1 or e.shape != (d.size - 1,):
        raise ValueError(f"a tridiagonal matrix needs diag (N,) and off (N-1,), got {d.shape} and {e.shape}")
    return d, e


def thomas_solve(diag, off, rhs) -> np.ndarray | None:
    """Solve (diag (N,), off (N-1,)) x = rhs (N,) by the Thomas algorithm (LDL^T, no pivoting).
    Returns None if a pivot vanishes or x is not finite."""
    d, e = _check(diag, off)
    b = np.asarray(rhs, dtype=np.float64)
    if b.shape != d.shape:
        raise ValueError(f"rhs must have shape {d.shape}, got {b.shape}")
    N = d.size
    cp = np.empty(N)
    dp = np.empty(N)
    piv = d[0]
    if piv == 0.0:
        return None
    cp[0] = e[0] / piv if N > 1 else 0.0
    dp[0] = b[0] / piv
    for j in range(1, N):
        piv = d[j] - e[j - 1] * cp[j - 1]
        if piv == 0.0:
            return None
        cp[j] = e[j] / piv if j < N - 1 else 0.0
        dp[j] = (b[j] - e[j - 1] * dp[j - 1]) / piv
    x = np.empty(N)
    x[-1] = dp[-1]
    for j in range(N - 2, -1, -1):
        x[j] = dp[j] - cp[j] * x[j + 1]
    return x if np.all(np.isfinite(x)) else None


def _pivots_below(d: list, e2: list, sigma: float, *, strict: bool) -> int:
    """Number of LDL^T pivots of T - sigma I that are < 0 (strict) or <= 0."""
    count = 0
    q = d[0] - sigma
    for j in range(len(d)):
        if j > 0:
            q = d[j] - sigma - e2[j - 1] / q
        if q < 0.0 or (not strict and q == 0.0):
            count += 1
        if q == 0.0:
            q = TINY if strict else -TINY
    return count


def inertia(diag, off) -> int:
    """Number of eigenvalues <= 0 (pivots <= 0): 0 iff positive definite (a stable equilibrium)."""
    d, e = _check(diag, off)
    return _pivots_below(d.tolist(), (e**2).tolist(), 0.0, strict=False)


def sturm_count(diag, off, sigma: float) -> int:
    """Number of eigenvalues < sigma."""
    d, e = _check(diag, off)
    return _pivots_below(d.tolist(), (e**2).tolist(), float(sigma), strict=True)


def gershgorin_interval(diag, off) -> tuple[float, float, float]:
    """(lo, hi, scale): an interval holding every eigenvalue (Gershgorin, with the radius bounded by
    twice the largest off-diagonal), and its magnitude max(|lo|, |hi|)."""
    d, e = _check(diag, off)
    radius = 2.0 * float(np.abs(e).max()) if e.size else 0.0
    lo = float(np.min(d)) - radius
    hi = float(np.max(d)) + radius
    return lo, hi, max(abs(lo), abs(hi), np.finfo(float).tiny)


def min_eigenvalue(diag, off, *, rtol: float = 0.0) -> float:
    """Smallest eigenvalue by Sturm-count bisection (see the module docstring)."""
    d, e = _check(diag, off)
    lo, hi, scale = gershgorin_interval(d, e)
    dl, e2 = d.tolist(), (e**2).tolist()
    tol_abs = 4.0 * np.finfo(float).eps * scale
    while hi - lo > tol_abs:
        if lo * hi > 0.0 and hi - lo <= rtol * min(abs(lo), abs(hi)):
            break
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi or not math.isfinite(mid):
            break
        if _pivots_below(dl, e2, mid, strict=True) >= 1:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)
