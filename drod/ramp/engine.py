"""Quasi-static load ramps of the discrete elastic rod: follow the stable equilibria as alpha is
raised and lowered, detect the jumps at folds, localise them, and hold them against the reference.

The engine knows the DER only through :func:`drod.relax.relax` (a warm-started relaxation) and the
discrete Hessian's tangent / lowest eigenvalue from :mod:`drod.model`; it writes nothing itself.
Files, rerun and progress bars are observers (:mod:`drod.observers`, :mod:`drod.output`).

Stepping and jump detection
---------------------------
From the last accepted equilibrium (phi_k at alpha_k) a step to alpha_k + d is predicted along the
discrete tangent, phi_pred = phi_k + d * dphi/dalpha (dphi/dalpha = -H^-1 dg/dalpha, H the
tridiagonal Hessian), and relaxed. The relaxed state is the *continuation* of phi_k when it stays
within ``continuity_tol`` of the prediction in curvature (max over nodes of the change of the
discrete curvature, 1/L). Otherwise the step is halved and retried from phi_k. On a smooth piece of
branch the deviation from a tangent predictor falls like d^2, so halving always ends in an accepted
step; across a fold the relaxed state has snapped to another branch and the deviation tends to the
finite size of the snap however small d becomes. A **jump** is therefore declared only when the
step has been refined down to the localisation width ``fold_tol * alpha`` and the deviation still
exceeds the tolerance, and the landing state, relaxed back at alpha_k, does not return to phi_k
(reversibility: a snapped state stays on the branch it landed on, which coexists with phi_k's
branch at alpha_k). The fold is then bracketed by [alpha_k, alpha_k + d], and the relaxed state at
alpha_k + d is the landing state. This is bisection in alpha from the last state before the jump.
The curvature norm is chosen because the coexisting states of the tightest fold pairs differ most
in curvature (n = 2: < 0.1 in the clamp curvature, while their edge angles differ by < 1e-3 rad).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, Protocol, Sequence

import numpy as np

__all__ = ["RampParams", "RampState", "Jump", "RampResult", "RampObserver", "run_ramp", "RECORD_KEYS"]


@dataclass(frozen=True)
class RampParams:
    """Numerics of a load ramp (validated on construction).

    path: alpha waypoints, ramped in straight pieces; path[0] must be 0 (the rest shape).
    step: largest alpha increment between accepted equilibria.
    fold_tol: relative width of the alpha bracket a jump is localised to.
    continuity_tol: max curvature deviation (1/L) of a relaxed state from its tangent prediction
        for the step to count as continuation. 0.02 is ~1/5 of the smallest snap seen on the n = 2
        and n = 3 branches (the clamp curvature of n = 2's tight fold pair differs by < 0.1), and
        well above the relaxation's noise in curvature (tol / h ~ 1e-7 at N = 100).
    max_predictor: largest change of any edge angle the tangent predictor may propose in one step
        (rad); near a fold the tangent diverges like (alpha_f - alpha)^(-1/2), and this caps the
        step there. 0.25 rad keeps the predictor inside its linear regime.
    growth: factor by which the step grows again after each accepted step (2: undo one halving).
    """

    path: tuple[float, ...]
    step: float
    fold_tol: float = 1e-6
    continuity_tol: float = 0.02
    max_predictor: float = 0.25
    growth: float = 2.0

    def __post_init__(self):
        path = tuple(float(a) for a in self.path)
        object.__setattr__(self, "path", path)
        if len(path) < 2 or path[0] != 0.0 or any(a < 0 or not math.isfinite(a) for a in path):
            raise ValueError(f"load path must start at 0 and hold >= 2 finite alphas >= 0, got {list(path)}")
        if any(a == b for a, b in zip(path, path[1:])):
            raise ValueError(f"load path repeats a waypoint: {list(path)}")
        for name in ("step", "fold_tol", "continuity_tol", "max_predictor"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"ramp {name} must be a finite number > 0, got {v!r}")
        if self.growth < 1:
            raise ValueError(f"ramp growth must be >= 1, got {self.growth!r}")


@dataclass
class RampState:
    """Where a ramp is: enough to resume it exactly (see :mod:`drod.output`)."""

    leg: int  # index of the path piece being ramped: path[leg] -> path[leg + 1]
    alpha: float
    phi: np.ndarray  # edge angles of the last accepted equilibrium, shape (N,), rad
    step: float  # the step to try next
    n_records: int  # accepted equilibria so far
    last_record: dict = field(default_factory=dict)  # observables of the last accepted equilibrium
    jumps: list[dict] = field(default_factory=list)


@dataclass(frozen=True)
class Jump:
    direction: str  # "up" | "down"
    alpha: float  # localised fold: midpoint of the bracket
    bracket: tuple[float, float]  # [last alpha before the jump, alpha of the landing state]
    before: dict  # observables of the last state before the jump
    after: dict  # observables of the landing state
    deviation: float  # curvature deviation of the landing state from the prediction (1/L)

    def to_dict(self) -> dict:
        return {
            "direction": self.direction,
            "alpha": self.alpha,
            "bracket": list(self.bracket),
            "deviation": self.deviation,
            "before": self.before,
            "after": self.after,
        }


@dataclass
class RampResult:
    status: str  # "completed" | "failed"
    message: str
    records: list[dict]
    jumps: list[dict]
    wall_s: float  # solver wall time of this run (relaxations and stepping), s
    relaxations: int  # relaxations run, accepted or not
    iterations: int  # relaxation iterations in all
    state: RampState | None = None
    rejected_unstable: int = 0  # converged relaxations refused because they were unstable

    @property
    def success(self) -> bool:
        return self.status == "completed"


class RampObserver(Protocol):
    def on_equilibrium(self, record: dict, nodes: np.ndarray, state: RampState) -> None: ...
    def on_jump(self, jump: dict, state: RampState) -> None: ...


# observables written for every accepted equilibrium (equilibria.csv columns, in order)
RECORD_KEYS = (
    "index", "alpha", "direction", "clamp_curvature", "tip_angle", "tip_x", "tip_y", "energy",
    "residual", "iterations", "status", "stable", "min_eigenvalue", "hamiltonian_spread", "wall_s",
)


def _curvature(phi: np.ndarray, h: float) -> np.ndarray:
    """Discrete curvature at the nodes 0..N-1, shape (N,), 1/L: 2 phi_0/h at the clamp (the ghost
    edge -phi_0), (phi_i - phi_{i-1})/h inside."""
    return np.concatenate(([2.0 * phi[0] / h], np.diff(phi) / h))


def run_ramp(
    n: float,
    segments: int,
    params: RampParams,
    *,
    relax_params=None,
    observers: Sequence[RampObserver] = (),
    resume: RampState | None = None,
) -> RampResult:
    """Ramp alpha along ``params.path`` for the rod (n, segments), starting from the rest shape
    (or from ``resume``). Returns a :class:`RampResult`; never raises on a numerical failure (a
    relaxation that diverges or does not converge ends the ramp with status "failed")."""
    from drod.der import model as dm
    from drod.der.relax import RelaxParams, relax

    relax_params = relax_params if relax_params is not None else RelaxParams()
    rod = dm.RodModel(n, segments)
    h = 1.0 / segments
    path = params.path
    t0 = time.perf_counter()
    relaxations = 0
    iterations = 0
    rejected_unstable = 0

    def record(res, direction: str, index: int) -> dict:
        lam = float(dm.min_eigenvalue(rod, res.phi, res.alpha))
        return {
            "index": index,
            "alpha": float(res.alpha),
            "direction": direction,
            "clamp_curvature": float(res.clamp_curvature),
            "tip_angle": float(res.tip_angle),
            "tip_x": float(res.tip_x),
            "tip_y": float(res.tip_y),
            "energy": float(res.energy),
            "residual": float(res.residual),
            "iterations": int(res.iterations),
            "status": res.status,
            "stable": bool(lam > 0),
            "min_eigenvalue": lam,
            "hamiltonian_spread": float(res.hamiltonian_spread),
            "wall_s": float(res.wall_s),
        }

    def emit(rec, res, state):
        for ob in observers:
            ob.on_equilibrium(rec, res.nodes, state)

    records: list[dict] = []
    if resume is None:
        res = relax(n, 0.0, segments, phi0=None, params=relax_params)
        relaxations += 1
        if not res.converged:
            return RampResult("failed", f"the rest shape did not relax at alpha = 0 ({res.status})", records, [], 0.0, 1, res.iterations)
        rec = record(res, "up" if path[1] > path[0] else "down", 0)
        state = RampState(leg=0, alpha=0.0, phi=np.array(res.phi), step=params.step, n_records=1, last_record=rec)
        records.append(rec)
        emit(rec, res, state)
    else:
        state = replace(resume, phi=np.array(resume.phi), jumps=list(resume.jumps), last_record=dict(resume.last_record))

    def fail(msg: str) -> RampResult:
        return RampResult("failed", msg, records, state.jumps, time.perf_counter() - t0, relaxations, iterations, state, rejected_unstable)

    while state.leg < len(path) - 1:
        a, b = path[state.leg], path[state.leg + 1]
        sign = 1.0 if b > a else -1.0
        direction = "up" if sign > 0 else "down"
        if (b - state.alpha) * sign <= 0.0:
            state.leg += 1
            continue
        loc_width = params.fold_tol * max(abs(state.alpha), 1.0)
        d = min(state.step, abs(b - state.alpha))
        tan = dm.tangent(rod, state.phi, state.alpha)  # None where the Hessian is singular
        if tan is None or not np.all(np.isfinite(tan)):
            tan = np.zeros_like(state.phi)  # fall back to a zeroth-order predictor
        tan_max = float(np.max(np.abs(tan)))
        if tan_max * d > params.max_predictor:
            d = max(params.max_predictor / tan_max, min(loc_width, abs(b - state.alpha)))
        target = b if d >= abs(b - state.alpha) else state.alpha + sign * d
        d = abs(target - state.alpha)
        phi_pred = state.phi + (target - state.alpha) * tan
        res = relax(n, target, segments, phi0=phi_pred, params=relax_params)
        relaxations += 1
        iterations += int(res.iterations)
        if res.status == "diverged":
            return fail(
                f"relaxation diverged at alpha = {target:.6g} (from alpha = {state.alpha:.6g}); "
                "try a smaller time step (relax dt factor)"
            )
        if not res.converged:
            # No retry with a smaller step: a warm-started relaxation needs ~N steps far from a fold
            # and a few times more next to one, far below the default cap; hitting the cap means the
            # cap is too low for this rod, and smaller load steps would only crawl (each converging
            # within the cap because it barely moves).
            hint = (
                "Newton need not converge past a fold: use a damped method such as 'preconditioned'"
                if relax_params.method == "newton" else "raise relax.max_iterations"
            )
            return fail(
                f"relaxation did not converge at alpha = {target:.6g} within {res.iterations} iterations "
                f"(residual {res.residual:.3g}); {hint}"
            )
        if not res.stable:
            # A converged but unstable equilibrium (a Newton-type method can find saddles): a
            # quasi-statically loaded filament is never there, so it is never accepted.
            rejected_unstable += 1
            if d > loc_width:
                state.step = d / 2.0
                continue
            return fail(
                f"the relaxation converged to an UNSTABLE equilibrium at alpha = {target:.6g} "
                f"(method {relax_params.method!r}); not accepted - use a damped method such as 'viscous'"
            )
        deviation = float(np.max(np.abs(_curvature(res.phi, h) - _curvature(phi_pred, h))))
        if deviation <= params.continuity_tol:
            rec = record(res, direction, state.n_records)
            state = RampState(state.leg, float(target), np.array(res.phi), min(params.step, d * params.growth), state.n_records + 1, rec, state.jumps)
            records.append(rec)
            emit(rec, res, state)
            continue
        if d > loc_width:  # not yet localised: refine the step (bisection towards the fold)
            state.step = d / 2.0
            continue
        # A candidate jump: the deviation does not vanish as the step is refined to the
        # localisation width. Certify it by reversibility: relaxed back at the previous load, a
        # state on the same branch returns to the previous equilibrium, while a snapped state stays
        # on the branch it landed on (both are stable there: the fold lies between the two loads).
        # Just below a fold the branch bends like sqrt(alpha_f - alpha), so with a coarse fold_tol
        # a step of the localisation width can deviate from the tangent prediction by more than
        # continuity_tol without any snap; such a step is accepted as continuation here.
        back = relax(n, state.alpha, segments, phi0=res.phi, params=relax_params)
        relaxations += 1
        iterations += int(back.iterations)
        if back.converged and np.max(np.abs(_curvature(back.phi, h) - _curvature(state.phi, h))) <= params.continuity_tol:
            rec = record(res, direction, state.n_records)
            state = RampState(state.leg, float(target), np.array(res.phi), params.step, state.n_records + 1, rec, state.jumps)
            records.append(rec)
            emit(rec, res, state)
            continue
        before = state.last_record
        rec_after = record(res, direction, state.n_records)
        jump = Jump(
            direction=direction,
            alpha=0.5 * (state.alpha + float(target)),
            bracket=(min(state.alpha, float(target)), max(state.alpha, float(target))),
            before={k: before[k] for k in ("alpha", "clamp_curvature", "tip_angle", "tip_x", "tip_y", "energy")},
            after={k: rec_after[k] for k in ("alpha", "clamp_curvature", "tip_angle", "tip_x", "tip_y", "energy", "stable")},
            deviation=deviation,
        ).to_dict()
        state = RampState(state.leg, float(target), np.array(res.phi), params.step, state.n_records + 1, rec_after, state.jumps + [jump])
        for ob in observers:
            ob.on_jump(jump, state)
        records.append(rec_after)
        emit(rec_after, res, state)
    return RampResult("completed", "ramp completed", records, state.jumps, time.perf_counter() - t0, relaxations, iterations, state, rejected_unstable)
