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


def _n2_branch_and_ramp():
    from drod.ramp import reference_branch_for

    path = (0.0, 200.0)
    ramp = run_ramp(2, 40, RampParams(path=path, step=5.0))
    return path, reference_branch_for(path, 2), ramp


def test_unlocated_folds_are_not_used_as_exact():
    # issue 19.3: Fold.located was ignored by compare_jumps, predict_jumps, stable_pieces and
    # Branch.success. Before: compare_jumps paired the jump with the unlocated fold
    # (reference_matched True) and branch.success stayed True.
    from drod.ramp import compare_jumps, reference_check

    path, branch, ramp = _n2_branch_and_ramp()
    assert ramp.success and [j.direction for j in ramp.jumps] == ["up"]
    assert reference_check(path, branch, compare_jumps(ramp.jumps, branch.folds, n=2, branch=branch)).consistent
    folds = [dataclasses.replace(f, located=False) if f.kind == "upper" else f for f in branch.folds]
    blind = dataclasses.replace(branch, folds=folds, status="left_domain")
    j = compare_jumps(ramp.jumps, blind.folds, n=2, branch=blind)[0]
    assert j["reference_matched"] is False and j["relative_error"] is None
    check = reference_check(path, blind, ramp.jumps)
    assert not check.consistent and check.unlocated == [0] and "only bracketed" in check.message()
    assert not blind.stable_pieces[0].located and branch.stable_pieces[0].located


def _unlocating(real):
    """continue_branch, with every fold it reports marked unlocated (as if its secant locator failed)."""
    def run(*args, **kw):
        res = real(*args, **kw)
        return dataclasses.replace(res, folds=[dataclasses.replace(f, located=False) for f in res.folds])
    return run


def test_a_branch_with_an_unlocated_fold_is_not_a_success(monkeypatch):
    # issue 19.3: Branch.success ignored Fold.located. Before: status "left_domain", success True.
    from drod.reference import bvp, compute_branch

    monkeypatch.setattr(bvp, "continue_branch", _unlocating(bvp.continue_branch))
    br = compute_branch(2, alpha_max=200.0)
    assert br.folds and not br.folds[0].located
    assert br.status == "unlocated_fold" and not br.success and "only bracketed" in br.message


def test_reference_check_of_raw_jumps_compares_their_landing_states():
    # issue 19.7: given raw Jump objects reference_check compared only their directions, and
    # landing_shape_error was never held to a threshold. Before: both checks below were consistent.
    from drod.der import model as dm
    from drod.ramp import compare_jumps, reference_check
    from drod.reference import STATE_MATCH_TOL

    path, branch, ramp = _n2_branch_and_ramp()
    assert reference_check(path, branch, ramp.jumps).consistent  # the real jump passes
    jump = ramp.jumps[0]
    rest = dm.rest_angles(dm.RodModel(2, 40))  # a "landing" state on no reference state at that load
    fake = dataclasses.replace(jump, after=dataclasses.replace(jump.after, phi=rest))
    d = compare_jumps([fake], branch.folds, n=2, branch=branch)[0]
    assert d["landing_shape_error"] > STATE_MATCH_TOL and d["landing_piece"] is None
    for jumps in ([fake], [d]):
        check = reference_check(path, branch, jumps)
        assert not check.consistent and check.landing_mismatch == [0]


def test_a_cusp_keeps_its_locators_flag(monkeypatch):
    # issue 19.3: every cusp was stored with located=True, the locator's own flag thrown away.
    # Before: `cusp.located` was True although the locator reported False.
    from drod.reference import compute_fold_map, foldmap

    monkeypatch.setattr(foldmap, "continue_branch", _unlocating(foldmap.continue_branch))
    fmap = compute_fold_map(1.4, 1.6, confirm=False)
    assert fmap.cusps and all(not c.located and c.status == "unlocated" and not c.success for c in fmap.cusps)
    assert fmap.status == "unlocated" and not fmap.success


def test_every_status_set_is_in_one_place_and_in_the_architecture_doc():
    from pathlib import Path

    from drod import status

    doc = (Path(__file__).resolve().parent.parent / "docs" / "architecture.md").read_text()
    for name, statuses in status.SETS.items():
        assert set(status.SUCCESS[name]) <= set(statuses)
        assert name.upper() in doc and all(s in doc for s in statuses), name
    import pytest

    with pytest.raises(RuntimeError, match="not one of the relax statuses"):
        status.check_status("relax", "snapped")  # relax_from_rest's word, not a relaxation's
    r = relax(2, 100.0, 20)
    assert (r.success, r.status) == (True, "converged") and r.message
    f = relax_from_rest(2, 220.0, 30)
    assert (f.success, f.status, f.relaxation.status) == (False, "snapped", "converged")
