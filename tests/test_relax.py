"""Dynamic relaxation in Warp kernels: convergence to the reference, batching, failure modes, CLI."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from drod.cli import main
from drod.der.model import RodModel, gradient, hessian, min_eigenvalue, rest_angles
from drod.der.tridiag import thomas_solve
from drod.reference import equilibrium
from drod.der.relax import RelaxParams, RelaxResult, RodProblem, relax, relax_batch
from drod.ramp.engine import DEFAULT_ALPHA_STEP, relax_from_rest

METHODS = ["viscous", "kinetic"]
RESOLUTIONS = [25, 50, 100, 200]


def fitted_order(Ns, errors):
    """Slope of log(error) against log(h = 1/N)."""
    return float(np.polyfit(np.log(1.0 / np.asarray(Ns, float)), np.log(np.abs(errors)), 1)[0])


@pytest.fixture(scope="module")
def reference():
    return {a: equilibrium(2, a) for a in (50.0, 100.0)}


@pytest.fixture(scope="module")
def ladders():
    """relax_from_rest for n = 2 at alpha = 50, 100 and N = 25..200 (both methods), computed once."""
    return {
        (m, a): [relax_from_rest(2, a, N, params=RelaxParams(method=m)) for N in RESOLUTIONS]
        for m in METHODS
        for a in (50.0, 100.0)
    }


# ----------------------------------------------------------------------------- convergence
@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("alpha", [50.0, 100.0])
def test_converges_to_reference_at_second_order(ladders, reference, method, alpha):
    results = ladders[(method, alpha)]
    ref = reference[alpha]
    assert all(r.converged and r.stable for r in results)
    for key in ("tip_x", "tip_y", "clamp_curvature", "tip_angle", "energy"):
        errors = [getattr(r, key) - getattr(ref, key) for r in results]
        # the scheme is second order (cell-centred clamp, midpoint gravity): fitted 2.00-2.03 for
        # these observables; the band +-0.2 leaves room for the pre-asymptotic N = 25 point and
        # fails a first-order (or a superconvergent, i.e. suspiciously cancelling) error alike;
        # the relaxation error (tol 1e-10 rad) is 1e4 below the finest discretisation error
        assert 1.8 <= fitted_order(RESOLUTIONS, errors) <= 2.2, (key, errors)


@pytest.mark.slow
@pytest.mark.parametrize("alpha", [50.0, 100.0])
def test_stability_eigenvalue_converges_to_reference(ladders, reference, alpha):
    # the per-length Hessian's lowest eigenvalue approximates that of the continuum operator
    # -d^2/ds^2 - alpha (1 - s) sin theta (reference eq. (4)) at second order
    errors = [
        min_eigenvalue(RodModel(2, r.segments), r.phi, alpha) - reference[alpha].min_eigenvalue
        for r in ladders[("viscous", alpha)]
    ]
    assert 1.8 <= fitted_order(RESOLUTIONS, errors) <= 2.2  # second order, band as above (measured 2.01-2.02)


@pytest.mark.slow
@pytest.mark.parametrize("alpha", [50.0, 100.0])
def test_discrete_hamiltonian_spread_shrinks_at_second_order(ladders, alpha):
    spreads = [r.hamiltonian_spread for r in ladders[("viscous", alpha)]]
    # dH/ds = 0 in the continuum; O(h^2) discretely (measured 1.95-1.99; band as above)
    assert 1.8 <= fitted_order(RESOLUTIONS, spreads) <= 2.2


@pytest.mark.parametrize("N", [25, 200])
def test_converged_state_is_an_equilibrium_to_tolerance(ladders, N):
    r = ladders[("viscous", 100.0)][RESOLUTIONS.index(N)]
    m = RodModel(2, N)
    step = thomas_solve(*hessian(m, r.phi, 100.0), gradient(m, r.phi, 100.0))
    # the residual bounds the Newton step, an independent numpy recomputation of it must agree
    assert r.residual < RelaxParams().tol
    assert np.abs(step).max() <= RelaxParams().tol
    assert r.nodes.shape == (N + 1, 2) and r.phi.shape == (N,)
    assert r.tip_x == r.nodes[-1, 0] and r.tip_y == r.nodes[-1, 1]


def test_methods_agree_on_the_equilibrium(ladders):
    for a in (50.0, 100.0):
        for rv, rk in zip(ladders[("viscous", a)], ladders[("kinetic", a)]):
            # both within tol = 1e-10 rad of the same equilibrium; angle errors propagate to tip
            # positions with factor <= 1 (unit length)
            assert np.abs(rv.phi - rk.phi).max() < 1e-9
            assert abs(rv.tip_y - rk.tip_y) < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
def test_iterations_grow_linearly_with_N(ladders, method):
    # the edge-angle Hessian has condition ~N^2, so damped relaxation needs ~N steps (not N^2)
    its = [r.iterations for r in ladders[(method, 100.0)]]
    order = np.polyfit(np.log(RESOLUTIONS), np.log(its), 1)[0]
    assert 0.7 < order < 1.3


# ----------------------------------------------------------------------------- batching
def test_batch_is_bit_identical_to_one_by_one():
    problems = [
        RodProblem(2, 100.0, 40),
        RodProblem(1, 30.0, 25),
        RodProblem(1.5, 0.0, 33),
        RodProblem(2, 50.0, 64, phi0=rest_angles(RodModel(2, 64)) + 0.01),
        RodProblem(0.7, 20.0, 17),
    ]
    for method in METHODS:
        params = RelaxParams(method=method)
        batch = relax_batch(problems, params=params)
        for p, rb in zip(problems, batch):
            r1 = relax(p.n, p.alpha, p.segments, phi0=p.phi0, params=params)
            assert rb.status == r1.status
            assert rb.iterations == r1.iterations
            assert np.array_equal(rb.phi, r1.phi)
            assert rb.energy == r1.energy and rb.residual == r1.residual


def test_zero_load_rest_start_converges_immediately():
    r = relax(2, 0.0, 50)
    assert r.converged and r.iterations == 0
    assert r.clamp_curvature == pytest.approx(-4 * math.pi, rel=1e-14)


def test_relax_from_rest_matches_direct_warm_start():
    # a warm start from the ramp's equilibrium is already converged
    r = relax_from_rest(2, 60.0, 30)
    again = relax(2, 60.0, 30, phi0=r.phi)
    assert again.converged and again.iterations <= RelaxParams().check_interval
    assert np.abs(again.phi - r.phi).max() < 1e-9


def test_ramp_past_the_fold_reports_the_snap():
    # n = 2's primary branch folds near alpha ~ 181 (drod.reference); ramping to 220 must jump there,
    # and the result says so in its status: it is an equilibrium of another branch
    r = relax_from_rest(2, 220.0, 30)
    assert r.status == "snapped" and not r.converged and r.stable
    assert "SNAPPED" in r.message
    lo, hi = (float(v) for v in r.message.split("fold in [", 1)[1].split("]", 1)[0].split(","))
    assert 170.0 < lo < hi < 190.0  # N = 30 shifts the fold by O(h^2), well inside this window
    quiet = relax_from_rest(2, 175.0, 30)  # just below the fold: no false alarm
    assert quiet.status == "converged" and "SNAPPED" not in quiet.message


def test_ramp_observer_sees_every_increment():
    # viscous at 175, 5 below the fold: the explicit methods' one-launch samples are not one smooth
    # branch to the continuity tolerance there (their trapezoid residual is ~0.16/L at K = 16), so
    # the ramp runs, and its observers see every accepted equilibrium in order
    class Seen:
        def __init__(self):
            self.alphas, self.jumps = [], []

        def on_equilibrium(self, record, state):
            self.alphas.append(record.alpha)

        def on_jump(self, jump, state):
            self.jumps.append(jump)

    seen = Seen()
    r = relax_from_rest(2, 175.0, 20, observers=[seen], params=RelaxParams(method="viscous"))
    assert r.converged and "ramp of" in r.message
    assert seen.alphas[0] == 0.0 and seen.alphas[-1] == 175.0 and seen.jumps == []
    assert seen.alphas == sorted(seen.alphas) and np.all(np.diff(seen.alphas) <= DEFAULT_ALPHA_STEP + 1e-9)
    assert f"ramp of {len(seen.alphas)} equilibria" in r.message
    with pytest.raises(ValueError, match="observers"):
        relax_from_rest(2, 10.0, 10, observers=[3])


@pytest.mark.parametrize("method", ["preconditioned", "viscous"])
def test_one_launch_samples_and_the_ramp_agree(method):
    """Far from a fold the one-launch path (the followed branch for the tridiagonal methods, the
    samples for the explicit ones) passes its smooth-branch check; the ramp through the engine
    reaches the same equilibrium (both within tol = 1e-10 rad of it)."""
    from drod.ramp import RampParams, run_ramp

    fast = relax_from_rest(2, 60.0, 40, params=RelaxParams(method=method))
    assert fast.converged and "one launch" in fast.message
    ramp = run_ramp(2, 40, RampParams(path=(0.0, 60.0), step=5.0))
    assert np.abs(ramp.last_result.phi - fast.phi).max() < 1e-9


def test_ramp_step_size_does_not_change_the_equilibrium():
    # viscous: the one-launch samples fail 10 below the fold, so both calls ramp, in steps of 5 and 50
    p = RelaxParams(method="viscous")
    fine = relax_from_rest(2, 170.0, 30, alpha_step=5.0, params=p)
    coarse = relax_from_rest(2, 170.0, 30, params=p)
    assert "ramp of" in fine.message and "ramp of" in coarse.message
    assert np.abs(fine.phi - coarse.phi).max() < 1e-9  # both within tol = 1e-10 rad of the same state


# ----------------------------------------------------------------------------- failure modes
@pytest.mark.parametrize("method", METHODS)
def test_too_large_time_step_is_reported_diverged(method):
    # 3x the default (0.9 of the Gershgorin bound 2): the top bending mode grows every step
    r = relax(2, 50.0, 40, params=RelaxParams(method=method, dt_factor=2.7))
    assert r.status == "diverged" and not r.converged
    assert math.isnan(r.tip_x) and math.isnan(r.clamp_curvature) and not r.stable


def test_absolute_dt_override_is_used():
    # the time step belongs to the explicit schemes (the tridiagonal ones take no time step)
    r = relax(2, 50.0, 40, params=RelaxParams(method="viscous", dt=0.5))
    assert r.converged and r.dt == 0.5
    slow = relax(2, 50.0, 40, params=RelaxParams(method="viscous", dt=6.0))
    assert slow.status == "diverged"


@pytest.mark.parametrize("method", METHODS)
def test_too_few_iterations_is_not_converged(method):
    r = relax(2, 100.0, 50, params=RelaxParams(method=method, max_iterations=7))
    assert r.status == "max_iterations" and not r.converged
    assert r.iterations == 7
    assert r.residual > RelaxParams().tol


def test_ramp_stops_at_first_unconverged_increment():
    r = relax_from_rest(2, 100.0, 30, params=RelaxParams(method="viscous", max_iterations=5))
    assert r.status == "max_iterations"
    # it stops at the first increment (its load capped by the predictor), not later
    assert "ramp stopped" in r.message and 0.0 < r.alpha <= DEFAULT_ALPHA_STEP


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"method": "fire"}, "method"),
        ({"tol": -1.0}, "tol"),
        ({"dt": 0.0}, "dt"),
        ({"dt_factor": math.nan}, "dt_factor"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"max_iterations": 2.5}, "max_iterations"),
        ({"check_interval": 0}, "check_interval"),
        ({"damping": -1.0}, "damping"),
        ({"divergence_factor": 0.0}, "divergence_factor"),
    ],
)
def test_bad_params_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RelaxParams(**kwargs)


def test_bad_problems_rejected():
    with pytest.raises(ValueError, match="n "):
        relax(0, 1.0, 10)
    with pytest.raises(ValueError, match="alpha"):
        relax(2, math.inf, 10)
    with pytest.raises(ValueError, match="segments"):
        relax(2, 1.0, 1)
    with pytest.raises(ValueError, match="shape"):
        relax(2, 1.0, 20, phi0=np.zeros(9))
    with pytest.raises(ValueError, match="empty"):
        relax_batch([])
    with pytest.raises(ValueError, match="RodProblem"):
        relax_batch([(2, 1.0, 10)])
    with pytest.raises(ValueError, match="alpha_step"):
        relax_from_rest(2, 10.0, 10, alpha_step=0.0)
    with pytest.raises(ValueError, match="params"):
        relax(2, 1.0, 20, params={"tol": 1e-3})


def test_result_type_and_dict():
    r = relax(1, 5.0, 20)
    assert isinstance(r, RelaxResult)
    d = r.as_dict()
    assert json.loads(json.dumps(d))["status"] == "converged"


# ----------------------------------------------------------------------------- CLI
def test_cli_json(capsys):
    rc = main(["relax", "--n", "2", "--alpha", "50", "--segments", "40", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    for key in ("clamp_curvature", "tip_x", "tip_y", "tip_angle", "energy", "residual", "iterations", "status", "wall_s"):
        assert key in out
    assert out["status"] == "converged" and out["segments"] == 40 and out["method"] == "preconditioned"
    direct = relax_from_rest(2, 50.0, 40)
    assert out["tip_y"] == direct.tip_y  # deterministic


def test_cli_text_and_unconverged_exit_code(capsys):
    assert main(["relax", "--n", "2", "--alpha", "50", "--segments", "30", "--method", "kinetic"]) == 0
    assert "equilibrium" in capsys.readouterr().out
    rc = main(["relax", "--n", "2", "--alpha", "50", "--segments", "30", "--max-iterations", "3", "--method", "viscous"])
    assert rc == 1
    assert "NOT AN EQUILIBRIUM (max_iterations)" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv",
    [
        ["relax", "--n", "2", "--alpha", "50", "--segments", "1"],
        ["relax", "--n", "-1", "--alpha", "50", "--segments", "10"],
        ["relax", "--n", "2", "--alpha", "50", "--segments", "10", "--method", "nope"],
        ["relax", "--n", "2", "--alpha", "50", "--segments", "10", "--tol", "0"],
    ],
)
def test_cli_bad_arguments(capsys, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("drod: error: ") and err.count("\n") == 1
