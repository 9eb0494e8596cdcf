"""The 3D discrete elastic rod (issue 23): model.py (numpy reference of the energy, gradient and
banded Hessian), relax.py (static equilibria by a Newton variant on the banded Hessian, stability
from its lowest eigenvalue; no Warp)."""
