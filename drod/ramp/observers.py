"""Observers of a load ramp (kept importable: the pieces live in their own modules now).

    protocol.py  what a ramp reports to; the terminal progress bar
    snap.py      the damped motion of a snap, for the recording only
    recorder.py  the rerun recording
"""

from drod.ramp.protocol import ProgressBar
from drod.ramp.recorder import RECORDING_ID_FILE, RerunRecorder, run_recording_id
from drod.ramp.snap import SnapMotion, SnapParams, snap_motion

__all__ = ["ProgressBar", "RerunRecorder", "SnapParams", "SnapMotion", "snap_motion", "run_recording_id",
           "RECORDING_ID_FILE"]
