"""The tridiagonally preconditioned relaxation and the Newton limit (drod issue 5): same equilibria as
the explicit dynamics, monotone energy, saddles repel, failure statuses, batching, compiled helpers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drod.cli import main
from drod.der.model import RodModel, energy, gradient, hessian, morse_index, rest_angles
from drod.der.tridiag import thomas_solve
from drod.der.relax import RelaxParams, RodProblem, relax, relax_batch
from drod.ramp import relax_from_rest

NEW = ["preconditioned", "newton"]
TOL = RelaxParams().tol


def rounding(model: RodModel, e: float, alpha: float) -> float:
    """The kernel's float64 allowance on an energy comparison: 8 eps (|E| + kappa0^2/2 + |alpha|)."""
    return 8.0 * np.finfo(float).eps * (abs(e) + 0.5 * model.kappa0**2 + abs(alpha))


def mountain_pass_start(N: int, alpha: float = 170.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(A, B, start): n = 2's two stable DER equilibria at alpha = 170 (between the folds 158.5 and
    180.5: the rest-shape branch A, and B reached by snapping at alpha = 250 and unloading) and their
    midpoint, from which Newton converges to the saddle between them (checked in the test)."""
    p = RelaxParams(method="preconditioned")
    a = relax_from_rest(2, alpha, N, params=p)
    b = relax(2, alpha, N, phi0=relax(2, 250.0, N, params=p).phi, params=p)
    assert a.converged and a.stable and b.converged and b.stable
    assert np.abs(a.phi - b.phi).max() > 1.0  # two distinct minima
    return a.phi, b.phi, 0.5 * (a.phi + b.phi)


# ----------------------------------------------------------------------------- same equilibrium
@pytest.mark.parametrize("N", [25, 100])
@pytest.mark.parametrize("alpha", [50.0, 100.0, 175.0])
@pytest.mark.parametrize("method", NEW)
def test_new_methods_reach_the_viscous_equilibrium(method, alpha, N):
    ref = relax(2, alpha, N, params=RelaxParams(method="viscous"))
    r = relax(2, alpha, N, params=RelaxParams(method=method))
    assert ref.converged and r.converged and r.stable, r.message
    # both residuals bound the Newton step ||H^-1 g||_inf <= tol, a first-order estimate of the
    # distance to the same equilibrium; the two states then differ by <= 2 tol (x 1.5 for the
    # second-order remainder of that estimate near the fold, alpha = 175)
    assert np.abs(r.phi - ref.phi).max() <= 3.0 * TOL
    assert r.residual < TOL
    # and they take orders of magnitude fewer steps (viscous needs ~25 N)
    assert r.iterations * 20 < ref.iterations


@pytest.mark.parametrize("N", [50, 200, 400])
def test_preconditioned_step_count_does_not_grow_with_N(N):
    # P^-1 H = I on a stable state: the count is set by the nonlinearity, not by the O(N^2)
    # conditioning; 30 is 2x the worst count measured at n = 2, alpha = 50..180, N = 25..400
    r = relax(2, 175.0, N, params=RelaxParams(method="preconditioned"))
    assert r.converged and r.iterations <= 30


# ----------------------------------------------------------------------------- energy descent
@pytest.mark.parametrize("alpha, N", [(175.0, 50), (300.0, 50), (300.0, 120)])
def test_energy_never_increases_along_the_preconditioned_relaxation(alpha, N):
    # from rest at alpha = 300 the rod snaps past the fold (a large, indefinite start): backtracking
    # and restarts are exercised; the recorded energies must not rise beyond float64 rounding
    K = 200
    r = relax_batch([RodProblem(2, alpha, N)], params=RelaxParams(method="preconditioned"), energy_trace=K)[0]
    assert r.converged and r.stable
    m = RodModel(2, N)
    e = np.concatenate([[energy(m, rest_angles(m), alpha)], r.energy_trace[: r.iterations]])
    assert np.all(np.isfinite(e)) and np.all(np.isnan(r.energy_trace[r.iterations :]))
    assert np.all(np.diff(e) <= rounding(m, e[0], alpha))
    assert e[-1] < e[0] - 1.0  # it did descend (by tens of K/L here)


def test_energy_trace_matches_chunked_relaxations():
    # the in-kernel trace is checked against independent numpy energies of the states reached after
    # k steps (deterministic: a run capped at k steps IS the first k steps of the full run)
    N, alpha = 40, 300.0
    m = RodModel(2, N)
    full = relax_batch([RodProblem(2, alpha, N)], params=RelaxParams(method="preconditioned"), energy_trace=50)[0]
    prev = energy(m, rest_angles(m), alpha)
    for k in range(1, full.iterations):
        r = relax(2, alpha, N, params=RelaxParams(method="preconditioned", max_iterations=k))
        assert r.status == "max_iterations" and r.iterations == k
        e = energy(m, r.phi, alpha)
        # numpy and the kernel sum the same terms in a different order: rounding-level agreement
        assert e == pytest.approx(full.energy_trace[k - 1], abs=rounding(m, e, alpha))
        assert e <= prev + rounding(m, e, alpha)
        prev = e


# ----------------------------------------------------------------------------- saddles
@pytest.mark.parametrize("N", [40, 80])
def test_newton_can_land_on_a_saddle_preconditioned_cannot(N):
    alpha = 170.0
    m = RodModel(2, N)
    phi_a, phi_b, phi0 = mountain_pass_start(N, alpha)
    nt = relax(2, alpha, N, phi0=phi0, params=RelaxParams(method="newton"))
    pc = relax(2, alpha, N, phi0=phi0, params=RelaxParams(method="preconditioned"))
    assert nt.converged and not nt.stable and "UNSTABLE" in nt.message
    assert morse_index(m, nt.phi, alpha) == 1  # numpy cross-check of the kernel's Morse index
    assert pc.converged and pc.stable
    assert pc.energy < nt.energy  # it went downhill, to one of the two minima
    assert min(np.abs(pc.phi - phi_a).max(), np.abs(pc.phi - phi_b).max()) <= 3.0 * TOL
    # the preconditioned end state is a genuine (numpy-checked) equilibrium
    assert np.abs(thomas_solve(*hessian(m, pc.phi, alpha), gradient(m, pc.phi, alpha))).max() <= TOL
    # the saddle repels: from 1e-6 rad off it (far above tol, so the start is not "converged") the
    # preconditioned relaxation still rolls down to a minimum, because P > 0 keeps H's inertia
    kick = 1e-6 * np.random.default_rng(N).standard_normal(N)
    off = relax(2, alpha, N, phi0=nt.phi + kick, params=RelaxParams(method="preconditioned"))
    assert off.converged and off.stable and off.energy < nt.energy - 1e-3


# ----------------------------------------------------------------------------- failure modes
@pytest.mark.parametrize("method", NEW)
def test_new_methods_report_max_iterations(method):
    r = relax(2, 100.0, 50, params=RelaxParams(method=method, max_iterations=2))
    assert r.status == "max_iterations" and not r.converged and r.iterations == 2
    assert "not converged" in r.message and r.residual > TOL


def test_newton_reports_divergence():
    # an uncapped Newton step from the rest shape at alpha = 300 overshoots into a blow-up of the energy
    r = relax(2, 300.0, 50, params=RelaxParams(method="newton", newton_max_step=50.0))
    assert r.status == "diverged" and not r.converged
    assert math.isnan(r.tip_x) and not r.stable


def test_preconditioned_reports_a_stall():
    # with one halving allowed the first (huge, indefinite-start) step cannot be made to descend
    r = relax(2, 100.0, 50, params=RelaxParams(method="preconditioned", max_backtracks=1))
    assert r.status == "stalled" and not r.converged and "stalled" in r.message


# ----------------------------------------------------------------------------- batching
@pytest.mark.parametrize("method", ["viscous", "kinetic"] + NEW)
def test_batch_and_threads_are_bit_identical_to_one_by_one(method):
    problems = [RodProblem(2, a, N) for a, N in ((60.0, 30), (120.0, 45), (175.0, 30), (0.0, 20), (90.0, 61))]
    params = RelaxParams(method=method)
    single = [relax(p.n, p.alpha, p.segments, params=params) for p in problems]
    for threads in (1, 2):
        batch = relax_batch(problems, params=params, threads=threads)
        for a, b in zip(single, batch):
            assert np.array_equal(a.phi, b.phi)
            for key in ("status", "iterations", "residual", "energy", "stable", "tip_x"):
                assert getattr(a, key) == getattr(b, key), key


def test_ramp_from_rest_with_preconditioned_matches_viscous():
    a = relax_from_rest(2, 150.0, 60, params=RelaxParams(method="viscous"))
    b = relax_from_rest(2, 150.0, 60, params=RelaxParams(method="preconditioned"))
    assert a.converged and b.converged
    assert np.abs(a.phi - b.phi).max() <= 3.0 * TOL  # same equilibrium, see the first test
    assert b.iterations * 50 < a.iterations


# ----------------------------------------------------------------------------- validation, CLI
@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"momentum": 1.0}, "momentum"),
        ({"momentum": -0.1}, "momentum"),
        ({"pivot_floor": 0.0}, "pivot_floor"),
        ({"max_backtracks": 0}, "max_backtracks"),
        ({"newton_max_step": -1.0}, "newton_max_step"),
    ],
)
def test_bad_new_params_rejected(kwargs, match):
    with pytest.raises(ValueError, match=match):
        RelaxParams(**kwargs)


def test_bad_batch_options_rejected():
    p = [RodProblem(2, 50.0, 20)]
    with pytest.raises(ValueError, match="threads"):
        relax_batch(p, threads=0)
    with pytest.raises(ValueError, match="energy_trace"):
        relax_batch(p, params=RelaxParams(method="viscous"), energy_trace=5)  # viscous records no trace


@pytest.mark.parametrize("method", NEW)
def test_cli_accepts_new_methods(capsys, method):
    assert main(["relax", "--n", "2", "--alpha", "100", "--segments", "40", "--method", method, "--json"]) == 0
    assert f'"method": "{method}"' in capsys.readouterr().out
