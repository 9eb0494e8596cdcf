"""The result vocabulary (drod.status) and the correctness fixes of issue 19 that live in the core:
each test here failed on the code before its fix (the failure is named in the comment)."""

import dataclasses

import numpy as np

from drod.cli.main import main
from drod.der import RelaxParams, relax
from drod.ramp import RampParams, engine, relax_from_rest, run_ramp

NEWTON = RelaxParams(method="newton")


def test_a_saddle_at_an_intermediate_load_is_not_an_answer(monkeypatch, capsys):
    # issue 19.1: a fallback ramp that stopped on a converged, UNSTABLE state at an intermediate
    # load returned it unchanged (status "converged"), and `drod relax` printed "equilibrium", exit 0.
    # Before: `assert not r.converged` failed (r.converged was True).
    a = relax_from_rest(2, 170.0, 40).phi
    b = relax(2, 170.0, 40, phi0=relax(2, 250.0, 40).phi).phi
    saddle = relax(2, 170.0, 40, phi0=0.5 * (a + b), params=NEWTON)  # Newton from the midpoint: the saddle
    assert saddle.converged and not saddle.stable

    def ramp_ending_on_the_saddle(n, segments, params, **kw):
        return engine.RampResult("failed", "the relaxation converged to an UNSTABLE equilibrium at alpha = 170",
                                 [], [], 0.0, 1, saddle.iterations, None, 1, None, saddle)

    monkeypatch.setattr(engine, "run_ramp", ramp_ending_on_the_saddle)
    r = relax_from_rest(2, 200.0, 40, params=NEWTON)
    assert not r.converged and not r.success and r.status == "failed" and r.alpha == 170.0
    assert r.relaxation is saddle and saddle.status == "converged"  # wrapped, never edited
    assert main(["relax", "--n", "2", "--alpha", "200", "--segments", "40", "--method", "newton"]) == 1
    assert "NOT AN EQUILIBRIUM (failed)" in capsys.readouterr().out


def test_a_resumed_ramp_predicts_with_the_kernels_tangent():
    # issue 19.5: a resumed ramp recomputed the branch tangent with numpy (drod.der.model.tangent),
    # which differs from the kernel's in the last bits (1.4e-20 here), so a resumed ramp's
    # predictor was not the uninterrupted one's. Before: `np.array_equal(...)` was False.
    params = RampParams(path=(0.0, 1000.0), step=50.0)
    res = run_ramp(5, 150, params)
    assert res.success and res.state.tangent is not None
    again = run_ramp(5, 150, params, resume=dataclasses.replace(res.state, tangent=None))
    assert np.array_equal(again.state.tangent, res.state.tangent)
