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

import numpy as np
import warp as wp

from drod.model import RodModel, State
from drod.warp_runtime import DEVICE, init

f64 = wp.float64

# Only forward kernels are needed (no autodiff): skipping the adjoint code halves the compile time.
wp.set_module_options({"enable_backward": False})

# Method codes shared with drod/relax.py.
METHOD_VISCOUS = 0
METHOD_KINETIC = 1

# Status codes written by relax_kernel.
STATUS_RUNNING = 0
STATUS_CONVERGED = 1
STATUS_MAX_ITERATIONS = 2
STATUS_DIVERGED = 3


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
