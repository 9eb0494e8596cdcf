"""Guards: failures are caught and reported, never handed back as equilibria."""


import numpy as np

from drod.cli import main
from drod.ramp import RampParams, expected_jumps, run_ramp
from drod.reference import compute_branch
from drod.der.relax import RelaxParams


def test_diverging_relaxation_stops_the_ramp_with_a_suggestion():
    # dt = 1.5 x the bound 2 of the explicit leapfrog (drod/relax.py) is past its stability limit
    res = run_ramp(2, 20, RampParams(path=(0.0, 50.0), step=10.0), relax_params=RelaxParams(method="viscous", dt_factor=1.5))
    assert res.status == "failed"
    assert "diverged" in res.message and "smaller time step" in res.message
    assert all(r.status == "converged" for r in res.records)  # nothing diverged was recorded


def test_iteration_cap_is_never_accepted():
    # 50 steps cannot relax a warm start at N = 40 with the explicit scheme (it needs ~25 N steps
    # at tol 1e-10, results/relax/bench.md)
    res = run_ramp(2, 40, RampParams(path=(0.0, 50.0), step=10.0), relax_params=RelaxParams(method="viscous", max_iterations=50))
    assert res.status == "failed"
    assert "did not converge" in res.message
    assert all(r.status == "converged" for r in res.records)
    assert all(r.alpha == 0.0 for r in res.records)  # only the rest shape, which needs no step


def test_bad_time_step_in_a_scenario_fails_the_command_cleanly(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(
        "name = 'dt'\n[rod]\nn = 2\nsegments = 20\n[load]\npath = [0.0, 40.0]\nstep = 10.0\n"
        "[relax]\nmethod = 'viscous'\ndt_factor = 1.5\n[reference]\ncompare = false\n[output]\nrerun = false\nfigures = false\n"
    )
    assert main(["ramp", str(p), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "ramp failed" in err and "diverged" in err and "Traceback" not in err


class _Fold:
    def __init__(self, alpha, kind):
        self.alpha, self.kind = alpha, kind


def test_expected_jumps_of_an_ideal_ramp():
    folds = [_Fold(299.3, "upper"), _Fold(282.8, "lower"), _Fold(615.1, "upper"), _Fold(537.2, "lower")]
    assert expected_jumps([0, 700, 0], folds) == [("up", 299.3), ("up", 615.1), ("down", 537.2), ("down", 282.8)]
    # not past the first upper fold: no jump either way
    assert expected_jumps([0, 290, 0], folds) == []
    # up past the first pair only, down into the bistable range and up again
    assert expected_jumps([0, 400, 290, 0], folds) == [("up", 299.3), ("down", 282.8)]


def _coarse_ramp(tmp_path, capsys, *, n, segments, path, step, continuity_tol):
    import json

    p = tmp_path / "s.toml"
    p.write_text(
        f"name = 'coarse'\n[rod]\nn = {n}\nsegments = {segments}\n[load]\npath = {path}\nstep = {step}\n"
        f"[detect]\ncontinuity_tol = {continuity_tol}\n[output]\nrerun = false\nfigures = false\n"
    )
    rc = main(["ramp", str(p), "--out", str(tmp_path / "o"), "--quiet"])
    err = capsys.readouterr().err.strip()
    return rc, err, json.loads((tmp_path / "o" / "summary.json").read_text())


def test_ramp_with_a_coarse_continuity_tolerance_is_caught(tmp_path, capsys):
    """A continuity tolerance far above the size of the snaps steps over the folds unnoticed; the
    reference check must say so (the n = 2 snaps change the curvature by ~10/L, tools/failure_maps.py).
    Issue 19 changed this test: the run exited 0 with a warning; a result that disagrees with the
    reference is not an answer, so it now exits 1, and summary.json says why."""
    rc, err, summary = _coarse_ramp(tmp_path, capsys, n=2, segments=30, path="[0.0, 250.0, 0.0]", step=25.0,
                                    continuity_tol=1000.0)
    assert rc == 1
    assert err.startswith("drod: ramp failed:") and "fold was skipped" in err and "\n" not in err
    assert summary["reference_check"]["consistent"] is False
    assert summary["success"] is False and "fold was skipped" in summary["failure"]
    assert summary["status"] == "completed"  # the existing keys keep their meaning: the ramp itself ran
    # resuming the complete run says so again (it said "already complete", exit 0)
    assert main(["ramp", str(tmp_path / "s.toml"), "--out", str(tmp_path / "o"), "--quiet", "--resume"]) == 1
    assert "complete and failed" in capsys.readouterr().err


def test_ramp_stepping_over_the_n148_fold_pair_exits_non_zero(tmp_path, capsys):
    """Issue 19's case: n = 1.48 (a narrow fold pair at alpha = 57.38-57.40), N = 60, path [0, 70, 0],
    step 20, continuity_tol 100: the ramp steps over the pair. Before: exit 0 and a warning."""
    rc, err, summary = _coarse_ramp(tmp_path, capsys, n=1.48, segments=60, path="[0.0, 70.0, 0.0]", step=20.0,
                                    continuity_tol=100.0)
    assert rc == 1, err
    assert summary["success"] is False and summary["failure"].startswith("the jumps disagree with the reference")
    assert summary["totals"]["jumps"] == 0 and summary["reference_check"]["consistent"] is False


def test_ramp_that_agrees_with_the_reference_succeeds(tmp_path, capsys):
    rc, err, summary = _coarse_ramp(tmp_path, capsys, n=2, segments=30, path="[0.0, 250.0, 0.0]", step=25.0,
                                    continuity_tol=0.02)
    assert rc == 0, err
    assert summary["success"] is True and summary["failure"] is None


def test_a_failed_reference_branch_is_reported_not_used(tmp_path, capsys, monkeypatch):
    """A reference branch that failed (branch.success false) was never looked at by drod ramp: its
    folds were compared and plotted as if right. Now: one line naming its status, exit 1, and the
    ramp is not run against it."""
    import dataclasses

    import drod.ramp as api
    import drod.ramp.check as check

    real = check.reference_branch_for

    def failed(path, n, **kw):
        return dataclasses.replace(real(path, n, **kw), status="unresolved", message="unresolved: test")

    ran = []
    monkeypatch.setattr(check, "reference_branch_for", failed)
    monkeypatch.setattr(api, "run_ramp", lambda *a, **k: ran.append(1))
    p = tmp_path / "s.toml"
    p.write_text("name = 'ref'\n[rod]\nn = 2\nsegments = 30\n[load]\npath = [0.0, 250.0, 0.0]\nstep = 25.0\n"
                 "[output]\nrerun = false\nfigures = false\n")
    assert main(["ramp", str(p), "--out", str(tmp_path / "o"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("drod: the reference branch") and "unresolved" in err and "\n" not in err
    assert "compare = false" in err and ran == []
    assert not (tmp_path / "o" / "summary.json").exists()


def test_newton_landing_on_a_saddle_is_refused():
    """Newton converges to whatever equilibrium is nearest, saddles included. Started on the
    reference's unstable middle branch of n = 2 (alpha = 170, between the folds 158.5 and 180.5),
    it lands on the DER's saddle; the ramp's stability check must refuse it, every time, and stop."""
    from drod.ramp import RampState

    br = compute_branch(2, alpha_max=200.0)
    k = min((i for i in range(len(br.alpha)) if not br.stable[i]), key=lambda i: abs(br.alpha[i] - 170.0))
    sol = br.solution(k)
    n_seg = 40
    s_edge = (np.arange(n_seg) + 0.5) / n_seg
    phi = sol.theta(s_edge)  # the continuum saddle sampled at the edge midpoints
    start = RampState(leg=0, alpha=float(sol.alpha), phi=phi, step=1.0, n_records=1)
    res = run_ramp(2, n_seg, RampParams(path=(0.0, 200.0), step=1.0), relax_params=RelaxParams(method="newton"), resume=start)
    assert res.status == "failed" and "UNSTABLE" in res.message
    assert res.rejected_unstable > 0
    assert res.records == []  # nothing was accepted
