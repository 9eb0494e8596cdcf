"""The edge-angle DER model: numpy reference (drod.der.model) and the Warp kernels' building blocks
(evaluated through drod.der.kernels' probes and compared with the numpy reference)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import kernel_probes as K
from drod.der.model import (
    RodModel,
    energy,
    energy_from_nodes,
    gradient,
    hessian,
    min_eigenvalue,
    morse_index,
    nodes,
    observables,
    rest_angles,
    stable,
    tangent,
)
from drod.der.tridiag import thomas_solve

EPS = np.finfo(float).eps
RESOLUTIONS = [2, 3, 25, 64, 200]


def dense(diag, off):
    return np.diag(diag) + np.diag(off, 1) + np.diag(off, -1)


def perturbed(model, amplitude=0.3, seed=0):
    rng = np.random.default_rng(seed)
    return rest_angles(model) + amplitude * rng.standard_normal(model.segments)


def newton_equilibrium(model, alpha, steps=40):
    """Equilibrium on the rest-shape branch by numpy Newton with a fine ramp (independent of Warp)."""
    phi = rest_angles(model)
    for a in np.linspace(0.0, alpha, 11)[1:]:
        for _ in range(steps):
            d, o = hessian(model, phi, a)
            dx = thomas_solve(d, o, gradient(model, phi, a))
            phi = phi - dx
            if np.abs(dx).max() < 1e-13:
                break
    return phi


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize("n", [0, -1.0, math.nan, math.inf, "2", True])
def test_bad_windings_rejected(n):
    with pytest.raises(ValueError, match="n "):
        RodModel(n, 10)


@pytest.mark.parametrize("segments", [1, 0, 2.5, "10", True])
def test_bad_segments_rejected(segments):
    with pytest.raises(ValueError, match="segments"):
        RodModel(2, segments)


def test_bad_alpha_and_phi_rejected():
    m = RodModel(2, 10)
    with pytest.raises(ValueError, match="alpha"):
        energy(m, rest_angles(m), math.nan)
    with pytest.raises(ValueError, match="shape"):
        gradient(m, np.zeros(9), 1.0)
    with pytest.raises(ValueError, match="finite"):
        m.state(np.full(10, np.inf))


def test_model_is_immutable():
    m = RodModel(2, 10)
    with pytest.raises(AttributeError):
        m.n = 3
    with pytest.raises(ValueError):
        m.weights[0] = 1.0


# ----------------------------------------------------------------------------- closed forms
@pytest.mark.parametrize("N", RESOLUTIONS)
@pytest.mark.parametrize("n", [0.5, 2.0, 5.0])
def test_rest_shape_is_equilibrium_at_zero_load(n, N):
    m = RodModel(n, N)
    phi = rest_angles(m)
    # psi_i = phi_i - phi_{i-1} carries the rounding of |phi| <= |kappa0|, amplified by 1/h in psi/h:
    # each moment vanishes to ~ EPS |kappa0| / h, and g is a difference of two moments
    floor = 4 * EPS * abs(m.kappa0) / m.h
    g = gradient(m, phi, 0.0)
    assert np.abs(g).max() <= 2 * floor
    assert energy(m, phi, 0.0) <= floor**2
    # its nodes form a regular polygon inscribed in the circle tangent to +x at the clamp: chords h
    # subtending kappa0 h, signed radius R = h / (2 sin(|kappa0| h / 2)) -> 1/(2 pi n) as h -> 0,
    # centre (0, -R)
    R = m.h / (2 * math.sin(abs(m.kappa0) * m.h / 2))
    xy = nodes(phi)
    np.testing.assert_allclose(np.hypot(xy[:, 0], xy[:, 1] + R), abs(R), rtol=1e-12)  # cumsum rounding


def test_weights_are_hanging_mass():
    m = RodModel(2, 7)
    # lumped masses h (interior), h/2 (tip): W_j = mass below edge j
    masses = np.full(m.segments + 1, m.h)
    masses[-1] = m.h / 2
    below = np.array([masses[j + 1 :].sum() for j in range(m.segments)])
    np.testing.assert_allclose(m.weights, below, rtol=1e-14)
    # and gravity energy = alpha sum m_k y_k
    phi = perturbed(m)
    a = 3.7
    e_g = energy(m, phi, a) - energy(m, phi, 0.0)
    np.testing.assert_allclose(e_g, a * np.sum(masses[1:] * nodes(phi)[1:, 1]), rtol=1e-12, atol=1e-14)


@pytest.mark.parametrize("N", RESOLUTIONS)
def test_gradient_matches_finite_differences(N):
    m = RodModel(2, N)
    phi, a = perturbed(m), 80.0
    g = gradient(m, phi, a)
    eps = 1e-6
    fd = np.array([(energy(m, phi + eps * e, a) - energy(m, phi - eps * e, a)) / (2 * eps) for e in np.eye(N)])
    # central differences: O(eps^2 E''') truncation + O(EPS |E| / eps) rounding ~ 1e-8 of the scale
    scale = np.abs(g).max() + abs(m.kappa0)
    assert np.abs(g - fd).max() <= 1e-7 * scale


@pytest.mark.parametrize("N", RESOLUTIONS)
def test_hessian_matches_finite_differences(N):
    m = RodModel(2, N)
    phi, a = perturbed(m), 80.0
    Hd = dense(*hessian(m, phi, a))
    eps = 1e-6
    fd = np.array([(gradient(m, phi + eps * e, a) - gradient(m, phi - eps * e, a)) / (2 * eps) for e in np.eye(N)])
    # same budget as the gradient test, relative to the largest entry (3/h)
    assert np.abs(Hd - fd).max() <= 1e-7 * np.abs(Hd).max()
    assert np.array_equal(Hd, Hd.T)


@pytest.mark.parametrize("N", [2, 25, 64])
def test_eigen_stability_tangent_against_dense_linear_algebra(N):
    m = RodModel(2, N)
    for seed, a in [(0, 80.0), (1, 400.0), (2, 0.0)]:
        phi = perturbed(m, seed=seed)
        d, o = hessian(m, phi, a)
        ev = np.linalg.eigvalsh(dense(d, o))
        # bisection runs to 4 ulps of the Gershgorin scale; eigvalsh is backward stable to ~N ulps
        assert min_eigenvalue(m, phi, a, per_length=False) == pytest.approx(ev[0], abs=1e-12 * np.abs(ev).max())
        assert min_eigenvalue(m, phi, a) == pytest.approx(ev[0] / m.h, abs=1e-12 * np.abs(ev).max() / m.h)
        assert morse_index(m, phi, a) == int(np.sum(ev <= 0))
        assert stable(m, phi, a) == bool(ev[0] > 0)
        t = tangent(m, phi, a)
        ref = np.linalg.solve(dense(d, o), -m.h * m.weights * np.cos(phi))
        np.testing.assert_allclose(t, ref, rtol=1e-8, atol=1e-12 * np.abs(ref).max())


def test_min_eigenvalue_relative_tolerance():
    m = RodModel(2, 50)
    d, o = hessian(m, rest_angles(m), 30.0)
    exact = np.linalg.eigvalsh(dense(d, o))[0]
    from drod.der.tridiag import min_eigenvalue as tri_min

    assert tri_min(d, o, rtol=1e-3) == pytest.approx(exact, rel=1e-3)


def test_thomas_reports_singular_pivot():
    assert thomas_solve(np.array([0.0, 1.0]), np.array([1.0]), np.ones(2)) is None


def test_unloaded_lowest_eigenvalue_converges_to_clamped_free_laplacian():
    # -v'' with v(0) = 0, v'(1) = 0: lowest eigenvalue (pi/2)^2; the cell-centred clamp is 2nd order
    errs = []
    Ns = [25, 50, 100, 200]
    for N in Ns:
        m = RodModel(2, N)
        errs.append(abs(min_eigenvalue(m, rest_angles(m), 0.0) - (math.pi / 2) ** 2))
    slope = np.polyfit(np.log(1.0 / np.array(Ns)), np.log(errs), 1)[0]
    # second order expected: the band +-0.1 allows the pre-asymptotic drift at N = 25 and fails a
    # first-order clamp (the usual two-node clamp) as well as an accidentally exact one
    assert 1.9 <= slope <= 2.1


@pytest.mark.parametrize("N", [16, 50])
def test_tangent_matches_finite_differences_of_equilibria(N):
    m = RodModel(2, N)
    a, da = 60.0, 1e-4
    phi = newton_equilibrium(m, a)
    t = tangent(m, phi, a)

    def solve_at(alpha):
        p = phi.copy()
        for _ in range(30):
            d, o = hessian(m, p, alpha)
            dx = thomas_solve(d, o, gradient(m, p, alpha))
            p -= dx
            if np.abs(dx).max() < 1e-14:
                break
        return p

    fd = (solve_at(a + da) - solve_at(a - da)) / (2 * da)
    # O(da^2) truncation and ~1e-13/da Newton-floor noise: 1e-6 of |t|
    assert np.abs(fd - t).max() <= 1e-6 * np.abs(t).max()


@pytest.mark.parametrize("N", [20, 80])
def test_discrete_clamp_moment_balance(N):
    # telescoping (3) = 0 from the free end: 2 phi0/h - kappa0 = -alpha sum_k m_k x_k
    m = RodModel(2, N)
    a = 70.0
    phi = newton_equilibrium(m, a)
    assert np.abs(gradient(m, phi, a)).max() < 1e-10
    masses = np.full(N, m.h)
    masses[-1] = m.h / 2
    lhs = 2 * phi[0] / m.h - m.kappa0
    rhs = -a * np.sum(masses * nodes(phi)[1:, 0])
    assert lhs == pytest.approx(rhs, abs=1e-9)  # Newton residual 1e-10 times N moments


# ----------------------------------------------------------------------------- rigid motions
@pytest.mark.parametrize("N", [4, 30, 120])  # |kappa0 h| < pi: atan2 turning angles do not wrap
def test_energy_from_nodes_is_rigid_motion_invariant(N):
    m = RodModel(1.5, N)
    phi = perturbed(m, amplitude=0.1)
    p = nodes(phi)
    e0 = energy_from_nodes(p, kappa0=m.kappa0)
    rng = np.random.default_rng(5)
    for _ in range(5):
        angle = rng.uniform(0, 2 * np.pi)
        c, s = np.cos(angle), np.sin(angle)
        R = np.array([[c, -s], [s, c]])
        q = p @ R.T + rng.normal(size=2) * 10
        # rotations of O(1) coordinates by 10-unit translations lose ~1e-15 * 10 / h in the angles
        assert energy_from_nodes(q, kappa0=m.kappa0) == pytest.approx(e0, rel=1e-9)
    # and it is the interior bending energy (2b) of the clamped model, with the clamp term removed
    clamp = 0.25 * m.h * (2 * phi[0] / m.h - m.kappa0) ** 2
    assert energy_from_nodes(p, kappa0=m.kappa0) == pytest.approx(energy(m, phi, 0.0) - clamp, rel=1e-12)


def test_energy_from_nodes_rejects_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        energy_from_nodes(np.zeros((2, 2)), kappa0=1.0)


def test_observables_of_rest_shape():
    m = RodModel(2, 40)
    obs = observables(m, rest_angles(m), 0.0)
    assert obs["clamp_curvature"] == pytest.approx(m.kappa0, rel=1e-14)
    assert obs["tip_angle"] == pytest.approx(m.kappa0, rel=1e-14)  # theta(1) = kappa0 * 1
    # an integer number of windings closes the circle: the chord polygon closes too
    assert abs(obs["tip_x"]) < 1e-14 and abs(obs["tip_y"]) < 1e-14
    assert obs["hamiltonian_spread"] < 1e-11  # u^2/2 = kappa0^2/2 everywhere; rounding of psi/h


# ----------------------------------------------------------------------------- Warp building blocks
@pytest.mark.parametrize("N", [2, 3, 25, 200])
def test_kernel_building_blocks_match_numpy(N):
    """Energy, gradient, Hessian, moments and weights of the Warp functions (K.probe_rod) against
    drod.der.model: same formulas, same operation order up to the summations."""
    m = RodModel(2, N)
    for a in (0.0, 50.0):
        phi = perturbed(m, amplitude=1e-3) if N > 3 else perturbed(m)
        pr = K.probe_rod(m.kappa0, a, phi)
        g = gradient(m, phi, a)
        # a few ulps of the moment scale |kappa0| + |g|
        assert np.abs(pr["gradient"] - g).max() <= 64 * EPS * (abs(m.kappa0) + np.abs(g).max())
        e = energy(m, phi, a)
        assert pr["energy"] == pytest.approx(e, abs=1e-13 * (abs(e) + m.kappa0**2))
        d, o = hessian(m, phi, a)
        np.testing.assert_allclose(pr["hessian_diag"], d, rtol=8 * EPS, atol=8 * EPS * np.abs(d).max())
        np.testing.assert_array_equal(pr["hessian_off"], o)
        ref = np.concatenate([[2 * phi[0] / m.h - m.kappa0], np.diff(phi) / m.h - m.kappa0, [0.0]])
        np.testing.assert_allclose(pr["moments"], ref, rtol=8 * EPS, atol=8 * EPS * abs(m.kappa0))
        np.testing.assert_allclose(pr["weights"], m.weights, rtol=0, atol=4 * EPS)


def test_kernel_pointwise_functions_match_numpy():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=17), rng.normal(size=17)
    inv_h, k0 = 37.0, -2 * math.pi * 1.3
    clamp, node = K.probe_pointwise(a, b, inv_h=inv_h, kappa0=k0)
    np.testing.assert_array_equal(clamp, 2.0 * a * inv_h - k0)
    np.testing.assert_array_equal(node, (b - a) * inv_h - k0)


def test_kernel_kinetic_energy():
    m = RodModel(2, 9)
    v = np.linspace(-1, 1, 9)
    mass = m.gershgorin(10.0)
    pr = K.probe_rod(m.kappa0, 10.0, rest_angles(m), velocity=v, mass=mass)
    assert pr["kinetic"] == pytest.approx(0.5 * np.sum(mass * v * v), rel=1e-14)


def test_kernel_residual_is_newton_step_or_motion_with_documented_fallback():
    m = RodModel(2, 40)
    a, dt, lam = 10.0, 1.8, 0.01
    mass = m.gershgorin(a)
    phi = rest_angles(m)
    assert stable(m, phi, a)
    g = gradient(m, phi, a)
    newton = np.abs(thomas_solve(*hessian(m, phi, a), g)).max()

    def residual(phi, alpha, v=None, mass=mass):
        return K.probe_rod(m.kappa0, alpha, phi, velocity=v, mass=mass, dt=dt, lam=lam)["residual"]

    # at rest: the Newton step; with fast motion: the next drift dt |v|
    assert residual(phi, a) == pytest.approx(newton, rel=1e-12)
    v = np.full(40, 10.0 * newton / dt)
    assert residual(phi, a, v) == pytest.approx(10.0 * newton, rel=1e-12)
    # indefinite Hessian: ||M^-1 g||_inf / lam
    bad = perturbed(m, seed=0)
    assert not stable(m, bad, 100.0)
    mass = m.gershgorin(100.0)
    ref = np.abs(gradient(m, bad, 100.0) / mass).max() / lam
    assert residual(bad, 100.0, mass=mass) == pytest.approx(ref, rel=1e-12)
