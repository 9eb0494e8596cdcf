"""Slow test of `drod fit` on ten photos of the hard benchmark, two of its development set and
four of held-out sets that failed there until a fix of their own (issue 18, item 6).

The photos are rendered here by ``tests/photoreal`` (the independent renderer: a shaded 3D tube,
its cast shadow, textured / coloured backgrounds, clutter, camera pitch, blur, JPEG) from the
benchmark's own specs (tools/bench_fit_hard.py runs all of them; results/fit/hard.md), ~10-30 s
each with the render on this machine.

Per photo it asserts the Done-when properties of issue 18: either a success with alpha within
1 % of the truth (2 % with camera pitch) and the right stable piece, or a clean refusal: exit 2,
one line, naming extraction.png, which exists. The MUST_FIT photos must succeed. Over the
successes, the 95 % interval must cover the truth in >= 90 % (the Done-when's rate; it had been
asserted for each photo, which a 95 % interval cannot promise).
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # photoreal lives beside the tests

from photoreal.cases import dev_set, hard_set  # noqa: E402
from photoreal.photo import render_photo  # noqa: E402

# four conditions of the six failures: a side lamp with a cast shadow, clutter (ruler,
# label, cable, frame edge), a white filament on a dark board with vignette, and a red filament
# on a wood grain darker than it in grey (found by its hue). The pitched camera (hard11) is not
# here: it fits within the 2 % allowed (-1.5 %) but its interval does not cover the truth
# (results/fit/hard.md): the interval is the fit driver's, not the front end's
CASES = ["hard01-n1.5-a12-p0-shadow", "hard10-n2-a168-p0-clutter", "hard07-n2-a20-p0-board-light",
         "hard03-n1.5-a90-p1-wood-weak",
         # three turns on one another (n = 3 at alpha = 10): the band fit's refusal path (it
         # fixes alpha only to +-12 %, against the +-5 % it is trusted to) or a fit within 1 %
         "hard23-n3-a10-p0-painted-weak"]
# ... and three that must fit (a refusal fails): each was wrong or refused until a fix of its
# own (results/fit/hard.md): a shiny black tube on a dark board, its highlight brighter than the
# board (hard08: refused, split in two lines); piece 0 in n = 4's bistable window (hard36:
# reported as piece 1, another piece's state taken for its own); a red filament on a wood grain
# darker than it in grey, n = 4 (hard37: refused as cluttered, the grain taken for the filament);
# four turns touching side by side, n = 4 at alpha = 30 (hard34: +1.6 % from a centreline that
# ran along the strands' rims, until the band fit of drod.fit.band, which must give it)
# a camera pitched by 2 % (hard28: -0.9 % with the perspective about the data's middle and the
# given scale held there; the renderer, like a user, measures the scale at the clamp)
MUST_FIT = ["hard08-n2-a80-p0-board-weak", "hard36-n4-a459-p0-wood", "hard37-n4-a459-p0-wood-weak",
            "hard34-n4-a30-p0-gradient", "hard28-n3-a291-p1-pitch"]
# two of the development photos (another seed): a blue tube beside its cast shadow under a side
# lamp (dev01: +1.4 %, exit 0, until the chroma-only refinement) and a white tube on a pale blue
# wall whose shadow outscored it (dev08: the shadow and a cable fitted, refused, until the
# shadow test of the polarity choice)
MUST_FIT += ["dev01-seed-sidelamp", "dev08-wide-white-cable"]
# four white turns touching on a wood grain under a side lamp (n = 4 at alpha = 30): the dark
# polarity (grain and shadows) won and 'too little filament' was found, until the coil search
# of drod.fit.coil (measured +0.10 %)
MUST_FIT += ["hard33-n4-a30-p0-sidelamp-all"]
# fitted on the band itself (fit.json's alpha_source)
BAND = {"hard34-n4-a30-p0-gradient", "hard33-n4-a30-p0-sidelamp-all"}


# name -> whether the 95 % interval of its successful fit held the truth
COVERS: dict = {}


def _render_and_fit(spec, tmp_path):
    """``spec`` rendered by the independent renderer into tmp_path, then fitted by `drod fit`
    in a fresh process with the photo's own flags: (CompletedProcess, the photo's metadata, the
    fit's output folder)."""
    _, meta = render_photo(spec, tmp_path / spec.name)
    out = tmp_path / "fit"
    proc = subprocess.run(
        [str(Path(sys.executable).parent / "drod"), "fit", str(tmp_path / meta["photo"]),
         *meta["flags"], "--out", str(out), "--quiet"], capture_output=True, text=True)
    return proc, meta, out


@pytest.mark.slow
@pytest.mark.parametrize("name", CASES + MUST_FIT)
def test_fit_hard_photo(name, tmp_path):
    spec = next(s for s in hard_set() + dev_set() if s.name == name)
    proc, meta, out = _render_and_fit(spec, tmp_path)
    if proc.returncode == 0:
        fit = json.loads((out / "fit.json").read_text())
        truth = meta["alpha"]
        # issue 18's Done-when: 1 % in alpha, 2 % with camera pitch
        tol = 0.02 if meta["pitch"] else 0.01
        assert abs(fit["alpha"] - truth) <= tol * truth, (fit["alpha"], truth)
        assert fit["stable_piece"] == meta["stable_piece"]
        lo, hi = fit["alpha_interval"]
        COVERS[name] = bool(lo <= truth <= hi)  # a rate, asserted below
        assert (fit["alpha_source"] == "band") == (name in BAND), fit["alpha_source"]
        if meta["pitch"]:
            # the camera's pitch recovered at the frame's edge: the renderer's local scale
            # 1 / (1 - pitch) at the top row and (H)'s first-order pitch differ by pitch^2 =
            # 0.04 points; measured 2.00 for 2 % (hard11, hard28)
            sysr = fit["systematic_residual"]
            assert sysr["perspective_fitted"]
            assert abs(sysr["camera_pitch_percent"] - 100 * meta["pitch"]) < 0.15, sysr
        else:  # a square camera is not taken for a pitched one (None: a band fit, no perspective)
            sysr = fit["systematic_residual"]
            assert sysr is None or not sysr["perspective_fitted"], sysr
        if name == "dev01-seed-sidelamp":
            # the blue tube's stretch beside its shadow is not cut as merged strands: the clamp at
            # the tube's end (2.2 widths measured; 14.3 when it was cut)
            cx, cy = fit["extraction"]["clamp_px"]
            assert math.hypot(cx - meta["clamp_px"][0], cy - meta["clamp_px"][1]) <= 3.0 * meta["width_px"]
    else:
        assert name not in MUST_FIT, proc.stderr[-2000:]
        # a clean refusal: exit 2, one line naming the diagnostics file, which was written
        assert proc.returncode == 2, proc.stderr[-2000:]
        lines = (proc.stdout + proc.stderr).strip().splitlines()
        assert len(lines) == 1 and "extraction.png" in lines[0], lines
        assert (out / "extraction.png").exists()


@pytest.mark.slow
def test_square_camera_is_not_taken_for_a_perspective(tmp_path):
    """A black tube on a dark board, square camera (fresh14 of the held-out set rendered with
    seed base 9000, shift 11): a perspective about the photo's centre lowered its misfit
    significantly and by 22 % (both tests of drod.fit.fit._perspective passed) with a yaw of
    3 % at the frame's edge, and moved alpha from 593.1 to 579.1 (truth 590: -1.85 %, exit 0).
    The block jackknife (the third test) must refuse it: the plain fit is kept."""
    spec = next(s for s in hard_set(9000, 11) if s.name == "fresh14-n2-a590-p1-board-weak")
    proc, meta, out = _render_and_fit(spec, tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fit = json.loads((out / "fit.json").read_text())
    sysr = fit["systematic_residual"]
    assert meta["pitch"] == 0 and not sysr["perspective_fitted"], sysr
    # the first two tests passed: the third is what refused it (measured T^2 = 3.5 against 41.6)
    assert sysr["significant"] and sysr["explained_fraction"] >= 0.2, sysr
    assert sysr["jackknife_t2"] < sysr["jackknife_t2_threshold"], sysr
    assert abs(fit["alpha"] - meta["alpha"]) <= 0.01 * meta["alpha"], fit["alpha"]  # measured +0.52 %
    assert fit["stable_piece"] == meta["stable_piece"]


# photos of held-out sets that failed there, each fixed after (results/fit/hard-held*.md):
# - a 24 Mpx photo of a blue tube on a white wall, its shadow 3 mm (1.7 widths) to the left
#   (seed base 13000, shift 17): along the vertical arc from the clamp the mask is the tube and
#   its shadow merged, and the skeleton runs between the two. Read there, the arc's contrast was
#   0.27 x the rest's and it was rejected; the clamp then went to the loop's highest end ('fits
#   no equilibrium'). At the refined centre it reads 0.8 x: the arc is kept, the clamp found,
#   alpha fitted (measured -0.002 %). At 15 Mpx the old reading passed, so it is rendered at 24.
# - a camera pitched by 2 % (seed base 17000, shift 23) whose final fit (with the perspective)
#   ran into the end of the computed branch (504.0 for 520: exit 0, -3.1 %) while the search's
#   best (486.7) sat below it, so the branch was never extended (measured -0.24 %);
# - a blue tube whose cast shadow 3 mm away left a strip of white wall between the two that read
#   as a light filament with the tube for its shadow ('too little filament': the shadow test of
#   the polarity choice now asks a shadow to be the wider line; measured -0.04 %)
# - four yellow turns touching on a beige wall (n = 4 at alpha = 30, seed base 17000, shift 23):
#   the dark lines between the strands were taken for the filament, the clamp for a gap, and
#   the point fit refused (best 50.2 for 30) until the coil search (measured -0.25 %, band)
# - the same four turns under a 2 % camera pitch (seed base 21000, shift 29): 'too little
#   filament'; the coil search's band fit then determined alpha to +-12 % only (no perspective
#   in its tube), until the band fit freed the camera's perspective (measured -0.67 %, the
#   camera's pitch +2.01 % for 2)
HELD = [(13000, 17, "fresh-24mpx-n2-a120-p0"), (17000, 23, "fresh22-n2.5-a520-p1-pitch"),
        (17000, 23, "fresh21-n2.5-a520-p1-clutter"), (17000, 23, "fresh34-n4-a30-p0-painted-weak"),
        (21000, 29, "fresh33-n4-a30-p0-pitch"),
        # a black tube on a dark board whose highlight (1 px at every scale) outscored its body:
        # 'no light line' until the other polarity is taken when the chosen one is thinner than
        # any filament at twice the preview's scale (measured +0.10 %)
        (21000, 29, "fresh13-n2-a260-p1-board-weak"),
        # four red turns on a green wall whose extraction took the clamp on the wrong strand: the
        # band fit started from the centreline's fit is refused, and the coil search, from
        # another clamp, must still be tried (it is skipped only from the refused start; -0.42 %)
        (17000, 23, "fresh33-n4-a30-p0-painted"),
        # four white turns under a side lamp: a crossing of the strands and their shadows was
        # taken for the sleeve, the clamp in the coil's middle ('fits no equilibrium', best 406.7
        # for 459) until a sleeve the chain climbs far above is not the clamp's (+0.006 %)
        (29000, 41, "fresh36-n4-a459-p0-light-on-wall-weak"),
        # a cable's end beside the filament and the frame's edge below its tip, kept for lying
        # within 40 widths of the clamp's chain (57 % of the points): 'fits no equilibrium'
        # until the clamp's chain is fitted alone (-0.17 %); since fcb87f6 the frame's edge is
        # rejected as a straight line running out of the photo, and the whole centreline fits
        (33000, 47, "fresh14-n2-a590-p1-clutter"),
        # a white tube on dark wood grain: the grain's dark lines outscored it and the photo was
        # refused as 'cluttered' until a texture's many chains give way to one line (-0.04 %)
        (33000, 47, "fresh20-n2.5-a335-p1-sidelamp-all"),
        # a blue tube with clutter whose frame's edge (no contrast at its refined centre, 1062 px)
        # set the width median to 3 px: the 7-9 px filament was rejected for its width, 'too
        # little filament', until the median is taken over pieces with a contrast (-0.02 %)
        (37000, 53, "fresh08-n2-a80-p0-clutter"),
        # a blue tube with clutter whose sleeve was not found: a cable's end, higher than the
        # filament's top, was the highest end and took the clamp, the whole filament left
        # unconnected ('too little filament') until the clamp is the highest end of the group
        # of chains carrying the most length x contrast (+0.06 %)
        (41000, 59, "fresh02-n1.5-a45-p0-clutter"),
        # a black tube on a dark board, faint at the preview's scale below its first stretch:
        # the box cut around that stretch held 24 % of L ('covers only 24 %') until a centreline
        # covering too little is looked for once more over the whole photo (-0.01 %; fit.json
        # says so)
        (45000, 65, "fresh28-n3-a291-p1-board-weak"),
        # a blue tube with clutter, its sleeve not found: the frame's dark edge, a straight line
        # from the top of the photo to its bottom (its step too soft to be 'the edge of a wider
        # object'), outscored the filament, took the clamp and the work box ('fits no
        # equilibrium') until a straight line running out of the photo is not the filament
        # (-0.02 %)
        (45000, 65, "fresh13-n2-a260-p1-clutter"),
        # a blue tube with clutter whose shadow touches it: the stretch beside the shadow was cut
        # as merged strands and the clamp was taken 6.8 widths off until a stretch thick in the
        # mask but not in the filament's chroma is kept (0.7 widths; fitted -0.16 % before, -0.12 %)
        (9000, 11, "fresh16-n2.5-a40-p0-clutter"),
        # a 2 % camera pitch on a 5 px tube 700 px tall: the square camera's fit missed by 0.59
        # widths ('fits no equilibrium', limit 0.5) before the perspective was tried, until a
        # fit missing by up to a width is refitted with the perspective first (+0.02 %)
        (53000, 77, "fresh02-n1.5-a45-p0-pitch"),
        # a blue tube with clutter, its grey sleeve too faint to be found: the frame's edge below
        # the label, cut by the photo's border, was taken for the sleeve ('fits no equilibrium')
        # until such a blob is no sleeve; the clamp is then a stretch of the inner turn and the
        # label's pen strokes are kept near the chain, so the clamp's chain is fitted alone
        # (+0.90 %)
        (49000, 71, "fresh07-n2-a20-p0-clutter")]


@pytest.mark.slow
@pytest.mark.parametrize("seed_base, shift, name", HELD)
def test_fit_held_out_photo(seed_base, shift, name, tmp_path):
    spec = next(s for s in hard_set(seed_base, shift) if s.name == name)
    proc, meta, out = _render_and_fit(spec, tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fit = json.loads((out / "fit.json").read_text())
    # issue 18's Done-when: 1 % in alpha, 2 % with camera pitch
    tol = 0.02 if meta["pitch"] else 0.01
    assert abs(fit["alpha"] - meta["alpha"]) <= tol * meta["alpha"], fit["alpha"]
    assert fit["stable_piece"] == meta["stable_piece"]
    if name == "fresh07-n2-a20-p0-clutter":  # the chain alone, and fit.json says so
        assert fit["stretches_left_out"] > 0
    if name == "fresh28-n3-a291-p1-board-weak":  # the second look, over the whole photo
        assert fit["extraction"]["whole_photo"] is True
    if name == "fresh02-n1.5-a45-p0-pitch":
        assert fit["systematic_residual"]["perspective_fitted"] is True
    if name in ("fresh13-n2-a260-p1-clutter", "fresh16-n2.5-a40-p0-clutter"):  # the clamp at the tube's end (1.0, 0.7 w measured)
        cx, cy = fit["extraction"]["clamp_px"]
        assert math.hypot(cx - meta["clamp_px"][0], cy - meta["clamp_px"][1]) <= 2.0 * meta["width_px"]
    if meta["n"] == 4 and meta["alpha"] == 30:  # the coil: its band fit, started by the search
        assert (fit["alpha_source"], fit["band_start"]) == ("band", "coil search"), fit["band_start"]
        sysr = fit["systematic_residual"]
        if meta["pitch"]:  # the camera's pitch at the frame's top, as for the point fit's (hard11, hard28)
            assert sysr["perspective_fitted"] and abs(sysr["camera_pitch_percent"] - 100 * meta["pitch"]) < 0.15, sysr
        else:
            assert sysr is None, sysr


@pytest.mark.slow
def test_fit_hard_intervals_cover_at_the_done_when_rate():
    """Issue 18's Done-when: the 95 % interval covers the truth in >= 90 % of the photos. A
    95 % interval misses one photo in twenty by design, so the rate is asserted over the
    successful fits above, not each one (hard37 misses by 0.002 % of alpha since the chroma
    refinement: -0.017 % against +-0.016 %). Runs after them (this file's order)."""
    if len(COVERS) < len(set(MUST_FIT)):
        pytest.skip("needs the photo tests above run first, in this session")
    assert sum(COVERS.values()) >= 0.9 * len(COVERS), COVERS


# RGBA twins (tests/photoreal's background remover keeps a 2 px halo of the wall around what it
# keeps, as apps do) whose transparent wall was composited over black, against the opaque
# pixels' median (a grey sleeve outweighed the tube), where a dark tube lost its contrast:
# 'no light line' (a black tube, held-out) and 'no filament' (a blue tube on paper, held-out)
RGBA_TWINS = [(41000, 59, "fresh20-n2.5-a335-p1-pitch"), (25000, 35, "fresh20-n2.5-a335-p1-paper")]


@pytest.mark.slow
@pytest.mark.parametrize("seed_base, shift, name", RGBA_TWINS)
def test_rgba_twin_extracts_and_fits_like_its_plain_photo(seed_base, shift, name, tmp_path):
    from scipy.spatial import cKDTree

    from drod.fit.image import extract_centreline
    from drod.fit.photo import read_photo

    spec = next(s for s in hard_set(seed_base, shift) if s.name == name)
    assert "rgba" in spec.variants
    _, meta = render_photo(spec, tmp_path / spec.name)
    twin_path = tmp_path / meta["files"]["rgba"]
    plain = extract_centreline(read_photo(tmp_path / meta["photo"]))
    twin = extract_centreline(read_photo(twin_path))
    assert plain.success and twin.success, (plain.message, twin.message)
    assert twin.polarity == plain.polarity and twin.fill is not None
    d = cKDTree(plain.centreline.points).query(twin.centreline.points)[0]
    # the same pixels but for the wall beyond the halo: the centrelines within a tenth of the
    # filament's width of each other along most of their length (measured: median 0.003 px and
    # 0.010 px for 5 px wide tubes)
    assert np.median(d) < 0.1 * meta["width_px"], np.median(d)
    out = tmp_path / "fit"
    proc = subprocess.run([str(Path(sys.executable).parent / "drod"), "fit", str(twin_path), *meta["flags"],
                           "--out", str(out), "--quiet"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    fit = json.loads((out / "fit.json").read_text())
    tol = 0.02 if meta["pitch"] else 0.01  # issue 18's Done-when, as for the plain photos
    assert abs(fit["alpha"] - meta["alpha"]) <= tol * meta["alpha"], fit["alpha"]
    assert fit["stable_piece"] == meta["stable_piece"]


# held-out photos that must fit within the Done-when's tolerance or be refused cleanly (exit 2,
# one line naming extraction.png), never fail otherwise
FITS_OR_REFUSES = [
    # three turns on one another with clutter (n = 3 at alpha = 10, held16): the whole
    # centreline fits nothing, and the clamp's chain alone (one stretch, 20 % of L) ran past the
    # search window, extended the branch twice and did not converge: exit 1 after 20.8 s, until
    # the chain is fitted within the first window and a failure of that fallback leaves the
    # first refusal standing (exit 2 after 13 s)
    (61000, 89, "fresh23-n3-a10-p0-clutter"),
]


@pytest.mark.slow
@pytest.mark.parametrize("seed_base, shift, name", FITS_OR_REFUSES)
def test_held_out_photo_fits_or_is_refused_cleanly(seed_base, shift, name, tmp_path):
    spec = next(s for s in hard_set(seed_base, shift) if s.name == name)
    proc, meta, out = _render_and_fit(spec, tmp_path)
    if proc.returncode == 0:
        fit = json.loads((out / "fit.json").read_text())
        tol = 0.02 if meta["pitch"] else 0.01  # issue 18's Done-when
        assert abs(fit["alpha"] - meta["alpha"]) <= tol * meta["alpha"], fit["alpha"]
        assert fit["stable_piece"] == meta["stable_piece"]
    else:
        assert proc.returncode == 2, proc.stderr[-2000:]
        lines = (proc.stdout + proc.stderr).strip().splitlines()
        assert len(lines) == 1 and "extraction.png" in lines[0], lines
        assert (out / "extraction.png").exists()
