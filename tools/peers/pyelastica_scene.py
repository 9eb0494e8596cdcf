"""PyElastica (v1.0) as a peer for drod: same scene, tip accuracy and wall time.

Scene (drod convention, all quantities non-dimensional): planar rod of unit length L = 1, bending
stiffness EI = 1, clamped at the origin with tangent +x, free at s = 1, rest curvature
kappa0 = -2 pi n (an n-times wound circle below the clamp), gravity alpha per unit length along -y
(alpha = rho g L^3 / K).  PyElastica solves the *dynamic*, extensible and shearable Cosserat rod,
so the static state is reached by dynamic relaxation: gravity is ramped linearly from 0 to alpha
over ``ramp_time`` and then held, with a uniform analytical linear damper, until the tip speed
drops below ``tip_speed_tol``.

Material choice (why the numbers are what they are):
  * line density rho*A = 1 and g = alpha, so that the weight per unit length is alpha (eq. of the
    brief: theta'' = alpha (1 - s) cos theta).
  * solid circular section of radius r: I = pi r^4 / 4, so E = 4 / (pi r^4) gives EI = 1 exactly.
    PyElastica's default Poisson ratio 0.5 is kept (G = E / 3); its shear stiffness is
    (27/28) G A.  Then EA = 4 / r^2: the axial/shear strain under the clamp tension ~alpha is
    ~ alpha r^2 / 4, so the extensibility error scales like r^2.
  * r = radius_coeff * sqrt(ds) (ds = 1/N).  PyElastica's tip error here decays like ~ds^1.3
    (the clamp holds the whole first element rigid, see clamp_geometry): measured r -> 0
    discretisation error 3.3e-3 (N=25), 1.3e-3 (N=50) for n = 2, alpha = 100, and the
    extensibility error is ~0.28 alpha r^2 (measured from r -> r/2 reruns, which change the tip
    by 3/4 of it).  radius_coeff = 0.015 keeps the extensibility part at ~10-12 % of the
    discretisation part (0.03 gave 40-50 %); halving it again would cost 4x the steps
    (dt ~ r^2).  ``--check-extensibility`` repeats the r -> r/2 measurement at N = 25.
  * time step: PositionVerlet is explicit; its limit is set by the stiffest shear/rotation and
    axial modes (omega ~ 2.3 / r^2 and 4 / (r ds)), not by bending.  We *measure* the stability
    limit by bisection on short loaded runs and use ``dt_safety`` (0.9) times it.

Usage:
    python bench_pyelastica.py                      # N = 25, 50, 100, 200; 3 repeats
    python bench_pyelastica.py --N 25 50 --repeats 1
Importable:  ``run_pyelastica(n, alpha, N, *, ...) -> dict``.

Runtime deps: pyelastica, numpy; scipy only for the reference solution.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable, Optional

import numpy as np


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PyElasticaSettings:
    """Every tolerance / bound of the PyElastica peer run (non-dimensional units)."""

    # r = radius_coeff * sqrt(1/N): extensibility error ~0.28 alpha r^2 (measured, r -> r/2)
    # vs discretisation error 3.3e-3 / 1.3e-3 at N = 25 / 50 (n = 2, alpha = 100): ~10-12 %.
    radius_coeff: float = 0.015
    # Rest geometry / clamp orientation.  "rest_circle": N chords of length exactly 1/N with
    # element j along the continuum rest tangent at its midpoint, theta_j = -2 pi n (j + 1/2)/N;
    # the nodes then lie on a circle (radius (ds/2)/sin(pi n ds)) tangent to +x at the origin,
    # O(ds^2) from the analytic one, and the clamped element 0 keeps its rest direction
    # -pi n ds (its midpoint tangent).  "horizontal": element 0 exactly along +x, the nodes
    # turn by -2 pi n ds per element from there; the discrete circle is then rotated by pi n ds
    # about the clamp (O(ds) off the analytic circle) and the tip error is ~7x larger.
    clamp_geometry: str = "rest_circle"
    # PyElastica's own default Poisson ratio (G = E / (2 (1 + nu))); irrelevant for statics
    # except through the shear stiffness, which is O(E A) either way.
    poisson_ratio: float = 0.5
    # rho*A = 1: mass per unit length; g = alpha / line_density keeps the load alpha.
    line_density: float = 1.0
    # Linear ramp of gravity 0 -> alpha.  The slowest mode at alpha = 100 has omega1 ~ 10
    # (measured: critical damping at gamma ~ 20), so 0.5 is ~5 relaxation times: quasi-static.
    ramp_time: float = 0.5
    # Uniform damping rate gamma [1/time] (AnalyticalLinearDamper, uniform protocol).  None ->
    # 2*sqrt(max(alpha, 12.4)): ~critical for the slowest (pendulum-like, omega ~ sqrt(alpha))
    # mode; 12.4 = 3.52^2 is the first clamped-free bending frequency^2 for EI = rho A = 1.
    # Sweep at N = 25 (gamma = 10, 20, 40, 80) gave the fastest settling at 20 = this rule.
    damping: Optional[float] = None
    # Static when |v_tip| < tip_speed_tol.  Residual distance to equilibrium ~ v / lambda with
    # the slowest decay rate lambda ~ omega1 ~ 10, i.e. ~1e-7, four orders below the smallest tip
    # error (~5e-4 at N = 200); confirmed: gamma 10..80 / ramps 0.25..1 agree to 1e-7.
    tip_speed_tol: float = 1e-6
    # Check the stop criterion every this many steps (cost of the check negligible; 100 steps
    # is <~ 1e-3 time units at our dt, far below the relaxation time ~0.1).
    check_every: int = 100
    # Hard cap on simulated time (settling takes ~1.5-2.5 time units at alpha = 100).
    max_time: float = 20.0
    # Fraction of the measured Verlet stability limit used as the time step.
    dt_safety: float = 0.9
    # Bisection of the stability limit: short runs at full (unramped) gravity from the rest
    # shape, which excites every mode; beyond the limit Verlet's amplification per step is
    # >1.3 even 1 % above it, so 2000 steps turn round-off into O(1) blow-up.
    dt_search_steps: int = 2000
    dt_search_iters: int = 10
    # Speed above which a run is declared diverged (physical speeds are O(sqrt(alpha)) ~ 10).
    blowup_speed: float = 1e3
    # If a production run still diverges, retry with dt *= dt_retry_factor (at most dt_retries).
    dt_retry_factor: float = 0.8
    dt_retries: int = 3

    def __post_init__(self) -> None:
        for name in ("radius_coeff", "line_density", "tip_speed_tol", "max_time",
                     "blowup_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if not 0 < self.dt_safety <= 1:
            raise ValueError(f"dt_safety must be in (0, 1], got {self.dt_safety!r}")
        if not 0 < self.dt_retry_factor < 1:
            raise ValueError(f"dt_retry_factor must be in (0, 1), got {self.dt_retry_factor!r}")
        if self.clamp_geometry not in ("rest_circle", "horizontal"):
            raise ValueError(f"clamp_geometry must be 'rest_circle' or 'horizontal', "
                             f"got {self.clamp_geometry!r}")
        if self.ramp_time < 0:
            raise ValueError(f"ramp_time must be >= 0, got {self.ramp_time!r}")
        if self.damping is not None and not self.damping > 0:
            raise ValueError(f"damping must be > 0 or None, got {self.damping!r}")
        if not -1 < self.poisson_ratio <= 0.5:
            raise ValueError(f"poisson_ratio must be in (-1, 0.5], got {self.poisson_ratio!r}")
        for name in ("check_every", "dt_search_steps", "dt_search_iters"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.dt_retries < 0:
            raise ValueError(f"dt_retries must be >= 0, got {self.dt_retries!r}")

    def damping_for(self, alpha: float) -> float:
        return self.damping if self.damping is not None else 2.0 * np.sqrt(max(alpha, 12.4))


def _validate(n: int, alpha: float, N: int) -> None:
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not np.isfinite(alpha) or alpha < 0:
        raise ValueError(f"alpha must be finite and >= 0, got {alpha!r}")
    if int(N) != N or N < 4:
        raise ValueError(f"N must be an integer >= 4, got {N!r}")


# --------------------------------------------------------------------------------------------
# High-accuracy reference (scipy solve_bvp continuation + shooting polish)
# --------------------------------------------------------------------------------------------
@lru_cache(maxsize=16)
def reference_solution(n: int, alpha: float, *, nodes: int = 2001, tol: float = 1e-9,
                       dalpha: float = 2.0) -> dict:
    """Tip (x(1), y(1)) and clamp curvature theta'(0) on the branch connected to the rest shape.

    theta'' = alpha (1 - s) cos theta, theta(0) = 0, theta'(1) = -2 pi n, x' = cos, y' = sin.
    Natural-parameter continuation in alpha from 0 in steps <= dalpha, solve_bvp on a fixed
    ``nodes`` mesh each step (analytic Jacobians).  tol = 1e-9 rather than 1e-10: at 1e-10 the
    collocation residual reaches its round-off floor (~eps |f| / h grows as the mesh is refined)
    and solve_bvp refines without end (observed: 8e3 -> 5e5 nodes, residual rising).  The end
    point is then polished by Newton shooting on theta'(0) with DOP853 (rtol 1e-13); the
    bvp/shooting difference is returned as ``ref_uncertainty`` (observed ~3e-14 for the tip).
    Returns floats: tip_x, tip_y, clamp_curvature (theta'(0)), curvature(s) callable excluded.
    """
    from scipy.integrate import solve_bvp, solve_ivp  # test/tool-only dependency

    _validate(n, alpha, 4)
    k0 = -2.0 * np.pi * n
    s = np.linspace(0.0, 1.0, nodes)
    Y = np.vstack([k0 * s, np.full_like(s, k0), np.sin(-k0 * s) / (-k0),
                   (np.cos(-k0 * s) - 1.0) / (-k0)])

    def bc(ya, yb):
        return np.array([ya[0], yb[1] - k0, ya[2], ya[3]])

    A = np.zeros((4, 4)); B = np.zeros((4, 4))
    A[0, 0] = A[2, 2] = A[3, 3] = 1.0; B[1, 1] = 1.0

    steps = max(1, int(np.ceil(alpha / dalpha)))
    sol = None
    for a in np.linspace(0.0, alpha, steps + 1):
        def f(x, y, a=a):
            return np.vstack([y[1], a * (1 - x) * np.cos(y[0]), np.cos(y[0]), np.sin(y[0])])

        def fj(x, y, a=a):
            J = np.zeros((4, 4, x.size))
            J[0, 1] = 1.0
            J[1, 0] = -a * (1 - x) * np.sin(y[0])
            J[2, 0] = -np.sin(y[0]); J[3, 0] = np.cos(y[0])
            return J

        sol = solve_bvp(f, bc, s, Y, fun_jac=fj, bc_jac=lambda ya, yb: (A, B), tol=tol,
                        max_nodes=100000)
        if sol.status != 0:
            raise RuntimeError(f"reference solve_bvp failed at alpha={a}: {sol.message}")
        Y = sol.sol(s)

    def shoot(u0):
        r = solve_ivp(lambda x, y: [y[1], alpha * (1 - x) * np.cos(y[0]), np.cos(y[0]),
                                    np.sin(y[0])],
                      (0.0, 1.0), [0.0, u0, 0.0, 0.0], method="DOP853", rtol=1e-13, atol=1e-14)
        return r.y[:, -1]

    u = float(sol.y[1, 0])
    for _ in range(6):
        e = shoot(u)[1] - k0
        d = 1e-6
        J = (shoot(u + d)[1] - shoot(u - d)[1]) / (2 * d)
        u -= e / J
        if abs(e) < 1e-12:
            break
    end = shoot(u)
    unc = float(np.hypot(end[2] - sol.y[2, -1], end[3] - sol.y[3, -1]))
    # theta'(s) on a fine grid for comparing PyElastica's kappa at interior nodes
    s_fine = np.linspace(0.0, 1.0, 4001)
    return dict(tip_x=float(end[2]), tip_y=float(end[3]), clamp_curvature=float(u),
                ref_uncertainty=unc, bvp_nodes=int(sol.x.size), tol=tol, dalpha=dalpha,
                s=tuple(s_fine), dtheta=tuple(sol.sol(s_fine)[1]))


# --------------------------------------------------------------------------------------------
# PyElastica scene
# --------------------------------------------------------------------------------------------
def _import_elastica():
    import elastica as ea
    from elastica.timestepper.symplectic_steppers import PositionVerlet
    return ea, PositionVerlet


def build_scene(n: int, alpha: float, N: int, *, dt: float, settings: PyElasticaSettings,
                ramp_time: Optional[float] = None):
    """Return (simulator, rod, stepper, material dict).  Positions shape (3, N+1), directors
    (3, 3, N).  Rest shape: the discrete circle - N straight elements of length exactly 1/N,
    consecutive elements turned by -2 pi n / N (see settings.clamp_geometry for the
    orientation of element 0, the clamped one), so the rod length is exactly 1 and the discrete
    rest curvature (turn per voronoi length) is exactly -2 pi n.  rest_kappa is taken from PyElastica's own strain of this configuration, so the
    rest shape is stress-free in PyElastica's discretisation."""
    ea, PositionVerlet = _import_elastica()

    class _Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    class _RampedGravity(ea.NoForces):
        """Nodal gravity m_i g f(t) along -y, f(t) = min(t / ramp, 1) (linear ramp)."""

        def __init__(self, g: float, t_ramp: float) -> None:
            super().__init__()
            self.g = float(g)
            self.t_ramp = float(t_ramp)

        def apply_forces(self, system, time=0.0) -> None:
            f = min(float(time) / self.t_ramp, 1.0) if self.t_ramp > 0 else 1.0
            system.external_forces[1] -= system.mass * (self.g * f)

    ds = 1.0 / N
    # element j's director at the continuum tangent of its midpoint; "horizontal" puts element
    # 0 (the clamped one) along +x instead, which rotates the whole discrete circle by pi n ds
    shift = 0.5 if settings.clamp_geometry == "rest_circle" else 0.0
    theta = -2.0 * np.pi * n * ds * (np.arange(N) + shift)
    pos = np.zeros((3, N + 1))
    pos[0, 1:] = np.cumsum(np.cos(theta)) * ds
    pos[1, 1:] = np.cumsum(np.sin(theta)) * ds
    D = np.zeros((3, 3, N))          # rows d1, d2, d3; d1 = e_z (out of plane), d3 = tangent
    D[0, 2, :] = 1.0
    D[1, 0, :] = np.sin(theta); D[1, 1, :] = -np.cos(theta)   # d2 = d3 x d1
    D[2, 0, :] = np.cos(theta); D[2, 1, :] = np.sin(theta)

    r = settings.radius_coeff * np.sqrt(ds)
    E = 4.0 / (np.pi * r ** 4)                        # EI = E pi r^4 / 4 = 1
    G = E / (2.0 * (1.0 + settings.poisson_ratio))
    rho = settings.line_density / (np.pi * r ** 2)     # rho A = line_density
    rod = ea.CosseratRod.straight_rod(
        N, np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), 1.0, r, rho,
        youngs_modulus=E, shear_modulus=G, position=pos, directors=D)
    rod.rest_kappa[:] = rod.kappa                      # stress-free discrete circle

    sim = _Sim()
    sim.append(rod)
    sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,),
                             constrained_director_idx=(0,))
    sim.add_forcing_to(rod).using(
        _RampedGravity, g=alpha / settings.line_density,
        t_ramp=settings.ramp_time if ramp_time is None else ramp_time)
    gamma = settings.damping_for(alpha)
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=gamma,
                          time_step=dt)
    sim.finalize()
    material = dict(radius=r, youngs_modulus=E, shear_modulus=G, density=rho,
                    EI=E * np.pi * r ** 4 / 4, EA=E * np.pi * r ** 2,
                    shear_stiffness=27.0 / 28.0 * G * np.pi * r ** 2, damping=gamma)
    return sim, rod, PositionVerlet(), material


def dt_estimate(N: int, *, settings: PyElasticaSettings) -> float:
    """Rough Verlet limit 2 / omega_max, omega_max^2 = omega_axial^2 + omega_shear^2 with
    omega_axial = 2 sqrt(EA / rhoA) / ds and omega_shear = sqrt(k G A / (rho I)) (rotation of
    an element against its shear spring); only a starting bracket for the bisection."""
    ds = 1.0 / N
    r = settings.radius_coeff * np.sqrt(ds)
    E = 4.0 / (np.pi * r ** 4)
    G = E / (2.0 * (1.0 + settings.poisson_ratio))
    rho = settings.line_density / (np.pi * r ** 2)
    w_ax = 2.0 * np.sqrt(E / rho) / ds
    w_sh = np.sqrt(27.0 / 28.0 * G / rho * 4.0 / r ** 2)
    return 2.0 / np.hypot(w_ax, w_sh)


def _is_stable(n, alpha, N, dt, settings) -> bool:
    sim, rod, stepper, _ = build_scene(n, alpha, N, dt=dt, settings=settings, ramp_time=0.0)
    t = np.float64(0.0)
    with np.errstate(all="ignore"):
        for k in range(settings.dt_search_steps):
            t = stepper.step(sim, t, np.float64(dt))
            if k % 50 == 49:
                vmax = np.abs(rod.velocity_collection).max()
                if not np.isfinite(vmax) or vmax > settings.blowup_speed:
                    return False
    return True


def stability_limit_dt(n: int, alpha: float, N: int, *,
                       settings: PyElasticaSettings = PyElasticaSettings()) -> dict:
    """Bisect the largest stable PositionVerlet dt (relative resolution 2^-iters of the bracket).
    Returns dict(dt_limit, dt_estimate, seconds)."""
    _validate(n, alpha, N)
    t0 = time.perf_counter()
    est = dt_estimate(N, settings=settings)
    lo, hi = 0.25 * est, 4.0 * est
    while not _is_stable(n, alpha, N, lo, settings):   # make sure the bracket is valid
        hi, lo = lo, lo / 2
    for _ in range(settings.dt_search_iters):
        mid = np.sqrt(lo * hi)
        if _is_stable(n, alpha, N, mid, settings):
            lo = mid
        else:
            hi = mid
    return dict(dt_limit=float(lo), dt_unstable=float(hi), dt_estimate=float(est),
                seconds=time.perf_counter() - t0)


_WARM = False


def warm_up() -> float:
    """Trigger numba JIT compilation (cached on disk) so it is not charged to timed runs."""
    global _WARM
    t0 = time.perf_counter()
    if not _WARM:
        s = PyElasticaSettings()
        sim, rod, stepper, _ = build_scene(2, 1.0, 8, dt=1e-6, settings=s)
        t = np.float64(0.0)
        for _ in range(10):
            t = stepper.step(sim, t, np.float64(1e-6))
        _WARM = True
    return time.perf_counter() - t0


def _analytic_circle(n: int, s: np.ndarray) -> np.ndarray:
    w = 2 * np.pi * n
    return np.vstack([np.sin(w * s) / w, (np.cos(w * s) - 1) / w])


def run_pyelastica(n: int, alpha: float, N: int, *, dt: Optional[float] = None,
                   settings: PyElasticaSettings = PyElasticaSettings(),
                   reference: Optional[dict] = None,
                   observer: Optional[Callable[[str, dict], None]] = None) -> dict:
    """Relax the PyElastica scene to its static state under gravity alpha.

    n: windings; alpha: load; N: number of elements (nodes N+1).  dt: time step; None -> measure
    the Verlet stability limit (``stability_limit_dt``, not timed) and use settings.dt_safety of
    it.  reference: output of ``reference_solution`` (None -> computed, cached per (n, alpha)).
    observer(event, info): optional progress callback; nothing is printed.

    Returns a dict: status ('static' | 'max_time' | 'diverged'), success, message, tip_x, tip_y
    (node N, length units), tip_error (Euclidean vs reference), clamp_curvature_kappa1
    (kappa at the first interior node s = 1/N), clamp_curvature_extrap (linear extrapolation to
    s = 0 from the first two nodes), their references, wall_s (build + finalize + stepping,
    seconds, JIT excluded), loop_s (stepping only), steps, sim_time, dt, material, planarity
    (max |z|, max |v_z|, max in-plane omega), max_axial_strain, settings.
    """
    _validate(n, alpha, N)
    notify = observer if observer is not None else (lambda e, i: None)
    warm_up()
    if reference is None:
        reference = reference_solution(int(n), float(alpha))
    dt_info = None
    if dt is None:
        dt_info = stability_limit_dt(n, alpha, N, settings=settings)
        dt = settings.dt_safety * dt_info["dt_limit"]
        notify("dt", dt_info)
    elif not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")

    retries = 0
    while True:
        t0 = time.perf_counter()
        sim, rod, stepper, material = build_scene(n, alpha, N, dt=dt, settings=settings)
        t_build = time.perf_counter() - t0
        t = np.float64(0.0)
        dtn = np.float64(dt)
        k = 0
        status = "max_time"
        v_tip = np.nan
        t1 = time.perf_counter()
        c1 = time.process_time()
        with np.errstate(all="ignore"):
            while t < settings.max_time:
                t = stepper.step(sim, t, dtn)
                k += 1
                if k % settings.check_every == 0:
                    v_tip = float(np.linalg.norm(rod.velocity_collection[:, -1]))
                    if not np.isfinite(v_tip) or v_tip > settings.blowup_speed:
                        status = "diverged"
                        break
                    if t >= settings.ramp_time and v_tip < settings.tip_speed_tol:
                        status = "static"
                        break
        loop_s = time.perf_counter() - t1
        loop_cpu_s = time.process_time() - c1
        if status != "diverged" or retries >= settings.dt_retries:
            break
        retries += 1
        notify("retry", dict(dt=dt, t=float(t)))
        dt *= settings.dt_retry_factor

    x = rod.position_collection
    tip = x[:2, -1].copy()
    ref_tip = np.array([reference["tip_x"], reference["tip_y"]])
    kappa = rod.kappa[0]                 # bending about d1 = e_z, equals theta' (s = (j+1)/N)
    ds = 1.0 / N
    s_ref = np.asarray(reference["s"]); dth_ref = np.asarray(reference["dtheta"])
    k1_ref = float(np.interp(ds, s_ref, dth_ref))
    out = dict(
        n=int(n), alpha=float(alpha), N=int(N), status=status, success=status == "static",
        message={"static": f"tip speed < {settings.tip_speed_tol:g} at t = {float(t):.4g}",
                 "max_time": f"not static by max_time = {settings.max_time:g}",
                 "diverged": f"diverged at t = {float(t):.4g} (dt = {dt:.3g})"}[status],
        tip_x=float(tip[0]), tip_y=float(tip[1]),
        tip_error=float(np.hypot(*(tip - ref_tip))),
        ref_tip_x=float(ref_tip[0]), ref_tip_y=float(ref_tip[1]),
        clamp_curvature_kappa1=float(kappa[0]),
        ref_curvature_at_first_node=k1_ref,
        clamp_curvature_extrap=float(2 * kappa[0] - kappa[1]),
        ref_clamp_curvature=float(reference["clamp_curvature"]),
        wall_s=t_build + loop_s, loop_s=loop_s, build_s=t_build, loop_cpu_s=loop_cpu_s,
        loadavg_1min_after=os.getloadavg()[0],
        steps=k, sim_time=float(t), dt=float(dt), dt_retries=retries,
        dt_search=dt_info, final_tip_speed=float(v_tip),
        material={kk: float(vv) for kk, vv in material.items()},
        planarity=dict(max_abs_z=float(np.abs(x[2]).max()),
                       max_abs_vz=float(np.abs(rod.velocity_collection[2]).max()),
                       max_abs_omega_inplane=float(np.abs(rod.omega_collection[1:]).max())),
        max_axial_strain=float(np.abs(rod.lengths / rod.rest_lengths - 1).max()),
        settings=dataclasses.asdict(settings),
    )
    notify("done", out)
    return out


def check_rest_shape(n: int, N: int, *, settings: PyElasticaSettings = PyElasticaSettings(),
                     sim_time: float = 0.2) -> dict:
    """alpha = 0: the rod must stay at its (discrete) rest circle.  Reports the motion over
    ``sim_time`` (should be round-off) and the distance of the nodes to the analytic circle
    x = sin(2 pi n s)/(2 pi n), y = (cos(2 pi n s) - 1)/(2 pi n) at s_i = i/N (O(ds^2): the
    chords of length ds lie on a circle of radius (ds/2)/sin(pi n ds) instead of 1/(2 pi n))."""
    _validate(n, 0.0, N)
    dt = settings.dt_safety * stability_limit_dt(n, 0.0, N, settings=settings)["dt_limit"]
    sim, rod, stepper, _ = build_scene(n, 0.0, N, dt=dt, settings=settings)
    x0 = rod.position_collection.copy()
    t = np.float64(0.0)
    steps = int(np.ceil(sim_time / dt))
    for _ in range(steps):
        t = stepper.step(sim, t, np.float64(dt))
    x = rod.position_collection
    s = np.arange(N + 1) / N
    return dict(N=N, steps=steps, sim_time=float(t),
                max_motion=float(np.abs(x - x0).max()),
                max_dist_to_analytic_circle=float(np.abs(x[:2] - _analytic_circle(n, s)).max()),
                max_abs_z=float(np.abs(x[2]).max()))


# --------------------------------------------------------------------------------------------
# Benchmark driver
# --------------------------------------------------------------------------------------------
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2)
    p.add_argument("--alpha", type=float, default=100.0)
    p.add_argument("--N", type=int, nargs="+", default=[25, 50, 100, 200])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--max-single-run-s", type=float, default=180.0,
                   help="after the first run, do not repeat an N whose run took longer")
    p.add_argument("--check-extensibility", action="store_true",
                   help="also rerun N=25 with radius/2 to measure the extensibility error")
    p.add_argument("--out", type=Path,
                   default=Path(__file__).resolve().parent / "results" / "pyelastica.json")
    a = p.parse_args(argv)

    import elastica
    machine = dict(platform=platform.platform(), python=platform.python_version(),
                   loadavg_at_start=os.getloadavg(),
                   cpu_count=os.cpu_count(), processor=platform.processor(),
                   pyelastica=getattr(elastica, "__version__", "1.0.0"),
                   numpy=np.__version__)
    settings = PyElasticaSettings()
    jit_s = warm_up()
    t0 = time.perf_counter()
    ref = reference_solution(a.n, a.alpha)
    ref_s = time.perf_counter() - t0
    rest = check_rest_shape(a.n, 50, settings=settings)
    print(f"machine: {machine}")
    print(f"reference (solve_bvp+shooting, {ref_s:.1f} s): tip = ({ref['tip_x']:.15f}, "
          f"{ref['tip_y']:.15f}), theta'(0) = {ref['clamp_curvature']:.12f}, "
          f"bvp-vs-shooting {ref['ref_uncertainty']:.1e}")
    print(f"alpha = 0 check (N=50): {rest}")

    rows = []
    for N in a.N:
        runs = []
        for rep in range(a.repeats):
            r = run_pyelastica(a.n, a.alpha, N, dt=None if rep == 0 else runs[0]["dt"],
                               settings=settings, reference=ref)
            runs.append(r)
            if r["wall_s"] > a.max_single_run_s:
                break
        walls = [r["wall_s"] for r in runs]
        first = runs[0]
        same = all(abs(r["tip_x"] - first["tip_x"]) == 0 and r["tip_y"] == first["tip_y"]
                   for r in runs)
        row = {k: v for k, v in first.items()
               if k not in ("wall_s", "loop_s", "build_s", "loop_cpu_s", "loadavg_1min_after")}
        cpus = [r["loop_cpu_s"] for r in runs]
        row.update(wall_s=walls, wall_median_s=statistics.median(walls),
                   loop_s=[r["loop_s"] for r in runs], loop_cpu_s=cpus,
                   loop_cpu_median_s=statistics.median(cpus),
                   loadavg_1min=[r["loadavg_1min_after"] for r in runs], repeats=len(runs),
                   deterministic_across_repeats=same)
        rows.append(row)
        print(f"N={N:4d} status={first['status']} dt={first['dt']:.3e} "
              f"(limit {first['dt_search']['dt_limit']:.3e}) steps={first['steps']} "
              f"T={first['sim_time']:.3f} wall median={row['wall_median_s']:.2f}s "
              f"cpu median={row['loop_cpu_median_s']:.2f}s load={os.getloadavg()[0]:.1f} "
              f"tip_err={first['tip_error']:.3e}", flush=True)

    ext = None
    if a.check_extensibility:
        s2 = dataclasses.replace(settings, radius_coeff=settings.radius_coeff / 2)
        base = run_pyelastica(a.n, a.alpha, 25, settings=settings, reference=ref)
        half = run_pyelastica(a.n, a.alpha, 25, settings=s2, reference=ref)
        d = float(np.hypot(base["tip_x"] - half["tip_x"], base["tip_y"] - half["tip_y"]))
        # error ~ r^2: the r-part of the base error is (4/3) of the r -> r/2 difference
        ext = dict(N=25, radius=base["material"]["radius"],
                   tip_change_r_to_r_over_2=d, extensibility_error_estimate=4.0 / 3.0 * d,
                   tip_error_base=base["tip_error"], tip_error_half_radius=half["tip_error"],
                   wall_half_radius_s=half["wall_s"])
        print(f"extensibility check: {ext}")

    # convergence order of the tip error (fitted slope of log err vs log h)
    hs = np.array([1.0 / r["N"] for r in rows]); es = np.array([r["tip_error"] for r in rows])
    order = float(np.polyfit(np.log(hs), np.log(es), 1)[0]) if len(rows) >= 2 else None

    print()
    print(f"{'N':>5} {'dt':>10} {'steps':>9} {'T_sim':>7} {'wall_med_s':>10} {'cpu_med_s':>9} "
          f"{'runs':>4} "
          f"{'tip_x':>12} {'tip_y':>12} {'tip_err':>10} {'kappa(ds)':>10} {'ref':>10} "
          f"{'k_extrap0':>10} {'strain':>9}")
    for r in rows:
        print(f"{r['N']:5d} {r['dt']:10.3e} {r['steps']:9d} {r['sim_time']:7.3f} "
              f"{r['wall_median_s']:10.2f} {r['loop_cpu_median_s']:9.2f} {r['repeats']:4d} "
              f"{r['tip_x']:12.8f} "
              f"{r['tip_y']:12.8f} {r['tip_error']:10.3e} {r['clamp_curvature_kappa1']:10.5f} "
              f"{r['ref_curvature_at_first_node']:10.5f} {r['clamp_curvature_extrap']:10.5f} "
              f"{r['max_axial_strain']:9.2e}")
    print(f"reference theta'(0) = {ref['clamp_curvature']:.6f};  fitted tip-error order "
          f"{order if order is None else round(order, 3)}")

    ref_out = {k: v for k, v in ref.items() if k not in ("s", "dtheta")}
    result = dict(tool="bench_pyelastica.py", machine=machine, n=a.n, alpha=a.alpha,
                  reference=ref_out, reference_seconds=ref_s, jit_warmup_s=jit_s,
                  rest_shape_check=rest, extensibility_check=ext, tip_error_order=order,
                  settings=dataclasses.asdict(settings), runs=rows)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(result, indent=2))
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
