"""A photo's fit, from its extraction: the one driver `drod fit` and `drod fit-series` share.

After :func:`drod.fit.image.extract_centreline`: the coverage check (with the scale given, a
centreline covering too little of the filament's length is refused), the point fit
(:func:`drod.fit.fit_centreline`, its perspective about the photo's centre), and, where the fitted
model's turns lie against one another, the band fit (:mod:`drod.fit.band`) in its place. Where
the centreline fits no equilibrium but the extraction kept stretches only for lying near the
clamp's chain (a cable's end, the frame's edge), the chain alone is fitted. Where the extraction
fails or the centreline's fit is still refused and the scale is given, the coil search
(:mod:`drod.fit.coil`: touching turns found in the photo itself) is tried before the refusal stands.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from drod.blas import blas_threads

__all__ = ["MIN_PHOTO_COVERAGE", "PhotoFit", "PhotoFitRefused", "fit_photo"]

# with the scale given, the centreline found must cover at least this share of L / mm-per-px:
# turns lying on one another (n = 3 at alpha = 10 is three nearly equal circles, seen as one),
# or a filament mostly hidden or lost, let the model be placed on the part seen in many ways,
# and the interval would not say so (hard23 of the hard benchmark: 25 % covered, alpha 3.4 for
# 10 with [1.7, 5.9]); refused unless the band fit takes over. The hard benchmark's good fits
# cover 51-100 %, the seed's coil with its crossings cut 63-70 %
MIN_PHOTO_COVERAGE = 0.35


class PhotoFitRefused(ValueError):
    """A photo the fit refuses: ``message`` (one sentence) and a ``hint`` for the user, or None.
    ``short``: refused for a centreline covering too little of the filament (fit_photo then
    looks once more over the whole photo). The caller adds where the extraction's diagnostics
    are."""

    def __init__(self, message: str, hint: str | None = None, *, short: bool = False):
        super().__init__(message)
        self.message, self.hint, self.short = message, hint, short


@dataclasses.dataclass(frozen=True, eq=False)
class PhotoFit:
    """:func:`fit_photo`'s outcome: the FitResult (the band fit's alpha, placement and interval
    where it took over), the BandFit or None, and the share of the model's visible length its
    turns touch along (None when not measured: no scale given, or no width)."""

    result: object
    band: object = None
    touching: float | None = None
    # where the band fit started: "centreline" (the point fit's) or "coil search"; None without one
    start: str | None = None
    # stretches of the extraction left out of the fit (_fit_clamp_chain): 0 when all were fitted
    left_out: int = 0
    # the extraction fitted where fit_photo's second look (``reextract``) replaced the one given
    extracted: object = None


def fit_photo(image, extracted, n, *, k_px_per_length=None, width_px=None, clamp_px=None, log=None,
              reextract=None) -> PhotoFit:
    """Fit the photo ``image`` (read_photo's array) from its ``extracted`` (ExtractedCentreline).
    ``k_px_per_length`` the fixed scale (px per L) or None, ``width_px`` the filament's width in
    px when known (diameter / scale; else the extraction's is used), ``clamp_px`` the user's
    clamp pixel or None. Where the extraction failed, or its centreline's fit is refused, and the
    scale is given, the coil search (:func:`fit_coil`) is tried before the refusal stands.
    ``reextract``: a callable giving the photo's extraction over the whole photo
    (extract_centreline's ``whole_photo``), tried where the centreline found covers too little
    of the filament and nothing else fits: the first look's box is cut around what the preview
    found, and a filament faint at the preview's scale can lie mostly outside it; the fit then
    says so and ``PhotoFit.extracted`` holds that extraction.
    Raises :class:`PhotoFitRefused` (a ValueError) for a refusal of the photo (the extraction's
    own message where it failed), FitRefused / FitFailed as :func:`drod.fit.fit_centreline` does."""
    # the band fit's and the coil search's dense solves (the model's Newton and tangent, ~100-300
    # wide) on one BLAS thread, as fit_centreline's (drod.blas): two threads took 16 ms a solve
    # against 0.34 ms at 145 unknowns on this machine under load, a held-out coil's fit 22 s
    # against 8.7 s
    from drod.fit.photo import composite

    # transparent pixels over the colour the extraction composited them over, for every crop
    # and scale the band fit and the coil search take
    image = composite(image, getattr(extracted, "fill", None))
    with blas_threads(1):
        return _fit_photo(image, extracted, n, k_px_per_length=k_px_per_length, width_px=width_px,
                          clamp_px=clamp_px, log=log, reextract=reextract)


def _fit_photo(image, extracted, n, *, k_px_per_length, width_px, clamp_px, log, reextract=None) -> PhotoFit:
    from drod.fit import FitRefused

    kw = dict(k_px_per_length=k_px_per_length, width_px=width_px, clamp_px=clamp_px, log=log)
    if not extracted.success:
        pf = fit_coil(image, extracted, n, **kw)
        if pf is None:
            raise PhotoFitRefused(extracted.message)
        return pf
    try:
        return _fit_centreline_photo(image, extracted, n, **kw)
    except (PhotoFitRefused, FitRefused) as exc:
        pf = _fit_clamp_chain(image, extracted, n, exc, **kw)
        if pf is not None:
            return pf
        # the coil search runs even where a band fit was refused: from its own start (no
        # rotation, alpha on its grid, held among the crowded alphas) the band fit can land
        # where the point fit's start did not (held5 fresh34 once its clamp was right: 68 % on
        # the filament from the point fit's start, fitted from the search's, -0.24 %); the
        # repeat costs ~3-5 s since the fits run on one BLAS thread
        pf = fit_coil(image, extracted, n, **kw)
        if pf is not None:
            return pf
        if isinstance(exc, PhotoFitRefused) and exc.short and reextract is not None:
            # the first look's box is cut around what the preview found: a filament faint at the
            # preview's scale (a black tube on a dark board, held-out: 24 % of L in the box, 93 %
            # over the whole photo) is looked for once more over the whole photo
            again = reextract()
            # ... and refitted only where it covers enough: a look that is longer but still
            # short would be refused the same way, after the same fits again (a held-out RGBA
            # twin whose background remover kept 5 % of the tube: 7 s more, 34 s in all)
            k = kw["k_px_per_length"]
            if again is not None and again.success and \
                    again.centreline.path_length > extracted.centreline.path_length and \
                    (k is None or again.centreline.path_length / k >= MIN_PHOTO_COVERAGE):
                if log is not None:
                    log(f"{exc}: looked for over the whole photo, {again.message}")
                pf = _fit_photo(image, again, n, **kw)
                return dataclasses.replace(pf, extracted=again)
        raise


def _fit_clamp_chain(image, extracted, n, refused, **kw) -> PhotoFit | None:
    """The fit of the clamp's own chain (``extracted.chained`` of its stretches) alone, where the
    point fit of the whole centreline was refused as fitting no equilibrium and the extraction
    also kept stretches only for lying near that chain (within ImageParams.max_gap_widths: 40
    widths): a cable's end beside the filament and the frame's edge below its tip, a held-out
    photo's 57 % of the points, outvote the filament in the fit's robust search. The same fit
    and tests (coverage of L, inliers, touching turns) on the chain alone; None when there is
    nothing left out or that fit is refused too, or fails to converge (the first refusal then
    stands: a held-out n = 3 coil's chain alone, one stretch, ran past the search window to
    alpha = 1918 on piece 2 and did not converge, which made a clean refusal a failed fit). The
    chain is fitted within the whole centreline's first search window."""
    from drod.fit import FitFailed, FitRefused
    from drod.fit.fit import Centreline

    if not (isinstance(refused, FitRefused) and refused.status == "no_equilibrium"):
        return None
    m = extracted.chained
    if not 0 < m < len(extracted.kept):
        return None
    say = kw["log"] if kw.get("log") is not None else (lambda msg: None)
    kept = extracted.kept[:m]
    left = extracted.kept[m:]
    away = sum(float(np.hypot(*np.diff(p.points, axis=0).T).sum()) for p in left)
    say(f"the centreline's fit was refused: once more on the clamp's own chain, without the {len(left)} "
        f"stretches ({away:.0f} px) kept only for lying near it")
    sub = dataclasses.replace(extracted, kept=kept, chained=m,
                              centreline=Centreline.from_stretches([p.points for p in kept], extracted.diameter_px),
                              rejected=list(extracted.rejected) + [dataclasses.replace(p, reason=_LEFT_OUT) for p in left])
    # ... over the whole centreline's first window, not beyond: the chain is asked what the whole
    # centreline was (that coil's chain ran on to extend the branch twice, 15 s)
    from drod.fit.fit import FitParams, first_window

    within = dataclasses.replace(FitParams(), alpha_cap=first_window(n))
    try:
        pf = _fit_centreline_photo(image, sub, n, params=within, **kw)
    except (PhotoFitRefused, FitRefused) as exc:
        say(f"  refused as well: {exc}")
        return None
    except FitFailed as exc:
        say(f"  failed: {exc}")
        return None
    return dataclasses.replace(pf, left_out=len(left))


_LEFT_OUT = "near the clamp's chain, left out of the fit (the whole centreline fits no equilibrium)"


def _fit_centreline_photo(image, extracted, n, *, k_px_per_length, width_px, clamp_px, log, params=None) -> PhotoFit:
    """:func:`fit_photo` from the extracted centreline: the coverage check, the point fit (with
    FitParams ``params``; None: the defaults) and, where the model's turns touch, the band fit
    started from it."""
    from drod.fit import FitRefused, fit_centreline

    say = log if log is not None else (lambda msg: None)
    centreline = extracted.centreline
    short = None
    if k_px_per_length is not None:
        covered = centreline.path_length / k_px_per_length
        if covered < MIN_PHOTO_COVERAGE:
            short = PhotoFitRefused(
                f"the centreline found covers only {100 * covered:.0f} % of the filament's length "
                f"({k_px_per_length:.0f} px at the given scale; at least {100 * MIN_PHOTO_COVERAGE:.0f} % needed): "
                "turns lying on one another, or a filament mostly hidden",
                hint="--centreline-out, corrected by hand, can be refitted", short=True)
    principal = ((image.shape[1] - 1) / 2.0, (image.shape[0] - 1) / 2.0)
    try:
        res = fit_centreline(centreline, n, k_px_per_length=k_px_per_length, log=say, clamp_px=clamp_px,
                             uncertainty=short is None, principal_px=principal, params=params)
    except FitRefused:
        if short is not None:
            raise short from None
        raise
    band, touching = None, None
    if k_px_per_length is not None:
        w0 = width_px if width_px is not None else extracted.diameter_px
        res, band, touching = _band_if_touching(res, image, extracted, n, k_px_per_length, w0, say)
    if short is not None and band is None:
        raise short
    return PhotoFit(res, band, touching, "centreline" if band is not None else None)


def _band_if_touching(res, image, extracted, n, k, w0, say):
    """(result, BandFit or None, touching fraction or None): where the point fit's model touches
    itself along more than ``BandParams.crowd_fraction`` of its visible length, the band fit's
    alpha, placement and interval replace the point fit's; a band fit that fails is a refusal
    (the point fit cannot be trusted there either)."""
    from drod.fit.band import BandParams, crowding, refit_result

    bp = BandParams()
    if w0 is None or not (w0 > 0) or not math.isfinite(w0):
        return res, None, None
    s = np.linspace(0.0, 1.0, 2048)
    mdl_m = np.stack([res.solution.x(s), res.solution.y(s)], axis=-1)
    crowd = crowding(res.placement, mdl_m, w0, sleeve_px=extracted.sleeve_px, shape=image.shape[:2], prm=bp)
    if crowd < bp.crowd_fraction:
        return res, None, crowd
    say(f"turns lie against one another along {100 * crowd:.0f} % of the model: fitting the band itself")
    box = None
    if res.clamp_given is not None:
        box = ((res.clamp_given[0], -res.clamp_given[1]), res.clamp_tol_px)
    band = refit_result(image, res, n, k, w0, points_px=extracted.centreline.points, sleeve_px=extracted.sleeve_px,
                        clamp_box=box, prm=bp, say=say)
    if not band.ok:
        raise PhotoFitRefused(f"turns lie against one another along {100 * crowd:.0f} % of the model, where the "
                              f"centreline found is not the filament's, and {band.message}")
    res = _with_band(res, band)
    say(f"  {band.message}")
    return res, band, crowd


def _with_band(res, band):
    """The FitResult ``res`` with the BandFit ``band``'s alpha, placement and interval, every
    centreline point's misfit measured to the band's model (for centreline.csv and the figures)."""
    pl, mdl = band.placement, band.model
    q = pl.to_model(np.asarray(res.centreline.points, float))
    f, _, u, sf = mdl.project(q)
    r = pl.k * np.einsum("ij,ij->i", u, q - f)
    used = np.abs(r) <= 0.5 * band.width_px
    rms = float(np.sqrt(np.mean(r[used] ** 2))) if np.any(used) else float("nan")
    return dataclasses.replace(res, alpha=band.alpha, alpha_interval=band.alpha_interval,
                               interval_at_fold=(False, False), profile_interval=band.alpha_interval,
                               jackknife_sd=band.jackknife_sd, piece=band.piece, placement=pl, solution=mdl.sol,
                               residual_px=r, used=used, s_foot=sf, rms_px=rms, status="fitted",
                               message=band.message, interval_profile=(np.array([band.alpha]), np.array([rms])),
                               systematic=_band_systematic(band))


def _band_systematic(band):
    """fit.json's systematic_residual of a band fit: None for a square camera's, else the
    camera's perspective the band fit freed (drod.fit.band.band_fit), in the point fit's keys."""
    if band.camera_percent is None:
        return None
    pitch, yaw = band.camera_percent
    return {"perspective_fitted": True, "significant": True, "source": "band fit",
            "camera_pitch_percent": pitch, "camera_yaw_percent": yaw,
            "message": f"the band fit needed the camera's perspective (scale {pitch:+.2g} % / {yaw:+.2g} % at the "
                       "photo's top / right edge against its centre) to determine alpha; re-take the photo with "
                       "the camera square to the wall for a better one"}


def fit_coil(image, extracted, n, *, k_px_per_length, width_px=None, clamp_px=None, log=None) -> PhotoFit | None:
    """The coil search (:mod:`drod.fit.coil`) for a photo whose extraction or centreline fit was
    refused: the PhotoFit of its band fit where the search finds a model whose turns lie against
    one another along at least ``BandParams.crowd_fraction`` of it, on the filament and with a
    narrow interval; else None (the refusal stands). ``extracted`` (ExtractedCentreline,
    successful or not) gives the sleeve and the points reported in centreline.csv; the scale
    ``k_px_per_length`` is required (None: None)."""
    import time

    from drod.fit.band import BandParams, crowding
    from drod.fit.coil import coil_search, search_window
    from drod.fit.fit import Centreline, FitResult

    say = log if log is not None else (lambda msg: None)
    t0 = time.perf_counter()
    w0 = width_px if width_px is not None else extracted.diameter_px
    if k_px_per_length is None or w0 is None or not (w0 > 0) or not math.isfinite(w0):
        return None
    centreline = extracted.centreline
    if centreline is None:
        pieces = extracted.kept or extracted.rejected
        if not pieces:
            return None
        centreline = Centreline.from_stretches([p.points for p in pieces], w0)
    say("the centreline's fit was refused: searching the photo for a coil whose turns lie against one another")
    band = coil_search(image, n, k_px_per_length, w0, sleeve_px=extracted.sleeve_px, clamp_px=clamp_px, say=say)
    if band is None:
        return None
    bp = BandParams()
    crowd = crowding(band.placement, band.model.m, w0, sleeve_px=extracted.sleeve_px, shape=image.shape[:2], prm=bp)
    if crowd < bp.crowd_fraction:
        say(f"coil search: its model's turns touch along only {100 * crowd:.0f} % of it: not a coil, not used")
        return None
    nan = math.nan
    base = FitResult(n=float(n), alpha=band.alpha, alpha_interval=band.alpha_interval, interval_at_fold=(False, False),
                     profile_interval=band.alpha_interval, jackknife_sd=band.jackknife_sd, piece=band.piece,
                     placement=band.placement, solution=band.model.sol, centreline=centreline,
                     residual_px=np.zeros(len(centreline.points)), used=np.ones(len(centreline.points), bool),
                     s_foot=np.zeros(len(centreline.points)), rms_px=nan, sigma_px=nan, tau=nan, pieces=[],
                     profile={}, interval_profile=(np.array([band.alpha]), np.array([nan])),
                     profile_threshold_rms_px=nan, alpha_search_max=search_window(n),
                     scale_given=True, wall_s=nan, message=band.message,
                     clamp_given=tuple(clamp_px) if clamp_px is not None else None)
    res = _with_band(base, band)
    res = dataclasses.replace(res, wall_s=time.perf_counter() - t0)
    say(f"  {band.message}")
    return PhotoFit(res, band, crowd, "coil search")
