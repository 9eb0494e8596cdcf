"""The 3D rod's out-of-plane instability load against the reference's continuum onset (issue 23's
Done when: order 2 for n = 2 and 3, nu = 0 and 0.35). Two independent formulations: the Warp 3D
discrete elastic rod (drod.rod3d: quaternion frames, Bergou's bending and twist, its Hessian's
out-of-plane block along the planar DER's branch) and the Chebyshev second variation of the
continuum (drod.reference.out_of_plane, docs/out-of-plane.md). The tool
tools/check_rod3d_reference.py writes the same table to results/rod3d/reference_check.md."""

from __future__ import annotations

import math

import pytest

from drod.reference import compute_branch, out_of_plane_onsets
from drod.rod3d.onset import out_of_plane_onset


def _reference_onset(n: float, nu: float) -> float:
    res = out_of_plane_onsets(compute_branch(n, alpha_max=250.0 if n <= 2 else 350.0), poisson=nu)
    assert res.success, res.message
    return next(o.alpha for o in res.onsets if o.kind == "loss")


@pytest.mark.slow
@pytest.mark.parametrize("n, Ns", [(2, (50, 100, 200)), (3, (40, 80, 160))])
@pytest.mark.parametrize("nu", [0.0, 0.35])
def test_3d_rod_onset_converges_at_second_order_to_the_reference(n, Ns, nu):
    ref = _reference_onset(n, nu)
    errors = [abs(out_of_plane_onset(n, N, poisson=nu).alpha - ref) for N in Ns]
    orders = [math.log2(errors[k] / errors[k + 1]) for k in range(len(errors) - 1)]
    # the DER's bending and twist are second-order accurate in h = 1/N; issue 23 asks the observed
    # order in [1.8, 2.2] (measured 2.00-2.10, results/rod3d/reference_check.md)
    assert all(1.8 <= p <= 2.2 for p in orders), (errors, orders)
    # and the finest rod within 1 % of the continuum (measured 0.23-0.83 %): not a different crossing
    assert errors[-1] < 0.01 * ref, errors
