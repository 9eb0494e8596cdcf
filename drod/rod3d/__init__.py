"""The 3D discrete elastic rod (issue 23): a free filament that may leave its plane and twist.

    model.py      energy, gradient and banded Hessian in numpy (exact jets, jets.py): the reference
    kernels.py    the same node terms and derivatives in a Warp kernel (float64, CPU)
    launch.py     the kernel's workspaces and typed call
    relax.py      equilibria by modified Newton on the banded Hessian; stability (no Warp import)
    onset.py      the out-of-plane onset along the planar DER's branch
    ramp.py       3D load ramps (events: out-of-plane bifurcation, fold), their records
    contact.py    the self-contact distance (self-contact is not modelled)
    output.py, recording.py   the run directory and the rerun recording of a 3D ramp
"""

from drod.rod3d.model import DEFAULT_POISSON, Rod3DModel
from drod.rod3d.onset import OnsetParams, OnsetResult, out_of_plane_onset
from drod.rod3d.ramp import Event3D, Ramp3DParams, Ramp3DResult, Record3D, run_ramp3d
from drod.rod3d.relax import Relax3DParams, Relax3DResult, relax3d

__all__ = ["Rod3DModel", "DEFAULT_POISSON", "Relax3DParams", "Relax3DResult", "relax3d", "OnsetParams",
           "OnsetResult", "out_of_plane_onset", "Ramp3DParams", "Ramp3DResult", "Record3D", "Event3D", "run_ramp3d"]
