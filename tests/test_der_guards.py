"""Issue 12's DER and ramp-engine items: a failed certification never certifies a jump, a snap from
the rest shape is reported as a snap, unresolved rods are refused, and stability has one definition."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

import drod.ramp.engine as engine
from drod.cli import main
from drod.der import RelaxParams, relax
from drod.der import model as dm
from drod.ramp import RampParams, relax_from_rest, run_ramp


def test_a_failed_certification_relaxation_ends_the_ramp_and_certifies_nothing(monkeypatch):
    """On an up-ramp the only relaxation at a load not above the last accepted one is the
    certification of a candidate jump (relaxing the landing state back). Make exactly those fail:
    the ramp must stop saying so, with no jump recorded (it used to fall through and declare it)."""
    real = engine.relax
    accepted = {"alpha": None}

    class LastAccepted:
        def on_equilibrium(self, record, state):
            accepted["alpha"] = record.alpha

        def on_jump(self, jump, state):
            pass

    def failing_certification(n, alpha, segments, **kw):
        res = real(n, alpha, segments, **kw)
        if accepted["alpha"] is not None and alpha <= accepted["alpha"]:
            return dataclasses.replace(res, status="max_iterations", converged=False, message="forced failure")
        return res

    monkeypatch.setattr(engine, "relax", failing_certification)
    res = run_ramp(2, 30, RampParams(path=(0.0, 200.0), step=5.0), observers=[LastAccepted()])
    assert res.status == "failed"
    assert "certification" in res.message and "not certified" in res.message
    assert res.jumps == []
    assert all(r.alpha < 185.0 for r in res.records)  # nothing past the n = 2 fold was accepted


def test_drod_relax_past_the_fold_exits_1_and_says_snapped(capsys):
    assert main(["relax", "--n", "2", "--alpha", "220", "--segments", "30"]) == 1
    out = capsys.readouterr().out
    assert "ANOTHER branch" in out and "SNAPPED" in out
    assert main(["relax", "--n", "2", "--alpha", "220", "--segments", "30", "--json"]) == 1
    assert '"status": "snapped"' in capsys.readouterr().out


def test_a_step_capped_at_the_localisation_width_is_not_halved_forever():
    # n = 8 at N = 50 (allow_coarse) near alpha = 1525: the predictor cap sets the step to the
    # localisation width, and |target - alpha| exceeded it by an ulp, so "halve while wider than the
    # width" never ended (10^6 relaxations, then a TypeError in relax_from_rest). Now the ramp
    # completes well inside a budget of 5000 (measured: 607 relaxations)
    res = run_ramp(8, 50, RampParams(path=(0.0, 1709.9888572295733), step=50.0, fold_tol=1e-3, max_relaxations=5000),
                   allow_coarse=True)
    assert res.success, res.message
    assert res.relaxations < 5000


def test_relax_from_rest_reports_a_ramp_stopped_by_its_budget(monkeypatch, capsys):
    # a ramp that stops with no failed relaxation to show (its relaxation budget) gives the last
    # accepted equilibrium flagged "failed" at its own, lower load - never a traceback, never "converged"
    real = engine.run_ramp

    def small_budget(n, segments, params, **kw):
        return real(n, segments, dataclasses.replace(params, max_relaxations=3), **kw)

    monkeypatch.setattr(engine, "run_ramp", small_budget)
    r = relax_from_rest(2, 200.0, 40)  # past the fold: the one-launch path falls back to the ramp
    assert r.status == "failed" and not r.converged
    assert r.alpha < 200.0 and "ramp stopped" in r.message and "max_relaxations" in r.message
    assert main(["relax", "--n", "2", "--alpha", "200", "--segments", "40"]) == 1
    assert "NOT AN EQUILIBRIUM (failed)" in capsys.readouterr().out


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["--n", "10", "--alpha", "0", "--segments", "10"], "use at least 100 segments"),
        (["--n", "1000", "--segments", "100", "--alpha", "1"], "use at least 10000 segments"),
        (["--n", "2", "--alpha", "1e9", "--segments", "100"], "estimated error"),
    ],
)
def test_unresolved_rods_are_refused_in_one_line_within_seconds(capsys, argv, fragment):
    t0 = time.perf_counter()
    assert main(["relax", *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("drod: error: ") and err.count("\n") == 1 and "too coarse" in err and fragment in err
    assert time.perf_counter() - t0 < 10.0  # refused before any relaxation (alpha = 1e9 used to hang)


def test_coarse_rods_run_when_asked_and_the_ramp_refuses_them_too():
    with pytest.raises(ValueError, match="too coarse"):
        relax(10, 0.0, 10)
    r = relax(10, 0.0, 10, allow_coarse=True)  # the rest shape is an exact discrete equilibrium
    assert r.converged and r.iterations == 0
    with pytest.raises(ValueError, match="too coarse"):
        run_ramp(4, 4, RampParams(path=(0.0, 100.0), step=5.0))
    with pytest.raises(ValueError, match="too coarse"):
        relax_from_rest(2, 1e6, 100)


def test_resolution_rule_accepts_the_shipped_scenarios_resolutions():
    # quick (n = 2, N = 50, alpha 300), n2/n3-hysteresis (N = 100 to 300 / 700), n5 (N = 150, 3200)
    for n, N, a in [(2, 50, 300.0), (2, 100, 300.0), (3, 100, 700.0), (5, 150, 3200.0)]:
        dm.check_resolution(n, N, a)
        assert dm.estimated_curvature_error(n, N, a) < dm.MAX_CURVATURE_ERROR


@pytest.mark.parametrize("method", ["preconditioned", "viscous"])
def test_stability_has_one_definition(method):
    """The kernel's inertia (acceptance), the records' flag and the numpy reference agree on every
    state, on both sides of n = 2's upper fold and on the unstable middle branch, and agree with the
    sign of the lowest eigenvalue away from round-off."""
    N = 40
    p = RelaxParams(method=method)
    states = [relax(2, a, N, phi0=relax_from_rest(2, min(a, 170.0), N).phi, params=p) for a in (100.0, 170.0, 180.0)]
    # the saddle between the two stable states at alpha = 170, found by Newton from their midpoint
    upper = relax(2, 170.0, N, phi0=relax(2, 250.0, N, params=p).phi, params=p)
    mid = 0.5 * (states[1].phi + upper.phi)
    states.append(relax(2, 170.0, N, phi0=mid, params=RelaxParams(method="newton")))
    model = dm.RodModel(2, N)
    kinds = set()
    for r in states:
        assert r.converged
        assert r.stable == (r.morse_index == 0) == dm.stable(model, r.phi, r.alpha)
        assert r.morse_index == dm.morse_index(model, r.phi, r.alpha)
        lam = dm.min_eigenvalue(model, r.phi, r.alpha)
        assert lam == pytest.approx(r.min_eigenvalue, abs=1e-9 * max(1.0, abs(lam)))  # both bisect to ~4 ulps
        if abs(lam) > 1e-8:
            assert r.stable == (lam > 0)
        kinds.add(r.stable)
    assert kinds == {True, False}  # the saddle was found: both kinds were checked
    records = run_ramp(2, N, RampParams(path=(0.0, 200.0), step=5.0), relax_params=p).records
    assert all(rec.stable and rec.min_eigenvalue > 0 for rec in records)
    assert np.all(np.isfinite([rec.min_eigenvalue for rec in records]))
