"""A series of photos (or digitised centrelines) of one material -> one Young's modulus.

The seed: "this experiment can be performed for different values of n, and Young's modulus can
be calculated. If the Young's modulus remains approximately the same, it implies that the
experiment has been performed correctly. Moreover, this data can also be used to quantify the
experimental error." Each photo is fitted (:func:`drod.fit.fit_centreline`) and gives E_i with
its 95 % interval (:func:`drod.fit.young_modulus`); the photos are combined and tested against
one E.

Errors, per photo i (relative 95 % half-widths, as young_modulus): alpha's interval, below and
above (up_a = alpha / alpha_lo - 1 raises E, dn_a = 1 - alpha / alpha_hi lowers it), the length
3 tol_L / L and the diameter 2 tol_d / d; the density is taken as exact. The length is measured
per photo (independent errors). The diameter is the material's: when every photo gives the same
d and tol_d its error moves every E_i together, so it is left out of the weights and of the
chi-square and added once to the joint interval; when the photos give different d, it is
counted per photo like the length.

Asymmetric intervals -> weights: sigma_i(up) = E_i sqrt(up_a^2 + dl^2 [+ dd^2]) / 1.96, likewise
down; the weight is 1 / sigma_i^2 with sigma_i the mean of the two sides (the side that matters
is not known before the joint value is); the chi-square takes for each photo the side facing
the joint value (Barlow, "Asymmetric errors", PHYSTAT 2003, the simplest of his recipes):

    E_J = sum w_i E_i / sum w_i,   sigma_J^2 = 1 / sum w_i (+ the common diameter term)
    chi^2 = sum ((E_i - E_J) / sigma_i(side))^2,   dof = N - 1,   p = P(chi^2_dof > chi^2)

Where p < 0.05, the photo that stands out is the one with the largest leave-one-out pull
(E_i - E_J(-i)) / sqrt(sigma_i(side)^2 + sigma_J(-i)^2), in sigma.

TOML (paths relative to the TOML file; lengths in mm, density in kg/m^3)::

    density = 1240            # for every photo; a photo may override it
    length_tol_mm = 1.0       # optional (default 1 mm), also per photo
    diameter_tol_mm = 0.02    # optional (default 0.02 mm), also per photo

    [[photo]]
    file = "n2.jpg"           # .jpg/.jpeg/.png photo or .csv centreline (header x,y)
    n = 2
    length_mm = 600
    diameter_mm = 1.75
    mm_per_px = 0.25          # optional: with length_mm it fixes the model's size, else fitted
    name = "n2"               # optional, default the file's stem; unique

Each photo's result is written as obtained (``photos/<name>.json``, with a fingerprint of what
the fit depends on: the input file's bytes, n, the fixed scale, the drod version); a series run
again in the same directory reuses every photo whose fingerprint matches, so an interrupted
series resumes without refitting done photos.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from pathlib import Path
from typing import Callable

__all__ = ["SeriesPhoto", "Series", "load_series", "fit_series", "combine_series", "SERIES_STATUSES"]

# statuses of a photo in series.json ("fitted" / "interval_flagged" are the fit's successes,
# FIT_STATUSES, and a failed photo carries the fit's failure status) and of the series
SERIES_STATUSES = {
    "consistent": "every photo fitted; chi-square p >= 0.05: the photos agree with one E",
    "inconsistent": "chi-square p < 0.05: the photos do not agree with one E (the outlier is named)",
    "incomplete": "some photos failed to fit (listed); the joint E is of the others",
    "single": "one photo fitted: its E, no consistency test",
    "failed": "no photo fitted",
}

# two-sided 95 % point of the normal distribution: the intervals are 95 %
_Z95 = 1.959963984540054
_DEFAULT_TOL_L = 1.0   # mm: a tape measure (drod fit's --length-tol-mm default)
_DEFAULT_TOL_D = 0.02  # mm: a 1.75 mm filament's usual tolerance (drod fit's --diameter-tol-mm)
_KEYS = {"file", "n", "length_mm", "diameter_mm", "mm_per_px", "density", "length_tol_mm", "diameter_tol_mm",
         "name"}
_TOP_KEYS = {"density", "length_tol_mm", "diameter_tol_mm", "photo"}


@dataclasses.dataclass(frozen=True)
class SeriesPhoto:
    """One photo of a series: ``path`` (absolute), windings ``n``, ``length_mm``,
    ``diameter_mm``, ``density`` (kg/m^3), ``mm_per_px`` (None: the scale is fitted), the 95 %
    tolerances of L and d (mm)."""

    name: str
    path: Path
    n: float
    length_mm: float
    diameter_mm: float
    density: float
    mm_per_px: float | None
    length_tol_mm: float
    diameter_tol_mm: float

    @property
    def k_px_per_length(self) -> float | None:
        return self.length_mm / self.mm_per_px if self.mm_per_px is not None else None


@dataclasses.dataclass(frozen=True)
class Series:
    source: Path
    photos: tuple[SeriesPhoto, ...]


def _number(v, where: str, *, allow_zero: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"{where} must be a number, got {v!r}")
    v = float(v)
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{where} must be a finite number {'>=' if allow_zero else '>'} 0, got {v!r}")
    return v


def load_series(path) -> Series:
    """Read and validate a series TOML (see the module docstring). ValueError, one line naming
    the file and the key, for anything malformed."""
    import tomllib

    path = Path(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ValueError(f"no such series file: {path}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: not valid TOML: {exc}") from None
    unknown = sorted(set(doc) - _TOP_KEYS)
    if unknown:
        raise ValueError(f"{path}: unknown key {unknown[0]!r} (expected {', '.join(sorted(_TOP_KEYS))})")
    photos = doc.get("photo")
    if not isinstance(photos, list) or not photos or not all(isinstance(p, dict) for p in photos):
        raise ValueError(f"{path}: photo: at least one [[photo]] table is needed")
    top = {k: _number(doc[k], f"{path}: {k}", allow_zero=k.endswith("_tol_mm"))
           for k in ("density", "length_tol_mm", "diameter_tol_mm") if k in doc}
    out, names = [], set()
    for i, p in enumerate(photos):
        where = f"{path}: photo[{i}]"
        unknown = sorted(set(p) - _KEYS)
        if unknown:
            raise ValueError(f"{where}.{unknown[0]}: unknown key (expected {', '.join(sorted(_KEYS))})")
        for key in ("file", "n", "length_mm", "diameter_mm"):
            if key not in p:
                raise ValueError(f"{where}.{key}: missing")
        if "density" not in p and "density" not in top:
            raise ValueError(f"{where}.density: missing (give density once at the top or per photo)")
        if not isinstance(p["file"], str) or not p["file"]:
            raise ValueError(f"{where}.file must be a file name, got {p['file']!r}")
        f = (path.parent / p["file"]).resolve()
        if not f.is_file():
            raise ValueError(f"{where}.file: no such file: {f}")
        if f.suffix.lower() not in (".csv", ".jpg", ".jpeg", ".png"):
            raise ValueError(f"{where}.file must be a .csv centreline or a .jpg/.jpeg/.png photo, got {f.name!r}")
        name = p.get("name", f.stem)
        if not isinstance(name, str) or not name or "/" in name or name.startswith("."):
            raise ValueError(f"{where}.name must be a plain name, got {name!r}")
        if name in names:
            raise ValueError(f"{where}.name: {name!r} is used twice (give each photo its own name)")
        names.add(name)
        num = lambda key, **kw: _number(p[key], f"{where}.{key}", **kw)  # noqa: E731
        out.append(SeriesPhoto(
            name=name, path=f, n=num("n"), length_mm=num("length_mm"), diameter_mm=num("diameter_mm"),
            density=num("density") if "density" in p else top["density"],
            mm_per_px=num("mm_per_px") if "mm_per_px" in p else None,
            length_tol_mm=num("length_tol_mm", allow_zero=True) if "length_tol_mm" in p
            else top.get("length_tol_mm", _DEFAULT_TOL_L),
            diameter_tol_mm=num("diameter_tol_mm", allow_zero=True) if "diameter_tol_mm" in p
            else top.get("diameter_tol_mm", _DEFAULT_TOL_D)))
    return Series(source=path, photos=tuple(out))


def _fingerprint(photo: SeriesPhoto) -> str:
    """What the fit of ``photo`` depends on: the input's bytes, n, the fixed scale, drod's
    version (L, d, rho enter only E, which is recomputed from the stored alpha)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        v = version("drod")
    except PackageNotFoundError:
        v = "unknown"
    h = hashlib.sha256(photo.path.read_bytes())
    h.update(json.dumps({"n": photo.n, "k": photo.k_px_per_length, "drod": v}, sort_keys=True).encode())
    return h.hexdigest()


def _fit_photo(photo: SeriesPhoto, log):
    """(FitResult, centreline, alpha source): a CSV by fit_centreline, a photo as `drod fit` fits
    it (drod.fit.photofit: the coverage check, the perspective about the photo's centre, the
    band fit where turns touch)."""
    from drod.fit import fit_centreline, read_centreline_csv

    say = lambda m: log(f"  {photo.name}: {m}")  # noqa: E731
    k = photo.k_px_per_length
    if photo.path.suffix.lower() == ".csv":
        cl = read_centreline_csv(photo.path)
        return fit_centreline(cl, photo.n, k_px_per_length=k, log=say), cl, "centreline"
    try:
        from drod.fit.image import extract_centreline, read_photo
        from drod.fit.photofit import fit_photo
    except ModuleNotFoundError as exc:
        raise ValueError(f"reading photos needs the 'fit' extra ({exc.name} is missing): "
                         "pip install 'drod[fit]'") from None
    image = read_photo(photo.path)
    ext = extract_centreline(image)
    width = photo.diameter_mm / photo.mm_per_px if photo.mm_per_px is not None else None
    pf = fit_photo(image, ext, photo.n, k_px_per_length=k, width_px=width, log=say,
                   reextract=lambda: extract_centreline(image, whole_photo=True))
    return pf.result, pf.result.centreline, "band" if pf.band is not None else "centreline"


def _fit_one(photo: SeriesPhoto, log) -> dict:
    """The fit of one photo as a JSON-able record: status, message, alpha, its interval, the
    stable piece, RMS, pixels per L (E is added by combine_series)."""
    from drod.fit import FitError

    try:
        res, cl, source = _fit_photo(photo, log)
    except FitError as exc:
        return {"status": exc.status, "success": False, "message": exc.message}
    except ValueError as exc:  # the photo front end's refusals (blank, no filament, ...)
        return {"status": "bad_input", "success": False, "message": str(exc)}
    return {"status": res.status, "success": True, "message": res.message, "alpha": res.alpha,
            "alpha_interval": list(res.alpha_interval), "stable_piece": res.piece, "rms_residual_px": res.rms_px,
            "px_per_length": res.placement.k, "scale_fitted": not res.scale_given, "wall_s": res.wall_s,
            "centreline_reordered": bool(getattr(cl, "reordered", False)), "alpha_source": source}


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def fit_series(series: Series, out_dir, *, log: Callable[[str], None] | None = None) -> dict:
    """Fit every photo of ``series`` (reusing ``out_dir/photos/<name>.json`` where its
    fingerprint matches), then :func:`combine_series`. Returns the series.json document (also
    written to ``out_dir/series.json``)."""
    say = log if log is not None else (lambda m: None)
    out = Path(out_dir)
    (out / "photos").mkdir(parents=True, exist_ok=True)
    records = []
    for photo in series.photos:
        store = out / "photos" / f"{photo.name}.json"
        fp = _fingerprint(photo)
        rec = None
        if store.is_file():
            try:
                old = json.loads(store.read_text())
            except (OSError, ValueError):
                old = None
            if isinstance(old, dict) and old.get("fingerprint") == fp:
                rec = old["fit"]
                say(f"{photo.name}: done before ({store}), not refitted")
        if rec is None:
            say(f"{photo.name}: fitting {photo.path.name} (n = {photo.n:g})")
            rec = _fit_one(photo, say)
            _write_atomic(store, json.dumps({"fingerprint": fp, "fit": rec}, indent=2) + "\n")
        records.append(rec)
    doc = combine_series(series, records)
    _write_atomic(out / "series.json", json.dumps(doc, indent=2) + "\n")
    return doc


def _photo_errors(photo: SeriesPhoto, rec: dict, common_d: bool):
    """(E, sigma_up, sigma_down) of one fitted photo (Pa, 1-sigma), the diameter left out when
    it is common to the series."""
    from drod.fit import young_modulus

    ym = young_modulus(rec["alpha"], tuple(rec["alpha_interval"]), length_mm=photo.length_mm,
                       diameter_mm=photo.diameter_mm, density=photo.density, length_tol_mm=photo.length_tol_mm,
                       diameter_tol_mm=photo.diameter_tol_mm)
    E = ym["young_modulus_pa"]
    a, (a_lo, a_hi) = rec["alpha"], rec["alpha_interval"]
    up_a = a / max(a_lo, 1e-300) - 1.0
    dn_a = 1.0 - a / a_hi
    dl = 3.0 * photo.length_tol_mm / photo.length_mm
    dd = 0.0 if common_d else 2.0 * photo.diameter_tol_mm / photo.diameter_mm
    up = E * math.sqrt(up_a ** 2 + dl ** 2 + dd ** 2) / _Z95
    dn = E * math.sqrt(dn_a ** 2 + dl ** 2 + dd ** 2) / _Z95
    return ym, E, up, dn


def _weighted(E, sig):
    w = [1.0 / s ** 2 for s in sig]
    tot = sum(w)
    return sum(wi * e for wi, e in zip(w, E)) / tot, 1.0 / math.sqrt(tot)


def combine_series(series: Series, records: list[dict]) -> dict:
    """series.json from the photos' fit records (see the module docstring for the statistics)."""
    from scipy.stats import chi2 as chi2_dist

    ok = [i for i, r in enumerate(records) if r.get("success")]
    fitted = [series.photos[i] for i in ok]
    common_d = len({(p.diameter_mm, p.diameter_tol_mm) for p in fitted}) == 1 and len(fitted) > 1
    photos_out, E, up, dn = [], [], [], []
    for i, (photo, rec) in enumerate(zip(series.photos, records)):
        entry = {"name": photo.name, "file": os.path.relpath(photo.path, series.source.parent.resolve()), "n": photo.n, "length_mm": photo.length_mm,
                 "diameter_mm": photo.diameter_mm, "density": photo.density, "mm_per_px": photo.mm_per_px,
                 **rec}
        if rec.get("success"):
            ym, e, su, sd = _photo_errors(photo, rec, common_d)
            entry.update({"young_modulus_pa": e, "young_modulus_interval": ym["young_modulus_interval"],
                          "error_budget": ym["error_budget"], "sigma_independent_pa": [sd, su]})
            E.append(e)
            up.append(su)
            dn.append(sd)
        photos_out.append(entry)
    doc = {"source": str(series.source), "photos": photos_out, "statuses": SERIES_STATUSES,
           "weights": "1 / sigma_i^2, sigma_i the mean of the lower and upper 1-sigma errors of E_i from its 95 % "
                      "interval (alpha's interval and the length tolerance, and the diameter's when it differs "
                      "between photos); the chi-square uses the side facing the joint value",
           "diameter_error": "common (added once to the joint interval)" if common_d else "per photo"}
    failed = [series.photos[i].name for i in range(len(records)) if not records[i].get("success")]
    doc["photos_failed"] = failed
    if not E:
        doc.update({"status": "failed", "message": "no photo could be fitted", "joint": None, "consistency": None})
        return doc
    sig = [0.5 * (u + d) for u, d in zip(up, dn)]
    EJ, sJ = _weighted(E, sig)
    dd = 2.0 * fitted[0].diameter_tol_mm / fitted[0].diameter_mm if common_d else 0.0
    s_common = EJ * dd / _Z95
    s_tot = math.hypot(sJ, s_common)
    doc["joint"] = {"young_modulus_pa": EJ, "young_modulus_interval": [EJ - _Z95 * s_tot, EJ + _Z95 * s_tot],
                    "sigma_pa": s_tot, "sigma_independent_pa": sJ, "sigma_common_diameter_pa": s_common,
                    "photos": len(E)}
    if len(E) == 1:
        doc["consistency"] = None
        doc.update({"status": "single" if not failed else "incomplete",
                    "message": f"one photo fitted (E = {EJ / 1e9:.4g} GPa): no consistency test"
                               + (f"; failed: {', '.join(failed)}" if failed else "")})
        return doc
    side = [u if EJ > e else d for e, u, d in zip(E, up, dn)]
    chi2 = float(sum(((e - EJ) / s) ** 2 for e, s in zip(E, side)))
    dof = len(E) - 1
    p = float(chi2_dist.sf(chi2, dof))
    pulls = []
    for j in range(len(E)):
        rest = [k for k in range(len(E)) if k != j]
        Ej, sj = _weighted([E[k] for k in rest], [sig[k] for k in rest])
        s_side = up[j] if Ej > E[j] else dn[j]
        pulls.append((E[j] - Ej) / math.hypot(s_side, sj))
    for j, i in enumerate(ok):
        photos_out[i]["pull_sigma"] = pulls[j]
    worst = max(range(len(E)), key=lambda j: abs(pulls[j]))
    cons = {"chi2": chi2, "dof": dof, "p_value": p, "consistent": p >= 0.05,
            "outlier": None if p >= 0.05 else {"name": fitted[worst].name, "pull_sigma": pulls[worst],
                                               "young_modulus_pa": E[worst]}}
    doc["consistency"] = cons
    if failed:
        status = "incomplete"
    else:
        status = "consistent" if p >= 0.05 else "inconsistent"
    msg = (f"E = {EJ / 1e9:.4g} GPa (95 % [{(EJ - _Z95 * s_tot) / 1e9:.4g}, {(EJ + _Z95 * s_tot) / 1e9:.4g}]) from "
           f"{len(E)} photos; chi2 = {chi2:.3g} for {dof} dof, p = {p:.3g}")
    if p < 0.05:
        msg += f": inconsistent, {fitted[worst].name} stands out by {pulls[worst]:+.1f} sigma"
    if failed:
        msg += f"; failed: {', '.join(failed)}"
    doc.update({"status": status, "message": msg})
    return doc
