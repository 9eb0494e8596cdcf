"""The continuum reference: the rod BVP on a Chebyshev grid, followed by pseudo-arclength
continuation from the rest shape, with its folds and linear stability.

    continuation.py  the generic engine (knows no rods)
    bvp.py           the rod problem: residual, Jacobian, dF/dalpha, dF/dn; Branch, Solution
    foldmap.py       the folds followed over the winding number n (two-parameter continuation), cusps
    out_of_plane.py  the bend-twist (out-of-plane) stability of a planar state and its onsets on a branch
    eigen.py         the lowest eigenpair near a known one (certified shifted inverse iteration), for both
"""

from drod.reference.bvp import (
    Branch,
    BranchNode,
    Fold,
    ReferenceParams,
    RodBVP,
    Solution,
    StablePiece,
    STATE_MATCH_TOL,
    auto_nodes,
    compute_branch,
    default_alpha_max,
    equilibrium,
    fold_pieces,
    match_state,
    stable_solutions,
)
from drod.reference.continuation import newton_fixed_p
from drod.status import NumericalFailure

__all__ = ["Branch", "BranchNode", "Fold", "ReferenceParams", "RodBVP", "Solution", "StablePiece", "auto_nodes",
           "compute_branch", "default_alpha_max", "equilibrium", "stable_solutions", "STATE_MATCH_TOL",
           "fold_pieces", "match_state", "NumericalFailure", "newton_fixed_p"]

from drod.reference.foldmap import FoldMap, FoldMapParams, compute_fold_map  # noqa: E402

__all__ += ["FoldMap", "FoldMapParams", "compute_fold_map"]

from drod.reference.out_of_plane import (  # noqa: E402
    OnsetParams,
    Onset,
    OutOfPlaneMode,
    OutOfPlaneOnsets,
    legs_out_of_plane,
    out_of_plane_eigenvalue,
    out_of_plane_mode,
    out_of_plane_onsets,
)

__all__ += ["legs_out_of_plane", "OnsetParams", "Onset", "OutOfPlaneMode", "OutOfPlaneOnsets", "out_of_plane_eigenvalue",
            "out_of_plane_mode", "out_of_plane_onsets"]
