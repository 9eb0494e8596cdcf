"""The continuum reference: the rod BVP on a Chebyshev grid, followed by pseudo-arclength
continuation from the rest shape, with its folds and linear stability.

    continuation.py  the generic engine (knows no rods)
    bvp.py           the rod problem: residual, Jacobian, dF/dalpha, dF/dn; Branch, Solution
    foldmap.py       the folds followed over the winding number n (two-parameter continuation), cusps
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
from drod.status import NumericalFailure

__all__ = ["Branch", "BranchNode", "Fold", "ReferenceParams", "RodBVP", "Solution", "StablePiece", "auto_nodes",
           "compute_branch", "default_alpha_max", "equilibrium", "stable_solutions", "STATE_MATCH_TOL",
           "fold_pieces", "match_state", "NumericalFailure"]

from drod.reference.foldmap import FoldMap, FoldMapParams, compute_fold_map  # noqa: E402

__all__ += ["FoldMap", "FoldMapParams", "compute_fold_map"]
