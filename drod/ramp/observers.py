"""Observers of a load ramp: swappable reporting back ends.

A ramp (:func:`drod.ramp.run_ramp`) calls ``on_equilibrium(record, state)`` for every
accepted equilibrium (a :class:`drod.ramp.engine.Record`, its shape in ``record.nodes``) and
``on_jump(jump, state)`` (a :class:`drod.ramp.engine.Jump`) for every jump; it never prints or logs itself.
Here: a terminal progress bar, and a rerun recording (rerun is imported lazily, only when that
observer is made).
"""

from __future__ import annotations

import sys
from typing import Sequence, TextIO

import numpy as np

__all__ = ["ProgressBar", "RerunRecorder"]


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


class RerunRecorder:
    """Writes a ramp to a rerun recording (``.rrd``).

    Layout (entity paths):
      - ``rod/shape``: the rod's centreline (LineStrips2D, nodes in units of L), on the ``step``
        timeline (accepted-equilibrium index) and the ``alpha`` timeline (alpha stored as a
        duration: the viewer shows alpha in "seconds");
      - ``scalars/<name>``: alpha, clamp_curvature, tip_x, tip_y, tip_angle, energy, residual,
        iterations (Scalars);
      - ``diagram/der``: the accepted equilibria as points (alpha, clamp curvature);
      - ``reference/branch/stable``, ``reference/branch/unstable``, ``reference/folds``: the reference
        bifurcation diagram, static;
      - ``events/jumps``: one TextLog per jump ("jump up at alpha = ..."), and
        ``diagram/jumps``: a marker (arrow) from the state before the jump to the landing state.
    """

    SCALARS = ("alpha", "clamp_curvature", "tip_x", "tip_y", "tip_angle", "energy", "residual", "iterations")

    def __init__(self, path, *, name: str = "drod-ramp"):
        import rerun as rr

        self._rr = rr
        # A fixed recording id keeps the file deterministic up to rerun's own log_time column.
        self.rec = rr.RecordingStream(application_id="drod", recording_id=name)
        self.rec.save(str(path))

    def log_reference(self, branch) -> None:
        rr = self._rr
        a = np.asarray(branch.alpha, dtype=float)
        k = np.asarray(branch.clamp_curvature, dtype=float)
        st = np.asarray(branch.stable, dtype=bool)
        for label, mask, color in (("stable", st, (40, 90, 200)), ("unstable", ~st, (200, 60, 60))):
            strips = _runs(np.column_stack([a, k]), mask)
            if strips:
                self.rec.log(f"reference/branch/{label}", rr.LineStrips2D(strips, colors=[color]), static=True)
        if branch.folds:
            pts = [[f.alpha, f.clamp_curvature] for f in branch.folds]
            labels = [f"{f.kind} fold alpha={f.alpha:.6g}" for f in branch.folds]
            self.rec.log("reference/folds", rr.Points2D(pts, labels=labels, radii=[1.0]), static=True)

    def on_equilibrium(self, record, state) -> None:
        rr = self._rr
        self.rec.set_time("step", sequence=int(record.index))
        self.rec.set_time("alpha", duration=float(record.alpha))
        self.rec.log("rod/shape", rr.LineStrips2D([np.asarray(record.nodes, dtype=float)]))
        for key in self.SCALARS:
            self.rec.log(f"scalars/{key}", rr.Scalars(float(getattr(record, key))))
        self.rec.log("diagram/der", rr.Points2D([[record.alpha, record.clamp_curvature]], radii=[0.5]))

    def on_jump(self, jump, state) -> None:
        rr = self._rr
        b, a = jump.before, jump.after
        text = (
            f"jump {jump.direction} at alpha = {jump.alpha:.8g} (bracket {jump.bracket[0]:.8g}..{jump.bracket[1]:.8g}): "
            f"clamp curvature {b.clamp_curvature:.6g} -> {a.clamp_curvature:.6g}"
        )
        self.rec.log("events/jumps", rr.TextLog(text, level=rr.TextLogLevel.WARN))
        self.rec.log(
            "diagram/jumps",
            rr.Arrows2D(
                origins=[[b.alpha, b.clamp_curvature]],
                vectors=[[a.alpha - b.alpha, a.clamp_curvature - b.clamp_curvature]],
                labels=[f"jump {jump.direction} {jump.alpha:.6g}"],
            ),
        )

    def close(self) -> None:
        self.rec.flush()
        # Dropping the stream closes the file sink.
        del self.rec


def _runs(points: np.ndarray, mask: np.ndarray) -> list[np.ndarray]:
    """Contiguous runs of ``points`` where ``mask`` holds (each with >= 2 points)."""
    runs, start = [], None
    for i, m in enumerate(list(mask) + [False]):
        if m and start is None:
            start = i
        elif not m and start is not None:
            if i - start >= 2:
                runs.append(points[start:i])
            start = None
    return runs
