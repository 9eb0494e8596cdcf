"""drod fit: synthetic centrelines and photos rendered from the reference model are fitted back.

The truth is independent of the fit's own output: it is the (n, alpha, piece) the synthetic data
were rendered from, placed by a known tilt and scale. Tolerances are the issue's targets: alpha
within 1 % (2 % for the seed's own case n = 2, alpha = 15.3, where 1 % of alpha moves the shape by
under 2 px at 4 px/mm), E within 1.5 %, the right stable piece, and the 95 % interval covering
the truth.
"""

from __future__ import annotations

import json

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
    rc, err = _cli_error(capsys, ["fit", str(tmp_path / "sleeve.jpg"), "--n", "2", "--out", str(tmp_path / "o")])
    assert rc == 2 and len(err) == 1 and "no filament" in err[0]
    (tmp_path / "junk.png").write_bytes(b"not an image")
    rc, err = _cli_error(capsys, ["fit", str(tmp_path / "junk.png"), "--n", "2", "--out", str(tmp_path / "o")])
    assert rc == 2 and len(err) == 1 and "cannot read" in err[0]
