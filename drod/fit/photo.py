"""Reading a photo as a phone writes it, and shrinking it for the extraction.

:func:`read_photo` decodes a JPEG or PNG with Pillow, turns it upright by its EXIF orientation
(``ImageOps.exif_transpose``: every phone stores portrait photos as landscape pixels plus a
rotation tag), and returns its pixels as an (H, W, C) array in the file's own depth: uint8 for
8-bit files, uint16 for 16-bit ones (grey ``I;16`` PNGs; Pillow decodes 16-bit RGB PNGs to 8
bits), C = 1 (grey), 3 (RGB) or 4 (RGBA, LA: the last channel is the opacity). Nothing is
converted to float at full size: a 50 Mpx photo stays 150 MB (uint8 RGB).

:func:`to_float` composites the opacity (transparent = background, see its docstring), scales to
[0, 1] and shrinks by an integer ``factor`` (box mean over factor x factor blocks, in row strips so
the float copy never exists at full size). Pillow and numpy only: no scikit-image here, so a photo
can be read (and its size refused) before the extraction's heavier imports.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["read_photo", "to_float", "background_fills", "composite", "MAX_PIXELS"]

# Pillow's own decompression-bomb guard warns at 89 Mpx and refuses at 179 Mpx; a phone makes
# up to ~50 Mpx (issue 18) and 200 Mpx sensors exist: this is the size refused up front
# (uint8 RGB, 600 MB decoded), before any work
MAX_PIXELS = 200_000_000


def read_photo(path) -> np.ndarray:
    """The photo at ``path``, upright (EXIF orientation applied), as an (H, W, C) uint8 or
    uint16 array (C = 1, 3 or 4; see the module docstring). ValueError (one line) when it cannot
    be read or is larger than :data:`MAX_PIXELS`; ModuleNotFoundError when Pillow is missing."""
    from PIL import Image, ImageOps, UnidentifiedImageError

    old = Image.MAX_IMAGE_PIXELS
    Image.MAX_IMAGE_PIXELS = None  # refused below with our own message, not Pillow's warning
    try:
        with Image.open(path) as im:
            w, h = im.size
            if w * h > MAX_PIXELS:
                raise ValueError(f"the photo {path} has {w} x {h} = {w * h / 1e6:.0f} Mpx, more than "
                                 f"{MAX_PIXELS / 1e6:.0f} Mpx: shrink it first")
            im.load()
            up = ImageOps.exif_transpose(im)
            if up is not im:
                im.close()  # a 50 Mpx photo decoded twice would hold 300 MB for nothing
            return _pixels(up)
    except (UnidentifiedImageError, OSError, SyntaxError) as exc:  # SyntaxError: Pillow's broken-PNG error
        raise ValueError(f"cannot read the photo {path}: {exc}") from None
    finally:
        Image.MAX_IMAGE_PIXELS = old


def _pixels(im) -> np.ndarray:
    mode = im.mode
    if mode in ("1", "L", "P", "PA", "LA", "RGB", "RGBA", "CMYK", "YCbCr", "LAB", "HSV", "RGBX", "La", "RGBa"):
        if mode == "1" or mode == "L":
            a = np.asarray(im.convert("L"))[..., None]
        elif mode in ("LA", "La", "PA"):
            a = np.asarray(im.convert("LA"))
        elif mode == "RGBA" or (mode == "P" and "transparency" in im.info):
            a = np.asarray(im if mode == "RGBA" else im.convert("RGBA"))
        else:
            a = np.asarray(im if mode == "RGB" else im.convert("RGB"))  # no copy of an RGB photo
        return a
    if mode.startswith("I;16"):
        a = np.asarray(im, dtype=np.uint16)
        return np.ascontiguousarray(a.reshape(im.size[1], im.size[0], 1))
    if mode in ("I", "F"):
        a = np.asarray(im, dtype=np.float64)
        top = float(np.max(a)) if a.size else 0.0
        # a 32-bit grey PNG is rare; 16-bit grey is often decoded as "I": keep it 16-bit
        scale = 65535.0 / max(top, 1.0) if top > 65535 else 1.0
        a = np.clip(np.round(a * scale), 0, 65535).astype(np.uint16)
        return np.ascontiguousarray(a[..., None])
    return np.ascontiguousarray(np.asarray(im.convert("RGB")))


def _as_hwc(image) -> np.ndarray:
    a = np.asarray(image)
    if a.ndim == 2:
        a = a[..., None]
    if a.ndim != 3 or a.shape[2] not in (1, 2, 3, 4):
        raise ValueError(f"the photo must be an (H, W) or (H, W, 1-4) image, got shape {a.shape}")
    return a


def full_scale(a: np.ndarray) -> float:
    """The value of full intensity for an array's dtype (255 for uint8, 65535 for uint16, 1 for
    floats in [0, 1]; a float image with values > 1 is taken as 0..255)."""
    if a.dtype == np.uint8:
        return 255.0
    if a.dtype == np.uint16:
        return 65535.0
    if np.issubdtype(a.dtype, np.integer):
        return float(max(np.iinfo(a.dtype).max, 1))
    top = float(np.nanmax(a)) if a.size else 1.0
    return 1.0 if top <= 1.0 else (255.0 if top <= 255.0 else 65535.0)


# more than this share of the frame opaque: the kept pixels are mostly the wall, not only the
# filament, the sleeve and clutter (a filament covers ~0.5-2 % of a frame, the sleeve ~1 %)
OPAQUE_BACKGROUND_FRACTION = 0.1


def to_float(image, *, factor: int = 1, box=None, fill=None):
    """The photo (H, W, C) as float32 RGB in [0, 1], shrunk by the integer ``factor`` (box mean),
    optionally cropped first to ``box`` = (x0, y0, x1, y1) full-resolution pixels (x1, y1
    exclusive). Returns (rgb (h, w, 3) float32, opacity (h, w) float32 or None).

    Transparent pixels are background: they are composited over ``fill`` (RGB in [0, 1]; by
    default white when the opaque pixels' median is darker than mid-grey, else black, so that
    what is drawn stands out against where nothing is; but the opaque pixels' median colour
    when more than OPAQUE_BACKGROUND_FRACTION of the frame is opaque: then most of what is
    kept is the wall itself)."""
    a = _as_hwc(image)
    if box is not None:
        x0, y0, x1, y1 = (int(v) for v in box)
        a = a[y0:y1, x0:x1]
    f = max(1, int(factor))
    h, w = a.shape[0] // f, a.shape[1] // f
    if h < 1 or w < 1:
        raise ValueError(f"the photo ({a.shape[1]} x {a.shape[0]} px) is too small to shrink by {f}")
    top = full_scale(a)
    c = a.shape[2]
    out = np.empty((h, w, c), np.float32)
    # row strips of ~4 M source values: the float copy stays small whatever the photo's size
    rows = max(1, int(4_000_000 // max(a.shape[1] * c * f, 1)))
    for r0 in range(0, h, rows):
        r1 = min(h, r0 + rows)
        blk = a[r0 * f:r1 * f, :w * f].astype(np.float32)
        if f > 1:
            blk = blk.reshape(r1 - r0, f, w, f, c).mean(axis=(1, 3), dtype=np.float32)
        out[r0:r1] = blk / np.float32(top)
    if c in (2, 4):
        alpha = out[..., -1].copy()
        col = out[..., :-1]
        if col.shape[2] == 1:
            col = np.repeat(col, 3, axis=2)
        if fill is None:
            opaque = alpha > 0.5
            if opaque.mean() > OPAQUE_BACKGROUND_FRACTION:
                # much of the frame kept: a background remover that left the wall's texture
                # (a wood grain's dark lines, hard20's RGBA twin: 31 % opaque); what is gone
                # is the wall, composited as the kept pixels' median colour
                fill = tuple(float(v) for v in np.median(col[opaque], axis=0))
            else:
                lum = float(np.median(col[opaque].mean(axis=1))) if np.any(opaque) else 1.0
                fill = (1.0, 1.0, 1.0) if lum < 0.5 else (0.0, 0.0, 0.0)
        bg = np.asarray(fill, np.float32)
        rgb = col * alpha[..., None] + bg[None, None, :] * (1.0 - alpha[..., None])
        return np.ascontiguousarray(rgb, dtype=np.float32), alpha
    if c == 1:
        return np.repeat(out, 3, axis=2), None
    return out, None


# a background remover's halo: the opaque pixels along the transparent region's rim differ from
# those 3-5 px further in by more than this (RGB distance / sqrt 3, full scale 1): the rim is
# then the wall left around what was kept. tests/photoreal's RGBA twins keep a 2 px halo, as
# background-removal apps do; measured on those of eight benchmark sets with <= 10 % opaque:
# 0.18-0.72 for dark or coloured tubes on light walls and a black one on a dark board; 0.04 (a
# white tube with its shadow on a grey wall) and 0.13 (yellow on terracotta), which keep the
# contrast fill first, as they were fitted before (-0.87 %, +0.02 %)
HALO_DISTANCE = 0.15


def background_fills(image) -> list:
    """The colours to composite a photo's transparent pixels over, in the order to try: [None]
    for a photo without opacity (nothing to composite); [the opaque pixels' median] when more
    than OPAQUE_BACKGROUND_FRACTION of the frame is opaque (see :func:`to_float`); else two: the
    colour of the rim of the opaque region (a halo of the wall a background remover left: the
    wall's own colour, so the filament keeps its contrast and polarity) and white or black
    against the opaque pixels (a clean cut-out: what is drawn stands out against where nothing
    is), the halo's first where the rim differs from the pixels 3-5 px inside it by more than
    HALO_DISTANCE. Judged on the whole frame, once, so that every crop and scale of one photo
    is composited alike."""
    from scipy.ndimage import binary_dilation, binary_erosion

    a = _as_hwc(image)
    if a.shape[2] not in (2, 4):
        return [None]
    top = full_scale(a)
    alpha = a[..., -1].astype(np.float32) / np.float32(top)
    opaque = alpha > 0.5
    if not np.any(opaque):
        return [(1.0, 1.0, 1.0)]

    def colour(where):
        col = a[..., :-1][where].astype(np.float32) / np.float32(top)
        return tuple(float(v) for v in np.median(np.repeat(col, 3, axis=1) if col.shape[1] == 1 else col, axis=0))

    if opaque.mean() > OPAQUE_BACKGROUND_FRACTION:
        return [colour(opaque)]
    med = colour(opaque)
    contrast = (1.0, 1.0, 1.0) if float(np.mean(med)) < 0.5 else (0.0, 0.0, 0.0)
    rim = opaque & binary_dilation(~opaque)
    inner = binary_erosion(opaque, iterations=3) & ~binary_erosion(opaque, iterations=5)
    if not np.any(rim):
        return [contrast]
    halo = colour(rim)
    if not np.any(inner):
        return [contrast, halo]
    far = float(np.linalg.norm(np.subtract(halo, colour(inner)))) / math.sqrt(3.0)
    return [halo, contrast] if far > HALO_DISTANCE else [contrast, halo]


def composite(image, fill) -> np.ndarray:
    """The photo as float32 RGB in [0, 1] with its transparent pixels composited over ``fill``
    (:func:`background_fills`); the photo itself where it has no opacity or ``fill`` is None."""
    if fill is None:
        return image
    return to_float(image, fill=fill)[0]


def factor_for(shape, max_pixels: float) -> int:
    """The smallest integer factor that brings an (H, W) image to at most ``max_pixels``."""
    h, w = shape[:2]
    return max(1, int(math.ceil(math.sqrt(h * w / max(max_pixels, 1.0)))))
