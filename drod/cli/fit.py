"""``drod fit INPUT --n N [--mm-per-px S] [--length-mm L] [--diameter-mm D] [--density RHO] [--out DIR]
[--filament auto|dark|light] [--clamp X,Y] [--roi X0,Y0,X1,Y1] [--centreline-out FILE.csv]``

Fit the reference model to a photographed filament (INPUT .jpg/.jpeg/.png: any colour, darker or
lighter than its background, the clamp sleeve in view; EXIF orientation honoured, 8/16 bit,
grey/RGB/RGBA) or to a digitised centreline (INPUT .csv with header ``x,y``, image pixels, y down,
in order along the filament; gaps allowed).

Writes DIR (default ``out/fit-<stem>``): fit.json (alpha, its 95 % interval, the stable piece,
placement, scale, residuals, the best fit on every other stable piece and, with L, d and rho,
Young's modulus with its error budget), centreline.csv (x, y, used, residual_px, s), fit.png,
curvature.png and profile.png; for a photo also extraction.png (what the front end found: the
mask, the centreline from the clamp, the rejected pieces, the clamp and the sleeve), written
first and also when the extraction or the fit fails.

Help for a hard photo: ``--clamp X,Y`` (the clamp's pixel: the centreline starts at the end
nearest it, and the fit holds its clamp within max(5 px, the filament's width) of it; the
rotation, the clamp's tangent direction, is fitted there), ``--roi X0,Y0,X1,Y1`` (only this box is searched), ``--filament dark|light`` (the
polarity, instead of trying both), ``--centreline-out FILE.csv`` (the extracted centreline, x,y
pixels, y down: correct it by hand and refit it as INPUT).

Scale: with both ``--mm-per-px`` and ``--length-mm`` the model's size in the image is fixed;
otherwise pixels per L is fitted and reported (``scale_mm_per_px`` = L / fitted size when only L is
given; the filament's length when only the pixel scale is).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import time
from pathlib import Path

from drod.cli.main import number_arg

_PHOTO = (".jpg", ".jpeg", ".png")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("input", metavar="INPUT", help="photo (.jpg/.jpeg/.png) or centreline (.csv, header x,y)")
    parser.add_argument("--n", required=True, metavar="N", help="windings of the rest shape (real > 0)")
    parser.add_argument("--mm-per-px", default=None, metavar="S", help="pixel scale (mm per pixel) at the clamp (where a pitched camera's scale varies across the photo); with --length-mm it fixes the model's size, else that size is fitted")
    parser.add_argument("--length-mm", default=None, metavar="L", help="filament length L from the clamp to the tip (mm)")
    parser.add_argument("--diameter-mm", default=None, metavar="D", help="filament diameter d (mm)")
    parser.add_argument("--density", default=None, metavar="RHO", help="material density (kg/m^3)")
    parser.add_argument("--length-tol-mm", default="1.0", metavar="TL",
                        help="95 %% uncertainty of L for the error budget (default 1 mm: a tape measure)")
    parser.add_argument("--diameter-tol-mm", default="0.02", metavar="TD",
                        help="95 %% uncertainty of d (default 0.02 mm: a 1.75 mm filament's usual tolerance)")
    parser.add_argument("--out", default=None, metavar="DIR", help="output directory (default out/fit-<stem>)")
    parser.add_argument("--filament", default="auto", metavar="auto|dark|light",
                        help="photo: is the filament darker or lighter than its background (default auto: both tried)")
    parser.add_argument("--clamp", default=None, metavar="X,Y",
                        help="the clamp's pixel (x right, y down): the centreline starts at the end nearest it, "
                             "and the fitted clamp stays within a few pixels of it (max(5 px, the filament's width))")
    parser.add_argument("--roi", default=None, metavar="X0,Y0,X1,Y1",
                        help="photo: search only this box (pixels, x right, y down); CSV: keep the points inside")
    parser.add_argument("--centreline-out", default=None, metavar="FILE.csv",
                        help="write the extracted centreline (x,y pixels, y down; drod fit reads it back)")
    parser.add_argument("--quiet", action="store_true", help="print only the result line")
    from drod.cli.outdir import add_force_flag  # --force: replace another run's results in --out

    add_force_flag(parser)


# the top-level packages of the 'fit' extra (and what they pull in): a missing one is an install
# to make, not a bug
_EXTRA_MODULES = ("skimage", "PIL", "scipy", "lazy_loader", "imageio", "tifffile", "networkx")


def _numbers(text, flag: str, count: int, *, allow_negative: bool = False) -> tuple | None:
    """``count`` comma-separated finite numbers for ``flag`` (None stays None); ValueError names
    the flag and the expected form."""
    if text is None:
        return None
    form = {2: "X,Y", 4: "X0,Y0,X1,Y1"}[count]
    parts = str(text).replace(" ", "").split(",")
    try:
        vals = tuple(float(p) for p in parts)
    except ValueError:
        raise ValueError(f"{flag} must be {form} (numbers, pixels), got {text!r}") from None
    if len(vals) != count or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{flag} must be {form} ({count} finite numbers, pixels), got {text!r}")
    if not allow_negative and any(v < 0 for v in vals):
        raise ValueError(f"{flag} must be pixels >= 0, got {text!r}")
    if count == 4 and not (vals[0] < vals[2] and vals[1] < vals[3]):
        raise ValueError(f"{flag} must have X0 < X1 and Y0 < Y1, got {text!r}")
    return vals


def _write_centreline(path: Path, centreline) -> None:
    """x,y pixels (y down) in order from the clamp, with the stretch each point belongs to:
    the CSV format drod fit reads (read_centreline_csv)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "segment"])
        for (x, y), g in zip(centreline.points, centreline.segment):
            w.writerow([repr(float(x)), repr(float(y)), int(g)])


class _Figures:
    """Figures drawn by forked children while the command goes on (extraction.png while the fit
    runs, fit.png beside the other two): the fit runs on one core (one BLAS thread), and the four
    figures take ~1.4 s of a ~7.5 s photo fit (measured: 0.32-0.40 s each at 130 dpi), so the
    machine's second core draws them. Inline where os.fork is missing. :meth:`wait` before
    anything that says the figures were written, and before the command ends however it ends."""

    def __init__(self):
        self.children: dict[int, str] = {}

    def draw(self, name: str, fn) -> None:
        import os
        import sys

        if not hasattr(os, "fork"):
            fn()
            return
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the child: draw, say what failed in one line, and leave without cleanup
            code = 1
            try:
                fn()
                code = 0
            except BaseException as exc:  # noqa: BLE001 - the parent reports it
                print(f"drod: error: writing {name} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            finally:
                sys.stderr.flush()
                os._exit(code)
        self.children[pid] = name

    def wait(self) -> None:
        """Wait for every child; OSError naming the figures that were not written."""
        import errno
        import os

        failed = []
        for pid, name in list(self.children.items()):
            _, status = os.waitpid(pid, 0)
            if os.waitstatus_to_exitcode(status) != 0:
                failed.append(name)
        self.children.clear()
        if failed:
            raise OSError(errno.EIO, f"could not write {', '.join(failed)} (see the line above)")


def run(args) -> int:
    from drod.blas import blas_threads

    # every dense solve of the command (the extraction's, the fits', the figures') on one BLAS
    # thread: at these sizes (~100-300 unknowns) two threads are slower, 50x on this machine
    # under load (drod.blas; drod.fit.photofit.fit_photo)
    figures = _Figures()
    with blas_threads(1):
        try:
            return _run(args, figures)
        finally:
            # a refusal's line names extraction.png: it exists when the line is read
            if figures.children:
                try:
                    figures.wait()
                except OSError as exc:
                    import sys

                    print(f"drod: error: {exc.strerror}", file=sys.stderr)


def _run(args, figures: _Figures) -> int:
    # the whole command's time (drod.cli.main: from the process's start when it is the process)
    t_command = getattr(args, "_started", None) or time.perf_counter()
    n = number_arg(args.n, "--n")
    mm_per_px = number_arg(args.mm_per_px, "--mm-per-px")
    length_mm = number_arg(args.length_mm, "--length-mm")
    diameter_mm = number_arg(args.diameter_mm, "--diameter-mm")
    density = number_arg(args.density, "--density")
    tol_l = number_arg(args.length_tol_mm, "--length-tol-mm", allow_zero=True)
    tol_d = number_arg(args.diameter_tol_mm, "--diameter-tol-mm", allow_zero=True)
    src = Path(args.input)
    if not src.is_file():
        raise ValueError(f"no such input file: {src}")
    suffix = src.suffix.lower()
    if suffix not in _PHOTO + (".csv",):
        raise ValueError(f"INPUT must be a photo ({', '.join(_PHOTO)}) or a .csv centreline, got {src.name!r}")
    filament = str(args.filament).strip().lower()
    if filament not in ("auto", "dark", "light"):
        raise ValueError(f"--filament must be auto, dark or light, got {args.filament!r}")
    clamp = _numbers(args.clamp, "--clamp", 2)
    roi = _numbers(args.roi, "--roi", 4)
    centreline_out = Path(args.centreline_out) if args.centreline_out is not None else None
    if centreline_out is not None and centreline_out.suffix.lower() != ".csv":
        raise ValueError(f"--centreline-out must name a .csv file, got {args.centreline_out!r}")
    out = Path(args.out) if args.out is not None else Path("out") / f"fit-{src.stem}"
    from drod.cli.outdir import claim, run_arguments  # the output directory, before any work (issue 19)

    claim(out, command="fit", arguments={**run_arguments(args), "input": str(src.resolve())}, force=args.force,
          owned=("fit.json", "centreline.csv", "fit.png", "curvature.png", "profile.png", "extraction.png"))
    # the reference branch the fit searches first must be computable: refused now, with what a
    # command-line user can change (not the Python API's ReferenceParams)
    from drod.cli.limits import check_reference, largest_n
    from drod.fit import FitParams
    from drod.reference import default_alpha_max

    def first_window(m):  # the fit's first search window (drod.fit.fit._search)
        return max(FitParams().alpha_floor, 1.25 * default_alpha_max(m))

    check_reference(n, first_window(n), what="the fit's reference branch",
                    fix=f"lower --n (at most {largest_n(first_window):g})")
    say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, flush=True))

    from drod.fit import fit_centreline, read_centreline_csv, young_modulus

    image, extracted, extraction_s = None, None, None
    if suffix == ".csv":
        centreline = _csv_centreline(read_centreline_csv(src), clamp=clamp, roi=roi)
    else:
        image, extracted = _extract_photo(src, out, filament=filament, clamp=clamp, roi=roi, say=say,
                                          figures=figures)
        extraction_s = time.perf_counter() - t_command
        centreline = extracted.centreline
        say(f"{src.name}: {extracted.message}" + (", sleeve found" if extracted.sleeve_px is not None else "")
            + f"; drawing {out}/extraction.png ({extraction_s:.1f} s)")
    if centreline_out is not None and centreline is not None:
        _write_centreline(centreline_out, centreline)

    k_fixed = length_mm / mm_per_px if (length_mm is not None and mm_per_px is not None) else None
    band, crowd, band_start, left_out, second_look = None, None, None, 0, False
    try:
        if extracted is None:
            res = fit_centreline(centreline, n, k_px_per_length=k_fixed, log=say, clamp_px=clamp)
        else:
            from drod.fit.photofit import fit_photo

            width = diameter_mm / mm_per_px if (diameter_mm is not None and mm_per_px is not None) else None
            from drod.fit.image import extract_centreline

            def reextract():  # the whole photo at the working scale (fit_photo's second look)
                return extract_centreline(image, filament=filament, clamp=clamp, roi=roi, whole_photo=True)

            pf = fit_photo(image, extracted, n, k_px_per_length=k_fixed, width_px=width, clamp_px=clamp, log=say,
                           reextract=reextract)
            res, band, crowd, band_start, left_out = pf.result, pf.band, pf.touching, pf.start, pf.left_out
            centreline = res.centreline  # the coil search's (drod.fit.photofit.fit_coil) where it took over
            if pf.extracted is not None:  # the second look's: extraction.png redrawn from it
                extracted, second_look = pf.extracted, True
                figures.wait()  # the first drawing's child, before a second one writes the file
                _draw_extraction(extracted, out, image, figures)
                if centreline_out is not None:
                    _write_centreline(centreline_out, extracted.centreline)
    except RuntimeError as exc:  # the reference did not converge: a solver failure, not bad input
        import sys

        print(f"drod: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:  # fits no equilibrium: point a photo's user at what was extracted
        if extracted is None:
            raise
        if not extracted.success:  # the extraction's own failure (the coil search found nothing either)
            raise ValueError(f"{extracted.message} (see {out / 'extraction.png'})") from None
        hint = getattr(exc, "hint", None)
        raise ValueError(f"{exc} (the extraction is in {out / 'extraction.png'}" + (f"; {hint}" if hint else "")
                         + ")") from None

    k = res.placement.k
    scale = mm_per_px if mm_per_px is not None else (length_mm / k if length_mm is not None else None)
    length = length_mm if length_mm is not None else (k * mm_per_px if mm_per_px is not None else None)
    mm = (lambda px: px * scale) if scale is not None else (lambda px: None)
    data = {
        "input": str(src),
        "n": n,
        "alpha": res.alpha,
        "alpha_interval": list(res.alpha_interval),
        "alpha_interval_reaches_fold": list(res.interval_at_fold),
        "alpha_interval_profile": list(res.profile_interval),
        "alpha_jackknife_sd": res.jackknife_sd,
        "stable_piece": res.piece,
        "rms_residual_mm": mm(res.rms_px),
        "rms_residual_px": res.rms_px,
        "rotation_deg": res.rotation_deg,
        "clamp_px": list(res.placement.clamp_px),
        "clamp_given_px": list(res.clamp_given) if res.clamp_given is not None else None,
        "clamp_tol_px": res.clamp_tol_px,
        "clamped_end": "first" if res.placement.clamp_first else "last",
        "mirrored": res.placement.sigma < 0,
        "scale_mm_per_px": scale,
        "scale_source": "given" if mm_per_px is not None else ("fitted" if scale is not None else None),
        "px_per_length": k,
        "length_mm": length,
        "length_source": "given" if length_mm is not None else ("fitted" if length is not None else None),
        "points_used": res.points_used,
        "points_rejected": res.points_rejected,
        "residual_autocorrelation_tau": res.tau,
        "effective_points": res.effective_points,
        "interval_dof": res.interval_dof,
        "alpha_search_max": res.alpha_search_max,
        "other_pieces": [
            {"stable_piece": p.piece, "alpha": p.alpha, "alpha_range": list(p.alpha_range),
             "rms_residual_px": p.rms_px, "rms_residual_mm": mm(p.rms_px), "at_end_of_piece": p.at_bound}
            for p in res.pieces if p.piece != res.piece],
        "wall_s": res.wall_s,
    }
    if extracted is not None:
        data["diameter_px"] = extracted.diameter_px
        data["diameter_mm_measured"] = mm(extracted.diameter_px)
        data["sleeve_px"] = extracted.sleeve_px
        data["extraction"] = {"status": extracted.status, "polarity": extracted.polarity,
                              "clamp_px": list(extracted.clamp_px) if extracted.clamp_px else None,
                              "clamp_source": extracted.clamp_source, "scale_factor": extracted.factor,
                              "pieces_kept": len(extracted.kept), "pieces_rejected": len(extracted.rejected),
                              "wall_s": extraction_s,
                              # the fit's second look over the whole photo (fit_photo's reextract)
                              "whole_photo": second_look}
    # --- fitdriver: the fit's status, the systematic residual (perspective) and the neighbouring n
    data["status"], data["message"] = res.status, res.message
    data["systematic_residual"] = res.systematic
    data["centreline_reordered"] = bool(getattr(centreline, "reordered", False))
    # turns lying against one another: the share of the model's visible length touching another
    # part of it, and the band fit that then gives alpha (drod.fit.band), else None
    data["touching_fraction"] = crowd
    data["band_fit"] = band.to_json() if band is not None else None
    data["alpha_source"] = "band" if band is not None else "centreline"
    # where the band fit started: the centreline's fit, or the coil search (its refusal, or the
    # extraction's failure, taken over: drod.fit.coil)
    data["band_start"] = band_start
    # stretches the extraction kept only for lying near the clamp's chain, left out of the fit
    # where the whole centreline fitted no equilibrium (drod.fit.photofit._fit_clamp_chain)
    data["stretches_left_out"] = left_out
    neighbours = None
    if k_fixed is None:  # with the scale fitted a wrong n still finds a plausible alpha
        from drod.fit import neighbour_n

        neighbours = neighbour_n(centreline, res, log=say)
        data["neighbour_n"] = neighbours.to_json()
    # --- end fitdriver
    if length_mm is not None and diameter_mm is not None and density is not None:
        data.update(young_modulus(res.alpha, res.alpha_interval, length_mm=length_mm, diameter_mm=diameter_mm,
                                  density=density, length_tol_mm=tol_l, diameter_tol_mm=tol_d))
        data["error_budget_tolerances_mm"] = {"length": tol_l, "diameter": tol_d}

    out.mkdir(parents=True, exist_ok=True)
    (out / "fit.json").write_text(json.dumps(data, indent=2) + "\n")
    with open(out / "centreline.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "used", "residual_px", "s", "segment"])
        for (x, y), u, r, s, g in zip(centreline.points, res.used, res.residual_px, res.s_foot,
                                      centreline.segment):
            w.writerow([repr(float(x)), repr(float(y)), int(bool(u)), repr(float(r)), repr(float(s)), int(g)])

    from drod import plots

    figures.draw("fit.png", lambda: plots.fit_figure(res, out / "fit.png", image=image, band=band is not None))
    plots.curvature_figure(res, out / "curvature.png")
    plots.profile_figure(res, out / "profile.png")
    figures.wait()

    lo, hi = res.alpha_interval
    line = (f"n = {n:g}: alpha = {res.alpha:.5g} (95 % [{lo:.5g}, {hi:.5g}]), stable piece {res.piece}, "
            f"rms {res.rms_px:.3g} px" + (f" = {mm(res.rms_px):.3g} mm" if scale is not None else "")
            + f", rotation {res.rotation_deg:.2f} deg")
    if "young_modulus_pa" in data:
        elo, ehi = data["young_modulus_interval"]
        line += f"; E = {data['young_modulus_pa'] / 1e9:.4g} GPa [{elo / 1e9:.4g}, {ehi / 1e9:.4g}]"
    print(line)
    # --- fitdriver: one line each when the camera was not square or another n fits clearly better
    if res.systematic is not None and (res.systematic.get("perspective_fitted") or res.systematic.get("significant")):
        print(f"  perspective: {res.systematic['message']}")
    if neighbours is not None and neighbours.better_n is not None:
        print(f"  warning: {neighbours.message}")
    elif neighbours is not None:
        say(f"  {neighbours.message}")
    if left_out:
        print(f"  left out of the fit: {left_out} stretches kept only for lying near the clamp's chain (with "
              "them the centreline fits no equilibrium; extraction.png shows them)")
    if band is not None:
        start = "on the centreline" if band_start == "centreline" else "found by the coil search"
        print(f"  turns lie against one another along {100 * crowd:.0f} % of the model: alpha is the band fit's "
              f"(from {band.alpha_start:.5g} {start}); rms is the centreline's misfit to it")
    if res.status != "fitted":
        print(f"  {res.status}: {res.message}")
    # --- end fitdriver
    for p in res.pieces:
        if p.piece != res.piece:
            say(f"  piece {p.piece}: best alpha = {p.alpha:.5g}, rms {p.rms_px:.3g} px"
                + (" (at the end of its range)" if p.at_bound else ""))
    total_s = time.perf_counter() - t_command
    say(f"wrote {out}/fit.json, centreline.csv, fit.png, curvature.png, profile.png"
        + (", extraction.png" if extracted is not None else "") + f" ({total_s:.1f} s in all)")
    return 0


def _csv_centreline(centreline, *, clamp, roi):
    """A read centreline, restricted to ``roi`` and oriented to start at the end nearest
    ``clamp`` (both optional)."""
    import numpy as np

    from drod.fit import Centreline

    pts, seg = np.asarray(centreline.points), np.asarray(centreline.segment)
    if roi is not None:
        x0, y0, x1, y1 = roi
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        if not np.any(inside):
            raise ValueError(f"--roi {x0:g},{y0:g},{x1:g},{y1:g} holds none of the centreline's points")
        pts, seg = pts[inside], seg[inside]
    if clamp is not None and len(pts) > 1:
        c = np.asarray(clamp)
        if np.hypot(*(pts[-1] - c)) < np.hypot(*(pts[0] - c)):
            pts, seg = pts[::-1], seg[::-1]
    return Centreline(pts, seg, centreline.diameter_px)


def _extract_photo(src: Path, out: Path, *, filament, clamp, roi, say, figures=None):
    """Read and extract the photo; extraction.png is written whatever the outcome (by
    ``figures``, a _Figures, while the command goes on; else here). Returns
    (image, ExtractedCentreline), successful or not (a failed one may still be fitted by the coil
    search: drod.fit.photofit.fit_photo); ValueError naming the extra to install when an image
    library is missing."""
    try:
        # the extra's libraries up front: a missing one is said before any work, whatever the photo
        import PIL  # noqa: F401
        import skimage  # noqa: F401

        from drod.fit.image import extract_centreline
        from drod.fit.photo import read_photo

        image = read_photo(src)
        extracted = extract_centreline(image, filament=filament, clamp=clamp, roi=roi)
    except ModuleNotFoundError as exc:
        top = (exc.name or "").split(".")[0]
        if top not in _EXTRA_MODULES:
            raise
        raise ValueError(f"reading photos needs the 'fit' extra ({top} is missing): "
                         "pip install 'drod[fit]'") from None
    except MemoryError:
        raise ValueError(f"the photo {src.name} does not fit in memory: shrink it (or give --roi)") from None
    out.mkdir(parents=True, exist_ok=True)
    _draw_extraction(extracted, out, image, figures)
    return image, extracted


def _draw_extraction(extracted, out: Path, image, figures=None):
    """extraction.png, by a child of ``figures`` (a _Figures) where given, else here."""
    from drod import plots

    draw = lambda: plots.extraction_figure(extracted, out / "extraction.png", image=image)  # noqa: E731
    if figures is not None:
        figures.draw("extraction.png", draw)
    else:
        draw()
