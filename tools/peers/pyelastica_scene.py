"""PyElastica (v1.0) as a peer for drod, at its best settings: same scene, tip accuracy, CPU time.

Scene (drod convention, all quantities non-dimensional): planar rod of unit length L = 1, bending
stiffness EI = 1, clamped at the origin with tangent +x, free at s = 1, rest curvature
kappa0 = -2 pi n (an n-times wound circle below the clamp), gravity alpha per unit length along -y
(alpha = rho g L^3 / K).  Equilibria solve theta'' = alpha (1 - s) cos theta, theta(0) = 0,
theta'(1) = -2 pi n.  PyElastica solves the *dynamic*, extensible and shearable Cosserat rod, so
the static state is reached by dynamic relaxation (explicit PositionVerlet, damped) until the tip
speed falls below ``tip_speed_tol``.

Best settings (drod issue 13, part 4; every value is in ``PyElasticaSettings`` with its reason):
  1. clamp at the *midpoint* of the first element: element 0 is centred on s = 0 and held rigid
     (both its nodes and its director fixed), the element length is h = 1/(N - 1/2) so that the
     free length from the clamp to the tip is exactly 1.  The director is a cell (element)
     quantity, so this is the cell-centred clamp theta(0) = 0 that drod itself uses: the clamp is
     then second order in h.  The issue-5 setup (node 0 at s = 0, whole element 0 rigid along its
     rest direction) was first order: 3.6e-3 tip error at N = 25.
  2. EA/EI = 1e6 (solid circular section of radius r = 2 sqrt(EI/EA) = 2e-3).  Its
     extensibility/shear part of the tip error is ~1.5e-4 at alpha = 100 (measured with
     ``--check-extensibility``: EA x 4 moves the tip by 1.09e-4 at N = 50; the error goes like
     1/EA), so from N ~ 50 on it, not the mesh, sets PyElastica's tip error.
  3. damping with *inflated rotational inertia*: the statics do not depend on the mass matrix, so
     the element's mass second moment of inertia (physically rho A r^2/4 per length, r = 2e-3) is
     raised to ``rotational_inertia_scale`` * rho A h^2 per length.  That slows the stiff
     shear-rotation mode (omega^2 ~ k G A / J, the true PositionVerlet limit at the physical J)
     down to the axial one, so the time step is set by the axial wave h / sqrt(EA / rho A).
     Velocities and angular velocities are damped uniformly (AnalyticalLinearDamper), at about
     critical damping of the slowest (pendulum-like) mode.
  4. a gravity ramp: linear from 0 to alpha over ``ramp_time``, then held (quasi-static loading,
     no large overshoot from a suddenly applied load).

``ISSUE5_SETTINGS`` keeps the earlier, weak setup (first-node clamp, physical rotational inertia)
for comparison.  The tip error is measured against drod's continuum reference
(``drod.equilibrium(n, alpha)``: spectral collocation, ~1e-12 accurate).

Usage (from the repository root, pyelastica installed: extra `peers`):
    python tools/peers/pyelastica_scene.py                      # N = 25, 50, 100; 1 run each
    python tools/peers/pyelastica_scene.py --N 25 50 --repeats 3 --check-extensibility
Importable:  ``run_pyelastica(n, alpha, N, *, ...) -> dict``, ``reference_from_drod(n, alpha)``.

Runtime deps: pyelastica (numba), numpy, drod (for the reference).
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
from pathlib import Path
from typing import Callable, Optional

import numpy as np


# --------------------------------------------------------------------------------------------
# Parameters
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PyElasticaSettings:
    """Every setting, tolerance and bound of the PyElastica peer run (non-dimensional units).
    The defaults are the best settings of drod issue 13 (part 4)."""

    # "midpoint": element 0 centred on the clamp s = 0 (nodes 0 and 1 at (-h/2, 0), (h/2, 0) and
    # director 0 fixed; h = 1/(N - 1/2)): cell-centred clamp, second order (issue 13).
    # "first_node": node 0 at s = 0, h = 1/N, element 0 along its rest midpoint tangent
    # -pi n h and held there (issue 5's OneEndFixedBC): the clamp angle is off by O(h), first order.
    clamp: str = "midpoint"
    # Axial stiffness over bending stiffness; fixes the radius r = 2 sqrt(EI/EA) of the solid
    # circular section (EI = 1).  1e6 is the issue's value.  Its extensibility part of the tip
    # error is ~1.5e-4 at alpha = 100 (measured with --check-extensibility: EA x 4 moves the tip by
    # 1.09e-4 at N = 50, the error ~ 1/EA), above the discretisation part from N ~ 50 on (which is
    # ~5e-5 at N = 50, from EA/EI = 1.6e7 runs).  Larger EA costs sqrt(EA) in steps (the axial
    # wave sets dt).  None: issue 5's rule r = 0.015 sqrt(h) (EA/EI = 17778 N).
    ea_over_ei: Optional[float] = 1e6
    # Mass second moment of inertia per unit length, all three axes, = scale * rho A h^2 (None:
    # the physical rho I = rho A r^2 / 4, ~1e-4 .. 1e-2 of that).  Static equilibria do not
    # depend on it.  At the physical value the shear-rotation mode (omega^2 = 4 k G / (rho r^2),
    # omega ~ 5.7e5) limits dt to ~3e-6 independent of N; at scale = 1/12 (the inertia of a
    # slender bar of length h) its frequency equals the axial one (omega^2 ~ 4 EA / (rho A h^2)).
    # Chosen by the measured stability limit (--inertia-sweep, N = 50, n = 2, alpha = 100):
    # physical 3.46e-6, scale 1/48 9.76e-6, 1/12 1.77e-5, 1/4 2.03e-5, 1 2.04e-5: 1/4 is the
    # smallest scale on the axial-wave plateau (5.9x the physical dt); more buys nothing.
    rotational_inertia_scale: Optional[float] = 0.25
    # PyElastica's own default Poisson ratio (G = E / (2 (1 + nu)), shear stiffness
    # (27/28) G A); irrelevant for statics except through the (large) shear stiffness.
    poisson_ratio: float = 0.5
    # rho*A = 1: mass per unit length; g = alpha / line_density keeps the load alpha.
    line_density: float = 1.0
    # Linear ramp of gravity 0 -> alpha.  The slowest mode at alpha = 100 has omega1 ~ 10
    # (measured in issue 5: critical damping at gamma ~ 20), so 0.5 is ~5 relaxation times:
    # quasi-static, no overshoot beyond the rest-shape branch.
    ramp_time: float = 0.5
    # Uniform damping rate gamma [1/time] on v and omega (AnalyticalLinearDamper, uniform
    # protocol).  None -> 2 sqrt(max(alpha, 12.4)): ~critical for the slowest (pendulum-like,
    # omega ~ sqrt(alpha)) mode; 12.4 = 3.52^2 is the first clamped-free bending frequency^2 for
    # EI = rho A = 1.  Issue 5's sweep at N = 25 (gamma = 10, 20, 40, 80) settled fastest at 20.
    damping: Optional[float] = None
    # Static when |v_tip| < tip_speed_tol.  Residual distance to equilibrium ~ v / lambda with
    # the slowest decay rate lambda ~ 10, i.e. ~1e-7 (checked: at N = 50, tol 1e-8 moves the tip
    # by 1.0e-7 and costs 17 % more simulated time), two orders below the smallest tip error
    # measured here (2.2e-5).
    tip_speed_tol: float = 1e-6
    # Check the stop criterion every this many steps (100 steps ~ 1e-3 time units at our dt,
    # far below the relaxation time ~0.1; the check itself is negligible).
    check_every: int = 100
    # Hard cap on simulated time (settling takes ~1.5-2.5 time units at alpha = 100).
    max_time: float = 20.0
    # Fraction of the measured PositionVerlet stability limit used as the time step.
    dt_safety: float = 0.9
    # Bisection of the stability limit: short runs at full (unramped) gravity from the rest
    # shape, which excites every mode; beyond the limit Verlet's amplification per step is
    # >1.3 even 1 % above it, so 2000 steps turn round-off into O(1) blow-up.  10 geometric
    # bisections of a 16x bracket resolve the limit to 2^(4/1024) - 1 ~ 0.3 %.
    dt_search_steps: int = 2000
    dt_search_iters: int = 10
    # Speed above which a run is declared diverged (physical speeds are O(sqrt(alpha)) ~ 10).
    blowup_speed: float = 1e3
    # If a production run still diverges, retry with dt *= dt_retry_factor (at most dt_retries).
    dt_retry_factor: float = 0.8
    dt_retries: int = 3

    def __post_init__(self) -> None:
        for name in ("line_density", "tip_speed_tol", "max_time", "blowup_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in ("ea_over_ei", "rotational_inertia_scale", "damping"):
            v = getattr(self, name)
            if v is not None and not v > 0:
                raise ValueError(f"{name} must be > 0 or None, got {v!r}")
        if not 0 < self.dt_safety <= 1:
            raise ValueError(f"dt_safety must be in (0, 1], got {self.dt_safety!r}")
        if not 0 < self.dt_retry_factor < 1:
            raise ValueError(f"dt_retry_factor must be in (0, 1), got {self.dt_retry_factor!r}")
        if self.clamp not in ("midpoint", "first_node"):
            raise ValueError(f"clamp must be 'midpoint' or 'first_node', got {self.clamp!r}")
        if self.ramp_time < 0:
            raise ValueError(f"ramp_time must be >= 0, got {self.ramp_time!r}")
        if not -1 < self.poisson_ratio <= 0.5:
            raise ValueError(f"poisson_ratio must be in (-1, 0.5], got {self.poisson_ratio!r}")
        for name in ("check_every", "dt_search_steps", "dt_search_iters"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        if self.dt_retries < 0:
            raise ValueError(f"dt_retries must be >= 0, got {self.dt_retries!r}")

    def damping_for(self, alpha: float) -> float:
        return self.damping if self.damping is not None else 2.0 * np.sqrt(max(alpha, 12.4))

    def element_length(self, N: int) -> float:
        return 1.0 / (N - 0.5) if self.clamp == "midpoint" else 1.0 / N

    def radius(self, N: int) -> float:
        if self.ea_over_ei is None:
            return 0.015 * np.sqrt(1.0 / N)           # issue 5's rule
        return 2.0 * np.sqrt(1.0 / self.ea_over_ei)  # EA/EI = 4 / r^2 for a solid disc


# The issue-5 setup (tip error 3.6e-3 at N = 25 in 19.8 s), kept for comparison runs.
ISSUE5_SETTINGS = PyElasticaSettings(clamp="first_node", ea_over_ei=None,
                                     rotational_inertia_scale=None)


def _validate(n: int, alpha: float, N: int) -> None:
    if int(n) != n or n < 1:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    if not np.isfinite(alpha) or alpha < 0:
        raise ValueError(f"alpha must be finite and >= 0, got {alpha!r}")
    if int(N) != N or N < 4:
        raise ValueError(f"N must be an integer >= 4, got {N!r}")


# --------------------------------------------------------------------------------------------
# Reference: drod's continuum solver
# --------------------------------------------------------------------------------------------
def reference_from_drod(n: int, alpha: float) -> dict:
    """Tip, clamp curvature and the curve (x, y, theta') of drod's continuum reference
    ``drod.equilibrium(n, alpha)`` (the rest-shape branch), as plain data for ``run_pyelastica``."""
    import drod

    sol = drod.equilibrium(n, alpha)
    return dict(tip_x=float(sol.tip_x), tip_y=float(sol.tip_y),
                clamp_curvature=float(sol.clamp_curvature), x=sol.x, y=sol.y,
                curvature=sol.curvature, source="drod.equilibrium")


# --------------------------------------------------------------------------------------------
# PyElastica scene
# --------------------------------------------------------------------------------------------
def _import_elastica():
    import elastica as ea
    from elastica.timestepper.symplectic_steppers import PositionVerlet
    return ea, PositionVerlet


def rest_geometry(n: int, N: int, settings: PyElasticaSettings):
    """(h, element tangent angles theta_j, node positions (3, N+1), node arclengths s_i).

    The rest shape is the discrete circle: N straight elements of length h, element j along the
    continuum rest tangent at its midpoint s_j, theta_j = -2 pi n s_j, so consecutive elements
    turn by -2 pi n h and the discrete rest curvature (turn per Voronoi length h) is exactly
    kappa0.  "midpoint": s_j = j h (element 0 centred on the clamp, node 0 at s = -h/2);
    "first_node": s_j = (j + 1/2) h (node 0 at the clamp)."""
    h = settings.element_length(N)
    s_elem = h * (np.arange(N) + (0.0 if settings.clamp == "midpoint" else 0.5))
    theta = -2.0 * np.pi * n * s_elem
    s_node = np.concatenate([[s_elem[0] - h / 2], s_elem + h / 2])
    pos = np.zeros((3, N + 1))
    pos[0, 0] = s_node[0]                    # midpoint clamp: node 0 at (-h/2, 0) (theta_0 = 0)
    pos[0, 1:] = pos[0, 0] + np.cumsum(np.cos(theta)) * h
    pos[1, 1:] = np.cumsum(np.sin(theta)) * h
    return h, theta, pos, s_node


def material(N: int, settings: PyElasticaSettings) -> dict:
    h = settings.element_length(N)
    r = settings.radius(N)
    E = 4.0 / (np.pi * r ** 4)                        # EI = E pi r^4 / 4 = 1
    G = E / (2.0 * (1.0 + settings.poisson_ratio))
    rho = settings.line_density / (np.pi * r ** 2)     # rho A = line_density
    j_phys = settings.line_density * r ** 2 / 4        # rho I per length, about d1 (and d2)
    j_len = (j_phys if settings.rotational_inertia_scale is None
             else settings.rotational_inertia_scale * settings.line_density * h ** 2)
    return dict(h=h, radius=r, youngs_modulus=E, shear_modulus=G, density=rho,
                EI=E * np.pi * r ** 4 / 4, EA=E * np.pi * r ** 2,
                shear_stiffness=27.0 / 28.0 * G * np.pi * r ** 2,
                rotational_inertia_per_length=j_len,
                rotational_inertia_inflation=j_len / j_phys)


def build_scene(n: int, alpha: float, N: int, *, dt: float, settings: PyElasticaSettings,
                ramp_time: Optional[float] = None):
    """Return (simulator, rod, stepper, material dict).  Positions shape (3, N+1), directors
    (3, 3, N); rest shape ``rest_geometry``; rest_kappa is taken from PyElastica's own strain of
    that configuration, so the rest shape is stress-free in PyElastica's discretisation."""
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

    h, theta, pos, _ = rest_geometry(n, N, settings)
    D = np.zeros((3, 3, N))          # rows d1, d2, d3; d1 = e_z (out of plane), d3 = tangent
    D[0, 2, :] = 1.0
    D[1, 0, :] = np.sin(theta); D[1, 1, :] = -np.cos(theta)   # d2 = d3 x d1
    D[2, 0, :] = np.cos(theta); D[2, 1, :] = np.sin(theta)

    mat = material(N, settings)
    rod = ea.CosseratRod.straight_rod(
        N, pos[:, 0].copy(), np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]), N * h,
        mat["radius"], mat["density"], youngs_modulus=mat["youngs_modulus"],
        shear_modulus=mat["shear_modulus"], position=pos, directors=D)
    rod.rest_kappa[:] = rod.kappa                      # stress-free discrete circle
    if settings.rotational_inertia_scale is not None:
        f = mat["rotational_inertia_inflation"]        # same factor on all three axes
        rod.mass_second_moment_of_inertia[:] *= f
        rod.inv_mass_second_moment_of_inertia[:] /= f

    sim = _Sim()
    sim.append(rod)
    if settings.clamp == "midpoint":
        # element 0 held rigid with its midpoint on the origin: nodes 0, 1 and director 0 fixed
        sim.constrain(rod).using(ea.GeneralConstraint, constrained_position_idx=(0, 1),
                                 constrained_director_idx=(0,))
    else:
        sim.constrain(rod).using(ea.OneEndFixedBC, constrained_position_idx=(0,),
                                 constrained_director_idx=(0,))
    sim.add_forcing_to(rod).using(
        _RampedGravity, g=alpha / settings.line_density,
        t_ramp=settings.ramp_time if ramp_time is None else ramp_time)
    gamma = settings.damping_for(alpha)
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=gamma,
                          time_step=dt)
    sim.finalize()
    mat["damping"] = gamma
    return sim, rod, PositionVerlet(), mat


def dt_estimate(N: int, *, settings: PyElasticaSettings) -> float:
    """Rough Verlet limit 2 / omega_max, omega_max^2 = omega_axial^2 + omega_shear^2 with
    omega_axial = 2 sqrt(EA / rhoA) / h and omega_shear = sqrt(k G A / J) (rotation of an
    element against its shear spring, J per length); only a starting bracket for the bisection."""
    m = material(N, settings)
    w_ax = 2.0 * np.sqrt(m["EA"] / settings.line_density) / m["h"]
    w_sh = np.sqrt(m["shear_stiffness"] / m["rotational_inertia_per_length"])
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
    """Bisect the largest stable PositionVerlet dt (relative resolution 16^(2^-iters) - 1).
    Returns dict(dt_limit, dt_unstable, dt_estimate, seconds, cpu_seconds)."""
    _validate(n, alpha, N)
    t0, c0 = time.perf_counter(), time.process_time()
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
                seconds=time.perf_counter() - t0, cpu_seconds=time.process_time() - c0)


_WARM = False


def warm_up() -> float:
    """Trigger numba JIT compilation (cached on disk) so it is not charged to timed runs."""
    global _WARM
    t0 = time.perf_counter()
    if not _WARM:
        for s in (PyElasticaSettings(), ISSUE5_SETTINGS):   # both constraint classes
            sim, rod, stepper, _ = build_scene(2, 1.0, 8, dt=1e-7, settings=s)
            t = np.float64(0.0)
            for _ in range(10):
                t = stepper.step(sim, t, np.float64(1e-7))
        _WARM = True
    return time.perf_counter() - t0


def run_pyelastica(n: int, alpha: float, N: int, *, dt: Optional[float] = None,
                   settings: PyElasticaSettings = PyElasticaSettings(),
                   reference: Optional[dict] = None,
                   observer: Optional[Callable[[str, dict], None]] = None) -> dict:
    """Relax the PyElastica scene to its static state under gravity alpha.

    n: windings; alpha: load; N: number of elements (nodes N+1).  dt: time step; None -> measure
    the Verlet stability limit (``stability_limit_dt``, timed separately as ``dt_search``) and
    use settings.dt_safety of it.  reference: output of ``reference_from_drod`` (None ->
    computed).  observer(event, info): optional progress callback; nothing is printed.

    Returns a dict: status ('static' | 'max_time' | 'diverged'), success, message, tip_x, tip_y
    (node N, length units), tip_error (Euclidean vs reference), shape_error (max distance of the
    nodes at s >= 0 from the reference curve at their rest arclength), clamp_curvature_first
    (kappa at the first interior node and its arclength) with the reference there, wall_s /
    cpu_s (build + finalize + stepping, JIT and dt search excluded), loop_s / loop_cpu_s
    (stepping only), steps, sim_time, dt, material, planarity, max_axial_strain, settings.
    """
    _validate(n, alpha, N)
    notify = observer if observer is not None else (lambda e, i: None)
    warm_up()
    if reference is None:
        reference = reference_from_drod(int(n), float(alpha))
    dt_info = None
    if dt is None:
        dt_info = stability_limit_dt(n, alpha, N, settings=settings)
        dt = settings.dt_safety * dt_info["dt_limit"]
        notify("dt", dt_info)
    elif not dt > 0:
        raise ValueError(f"dt must be > 0, got {dt!r}")

    retries = 0
    while True:
        t0, c0 = time.perf_counter(), time.process_time()
        sim, rod, stepper, mat = build_scene(n, alpha, N, dt=dt, settings=settings)
        t = np.float64(0.0)
        dtn = np.float64(dt)
        k = 0
        status = "max_time"
        v_tip = np.nan
        t1, c1 = time.perf_counter(), time.process_time()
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
        t2, c2 = time.perf_counter(), time.process_time()
        if status != "diverged" or retries >= settings.dt_retries:
            break
        retries += 1
        notify("retry", dict(dt=dt, t=float(t)))
        dt *= settings.dt_retry_factor

    x = rod.position_collection
    tip = x[:2, -1].copy()
    ref_tip = np.array([reference["tip_x"], reference["tip_y"]])
    _, _, _, s_node = rest_geometry(n, N, settings)
    on = s_node >= 0.0                   # midpoint clamp: node 0 (s = -h/2) is the clamp's stub
    shape_err = float(np.max(np.hypot(x[0, on] - reference["x"](s_node[on]),
                                      x[1, on] - reference["y"](s_node[on]))))
    kappa = rod.kappa[0]                 # bending about d1 = e_z, equals theta' at interior nodes
    s_k1 = float(s_node[1])
    out = dict(
        n=int(n), alpha=float(alpha), N=int(N), status=status, success=status == "static",
        message={"static": f"tip speed < {settings.tip_speed_tol:g} at t = {float(t):.4g}",
                 "max_time": f"not static by max_time = {settings.max_time:g}",
                 "diverged": f"diverged at t = {float(t):.4g} (dt = {dt:.3g})"}[status],
        tip_x=float(tip[0]), tip_y=float(tip[1]),
        tip_error=float(np.hypot(*(tip - ref_tip))), shape_error=shape_err,
        ref_tip_x=float(ref_tip[0]), ref_tip_y=float(ref_tip[1]),
        clamp_curvature_first=dict(s=s_k1, kappa=float(kappa[0]),
                                   reference=float(reference["curvature"](s_k1))),
        ref_clamp_curvature=float(reference["clamp_curvature"]),
        wall_s=t2 - t0, cpu_s=c2 - c0, loop_s=t2 - t1, loop_cpu_s=c2 - c1, build_s=t1 - t0,
        loadavg_1min_after=os.getloadavg()[0],
        steps=k, sim_time=float(t), dt=float(dt), dt_retries=retries,
        dt_search=dt_info, final_tip_speed=float(v_tip),
        material={kk: float(vv) for kk, vv in mat.items()},
        planarity=dict(max_abs_z=float(np.abs(x[2]).max()),
                       max_abs_vz=float(np.abs(rod.velocity_collection[2]).max()),
                       max_abs_omega_inplane=float(np.abs(rod.omega_collection[1:]).max())),
        max_axial_strain=float(np.abs(rod.lengths / rod.rest_lengths - 1).max()),
        settings=dataclasses.asdict(settings),
    )
    notify("done", out)
    return out


def check_rest_shape(n: int, N: int, *, settings: PyElasticaSettings = PyElasticaSettings(),
                     steps: int = 2000) -> dict:
    """alpha = 0: the rod must stay at its (discrete) rest circle.  Reports the motion over
    ``steps`` steps at the alpha = 0 stability limit (should be round-off) and the distance of
    the nodes at s >= 0 from the analytic circle x = sin(2 pi n s)/(2 pi n),
    y = (cos(2 pi n s) - 1)/(2 pi n) (O(h^2): chords of length h on a slightly larger circle)."""
    _validate(n, 0.0, N)
    dt = settings.dt_safety * stability_limit_dt(n, 0.0, N, settings=settings)["dt_limit"]
    sim, rod, stepper, _ = build_scene(n, 0.0, N, dt=dt, settings=settings)
    x0 = rod.position_collection.copy()
    t = np.float64(0.0)
    for _ in range(steps):
        t = stepper.step(sim, t, np.float64(dt))
    x = rod.position_collection
    _, _, _, s = rest_geometry(n, N, settings)
    on = s >= 0
    w = 2 * np.pi * n
    circ = np.vstack([np.sin(w * s) / w, (np.cos(w * s) - 1) / w])
    return dict(N=N, steps=steps, sim_time=float(t),
                max_motion=float(np.abs(x - x0).max()),
                max_dist_to_analytic_circle=float(np.abs(x[:2, on] - circ[:, on]).max()),
                max_abs_z=float(np.abs(x[2]).max()))


def inertia_sweep(n: int, alpha: float, N: int, scales, *,
                  settings: PyElasticaSettings = PyElasticaSettings()) -> list:
    """Measured Verlet stability limit vs rotational_inertia_scale (None = physical inertia)."""
    rows = []
    for sc in scales:
        s = dataclasses.replace(settings, rotational_inertia_scale=sc)
        d = stability_limit_dt(n, alpha, N, settings=s)
        rows.append(dict(rotational_inertia_scale=sc, **d,
                         inflation=material(N, s)["rotational_inertia_inflation"]))
    return rows


# --------------------------------------------------------------------------------------------
# Benchmark driver
# --------------------------------------------------------------------------------------------
def machine_info() -> dict:
    import elastica
    return dict(platform=platform.platform(), python=platform.python_version(),
                loadavg_at_start=os.getloadavg(), cpu_count=os.cpu_count(),
                processor=platform.processor(),
                pyelastica=getattr(elastica, "__version__", "1.0.0"), numpy=np.__version__)


def sweep(n: int, alpha: float, Ns, *, repeats: int = 1, max_single_run_s: float = 180.0,
          settings: PyElasticaSettings = PyElasticaSettings(), reference: Optional[dict] = None,
          log: Callable[[str], None] = print) -> list:
    """One row per N: first run measures dt (bisection, reported separately), repeats reuse it.
    Times: median over the repeats (CPU = time.process_time, wall = perf_counter)."""
    if reference is None:
        reference = reference_from_drod(n, alpha)
    rows = []
    for N in Ns:
        runs = []
        for rep in range(repeats):
            r = run_pyelastica(n, alpha, N, dt=None if rep == 0 else runs[0]["dt"],
                               settings=settings, reference=reference)
            runs.append(r)
            if r["wall_s"] > max_single_run_s:
                break
        first = runs[0]
        row = {k: v for k, v in first.items()
               if k not in ("wall_s", "cpu_s", "loop_s", "loop_cpu_s", "build_s",
                            "loadavg_1min_after")}
        row.update(walls=[r["wall_s"] for r in runs], cpus=[r["cpu_s"] for r in runs],
                   wall_s=statistics.median(r["wall_s"] for r in runs),
                   cpu_s=statistics.median(r["cpu_s"] for r in runs),
                   loop_cpu_s=statistics.median(r["loop_cpu_s"] for r in runs),
                   loadavg_1min=[r["loadavg_1min_after"] for r in runs], repeats=len(runs),
                   deterministic_across_repeats=all(r["tip_x"] == first["tip_x"] and
                                                    r["tip_y"] == first["tip_y"] for r in runs))
        rows.append(row)
        ds = first["dt_search"]
        log(f"  pyelastica N={N:4d} {first['status']}: tip err {first['tip_error']:.3e} "
            f"(shape {first['shape_error']:.2e}) CPU {row['cpu_s']:.2f} s wall "
            f"{row['wall_s']:.2f} s ({len(runs)} run(s)), {first['steps']} steps dt "
            f"{first['dt']:.3e} (limit {ds['dt_limit']:.3e}, search {ds['cpu_seconds']:.1f} s "
            f"CPU), T = {first['sim_time']:.3f}, load {os.getloadavg()[0]:.1f}")
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=2)
    p.add_argument("--alpha", type=float, default=100.0)
    p.add_argument("--N", type=int, nargs="+", default=[25, 50, 100])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--max-single-run-s", type=float, default=180.0,
                   help="after the first run, do not repeat an N whose run took longer")
    p.add_argument("--issue5", action="store_true", help="use ISSUE5_SETTINGS (weak setup)")
    p.add_argument("--check-extensibility", action="store_true",
                   help="also rerun N=50 with EA/EI x 4 to measure the extensibility error")
    p.add_argument("--inertia-sweep", action="store_true",
                   help="measure the Verlet dt limit vs rotational_inertia_scale at N = 50")
    p.add_argument("--out", type=Path, default=None, help="write the results as JSON here")
    a = p.parse_args(argv)

    settings = ISSUE5_SETTINGS if a.issue5 else PyElasticaSettings()
    info = machine_info()
    jit_s = warm_up()
    ref = reference_from_drod(a.n, a.alpha)
    print(f"machine: {info}")
    print(f"reference (drod.equilibrium): tip = ({ref['tip_x']:.15f}, {ref['tip_y']:.15f}), "
          f"theta'(0) = {ref['clamp_curvature']:.12f}")
    rest = check_rest_shape(a.n, 50, settings=settings)
    print(f"alpha = 0 check (N=50): {rest}")
    sweep_rows = None
    if a.inertia_sweep:
        sweep_rows = inertia_sweep(a.n, a.alpha, 50, [None, 1 / 48, 1 / 12, 0.25, 1.0],
                                   settings=settings)
        for r in sweep_rows:
            print(f"  inertia scale {r['rotational_inertia_scale']}: inflation "
                  f"{r['inflation']:.3g}, dt limit {r['dt_limit']:.3e} (estimate "
                  f"{r['dt_estimate']:.3e})")
    rows = sweep(a.n, a.alpha, a.N, repeats=a.repeats, max_single_run_s=a.max_single_run_s,
                 settings=settings, reference=ref)
    ext = None
    if a.check_extensibility and settings.ea_over_ei is not None:
        stiff = dataclasses.replace(settings, ea_over_ei=4 * settings.ea_over_ei)
        base = next((r for r in rows if r["N"] == 50), None) or run_pyelastica(
            a.n, a.alpha, 50, settings=settings, reference=ref)
        four = run_pyelastica(a.n, a.alpha, 50, settings=stiff, reference=ref)
        d = float(np.hypot(base["tip_x"] - four["tip_x"], base["tip_y"] - four["tip_y"]))
        # error ~ 1/EA: the EA-part of the base error is (4/3) of the EA -> 4 EA change
        ext = dict(N=50, ea_over_ei=settings.ea_over_ei, tip_change_ea_x4=d,
                   extensibility_error_estimate=4.0 / 3.0 * d, tip_error_base=base["tip_error"],
                   tip_error_ea_x4=four["tip_error"], cpu_ea_x4_s=four["cpu_s"])
        print(f"extensibility check: {ext}")
    if len(rows) >= 2:
        hs = np.array([1.0 / r["N"] for r in rows]); es = np.array([r["tip_error"] for r in rows])
        print(f"fitted tip-error order {np.polyfit(np.log(hs), np.log(es), 1)[0]:.2f}")
    if a.out is not None:
        ref_out = {k: v for k, v in ref.items() if not callable(v)}
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps(dict(
            tool="tools/peers/pyelastica_scene.py", machine=info, n=a.n, alpha=a.alpha,
            reference=ref_out, jit_warmup_s=jit_s, rest_shape_check=rest,
            inertia_sweep=sweep_rows, extensibility_check=ext,
            settings=dataclasses.asdict(settings), runs=rows), indent=1, default=float))
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
