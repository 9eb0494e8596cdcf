"""Write the README's example series for ``drod fit-series``: three photos of one material (a
flexible TPU filament: E = 50 MPa, d = 1.75 mm, rho = 1210 kg/m^3) hanging at n = 1.5, 2 and 3,
rendered by the
independent renderer of the tests (``tests/photoreal``, used as a library: a shaded 3D tube lit
from one side with its cast shadow, the clamp block, a textured or coloured background, blur,
sensor noise, JPEG; its shapes from its own solve_bvp continuation, written without reading
drod's fit or drod.reference), and two series files: ``series.toml`` (the lengths as measured)
and ``mistyped.toml`` (the n = 2 photo's length typed 5 % too long).

Each photo's length L follows from the material and its alpha: alpha = 16 rho g L^3 / (E d^2), so
the three alphas (40, 100, 200) are three lengths of one filament. The pixel scale is not given
(the model's size in the photo is fitted), so E depends on each typed length as L^3: a length
mistyped by 5 % moves that photo's E by 16 %. (With the scale given as well, a wrong L makes the
model the wrong size in the photo: the fit then misses by more and its interval widens until the
photo no longer stands out: measured, n2's interval [32, 114] MPa.)

    python tools/series_example.py [DIR]      # default results/fit/series
    drod fit-series DIR/series.toml --out DIR/consistent
    drod fit-series DIR/mistyped.toml --out DIR/mistyped
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))  # the renderer lives beside the tests it serves

from photoreal.photo import PhotoSpec, render_photo  # noqa: E402

# a soft material keeps the three lengths (0.32-0.54 m) inside a phone photo at 4 px/mm (a stiff
# PLA at 1.2 GPa would need 0.9-1.6 m, which the renderer shortens to fit, changing E)
RHO, D_MM, E_TRUE, G = 1210.0, 1.75, 5.0e7, 9.80665
# name, n, alpha (on the stable piece connected to the rest shape), renderer seed and scene:
# three ordinary set-ups (a lamp from one side with its shadow, paper, a painted wall)
PHOTOS = [
    ("n15", 1.5, 40.0, 4001, dict(filament="blue", background="white-wall", gradient=0.3, shadow_mm=2.0)),
    ("n2", 2.0, 100.0, 4002, dict(filament="black", background="paper", gradient=0.2)),
    ("n3", 3.0, 200.0, 4003, dict(filament="red", background="beige-paint", gradient=0.25, tilt_deg=1.5)),
]
# the renderer's default frame limit (4 Mpx) and filament width (7 px at the clamp)
MAX_MPX = 4.0


def length_mm(alpha):
    """L (mm) of the material at load alpha: alpha = 16 rho g L^3 / (E d^2)."""
    return 1e3 * (alpha * E_TRUE * (D_MM * 1e-3) ** 2 / (16 * RHO * G)) ** (1.0 / 3.0)


def main(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    head = [f"# E = {E_TRUE:g} Pa, d = {D_MM} mm, rho = {RHO:g} kg/m^3: alpha = 16 rho g L^3 / (E d^2); photos "
            "by tests/photoreal, written by tools/series_example.py", f"density = {RHO}", ""]
    good, bad = list(head), ["# the n = 2 photo's length mistyped 5 % too long (E ~ L^3: +16 %)"] + head
    for name, n, alpha, seed, scene in PHOTOS:
        L = length_mm(alpha)
        spec = PhotoSpec(name, seed, n, alpha, 0, length_mm=L, diameter_mm=D_MM, density=RHO, max_mpx=MAX_MPX,
                         **scene)
        _, meta = render_photo(spec, out / name)
        if abs(meta["length_mm"] - L) > 1e-3 * L:
            raise SystemExit(f"the renderer shortened {name} to fit its frame ({meta['length_mm']:.1f} mm, not "
                             f"{L:.1f} mm): that is another material; raise MAX_MPX")
        for lines, typed in ((good, L), (bad, 1.05 * L if name == "n2" else L)):
            lines += [f"[[photo]]  # true alpha = {alpha:g}, L = {L:.1f} mm", f'file = "{meta["photo"]}"',
                      f"n = {n}", f"length_mm = {typed:.1f}" + ("  # mistyped: 5 % too long" if typed != L else ""),
                      f"diameter_mm = {D_MM}", f"# mm_per_px = {meta['mm_per_px']:.6g} (not given: the size is fitted)",
                      ""]
        print(f"rendered {out / meta['photo']} ({meta['image_size'][0]} x {meta['image_size'][1]} px)", flush=True)
    (out / "series.toml").write_text("\n".join(good))
    (out / "mistyped.toml").write_text("\n".join(bad))
    print(f"wrote {out}/series.toml and {out}/mistyped.toml")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "results" / "fit" / "series")
