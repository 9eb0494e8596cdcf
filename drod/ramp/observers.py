"""Observers of a load ramp: swappable reporting back ends.

A ramp (:func:`drod.ramp.run_ramp`) calls ``on_equilibrium(record, state)`` for every
accepted equilibrium (a :class:`drod.ramp.engine.Record`, its shape in ``record.nodes``) and
``on_jump(jump, state)`` (a :class:`drod.ramp.engine.Jump`) for every jump; it never prints or logs itself.
Here: a terminal progress bar, and a rerun recording (rerun is imported lazily, only when that
observer is made), with the damped motion of each snap computed for the recording only
(:func:`snap_motion`), never in the solver's path.
"""

from __future__ import annotations

import math
import sys
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence, TextIO

import numpy as np

__all__ = ["ProgressBar", "RerunRecorder", "SnapParams", "SnapMotion", "snap_motion", "run_recording_id",
           "RECORDING_ID_FILE"]


class ProgressBar:
    """One-line progress bar on a terminal; silent when ``stream`` is not a TTY.

    Progress is measured along the load path: the alpha distance ramped so far over the path's
    total length.
    """

    def __init__(self, path: Sequence[float], *, label: str = "", stream: TextIO | None = None, width: int = 30):
        self.path = [float(a) for a in path]
        self.total = sum(abs(b - a) for a, b in zip(self.path, self.path[1:]))
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.enabled = bool(getattr(self.stream, "isatty", lambda: False)())
        self.jumps = 0

    def _done(self, leg: int, alpha: float) -> float:
        done = sum(abs(b - a) for a, b in zip(self.path[:leg], self.path[1 : leg + 1]))
        if leg < len(self.path) - 1:
            done += abs(alpha - self.path[leg])
        return min(done / self.total, 1.0) if self.total > 0 else 1.0

    def on_equilibrium(self, record, state) -> None:
        if not self.enabled:
            return
        frac = self._done(state.leg, record.alpha)
        filled = int(round(frac * self.width))
        bar = "#" * filled + "-" * (self.width - filled)
        self.stream.write(
            f"\r{self.label} [{bar}] {100 * frac:5.1f}%  {record.direction:>4} alpha={record.alpha:10.4f}  jumps={self.jumps} "
        )
        self.stream.flush()

    def on_jump(self, jump, state) -> None:
        self.jumps += 1

    def close(self) -> None:
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


# ---------------------------------------------------------------------------------------------
# the damped motion of a snap (for the recording only)


@dataclass(frozen=True)
class SnapParams:
    """Numerics of the damped pseudo-dynamics that animates a snap (validated).

    The motion is M phi'' = -grad E(phi) - c M phi' at the landing load, leapfrog with the
    relaxation's own fictitious masses M (Gershgorin bounds, drod.der.model.RodModel.gershgorin),
    from the fold-side state to the landing state. It is pseudo-time, not physical time: the masses
    are chosen for the stability of the explicit step, not the rod's inertia.
    """

    # Frames kept per snap: enough for a smooth playback at 30 frames/s for two seconds.
    frames: int = 60
    # Damping ratio of the landing state's slowest mode: 0.5 is underdamped (the coil overshoots
    # and rings a little, ~16 % per swing) yet settles within ~2 periods.
    damping_ratio: float = 0.5
    # Displacement (rad, max norm) of the start along the fold-side state's softest mode. The
    # ramp stops within fold_tol (1e-6) of the fold, where the state creeps away at a rate
    # ~ sqrt(alpha - alpha_fold): ~40000 steps for n = 2, N = 50, before the snap (a few hundred
    # steps) starts. 0.1 rad, 3 % of a coil's unwinding (~3 rad), starts it within ~2000 steps.
    nudge: float = 0.1
    # Fraction of the leapfrog's stability bound dt < 2 (as the relaxation's dt_factor).
    dt_factor: float = 0.9
    # The motion has settled when every angle is within this distance (rad) of the landing state
    # and moves less than settle_tol / 10 per step: a thousandth of a coil, invisible in a frame.
    settle_tol: float = 1e-3
    # Step cap in units of N: the settling time scales like 1/sqrt(lowest eigenvalue) ~ N; the
    # n = 2, N = 50 snaps settle in ~45 N steps; 2000 N bounds a pathological case (~2 s at N = 50).
    max_steps_per_segment: int = 2000

    def __post_init__(self):
        if not (isinstance(self.frames, int) and self.frames >= 2):
            raise ValueError(f"snap frames must be an integer >= 2, got {self.frames!r}")
        for name in ("damping_ratio", "nudge", "dt_factor", "settle_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"snap {name} must be a finite number > 0, got {v!r}")
        if self.dt_factor >= 1.0:
            raise ValueError(f"snap dt_factor must be < 1 (stability), got {self.dt_factor!r}")
        if not (isinstance(self.max_steps_per_segment, int) and self.max_steps_per_segment >= 1):
            raise ValueError(f"snap max_steps_per_segment must be a positive integer, got {self.max_steps_per_segment!r}")


@dataclass(frozen=True, eq=False)
class SnapMotion:
    """A snap as a sequence of shapes: ``phi`` (F, N) edge angles [rad], ``pseudo_time`` (F,)
    (leapfrog time, arbitrary units), ``tip_angle`` (F,) [rad]. Frames are spaced evenly in the
    change of shape (cumulative max-norm change of phi), so the fast unwinding gets as many frames
    as the slow start and the ringing; the first frame is the fold-side state, the last the landing
    state. ``settled`` is False when the dynamics did not reach the landing state within the step
    cap (the last frame is still the landing state); ``steps`` counts leapfrog steps."""

    phi: np.ndarray
    pseudo_time: np.ndarray
    tip_angle: np.ndarray
    settled: bool
    steps: int


def _softest_mode(diag: np.ndarray, off: np.ndarray, guess: np.ndarray) -> np.ndarray:
    """Eigenvector of the lowest eigenvalue of the tridiagonal (diag, off), by inverse iteration
    from ``guess``; near a fold that eigenvalue is ~0 and the iteration converges in a few steps."""
    from drod.der.tridiag import thomas_solve

    x = guess / max(float(np.max(np.abs(guess))), 1e-300)
    for _ in range(6):  # the fold-side state's lowest eigenvalue is ~1e-3 of the next: 6 steps suffice
        y = thomas_solve(diag, off, x)
        if y is None or not np.all(np.isfinite(y)):
            return x
        x = y / max(float(np.max(np.abs(y))), 1e-300)
    return x


def snap_motion(n: float, jump, *, params: SnapParams | None = None) -> SnapMotion:
    """The damped motion of ``jump`` (a :class:`drod.ramp.engine.Jump` whose records carry
    ``phi``) at its landing load: from the fold-side state ``jump.before.phi`` nudged along its
    softest mode to the landing state ``jump.after.phi``; see :class:`SnapParams`."""
    from drod.der import model as dm
    from drod.der import tridiag

    p = params if params is not None else SnapParams()
    b, a = np.asarray(jump.before.phi, float), np.asarray(jump.after.phi, float)
    if b.shape != a.shape or b.ndim != 1:
        raise ValueError("the jump's records must carry edge angles phi of one shape (N,)")
    N = b.size
    alpha = float(jump.after.alpha)
    model = dm.RodModel(n, N)
    mass = model.gershgorin(alpha)
    r = 1.0 / np.sqrt(mass)
    diag, off = dm.hessian(model, a, alpha)
    lam = tridiag.min_eigenvalue(diag * r * r, off * r[:-1] * r[1:])  # slowest mode of M^-1 H
    c = 2.0 * p.damping_ratio * math.sqrt(max(lam, 0.0))
    dt = 2.0 * p.dt_factor
    keep, kick = (1.0 - 0.5 * c * dt) / (1.0 + 0.5 * c * dt), dt / (1.0 + 0.5 * c * dt)  # semi-implicit drag
    mode = _softest_mode(*dm.hessian(model, b, alpha), a - b)
    if float(mode @ (a - b)) < 0:
        mode = -mode
    phi, v = b + p.nudge * mode, np.zeros(N)
    # keep a state whenever it has moved visibly (1/10 of a frame's share of a coil) since the last
    kept, times, step = [b.copy(), phi.copy()], [0.0, 0.0], 0
    thr = 0.1 * float(np.max(np.abs(a - b))) / p.frames
    settled = False
    for step in range(1, p.max_steps_per_segment * N + 1):
        v = keep * v - kick * dm.gradient(model, phi, alpha) / mass
        phi = phi + dt * v
        if np.max(np.abs(phi - kept[-1])) > thr:
            kept.append(phi.copy())
            times.append(step * dt)
        if step % 10 == 0 and np.max(np.abs(phi - a)) < p.settle_tol and np.max(np.abs(dt * v)) < 0.1 * p.settle_tol:
            settled = True
            break
    kept.append(a.copy())
    times.append(step * dt)
    K = np.asarray(kept)
    arc = np.concatenate(([0.0], np.cumsum(np.max(np.abs(np.diff(K, axis=0)), axis=1))))
    idx = np.searchsorted(arc, np.linspace(0.0, arc[-1], p.frames), side="left")
    idx = np.clip(idx, 0, len(K) - 1)
    idx[0], idx[-1] = 0, len(K) - 1
    frames = K[idx]
    tips = np.array([dm.observables(model, f, alpha)["tip_angle"] for f in frames])
    return SnapMotion(phi=frames, pseudo_time=np.asarray(times)[idx], tip_angle=tips, settled=settled, steps=step)


# ---------------------------------------------------------------------------------------------
# the recording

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


# colours (RGB): the DER up / down legs, the reference stable / unstable, highlights
_UP, _DOWN = (31, 119, 180), (255, 127, 14)
_REF_STABLE, _REF_UNSTABLE = (120, 120, 120), (214, 39, 40)
_CURRENT, _SNAP = (0, 0, 0), (148, 103, 189)
# largest max-norm difference (rad) between a DER state's edge angles and a reference solution's
# theta at the edge midpoints for the two to be drawn as the same equilibrium: coexisting stable
# states differ by a coil's worth (~3 rad at the tip); the DER's own error is ~0.7 n^2 h^2 rad.
_MATCH_TOL = 0.5
# points per logged block of a diagram strip: a step's log stays O(1) instead of O(steps so far)
_BLOCK = 64
# within this relative distance in alpha of a fold, the reference shape is Newton-refined; elsewhere
# the branch's linear interpolation (error < 4e-3 rad for n = 2, 67 branch points) is drawn
_REFINE_NEAR_FOLD = 0.03


class RerunRecorder:
    """Writes a ramp to a rerun recording (``.rrd``) that opens on a ready layout.

    Coordinates: rerun's 2D views point y down, so shapes are logged as (x, -y): the rod hangs
    down from the clamp at the origin (nodes in units of L). The bifurcation diagram is drawn in
    (alpha, -k theta(1)) with k = 0.6 alpha_max / (2 pi n), so that it fills a 5:3 box (a 2D view
    has equal axes), and carries its own tick labels.

    Timelines: ``step`` (accepted-equilibrium index; primary: the default blueprint selects it)
    only ever advances along the load path, so scrubbing it never flips between coexisting
    branches; alpha and the path leg are scalars and labels. Each jump k (from 1) has its own
    sequence timeline ``snap{k}``: the damped motion from the fold to the landing state
    (:func:`snap_motion`), frames 0..F-1.

    Entity paths:
      - ``rod/shape`` (DER centreline, label: step, leg, alpha), ``rod/reference`` (the reference
        solution at the same alpha on the stable piece the DER state is on; cleared where none
        matches), ``rod/clamp`` (static wall and clamp point), ``rod/snap`` and ``rod/snap_ends``
        (on the ``snap{k}`` timelines);
      - ``scalars/<name>``: alpha, leg, clamp_curvature, tip_x, tip_y, tip_angle, energy,
        residual, iterations;
      - ``diagram/der/seg<i>/<b>``: the DER equilibria so far as strips, one per stretch of the
        path without a jump (i = its first step), in blocks b of 64 points, ``diagram/current``: the current state,
        ``diagram/jumps/<k>``: one arrow per jump, ``diagram/axes``: static frame and ticks;
      - ``reference/branch/stable``, ``reference/branch/unstable``, ``reference/folds``: the
        reference diagram in the same coordinates, static;
      - ``events/jumps`` (one TextLog per jump: "jump up at alpha = ..."), ``events/legs``.
    """

    SCALARS = ("alpha", "clamp_curvature", "tip_x", "tip_y", "tip_angle", "energy", "residual", "iterations")

    def __init__(self, path, *, name: str = "drod-ramp", recording_id: str | None = None, n: float | None = None,
                 load_path: Sequence[float] | None = None, branch=None, snap_params: SnapParams | None = None):
        import rerun as rr

        self._rr = rr
        self.name = name
        self.n = None if n is None else float(n)
        self.load_path = None if load_path is None else [float(a) for a in load_path]
        self.snap_params = snap_params if snap_params is not None else SnapParams()
        alpha_max = max(self.load_path) if self.load_path else 1.0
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
        self.recording_id = recording_id if recording_id is not None else str(uuid.uuid4())
        self.rec = rr.RecordingStream(application_id="drod", recording_id=self.recording_id)
        self.rec.set_log_time_enabled(False)  # only the step and snap timelines: nothing to confuse
        self.path = Path(path)
        self.rec.save(str(path), default_blueprint=self.blueprint())
        self.branch = None
        self._segment = None  # (first step, points so far, colour) of the current diagram strip
        self._leg = None
        self._jumps = 0
        self._log_static()
        if branch is not None:
            self.log_reference(branch)

    # -- layout -----------------------------------------------------------------------------
    def blueprint(self):
        """The default blueprint: rod and jump log (left), diagram and scalar plots (right),
        ``step`` the selected timeline."""
        rrb = self._rr.blueprint
        a0, a1 = -0.06 * self.alpha_max, 1.04 * self.alpha_max
        y0, y1 = -self.k * self.theta_range[1], -self.k * self.theta_range[0]
        rod = rrb.Spatial2DView(
            name="rod: DER (blue/orange) over the reference (grey)", origin="/rod",
            visual_bounds=rrb.VisualBounds2D(x_range=[-0.55, 0.55], y_range=[-0.1, 1.05]),
        )
        diagram = rrb.Spatial2DView(
            name="bifurcation diagram: tip angle θ(1) vs α", origin="/", contents=["/diagram/**", "/reference/**"],
            visual_bounds=rrb.VisualBounds2D(x_range=[a0 - 0.08 * (a1 - a0), a1], y_range=[y0, y1 + 0.08 * (y1 - y0)]),
        )

        def series(title, *keys):
            return rrb.TimeSeriesView(name=title, origin="/scalars", contents=[f"/scalars/{k}" for k in keys])

        plots = rrb.Tabs(
            series("load α", "alpha"), series("tip angle θ(1) [rad]", "tip_angle"),
            series("clamp curvature θ'(0) [1/L]", "clamp_curvature"), series("energy [K/L]", "energy"),
            series("tip position [L]", "tip_x", "tip_y"), series("path leg", "leg"),
            series("residual [rad]", "residual"), series("iterations", "iterations"),
        )
        log = rrb.TextLogView(name="jumps and legs", origin="/events")
        layout = rrb.Horizontal(
            rrb.Vertical(rod, log, row_shares=[3, 1]),
            rrb.Vertical(diagram, plots, row_shares=[3, 2]),
            column_shares=[2, 3],
        )
        return rrb.Blueprint(layout, rrb.TimePanel(timeline="step"), rrb.SelectionPanel(state="collapsed"))

    def _dxy(self, alpha, theta) -> list[float]:
        return [float(alpha), -self.k * float(theta)]

    def _log_static(self) -> None:
        rr = self._rr
        # the clamp: a wall at x = 0 with hatching behind it, and the clamp point
        wall = [[0.0, -0.06], [0.0, 0.06]]
        hatch = [[[0.0, y], [-0.025, y + 0.025]] for y in np.linspace(-0.06, 0.035, 5)]
        self.rec.log("rod/clamp", rr.LineStrips2D([wall] + hatch, colors=[(0, 0, 0)], radii=[0.003]), static=True)
        self.rec.log("rod/clamp/point", rr.Points2D([[0.0, 0.0]], radii=[0.012], colors=[(0, 0, 0)], labels=["clamp"]),
                     static=True)
        # diagram axes: frame, ticks and tick labels
        a0, a1 = 0.0, self.alpha_max
        t0, t1 = self.theta_range
        x_left = -0.03 * self.alpha_max
        y_bottom = -self.k * t0
        frame = [[x_left, -self.k * t1], [x_left, y_bottom], [a1, y_bottom]]
        ticks, labels, ticks_at = [], [], []
        for a in _nice_ticks(a0, a1):
            ticks.append([[a, y_bottom], [a, y_bottom + 0.015 * (a1 - a0)]])
            ticks_at.append([a, y_bottom + 0.05 * (a1 - a0)])
            labels.append(f"α={a:g}")
        for t in _nice_ticks(t0, t1):
            ticks.append([[x_left, -self.k * t], [x_left - 0.015 * (a1 - a0), -self.k * t]])
            ticks_at.append([x_left - 0.06 * (a1 - a0), -self.k * t])
            labels.append(f"θ(1)={t:g}")
        self.rec.log("diagram/axes", rr.LineStrips2D([frame] + ticks, colors=[(60, 60, 60)], radii=[0.6 * 1e-3 * a1]),
                     static=True)
        self.rec.log("diagram/axes/labels", rr.Points2D(ticks_at, labels=labels, radii=[0.0], show_labels=True),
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
            color, radius = (_REF_STABLE, 1.6) if label == "stable" else (_REF_UNSTABLE, 0.9)
            self.rec.log(f"reference/branch/{label}",
                         rr.LineStrips2D(lines, colors=[color], radii=[radius * 1e-3 * self.alpha_max]), static=True)
        if branch.folds:
            fp = [self._dxy(f.alpha, f.tip_angle) for f in branch.folds]
            labels = [f"{f.kind} fold α={f.alpha:.6g}" for f in branch.folds]
            self.rec.log("reference/folds", rr.Points2D(fp, labels=labels, radii=[4e-3 * self.alpha_max],
                                                        colors=[(0, 0, 0)]), static=True)

    # -- reference shape at the DER state -----------------------------------------------------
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
        best, best_d = None, _MATCH_TOL
        for piece in br.stable_pieces:
            if not piece.alpha_min <= record.alpha <= piece.alpha_max or piece.alphas.size < 2:
                continue
            th = piece.guess(record.alpha)
            d = float(np.max(np.abs(E_edge @ th - phi)))
            if d < best_d:
                best, best_d = (piece, th), d
        if best is None:
            return None
        piece, th = best
        near = [f.alpha for f in (piece.lower_fold, piece.upper_fold) if f is not None]
        if any(abs(record.alpha - fa) <= _REFINE_NEAR_FOLD * fa for fa in near):
            from threadpoolctl import threadpool_limits

            from drod.reference.continuation import newton_fixed_p

            # Newton at fixed alpha (no stability analysis: ~1 ms, against ~50 ms for
            # piece.solution_at; one BLAS thread, as the reference solver itself, since threaded
            # BLAS on these 100-300 node systems is slower on a loaded machine); kept only if it
            # stays on the DER state's side of the fold
            with threadpool_limits(limits=1, user_api="blas"):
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
        color = _UP if record.direction == "up" else _DOWN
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
        label = f"step {record.index}, leg {leg} ({record.direction}), α = {record.alpha:.6g}"
        xy = np.asarray(record.nodes, dtype=float) * np.array([1.0, -1.0])
        rec.log("rod/shape", rr.LineStrips2D([xy], colors=[color], radii=[0.004], labels=[label], show_labels=True))
        ref = self._reference_shape(record)
        if ref is not None:
            rec.log("rod/reference", rr.LineStrips2D([ref], colors=[_REF_STABLE], radii=[0.009], draw_order=5.0))
        elif self.branch is not None:
            rec.log("rod/reference", rr.Clear(recursive=False))
        for key in self.SCALARS:
            rec.log(f"scalars/{key}", rr.Scalars(float(getattr(record, key))))
        rec.log("scalars/leg", rr.Scalars(float(leg)))
        # the diagram: this stretch's strip so far, and the current point
        p = self._dxy(record.alpha, record.tip_angle)
        if self._segment is None or self._segment[2] != color:
            self._segment = (int(record.index), [p], color)
        else:
            self._segment[1].append(p)
        first, pts, _ = self._segment
        # the strip in blocks of _BLOCK points (each block starts at the previous one's last point),
        # so that a step logs at most _BLOCK points, not the whole stretch so far
        block = (len(pts) - 1) // _BLOCK
        part = pts[max(block * _BLOCK - 1, 0):]
        rec.log(f"diagram/der/seg{first}/{block}", rr.LineStrips2D([part], colors=[color], radii=[1.5e-3 * self.alpha_max]))
        rec.log("diagram/current", rr.Points2D([p], radii=[6e-3 * self.alpha_max], colors=[_CURRENT],
                                               labels=[f"α = {record.alpha:.5g}, θ(1) = {record.tip_angle:.4g} rad"],
                                               show_labels=True))
        # on disk before the run directory checkpoints this step (the recorder is called first):
        # a killed run's recording then holds every step its checkpoint holds
        rec.flush()

    def on_jump(self, jump, state) -> None:
        rr = self._rr
        rec = self.rec
        self._jumps += 1
        k = self._jumps
        b, a = jump.before, jump.after
        rec.reset_time()
        rec.set_time("step", sequence=int(a.index))
        text = (
            f"jump {jump.direction} at alpha = {jump.alpha:.8g} (bracket {jump.bracket[0]:.8g}..{jump.bracket[1]:.8g}): "
            f"tip angle {b.tip_angle:.5g} -> {a.tip_angle:.5g} rad, clamp curvature {b.clamp_curvature:.6g} -> "
            f"{a.clamp_curvature:.6g}; watch it on timeline snap{k}"
        )
        rec.log("events/jumps", rr.TextLog(text, level=rr.TextLogLevel.WARN))
        p0, p1 = self._dxy(b.alpha, b.tip_angle), self._dxy(a.alpha, a.tip_angle)
        arrow = rr.Arrows2D(origins=[p0], vectors=[[p1[0] - p0[0], p1[1] - p0[1]]], colors=[_SNAP],
                            radii=[2e-3 * self.alpha_max], labels=[f"snap{k}: {jump.direction} at α = {jump.alpha:.6g}"])
        rec.log(f"diagram/jumps/{k}", arrow)
        self._segment = None  # the next equilibrium starts a new strip
        if b.phi is None or a.phi is None or self.n is None:
            return
        motion = snap_motion(self.n, jump, params=self.snap_params)
        line = f"snap{k}"
        rec.reset_time()
        rec.set_time(line, sequence=0)
        ends = [np.asarray(b.nodes, float) * [1.0, -1.0], np.asarray(a.nodes, float) * [1.0, -1.0]]
        # the jump's arrow on its own timeline too, for the diagram's dot to run along
        rec.log(f"diagram/jumps/{k}", arrow)
        rec.log("rod/snap_ends", rr.LineStrips2D(ends, colors=[(190, 190, 190), (120, 120, 120)], radii=[0.003],
                                                 labels=["before (fold side)", "after (landing)"]))
        from drod.der.model import nodes as der_nodes

        F = len(motion.phi)
        for f in range(F):
            rec.set_time(line, sequence=f)
            xy = der_nodes(motion.phi[f]) * np.array([1.0, -1.0])
            note = "" if motion.settled else " (did not settle within the step cap)"
            label = (f"jump {k} {jump.direction} at α = {a.alpha:.6g}: frame {f + 1}/{F}, "
                     f"pseudo-time {motion.pseudo_time[f]:.0f}{note}")
            rec.log("rod/snap", rr.LineStrips2D([xy], colors=[_SNAP], radii=[0.005], labels=[label], show_labels=True))
            rec.log("diagram/current", rr.Points2D([self._dxy(a.alpha, motion.tip_angle[f])], radii=[6e-3 * self.alpha_max],
                                                   colors=[_SNAP]))
            rec.log("scalars/snap_tip_angle", rr.Scalars(float(motion.tip_angle[f])))
        rec.flush()

    def close(self, *, compact: bool = True) -> None:
        """Flush and close the file; then, with ``compact``, merge its per-step chunks with
        ``rerun rrd optimize`` (same data, same stores and ids: the per-step flushes that make a
        killed run's file complete leave ~14 tiny chunks per step, ~6x the payload; n5-unwinding:
        30 MiB -> 4.9 MiB in ~3 s). If compaction fails for any reason the flushed file stays."""
        self.rec.flush()
        self.rec.disconnect()
        del self.rec
        if compact:
            _compact(self.path)


def _compact(path: Path) -> None:
    import os
    import subprocess

    tmp = path.with_name(path.name + ".optimized")
    try:
        # rerun_cli ships with rerun-sdk; the module entry point avoids depending on PATH
        proc = subprocess.run([sys.executable, "-m", "rerun_cli", "rrd", "optimize", str(path), "-o", str(tmp)],
                              capture_output=True, timeout=600)
        if proc.returncode == 0 and tmp.is_file() and tmp.stat().st_size > 0:
            os.replace(tmp, path)
    except (OSError, subprocess.SubprocessError):
        pass
    finally:
        if tmp.exists():
            tmp.unlink()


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
