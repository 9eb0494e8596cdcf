"""Quasi-static load ramps of the DER: the engine, scenarios, the run directory, observers and the
check against the reference.

    engine.py     predict / relax / classify / localise / certify, one ramp engine
    scenario.py   TOML scenarios, validated
    output.py     the run directory (CSV as it goes, checkpoint, resume)
    protocol.py   the observer protocol, progress bar
    snap.py       the damped motion of a snap (for the recording)
    recorder.py   the rerun recording (observers.py re-exports these three)
    check.py      jumps against the reference folds, expected jumps, the reference check and range, Richardson
"""

from drod.ramp.check import (
    ReferenceCheck,
    RichardsonResult,
    compare_jumps,
    expected_jumps,
    predict_jumps,
    reference_branch_for,
    reference_check,
    richardson,
    richardson_params,
    richardson_ramp,
)
from drod.ramp.engine import Jump, RampParams, RampResult, RampState, Record, relax_from_rest, run_ramp
from drod.ramp.scenario import Scenario, load_scenario

__all__ = ["Jump", "RampParams", "RampResult", "RampState", "Record", "relax_from_rest", "run_ramp", "compare_jumps", "expected_jumps", "richardson",
           "Scenario", "load_scenario", "ReferenceCheck", "RichardsonResult", "predict_jumps", "reference_branch_for",
           "reference_check", "richardson_params", "richardson_ramp"]
