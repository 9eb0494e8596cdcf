"""drod.fit.band: the touching-turns measure against closed-form curves (the band fit itself
is tested on the independent renderer's photos, tests/test_fit_hard.py: hard34)."""

import math

import numpy as np
import pytest

from drod.fit import Placement
from drod.fit.band import BandParams, crowding


def _spiral(turns, pitch_widths, width_px, radius_px, samples=4000):
    """A flat spiral in model units (L = 1): ``turns`` turns, the radius growing by
    ``pitch_widths`` widths per turn, with the Placement that draws it at ``radius_px``."""
    length = sum(2 * math.pi * (radius_px + pitch_widths * width_px * t) for t in np.linspace(0, turns, 200)) \
        * turns / 200
    k = length  # px per L
    t = np.linspace(0.0, turns, samples)
    r = (radius_px + pitch_widths * width_px * t) / k
    m = np.stack([r * np.cos(2 * math.pi * t), r * np.sin(2 * math.pi * t)], axis=-1)
    return m, Placement(phi=0.0, c_up=(0.0, 0.0), k=k, sigma=1, clamp_first=True)


@pytest.mark.parametrize("pitch, expected", [(1.0, 1.0), (1.2, 1.0), (3.0, 0.0)])
def test_crowding_of_a_spiral(pitch, expected):
    """Two turns of a spiral whose radius grows by ``pitch`` widths per turn: centres 1-1.2
    widths apart touch along the whole length (crowd_widths 1.5); 3 widths apart, nowhere.
    (The inner turn's first and the outer turn's last quarter-width have no partner: the
    spiral's ends, 1 % of its length at most.)"""
    w = 8.0
    m, pl = _spiral(2, pitch, w, 200.0)
    c = crowding(pl, m, w, prm=BandParams())
    assert c == pytest.approx(expected, abs=0.03)


def test_crowding_ignores_the_sleeve_and_the_frame():
    """Samples under the sleeve's box or outside the frame do not count: a circle wound twice
    (1 width apart), half of it hidden under a box, is still touching along all of what is
    seen; nine tenths of one turn, nowhere (a whole turn's ends meet)."""
    w = 8.0
    m, pl = _spiral(2, 1.0, w, 200.0)
    p = pl.to_image(m)
    lo, hi = p.min(axis=0), p.max(axis=0)
    shift = -lo + 10.0
    pl2 = Placement(phi=0.0, c_up=(shift[0], -shift[1]), k=pl.k, sigma=1, clamp_first=True)
    shape = (int(hi[1] - lo[1] + 20), int(hi[0] - lo[0] + 20))
    mid = (lo + hi) / 2 + shift
    sleeve = [0.0, 0.0, shape[1], mid[1]]  # the upper half hidden
    assert crowding(pl2, m, w, sleeve_px=sleeve, shape=shape) == pytest.approx(1.0, abs=0.03)
    m1, pl1 = _spiral(0.9, 1.0, w, 200.0)
    assert crowding(pl1, m1, w) == 0.0
