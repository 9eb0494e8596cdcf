"""What a ramp reports to, and the simplest observer.

A ramp (:func:`drod.ramp.run_ramp`) calls ``on_equilibrium(record, state)`` for every accepted
equilibrium (a :class:`drod.ramp.engine.Record`, its shape in ``record.nodes``) and
``on_jump(jump, state)`` (a :class:`drod.ramp.engine.Jump`) for every jump; it never prints or logs
itself (the protocol: :class:`drod.ramp.engine.RampObserver`). Observers write, draw or print; they
never change the ramp. Here: a terminal progress bar. The run directory
(:mod:`drod.ramp.output`) and the rerun recording (:mod:`drod.ramp.recorder`) are the others.
"""

from __future__ import annotations

import sys
from typing import Sequence, TextIO

from drod.ramp.engine import RampObserver

__all__ = ["ProgressBar", "RampObserver"]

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
