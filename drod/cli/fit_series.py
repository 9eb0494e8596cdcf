"""``drod fit-series SERIES.toml [--out DIR]``

Fit every photo (or centreline CSV) of a series of one material and combine them into one
Young's modulus with a consistency test (chi-square of the photos against one E). The TOML
lists the photos, each with its n, L, d and optionally the pixel scale (density once for all,
overridable per photo; paths relative to the TOML): see :mod:`drod.fit.series`.

Writes DIR (default ``out/series-<stem>``): series.json, series.png and photos/<name>.json (each
photo's fit as obtained: a series run again resumes without refitting done photos).
Exit 0 when every photo fitted, 1 when some failed (the rest combined and written), 2 for a
malformed TOML.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("series", metavar="SERIES.toml", help="the series: [[photo]] tables with file, n, length_mm, "
                                                             "diameter_mm (mm_per_px optional), density")
    parser.add_argument("--out", default=None, metavar="DIR", help="output directory (default out/series-<stem>)")
    parser.add_argument("--quiet", action="store_true", help="print only the result lines")
    from drod.cli.outdir import add_force_flag

    add_force_flag(parser)


def run(args) -> int:
    from drod.cli.outdir import claim
    from drod.fit.series import fit_series, load_series

    series = load_series(args.series)
    out = Path(args.out) if args.out is not None else Path("out") / f"series-{Path(args.series).stem}"
    # the one output-directory guard (a file, read-only, busy or another run's results refused
    # before any work); the same series file again resumes (photos/ holds each photo's fit)
    claim(out, command="fit-series", arguments={"series": str(Path(args.series).resolve())},
          owned=("series.json", "series.png", "photos"), force=args.force)
    say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, flush=True))
    doc = fit_series(series, out, log=say)

    from drod import plots

    plots.series_figure(doc, out / "series.png")
    for p in doc["photos"]:
        if "young_modulus_pa" in p:
            lo, hi = p["young_modulus_interval"]
            pull = f", pull {p['pull_sigma']:+.1f} sigma" if "pull_sigma" in p else ""
            print(f"{p['name']}: n = {p['n']:g}, alpha = {p['alpha']:.5g}, stable piece {p['stable_piece']}, "
                  f"E = {p['young_modulus_pa'] / 1e9:.4g} GPa [{lo / 1e9:.4g}, {hi / 1e9:.4g}]{pull}")
        else:
            print(f"{p['name']}: n = {p['n']:g}, not fitted ({p['status']}): {p['message']}")
    print(doc["message"])
    say(f"wrote {out}/series.json, series.png, photos/")
    return 1 if doc["photos_failed"] else 0
