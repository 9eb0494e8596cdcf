"""Synthetic photos and digitised centrelines of a hanging filament, rendered from the reference
model (drod.fit.synthetic; the tests use the same library).

    python tools/synth_photo.py --n 2 --alpha 15.3 --photo out/synth/n2.jpg --csv out/synth/n2.csv

writes the photo (.jpg, or .png without compression), the digitised CSV (header x,y; gaps where
the filament crosses itself) and, next to each, <stem>.truth.json with the numbers a fit should
recover.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    from drod.fit.synthetic import PhotoStyle, SyntheticFilament, digitised_points, model_solution, render_photo, truth

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=float, required=True)
    ap.add_argument("--alpha", type=float, required=True)
    ap.add_argument("--piece", type=int, default=0, help="stable piece (0 = connected to the rest shape)")
    ap.add_argument("--length-mm", type=float, default=600.0)
    ap.add_argument("--diameter-mm", type=float, default=1.75)
    ap.add_argument("--px-per-mm", type=float, default=4.0)
    ap.add_argument("--tilt-deg", type=float, default=3.0)
    ap.add_argument("--mirrored", action="store_true", help="photo taken from behind")
    ap.add_argument("--photo", default=None, help="photo path (.jpg/.jpeg: JPEG, .png: lossless)")
    ap.add_argument("--photo-noise", type=float, default=4.0, help="sensor noise, grey levels")
    ap.add_argument("--jpeg-quality", type=int, default=85)
    ap.add_argument("--csv", default=None, help="digitised centreline path")
    ap.add_argument("--noise-px", type=float, default=0.3, help="digitisation noise (px)")
    ap.add_argument("--spacing-px", type=float, default=2.0)
    ap.add_argument("--hide-fraction", type=float, default=0.0, help="fraction of the length hidden")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    spec = SyntheticFilament(n=a.n, alpha=a.alpha, piece=a.piece, length_mm=a.length_mm,
                             diameter_mm=a.diameter_mm, px_per_mm=a.px_per_mm, tilt_deg=a.tilt_deg,
                             mirrored=a.mirrored)
    sol = model_solution(spec)
    if a.photo:
        from PIL import Image

        path = Path(a.photo)
        jpeg = path.suffix.lower() in (".jpg", ".jpeg")
        img, placed = render_photo(spec, sol, style=PhotoStyle(noise=a.photo_noise,
                                                               jpeg_quality=a.jpeg_quality if jpeg else None),
                                   seed=a.seed)
        path.parent.mkdir(parents=True, exist_ok=True)
        if jpeg:  # already JPEG-decoded: save at high quality so the artefacts are the rendered ones
            Image.fromarray(img).save(path, quality=98)
        else:
            Image.fromarray(img).save(path)
        path.with_suffix(".truth.json").write_text(json.dumps(truth(spec, placed), indent=2) + "\n")
        print(f"wrote {path} ({img.shape[1]} x {img.shape[0]} px)")
    if a.csv:
        pts, placed = digitised_points(spec, sol, spacing_px=a.spacing_px, noise_px=a.noise_px,
                                       hide_fraction=a.hide_fraction, seed=a.seed)
        path = Path(a.csv)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savetxt(path, pts, delimiter=",", header="x,y", comments="", fmt="%.3f")
        path.with_suffix(".truth.json").write_text(json.dumps(truth(spec, placed), indent=2) + "\n")
        print(f"wrote {path} ({len(pts)} points)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
