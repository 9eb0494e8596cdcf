"""The branch from the rest shape followed in one launch (drod.der.follow_batch, the fast path of
relax_from_rest / ``drod relax``): its derivatives, its agreement with the ramp engine, and its
refusal to step over folds, tight fold pairs included."""

import math

import numpy as np
import pytest

from drod.der import RelaxParams, RodProblem, relax
import kernel_probes as K
from drod.der import model as dm
from drod.der.relax import FollowParams, follow_batch
from drod.ramp import RampParams, relax_from_rest, run_ramp

NEWTON = RelaxParams(method="newton", tol=1e-13)


def _branch_state(n, alpha, N):
    """An equilibrium of the rest-shape branch polished by Newton to 1e-13 rad."""
    phi = relax_from_rest(n, alpha, N).phi
    return relax(n, alpha, N, phi0=phi, params=NEWTON).phi


def test_second_tangent_is_the_derivative_of_the_branch():
    # d^2 phi / d alpha^2 against central differences of branch states at alpha +- d: the error of
    # the difference quotient is O(d^2) (measured 1.2e-4, 1.0e-5, 1.1e-6 relative at d = 1, 0.3,
    # 0.1), so it must fall ~11x from d = 0.3 to 0.1 and be ~1e-6 at d = 0.1
    n, alpha, N = 2.0, 100.0, 50
    rod = dm.RodModel(n, N)
    phi = _branch_state(n, alpha, N)
    t = dm.tangent(rod, phi, alpha)
    t2 = dm.second_tangent(rod, phi, alpha)
    errors = []
    for d in (0.3, 0.1):
        up = relax(n, alpha + d, N, phi0=phi + d * t, params=NEWTON).phi
        down = relax(n, alpha - d, N, phi0=phi - d * t, params=NEWTON).phi
        errors.append(np.max(np.abs((up - 2 * phi + down) / d**2 - t2)) / np.max(np.abs(t2)))
    assert 8.0 < errors[0] / errors[1] < 14.0  # (0.3 / 0.1)^2 = 9, plus the next term
    assert errors[1] < 5e-6
    assert dm.second_tangent(rod, phi, alpha, t=t) == pytest.approx(t2, rel=0, abs=0)


def test_compiled_branch_derivatives_match_the_numpy_reference():
    rod = dm.RodModel(3.0, 80)
    phi = _branch_state(3.0, 250.0, 80)
    t1, t2 = K.probe_branch_derivatives(250.0, phi)
    # the same arithmetic in another order: agreement to rounding of the Thomas sweeps (1e-12 relative)
    assert np.max(np.abs(t1 - dm.tangent(rod, phi, 250.0))) < 1e-12 * np.max(np.abs(t1))
    assert np.max(np.abs(t2 - dm.second_tangent(rod, phi, 250.0))) < 1e-12 * np.max(np.abs(t2))
    # on a saddle (Newton from the midpoint of n = 2's two minima at alpha = 170, as in
    # test_fast.py) the Hessian is indefinite: refused
    a = relax_from_rest(2, 170.0, 40).phi
    b = relax(2, 170.0, 40, phi0=relax(2, 250.0, 40).phi).phi
    saddle = relax(2, 170.0, 40, phi0=0.5 * (a + b), params=NEWTON)
    assert saddle.converged and not saddle.stable
    assert K.probe_branch_derivatives(170.0, saddle.phi) is None


@pytest.mark.parametrize("n, alpha, N", [(2.0, 50.0, 100), (2.0, 100.0, 100), (2.0, 170.0, 100),
                                         (2.0, 100.0, 400), (3.0, 290.0, 100), (7.1, 1000.0, 200),
                                         (7.0, 1377.0, 140)])
def test_followed_branch_is_the_ramps_equilibrium(n, alpha, N):
    # the ramp engine in steps of 10 (its own predictor, continuity test and relaxations) and the
    # followed branch end on the same equilibrium: both within tol = 1e-10 rad of it. n = 7 passes
    # the sharp bend near alpha = 1190 just below the birth of a fold pair (n = 7.0225), which
    # needs load steps below 1e-3 alpha (FollowParams.min_step)
    f = follow_batch([RodProblem(n, alpha, N, allow_coarse=True)])[0]
    assert f.path == "reached" and f.alpha_reached == alpha
    assert f.result.converged and f.result.stable and f.result.alpha == alpha
    ramp = run_ramp(n, N, RampParams(path=(0.0, alpha), step=10.0), allow_coarse=True)
    assert ramp.success and not ramp.jumps
    assert np.max(np.abs(f.result.phi - ramp.last_result.phi)) < 1e-9
    fast = relax_from_rest(n, alpha, N, allow_coarse=True)
    assert fast.converged and "one launch" in fast.message and np.array_equal(fast.phi, f.result.phi)


@pytest.mark.parametrize("n, alpha, N", [(2.0, 200.0, 100), (2.0, 181.0, 100), (3.0, 300.0, 100)])
def test_path_past_the_first_fold_is_not_reached(n, alpha, N):
    # the N = 100 ramps jump at 180.559 (n = 2) and 299.455 (n = 3; tools/check_follow.py): the path
    # stops below the fold and relax_from_rest's ramp reports the snap
    f = follow_batch([RodProblem(n, alpha, N)])[0]
    assert f.path in ("step_underflow", "budget") and f.result is None and f.alpha_reached < alpha
    r = relax_from_rest(n, alpha, N)
    assert r.status == "snapped" and "SNAPPED" in r.message


def test_path_does_not_step_over_a_tight_fold_pair():
    # n = 1.48 is just past the birth of its first fold pair (n = 1.47741): the pair is 0.019 wide
    # (reference 57.3996 / 57.3807; the N = 100 ramp jumps up at 57.4063, down at 57.3881). Load
    # steps of ~5 would cross it whole; the path must stop below the upper fold for every target past it.
    up = run_ramp(1.48, 100, RampParams(path=(0.0, 70.0), step=2.0)).jumps
    assert len(up) == 1 and up[0].direction == "up"
    for alpha in (57.5, 58.0, 60.0, 70.0):
        f = follow_batch([RodProblem(1.48, alpha, 100)])[0]
        assert f.path != "reached" and f.alpha_reached < up[0].bracket[1]
    r = relax_from_rest(1.48, 58.0, 100)
    assert r.status == "snapped"
    lo, hi = (float(v) for v in r.message.split("fold in [", 1)[1].split("]", 1)[0].split(","))
    assert lo <= up[0].alpha <= hi
    below = follow_batch([RodProblem(1.48, 57.3, 100)])[0]  # between the folds: the pre-fold state
    ramp = run_ramp(1.48, 100, RampParams(path=(0.0, 57.3), step=2.0))
    assert below.path == "reached" and np.max(np.abs(below.result.phi - ramp.last_result.phi)) < 1e-9


def test_batch_is_bit_identical_to_single_rods_and_deterministic():
    problems = [RodProblem(2.0, 100.0, 100), RodProblem(3.0, 250.0, 60), RodProblem(2.0, 200.0, 100),
                RodProblem(5.0, 500.0, 100, eigenvalue=False)]
    batch = follow_batch(problems)
    again = follow_batch(problems)
    for p, b, a in zip(problems, batch, again):
        one = follow_batch([p])[0]
        for x in (one, a):
            assert (x.path, x.steps, x.rejected, x.newton, x.alpha_reached) == (b.path, b.steps, b.rejected, b.newton, b.alpha_reached)
            if b.result is not None:
                assert np.array_equal(x.result.phi, b.result.phi) and x.result.residual == b.result.residual
    assert batch[2].result is None and math.isnan(batch[3].result.min_eigenvalue)


def test_newton_method_follows_too_and_bad_arguments_are_refused():
    f = follow_batch([RodProblem(2.0, 100.0, 100)], params=RelaxParams(method="newton"))[0]
    ref = follow_batch([RodProblem(2.0, 100.0, 100)])[0]
    assert f.result.converged and f.result.method == "newton"
    assert np.max(np.abs(f.result.phi - ref.result.phi)) < 1e-9
    with pytest.raises(ValueError, match="methods"):
        follow_batch([RodProblem(2.0, 100.0, 100)], params=RelaxParams(method="viscous"))
    with pytest.raises(ValueError, match="phi0"):
        follow_batch([RodProblem(2.0, 100.0, 100, phi0=np.zeros(100))])
    with pytest.raises(ValueError, match="empty"):
        follow_batch([])
    for bad in ({"continuity_tol": 0.0}, {"first_step": -1.0}, {"min_step": 2.0}, {"max_steps": 0},
                {"growth": 0.5}, {"max_newton": 1.5}, {"contraction": 0.0}, {"growth": math.inf}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            FollowParams(**bad)
