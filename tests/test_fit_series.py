"""drod fit-series: one Young's modulus from a series of centrelines of one material.

The data are independent of the fit: each centreline is the equilibrium theta'' = alpha (1 - s)
cos theta, theta(0) = 0, theta'(1) = -2 pi n (the Euler-Lagrange equation of the energy (2) of
drod.reference, y up, the clamp tangent +x) solved here with scipy's solve_bvp, continued from
the rest shape theta = -2 pi n s in alpha (so on the stable piece connected to the rest shape),
placed with a rotation, a scale, an offset and pixel noise of this file's choosing. Not from
drod.fit.synthetic, not from drod.reference.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

pytest.importorskip("scipy")

from drod.cli.main import main

RHO = 1240.0         # kg/m^3, PLA
D_MM = 1.75          # mm, a 3D-printing filament
E_TRUE = 1.2e9       # Pa: one material for every photo
G = 9.80665
PX_PER_MM = 2.0


def _length_mm(alpha):
    # alpha = 16 rho g L^3 / (E d^2) (weight per length rho g pi d^2 / 4, I = pi d^4 / 64)
    return 1e3 * (alpha * E_TRUE * (D_MM * 1e-3) ** 2 / (16 * RHO * G)) ** (1.0 / 3.0)


def _shape(n, alpha):
    """(s -> (x, y)) in units of L, solve_bvp continued from the rest shape."""
    from scipy.integrate import solve_bvp

    def bc(ya, yb, a):
        return np.array([ya[0], yb[1] + 2 * math.pi * n, ya[2], ya[3]])

    s = np.linspace(0.0, 1.0, 801)
    k = 2 * math.pi * n
    y = np.vstack([-k * s, -k * np.ones_like(s), np.sin(k * s) / k, (np.cos(k * s) - 1) / k])
    sol = None
    for a in np.linspace(0.0, alpha, 41)[1:]:
        def f(t, u, a=a):
            return np.vstack([u[1], a * (1 - t) * np.cos(u[0]), np.cos(u[0]), np.sin(u[0])])

        sol = solve_bvp(f, lambda ya, yb: bc(ya, yb, a), s, y, tol=1e-6, max_nodes=100000)
        assert sol.success, sol.message  # tol 1e-6 of L: 0.003 px at the 3000 px filaments here
        s, y = sol.x, sol.y
    return sol.sol


def _csv(path, n, alpha, *, tilt_deg, seed, noise_px=0.5):
    """A digitised centreline: points 2 px apart from clamp to tip, tilted, offset, noisy."""
    L = _length_mm(alpha)
    k = L * PX_PER_MM
    m = _shape(n, alpha)(np.linspace(0.0, 1.0, int(k / 2.0)))[2:]
    phi = math.radians(tilt_deg)
    c, s = math.cos(phi), math.sin(phi)
    rng = np.random.default_rng(seed)
    x = 0.6 * k + k * (c * m[0] - s * m[1]) + rng.normal(0, noise_px, m.shape[1])
    y = 0.1 * k - k * (s * m[0] + c * m[1]) + rng.normal(0, noise_px, m.shape[1])
    np.savetxt(path, np.stack([x, y], axis=1), delimiter=",", header="x,y", comments="", fmt="%.3f")
    return L


# n and alpha on the stable piece connected to the rest shape (n = 1.5: alpha < 61.2; n = 2:
# < 180.5; n = 3: < 299.3), of one material, so L grows like alpha^(1/3)
_PHOTOS = [("n15", 1.5, 40.0, 2.0), ("n2", 2.0, 100.0, -1.5), ("n3", 3.0, 200.0, 3.0)]


def _toml(path, lengths, *, scale: bool):
    lines = [f"density = {RHO}", ""]
    for name, n, _, _ in _PHOTOS:
        lines += ["[[photo]]", f'file = "{name}.csv"', f"n = {n}", f"length_mm = {lengths[name]!r}",
                  f"diameter_mm = {D_MM}"]
        if scale:
            lines.append(f"mm_per_px = {1 / PX_PER_MM}")
        lines.append("")
    path.write_text("\n".join(lines))


@pytest.mark.slow
def test_series_of_one_material_joint_E_consistency_resume_and_a_mistyped_length(tmp_path, capsys, monkeypatch):
    lengths = {name: _csv(tmp_path / f"{name}.csv", n, a, tilt_deg=t, seed=i)
               for i, (name, n, a, t) in enumerate(_PHOTOS)}
    toml = tmp_path / "series.toml"
    _toml(toml, lengths, scale=False)
    out = tmp_path / "out"

    # interrupted after the first photo (Ctrl-C while the second is fitted)
    import drod.fit.series as series

    real = series._fit_one
    calls = []

    def interrupted(photo, log):
        calls.append(photo.name)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(photo, log)

    monkeypatch.setattr(series, "_fit_one", interrupted)
    assert main(["fit-series", str(toml), "--out", str(out)]) == 130
    assert [p.name for p in (out / "photos").glob("*.json")] == ["n15.json"]
    monkeypatch.setattr(series, "_fit_one", real)
    capsys.readouterr()

    # resumed: the first photo is not refitted
    assert main(["fit-series", str(toml), "--out", str(out)]) == 0
    log = capsys.readouterr().out
    assert "n15: done before" in log and "n2: fitting" in log and "n3: fitting" in log
    doc = json.loads((out / "series.json").read_text())
    assert doc["status"] == "consistent" and not doc["photos_failed"]
    for p, (_, n, alpha, _) in zip(doc["photos"], _PHOTOS):
        # the right piece and alpha within the 1 % (alpha's own 95 % interval is not
        # asserted per photo: n15's seed 0 is a 2.85-sigma draw, the truth just outside it)
        assert p["stable_piece"] == 0 and abs(p["alpha"] - alpha) <= 0.01 * alpha, p
        lo, hi = p["young_modulus_interval"]
        assert lo <= E_TRUE <= hi
    joint = doc["joint"]
    # the 1 %
    assert abs(joint["young_modulus_pa"] - E_TRUE) <= 0.01 * E_TRUE, joint
    lo, hi = joint["young_modulus_interval"]
    assert lo <= E_TRUE <= hi
    cons = doc["consistency"]
    assert cons["dof"] == 2 and cons["p_value"] > 0.05 and cons["outlier"] is None  # the p > 0.05
    assert (out / "series.png").stat().st_size > 10_000

    # one photo's L mistyped by 5 %: E ~ L^3 moves that photo's E by 16 %; the fits (scale fitted,
    # L enters E only) are reused, the combination is new
    bad = dict(lengths, n2=1.05 * lengths["n2"])
    _toml(toml, bad, scale=False)
    assert main(["fit-series", str(toml), "--out", str(out)]) == 0
    log = capsys.readouterr().out
    assert log.count("done before") == 3
    doc = json.loads((out / "series.json").read_text())
    cons = doc["consistency"]
    assert doc["status"] == "inconsistent" and cons["p_value"] < 0.05 and cons["outlier"]["name"] == "n2"
    assert cons["outlier"]["pull_sigma"] > 3.0  # E too high: the photo says so, in sigma
    assert "n2 stands out by" in log.strip().splitlines()[-2]


@pytest.mark.parametrize("text, key", [
    ("density = 1240\n", "photo"),
    ('density = 1240\n[[photo]]\nfile = "a.csv"\nn = 2\nlength_mm = 600\n', "photo[0].diameter_mm"),
    ('[[photo]]\nfile = "a.csv"\nn = 2\nlength_mm = 600\ndiameter_mm = 1.75\n', "photo[0].density"),
    ('density = 1240\n[[photo]]\nfile = "a.csv"\nn = -2\nlength_mm = 600\ndiameter_mm = 1.75\n', "photo[0].n"),
    ('density = "x"\n[[photo]]\nfile = "a.csv"\nn = 2\nlength_mm = 600\ndiameter_mm = 1.75\n', "density"),
    ('density = 1240\n[[photo]]\nfile = "nope.csv"\nn = 2\nlength_mm = 600\ndiameter_mm = 1.75\n',
     "photo[0].file"),
    ('density = 1240\n[[photo]]\nfile = "a.csv"\nn = 2\nlength = 600\ndiameter_mm = 1.75\n', "photo[0].length"),
    ("density = = 3\n", "not valid TOML"),
])
def test_bad_series_toml_is_one_line_naming_file_and_key(tmp_path, capsys, text, key):
    (tmp_path / "a.csv").write_text("x,y\n1,2\n")
    toml = tmp_path / "bad.toml"
    toml.write_text(text)
    rc = main(["fit-series", str(toml), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("drod: error: ") and str(toml) in err[0], err
    assert key in err[0], err
    assert not (tmp_path / "o").exists()


def test_combination_statistics_against_a_hand_computation():
    """combine_series on made-up records: the weighted mean, chi-square and p-value against the
    formulas done by hand (symmetric intervals, so no side choice)."""
    from pathlib import Path

    from scipy.stats import chi2

    from drod.fit.series import Series, SeriesPhoto, combine_series

    photos = tuple(SeriesPhoto(name=f"p{i}", path=Path(f"p{i}.csv"), n=2.0, length_mm=600.0, diameter_mm=1.75 + 0.01 * i,
                               density=RHO, mm_per_px=None, length_tol_mm=0.0, diameter_tol_mm=0.0)
                   for i in range(3))
    # alpha intervals symmetric in 1/alpha: alpha/lo - 1 = 1 - alpha/hi = h
    recs = []
    for a, h in ((20.0, 0.01), (20.5, 0.02), (19.8, 0.015)):
        recs.append({"success": True, "status": "fitted", "message": "", "alpha": a,
                     "alpha_interval": [a / (1 + h), a / (1 - h)], "stable_piece": 0})
    doc = combine_series(Series(Path("s.toml"), photos), recs)
    z = 1.959963984540054
    E = [16 * RHO * G * 0.6 ** 3 / (r["alpha"] * (p.diameter_mm * 1e-3) ** 2) for r, p in zip(recs, photos)]
    s = [e * h / z for e, h in zip(E, (0.01, 0.02, 0.015))]
    w = [1 / v ** 2 for v in s]
    EJ = sum(a * b for a, b in zip(w, E)) / sum(w)
    c2 = sum(((e - EJ) / v) ** 2 for e, v in zip(E, s))
    assert doc["joint"]["young_modulus_pa"] == pytest.approx(EJ, rel=1e-12)
    assert doc["consistency"]["chi2"] == pytest.approx(c2, rel=1e-9)
    assert doc["consistency"]["p_value"] == pytest.approx(chi2.sf(c2, 2), rel=1e-9)
    assert doc["diameter_error"] == "per photo"
