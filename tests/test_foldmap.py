"""The fold map (drod.reference.foldmap, drod folds) and the tight-pair DER scenario.

Independent references: finite differences (the fold system's Jacobian), compute_branch (fold
counts, alphas and order at fixed n: one-parameter continuation in alpha, a different method and
grid), the issue's shooting data for n = 1.478 / 1.48, and the DER at two resolutions.
"""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
from threadpoolctl import threadpool_limits

from drod.reference import compute_branch, default_alpha_max
from drod.reference.bvp import ChebyshevGrid
from drod.reference.foldmap import FoldMapParams, FoldSystem, compute_fold_map, trace_fold_curve

N_LO, N_HI = 1.3, 2.9  # holds the first two births (n ~ 1.477 and ~ 2.604, results/foldmap)


@pytest.fixture(scope="module")
def fmap():
    return compute_fold_map(N_LO, N_HI, workers=1, confirm=True)


def test_fold_system_jacobian_matches_finite_differences():
    grid = ChebyshevGrid.get(48)
    br = compute_branch(2.0, alpha_max=default_alpha_max(2.0))
    f = br.folds[0]
    system = FoldSystem(grid, alpha_ref=50.0)
    rng = np.random.default_rng(0)
    u = system.pack(br.grid.interpolant(f.solution.theta_nodes)(grid.s), f.alpha)
    u = u + 1e-2 * rng.standard_normal(u.size)  # off the fold curve: g != 0, the general case
    system.set_borders(u, 2.0)
    J = system.jacobian(u, 2.0)
    d = rng.standard_normal(u.size)
    h = 1e-6
    fd = (system.residual(u + h * d, 2.0) - system.residual(u - h * d, 2.0)) / (2 * h)
    # the fold row g: central differences are exact to O(h^2) ~ 1e-12 plus round-off / h ~ 1e-9
    assert abs(J[-1] @ d - fd[-1]) < 1e-6 * max(1.0, abs(fd[-1]))
    # the rod rows: D2's entries ~ M^4 / 16 = 3e5 make the round-off of the difference ~1e-4
    assert np.max(np.abs(J[:-1] @ d - fd[:-1])) < 1e-3 * np.max(np.abs(fd[:-1]))
    dn = (system.residual(u, 2.0 + h) - system.residual(u, 2.0 - h)) / (2 * h)
    np.testing.assert_allclose(system.jacobian_p(u, 2.0), dn, atol=1e-6)  # dF/dn exact: linear in n


def test_cusps_located_by_the_cusp_condition_and_confirmed_both_sides(fmap):
    assert [c.kind for c in fmap.cusps] == ["birth", "birth"]
    for c in fmap.cusps:
        # q of (7) vanishes at a cusp; round-off of the bordered solves is ~1e-14
        assert abs(c.q_relative) < 1e-8
        assert c.confirmed is True
        assert c.folds_below == [] and len(c.folds_above) == 2  # births: the pair exists above
    # the issue's shooting (an independent method) finds the first pair at n = 1.478, so the
    # first birth lies below; the map has no folds just below its cusp
    first = fmap.cusps[0]
    assert 1.4 < first.n < 1.478
    assert fmap.fold_count(first.n - 1e-4) == 0 and fmap.fold_count(first.n + 1e-4) == 2


def test_cusp_location_converged_to_1e_6_in_n():
    """The same cusp on two grids and from two seeds: the location error in n is far below 1e-6."""
    br = compute_branch(1.6, alpha_max=default_alpha_max(1.6))
    f = br.folds[0]
    ns = []
    for m in (96, 144):
        grid = ChebyshevGrid.get(m)
        c = trace_fold_curve(grid, br.grid.interpolant(f.solution.theta_nodes)(grid.s), f.alpha, 1.6,
                             alpha_ref=50.0, n_lo=1.4, n_hi=1.65, alpha_cap=1e4)
        assert c.status == "ok" and int(c.is_cusp.sum()) == 1
        ns.append(float(c.n[c.is_cusp][0]))
        # the cusp is the curve's minimum in n: every traced point lies at larger n
        assert np.all(c.n >= ns[-1] - 1e-12)
    # Chebyshev convergence: M = 96 and 144 agree to round-off; 1e-8 leaves a factor 100 to 1e-6
    assert abs(ns[0] - ns[1]) < 1e-8


def test_map_matches_the_issues_shooting_data(fmap):
    # the issue: shooting finds the pairs 57.035 / 57.037 (n = 1.478) and 57.381 / 57.400 (n = 1.48);
    # quoted to 3 decimals, so agreement to 2e-3
    for n, (up, lo) in ((1.478, (57.037, 57.035)), (1.48, (57.400, 57.381))):
        folds = fmap.folds_at(n)
        assert [f.kind for f in folds] == ["upper", "lower"]
        assert abs(folds[0].alpha - up) < 2e-3 and abs(folds[1].alpha - lo) < 2e-3


@pytest.mark.parametrize("n", [1.45, 1.7, 2.0, 2.3, 2.8])
def test_fold_count_and_alphas_agree_with_compute_branch(fmap, n):
    br = compute_branch(n, alpha_max=default_alpha_max(n))
    folds = fmap.folds_at(n)
    assert fmap.fold_count(n) == len(br.folds) == len(folds)
    assert all(f.refined for f in folds)
    # same order (branch order = tip-angle order) and kind; the alphas agree to both solvers'
    # resolution (each fold converged to < 2e-10 relative under doubling M, README)
    assert [f.kind for f in folds] == [f.kind for f in br.folds]
    for mine, ref in zip(folds, br.folds):
        assert abs(mine.alpha - ref.alpha) < 1e-8 * ref.alpha


def test_compute_branch_finds_the_tight_pair_just_after_each_birth(fmap):
    """Issue 10 item 1 (branch 'ref''s tunnelling guard): 1e-3 past a birth the pair is ~0.005 wide
    (alpha ~ 57 and 172); compute_branch must find it at the default alpha_max and at a small one."""
    for c in fmap.cusps:
        n = c.n + 1e-3
        pair = [f.alpha for f in fmap.folds_at(n) if abs(f.alpha - c.alpha) < 0.05 * c.alpha]
        assert len(pair) == 2
        for alpha_max in (default_alpha_max(n), 1.3 * c.alpha):
            br = compute_branch(n, alpha_max=alpha_max)
            near = [f.alpha for f in br.folds if abs(f.alpha - c.alpha) < 0.05 * c.alpha]
            assert len(near) == 2, (n, alpha_max, near)


def test_results_do_not_depend_on_blas_threads():
    br = compute_branch(1.6, alpha_max=default_alpha_max(1.6))
    f = br.folds[0]
    grid = ChebyshevGrid.get(64)
    th = br.grid.interpolant(f.solution.theta_nodes)(grid.s)
    out = []
    for threads in (1, 2):
        with threadpool_limits(limits=threads, user_api="blas"):
            c = trace_fold_curve(grid, th, f.alpha, 1.6, alpha_ref=50.0, n_lo=1.55, n_hi=1.65, alpha_cap=1e4)
        out.append(c)
    np.testing.assert_array_equal(out[0].n, out[1].n)  # bit-identical: the map runs on 1 thread
    np.testing.assert_array_equal(out[0].theta, out[1].theta)


def test_params_and_bad_input_are_rejected(capsys):
    from drod.cli import main

    with pytest.raises(ValueError):
        FoldMapParams(ds=1.0, ds_max=0.5)
    with pytest.raises(ValueError):
        compute_fold_map(3.0, 2.0)
    with pytest.raises(ValueError):
        compute_fold_map(0.0, 2.0)
    for argv in (["--n-min", "3", "--n-max", "2"], ["--n-min", "x", "--n-max", "2"],
                 ["--n-min", "1", "--n-max", "2", "--workers", "0"]):
        assert main(["folds", *argv]) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("drod: error:") and len(err.splitlines()) == 1


def test_cli_writes_outputs_and_resumes_to_the_same_numbers(tmp_path):
    from drod.cli import main

    out = tmp_path / "folds"
    cmd = ["folds", "--n-min", "1.4", "--n-max", "1.6", "--out", str(out), "--workers", "1", "--quiet"]
    assert main(cmd) == 0
    with open(out / "folds_vs_n.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0])[:4] == ["n", "alpha", "kind", "fold_index"]
    assert {r["kind"] for r in rows} == {"upper", "lower", "cusp"}
    cusps = json.loads((out / "cusps.json").read_text())
    assert len(cusps) == 1 and {"n", "alpha", "kind", "confirmed"} <= set(cusps[0])
    assert cusps[0]["confirmed"] is True
    assert (out / "foldmap.png").stat().st_size > 10_000
    first = (out / "folds_vs_n.csv").read_text()
    assert main(cmd + ["--resume"]) == 0
    assert (out / "folds_vs_n.csv").read_text() == first
    assert json.loads((out / "cusps.json").read_text()) == cusps


# --- the DER at a tight pair just past a birth ---------------------------------------------------


def test_n7p1_tight_pair_scenario_jumps_converge_at_second_order():
    """scenarios/n7p1-tight-pair.toml: the DER finds the 3.6-wide pair of n = 7.1 and its jumps
    approach the reference's folds at the DER's O(h^2) (N and N / 2)."""
    from drod.ramp import RampParams, compare_jumps, expected_jumps, load_scenario, run_ramp

    sc = load_scenario("scenarios/n7p1-tight-pair.toml")
    n, path = sc.rod.n, tuple(sc.load.path)
    br = compute_branch(n, alpha_max=1.02 * max(path))  # as drod ramp's reference check
    expected = expected_jumps(path, br.folds)
    assert [d for d, _ in expected] == ["up", "down"]
    up, down = (a for _, a in expected)
    assert 3.0 < up - down < 4.5  # the tight pair the scenario is about (3.6 wide, fold map)
    errors = {}
    for segments in (sc.rod.segments // 2, sc.rod.segments):
        res = run_ramp(n, segments, RampParams(path=path, step=sc.load.step))
        assert res.success, res.message
        jumps = compare_jumps(res.jumps, br.folds, n=n, branch=br)
        assert [j["direction"] for j in jumps] == ["up", "down"]
        errors[segments] = [j["relative_error"] for j in jumps]
    coarse, fine = errors[sc.rod.segments // 2], errors[sc.rod.segments]
    for ec, ef in zip(coarse, fine):
        order = math.log2(ec / ef)
        assert 1.7 < order < 2.3  # O(h^2): the DER is second order (README, tests/test_relax.py)
        # the error at the scenario's N is below the pair's relative width: the DER resolves it
        assert ef < 0.5 * (up - down) / up


def test_results_do_not_depend_on_the_number_of_workers():
    maps = [compute_fold_map(1.4, 1.6, workers=w, confirm=False) for w in (1, 2)]
    assert len(maps[0].curves) == len(maps[1].curves) == 1
    for a, b in zip(maps[0].curves, maps[1].curves):
        np.testing.assert_array_equal(a.n, b.n)  # bit-identical: each task is deterministic
        np.testing.assert_array_equal(a.theta, b.theta)


def test_tunnelling_monitor_changes_sign_only_at_the_cusps_and_ignores_the_borders(fmap):
    # FoldSystem.monitor, the engine's guard (G) on fold curves, is the signed cusp residual: along
    # every traced curve its sign flips exactly between the points on either side of a located cusp
    # (0 there to round-off, ~1e-14) and nowhere else, and re-bordering at another point of the
    # curve (new b, c: new signs and scales of v, w) changes it only by round-off
    system = FoldSystem(fmap.grid, alpha_ref=50.0)
    flips = cusps = 0
    for curve in fmap.curves:
        values = []
        for k in range(len(curve.n)):
            u = system.pack(curve.theta[k], curve.alpha[k])
            system.b = None
            system.set_borders(u, curve.n[k])
            values.append(system.monitor(u, curve.n[k]))
        values = np.array(values)
        at_cusp = np.asarray(curve.is_cusp, dtype=bool)
        assert np.all(np.abs(values[at_cusp]) < 1e-8)
        regular = values[~at_cusp]
        flips += int(np.sum(np.sign(regular[1:]) != np.sign(regular[:-1])))
        cusps += int(at_cusp.sum())
        k = len(curve.n) // 3
        u = system.pack(curve.theta[k], curve.alpha[k])
        system.set_borders(system.pack(curve.theta[k + 5], curve.alpha[k + 5]), curve.n[k + 5])
        assert system.monitor(u, curve.n[k]) == pytest.approx(values[k], rel=1e-9, abs=1e-12)
    assert cusps == len(fmap.cusps) == 2 and flips == cusps
