"""The 3D rod's Warp kernel (drod/rod3d/kernels.py) against its numpy reference (drod/rod3d/model.py):
the node terms and their derivatives, a relaxation and the out-of-plane onset, at the same N."""

from __future__ import annotations

import numpy as np
import pytest

from drod.rod3d import launch
from drod.rod3d import model as M
from drod.rod3d.onset import out_of_plane_onset
from drod.rod3d.relax import Relax3DParams, relax3d


@pytest.mark.parametrize("seed,alpha", [(0, 0.0), (1, 33.0), (2, 250.0)])
def test_kernel_node_terms_match_numpy(seed, alpha):
    m = M.Rod3DModel(2.5, 40, 0.35)
    rng = np.random.default_rng(seed)
    q = M.apply_step(m, M.rest_state(m), 0.3 * rng.standard_normal((40, 3)))
    dq = 0.05 * rng.standard_normal((40, 3))
    e, g, h = launch.workspace(m).node_terms(q, alpha, dq)
    e0, g0, h0 = M.node_derivatives(m, q, alpha, dq)
    # the same operations in the same order up to the compiler's contractions: round-off of
    # terms of size ~ 1/h (energies ~ 10, Hessian entries ~ 100)
    assert np.max(np.abs(e - e0)) < 1e-12
    assert np.max(np.abs(g - g0)) < 1e-12
    assert np.max(np.abs(h - h0)) < 1e-11


def test_kernel_near_straight_pairs_use_the_series():
    """A state with straight neighbouring edges (turning angle 0 and tiny) runs through the
    series branch of psi/sigma in both: finite and equal."""
    m = M.Rod3DModel(0.1, 20, 0.0)
    q = M.planar_state(m, np.zeros(20))  # a straight rod: every turning angle 0 but the clamp's
    e, g, h = launch.workspace(m).node_terms(q, 5.0)
    e0, g0, h0 = M.node_derivatives(m, q, 5.0)
    assert np.all(np.isfinite(h)) and np.max(np.abs(h - h0)) < 1e-11  # round-off, as above


def test_warp_and_numpy_relaxations_agree():
    m = M.Rod3DModel(2, 50, 0.35)
    d = relax3d(m, 60.0, M.rest_state(m), params=Relax3DParams(escape=True, backend="warp"))
    r = relax3d(m, 60.0, M.rest_state(m), params=Relax3DParams(escape=True, backend="numpy"))
    assert d.success and r.success and d.stable and r.stable
    assert d.iterations == r.iterations and d.escapes == r.escapes == 1
    # the same iteration on equal-to-round-off derivatives: states to the tolerance 1e-10 rad
    assert np.max(np.abs(d.nodes - r.nodes)) < 1e-9
    assert d.tip[2] > 0.05 and r.tip[2] > 0.05


@pytest.mark.parametrize("nu", [0.0, 0.35])
def test_warp_onset_matches_numpy_onset(nu):
    """The instability load of the Warp rod against the numpy reference model at the same N."""
    a = out_of_plane_onset(2, 50, poisson=nu, backend="warp")
    b = out_of_plane_onset(2, 50, poisson=nu, backend="numpy")
    assert a.status == b.status == "found"
    # located to 1e-9 each on eigenvalues equal to round-off (~1e-13 / (d lambda / d alpha ~ 0.1))
    assert abs(a.alpha - b.alpha) < 2e-9
