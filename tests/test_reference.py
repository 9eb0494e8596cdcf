"""The spectral reference solver: closed forms, invariants, resolution, folds, stability,
an independent scipy.integrate.solve_bvp cross-check, error handling."""

import math

import numpy as np
import pytest

from drod.reference import (Branch, default_alpha_max, ReferenceParams, Solution, auto_nodes, compute_branch,
                            equilibrium, stable_solutions)

EPS = np.finfo(float).eps

# alpha_max just past the last fold of each n: the last upper fold sits at ~22.8 n^3
# (results/reference/folds.md), so 25 n^3 clears it (the CLI's default rule)
ALPHA_MAX = {1: 500.0, 2: 200.0, 3: 675.0, 4: 1600.0, 5: 3125.0}


@pytest.fixture(scope="module")
def branches():
    cache = {}

    def get(n):
        if n not in cache:
            cache[n] = compute_branch(n, alpha_max=ALPHA_MAX[n])
        return cache[n]

    return get


def _h_scale(sol: Solution) -> float:
    """Magnitude of the terms of H = n3 + theta'^2/2 - alpha y: the scale round-off acts on."""
    s = sol.s_nodes
    return float(np.max(sol.alpha * (1 - s) * np.abs(np.sin(sol.theta(s)))) + np.max(sol.curvature(s) ** 2) / 2
                 + sol.alpha * np.max(np.abs(sol.y(s))))


# ------------------------------------------------------------------------------------ rest shape
@pytest.mark.parametrize("m", [32, 64, 128])
@pytest.mark.parametrize("n", [1, 2, 3.5])
def test_alpha_zero_is_analytic_rest_shape(n, m):
    b = compute_branch(n, alpha_max=10.0, params=ReferenceParams(n_nodes=m))
    sol = b.solution(0)
    assert sol.alpha == 0.0
    k = 2 * math.pi * n
    s = np.linspace(0, 1, 37)
    # round-off of the spectral D (entries ~M^2) acting on theta ~ k: 100 eps M^2 k bounds it
    tol = 100 * EPS * m**2 * k
    np.testing.assert_allclose(sol.theta(s), -k * s, atol=tol)
    np.testing.assert_allclose(sol.x(s), np.sin(k * s) / k, atol=tol)
    np.testing.assert_allclose(sol.y(s), (np.cos(k * s) - 1) / k, atol=tol)
    assert sol.clamp_curvature == pytest.approx(-k, abs=tol)
    assert sol.tip_angle == pytest.approx(-k, abs=tol)
    assert sol.energy == pytest.approx(0.0, abs=tol)
    # lowest eigenvalue of -d2/ds2 with v(0) = 0, v'(1) = 0 is (pi/2)^2 (eigenfunctions
    # sin((k + 1/2) pi s)); the collocation eigenvalue is spectrally exact, round-off ~eps M^4
    assert sol.min_eigenvalue == pytest.approx(math.pi**2 / 4, rel=1e-9)
    assert sol.stable and b.stable[0]


def test_equilibrium_at_zero_and_small_alpha():
    sol = equilibrium(2, 0.0)
    assert sol.clamp_curvature == pytest.approx(-4 * math.pi, abs=1e-9)
    # small alpha: linearised theta = theta0 + alpha theta1 with theta1'' = (1-s) cos(theta0);
    # energy decreases with load (gravity does work): dE/dalpha = int (1-s) sin(theta0) ds < 0? check
    # only the exact identity dE/dalpha = int_0^1 (1 - s) sin(theta) ds at first order:
    a = 1e-3
    s1 = equilibrium(2, a)
    ss = s1.s_nodes
    w = s1.grid.w
    expected = a * float(w @ ((1 - ss) * np.sin(-4 * math.pi * ss)))
    assert s1.energy == pytest.approx(expected, rel=1e-3)  # O(alpha^2) remainder / O(alpha)


# ----------------------------------------------------------------------------------- invariants
@pytest.mark.parametrize("m", [96, 128, 192])
def test_hamiltonian_constant(m):
    b = compute_branch(2, alpha_max=200.0, params=ReferenceParams(n_nodes=m))
    for k in range(0, len(b), 3):
        sol = b.solution(k)
        # H is constant exactly for the ODE; numerically its spread is the round-off of the
        # spectral derivative (relative ~eps * M^2, ||D|| ~ M^2) on the scale of H's terms
        assert sol.hamiltonian_spread <= 10 * EPS * m**2 * _h_scale(sol)
        assert b.hamiltonian_spread[k] == sol.hamiltonian_spread
    h = b.solution(len(b) // 2).hamiltonian(np.linspace(0, 1, 11))
    assert np.ptp(h) <= 10 * EPS * m**2 * _h_scale(b.solution(len(b) // 2))


def test_hamiltonian_detects_underresolution():
    """The spread is a real check: an under-resolved grid violates it."""
    b = compute_branch(5, alpha_max=2000.0, params=ReferenceParams(n_nodes=48))
    worst = max(b.solution(k).hamiltonian_spread / _h_scale(b.solution(k)) for k in range(len(b)))
    assert worst > 1e3 * 10 * EPS * 48**2


def test_energy_matches_quadrature_of_interpolant(branches):
    b = branches(2)
    sol = b.solution(len(b) // 2)
    s = np.linspace(0, 1, 20001)
    k = 4 * math.pi
    f = 0.5 * (sol.curvature(s) + k) ** 2 + sol.alpha * (1 - s) * np.sin(sol.theta(s))
    trap = float(np.sum((f[1:] + f[:-1]) / 2) * (s[1] - s[0]))
    assert sol.energy == pytest.approx(trap, rel=1e-7)  # trapezoid error ~ h^2 f''/12 ~ 1e-8


# ------------------------------------------------------------------------------ folds, stability
@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_folds_are_where_stability_changes(branches, n):
    """The folds (found from the sign of the tangent's alpha-component) are exactly where the
    lowest eigenvalue of the stability operator (computed separately at every point) changes sign,
    and they alternate upper / lower. The count is not asserted from the seed's 2(n - 1) rule,
    which fails at n = 7 (tests/test_foldmap.py checks the counts against the fold map's births)."""
    b = branches(n)
    assert b.success, b.message
    assert all(f.located for f in b.folds)
    kinds = [f.kind for f in b.folds]
    assert kinds == ["upper", "lower"] * (len(kinds) // 2) + ["upper"] * (len(kinds) % 2)
    lam = np.asarray(b.min_eigenvalue)
    changes = np.flatnonzero(np.sign(lam[1:]) != np.sign(lam[:-1]))
    assert len(changes) == len(b.folds) > 0
    # each sign change lies between the branch points that bracket its fold in arclength
    assert [int(k) for k in changes] == [f.index for f in b.folds]


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_auto_resolution_resolves_theta(branches, n):
    """At the default M the top 10 % of Chebyshev modes of theta are at round-off (< 1e-12 of the
    largest; under-resolution shows as an algebraic tail far above that)."""
    b = branches(n)
    assert b.n_nodes == auto_nodes(n, ALPHA_MAX[n])
    assert np.max(b.chebyshev_tail) < 1e-12
    assert np.max(b.chebyshev_tail) > 0  # the diagnostic is computed, not a placeholder


def test_one_winding_has_no_fold(branches):
    b = branches(1)
    assert b.success and b.folds == []
    assert np.all(np.diff(b.alpha) > 0) and np.all(b.stable)


def test_non_integer_windings():
    b = compute_branch(1.5, alpha_max=300.0)
    assert b.success and len(b.folds) % 2 == 0
    assert b.stable[0]


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_stability_changes_exactly_at_folds(branches, n):
    b = branches(n)
    assert b.stable[0] and b.min_eigenvalue[0] == pytest.approx(math.pi**2 / 4, rel=1e-9)
    flips = list(np.nonzero(np.diff(b.stable.astype(int)))[0])
    assert flips == [f.index for f in b.folds]
    lam_scale = np.max(np.abs(b.min_eigenvalue))
    for f in b.folds:
        a0, a1 = f.neighbours
        assert (a0, a1) == (b.alpha[f.index], b.alpha[f.index + 1])
        # the fold lies between its neighbouring points along the branch, so alpha is an extremum
        if f.kind == "upper":
            assert f.alpha >= max(a0, a1)
        else:
            assert f.alpha <= min(a0, a1)
        # bracket: an alpha interval holding the fold, as tight as the locator (fold_tol 1e-10
        # of the step in arclength, p quadratic there: far below 1e-8 relative)
        lo, hi = f.bracket
        assert lo <= f.alpha <= hi and hi - lo < 1e-8 * f.alpha
        # the Jacobian is singular at the fold: the lowest eigenvalue vanishes (to the
        # discretisation's round-off relative to the eigenvalue scale along the branch)
        assert abs(f.solution.min_eigenvalue) < 1e-6 * lam_scale
    for f in b.folds[::2]:
        assert f.kind == "upper"


def test_folds_converged_in_resolution():
    """Doubling M changes every fold by < 1e-8 relative (n = 2 here; n = 2..7 in
    tools/bench_reference.py, results/reference/folds.md: <= 1.7e-10)."""
    for n in (2,):
        am = ALPHA_MAX[n]
        b = compute_branch(n, alpha_max=am)
        b2 = compute_branch(n, alpha_max=am, params=ReferenceParams(n_nodes=2 * auto_nodes(n, am)))
        assert len(b.folds) == len(b2.folds) == 2 * (n - 1)
        for f1, f2 in zip(b.folds, b2.folds):
            assert abs(f1.alpha - f2.alpha) < 1e-8 * f1.alpha
            assert abs(f1.clamp_curvature - f2.clamp_curvature) < 1e-6 * abs(f1.clamp_curvature)


def test_fold_convergence_is_spectral():
    """Fold error vs the converged value decays faster than any power: log error vs M concave
    and the error at M = 96 is below 1e-9 (a 2nd-order method would need M ~ 1e5)."""
    ref = compute_branch(2, alpha_max=200.0, params=ReferenceParams(n_nodes=160)).folds[0].alpha
    ms = [24, 32, 48]
    errs = [abs(compute_branch(2, alpha_max=200.0, params=ReferenceParams(n_nodes=m)).folds[0].alpha - ref)
            for m in ms]
    slopes = np.diff(np.log(errs)) / np.diff(np.log(ms))
    assert slopes[1] < slopes[0] < -4  # steepening algebraic slope = exponential convergence
    assert abs(compute_branch(2, alpha_max=200.0, params=ReferenceParams(n_nodes=96)).folds[0].alpha - ref) < 1e-9 * ref


def test_tunnelling_guard_rod():
    """n = 2's fold pair with a deliberately large ds_max: guarded run = fine run; the same
    run with the angle / distance / Newton-count guards disabled tunnels through the pair."""
    # alpha_scale fixed so that the three runs share the arclength metric
    kw = dict(alpha_scale=400.0 / (4 * math.pi))
    fine = compute_branch(2, alpha_max=200.0, params=ReferenceParams(ds=0.02, ds_max=0.1, **kw))
    coarse = compute_branch(2, alpha_max=200.0, params=ReferenceParams(ds=0.5, ds_max=5.0, **kw))
    off = compute_branch(2, alpha_max=200.0, params=ReferenceParams(**kw,
        ds=0.5, ds_max=5.0, max_angle=3.14, max_distance_ratio=1e6, newton_max_iter=30, newton_easy_iter=30))
    assert len(fine.folds) == len(coarse.folds) == 2
    for f1, f2 in zip(fine.folds, coarse.folds):
        assert f1.kind == f2.kind
        assert f2.alpha == pytest.approx(f1.alpha, rel=1e-9)  # fold locator precision, ~1e-10
    assert coarse.n_rejected > 0
    assert len(off.folds) == 0  # the failure mode: silently missed folds


def test_step_floor_status_not_silent():
    b = compute_branch(2, alpha_max=200.0, params=ReferenceParams(ds_min=0.04, ds=0.05, ds_max=0.4))
    assert b.status == "step_too_small" and not b.success
    assert "ds_min" in b.message


# ---------------------------------------------------------------------- independent cross-check
def _solve_bvp_natural(n, alphas):
    from scipy.integrate import solve_bvp

    k = 2 * math.pi * n
    s = np.linspace(0, 1, 401)
    y = np.vstack([-k * s, -k * np.ones_like(s), np.sin(k * s) / k, (np.cos(k * s) - 1) / k])
    out = {}
    for a in alphas:
        def f(s, y, a=a):
            return np.vstack([y[1], a * (1 - s) * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])])

        def bc(ya, yb):
            return np.array([ya[0], yb[1] + k, ya[2], ya[3]])

        r = solve_bvp(f, bc, s, y, tol=1e-7, max_nodes=100000)
        assert r.success, r.message
        s, y = r.x, r.y
        out[a] = r
    return out


@pytest.mark.parametrize("n", [2, 3])
def test_cross_check_solve_bvp(n):
    alphas = [25.0, 50.0, 75.0, 100.0]  # natural continuation to alpha = 100 (< first fold)
    ref = _solve_bvp_natural(n, alphas)
    for a in (50.0, 100.0):
        sol = equilibrium(n, a)
        r = ref[a]
        # solve_bvp's tol 1e-7 bounds its relative collocation residual; its 4th-order mesh
        # error on these smooth solutions is then ~1e-7, and 1e-6 absolute leaves margin
        assert sol.clamp_curvature == pytest.approx(r.y[1, 0], abs=1e-6)
        assert sol.tip_angle == pytest.approx(r.y[0, -1], abs=1e-6)
        assert sol.tip_x == pytest.approx(r.y[2, -1], abs=1e-6)
        assert sol.tip_y == pytest.approx(r.y[3, -1], abs=1e-6)
        s = np.linspace(0, 1, 50)
        np.testing.assert_allclose(sol.theta(s), r.sol(s)[0], atol=1e-6)


def test_cross_check_unstable_middle_solution(branches):
    """The unstable solution between n = 2's folds also solves the BVP under solve_bvp."""
    from scipy.integrate import solve_bvp

    b = branches(2)
    a = 170.0
    sols = stable_solutions(2, a, branch=b)
    lo, hi = b.folds[0].index, b.folds[1].index
    unstable = [j for j in range(lo + 1, hi + 1) if not b.stable[j]]
    assert unstable == list(range(lo + 1, hi + 1))
    mid = b.solution(unstable[len(unstable) // 2])
    kk = 4 * math.pi
    s = np.linspace(0, 1, 401)
    y0 = np.vstack([mid.theta(s), mid.curvature(s), mid.x(s), mid.y(s)])
    am = mid.alpha
    r = solve_bvp(lambda s, y: np.vstack([y[1], am * (1 - s) * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])]),
                  lambda ya, yb: np.array([ya[0], yb[1] + kk, ya[2], ya[3]]), s, y0, tol=1e-7)
    assert r.success
    assert r.y[1, 0] == pytest.approx(mid.clamp_curvature, abs=1e-6)  # as above
    assert not mid.stable
    assert len(sols) == 2 and all(x.stable for x in sols)


# --------------------------------------------------------------------------- API: equilibrium...
def test_equilibrium_below_first_fold_for_der_helper(branches):
    first = branches(2).folds[0]
    assert first.kind == "upper" and first.alpha > 100.0  # DER helper uses alpha = 50, 100
    for a in (50.0, 100.0):
        sol = equilibrium(2, a)
        assert sol.alpha == a and sol.stable and sol.n == 2.0
        # it lies on the branch: matches the stable_solutions refinement
        (only,) = stable_solutions(2, a, branch=branches(2))
        assert only.clamp_curvature == pytest.approx(sol.clamp_curvature, abs=1e-9)


def test_equilibrium_beyond_first_fold_raises(branches):
    f = branches(2).folds[0]
    with pytest.raises(ValueError, match=f"{f.alpha:.6g}"[:6]):
        equilibrium(2, 200.0)


def test_stable_solutions_bistable_window(branches):
    b = branches(2)
    up, low = b.folds
    a = 0.5 * (up.alpha + low.alpha)
    sols = stable_solutions(2, a, branch=b)
    assert len(sols) == 2  # hysteresis window: both outer pieces
    c = [x.clamp_curvature for x in sols]
    # branch order: the piece connected to the rest shape first
    assert c[0] == pytest.approx(equilibrium(2, a).clamp_curvature, abs=1e-9)
    assert 0 < abs(c[0] - c[1]) < 0.5  # the tight pair the tunnelling guard protects
    for x in sols:
        assert x.alpha == a and x.min_eigenvalue > 0
    assert len(stable_solutions(2, up.alpha + 5.0, branch=b)) == 1
    assert len(stable_solutions(2, low.alpha - 5.0, branch=b)) == 1


def test_solution_vectorised(branches):
    sol = branches(2).solution(10)
    s = np.linspace(0, 1, 12).reshape(3, 4)
    for f in (sol.theta, sol.x, sol.y, sol.hamiltonian, sol.curvature):
        assert f(s).shape == (3, 4)
    assert float(sol.x(1.0)) == pytest.approx(sol.tip_x, abs=1e-13)
    assert float(sol.theta(0.0)) == pytest.approx(0.0, abs=1e-12)


def test_to_rows(branches):
    b = branches(2)
    rows = b.to_rows()
    assert len(rows) == len(b) and isinstance(b, Branch)
    assert set(rows[0]) >= {"alpha", "clamp_curvature", "tip_angle", "tip_x", "tip_y", "energy",
                            "stable", "hamiltonian_spread", "min_eigenvalue"}
    assert rows[0]["stable"] == "true"


def test_deterministic():
    a = compute_branch(2, alpha_max=250.0)
    b = compute_branch(2, alpha_max=250.0)
    assert np.array_equal(a.alpha, b.alpha) and np.array_equal(a.clamp_curvature, b.clamp_curvature)


@pytest.mark.parametrize("call", [
    lambda: compute_branch(0, alpha_max=10.0),
    lambda: compute_branch(-1, alpha_max=10.0),
    lambda: compute_branch(float("nan"), alpha_max=10.0),
    lambda: compute_branch("2", alpha_max=10.0),
    lambda: compute_branch(2, alpha_max=0.0),
    lambda: compute_branch(2, alpha_max=-5.0),
    lambda: compute_branch(2, alpha_max=float("inf")),
    lambda: equilibrium(2, -1.0),
    lambda: equilibrium(True, 1.0),
    lambda: stable_solutions(2, float("nan")),
    lambda: ReferenceParams(n_nodes=4),
    lambda: ReferenceParams(ds=0.0),
    lambda: ReferenceParams(alpha_scale=-1.0),
    lambda: compute_branch(2, alpha_max=10.0, params="fine"),
])
def test_bad_arguments(call):
    with pytest.raises(ValueError):
        call()


# ------------------------------------------------------------------------------------------ CLI
def test_cli_writes_files(tmp_path, capsys):
    import csv
    import json

    from drod.cli import main

    out = tmp_path / "c2"
    assert main(["continue", "--n", "2", "--alpha-max", "200", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "upper" in printed and "lower" in printed and "180.53" in printed
    with open(out / "branch.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert {"alpha", "clamp_curvature", "tip_angle", "tip_x", "tip_y", "energy", "stable",
            "hamiltonian_spread", "min_eigenvalue"} <= set(rows[0])
    assert {r["stable"] for r in rows} == {"true", "false"}
    # issue 19: only points inside [0, alpha_max] are written (the continuation's last step, past
    # alpha_max, used to be the last row)
    assert float(rows[0]["alpha"]) == 0.0 and all(0.0 <= float(r["alpha"]) <= 200.0 for r in rows)
    folds = json.loads((out / "folds.json").read_text())
    assert [f["kind"] for f in folds] == ["upper", "lower"]
    for f in folds:
        assert {"alpha", "clamp_curvature", "bracket", "kind", "tip_angle", "tip_x", "tip_y", "index",
                "neighbours"} <= set(f)
        assert len(f["bracket"]) == 2
        # issue 12 item 7: the bracket contains the fold (it used to hold the neighbours' alphas)
        assert f["bracket"][0] <= f["alpha"] <= f["bracket"][1]
    for name in ("bifurcation.png", "shapes.png", "hamiltonian.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_default_alpha_max_passes_last_fold(branches):
    from drod.reference import default_alpha_max

    for n in (2, 3, 4, 5):
        assert default_alpha_max(n) == ALPHA_MAX[n]  # so the fixture's branches are the CLI's
        b = branches(n)
        assert len(b.folds) == 2 * (n - 1)
        assert default_alpha_max(n) > max(f.alpha for f in b.folds)


@pytest.mark.parametrize("argv", [
    ["continue", "--n", "0"], ["continue", "--n", "-2"], ["continue", "--n", "abc"],
    ["continue", "--n", "2", "--alpha-max", "0"], ["continue", "--n", "2", "--alpha-max", "x"],
    ["continue", "--n", "nan"],
    # issue 12: unresolvable before any work (resolution needed above the cap): refused at once
    ["continue", "--n", "2", "--alpha-max", "1e9"], ["continue", "--n", "1000"],
])
def test_cli_bad_arguments(argv, capsys, tmp_path):
    from drod.cli import main

    assert main(argv + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("drod: error: ") and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("n", [2, 3])
def test_stable_pieces_lie_between_folds_and_solutions_at_finds_each(n):
    """Piece k runs from the k-th lower fold (the rest shape for k = 0) to the (k+1)-th upper fold;
    in a bistable window solutions_at returns one stable solution per piece, each a solution of
    the discretised BVP (residual at round-off) and distinct from the others."""
    b = compute_branch(n, alpha_max=default_alpha_max(n))
    uppers = [f.alpha for f in b.folds if f.kind == "upper"]
    lowers = [f.alpha for f in b.folds if f.kind == "lower"]
    pieces = b.stable_pieces
    assert len(pieces) == len(uppers) + 1
    assert pieces[0].alpha_min == 0.0
    for k, p in enumerate(pieces):
        assert p.index == k
        if k < len(uppers):
            assert p.alpha_max == uppers[k]
        if k > 0:
            assert p.alpha_min == lowers[k - 1]
    alpha = 0.5 * (uppers[0] + lowers[0])  # inside the first bistable window
    found = b.solutions_at(alpha)
    assert [p.index for p, _ in found] == [0, 1]
    prob = b.problem()
    for _, s in found:
        assert s.stable
        # 1e-6: Newton's tol 1e-9 on the update, times the D2 scale ~M^4 ~ 1e8 .. far below O(1)
        assert np.max(np.abs(prob.residual(s.theta_nodes, alpha))) < 1e-6
    assert abs(found[0][1].tip_angle - found[1][1].tip_angle) > 0.1


# ------------------------------------------------------------------- tunnelling after pair births
# (n, alpha_max, the pair's alphas as given by issue 10: shooting finds three solutions between
# them, an independent check; rounded there to ~1e-3). alpha_max None = the CLI default 25 n^3.
# The old arclength weight (alpha_scale ~ alpha_max) stepped over each of these pairs.
BIRTHS = [
    (1.478, None, (57.035, 57.037)), (1.478, 281.0, (57.035, 57.037)), (1.48, 281.0, (57.381, 57.400)),
    (1.48, 2000.0, (57.381, 57.400)), (2.606, None, (172.67, 172.68)), (3.717, 1483.9, (345.85, 345.87)),
    (5.924, 1200.0, (864.74, 864.76)),
]


@pytest.mark.parametrize("n, alpha_max, pair", BIRTHS)
def test_tight_pair_just_after_birth_found_for_any_alpha_max(n, alpha_max, pair):
    am = default_alpha_max(n) if alpha_max is None else alpha_max
    b = compute_branch(n, alpha_max=am)
    assert b.success, b.message
    # the pair: an upper fold and the lower fold right after it, within the quoted window
    # (tolerance 0.01: the values are rounded to 2-3 decimals)
    lo_a, hi_a = pair
    tight = [(f, g) for f, g in zip(b.folds, b.folds[1:])
             if f.kind == "upper" and g.kind == "lower" and abs(f.alpha - hi_a) < 0.01 and abs(g.alpha - lo_a) < 0.01]
    assert len(tight) == 1, [f.alpha for f in b.folds]
    assert len(b.folds) % 2 == 0 and all(f.located for f in b.folds)


def test_fold_count_independent_of_alpha_scale_and_blas_threads():
    """The guard is scale-free: a deliberately coarse arclength weight (alpha_scale 1e4, i.e. one
    unit of arclength = 1e4 in alpha), a fine one, and two BLAS threads give the same folds."""
    ref = compute_branch(1.48, alpha_max=281.0)
    for prm in (ReferenceParams(alpha_scale=1e4, ds_max=2.0), ReferenceParams(alpha_scale=3.0),
                ReferenceParams(blas_threads=2)):
        b = compute_branch(1.48, alpha_max=281.0, params=prm)
        assert [f.kind for f in b.folds] == [f.kind for f in ref.folds] == ["upper", "lower"]
        # fold locator precision ~1e-10 relative; the two runs differ only in their steps
        assert [f.alpha for f in b.folds] == pytest.approx([f.alpha for f in ref.folds], rel=1e-9)


# ------------------------------------------------------------------------- issue 12 failure modes
def test_unresolved_branch_is_not_a_success():
    """n = 2 up to alpha 2000 on 24 Chebyshev intervals: the tail is far above round-off; the
    branch says "unresolved" instead of "left_domain" (it used to report success)."""
    b = compute_branch(2, alpha_max=2000.0, params=ReferenceParams(n_nodes=24))
    assert b.status == "unresolved" and not b.success
    assert "Chebyshev tail" in b.message and np.max(b.chebyshev_tail) > 1e-8


def test_cli_refuses_unresolved_branch(tmp_path, capsys, monkeypatch):
    import drod.reference as ref_mod
    from drod.cli import main

    real = ref_mod.compute_branch
    monkeypatch.setattr(ref_mod, "compute_branch",
                        lambda n, alpha_max: real(n, alpha_max=alpha_max, params=ReferenceParams(n_nodes=24)))
    assert main(["continue", "--n", "2", "--alpha-max", "2000", "--out", str(tmp_path / "o")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("drod: ") and "unresolved" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()  # never written out as a result


def test_equilibrium_failure_is_value_error():
    """A continuation that cannot reach alpha (max_steps = 2) used to raise RuntimeError, which the
    CLI does not catch; now a ValueError naming the status."""
    with pytest.raises(ValueError, match="max_steps"):
        equilibrium(2, 100.0, params=ReferenceParams(max_steps=2))


def test_too_fine_resolution_refused_up_front():
    import time

    t0 = time.perf_counter()
    with pytest.raises(ValueError, match="cap"):
        compute_branch(1000, alpha_max=default_alpha_max(1000))
    assert time.perf_counter() - t0 < 1.0  # refused before any work (it used to run for minutes)


def test_stability_eigenvalue_weak_form_matches_collocation(branches):
    """The lowest eigenvalue along the branch (certified inverse iteration on the symmetric weak
    form of (4)) against two independent computations: the weak form's direct symmetric solve and
    the collocation operator's nonsymmetric eigenvalues (a different discretisation; both are
    spectrally accurate, so they agree to round-off ~1e-10 times the eigenvalue scale)."""
    b = branches(3)
    g = b.grid
    scale = max(1.0, float(np.max(np.abs(b.min_eigenvalue))))
    for k in range(0, len(b), max(1, len(b) // 6)):
        th, a = b.theta_nodes[k], b.alpha[k]
        q = a * (1 - g.s) * np.sin(th)
        assert b.min_eigenvalue[k] == pytest.approx(g.lowest_eigenvalue(q), abs=1e-10 * scale)
        L = -g.D2 - np.diag(q)
        colloc = float(np.min(np.linalg.eigvals((L @ g.P)[1:-1]).real))
        assert b.min_eigenvalue[k] == pytest.approx(colloc, abs=1e-8 * scale)
