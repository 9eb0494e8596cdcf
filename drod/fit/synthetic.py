"""Synthetic photos and digitised centrelines rendered from the reference model (for tests and
benchmarks of :mod:`drod.fit`; ``tools/synth_photo.py`` is the command line over it).

A :class:`SyntheticFilament` fixes the truth: windings n, load alpha, the stable piece, the
physical length and diameter, the pixel scale, the camera tilt and whether the photo shows the
filament from behind (mirrored). :func:`place` maps the reference solution into image pixels
(x right, y down); :func:`digitised_points` samples it like a hand- or edge-digitised centreline
(noise, gaps at the crossings, optionally hidden stretches); :func:`render_photo` draws it as a
phone photo: a shaded filament of the given diameter over an uneven light wall, the clamp sleeve
at the clamp, crossings drawn as one strand passing over another, sensor noise and JPEG
compression.

Frames: the model lives in units of L with y up, clamp at the origin, clamp tangent +x. The image
frame is pixels, y down. With k = length_mm * px_per_mm pixels per L, the tilt phi and the mirror
sigma = -1 (seen from behind) or +1, a model point m maps to

    P_up = C_up + k R(phi) diag(sigma, 1) m,    image (X, Y) = (P_up_x, -P_up_y)           (P)

which is the placement :mod:`drod.fit.fit` fits (phi counter-clockwise as seen in the photo).
"""

from __future__ import annotations

import dataclasses
import io
import math

import numpy as np

from drod.quantities import check_int, check_real

__all__ = ["SyntheticFilament", "PhotoStyle", "model_solution", "place", "digitised_points",
           "render_photo", "truth"]


@dataclasses.dataclass(frozen=True)
class SyntheticFilament:
    """The truth of a synthetic experiment. Lengths in mm, angles in degrees."""

    n: float
    alpha: float
    # stable piece the state lies on (0 = connected to the rest shape; see StablePiece.index)
    piece: int = 0
    # a 3D-printing filament (seed report: d = 1.75 mm); L = 600 mm gives a ~500 px wide n = 2
    # coil at 4 px/mm, the reference scale
    length_mm: float = 600.0
    diameter_mm: float = 1.75
    px_per_mm: float = 4.0
    # camera tilt (the seed rotated its data by 3 degrees by hand)
    tilt_deg: float = 3.0
    mirrored: bool = False
    # clamp sleeve of the seed report: 30 mm along the filament, 20 mm across
    sleeve_mm: tuple[float, float] = (30.0, 20.0)
    # blank wall around the scene
    margin_mm: float = 20.0

    def __post_init__(self):
        for name in ("n", "alpha", "length_mm", "diameter_mm", "px_per_mm", "margin_mm"):
            check_real(name, getattr(self, name), low=0.0)
        check_int("piece", self.piece, low=0)

    @property
    def px_per_length(self) -> float:
        """k of (P): pixels per filament length L."""
        return self.length_mm * self.px_per_mm

    @property
    def diameter_px(self) -> float:
        return self.diameter_mm * self.px_per_mm


@dataclasses.dataclass(frozen=True)
class PhotoStyle:
    """How a synthetic photo looks. Grey levels in 0..255."""

    # wall: mean grey, a large-scale illumination gradient (fraction across the image) and
    # blotches (fraction, correlation length in mm): an "uneven wall"
    wall_grey: float = 222.0
    wall_gradient: float = 0.12
    wall_blotches: float = 0.04
    blotch_mm: float = 15.0
    # filament colour (RGB, a dark blue PLA) and its cylinder shading (edge darkening fraction)
    filament_rgb: tuple[float, float, float] = (35.0, 45.0, 95.0)
    shading: float = 0.35
    # sleeve colour (RGB, grey printed PLA): dark enough to pass a plain threshold, so the
    # front end must tell it from filament by its thickness
    sleeve_rgb: tuple[float, float, float] = (70.0, 70.0, 75.0)
    # sensor noise (std of grey levels per channel) and JPEG quality (None = lossless PNG)
    noise: float = 4.0
    jpeg_quality: int | None = 85


def model_solution(spec: SyntheticFilament, *, branch=None):
    """The reference equilibrium of the truth (drod.reference Solution); ValueError if the piece
    does not hold alpha."""
    from drod.reference import compute_branch, default_alpha_max

    if branch is None:
        branch = compute_branch(spec.n, alpha_max=max(1.25 * spec.alpha, 1.1 * default_alpha_max(spec.n)))
    pieces = branch.stable_pieces
    if spec.piece >= len(pieces):
        raise ValueError(f"n = {spec.n:g} has {len(pieces)} stable pieces, not piece {spec.piece}")
    piece = pieces[spec.piece]
    if not piece.alpha_min <= spec.alpha <= piece.alpha_max:
        raise ValueError(f"piece {spec.piece} of n = {spec.n:g} spans alpha in "
                         f"[{piece.alpha_min:g}, {piece.alpha_max:g}], not {spec.alpha:g}")
    sol = piece.solution_at(branch, spec.alpha)
    if sol is None:
        raise ValueError(f"no stable equilibrium on piece {spec.piece} at alpha = {spec.alpha:g}")
    return sol


def _to_up(spec, m):
    """(P) without C_up: model points (..., 2) in L -> y-up pixel offsets from the clamp."""
    phi = math.radians(spec.tilt_deg)
    sig = -1.0 if spec.mirrored else 1.0
    c, s = math.cos(phi), math.sin(phi)
    mx, my = sig * m[..., 0], m[..., 1]
    k = spec.px_per_length
    return np.stack([k * (c * mx - s * my), k * (s * mx + c * my)], axis=-1)


def _sleeve_corners(spec):
    a, b = spec.sleeve_mm
    L = spec.length_mm
    return np.array([[-a / L, -b / 2 / L], [0.0, -b / 2 / L], [0.0, b / 2 / L], [-a / L, b / 2 / L]])


@dataclasses.dataclass(frozen=True, eq=False)
class Placed:
    """The truth placed in the image: dense centreline ``points`` (S, 2) px (x right, y down) at
    arclengths ``s`` (S,) in units of L, the ``clamp`` (2,) px, the sleeve polygon (4, 2) px and
    the image ``shape`` (H, W)."""

    s: np.ndarray
    points: np.ndarray
    clamp: np.ndarray
    sleeve: np.ndarray
    shape: tuple[int, int]


def place(spec: SyntheticFilament, sol, *, spacing_px: float = 0.25) -> Placed:
    """Map the solution into the image by (P), with the clamp placed so that the filament and the
    sleeve fit with ``margin_mm`` to spare. ``spacing_px``: arclength step of the samples."""
    count = int(math.ceil(spec.px_per_length / spacing_px)) + 1
    s = np.linspace(0.0, 1.0, count)
    m = np.stack([sol.x(s), sol.y(s)], axis=-1)
    up = _to_up(spec, m)
    sl = _to_up(spec, _sleeve_corners(spec))
    allp = np.vstack([up, sl])
    margin = spec.margin_mm * spec.px_per_mm
    x0, y1 = allp[:, 0].min() - margin, allp[:, 1].max() + margin
    w = int(math.ceil(allp[:, 0].max() + margin - x0))
    h = int(math.ceil(y1 - (allp[:, 1].min() - margin)))

    def img(p):
        return np.stack([p[:, 0] - x0, y1 - p[:, 1]], axis=-1)

    return Placed(s=s, points=img(up), clamp=img(np.zeros((1, 2)))[0], sleeve=img(sl), shape=(h, w))


def truth(spec: SyntheticFilament, placed: Placed) -> dict:
    """The numbers a fit should recover (same keys as fit.json where they exist)."""
    return {"n": spec.n, "alpha": spec.alpha, "stable_piece": spec.piece,
            "rotation_deg": spec.tilt_deg, "mirrored": spec.mirrored,
            "clamp_px": [float(placed.clamp[0]), float(placed.clamp[1])],
            "scale_mm_per_px": 1.0 / spec.px_per_mm, "length_mm": spec.length_mm,
            "diameter_mm": spec.diameter_mm}


def _overlap_mask(placed: Placed, radius_px: float, neighbour_px: float) -> np.ndarray:
    """(S,) True where the centreline passes within ``radius_px`` of a part of itself more than
    ``neighbour_px`` away along the arclength (a crossing or a touching pass)."""
    from scipy.spatial import cKDTree

    p = placed.points
    ds_px = (placed.s[1] - placed.s[0]) * np.hypot(*(p[1] - p[0])) / max(placed.s[1] - placed.s[0], 1e-300)
    tree = cKDTree(p)
    pairs = tree.query_pairs(radius_px, output_type="ndarray")
    far = np.abs(pairs[:, 0] - pairs[:, 1]) * ds_px > neighbour_px
    mask = np.zeros(len(p), bool)
    mask[pairs[far, 0]] = True
    mask[pairs[far, 1]] = True
    return mask


def digitised_points(spec: SyntheticFilament, sol, *, spacing_px: float = 2.0, noise_px: float = 0.3,
                     hide_fraction: float = 0.0, hide_stretches: int = 4, seed: int = 0,
                     crossing_gap: bool = True) -> tuple[np.ndarray, Placed]:
    """A digitised centreline: points (N, 2) px (x right, y down) along the filament from the
    clamp to the tip, ``spacing_px`` apart, with Gaussian ``noise_px`` in each coordinate. Where
    the filament crosses or touches itself (strands closer than one diameter) the points are
    dropped, as in the seed report; ``hide_fraction`` of the length is further hidden in
    ``hide_stretches`` random stretches (never the first 5 %). Returns (points, placed)."""
    rng = np.random.default_rng(seed)
    placed = place(spec, sol)
    step = max(1, int(round(spacing_px / 0.25)))
    keep = np.zeros(len(placed.s), bool)
    keep[::step] = True
    if crossing_gap:
        keep &= ~_overlap_mask(placed, 1.2 * spec.diameter_px, 3.0 * spec.diameter_px)
    if hide_fraction > 0:
        s = placed.s
        total = hide_fraction
        for k in range(hide_stretches):
            length = total / hide_stretches
            start = rng.uniform(0.05, 1.0 - length)
            keep &= ~((s >= start) & (s <= start + length))
    pts = placed.points[keep] + rng.normal(0.0, noise_px, size=(int(keep.sum()), 2))
    return pts, placed


def _smooth_field(rng, shape, corr_px):
    from scipy.ndimage import gaussian_filter

    f = gaussian_filter(rng.normal(size=shape), max(corr_px, 1.0), mode="wrap")
    return f / max(f.std(), 1e-12)


def render_photo(spec: SyntheticFilament, sol, *, style: PhotoStyle | None = None,
                 seed: int = 0) -> tuple[np.ndarray, Placed]:
    """A synthetic photo (H, W, 3) uint8 of the filament in state ``sol`` (decoded from JPEG when
    ``style.jpeg_quality`` is set, so it carries the compression artefacts). Returns (image,
    placed)."""
    from PIL import Image
    from scipy.spatial import cKDTree
    from skimage.draw import polygon

    st = style if style is not None else PhotoStyle()
    rng = np.random.default_rng(seed)
    placed = place(spec, sol)
    h, w = placed.shape
    yy, xx = np.mgrid[0:h, 0:w].astype(float)
    # uneven wall: a linear illumination gradient plus smooth blotches
    gx, gy = rng.normal(size=2)
    grad = (gx * (xx / w - 0.5) + gy * (yy / h - 0.5)) / max(math.hypot(gx, gy), 1e-12)
    blot = _smooth_field(rng, (h, w), st.blotch_mm * spec.px_per_mm)
    wall = st.wall_grey * (1.0 + st.wall_gradient * grad + st.wall_blotches * blot)
    img = np.repeat(wall[..., None], 3, axis=2) * np.array([1.0, 0.99, 0.96])

    # sleeve (drawn first: the filament leaves it at the clamp)
    rr, cc = polygon(placed.sleeve[:, 1], placed.sleeve[:, 0], shape=(h, w))
    img[rr, cc] = np.array(st.sleeve_rgb) * (1.0 + 0.05 * rng.normal(size=(rr.size, 1)))

    # filament: for each pixel near the centreline, the strand on top is the one of largest s
    # (later arclength passes over earlier: one strand over the other at every crossing), and
    # its coverage and cylinder shading follow from the distance to that strand's axis
    r = 0.5 * spec.diameter_px
    p = placed.points
    ds_px = spec.px_per_length * (placed.s[1] - placed.s[0])
    tree = cKDTree(p)
    lo = np.floor(p.min(axis=0) - r - 2).astype(int)
    hi = np.ceil(p.max(axis=0) + r + 2).astype(int)
    lo = np.maximum(lo, 0)
    hi = np.minimum(hi, [w - 1, h - 1])
    px = np.stack(np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1)), axis=-1).reshape(-1, 2)
    d0, _ = tree.query(px, distance_upper_bound=r + 1.0)
    px = px[np.isfinite(d0)]
    kmax = int(math.ceil(4 * (r + 1.0) / ds_px)) + 8  # samples of up to ~2 strands within r + 1
    dist, idx = tree.query(px, k=kmax, distance_upper_bound=r + 1.0)
    valid = np.isfinite(dist)
    idx = np.where(valid, idx, 0)
    top = np.max(np.where(valid, idx, -1), axis=1)
    same = valid & (np.abs(idx - top[:, None]) * ds_px < 3.0 * r)
    dtop = np.min(np.where(same, dist, np.inf), axis=1)
    cover = np.clip(r + 0.5 - dtop, 0.0, 1.0)
    u = np.clip(dtop / r, 0.0, 1.0)
    shade = 1.0 - st.shading * (1.0 - np.sqrt(1.0 - u**2))
    col = np.array(st.filament_rgb)[None, :] * shade[:, None]
    iy, ix = px[:, 1], px[:, 0]
    img[iy, ix] = (1.0 - cover[:, None]) * img[iy, ix] + cover[:, None] * col

    img = img + rng.normal(0.0, st.noise, size=img.shape)
    img = np.clip(np.round(img), 0, 255).astype(np.uint8)
    if st.jpeg_quality is not None:
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="JPEG", quality=int(st.jpeg_quality))
        buf.seek(0)
        img = np.asarray(Image.open(buf).convert("RGB"))
    return img, placed
