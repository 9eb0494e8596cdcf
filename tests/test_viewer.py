"""The recording as the real rerun viewer draws it: a short ramp recorded, opened in the headless
viewer (software Vulkan), seeked on ``step`` and on ``snap1``, the rod view and the diagram saved
as screenshots (kept under this test's tmp dir), and their pixels checked against where the
recording says things are.

The viewer needs a Vulkan driver (CI installs Mesa's lavapipe: ``mesa-vulkan-drivers``). Without
one this test FAILS, saying so: a check of what the viewer shows cannot pass without a viewer.
Set DROD_SKIP_VIEWER=1 to skip it explicitly on a machine that cannot run it.
"""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest

from drod.cli import main
from helpers import n2_recording_scenario

pytest.importorskip("rerun")

pytestmark = pytest.mark.slow  # ~25 s: a 2 s ramp, the viewer's start (~5 s), nine screenshots

# The recording tests' scenario (tests/helpers.py): n = 2, N = 24, past the fold pair and back,
# one snap each way; ~2 s.
SCEN = n2_recording_scenario("viewer-n2")
SNAP_FRAME = 30  # the middle of a snap's 60 frames: the coil half unwound


# --- what the recording says (read back with rerun's own reader) ------------------------------
def _chunks(path: Path, entity: str):
    from rerun.chunk import RrdReader

    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity:
            rb = chunk.to_record_batch()
            names = set(chunk.timeline_names)
            cols = {c: rb.column(c).to_pylist() for c in rb.schema.names}
            for i in range(rb.num_rows):
                yield {c: v[i] for c, v in cols.items() if c not in names}, {t: cols[t][i] for t in names}


def _at(path: Path, entity: str, timeline: str | None, index: int | None) -> dict:
    """What ``entity`` shows at ``timeline`` = ``index``: each column's latest value at or before
    it (rerun's latest-at: the recorder logs a colour only when it changes), over the static rows
    (``timeline`` None: the static rows alone)."""
    static, timed = {}, []
    for row, times in _chunks(path, entity):
        if not times:
            static.update({c: v for c, v in row.items() if v is not None})
        elif timeline is not None and times.get(timeline) is not None and times[timeline] <= index:
            timed.append((times[timeline], row))
    out = dict(static)
    for _, row in sorted(timed, key=lambda r: r[0]):
        out.update({c: v for c, v in row.items() if v is not None})
    assert out, f"{entity} has no row at {timeline} = {index}"
    return out


def _bounds(path: Path, prefix: str) -> tuple[list, list]:
    """The visual bounds (x_range, y_range) of the blueprint's view whose name starts with ``prefix``."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    (bp,) = reader.blueprints()
    views: dict[str, dict] = {}
    for chunk in reader.stream(store=bp):
        rb = chunk.to_record_batch()
        if not chunk.entity_path.startswith("/view/"):
            continue
        v = views.setdefault("/".join(chunk.entity_path.split("/")[:3]), {})
        for col, key in (("ViewBlueprint:display_name", "name"), ("VisualBounds2D:range", "bounds")):
            if col in rb.schema.names:
                val = rb.column(col).to_pylist()[0]
                v[key] = val[0] if isinstance(val, list) else val
    (b,) = [v["bounds"] for v in views.values() if str(v.get("name", "")).startswith(prefix) and "bounds" in v]
    return b["x_range"], b["y_range"]


def _rgb(packed) -> tuple[int, int, int]:
    """A logged colour (rerun stores 0xRRGGBBAA as uint32)."""
    v = int(packed[0] if isinstance(packed, list) else packed)
    return (v >> 24) & 255, (v >> 16) & 255, (v >> 8) & 255


# --- what the viewer drew -----------------------------------------------------------------------
class View:
    """A view's screenshot with the map from the view's coordinates to its pixels: a 2D view
    fits its visual bounds into the view (equal axes), centred."""

    def __init__(self, png: Path, bounds):
        from PIL import Image

        self.img = np.asarray(Image.open(png).convert("RGB")).astype(int)
        self.H, self.W = self.img.shape[:2]
        (x0, x1), (y0, y1) = bounds
        self.scale = min(self.W / (x1 - x0), self.H / (y1 - y0))
        self.c = (0.5 * (x0 + x1), 0.5 * (y0 + y1))
        # the background: the commonest colour (most of a view is empty)
        flat = self.img.reshape(-1, 3)
        vals, counts = np.unique(flat, axis=0, return_counts=True)
        self.bg = tuple(int(v) for v in vals[np.argmax(counts)])

    def px(self, x, y):
        return self.W / 2 + (np.asarray(x) - self.c[0]) * self.scale, self.H / 2 + (np.asarray(y) - self.c[1]) * self.scale

    def mask(self, rgb, tol: float = 40.0) -> np.ndarray:
        # within 40 (of 441) in RGB of the logged colour: a line's core pixels; its anti-aliased
        # edges, blended with the background, fall outside (they are not needed)
        return np.linalg.norm(self.img - np.asarray(rgb), axis=2) < tol

    def ink(self) -> np.ndarray:
        """Pixels that differ visibly from the background (text, lines): luminance 60/255 apart."""
        lum = self.img @ np.array([0.299, 0.587, 0.114])
        return np.abs(lum - np.dot(self.bg, [0.299, 0.587, 0.114])) > 60


def _contrast(c1, c2) -> float:
    from drod.ramp.recorder import contrast_ratio

    return contrast_ratio(c1, c2)


# The smallest contrast ratio (WCAG) a mark needs against the view's background to be seen; 2:1 is
# below the 3:1 that WCAG asks of graphics, but black on the dark theme's background is 1.1:1.
MIN_CONTRAST = 2.0


def check_recording(rrd: Path, run_dir: Path, shots_dir: Path) -> list[str]:
    """Screenshots of ``rrd`` (the ramp whose run directory is ``run_dir``) and what is wrong in
    them, one line per failed check (empty: all good)."""
    from drod.ramp.recorder import viewer_screenshots

    rows = list(csv.DictReader((run_dir / "equilibria.csv").open()))
    jumps = json.loads((run_dir / "jumps.json").read_text())
    alphas = [float(r["alpha"]) for r in rows]
    top, last = int(np.argmax(alphas)), len(rows) - 1
    shots = [("step", top), ("step", last), ("snap1", SNAP_FRAME)]
    paths = viewer_screenshots(rrd, shots_dir, shots)
    rod_b, dia_b = _bounds(rrd, "rod"), _bounds(rrd, "bifurcation")
    problems = []

    # 1. the rod, at the top of the path and mid-snap, where the recording puts it
    for (timeline, index), entity in (((("step", top)), "/rod/shape"), ((("snap1", SNAP_FRAME)), "/rod/snap")):
        view = View(paths[(timeline, index, "rod")], rod_b)
        row = _at(rrd, entity, timeline, index)
        pts = np.asarray(row["LineStrips2D:strips"][0], float)
        color = _rgb(row["LineStrips2D:colors"])
        if _contrast(color, view.bg) < MIN_CONTRAST:
            problems.append(f"{timeline}={index}: the rod's colour {color} is {_contrast(color, view.bg):.2f}:1 "
                            f"against the view's background {view.bg}")
        ex, ey = view.px(pts[:, 0], pts[:, 1])
        want = (ex.min(), ex.max(), ey.min(), ey.max())
        # the drawn rod's bounding box against the logged shape's, looked for in that box widened
        # by its line width plus 3 % of the view (the header labels, in the rod's colour, stay out)
        tol = 0.03 * max(view.W, view.H) + 4
        m = view.mask(color)
        win = (max(int(want[0] - tol), 0), int(want[1] + tol) + 1, max(int(want[2] - tol), 0), int(want[3] + tol) + 1)
        ys, xs = np.nonzero(m[win[2]:win[3], win[0]:win[1]])
        if xs.size < 50:  # a rod of length L is hundreds of pixels long
            problems.append(f"{timeline}={index}: the rod's colour {color} is in {xs.size} pixels around where the "
                            f"recording puts the rod (x {want[0]:.0f}..{want[1]:.0f}, y {want[2]:.0f}..{want[3]:.0f})")
            continue
        got = (xs.min() + win[0], xs.max() + win[0], ys.min() + win[2], ys.max() + win[2])
        # a rod drawn elsewhere, clipped or scaled touches fewer edges of its box, by far more than tol
        if max(abs(g - w) for g, w in zip(got, want)) > tol:
            problems.append(f"{timeline}={index}: the rod drawn at pixels x {got[0]}..{got[1]}, y {got[2]}..{got[3]}; "
                            f"the recording puts it at x {want[0]:.0f}..{want[1]:.0f}, y {want[2]:.0f}..{want[3]:.0f}")
        # fitted to its view: the rod at the top of the path spans most of the view's height
        if entity == "/rod/shape" and (want[3] - want[2]) < 0.5 * view.H:
            problems.append(f"step={index}: the rod spans {want[3] - want[2]:.0f} of the rod view's {view.H} pixels "
                            "(the view is not fitted to the rod)")

    # 2. the diagram after the whole path: both traces, the current state, the folds, tick labels
    view = View(paths[("step", last, "bifurcation")], dia_b)
    colors = set()
    for name in {r[0] for r in _entity_names(rrd) if r[0].startswith("/diagram/der/")}:
        colors.add(_rgb(_at(rrd, name, "step", last)["LineStrips2D:colors"]))
    if len(colors) != 2:
        problems.append(f"the recording's diagram traces have {len(colors)} colours, not an up and a down one")
    for color in sorted(colors):
        n_px = int(view.mask(color).sum())
        # each trace runs across ~half the diagram: hundreds of pixels; 50 is a few percent of that
        if n_px < 50 or _contrast(color, view.bg) < MIN_CONTRAST:
            problems.append(f"the trace colour {color} covers {n_px} pixels of the diagram "
                            f"(contrast {_contrast(color, view.bg):.2f}:1)")
    marks = [("/diagram/current", "step", last)] + [("/reference/folds", None, None)]
    for entity, timeline, index in marks:
        row = _at(rrd, entity, timeline, index)
        color = _rgb(row["Points2D:colors"])
        for x, y in row["Points2D:positions"]:
            px, py = view.px(x, y)
            r = 10  # pixels around the mark: its radius (~3-5 px) and the line it sits on
            patch = view.mask(color)[max(int(py) - r, 0):int(py) + r, max(int(px) - r, 0):int(px) + r]
            if patch.sum() < 4 or _contrast(color, view.bg) < MIN_CONTRAST:
                problems.append(f"{entity} at ({x:.4g}, {y:.4g}): colour {color} covers {int(patch.sum())} pixels around "
                                f"({px:.0f}, {py:.0f}), contrast {_contrast(color, view.bg):.2f}:1 against {view.bg}")
    # the alpha axis's tick labels: text below the frame's bottom edge, past the tick marks
    frame = np.asarray(_at(rrd, "/diagram/axes", None, None)["LineStrips2D:strips"][0], float)
    (fx0, fx1), fy = (frame[:, 0].min(), frame[:, 0].max()), frame[:, 1].max()
    px0, py0 = view.px(fx0, fy)
    px1, _ = view.px(fx1, fy)
    tick = 0.02 * (dia_b[0][1] - dia_b[0][0]) * view.scale  # past the tick marks (1.5 % of alpha_max)
    region = view.ink()[int(py0 + tick) + 1:, max(int(px0) - 10, 0):int(px1) + 10]
    # a digit is ~20-40 ink pixels: the 5 tick labels give hundreds; blank is none
    if region.sum() < 60:
        problems.append(f"the alpha axis's tick-label region (pixels y > {py0 + tick:.0f}, x {px0:.0f}..{px1:.0f}) "
                        f"holds {int(region.sum())} ink pixels: no tick labels in sight")
    return problems


def _entity_names(path: Path):
    from rerun.chunk import RrdReader

    return {(c.entity_path,) for c in RrdReader(path).stream()}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("viewer")
    scen = tmp / "s.toml"
    scen.write_text(SCEN)
    out = tmp / "out"
    assert main(["ramp", str(scen), "--out", str(out), "--quiet"]) == 0
    return out


def test_recording_as_the_viewer_draws_it(recorded):
    """The rod where the recording puts it (at the top of the path and mid-snap), both traces, the
    current state and the folds visible against the background, the alpha tick labels in view.
    Screenshots: <tmp>/viewer0/out/screenshots/*.png (CI artefacts)."""
    from drod.ramp.recorder import ViewerUnavailable

    if os.environ.get("DROD_SKIP_VIEWER") == "1":
        pytest.skip("DROD_SKIP_VIEWER=1: the viewer check was skipped on request")
    try:
        problems = check_recording(recorded / "ramp.rrd", recorded, recorded / "screenshots")
    except ViewerUnavailable as exc:
        pytest.fail(f"the rerun viewer cannot run here, so the recording was not checked: {exc}")
    assert not problems, "\n".join(problems)


def test_palette_reads_on_both_themes():
    """Every colour the recorder uses stands out from the dark theme's view background and from the
    light theme's white (the native viewer's default is dark; the web viewer's light)."""
    from drod.ramp.recorder import DARK_BACKGROUND, LIGHT_BACKGROUND, PALETTE

    # 2.5:1 on both (2.5 is what a mid tone can give on both: the best any colour does on both
    # at once is ~4.6:1)
    for name, rgb in PALETTE.items():
        assert _contrast(rgb, DARK_BACKGROUND) >= 2.5, name
        assert _contrast(rgb, LIGHT_BACKGROUND) >= 2.5, name


def test_every_logged_colour_is_from_the_palette(recorded):
    """No colour in the recording but the palette's (no black, no near-white mark sneaks in)."""
    from rerun.chunk import RrdReader

    from drod.ramp.recorder import PALETTE

    allowed = set(PALETTE.values())
    seen = set()
    for chunk in RrdReader(recorded / "ramp.rrd").stream():
        rb = chunk.to_record_batch()
        for c in rb.schema.names:
            if c.endswith(":colors"):
                for v in rb.column(c).to_pylist():
                    for packed in v or []:
                        seen.add(_rgb(packed))
    assert seen and seen <= allowed, seen - allowed
