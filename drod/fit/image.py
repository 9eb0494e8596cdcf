"""Photo -> centreline: a dark filament against a plain light wall, the clamp sleeve in view.

Steps (scikit-image and scipy.ndimage throughout):

1. grey levels; a photo without contrast is refused as blank;
2. a first Otsu threshold and the distance transform along its skeleton give the filament's
   half-width r0;
3. the wall is flattened: its brightness is the grey closing of the image over a square of
   ``closing_diameters`` filament diameters (a dark object narrower than that - the filament,
   its crossings - is closed away; the wall's illumination gradient and blotches, and anything as
   wide as the sleeve, stay), and darkness = 1 - grey / wall. The sleeve (20 mm across, ~11
   diameters) therefore drops out of the darkness image: it is never taken for filament. It is
   located separately as the largest dark blob thicker than ``sleeve_diameters``;
4. darkness is thresholded (Otsu), specks are removed, the mask is skeletonised;
5. crossings: the skeleton is cut around every junction (crossing number >= 3) and wherever the
   mask is thicker than ``thick_factor`` x a filament (a crossing's core, strands touching); the
   rule is that a crossing's neighbourhood carries no trustworthy centreline, as in the seed
   report, which dropped the overlaps;
6. each remaining piece is reduced to its longest path (spurs drop), refined to sub-pixel
   accuracy by the darkness-weighted centroid across the filament, and the pieces are chained
   into one order along the filament by the straight-through rule at each gap (a strand passes a
   crossing without turning): ends are joined greedily by gap length, each only when both ends
   point at each other.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drod.fit.fit import Centreline

__all__ = ["ImageParams", "ExtractedCentreline", "read_photo", "extract_centreline"]


@dataclasses.dataclass(frozen=True)
class ImageParams:
    """Controls of :func:`extract_centreline`; lengths in filament diameters d unless noted."""

    # blank: the 0.1-99.9 % grey-level range below this (grey in [0, 1]); a photo of a dark
    # filament on a wall spans > 0.3, sensor noise alone ~0.05
    blank_range: float = 0.08
    # darkness below this everywhere: no dark object at all (the filament is ~0.7 dark)
    min_darkness: float = 0.15
    # wall estimate: grey closing over a square this many d wide (> a crossing's ~2 d, < the
    # sleeve's ~11 d)
    closing_diameters: float = 4.0
    # specks: mask components smaller than this many d^2 are removed
    min_blob_d2: float = 6.0
    # skeleton cut where the mask's half-width exceeds thick_factor x the filament's (a
    # perpendicular crossing's core reaches sqrt(2) = 1.41; straight filament 1.0 +- 0.1)
    thick_factor: float = 1.3
    # ... and within this many d of a junction or a thick point
    clear_diameters: float = 1.5
    # pieces of centreline shorter than this many d are dropped (spurs, crossing debris)
    min_piece_diameters: float = 3.0
    # no filament: less than this many d of centreline in all
    min_length_diameters: float = 30.0
    # chaining: gaps up to max_gap_diameters (where two turns lie side by side the mask merges
    # them over long stretches: 110 px = 16 d in the seed's case); both ends must point across the gap to within
    # acos(min_alignment) (60 degrees); the end direction is read over end_diameters
    max_gap_diameters: float = 40.0
    min_alignment: float = 0.5
    end_diameters: float = 2.0
    # sleeve: the largest dark blob thicker than sleeve_diameters (20 mm / 1.75 mm ~ 11)
    sleeve_diameters: float = 4.0


@dataclasses.dataclass(frozen=True, eq=False)
class ExtractedCentreline:
    """The centreline (drod.fit.Centreline, image pixels), the filament's width ``diameter_px``,
    the sleeve's bounding box ``sleeve_px`` [x0, y0, x1, y1] (None if none was found), and the
    masks (H, W) bool: ``mask`` (filament) and ``skeleton`` (cut skeleton)."""

    centreline: Centreline
    diameter_px: float
    sleeve_px: list | None
    mask: np.ndarray
    skeleton: np.ndarray


def read_photo(path) -> np.ndarray:
    """The photo as an (H, W, 3) uint8 array; ValueError if it cannot be read."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except (UnidentifiedImageError, OSError) as exc:
        raise ValueError(f"cannot read the photo {path}: {exc}") from None


def _grey(image) -> np.ndarray:
    from skimage.color import rgb2gray

    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[..., :3]
    if img.ndim == 3:
        g = rgb2gray(img)
    elif img.ndim == 2:
        g = img.astype(float)
        g = g / 255.0 if g.max() > 1.0 else g
    else:
        raise ValueError(f"the photo must be an (H, W) or (H, W, 3) image, got shape {img.shape}")
    return np.asarray(g, float)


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


def _refine(points_rc, darkness, radius):
    """Darkness-weighted centroid in a (2R+1)^2 window around each (row, col) point."""
    R = int(math.ceil(radius))
    off = np.arange(-R, R + 1)
    dy, dx = np.meshgrid(off, off, indexing="ij")
    disk = (dy**2 + dx**2) <= radius**2
    dy, dx = dy[disk], dx[disk]
    h, w = darkness.shape
    rr = np.clip(points_rc[:, 0:1] + dy[None, :], 0, h - 1)
    cc = np.clip(points_rc[:, 1:2] + dx[None, :], 0, w - 1)
    wgt = darkness[rr, cc]
    tot = np.maximum(wgt.sum(axis=1), 1e-12)
    return np.stack([(wgt * rr).sum(axis=1) / tot, (wgt * cc).sum(axis=1) / tot], axis=1)


def _chain(pieces, d, prm: ImageParams):
    """Order the pieces (list of (K_i, 2) xy arrays) along the filament: greedy straight-through
    joins at the gaps. Returns a list of pieces, each possibly reversed, in chain order."""
    m = len(pieces)
    if m <= 1:
        return pieces
    nend = max(2, int(round(prm.end_diameters * d)))
    ends = []  # (piece, which: 0 start / 1 end, position, outward unit direction)
    for i, p in enumerate(pieces):
        k = min(nend, len(p) - 1)
        for which, (a, b) in enumerate(((p[0], p[k]), (p[-1], p[-1 - k]))):
            v = a - b
            nv = np.hypot(*v)
            ends.append((i, which, a, v / nv if nv > 0 else v))
    cand = []
    for x in range(len(ends)):
        for y in range(x + 1, len(ends)):
            i, _, pa, ua = ends[x]
            j, _, pb, ub = ends[y]
            if i == j:
                continue
            g = pb - pa
            gl = float(np.hypot(*g))
            if gl > prm.max_gap_diameters * d:
                continue
            if gl > 0:
                gu = g / gl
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

    used = set()
    link = {}
    for gl, x, y in cand:
        if x in used or y in used:
            continue
        i, j = ends[x][0], ends[y][0]
        if root(i) == root(j):
            continue
        parent[root(i)] = root(j)
        used.update((x, y))
        link[x] = y
        link[y] = x
    # walk chains from free ends (end index e = 2 * piece + which)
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
            p = pieces[i]
            chain.append(p if which == 0 else p[::-1])
            other = 2 * i + (1 - which)
            if other not in link:
                break
            e = link[other]
        chains.append(chain)
    chains.sort(key=lambda c: -sum(len(p) for p in c))
    return [p for c in chains for p in c]


def _order(pieces, d, prm: ImageParams, *, cut_zone, sleeve):
    """Order the pieces so that the filament's true ends come first and last: an end that is not
    at a cut (crossing) is a true end; the one nearest the sleeve (else the highest: the filament
    hangs from its clamp) goes first, the other (the tip) last; the pieces between follow the
    straight-through chain (:func:`_chain`). The fit tries both ends as the clamp regardless."""
    from scipy import ndimage as ndi

    chained = _chain(pieces, d, prm)
    if len(chained) == 1:
        p = chained[0]
        if sleeve is not None:
            ds = ndi.distance_transform_edt(~sleeve)
            at = lambda q: ds[int(round(min(max(q[1], 0), ds.shape[0] - 1))), int(round(min(max(q[0], 0), ds.shape[1] - 1)))]  # noqa: E731
            return [p] if at(p[0]) <= at(p[-1]) else [p[::-1]]
        return [p] if p[0][1] <= p[-1][1] else [p[::-1]]
    dcut = ndi.distance_transform_edt(~cut_zone) if cut_zone is not None else None
    dsl = ndi.distance_transform_edt(~sleeve) if sleeve is not None else None

    def value(field, q):
        if field is None:
            return math.inf
        r = int(round(min(max(q[1], 0), field.shape[0] - 1)))
        c = int(round(min(max(q[0], 0), field.shape[1] - 1)))
        return float(field[r, c])

    ends = []  # (score for "clamp", piece index, which end) over the true ends
    for i, p in enumerate(chained):
        for which, q in ((0, p[0]), (1, p[-1])):
            if value(dcut, q) > 3.0:  # not at a cut: a true end of the filament
                score = value(dsl, q) if dsl is not None else q[1]
                ends.append((score, i, which))
    if not ends:
        return chained
    ends.sort()
    _, i0, w0 = ends[0]
    first = chained[i0] if w0 == 0 else chained[i0][::-1]
    rest = [p for k, p in enumerate(chained) if k != i0]
    last = None
    for _, i1, w1 in ends[1:]:
        if i1 != i0:
            last = chained[i1] if w1 == 1 else chained[i1][::-1]
            rest = [p for k, p in enumerate(chained) if k not in (i0, i1)]
            break
    return [first, *rest] + ([last] if last is not None else [])


def extract_centreline(image, *, params: ImageParams | None = None) -> ExtractedCentreline:
    """The filament's centreline in a photo ((H, W, 3) or (H, W) array). ValueError for a blank
    image or one without a filament."""
    from scipy import ndimage as ndi
    from skimage.filters import threshold_otsu
    from skimage.measure import label
    from skimage.morphology import disk, remove_small_objects, skeletonize

    prm = params if params is not None else ImageParams()
    g = _grey(image)
    if g.size == 0 or min(g.shape) < 8:
        raise ValueError(f"the photo is too small ({g.shape[1]} x {g.shape[0]} px)")
    lo, hi = np.percentile(g, [0.1, 99.9])
    if hi - lo < prm.blank_range:
        raise ValueError(f"the photo is blank: its grey levels span only {hi - lo:.3f} "
                         f"(< {prm.blank_range:g}); no filament to fit")
    # first guess of the filament's half-width from a plain threshold
    t0 = threshold_otsu(g)
    dark0 = g < t0
    sk0 = skeletonize(dark0)
    dt0 = ndi.distance_transform_edt(dark0)
    if not np.any(sk0):
        raise ValueError("no filament found in the photo (nothing dark against the wall)")
    r0 = max(float(np.median(dt0[sk0])), 1.0)
    # a photo whose darkest object is no thin line (a sleeve alone) gives a huge r0: cap the
    # width at 1/20 of the photo (a filament is far thinner) to keep the filters small
    d0 = min(2.0 * r0, max(min(g.shape) / 20.0, 2.0))
    size = int(2 * math.ceil(prm.closing_diameters * d0 / 2) + 1)
    wall = ndi.grey_closing(g, size=(size, size))
    wall = ndi.uniform_filter(wall, size=size)
    wall = np.maximum(wall, g)
    darkness = np.clip(1.0 - g / np.maximum(wall, 1e-6), 0.0, 1.0)
    if np.percentile(darkness, 99.95) < prm.min_darkness:
        raise ValueError("no filament found in the photo (no thin dark line against the wall; "
                         f"darkest 0.05 % only {np.percentile(darkness, 99.95):.2f} below the wall)")
    t1 = threshold_otsu(darkness)
    mask = darkness > max(t1, prm.min_darkness)
    mask = remove_small_objects(mask, max_size=int(prm.min_blob_d2 * d0 * d0))

    # sleeve: the largest dark blob thicker than sleeve_diameters (in the plain threshold mask)
    sleeve_px, sleeve_blob = None, None
    rad = max(1, int(round(prm.sleeve_diameters * d0 / 2)))
    thick = ndi.binary_opening(dark0, structure=disk(rad))
    if np.any(thick):
        lab = label(thick)
        sizes = np.bincount(lab.ravel())
        sizes[0] = 0
        blob = sleeve_blob = lab == int(np.argmax(sizes))
        ys, xs = np.nonzero(blob)
        sleeve_px = [int(xs.min()), int(ys.min()), int(xs.max()), int(ys.max())]
        # nothing within a diameter of the sleeve is filament (its edge's darkness ramp)
        mask &= ~ndi.binary_dilation(blob, iterations=int(math.ceil(d0)))

    skel = skeletonize(mask)
    if not np.any(skel):
        raise ValueError("no filament found in the photo (no thin dark line against the wall)")
    dt = ndi.distance_transform_edt(mask)
    r = max(float(np.median(dt[skel])), 1.0)
    # width = area / skeleton length over the pieces of plain filament (no crossings or merges:
    # half-width within 15 % of the median), the skeleton's length counting diagonal steps sqrt 2
    plain = skel & (dt <= 1.15 * r) & (dt >= 0.85 * r)
    lab_p = label(plain, connectivity=2)
    near = ndi.distance_transform_edt(lab_p == 0, return_distances=False, return_indices=True)
    owner = lab_p[near[0], near[1]]
    area = float(np.sum(mask & (owner > 0) & (ndi.distance_transform_edt(~plain) <= 1.5 * r)))
    diag = plain[1:, 1:] & plain[:-1, :-1]
    length = float(plain.sum()) + (math.sqrt(2) - 1) * float(diag.sum() + (plain[1:, :-1] & plain[:-1, 1:]).sum())
    diameter = area / length if length > 0 else 2.0 * r
    d = diameter
    cut = (skel & (_crossing_number(skel) >= 3)) | (skel & (dt > prm.thick_factor * r))
    clear = None
    if np.any(cut):
        clear = ndi.distance_transform_edt(~cut) <= prm.clear_diameters * d
        skel = skel & ~clear
    lab = label(skel, connectivity=2)
    pieces = []
    for reg in range(1, int(lab.max()) + 1):
        rc = np.argwhere(lab == reg)
        if len(rc) < prm.min_piece_diameters * d:
            continue
        path = rc[_longest_path(rc.astype(float))]
        steps = np.hypot(*np.diff(path, axis=0).T).sum() if len(path) > 1 else 0.0
        if steps < prm.min_piece_diameters * d:
            continue
        sub = _refine(path, darkness * mask, r + 1.0)
        pieces.append(np.stack([sub[:, 1], sub[:, 0]], axis=1))  # (x, y)
    total = sum(np.hypot(*np.diff(p, axis=0).T).sum() for p in pieces)
    if total < prm.min_length_diameters * d:
        raise ValueError(f"no filament found in the photo: only {total:.0f} px of thin dark line "
                         f"({total / d:.0f} filament widths; at least {prm.min_length_diameters:g} needed)")
    ordered = _order(pieces, d, prm, cut_zone=clear if np.any(cut) else None, sleeve=sleeve_blob)
    pts = np.vstack(ordered)
    seg = np.concatenate([np.full(len(p), i) for i, p in enumerate(ordered)])
    return ExtractedCentreline(centreline=Centreline(pts, seg, diameter), diameter_px=diameter,
                               sleeve_px=sleeve_px, mask=mask, skeleton=skel)
