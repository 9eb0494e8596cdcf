"""The rerun recording of a ramp: an observer that streams a ramp to a ``.rrd`` file that opens on
a ready layout (rerun is imported lazily, only when a recorder is made).

What it draws, and why it looks as it does, was checked in the real viewer
(tests/test_viewer.py takes screenshots of it headless): every colour is a mid tone that reads on
the viewer's dark theme and on the web viewer's light one; labels sit in reserved places (a
header row above the rod, fold and snap labels beside the branch on the side a fold's nose
points to), never on the rod or on one another; the rod view is fitted to the rod's extent over
the ramp and the diagram's bounds include its tick labels.

Memory: the recording is streamed. Each step is flushed to the file before the run directory
checkpoints it (a killed run's file holds every checkpointed step's shapes, header, diagram trace
and leg) and nothing already written is kept: the file is written without rerun's footer (its
chunk manifest grows with chunks x timelines, and every snap adds a timeline: 2 GB for a 50-leg
ramp) and is not compacted at the end (that reloads the whole file).

Cost (results/recording/, tools/bench_recording.py): rerun's bindings cost ~0.1 ms of CPU per
logged row, and a flushed step's rows are each a chunk of their own, so what is logged per row is
what the recording costs. What a step shows of equilibria.csv's values (the scalar plots, the
diagram's current state and its readout) is therefore sent as columns every _CSV_BLOCK steps and
at close (a killed run's file lacks at most the last block's, which the resumed run sends again
from the CSV: :meth:`RerunRecorder.backfill_csv_rows`), a snap's frames as columns, and the
reference shape of a step is matched with the one rule (drod.reference.match_state) on the
pieces' interpolation, Newton-refined only near a fold.
"""

from __future__ import annotations

import math
import os
import uuid
from pathlib import Path
from typing import Sequence

import numpy as np

from drod.blas import blas_threads
from drod.ramp.snap import SnapParams, snap_motion
from drod.reference import STATE_MATCH_TOL, match_state

__all__ = ["RerunRecorder", "run_recording_id", "RECORDING_ID_FILE", "PALETTE", "contrast_ratio", "ViewerUnavailable",
           "viewer_screenshots"]

# The file in a run directory that holds its recording id: a fresh run writes a new one, a resumed
# run reads it, so the parts of one run merge in the viewer and unrelated runs never do.
RECORDING_ID_FILE = "recording_id.txt"


def run_recording_id(run_dir, *, resume: bool) -> str:
    """The recording id of the run in ``run_dir``: a new random UUID for a fresh run (written to
    ``run_dir/recording_id.txt``), the stored one for a resumed run (a new one, stored, if the
    run predates the file)."""
    path = Path(run_dir) / RECORDING_ID_FILE
    if resume and path.is_file():
        rid = path.read_text().strip()
        if rid:
            return rid
    rid = str(uuid.uuid4())
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(rid + "\n")
    return rid


# Colours (RGB). Each is a mid tone: its WCAG contrast ratio (contrast_ratio) is >= 2.5 against
# both the native viewer's dark view background and the web viewer's white one, so nothing
# vanishes on either theme (black did on the dark one, light grey on the light one). Blue and
# red are matplotlib's tab10 (as the ramp figure); the orange, pink and gold are darkened tab10
# tones (tab10's orange is 2.5:1 on white, at the limit).
PALETTE = {
    "up": (31, 119, 180),  # DER states ramping up (blue)
    "down": (230, 115, 0),  # DER states ramping down (orange)
    "reference": (128, 128, 128),  # the reference's stable branch and shapes (mid grey)
    "unstable": (214, 39, 40),  # the reference's unstable branch (red)
    "fold": (180, 130, 0),  # fold points and their labels (gold)
    "current": (200, 80, 170),  # the current state in the diagram (pink)
    "snap": (148, 103, 189),  # snap arrows and the snap motion (purple)
    "before": (180, 130, 0),  # the snap's fold-side state (the folds' gold)
    "after": (128, 128, 128),  # the snap's landing state (the reference's grey: a stable state)
    "frame": (128, 128, 128),  # clamp, axes, ticks, tick labels
}
# The view backgrounds the palette is held against: the native viewer's dark theme (sampled from
# its screenshots: ~(13, 13, 13) inside a 2D view) and the light theme's white.
DARK_BACKGROUND, LIGHT_BACKGROUND = (13, 13, 13), (255, 255, 255)


def contrast_ratio(c1, c2) -> float:
    """WCAG 2 contrast ratio (1..21) of two sRGB colours (0-255 triples): (L1 + 0.05) / (L2 + 0.05)
    with L the relative luminance, L1 >= L2."""

    def lum(c):
        lin = [(v / 12.92) if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4 for v in (x / 255.0 for x in c[:3])]
        return 0.2126 * lin[0] + 0.7152 * lin[1] + 0.0722 * lin[2]

    a, b = sorted((lum(c1), lum(c2)), reverse=True)
    return (a + 0.05) / (b + 0.05)


# largest max-norm difference (rad) between a DER state's edge angles and a reference solution's
# theta at the edge midpoints for the two to be drawn as the same equilibrium: the reference's one
# threshold (STATE_MATCH_TOL: coexisting stable states differ by a coil's worth, ~3 rad at the tip;
# the DER's own error is ~0.7 n^2 h^2 rad)
_MATCH_TOL = STATE_MATCH_TOL
# points per logged block of a diagram strip: a step's log stays O(1) instead of O(steps so far)
_BLOCK = 64
# steps whose rows of equilibria.csv's values (the SCALARS, the diagram's current state and its
# readout) are sent as one column per entity (_queue_csv_row): 16 takes their cost from ~1.5 ms to
# ~0.1 ms a step (10 rows of ~0.15 ms, each its own chunk when the step is flushed); a killed run's
# file lacks at most the last 15 steps' of them, which a resumed run sends again from
# equilibria.csv (backfill_csv_rows)
_CSV_BLOCK = 16
# within this relative distance in alpha of a fold, the reference shape is Newton-refined; elsewhere
# the branch's linear interpolation (error < 4e-3 rad for n = 2, 67 branch points) is drawn
_REFINE_NEAR_FOLD = 0.03
# Label geometry. Labels are drawn at a fixed pixel size, centred on their position, so their
# extent in data units depends on the view's size in pixels; these fractions are for the default
# layout in a 1600 x 1000 window (the rod view ~560 x 510 px, the diagram ~840 x 430 px), checked
# in screenshots, and hold with room to spare at 1280 x 800. A label row is ~18 px high: 7 % of
# the rod view's height; a character is ~7 px wide: 1.2 % of alpha_max in the diagram.
_ROW = 0.07
_CHAR = 0.012
# A label's box is drawn ~12 px below its anchor: 2.5 % of alpha_max in the default diagram.
_DROP = 0.025
# Draw order (higher on top): the reference under the DER traces (it is wider), the traces under
# the snap arrows, fold points and the current state.
_Z_REFERENCE, _Z_TRACE, _Z_ARROW, _Z_FOLD, _Z_CURRENT = 10.0, 20.0, 25.0, 30.0, 40.0


class RerunRecorder:
    """Streams a ramp to a rerun recording (``.rrd``) that opens on a ready layout.

    Coordinates: rerun's 2D views point y down, so shapes are logged as (x, -y): the rod hangs
    down from the clamp at the origin (nodes in units of L). The bifurcation diagram is drawn in
    (alpha, -k theta(1)) with k = 0.6 alpha_max / (theta range), so that it fills a 5:3 box (a 2D
    view has equal axes), and carries its own axes, tick labels and axis titles.

    Timelines: ``step`` (accepted-equilibrium index; primary: the default blueprint selects it)
    only ever advances along the load path, so scrubbing it never flips between coexisting
    branches; alpha and the path leg are scalars and labels. Each jump k (from 1) has its own
    sequence timeline ``snap{k}``: the damped motion from the fold to the landing state
    (:func:`drod.ramp.snap.snap_motion`), frames 0..F-1.

    Entity paths:
      - ``rod/shape`` (DER centreline), ``rod/status`` (the header label: step, leg, alpha; on a
        snap timeline the frame), ``rod/reference`` (the reference solution at the same alpha on
        the stable piece the DER state is on; cleared where none matches), ``rod/clamp`` (static
        wall and clamp point), ``rod/snap``, ``rod/snap_ends`` and ``rod/legend`` (on the
        ``snap{k}`` timelines);
      - ``scalars/<name>``: alpha, leg, clamp_curvature, tip_x, tip_y, tip_angle, energy,
        residual, iterations; on the snap timelines ``scalars/snap_tip_angle`` and
        ``scalars/snap_energy`` (shown by the tip-angle and energy tabs);
      - ``diagram/der/seg<i>/<b>``: the DER equilibria so far as strips, one per stretch of the
        path without a jump (i = its first step), in blocks b of 64 points,
        ``diagram/current``: the current state, ``diagram/readout``: its values (header label),
        ``diagram/jumps/<k>``: one arrow per jump (label ``diagram/jumps/<k>/label``),
        ``diagram/axes``: static frame, ticks, tick labels and axis titles;
      - ``reference/branch/stable``, ``reference/branch/unstable``, ``reference/folds`` (labels
        ``reference/folds/labels``): the reference diagram in the same coordinates, static;
      - ``events/jumps`` (one TextLog per jump), ``events/legs``, ``events/snap`` (the jump's line
        again at frame 0 of its snap timeline, so the log is not empty while it plays).

    The recording is named after the scenario (``name``) and streamed (see the module docstring).
    """

    SCALARS = ("alpha", "clamp_curvature", "tip_x", "tip_y", "tip_angle", "energy", "residual", "iterations")

    def __init__(self, path, *, name: str = "drod-ramp", recording_id: str | None = None, n: float | None = None,
                 load_path: Sequence[float] | None = None, branch=None, snap_params: SnapParams | None = None):
        # rerun warns on every footer-less file it writes (see the module docstring); silence that
        # one line unless the user chose rerun's logging (read when rerun is first imported)
        os.environ.setdefault("RUST_LOG", "warn,re_log_encoding::rrd::file_sink=error")
        import rerun as rr

        self._rr = rr
        self.name = name
        self.n = None if n is None else float(n)
        self.load_path = None if load_path is None else [float(a) for a in load_path]
        self.snap_params = snap_params if snap_params is not None else SnapParams()
        alpha_max = max(self.load_path) if self.load_path else 1.0
        if not alpha_max > 0:
            alpha_max = 1.0
        # diagram range of theta(1): the reference branch's over the load path, else the widest
        # possible, from the rest shape's -2 pi n to a rod hanging straight (-pi/2) and beyond
        if branch is not None and len(branch):
            tips = np.asarray(branch.tip_angle, float)[np.asarray(branch.alpha, float) <= 1.02 * alpha_max]
            lo, hi = float(tips.min()), float(tips.max())
        else:
            lo, hi = -2.0 * math.pi * (self.n if self.n else 1.0), 0.0
        pad = 0.06 * max(hi - lo, 1e-3)
        self.theta_range = (lo - pad, hi + pad)
        self.alpha_max = alpha_max
        # the diagram box is 5:3 (alpha : scaled theta) in a 2D view's equal axes
        self.k = 0.6 * alpha_max / (self.theta_range[1] - self.theta_range[0])
        self.rod_box = _rod_extent(branch, alpha_max, self.n)
        self.recording_id = recording_id if recording_id is not None else str(uuid.uuid4())
        self.rec = rr.RecordingStream(application_id="drod", recording_id=self.recording_id)
        self.rec.set_log_time_enabled(False)  # only the step and snap timelines: nothing to confuse
        self.path = Path(path)
        # Streamed: no footer (its manifest is held in memory until the end and grows with chunks x
        # timelines: 2.2 GB for a 50-leg ramp, against 0.3 GB without the recording); the viewer
        # reads a footer-less file as it reads a killed run's.
        self.rec.save(str(path), default_blueprint=self.blueprint(), write_footer=False)
        self.rec.send_recording_name(str(name))
        self.branch = None
        self._segment = None  # (first step, points so far, colour) of the current diagram strip
        self._leg = None
        self._jumps = 0
        # (timeline, entity) -> the style (colour, ...) last logged there: an entity's colour, radius
        # and draw order are logged when they change and otherwise left to rerun's latest-at (a
        # full archetype costs ~0.3 ms to build, its changing field alone ~0.03-0.1 ms)
        self._styled: dict = {}
        # the fixed places of the per-step labels (the layout does not change during a ramp)
        self._header = self._label_rows()
        self._readout_at = [0.62 * alpha_max, self._diagram_geometry()["header_y"]]
        self._csv_rows: dict = {"scalars": [], "dots": [], "readouts": []}  # queued (_queue_csv_row)
        self._log_static()
        if branch is not None:
            self.log_reference(branch)

    # -- layout -----------------------------------------------------------------------------
    def _rod_bounds(self):
        """(x_range, y_range) of the rod view: the rod's extent, padded, with three label rows
        above it (the status, and on snap timelines the two end states' legend)."""
        x0, x1, y0, y1 = self.rod_box
        pad = 0.06 * max(x1 - x0, y1 - y0)
        x0, x1, y0, y1 = x0 - pad, x1 + pad, y0 - pad, y1 + pad
        height = (y1 - y0) / (1.0 - 3 * _ROW)  # three rows of _ROW of the view's height on top
        return [x0, x1], [y1 - height, y1], _ROW * height

    def _label_rows(self):
        """View positions of the rod view's three header label rows, top to bottom."""
        (x0, x1), (top, _), row = self._rod_bounds()
        xm = 0.5 * (x0 + x1)
        return [[xm, top + (i + 0.15) * row] for i in range(3)]  # each label hangs below its anchor

    def _diagram_geometry(self) -> dict:
        a1 = self.alpha_max
        t0, t1 = self.theta_range
        g = {"x_left": -0.03 * a1, "y_bottom": -self.k * t0, "y_top": -self.k * t1}
        # label anchors: rerun draws a point's label just below the point (box centre ~12 px,
        # _DROP of alpha_max in the default diagram, under it)
        g["alpha_tick_y"] = g["y_bottom"] + 0.02 * a1  # the alpha tick labels hang below the frame
        g["alpha_title_y"] = g["y_bottom"] + 0.075 * a1
        g["bottom"] = g["alpha_title_y"] + 2.5 * _DROP * a1  # the view's lower bound: below the title
        g["header_y"] = g["y_top"] - 0.075 * a1  # the theta title and the readout, above the frame
        g["top"] = g["header_y"] - 0.5 * _DROP * a1
        g["theta_tick_x"] = g["x_left"] - 0.05 * a1
        return g

    def blueprint(self):
        """The default blueprint: rod and jump log (left), diagram and scalar plots (right),
        ``step`` the selected timeline; named after the scenario."""
        rrb = self._rr.blueprint
        g = self._diagram_geometry()
        a1 = self.alpha_max
        xr, yr, _ = self._rod_bounds()
        rod = rrb.Spatial2DView(
            name="rod: DER (blue up, orange down) over the reference (grey)", origin="/rod",
            visual_bounds=rrb.VisualBounds2D(x_range=xr, y_range=yr),
        )
        diagram = rrb.Spatial2DView(
            name="bifurcation diagram: tip angle θ(1) vs load α", origin="/", contents=["/diagram/**", "/reference/**"],
            visual_bounds=rrb.VisualBounds2D(x_range=[g["theta_tick_x"] - 0.06 * a1, 1.04 * a1],
                                             y_range=[g["top"], g["bottom"]]),
        )

        def series(title, *keys):
            return rrb.TimeSeriesView(name=title, origin="/scalars", contents=[f"/scalars/{k}" for k in keys])

        # the tip angle first: on a snap timeline its tab shows the snap's own tip angle (the
        # ramp's scalars have no values there, and an empty first tab was a bare -1..1 axis)
        plots = rrb.Tabs(
            series("tip angle θ(1) [rad] (snap: θ(1) per frame)", "tip_angle", "snap_tip_angle"),
            series("load α", "alpha"),
            series("clamp curvature θ'(0) [1/L]", "clamp_curvature"),
            series("energy [K/L] (snap: per frame)", "energy", "snap_energy"),
            series("tip position [L]", "tip_x", "tip_y"), series("path leg", "leg"),
            series("residual [rad]", "residual"), series("iterations", "iterations"),
            active_tab=0,
        )
        # the body column only (the entity path and level took half the width and cut the body,
        # with its "watch it on timeline snapK", off)
        kinds = rrb.components.TextLogColumn
        log = rrb.TextLogView(
            name="jumps and legs", origin="/events",
            columns=rrb.TextLogColumns(text_log_columns=[kinds("EntityPath", visible=False), kinds("LogLevel", visible=False),
                                                         kinds("Body", visible=True)]),
        )
        layout = rrb.Horizontal(
            rrb.Vertical(rod, log, row_shares=[3, 1]),
            rrb.Vertical(diagram, plots, row_shares=[3, 2]),
            column_shares=[2, 3], name=f"drod ramp: {self.name}",
        )
        return rrb.Blueprint(layout, rrb.TimePanel(timeline="step"), rrb.SelectionPanel(state="collapsed"))

    def _dxy(self, alpha, theta) -> list[float]:
        return [float(alpha), -self.k * float(theta)]

    def _log_static(self) -> None:
        rr = self._rr
        grey = PALETTE["frame"]
        # the clamp: a wall at x = 0 with hatching behind it, and the clamp point (no label: it
        # sat on the hatching)
        wall = [[0.0, -0.06], [0.0, 0.06]]
        hatch = [[[0.0, y], [-0.025, y + 0.025]] for y in np.linspace(-0.06, 0.035, 5)]
        self.rec.log("rod/clamp", rr.LineStrips2D([wall] + hatch, colors=[grey], radii=[0.003]), static=True)
        self.rec.log("rod/clamp/point", rr.Points2D([[0.0, 0.0]], radii=[0.012], colors=[grey]), static=True)
        # diagram axes: frame, ticks, tick labels (plain numbers) and the two axis titles
        g = self._diagram_geometry()
        a1 = self.alpha_max
        t0, t1 = self.theta_range
        frame = [[g["x_left"], g["y_top"]], [g["x_left"], g["y_bottom"]], [a1, g["y_bottom"]]]
        ticks, labels, at = [], [], []
        for a in _nice_ticks(0.0, a1):
            ticks.append([[a, g["y_bottom"]], [a, g["y_bottom"] + 0.015 * a1]])
            at.append([a, g["alpha_tick_y"]])
            labels.append(f"{a:g}")
        for t in _nice_ticks(t0, t1):
            ticks.append([[g["x_left"], -self.k * t], [g["x_left"] - 0.015 * a1, -self.k * t]])
            at.append([g["theta_tick_x"], -self.k * t - _DROP * a1])  # the label centred on its tick
            labels.append(f"{t:g}")
        at += [[0.5 * a1, g["alpha_title_y"]], [g["x_left"] + 0.12 * a1, g["header_y"]]]
        labels += ["load α", "tip angle θ(1) [rad]"]
        self.rec.log("diagram/axes", rr.LineStrips2D([frame] + ticks, colors=[grey], radii=[0.6e-3 * a1]), static=True)
        self.rec.log("diagram/axes/labels", rr.Points2D(at, labels=labels, radii=[0.0], colors=[grey], show_labels=True),
                     static=True)

    def log_reference(self, branch) -> None:
        """The reference diagram (static) and, kept for :meth:`on_equilibrium`, the branch whose
        shapes are drawn under the DER's."""
        rr = self._rr
        self.branch = branch
        self._problem = branch.problem()
        strips: dict[str, list] = {}
        for stable, pts in _stability_runs(branch):
            strips.setdefault("stable" if stable else "unstable", []).append(np.column_stack([pts[:, 0], -self.k * pts[:, 1]]))
        for label, lines in strips.items():
            color, radius = (PALETTE["reference"], 1.6) if label == "stable" else (PALETTE["unstable"], 0.9)
            self.rec.log(f"reference/branch/{label}",
                         rr.LineStrips2D(lines, colors=[color], radii=[radius * 1e-3 * self.alpha_max], draw_order=_Z_REFERENCE),
                         static=True)
        if branch.folds:
            fp = [self._dxy(f.alpha, f.tip_angle) for f in branch.folds]
            self.rec.log("reference/folds", rr.Points2D(fp, radii=[4e-3 * self.alpha_max], colors=[PALETTE["fold"]],
                                                        draw_order=_Z_FOLD), static=True)
            # each label beside its fold on the side its nose points to (an upper fold, an alpha
            # maximum, noses right; a lower fold left), where the branch leaves room
            at, labels = [], []
            for f, (x, y) in zip(branch.folds, fp):
                text = f"{f.kind} fold α {'=' if f.located else '≈'} {f.alpha:.5g}"
                side = 1.0 if f.kind == "upper" else -1.0
                at.append([x + side * self._beside(text), y - _DROP * self.alpha_max])
                labels.append(text)
            self.rec.log("reference/folds/labels", rr.Points2D(at, labels=labels, radii=[0.0], colors=[PALETTE["fold"]],
                                                               show_labels=True), static=True)

    def _beside(self, text: str) -> float:
        """Horizontal offset (diagram units) of a label's centre that puts its near edge 2 % of
        alpha_max from the point it names."""
        return (0.02 + 0.5 * _CHAR * len(text)) * self.alpha_max

    def _reference_shape(self, record):
        """(201, 2) view-coordinate centreline of the reference solution matching ``record``, or None.

        Each stable piece holding ``record.alpha`` is interpolated linearly along the branch (no
        Newton: microseconds), the one whose theta at the DER's edge midpoints is nearest the DER's
        edge angles is taken if within _MATCH_TOL, and Newton-refined only near its folds, where
        linear interpolation errs most (theta ~ sqrt(alpha_fold - alpha))."""
        br = self.branch
        if br is None or record.phi is None:
            return None
        phi = np.asarray(record.phi, float)
        E_edge, E_draw = self._evaluators(phi.size)
        # the one rule for "which reference state is this DER state?" (drod.reference.match_state,
        # the ramp check's and the plots' too), on the pieces' linear interpolation (microseconds)
        match = match_state(br, float(record.alpha), edge_angles=phi, tol=_MATCH_TOL, refine=False)
        if match is None:
            return None
        piece, sol, best_d = match
        th = sol.theta_nodes
        near = [f.alpha for f in (piece.lower_fold, piece.upper_fold) if f is not None]
        if any(abs(record.alpha - fa) <= _REFINE_NEAR_FOLD * fa for fa in near):
            from drod.reference import newton_fixed_p

            # Newton at fixed alpha (no stability analysis: ~1 ms, against ~50 ms for
            # piece.solution_at; one BLAS thread, as the reference solver itself, since threaded
            # BLAS on these 100-300 node systems is slower on a loaded machine); kept only if it
            # stays on the DER state's side of the fold
            with blas_threads(1):
                ref = newton_fixed_p(self._problem, th, float(record.alpha))
            if ref is None or float(np.max(np.abs(E_edge @ ref - phi))) > best_d + 0.1 * _MATCH_TOL:
                return None
            th = ref
        g = br.grid
        return np.column_stack([E_draw @ (g.Q @ np.cos(th)), -(E_draw @ (g.Q @ np.sin(th)))])

    def _evaluators(self, segments: int):
        """Matrices that evaluate a function given at the branch's Chebyshev nodes at the DER's
        edge midpoints (N, M+1) and at 201 points along the rod (201, M+1); built once per N."""
        cache = getattr(self, "_eval_cache", None)
        if cache is None or cache[0] != segments:
            from numpy.polynomial import chebyshev as C

            g = self.branch.grid
            s_edge = (np.arange(segments) + 0.5) / segments
            s_draw = np.linspace(0.0, 1.0, 201)
            cache = (segments, C.chebvander(2 * s_edge - 1, g.m) @ g.V_inv, C.chebvander(2 * s_draw - 1, g.m) @ g.V_inv)
            self._eval_cache = cache
        return cache[1], cache[2]

    # -- observer -----------------------------------------------------------------------------
    def on_equilibrium(self, record, state) -> None:
        rr = self._rr
        rec = self.rec
        rec.reset_time()
        rec.set_time("step", sequence=int(record.index))
        leg = int(getattr(state, "leg", 0))
        color = PALETTE["up"] if record.direction == "up" else PALETTE["down"]
        if leg != self._leg:
            # a resumed part's first record is not where its leg began
            where = "resumed at" if self._leg is None and record.index > 0 else "from"
            self._leg = leg
            if self.load_path and leg + 1 < len(self.load_path):
                a, b = self.load_path[leg], self.load_path[leg + 1]
                text = f"leg {leg}: ramp {record.direction} from α = {a:g} to {b:g} ({where} step {record.index})"
            else:
                text = f"leg {leg}: ramp {record.direction} ({where} step {record.index})"
            rec.log("events/legs", rr.TextLog(text, level=rr.TextLogLevel.INFO))
        xy = np.asarray(record.nodes, dtype=float) * np.array([1.0, -1.0])
        self._strips("step", "rod/shape", xy, color, 0.004, _Z_TRACE)
        status = f"step {record.index}, leg {leg} ({record.direction}), α = {record.alpha:.6g}"
        self._label("step", "rod/status", self._header[0], status, color)
        ref = self._reference_shape(record)
        if ref is not None:
            self._strips("step", "rod/reference", ref, PALETTE["reference"], 0.009, _Z_REFERENCE)
        elif self.branch is not None:
            rec.log("rod/reference", rr.Clear(recursive=False))
            self._styled.pop(("step", "rod/reference"), None)  # cleared: the next one is logged whole
        rec.log("scalars/leg", rr.Scalars(float(leg)))  # row by row: equilibria.csv has no leg
        # the diagram: this stretch's strip, logged in blocks of _BLOCK points (each block starts
        # at the previous one's last point), so that a step logs at most _BLOCK points, and only
        # the current block is held here (the full ones are on disk)
        p = self._dxy(record.alpha, record.tip_angle)
        seg = self._segment
        if seg is None or seg["color"] != color:
            seg = self._segment = {"first": int(record.index), "count": 0, "block": 0, "tail": [], "color": color}
        block = seg["count"] // _BLOCK
        if block != seg["block"]:
            seg["tail"], seg["block"] = seg["tail"][-1:], block
        seg["tail"].append(p)
        seg["count"] += 1
        self._strips("step", f"diagram/der/seg{seg['first']}/{block}", seg["tail"], color, 1.5e-3 * self.alpha_max,
                     _Z_TRACE)
        self._queue_csv_row(int(record.index), float(record.alpha), float(record.tip_angle),
                            [float(getattr(record, key)) for key in self.SCALARS])
        # on disk before the run directory checkpoints this step (the recorder is called first):
        # a killed run's recording then holds every step its checkpoint holds, but for what
        # _queue_csv_row still holds (equilibria.csv's values of at most the last 15 steps)
        rec.flush()

    def on_jump(self, jump, state) -> None:
        rr = self._rr
        rec = self.rec
        self._jumps += 1
        k = self._jumps
        b, a = jump.before, jump.after
        rec.reset_time()
        rec.set_time("step", sequence=int(a.index))
        # the hint first: the log's body column is as wide as the view, and the rest may be cut
        text = (
            f"jump {jump.direction} at α = {jump.alpha:.8g}: watch it on timeline snap{k}; "
            f"tip angle {b.tip_angle:.5g} → {a.tip_angle:.5g} rad, clamp curvature {b.clamp_curvature:.6g} → "
            f"{a.clamp_curvature:.6g} (bracket {jump.bracket[0]:.8g}..{jump.bracket[1]:.8g})"
        )
        rec.log("events/jumps", rr.TextLog(text, level=rr.TextLogLevel.WARN))
        p0, p1 = self._dxy(b.alpha, b.tip_angle), self._dxy(a.alpha, a.tip_angle)
        arrow = rr.Arrows2D(origins=[p0], vectors=[[p1[0] - p0[0], p1[1] - p0[1]]], colors=[PALETTE["snap"]],
                            radii=[2e-3 * self.alpha_max], draw_order=_Z_ARROW)
        # its label beside the arrow's middle, on the side its fold's nose points to (an up-jump
        # leaves an upper fold, nosing right), half a jump away from the fold's own label
        tag = f"snap{k} {jump.direction}"
        side = 1.0 if jump.direction == "up" else -1.0
        tag_at = [[0.5 * (p0[0] + p1[0]) + side * self._beside(tag), 0.5 * (p0[1] + p1[1]) - _DROP * self.alpha_max]]
        tag_label = rr.Points2D(tag_at, labels=[tag], radii=[0.0], colors=[PALETTE["snap"]], show_labels=True)
        rec.log(f"diagram/jumps/{k}", arrow)
        rec.log(f"diagram/jumps/{k}/label", tag_label)
        self._segment = None  # the next equilibrium starts a new strip
        if b.phi is None or a.phi is None or self.n is None:
            rec.flush()
            return
        motion = snap_motion(self.n, jump, params=self.snap_params)
        line = f"snap{k}"
        rec.reset_time()
        rec.set_time(line, sequence=0)
        ends = [np.asarray(b.nodes, float) * [1.0, -1.0], np.asarray(a.nodes, float) * [1.0, -1.0]]
        # the jump's arrow and log line on its own timeline too, for the diagram's dot to run along
        rec.log(f"diagram/jumps/{k}", arrow)
        rec.log(f"diagram/jumps/{k}/label", tag_label)
        rec.log("events/snap", rr.TextLog(text, level=rr.TextLogLevel.WARN))
        rec.log("rod/snap_ends", rr.LineStrips2D(ends, colors=[PALETTE["before"], PALETTE["after"]], radii=[0.003],
                                                 draw_order=_Z_REFERENCE))
        rows = self._label_rows()
        rec.log("rod/legend", rr.Points2D(rows[1:], labels=["gold: before (fold side)", "grey: after (landing)"],
                                          colors=[PALETTE["before"], PALETTE["after"]], radii=[0.0], show_labels=True))
        from drod.der import model as dm

        model = dm.RodModel(self.n, motion.phi.shape[1])
        F = len(motion.phi)
        note = "" if motion.settled else " (did not settle within the step cap)"
        shapes = [dm.nodes(phi) * np.array([1.0, -1.0]) for phi in motion.phi]
        labels = [f"snap{k} {jump.direction} at α = {a.alpha:.6g}: frame {f + 1}/{F}, pseudo-time "
                  f"{motion.pseudo_time[f]:.0f}{note}" for f in range(F)]
        dots = [self._dxy(a.alpha, tip) for tip in motion.tip_angle]
        # frame 0 whole (with its style, as a step's first row), the other frames as columns: one
        # call per entity instead of one row per frame and entity (~0.1 ms each in rerun's
        # bindings); the style of frames 1.. is frame 0's, by latest-at, as when logged row by row
        self._strips(line, "rod/snap", shapes[0], PALETTE["snap"], 0.005, _Z_TRACE)
        self._label(line, "rod/status", rows[0], labels[0], PALETTE["snap"])
        self._point(line, "diagram/current", dots[0], PALETTE["snap"])
        later = [rr.TimeColumn(line, sequence=np.arange(1, F))]
        rec.send_columns("rod/snap", indexes=later, columns=rr.LineStrips2D.columns(strips=shapes[1:]))
        rec.send_columns("rod/status", indexes=later, columns=rr.Points2D.columns(labels=labels[1:]))
        rec.send_columns("diagram/current", indexes=later, columns=rr.Points2D.columns(positions=dots[1:]))
        every = [rr.TimeColumn(line, sequence=np.arange(F))]
        rec.send_columns("scalars/snap_tip_angle", indexes=every,
                         columns=rr.Scalars.columns(scalars=np.asarray(motion.tip_angle, float)))
        energy = [dm.energy(model, phi, float(a.alpha)) for phi in motion.phi]
        rec.send_columns("scalars/snap_energy", indexes=every, columns=rr.Scalars.columns(scalars=energy))
        rec.flush()

    def _queue_csv_row(self, index: int, alpha: float, tip_angle: float, scalars: list) -> None:
        """What a step shows of equilibria.csv's values (the SCALARS, the diagram's current-state
        dot and its readout), queued and sent as columns after every step k _CSV_BLOCK - 1 and at
        close: the same rows as one log call each per step, at ~1/_CSV_BLOCK of the calls. A dot's
        or readout's first row on the step timeline (its style) is logged at once."""
        self._csv_rows["scalars"].append((index, scalars))
        p = self._dxy(alpha, tip_angle)
        readout = f"step {index}: α = {alpha:.5g}, θ(1) = {tip_angle:.4g} rad"
        if self._styled.get(("step", "diagram/current")) != PALETTE["current"]:
            self._point("step", "diagram/current", p, PALETTE["current"])
        else:
            self._csv_rows["dots"].append((index, p))
        if self._styled.get(("step", "diagram/readout")) != (PALETTE["current"], tuple(self._readout_at)):
            self._label("step", "diagram/readout", self._readout_at, readout, PALETTE["current"])
        else:
            self._csv_rows["readouts"].append((index, readout))
        if index % _CSV_BLOCK == _CSV_BLOCK - 1:
            self._send_csv_rows()

    def _send_csv_rows(self) -> None:
        """The queued rows of _queue_csv_row, one column per entity."""
        rr = self._rr
        q, self._csv_rows = self._csv_rows, {"scalars": [], "dots": [], "readouts": []}

        def steps(rows):
            return [rr.TimeColumn("step", sequence=np.array([r[0] for r in rows], dtype=np.int64))]

        if q["scalars"]:
            values = np.array([r[1] for r in q["scalars"]], dtype=float)
            for j, key in enumerate(self.SCALARS):
                self.rec.send_columns(f"scalars/{key}", indexes=steps(q["scalars"]),
                                      columns=rr.Scalars.columns(scalars=values[:, j]))
        if q["dots"]:
            self.rec.send_columns("diagram/current", indexes=steps(q["dots"]),
                                  columns=rr.Points2D.columns(positions=[r[1] for r in q["dots"]]))
        if q["readouts"]:
            self.rec.send_columns("diagram/readout", indexes=steps(q["readouts"]),
                                  columns=rr.Points2D.columns(labels=[r[1] for r in q["readouts"]]))

    def backfill_csv_rows(self, rows: Sequence[dict]) -> None:
        """For a resumed run, before its first step: what :meth:`_queue_csv_row` queues for the
        checkpointed steps that a killed part's recording may lack, sent again and flushed. A part
        sends its queue after every step k _CSV_BLOCK - 1 and when closed, so a part killed
        (kill -9) after its checkpoint counted K steps lacks at most the rows of steps
        _CSV_BLOCK floor(K / _CSV_BLOCK) .. K - 1. ``rows``: equilibria.csv's rows of the K
        checkpointed steps (dicts, as drod.ramp.output.RunDirectory.read_records gives them; the
        CSV round-trips floats exactly), so a step sent twice (the part was closed, or the step was
        an earlier part's) carries the same values twice."""
        for r in rows[_CSV_BLOCK * (len(rows) // _CSV_BLOCK):]:
            self.rec.reset_time()
            self.rec.set_time("step", sequence=int(r["index"]))
            self._queue_csv_row(int(r["index"]), float(r["alpha"]), float(r["tip_angle"]),
                                [float(r[key]) for key in self.SCALARS])
        self._send_csv_rows()
        self.rec.flush()

    # -- logging with the style sent only when it changes --------------------------------------
    def _strips(self, timeline: str, entity: str, pts, color, radius: float, z: float) -> None:
        rr = self._rr
        style = (color, radius, z)
        # one strip as a (1, P, 2) array: rerun's numpy path (the same arrow array as a list of one
        # strip, built in ~3/4 of the time)
        strips = np.asarray(pts, dtype=float)[None]
        if self._styled.get((timeline, entity)) != style:
            self.rec.log(entity, rr.LineStrips2D(strips, colors=[color], radii=[radius], draw_order=z))
            self._styled[(timeline, entity)] = style
        else:
            self.rec.log(entity, rr.LineStrips2D.from_fields(strips=strips))

    def _label(self, timeline: str, entity: str, at, text: str, color) -> None:
        """A label-only point (radius 0) at the fixed place ``at``."""
        rr = self._rr
        style = (color, tuple(at))
        if self._styled.get((timeline, entity)) != style:
            self.rec.log(entity, rr.Points2D([at], labels=[text], colors=[color], radii=[0.0], show_labels=True))
            self._styled[(timeline, entity)] = style
        else:
            self.rec.log(entity, rr.Points2D.from_fields(labels=[text]))

    def _point(self, timeline: str, entity: str, p, color) -> None:
        """The diagram's current-state dot."""
        rr = self._rr
        if self._styled.get((timeline, entity)) != color:
            self.rec.log(entity, rr.Points2D([p], radii=[6e-3 * self.alpha_max], colors=[color], draw_order=_Z_CURRENT))
            self._styled[(timeline, entity)] = color
        else:
            self.rec.log(entity, rr.Points2D.from_fields(positions=[p]))

    def close(self, *, compact: bool = False) -> None:
        """Flush and close the file. ``compact`` is kept for callers of the old signature and
        ignored: the file is no longer rewritten at the end (``rerun rrd optimize`` loads it
        whole, and the recording is meant to cost what the ramp does)."""
        self._send_csv_rows()
        self.rec.flush()
        self.rec.disconnect()
        del self.rec


def _rod_extent(branch, alpha_max: float, n: float | None) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) in view coordinates (y down) of every shape the rod takes on the load path:
    the reference branch's states up to alpha_max (each branch point's centreline at its
    Chebyshev nodes), the clamp's wall, and the rest circle. Without a branch: the rest circle and
    a rod hanging straight down, swinging to either side (the widest a rod of length 1 can reach
    below its clamp)."""
    xs, ys = [-0.03, 0.0], [-0.06, 0.06]  # the wall and its hatching
    if n:
        R = 1.0 / (2.0 * math.pi * abs(n))  # the rest circle: centre (0, R) in view coordinates
        xs += [-R, R]
        ys += [0.0, 2.0 * R]
    if branch is not None and len(branch):
        g = branch.grid
        for nd in branch.nodes():
            if nd.alpha > 1.02 * alpha_max:
                continue
            th = np.asarray(nd.theta, float)
            x, y = g.Q @ np.cos(th), -(g.Q @ np.sin(th))
            xs += [float(x.min()), float(x.max())]
            ys += [float(y.min()), float(y.max())]
    else:
        xs += [-0.5, 0.5]
        ys += [1.0]
    return min(xs), max(xs), min(ys), max(ys)


def _nice_ticks(lo: float, hi: float, count: int = 5) -> list[float]:
    """About ``count`` round tick values in [lo, hi] (steps of 1, 2 or 5 times a power of 10)."""
    span = hi - lo
    if not span > 0:
        return [lo]
    raw = span / count
    mag = 10.0 ** math.floor(math.log10(raw))
    step = next(m * mag for m in (1, 2, 5, 10) if m * mag >= raw)
    first = math.ceil(lo / step) * step
    return [round(first + i * step, 10) for i in range(int(math.floor((hi - first) / step)) + 1)]


def _stability_runs(branch) -> list[tuple[bool, np.ndarray]]:
    """The branch in (alpha, tip angle) as runs of equal stability, (stable, (K, 2) points), in
    branch order, the runs meeting at the folds (drod.reference.Branch.nodes)."""
    runs, cur, cur_st = [], [], None
    for nd in branch.nodes():
        pt = [nd.alpha, float(nd.theta[-1])]  # theta(1): the last Chebyshev node is s = 1
        if nd.stable is None:  # a fold ends one run and starts the next
            cur.append(pt)
            if len(cur) >= 2:
                runs.append((cur_st, np.asarray(cur)))
            cur, cur_st = [pt], None
            continue
        if cur_st is not None and nd.stable != cur_st:
            runs.append((cur_st, np.asarray(cur)))
            cur = [cur[-1]]
        cur_st = nd.stable
        cur.append(pt)
    if len(cur) >= 2 and cur_st is not None:
        runs.append((cur_st, np.asarray(cur)))
    return runs


# ---------------------------------------------------------------------------------------------
# the recording as the real viewer draws it


class ViewerUnavailable(RuntimeError):
    """The headless rerun viewer could not be started; the message says what blocks it."""


def viewer_screenshots(rrd, outdir, shots: Sequence[tuple[str, int]], *, views: Sequence[str] = ("rod", "bifurcation"),
                       size: str = "1600x1000", settle: float = 1.5) -> dict:
    """Screenshots of the recording ``rrd`` as the real rerun viewer draws it, headless (software
    Vulkan: Mesa's lavapipe, ``apt-get install mesa-vulkan-drivers``).

    For each (timeline, index) of ``shots`` the viewer seeks there (paused) and saves one PNG per
    view whose name starts with one of ``views`` (the rod view and the diagram by default) as
    ``outdir/<timeline>-<index>-<view prefix>.png``, and the whole window as
    ``outdir/<timeline>-<index>.png``. Returns {(timeline, index, prefix or "window"): path}.
    The viewer runs with its own empty settings and state directories (under ``outdir``), so a
    layout stored by an earlier session cannot replace the recording's blueprint. Raises
    :class:`ViewerUnavailable` saying what blocks it when the viewer cannot run."""
    import socket
    import time

    import rerun as rr

    if not hasattr(rr, "Viewer"):
        raise ViewerUnavailable(f"rerun-sdk {rr.__version__} has no rerun.Viewer (needs rerun-sdk >= 0.46)")
    import shutil
    import sys

    exe = Path(sys.executable).with_name("rerun")
    exe = str(exe) if exe.exists() else shutil.which("rerun")
    if exe is None:
        raise ViewerUnavailable("no rerun viewer executable next to the Python interpreter or on PATH")
    out = Path(outdir)
    out.mkdir(parents=True, exist_ok=True)
    home = out / "viewer-home"
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env_keys = ("XDG_CONFIG_HOME", "XDG_DATA_HOME", "XDG_CACHE_HOME", "XDG_STATE_HOME", "XDG_RUNTIME_DIR")
    saved = {k: os.environ.get(k) for k in env_keys}
    for k in env_keys:
        d = home / k.lower()
        d.mkdir(parents=True, exist_ok=True)
        if k == "XDG_RUNTIME_DIR":
            d.chmod(0o700)
        os.environ[k] = str(d)
    try:
        viewer = rr.Viewer.spawn(headless=True, port=port, hide_welcome_screen=True, executable_path=exe,
                                 extra_args=["--bind", "127.0.0.1", "--window-size", size])
    except Exception as exc:  # the viewer's own reason, e.g. "No graphics adapter was found"
        raise ViewerUnavailable(
            f"the headless rerun viewer did not start ({type(exc).__name__}: {exc}); it needs a Vulkan driver, "
            "e.g. Mesa's software one: apt-get install -y mesa-vulkan-drivers") from exc
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    paths = {}
    try:
        _patient(viewer.open, str(Path(rrd).resolve()))
        time.sleep(2 * settle)  # the blueprint applies after the file's initial load
        ids = {}
        for vw in _patient(viewer.get_state).views:
            for prefix in views:
                if str(vw.name).startswith(prefix):
                    ids[prefix] = vw.view_id
        missing = [p for p in views if p not in ids]
        if missing:
            raise ViewerUnavailable(f"the viewer shows no view named {missing[0]!r}... (the blueprint did not load)")
        for timeline, index in shots:
            _patient(viewer.set_time, timeline, sequence=int(index), play_state="paused")
            time.sleep(settle)
            for prefix, vid in ids.items():
                path = out / f"{timeline}-{index}-{prefix}.png"
                _patient(viewer.save_screenshot, str(path.resolve()), vid)
                paths[(timeline, int(index), prefix)] = path
            path = out / f"{timeline}-{index}.png"
            _patient(viewer.save_screenshot, str(path.resolve()))
            paths[(timeline, int(index), "window")] = path
    finally:
        viewer.quit()
    return paths


def _patient(call, *args, attempts: int = 3, **kwargs):
    """``call(*args, **kwargs)``, tried again on a timeout: each viewer request waits at most 15 s,
    which a software renderer on a loaded machine can exceed (seen at a load average of 9 on 2
    cores); three attempts, then the timeout stands."""
    for k in range(attempts):
        try:
            return call(*args, **kwargs)
        except Exception as exc:  # rerun's timeout ("Deadline expired ..."), whichever class it comes as
            if k == attempts - 1 or not ("Timeout" in type(exc).__name__ or "Deadline expired" in str(exc)):
                raise
