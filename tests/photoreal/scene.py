"""Render a photo of a hanging filament the way a phone sees it (numpy, scipy.ndimage, Pillow).

Coordinates: the *wall* image is rendered fronto-parallel in pixels (x right, y down, z toward
the camera); the camera's pitch is then a homography ``H`` (3 x 3, wall px -> photo px) applied
by inverse mapping. Everything is float32 RGB in [0, 1] until the sensor stage.

The filament is a tube of diameter d around the centreline: each pixel within d/2 of the axis
gets the normal of the cylinder there, N = v p + sqrt(1 - v^2) z (v = signed offset / radius,
p the in-plane normal), lit by a lamp direction L (diffuse max(N.L, 0) plus Blinn-Phong specular
(N.h)^shininess). Strands are painted in order of arclength in chunks, so a later strand is in
front at every crossing (the depth order of a coil laid turn over turn). Its cast shadow is the
centreline offset by a few mm, widened and blurred, darkening the wall multiplicatively.
"""

from __future__ import annotations

import numpy as np
from PIL import Image, ImageDraw, ImageFont
from scipy import ndimage

F32 = np.float32


# ----------------------------------------------------------------------------------------------
# textures and backgrounds
def smooth_noise(rng, shape, cell_px, *, order=3):
    """Zero-mean, unit-ish smooth noise, (H, W) float32, correlation length ~cell_px."""
    h, w = shape
    gh, gw = max(2, int(np.ceil(h / cell_px)) + 2), max(2, int(np.ceil(w / cell_px)) + 2)
    g = rng.standard_normal((gh, gw)).astype(F32)
    out = ndimage.zoom(g, (h / (gh - 1) * 1.0001, w / (gw - 1) * 1.0001), order=order)[:h, :w]
    return out.astype(F32)


def gradient_field(shape, *, strength, angle, rng, radial=False):
    """Lighting gain (H, W) in [1 - strength, 1]: linear along ``angle`` or radial (a lamp
    off-frame); (max - min) / max = strength exactly."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(F32)
    if radial:
        cx, cy = rng.uniform(-0.3, 1.3) * w, rng.uniform(-0.3, 0.3) * h
        f = np.hypot(xx - cx, yy - cy)
    else:
        f = np.cos(angle) * xx + np.sin(angle) * yy
    f = (f - f.min()) / max(float(np.ptp(f)), 1e-6)
    return (1.0 - strength * f).astype(F32)


def background(kind, shape, rng, *, base_rgb, px_per_mm):
    """Wall / board texture (H, W, 3) float32, before lighting.

    kinds: "plain" (smooth paint), "painted" (coloured wall with roller texture), "wood" (grain
    rings distorted by noise), "paper" (fibres and mottling), "board" (dark board).
    """
    h, w = shape
    base = np.asarray(base_rgb, dtype=F32)
    img = np.empty((h, w, 3), F32)
    img[:] = base
    if kind in ("plain", "painted"):
        amp = 0.01 if kind == "plain" else 0.03
        t = amp * smooth_noise(rng, shape, 40 * px_per_mm) + 0.5 * amp * smooth_noise(
            rng, shape, 3 * px_per_mm)
        img *= (1.0 + t)[..., None]
    elif kind == "wood":
        yy, xx = np.mgrid[0:h, 0:w].astype(F32)
        ang = rng.uniform(-0.15, 0.15)
        u = (np.cos(ang) * yy - np.sin(ang) * xx) / px_per_mm  # mm across the grain
        warp = 6.0 * smooth_noise(rng, shape, 60 * px_per_mm) + 1.5 * smooth_noise(
            rng, shape, 12 * px_per_mm)
        period = rng.uniform(3.0, 7.0)
        rings = 0.5 + 0.5 * np.sin(2 * np.pi * (u + warp) / period)
        rings = rings ** 3
        fine = 0.04 * smooth_noise(rng, (h, w), 0.6 * px_per_mm, order=1)
        dark = base * F32(0.62)
        img = base + (dark - base) * (rings[..., None] * F32(0.8))
        img *= (1.0 + fine)[..., None]
        del yy, xx, u, warp, rings, fine
    elif kind == "paper":
        fib = 0.025 * smooth_noise(rng, shape, 0.5 * px_per_mm, order=1)
        mott = 0.02 * smooth_noise(rng, shape, 15 * px_per_mm)
        img *= (1.0 + fib + mott)[..., None]
    elif kind == "board":
        t = 0.05 * smooth_noise(rng, shape, 25 * px_per_mm) + 0.03 * smooth_noise(
            rng, shape, 1.0 * px_per_mm, order=1)
        img *= (1.0 + t)[..., None]
    else:
        raise ValueError(f"unknown background {kind!r}")
    return img


def vignette(shape, *, strength):
    """Radial gain (H, W): 1 at the centre, 1 - strength in the corners."""
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w].astype(F32)
    r2 = ((xx - w / 2) / (w / 2)) ** 2 + ((yy - h / 2) / (h / 2)) ** 2
    return (1.0 - strength * np.clip(r2 / 2.0, 0, 1) ** 1.2).astype(F32)


# ----------------------------------------------------------------------------------------------
# tubes
def resample_polyline(pts, step):
    """Points along the polyline (K, 2) spaced ``step`` apart (the ends kept); also their
    arclength (K,)."""
    seg = np.hypot(*np.diff(pts, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    m = max(2, int(np.ceil(s[-1] / step)) + 1)
    si = np.linspace(0.0, s[-1], m)
    return np.stack([np.interp(si, s, pts[:, 0]), np.interp(si, s, pts[:, 1])], axis=1), si


def _chunks(pts, chunk):
    k = len(pts) - 1
    for i0 in range(0, k, chunk):
        yield i0, min(i0 + chunk, k)


def tube_geometry(pts, radius, shape, *, chunk=48, pad=1.0):
    """Yield, chunk by chunk in order along the polyline, the pixels near it:
    (iy, ix, dist, v, nx, ny, s_idx) with dist the distance to the axis (px), v the signed
    offset / radius, (nx, ny) the in-plane unit normal of the nearest segment and s_idx its
    fractional index along ``pts``."""
    h, w = shape
    for i0, i1 in _chunks(pts, chunk):
        a = pts[i0:i1]
        b = pts[i0 + 1:i1 + 1]
        lo = np.floor(np.minimum(a.min(0), b.min(0)) - radius - pad - 1).astype(int)
        hi = np.ceil(np.maximum(a.max(0), b.max(0)) + radius + pad + 1).astype(int)
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], w - 1), min(hi[1], h - 1)
        if x1 < x0 or y1 < y0:
            continue
        yy, xx = np.mgrid[y0:y1 + 1, x0:x1 + 1]
        px = xx.ravel().astype(np.float64)
        py = yy.ravel().astype(np.float64)
        d = b - a
        dd = np.maximum((d ** 2).sum(1), 1e-12)
        # pixel centres at integer coordinates
        t = ((px[:, None] - a[None, :, 0]) * d[None, :, 0]
             + (py[:, None] - a[None, :, 1]) * d[None, :, 1]) / dd[None, :]
        t = np.clip(t, 0.0, 1.0)
        qx = a[None, :, 0] + t * d[None, :, 0]
        qy = a[None, :, 1] + t * d[None, :, 1]
        d2 = (px[:, None] - qx) ** 2 + (py[:, None] - qy) ** 2
        j = np.argmin(d2, axis=1)
        r = np.arange(len(px))
        dist = np.sqrt(d2[r, j])
        keep = dist < radius + pad
        if not keep.any():
            continue
        j, dist = j[keep], dist[keep]
        px, py = px[keep], py[keep]
        seg = d[j] / np.sqrt(dd[j])[:, None]
        nx, ny = -seg[:, 1], seg[:, 0]
        v = ((px - qx[r[keep], j]) * nx + (py - qy[r[keep], j]) * ny) / radius
        yield (py.astype(int), px.astype(int), dist, np.clip(v, -1, 1), nx, ny,
               i0 + j + t[r[keep], j])


def paint_tube(img, pts, radius, albedo, *, light, ambient=0.25, kd=0.85, ks=0.45, shininess=30,
               spec_rgb=(1.0, 1.0, 1.0), depth=None, zbuf=None, z_offset=0.0):
    """Paint a lit tube of ``radius`` px along ``pts`` (K, 2) onto ``img`` (H, W, 3) in place.

    Chunks are composited in order, so later parts of the tube cover earlier ones; with a
    ``zbuf`` (H, W) the tube is only drawn where it is in front (depth ``z_offset``).
    Antialiasing: coverage = clip(radius + 0.5 - dist, 0, 1).
    """
    L = np.asarray(light, dtype=np.float64)
    L = L / np.linalg.norm(L)
    hv = L + np.array([0.0, 0.0, 1.0])
    hv /= np.linalg.norm(hv)
    alb = np.asarray(albedo, dtype=np.float64)
    spec = np.asarray(spec_rgb, dtype=np.float64)
    for iy, ix, dist, v, nx, ny, _ in tube_geometry(pts, radius, img.shape[:2]):
        nz = np.sqrt(np.clip(1.0 - v ** 2, 0.0, 1.0))
        Nx, Ny = v * nx, v * ny
        diff = np.clip(Nx * L[0] + Ny * L[1] + nz * L[2], 0.0, None)
        sp = np.clip(Nx * hv[0] + Ny * hv[1] + nz * hv[2], 0.0, None) ** shininess
        col = alb[None, :] * (ambient + kd * diff)[:, None] + ks * sp[:, None] * spec[None, :]
        cov = np.clip(radius + 0.5 - dist, 0.0, 1.0)[:, None]
        cur = img[iy, ix].astype(np.float64)
        img[iy, ix] = (cov * col + (1 - cov) * cur).astype(F32)


def coverage_mask(shape, pts, radius):
    """Max coverage (H, W) float32 of a tube of ``radius`` px along ``pts``."""
    m = np.zeros(shape, F32)
    for iy, ix, dist, *_ in tube_geometry(pts, radius, shape):
        cov = np.clip(radius + 0.5 - dist, 0.0, 1.0).astype(F32)
        np.maximum.at(m, (iy, ix), cov)
    return m


# ----------------------------------------------------------------------------------------------
# rectangles, clutter
def rect_corners(centre, along, size_along, size_across):
    """Corners (4, 2) of a rectangle centred at ``centre`` with its long side along ``along``."""
    u = np.asarray(along, float)
    u = u / np.linalg.norm(u)
    v = np.array([-u[1], u[0]])
    c = np.asarray(centre, float)
    a, b = size_along / 2, size_across / 2
    return np.array([c - a * u - b * v, c + a * u - b * v, c + a * u + b * v, c - a * u + b * v])


def polygon_mask(shape, corners, *, supersample=4):
    """Antialiased coverage (H, W) float32 of a polygon (pixel centres at integers)."""
    h, w = shape
    lo = np.floor(corners.min(0)).astype(int) - 2
    hi = np.ceil(corners.max(0)).astype(int) + 2
    x0, y0 = max(lo[0], 0), max(lo[1], 0)
    x1, y1 = min(hi[0], w), min(hi[1], h)
    out = np.zeros(shape, F32)
    if x1 <= x0 or y1 <= y0:
        return out
    ss = supersample
    im = Image.new("L", ((x1 - x0) * ss, (y1 - y0) * ss), 0)
    pts = [((cx - x0 + 0.5) * ss - 0.5, (cy - y0 + 0.5) * ss - 0.5) for cx, cy in corners]
    ImageDraw.Draw(im).polygon(pts, fill=255)
    small = im.resize((x1 - x0, y1 - y0), Image.BOX)
    out[y0:y1, x0:x1] = np.asarray(small, dtype=F32) / 255.0
    return out


def composite(img, mask, rgb):
    """img = mask * rgb + (1 - mask) * img, in place; rgb (3,) or (H, W, 3)."""
    m = mask[..., None]
    sel = mask > 0
    if not sel.any():
        return
    if np.ndim(rgb) == 1:
        img[sel] = (m[sel] * np.asarray(rgb, F32) + (1 - m[sel]) * img[sel])
    else:
        img[sel] = (m[sel] * rgb[sel] + (1 - m[sel]) * img[sel])


def draw_ruler(img, rng, *, origin, angle, length_mm, px_per_mm, colour):
    """A ruler strip 25 mm wide with mm / 5 mm / 10 mm ticks and numbers, drawn via Pillow."""
    h, w = img.shape[:2]
    width_mm = 25.0
    Lp, Wp = length_mm * px_per_mm, width_mm * px_per_mm
    pad = 4
    sub = Image.new("RGBA", (int(Lp) + 2 * pad, int(Wp) + 2 * pad), (0, 0, 0, 0))
    dr = ImageDraw.Draw(sub)
    c = tuple(int(255 * x) for x in colour)
    dr.rectangle([pad, pad, pad + Lp, pad + Wp], fill=c + (255,))
    try:
        font = ImageFont.load_default(size=max(8, int(3.0 * px_per_mm)))
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    lw = max(1, int(round(0.25 * px_per_mm)))
    for mm in range(int(length_mm) + 1):
        x = pad + 3 + mm * px_per_mm
        if x > pad + Lp - 2:
            break
        tick = (8.0 if mm % 10 == 0 else 5.0 if mm % 5 == 0 else 3.0) * px_per_mm
        dr.line([(x, pad), (x, pad + tick)], fill=(20, 20, 20, 255), width=lw)
        if mm % 10 == 0 and mm > 0:
            dr.text((x - 2 * px_per_mm, pad + 9 * px_per_mm), str(mm // 10),
                    fill=(20, 20, 20, 255), font=font)
    rot = sub.rotate(np.degrees(angle), resample=Image.BICUBIC, expand=True)
    _paste_rgba(img, rot, origin)


def draw_label(img, rng, *, origin, px_per_mm, paper_rgb, ink_rgb):
    """A paper label ~60 x 30 mm with hand-written-like strokes (smooth random pen paths)."""
    wmm, hmm = rng.uniform(45, 70), rng.uniform(22, 32)
    Wp, Hp = int(wmm * px_per_mm), int(hmm * px_per_mm)
    sub = Image.new("RGBA", (Wp, Hp), tuple(int(255 * x) for x in paper_rgb) + (255,))
    dr = ImageDraw.Draw(sub)
    ink = tuple(int(255 * x) for x in ink_rgb) + (255,)
    lw = max(1, int(round(0.5 * px_per_mm)))
    n_lines = 2
    for li in range(n_lines):
        y0 = (li + 0.7) * Hp / (n_lines + 0.4)
        x = 0.08 * Wp
        while x < 0.9 * Wp:
            # one "word": a cursive pen path, loops from a sum of sinusoids
            wl = rng.uniform(6, 14) * px_per_mm
            t = np.linspace(0, 1, 80)
            f = rng.uniform(3, 6)
            xs = x + wl * t + 0.9 * px_per_mm * np.sin(2 * np.pi * f * t + rng.uniform(0, 6))
            ys = y0 - 2.5 * px_per_mm * np.abs(np.sin(np.pi * f * t + rng.uniform(0, 3))) \
                + 0.4 * px_per_mm * rng.standard_normal() * t
            dr.line(list(zip(xs, ys)), fill=ink, width=lw, joint="curve")
            x += wl + rng.uniform(2.5, 5) * px_per_mm
    rot = sub.rotate(rng.uniform(-8, 8), resample=Image.BICUBIC, expand=True)
    _paste_rgba(img, rot, origin)


def _paste_rgba(img, sub, origin):
    a = np.asarray(sub, dtype=F32) / 255.0
    h, w = img.shape[:2]
    ox, oy = int(origin[0]), int(origin[1])
    x0, y0 = max(ox, 0), max(oy, 0)
    x1, y1 = min(ox + a.shape[1], w), min(oy + a.shape[0], h)
    if x1 <= x0 or y1 <= y0:
        return
    patch = a[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
    al = patch[..., 3:4]
    img[y0:y1, x0:x1] = al * patch[..., :3] + (1 - al) * img[y0:y1, x0:x1]


def cable_path(rng, shape, *, start_edge_pt, direction, length_px):
    """A smooth random curve (K, 2) from an edge point into the frame."""
    k = 200
    t = np.linspace(0, 1, k)
    ang = np.arctan2(direction[1], direction[0]) + 0.6 * np.sin(
        2 * np.pi * (rng.uniform(0.3, 0.8) * t + rng.uniform(0, 1))) * t
    step = length_px / (k - 1)
    x = start_edge_pt[0] + np.concatenate([[0], np.cumsum(np.cos(ang[:-1]) * step)])
    y = start_edge_pt[1] + np.concatenate([[0], np.cumsum(np.sin(ang[:-1]) * step)])
    return np.stack([x, y], axis=1)


# ----------------------------------------------------------------------------------------------
# camera
def pitch_homography(shape, pitch):
    """H (3, 3), wall px -> photo px, for a camera pitched so that the local scale varies
    from 1 / (1 - pitch) ~ 1 + pitch (top row) to 1 / (1 + pitch) ~ 1 - pitch (bottom row),
    about the frame's centre: H = T^-1 [[1, 0, 0], [0, 1, 0], [0, g, 1]] T with T moving the
    centre to the origin and g = 2 pitch / height, so x' = x / (1 + g y) (y from the centre,
    down): the x-scale at height y is 1 / (1 + g y)."""
    h, w = shape
    g = 2.0 * pitch / h
    T = np.array([[1, 0, -(w - 1) / 2], [0, 1, -(h - 1) / 2], [0, 0, 1]], float)
    P = np.array([[1, 0, 0], [0, 1, 0], [0, g, 1]], float)
    return np.linalg.inv(T) @ P @ T


def apply_h(H, pts):
    """Map points (K, 2) through the homography H."""
    p = np.c_[pts, np.ones(len(pts))] @ H.T
    return p[:, :2] / p[:, 2:3]


def local_x_scale(H, pt, eps=0.5):
    """du/dx of the homography at ``pt`` (photo px per wall px, horizontally)."""
    a = apply_h(H, np.array([[pt[0] - eps, pt[1]], [pt[0] + eps, pt[1]]]))
    return float(np.hypot(*(a[1] - a[0])) / (2 * eps))


def warp(img, H, out_shape, *, cval=None):
    """Photo = wall image seen through H: out(u) = img(H^-1 u), bilinear, channel by channel."""
    h, w = out_shape
    Hi = np.linalg.inv(H)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    den = Hi[2, 0] * uu + Hi[2, 1] * vv + Hi[2, 2]
    xs = ((Hi[0, 0] * uu + Hi[0, 1] * vv + Hi[0, 2]) / den).astype(F32)
    ys = ((Hi[1, 0] * uu + Hi[1, 1] * vv + Hi[1, 2]) / den).astype(F32)
    del uu, vv, den
    out = np.empty((h, w, img.shape[2]), F32)
    for c in range(img.shape[2]):
        out[..., c] = ndimage.map_coordinates(img[..., c], [ys, xs], order=1, mode="nearest")
    return out


def sensor(img, rng, *, blur_sigma, noise_levels):
    """Defocus (Gaussian, sigma px), then sensor noise (Gaussian, ``noise_levels`` of 255 plus
    a shot-noise part growing with brightness), quantised to uint8 (H, W, 3)."""
    if blur_sigma > 0:
        for c in range(img.shape[2]):
            img[..., c] = ndimage.gaussian_filter(img[..., c], blur_sigma)
    if noise_levels > 0:
        sig = (noise_levels / 255.0) * (0.6 + 0.6 * np.sqrt(np.clip(img, 0, 1)))
        img += sig * rng.standard_normal(img.shape, dtype=F32)
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)
