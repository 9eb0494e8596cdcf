"""drod fit's photo front end: formats (EXIF rotation, 16 bit, RGBA, light on dark) give the same
centreline and alpha as the plain photo; --clamp, --roi, --filament and --centreline-out work and
refuse bad values in one line; extraction.png is written on success and on failure; a missing
image library names the extra to install.

The photos are drod's synthetic ones (drod.fit.synthetic.render_photo), perturbed here: these are
format and robustness tests, not accuracy tests on independent data (that is the hard benchmark's
job, issue 18 item 6). Accuracy is measured against the rendered truth, not against the extractor's
own output, wherever a tolerance is about accuracy.
"""

from __future__ import annotations

import builtins
import io
import json

import numpy as np
import pytest

pytest.importorskip("skimage")
PIL = pytest.importorskip("PIL")

from PIL import Image  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

from drod.cli.main import main  # noqa: E402
from drod.fit import fit_centreline, read_centreline_csv  # noqa: E402
from drod.fit.image import extract_centreline  # noqa: E402
from drod.fit.photo import read_photo  # noqa: E402
from drod.fit.synthetic import SyntheticFilament, model_solution, render_photo  # noqa: E402
from drod.reference import compute_branch, default_alpha_max  # noqa: E402

# the seed's case (n = 2, alpha = 15.3, 1.75 mm at 4 px/mm: a 7 px filament, the sleeve, 3 deg
# tilt, crossings), rendered once for the module
SPEC = SyntheticFilament(n=2.0, alpha=15.3)
# the plain photo's extraction lies a median 0.10 px from the rendered truth (measured: 0.103);
# a twin must be as good, to twice that
MEDIAN_TRUTH_PX = 0.2
# ... and no point of it further than a third of the filament's width (7 px) from the truth:
# beyond that a point would be off the filament
MAX_TRUTH_PX = 7.0 / 3.0


@pytest.fixture(scope="module")
def seed_photo():
    branch = compute_branch(2.0, alpha_max=max(500.0, 1.25 * default_alpha_max(2.0)))
    img, placed = render_photo(SPEC, model_solution(SPEC, branch=branch), seed=0)
    return img, placed, branch


def _truth_distance(points, placed):
    d, _ = cKDTree(placed.points).query(points)
    return d


def _save(arr, path, **kw):
    Image.fromarray(arr).save(path, **kw)
    return path


def _exif_rotated(img, path):
    """The photo stored as a phone stores a portrait: the pixels turned 90 degrees clockwise, with
    the EXIF orientation tag 8 (the viewer turns them 90 degrees counter-clockwise: upright)."""
    im = Image.fromarray(img).transpose(Image.Transpose.ROTATE_270)  # PIL's ROTATE_270: 90 deg clockwise
    exif = Image.Exif()
    exif[0x0112] = 8
    im.save(path, exif=exif, quality=98)
    return path


def test_exif_rotated_photo_reads_upright(seed_photo, tmp_path):
    img, _, _ = seed_photo
    plain = read_photo(_save(img, tmp_path / "plain.png"))
    rotated = read_photo(_exif_rotated(img, tmp_path / "rot.jpg"))
    assert rotated.shape == plain.shape  # upright again, not a portrait
    # JPEG at quality 98 of the same pixels: within a few grey levels (re-compression only)
    assert np.mean(np.abs(rotated.astype(float) - plain.astype(float))) < 2.0


@pytest.mark.slow
def test_twins_extract_and_fit_like_the_plain_photo(seed_photo, tmp_path):
    """EXIF-rotated, 16-bit grey, RGBA (transparent wall) and light-on-dark (inverted) twins of one
    photo: each centreline as close to the truth as the plain one's, and the same alpha."""
    img, placed, branch = seed_photo
    plain_path = _save(img, tmp_path / "plain.png")
    grey8 = np.round(img.astype(float) @ [0.2125, 0.7154, 0.0721]).astype(np.uint8)  # skimage's rgb2gray weights
    grey16 = (grey8.astype(np.uint16) * 257)  # 8 -> 16 bit exactly (255 * 257 = 65535)
    # RGBA: the wall transparent (pixels more than 40 % brighter than the filament's mean grey
    # and far from it), its colour replaced by garbage: transparent = background
    rgba = np.dstack([img, np.full(img.shape[:2], 255, np.uint8)])
    d_truth = cKDTree(placed.points).query(np.argwhere(np.ones(img.shape[:2], bool))[:, ::-1])[0].reshape(img.shape[:2])
    from skimage.draw import polygon

    sleeve = np.zeros(img.shape[:2], bool)
    rr, cc = polygon(placed.sleeve[:, 1], placed.sleeve[:, 0], shape=img.shape[:2])
    sleeve[rr, cc] = True
    wall = (d_truth > 0.5 * SPEC.diameter_px + 3) & ~sleeve
    rgba[wall, 3] = 0
    rgba[wall, :3] = np.random.default_rng(1).integers(0, 256, size=(int(wall.sum()), 3))
    twins = {
        "exif": _exif_rotated(img, tmp_path / "rot.jpg"),
        "grey16": _save(grey16, tmp_path / "g16.png"),
        "rgba": _save(rgba, tmp_path / "rgba.png"),
        "light_on_dark": _save(255 - img, tmp_path / "inv.png"),
    }
    assert read_photo(twins["grey16"]).dtype == np.uint16

    def fitted(path):
        ex = extract_centreline(read_photo(path))
        assert ex.success, (path.name, ex.message)
        d = _truth_distance(ex.centreline.points, placed)
        assert np.median(d) < MEDIAN_TRUTH_PX and d.max() < MAX_TRUTH_PX, (path.name, np.median(d), d.max())
        return ex, fit_centreline(ex.centreline, 2.0, branch=branch)

    ex0, res0 = fitted(plain_path)
    half0 = 0.5 * (res0.alpha_interval[1] - res0.alpha_interval[0])
    for name, path in twins.items():
        ex, res = fitted(path)
        assert ex.polarity == ("light" if name == "light_on_dark" else "dark"), name
        assert res.piece == res0.piece, name
        # two estimates of one truth: their difference within the two 95 % half-widths combined
        # in quadrature (the inverted twin's centreline is noisier: its interval is wider)
        half = 0.5 * (res.alpha_interval[1] - res.alpha_interval[0])
        assert abs(res.alpha - res0.alpha) < np.hypot(half0, half), (name, res.alpha, res0.alpha, half0, half)
        # ... and each within the 1 % of the truth
        assert abs(res.alpha - SPEC.alpha) < 0.01 * SPEC.alpha, (name, res.alpha)


def _cli(capsys, argv):
    rc = main(argv)
    cap = capsys.readouterr()
    return rc, cap.err.strip().splitlines(), cap.out


def test_clamp_roi_filament_flags(seed_photo, tmp_path, capsys):
    img, placed, _ = seed_photo
    # a distractor far from the filament: a dark bar the width of a filament, 200 px long, in an
    # extra wall strip below the scene; --roi cuts it away
    h, w = img.shape[:2]
    # 160 more rows of wall: the photo's bottom 80 rows (wall: the margin is 20 mm = 80 px) twice
    a = np.concatenate([img, img[-80:][::-1], img[-80:]], axis=0)
    a[h + 50:h + 57, 100:300] = (40, 40, 40)
    ex_all = extract_centreline(a)
    roi = (0, 0, w, h)
    ex = extract_centreline(a, roi=roi)
    assert ex.success
    pts = ex.centreline.points
    assert pts[:, 1].max() < h and pts[:, 0].min() >= 0
    assert np.median(_truth_distance(pts, placed)) < MEDIAN_TRUTH_PX
    # the bar was seen without the roi (kept or rejected), not with it
    def touches_bar(e):
        return any(np.any((p.points[:, 1] > h + 40) & (p.points[:, 1] < h + 67)) for p in e.kept + e.rejected)
    assert touches_bar(ex_all) and not touches_bar(ex)
    # --clamp at the tip: the centreline now starts there (the fit is told which end is clamped)
    tip = placed.points[-1]
    ex_tip = extract_centreline(img, clamp=tuple(tip))
    assert ex_tip.clamp_source == "given"
    # the first point is the end nearest the given pixel: within a filament width of the tip
    # (the tip is a true end, not cut)
    assert np.hypot(*(ex_tip.centreline.points[0] - tip)) < SPEC.diameter_px
    ex_clamp = extract_centreline(img, clamp=tuple(placed.clamp))
    # ... and at the clamp: within 4 widths (the sleeve's edge ramp is cleared over ~1.5 widths,
    # measured 10 px)
    assert np.hypot(*(ex_clamp.centreline.points[0] - placed.clamp)) < 4 * SPEC.diameter_px
    # --filament: forcing the right polarity changes nothing; the wrong one finds no filament
    ex_dark = extract_centreline(img, filament="dark")
    auto = extract_centreline(img)
    assert np.array_equal(ex_dark.centreline.points, auto.centreline.points)
    ex_light = extract_centreline(img, filament="light")
    assert not ex_light.success or len(ex_light.centreline.points) < 0.5 * len(auto.centreline.points)

    path = _save(img, tmp_path / "p.png")
    base = ["fit", str(path), "--n", "2", "--out", str(tmp_path / "o"), "--quiet"]
    for flag, bad in (("--clamp", "1,2,3"), ("--clamp", "x,y"), ("--clamp", "5000,5"), ("--roi", "10,10,5,5"),
                      ("--roi", "0,0,99999,100"), ("--roi", "1,2,3"), ("--filament", "blue"),
                      ("--centreline-out", str(tmp_path / "c.txt"))):
        rc, err, _ = _cli(capsys, base + [flag, bad])
        assert rc == 2 and len(err) == 1 and err[0].startswith("drod: error:") and flag in err[0], (flag, bad, err)


@pytest.mark.slow
def test_centreline_out_refits_to_the_same_alpha(seed_photo, tmp_path, capsys):
    img, _, _ = seed_photo
    path = _save(img, tmp_path / "p.png")
    csv = tmp_path / "cl.csv"
    rc, err, _ = _cli(capsys, ["fit", str(path), "--n", "2", "--out", str(tmp_path / "a"), "--quiet",
                               "--centreline-out", str(csv)])
    assert rc == 0, err
    assert (tmp_path / "a" / "extraction.png").stat().st_size > 10_000
    a1 = json.loads((tmp_path / "a" / "fit.json").read_text())["alpha"]
    cl = read_centreline_csv(csv)
    assert len(cl.points) > 500
    rc, err, _ = _cli(capsys, ["fit", str(csv), "--n", "2", "--out", str(tmp_path / "b"), "--quiet"])
    assert rc == 0, err
    a2 = json.loads((tmp_path / "b" / "fit.json").read_text())["alpha"]
    assert abs(a2 - a1) <= 1e-3 * a1  # the 0.1 %


def test_a_figure_that_cannot_be_drawn_is_said(seed_photo, tmp_path, capfd, monkeypatch):
    """The photo fit draws extraction.png and fit.png in forked children (drod.cli.fit._Figures):
    a child's failure must reach the command's exit code and its one line, and the other files
    are still written. fd-level capture: the child's line goes to the process's stderr."""
    from drod import plots

    def broken(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(plots, "fit_figure", broken)
    img, _, _ = seed_photo
    path = _save(img, tmp_path / "p.png")
    out = tmp_path / "o"
    rc = main(["fit", str(path), "--n", "2", "--out", str(out), "--quiet"])
    err = capfd.readouterr().err.strip().splitlines()
    assert rc == 1, err
    assert any("writing fit.png failed" in e and "No space left" in e for e in err), err
    assert err[-1] == "drod: error: could not write fit.png (see the line above)", err
    for f in ("fit.json", "extraction.png", "curvature.png", "profile.png"):
        assert (out / f).stat().st_size > 0, f
    assert not (out / "fit.png").exists()


def test_extraction_png_written_on_failure(tmp_path, capsys):
    rng = np.random.default_rng(0)
    wall = np.clip(200 + rng.normal(0, 3, size=(300, 400, 3)), 0, 255).astype(np.uint8)
    wall[100:180, 120:240] = 70  # a sleeve, no filament
    path = _save(wall, tmp_path / "nofil.png")
    out = tmp_path / "o"
    rc, err, _ = _cli(capsys, ["fit", str(path), "--n", "2", "--out", str(out)])
    assert rc == 2 and len(err) == 1 and "no filament" in err[0]
    assert str(out / "extraction.png") in err[0]
    assert (out / "extraction.png").stat().st_size > 5_000
    assert not (out / "fit.json").exists()


@pytest.mark.parametrize("missing", ["skimage", "PIL"])
def test_missing_image_library_names_the_extra(tmp_path, capsys, monkeypatch, missing):
    path = _save(np.full((60, 80, 3), 200, np.uint8), tmp_path / "p.png")
    real = builtins.__import__

    def fake(name, *args, **kw):
        if name == missing or name.startswith(missing + "."):
            raise ModuleNotFoundError(f"No module named {missing!r}", name=missing)
        return real(name, *args, **kw)

    monkeypatch.setattr(builtins, "__import__", fake)
    rc, err, _ = _cli(capsys, ["fit", str(path), "--n", "2", "--out", str(tmp_path / "o")])
    assert rc == 2 and len(err) == 1
    assert missing in err[0] and "pip install 'drod[fit]'" in err[0] and "internal error" not in err[0]


def test_formats_read(tmp_path):
    """16-bit grey, grey+alpha, palette and RGBA files read in their own depth and channels."""
    g16 = (np.arange(64 * 48, dtype=np.uint16).reshape(48, 64) * 21)
    Image.fromarray(g16).save(tmp_path / "g16.png")
    a = read_photo(tmp_path / "g16.png")
    assert a.dtype == np.uint16 and a.shape == (48, 64, 1) and np.array_equal(a[..., 0], g16)
    la = Image.fromarray(np.full((20, 30), 90, np.uint8)).convert("LA")
    la.save(tmp_path / "la.png")
    assert read_photo(tmp_path / "la.png").shape == (20, 30, 2)
    rgba = np.zeros((20, 30, 4), np.uint8)
    rgba[..., 3] = 255
    Image.fromarray(rgba).save(tmp_path / "rgba.png")
    assert read_photo(tmp_path / "rgba.png").shape == (20, 30, 4)
    buf = io.BytesIO(b"not an image")
    with pytest.raises(ValueError, match="cannot read"):
        read_photo(buf)


# ---------------------------------------------------------------------------------------------
# robustness: the plain synthetic photo perturbed by simple image operations, independent of the
# extractor (a lighting gradient multiplied in, blur, a soft offset shadow, a ruler and a label,
# a dark wood-grain board under a light filament)

def _gradient(img, amp=0.45):
    # 45 % darker at the right edge than at the left: the issue's >= 40 % across the frame
    w = img.shape[1]
    g = 1.0 - amp * (np.arange(w) / w)
    return np.clip(img * g[None, :, None], 0, 255).astype(np.uint8)


def _blur(img, sigma=2.0):
    from scipy.ndimage import gaussian_filter

    return np.clip(gaussian_filter(img.astype(float), (sigma, sigma, 0)), 0, 255).astype(np.uint8)


def _shadow(img, placed, offset=(12, 10), darken=0.75, soft=3.0):
    """A soft cast shadow: the filament's footprint offset by ~3 mm, wider (1.6 x), blurred,
    multiplied into the wall (not over the filament itself)."""
    from scipy import ndimage as ndi

    h, w = img.shape[:2]
    m = np.zeros((h, w), bool)
    q = np.round(placed.points + np.array(offset)).astype(int)
    ok = (q[:, 0] >= 0) & (q[:, 0] < w) & (q[:, 1] >= 0) & (q[:, 1] < h)
    m[q[ok, 1], q[ok, 0]] = True
    m = ndi.gaussian_filter(ndi.binary_dilation(m, iterations=int(0.8 * SPEC.diameter_px)).astype(float), soft)
    f = np.where(img.mean(axis=2) > 150, 1.0 - (1.0 - darken) * m, 1.0)
    return np.clip(img * f[..., None], 0, 255).astype(np.uint8)


def _clutter(img, d=7):
    """A ruler (yellow strip with 1 mm ticks) at the bottom right, a white label with pen strokes
    at the top right."""
    o = img.astype(float).copy()
    h, w = o.shape[:2]
    y0, x0 = h - int(12 * d), int(0.55 * w)
    o[y0:y0 + int(5 * d), x0:w - 5] = (235, 220, 150)
    for x in range(x0 + 3, w - 8, 4):
        o[y0:y0 + (2 * d if (x - x0) % 40 < 4 else d), x:x + 1] = (30, 30, 30)
    ly, lx = int(0.05 * h), int(0.75 * w)
    o[ly:ly + 6 * d, lx:lx + 12 * d] = (250, 250, 250)
    t = np.linspace(0, 1, 200)
    for k in range(6):
        xs = (lx + 2 * d + k * int(1.5 * d) + 0.6 * d * np.sin(7 * t + k)).astype(int)
        ys = (ly + 3 * d + 1.5 * d * (t - 0.5)).astype(int)
        o[ys, xs] = (20, 20, 60)
    return np.clip(o, 0, 255).astype(np.uint8)


def _wood(img, seed=0):
    """A brown wood-grain board; what was darker than the wall (filament, sleeve) becomes a light
    off-white: a light filament on a dark textured background."""
    from scipy import ndimage as ndi

    rng = np.random.default_rng(seed)
    h, w = img.shape[:2]
    xx = np.arange(w)[None, :]
    grain = np.sin(xx / 7.0 + 60.0 * ndi.gaussian_filter(rng.normal(size=(h, w)), 20)) * 0.5 + 0.5
    base = np.stack([90 + 30 * grain, 55 + 20 * grain, 30 + 10 * grain], axis=-1)
    dark = np.clip((0.85 - img.mean(axis=2, keepdims=True) / 255.0) / 0.6, 0, 1)
    return np.clip(base * (1 - dark) + np.array([235, 232, 225]) * dark, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("case", ["gradient", "blur", "shadow", "clutter", "wood", "all"])
def test_perturbed_photos_extract_near_the_truth(seed_photo, case):
    img, placed, _ = seed_photo
    made = {
        "gradient": lambda: _gradient(img),
        "blur": lambda: _blur(img),
        "shadow": lambda: _shadow(img, placed),
        "clutter": lambda: _clutter(img),
        "wood": lambda: _wood(img),
        "all": lambda: _blur(_shadow(_gradient(_clutter(img)), placed), 1.5),
    }[case]()
    ex = extract_centreline(made)
    assert ex.success, ex.message
    d = _truth_distance(ex.centreline.points, placed)
    # the wood case's centreline is noisier (grain under a light filament: measured median 0.12,
    # 95th percentile 0.4 px): the twins' bounds hold for it too
    assert np.median(d) < MEDIAN_TRUTH_PX and d.max() < MAX_TRUTH_PX, (case, np.median(d), d.max())
    # most of the filament is found: points (the skeleton gives ~1 per px) for at least 55 % of
    # its 2400 px (crossings and the sleeve's edge are cut: measured 63-70 %)
    assert len(ex.centreline.points) > 0.55 * SPEC.px_per_length
    assert ex.polarity == ("light" if case == "wood" else "dark")
    assert ex.sleeve_px is not None and ex.clamp_source == "sleeve"
    # the clamp end: within 4 filament widths of the true clamp (the sleeve's edge ramp is
    # cleared over ~1.5 widths: measured 10-12 px)
    assert np.hypot(*(np.array(ex.clamp_px) - placed.clamp)) < 4 * SPEC.diameter_px


class _Serial:
    """concurrent.futures' executor interface, run in the calling thread (one after the other)."""

    def __init__(self, max_workers=None):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def map(self, fn, items):
        return [fn(x) for x in items]


def test_threaded_preview_gives_the_serial_extraction(seed_photo, monkeypatch):
    # the preview looks at both polarities in two threads that share the contrast cache: the
    # extraction must be the one the same looks give one after the other, to the bit
    img, placed, _ = seed_photo
    made = _blur(_shadow(_gradient(_clutter(img)), placed), 1.5)
    threaded = extract_centreline(made)
    import concurrent.futures

    monkeypatch.setattr(concurrent.futures, "ThreadPoolExecutor", _Serial)
    serial = extract_centreline(made)
    assert threaded.success and serial.success, (threaded.message, serial.message)
    assert threaded.message == serial.message
    assert np.array_equal(threaded.centreline.points, serial.centreline.points)
    assert threaded.clamp_px == serial.clamp_px and threaded.sleeve_px == serial.sleeve_px


@pytest.mark.parametrize("n", [1.25, 2.0, 3.0, 4.5])
def test_every_stable_state_hangs_below_its_clamp(n):
    """The extraction takes the filament's highest point for its clamp (ImageParams.
    clamp_rise_fraction: a sleeve found below the chain's top is not the clamp's). That rests
    on the physics, checked here on the reference solver's states, not on the extractor: on
    every stable piece of the branch, at 25 alphas across it (off its folds), y(s) <= 0 for s in (0, 1] (the
    rest circle touches y = 0 at its top only, and gravity pulls it down; 1e-9 L is round-off
    of the spectral interpolant)."""
    from drod.fit.coil import search_window

    branch = compute_branch(n, alpha_max=search_window(n))
    assert branch.success, branch.message
    s = np.linspace(0.0, 1.0, 801)[1:]
    for piece in branch.stable_pieces:
        lo, hi = piece.alpha_min, piece.alpha_max
        for a in lo + (hi - lo) * np.linspace(0.001, 0.999, 25):  # off the folds that bound it
            sol = piece.solution_at(branch, float(a))
            assert sol is not None and sol.stable, (n, float(a))
            assert float(np.max(sol.y(s))) <= 1e-9, (n, float(a))


def test_a_blob_cut_by_the_photos_border_is_not_the_sleeve():
    """_pick_sleeve's border rule: a thick, solid, strongly contrasted blob next to the filament
    is no sleeve where the photo's border cuts it (its shape beyond is unknown: the frame's edge
    below a label, a cable's end; held13 fresh07's clamp was taken there); a weaker one inside
    the frame is then the sleeve. The same blob at the side of a crop that is not the photo's
    border (the working look's box) stays a candidate."""
    from drod.fit.image import ImageParams, _pick_sleeve

    h, w, wid = 120, 160, 4.0
    lab = np.zeros((h, w), int)
    lab[60:110, 130:160] = 1  # 50 x 30 px, cut by the right border (aspect 1.7, solid)
    lab[20:50, 40:80] = 2  # 30 x 40 px, inside
    skel = np.zeros((h, w), bool)
    skel[85, 60:128] = True  # the filament passes within a width of both
    skel[52, 45:75] = True
    vs = np.zeros((h, w, 3), np.float32)
    vs[lab == 1] = 1.0  # the cut blob has the stronger contrast
    vs[lab == 2] = 0.5
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    prm = ImageParams()
    inside = _pick_sleeve(lab, sizes, skel, wid, prm, None, vs, None)
    assert inside is not None and np.array_equal(inside, lab == 2)
    crop = _pick_sleeve(lab, sizes, skel, wid, prm, None, vs, None, frame=(True, True, False, True))
    assert crop is not None and np.array_equal(crop, lab == 1)


def test_a_straight_line_running_out_of_the_photo_is_not_the_filament():
    """_runs_out_straight: the frame's edge a few % inside the photo's border is a straight line
    with an end at the border; the filament photographed whole ends inside the photo, and a
    stretch of it that curves, or a line that ends at a crop's side that is not the photo's
    border, is not such a line."""
    from drod.fit.image import _runs_out_straight

    shape, wid = (700, 500), 5.0
    y = np.linspace(20.0, 699.0, 400)
    line = np.stack([470.0 + 0.01 * y, y], axis=1)  # to the bottom border, 1 px off vertical
    kw = dict(min_len=50 * wid, max_dev=0.5 * wid)
    assert _runs_out_straight(line, wid, shape, (True,) * 4, **kw)
    # ... but not where the bottom side is a crop's, nor ending 3 widths short of the border
    assert not _runs_out_straight(line, wid, shape, (True, True, True, False), **kw)
    assert not _runs_out_straight(line[line[:, 1] < 699.0 - 3 * wid], wid, shape, (True,) * 4, **kw)
    # a curved stretch to the border: a circle's arc of radius 2000 px bows 29 px over 680 px
    bow = np.stack([470.0 - (np.sqrt(2000.0 ** 2 - (y - 360.0) ** 2) - np.sqrt(2000.0 ** 2 - 340.0 ** 2)), y], axis=1)
    assert not _runs_out_straight(bow, wid, shape, (True,) * 4, **kw)
