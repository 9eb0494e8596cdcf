"""drod: equilibria and snaps of a naturally curved elastic filament hanging under gravity.

A planar, inextensible Kirchhoff rod of unit length, clamped horizontally at s = 0 and free at
s = 1, whose rest shape is a circle wound ``n`` times (rest curvature -2*pi*n). Gravity enters
through the single parameter alpha = rho*g*L**3/K (lengths in units of L, moments in K/L).

The public face of the package is this module; names are imported lazily (Warp is loaded only
when a DER name is first used):

Reference (continuum BVP, Chebyshev collocation + pseudo-arclength continuation): drod.reference
    compute_branch, equilibrium, stable_solutions, default_alpha_max, ReferenceParams, RodBVP,
    Branch, Fold, Solution, StablePiece
Discrete elastic rod (edge-angle DER, dynamic relaxation in Warp CPU kernels): drod.der
    RodModel, relax, relax_batch, follow_batch, FollowParams, RelaxParams, RelaxResult, RodProblem,
    FromRestResult (relax_from_rest's result; relax_from_rest itself is drod.ramp's: its fallback is a ramp)
Result vocabulary: drod.status (every result's status set, in one place), NumericalFailure
Load ramps: drod.ramp
    run_ramp, relax_from_rest, RampParams, RampResult, compare_jumps, expected_jumps, richardson,
    load_scenario, Scenario
3D discrete elastic rod (leaves the plane, twists; Warp kernel + banded Newton): drod.rod3d
    Rod3DModel, relax3d, Relax3DParams, out_of_plane_onset, run_ramp3d, Ramp3DParams
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

_WHERE = {
    "compute_branch": "drod.reference",
    "equilibrium": "drod.reference",
    "stable_solutions": "drod.reference",
    "default_alpha_max": "drod.reference",
    "ReferenceParams": "drod.reference",
    "RodBVP": "drod.reference",
    "Branch": "drod.reference",
    "Fold": "drod.reference",
    "Solution": "drod.reference",
    "StablePiece": "drod.reference",
    "RodModel": "drod.der",
    "relax": "drod.der",
    "relax_batch": "drod.der",
    "relax_from_rest": "drod.ramp",
    "FromRestResult": "drod.der",
    "NumericalFailure": "drod.status",
    "follow_batch": "drod.der",
    "FollowParams": "drod.der",
    "RelaxParams": "drod.der",
    "RelaxResult": "drod.der",
    "RodProblem": "drod.der",
    "run_ramp": "drod.ramp",
    "RampParams": "drod.ramp",
    "RampResult": "drod.ramp",
    "compare_jumps": "drod.ramp",
    "expected_jumps": "drod.ramp",
    "richardson": "drod.ramp",
    "load_scenario": "drod.ramp",
    "Scenario": "drod.ramp",
    "Rod3DModel": "drod.rod3d",
    "relax3d": "drod.rod3d",
    "Relax3DParams": "drod.rod3d",
    "out_of_plane_onset": "drod.rod3d",
    "run_ramp3d": "drod.rod3d",
    "Ramp3DParams": "drod.rod3d",
}

__all__ = ["__version__", *_WHERE]


def __getattr__(name: str):
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'drod' has no attribute {name!r}")


def __dir__():
    return sorted(__all__)
