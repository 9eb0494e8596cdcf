"""Helpers shared by the test modules (imported as ``helpers``: pytest puts tests/ on sys.path)."""

from __future__ import annotations


class InterruptAfter:
    """A ramp observer that raises KeyboardInterrupt at the ``after``-th accepted equilibrium: an
    interrupted run, as Ctrl-C interrupts it, for the resume tests."""

    def __init__(self, after: int):
        self.after, self.seen = after, 0

    def on_equilibrium(self, record, state):
        self.seen += 1
        if self.seen >= self.after:
            raise KeyboardInterrupt

    def on_jump(self, jump, state):
        pass


def interrupt_ramps(monkeypatch, after: int):
    """Make ``drod ramp`` (which looks drod.ramp.run_ramp up at call time) stop at its ``after``-th
    equilibrium. Returns (the real run_ramp, the observer)."""
    import drod.ramp as api

    real = api.run_ramp
    stop = InterruptAfter(after)
    monkeypatch.setattr(api, "run_ramp", lambda *a, observers=(), **kw: real(*a, observers=list(observers) + [stop], **kw))
    return real, stop


def n2_recording_scenario(name: str) -> str:
    """The scenario the recording tests record (tests/test_recording.py, tests/test_viewer.py), as
    TOML named ``name``: n = 2, N = 24, from alpha = 0 past the fold pair (reference folds 180.5 /
    158.5) to 200 and back, one snap each way; ~2 s. N = 24 keeps it short; the DER's fold error
    there, 1.5-2.7 / N^2 ~ 0.5 %, is far inside the path's margins."""
    return f"""\
name = "{name}"
[rod]
n = 2
segments = 24
[load]
path = [0.0, 200.0, 0.0]
step = 8.0
[output]
rerun = true
figures = false
"""
