"""Probes: single ``@wp.func`` building blocks of drod/der/kernels.py evaluated through tiny wrapper
kernels, for the tests only (so they are compiled by the tests, not into every user's build)."""

import numpy as np
import warp as wp

from drod.der import launch
from drod.der.kernels import (DEVICE, clamp_moment, drag_factors, leapfrog_step, load_weight, moment_at, node_moment,
                              rod_branch_derivatives, rod_energy, rod_gradient, rod_hessian, rod_kinetic, rod_residual)

f64 = wp.float64
wp.set_module_options({"enable_backward": False})

@wp.kernel
def _probe_rod_kernel(n_edges: int, kappa0: f64, alpha: f64, phi: wp.array(dtype=f64), vel: wp.array(dtype=f64),
                      mass: wp.array(dtype=f64), dt: f64, lam: f64, grad: wp.array(dtype=f64),
                      hd: wp.array(dtype=f64), he: wp.array(dtype=f64), cp: wp.array(dtype=f64),
                      dp: wp.array(dtype=f64), moments: wp.array(dtype=f64), weights: wp.array(dtype=f64),
                      out: wp.array(dtype=f64)):
    inv_h = f64(n_edges)
    h = f64(1.0) / inv_h
    rod_gradient(phi, 0, n_edges, kappa0, alpha, grad)
    out[0] = rod_energy(phi, 0, n_edges, kappa0, alpha)
    out[1] = rod_kinetic(vel, mass, 0, n_edges)
    out[2] = rod_residual(phi, vel, grad, mass, 0, n_edges, alpha, dt, lam, hd, he, cp, dp)
    rod_hessian(phi, 0, n_edges, alpha, hd, he)
    for i in range(n_edges + 1):
        moments[i] = moment_at(phi, 0, n_edges, i, inv_h, kappa0)
    for j in range(n_edges):
        weights[j] = load_weight(j, h)


def probe_rod(kappa0: float, alpha: float, phi, *, velocity=None, mass=None, dt: float = 1.0, lam: float = 1.0) -> dict:
    """The rod's building blocks at ``phi`` (N,) through the Warp functions: energy, gradient (N,),
    Hessian diagonal (N,) and off-diagonal (N-1,), moments (N+1,), weights (N,), kinetic energy and
    the explicit methods' residual (with ``velocity``, ``mass``, ``dt``, ``lam``)."""
    launch.init()
    phi = np.ascontiguousarray(phi, dtype=np.float64)
    N = phi.size
    vel = np.zeros(N) if velocity is None else np.ascontiguousarray(velocity, dtype=np.float64)
    mass = np.ones(N) if mass is None else np.ascontiguousarray(mass, dtype=np.float64)
    arr = lambda x: wp.array(x, dtype=wp.float64, device=DEVICE)  # noqa: E731
    z = lambda k: wp.zeros(k, dtype=wp.float64, device=DEVICE)  # noqa: E731
    grad, hd, he, cp, dp, mom, wts, out = z(N), z(N), z(N), z(N), z(N), z(N + 1), z(N), z(3)
    wp.launch(_probe_rod_kernel, dim=1, inputs=[N, float(kappa0), float(alpha), arr(phi), arr(vel), arr(mass), float(dt),
                                                 float(lam), grad, hd, he, cp, dp, mom, wts, out], device=DEVICE)
    o = out.numpy()
    return {"energy": float(o[0]), "kinetic": float(o[1]), "residual": float(o[2]), "gradient": grad.numpy(),
            "hessian_diag": hd.numpy(), "hessian_off": he.numpy()[: N - 1], "moments": mom.numpy(),
            "weights": wts.numpy()}


@wp.kernel
def _probe_pointwise_kernel(a: wp.array(dtype=f64), b: wp.array(dtype=f64), inv_h: f64, kappa0: f64,
                            out_clamp: wp.array(dtype=f64), out_node: wp.array(dtype=f64)):
    i = wp.tid()
    out_clamp[i] = clamp_moment(a[i], inv_h, kappa0)
    out_node[i] = node_moment(a[i], b[i], inv_h, kappa0)


def probe_pointwise(a, b, *, inv_h: float, kappa0: float) -> tuple[np.ndarray, np.ndarray]:
    """(clamp_moment(a), node_moment(a, b)) elementwise through the Warp functions."""
    launch.init()
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    oc = wp.zeros(a.size, dtype=wp.float64, device=DEVICE)
    on = wp.zeros(a.size, dtype=wp.float64, device=DEVICE)
    wp.launch(_probe_pointwise_kernel, dim=a.size, inputs=[wp.array(a, dtype=wp.float64, device=DEVICE),
              wp.array(b, dtype=wp.float64, device=DEVICE), float(inv_h), float(kappa0), oc, on], device=DEVICE)
    return oc.numpy(), on.numpy()


@wp.kernel
def _probe_branch_kernel(n_edges: int, alpha: f64, phi: wp.array(dtype=f64), hd: wp.array(dtype=f64),
                         he: wp.array(dtype=f64), cp: wp.array(dtype=f64), rhs: wp.array(dtype=f64),
                         t1: wp.array(dtype=f64), t2: wp.array(dtype=f64), s3: wp.array(dtype=f64),
                         out: wp.array(dtype=wp.int32)):
    out[0] = wp.int32(rod_branch_derivatives(phi, 0, n_edges, alpha, 0, hd, he, cp, rhs, t1, t2, s3))


def probe_branch_derivatives(alpha: float, phi) -> tuple[np.ndarray, np.ndarray] | None:
    """(dphi/dalpha, d^2phi/dalpha^2) (N,) at ``phi`` through rod_branch_derivatives, or None where
    the Hessian is not positive definite."""
    launch.init()
    phi = np.ascontiguousarray(phi, dtype=np.float64)
    N = phi.size
    z = lambda k: wp.zeros(k, dtype=wp.float64, device=DEVICE)  # noqa: E731
    hd, he, cp, rhs, t1, t2, s3 = (z(N) for _ in range(7))
    out = wp.zeros(1, dtype=wp.int32, device=DEVICE)
    wp.launch(_probe_branch_kernel, dim=1, inputs=[N, float(alpha), wp.array(phi, dtype=wp.float64, device=DEVICE),
                                                    hd, he, cp, rhs, t1, t2, s3, out], device=DEVICE)
    return (t1.numpy(), t2.numpy()) if out.numpy()[0] == 1 else None


@wp.kernel
def _probe_leapfrog_kernel(n_edges: int, damping: f64, dt: f64, phi: wp.array(dtype=f64), vel: wp.array(dtype=f64),
                           grad: wp.array(dtype=f64), inv_mass: wp.array(dtype=f64), factors: wp.array(dtype=f64)):
    f = drag_factors(damping, dt)
    factors[0] = f[0]
    factors[1] = f[1]
    leapfrog_step(phi, vel, grad, inv_mass, 0, n_edges, f[0], f[1], dt)


def probe_leapfrog(phi, vel, grad, inv_mass, *, damping: float, dt: float):
    """((keep, kick), phi_new, vel_new): the kernels' drag_factors and one leapfrog_step through the
    Warp functions, with the gradient ``grad`` given."""
    launch.init()
    arr = lambda x: wp.array(np.ascontiguousarray(x, dtype=np.float64), dtype=wp.float64, device=DEVICE)  # noqa: E731
    p, v, f = arr(phi), arr(vel), wp.zeros(2, dtype=wp.float64, device=DEVICE)
    wp.launch(_probe_leapfrog_kernel, dim=1, inputs=[int(np.size(phi)), float(damping), float(dt), p, v, arr(grad),
                                                      arr(inv_mass), f], device=DEVICE)
    return tuple(float(x) for x in f.numpy()), p.numpy(), v.numpy()
