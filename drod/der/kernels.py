"""Warp CPU kernels (float64) for the edge-angle discrete elastic rod of drod/model.py.

Layout: a batch of B independent rods is stored ragged. Rod b owns entries
``offsets[b] .. offsets[b+1]-1`` of every per-edge array (phi, velocity, gradient, mass, scratch);
per-rod scalars (kappa0, alpha, dt, damping, ...) are arrays of length B. One thread relaxes one rod
for many steps inside a single launch (the loop runs in the kernel).

Kernels take raw typed arrays only; the thin host wrappers ``eval_*`` below unpack
:class:`~drod.model.RodModel` / :class:`~drod.model.State` objects and are the only entry points the
rest of the package uses. Every ``@wp.func`` can be evaluated through a tiny wrapper kernel
(``probe_*``) so that the tests can compare it with the numpy reference.

Equation numbers refer to the docstring of drod/model.py.
"""

from __future__ import annotations

import threading

import numpy as np
import warp as wp

from drod.der.model import RodModel, State
from drod.der.warp_runtime import DEVICE, init

f64 = wp.float64

# Only forward kernels are needed (no autodiff): skipping the adjoint code halves the compile time.
wp.set_module_options({"enable_backward": False})

# Method codes shared with drod/relax.py.
METHOD_VISCOUS = 0
METHOD_KINETIC = 1
METHOD_PRECONDITIONED = 2
METHOD_NEWTON = 3

# Status codes written by relax_kernel.
STATUS_RUNNING = 0
STATUS_CONVERGED = 1
STATUS_MAX_ITERATIONS = 2
STATUS_DIVERGED = 3
# preconditioned only: no energy-decreasing step found along a descent direction (rounding floor)
STATUS_STALLED = 4


# ---------------------------------------------------------------------------------------------
# Pointwise functions
# ---------------------------------------------------------------------------------------------
@wp.func
def clamp_moment(phi0: f64, inv_h: f64, kappa0: f64) -> f64:
    """m_0 = 2 phi_0/h - kappa0: ghost edge phi_{-1} = -phi_0 at Voronoi length h/2 (2a)."""
    return f64(2.0) * phi0 * inv_h - kappa0


@wp.func
def node_moment(phi_prev: f64, phi_cur: f64, inv_h: f64, kappa0: f64) -> f64:
    """m_i = psi_i/h - kappa0 with the unwrapped turning angle psi_i = phi_i - phi_{i-1} (2b)."""
    return (phi_cur - phi_prev) * inv_h - kappa0


@wp.func
def edge_weight(j: int, h: f64) -> f64:
    """W_j = 1 - (j + 1/2) h, the weight hanging below edge j (2c)."""
    return f64(1.0) - (f64(j) + f64(0.5)) * h


@wp.func
def moment_at(phi: wp.array(dtype=f64), start: int, n_edges: int, i: int, inv_h: f64, kappa0: f64) -> f64:
    """Nodal moment m_i of the rod starting at ``start``; m_N = 0 at the free end."""
    m = f64(0.0)
    if i == 0:
        m = clamp_moment(phi[start], inv_h, kappa0)
    elif i < n_edges:
        m = node_moment(phi[start + i - 1], phi[start + i], inv_h, kappa0)
    return m


@wp.func
def hessian_diag(j: int, n_edges: int, h: f64, inv_h: f64, alpha: f64, phi_j: f64) -> f64:
    """Diagonal of the tridiagonal Hessian: c_j/h - alpha h W_j sin phi_j, c = 3, 2, ..., 2, 1."""
    c = f64(2.0)
    if j == 0:
        c = f64(3.0)
    elif j == n_edges - 1:
        c = f64(1.0)
    return c * inv_h - alpha * h * edge_weight(j, h) * wp.sin(phi_j)


# ---------------------------------------------------------------------------------------------
# Whole-rod functions (one rod, ragged storage)
# ---------------------------------------------------------------------------------------------
@wp.func
def rod_gradient(
    phi: wp.array(dtype=f64), start: int, n_edges: int, kappa0: f64, alpha: f64, grad: wp.array(dtype=f64)
):
    """grad_j = m_j - m_{j+1} + alpha h W_j cos phi_j (3), written to grad[start + j]."""
    h = f64(1.0) / f64(n_edges)
    inv_h = f64(n_edges)
    ah = alpha * h
    phi_left = phi[start]
    m_left = clamp_moment(phi_left, inv_h, kappa0)
    # the hot loop of the relaxation: interior edges branch-free, the free end (m_N = 0) after it
    for j in range(n_edges - 1):
        phi_right = phi[start + j + 1]
        m_right = node_moment(phi_left, phi_right, inv_h, kappa0)
        grad[start + j] = m_left - m_right + ah * edge_weight(j, h) * wp.cos(phi_left)
        m_left = m_right
        phi_left = phi_right
    grad[start + n_edges - 1] = m_left + ah * edge_weight(n_edges - 1, h) * wp.cos(phi_left)


@wp.func
def rod_energy(phi: wp.array(dtype=f64), start: int, n_edges: int, kappa0: f64, alpha: f64) -> f64:
    """Discrete energy (2) of one rod."""
    h = f64(1.0) / f64(n_edges)
    inv_h = f64(n_edges)
    m0 = clamp_moment(phi[start], inv_h, kappa0)
    e = f64(0.25) * h * m0 * m0
    for j in range(n_edges):
        if j > 0:
            m = node_moment(phi[start + j - 1], phi[start + j], inv_h, kappa0)
            e += f64(0.5) * h * m * m
        e += alpha * h * edge_weight(j, h) * wp.sin(phi[start + j])
    return e


@wp.func
def rod_kinetic(vel: wp.array(dtype=f64), mass: wp.array(dtype=f64), start: int, n_edges: int) -> f64:
    """Kinetic energy sum_j M_j v_j^2 / 2 of the fictitious dynamics."""
    k = f64(0.0)
    for j in range(n_edges):
        v = vel[start + j]
        k += f64(0.5) * mass[start + j] * v * v
    return k


@wp.func
def rod_newton_step(
    phi: wp.array(dtype=f64),
    grad: wp.array(dtype=f64),
    start: int,
    n_edges: int,
    alpha: f64,
    cp: wp.array(dtype=f64),
    dp: wp.array(dtype=f64),
) -> f64:
    """||H^-1 g||_inf [rad] by a Thomas solve of the tridiagonal Hessian; the solution is left in dp.

    Returns -1 if a Thomas pivot is not positive (H not positive definite: the Newton step is then
    not a distance to a stable equilibrium, and the caller falls back to another estimate).
    """
    h = f64(1.0) / f64(n_edges)
    inv_h = f64(n_edges)
    off = -inv_h
    ok = int(1)
    piv = hessian_diag(0, n_edges, h, inv_h, alpha, phi[start])
    if piv <= f64(0.0):
        ok = 0
    cp[start] = off / piv
    dp[start] = grad[start] / piv
    for j in range(1, n_edges):
        piv = hessian_diag(j, n_edges, h, inv_h, alpha, phi[start + j]) - off * cp[start + j - 1]
        if piv <= f64(0.0):
            ok = 0
        cp[start + j] = off / piv
        dp[start + j] = (grad[start + j] - off * dp[start + j - 1]) / piv
    r = f64(0.0)
    if ok == 1:
        x = dp[start + n_edges - 1]
        r = wp.abs(x)
        for k in range(1, n_edges):
            j = n_edges - 1 - k
            x = dp[start + j] - cp[start + j] * x
            dp[start + j] = x
            r = wp.max(r, wp.abs(x))
        if not wp.isfinite(r):
            ok = 0
    if ok == 0:
        r = f64(-1.0)
    return r


@wp.func
def rod_factor_solve(
    phi: wp.array(dtype=f64),
    grad: wp.array(dtype=f64),
    start: int,
    n_edges: int,
    alpha: f64,
    pivot_floor: f64,
    cp: wp.array(dtype=f64),
    dp: wp.array(dtype=f64),
) -> wp.vec2d:
    """x = P^-1 g by one Thomas (LDL^T) sweep of the tridiagonal Hessian H, solution left in dp.

    With ``pivot_floor > 0`` every pivot below the floor is replaced by max(|pivot|, floor): a
    modified LDL^T (Gill-Murray style) that factors P = H + E, E >= 0 diagonal, P positive definite
    and P = H wherever H's pivots clear the floor (every pivot of a stable, not-near-fold state).
    With ``pivot_floor <= 0`` the plain (possibly indefinite) LDL^T of H is used: the Newton step.

    Returns (||x||_inf, number of modified pivots); ||x||_inf = -1 when a pivot vanishes or x is not
    finite (plain factorisation of a singular H).
    """
    h = f64(1.0) / f64(n_edges)
    inv_h = f64(n_edges)
    off = -inv_h
    off2 = off * off
    ok = int(1)
    nmod = int(0)
    piv = f64(1.0)
    prev_c = f64(0.0)
    prev_d = f64(0.0)
    for j in range(n_edges):
        piv = hessian_diag(j, n_edges, h, inv_h, alpha, phi[start + j])
        if j > 0:
            piv = piv - off * prev_c
        if pivot_floor > f64(0.0):
            if piv < pivot_floor:
                piv = wp.max(wp.abs(piv), pivot_floor)
                nmod += 1
        elif piv == f64(0.0):
            ok = 0
            piv = f64(1.0)
        prev_c = off / piv
        prev_d = (grad[start + j] - off * prev_d) / piv
        cp[start + j] = prev_c
        dp[start + j] = prev_d
    x = dp[start + n_edges - 1]
    r = wp.abs(x)
    for k in range(1, n_edges):
        j = n_edges - 1 - k
        x = dp[start + j] - cp[start + j] * x
        dp[start + j] = x
        r = wp.max(r, wp.abs(x))
    if not wp.isfinite(r):
        ok = 0
    if ok == 0:
        r = f64(-1.0)
    return wp.vec2d(r, f64(nmod))


@wp.func
def rod_residual(
    phi: wp.array(dtype=f64),
    vel: wp.array(dtype=f64),
    grad: wp.array(dtype=f64),
    mass: wp.array(dtype=f64),
    start: int,
    n_edges: int,
    alpha: f64,
    dt: f64,
    lam: f64,
    cp: wp.array(dtype=f64),
    dp: wp.array(dtype=f64),
) -> f64:
    """Convergence measure [rad]: max(||H^-1 g||_inf, ||dt v||_inf).

    The first term is the Newton step, an estimate of the distance to the equilibrium in edge angles
    that means the same at every N; the second is the next pseudo-time step's motion, so that a state
    passing through the equilibrium at speed is not declared converged. Where H is not positive
    definite the Newton step is replaced by ||M^-1 g||_inf / lam, the distance bound given by the
    lowest eigenvalue estimate lam of M^-1 H (a Jacobi-scaled steepest-descent estimate).
    """
    r = rod_newton_step(phi, grad, start, n_edges, alpha, cp, dp)
    if r < f64(0.0):
        r = f64(0.0)
        for j in range(n_edges):
            r = wp.max(r, wp.abs(grad[start + j] / mass[start + j]))
        r = r / lam
    for j in range(n_edges):
        r = wp.max(r, wp.abs(dt * vel[start + j]))
    return r


@wp.func
def rod_inertia(phi: wp.array(dtype=f64), start: int, n_edges: int, alpha: f64) -> int:
    """Number of non-positive LDL^T pivots of the rod's Hessian at ``phi`` (0 iff positive definite:
    Sylvester's law of inertia; equals the Morse index unless a pivot is exactly 0)."""
    h = f64(1.0) / f64(n_edges)
    inv_h = f64(n_edges)
    off2 = inv_h * inv_h
    count = int(0)
    q = f64(1.0)
    for j in range(n_edges):
        d = hessian_diag(j, n_edges, h, inv_h, alpha, phi[start + j])
        if j == 0:
            q = d
        else:
            q = d - off2 / q
        if not q > f64(0.0):
            count += 1
            if q == f64(0.0):
                q = f64(1e-300)
    return count


@wp.kernel
def inertia_kernel(
    offsets: wp.array(dtype=wp.int32), alpha: wp.array(dtype=f64), phi: wp.array(dtype=f64), out: wp.array(dtype=wp.int32)
):
    b = wp.tid()
    start = int(offsets[b])
    out[b] = wp.int32(rod_inertia(phi, start, int(offsets[b + 1]) - start, alpha[b]))


# ---------------------------------------------------------------------------------------------
# The relaxation kernel
# ---------------------------------------------------------------------------------------------
@wp.kernel
def relax_kernel(
    offsets: wp.array(dtype=wp.int32),
    kappa0: wp.array(dtype=f64),
    alpha: wp.array(dtype=f64),
    dt: wp.array(dtype=f64),
    damping: wp.array(dtype=f64),
    lam: wp.array(dtype=f64),
    mass: wp.array(dtype=f64),
    inv_mass: wp.array(dtype=f64),
    phi: wp.array(dtype=f64),
    vel: wp.array(dtype=f64),
    grad: wp.array(dtype=f64),
    cp: wp.array(dtype=f64),
    dp: wp.array(dtype=f64),
    method: int,
    tol: f64,
    max_iterations: int,
    check_interval: int,
    divergence_factor: f64,
    out_status: wp.array(dtype=wp.int32),
    out_iterations: wp.array(dtype=wp.int32),
    out_residual: wp.array(dtype=f64),
    out_energy: wp.array(dtype=f64),
    out_kinetic: wp.array(dtype=f64),
    out_negative: wp.array(dtype=wp.int32),
):
    """Damped explicit pseudo-dynamics M phi'' = -grad E - c M phi' of one rod per thread.

    Leapfrog (kick-drift) with fictitious masses M_j (Gershgorin rows of H, so every eigenvalue of
    M^-1 H lies in [-1, 1] and the undamped step is stable for dt < 2). Methods:
      viscous: v <- ((1 - c dt/2) v - dt M^-1 g) / (1 + c dt/2), c = damping[b] (semi-implicit drag);
      kinetic: undamped kicks; when the kinetic energy would drop (a peak was passed) the velocities
               are zeroed and phi is moved back half a drift to the peak estimate.
    Every check_interval steps: energy divergence test and the residual (see rod_residual).
    """
    b = wp.tid()
    start = int(offsets[b])
    n_edges = int(offsets[b + 1]) - start
    k0 = kappa0[b]
    a = alpha[b]
    step = dt[b]
    c = damping[b]
    lam_b = lam[b]
    # semi-implicit drag: v <- ((1 - c dt/2) v - dt M^-1 g) / (1 + c dt/2), factored
    drag_keep = (f64(1.0) - f64(0.5) * c * step) / (f64(1.0) + f64(0.5) * c * step)
    drag_kick = step / (f64(1.0) + f64(0.5) * c * step)

    rod_gradient(phi, start, n_edges, k0, a, grad)
    e0 = rod_energy(phi, start, n_edges, k0, a) + rod_kinetic(vel, mass, start, n_edges)
    # Energy scale: the bending energy of straightening the rest circle plus the gravity scale |alpha|.
    scale = f64(0.5) * k0 * k0 + wp.abs(a)
    e_limit = e0 + divergence_factor * (wp.abs(e0) + scale)

    status = int(STATUS_RUNNING)
    it = int(0)
    res = rod_residual(phi, vel, grad, mass, start, n_edges, a, step, lam_b, cp, dp)
    if res < tol:
        status = STATUS_CONVERGED
    ke_prev = rod_kinetic(vel, mass, start, n_edges)

    while status == STATUS_RUNNING and it < max_iterations:
        if method == METHOD_VISCOUS:
            for j in range(n_edges):
                i = start + j
                v = drag_keep * vel[i] - drag_kick * grad[i] * inv_mass[i]
                vel[i] = v
                phi[i] = phi[i] + step * v
        else:
            # kinetic damping: kinetic energy of the kicked velocities, without committing them
            ke = f64(0.0)
            for j in range(n_edges):
                i = start + j
                v = vel[i] - step * grad[i] * inv_mass[i]
                ke += f64(0.5) * mass[i] * v * v
            if ke < ke_prev:
                # A kinetic-energy peak was passed during the last drift: restart from rest at the
                # peak's estimate, half a drift back (phi_n - dt v_{n-1/2} / 2). Restarting at phi_n
                # instead is unstable at dt near the bound (the leapfrog velocity is half a step off).
                for j in range(n_edges):
                    i = start + j
                    phi[i] = phi[i] - f64(0.5) * step * vel[i]
                    vel[i] = f64(0.0)
                ke_prev = f64(0.0)
            else:
                for j in range(n_edges):
                    i = start + j
                    v = vel[i] - step * grad[i] * inv_mass[i]
                    vel[i] = v
                    phi[i] = phi[i] + step * v
                ke_prev = ke
        rod_gradient(phi, start, n_edges, k0, a, grad)
        it += 1

        if it % check_interval == 0 or it == max_iterations:
            e = rod_energy(phi, start, n_edges, k0, a)
            ke_now = rod_kinetic(vel, mass, start, n_edges)
            total = e + ke_now
            if (not wp.isfinite(total)) or total > e_limit:
                status = STATUS_DIVERGED
            else:
                res = rod_residual(phi, vel, grad, mass, start, n_edges, a, step, lam_b, cp, dp)
                if not wp.isfinite(res):
                    status = STATUS_DIVERGED
                elif res < tol:
                    status = STATUS_CONVERGED

    if status == STATUS_RUNNING:
        status = STATUS_MAX_ITERATIONS
    out_status[b] = wp.int32(status)
    out_iterations[b] = wp.int32(it)
    out_residual[b] = res
    out_energy[b] = rod_energy(phi, start, n_edges, k0, a)
    out_kinetic[b] = rod_kinetic(vel, mass, start, n_edges)
    out_negative[b] = wp.int32(rod_inertia(phi, start, n_edges, a))


@wp.kernel
def newton_relax_kernel(
    offsets: wp.array(dtype=wp.int32),
    kappa0: wp.array(dtype=f64),
    alpha: wp.array(dtype=f64),
    mass: wp.array(dtype=f64),
    phi: wp.array(dtype=f64),
    vel: wp.array(dtype=f64),
    grad: wp.array(dtype=f64),
    cp: wp.array(dtype=f64),
    dp: wp.array(dtype=f64),
    trial: wp.array(dtype=f64),
    method: int,
    tol: f64,
    max_iterations: int,
    momentum: f64,
    pivot_floor_rel: f64,
    max_backtracks: int,
    max_step: f64,
    divergence_factor: f64,
    out_status: wp.array(dtype=wp.int32),
    out_iterations: wp.array(dtype=wp.int32),
    out_residual: wp.array(dtype=f64),
    out_energy: wp.array(dtype=f64),
    out_kinetic: wp.array(dtype=f64),
    out_negative: wp.array(dtype=wp.int32),
    out_trace: wp.array(dtype=f64),
    trace_len: int,
):
    """Tridiagonally preconditioned relaxations of one rod per thread (methods 2 and 3).

    preconditioned: heavy-ball pseudo-dynamics in the metric of P = H + E (modified LDL^T, see
        rod_factor_solve; P is re-factored every step, one Thomas sweep, O(N)):
            v <- momentum v - P^-1 g,   phi <- phi + v.
        P^-1 H has the spectrum of a well-conditioned operator (1 wherever P = H), so the step count
        no longer grows with N; P positive definite keeps the inertia of H in P^-1 H, so a saddle
        stays repelling. Safeguard: a trial whose energy exceeds E(phi) (plus a float64 rounding
        allowance of 8 eps (|E| + scale)) is rejected; the velocity is zeroed (restart) and the pure
        descent step -P^-1 g is halved until the energy does not rise (at most max_backtracks times,
        else STATUS_STALLED). Hence E never increases along the relaxation.
    newton: phi <- phi - H^-1 g with the plain LDL^T (no floor, no energy test); the step is scaled
        down to ||.||_inf <= max_step. Converges quadratically to whichever equilibrium is near,
        stable or NOT.
    Convergence every step: max(||P^-1 g||_inf, ||momentum v||_inf) < tol (P = H for newton), i.e. the
    next step's size. If trace_len > 0 the energy after step k is written to out_trace[b*trace_len+k].
    """
    b = wp.tid()
    start = int(offsets[b])
    n_edges = int(offsets[b + 1]) - start
    k0 = kappa0[b]
    a = alpha[b]
    h = f64(1.0) / f64(n_edges)
    # the lowest eigenvalue of the bending part of H is ~ (pi/2)^2 h: the floor is relative to it
    floor = f64(0.0)
    if method == METHOD_PRECONDITIONED:
        floor = pivot_floor_rel * f64(2.4674011002723395) * h
    mu = f64(0.0)
    if method == METHOD_PRECONDITIONED:
        mu = momentum

    e_cur = rod_energy(phi, start, n_edges, k0, a)
    scale = f64(0.5) * k0 * k0 + wp.abs(a)
    e_limit = e_cur + divergence_factor * (wp.abs(e_cur) + scale)
    # float64 rounding of the energy sum: a few ulps of its magnitude
    e_round = f64(8.0) * f64(2.220446049250313e-16) * (wp.abs(e_cur) + scale)

    status = int(STATUS_RUNNING)
    it = int(0)
    res = f64(0.0)
    rod_gradient(phi, start, n_edges, k0, a, grad)
    while status == STATUS_RUNNING:
        fs = rod_factor_solve(phi, grad, start, n_edges, a, floor, cp, dp)
        dnorm = fs[0]
        if dnorm < f64(0.0):
            status = STATUS_DIVERGED
            res = f64(wp.inf)
            break
        vnorm = f64(0.0)
        for j in range(n_edges):
            vnorm = wp.max(vnorm, wp.abs(mu * vel[start + j]))
        res = wp.max(dnorm, vnorm)
        if res < tol:
            status = STATUS_CONVERGED
            break
        if it >= max_iterations:
            status = STATUS_MAX_ITERATIONS
            break
        if method == METHOD_NEWTON:
            sc = f64(1.0)
            if dnorm > max_step:
                sc = max_step / dnorm
            for j in range(n_edges):
                i = start + j
                phi[i] = phi[i] - sc * dp[i]
            e_cur = rod_energy(phi, start, n_edges, k0, a)
            if (not wp.isfinite(e_cur)) or e_cur > e_limit:
                status = STATUS_DIVERGED
        else:
            for j in range(n_edges):
                i = start + j
                trial[i] = phi[i] + mu * vel[i] - dp[i]
            e_new = rod_energy(trial, start, n_edges, k0, a)
            if e_new <= e_cur + e_round:
                for j in range(n_edges):
                    i = start + j
                    vel[i] = trial[i] - phi[i]
                    phi[i] = trial[i]
                e_cur = e_new
            else:
                # restart from rest and backtrack along the descent direction -P^-1 g
                t = f64(1.0)
                accepted = int(0)
                for k in range(max_backtracks):
                    if accepted == 0:
                        t = t * f64(0.5)
                        for j in range(n_edges):
                            i = start + j
                            trial[i] = phi[i] - t * dp[i]
                        e_new = rod_energy(trial, start, n_edges, k0, a)
                        if e_new <= e_cur + e_round:
                            accepted = 1
                for j in range(n_edges):
                    vel[start + j] = f64(0.0)
                if accepted == 1:
                    for j in range(n_edges):
                        i = start + j
                        phi[i] = trial[i]
                    e_cur = e_new
                else:
                    status = STATUS_STALLED
            if not wp.isfinite(e_cur):
                status = STATUS_DIVERGED
        if trace_len > 0 and it < trace_len:
            out_trace[b * trace_len + it] = e_cur
        it += 1
        rod_gradient(phi, start, n_edges, k0, a, grad)

    out_status[b] = wp.int32(status)
    out_iterations[b] = wp.int32(it)
    out_residual[b] = res
    out_energy[b] = rod_energy(phi, start, n_edges, k0, a)
    out_kinetic[b] = rod_kinetic(vel, mass, start, n_edges)
    out_negative[b] = wp.int32(rod_inertia(phi, start, n_edges, a))


# ---------------------------------------------------------------------------------------------
# Small per-rod kernels (batched) and probes of the @wp.func building blocks
# ---------------------------------------------------------------------------------------------
@wp.kernel
def energy_kernel(
    offsets: wp.array(dtype=wp.int32),
    kappa0: wp.array(dtype=f64),
    alpha: wp.array(dtype=f64),
    phi: wp.array(dtype=f64),
    out: wp.array(dtype=f64),
):
    b = wp.tid()
    start = int(offsets[b])
    out[b] = rod_energy(phi, start, int(offsets[b + 1]) - start, kappa0[b], alpha[b])


@wp.kernel
def gradient_kernel(
    offsets: wp.array(dtype=wp.int32),
    kappa0: wp.array(dtype=f64),
    alpha: wp.array(dtype=f64),
    phi: wp.array(dtype=f64),
    grad: wp.array(dtype=f64),
):
    b = wp.tid()
    start = int(offsets[b])
    rod_gradient(phi, start, int(offsets[b + 1]) - start, kappa0[b], alpha[b], grad)


@wp.kernel
def newton_step_kernel(
    offsets: wp.array(dtype=wp.int32),
    kappa0: wp.array(dtype=f64),
    alpha: wp.array(dtype=f64),
    phi: wp.array(dtype=f64),
    grad: wp.array(dtype=f64),
    cp: wp.array(dtype=f64),
    dp: wp.array(dtype=f64),
    out: wp.array(dtype=f64),
):
    b = wp.tid()
    start = int(offsets[b])
    n_edges = int(offsets[b + 1]) - start
    rod_gradient(phi, start, n_edges, kappa0[b], alpha[b], grad)
    out[b] = rod_newton_step(phi, grad, start, n_edges, alpha[b], cp, dp)


@wp.kernel
def residual_kernel(
    offsets: wp.array(dtype=wp.int32),
    kappa0: wp.array(dtype=f64),
    alpha: wp.array(dtype=f64),
    dt: f64,
    lam: f64,
    phi: wp.array(dtype=f64),
    vel: wp.array(dtype=f64),
    mass: wp.array(dtype=f64),
    grad: wp.array(dtype=f64),
    cp: wp.array(dtype=f64),
    dp: wp.array(dtype=f64),
    out: wp.array(dtype=f64),
):
    b = wp.tid()
    start = int(offsets[b])
    n_edges = int(offsets[b + 1]) - start
    rod_gradient(phi, start, n_edges, kappa0[b], alpha[b], grad)
    out[b] = rod_residual(phi, vel, grad, mass, start, n_edges, alpha[b], dt, lam, cp, dp)


@wp.func
def sturm_count(d: wp.array(dtype=f64), e2: wp.array(dtype=f64), n: int, sigma: f64) -> int:
    """Eigenvalues < sigma of the symmetric tridiagonal (d, e), e2 = e^2 (same recurrence and zero-pivot
    perturbation as drod.model._sturm_count)."""
    count = int(0)
    q = d[0] - sigma
    if q < f64(0.0):
        count += 1
    for j in range(1, n):
        if q == f64(0.0):
            q = f64(1e-300)
        q = d[j] - sigma - e2[j - 1] / q
        if q < f64(0.0):
            count += 1
    return count


@wp.kernel
def min_eigenvalue_kernel(
    d: wp.array(dtype=f64), e2: wp.array(dtype=f64), n: int, lo0: f64, hi0: f64, tol_abs: f64, rtol: f64,
    out: wp.array(dtype=f64),
):
    """Bisection of drod.model.tridiagonal_min_eigenvalue in compiled code (one system)."""
    lo = lo0
    hi = hi0
    done = int(0)
    while done == 0 and hi - lo > tol_abs:
        if lo * hi > f64(0.0) and hi - lo <= rtol * wp.min(wp.abs(lo), wp.abs(hi)):
            done = 1
        else:
            mid = f64(0.5) * (lo + hi)
            if mid <= lo or mid >= hi:
                done = 1
            elif sturm_count(d, e2, n, mid) >= 1:
                hi = mid
            else:
                lo = mid
    out[0] = f64(0.5) * (lo + hi)


@wp.kernel
def thomas_kernel(
    d: wp.array(dtype=f64), e: wp.array(dtype=f64), rhs: wp.array(dtype=f64), n: int,
    cp: wp.array(dtype=f64), x: wp.array(dtype=f64), ok: wp.array(dtype=wp.int32),
):
    """Thomas algorithm of drod.model.thomas_solve (no pivoting), one system; ok = 0 on a zero pivot."""
    good = int(1)
    piv = d[0]
    if piv == f64(0.0):
        good = 0
        piv = f64(1.0)
    c = f64(0.0)
    if n > 1:
        c = e[0] / piv
    cp[0] = c
    x[0] = rhs[0] / piv
    for j in range(1, n):
        piv = d[j] - e[j - 1] * cp[j - 1]
        if piv == f64(0.0):
            good = 0
            piv = f64(1.0)
        c = f64(0.0)
        if j < n - 1:
            c = e[j] / piv
        cp[j] = c
        x[j] = (rhs[j] - e[j - 1] * x[j - 1]) / piv
    for k in range(1, n):
        j = n - 1 - k
        x[j] = x[j] - cp[j] * x[j + 1]
    ok[0] = wp.int32(good)


@wp.kernel
def kinetic_kernel(
    offsets: wp.array(dtype=wp.int32), vel: wp.array(dtype=f64), mass: wp.array(dtype=f64), out: wp.array(dtype=f64)
):
    b = wp.tid()
    start = int(offsets[b])
    out[b] = rod_kinetic(vel, mass, start, int(offsets[b + 1]) - start)


@wp.kernel
def probe_pointwise_kernel(
    a: wp.array(dtype=f64),
    b: wp.array(dtype=f64),
    inv_h: f64,
    kappa0: f64,
    out_clamp: wp.array(dtype=f64),
    out_node: wp.array(dtype=f64),
):
    i = wp.tid()
    out_clamp[i] = clamp_moment(a[i], inv_h, kappa0)
    out_node[i] = node_moment(a[i], b[i], inv_h, kappa0)


@wp.kernel
def probe_edge_kernel(
    n_edges: int, alpha: f64, phi: wp.array(dtype=f64), out_weight: wp.array(dtype=f64), out_diag: wp.array(dtype=f64)
):
    j = wp.tid()
    h = f64(1.0) / f64(n_edges)
    out_weight[j] = edge_weight(j, h)
    out_diag[j] = hessian_diag(j, n_edges, h, f64(n_edges), alpha, phi[j])


@wp.kernel
def probe_moment_kernel(n_edges: int, kappa0: f64, phi: wp.array(dtype=f64), out: wp.array(dtype=f64)):
    i = wp.tid()  # i = 0..N
    out[i] = moment_at(phi, 0, n_edges, i, f64(n_edges), kappa0)


# ---------------------------------------------------------------------------------------------
# Host wrappers
# ---------------------------------------------------------------------------------------------
def _arr(x, dtype=wp.float64):
    return wp.array(np.ascontiguousarray(x), dtype=dtype, device=DEVICE)


def _single(model: RodModel, alpha: float):
    return (
        _arr(np.array([0, model.segments], dtype=np.int32), wp.int32),
        _arr(np.array([model.kappa0])),
        _arr(np.array([float(alpha)])),
    )


def eval_energy(model: RodModel, state: State, alpha: float) -> float:
    """Energy (2) of ``state.phi`` computed by the Warp kernel."""
    init()
    off, k0, al = _single(model, alpha)
    out = wp.zeros(1, dtype=wp.float64, device=DEVICE)
    wp.launch(energy_kernel, dim=1, inputs=[off, k0, al, _arr(state.phi)], outputs=[out], device=DEVICE)
    return float(out.numpy()[0])


def eval_gradient(model: RodModel, state: State, alpha: float) -> np.ndarray:
    """(N,) gradient (3) of ``state.phi`` computed by the Warp kernel (minus the forces)."""
    init()
    off, k0, al = _single(model, alpha)
    grad = wp.zeros(model.segments, dtype=wp.float64, device=DEVICE)
    wp.launch(gradient_kernel, dim=1, inputs=[off, k0, al, _arr(state.phi)], outputs=[grad], device=DEVICE)
    return grad.numpy()


def eval_newton_step(model: RodModel, state: State, alpha: float) -> tuple[float, np.ndarray]:
    """(||H^-1 g||_inf, H^-1 g (N,)) from the in-kernel Thomas solve; norm -1 if H is not positive definite."""
    init()
    off, k0, al = _single(model, alpha)
    N = model.segments
    grad, cp, dp = (wp.zeros(N, dtype=wp.float64, device=DEVICE) for _ in range(3))
    out = wp.zeros(1, dtype=wp.float64, device=DEVICE)
    wp.launch(newton_step_kernel, dim=1, inputs=[off, k0, al, _arr(state.phi), grad, cp, dp], outputs=[out], device=DEVICE)
    return float(out.numpy()[0]), dp.numpy()


def eval_residual(model: RodModel, state: State, alpha: float, *, mass, dt: float, lam: float) -> float:
    """The relaxation's convergence measure (rod_residual) of ``state`` with masses ``mass`` (N,),
    step ``dt`` and lowest-eigenvalue estimate ``lam`` of M^-1 H (used only where H is indefinite)."""
    init()
    off, k0, al = _single(model, alpha)
    N = model.segments
    grad, cp, dp = (wp.zeros(N, dtype=wp.float64, device=DEVICE) for _ in range(3))
    out = wp.zeros(1, dtype=wp.float64, device=DEVICE)
    wp.launch(
        residual_kernel,
        dim=1,
        inputs=[off, k0, al, float(dt), float(lam), _arr(state.phi), _arr(state.velocity), _arr(mass), grad, cp, dp],
        outputs=[out],
        device=DEVICE,
    )
    return float(out.numpy()[0])


def eval_kinetic(model: RodModel, state: State, mass) -> float:
    """Kinetic energy sum M_j v_j^2/2 of ``state.velocity`` with masses ``mass`` (N,)."""
    init()
    off = _arr(np.array([0, model.segments], dtype=np.int32), wp.int32)
    out = wp.zeros(1, dtype=wp.float64, device=DEVICE)
    wp.launch(kinetic_kernel, dim=1, inputs=[off, _arr(state.velocity), _arr(mass)], outputs=[out], device=DEVICE)
    return float(out.numpy()[0])


def probe_pointwise(a, b, *, inv_h: float, kappa0: float) -> tuple[np.ndarray, np.ndarray]:
    """(clamp_moment(a), node_moment(a, b)) elementwise through the Warp functions."""
    init()
    a = np.asarray(a, dtype=np.float64)
    oc = wp.zeros(a.size, dtype=wp.float64, device=DEVICE)
    on = wp.zeros(a.size, dtype=wp.float64, device=DEVICE)
    wp.launch(
        probe_pointwise_kernel,
        dim=a.size,
        inputs=[_arr(a), _arr(b), float(inv_h), float(kappa0)],
        outputs=[oc, on],
        device=DEVICE,
    )
    return oc.numpy(), on.numpy()


def probe_edges(model: RodModel, phi, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """(edge_weight (N,), hessian_diag (N,)) through the Warp functions."""
    init()
    N = model.segments
    ow = wp.zeros(N, dtype=wp.float64, device=DEVICE)
    od = wp.zeros(N, dtype=wp.float64, device=DEVICE)
    wp.launch(probe_edge_kernel, dim=N, inputs=[N, float(alpha), _arr(phi)], outputs=[ow, od], device=DEVICE)
    return ow.numpy(), od.numpy()


def probe_moments(model: RodModel, phi) -> np.ndarray:
    """(N+1,) nodal moments m_i (m_N = 0) through the Warp function moment_at."""
    init()
    N = model.segments
    out = wp.zeros(N + 1, dtype=wp.float64, device=DEVICE)
    wp.launch(probe_moment_kernel, dim=N + 1, inputs=[N, float(model.kappa0), _arr(phi)], outputs=[out], device=DEVICE)
    return out.numpy()



# Scratch arrays of the single-system helpers, per size and per thread (a ramp calls them ~10^3
# times at one N; relax_batch(threads=2) calls them from two threads).
_LOCAL = threading.local()


def _scratch(n: int) -> dict:
    cache = getattr(_LOCAL, "cache", None)
    if cache is None:
        cache = _LOCAL.cache = {}
    ws = cache.get(n)
    if ws is None:
        if len(cache) > 16:
            cache.clear()
        z = lambda k, dt=wp.float64: wp.zeros(k, dtype=dt, device=DEVICE)  # noqa: E731
        ws = cache[n] = {
            "d": z(n), "e": z(max(n - 1, 1)), "rhs": z(n), "cp": z(n), "x": z(n),
            "ok": z(1, wp.int32), "out": z(1),
        }
        ws["np"] = {k: a.numpy() for k, a in list(ws.items())}  # aliasing views, taken once
    return ws


def tridiagonal_solve(diag: np.ndarray, off: np.ndarray, rhs: np.ndarray) -> np.ndarray | None:
    """Compiled Thomas solve of (diag (N,), off (N-1,)) x = rhs (N,); None on a zero pivot or a
    non-finite x. Same algorithm as drod.model's reference (tests compare the two)."""
    init()
    n = int(diag.size)
    ws = _scratch(n)
    v = ws["np"]
    v["d"][:] = diag
    if n > 1:
        v["e"][: n - 1] = off
    v["rhs"][:] = rhs
    wp.launch(thomas_kernel, dim=1, inputs=[ws["d"], ws["e"], ws["rhs"], n, ws["cp"], ws["x"], ws["ok"]], device=DEVICE)
    x = v["x"].copy()
    if v["ok"][0] == 0 or not np.all(np.isfinite(x)):
        return None
    return x


def tridiagonal_min_eigenvalue(diag: np.ndarray, off2: np.ndarray, lo: float, hi: float, tol_abs: float, rtol: float) -> float:
    """Compiled Sturm bisection (drod.model.tridiagonal_min_eigenvalue's loop) on [lo, hi]; off2 = off^2.
    """
    init()
    n = int(diag.size)
    ws = _scratch(n)
    v = ws["np"]
    v["d"][:] = diag
    if n > 1:
        v["e"][: n - 1] = off2
    wp.launch(
        min_eigenvalue_kernel, dim=1,
        inputs=[ws["d"], ws["e"], n, float(lo), float(hi), float(tol_abs), float(rtol), ws["out"]], device=DEVICE,
    )
    return float(v["out"][0])
