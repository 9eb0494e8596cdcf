"""Equilibria of the edge-angle discrete elastic rod by dynamic relaxation in Warp CPU kernels.

The static problem grad E(phi) = 0 (drod/model.py, eq. (3)) is solved as the steady state of damped
fictitious dynamics M phi'' = -grad E - c M phi' integrated by leapfrog inside one Warp kernel launch
(drod/der/kernels.py, ``relax_kernel``), one rod per thread, a whole batch of rods per launch.

Numerics (all nondimensional; pseudo-time has no physical meaning):
  * fictitious masses M_j = Gershgorin bound of row j of the tridiagonal Hessian for ANY phi
    (bending rows 4/h, 2/h at the tip, plus |alpha| h W_j), so every eigenvalue of M^-1 H lies in
    [-1, 1] and leapfrog is stable for dt < 2; the automatic step is dt = dt_factor * 2.
  * "viscous": drag c = 2 * damping * sqrt(lam), lam = lowest eigenvalue of M^-1 H at the start
    state (critical damping of the slowest mode when damping = 1). With lam ~ (pi/2)^2 h^2/4 the
    slowest mode decays at rate ~ h: O(N) steps, not O(N^2), because the edge-angle Hessian's
    condition number is O(N^2).
  * "kinetic": undamped leapfrog, velocities zeroed at every kinetic-energy peak, with phi moved
    back half a drift to the peak estimate (without this correction it blows up at dt near 2).
  * convergence: residual r = max(||H^-1 g||_inf, ||dt v||_inf) [rad] below ``tol``. The Newton step
    H^-1 g (Thomas solve in the kernel) estimates the distance of the current angles to the
    equilibrium; unlike max |g_j| it needs no force scale and means the same thing at every N. If H
    is not positive definite at a check, ||M^-1 g||_inf / lam is used instead (see kernels).
  * divergence: non-finite energy, or E + KE above E_0 + divergence_factor (|E_0| + kappa0^2/2 +
    |alpha|). Damped dynamics does not raise E + KE beyond O(dt^2) leapfrog fluctuations, so this
    only trips on instability.

Tridiagonally preconditioned methods (drod/der/kernels.py, ``newton_relax_kernel``; one Thomas sweep per
step, O(N), inside the same one-rod-per-thread kernel):
  * "preconditioned": pseudo-dynamics in the metric of P = H + E, a modified LDL^T of the Hessian
    whose pivots are floored at pivot_floor * (pi/2)^2 h (P = H on every stable state not within
    ~1e-7 of a fold; P positive definite always). v <- momentum v - P^-1 g, phi <- phi + v, and any
    step that raises the energy is rejected: restart (v = 0) and halve the descent step -P^-1 g.
    The energy therefore never increases (to float64 rounding), and because P > 0 keeps the inertia
    of H in P^-1 H a saddle stays repelling: it converges to minima only (tests/test_fast.py starts
    it 1e-6 rad from a saddle). ~7-16 steps at every N instead of ~25 N; status "stalled" if no
    energy-decreasing step exists along -P^-1 g (rounding floor).
  * "newton": phi <- phi - H^-1 g, plain LDL^T, steps capped at newton_max_step rad, no energy test:
    the practical limit of speed. It converges to WHICHEVER equilibrium is near, unstable ones
    included; then ``RelaxResult.stable`` is False and the message says "UNSTABLE". Far from an
    equilibrium it may wander or diverge (see tools/bench_pareto.py's loop table).
  For both the convergence test runs every step: max(||P^-1 g||_inf, ||momentum v||_inf) < tol
  (the next step's size; P^-1 g = H^-1 g, the Newton step, wherever P = H).

Every result also carries, computed in the kernel at the end state, the Hessian's inertia (its
``stable`` flag: every LDL^T pivot > 0, drod's one definition), the lowest eigenvalue of H/h and
the branch tangent dphi/dalpha that a ramp's predictor needs. This module never imports Warp: the
kernel layer owns every launch, workspace and status code (drod/der/kernels.py the kernels,
drod/der/launch.py the host side).
"""

from __future__ import annotations

import concurrent.futures
import functools
import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from drod.der import launch as K
from drod.der.model import (
    RodModel,
    check_resolution,
    hessian,
    nodes,
    rest_angles,
    shape_observables,
)
from drod.quantities import check_alpha, check_int, check_n, check_real, check_segments
from drod.status import check_status

__all__ = ["RelaxParams", "RelaxResult", "RodProblem", "relax", "relax_batch", "METHODS", "FollowParams",
           "FollowResult", "follow_batch"]

# FIRE was tried too and dropped: with dt capped at the stability bound its mixing gives no
# acceleration here and it needed O(N^2) steps (820k steps at N = 400 versus 7k for "viscous").
METHODS = tuple(K.METHOD_NAMES)
TRIDIAGONAL_METHODS = K.TRIDIAGONAL_METHODS

# Leapfrog on M^-1 H with spectrum in [-1, 1] (Gershgorin masses) is stable for dt < 2.
STABILITY_DT = 2.0


def _positive(name, value, *, integer=False, allow_none=False):
    """A positive real (or integer >= 1): drod.quantities' one validation pattern."""
    if integer:
        check_int(name, value, low=1, allow_none=allow_none)
    else:
        check_real(name, value, low=0.0, allow_none=allow_none)


@dataclass(frozen=True)
class RelaxParams:
    """Numerics of the dynamic relaxation (validated, immutable)."""

    # Relaxation scheme: "preconditioned" (the default: damped pseudo-dynamics in the metric of the
    # positive-definite-modified banded Hessian, energy never rises, 6-12 steps per equilibrium at
    # any N, the same equilibria and jumps as the explicit schemes; results/pareto/summary.md),
    # "viscous" and "kinetic" (explicit damped leapfrog, ~25 N and ~15 N steps;
    # results/relax/bench.md), or "newton" (as fast, but may converge to an unstable equilibrium).
    method: str = "preconditioned"
    # Absolute pseudo-time step; None = automatic dt_factor * 2 (the Gershgorin stability bound).
    dt: float | None = None
    # Fraction of the stability bound: 0.9 leaves a 10 % margin for the Gershgorin bound being
    # nearly attained by the highest bending mode (its M^-1 H eigenvalue is 1 - O(h^2)).
    dt_factor: float = 0.9
    # Multiple of critical damping of the slowest mode for "viscous": 1 = critical (fastest decay of
    # that mode; a larger value overdamps it, a smaller one makes it ring).
    damping: float = 1.0
    # Residual tolerance [rad] on max(||H^-1 g||_inf, ||dt v||_inf). The float64 floor of the Newton
    # step is ~1e-15 rad at N = 25..400 (n = 2, alpha = 100; results/relax/bench.md), and the O(h^2)
    # discretisation error is >= 1e-6 rad at N = 400: 1e-10 is reached at every N with a wide margin
    # and is 1e4 below the finest discretisation error.
    tol: float = 1e-10
    # Hard cap on pseudo-time steps per rod: the slowest viscous case of the benchmark (N = 400)
    # needs ~1e4 steps, kinetic damping a few times more; 10^6 only bites on stalls.
    max_iterations: int = 1_000_000
    # Steps between residual/divergence checks: a check costs about one step (Thomas solve + energy),
    # so 10 keeps the overhead ~10 % while overshooting convergence by at most 10 steps.
    check_interval: int = 10
    # E + KE rising above E_0 by this many energy scales means blow-up (damped dynamics cannot do it).
    divergence_factor: float = 1.0
    # --- "preconditioned" / "newton" only (drod.der.kernels.newton_relax_kernel) ---
    # Heavy-ball coefficient of the preconditioned pseudo-dynamics v <- momentum v - P^-1 g; in [0, 1).
    # 0 = the overdamped limit (gradient flow in the metric P, unit step): where P = H that is the
    # Newton step, quadratic at the end, and any momentum only adds a linear tail. Measured, n = 2 from
    # rest, N = 100 / 400: alpha = 100: 7 / 7 steps at 0, 10 / 10 at 0.3 and 0.6; alpha = 175 (near
    # the fold): 12 / 11 at 0, 23 / 43 at 0.3, 29 / 24 at 0.6. Kept for snaps through flat regions.
    momentum: float = 0.0
    # Pivot floor of the modified LDL^T preconditioner, relative to the lowest bending eigenvalue
    # (pi/2)^2 h of H: pivots below it are raised to max(|pivot|, floor). Small, so that P = H for every
    # stable state except within ~1e-7 (relative, pivot ~ sqrt(alpha_f - alpha)) of a fold; large
    # enough that a modified pivot cannot make P^-1 g overflow.
    pivot_floor: float = 1e-2
    # Halvings of a rejected (energy-raising) step before giving up ("stalled"): 2^-40 ~ 1e-12 of a
    # step, below which the energy change is under float64 rounding anyway.
    max_backtracks: int = 40
    # Newton only: largest edge-angle change [rad] of one Newton step (a crude trust region; a full
    # Newton step from a far start can be many radians). 1 rad keeps cos/sin far from linear-model
    # breakdown yet lets the rest-shape start reach alpha = 100 in a handful of steps.
    newton_max_step: float = 1.0

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {sorted(METHODS)}, got {self.method!r}")
        _positive("dt", self.dt, allow_none=True)
        _positive("dt_factor", self.dt_factor)
        _positive("damping", self.damping)
        _positive("tol", self.tol)
        _positive("max_iterations", self.max_iterations, integer=True)
        _positive("check_interval", self.check_interval, integer=True)
        _positive("divergence_factor", self.divergence_factor)
        check_real("momentum", self.momentum, low=0.0, low_open=False, high=1.0)
        _positive("pivot_floor", self.pivot_floor)
        _positive("max_backtracks", self.max_backtracks, integer=True)
        _positive("newton_max_step", self.newton_max_step)
        check_int("max_iterations", self.max_iterations, high=2**31 - 1)  # a 32-bit integer in the kernel

    @property
    def time_step(self) -> float:
        """The pseudo-time step actually used."""
        return float(self.dt) if self.dt is not None else self.dt_factor * STABILITY_DT


_DEFAULT_PARAMS = RelaxParams()


@dataclass(frozen=True)
class RodProblem:
    """One rod to relax: ``n`` windings, load ``alpha``, ``segments`` edges, optional start angles
    (N,). A rod too coarse for its n or alpha (drod.der.model.check_resolution) is refused unless
    ``allow_coarse``. ``eigenvalue`` = False skips the end state's lowest Hessian eigenvalue (a
    bisection costing about as much as the relaxation itself; ``min_eigenvalue`` is then NaN, while
    ``stable`` still comes from the Hessian's inertia)."""

    n: float
    alpha: float
    segments: int
    phi0: np.ndarray | None = None
    allow_coarse: bool = False
    eigenvalue: bool = True

    def __post_init__(self):
        model = _model(check_n(self.n), check_segments(self.segments))  # validated, cached per (n, N)
        check_alpha(self.alpha)
        if not self.allow_coarse:
            check_resolution(model.n, model.segments, float(self.alpha))
        if self.phi0 is not None:
            model.state(self.phi0)  # validates shape and finiteness


@dataclass
class RelaxResult:
    """Outcome of one relaxation. Only ``status == "converged"`` (``success``) is an equilibrium;
    ``status`` is one of drod.status.RELAX ("converged", "max_iterations", "diverged", "stalled"),
    ``message`` says it in one sentence; ``converged`` is ``success`` (the older name).

    phi (N,) [rad], nodes (N+1, 2) [L]; observables (see drod.model.observables) are NaN when
    diverged. ``wall_s`` is the wall time of the kernel launch that relaxed this rod (shared by a
    batch); ``iterations`` counts pseudo-time steps; ``residual`` [rad] is the last convergence
    measure; ``energy``/``kinetic_energy`` [K/L] at the end; ``stable`` = Hessian positive definite
    (``morse_index`` = number of eigenvalues <= 0 is 0, computed in the kernel); ``min_eigenvalue``
    the lowest eigenvalue of H/h and ``tangent`` (N,) the branch tangent dphi/dalpha at the end
    state (NaN where H is singular). For "preconditioned"/"newton" ``dt`` is NaN (unit steps in
    the metric P), ``kinetic_energy`` is that of the last step v with the Gershgorin masses, and
    ``energy_trace`` (K,) holds the energies after the first K steps when requested (else None).
    """

    status: str
    converged: bool
    iterations: int
    residual: float
    energy: float
    kinetic_energy: float
    wall_s: float
    phi: np.ndarray
    nodes: np.ndarray
    clamp_curvature: float
    tip_x: float
    tip_y: float
    tip_angle: float
    hamiltonian_spread: float
    n: float
    alpha: float
    segments: int
    method: str
    stable: bool = False
    message: str = ""
    dt: float = float("nan")
    energy_trace: np.ndarray | None = None
    morse_index: int = -1
    min_eigenvalue: float = float("nan")
    tangent: np.ndarray | None = field(default=None, repr=False)

    @property
    def success(self) -> bool:
        return self.status == "converged"

    def as_dict(self) -> dict:
        """JSON-ready scalars (no arrays)."""
        keys = (
            "status converged iterations residual energy kinetic_energy wall_s clamp_curvature tip_x tip_y "
            "tip_angle hamiltonian_spread n alpha segments method stable message dt morse_index min_eigenvalue"
        ).split()
        return {k: getattr(self, k) for k in keys}


def _scaled_min_eigenvalue(model: RodModel, phi: np.ndarray, alpha: float, mass: np.ndarray) -> float:
    """Lowest eigenvalue of M^-1 H (= of M^-1/2 H M^-1/2, symmetric tridiagonal) at ``phi``."""
    diag, off = hessian(model, phi, alpha)
    r = 1.0 / np.sqrt(mass)
    # 1e-3 relative: the drag 2 sqrt(lam) then sits within 0.05 % of critical, far inside the
    # accuracy that matters for the decay rate, at half the bisection cost of full precision
    return K.min_eigenvalue(diag * r * r, off * r[:-1] * r[1:], rtol=1e-3)


def _lam_estimate(model: RodModel, phi: np.ndarray, alpha: float, mass: np.ndarray) -> float:
    lam = _scaled_min_eigenvalue(model, phi, alpha, mass)
    if not lam > 0.0:
        # Start state not a minimum: use the (phi-independent) bending-only lowest mode instead.
        lam = _scaled_min_eigenvalue(model, phi, 0.0, mass)
    return lam


@functools.lru_cache(maxsize=64)
def _model(n: float, segments: int) -> RodModel:
    """RodModel per (n, N), built once: its arrays are read-only, so sharing is safe."""
    return RodModel(n, segments)


@functools.lru_cache(maxsize=64)
def _settings(params: "RelaxParams") -> K.KernelSettings:
    return K.KernelSettings(
        method=params.method, tol=float(params.tol), max_iterations=int(params.max_iterations),
        check_interval=int(params.check_interval), divergence_factor=float(params.divergence_factor),
        momentum=float(params.momentum), pivot_floor=float(params.pivot_floor),
        max_backtracks=int(params.max_backtracks), newton_max_step=float(params.newton_max_step))


def _check_problems(problems) -> list:
    """``problems`` as a non-empty list of RodProblem (ValueError otherwise)."""
    problems = list(problems)
    if not problems:
        raise ValueError("problems must not be empty")
    for p in problems:
        if not isinstance(p, RodProblem):
            raise ValueError(f"problems must be RodProblem instances, got {type(p).__name__}")
    return problems


def relax_batch(
    problems: Sequence[RodProblem], *, params: RelaxParams | None = None, threads: int = 1, energy_trace: int = 0
) -> list[RelaxResult]:
    """Relax independent rods (any mix of n, alpha, N) in ONE kernel launch, one rod per thread.

    Each rod's arithmetic is independent of the others, so the results are bit-identical to relaxing
    the rods one by one. Returns one :class:`RelaxResult` per problem, in order.

    ``threads`` > 1 splits the batch into that many contiguous chunks launched from Python threads
    (Warp's CPU launch is a ctypes call, which releases the GIL, so the chunks run on separate cores);
    the results are identical to ``threads = 1``, ``wall_s`` is then the wall time of all chunks.
    ``energy_trace`` = K > 0 ("preconditioned"/"newton" only) records the energy after each of the
    first K steps in ``RelaxResult.energy_trace`` (K,) (NaN past the last step).
    """
    params = _DEFAULT_PARAMS if params is None else params
    if not isinstance(params, RelaxParams):
        raise ValueError("params must be a RelaxParams")
    problems = _check_problems(problems)
    check_int("threads", threads)
    check_int("energy_trace", energy_trace, low=0)
    if energy_trace and params.method not in TRIDIAGONAL_METHODS:
        raise ValueError(f"energy_trace is only recorded by methods {list(TRIDIAGONAL_METHODS)}")
    threads = min(int(threads), len(problems))
    if threads == 1:
        return _relax_chunk(problems, params, int(energy_trace))
    _relax_chunk(problems[:1], params, 0)  # compile/load before the threads start
    bounds = np.linspace(0, len(problems), threads + 1).round().astype(int)
    chunks = [problems[bounds[i] : bounds[i + 1]] for i in range(threads)]
    t0 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(max_workers=threads) as pool:
        parts = list(pool.map(lambda c: _relax_chunk(c, params, int(energy_trace)), chunks))
    wall = time.perf_counter() - t0
    out = [r for part in parts for r in part]
    for r in out:
        r.wall_s = wall
    return out


def _relax_chunk(problems: list, params: RelaxParams, trace_len: int) -> list[RelaxResult]:
    models = [_model(float(p.n), int(p.segments)) for p in problems]
    tridiagonal = params.method in TRIDIAGONAL_METHODS
    dt = params.time_step
    phi0 = [rest_angles(m) if p.phi0 is None else np.asarray(p.phi0, dtype=np.float64) for p, m in zip(problems, models)]
    mass = [m.gershgorin(p.alpha) for p, m in zip(problems, models)]
    B = len(problems)
    lam = np.ones(B)
    damping = np.zeros(B)
    if not tridiagonal:
        # the lowest-mode estimate drives the viscous drag and the residual's indefinite fallback
        for b, (p, m) in enumerate(zip(problems, models)):
            lam[b] = _lam_estimate(m, phi0[b], float(p.alpha), mass[b])
            if params.method == "viscous":
                damping[b] = 2.0 * params.damping * math.sqrt(lam[b])
    batch = K.RodBatch(
        sizes=tuple(m.segments for m in models), kappa0=np.array([m.kappa0 for m in models]),
        alpha=np.array([float(p.alpha) for p in problems]), dt=np.full(B, dt), damping=damping, lam=lam,
        phi0=np.concatenate(phi0), mass=np.concatenate(mass),
        observe=np.array([2 if p.eigenvalue else 1 for p in problems], dtype=np.int32))
    out = K.relax_rods(batch, _settings(params), trace_len=trace_len)
    return _results(problems, models, out, params)


def _results(problems: list, models: list, out: K.RelaxOutput, params: RelaxParams) -> list[RelaxResult]:
    """One RelaxResult per rod of a launch's output."""
    tridiagonal = params.method in TRIDIAGONAL_METHODS
    dt = params.time_step
    results = []
    for b, (p, m) in enumerate(zip(problems, models)):
        sl = slice(out.offsets[b], out.offsets[b + 1])
        ph = out.phi[sl]
        st = out.status[b]
        if st != "diverged" and not np.all(np.isfinite(ph)):
            st = "diverged"
        inertia = int(out.inertia[b])
        if st == "diverged":
            obs = dict.fromkeys(("clamp_curvature", "tip_x", "tip_y", "tip_angle", "hamiltonian_spread"), math.nan)
            xy = np.full((m.segments + 1, 2), math.nan)
            is_stable = False
            msg = "diverged: energy blew up or became non-finite (time step too large?)"
            if tridiagonal:
                msg = "diverged: singular Hessian, energy blew up or became non-finite"
        else:
            xy = nodes(ph)
            obs = shape_observables(m, ph, float(p.alpha), xy)
            is_stable = inertia == 0
            if st == "converged":
                msg = f"converged in {int(out.iterations[b])} steps"
                if not is_stable:
                    msg += f"; UNSTABLE equilibrium ({inertia} Hessian eigenvalue(s) <= 0)"
            elif st == "stalled":
                msg = f"stalled after {int(out.iterations[b])} steps: no energy-decreasing step (residual {float(out.residual[b]):.3g} rad)"
            else:
                msg = f"not converged after {int(out.iterations[b])} steps (residual {float(out.residual[b]):.3g} rad)"
        results.append(
            RelaxResult(
                status=check_status("relax", st), converged=st == "converged", iterations=int(out.iterations[b]),
                residual=float(out.residual[b]), energy=float(out.energy[b]), kinetic_energy=float(out.kinetic[b]),
                wall_s=out.wall_s, phi=ph, nodes=xy, clamp_curvature=obs["clamp_curvature"], tip_x=obs["tip_x"],
                tip_y=obs["tip_y"], tip_angle=obs["tip_angle"], hamiltonian_spread=obs["hamiltonian_spread"],
                n=float(m.n), alpha=float(p.alpha), segments=m.segments, method=params.method, stable=is_stable,
                message=msg, dt=dt if not tridiagonal else math.nan,
                energy_trace=None if out.trace is None else out.trace[b],
                morse_index=inertia, min_eigenvalue=float(out.min_eigenvalue[b]), tangent=out.tangent[sl].copy(),
            )
        )
    return results


@dataclass(frozen=True)
class FollowParams:
    """Numerics of :func:`follow_batch` (validated, immutable).

    continuity_tol: curvature (1/L) to which consecutive equilibria of the path must satisfy the
        corrected trapezoid rule: the ramps' continuity_tol (drod.ramp.RampParams), ~1/5 of the
        smallest snap seen on the n = 2 and n = 3 branches.
    first_step: the first load step, as a multiple of the branch's load scale at the rest shape,
        |dphi/dalpha| / |d^2phi/dalpha^2| in curvature (54 for n = 2, 115 for n = 3, 300 for n = 5);
        the step control adapts it from there. first_step 0.4 and growth 1.5 took the fewest Newton
        steps in all (202, 5 rejected load steps) over 13 cases (n = 1.48..7.1 up to 2 % below
        their first folds) of the 9 pairs first_step 0.4..1.2, growth 1.5..3 tried; 0.8 and 2: 287.
    min_step: the path gives up (status "step_underflow": a fold ahead) when a step would fall
        below this fraction of alpha. Just below the birth of a fold pair the branch bends sharply
        without folding: n = 7 near alpha = 1190 (the pair born at n = 7.0225) needs steps below
        1e-3 alpha (measured: 1e-3 stops there, 1e-5 passes in 58 trial steps at N = 100).
    max_steps: trial steps (accepted and rejected) before the path gives up ("budget"); measured:
        n = 2 at alpha = 180 (0.3 % below the N = 100 fold) 16, n = 12 at alpha = 3000 (N = 240) 25,
        n = 7 at alpha = 1377 past that bend 58 (N = 100) and 61 (N = 400). Past a fold the path
        spends at most this many before relax_from_rest's ramp takes over.
    growth: largest factor between consecutive steps.
    max_newton: Newton steps per load step (a good step needs 2-3).
    contraction: a Newton step longer than this fraction of the previous one rejects the load
        step (quadratic convergence from a predictor inside its basin shrinks it by far more).
    """

    continuity_tol: float = 0.02
    first_step: float = 0.4
    min_step: float = 1e-5
    max_steps: int = 128
    growth: float = 1.5
    max_newton: int = 8
    contraction: float = 0.5

    def __post_init__(self):
        _positive("continuity_tol", self.continuity_tol)
        _positive("first_step", self.first_step)
        for name in ("min_step", "contraction"):
            check_real(name, getattr(self, name), low=0.0, high=1.0, high_open=False)
        _positive("max_steps", self.max_steps, integer=True)
        _positive("max_newton", self.max_newton, integer=True)
        check_real("growth", self.growth, low=1.0, low_open=False)


@functools.lru_cache(maxsize=64)
def _follow_settings(follow: FollowParams) -> K.FollowSettings:
    return K.FollowSettings(
        continuity_tol=float(follow.continuity_tol), first_step=float(follow.first_step),
        min_step=float(follow.min_step), max_steps=int(follow.max_steps), growth=float(follow.growth),
        max_newton=int(follow.max_newton), contraction=float(follow.contraction))


_DEFAULT_FOLLOW = FollowParams()


@dataclass
class FollowResult:
    """Outcome of following one rod's branch from the rest shape: ``status`` (drod.status.FOLLOW;
    ``path`` is its older name) is "reached" (then ``result`` is the relaxation at the target load),
    "step_underflow" (the load step fell below its floor: a fold ahead), "budget" or "failed"
    (``result`` is then None); ``success`` = reached; ``alpha_reached`` the last load accepted on the
    path, ``steps`` / ``rejected`` its accepted / rejected load steps, ``newton`` its Newton steps;
    ``message`` one sentence."""

    path: str
    result: RelaxResult | None
    alpha_reached: float
    steps: int
    rejected: int
    newton: int
    message: str = ""

    @property
    def status(self) -> str:
        return self.path

    @property
    def success(self) -> bool:
        return self.path == "reached"


def follow_batch(problems: Sequence[RodProblem], *, params: RelaxParams | None = None,
                 follow: FollowParams | None = None) -> list[FollowResult]:
    """The equilibrium at each problem's alpha on the stable branch connected to the rest shape,
    followed from alpha = 0 in ONE kernel launch (``drod.der.kernels.follow_kernel``, one rod per
    thread): predictor phi + d t + d^2/2 t' (branch tangent and its derivative), Newton corrector
    with a positive definite Hessian at every step, and the corrected trapezoid rule on both ends'
    derivatives as the continuity check (to ``follow.continuity_tol`` in curvature); the end state
    is then relaxed at the target by ``params.method`` ("preconditioned" or "newton"), so the
    result's status and residual mean what a direct relaxation's do. A path that cannot reach its
    target (a fold ahead, a budget) returns no result: only a ramp can say what happens there.
    Problems must not carry start angles (the path starts at the rest shape)."""
    params = _DEFAULT_PARAMS if params is None else params
    follow = _DEFAULT_FOLLOW if follow is None else follow
    if not isinstance(params, RelaxParams) or not isinstance(follow, FollowParams):
        raise ValueError("params must be a RelaxParams and follow a FollowParams")
    if params.method not in TRIDIAGONAL_METHODS:
        raise ValueError(f"follow_batch relaxes with the methods {list(TRIDIAGONAL_METHODS)}, not {params.method!r}")
    problems = _check_problems(problems)
    if any(p.phi0 is not None for p in problems):
        raise ValueError("follow_batch starts every rod at its rest shape: phi0 must be None")
    models = [_model(float(p.n), int(p.segments)) for p in problems]
    alphas = np.array([float(p.alpha) for p in problems])
    B = len(problems)
    batch = K.RodBatch(
        sizes=tuple(m.segments for m in models), kappa0=np.array([m.kappa0 for m in models]), alpha=alphas,
        dt=np.full(B, math.nan), damping=np.zeros(B), lam=np.ones(B),
        phi0=np.concatenate([rest_angles(m) for m in models]),
        mass=np.concatenate([m.gershgorin(float(p.alpha)) for p, m in zip(problems, models)]),
        observe=np.array([2 if p.eigenvalue else 1 for p in problems], dtype=np.int32))
    out = K.follow_rods(batch, _settings(params), _follow_settings(follow))
    reached = [b for b in range(B) if out.follow[b] == "reached"]
    relaxed = dict(zip(reached, _results([problems[b] for b in reached], [models[b] for b in reached],
                                         _select(out.relax, reached), params)))
    return [FollowResult(path=check_status("follow", out.follow[b]), result=relaxed.get(b), alpha_reached=float(out.alpha_reached[b]),
                         steps=int(out.steps[b]), rejected=int(out.rejected[b]), newton=int(out.newton[b]),
                         message=_follow_message(out.follow[b], float(out.alpha_reached[b]), float(alphas[b]),
                                                 int(out.steps[b]), int(out.rejected[b])))
            for b in range(B)]


_FOLLOW_WHY = {"reached": "reached the target", "step_underflow": "the load step fell below its floor (a fold ahead)",
               "budget": "the trial steps ran out", "failed": "the start state's Hessian is not positive definite"}


def _follow_message(status: str, reached: float, target: float, steps: int, rejected: int) -> str:
    return (f"{status}: {_FOLLOW_WHY[status]}; alpha = {reached:.6g} of {target:.6g} after {steps} load steps "
            f"({rejected} rejected)")


def _select(out: K.RelaxOutput, rods: list) -> K.RelaxOutput:
    """The rods ``rods`` of a launch's output, as an output of their own."""
    if rods == list(range(len(out.status))):
        return out
    idx = np.array(rods, dtype=int)
    edges = np.concatenate([np.arange(out.offsets[b], out.offsets[b + 1]) for b in rods]) if rods else np.zeros(0, int)
    sizes = np.diff(out.offsets)[idx] if rods else np.zeros(0, int)
    offsets = np.concatenate(([0], np.cumsum(sizes))).astype(out.offsets.dtype)
    return K.RelaxOutput(status=[out.status[b] for b in rods], iterations=out.iterations[idx],
                         residual=out.residual[idx], energy=out.energy[idx], kinetic=out.kinetic[idx],
                         inertia=out.inertia[idx], min_eigenvalue=out.min_eigenvalue[idx], phi=out.phi[edges],
                         tangent=out.tangent[edges], offsets=offsets, trace=None, wall_s=out.wall_s)


def relax(n, alpha, segments, *, phi0=None, params: RelaxParams | None = None, allow_coarse: bool = False) -> RelaxResult:
    """Relax one rod from ``phi0`` (N,) [rad] (default: the rest shape) at load ``alpha``. A rod too
    coarse for its n and alpha is refused (ValueError) unless ``allow_coarse``."""
    return relax_batch([RodProblem(n, alpha, segments, phi0, allow_coarse)], params=params)[0]
