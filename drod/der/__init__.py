"""The discrete elastic rod: the edge-angle DER (model), its tridiagonal algebra, the Warp kernel
layer and the dynamic relaxations built on it.

    model.py     energy, gradient, Hessian, observables in numpy: the reference
    tridiag.py   Thomas solve, Sturm count, lowest eigenvalue on plain arrays (numpy references)
    kernels.py   every Warp function and kernel, and the method / status codes they branch on
    launch.py    the host side: Warp's initialisation, workspaces, recorded launches, the typed calls
    relax.py     relaxation methods, parameters and results; follow_batch, the branch from the rest
                 shape followed in one launch (imports no warp)
    from_rest.py the equilibrium on the branch from the rest shape in one launch (relax_from_rest's
                 single-equilibrium half; the ramp package adds the fallback ramp), FromRestResult
"""

from drod.der.model import RodModel, State
from drod.der.relax import (METHODS, FollowParams, FollowResult, RelaxParams, RelaxResult, RodProblem, follow_batch,
                            relax, relax_batch)
from drod.der.from_rest import FromRestResult, one_smooth_branch, relax_on_rest_branch

__all__ = ["RodModel", "State", "METHODS", "RelaxParams", "RelaxResult", "RodProblem", "relax", "relax_batch",
           "FollowParams", "FollowResult", "follow_batch", "FromRestResult", "relax_on_rest_branch", "one_smooth_branch"]
