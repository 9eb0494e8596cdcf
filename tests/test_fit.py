"""drod fit: synthetic centrelines and photos rendered from the reference model are fitted back.

The truth is independent of the fit's own output: it is the (n, alpha, piece) the synthetic data
were rendered from, placed by a known tilt and scale. Tolerances are the issue's targets: alpha
within 1 % (2 % for the seed's own case n = 2, alpha = 15.3, where 1 % of alpha moves the shape by
under 2 px at 4 px/mm), E within 1.5 %, the right stable piece, and the 95 % interval covering
the truth.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("scipy")

from drod.cli.main import main
from drod.fit import Centreline, fit_centreline, young_modulus
from drod.fit.synthetic import SyntheticFilament, digitised_points, model_solution
from drod.reference import compute_branch, default_alpha_max

# PLA-like density (kg/m^3) for the E checks: any positive value would do, E scales with it
RHO = 1240.0

_BRANCHES: dict = {}


def _branch(n):
    # the fit's own default window (FitParams: max(500, 1.25 * 25 n^3)), shared by the tests
    if n not in _BRANCHES:
        _BRANCHES[n] = compute_branch(n, alpha_max=max(500.0, 1.25 * default_alpha_max(n)))
    return _BRANCHES[n]


def _check(res, spec, tol):
    assert res.piece == spec.piece
    assert abs(res.alpha - spec.alpha) <= tol * spec.alpha, (res.alpha, spec.alpha)
    lo, hi = res.alpha_interval
    assert lo <= spec.alpha <= hi, (res.alpha_interval, spec.alpha)
    # E from the fitted alpha against E from the true alpha, same L, d, rho: E ~ 1/alpha, so this
    # checks the E formula's use of alpha; the 1.5 % is the issue's
    kw = dict(length_mm=spec.length_mm, diameter_mm=spec.diameter_mm, density=RHO, length_tol_mm=1.0,
              diameter_tol_mm=0.02)
    e_fit = young_modulus(res.alpha, res.alpha_interval, **kw)
    e_true = 16 * RHO * 9.80665 * (spec.length_mm * 1e-3) ** 3 / (spec.alpha * (spec.diameter_mm * 1e-3) ** 2)
    assert abs(e_fit["young_modulus_pa"] - e_true) <= 0.015 * e_true
    elo, ehi = e_fit["young_modulus_interval"]
    assert elo <= e_true <= ehi
    assert abs(sum(e_fit["error_budget"].values()) - 1.0) < 1e-12
    # the fitted rotation is the rendered tilt (to a tenth of a degree: 0.1 deg at a 2400 px
    # filament moves the tip by ~4 px, far beyond the sub-pixel fit)
    assert abs(res.rotation_deg - spec.tilt_deg) < 0.1


@pytest.mark.parametrize("n, alpha, piece, tol, noise", [
    (2.0, 15.3, 0, 0.02, 0.5),    # the seed's own case (2 %: see the module docstring)
    (2.0, 170.0, 1, 0.01, 0.5),   # bistable window (158.5 < alpha < 180.5), the state after the snap
    (1.5, 400.0, 1, 0.01, 2.0),   # large alpha, past n = 1.5's only fold pair; coarse digitising
    (3.0, 400.0, 1, 0.01, 0.5),   # n = 3, first snapped piece
])
def test_csv_fit_recovers_alpha_piece_and_interval(n, alpha, piece, tol, noise):
    spec = SyntheticFilament(n=n, alpha=alpha, piece=piece, tilt_deg=2.5)
    branch = _branch(n)
    pts, placed = digitised_points(spec, model_solution(spec, branch=branch), noise_px=noise, seed=3)
    res = fit_centreline(Centreline.from_ordered(pts), n, branch=branch)
    _check(res, spec, tol)
    # the fitted pixels per L and clamp: sub-pixel data, so within 0.5 % and 2 px
    assert abs(res.placement.k - spec.px_per_length) < 5e-3 * spec.px_per_length
    assert np.hypot(*(np.array(res.placement.clamp_px) - placed.clamp)) < 2.0
    # every other stable piece fits worse
    assert all(p.rms_px > res.rms_px for p in res.pieces if p.piece != res.piece)
    # a level camera: the perspective is not taken for a pitch
    assert res.status == "fitted" and not res.systematic["perspective_fitted"]


def test_fit_that_misses_by_more_than_half_a_filament_width_is_refused():
    """FitParams.max_rms_widths: points with 2 px noise fit at ~2.0 px RMS, far inside the
    0.5 %-of-L limit (12 px at 2400 px per L), so they fit when no width is known; told the
    filament is 3 px wide (a photo's measured width), the same points miss by ~0.7 widths and
    are refused (a photo's fit that far off follows something else than the filament)."""
    from drod.fit import FitParams
    from drod.fit.fit import FitRefused

    spec = SyntheticFilament(n=2.0, alpha=15.3)
    branch = _branch(2.0)
    pts, _ = digitised_points(spec, model_solution(spec, branch=branch), noise_px=2.0, seed=5)
    res = fit_centreline(Centreline.from_ordered(pts), 2.0, branch=branch)
    assert 0.5 * 3.0 < res.rms_px < FitParams().max_rms_fraction * res.placement.k
    with pytest.raises(FitRefused, match="filament widths"):
        fit_centreline(Centreline.from_ordered(pts, diameter_px=3.0), 2.0, branch=branch)
    # a width the fit stays inside (0.5 x 6 px = 3 px > 2 px RMS): fitted
    assert fit_centreline(Centreline.from_ordered(pts, diameter_px=6.0), 2.0, branch=branch).rms_px < 3.0


def test_stray_piece_near_the_clamp_listed_last_does_not_set_the_mirror():
    """The starts' mirror comes from the direction the data leave the clamp in: the points of
    the leading run within lead_px of the end, not every point that near. A stray piece beside
    the clamp listed after the filament (an extraction appends the sleeve's shadow edge after
    the tip: dev02 of the photo development set, refused with 182 px RMS) must not set it."""
    spec = SyntheticFilament(n=2.0, alpha=15.3)
    branch = _branch(2.0)
    pts, placed = digitised_points(spec, model_solution(spec, branch=branch), noise_px=0.3, seed=4)
    c = np.asarray(placed.clamp, float)
    # a straight stray run 30 px below the clamp, leading back past it (away from the filament)
    stray = c + np.array([5.0, 30.0]) + np.stack([-np.arange(40) * 2.0, np.zeros(40)], axis=1)
    res = fit_centreline(Centreline.from_ordered(np.vstack([pts, stray])), 2.0, branch=branch)
    _check(res, spec, 0.02)
    assert res.placement.clamp_first


def test_csv_fit_mirrored_reversed_with_given_scale_and_hidden_stretches():
    """A photo from behind (mirrored), digitised from the tip to the clamp (reversed), 15 % of
    the length hidden, the scale given: the fit must find the clamp at the data's last point.
    (Seed 5 of this set-up is a 2.6-sigma draw - the truth lies outside its 95 % interval, as it
    should in 1 case of 20; tools/bench_fit.py measures the coverage rate over many seeds.)"""
    spec = SyntheticFilament(n=2.0, alpha=60.0, mirrored=True, tilt_deg=-4.0)
    branch = _branch(2.0)
    pts, placed = digitised_points(spec, model_solution(spec, branch=branch), noise_px=0.5,
                                   hide_fraction=0.15, seed=7)
    res = fit_centreline(Centreline.from_ordered(pts[::-1]), 2.0, k_px_per_length=spec.px_per_length,
                         branch=branch)
    _check(res, spec, 0.01)
    assert res.placement.sigma == -1 and not res.placement.clamp_first
    assert res.placement.k == spec.px_per_length


def test_cli_csv_writes_every_output(tmp_path):
    spec = SyntheticFilament(n=2.0, alpha=100.0)
    pts, _ = digitised_points(spec, model_solution(spec, branch=_branch(2.0)), noise_px=0.5, seed=1)
    src = tmp_path / "curve.csv"
    np.savetxt(src, pts, delimiter=",", header="x,y", comments="", fmt="%.3f")
    out = tmp_path / "fit"
    rc = main(["fit", str(src), "--n", "2", "--mm-per-px", "0.25", "--length-mm", "600", "--diameter-mm",
               "1.75", "--density", str(RHO), "--out", str(out), "--quiet"])
    assert rc == 0
    data = json.loads((out / "fit.json").read_text())
    for key in ("alpha", "alpha_interval", "stable_piece", "rms_residual_mm", "rotation_deg", "clamp_px",
                "scale_mm_per_px", "points_used", "points_rejected", "young_modulus_pa",
                "young_modulus_interval", "error_budget", "other_pieces"):
        assert key in data, key
    assert abs(data["alpha"] - 100.0) < 1.0 and data["stable_piece"] == 0
    assert data["scale_mm_per_px"] == 0.25
    assert set(data["error_budget"]) == {"alpha", "length", "diameter"}
    assert [p["stable_piece"] for p in data["other_pieces"]] == [1]
    rows = (out / "centreline.csv").read_text().splitlines()
    assert rows[0].startswith("x,y,used") and len(rows) == len(pts) + 1
    for name in ("fit.png", "curvature.png", "profile.png"):
        assert (out / name).stat().st_size > 10_000


def _cli_error(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err


def test_cli_bad_csv_input(tmp_path, capsys):
    few = tmp_path / "few.csv"
    few.write_text("x,y\n1,2\n3,4\n5,6\n")
    rc, err = _cli_error(capsys, ["fit", str(few), "--n", "2", "--out", str(tmp_path / "o")])
    assert rc == 2 and len(err) == 1 and err[0].startswith("drod: error: too few centreline points")
    for bad_n in ("0", "-1", "nan"):
        rc, err = _cli_error(capsys, ["fit", str(few), "--n", bad_n])
        assert rc == 2 and len(err) == 1 and "--n" in err[0]
    header = tmp_path / "header.csv"
    header.write_text("u,v\n1,2\n")
    rc, err = _cli_error(capsys, ["fit", str(header), "--n", "2"])
    assert rc == 2 and len(err) == 1 and "x and y" in err[0]


def test_cli_curve_that_fits_no_equilibrium(tmp_path, capsys):
    # a zigzag 2400 px long: no hanging filament looks like it
    t = np.linspace(0.0, 1.0, 1200)
    x = 300 + 200 * np.abs(((t * 8) % 2) - 1)
    y = 100 + 900 * t
    src = tmp_path / "zigzag.csv"
    np.savetxt(src, np.stack([x, y], axis=1), delimiter=",", header="x,y", comments="", fmt="%.3f")
    rc, err = _cli_error(capsys, ["fit", str(src), "--n", "2", "--out", str(tmp_path / "o"), "--quiet"])
    assert rc == 2 and len(err) == 1 and "fits no equilibrium" in err[0]
    assert not (tmp_path / "o" / "fit.json").exists()


skimage = pytest.importorskip("skimage")


def _photo(tmp_path, spec, name, seed=0):
    from PIL import Image

    from drod.fit.synthetic import render_photo

    img, placed = render_photo(spec, model_solution(spec, branch=_branch(spec.n)), seed=seed)
    path = tmp_path / name
    Image.fromarray(img).save(path, quality=98)  # already JPEG-compressed at quality 85 inside
    return path, placed


def test_photo_seed_case_through_the_cli(tmp_path):
    """The seed's experiment, synthetic: n = 2, alpha = 15.3, 1.75 mm filament at 4 px/mm, the
    sleeve at the clamp, a 3 degree tilt, crossings, uneven wall, noise, JPEG."""
    spec = SyntheticFilament(n=2.0, alpha=15.3)
    path, placed = _photo(tmp_path, spec, "seed.jpg")
    out = tmp_path / "fit"
    rc = main(["fit", str(path), "--n", "2", "--mm-per-px", "0.25", "--length-mm", "600", "--diameter-mm",
               "1.75", "--density", str(RHO), "--out", str(out), "--quiet"])
    assert rc == 0
    data = json.loads((out / "fit.json").read_text())
    assert data["stable_piece"] == 0
    assert abs(data["alpha"] - 15.3) <= 0.02 * 15.3  # the 2 % for this case
    assert data["alpha_interval"][0] <= 15.3 <= data["alpha_interval"][1]
    e_true = 16 * RHO * 9.80665 * 0.6**3 / (15.3 * 1.75e-3**2)
    assert abs(data["young_modulus_pa"] - e_true) <= 0.015 * e_true
    assert abs(data["rotation_deg"] - 3.0) < 0.1  # as in _check
    # the clamp is where the filament leaves the sleeve: within 2 px (sub-pixel centreline)
    assert np.hypot(*(np.array(data["clamp_px"]) - placed.clamp)) < 2.0
    # the filament's width from the photo: 1.75 mm within 10 % (antialiased edges count half)
    assert abs(data["diameter_mm_measured"] - 1.75) < 0.175
    # the sleeve was found and is not filament: no used point inside its box
    x0, y0, x1, y1 = data["sleeve_px"]
    rows = np.loadtxt(out / "centreline.csv", delimiter=",", skiprows=1)
    inside = (rows[:, 0] > x0 + 2) & (rows[:, 0] < x1 - 2) & (rows[:, 1] > y0 + 2) & (rows[:, 1] < y1 - 2)
    assert not np.any(inside & (rows[:, 2] == 1))
    # crossings were dropped: the centreline comes in several stretches
    assert len(np.unique(rows[:, 5])) >= 3
    for name in ("fit.png", "curvature.png", "profile.png"):
        assert (out / name).stat().st_size > 10_000


def test_photo_whose_centreline_covers_too_little_of_the_given_length_is_refused(tmp_path, capsys):
    """With the scale given, the centreline must cover at least MIN_PHOTO_COVERAGE of
    L / mm-per-px: the seed's photo (600 mm filament, ~90 % of it extracted) with --length-mm
    2000 (a filament 3.3x longer than what is seen: 27 % covered) is refused with exit 2 and one
    line, where with 600 mm it fits (the test above)."""
    from drod.fit.photofit import MIN_PHOTO_COVERAGE

    spec = SyntheticFilament(n=2.0, alpha=15.3)
    path, _ = _photo(tmp_path, spec, "seed.jpg")
    rc = main(["fit", str(path), "--n", "2", "--mm-per-px", "0.25", "--length-mm", "2000", "--diameter-mm",
               "1.75", "--density", str(RHO), "--out", str(tmp_path / "fit"), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert "covers only" in err[0] and "extraction.png" in err[0]
    covered = int(err[0].split("covers only ")[1].split(" %")[0])
    assert covered < 100 * MIN_PHOTO_COVERAGE and (tmp_path / "fit" / "extraction.png").exists()


def test_photo_snapped_state_in_the_bistable_window(tmp_path):
    from drod.fit.image import extract_centreline, read_photo

    spec = SyntheticFilament(n=2.0, alpha=170.0, piece=1, tilt_deg=-2.0, px_per_mm=3.0)
    path, _ = _photo(tmp_path, spec, "snapped.jpg", seed=4)
    ex = extract_centreline(read_photo(path))
    res = fit_centreline(ex.centreline, 2.0, branch=_branch(2.0))
    _check(res, spec, 0.01)
    other = [p for p in res.pieces if p.piece == 0][0]
    assert other.rms_px > 10 * res.rms_px  # the unsnapped state at the same load is no fit


def test_cli_bad_photos(tmp_path, capsys):
    from PIL import Image

    rng = np.random.default_rng(0)
    blank = np.clip(200 + rng.normal(0, 3, size=(300, 400, 3)), 0, 255).astype(np.uint8)
    Image.fromarray(blank).save(tmp_path / "blank.png")
    rc, err = _cli_error(capsys, ["fit", str(tmp_path / "blank.png"), "--n", "2", "--out", str(tmp_path / "o")])
    assert rc == 2 and len(err) == 1 and "blank" in err[0]
    # a wall with the sleeve alone and a few specks: no filament
    wall = blank.copy()
    wall[100:180, 120:240] = 70
    wall[40:43, 300:303] = 40
    Image.fromarray(wall).save(tmp_path / "sleeve.jpg")
    # each photo its own --out: the output-directory guard refuses one run's directory to another
    rc, err = _cli_error(capsys, ["fit", str(tmp_path / "sleeve.jpg"), "--n", "2", "--out", str(tmp_path / "o2")])
    assert rc == 2 and len(err) == 1 and "no filament" in err[0]
    (tmp_path / "junk.png").write_bytes(b"not an image")
    rc, err = _cli_error(capsys, ["fit", str(tmp_path / "junk.png"), "--n", "2", "--out", str(tmp_path / "o3")])
    assert rc == 2 and len(err) == 1 and "cannot read" in err[0]


# --- the driver's failure paths (issue 19 item 4) and the problem cache (issue 20 item 5) -------

def test_warm_started_newton_that_lands_on_the_unstable_state_is_not_used():
    """Just below n = 2's first upper fold (alpha_f = 180.53), Newton warm-started from the
    stable state 1e-3 below the fold (as far as the model goes) moved along its tangent to alpha 1 % of the piece lower
    converges to the *unstable* state there (found by a scan of such pairs); the piece's model
    must be the stable one, as StablePiece.solution_at gives."""
    from drod.fit import FitParams
    from drod.fit.problem import PieceModels, sampler

    branch = _branch(2.0)
    piece = branch.stable_pieces[0]
    prm = FitParams()
    models = PieceModels(branch, piece, prm, sampler(branch.grid, prm.samples))
    a0 = models.hi - 1e-3
    near = models.add(piece.solution_at(branch, a0))
    a = a0 - 0.01 * (models.hi - models.lo)
    assert not models.warm_start(a, near).stable  # the trap is real
    got = models.get(a)
    assert got is not None and got.sol.stable and models.unstable_warm_starts == 1
    ref = piece.solution_at(branch, a)
    # the same state as the piece's own refinement (both Newton-converged to tol 1e-9)
    assert np.max(np.abs(got.sol.theta_nodes - ref.theta_nodes)) < 1e-6


def test_warm_started_newton_that_lands_on_the_other_stable_piece_is_not_used():
    """In n = 4's bistable window (pieces 0 and 1 share alpha = 452.4..466.2), Newton
    warm-started from piece 0's state 5e-4 below its upper fold (where d theta / d alpha is
    large), moved along its tangent to alpha = 465.27, converges to piece 1's state there:
    stable, so the stability test let it through, and a photo of piece 0 at alpha = 459
    (hard36 of the hard benchmark) was fitted as piece 1 (the pair found by logging the fit).
    The piece's model must be its own state, the one StablePiece.solution_at gives."""
    from drod.fit import FitParams
    from drod.fit.problem import PieceModels, sampler

    branch = compute_branch(4.0, alpha_max=800.0)
    p0, p1 = branch.stable_pieces[:2]
    prm = FitParams()
    models = PieceModels(branch, p0, prm, sampler(branch.grid, prm.samples))
    a0, a = 466.18150014171187, 465.27473103862854
    near = models.add(p0.solution_at(branch, a0))
    trap = models.warm_start(a, near)
    other = p1.solution_at(branch, a)
    # the trap is real: a stable state, piece 1's (both Newton-converged to tol 1e-9)
    assert trap.stable and np.max(np.abs(trap.theta_nodes - other.theta_nodes)) < 1e-6
    got = models.get(a)
    own = p0.solution_at(branch, a)
    assert got is not None and np.max(np.abs(got.sol.theta_nodes - own.theta_nodes)) < 1e-6
    assert models.other_piece_starts == 1
    # the two states are far apart (the tolerance of the membership test is well inside)
    assert np.max(np.abs(own.theta_nodes - other.theta_nodes)) > 1.0


def test_placement_problem_cache_cannot_go_stale():
    """The evaluation cache is keyed on x; every other input is fixed per object, and a problem
    at another alpha is another object (today's code re-used the cached residuals of the old
    alpha when alpha_fixed was changed without a manual reset)."""
    from drod.fit import FitParams
    from drod.fit.problem import PieceModels, PlacementProblem, sampler

    branch = _branch(2.0)
    prm = FitParams()
    models = PieceModels(branch, branch.stable_pieces[0], prm, sampler(branch.grid, prm.samples))
    spec = SyntheticFilament(n=2.0, alpha=60.0)
    pts, _ = digitised_points(spec, model_solution(spec, branch=branch), noise_px=0.5, seed=1)
    p_up = np.stack([pts[:, 0], -pts[:, 1]], axis=1)
    prob = PlacementProblem(p_up, 1, models=models, k_guess=spec.px_per_length, alpha=60.0)
    x = np.array([0.0, p_up[0, 0], p_up[0, 1], np.log(spec.px_per_length)])
    r60 = prob.fun(x).copy()
    r30 = prob.at_alpha(30.0).fun(x)
    assert np.max(np.abs(r60 - r30)) > 1.0  # another alpha, other residuals (px)
    with pytest.raises(AttributeError):
        prob.alpha_fixed = 30.0


def test_unconverged_final_fit_is_a_failure_not_an_answer():
    """least_squares' status is checked: with a budget of 2 evaluations the final fit cannot
    converge, and the fit says so (today: a result from the unconverged parameters, exit 0)."""
    from drod.fit import FitFailed, FitParams

    spec = SyntheticFilament(n=2.0, alpha=60.0)
    branch = _branch(2.0)
    pts, _ = digitised_points(spec, model_solution(spec, branch=branch), noise_px=0.5, seed=1)
    with pytest.raises(FitFailed) as err:
        fit_centreline(Centreline.from_ordered(pts), 2.0, branch=branch, params=FitParams(max_nfev=2))
    assert err.value.status == "not_converged" and isinstance(err.value, RuntimeError)


def _fit_60(**kw):
    spec = SyntheticFilament(n=2.0, alpha=60.0)
    branch = _branch(2.0)
    pts, _ = digitised_points(spec, model_solution(spec, branch=branch), noise_px=0.5, seed=2)
    return fit_centreline(Centreline.from_ordered(pts), 2.0, branch=branch, **kw)


def test_model_failure_inside_the_profile_widens_the_interval_never_narrows_it(monkeypatch):
    """No stable equilibrium found just above the fit (a band of alpha where the model fails)
    must not end the interval there: today it counted as 'outside' and cut the interval's upper
    side to the band's edge; now the failure is counted inside, the interval is at least as wide
    as without the failure, and the result is flagged."""
    from drod.fit.problem import PieceModels

    clean = _fit_60()
    assert clean.status == "fitted" and clean.success and not clean.profile_failures
    lo, hi = clean.alpha_interval
    plo, phi = clean.profile_interval
    band = (clean.alpha + 0.5 * (phi - clean.alpha), clean.alpha + 0.95 * (phi - clean.alpha))
    # the clean profile search evaluated a point inside the band (so the failure is met)
    assert np.any((clean.interval_profile[0] >= band[0]) & (clean.interval_profile[0] <= band[1]))
    get = PieceModels.get

    def failing_get(self, alpha):
        return None if band[0] <= alpha <= band[1] else get(self, alpha)

    monkeypatch.setattr(PieceModels, "get", failing_get)
    res = _fit_60()
    assert res.profile_failures and res.status == "interval_flagged" and res.success
    assert "profile point" in res.message
    # the profile's upper edge lies beyond the failing band (today: inside it), and the
    # interval is nowhere narrower than without the failure (to the bisection's
    # tolerance, interval_xtol = 1e-4 x alpha)
    assert res.profile_interval[1] > band[1]
    assert res.profile_interval[1] >= phi - 1e-4 * 60 and res.profile_interval[0] <= plo + 1e-4 * 60
    assert res.alpha_interval[0] <= lo + 1e-4 * 60 and res.alpha_interval[1] >= hi - 1e-4 * 60
    assert 60.0 >= res.alpha_interval[0] and 60.0 <= res.alpha_interval[1]


def test_failed_jackknife_blocks_are_reported(monkeypatch):
    """A jackknife refit that fails is listed (today it was dropped silently) and flags the
    interval."""
    import drod.fit.uncertainty as unc
    from drod.fit.problem import SolveFailure

    real = unc.solve
    calls = {"n": 0}

    def solve(prob, *a, **kw):
        # the jackknife's refits are the only solves with alpha free on a subset of the points
        if prob.alpha_fixed is None:
            calls["n"] += 1
            if calls["n"] in (2, 5):
                raise SolveFailure(0, "The maximum number of function evaluations is exceeded.")
        return real(prob, *a, **kw)

    monkeypatch.setattr(unc, "solve", solve)
    res = _fit_60()
    assert res.jackknife_failed == (1, 4) and res.status == "interval_flagged"
    assert np.isnan(res.jackknife_alphas[1]) and np.isfinite(res.jackknife_alphas[0])
    assert "jackknife block(s) 1, 4" in res.message


# --- centrelines not in order along the filament (issue 19 item 8) -----------------------------

def test_centreline_sorted_by_x_of_a_crossing_coil_is_refused(tmp_path, capsys):
    """The seed's n = 2, alpha = 15.3 coil crosses itself: its points sorted by x (as digitisers
    export) have no unambiguous order. Today: alpha = 1.46, exit 0; now exit 2, one line."""
    spec = SyntheticFilament(n=2.0, alpha=15.3)
    pts, _ = digitised_points(spec, model_solution(spec, branch=_branch(2.0)), noise_px=0.5, seed=3)
    for name, q in (("sorted", pts[np.argsort(pts[:, 0])]),
                    ("shuffled", pts[np.random.default_rng(0).permutation(len(pts))])):
        src = tmp_path / f"{name}.csv"
        np.savetxt(src, q, delimiter=",", header="x,y", comments="", fmt="%.3f")
        rc, err = _cli_error(capsys, ["fit", str(src), "--n", "2", "--out", str(tmp_path / name), "--quiet"])
        assert rc == 2 and len(err) == 1 and "not in order along the filament" in err[0], err
        assert src.name in err[0]
        assert not (tmp_path / name / "fit.json").exists()
    # the library refuses an unordered Centreline given directly, too
    from drod.fit import FitRefused

    with pytest.raises(FitRefused) as exc:
        fit_centreline(Centreline.from_ordered(pts[np.argsort(pts[:, 0])]), 2.0, branch=_branch(2.0))
    assert exc.value.status == "unordered"


def test_centreline_in_no_order_is_put_in_order_where_unambiguous(tmp_path):
    """n = 2, alpha = 170 on piece 1 does not cross itself: sorted by x or shuffled, its points
    have one order along the curve, and the fit recovers what the ordered points give."""
    from drod.fit import read_centreline_csv

    spec = SyntheticFilament(n=2.0, alpha=170.0, piece=1, tilt_deg=2.5)
    branch = _branch(2.0)
    pts, _ = digitised_points(spec, model_solution(spec, branch=branch), noise_px=0.5, seed=3)
    src = tmp_path / "sorted.csv"
    np.savetxt(src, pts[np.argsort(pts[:, 0])], delimiter=",", header="x,y", comments="", fmt="%.4f")
    cl = read_centreline_csv(src)
    assert cl.reordered
    res = fit_centreline(cl, 2.0, branch=branch)
    _check(res, spec, 0.01)
    shuffled = Centreline.from_points(pts[np.random.default_rng(1).permutation(len(pts))])
    assert shuffled.reordered
    assert abs(fit_centreline(shuffled, 2.0, branch=branch).alpha - res.alpha) < 1e-3 * res.alpha
    # points already in order are left as they are
    same = Centreline.from_points(pts)
    assert not same.reordered and np.array_equal(same.points, pts)


# --- a pitched camera (issue 18 item 4) and the neighbouring n (issue 18 item 1) ---------------

def _pitched(pts, g):
    """The homography of a camera pitched about the data's centre: image offsets d from the
    centre scaled by 1 / (1 + g d_y / h_y), h_y the data's half height (y down): the scale at
    the top edge is 1 / (1 - g), at the bottom 1 / (1 + g)."""
    c = pts.min(axis=0) + 0.5 * np.ptp(pts, axis=0)
    d = pts - c
    return c + d / (1.0 + g * d[:, 1] / (0.5 * np.ptp(pts[:, 1])))[:, None]


@pytest.mark.slow
@pytest.mark.parametrize("n, alpha, piece, g", [(2.0, 60.0, 0, 0.02), (3.0, 400.0, 1, -0.02)])
def test_pitched_camera_is_fitted_and_reported(n, alpha, piece, g):
    """A +-2 % pitch with the scale fitted moved alpha by 1.8 % (n = 2) and 2.5 % (n = 3)
    before the perspective was fitted; the issue asks for 2 %, and for fit.json to say how much
    of the residual is systematic."""
    spec = SyntheticFilament(n=n, alpha=alpha, piece=piece)
    branch = _branch(n)
    pts, _ = digitised_points(spec, model_solution(spec, branch=branch), noise_px=0.5, seed=1)
    res = fit_centreline(Centreline.from_ordered(_pitched(pts, g)), n, branch=branch)
    assert res.piece == piece
    assert abs(res.alpha - alpha) <= 0.02 * alpha  # the 2 %
    sysr = res.systematic
    assert sysr["perspective_fitted"] and sysr["significant"]
    assert sysr["explained_fraction"] > 0.5  # most of the plain fit's misfit was the camera's
    # the camera's scale at the top edge, 1 / (1 - g) - 1 = +-2.04 %: within 0.3 points
    # (measured 1.78-2.12 % in magnitude over ten pitched cases)
    assert abs(sysr["pitch_percent"] - 100 * (1 / (1 - g) - 1)) < 0.3
    assert abs(sysr["yaw_percent"]) < 0.5  # no yaw rendered (measured |yaw| <= 0.44 %)
    assert "re-take the photo" in sysr["message"]


def test_printed_time_counts_from_the_process_start(tmp_path):
    """The time drod fit prints covers the whole command (issue 18: a run of 121 s said
    10.1 s): as the process (argv from the command line), from the process's start, so a 1.5 s
    sleep before drod is imported is in it. Against the subprocess's wall time: all of it but
    the interpreter's exit after the last line (measured ~0.25 s), where counting from the
    command's own start missed the sleep and the imports before it (~1.8 s here)."""
    import time

    spec = SyntheticFilament(n=2.0, alpha=60.0)
    pts, _ = digitised_points(spec, model_solution(spec, branch=_branch(2.0)), noise_px=0.5, seed=1)
    src = tmp_path / "c.csv"
    np.savetxt(src, pts, delimiter=",", header="x,y", comments="", fmt="%.3f")
    code = ("import sys, time; time.sleep(1.5); from drod.cli.main import main; "
            f"sys.argv = ['drod', 'fit', {str(src)!r}, '--n', '2', '--out', {str(tmp_path / 'o')!r}]; "
            "sys.exit(main())")
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    wall = time.perf_counter() - t0
    assert proc.returncode == 0, proc.stderr
    total = float(re.search(r"\(([0-9.]+) s in all\)", proc.stdout).group(1))
    # half the sleep as the margin for the exit (printed with one decimal: +-0.05 s)
    assert wall - 0.75 <= total <= wall + 0.05, (total, wall)


@pytest.mark.slow
def test_a_wrong_n_with_the_scale_fitted_is_said(tmp_path, capsys):
    """n = 2 data fitted with --n 3 and the scale fitted give a plausible alpha (27.1); both
    neighbours fit clearly better (measured n = 2.5: 1.31 px, n = 3.5: 1.24 px, against 1.90 px),
    and drod fit says so; with the right n, no neighbour does."""
    spec = SyntheticFilament(n=2.0, alpha=15.3)
    pts, _ = digitised_points(spec, model_solution(spec, branch=_branch(2.0)), noise_px=0.5, seed=1)
    src = tmp_path / "n2.csv"
    np.savetxt(src, pts, delimiter=",", header="x,y", comments="", fmt="%.3f")
    assert main(["fit", str(src), "--n", "3", "--out", str(tmp_path / "n3"), "--quiet"]) == 0
    out = capsys.readouterr().out
    data = json.loads((tmp_path / "n3" / "fit.json").read_text())
    assert data["neighbour_n"]["better_n"] in (2.5, 3.5)
    assert [f["n"] for f in data["neighbour_n"]["fits"]] == [2.5, 3.5]
    assert "fits clearly better than the given n = 3" in out and "warning:" in out
    assert main(["fit", str(src), "--n", "2", "--out", str(tmp_path / "n2"), "--quiet"]) == 0
    out = capsys.readouterr().out
    data = json.loads((tmp_path / "n2" / "fit.json").read_text())
    assert data["neighbour_n"]["better_n"] is None and "warning" not in out
    assert data["status"] == "fitted" and data["systematic_residual"]["perspective_fitted"] is False


# --- --clamp X,Y holds the fitted clamp near the user's pixel (issue 18 item 2) -------------------

def _hidden_start(seed=3, cut=0.08):
    """n = 2, alpha = 60 digitised with the first ``cut`` of the points (next to the clamp) hidden,
    as where the sleeve or a hand covers the filament: the data no longer start at the clamp."""
    spec = SyntheticFilament(n=2.0, alpha=60.0)
    branch = _branch(2.0)
    pts, placed = digitised_points(spec, model_solution(spec, branch=branch), noise_px=0.5, seed=seed)
    return spec, branch, pts[int(cut * len(pts)):], placed.clamp


def test_clamp_given_holds_the_fitted_clamp_near_it():
    """With the true clamp given, the fitted clamp stays within the box (clamp_tol_px, 5 px: the
    box is the whole constraint, so the assertion is that bound) and alpha is recovered to the
    issue's 1 %; the data's own first point is ~8 % of L (~190 px) from the clamp, so the given
    clamp is what places it."""
    spec, branch, pts, clamp = _hidden_start()
    cl = Centreline.from_ordered(pts)
    k = spec.length_mm * spec.px_per_mm
    res = fit_centreline(cl, 2.0, k_px_per_length=k, branch=branch, clamp_px=tuple(clamp))
    assert res.clamp_given == pytest.approx(tuple(clamp)) and res.clamp_tol_px == 5.0
    got = np.array(res.placement.clamp_px)
    assert np.max(np.abs(got - clamp)) <= 5.0 + 1e-9
    assert abs(np.hypot(*(np.asarray(pts[0]) - clamp))) > 100  # the data start far from the clamp
    assert abs(res.alpha - spec.alpha) <= 0.01 * spec.alpha
    lo, hi = res.alpha_interval
    assert lo <= spec.alpha <= hi


def test_clamp_given_far_from_where_the_curve_fits_is_refused():
    """A clamp 60 px off the true one (a mis-click by ~15 mm at 4 px/mm): the curve cannot be
    placed with its clamp within 5 px of it, and the fit says so instead of bending alpha."""
    from drod.fit import FitRefused

    spec, branch, pts, clamp = _hidden_start()
    k = spec.length_mm * spec.px_per_mm
    with pytest.raises(FitRefused) as err:
        fit_centreline(Centreline.from_ordered(pts), 2.0, k_px_per_length=k, branch=branch,
                       clamp_px=(clamp[0] + 60.0, clamp[1] - 60.0))
    assert err.value.status == "at_bound" and "clamp given" in err.value.message, err.value.message


def test_cli_clamp_is_written_and_used(tmp_path):
    """drod fit --clamp on a CSV: fit.json records the clamp given and its box, and the fitted
    clamp lies within it."""
    spec, branch, pts, clamp = _hidden_start()
    csv = tmp_path / "c.csv"
    csv.write_text("x,y\n" + "".join(f"{float(x)!r},{float(y)!r}\n" for x, y in pts))
    out = tmp_path / "out"
    rc = main(["fit", str(csv), "--n", "2", "--mm-per-px", str(1 / spec.px_per_mm), "--length-mm",
               str(spec.length_mm), "--clamp", f"{clamp[0]:.3f},{clamp[1]:.3f}", "--out", str(out), "--quiet"])
    assert rc == 0
    data = json.loads((out / "fit.json").read_text())
    assert data["clamp_given_px"] == pytest.approx([round(clamp[0], 3), round(clamp[1], 3)])
    assert np.max(np.abs(np.array(data["clamp_px"]) - np.array(data["clamp_given_px"]))) <= data["clamp_tol_px"] + 1e-9


# --- the interval's noise model (issue 18: intervals that cover) --------------------------------

def test_profile_threshold_is_the_t_interval_of_the_independent_points():
    """tau = 1: the F-test threshold t_{N-P}^2 S / (N - P), i.e. chi2_1 sigma^2 for large N;
    tau = 50 on 1100 points leaves nu = 22 - 4 = 18 degrees of freedom, and the threshold is
    t_18^2 / 18 of S (not chi2_1 tau S / (N - P), 1.4x smaller)."""
    from scipy.special import stdtrit

    from drod.fit.uncertainty import CHI2_1_95, profile_threshold

    thr, nu, neff = profile_threshold(100.0, 100000, 4, 1.0)
    assert nu == 100000 - 4 and neff == 100000
    assert thr == pytest.approx(CHI2_1_95 * 100.0 / nu, rel=1e-4)  # t_inf^2 = chi2_1
    thr, nu, neff = profile_threshold(100.0, 1100, 4, 50.0)
    assert nu == pytest.approx(18.0) and neff == pytest.approx(22.0)
    assert thr == pytest.approx(stdtrit(18.0, 0.975) ** 2 * 100.0 / 18.0)
    assert thr > 1.35 * CHI2_1_95 * 50.0 * 100.0 / (1100 - 4)


def test_perspective_anchored_at_the_clamp_holds_the_scale_there():
    """(A) of drod.fit.problem: with an anchor, the corrected points keep the anchor in place
    with a local x-scale of 1 there (the given scale holds at the clamp), and the analytic
    d p'' / d g matches central differences (step 1e-6: truncation ~1e-12, rounding ~1e-10 px)."""
    from drod.fit.problem import PlacementProblem

    rng = np.random.default_rng(3)
    anchor = np.array([130.0, -40.0])
    pts = np.vstack([anchor, anchor + [1e-3, 0.0], rng.uniform([0, -400], [300, 0], size=(50, 2))])
    persp = ((150.0, -200.0), 200.0, tuple(anchor))
    prob = PlacementProblem.__new__(PlacementProblem)
    object.__setattr__(prob, "p", pts)
    object.__setattr__(prob, "perspective", persp)
    x = np.array([0.0, 0.0, 0.0, 0.0, 0.013, -0.021])  # ... g_x, g_y
    out, dout = prob.corrected(x)
    assert np.allclose(out[0], anchor, atol=1e-9)
    sx = (out[1, 0] - out[0, 0]) / 1e-3
    assert sx == pytest.approx(1.0, abs=1e-5)  # finite difference over 1e-3 px: O(g^2 1e-3 / h)
    for j in range(2):
        e = np.zeros_like(x)
        e[4 + j] = 1e-6
        num = (prob.corrected(x + e)[0] - prob.corrected(x - e)[0]) / 2e-6
        assert np.allclose(dout[:, :, j], num, atol=1e-6)
