"""A coil whose turns lie on one another, found without a centreline: render, correlate, refit.

Where the turns of a low-alpha state touch or lie on one another (n = 3 at alpha = 10: three
nearly equal circles; n = 4 at alpha = 30: four side by side), the extraction's skeleton runs
along rims, gaps and shadows: it may find too little line, the wrong polarity (the dark gaps
between light strands), or a clamp on the wrong strand, and the point fit that starts from it
fails. The band fit (:mod:`drod.fit.band`) needs only a start near the truth. This module finds
that start from the photo itself, with the scale known:

1. the photo's contrast against its local background along a colour direction u, p = r . u
   (r = F / B - 1 per channel, B a median over ``background_widths`` filament widths), at a
   reduced scale where the filament is ~``search_width_px`` wide; u is tried light (+grey)
   and dark (-grey), and p is also taken as |r| (a coloured tube's contrast, whatever its hue);
2. for each stable piece of n and a grid of alpha, the model's tube (width from the diameter
   and scale), mirrored or not, is rasterised and correlated with p over every translation (one
   FFT each). The template is 1 on the tube and a negative weight on a band a width wide around
   it that makes its sum zero, so a uniform patch (the clamp's block where the sleeve was not
   found) scores nothing; the score is the matched filter's, T . p / |T|;
3. the best start (piece, alpha, mirror, clamp) is refitted by :func:`drod.fit.band.band_fit`
   (alpha, rotation, clamp, width, edge, coverage, and the camera's perspective where the
   square camera's fit determines alpha only loosely); it must lie on the filament and have a
   narrow interval.

Only for photos whose model's turns lie against one another (the caller checks the winner's
crowding): elsewhere the centreline's fit is the better tool and its refusal stands.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["CoilParams", "coil_search", "search_window"]


@dataclasses.dataclass(frozen=True)
class CoilParams:
    # the correlation search's filament width (px at its reduced scale): the tube's rim is
    # resolved and the FFTs stay small (a 650 x 490 photo with an 11 px filament: 1/3)
    search_width_px: float = 3.5
    # the reduced photo is at most this many pixels (a 50 Mpx phone photo of a coil)
    max_search_pixels: int = 400_000
    # alphas per stable piece (geometric in alpha, from the piece's lowest alpha or 0.5)
    alphas: int = 16
    # candidates handed to the band fit, best score first, until one is ok: on the 16 coil photos
    # of four renders (n = 3 at 10, n = 4 at 30) every fit that passed was the first's, and the
    # next three never passed where it failed (each refit costs 1-7 s)
    refits: int = 1
    # the models searched: those whose turns touch along at least this share of their length
    # (the photo fit hands a model to the band fit from BandParams.crowd_fraction = 0.6)
    min_crowding: float = 0.5
    # the lowest alpha searched (the rest shape's neighbourhood: every piece 0 starts at 0)
    alpha_min: float = 0.5
    # the best start's share of the model on the photo's line (see coil_search)
    min_start_support: float = 0.5
    # the template's negative band around the tube, in widths (0: a binary tube)
    ring_widths: float = 1.0
    # the contrast's size is clipped here (1.5: the band fit's top of the tube's coverage)
    max_contrast: float = 1.5


def _template(points, width, ring=0.0):
    """Tube (h, w) float32 of ``width`` around the polyline ``points`` (S, 2) (x, y px of the
    reduced photo, y down): 1 on the tube and, with ``ring`` > 0, a negative weight on the band
    ``ring`` widths wide around it that makes the template's sum zero (a uniform patch, such as
    the clamp's block where the sleeve was not found, then scores nothing); the tube's own mask;
    and the template's origin (x, y) in those pixels."""
    from scipy import ndimage as ndi

    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    dense = np.stack([np.interp(np.arange(0.0, s[-1], 0.5), s, points[:, i]) for i in (0, 1)], axis=1)
    pad = int(math.ceil(width * (1.0 + ring))) + 2
    lo = np.floor(dense.min(axis=0)).astype(int) - pad
    hi = np.ceil(dense.max(axis=0)).astype(int) + pad
    shape = (hi[1] - lo[1] + 1, hi[0] - lo[0] + 1)
    line = np.ones(shape, bool)
    ij = np.round(dense - lo).astype(int)
    line[ij[:, 1], ij[:, 0]] = False
    d = ndi.distance_transform_edt(line)
    tube = d <= 0.5 * width
    T = tube.astype(np.float32)
    if ring > 0:
        band = ~tube & (d <= (0.5 + ring) * width)
        T[band] = -float(tube.sum()) / max(float(band.sum()), 1.0)
    return T, tube, lo


def _tube_mean(p, tube, t):
    """The mean of ``p`` (h, w) over the pixels of the mask ``tube`` placed with its pixel (0, 0)
    on p's (x, y) = ``t`` (pixels off p count 0): the tube's mean contrast, the level its start
    is held to."""
    ii, jj = np.nonzero(tube)
    y, x = ii + int(t[1]), jj + int(t[0])
    ok = (y >= 0) & (y < p.shape[0]) & (x >= 0) & (x < p.shape[1])
    return float(np.sum(p[y[ok], x[ok]])) / max(len(ii), 1)


def search_window(n) -> float:
    """The alpha_max of the branch searched: the point fit's first window
    (drod.fit.fit.first_window, with the default FitParams)."""
    from drod.fit.fit import first_window

    return first_window(n)


def coil_search(image, n, k, width_px, *, sleeve_px=None, clamp_px=None, prm: CoilParams | None = None,
                say=None):
    """The band fit (drod.fit.band.BandFit, ok) of the photo ``image`` (read_photo's array)
    started from the best correlations of the model's tube with the photo (see the module's
    docstring), with ``k`` px per L and the filament ``width_px`` wide; None when no refit is
    ok. ``clamp_px`` (x, y), the user's clamp: every candidate's clamp is held within two widths
    of it."""
    from scipy import fft as sfft
    from scipy import ndimage as ndi

    from drod.fit.band import BandParams, band_fit, contrast_ratio, crowding, piece_models
    from drod.fit.fit import Placement, cached_branch
    from drod.reference import compute_branch

    prm = prm if prm is not None else CoilParams()
    say = say if say is not None else (lambda msg: None)
    bp = BandParams()
    h, w = image.shape[:2]
    f = max(1, int(math.floor(width_px / prm.search_width_px)), int(math.ceil(math.sqrt(h * w / prm.max_search_pixels))))
    # the contrast against the local background, as the band fit reads it
    r = contrast_ratio(image, f, width_px, bp)
    hh, ww = r.shape[:2]
    wid = width_px / f
    if sleeve_px is not None:
        x0, y0, x1, y1 = (v / f for v in sleeve_px)
        r[max(0, int(y0)):int(math.ceil(y1)) + 1, max(0, int(x0)):int(math.ceil(x1)) + 1] = 0.0
    dirs = [np.ones(3) / math.sqrt(3.0), -np.ones(3) / math.sqrt(3.0)]
    branch = cached_branch(float(n), search_window(n), compute_branch)
    if not branch.success:
        say(f"coil search: the reference branch failed ({branch.message})")
        return None
    # the templates: the models whose turns lie against one another (crowding as the photo fit
    # measures it, on the model placed anywhere: the search is for them only)
    temps, ranges, pieces = [], {}, {}
    for ip in range(len(branch.stable_pieces)):
        models = pieces[ip] = piece_models(branch, ip)
        lo = max(models.lo, prm.alpha_min)
        alphas = np.geomspace(lo, models.hi, prm.alphas) if models.hi > lo else np.array([models.hi])
        for ia, a in enumerate(alphas):
            mdl = models.get(float(a))
            if mdl is None:
                continue
            pl0 = Placement(phi=0.0, c_up=(0.0, 0.0), k=float(k), sigma=1, clamp_first=True)
            if crowding(pl0, mdl.m, width_px, prm=bp) < prm.min_crowding:
                continue
            # the band fit started here stays among the crowded states: between the grid's
            # neighbours of the crowded alphas (a start on a hanging filament would otherwise
            # wander to its shape, over ever more pixels: 26 s on a held-out photo)
            r0, r1 = ranges.get(ip, (math.inf, -math.inf))
            below = float(alphas[ia - 1]) if ia > 0 else models.lo
            above = float(alphas[ia + 1]) if ia + 1 < len(alphas) else models.hi
            ranges[ip] = (min(r0, below), max(r1, above))
            for sigma in (1, -1):
                pl = dataclasses.replace(pl0, sigma=sigma)
                pts = (pl.to_image(mdl.m) + 0.5) / f - 0.5
                T, tube, org = _template(pts, wid, prm.ring_widths)
                temps.append((ip, float(a), sigma, T, tube, org))
    if not temps:
        say("coil search: no stable state of this n has turns lying against one another")
        return None
    fh = sfft.next_fast_len(hh + max(t[3].shape[0] for t in temps))
    fw = sfft.next_fast_len(ww + max(t[3].shape[1] for t in temps), real=True)
    r_dirs = [np.clip(r @ u.astype(np.float32), -0.5, None) for u in dirs]
    # ... and the contrast's size, whatever its colour: a yellow tube on a terracotta wall has
    # hardly any grey contrast (+0.08 against 0.8 in size on a held-out photo), and the dark one
    # of its shading and gaps took the search to alpha = 1.2 for 30
    r_dirs.append(np.minimum(np.sqrt(np.sum(r * r, axis=2)), prm.max_contrast))
    P = [sfft.rfft2(pu, s=(fh, fw), workers=2) for pu in r_dirs]
    del r
    near = 2.0 * width_px if clamp_px is not None else None
    cands = []
    for ip, a, sigma, T, tube, org in temps:
        TF = sfft.rfft2(T[::-1, ::-1], s=(fh, fw), workers=2)
        # the matched filter's gain (T . p)^2 / |T|^2: the score is T . p / |T|
        norm = 1.0 / math.sqrt(float(np.sum(T.astype(np.float64) ** 2)))
        for iu, PF in enumerate(P):
            corr = sfft.irfft2(PF * TF, s=(fh, fw), workers=2)[:hh + T.shape[0] - 1, :ww + T.shape[1] - 1]
            # corr[i, j]: the template's pixel (x, y) on the reduced photo's (x, y) + t, t = (j, i) -
            # (template's size - 1), the model's clamp then at full-resolution f (t - org)
            if near is not None:
                jj = np.arange(corr.shape[1]) - (T.shape[1] - 1) - org[0]
                ii = np.arange(corr.shape[0]) - (T.shape[0] - 1) - org[1]
                far = (np.abs(f * jj - clamp_px[0])[None, :] > near) | (np.abs(f * ii - clamp_px[1])[:, None] > near)
                corr[far] = -np.inf
            i, j = np.unravel_index(int(np.argmax(corr)), corr.shape)
            t = np.array([j - (T.shape[1] - 1), i - (T.shape[0] - 1)], float)
            # ... with the tube and its shift, for the level a refitted start is held to
            cands.append((float(corr[i, j]) * norm, ip, a, sigma, tuple(f * (t - org)), iu, tube, t.astype(int)))
    cands.sort(key=lambda c: -c[0])
    box = ((clamp_px[0], -clamp_px[1]), near) if clamp_px is not None else None
    # in order of score, the first refit that is ok (the refits of the best few converge to the
    # same state, each a few seconds: hard34, fresh34 of two held-out sets)
    for score, ip, a, sigma, (cx, cy), iu, tube, t in cands[:prm.refits]:
        level = _tube_mean(r_dirs[iu], tube, t)
        models = pieces[ip]
        pl = Placement(phi=0.0, c_up=(cx, -cy), k=float(k), sigma=sigma, clamp_first=True)
        # the start must lie on the filament: the contrast along the model's centreline above half
        # the tube's mean along most of it (a touching coil's start: 0.63-0.94 on 16 photos; a
        # crowded model laid across a hanging filament, a held-out n = 2 at 260: 0.20)
        pm = pl.to_image(models.get(a).m)
        q = (pm + 0.5) / f - 0.5
        on = ndi.map_coordinates(r_dirs[iu], [q[:, 1], q[:, 0]], order=1, mode="constant", cval=0.0)
        support = float(np.mean(on > 0.5 * level))
        if support < prm.min_start_support:
            say(f"coil search: piece {ip}, alpha {a:.4g}: its best start lies on the photo's line along only "
                f"{100 * support:.0f} % of it: no coil")
            continue
        bf = band_fit(image, models, a, pl, k, width_px, points_px=pm,
                      sleeve_px=sleeve_px, clamp_box=box, alpha_range=ranges[ip], prm=bp, say=say)
        say(f"coil search: piece {ip}, alpha {a:.4g}, {'mirrored, ' if sigma < 0 else ''}clamp "
            f"({cx:.0f}, {cy:.0f}), score {score:.3g}: {bf.message}")
        if bf.ok:
            return bf
    return None
