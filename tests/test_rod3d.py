"""The 3D discrete elastic rod (drod.rod3d): derivatives against finite differences, the energy
against an independent frame-by-frame formula, the planar DER recovered exactly on planar states,
a closed form for the out-of-plane compliance of the rest arc, its equilibria against the planar
DER's below the out-of-plane instability, and the instability load's convergence."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import linalg

from drod.der import RelaxParams
from drod.der import model as D
from drod.ramp import relax_from_rest
from drod.rod3d import model as M
from drod.rod3d.onset import out_of_plane_onset, planar_out_of_plane_eigenvalue
from drod.rod3d.relax import Relax3DParams, relax3d, stability

EPS = np.finfo(float).eps


def random_state(model, amplitude=0.3, seed=0):
    """A genuinely 3D state: the rest shape moved by random frame rotations of ``amplitude`` rad."""
    rng = np.random.default_rng(seed)
    return M.apply_step(model, M.rest_state(model), amplitude * rng.standard_normal((model.segments, 3)))


def rodrigues(axis, angle, v):
    axis = axis / np.linalg.norm(axis)
    return v * math.cos(angle) + np.cross(axis, v) * math.sin(angle) + axis * np.dot(axis, v) * (1 - math.cos(angle))


def energy_from_frames(model, quats, alpha):
    """Bergou's energy computed edge by edge from the frames as vectors (cross products, an explicit
    parallel transport by Rodrigues' formula, atan2 for the twist), independent of the quaternion
    formulas (3) of drod/rod3d/model.py."""
    F = M.frames(quats)
    Fc = M.frames(M.CLAMP_QUATERNION[None])[0]
    allF = np.concatenate([Fc[None], F])
    E = 0.0
    for i in range(model.segments):
        A, B = allF[i], allF[i + 1]
        ta, tb = A[:, 2], B[:, 2]
        cr = np.cross(ta, tb)
        s = np.linalg.norm(cr)
        psi = math.atan2(s, np.dot(ta, tb))
        kb = psi * cr / s
        l = model.lengths[i]
        E += (kb @ kb - l * model.kappa0 * (kb @ A[:, 1] + kb @ B[:, 1]) + l * l * model.kappa0**2) / (2 * l)
        Pd1 = rodrigues(cr, psi, A[:, 0])
        m = math.atan2(np.dot(np.cross(Pd1, B[:, 0]), tb), np.dot(Pd1, B[:, 0]))
        E += model.twist_stiffness * m * m / (2 * l)
        E += alpha * model.h * model.weights[i] * tb[1]
    return E


# ----------------------------------------------------------------------------- validation
@pytest.mark.parametrize("nu", [-0.1, 0.6, math.nan, "0.3", True])
def test_bad_poisson_rejected(nu):
    with pytest.raises(ValueError, match="poisson"):
        M.Rod3DModel(2, 20, nu)


@pytest.mark.parametrize("kw", [{"tol": 0.0}, {"max_step": -1.0}, {"max_iterations": 0}, {"escape_step": math.inf}])
def test_bad_relax_params_rejected(kw):
    with pytest.raises(ValueError):
        Relax3DParams(**kw)


def test_bad_state_rejected():
    m = M.Rod3DModel(2, 20)
    with pytest.raises(ValueError, match="shape"):
        M.energy(m, np.zeros((19, 4)), 1.0)
    with pytest.raises(ValueError, match="unit"):
        M.energy(m, 2.0 * M.rest_state(m), 1.0)


# ----------------------------------------------------------------------------- energy and derivatives
@pytest.mark.parametrize("seed", [0, 1])
def test_energy_matches_frame_by_frame_formula(seed):
    m = M.Rod3DModel(2.3, 17, 0.35)
    q = random_state(m, 0.4, seed)
    # both sum 17 terms of size <= ~50: round-off ~1e-13 absolute
    assert M.energy(m, q, 7.5) == pytest.approx(energy_from_frames(m, q, 7.5), rel=1e-12, abs=1e-12)


@pytest.mark.parametrize("alpha", [0.0, 40.0])
def test_gradient_is_finite_difference_of_energy(alpha):
    m = M.Rod3DModel(2, 16, 0.35)
    q = random_state(m)
    dq0 = 0.05 * np.random.default_rng(3).standard_normal((16, 3))  # away from the chart's centre
    g = M.gradient(m, q, alpha, dq0)
    eps = 1e-6
    fd = np.empty(g.size)
    for k in range(g.size):
        e = np.zeros(g.size)
        e[k] = eps
        fd[k] = (M.energy(m, q, alpha, dq0 + e.reshape(-1, 3)) - M.energy(m, q, alpha, dq0 - e.reshape(-1, 3))) / (2 * eps)
    # central differences: truncation eps^2 |E'''| ~ 1e-12 * 1e3, round-off EPS |E| / eps ~ 1e-8
    assert np.max(np.abs(g - fd)) < 1e-6 * max(1.0, np.max(np.abs(g)))


@pytest.mark.parametrize("alpha", [0.0, 40.0])
def test_hessian_is_finite_difference_of_gradient(alpha):
    m = M.Rod3DModel(2, 16, 0.35)
    q = random_state(m, seed=4)
    dq0 = 0.05 * np.random.default_rng(5).standard_normal((16, 3))
    H = M.hessian_dense(m, q, alpha, dq0)
    eps = 1e-6
    fd = np.empty_like(H)
    for k in range(H.shape[0]):
        e = np.zeros(H.shape[0])
        e[k] = eps
        fd[:, k] = (M.gradient(m, q, alpha, dq0 + e.reshape(-1, 3)) - M.gradient(m, q, alpha, dq0 - e.reshape(-1, 3))) / (2 * eps)
    # as above, one derivative higher: round-off EPS |g| / eps ~ 1e-8 relative
    assert np.max(np.abs(H - fd)) < 1e-6 * np.max(np.abs(H))
    assert np.array_equal(H, H.T)
    # banded: nothing beyond the half-bandwidth 5
    i, j = np.nonzero(H)
    assert np.max(np.abs(i - j)) <= M.BANDWIDTH


def test_rest_shape_has_zero_force():
    for n, N in [(2, 20), (3, 60), (0.7, 13)]:
        m = M.Rod3DModel(n, N)
        q = M.rest_state(m)
        # the gradient's terms are ~ psi/h ~ 2 pi n: round-off ~ 1e-14
        assert np.max(np.abs(M.gradient(m, q, 0.0))) < 1e-12
        assert abs(M.energy(m, q, 0.0)) < 1e-12


def test_planar_states_are_the_planar_der():
    """On a planar state: the energy is the planar DER's, the rho2 gradient and Hessian are the
    planar DER's in its edge angles, and the out-of-plane gradient and in/out coupling vanish."""
    N, alpha = 30, 61.0
    m, d = M.Rod3DModel(2, N, 0.35), D.RodModel(2, N)
    phi = D.rest_angles(d) + 0.3 * np.random.default_rng(0).standard_normal(N)
    q = M.planar_state(m, phi)
    assert M.energy(m, q, alpha) == pytest.approx(D.energy(d, phi, alpha), rel=1e-13, abs=1e-13)  # round-off
    g = M.gradient(m, q, alpha).reshape(N, 3)
    assert np.max(np.abs(g[:, 1] - D.gradient(d, phi, alpha))) < 1e-12  # round-off of terms ~ 1/h
    assert np.max(np.abs(g[:, [0, 2]])) < 1e-12  # z -> -z symmetry: exactly zero up to round-off
    H = M.hessian_dense(m, q, alpha)
    diag, off = D.hessian(d, phi, alpha)
    Hin = H[1::3, 1::3]
    assert np.max(np.abs(np.diag(Hin) - diag)) < 1e-10 and np.max(np.abs(np.diag(Hin, 1) - off)) < 1e-10  # ~1/h round-off
    cross = H[np.ix_(np.arange(1, 3 * N, 3), np.r_[np.arange(0, 3 * N, 3), np.arange(2, 3 * N, 3)])]
    assert np.max(np.abs(cross)) < 1e-10


def test_invariances():
    """Rigid rotations of every frame leave the bending and twist of the interior nodes unchanged
    (the clamp and gravity are what break them); the mirror z -> -z of a perturbation of a planar
    state leaves the whole energy unchanged."""
    m = M.Rod3DModel(2, 24, 0.35)
    q = random_state(m, seed=7)
    rot = np.array([math.cos(0.6), *(math.sin(0.6) * np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]))])
    q2 = M._qmul(np.broadcast_to(rot, q.shape), q)
    a, b = M.node_terms(m, q, 0.0), M.node_terms(m, q2, 0.0)
    for key in ("bend", "twist", "psi", "m"):
        assert np.max(np.abs(a[key][1:] - b[key][1:])) < 1e-12  # round-off
    assert abs(a["bend"][0] - b["bend"][0]) > 1e-3  # the clamp term does see the rotation
    planar = M.planar_state(m, D.rest_angles(D.RodModel(2, 24)) * 0.8)
    dq = 0.2 * np.random.default_rng(8).standard_normal((24, 3))
    mirror = dq * np.array([-1.0, 1.0, -1.0])
    assert M.energy(m, planar, 30.0, dq) == pytest.approx(M.energy(m, planar, 30.0, mirror), rel=1e-13)


def test_chart_recentring():
    """Moving the state by dq (apply_step) and evaluating at the new chart's centre gives the
    energy of the old chart at dq: the coordinates are one consistent chart."""
    m = M.Rod3DModel(2, 20)
    q = random_state(m, seed=9)
    dq = 0.1 * np.random.default_rng(10).standard_normal((20, 3))
    assert M.energy(m, M.apply_step(m, q, dq), 12.0) == pytest.approx(M.energy(m, q, 12.0, dq), rel=1e-13)


# ----------------------------------------------------------------------------- closed form
@pytest.mark.parametrize("nu", [0.0, 0.35, 0.5])
def test_out_of_plane_compliance_of_rest_arc_converges_to_castigliano(nu):
    """Tip force P normal to the plane of the unloaded clamped arc (radius R = 1/(2 pi n), angle
    2 pi n): moment P R sin(phi), torque P R (1 - cos(phi)) (phi from the free end), so the tip
    deflection is P R^3 (pi n / K + 3 pi n / C) for integer n. The DER's compliance c^T H^-1 c (c
    the tip's z along the coordinates) converges to it at second order."""
    n = 2
    R = 1.0 / (2 * math.pi * n)
    exact = R**3 * math.pi * n * (1.0 + 3.0 * (1.0 + nu))
    errors = []
    for N in (25, 50, 100, 200):
        m = M.Rod3DModel(n, N, nu)
        q = M.rest_state(m)
        F = M.frames(q)
        # first-order tip z along each coordinate: the body rotation (r1, r2, 0) moves e3 by (r2, -r1, 0)
        c = np.zeros((N, 3))
        c[:, 0] = -m.h * F[:, 2, 1]
        c[:, 1] = m.h * F[:, 2, 0]
        c = c.reshape(-1)
        compliance = c @ linalg.solveh_banded(M.hessian_banded(m, q, 0.0), c)
        errors.append(abs(compliance - exact))
    order = np.polyfit(np.log([25, 50, 100, 200]), np.log(errors), 1)[0]
    assert -2.05 < order < -1.95  # second order (fitted -1.96 to -1.97; successive orders 1.90 -> 1.99)
    assert errors[-1] < 2e-3 * exact  # and small: 1.2-1.7e-3 relative at N = 200 (measured)


# ----------------------------------------------------------------------------- equilibria
@pytest.mark.parametrize("n,N,alpha", [(2, 50, 30.0), (2, 100, 30.0), (3, 50, 50.0), (3, 100, 50.0)])
def test_3d_equilibrium_below_onset_is_the_planar_ders(n, N, alpha):
    """Relaxed in 3D from the rest shape below the out-of-plane onset (44.4 for n = 2 and 70.2 for
    n = 3 at nu = 0.35), the rod stays in its plane to round-off and is the planar DER's
    equilibrium (drod.ramp.relax_from_rest) to the two solvers' tolerance."""
    m = M.Rod3DModel(n, N, 0.35)
    r = relax3d(m, alpha, M.rest_state(m), params=Relax3DParams(tol=1e-12))
    assert r.success and r.stable, r.message
    assert r.max_out_of_plane < 1e-14 and r.max_twist < 1e-12  # round-off (nodes ~1, twist ~ rad/h)
    d = relax_from_rest(n, alpha, N, params=RelaxParams(tol=1e-12))
    t = M.tangents(r.quats)
    phi = np.unwrap(np.arctan2(t[:, 1], t[:, 0]))
    assert np.max(np.abs(phi - d.phi)) < 1e-10  # both Newton steps below 1e-12 rad, ~N-amplified
    assert r.energy == pytest.approx(d.energy, rel=1e-12)


def test_perturbation_grows_or_decays_as_the_eigenvalue_says():
    """From the planar DER's state plus a small out-of-plane perturbation, the 3D rod returns to the
    plane where the out-of-plane eigenvalue is positive and leaves it where it is negative."""
    n, N, nu = 2, 60, 0.35
    m = M.Rod3DModel(n, N, nu)
    rng = np.random.default_rng(11)
    kick = np.zeros((N, 3))
    kick[:, [0, 2]] = 1e-3 * rng.standard_normal((N, 2))
    for alpha, leaves in ((30.0, False), (60.0, True)):
        d = relax_from_rest(n, alpha, N, params=RelaxParams(tol=1e-12))
        lam = planar_out_of_plane_eigenvalue(m, d.phi, alpha)
        assert (lam < 0) == leaves
        q = M.apply_step(m, M.planar_state(m, d.phi), kick)
        r = relax3d(m, alpha, q)
        assert r.success and r.stable, r.message
        if leaves:
            assert r.max_out_of_plane > 0.05 and r.energy < d.energy - 0.1  # a new, lower state
        else:
            assert r.max_out_of_plane < 1e-8  # back in the plane (tol 1e-10 rad on the angles)


def test_planar_saddle_and_escape():
    """Above the onset the planar state is a saddle of the 3D rod (Morse index 1); a relaxation
    from it stays there (its gradient has no out-of-plane part) and says UNSTABLE, while
    ``escape`` leaves it along the lowest mode, to the +z mirror image, reproducibly."""
    n, N = 2, 60
    m = M.Rod3DModel(n, N, 0.35)
    d = relax_from_rest(n, 60.0, N, params=RelaxParams(tol=1e-12))
    q = M.planar_state(m, d.phi)
    r = relax3d(m, 60.0, q)
    assert r.success and not r.stable and r.morse_index == 1 and "UNSTABLE" in r.message
    e1 = relax3d(m, 60.0, q, params=Relax3DParams(escape=True))
    e2 = relax3d(m, 60.0, q, params=Relax3DParams(escape=True))
    assert e1.success and e1.stable and e1.escapes == 1
    assert e1.tip[2] > 0.05  # the +z image
    assert np.array_equal(e1.quats, e2.quats)  # deterministic
    assert stability(m, e1.quats, 60.0)[0] == 0


def test_unconverged_relaxation_is_reported():
    m = M.Rod3DModel(2, 40)
    r = relax3d(m, 100.0, M.rest_state(m), params=Relax3DParams(max_iterations=2))
    assert r.status == "max_iterations" and not r.success and "no convergence" in r.message


# ----------------------------------------------------------------------------- the onset
@pytest.mark.slow
@pytest.mark.parametrize("n,Ns", [(2, (50, 100, 200)), (3, (40, 80, 160))])
@pytest.mark.parametrize("nu", [0.0, 0.35])
def test_out_of_plane_onset_converges_at_second_order(n, Ns, nu):
    """Self-convergence of the load where the planar branch's out-of-plane eigenvalue crosses zero
    (successive differences at N, 2N, 4N). The comparison with the reference's continuum onset
    (issue 22's drod.reference.out_of_plane_onsets) is tools/check_rod3d_reference.py."""
    alphas = []
    for N in Ns:
        r = out_of_plane_onset(n, N, poisson=nu)
        assert r.status == "found" and r.bracket[1] - r.bracket[0] <= 1e-9, r.message
        alphas.append(r.alpha)
    d1, d2 = alphas[1] - alphas[0], alphas[2] - alphas[1]
    order = math.log2(d1 / d2)
    assert 1.8 <= order <= 2.2, (alphas, order)  # issue 23's window (measured 2.02-2.13)
    # the onset lies before the planar branch's first fold (n = 2: 180.5, n = 3: 299.3)
    assert alphas[-1] < (180.0 if n == 2 else 299.0)
