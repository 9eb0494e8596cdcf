"""The generic pseudo-arclength engine on toy problems with closed-form folds."""

import math

import numpy as np
import pytest

from drod.reference.continuation import ContinuationParams, continue_branch, newton_fixed_p


class Cubic:
    """F(u, p) = u^3 - eps^2 u - p: an S-curve p = u^3 - eps^2 u with folds at u = -+eps/sqrt(3),
    p = +-2 eps^3 / (3 sqrt 3) (upper first when p increases from below)."""

    def __init__(self, eps=1.0):
        self.e2 = eps**2
        self.p_fold = 2 * eps**3 / (3 * math.sqrt(3))

    def residual(self, u, p):
        return np.array([u[0] ** 3 - self.e2 * u[0] - p])

    def jacobian(self, u, p):
        return np.array([[3 * u[0] ** 2 - self.e2]])

    def jacobian_p(self, u, p):
        return np.array([-1.0])


class CubicN:
    """An N-vector version: u_i = u_0 for all i (F_i = u_i - u_0, i >= 1) and the cubic on u_0:
    the same folds, checks that the W-norm's mean makes the step independent of N."""

    def __init__(self, n):
        self.n = n
        self.c = Cubic()

    def residual(self, u, p):
        r = u - u[0]
        r[0] = u[0] ** 3 - u[0] - p
        return r

    def jacobian(self, u, p):
        J = np.eye(self.n)
        J[:, 0] -= 1.0
        J[0, :] = 0.0
        J[0, 0] = 3 * u[0] ** 2 - 1
        return J

    def jacobian_p(self, u, p):
        jp = np.zeros(self.n)
        jp[0] = -1.0
        return jp


def _start(eps, p0):
    roots = np.roots([1.0, 0.0, -(eps**2), -p0])
    return np.array([roots[np.argmin(np.abs(roots.imag))].real])


def test_cubic_s_curve_folds_exact():
    prob = Cubic()
    res = continue_branch(prob, _start(1.0, -2.0), -2.0, params=ContinuationParams(p_min=-2.5, p_max=2.0))
    assert res.success and res.status == "left_domain"
    assert [f.kind for f in res.folds] == ["upper", "lower"]
    # closed form; 1e-10 relative is the precision the fold locator promises
    assert res.folds[0].point.p == pytest.approx(prob.p_fold, rel=1e-10)
    assert res.folds[1].point.p == pytest.approx(-prob.p_fold, rel=1e-10)
    assert res.folds[0].point.u[0] == pytest.approx(-1 / math.sqrt(3), rel=1e-5)  # u ~ sqrt(p error)
    for f in res.folds:
        a, b = f.bracket
        # the fold lies between its bracketing points along the branch: p is an extremum there
        if f.kind == "upper":
            assert f.point.p >= max(a, b)
        else:
            assert f.point.p <= min(a, b)
        assert f.bracket == (res.points[f.index].p, res.points[f.index + 1].p)
        assert abs(f.point.t_p) < 1e-8  # tangent is vertical at a fold
    # every accepted point solves F = 0 (to the Newton tolerance squared, i.e. round-off)
    for pt in res.points:
        assert abs(prob.residual(pt.u, pt.p)[0]) < 1e-12
    assert res.points[-1].p > 2.0


@pytest.mark.parametrize("eps", [0.1, 0.01])
def test_tight_s_curve_found_with_scaled_norm(eps):
    """A fold pair 2 eps^3/(3 sqrt 3) apart in p (7.7e-7 for eps = 0.01): invisible to a unit
    norm, found exactly once the W-norm weights u by 1/eps^2 and p by 1/eps^3 (the documented
    rule: p_scale = p-range / u-range of the feature)."""
    prob = Cubic(eps)
    prm = ContinuationParams(p_min=-2 * eps**3, p_max=2 * eps**3, u_weight=1 / eps**2, p_scale=eps**3,
                             newton_tol=1e-9 * eps)
    res = continue_branch(prob, _start(eps, -2 * eps**3), -2 * eps**3, params=prm)
    assert res.success
    assert [f.kind for f in res.folds] == ["upper", "lower"]
    assert res.folds[0].point.p == pytest.approx(prob.p_fold, rel=1e-9)
    assert res.folds[1].point.p == pytest.approx(-prob.p_fold, rel=1e-9)


def test_guards_prevent_tunnelling_toy():
    """With a coarse ds_max the unguarded run jumps over the S; the guarded one does not."""
    prob = Cubic()
    big = dict(ds=0.5, ds_max=3.0, p_min=-6.0, p_max=6.0)
    guarded = continue_branch(prob, _start(1.0, -6.0), -6.0, params=ContinuationParams(**big))
    unguarded = continue_branch(prob, _start(1.0, -6.0), -6.0, params=ContinuationParams(
        **big, max_angle=3.14, max_distance_ratio=1e9, newton_max_iter=50, newton_easy_iter=50))
    assert len(unguarded.folds) == 0  # the failure mode the guards exist for
    assert [f.kind for f in guarded.folds] == ["upper", "lower"]
    assert guarded.folds[0].point.p == pytest.approx(prob.p_fold, rel=1e-10)
    assert guarded.n_rejected > 0


@pytest.mark.parametrize("n", [2, 10, 30])
def test_weight_independent_of_dimension(n):
    res = continue_branch(CubicN(n), np.full(n, _start(1.0, -2.0)[0]), -2.0,
                          params=ContinuationParams(p_min=-2.5, p_max=2.0))
    ref = continue_branch(Cubic(), _start(1.0, -2.0), -2.0, params=ContinuationParams(p_min=-2.5, p_max=2.0))
    assert len(res.points) == len(ref.points)  # mean-weighted norm: same steps for any N
    assert [f.point.p for f in res.folds] == pytest.approx([f.point.p for f in ref.folds], rel=1e-10)


def test_negative_ds_goes_down():
    res = continue_branch(Cubic(), _start(1.0, 2.0), 2.0,
                          params=ContinuationParams(ds=-0.05, p_min=-2.0, p_max=2.5))
    assert res.success and res.points[1].p < 2.0
    assert [f.kind for f in res.folds] == ["lower", "upper"]


class Broken(Cubic):
    """The residual is undefined (NaN) for p > 0.2: the branch cannot be continued past it."""

    def residual(self, u, p):
        return super().residual(u, p) if p <= 0.2 else np.array([np.nan])


def test_step_floor_gives_failure_status():
    res = continue_branch(Broken(), _start(1.0, -2.0), -2.0, params=ContinuationParams(p_min=-3, p_max=3))
    assert res.status == "step_too_small" and not res.success
    assert "ds_min" in res.message
    assert res.points[-1].p <= 0.2


def test_max_steps_and_max_folds_status():
    res = continue_branch(Cubic(), _start(1.0, -2.0), -2.0, params=ContinuationParams(max_steps=3))
    assert res.status == "max_steps" and len(res.points) == 4 and not res.success
    res = continue_branch(Cubic(), _start(1.0, -2.0), -2.0, params=ContinuationParams(max_folds=1))
    assert res.status == "max_folds" and len(res.folds) == 1 and res.success


def test_start_failure_is_reported():
    res = continue_branch(Broken(), np.array([0.0]), 1.0)
    assert res.status == "start_failed" and not res.success and res.points == []


def test_newton_fixed_p():
    u = newton_fixed_p(Cubic(), np.array([2.0]), 0.0)
    assert u[0] == pytest.approx(1.0, rel=1e-14)
    assert newton_fixed_p(Broken(), np.array([2.0]), 1.0) is None


@pytest.mark.parametrize("kw", [
    dict(ds=0.0), dict(ds=1.0, ds_max=0.5), dict(ds_min=0.1, ds=0.05), dict(ds_min=-1.0),
    dict(p_min=1.0, p_max=0.0), dict(newton_tol=0.0), dict(max_steps=0), dict(max_angle=-1.0),
    dict(p_scale=float("inf")), dict(ds=float("nan")), dict(max_folds=0), dict(newton_max_iter=2.5),
    dict(ds_grow=0.5),
])
def test_params_validation(kw):
    with pytest.raises(ValueError):
        ContinuationParams(**kw)
