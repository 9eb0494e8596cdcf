"""Photo -> centreline: a filament of any colour, darker or lighter than whatever is behind it.

The photo (:mod:`drod.fit.photo`: EXIF-upright, 8/16 bit, grey/RGB/RGBA) is processed at a
reduced scale, chosen so that the filament is ``target_width_px`` wide (a phone photo's filament
is 15-40 px wide; 6-10 px keep the centreline sub-pixel while the work shrinks with the square of
the factor). Steps (scipy.ndimage and scikit-image throughout):

1. **contrast against a local background**: the background is the median of each colour channel
   over a window ``background_widths`` filament widths wide (computed on a coarse grid and
   interpolated back: the filament covers a small part of any such window, lighting gradients and
   the wall's colour vary slowly across it). The contrast is v = log(rgb) - log(background) per
   channel: a ratio, so a lighting gradient multiplied in (a lamp from one side, a vignette)
   cancels;
2. **polarity and colour**: the feature is the contrast projected on the filament's colour
   direction u (dark: u = -(1, 1, 1)/sqrt 3; light: +; then refined to the mean contrast vector
   over the first mask, or to the colour of the chroma outliers, or to their hue alone, when
   one of these separates better from the background's noise: a red filament on wood grain
   that is darker than it in grey stands out by its hue). ``auto`` tries both polarities at
   the preview (at once, one thread each: the filters release the GIL) and keeps the one whose
   chain of pieces carries more length x contrast, unless that one's lines are a texture's
   (many chains nearly as strong: wood grain) and the other's a single line
   (``texture_rivals``);
3. **mask**: hysteresis threshold at ``mask_low``/``mask_high`` of the filament's own contrast
   (half height: the mask's width is the blurred profile's FWHM, the filament's width for blur
   sigma well below it), restricted to thin lines by scikit-image's Sato ridge filter at the
   measured width (a soft, wide cast shadow, the sleeve's or a label's interior, a ruler's body
   are no ridges at that scale);
4. **sleeve**: the largest blob of strong contrast (any colour) thicker than ``sleeve_widths``
   filament widths, found by the distance transform (an opening by a disk is two distance
   transforms: erosion is EDT > r, dilation EDT <= r; linear in the pixels, where
   ``binary_opening`` with a disk grows with r^2 per pixel, ~the 4th power of the resolution),
   filled and compact (no bar: the frame's dark edge, a ruler);
5. **pieces**: the skeleton's spurs (where a grain line or a speck touches the filament) are
   pruned, then it is cut around junctions and where the mask stays thicker than
   ``thick_factor`` filaments for more than two widths (crossings, merged strands, as the seed
   report dropped them); each piece is its longest path, refined across the filament by the
   centroid of the coverage-linear contrast above half height (the tail of a touching shadow
   does not pull it). That contrast is the filament's coverage along its own colour (a yellow
   tube is darker than terracotta in its shaded half, lighter in its lit half, of one hue);
6. **consistency**: pieces whose width or contrast differ from the length-weighted median of all
   pieces (a cable end, pen strokes, wood grain, a shadow) are rejected, the contrast read at
   each piece's refined centre (the skeleton of a filament merged with its shadow runs between
   the two), as are those running
   along the frame's edge and those with a colour step across them (the edge of a wide object:
   the frame's dark border, a board);
7. **chain from the clamp**: the clamp is ``clamp`` (given), else the end nearest the sleeve,
   else the highest end (the filament hangs from it: every stable state lies below its clamp,
   so a sleeve whose chain climbs far above it is not the clamp's, ``clamp_rise_fraction``);
   pieces are chained through the crossings by the straight-through rule (a strand passes a
   crossing without turning), and pieces not connected to the clamp's chain within
   ``max_gap_widths`` are rejected (those kept only for lying that near it are counted apart,
   ``ExtractedCentreline.chained``: the photo fit leaves them out where with them the
   centreline fits no equilibrium).

Scales: a preview of at most ``preview_pixels`` finds the filament (its 150 longest pieces);
when the filament is thinner than ``preview_min_width_px`` there, it is looked at again with a
wider highlight closing (a shiny tube split in two by its highlight), then once more at twice
the scale; the second pass works at the scale where the filament is ``target_width_px`` wide,
in the box around what the preview kept (and the pieces it rejected near those), with the
preview's centreline as the guide to
the filament's own contrast (not the strongest object's: a black cable beside a blue filament).
More than ``clutter_factor`` x ``max_stretches`` pieces there is refused at once ("cluttered").

The result is an :class:`ExtractedCentreline`, never an exception for a photo that simply shows
no filament: ``success``, ``status`` (``"ok"``, ``"blank"``, ``"no_filament"``, ``"too_short"``,
``"cluttered"``)
and ``message``, with what was kept and rejected for the diagnostic figure.
"""

from __future__ import annotations

import dataclasses
import math
import threading

import numpy as np

from drod.fit.fit import Centreline
from drod.fit.photo import factor_for, read_photo, to_float
from drod.quantities import check_real

__all__ = ["ImageParams", "ExtractedCentreline", "Piece", "read_photo", "extract_centreline",
           "FILAMENT_CHOICES"]

FILAMENT_CHOICES = ("auto", "dark", "light")


@dataclasses.dataclass(frozen=True)
class ImageParams:
    """Controls of :func:`extract_centreline`; lengths in filament widths w unless noted."""

    # scale: the first pass sees at most preview_pixels (a 4 Mpx photo at 1/3: ~100 ms per
    # filter), the second refines where the filament is to target_width_px, at most
    # work_pixels (a 50 Mpx photo's filament box at full scale would be ~15 Mpx: too slow)
    preview_pixels: float = 0.8e6
    # ... and looks again at twice the preview's scale (at most work_pixels) when the filament
    # is narrower than this at the preview (or not found): below ~2 px a line's contrast is
    # averaged away with the wall's
    preview_min_width_px: float = 2.0
    # the preview keeps only this many of its longest skeleton pieces (a wood grain's or a
    # fabric's hundreds of bits cost ~2 ms of graph search each; an n = 4 coil cut at its
    # crossings has ~20-40)
    rough_max_pieces: int = 150
    work_pixels: float = 5.0e6
    target_width_px: float = 7.0
    # blank: the 0.01-99.99 % range of the luminance (in [0, 1], smoothed over 1 px) below
    # this; a photo of a filament spans > 0.2, sensor noise of 3 grey levels alone ~0.03
    blank_range: float = 0.06
    # local background: median over a window this many w wide (> a coil's local filament
    # density allows the median to ignore: turns of an n = 2 coil are >= ~5 w apart); the
    # sleeve's background window is sleeve_background_widths (the sleeve is ~11 w wide)
    background_widths: float = 8.0
    sleeve_background_widths: float = 40.0
    # dark-noise floor of the log contrast (grey in [0, 1]): 8-bit black is ~1/64 with JPEG noise
    log_floor: float = 1.0 / 64.0
    # mask: hysteresis at these fractions of the filament's contrast (median over its skeleton)
    mask_low: float = 0.35
    mask_high: float = 0.55
    # ... and the feature's noise: the mask needs > noise_sigmas x the background's MAD sigma
    noise_sigmas: float = 4.0
    # colour: pixels whose chroma contrast exceeds its median by this many robust sigmas are
    # the candidates for a coloured filament's colour (a thin line covers ~0.5-2 % of the
    # frame; the wall's chroma noise is gaussian-like, 8 sigma keeps ~none of it)
    chroma_sigmas: float = 8.0
    # ridge test: Sato at sigma = ridge_sigma_widths x w; a mask pixel stays if within one w of
    # a pixel whose ridge response is > ridge_fraction x the response's median on the filament
    ridge_sigma_widths: float = 0.3
    ridge_fraction: float = 0.25
    # sleeve: blob thicker than sleeve_widths w (20 mm / 1.75 mm ~ 11 w), strong contrast
    # (> sleeve_contrast x the filament's), within sleeve_reach w of the filament, filled
    # (solidity >= sleeve_solidity: a box seen at any angle is ~1, measured 0.9-0.95 on the
    # synthetic sleeves; a lighting blotch or a blob merged with strands <= 0.6-0.8)
    sleeve_widths: float = 4.0
    # ... and no longer than sleeve_max_aspect x its width (the seed's sleeve is 30 x 20 mm,
    # 1.5; a clamp block seen at a slant <= ~3; the frame's dark edge in hard10 was 38)
    sleeve_max_aspect: float = 4.0
    sleeve_solidity: float = 0.85
    sleeve_contrast: float = 0.5
    sleeve_reach: float = 6.0
    # the clamp is the filament's highest point: every stable state of n = 1.25-4.5 lies below
    # its clamp (max y <= 1e-9 L on the reference's states, 25 alphas per stable piece:
    # test_image). A sleeve whose mouth lies below the clamp's chain by more than
    # clamp_rise_fraction of the chain's height (and sleeve_reach w) is not the clamp's: a
    # crossing of light strands with their shadows seen as a sleeve (a held-out n = 4 at 459,
    # 56 %), the chain is then started from the highest end. A camera rolled by 5 deg raises a
    # point one chain height away by ~9 % of it.
    clamp_rise_fraction: float = 0.25
    # skeleton cut where the mask's half-width exceeds thick_factor x the filament's (a
    # perpendicular crossing's core reaches sqrt 2; straight filament 1.0 +- 0.1) and within
    # clear_widths w of a junction or a thick point
    thick_factor: float = 1.3
    clear_widths: float = 1.5
    thick_run_widths: float = 1.0
    # ... after pruning spurs up to spur_widths w long from the skeleton (a bump of the mask
    # of half a width gives a spur of ~half a width; a filament's own tip is never that close
    # to a crossing but in photos where it ends on another strand)
    spur_widths: float = 1.5
    # refinement: centroid of the coverage-linear contrast above this fraction of its value at
    # the skeleton pixel. A dark filament's soft shadow has its polarity and would pull a plain
    # centroid: half height; a light filament's shadow is dark (clipped to 0 already) and its
    # shaded, peaked profile is noisier above half height: the whole profile (measured on the
    # synthetic photos: 95th percentile of the error 0.17 px dark; light 0.35 -> 0.25 px)
    refine_level_dark: float = 0.5
    refine_level_light: float = 1e-9
    # a light filament's cast shadow (_casts_shadow): the dark pieces lie 0.6-4 of the light
    # chain's widths beside it (a 3 mm offset of a 1.75 mm filament is 1.7 widths; its
    # highlight and a sharpening halo are within half a width) along half of it, their offsets
    # in one direction (mean unit offset >= 0.8), and the light chain scores at least 0.2 of the
    # dark one's length x contrast; and the dark line is at least shadow_width_ratio times as
    # wide as the light one (a shadow is wider and softer than its filament: measured 5-7 at the
    # preview for the white tubes beside their shadows, dev08, hard09 and a held-out one; the
    # strip of wall between a blue tube and its shadow 3 mm away read as a light line 3.0 px
    # wide beside the tube's 1.8, held-out fresh21, and took the polarity)
    shadow_width_ratio: float = 1.0
    shadow_min_widths: float = 0.6
    shadow_max_widths: float = 4.0
    shadow_fraction: float = 0.5
    shadow_coherence: float = 0.8
    shadow_light_score: float = 0.2
    # texture: the polarity chosen has texture_rivals or more other chains carrying at least
    # texture_rival_share of its best chain's length x contrast (a wood grain's dark lines: 59
    # and 41 at the preview of two held-out photos with a white tube on wood; one filament,
    # a coil broken at its crossings too, 0-2), the other polarity at most one, and a best chain
    # of at least texture_other_score of the first's (the white tube's: 0.68): the other is
    # the filament's (a held-out photo was refused as 'cluttered' with dark grain lines)
    texture_rivals: int = 5
    texture_rival_share: float = 0.5
    texture_other_score: float = 0.25
    # a filament whose colour's chroma (its contrast vector less its grey part) is at least this
    # share of it is refined on the chroma alone (0: never)
    chroma_refine_share: float = 0.35
    # a shiny filament's specular highlight (a light stripe along a dark filament) is filled by
    # a grey closing this many w wide (at least 3 px): wider than a highlight (~0.1-0.4 w; at
    # 0.4 the 24 Mpx photo's blue tube stayed split and merged with its shadow), narrower than
    # the wall between neighbouring strands of a coil; what the closing joins that was never
    # one line (a ruler's ticks, pen strokes) is rejected by solid_fraction
    highlight_widths: float = 0.6
    # ... and at the first look (the width not known yet) this many px; split_close_px when
    # that finds only a line thinner than preview_min_width_px (a highlight may split it)
    first_close_px: int = 3
    split_close_px: int = 5
    # pieces shorter than this many w are dropped (spurs, crossing debris, pen strokes)
    min_piece_widths: float = 3.0
    # a filament is at least this many full-resolution px wide (the thinnest is 4 px;
    # a line of 1-2 px is an edge, a pen stroke, a crack)
    min_width_px: float = 2.5
    # consistency: width within [1/width_ratio, width_ratio] x the median, contrast above
    # contrast_ratio x the median (a cable end is ~2x wider; a shadow's contrast is lower):
    # the skeleton's contrast at the preview, the refined centre's after it (contrast_ratio_refined:
    # measured on the hard benchmark's photos, pieces on the filament read >= 0.56 x the median
    # there, shadow rims along the clamp block and grain lines up to 0.48)
    width_ratio: float = 1.6
    contrast_ratio: float = 0.4
    # ... and the width median is over pieces with a contrast above no_contrast_ratio x the
    # median (a frame's edge reads 0: _select)
    no_contrast_ratio: float = 0.1
    contrast_ratio_refined: float = 0.5
    # the edge of a wide object: the photo's colour step across a piece, side_widths w each
    # side, over its contrast above side_step_ratio (measured: the frame's dark border in
    # hard10 2.0; filament pieces <= 0.3 on a plain wall and up to 0.96 with a light
    # filament's dark cast shadow on one side, hard26)
    side_widths: float = 3.5
    side_step_ratio: float = 1.5
    # ... and a piece must be unbroken (before the highlight closing, the feature's maximum
    # across half a width above half its contrast) along solid_fraction of its length: a
    # ruler's 1 px ticks 4 px apart, joined by the closing into a filament-like bar, are not
    # (measured: filament pieces 1.00 in 8 hard-benchmark photos, shiny, blurred, JPEG 70 and
    # 4 px ones among them; the ruler's joined ticks 0.25, a label's joined pen strokes 0.81)
    solid_fraction: float = 0.9
    # frame edge: a piece with more than edge_fraction of its points within edge_widths w of
    # the image's border is the frame's edge, not the filament
    edge_widths: float = 1.0
    edge_fraction: float = 0.5
    # ... and a piece with an end within edge_widths w of the photo's border that is straight
    # (within straight_dev_widths w of its chord) over at least straight_out_widths w is a line
    # of the scene running out of the photo (the frame's edge a few % inside the border, its
    # step too soft for side_step_ratio: held12 fresh13, 184 w long, 0.14 w off its chord), not
    # the filament: a filament photographed whole ends inside the photo, and its tip curls
    # (the straightest stretch of the true centrelines of 13 benchmark sets: 147 w within 0.5 w
    # of its chord, none at the border)
    straight_out_widths: float = 50.0
    straight_dev_widths: float = 0.5
    # chaining: gaps up to max_gap_widths (two turns side by side merge over long stretches:
    # 110 px = 16 w in the seed's case); both ends must point across the gap to within
    # acos(min_alignment) (60 degrees); the end direction is read over end_widths
    max_gap_widths: float = 40.0
    min_alignment: float = 0.5
    end_widths: float = 2.0
    # a busy background (wood grain, fabric) gives many stretches of line: more than this is
    # refused, not fitted (the seed's n = 2 coil gives 7, an n = 4 coil's crossings ~20)
    max_stretches: int = 60
    # ... and before refining: more than clutter_factor x max_stretches pieces of skeleton at
    # the working scale is refused at once (selection keeps most pieces of a busy background:
    # hard20's 1206 pieces gave 1204 stretches)
    clutter_factor: int = 4
    # no filament: less than this many w of centreline in all
    min_length_widths: float = 30.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            check_real(f.name, getattr(self, f.name), low=0.0, prefix="ImageParams.")
        if not self.mask_low < self.mask_high:
            raise ValueError("ImageParams.mask_low must be below mask_high")


@dataclasses.dataclass(frozen=True, eq=False)
class Piece:
    """One stretch of skeleton: ``points`` (K, 2) full-resolution pixels (x right, y down),
    ``width_px`` and ``contrast`` (log ratio to the background, along the filament's colour) as
    medians along it, and ``reason`` why it was rejected (None when kept)."""

    points: np.ndarray
    width_px: float
    contrast: float
    reason: str | None = None


@dataclasses.dataclass(frozen=True, eq=False)
class ExtractedCentreline:
    """What :func:`extract_centreline` found.

    ``success``, ``status`` ("ok", "blank", "no_filament", "too_short", "cluttered") and ``message`` (one
    sentence); ``centreline`` (drod.fit.Centreline, full-resolution pixels, ordered from the
    clamp; None on failure); ``diameter_px`` (the filament's width, full-resolution px);
    ``sleeve_px`` [x0, y0, x1, y1] (None if none was found); ``clamp_px`` (x, y) and
    ``clamp_source`` ("given", "sleeve", "highest end"); ``kept`` (Pieces in chain order; the
    first ``chained`` of them are the clamp's own chain, joined through crossings and gaps by
    the straight-through rule, the others were kept as within max_gap_widths of it) and
    ``rejected`` (Pieces with their reasons); ``polarity`` ("dark"/"light"); ``factor`` (the
    reduction the centreline was found at: 1 = full resolution); ``mask`` and ``skeleton``
    ((h, w) bool at that scale) with ``origin`` (x0, y0), the full-resolution pixel of the
    mask's corner (a ``--roi``/crop), so full = origin + (mask index + 0.5) * factor - 0.5;
    ``fill``: the colour a photo's transparent pixels were composited over
    (:func:`drod.fit.photo.background_fills`; None without opacity), for the fit to do the same."""

    success: bool
    status: str
    message: str
    centreline: Centreline | None = None
    diameter_px: float | None = None
    sleeve_px: list | None = None
    clamp_px: tuple | None = None
    clamp_source: str | None = None
    kept: list = dataclasses.field(default_factory=list)
    chained: int = 0
    rejected: list = dataclasses.field(default_factory=list)
    polarity: str | None = None
    factor: int = 1
    origin: tuple = (0, 0)
    mask: np.ndarray | None = None
    skeleton: np.ndarray | None = None
    shape: tuple = (0, 0)
    fill: tuple | None = None


# ---------------------------------------------------------------------------------------------
# geometry helpers (working-scale pixels)

def _crossing_number(skel):
    """Number of 0 -> 1 transitions around each pixel's 8-neighbourhood ring (>= 3: junction)."""
    p = np.pad(skel.astype(np.int8), 1)
    h, w = skel.shape
    ring = [(-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1), (-1, -1)]
    vals = [p[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy, dx in ring]
    cn = np.zeros(skel.shape, np.int8)
    for a, b in zip(vals, vals[1:] + vals[:1]):
        cn += ((a == 0) & (b == 1)).astype(np.int8)
    return cn


def _prune_spurs(skel, max_len, rounds=2):
    """The skeleton without its spurs: branches from a junction to a free end shorter than
    ``max_len`` px (twice: a spur of a spur). A branch between two junctions (the bridge of a
    crossing) and the filament's own ends (longer than max_len from any junction) stay."""
    from scipy import ndimage as ndi
    from skimage.measure import label
    from skimage.morphology import skeletonize

    eight = np.ones((3, 3), bool)
    for _ in range(rounds):
        cn = _crossing_number(skel)
        nb = ndi.convolve(skel.astype(np.int8), eight.astype(np.int8), mode="constant") - 1
        junction = skel & (cn >= 3)
        if not np.any(junction):
            break
        jzone = ndi.binary_dilation(junction, structure=eight) & skel
        branches = skel & ~jzone
        lab = label(branches, connectivity=2)
        k = int(lab.max())
        if k == 0:
            break
        size = np.bincount(lab.ravel(), minlength=k + 1)
        free = np.bincount(lab[branches & (nb <= 1)], minlength=k + 1) > 0
        touch = np.bincount(lab[branches & ndi.binary_dilation(jzone, structure=eight)], minlength=k + 1) > 0
        spur = free & touch & (size < max_len)
        spur[0] = False
        if not np.any(spur):
            break
        skel = skeletonize(skel & ~spur[lab])
    return skel


def _longest_path(coords):
    """Pixels (K, 2) of one 8-connected component -> indices of its longest shortest path."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import shortest_path
    from scipy.spatial import cKDTree

    if len(coords) == 1:
        return np.array([0])
    tree = cKDTree(coords)
    pairs = tree.query_pairs(1.5, output_type="ndarray")
    if len(pairs) == 0:
        return np.array([0])
    wts = np.hypot(*(coords[pairs[:, 0]] - coords[pairs[:, 1]]).T)
    k = len(coords)
    g = coo_matrix((np.concatenate([wts, wts]), (np.concatenate([pairs[:, 0], pairs[:, 1]]),
                                                  np.concatenate([pairs[:, 1], pairs[:, 0]]))), shape=(k, k)).tocsr()
    d0 = shortest_path(g, indices=0, directed=False)
    a = int(np.argmax(np.where(np.isfinite(d0), d0, -1)))
    da, pred = shortest_path(g, indices=a, directed=False, return_predecessors=True)
    b = int(np.argmax(np.where(np.isfinite(da), da, -1)))
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    return np.array(path[::-1])


def _refine(points_rc, feature, radius, level):
    """Centroid of (feature - level)+ in a disk of ``radius`` around each (row, col) point: the
    part of the profile above half height (``level`` (K,) per point), so that a neighbouring
    lower shoulder (a touching shadow) does not pull the centre."""
    R = int(math.ceil(radius))
    off = np.arange(-R, R + 1)
    dy, dx = np.meshgrid(off, off, indexing="ij")
    disk = (dy**2 + dx**2) <= radius**2
    dy, dx = dy[disk], dx[disk]
    h, w = feature.shape
    rr = np.clip(points_rc[:, 0:1] + dy[None, :], 0, h - 1)
    cc = np.clip(points_rc[:, 1:2] + dx[None, :], 0, w - 1)
    wgt = np.maximum(feature[rr, cc] - level[:, None], 0.0)
    tot = wgt.sum(axis=1)
    ok = tot > 1e-12
    out = points_rc.astype(float).copy()
    out[ok, 0] = (wgt[ok] * rr[ok]).sum(axis=1) / tot[ok]
    out[ok, 1] = (wgt[ok] * cc[ok]).sum(axis=1) / tot[ok]
    return out


def _chain(pieces, d, prm: ImageParams, *, terminal=None):
    """Order the pieces (list of (K_i, 2) xy arrays) along the filament: greedy straight-through
    joins at the gaps. ``terminal``: the end (2 i + 0 for piece i's start, + 1 for its end) that
    is the clamp, never joined. Returns a list of chains, each a list of (piece index, reversed)."""
    m = len(pieces)
    if m == 0:
        return []
    nend = max(2, int(round(prm.end_widths * d)))
    ends = []  # (piece, which: 0 start / 1 end, position, outward unit direction)
    for i, p in enumerate(pieces):
        k = min(nend, len(p) - 1)
        for which, (a, b) in enumerate(((p[0], p[k]), (p[-1], p[-1 - k]))):
            v = a - b
            nv = np.hypot(*v)
            ends.append((i, which, a, v / nv if nv > 0 else v))
    cand = []
    pos = np.array([e[2] for e in ends]) if ends else np.zeros((0, 2))
    for x in range(len(ends)):
        gvec = pos - pos[x]
        gl_all = np.hypot(gvec[:, 0], gvec[:, 1])
        for y in np.flatnonzero(gl_all <= prm.max_gap_widths * d):
            if y <= x:
                continue
            i, _, pa, ua = ends[x]
            j, _, pb, ub = ends[y]
            if i == j or terminal in (x, y):
                continue
            gl = float(gl_all[y])
            if gl > 0:
                gu = gvec[y] / gl
                if ua @ gu < prm.min_alignment or -(ub @ gu) < prm.min_alignment:
                    continue
            cand.append((gl, x, y))
    cand.sort()
    parent = list(range(m))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    link = {}
    for gl, x, y in cand:
        if x in link or y in link:
            continue
        i, j = ends[x][0], ends[y][0]
        if root(i) == root(j):
            continue
        parent[root(i)] = root(j)
        link[x] = y
        link[y] = x
    seen = set()
    chains = []
    for start in range(len(ends)):
        i = start // 2
        if i in seen or start in link:
            continue
        chain, e = [], start
        while True:
            i, which = e // 2, e % 2
            seen.add(i)
            chain.append((i, which == 1))
            other = 2 * i + (1 - which)
            if other not in link:
                break
            e = link[other]
        chains.append(chain)
    return chains


# ---------------------------------------------------------------------------------------------
# one scale

def block_median(img, q, size):
    """Median of each channel over ~``size`` x ``q`` pixels: the block means of q x q blocks,
    median-filtered over size x size blocks, interpolated back (bilinear) to img's shape."""
    from scipy import ndimage as ndi

    h, w = img.shape[:2]
    q = max(1, int(q))
    hh, ww = max(1, h // q), max(1, w // q)
    small = img[:hh * q, :ww * q].reshape(hh, q, ww, q, -1).mean(axis=(1, 3), dtype=np.float32)
    med = np.empty_like(small)
    for c in range(small.shape[2]):
        med[..., c] = ndi.median_filter(small[..., c], size=int(size), mode="nearest")
    # block centres at (i + 0.5) q - 0.5 in img pixels: bilinear back to img's shape
    out = np.empty((h, w, small.shape[2]), np.float32)
    for c in range(small.shape[2]):
        out[..., c] = ndi.zoom(med[..., c], (h / hh, w / ww), order=1, mode="nearest", grid_mode=True,
                               output=np.float32)[:h, :w]
    return out


_CONTRAST_CACHE: dict = {}
# the preview looks at both polarities at once, one thread each (extract_centreline): the cache
# is shared, so one computes a contrast while the other waits for it
_CONTRAST_LOCK = threading.Lock()


def _contrast(rgb, window, prm):
    """v = log(rgb) - log(local background), (h, w, 3) float32; the background is the median
    over ~``window`` px (block median: blocks of window / 6, at least 2 px, a 7 x 7 median of
    them). The last few are cached per image (both polarities use the same ones)."""
    q = max(2, int(round(window / 6.0)))
    key = (id(rgb), rgb.shape, q)
    with _CONTRAST_LOCK:
        if key in _CONTRAST_CACHE:
            return _CONTRAST_CACHE[key]
        bg = block_median(rgb, q, 7)
        lf = np.float32(prm.log_floor)
        v = np.log(rgb + lf)
        v -= np.log(bg + lf)
        if len(_CONTRAST_CACHE) >= 4:
            _CONTRAST_CACHE.pop(next(iter(_CONTRAST_CACHE)))
        _CONTRAST_CACHE[key] = v
        return v


@dataclasses.dataclass
class _Scale:
    """Working-scale state of one extraction (internal)."""

    feature: np.ndarray
    linear: np.ndarray
    mask: np.ndarray
    skeleton: np.ndarray
    width: float
    contrast: float
    pieces: list          # (K, 2) xy working px
    widths: list
    contrasts: list
    sleeve_blob: np.ndarray | None
    u: np.ndarray
    score: float
    colour: np.ndarray | None = None  # the filament's linear contrast F / B - 1 (None: grey)
    sides: list | None = None  # per piece, _side_step
    solid: list | None = None  # per piece, the share of it that is unbroken before the closing
    by_shadow: bool = False  # the light polarity, chosen over its own cast shadow (_casts_shadow)
    rivals: int = 0  # other chains carrying >= texture_rival_share of the best's score (_chain_score)
    rough: bool = False  # the preview's look: contrasts on the skeleton, not on refined centres


def _linear(v, polarity, colour=None, along=None):
    """Coverage-linear contrast (h, w) >= 0 from the log contrast v (h, w, 3). Grey (``colour``
    None): with m the mean log ratio over the channels (the log ratio of the geometric mean),
    1 - exp(m) for a dark filament (its darkness as a fraction of the background), exp(m) - 1
    for a light one. Coloured: a pixel covered to a fraction c by a filament of colour F on a
    background B is c F + (1 - c) B, so r = exp(v) - 1 = c (F / B - 1) per channel, and its
    projection on ``colour`` (the filament's own r, F / B - 1) over |colour|^2 is c: the
    filament's coverage whatever its colour (a yellow tube on terracotta is darker than the
    wall in its shaded half and lighter in its lit half, but of one hue throughout: the grey
    formula saw only its edges). A pixel half covered by the filament gets half the value of
    a covered one, whichever the polarity (the log contrast itself would weigh a light
    filament's partial pixels more). ``along``: project on this direction instead, over its
    product with ``colour`` (still c: the chroma of the refinement, which a grey shadow lacks)."""
    if colour is None:
        m = v.mean(axis=2)
        out = -np.expm1(m) if polarity == "dark" else np.expm1(np.minimum(m, 5.0))
    else:
        # r . d / (colour . d): c for a pixel covered to c by the filament, whatever d
        if along is None:
            dl = np.asarray(colour, np.float32)
            coef = dl / np.float32(dl @ dl)
        else:
            d = np.asarray(along, np.float64)
            coef = (d / float(np.asarray(colour, np.float64) @ d)).astype(np.float32)
        out = np.tensordot(np.expm1(np.minimum(v, 5.0)), coef, axes=([2], [0]))
    return _fill_highlight(np.maximum(out, 0.0).astype(np.float32))


def _is_grey(u):
    """True when the colour direction u is the plain polarity +-(1, 1, 1)/sqrt 3."""
    return abs(abs(float(np.sum(u))) / math.sqrt(3.0) - 1.0) < 1e-4


def _robust_sigma(x):
    med = np.median(x)
    return 1.4826 * float(np.median(np.abs(x - med))) + 1e-6


def _width_of(mask, skel, dt=None):
    from scipy import ndimage as ndi

    if dt is None:
        dt = ndi.distance_transform_edt(mask)
    vals = dt[skel]
    if vals.size == 0:
        return None
    # a skeleton pixel's EDT is the half-width + ~0.5 px (pixel centres): width = 2 EDT - 1
    return max(2.0 * float(np.median(vals)) - 1.0, 1.0)


class _Close(threading.local):
    """The highlight closing's width (px) of the extraction running in this thread."""

    size = 3


_CLOSE = _Close()


def _fill_highlight(x):
    """Grey closing across ~``_CLOSE.size`` px: a specular highlight along a shiny filament
    (a narrow dip of its contrast, 1-3 px wide at 7 px) is filled, so the filament is one line
    and not two thin ones; strands further apart than that stay apart."""
    from scipy import ndimage as ndi

    k = int(_CLOSE.size)
    return ndi.grey_closing(x, size=(k, k)) if k >= 2 else x


def _feature(v, u):
    f = np.maximum(np.tensordot(v, u.astype(np.float32), axes=([2], [0])), 0.0).astype(np.float32)
    return _fill_highlight(f)


def _first_mask(f, prm):
    """A provisional mask of ``f``: Otsu over the pixels above the noise, then the filament's
    contrast (median over its skeleton) and width."""
    from skimage.filters import threshold_otsu
    from skimage.morphology import skeletonize

    sig = _robust_sigma(f[::4, ::4])
    floor = prm.noise_sigmas * sig
    cand = f[::2, ::2]
    cand = cand[cand > floor]
    if cand.size < 50:
        return None
    t = max(float(threshold_otsu(cand)), floor)
    m = f > t
    sk = skeletonize(m)
    if not np.any(sk):
        return None
    c = float(np.median(f[sk]))
    return m, sk, c, floor, t


def _one_scale(rgb, opacity, prm: ImageParams, polarity: str, *, width_hint=None, u=None, colour=None,
               clamp_w=None, rough=False, sleeve=False, guide=None, prefer=None, frame=(True,) * 4):
    """Extraction at one working scale. Returns _Scale or a (status, message) tuple.
    ``frame``: (left, top, right, bottom), which of the crop's sides are the photo's border."""
    from scipy import ndimage as ndi
    from skimage.filters import apply_hysteresis_threshold, sato
    from skimage.measure import label
    from skimage.morphology import remove_small_objects, skeletonize

    h, w = rgb.shape[:2]
    # the highlight filter's width: 3 px at the first look, then ~0.4 filament widths (odd)
    _CLOSE.size = prm.first_close_px if width_hint is None else max(3, 2 * int(round(prm.highlight_widths * width_hint / 2)) + 1)
    if width_hint is None:
        # first look: a generic background window (1/25 of the frame) for a width estimate
        window = max(min(h, w) / 25.0, 8.0)
    else:
        window = max(prm.background_widths * width_hint, 8.0)
    v = _contrast(rgb, window, prm)
    transparent = None
    if opacity is not None:
        transparent = ndi.binary_dilation(opacity < 0.5, iterations=2)
        v[transparent] = 0.0
    sign = -1.0 if polarity == "dark" else 1.0
    u0 = np.full(3, sign / math.sqrt(3.0), np.float32)
    f = _feature(v, u0 if u is None else u)
    first = _first_mask(f, prm)
    if first is None:
        return ("no_filament", f"no filament found: nothing {polarity}er than its surroundings")
    m0, sk0, c0, floor, t_otsu = first
    if u is None:
        # the filament's colour: mean contrast vector over its provisional skeleton; kept when
        # it separates better (contrast over the background's noise) than plain luminance
        cands = [v[sk0].mean(axis=0)]
        # ... or the colour of what differs most in hue from its surroundings: a red filament
        # on wood, a yellow one on a beige wall, is weaker in grey than the grain or its own
        # shadow (both grey against the wall) but stands out in chroma; candidates: the mean
        # contrast of the chroma outliers (the pixels beyond chroma_sigmas robust sigmas of
        # the chroma contrast |v - mean(v)|), and its chroma part alone (blind to grey)
        chroma = v - v.mean(axis=2, keepdims=True)
        cm = np.sqrt(np.sum(chroma * chroma, axis=2))
        sub_cm = cm[::2, ::2]
        # ... and at least half the chroma near the top of its range (its 99.5th percentile: a
        # filament covers > 0.5 % of the frame): on a clean photo the noise sigma is tiny and
        # every faint fringe of the grain or the clutter would count (hard10: the ruler's and the
        # cable's fringes took the colour and the clamp went to the ruler)
        out = cm > max(float(np.median(sub_cm)) + prm.chroma_sigmas * _robust_sigma(sub_cm),
                       0.5 * float(np.percentile(sub_cm, 99.5)))
        if int(out.sum()) >= 50:
            vo = v[out]
            lum_o = float(np.median(vo.mean(axis=1)))
            if lum_o * sign > 0:  # the outliers are of this polarity (darker / lighter)
                co = vo.mean(axis=0)
                cands.append(co)
                hue = co - co.mean()
                if np.linalg.norm(hue) >= math.sqrt(3.0) * abs(float(co.mean())):
                    # a colour more hue than grey (a red filament on wood: hue 0.73, grey 0.68
                    # in log units): its chroma alone is blind to grey grain and shadows; not
                    # for a grey filament's colour fringes (JPEG chroma around a black line)
                    cands.append(hue)
                if prefer == "fisher":
                    # asked for (the first attempt was cluttered: a textured background's lines
                    # outnumbered the filament): Fisher's discriminant of the outliers' colour
                    # against the background's own variation, Sigma^-1 co, Sigma the covariance
                    # of the contrast over the other pixels (trimmed of the sleeve's and the
                    # clutter's largest 2 %). A wood grain varies mostly in grey, so that
                    # direction is suppressed and a red filament on it stands out (hard37)
                    bgv = v[::4, ::4][~out[::4, ::4]]
                    nv = np.sqrt(np.sum(bgv * bgv, axis=1))
                    bgv = bgv[nv <= np.percentile(nv, 98.0)]
                    if len(bgv) >= 50:
                        cov = np.cov(bgv.T.astype(np.float64)) + 1e-6 * np.eye(3)
                        fis = np.linalg.solve(cov, co.astype(np.float64))
                        fis = (fis / np.linalg.norm(fis)).astype(np.float32)
                        fc = _feature(v, fis)
                        fc_first = _first_mask(fc, prm)
                        if fc_first is not None:
                            cands = []
                            f, first, u0 = fc, fc_first, fis
                            m0, sk0, c0, floor, t_otsu = first
        best_snr = c0 / max(floor, 1e-6)
        for uc in cands:
            nu = float(np.linalg.norm(uc))
            if not nu > 0 or float(uc @ u0) < -1e-6:
                continue
            uc = (uc / nu).astype(np.float32)
            fc = _feature(v, uc)
            fc_first = _first_mask(fc, prm)
            if fc_first is not None:
                snr_c = fc_first[2] / max(fc_first[3], 1e-6)
                if snr_c > 1.1 * best_snr:
                    f, first, u0, best_snr = fc, fc_first, uc, snr_c
                    m0, sk0, c0, floor, t_otsu = first
        u = u0
    wid = width_hint if width_hint is not None else _width_of(m0, sk0)
    if wid is None:
        return ("no_filament", "no filament found")
    if width_hint is None:
        # the first look's width, capped (a photo whose strongest object is no thin line: the
        # ridge filter's cost grows with its sigma; a filament at the preview's scale is < 15 px)
        wid = min(wid, max(min(h, w) / 40.0, 16.0))
    # the filament's contrast: median of f over the skeleton of the pixels at least half as
    # contrasted as the provisional mask's median (thin lines of the right polarity)
    c = c0
    # the hysteresis runs on the coverage-linear contrast (so a light and a dark filament get
    # the same mask: in log contrast a third of a light filament's height is a sixth of its
    # coverage), above the log feature's noise floor
    if colour is None and not _is_grey(u):
        # the filament's own linear contrast vector (F / B - 1): its mean over the skeleton of
        # the provisional mask, taken along the chosen colour direction
        colour = np.expm1(np.minimum(v[sk0], 5.0)).mean(axis=0)
        if not float(colour @ colour) > 1e-8:
            colour = None
    lin = _linear(v, polarity, colour)
    sig_r = max(prm.ridge_sigma_widths * wid, 0.7)
    ridge = sato(f, sigmas=[sig_r], black_ridges=False, mode="reflect")
    gref = None
    if guide is not None and len(guide):
        # where the first pass found the filament (working px here): its own contrast and
        # ridge response, the maximum within half a width of each point (the guide is ~1 px
        # off at this scale), not those of the strongest object in the frame (a black cable,
        # the frame's edge, a ruler's print take Otsu's threshold and would raise the mask's)
        g = np.clip(np.round(np.asarray(guide, float)[:, ::-1]).astype(int), 0, [h - 1, w - 1])
        size = 2 * int(math.ceil(0.5 * wid)) + 1
        gl = ndi.maximum_filter(lin, size=size)[g[:, 0], g[:, 1]]
        gr = ndi.maximum_filter(ridge, size=size)[g[:, 0], g[:, 1]]
        if np.median(gl) > 0 and np.median(gr) > 0:
            gref = (float(np.median(gl)), float(np.median(gr)))
    if gref is not None:
        c_lin, ref = gref
        mask = apply_hysteresis_threshold(lin, prm.mask_low * c_lin, prm.mask_high * c_lin) & (f > floor)
    else:
        c_lin = float(np.median(lin[sk0]))
        mask = apply_hysteresis_threshold(lin, prm.mask_low * c_lin, prm.mask_high * c_lin) & (f > floor)
        ref = float(np.median(ridge[sk0])) if np.any(sk0) else float(ridge.max())
    # ridge test at the filament's scale (Sato): thin lines stay, blob interiors and soft
    # wide shadows go
    near_ridge = ndi.binary_dilation(ridge > prm.ridge_fraction * ref, iterations=max(1, int(round(wid))))
    mask &= near_ridge
    mask = remove_small_objects(mask, max_size=max(int(prm.min_piece_widths * wid * wid), 4))
    skel = skeletonize(mask)
    if not np.any(skel):
        return ("no_filament", f"no filament found: no thin {polarity} line")
    dt = ndi.distance_transform_edt(mask)
    wid2 = _width_of(mask, skel, dt)
    r = max(0.5 * (wid2 + 1.0), 1.0)  # EDT at the skeleton of a filament of width wid2
    if sleeve is False:
        sleeve_blob = _find_sleeve(rgb, transparent, c, wid2, skel, prm, clamp_w, v, frame)
    else:
        sleeve_blob = sleeve  # found at the preview (None: there is none)
    if sleeve_blob is not None:
        # nothing within a width of the sleeve is filament (its edge's contrast ramp)
        skel = skel & ~ndi.binary_dilation(sleeve_blob, iterations=int(math.ceil(wid2)) + 1)
    # spurs (a bump of the mask where a wood grain's line or a speck touches the filament
    # branches the skeleton every few widths, and each junction would cut it): pruned
    skel = _prune_spurs(skel, prm.spur_widths * wid2)
    # crossings and merged strands: cut
    # thick: where the mask stays wider than thick_factor filaments over more than
    # 2 thick_run_widths along the skeleton (merged strands); a bump where a grain's line or a
    # speck touches the filament is shorter
    # (+ half a pixel: a thin filament along the pixel grid is masked a pixel wider than at a
    # slant; hard31's 4 px filament, vertical for 200 px, read 5 px there and was cut away)
    # the refinement's weights: the coverage-linear contrast (a pixel half covered by the
    # filament weighs half, whichever the polarity)
    lin_ref = lin
    if not rough and colour is not None and prm.chroma_refine_share > 0:
        # a coloured filament is refined on its chroma alone: a cast shadow darkens the wall
        # by the same factor in every channel, so it has no chroma and cannot pull the centre
        # (the full colour's centroid sat 0.6 px towards the shadow on dev01, a blue tube)
        col = np.asarray(colour, np.float64)
        perp = col - col.mean()
        if float(np.linalg.norm(perp)) >= prm.chroma_refine_share * float(np.linalg.norm(col)):
            lin_ref = _linear(v, polarity, colour, along=perp)
    thick = skel & (dt > prm.thick_factor * r + 0.5)
    if np.any(thick) and lin_ref is not lin:
        # ... and for the same reason such a filament's shadow that touches it widens the mask
        # but not its chroma's: a stretch thick in the mask and not in the chroma's mask (its
        # widest within a width of the skeleton, which runs between filament and shadow) is the
        # filament beside its shadow, not merged strands, and is not cut (dev01, a blue tube
        # under a side lamp: clamp 14.3 -> 2.2 widths from the truth; a held-out clutter photo
        # 6.8 -> 0.7)
        sk_ch = lin_ref[skel & ~thick]
        c_ch = float(np.median(sk_ch)) if sk_ch.size else 0.0
        if c_ch > 0:
            mask_ch = apply_hysteresis_threshold(lin_ref, prm.mask_low * c_ch, prm.mask_high * c_ch)
            dt_ch = ndi.maximum_filter(ndi.distance_transform_edt(mask_ch), size=2 * int(math.ceil(r)) + 1)
            thick &= dt_ch > prm.thick_factor * r + 0.5
    if np.any(thick):
        thick &= ndi.distance_transform_edt(~(skel & ~thick)) > prm.thick_run_widths * wid2
    cut = (skel & (_crossing_number(skel) >= 3)) | thick
    if np.any(cut):
        skel = skel & ~(ndi.distance_transform_edt(~cut) <= prm.clear_widths * wid2)
    lin_peak = ndi.maximum_filter(lin_ref, size=2 * int(math.ceil(r + 1.0)) + 1) if not rough else None
    lab = label(skel, connectivity=2)
    pieces, widths, contrasts, solid = [], [], [], []
    if not rough:
        # the feature before the highlight closing, its maximum across the piece within half a
        # width (_unbroken): along a filament (a shiny one too: its edges) it stays high; along
        # a ruler's ticks, which the closing joins into a bar, it drops in every gap
        raw = np.maximum(np.tensordot(v, np.asarray(u, np.float32), axes=([2], [0])), 0.0)
    objs = ndi.find_objects(lab)
    if not rough:
        # a busy background (wood grain under a weak filament) can leave a thousand pieces:
        # refining and chaining them costs ~10 ms each, and more than a few times
        # max_stretches of them cannot give <= max_stretches stretches after selection
        # (measured: 1200 pieces of grain -> 1200 stretches): refused now, in a second
        sizes = np.bincount(lab.ravel())[1:]
        n_long = int(np.sum(sizes >= prm.min_piece_widths * wid2))
        if n_long > prm.clutter_factor * prm.max_stretches:
            return ("cluttered", f"{n_long} pieces of {polarity} line found (more than "
                                 f"{prm.clutter_factor * prm.max_stretches}): the background is too busy "
                                 "to tell the filament; try --roi or --clamp")
    if rough and len(objs) > prm.rough_max_pieces:
        # the preview only needs the filament's long stretches (for the polarity's score and
        # the work box): a busy background's hundreds of short bits cost a graph search each
        sizes = np.bincount(lab.ravel())[1:]
        big = set((np.argsort(sizes)[::-1][:prm.rough_max_pieces] + 1).tolist())
    else:
        big = None
    for reg, sl in enumerate(objs, start=1):
        if sl is None or (big is not None and reg not in big):
            continue
        sub = lab[sl] == reg
        rc = np.argwhere(sub) + np.array([sl[0].start, sl[1].start])
        if len(rc) < prm.min_piece_widths * wid2:
            continue
        path = rc[_longest_path(rc.astype(float))]
        steps = np.hypot(*np.diff(path, axis=0).T).sum() if len(path) > 1 else 0.0
        if steps < prm.min_piece_widths * wid2:
            continue
        pw = max(2.0 * float(np.median(dt[path[:, 0], path[:, 1]])) - 1.0, 1.0)
        pc = float(np.median(f[path[:, 0], path[:, 1]]))
        solid.append(1.0 if rough else _unbroken(raw, path, wid2, 0.5 * pc))
        if rough:
            sub_rc = path.astype(float)
        else:
            # the level: a fraction of the profile's maximum near the point (the skeleton may
            # sit between a filament and a touching shadow, where the contrast is lower)
            peak = lin_peak[path[:, 0], path[:, 1]]
            level = (prm.refine_level_dark if polarity == "dark" else prm.refine_level_light) * peak
            sub_rc = _refine(path, lin_ref, r + 1.0, level)
            # once more from the refined pixel: a skeleton pixel off the centre by one leaves
            # the far edge outside the window
            sub_rc = _refine(np.round(sub_rc).astype(int), lin_ref, r + 1.0, level)
            # the piece's contrast where the filament is, at its refined centre: the skeleton
            # of a filament merged with its cast shadow runs between the two (a blue tube's
            # vertical stretch beside its shadow under a side lamp read 0.7 on the skeleton,
            # 2.1 at its centre, against 2.6 along the rest of it)
            pc = float(np.median(ndi.map_coordinates(f, sub_rc.T, order=1, mode="nearest")))
        pieces.append(np.stack([sub_rc[:, 1], sub_rc[:, 0]], axis=1))
        widths.append(pw)
        contrasts.append(pc)
    score = float(sum(np.hypot(*np.diff(p, axis=0).T).sum() * cc for p, cc in zip(pieces, contrasts)))
    logrgb = np.log(rgb + np.float32(prm.log_floor))
    sides = [_side_step(logrgb, p, wid2, prm) for p in pieces]
    return _Scale(feature=f, linear=lin, mask=mask, skeleton=skel, width=wid2, contrast=c, pieces=pieces, widths=widths,
                  contrasts=contrasts, sleeve_blob=sleeve_blob, u=u, score=score, colour=colour, sides=sides,
                  solid=solid, rough=rough)


def _normals(p, smooth=1):
    """Unit normals (K, 2) of the polyline p (K, 2), either coordinate order: its tangent by
    central differences (averaged over ``smooth`` points), turned by 90 degrees."""
    from scipy.ndimage import uniform_filter1d

    t = np.gradient(p, axis=0)
    if smooth > 1:
        t = uniform_filter1d(t, size=smooth, axis=0, mode="nearest")
    t /= np.maximum(np.hypot(t[:, 0], t[:, 1]), 1e-9)[:, None]
    return np.stack([-t[:, 1], t[:, 0]], axis=1)


def _unbroken(raw, path, wid, level):
    """Share of the skeleton path (K, 2 rows, cols) where the feature before the highlight
    closing, at its maximum along the normal within half a width, exceeds ``level``."""
    from scipy.ndimage import map_coordinates

    if len(path) < 5:
        return 1.0
    p = path.astype(float)
    nrm = _normals(p, smooth=min(9, len(p)))
    best = np.zeros(len(p))
    for k in np.arange(-0.5 * wid, 0.5 * wid + 1e-9, 0.5):
        q = p + k * nrm
        best = np.maximum(best, map_coordinates(raw, [q[:, 0], q[:, 1]], order=1, mode="nearest"))
    return float(np.mean(best > level))


def _side_step(logrgb, p, wid, prm):
    """The step of the photo across the piece ``p`` (K, 2 working xy): the median over its
    points of |log rgb at +side_widths w - log rgb at -side_widths w| (the colour difference
    between the two sides, log units, the scale of the feature). A line on its wall has the
    wall on both sides; at the edge of a wide object (the frame's dark border, a board, a
    ruler's body) the local-median background flips and leaves a line-like strip, with the wall
    on one side and the object on the other."""
    from scipy.ndimage import map_coordinates

    if len(p) < 3:
        return 0.0
    off = prm.side_widths * wid * _normals(p)
    a, b = p + off, p - off
    diff = np.stack([map_coordinates(logrgb[..., ch], [a[:, 1], a[:, 0]], order=1, mode="nearest")
                     - map_coordinates(logrgb[..., ch], [b[:, 1], b[:, 0]], order=1, mode="nearest")
                     for ch in range(logrgb.shape[2])], axis=1)
    return float(np.median(np.sqrt(np.sum(diff * diff, axis=1))))


def _find_sleeve(rgb, transparent, c, wid, skel, prm, clamp_w, v_narrow, frame=(True,) * 4):
    """The sleeve: strong contrast of any colour over a wide background window, thicker than
    sleeve_widths (an opening by a disk done with two distance transforms), next to the
    filament's skeleton, not cut by the photo's border (``frame``: which of the crop's sides,
    left, top, right, bottom, are that border). (h, w) bool or None."""
    from scipy import ndimage as ndi
    from skimage.measure import label

    h, w = rgb.shape[:2]
    vs = _contrast(rgb, max(prm.sleeve_background_widths * wid, min(h, w) / 4.0, 16.0), prm)
    if transparent is not None:
        vs[transparent] = 0.0
    strong = np.sqrt(np.sum(vs * vs, axis=2)) > prm.sleeve_contrast * c
    rad = max(1.0, 0.5 * prm.sleeve_widths * wid)
    core = ndi.distance_transform_edt(strong) > rad
    if not np.any(core):
        return None
    opened = ndi.distance_transform_edt(~core) <= rad
    opened &= strong
    lab = label(opened)
    sizes = np.bincount(lab.ravel())
    sizes[0] = 0
    return _pick_sleeve(lab, sizes, skel, wid, prm, clamp_w, vs, v_narrow, frame)


def _pick_sleeve(lab, sizes, skel, wid, prm, clamp_w, vs, v_narrow, frame=(True,) * 4):
    """The sleeve among the thick blobs (the largest few): one that the photo's border does not
    cut (its shape is then unknown: the frame's edge or a cable's end are blobs at the border
    too; held13 fresh07's sleeve was the frame's edge below a label), that has filament skeleton within
    sleeve_reach widths of it (with a given clamp: that has the clamp within that reach), is
    filled (solidity, area over convex hull, >= sleeve_solidity: a printed sleeve is a solid
    box, a lighting blotch or a blob merged with strands of filament is not), and of the
    strongest contrast among those (an object, not a shade of the wall)."""
    from scipy import ndimage as ndi
    from skimage.morphology import convex_hull_image

    order = np.argsort(sizes)[::-1]
    reach = prm.sleeve_reach * wid
    best, best_level = None, -1.0
    for k in order[:8]:
        if sizes[k] == 0:
            break
        blob = lab == k
        objs = ndi.find_objects(blob.astype(np.int8))[0]
        cut = (objs[1].start == 0, objs[0].start == 0, objs[1].stop == lab.shape[1], objs[0].stop == lab.shape[0])
        if any(c_ and f_ for c_, f_ in zip(cut, frame)):
            continue
        pad = int(math.ceil(reach)) + 1
        sl = tuple(slice(max(s.start - pad, 0), s.stop + pad) for s in objs)
        inside = blob[sl]
        solidity = float(inside.sum()) / max(float(convex_hull_image(inside).sum()), 1.0)
        if solidity < prm.sleeve_solidity:
            continue
        ys, xs = np.nonzero(inside)
        ev = np.linalg.eigvalsh(np.cov(np.stack([xs, ys]).astype(float))) if len(xs) > 2 else np.zeros(2)
        if not ev[0] > 0 or math.sqrt(ev[1] / ev[0]) > prm.sleeve_max_aspect:
            continue  # a bar: the frame's dark edge, a ruler, a cable's end, not a sleeve
        dist = ndi.distance_transform_edt(~inside)
        if clamp_w is not None:
            cy, cx = int(round(clamp_w[1])) - sl[0].start, int(round(clamp_w[0])) - sl[1].start
            if not (0 <= cy < dist.shape[0] and 0 <= cx < dist.shape[1] and dist[cy, cx] <= reach):
                continue
        elif not np.any((dist > 0) & (dist <= reach) & skel[sl]):
            continue
        level = float(np.median(np.sqrt(np.sum(vs[sl][inside] ** 2, axis=1))))
        if level > best_level:
            best, best_level = blob, level
    return best


# ---------------------------------------------------------------------------------------------
# selection and order

_UNCONNECTED = "not connected to the clamp's chain"
_FRAME_EDGE = "along the frame's edge"
_WIDE_EDGE = "the edge of a wider object"
_STRAIGHT_OUT = "a straight line running out of the photo"


def _near_border(p, edge, shape, sides=(True,) * 4):
    """(K,) bool: the points p (K, 2 xy) within ``edge`` px of the border of an image of
    ``shape`` (h, w), on its ``sides`` (left, top, right, bottom) only."""
    h, w = shape[:2]
    return ((sides[0] & (p[:, 0] < edge)) | (sides[1] & (p[:, 1] < edge))
            | (sides[2] & (p[:, 0] > w - 1 - edge)) | (sides[3] & (p[:, 1] > h - 1 - edge)))


def _runs_out_straight(p, edge, shape, frame, min_len, max_dev):
    """True where the piece p (K, 2 xy) has an end within ``edge`` px of a side of the crop of
    ``shape`` that is the photo's border (``frame``: left, top, right, bottom) and its points lie
    within ``max_dev`` px of its chord, at least ``min_len`` px long."""
    if not np.any(_near_border(p[[0, -1]], edge, shape, frame)):
        return False
    chord = p[-1] - p[0]
    length = float(np.hypot(*chord))
    if length < min_len:
        return False
    nrm = np.array([-chord[1], chord[0]]) / length
    return float(np.abs((p - p[0]) @ nrm).max()) < max_dev


def _select(sc: _Scale, prm: ImageParams, shape, clamp_w, factor, frame=(True,) * 4):
    """Consistency tests, chaining from the clamp. Returns (kept [(K,2)] in order, kept meta,
    rejected [(points, width, contrast, reason)], clamp (x, y), clamp source, the number of kept
    pieces in the clamp's own chain: the first ones; the others were appended as near it).
    ``frame``: which sides of the crop (left, top, right, bottom) are the photo's border."""
    pieces, widths, contrasts = sc.pieces, sc.widths, sc.contrasts
    if not pieces:
        return [], [], [], None, None, 0
    lengths = np.array([np.hypot(*np.diff(p, axis=0).T).sum() for p in pieces])
    wts = lengths / lengths.sum()

    def wmedian(x, among=None):
        x = np.asarray(x)
        wt = wts if among is None else np.where(among, wts, 0.0)
        o = np.argsort(x)
        cw = np.cumsum(wt[o])
        return float(x[o][min(np.searchsorted(cw, 0.5 * cw[-1]), len(x) - 1)])

    cmed = wmedian(np.array(contrasts))
    c_min = (prm.contrast_ratio if sc.rough else prm.contrast_ratio_refined) * cmed
    # the filament's width: the median over the pieces that are lines at all, with a contrast at
    # their refined centre above no_contrast_ratio of the median (a frame's edge read 0.00 for
    # 1.41: 1062 px of it against the filament's 2500 set the median to 3 px for a 7-9 px
    # filament, rejected for its width, a held-out photo; the median over the pieces passing the
    # contrast test instead lost a clutter photo whose faint thin lines, 0.26 of the median,
    # had kept it at the filament's)
    line = np.asarray(contrasts) > prm.no_contrast_ratio * cmed
    wmed = wmedian(np.array(widths), line if np.any(line) else None)
    rejected, ok = [], []
    edge = prm.edge_widths * sc.width
    for i, p in enumerate(pieces):
        reason = None
        if widths[i] * factor < prm.min_width_px:
            reason = f"width {widths[i] * factor:.1f} px, thinner than a filament ({prm.min_width_px:g} px)"
        elif not (wmed / prm.width_ratio <= widths[i] <= wmed * prm.width_ratio):
            reason = f"width {widths[i]:.1f} px against {wmed:.1f}"
        elif contrasts[i] < c_min:
            reason = f"contrast {contrasts[i]:.2f} against {cmed:.2f}"
        elif sc.sides is not None and sc.sides[i] > prm.side_step_ratio * contrasts[i]:
            reason = _WIDE_EDGE
        elif sc.solid is not None and sc.solid[i] < prm.solid_fraction:
            reason = f"broken along {100 * (1 - sc.solid[i]):.0f} % of it (a ruler's ticks, a dashed line)"
        elif _near_border(p, edge, shape).mean() > prm.edge_fraction:
            reason = _FRAME_EDGE
        elif _runs_out_straight(p, edge, shape, frame, prm.straight_out_widths * sc.width,
                                prm.straight_dev_widths * sc.width):
            reason = _STRAIGHT_OUT
        if reason is None:
            ok.append(i)
        else:
            rejected.append((p, widths[i], contrasts[i], reason))
    if not ok:
        return [], [], rejected, None, None, 0
    sub = [pieces[i] for i in ok]
    sub_len = lengths[ok]
    # the clamp end, before chaining (it is never joined to anything): nearest the given clamp;
    # else nearest the sleeve; else the highest end; among pieces of at least min_length_widths / 4
    # widths (or the longest), so that crossing debris next to the sleeve does not take it
    ends = [(2 * i + which, p[0] if which == 0 else p[-1]) for i, p in enumerate(sub) for which in (0, 1)]
    if clamp_w is not None:
        target = np.asarray(clamp_w, float)
        key = lambda q: float(np.hypot(*(q - target)))  # noqa: E731
        source = "given"
    elif sc.sleeve_blob is not None:
        # the filament leaves the sleeve through the middle of a short side (the seed's sleeve
        # is 30 x 20 mm, the filament along its axis): the end nearest either mouth, the blob's
        # centroid +- its half-length along the principal axis (a strand passing the sleeve's
        # corner comes as close to the blob but not to a mouth)
        ys, xs = np.nonzero(sc.sleeve_blob)
        xy = np.stack([xs, ys], axis=1).astype(float)
        cen = xy.mean(axis=0)
        evals, evecs = np.linalg.eigh(np.cov((xy - cen).T))
        axis = evecs[:, 1]
        proj = (xy - cen) @ axis
        mouths = [cen + proj.max() * axis, cen + proj.min() * axis]
        key = lambda q: min(float(np.hypot(*(q - m))) for m in mouths)  # noqa: E731
        source = "sleeve"
    else:
        key = lambda q: float(q[1])  # noqa: E731
        source = "highest end"
    long_enough = sub_len >= min(0.25 * prm.min_length_widths * sc.width, sub_len.max())
    groups = None  # _groups of the pieces, once asked for (a highest end)

    def from_clamp(key, source):
        """(terminal end, clamp point, chains, index of the clamp's chain, that chain in order
        from the clamp) for the clamp end chosen by ``key``."""
        nonlocal groups
        cands = [e for e in ends if long_enough[e[0] // 2]] if clamp_w is None else ends
        if source == "highest end" and clamp_w is None:
            # the highest end may be a cable's or a wire's that enters the frame from outside: its
            # group of chains (joined within max_gap_widths, as the chaining below keeps them)
            # reaches the frame's border and carries less length x contrast than another; the
            # filament is then that other group, its highest end the clamp (a held-out photo: a
            # cable's end higher than the unfound sleeve took the clamp and the whole filament
            # was left unconnected. A filament seen in two groups, its middle too faint at the
            # preview's scale, keeps its highest end: its upper group does not reach the border)
            if groups is None:
                groups = _groups(sub, sub_len * np.asarray(contrasts)[ok], sc.width, prm)
            group_of, scores_of = groups
            top = group_of[min(cands, key=lambda e: key(e[1]))[0] // 2]
            best = max(scores_of, key=lambda g: (scores_of[g], -g))
            if top != best:
                pts = np.vstack([sub[i] for i in range(len(sub)) if group_of[i] == top])
                if np.any(_near_border(pts, edge, shape)):
                    cands = [e for e in cands if group_of[e[0] // 2] == best] or cands
        if source == "sleeve":
            # any piece that starts at the sleeve's mouth (a short one too: the filament may be
            # broken up by a textured background right after it)
            at_mouth = [e for e in ends if key(e[1]) <= prm.sleeve_reach * sc.width]
            cands = at_mouth or cands
        term, clamp_pt = min(cands, key=lambda e: key(e[1]))
        chains = _chain(sub, sc.width, prm, terminal=term)
        ci = next(k for k, ch in enumerate(chains) if any(i == term // 2 for i, _ in ch))
        ch = chains[ci]
        first_i, first_rev = ch[0]
        start_end = 2 * first_i + (1 if first_rev else 0)
        return term, clamp_pt, chains, ci, (ch if start_end == term else [(i, not rev) for i, rev in ch[::-1]])

    term, clamp_pt, chains, ci, main = from_clamp(key, source)
    if source == "sleeve":
        ys_main = np.concatenate([sub[i][:, 1] for i, _ in main])
        rise = float(clamp_pt[1] - ys_main.min())  # y down: how far the chain climbs above its clamp
        if rise > max(prm.clamp_rise_fraction * float(np.ptp(ys_main)), prm.sleeve_reach * sc.width):
            # not the clamp's sleeve (see clamp_rise_fraction): the highest end, and no sleeve
            sc.sleeve_blob = None
            source = "highest end"
            term, clamp_pt, chains, ci, main = from_clamp(lambda q: float(q[1]), source)
    order = list(main)
    # other chains: kept if they come within max_gap_widths of what is kept (connected to the
    # clamp through gaps the filament could hide in), appended in order of distance from the clamp
    from scipy.spatial import cKDTree

    kept_pts = np.vstack([sub[i] for i, _ in order])
    rest = [c for k, c in enumerate(chains) if k != ci]
    changed = True
    while changed and rest:
        changed = False
        tree = cKDTree(kept_pts)
        for k, ch in enumerate(rest):
            pts = np.vstack([sub[i] for i, _ in ch])
            dmin = float(tree.query(pts[:: max(1, len(pts) // 50)])[0].min())
            if dmin <= prm.max_gap_widths * sc.width:
                # orient the chain so its start is nearer the kept chain's end
                tail = kept_pts[-1]
                a = sub[ch[0][0]][-1] if ch[0][1] else sub[ch[0][0]][0]
                b = sub[ch[-1][0]][0] if ch[-1][1] else sub[ch[-1][0]][-1]
                if np.hypot(*(b - tail)) < np.hypot(*(a - tail)):
                    ch = [(i, not rev) for i, rev in ch[::-1]]
                order.extend(ch)
                kept_pts = np.vstack([kept_pts, pts])
                del rest[k]
                changed = True
                break
    for ch in rest:
        for i, _ in ch:
            rejected.append((sub[i], widths[ok[i]], contrasts[ok[i]], _UNCONNECTED))
    kept = [sub[i][::-1] if rev else sub[i] for i, rev in order]
    meta = [(widths[ok[i]], contrasts[ok[i]]) for i, _ in order]
    return kept, meta, rejected, tuple(float(v) for v in clamp_pt), source, len(main)


def _groups(pieces, scores, d, prm: ImageParams):
    """The groups of chains (_chain's, joined straight through their gaps) that come within
    max_gap_widths ``d`` of one another, transitively: (the group of each piece (P,) int, the sum
    of ``scores`` (per piece: length x contrast) of each group {group: score})."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    chains = _chain(pieces, d, prm)
    label = np.empty(len(pieces), int)
    for k, ch in enumerate(chains):
        for i, _ in ch:
            label[i] = k
    # points every two widths along each piece, and its ends; the reach grown by that step, so
    # that no gap within max_gap_widths is missed (a wood grain's 59 stretches sampled every half
    # width took 7 s, most of it sorting their pairs)
    step = max(1, int(round(2.0 * d)))
    pts = np.vstack([p[::step] for p in pieces] + [p[-1:] for p in pieces])
    lab = np.concatenate([np.full(len(p[::step]), label[i]) for i, p in enumerate(pieces)] + [label])
    pairs = cKDTree(pts).query_pairs(prm.max_gap_widths * d + step, output_type="ndarray")
    a, b = lab[pairs[:, 0]], lab[pairs[:, 1]]
    other = a != b
    graph = coo_matrix((np.ones(int(other.sum())), (a[other], b[other])), shape=(len(chains), len(chains)))
    _, comp = connected_components(graph, directed=False)
    group = comp[label]
    total: dict = {}
    for i, sc_ in enumerate(scores):
        total[int(group[i])] = total.get(int(group[i]), 0.0) + float(sc_)
    return group, total


def _chain_scores(sc: _Scale, prm: ImageParams):
    """The chains of pieces (joined straight through their gaps) and the length x contrast each
    carries (the feature's, log units along its colour direction), in _chain's order."""
    lengths = [float(np.hypot(*np.diff(p, axis=0).T).sum()) for p in sc.pieces]
    chains = _chain(sc.pieces, sc.width, prm) if sc.pieces else []
    return chains, [sum(lengths[i] * sc.contrasts[i] for i, _ in ch) for ch in chains]


def _best_chain(sc: _Scale, prm: ImageParams):
    """(score, points (K, 2) or None) of the chain that carries the most length x contrast
    (_chain_scores; the first on a tie); (0, None) without pieces."""
    chains, scores = _chain_scores(sc, prm)
    if not chains:
        return 0.0, None
    k = int(np.argmax(scores))
    pts = np.vstack([sc.pieces[i][::-1] if rev else sc.pieces[i] for i, rev in chains[k]])
    return scores[k], pts


def _chain_score(sc: _Scale, prm: ImageParams) -> tuple[float, int]:
    """(length x contrast of the best chain (_best_chain's; 0 without pieces), the number of
    other chains carrying at least texture_rival_share of it). (The coverage-linear contrast
    was tried as a unit common to both polarities: it made a light filament's dark shadow
    win.)"""
    vals = sorted(_chain_scores(sc, prm)[1], reverse=True)
    if not vals:
        return 0.0, 0
    return vals[0], sum(1 for v in vals[1:] if v >= prm.texture_rival_share * vals[0])


def _casts_shadow(light: _Scale, dark: _Scale, prm: ImageParams) -> bool:
    """True when the light polarity's best chain has the dark polarity's pieces running beside
    it, offset in one direction: a light filament's cast shadow (a lamp from one side), which
    can outscore the filament itself (a white tube on a pale wall: the shadow is the stronger
    line). A dark filament has no light twin offset in one direction (its highlight lies on it,
    a sharpening halo within a width). The dark pieces must lie between shadow_min_widths and
    shadow_max_widths widths (the wider polarity's) from ``shadow_fraction`` of the light chain, with unit
    offsets whose mean has length >= shadow_coherence, and be at least shadow_width_ratio times as
    wide."""
    from scipy.spatial import cKDTree

    if dark.width < prm.shadow_width_ratio * light.width:
        return False  # a shadow is wider than its filament
    _, pts = _best_chain(light, prm)
    if pts is None or not dark.pieces or len(pts) < 10:
        return False
    dp = np.vstack(dark.pieces)
    # the wider of the two (at the preview a light filament beside its shadow can read 1 px)
    w = max(light.width, dark.width, 1.0)
    d, j = cKDTree(dp).query(pts)
    near = (d >= prm.shadow_min_widths * w) & (d <= prm.shadow_max_widths * w)
    if near.mean() < prm.shadow_fraction:
        return False
    off = dp[j[near]] - pts[near]
    u = off / np.hypot(off[:, 0], off[:, 1])[:, None]
    return float(np.hypot(*u.mean(axis=0))) >= prm.shadow_coherence


def _equivalent_width(sc: _Scale, kept, polarity):
    """The filament's width (working px) as the integral of its linear contrast across it over
    its peak: w = sum of d over the band around the centreline / (peak d x length), with d the
    coverage-linear contrast (1 - exp(-f) dark, exp(f) - 1 light: a pixel half covered counts
    half; a blur spreads d but keeps its integral). Only the band around each piece's interior
    counts (a piece ends at a crossing, where the filament goes on)."""
    from scipy import ndimage as ndi

    d = sc.linear
    f = sc.feature
    h, w = f.shape
    r = 0.5 * sc.width
    trim = r + 2.0
    seed = np.zeros((h, w), bool)
    interior = np.zeros((h, w), bool)
    length, peaks = 0.0, []
    for p in kept:
        step = np.hypot(*np.diff(p, axis=0).T)
        s = np.concatenate([[0.0], np.cumsum(step)])
        inn = (s > trim) & (s < s[-1] - trim)
        rc = np.clip(np.round(p[:, ::-1]).astype(int), 0, [h - 1, w - 1])
        seed[rc[:, 0], rc[:, 1]] = True
        interior[rc[inn, 0], rc[inn, 1]] = True
        if np.any(inn):
            length += float(s[inn][-1] - s[inn][0])
            peaks.append(d[rc[inn, 0], rc[inn, 1]])
    if length <= 0 or not peaks:
        return sc.width
    dist, (iy, ix) = ndi.distance_transform_edt(~seed, return_indices=True)
    band = (dist <= r + 2.0) & interior[iy, ix]
    peak = float(np.median(np.concatenate(peaks)))
    if peak <= 0:
        return sc.width
    return float(np.sum(np.clip(d[band], 0.0, None))) / (peak * length)


# ---------------------------------------------------------------------------------------------

def _parse_box(roi, shape):
    h, w = shape
    x0, y0, x1, y1 = (int(round(float(v))) for v in roi)
    if not (0 <= x0 < x1 <= w and 0 <= y0 < y1 <= h):
        raise ValueError(f"--roi {x0},{y0},{x1},{y1} is not a box inside the {w} x {h} px photo "
                         "(X0 < X1 <= width, Y0 < Y1 <= height)")
    if (x1 - x0) < 16 or (y1 - y0) < 16:
        raise ValueError(f"--roi {x0},{y0},{x1},{y1} is too small (at least 16 x 16 px)")
    return x0, y0, x1, y1


def extract_centreline(image, *, params: ImageParams | None = None, filament: str = "auto",
                       clamp=None, roi=None, whole_photo: bool = False) -> ExtractedCentreline:
    """The filament's centreline in a photo: ``image`` (H, W[, C]) uint8/uint16/float (C = 1,
    3, or 4 with opacity; :func:`drod.fit.photo.read_photo`'s output). ``filament``: "auto",
    "dark" or "light" (than its background). ``clamp`` (x, y) full-resolution px: the clamp's
    pixel (the centreline starts at the end nearest it). ``roi`` (x0, y0, x1, y1): only this box
    is searched. ``whole_photo``: the working scale's look covers the whole photo (or ``roi``),
    not the box cut around what the preview found (drod.fit.photofit.fit_photo's second look
    where the centreline found covers too little of the filament).
    Returns an :class:`ExtractedCentreline` (``success`` False with a status for a blank photo
    or one without a filament); ValueError only for bad arguments."""
    from drod.fit.photo import background_fills

    try:
        fills = background_fills(image)
    except ValueError:  # not an image: _extract says so
        fills = [None]
    first = None
    for fill in fills:
        # a transparent background: composited over its halo's colour or against what is kept,
        # in background_fills' order; the second only when the first finds no filament
        res = _extract_once(image, params, filament, clamp, roi, fill, whole=whole_photo)
        if res.success:
            return res
        first = first or res
    return first


def _extract_once(image, params, filament, clamp, roi, fill, whole=False):
    _CONTRAST_CACHE.clear()
    try:
        res = _extract(image, params=params, filament=filament, clamp=clamp, roi=roi, fill=fill, whole=whole)
        if res.status == "cluttered":
            # a textured background's lines outnumbered the filament: once more with the
            # filament's colour taken against the texture's own variation (Fisher), kept if
            # that succeeds
            _CONTRAST_CACHE.clear()
            again = _extract(image, params=params, filament=filament, clamp=clamp, roi=roi, prefer="fisher", fill=fill,
                             whole=whole)
            if again.success:
                res = dataclasses.replace(again, message=again.message + " (its colour told from the "
                                                 "background's texture, after a first look found "
                                                 "too many lines)")
        return dataclasses.replace(res, fill=fill)
    finally:
        _CONTRAST_CACHE.clear()


def _extract(image, *, params, filament, clamp, roi, prefer=None, fill=None, whole=False):
    prm = params if params is not None else ImageParams()
    if filament not in FILAMENT_CHOICES:
        raise ValueError(f"--filament must be one of {', '.join(FILAMENT_CHOICES)}, got {filament!r}")
    a = np.asarray(image)
    H, W = a.shape[:2]
    if a.ndim not in (2, 3) or min(H, W) < 8:
        raise ValueError(f"the photo is too small or not an image (shape {a.shape})")
    box = _parse_box(roi, (H, W)) if roi is not None else (0, 0, W, H)
    if clamp is not None:
        cx, cy = float(clamp[0]), float(clamp[1])
        if not (box[0] <= cx < box[2] and box[1] <= cy < box[3]):
            raise ValueError(f"--clamp {cx:g},{cy:g} lies outside the {'--roi box' if roi is not None else 'photo'} "
                             f"({box[0]}..{box[2]} x {box[1]}..{box[3]} px)")
        clamp = (cx, cy)
    bw, bh = box[2] - box[0], box[3] - box[1]
    f0 = factor_for((bh, bw), prm.preview_pixels)
    fail = lambda status, msg, **kw: ExtractedCentreline(False, status, msg, **{"shape": (H, W), **kw})  # noqa: E731

    rgb, opacity = to_float(a, factor=f0, box=box, fill=fill)
    from scipy.ndimage import gaussian_filter

    # blank: the range of the luminance smoothed over ~1 px (sensor noise averages down, a
    # filament does not), from the 0.01 to the 99.99 percentile (a small scene in a large
    # frame is a few 0.01 % of its pixels)
    lum = gaussian_filter(rgb.mean(axis=2), 1.0)
    lum = lum if opacity is None else lum[opacity > 0.5]
    if lum.size == 0:
        return fail("blank", "the photo is blank: it is transparent everywhere")
    lo, hi = np.percentile(lum, [0.01, 99.99])
    if hi - lo < prm.blank_range:
        return fail("blank", f"the photo is blank: its grey levels span only {hi - lo:.3f} of full scale "
                             f"(< {prm.blank_range:g}); no filament to fit")

    def to_work(pt, f, origin):
        return ((pt[0] - origin[0] + 0.5) / f - 0.5, (pt[1] - origin[1] + 0.5) / f - 0.5)

    def frame_of(b):
        """which sides (left, top, right, bottom) of the crop ``b`` are the photo's border"""
        return (b[0] == 0, b[1] == 0, b[2] == W, b[3] == H)

    # pass 1: the preview, each polarity asked for
    pols = ("dark", "light") if filament == "auto" else (filament,)

    def first_pass(rgb, opacity, f0, prm=prm, only=None):
        """(polarity, _Scale or a failure tuple) of the preview; ``only``: the one polarity to
        look at (a light filament already chosen over its shadow: it stays so marked)."""
        if only is not None:
            pol1, res1 = first_pass_any(rgb, opacity, f0, prm, (only,))
            if not isinstance(res1, tuple):
                res1.by_shadow = True
            return pol1, res1
        return first_pass_any(rgb, opacity, f0, prm, pols)

    def first_pass_any(rgb, opacity, f0, prm, pols):
        best, scored = None, []
        def look(pol):
            return _one_scale(rgb, opacity, prm, pol, clamp_w=None if clamp is None else to_work(clamp, f0, box[:2]),
                              rough=True, prefer=prefer, frame=frame_of(box))

        if len(pols) > 1:
            # both polarities at once on the machine's cores: the filters release the GIL, and
            # each look is independent of the other (results taken in the order of pols)
            from concurrent.futures import ThreadPoolExecutor

            # the look's libraries imported here first, not by two threads at once
            from skimage.filters import apply_hysteresis_threshold, sato, threshold_otsu  # noqa: F401
            from skimage.measure import label  # noqa: F401
            from skimage.morphology import remove_small_objects, skeletonize  # noqa: F401

            with ThreadPoolExecutor(max_workers=len(pols)) as ex:
                looks = list(ex.map(look, pols))
        else:
            looks = [look(pols[0])]
        looked.clear()
        looked.update(zip(pols, looks))
        for pol, res in zip(pols, looks):
            if isinstance(res, tuple):
                if best is None:
                    best = (pol, res)
                continue
            # the polarity whose longest chain (pieces joined straight through their gaps)
            # carries the most length x contrast: one filament, not many short parallel lines
            # (wood grain, a ruler's ticks)
            res.score, res.rivals = _chain_score(res, prm)
            scored.append((pol, res))
            if best is None or isinstance(best[1], tuple) or res.score > best[1].score:
                best = (pol, res)
        if best is not None and best[0] == "dark" and len(scored) == 2:
            light = scored[1][1]
            # the dark line may be a light filament's shadow (dev08 of the development photos:
            # a white tube on a pale blue wall, its shadow chained with a cable)
            if light.score >= prm.shadow_light_score * best[1].score and _casts_shadow(light, best[1], prm):
                light.by_shadow = True
                best = ("light", light)
        if best is not None and len(scored) == 2 and not isinstance(best[1], tuple) and not best[1].by_shadow:
            # the chosen polarity's lines are a texture's, the other's one line: that one (texture_rivals)
            other = next(s for s in scored if s[1] is not best[1])
            if (best[1].rivals >= prm.texture_rivals and other[1].rivals <= 1
                    and other[1].score >= prm.texture_other_score * best[1].score):
                best = other
        return best

    def preview_width(pol, sc, f0):
        """pass 1's kept pieces (the second pass's guide to the filament's own contrast) and
        the filament's width there (working px)."""
        kept1, _, rej1, _, _, _ = _select(sc, prm, sc.feature.shape, None if clamp is None else to_work(clamp, f0, box[:2]), f0,
                                          frame_of(box))
        # the work box also holds the pieces the preview rejected (but along the frame's edge)
        # that come within max_gap_widths of what it kept: at the preview's scale a stretch
        # of filament can look thinner or fainter than the rest (a light filament beside its
        # shadow under a side lamp, hard26: 1.8 px against 3), and a box cut off there would
        # never look at it again at the working scale
        if kept1:
            from scipy.spatial import cKDTree

            tree = cKDTree(np.vstack(kept1))
            reach = prm.max_gap_widths * sc.width
            unconnected[:] = [r[0] for r in rej1 if r[3] not in (_FRAME_EDGE, _STRAIGHT_OUT)
                              and float(tree.query(r[0])[0].min()) <= reach]
        return kept1, sc.width

    unconnected: list = []
    def split_retry(pol, sc, kept1, wd1, f0):
        """A line thinner than preview_min_width_px at the first look may be a shiny
        filament split in two by its highlight (a black tube's specular stripe is brighter
        than a dark board: hard08): looked at again with the wider split_close_px closing,
        kept when its width at least doubles (a thin filament's own width does not grow under
        a closing, and a wider first closing would merge a dark filament with its shadow:
        hard27)."""
        if not isinstance(sc, tuple) and wd1 >= prm.preview_min_width_px:
            return pol, sc, kept1, wd1
        _CONTRAST_CACHE.clear()
        # a light filament chosen over its own shadow keeps its polarity (the wider closing can
        # merge the shadow's pieces into the dark line again)
        keep = pol if (not isinstance(sc, tuple) and sc.by_shadow) else None
        pol2, sc2 = first_pass(rgb, opacity, f0, dataclasses.replace(prm, first_close_px=prm.split_close_px), only=keep)
        if isinstance(sc2, tuple):
            return pol, sc, kept1, wd1
        kept2, wd2 = preview_width(pol2, sc2, f0)
        if isinstance(sc, tuple) or wd2 >= 2.0 * wd1:
            return pol2, sc2, kept2, wd2
        return pol, sc, kept1, wd1

    looked: dict = {}  # the last first_pass_any's looks, by polarity
    pol, sc = first_pass(rgb, opacity, f0)
    kept1, wd1 = preview_width(pol, sc, f0) if not isinstance(sc, tuple) else ([], 0.0)
    pol, sc, kept1, wd1 = split_retry(pol, sc, kept1, wd1, f0)
    f_fine = factor_for((bh, bw), prm.work_pixels)
    if f_fine < f0 and (isinstance(sc, tuple) or wd1 < prm.preview_min_width_px):
        # a thin filament in a large photo may vanish at the preview's scale: look once more at
        # twice the scale (4x the pixels: a 2 px line becomes 4 px), at most the work budget
        f0 = max(f_fine, (f0 + 1) // 2)
        _CONTRAST_CACHE.clear()
        rgb, opacity = to_float(a, factor=f0, box=box, fill=fill)
        keep = pol if (not isinstance(sc, tuple) and sc.by_shadow) else None  # as in split_retry
        pol, sc = first_pass(rgb, opacity, f0, only=keep)
        kept1, wd1 = preview_width(pol, sc, f0) if not isinstance(sc, tuple) else ([], 0.0)
        other_pol = "light" if pol == "dark" else "dark"
        other = looked.get(other_pol)
        if (filament == "auto" and not isinstance(sc, tuple) and wd1 * f0 < prm.min_width_px
                and other is not None and not isinstance(other, tuple)):
            # at twice the scale the chosen lines are still thinner than any filament the fit
            # accepts (min_width_px at full resolution: every piece would be rejected): a black
            # tube's highlight on a dark board outscored its body (a held-out photo: 1 px at
            # every scale, 'no light line'); the other polarity's look, if its line is wide enough
            saved = list(unconnected)
            kept_o, wd_o = preview_width(other_pol, other, f0)
            if kept_o and wd_o * f0 >= prm.min_width_px:
                pol, sc, kept1, wd1 = other_pol, other, kept_o, wd_o
            else:
                unconnected[:] = saved
        pol, sc, kept1, wd1 = split_retry(pol, sc, kept1, wd1, f0)
    if isinstance(sc, tuple):
        return fail(sc[0], sc[1] + (" (try --filament dark or light, or --roi)" if filament == "auto" else ""))
    # pass 2: the scale where the filament is target_width_px wide, over the box around what
    # pass 1 kept (plus the sleeve and a margin), at most work_pixels
    width_full = max(wd1, 1.0) * f0
    f = max(1, int(round(width_full / prm.target_width_px)))
    origin = box[:2]
    work_box = box
    if kept1:
        allp = np.vstack(kept1 + unconnected)
        if sc.sleeve_blob is not None:
            ys, xs = np.nonzero(sc.sleeve_blob)
            allp = np.vstack([allp, np.stack([xs, ys], axis=1)])
        margin = (prm.background_widths + 4.0) * max(sc.width, wd1)
        x0 = max(int((allp[:, 0].min() - margin + 0.5) * f0 - 0.5) + box[0], box[0])
        y0 = max(int((allp[:, 1].min() - margin + 0.5) * f0 - 0.5) + box[1], box[1])
        x1 = min(int((allp[:, 0].max() + margin + 0.5) * f0 + 0.5) + box[0], box[2])
        y1 = min(int((allp[:, 1].max() + margin + 0.5) * f0 + 0.5) + box[1], box[3])
        work_box = (x0, y0, x1, y1) if not whole else box
    f = max(f, factor_for((work_box[3] - work_box[1], work_box[2] - work_box[0]), prm.work_pixels))
    def sleeve_at(f2, origin2, shape2):
        """pass 1's sleeve blob sampled at the pixels of a pass at factor f2 from origin2."""
        if sc1.sleeve_blob is None:
            return None
        hh, ww = sc1.sleeve_blob.shape
        iy = np.floor((origin2[1] + (np.arange(shape2[0]) + 0.5) * f2 - 0.5 - box[1] + 0.5) / f0).astype(int)
        ix = np.floor((origin2[0] + (np.arange(shape2[1]) + 0.5) * f2 - 0.5 - box[0] + 0.5) / f0).astype(int)
        blob = sc1.sleeve_blob[np.clip(iy, 0, hh - 1)[:, None], np.clip(ix, 0, ww - 1)[None, :]]
        blob &= ((iy >= 0) & (iy < hh))[:, None] & ((ix >= 0) & (ix < ww))[None, :]
        return blob if np.any(blob) else None

    def guide_at(f2, origin2):
        """pass 1's kept centreline in the working px of a pass at factor f2 from origin2."""
        if not kept1:
            return None
        p = np.vstack(kept1)
        full_ = np.stack([box[0] + (p[:, 0] + 0.5) * f0 - 0.5, box[1] + (p[:, 1] + 0.5) * f0 - 0.5], axis=1)
        return np.stack([(full_[:, 0] - origin2[0] + 0.5) / f2 - 0.5, (full_[:, 1] - origin2[1] + 0.5) / f2 - 0.5],
                        axis=1)

    sc1 = sc
    crop = box  # the crop the working look ran on
    if f != f0 or work_box != box:
        rgb2, op2 = to_float(a, factor=f, box=work_box, fill=fill)
        origin = work_box[:2]
        res = _one_scale(rgb2, op2, prm, pol, width_hint=width_full / f, u=sc.u, colour=sc.colour,
                         clamp_w=None if clamp is None else to_work(clamp, f, origin),
                         sleeve=sleeve_at(f, origin, rgb2.shape[:2]), guide=guide_at(f, origin),
                         frame=frame_of(work_box))
        if isinstance(res, tuple) and res[0] == "cluttered":
            return fail(*res)
        if not isinstance(res, tuple) and res.pieces:
            sc, rgb, crop = res, rgb2, work_box
        else:
            f, origin = f0, box[:2]
            sc = _one_scale(rgb, opacity, prm, pol, width_hint=max(wd1, 1.0), u=sc.u, colour=sc.colour,
                            clamp_w=None if clamp is None else to_work(clamp, f, origin), sleeve=sc1.sleeve_blob,
                            guide=guide_at(f, origin))
    else:
        res = _one_scale(rgb, opacity, prm, pol, width_hint=max(wd1, 1.0), u=sc.u, colour=sc.colour,
                         clamp_w=None if clamp is None else to_work(clamp, f, origin), sleeve=sc1.sleeve_blob,
                         guide=guide_at(f, origin))
        if isinstance(res, tuple) and res[0] == "cluttered":
            return fail(*res)
        if not isinstance(res, tuple):
            sc = res
    if isinstance(sc, tuple):
        return fail(sc[0], sc[1])
    shape_w = rgb.shape[:2]
    kept, meta, rej, clamp_pt, source, chained = _select(sc, prm, shape_w, None if clamp is None else to_work(clamp, f, origin), f,
                                                         frame_of(crop))

    def full(p):
        p = np.asarray(p, float)
        return np.stack([origin[0] + (p[..., 0] + 0.5) * f - 0.5, origin[1] + (p[..., 1] + 0.5) * f - 0.5], axis=-1)

    kept_p = [Piece(full(p), wd * f, cc) for p, (wd, cc) in zip(kept, meta)]
    rej_p = [Piece(full(p), wd * f, cc, reason) for p, wd, cc, reason in rej]
    sleeve_px = None
    if sc.sleeve_blob is not None:
        ys, xs = np.nonzero(sc.sleeve_blob)
        lo_ = full(np.array([xs.min() - 0.5, ys.min() - 0.5]))
        hi_ = full(np.array([xs.max() + 0.5, ys.max() + 0.5]))
        sleeve_px = [int(math.floor(lo_[0])), int(math.floor(lo_[1])), int(math.ceil(hi_[0])), int(math.ceil(hi_[1]))]
    diameter = _equivalent_width(sc, kept, pol) * f if kept else sc.width * f
    common = dict(diameter_px=diameter, sleeve_px=sleeve_px, kept=kept_p, chained=chained, rejected=rej_p, polarity=pol,
                  factor=int(f), origin=(int(origin[0]), int(origin[1])), mask=sc.mask, skeleton=sc.skeleton,
                  shape=(H, W))
    if clamp_pt is not None:
        common["clamp_px"] = tuple(float(v) for v in full(np.array(clamp_pt)))
        common["clamp_source"] = source
    total = sum(float(np.hypot(*np.diff(p.points, axis=0).T).sum()) for p in kept_p)
    if not kept_p:
        return fail("no_filament", f"no filament found: no {pol} line of one width and contrast", **common)
    if total < prm.min_length_widths * diameter:
        return fail("too_short", f"too little filament found: {total:.0f} px of {pol} line "
                                 f"({total / diameter:.0f} filament widths; at least "
                                 f"{prm.min_length_widths:g} needed)", **common)
    if len(kept_p) > prm.max_stretches:
        return fail("cluttered", f"{len(kept_p)} stretches of {pol} line found (more than {prm.max_stretches}): "
                                 "the background is too busy to tell the filament; try --filament "
                                 f"{'light' if pol == 'dark' else 'dark'}, --roi or --clamp", **common)
    cl = Centreline.from_stretches([p.points for p in kept_p], diameter)
    return ExtractedCentreline(True, "ok", f"{len(cl.points)} centreline points in {len(kept_p)} stretches, "
                               f"{pol} filament {diameter:.2f} px wide", centreline=cl, **common)
