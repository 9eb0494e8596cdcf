"""Turns lying against one another: the model fitted to the photo's filament band itself.

Where two or more turns touch or lie on one another (n = 4 at alpha = 30: four circles side by
side; n = 3 at alpha = 10: three nearly equal circles), the skeleton of the filament's mask is
not the filament's centreline: the strands merge into one band, the extracted centreline runs
along a rim or the gaps between strands, and the point fit of :mod:`drod.fit.fit` can only be
as good as what it was given. Here the model is compared with the photo directly (render and
compare): the filament's coverage along its own colour (the linear contrast of
:func:`drod.fit.image._linear`, c = 1 on the filament, 0 on the wall; computed here on a crop at
a reduced scale) is matched, pixel by pixel around the model, by the model's own tube

    T(q) = A Phi((w / 2 - d(q)) / e)                                                        (T)

d(q) the distance of pixel q to the placed model curve (drod.fit.problem's projection), w the
tube's width, e its edge's softness (blur and the pixel's own extent), A its coverage; Phi the
normal CDF. Every strand, touching or not, its outer edges and the dark lines where two strands
meet, all inform (alpha, rotation, clamp, w, e, A) at once; nothing needs to be traced.

The start is the point fit's (its alpha, piece, placement): the band fit refines it, on the same
piece. Its interval is a block jackknife over the model's arclength (linearised about the
optimum: each block's leave-out step is one Gauss-Newton step), which carries the misfit that
is correlated along the filament (a lamp's shading, a shadow) into the interval.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["BandParams", "BandFit", "crowding", "band_refit", "band_fit", "refit_result", "piece_models", "uncorrected"]


@dataclasses.dataclass(frozen=True)
class BandParams:
    # strands whose centres are closer than this many widths, and at least ``apart_widths``
    # apart along the filament, touch (two separate strands are >= 1 width apart when they touch)
    crowd_widths: float = 1.5
    apart_widths: float = 3.0
    # a fit whose model touches itself along this share of its visible length is refitted on
    # the band. Measured on the true centrelines of the hard benchmark's 100 photos (three
    # renders): turns on or against one another (n = 3, alpha = 10; n = 4, alpha = 30) 0.96-1.00,
    # every other photo at most 0.42 (crossings and near passes: n = 2.5, alpha = 40)
    crowd_fraction: float = 0.6
    # pixels within w / 2 + this many widths of the model: the first pass (the point fit can be
    # off by a width where it followed a rim), the later ones
    margin_widths: float = 2.0
    margin_widths_final: float = 1.0
    passes: int = 3
    # the band is fitted at a reduced scale where the tube is wider than this (px): a block
    # mean, (T)'s edge softness absorbs the block
    target_width_px: float = 6.0
    # the local background: a median over this many widths (the band of four touching turns
    # is four widths wide: it must stay a minority of the window)
    background_widths: float = 14.0
    max_pixels: int = 120_000
    max_nfev: int = 80
    # jackknife blocks along the model's arclength
    blocks: int = 20
    # the model must lie on the filament (coverage over half of A) along this share of its
    # visible length, else the band fit explains something else
    min_support: float = 0.8
    # (T) carries neither perspective nor shading: where the band determines alpha only
    # loosely, they can move it further than its interval says (n = 3 at alpha = 10 under a 2 %
    # camera pitch, started near the truth: 7.7 [6.0, 9.4] for 10). A band fit whose 95 %
    # interval is wider than this share of alpha on either side is refused (hard34: 0.8 %)
    max_interval_fraction: float = 0.05


@dataclasses.dataclass(frozen=True)
class BandFit:
    """Outcome of :func:`band_refit`: ``ok`` and ``message``; ``alpha`` with its 95 % interval
    (block jackknife), the Placement, the reference Solution; the tube's ``width_px``,
    ``edge_px`` and ``amplitude``; the ``rms`` of (T) - c, the number of ``pixels``, the reduced
    scale ``factor``, ``support`` (share of the visible model on the filament), the jackknife
    ``jackknife_sd``, the start's ``alpha_start`` and the fitted ``model`` (ModelCurve)."""

    ok: bool
    message: str
    alpha: float = math.nan
    alpha_interval: tuple = (math.nan, math.nan)
    placement: object = None
    solution: object = None
    width_px: float = math.nan
    edge_px: float = math.nan
    amplitude: float = math.nan
    rms: float = math.nan
    pixels: int = 0
    factor: int = 1
    support: float = math.nan
    jackknife_sd: float = math.nan
    alpha_start: float = math.nan
    model: object = None  # the fitted drod.fit.problem.ModelCurve
    piece: int = -1
    # (g_x, g_y) of the perspective (H) when one was fitted (band_refit's ``perspective``), else None
    perspective_g: tuple | None = None
    # ... and the camera's scale at the photo's top / right edge against its centre, - 1 (%)
    camera_percent: tuple | None = None

    def to_json(self) -> dict:
        return {"ok": self.ok, "message": self.message, "alpha": self.alpha,
                "alpha_interval": list(self.alpha_interval), "alpha_start": self.alpha_start,
                "width_px": self.width_px, "edge_px": self.edge_px, "amplitude": self.amplitude,
                "rms_coverage": self.rms, "pixels": self.pixels, "scale_factor": self.factor,
                "support": self.support, "jackknife_sd": self.jackknife_sd,
                "perspective_g": list(self.perspective_g) if self.perspective_g is not None else None,
                "camera_percent": list(self.camera_percent) if self.camera_percent is not None else None}


def _visible(p, sleeve_px, shape, pad):
    """(S,) bool: model points p (S, 2) image px inside the frame and outside the sleeve box
    (grown by ``pad`` px)."""
    h, w = shape
    ok = (p[:, 0] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] >= 0) & (p[:, 1] <= h - 1)
    if sleeve_px is not None:
        x0, y0, x1, y1 = sleeve_px
        ok &= ~((p[:, 0] > x0 - pad) & (p[:, 0] < x1 + pad) & (p[:, 1] > y0 - pad) & (p[:, 1] < y1 + pad))
    return ok


def crowding(placement, model_m, width_px, *, sleeve_px=None, shape=None, prm: BandParams | None = None) -> float:
    """Share of the model's visible length (model polyline ``model_m`` (S, 2) in L, uniform in
    s, placed by ``placement``) lying within ``crowd_widths`` widths of another part of itself
    at least ``apart_widths`` widths away along it: turns touching or on one another."""
    from scipy.spatial import cKDTree

    prm = prm if prm is not None else BandParams()
    p = placement.to_image(np.asarray(model_m, float))
    vis = _visible(p, sleeve_px, shape, 0.5 * width_px) if shape is not None else np.ones(len(p), bool)
    if not np.any(vis):
        return 0.0
    ds = placement.k / max(len(p) - 1, 1)  # px between samples
    pairs = cKDTree(p).query_pairs(prm.crowd_widths * width_px, output_type="ndarray")
    touch = np.zeros(len(p), bool)
    if len(pairs):
        far = np.abs(pairs[:, 0] - pairs[:, 1]) * ds > prm.apart_widths * width_px
        touch[pairs[far, 0]] = True
        touch[pairs[far, 1]] = True
    return float(np.mean(touch[vis]))


def contrast_ratio(image, factor, width_px, prm: BandParams, *, box=None, log_floor=1.0 / 64.0):
    """r = F / B - 1 (h', w', 3) float32: the photo ``image`` (read_photo's array: any depth and
    channels; transparent = background, as the extraction reads it), cropped to ``box`` (x0, y0,
    x1, y1; None: whole) and reduced by ``factor`` (box means), against its local background B
    (a median over ``background_widths`` filament widths of ``width_px`` full-resolution px)."""
    from drod.fit.image import block_median
    from drod.fit.photo import to_float

    f = int(factor)
    small, _ = to_float(image, factor=f, box=box)
    window = prm.background_widths * width_px / f
    bg = block_median(small, max(2, int(round(window / 6.0))), 7)
    lf = np.float32(log_floor)
    return (small + lf) / (bg + lf) - 1.0


def _coverage(image, box, factor, width_px, prm: BandParams, points_px, log_floor=1.0 / 64.0):
    """The coverage c (h', w') along the filament's colour on the crop ``box`` (x0, y0, x1, y1)
    of the photo ``image`` (read_photo's array: any depth and channels; transparent =
    background, as the extraction reads it) reduced by ``factor`` (box means), or None. The
    colour is the median contrast r = F / B - 1 at ``points_px`` (the extracted centreline: on
    the filament even where it follows a rim)."""
    x0, y0, _, _ = box
    f = int(factor)
    r = contrast_ratio(image, f, width_px, prm, box=box, log_floor=log_floor)
    hh, ww = r.shape[:2]
    q = (np.asarray(points_px, float) - [x0, y0] + 0.5) / f - 0.5
    ij = np.round(q).astype(int)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < ww) & (ij[:, 1] >= 0) & (ij[:, 1] < hh)
    if not np.any(inside):
        return None
    col = np.median(r[ij[inside, 1], ij[inside, 0]], axis=0).astype(np.float64)
    nn = float(col @ col)
    if not nn > 1e-8:
        return None
    return np.tensordot(r, (col / nn).astype(np.float32), axes=([2], [0])).astype(np.float64)


def uncorrected(p_up, perspective, g):
    """The inverse of drod.fit.problem.PlacementProblem.corrected: points ``p_up`` (N, 2) of
    the corrected (square camera's) frame, y-up px, as the camera of ``perspective`` (centre, h
    [, anchor]) with (g_x, g_y) = ``g`` saw them. (H) p' = c + d / (1 - g . d / h) has the
    inverse d = d' / (1 + g . d' / h); (A) p'' = a + (p' - p'(a)) / s is undone first."""
    (c0, c1), h = perspective[:2]
    cc = np.array([c0, c1], float)
    gv = np.asarray(g, float)
    q = np.asarray(p_up, float)
    if len(perspective) > 2:
        a = np.asarray(perspective[2], float)
        da = a - cc
        dena = 1.0 - float(gv @ da) / h
        pa = cc + da / dena
        sc = 1.0 / dena + da[0] * gv[0] / (h * dena ** 2)
        q = pa + sc * (q - a)
    d1 = q - cc
    return cc + d1 / (1.0 + (d1 @ gv) / h)[:, None]


def piece_models(branch, piece_index):
    """drod.fit.problem.PieceModels of ``branch``'s stable piece ``piece_index``, as the point
    fit makes them."""
    from drod.fit.fit import FitParams
    from drod.fit.problem import PieceModels, sampler

    fprm = FitParams()
    return PieceModels(branch, branch.stable_pieces[piece_index], fprm, sampler(branch.grid, fprm.samples))


def refit_result(image, result, n, k, width_px, **kw) -> BandFit:
    """:func:`band_refit` started from a point fit's FitResult ``result`` (its piece, alpha and
    placement, on its reference branch)."""
    from drod.fit.fit import cached_branch
    from drod.reference import compute_branch

    branch = cached_branch(float(n), float(result.alpha_search_max), compute_branch)
    if not branch.success:
        return BandFit(False, f"the reference branch failed: {branch.message}", alpha_start=float(result.alpha))
    return band_fit(image, piece_models(branch, result.piece), result.alpha, result.placement, k, width_px, **kw)


def band_fit(image, models, alpha0, placement, k, width_px, *, prm: BandParams | None = None, say=None,
             **kw) -> BandFit:
    """:func:`band_refit` (the keywords are its), and where its model lies on the filament but
    alpha is determined only loosely (the interval test failed), once more with the camera's
    perspective (H) free, about the photo's centre with the given scale held at the clamp, as the
    point fit's perspective refit: (T) carries no perspective, and a pitched camera's misfit is
    correlated along the filament (the block jackknife's +-12 % on n = 4 at alpha = 30 under a
    2 % pitch, where the perspective's fit gives -0.5 / -0.7 % on two held-out photos)."""
    prm = prm if prm is not None else BandParams()
    say_ = say if say is not None else (lambda msg: None)
    bf = band_refit(image, models, alpha0, placement, k, width_px, prm=prm, say=say, **kw)
    if bf.ok or bf.placement is None or not math.isfinite(bf.alpha) or not bf.support >= prm.min_support:
        return bf
    h, w = image.shape[:2]
    pm = bf.placement.to_image(bf.model.m)
    persp = (((w - 1) / 2.0, -(h - 1) / 2.0), 0.5 * float(np.max(pm.max(axis=0) - pm.min(axis=0))),
             tuple(bf.placement.c_up))
    say_(f"{bf.message}: once more with the camera's perspective free")
    kw["points_px"] = pm
    bp = band_refit(image, models, bf.alpha, bf.placement, k, width_px, prm=prm, say=say, perspective=persp, **kw)
    if not bp.ok:
        say_(f"with the perspective: {bp.message}")
        return bf
    return dataclasses.replace(bp, alpha_start=float(alpha0))  # where the search started, not the plain fit


def band_refit(image, models, alpha0, placement, k, width_px, *, points_px, sleeve_px=None, clamp_box=None,
               alpha_range=None, perspective=None, prm: BandParams | None = None, say=None) -> BandFit:
    """The band fit on the photo ``image`` (read_photo's array; see the module's docstring) of
    the piece whose PieceModels are ``models``, from ``alpha0`` and ``placement`` (scale fixed at
    ``k`` px per L). ``width_px`` the tube's width to start from, ``points_px`` the extracted
    centreline (the filament's colour is measured there), ``sleeve_px`` the sleeve's box (its pixels are left out),
    ``clamp_box`` ((x, y) y-up, half width) the clamp is held in, or None; ``alpha_range`` (lo,
    hi) alpha is held in, within the piece's (None: the piece's); ``perspective`` (centre y-up
    px, half extent px, anchor y-up px) frees the pitched camera's homography (H) of
    drod.fit.problem.PlacementProblem about that centre, its scale held at the anchor (the
    clamp), as the point fit's perspective refit does (None: a square camera). Never raises on
    a failed fit: ``ok`` False and ``message`` say why."""
    from scipy import ndimage as ndi
    from scipy.optimize import least_squares
    from scipy.special import ndtr
    from scipy.stats import t as student_t

    from drod.fit.fit import FitParams, Placement
    from drod.fit.problem import ModelFailure, PlacementProblem

    prm = prm if prm is not None else BandParams()
    say = say if say is not None else (lambda msg: None)
    fprm = FitParams()
    h, w = image.shape[:2]
    alpha0 = float(alpha0)
    ipiece = int(models.piece.index)
    pl = placement
    w0 = float(width_px)
    f = max(1, int(math.floor(w0 / prm.target_width_px)))
    mdl = models.get(alpha0)
    if mdl is None:
        return BandFit(False, f"no stable state of piece {ipiece} at alpha = {alpha0:.4g}", alpha_start=alpha0)
    p0 = pl.to_image(mdl.m)
    pad = (prm.margin_widths + 0.5) * w0 + prm.background_widths * w0
    x0, y0 = (max(0, int(math.floor(v - pad))) for v in p0.min(axis=0))
    x1, y1 = int(min(w, math.ceil(p0[:, 0].max() + pad))), int(min(h, math.ceil(p0[:, 1].max() + pad)))
    if x1 - x0 < 4 * f or y1 - y0 < 4 * f:
        return BandFit(False, "the model lies outside the photo", alpha_start=alpha0)
    # whole blocks only (to_float drops a partial last block)
    x1, y1 = x0 + (x1 - x0) // f * f, y0 + (y1 - y0) // f * f
    c = _coverage(image, (x0, y0, x1, y1), f, w0, prm, points_px)
    if c is None:
        return BandFit(False, "the filament's colour could not be measured", alpha_start=alpha0)
    hh, ww = c.shape
    jj, ii = np.meshgrid(np.arange(ww), np.arange(hh))
    # block centres in full-resolution pixels, y up (drod.fit's frame)
    px = x0 + (jj.ravel() + 0.5) * f - 0.5
    py = y0 + (ii.ravel() + 0.5) * f - 0.5
    cv = c.ravel()
    keep_all = _visible(np.stack([px, py], axis=1), sleeve_px, (h, w), 0.5 * w0)
    allp = np.stack([px, -py], axis=1)
    sigma = pl.sigma
    # x = [alpha, phi, cx, cy, (g_x, g_y,) w, e, A]: P geometric parameters, then the tube's
    P = 4 if perspective is None else 6
    gmax = fprm.max_perspective
    x = np.array([alpha0, pl.phi, pl.c_up[0], pl.c_up[1]] + [0.0] * (P - 4) + [w0, max(0.35 * f, 0.7), 1.0])
    rot = math.radians(fprm.max_rotation_deg)
    a_lo, a_hi = (models.lo, models.hi) if alpha_range is None else \
        (max(models.lo, float(alpha_range[0])), min(models.hi, float(alpha_range[1])))
    lo = [a_lo, -rot, -np.inf, -np.inf] + [-gmax] * (P - 4) + [0.3 * w0, 0.2, 0.2]
    hi = [a_hi, rot, np.inf, np.inf] + [gmax] * (P - 4) + [3.0 * w0, 3.0 * w0, 3.0]
    if clamp_box is not None:
        (bx, by), half = clamp_box
        lo[2:4], hi[2:4] = [bx - half, by - half], [bx + half, by + half]
    lo, hi = np.array(lo), np.array(hi)

    def region(x, margin):
        prob = PlacementProblem(allp[keep_all], sigma, models=models, k_guess=k, k=k, perspective=perspective)
        r, _, _, _ = prob.evaluate(x[:P])
        sel = np.flatnonzero(keep_all)[np.abs(r) <= 0.5 * x[P] + margin * w0]
        if sel.size > prm.max_pixels:
            sel = sel[:: int(math.ceil(sel.size / prm.max_pixels))]
        return sel

    state = {}

    def evaluate(x, sel_prob, y):
        key = tuple(x)
        if state.get("key") == key:
            return state["val"]
        r, J, sfoot, _ = sel_prob.evaluate(x[:P])
        d = np.abs(r)
        wd, e, amp = x[P], x[P + 1], x[P + 2]
        z = (0.5 * wd - d) / e
        Phi = ndtr(z)
        phi = np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
        res = amp * Phi - y
        g = amp * phi / e
        jac = np.empty((d.size, P + 3))
        jac[:, :P] = -(g * np.sign(r))[:, None] * J
        jac[:, P] = 0.5 * g
        jac[:, P + 1] = -g * z
        jac[:, P + 2] = Phi
        state["key"], state["val"] = key, (res, jac, sfoot)
        return res, jac, sfoot

    sol = None
    try:
        for k_pass in range(prm.passes):
            sel = region(x, prm.margin_widths if k_pass == 0 else prm.margin_widths_final)
            if sel.size < 50:
                return BandFit(False, "too few pixels around the model", alpha_start=alpha0, factor=f)
            sp = PlacementProblem(allp[sel], sigma, models=models, k_guess=k, k=k, perspective=perspective)
            # clutter and highlights beyond the tube's own coverage range are not the tube
            y = np.clip(cv[sel], -0.5, 1.5)
            state.clear()
            sol = least_squares(lambda x: evaluate(x, sp, y)[0], np.clip(x, lo, hi),
                                jac=lambda x: evaluate(x, sp, y)[1], bounds=(lo, hi), x_scale="jac",
                                method="trf", max_nfev=prm.max_nfev)
            moved = abs(sol.x[0] - x[0]) / max(abs(x[0]), 1e-9)
            x = sol.x
            say(f"band fit pass {k_pass + 1}: {sel.size} px at 1/{f}, alpha = {x[0]:.6g}, width {x[P]:.3g} px, "
                f"edge {x[P + 1]:.2g} px, rms {math.sqrt(2 * sol.cost / sel.size):.3g}")
            if k_pass > 0 and moved < 1e-5:
                break
    except ModelFailure as exc:
        return BandFit(False, f"the band fit left the piece's solutions ({exc})", alpha_start=alpha0, factor=f)
    if sol is None or sol.status <= 0:
        return BandFit(False, f"the band fit did not converge ({'' if sol is None else sol.message})",
                       alpha_start=alpha0, factor=f)
    res, jac, sfoot = evaluate(x, sp, y)
    alpha, phi, cx, cy = (float(v) for v in x[:4])
    g = (float(x[4]), float(x[5])) if P == 6 else None
    wd, e, amp = (float(v) for v in x[P:])
    span = hi[0] - lo[0]
    if not (lo[0] + 1e-6 * span < alpha < hi[0] - 1e-6 * span):
        return BandFit(False, f"the band fit runs into the end of piece {ipiece}"
                              + ("" if alpha_range is None else " or of the alpha range searched")
                              + f" (alpha = {alpha:.4g})",
                       alpha_start=alpha0, factor=f)
    if not (lo[P] * (1 + 1e-6) < wd < hi[P] * (1 - 1e-6)):
        return BandFit(False, f"the band fit's tube width ({wd:.3g} px) runs into its bound", alpha_start=alpha0,
                       factor=f)
    placement = Placement(phi=phi, c_up=(cx, cy), k=float(k), sigma=sigma, clamp_first=pl.clamp_first)
    m_fit = models.get(alpha)
    # support: the model lies on the filament along its visible length
    pm = placement.to_image(m_fit.m)
    if g is not None:  # the model as the pitched camera saw it
        up = uncorrected(np.stack([pm[:, 0], -pm[:, 1]], axis=1), perspective, g)
        pm = np.stack([up[:, 0], -up[:, 1]], axis=1)
    vis = _visible(pm, sleeve_px, (h, w), 0.5 * wd)
    qm = (pm - [x0, y0] + 0.5) / f - 0.5
    cm = ndi.map_coordinates(c, [qm[:, 1], qm[:, 0]], order=1, mode="constant", cval=0.0)
    support = float(np.mean(cm[vis] > 0.5 * amp)) if np.any(vis) else 0.0
    # the linearised block jackknife along the model's arclength
    B = int(prm.blocks)
    blk = np.minimum((sfoot * B).astype(int), B - 1)
    A = jac.T @ jac
    gvec = jac.T @ res
    alphas = []
    for b in range(B):
        m = blk == b
        if m.sum() < 10:
            continue
        Jb = jac[m]
        try:
            step = np.linalg.solve(A - Jb.T @ Jb, Jb.T @ res[m] - gvec)
        except np.linalg.LinAlgError:
            continue
        alphas.append(alpha + step[0])
    alphas = np.array(alphas)
    if alphas.size >= 3:
        sd = math.sqrt((alphas.size - 1) / alphas.size * float(np.sum((alphas - alphas.mean()) ** 2)))
        half = float(student_t.ppf(0.975, alphas.size - 1)) * sd
    else:
        sd, half = math.nan, math.nan
    interval = (max(alpha - half, lo[0]), min(alpha + half, hi[0])) if math.isfinite(half) else (lo[0], hi[0])
    rms = math.sqrt(float(res @ res) / res.size)
    out = dict(alpha=alpha, alpha_interval=interval, placement=placement, solution=m_fit.sol, width_px=wd,
               edge_px=e, amplitude=amp, rms=rms, pixels=int(res.size), factor=f, support=support,
               jackknife_sd=sd, alpha_start=alpha0, model=m_fit, piece=ipiece, perspective_g=g)
    if not math.isfinite(half) or half > prm.max_interval_fraction * alpha:
        carries = "neither perspective nor shading" if g is None else "no shading"
        return BandFit(False, f"the band determines alpha only to +-{100 * half / alpha:.2g} % (the band fit, "
                              f"which carries {carries}, is trusted to "
                              f"+-{100 * prm.max_interval_fraction:g} %)", **out)
    if support < prm.min_support:
        return BandFit(False, f"the band fit's model lies on the filament along only {100 * support:.0f} % of its "
                              f"visible length (at least {100 * prm.min_support:.0f} % needed)", **out)
    camera = ""
    if g is not None:  # the camera's own pitch / yaw: its scale at the photo's top / right edge against the centre
        (c0, c1), hp = perspective[:2]
        cam = (-100 * g[1] * (-c1 + 0.5) / hp, -100 * g[0] * (c0 + 0.5) / hp)
        out["camera_percent"] = cam
        camera = f", the camera's perspective fitted (scale {cam[0]:+.2g} % / {cam[1]:+.2g} % at the photo's top / right edge)"
    return BandFit(True, f"band fit: alpha = {alpha:.6g} [{interval[0]:.5g}, {interval[1]:.5g}] from {res.size} px "
                         f"(from {alpha0:.6g}), tube {wd:.3g} px wide{camera}", **out)

