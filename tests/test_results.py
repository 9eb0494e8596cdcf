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


def test_numerical_failures_are_not_bad_input(monkeypatch, capsys):
    # issue 19.6: equilibrium() raised a plain ValueError when its continuation failed, so the CLI
    # called a solver failure "bad input" (exit 2). Before: `NumericalFailure` did not exist
    # (ImportError); a failure inside a command gave `drod: error: ...`, exit 2.
    import pytest

    from drod.reference import ReferenceParams, equilibrium
    from drod.status import NumericalFailure
    import drod.cli.continue_ as cont

    with pytest.raises(NumericalFailure, match="max_steps"):
        equilibrium(2, 100.0, params=ReferenceParams(max_steps=2))

    def fails(args):
        equilibrium(2, 100.0, params=ReferenceParams(max_steps=2))

    monkeypatch.setattr(cont, "run", fails)
    assert main(["continue", "--n", "2"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("drod: reference continuation") and err.count("\n") == 1


def test_an_unknown_kernel_status_code_is_reported_not_called_diverged():
    # issue 19.6: codes outside STATUS_NAMES were mapped silently to "diverged".
    # Before: the host layer had no check (a 7 came out as "diverged").
    import pytest

    from drod.der import launch

    assert launch.status_name(launch.STATUS_NAMES, 1, "relaxation") == "converged"
    with pytest.raises(RuntimeError, match="status code 7"):
        launch.status_name(launch.STATUS_NAMES, 7, "relaxation")


def test_warps_native_stderr_filter_drops_only_the_cuda_line(capfd):
    # issue 19.6: the kernel layer pointed fd 2 at /dev/null during wp.init(): anything else written
    # to stderr meanwhile (another thread, a real error) was lost. Before: "keep me" was swallowed
    # (the old _init had no filter, only the /dev/null redirect).
    import os

    from drod.der import launch

    def noisy():
        os.write(2, b"keep me\n")
        os.write(2, b"Warp CUDA warning: Could not find or load the NVIDIA CUDA driver. GPU execution will not be available.\n")
        os.write(2, b"and me\n")
        return 42

    assert launch.filter_native_stderr(noisy) == 42
    err = capfd.readouterr().err
    assert err == "keep me\nand me\n"


def test_a_singular_inner_solve_never_escapes_the_continuation():
    # issue 19.6: a LinAlgError raised by the problem (the fold system's bordered solve) escaped
    # continue_branch / newton_fixed_p, which promise never to raise on a numerical failure.
    # Before: `continue_branch` raised numpy.linalg.LinAlgError.
    from drod.reference.continuation import ContinuationParams, continue_branch, newton_fixed_p

    class Breaks:  # u = p, whose inner solve turns singular for p > 0.5
        def residual(self, u, p):
            if p > 0.5:
                raise np.linalg.LinAlgError("singular matrix")
            return u - p

        def jacobian(self, u, p):
            return np.eye(u.size)

        def jacobian_p(self, u, p):
            return -np.ones(u.size)

    res = continue_branch(Breaks(), np.zeros(3), 0.0, params=ContinuationParams(ds=0.1, ds_max=0.2, p_max=2.0))
    assert not res.success and res.status == "step_too_small" and 0.4 < res.points[-1].p <= 0.5
    assert newton_fixed_p(Breaks(), np.zeros(3), 0.7) is None
