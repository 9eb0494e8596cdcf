"""A rerun recording of a 3D ramp: an observer (``on_equilibrium`` / ``on_jump``), rerun imported
lazily, beside the planar recorder (drod.ramp.observers) and independent of it.

Entities (timeline ``step``, the index of accepted equilibria in visiting order):
  - ``world/rod``: the centreline (LineStrips3D), blue loading, orange unloading, labelled with step,
    direction and alpha; ``world/tip`` the free end; ``world/clamp`` the clamp (static);
  - ``world/rest_plane``: the plane of the rest shape (z = 0), drawn as a grey frame (static);
  - ``world/material``: short d1 ticks along the rod, which show the twist;
  - ``scalars/<key>``: alpha, tip_z (out-of-plane tip displacement), max_out_of_plane, max_twist,
    min_eigenvalue, min_distance_d (self-contact distance in diameters), energy, iterations;
  - ``events/jumps``: one TextLog per event (its kind, bracket, the mirror image taken).
"""

from __future__ import annotations

import uuid
from pathlib import Path

import numpy as np

from drod.rod3d import model as M

__all__ = ["Rerun3DRecorder"]

_UP = (31, 119, 180)
_DOWN = (255, 127, 14)


class Rerun3DRecorder:
    SCALARS = ("alpha", "tip_z", "max_out_of_plane", "max_twist", "min_eigenvalue", "min_distance_d", "energy",
               "iterations")

    def __init__(self, path, *, name: str = "drod-ramp-3d", recording_id: str | None = None):
        import rerun as rr

        self._rr = rr
        self.path = Path(path)
        self.recording_id = recording_id if recording_id is not None else str(uuid.uuid4())
        self.rec = rr.RecordingStream(application_id="drod", recording_id=self.recording_id)
        self.rec.set_log_time_enabled(False)
        self.rec.save(str(self.path), default_blueprint=self.blueprint())
        self._events = 0
        rec = self.rec
        rec.log("world/clamp", rr.Points3D([[0.0, 0.0, 0.0]], radii=[0.012], colors=[(0, 0, 0)], labels=["clamp"]),
                static=True)
        frame = [[-0.6, -1.05, 0.0], [0.6, -1.05, 0.0], [0.6, 0.3, 0.0], [-0.6, 0.3, 0.0], [-0.6, -1.05, 0.0]]
        rec.log("world/rest_plane", rr.LineStrips3D([frame], colors=[(170, 170, 170)], radii=[0.002],
                                                     labels=["rest plane z = 0"]), static=True)

    def blueprint(self):
        rrb = self._rr.blueprint
        view = rrb.Spatial3DView(name="rod in 3D (rest plane grey)", origin="/world")

        def series(title, *keys):
            return rrb.TimeSeriesView(name=title, origin="/scalars", contents=[f"/scalars/{k}" for k in keys])

        plots = rrb.Tabs(
            series("out-of-plane tip displacement z(1) [L]", "tip_z"),
            series("max |z| [L]", "max_out_of_plane"), series("max twist [rad/L]", "max_twist"),
            series("load α", "alpha"), series("lowest eigenvalue of H/h", "min_eigenvalue"),
            series("self-contact distance [diameters]", "min_distance_d"), series("energy [K/L]", "energy"),
            series("iterations", "iterations"),
        )
        log = rrb.TextLogView(name="events", origin="/events")
        return rrb.Blueprint(rrb.Horizontal(view, rrb.Vertical(plots, log, row_shares=[3, 1]), column_shares=[3, 2]),
                             rrb.TimePanel(timeline="step"), rrb.SelectionPanel(state="collapsed"))

    def on_equilibrium(self, record, model) -> None:
        rr = self._rr
        rec = self.rec
        rec.set_time("step", sequence=int(record.index))
        color = _UP if record.direction == "up" else _DOWN
        x = np.asarray(record.nodes, dtype=float)
        label = f"step {record.index} ({record.direction}), α = {record.alpha:.6g}"
        rec.log("world/rod", rr.LineStrips3D([x], colors=[color], radii=[0.004], labels=[label]))
        rec.log("world/tip", rr.Points3D([x[-1]], radii=[0.01], colors=[color]))
        F = M.frames(record.quats)
        mid = 0.5 * (x[:-1] + x[1:])
        ticks = np.stack([mid, mid + 0.02 * F[:, :, 0]], axis=1)[::max(1, len(mid) // 50)]
        rec.log("world/material", rr.LineStrips3D(list(ticks), colors=[(90, 90, 90)], radii=[0.0015]))
        for key in self.SCALARS:
            v = float(getattr(record, key))
            if np.isfinite(v):
                rec.log(f"scalars/{key}", rr.Scalars(v))
        rec.flush()

    def on_jump(self, event, model) -> None:
        rr = self._rr
        self._events += 1
        b = event.bracket
        how = (f"left along the lowest mode to the {event.mirror} image" if event.mirror != "none"
               else "slid off the ended branch")
        text = (f"event {self._events}: {event.kind} ({event.direction}) at α in [{b[0]:.8g}, {b[1]:.8g}]; "
                f"{how}, landed with tip z = {event.after.tip_z:+.4g}")
        self.rec.log("events/jumps", rr.TextLog(text, level=rr.TextLogLevel.WARN))

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()
