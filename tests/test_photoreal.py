"""The independent photo renderer (tests/photoreal) checked on its own terms.

The shape solver against the seed's closed form and its Hamiltonian, and once against
drod.reference (a check of both); the renderer draws the tube where the centreline is; the
homography maps as stated; the format variants decode to their plain twin's pixels.
"""

import numpy as np
import pytest
from PIL import Image, ImageOps

from photoreal import scene as sc
from photoreal import shape as S
from photoreal.photo import PhotoSpec, foreground, render_photo, write_variant

S_GRID = np.linspace(0.0, 1.0, 2001)


@pytest.fixture(scope="module")
def branch_n2_short():
    return S.compute_branch(2.0, 70.0)


@pytest.mark.parametrize("n", [1.5, 2.0, 3.0])
def test_rest_shape_is_the_closed_form(n):
    # solve_bvp at alpha = 0 from a perturbed guess lands on seed eq. 77-79
    mesh = np.linspace(0, 1, 101)
    guess = S.rest_state(n, mesh) + 0.05 * np.sin(np.pi * mesh)
    res = S._solve_fixed(n, 0.0, mesh, guess, tol=1e-10, max_nodes=20000)
    assert res.success
    err = np.abs(res.sol(S_GRID) - S.rest_state(n, S_GRID)).max()
    # the exact solution is a trigonometric polynomial; collocation at tol 1e-10 (relative
    # residual) leaves an interpolation error of the cubic spline ~1e-9 on 101+ nodes
    assert err < 1e-8


def test_rest_shape_is_stable():
    n = 2.0
    lam = S.min_eigenvalue(0.0, lambda s: -2 * np.pi * n * s)
    # at alpha = 0 the operator is -d2/ds2 with dth(0) = 0, dth'(1) = 0: lowest eigenvalue
    # (pi / 2)^2; linear elements on 4000 cells are within O(h^2) = 1e-6 relative
    assert abs(lam - (np.pi / 2) ** 2) < 1e-5 * (np.pi / 2) ** 2


def test_hamiltonian_constant(branch_n2_short):
    st = S.solve_state(branch_n2_short, 0, 60.0,
                       params=S.ShapeParams(tol_final=1e-8, require_final=True))
    H = st.hamiltonian(S_GRID)
    # dH/ds = 0 for the exact solution (seed eq. 80); at solve_bvp tol 1e-8 its spread was
    # 4.7e-10 (2.9e-11 at 1e-9): 1e-8 is the brief's bound
    assert np.ptp(H) < 1e-8


@pytest.mark.slow
def test_branch_against_reference():
    """Fold pairs and bistable states of n = 2 against drod.reference (a check of both)."""
    import drod.reference as R

    br = S.compute_branch(2.0, 200.0)
    assert br.status == "left_domain"
    assert len(br.pieces) == 2
    ref = R.compute_branch(2.0, alpha_max=200.0)
    # the branch points bracket the folds: the fold loads within the last step (<= 20 in
    # alpha at h_max, but steps near folds are short: 3 is ~5x the largest gap seen)
    rf = sorted(f.alpha for f in ref.folds)
    assert len(br.folds) == 2 and np.allclose(sorted(br.folds), rf, atol=3.0)
    ref_sols = R.stable_solutions(2.0, 170.0, branch=R.compute_branch(2.0, alpha_max=260.0))
    assert len(ref_sols) == 2 and br.pieces_at(170.0) == [0, 1]
    for piece, rs in enumerate(ref_sols):
        st = S.solve_state(br, piece, 170.0)
        d = np.hypot(rs.x(S_GRID) - st.centreline(S_GRID)[:, 0],
                     rs.y(S_GRID) - st.centreline(S_GRID)[:, 1]).max()
        # both claim ~1e-8 L; the brief asks for agreement to ~1e-6 L
        assert d < 1e-6, (piece, d)
    # the two states differ (a snap between them): far more than the agreement
    a, b = (S.solve_state(br, k, 170.0).centreline(S_GRID) for k in (0, 1))
    assert np.abs(a - b).max() > 0.05


def _dist_to_polyline(p, poly):
    a, b = poly[:-1], poly[1:]
    d = b - a
    t = np.clip(((p[:, None, :] - a[None]) * d[None]).sum(-1) / (d ** 2).sum(-1)[None], 0, 1)
    q = a[None] + t[..., None] * d[None]
    return np.sqrt(((p[:, None, :] - q) ** 2).sum(-1)).min(1)


def test_tube_pixels_lie_on_the_centreline():
    h, w = 120, 160
    img = np.full((h, w, 3), 0.8, np.float32)
    t = np.linspace(0, 1, 400)
    curve = np.c_[20 + 120 * t, 60 + 35 * np.sin(5 * t)]
    r = 3.5
    sc.paint_tube(img, curve, r, (0.1, 0.1, 0.5), light=(-0.5, -0.3, 0.8))
    changed = np.argwhere(np.abs(img - 0.8).max(2) > 1e-6)
    d = _dist_to_polyline(changed[:, ::-1].astype(float), curve)
    # coverage is clip(r + 0.5 - dist, 0, 1): nothing beyond r + 0.5 px is painted
    assert d.max() <= r + 0.5 + 1e-9
    # and every pixel centre within r - 0.5 px is fully covered by the tube
    yy, xx = np.mgrid[0:h, 0:w]
    pts = np.c_[xx.ravel(), yy.ravel()].astype(float)
    near = _dist_to_polyline(pts, curve) < r - 0.5
    assert (np.abs(img.reshape(-1, 3)[near] - 0.8).max(1) > 0.05).all()
    # lit from one side: brightness varies across the width
    prof = img[:, 80].mean(1)
    on = prof[np.abs(prof - 0.8) > 1e-6]
    assert np.ptp(on) > 0.1


@pytest.mark.slow
def test_rendered_photo_filament_where_truth_says(tmp_path):
    """A full photo (plain wall, no shadow, blur 1 px, no JPEG): pixels much darker than the
    wall lie within d/2 + 3 blur + 1 px of the true centreline in the JSON."""
    sp = PhotoSpec("t", 7, 2.0, 15.3, 0, filament="black", background="white-wall",
                   gradient=0.1, blur=1.0, noise=0.0, jpeg=None, width_px=6.0, clamp="white")
    pix, meta = render_photo(sp, tmp_path / "t", write=False)
    g = pix.astype(float).mean(2)
    dark = np.argwhere(g < 0.5 * np.median(g))
    cl = np.array(meta["centreline_px"])
    d = _dist_to_polyline(dark[:, ::-1].astype(float), cl)
    # half width + 3 sigma of the defocus + 1 px of antialiasing
    assert d.max() <= 3.0 + 3 * 1.0 + 1.0
    # and the centreline is covered: the darkest pixel near every 10th point is dark
    for x, y in cl[::10].round().astype(int):
        assert g[y - 1:y + 2, x - 1:x + 2].min() < 0.5 * np.median(g)


def test_homography_maps_as_stated():
    shape = (400, 300)
    H = sc.pitch_homography(shape, 0.02)
    c = np.array([(300 - 1) / 2, (400 - 1) / 2])
    # the centre is fixed
    assert np.allclose(sc.apply_h(H, c[None])[0], c)
    # local x-scale 1 + pitch at the top row, 1 - pitch at the bottom (to first order in
    # pitch: x' = x / (1 + g y) gives 1 / (1 -+ 0.02) = 1 +- 0.0204)
    top, bot = sc.local_x_scale(H, (c[0], c[1] - 200)), sc.local_x_scale(H, (c[0], c[1] + 200))
    assert abs(top - 1 / (1 - 0.02)) < 1e-9 and abs(bot - 1 / (1 + 0.02)) < 1e-9
    # the pixels move where H says: a bright dot at p appears at H(p)
    img = np.zeros(shape + (1,), np.float32)
    p = np.array([40.0, 30.0])
    img[int(p[1]), int(p[0]), 0] = 1.0
    img[:, :, 0] = sc.ndimage.gaussian_filter(img[:, :, 0], 2.0)
    out = sc.warp(img, H, shape)[:, :, 0]
    yx = np.array(np.unravel_index(np.argmax(out), shape), float)
    q = sc.apply_h(H, p[None])[0]
    # bilinear resampling of a smooth blob: its peak within a pixel of the mapped point
    assert np.hypot(*(yx[::-1] - q)) <= 1.0


@pytest.fixture(scope="module")
def twin():
    rng = np.random.default_rng(3)
    img = np.full((96, 128, 3), 0.85, np.float32)
    img *= sc.gradient_field((96, 128), strength=0.4, angle=0.3, rng=rng)[..., None]
    t = np.linspace(0, 1, 200)
    sc.paint_tube(img, np.c_[10 + 100 * t, 50 + 20 * np.sin(6 * t)], 3.0, (0.1, 0.1, 0.5),
                  light=(-0.5, -0.3, 0.8))
    return sc.sensor(img, rng, blur_sigma=0.7, noise_levels=3.0)


def test_variant_exif(tmp_path, twin):
    name = write_variant(twin, tmp_path / "p", "exif")
    im = Image.open(tmp_path / name)
    assert im.getexif()[0x0112] == 6 and im.size == (twin.shape[0], twin.shape[1])
    back = np.asarray(ImageOps.exif_transpose(im).convert("RGB")).astype(int)
    # stored as JPEG quality 100, 4:4:4 (as a phone stores it, lossy): the DCT's rounding
    # leaves a few levels (max 4, mean 0.15 measured on the dev photos)
    assert back.shape == twin.shape
    assert np.abs(back - twin).max() <= 6 and np.abs(back - twin).mean() < 0.5


def test_variant_png16(tmp_path, twin):
    name = write_variant(twin, tmp_path / "p", "png16")
    raw = (tmp_path / name).read_bytes()
    assert raw[24] == 16 and raw[25] == 2  # IHDR: bit depth 16, colour type RGB
    back = np.asarray(Image.open(tmp_path / name).convert("RGB"))
    # value * 257: the high byte is the 8-bit value exactly
    assert np.array_equal(back, twin)


def test_variant_rgba(tmp_path, twin):
    name = write_variant(twin, tmp_path / "p", "rgba")
    im = Image.open(tmp_path / name)
    assert im.mode == "RGBA"
    a = np.asarray(im)
    alpha = a[..., 3]
    assert (alpha == 0).mean() > 0.5  # most of the frame is transparent background
    opaque = alpha > 0
    assert np.array_equal(a[..., :3][opaque], twin[opaque])
    assert (a[..., :3][~opaque] == 0).all()
    # the filament is kept opaque
    assert np.array_equal(alpha > 0, foreground(twin) > 0)


def test_variant_inverted(tmp_path, twin):
    name = write_variant(twin, tmp_path / "p", "inverted")
    back = np.asarray(Image.open(tmp_path / name).convert("RGB"))
    assert np.array_equal(back, 255 - twin)
