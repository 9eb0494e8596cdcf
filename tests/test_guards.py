"""Guards: failures are caught and reported, never handed back as equilibria."""

import math

import numpy as np
import pytest

from drod.cli import main
from drod.ramp import RampParams, expected_jumps, run_ramp
from drod.reference import compute_branch
from drod.relax import RelaxParams


def test_diverging_relaxation_stops_the_ramp_with_a_suggestion():
    # dt = 2.7 x (0.9 of the bound) is past the leapfrog stability limit dt < 2 (drod/relax.py)
    res = run_ramp(2, 20, RampParams(path=(0.0, 50.0), step=10.0), relax_params=RelaxParams(dt_factor=1.5))
    assert res.status == "failed"
    assert "diverged" in res.message and "smaller time step" in res.message
    assert all(r["status"] == "converged" for r in res.records)  # nothing diverged was recorded


def test_iteration_cap_is_never_accepted():
    # 50 steps cannot relax a warm start at N = 40 (a relaxation needs ~N * 25 steps at tol 1e-10)
    res = run_ramp(2, 40, RampParams(path=(0.0, 50.0), step=10.0), relax_params=RelaxParams(max_iterations=50))
    assert res.status == "failed"
    assert "did not converge" in res.message
    assert all(r["status"] == "converged" for r in res.records)
    assert all(r["alpha"] == 0.0 for r in res.records)  # only the rest shape, which needs no step


def test_bad_time_step_in_a_scenario_fails_the_command_cleanly(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text(
        "name = 'dt'\n[rod]\nn = 2\nsegments = 20\n[load]\npath = [0.0, 40.0]\nstep = 10.0\n"
        "[relax]\ndt_factor = 1.5\n[reference]\ncompare = false\n[output]\nrerun = false\nfigures = false\n"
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


def test_ramp_with_a_coarse_continuity_tolerance_is_caught(tmp_path, capsys):
    """A continuity tolerance far above the size of the snaps steps over the folds unnoticed; the
    reference check must say so (the n = 2 snaps change the curvature by ~10/L, tools/failure_maps.py)."""
    p = tmp_path / "s.toml"
    p.write_text(
        "name = 'coarse'\n[rod]\nn = 2\nsegments = 30\n[load]\npath = [0.0, 250.0, 0.0]\nstep = 25.0\n"
        "[detect]\ncontinuity_tol = 1000.0\n[output]\nrerun = false\nfigures = false\n"
    )
    assert main(["ramp", str(p), "--out", str(tmp_path / "o"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "warning" in err and "fold was skipped" in err
    import json

    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["reference_check"]["consistent"] is False
