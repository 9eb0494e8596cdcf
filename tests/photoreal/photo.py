"""One photo from one specification: placement, layers, camera, sensor, file formats, metadata.

``render_photo(spec, path)`` writes the photo (and its format variants) and ``<path>.json``
beside it; see :class:`PhotoSpec` for the knobs. The true centreline in the JSON is the
solve_bvp state of :mod:`photoreal.shape`, placed and mapped through the same homography as the
pixels.
"""

from __future__ import annotations

import json
import os
import pickle
import struct
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from . import scene as sc
from .shape import ShapeBranch, compute_branch, solve_state

F32 = np.float32

FILAMENT_RGB = {
    "black": (0.05, 0.05, 0.06),
    "blue": (0.07, 0.16, 0.55),
    "red": (0.68, 0.07, 0.06),
    "white": (0.93, 0.91, 0.86),
    "yellow": (0.95, 0.80, 0.10),
}
LIGHT_FILAMENTS = {"white", "yellow"}

BACKGROUNDS = {
    # name: (texture kind, base colour)
    "white-wall": ("plain", (0.88, 0.87, 0.84)),
    "grey-wall": ("plain", (0.70, 0.70, 0.69)),
    "green-paint": ("painted", (0.66, 0.78, 0.64)),
    "blue-paint": ("painted", (0.62, 0.72, 0.86)),
    "terracotta": ("painted", (0.78, 0.47, 0.36)),
    "beige-paint": ("painted", (0.87, 0.80, 0.62)),
    "wood": ("wood", (0.74, 0.53, 0.33)),
    "paper": ("paper", (0.94, 0.93, 0.89)),
    "dark-board": ("board", (0.14, 0.14, 0.15)),
}

CLAMP_RGB = {
    "white": (0.90, 0.90, 0.88), "black": (0.10, 0.10, 0.11), "orange": (0.95, 0.45, 0.08),
    "grey": (0.55, 0.56, 0.58), "green": (0.20, 0.62, 0.30),
}


@dataclass
class PhotoSpec:
    """Everything one photo depends on (deterministic from ``seed``)."""

    name: str
    seed: int
    n: float
    alpha: float
    piece: int
    length_mm: float = 600.0
    diameter_mm: float = 1.75
    density: float = 1240.0
    width_px: float = 7.0          # filament width in px at the clamp
    filament: str = "blue"
    background: str = "white-wall"
    gradient: float = 0.15         # (max - min) / max of the wall's lighting across the frame
    radial_light: bool = False
    vignette: float = 0.0
    shadow_mm: float = 0.0         # cast-shadow offset (0: diffuse light, no shadow)
    clamp: str = "grey"
    clutter: tuple = ()            # any of "ruler", "label", "cable", "edge"
    pitch: float = 0.0             # local scale 1 + pitch at the top row .. 1 - pitch at the bottom
    tilt_deg: float = 0.0
    mirror: bool = False
    blur: float = 0.6
    noise: float = 3.0             # sensor noise, levels of 255
    jpeg: int | None = 88          # None: PNG
    max_mpx: float = 4.0
    size: tuple | None = None      # (W, H) forced, e.g. a 24 Mpx phone frame
    variants: tuple = ()           # any of "exif", "png16", "rgba", "inverted"
    tags: tuple = ()

    @property
    def flags(self) -> list[str]:
        return []


_BRANCHES: dict[tuple, ShapeBranch] = {}
_STATE_CACHE: dict = {}


def true_state(n, alpha, piece, *, alpha_max=None):
    """(s (K,), xy (K, 2) in units of L, x right / y up, th (K,)) of stable piece ``piece`` at
    ``alpha``, from this package's solver (cached per process)."""
    key = (float(n), float(alpha), int(piece))
    cache = Path(os.environ.get("PHOTOREAL_CACHE", "/tmp/photoreal-cache"))
    f = cache / f"state-n{float(n):g}-a{float(alpha):g}-p{int(piece)}.npz"
    if key not in _STATE_CACHE and f.exists():
        z = np.load(f)
        _STATE_CACHE[key] = (z["s"], z["xy"], z["th"])
    if key not in _STATE_CACHE:
        # piece 0 needs the branch only up to alpha; a later piece needs it past its folds
        amax = alpha_max or (min(640.0, 1.1 * alpha + 10.0) if piece == 0 else 640.0)
        bkey = (float(n), amax)
        if bkey not in _BRANCHES:
            full = (float(n), 640.0)
            if full in _BRANCHES:
                bkey = full
        if bkey not in _BRANCHES:
            bf = cache / f"branch-n{float(n):g}-to{amax:g}.pickle"
            if bf.exists():
                _BRANCHES[bkey] = pickle.loads(bf.read_bytes())
            else:
                # 640 is past every fold of n <= 4 (the last one is below 620)
                _BRANCHES[bkey] = compute_branch(n, amax)
                cache.mkdir(parents=True, exist_ok=True)
                bf.write_bytes(pickle.dumps(_BRANCHES[bkey]))
        st = solve_state(_BRANCHES[bkey], piece, alpha)
        s = np.linspace(0.0, 1.0, 6001)
        _STATE_CACHE[key] = (s, st.centreline(s), st.theta(s))
        cache.mkdir(parents=True, exist_ok=True)
        np.savez(f, s=s, xy=_STATE_CACHE[key][1], th=_STATE_CACHE[key][2])
    return _STATE_CACHE[key]


def _frame(bbox_w, bbox_h, rng, max_px):
    """Frame (W, H) around a bbox, 4:3 in the bbox's orientation, with margins."""
    m = rng.uniform(0.12, 0.25)
    w, h = bbox_w * (1 + 2 * m), bbox_h * (1 + 2 * m)
    if w >= h:
        w, h = max(w, h * 4 / 3), max(h, w * 3 / 4)
    else:
        w, h = max(w, h * 3 / 4), max(h, w * 4 / 3)
    return int(np.ceil(w)), int(np.ceil(h))


def render_photo(spec: PhotoSpec, path: str | Path, *, write=True):
    """Render ``spec`` to ``<path>.jpg`` (or ``.png`` when ``spec.jpeg`` is None; ``path``
    without suffix), variants beside it, and ``<path>.json``. Returns (pixels uint8 (H, W, 3),
    metadata dict)."""
    rng = np.random.default_rng(spec.seed)
    s, xy, th = true_state(spec.n, spec.alpha, spec.piece)
    # --- the shape in wall mm (x right, y down), tilted / mirrored, clamp at the origin
    t = np.radians(spec.tilt_deg)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    mm = xy @ R.T
    if spec.mirror:
        mm[:, 0] *= -1
    mm[:, 1] *= -1  # y down
    tangent0 = mm[1] - mm[0]
    tangent0 /= np.linalg.norm(tangent0)
    # the clamp block: 30 mm behind the clamp point along the start tangent, 20 mm across
    block_c_u = -15.0
    L = spec.length_mm
    d = spec.diameter_mm
    ppm = spec.width_px / d
    pts_mm = mm * L
    block = sc.rect_corners(tangent0 * block_c_u, tangent0, 30.0, 20.0)
    allp = np.vstack([pts_mm, block])
    lo, hi = allp.min(0), allp.max(0)
    band = 45.0 if spec.clutter else 0.0  # room for the ruler / label below the filament
    bw, bh = (hi - lo)[0] * ppm, ((hi - lo)[1] + band) * ppm
    if spec.size is not None:
        W, H = spec.size
        # fit the scene's bbox to ~70 % of the forced frame by choosing the length
        k = min(0.7 * W / bw, 0.7 * H / bh)
        L *= k
        pts_mm = mm * L
        allp = np.vstack([pts_mm, block])
        lo, hi = allp.min(0), allp.max(0)
        bw, bh = (hi - lo)[0] * ppm, ((hi - lo)[1] + band) * ppm
    else:
        W, H = _frame(bw, bh, rng, None)
        if W * H > spec.max_mpx * 1e6:
            # shorten the filament (alpha is dimensionless: the shape in units of L is kept)
            k = np.sqrt(spec.max_mpx * 1e6 / (W * H)) * 0.98
            L *= k
            pts_mm = mm * L
            allp = np.vstack([pts_mm, block])
            lo, hi = allp.min(0), allp.max(0)
            bw, bh = (hi - lo)[0] * ppm, ((hi - lo)[1] + band) * ppm
            W, H = int(W * k) + 1, int(H * k) + 1
    # place the bbox (plus the clutter band below) in the frame
    ox = (W - bw) / 2 + rng.uniform(-0.3, 0.3) * (W - bw) / 2
    oy = (H - bh) / 2 + rng.uniform(-0.3, 0.3) * (H - bh) / 2
    to_px = lambda p: np.c_[(p[:, 0] - lo[0]) * ppm + ox, (p[:, 1] - lo[1]) * ppm + oy]
    wall_pts = to_px(pts_mm)
    block_px = to_px(block)
    clamp_px = wall_pts[0]
    shape = (H, W)
    kind, base = BACKGROUNDS[spec.background]
    img = sc.background(kind, shape, rng, base_rgb=base, px_per_mm=ppm)
    ang = rng.uniform(0, 2 * np.pi)
    img *= sc.gradient_field(shape, strength=spec.gradient, angle=ang, rng=rng,
                             radial=spec.radial_light)[..., None]
    if spec.vignette > 0:
        img *= sc.vignette(shape, strength=spec.vignette)[..., None]
    # the lamp is on the bright side: its in-plane direction points against the gradient
    lamp = np.array([-np.cos(ang) * 0.55, -np.sin(ang) * 0.55, 0.8])
    lamp /= np.linalg.norm(lamp)
    away = -lamp[:2] / max(np.linalg.norm(lamp[:2]), 1e-9)
    # --- frame edge: another surface beyond a line near one side
    if "edge" in spec.clutter:
        side = rng.integers(4)
        depth = rng.uniform(0.03, 0.06)
        yy, xx = np.mgrid[0:H, 0:W].astype(F32)
        slope = rng.uniform(-0.02, 0.02)
        if side == 0:
            f = xx - depth * W - slope * yy
        elif side == 1:
            f = (W - depth * W) - xx + slope * yy
        elif side == 2:
            f = yy - depth * H - slope * xx
        else:
            f = (H - depth * H) - yy + slope * xx
        edge = np.clip(0.5 - f, 0, 1).astype(F32)
        del yy, xx, f
        ecol = np.array((0.30, 0.24, 0.18) if base[0] > 0.4 else (0.75, 0.74, 0.70), F32)
        sc.composite(img, edge, ecol)
    # --- cast shadows (multiplicative on the wall)
    shadow_info = None
    shadow_strength = 0.0
    if spec.shadow_mm > 0:
        off = away * spec.shadow_mm * ppm
        rad_s = 0.5 * spec.width_px * 1.25
        smask = sc.coverage_mask(shape, wall_pts + off, rad_s)
        block_sh = sc.polygon_mask(shape, block_px + off * 2.0)
        smask = np.maximum(smask, block_sh)
        soft = max(0.8, 0.35 * spec.shadow_mm * ppm)
        from scipy import ndimage
        smask = ndimage.gaussian_filter(smask, soft)
        shadow_strength = 0.55 if kind != "board" else 0.3
        img *= (1.0 - shadow_strength * smask)[..., None]
        del smask, block_sh
        shadow_info = {"offset_px": off.tolist(), "blur_px": float(soft)}
    # --- clutter on the wall
    if "ruler" in spec.clutter:
        rl = rng.uniform(150, 300)
        o = (ox + rng.uniform(0, 0.2) * bw, oy + bh - band * ppm + 8 * ppm)
        sc.draw_ruler(img, rng, origin=o, angle=rng.uniform(-0.05, 0.05), length_mm=rl,
                      px_per_mm=ppm, colour=(0.93, 0.85, 0.45) if rng.random() < 0.5 else
                      (0.92, 0.92, 0.90))
    if "label" in spec.clutter:
        o = (ox + bw * rng.uniform(0.6, 0.75), oy + bh - band * ppm + 5 * ppm)
        sc.draw_label(img, rng, origin=o, px_per_mm=ppm, paper_rgb=(0.97, 0.96, 0.90),
                      ink_rgb=(0.10, 0.15, 0.50))
    if "cable" in spec.clutter:
        # a cable end entering from the frame's side farthest from the filament's bbox centre
        cx = wall_pts[:, 0].mean()
        from_left = cx > W / 2
        start = (0.0 if from_left else W - 1.0, rng.uniform(0.15, 0.45) * H)
        dirn = (1.0, rng.uniform(-0.2, 0.4)) if from_left else (-1.0, rng.uniform(-0.2, 0.4))
        free = (ox - 10 * ppm) if from_left else (W - (ox + bw) - 10 * ppm)
        length = max(free, 0.12 * W)
        cab = sc.cable_path(rng, shape, start_edge_pt=start, direction=dirn, length_px=length)
        crad = 2.2 * ppm
        if spec.shadow_mm > 0:
            from scipy import ndimage
            cm = ndimage.gaussian_filter(sc.coverage_mask(shape, cab + away * 4 * ppm, crad),
                                         2 * ppm)
            img *= (1.0 - 0.45 * cm)[..., None]
        cab_d, _ = sc.resample_polyline(cab, 1.0)
        sc.paint_tube(img, cab_d, crad, (0.09, 0.09, 0.10), light=lamp, ks=0.3)
        # a connector at the end
        end_dir = cab[-1] - cab[-2]
        conn = sc.rect_corners(cab[-1] + end_dir / np.linalg.norm(end_dir) * 6 * ppm, end_dir,
                               12 * ppm, 7 * ppm)
        sc.composite(img, sc.polygon_mask(shape, conn), np.array((0.55, 0.55, 0.57), F32))
    # --- the filament
    dense, _ = sc.resample_polyline(wall_pts, 0.7)
    alb = FILAMENT_RGB[spec.filament]
    ks = 0.35 if spec.filament in LIGHT_FILAMENTS else 0.5
    sc.paint_tube(img, dense, 0.5 * spec.width_px, alb, light=lamp, ks=ks)
    # --- the clamp block, in front (it holds the filament's start)
    bm = sc.polygon_mask(shape, block_px)
    ccol = np.array(CLAMP_RGB[spec.clamp], F32)
    # flat face lit by the lamp with a lighter rim on the lamp's side (a bevel)
    inner = sc.polygon_mask(shape, sc.rect_corners(block_px.mean(0), tangent0 * [1, 1],
                                                   27.0 * ppm, 17.0 * ppm))
    face = np.clip(0.35 + 0.75 * lamp[2], 0, 1.2)
    sc.composite(img, bm, ccol * F32(face * 1.08))
    sc.composite(img, inner, ccol * F32(face))
    del bm, inner
    # --- camera
    Hm = sc.pitch_homography(shape, spec.pitch) if spec.pitch else np.eye(3)
    if spec.pitch:
        img = sc.warp(img, Hm, shape)
    pix = sc.sensor(img, rng, blur_sigma=spec.blur, noise_levels=spec.noise)
    del img
    cl_px = sc.apply_h(Hm, wall_pts)
    clamp_img = cl_px[0]
    sx = sc.local_x_scale(Hm, clamp_px)
    mm_per_px = 1.0 / (ppm * sx)
    base = Path(path)  # no suffix: names like "n1.5" hold dots
    meta = {
        "name": spec.name, "seed": spec.seed,
        "n": spec.n, "alpha": spec.alpha, "stable_piece": spec.piece,
        "length_mm": round(float(L), 4), "diameter_mm": d, "density": spec.density,
        "mm_per_px": mm_per_px, "width_px": spec.width_px * sx,
        "image_size": [W, H],
        "clamp_px": clamp_img.tolist(),
        "tangent0_px": (cl_px[5] - cl_px[0]).tolist(),
        "pitch": spec.pitch, "homography": Hm.tolist(), "tilt_deg": spec.tilt_deg,
        "mirror": spec.mirror,
        "filament": spec.filament, "light_filament": spec.filament in LIGHT_FILAMENTS,
        "background": spec.background, "gradient": spec.gradient, "vignette": spec.vignette,
        "shadow": shadow_info, "clamp": spec.clamp, "clutter": list(spec.clutter),
        "blur_px": spec.blur, "noise_levels": spec.noise, "jpeg_quality": spec.jpeg,
        "tags": list(spec.tags),
        # every 6th of the 6001 solver samples: 1001 points, s = 0 (clamp) .. 1 (tip)
        "centreline_s": s[::6].tolist(),
        "centreline_px": np.round(cl_px[::6], 3).tolist(),
        "flags": ["--n", repr(float(spec.n)), "--mm-per-px", f"{mm_per_px:.6g}",
                  "--length-mm", f"{L:.6g}", "--diameter-mm", repr(d),
                  "--density", repr(spec.density)],
        "files": {},
    }
    if write:
        base.parent.mkdir(parents=True, exist_ok=True)
        if spec.jpeg:
            main = _with(base, ".jpg")
            Image.fromarray(pix).save(main, quality=int(spec.jpeg))
            # what the decoder gives (JPEG artefacts included): the twin of the variants
            pix = np.asarray(Image.open(main).convert("RGB"))
        else:
            main = _with(base, ".png")
            Image.fromarray(pix).save(main)
        meta["photo"] = main.name
        for v in spec.variants:
            meta["files"][v] = write_variant(pix, base, v)
        _with(base, ".json").write_text(json.dumps(meta, indent=1))
    return pix, meta


# ----------------------------------------------------------------------------------------------
# format variants of a decoded photo (uint8 RGB (H, W, 3))
def _with(base: Path, tail: str) -> Path:
    return base.parent / (base.name + tail)


def write_variant(pix, base: Path, kind: str) -> str:
    """Write one variant of ``pix`` as ``<base><tail>``; returns its file name.

    - "exif": stored rotated 90 degrees counter-clockwise (a portrait phone photo), EXIF
      orientation 6 (display = rotate 90 clockwise), JPEG quality 100, 4:4:4;
    - "png16": 16-bit RGB PNG, value * 257 (written here: Pillow cannot write 48-bit PNG);
    - "rgba": RGBA PNG, the background transparent and black (alpha from :func:`foreground`);
    - "inverted": 255 - pixels (the same scene light-on-dark / dark-on-light), PNG.
    """
    stem = str(base)
    if kind == "exif":
        out = Path(f"{stem}-exif.jpg")
        im = Image.fromarray(pix).transpose(Image.Transpose.ROTATE_90)
        ex = Image.Exif()
        ex[0x0112] = 6
        im.save(out, quality=100, subsampling=0, exif=ex.tobytes())
    elif kind == "png16":
        out = Path(f"{stem}-16bit.png")
        write_png16(out, pix.astype(np.uint16) * 257)
    elif kind == "rgba":
        out = Path(f"{stem}-rgba.png")
        a = foreground(pix)
        rgba = np.dstack([np.where(a[..., None] > 0, pix, 0), a]).astype(np.uint8)
        Image.fromarray(rgba, "RGBA").save(out)
    elif kind == "inverted":
        out = Path(f"{stem}-inverted.png")
        Image.fromarray(255 - pix).save(out)
    else:
        raise ValueError(f"unknown variant {kind!r}")
    return out.name


def foreground(pix):
    """Alpha (H, W) uint8 of a background-removed photo: 255 where the pixel differs from a
    local background estimate (median over ~8 filament widths) by > 25 levels, grown by 2 px
    and feathered (as background-removal apps do), 0 elsewhere."""
    from scipy import ndimage
    g = pix.astype(F32).mean(2)
    small = g[::4, ::4]
    bg = ndimage.median_filter(small, size=15)
    bg = ndimage.zoom(bg, (g.shape[0] / bg.shape[0], g.shape[1] / bg.shape[1]), order=1)
    bg = bg[:g.shape[0], :g.shape[1]]
    if bg.shape != g.shape:
        bg = np.pad(bg, ((0, g.shape[0] - bg.shape[0]), (0, g.shape[1] - bg.shape[1])), mode="edge")
    fg = np.abs(g - bg) > 25
    fg = ndimage.binary_dilation(fg, iterations=2)
    a = ndimage.gaussian_filter(fg.astype(F32), 0.7)
    return np.clip(np.rint(a * 255), 0, 255).astype(np.uint8)


def write_png16(path, rgb16):
    """Minimal 16-bit RGB PNG writer (IHDR, one zlib IDAT, IEND; filter 0 on every row)."""
    h, w, _ = rgb16.shape
    raw = np.frombuffer(np.ascontiguousarray(rgb16.astype(">u2")).tobytes(), np.uint8)
    data = np.hstack([np.zeros((h, 1), np.uint8), raw.reshape(h, w * 6)])

    def chunk(tag, payload):
        return (struct.pack(">I", len(payload)) + tag + payload
                + struct.pack(">I", zlib.crc32(tag + payload) & 0xFFFFFFFF))

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(data.tobytes(), 6)) + chunk(b"IEND", b"")
    Path(path).write_bytes(png)


def spec_dict(spec: PhotoSpec) -> dict:
    return asdict(spec)
