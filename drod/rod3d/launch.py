"""Host side of the 3D rod's Warp kernels: a workspace per model (arrays allocated once), the
launch, and the typed call :meth:`Workspace.node_terms` that the relaxation uses in place of
drod.rod3d.model's numpy jets. Only this module and kernels.py import Warp."""

from __future__ import annotations

import numpy as np
import warp as wp

from drod.der.launch import init_warp
from drod.rod3d import kernels as K
from drod.rod3d import model as M

__all__ = ["Workspace", "workspace"]

DEVICE = "cpu"
# position of ``alpha`` in node_terms_kernel's arguments (the one argument a replay changes)
_ALPHA_INDEX = 7


class Workspace:
    """Warp arrays of one model: quats (N, vec4d), dq (N, vec3d), the outputs and the model's
    constants, allocated once and reused by every launch."""

    def __init__(self, model: M.Rod3DModel):
        init_warp()  # Warp up, quietly, as for the planar rod (its CUDA-driver line filtered)
        self.model = model
        N = model.segments
        f64 = wp.float64
        self.quats = wp.zeros(N, dtype=wp.vec4d, device=DEVICE)
        self.dq = wp.zeros(N, dtype=wp.vec3d, device=DEVICE)
        self.lengths = wp.array(np.asarray(model.lengths), dtype=f64, device=DEVICE)
        self.weights = wp.array(np.asarray(model.weights), dtype=f64, device=DEVICE)
        self.cos_half = wp.array(np.array(M._COS_HALF), dtype=f64, device=DEVICE)
        self.sinc_half = wp.array(np.array(M._SINC_HALF), dtype=f64, device=DEVICE)
        self.asin_series = wp.array(np.array(M._ASIN_SERIES), dtype=f64, device=DEVICE)
        self.out_e = wp.zeros(N, dtype=f64, device=DEVICE)
        self.out_g = wp.zeros(N, dtype=K.vec6d, device=DEVICE)
        self.out_h = wp.zeros(N, dtype=K.mat66d, device=DEVICE)
        self.out_ga = wp.zeros(N, dtype=K.vec6d, device=DEVICE)
        self.clamp = wp.vec4d(*[float(c) for c in M.CLAMP_QUATERNION])
        self.commands: dict = {}  # recorded launches of node_terms_kernel, by series length
        # numpy views of the CPU arrays (shared memory): inputs are copied in and outputs out
        # without a Warp conversion per launch
        self.np_quats = self.quats.numpy()
        self.np_dq = self.dq.numpy()
        self.np_out = (self.out_e.numpy(), self.out_g.numpy(), self.out_h.numpy(), self.out_ga.numpy())

    def node_terms(self, quats: np.ndarray, alpha: float, dq: np.ndarray | None = None):
        """(values (N,), gradients (N, 6), Hessians (N, 6, 6)) of the node terms at ``quats`` (N, 4)
        moved by ``dq`` (N, 3) (default zero): drod.rod3d.model.node_jets' twin."""
        m = self.model
        self.np_quats[...] = np.asarray(quats, dtype=np.float64).reshape(m.segments, 4)
        if dq is None:
            self.np_dq[...] = 0.0
        else:
            self.np_dq[...] = np.asarray(dq, dtype=np.float64).reshape(m.segments, 3)
        terms = M.CENTRED_TERMS if dq is None else len(M._COS_HALF)
        cmd = self.commands.get(terms)
        if cmd is None:
            # recorded once per series length: a replay skips re-packing the 18 arguments (a fifth
            # of a launch's cost at N = 100); only alpha changes between replays
            cmd = self.commands[terms] = wp.launch(
                K.node_terms_kernel, dim=m.segments, device=DEVICE,
                inputs=[self.quats, self.dq, self.clamp, self.lengths, self.weights, m.kappa0,
                        m.twist_stiffness, float(alpha), m.h, self.cos_half, self.sinc_half,
                        self.asin_series, M._ASIN_SERIES_MAX_U, terms, self.out_e, self.out_g, self.out_h,
                        self.out_ga], record_cmd=True)
        cmd.set_param_at_index(_ALPHA_INDEX, float(alpha))
        cmd.launch()
        return self.np_out[0].copy(), self.np_out[1].copy(), self.np_out[2].copy()

    def node_terms_alpha(self, quats: np.ndarray, alpha: float, dq: np.ndarray | None = None):
        """:meth:`node_terms` plus the local gradients of gravity per unit alpha (N, 6) (dg/dalpha)."""
        e, g, h = self.node_terms(quats, alpha, dq)
        return e, g, h, self.np_out[3].copy()


_CACHE: dict = {}


def workspace(model: M.Rod3DModel) -> Workspace:
    """The workspace of a model, cached per (n, segments, poisson) (the 16 most recent)."""
    key = (model.n, model.segments, model.poisson)
    ws = _CACHE.get(key)
    if ws is None:
        if len(_CACHE) >= 16:
            _CACHE.pop(next(iter(_CACHE)))
        ws = _CACHE[key] = Workspace(model)
    return ws
