"""drod.der.dynamics, the numpy side of the damped pseudo-dynamics, against numpy's dense
eigen-solver and the closed form of the semi-implicit drag."""

import numpy as np
import pytest

from drod.der import dynamics
from drod.der import model as dm


def test_drag_factors_closed_form():
    # no drag: a plain kick; c dt / 2 = 1: the velocity is forgotten (keep = 0), kick = dt / 2
    assert dynamics.drag_factors(0.0, 1.8) == (1.0, 1.8)
    keep, kick = dynamics.drag_factors(1.0, 2.0)
    assert keep == 0.0 and kick == 1.0
    with pytest.raises(ValueError, match="damping"):
        dynamics.drag_factors(-1.0, 1.0)
    with pytest.raises(ValueError, match="dt"):
        dynamics.drag_factors(0.1, 0.0)


def _state(n=2.0, N=30, alpha=60.0):
    m = dm.RodModel(n, N)
    phi = dm.rest_angles(m) + 0.05 * np.sin(np.linspace(0.0, 3.0, N))
    return m, phi, alpha


def test_scaled_min_eigenvalue_matches_dense():
    m, phi, alpha = _state()
    mass = m.gershgorin(alpha)
    d, e = dm.hessian(m, phi, alpha)
    r = 1.0 / np.sqrt(mass)
    A = np.diag(d * r * r) + np.diag(e * r[:-1] * r[1:], 1) + np.diag(e * r[:-1] * r[1:], -1)
    want = np.linalg.eigvalsh(A)[0]
    # bisection to full precision: a few ulps of the Gershgorin scale (~1)
    assert dynamics.scaled_min_eigenvalue(m, phi, alpha, mass) == pytest.approx(want, abs=1e-12)


def test_softest_mode_is_the_lowest_eigenvector():
    m, phi, alpha = _state()
    d, e = dm.hessian(m, phi, alpha)
    w, V = np.linalg.eigh(np.diag(d) + np.diag(e, 1) + np.diag(e, -1))
    want = V[:, 0] / np.max(np.abs(V[:, 0]))
    got = dynamics.softest_mode(m, phi, alpha, np.ones(phi.size))
    got = got * np.sign(got @ want)
    # inverse iteration converges like (w0 / w1)^iterations; 6 iterations here
    assert np.max(np.abs(got - want)) < 10 * abs(w[0] / w[1]) ** 6 + 1e-12


def test_leapfrog_step_is_the_kick_drift_update():
    m, phi, alpha = _state()
    mass = m.gershgorin(alpha)
    v = np.full(phi.size, 0.01)
    keep, kick = dynamics.drag_factors(0.2, 1.8)
    p1, v1 = dynamics.leapfrog_step(m, phi, v, alpha, 1.0 / mass, keep, kick, 1.8)
    v_want = keep * v - kick * dm.gradient(m, phi, alpha) / mass
    np.testing.assert_allclose(v1, v_want, rtol=1e-14, atol=1e-16)  # x / m against x * (1 / m): an ulp
    np.testing.assert_allclose(p1, phi + 1.8 * v1, rtol=0, atol=1e-15)


def test_the_kernels_leapfrog_is_the_compiled_twin():
    """relax_kernel's viscous step (drod.der.kernels.drag_factors, leapfrog_step) and
    drod.der.dynamics' numpy one: one definition, two languages, the same numbers."""
    from kernel_probes import probe_leapfrog

    m, phi, alpha = _state()
    mass = m.gershgorin(alpha)
    v = 0.01 * np.cos(np.linspace(0.0, 2.0, phi.size))
    for damping, dt in ((0.0, 1.8), (0.3, 1.5), (2.0, 1.0)):
        (keep, kick), p1, v1 = probe_leapfrog(phi, v, dm.gradient(m, phi, alpha), 1.0 / mass, damping=damping, dt=dt)
        want_keep, want_kick = dynamics.drag_factors(damping, dt)
        # the same IEEE operations in the same order: equal to the last bit, an ulp allowed for a
        # compiler that fuses a multiply-add
        assert keep == pytest.approx(want_keep, rel=2.3e-16, abs=0) and kick == pytest.approx(want_kick, rel=2.3e-16, abs=0)
        p_want, v_want = dynamics.leapfrog_step(m, phi, v, alpha, 1.0 / mass, want_keep, want_kick, dt)
        np.testing.assert_allclose(v1, v_want, rtol=4.5e-16, atol=1e-18)
        np.testing.assert_allclose(p1, p_want, rtol=4.5e-16, atol=1e-18)
