"""The Warp functions and kernels (CPU, float64) of the edge-angle discrete elastic rod.

This module holds every ``@wp.func`` and ``@wp.kernel`` and the method / status codes they branch
on, nothing else: the host side (initialisation, workspaces, recorded launches, the typed calls
:func:`drod.der.launch.relax_rods`, ``follow_rods``, ``thomas_solve``, ``min_eigenvalue``,
``inertia``) is drod/der/launch.py, and the probes that evaluate single building blocks for the
tests live with the tests (tests/kernel_probes.py). The rest of the package never sees a kernel
signature or imports warp.

Layout: a batch of B independent rods is stored ragged. Rod b owns entries
``offsets[b] .. offsets[b+1]-1`` of every per-edge array (phi, velocity, gradient, mass, scratch);
per-rod scalars (kappa0, alpha, dt, damping, ...) are arrays of length B. One thread relaxes one rod
for many steps inside a single launch (the loop runs in the kernel).

Each algorithm is written once here and once in numpy (the references the tests hold these
against): the tridiagonal LDL^T solve, Sturm count / inertia and bisection for the lowest
eigenvalue are the ``tri_*`` functions (references: drod/der/tridiag.py); the rod's energy,
gradient and Hessian are the ``rod_*`` functions (references: drod/der/model.py). The load (gravity)
enters only through the ``load_*`` functions (reference: drod.der.model.Gravity). ``follow_kernel``
(the branch from the rest shape followed in one launch) is held against the ramp engine
(tests/test_follow.py, tools/check_follow.py), its branch derivatives against
drod.der.model.tangent / second_tangent.

Equation numbers refer to the docstring of drod/der/model.py.
"""

from __future__ import annotations

import warp as wp

__all__ = ["METHOD_NAMES", "TRIDIAGONAL_METHODS", "STATUS_NAMES", "FOLLOW_NAMES", "DEVICE", "RelaxSettings", "PathSettings", "RodArrays", "RelaxOut", "FollowOut",
           "relax_kernel", "newton_relax_kernel", "follow_kernel", "tri_solve_kernel", "tri_eig_kernel"]

DEVICE = "cpu"
f64 = wp.float64

# Only forward kernels are needed (no autodiff): skipping the adjoint code halves the compile time.
wp.set_module_options({"enable_backward": False})

# Method codes (the kernels branch on them) and their names, the only form the package sees.
METHOD_VISCOUS = 0
METHOD_KINETIC = 1
METHOD_PRECONDITIONED = 2
METHOD_NEWTON = 3
METHOD_NAMES = {"viscous": METHOD_VISCOUS, "kinetic": METHOD_KINETIC,
                "preconditioned": METHOD_PRECONDITIONED, "newton": METHOD_NEWTON}
# Methods run by newton_relax_kernel (one tridiagonal factorisation per step).
TRIDIAGONAL_METHODS = ("preconditioned", "newton")

# Status codes written by the relaxation kernels, and their names.
STATUS_RUNNING = 0
STATUS_CONVERGED = 1
STATUS_MAX_ITERATIONS = 2
STATUS_DIVERGED = 3
# preconditioned only: no energy-decreasing step found along a descent direction (rounding floor)
STATUS_STALLED = 4
STATUS_NAMES = {STATUS_CONVERGED: "converged", STATUS_MAX_ITERATIONS: "max_iterations",
                STATUS_DIVERGED: "diverged", STATUS_STALLED: "stalled"}

# LDL^T modes of tri_ldl_solve.
LDL_PLAIN = 0  # fails (norm -1) on an exactly zero pivot
LDL_POSITIVE = 1  # fails on any pivot <= 0 (the matrix is not positive definite)
LDL_MODIFIED = 2  # pivots below the floor are raised to max(|pivot|, floor): P = H + E > 0

# the zero-pivot replacement of drod.der.tridiag (LAPACK dstebz)
TINY = 1e-300
EPS = 2.220446049250313e-16


# ---------------------------------------------------------------------------------------------
# Kernel settings: the scalars of a launch travel as structs (filled by drod.der.launch from
# drod.der.relax.RelaxParams / FollowParams, which validate and document them)
# ---------------------------------------------------------------------------------------------
@wp.struct
class RelaxSettings:
    """The relaxation's scalars: method code (METHOD_NAMES), tol [rad], max_iterations,
    check_interval (explicit methods), divergence_factor, and for the tridiagonal methods momentum,
    pivot_floor_rel, max_backtracks, max_step [rad] (RelaxParams.newton_max_step)."""

    method: int
    tol: f64
    max_iterations: int
    check_interval: int
    divergence_factor: f64
    momentum: f64
    pivot_floor_rel: f64
    max_backtracks: int
    max_step: f64


@wp.struct
class PathSettings:
    """follow_kernel's path: continuity_tol [1/L], first_step (x the load scale at rest), min_step
    (x the target load), max_steps, growth, max_newton, contraction (FollowParams)."""

    continuity_tol: f64
    first_step: f64
    min_step: f64
    max_steps: int
    growth: f64
    max_newton: int
    contraction: f64


@wp.struct
class RodArrays:
    """A batch of B rods stored ragged (see the module docstring): the per-rod arrays (B,)
    ``kappa0`` [1/L], ``alpha``, the explicit methods' ``dt``, ``damping``, ``lam`` (lowest
    eigenvalue of M^-1 H) and the ``observe`` flag; the per-edge arrays (sum of the rods' N)
    ``mass`` (fictitious, M) and ``inv_mass``, ``phi`` [rad], ``vel``, ``grad``, the tridiagonal
    solves' scratch ``hd``, ``he``, ``cp``, ``dp``, ``trial`` and follow_kernel's path scratch
    ``acc``, ``t_acc``, ``t2_acc``, ``t_new``, ``t2_new``. Filled once per batch layout by
    drod.der.launch, so no launch lists these arrays by hand."""

    offsets: wp.array(dtype=wp.int32)
    kappa0: wp.array(dtype=f64)
    alpha: wp.array(dtype=f64)
    dt: wp.array(dtype=f64)
    damping: wp.array(dtype=f64)
    lam: wp.array(dtype=f64)
    observe: wp.array(dtype=wp.int32)
    mass: wp.array(dtype=f64)
    inv_mass: wp.array(dtype=f64)
    phi: wp.array(dtype=f64)
    vel: wp.array(dtype=f64)
    grad: wp.array(dtype=f64)
    hd: wp.array(dtype=f64)
    he: wp.array(dtype=f64)
    cp: wp.array(dtype=f64)
    dp: wp.array(dtype=f64)
    trial: wp.array(dtype=f64)
    acc: wp.array(dtype=f64)
    t_acc: wp.array(dtype=f64)
    t2_acc: wp.array(dtype=f64)
    t_new: wp.array(dtype=f64)
    t2_new: wp.array(dtype=f64)


@wp.struct
class RelaxOut:
    """What a relaxation kernel writes per rod (B,): ``status`` (STATUS_NAMES), ``iterations``,
    ``residual`` [rad], ``energy``, ``kinetic``, ``inertia`` (eigenvalues of H <= 0), ``min_eig``
    (lowest eigenvalue of H), per edge ``tangent`` (dphi/dalpha), and ``trace`` (B x trace_len
    energies of the first steps, tridiagonal methods)."""

    status: wp.array(dtype=wp.int32)
    iterations: wp.array(dtype=wp.int32)
    residual: wp.array(dtype=f64)
    energy: wp.array(dtype=f64)
    kinetic: wp.array(dtype=f64)
    inertia: wp.array(dtype=wp.int32)
    min_eig: wp.array(dtype=f64)
    tangent: wp.array(dtype=f64)
    trace: wp.array(dtype=f64)


@wp.struct
class FollowOut:
    """What follow_kernel writes per rod (B,) about its path: ``status`` (FOLLOW_NAMES), the last
    accepted load ``alpha``, the accepted ``steps`` and ``rejected`` load steps, and the path's
    ``newton`` steps."""

    status: wp.array(dtype=wp.int32)
    alpha: wp.array(dtype=f64)
    steps: wp.array(dtype=wp.int32)
    rejected: wp.array(dtype=wp.int32)
    newton: wp.array(dtype=wp.int32)


# ---------------------------------------------------------------------------------------------
# The load: gravity (reference drod.der.model.Gravity), per edge j of a rod of N = 1/h edges
# ---------------------------------------------------------------------------------------------
@wp.func
def load_weight(j: int, h: f64) -> f64:
    """W_j = 1 - (j + 1/2) h, the weight hanging below edge j (2c)."""
    return f64(1.0) - (f64(j) + f64(0.5)) * h


@wp.func
def load_energy(j: int, h: f64, alpha: f64, phi_j: f64) -> f64:
    return alpha * h * load_weight(j, h) * wp.sin(phi_j)


@wp.func
def load_gradient(j: int, h: f64, alpha: f64, phi_j: f64) -> f64:
    return alpha * h * load_weight(j, h) * wp.cos(phi_j)


@wp.func
def load_hessian(j: int, h: f64, alpha: f64, phi_j: f64) -> f64:
    return -alpha * h * load_weight(j, h) * wp.sin(phi_j)


@wp.func
def load_gradient_alpha(j: int, h: f64, phi_j: f64) -> f64:
    """d(load_gradient)/d(alpha): the load direction of the branch tangent."""
    return h * load_weight(j, h) * wp.cos(phi_j)


@wp.func
def load_branch_terms(j: int, h: f64, alpha: f64, phi_j: f64) -> wp.vec3d:
    """(load_gradient_alpha, d(load_hessian)/d(phi_j), d(load_hessian)/d(alpha)) from one sine and
    one cosine: the twins of Gravity.gradient_alpha, third_diag and hessian_alpha."""
    hw = h * load_weight(j, h)
    c = wp.cos(phi_j)
    return wp.vec3d(hw * c, -alpha * hw * c, -hw * wp.sin(phi_j))


# ---------------------------------------------------------------------------------------------
# Bending (2a), (2b)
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
def moment_at(phi: wp.array(dtype=f64), start: int, n_edges: int, i: int, inv_h: f64, kappa0: f64) -> f64:
    """Nodal moment m_i of the rod starting at ``start``; m_N = 0 at the free end."""
    m = f64(0.0)
    if i == 0:
        m = clamp_moment(phi[start], inv_h, kappa0)
    elif i < n_edges:
        m = node_moment(phi[start + i - 1], phi[start + i], inv_h, kappa0)
    return m


@wp.func
def bend_diag(j: int, n_edges: int, inv_h: f64) -> f64:
    """Bending part of the Hessian diagonal: c_j / h with c = 3, 2, ..., 2, 1 (3)."""
    c = f64(2.0)
    if j == 0:
        c = f64(3.0)
    elif j == n_edges - 1:
        c = f64(1.0)
    return c * inv_h


# ---------------------------------------------------------------------------------------------
# Symmetric tridiagonal algebra (references: drod/der/tridiag.py). Matrix rows start..start+n-1:
# diagonal d[start + j], off-diagonal e[start + j] (j < n - 1).
# ---------------------------------------------------------------------------------------------
@wp.func
def tri_ldl_solve(
    d: wp.array(dtype=f64), e: wp.array(dtype=f64), b: wp.array(dtype=f64), start: int, n: int,
    mode: int, floor: f64, cp: wp.array(dtype=f64), x: wp.array(dtype=f64),
) -> wp.vec2d:
    """x = T^-1 b by one LDL^T (Thomas) sweep; returns (||x||_inf, number of modified pivots), with
    ||x||_inf = -1 when the sweep fails (see the LDL_* modes) or x is not finite."""
    ok = int(1)
    nmod = int(0)
    prev_c = f64(0.0)
    prev_x = f64(0.0)
    for j in range(n):
        piv = d[start + j]
        if j > 0:
            piv = piv - e[start + j - 1] * prev_c
        if mode == LDL_MODIFIED:
            if piv < floor:
                piv = wp.max(wp.abs(piv), floor)
                nmod += 1
        elif mode == LDL_POSITIVE:
            if not piv > f64(0.0):
                ok = 0
                piv = f64(1.0)
        elif piv == f64(0.0):
            ok = 0
            piv = f64(1.0)
        c = f64(0.0)
        if j < n - 1:
            c = e[start + j] / piv
        rhs = b[start + j]
        if j > 0:
            rhs = rhs - e[start + j - 1] * prev_x
        prev_x = rhs / piv
        prev_c = c
        cp[start + j] = c
        x[start + j] = prev_x
    r = wp.abs(x[start + n - 1])
    for k in range(1, n):
        j = n - 1 - k
        v = x[start + j] - cp[start + j] * x[start + j + 1]
        x[start + j] = v
        r = wp.max(r, wp.abs(v))
    if not wp.isfinite(r):
        ok = 0
    if ok == 0:
        r = f64(-1.0)
    return wp.vec2d(r, f64(nmod))


@wp.func
def tri_count_below(d: wp.array(dtype=f64), e: wp.array(dtype=f64), start: int, n: int, sigma: f64, strict: int) -> int:
    """Number of LDL^T pivots of T - sigma I that are < 0 (strict = 1: eigenvalues < sigma) or
    <= 0 (strict = 0: eigenvalues <= sigma; at sigma = 0 the inertia)."""
    count = int(0)
    q = f64(1.0)
    for j in range(n):
        if j == 0:
            q = d[start] - sigma
        else:
            ej = e[start + j - 1]
            q = d[start + j] - sigma - ej * ej / q
        if q < f64(0.0):
            count += 1
        elif strict == 0 and q == f64(0.0):
            count += 1
        if q == f64(0.0):
            # the sign of the side the zero pivot was counted on (drod.der.tridiag)
            q = f64(TINY)
            if strict == 0:
                q = -q
    return count


@wp.func
def tri_min_eigenvalue(d: wp.array(dtype=f64), e: wp.array(dtype=f64), start: int, n: int, rtol: f64) -> f64:
    """Smallest eigenvalue by Sturm bisection inside the Gershgorin interval, to 4 ulps of the
    interval's magnitude or until the bracket is within rtol of the eigenvalue."""
    lo = d[start]
    hi = d[start]
    emax = f64(0.0)
    for j in range(n):
        lo = wp.min(lo, d[start + j])
        hi = wp.max(hi, d[start + j])
        if j < n - 1:
            emax = wp.max(emax, wp.abs(e[start + j]))
    lo = lo - f64(2.0) * emax
    hi = hi + f64(2.0) * emax
    scale = wp.max(wp.max(wp.abs(lo), wp.abs(hi)), f64(1e-300))
    tol_abs = f64(4.0) * f64(EPS) * scale
    done = int(0)
    while done == 0 and hi - lo > tol_abs:
        if lo * hi > f64(0.0) and hi - lo <= rtol * wp.min(wp.abs(lo), wp.abs(hi)):
            done = 1
        else:
            mid = f64(0.5) * (lo + hi)
            if mid <= lo or mid >= hi:
                done = 1
            elif tri_count_below(d, e, start, n, mid, 1) >= 1:
                hi = mid
            else:
                lo = mid
    return f64(0.5) * (lo + hi)


# ---------------------------------------------------------------------------------------------
# The rod (ragged storage; references drod/der/model.py)
# ---------------------------------------------------------------------------------------------
@wp.func
def rod_gradient(
    phi: wp.array(dtype=f64), start: int, n_edges: int, kappa0: f64, alpha: f64, grad: wp.array(dtype=f64)
):
    """grad_j = m_j - m_{j+1} + load gradient (3), written to grad[start + j]."""
    h = f64(1.0) / f64(n_edges)
    inv_h = f64(n_edges)
    phi_left = phi[start]
    m_left = clamp_moment(phi_left, inv_h, kappa0)
    # the hot loop of the relaxation: interior edges branch-free, the free end (m_N = 0) after it
    for j in range(n_edges - 1):
        phi_right = phi[start + j + 1]
        m_right = node_moment(phi_left, phi_right, inv_h, kappa0)
        grad[start + j] = m_left - m_right + load_gradient(j, h, alpha, phi_left)
        m_left = m_right
        phi_left = phi_right
    grad[start + n_edges - 1] = m_left + load_gradient(n_edges - 1, h, alpha, phi_left)


@wp.func
def rod_energy(phi: wp.array(dtype=f64), start: int, n_edges: int, kappa0: f64, alpha: f64) -> f64:
    """Discrete energy (2) of one rod."""
    h = f64(1.0) / f64(n_edges)
    inv_h = f64(n_edges)
    m0 = clamp_moment(phi[start], inv_h, kappa0)
    en = f64(0.25) * h * m0 * m0
    for j in range(n_edges):
        if j > 0:
            m = node_moment(phi[start + j - 1], phi[start + j], inv_h, kappa0)
            en += f64(0.5) * h * m * m
        en += load_energy(j, h, alpha, phi[start + j])
    return en


@wp.func
def rod_hessian(
    phi: wp.array(dtype=f64), start: int, n_edges: int, alpha: f64, d: wp.array(dtype=f64), e: wp.array(dtype=f64)
):
    """The tridiagonal Hessian of (2) into d[start + j] (diagonal) and e[start + j] (off-diagonal
    -1/h, j < N - 1)."""
    h = f64(1.0) / f64(n_edges)
    inv_h = f64(n_edges)
    for j in range(n_edges):
        d[start + j] = bend_diag(j, n_edges, inv_h) + load_hessian(j, h, alpha, phi[start + j])
        e[start + j] = -inv_h
    e[start + n_edges - 1] = f64(0.0)


@wp.func
def rod_kinetic(vel: wp.array(dtype=f64), mass: wp.array(dtype=f64), start: int, n_edges: int) -> f64:
    """Kinetic energy sum_j M_j v_j^2 / 2 of the fictitious dynamics."""
    k = f64(0.0)
    for j in range(n_edges):
        v = vel[start + j]
        k += f64(0.5) * mass[start + j] * v * v
    return k


@wp.func
def rod_residual(
    phi: wp.array(dtype=f64), vel: wp.array(dtype=f64), grad: wp.array(dtype=f64), mass: wp.array(dtype=f64),
    start: int, n_edges: int, alpha: f64, dt: f64, lam: f64,
    hd: wp.array(dtype=f64), he: wp.array(dtype=f64), cp: wp.array(dtype=f64), dp: wp.array(dtype=f64),
) -> f64:
    """Convergence measure [rad] of the explicit methods: max(||H^-1 g||_inf, ||dt v||_inf).

    The first term is the Newton step, an estimate of the distance to the equilibrium in edge angles
    that means the same at every N; the second is the next pseudo-time step's motion, so that a state
    passing through the equilibrium at speed is not declared converged. Where H is not positive
    definite the Newton step is replaced by ||M^-1 g||_inf / lam, the distance bound given by the
    lowest eigenvalue estimate lam of M^-1 H (a Jacobi-scaled steepest-descent estimate).
    """
    rod_hessian(phi, start, n_edges, alpha, hd, he)
    r = tri_ldl_solve(hd, he, grad, start, n_edges, LDL_POSITIVE, f64(0.0), cp, dp)[0]
    if r < f64(0.0):
        r = f64(0.0)
        for j in range(n_edges):
            r = wp.max(r, wp.abs(grad[start + j] / mass[start + j]))
        r = r / lam
    for j in range(n_edges):
        r = wp.max(r, wp.abs(dt * vel[start + j]))
    return r


@wp.func
def drag_factors(c: f64, step: f64) -> wp.vec2d:
    """(keep, kick) of the semi-implicit drag, v <- keep v - kick M^-1 g with keep = (1 - c dt/2) /
    (1 + c dt/2), kick = dt / (1 + c dt/2): the compiled twin of drod.der.dynamics.drag_factors."""
    den = f64(1.0) + f64(0.5) * c * step
    return wp.vec2d((f64(1.0) - f64(0.5) * c * step) / den, step / den)


@wp.func
def leapfrog_step(phi: wp.array(dtype=f64), vel: wp.array(dtype=f64), grad: wp.array(dtype=f64),
                  inv_mass: wp.array(dtype=f64), start: int, n_edges: int, keep: f64, kick: f64, step: f64):
    """One kick-drift step of the damped pseudo-dynamics, in place: v <- keep v - kick M^-1 g
    (``grad`` holds g = grad E(phi)), phi <- phi + dt v. The compiled twin of
    drod.der.dynamics.leapfrog_step (tests/test_dynamics.py holds them equal)."""
    for j in range(n_edges):
        i = start + j
        v = keep * vel[i] - kick * grad[i] * inv_mass[i]
        vel[i] = v
        phi[i] = phi[i] + step * v


@wp.func
def rod_finish(
    b: int, phi: wp.array(dtype=f64), vel: wp.array(dtype=f64), mass: wp.array(dtype=f64), start: int,
    n_edges: int, kappa0: f64, alpha: f64, observe: int,
    hd: wp.array(dtype=f64), he: wp.array(dtype=f64), cp: wp.array(dtype=f64), rhs: wp.array(dtype=f64),
    out: RelaxOut,
):
    """The end state's energy, kinetic energy and Hessian inertia (pivots <= 0; 0 iff stable); with
    ``observe`` >= 1 also the branch tangent dphi/dalpha = -H^-1 dg/dalpha (NaN where H is singular,
    one Thomas sweep), with ``observe`` = 2 also the lowest eigenvalue of H/h (per unit length,
    converging to the continuum's; a Sturm bisection, about as costly as a relaxation's steps)."""
    out.energy[b] = rod_energy(phi, start, n_edges, kappa0, alpha)
    out.kinetic[b] = rod_kinetic(vel, mass, start, n_edges)
    rod_hessian(phi, start, n_edges, alpha, hd, he)
    out.inertia[b] = wp.int32(tri_count_below(hd, he, start, n_edges, f64(0.0), 0))
    if observe != 0:
        h = f64(1.0) / f64(n_edges)
        if observe == 2:
            out.min_eig[b] = tri_min_eigenvalue(hd, he, start, n_edges, f64(0.0)) / h
        for j in range(n_edges):
            rhs[start + j] = -load_gradient_alpha(j, h, phi[start + j])
        r = tri_ldl_solve(hd, he, rhs, start, n_edges, LDL_PLAIN, f64(0.0), cp, out.tangent)[0]
        if r < f64(0.0):
            for j in range(n_edges):
                out.tangent[start + j] = f64(wp.nan)


# ---------------------------------------------------------------------------------------------
# The relaxation kernels
# ---------------------------------------------------------------------------------------------
@wp.kernel
def relax_kernel(rods: RodArrays, settings: RelaxSettings, out: RelaxOut):
    """Damped explicit pseudo-dynamics M phi'' = -grad E - c M phi' of one rod per thread.

    Leapfrog (kick-drift) with fictitious masses M_j (Gershgorin rows of H, so every eigenvalue of
    M^-1 H lies in [-1, 1] and the undamped step is stable for dt < 2). Methods:
      viscous: v <- ((1 - c dt/2) v - dt M^-1 g) / (1 + c dt/2), c = damping[b] (semi-implicit drag);
      kinetic: undamped kicks; when the kinetic energy would drop (a peak was passed) the velocities
               are zeroed and phi is moved back half a drift to the peak estimate.
    Every check_interval steps: energy divergence test and the residual (see rod_residual).
    """
    b = wp.tid()
    offsets, kappa0, alpha, dt, damping, lam = rods.offsets, rods.kappa0, rods.alpha, rods.dt, rods.damping, rods.lam
    mass, inv_mass, phi, vel, grad = rods.mass, rods.inv_mass, rods.phi, rods.vel, rods.grad
    hd, he, cp, dp = rods.hd, rods.he, rods.cp, rods.dp
    method = settings.method
    tol = settings.tol
    max_iterations = settings.max_iterations
    check_interval = settings.check_interval
    divergence_factor = settings.divergence_factor
    start = int(offsets[b])
    n_edges = int(offsets[b + 1]) - start
    k0 = kappa0[b]
    a = alpha[b]
    step = dt[b]
    c = damping[b]
    lam_b = lam[b]
    # semi-implicit drag: v <- ((1 - c dt/2) v - dt M^-1 g) / (1 + c dt/2), factored
    drag = drag_factors(c, step)
    drag_keep = drag[0]
    drag_kick = drag[1]

    rod_gradient(phi, start, n_edges, k0, a, grad)
    e0 = rod_energy(phi, start, n_edges, k0, a) + rod_kinetic(vel, mass, start, n_edges)
    # Energy scale: the bending energy of straightening the rest circle plus the gravity scale |alpha|.
    scale = f64(0.5) * k0 * k0 + wp.abs(a)
    e_limit = e0 + divergence_factor * (wp.abs(e0) + scale)

    status = int(STATUS_RUNNING)
    it = int(0)
    res = rod_residual(phi, vel, grad, mass, start, n_edges, a, step, lam_b, hd, he, cp, dp)
    if res < tol:
        status = STATUS_CONVERGED
    ke_prev = rod_kinetic(vel, mass, start, n_edges)

    while status == STATUS_RUNNING and it < max_iterations:
        if method == METHOD_VISCOUS:
            leapfrog_step(phi, vel, grad, inv_mass, start, n_edges, drag_keep, drag_kick, step)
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
            en = rod_energy(phi, start, n_edges, k0, a)
            ke_now = rod_kinetic(vel, mass, start, n_edges)
            total = en + ke_now
            if (not wp.isfinite(total)) or total > e_limit:
                status = STATUS_DIVERGED
            else:
                res = rod_residual(phi, vel, grad, mass, start, n_edges, a, step, lam_b, hd, he, cp, dp)
                if not wp.isfinite(res):
                    status = STATUS_DIVERGED
                elif res < tol:
                    status = STATUS_CONVERGED

    if status == STATUS_RUNNING:
        status = STATUS_MAX_ITERATIONS
    out.status[b] = wp.int32(status)
    out.iterations[b] = wp.int32(it)
    out.residual[b] = res
    rod_finish(b, phi, vel, mass, start, n_edges, k0, a, int(rods.observe[b]), hd, he, cp, dp, out)


@wp.func
def tri_relax(
    b: int, phi: wp.array(dtype=f64), vel: wp.array(dtype=f64), grad: wp.array(dtype=f64),
    hd: wp.array(dtype=f64), he: wp.array(dtype=f64), cp: wp.array(dtype=f64), dp: wp.array(dtype=f64),
    trial: wp.array(dtype=f64), start: int, n_edges: int, k0: f64, a: f64,
    settings: RelaxSettings, out_trace: wp.array(dtype=f64), trace_len: int,
) -> wp.vec3d:
    """Tridiagonally preconditioned relaxation of one rod (methods 2 and 3) from phi (velocity vel);
    returns (status, steps, residual).

    preconditioned: heavy-ball pseudo-dynamics in the metric of P = H + E (modified LDL^T, see
        tri_ldl_solve; P is re-factored every step, one Thomas sweep, O(N)):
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
    method = settings.method
    tol = settings.tol
    max_iterations = settings.max_iterations
    momentum = settings.momentum
    pivot_floor_rel = settings.pivot_floor_rel
    max_backtracks = settings.max_backtracks
    max_step = settings.max_step
    divergence_factor = settings.divergence_factor
    h = f64(1.0) / f64(n_edges)
    # the lowest eigenvalue of the bending part of H is ~ (pi/2)^2 h: the floor is relative to it
    floor = f64(0.0)
    mode = LDL_PLAIN
    mu = f64(0.0)
    if method == METHOD_PRECONDITIONED:
        floor = pivot_floor_rel * f64(2.4674011002723395) * h
        mode = LDL_MODIFIED
        mu = momentum

    e_cur = rod_energy(phi, start, n_edges, k0, a)
    scale = f64(0.5) * k0 * k0 + wp.abs(a)
    e_limit = e_cur + divergence_factor * (wp.abs(e_cur) + scale)
    # float64 rounding of the energy sum: a few ulps of its magnitude
    e_round = f64(8.0) * f64(EPS) * (wp.abs(e_cur) + scale)

    status = int(STATUS_RUNNING)
    it = int(0)
    res = f64(0.0)
    rod_gradient(phi, start, n_edges, k0, a, grad)
    while status == STATUS_RUNNING:
        rod_hessian(phi, start, n_edges, a, hd, he)
        dnorm = tri_ldl_solve(hd, he, grad, start, n_edges, mode, floor, cp, dp)[0]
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
    return wp.vec3d(f64(status), f64(it), res)


@wp.kernel
def newton_relax_kernel(rods: RodArrays, settings: RelaxSettings, out: RelaxOut, trace_len: int):
    """The tridiagonally preconditioned relaxation (tri_relax) of one rod per thread, then the end
    state's observables (rod_finish)."""
    b = wp.tid()
    phi, vel, grad, hd, he, cp, dp, trial = rods.phi, rods.vel, rods.grad, rods.hd, rods.he, rods.cp, rods.dp, rods.trial
    start = int(rods.offsets[b])
    n_edges = int(rods.offsets[b + 1]) - start
    k0 = rods.kappa0[b]
    a = rods.alpha[b]
    r = tri_relax(b, phi, vel, grad, hd, he, cp, dp, trial, start, n_edges, k0, a, settings, out.trace, trace_len)
    out.status[b] = wp.int32(int(r[0]))
    out.iterations[b] = wp.int32(int(r[1]))
    out.residual[b] = r[2]
    rod_finish(b, phi, vel, rods.mass, start, n_edges, k0, a, int(rods.observe[b]), hd, he, cp, trial, out)


# ---------------------------------------------------------------------------------------------
# The branch from the rest shape, followed in one launch
# ---------------------------------------------------------------------------------------------
FOLLOW_RUNNING = 0
FOLLOW_REACHED = 1  # the target load was reached along one smooth stable branch
FOLLOW_UNDERFLOW = 2  # the load step fell below its floor: a fold (or a hard stretch) ahead
FOLLOW_BUDGET = 3  # max_steps trial steps used up
FOLLOW_FAILED = 4  # the start state has a singular or indefinite Hessian
FOLLOW_NAMES = {FOLLOW_REACHED: "reached", FOLLOW_UNDERFLOW: "step_underflow", FOLLOW_BUDGET: "budget",
                FOLLOW_FAILED: "failed"}


@wp.func
def rod_branch_derivatives(
    phi: wp.array(dtype=f64), start: int, n_edges: int, alpha: f64, hessian_ready: int, hd: wp.array(dtype=f64),
    he: wp.array(dtype=f64), cp: wp.array(dtype=f64), rhs: wp.array(dtype=f64), t1: wp.array(dtype=f64),
    t2: wp.array(dtype=f64), s3: wp.array(dtype=f64),
) -> int:
    """At the equilibrium phi: the branch tangent t1 = dphi/dalpha = -H^-1 dg/dalpha and its
    derivative t2 = d^2phi/dalpha^2 = -H^-1 (E3 t1^2 + 2 G t1) (E3, G the second and third terms of
    load_branch_terms; reference drod.der.model.second_tangent). H is evaluated unless
    ``hessian_ready`` (hd, he hold H(phi)); s3 is scratch. Returns 1, or 0 if H is not positive
    definite (t1, t2 then undefined)."""
    h = f64(1.0) / f64(n_edges)
    if hessian_ready == 0:
        rod_hessian(phi, start, n_edges, alpha, hd, he)
    for j in range(n_edges):
        terms = load_branch_terms(j, h, alpha, phi[start + j])
        rhs[start + j] = -terms[0]
        t2[start + j] = terms[1]  # parked until t1 is known
        s3[start + j] = terms[2]
    ok = int(1)
    if tri_ldl_solve(hd, he, rhs, start, n_edges, LDL_POSITIVE, f64(0.0), cp, t1)[0] < f64(0.0):
        ok = 0
    if ok == 1:
        for j in range(n_edges):
            i = start + j
            tj = t1[i]
            rhs[i] = -(t2[i] * tj * tj + f64(2.0) * s3[i] * tj)
        if tri_ldl_solve(hd, he, rhs, start, n_edges, LDL_POSITIVE, f64(0.0), cp, t2)[0] < f64(0.0):
            ok = 0
    return ok


@wp.func
def curvature_norm(v: wp.array(dtype=f64), start: int, n_edges: int) -> f64:
    """max over nodes of the discrete curvature of the angle field v (1/L; drod.der.model.curvature)."""
    inv_h = f64(n_edges)
    r = f64(2.0) * wp.abs(v[start]) * inv_h
    for j in range(1, n_edges):
        r = wp.max(r, wp.abs(v[start + j] - v[start + j - 1]) * inv_h)
    return r


@wp.kernel
def follow_kernel(rods: RodArrays, settings: RelaxSettings, path: PathSettings, out: RelaxOut, fout: FollowOut):
    """The stable branch from the rest shape (phi holds it: the equilibrium at alpha = 0) followed to
    the load alpha[b], one rod per thread, then relaxed there by tri_relax (method 2 or 3).

    Each step from the accepted equilibrium (phi_k, alpha_k) to alpha_k + d:
      predict: phi_k + d t_k + d^2/2 t2_k (t = dphi/dalpha, t2 = d^2phi/dalpha^2, rod_branch_derivatives);
      correct: Newton, phi <- phi - H^-1 g, every Hessian positive definite (LDL_POSITIVE), each step
               at most max_step rad and at most ``contraction`` times the one before, at most
               max_newton steps, until the Newton step, or its a-posteriori estimate r_k^2 / r_{k-1},
               is below max(5e-4 continuity_tol h, 1e-12) rad (curvature noise 1e-3 continuity_tol);
      check:   the corrected trapezoid rule (Euler-Maclaurin) on the derivatives at both ends,
               phi_{k+1} - phi_k = d/2 (t_k + t_{k+1}) + d^2/12 (t2_k - t2_{k+1}) + O(d^5), must hold
               to continuity_tol in curvature (1/L; the ramps' continuity measure): both ends lie on
               one smooth branch. A snap to another branch, a saddle, or a corrector that does not
               contract rejects the step.
    The first step is first_step times the branch's load scale at rest, |t| / |t2| in curvature
    (54 for n = 2, 115 for n = 3, 300 for n = 5), at most the target.
    Step control: d <- d min(growth, 0.65 (continuity_tol/err)^(1/5)) after an accepted step; a
    rejected one is retried at d max(1/4, min(1/2, that factor)). Ends FOLLOW_REACHED, or
    FOLLOW_UNDERFLOW when d < min_step alpha (a fold ahead), or FOLLOW_BUDGET after max_steps trials.
    Only a reached target is relaxed, from the path's end state to tol (the result's status, steps
    and residual are then the relaxation's own, ``out_iterations`` counting the path's Newton steps
    too), and observed (rod_finish).
    """
    b = wp.tid()
    offsets, kappa0, alpha, mass, phi, vel, grad = rods.offsets, rods.kappa0, rods.alpha, rods.mass, rods.phi, rods.vel, rods.grad
    hd, he, cp, dp, trial = rods.hd, rods.he, rods.cp, rods.dp, rods.trial
    acc, t_acc, t2_acc, t_new, t2_new = rods.acc, rods.t_acc, rods.t2_acc, rods.t_new, rods.t2_new
    max_step = settings.max_step
    continuity_tol = path.continuity_tol
    first_step = path.first_step
    min_step = path.min_step
    max_steps = path.max_steps
    growth = path.growth
    max_newton = path.max_newton
    contraction = path.contraction
    start = int(offsets[b])
    n_edges = int(offsets[b + 1]) - start
    k0 = kappa0[b]
    target = alpha[b]
    h = f64(1.0) / f64(n_edges)
    for j in range(n_edges):
        acc[start + j] = phi[start + j]
    fstatus = int(FOLLOW_RUNNING)
    if rod_branch_derivatives(acc, start, n_edges, f64(0.0), 0, hd, he, cp, dp, t_acc, t2_acc, trial) == 0:
        fstatus = FOLLOW_FAILED
    # the path's own accuracy, whatever the relaxation's tol: curvature noise 1e-3 continuity_tol, and
    # at least 1e-12 rad, above the float64 floor of the Newton step (~1e-15 rad at N <= 400)
    path_tol = wp.max(f64(5e-4) * continuity_tol * h, f64(1e-12))
    a_cur = f64(0.0)
    # the branch's load scale at rest, |t| / |t2| in curvature
    d_next = first_step * curvature_norm(t_acc, start, n_edges) / wp.max(curvature_norm(t2_acc, start, n_edges), f64(1e-300))
    steps = int(0)
    rejected = int(0)
    newton = int(0)
    while fstatus == FOLLOW_RUNNING:
        if steps + rejected >= max_steps:
            fstatus = FOLLOW_BUDGET
            break
        remaining = target - a_cur
        d = wp.min(d_next, remaining)
        last = int(0)
        a_new = a_cur + d
        if d >= remaining:
            last = 1
            a_new = target
            d = remaining
        for j in range(n_edges):
            i = start + j
            phi[i] = acc[i] + d * t_acc[i] + f64(0.5) * d * d * t2_acc[i]
        ok = int(0)
        ready = int(0)
        prev = f64(wp.inf)
        k = int(0)
        while k < max_newton:
            rod_gradient(phi, start, n_edges, k0, a_new, grad)
            rod_hessian(phi, start, n_edges, a_new, hd, he)
            r = tri_ldl_solve(hd, he, grad, start, n_edges, LDL_POSITIVE, f64(0.0), cp, dp)[0]
            newton += 1
            if r < f64(0.0):
                break  # H indefinite or singular: a saddle, or past a fold
            if r < path_tol:
                ok = 1
                ready = 1  # hd, he hold H(phi)
                break
            if r > max_step or r > contraction * prev:
                break  # too far from the branch, or not contracting
            for j in range(n_edges):
                phi[start + j] = phi[start + j] - dp[start + j]
            if k > 0 and r * r < path_tol * prev:
                ok = 1  # a posteriori: the next Newton step ~ (r / prev) r is below path_tol
                break
            prev = r
            k += 1
        err = f64(wp.inf)
        if ok == 1:
            if rod_branch_derivatives(phi, start, n_edges, a_new, ready, hd, he, cp, dp, t_new, t2_new, trial) == 1:
                # curvature (1/L) of phi_{k+1} - (phi_k + the corrected trapezoid increment)
                for j in range(n_edges):
                    i = start + j
                    trial[i] = (phi[i] - acc[i] - f64(0.5) * d * (t_acc[i] + t_new[i])
                                - d * d / f64(12.0) * (t2_acc[i] - t2_new[i]))
                err = curvature_norm(trial, start, n_edges)
                if not wp.isfinite(err):
                    err = f64(wp.inf)
        fac = f64(0.5)
        if err < f64(wp.inf):
            fac = f64(0.65) * wp.pow(continuity_tol / wp.max(err, f64(1e-300)), f64(0.2))
        if err <= continuity_tol:
            for j in range(n_edges):
                i = start + j
                acc[i] = phi[i]
                t_acc[i] = t_new[i]
                t2_acc[i] = t2_new[i]
            a_cur = a_new
            steps += 1
            d_next = d * wp.min(growth, fac)
            if last == 1:
                fstatus = FOLLOW_REACHED
        else:
            rejected += 1
            d_next = d * wp.max(f64(0.25), wp.min(f64(0.5), fac))
            if d_next < min_step * target:
                fstatus = FOLLOW_UNDERFLOW
    fout.status[b] = wp.int32(fstatus)
    fout.alpha[b] = a_cur
    fout.steps[b] = wp.int32(steps)
    fout.rejected[b] = wp.int32(rejected)
    fout.newton[b] = wp.int32(newton)
    for j in range(n_edges):
        i = start + j
        phi[i] = acc[i]
        vel[i] = f64(0.0)
    if fstatus == FOLLOW_REACHED:
        res = tri_relax(b, phi, vel, grad, hd, he, cp, dp, trial, start, n_edges, k0, target, settings, out.trace, 0)
        out.status[b] = wp.int32(int(res[0]))
        out.iterations[b] = wp.int32(int(res[1]) + newton)
        out.residual[b] = res[2]
        rod_finish(b, phi, vel, mass, start, n_edges, k0, target, int(rods.observe[b]), hd, he, cp, trial, out)
    else:
        out.status[b] = wp.int32(STATUS_RUNNING)
        out.iterations[b] = wp.int32(newton)
        out.residual[b] = f64(wp.nan)


# ---------------------------------------------------------------------------------------------
# Single tridiagonal systems (compiled twins of drod/der/tridiag.py, for host use)
# ---------------------------------------------------------------------------------------------
@wp.kernel
def tri_solve_kernel(d: wp.array(dtype=f64), e: wp.array(dtype=f64), b: wp.array(dtype=f64), n: int,
                     cp: wp.array(dtype=f64), x: wp.array(dtype=f64), out: wp.array(dtype=f64)):
    out[0] = tri_ldl_solve(d, e, b, 0, n, LDL_PLAIN, f64(0.0), cp, x)[0]


@wp.kernel
def tri_eig_kernel(d: wp.array(dtype=f64), e: wp.array(dtype=f64), n: int, rtol: f64,
                   out: wp.array(dtype=f64), out_inertia: wp.array(dtype=wp.int32)):
    out[0] = tri_min_eigenvalue(d, e, 0, n, rtol)
    out_inertia[0] = wp.int32(tri_count_below(d, e, 0, n, f64(0.0), 0))
