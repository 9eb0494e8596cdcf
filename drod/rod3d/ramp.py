"""Quasi-static load ramps of the 3D rod: follow the stable state, detect where it loses stability
(an out-of-plane bifurcation of a planar state, or a fold), localise it, leave along the unstable
eigenvector (the +z mirror image), relax to the new stable state and continue.

A small engine beside drod/ramp's planar one (which knows the planar DER only): it shares its
path check (``drod.ramp.engine.check_path``, public) and its rules:

  * each load step starts from the last accepted state moved along the branch tangent
    dq/dalpha = -H^-1 dg/dalpha, the step capped so that no edge rotates by more than
    ``max_predictor`` rad;
  * the relaxed state is accepted when it is a stable equilibrium (Hessian positive definite) and
    the continuation of the prediction: its discrete curvature vectors and twists (world frame,
    kb_i and m_i / l_i) within ``continuity_tol`` [1/L] of the predicted state's (the planar
    ramps' curvature test, which it equals on planar states);
  * otherwise the step is halved; when it is below ``fold_tol * max(alpha, 1)`` and the failure
    persists, an event is declared, bracketed by the last accepted load and the failing one:
      - "out-of-plane bifurcation": the relaxation converged onto the continued state, which is a
        saddle (a planar state past its out-of-plane onset: its gradient has no out-of-plane part,
        so the descent stays on the plane) whose lowest mode leaves the plane;
      - "bifurcation": the same with a lowest mode in the plane or of a non-planar state;
      - "fold": the relaxation did not stay near the prediction (it slid to another state: the
        branch ended).
    The rod then leaves the failing state along its lowest eigenvector, signed so that the tip
    moves to +z (drod.rod3d.relax.lowest_mode; the choice is reproducible), by ``escape_step``
    rad, and relaxes (modified Newton, which descends the energy) to the new stable state: the
    landing. The ramp continues from there.

Self-contact is not modelled (drod/rod3d/contact.py); every record carries the smallest distance
between non-neighbouring parts of the centreline in diameters, and ``passes_through``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import Protocol, Sequence

import numpy as np
from drod.quantities import check_n, check_segments
from drod.ramp.engine import check_path
from drod.rod3d import contact
from drod.rod3d import model as M
from drod.rod3d.relax import Evaluator, Relax3DParams, branch_tangent, lowest_mode, relax3d

__all__ = ["Ramp3DParams", "Record3D", "Event3D", "Ramp3DResult", "Ramp3DState", "run_ramp3d", "RECORD3D_KEYS",
           "curvature_vectors", "EVENT_KINDS", "record_from_row"]

EVENT_KINDS = ("out-of-plane bifurcation", "bifurcation", "fold")


@dataclass(frozen=True)
class Ramp3DParams:
    """Numerics of a 3D ramp (validated). path, step, fold_tol, continuity_tol, max_predictor and
    growth mean what they mean for the planar ramps (drod.ramp.RampParams, whose defaults and
    reasons these copy)."""

    path: tuple[float, ...]
    step: float
    poisson: float = M.DEFAULT_POISSON
    fold_tol: float = 1e-6
    continuity_tol: float = 0.02
    max_predictor: float = 0.25
    growth: float = 2.0
    # filament diameter [L] for the self-contact distance (drod/rod3d/contact.py)
    diameter: float = contact.DEFAULT_DIAMETER
    # the ramp stops ("failed") after this many relaxations: ~ path / step + 60 per event (the
    # bisection to 1e-6 and the landing); 10^5 only bites on a runaway
    max_relaxations: int = 100_000

    def __post_init__(self):
        try:
            object.__setattr__(self, "path", check_path(self.path))
        except ValueError as exc:
            raise ValueError(f"load path {exc}") from None
        for name in ("step", "fold_tol", "continuity_tol", "max_predictor", "diameter"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0 and math.isfinite(v)):
                raise ValueError(f"ramp {name} must be a finite number > 0, got {v!r}")
        M.check_poisson(self.poisson)
        if isinstance(self.growth, bool) or not isinstance(self.growth, (int, float)) or not (
                math.isfinite(self.growth) and self.growth >= 1):
            raise ValueError(f"ramp growth must be a finite number >= 1, got {self.growth!r}")
        if isinstance(self.max_relaxations, bool) or not isinstance(self.max_relaxations, int) or self.max_relaxations < 1:
            raise ValueError(f"ramp max_relaxations must be a positive integer, got {self.max_relaxations!r}")


# columns of a 3D ramp's equilibria.csv, in order
RECORD3D_KEYS = ("index", "alpha", "direction", "tip_x", "tip_y", "tip_z", "max_out_of_plane", "max_twist",
                 "energy", "residual", "iterations", "status", "stable", "min_eigenvalue", "min_distance_d",
                 "passes_through", "wall_s")


@dataclass(frozen=True, eq=False)
class Record3D:
    """One accepted 3D equilibrium: tip (x, y, z) [L], max |z| of the nodes [L], the largest twist
    |m_i| / l_i [rad/L], energy [K/L], the lowest eigenvalue of H/h, the smallest distance between
    non-neighbouring parts in diameters; ``quats`` (N, 4) and ``nodes`` (N+1, 3) its shape."""

    index: int
    alpha: float
    direction: str
    tip_x: float
    tip_y: float
    tip_z: float
    max_out_of_plane: float
    max_twist: float
    energy: float
    residual: float
    iterations: int
    status: str
    stable: bool
    min_eigenvalue: float
    min_distance_d: float
    passes_through: bool
    wall_s: float
    quats: np.ndarray | None = field(default=None, repr=False)
    nodes: np.ndarray | None = field(default=None, repr=False)

    def row(self) -> dict:
        return {k: getattr(self, k) for k in RECORD3D_KEYS}


@dataclass(frozen=True, eq=False)
class Event3D:
    """A loss of stability: ``kind`` (EVENT_KINDS), ``direction`` ("up"/"down"), ``alpha`` (the
    bracket's midpoint), ``bracket`` (last stable load, first unstable one), ``eigenvalue`` (the
    lowest eigenvalue of H/h of the failing state, NaN for a fold), ``mirror`` ("+z": the image
    taken when leaving along the lowest mode; "none" when the descent itself left, past a fold),
    ``before`` and ``after`` (the landing) records."""

    kind: str
    direction: str
    alpha: float
    bracket: tuple[float, float]
    eigenvalue: float
    mirror: str
    before: Record3D
    after: Record3D

    def to_dict(self) -> dict:
        return {"kind": self.kind, "direction": self.direction, "alpha": self.alpha, "bracket": list(self.bracket),
                "eigenvalue": self.eigenvalue, "mirror": self.mirror, "before": self.before.row(),
                "landing": self.after.row()}


@dataclass
class Ramp3DResult:
    """``status``: "completed" or "failed" (``message`` says why); the records in the order the
    rod visits them; the events; ``wall_s`` and ``cpu_s`` of the run; ``relaxations``."""

    status: str
    message: str
    records: list
    events: list
    wall_s: float
    cpu_s: float
    relaxations: int
    iterations: int

    @property
    def success(self) -> bool:
        return self.status == "completed"


@dataclass
class Ramp3DState:
    """The ramp's loop state after an accepted equilibrium: all a resumed run needs to continue
    bit for bit (drod.rod3d.output writes it to checkpoint.npz). ``record`` the last accepted
    equilibrium (with its frames), ``tangent`` its dq/dalpha (3N,) or None, ``prev`` (alpha,
    tangent) of the one before it on the same branch (the second-order predictor) or None,
    ``leg`` and ``step`` where the loop stands, and the run's counts so far."""

    leg: int
    step: float
    record: Record3D
    tangent: np.ndarray | None
    prev: tuple | None
    n_records: int
    n_events: int
    relaxations: int
    iterations: int


def record_from_row(row: dict, quats, model: M.Rod3DModel) -> Record3D:
    """A Record3D from its row (RECORD3D_KEYS; the CSV's or a checkpoint's) and its frames (N, 4)."""
    kw = {k: row[k] for k in RECORD3D_KEYS}
    q = M._check_quats(model, quats).copy()
    return Record3D(**kw, quats=q, nodes=M.nodes(model, q))


class Ramp3DObserver(Protocol):
    def on_equilibrium(self, record: Record3D, model: M.Rod3DModel) -> None: ...
    def on_jump(self, event: Event3D, model: M.Rod3DModel) -> None: ...
    # optional: ``on_state(state: Ramp3DState, model)`` after each accepted equilibrium (checkpoints)


def curvature_vectors(model: M.Rod3DModel, quats) -> np.ndarray:
    """(N, 4) the discrete curvature binormal kb_i / l_i (world frame, 3) and twist m_i / l_i of
    the nodes 0..N-1 [1/L]: the continuity measure of the 3D ramps (on a planar state kb_i / l_i
    is the planar DER's signed curvature times e_z)."""
    t = M.tangents(quats)
    ta = np.vstack([[1.0, 0.0, 0.0], t[:-1]])
    (ax, ay, az), (bx, by, bz) = ta.T, t.T
    cr = np.empty_like(t)  # ta x t, written out (np.cross's generality costs more than the product)
    cr[:, 0] = ay * bz - az * by
    cr[:, 1] = az * bx - ax * bz
    cr[:, 2] = ax * by - ay * bx
    s = np.sqrt(cr[:, 0] ** 2 + cr[:, 1] ** 2 + cr[:, 2] ** 2)
    psi = np.arctan2(s, ax * bx + ay * by + az * bz)
    with np.errstate(invalid="ignore", divide="ignore"):
        kb = np.where(s[:, None] > 0, cr * (psi / np.where(s > 0, s, 1.0))[:, None], 0.0)
    m = M.twist(model, quats)
    return np.column_stack([kb, m]) / model.lengths[:, None]


def _direction(path, leg):
    return "up" if path[leg + 1] > path[leg] else "down"


class _Run:
    def __init__(self, model, params, relax_params, observers):
        self.model = model
        self.params = params
        self.rp = relax_params
        self.ev = Evaluator(model, relax_params.backend)
        self.observers = observers
        self.records: list[Record3D] = []
        self.events: list[Event3D] = []
        self.relaxations = 0
        self.iterations = 0
        self.index0 = 0  # records before this part of the run (a resumed run's)
        self.events0 = 0

    def relax(self, alpha, q, escape=False):
        if self.relaxations >= self.params.max_relaxations:
            raise _Failed(f"relaxation budget of {self.params.max_relaxations} spent")
        self.relaxations += 1
        rp = self.rp if not escape else dataclasses.replace(self.rp, escape=True)
        r = relax3d(self.model, alpha, q, params=rp)
        self.iterations += r.iterations
        return r

    def tangent(self, q, alpha):
        return branch_tangent(self.ev, q, alpha)

    def record(self, r, direction) -> Record3D:
        md = contact.min_distance(r.nodes, diameter=self.params.diameter)
        rec = Record3D(index=self.index0 + len(self.records), alpha=r.alpha, direction=direction, tip_x=float(r.tip[0]),
                       tip_y=float(r.tip[1]), tip_z=float(r.tip[2]), max_out_of_plane=r.max_out_of_plane,
                       max_twist=r.max_twist, energy=r.energy, residual=r.residual, iterations=r.iterations,
                       status=r.status, stable=r.stable, min_eigenvalue=r.min_eigenvalue, min_distance_d=md,
                       passes_through=bool(md < 1.0), wall_s=r.wall_s, quats=r.quats.copy(), nodes=r.nodes.copy())
        self.records.append(rec)
        for ob in self.observers:
            ob.on_equilibrium(rec, self.model)
        return rec

    def checkpoint(self, leg, step, cur, tangent, prev) -> None:
        state = None
        for ob in self.observers:
            hook = getattr(ob, "on_state", None)
            if callable(hook):
                if state is None:
                    state = Ramp3DState(leg=leg, step=step, record=cur, tangent=tangent, prev=prev,
                                        n_records=self.index0 + len(self.records),
                                        n_events=self.events0 + len(self.events), relaxations=self.relaxations,
                                        iterations=self.iterations)
                hook(state, self.model)


class _Failed(Exception):
    pass


def run_ramp3d(n, segments, params: Ramp3DParams, *, relax_params: Relax3DParams | None = None,
               observers: Sequence = (), allow_coarse: bool = False,
               resume: Ramp3DState | None = None) -> Ramp3DResult:
    """Ramp the 3D rod of ``n`` windings and ``segments`` edges along ``params.path`` (see module).
    Observers get ``on_equilibrium(record, model)`` and ``on_jump(event, model)``, and, if they
    have it, ``on_state(state, model)`` after each accepted equilibrium. ``resume``: continue from
    such a state (of the same scenario and numerics: the caller checks) exactly as the
    uninterrupted run would; the result then holds the records and events of this part, and its
    ``relaxations`` / ``iterations`` count the whole run."""
    n = check_n(n)
    segments = check_segments(segments)
    if not allow_coarse:
        from drod.der.model import check_resolution  # the planar DER's resolution rule, public module

        check_resolution(n, segments, max(params.path))
    for ob in observers:
        if not (callable(getattr(ob, "on_equilibrium", None)) and callable(getattr(ob, "on_jump", None))):
            raise ValueError(f"observers must have on_equilibrium and on_jump methods, got {ob!r}")
    relax_params = Relax3DParams() if relax_params is None else relax_params
    model = M.Rod3DModel(n, segments, params.poisson)
    run = _Run(model, params, relax_params, list(observers))
    t0, c0 = time.perf_counter(), time.process_time()

    def result(status, message):
        return Ramp3DResult(status, message, run.records, run.events, time.perf_counter() - t0,
                            time.process_time() - c0, run.relaxations, run.iterations)

    try:
        path = params.path
        if resume is None:
            r = run.relax(0.0, M.rest_state(model))
            if not (r.success and r.stable):
                return result("failed", f"the rest shape did not relax to a stable equilibrium: {r.message}")
            cur = run.record(r, "up")
            cur_tangent = r.tangent
            prev = None  # (alpha, tangent) of the accepted state before cur on the same branch
            first_leg, first_step = 0, params.step
            run.checkpoint(0, params.step, cur, cur_tangent, prev)
        else:
            if not (0 <= resume.leg < len(path) - 1):
                raise ValueError(f"resume state's leg {resume.leg} is not a leg of the path {list(path)}")
            cur, cur_tangent, prev = resume.record, resume.tangent, resume.prev
            first_leg, first_step = resume.leg, resume.step
            run.index0, run.events0 = resume.n_records, resume.n_events
            run.relaxations, run.iterations = resume.relaxations, resume.iterations
        for leg in range(first_leg, len(path) - 1):
            direction = _direction(path, leg)
            end = path[leg + 1]
            sign = 1.0 if end > cur.alpha else -1.0
            step = first_step if leg == first_leg else params.step
            while (end - cur.alpha) * sign > 0:
                loc = params.fold_tol * max(abs(cur.alpha), 1.0)
                t = cur_tangent if cur_tangent is not None else run.tangent(cur.quats, cur.alpha)
                d = min(step, abs(end - cur.alpha))
                if t is not None and np.max(np.abs(t)) * d > params.max_predictor:
                    d = max(params.max_predictor / np.max(np.abs(t)), min(loc, d))
                a = end if d >= abs(end - cur.alpha) else cur.alpha + sign * d
                dq = None if t is None else (a - cur.alpha) * t
                if dq is not None and prev is not None and cur_tangent is not None:
                    # second-order predictor: dq/dalpha's change from the previous state
                    dq = dq + (0.5 * (a - cur.alpha) ** 2 / (cur.alpha - prev[0])) * (t - prev[1])
                qp = cur.quats if dq is None else M.apply_step(model, cur.quats, dq)
                rr = run.relax(a, qp)
                if rr.status != "converged":
                    return result("failed", f"relaxation at alpha = {a:.10g} ended {rr.status}: {rr.message}")
                dev = float(np.max(np.abs(curvature_vectors(model, rr.quats) - curvature_vectors(model, qp))))
                continuous = dev <= params.continuity_tol
                if rr.stable and continuous:
                    prev = (cur.alpha, cur_tangent) if cur_tangent is not None else None
                    cur = run.record(rr, direction)
                    cur_tangent = rr.tangent
                    step = min(params.step, step * params.growth)
                    run.checkpoint(leg, step, cur, cur_tangent, prev)
                    continue
                if abs(a - cur.alpha) > loc:
                    step = 0.5 * abs(a - cur.alpha)
                    continue
                # localised: an event between cur.alpha and a
                if continuous:
                    lam, v = lowest_mode(model, rr.quats, a, backend=run.ev)
                    planar = rr.max_out_of_plane < 1e-9 and rr.max_twist < 1e-9
                    vv = v.reshape(-1, 3)
                    oop_mode = float(np.linalg.norm(vv[:, 1])) < 1e-6
                    kind = "out-of-plane bifurcation" if planar and oop_mode else "bifurcation"
                    land = run.relax(a, rr.quats, escape=True)
                else:
                    lam = math.nan
                    kind = "fold"
                    land = rr if rr.stable else run.relax(a, rr.quats, escape=True)
                if not (land.success and land.stable):
                    return result("failed", f"no stable landing after the {kind} at alpha = {a:.10g}: {land.message}")
                after = run.record(land, direction)
                ev = Event3D(kind=kind, direction=direction, alpha=0.5 * (cur.alpha + a),
                             bracket=(min(cur.alpha, a), max(cur.alpha, a)), eigenvalue=lam,
                             mirror="+z" if land.escapes > 0 else "none",
                             before=cur, after=after)
                run.events.append(ev)
                for ob in run.observers:
                    ob.on_jump(ev, model)
                cur = after
                cur_tangent = land.tangent
                prev = None
                step = params.step
                run.checkpoint(leg, step, cur, cur_tangent, prev)
    except _Failed as exc:
        return result("failed", str(exc))
    return result("completed", f"ramped {len(params.path) - 1} legs: {run.index0 + len(run.records)} equilibria, "
                  f"{run.events0 + len(run.events)} events")
