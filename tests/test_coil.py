"""drod.fit.coil: the coil search on the independent renderer's photos (tests/photoreal), not on
drod's own drawings. Whole `drod fit` runs through it are in tests/test_fit_hard.py (hard33,
held-out fresh34)."""

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))  # photoreal lives beside the tests

from photoreal.cases import hard_set  # noqa: E402
from photoreal.photo import render_photo  # noqa: E402

pytest.importorskip("skimage")


def _photo(name, tmp_path, seed_base=1000, shift=0):
    from drod.fit.photo import read_photo

    spec = next(s for s in hard_set(seed_base, shift) if s.name == name)
    _, meta = render_photo(spec, tmp_path / spec.name)
    k = meta["length_mm"] / meta["mm_per_px"]
    return read_photo(tmp_path / meta["photo"]), meta, k, meta["diameter_mm"] / meta["mm_per_px"]


@pytest.mark.slow
def test_coil_search_finds_touching_turns(tmp_path):
    """Four turns touching side by side (n = 4 at alpha = 30, a red tube on a green wall: the
    extraction found no sleeve and took its clamp on the wrong strand). The search alone, with
    no centreline, must find the state: piece 0, alpha within 1 % (measured -0.48 %), its
    interval holding the truth, the clamp within two widths of the rendered one (measured 1.3
    px for 12 px)."""
    from drod.fit.coil import coil_search

    image, meta, k, w = _photo("fresh33-n4-a30-p0-painted", tmp_path, 17000, 23)
    bf = coil_search(image, meta["n"], k, w)
    assert bf is not None and bf.ok
    assert bf.piece == meta["stable_piece"]
    assert abs(bf.alpha - meta["alpha"]) <= 0.01 * meta["alpha"], bf.alpha
    lo, hi = bf.alpha_interval
    assert lo <= meta["alpha"] <= hi, bf.alpha_interval
    cx, cy = bf.placement.clamp_px
    assert math.hypot(cx - meta["clamp_px"][0], cy - meta["clamp_px"][1]) <= 2 * w, (cx, cy, meta["clamp_px"])


@pytest.mark.slow
def test_coil_search_does_not_take_over_a_hanging_filament(tmp_path):
    """A filament hanging in one loop (n = 2 at alpha = 168, clutter in the frame) is no coil:
    whatever the search's best coil and its band fit, fit_coil returns None (its model's turns
    do not lie against one another, or it is not on the filament), so a refusal of such a photo
    stands."""
    from drod.fit.image import extract_centreline
    from drod.fit.photofit import fit_coil

    image, meta, k, w = _photo("hard10-n2-a168-p0-clutter", tmp_path)
    ext = extract_centreline(image)
    assert fit_coil(image, ext, meta["n"], k_px_per_length=k, width_px=w) is None


@pytest.mark.slow
def test_coil_search_refuses_a_start_off_the_filament(tmp_path):
    """A black tube hanging on a dark board (n = 2 at alpha = 260, a held-out photo: seed base
    21000, shift 29), whose extraction found no line: the search's best crowded model lies across
    the filament, not along it (measured: on the photo's line along 20 % of it), so no band fit is
    started from it (one that wandered towards the hanging shape over ever more pixels, for
    26 s, before failing)."""
    from drod.fit.coil import coil_search

    image, meta, k, w = _photo("fresh13-n2-a260-p1-board-weak", tmp_path, 21000, 29)
    said = []
    assert coil_search(image, meta["n"], k, w, say=said.append) is None
    assert any("no coil" in m for m in said) and not any("band fit" in m for m in said), said


@pytest.mark.slow
def test_coil_search_starts_a_yellow_coil_at_its_clamp(tmp_path):
    """Four yellow turns on a terracotta wall (a held-out photo: seed base 57000, shift 83),
    whose grey contrast is almost nil: along +-grey alone the dark shading between the strands
    scored best and the search started at alpha = 1.2 with its clamp 28 px (2.4 widths) below
    the rendered one. Along the contrast's size, with a template whose sum is zero, the start is
    the grid's alpha nearest the truth (30.25 for 30) and its clamp within two widths (measured
    1.1 px for 12 px). The band fit from there may still refuse (it did: +-6.7 %); the start is
    what is asserted."""
    import re

    from drod.fit.coil import CoilParams, coil_search

    image, meta, k, w = _photo("fresh34-n4-a30-p0-wide12", tmp_path, 57000, 83)
    said = []
    coil_search(image, meta["n"], k, w, prm=CoilParams(refits=1), say=said.append)
    start = [m for m in said if re.match(r"coil search: piece \d+, alpha", m)]
    assert start, said
    got = re.match(r"coil search: piece (\d+), alpha ([\d.]+), (mirrored, )?clamp \((-?\d+), (-?\d+)\)", start[0])
    assert got, start[0]
    piece, alpha, cx, cy = int(got[1]), float(got[2]), float(got[4]), float(got[5])
    assert piece == meta["stable_piece"] and abs(alpha - meta["alpha"]) <= 0.05 * meta["alpha"], start[0]
    assert math.hypot(cx - meta["clamp_px"][0], cy - meta["clamp_px"][1]) <= 2 * w, (start[0], meta["clamp_px"])


def test_the_search_template_scores_a_uniform_patch_nothing():
    """The coil search's template (drod.fit.coil._template) is 1 on the tube and negative on a
    band a width wide around it, its sum zero: laid on a uniform patch (the clamp's block, where
    the sleeve was not found) it scores nothing, laid on the tube itself it scores the tube's
    area, and laid a band's width off the tube it scores less than nothing."""
    import numpy as np

    from drod.fit.coil import _template

    t = np.linspace(0.0, 2.0 * np.pi, 400)
    pts = np.stack([40 + 25 * np.cos(t), 40 + 25 * np.sin(t)], axis=1)
    T, tube, org = _template(pts, 4.0, ring=1.0)
    assert abs(float(T.sum())) < 1e-3 * tube.sum()  # float32 sums of ~1e3 terms
    assert float(np.sum(T * 0.7)) == pytest.approx(0.0, abs=1e-3 * tube.sum())
    assert float(np.sum(T * tube)) == pytest.approx(float(tube.sum()))
    # the same tube drawn 4 px (a width) outwards: on the template's negative band
    out = np.stack([40 + 29 * np.cos(t), 40 + 29 * np.sin(t)], axis=1)
    _, shifted, org2 = _template(out, 4.0, ring=0.0)
    # each template starts at its own origin (its points' minimum less a pad): aligned by them
    T2 = np.zeros((200, 200), np.float32)
    S2 = np.zeros((200, 200), np.float32)
    o1, o2 = np.asarray(org) + 50, np.asarray(org2) + 50
    T2[o1[1]:o1[1] + T.shape[0], o1[0]:o1[0] + T.shape[1]] = T
    S2[o2[1]:o2[1] + shifted.shape[0], o2[0]:o2[0] + shifted.shape[1]] = shifted
    assert float(np.sum(T2 * S2)) < 0.0
