"""The development set (seed 1) and the hard benchmark set (seeds 1000+): lists of PhotoSpec.

The benchmark uses other seeds and other (n, alpha) than the development set, so an extractor
tuned on the development photos is not tuned on the benchmark.
"""

from __future__ import annotations

from .photo import PhotoSpec


def dev_set() -> list[PhotoSpec]:
    """~12 varied photos for developing the extractor (seed 1 + index)."""
    s = 1
    return [
        PhotoSpec("dev01-seed-sidelamp", s, 2, 15.3, 0, filament="blue", background="white-wall",
                  gradient=0.45, shadow_mm=3.0, tags=("gradient", "shadow")),
        PhotoSpec("dev02-snapped-clutter", s + 1, 2, 170.0, 1, filament="black",
                  background="grey-wall", gradient=0.3, shadow_mm=3.0,
                  clutter=("ruler", "label"), tags=("snapped", "clutter", "shadow")),
        PhotoSpec("dev03-white-on-board", s + 2, 3, 290.0, 1, filament="white",
                  background="dark-board", gradient=0.2, vignette=0.5, clamp="white",
                  tags=("light", "board", "vignette", "snapped")),
        PhotoSpec("dev04-red-on-wood", s + 3, 1.5, 30.0, 0, filament="red", background="wood",
                  gradient=0.2, shadow_mm=2.0, clamp="black", tags=("wood", "weak-contrast")),
        PhotoSpec("dev05-yellow-beige-blur", s + 4, 2.5, 100.0, 0, filament="yellow",
                  background="beige-paint", blur=2.0, width_px=6.0,
                  tags=("light", "weak-contrast", "blur")),
        PhotoSpec("dev06-pitch-jpeg70", s + 5, 3, 150.0, 0, filament="blue",
                  background="green-paint", pitch=0.02, jpeg=70, tilt_deg=2.0,
                  tags=("pitch", "jpeg70", "painted")),
        PhotoSpec("dev07-thin-on-paper", s + 6, 4, 250.0, 0, filament="black", background="paper",
                  width_px=4.0, clamp="orange", tags=("thin", "paper")),
        PhotoSpec("dev08-wide-white-cable", s + 7, 2, 300.0, 1, filament="white",
                  background="blue-paint", width_px=12.0, diameter_mm=2.85,
                  clutter=("cable", "edge"), shadow_mm=4.0, tags=("light", "wide", "clutter")),
        PhotoSpec("dev09-radial-all-clutter", s + 8, 4, 459.0, 1, filament="red",
                  background="white-wall", gradient=0.5, radial_light=True, shadow_mm=3.0,
                  clutter=("ruler", "label", "cable", "edge"), mirror=True,
                  tags=("gradient", "clutter", "bistable", "snapped")),
        PhotoSpec("dev10-variants", s + 9, 2, 60.0, 0, filament="blue", background="white-wall",
                  variants=("exif", "png16", "rgba", "inverted"), tags=("variants",)),
        PhotoSpec("dev11-noisy-terracotta", s + 10, 3, 580.0, 2, filament="black",
                  background="terracotta", noise=8.0, jpeg=75, tags=("noise", "painted")),
        PhotoSpec("dev12-yellow-board", s + 11, 1.5, 120.0, 1, filament="yellow",
                  background="dark-board", vignette=0.4, gradient=0.4, shadow_mm=2.0,
                  tags=("light", "board", "gradient")),
    ]


# (n, alpha, stable piece): both pieces where two coexist at one alpha (bistable windows of
# this package's branches: n = 2: 158.5-180.5, n = 2.5: 310.8-355.9, n = 3: 282.8-299.3 and
# 537.2-615.1, n = 4: 452.4-466.2)
HARD_STATES = [
    (1.5, 12.0, 0), (1.5, 45.0, 0), (1.5, 90.0, 1), (1.5, 420.0, 1),
    (2.0, 20.0, 0), (2.0, 80.0, 0), (2.0, 168.0, 0), (2.0, 168.0, 1), (2.0, 260.0, 1),
    (2.0, 590.0, 1),
    (2.5, 40.0, 0), (2.5, 200.0, 0), (2.5, 335.0, 0), (2.5, 335.0, 1), (2.5, 520.0, 1),
    (3.0, 10.0, 0), (3.0, 120.0, 0), (3.0, 291.0, 0), (3.0, 291.0, 1), (3.0, 450.0, 1),
    (3.0, 575.0, 1), (3.0, 575.0, 2),
    (4.0, 30.0, 0), (4.0, 300.0, 0), (4.0, 459.0, 0), (4.0, 459.0, 1), (4.0, 600.0, 1),
]

# condition templates (keyword sets for PhotoSpec), cycled over the states
CONDITIONS = [
    ("gradient", dict(filament="blue", background="white-wall", gradient=0.45)),
    ("shadow", dict(filament="black", background="white-wall", gradient=0.3, shadow_mm=3.0)),
    ("wood", dict(filament="black", background="wood", gradient=0.2, shadow_mm=2.0)),
    ("wood-weak", dict(filament="red", background="wood", gradient=0.15)),
    ("paper", dict(filament="blue", background="paper", clamp="orange")),
    ("painted", dict(filament="red", background="green-paint", gradient=0.25)),
    ("painted-weak", dict(filament="yellow", background="beige-paint")),
    ("board-light", dict(filament="white", background="dark-board", vignette=0.5,
                         clamp="white")),
    ("board-weak", dict(filament="black", background="dark-board", vignette=0.4,
                        clamp="grey")),
    ("light-on-wall-weak", dict(filament="white", background="grey-wall", gradient=0.2,
                                shadow_mm=3.0)),
    ("clutter", dict(filament="blue", background="white-wall", gradient=0.3, shadow_mm=3.0,
                     clutter=("ruler", "label", "cable", "edge"))),
    ("pitch", dict(filament="black", background="white-wall", pitch=0.02, tilt_deg=-2.0)),
    ("blur2", dict(filament="white", background="blue-paint", blur=2.0, width_px=5.0)),
    ("jpeg70-noise", dict(filament="red", background="white-wall", jpeg=70, noise=8.0)),
    ("thin4", dict(filament="black", background="paper", width_px=4.0)),
    ("wide12", dict(filament="yellow", background="terracotta", width_px=12.0,
                    diameter_mm=2.85)),
    ("sidelamp-all", dict(filament="white", background="wood", gradient=0.45, shadow_mm=3.5,
                          clutter=("ruler", "label"), radial_light=True, mirror=True)),
]


def hard_set(seed_base: int = 1000, shift: int = 0) -> list[PhotoSpec]:
    """The benchmark: every state of HARD_STATES under one condition template, every other
    state under a second one (41 photos, seeds 1000+), format variants of four of them, and one
    24 Mpx phone-size photo. ``seed_base`` and ``shift`` (the templates cycled from another
    start, so that each state meets other conditions) make a fresh set of the same design: a
    held-out set for a front end tuned on the default one (photo names then start "fresh")."""
    out = []
    k = shift
    prefix = "hard" if (seed_base, shift) == (1000, 0) else "fresh"
    for i, (n, a, p) in enumerate(HARD_STATES):
        for j in range(2 if i % 2 == 0 else 1):
            name, kw = CONDITIONS[k % len(CONDITIONS)]
            k += 1
            kw = dict(kw)
            kw.setdefault("width_px", 5.0 + (k * 7) % 8)  # 5..12 px unless the template says
            tags = (name,) + (("snapped",) if p > 0 else ()) + (
                ("bistable",) if sum(1 for s in HARD_STATES if s[:2] == (n, a)) > 1 else ())
            out.append(PhotoSpec(f"{prefix}{len(out):02d}-n{n:g}-a{a:g}-p{p}-{name}", seed_base + len(out),
                                 n, a, p, tags=tags, **kw))
    # format variants of four photos (plain twins: the photos themselves)
    for idx, var in [(0, ("exif",)), (9, ("png16",)), (20, ("rgba",)), (33, ("inverted",))]:
        s = out[idx]
        s.variants = var
    # a phone-size photo: 6000 x 4000 (24 Mpx), the filament ~16 px wide as a phone makes it
    out.append(PhotoSpec(f"{prefix}-24mpx-n2-a120-p0", seed_base + 999, 2.0, 120.0, 0, filament="blue",
                         background="white-wall", gradient=0.3, shadow_mm=3.0, width_px=16.0,
                         size=(6000, 4000), max_mpx=25.0, tags=("24mpx",)))
    return out
