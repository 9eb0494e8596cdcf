"""Symmetric tridiagonal algebra: the numpy references (drod.der.tridiag) against dense linear
algebra, and their compiled twins (drod.der.kernels) against the references."""

from __future__ import annotations

import numpy as np
import pytest

from drod.der import launch as K
from drod.der import tridiag as T

EPS = np.finfo(float).eps


def dense(d, e):
    return np.diag(d) + np.diag(e, 1) + np.diag(e, -1)


def random_system(n, seed, *, shift=0.0):
    rng = np.random.default_rng(seed)
    d = rng.standard_normal(n) + shift
    e = rng.standard_normal(n - 1)
    return d, e


@pytest.mark.parametrize("n", [1, 2, 7, 60])
def test_references_match_dense_linear_algebra(n):
    for seed in range(4):
        d, e = random_system(n, seed, shift=0.5 * seed)
        A = dense(d, e)
        ev = np.linalg.eigvalsh(A)
        b = np.random.default_rng(seed + 10).standard_normal(n)
        x = T.thomas_solve(d, e, b)
        # no pivoting: the residual is at rounding times the growth of the pivots; 1e-8 relative
        # to |A||x| is far above it for these well-conditioned draws and far below any real error
        if x is not None:
            assert np.abs(A @ x - b).max() <= 1e-8 * (np.abs(A).max() * np.abs(x).max() + np.abs(b).max())
        assert T.inertia(d, e) == int(np.sum(ev <= 0))
        for sigma in (-1.0, 0.0, 0.7):
            assert T.sturm_count(d, e, sigma) == int(np.sum(ev < sigma))
        lo, hi, scale = T.gershgorin_interval(d, e)
        assert lo <= ev[0] and ev[-1] <= hi
        # bisection to 4 ulps of the Gershgorin scale; eigvalsh is backward stable to ~n ulps
        assert T.min_eigenvalue(d, e) == pytest.approx(ev[0], abs=(8 + 2 * n) * EPS * scale)


def test_zero_pivot_is_singular_for_the_solve_and_counted_by_the_inertia():
    d, e = np.array([0.0, 1.0]), np.array([1.0])
    assert T.thomas_solve(d, e, np.ones(2)) is None
    assert K.thomas_solve(d, e, np.ones(2)) is None
    # eigenvalues of [[0, 1], [1, 1]]: (1 -+ sqrt 5)/2, one negative: the zero pivot counts as <= 0
    assert T.inertia(d, e) == 1 == K.inertia(d, e)
    # a positive semi-definite matrix with a zero eigenvalue is not positive definite (not stable)
    assert T.inertia(np.array([1.0, 1.0]), np.array([1.0])) == 1 == K.inertia(np.array([1.0, 1.0]), np.array([1.0]))


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError):
        T.inertia(np.ones(3), np.ones(3))
    with pytest.raises(ValueError):
        T.thomas_solve(np.ones(3), np.ones(2), np.ones(2))


@pytest.mark.parametrize("n", [2, 7, 100])
def test_compiled_twins_match_the_references(n):
    for seed in range(3):
        d, e = random_system(n, seed, shift=1.0)
        b = np.random.default_rng(seed).standard_normal(n)
        x, x_ref = K.thomas_solve(d, e, b), T.thomas_solve(d, e, b)
        if x_ref is None:
            assert x is None
        else:
            # the same operations in the same order: equal up to compiler contraction (fma), a few ulps
            np.testing.assert_allclose(x, x_ref, rtol=1e-12, atol=1e-12 * np.abs(x_ref).max())
        _, _, scale = T.gershgorin_interval(d, e)
        # both bisect to 4 ulps of the same interval
        assert K.min_eigenvalue(d, e) == pytest.approx(T.min_eigenvalue(d, e), abs=8 * EPS * scale)
        assert K.min_eigenvalue(d, e, rtol=1e-3) == pytest.approx(T.min_eigenvalue(d, e, rtol=1e-3), rel=2e-3)
        assert K.inertia(d, e) == T.inertia(d, e)
